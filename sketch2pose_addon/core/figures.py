"""A sheet of several figures: find each drawing on the page, keep the human figures, pose
each one as if it were drawn alone, in reading order.

``find_drawings(image) -> [Drawing]`` splits the page's ink into separate drawings (OpenCV
connected components, parts of one drawing grouped by distance) in reading order: rows top to
bottom, then left to right. ``sheet.pose_figures(image_path, options) -> SheetResult`` reads
each drawing with the sketch networks, skips the ones that are not one human figure (text,
scribbles, animals: each skip in ``SheetResult.skipped`` with its reason) and fits the others.

A figure is read and fitted on a picture of its own (``own_picture``, ``working_picture``):
its cell of the page (the frame drawn round it, the cell of an even grid over the page, or the
page halfway to its neighbours) with the ink of every other drawing painted out, a thumbnail
enlarged to the framing's working size, so it is framed, read and fitted the way it would be if
it were drawn alone on that picture. ``sheet.on_page`` then moves the result onto the page:
joints, contacts and camera in the page's pixels, the body where that camera puts it, so figure
k stands where it is drawn.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SHEET_MASK_SIDE = 640     # the page's ink is split into drawings on a copy this size
JOIN_FRACTION = 1 / 160   # strokes closer than this fraction of the page join (one component)
REACH = 0.12              # a part joins a drawing within this fraction of the drawing's size
BIG_PART = 0.4            # ... unless it is this share of the drawing's size and, joined,
GROWTH = 1.6              # ... it would make the drawing this many times bigger: a neighbour
MIN_SIZE = 0.2            # drawings smaller than this share of the biggest's size are specks
MIN_INK = 0.01            # ... and so are those with less than this share of its ink
FIGURE_SIZED = 0.3        # a page posed as one figure is read for more figures when it holds
#                           two drawings this share of the biggest's size or more
WORKING_SIDE = 384        # a smaller own picture is enlarged to this longer side
GRID_MAIN = 0.5           # the grid is fitted to the drawings this share of the biggest's size
GRID_SLACK = 0.02         # a drawing may cross its grid cell's edge by this share of the cell
FRAME_BAND = 0.08         # a frame's ink lies within this share of its box's side of its edges
FRAME_INSIDE = 0.1        # ... with at most this share of its ink further in
FRAME_SIDES = 0.7         # ... and covers this share of each of its four sides


def _cv2():
    import cv2
    return cv2


@dataclass
class Drawing:
    """One separate drawing on the page (original pixels)."""
    box: tuple                   # (x0, y0, x1, y1) of its ink
    ink: float                   # share of the page's ink it holds
    mask: np.ndarray = field(repr=False, default=None)   # uint8 (H, W) 1 = its ink, page size
    order: int = 0               # 1-based place in reading order among the drawings
    frame: tuple | None = None   # (x0, y0, x1, y1) of a frame round it, if any
    frame_mask: np.ndarray | None = field(repr=False, default=None)   # the frame's ink
    cell: tuple | None = None    # (x0, y0, x1, y1) of the part of the page that is its own

    def where(self) -> str:
        x0, y0, x1, y1 = (int(round(v)) for v in self.box)
        return f"x {x0}-{x1}, y {y0}-{y1} px"


@dataclass
class Skip:
    """A drawing that was not posed, and why."""
    drawing: Drawing
    reason: str
    confidence: float | None = None

    def message(self, name: str = "image") -> str:
        conf = "" if self.confidence is None else f" (confidence {self.confidence:.2f})"
        return (f"{name}: skipped drawing {self.drawing.order} ({self.drawing.where()}): "
                f"{self.reason}{conf}")


@dataclass
class SheetResult:
    """The figures posed on one page, in reading order, and the drawings skipped
    (``sheet.pose_figures``)."""
    results: list                # PoseResult per human figure, in reading order
    skipped: list                # Skip per drawing not posed
    drawings: list               # every Drawing found, in reading order
    image_size: tuple = (0, 0)   # (width, height) of the page


# ----------------------------------------------------------------------------- the drawings
def _components(image_bgr: np.ndarray):
    """Ink mask of the page (reduced copy), its components after joining broken strokes and
    their stats. Returns (mask, labels, stats, ink per label, scale, join radius)."""
    from .keypoints import ink_mask
    cv2 = _cv2()
    mask, s = ink_mask(image_bgr, max_side=SHEET_MASK_SIDE)
    mh, mw = mask.shape
    join = max(3, int(round(max(mh, mw) * JOIN_FRACTION)))
    joined = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (join, join)))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(joined, connectivity=8)
    ink = np.bincount(lab.ravel(), weights=mask.ravel().astype(np.float64), minlength=n)
    return mask, lab, stats, ink, s, join


def _gap(a, b) -> float:
    """Distance between two boxes (x0, y0, x1, y1), 0 when they overlap."""
    dx = max(a[0] - b[2], b[0] - a[2], 0)
    dy = max(a[1] - b[3], b[1] - a[3], 0)
    return float(max(dx, dy))


def _size(b) -> float:
    return float(max(b[2] - b[0], b[3] - b[1]))


def _group(stats, ink, join: int) -> list[list[int]]:
    """Components grouped into drawings. The biggest component not yet placed (the longest
    side of its box: a figure's body, not a hatched head) starts a drawing, which takes every
    component within ``REACH`` of its size (grown until stable), except a big one
    (``BIG_PART`` of its size) that would make it ``GROWTH`` times bigger: a neighbouring
    figure, not a part of this one."""
    comps = [i for i in range(1, len(stats)) if ink[i] >= 3]
    comps.sort(key=lambda i: (-max(stats[i, 2], stats[i, 3]), -ink[i]))
    boxes = {i: (stats[i, 0], stats[i, 1], stats[i, 0] + stats[i, 2], stats[i, 1] + stats[i, 3])
             for i in comps}
    free = list(comps)
    groups = []
    while free:
        seed = free.pop(0)
        box, members = list(boxes[seed]), [seed]
        changed = True
        while changed:
            changed = False
            reach = REACH * _size(box) + join
            for i in list(free):
                b = boxes[i]
                if _gap(box, b) > reach or ink[i] < 0.002 * max(ink[m] for m in members):
                    continue
                union = (min(box[0], b[0]), min(box[1], b[1]), max(box[2], b[2]), max(box[3], b[3]))
                if _size(b) >= BIG_PART * _size(box) and _size(union) > GROWTH * _size(box):
                    continue
                box = list(union)
                members.append(i)
                free.remove(i)
                changed = True
        groups.append(members)
    return groups


def reading_rows(boxes) -> list[list[int]]:
    """Indices of ``boxes`` (x0, y0, x1, y1) in rows, top to bottom, each left to right. The
    biggest boxes start the rows: a box belongs to the first row whose first box overlaps
    half its height or more."""
    idx = sorted(range(len(boxes)), key=lambda i: -(boxes[i][3] - boxes[i][1]))
    rows = []
    for i in idx:
        y0, y1 = boxes[i][1], boxes[i][3]
        for row in rows:
            first = boxes[row[0]]
            if min(y1, first[3]) - max(y0, first[1]) >= 0.5 * (y1 - y0):
                row.append(i)
                break
        else:
            rows.append([i])
    rows.sort(key=lambda r: boxes[r[0]][1])
    return [sorted(row, key=lambda i: boxes[i][0]) for row in rows]


def reading_order(boxes) -> list[int]:
    """Indices of ``boxes`` in reading order: rows top to bottom, then left to right."""
    return [i for row in reading_rows(boxes) for i in row]


def _grid_cells(boxes, page_size, main=None) -> list | None:
    """The cells of an even grid over the page (rows x columns of the reading rows) when it
    puts each box in a cell of its own, at its place in reading order; else the same for the
    main boxes (``GRID_MAIN`` of the biggest one's size or more: a drawing that came apart in
    small pieces leaves the grid of the others), the smaller ones getting the cell their
    centre lies in. None when there is no such grid."""
    w, h = page_size
    if main is None:
        found = _grid_cells(boxes, page_size, list(range(len(boxes))))
        if found is not None:
            return found
        big = max(_size(b) for b in boxes)
        main = [i for i, b in enumerate(boxes) if _size(b) >= GRID_MAIN * big]
        if len(main) == len(boxes):
            return None
    rows = [[main[i] for i in row] for row in reading_rows([boxes[i] for i in main])]
    n_rows, n_cols = len(rows), max(len(r) for r in rows)
    if n_rows * n_cols < 2:
        return None
    cw, ch = w / n_cols, h / n_rows
    tol = GRID_SLACK * min(cw, ch)
    cells = [None] * len(boxes)
    taken = set()
    for r, row in enumerate(rows):
        for i in row:
            x0, y0, x1, y1 = boxes[i]
            c = int(((x0 + x1) / 2) // cw)
            cell = (c * cw, r * ch, (c + 1) * cw, (r + 1) * ch)
            if ((c, r) in taken or x0 < cell[0] - tol or x1 > cell[2] + tol
                    or y0 < cell[1] - tol or y1 > cell[3] + tol):
                return None
            taken.add((c, r))
            cells[i] = cell
    for i, b in enumerate(boxes):
        if cells[i] is None:
            c = min(n_cols - 1, int(((b[0] + b[2]) / 2) // cw))
            r = min(n_rows - 1, int(((b[1] + b[3]) / 2) // ch))
            cells[i] = (c * cw, r * ch, (c + 1) * cw, (r + 1) * ch)
    return cells


def _is_frame(comp: np.ndarray) -> bool:
    """Whether a component's ink (uint8 mask cut to its box) is a frame: a box drawn or pasted
    round a drawing, its ink along all four sides and next to none inside."""
    bh, bw = comp.shape
    if min(bh, bw) < 12:
        return False
    band = max(2, int(round(FRAME_BAND * min(bh, bw))))
    total = float(comp.sum())
    inner = float(comp[band:bh - band, band:bw - band].sum())
    if total <= 0 or inner > FRAME_INSIDE * total:
        return False
    sides = (comp[:band].any(0), comp[bh - band:].any(0), comp[:, :band].any(1),
             comp[:, bw - band:].any(1))
    return all(side.mean() >= FRAME_SIDES for side in sides)


def find_drawings(image_bgr: np.ndarray) -> list[Drawing]:
    """The separate drawings on the page, in reading order; specks (less than ``MIN_INK`` of
    the biggest drawing's ink, or smaller than ``MIN_SIZE`` of its size) and empty frames are
    left out. A drawing inside a frame (a box drawn round it, or the edge of a pasted picture
    of another paper colour) has that frame as its cell; the others have the cells of an even
    grid over the page when one holds each drawing in a cell of its own, else cells that reach
    halfway to their neighbours (``Drawing.cell``)."""
    cv2 = _cv2()
    h, w = image_bgr.shape[:2]
    mask, lab, stats, ink, s, join = _components(image_bgr)
    if mask.sum() < 10:
        return []
    groups = _group(stats, ink, join)
    if not groups:
        return []
    total_ink = float(mask.sum())
    found = []
    for members in groups:
        frames = []
        for i in members:
            x, y, bw, bh = stats[i, :4]
            comp = ((lab[y:y + bh, x:x + bw] == i) & (mask[y:y + bh, x:x + bw] > 0))
            if len(members) > 1 and _is_frame(comp.astype(np.uint8)):
                frames.append(i)
        keep = np.zeros(len(stats), bool)
        keep[[i for i in members if i not in frames]] = True
        own = (keep[lab] & (mask > 0)).astype(np.uint8)
        ys, xs = np.nonzero(own)
        if len(xs) == 0:
            continue
        box = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        frame, frame_mask = None, None
        if frames:
            f = max(frames, key=lambda i: stats[i, 2] * stats[i, 3])
            x, y, bw, bh = stats[f, :4]
            if x <= box[0] and y <= box[1] and x + bw >= box[2] and y + bh >= box[3]:
                frame = (x, y, x + bw, y + bh)
                fk = np.zeros(len(stats), bool)
                fk[frames] = True
                frame_mask = (fk[lab] & (mask > 0)).astype(np.uint8)
            else:                      # not round the drawing: an ordinary part of it
                keep[frames] = True
                own = (keep[lab] & (mask > 0)).astype(np.uint8)
                ys, xs = np.nonzero(own)
                box = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        found.append((box, float(own.sum()), own, frame, frame_mask))
    if not found:
        return []
    big_ink = max(f[1] for f in found)
    big_size = max(_size(f[0]) for f in found)
    found = [f for f in found if f[1] >= MIN_INK * big_ink and _size(f[0]) >= MIN_SIZE * big_size]
    order = reading_order([f[3] or f[0] for f in found])

    def to_page(box):
        x0, y0, x1, y1 = (np.array(box, np.float64) / s)
        return (max(0.0, x0), max(0.0, y0), min(float(w), x1), min(float(h), y1))

    def to_page_mask(m):
        # the mask of its ink at page size; dilated once so it covers the strokes' edges
        m = cv2.dilate(m, np.ones((3, 3), np.uint8))
        return cv2.resize(m, (w, h), interpolation=cv2.INTER_NEAREST)

    out = []
    for k, i in enumerate(order, 1):
        box, n_ink, own, frame, frame_mask = found[i]
        out.append(Drawing(box=to_page(box), ink=n_ink / total_ink, mask=to_page_mask(own),
                           order=k, frame=None if frame is None else to_page(frame),
                           frame_mask=None if frame_mask is None else to_page_mask(frame_mask)))
    grid = _grid_cells([d.frame or d.box for d in out], (w, h))
    for k, d in enumerate(out):
        d.cell = d.frame or (grid[k] if grid else _cell(d, out, (w, h)))
    return out


def _cell(d: Drawing, drawings, page_size) -> tuple:
    """The part of the page that is ``d``'s own: from its box halfway to the nearest drawing
    on each side (one that overlaps it across that direction), else to the page's edge."""
    w, h = page_size
    x0, y0, x1, y1 = d.box
    left, top, right, bottom = 0.0, 0.0, float(w), float(h)
    for e in drawings:
        if e is d:
            continue
        ex0, ey0, ex1, ey1 = e.frame or e.box
        if ey0 < y1 and ey1 > y0:                    # beside it
            if ex1 <= x0:
                left = max(left, (ex1 + x0) / 2)
            elif ex0 >= x1:
                right = min(right, (ex0 + x1) / 2)
        if ex0 < x1 and ex1 > x0:                    # above or below it
            if ey1 <= y0:
                top = max(top, (ey1 + y0) / 2)
            elif ey0 >= y1:
                bottom = min(bottom, (ey0 + y1) / 2)
    return (left, top, right, bottom)


def own_picture(image_bgr: np.ndarray, drawing: Drawing, others) -> tuple[np.ndarray, tuple]:
    """The drawing on a picture of its own: its cell of the page (``Drawing.cell``) with the
    ink of ``others`` and its own frame painted over in the paper's colour. Returns (picture
    BGR, (x, y) of its top-left on the page)."""
    cv2 = _cv2()
    h, w = image_bgr.shape[:2]
    x0, y0, x1, y1 = drawing.cell or (0.0, 0.0, float(w), float(h))
    X0, Y0 = int(max(0, np.floor(x0))), int(max(0, np.floor(y0)))
    X1, Y1 = int(min(w, np.ceil(x1))), int(min(h, np.ceil(y1)))
    crop = image_bgr[Y0:Y1, X0:X1].copy()
    other = np.zeros(crop.shape[:2], np.uint8)
    for d in others:
        if d is not drawing:
            other |= d.mask[Y0:Y1, X0:X1]
            if d.frame_mask is not None:
                other |= d.frame_mask[Y0:Y1, X0:X1]
    if drawing.frame_mask is not None:
        other |= drawing.frame_mask[Y0:Y1, X0:X1]
    mine = drawing.mask[Y0:Y1, X0:X1] > 0
    if other.any():
        k = max(3, int(round(max(crop.shape[:2]) / 100)) | 1)
        other = cv2.dilate(other, np.ones((k, k), np.uint8)) > 0
        other &= ~mine
        paper_px = crop[~(other | mine)]
        paper = (np.median(paper_px, axis=0) if len(paper_px)
                 else np.full(3, 255.0)).astype(np.uint8)
        crop[other] = paper
    return crop, (X0, Y0)


# ----------------------------------------------------------------------------- a figure's picture
def working_picture(picture: np.ndarray) -> tuple[np.ndarray, float]:
    """A figure's own picture at a size the networks read as well as an ordinary drawing:
    a thumbnail smaller than ``WORKING_SIDE`` (its longer side) is enlarged to it (the ink
    mask that frames a figure loses one-pixel strokes on a small picture). Returns (picture,
    enlargement)."""
    f = WORKING_SIDE / max(picture.shape[:2])
    if f <= 1.0:
        return picture, 1.0
    h, w = picture.shape[:2]
    size = (max(1, int(round(w * f))), max(1, int(round(h * f))))
    f = size[0] / w                       # the enlargement of the whole pixels kept
    return _cv2().resize(picture, size, interpolation=_cv2().INTER_CUBIC), f


def count_figures(image_bgr: np.ndarray, networks=None, min_size: float = 0.0) -> tuple[int, int]:
    """(human figures, drawings) on a page of two drawings or more, each drawing read by the
    networks on a picture of its own; (0, drawings) for a page of one. ``min_size``: read
    them only when two drawings or more are at least this share of the biggest one's size
    (else (0, drawings))."""
    from .keypoints import SketchNetworks
    drawings = find_drawings(image_bgr)
    big = max((_size(d.box) for d in drawings), default=0.0)
    if len(drawings) < 2 or sum(_size(d.box) >= min_size * big for d in drawings) < 2:
        return (0, len(drawings))
    nets = networks or SketchNetworks.shared()
    n = 0
    for d in drawings:
        picture = working_picture(own_picture(image_bgr, d, drawings)[0])[0]
        n += bool(nets.detect(picture).is_figure)
    return n, len(drawings)


SHEET_HINT = "--figures all (in Blender: Figures 'All' in the panel)"


def several_figures_message(name: str, figures: int, drawings: int, hint: str = SHEET_HINT) -> str:
    """The message for a page of several drawings read as one figure."""
    if figures >= 2:
        return (f"{name}: {figures} human figures found on the page, not one: pose each of "
                f"them with {hint}")
    return (f"{name}: no single human figure found in the drawing as a whole, but one of its "
            f"{drawings} separate drawings is a human figure: pose it with {hint}")


# ----------------------------------------------------------------------------- picture
FIGURE_COLOURS = ((40, 40, 230), (30, 160, 30), (220, 120, 20), (170, 40, 170), (20, 170, 200),
                  (120, 80, 20))      # BGR, one per figure in turn


def projected_joints(result) -> np.ndarray:
    """The fitted body's 18 sketch joints in the result's image pixels (its camera)."""
    from .joint_names import KEYPOINT_SMPLX_INDICES
    cam = (result.extras or {}).get("camera") or {}
    s = float(cam.get("metres_per_pixel") or 0.0)
    j = np.asarray(result.joints_3d, float)[list(KEYPOINT_SMPLX_INDICES)]
    if s <= 0 or cam.get("origin_px") is None:
        return np.asarray(result.keypoints, float)[:, :2]
    cx, cy = (float(v) for v in cam["origin_px"])
    return np.stack([cx + j[:, 0] / s, cy - j[:, 1] / s], 1)


def sheet_picture(image_bgr: np.ndarray, sheet: SheetResult) -> np.ndarray:
    """The page with each posed figure's fitted skeleton drawn over it and numbered in
    reading order; skipped drawings boxed in grey and marked."""
    from .preview import draw_skeleton
    cv2 = _cv2()
    out = image_bgr.copy()
    h, w = out.shape[:2]
    t = max(1, int(round(max(h, w) / 400)))
    for k, r in enumerate(sheet.results, 1):
        colour = FIGURE_COLOURS[(k - 1) % len(FIGURE_COLOURS)]
        draw_skeleton(out, projected_joints(r), colour, thickness=t + 1, radius=2 * t + 1)
        x0, y0 = (int(v) for v in r.extras["figure"]["box"][:2])
        cv2.putText(out, str(k), (x0, max(12 * t, y0 + 12 * t)), cv2.FONT_HERSHEY_SIMPLEX,
                    0.5 * t, colour, t + 1, cv2.LINE_AA)
    for s in sheet.skipped:
        x0, y0, x1, y1 = (int(round(v)) for v in s.drawing.box)
        cv2.rectangle(out, (x0, y0), (x1, y1), (128, 128, 128), t, cv2.LINE_AA)
        cv2.putText(out, "skipped", (x0, max(12 * t, y0 - 3 * t)), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4 * t, (128, 128, 128), t, cv2.LINE_AA)
    return out


def write_sheet_picture(path, image_bgr: np.ndarray, sheet: SheetResult):
    _cv2().imwrite(str(path), sheet_picture(image_bgr, sheet))
    return path
