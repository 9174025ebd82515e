"""Rough fit (paper Sec. 4.2): an SMPL-X pose whose orthographic projection matches the 2D joints.

Minimises the L2 reprojection error E_2D (Eq. 1) plus a naturalness prior over the pose, the
global orientation and an orthographic camera (uniform scale, 2D translation). With the learned
2D->3D lifter (``prior.load_lifter``) this is EFT: the lifter's weights are fine-tuned on this
one sketch, starting from its prediction, as the paper does with SPIN. Without it, the pose is
optimised directly from a T-pose tried at four headings, keeping the best.

Camera convention: viewer frame x right, y up, z toward the viewer (metres); a viewer point
(x, y, z) lands on pixel (cx + x / s, cy - y / s), ``s`` metres per pixel.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
import torch

from . import lbs
from .joint_names import KEYPOINT_SMPLX_INDICES
from .losses import angle_prior, reprojection_loss
from .optimise import minimise

N_BODY = 22                                  # pelvis .. right_wrist: all that the keypoints see


@dataclass
class RoughFit:
    """The rough fit's state, handed to the contact mapping and to the final fit."""
    params: dict                  # SMPL-X name -> torch tensor (1, n); hands, jaw, eyes zero
    joints_viewer: np.ndarray     # (55, 3) viewer frame, metres
    vertices: np.ndarray | None   # (V, 3) full mesh, viewer frame (None when not computed)
    scale: float                  # s: metres per pixel
    center: tuple                 # (cx, cy): the pixel where the viewer origin projects
    energy: float = 0.0           # final rough-fit energy (diagnostics)
    pose_model: object = None     # the pose parametrisation (DirectPose / LifterPose) to continue
    extras: dict = field(default_factory=dict)

    def to_pixels(self, points):
        """Viewer-frame points (..., 2|3) -> pixels (..., 2); numpy or torch in, same out."""
        s, (cx, cy) = self.scale, self.center
        if isinstance(points, torch.Tensor):
            return torch.stack([cx + points[..., 0] / s, cy - points[..., 1] / s], -1)
        p = np.asarray(points, float)
        return np.stack([cx + p[..., 0] / s, cy - p[..., 1] / s], -1)

    def to_viewer(self, pixels):
        """Pixels (..., 2) -> viewer-frame (x, y) (..., 2) on the z = 0 plane."""
        s, (cx, cy) = self.scale, self.center
        if isinstance(pixels, torch.Tensor):
            return torch.stack([(pixels[..., 0] - cx) * s, (cy - pixels[..., 1]) * s], -1)
        p = np.asarray(pixels, float)
        return np.stack([(p[..., 0] - cx) * s, (cy - p[..., 1]) * s], -1)


class DirectPose(torch.nn.Module):
    """Pose parameters optimised directly (axis-angle), batched over starting guesses."""

    def __init__(self, global_orient: torch.Tensor, body_pose: torch.Tensor):
        super().__init__()
        self.global_orient = torch.nn.Parameter(global_orient.clone().float())
        self.body_pose = torch.nn.Parameter(body_pose.clone().float())

    def forward(self):
        return self.global_orient, self.body_pose

    def select(self, i: int) -> "DirectPose":
        return DirectPose(self.global_orient.detach()[i:i + 1], self.body_pose.detach()[i:i + 1])


class LifterPose(torch.nn.Module):
    """EFT: the pose is the lifter's prediction for this sketch; its weights are optimised."""

    def __init__(self, lifter: torch.nn.Module, kp2d: torch.Tensor, visible: torch.Tensor):
        super().__init__()
        self.net = copy.deepcopy(lifter)
        self.net.train(False)
        for p in self.net.parameters():
            p.requires_grad_(True)
        self.register_buffer("kp2d", kp2d.float())
        self.register_buffer("visible", visible.float())

    def forward(self):
        out = self.net(self.kp2d, self.visible)
        return out["global_orient"], out["body_pose"]

    def select(self, i: int) -> "LifterPose":
        return self


