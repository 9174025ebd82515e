"""The sketch networks at run time: find the figure on the page, run the keypoint /
self-contact network (onnxruntime, no torch), decode, and map back to original pixels.

``SketchNetworks.shared(threads=2).detect(image_or_path) -> Detection``.

The network input is the figure's crop, letterboxed (aspect kept) into NET_H x NET_W grey,
ink = 1, paper = 0. Outputs: 18 joint heatmaps (peak ~ confidence; 1/4 resolution in the first
network, 1/2 in version 2), one self-contact probability map (1/4 resolution), one "this is a
single humanoid figure" logit and, in version 2, one "the figure faces the viewer" logit
(output ``facing``; files without it give ``Detection.facing = None``).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .heatmaps import decode_heatmaps, decode_structured
from .joint_names import KEYPOINT_NAMES
from .paths import model_file

NET_H, NET_W = 160, 128      # network input (rows, cols)
STRIDE = 4                   # heatmaps are NET_H/4 x NET_W/4
MODEL_NAME = "sketch_keypoints.onnx"
FRAME_MARGIN = 0.08          # crop margin around the ink, fraction of the box's longer side
# a page whose longer side is under this is framed on a copy enlarged to the ink mask's 384 px:
# synthetic figures of the validation clips (e2e_val40) at 125 px, PCK@0.1 0.771 -> 0.801 and
# 39 -> 40 figures found; at 180 px 0.798 -> 0.800; at 360 px enlarging cost 0.005, so no
# bigger page is enlarged (models/README.md, "Small pages")
FRAMING_MIN_SIDE = 256
FIGURE_THRESHOLD = 0.5       # is_figure when figure_confidence >= this
# Test-time zooms of the crop (with the mirrored crop: 6 network passes, one batch), chosen on
# held-out synthetic drawings (models/README.md), never on the real ones.
TEST_ZOOMS = (0.85, 1.0, 1.15)
# The page turns (degrees clockwise) the figure is also read at, one plain pass each; a turn is
# taken when its joints come out stronger (the mean of the 12 strongest peaks) than upright by
# TURN_MARGIN and reach TURN_FLOOR. Chosen on validation drawings (e2e_val40 at four turns,
# models/README.md "Figures at any turn"): margins 0.02-0.05 read the turned pages alike, and
# 0.05 keeps every real drawing in ../shared upright (the stick figure's quarter turn is 0.044
# stronger); at the floor the strongest turn of 1 % of the figures is weaker, while the
# non-human drawings there reach 0.28 at their best turn.
TURNS = (180, 90, 270)
TURN_MARGIN = 0.05
TURN_FLOOR = 0.30


def _cv2():
    import cv2
    return cv2


@dataclass
class Detection:
    """Keypoints and contacts in ORIGINAL image pixels (x right, y down).

    ``keypoints`` are named by the character's own sides: in a back view the character's left
    joints lie on the image's left. ``facing`` is the network's probability that the figure
    faces toward the viewer (chest, face toward the viewer: 1; seen from behind: 0; near 0.5
    for side views, where toward / away is ill-defined), averaged over the test-time passes;
    None when the model file has no facing output."""
    keypoints: np.ndarray                    # (18, 3): x, y, confidence in [0, 1]
    contact_heatmap: np.ndarray | None       # (H, W) float32 in [0, 1], original pixels
    figure_box: tuple                        # (x0, y0, x1, y1) the framed crop, original px
    figure_confidence: float                 # [0, 1]: one humanoid figure is drawn here
    is_figure: bool
    image_size: tuple = (0, 0)               # (width, height)
    names: tuple = field(default=KEYPOINT_NAMES)
    facing: float | None = None              # P(figure faces toward the viewer), or None
    turn: int = 0                            # degrees the page was turned (clockwise) to read it

    def keypoints_dict(self) -> dict:
        return {n: [float(x), float(y), float(c)] for n, (x, y, c) in zip(self.names, self.keypoints)}


# ----------------------------------------------------------------------------- framing
def ink_mask(image_bgr: np.ndarray, max_side: int = 384, enlarge_below: int = 0):
    """Binary mask of drawn marks (dark or coloured against the local paper colour), computed
    on a reduced copy; a picture whose longer side is under ``enlarge_below`` on a copy
    enlarged to ``max_side`` instead (the mask's opening would wipe out its one-pixel strokes).
    Returns (mask uint8 0/1 at the copy's size, scale copy/original)."""
    cv2 = _cv2()
    h, w = image_bgr.shape[:2]
    s = min(1.0, max_side / max(h, w))
    if max(h, w) < enlarge_below:
        s = max_side / max(h, w)
    if s != 1.0:
        # area averaging only where it matters (it is slow at non-integer ratios)
        small = cv2.resize(image_bgr, (max(1, round(w * s)), max(1, round(h * s))),
                           interpolation=cv2.INTER_AREA if s < 0.5 else cv2.INTER_LINEAR
                           if s < 1.0 else cv2.INTER_CUBIC)
    else:
        small = image_bgr
    if small.ndim == 2:
        small = cv2.cvtColor(small, cv2.COLOR_GRAY2BGR)
    # paper estimate: the brightest colour nearby (strokes and fills are darker than paper)
    k = max(15, int(round(max(small.shape[:2]) / 20)) | 1)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
    paper = cv2.blur(cv2.dilate(small, kernel), (k, k))
    d = cv2.subtract(paper, small)                            # darkness per channel (uint8)
    diff = cv2.max(cv2.max(d[:, :, 0], d[:, :, 1]), d[:, :, 2])
    sat = cv2.subtract(cv2.max(cv2.max(small[:, :, 0], small[:, :, 1]), small[:, :, 2]),
                       cv2.min(cv2.min(small[:, :, 0], small[:, :, 1]), small[:, :, 2]))
    psat = cv2.subtract(cv2.max(cv2.max(paper[:, :, 0], paper[:, :, 1]), paper[:, :, 2]),
                        cv2.min(cv2.min(paper[:, :, 0], paper[:, :, 1]), paper[:, :, 2]))
    score = cv2.max(diff, cv2.subtract(sat, cv2.add(psat, 10)))
    hist = np.bincount(score[::2, ::2].ravel(), minlength=256)
    med = int(np.searchsorted(np.cumsum(hist), hist.sum() / 2))
    thr = max(18, med + 10)
    mask = (score > thr).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
    return mask, s


def find_figure_box(image_bgr: np.ndarray, margin: float = FRAME_MARGIN):
    """Box (x0, y0, x1, y1) in original pixels around the main drawn figure, with margin.

    Ink is split into connected components (after joining broken strokes); the figure is the
    component with the most ink plus every component close to it (grown until stable); specks
    far from it (page noise, text at the edge, a stain) are left out. Falls back to the whole
    image when nothing is drawn. Also returns the fraction of the image covered by ink.
    """
    cv2 = _cv2()
    h, w = image_bgr.shape[:2]
    mask, s = ink_mask(image_bgr, enlarge_below=FRAMING_MIN_SIDE)
    mh, mw = mask.shape
    ink_frac = float(mask.mean())
    if mask.sum() < 10:
        return (0.0, 0.0, float(w), float(h)), ink_frac
    join = max(3, int(round(max(mh, mw) / 60)))
    joined = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (join, join)))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(joined, connectivity=8)
    if n <= 1:
        return (0.0, 0.0, float(w), float(h)), ink_frac
    ink_per = np.bincount(lab.ravel(), weights=mask.ravel().astype(np.float64), minlength=n)
    comps = [i for i in range(1, n) if ink_per[i] >= 3]
    if not comps:
        return (0.0, 0.0, float(w), float(h)), ink_frac
    main = max(comps, key=lambda i: ink_per[i])
    x, y, bw, bh = stats[main, :4]
    box = [x, y, x + bw, y + bh]
    used = {main}
    changed = True
    while changed:
        changed = False
        size = max(box[2] - box[0], box[3] - box[1])
        reach = 0.12 * size + join
        for i in comps:
            if i in used:
                continue
            cx, cy, cw, ch = stats[i, :4]
            dx = max(box[0] - (cx + cw), cx - box[2], 0)
            dy = max(box[1] - (cy + ch), cy - box[3], 0)
            if max(dx, dy) <= reach and ink_per[i] >= 0.002 * ink_per[main]:
                box = [min(box[0], cx), min(box[1], cy), max(box[2], cx + cw), max(box[3], cy + ch)]
                used.add(i)
                changed = True
    # the box of the ink itself (the joined mask is fatter by the joining radius)
    keep = np.zeros(n, bool)
    keep[list(used)] = True
    sel = keep[lab] & (mask > 0)
    ys, xs = np.nonzero(sel)
    if len(xs):
        box = [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]
    x0, y0, x1, y1 = (np.array(box, np.float64) / s)
    m = margin * max(x1 - x0, y1 - y0)
    x0, y0 = max(0.0, x0 - m), max(0.0, y0 - m)
    x1, y1 = min(float(w), x1 + m), min(float(h), y1 + m)
    return (x0, y0, x1, y1), ink_frac


