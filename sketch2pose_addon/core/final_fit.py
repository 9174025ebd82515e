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

from .foreshortening import (HEAD_BONES, TORSO_BONES, shown_foreshortening,
                             target_foreshortening)
from .losses import (angle_prior, bone_vectors, depth_angle_loss, foreshortening_loss,
                     parallel_loss, parallel_weights, regularity_loss, regularity_targets,
                     drawn_bones, BONE_CHILDREN, BONE_PARENTS)
from .contact_terms import LAMBDA_3D
from .joint_names import KEYPOINT_SMPLX_INDICES
from .lbs import batch_rodrigues, forward_kinematics
from .optimise import minimise
from .readings import PinnedPose, apply_depth_start, depth_energy, pinned_bone_mask
from .rough_fit import N_BODY, DirectPose, RoughFit, body_joints, smplx_params


# The E_parallel tolerance of joints placed with an expected error (``noise_terms``): bone
# weights for that error over a 0.2 rad tolerance, and a Geman-McClure angle loss at
# sin = DETECTION_ROBUST. The error itself: ``FitOptions.keypoint_noise`` (0, and why).
DETECTION_ROBUST = 0.2
# The paper's weights and settings of Eq. 4 that no option changes
LAMBDA_REG = 1.0
PRIOR_WEIGHT = 1.0
REGULARITY_SCOPE = "related"          # losses.PAIR_SCOPES key, or "all"
REGULARITY_FEET = True                # flat drawn feet stay on the floor
REGULARITY_GATE_DEG = 15.0            # tie a pair only if the rough fit's 3D bones are this
#                                       close already
PARALLEL_TOLERANCE = 0.2              # radians: the share a bone's direction gets
# bones whose drawn length, against the drawing's scale, caps their foreshortening
# (foreshortening.shown_foreshortening): a torso or head not drawn short (a cartoon's big
# head) is not turned into depth; E_f in angles on those bones (depth_angle_loss)
SHOWN_BONES = TORSO_BONES + HEAD_BONES
LAMBDA_SHOWN = 1.0


def noise_terms(keypoint_noise: float) -> dict:
    """FinalTerms settings for joints placed with this expected error (x figure size)."""
    noise = float(keypoint_noise)
    return {"parallel_noise": noise, "parallel_robust": DETECTION_ROBUST if noise > 0 else None}


@dataclass(frozen=True)
class FinalTerms:
    """Which terms of Eq. 4 are on and where their targets come from, as ``final_terms``
    reads them off the options (the paper's fixed weights: the constants above)."""
    parallel: bool
    foreshortening: bool
    regularity: bool
    naturalness: bool
    contacts: bool
    lambda_f: float
    foreshortening_transform: bool  # f(beta); off: phi = cos(beta')
    subtract_min: bool              # beta' = beta - min over each half of the body
    start: str                      # "rough" fit | the "lifter" prediction (direct mode)
    phi_source: str                 # bone-screen angles of the "rough" fit | "lifter"
    parallel_noise: float           # expected joint error across a bone, x figure size
    parallel_robust: float | None   # Geman-McClure scale (sine of an angle), None: L2


def final_terms(options, lifter: bool, warm_reading: bool) -> FinalTerms:
    """The terms for ``options`` (a ``FitOptions``). lifter: the learned lifter is in use;
    warm_reading: the fit goes on from its rough fit's pose (a re-solve, or a mirrored
    reading started from the reflected rough fit). A re-solve keeps the current
    foreshortening (a flip keeps it); the lifter's angles are already calibrated to drawn
    proportions, so they take no cubic f."""
    from_lifter = (options.warm_start is None and options.foreshortening == "lifter"
                   and lifter)
    paper_f = options.warm_start is None and not from_lifter
    return FinalTerms(parallel=options.use_parallel, foreshortening=options.use_foreshortening,
                      regularity=options.use_regularity, naturalness=options.use_naturalness,
                      contacts=options.use_contacts or bool(options.touches),
                      lambda_f=options.lambda_f, foreshortening_transform=paper_f,
                      subtract_min=paper_f,
                      start="lifter" if from_lifter and not warm_reading else "rough",
                      phi_source="lifter" if from_lifter else "rough",
                      **noise_terms(options.keypoint_noise))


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


