#!/usr/bin/env python3
"""Our limbs against a photo model's, on the same rendered drawings (run by hand).

MediaPipe Pose (``mediapipe==0.10.14``, whose wheel bundles its "full" model; not a dependency
of the product: install it in a separate environment) runs on every drawing of an end-to-end
set (``models/synth/generate.py --export-dir``); its 3D world landmarks (hip-centred, camera
axes) are written as our 18 keypoints in the viewer frame (x right, y up, z toward the viewer;
NaN for the joints it has no landmark for). The scoring step, in the product's environment,
compares its eight limbs (upper arms, forearms, thighs, shins) with the truth as
``bench_end_to_end.py`` compares the product's sketch bones (``bench_fit.bone_angles``), beside
the product's own errors for the same limbs from that benchmark's rows (``--rows``).

    python -m venv /tmp/mpvenv && /tmp/mpvenv/bin/pip install mediapipe==0.10.14
    /tmp/mpvenv/bin/python tests/bench/bench_mediapipe.py --detect --data models/work/e2e_shaded_test \
        --mediapipe out/mediapipe_shaded_test.json
    PYTHONPATH=. .venv/bin/python tests/bench/bench_mediapipe.py --data models/work/e2e_shaded_test \
        --mediapipe out/mediapipe_shaded_test.json --rows out/shaded_test

Reported per view (front: |yaw| <= 50 deg, back: >= 130, side: the rest): how many drawings
MediaPipe finds a figure in, its mean limb error there, ours on the same drawings, ours on all.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "bench"))

from sketch2pose_addon.core.joint_names import KEYPOINT_INDEX, KEYPOINT_NAMES, SKETCH_BONES  # noqa: E402

LIMBS = [("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
         ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
         ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
         ("right_hip", "right_knee"), ("right_knee", "right_ankle")]
LIMB_BONE = [SKETCH_BONES.index(limb) for limb in LIMBS]
# MediaPipe Pose landmark indices (the person's own sides, as ours)
MP_INDEX = {"left_shoulder": 11, "right_shoulder": 12, "left_elbow": 13, "right_elbow": 14,
            "left_wrist": 15, "right_wrist": 16, "left_hip": 23, "right_hip": 24,
            "left_knee": 25, "right_knee": 26, "left_ankle": 27, "right_ankle": 28}


def detect(data: Path) -> list:
    """Per drawing: its name and MediaPipe's joints as our 18 keypoints (viewer frame, NaN
    where it has none), or None where it finds no figure."""
    import mediapipe as mp
    lab = np.load(data / "labels.npz", allow_pickle=True)
    out = []
    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1) as pose:
        for name in lab["name"]:
            img = cv2.imread(str(data / "images" / str(name)))
            res = pose.process(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
            joints = None
            if res.pose_world_landmarks is not None:
                lm = res.pose_world_landmarks.landmark
                joints = np.full((len(KEYPOINT_NAMES), 3), np.nan)
                for k, j in MP_INDEX.items():
                    # MediaPipe world: x right, y down, z away from the camera
                    joints[KEYPOINT_INDEX[k]] = (lm[j].x, -lm[j].y, -lm[j].z)
                joints = joints.tolist()
            out.append({"name": str(name), "joints": joints})
    return out


def table(data: Path, mp_rows: list, rows_dir: Path) -> str:
    from bench_end_to_end import read_rows, view_of
    from bench_fit import bone_angles
    lab = np.load(data / "labels.npz", allow_pickle=True)
    index = {str(n): i for i, n in enumerate(lab["name"])}
    view = {r["name"]: view_of(lab["yaw_deg"][index[r["name"]]]) for r in mp_rows}
    with np.errstate(invalid="ignore"):     # the bones MediaPipe has no joints for: NaN
        theirs = {r["name"]: float(bone_angles(np.array(r["joints"]),
                                               lab["joints3d"][index[r["name"]]])[LIMB_BONE].mean())
                  for r in mp_rows if r["joints"] is not None}
    ours = {r["name"]: float(np.mean([r["e2e"]["bones"][k] for k in LIMB_BONE]))
            for r in read_rows(rows_dir) if "bones" in r.get("e2e", {})}
    lines = ["| view | drawings | MediaPipe finds a figure | MediaPipe limbs (deg) | ours, same drawings "
             "| ours, all fitted |", "|---|---|---|---|---|---|"]
    for v in ("front", "side", "back", "all"):
        names = [r["name"] for r in mp_rows if v == "all" or view[r["name"]] == v]
        both = [n for n in names if n in theirs and n in ours]
        mine = [ours[n] for n in names if n in ours]
        lines.append(f"| {v} | {len(names)} | {sum(n in theirs for n in names)} | "
                     f"{np.mean([theirs[n] for n in both]):.1f} | {np.mean([ours[n] for n in both]):.1f} | "
                     f"{np.mean(mine):.1f} ({len(mine)}) |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True, help="an end-to-end set (images/, labels.npz)")
    ap.add_argument("--mediapipe", type=Path, required=True, help="MediaPipe's joints (JSON): "
                    "written with --detect, read otherwise")
    ap.add_argument("--detect", action="store_true", help="run MediaPipe (its own environment)")
    ap.add_argument("--rows", type=Path, help="bench_end_to_end.py's --out folder (scoring)")
    a = ap.parse_args(argv)
    if a.detect:
        a.mediapipe.parent.mkdir(parents=True, exist_ok=True)
        a.mediapipe.write_text(json.dumps(detect(a.data)))
        print(f"wrote {a.mediapipe}")
        return
    if a.rows is None:
        ap.error("--rows is needed to score (or --detect to run MediaPipe)")
    print(f"{a.data} against {a.rows}\n")
    print(table(a.data, json.loads(a.mediapipe.read_text()), a.rows))


if __name__ == "__main__":
    main()
