#!/usr/bin/env python3
"""Retarget the CMU mocap poses onto the free body as SMPL-X rotations, split by clip, augment.

    .venv/bin/python -m models.prepare_mocap            # -> models/work/cmu_smplx.npz (+ .log)

Input: ``../shared/data/mocap/cmu_poses.npz`` and ``cmu_poses_extra.npz`` (27-joint Daz
skeleton, see the docstring of ``bvh_to_poses.py`` there). Output (gitignored: CMU data is not
committed, even converted), ``models/work/cmu_smplx.npz``:

  global_orient (N,3), body_pose (N,63)  SMPL-X axis-angle; body frame = CMU canonical frame
                                         (Y up, pelvis facing +Z, character's left = +X)
  kind (N,) str        "cmu" or the augmentation that made the pose (kneel, crouch, lie_back, ...)
  heldout (N,) bool    the pose's clip is in the held-out split (augmentations inherit it)
  clip (N,) str        "<source>:<clip name>" of the pose (of the base pose for augmentations)
  frame_index (N,)     frame in the source clip (-1 unknown)
  residual_deg (N,)    mean bone-direction error of the fit (degrees; 0 for augmentations)
  heldout_clips (H,) str, bone_names (Bn,) str, bone_residual_deg (Bn,) mean per bone

Retargeting fits bone DIRECTIONS, not rotations: for every body bone vector (pairs of SMPL-X
joints that one joint's rotation orients, plus side vectors: hip-to-hip, collar-to-collar,
eye-to-eye) the target is the CMU bone's direction measured from the joint positions; where
the two skeletons' rest directions differ (feet, spine, head) the target is the CMU segment's
rotation applied to the body's own rest direction, so that the CMU T-pose maps to the zero
pose. The rotations that CMU stores are only used for that rest-direction correction: twists,
which directions do not observe (e.g. the flipped upper-arm twist of a few clips), are chosen
by the fit under the soft joint limits (elbows and knees are hinges) and a small twist
regulariser. The fit is a batched L-BFGS over axis-angle from a swing-only start.

Augmentation (kinds CMU lacks): kneeling (upright, on the heels, on one knee), crouching,
sitting on the floor (long, cross-legged), lying (back, front, side), crawling and extreme
reaches, each built from a random CMU pose whose legs/arms/orientation are replaced by
templated angles plus noise, then clamped into the joint limits.
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent

from sketch2pose_addon.core import lbs
from sketch2pose_addon.core.joint_names import (SMPLX_INDEX, SMPLX_JOINT_NAMES,
                                                 SMPLX_PARENTS)
from sketch2pose_addon.core.prior import (BODY_JOINT_NAMES, JOINT_LIMITS_HI,
                                          JOINT_LIMITS_LO, joint_limit_penalty,
                                          matrix_to_axis_angle)

DATA = ROOT.parent / "shared" / "data" / "mocap"
OUT = ROOT / "models" / "work" / "cmu_smplx.npz"

HELDOUT_SEED = 20221215
HELDOUT_FRACTION = 0.10

# SMPL-X joints used by the fit: the 22 body joints, the eyes (head orientation) and the
# middle-finger base (hand direction).  Index into the 55 SMPL-X joints.
FIT_JOINTS = list(range(22)) + [SMPLX_INDEX["left_eye_smplhf"], SMPLX_INDEX["right_eye_smplhf"],
                                SMPLX_INDEX["left_middle1"], SMPLX_INDEX["right_middle1"]]

# (SMPL-X from, SMPL-X to, CMU from, CMU to, CMU segment whose rotation orients the CMU vector,
#  weight).  The SMPL-X vector is oriented by the rotation of the parent of "to" (or, for side
#  vectors, by the joint both ends hang from).
BONES = [
    ("pelvis", "spine1", "hip", "abdomen", "hip", 2.0),
    ("right_hip", "left_hip", "rThigh", "lThigh", "hip", 2.0),
    ("spine1", "spine2", "hip", "abdomen", "spine1*", 1.0),   # * = halfway hip -> abdomen
    ("spine2", "spine3", "abdomen", "chest", "abdomen", 1.0),
    ("spine3", "neck", "chest", "neck", "chest", 2.0),
    ("right_collar", "left_collar", "rCollar", "lCollar", "chest", 1.0),
    ("spine3", "left_collar", "chest", "lCollar", "chest", 0.5),
    ("spine3", "right_collar", "chest", "rCollar", "chest", 0.5),
    ("neck", "head", "neck", "head", "neck", 1.0),
    ("head", "left_eye_smplhf", "head", "leftEye", "head", 0.5),
    ("head", "right_eye_smplhf", "head", "rightEye", "head", 0.5),
    ("left_collar", "left_shoulder", "lCollar", "lShldr", "lCollar", 1.0),
    ("left_shoulder", "left_elbow", "lShldr", "lForeArm", "lShldr", 2.0),
    ("left_elbow", "left_wrist", "lForeArm", "lHand", "lForeArm", 2.0),
    ("left_wrist", "left_middle1", "lHand", "lMid1", "lHand", 0.5),
    ("right_collar", "right_shoulder", "rCollar", "rShldr", "rCollar", 1.0),
    ("right_shoulder", "right_elbow", "rShldr", "rForeArm", "rShldr", 2.0),
    ("right_elbow", "right_wrist", "rForeArm", "rHand", "rForeArm", 2.0),
    ("right_wrist", "right_middle1", "rHand", "rMid1", "rHand", 0.5),
    ("left_hip", "left_knee", "lThigh", "lShin", "lThigh", 2.0),
    ("left_knee", "left_ankle", "lShin", "lFoot", "lShin", 2.0),
    ("left_ankle", "left_foot", "lFoot", "lFoot_end", "lFoot", 1.0),
    ("right_hip", "right_knee", "rThigh", "rShin", "rThigh", 2.0),
    ("right_knee", "right_ankle", "rShin", "rFoot", "rShin", 2.0),
    ("right_ankle", "right_foot", "rFoot", "rFoot_end", "rFoot", 1.0),
]

# twist (about the child bone) is not observed for these joints: keep it small
TWIST_REG = {"left_elbow": (0, 0.05), "right_elbow": (0, 0.05), "left_wrist": (0, 0.05),
             "right_wrist": (0, 0.05), "neck": (1, 0.02), "head": (1, 0.02)}


def log(msg, fh=None):
    print(msg, flush=True)
    if fh is not None:
        fh.write(msg + "\n")
        fh.flush()


# ---------------------------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------------------------

def load_cmu():
    parts = []
    for fname, source in (("cmu_poses.npz", "main"), ("cmu_poses_extra.npz", "extra")):
        d = np.load(DATA / fname)
        names = [str(n) for n in d["joint_names"]]
        clips = np.array([f"{source}:{c}" for c in d["clip_names"]])
        parts.append(dict(names=names, parents=d["parents"], offsets=d["offsets"],
                          rot_index=d["rot_index"], positions=d["positions"],
                          rotations=d["rotations"], clip=clips[d["clip_index"]],
                          frame_index=d["frame_index"], source=source))
    assert parts[0]["names"] == parts[1]["names"]
    assert np.allclose(parts[0]["offsets"], parts[1]["offsets"])
    cat = lambda k: np.concatenate([p[k] for p in parts])  # noqa: E731
    return dict(names=parts[0]["names"], parents=parts[0]["parents"],
                offsets=parts[0]["offsets"], rot_index=parts[0]["rot_index"],
                positions=cat("positions"), rotations=cat("rotations"), clip=cat("clip"),
                frame_index=cat("frame_index"))


def heldout_clips(clips):
    """~10% of the clips of each source file, fixed by a seed."""
    rng = np.random.default_rng(HELDOUT_SEED)
    out = []
    for source in ("main", "extra"):
        c = sorted(x for x in set(clips) if x.startswith(source + ":"))
        k = max(1, int(round(HELDOUT_FRACTION * len(c))))
        out += [c[i] for i in sorted(rng.choice(len(c), k, replace=False))]
    return sorted(out)


def cmu_global_rotations(cmu, idx):
    """World rotation of every CMU joint frame, from the stored local rotations (n, 27, 3, 3)."""
    rot = torch.as_tensor(cmu["rotations"][idx])
    ri = cmu["rot_index"]
    n = rot.shape[0]
    G = [None] * len(ri)
    eye = torch.eye(3).expand(n, 3, 3)
    for j, p in enumerate(cmu["parents"]):
        Rl = lbs.batch_rodrigues(rot[:, ri[j]]) if ri[j] >= 0 else eye
        G[j] = Rl if p < 0 else G[p] @ Rl
    return torch.stack(G, 1)


def slerp_half(Ra, Rb):
    """The rotation halfway between Ra and Rb (n, 3, 3)."""
    rel = matrix_to_axis_angle(Ra.transpose(1, 2) @ Rb)
    return Ra @ lbs.batch_rodrigues(0.5 * rel)


# ---------------------------------------------------------------------------------------------
# the body's skeleton
# ---------------------------------------------------------------------------------------------

def rest_skeleton():
    """Rest joints (55, 3) of the free body (models/body_free.npz)."""
    from sketch2pose_addon.core.body_model import load_body
    return load_body().joints_rest.float()


class FitSkeleton:
    """FK over FIT_JOINTS with the 22 body rotations (eyes, middle1 follow their parents)."""

    def __init__(self, joints_rest):
        self.rest = joints_rest[FIT_JOINTS]
        pos = {j: i for i, j in enumerate(FIT_JOINTS)}
        self.parents = [-1] + [pos[SMPLX_PARENTS[j]] for j in FIT_JOINTS[1:]]
        self.index = {j: i for i, j in enumerate(FIT_JOINTS)}

    def __call__(self, aa22):
        B = aa22.shape[0]
        R = lbs.batch_rodrigues(aa22.reshape(B, 22, 3))
        eye = torch.eye(3).expand(B, len(FIT_JOINTS) - 22, 3, 3)
        joints, world = lbs.forward_kinematics(torch.cat([R, eye], 1), self.rest, self.parents)
        return joints, world[..., :3, :3]


# ---------------------------------------------------------------------------------------------
# the fit
# ---------------------------------------------------------------------------------------------

def bone_targets(cmu, idx, sk: FitSkeleton):
    """Target unit vectors (n, Bn, 3) for the body bones."""
    names = cmu["names"]
    J = lambda n: names.index(n)  # noqa: E731
    P = torch.as_tensor(cmu["positions"][idx])
    G = cmu_global_rotations(cmu, idx)
    # rest positions of the CMU skeleton
    rest_c = np.zeros((len(names), 3), np.float32)
    for j, p in enumerate(cmu["parents"]):
        if p >= 0:
            rest_c[j] = rest_c[p] + cmu["offsets"][j]
    rest_c = torch.as_tensor(rest_c)
    rest_b = sk.rest
    half = slerp_half(G[:, J("hip")], G[:, J("abdomen")])
    out = []
    for a, b, ca, cb, seg, _ in BONES:
        Gs = half if seg == "spine1*" else G[:, J(seg)]
        d_pos = torch.nn.functional.normalize(P[:, J(cb)] - P[:, J(ca)], dim=-1)
        r_c = torch.nn.functional.normalize(rest_c[J(cb)] - rest_c[J(ca)], dim=-1)
        r_b = torch.nn.functional.normalize(
            rest_b[sk.index[SMPLX_INDEX[b]]] - rest_b[sk.index[SMPLX_INDEX[a]]], dim=-1)
        # the CMU segment's rotation, corrected to reproduce the measured direction exactly
        pred = Gs @ r_c
        corr = rotation_between(pred, d_pos)
        out.append(torch.nn.functional.normalize((corr @ Gs @ r_b[:, None])[..., 0], dim=-1))
    return torch.stack(out, 1)


def rotation_between(u, v):
    """Minimal rotations (n, 3, 3) taking unit vectors u to v (n, 3)."""
    axis = torch.cross(u, v, dim=-1)
    s = axis.norm(dim=-1, keepdim=True)
    c = (u * v).sum(-1, keepdim=True)
    ang = torch.atan2(s, c)
    aa = torch.nn.functional.normalize(axis, dim=-1) * ang
    aa = torch.where(s > 1e-8, aa, torch.zeros_like(aa))
    return lbs.batch_rodrigues(aa)


def kabsch(rest_vecs, target_vecs, w):
    """Rotation R (n, 3, 3) with R @ rest ~ target (vectors (k, 3) / (n, k, 3), weights (k,))."""
    H = torch.einsum("k,ki,nkj->nij", w, rest_vecs, target_vecs)
    U, _, Vt = torch.linalg.svd(H)
    d = torch.sign(torch.linalg.det(Vt.transpose(1, 2) @ U.transpose(1, 2)))
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    return Vt.transpose(1, 2) @ D @ U.transpose(1, 2)


def swing_init(targets, sk: FitSkeleton):
    """Start pose: each joint's world rotation = its parent's + the minimal swing onto its
    target bone(s) (several bones: best rotation by Kabsch)."""
    n = targets.shape[0]
    rest = sk.rest
    groups = {}
    for k, (a, b, *_rest) in enumerate(BONES):
        jb = SMPLX_INDEX[b]
        owner = SMPLX_PARENTS[jb]     # the joint whose rotation orients a -> b
        groups.setdefault(owner, []).append(k)
    world = [None] * 22
    local = torch.zeros(n, 22, 3)
    for j in range(22):
        parent_world = torch.eye(3).expand(n, 3, 3) if j == 0 else world[SMPLX_PARENTS[j]]
        ks = groups.get(j, [])
        if not ks:
            world[j] = parent_world
            continue
        rv = torch.stack([torch.nn.functional.normalize(
            rest[sk.index[SMPLX_INDEX[BONES[k][1]]]] - rest[sk.index[SMPLX_INDEX[BONES[k][0]]]],
            dim=-1) for k in ks])
        tv = targets[:, ks]
        if len(ks) == 1:
            cur = (parent_world @ rv[0])
            world[j] = rotation_between(cur, tv[:, 0]) @ parent_world
            if SMPLX_JOINT_NAMES[j] in HINGE_BEND:
                world[j] = hinge_frame(j, world[j], rv[0], tv[:, 0], targets, rest, sk)
        else:
            w = torch.tensor([BONES[k][5] for k in ks])
            world[j] = kabsch(rv, tv, w)
        local[:, j] = matrix_to_axis_angle(parent_world.transpose(1, 2) @ world[j])
    return local


# Limbs whose child joint is a hinge: the direction (rest frame of the limb) the child bone
# swings to when the hinge flexes. Elbows flex forward (+Z), knees backward (-Z).
HINGE_BEND = {"left_shoulder": (0, 0, 1), "right_shoulder": (0, 0, 1),
              "left_hip": (0, 0, -1), "right_hip": (0, 0, -1)}


def hinge_frame(j, swing_world, r_limb, t_limb, targets, rest, sk):
    """World rotation of a limb root (shoulder, hip) whose twist puts the bend of the
    elbow/knee in the hinge's flexion plane; the swing-only rotation where the limb is
    nearly straight."""
    name = SMPLX_JOINT_NAMES[j]
    child = [k for k, b in enumerate(BONES)
             if b[0] == name and SMPLX_PARENTS[SMPLX_INDEX[b[1]]] == j][0]
    t_next = targets[:, child + 1]               # the next bone (elbow->wrist, knee->ankle)
    perp = t_next - (t_next * t_limb).sum(-1, keepdim=True) * t_limb
    bent = perp.norm(dim=-1) > math.sin(0.25)
    bend_rest = torch.tensor(HINGE_BEND[name], dtype=torch.float32)
    bend_rest = torch.nn.functional.normalize(bend_rest - (bend_rest @ r_limb) * r_limb, dim=0)
    frame = kabsch(torch.stack([r_limb, bend_rest]),
                   torch.stack([t_limb, torch.nn.functional.normalize(perp, dim=-1)], 1),
                   torch.tensor([1.0, 1.0]))
    return torch.where(bent[:, None, None], frame, swing_world)


def bone_vectors(joints, sk: FitSkeleton):
    a = [sk.index[SMPLX_INDEX[b[0]]] for b in BONES]
    b = [sk.index[SMPLX_INDEX[b[1]]] for b in BONES]
    return torch.nn.functional.normalize(joints[:, b] - joints[:, a], dim=-1)


def twist_penalty(aa22):
    p = aa22.reshape(aa22.shape[0], 22, 3)
    out = 0.0
    for name, (axis, w) in TWIST_REG.items():
        out = out + w * p[:, SMPLX_INDEX[name], axis] ** 2
    return out


def fit_chunk(targets, sk, iters=60, w_limit=1.0, w_reg=1e-3):
    bw = torch.tensor([b[5] for b in BONES])
    x = swing_init(targets, sk).reshape(-1, 66).clone().requires_grad_(True)
    opt = torch.optim.LBFGS([x], lr=1.0, max_iter=iters, history_size=20,
                            line_search_fn="strong_wolfe", tolerance_grad=1e-9,
                            tolerance_change=1e-12)

    def energy(per_item=False):
        joints, _ = sk(x)
        v = bone_vectors(joints, sk)
        e = (bw * ((v - targets) ** 2).sum(-1)).sum(-1)
        body = x[:, 3:]
        e = e + w_limit * joint_limit_penalty(body) + twist_penalty(x) + w_reg * (body ** 2).sum(-1)
        return e if per_item else e.sum()

    def closure():
        opt.zero_grad()
        e = energy()
        e.backward()
        return e

    opt.step(closure)
    with torch.no_grad():
        joints, _ = sk(x)
        v = bone_vectors(joints, sk)
        ang = torch.rad2deg(torch.acos((v * targets).sum(-1).clamp(-1, 1)))
    return x.detach(), ang


# ---------------------------------------------------------------------------------------------
# augmentation
# ---------------------------------------------------------------------------------------------

def _R(axis, ang):
    v = torch.zeros(ang.shape[0], 3)
    v[:, "xyz".index(axis)] = ang
    return lbs.batch_rodrigues(v)


def _mirror_aa(aa):
    return aa * torch.tensor([1.0, -1.0, -1.0])


def _u(rng, n, lo, hi):
    return torch.as_tensor(rng.uniform(lo, hi, n), dtype=torch.float32)


def _leg(rng, n, flex, abd, twist, knee, ankle):
    """Left hip/knee/ankle axis-angle from hip flexion (+ = thigh forward), abduction,
    external twist, knee flexion, ankle plantarflexion (radians, (lo, hi) ranges)."""
    hip = _R("x", -_u(rng, n, *flex)) @ _R("z", _u(rng, n, *abd)) @ _R("y", _u(rng, n, *twist))
    return (matrix_to_axis_angle(hip),
            torch.stack([_u(rng, n, *knee), torch.zeros(n), torch.zeros(n)], 1),
            torch.stack([_u(rng, n, *ankle), torch.zeros(n), torch.zeros(n)], 1))


LEG_TEMPLATES = {
    # flex, abd, twist, knee, ankle
    "kneel_up": ((-0.3, 0.15), (-0.1, 0.3), (-0.2, 0.3), (1.35, 1.75), (0.3, 0.9)),
    "kneel_heels": ((0.9, 1.5), (-0.05, 0.4), (-0.2, 0.3), (2.3, 2.7), (0.5, 1.0)),
    "kneel_front": ((1.2, 1.9), (-0.1, 0.4), (-0.2, 0.3), (1.3, 1.9), (-0.4, 0.1)),
    "crouch": ((1.7, 2.5), (0.1, 0.6), (0.0, 0.5), (1.9, 2.65), (-0.75, -0.2)),
    "sit_long": ((1.2, 1.7), (-0.05, 0.4), (-0.2, 0.5), (0.0, 0.6), (-0.2, 0.6)),
    "sit_cross": ((0.9, 1.5), (0.5, 1.1), (0.3, 0.9), (1.9, 2.5), (-0.2, 0.5)),
    "crawl": ((1.3, 1.8), (-0.05, 0.3), (-0.2, 0.3), (1.3, 1.8), (0.2, 0.9)),
    "lie_legs": ((-0.2, 0.5), (-0.1, 0.4), (-0.3, 0.5), (0.0, 1.2), (0.0, 0.8)),
}


def augment(base_go, base_bp, rng, n_per_kind=1500):
    """Synthetic poses of kinds CMU lacks, from random base poses (indices returned)."""
    kinds, gos, bps, bases = [], [], [], []
    N = base_bp.shape[0]
    J = lambda name: BODY_JOINT_NAMES.index(name)  # noqa: E731

    def legs(bp, n, tmpl_left, tmpl_right=None):
        tmpl_right = tmpl_right or tmpl_left
        for side, tmpl in (("left", tmpl_left), ("right", tmpl_right)):
            hip, knee, ankle = _leg(rng, n, *LEG_TEMPLATES[tmpl])
            if side == "right":
                hip, knee, ankle = _mirror_aa(hip), _mirror_aa(knee), _mirror_aa(ankle)
            bp[:, J(f"{side}_hip")] = hip
            bp[:, J(f"{side}_knee")] = knee
            bp[:, J(f"{side}_ankle")] = ankle

    def upright(n, pitch=(-0.15, 0.15)):
        # forward lean (+x = bending forward) and a small roll/yaw
        return matrix_to_axis_angle(_R("y", _u(rng, n, -0.3, 0.3)) @ _R("x", _u(rng, n, *pitch))
                                    @ _R("z", _u(rng, n, -0.1, 0.1)))

    def spine_bend(bp, n, flex=(-0.1, 0.3), side=(-0.15, 0.15), twist=(-0.15, 0.15)):
        for name in ("spine1", "spine2", "spine3"):
            bp[:, J(name)] = torch.stack([_u(rng, n, *flex), _u(rng, n, *twist),
                                          _u(rng, n, *side)], 1)

    recipes = ["kneel_up", "kneel_heels", "kneel_one", "crouch", "sit_long", "sit_cross",
               "crawl", "lie_back", "lie_front", "lie_side", "reach"]
    for kind in recipes:
        n = n_per_kind
        idx = rng.integers(0, N, n)
        bp = base_bp[idx].clone().reshape(n, 21, 3)
        go = base_go[idx].clone()
        if kind in ("kneel_up", "kneel_heels", "crouch", "sit_long", "sit_cross"):
            legs(bp, n, kind)
            pitch = {"crouch": (0.2, 0.8), "sit_long": (-0.35, 0.15)}.get(kind, (-0.15, 0.25))
            go = upright(n, pitch)
            if kind == "crouch":
                spine_bend(bp, n, flex=(0.0, 0.35))
        elif kind == "kneel_one":
            legs(bp, n, "kneel_up", "kneel_front")
            flip = torch.as_tensor(rng.random(n) < 0.5)
            mir_bp = bp.reshape(n, 63).clone()
            from sketch2pose_addon.core.prior import mirror_body_pose
            mir_bp = mirror_body_pose(mir_bp).reshape(n, 21, 3)
            bp = torch.where(flip[:, None, None], mir_bp, bp)
            go = upright(n, (-0.1, 0.25))
        elif kind == "crawl":
            legs(bp, n, "crawl")
            for side, s in (("left", 1.0), ("right", -1.0)):
                # arms pointing down to the floor from a horizontal torso: forward 80-100 deg
                sh = _R("y", -s * _u(rng, n, 1.2, 1.8)) @ _R("z", s * _u(rng, n, -0.3, 0.2))
                bp[:, J(f"{side}_shoulder")] = matrix_to_axis_angle(sh)
                bp[:, J(f"{side}_elbow")] = torch.stack(
                    [torch.zeros(n), -s * _u(rng, n, 0.0, 0.5), torch.zeros(n)], 1)
            spine_bend(bp, n, flex=(-0.2, 0.15))
            go = matrix_to_axis_angle(_R("y", _u(rng, n, -0.3, 0.3))
                                      @ _R("x", _u(rng, n, 1.35, 1.75)))
        elif kind.startswith("lie_"):
            # keep half of the base legs, straighten the others
            straight = torch.as_tensor(rng.random(n) < 0.5)
            bp2 = bp.clone()
            legs(bp2, n, "lie_legs")
            bp = torch.where(straight[:, None, None], bp2, bp)
            Rb = lbs.batch_rodrigues(go)
            if kind == "lie_back":
                Rl = _R("x", -_u(rng, n, 1.4, 1.75))
            elif kind == "lie_front":
                Rl = _R("x", _u(rng, n, 1.4, 1.75))
            else:
                sgn = torch.as_tensor(np.where(rng.random(n) < 0.5, 1.0, -1.0), dtype=torch.float32)
                Rl = _R("z", sgn * _u(rng, n, 1.35, 1.8))
            go = matrix_to_axis_angle(Rl @ Rb)
        elif kind == "reach":
            for side, s in (("left", 1.0), ("right", -1.0)):
                choice = rng.integers(0, 3, n)
                up = _R("z", s * _u(rng, n, 1.3, 2.8)) @ _R("y", -s * _u(rng, n, -0.4, 0.6))
                across = _R("y", -s * _u(rng, n, 1.6, 2.5)) @ _R("z", s * _u(rng, n, -0.2, 0.8))
                back = _R("y", s * _u(rng, n, 0.4, 1.1)) @ _R("z", s * _u(rng, n, -1.2, 0.3))
                Rs = torch.where(torch.as_tensor(choice == 0)[:, None, None], up,
                                 torch.where(torch.as_tensor(choice == 1)[:, None, None],
                                             across, back))
                keep = torch.as_tensor(rng.random(n) < 0.3)
                new = matrix_to_axis_angle(Rs)
                bp[:, J(f"{side}_shoulder")] = torch.where(keep[:, None],
                                                           bp[:, J(f"{side}_shoulder")], new)
                bp[:, J(f"{side}_elbow")] = torch.where(
                    keep[:, None], bp[:, J(f"{side}_elbow")],
                    torch.stack([torch.zeros(n), -s * _u(rng, n, 0.0, 0.6), torch.zeros(n)], 1))
            spine_bend(bp, n, flex=(-0.35, 0.45), side=(-0.35, 0.35), twist=(-0.35, 0.35))
        # noise, then clamp into the joint limits
        bp = bp + torch.as_tensor(rng.normal(0, 0.04, bp.shape), dtype=torch.float32)
        bp = torch.maximum(torch.minimum(bp, JOINT_LIMITS_HI), JOINT_LIMITS_LO)
        kinds += [kind] * n
        gos.append(go)
        bps.append(bp.reshape(n, 63))
        bases.append(idx)
    return kinds, torch.cat(gos), torch.cat(bps), np.concatenate(bases)


# ---------------------------------------------------------------------------------------------

def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--limit", type=int, default=0, help="only the first N poses (testing)")
    ap.add_argument("--chunk", type=int, default=4096)
    ap.add_argument("--iters", type=int, default=80)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--aug-per-kind", type=int, default=1500)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fh = open(out.with_suffix(".log"), "w")
    t0 = time.time()

    cmu = load_cmu()
    N = len(cmu["positions"]) if not args.limit else args.limit
    held = heldout_clips(cmu["clip"])
    log(f"{N} CMU poses, {len(set(cmu['clip']))} clips, {len(held)} held out", fh)
    sk = FitSkeleton(rest_skeleton())

    go = torch.zeros(N, 3)
    bp = torch.zeros(N, 63)
    res = torch.zeros(N, len(BONES))
    for s in range(0, N, args.chunk):
        idx = np.arange(s, min(N, s + args.chunk))
        targets = bone_targets(cmu, idx, sk)
        x, ang = fit_chunk(targets, sk, iters=args.iters)
        go[idx], bp[idx], res[idx] = x[:, :3], x[:, 3:], ang
        log(f"  fitted {idx[-1] + 1}/{N}  mean bone error {ang.mean():.2f} deg  "
            f"({time.time() - t0:.0f} s)", fh)

    clip = cmu["clip"][:N]
    heldout = np.isin(clip, held)
    lim = joint_limit_penalty(bp)
    log(f"fit: mean bone-direction error {res.mean():.2f} deg, median pose "
        f"{res.mean(1).median():.2f}, 95th pct pose {res.mean(1).quantile(0.95):.2f}, "
        f"max bone 99th pct {res.quantile(0.99):.1f}; poses outside limits "
        f"(penalty > 0.01): {(lim > 0.01).float().mean() * 100:.1f}%", fh)
    for k, b in enumerate(BONES):
        log(f"  {b[0]:>14s} -> {b[1]:<16s} {res[:, k].mean():6.2f} deg", fh)

    rng = np.random.default_rng(7)
    kinds, ago, abp, base = augment(go, bp, rng, args.aug_per_kind)
    log(f"augmentation: {len(kinds)} poses of {len(set(kinds))} kinds", fh)

    np.savez_compressed(
        out,
        global_orient=torch.cat([go, ago]).numpy().astype(np.float32),
        body_pose=torch.cat([bp, abp]).numpy().astype(np.float32),
        kind=np.array(["cmu"] * N + kinds),
        heldout=np.concatenate([heldout, heldout[base]]),
        clip=np.concatenate([clip, clip[base]]),
        frame_index=np.concatenate([cmu["frame_index"][:N], -np.ones(len(kinds), int)]),
        residual_deg=np.concatenate([res.mean(1).numpy(), np.zeros(len(kinds))]).astype(np.float32),
        heldout_clips=np.array(held),
        bone_names=np.array([f"{b[0]}->{b[1]}" for b in BONES]),
        bone_residual_deg=res.mean(0).numpy())
    log(f"wrote {out} ({time.time() - t0:.0f} s)", fh)


if __name__ == "__main__":
    main()
