#!/usr/bin/env python3
"""End to end on held-out rendered drawings with 3D truth (run by hand).

    PYTHONPATH=. .venv/bin/python tests/bench/bench_end_to_end.py --data models/work/e2e_test \
        --threads 1 [--n N] [--shard k/n] [--no-contacts | --all-contacts] [--pictures K] [--out DIR]
    PYTHONPATH=. .venv/bin/python tests/bench/bench_end_to_end.py --data ... --merge

The set (``models/synth/generate.py --export-dir``, ``export_testset``): whole drawings
``images/NNNNN.png`` of poses from mocap clips the pose lifter and prior never saw, with
``labels.npz`` (the 18 keypoints in canvas pixels with a drawn/occluded/visible flag, their 3D
positions in the viewer frame, the facing, the yaw, each hand's 3D gap to the rest of the body,
the SMPL-X truth). Each drawing goes twice through the command line's own code path
(``cli.run_one`` with the options ``cli`` parses, the committed networks, result JSON written
and read back):

* **e2e**: the image through detection + fit (defaults: ``--facing auto``, contacts on);
* **exact**: the true 2D keypoints (flag > 0, confidence 1) as a ``--keypoints`` joints file,
  through the same fit.

Per image (one JSON row each in ``DIR/rows_<k>_<n>.jsonl``; a rerun skips the images already
there, ``--merge`` pools every shard's rows): mean 3D bone-direction error over the 17 sketch
bones (viewer frame) and PA-MPJPE over the 18 keypoint joints from the result's ``joints_3d``;
the result's facing (``extras.facing``) against the truth's; PCK@0.1 / 0.05 of the keypoint
network's joints (normalised by the longer side of the true keypoints' bounding box, joints
drawn in the truth); each hand's final 3D gap to the body outside its own arm (the contact
mesh posed by the result's SMPL-X parameters, geodesically near vertices left out, as the
generator measures the truth's ``hand_gap``); the result's ``contacts`` count; wall and CPU
seconds of each run; each bone's error (``bones``) and each joint's error, its distance to the
other side's true joint and its confidence (``joints``). The table is reported per view (front:
|yaw| <= 50 deg, back: >= 130, side: the rest) and overall, and ends with where the gap between
e2e and exact comes from (``gap_table``: the facing, each bone's joint error, and what a gross
joint error is); printed and written to ``DIR/table.md``.

``--pictures K``: ``DIR/pic_NNNNN.png`` for the first K drawings: the e2e fit (network joints
red, true joints green, fitted skeleton blue over the drawing; the fitted body from the front
and the side), the exact-joints fit below it, and the true body last.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "bench"))

import bench_fit as bf  # noqa: E402  (bone_angle_error, pa_mpjpe)
from sketch2pose_addon import cli  # noqa: E402
from sketch2pose_addon.core import pipeline  # noqa: E402
from sketch2pose_addon.core.errors import InputError  # noqa: E402
from sketch2pose_addon.core.joint_names import (KEYPOINT_NAMES, KEYPOINT_SMPLX_INDICES,  # noqa: E402
                                                SKETCH_BONES, SMPLX_JOINT_NAMES, mirror_name)
from sketch2pose_addon.core.result import read_result  # noqa: E402

RUNS = ("e2e", "exact")
VIEWS = ("front", "side", "back")
FACING_MIN = 0.35         # |facing_z| below this: a profile, facing not scored
CONTACT_M = 0.02          # a hand this close to the body touches it
FREE_M = 0.10             # a hand this far from the body is free
MATE = [KEYPOINT_NAMES.index(mirror_name(n)) for n in KEYPOINT_NAMES]
PELVIS, NECK = KEYPOINT_NAMES.index("pelvis"), KEYPOINT_NAMES.index("neck")
BONE_JOINTS = [(KEYPOINT_NAMES.index(a), KEYPOINT_NAMES.index(b)) for a, b in SKETCH_BONES]
GROSS = 0.10              # a joint this far off (PCK@0.1 missed) is a gross error


def view_of(yaw_deg: float) -> str:
    a = abs(float(yaw_deg))
    return "front" if a <= 50 else ("back" if a >= 130 else "side")


class HandGaps:
    """Each hand's 3D gap (m) to the body outside its own arm on the contact mesh, leaving
    out vertices geodesically near the hand (``body.contact_geodesic_far``): the definition
    of the test set's ``hand_gap`` (``models/synth/mesh.py``, ``MeshBody.contacts``), with a
    vertex's part taken from its strongest skinning joint (hand = wrist and fingers, arm =
    shoulder, elbow and hand)."""

    def __init__(self, body):
        owner = np.array(SMPLX_JOINT_NAMES)[body.contact_weights.numpy().argmax(1)]
        mask = body.contact_mask.numpy()
        self.far = body.contact_geodesic_far.numpy()
        self.sides = []
        for s in ("left", "right"):
            hand = np.array([n == f"{s}_wrist" or (n.startswith(f"{s}_") and n[-1].isdigit())
                             for n in owner])
            arm = hand | np.isin(owner, [f"{s}_shoulder", f"{s}_elbow"])
            self.sides.append((np.flatnonzero(hand), np.flatnonzero(mask & ~arm)))

    def __call__(self, verts: np.ndarray) -> list:
        from scipy.spatial import cKDTree
        gaps = []
        for hv, other in self.sides:
            d, k = cKDTree(verts[other]).query(verts[hv])
            far = self.far[hv, other[k]]
            gaps.append(float(d[far].min() if far.any() else d.min()))
        return gaps

    def depths(self, verts: np.ndarray, faces: np.ndarray) -> list:
        """How deep (m) each hand reaches into the body outside its own arm: its vertices
        inside the contact mesh (``contact_search.inside_mask``, ray parity, each offset 1 mm
        outward), their largest distance to the surface of the rest of the body (the faces
        of the vertices outside the arm, subdivided twice: within ~3 mm); 0 when none is
        inside."""
        import trimesh
        from scipy.spatial import cKDTree

        from sketch2pose_addon.core.contact_search import INSIDE_OFFSET, inside_mask, vertex_normals
        normals = vertex_normals(torch.tensor(verts, dtype=torch.float32)[None],
                                 torch.tensor(faces))[0].numpy()
        out = []
        for hv, other in self.sides:
            inside = inside_mask(verts, faces, verts[hv] + INSIDE_OFFSET * normals[hv], "rays")
            if not inside.any():
                out.append(0.0)
                continue
            keep = np.zeros(len(verts), bool)
            keep[other] = True
            f = faces[keep[faces].all(1)]
            used = np.unique(f)
            remap = np.full(len(verts), -1)
            remap[used] = np.arange(len(used))
            v, f = verts[used], remap[f]
            for _ in range(2):
                v, f = trimesh.remesh.subdivide(v, f)
            out.append(float(cKDTree(v).query(verts[hv][inside])[0].max()))
        return out


def fitted_hand_gaps(body, gaps: HandGaps, smplx: dict, depths: bool = False):
    """Each hand's gap to the rest of the body in the fitted pose; ``depths``: also how deep
    each reaches into it (``HandGaps.depths``)."""
    p = {k: torch.as_tensor(np.asarray(v, np.float32)).reshape(1, -1) for k, v in smplx.items()}
    with torch.no_grad():
        v, _ = body.contact_forward(p["global_orient"], p["body_pose"], p["left_hand_pose"],
                                    p["right_hand_pose"], p["jaw_pose"], p["leye_pose"],
                                    p["reye_pose"], betas=p["betas"])
    v = v[0].numpy().astype(np.float64)
    if depths:
        return gaps(v), gaps.depths(v, body.contact_faces.numpy())
    return gaps(v)


def figure_size(true_kp: np.ndarray) -> float:
    """The longer side of the box of the joints drawn in the truth (flag > 0), pixels."""
    t = true_kp[true_kp[:, 2] > 0, :2]
    return max(float((t.max(0) - t.min(0)).max()), 1e-6)


def facing_right(row: dict, run: str) -> bool:
    """The run's ``extras.facing`` agrees with the truth's facing_z."""
    return (row[run]["facing"] == "toward") == (row["facing_z"] > 0)


def pck(pred_xy: np.ndarray, true_kp: np.ndarray) -> dict:
    """Per drawn joint (truth flag > 0): distance / longer side of the true joints' box."""
    drawn = true_kp[:, 2] > 0
    d = np.linalg.norm(pred_xy[drawn] - true_kp[drawn, :2], axis=1) / figure_size(true_kp)
    return {"n": int(drawn.sum()), "pck10": int((d < 0.1).sum()), "pck05": int((d < 0.05).sum()),
            "mean_norm_err": float(d.mean())}


