"""Natural poses: the 2D->3D pose lifter (EFT-style prior) and the learned pose prior.

What replaces the paper's SPIN/EFT naturalness (Sec. 4.2, 5). Both are trained on CMU mocap
retargeted onto the free body by ``models/prepare_mocap.py`` / ``models/train_prior.py``; the
weights are ``models/pose_lifter.pt`` and ``models/pose_prior.pt``.

* ``load_lifter() -> PoseLifter``: a small MLP from the 18 normalised sketch keypoints (+ a
  visibility mask) to ``global_orient`` (viewer frame) and ``body_pose`` (21 joints), both
  SMPL-X axis-angle. It only predicts rotations; scale and 2D translation come from
  ``fit_scale_translation``.
* ``load_prior() -> PosePrior``: a Gaussian mixture on ``body_pose`` axis-angle with a
  differentiable ``neg_log_prob`` and the soft ``joint_limit_penalty``.

Keypoint normalisation (``normalize_keypoints`` / ``denormalize_keypoints``)::

    kp2d[:, 0] = (x_px - center[0]) / scale        # +x = image right
    kp2d[:, 1] = -(y_px - center[1]) / scale       # +y = image UP (viewer frame)
    x_px = kp2d[:, 0] * scale + center[0];  y_px = center[1] - kp2d[:, 1] * scale

``center`` is the centre of the visible joints' bounding box and ``scale`` half its larger
side, so visible joints lie in [-1, 1]. The viewer frame of ``interfaces.md`` (+X right, +Y up,
+Z toward the viewer, orthographic) is then the frame of the normalised keypoints.

EFT-style use (the rough fit, paper Sec. 4.2 Eq. 1)::

    import copy, torch
    from sketch2pose_addon.core import lbs, prior
    from sketch2pose_addon.core.body_model import load_body
    body = load_body()
    rest = body.joints_rest[:22]                        # pelvis + 21 body joints suffice
    kp2d, vis, center, scale = prior.normalize_keypoints(keypoints_px)      # numpy
    kp = torch.as_tensor(kp2d)[None]; vis_t = torch.as_tensor(vis)[None]
    lifter = copy.deepcopy(prior.load_lifter())       # fine-tune a private copy per sketch
    lifter.train()                                    # (no dropout/batch-norm: same maths)
    opt = torch.optim.Adam(lifter.parameters(), lr=1e-4, fused=True)  # EFT: Adam; fused =
                                                      # same maths, ~2x faster step on CPU
    for it in range(150):
        R = lifter(kp, vis_t, axis_angle=False)["rotmats"]          # (1, 22, 3, 3)
        joints, _ = lbs.forward_kinematics(R, rest, prior.BODY_PARENTS)
        j2d = joints[:, prior.KEYPOINT_SMPLX_INDICES, :2]                  # orthographic: drop z
        s, t = prior.fit_scale_translation(j2d, kp, vis_t)      # closed form, differentiable
        e2d = (vis_t[..., None] * (s[:, None, None] * j2d + t[:, None] - kp) ** 2).sum()
        opt.zero_grad(); e2d.backward(); opt.step()
    out = lifter(kp, vis_t)          # global_orient (viewer frame), body_pose: axis-angle
    # pixels of a model joint: denormalize_keypoints(s * j2d + t, center, scale);
    # metres -> pixels: multiply by s * scale.

On held-out CMU clips this brings the lifter's 6.6 deg mean bone-direction error on exact
projections down to 2.2 deg (models/README.md). Measured cost of the 150 iterations: 0.52 s
CPU on one loaded core (tests/bench/bench_prior.py). ``PosePrior.neg_log_prob(body_pose)``
can be added to the loss as an explicit term (its scale: about -65 for a typical held-out
pose, > 80 with knees bent backwards).
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Tuple

import numpy as np
import torch
from torch import nn

from .joint_names import (KEYPOINT_NAMES, KEYPOINT_SMPLX_INDICES, SMPLX_JOINT_NAMES,
                          SMPLX_PARENTS, mirror_name)

NUM_KEYPOINTS = len(KEYPOINT_NAMES)          # 18
NUM_BODY_JOINTS = 21                         # body_pose joints (SMPL-X 1..21)
BODY_PARENTS = list(SMPLX_PARENTS[:22])      # pelvis + 21 body joints
BODY_JOINT_NAMES = SMPLX_JOINT_NAMES[1:22]

LIFTER_FILE = "pose_lifter.pt"
PRIOR_FILE = "pose_prior.pt"


# ---------------------------------------------------------------------------------------------
# Rotations
# ---------------------------------------------------------------------------------------------

def rot6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """6D rotation (Zhou et al. 2019: first two columns) (..., 6) -> matrices (..., 3, 3)."""
    a1, a2 = x[..., 0:3], x[..., 3:6]
    b1 = nn.functional.normalize(a1, dim=-1)
    b2 = nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) as (w, x, y, z), w >= 0."""
    m = R
    t = torch.stack([
        1 + m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2],
        1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
        1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
        1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], dim=-1)
    # four candidate quaternions (Shepperd); take the best-conditioned one per item
    q0 = torch.stack([t[..., 0], m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                      m[..., 1, 0] - m[..., 0, 1]], dim=-1)
    q1 = torch.stack([m[..., 2, 1] - m[..., 1, 2], t[..., 1], m[..., 0, 1] + m[..., 1, 0],
                      m[..., 0, 2] + m[..., 2, 0]], dim=-1)
    q2 = torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], t[..., 2],
                      m[..., 1, 2] + m[..., 2, 1]], dim=-1)
    q3 = torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                      m[..., 1, 2] + m[..., 2, 1], t[..., 3]], dim=-1)
    cand = torch.stack([q0, q1, q2, q3], dim=-2)                  # (..., 4, 4)
    best = t.argmax(-1)
    q = torch.gather(cand, -2, best[..., None, None].expand(*best.shape, 1, 4))[..., 0, :]
    q = q / (2.0 * torch.sqrt(torch.gather(t, -1, best[..., None]).clamp_min(1e-12)))
    q = torch.where(q[..., :1] < 0, -q, q)
    return nn.functional.normalize(q, dim=-1)


