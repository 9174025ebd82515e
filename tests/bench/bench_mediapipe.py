#!/usr/bin/env python3
"""Our limbs against a photo model's, on the same rendered drawings (run by hand).

MediaPipe Pose (``mediapipe==0.10.14``, whose wheel bundles its "full" model; not a dependency
of the product: install it in a separate environment) runs on every drawing of an end-to-end
set (``models/synth/generate.py --export-dir``) and its 3D world landmarks (hip-centred, camera
axes) give the eight limbs' directions: upper arms, forearms, thighs, shins. Each is compared
with the truth in the viewer frame (x right, y up, z toward the viewer), as
``bench_end_to_end.py`` compares the product's sketch bones; the product's own errors for the
same limbs come from that benchmark's rows (``--rows``: its ``--out`` folder).

    python -m venv /tmp/mpvenv && /tmp/mpvenv/bin/pip install mediapipe==0.10.14
    /tmp/mpvenv/bin/python tests/bench/bench_mediapipe.py --data models/work/e2e_shaded_test \
        --rows out/shaded_test [--out out/mediapipe_shaded_test.json]

Reported per view (front: |yaw| <= 50 deg, back: >= 130, side: the rest): how many drawings
MediaPipe finds a figure in, its mean limb error there, ours on the same drawings, ours on all.
"""
from __future__ import annotations

import argparse
import glob
import json
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from sketch2pose_addon.core.joint_names import KEYPOINT_INDEX, SKETCH_BONES  # noqa: E402

LIMBS = [("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
         ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
         ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
         ("right_hip", "right_knee"), ("right_knee", "right_ankle")]
# MediaPipe Pose landmark indices (the person's own sides, as ours)
MP_INDEX = {"left_shoulder": 11, "right_shoulder": 12, "left_elbow": 13, "right_elbow": 14,
            "left_wrist": 15, "right_wrist": 16, "left_hip": 23, "right_hip": 24,
            "left_knee": 25, "right_knee": 26, "left_ankle": 27, "right_ankle": 28}
LIMB_BONE = [SKETCH_BONES.index(limb) for limb in LIMBS]


def angle_deg(a, b):
    a = a / (np.linalg.norm(a) + 1e-12)
    b = b / (np.linalg.norm(b) + 1e-12)
    return float(np.degrees(np.arccos(np.clip(a @ b, -1, 1))))


def view_of(yaw):
    y = abs(float(yaw))
    return "front" if y <= 50 else ("back" if y >= 130 else "side")


def run_mediapipe(data: Path):
    import mediapipe as mp
    lab = np.load(data / "labels.npz", allow_pickle=True)
    out = []
    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1) as pose:
        for i, name in enumerate(lab["name"]):
            img = cv2.imread(str(data / "images" / str(name)))
            res = pose.process(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
            row = {"name": str(name), "view": view_of(lab["yaw_deg"][i]), "found": False}
            if res.pose_world_landmarks is not None:
                lm = res.pose_world_landmarks.landmark
                # MediaPipe world: x right, y down, z away from the camera -> viewer frame
                P = {k: np.array([lm[j].x, -lm[j].y, -lm[j].z]) for k, j in MP_INDEX.items()}
                T = lab["joints3d"][i]
                row["found"] = True
                row["limbs"] = [angle_deg(P[b] - P[a], T[KEYPOINT_INDEX[b]] - T[KEYPOINT_INDEX[a]])
                                for a, b in LIMBS]
            out.append(row)
    return out


def ours(rows_dir: Path):
    """name -> the product's eight limb errors (the e2e run of bench_end_to_end's rows)."""
    got = {}
    for f in glob.glob(str(rows_dir / "rows_*.jsonl")):
        for line in open(f):
            r = json.loads(line)
            e = r.get("e2e", {})
            if "bones" in e:
                got[r["name"]] = [e["bones"][k] for k in LIMB_BONE]
    return got


def table(mp_rows, our):
    lines = ["| view | drawings | MediaPipe finds a figure | MediaPipe limbs (deg) | ours, same drawings "
             "| ours, all fitted |", "|---|---|---|---|---|---|"]
    for view in ("front", "side", "back", "all"):
        rs = [r for r in mp_rows if view == "all" or r["view"] == view]
        found = [r for r in rs if r["found"]]
        both = [r for r in found if r["name"] in our]
        mine = [our[r["name"]] for r in rs if r["name"] in our]
        mp_err = np.mean([np.mean(r["limbs"]) for r in both]) if both else float("nan")
        our_same = np.mean([np.mean(our[r["name"]]) for r in both]) if both else float("nan")
        our_all = np.mean([np.mean(m) for m in mine]) if mine else float("nan")
        lines.append(f"| {view} | {len(rs)} | {len(found)} | {mp_err:.1f} | {our_same:.1f} | "
                     f"{our_all:.1f} ({len(mine)}) |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True, help="an end-to-end set (images/, labels.npz)")
    ap.add_argument("--rows", type=Path, required=True, help="bench_end_to_end.py's --out folder")
    ap.add_argument("--out", type=Path, help="also write MediaPipe's rows here (JSON); read back "
                    "when it exists, so the product's rows can be compared again without rerunning")
    a = ap.parse_args(argv)
    if a.out and a.out.exists():
        mp_rows = json.loads(a.out.read_text())
    else:
        mp_rows = run_mediapipe(a.data)
        if a.out:
            a.out.parent.mkdir(parents=True, exist_ok=True)
            a.out.write_text(json.dumps(mp_rows))
    print(f"{a.data} against {a.rows}\n")
    print(table(mp_rows, ours(a.rows)))


if __name__ == "__main__":
    main()
