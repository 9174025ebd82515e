"""Software rendering of the primitive body into a depth / part-id map (numpy), and turning
that into a *drawing*: contour strokes from depth / part discontinuities with wobble, pressure,
overshoot, broken and doubled strokes; fills, hatching, construction lines, stick figures,
faces and hair for facing cues; paper, colour and scan/photo degradations.
"""
from __future__ import annotations

import cv2
import numpy as np

from .body import ADJ, N_PARTS

INK_COLOURS = [(20, 20, 20), (40, 40, 40), (90, 90, 90), (120, 60, 20), (30, 30, 140),
               (20, 80, 20), (150, 60, 120), (60, 60, 60), (10, 10, 10), (160, 40, 40)]


# ----------------------------------------------------------------------------- raster
def raster(prims2d, H, W):
    """prims2d: primitives already in pixel/view space (x right, y down, z toward viewer,
    pixels). Returns depth (H, W) float32 (-inf = empty) and part id (H, W) int16 (-1)."""
    depth = np.full((H, W), -np.inf, np.float32)
    label = np.full((H, W), -1, np.int16)
    for pr in prims2d:
        if pr[0] == "cap":
            _, pid, a, b, ra, rb = pr
            r = max(ra, rb)
            x0 = int(max(0, np.floor(min(a[0], b[0]) - r)))
            x1 = int(min(W, np.ceil(max(a[0], b[0]) + r) + 1))
            y0 = int(max(0, np.floor(min(a[1], b[1]) - r)))
            y1 = int(min(H, np.ceil(max(a[1], b[1]) + r) + 1))
            if x1 <= x0 or y1 <= y0:
                continue
            ys, xs = np.mgrid[y0:y1, x0:x1].astype(np.float32)
            d2 = b[:2] - a[:2]
            L2 = float(d2 @ d2)
            # Python floats, not numpy float64 scalars, against the float32 pixel grid: the
            # per-pixel arithmetic then stays float32 under numpy 1's value-based casting and
            # numpy 2's NEP 50 promotion alike (a float64 scalar makes it float64 in numpy 2,
            # which moves outline pixels and so changes every later random draw)
            ax, ay, az = (float(v) for v in a)
            dx, dy, dz = float(d2[0]), float(d2[1]), float(b[2] - a[2])
            ra, rb = float(ra), float(rb)
            if L2 < 1e-6:
                t = np.zeros_like(xs)
            else:
                t = np.clip(((xs - ax) * dx + (ys - ay) * dy) / L2, 0, 1)
            cx, cy = ax + t * dx, ay + t * dy
            rr = ra + t * (rb - ra)
            q = rr * rr - (xs - cx) ** 2 - (ys - cy) ** 2
            inside = q > 0
            z = az + t * dz + np.sqrt(np.maximum(q, 0))
        else:
            _, pid, c, A = pr
            r = float(np.sqrt((A ** 2).sum(axis=1)).max())
            x0, x1 = int(max(0, np.floor(c[0] - r))), int(min(W, np.ceil(c[0] + r) + 1))
            y0, y1 = int(max(0, np.floor(c[1] - r))), int(min(H, np.ceil(c[1] + r) + 1))
            if x1 <= x0 or y1 <= y0:
                continue
            try:
                M = np.linalg.inv(A)
            except np.linalg.LinAlgError:
                continue
            ys, xs = np.mgrid[y0:y1, x0:x1].astype(np.float32)
            w = M[:, 2]
            ww = float(w @ w)
            m = M.tolist()          # Python floats: float32 pixel arithmetic (see above)
            c0, c1, c2 = (float(v) for v in c)
            px, py = xs - c0, ys - c1
            u0 = m[0][0] * px + m[0][1] * py
            u1 = m[1][0] * px + m[1][1] * py
            u2 = m[2][0] * px + m[2][1] * py
            uw = u0 * m[0][2] + u1 * m[1][2] + u2 * m[2][2]
            uu = u0 * u0 + u1 * u1 + u2 * u2
            disc = uw * uw - ww * (uu - 1)
            inside = disc > 0
            z = c2 + (-uw + np.sqrt(np.maximum(disc, 0))) / ww
        sub_d = depth[y0:y1, x0:x1]
        win = inside & (z > sub_d)
        sub_d[win] = z[win]
        label[y0:y1, x0:x1][win] = pid
    return depth, label