def quaternion_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    w = q[..., :1].clamp(-1.0, 1.0)
    v = q[..., 1:]
    s = v.norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(s, w)
    # angle / sin(angle/2), series near zero
    small = s < 1e-6
    factor = torch.where(small, 2.0 / w.clamp_min(1e-6) * (1 + s * s / (6 * w * w + 1e-12)),
                         angle / s.clamp_min(1e-12))
    return v * factor


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) -> axis-angle (..., 3), angle in [0, pi]."""
    return quaternion_to_axis_angle(matrix_to_quaternion(R))


# ---------------------------------------------------------------------------------------------
# Soft joint limits (axis-angle components, radians, each joint in its parent's frame)
# ---------------------------------------------------------------------------------------------
# Body frame: Y up, faces +Z, +X = character's left.  Left-side joints are listed; right-side
# limits are their mirror image (x kept, y and z negated).  Signs, for the left side:
#   hip: -x = flexion (thigh forward), +z = abduction; knee: +x = flexion (shin back);
#   ankle: -x = dorsiflexion; spine/neck/head: +x = bending forward;
#   collar/shoulder: +z = raising the arm, -y = arm forward; elbow: -y = flexion;
#   wrist: -z = palm-side flexion.  Components are (x, y, z).
_LEFT_AND_CENTRE_LIMITS = {
    "spine1": ((-0.6, -0.6, -0.6), (1.0, 0.6, 0.6)),
    "spine2": ((-0.6, -0.6, -0.6), (1.0, 0.6, 0.6)),
    "spine3": ((-0.6, -0.6, -0.6), (1.0, 0.6, 0.6)),
    "neck": ((-0.8, -1.0, -0.7), (1.0, 1.0, 0.7)),
    "head": ((-0.9, -0.8, -0.6), (0.7, 0.8, 0.7)),
    "left_hip": ((-2.6, -1.0, -0.7), (0.85, 1.0, 1.6)),
    "left_knee": ((-0.05, -0.5, -0.3), (2.7, 0.5, 0.3)),
    "left_ankle": ((-1.0, -0.7, -0.7), (1.1, 0.7, 0.7)),
    "left_foot": ((-0.7, -0.3, -0.3), (0.5, 0.3, 0.3)),
    "left_collar": ((-0.5, -0.6, -0.4), (0.5, 0.5, 0.8)),
    "left_shoulder": ((-1.9, -2.6, -1.8), (1.9, 1.5, 2.9)),
    "left_elbow": ((-1.9, -2.8, -0.4), (1.9, 0.1, 0.4)),
    "left_wrist": ((-1.2, -0.7, -1.4), (1.2, 0.7, 1.3)),
}


def _limit_table() -> Tuple[torch.Tensor, torch.Tensor]:
    lo = torch.zeros(NUM_BODY_JOINTS, 3)
    hi = torch.zeros(NUM_BODY_JOINTS, 3)
    for i, name in enumerate(BODY_JOINT_NAMES):
        if name in _LEFT_AND_CENTRE_LIMITS:
            l, h = _LEFT_AND_CENTRE_LIMITS[name]
            lo[i], hi[i] = torch.tensor(l), torch.tensor(h)
        else:
            l, h = _LEFT_AND_CENTRE_LIMITS[mirror_name(name)]
            lo[i] = torch.tensor([l[0], -h[1], -h[2]])
            hi[i] = torch.tensor([h[0], -l[1], -l[2]])
    return lo, hi


JOINT_LIMITS_LO, JOINT_LIMITS_HI = _limit_table()   # (21, 3) each


def joint_limit_penalty(body_pose: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
    """Soft joint limits: sum of squared excess (radians^2) beyond the limit boxes, (B,).

    ``body_pose`` (B, 63) or (B, 21, 3) SMPL-X axis-angle. Zero inside the limits; a knee bent
    backwards by 0.5 rad past its limit costs 0.25.  ``margin`` widens every box.
    """
    p = body_pose.reshape(body_pose.shape[0], NUM_BODY_JOINTS, 3)
    lo = JOINT_LIMITS_LO.to(p) - margin
    hi = JOINT_LIMITS_HI.to(p) + margin
    excess = torch.relu(lo - p) + torch.relu(p - hi)
    return (excess ** 2).sum(dim=(1, 2))


def mirror_body_pose(body_pose: torch.Tensor, global_orient: Optional[torch.Tensor] = None):
    """Left/right mirror image of a pose (reflection x -> -x): swap sides, negate y and z."""
    p = body_pose.reshape(body_pose.shape[0], NUM_BODY_JOINTS, 3)
    perm = [BODY_JOINT_NAMES.index(mirror_name(n)) for n in BODY_JOINT_NAMES]
    sign = torch.tensor([1.0, -1.0, -1.0], dtype=p.dtype, device=p.device)
    out = (p[:, perm] * sign).reshape(body_pose.shape[0], -1)
    if global_orient is None:
        return out
    return out, global_orient * sign


# ---------------------------------------------------------------------------------------------
# Keypoint normalisation
# ---------------------------------------------------------------------------------------------

def normalize_keypoints(kp_px, min_confidence: float = 0.0):
    """Pixel keypoints (18, 3) [x right, y down, confidence] -> normalised y-up keypoints.

    Returns ``(kp2d (18, 2) float32, visible (18,) float32 0/1, center (2,), scale float)``.
    A joint is visible when its coordinates are finite and its confidence is > min_confidence
    (a NaN confidence counts as not visible). Invisible joints get kp2d = 0.
    Raises ValueError when fewer than two joints are visible or they all coincide.
    Inverse: ``denormalize_keypoints``.
    """
    kp = np.asarray(kp_px, dtype=np.float64)
    if kp.shape != (NUM_KEYPOINTS, 3):
        raise ValueError(f"expected keypoints of shape (18, 3), got {kp.shape}")
    conf = kp[:, 2]
    vis = np.isfinite(kp[:, :2]).all(1) & np.isfinite(conf) & (conf > min_confidence)
    if vis.sum() < 2:
        raise ValueError("fewer than two visible keypoints")
    pts = kp[vis, :2]
    lo, hi = pts.min(0), pts.max(0)
    center = (lo + hi) / 2.0
    scale = float((hi - lo).max() / 2.0)
    if not scale > 0:
        raise ValueError("the visible keypoints all coincide")
    out = np.zeros((NUM_KEYPOINTS, 2))
    out[vis, 0] = (kp[vis, 0] - center[0]) / scale
    out[vis, 1] = -(kp[vis, 1] - center[1]) / scale
    return out.astype(np.float32), vis.astype(np.float32), center.astype(np.float32), scale


def denormalize_keypoints(kp2d, center, scale):
    """Normalised y-up points (..., 2) -> pixels (..., 2) (x right, y down); numpy or torch."""
    x = kp2d[..., 0] * scale + center[0]
    y = center[1] - kp2d[..., 1] * scale
    if isinstance(kp2d, torch.Tensor):
        return torch.stack([x, y], dim=-1)
    return np.stack([x, y], axis=-1)


def normalize_keypoints_torch(kp2d: torch.Tensor, visible: torch.Tensor):
    """Batched normalisation of y-up 2D points (B, 18, 2) with mask (B, 18) (training/eval)."""
    big = torch.finfo(kp2d.dtype).max
    m = visible[..., None] > 0
    lo = torch.where(m, kp2d, torch.full_like(kp2d, big)).amin(1)
    hi = torch.where(m, kp2d, torch.full_like(kp2d, -big)).amax(1)
    center = (lo + hi) / 2
    scale = ((hi - lo).amax(-1) / 2).clamp_min(1e-6)
    out = (kp2d - center[:, None]) / scale[:, None, None]
    return out * m, center, scale


def fit_scale_translation(joints2d: torch.Tensor, kp2d: torch.Tensor, visible: torch.Tensor):
    """Least-squares weak-perspective alignment: s, t minimising sum_j v_j |s x_j + t - y_j|^2.

    joints2d (B, K, 2) model joints (orthographic: viewer-frame x, y), kp2d (B, K, 2) targets,
    visible (B, K) weights. Returns s (B,), t (B, 2); differentiable. s is kept positive.
    """
    w = visible[..., None]
    n = w.sum(1).clamp_min(1e-6)
    mx = (w * joints2d).sum(1) / n
    my = (w * kp2d).sum(1) / n
    xc, yc = joints2d - mx[:, None], kp2d - my[:, None]
    s = (w * xc * yc).sum((1, 2)) / (w * xc * xc).sum((1, 2)).clamp_min(1e-9)
    s = s.clamp_min(1e-3)
    t = my - s[:, None] * mx
    return s, t


# ---------------------------------------------------------------------------------------------
# The lifter
# ---------------------------------------------------------------------------------------------

class PoseLifter(nn.Module):
    """MLP: normalised 2D keypoints + visibility -> SMPL-X global_orient and body_pose.

    forward(kp2d (B, 18, 2), visible (B, 18)) -> dict(global_orient (B, 3) viewer frame,
    body_pose (B, 63), rotmats (B, 22, 3, 3)).  Rotations are regressed as 6D (Zhou et al.)
    residuals on the identity.
    """

    def __init__(self, hidden: int = 768, blocks: int = 2):
        super().__init__()
        self.hidden, self.blocks = hidden, blocks
        n_in = NUM_KEYPOINTS * 3
        self.inp = nn.Linear(n_in, hidden)
        self.layers = nn.ModuleList(nn.Linear(hidden, hidden) for _ in range(blocks))
        self.norms = nn.ModuleList(nn.LayerNorm(hidden) for _ in range(blocks))
        self.out = nn.Linear(hidden, 22 * 6)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.register_buffer("identity6d", torch.tensor([1.0, 0, 0, 0, 1.0, 0]).repeat(22))

    def forward(self, kp2d: torch.Tensor, visible: torch.Tensor,
                axis_angle: bool = True) -> Dict[str, torch.Tensor]:
        """``axis_angle=False`` returns only ``rotmats`` (cheaper inside an EFT loop)."""
        B = kp2d.shape[0]
        v = visible.to(kp2d.dtype)
        x = torch.cat([(kp2d * v[..., None]).reshape(B, -1), v], dim=1)
        h = nn.functional.gelu(self.inp(x))
        for lin, norm in zip(self.layers, self.norms):
            h = h + nn.functional.gelu(lin(norm(h)))
        r6 = (self.out(h) + self.identity6d).reshape(B, 22, 6)
        R = rot6d_to_matrix(r6)
        if not axis_angle:
            return {"rotmats": R}
        aa = matrix_to_axis_angle(R)
        return {"global_orient": aa[:, 0], "body_pose": aa[:, 1:].reshape(B, 63),
                "rotmats": R}


def load_lifter(path=None) -> PoseLifter:
    """The trained lifter (``models/pose_lifter.pt``), in eval mode, float32."""
    from .paths import model_file
    ck = torch.load(path or model_file(LIFTER_FILE), map_location="cpu", weights_only=True)
    cfg = ck["config"]
    net = PoseLifter(hidden=int(cfg["hidden"]), blocks=int(cfg["blocks"]))
    net.load_state_dict({k: v.float() for k, v in ck["state_dict"].items()})
    net.eval()
    return net


# ---------------------------------------------------------------------------------------------
# The pose prior: Gaussian mixture on body_pose axis-angle
# ---------------------------------------------------------------------------------------------

class PosePrior(nn.Module):
    """Gaussian mixture over ``body_pose`` (63 axis-angle numbers), truncated by joint limits.

    ``neg_log_prob(body_pose (B, 63)) -> (B,)`` (differentiable) is the mixture's negative
    log-density plus ``limit_weight`` (default 100) x ``joint_limit_penalty``: the mixture's
    Gaussian tails know nothing of anatomy (a knee bent backwards from a sitting pose is not
    much less likely than the sitting pose itself), the limits do.  ``gmm_neg_log_prob`` is the
    mixture alone.  Typical values on held-out CMU poses are in ``self.stats``
    (``heldout_nll_median`` about -65, 95th percentile about -18; see models/README.md).
    """

    def __init__(self, means, chol_prec, log_weights, stats=None, limit_weight: float = 100.0):
        super().__init__()
        self.limit_weight = float(limit_weight)
        self.register_buffer("means", torch.as_tensor(means, dtype=torch.float32))
        # precision = L L^T with L lower-triangular (K, D, D)
        self.register_buffer("chol_prec", torch.as_tensor(chol_prec, dtype=torch.float32))
        self.register_buffer("log_weights", torch.as_tensor(log_weights, dtype=torch.float32))
        D = self.means.shape[1]
        logdet = torch.log(torch.diagonal(self.chol_prec, dim1=-2, dim2=-1)).sum(-1)
        self.register_buffer("log_norm", logdet - 0.5 * D * math.log(2 * math.pi))
        self.stats = dict(stats or {})

    def component_log_prob(self, body_pose: torch.Tensor) -> torch.Tensor:
        x = body_pose.reshape(body_pose.shape[0], -1)
        d = x[:, None, :] - self.means[None]                        # (B, K, D)
        y = torch.einsum("bkd,kde->bke", d, self.chol_prec)         # L^T d
        return self.log_weights + self.log_norm - 0.5 * (y * y).sum(-1)

    def gmm_neg_log_prob(self, body_pose: torch.Tensor) -> torch.Tensor:
        return -torch.logsumexp(self.component_log_prob(body_pose), dim=1)

    def neg_log_prob(self, body_pose: torch.Tensor) -> torch.Tensor:
        nll = self.gmm_neg_log_prob(body_pose)
        if self.limit_weight:
            nll = nll + self.limit_weight * joint_limit_penalty(body_pose)
        return nll

    def forward(self, body_pose: torch.Tensor) -> torch.Tensor:
        return self.neg_log_prob(body_pose)

    @staticmethod
    def joint_limit_penalty(body_pose: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
        return joint_limit_penalty(body_pose, margin)


def load_prior(path=None) -> PosePrior:
    """The trained pose prior (``models/pose_prior.pt``)."""
    from .paths import model_file
    ck = torch.load(path or model_file(PRIOR_FILE), map_location="cpu", weights_only=True)
    return PosePrior(ck["means"], ck["chol_prec"], ck["log_weights"], ck.get("stats"))
