"""The worker-side calls of the panel's jobs: plain values in, plain values out, no bpy.

Each call runs where the job's core runs (the worker process, ``worker.py``; or a thread of
Blender's own Python) as ``function(**kwargs, progress=..., cancel=...)``; the job engine
(``jobs.py``) is handed the function itself. ``run_pose`` is the main job (Pose from Sketch);
the corrections (``flip_depth`` ... ``next_solution``) re-solve the shown result, given as its
JSON text with the fit options (a dict of ``FitOptions`` fields) and the pinned rotations.
Every call returns ``pose_payload``: the result and the rest body of its shape, and for a
correction a ``message`` for the panel (``next_solution`` also the cycle of readings as
result-JSON texts, ``texts``).

Blender imports this module (the operators name its functions), so at its top it imports only
the standard library, numpy and the light parts of the core; torch, OpenCV and the fit are
imported inside the calls.
"""
from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

from .core.joint_names import SKETCH_BONES, TOUCH_PARTS, mirror_name
from .core.result import result_from_text, result_to_text, suggested_contacts


# ---------------------------------------------------------------------------------- request
@dataclasses.dataclass
class PoseRequest:
    """What a pose job needs, as plain values read from the panel on Blender's main thread.

    The image is ``image_path`` or, for a Blender image with no file of its own (packed,
    edited, generated), ``image_pixels`` (H, W, C float RGBA, top row first). ``options`` is a
    dict of ``FitOptions`` fields (or a FitOptions). The image and the joints file
    are read in the job (``run_pose``); ``image_size`` and ``keypoints`` are filled there.
    """
    image_path: str
    options: object
    body_path: str | None
    keypoints_path: str | None = None
    image_name: str | None = None      # the Blender image used as the sketch, if any
    image_pixels: np.ndarray | None = None
    threads: int = 0                   # torch threads for the run (0 = leave as it is)
    image_size: tuple | None = None
    keypoints: np.ndarray | None = None
    figures: str = "one"               # "all": every human figure of a sheet (core.figures)

    def parts(self) -> dict:
        """Which parts of the core the run uses (for the in-process warm-up)."""
        opts = self.options if isinstance(self.options, dict) else dataclasses.asdict(
            self.options)
        networks = not self.keypoints_path and self.keypoints is None
        return {"networks": networks,
                "contacts": networks and bool(opts.get("use_contacts", True))
                and opts.get("mode", "sketch2pose") == "sketch2pose"}


def fit_options(options):
    """A ``FitOptions`` from a request's options (a dict, or one already); raises
    InputError naming a key that is no option."""
    from .core.errors import InputError
    from .core.options import FitOptions
    if isinstance(options, FitOptions):
        return options
    names = {f.name for f in dataclasses.fields(FitOptions)}
    unknown = sorted(set(dict(options)) - names)
    if unknown:
        raise InputError(f"unknown fit option(s) {', '.join(map(repr, unknown))} (the options "
                         f"are the fields of core.options.FitOptions)")
    return FitOptions(**dict(options))


def _pixels_to_file(pixels: np.ndarray) -> str:
    """A temporary PNG of a Blender image's pixels (float RGBA, top row first)."""
    import tempfile

    import cv2
    px = np.asarray(pixels, np.float32)
    img = np.clip(px * 255 + 0.5, 0, 255).astype(np.uint8)
    if img.shape[2] >= 3:
        img[..., :3] = img[..., 2::-1][..., :3]            # RGB(A) -> BGR(A)
    fd, tmp = tempfile.mkstemp(prefix="sketch2pose_", suffix=".png")
    os.close(fd)
    cv2.imwrite(tmp, img)
    return tmp


# ---------------------------------------------------------------------------------- rest body
class RestBody:
    """What the scene needs of a body, as plain numpy (made in the job, used by ``scene``).

    ``vertices`` (V,3) and ``joints`` (55,3) are the rest (zero-pose) shape in the body frame,
    ``faces`` (F,3), ``lbs_weights`` (V,55), ``key`` names the body and shape, ``body_key``
    the body alone (its topology and skinning weights do not depend on the shape).
    """

    def __init__(self, vertices, faces, joints, lbs_weights, key, body_key=None):
        self.vertices = np.asarray(vertices, np.float64)
        self.faces = np.asarray(faces, np.int64)
        self.joints = np.asarray(joints, np.float64)
        self.lbs_weights = np.asarray(lbs_weights, np.float32)
        self.key = key
        self.body_key = body_key or key.split(":")[0]

    @classmethod
    def from_body(cls, body, betas=None, key="free"):
        """Rest geometry of a ``core.body_model.BodyModel`` for ``betas`` (None = mean)."""
        import torch
        with torch.no_grad():
            if betas is not None and getattr(body, "shapedirs", None) is not None:
                v, j = body.shaped(torch.as_tensor(np.asarray(betas, np.float32))[None], 1)
                v, j = v[0], j[0]
            else:
                v, j = body.v_template, body.joints_rest
        body_key = key
        if betas is not None and np.any(np.asarray(betas) != 0):
            key = key + ":" + ",".join(f"{b:.4f}" for b in np.asarray(betas).ravel())
        return cls(v.numpy(), body.faces.numpy(), j.numpy(), body.lbs_weights.numpy(), key,
                   body_key)


