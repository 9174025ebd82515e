#!/usr/bin/env python3
"""Pictures of the lifter on held-out poses: input 2D keypoints, truth vs prediction (front =
the input view, and side), before and after EFT fine-tuning; and the retargeted/augmented poses.

    .venv/bin/python -m models.render_prior_check [--out /tmp/prior_check] [--n 8]

Needs models/work/cmu_smplx.npz (from prepare_mocap.py). Colours: grey = input 2D joints,
green = truth, blue = lifter, red = lifter + EFT (150 Adam iterations on E_2D).
"""
import argparse
from pathlib import Path

import cv2
import numpy as np
import torch


from sketch2pose_addon.core import prior as P
from sketch2pose_addon.core.joint_names import SKETCH_BONE_INDICES
from models import train_prior as T

CELL = 260


def draw_skeleton(img, pts2d, color, th, ox, oy, s, visible=None):
    for a, b in SKETCH_BONE_INDICES:
        if visible is not None and not (visible[a] and visible[b]):
            continue
        p1 = (int(ox + s * pts2d[a, 0]), int(oy - s * pts2d[a, 1]))
        p2 = (int(ox + s * pts2d[b, 0]), int(oy - s * pts2d[b, 1]))
        cv2.line(img, p1, p2, color, th, cv2.LINE_AA)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="/tmp/prior_check")
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--lifter", default=None)
    ap.add_argument("--drawn", action="store_true", help="distorted ('drawn') inputs")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ps = T.PoseSet()
    sk = T.Skeleton()
    net = P.load_lifter(args.lifter)
    gen = torch.Generator().manual_seed(11)
    for group, idxs in (("cmu", ps.test_cmu), ("augmented", ps.test_aug)):
        idx = idxs[torch.randint(len(idxs), (args.n,), generator=gen).numpy()]
        kp2d, vis, R, j = T.make_batch(ps, sk, idx, gen, drop_p=0.0, mirror=False,
                                       drawn=args.drawn, head=0.3,
                                       noise=0.01 if args.drawn else 0.0)
        img = np.full((CELL * 2, CELL * args.n, 3), 255, np.uint8)
        for i in range(args.n):
            k, v = kp2d[i:i + 1], vis[i:i + 1]
            j0, j1 = T.eft(net, sk, k, v)
            gt = j[i:i + 1]
            kp_gt, kp0, kp1 = (x[0, P.KEYPOINT_SMPLX_INDICES].numpy() for x in (gt, j0, j1))
            # front = the input view (each skeleton aligned to the input by scale and
            # translation), side = seen from the character's right, same scale
            ox, oy = CELL * i + CELL / 2, CELL / 2
            s2 = CELL * 0.4
            draw_skeleton(img, k[0].numpy(), (170, 170, 170), 6, ox, oy, s2, v[0].numpy() > 0)
            for pts, col in ((kp_gt, (0, 160, 0)), (kp0, (200, 0, 0)), (kp1, (0, 0, 220))):
                pt = torch.as_tensor(pts)[None]
                sc, tr = P.fit_scale_translation(pt[..., :2], k, v)
                front = (sc[:, None, None] * pt[..., :2] + tr[:, None])[0].numpy()
                draw_skeleton(img, front, col, 1, ox, oy, s2)
                side = np.stack([-pts[:, 2], pts[:, 1]], 1) * sc.item()
                draw_skeleton(img, side - side[3], col, 1, ox, oy + CELL, s2)
            m0, _, a0 = T.pose_metrics(j0, gt)
            m1, _, a1 = T.pose_metrics(j1, gt)
            cv2.putText(img, f"{a0.item():.0f}/{a1.item():.0f} deg", (int(CELL * i + 5), 14),
                        0, 0.4, (0, 0, 0))
            cv2.putText(img, ps.kind[idx[i]], (int(CELL * i + 5), CELL + 14), 0, 0.4, (0, 0, 0))
        name = out / f"lifter_{group}{'_drawn' if args.drawn else ''}.png"
        cv2.imwrite(str(name), img)
        print(name)


if __name__ == "__main__":
    main()
