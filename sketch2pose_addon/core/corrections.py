"""The artist's corrections of a fitted pose: re-solves of a result with one choice changed.

Each takes a ``PoseResult`` and returns a new one, fitted again through the pipeline with the
change (the readings they change: ``readings.py``):

* **depth flip** (``flip_depth``): the bone ending at a keypoint turned through the screen
  plane, the rest re-solved warm from the result's pose (``resolve``).
* **facing** (``flip_facing``): the mirrored reading, labels swapped and the pose reflected.
* **alternatives**: the K lowest-energy distinct depth readings, re-solved from flipped starts
  of the most ambiguous (most foreshortened) limbs (``alternatives``).
* **contacts**: a self-contact the network found that the drawing does not show, let go
  (``release_contact``), one it found but was not sure enough of to close, closed
  (``accept_contact``), or a hand put on a body part where the network missed the touch
  (``add_contact``): the result fitted afresh with the changed contacts.
* **swap** ``"arms" | "legs"``: the drawn arms or legs read with the character's left and right
  exchanged, the torso kept (``swap_sides``): where two limbs cross or overlap, as in a side
  view, the network can put the left label on the right limb. The result fitted afresh from
  the relabelled joints; ``fit_then_swap`` runs a fit and then the swap its options ask for.

Above the pipeline: it calls ``pipeline.pose_from_keypoints``; the pipeline never imports it.
"""
from __future__ import annotations

import dataclasses
import math
from itertools import combinations

import numpy as np

from .errors import InputError
from .joint_names import KEYPOINT_INDEX, SKETCH_BONES, SMPLX_INDEX, TOUCH_PARTS, mirror_name
from .options import FitOptions
from .pipeline import get_body, pose_from_keypoints
from .result import ContactRegion, contact_json, suggested_contacts
from .readings import (BONE_INDEX, DEPTH_JOINTS, DEPTH_MARGIN, bone_depths, check_depth,
                       check_pins, check_swap, check_touches, depth_of, facing_of, flip_bone,
                       mirror_depth, mirror_keypoints, mirror_smplx, opposite, swap_keypoints,
                       swapped_name)

AMBIGUOUS_MIN = math.sin(math.radians(15.0))  # limbs at least this far out of the screen
LIMB_JOINTS = ("left_elbow", "left_wrist", "right_elbow", "right_wrist",
               "left_knee", "left_ankle", "right_knee", "right_ankle")
RESOLVE_ITERATIONS = 40     # final-fit iterations of a warm-started re-solve (within 1 s)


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


def contact_heatmap(result) -> np.ndarray | None:
    """A heatmap with the result's contact regions found in the drawing filled (re-solving
    keeps the contacts; the artist's own go as ``touches_of``): the closed ones at 1, the
    suggested ones at their own peak, so a re-solve closes and suggests the same."""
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
    for key in ("figure_confidence", "edited_joints", "released_contacts", "swapped",
                "page_turn_deg"):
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
                              progress=progress, cancel=cancel, image_path=result.image_path,
                              turn=ex.get("page_turn_deg", 0))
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


def fit_then_swap(fit, options: FitOptions, progress=None, cancel=None):
    """``fit(options, progress)`` (a pipeline call: ``pose_from_image`` or
    ``pose_from_keypoints`` bound to its input) and, when ``options.swap`` names limbs,
    ``swap_sides`` on its result, as the panel's Swap Arms / Swap Legs do: the command line's
    and the batch's ``--swap``. The timings add up both fits."""
    if not options.swap:
        return fit(options, progress)
    report = progress or (lambda stage, fraction: None)
    plain = dataclasses.replace(options, swap=())
    first = fit(plain, lambda s, f: report(s, 0.5 * f))
    out = swap_sides(first, options.swap, plain, pins=options.pins,
                     progress=lambda s, f: report(s, 0.5 + 0.5 * f), cancel=cancel)
    out.timings_s = {**first.timings_s, **{k: first.timings_s.get(k, 0.0) + v
                                           for k, v in out.timings_s.items()}}
    return out
