#!/usr/bin/env python3
"""Neighbours settling the unsure readings, on rendered sequences of held-out clips (by hand).

    .venv/bin/python -m models.synth.generate --export-dir out/seq_line --sequences 8 \\
        --frames 8 --split heldout --seed 6101 --views uniform --styles contour
    .venv/bin/python -m models.synth.generate --export-dir out/seq_shaded --sequences 8 \\
        --frames 8 --split heldout --seed 6201 --views uniform --styles shaded
    PYTHONPATH=. .venv/bin/python tests/bench/bench_sequence.py --data out/seq_line \\
        --threads 1 [--out DIR]                 # fits, then the table
    PYTHONPATH=. .venv/bin/python tests/bench/bench_sequence.py --data out/seq_line --table

Each drawing (``images/sSS_FF.png``: 8 frames of one clip 8-15 clip frames apart, one
character, style and view per sequence) is fitted alone with the command line's default
options (``cli.fit_options``: the networks, ``--facing auto``, contacts on), then its readings
are listed (``core.sequence.readings``: the mirrored facing where the facing is unsure, the
depth alternatives) and kept, with their energies, in ``DIR/readings.jsonl`` (a rerun skips
the drawings already there). The table compares, per sequence set:

* **alone**: every drawing's own reading (what Pose from Sketch gives);
* **neighbours**: ``core.sequence.choose`` over each sequence (the shipped constants), and
  the same with other ``DEPTH_CLOSE`` / ``ALTERNATIVE_COST`` (``--sweep``);
* **oracle**: per drawing the reading nearest the truth (what the readings allow at best).

Scored against the truth (``labels.npz``): the mean bone-direction error over the 17 sketch
bones (``bench_fit.bone_angles``, viewer frame, as ``bench_end_to_end.py``); **facing flips**:
drawings whose facing is the wrong one (truth's |facing_z| >= 0.35: not a profile);
**depth flips**: limb bones (the 8 of ``corrections.LIMB_JOINTS``) pointing toward the viewer
where the truth points away or the reverse, counted where the truth's bone leaves the screen
by at least 15 degrees, the fitted one by at least ``corrections.DEPTH_MARGIN`` (10 degrees:
what ``corrections.depth_reading`` takes as a bone's depth sign, so a bone fitted in the
screen plane is too flat, not flipped) and the facing is right; **turns**: consecutive keys
whose torso turns by more than 90 degrees, against the truth's own such turns. Under the
table: how many of the own readings' depth flips the neighbours could see (the same limb
flipped in the neighbours too, or shown clearly on the other side there).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "bench"))

import bench_fit as bf  # noqa: E402
from sketch2pose_addon import cli  # noqa: E402
from sketch2pose_addon.core import corrections, sequence  # noqa: E402
from sketch2pose_addon.core.errors import InputError  # noqa: E402
from sketch2pose_addon.core.joint_names import KEYPOINT_INDEX, KEYPOINT_SMPLX_INDICES  # noqa: E402
from sketch2pose_addon.core.result import result_from_text, result_to_text  # noqa: E402

FACING_MIN = 0.35                      # |facing_z| below this: a profile, facing not scored
DEPTH_MIN = np.sin(np.radians(15.0))   # a bone this far out of the screen has a depth sign
LIMBS = corrections.LIMB_JOINTS
LIMB_BONES = [corrections.BONE_INDEX[j] for j in LIMBS]


def fit_all(data: Path, out: Path, threads: int):
    from sketch2pose_addon.core import pipeline
    torch.set_num_threads(threads)
    lab = np.load(data / "labels.npz", allow_pickle=True)
    names = [str(n) for n in lab["name"]]
    path = out / "readings.jsonl"
    cached = {}
    if path.exists():
        for line in path.open():
            r = json.loads(line)
            cached[r["name"]] = r
    # rows listing every alternative (``readings(close=None)``); an older row's own fit is
    # taken again, its readings listed afresh
    done = {n for n, r in cached.items() if r.get("all_alternatives") or "error" in r}
    args = cli.parse_args([str(data / "images" / names[0]), "--out", str(out),
                           "--threads", str(threads)])
    options = cli.fit_options(args)
    t_all = time.perf_counter()
    todo = [n for n in names if n not in done]
    print(f"{len(todo)} drawings to fit ({len(done)} in {path})", flush=True)
    for m, name in enumerate(todo):
        t0 = time.perf_counter()
        row = {"name": name, "all_alternatives": True}
        try:
            old = cached.get(name, {}).get("readings")
            if old:
                res = result_from_text(old[0]["result"])
                row["fit_seconds"] = cached[name].get("fit_seconds")
            else:
                res = pipeline.pose_from_image(str(data / "images" / name), options)
                row["fit_seconds"] = time.perf_counter() - t0
            rs = sequence.readings(res, sequence._options_of(res, options), close=None)
            row["readings"] = [{"kind": r.kind, "flipped": list(r.flipped), "energy": r.energy,
                                "result": result_to_text(r.result)} for r in rs]
        except InputError as e:
            row["error"] = str(e)
        row["seconds"] = time.perf_counter() - t0
        with path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        el = time.perf_counter() - t_all
        print(f"  {m + 1}/{len(todo)} {name}: {len(row.get('readings', []))} readings, "
              f"{row['seconds']:.1f} s ({el:.0f} s in all)", flush=True)
    neighbour_pass(lab, out, options)


def neighbour_pass(lab, out: Path, options):
    """The neighbours' flips of every drawing (``sequence.neighbour_flips`` from the own
    readings of its neighbours), every energy kept, in ``DIR/flips.jsonl``."""
    seqs, cands, _ = load_cache(out, lab, flips=False)
    path = out / "flips.jsonl"
    done = {json.loads(line)["name"] for line in path.open()} if path.exists() else set()
    frames = np.bincount(np.asarray(lab["sequence"], int))
    for s, idx in sorted(seqs.items()):
        if len(idx) < frames[s] and not all(str(lab["name"][i]) in {r for r in _tried(out)}
                                            for i in np.flatnonzero(lab["sequence"] == s)):
            continue                   # a sequence still being fitted: its neighbours later
        own = [cands[i][0].result for i in idx]
        for k, i in enumerate(idx):
            name = str(lab["name"][i])
            if name in done:
                continue
            t0 = time.perf_counter()
            limbs = sequence.neighbour_flips(own, k)
            res = own[k]
            rs = sequence.flipped_readings(cands[i][0], limbs,
                                           sequence._options_of(res, options), close=None,
                                           have=cands[i])
            row = {"name": name, "limbs": limbs, "own_energy": cands[i][0].energy,
                   "readings": [{"kind": r.kind, "flipped": list(r.flipped), "energy": r.energy,
                                 "result": result_to_text(r.result)} for r in rs],
                   "seconds": time.perf_counter() - t0}
            with path.open("a") as f:
                f.write(json.dumps(row) + "\n")
            print(f"  flips {name}: {limbs} -> {len(rs)} readings "
                  f"({row['seconds']:.1f} s)", flush=True)


# ----------------------------------------------------------------------------- scoring
def score(joints: np.ndarray, lab, i: int) -> dict:
    """One drawing's pose against its truth: bone error, facing right, depth flips."""
    gt = lab["joints3d"][i].astype(float)
    pred = joints[list(KEYPOINT_SMPLX_INDICES)]
    err = float(bf.bone_angles(pred, gt).mean())
    fz = float(lab["facing_z"][i])
    value = corrections.facing_of(joints)[0]
    facing_scored = abs(fz) >= FACING_MIN
    facing_wrong = facing_scored and ((value == "toward") != (fz > 0))
    depth = 0 if facing_wrong else len(limb_flips(joints, lab, i))
    return {"error": err, "facing_wrong": int(facing_wrong), "depth_flips": depth}


