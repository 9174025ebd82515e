"""The artist's corrections of a fitted pose: depth flips, facing, pinned bones, alternatives.

A single drawing leaves each bone's depth sign open: a limb pointing toward the viewer and one
pointing away project to the same strokes. These are the tools to choose:

* **depth** ``{keypoint: "toward" | "away"}``: the sketch bone that ends at that keypoint
  (``left_wrist`` = the left forearm, ``left_elbow`` = the upper arm, ``left_knee`` = the
  thigh, ``left_ankle`` = the shin, ``neck`` = the torso, ``head`` = the head) keeps pointing
  toward (+z, viewer frame) or away from the viewer. The fit starts with the bone flipped
  through the screen plane (``flip_bone``: same screen direction, same foreshortening, its
  children keep their world directions) and a hinge on the bone's viewer-z direction
  (``depth_energy``) keeps it there while the rest is re-solved.
* **facing** ``"toward" | "away"``: the mirrored reading. Reflecting a pose through the screen
  plane projects to the same drawing, but reflection swaps the body's sides, so the other
  facing is the same joints with the left/right labels swapped (``mirror_keypoints``), started
  from the reflected pose (``mirror_pose``: turned by 180 degrees, every depth inverted).
* **pins** ``{SMPL-X joint: local axis-angle}``: rotations the artist set by hand, kept as they
  are (``PinnedPose``); the sketch bones they rotate leave the 2D terms (``pinned_bone_mask``).
* **alternatives**: the K lowest-energy distinct depth readings, re-solved from flipped starts
  of the most ambiguous (most foreshortened) limbs (``alternatives``).
* **contacts**: a self-contact the network found that the drawing does not show, let go
  (``release_contact``), one it found but was not sure enough of to close, closed
  (``accept_contact``), or a hand put on a body part where the network missed the touch
  (``add_contact``): the result fitted afresh with the changed contacts.
* **swap** ``"arms" | "legs"``: the drawn arms (elbows, wrists) or legs (knees, ankles, toes)
  read with the character's left and right exchanged, the torso kept (``swap_sides``): where
  two limbs cross or overlap, as in a side view, the network can put the left label on the
  right limb. The result fitted afresh from the relabelled joints.

Everything here is pure numpy/torch; the pipeline (``pipeline.pose_from_keypoints``) applies
the options, ``resolve`` re-solves a result warm-started from its pose.
"""
from __future__ import annotations

import dataclasses
import math
from itertools import combinations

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
AMBIGUOUS_MIN = math.sin(math.radians(15.0))  # limbs at least this far out of the screen
LIMB_JOINTS = ("left_elbow", "left_wrist", "right_elbow", "right_wrist",
               "left_knee", "left_ankle", "right_knee", "right_ankle")
N_BODY = 22
# the drawn joints a swap relabels (left <-> right), per limb pair; the shoulders and hips stay
SWAP_JOINTS = {"arms": ("elbow", "wrist"), "legs": ("knee", "ankle", "toe")}
RESOLVE_ITERATIONS = 40     # final-fit iterations of a warm-started re-solve (within 1 s)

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


def reading_energy(result) -> float:
    """The fit's energy without the correction hinge (what compares two readings)."""
    e = (result.extras or {}).get("energies") or {}
    return float(sum(v for k, v in e.items()
                     if k in ("parallel", "foreshortening", "regularity", "naturalness",
                              "contacts")))


# ----------------------------------------------------------------------------- re-solving
def warm_start_of(result, smplx: dict | None = None) -> dict:
    """A pipeline warm start from a result (or from ``smplx`` on the result's camera)."""
    smplx = result.smplx if smplx is None else smplx
    cam = (result.extras or {}).get("camera") or {}
    s = cam.get("metres_per_pixel")
    if not s:
        s = 1.8 / max(result.image_size[1], 1)
    return {"global_orient": np.asarray(smplx["global_orient"], float).reshape(3),
            "body_pose": np.asarray(smplx["body_pose"], float).reshape(63),
            "camera": (float(s), np.asarray(smplx["transl"], float).reshape(3)[:2])}


def touches_of(result) -> tuple:
    """The artist's contacts of ``result`` as ``FitOptions.touches`` (re-solving keeps them)."""
    return tuple((c.touch[0], c.touch[1]) for c in result.contacts if c.touch)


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


