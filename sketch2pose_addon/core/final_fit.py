"""Final fit (paper Sec. 5): from the rough fit to the artist-intended pose.

min E_parallel + lambda_f E_f + E_contacts + E_reg (Eq. 4), plus naturalness: EFT (the rough
fit's fine-tuned lifter keeps being optimised) or, without a lifter, the pose prior on the
rotations. The camera stays where the rough fit put it; the terms only see bone directions and
projected lengths, so at the end the figure is re-centred on the drawn joints.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .errors import Cancelled
from .foreshortening import (HEAD_BONES, TORSO_BONES, shown_foreshortening,
                             target_foreshortening)
from .losses import (angle_prior, bone_vectors, depth_angle_loss, foreshortening_loss,
                     parallel_loss, parallel_weights, regularity_loss, regularity_targets,
                     drawn_bones, BONE_CHILDREN, BONE_PARENTS)
from .contacts import LAMBDA_3D
from .joint_names import KEYPOINT_SMPLX_INDICES
from .lbs import batch_rodrigues, forward_kinematics
from .rough_fit import N_BODY, RoughFit, body_joints, smplx_params


# The expected placement error of the keypoint network's joints (x the figure's size,
# bounding-box diagonal) that pose_from_image fits them with: E_parallel bone weights for that
# error over a 0.2 rad tolerance, and a Geman-McClure angle loss at sin = DETECTION_ROBUST
# (``noise_terms``). 0: fitted as given joints are (each bone still weighted by its joints'
# confidence). The weights were made for the first network's joints (6 %, synthetic noise of
# 3 % of the figure with 5 % outliers: tests/bench/README.md, "noisy"); the version-2 network
# places its joints closer (median 1.9 % on held-out mesh drawings), and end to end the
# weights now cost accuracy: validation drawings 31.7 deg with 0.06, 31.1 with 0.015, 30.9
# with the robust loss alone, 30.4 with neither; held out 24.3 -> 23.4 deg (paired -0.92 +-
# 0.20; tests/bench/bench_end_to_end.py, models/README.md).
DETECTION_NOISE = 0.0
DETECTION_ROBUST = 0.2


def noise_terms(keypoint_noise: float | None) -> dict:
    """FinalTerms settings for joints placed with this expected error (x figure size)."""
    noise = float(keypoint_noise or 0.0)
    return {"parallel_noise": noise, "parallel_robust": DETECTION_ROBUST if noise > 0 else None}


@dataclass
class FinalTerms:
    """Which terms of Eq. 4 are on, and their weights (the paper's values by default)."""
    parallel: bool = True
    foreshortening: bool = True
    regularity: bool = True
    naturalness: bool = True
    contacts: bool = True
    lambda_f: float = 10.0
    lambda_reg: float = 1.0
    prior_weight: float = 1.0
    foreshortening_transform: bool = True  # f(beta); off: phi = cos(beta')
    subtract_min: bool = True              # beta' = beta - min over each half of the body
    regularity_scope: str = "related"     # losses.PAIR_SCOPES key, or "all"
    regularity_feet: bool = True          # flat drawn feet stay on the floor
    start: str = "rough"                  # "rough" fit | the "lifter" prediction (direct mode)
    phi_source: str = "rough"             # bone-screen angles of the "rough" fit | "lifter"
    regularity_gate_deg: float | None = 15.0  # tie a pair only if the rough fit's 3D bones
    #                                           are this close already (None: always)
    # E_parallel under joint-placement noise (losses.parallel_weights / parallel_loss):
    parallel_confidence: bool = True      # weight a bone by its joints' smaller confidence
    parallel_noise: float = 0.0           # expected joint error across a bone, x figure size
    parallel_tolerance: float = 0.2       # radians: the share a bone's direction gets
    parallel_robust: float | None = None  # Geman-McClure scale (sine of an angle), None: L2
    shown_bones: tuple = TORSO_BONES + HEAD_BONES  # bones whose drawn length, against the
    #   drawing's scale, caps their foreshortening (foreshortening.shown_foreshortening): a
    #   torso or head not drawn short (a cartoon's big head) is not turned into depth
    lambda_shown: float = 1.0             # E_f in angles on those bones (depth_angle_loss)


def drawn_bones_viewer(keypoints: np.ndarray, parents=None) -> np.ndarray:
    """Drawn 2D bones (17, 2) in viewer orientation (y up), pixels."""
    kp = np.asarray(keypoints, float)[:, :2]
    pa = BONE_PARENTS.numpy() if parents is None else np.asarray(parents)
    return (kp[BONE_CHILDREN.numpy()] - kp[pa]) * np.array([1.0, -1.0])


class ContactSkin:
    """The decimated contact mesh posed by the 22 body joints: ``(go, bp, transl) -> (vertices
    (B, Vc, 3), joints (B, 22, 3))``, equal to ``body.contact_forward(go, bp, transl=transl)``
    (and its first 22 joints). The hands, jaw and eyes keep their zero pose there, so each of
    their joints moves rigidly with its nearest body ancestor (the wrist, the head): their
    skinning weights are added to that joint's, and one forward kinematics of the trunk and
    limbs (the one ``body_joints`` does) poses both joints and mesh: v = (sum_j w_j A_j) [x; 1],
    A_j the 3x4 rest-to-posed transform of joint j."""

    def __init__(self, body):
        parents = [int(p) for p in body.parents.tolist()]
        owner = []
        for j in range(len(parents)):
            a = j
            while a >= N_BODY:
                a = parents[a]
            owner.append(a)
        w = body.contact_weights.float()
        w = torch.zeros(len(w), N_BODY).index_add(1, torch.tensor(owner), w)     # (Vc, 22)
        self.weights = w
        self.template = body.contact_template.float()[:, None, :]            # (Vc, 1, 3)
        self.joints_rest = body.joints_rest[:N_BODY].float()
        self.parents = parents[:N_BODY]

    def __call__(self, go, bp, transl=None):
        B = go.shape[0]
        R = batch_rodrigues(torch.cat([go, bp], 1).reshape(B, N_BODY, 3))
        joints, world = forward_kinematics(R, self.joints_rest, self.parents)
        Rw = world[..., :3, :3]
        t = joints - (Rw @ self.joints_rest[..., None])[..., 0]         # rest -> posed
        A = torch.cat([Rw, t[..., None]], -1)                           # (B, 22, 3, 4)
        M = (self.weights @ A.reshape(B, N_BODY, 12)).reshape(B, -1, 3, 4)   # blended A
        verts = (M[..., :3] * self.template).sum(-1) + M[..., 3]
        if transl is not None:
            t = torch.as_tensor(transl).to(verts.dtype).reshape(-1, 1, 3)
            verts, joints = verts + t, joints + t
        return verts, joints


def posed_mesh(body, go, bp, transl, fast: bool, skin: ContactSkin | None = None):
    """Posed mesh and joints (B, 55 | 22, 3), viewer frame, for the contact terms.

    fast: only the decimated contact mesh is skinned ((B, Vc, 3), all the contact terms
    read; with ``skin``, by the 22 body joints); otherwise the body's full mesh ((B, V, 3),
    the paper's setting).
    """
    if fast:
        if skin is not None:
            return skin(go, bp, transl)
        return body.contact_forward(go, bp, transl=transl)
    return body.forward(go, bp, transl=transl)


def final_fit(keypoints, body, rough: RoughFit, terms: FinalTerms | None = None, prior=None,
              contacts=None, iterations: int = 60, lr: float = 0.02, fast: bool = True,
              progress=None, cancel=None, start=None, extra_energy=None, bone_mask=None,
              push_out=None):
    """Optimise Eq. 4 from the rough fit. Returns (global_orient (1,3), body_pose (1,63), info).

    contacts: a ``contacts.ContactTerms`` (``loss_3d(vertices)``, ``loss_2d(joints, to_pixels)``,
    ``empty``) or None.
    push_out: a ``self_contact.HandPushOut`` for a fit whose contacts close nothing: its L_P
    (weighted lambda_3D, as in E_cont3D) keeps the forearms and hands out of the body.
    start: a pose module (``DirectPose``-like: ``forward() -> (go, bp)``) to start from instead
    of the rough fit; extra_energy: ``f(go, bp, joints (B, 22, 3)) -> (B,)`` added to Eq. 4
    (the artist's corrections, ``corrections.py``); bone_mask (17,) bool: False drops a bone
    from the 2D terms.
    """
    terms = terms or FinalTerms()
    kp = np.asarray(keypoints, float)
    parents, valid = drawn_bones(kp[:, 2] > 0)
    if bone_mask is not None:
        valid = valid & np.asarray(bone_mask, bool)
    drawn = drawn_bones_viewer(kp, parents)
    w_parallel = parallel_weights(kp, parents, valid, terms.parallel_noise,
                                  terms.parallel_tolerance, terms.parallel_confidence)
    rough_j = rough.joints_viewer[list(KEYPOINT_SMPLX_INDICES)]
    rough_bones = rough_j[BONE_CHILDREN.numpy()] - rough_j[parents]
    lifter_pose = rough.extras.get("lifter_pose")
    if lifter_pose is not None:
        with torch.no_grad():
            lj = body_joints(body, *lifter_pose)[0, list(KEYPOINT_SMPLX_INDICES)].numpy()
        lifter_bones = lj[BONE_CHILDREN.numpy()] - lj[parents]
    lengths = np.linalg.norm(rough_bones, axis=-1)
    phi_bones = lifter_bones if terms.phi_source == "lifter" and lifter_pose is not None \
        else rough_bones
    phi = target_foreshortening(phi_bones, valid, terms.foreshortening_transform,
                                terms.subtract_min)
    shown_w = np.zeros(len(phi))
    if terms.shown_bones:
        shown = shown_foreshortening(np.linalg.norm(drawn, axis=-1), lengths, valid,
                                     terms.shown_bones)
        held = (shown > 0) & (shown >= phi)     # the drawing shows less depth than the lifter
        phi = np.where(held, shown, phi)
        shown_w[held] = terms.lambda_shown
    sin_target = np.sqrt(np.clip(1.0 - phi ** 2, 0.0, 1.0))
    pairs, signs, feet = regularity_targets(drawn * rough.scale, valid,
                                            min_length=0.02, scope=terms.regularity_scope,
                                            feet=terms.regularity_feet)  # < 2 cm: unreliable
    if terms.regularity_gate_deg is not None and len(pairs):
        u = rough_bones / np.maximum(np.linalg.norm(rough_bones, axis=-1, keepdims=True), 1e-9)
        c = (u[pairs[:, 0]] * u[pairs[:, 1]]).sum(-1) * signs.numpy()
        keep = torch.as_tensor(c >= np.cos(np.radians(terms.regularity_gate_deg)))
        pairs, signs = pairs[keep], signs[keep]
    use_contacts = terms.contacts and contacts is not None and not contacts.empty
    use_push = terms.contacts and push_out is not None and not use_contacts

    pose_model = rough.pose_model
    if terms.start == "lifter" and lifter_pose is not None and hasattr(pose_model, "body_pose"):
        from .rough_fit import DirectPose
        pose_model = DirectPose(*lifter_pose)
    if pose_model is None:
        from .rough_fit import DirectPose
        pose_model = DirectPose(rough.params["global_orient"], rough.params["body_pose"])
    if start is not None:
        pose_model = start
    lifter_mode = not hasattr(pose_model, "body_pose")
    opt = torch.optim.Adam(pose_model.parameters(), lr=1e-4 if lifter_mode else lr)
    transl = rough.params["transl"]

    skin = ContactSkin(body) if (use_contacts or use_push) and fast else None

    def energy():
        go, bp = pose_model()
        if use_contacts or use_push:
            verts, j55 = posed_mesh(body, go, bp, transl, fast, skin)
            j = j55[:, :22]
        else:
            j = body_joints(body, go, bp, transl)
        b3 = bone_vectors(j[:, list(KEYPOINT_SMPLX_INDICES)], parents)
        b2 = b3[..., :2]
        parts = {}
        if terms.parallel:
            parts["parallel"] = parallel_loss(b2, drawn, w_parallel,
                                              robust=terms.parallel_robust)
        if terms.foreshortening:
            parts["foreshortening"] = terms.lambda_f * foreshortening_loss(b2, lengths, phi, valid)
        if terms.shown_bones and terms.foreshortening:
            parts["depth_angle"] = depth_angle_loss(b3, sin_target, shown_w)
        if terms.regularity:
            parts["regularity"] = terms.lambda_reg * regularity_loss(b3, pairs, signs, feet)
        if terms.naturalness and not lifter_mode:
            ep = prior.neg_log_prob(bp) if prior is not None else angle_prior(bp)
            parts["naturalness"] = terms.prior_weight * 1e-3 * ep
        if use_contacts:
            parts["contacts"] = contacts.loss(verts, j55, rough.to_pixels)
        if use_push:
            mesh = verts if fast else verts[:, body.contact_vertices]
            parts["push_out"] = LAMBDA_3D * push_out.push(mesh)
        if extra_energy is not None:
            parts["corrections"] = extra_energy(go, bp, j)
        total = sum(parts.values()) if parts else None
        return total, parts

    for it in range(iterations):
        if cancel is not None and cancel.is_set():
            raise Cancelled()
        opt.zero_grad()
        e, _ = energy()
        if e is None:                  # every term switched off: the rough fit stands
            break
        e.sum().backward()
        opt.step()
        if progress is not None and it % 10 == 0:
            progress("final fit", it / iterations)
    with torch.no_grad():
        e, parts = energy()
        go, bp = pose_model()
        if use_contacts:                 # each region's touching parts and final gap
            contacts.measure(posed_mesh(body, go, bp, transl, True, skin)[0])
    info = {k: float(v.sum()) for k, v in parts.items()}
    info["regularity_pairs"] = int(len(pairs))
    info["flat_feet"] = int(len(feet))
    return go.detach(), bp.detach(), info


def align_camera(body, go, bp, keypoints, rough: RoughFit):
    """Re-fit the orthographic camera to the final pose: the scale and 2D translation that
    put the posed figure's drawn joints on the drawing (least squares), pelvis depth 0.

    The final terms see only bone directions and projected lengths, so the figure can come
    out bigger or shifted against the rough fit. Returns (transl (1, 3), scale, center)."""
    kp = np.asarray(keypoints, float)
    vis = kp[:, 2] > 0
    with torch.no_grad():
        j = body_joints(body, go, bp)[0].numpy()
    jk = j[list(KEYPOINT_SMPLX_INDICES)][vis, :2]
    drawn = rough.to_viewer(kp[vis, :2]) / rough.scale     # pixels about the origin, y up
    jm, dm = jk.mean(0), drawn.mean(0)
    denom = float(((drawn - dm) ** 2).sum())
    k = float(((jk - jm) * (drawn - dm)).sum()) / denom if denom > 0 else rough.scale
    s = k if k > 0 else rough.scale                        # metres per pixel
    txy = dm * s - jm
    return torch.tensor([[txy[0], txy[1], -j[0, 2]]], dtype=torch.float32), s, rough.center


def final_params(body, go, bp, keypoints, rough: RoughFit):
    """SMPL-X parameters of the final pose and its camera (scale, center)."""
    transl, s, center = align_camera(body, go, bp, keypoints, rough)
    return smplx_params(go, bp, transl), s, center
