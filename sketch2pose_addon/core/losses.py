"""The energy terms of the fits (paper Eq. 1 and Eq. 4), as short functions of tensors.

All geometry is in the viewer frame (x right, y up, z toward the viewer, metres); drawn 2D
keypoints are converted into that frame (y flipped, pixels times metres-per-pixel) by the
caller, so every 2D term compares like with like. Bones are the 17 ``SKETCH_BONES``; a term
only sees the bones (or joints) whose ``valid`` flag is set — undrawn joints drop out.
Each function returns a (B,) tensor, one energy per batch item.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from .joint_names import KEYPOINT_INDEX, SKETCH_BONES

BONE_PARENTS = torch.tensor([KEYPOINT_INDEX[a] for a, _ in SKETCH_BONES])
BONE_CHILDREN = torch.tensor([KEYPOINT_INDEX[b] for _, b in SKETCH_BONES])
FOOT_BONES = tuple(i for i, (a, b) in enumerate(SKETCH_BONES) if b.endswith("_toe"))
REGULARITY_ANGLE = math.radians(17.0)      # Hess and Field 1999, as in the paper


def bone_vectors(joints18: torch.Tensor, parents=None) -> torch.Tensor:
    """(B, 18, D) keypoint positions -> (B, 17, D) bone vectors (child - parent).

    ``parents`` (17,) optionally replaces each bone's parent joint (see ``drawn_bones``)."""
    pa = BONE_PARENTS if parents is None else torch.as_tensor(parents, dtype=torch.long)
    return joints18[:, BONE_CHILDREN] - joints18[:, pa]


def drawn_bones(visible) -> tuple[np.ndarray, np.ndarray]:
    """The bones the 2D terms can use when some joints are not drawn.

    A bone whose parent joint is missing is measured from the nearest drawn ancestor instead
    (no spine drawn: the pelvis -> neck line stands for the torso). Returns (parents (17,)
    keypoint indices, valid (17,) bool: child drawn and some ancestor drawn)."""
    vis = np.asarray(visible, bool)
    parent_of = {KEYPOINT_INDEX[b]: KEYPOINT_INDEX[a] for a, b in SKETCH_BONES}
    parents = BONE_PARENTS.numpy().copy()
    valid = np.zeros(len(SKETCH_BONES), bool)
    for i, (a, b) in enumerate(SKETCH_BONES):
        p = KEYPOINT_INDEX[a]
        while not vis[p] and p in parent_of:
            p = parent_of[p]
        parents[i] = p
        valid[i] = bool(vis[KEYPOINT_INDEX[b]] and vis[p])
    return parents, valid


def _masked_sum(values: torch.Tensor, mask) -> torch.Tensor:
    m = torch.as_tensor(mask, dtype=values.dtype)
    return (values * m).sum(-1)


def reprojection_loss(pred2d, target2d, weights) -> torch.Tensor:
    """E_2D = sum_j w_j |x^_j - x_j|^2 (Eq. 1). pred2d (B, 18, 2), target2d (18, 2), weights (18,)."""
    d = ((pred2d - target2d) ** 2).sum(-1)
    return _masked_sum(d, weights)


def parallel_loss(pred_bones2d, drawn_bones2d, valid, eps: float = 1e-9,
                  robust: float | None = None) -> torch.Tensor:
    """E_parallel = sum_i w_i rho((b_i^2D / |b_i^2D| . n_i)^2), n_i the normal of the drawn
    bone i: the squared sine of the angle between the bone and the drawn line.

    Only the line matters (as in the paper); the rough fit starts on the right side of it.
    ``valid`` (17,): bool mask or per-bone weights w_i (see ``parallel_weights``). ``robust``:
    None for rho(x) = x (the paper), or a scale tau (the sine of an angle): Geman-McClure
    rho(x) = tau^2 x / (x + tau^2), quadratic below tau and bounded above, so a bone drawn
    through a misplaced joint stops pulling once it is far off.
    """
    drawn = torch.as_tensor(drawn_bones2d, dtype=pred_bones2d.dtype)
    n = torch.stack([-drawn[:, 1], drawn[:, 0]], -1)
    n = n / (n.norm(dim=-1, keepdim=True) + eps)
    b = pred_bones2d / torch.sqrt((pred_bones2d ** 2).sum(-1, keepdim=True) + eps)
    x = ((b * n).sum(-1)) ** 2
    if robust is not None:
        t2 = float(robust) ** 2
        x = t2 * x / (x + t2)
    return _masked_sum(x, valid)


