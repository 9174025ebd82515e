"""A sequence of drawings read as one motion: where a drawing's own reading is unsure, the
reading closest to its neighbours'.

A drawing alone leaves two things open that its neighbours in a sequence of thumbnails
settle: whether the figure faces the viewer (the mirrored reading draws the same strokes) and
which way a foreshortened limb points in depth. Each drawing is first fitted on its own, as
the single-drawing tools fit it (``pipeline.pose_from_image`` / ``pose_from_keypoints``);
then:

* **readings** (``readings``): the drawing's own result, and where it is unsure the other
  readings it allows: the mirrored facing (``corrections.flip_facing``) when the network's
  facing is below ``rd.FACING_UNSURE`` (``extras.facing.unsure``), and the depth
  readings ``corrections.alternatives`` lists (what Next Solution cycles through) whose
  energy is within ``DEPTH_CLOSE`` of the drawing's own reading;
* **the neighbours' flips** (``neighbour_flips``, ``flipped_readings``): a limb whose depth
  sign (out of the screen by at least ``rd.DEPTH_MARGIN``) is the other one in every
  neighbouring drawing that shows it clearly is unsure too, even where the drawing alone did
  not list it (a limb 10-15 degrees out of the screen, or past the four most foreshortened):
  the drawing re-solved with that limb flipped (``corrections.flip_depth``) is one more
  reading while its energy is within ``DEPTH_CLOSE`` of its own;
* **choice** (``choose``): over the whole sequence at once (a chain: Viterbi), the readings
  that move least from each drawing to the next (``pose_distance``: the mean angle between
  the sketch bones' directions and the turn of the torso's forward direction), an
  alternative paying ``reading_cost`` against the drawing's own reading (``FACING_WEIGHT``
  can make a facing the network was surer of cost more; it ships at 0). A drawing with
  one reading keeps it, so a sure drawing both stays as it is and anchors its neighbours; a
  turn the drawings show (sure facings) is kept.

Everything here is bpy-free (numpy / torch through the pipeline); the batch and the Blender
operator key what ``pose_sequence`` returns.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import corrections
from . import readings as rd
from .errors import Cancelled, InputError
from .joint_names import KEYPOINT_INDEX, SKETCH_BONES, SMPLX_INDEX

# a depth alternative is a reading of the drawing while its energy (``reading_energy``: the
# fit's terms, which may be negative) is at most this much above the drawing's own reading's
# (the alternatives farther above it are other poses, not an ambiguity of the strokes);
# tests/bench/README.md, "A sequence"
DEPTH_CLOSE = 0.02
# what choosing an alternative costs against the drawing's own reading, in pose_distance's
# degrees: a neighbour has to be this much closer to one of the other readings to change it
ALTERNATIVE_COST = 3.0
# the mirrored facing's cost may grow with the network's confidence in the drawing's own
# facing: this many degrees per unit of its log-odds. 0: only the facings the network is unsure
# of (below rd.FACING_UNSURE) have a mirrored reading at all, and among those its confidence did
# not tell the right ones: on the validation sequences 10 (0.6: 4 deg, 0.75: 11 deg) left 3 of
# 7 wrong facings of the shaded set, 0 left 1, bone error 23.00 -> 22.22 deg (line 15.70
# either way); tests/bench/README.md, "A sequence"
FACING_WEIGHT = 0.0
# weight of the torso's turn (degrees between its forward directions) in pose_distance
ROOT_WEIGHT = 0.5


@dataclass
class Reading:
    """One way of reading a drawing: its result and what made it ("own", "facing": the
    mirrored facing, "depth": a depth alternative, with the flipped limbs)."""
    result: object
    kind: str = "own"
    flipped: tuple = ()
    energy: float | None = None


# ----------------------------------------------------------------------------- distances
def _bone_directions(joints) -> np.ndarray:
    k = rd.keypoint_joints(joints)
    b = np.array([k[KEYPOINT_INDEX[c]] - k[KEYPOINT_INDEX[a]] for a, c in SKETCH_BONES])
    return b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-9)


def torso_forward(joints) -> np.ndarray:
    """The torso's forward direction (unit, viewer frame): (character's left) x up, as
    ``rd.facing_of`` takes it."""
    j = np.asarray(joints, float)
    ix = SMPLX_INDEX
    left = (j[ix["left_hip"]] - j[ix["right_hip"]]) + (j[ix["left_shoulder"]]
                                                         - j[ix["right_shoulder"]])
    f = np.cross(left, j[ix["neck"]] - j[ix["pelvis"]])
    return f / max(np.linalg.norm(f), 1e-9)


def _angle(a, b) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def bone_angles(joints_a, joints_b) -> np.ndarray:
    """Angle (degrees) between each sketch bone's direction in two poses (17,), viewer frame."""
    return _angle(_bone_directions(joints_a), _bone_directions(joints_b))


