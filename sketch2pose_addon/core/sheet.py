"""Every human figure of a page posed (``--figures all``): each drawing ``figures.py`` finds
is read by the sketch networks on a picture of its own, the human figures fitted through the
pipeline (and the swap the options ask for, ``corrections.fit_then_swap``), each result then
moved onto the page. Above the pipeline: the pipeline reads pages with ``figures`` alone.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from . import pipeline
from .corrections import fit_then_swap
from .errors import Cancelled, InputError
from .figures import SheetResult, Skip, find_drawings, own_picture, working_picture
from .options import FitOptions


def on_page(result, offset, page_size, page_path: str, scale: float = 1.0):
    """A result fitted on a figure's own picture (enlarged ``scale`` times), moved onto the
    page: pixels scaled and shifted by ``offset``, the camera's origin at the page's centre
    (as a fit of the page has it), the body moved so that this camera still puts each joint
    on its drawn place."""
    ox, oy = (float(v) for v in offset)
    k = 1.0 / float(scale)

    def to_page(points):
        return np.asarray(points, float).reshape(-1, 2) * k + (ox, oy)
    result.keypoints = np.asarray(result.keypoints, np.float64).copy()
    result.keypoints[:, :2] = to_page(result.keypoints[:, :2])
    for c in result.contacts:
        c.points = to_page(c.points)
    extras = result.extras
    for c in extras.get("contacts_suggested") or ():
        c["points"] = to_page(c["points"]).round(2).tolist()
    cam = extras.get("camera") or {}
    W, H = page_size
    if cam.get("metres_per_pixel") and cam.get("origin_px") is not None:
        # viewer x = s (u - cx), y = s (cy - v) on the own picture; on the page
        # u' = u k + ox, so s' = s / k and the origin (cx, cy) lies at cx k + ox
        s = float(cam["metres_per_pixel"]) / k
        cx, cy = (float(v) * k for v in cam["origin_px"])
        shift = np.array([s * (cx + ox - W / 2.0), -s * (cy + oy - H / 2.0), 0.0])
        cam["metres_per_pixel"] = s
        cam["origin_px"] = [W / 2.0, H / 2.0]
        t = np.asarray(result.smplx["transl"], np.float32).reshape(3) + shift.astype(np.float32)
        result.smplx["transl"] = t
        result.joints_3d = np.asarray(result.joints_3d, float) + shift
    result.image_path = str(page_path)
    result.image_size = (int(W), int(H))
    return result



def pose_figures(image_path, options=None, progress=None, cancel=None, networks=None,
                 image: np.ndarray | None = None) -> SheetResult:
    """Every human figure of the page ``image_path`` posed, in reading order (``SheetResult``).
    Raises InputError when none of its drawings is one human figure (the message names what
    was found)."""
    from .image_io import load_image
    from .keypoints import SketchNetworks
    options = options or FitOptions()
    name = Path(str(image_path)).name
    report = progress or (lambda stage, fraction: None)
    t_start = time.perf_counter()
    report("load", 0.0)
    if image is None:
        image = load_image(image_path)
    t_load = time.perf_counter() - t_start
    h, w = image.shape[:2]
    drawings = find_drawings(image)
    if not drawings:
        raise InputError(f"{name}: nothing is drawn on the page")
    nets = networks or SketchNetworks.shared()
    results, skipped = [], []
    n = len(drawings)
    for k, d in enumerate(drawings):
        if cancel is not None and cancel.is_set():
            raise Cancelled()
        lo, hi = k / n, (k + 1) / n
        report(f"figure {k + 1} of {n}", lo)
        t0 = time.perf_counter()
        picture, offset = own_picture(image, d, drawings)
        # a page of one drawing is read as drawn, as the one-figure pipeline reads it
        picture, scale = working_picture(picture) if n > 1 else (picture, 1.0)
        det = nets.detect(picture)
        if not det.is_figure:
            skipped.append(Skip(d, "not a human figure", float(det.figure_confidence)))
            continue
        timings = {"load": t_load if not results else 0.0,
                   "keypoints": time.perf_counter() - t0}

        def fit(o, p, det=det, picture=picture, timings=timings):
            return pipeline.pose_from_detection(det, picture.shape[1::-1], o,
                                                image_path=str(image_path), progress=p,
                                                cancel=cancel, timings=timings)
        result = fit_then_swap(fit, options,
                               lambda s, f, lo=lo, hi=hi: report(s, lo + (hi - lo) * f), cancel)
        result = on_page(result, offset, (w, h), str(image_path), scale)
        result.extras["figure"] = {"index": len(results) + 1, "drawing": d.order,
                                   "box": [round(float(v), 1) for v in d.box],
                                   "cell": [round(float(v), 1) for v in d.cell],
                                   "enlarged": round(float(scale), 4)}
        results.append(result)
    report("done", 1.0)
    if not results:
        found = "; ".join(f"drawing {s.drawing.order} ({s.drawing.where()}): {s.reason}"
                          + ("" if s.confidence is None else f", confidence {s.confidence:.2f}")
                          for s in skipped)
        raise InputError(f"{name}: no human figure found among the {n} drawing(s) on the page "
                         f"({found})")
    for r in results:
        r.timings_s["sheet_total"] = time.perf_counter() - t_start
    return SheetResult(results=results, skipped=skipped, drawings=drawings, image_size=(w, h))
