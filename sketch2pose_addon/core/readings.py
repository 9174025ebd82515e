"""Readings of a drawing: which way each bone points in depth, which way the figure faces,
the mirrored and the swapped labels, and the bones the artist pinned.

A single drawing leaves each bone's depth sign open: a limb pointing toward the viewer and one
pointing away project to the same strokes. These are the pieces the fit and the artist's
corrections (``corrections.py``) read and hold a reading with:

* **depth** ``{keypoint: "toward" | "away"}``: the sketch bone that ends at that keypoint
  (``left_wrist`` = the left forearm, ``left_elbow`` = the upper arm, ``left_knee`` = the
  thigh, ``left_ankle`` = the shin, ``neck`` = the torso, ``head`` = the head) keeps pointing
  toward (+z, viewer frame) or away from the viewer. The fit starts with the bone flipped
  through the screen plane (``flip_bone``: same screen direction, same foreshortening, its
  children keep their world directions) and a hinge on the bone's viewer-z direction
  (``depth_energy``) keeps it there while the rest is re-solved.
* **facing** ``"toward" | "away"`` (``facing_of``): the mirrored reading. Reflecting a pose
  through the screen plane projects to the same drawing, but reflection swaps the body's
  sides, so the other facing is the same joints with the left/right labels swapped
  (``mirror_keypoints``), started from the reflected pose (``mirror_pose``: turned by 180
  degrees, every depth inverted).
* **pins** ``{SMPL-X joint: local axis-angle}``: rotations the artist set by hand, kept as they
  are (``PinnedPose``); the sketch bones they rotate leave the 2D terms (``pinned_bone_mask``).
* **swap** ``"arms" | "legs"``: the drawn arms (elbows, wrists) or legs (knees, ankles, toes)
  read with the character's left and right exchanged, the torso kept (``swap_keypoints``).
* **touches** ``(hand, body part)``: the artist's own contacts (``check_touches``).

Pure numpy/torch, below the pipeline: it imports nothing of the fit.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from .errors import InputError
from .joint_names import (BONE_END_JOINTS, BONE_ROTATED_BY, KEYPOINT_INDEX, KEYPOINT_NAMES,
                          KEYPOINT_SMPLX_INDICES, SKETCH_BONES, SMPLX_INDEX, SMPLX_JOINT_NAMES,
                          SMPLX_PARENTS, TOUCH_PARTS, mirror_name, own_arm)

DEPTH_VALUES = ("toward", "away")
FACING_VALUES = ("toward", "away", "auto")
DEPTH_MARGIN = math.sin(math.radians(10.0))  # a constrained bone tilts at least 10 degrees
DEPTH_WEIGHT = 100.0                         # hinge weight: well above Eq. 4's terms
# the network's facing below this confidence is flagged unsure (extras.facing.unsure: the panel
# lights Flip Facing, the command line says so). Chosen on the validation clips' drawings seen
# from the front or the back (e2e_val and e2e_shaded_val, 102, tests/bench/bench_end_to_end.py):
# below 0.85 the committed network is wrong on 8 of 40, above on 0 of 62; at 0.75 three of
# its 8 wrong readings went unflagged (models/README.md, "Facing unsure")
FACING_UNSURE = 0.85
N_BODY = 22
# the drawn joints a swap relabels (left <-> right), per limb pair; the shoulders and hips stay
SWAP_JOINTS = {"arms": ("elbow", "wrist"), "legs": ("knee", "ankle", "toe")}

# keypoint a bone ends at -> its index in SKETCH_BONES
BONE_INDEX = {b: i for i, b in enumerate(BONE_END_JOINTS)}
DEPTH_JOINTS = BONE_END_JOINTS               # every keypoint but the pelvis

# ----------------------------------------------------------------------------- checks
def check_depth(depth) -> dict:
    """Validate ``{keypoint: "toward" | "away"}``; raises InputError naming the problem."""
    out = {}
    for joint, value in dict(depth or {}).items():
        if joint not in BONE_INDEX:
            raise InputError(f"depth: {joint!r} is not a keypoint a bone ends at (one of "
                             f"{', '.join(DEPTH_JOINTS)})")
        if value not in DEPTH_VALUES:
            raise InputError(f"depth: {joint}={value!r}: use 'toward' or 'away'")
        out[joint] = value
    return out


def parse_depth(items) -> dict:
    """``["left_wrist=toward", ...]`` (the CLI's ``--depth``) -> ``{"left_wrist": "toward"}``."""
    out = {}
    for item in items or ():
        joint, sep, value = str(item).partition("=")
        if not sep:
            raise InputError(f"--depth {item!r}: write JOINT=toward or JOINT=away")
        out.update(check_depth({joint.strip(): value.strip().lower()}))
    return out


def check_pins(pins) -> dict:
    """Validate ``{SMPL-X body joint: axis-angle (3,)}``."""
    out = {}
    for name, aa in dict(pins or {}).items():
        if name not in SMPLX_JOINT_NAMES[:N_BODY]:
            raise InputError(f"pin: {name!r} is not an SMPL-X body joint")
        v = np.asarray(aa, float).reshape(-1)
        if v.size != 3 or not np.all(np.isfinite(v)):
            raise InputError(f"pin: {name!r} needs a finite axis-angle rotation (3 numbers)")
        out[name] = v
    return out


def choices_from_json(d: dict) -> tuple[dict, str | None]:
    """The depth and facing choices recorded in a result JSON (``extras.depth``,
    ``extras.facing.value``), for re-running from a result file."""
    extras = d.get("extras") if isinstance(d, dict) else None
    if not isinstance(extras, dict):
        return {}, None
    depth = extras.get("depth") if isinstance(extras.get("depth"), dict) else {}
    facing = extras.get("facing")
    value = facing.get("value") if isinstance(facing, dict) else None
    return check_depth(depth), value if value in DEPTH_VALUES else None


def check_touches(touches) -> tuple:
    """``FitOptions.touches`` checked: (hand, body part) pairs, no hand on its own arm."""
    out = []
    for t in touches or ():
        try:
            hand, part = t
        except (TypeError, ValueError):
            raise InputError(f"a touch is (hand, body part), not {t!r}") from None
        if hand not in ("left", "right"):
            raise InputError(f"unknown hand {hand!r} (use 'left' or 'right')")
        if part not in TOUCH_PARTS:
            raise InputError(f"unknown body part {part!r} (one of {', '.join(TOUCH_PARTS)})")
        if own_arm(hand, part):
            raise InputError(f"the {hand} hand cannot touch its own arm "
                             f"({TOUCH_PARTS[part].lower()})")
        if (hand, part) not in out:
            out.append((hand, part))
    return tuple(out)


# ----------------------------------------------------------------------------- geometry
def _rotvec_to_matrix(aa) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    return Rotation.from_rotvec(np.asarray(aa, float).reshape(-1, 3)).as_matrix()


def _matrix_to_rotvec(R) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(np.asarray(R, float).reshape(-1, 3, 3)).as_rotvec()


def _as_pose(go, bp) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(go, torch.Tensor):
        go = go.detach().numpy()
    if isinstance(bp, torch.Tensor):
        bp = bp.detach().numpy()
    return np.asarray(go, float).reshape(3).copy(), np.asarray(bp, float).reshape(63).copy()


def _world_frames(body, go, bp):
    """Global rotations (22, 3, 3) and joint positions (22, 3) of the body joints."""
    local = _rotvec_to_matrix(np.concatenate([go, bp]).reshape(N_BODY, 3))
    rest = body.joints_rest[:N_BODY].detach().numpy().astype(float)
    R = np.zeros((N_BODY, 3, 3))
    p = np.zeros((N_BODY, 3))
    for i in range(N_BODY):
        q = SMPLX_PARENTS[i]
        if q < 0:
            R[i], p[i] = local[i], rest[i]
        else:
            R[i] = R[q] @ local[i]
            p[i] = p[q] + R[q] @ (rest[i] - rest[q])
    return R, p, local


def keypoint_joints(joints) -> np.ndarray:
    """(55|22, 3) SMPL-X joints -> (18, 3) sketch keypoints."""
    return np.asarray(joints, float)[list(KEYPOINT_SMPLX_INDICES)]


def bone_depths(joints) -> np.ndarray:
    """Viewer-z of each sketch bone's unit direction (17,): > 0 toward the viewer."""
    k = keypoint_joints(joints)
    b = np.array([k[KEYPOINT_INDEX[c]] - k[KEYPOINT_INDEX[a]] for a, c in SKETCH_BONES])
    return b[:, 2] / np.maximum(np.linalg.norm(b, axis=1), 1e-9)


def depth_of(joints, joint: str) -> str:
    return "toward" if bone_depths(joints)[BONE_INDEX[joint]] > 0 else "away"


def screen_directions(joints) -> np.ndarray:
    """Screen angle of each sketch bone (17,) in degrees (viewer x right, y up)."""
    k = keypoint_joints(joints)
    b = np.array([k[KEYPOINT_INDEX[c]] - k[KEYPOINT_INDEX[a]] for a, c in SKETCH_BONES])
    return np.degrees(np.arctan2(b[:, 1], b[:, 0]))


def facing_of(joints) -> tuple[str, float]:
    """("toward" | "away", z of the torso's forward direction): forward = left x up, with
    left from the right to the left hip and shoulder, up from the pelvis to the neck."""
    j = np.asarray(joints, float)
    ix = SMPLX_INDEX
    left = (j[ix["left_hip"]] - j[ix["right_hip"]]) + (j[ix["left_shoulder"]]
                                                         - j[ix["right_shoulder"]])
    up = j[ix["neck"]] - j[ix["pelvis"]]
    f = np.cross(left, up)
    fz = float(f[2] / max(np.linalg.norm(f), 1e-9))
    return ("toward" if fz > 0 else "away"), fz


def opposite(value: str) -> str:
    return "away" if value == "toward" else "toward"


def flip_bone(body, go, bp, joint: str, sign: str | None = None, steps: int = 3):
    """The pose with the sketch bone ending at ``joint`` reflected through the screen plane
    (its viewer-z negated; ``sign`` "toward" / "away": only if it points the other way).

    The joint that turns the bone (``BONE_ROTATED_BY``) turns by the smallest rotation taking
    the bone to its reflection; its children are counter-rotated so every other bone keeps
    its world direction. Returns (global_orient (3,), body_pose (63,)) numpy."""
    go, bp = _as_pose(go, bp)
    i = BONE_INDEX[joint]
    pa, ch = (KEYPOINT_SMPLX_INDICES[KEYPOINT_INDEX[n]] for n in SKETCH_BONES[i])
    g = SMPLX_INDEX[BONE_ROTATED_BY[joint]]
    children = [c for c in range(N_BODY) if SMPLX_PARENTS[c] == g]
    R, p, local = _world_frames(body, go, bp)
    d0 = p[ch] - p[pa]
    if sign is not None and (d0[2] > 0) == (sign == "toward"):
        return go, bp
    target = d0 * np.array([1.0, 1.0, -1.0])
    target /= max(np.linalg.norm(target), 1e-12)
    for _ in range(steps):           # exact in one step when the bone hangs off joint g alone
        R, p, local = _world_frames(body, go, bp)
        d = p[ch] - p[pa]
        d /= max(np.linalg.norm(d), 1e-12)
        axis = np.cross(d, target)
        s, c = np.linalg.norm(axis), float(np.clip(d @ target, -1.0, 1.0))
        if s < 1e-9:
            if c > 0:
                break
            axis = np.cross(d, [0.0, 0.0, 1.0])     # exactly reversed: any perpendicular
            s = max(np.linalg.norm(axis), 1e-12)
        Q = _rotvec_to_matrix(axis / s * math.atan2(s, c))[0]
        Rg_new = Q @ R[g]
        q = SMPLX_PARENTS[g]
        new_local = local.copy()
        new_local[g] = Rg_new if q < 0 else R[q].T @ Rg_new
        for c_ in children:            # keep the children's world rotations
            new_local[c_] = Rg_new.T @ R[c_]
        aa = _matrix_to_rotvec(new_local)
        go, bp = aa[0].copy(), aa[1:].reshape(63).copy()
    return go, bp


def apply_depth_start(body, go, bp, depth: dict):
    """Flip every constrained bone that points the wrong way (parents first)."""
    go, bp = _as_pose(go, bp)
    order = sorted(depth, key=lambda j: BONE_INDEX[j])
    for joint in order:
        go, bp = flip_bone(body, go, bp, joint, sign=depth[joint])
    return go, bp


def mirror_keypoints(keypoints) -> np.ndarray:
    """The same drawn joints with the character's left and right labels swapped."""
    kp = np.asarray(keypoints, float)
    return kp[[KEYPOINT_INDEX[mirror_name(n)] for n in KEYPOINT_NAMES]].copy()


def check_swap(limbs) -> tuple:
    """Limb pairs to swap: a subset of ``SWAP_JOINTS`` ("arms", "legs"), sorted, no repeats."""
    if isinstance(limbs, str):
        limbs = (limbs,)
    out = set()
    for limb in limbs or ():
        if limb not in SWAP_JOINTS:
            raise InputError(f"unknown limbs {limb!r} to swap (use 'arms' or 'legs')")
        out.add(limb)
    return tuple(sorted(out))


def swapped_name(name: str, limbs, part: bool = False) -> str:
    """The keypoint ``name`` after the swap of ``limbs`` (a swapped limb's joint on the other
    side); ``part=True``: ``name`` is a body part as ``TOUCH_PARTS`` names it (the SMPL-X joint
    carrying its skin: ``left_shoulder`` = the upper arm, ``left_hip`` = the thigh)."""
    for limb in check_swap(limbs):
        joints = SWAP_JOINTS[limb]
        if part:
            joints = ("shoulder", "elbow", "wrist") if limb == "arms" else ("hip", "knee")
        if mirror_name(name) != name and name.split("_", 1)[1] in joints:
            return mirror_name(name)
    return name


def swap_keypoints(keypoints, limbs) -> np.ndarray:
    """The drawn joints with the left and right labels of ``limbs`` ("arms": elbows and
    wrists, "legs": knees, ankles and toes) exchanged; the torso's joints keep theirs."""
    kp = np.asarray(keypoints, float).copy()
    for limb in check_swap(limbs):
        for j in SWAP_JOINTS[limb]:
            a, b = KEYPOINT_INDEX["left_" + j], KEYPOINT_INDEX["right_" + j]
            kp[[a, b]] = kp[[b, a]]
    return kp


def mirror_depth(depth: dict) -> dict:
    """Depth choices for the mirrored reading: the same drawn bone, its depth inverted."""
    return {mirror_name(j): opposite(v) for j, v in (depth or {}).items()}


def mirror_pose(go, bp):
    """The pose reflected through the screen plane (z -> -z) and relabelled left <-> right:
    it projects onto the swapped labels exactly as the original onto its own, facing the
    other way. global_orient G -> Ry(180) M G M (M: the body's x -> -x mirror)."""
    from .prior import mirror_body_pose
    go, bp = _as_pose(go, bp)
    bp_m = mirror_body_pose(torch.tensor(bp[None], dtype=torch.float32))[0].numpy()
    G = _rotvec_to_matrix(go * np.array([1.0, -1.0, -1.0]))[0]       # M G M
    Ry = np.diag([-1.0, 1.0, -1.0])
    return _matrix_to_rotvec(Ry @ G)[0], bp_m.astype(float)


def mirror_smplx(smplx: dict) -> dict:
    """``mirror_pose`` on a whole SMPL-X parameter dict (hands swapped and mirrored too)."""
    out = {k: np.asarray(v, np.float32).copy() for k, v in smplx.items()}
    go, bp = mirror_pose(smplx["global_orient"], smplx["body_pose"])
    out["global_orient"], out["body_pose"] = go.astype(np.float32), bp.astype(np.float32)
    sign = np.array([1.0, -1.0, -1.0], np.float32)
    lh = np.asarray(smplx["left_hand_pose"], np.float32).reshape(15, 3)
    rh = np.asarray(smplx["right_hand_pose"], np.float32).reshape(15, 3)
    out["left_hand_pose"], out["right_hand_pose"] = (rh * sign).ravel(), (lh * sign).ravel()
    le, re = (np.asarray(smplx[k], np.float32) for k in ("leye_pose", "reye_pose"))
    out["leye_pose"], out["reye_pose"] = re * sign, le * sign
    out["jaw_pose"] = np.asarray(smplx["jaw_pose"], np.float32) * sign
    return out


# ----------------------------------------------------------------------------- fit pieces
class PinnedPose(torch.nn.Module):
    """A directly optimised pose whose pinned joints keep the given local rotations."""

    def __init__(self, global_orient, body_pose, pins: dict | None = None):
        super().__init__()
        go = torch.as_tensor(np.asarray(global_orient, np.float32)).reshape(1, 3)
        bp = torch.as_tensor(np.asarray(body_pose, np.float32)).reshape(1, 63)
        full = torch.cat([go, bp], 1).reshape(N_BODY, 3).clone()
        mask = torch.zeros(N_BODY, 1)
        for name, aa in (pins or {}).items():
            i = SMPLX_INDEX[name]
            full[i] = torch.as_tensor(np.asarray(aa, np.float32))
            mask[i] = 1.0
        self.register_buffer("fixed", full.clone())
        self.register_buffer("mask", mask)
        self.global_orient = torch.nn.Parameter(full[:1].reshape(1, 3).clone())
        self.body_pose = torch.nn.Parameter(full[1:].reshape(1, 63).clone())

    def forward(self):
        full = torch.cat([self.global_orient, self.body_pose], 1).reshape(-1, N_BODY, 3)
        full = full * (1 - self.mask) + self.fixed * self.mask
        B = full.shape[0]
        return full[:, 0], full[:, 1:].reshape(B, 63)

    def select(self, i: int) -> "PinnedPose":
        return self


def depth_energy(depth: dict):
    """Hinge on the constrained bones' viewer-z: ``f(go, bp, joints (B, 22, 3)) -> (B,)``,
    zero while each bone points its way by at least ``DEPTH_MARGIN``."""
    idx = [(KEYPOINT_SMPLX_INDICES[KEYPOINT_INDEX[SKETCH_BONES[BONE_INDEX[j]][0]]],
            KEYPOINT_SMPLX_INDICES[KEYPOINT_INDEX[j]], 1.0 if v == "toward" else -1.0)
           for j, v in depth.items()]
    pa = torch.tensor([a for a, _, _ in idx])
    ch = torch.tensor([c for _, c, _ in idx])
    sign = torch.tensor([s for _, _, s in idx])

    def energy(go, bp, joints):
        b = joints[:, ch] - joints[:, pa]
        z = b[..., 2] / torch.sqrt((b ** 2).sum(-1) + 1e-12)
        return DEPTH_WEIGHT * (torch.relu(DEPTH_MARGIN - sign * z) ** 2).sum(-1)
    return energy


def pinned_bone_mask(pins: dict) -> np.ndarray:
    """(17,) bool: False for the sketch bones a pinned joint turns (the artist overrides the
    drawing there)."""
    pinned = set(pins or ())
    return np.array([BONE_ROTATED_BY[b] not in pinned for _, b in SKETCH_BONES])


def pinned_keypoints(pins: dict) -> list:
    """Keypoints whose position hangs off a pinned rotation (dropped from E_2D when
    re-solving: only the artist moves them)."""
    pinned = {SMPLX_INDEX[n] for n in pins or ()}
    out = []
    for name in KEYPOINT_NAMES:
        i, hit = KEYPOINT_SMPLX_INDICES[KEYPOINT_INDEX[name]], False
        p = SMPLX_PARENTS[i]
        while p >= 0 and not hit:
            hit = p in pinned
            p = SMPLX_PARENTS[p]
        if hit:
            out.append(name)
    return out