def letterbox_transform(box, out_h: int = NET_H, out_w: int = NET_W):
    """2x3 affine taking original pixels to network-input pixels: the box, centred, scaled to
    fit (aspect ratio kept)."""
    x0, y0, x1, y1 = box
    bw, bh = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
    s = min(out_w / bw, out_h / bh)
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    return np.array([[s, 0.0, out_w / 2.0 - s * cx], [0.0, s, out_h / 2.0 - s * cy]], np.float64)


def turned_transform(box, turn: int, out_h: int = NET_H, out_w: int = NET_W):
    """``letterbox_transform`` of the box with the page turned ``turn`` degrees (a multiple
    of 90) clockwise about the box's centre first: a figure drawn upside down, or a page
    photographed the wrong way up, reaches the network upright."""
    if turn % 360 == 0:
        return letterbox_transform(box, out_h, out_w)
    cv2 = _cv2()
    x0, y0, x1, y1 = box
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    hw, hh = ((x1 - x0) / 2.0, (y1 - y0) / 2.0) if turn % 180 == 0 else ((y1 - y0) / 2.0, (x1 - x0) / 2.0)
    R = np.vstack([cv2.getRotationMatrix2D((cx, cy), -float(turn), 1.0), [0.0, 0.0, 1.0]])
    L = letterbox_transform((cx - hw, cy - hh, cx + hw, cy + hh), out_h, out_w)
    return L @ R