def joints_file(path: Path, kp: np.ndarray, size) -> Path:
    """The true joints as the command line's ``--keypoints`` file (drawn joints, confidence 1)."""
    path.write_text(json.dumps({
        "image": {"width": int(size[0]), "height": int(size[1])},
        "keypoints": {n: [float(kp[i, 0]), float(kp[i, 1]), 1.0]
                      for i, n in enumerate(KEYPOINT_NAMES) if kp[i, 2] > 0}}))
    return path


class Runner:
    """The command line's per-image path with the options it parses from ``flags``."""

    def __init__(self, flags: list, scratch: Path):
        self.scratch = scratch
        self.flags = flags

    def __call__(self, image: Path, stem: str, kp_file: Path | None = None):
        argv = [str(image), "--out", str(self.scratch)] + self.flags
        if kp_file is not None:
            argv += ["--keypoints", str(kp_file)]
        args = cli.parse_args(argv)
        options = cli.fit_options(args)
        t0, c0 = time.perf_counter(), time.process_time()
        path = cli.run_one(str(image), cli.joints_file_of(args, 0), self.scratch, options,
                           False, stem, args)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        return read_result(path), wall, cpu


def joint_errors(kp: np.ndarray, true_kp: np.ndarray) -> list:
    """Per joint drawn in the truth: [error, error against the other side's true joint (the
    same joint for the middle ones), confidence], errors normalised as in ``pck``; None for
    a joint not drawn."""
    drawn = true_kp[:, 2] > 0
    size = figure_size(true_kp)
    out = []
    for j in range(len(KEYPOINT_NAMES)):
        if not drawn[j]:
            out.append(None)
            continue
        m = MATE[j] if drawn[MATE[j]] else j
        out.append([round(float(np.linalg.norm(kp[j, :2] - true_kp[j, :2]) / size), 4),
                    round(float(np.linalg.norm(kp[j, :2] - true_kp[m, :2]) / size), 4),
                    round(float(kp[j, 2]), 3)])
    return out


