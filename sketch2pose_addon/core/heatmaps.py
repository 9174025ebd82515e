"""Heatmap decoding: each joint's map to a position in map cells and a confidence (the
peak), with sub-cell refinement, and left/right pairs chosen together among each map's
strongest peaks (``decode_structured``, what the product runs)."""
from __future__ import annotations

import numpy as np

from .joint_names import KEYPOINT_NAMES

DECODE_ROWS = 40             # decoding measures distances in cells of a map this many rows high


def _cv2():
    import cv2
    return cv2


# Sub-cell refinement of a heatmap peak: "parabola" (a 1D parabola through the peak and its two
# neighbours, per axis) or "dark" (Zhang et al. 2020, DARK: the peak of the log of the
# Gaussian-smoothed map from its gradient and Hessian). Chosen on held-out synthetic drawings
# (models/README.md).
SUBCELL = "parabola"
DARK_SIGMA = 1.0              # smoothing, in map cells


def _dark_maps(hm: np.ndarray, sigma: float = DARK_SIGMA) -> np.ndarray:
    cv2 = _cv2()
    sm = np.stack([cv2.GaussianBlur(m.astype(np.float32), (0, 0), sigma) for m in hm])
    return np.log(np.maximum(sm, 1e-10))


def _refine_dark(L: np.ndarray, x: int, y: int):
    """Offset (dx, dy) of the peak of log-map L near the integer (x, y): -H^-1 g."""
    hh, ww = L.shape
    if not (0 < x < ww - 1 and 0 < y < hh - 1):
        return 0.0, 0.0
    gx = 0.5 * (L[y, x + 1] - L[y, x - 1])
    gy = 0.5 * (L[y + 1, x] - L[y - 1, x])
    hxx = L[y, x + 1] - 2 * L[y, x] + L[y, x - 1]
    hyy = L[y + 1, x] - 2 * L[y, x] + L[y - 1, x]
    hxy = 0.25 * (L[y + 1, x + 1] - L[y + 1, x - 1] - L[y - 1, x + 1] + L[y - 1, x - 1])
    det = hxx * hyy - hxy * hxy
    if not (hxx < 0 and det > 1e-9):           # not a proper maximum: no refinement
        return 0.0, 0.0
    dx = -(hyy * gx - hxy * gy) / det
    dy = -(-hxy * gx + hxx * gy) / det
    return float(np.clip(dx, -1.0, 1.0)), float(np.clip(dy, -1.0, 1.0))


def decode_heatmaps(hm: np.ndarray, subcell: str | None = None):
    """(K, h, w) heatmaps -> (K, 3) x, y in heatmap cells (sub-cell refinement ``subcell``,
    default SUBCELL), peak value."""
    subcell = subcell or SUBCELL
    k, h, w = hm.shape
    flat = hm.reshape(k, -1)
    idx = flat.argmax(axis=1)
    ys, xs = np.divmod(idx, w)
    out = np.zeros((k, 3), np.float32)
    L = _dark_maps(hm) if subcell == "dark" else None
    for j in range(k):
        x, y = int(xs[j]), int(ys[j])
        if L is not None:
            dx, dy = _refine_dark(L[j], x, y)
            out[j] = (x + dx, y + dy, float(hm[j, y, x]))
        else:
            out[j] = _refine(hm[j], x, y)
    return out


def _refine(h, x, y):
    hh, ww = h.shape
    v = float(h[y, x])
    dx = dy = 0.0
    if 0 < x < ww - 1:
        den = 2 * v - h[y, x - 1] - h[y, x + 1]
        if den > 1e-6:
            dx = float(np.clip(0.5 * (h[y, x + 1] - h[y, x - 1]) / den, -0.5, 0.5))
    if 0 < y < hh - 1:
        den = 2 * v - h[y - 1, x] - h[y + 1, x]
        if den > 1e-6:
            dy = float(np.clip(0.5 * (h[y + 1, x] - h[y - 1, x]) / den, -0.5, 0.5))
    return x + dx, y + dy, v


def peaks(h: np.ndarray, k: int = 3, rel: float = 0.2, log_map: np.ndarray | None = None):
    """Up to k local maxima (x, y, value), strongest first, each >= rel x the strongest;
    refined with DARK on ``log_map`` when given, else with the parabola."""
    cv2 = _cv2()
    hf = h.astype(np.float32)
    m = (hf >= cv2.dilate(hf, np.ones((3, 3), np.uint8))) & (hf >= rel * max(float(hf.max()), 1e-6))
    ys, xs = np.nonzero(m)
    if len(xs) == 0:
        y, x = np.unravel_index(int(hf.argmax()), hf.shape)
        xs, ys = np.array([x]), np.array([y])
    order = np.argsort(-hf[ys, xs])[:k]

    def refine(x, y):
        if log_map is None:
            return _refine(hf, x, y)
        dx, dy = _refine_dark(log_map, x, y)
        return x + dx, y + dy, float(hf[y, x])
    return [refine(int(xs[i]), int(ys[i])) for i in order]


_PAIRS = [("left_shoulder", "right_shoulder", "neck", "neck"),
          ("left_elbow", "right_elbow", "left_shoulder", "right_shoulder"),
          ("left_wrist", "right_wrist", "left_elbow", "right_elbow"),
          ("left_hip", "right_hip", "pelvis", "pelvis"),
          ("left_knee", "right_knee", "left_hip", "right_hip"),
          ("left_ankle", "right_ankle", "left_knee", "right_knee"),
          ("left_toe", "right_toe", "left_ankle", "right_ankle")]


def decode_structured(hm: np.ndarray, link: float = 0.1, subcell: str | None = None):
    """Decode (18, h, w) heatmaps limb by limb from the torso outward. For each left/right
    pair the two joints are chosen together among each map's strongest peaks: two joints on
    one spot count once (a wrist map firing on both hands no longer puts both wrists on the
    same hand), and a joint far from its already-decoded parent costs ``link`` x distance /
    map height. Distances are measured in cells of a 40-row map (the first network's 1/4
    resolution) whatever the map's size. Returns (18, 3) x, y (cells), peak value."""
    K = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    subcell = subcell or SUBCELL
    out = decode_heatmaps(hm, subcell)
    L = _dark_maps(hm) if subcell == "dark" else None
    size = float(hm.shape[1])
    cell = size / DECODE_ROWS                 # map cells per cell of a 40-row map
    for a, b, pa, pb in _PAIRS:
        ia, ib = K[a], K[b]
        ca = peaks(hm[ia], log_map=None if L is None else L[ia])
        cb = peaks(hm[ib], log_map=None if L is None else L[ib])
        A, B = out[K[pa], :2], out[K[pb], :2]
        # the two sides' parents apart (a front or back view): their children rarely coincide
        apart = pa != pb and np.hypot(*(A - B)) > 3.0 * cell
        best, choice = -1e9, None
        for xa, ya, va in ca:
            for xb, yb, vb in cb:
                sc = va + vb
                if apart and np.hypot(xa - xb, ya - yb) < 1.5 * cell:
                    sc -= min(va, vb)
                sc -= link * (np.hypot(xa - A[0], ya - A[1]) + np.hypot(xb - B[0], yb - B[1])) / size
                if sc > best:
                    best, choice = sc, ((xa, ya, va), (xb, yb, vb))
        out[ia], out[ib] = choice[0], choice[1]
    return out
