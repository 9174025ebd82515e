"""The pipeline (the paper's stages in order): the drawing's reading and the rough fit (Sec.
4.2), the self-contacts (Sec. 4.3), the final fit (Sec. 5), the hands' push-out, the result.

``pose_from_image`` runs the sketch networks; ``pose_from_keypoints`` starts from given joints.
Both accept ``progress(stage, fraction)`` and a ``cancel`` event (``.is_set()``, checked
between iterations; raises ``errors.Cancelled``). Bad input raises ``errors.InputError``. The
artist's re-solves of a result (``corrections.py``) call this module; it never calls them.
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from . import page_turn, readings
from .body_model import get_body
from .errors import Cancelled, InputError
from .final_fit import final_fit, final_params
from .joint_names import KEYPOINT_NAMES, SKETCH_BONE_INDICES
from .options import QUALITY, WARM_ROUGH_ITERATIONS, FitOptions
from .result import PoseResult, contact_json
from .rough_fit import DirectPose, RoughFit, rough_fit

__all__ = ["FitOptions", "QUALITY", "check_keypoints", "get_body", "pose_from_image",
           "pose_from_keypoints"]

MIN_JOINTS = 6          # fewer drawn joints do not pin down a pose
# Joints the keypoint network is this unsure of are fitted as not drawn (the lifter and the
# prior place them; above it each bone is weighted by its joints' confidence): on held-out
# synthetic drawings only 13-26 % of the joints below 0.15 are within PCK@0.1, against 92 %
# above 0.5 (models/README.md). 0.1 rather than 0.15: a hand the network half sees still
# closes its contact (validation drawings: true contacts kept 67 -> 75 of 118, invented
# 19 -> 21 of 135, bone error 30.4 -> 29.9 deg; held out 101 -> 109 of 176, 51 -> 54 of 329,
# 23.4 -> 23.4 deg). Results keep the detected value.
MIN_CONFIDENCE = 0.1


@functools.lru_cache(maxsize=1)
def get_lifter():
    """The learned 2D->3D lifter, or None when its weights are not installed."""
    try:
        from .prior import load_lifter
        return load_lifter()
    except (ImportError, FileNotFoundError):
        return None


@functools.lru_cache(maxsize=1)
def get_prior():
    try:
        from .prior import load_prior
        return load_prior()
    except (ImportError, FileNotFoundError):
        return None


def check_keypoints(keypoints, name: str = "keypoints") -> np.ndarray:
    """Validate (18, 3) joints (x, y pixels, confidence); raises InputError with the reason.
    Returns the joints as the fit uses them: confidence clipped to [0, 1], and 0 (not drawn)
    below ``MIN_CONFIDENCE``."""
    try:
        kp = np.asarray(keypoints, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name}: joints are not numbers") from None
    if kp.shape != (len(KEYPOINT_NAMES), 3):
        raise InputError(f"{name}: expected {len(KEYPOINT_NAMES)} joints with x, y, confidence, "
                         f"got an array of shape {kp.shape}")
    if not np.all(np.isfinite(kp)):
        bad = [KEYPOINT_NAMES[i] for i in np.nonzero(~np.all(np.isfinite(kp), axis=1))[0]]
        raise InputError(f"{name}: joint coordinates are not finite numbers ({', '.join(bad)})")
    kp = kp.copy()
    kp[:, 2] = np.clip(kp[:, 2], 0.0, 1.0)
    kp[kp[:, 2] < MIN_CONFIDENCE, 2] = 0.0
    n = int((kp[:, 2] > 0).sum())
    if n < MIN_JOINTS:
        raise InputError(f"{name}: only {n} of {len(KEYPOINT_NAMES)} joints are drawn "
                         f"(confidence {MIN_CONFIDENCE} or more); at least {MIN_JOINTS} are needed")
    vis = kp[:, 2] > 0
    if not any(vis[a] and vis[b] for a, b in SKETCH_BONE_INDICES):
        raise InputError(f"{name}: no bone has both of its joints drawn")
    pts = kp[vis, :2]
    if np.linalg.norm(pts.max(0) - pts.min(0)) < 4.0:
        raise InputError(f"{name}: all drawn joints lie within a few pixels of each other")
    return kp


def pose_from_keypoints(keypoints, image_size, options: FitOptions | None = None,
                        contacts_heatmap=None, progress=None, cancel=None,
                        image_path: str = "", timings: dict | None = None,
                        turn: int = 0) -> PoseResult:
    """Fit an SMPL-X pose to 18 drawn joints (pixels + confidence; 0 = not drawn), the joints
    as labelled (``corrections.fit_then_swap`` reads swapped limbs). ``turn``: the figure
    stands upright on the page turned clockwise by this many degrees (a quarter turn's
    multiple, ``keypoints.Detection.turn``): a fresh fit runs there and is turned back
    (``page_turn``); a warm-started re-solve starts from the pose itself and stays on the page.
    """
    options = (options or FitOptions()).check()
    if page_turn.quarter_turns(turn) and options.warm_start is None:
        kp, size = page_turn.turn_points(np.asarray(keypoints, float), image_size, turn)
        result = pose_from_keypoints(
            kp, size, options, contacts_heatmap=page_turn.turn_image(contacts_heatmap, turn),
            progress=progress, cancel=cancel, image_path=image_path, timings=timings)
        return page_turn.turn_back(result, turn, image_size)
    t_start = time.perf_counter()
    kp = check_keypoints(keypoints, Path(image_path).name or "keypoints")
    fit = Fit(options, joints_extent(kp) if image_size is None else image_size, progress, cancel)
    t0 = time.perf_counter()
    reading = read_drawing(fit, kp, np.asarray(keypoints, dtype=float))       # + rough fit
    t_rough = time.perf_counter() - t0
    t0 = time.perf_counter()
    contact_terms = None if fit.reprojection else find_contacts(fit, reading, contacts_heatmap)
    t_contacts = time.perf_counter() - t0
    t0 = time.perf_counter()
    if fit.reprojection:           # Eq. 1 alone: the rough fit is the pose
        go, bp = reading.rough.params["global_orient"], reading.rough.params["body_pose"]
        info = {"rough_e2d": reading.rough.extras.get("e2d")}
    else:
        go, bp, info = fit_and_push_out(fit, reading, contact_terms)
    result = make_result(fit, reading, go, bp, info, contact_terms, image_path)
    timings = dict(timings or {})
    timings.update({"contacts": timings.get("contacts", 0.0) + t_contacts,
                    "fit": t_rough + time.perf_counter() - t0})
    timings["total"] = timings.get("total", 0.0) + time.perf_counter() - t_start
    result.timings_s = timings
    fit.report("done", 1.0)
    return result


def joints_extent(kp: np.ndarray) -> tuple:
    """An image size for joints given without one: just past the farthest drawn joint."""
    vis = kp[:, 2] > 0
    return tuple(int(np.ceil(v)) + 1 for v in kp[vis, :2].max(0))


class Fit:
    """One fit's settings and parts: the options, the body model, the learned lifter and
    prior (when the options use them), the image size, progress and cancel."""

    def __init__(self, options: FitOptions, image_size, progress=None, cancel=None):
        self.options, self.image_size, self.cancel = options, image_size, cancel
        self.body = get_body(options.body_path)
        self.lifter = get_lifter() if options.use_lifter else None
        self.prior = get_prior() if options.use_naturalness else None
        self.report = progress or (lambda stage, fraction: None)
        self.reprojection = options.mode == "reprojection"
        self.pins = options.pins

    def stage(self, name, lo, hi):
        return lambda s, f: self.report(name, lo + (hi - lo) * f)

    def unpinned(self, kp):
        """``kp`` without the joints hanging off pinned rotations (only the artist moves them)."""
        if not self.pins:
            return kp
        kp = kp.copy()
        kp[[KEYPOINT_NAMES.index(n) for n in readings.pinned_keypoints(self.pins)], 2] = 0
        return kp

    def rough(self, kp, start=None, camera=None, iterations=None, fraction=(0.0, 0.6)):
        """The rough fit of ``kp`` (Sec. 4.2): from the lifter's prediction (EFT in paper
        quality), or from ``start`` (a pose module; pinned joints kept) on ``camera``."""
        if self.pins and start is not None and not isinstance(start, readings.PinnedPose):
            start = readings.PinnedPose(*start(), pins=self.pins)
        lifter = None if start is not None else self.lifter
        return rough_fit(kp, self.body, self.image_size, lifter=lifter, prior=self.prior,
                         iterations=(self.options.iterations()[0] if iterations is None
                                     else iterations),
                         progress=self.stage("rough fit", *fraction), cancel=self.cancel,
                         compute_vertices=False, eft=self.options.eft and lifter is not None,
                         start=start, camera=camera)


@dataclass
class Reading:
    """The reading of the drawing the fit goes on with: its rough fit, its keypoints (the
    drawn joints, their labels swapped for the mirrored reading), the joints as detected
    (labelled the same way), the facing extras, and whether the final fit starts from the rough
    fit's pose (a re-solve, or the mirrored reading started from the reflected rough fit)."""
    rough: RoughFit
    keypoints: np.ndarray
    detected: np.ndarray
    facing: dict
    warm: bool


