"""Preview picture of a fit: the fitted skeleton over the sketch, and the posed body from the
front (the viewer's view) and from the side, software-rendered with OpenCV (no GPU, no bpy).

Self-contacts: each contact region the networks found in the sketch (``result.contacts``, its
hull points in image pixels) is drawn over the sketch as orange dots with a dark outline and a
label (the two body parts that touch and their final 3D gap); on the body views the two parts'
closest vertices are marked the same way (joined by a line when they are apart).
"""
from __future__ import annotations

import numpy as np

from .joint_names import KEYPOINT_SMPLX_INDICES, SKETCH_BONE_INDICES
from .result import suggested_contacts

PANEL = 360
INPUT_COLOUR = (40, 40, 230)      # BGR: drawn joints (red)
FIT_COLOUR = (200, 120, 20)       # fitted skeleton (blue)
LEFT_COLOUR = (40, 160, 40)       # character's left side bones drawn greener
CONTACT_COLOUR = (0, 140, 255)    # contact points (orange)
CONTACT_EDGE = (20, 30, 60)       # their outline (dark)
SUGGESTED_COLOUR = (110, 110, 110)  # a contact found but not closed (grey outline)


def _cv2():
    import cv2
    return cv2


def rotation_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def mesh_panel_map(vertices: np.ndarray, size: int = PANEL, view=np.eye(3), bbox=None):
    """The pixel map of ``render_mesh``: viewer-frame points (..., 3) -> panel pixels (..., 2)."""
    view = np.asarray(view, float)
    v = np.asarray(vertices, float) @ view.T
    lo, hi = (v[:, :2].min(0), v[:, :2].max(0)) if bbox is None else bbox
    scale = 0.9 * size / max(float((hi - lo).max()), 1e-6)
    mid = (lo + hi) / 2

    def to_panel(points):
        q = np.asarray(points, float) @ view.T
        return np.stack([size / 2 + (q[..., 0] - mid[0]) * scale,
                         size / 2 - (q[..., 1] - mid[1]) * scale], -1)
    return to_panel