def contact_heatmap(result) -> np.ndarray | None:
    """A heatmap with the result's contact regions found in the drawing filled (re-solving
    keeps the contacts; the artist's own go as ``touches_of``): the closed ones at 1, the
    suggested ones at their own peak, so a re-solve closes and suggests the same."""
    from .result import suggested_contacts
    found = [(c, 1.0) for c in result.contacts if not c.touch]
    found = [(c, float(c.confidence)) for c in suggested_contacts(result)] + found
    if not found:
        return None
    import cv2
    w, h = result.image_size
    hm = np.zeros((int(h), int(w)), np.float32)
    for c, value in found:
        pts = np.round(np.asarray(c.points, float)).astype(np.int32).reshape(-1, 1, 2)
        if len(pts) >= 3:
            cv2.fillPoly(hm, [pts], value)
        elif len(pts):
            for x, y in pts[:, 0]:
                cv2.circle(hm, (int(x), int(y)), 2, value, -1)
    return hm if hm.max() > 0 else None


def _result_options(result, options):
    from .pipeline import FitOptions
    if options is not None:
        return options
    ex = result.extras or {}
    return FitOptions(mode=ex.get("mode") or "sketch2pose", quality=ex.get("quality") or "fast")


def held_depths(result, except_joints=()) -> dict:
    """The current depth signs of the drawn bones clearly out of the screen plane (at least
    ``AMBIGUOUS_MIN``): what a one-bone correction keeps while the rest is re-solved."""
    z = bone_depths(result.joints_3d)
    kp = np.asarray(result.keypoints, float)
    out = {}
    for i, (a, b) in enumerate(SKETCH_BONES):
        if b in except_joints or kp[KEYPOINT_INDEX[a], 2] <= 0 or kp[KEYPOINT_INDEX[b], 2] <= 0:
            continue
        if abs(z[i]) >= AMBIGUOUS_MIN:
            out[b] = "toward" if z[i] > 0 else "away"
    return out


def _keep_confidences(out, contacts) -> None:
    """A re-solve finds its closed contacts again in ``contact_heatmap``'s filled regions
    (peak 1): each takes back the heatmap peak of the one it came from (the nearest centre)."""
    before = [c for c in contacts if not c.touch and len(c.points) and c.confidence is not None]
    if not before:
        return
    centres = np.array([np.asarray(c.points, float).reshape(-1, 2).mean(0) for c in before])
    for c in out.contacts:
        if c.touch or not len(c.points):
            continue
        d = np.linalg.norm(centres - np.asarray(c.points, float).reshape(-1, 2).mean(0), axis=1)
        c.confidence = before[int(np.argmin(d))].confidence


def _carry_extras(out, ex: dict) -> None:
    """A re-solved result keeps what the one it came from (extras ``ex``) recorded: its facing
    (with the new value), the figure confidence, the edited joints, the released contacts."""
    facing = dict(ex.get("facing") or {})
    facing["value"] = facing_of(out.joints_3d)[0]
    out.extras["facing"] = facing
    for key in ("figure_confidence", "edited_joints", "released_contacts", "swapped"):
        if key in ex:
            out.extras[key] = ex[key]


def resolve(result, options=None, *, keypoints=None, smplx=None, depth=None, pins=None,
            keep=None, rough_iterations: int = 0, final_iterations: int = RESOLVE_ITERATIONS,
            progress=None, cancel=None):
    """Re-solve ``result`` warm-started from its pose (or ``smplx``): the drawn joints
    ``keypoints`` (default: the result's), the depth choices ``depth`` (default: the
    result's ``extras.depth``), pinned rotations ``pins``. ``rough_iterations`` > 0 first
    re-fits the 2D joints (edited joints); 0 goes straight to the final fit (a flip keeps
    the drawing); ``keep``: depth signs held but not recorded (``held_depths``). Returns a
    new PoseResult; extras keep the result's facing."""
    from .pipeline import pose_from_keypoints
    options = _result_options(result, options)
    ex = result.extras or {}
    depth = check_depth(ex.get("depth") if depth is None else depth)
    kp = np.asarray(result.keypoints if keypoints is None else keypoints, float)
    warm = warm_start_of(result, smplx)
    warm["keep_depth"] = {j: v for j, v in (keep or {}).items() if j not in depth}
    opts = dataclasses.replace(options, depth=depth, pins=check_pins(pins), facing=None,
                               warm_start=warm, touches=touches_of(result), swap=(),
                               rough_iterations=rough_iterations,
                               final_iterations=final_iterations)
    heatmap = contact_heatmap(result) if options.use_contacts else None
    out = pose_from_keypoints(kp, result.image_size, opts, contacts_heatmap=heatmap,
                              progress=progress, cancel=cancel, image_path=result.image_path)
    _keep_confidences(out, result.contacts)
    _carry_extras(out, ex)
    return out