def root_turn(joints_a, joints_b) -> float:
    """Degrees between the torso's forward directions of two poses."""
    return float(_angle(torso_forward(joints_a), torso_forward(joints_b)))


def pose_distance(joints_a, joints_b) -> float:
    """How far one pose is from another (degrees): the sketch bones' mean direction change
    plus ``ROOT_WEIGHT`` x the torso's turn. Both in the viewer frame: the drawings of a
    sequence share the viewer."""
    return float(bone_angles(joints_a, joints_b).mean()
                 + ROOT_WEIGHT * root_turn(joints_a, joints_b))


# ----------------------------------------------------------------------------- readings
def _copy(result):
    return dataclasses.replace(result, extras=dict(result.extras or {}))


def facing_unsure(result) -> bool:
    facing = (result.extras or {}).get("facing") or {}
    return bool(facing.get("unsure"))


def readings(result, options=None, k: int = 4, close: float = DEPTH_CLOSE,
             cancel=None) -> list:
    """The readings of one drawing's ``result``: its own first, then the mirrored facing when
    its facing is unsure, then the depth alternatives whose energy is at most ``close`` above
    its own (None: every alternative ``corrections.alternatives`` lists)."""
    own = Reading(result)
    out = [own]
    if facing_unsure(result):
        out.append(Reading(corrections.flip_facing(result, options, cancel=cancel), "facing"))
    if corrections.ambiguous_limbs(result):
        base = _copy(result)          # alternatives() records energies on what it returns
        alts = corrections.alternatives(base, options, k=k, cancel=cancel)
        # the drawing's own reading is always among them, scored by the same re-solve
        e_own = float(next(r.extras["reading_energy"] for r in alts if r is base))
        own.energy = e_own
        mine = dict(corrections.depth_reading(result))
        for r in alts:
            if r is base:
                continue
            e = float(r.extras["reading_energy"])
            if close is None or e <= e_own + close:
                theirs = dict(corrections.depth_reading(r))
                flipped = tuple(j for j in theirs if mine.get(j, theirs[j]) != theirs[j])
                out.append(Reading(r, "depth", flipped, e))
    if cancel is not None and cancel.is_set():
        raise Cancelled()
    return out


def _signs(result) -> dict:
    """{limb joint: +1 | -1} of the limbs clearly out of the screen (``DEPTH_MARGIN``)."""
    z = rd.bone_depths(result.joints_3d)
    return {j: (1 if z[rd.BONE_INDEX[j]] > 0 else -1) for j in corrections.LIMB_JOINTS
            if abs(z[rd.BONE_INDEX[j]]) >= rd.DEPTH_MARGIN}


def neighbour_flips(results: list, i: int) -> list:
    """The limbs of drawing ``i`` whose depth sign every neighbour (``i - 1``, ``i + 1``) that
    shows the limb clearly out of the screen has the other way round (at least one does)."""
    mine = _signs(results[i])
    kp = np.asarray(results[i].keypoints, float)
    near = [_signs(results[k]) for k in (i - 1, i + 1) if 0 <= k < len(results)]
    out = []
    for j, sign in mine.items():
        a = SKETCH_BONES[rd.BONE_INDEX[j]][0]
        if kp[KEYPOINT_INDEX[j], 2] <= 0 or kp[KEYPOINT_INDEX[a], 2] <= 0:
            continue
        theirs = [n[j] for n in near if j in n]
        if theirs and all(t != sign for t in theirs):
            out.append(j)
    return out


