#!/usr/bin/env python3
"""Small pages: the networks' joints on drawings scaled down, framed as before and as now (by
hand).

    PYTHONPATH=. .venv/bin/python tests/bench/bench_small_pages.py --data models/work/e2e_val40
    PYTHONPATH=. .venv/bin/python tests/bench/bench_small_pages.py --data models/work/e2e_test120

Each drawing of ``--data`` (``generate.py --export-dir``: images + labels.npz with the true 2D
joints) is scaled by 1, 0.5 and 0.35 (``INTER_AREA``) and read by ``SketchNetworks.detect``
twice: with the framing as before (``keypoints.FRAMING_MIN_SIDE`` = 0, the ink mask at the
page's own size) and as the product frames it (a page under ``FRAMING_MIN_SIDE`` framed on an
enlarged copy). Printed: PCK@0.1 (a refused figure's joints count as missed) and the figures
found, per scale.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from sketch2pose_addon.core import keypoints  # noqa: E402


def pck(pred: np.ndarray, true_kp: np.ndarray, thr: float = 0.1) -> float:
    vis = true_kp[:, 2] > 0
    ref = max(np.ptp(true_kp[vis, 0]), np.ptp(true_kp[vis, 1]))
    return float((np.linalg.norm(pred[vis, :2] - true_kp[vis, :2], axis=1) < thr * ref).mean())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--n", type=int, default=120)
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    nets = keypoints.SketchNetworks.shared(threads=1)
    lab = np.load(a.data / "labels.npz", allow_pickle=True)
    names = [str(n) for n in lab["name"]][: a.n]
    product = keypoints.FRAMING_MIN_SIDE
    print("| scale | page (longer side, median) | framing | PCK@0.1 | figures found |")
    print("|---|---|---|---|---|")
    for scale in (1.0, 0.5, 0.35):
        for label, side in (("before", 0), ("product", product)):
            keypoints.FRAMING_MIN_SIDE = side
            scores, found, sides = [], 0, []
            for i, name in enumerate(names):
                img = cv2.imread(str(a.data / "images" / name))
                if scale != 1.0:
                    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
                sides.append(max(img.shape[:2]))
                det = nets.detect(img)
                true_kp = lab["keypoints"][i].astype(float).copy()
                true_kp[:, :2] *= scale
                found += bool(det.is_figure)
                scores.append(pck(det.keypoints, true_kp) if det.is_figure else 0.0)
            print(f"| {scale:g} | {int(np.median(sides))} px | {label} | {np.mean(scores):.3f} | "
                  f"{found} of {len(names)} |", flush=True)
    keypoints.FRAMING_MIN_SIDE = product


if __name__ == "__main__":
    main()
