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

from . import lbs
from .errors import Cancelled
from .foreshortening import sketch_bone_vectors, target_foreshortening
from .losses import (angle_prior, bone_vectors, foreshortening_loss, parallel_loss,
                     regularity_loss, regularity_targets, BONE_CHILDREN, BONE_PARENTS)
from .rough_fit import KP_IDX, RoughFit, body_joints, smplx_params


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
    regularity_scope: str = "related"     # "related" (losses.RELATED_PAIRS) or "all"


def drawn_bones_viewer(keypoints: np.ndarray) -> np.ndarray:
    """Drawn 2D bones (17, 2) in viewer orientation (y up), pixels."""
    b = sketch_bone_vectors(np.asarray(keypoints, float)[:, :2])
    return b * np.array([1.0, -1.0])


def bone_valid(keypoints: np.ndarray) -> np.ndarray:
    v = np.asarray(keypoints)[:, 2] > 0
    return v[BONE_PARENTS.numpy()] & v[BONE_CHILDREN.numpy()]


def posed_mesh(body, go, bp, transl, fast: bool):
    """Posed mesh (B, V, 3) and all 55 joints (B, 55, 3), viewer frame, for the contact terms.

    fast: only the contact-mesh vertices are skinned (the rest of the array stays zero), which
    is all the contact terms read; otherwise the body's own forward pass (full mesh).
    """
    if not fast:
        return body.forward(go, bp, transl=transl)
    B = go.shape[0]
    pose = torch.cat([go, bp, go.new_zeros(B, 99)], 1).reshape(B, 55, 3)
    R = lbs.batch_rodrigues(pose)
    joints, world = lbs.forward_kinematics(R, body.joints_rest, body.parents)
    A = lbs.skinning_transforms(world, body.joints_rest)
    idx = body.contact_vertices
    sub = lbs.skin_points(body.v_template[idx][None].expand(B, -1, -1), A,
                          weights=body.lbs_weights[idx])
    out = go.new_zeros(B, body.v_template.shape[0], 3).index_copy(1, idx, sub)
    return out + transl[:, None], joints + transl[:, None]


def final_fit(keypoints, body, rough: RoughFit, terms: FinalTerms | None = None, prior=None,
              contacts=None, iterations: int = 60, lr: float = 0.02, fast: bool = True,
              progress=None, cancel=None):
    """Optimise Eq. 4 from the rough fit. Returns (global_orient (1,3), body_pose (1,63), info).

    contacts: a ``contacts.ContactTerms`` (``loss_3d(vertices)``, ``loss_2d(joints, to_pixels)``,
    ``empty``) or None.
    """
    terms = terms or FinalTerms()
    kp = np.asarray(keypoints, float)
    valid = bone_valid(kp)
    drawn = drawn_bones_viewer(kp)
    rough_j = rough.joints_viewer[list(KP_IDX)]
    rough_bones = sketch_bone_vectors(rough_j)
    lengths = np.linalg.norm(rough_bones, axis=-1)
    phi = target_foreshortening(rough_bones, valid)
    pairs, signs, feet = regularity_targets(drawn * rough.scale, valid,
                                            min_length=0.02, scope=terms.regularity_scope)  # < 2 cm: unreliable
    use_contacts = terms.contacts and contacts is not None and not contacts.empty

    pose_model = rough.pose_model
    if pose_model is None:
        from .rough_fit import DirectPose
        pose_model = DirectPose(rough.params["global_orient"], rough.params["body_pose"])
    lifter_mode = not hasattr(pose_model, "body_pose")
    opt = torch.optim.Adam(pose_model.parameters(), lr=1e-4 if lifter_mode else lr)
    transl = rough.params["transl"]

    def energy():
        go, bp = pose_model()
        if use_contacts:
            verts, j55 = posed_mesh(body, go, bp, transl, fast)
            j = j55[:, :22]
        else:
            j = body_joints(body, go, bp, transl)
        b3 = bone_vectors(j[:, KP_IDX])
        b2 = b3[..., :2]
        parts = {}
        if terms.parallel:
            parts["parallel"] = parallel_loss(b2, drawn, valid)
        if terms.foreshortening:
            parts["foreshortening"] = terms.lambda_f * foreshortening_loss(b2, lengths, phi, valid)
        if terms.regularity:
            parts["regularity"] = terms.lambda_reg * regularity_loss(b3, pairs, signs, feet)
        if terms.naturalness and not lifter_mode:
            ep = prior.neg_log_prob(bp) if prior is not None else angle_prior(bp)
            parts["naturalness"] = terms.prior_weight * 1e-3 * ep
        if use_contacts:
            parts["contacts"] = (contacts.loss_3d(verts)
                                 + contacts.loss_2d(j55, rough.to_pixels))
        total = sum(parts.values())
        return total, parts

    for it in range(iterations):
        if cancel is not None and cancel.is_set():
            raise Cancelled()
        opt.zero_grad()
        e, _ = energy()
        e.sum().backward()
        opt.step()
        if progress is not None and it % 10 == 0:
            progress("final fit", it / iterations)
    with torch.no_grad():
        e, parts = energy()
        go, bp = pose_model()
    info = {k: float(v.sum()) for k, v in parts.items()}
    info["regularity_pairs"] = int(len(pairs))
    info["flat_feet"] = int(len(feet))
    return go.detach(), bp.detach(), info


def align_translation(body, go, bp, keypoints, rough: RoughFit) -> torch.Tensor:
    """transl (1, 3) that puts the posed figure's visible keypoints on the drawn ones (least
    squares, the rough fit's camera) with pelvis depth 0."""
    kp = np.asarray(keypoints, float)
    vis = kp[:, 2] > 0
    with torch.no_grad():
        j = body_joints(body, go, bp)[0].numpy()
    drawn = rough.to_viewer(kp[:, :2])
    jk = j[list(KP_IDX)]
    if vis.any():
        txy = (drawn[vis] - jk[vis, :2]).mean(0)
    else:
        txy = rough.params["transl"][0, :2].numpy()
    return torch.tensor([[txy[0], txy[1], -j[0, 2]]], dtype=torch.float32)


def final_params(body, go, bp, keypoints, rough: RoughFit) -> dict:
    return smplx_params(go, bp, align_translation(body, go, bp, keypoints, rough))
