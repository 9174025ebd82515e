"""Sketch networks: synthetic labels, the committed ONNX network on a real drawing, figure
framing on a big page, image loading errors, and "no figure" on a blank page."""
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from sketch2pose_addon.core.errors import InputError
from sketch2pose_addon.core.image_io import load_image
from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES
from sketch2pose_addon.core.keypoints import (NET_H, NET_W, SketchNetworks, find_figure_box,
                                              letterbox_transform)

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "sketch2pose_addon" / "examples" / "char1.png"
MODEL = ROOT / "models" / "sketch_keypoints.onnx"
# the shared data beside the checkout (``../shared``, see README): the synthetic-drawing tests
# read the CMU poses there and fail, not skip, without them
MOCAP = ROOT.parent / "shared" / "data" / "mocap" / "cmu_poses.npz"
KI = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
EVAL = ["head", "neck", "pelvis", "left_shoulder", "left_elbow", "left_wrist", "right_shoulder",
        "right_elbow", "right_wrist", "left_hip", "left_knee", "left_ankle", "right_hip",
        "right_knee", "right_ankle"]


@pytest.fixture(scope="module")
def nets():
    cv2.setNumThreads(1)
    return SketchNetworks.shared(threads=1)


def _annotation():
    kp = json.loads((ROOT / "sketch2pose_addon" / "examples" / "char1.annotation.json").read_text())["keypoints"]
    return {k: np.array(kp[k], float) for k in EVAL}


def _pck(pred, gt, thr=0.1):
    pts = np.array(list(gt.values()))
    ref = max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]))
    hits = [np.hypot(*(pred[KI[k], :2] - v)) <= thr * ref for k, v in gt.items()]
    return float(np.mean(hits))


def _require_mocap():
    assert MOCAP.exists(), f"{MOCAP}: the shared CMU poses (../shared beside the checkout)"


def test_generator_labels_lie_on_the_drawn_figure():
    _require_mocap()
    from models.synth.generate import Generator
    g = Generator(split="heldout", seed=7, neg_p=0.0)
    checked = 0
    near = []
    for _ in range(12):
        s = g.sample()
        img, kps = s["image"], s["kps"]
        assert img.shape == (NET_H, NET_W) and img.dtype == np.uint8
        # ink: darker than the paper (the median) by half the drawing's own contrast (its
        # darkest 200 pixels), at most 60: a drawing in dark ink keeps the threshold of 60, a
        # pale watercolour wash ("fill_only" style, darkest pixels about 40-50 over paper at
        # 5-10) is measured against its own tone instead of vanishing
        paper = float(np.median(img))
        darkest = float(np.sort(img, axis=None)[-200])
        assert darkest - paper >= 25, "a figure sample must contain ink"   # blank paper: <= 20
        ink = img > min(60.0, paper + 0.5 * (darkest - paper))
        ys, xs = np.nonzero(ink)
        assert len(xs) > 50, "a figure sample must contain ink"
        drawn = kps[:, 2] > 0
        if drawn.sum() < 6:
            continue
        checked += 1
        x0, x1, y0, y1 = xs.min(), xs.max(), ys.min(), ys.max()
        m = 0.06 * max(x1 - x0, y1 - y0) + 2
        # every drawn joint lies within the drawing's extent ...
        assert np.all(kps[drawn, 0] >= x0 - m) and np.all(kps[drawn, 0] <= x1 + m)
        assert np.all(kps[drawn, 1] >= y0 - m) and np.all(kps[drawn, 1] <= y1 + m)
        # ... and has ink close by (inside a limb outline, on a stick)
        r = 0.12 * max(x1 - x0, y1 - y0)
        dist = cv2.distanceTransform((~ink).astype(np.uint8), cv2.DIST_L2, 3)
        for x, y, f in kps[drawn]:
            xi, yi = int(np.clip(x, 0, NET_W - 1)), int(np.clip(y, 0, NET_H - 1))
            near.append(dist[yi, xi] <= r)
        for x, y in s["contacts"][:s["ncontacts"]]:
            assert x0 - m <= x <= x1 + m and y0 - m <= y <= y1 + m
    assert checked >= 6
    assert np.mean(near) > 0.95