def edge_map(depth, label, depth_jump, seams: bool):
    """Pixels that carry a line: on the front side of a boundary between two parts (or a part
    and the paper). With seams=False, the joint between adjacent parts is not drawn unless the
    surface jumps in depth (an occluding fold, e.g. a forearm across the upper arm)."""
    H, W = label.shape
    E = np.zeros((H, W), bool)
    lab = label.astype(np.int32)
    lab_idx = np.where(lab < 0, N_PARTS, lab)
    for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0)):
        L2 = np.full_like(lab_idx, N_PARTS)
        Z2 = np.full_like(depth, -np.inf)
        ys = slice(max(dy, 0), H + min(dy, 0))
        yd = slice(max(-dy, 0), H + min(-dy, 0))
        xs = slice(max(dx, 0), W + min(dx, 0))
        xd = slice(max(-dx, 0), W + min(-dx, 0))
        L2[yd, xd] = lab_idx[ys, xs]
        Z2[yd, xd] = depth[ys, xs]
        diff = (lab_idx != L2) & (lab_idx < N_PARTS)
        front = depth >= Z2
        e = diff & front
        if not seams:
            with np.errstate(invalid="ignore"):
                smooth = ADJ[lab_idx, L2] & (np.abs(depth - Z2) < depth_jump)
            e &= ~smooth
        E |= e
    return E