def _tried(out: Path) -> set:
    """The drawings the fit pass has tried (fitted, or refused)."""
    path = out / "readings.jsonl"
    return {json.loads(line)["name"] for line in path.open()} if path.exists() else set()


def load_cache(out: Path, lab, flips: bool = True):
    """(sequence -> drawing indices, drawing -> its readings, drawing name -> cached row);
    ``flips``: the neighbours' flips added to the readings (``DIR/flips.jsonl``)."""
    names = [str(n) for n in lab["name"]]
    rows = {}
    for line in (out / "readings.jsonl").open():
        r = json.loads(line)
        rows[r["name"]] = r
    seqs = {}
    for i, n in enumerate(names):
        if n in rows and "readings" in rows[n]:
            seqs.setdefault(int(lab["sequence"][i]), []).append(i)
    cands = {}
    for i, n in enumerate(names):
        if n in rows and "readings" in rows[n]:
            cands[i] = [sequence.Reading(result_from_text(r["result"]), r["kind"],
                                         tuple(r["flipped"]), r["energy"])
                        for r in rows[n]["readings"]]
    if flips and (out / "flips.jsonl").exists():
        index = {n: i for i, n in enumerate(names)}
        for line in (out / "flips.jsonl").open():
            r = json.loads(line)
            i = index[r["name"]]
            if i in cands and r["own_energy"] is not None:
                cands[i][0].energy = r["own_energy"]
            if i in cands:
                cands[i] += [sequence.Reading(result_from_text(x["result"]), x["kind"],
                                              tuple(x["flipped"]), x["energy"])
                             for x in r["readings"]]
    return seqs, cands, rows


