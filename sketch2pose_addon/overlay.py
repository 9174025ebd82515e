"""The self-contacts of the result drawn over the reference sketch in the 3D viewport.

Each contact region the networks found in the sketch (``PoseResult.contacts``: its hull
points in image pixels) is drawn on the sketch's image Empty as orange dots with a dark
outline, joined by a thin orange outline, and labelled with the two body parts that touch and
their final 3D gap (``right_wrist-pelvis 0.4 cm``); a contact found but not sure enough to be
closed (``extras.contacts_suggested``) as its grey outline, labelled ``maybe ...`` with the
heatmap's peak in it. The checkbox in the header of the sidebar's
*Contacts* box (``scene.sketch2pose.show_contacts``) switches it off and on.

Where a pixel lies. ``scene.ensure_reference`` shows the sketch as an image Empty: in its local
XY plane the image spans ``empty_display_size`` along its larger side (the other side by the
image's aspect), its corner at ``empty_image_offset`` times that width and height, image up =
local +Y. A pixel (u right, v down) of a W x H sketch is therefore at local

    x = (offset_x + u / W) * width,   y = (offset_y + 1 - v / H) * height,   z = 0

and in the world at ``matrix_world`` times that, wherever the Empty was moved or scaled.

The draw callbacks only read: the result text on the armature (parsed once per change) and the
Empty's transform; they write nothing to the scene, draw nothing when the setting is off or the
result or the Empty is gone, and are never added in background mode (no viewport there).
"""
from __future__ import annotations

import bpy
import numpy as np

from . import scene

FILL = (1.0, 0.55, 0.0, 1.0)          # orange
EDGE = (0.08, 0.1, 0.22, 1.0)         # dark outline
LINE = (1.0, 0.55, 0.0, 0.8)
SUGGESTED = (0.45, 0.45, 0.45, 0.9)    # a contact found but not closed
DOT_RADIUS = 0.0035                    # of the sketch's larger side
LINE_WIDTH = 0.0015
LABEL_PX = 12

_handles = []                          # (region type, handle) of the draw callbacks we added
_cache = {"text": None, "result": None}


# ---------------------------------------------------------------------------- where (no gpu)
def image_plane_size(ref_obj, image_size) -> tuple:
    """(width, height) of the sketch on the image Empty, in its local units."""
    w, h = (float(v) for v in image_size)
    img = ref_obj.data
    if img is not None and getattr(img, "has_data", True):
        iw, ih = img.size[:]
        if iw > 0 and ih > 0:
            w, h = float(iw), float(ih)
    d = float(ref_obj.empty_display_size)
    if w >= h:
        return d, d * h / max(w, 1e-9)
    return d * w / max(h, 1e-9), d


def pixels_to_local(points_px, image_size, plane_size, offset) -> np.ndarray:
    """Sketch pixels (N, 2) (x right, y down) -> the image Empty's local frame (N, 3)."""
    p = np.asarray(points_px, float).reshape(-1, 2)
    W, H = (max(float(v), 1e-9) for v in image_size)
    pw, ph = plane_size
    return np.stack([(offset[0] + p[:, 0] / W) * pw,
                     (offset[1] + 1.0 - p[:, 1] / H) * ph,
                     np.zeros(len(p))], 1)


def pixels_to_world(ref_obj, image_size, points_px) -> np.ndarray:
    """Sketch pixels (N, 2) -> world points (N, 3) on the reference image Empty."""
    local = pixels_to_local(points_px, image_size, image_plane_size(ref_obj, image_size),
                            tuple(ref_obj.empty_image_offset))
    m = np.array(ref_obj.matrix_world)
    return local @ m[:3, :3].T + m[:3, 3]


def contact_label(contact) -> str:
    """The preview picture's label (``core.preview.contact_label``; no torch, no OpenCV)."""
    from .core.preview import contact_label as label
    return label(contact)


def suggestion_label(contact) -> str:
    """A suggested contact's label (``core.preview.suggestion_label``)."""
    from .core.preview import suggestion_label as label
    return label(contact)