def final_fit(keypoints, body, rough: RoughFit, options, *, lifter: bool = False,
              warm_reading: bool = False, prior=None, contacts=None, push_out=None,
              progress=None, cancel=None):
    """Optimise Eq. 4 from the rough fit. Returns (global_orient (1,3), body_pose (1,63), info).

    options: the ``FitOptions`` (terms, weights, iterations, the artist's depth choices and
    pins); lifter, warm_reading: as ``final_terms`` takes them.
    contacts: a ``contacts.ContactTerms`` (``loss(vertices, joints, to_pixels)``, ``empty``)
    or None. push_out: a ``self_contact.HandPushOut`` for a fit whose contacts close nothing:
    its L_P (weighted lambda_3D, as in E_cont3D) keeps the forearms and hands out of the body.
    The depth choices (and a re-solve's held depths) add a hinge (``readings.depth_energy``);
    pinned joints keep their rotations and their bones leave the 2D terms.
    """
    terms = final_terms(options, lifter, warm_reading)
    kp = np.asarray(keypoints, float)
    targets = fit_targets(kp, body, rough, terms, options.pins)
    pose_model = start_pose(body, rough, terms, options, warm_reading)
    use_contacts = terms.contacts and contacts is not None and not contacts.empty
    use_push = terms.contacts and push_out is not None and not use_contacts
    hold = {**((options.warm_start or {}).get("keep_depth") or {}), **options.depth}
    lifter_mode = not hasattr(pose_model, "body_pose")
    opt = torch.optim.Adam(pose_model.parameters(), lr=1e-4 if lifter_mode else FINAL_LR)
    skin = ContactSkin(body) if (use_contacts or use_push) and options.fast_mesh else None
    mesh = (lambda go, bp: posed_mesh(body, go, bp, rough.params["transl"], options.fast_mesh,
                                      skin)) if use_contacts or use_push else None
    energy = Eq4(body, rough, terms, targets, prior=prior,
                 naturalness=terms.naturalness and not lifter_mode, mesh=mesh,
                 fast_mesh=options.fast_mesh,
                 contacts=contacts if use_contacts else None,
                 push_out=push_out if use_push else None,
                 corrections=depth_energy(hold) if hold else None)
    minimise(opt, lambda: energy(*pose_model())[0], options.final_iterations, "final fit",
             progress, cancel)
    with torch.no_grad():
        go, bp = pose_model()
        _, parts = energy(go, bp)
        if use_contacts:                 # each region's touching parts and final gap
            contacts.measure(posed_mesh(body, go, bp, rough.params["transl"], True, skin)[0])
    info = {k: float(v.sum()) for k, v in parts.items()}
    info["regularity_pairs"] = int(len(targets.pairs))
    info["flat_feet"] = int(len(targets.feet))
    return go.detach(), bp.detach(), info


FINAL_LR = 0.02


@dataclass
class FitTargets:
    """What Eq. 4 compares the pose with, from the drawing and the rough fit."""
    parents: np.ndarray           # (17,) each bone's parent keypoint (losses.drawn_bones)
    valid: np.ndarray             # (17,) bool: the bones the 2D terms use
    drawn: np.ndarray             # (17, 2) drawn bones, viewer orientation, pixels
    w_parallel: np.ndarray        # (17,) E_parallel weights
    lengths: np.ndarray           # (17,) the rough fit's 3D bone lengths
    phi: np.ndarray               # (17,) target foreshortening
    sin_target: np.ndarray        # (17,) target sine of the depth angle (shown bones)
    shown_w: np.ndarray           # (17,) weight of the depth-angle term
    pairs: object                 # regularity pairs, their signs and the flat feet
    signs: object
    feet: object


def fit_targets(kp, body, rough: RoughFit, terms: FinalTerms, pins) -> FitTargets:
    """The drawn bones and the targets of E_parallel, E_f and E_reg."""
    parents, valid = drawn_bones(kp[:, 2] > 0)
    if pins:
        valid = valid & pinned_bone_mask(pins)
    drawn = drawn_bones_viewer(kp, parents)
    w_parallel = parallel_weights(kp, parents, valid, terms.parallel_noise, PARALLEL_TOLERANCE,
                                  True)
    rough_j = rough.joints_viewer[list(KEYPOINT_SMPLX_INDICES)]
    rough_bones = rough_j[BONE_CHILDREN.numpy()] - rough_j[parents]
    lifter_pose = rough.extras.get("lifter_pose")
    phi_bones = rough_bones
    if terms.phi_source == "lifter" and lifter_pose is not None:
        with torch.no_grad():
            lj = body_joints(body, *lifter_pose)[0, list(KEYPOINT_SMPLX_INDICES)].numpy()
        phi_bones = lj[BONE_CHILDREN.numpy()] - lj[parents]
    lengths = np.linalg.norm(rough_bones, axis=-1)
    phi = target_foreshortening(phi_bones, valid, terms.foreshortening_transform,
                                terms.subtract_min)
    shown_w = np.zeros(len(phi))
    shown = shown_foreshortening(np.linalg.norm(drawn, axis=-1), lengths, valid, SHOWN_BONES)
    held = (shown > 0) & (shown >= phi)     # the drawing shows less depth than the lifter
    phi = np.where(held, shown, phi)
    shown_w[held] = LAMBDA_SHOWN
    sin_target = np.sqrt(np.clip(1.0 - phi ** 2, 0.0, 1.0))
    pairs, signs, feet = regularity_targets(drawn * rough.scale, valid,
                                            min_length=0.02, scope=REGULARITY_SCOPE,
                                            feet=REGULARITY_FEET)  # < 2 cm: unreliable
    if len(pairs):
        u = rough_bones / np.maximum(np.linalg.norm(rough_bones, axis=-1, keepdims=True), 1e-9)
        c = (u[pairs[:, 0]] * u[pairs[:, 1]]).sum(-1) * signs.numpy()
        keep = torch.as_tensor(c >= np.cos(np.radians(REGULARITY_GATE_DEG)))
        pairs, signs = pairs[keep], signs[keep]
    return FitTargets(parents, valid, drawn, w_parallel, lengths, phi, sin_target, shown_w,
                      pairs, signs, feet)