def torso_pitch(joints: np.ndarray) -> float:
    """The pelvis -> neck direction's tilt toward the viewer (degrees; + toward, - away) in
    the viewer frame (y up, z toward the viewer): the lean a drawing's foreshortening hides."""
    t = joints[NECK] - joints[PELVIS]
    return float(np.degrees(np.arctan2(t[2], np.hypot(t[0], t[1]))))


def evaluate(result, wall, cpu, lab: dict, i: int, body, gaps: HandGaps) -> dict:
    gt = lab["joints3d"][i].astype(float)
    pred = result.joints_3d[list(KEYPOINT_SMPLX_INDICES)]
    fac = result.extras.get("facing", {})
    bones = bf.bone_angles(pred, gt)
    row = {"angle": float(bones.mean()), "bones": [round(float(b), 2) for b in bones],
           "joints": joint_errors(np.asarray(result.keypoints, float), lab["keypoints"][i]),
           "pampjpe_mm": 1000 * bf.pa_mpjpe(pred, gt),
           "torso_pitch_error": round(torso_pitch(pred) - torso_pitch(gt), 2),
           "facing": fac.get("value"), "facing_source": fac.get("source"),
           "facing_confidence": fac.get("confidence"), "contacts": len(result.contacts),
           "wall": wall, "cpu": cpu, "timings": result.timings_s,
           "fitted_labels_pck": pck(result.keypoints[:, :2], lab["keypoints"][i]),
           "contacts_detected": result.extras.get("contacts_detected", [])}
    if np.all(np.isfinite(lab["hand_gap"][i])):
        row["hand_gap_fit"], row["hand_depth_fit"] = fitted_hand_gaps(body, gaps, result.smplx,
                                                                      depths=True)
    return row


