#!/usr/bin/env python3
"""The fit of a figure read with the page turned, end to end (by hand).

    PYTHONPATH=. .venv/bin/python tests/bench/bench_turn_fit.py \\
        --data models/work/e2e_test120 --n 40 --out out/turn_fit

Each drawing of ``--data`` (``generate.py --export-dir``: images + labels.npz with the true 3D
joints) is turned clockwise by 0, 90, 180 and 270 degrees and read by the networks
(``SketchNetworks.detect``, which finds the turn it reads the figure at). Its joints are then
fitted two ways: **turned** (the product, ``pipeline.pose_from_detection``: the fit runs on the
page turned as it was read and the pose is turned back, ``core.page_turn``) and **on the page**
(the same detection fitted on the page as given, as before). Scored: the mean bone-direction
error over the 17 sketch bones against the truth (``bench_fit.bone_angles``, the result turned
back into the drawing's upright frame), per page turn; a refused figure counts as missing.
Writes ``OUT/rows.jsonl`` (a rerun skips what is there) and prints the table.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "bench"))

import bench_fit as bf  # noqa: E402
from sketch2pose_addon.core import page_turn, pipeline  # noqa: E402
from sketch2pose_addon.core.joint_names import KEYPOINT_SMPLX_INDICES  # noqa: E402
from sketch2pose_addon.core.keypoints import SketchNetworks  # noqa: E402

ROTATE = {90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_COUNTERCLOCKWISE}


def error_upright(result, page_turned: int, gt: np.ndarray) -> float:
    """Mean bone error of ``result`` (on a page turned clockwise by ``page_turned``) against
    the upright drawing's true joints: the result is turned back by that angle first."""
    R = page_turn.viewer_rotation(page_turned)
    joints = np.asarray(result.joints_3d, float) @ R.T
    return float(bf.bone_angles(joints[list(KEYPOINT_SMPLX_INDICES)], gt).mean())


def run(args):
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    lab = np.load(args.data / "labels.npz", allow_pickle=True)
    names = [str(n) for n in lab["name"]][: args.n]
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "rows.jsonl"
    done = {(r["name"], r["page_turn"]) for r in map(json.loads, path.open())} \
        if path.exists() else set()
    nets = SketchNetworks.shared(threads=1)
    for i, name in enumerate(names):
        img = cv2.imread(str(args.data / "images" / name))
        gt = lab["joints3d"][i].astype(float)
        for turn in (0, 90, 180, 270):
            if (name, turn) in done:
                continue
            page = img if turn == 0 else cv2.rotate(img, ROTATE[turn])
            row = {"name": name, "page_turn": turn}
            det = nets.detect(page)
            row["read_turn"] = int(det.turn)
            if det.is_figure:
                size = page.shape[1::-1]
                t0 = time.perf_counter()
                row["turned"] = error_upright(pipeline.pose_from_detection(det, size), turn, gt)
                row["turned_s"] = time.perf_counter() - t0
                if det.turn:
                    det.turn = 0                  # the same joints fitted on the page as given
                    row["on_page"] = error_upright(pipeline.pose_from_detection(det, size),
                                                   turn, gt)
                else:
                    row["on_page"] = row["turned"]
            with path.open("a") as f:
                f.write(json.dumps(row) + "\n")
            print(name, row, flush=True)
    return path


def table(path: Path) -> str:
    rows = [json.loads(line) for line in path.open()]
    lines = ["| page turned | drawings | figure read | read at the right turn | bone error, fitted "
             "on the page (deg) | bone error, fitted turned (product) | median change |",
             "|---|---|---|---|---|---|---|"]
    for turn in (0, 90, 180, 270):
        rs = [r for r in rows if r["page_turn"] == turn]
        got = [r for r in rs if "turned" in r]
        right = sum(r["read_turn"] == (360 - turn) % 360 for r in got)
        if not got:
            continue
        a = np.array([r["on_page"] for r in got])
        b = np.array([r["turned"] for r in got])
        lines.append(f"| {turn} | {len(rs)} | {len(got)} | {right} | {a.mean():.2f} | "
                     f"{b.mean():.2f} | {np.median(b - a):+.2f} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--table", action="store_true", help="only the table of OUT/rows.jsonl")
    a = ap.parse_args(argv)
    path = a.out / "rows.jsonl" if a.table else run(a)
    text = table(path)
    (a.out / "table.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
