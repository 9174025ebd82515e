#!/usr/bin/env python3
"""Train the pose lifter and the pose prior on the retargeted CMU poses; evaluate on held-out clips.

    .venv/bin/python -m models.prepare_mocap                 # once: models/work/cmu_smplx.npz
    .venv/bin/python -m models.train_prior                   # both; ~20 min on 1 thread
    .venv/bin/python -m models.train_prior --only prior      # just the GMM (~2 min)
    .venv/bin/python -m models.train_prior --eval-only       # re-evaluate the committed files
    .venv/bin/python -m models.train_prior --only lifter --finetune-proportions \
        --steps 7000 --lr 3e-4 --max-minutes 14 --no-eft     # drawn-proportion fine-tune (~6 min)
    .venv/bin/python -m models.train_prior --drawings-check models/pose_lifter.pt [OTHER.pt]

Writes ``models/pose_lifter.pt`` and ``models/pose_prior.pt`` (committed), logs and checkpoints
in ``models/work/`` (``train_prior.log``, ``lifter_ckpt.pt``), and the evaluation table in
``models/work/prior_eval.json``.

Lifter training data, generated on the fly from the training clips (CMU + augmentation, clips
re-weighted by 1/sqrt(clip size), random left/right mirroring): a random orthographic view
(all azimuths, elevation mostly near the horizon, small roll), the 18 sketch keypoints of the
free body's skeleton, random bone-length distortion (log-normal sigma 0.15 per bone, often a
bigger head and shorter legs), 2D jitter, random missing joints; loss on the rotations (6D
regression, Frobenius) and on the FK joint positions.

Prior: a full-covariance Gaussian mixture on body_pose axis-angle, fitted by EM (float64),
with noise added to the degrees of freedom the mocap does not observe (toes, wrist twist).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent

from sketch2pose_addon.core import lbs
from sketch2pose_addon.core import prior as P
from sketch2pose_addon.core.joint_names import (KEYPOINT_INDEX, SKETCH_BONE_INDICES,
                                                SKETCH_BONES)

WORK = ROOT / "models" / "work"
DATA = WORK / "cmu_smplx.npz"
LOG = None


def log(msg):
    print(msg, flush=True)
    if LOG is not None:
        LOG.write(msg + "\n")
        LOG.flush()


# ---------------------------------------------------------------------------------------------
# data and synthetic views
# ---------------------------------------------------------------------------------------------

class PoseSet:
    def __init__(self, path=DATA):
        d = np.load(path)
        self.go = torch.as_tensor(d["global_orient"])
        self.bp = torch.as_tensor(d["body_pose"])
        self.kind = d["kind"]
        self.heldout = d["heldout"]
        self.clip = d["clip"]
        self.residual = d["residual_deg"]
        good = self.residual < 10.0          # drop the few poses the retarget could not fit
        self.train = np.flatnonzero(~self.heldout & good)
        self.test_cmu = np.flatnonzero(self.heldout & (self.kind == "cmu") & good)
        self.test_aug = np.flatnonzero(self.heldout & (self.kind != "cmu"))
        # sampling weights: clips re-weighted by 1/sqrt(size); augmentation ~20% of draws
        w = np.zeros(len(self.kind))
        tr = self.train
        cmu = tr[self.kind[tr] == "cmu"]
        aug = tr[self.kind[tr] != "cmu"]
        _, inv, counts = np.unique(self.clip[cmu], return_inverse=True, return_counts=True)
        w[cmu] = 1.0 / np.sqrt(counts[inv])
        w[cmu] *= 0.8 / w[cmu].sum()
        w[aug] = 0.2 / len(aug)
        self.weights = torch.as_tensor(w[tr] / w[tr].sum())


def rot(axis, ang):
    v = torch.zeros(ang.shape[0], 3)
    v[:, "xyz".index(axis)] = ang
    return lbs.batch_rodrigues(v)


def random_views(n, gen):
    """Viewer rotations (n, 3, 3): azimuth uniform, elevation mostly near the horizon."""
    yaw = torch.rand(n, generator=gen) * 2 * math.pi
    elev = (torch.randn(n, generator=gen) * 0.2).clamp(-0.6, 0.6)
    wide = torch.rand(n, generator=gen) < 0.15
    elev = torch.where(wide, (torch.rand(n, generator=gen) * 2 - 1) * 1.2, elev)
    roll = torch.randn(n, generator=gen) * 0.08
    return rot("z", roll) @ rot("x", elev) @ rot("y", yaw)


class Skeleton:
    def __init__(self):
        from sketch2pose_addon.core.body_model import load_body
        self.rest = load_body().joints_rest[:22].float()

    def joints(self, R):
        """Local rotations (B, 22, 3, 3) -> joints (B, 22, 3), pelvis at the origin."""
        j, _ = lbs.forward_kinematics(R, self.rest, P.BODY_PARENTS)
        return j - j[:, :1]


def distort(kp3d, gen, sigma=0.15, cartoon_p=0.5, head=None):
    """Scale the bones of the 18-keypoint skeleton (B, 18, 3) (drawn proportions)."""
    B = kp3d.shape[0]
    nb = len(SKETCH_BONES)
    logs = torch.randn(B, nb, generator=gen) * sigma
    # left/right bones share most of their distortion
    pair = {}
    for i, (a, b) in enumerate(SKETCH_BONES):
        key = (a.replace("left_", "").replace("right_", ""),
               b.replace("left_", "").replace("right_", ""))
        pair.setdefault(key, []).append(i)
    for idx in pair.values():
        if len(idx) == 2:
            common = torch.randn(B, generator=gen) * sigma * 0.8
            for i in idx:
                logs[:, i] = common + logs[:, i] * 0.6
    cartoon = torch.rand(B, generator=gen) < cartoon_p
    for i, (a, b) in enumerate(SKETCH_BONES):
        if b == "head":
            big = torch.rand(B, generator=gen) * 0.7 if head is None else torch.full((B,), head)
            logs[:, i] = logs[:, i] + torch.where(cartoon, big, torch.zeros(B))
        if b.endswith(("knee", "ankle")):
            logs[:, i] = logs[:, i] - torch.where(cartoon, torch.rand(B, generator=gen) * 0.25,
                                                  torch.zeros(B))
    s = torch.exp(logs)
    out = kp3d.clone()
    for i, (a, b) in enumerate(SKETCH_BONE_INDICES):     # parents come first
        out[:, b] = out[:, a] + s[:, i, None] * (kp3d[:, b] - kp3d[:, a])
    return out


# Whole-group proportion ranges of drawn figures (children's drawings, cartoons: short legs,
# wide shoulders, big heads). Each group's bones get one common scale (log-uniform in the range).
GROUPS = {
    "legs": ([("left_hip", "left_knee"), ("left_knee", "left_ankle"),
              ("right_hip", "right_knee"), ("right_knee", "right_ankle")], (0.45, 1.25)),
    "torso": ([("pelvis", "spine"), ("spine", "neck")], (0.6, 1.3)),
    "arms": ([("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
              ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist")], (0.6, 1.3)),
    "shoulders": ([("neck", "left_shoulder"), ("neck", "right_shoulder")], (0.8, 1.7)),
    "hips": ([("pelvis", "left_hip"), ("pelvis", "right_hip")], (0.8, 1.7)),
    "head": ([("neck", "head")], (1.0, 2.5)),
}
# a fixed "cartoon" figure for the evaluation: short legs and torso, wide shoulders, big head
CARTOON = {"legs": 0.55, "torso": 0.8, "arms": 0.85, "shoulders": 1.4, "hips": 1.3, "head": 2.0}


def distort_groups(kp3d, gen, sigma=0.08, fixed=None):
    """Group proportion distortion of the 3D skeleton (B, 18, 3): legs, torso, arms, shoulder
    and hip widths, head scaled as wholes (``fixed``: {group: scale} instead of random), then a
    small per-bone log-normal (``sigma``). Applied to the 3D bone vectors before projection, so
    the label stays the natural pose while the drawn proportions vary."""
    B = kp3d.shape[0]
    bone_i = {b: i for i, b in enumerate(SKETCH_BONES)}
    logs = torch.randn(B, len(SKETCH_BONES), generator=gen) * sigma
    for g, (bones, (lo, hi)) in GROUPS.items():
        if fixed is not None:
            common = torch.full((B,), math.log(fixed[g]))
        else:
            common = math.log(lo) + torch.rand(B, generator=gen) * (math.log(hi) - math.log(lo))
        for a, b in bones:
            side = torch.randn(B, generator=gen) * (0.03 if fixed is None else 0.0)
            logs[:, bone_i[(a, b)]] += common + side
        if g == "legs" and fixed is None:             # sometimes the two legs differ
            odd = torch.rand(B, generator=gen) < 0.1
            extra = torch.randn(B, generator=gen) * 0.2 * odd
            for a, b in bones[:2]:
                logs[:, bone_i[(a, b)]] += extra
    s = torch.exp(logs)
    out = kp3d.clone()
    for i, (a, b) in enumerate(SKETCH_BONE_INDICES):     # parents come first
        out[:, b] = out[:, a] + s[:, i, None] * (kp3d[:, b] - kp3d[:, a])
    return out


def detector_noise(kp2d, vis, gen, p=0.5, sigma=(0.02, 0.07), outlier_p=0.05, drop_p=0.04):
    """Joints as the keypoint network places them, on a share ``p`` of the figures (normalised
    units: 1 = half the figure's larger side): Gaussian placement noise with a per-figure sigma
    (0.02-0.07 ~ 1-3.5 % of the figure), a few gross outliers (0.15-0.45) and a few joints lost."""
    B = kp2d.shape[0]
    on = (torch.rand(B, generator=gen) < p).float()[:, None, None]
    sig = sigma[0] + (sigma[1] - sigma[0]) * torch.rand(B, 1, 1, generator=gen)
    d = torch.randn(kp2d.shape, generator=gen) * sig
    bad = (torch.rand(B, 18, 1, generator=gen) < outlier_p).float()
    ang = torch.rand(B, 18, generator=gen) * 2 * math.pi
    r = 0.15 + 0.3 * torch.rand(B, 18, generator=gen)
    d = d + bad * torch.stack([r * torch.cos(ang), r * torch.sin(ang)], -1)
    lost = (torch.rand(B, 18, generator=gen) < drop_p).float() * on[:, :, 0]
    lost[:, KEYPOINT_INDEX["pelvis"]] = 0.0
    vis = vis * (1 - lost)
    return (kp2d + on * d) * vis[..., None], vis


def make_batch(ps: PoseSet, sk: Skeleton, idx, gen, drawn_p=0.7, noise=0.01, drop_p=0.03,
               mirror=True, views=None, drawn=None, head=None, group_p=0.0, det_noise_p=0.0):
    """Synthetic lifter inputs/targets for the poses idx (``det_noise_p``: share of figures
    with detector-like joint noise, ``detector_noise``)."""
    B = len(idx)
    go, bp = ps.go[idx], ps.bp[idx]
    if mirror:
        m = torch.rand(B, generator=gen) < 0.5
        mbp, mgo = P.mirror_body_pose(bp, go)
        bp = torch.where(m[:, None], mbp, bp)
        go = torch.where(m[:, None], mgo, go)
    V = random_views(B, gen) if views is None else views
    R = lbs.batch_rodrigues(torch.cat([go[:, None], bp.reshape(B, 21, 3)], 1))
    R = torch.cat([(V @ R[:, 0])[:, None], R[:, 1:]], 1)
    joints = sk.joints(R)
    kp3d = joints[:, P.KEYPOINT_SMPLX_INDICES]
    if drawn is None:
        u = torch.rand(B, generator=gen)
        use = u < drawn_p
        kp3d_d = distort(kp3d, gen)
        if group_p > 0:                               # the first group_p share: group scales
            kp3d_d = torch.where((u < group_p)[:, None, None], distort_groups(kp3d, gen), kp3d_d)
        kp3d = torch.where(use[:, None, None], kp3d_d, kp3d)
    elif drawn == "cartoon":
        kp3d = distort_groups(kp3d, gen, sigma=0.0, fixed=CARTOON)
    elif drawn == "groups":
        kp3d = distort_groups(kp3d, gen)
    elif drawn:
        kp3d = distort(kp3d, gen, cartoon_p=1.0, head=head)
    vis = (torch.rand(B, 18, generator=gen) > drop_p).float()
    toe = [KEYPOINT_INDEX["left_toe"], KEYPOINT_INDEX["right_toe"]]
    if drop_p > 0:                                    # toes are often not drawn
        vis[:, toe] *= (torch.rand(B, 2, generator=gen) > 0.1).float()
    vis[:, KEYPOINT_INDEX["pelvis"]] = 1.0
    kp2d, _, _ = P.normalize_keypoints_torch(kp3d[..., :2], vis)
    kp2d = (kp2d + torch.randn(kp2d.shape, generator=gen) * noise) * vis[..., None]
    if det_noise_p > 0:
        kp2d, vis = detector_noise(kp2d, vis, gen, p=det_noise_p)
    return kp2d, vis, R, joints


# ---------------------------------------------------------------------------------------------
# metrics
# ---------------------------------------------------------------------------------------------

def procrustes(X, Y):
    """Similarity-align X to Y (B, J, 3); returns aligned X."""
    mx, my = X.mean(1, keepdim=True), Y.mean(1, keepdim=True)
    Xc, Yc = X - mx, Y - my
    H = Xc.transpose(1, 2) @ Yc
    U, S, Vt = torch.linalg.svd(H)
    d = torch.sign(torch.linalg.det(Vt.transpose(1, 2) @ U.transpose(1, 2)))
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    Rm = Vt.transpose(1, 2) @ D @ U.transpose(1, 2)
    s = (S * torch.diagonal(D, dim1=1, dim2=2)).sum(-1) / (Xc ** 2).sum((1, 2))
    return s[:, None, None] * Xc @ Rm.transpose(1, 2) + my


def pose_metrics(j_pred, j_gt):
    """MPJPE, PA-MPJPE (mm, 22 joints, pelvis-centred) and bone-direction error (deg)."""
    mpjpe = (j_pred - j_gt).norm(dim=-1).mean(1) * 1000
    pa = (procrustes(j_pred, j_gt) - j_gt).norm(dim=-1).mean(1) * 1000
    kp_p, kp_g = j_pred[:, P.KEYPOINT_SMPLX_INDICES], j_gt[:, P.KEYPOINT_SMPLX_INDICES]
    a = [i for i, _ in SKETCH_BONE_INDICES]
    b = [j for _, j in SKETCH_BONE_INDICES]
    vp = torch.nn.functional.normalize(kp_p[:, b] - kp_p[:, a], dim=-1)
    vg = torch.nn.functional.normalize(kp_g[:, b] - kp_g[:, a], dim=-1)
    ang = torch.rad2deg(torch.acos((vp * vg).sum(-1).clamp(-1, 1))).mean(1)
    return mpjpe, pa, ang


# ---------------------------------------------------------------------------------------------
# lifter
# ---------------------------------------------------------------------------------------------

def lifter_loss(net, sk, kp2d, vis, R_gt, j_gt):
    out = net(kp2d, vis)
    R = out["rotmats"]
    l_rot = ((R - R_gt) ** 2).sum((-1, -2)).mean()
    j = sk.joints(R)
    l_j = (j - j_gt).norm(dim=-1).mean()
    return l_rot + 5.0 * l_j, l_rot, l_j


def train_lifter(ps, sk, args):
    gen = torch.Generator().manual_seed(1)
    net = P.PoseLifter(hidden=args.hidden, blocks=args.blocks)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    steps = args.steps
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.lr, total_steps=steps,
                                                pct_start=0.05, final_div_factor=100)
    # a fixed validation batch (held-out clips, random views, drawn)
    vgen = torch.Generator().manual_seed(123)
    vidx = ps.test_cmu[torch.randint(len(ps.test_cmu), (1024,), generator=vgen).numpy()]
    vbatch = make_batch(ps, sk, vidx, vgen, drop_p=0.0)
    t0 = time.time()
    ck = WORK / "lifter_ckpt.pt"
    start = 0
    if args.resume and ck.exists():
        state = torch.load(ck, weights_only=False)
        net.load_state_dict(state["net"])
        opt.load_state_dict(state["opt"])
        sched.load_state_dict(state["sched"])
        start = state["step"]
        log(f"resumed at step {start}")
    run = 0.0
    for step in range(start, steps):
        net.train()
        idx = ps.train[torch.multinomial(ps.weights, args.batch, replacement=True,
                                         generator=gen).numpy()]
        kp2d, vis, R, j = make_batch(ps, sk, idx, gen)
        loss, _, _ = lifter_loss(net, sk, kp2d, vis, R, j)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        run = 0.98 * run + 0.02 * loss.item() if step > start else loss.item()
        if (step + 1) % 250 == 0 or step + 1 == steps:
            net.eval()
            with torch.no_grad():
                vl, vr, vj = lifter_loss(net, sk, *vbatch)
            el = time.time() - t0
            log(f"lifter step {step + 1}/{steps} loss {run:.4f} | val loss {vl:.4f} "
                f"rot {vr:.4f} joints {vj * 1000:.1f} mm | {el:.0f} s, "
                f"eta {el / (step + 1 - start) * (steps - step - 1) / 60:.1f} min")
        if (step + 1) % 1000 == 0:
            torch.save({"net": net.state_dict(), "opt": opt.state_dict(),
                        "sched": sched.state_dict(), "step": step + 1}, ck)
    return net


def finetune_lifter(ps, sk, args, start_path):
    """Fine-tune an existing lifter with group proportion augmentation (``--finetune-proportions``):
    per batch ~25 % exact projections, ~25 % per-bone log-normal drawn, ~50 % group scales."""
    gen = torch.Generator().manual_seed(11)
    net = P.load_lifter(start_path)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    steps = args.steps
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.lr, total_steps=steps,
                                                pct_start=0.05, final_div_factor=20)
    vgen = torch.Generator().manual_seed(123)
    vidx = ps.test_cmu[torch.randint(len(ps.test_cmu), (1024,), generator=vgen).numpy()]
    vb_drawn = make_batch(ps, sk, vidx, vgen, drop_p=0.0)
    vb_cart = make_batch(ps, sk, vidx, vgen, drop_p=0.0, drawn="cartoon")
    vb_noisy = make_batch(ps, sk, vidx, vgen, drop_p=0.0, det_noise_p=1.0)
    t0 = time.time()
    run = 0.0
    for step in range(steps):
        net.train()
        idx = ps.train[torch.multinomial(ps.weights, args.batch, replacement=True,
                                         generator=gen).numpy()]
        kp2d, vis, R, j = make_batch(ps, sk, idx, gen, drawn_p=0.75, group_p=0.5,
                                     det_noise_p=args.det_noise_p)
        loss, _, _ = lifter_loss(net, sk, kp2d, vis, R, j)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        run = 0.98 * run + 0.02 * loss.item() if step else loss.item()
        el = time.time() - t0
        if (step + 1) % 250 == 0 or step + 1 == steps:
            net.eval()
            with torch.no_grad():
                _, _, vj = lifter_loss(net, sk, *vb_drawn)
                _, _, vc = lifter_loss(net, sk, *vb_cart)
                _, _, vn = lifter_loss(net, sk, *vb_noisy)
            log(f"finetune step {step + 1}/{steps} loss {run:.4f} | val joints drawn "
                f"{vj * 1000:.1f} mm cartoon {vc * 1000:.1f} mm noisy {vn * 1000:.1f} mm | {el:.0f} s")
        if args.max_minutes and el > args.max_minutes * 60:
            log(f"finetune: time budget reached at step {step + 1}")
            break
    return net


def save_lifter(net, path):
    torch.save({"config": {"hidden": net.hidden, "blocks": net.blocks},
                "state_dict": {k: v.detach().clone() for k, v in net.state_dict().items()},
                "about": "Sketch2Pose 2D->3D pose lifter (models/train_prior.py), trained on "
                         "CMU mocap (mocap.cs.cmu.edu, NSF EIA-0196217) retargeted to the "
                         "free body."}, path)


def eval_lifter(net, ps, sk, n=2000, eft_n=40):
    res = {}
    net.eval()

    def record(key, kp2d, vis, j, width):
        """The lifter's errors on one held-out input set, into ``res`` and the log."""
        with torch.no_grad():
            jp = sk.joints(net(kp2d, vis)["rotmats"])
        m, pa, ang = pose_metrics(jp, j)
        res[key] = {"mpjpe_mm": m.mean().item(), "pa_mpjpe_mm": pa.mean().item(),
                    "bone_angle_deg": ang.mean().item(), "n": n}
        log(f"lifter held-out {key:{width}s} MPJPE {m.mean():6.1f} mm  PA-MPJPE "
            f"{pa.mean():6.1f} mm  bone-direction error {ang.mean():5.1f} deg")
    for name, idxs in (("cmu", ps.test_cmu), ("augmented", ps.test_aug)):
        for variant in ("exact", "drawn", "cartoon", "groups"):
            gen = torch.Generator().manual_seed(7)
            idx = idxs[torch.randint(len(idxs), (n,), generator=gen).numpy()]
            drawn = {"exact": False, "drawn": True}.get(variant, variant)
            kp2d, vis, R, j = make_batch(ps, sk, idx, gen, drop_p=0.0, mirror=False,
                                         drawn=drawn, head=0.3,
                                         noise=0.0 if variant == "exact" else 0.01)
            key = f"{name}/{variant}"
            record(key, kp2d, vis, j, 20)
            if key != "cmu/drawn":
                continue
            # joints not drawn (re-normalised over the visible ones)
            for miss in (["neck"], ["left_toe", "right_toe"], ["neck", "left_toe", "right_toe"],
                         ["spine"], ["left_wrist"]):
                v = vis.clone()
                for name_ in miss:
                    v[:, KEYPOINT_INDEX[name_]] = 0
                k, _, _ = P.normalize_keypoints_torch(kp2d, v)
                record(f"cmu/drawn/missing {'+'.join(miss)}", k, v, j, 40)
    if not eft_n:
        return res
    # EFT-style fine-tuning (150 Adam iterations on E_2D) on a few held-out projections
    times = []
    for variant in ("exact", "drawn"):
        gen = torch.Generator().manual_seed(8)
        idx = ps.test_cmu[torch.randint(len(ps.test_cmu), (eft_n,), generator=gen).numpy()]
        kp2d, vis, R, j = make_batch(ps, sk, idx, gen, drop_p=0.0, mirror=False,
                                     drawn=(variant == "drawn"), head=0.3,
                                     noise=0.0 if variant == "exact" else 0.01)
        before, after = [], []
        for i in range(eft_n):
            k, v = kp2d[i:i + 1], vis[i:i + 1]
            t = time.time()
            jp0, jp = eft(net, sk, k, v)
            times.append(time.time() - t)
            before.append(pose_metrics(jp0, j[i:i + 1]))
            after.append(pose_metrics(jp, j[i:i + 1]))
        for label, lst in (("lifter", before), ("lifter+EFT150", after)):
            m = np.mean([x[0].item() for x in lst])
            pa = np.mean([x[1].item() for x in lst])
            ang = np.mean([x[2].item() for x in lst])
            res[f"eft/{variant}/{label}"] = {"mpjpe_mm": m, "pa_mpjpe_mm": pa,
                                             "bone_angle_deg": ang, "n": eft_n}
            log(f"held-out cmu/{variant} {label:14s} MPJPE {m:6.1f} mm  PA-MPJPE {pa:6.1f} mm  "
                f"bone-direction error {ang:5.1f} deg  (n={eft_n})")
    res["eft/seconds_per_sketch_median"] = float(np.median(times))
    log(f"EFT 150 iterations: median {np.median(times):.3f} s per sketch (1 thread)")
    return res


def eft(net, sk, kp2d, vis, iters=150, lr=1e-4):
    import copy
    f = copy.deepcopy(net)
    opt = torch.optim.Adam(f.parameters(), lr=lr, fused=True)
    with torch.no_grad():
        j0 = sk.joints(f(kp2d, vis)["rotmats"])
    for _ in range(iters):
        R = f(kp2d, vis, axis_angle=False)["rotmats"]
        j2 = sk.joints(R)[:, P.KEYPOINT_SMPLX_INDICES, :2]
        s, t = P.fit_scale_translation(j2, kp2d, vis)
        e = (vis[..., None] * (s[:, None, None] * j2 + t[:, None] - kp2d) ** 2).sum()
        opt.zero_grad()
        e.backward()
        opt.step()
    with torch.no_grad():
        j1 = sk.joints(f(kp2d, vis)["rotmats"])
    return j0, j1


DRAWINGS = ROOT.parent / "shared" / "data" / "drawings"


def drawing_keypoints():
    """The annotated real drawings (validation only, never training) as (name, (18, 3) px+conf):
    animated_drawings char1-char4 (json names = ours; feet = ankles, so toes are left out) and
    the watercolour lady frames ("torso" = spine, no neck)."""
    from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES
    files = [DRAWINGS / "animated_drawings" / f"char{i}" / "texture.png.json" for i in range(1, 5)]
    files += sorted((DRAWINGS / "charactergan_lady").glob("*.png.json"))
    out = []
    for f in files:
        if not f.exists():
            continue
        k = dict(json.loads(f.read_text())["keypoints"])
        if "torso" in k:
            k["spine"] = k.pop("torso")
        kp = np.zeros((18, 3))
        for i, n in enumerate(KEYPOINT_NAMES):
            if n in k and not n.endswith("toe"):
                kp[i] = [k[n][0], k[n][1], 1.0]
        name = f.parent.name if f.parent.name.startswith("char") and "lady" not in str(f) \
            else "lady/" + f.name.split(".")[0]
        out.append((name, kp))
    return out


def drawing_tilts(net, sk):
    """Out-of-image-plane angle (deg, + toward the viewer) of the lifter's torso (pelvis->neck)
    and legs (hip->ankle, mean of both) on each real drawing: upright figures drawn frontally
    or in profile should be near 0; "leaning back" shows as a large torso angle."""
    from sketch2pose_addon.core.joint_names import SMPLX_JOINT_NAMES as N
    res = {}
    for name, kp in drawing_keypoints():
        k, v, _, _ = P.normalize_keypoints(kp)
        with torch.no_grad():
            j = sk.joints(net(torch.as_tensor(k)[None], torch.as_tensor(v)[None])["rotmats"])[0]

        def ang(a, b):
            d = j[N.index(b)] - j[N.index(a)]
            return math.degrees(math.asin(float(d[2] / d.norm())))
        torso = ang("pelvis", "neck")
        legs = 0.5 * (ang("left_hip", "left_ankle") + ang("right_hip", "right_ankle"))
        res[name] = {"torso_deg": torso, "legs_deg": legs}
    return res


# ---------------------------------------------------------------------------------------------
# prior (GMM by EM)
# ---------------------------------------------------------------------------------------------

def prior_training_poses(ps, gen, n_max=60000):
    idx = ps.train[torch.multinomial(ps.weights, n_max, replacement=True, generator=gen).numpy()]
    bp = ps.bp[idx].clone()
    m = torch.rand(len(idx), generator=gen) < 0.5
    bp = torch.where(m[:, None], P.mirror_body_pose(bp), bp)
    bp = bp.reshape(-1, 21, 3)
    names = P.BODY_JOINT_NAMES
    # degrees of freedom the mocap does not observe: give them plausible spread
    for side in ("left", "right"):
        bp[:, names.index(f"{side}_foot")] += torch.randn(len(idx), 3, generator=gen) * 0.15
        bp[:, names.index(f"{side}_wrist"), 0] += torch.randn(len(idx), generator=gen) * 0.3
        bp[:, names.index(f"{side}_elbow"), 0] += torch.randn(len(idx), generator=gen) * 0.2
    return bp.reshape(-1, 63).double()


def fit_gmm(X, K=16, iters=80, reg=1e-3, seed=0):
    """EM for a full-covariance Gaussian mixture (float64)."""
    N, D = X.shape
    g = torch.Generator().manual_seed(seed)
    # k-means++ style initialisation
    mu = [X[torch.randint(N, (1,), generator=g)].squeeze(0)]
    for _ in range(1, K):
        d2 = torch.stack([((X - m) ** 2).sum(1) for m in mu]).min(0).values
        mu.append(X[torch.multinomial(d2 / d2.sum(), 1, generator=g)].squeeze(0))
    mu = torch.stack(mu)
    cov = torch.cov(X.T).expand(K, D, D).clone() + reg * torch.eye(D)
    logw = torch.full((K,), -math.log(K), dtype=X.dtype)
    prev = -float("inf")
    for it in range(iters):
        L = torch.linalg.cholesky(cov)
        maha = torch.stack([
            (torch.linalg.solve_triangular(L[k], (X - mu[k]).T, upper=False) ** 2).sum(0)
            for k in range(K)], 1)                                      # N K
        logdet = 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
        logp = logw - 0.5 * (maha + logdet + D * math.log(2 * math.pi))
        ll = torch.logsumexp(logp, 1)
        r = torch.exp(logp - ll[:, None])                               # N K
        nk = r.sum(0) + 1e-9
        logw = torch.log(nk / N)
        mu = (r.T @ X) / nk[:, None]
        cov = torch.stack([((X - mu[k]) * r[:, k:k + 1]).T @ (X - mu[k]) for k in range(K)])
        cov = cov / nk[:, None, None]
        cov = cov + reg * torch.eye(D)
        cur = ll.mean().item()
        if it % 10 == 0 or it == iters - 1:
            log(f"  EM iter {it}: mean log-likelihood {cur:.2f}")
        if abs(cur - prev) < 1e-4:
            break
        prev = cur
    prec = torch.linalg.inv(cov)
    chol_prec = torch.linalg.cholesky(prec)                             # prec = L L^T
    return mu.float(), chol_prec.float(), logw.float()


def eval_prior(pr: P.PosePrior, ps):
    gen = torch.Generator().manual_seed(5)
    idx = ps.test_cmu[torch.randint(len(ps.test_cmu), (4000,), generator=gen).numpy()]
    bp = ps.bp[idx]
    names = P.BODY_JOINT_NAMES
    cases = {"held-out CMU": bp,
             "held-out augmented": ps.bp[ps.test_aug],
             "held-out + noise 0.3 rad": bp + torch.randn(bp.shape, generator=gen) * 0.3}
    knees = bp.clone().reshape(-1, 21, 3)
    for side in ("left", "right"):
        knees[:, names.index(f"{side}_knee"), 0] = -0.8
    cases["knees bent backwards"] = knees.reshape(-1, 63)
    elbows = bp.clone().reshape(-1, 21, 3)
    elbows[:, names.index("left_elbow"), 1] = 1.0
    elbows[:, names.index("right_elbow"), 1] = -1.0
    cases["elbows bent backwards"] = elbows.reshape(-1, 63)
    lo, hi = P.JOINT_LIMITS_LO.reshape(-1), P.JOINT_LIMITS_HI.reshape(-1)
    cases["uniform in joint limits"] = lo + (hi - lo) * torch.rand(4000, 63, generator=gen)
    res = {}
    with torch.no_grad():
        ref = pr.neg_log_prob(bp)
        ref_gmm = pr.gmm_neg_log_prob(bp)
        for name, x in cases.items():
            nll = pr.neg_log_prob(x)
            gmm = pr.gmm_neg_log_prob(x)
            lim = P.joint_limit_penalty(x)
            better = ((ref < nll).float().mean().item() * 100
                      if len(x) == len(ref) and x is not bp else None)
            gbetter = ((ref_gmm < gmm).float().mean().item() * 100
                       if len(x) == len(ref) and x is not bp else None)
            res[name] = {"nll_median": nll.median().item(), "nll_mean": nll.mean().item(),
                         "gmm_nll_median": gmm.median().item(),
                         "pct_heldout_scored_better_gmm_only": gbetter,
                         "limit_penalty_mean": lim.mean().item(),
                         "pct_heldout_scored_better": better}
            log(f"prior {name:26s} NLL median {nll.median():9.1f} (GMM alone "
                f"{gmm.median():7.1f})  limit penalty {lim.mean():7.3f}"
                + (f"  held-out better in {better:5.1f}% (GMM alone {gbetter:5.1f}%)"
                   if better is not None else ""))
    return res


# ---------------------------------------------------------------------------------------------

def main():
    global LOG
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", choices=["lifter", "prior"])
    ap.add_argument("--eval-only", action="store_true")
    ap.add_argument("--steps", type=int, default=12000)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--hidden", type=int, default=512)
    ap.add_argument("--blocks", type=int, default=2)
    ap.add_argument("--components", type=int, default=16)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--finetune-proportions", action="store_true",
                    help="fine-tune the committed lifter with group proportion augmentation "
                         "(use with --only lifter --steps 6000 --lr 2e-4 --max-minutes 14)")
    ap.add_argument("--det-noise-p", type=float, default=0.0,
                    help="with --finetune-proportions: share of figures with detector-like joint "
                         "noise (train_prior.detector_noise)")
    ap.add_argument("--max-minutes", type=float, default=0.0)
    ap.add_argument("--drawings-check", nargs="+", metavar="LIFTER",
                    help="print the torso/leg depth tilts of these lifter files on the real "
                         "drawings (validation only) and exit")
    ap.add_argument("--no-eft", action="store_true", help="skip the EFT part of the evaluation")
    ap.add_argument("--out-dir", default=str(ROOT / "models"))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.drawings_check:
        sk = Skeleton()
        tab = {p_: drawing_tilts(P.load_lifter(p_), sk) for p_ in args.drawings_check}
        names = list(next(iter(tab.values())))
        print("drawing " + "".join(f"| {Path(p_).parent.name}/{Path(p_).name}: torso, legs "
                                   for p_ in tab))
        for n in names:
            print(f"{n:10s} " + "".join(
                f"| {tab[p_][n]['torso_deg']:6.1f} {tab[p_][n]['legs_deg']:6.1f} " for p_ in tab))
        for p_ in tab:
            t = np.array([abs(x["torso_deg"]) for x in tab[p_].values()])
            lg = np.array([abs(x["legs_deg"]) for x in tab[p_].values()])
            print(f"{p_}: mean |torso| {t.mean():.1f} deg, mean |legs| {lg.mean():.1f} deg")
        return
    WORK.mkdir(parents=True, exist_ok=True)
    LOG = open(WORK / "train_prior.log", "a")
    log(f"=== train_prior {' '.join(sys.argv[1:])}  ({time.strftime('%Y-%m-%d %H:%M')})")
    ps = PoseSet(args.data)
    sk = Skeleton()
    log(f"{len(ps.train)} training poses, {len(ps.test_cmu)} held-out CMU poses, "
        f"{len(ps.test_aug)} held-out augmented")
    results = {}
    eval_path = (WORK / "prior_eval.json" if Path(args.out_dir) == ROOT / "models"
                 else Path(args.out_dir) / "prior_eval.json")
    if eval_path.exists():
        results = json.loads(eval_path.read_text())
    lifter_path = Path(args.out_dir) / P.LIFTER_FILE
    prior_path = Path(args.out_dir) / P.PRIOR_FILE

    if args.only in (None, "prior"):
        if not args.eval_only:
            t = time.time()
            X = prior_training_poses(ps, torch.Generator().manual_seed(3))
            log(f"fitting a {args.components}-component GMM on {len(X)} poses")
            mu, L, logw = fit_gmm(X, K=args.components)
            pr = P.PosePrior(mu, L, logw)
            with torch.no_grad():
                held = pr.neg_log_prob(ps.bp[ps.test_cmu])
            stats = {"heldout_nll_median": held.median().item(),
                     "heldout_nll_p95": held.quantile(0.95).item()}
            torch.save({"means": mu, "chol_prec": L, "log_weights": logw, "stats": stats,
                        "about": "GMM pose prior on SMPL-X body_pose axis-angle "
                                 "(models/train_prior.py), trained on CMU mocap "
                                 "(mocap.cs.cmu.edu, NSF EIA-0196217)."}, prior_path)
            log(f"prior written to {prior_path} ({time.time() - t:.0f} s)")
        results["prior"] = eval_prior(P.load_prior(prior_path), ps)

    if args.only in (None, "lifter"):
        if not args.eval_only:
            if args.finetune_proportions:
                start = lifter_path if lifter_path.exists() else ROOT / "models" / P.LIFTER_FILE
                net = finetune_lifter(ps, sk, args, start)
            else:
                net = train_lifter(ps, sk, args)
            save_lifter(net, lifter_path)
            log(f"lifter written to {lifter_path}")
        results["lifter"] = eval_lifter(P.load_lifter(lifter_path), ps, sk,
                                        eft_n=0 if args.no_eft else 40)
    eval_path.write_text(json.dumps(results, indent=1))
    log(f"evaluation in {eval_path}")


if __name__ == "__main__":
    main()