_REST_CACHE = {}            # (body, rounded betas) -> RestBody


def rest_body(body_path, betas) -> RestBody:
    """The rest geometry for the scene (cached per body and shape)."""
    from .core import pipeline
    key = (body_path or "free", tuple(np.round(np.asarray(betas, float).ravel(), 5))
           if betas is not None else ())
    if key not in _REST_CACHE:
        body = pipeline.get_body(body_path)        # the fit's own (cached) body
        _REST_CACHE[key] = RestBody.from_body(body, betas, key=body_path or "free")
    return _REST_CACHE[key]


def pose_payload(result, body_path) -> dict:
    """What the scene update takes: the result and the rest body of its shape. A call whose
    result goes into the scene like a pose (a re-fit, another reading) returns this."""
    return {"result": result, "rest": rest_body(body_path, result.smplx.get("betas"))}


# ---------------------------------------------------------------------------------- the pose
def run_pose(request: PoseRequest, progress=None, cancel=None) -> dict:
    """The panel's pose job: read the sketch (and the joints file), fit, and the rest body.

    Raises InputError for bad input and Cancelled when ``cancel`` is set."""
    from .core import image_io, pipeline
    from .core.errors import Cancelled
    report = progress or (lambda stage, fraction: None)
    report("load", 0.0)
    path = request.image_path
    if request.image_pixels is not None:
        path = _pixels_to_file(request.image_pixels)
    img = image_io.load_image(path)           # refuses missing/corrupt/empty/huge images
    request.image_size = (img.shape[1], img.shape[0])
    if request.keypoints_path:
        from .core.joints_file import joints_for_image     # the CLI's and batch's reader
        request.keypoints = joints_for_image(request.keypoints_path, request.image_size)
    if request.keypoints_path and isinstance(request.options, dict):
        # the panel's request: a result file as the joints file fits again with the depth and
        # facing choices it recorded, as on the command line (batch applies them itself)
        from types import SimpleNamespace

        from .cli import with_file_choices
        options = with_file_choices(fit_options(request.options), request.keypoints_path,
                                    SimpleNamespace(facing=None))
    else:
        options = fit_options(request.options)
    if request.threads > 0:
        import torch
        torch.set_num_threads(request.threads)
    from .core.corrections import fit_then_swap
    if request.keypoints is not None:
        result = fit_then_swap(lambda o, p: pipeline.pose_from_keypoints(
            request.keypoints, request.image_size, options=o, progress=p, cancel=cancel,
            image_path=path), options, report, cancel)
    elif request.figures == "all":
        return sheet_payload(path, img, options, report, cancel)
    else:
        result = fit_then_swap(lambda o, p: pipeline.pose_from_image(
            path, options=o, progress=p, cancel=cancel), options, report, cancel)
    if cancel is not None and cancel.is_set():
        raise Cancelled()
    report("scene", 0.99)
    return pose_payload(result, options.body_path)


def sheet_payload(path, img, options, progress=None, cancel=None) -> dict:
    """Every human figure of a sheet posed (``sheet.pose_figures``): ``pose_payload`` of the
    first, plus ``others`` (the rest, reading order, each with its rest body) and ``skipped``
    (one line per drawing that is not a human figure)."""
    from .core.errors import Cancelled
    from .core.sheet import pose_figures
    sheet = pose_figures(path, options, progress=progress, cancel=cancel, image=img)
    if cancel is not None and cancel.is_set():
        raise Cancelled()
    out = pose_payload(sheet.results[0], options.body_path)
    name = os.path.basename(str(path))
    out["others"] = [pose_payload(r, options.body_path) for r in sheet.results[1:]]
    out["skipped"] = [s.message(name) for s in sheet.skipped]
    return out


# ---------------------------------------------------------------------------------- corrections
TOWARD = {"toward": "toward the viewer", "away": "away from the viewer"}
PARTS = {"elbow": "upper arm", "wrist": "forearm", "knee": "thigh", "ankle": "shin",
         "toe": "foot", "shoulder": "shoulder", "hip": "hip"}


def bone_label(joint: str) -> str:
    """A sketch bone by the keypoint it ends at, in words: left_wrist -> "left forearm"."""
    if joint in ("neck", "spine", "head"):
        return {"neck": "torso", "spine": "lower torso", "head": "head"}[joint]
    side, part = joint.split("_", 1)
    return f"{side} {PARTS.get(part, part)}"


def _corrections():
    """``core.corrections`` (torch: imported where the call runs)."""
    from .core import corrections
    return corrections


