#!/usr/bin/env python3
"""Reference outputs: a fixed set of sketches through the command line, kept to show that a
change of shape left the results as they were (by hand).

    .venv/bin/python tests/bench/reference_outputs.py write   # before the change
    .venv/bin/python tests/bench/reference_outputs.py check   # after it: exit 1 on a difference

The set: the 19 annotated real drawings of ``../shared/data/drawings`` (``SKETCH2POSE_DATA``
overrides the data folder) and the bundled examples, read by the networks; the same drawings
again from given joints (``--keypoints``: a first run's joints, and the shared annotations);
``--quality paper``, ``--mode reprojection`` and ``--no-contacts`` on a few; and the corrections
``--depth``, ``--facing``, ``--swap``, ``--touch`` and ``--all-contacts``. Each run is one
command line call (``--threads 1``). ``write`` stores every result's SMPL-X joints and
parameters (and the joints and facing read) in ``tests/bench/reference_outputs.json``; ``check``
reruns the calls and prints, per run, the largest joint (m) and parameter difference. A result
passes when its joints are within ``--tol`` (1e-5 m) of the stored ones. The joints fed to the
``--keypoints`` runs are stored too, so ``check`` fits to the same ones whatever the networks
read.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = Path(__file__).with_name("reference_outputs.json")
DATA = Path(os.environ.get("SKETCH2POSE_DATA", str(ROOT.parent / "shared" / "data"))) / "drawings"
EXAMPLES = ROOT / "sketch2pose_addon" / "examples"

# the shared annotations' names -> our keypoints (AnimatedDrawings already renames hand/foot
# to wrist/ankle; CharacterGAN's "torso" is the chest); other entries are not sketch joints
LIMBS = ["head", "pelvis", "left_shoulder", "left_elbow", "left_wrist", "right_shoulder",
         "right_elbow", "right_wrist", "left_hip", "left_knee", "left_ankle", "right_hip",
         "right_knee", "right_ankle"]
ANNOTATION_NAMES = {"animated": {n: n for n in LIMBS} | {"neck": "neck"},
                    "lady": {n: n for n in LIMBS} | {"torso": "spine"}}


def drawings() -> dict:
    """Sketch id -> (image path, annotation kind or None)."""
    items = {f"char{i}": (DATA / "animated_drawings" / f"char{i}" / "texture.png", "animated")
             for i in range(1, 5)}
    for p in sorted((DATA / "charactergan_lady").glob("*.png")):
        items[f"lady_{p.stem}"] = (p, "lady")
    items["example_char1"] = (EXAMPLES / "char1.png", None)
    items["example_hand_on_hip"] = (EXAMPLES / "hand_on_hip.png", None)
    return items


LADY = ["lady_0001", "lady_0030", "lady_0060", "lady_0090", "lady_0120"]
# (run name, sketch ids ("*" = all), command line options, joints given: None (the networks),
# "network" (the plain run's joints) or "annotation" (the shared annotations))
RUNS = [
    ("networks", "*", [], None),
    ("joints_from_networks", ["char1", "char3", "lady_0010", "lady_0075", "example_char1"],
     [], "network"),
    ("joints_from_annotations", ["char2", "char4", "lady_0020", "lady_0050", "lady_0105"],
     [], "annotation"),
    ("quality_paper", ["example_char1", "example_hand_on_hip", "lady_0040"],
     ["--quality", "paper"], None),
    ("reprojection", ["char1", "lady_0070"], ["--mode", "reprojection"], None),
    ("no_contacts", ["example_hand_on_hip", "lady_0080"], ["--no-contacts"], None),
    ("all_contacts", ["example_hand_on_hip", "lady_0100"], ["--all-contacts"], None),
    ("depth", ["example_char1", "lady_0001"],
     ["--depth", "left_wrist=toward", "--depth", "right_knee=away"], None),
    ("facing_away", ["char2", "lady_0030"], ["--facing", "away"], None),
    ("swap_arms", ["lady_0060"], ["--swap", "arms"], None),
    ("swap_legs", ["char3"], ["--swap", "legs"], None),
    ("touch", ["example_char1", "lady_0090"], ["--touch", "left:pelvis"], None),
    ("touch_hands_paper", ["lady_0120"],
     ["--touch", "right:left_wrist", "--quality", "paper"], None),
    ("joints_depth_facing", ["char1", "lady_0010"],
     ["--depth", "right_elbow=away", "--facing", "toward"], "network"),
]

SMPLX_KEYS = ("global_orient", "body_pose", "left_hand_pose", "right_hand_pose", "jaw_pose",
              "leye_pose", "reye_pose", "betas", "transl")


def joints_file(kp: dict, size, path: Path) -> Path:
    path.write_text(json.dumps({"image": {"width": size[0], "height": size[1]},
                                "keypoints": kp}))
    return path


def annotation_joints(image: Path, kind: str) -> tuple[dict, tuple]:
    d = json.loads(Path(str(image) + ".json").read_text())
    names = ANNOTATION_NAMES[kind]
    kp = {names[k]: [float(v[0]), float(v[1]), 1.0] for k, v in d["keypoints"].items()
          if k in names and v is not None}
    return kp, (int(d["width"]), int(d["height"]))


def run_cli(images: list, flags: list, out: Path, keypoints: list | None) -> float:
    cmd = [sys.executable, "-m", "sketch2pose_addon.cli", *map(str, images), "--out", str(out),
           "--threads", "1", *flags]
    for k in keypoints or ():
        cmd += ["--keypoints", str(k)]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if done.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(cmd)}: exit {done.returncode}\n{done.stderr}")
    for line in done.stderr.splitlines():
        print(f"    {line}")
    return time.perf_counter() - t0


def read_result(path: Path) -> dict | None:
    if not path.exists():
        return None
    d = json.loads(path.read_text())
    extras = d.get("extras") or {}
    return {"joints_3d": [[round(float(x), 8) for x in d["joints_3d"][n]] for n in d["joints_3d"]],
            "smplx": {k: [round(float(x), 8) for x in d["smplx"][k]] for k in SMPLX_KEYS},
            "keypoints": d["keypoints"],
            "facing": (extras.get("facing") or {}).get("value"),
            "contacts": len(d.get("contacts") or [])}


def run_all(given: dict | None) -> tuple[dict, dict]:
    """Every run of RUNS. ``given``: the joints for the ``network`` runs (from the reference);
    None: from this call's ``networks`` run. Returns (results, joints given)."""
    sketches = drawings()
    missing = [str(p) for p, _ in sketches.values() if not p.exists()]
    if missing:
        raise SystemExit(f"missing drawings: {', '.join(missing)}")
    results, inputs = {}, dict(given or {})
    with tempfile.TemporaryDirectory(prefix="s2p_reference_") as tmp:
        tmp = Path(tmp)
        for name, ids, flags, source in RUNS:
            ids = list(sketches) if ids == "*" else ids
            out = tmp / name
            kp_files = None
            if source is not None:
                kp_files = []
                for sid in ids:
                    key = f"{source}:{sid}"
                    if key not in inputs:
                        if source == "network":
                            inputs[key] = {"keypoints": results["networks"][sid]["keypoints"],
                                           "size": image_size(tmp / "networks" / f"{sid}.json")}
                        else:
                            kp, size = annotation_joints(*sketches[sid])
                            inputs[key] = {"keypoints": kp, "size": list(size)}
                    entry = inputs[key]
                    kp_files.append(joints_file(entry["keypoints"], entry["size"],
                                                tmp / f"{name}_{sid}.joints.json"))
            # one output name per sketch id: link each image under its id
            links = []
            (tmp / "images").mkdir(exist_ok=True)
            for sid in ids:
                src = sketches[sid][0]
                link = tmp / "images" / f"{sid}{src.suffix}"
                if not link.exists():
                    link.symlink_to(src)
                links.append(link)
            wall = run_cli(links, flags, out, kp_files)
            results[name] = {sid: read_result(out / f"{sid}.json") for sid in ids}
            print(f"  {name}: {len(ids)} sketch(es), {wall:.1f} s")
    return results, inputs