def start_pose(body, rough: RoughFit, terms: FinalTerms, options, warm_reading: bool):
    """The pose module the final fit optimises: the rough fit's (its ``pose_model``, which the
    fit moves on), the lifter's prediction (``terms.start``), or, where the artist holds a
    depth sign, pins a joint or the reading starts warm, a ``PinnedPose`` from there with the
    wrongly pointing held bones flipped (``readings.apply_depth_start``)."""
    lifter_pose = rough.extras.get("lifter_pose")
    keep = (options.warm_start or {}).get("keep_depth")
    if keep or options.depth or options.pins or warm_reading:
        go0, bp0 = (lifter_pose if terms.start == "lifter" and lifter_pose is not None
                    else (rough.params["global_orient"], rough.params["body_pose"]))
        go0, bp0 = apply_depth_start(body, go0, bp0, options.depth)
        return PinnedPose(go0, bp0, options.pins)
    pose_model = rough.pose_model
    if terms.start == "lifter" and lifter_pose is not None and hasattr(pose_model, "body_pose"):
        return DirectPose(*lifter_pose)
    if pose_model is None:
        return DirectPose(rough.params["global_orient"], rough.params["body_pose"])
    return pose_model


class Eq4:
    """The energy of Eq. 4 for a pose: ``(go, bp) -> (total (B,) or None, terms by name)``."""

    def __init__(self, body, rough: RoughFit, terms: FinalTerms, targets: FitTargets, *,
                 prior, naturalness: bool, mesh=None, fast_mesh: bool = True, contacts=None,
                 push_out=None, corrections=None):
        self.body, self.rough, self.terms, self.t = body, rough, terms, targets
        self.prior, self.naturalness, self.mesh = prior, naturalness, mesh
        self.fast_mesh = fast_mesh
        self.contacts, self.push_out, self.corrections = contacts, push_out, corrections

    def __call__(self, go, bp):
        terms, t = self.terms, self.t
        if self.mesh is not None:
            verts, j55 = self.mesh(go, bp)
            j = j55[:, :22]
        else:
            j = body_joints(self.body, go, bp, self.rough.params["transl"])
        b3 = bone_vectors(j[:, list(KEYPOINT_SMPLX_INDICES)], t.parents)
        b2 = b3[..., :2]
        parts = {}
        if terms.parallel:
            parts["parallel"] = parallel_loss(b2, t.drawn, t.w_parallel,
                                              robust=terms.parallel_robust)
        if terms.foreshortening:
            parts["foreshortening"] = terms.lambda_f * foreshortening_loss(b2, t.lengths, t.phi,
                                                                           t.valid)
            parts["depth_angle"] = depth_angle_loss(b3, t.sin_target, t.shown_w)
        if terms.regularity:
            parts["regularity"] = LAMBDA_REG * regularity_loss(b3, t.pairs, t.signs, t.feet)
        if self.naturalness:
            ep = self.prior.neg_log_prob(bp) if self.prior is not None else angle_prior(bp)
            parts["naturalness"] = PRIOR_WEIGHT * 1e-3 * ep
        if self.contacts is not None:
            parts["contacts"] = self.contacts.loss(verts, j55, self.rough.to_pixels)
        if self.push_out is not None:
            mesh = verts if self.fast_mesh else verts[:, self.body.contact_vertices]
            parts["push_out"] = LAMBDA_3D * self.push_out.push(mesh)
        if self.corrections is not None:
            parts["corrections"] = self.corrections(go, bp, j)
        return (sum(parts.values()) if parts else None), parts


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