def parallel_weights(keypoints, parents=None, valid=None, noise: float = 0.0,
                     tolerance: float = 0.2, confidence: bool = True) -> np.ndarray:
    """Per-bone weights (17,) of E_parallel from how well each drawn direction is known.

    A joint placed with an error of sigma pixels (across the bone) turns a bone of drawn
    length l by about sigma / l radians; against a tolerance tau (radians) the bone gets the
    inverse-variance share w = l^2 / (l^2 + (sigma / tau)^2), so long bones keep weight ~1 and
    a short forearm or foot drawn from detected joints lets the lifter and the prior decide.
    sigma = ``noise`` x the figure's size (bounding-box diagonal of the drawn joints); 0:
    exact joints, w = 1. ``confidence``: times the smaller confidence of the bone's two joints.
    keypoints (18, 3): pixels and confidence; ``parents`` / ``valid`` as from ``drawn_bones``.
    """
    kp = np.asarray(keypoints, float)
    if parents is None or valid is None:
        parents, valid = drawn_bones(kp[:, 2] > 0)
    ch = BONE_CHILDREN.numpy()
    w = np.asarray(valid, float).copy()
    if confidence:
        w *= np.minimum(kp[ch, 2], kp[parents, 2]).clip(0.0, 1.0)
    if noise > 0:
        vis = kp[:, 2] > 0
        pts = kp[vis, :2]
        size = float(np.linalg.norm(pts.max(0) - pts.min(0))) if len(pts) > 1 else 1.0
        sigma = noise * size / max(tolerance, 1e-6)
        length2 = ((kp[ch, :2] - kp[parents, :2]) ** 2).sum(-1)
        w *= length2 / (length2 + sigma ** 2)
    return w


def foreshortening_loss(pred_bones2d, lengths, phi, valid, eps: float = 1e-12) -> torch.Tensor:
    """E_f = sum_i (|b_i^2D| - L_i phi_i)^2 with the rough fit's fixed bone lengths L_i."""
    target = torch.as_tensor(np.asarray(lengths) * np.asarray(phi), dtype=pred_bones2d.dtype)
    length2d = torch.sqrt((pred_bones2d ** 2).sum(-1) + eps)
    return _masked_sum((length2d - target) ** 2, valid)


def depth_angle_loss(bones3d, sin_target, weights, eps: float = 1e-9) -> torch.Tensor:
    """sum_i w_i (|sin beta_i| - sin beta*_i)^2, beta_i the angle of 3D bone i out of the
    picture plane: E_f in angles. Unlike E_f on lengths (flat to the fourth order at
    beta = 0) it holds a bone that should stay in the picture plane (sin beta* = 0) there."""
    st = torch.as_tensor(np.asarray(sin_target, float), dtype=bones3d.dtype)
    s = torch.sqrt(bones3d[..., 2] ** 2 + eps) / torch.sqrt((bones3d ** 2).sum(-1) + eps)
    return _masked_sum((s - st) ** 2, weights)


def _related_pairs():
    """Bone pairs that regularity may tie: the two sides' counterparts (left/right forearm …)
    and consecutive bones of one chain (a straight drawn limb or spine stays straight)."""
    from .joint_names import mirror_name
    names = [f"{a}>{b}" for a, b in SKETCH_BONES]
    symmetric, chain = set(), set()
    for i, (a, b) in enumerate(SKETCH_BONES):
        m = f"{mirror_name(a)}>{mirror_name(b)}"
        if m != names[i] and m in names:
            symmetric.add(tuple(sorted((i, names.index(m)))))
        for j, (c, d) in enumerate(SKETCH_BONES):
            if c == b and not (a == "pelvis" and "hip" in b):
                chain.add(tuple(sorted((i, j))))
    return symmetric, chain