def flipped_readings(own: Reading, limbs, options=None, close: float | None = DEPTH_CLOSE,
                     have=(), cancel=None) -> list:
    """Readings of ``own``'s drawing with each of ``limbs`` flipped in depth (a re-solve,
    the other limbs held: ``corrections.flip_depth``), kept while the energy is at most
    ``close`` above the drawing's own; ``have``: readings already listed (a limb one of them
    already flips is not flipped again)."""
    result = own.result
    if own.energy is None and limbs:
        own.energy = float(corrections.reading_energy(corrections.resolve(
            result, options, cancel=cancel)))
    mine = _signs(result)
    done = set()
    for r in have:
        theirs = _signs(r.result)
        done |= {j for j in mine if theirs.get(j, mine[j]) != mine[j]}
    out = []
    for j in limbs:
        if j in done:
            continue
        alt = corrections.flip_depth(result, j, options, cancel=cancel)
        e = float(corrections.reading_energy(alt))
        theirs = _signs(alt)
        if theirs.get(j, mine[j]) == mine[j]:
            continue                   # the re-solve went back: not another reading
        if close is None or e <= own.energy + close:
            alt.extras["reading_energy"] = e
            out.append(Reading(alt, "depth", (j,), e))
    return out


def reading_cost(reading: Reading, own: Reading, alternative_cost: float = ALTERNATIVE_COST,
                 facing_weight: float = FACING_WEIGHT) -> float:
    """What keeping ``reading`` instead of the drawing's own reading ``own`` costs (degrees of
    ``pose_distance``): 0 for the own reading; for the mirrored facing ``alternative_cost``
    plus ``facing_weight`` x the log-odds of the network's confidence in the own facing; for
    a depth alternative ``alternative_cost``."""
    if reading is own or reading.kind == "own":
        return 0.0
    if reading.kind == "facing":
        p = ((own.result.extras or {}).get("facing") or {}).get("confidence")
        p = min(max(float(p if p is not None else 0.5), 0.5), 0.999)
        return alternative_cost + facing_weight * float(np.log(p / (1.0 - p)))
    return alternative_cost


def choose(candidates: list, alternative_cost: float = ALTERNATIVE_COST,
           facing_weight: float = FACING_WEIGHT) -> list:
    """Per drawing, the index of the reading to keep (``candidates``: per drawing its
    ``Reading`` list, own first): the chain of readings of least total ``pose_distance``
    between neighbours plus each kept alternative's ``reading_cost`` (Viterbi)."""
    n = len(candidates)
    if n == 0:
        return []
    joints = [[np.asarray(r.result.joints_3d, float) for r in c] for c in candidates]
    unary = [np.array([reading_cost(r, c[0], alternative_cost, facing_weight) for r in c])
             for c in candidates]
    cost = unary[0].copy()
    back = []
    for i in range(1, n):
        pair = np.array([[pose_distance(a, b) for b in joints[i]] for a in joints[i - 1]])
        total = cost[:, None] + pair
        back.append(np.argmin(total, axis=0))
        cost = total.min(axis=0) + unary[i]
    pick = [int(np.argmin(cost))]
    for b in reversed(back):
        pick.append(int(b[pick[-1]]))
    return pick[::-1]