def read_drawing(fit: Fit, kp, detected) -> Reading:
    """The rough fit of the reading the options ask for: a re-solve's warm start, the joints'
    own labels, or the mirrored reading for an asked-for facing (``choose_reading``)."""
    warm = fit.options.warm_start
    if warm is not None:
        start = readings.PinnedPose(warm["global_orient"], warm["body_pose"], fit.pins)
        rough = fit.rough(fit.unpinned(kp), start=start, camera=warm.get("camera"))
        facing = {"value": readings.facing_of(rough.joints_viewer)[0], "confidence": None,
                  "source": "start"}
        return Reading(rough, kp, detected, facing, True)
    rough, kp_fit, facing, warm_reading = choose_reading(fit, kp)
    if kp_fit is not kp:                       # the mirrored reading: labels swapped
        detected = readings.mirror_keypoints(detected)
    return Reading(rough, kp_fit, detected, facing, warm_reading)


def find_contacts(fit: Fit, reading: Reading, heatmap):
    """The contact terms for the final fit (Sec. 4.3), or None (switched off, or neither a
    heatmap nor the artist's touches). The rough fit's mesh maps the drawn contact regions
    onto the body."""
    options, rough = fit.options, reading.rough
    if not (options.touches or (options.use_contacts and heatmap is not None)):
        return None
    from .contacts import build_contact_terms
    fit.report("contacts", 0.6)
    with torch.no_grad():
        v, _ = fit.body.forward(rough.params["global_orient"], rough.params["body_pose"],
                                transl=rough.params["transl"])
    rough.vertices = v[0].numpy()
    hm = np.asarray(heatmap, np.float32) if options.use_contacts and heatmap is not None \
        else None
    return build_contact_terms(hm, reading.keypoints, fit.body, rough, touches=options.touches,
                               image_size=fit.image_size, sure=float(options.contact_sure))