def _sphere():
    """A 121 px canvas with a sphere of radius 50 px: (H, W, yy, xx, inside, depth, label)."""
    H = W = 121
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    r2 = 50.0 ** 2 - (xx - 60) ** 2 - (yy - 60) ** 2
    inside = r2 > 0
    depth = np.where(inside, np.sqrt(np.maximum(r2, 0)), -np.inf).astype(np.float32)
    label = np.where(inside, 0, -1).astype(np.int16)
    return H, W, yy, xx, inside, depth, label


def _light_of(seed):
    """The light ``drawing.lambert`` draws first from ``default_rng(seed)``."""
    probe = np.random.default_rng(seed)
    probe.uniform(1.0, 2.5)
    return np.array([probe.uniform(-1, 1), probe.uniform(-1.0, 0.3), probe.uniform(0.2, 1.0)])


def test_shaded_style_is_lit_from_the_light_side():
    """A value sketch's tone (``drawing.shade``) on a sphere: nothing off the figure, darker on
    the side turned away from the light than on the side facing it."""
    from models.synth import drawing as D
    H, W, yy, xx, inside, depth, label = _sphere()
    lit_more = 0
    for seed in range(12):
        rng = np.random.default_rng(seed)
        light = _light_of(seed)
        a = D.shade(depth, label, rng)
        assert a.shape == (H, W) and a.min() >= 0 and a.max() <= 1
        ring = ~cv2.dilate(inside.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
        ground = yy > 88                         # a cast shadow may lie about its lowest point
        assert a[ring & ~ground].max() < 0.02
        d = light[:2] / (np.linalg.norm(light[:2]) + 1e-9) * 30
        toward = a[int(60 + d[1]), int(60 + d[0])]
        away = a[int(60 - d[1]), int(60 - d[0])]
        lit_more += away > toward + 0.05
    assert lit_more >= 9


def test_hatched_style_hatches_the_side_away_from_the_light():
    """A pen drawing's hatching (``drawing.hatch_shading``) on a sphere: ink only on the figure,
    more of it on the side turned away from the light than on the side facing it."""
    from models.synth import drawing as D
    H, W, yy, xx, inside, depth, label = _sphere()
    darker_away = 0
    for seed in range(12):
        rng = np.random.default_rng(seed)
        light = _light_of(seed)
        layer = np.zeros((H, W), np.uint8)
        D.hatch_shading(layer, depth, label, rng, 1.0, 200, 1)
        assert layer[~inside].max() == 0 and layer.max() > 0
        d = light[:2] / (np.linalg.norm(light[:2]) + 1e-9)
        side = (xx - 60) * d[0] + (yy - 60) * d[1]     # > 0: toward the light in the image
        toward = layer[inside & (side > 15)].mean()
        away = layer[inside & (side < -15)].mean()
        darker_away += away > toward
    assert darker_away >= 10


def test_style_mix_shares():
    from models.synth.generate import STYLE_P, STYLES, style_mix
    assert style_mix("default") == STYLE_P and STYLE_P[STYLES.index("shaded")] == 0.0
    assert STYLE_P[STYLES.index("hatched")] == 0.0 == style_mix("shaded=0.25")[STYLES.index("hatched")]
    only = style_mix("shaded")
    assert only[STYLES.index("shaded")] == 1.0 and sum(only) == 1.0
    mix = style_mix("shaded=0.25")
    assert abs(sum(mix) - 1) < 1e-9 and mix[STYLES.index("shaded")] == 0.25
    c, f = STYLES.index("contour"), STYLES.index("filled")
    assert abs(mix[c] / mix[f] - STYLE_P[c] / STYLE_P[f]) < 1e-9
    with pytest.raises(ValueError, match="unknown style"):
        style_mix("oils")
    with pytest.raises(ValueError, match="add up"):
        style_mix("shaded=0.7,stick=0.6")


def test_exported_test_set_marks_the_cartoon_figures(tmp_path):
    """The end-to-end test sets say which primitive figures have cartoon proportions (the
    torso-tilt rows of ``tests/bench/bench_end_to_end.py``), and those are the distorted ones."""
    _require_mocap()
    from models.synth.generate import export_testset
    export_testset(tmp_path, n=16, seed=7, split="heldout", views="uniform", mesh_p=0.0)
    lab = np.load(tmp_path / "labels.npz")
    cartoon = lab["cartoon"].astype(bool)
    assert cartoon.shape == (16,) and 0 < cartoon.sum() < 16
    j = lab["joints3d"]
    legs = (np.linalg.norm(j[:, KI["left_hip"]] - j[:, KI["left_knee"]], axis=1)
            + np.linalg.norm(j[:, KI["left_knee"]] - j[:, KI["left_ankle"]], axis=1))
    ratio = legs / np.linalg.norm(j[:, KI["neck"]] - j[:, KI["pelvis"]], axis=1)
    assert np.ptp(ratio[cartoon]) > 2 * np.ptp(ratio[~cartoon])


def test_generator_negatives_have_no_joints():
    _require_mocap()
    from models.synth.generate import Generator
    g = Generator(split="heldout", seed=3, neg_p=1.0)
    for _ in range(4):
        s = g.sample()
        assert s["is_figure"] == 0 and np.all(s["kps"][:, 2] == 0) and s["ncontacts"] == 0


def test_onnx_network_on_bundled_example(nets):
    det = nets.detect(EXAMPLE)
    img = load_image(EXAMPLE)
    assert det.keypoints.shape == (18, 3)
    assert det.image_size == (img.shape[1], img.shape[0])
    assert det.contact_heatmap.shape == img.shape[:2]
    assert det.is_figure and det.figure_confidence >= 0.5
    assert _pck(det.keypoints, _annotation()) >= 0.6


def test_test_time_zooms_map_back_onto_the_unzoomed_crop(nets):
    # each zoomed pass is warped back into the unzoomed crop's heatmap cells: the joints it
    # finds land where the plain pass finds them, with no radial shift (a missing or wrong
    # warp moves a joint r cells from the centre by (z - 1) r, ~2-4 cells of a 40-row map
    # here); the network itself reads the zoomed crops up to about one such cell apart
    from sketch2pose_addon.core.heatmaps import DECODE_ROWS, decode_heatmaps
    from sketch2pose_addon.core.keypoints import to_network_input
    img = load_image(EXAMPLE)
    x = to_network_input(img, letterbox_transform(find_figure_box(img)[0]))[None]
    ref = decode_heatmaps(nets.infer(x, False, (1.0,))[0][0])
    for z in (0.85, 1.15):
        hm, con, fig = nets.infer(x, False, (z,))
        # heatmaps at 1/4 (first network) or 1/2 resolution (version 2); contacts at 1/4
        assert hm.shape[1] == 18 and hm.shape[2:] in ((NET_H // 4, NET_W // 4), (NET_H // 2, NET_W // 2))
        assert con.shape[1:] == (1, NET_H // 4, NET_W // 4)
        q = DECODE_ROWS / hm.shape[2]    # map cells -> cells of a 40-row map (figure's scale)
        diff = (decode_heatmaps(hm[0])[:, :2] - ref[:, :2]) * q
        r = (ref[:, :2] - np.array([hm.shape[3], hm.shape[2]]) / 2) * q
        radial = (diff * r).sum(1) / np.maximum(np.linalg.norm(r, axis=1), 1e-6)
        assert abs(np.median(radial)) < 0.75, (z, radial)
        assert np.median(np.hypot(*diff.T)) < 1.5, (z, diff)


def test_a_small_page_drawn_in_one_pixel_lines_is_framed_round_its_figure():
    """A thumbnail page (under ``FRAMING_MIN_SIDE``) is framed on an enlarged copy: its
    one-pixel strokes survive the ink mask's opening, so the box holds the whole figure."""
    from sketch2pose_addon.core import keypoints
    page = np.full((150, 110, 3), 255, np.uint8)
    pts = {"head": (55, 20), "neck": (55, 35), "pelvis": (55, 80), "lh": (40, 135),
           "rh": (72, 135), "la": (25, 60), "ra": (88, 55)}
    for a, b in (("head", "neck"), ("neck", "pelvis"), ("pelvis", "lh"), ("pelvis", "rh"),
                 ("neck", "la"), ("neck", "ra")):
        cv2.line(page, pts[a], pts[b], (40, 40, 40), 1)
    cv2.circle(page, pts["head"], 9, (40, 40, 40), 1)
    (x0, y0, x1, y1), ink = find_figure_box(page)
    assert ink > 0                 # framed on the page at its size, its mask held no ink
    assert x0 <= 26 and x1 >= 87 and y0 <= 12 and y1 >= 134, (x0, y0, x1, y1)
    assert x0 > 5 and x1 < 105, (x0, x1)                       # the figure, not the page
    mask, s = keypoints.ink_mask(page, enlarge_below=keypoints.FRAMING_MIN_SIDE)
    assert s > 1 and max(mask.shape) == 384 and mask.sum() > 0


def test_framing_maps_back_to_original_pixels(nets):
    img = load_image(EXAMPLE)
    s = 0.45
    small = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    page = np.full((1800, 2400, 3), 250, np.uint8)
    ox, oy = 1500, 900
    page[oy:oy + small.shape[0], ox:ox + small.shape[1]] = small
    box, _ = find_figure_box(page)
    x0, y0, x1, y1 = box
    h, w = small.shape[:2]
    assert x0 <= ox + 0.1 * w and y0 <= oy + 0.1 * h
    assert x1 >= ox + 0.9 * w and y1 >= oy + 0.9 * h
    assert (x1 - x0) * (y1 - y0) < 1.5 * w * h
    det = nets.detect(page)
    gt = {k: v * s + (ox, oy) for k, v in _annotation().items()}
    assert _pck(det.keypoints, gt) >= 0.6
    assert det.is_figure
    # the letterbox maps the box centre to the input centre and keeps the aspect ratio
    M = letterbox_transform(box)
    c = M @ np.array([(x0 + x1) / 2, (y0 + y1) / 2, 1.0])
    assert np.allclose(c, (NET_W / 2, NET_H / 2)) and abs(M[0, 0] - M[1, 1]) < 1e-9


def test_bad_images_raise_input_error(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_image(tmp_path / "missing.png")
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        load_image(empty)
    corrupt = tmp_path / "corrupt.png"
    corrupt.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 8)
    with pytest.raises(InputError, match="not a readable image"):
        load_image(corrupt)
    flat = tmp_path / "flat.png"
    cv2.imwrite(str(flat), np.full((300, 200, 3), 255, np.uint8))
    with pytest.raises(InputError, match="empty"):
        load_image(flat)
    # a PNG whose header claims 20000 x 20000 pixels is refused before decoding
    ok, buf = cv2.imencode(".png", np.zeros((32, 32), np.uint8))
    data = bytearray(buf.tobytes())
    data[16:20] = (20000).to_bytes(4, "big")
    data[20:24] = (20000).to_bytes(4, "big")
    huge = tmp_path / "huge.png"
    huge.write_bytes(bytes(data))
    with pytest.raises(InputError, match="too large"):
        load_image(huge)


def test_transparent_png_is_composited_on_white(tmp_path):
    rgba = np.zeros((64, 64, 4), np.uint8)
    rgba[20:40, 20:40] = (0, 0, 0, 255)
    p = tmp_path / "alpha.png"
    cv2.imwrite(str(p), rgba)
    img = load_image(p)
    assert img.shape == (64, 64, 3)
    assert img[0, 0].tolist() == [255, 255, 255] and img[30, 30].tolist() == [0, 0, 0]


def test_blank_page_is_not_a_figure(nets):
    rng = np.random.default_rng(0)
    page = np.full((900, 700, 3), 238, np.float32)
    page += rng.normal(0, 3, size=page.shape)
    yy = np.arange(900, dtype=np.float32)[:, None, None]
    page *= 1 - 0.08 * yy / 900            # uneven light of a photographed page
    det = nets.detect(np.clip(page, 0, 255).astype(np.uint8))
    assert not det.is_figure and det.figure_confidence < 0.5


def test_contact_refiner_leaves_the_keypoints_alone():
    # the second-stage contact head only replaces the contact map: same trunk weights give
    # the same joint heatmaps and figure logit with and without it
    import torch
    from models.sketchnet import SketchNet
    torch.manual_seed(0)
    torch.set_num_threads(1)
    plain = SketchNet(width=0.5).eval()
    refined = SketchNet(width=0.5, contact_refiner=True).eval()
    missing, unexpected = refined.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and missing and all(k.startswith("refiner.") for k in missing)
    x = torch.rand(2, 1, NET_H, NET_W)
    with torch.no_grad():
        h0, c0, f0 = plain(x)
        h1, c1, f1 = refined(x)
    assert torch.equal(h0, h1) and torch.equal(f0, f1)
    assert c1.shape == c0.shape == (2, 1, NET_H // 4, NET_W // 4)
    assert not torch.allclose(c0, c1)


def test_structured_decoding_gives_the_same_joints_at_any_heatmap_resolution():
    # the same drawn joints as Gaussians on 40 x 32 and on 80 x 64 maps decode to the same
    # crop pixels, and a wrist map firing on both hands still gives each wrist its own hand
    from sketch2pose_addon.core.heatmaps import decode_structured
    rng = np.random.default_rng(1)
    pts = rng.uniform((20, 20), (NET_W - 20, NET_H - 20), size=(18, 2))
    pts[KI["left_wrist"]], pts[KI["right_wrist"]] = (30.0, 60.0), (100.0, 64.0)
    pts[KI["left_elbow"]], pts[KI["right_elbow"]] = (36.0, 48.0), (94.0, 50.0)
    out = {}
    for stride in (4, 2):
        h, w = NET_H // stride, NET_W // stride
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        g = lambda p: np.exp(-((xx - p[0] / stride) ** 2 + (yy - p[1] / stride) ** 2) / (2 * (6.0 / stride) ** 2))  # noqa: E731
        hm = np.stack([g(p) for p in pts])
        for side, other in (("left_wrist", "right_wrist"), ("right_wrist", "left_wrist")):
            hm[KI[side]] = np.maximum(hm[KI[side]], 0.9 * g(pts[KI[other]]))
        out[stride] = decode_structured(hm.astype(np.float32))[:, :2] * stride
    assert np.abs(out[4] - pts).max() < 0.8 and np.abs(out[2] - pts).max() < 0.8
    assert np.hypot(*(out[4][KI["left_wrist"]] - out[4][KI["right_wrist"]])) > 40


def _sampling_network(path, hm_stride=2, contact_stride=4):
    """A stand-in ONNX file with the sketch network's outputs, each the input sampled on the
    training convention (input pixel p is cell p / stride: Resize, "asymmetric"), the same
    map for every joint: the test-time passes' geometry can then be checked exactly."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    def scales(name, s):
        return numpy_helper.from_array(np.array([1, 1, 1 / s, 1 / s], np.float32), name)
    nodes = [helper.make_node("Resize", ["image", "", "s_hm"], ["one"], mode="linear",
                              coordinate_transformation_mode="asymmetric"),
             helper.make_node("Tile", ["one", "reps"], ["heatmaps"]),
             helper.make_node("Resize", ["image", "", "s_con"], ["contacts"], mode="linear",
                              coordinate_transformation_mode="asymmetric"),
             helper.make_node("ReduceMean", ["image"], ["mean"], axes=[1, 2, 3], keepdims=1),
             helper.make_node("Flatten", ["mean"], ["figure"], axis=1)]
    inits = [scales("s_hm", hm_stride), scales("s_con", contact_stride),
             numpy_helper.from_array(np.array([1, 18, 1, 1], np.int64), "reps")]
    out = lambda n, c, s: helper.make_tensor_value_info(  # noqa: E731
        n, TensorProto.FLOAT, ["n", c, NET_H // s, NET_W // s])
    graph = helper.make_graph(
        nodes, "sampler", [helper.make_tensor_value_info("image", TensorProto.FLOAT,
                                                         ["n", 1, NET_H, NET_W])],
        [out("heatmaps", 18, hm_stride), out("contacts", 1, contact_stride),
         helper.make_tensor_value_info("figure", TensorProto.FLOAT, ["n", 1])], inits)
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)]), str(path))
    return path


@pytest.mark.parametrize("hm_stride", [2, 4])
def test_mirrored_pass_lands_where_the_plain_pass_does(tmp_path, hm_stride):
    # the mirrored crop's maps, flipped back, must sit on the plain crop's cells: flipping
    # the map as a plain array leaves the mirrored pass (stride - 1) / stride of a cell to
    # the left (half of it in the averaged map: a bias of every joint's x)
    from sketch2pose_addon.core.heatmaps import decode_heatmaps
    nets = SketchNetworks(_sampling_network(tmp_path / "s.onnx", hm_stride), threads=1)
    yy, xx = np.mgrid[0:NET_H, 0:NET_W].astype(np.float32)
    for x0, y0 in [(41.3, 97.6), (88.8, 20.2), (12.5, 140.0)]:   # off the centre and the grid
        crop = np.exp(-((xx - x0) ** 2 + (yy - y0) ** 2) / (2 * 5.0 ** 2))[None]
        plain, plain_con, _ = nets.infer(crop, False, (1.0,))
        both, both_con, _ = nets.infer(crop, True, (1.0,))
        assert np.abs(both - plain).max() < 0.1 * plain.max()     # interpolated back
        xs_plain = decode_heatmaps(plain[0])[:, 0] * hm_stride
        xs_both = decode_heatmaps(both[0])[:, 0] * hm_stride
        assert np.abs(xs_both - xs_plain).max() < 0.15
        assert np.abs(xs_both - x0).max() < 0.5
        # the contact map (stride 4): its centre of mass stays put
        cx = lambda m: float((m * xx[::4, ::4]).sum() / m.sum())  # noqa: E731
        assert abs(cx(both_con[0, 0] ** 4) - cx(plain_con[0, 0] ** 4)) < 0.15


def test_contact_map_lands_on_the_drawing_in_original_pixels(tmp_path):
    # the contact map comes back onto the drawing's own pixels where the ink is: two dots
    # framed in one box on a big page (the crop shrinks it ~5x, so a slip of 0.375 cell of
    # the 1/4-resolution map moves it ~7 px); the stand-in network's contact map is the
    # crop's ink sampled on the training convention
    nets = SketchNetworks(_sampling_network(tmp_path / "s.onnx"), threads=1)
    page = np.full((900, 1200, 3), 255, np.uint8)
    dots = [(301.0, 203.0), (806.0, 694.0)]
    for x, y in dots:
        cv2.circle(page, (int(x), int(y)), 28, (0, 0, 0), -1, lineType=cv2.LINE_AA)
    det = nets.detect(page, box=(180.0, 90.0, 930.0, 810.0), flip_test=False)
    cm = det.contact_heatmap
    yy, xx = np.mgrid[0:cm.shape[0], 0:cm.shape[1]]
    for x, y in dots:
        win = (np.abs(xx - x) < 70) & (np.abs(yy - y) < 70)
        m = np.where(win, cm, 0.0)
        assert m.sum() > 0
        cx, cy = (m * xx).sum() / m.sum(), (m * yy).sum() / m.sum()
        assert abs(cx - x) < 3.5 and abs(cy - y) < 3.5, (cx, cy, x, y)


def test_facing_label_follows_the_torso():
    # the generator's facing label: +1 for a chest turned to the viewer, -1 from behind,
    # about 0 in profile (body frame: +X the character's left, +Y up, +Z forward)
    from models.synth.generate import torso_facing
    from models.synth.poses import rodrigues
    L = np.zeros((18, 3))
    for side, x in (("left", 0.18), ("right", -0.18)):
        L[KI[f"{side}_shoulder"]] = (x, 1.45, 0.0)
        L[KI[f"{side}_hip"]] = (0.5 * x, 0.95, 0.0)
    L[KI["neck"]], L[KI["pelvis"]] = (0, 1.5, 0), (0, 1.0, 0)
    assert torso_facing(L, np.eye(3)) > 0.99
    assert torso_facing(L, rodrigues([0, 1, 0], np.pi)) < -0.99
    assert abs(torso_facing(L, rodrigues([0, 1, 0], np.pi / 2))) < 1e-6


def test_network_recovered_from_the_onnx_file_reproduces_it():
    # models/recover_from_onnx.py: torch weights back from the exported file (folded batch
    # norms), the starting point for fine-tuning without the original checkpoints
    import torch
    from models.recover_from_onnx import check_against_onnx, recover
    torch.set_num_threads(1)
    net = recover(MODEL)
    x = np.random.default_rng(0).random((2, 1, NET_H, NET_W), dtype=np.float32)
    x[1] = (x[1] > 0.93)
    assert check_against_onnx(net, MODEL, x) < 1e-4


def test_phone_photo_exif_orientation_is_applied(tmp_path):
    """A JPEG whose EXIF says "rotate" (phone photos): loaded the way it is shown, for each of
    the 8 orientations and both byte orders (OpenCV's own EXIF-aware decoder as reference)."""
    from sketch2pose_addon.core.image_io import exif_orientation
    ok, buf = cv2.imencode(".jpg", cv2.imread(str(EXAMPLE)), [cv2.IMWRITE_JPEG_QUALITY, 95])
    jpg = buf.tobytes()
    for v in range(1, 9):
        for order, o in (("MM", "big"), ("II", "little")):
            tiff = (order.encode() + (42).to_bytes(2, o) + (8).to_bytes(4, o) + (1).to_bytes(2, o)
                    + (0x0112).to_bytes(2, o) + (3).to_bytes(2, o) + (1).to_bytes(4, o)
                    + v.to_bytes(2, o) + bytes(2) + bytes(4))
            app1 = b"Exif\0\0" + tiff
            data = jpg[:2] + b"\xff\xe1" + (len(app1) + 2).to_bytes(2, "big") + app1 + jpg[2:]
            assert exif_orientation(data) == v
            path = tmp_path / f"photo_{v}_{order}.jpg"
            path.write_bytes(data)
            shown = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            img = load_image(path)
            assert img.shape == shown.shape, (v, order)
            assert np.abs(img.astype(int) - shown).max() <= 1, (v, order)
    assert exif_orientation(jpg) == 1 and exif_orientation(b"\x89PNG") == 1


def test_detection_reports_which_way_the_figure_faces(nets):
    # the committed network has a facing output: the bundled example is drawn from the front;
    # its mirror image faces the same way (the flip test averages both)
    det = nets.detect(EXAMPLE)
    assert "facing" in nets.output_names, "the committed network has no facing output"
    assert det.facing is not None and 0.0 <= det.facing <= 1.0
    assert det.facing > 0.5
    mirrored = nets.detect(load_image(EXAMPLE)[:, ::-1].copy())
    assert abs(mirrored.facing - det.facing) < 0.15
