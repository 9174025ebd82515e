"""The drawn joints as an editable mesh on the sketch, and the refit after it is edited.

The joints object is a mesh of the 18 keypoints (vertex i = ``KEYPOINT_NAMES[i]``) on the
sketch; joints in its "Not Drawn" vertex group are fitted as not drawn (``read_joints_edit``
gives the artist's joints to Refit). Leaving its Edit Mode refits at once when "Refit After
Edit" is on and the last re-solve took under a second (the app handlers below, registered with
the correction operators).
"""
from __future__ import annotations

import json

import bpy
import numpy as np

from . import jobs, properties, scene
from .core.joint_names import KEYPOINT_INDEX, KEYPOINT_NAMES, SKETCH_BONES

JOINTS_EDIT_NAME = "Sketch2Pose Joints"
NOT_DRAWN_GROUP = "Not Drawn"
AUTO_REFIT_MAX_S = 1.0       # refit after an edit automatically while a re-solve is this fast


def joints_object(context):
    """The editable joints mesh of this scene, or None (never made, or deleted)."""
    obj = context.scene.sketch2pose_correct.joints
    if obj is None or obj.name not in context.scene.objects or obj.type != "MESH":
        return None
    return obj


def pixels_to_blender(result, kp) -> np.ndarray:
    s, bx, by = scene.image_similarity(result)
    z = scene._image_plane_depth(result) + 0.02
    kp = np.asarray(kp, float)
    viewer = np.stack([s * kp[:, 0] + bx, -s * kp[:, 1] + by, np.full(len(kp), z)], 1)
    return scene.to_blender(viewer)


def blender_to_pixels(result, co) -> np.ndarray:
    s, bx, by = scene.image_similarity(result)
    v = scene.from_blender(co)
    return np.stack([(v[:, 0] - bx) / s, (by - v[:, 1]) / s], 1)


def _joint_positions(result) -> np.ndarray:
    """Pixels of each keypoint: the drawn ones where drawn, the others where the fit put them."""
    from .core.readings import keypoint_joints      # torch: imported on first use
    kp = np.asarray(result.keypoints, float)
    s, bx, by = scene.image_similarity(result)
    fitted = keypoint_joints(result.joints_3d)
    px = np.stack([(fitted[:, 0] - bx) / s, (by - fitted[:, 1]) / s], 1)
    return np.where(kp[:, 2:3] > 0, kp[:, :2], px)


def ensure_joints_edit(context, result, obj=None):
    """The editable joints mesh over the sketch, placed from ``result`` (kept in Edit Mode)."""
    co = pixels_to_blender(result, _joint_positions(result))
    drawn = np.asarray(result.keypoints, float)[:, 2] > 0
    if obj is not None and (obj.name not in bpy.data.objects or obj.type != "MESH"
                            or len(obj.data.vertices) != len(KEYPOINT_NAMES)):
        obj = None
    if obj is None:
        mesh = bpy.data.meshes.new(JOINTS_EDIT_NAME)
        mesh.from_pydata(co.tolist(), [(KEYPOINT_INDEX[a], KEYPOINT_INDEX[b])
                                       for a, b in SKETCH_BONES], [])
        mesh.update()
        obj = bpy.data.objects.new(JOINTS_EDIT_NAME, mesh)
        scene.ensure_collection(context.scene).objects.link(obj)
        obj.show_in_front = True
        obj.display_type = "WIRE"
        obj.color = (0.1, 0.8, 1.0, 1.0)
        obj.vertex_groups.new(name=NOT_DRAWN_GROUP)
    group = obj.vertex_groups.get(NOT_DRAWN_GROUP) or obj.vertex_groups.new(name=NOT_DRAWN_GROUP)
    if obj.mode == "EDIT":
        import bmesh
        bm = bmesh.from_edit_mesh(obj.data)
        bm.verts.ensure_lookup_table()
        deform = bm.verts.layers.deform.verify()
        for v, c, d in zip(bm.verts, co, drawn):
            v.co = c
            if d:
                v[deform].pop(group.index, None)
            else:
                v[deform][group.index] = 1.0
        bmesh.update_edit_mesh(obj.data)
    else:
        obj.data.vertices.foreach_set("co", co.astype(np.float32).ravel())
        obj.data.update()
        group.remove(list(range(len(KEYPOINT_NAMES))))
        undrawn = [i for i in range(len(KEYPOINT_NAMES)) if not drawn[i]]
        if undrawn:
            group.add(undrawn, 1.0, "REPLACE")
    obj["sketch2pose_fitted"] = _joints_signature(co, drawn)
    return obj


def _joints_signature(co, drawn) -> str:
    return json.dumps([np.round(np.asarray(co, float), 4).tolist(), [bool(d) for d in drawn]])