def fit_and_push_out(fit: Fit, reading: Reading, contact_terms):
    """The final fit (Eq. 4) and, where no contact is closed, so that nothing keeps a hand out
    of the body, and a hand ends inside it, the same fit again from the same rough fit with the
    hands' push-out (22 % of the validation fits; held out, kept contacts deeper than 2 cm 14
    of 54 -> 3 of 53, bone error +0.03 deg, false contacts as before: models/README.md).
    Returns (global_orient, body_pose, the energies)."""
    options, rough = fit.options, reading.rough
    closes = contact_terms is not None and not contact_terms.empty
    push = (options.use_contacts or bool(options.touches)) and not closes
    if push:                 # the fit may run again from the same rough fit
        rough_pose_model = copy.deepcopy(rough.pose_model)
    run = functools.partial(final_fit, reading.keypoints, fit.body, rough, options,
                            lifter=fit.lifter is not None, warm_reading=reading.warm,
                            prior=fit.prior, contacts=contact_terms, cancel=fit.cancel)
    go, bp, info = run(progress=fit.stage("final fit", 0.65, 0.95))
    if push:
        from .self_contact import HandPushOut
        push_out = HandPushOut.for_body(fit.body)
        with torch.no_grad():
            v, _ = fit.body.contact_forward(go, bp, transl=rough.params["transl"])
        if push_out.hands_inside(v[0]):
            rough.pose_model = rough_pose_model
            go, bp, info = run(push_out=push_out,
                               progress=fit.stage("hands out of the body", 0.95, 1.0))
    return go, bp, {"rough_e2d": rough.extras.get("e2d"), **info}