def suggested_contacts(result) -> list:
    """The contacts the result found but did not close (``core.result.suggested_contacts``)."""
    from .core.result import suggested_contacts as found
    return found(result)


def stored_result(arm):
    """The result stored on ``arm``, parsed once per change of its text (draws are often)."""
    text = arm.get(scene.PROP_RESULT)
    if not text:
        return None
    if text != _cache["text"]:
        _cache["text"], _cache["result"] = text, scene.result_from_prop(arm)
    return _cache["result"]


def result_armature(context):
    """The active object when it is a result armature, else the scene's last result's."""
    obj = context.active_object
    if obj is not None and obj.type == "ARMATURE" and obj.get(scene.PROP_RESULT):
        return obj
    arm = context.scene.sketch2pose.armature
    if arm is not None and arm.get(scene.PROP_RESULT):
        return arm
    return None


def contact_draw_data(context):
    """What the overlay draws: a list (one per contact) of dicts with ``points`` (P, 3) world,
    ``centre`` (3,) world, ``normal`` (3,) of the sketch plane, ``radius`` (world units) and
    ``label``; None when there is nothing to draw (setting off, no result, no sketch Empty)."""
    try:
        settings = getattr(context.scene, "sketch2pose", None)
        if settings is None or not settings.show_contacts:
            return None
        arm = result_armature(context)
        ref = settings.reference
        if arm is None or ref is None or ref.type != "EMPTY" \
                or ref.name not in context.scene.objects:
            return None
        if context.view_layer is not None and not ref.visible_get(view_layer=context.view_layer):
            return None
        result = stored_result(arm)
        if result is None:
            return None
        m = np.array(ref.matrix_world)
        normal = m[:3, 2] / max(np.linalg.norm(m[:3, 2]), 1e-12)
        size = float(ref.empty_display_size) * float(np.linalg.norm(m[:3, 0]))
        out = []
        shown = [(c, False) for c in result.contacts] + \
            [(c, True) for c in suggested_contacts(result)]
        for c, suggested in shown:
            pts = np.asarray(c.points, float).reshape(-1, 2)
            if not len(pts):
                continue
            world = pixels_to_world(ref, result.image_size, pts)
            out.append({"points": world, "centre": world.mean(0), "normal": normal,
                        "radius": DOT_RADIUS * size, "line": LINE_WIDTH * size,
                        "label": suggestion_label(c) if suggested else contact_label(c),
                        "label_at": world[int(np.argmax(world @ m[:3, 0]))],
                        "suggested": suggested})
        return out
    except (ReferenceError, KeyError, ValueError, TypeError, AttributeError):
        return None          # an object removed or a result edited by hand: draw nothing


# ---------------------------------------------------------------------------- geometry
def _basis(normal):
    n = np.asarray(normal, float)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def disc_triangles(centres, radius, normal, segments=12) -> np.ndarray:
    """Triangles (T*3, 3) of flat discs around ``centres`` (N, 3) in the plane of ``normal``."""
    u, v = _basis(normal)
    a = np.linspace(0.0, 2 * np.pi, segments + 1)
    ring = radius * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)     # (S+1, 3)
    c = np.asarray(centres, float)[:, None, None, :]
    tri = np.stack([np.broadcast_to(np.zeros(3), (segments, 3)), ring[:-1], ring[1:]], 1)
    return (c + tri[None]).reshape(-1, 3)


def outline_triangles(points, width, normal) -> np.ndarray:
    """Triangles of a closed band of ``width`` through ``points`` (N, 3), in the plane."""
    p = np.asarray(points, float)
    if len(p) < 2:
        return np.zeros((0, 3))
    q = np.roll(p, -1, 0)
    d = q - p
    side = np.cross(np.asarray(normal, float), d)
    side /= np.linalg.norm(side, axis=1, keepdims=True) + 1e-12
    side *= width / 2
    a, b, c, e = p - side, p + side, q + side, q - side
    return np.stack([a, b, c, a, c, e], 1).reshape(-1, 3)