def run(args, lab, names):
    from sketch2pose_addon.core.image_io import load_image
    from sketch2pose_addon.core.keypoints import SketchNetworks
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    k, n = map(int, args.shard.split("/"))
    done = {r["name"] for r in read_rows(out)}
    todo = [i for i in range(len(names)) if i % n == k and names[i] not in done]
    print(f"shard {k}/{n}: {len(todo)} drawings to fit ({len(done)} rows already in {out})",
          flush=True)
    if not todo:
        return
    flags = ["--threads", str(args.threads)] + (["--no-contacts"] if args.no_contacts else []) \
        + (["--all-contacts"] if args.all_contacts else []) + shlex.split(args.cli)
    scratch = Path(tempfile.mkdtemp(prefix="bench_e2e_"))
    runner = Runner(flags, scratch)
    body = pipeline.get_body()
    gaps = HandGaps(body)
    data = Path(args.data)
    try:                                   # loads everything once (a refused drawing too)
        runner(data / "images" / names[todo[0]], "warmup")
    except InputError:
        pass
    rows_path = out / f"rows_{k}_{n}.jsonl"
    t_all = time.perf_counter()
    for m, i in enumerate(todo):
        name = names[i]
        image = data / "images" / name
        stem = Path(name).stem
        kp = lab["keypoints"][i].astype(float)
        row = {"name": name, "index": i, "view": view_of(lab["yaw_deg"][i]),
               "yaw_deg": float(lab["yaw_deg"][i]), "facing_z": float(lab["facing_z"][i]),
               "style": str(lab["style"][i]), "mesh": int(lab["mesh"][i]),
               "pose_kind": str(lab["pose_kind"][i]),
               "cartoon": int(lab["cartoon"][i]) if "cartoon" in lab else None,
               "hand_gap": [float(x) for x in lab["hand_gap"][i]],
               "load_average": os.getloadavg()[0], "contacts_terms": not args.no_contacts,
               "all_contacts": bool(args.all_contacts)}
        img = load_image(str(image))
        h, w = img.shape[:2]
        det = SketchNetworks.shared().detect(img)          # the network's joints, for PCK
        row["detected_pck"] = pck(det.keypoints[:, :2], kp)
        results = {}
        for run_name in args.runs:
            try:
                kp_file = (None if run_name == "e2e" else
                           joints_file(scratch / f"{stem}.joints.json", kp, (w, h)))
                res, wall, cpu = runner(image, f"{stem}_{run_name}", kp_file)
            except InputError as exc:
                row[run_name] = {"error": str(exc)}
                continue
            results[run_name] = res
            row[run_name] = evaluate(res, wall, cpu, lab, i, body, gaps)
        with rows_path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        if i < args.pictures:
            picture(out / f"pic_{stem}.png", img, results, lab, i, body, row)
        if (m + 1) % 10 == 0 or m + 1 == len(todo):
            el = time.perf_counter() - t_all
            print(f"  {m + 1}/{len(todo)} drawings, {el:.0f} s ({el / (m + 1):.1f} s each), "
                  f"load {os.getloadavg()[0]:.1f}", flush=True)


