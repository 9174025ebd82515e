#!/usr/bin/env python3
"""Figures at any in-plane turn: detection on held-out drawings turned by 0, 90, 180 and 270
degrees, with and without the page turns of ``SketchNetworks.detect`` (run by hand).

    .venv/bin/python tests/bench/bench_turns.py --data models/work/e2e_test120 [--n N] \
        [--threads 1] [--out DIR]

The set is a ``models/synth/generate.py --export-dir`` set (whole drawings of held-out clips
with their true 2D joints). Each drawing is turned with ``cv2.rotate`` and its true joints
with it. Per turn: the share of figures found (``is_figure``) and PCK@0.1 / @0.05 of the
joints over all drawings (the joints of a figure the product refuses count as missed) -- once
with ``turns=False`` (the upright reading only) and once as the product reads (``turns=True``:
one plain pass at each of the four turns, the figure read at the turn whose joints come out
strongest, by ``keypoints.TURN_MARGIN`` and at least ``TURN_FLOOR``). Non-figures: the shared drawings' three non-human figures at the four turns, and how
many of them are taken for a figure either way. Printed as a Markdown table and written to
``DIR/turns.md``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from models.eval_drawings import nonhuman_sets  # noqa: E402
from sketch2pose_addon.core.image_io import load_image  # noqa: E402
from sketch2pose_addon.core.keypoints import SketchNetworks  # noqa: E402

ROTATE = {90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_COUNTERCLOCKWISE}


def turn_points(xy: np.ndarray, turn: int, w: int, h: int) -> np.ndarray:
    """Pixel positions of an image w x h after ``cv2.rotate`` by ``turn`` degrees clockwise."""
    x, y = xy[:, 0], xy[:, 1]
    if turn == 90:
        return np.stack([h - 1 - y, x], 1)
    if turn == 180:
        return np.stack([w - 1 - x, h - 1 - y], 1)
    if turn == 270:
        return np.stack([y, w - 1 - x], 1)
    return xy.copy()


def pck_hits(pred: np.ndarray, truth: np.ndarray, thr: float) -> tuple[int, int]:
    drawn = truth[:, 2] > 0
    box = truth[drawn, :2]
    ref = max(np.ptp(box[:, 0]), np.ptp(box[:, 1]), 1.0)
    d = np.linalg.norm(pred[:, :2] - truth[:, :2], axis=1)
    return int(((d <= thr * ref) & drawn).sum()), int(drawn.sum())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--n", type=int)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--model", type=Path)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_turns")
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    nets = SketchNetworks(model_path=a.model, threads=a.threads)
    labels = np.load(a.data / "labels.npz")
    names = [str(n) for n in labels["name"]][:a.n]
    stats = {}      # (turn, turns) -> found, hits10, hits05, total, read turned
    for i, name in enumerate(names):
        img = load_image(a.data / "images" / name)
        h, w = img.shape[:2]
        truth = labels["keypoints"][i].astype(np.float64)
        for turn in (0, 90, 180, 270):
            page = img if turn == 0 else cv2.rotate(img, ROTATE[turn])
            t = truth.copy()
            t[:, :2] = turn_points(truth[:, :2], turn, w, h)
            for turns in (False, True):
                det = nets.detect(page, turns=turns)
                s = stats.setdefault((turn, turns), np.zeros(5))
                h10, tot = pck_hits(det.keypoints, t, 0.1)
                h05, _ = pck_hits(det.keypoints, t, 0.05)
                s += (det.is_figure, h10 * det.is_figure, h05 * det.is_figure, tot, det.turn != 0)
        if (i + 1) % 20 == 0:
            print(f"{i + 1}/{len(names)}", flush=True)
    lines = [f"Held-out drawings `{a.data.name}` ({len(names)}), turned; joints of refused figures "
             "count as missed.", "",
             "| page turned | figures found, upright reading only | found, with the page turns | "
             "PCK@0.1 upright only | PCK@0.1 with turns | PCK@0.05 upright only | PCK@0.05 with turns | "
             "read turned |", "|---|---|---|---|---|---|---|---|"]
    for turn in (0, 90, 180, 270):
        s0, s1 = stats[(turn, False)], stats[(turn, True)]
        n = len(names)
        lines.append(f"| {turn}° | {s0[0] / n:.3f} | {s1[0] / n:.3f} | {s0[1] / s0[3]:.3f} | "
                     f"{s1[1] / s1[3]:.3f} | {s0[2] / s0[3]:.3f} | {s1[2] / s1[3]:.3f} | {int(s1[4])} |")
    taken = {False: 0, True: 0}
    for _, path in nonhuman_sets():
        img = load_image(path)
        for turn in (0, 90, 180, 270):
            page = img if turn == 0 else cv2.rotate(img, ROTATE[turn])
            for turns in (False, True):
                taken[turns] += nets.detect(page, turns=turns).is_figure
    n_neg = 4 * len(nonhuman_sets())
    lines += ["", f"Non-human drawings at four turns ({n_neg} pages): taken for a figure "
              f"{taken[False]} (upright reading only), {taken[True]} (with the page turns)."]
    text = "\n".join(lines) + "\n"
    print(text)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "turns.md").write_text(text)


if __name__ == "__main__":
    main()
