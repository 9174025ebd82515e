"""Hand presets and head turn: the pose features the fit does not infer (paper Sec. 7, Fig. 17).

Pure numpy, no bpy. The user picks one of a few predefined hand poses per hand, with a curl
amount, and turns the head about the neck's axis; the Blender panel applies these live on the
pose bones without re-running the fit.

Conventions (interfaces.md): SMPL-X axis-angle per joint relative to its parent, zero pose =
flat hands, palms down, in the body frame (Y up, the body faces +Z, +X = character's left).
The SMPL-X hand joints' rest frames are aligned with the body frame, so a finger's flexion
axis can be written in body coordinates: a left finger points along +X with the palm facing
-Y, so curling it towards the palm is a rotation about -Z; the right hand is the mirror image
(x -> -x, which maps an axis-angle vector (x, y, z) to (x, -y, -z)).

A hand pose is 15 joints x 3 in SMPL-X order: index1-3, middle1-3, pinky1-3, ring1-3,
thumb1-3 (joint 1 = the knuckle, 3 = the fingertip end).
"""
from __future__ import annotations

import numpy as np

HAND_PRESETS = ("relaxed", "flat", "fist", "palmar_flexion")
HAND_FINGERS = ("index", "middle", "pinky", "ring", "thumb")

# Flexion angles in degrees per finger and joint (1, 2, 3) for each preset at curl = 1.
# relaxed: the gentle curl of a hand at rest, more towards the little finger.
# flat: an open flat palm (the SMPL-X zero hand pose).
# fist: a closed fist, the thumb folded over the fingers.
# palmar_flexion: fingers kept straight and bent towards the palm at the knuckles only.
_FLEXION_DEG = {
    "relaxed": {"index": (12, 18, 10), "middle": (16, 22, 12), "ring": (20, 26, 14),
                "pinky": (24, 30, 16), "thumb": (10, 10, 12)},
    "flat": {f: (0, 0, 0) for f in HAND_FINGERS},
    "fist": {"index": (80, 100, 60), "middle": (85, 100, 60), "ring": (88, 100, 60),
             "pinky": (90, 100, 60), "thumb": (35, 45, 50)},
    "palmar_flexion": {"index": (70, 0, 0), "middle": (72, 0, 0), "ring": (74, 0, 0),
                       "pinky": (76, 0, 0), "thumb": (15, 10, 0)},
}

# Flexion axis of the left hand's fingers in the body frame. The thumb leaves the palm at its
# front edge pointing out, forward and a little down (thumb1 -> thumb3 of the free body's rest
# pose: (0.66, -0.34, 0.66)) and curls under the palm towards the index and middle knuckles;
# its axis is the cross product of those two directions, nearly vertical.
_LEFT_FINGER_AXIS = np.array([0.0, 0.0, -1.0])
_LEFT_THUMB_AXIS = np.array([0.391, 0.917, 0.083]) / np.linalg.norm([0.391, 0.917, 0.083])

# A reflection x -> -x maps an axis-angle (pseudo)vector (x, y, z) to (x, -y, -z).
_MIRROR = np.array([1.0, -1.0, -1.0])


def hand_pose(preset: str = "relaxed", curl: float = 1.0, side: str = "left") -> np.ndarray:
    """The SMPL-X hand pose (45,) axis-angle for a preset, scaled by ``curl`` in [0, 1].

    ``curl`` = 0 gives the flat hand, 1 the full preset; values outside are clipped.
    ``side`` is the character's own side, ``"left"`` or ``"right"``.
    """
    if preset not in _FLEXION_DEG:
        raise ValueError(f"unknown hand preset {preset!r}; expected one of {HAND_PRESETS}")
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', not {side!r}")
    curl = float(np.clip(curl, 0.0, 1.0))
    pose = np.zeros((15, 3))
    for f, finger in enumerate(HAND_FINGERS):
        axis = _LEFT_THUMB_AXIS if finger == "thumb" else _LEFT_FINGER_AXIS
        for j, deg in enumerate(_FLEXION_DEG[preset][finger]):
            pose[3 * f + j] = axis * np.radians(deg) * curl
    if side == "right":
        pose = pose * _MIRROR
    return pose.reshape(45).astype(np.float32)


def _axis_angle(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> axis-angle (3,), stable near 0 and pi."""
    cos = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    theta = np.arccos(cos)
    if theta < 1e-8:
        return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2
    if np.pi - theta < 1e-4:
        # near pi: axis from the symmetric part
        M = (R + np.eye(3)) / 2
        k = np.sqrt(np.clip(np.diag(M), 0, None))
        i = int(np.argmax(k))
        k[:] = M[i] / max(k[i], 1e-12)
        return k / np.linalg.norm(k) * theta
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w / (2 * np.sin(theta)) * theta


def turn_head(neck_pose: np.ndarray, degrees: float, neck_axis) -> np.ndarray:
    """The neck's axis-angle (3,) with the head turned by ``degrees`` about the neck's axis.

    ``neck_axis`` is the neck bone's rest direction in the body frame (neck joint -> head
    joint, e.g. ``joints_rest[head] - joints_rest[neck]``). The turn is applied in the neck's
    own frame before the fitted rotation, so the neck keeps its fitted direction and only the
    head turns about it: positive degrees turn the face towards the character's left.
    """
    from .lbs import rotation_matrices     # torch: only when a head is turned
    axis = np.asarray(neck_axis, float)
    axis = axis / np.linalg.norm(axis)
    turn = rotation_matrices(axis * np.radians(degrees))
    return _axis_angle(rotation_matrices(neck_pose) @ turn).astype(np.float32)