SYMMETRIC_PAIRS, CHAIN_PAIRS = _related_pairs()
RELATED_PAIRS = SYMMETRIC_PAIRS | CHAIN_PAIRS
PAIR_SCOPES = {"related": RELATED_PAIRS, "symmetric": SYMMETRIC_PAIRS, "chain": CHAIN_PAIRS,
               "none": set()}


def regularity_targets(drawn_bones2d, valid, min_length=0.0, angle=REGULARITY_ANGLE,
                       scope: str = "related", feet: bool = True):
    """Which drawn bones the regularity term ties together (paper Sec. 5, "Regularity").

    Returns (pairs (P, 2) long, signs (P,) +1 parallel / -1 anti-parallel, feet (F,) long):
    pairs of drawn bones whose 2D lines are within ``angle`` of each other, and foot bones
    (ankle -> toe) within ``angle`` of the horizontal (the floor). Bones shorter than
    ``min_length`` (2D, same units as the input) have unreliable directions and are skipped.
    ``scope``: "all" pairs of bones, or only "related" ones (``RELATED_PAIRS``), or only
    "symmetric" / "chain" ones, or "none"; ``feet``: include the floor rule.
    """
    d = np.asarray(drawn_bones2d, float)
    length = np.linalg.norm(d, axis=-1)
    ok = np.asarray(valid, bool) & (length > max(min_length, 1e-9))
    u = d / np.maximum(length[:, None], 1e-9)
    pairs, signs = [], []
    cos_thr = math.cos(angle)
    for i in range(len(d)):
        for j in range(i + 1, len(d)):
            if ok[i] and ok[j] and (scope == "all" or (i, j) in PAIR_SCOPES[scope]):
                c = float(u[i] @ u[j])
                if abs(c) >= cos_thr:
                    pairs.append((i, j))
                    signs.append(1.0 if c > 0 else -1.0)
    feet = [i for i in FOOT_BONES if feet and ok[i] and abs(u[i, 1]) <= math.sin(angle)]
    return (torch.tensor(pairs, dtype=torch.long).reshape(-1, 2),
            torch.tensor(signs, dtype=torch.float32), torch.tensor(feet, dtype=torch.long))


def regularity_loss(bones3d, pairs, signs, feet, eps: float = 1e-9) -> torch.Tensor:
    """E_reg: squared differences of unit 3D bone directions from their targets.

    A pair (i, j) of parallel drawn bones wants d_i = s d_j; a flat drawn foot wants its 3D
    direction in the floor plane (the viewer's horizontal plane, y = 0 component).
    """
    d = bones3d / torch.sqrt((bones3d ** 2).sum(-1, keepdim=True) + eps)
    e = torch.zeros(bones3d.shape[0], dtype=bones3d.dtype)
    if len(pairs):
        s = signs.to(bones3d.dtype)[None, :, None]
        e = e + ((d[:, pairs[:, 0]] - s * d[:, pairs[:, 1]]) ** 2).sum((-1, -2))
    if len(feet):
        e = e + (d[:, feet, 1] ** 2).sum(-1)
    return e


def angle_prior(body_pose: torch.Tensor) -> torch.Tensor:
    """A simple naturalness term for when no learned prior is available.

    Small weight on all rotations, and a strong penalty on knees and elbows bending the
    wrong way (SMPL-X: knees bend about +x, elbows about the y axis toward the body).
    """
    p = body_pose.reshape(body_pose.shape[0], -1, 3)
    e = (p ** 2).sum((-1, -2)) * 0.01
    # body_pose index = SMPL-X joint index - 1: knees 4, 5 -> 3, 4; elbows 18, 19 -> 17, 18
    e = e + torch.relu(-p[:, 3, 0]) ** 2 * 10 + torch.relu(-p[:, 4, 0]) ** 2 * 10
    e = e + torch.relu(p[:, 17, 1]) ** 2 * 10 + torch.relu(-p[:, 18, 1]) ** 2 * 10
    return e