def picture(path: Path, img, results: dict, lab, i: int, body, row: dict):
    import cv2
    from sketch2pose_addon.core.lbs import batch_rodrigues
    from sketch2pose_addon.core.preview import PANEL, preview_image, render_mesh, rotation_y
    from scipy.spatial.transform import Rotation
    true_px = lab["keypoints"][i, :, :2].astype(float)
    panels = []
    for run_name in RUNS:
        if run_name not in results:
            continue
        im = preview_image(results[run_name], body, image=img, reference_joints_px=true_px)
        r = row[run_name]
        cv2.putText(im, f"{run_name}: bone {r['angle']:.1f} deg, PA-MPJPE {r['pampjpe_mm']:.0f} "
                    f"mm, facing {r['facing']}", (8, PANEL - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 0), 1, cv2.LINE_AA)
        panels.append(im)
    R = lab["view_R"][i].astype(float) @ batch_rodrigues(
        torch.tensor(lab["global_orient"][i])[None].float())[0].numpy()
    go = torch.tensor(Rotation.from_matrix(R).as_rotvec())[None].float()
    with torch.no_grad():
        v, _ = body.contact_forward(go, torch.tensor(lab["body_pose"][i])[None].float(),
                                    betas=torch.tensor(lab["betas"][i])[None].float())
    v = v[0].numpy()
    faces = body.contact_faces.numpy()
    info = np.full((PANEL, PANEL, 3), 255, np.uint8)
    for k, line in enumerate([f"truth {row['name']}", f"view {row['view']}, yaw "
                              f"{row['yaw_deg']:.0f} deg", f"facing_z {row['facing_z']:.2f}",
                              f"style {row['style']}, {row['pose_kind']}",
                              "hand gap cm " + ", ".join(f"{g * 100:.1f}"
                                                         for g in row["hand_gap"])]):
        cv2.putText(info, line, (8, 30 + 22 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1,
                    cv2.LINE_AA)
    panels.append(np.concatenate([info, render_mesh(v, faces, colour=(150, 180, 150)),
                                  render_mesh(v, faces, view=rotation_y(-np.pi / 2),
                                              colour=(150, 180, 150))], 1))
    cv2.imwrite(str(path), np.concatenate(panels, 0))


def read_rows(out: Path) -> list:
    rows = {}
    for p in sorted(Path(out).glob("rows_*.jsonl")):
        for line in p.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                rows[r["name"]] = r
    return list(rows.values())


def _mean(xs, fmt="{:.1f}", scale=1.0):
    xs = [x for x in xs if x is not None]
    return fmt.format(scale * float(np.mean(xs))) if xs else "–"


def _frac(k, n):
    return f"{k}/{n} ({100 * k / n:.0f} %)" if n else "–"


def table(rows: list, args) -> str:
    groups = [(v, [r for r in rows if r["view"] == v]) for v in VIEWS] + [("all", rows)]
    ok = {run: lambda r, run=run: run in r and "error" not in r[run] for run in RUNS}
    load = np.mean([r["load_average"] for r in rows])
    lines = [f"{len(rows)} drawings ({args.data}), contact terms "
             f"{'on' if all(r['contacts_terms'] for r in rows) else 'off'}, {args.threads} torch "
             f"thread(s), load "
             f"average {load:.1f} (1-min, mean over the run)", ""]
    lines += ["| view | n | fitted e2e / exact | bone error e2e (deg), mean / median | exact | "
              "PA-MPJPE e2e (mm) | exact | facing right e2e | exact | back read as away e2e | "
              "exact | PCK@0.1 | PCK@0.05 |", "|" + "---|" * 13]
    for v, rs in groups:
        if not rs:
            continue
        cells = [v, str(len(rs))]
        fitted = {run: [r[run] for r in rs if ok[run](r)] for run in RUNS}
        cells.append(f"{len(fitted['e2e'])} / {len(fitted['exact'])}")
        a = [x["angle"] for x in fitted["e2e"]]
        cells.append(f"{np.mean(a):.1f} / {np.median(a):.1f}" if a else "–")
        cells.append(_mean([x["angle"] for x in fitted["exact"]]))
        for run in RUNS:
            cells.append(_mean([x["pampjpe_mm"] for x in fitted[run]], "{:.0f}"))
        for run in RUNS:
            sc = [r for r in rs if ok[run](r) and abs(r["facing_z"]) >= FACING_MIN]
            good = sum(facing_right(r, run) for r in sc)
            cells.append(_frac(good, len(sc)))
        for run in RUNS:
            back = [r for r in rs if r["view"] == "back" and ok[run](r)]
            cells.append(_frac(sum(r[run]["facing"] == "away" for r in back), len(back))
                         if back else "–")
        nj = sum(r["detected_pck"]["n"] for r in rs)
        cells.append(f"{100 * sum(r['detected_pck']['pck10'] for r in rs) / nj:.1f} %")
        cells.append(f"{100 * sum(r['detected_pck']['pck05'] for r in rs) / nj:.1f} %")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| view | true contacts (hand gap < 2 cm) kept e2e | mean final gap e2e (cm) | "
              "kept exact | mean gap exact (cm) | free hands (> 10 cm) ending in contact e2e | "
              "exact | result contacts e2e, mean (fits with any) | wall s/image e2e | CPU s e2e "
              "| wall s exact | CPU s exact | kept true contacts e2e: hand inside the body, "
              "mean / p90 / max (cm), deeper than 2 cm | suggested, not closed e2e: hands "
              "touching / free (> 10 cm) |", "|" + "---|" * 14]
    for v, rs in groups:
        if not rs:
            continue
        cells = [v]
        for run in RUNS:
            true_c, free = [], []
            for r in rs:
                if not ok[run](r) or "hand_gap_fit" not in r[run]:
                    continue
                for g, f in zip(r["hand_gap"], r[run]["hand_gap_fit"]):
                    if g < CONTACT_M:
                        true_c.append(f)
                    elif g > FREE_M:
                        free.append(f)
            true_c, free = np.array(true_c), np.array(free)
            kept = _frac(int((true_c < CONTACT_M).sum()), len(true_c))
            gap = f"{100 * true_c.mean():.1f}" if len(true_c) else "–"
            false = _frac(int((free < CONTACT_M).sum()), len(free))
            cells += [kept, gap]
            if run == "e2e":
                false_e2e = false
            else:
                cells += [false_e2e, false]
        fe = [r["e2e"] for r in rs if ok["e2e"](r)]
        cells.append(f"{np.mean([x['contacts'] for x in fe]):.2f} "
                     f"({sum(x['contacts'] > 0 for x in fe)}/{len(fe)})" if fe else "–")
        for run in RUNS:
            fr = [r[run] for r in rs if ok[run](r)]
            cells += [_mean([x["wall"] for x in fr], "{:.2f}"),
                      _mean([x["cpu"] for x in fr], "{:.2f}")]
        depth = np.array([d for r in rs if ok["e2e"](r) and "hand_depth_fit" in r["e2e"]
                          for g, f, d in zip(r["hand_gap"], r["e2e"]["hand_gap_fit"],
                                             r["e2e"]["hand_depth_fit"])
                          if g < CONTACT_M and f < CONTACT_M])
        cells.append(f"{100 * depth.mean():.1f} / {100 * np.percentile(depth, 90):.1f} / "
                     f"{100 * depth.max():.1f}, {int((depth > 0.02).sum())}/{len(depth)}"
                     if len(depth) else "–")
        sug = [r["hand_gap"][h] for r in rs if ok["e2e"](r)
               for h in suggested_hands(r["e2e"])]
        cells.append(f"{sum(g < CONTACT_M for g in sug)} / {sum(g > FREE_M for g in sug)}")
        lines.append("| " + " | ".join(cells) + " |")
    lines += gap_table(rows)
    lines += torso_table(rows)
    errors = [(r["name"], run, r[run]["error"]) for r in rows for run in RUNS
              if run in r and not ok[run](r)]
    if errors:
        lines += ["", f"{len(errors)} runs without a result:"]
        lines += [f"- {n} {run}: {e}" for n, run, e in errors[:20]]
    return "\n".join(lines)


