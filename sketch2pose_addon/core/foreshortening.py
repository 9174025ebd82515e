"""Foreshortening transformation (paper Sec. 4.4).

The rough fit tells how much each bone points into the screen (its bone-screen angle beta).
Drawn foreshortening is exaggerated and noisy, so the angles are normalised (the smallest angle
of the upper body and of the lower body is subtracted, separately) and mapped by the cubic f
fitted by the paper's authors; the target foreshortening of a bone is phi = cos f(beta').
"""
from __future__ import annotations

import numpy as np

from .joint_names import LOWER_BODY_BONES, SKETCH_BONES, UPPER_BODY_BONES

# g(x) with x = 2*beta/pi in [0, 1]; the paper's printed coefficients are these over pi/2.
G_COEFFS = (1.2121, -1.1055, 0.7879)

UPPER_MASK = np.array([b in UPPER_BODY_BONES for b in SKETCH_BONES])
LOWER_MASK = np.array([b in LOWER_BODY_BONES for b in SKETCH_BONES])


def transform_angle(beta):
    """f(beta) = (pi/2) g(2 beta / pi), beta in radians in [0, pi/2] (clipped)."""
    beta = np.clip(np.asarray(beta, float), 0.0, np.pi / 2)
    x = 2.0 * beta / np.pi
    a, b, c = G_COEFFS
    return (np.pi / 2) * (a * x ** 3 + b * x ** 2 + c * x)


def bone_screen_angles(bones_3d) -> np.ndarray:
    """Angle (radians, 0..pi/2) between each 3D bone (n, 3) and the screen plane (z = depth)."""
    b = np.asarray(bones_3d, float)
    length = np.linalg.norm(b, axis=-1)
    planar = np.linalg.norm(b[..., :2], axis=-1)
    return np.arctan2(np.abs(b[..., 2]), np.maximum(planar, 1e-12)) * (length > 1e-12)


def target_foreshortening(bones_3d, valid=None, transform: bool = True,
                          subtract_min: bool = True) -> np.ndarray:
    """phi_i = cos f(beta_i - min over the bone's half of the body), for the 17 sketch bones.

    bones_3d (17, 3): rough-fit bones in the viewer frame (z toward the viewer), in the order
    of ``joint_names.SKETCH_BONES``. ``valid`` (17,) bool marks drawn bones; the minimum is
    taken over drawn bones only (undrawn ones get phi = 1 and are unused downstream).
    ``transform`` / ``subtract_min`` switch the two steps off (for ablations).
    """
    beta = bone_screen_angles(bones_3d)
    valid = np.ones(len(beta), bool) if valid is None else np.asarray(valid, bool)
    beta_n = beta.copy()
    for mask in (UPPER_MASK, LOWER_MASK):
        sel = mask & valid
        if sel.any() and subtract_min:
            beta_n[mask] = beta[mask] - beta[sel].min()
    beta_n = np.clip(beta_n, 0.0, np.pi / 2)
    phi = np.cos(transform_angle(beta_n) if transform else beta_n)
    phi[~valid] = 1.0
    return phi



# Bone groups whose longest drawn bone tells the drawing's scale (pixels per metre of a bone in
# the picture plane): the arms, the legs and the torso, measured against the body's bones.
_BONE = {b: i for i, b in enumerate(SKETCH_BONES)}
SCALE_GROUPS = (
    tuple(_BONE[b] for b in (("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
                             ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"))),
    tuple(_BONE[b] for b in (("left_hip", "left_knee"), ("left_knee", "left_ankle"),
                             ("right_hip", "right_knee"), ("right_knee", "right_ankle"))),
    tuple(_BONE[b] for b in (("pelvis", "spine"), ("spine", "neck"))),
)
TORSO_BONES = SCALE_GROUPS[2]
HEAD_BONES = (_BONE[("neck", "head")],)
CARTOON_HEAD = 2.0      # a neck -> head bone drawn this much longer than the scale gives


def drawn_scale(drawn_lengths, model_lengths, valid) -> float | None:
    """Pixels per metre of a bone drawn in the picture plane, or None (too few bones).

    Foreshortening only shortens, so each group's longest bone (drawn / body length) is the
    closest to the picture plane; the median over the groups (arms, legs, torso) is robust to
    one group drawn out of proportion (a cartoon's short legs) or turned into depth."""
    d = np.asarray(drawn_lengths, float)
    m = np.maximum(np.asarray(model_lengths, float), 1e-9)
    ok = np.asarray(valid, bool)
    per_group = []
    for g in SCALE_GROUPS:
        sel = [i for i in g if ok[i] and d[i] > 0]
        if g == TORSO_BONES and len(sel) > 1:     # the torso as one line, as it is measured
            per_group.append(d[sel].sum() / m[sel].sum())
        elif sel:
            per_group.append(max(d[i] / m[i] for i in sel))
    return float(np.median(per_group)) if len(per_group) >= 2 else None


def shown_foreshortening(drawn_lengths, model_lengths, valid, bones) -> np.ndarray:
    """phi (17,) that a cartoon's drawing shows for ``bones``: their drawn length over the
    length the drawing's scale gives them (clipped to 1; a bone drawn at or above its length
    is in the picture plane, the cartoon's big head faces the viewer); 0 for the other bones,
    when the scale is unknown and when the figure is not drawn as a cartoon."""
    phi = np.zeros(len(SKETCH_BONES))
    s = drawn_scale(drawn_lengths, model_lengths, valid)
    if s is None:
        return phi
    d = np.asarray(drawn_lengths, float)
    m = np.maximum(np.asarray(model_lengths, float), 1e-9)
    # Only a cartoon, told by its head (drawn CARTOON_HEAD times too big), is read this way:
    # on realistic proportions the scale estimate is too rough (its longest bones are rarely
    # all in the picture plane), and the lifter reads depth better (held-out bench: 1 deg).
    head = [i for i in HEAD_BONES if valid[i]]
    if not head or d[head[0]] / (m[head[0]] * s) < CARTOON_HEAD:
        return phi
    idx = [i for i in bones if valid[i]]
    phi[idx] = np.minimum(d[idx] / (m[idx] * s), 1.0)
    torso = [i for i in TORSO_BONES if i in idx]
    if len(torso) > 1:                 # the spine drawn: the torso as one line sets both
        phi[torso] = min(d[torso].sum() / (m[torso].sum() * s), 1.0)
    return phi