# ---------------------------------------------------------------------------- drawing
def _shader():
    import gpu
    for name in ("UNIFORM_COLOR", "3D_UNIFORM_COLOR"):     # 3.4+: UNIFORM_COLOR; older 3D_
        try:
            return gpu.shader.from_builtin(name)
        except (ValueError, TypeError):
            continue
    return None


def draw_view():
    """POST_VIEW callback: the contact dots and outlines in the sketch's plane."""
    data = contact_draw_data(bpy.context)
    if not data:
        return
    import gpu
    from gpu_extras.batch import batch_for_shader
    shader = _shader()
    if shader is None:
        return
    lift = 0.002                      # just in front of the sketch
    gpu.state.blend_set("ALPHA")
    gpu.state.depth_test_set("NONE")
    try:
        for c in data:
            n = c["normal"]
            pts = c["points"] + n * lift
            if c.get("suggested"):          # found, not closed: its grey outline alone
                parts = ((outline_triangles(pts, c["line"], n), SUGGESTED),)
            else:
                parts = ((outline_triangles(pts, c["line"], n), LINE),
                         (disc_triangles(pts, c["radius"] * 1.5, n), EDGE),
                         (disc_triangles(pts + n * lift, c["radius"], n), FILL))
            for tris, colour in parts:
                if not len(tris):
                    continue
                batch = batch_for_shader(shader, "TRIS",
                                         {"pos": tris.astype(np.float32).tolist()})
                shader.bind()
                shader.uniform_float("color", colour)
                batch.draw(shader)
    finally:
        gpu.state.blend_set("NONE")
        gpu.state.depth_test_set("NONE")


def draw_labels():
    """POST_PIXEL callback: each contact's label beside its region."""
    data = contact_draw_data(bpy.context)
    if not data:
        return
    import blf
    from bpy_extras.view3d_utils import location_3d_to_region_2d
    region, rv3d = bpy.context.region, bpy.context.region_data
    if region is None or rv3d is None:
        return
    scale = bpy.context.preferences.system.ui_scale
    font = 0
    try:
        blf.size(font, LABEL_PX * scale)
    except TypeError:                                      # Blender < 4.0 wants the dpi
        blf.size(font, int(LABEL_PX * scale), 72)
    blf.enable(font, blf.SHADOW)
    blf.shadow(font, 3, 1.0, 1.0, 1.0, 0.9)
    blf.shadow_offset(font, 1, -1)
    line = (LABEL_PX + 4) * scale
    placed = []                 # labels already drawn: (x, y); a label near one goes below it
    try:
        for c in data:
            p = location_3d_to_region_2d(region, rv3d, c["label_at"])
            if p is None:
                continue
            x, y = p.x + 8 * scale, p.y - 4 * scale
            while any(abs(x - px) < 120 * scale and abs(y - py) < line for px, py in placed):
                y -= line
            placed.append((x, y))
            blf.color(font, *EDGE)
            blf.position(font, x, y, 0)
            blf.draw(font, c["label"])
    finally:
        blf.disable(font, blf.SHADOW)


def redraw_views(context=None):
    """Ask every 3D View to redraw (the setting changed)."""
    wm = (context or bpy.context).window_manager
    for win in wm.windows:
        for area in win.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


# ---------------------------------------------------------------------------- registration
def add_handlers():
    if _handles:
        return
    sv = bpy.types.SpaceView3D
    _handles.append(("WINDOW", sv.draw_handler_add(draw_view, (), "WINDOW", "POST_VIEW")))
    _handles.append(("WINDOW", sv.draw_handler_add(draw_labels, (), "WINDOW", "POST_PIXEL")))


def remove_handlers():
    while _handles:
        region_type, handle = _handles.pop()
        try:
            bpy.types.SpaceView3D.draw_handler_remove(handle, region_type)
        except ValueError:
            pass
    _cache["text"] = _cache["result"] = None


def register():
    if not bpy.app.background:            # no viewport to draw in
        add_handlers()


def unregister():
    remove_handlers()