def image_size(result_json: Path) -> list:
    d = json.loads(result_json.read_text())["image"]
    return [d["width"], d["height"]]


def write() -> int:
    results, inputs = run_all(None)
    REFERENCE.write_text(json.dumps({"command": "tests/bench/reference_outputs.py write",
                                     "runs": results, "joints_given": inputs}, indent=0) + "\n")
    n = sum(len(r) for r in results.values())
    failed = sum(v is None for r in results.values() for v in r.values())
    print(f"wrote {REFERENCE.relative_to(ROOT)}: {len(results)} runs, {n} results "
          f"({failed} without a result)")
    return 0


def largest(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))))


def check(tol: float) -> int:
    ref = json.loads(REFERENCE.read_text())
    results, _ = run_all(ref["joints_given"])
    print(f"\n| run | results | max joint diff (m) | max parameter diff | same joints read |")
    print("|---|---|---|---|---|")
    worst, bad, count = 0.0, [], 0
    for name, per_id in ref["runs"].items():
        dj, dp, same_kp = 0.0, 0.0, True
        for sid, want in per_id.items():
            got = results.get(name, {}).get(sid)
            count += 1
            if (want is None) != (got is None):
                bad.append(f"{name}/{sid}: result {'missing' if got is None else 'new'}")
                continue
            if want is None:
                continue
            j = largest(want["joints_3d"], got["joints_3d"])
            p = max(largest(want["smplx"][k], got["smplx"][k]) for k in SMPLX_KEYS)
            k = largest([want["keypoints"][n] for n in want["keypoints"]],
                        [got["keypoints"][n] for n in want["keypoints"]])
            same_kp &= k <= 1e-3 and want["facing"] == got["facing"] \
                and want["contacts"] == got["contacts"]
            dj, dp = max(dj, j), max(dp, p)
            if j > tol:
                bad.append(f"{name}/{sid}: joints differ by {j:.2e} m")
        worst = max(worst, dj)
        print(f"| {name} | {len(per_id)} | {dj:.1e} | {dp:.1e} | {'yes' if same_kp else 'NO'} |")
    print(f"\n{count} results in {len(ref['runs'])} runs; largest joint difference "
          f"{worst:.2e} m (tolerance {tol:g} m)")
    for line in bad:
        print(f"DIFFERENT: {line}")
    return 1 if bad else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mode", choices=("write", "check"))
    ap.add_argument("--tol", type=float, default=1e-5, help="joint tolerance in metres")
    args = ap.parse_args(argv)
    return write() if args.mode == "write" else check(args.tol)


if __name__ == "__main__":
    sys.exit(main())