def flip_depth(result, joint: str, options=None, pins=None, **kw):
    """``result`` with the bone ending at ``joint`` flipped in depth, the rest re-solved."""
    from .pipeline import get_body
    if joint not in BONE_INDEX:
        raise InputError(f"{joint!r} is not a keypoint a bone ends at (one of "
                         f"{', '.join(DEPTH_JOINTS)})")
    options = _result_options(result, options)
    body = get_body(options.body_path)
    want = opposite(depth_of(result.joints_3d, joint))
    depth = dict(check_depth((result.extras or {}).get("depth")))
    depth[joint] = want
    go, bp = flip_bone(body, result.smplx["global_orient"], result.smplx["body_pose"], joint)
    smplx = dict(result.smplx, global_orient=go, body_pose=bp)
    if pins:
        _apply_pins(smplx, pins)
    kw.setdefault("keep", held_depths(result, except_joints=(joint,)))
    return resolve(result, options, smplx=smplx, depth=depth, pins=pins, **kw)


def flip_facing(result, options=None, pins=None, **kw):
    """The mirrored reading of ``result``: labels swapped, pose reflected, re-solved.
    Pins are mirrored with the pose (a pinned left elbow becomes the right one)."""
    ex = result.extras or {}
    kp = mirror_keypoints(result.keypoints)
    depth = mirror_depth(check_depth(ex.get("depth")))
    smplx = mirror_smplx(result.smplx)
    mirrored = type(result)(**{**result.__dict__, "keypoints": kp, "smplx": smplx})
    pins_m = None
    if pins:
        pins_m = {}
        for name, aa in pins.items():
            m = mirror_name(name)
            if name == "pelvis":
                pins_m[m] = np.asarray(smplx["global_orient"], float)
            else:
                pins_m[m] = np.asarray(aa, float) * np.array([1.0, -1.0, -1.0])
    out = resolve(mirrored, options, depth=depth, pins=pins_m, **kw)
    value = facing_of(out.joints_3d)[0]
    out.extras["facing"] = {"value": value, "confidence": 1.0, "source": "user"}
    if "edited_joints" in ex:
        out.extras["edited_joints"] = sorted(mirror_name(n) for n in ex["edited_joints"])
    return out


def _fit_with_contacts(result, contacts, options, pins, progress, cancel, keypoints=None,
                       depth=None, facing="kept"):
    """A fresh fit of ``result``'s drawn joints (or ``keypoints``) with ``contacts`` (its own,
    one let go or one added), keeping its facing (``facing=None``: the joints' labels as
    given), depth choices (or ``depth``) and keypoint noise, and ``pins``."""
    from .pipeline import pose_from_keypoints
    ex = result.extras or {}
    chosen = type(result)(**{**result.__dict__, "contacts": list(contacts)})
    opts = dataclasses.replace(
        options, depth=check_depth(ex.get("depth") if depth is None else depth),
        pins=check_pins(pins),
        facing=facing_of(result.joints_3d)[0] if facing == "kept" else facing,
        warm_start=None, touches=touches_of(chosen), swap=(),
        keypoint_noise=ex.get("keypoint_noise", options.keypoint_noise))
    heatmap = contact_heatmap(chosen) if opts.use_contacts else None
    kp = result.keypoints if keypoints is None else keypoints
    out = pose_from_keypoints(kp, result.image_size, opts, contacts_heatmap=heatmap,
                              progress=progress, cancel=cancel, image_path=result.image_path)
    _keep_confidences(out, chosen.contacts)
    _carry_extras(out, ex)
    return out


