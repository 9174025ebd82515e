"""Figures at any in-plane turn: the figure is read at the page turn where its joints come out
strongest (``SketchNetworks.detect``), and what it reads lands on the drawing as given."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from sketch2pose_addon.core.image_io import load_image
from sketch2pose_addon.core.keypoints import (SketchNetworks, letterbox_transform,
                                              turned_transform)

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "sketch2pose_addon" / "examples" / "char1.png"


@pytest.fixture(scope="module")
def nets():
    cv2.setNumThreads(1)
    return SketchNetworks.shared(threads=1)


def test_turned_transform_turns_the_box_about_its_centre():
    box = (100.0, 50.0, 300.0, 450.0)          # 200 wide, 400 high
    assert np.allclose(turned_transform(box, 0), letterbox_transform(box))
    M = turned_transform(box, 180)
    # the box's top-left corner goes to the network input's bottom-right, and its centre
    # to the input's centre
    top_left = M @ np.array([100.0, 50.0, 1.0])
    centre = M @ np.array([200.0, 250.0, 1.0])
    assert np.allclose(centre, [64.0, 80.0])
    assert top_left[0] > 64.0 and top_left[1] > 80.0
    # a quarter turn clockwise: the box's top edge ends on the right; its long side is the
    # input's rows still, so the scale is the one of the box lying down (400 x 200)
    Mq = turned_transform(box, 90)
    top_centre = Mq @ np.array([200.0, 50.0, 1.0])
    assert top_centre[0] > 64.0 + 1 and abs(top_centre[1] - 80.0) < 1e-6
    assert np.isclose(np.sqrt(abs(np.linalg.det(Mq[:, :2]))), min(128 / 400, 160 / 200))


def test_upside_down_drawing_is_read_turned_and_lands_on_the_page(nets):
    img = load_image(EXAMPLE)
    h, w = img.shape[:2]
    upright = nets.detect(img)
    assert upright.is_figure and upright.turn == 0
    page = cv2.rotate(img, cv2.ROTATE_180)
    assert not nets.detect(page, turns=False).is_figure      # the upright reading alone refuses it
    det = nets.detect(page)
    assert det.is_figure and det.turn == 180
    expect = np.stack([w - 1 - upright.keypoints[:, 0], h - 1 - upright.keypoints[:, 1]], 1)
    err = np.linalg.norm(det.keypoints[:, :2] - expect, axis=1)
    assert np.median(err) < 0.01 * max(h, w), err
    # the contact map is on the turned page too
    assert det.contact_heatmap.shape == page.shape[:2]


def test_blank_page_stays_refused_at_every_turn(nets):
    page = np.full((400, 300, 3), 245, np.uint8)
    det = nets.detect(page)
    assert not det.is_figure


def test_upright_figure_is_read_upright_and_turned_pages_are_turned_back(nets):
    img = load_image(EXAMPLE)
    scores = nets.turn_scores(img)
    assert scores.shape == (4,) and int(np.argmax(scores)) == 0
    for code, turn in [(cv2.ROTATE_90_CLOCKWISE, 270), (cv2.ROTATE_90_COUNTERCLOCKWISE, 90)]:
        # a page turned a quarter clockwise is read turned a quarter back (270 clockwise)
        assert nets.detect(cv2.rotate(img, code)).turn == turn


def test_page_turn_maps_points_as_numpy_turns_the_pixels():
    from sketch2pose_addon.core import page_turn
    page = np.zeros((5, 8))                      # 8 wide, 5 high
    pts = np.array([[1.0, 0.0, 0.7], [7.0, 4.0, 0.2], [3.0, 2.0, 1.0]])
    for x, y, _ in pts:
        page[int(y), int(x)] = 1.0 + x
    for turn in (90, 180, 270):
        turned = page_turn.turn_image(page, turn)
        moved, size = page_turn.turn_points(pts, (8, 5), turn)
        assert size == turned.shape[1::-1]
        for (x, y, c), (x0, _, c0) in zip(moved, pts):
            assert turned[int(y), int(x)] == 1.0 + x0 and c == c0    # the same pixel, conf kept
        back, size_back = page_turn.turn_points(moved, size, 360 - turn)
        assert np.allclose(back, pts) and size_back == (8, 5)
    with pytest.raises(ValueError):
        page_turn.quarter_turns(45)


def test_a_turned_figure_is_fitted_upright_and_turned_back(nets):
    """The bundled drawing turned upside down gives the upright drawing's pose turned by 180
    degrees about the viewer's axis, its joints projecting onto the turned page's joints."""
    from sketch2pose_addon.core import page_turn, pipeline
    from sketch2pose_addon.core.joint_names import KEYPOINT_SMPLX_INDICES, SKETCH_BONE_INDICES
    img = load_image(EXAMPLE)
    h, w = img.shape[:2]
    up = pipeline.pose_from_detection(nets.detect(img), (w, h))
    det = nets.detect(cv2.rotate(img, cv2.ROTATE_180))
    assert det.turn == 180
    res = pipeline.pose_from_detection(det, (w, h))
    assert res.extras["page_turn_deg"] == 180 and tuple(res.image_size) == (w, h)
    # the upright fit's pose, the whole figure turned about the viewer's Z (fitted on the page
    # as given it differed by 11 degrees a bone on average, up to 36)
    ix = list(KEYPOINT_SMPLX_INDICES)
    joints = np.asarray(res.joints_3d)[ix]
    a, b = joints @ page_turn.viewer_rotation(180).T, np.asarray(up.joints_3d)[ix]
    angles = []
    for i, j in SKETCH_BONE_INDICES:
        u, v = a[j] - a[i], b[j] - b[i]
        cos = u @ v / np.linalg.norm(u) / np.linalg.norm(v)
        angles.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    assert np.mean(angles) < 4.0 and np.max(angles) < 12.0, angles
    # the result's joints are the drawn ones on the turned page (labels maybe swapped by the
    # facing), and the pose projects onto them there
    kp = np.asarray(res.keypoints)
    vis = kp[:, 2] > 0
    d = np.linalg.norm(kp[vis, None, :2] - det.keypoints[None, :, :2], axis=2).min(1)
    assert d.max() < 1e-3
    cam = res.extras["camera"]
    s, (cx, cy) = cam["metres_per_pixel"], cam["origin_px"]
    proj = np.stack([cx + joints[:, 0] / s, cy - joints[:, 1] / s], 1)
    err = np.linalg.norm(proj[vis] - kp[vis, :2], axis=1)
    up_cam, up_kp = up.extras["camera"], np.asarray(up.keypoints)
    su, (ux, uy) = up_cam["metres_per_pixel"], up_cam["origin_px"]
    up_vis = up_kp[:, 2] > 0
    up_err = np.linalg.norm(np.stack([ux + b[:, 0] / su, uy - b[:, 1] / su], 1)[up_vis]
                            - up_kp[up_vis, :2], axis=1)
    assert np.median(err) < np.median(up_err) + 0.01 * max(h, w), (np.median(err), np.median(up_err))
    # a re-solve keeps the turn it was read at (a fresh fit of it runs turned again)
    from sketch2pose_addon.core import corrections
    assert corrections.flip_facing(res).extras["page_turn_deg"] == 180
