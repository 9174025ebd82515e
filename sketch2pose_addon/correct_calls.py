"""The pose corrections' core calls, for ``operators.PoseJob`` (no bpy: they run in the worker
process, or in Blender's own Python for the bpy module).

Each takes plain values (the shown result as its JSON text, the fit options as a dict of
``FitOptions`` fields, the pinned rotations) and returns
``worker.pose_payload`` of the corrected result, with a ``message`` for the panel and, for
``next_solution``, the cycle of readings as result-JSON texts (``texts``).
"""
from __future__ import annotations

import time

import numpy as np

from . import worker
from .core import corrections, readings
from .core.joint_names import SKETCH_BONES, TOUCH_PARTS, mirror_name
from .core.result import result_from_text, result_to_text, suggested_contacts

TOWARD = {"toward": "toward the viewer", "away": "away from the viewer"}
PARTS = {"elbow": "upper arm", "wrist": "forearm", "knee": "thigh", "ankle": "shin",
         "toe": "foot", "shoulder": "shoulder", "hip": "hip"}


def bone_label(joint: str) -> str:
    """A sketch bone by the keypoint it ends at, in words: left_wrist -> "left forearm"."""
    if joint in ("neck", "spine", "head"):
        return {"neck": "torso", "spine": "lower torso", "head": "head"}[joint]
    side, part = joint.split("_", 1)
    return f"{side} {PARTS.get(part, part)}"


def _payload(result, options, message, t0, pinned=None, **more) -> dict:
    out = worker.pose_payload(result, options.body_path)
    out.update(message=f"{message} ({time.perf_counter() - t0:.2f} s)", pinned=pinned, **more)
    return out


def flip_depth(text, joint, options, pins=None, progress=None, cancel=None) -> dict:
    t0 = time.perf_counter()
    options = worker.fit_options(options or {})
    out = corrections.flip_depth(result_from_text(text), joint, options, pins=pins,
                                 progress=progress, cancel=cancel)
    value = readings.depth_of(out.joints_3d, joint)
    return _payload(out, options, f"Flipped the {bone_label(joint)}: now {TOWARD[value]}", t0)


def flip_facing(text, options, pins=None, progress=None, cancel=None) -> dict:
    t0 = time.perf_counter()
    options = worker.fit_options(options or {})
    out = corrections.flip_facing(result_from_text(text), options, pins=pins,
                                  progress=progress, cancel=cancel)
    # the pins follow the mirrored labels: a pinned left elbow is the right one now
    pinned = sorted(mirror_name(n) for n in pins or ())
    return _payload(out, options, f"Facing {TOWARD[out.extras['facing']['value']]}", t0,
                    pinned=pinned)


def swap_sides(text, limbs, options, pins=None, progress=None, cancel=None) -> dict:
    """Fit again with the drawn ``limbs`` ("arms" | "legs") read with left and right
    exchanged (``corrections.swap_sides``); pressed again, they go back."""
    t0 = time.perf_counter()
    options = worker.fit_options(options or {})
    out = corrections.swap_sides(result_from_text(text), limbs, options, pins=pins,
                                 progress=progress, cancel=cancel)
    state = "swapped" if limbs in out.extras["swapped"] else "as first read"
    return _payload(out, options, f"{limbs.title()}: left and right {state}", t0)


def refit(text, keypoints, options, pins=None, edited=(), progress=None,
          cancel=None) -> dict:
    """Re-solve from the artist's joints (``keypoints`` (18, 3)), warm-started: the 2D joints
    re-fitted first, then the final fit; the depth of the bones away from the edited joints
    is held."""
    t0 = time.perf_counter()
    options = worker.fit_options(options or {})
    result = result_from_text(text)
    edited = set(edited)
    keep = corrections.held_depths(result, except_joints=tuple(edited) + tuple(
        b for a, b in SKETCH_BONES if a in edited))
    out = corrections.resolve(result, options, keypoints=np.asarray(keypoints, float),
                              pins=pins, keep=keep, rough_iterations=None,
                              progress=progress, cancel=cancel)
    if edited:
        out.extras["edited_joints"] = sorted(edited)
    return _payload(out, options, "Refitted" + (" (edited: " + ", ".join(
        n.replace("_", " ") for n in sorted(edited)) + ")" if edited else ""), t0)


def release_contact(text, index, options, pins=None, progress=None, cancel=None) -> dict:
    """Fit again without the result's contact ``index`` (``corrections.release_contact``)."""
    t0 = time.perf_counter()
    options = worker.fit_options(options or {})
    result = result_from_text(text)
    out = corrections.release_contact(result, int(index), options, pins=pins,
                                      progress=progress, cancel=cancel)
    gone = out.extras["released_contacts"][-1]
    what = "-".join(gone["regions"] or gone["bones"][:2])
    return _payload(out, options, f"Released the contact {what}", t0)


def accept_contact(text, index, options, pins=None, progress=None, cancel=None) -> dict:
    """Fit again with the result's suggested contact ``index`` closed
    (``corrections.accept_contact``)."""
    t0 = time.perf_counter()
    options = worker.fit_options(options or {})
    result = result_from_text(text)
    out = corrections.accept_contact(result, int(index), options, pins=pins,
                                     progress=progress, cancel=cancel)
    # the closed contact keeps the heatmap peak it was suggested with
    peak = suggested_contacts(result)[int(index)].confidence
    c = next((c for c in out.contacts if not c.touch and c.confidence == peak), None)
    what = "-".join(c.regions or c.bones[:2]) if c is not None else "contact"
    gap = f": {100 * c.gap_m:.1f} cm apart" if c is not None and c.gap_m is not None else ""
    return _payload(out, options, f"Closed the contact {what}{gap}", t0)


def add_contact(text, hand, part, options, pins=None, progress=None, cancel=None) -> dict:
    """Fit again with ``hand`` on the body part ``part`` (``corrections.add_contact``)."""
    t0 = time.perf_counter()
    options = worker.fit_options(options or {})
    out = corrections.add_contact(result_from_text(text), hand, part, options, pins=pins,
                                  progress=progress, cancel=cancel)
    c = next(c for c in out.contacts if c.touch == [hand, part])
    gap = f"{100 * c.gap_m:.1f} cm apart" if c.gap_m is not None else "joined"
    return _payload(out, options, f"Put the {hand} hand on the {TOUCH_PARTS[part].lower()}: "
                    f"{gap}", t0)


def next_solution(text, texts, options, pins=None, progress=None, cancel=None) -> dict:
    """The reading after ``text`` in the cycle ``texts`` (result-JSON texts); an empty or
    stale cycle is computed afresh (``corrections.alternatives``), ``text`` first."""
    t0 = time.perf_counter()
    options = worker.fit_options(options or {})
    texts = list(texts or ())
    if text not in texts:
        result = result_from_text(text)
        alts = corrections.alternatives(result, options, pins=pins, cancel=cancel)
        texts = [text if r is result else result_to_text(r) for r in alts]
        if text not in texts:
            texts.insert(0, text)
    i = (texts.index(text) + 1) % len(texts)
    out = result_from_text(texts[i])
    message = (f"Solution {i + 1} of {len(texts)}" if len(texts) > 1 else
               "No other depth reading: every limb lies near the screen")
    return _payload(out, options, message, t0, texts=texts, text=texts[i])