def lambert(depth, mask, rng):
    """Lambert's cosine of one random light from the front half on the figure's surface:
    (H, W) float32 in [0, 1]. Normals from the depth map (canvas pixels, z toward the viewer)
    after a normalised masked blur, so a mesh's per-face depth gives smooth normals."""
    m = mask.astype(np.float32)
    z = np.where(mask, depth, 0).astype(np.float32)
    sig = float(rng.uniform(1.0, 2.5))
    zb = cv2.GaussianBlur(z, (0, 0), sig) / np.maximum(cv2.GaussianBlur(m, (0, 0), sig), 1e-3)
    gy, gx = np.gradient(zb)
    n = np.stack([-gx, -gy, np.ones_like(gx)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    light = np.array([rng.uniform(-1, 1), rng.uniform(-1.0, 0.3), rng.uniform(0.2, 1.0)], np.float32)
    light /= np.linalg.norm(light)
    return np.clip(n @ light, 0, 1).astype(np.float32)


def shade(depth, label, rng):
    """A value sketch's tone over the figure: (H, W) float32 darkness in [0, 1] (0 = paper).

    The Lambert term of one light (``lambert``) cut into 2 or 3 values (light / half-tone /
    core shadow) or kept smooth, over a local value per drawing; edges softened, marker-like
    streaks, sometimes a cast shadow on the ground below the lowest point of the figure."""
    H, W = depth.shape
    mask = label >= 0
    if not mask.any():
        return np.zeros((H, W), np.float32)
    m = mask.astype(np.float32)
    lam = lambert(depth, mask, rng)
    r = rng.random()
    if r < 0.4:                      # two values: light and shadow
        cut = rng.uniform(0.2, 0.5)
        dark = np.where(lam < cut, rng.uniform(0.45, 0.9), rng.uniform(0.0, 0.2))
    elif r < 0.75:                   # three: light, half-tone, core shadow
        c1, c2 = np.sort(rng.uniform(0.15, 0.7, size=2))
        v = np.sort(rng.uniform(0.0, 0.9, size=3))[::-1]
        dark = np.where(lam < c1, v[0], np.where(lam < c2, v[1], v[2]))
    else:                            # smooth tone
        dark = rng.uniform(0.4, 0.9) * (1 - lam) ** rng.uniform(0.6, 1.6)
    dark = (dark + rng.uniform(0, 0.25)).astype(np.float32)     # the figure's local value
    if rng.random() < 0.5:          # streaks of a marker or a broad pencil
        a = rng.uniform(0, np.pi)
        k = int(rng.uniform(5, 15)) | 1
        ker = np.zeros((k, k), np.float32)
        c = k // 2
        cv2.line(ker, (int(c - c * np.cos(a)), int(c - c * np.sin(a))),
                 (int(c + c * np.cos(a)), int(c + c * np.sin(a))), 1.0, 1)
        ker /= ker.sum()
        noise = cv2.filter2D(rng.normal(0, 1, size=(H, W)).astype(np.float32), -1, ker)
        dark = dark * (1 + rng.uniform(0.1, 0.4) * noise / (noise.std() + 1e-6))
    dark = np.clip(dark, 0, 1) * m
    if rng.random() < 0.3:           # a cast shadow on the ground
        ys, xs = np.nonzero(mask)
        cx = float(xs.mean()) + rng.normal(0, 0.1) * (xs.max() - xs.min() + 1)
        ax = 0.5 * (xs.max() - xs.min() + 1) * rng.uniform(0.5, 1.2)
        sh = np.zeros((H, W), np.float32)
        cv2.ellipse(sh, (int(cx), int(ys.max())), (int(ax), int(max(2, ax * rng.uniform(0.08, 0.25)))),
                    0, 0, 360, float(rng.uniform(0.2, 0.6)), -1)
        dark = np.maximum(dark, sh * (1 - m))
    soft = float(rng.uniform(0.3, 1.5))
    return np.clip(cv2.GaussianBlur(dark.astype(np.float32), (0, 0), soft), 0, 1)


# ----------------------------------------------------------------------------- strokes
def _smooth_noise(n, rng, scale, amp):
    if n < 2 or amp <= 0:
        return np.zeros(n)
    k = max(2, int(n / max(scale, 1)) + 2)
    ctrl = rng.normal(0, amp, size=k)
    return np.interp(np.linspace(0, k - 1, n), np.arange(k), ctrl)


def contour_runs(label, E, parts=None, min_len=4):
    """Polylines (float arrays (n, 2), pixel x, y) along the edge pixels of each part's visible
    region, in contour order."""
    runs = []
    ids = np.unique(label[label >= 0]) if parts is None else parts
    for p in ids:
        m = (label == p).astype(np.uint8)
        if m.sum() < 3:
            continue
        cs, _ = cv2.findContours(m, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        for c in cs:
            c = c[:, 0, :]
            if len(c) < min_len:
                continue
            keep = E[c[:, 1], c[:, 0]]
            if keep.all():
                runs.append(np.vstack([c, c[:1]]).astype(np.float32))
                continue
            if not keep.any():
                continue
            # rotate so the sequence starts at a gap, then split into kept runs
            start = int(np.argmin(keep))
            c = np.roll(c, -start, axis=0)
            keep = np.roll(keep, -start)
            idx = np.flatnonzero(np.diff(np.concatenate([[0], keep.astype(np.int8), [0]])))
            for s, e in zip(idx[::2], idx[1::2]):
                if e - s >= min_len:
                    runs.append(c[s:e].astype(np.float32))
    return runs


def draw_polyline(layer, pts, thickness, value):
    if len(pts) < 2:
        return
    p = np.round(pts * 16).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(layer, [p], False, int(value), int(max(1, round(thickness))), cv2.LINE_AA, shift=4)


def stylise_run(run, rng, st):
    """Split a contour run into hand-drawn strokes: resample, wobble, break, overshoot."""
    if len(run) < 2:
        return []
    step = st["step"]
    seg = np.sqrt(((run[1:] - run[:-1]) ** 2).sum(axis=1))
    s = np.concatenate([[0], np.cumsum(seg)])
    total = s[-1]
    if total < 3:
        return []
    n = max(2, int(total / step) + 1)
    t = np.linspace(0, total, n)
    pts = np.stack([np.interp(t, s, run[:, 0]), np.interp(t, s, run[:, 1])], axis=1)
    if n >= 5:   # soften pixel staircase
        pts[1:-1] = 0.25 * pts[:-2] + 0.5 * pts[1:-1] + 0.25 * pts[2:]
    # tangents, normals and a wobble along the whole run, computed once
    tan = np.empty_like(pts)
    tan[1:-1] = pts[2:] - pts[:-2]
    tan[0] = pts[1] - pts[0]
    tan[-1] = pts[-1] - pts[-2]
    tan /= np.sqrt((tan ** 2).sum(axis=1, keepdims=True)) + 1e-6
    nrm = np.stack([-tan[:, 1], tan[:, 0]], axis=1)
    wob = _smooth_noise(n, rng, st["wobble_scale"] / step, st["wobble"])
    pts = pts + nrm * wob[:, None]
    out = []
    i = 0
    lo, hi = st["stroke_len"]
    while i < n - 1:
        L = max(2, int(rng.uniform(lo, hi) / step))
        j = min(n, i + L)
        sp = pts[i:j]
        if len(sp) >= 2:
            if st["overshoot"] > 0:
                a, b = rng.uniform(0, st["overshoot"], size=2)
                sp = np.vstack([sp[:1] - tan[i:i + 1] * a, sp, sp[-1:] + tan[j - 1:j] * b])
            out.append(sp)
            if st["double"] > 0 and rng.random() < st["double"]:
                out.append(sp + rng.normal(0, st["double_off"], size=2)
                           + _smooth_noise(len(sp), rng, 10, st["wobble"] + 0.5)[:, None])
        if st["break_p"] > 0 and rng.random() < st["break_p"]:
            i = min(n - 1, j + int(rng.uniform(1, st["gap"]) / step))
        else:
            i = j - 1
    return out


def stroke_style(rng, scale):
    """Random stroke parameters; ``scale`` ~ figure height / 256."""
    clean = rng.random() < 0.35
    return dict(
        step=max(1.5, 2.5 * scale),
        stroke_len=(40 * scale, 200 * scale) if clean else (12 * scale, 70 * scale),
        wobble=rng.uniform(0, 0.6) * scale if clean else rng.uniform(0.3, 2.0) * scale,
        wobble_scale=rng.uniform(8, 30) * scale,
        overshoot=0 if clean else rng.uniform(0, 7) * scale,
        double=0.0 if clean else rng.choice([0.0, 0.2, 0.6]),
        double_off=rng.uniform(0.5, 2.0) * scale,
        gap=rng.uniform(2, 10) * scale,
        break_p=0.0 if clean else rng.uniform(0, 0.4),
        width=rng.choice([rng.uniform(0.8, 1.6), rng.uniform(1.5, 3.0), rng.uniform(3.0, 6.0)],
                         p=[0.45, 0.4, 0.15]) * scale,
        width_jit=rng.uniform(0, 0.4),
        value=(rng.uniform(200, 255) if rng.random() < 0.7 else rng.uniform(90, 200)),
    )


def draw_strokes(layer, runs, rng, st):
    for run in runs:
        for sp in stylise_run(run, rng, st):
            w = st["width"] * (1 + rng.uniform(-st["width_jit"], st["width_jit"]))
            v = st["value"] * rng.uniform(0.8, 1.0)
            draw_polyline(layer, sp, w, min(255, v))


# ----------------------------------------------------------------------------- extras
def hatch(layer, mask, rng, spacing, angle, value, width=1):
    H, W = mask.shape
    ys, xs = np.nonzero(mask)
    if len(xs) < 20:
        return
    tmp = np.zeros_like(layer)
    c, s = np.cos(angle), np.sin(angle)
    x0, x1, y0, y1 = xs.min(), xs.max(), ys.min(), ys.max()
    diag = np.hypot(x1 - x0, y1 - y0)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    for o in np.arange(-diag / 2, diag / 2, spacing):
        p0 = (cx + o * -s - c * diag / 2, cy + o * c - s * diag / 2)
        p1 = (cx + o * -s + c * diag / 2, cy + o * c + s * diag / 2)
        pts = np.array([p0, p1], np.float32) + rng.normal(0, spacing * 0.15, size=(2, 2))
        draw_polyline(tmp, pts, width, value * rng.uniform(0.6, 1.0))
    tmp[~mask] = 0
    np.maximum(layer, tmp, out=layer)


def hatch_shading(layer, depth, label, rng, scale, value, width):
    """A pen drawing's shading: parallel hatching where the surface turns from one random
    light (``lambert``), cross-hatching over it in the core shadow, each set at its own
    spacing and angle, clipped to the shadow with a ragged edge."""
    mask = label >= 0
    if not mask.any():
        return
    lam = lambert(depth, mask, rng)
    lam = lam + _smooth_noise_2d(lam.shape, rng, 6.0 * scale, 0.06)     # hand-drawn, uneven edge
    c1, c2 = np.sort(rng.uniform(0.15, 0.7, size=2))
    spacing = float(rng.uniform(2.5, 6.0) * scale)
    angle = float(rng.uniform(0, np.pi))
    hatch(layer, mask & (lam < c2), rng, spacing, angle, value, width)
    if rng.random() < 0.7:
        turn = float(rng.uniform(0.5, 1.2)) * (1 if rng.random() < 0.5 else -1)
        hatch(layer, mask & (lam < c1), rng, spacing * rng.uniform(0.8, 1.2), angle + turn, value, width)


def _smooth_noise_2d(shape, rng, scale, amp):
    H, W = shape
    n = rng.normal(0, 1, size=(max(2, int(H / max(scale, 1)) + 2), max(2, int(W / max(scale, 1)) + 2)))
    n = cv2.resize(n.astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
    return (amp * n).astype(np.float32)


def scribble(layer, mask, rng, n, value, width):
    ys, xs = np.nonzero(mask)
    if len(xs) < 10:
        return
    tmp = np.zeros_like(layer)
    for _ in range(n):
        k = rng.integers(len(xs))
        p = np.array([xs[k], ys[k]], np.float32)
        pts = [p]
        d = rng.normal(size=2)
        for _ in range(rng.integers(4, 14)):
            d = d * 0.6 + rng.normal(size=2)
            p = p + d / (np.linalg.norm(d) + 1e-6) * rng.uniform(2, 8)
            pts.append(p)
        draw_polyline(tmp, np.array(pts), width, value)
    tmp[~mask] = 0
    np.maximum(layer, tmp, out=layer)


def ellipse(layer, centre, axes, angle_deg, value, width, rng, arc=(0, 360)):
    c = (int(round(centre[0] * 16)), int(round(centre[1] * 16)))
    a = (max(1, int(round(axes[0] * 16))), max(1, int(round(axes[1] * 16))))
    cv2.ellipse(layer, c, a, angle_deg, arc[0], arc[1], int(value), int(max(1, round(width))),
                cv2.LINE_AA, shift=4)


# ----------------------------------------------------------------------------- paper
def make_paper(H, W, rng):
    """Paper colour and texture (white / cream / grey / coloured / kraft), grain, ruling."""
    r = rng.random()
    if r < 0.55:
        base = np.array([rng.uniform(235, 255)] * 3)
        base += rng.uniform(-8, 4, size=3)
    elif r < 0.75:
        base = np.array([rng.uniform(200, 235), rng.uniform(215, 245), rng.uniform(225, 250)])  # cream
    elif r < 0.9:
        base = rng.uniform(150, 250, size=3)   # coloured
    else:
        v = rng.uniform(160, 215)
        base = np.array([v, v, v])
    paper = np.empty((H, W, 3), np.float32)
    paper[:] = base
    if rng.random() < 0.7:   # grain
        g = rng.normal(0, rng.uniform(1, 6), size=(H // 2 + 1, W // 2 + 1)).astype(np.float32)
        g = cv2.resize(g, (W, H), interpolation=cv2.INTER_LINEAR)
        paper += g[:, :, None]
    if rng.random() < 0.08:  # ruled / squared paper
        step = int(rng.uniform(12, 30))
        col = base * 0.85
        for y in range(int(rng.uniform(0, step)), H, step):
            paper[y:y + 1] = col
        if rng.random() < 0.5:
            for x in range(int(rng.uniform(0, step)), W, step):
                paper[:, x:x + 1] = col
    return paper


def light_and_camera(img, rng, kps_list):
    """Uneven light, vignetting, a perspective warp of the page (labels follow), blur, noise.
    kps_list: list of (N, 2) arrays, transformed in place. Returns the new image."""
    H, W = img.shape[:2]
    if rng.random() < 0.35:
        gx, gy = rng.uniform(-0.35, 0.35, size=2).tolist()   # Python floats: stays float32
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        g = 1 + gx * (xx / W - 0.5) + gy * (yy / H - 0.5)
        if rng.random() < 0.5:
            g -= rng.uniform(0, 0.35) * (((xx / W - 0.5) ** 2 + (yy / H - 0.5) ** 2) * 2)
        img = img * g[:, :, None]
    if rng.random() < 0.25:
        d = rng.uniform(0.0, 0.08) * min(H, W)
        src = np.float32([[0, 0], [W, 0], [W, H], [0, H]])
        dst = src + rng.uniform(-d, d, size=(4, 2)).astype(np.float32)
        Hm = cv2.getPerspectiveTransform(src, dst)
        img = cv2.warpPerspective(img, Hm, (W, H), borderMode=cv2.BORDER_REPLICATE)
        for k in kps_list:
            if len(k):
                k[:] = cv2.perspectiveTransform(k.reshape(-1, 1, 2).astype(np.float64), Hm).reshape(-1, 2)
    if rng.random() < 0.08:  # photo of a page: the table shows along one or two edges
        table = rng.uniform(20, 140, size=3).astype(np.float32)
        for side in rng.choice(4, size=rng.integers(1, 3), replace=False):
            w = int(rng.uniform(0.02, 0.12) * (W if side < 2 else H))
            edge = (w + _smooth_noise(H if side < 2 else W, rng, 40, 0.3 * w + 1)).astype(int)
            edge = np.clip(edge, 0, (W if side < 2 else H) - 1)
            for k, e in enumerate(edge):
                if e <= 0:
                    continue
                if side == 0:
                    img[k, :e] = table
                elif side == 1:
                    img[k, W - e:] = table
                elif side == 2:
                    img[:e, k] = table
                else:
                    img[H - e:, k] = table
    if rng.random() < 0.35:
        s = rng.uniform(0.3, 1.3)
        img = cv2.GaussianBlur(img, (0, 0), s)
    if rng.random() < 0.3:
        img = img + rng.normal(0, rng.uniform(1, 8), size=img.shape).astype(np.float32)
    return img


def jpeg(img_u8, rng):
    if rng.random() < 0.35:
        q = int(rng.uniform(25, 90))
        ok, buf = cv2.imencode(".jpg", img_u8, [cv2.IMWRITE_JPEG_QUALITY, q])
        if ok:
            return cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return img_u8


def masked_polyline(layer, pts, thickness, value, mask):
    """A polyline drawn only where ``mask`` is set (a mark on one body part, hidden where
    another part covers it)."""
    tmp = np.zeros_like(layer)
    draw_polyline(tmp, np.asarray(pts, np.float32), thickness, value)
    tmp[~mask] = 0
    np.maximum(layer, tmp, out=layer)


def arc_points(a, b, bulge, n=9):
    """n points on a circular-ish arc from a to b whose middle is pushed sideways by ``bulge``
    (a fraction of |b - a|; the sign picks the side)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = b - a
    nrm = np.array([-d[1], d[0]])
    t = np.linspace(0.0, 1.0, n)[:, None]
    return a + t * d + (4 * t * (1 - t)) * bulge * nrm