def make_result(fit: Fit, reading: Reading, go, bp, info: dict, contact_terms,
                image_path) -> PoseResult:
    """The PoseResult: the pose on the camera re-fitted to the drawn joints, and what the fit
    read and chose (extras)."""
    options, kp, detected = fit.options, reading.keypoints, reading.detected
    params, scale, center = final_params(fit.body, go, bp, kp, reading.rough)
    with torch.no_grad():
        _, joints = fit.body.forward(params["global_orient"], params["body_pose"],
                                     transl=params["transl"], return_verts=False)
    smplx = {k: v.detach().numpy().reshape(-1).astype(np.float32) for k, v in params.items()}
    extras = {"mode": options.mode, "quality": options.quality,
              "keypoint_noise": options.keypoint_noise,
              "foreshortening": (options.foreshortening if fit.lifter is not None else "paper")
              if not fit.reprojection else None,
              "camera": {"metres_per_pixel": float(scale),
                         "origin_px": [float(center[0]), float(center[1])]},
              "naturalness": ("lifter (EFT)" if options.eft else "lifter start + pose prior")
              if fit.lifter is not None else ("pose prior" if fit.prior is not None
                                              else "angle prior"),
              "energies": {k: v for k, v in info.items() if v is not None}}
    extras["joints_not_fitted"] = [n for n, c0, c in zip(KEYPOINT_NAMES, detected[:, 2], kp[:, 2])
                                   if c0 > 0 and c == 0]
    extras["depth"] = dict(options.depth)
    extras["facing"] = dict(reading.facing, value=readings.facing_of(joints[0].numpy())[0])
    if fit.pins:
        extras["pinned"] = sorted(fit.pins)
    extras.update(contact_extras(contact_terms))
    out_kp = kp.copy()
    out_kp[:, 2] = np.clip(detected[:, 2], 0.0, 1.0)
    return PoseResult(image_path=str(image_path),
                      image_size=tuple(int(v) for v in fit.image_size), keypoints=out_kp,
                      smplx=smplx, joints_3d=joints[0].numpy().astype(float),
                      contacts=list(contact_terms.regions) if contact_terms is not None else [],
                      timings_s={}, extras=extras)


def contact_extras(contact_terms) -> dict:
    """The result's ``contacts_suggested`` (found, but not sure enough to be closed: the artist
    closes one in one click) and ``contacts_detected``: every region the contact heatmap gave,
    with the heatmap's peak in it: kept (with the gap the rough fit left between its parts,
    before the contact terms closed it), suggested (under ``FitOptions.contact_sure``: not
    closed) or dropped (with the reason)."""
    if contact_terms is None:
        return {}
    out = {}
    if contact_terms.suggested:
        out["contacts_suggested"] = [contact_json(r) for r in contact_terms.suggested]
    if contact_terms.regions or contact_terms.dropped or contact_terms.suggested:
        out["contacts_detected"] = (
            [{"bones": list(r.bones), "kept": True, "rough_gap_m": round(g, 4),
              "confidence": r.confidence}
             for r, g in zip(contact_terms.regions, contact_terms.rough_gaps)]
            + [{"bones": list(r.bones), "kept": False, "suggested": True,
                "confidence": r.confidence} for r in contact_terms.suggested]
            + [{"bones": list(r.bones), "kept": False, "reason": why, "confidence": r.confidence}
               for r, why in contact_terms.dropped])
    return out


