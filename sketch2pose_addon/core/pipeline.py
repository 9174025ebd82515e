"""The pipeline: image -> keypoints (+ self-contacts) -> rough fit -> final fit -> PoseResult.

``pose_from_image`` runs the sketch networks; ``pose_from_keypoints`` starts from given joints.
Both accept ``progress(stage, fraction)`` and a ``cancel`` event (``.is_set()``, checked
between iterations; raises ``errors.Cancelled``). Bad input raises ``errors.InputError``.
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from . import corrections
from .errors import Cancelled, InputError
from .final_fit import DETECTION_NOISE, FinalTerms, noise_terms, final_fit, final_params
from .joint_names import KEYPOINT_NAMES, KEYPOINT_SMPLX_INDICES, SKETCH_BONE_INDICES
from .result import PoseResult, contact_json
from .rough_fit import rough_fit

MIN_JOINTS = 6          # fewer drawn joints do not pin down a pose
# Joints the keypoint network is this unsure of are fitted as not drawn (the lifter and the
# prior place them; above it each bone is weighted by its joints' confidence): on held-out
# synthetic drawings only 13-26 % of the joints below 0.15 are within PCK@0.1, against 92 %
# above 0.5 (models/README.md). 0.1 rather than 0.15: a hand the network half sees still
# closes its contact (validation drawings: true contacts kept 67 -> 75 of 118, invented
# 19 -> 21 of 135, bone error 30.4 -> 29.9 deg; held out 101 -> 109 of 176, 51 -> 54 of 329,
# 23.4 -> 23.4 deg). Results keep the detected value.
MIN_CONFIDENCE = 0.1
WARM_ROUGH_ITERATIONS = 40   # re-fitting edited joints from the current pose
REPROJECTION_ITERATIONS = 210

# Per quality level. "paper": the paper's way — EFT (the lifter's weights optimised, 150 rough
# + 60 final iterations), the full mesh skinned for the contact terms. "fast": the lifter's
# prediction starts a direct pose optimisation under the learned prior (90 rough + 60 final
# iterations: on 60 validation drawings 90 rough iterations end within 0.02 deg of 150 from
# the exact joints and 0.1 deg end to end, 0.55 s sooner; 60 moved 3 of them by over 5 deg),
# contact terms on the decimated contact mesh, foreshortening targets from the lifter.
# "paper" also takes its foreshortening targets through the paper's cubic f (Sec. 4.4).
# --mode reprojection (Eq. 1 alone) runs the rough fit for REPROJECTION_ITERATIONS.
# Costs and accuracy of both: tests/bench/README.md.
QUALITY = {
    "fast": {"rough_iterations": 90, "final_iterations": 60, "fast_mesh": True, "eft": False,
             "foreshortening": "lifter"},
    "paper": {"rough_iterations": 150, "final_iterations": 60, "fast_mesh": False, "eft": True,
              "foreshortening": "paper"},
}


@dataclass
class FitOptions:
    mode: str = "sketch2pose"             # "sketch2pose" (Eq. 4) | "reprojection" (Eq. 1 only)
    lambda_f: float = 10.0
    # expected joint-placement error, x the figure's size: E_parallel trusts short bones less
    # and turns robust (final_fit.noise_terms); None: 0 for given joints, and
    # final_fit.DETECTION_NOISE (now 0 too) for the network's in pose_from_image
    keypoint_noise: float | None = None
    use_contacts: bool = True
    # a found contact is closed when the heatmap's peak in it reaches this, else only
    # suggested; None: contacts.SURE; 0: every found contact is closed
    contact_sure: float | None = None
    quality: str = "fast"                 # "fast" | "paper"
    body_path: str | None = None          # None: the free body; or a user's SMPLX_NEUTRAL.npz
    use_parallel: bool = True
    use_foreshortening: bool = True
    use_regularity: bool = True
    use_naturalness: bool = True
    use_lifter: bool = True               # start from / fine-tune the learned 2D->3D lifter
    foreshortening: str | None = None     # target bone-screen angles: "lifter" (the learned
    #   lifter's prediction, trained on distorted proportions; needs the lifter) or "paper"
    #   (the rough fit's angles through the paper's normalisation and cubic f, Sec. 4.4);
    #   None: from ``quality``
    eft: bool | None = None               # fine-tune the lifter's weights (None: from quality)
    rough_iterations: int | None = None   # None: from ``quality``
    final_iterations: int | None = None
    extras: dict = field(default_factory=dict)
    # The artist's corrections (corrections.py). depth: keypoint a bone ends at -> "toward" |
    # "away" (in the fitted labelling); facing: None (the joints' labels as given), "toward",
    # "away" or "auto" (the network's facing when it has one, else the reading of lower
    # energy); facing_prob: the network's probability that the figure faces the viewer;
    # pins: SMPL-X body joint -> local axis-angle kept as is; warm_start: start from this
    # pose ({"global_orient", "body_pose", "camera": (metres per pixel, (tx, ty)), optional
    # "keep_depth": depth signs held like ``depth`` but not recorded}) instead of the lifter's
    # (rough_iterations then default to WARM_ROUGH_ITERATIONS; 0: the final fit only)
    depth: dict = field(default_factory=dict)
    facing: str | None = None
    facing_prob: float | None = None
    pins: dict = field(default_factory=dict)
    warm_start: dict | None = None
    # the artist's own contacts: (hand "left" | "right", body part) pairs, the hand closed onto
    # the part (corrections.add_contact; corrections.TOUCH_PARTS names the parts)
    touches: tuple = ()
    # the drawn limbs to read with left and right exchanged ("arms", "legs"): the fit as
    # usual, then ``corrections.swap_sides`` on it, as the panel's Swap Arms / Swap Legs do
    # (re-solving a result never swaps again: the corrections clear it)
    swap: tuple = ()

    def check(self) -> "FitOptions":
        if self.mode not in ("sketch2pose", "reprojection"):
            raise InputError(f"unknown mode {self.mode!r} (use 'sketch2pose' or 'reprojection')")
        if self.foreshortening not in (None, "lifter", "paper"):
            raise InputError(f"unknown foreshortening {self.foreshortening!r} "
                             "(use 'lifter' or 'paper')")
        if self.quality not in QUALITY:
            raise InputError(f"unknown quality {self.quality!r} (use 'fast' or 'paper')")
        if not np.isfinite(self.lambda_f) or self.lambda_f < 0:
            raise InputError(f"lambda_f must be a non-negative number, not {self.lambda_f}")
        if self.facing not in (None,) + corrections.FACING_VALUES:
            raise InputError(f"unknown facing {self.facing!r} (use 'toward', 'away' or 'auto')")
        self.depth = corrections.check_depth(self.depth)
        self.pins = corrections.check_pins(self.pins)
        self.touches = corrections.check_touches(self.touches)
        self.swap = corrections.check_swap(self.swap)
        return self

    def foreshortening_source(self) -> str:
        if self.foreshortening is not None:
            return self.foreshortening
        return QUALITY[self.quality]["foreshortening"]

    def iterations(self) -> tuple[int, int]:
        """(rough, final) iteration counts: the quality's, a warm start's, or as given."""
        q = QUALITY[self.quality]
        r = q["rough_iterations"] if self.rough_iterations is None else self.rough_iterations
        if self.warm_start is not None and self.rough_iterations is None:
            r = WARM_ROUGH_ITERATIONS
        f = q["final_iterations"] if self.final_iterations is None else self.final_iterations
        if self.mode == "reprojection":     # Eq. 1 alone: the rough fit is the whole fit
            r = (REPROJECTION_ITERATIONS if self.rough_iterations is None
                 and self.warm_start is None else r + f)
        return int(r), int(f)


@functools.lru_cache(maxsize=4)
def get_body(path=None):
    from .body_model import load_body
    return load_body(path)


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


def _contact_terms(heatmap, kp, body, rough, options: FitOptions, image_size=None):
    """The contact terms for the final fit, or None (switched off, or neither a heatmap nor
    the artist's touches)."""
    if options.mode != "sketch2pose" or not (options.touches or (
            options.use_contacts and heatmap is not None)):
        return None
    from .contacts import SURE, build_contact_terms
    hm = np.asarray(heatmap, np.float32) if options.use_contacts and heatmap is not None \
        else None
    sure = SURE if options.contact_sure is None else float(options.contact_sure)
    return build_contact_terms(hm, kp, body, rough, touches=options.touches,
                               image_size=image_size, sure=sure)


def pose_from_keypoints(keypoints, image_size, options: FitOptions | None = None,
                        contacts_heatmap=None, progress=None, cancel=None,
                        image_path: str = "", timings: dict | None = None) -> PoseResult:
    """Fit an SMPL-X pose to 18 drawn joints (pixels + confidence; 0 = not drawn)."""
    options = (options or FitOptions()).check()
    t_start = time.perf_counter()
    timings = dict(timings or {})
    kp = check_keypoints(keypoints, Path(image_path).name or "keypoints")
    if options.swap:         # the fit as read, then the swap the artist's button makes
        report = progress or (lambda stage, fraction: None)
        plain = dataclasses.replace(options, swap=())
        first = pose_from_keypoints(keypoints, image_size, plain, contacts_heatmap,
                                    lambda s, f: report(s, 0.5 * f), cancel, image_path, timings)
        out = corrections.swap_sides(first, options.swap, plain, pins=options.pins,
                                     progress=lambda s, f: report(s, 0.5 + 0.5 * f),
                                     cancel=cancel)
        out.timings_s = {**first.timings_s, **{k: first.timings_s.get(k, 0.0) + v
                                               for k, v in out.timings_s.items()}}
        return out
    detected = np.asarray(keypoints, dtype=float)
    if image_size is None:
        vis = kp[:, 2] > 0
        image_size = tuple(int(np.ceil(v)) + 1 for v in kp[vis, :2].max(0))
    body = get_body(options.body_path)
    lifter = get_lifter() if options.use_lifter else None
    prior = get_prior() if options.use_naturalness else None
    n_rough, n_final = options.iterations()
    fast_mesh = QUALITY[options.quality]["fast_mesh"]
    eft = QUALITY[options.quality]["eft"] if options.eft is None else options.eft
    report = progress or (lambda stage, fraction: None)

    def stage(name, lo, hi):
        return lambda s, f: report(name, lo + (hi - lo) * f)

    reproj = options.mode == "reprojection"
    warm = options.warm_start
    pins = options.pins
    t0 = time.perf_counter()
    rough_kp = kp
    if pins:                 # joints hanging off pinned rotations: only the artist moves them
        rough_kp = kp.copy()
        rough_kp[[KEYPOINT_NAMES.index(n) for n in corrections.pinned_keypoints(pins)], 2] = 0

    def run_rough(kp_in, start=None, camera=None, iterations=None, fraction=(0.0, 0.6)):
        if pins and start is not None and not isinstance(start, corrections.PinnedPose):
            start = corrections.PinnedPose(*start(), pins=pins)
        if kp_in is not kp and pins:
            kp_in = kp_in.copy()
            kp_in[[KEYPOINT_NAMES.index(n) for n in corrections.pinned_keypoints(pins)], 2] = 0
        return rough_fit(kp_in, body, image_size, lifter=None if start is not None else lifter,
                         prior=prior, iterations=n_rough if iterations is None else iterations,
                         progress=stage("rough fit", *fraction), cancel=cancel,
                         compute_vertices=False,
                         eft=eft and lifter is not None and start is None,
                         start=start, camera=camera)

    if warm is not None:
        start = corrections.PinnedPose(warm["global_orient"], warm["body_pose"], pins)
        rough = run_rough(rough_kp, start=start, camera=warm.get("camera"))
        facing = {"value": corrections.facing_of(rough.joints_viewer)[0], "confidence": None,
                  "source": "start"}
        kp_fit, warm_reading = kp, True
    else:
        rough, kp_fit, facing, warm_reading = _choose_reading(
            kp, rough_kp, run_rough, options)
    if kp_fit is not kp:                       # the mirrored reading: labels swapped
        kp, detected = kp_fit, corrections.mirror_keypoints(detected)
    t_rough = time.perf_counter() - t0
    info = {"rough_e2d": rough.extras.get("e2d")}
    contact_terms, regions = None, []
    t0 = time.perf_counter()
    if not reproj:
        if (contacts_heatmap is not None and options.use_contacts) or options.touches:
            report("contacts", 0.6)
            with torch.no_grad():
                v, _ = body.forward(rough.params["global_orient"], rough.params["body_pose"],
                                    transl=rough.params["transl"])
            rough.vertices = v[0].numpy()
        contact_terms = _contact_terms(contacts_heatmap, kp, body, rough, options,
                                       image_size=image_size)
        if contact_terms is not None:
            regions = list(contact_terms.regions)
    t_contacts = time.perf_counter() - t0
    t0 = time.perf_counter()
    if reproj:
        go, bp = rough.params["global_orient"], rough.params["body_pose"]
    else:
        terms = FinalTerms(parallel=options.use_parallel,
                           foreshortening=options.use_foreshortening,
                           regularity=options.use_regularity,
                           naturalness=options.use_naturalness,
                           contacts=options.use_contacts or bool(options.touches),
                           lambda_f=options.lambda_f,
                           **noise_terms(options.keypoint_noise))
        if warm is not None:
            # a re-solve: keep the current foreshortening (a flip keeps it), start from here
            terms.foreshortening_transform = terms.subtract_min = False
        elif options.foreshortening_source() == "lifter" and lifter is not None:
            # the lifter's angles are already calibrated to drawn proportions: no cubic f
            terms.start = terms.phi_source = "lifter"
            terms.foreshortening_transform = terms.subtract_min = False
            if warm_reading:                   # the mirrored reading starts where it is
                terms.start = "rough"
        # depth signs to hold: the artist's choices, and on a re-solve the bones it keeps
        hold = {**((warm or {}).get("keep_depth") or {}), **options.depth}
        extra = corrections.depth_energy(hold) if hold else None

        def fit_start():
            if not (hold or pins or warm_reading):
                return None
            lifter_pose = rough.extras.get("lifter_pose")
            go0, bp0 = (lifter_pose if terms.start == "lifter" and lifter_pose is not None
                        else (rough.params["global_orient"], rough.params["body_pose"]))
            go0, bp0 = corrections.apply_depth_start(body, go0, bp0, options.depth)
            return corrections.PinnedPose(go0, bp0, pins)

        closes = contact_terms is not None and not contact_terms.empty
        push = terms.contacts and not closes
        if push:                 # the fit may run again from the same rough fit
            rough_pose_model = copy.deepcopy(rough.pose_model)
        fit = functools.partial(final_fit, kp, body, rough, terms, prior=prior,
                                contacts=contact_terms, iterations=n_final, fast=fast_mesh,
                                cancel=cancel, extra_energy=extra,
                                bone_mask=corrections.pinned_bone_mask(pins) if pins else None)
        go, bp, fit_info = fit(start=fit_start(), progress=stage("final fit", 0.65, 0.95))
        if push:
            # no contact is closed, so nothing keeps a hand out of the body: where one ends
            # inside it, the same fit again with the hands' push-out (22 % of the validation
            # fits; held out, kept contacts deeper than 2 cm 14 of 54 -> 3 of 53, bone error
            # +0.03 deg, false contacts as before: models/README.md)
            from .self_contact import HandPushOut
            push_out = HandPushOut.for_body(body)
            with torch.no_grad():
                v, _ = body.contact_forward(go, bp, transl=rough.params["transl"])
            if push_out.hands_inside(v[0]):
                rough.pose_model = rough_pose_model
                go, bp, fit_info = fit(start=fit_start(), push_out=push_out,
                                       progress=stage("hands out of the body", 0.95, 1.0))
        info.update(fit_info)
    params, scale, center = final_params(body, go, bp, kp, rough)
    with torch.no_grad():
        _, joints = body.forward(params["global_orient"], params["body_pose"],
                                 transl=params["transl"], return_verts=False)
    t_final = time.perf_counter() - t0
    report("done", 1.0)
    timings.update({"contacts": timings.get("contacts", 0.0) + t_contacts,
                    "fit": t_rough + t_final})
    timings["total"] = timings.get("total", 0.0) + time.perf_counter() - t_start
    smplx = {k: v.detach().numpy().reshape(-1).astype(np.float32) for k, v in params.items()}
    extras = {"mode": options.mode, "quality": options.quality,
              "keypoint_noise": options.keypoint_noise,
              "foreshortening": (options.foreshortening_source() if lifter is not None else "paper")
              if not reproj else None,
              "camera": {"metres_per_pixel": float(scale),
                         "origin_px": [float(center[0]), float(center[1])]},
              "naturalness": ("lifter (EFT)" if eft else "lifter start + pose prior")
              if lifter is not None else ("pose prior" if prior is not None else "angle prior"),
              "energies": {k: v for k, v in info.items() if v is not None}}
    extras["joints_not_fitted"] = [n for n, c0, c in zip(KEYPOINT_NAMES, detected[:, 2], kp[:, 2])
                                   if c0 > 0 and c == 0]
    final_joints = joints[0].numpy()
    extras["depth"] = dict(options.depth)
    facing["value"] = corrections.facing_of(final_joints)[0]
    extras["facing"] = facing
    if pins:
        extras["pinned"] = sorted(pins)
    if contact_terms is not None and contact_terms.suggested:
        # found, but not sure enough to be closed: the artist closes one in one click
        extras["contacts_suggested"] = [contact_json(r) for r in contact_terms.suggested]
    if contact_terms is not None and (contact_terms.regions or contact_terms.dropped
                                      or contact_terms.suggested):
        # every region the contact heatmap gave, with the heatmap's peak in it: kept (with
        # the gap the rough fit left between its parts, before the contact terms closed it),
        # suggested (under contacts.SURE: not closed) or dropped (with the reason)
        extras["contacts_detected"] = (
            [{"bones": list(r.bones), "kept": True, "rough_gap_m": round(g, 4),
              "confidence": r.confidence}
             for r, g in zip(contact_terms.regions, contact_terms.rough_gaps)]
            + [{"bones": list(r.bones), "kept": False, "suggested": True,
                "confidence": r.confidence} for r in contact_terms.suggested]
            + [{"bones": list(r.bones), "kept": False, "reason": why, "confidence": r.confidence}
               for r, why in contact_terms.dropped])
    out_kp = kp.copy()
    out_kp[:, 2] = np.clip(detected[:, 2], 0.0, 1.0)
    return PoseResult(image_path=str(image_path), image_size=tuple(int(v) for v in image_size),
                      keypoints=out_kp, smplx=smplx, joints_3d=joints[0].numpy().astype(float),
                      contacts=regions, timings_s=timings, extras=extras)


def _choose_reading(kp, rough_kp, run_rough, options: FitOptions):
    """The rough fit of the reading ``options.facing`` asks for.

    Returns (rough fit, keypoints of that reading, facing extras, warm): the joints' own
    labels, or the mirrored reading (labels swapped) for an asked-for facing: fitted afresh,
    or, when that still faces the other way, started from the reflected rough fit (warm =
    True)."""
    rough = run_rough(rough_kp)
    value = corrections.facing_of(rough.joints_viewer)[0]
    wanted, p = options.facing, options.facing_prob
    if wanted is None or (wanted == "auto" and p is None):
        # no network facing (a joints file): the joints' own labels name the sides, so their
        # reading is kept. Fitting the mirrored reading as well and keeping the lower energy
        # (Eq. 4) overturned right labels: from the true joints of the validation clips'
        # drawings it turned 11 of 99 mesh figures and 22 of 155 primitive ones the wrong way
        # (bone error 17.9 -> 13.0 and 23.8 -> 16.2 deg without it; models/README.md, "A
        # joints file: its own labels decide the facing")
        return rough, kp, {"value": value, "confidence": None, "source": "labels"}, False
    confidence, source = 1.0, "user"
    if wanted == "auto" and p is not None:
        wanted, confidence, source = ("toward" if p >= 0.5 else "away"), max(p, 1 - p), "network"
    kp_m = corrections.mirror_keypoints(kp)
    if wanted in corrections.DEPTH_VALUES:
        extras = {"value": wanted, "confidence": confidence, "source": source}
        if source == "network":
            extras["unsure"] = bool(confidence < corrections.FACING_UNSURE)
        if value == wanted:
            return rough, kp, extras, False
        # the swapped labels fitted as any joints are (a result file of this reading fits
        # again the same way); if that still faces the other way, the reflected rough fit
        rough_m = run_rough(corrections.mirror_keypoints(rough_kp), fraction=(0.3, 0.6))
        if corrections.facing_of(rough_m.joints_viewer)[0] == wanted:
            return rough_m, kp_m, extras, False
        from .rough_fit import DirectPose
        go, bp = corrections.mirror_pose(rough.params["global_orient"], rough.params["body_pose"])
        start = DirectPose(torch.tensor(go[None], dtype=torch.float32),
                           torch.tensor(bp[None], dtype=torch.float32))
        txy = rough.params["transl"][0, :2].numpy()
        rough_m = run_rough(kp_m, start=start, camera=(rough.scale, txy),
                            iterations=WARM_ROUGH_ITERATIONS, fraction=(0.5, 0.6))
        return rough_m, kp_m, extras, True
    raise AssertionError(f"unknown facing {wanted!r}")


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
    if options.keypoint_noise is None:
        options = dataclasses.replace(options, keypoint_noise=DETECTION_NOISE)
    if getattr(det, "facing", None) is not None and options.facing_prob is None:
        options = dataclasses.replace(options, facing_prob=float(det.facing))
    result = pose_from_keypoints(
        det.keypoints, tuple(image_size), options, contacts_heatmap=heatmap,
        progress=lambda s, f: report(s, 0.1 + 0.9 * f), cancel=cancel,
        image_path=str(image_path), timings=timings)
    result.extras["figure_confidence"] = float(det.figure_confidence)
    if getattr(det, "turn", 0):
        result.extras["page_turn_deg"] = int(det.turn)     # read with the page turned clockwise
    return result
