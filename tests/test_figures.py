"""A sheet of several figures (core/figures.py, ``--figures all``): the drawings found in
reading order, each figure posed as if drawn alone and placed where it stands on the page,
non-figures skipped and named, and a page of several figures read as one says how to pose
them all."""
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from sketch2pose_addon.core import figures
from sketch2pose_addon.core.joint_names import KEYPOINT_TO_SMPLX, SKETCH_BONES, SMPLX_INDEX
from sketch2pose_addon.core.keypoints import ink_mask
from sketch2pose_addon.core.sheet import pose_figures

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "sketch2pose_addon" / "examples"
FAST = ["--threads", "1"]


# ----------------------------------------------------------------------------- sheets
def white_paper(img: np.ndarray) -> np.ndarray:
    """A drawing with its paper made white (divided by the local paper colour), as if drawn
    on the sheet's paper."""
    k = max(15, int(round(max(img.shape[:2]) / 20)) | 1)
    paper = cv2.blur(cv2.dilate(img, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))), (k, k))
    out = img.astype(np.float32) / np.maximum(paper, 1).astype(np.float32) / 0.92
    return np.clip(out * 255, 0, 255).astype(np.uint8)


def generated(seed: int, figure: bool = True) -> np.ndarray:
    """One whole drawing of the project's generator (held-out poses; a non-figure: an animal,
    a creature, text or scribbles, when ``figure`` is False)."""
    from models.synth.generate import Generator
    gen = Generator(split="heldout", seed=seed, neg_p=0.0 if figure else 1.0, views="uniform")
    gen.keep_canvas = True
    while True:
        smp = gen.sample()
        if bool(smp["is_figure"]) == figure:
            return smp["canvas"]