def choose_reading(fit: Fit, kp):
    """The rough fit of the reading ``options.facing`` asks for.

    Returns (rough fit, keypoints of that reading, facing extras, warm): the joints' own
    labels, or the mirrored reading (labels swapped) for an asked-for facing: fitted afresh,
    or, when that still faces the other way, started from the reflected rough fit (warm =
    True)."""
    rough_kp = fit.unpinned(kp)
    rough = fit.rough(rough_kp)
    value = readings.facing_of(rough.joints_viewer)[0]
    wanted, p = fit.options.facing, fit.options.facing_prob
    if wanted is None or (wanted == "auto" and p is None):
        # no network facing (a joints file): the joints' own labels name the sides, so their
        # reading is kept. Fitting the mirrored reading as well and keeping the lower energy
        # (Eq. 4) overturned right labels: from the true joints of the validation clips'
        # drawings it turned 11 of 99 mesh figures and 22 of 155 primitive ones the wrong way
        # (bone error 17.9 -> 13.0 and 23.8 -> 16.2 deg without it; models/README.md, "A
        # joints file: its own labels decide the facing")
        return rough, kp, {"value": value, "confidence": None, "source": "labels"}, False
    confidence, source = 1.0, "user"
    if wanted == "auto":
        wanted, confidence, source = ("toward" if p >= 0.5 else "away"), max(p, 1 - p), "network"
    extras = {"value": wanted, "confidence": confidence, "source": source}
    if source == "network":
        extras["unsure"] = bool(confidence < readings.FACING_UNSURE)
    if value == wanted:
        return rough, kp, extras, False
    # the swapped labels fitted as any joints are (a result file of this reading fits
    # again the same way); if that still faces the other way, the reflected rough fit
    kp_m = readings.mirror_keypoints(kp)
    rough_m = fit.rough(fit.unpinned(readings.mirror_keypoints(rough_kp)), fraction=(0.3, 0.6))
    if readings.facing_of(rough_m.joints_viewer)[0] == wanted:
        return rough_m, kp_m, extras, False
    go, bp = readings.mirror_pose(rough.params["global_orient"], rough.params["body_pose"])
    start = DirectPose(torch.tensor(go[None], dtype=torch.float32),
                       torch.tensor(bp[None], dtype=torch.float32))
    txy = rough.params["transl"][0, :2].numpy()
    rough_m = fit.rough(fit.unpinned(kp_m), start=start, camera=(rough.scale, txy),
                        iterations=WARM_ROUGH_ITERATIONS, fraction=(0.5, 0.6))
    return rough_m, kp_m, extras, True


def pose_from_image(image_path, options: FitOptions | None = None, progress=None,
                    cancel=None, networks=None) -> PoseResult:
    """Detect the joints and self-contacts of the drawn figure, then fit the pose.
    ``networks``: a ``keypoints.SketchNetworks`` other than the installed model's. A page of
    several drawings that is not one figure is refused with a message that says how to pose
    each of them (``figures``); one that is gets ``extras["figures_on_page"]``."""
    from . import figures
    from .image_io import load_image
    from .keypoints import SketchNetworks, require_figure
    options = (options or FitOptions()).check()
    t_start = time.perf_counter()
    report = progress or (lambda stage, fraction: None)
    report("load", 0.0)
    image = load_image(image_path)
    t_load = time.perf_counter() - t_start
    if cancel is not None and cancel.is_set():
        raise Cancelled()
    report("keypoints", 0.02)
    t0 = time.perf_counter()
    nets = networks or SketchNetworks.shared()
    det = nets.detect(image)
    name = Path(image_path).name
    if not det.is_figure:
        n, drawings = figures.count_figures(image, nets)
        if n >= 1:
            raise InputError(figures.several_figures_message(name, n, drawings))
        require_figure(det, name)
    on_page = figures.count_figures(image, nets, min_size=figures.FIGURE_SIZED)[0]
    t_kp = time.perf_counter() - t0
    h, w = image.shape[:2]
    result = pose_from_detection(det, (w, h), options, image_path=str(image_path),
                                 progress=progress, cancel=cancel,
                                 timings={"load": t_load, "keypoints": t_kp})
    result.timings_s["total"] = time.perf_counter() - t_start
    if on_page >= 2:
        result.extras["figures_on_page"] = on_page
    return result


def pose_from_detection(det, image_size, options: FitOptions | None = None, image_path="",
                        progress=None, cancel=None, timings: dict | None = None) -> PoseResult:
    """Fit the pose to a ``keypoints.Detection`` of one figure (its joints, contact heatmap and
    facing) in an image of ``image_size`` (w, h)."""
    options = (options or FitOptions()).check()
    report = progress or (lambda stage, fraction: None)
    heatmap = det.contact_heatmap if options.use_contacts else None
    if getattr(det, "facing", None) is not None and options.facing_prob is None:
        options = dataclasses.replace(options, facing_prob=float(det.facing))
    result = pose_from_keypoints(
        det.keypoints, tuple(image_size), options, contacts_heatmap=heatmap,
        progress=lambda s, f: report(s, 0.1 + 0.9 * f), cancel=cancel,
        image_path=str(image_path), timings=timings, turn=getattr(det, "turn", 0))
    result.extras["figure_confidence"] = float(det.figure_confidence)
    return result