def filtered(cands: list, close: float) -> list:
    own = cands[0]
    out = [own]
    for r in cands[1:]:
        if r.kind == "depth" and close is not None and not (r.energy <= own.energy + close):
            continue
        out.append(r)
    return out


def evaluate(lab, seqs, cands, close, cost, mode: str,
             facing_weight: float = sequence.FACING_WEIGHT) -> dict:
    """Totals over every sequence for one way of choosing (alone | neighbours | oracle)."""
    tot = {"n": 0, "error": 0.0, "facing_wrong": 0, "depth_flips": 0, "changed": 0,
           "turns": 0, "true_turns": 0, "unsure": 0}
    for s, idx in sorted(seqs.items()):
        c = [filtered(cands[i], close) for i in idx]
        if mode == "alone":
            pick = [0] * len(idx)
        elif mode == "neighbours":
            pick = sequence.choose(c, cost, facing_weight)
        else:
            pick = [int(np.argmin([score(np.asarray(r.result.joints_3d, float), lab, i)["error"]
                                   for r in ci])) for i, ci in zip(idx, c)]
        joints = []
        for i, ci, p in zip(idx, c, pick):
            j = np.asarray(ci[p].result.joints_3d, float)
            joints.append(j)
            sc = score(j, lab, i)
            tot["n"] += 1
            tot["error"] += sc["error"]
            tot["facing_wrong"] += sc["facing_wrong"]
            tot["depth_flips"] += sc["depth_flips"]
            tot["changed"] += int(p != 0)
            tot["unsure"] += int(len(ci) > 1)
        tot["turns"] += sequence.facing_flips(joints)
        truth = [np.asarray(lab["joints3d"][i], float) for i in idx]
        tot["true_turns"] += _true_turns(truth)
    tot["error"] /= max(tot["n"], 1)
    return tot


def _true_turns(joints18) -> int:
    ix = KEYPOINT_INDEX
    f = []
    for j in joints18:
        left = (j[ix["left_hip"]] - j[ix["right_hip"]]) + (j[ix["left_shoulder"]]
                                                             - j[ix["right_shoulder"]])
        v = np.cross(left, j[ix["neck"]] - j[ix["pelvis"]])
        f.append(v / max(np.linalg.norm(v), 1e-9))
    return int(sum(float(a @ b) < 0 for a, b in zip(f, f[1:])))


def limb_flips(j: np.ndarray, lab, i: int) -> set:
    """The limb bones ``score`` counts as depth flips in pose ``j`` of drawing ``i``."""
    gt = lab["joints3d"][i].astype(float)
    z_pred = corrections.bone_depths(j)
    b = np.array([gt[KEYPOINT_INDEX[c]] - gt[KEYPOINT_INDEX[a]]
                  for a, c in corrections.SKETCH_BONES])
    z_true = b[:, 2] / np.maximum(np.linalg.norm(b, axis=1), 1e-9)
    return {k for k in LIMB_BONES if abs(z_true[k]) >= DEPTH_MIN
            and abs(z_pred[k]) >= corrections.DEPTH_MARGIN
            and np.sign(z_pred[k]) != np.sign(z_true[k])}