def cells_of(drawings, scale=0.5):
    """Each drawing at ``scale`` centred on white paper of one common cell size."""
    small = [cv2.resize(d, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
             for d in drawings]
    ch, cw = max(s.shape[0] for s in small), max(s.shape[1] for s in small)
    cells = []
    for s in small:
        c = np.full((ch, cw, 3), 255, np.uint8)
        y, x = (ch - s.shape[0]) // 2, (cw - s.shape[1]) // 2
        c[y:y + s.shape[0], x:x + s.shape[1]] = s
        cells.append(c)
    return cells


def grid(cells, cols=2):
    """The cells in rows of ``cols``, left to right, top to bottom."""
    ch, cw = cells[0].shape[:2]
    rows = -(-len(cells) // cols)
    page = np.full((rows * ch, cols * cw, 3), 255, np.uint8)
    for k, c in enumerate(cells):
        r, q = divmod(k, cols)
        page[r * ch:(r + 1) * ch, q * cw:(q + 1) * cw] = c
    return page


def bone_angles(a, b) -> np.ndarray:
    """Degrees between the 3D bone directions of two results (joints_3d, the sketch bones)."""
    def dirs(r):
        j = np.asarray(r.joints_3d if hasattr(r, "joints_3d") else r, float)
        v = np.array([j[SMPLX_INDEX[KEYPOINT_TO_SMPLX[q]]] - j[SMPLX_INDEX[KEYPOINT_TO_SMPLX[p]]]
                      for p, q in SKETCH_BONES])
        return v / np.linalg.norm(v, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip((dirs(a) * dirs(b)).sum(1), -1.0, 1.0)))


@pytest.fixture(scope="module")
def four():
    """Four figures: the two bundled examples and two generated ones, white paper."""
    return [white_paper(cv2.imread(str(EXAMPLES / "char1.png"))),
            white_paper(cv2.imread(str(EXAMPLES / "hand_on_hip.png"))),
            white_paper(generated(31)), white_paper(generated(7))]


# ----------------------------------------------------------------------------- finding
def test_reading_order_rows_then_left_to_right():
    # a row of three of different heights, then a row of two; given shuffled
    boxes = [(300, 20, 380, 200), (10, 40, 90, 180), (150, 0, 240, 220),
             (200, 260, 280, 420), (20, 250, 100, 430)]
    assert figures.reading_order(boxes) == [1, 2, 0, 4, 3]


def test_a_2x2_sheet_gives_four_drawings_in_reading_order(four):
    cells = cells_of(four)
    page = grid(cells)
    ch, cw = cells[0].shape[:2]
    found = figures.find_drawings(page)
    assert len(found) == 4
    for k, d in enumerate(found):
        r, q = divmod(k, 2)
        x0, y0, x1, y1 = d.box
        # each drawing's box within its own quarter of the page, the cells that quarter
        assert q * cw - 2 <= x0 < x1 <= (q + 1) * cw + 2, (k, d.box)
        assert r * ch - 2 <= y0 < y1 <= (r + 1) * ch + 2, (k, d.box)
        assert np.allclose(d.cell, (q * cw, r * ch, (q + 1) * cw, (r + 1) * ch), atol=1)
        assert d.order == k + 1


def test_a_drawing_in_pieces_leaves_the_grid_of_the_others(four):
    # three figures and, in the fourth cell, a drawing that came apart in small pieces
    cells = cells_of([four[2], four[3], four[2], four[3]])
    ch, cw = cells[0].shape[:2]
    cells[3][:] = 255
    for k in range(4):
        cv2.circle(cells[3], (cw // 4 + (k % 2) * cw // 2, ch // 4 + (k // 2) * ch // 2),
                   ch // 10, (60, 60, 60), 2)
    page = grid(cells)
    found = figures.find_drawings(page)
    assert len(found) == 7
    quarters = {(q * cw, r * ch, (q + 1) * cw, (r + 1) * ch) for r in (0, 1) for q in (0, 1)}
    for d in found:
        assert tuple(round(v) for v in d.cell) in {tuple(round(v) for v in c) for c in quarters}
    assert [tuple(round(v) for v in d.cell[:2]) for d in found[:3]] == [(0, 0), (cw, 0), (0, ch)]


def test_own_picture_paints_out_the_neighbours(four):
    # two figures close together in one row (no even grid): each one's picture holds its
    # own ink only
    a, b = (cv2.resize(x, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA) for x in four[2:])
    h = max(a.shape[0], b.shape[0]) + 40
    page = np.full((h, a.shape[1] + b.shape[1] + 60, 3), 255, np.uint8)
    page[20:20 + a.shape[0], 20:20 + a.shape[1]] = a
    page[20:20 + b.shape[0], 40 + a.shape[1]:40 + a.shape[1] + b.shape[1]] = b
    found = figures.find_drawings(page)
    assert len(found) == 2
    for d in found:
        pic, (ox, oy) = figures.own_picture(page, d, found)
        mask, s = ink_mask(pic, max_side=max(pic.shape[:2]))
        ys, xs = np.nonzero(mask)
        x0, y0, x1, y1 = d.box
        pad = 3
        assert xs.min() + ox >= x0 - pad and xs.max() + ox <= x1 + pad, d.box
        assert ys.min() + oy >= y0 - pad and ys.max() + oy <= y1 + pad, d.box


def test_a_frame_round_a_drawing_is_its_cell_not_its_ink(four):
    small = cv2.resize(four[2], None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    h, w = small.shape[:2]
    page = np.full((h + 160, 2 * w + 200, 3), 255, np.uint8)
    for k in range(2):
        x = 40 + k * (w + 100)
        page[80:80 + h, x:x + w] = small
        cv2.rectangle(page, (x - 25, 55), (x + w + 25, 105 + h), (40, 40, 40), 3)
    found = figures.find_drawings(page)
    assert len(found) == 2
    for k, d in enumerate(found):
        x = 40 + k * (w + 100)
        assert d.frame is not None
        assert abs(d.frame[0] - (x - 26)) < 5 and abs(d.frame[2] - (x + w + 26)) < 5
        assert d.box[0] > x - 15 and d.box[2] < x + w + 15          # the ink, not the frame
        assert d.cell == d.frame


def test_specks_and_empty_pages_are_not_drawings():
    page = np.full((300, 400, 3), 255, np.uint8)
    assert figures.find_drawings(page) == []
    cv2.circle(page, (200, 150), 80, (0, 0, 0), 3)
    cv2.circle(page, (20, 20), 1, (0, 0, 0), -1)                  # a speck
    found = figures.find_drawings(page)
    assert len(found) == 1 and found[0].box[0] > 100


# ----------------------------------------------------------------------------- posing
@pytest.fixture(scope="module")
def sheet_and_alone(four, tmp_path_factory):
    """The 2x2 sheet of the four figures at a quarter size each (half width and height) posed
    with pose_figures, and each figure's cell posed alone with pose_from_image (at the size
    the sheet reads a thumbnail: ``working_picture``)."""
    from sketch2pose_addon.core import pipeline
    from sketch2pose_addon.core.keypoints import SketchNetworks
    cells = cells_of(four)
    page = grid(cells)
    nets = SketchNetworks.shared(threads=1)
    tmp = tmp_path_factory.mktemp("cells")
    sheet = pose_figures("sheet.png", image=page, networks=nets)
    alone = []
    for k, c in enumerate(cells):
        path = tmp / f"cell_{k}.png"
        own, f = figures.working_picture(c)
        cv2.imwrite(str(path), own)
        alone.append((pipeline.pose_from_image(str(path), networks=nets), f))
    return sheet, alone, cells


def test_four_figures_in_reading_order_each_as_posed_alone(sheet_and_alone):
    sheet, alone, cells = sheet_and_alone
    assert len(sheet.results) == 4 and not sheet.skipped
    ch, cw = cells[0].shape[:2]
    worst = []
    for k, (r, (a, f)) in enumerate(zip(sheet.results, alone)):
        row, col = divmod(k, 2)
        assert r.extras["figure"]["index"] == k + 1
        assert f > 1.0 and r.extras["figure"]["enlarged"] == pytest.approx(f, abs=1e-3)
        # its joints on the page: the alone joints scaled back and moved by its cell's corner
        drawn = r.keypoints[:, 2] > 0
        offset = np.array([col * cw, row * ch])
        assert np.abs(r.keypoints[drawn, :2] - a.keypoints[drawn, :2] / f - offset).max() < 1.0
        assert tuple(r.image_size) == (2 * cw, 2 * ch)
        # the fitted body projects onto its own drawing on the page
        proj = figures.projected_joints(r)
        proj_alone = figures.projected_joints(a) / f + offset
        assert np.abs(proj - proj_alone).max() < 1.0
        worst.append(float(bone_angles(r, a).max()))
    assert max(worst) <= 3.0, worst


def test_a_page_of_one_figure_is_posed_as_the_one_figure_pipeline_poses_it(four, tmp_path):
    from sketch2pose_addon.core import pipeline
    from sketch2pose_addon.core.keypoints import SketchNetworks
    page = four[2]
    assert max(page.shape[:2]) < figures.WORKING_SIDE      # a thumbnail-sized page
    path = tmp_path / "one.png"
    cv2.imwrite(str(path), page)
    nets = SketchNetworks.shared(threads=1)
    sheet = pose_figures(str(path), networks=nets)
    alone = pipeline.pose_from_image(str(path), networks=nets)
    assert len(sheet.results) == 1 and sheet.results[0].extras["figure"]["enlarged"] == 1.0
    assert np.abs(sheet.results[0].joints_3d - alone.joints_3d).max() < 1e-6
    assert np.abs(sheet.results[0].keypoints - alone.keypoints).max() < 1e-4


def test_the_result_on_the_page_is_one_fit_of_the_page(sheet_and_alone):
    # camera origin at the page's centre, and that camera puts the body on its drawing
    sheet, _, cells = sheet_and_alone
    ch, cw = cells[0].shape[:2]
    for r in sheet.results:
        cam = r.extras["camera"]
        assert np.allclose(cam["origin_px"], (cw, ch))
        drawn = r.keypoints[:, 2] > 0.3
        err = np.linalg.norm(figures.projected_joints(r)[drawn] - r.keypoints[drawn, :2], axis=1)
        size = np.ptp(r.keypoints[drawn, 1])
        assert np.median(err) < 0.1 * size


def test_sheet_picture_shows_each_skeleton_on_its_figure(sheet_and_alone, tmp_path):
    sheet, _, cells = sheet_and_alone
    page = grid(cells)
    pic = figures.sheet_picture(page, sheet)
    assert pic.shape == page.shape
    for k, colour in enumerate(figures.FIGURE_COLOURS[:4]):
        hit = np.all(np.abs(pic.astype(int) - colour) < 40, axis=2)
        ys, xs = np.nonzero(hit)
        row, col = divmod(k, 2)
        ch, cw = cells[0].shape[:2]
        assert len(xs) > 50
        assert np.median(xs) // cw == col and np.median(ys) // ch == row


# ----------------------------------------------------------------------------- the CLI
def _cli(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "sketch2pose_addon.cli", *args, *FAST],
                          capture_output=True, text=True, cwd=ROOT, timeout=timeout,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})


def test_cli_names_the_skipped_non_figure_and_keeps_plain_names(four, tmp_path):
    animal = white_paper(generated(11, figure=False))   # a sheep-like animal
    page = grid(cells_of([four[2], animal]))
    path = tmp_path / "pair.png"
    cv2.imwrite(str(path), page)
    p = _cli(str(path), "--out", str(tmp_path / "out"), "--figures", "all", "--preview")
    assert p.returncode == 0, p.stderr
    skips = [l for l in p.stderr.splitlines() if "skipped" in l]
    assert len(skips) == 1, p.stderr
    assert "pair.png" in skips[0] and "drawing 2" in skips[0] and "not a human figure" in skips[0]
    # one figure found: the plain names
    out = tmp_path / "out"
    assert (out / "pair.json").is_file() and (out / "pair.npz").is_file()
    assert not list(out.glob("pair_1.*"))
    assert (out / "pair_figures.png").is_file()
    d = json.loads((out / "pair.json").read_text())
    assert d["image"]["width"] == page.shape[1]
    xs = [v[0] for v in d["keypoints"].values() if v[2] > 0]
    assert max(xs) < page.shape[1] / 2                 # the figure in the left cell


def test_cli_numbered_files_in_reading_order_and_the_default_says_how(four, tmp_path):
    page = grid(cells_of([four[3], four[2]]))
    path = tmp_path / "row.png"
    cv2.imwrite(str(path), page)
    p = _cli(str(path), "--out", str(tmp_path / "all"), "--figures", "all")
    assert p.returncode == 0, p.stderr
    out = tmp_path / "all"
    assert sorted(f.name for f in out.glob("row*.json")) == ["row_1.json", "row_2.json"]
    assert (out / "row_2.npz").is_file() and not (out / "row.json").exists()
    centres = [np.mean([v[0] for v in json.loads((out / f"row_{k}.json").read_text())[
        "keypoints"].values() if v[2] > 0]) for k in (1, 2)]
    assert centres[0] < page.shape[1] / 2 < centres[1]
    # the default reads one figure: the page is refused or posed as one, and either way
    # says how to pose them all
    p = _cli(str(path), "--out", str(tmp_path / "one"))
    said = p.stdout + p.stderr
    assert "--figures all" in said and "2 human figures" in said, said


def test_figures_all_refuses_a_joints_file(tmp_path):
    p = _cli(str(EXAMPLES / "char1.png"), "--out", str(tmp_path), "--figures", "all",
             "--keypoints", str(EXAMPLES / "char1.annotation.json"))
    assert p.returncode == 2 and "--figures all" in p.stderr
