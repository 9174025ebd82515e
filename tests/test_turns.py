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