def suggested_hands(run: dict) -> list:
    """The hands (0 left, 1 right) in a contact region the fit only suggested (heatmap peak
    under ``contacts.SURE``), each once."""
    return sorted({h for c in run.get("contacts_detected", []) if c.get("suggested")
                   for h, side in enumerate(("left", "right")) if f"{side}_wrist" in c["bones"]})


def _gross_kind(joints: list, j: int) -> str:
    _, err_mate, conf = joints[j]
    m = MATE[j]
    if m != j and err_mate < GROSS and joints[m] is not None:
        mate_err = joints[m][0]
        return "both" if mate_err < GROSS else ("swapped" if joints[m][1] < GROSS else "elsewhere")
    return "elsewhere, sure" if conf >= 0.3 else "elsewhere, unsure"


GAP_KINDS = [("both", "a left/right label on the other side's limb, both labels on one limb"),
             ("swapped", "a left/right pair swapped"),
             ("elsewhere", "on the other side's limb, its mate elsewhere"),
             ("elsewhere, unsure", "elsewhere, confidence < 0.3"),
             ("elsewhere, sure", "elsewhere, confidence >= 0.3")]


def gap_table(rows: list) -> list:
    """Where the e2e bone error exceeds the exact one: per bone (e2e - exact), summed over
    the drawings both runs fitted and divided by their bones, split by the facing and by the
    larger error of each bone's two joints as the fit used them; gross bones (a joint off by
    PCK@0.1 or more) split by what their worse joint's error is."""
    both = [r for r in rows if all(run in r and "bones" in r[run] for run in RUNS)
            and "joints" in r["e2e"]]          # rows of before the per-joint split have none
    if not both:
        return []
    n_all = 17 * len(both)
    gap = {k: [0.0, 0, 0.0, 0.0] for k in ("facing", "< 0.05", "0.05-0.1", ">= 0.1")}
    kinds = {k: [0.0, 0] for k, _ in GAP_KINDS}
    for r in both:
        e, x = np.array(r["e2e"]["bones"]), np.array(r["exact"]["bones"])
        wrong = abs(r["facing_z"]) >= FACING_MIN and not facing_right(r, "e2e")
        joints = r["e2e"]["joints"]
        for b, (ia, ib) in enumerate(BONE_JOINTS):
            if wrong:
                key = "facing"
            else:
                errs = [(joints[j][0], j) for j in (ia, ib) if joints[j] is not None]
                worst, wj = max(errs) if errs else (0.0, ia)
                key = "< 0.05" if worst < 0.05 else "0.05-0.1" if worst < GROSS else ">= 0.1"
                if key == ">= 0.1":
                    k = kinds[_gross_kind(joints, wj)]
                    k[0] += e[b] - x[b]
                    k[1] += 1
            g = gap[key]
            g[0] += e[b] - x[b]
            g[1] += 1
            g[2] += e[b]
            g[3] += x[b]
    total = sum(g[0] for g in gap.values()) / n_all
    lines = ["", f"Where the gap comes from ({len(both)} drawings fitted both ways: e2e "
             f"{np.mean([r['e2e']['angle'] for r in both]):.1f} deg, exact "
             f"{np.mean([r['exact']['angle'] for r in both]):.1f} deg, gap {total:.1f} deg; each "
             f"bone's e2e - exact summed and divided by all {n_all} bones):", "",
             "| bones | n | e2e | exact | share of the gap (deg) |", "|---|---|---|---|---|"]
    names = {"facing": "on drawings whose facing is read wrong",
             "< 0.05": "facing right, both joints within PCK@0.05",
             "0.05-0.1": "facing right, a joint within PCK@0.1 only",
             ">= 0.1": "facing right, a joint off by PCK@0.1 or more"}
    for key, (s, n, se, sx) in gap.items():
        if n:
            lines.append(f"| {names[key]} | {n} | {se / n:.1f} | {sx / n:.1f} | {s / n_all:.2f} |")
    for key, label in GAP_KINDS:
        s, n = kinds[key]
        if n:
            lines.append(f"| &nbsp;&nbsp;its worse joint: {label} | {n} | | | {s / n_all:.2f} |")
    return lines


