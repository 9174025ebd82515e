#!/usr/bin/env python3
"""Speed of the natural-pose parts: lifter inference, EFT fine-tuning (150 Adam iterations on
E_2D, paper Sec. 4.2), prior NLL with gradient. One thread, hand-written poses.

    PYTHONPATH=. .venv/bin/python tests/bench/bench_prior.py [--repeats 5]

Accuracy on held-out CMU clips is measured by ``models/train_prior.py --eval-only`` (needs the
gitignored models/work/cmu_smplx.npz); see models/README.md.
"""
import argparse
import copy
import os
import time

import torch

from sketch2pose_addon.core import lbs
from sketch2pose_addon.core import prior as P
from sketch2pose_addon.core.body_model import load_body


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    body = load_body()
    rest = body.joints_rest[:22]
    lifter = P.load_lifter()
    prior = P.load_prior()
    g = torch.Generator().manual_seed(0)
    kp = torch.rand(1, 18, 2, generator=g) * 2 - 1
    vis = torch.ones(1, 18)

    t = time.perf_counter()
    with torch.no_grad():
        for _ in range(100):
            lifter(kp, vis)
    infer_ms = (time.perf_counter() - t) * 10

    rows = []
    for fused, aa in ((False, True), (True, True), (True, False)):
        times, cpu = [], []
        for _ in range(args.repeats):
            net = copy.deepcopy(lifter)
            opt = torch.optim.Adam(net.parameters(), lr=1e-4, fused=fused)
            t, c = time.perf_counter(), time.process_time()
            for _ in range(150):
                R = net(kp, vis, axis_angle=aa)["rotmats"]
                j2 = lbs.forward_kinematics(R, rest, P.BODY_PARENTS)[0][:, P.KEYPOINT_SMPLX_INDICES, :2]
                s, tr = P.fit_scale_translation(j2, kp, vis)
                e = ((s[:, None, None] * j2 + tr[:, None] - kp) ** 2).sum()
                opt.zero_grad()
                e.backward()
                opt.step()
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        rows.append((f"EFT 150 its (Adam fused={fused}, axis_angle={aa})", sorted(times)[len(times) // 2],
                     sorted(cpu)[len(cpu) // 2]))

    x = torch.zeros(1, 63, requires_grad=True)
    t = time.perf_counter()
    for _ in range(100):
        e = prior.neg_log_prob(x).sum() + P.joint_limit_penalty(x).sum()
        e.backward()
    prior_ms = (time.perf_counter() - t) * 10

    n_params = sum(p.numel() for p in lifter.parameters())
    print(f"lifter: {n_params} parameters, MLP {lifter.hidden} x {lifter.blocks} blocks; "
          f"{args.threads} thread(s)")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"| what | wall | CPU (this process) |\n|---|---|---|")
    print(f"| lifter inference | {infer_ms:.2f} ms | |")
    for name, sec, c in rows:
        print(f"| {name} | {sec:.3f} s | {c:.3f} s |")
    print(f"| prior NLL + limits, forward+backward | {prior_ms:.2f} ms | |")


if __name__ == "__main__":
    main()