def read_joints_edit(obj, result) -> np.ndarray:
    """The artist's joints (18, 3): pixels and confidence (0 for "Not Drawn"; a joint the
    artist marked drawn again gets confidence 1)."""
    if obj.mode == "EDIT":
        obj.update_from_editmode()
    n = len(KEYPOINT_NAMES)
    co = np.empty(n * 3, np.float32)
    obj.data.vertices.foreach_get("co", co)
    co = co.reshape(n, 3) @ np.array(obj.matrix_world.to_3x3()).T + np.array(
        obj.matrix_world.translation)
    group = obj.vertex_groups.get(NOT_DRAWN_GROUP)
    undrawn = np.zeros(n, bool)
    if group is not None:
        for v in obj.data.vertices:
            undrawn[v.index] = any(g.group == group.index and g.weight > 0.5 for g in v.groups)
    kp = np.asarray(result.keypoints, float).copy()
    was_drawn = kp[:, 2] > 0
    px = blender_to_pixels(result, co)
    moved = ~undrawn & (~was_drawn | (np.linalg.norm(px - kp[:, :2], axis=1) > 0.5))
    kp[moved, :2] = px[moved]
    kp[:, 2] = np.where(undrawn, 0.0, np.where(was_drawn, kp[:, 2], 1.0))
    return kp


def joints_edited(obj) -> bool:
    """Whether the joints mesh differs from where the last fit put it."""
    if obj is None or obj.name not in bpy.data.objects:
        return False
    n = len(obj.data.vertices)
    co = np.empty(n * 3, np.float32)
    obj.data.vertices.foreach_get("co", co)
    group = obj.vertex_groups.get(NOT_DRAWN_GROUP)
    drawn = [not (group is not None and any(g.group == group.index and g.weight > 0.5
                                            for g in v.groups)) for v in obj.data.vertices]
    return _joints_signature(co.reshape(n, 3), drawn) != obj.get("sketch2pose_fitted")


# ---------------------------------------------------------------------------------- auto refit
_SEEN = {"signature": None}   # joints as they were after an undo: not an edit to refit


def _joints_now(obj) -> str:
    n = len(obj.data.vertices)
    co = np.empty(n * 3, np.float32)
    obj.data.vertices.foreach_get("co", co)
    return json.dumps(np.round(co, 4).tolist()) + str(
        [len(v.groups) for v in obj.data.vertices])


def _on_undo(scene_, *args):
    obj = getattr(getattr(scene_, "sketch2pose_correct", None), "joints", None)
    if obj is not None and obj.name in bpy.data.objects and obj.type == "MESH":
        _SEEN["signature"] = _joints_now(obj)


def _on_depsgraph_update(scene_, depsgraph):
    """Leaving the joints' Edit Mode with moved joints refits (when a re-solve is fast)."""
    correct = getattr(scene_, "sketch2pose_correct", None)
    if correct is None or not correct.auto_refit or correct.joints is None:
        return
    obj = correct.joints
    if (obj.name not in scene_.objects or obj.type != "MESH" or obj.mode != "OBJECT"
            or jobs.current_job()):
        return
    if correct.last_solve_s > AUTO_REFIT_MAX_S or not joints_edited(obj):
        return
    if _joints_now(obj) == _SEEN["signature"]:
        return
    if not bpy.app.timers.is_registered(_auto_refit):
        bpy.app.timers.register(_auto_refit, first_interval=0.05)


def _auto_refit():
    ctx = bpy.context
    if properties.result_armature(ctx) is None or ctx.mode != "OBJECT":
        return None
    if joints_object(ctx) is None or not joints_edited(joints_object(ctx)):
        return None
    try:
        win = ctx.window_manager.windows[0] if ctx.window_manager.windows else None
        kw = {"window": win} if win is not None else {}
        how = "EXEC_DEFAULT"          # blocking in background mode (no events to invoke with)
        if win is not None and not bpy.app.background:
            how = "INVOKE_DEFAULT"    # modal in the UI: the panel goes on while it re-solves
            area = next((a for a in win.screen.areas if a.type == "VIEW_3D"), None)
            if area is not None:
                kw.update(area=area, region=next(r for r in area.regions
                                                 if r.type == "WINDOW"))
        with ctx.temp_override(**kw):
            bpy.ops.sketch2pose.refit(how, True)     # with its undo step
    except RuntimeError as e:
        print(f"Sketch2Pose: refit after edit: {e}")
    return None


def register():
    bpy.app.handlers.depsgraph_update_post.append(_on_depsgraph_update)
    bpy.app.handlers.undo_post.append(_on_undo)
    bpy.app.handlers.redo_post.append(_on_undo)


def unregister():
    for handlers, fn in ((bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update),
                         (bpy.app.handlers.undo_post, _on_undo),
                         (bpy.app.handlers.redo_post, _on_undo)):
        if fn in handlers:
            handlers.remove(fn)
    if bpy.app.timers.is_registered(_auto_refit):
        bpy.app.timers.unregister(_auto_refit)