def swap_sides(result, limbs, options=None, pins=None, progress=None, cancel=None):
    """``result`` fitted again with the drawn ``limbs`` ("arms" or "legs", or both) read the
    other way round: the left limb's joints labelled right and the right's left
    (``swap_keypoints``), the torso's joints as they were. What belongs to a drawn stroke moves
    with it: the depth choices, the artist's touches and the edited joints. A fresh fit from
    the relabelled joints with the labels as given (a wanted facing could mirror every label
    and so swap the other limbs instead); pins stay on their bones. ``extras.swapped`` lists
    the limbs read swapped against the first reading (swapping again takes them off)."""
    from .result import ContactRegion
    limbs = check_swap(limbs)
    if not limbs:
        raise InputError("say which limbs to swap: 'arms' or 'legs'")
    options = _result_options(result, options)
    ex = result.extras or {}
    depth = {swapped_name(j, limbs): v for j, v in check_depth(ex.get("depth")).items()}
    contacts = []
    for c in result.contacts:
        if c.touch:
            hand, part = c.touch
            if "arms" in limbs:
                hand = "right" if hand == "left" else "left"
            part = swapped_name(part, limbs, part=True)
            c = ContactRegion([f"{hand}_wrist"], np.zeros((0, 2)), touch=[hand, part])
        contacts.append(c)
    out = _fit_with_contacts(result, contacts, options, pins, progress, cancel,
                             keypoints=swap_keypoints(result.keypoints, limbs), depth=depth,
                             facing=None)
    if "edited_joints" in ex:
        out.extras["edited_joints"] = sorted(swapped_name(n, limbs) for n in ex["edited_joints"])
    out.extras["swapped"] = sorted(set(ex.get("swapped") or ()) ^ set(limbs))
    return out


def release_contact(result, index: int, options=None, pins=None, progress=None, cancel=None):
    """``result`` fitted again without its contact ``index`` (a touch the network found that
    the drawing does not show). The drawn joints, the facing, the depth choices, the pins and
    the other contacts stay; ``extras.released_contacts`` lists what was let go, and later
    re-solves keep it out (they take the result's contacts).

    A fresh fit, not a warm re-solve: started from the closed pose the hand stays near the body
    (the case of tests/test_contacts.py, a hand pulled onto the chest from 17.5 cm, ends 4.4 cm
    from it after a warm re-solve and 17.5 cm after this fit: 1-2 s against 0.3 s)."""
    contacts = list(result.contacts)
    if not 0 <= int(index) < len(contacts):
        raise InputError(f"no contact {index} to release: the result has {len(contacts)}")
    options = _result_options(result, options)
    gone = contacts.pop(int(index))
    out = _fit_with_contacts(result, contacts, options, pins, progress, cancel)
    out.extras["released_contacts"] = list((result.extras or {}).get("released_contacts")
                                           or []) + [{"bones": list(gone.bones),
                                                      "regions": list(gone.regions)}]
    return out


def accept_contact(result, index: int, options=None, pins=None, progress=None, cancel=None):
    """``result`` fitted again with its suggested contact ``index`` closed (one the network
    found but was not sure of, ``suggested_contacts``). The drawn joints, the facing, the
    depth choices, the pins and the other contacts stay; the contact then counts as found and
    closed (its X lets it go again)."""
    from .result import contact_json, suggested_contacts
    suggested = suggested_contacts(result)
    if not 0 <= int(index) < len(suggested):
        raise InputError(f"no suggested contact {index} to close: the result has "
                         f"{len(suggested)}")
    options = _result_options(result, options)
    taken = suggested.pop(int(index))
    ex = dict(result.extras or {})
    ex["contacts_suggested"] = [contact_json(c) for c in suggested]
    chosen = type(result)(**{**result.__dict__, "extras": ex})
    return _fit_with_contacts(chosen, list(result.contacts) + [taken], options, pins, progress,
                              cancel)


