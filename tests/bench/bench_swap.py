#!/usr/bin/env python3
"""Swapped limbs on held-out rendered drawings, and what Swap Arms / Swap Legs gives (by hand).

    PYTHONPATH=. .venv/bin/python tests/bench/bench_swap.py --data models/work/e2e_test \
        --rows out/e2e_test_s9600_r90 [--out DIR] [--threads 1]

``--rows``: a ``bench_end_to_end.py`` output folder on the same set (its e2e bone errors are the
"before"). For each drawing the keypoint network's joints (``SketchNetworks.detect``) are
compared with the true ones: a pair (arms = elbows + wrists, legs = knees + ankles + toes) is
**swapped** when exchanging the two sides' labels halves their summed distance to the truth and
gains more than a tenth of the figure's size. Each swapped pair is then fitted through the
command line's path with ``--swap arms`` / ``--swap legs`` (the fit as read, then
``corrections.swap_sides``, as the panel's button) and scored as ``bench_end_to_end`` scores.
Writes ``DIR/swap_rows.jsonl`` and prints the summary per view.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "bench"))

import bench_end_to_end as be  # noqa: E402
from sketch2pose_addon.core import readings as R  # noqa: E402
from sketch2pose_addon.core import pipeline  # noqa: E402
from sketch2pose_addon.core.image_io import load_image  # noqa: E402
from sketch2pose_addon.core.joint_names import KEYPOINT_INDEX  # noqa: E402
from sketch2pose_addon.core.keypoints import SketchNetworks  # noqa: E402


def swapped_pairs(det_kp: np.ndarray, true_kp: np.ndarray) -> list:
    """The limb pairs ("arms", "legs") whose detected labels are the other way round."""
    drawn = true_kp[:, 2] > 0
    size = float(np.ptp(true_kp[drawn, :2], axis=0).max())
    out = []
    for limbs, joints in R.SWAP_JOINTS.items():
        own = other = 0.0
        for j in joints:
            a, b = KEYPOINT_INDEX["left_" + j], KEYPOINT_INDEX["right_" + j]
            if not (drawn[a] and drawn[b]):
                break
            own += np.hypot(*(det_kp[a, :2] - true_kp[a, :2])) + np.hypot(
                *(det_kp[b, :2] - true_kp[b, :2]))
            other += np.hypot(*(det_kp[a, :2] - true_kp[b, :2])) + np.hypot(
                *(det_kp[b, :2] - true_kp[a, :2]))
        else:
            if other < 0.5 * own and own - other > 0.1 * size:
                out.append(limbs)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--rows", required=True, help="bench_end_to_end.py output folder")
    ap.add_argument("--out", default=None, help="default: the --rows folder")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    data, out = Path(args.data), Path(args.out or args.rows)
    lab = dict(np.load(data / "labels.npz", allow_pickle=True))
    rows = {r["index"]: r for r in be.read_rows(Path(args.rows))}
    body = pipeline.get_body()
    gaps = be.HandGaps(body)
    scratch = Path(tempfile.mkdtemp(prefix="bench_swap_"))
    found, n = [], 0
    for i, name in enumerate(lab["name"]):
        r = rows.get(i)
        if r is None or "angle" not in r.get("e2e", {}):
            continue
        n += 1
        det = SketchNetworks.shared().detect(load_image(str(data / "images" / str(name))))
        for limbs in swapped_pairs(det.keypoints, lab["keypoints"][i].astype(float)):
            runner = be.Runner(["--threads", str(args.threads), "--swap", limbs], scratch)
            res, wall, cpu = runner(data / "images" / str(name), f"{i}_{limbs}")
            ev = be.evaluate(res, wall, cpu, lab, i, body, gaps)
            found.append({"index": i, "limbs": limbs, "view": r["view"],
                          "before": r["e2e"]["angle"], "after": ev["angle"],
                          "exact": (r.get("exact") or {}).get("angle"), "wall": wall})
            print(json.dumps(found[-1]), flush=True)
    with (out / "swap_rows.jsonl").open("w") as f:
        for x in found:
            f.write(json.dumps(x) + "\n")
    print(f"{n} drawings, {len(found)} swapped pairs "
          f"(arms {sum(x['limbs'] == 'arms' for x in found)}, "
          f"legs {sum(x['limbs'] == 'legs' for x in found)})")
    for view in ("front", "side", "back", None):
        sub = [x for x in found if view is None or x["view"] == view]
        if not sub:
            continue
        b = np.array([x["before"] for x in sub])
        a = np.array([x["after"] for x in sub])
        print(f"{view or 'all':>5}: n {len(sub)}, bone error {b.mean():.1f} -> {a.mean():.1f} deg "
              f"after one swap; better by > 1 deg {int((a < b - 1).sum())}, "
              f"worse {int((a > b + 1).sum())}")


if __name__ == "__main__":
    main()
