#!/usr/bin/env python3
"""Pose-core benchmark: held-out CMU poses, projected orthographically from random views.

    .venv/bin/python tests/bench/bench_fit.py                 # 200 poses, 2 threads
    .venv/bin/python tests/bench/bench_fit.py --n 40 --speed 0 # quick look

Variants of the 2D input: "exact" (orthographic projection of the 18 keypoints), "drawn"
(each sketch bone's length scaled by a log-normal factor, sigma 0.15, the head bone enlarged
1.5x, then projected: the bone directions are those of the pose, the proportions are not — the
paper's "drawn foreshortening is unreliable" case) and "noisy" (the exact joints placed as a
detector does: ``detect_noise``, Gaussian 10 px per axis — median 11.8 px, 3 % of the figure —
5 % gross outliers of 40-100 px, confidences that only partly flag them; fitted as the product
fits the network's joints (``FitOptions.keypoint_noise``, the same for given joints); "noisy-c1": every confidence 1). Each is fitted by the full method
(Eq. 4) and by --mode reprojection (Eq. 1 only); reported: mean bone-direction angle error
(degrees, 17 sketch bones, viewer frame) and PA-MPJPE (mm, the 18 keypoint joints, similarity
Procrustes) against the ground-truth pose, and seconds per fit. Also times the "paper"
quality (full-mesh contacts) beside "fast" on a pose with a synthetic self-contact, and
writes preview pictures (input joints red, ground truth green, fit blue) for a few cases.

Needs models/work/cmu_smplx.npz (``models/prepare_mocap.py``; held-out split by clip).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from sketch2pose_addon.core import pipeline  # noqa: E402
from sketch2pose_addon.core.joint_names import (KEYPOINT_INDEX, KEYPOINT_SMPLX_INDICES,  # noqa: E402
                                                SKETCH_BONES)
from sketch2pose_addon.core.lbs import batch_rodrigues  # noqa: E402
from sketch2pose_addon.core.rough_fit import body_joints  # noqa: E402

IMAGE = (512, 512)
PX_PER_M = 230.0       # a 1.7 m figure spans ~390 px


def rotation_to_axis_angle(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(R).as_rotvec()


def random_view(rng) -> np.ndarray:
    """A viewer rotation: any heading, elevation within +-25 deg, roll within +-8 deg."""
    from scipy.spatial.transform import Rotation
    yaw = rng.uniform(-np.pi, np.pi)
    pitch = np.radians(rng.uniform(-25, 25))
    roll = np.radians(rng.uniform(-8, 8))
    return Rotation.from_euler("zxy", [roll, pitch, yaw]).as_matrix()


def draw_skeleton(joints18: np.ndarray, rng, sigma=0.15, head=1.5) -> np.ndarray:
    """Rebuild the 18 keypoints with each sketch bone's length scaled (directions kept)."""
    out = joints18.copy()
    for a, b in SKETCH_BONES:          # parents come before children in SKETCH_BONES
        ia, ib = KEYPOINT_INDEX[a], KEYPOINT_INDEX[b]
        k = np.exp(rng.normal(0.0, sigma)) * (head if b == "head" else 1.0)
        out[ib] = out[ia] + k * (joints18[ib] - joints18[ia])
    return out


NOISE_PX = 10.0        # per-axis sigma: median joint error 11.8 px, 2.6 % of a 1.7 m figure
OUTLIER_P = 0.05       # share of joints misplaced far (40-100 px) by the detector


def detect_noise(kp: np.ndarray, rng, sigma=NOISE_PX, outlier_p=OUTLIER_P) -> np.ndarray:
    """Keypoints as a detector returns them: Gaussian placement noise, a few gross outliers,
    and confidences that only partly tell them apart (inliers U(0.5, 1), outliers U(0.1, 0.7),
    so some outliers are confident and below 0.15 one is dropped as the pipeline does)."""
    out = kp.copy()
    n = len(kp)
    out[:, :2] += rng.normal(0.0, sigma, (n, 2))
    bad = rng.random(n) < outlier_p
    ang = rng.uniform(0, 2 * np.pi, n)
    r = rng.uniform(40.0, 100.0, n)
    out[bad, 0] += r[bad] * np.cos(ang[bad])
    out[bad, 1] += r[bad] * np.sin(ang[bad])
    out[:, 2] = np.where(bad, rng.uniform(0.1, 0.7, n), rng.uniform(0.5, 1.0, n))
    return out


def project(joints_viewer: np.ndarray) -> np.ndarray:
    c = np.array(IMAGE) / 2.0
    kp = np.ones((len(joints_viewer), 3))
    kp[:, 0] = c[0] + joints_viewer[:, 0] * PX_PER_M
    kp[:, 1] = c[1] - joints_viewer[:, 1] * PX_PER_M
    return kp


