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