def render_mesh(vertices: np.ndarray, faces: np.ndarray, size: int = PANEL, view=np.eye(3),
                colour=(180, 170, 150), bbox=None) -> np.ndarray:
    """Flat-shaded orthographic render (painter's algorithm) of a mesh, viewer frame in
    (x right, y up, z toward the viewer) after rotating by ``view``. Returns BGR uint8."""
    cv2 = _cv2()
    v = np.asarray(vertices, float) @ np.asarray(view).T
    img = np.full((size, size, 3), 255, np.uint8)
    px = mesh_panel_map(vertices, size, view, bbox)(vertices)
    tri = v[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    light = np.array([0.3, 0.4, 0.87])
    shade = np.clip(np.abs(n @ light), 0.0, 1.0) * 0.75 + 0.25
    front = n[:, 2] > -0.2                      # cull most back faces (closed mesh)
    order = np.argsort(tri[:, :, 2].mean(1))
    pts = np.round(px[faces] * 4).astype(np.int32)     # 2 bits of sub-pixel precision
    base = np.array(colour, float)
    for f in order:
        if front[f]:
            c = tuple(int(x) for x in base * shade[f])
            cv2.fillConvexPoly(img, pts[f], c, lineType=cv2.LINE_AA, shift=2)
    return img


def _fit_to_panel(image: np.ndarray | None, image_size, size: int = PANEL):
    """The sketch (or a blank page) scaled into a square panel; returns panel and pixel map."""
    cv2 = _cv2()
    w, h = int(image_size[0]), int(image_size[1])
    k = size / max(w, h, 1)
    panel = np.full((size, size, 3), 255, np.uint8)
    ox, oy = (size - w * k) / 2, (size - h * k) / 2
    if image is not None:
        small = cv2.resize(image, (max(1, round(w * k)), max(1, round(h * k))),
                           interpolation=cv2.INTER_AREA)
        small = (255 - (255 - small.astype(np.float32)) * 0.45).astype(np.uint8)  # fade
        y0, x0 = int(round(oy)), int(round(ox))
        panel[y0:y0 + small.shape[0], x0:x0 + small.shape[1]] = small[:size - y0, :size - x0]
    return panel, (lambda p: np.stack([ox + p[..., 0] * k, oy + p[..., 1] * k], -1))


def draw_skeleton(panel, joints_px, colour, valid=None, thickness=2, radius=3):
    cv2 = _cv2()
    valid = np.ones(len(joints_px), bool) if valid is None else valid
    for a, b in SKETCH_BONE_INDICES:
        if valid[a] and valid[b]:
            cv2.line(panel, tuple(np.round(joints_px[a]).astype(int)),
                     tuple(np.round(joints_px[b]).astype(int)), colour, thickness, cv2.LINE_AA)
    for i in np.nonzero(valid)[0]:
        cv2.circle(panel, tuple(np.round(joints_px[i]).astype(int)), radius, colour, -1,
                   cv2.LINE_AA)
    return panel


def contact_label(contact) -> str:
    """"right_wrist-pelvis 0.4 cm": the two touching body parts (else the sketch bones) and the
    final 3D gap."""
    names = list(contact.regions) or list(contact.bones)
    text = "-".join(names)
    if contact.gap_m is not None:
        text += f" {100 * float(contact.gap_m):.1f} cm"
    return text


def suggestion_label(contact) -> str:
    """"maybe left_wrist-left_knee 64 %": a contact found but not closed (its hands' bones
    first, at most three sketch bones) and the heatmap's peak in it."""
    bones = sorted(contact.bones, key=lambda b: not b.endswith("_wrist"))
    text = "maybe " + "-".join(bones[:3]) + ("..." if len(bones) > 3 else "")
    if contact.confidence is not None:
        text += f" {100 * float(contact.confidence):.0f} %"
    return text


def draw_contact_points(panel, points_px, label=None, radius=4, suggested=False):
    """One contact region over the sketch: its points as orange dots with a dark outline, its
    outline as a thin line, and the label beside it; a suggested one (found, not closed) as its
    grey outline alone."""
    cv2 = _cv2()
    p = np.asarray(points_px, float).reshape(-1, 2)
    if not len(p):
        return panel
    q = np.round(p).astype(np.int32)
    if len(q) >= 3:
        cv2.polylines(panel, [q.reshape(-1, 1, 2)], True,
                      SUGGESTED_COLOUR if suggested else CONTACT_COLOUR, 1, cv2.LINE_AA)
    for x, y in ([] if suggested else q):
        cv2.circle(panel, (int(x), int(y)), radius + 1, CONTACT_EDGE, -1, cv2.LINE_AA)
        cv2.circle(panel, (int(x), int(y)), radius, CONTACT_COLOUR, -1, cv2.LINE_AA)
    if label:
        h, w = panel.shape[:2]
        font, fs = cv2.FONT_HERSHEY_SIMPLEX, 0.38
        (tw, th), _ = cv2.getTextSize(label, font, fs, 1)
        x = int(p[:, 0].max()) + radius + 4
        if x + tw > w - 2:                          # no room on the right: left of the region
            x = max(2, int(p[:, 0].min()) - radius - 4 - tw)
        y = int(np.clip(p[:, 1].mean() + th / 2, th + 2, h - 3))
        cv2.putText(panel, label, (x, y), font, fs, (255, 255, 255), 3, cv2.LINE_AA)
        cv2.putText(panel, label, (x, y), font, fs, CONTACT_EDGE, 1, cv2.LINE_AA)
    return panel


def draw_contact_mark(panel, a_px, b_px, radius=5):
    """A contact on a body view: both parts' closest points, joined when apart."""
    cv2 = _cv2()
    a, b = (tuple(int(v) for v in np.round(p)) for p in (a_px, b_px))
    if np.hypot(a[0] - b[0], a[1] - b[1]) > radius:
        cv2.line(panel, a, b, CONTACT_EDGE, 2, cv2.LINE_AA)
    for c in (a, b):
        cv2.circle(panel, c, radius + 1, CONTACT_EDGE, -1, cv2.LINE_AA)
        cv2.circle(panel, c, radius, CONTACT_COLOUR, -1, cv2.LINE_AA)
    return panel


def part_labels(weights) -> np.ndarray:
    """Body part (index into the 22 SMPL-X body joints) of each vertex, as the contact terms
    label them (``contact_search.body_parts``)."""
    from .contact_search import body_parts
    return body_parts(weights)


def closest_between_parts(vertices, parts, a: str, b: str):
    """The closest pair of vertices of body parts ``a`` and ``b`` (SMPL-X joint names, e.g.
    "right_wrist", "pelvis"): (distance metres, index in a, index in b), or None when a part
    has no vertex."""
    from .joint_names import SMPLX_INDEX
    v = np.asarray(vertices, float)
    ia = np.flatnonzero(parts == SMPLX_INDEX.get(a, -1))
    ib = np.flatnonzero(parts == SMPLX_INDEX.get(b, -1))
    if not len(ia) or not len(ib):
        return None
    best = (np.inf, -1, -1)
    for k in range(0, len(ia), 512):                 # (512, |b|) distances at a time
        chunk = ia[k:k + 512]
        d = np.linalg.norm(v[chunk, None] - v[None, ib], axis=-1)
        i, j = np.unravel_index(int(np.argmin(d)), d.shape)
        if d[i, j] < best[0]:
            best = (float(d[i, j]), int(chunk[i]), int(ib[j]))
    return best


def posed_vertices(result, body):
    """The result's posed mesh, viewer frame: (vertices, faces, per-vertex part labels); the
    decimated contact mesh when the full one is large (it renders faster)."""
    import torch
    p = {k: torch.as_tensor(np.asarray(v, np.float32)).reshape(1, -1)
         for k, v in result.smplx.items()}
    with torch.no_grad():
        verts, _ = body.forward(p["global_orient"], p["body_pose"], p["left_hand_pose"],
                                p["right_hand_pose"], p["jaw_pose"], p["leye_pose"],
                                p["reye_pose"], transl=p["transl"])
    v = verts[0].numpy()
    faces = body.faces.numpy()
    weights = body.lbs_weights.numpy()
    if len(faces) > 15000 and getattr(body, "contact_vertices", None) is not None:
        keep = body.contact_vertices.numpy()
        v, weights = v[keep], weights[keep]
        faces = body.contact_faces.numpy()
    return v, faces, part_labels(weights)


def preview_image(result, body=None, image: np.ndarray | None = None,
                  reference_joints_px: np.ndarray | None = None) -> np.ndarray:
    """Three panels side by side: sketch + input joints (red) + fitted skeleton (blue);
    posed body from the front; posed body from the character's left side.

    result: a ``PoseResult`` (its ``extras["camera"]`` maps the viewer frame to pixels).
    reference_joints_px: optional (18, 2) extra skeleton drawn in green (e.g. a ground truth).
    """
    cv2 = _cv2()
    if body is None:
        from .body_model import get_body
        body = get_body()
    cam = result.extras.get("camera", {})
    s = float(cam.get("metres_per_pixel", 1.0))
    cx, cy = cam.get("origin_px", (result.image_size[0] / 2, result.image_size[1] / 2))
    panel, to_panel = _fit_to_panel(image, result.image_size)
    kp = np.asarray(result.keypoints, float)
    j = np.asarray(result.joints_3d)[list(KEYPOINT_SMPLX_INDICES)]
    fit_px = np.stack([cx + j[:, 0] / s, cy - j[:, 1] / s], -1)
    if reference_joints_px is not None:
        draw_skeleton(panel, to_panel(np.asarray(reference_joints_px, float)), LEFT_COLOUR,
                      thickness=1, radius=2)
    draw_skeleton(panel, to_panel(kp[:, :2]), INPUT_COLOUR, kp[:, 2] > 0, thickness=1)
    draw_skeleton(panel, to_panel(fit_px), FIT_COLOUR, thickness=2, radius=2)
    for c in result.contacts:
        draw_contact_points(panel, to_panel(np.asarray(c.points, float).reshape(-1, 2)),
                            contact_label(c), radius=3)
    for c in suggested_contacts(result):
        draw_contact_points(panel, to_panel(np.asarray(c.points, float).reshape(-1, 2)),
                            suggestion_label(c), radius=3, suggested=True)

    v, faces, parts = posed_vertices(result, body)
    side_view = rotation_y(-np.pi / 2)
    front = render_mesh(v, faces)
    side = render_mesh(v, faces, view=side_view)
    for c in result.contacts:
        pair = closest_between_parts(v, parts, *c.regions) if len(c.regions) == 2 else None
        if pair is None:
            continue
        for img, view in ((front, np.eye(3)), (side, side_view)):
            m = mesh_panel_map(v, PANEL, view)(v[[pair[1], pair[2]]])
            draw_contact_mark(img, m[0], m[1])
    out = np.concatenate([panel, front, side], 1)
    for i, label in enumerate(("sketch + fit", "front", "side")):
        cv2.putText(out, label, (i * PANEL + 8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (60, 60, 60), 1, cv2.LINE_AA)
    return out


def write_preview(result, path, body=None, image=None, reference_joints_px=None):
    cv2 = _cv2()
    cv2.imwrite(str(path), preview_image(result, body, image, reference_joints_px))
    return path
