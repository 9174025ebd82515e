#!/usr/bin/env python3
"""Correction benchmark: what a depth flip costs and changes, and what the right choices buy.

    OMP_NUM_THREADS=1 .venv/bin/python tests/bench/bench_corrections.py --n 30 --threads 1

Held-out CMU poses from random views ("drawn" joints of ``bench_fit.py``: bone lengths
distorted, directions kept), fitted with the default options. Then, per pose, every drawn limb
bone (upper arms, forearms, thighs, shins) at least 15 degrees out of the screen plane is
flipped with ``corrections.flip_depth`` (warm-started, the final fit only), and measured:

- the re-solve's wall time and CPU time (one thread);
- whether the bone's viewer-z sign flipped;
- the flipped bone's screen-direction change, and the largest change of the other drawn bones;
- a refit after moving one joint 20 px (``resolve`` with the rough stage, as the panel's Refit).

And the artist's oracle: the limbs whose fitted depth disagrees with the truth, set with
``FitOptions(depth=...)`` to the true signs — mean bone-angle error before and after.

Needs models/work/cmu_smplx.npz (``models/prepare_mocap.py``).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "bench"))

from bench_fit import (IMAGE, bone_angle_error, draw_skeleton, load_poses, project,  # noqa: E402
                       random_view, rotation_to_axis_angle)
from sketch2pose_addon.core import corrections as C  # noqa: E402
from sketch2pose_addon.core import readings  # noqa: E402
from sketch2pose_addon.core import pipeline  # noqa: E402
from sketch2pose_addon.core.joint_names import (KEYPOINT_INDEX, KEYPOINT_SMPLX_INDICES,  # noqa: E402
                                                SKETCH_BONES)
from sketch2pose_addon.core.lbs import batch_rodrigues  # noqa: E402
from sketch2pose_addon.core.rough_fit import body_joints  # noqa: E402


def angle_change(a, b):
    return np.abs((np.asarray(b) - np.asarray(a) + 180.0) % 360.0 - 180.0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(ROOT / "models" / "work" / "cmu_smplx.npz"))
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    body = pipeline.get_body()
    go_all, bp_all, _ = load_poses(Path(args.data), args.n, args.seed)
    rng = np.random.default_rng(args.seed + 1)
    flips = {"wall": [], "cpu": [], "flipped": [], "own": [], "others_max": [],
             "others_median": []}
    refit = {"wall": [], "cpu": []}
    oracle = {"before": [], "after": [], "limbs": []}
    for n_pose, (go, bp) in enumerate(zip(go_all, bp_all)):
        R = random_view(rng) @ batch_rodrigues(torch.tensor(go)[None].float())[0].numpy()
        gov = rotation_to_axis_angle(R)
        with torch.no_grad():
            gt22 = body_joints(body, torch.tensor(gov)[None].float(),
                               torch.tensor(bp)[None].float())[0].numpy()
        gt = gt22[list(KEYPOINT_SMPLX_INDICES)]
        gt = gt - gt[KEYPOINT_INDEX["pelvis"]]
        kp = project(draw_skeleton(gt, rng))
        res = pipeline.pose_from_keypoints(kp, IMAGE)
        d0 = readings.screen_directions(res.joints_3d)
        z0 = readings.bone_depths(res.joints_3d)
        for joint in C.LIMB_JOINTS:
            i = readings.BONE_INDEX[joint]
            if abs(z0[i]) < C.AMBIGUOUS_MIN:
                continue
            t0, c0 = time.perf_counter(), time.process_time()
            out = C.flip_depth(res, joint)
            flips["wall"].append(time.perf_counter() - t0)
            flips["cpu"].append(time.process_time() - c0)
            z1 = readings.bone_depths(out.joints_3d)
            change = angle_change(d0, readings.screen_directions(out.joints_3d))
            flips["flipped"].append(np.sign(z1[i]) != np.sign(z0[i]))
            flips["own"].append(change[i])
            others = np.delete(change, i)
            flips["others_max"].append(others.max())
            flips["others_median"].append(np.median(others))
        moved = kp.copy()
        moved[KEYPOINT_INDEX["left_wrist"], 1] += 20.0
        t0, c0 = time.perf_counter(), time.process_time()
        C.resolve(res, keypoints=moved, rough_iterations=None)
        refit["wall"].append(time.perf_counter() - t0)
        refit["cpu"].append(time.process_time() - c0)
        # the oracle: every limb out of the screen set to its true depth sign
        gz = np.array([gt[KEYPOINT_INDEX[b], 2] - gt[KEYPOINT_INDEX[a], 2]
                       for a, b in SKETCH_BONES])
        gl = np.array([np.linalg.norm(gt[KEYPOINT_INDEX[b]] - gt[KEYPOINT_INDEX[a]])
                       for a, b in SKETCH_BONES])
        wrong = {j: ("toward" if gz[readings.BONE_INDEX[j]] > 0 else "away") for j in C.LIMB_JOINTS
                 if abs(gz[readings.BONE_INDEX[j]] / gl[readings.BONE_INDEX[j]]) >= C.AMBIGUOUS_MIN
                 and np.sign(z0[readings.BONE_INDEX[j]]) != np.sign(gz[readings.BONE_INDEX[j]])}
        fit18 = readings.keypoint_joints(res.joints_3d)
        oracle["before"].append(bone_angle_error(fit18, gt))
        if wrong:
            fixed = pipeline.pose_from_keypoints(kp, IMAGE, pipeline.FitOptions(depth=wrong))
            oracle["after"].append(bone_angle_error(readings.keypoint_joints(fixed.joints_3d), gt))
        else:
            oracle["after"].append(oracle["before"][-1])
        oracle["limbs"].append(len(wrong))
        print(f"pose {n_pose + 1}/{len(go_all)}: {len(wrong)} limbs read the wrong way",
              flush=True)
    f = {k: np.asarray(v, float) for k, v in flips.items()}
    print(f"\nflip_depth: {len(f['wall'])} flips of limbs >= 15 deg out of the screen, "
          f"{args.n} poses, {args.threads} thread(s), load average {os.getloadavg()[0]:.1f}")
    print(f"  re-solve wall s: mean {f['wall'].mean():.2f}, median {np.median(f['wall']):.2f}, "
          f"p90 {np.percentile(f['wall'], 90):.2f}, max {f['wall'].max():.2f}; "
          f"CPU s: mean {f['cpu'].mean():.2f}")
    print(f"  depth sign flipped: {f['flipped'].mean() * 100:.0f} %")
    print(f"  flipped bone's screen direction change, deg: mean {f['own'].mean():.1f}, "
          f"median {np.median(f['own']):.1f}, p90 {np.percentile(f['own'], 90):.1f}, "
          f"max {f['own'].max():.1f}")
    print(f"  other bones: median change {np.median(f['others_median']):.1f} deg, largest "
          f"per flip: median {np.median(f['others_max']):.1f}, "
          f"p90 {np.percentile(f['others_max'], 90):.1f}")
    r = {k: np.asarray(v) for k, v in refit.items()}
    print(f"refit (one joint moved 20 px): wall s mean {r['wall'].mean():.2f}, "
          f"max {r['wall'].max():.2f}; CPU s mean {r['cpu'].mean():.2f}")
    o = {k: np.asarray(v, float) for k, v in oracle.items()}
    print(f"oracle depth choices: {int(o['limbs'].sum())} limbs set on "
          f"{int((o['limbs'] > 0).sum())} of {args.n} poses; mean bone error "
          f"{o['before'].mean():.1f} -> {o['after'].mean():.1f} deg")


if __name__ == "__main__":
    main()