def _re_solve(solve, text, options, pins, progress, cancel, *args):
    """``solve(result, *args, options, pins=, progress=, cancel=)`` on the shown result
    ``text``: (the corrected result, the fit options, the start time)."""
    t0 = time.perf_counter()
    options = fit_options(options or {})
    out = solve(result_from_text(text), *args, options, pins=pins, progress=progress,
                cancel=cancel)
    return out, options, t0


def _payload(result, options, message, t0, pinned=None, **more) -> dict:
    out = pose_payload(result, options.body_path)
    out.update(message=f"{message} ({time.perf_counter() - t0:.2f} s)", pinned=pinned, **more)
    return out


def flip_depth(text, joint, options, pins=None, progress=None, cancel=None) -> dict:
    from .core.readings import depth_of
    out, options, t0 = _re_solve(_corrections().flip_depth, text, options, pins, progress,
                                 cancel, joint)
    value = depth_of(out.joints_3d, joint)
    return _payload(out, options, f"Flipped the {bone_label(joint)}: now {TOWARD[value]}", t0)


def flip_facing(text, options, pins=None, progress=None, cancel=None) -> dict:
    out, options, t0 = _re_solve(_corrections().flip_facing, text, options, pins, progress,
                                 cancel)
    # the pins follow the mirrored labels: a pinned left elbow is the right one now
    pinned = sorted(mirror_name(n) for n in pins or ())
    return _payload(out, options, f"Facing {TOWARD[out.extras['facing']['value']]}", t0,
                    pinned=pinned)


def swap_sides(text, limbs, options, pins=None, progress=None, cancel=None) -> dict:
    """Fit again with the drawn ``limbs`` ("arms" | "legs") read with left and right
    exchanged (``corrections.swap_sides``); pressed again, they go back."""
    out, options, t0 = _re_solve(_corrections().swap_sides, text, options, pins, progress,
                                 cancel, limbs)
    state = "swapped" if limbs in out.extras["swapped"] else "as first read"
    return _payload(out, options, f"{limbs.title()}: left and right {state}", t0)


def refit(text, keypoints, options, pins=None, edited=(), progress=None,
          cancel=None) -> dict:
    """Re-solve from the artist's joints (``keypoints`` (18, 3)), warm-started: the 2D joints
    re-fitted first, then the final fit; the depth of the bones away from the edited joints
    is held."""
    corrections = _corrections()
    t0 = time.perf_counter()
    options = fit_options(options or {})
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
    out, options, t0 = _re_solve(_corrections().release_contact, text, options, pins,
                                 progress, cancel, int(index))
    gone = out.extras["released_contacts"][-1]
    what = "-".join(gone["regions"] or gone["bones"][:2])
    return _payload(out, options, f"Released the contact {what}", t0)


def accept_contact(text, index, options, pins=None, progress=None, cancel=None) -> dict:
    """Fit again with the result's suggested contact ``index`` closed
    (``corrections.accept_contact``)."""
    t0 = time.perf_counter()
    options = fit_options(options or {})
    result = result_from_text(text)
    out = _corrections().accept_contact(result, int(index), options, pins=pins,
                                        progress=progress, cancel=cancel)
    # the closed contact keeps the heatmap peak it was suggested with
    peak = suggested_contacts(result)[int(index)].confidence
    c = next((c for c in out.contacts if not c.touch and c.confidence == peak), None)
    what = "-".join(c.regions or c.bones[:2]) if c is not None else "contact"
    gap = f": {100 * c.gap_m:.1f} cm apart" if c is not None and c.gap_m is not None else ""
    return _payload(out, options, f"Closed the contact {what}{gap}", t0)


def add_contact(text, hand, part, options, pins=None, progress=None, cancel=None) -> dict:
    """Fit again with ``hand`` on the body part ``part`` (``corrections.add_contact``)."""
    out, options, t0 = _re_solve(_corrections().add_contact, text, options, pins, progress,
                                 cancel, hand, part)
    c = next(c for c in out.contacts if c.touch == [hand, part])
    gap = f"{100 * c.gap_m:.1f} cm apart" if c.gap_m is not None else "joined"
    return _payload(out, options, f"Put the {hand} hand on the {TOUCH_PARTS[part].lower()}: "
                    f"{gap}", t0)


def next_solution(text, texts, options, pins=None, progress=None, cancel=None) -> dict:
    """The reading after ``text`` in the cycle ``texts`` (result-JSON texts); an empty or
    stale cycle is computed afresh (``corrections.alternatives``), ``text`` first."""
    t0 = time.perf_counter()
    options = fit_options(options or {})
    texts = list(texts or ())
    if text not in texts:
        result = result_from_text(text)
        alts = _corrections().alternatives(result, options, pins=pins, cancel=cancel)
        texts = [text if r is result else result_to_text(r) for r in alts]
        if text not in texts:
            texts.insert(0, text)
    i = (texts.index(text) + 1) % len(texts)
    out = result_from_text(texts[i])
    message = (f"Solution {i + 1} of {len(texts)}" if len(texts) > 1 else
               "No other depth reading: every limb lies near the screen")
    return _payload(out, options, message, t0, texts=texts, text=texts[i])