def torso_table(rows: list) -> list:
    """The torso's tilt toward or away from the viewer, result - truth (``torso_pitch``), for
    the figures of cartoon proportions (big head, short legs) and the others."""
    groups = [("cartoon proportions", [r for r in rows if r.get("cartoon") == 1]),
              ("ordinary proportions", [r for r in rows if r.get("cartoon") == 0]),
              ("all", rows)]
    cells = []
    for label, rs in groups:
        for run in RUNS:
            d = np.array([r[run]["torso_pitch_error"] for r in rs
                          if run in r and "torso_pitch_error" in r[run]])
            if len(d):
                cells.append(f"| {label} | {run} | {len(d)} | {d.mean():+.1f} | "
                             f"{np.abs(d).mean():.1f} | {_frac(int((np.abs(d) <= 5).sum()), len(d))}"
                             f" | {_frac(int((np.abs(d) > 15).sum()), len(d))} |")
    if not cells:                      # rows of before the tilt was kept
        return []
    return ["", "Torso tilt toward (+) or away from (-) the viewer, result - truth "
            "(pelvis -> neck, degrees):", "",
            "| figures | run | n | mean | mean abs | within 5 deg | off by > 15 deg |",
            "|---|---|---|---|---|---|---|"] + cells


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=str(ROOT / "models" / "work" / "e2e_test"))
    ap.add_argument("--n", type=int, default=0, help="only the first N drawings (0: all)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the CLI's --threads)")
    ap.add_argument("--shard", default="0/1", help="k/n: every n-th drawing from the k-th (run "
                    "n processes on one --out, then --merge)")
    ap.add_argument("--merge", action="store_true", help="only the table of every shard's rows")
    ap.add_argument("--no-contacts", action="store_true", help="the CLI's --no-contacts")
    ap.add_argument("--all-contacts", action="store_true", help="the CLI's --all-contacts "
                    "(every found contact closed, the unsure ones too)")
    ap.add_argument("--cli", default="", help="more command-line flags for both runs, "
                    "e.g. '--lambda-f 5'")
    ap.add_argument("--pictures", type=int, default=0, help="pictures of the first K drawings")
    ap.add_argument("--out", default=str(ROOT / "out" / "bench_end_to_end"))
    ap.add_argument("--runs", default=",".join(RUNS), help="which runs: 'e2e,exact' (default), "
                    "'e2e' alone (e.g. a candidate network, set by SKETCH2POSE_MODELS)")
    args = ap.parse_args(argv)
    args.runs = tuple(r for r in RUNS if r in args.runs.split(","))
    if not args.runs:
        ap.error(f"--runs: choose from {', '.join(RUNS)}")
    lab = np.load(Path(args.data) / "labels.npz")
    names = [str(x) for x in lab["name"]]
    if args.n:
        names = names[:args.n]
    if not args.merge:
        run(args, lab, names)
    rows = [r for r in read_rows(Path(args.out)) if r["name"] in set(names)]
    if not rows:
        sys.exit(f"no rows in {args.out}")
    text = table(sorted(rows, key=lambda r: r["index"]), args)
    print("\n" + text)
    if args.merge or args.shard == "0/1":
        (Path(args.out) / "table.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