def settle(results: list, options=None, neighbours: bool = True, progress=None,
           cancel=None) -> list:
    """The results of a sequence's drawings (each fitted alone, in order) with the unsure
    readings settled by the neighbours. Returns new result objects for the drawings whose
    reading changed and copies of the given ones otherwise (the same pose); each records
    ``extras.sequence``: {"index", "reading" ("own" | "facing" | "depth"), "readings" (how
    many it had), "flipped" (the depth alternative's limbs)}. ``neighbours=False``: every drawing keeps
    its own reading (the readings are not even computed)."""
    report = progress or (lambda stage, fraction: None)
    if neighbours and len(results) > 1:
        candidates = []
        n = len(results)
        for i, r in enumerate(results):
            report("readings", i / (2 * n))
            candidates.append(readings(r, _options_of(r, options), cancel=cancel))
        for i, r in enumerate(results):
            report("readings", 0.5 + i / (2 * n))
            candidates[i] += flipped_readings(candidates[i][0], neighbour_flips(results, i),
                                              _options_of(r, options), have=candidates[i],
                                              cancel=cancel)
        pick = choose(candidates)
    else:
        candidates = [[Reading(r)] for r in results]
        pick = [0] * len(results)
    out = []
    for i, (c, p) in enumerate(zip(candidates, pick)):
        chosen = c[p]
        res = _copy(chosen.result)
        res.extras["sequence"] = {"index": i, "reading": chosen.kind, "readings": len(c),
                                  "flipped": list(chosen.flipped)}
        out.append(res)
    report("readings", 1.0)
    return out


def _options_of(result, options):
    """The fit options a re-solve of ``result`` takes (the drawing's own keypoint noise)."""
    if options is None:
        return None
    noise = (result.extras or {}).get("keypoint_noise")
    if noise is not None and getattr(options, "keypoint_noise", None) is None:
        return dataclasses.replace(options, keypoint_noise=noise)
    return options


def pose_sequence(images: list, options=None, keypoints=None, neighbours: bool = True,
                  progress=None, cancel=None, networks=None) -> list:
    """Fit each drawing of a sequence alone, then settle the unsure readings (``settle``).
    ``keypoints``: per image None (the sketch networks) or (18, 3) joints (a joints file's,
    in that image's pixels). Returns the results in image order."""
    from .image_io import load_image
    from .pipeline import pose_from_image, pose_from_keypoints
    report = progress or (lambda stage, fraction: None)
    n = len(images)
    keypoints = list(keypoints) if keypoints is not None else [None] * n
    results = []
    share = 0.7 if neighbours and n > 1 else 1.0
    for i, (image, kp) in enumerate(zip(images, keypoints)):
        def step(stage, f, i=i):
            report(f"drawing {i + 1} of {n}: {stage}", share * (i + f) / n)
        if cancel is not None and cancel.is_set():
            raise Cancelled()
        try:
            if kp is None:
                res = pose_from_image(image, options, progress=step, cancel=cancel,
                                      networks=networks)
            else:
                h, w = load_image(image).shape[:2]
                res = pose_from_keypoints(kp, (w, h), options, progress=step, cancel=cancel,
                                          image_path=str(image))
        except InputError as e:
            name = Path(image).name
            raise InputError(f"drawing {i + 1} of {n}: " + (str(e) if name in str(e) else
                                                              f"{name}: {e}")) from None
        results.append(res)
    return settle(results, options, neighbours,
                  progress=lambda s, f: report(s, share + (1 - share) * f), cancel=cancel)


# ----------------------------------------------------------------------------- frames
def key_frames(n: int, frame_start: int = 1, frame_step: int = 4) -> list:
    """The frame of each of ``n`` drawings: ``frame_start + i * frame_step``."""
    if frame_step < 1:
        raise ValueError(f"frame step must be 1 or more, not {frame_step}")
    return [int(frame_start) + i * int(frame_step) for i in range(n)]


def continuous_quaternions(quats) -> np.ndarray:
    """Quaternions (n, 4) with each sign chosen to lie on the previous one's side (q and -q
    are one rotation; interpolating between keys then takes the short way)."""
    q = np.array(quats, float).reshape(-1, 4)
    for i in range(1, len(q)):
        if float(q[i] @ q[i - 1]) < 0:
            q[i] = -q[i]
    return q


def facing_flips(joints_list) -> int:
    """How many times the torso turns by more than 90 degrees between consecutive poses."""
    f = [torso_forward(j) for j in joints_list]
    return int(sum(float(a @ b) < 0 for a, b in zip(f, f[1:])))

