"""Hand presets and head turn: the pose features the fit does not infer (paper Sec. 7, Fig. 17).

Pure numpy (no bpy, no torch: the panel's sliders run this on Blender's main thread; the head
turn composes rotations as quaternions). The user picks one of a few predefined hand poses per hand, with a curl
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


def _quaternion(aa) -> np.ndarray:
    """Axis-angle (3,) -> unit quaternion (w, x, y, z)."""
    aa = np.asarray(aa, float)
    theta = float(np.linalg.norm(aa))
    if theta < 1e-12:
        return np.array([1.0, *(aa / 2)])
    return np.concatenate([[np.cos(theta / 2)], np.sin(theta / 2) * aa / theta])


def _multiply(a, b) -> np.ndarray:
    """Quaternion product a * b (the rotation b first, then a)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _axis_angle(q) -> np.ndarray:
    """Unit quaternion -> axis-angle (3,), angle in [0, pi]."""
    q = np.asarray(q, float) / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return 2 * q[1:]
    return q[1:] / s * 2 * np.arctan2(s, q[0])


def turn_head(neck_pose: np.ndarray, degrees: float, neck_axis) -> np.ndarray:
    """The neck's axis-angle (3,) with the head turned by ``degrees`` about the neck's axis.

    ``neck_axis`` is the neck bone's rest direction in the body frame (neck joint -> head
    joint, e.g. ``joints_rest[head] - joints_rest[neck]``). The turn is applied in the neck's
    own frame before the fitted rotation, so the neck keeps its fitted direction and only the
    head turns about it: positive degrees turn the face towards the character's left.
    """
    axis = np.asarray(neck_axis, float)
    axis = axis / np.linalg.norm(axis)
    turn = _quaternion(axis * np.radians(degrees))
    return _axis_angle(_multiply(_quaternion(neck_pose), turn)).astype(np.float32)