def body_joints(body, global_orient, body_pose, transl=None) -> torch.Tensor:
    """Posed SMPL-X body joints 0..21 (B, 22, 3) — the forward kinematics of the trunk and limbs
    only (the hands, jaw and eyes do not move any keypoint), same maths as ``body.forward``."""
    B = global_orient.shape[0]
    pose = torch.cat([global_orient, body_pose], 1).reshape(B, N_BODY, 3)
    R = lbs.batch_rodrigues(pose)
    joints, _ = lbs.forward_kinematics(R, body.joints_rest[:N_BODY], body.parents[:N_BODY])
    if transl is not None:
        joints = joints + transl[:, None]
    return joints


def yaw_rotation(angle: float) -> np.ndarray:
    return np.array([0.0, angle, 0.0])


def keypoint_scale(kp: np.ndarray, valid: np.ndarray) -> float:
    """A figure size in pixels (bounding-box diagonal of the drawn joints)."""
    pts = kp[valid, :2]
    if len(pts) < 2:
        return 1.0
    return float(max(np.linalg.norm(pts.max(0) - pts.min(0)), 1.0))


def initial_scale(body, kp: np.ndarray, valid: np.ndarray) -> float:
    """Metres per pixel from drawn vs. rest bone lengths (the rest skeleton is T-posed)."""
    rest = body.joints_rest[:N_BODY][list(KEYPOINT_SMPLX_INDICES)].detach().numpy()
    from .losses import BONE_CHILDREN, BONE_PARENTS
    pa, ch = BONE_PARENTS.numpy(), BONE_CHILDREN.numpy()
    ok = valid[pa] & valid[ch]
    if not ok.any():
        return 1.0
    drawn = np.linalg.norm(kp[ch, :2] - kp[pa, :2], axis=-1)[ok].sum()
    model = np.linalg.norm(rest[ch] - rest[pa], axis=-1)[ok].sum()
    return float(model / max(drawn, 1e-6))


def rough_fit(keypoints, body, image_size=None, lifter=None, prior=None, iterations: int = 150,
              prior_weight: float = 1.0, lr: float = 0.05, progress=None, cancel=None,
              compute_vertices: bool = True, eft: bool = False, start=None,
              camera=None) -> RoughFit:
    """Fit pose, orientation and camera to the drawn joints by E_2D + prior.

    keypoints (18, 3): pixels (x right, y down) and confidence, 0 = not drawn.
    lifter: a ``PoseLifter`` or None (then the pose starts from a T-pose at four headings).
    eft: optimise the lifter's weights (EFT, the paper's way; costly: the lifter has millions
    of weights); otherwise the lifter's prediction is the start and the pose is optimised
    directly under the prior.
    prior: a ``PosePrior`` (``neg_log_prob(body_pose)``) or None (``losses.angle_prior``).
    start: warm start, a pose module with ``forward() -> (go, bp)`` of batch 1 (e.g.
    ``DirectPose``) optimised instead of the lifter's or the T-pose start (the lifter, if
    given, still supplies ``extras["lifter_pose"]``); camera: (metres per pixel, (tx, ty)) to
    start the camera from.
    """
    kp = np.asarray(keypoints, float)
    lifter_pose = None
    valid = kp[:, 2] > 0
    w = torch.tensor(np.where(valid, kp[:, 2], 0.0), dtype=torch.float32)
    size_px = keypoint_scale(kp, valid)
    if image_size is not None:
        center = (image_size[0] / 2.0, image_size[1] / 2.0)
    else:
        pts = kp[valid, :2]
        center = tuple(((pts.max(0) + pts.min(0)) / 2).tolist())
    target = torch.tensor(kp[:, :2], dtype=torch.float32)

    s0 = initial_scale(body, kp, valid)
    if lifter is not None:
        from .prior import normalize_keypoints
        kp2d, vis, _, _ = normalize_keypoints(kp)
        pose_model = LifterPose(lifter, torch.as_tensor(kp2d).float()[None],
                                torch.as_tensor(vis).float()[None])
        B = 1
        with torch.no_grad():
            lifter_pose = tuple(t.detach().clone() for t in pose_model())
        if not eft:
            pose_model = DirectPose(*lifter_pose)
    if start is not None:
        pose_model, B = start, 1
    elif lifter is None:
        yaws = [0.0, math.pi / 2, math.pi, -math.pi / 2]
        B = len(yaws)
        go = torch.tensor(np.stack([yaw_rotation(a) for a in yaws]), dtype=torch.float32)
        pose_model = DirectPose(go, torch.zeros(B, 63))

    log_s, txy = start_camera(body, pose_model, kp, valid, center, s0, B, camera)
    cx, cy = center

    params = [{"params": list(pose_model.parameters()),
               "lr": 1e-4 if isinstance(pose_model, LifterPose) else lr},
              {"params": [log_s, txy], "lr": 0.02}]
    opt = torch.optim.Adam(params)
    norm = 1.0 / size_px ** 2

    def energy():
        go, bp = pose_model()
        j = body_joints(body, go, bp)[:, list(KEYPOINT_SMPLX_INDICES)]
        s = torch.exp(log_s)[:, None]
        px = torch.stack([cx + (j[..., 0] + txy[:, None, 0]) / s,
                          cy - (j[..., 1] + txy[:, None, 1]) / s], -1)
        e2d = reprojection_loss(px, target, w) * norm
        ep = prior.neg_log_prob(bp) if prior is not None else angle_prior(bp)
        return e2d + prior_weight * 1e-3 * ep, e2d

    minimise(opt, lambda: energy()[0], iterations, "rough fit", progress, cancel)

    with torch.no_grad():
        e, e2d = energy()
    best = int(torch.argmin(e))
    pose_model = pose_model.select(best)
    with torch.no_grad():
        go, bp = pose_model()
    s = float(torch.exp(log_s.detach()[best]))
    t = txy.detach()[best].numpy()
    return finish_rough_fit(body, go.detach(), bp.detach(), s, center, t, float(e[best]),
                            pose_model, compute_vertices,
                            extras={"e2d": float(e2d[best]), "lifter_pose": lifter_pose})


