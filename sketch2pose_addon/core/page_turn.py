"""A figure read with the page turned by quarter turns: fitted upright, then turned back.

``keypoints.SketchNetworks.detect`` reads a figure drawn upside down or lying sideways with the
page turned clockwise by ``Detection.turn`` degrees (0, 90, 180 or 270). The joints it returns
are on the page as given; fitting them there starts the lifter and the pose prior from an
upside-down or sideways figure, which they were not trained on, and the rough fit can settle in
another pose. So the fit runs on the page turned as it was read, and the result is turned back.

The camera is orthographic (``extras.camera``: metres per pixel about an origin), so turning
the page about a point is turning the scene about the viewer's Z axis: the body pose
(``body_pose``) does not change; ``global_orient``, ``transl`` and the 3D joints turn by the
same angle the other way; the drawn joints, the contacts' points and the camera's origin go back
to page pixels. Page pixels: x right, y down; the page turned clockwise by 90 degrees maps pixel
(x, y) of a page of height H to (H - 1 - y, x), as ``numpy.rot90(page, -1)`` moves its pixels.
"""
from __future__ import annotations

import numpy as np

QUARTER = 90


def quarter_turns(turn) -> int:
    """``turn`` degrees (a multiple of 90, clockwise) as 0-3 clockwise quarter turns."""
    turn = int(turn)
    if turn % QUARTER:
        raise ValueError(f"the page turns by quarter turns, not {turn} degrees")
    return (turn // QUARTER) % 4


def turn_points(points, size, turn):
    """Pixel points (N, >=2: x, y, anything after kept) of a page of ``size`` (w, h) on the
    page turned clockwise by ``turn`` degrees; returns (points, turned size)."""
    pts = np.array(points, dtype=float, copy=True)
    w, h = size
    for _ in range(quarter_turns(turn)):
        x, y = pts[..., 0].copy(), pts[..., 1].copy()
        pts[..., 0], pts[..., 1] = (h - 1) - y, x
        w, h = h, w
    return pts, (w, h)


def turn_image(image, turn):
    """An (H, W, ...) array (the contact heatmap) turned clockwise by ``turn`` degrees."""
    return None if image is None else np.ascontiguousarray(np.rot90(image, -quarter_turns(turn)))


def viewer_rotation(turn) -> np.ndarray:
    """The 3x3 rotation that turns the scene of the turned page back onto the page: ``turn``
    degrees counter-clockwise about the viewer's +Z (viewer frame: +X right, +Y up)."""
    a = np.radians(QUARTER * quarter_turns(turn))
    c, s = np.cos(a), np.sin(a)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.round(R, 12)


def turn_back(result, turn, page_size):
    """Turn ``result`` (a PoseResult fitted on the page turned clockwise by ``turn``) back onto
    the page of ``page_size`` (w, h), in place; returns it."""
    from scipy.spatial.transform import Rotation
    k = quarter_turns(turn)
    if k == 0:
        return result
    turned_size = tuple(int(v) for v in result.image_size)
    back = (4 - k) * QUARTER             # clockwise turns that bring the turned page back

    def to_page(points):
        pts = np.asarray(points, float)
        if pts.size == 0:
            return pts.reshape(-1, 2)
        return turn_points(pts.reshape(-1, pts.shape[-1]), turned_size, back)[0]

    R = viewer_rotation(turn)
    sm = dict(result.smplx)
    joints = np.asarray(result.joints_3d, float)
    transl = np.asarray(sm["transl"], float).reshape(3)
    rest_pelvis = joints[0] - transl          # the pose turns about the pelvis' rest place
    go = Rotation.from_matrix(R) * Rotation.from_rotvec(
        np.asarray(sm["global_orient"], float).reshape(3))
    sm["global_orient"] = go.as_rotvec().astype(np.float32)
    sm["transl"] = (R @ (rest_pelvis + transl) - rest_pelvis).astype(np.float32)
    result.smplx = sm
    result.joints_3d = joints @ R.T
    result.keypoints = to_page(result.keypoints)
    result.image_size = tuple(int(v) for v in page_size)
    for c in result.contacts:
        c.points = to_page(c.points)
    ex = result.extras
    cam = ex.get("camera") or {}
    if cam.get("origin_px") is not None:
        cam["origin_px"] = [float(v) for v in to_page([cam["origin_px"]])[0]]
    for c in ex.get("contacts_suggested") or ():
        if c.get("points"):
            c["points"] = to_page(c["points"]).round(2).tolist()
    ex["page_turn_deg"] = int(turn) % 360
    return result