def bone_angles(pred18: np.ndarray, gt18: np.ndarray) -> np.ndarray:
    """3D angle (degrees) between each of the 17 sketch bones and its truth."""
    pa = [KEYPOINT_INDEX[a] for a, _ in SKETCH_BONES]
    ch = [KEYPOINT_INDEX[b] for _, b in SKETCH_BONES]
    a, b = pred18[ch] - pred18[pa], gt18[ch] - gt18[pa]
    c = (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) + 1e-12)
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def bone_angle_error(pred18: np.ndarray, gt18: np.ndarray) -> float:
    return float(bone_angles(pred18, gt18).mean())


def pa_mpjpe(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean joint error (same units as gt) after the best similarity transform of pred."""
    mp, mg = pred.mean(0), gt.mean(0)
    p, g = pred - mp, gt - mg
    U, S, Vt = np.linalg.svd(p.T @ g)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.diag([1, 1, d])
    R = U @ D @ Vt
    scale = (S * np.diag(D)).sum() / (p ** 2).sum()
    aligned = scale * p @ R + mg
    return float(np.linalg.norm(aligned - gt, axis=-1).mean())


def load_poses(path: Path, n: int, seed: int):
    d = np.load(path)
    sel = np.nonzero(d["heldout"] & (d["kind"] == "cmu"))[0]
    if len(sel) < n:
        print(f"note: only {len(sel)} held-out CMU poses in {path}", file=sys.stderr)
    rng = np.random.default_rng(seed)
    sel = rng.choice(sel, size=min(n, len(sel)), replace=False)
    return d["global_orient"][sel], d["body_pose"][sel], sel


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(ROOT / "models" / "work" / "cmu_smplx.npz"))
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--quality", default="fast", choices=("fast", "paper"))
    ap.add_argument("--pictures", type=int, default=4)
    ap.add_argument("--speed", type=int, default=10, help="fits for the fast/paper timing")
    ap.add_argument("--out", default=str(ROOT / "out" / "bench_fit"))
    ap.add_argument("--variants", default="exact,drawn,noisy",
                    help="exact, drawn, noisy (detector-like joint noise with confidences), "
                         "noisy-c1 (the same joints, every confidence 1)")
    ap.add_argument("--methods", default="full,full-paper-f,reprojection")
    ap.add_argument("--no-lifter", action="store_true")
    ap.add_argument("--shard", default="0/1", help="k/n: fit every n-th pose from the k-th "
                    "(run n processes, then --merge)")
    ap.add_argument("--speed-only", action="store_true", help="only the fast/paper timing")
    ap.add_argument("--merge", type=int, default=0, help="print the table of n shards")
    ap.add_argument("--paper-f-every", type=int, default=4,
                    help="also fit every k-th pose with the paper's cubic f (0: never)")
    ap.add_argument("--lifter", help="lifter weights other than the installed ones")
    ap.add_argument("--prior", help="pose prior weights other than the installed ones")
    args = ap.parse_args()
    if args.lifter:
        from sketch2pose_addon.core.prior import load_lifter
        lifter = load_lifter(args.lifter)
        pipeline.get_lifter = lambda: lifter
    if args.prior:
        from sketch2pose_addon.core.prior import load_prior
        prior = load_prior(args.prior)
        pipeline.get_prior = lambda: prior
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    body = pipeline.get_body()
    go_all, bp_all, ids = load_poses(Path(args.data), args.n, args.seed)
    rng = np.random.default_rng(args.seed + 1)
    rng_noise = np.random.default_rng(args.seed + 2)
    cases = []
    for go, bp in zip(go_all, bp_all):
        R = random_view(rng) @ batch_rodrigues(torch.tensor(go)[None].float())[0].numpy()
        gov = rotation_to_axis_angle(R)
        with torch.no_grad():
            j = body_joints(body, torch.tensor(gov)[None].float(),
                            torch.tensor(bp)[None].float())[0, list(KEYPOINT_SMPLX_INDICES)].numpy()
        j = j - j[KEYPOINT_INDEX["pelvis"]]
        drawn = project(draw_skeleton(j, rng))
        noisy = detect_noise(project(j), rng_noise)   # own stream: views as before
        flat = noisy.copy()
        flat[:, 2] = 1.0
        cases.append({"gt": j, "exact": project(j), "drawn": drawn, "noisy": noisy,
                      "noisy-c1": flat})

    if args.merge:
        return print_table(merge(out, args.merge), args)
    if args.speed_only:
        return speed(body, cases[:args.speed], args)
    methods = {
        "full": pipeline.FitOptions(use_lifter=not args.no_lifter, quality=args.quality),
        "full-paper-f": pipeline.FitOptions(use_lifter=not args.no_lifter, quality=args.quality,
                                            foreshortening="paper"),
        "reprojection": pipeline.FitOptions(mode="reprojection", use_lifter=not args.no_lifter,
                                            quality=args.quality),
    }
    methods = {m: o for m, o in methods.items() if m in args.methods.split(",")}
    variants = args.variants.split(",")
    stats = {(v, m): {"angle": [], "pampjpe": [], "time": [], "cpu": []}
             for v in variants for m in methods}
    pipeline.pose_from_keypoints(cases[0]["exact"], IMAGE, methods["full"])   # warm up
    t_all = time.perf_counter()
    from sketch2pose_addon.core.preview import write_preview
    k, n = map(int, args.shard.split("/"))
    for i, case in enumerate(cases):
        if i % n != k:
            continue
        for v in variants:
            for m, opt in methods.items():
                if m == "full-paper-f" and (not args.paper_f_every or i % args.paper_f_every):
                    continue
                t0, c0 = time.perf_counter(), time.process_time()
                r = pipeline.pose_from_keypoints(case[v], IMAGE, opt)
                dt = time.perf_counter() - t0
                st = stats[(v, m)]
                st["cpu"].append(time.process_time() - c0)
                pred = r.joints_3d[list(KEYPOINT_SMPLX_INDICES)]
                st["angle"].append(bone_angle_error(pred, case["gt"]))
                st["pampjpe"].append(1000 * pa_mpjpe(pred, case["gt"]))
                st["time"].append(dt)
                if i < args.pictures:
                    write_preview(r, out / f"case{i:02d}_{v}_{m}.png", body=body,
                                  reference_joints_px=project(case["gt"])[:, :2])
        if (i + 1) % 20 == 0:
            print(f"  {i + 1}/{len(cases)} poses, {time.perf_counter() - t_all:.0f} s",
                  flush=True)

    import json
    (out / f"stats_{k}.json").write_text(json.dumps(
        {f"{v}|{m}": st for (v, m), st in stats.items()}))
    print_table(stats, args, r.extras["naturalness"])
    if args.speed:
        speed(body, cases[:args.speed], args)


def merge(out: Path, n: int) -> dict:
    import json
    stats = {}
    for k in range(n):
        for key, st in json.loads((out / f"stats_{k}.json").read_text()).items():
            v, m = key.split("|")
            agg = stats.setdefault((v, m), {q: [] for q in st})
            for q in st:
                agg[q] += st[q]
    return stats


def print_table(stats, args, naturalness="lifter start + pose prior"):
    n = max(len(st["angle"]) for st in stats.values())
    print(f"\n{n} held-out CMU poses ({args.data}), random views, "
          f"{args.threads} threads, naturalness: {naturalness}")
    print(f"{'variant':8s} {'method':13s} {'n':>4s} {'bone angle (deg)':>17s} {'median':>7s} "
          f"{'PA-MPJPE (mm)':>14s} {'s/fit':>6s} {'cpu s/fit':>9s}")
    for (v, m), st in stats.items():
        a = np.array(st["angle"])
        if not len(a):
            continue
        print(f"{v:8s} {m:13s} {len(a):4d} {a.mean():17.1f} {np.median(a):7.1f} "
              f"{np.mean(st['pampjpe']):14.1f} {np.mean(st['time']):6.2f} "
              f"{np.mean(st['cpu']):9.2f}")
    for v in sorted({v for v, _ in stats}):
        if (v, "reprojection") not in stats or (v, "full") not in stats:
            continue
        a = np.array(stats[(v, 'full')]["angle"])
        b = np.array(stats[(v, 'reprojection')]["angle"])
        print(f"{v} (n={len(a)}): full better than reprojection on "
              f"{np.mean(a < b) * 100:.0f}% of poses")


def synthetic_contact_heatmap(kp: np.ndarray) -> np.ndarray:
    """A heatmap blob where the drawn right wrist meets the pelvis region (for timing)."""
    h = np.zeros(IMAGE[::-1], np.float32)
    yy, xx = np.mgrid[:IMAGE[1], :IMAGE[0]]
    for name in ("right_wrist", "left_hip"):
        x, y = kp[KEYPOINT_INDEX[name], :2]
        h = np.maximum(h, np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * 12.0 ** 2)))
    return h


def speed(body, cases, args):
    try:
        from sketch2pose_addon.core import contacts  # noqa: F401
    except ImportError:
        print("speed: contacts module not installed; timing without contact terms")
    print(f"\nspeed, {len(cases)} fits each, with a synthetic self-contact heatmap:")
    for q in ("fast", "paper"):
        opt = pipeline.FitOptions(quality=q, use_lifter=not args.no_lifter)
        ts, cs, nc = [], [], []
        for case in cases:
            kp = case["drawn"]
            hm = synthetic_contact_heatmap(kp)
            t0, c0 = time.perf_counter(), time.process_time()
            r = pipeline.pose_from_keypoints(kp, IMAGE, opt, contacts_heatmap=hm)
            ts.append(time.perf_counter() - t0)
            cs.append(time.process_time() - c0)
            nc.append(len(r.contacts))
        print(f"  quality={q:5s}: {np.mean(ts):.2f} s/fit wall (max {np.max(ts):.2f}), "
              f"{np.mean(cs):.2f} s/fit CPU; fits with contact regions: "
              f"{np.count_nonzero(nc)}/{len(nc)}")


if __name__ == "__main__":
    main()