def start_camera(body, pose_model, kp, valid, center, s0: float, B: int, camera=None):
    """The camera the rough fit starts from, per start: log scale (B,) and the 2D translation
    (B, 2) (metres, viewer frame) that put the posed figure's drawn joints' centre on the
    drawing's, at ``s0`` metres per pixel; ``camera`` (metres per pixel, (tx, ty)): that one."""
    with torch.no_grad():
        go0, bp0 = pose_model()
        j0 = body_joints(body, go0, bp0)[:, list(KEYPOINT_SMPLX_INDICES)]
    anchor = valid.copy()
    cam_xy = np.zeros((B, 2))
    for b in range(B):
        model_c = j0[b, anchor, :2].mean(0).numpy()
        drawn_c = kp[anchor, :2].mean(0)
        drawn_v = np.array([(drawn_c[0] - center[0]) * s0, (center[1] - drawn_c[1]) * s0])
        cam_xy[b] = drawn_v - model_c
    if camera is not None:
        s0, cam_xy[:] = float(camera[0]), np.asarray(camera[1], float)[:2]
    return (torch.nn.Parameter(torch.full((B,), math.log(s0))),
            torch.nn.Parameter(torch.tensor(cam_xy, dtype=torch.float32)))


def smplx_params(global_orient, body_pose, transl) -> dict:
    z = lambda n: torch.zeros(1, n)
    return {"global_orient": global_orient.reshape(1, 3), "body_pose": body_pose.reshape(1, 63),
            "left_hand_pose": z(45), "right_hand_pose": z(45), "jaw_pose": z(3),
            "leye_pose": z(3), "reye_pose": z(3), "betas": z(10),
            "transl": torch.as_tensor(transl, dtype=torch.float32).reshape(1, 3)}


def finish_rough_fit(body, go, bp, s, center, txy, energy, pose_model, compute_vertices,
                     extras=None) -> RoughFit:
    """Full forward pass; transl puts the fitted figure under the camera with pelvis depth 0."""
    with torch.no_grad():
        _, j = body.forward(go, bp, return_verts=False)
        transl = torch.tensor([txy[0], txy[1], -float(j[0, 0, 2])], dtype=torch.float32)
        params = smplx_params(go, bp, transl)
        verts, joints = body.forward(go, bp, transl=params["transl"],
                                     return_verts=compute_vertices)
    return RoughFit(params=params, joints_viewer=joints[0].numpy(),
                    vertices=None if verts is None else verts[0].numpy(), scale=s,
                    center=tuple(center), energy=energy, pose_model=pose_model,
                    extras=extras or {})