def neighbour_evidence(lab, seqs, cands) -> str:
    """What the neighbours could tell about each depth flip of the drawings' own readings:
    the same limb flipped in every neighbour too, in none, and whether any neighbour shows
    the limb clearly (``DEPTH_MARGIN``) on the other side, the one evidence a neighbour has."""
    n = every = none = clear = 0
    for s, idx in sorted(seqs.items()):
        joints = [np.asarray(cands[i][0].result.joints_3d, float) for i in idx]
        z = [corrections.bone_depths(j) for j in joints]
        flips = [set() if score(j, lab, i)["facing_wrong"] else limb_flips(j, lab, i)
                 for j, i in zip(joints, idx)]
        for k, f in enumerate(flips):
            near = [m for m in (k - 1, k + 1) if 0 <= m < len(idx)]
            for b in f:
                n += 1
                same = sum(b in flips[m] for m in near)
                every += same == len(near)
                none += same == 0
                clear += any(abs(z[m][b]) >= corrections.DEPTH_MARGIN
                             and np.sign(z[m][b]) != np.sign(z[k][b]) for m in near)
    return (f"Depth flips of the own readings: {n}; the same limb flipped in every neighbour "
            f"too: {every}; in no neighbour: {none}; a neighbour shows the limb clearly on the "
            f"other side: {clear}.")


def table(data: Path, out: Path, sweep: bool) -> str:
    lab = np.load(data / "labels.npz", allow_pickle=True)
    seqs, cands, rows = load_cache(out, lab)
    n_seq, n = len(seqs), sum(len(v) for v in seqs.values())
    secs = [r["seconds"] for r in rows.values() if "seconds" in r]
    lines = [f"{data.name}: {n_seq} sequences, {n} drawings (style {lab['style'][0]}), "
             f"{np.mean(secs):.1f} s per drawing for the fit and its readings", "",
             "| choice | DEPTH_CLOSE | ALTERNATIVE_COST | FACING_WEIGHT | bone error (deg) | "
             "facing flips | depth flips | flips in all | readings changed | turns (truth) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    c0, k0, w0 = sequence.DEPTH_CLOSE, sequence.ALTERNATIVE_COST, sequence.FACING_WEIGHT
    runs = [("alone", c0, k0, w0), ("neighbours", c0, k0, w0)]
    if sweep:
        runs += [("neighbours", c, k, w) for c in (0.01, 0.02, 0.04, None)
                 for k in (1.5, 3.0, 6.0, 12.0, 24.0) for w in (0.0, 5.0, 10.0, 20.0)
                 if (c, k, w) != (c0, k0, w0)]
    runs.append(("oracle", c0, k0, w0))
    for mode, close, cost, weight in runs:
        t = evaluate(lab, seqs, cands, close, cost, mode, weight)
        lines.append(f"| {mode} | {'all' if close is None else f'{close:g}'} | {cost:g} | "
                     f"{weight:g} | {t['error']:.2f} | {t['facing_wrong']} | "
                     f"{t['depth_flips']} | {t['facing_wrong'] + t['depth_flips']} | "
                     f"{t['changed']} of {t['unsure']} unsure | {t['turns']} ({t['true_turns']}) |")
    lines += ["", neighbour_evidence(lab, seqs, load_cache(out, lab, flips=False)[1])]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--out", type=Path, help="default: DATA/bench_sequence")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--table", action="store_true", help="only the table from the cache")
    ap.add_argument("--flips", action="store_true",
                    help="the neighbours' flips of the sequences fitted so far, then the table")
    ap.add_argument("--sweep", action="store_true", help="other constants in the table too")
    a = ap.parse_args(argv)
    out = a.out or a.data / "bench_sequence"
    out.mkdir(parents=True, exist_ok=True)
    if a.flips:
        torch.set_num_threads(a.threads)
        lab = np.load(a.data / "labels.npz", allow_pickle=True)
        args = cli.parse_args([str(a.data / "images" / str(lab["name"][0])), "--out", str(out)])
        neighbour_pass(lab, out, cli.fit_options(args))
    elif not a.table:
        fit_all(a.data, out, a.threads)
    text = table(a.data, out, a.sweep)
    (out / "table.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