def add_contact(result, hand: str, part: str, options=None, pins=None, progress=None,
                cancel=None):
    """``result`` fitted again with its ``hand`` ("left" | "right") on the body part ``part``
    (a key of ``TOUCH_PARTS``; the other hand's wrist: hands together): a touch the drawing
    shows that the network missed. The fit closes that hand's vertices onto the part's
    (``FitOptions.touches``, applied even with the panel's contacts off); the drawn joints, the
    facing, the depth choices, the pins and the other contacts stay. The result lists it among
    its contacts with ``touch`` = [hand, part]; releasing it takes it away again."""
    from .result import ContactRegion
    (hand, part), = check_touches([(hand, part)])
    if any(c.touch and tuple(c.touch) == (hand, part) for c in result.contacts):
        raise InputError(f"the {hand} hand is already on the {TOUCH_PARTS[part].lower()}")
    options = _result_options(result, options)
    touch = ContactRegion([f"{hand}_wrist"], np.zeros((0, 2)), touch=[hand, part])
    return _fit_with_contacts(result, list(result.contacts) + [touch], options, pins, progress,
                              cancel)


def _apply_pins(smplx: dict, pins: dict) -> None:
    full = np.concatenate([np.asarray(smplx["global_orient"], float).reshape(1, 3),
                           np.asarray(smplx["body_pose"], float).reshape(21, 3)])
    for name, aa in pins.items():
        full[SMPLX_INDEX[name]] = np.asarray(aa, float)
    smplx["global_orient"], smplx["body_pose"] = full[0].copy(), full[1:].reshape(63).copy()


def ambiguous_limbs(result, n: int = 4) -> list:
    """The limbs whose depth the drawing leaves most open: drawn limb bones, unconstrained,
    at least ``AMBIGUOUS_MIN`` out of the screen, most foreshortened first."""
    z = np.abs(bone_depths(result.joints_3d))
    kp = np.asarray(result.keypoints, float)
    fixed = set(check_depth((result.extras or {}).get("depth")))
    cand = []
    for j in LIMB_JOINTS:
        a = SKETCH_BONES[BONE_INDEX[j]][0]
        if j in fixed or kp[KEYPOINT_INDEX[j], 2] <= 0 or kp[KEYPOINT_INDEX[a], 2] <= 0:
            continue
        if z[BONE_INDEX[j]] >= AMBIGUOUS_MIN:
            cand.append((z[BONE_INDEX[j]], j))
    return [j for _, j in sorted(cand, reverse=True)[:n]]


def depth_reading(result) -> tuple:
    """The result's depth signs over the limbs out of the screen plane (identifies a
    reading: two results with the same signs are the same reading)."""
    z = bone_depths(result.joints_3d)
    return tuple((j, "toward" if z[BONE_INDEX[j]] > 0 else "away") for j in LIMB_JOINTS
                 if abs(z[BONE_INDEX[j]]) >= DEPTH_MARGIN)


def alternatives(result, options=None, k: int = 4, n_limbs: int = 4, pins=None,
                 cancel=None) -> list:
    """Up to ``k`` distinct depth readings of ``result``, lowest energy first, the result's
    own reading included: re-solved from flips of each of the ``n_limbs`` most ambiguous
    limbs and of each pair of the three most ambiguous."""
    from .pipeline import get_body
    options = _result_options(result, options)
    body = get_body(options.body_path)
    limbs = ambiguous_limbs(result, n_limbs)
    sets = [(j,) for j in limbs] + list(combinations(limbs[:3], 2))
    base_depth = check_depth((result.extras or {}).get("depth"))
    # the result's own reading, scored under the same re-solve as the flipped ones
    own = depth_reading(result)
    found = {own: (reading_energy(resolve(result, options, pins=pins, cancel=cancel)), result)}
    for flips in sets:
        go, bp = result.smplx["global_orient"], result.smplx["body_pose"]
        depth = dict(base_depth)
        for j in flips:
            depth[j] = opposite(depth_of(result.joints_3d, j))
            go, bp = flip_bone(body, go, bp, j)
        smplx = dict(result.smplx, global_orient=go, body_pose=bp)
        if pins:
            _apply_pins(smplx, pins)
        alt = resolve(result, options, smplx=smplx, depth=depth, pins=pins, cancel=cancel)
        key, e = depth_reading(alt), reading_energy(alt)
        if key != own and (key not in found or e < found[key][0]):
            found[key] = (e, alt)
    ranked = sorted(found.values(), key=lambda t: t[0])
    if all(r is not result for _, r in ranked[:k]):
        ranked = [found[own]] + ranked[:k - 1]
    for e, r in ranked:
        r.extras["reading_energy"] = float(e)
    return [r for _, r in ranked[:k]]