def to_network_input(image_bgr: np.ndarray, M: np.ndarray, out_h: int = NET_H,
                     out_w: int = NET_W) -> np.ndarray:
    """Warp into the network frame and normalise: float32 (out_h, out_w), ink 1, paper 0
    (grey = the darkest of the three channels)."""
    cv2 = _cv2()
    s = float(np.sqrt(abs(np.linalg.det(M[:, :2]))))       # M may turn the page too
    src = image_bgr
    if s < 0.5:  # pre-shrink big images so the warp averages instead of aliasing
        f = 2.0 * s
        src = cv2.resize(image_bgr, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        # the shrunk image's pixel d averages the original's around (d + 0.5) / f - 0.5
        M = M.copy()
        M[:, 2] += M[:, :2] @ np.full(2, 0.5 / f - 0.5)
        M[:, :2] /= f
    # darkest channel, not luminance: yellow, pink and light-skin washes on white keep their
    # contrast (luminance makes a yellow arm nearly paper-white); black ink is unchanged
    gray = cv2.min(cv2.min(src[:, :, 0], src[:, :, 1]), src[:, :, 2]) if src.ndim == 3 else src
    pad = int(np.median(np.concatenate([gray[0], gray[-1], gray[:, 0], gray[:, -1]])))
    crop = cv2.warpAffine(gray, M, (out_w, out_h), flags=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=pad)
    return normalise_gray(crop)


def normalise_gray(crop_u8: np.ndarray) -> np.ndarray:
    """uint8 grey crop -> float32 ink map: paper (robust bright level) 0, darkest ink ~1."""
    g = crop_u8.astype(np.float32)
    hi = float(np.percentile(g, 90))
    lo = min(float(g.min()), hi - 40.0)
    x = (hi - g) / max(hi - lo, 1.0)
    return np.clip(x, 0.0, 1.0)


# ----------------------------------------------------------------------------- sessions
# "One humanoid figure" = the classifier head's probability times a ramp on how sure the
# joints are (mean of the 12 strongest joint peaks). Chosen on held-out synthetic drawings
# (555 figures, 300 non-figures: animals, insects, many-armed and headless creatures, text,
# scribbles, empty pages) for the best balanced accuracy; never tuned on real drawings.
JOINT_RAMP = (0.05, 0.30)


def figure_confidence(classifier_prob: float, joint_conf: np.ndarray) -> float:
    lo, hi = JOINT_RAMP
    jc = float(np.mean(np.sort(np.asarray(joint_conf, np.float64))[-12:]))
    return float(np.clip(classifier_prob * np.clip((jc - lo) / (hi - lo), 0.0, 1.0), 0.0, 1.0))


class SketchNetworks:
    """onnxruntime sessions for the sketch networks, created once and reused."""

    _shared: dict = {}
    _lock = threading.Lock()

    def __init__(self, model_path=None, threads: int = 2):
        import onnxruntime as ort
        path = Path(model_path) if model_path is not None else model_file(MODEL_NAME)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.session = ort.InferenceSession(str(path), sess_options=opts,
                                            providers=["CPUExecutionProvider"])
        self.input_name = self.session.get_inputs()[0].name
        self.output_names = [o.name for o in self.session.get_outputs()]
        shape = self.session.get_inputs()[0].shape
        self.net_h = shape[2] if isinstance(shape[2], int) else NET_H
        self.net_w = shape[3] if isinstance(shape[3], int) else NET_W
        self.threads = threads
        self.path = path
        self.structured = True
        self.zooms = TEST_ZOOMS
        self._run_lock = threading.Lock()

    @classmethod
    def shared(cls, threads: int = 2, model_path=None) -> "SketchNetworks":
        key = (str(model_path), int(threads))
        with cls._lock:
            if key not in cls._shared:
                cls._shared[key] = cls(model_path=model_path, threads=threads)
            return cls._shared[key]

    def run_crop(self, x: np.ndarray):
        """Network on prepared input(s) (N, 1, H, W) float32 -> dict of outputs."""
        with self._run_lock:
            outs = self.session.run(None, {self.input_name: x.astype(np.float32)})
        return dict(zip(self.output_names, outs))

    @staticmethod
    def _unmirrored(a: np.ndarray, stride: float) -> np.ndarray:
        """Output maps (N, C, h, w) of the mirrored crops back on the plain crop's cells.
        Training and decoding put a joint at input pixel p in cell p / stride. The mirrored
        crop (p -> W - 1 - p) puts it in cell (W - 1 - p) / stride, which the flipped array
        holds at (p + 1 - stride) / stride: (stride - 1) / stride of a cell to the left, so
        the flipped maps are moved right by that much."""
        a = a[..., ::-1]
        d = (stride - 1.0) / stride
        if abs(d) < 1e-6:
            return np.ascontiguousarray(a)
        cv2 = _cv2()
        n, c, h, w = a.shape
        M = np.array([[1.0, 0.0, d], [0.0, 1.0, 0.0]], np.float64)
        flat = a.reshape(n * c, h, w)
        out = np.empty(flat.shape, np.float32)
        for i in range(0, n * c, 500):            # OpenCV warps at most 512 channels at once
            chunk = np.ascontiguousarray(flat[i:i + 500].transpose(1, 2, 0), dtype=np.float32)
            moved = cv2.warpAffine(chunk, M, (w, h), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REPLICATE)
            out[i:i + 500] = moved.reshape(h, w, -1).transpose(2, 0, 1)
        return out.reshape(n, c, h, w)

    def infer(self, crops: np.ndarray, flip_test: bool = True, zooms=None):
        """Network outputs for prepared crops (N, H, W) float32 ink maps, averaged over the
        test-time variants: the mirrored crop (left/right channels swapped back) and the crop
        zoomed about its centre by each factor in ``zooms`` (outputs warped back).
        Returns heatmaps (N, 18, h, w), contact probability (N, 1, h', w'), figure probability
        (N,). ``infer_all`` also gives the facing probability."""
        out = self.infer_all(crops, flip_test, zooms)
        return out["heatmaps"], out["contacts"], out["figure"]

    def infer_all(self, crops: np.ndarray, flip_test: bool = True, zooms=None) -> dict:
        """``infer``'s outputs as a dict (heatmaps, contacts, figure) plus ``facing``: (N,)
        probability that the figure faces the viewer (a mirrored drawing faces the same way),
        or None when the model has no facing output."""
        cv2 = _cv2()
        zooms = tuple(self.zooms if zooms is None else zooms)
        n, H, W = crops.shape
        views = []
        for z in zooms:
            if z == 1.0:
                views.append(crops)
                continue
            M = np.array([[z, 0, (1 - z) * W / 2], [0, z, (1 - z) * H / 2]], np.float64)
            views.append(np.stack([cv2.warpAffine(c, M, (W, H), flags=cv2.INTER_LINEAR,
                                                  borderValue=0.0) for c in crops]))
        x = np.concatenate(views)[:, None]
        if flip_test:
            x = np.concatenate([x, x[..., ::-1]])
        out = self.run_crop(np.ascontiguousarray(x, dtype=np.float32))
        hm = out["heatmaps"].astype(np.float32)
        con = out["contacts"].astype(np.float32)
        fig = 1.0 / (1.0 + np.exp(-out["figure"].astype(np.float32).reshape(-1)))
        fac = None
        if "facing" in out:
            fac = 1.0 / (1.0 + np.exp(-out["facing"].astype(np.float32).reshape(-1)))
        if flip_test:
            from .joint_names import mirror_name
            perm = [KEYPOINT_NAMES.index(mirror_name(k)) for k in KEYPOINT_NAMES]
            m = len(hm) // 2
            hm = 0.5 * (hm[:m] + self._unmirrored(hm[m:][:, perm], W / hm.shape[3]))
            con = 0.5 * (con[:m] + self._unmirrored(con[m:], W / con.shape[3]))
            fig = 0.5 * (fig[:m] + fig[m:])
            if fac is not None:
                fac = 0.5 * (fac[:m] + fac[m:])
        h, w = hm.shape[2:]
        hm_acc, con_acc = 0.0, 0.0
        for i, z in enumerate(zooms):
            hz, cz = hm[i * n:(i + 1) * n], con[i * n:(i + 1) * n]
            if z != 1.0:                       # back to the unzoomed crop's cells

                def back(a):
                    hh, ww = a.shape
                    Mc = np.array([[z, 0, (1 - z) * ww / 2], [0, z, (1 - z) * hh / 2]], np.float64)
                    return cv2.warpAffine(a, Mc, (ww, hh), borderValue=0.0,
                                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
                hz = np.stack([np.stack([back(c) for c in s]) for s in hz])
                cz = np.stack([np.stack([back(c) for c in s]) for s in cz])
            hm_acc = hm_acc + hz
            con_acc = con_acc + cz
        fig = fig.reshape(len(zooms), n).mean(0)
        if fac is not None:
            fac = fac.reshape(len(zooms), n).mean(0)
        return dict(heatmaps=hm_acc / len(zooms), contacts=con_acc / len(zooms), figure=fig, facing=fac)

    def read_figure(self, img: np.ndarray, box=None, flip_test: bool = True, turn: int = 0):
        """``infer_all``'s outputs for the figure of a BGR image (framed by ``find_figure_box``
        unless ``box`` is given, the page turned ``turn`` degrees clockwise), the 2x3 transform
        from image pixels to the network input, and the box."""
        if box is None:
            box, _ = find_figure_box(img)
        M = turned_transform(box, turn, self.net_h, self.net_w)
        x = to_network_input(img, M, self.net_h, self.net_w)[None]
        return self.infer_all(x, flip_test), M, box

    def turn_scores(self, img: np.ndarray, box=None, turns=(0,) + TURNS) -> np.ndarray:
        """How strongly one plain pass (no zoom, no mirror) finds the joints with the page
        turned by each of ``turns``: the mean of the 12 strongest joint peaks, (len(turns),)."""
        if box is None:
            box, _ = find_figure_box(img)
        x = np.stack([to_network_input(img, turned_transform(box, t, self.net_h, self.net_w),
                                       self.net_h, self.net_w) for t in turns])[:, None]
        hm = self.run_crop(x)["heatmaps"]
        peaks = hm.reshape(len(turns), hm.shape[1], -1).max(axis=2)
        return np.sort(peaks, axis=1)[:, -12:].mean(axis=1)

    def detect(self, image, box=None, flip_test: bool = True, turns: bool = True) -> Detection:
        """Keypoints (18, 3), contact heatmap and figure confidence for one image (a BGR array
        or a path). ``box`` (x0, y0, x1, y1) skips the automatic figure framing. With
        ``turns``, one plain pass reads the figure with the page upright and turned by a half
        and by either quarter turn, and the figure is read at the turn whose joints come out
        strongest (a handstand, a figure lying down, a page photographed the wrong way up):
        by ``TURN_MARGIN`` over the upright reading and at least ``TURN_FLOOR``."""
        from .image_io import load_image, to_bgr
        if isinstance(image, (str, Path)):
            img = load_image(image)
        else:
            img = to_bgr(image)
        turn = 0
        if turns:
            if box is None:
                box, _ = find_figure_box(img)
            scores = self.turn_scores(img, box)
            k = int(np.argmax(scores))
            if k and scores[k] > scores[0] + TURN_MARGIN and scores[k] >= TURN_FLOOR:
                turn = ((0,) + TURNS)[k]
        return self._detect_turned(img, box, flip_test, turn)

    def _detect_turned(self, img, box, flip_test: bool, turn: int) -> Detection:
        h, w = img.shape[:2]
        res, M, box = self.read_figure(img, box, flip_test, turn)
        hm, con, figc = res["heatmaps"][0], res["contacts"][0], float(res["figure"][0])
        facing = None if res["facing"] is None else float(res["facing"][0])
        kp = decode_structured(hm) if self.structured else decode_heatmaps(hm)
        stride_y = self.net_h / hm.shape[1]
        stride_x = self.net_w / hm.shape[2]
        inv = _cv2().invertAffineTransform(M)
        pts = np.stack([kp[:, 0] * stride_x, kp[:, 1] * stride_y, np.ones(len(kp))], axis=1)
        xy = pts @ inv.T
        conf = np.clip(kp[:, 2], 0.0, 1.0)
        keypoints = np.concatenate([xy, conf[:, None]], axis=1).astype(np.float32)
        # contact map back to original pixels in one warp: original pixel q is crop pixel
        # M q, which is contact cell M q / stride (the convention of the joints above)
        cv2 = _cv2()
        to_cells = M / np.array([[self.net_w / con.shape[2]], [self.net_h / con.shape[1]]])
        contact = cv2.warpAffine(con[0], to_cells, (w, h),
                                 flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        figure_conf = figure_confidence(figc, conf)
        return Detection(keypoints=keypoints, contact_heatmap=contact.astype(np.float32),
                         figure_box=tuple(float(v) for v in box), figure_confidence=figure_conf,
                         is_figure=bool(figure_conf >= FIGURE_THRESHOLD), image_size=(w, h),
                         facing=facing, turn=turn)


def require_figure(det: Detection, name: str = "image") -> Detection:
    """Raise InputError when the detection does not look like one drawn humanoid figure."""
    if not det.is_figure:
        raise InputError(f"{name}: no single human figure found in the drawing "
                         f"(confidence {det.figure_confidence:.2f})")
    return det
