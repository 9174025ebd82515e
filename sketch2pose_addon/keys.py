"""A sequence of drawings keyed in the scene: one key per drawing on the SMPL-X armature and on
the user's rig (retargeted), and the drawing of the key at the current frame as the shown
result, so that the corrections re-solve it and re-key it.

The armature keeps the sequence in ``PROP_SEQUENCE`` (JSON: the key frames, each key's result
text, the rig's name). When the current frame is one of the key frames, the armature's result
(``scene.PROP_RESULT``, what Flip / Refit / Next Solution read) and the reference image are
that drawing's (``show_key``, run on frame change); a correction that then puts its result into
the scene re-keys that frame (``rekey_current``).

Keys are continuous: a quaternion key takes the sign on the previous key's side (q and -q are
one rotation; Blender interpolates the four numbers, so the wrong sign would swing the bone
the long way round), an Euler key the angles nearest the previous key's.
"""
from __future__ import annotations

import json

import bpy
from mathutils import Euler, Quaternion

from . import retarget_link, scene
from .core.errors import InputError
from .core.result import result_from_text, result_to_text

PROP_SEQUENCE = "sketch2pose_sequence"


# ---------------------------------------------------------------------------------- fcurves
def _fcurves(obj):
    """The F-curves of ``obj``'s action (Blender 4.4+ slotted actions and the older API)."""
    ad = obj.animation_data
    action = ad.action if ad is not None else None
    if action is None:
        return []
    if getattr(action, "layers", None):
        from bpy_extras import anim_utils
        bag = anim_utils.action_get_channelbag_for_slot(action, ad.action_slot)
        return list(bag.fcurves) if bag is not None else []
    return list(getattr(action, "fcurves", []))


def _key_before(obj, frame) -> float | None:
    """The last key frame of ``obj`` before ``frame``, or None."""
    best = None
    for fc in _fcurves(obj):
        for kp in fc.keyframe_points:
            f = kp.co[0]
            if f < frame - 1e-6 and (best is None or f > best):
                best = f
    return best


def _values_at(obj, data_path, n, frame) -> list | None:
    curves = {fc.array_index: fc for fc in _fcurves(obj) if fc.data_path == data_path}
    if len(curves) < n:
        return None
    return [curves[i].evaluate(frame) for i in range(n)]


def key_pose(obj, frame: int) -> int:
    """Key every pose bone of ``obj`` (rotation in its own mode, and location) at ``frame``,
    continuous with the key before. Returns the number of bones keyed."""
    before = _key_before(obj, frame)
    for pb in obj.pose.bones:
        base = f'pose.bones["{bpy.utils.escape_identifier(pb.name)}"]'
        mode = pb.rotation_mode
        if mode == "QUATERNION":
            prev = _values_at(obj, base + ".rotation_quaternion", 4, before) \
                if before is not None else None
            q = pb.rotation_quaternion.copy()
            if prev is not None and q.dot(Quaternion(prev)) < 0:
                pb.rotation_quaternion = -q
            path = "rotation_quaternion"
        elif mode == "AXIS_ANGLE":
            path = "rotation_axis_angle"
        else:
            prev = _values_at(obj, base + ".rotation_euler", 3, before) \
                if before is not None else None
            if prev is not None:
                pb.rotation_euler = pb.rotation_euler.to_matrix().to_euler(mode, Euler(prev, mode))
            path = "rotation_euler"
        pb.keyframe_insert(path, frame=frame, group=pb.name)
        pb.keyframe_insert("location", frame=frame, group=pb.name)
    return len(obj.pose.bones)


# ---------------------------------------------------------------------------------- retarget
def retarget_onto(source, rig, context=None):
    """Pose ``rig`` like the SMPL-X armature ``source`` (the retarget package, detected map);
    raises InputError with the reason when it cannot."""
    rt = retarget_link.package()
    if rt is None:
        raise InputError("the retarget package is not installed beside the add-on")
    try:
        return rt.retarget_pose(source, rig, context=context)
    except rt.RetargetError as e:
        raise InputError(f"retarget onto {rig.name!r}: {e}") from None


# ---------------------------------------------------------------------------------- sequence
def sequence_of(arm) -> dict | None:
    """The sequence stored on the armature: {"frames": [...], "results": [text, ...],
    "rig": name or ""}, or None."""
    text = arm.get(PROP_SEQUENCE) if arm is not None else None
    if not text:
        return None
    try:
        d = json.loads(text)
    except ValueError:
        return None
    return d if isinstance(d, dict) and d.get("frames") else None


def rig_of(arm):
    seq = sequence_of(arm)
    name = (seq or {}).get("rig") or ""
    obj = bpy.data.objects.get(name) if name else None
    return obj if obj is not None and obj.type == "ARMATURE" else None


def _key_one(context, arm, result, frame, rig=None):
    """Pose the SMPL-X armature with ``result`` and key it at ``frame``; the rig retargeted
    from it and keyed too."""
    sc = context.scene
    if sc.frame_current != frame:
        sc.frame_set(frame)
    settings = sc.sketch2pose
    scene.apply_pose(arm, scene.effective_smplx(arm, settings, result.smplx),
                     pelvis_viewer=result.joints_3d[0])
    key_pose(arm, frame)
    if rig is not None:
        context.view_layer.update()
        retarget_onto(arm, rig, context)
        key_pose(rig, frame)


def key_sequence_steps(context, settings, results, frames, rest, rig=None, image=None,
                       progress=None):
    """Generator: the first drawing's result into the scene as Pose from Sketch puts it (the
    SMPL-X armature, the body, the sketch), then one key per drawing at ``frames`` on the
    armature and on ``rig`` (retargeted), a slice per key. The armature then remembers the
    sequence (``PROP_SEQUENCE``); the scene's frame range spans the keys."""
    if len(results) != len(frames):
        raise ValueError("one frame per drawing")
    yield from scene.apply_result_steps(context, settings, results[0], rest, image=image)
    arm = settings.armature
    arm.animation_data_create()
    if rig is not None:
        rig.animation_data_create()
    for i, (result, frame) in enumerate(zip(results, frames)):
        _key_one(context, arm, result, frame, rig)
        if progress is not None:
            progress(i + 1, len(results))
        yield
    arm[PROP_SEQUENCE] = json.dumps({"frames": [int(f) for f in frames],
                                     "results": [result_to_text(r) for r in results],
                                     "rig": rig.name if rig is not None else ""})
    sc = context.scene
    sc.frame_start, sc.frame_end = int(frames[0]), int(frames[-1])
    sc.frame_set(int(frames[0]))
    show_key(sc)


def key_index(arm, frame) -> int | None:
    seq = sequence_of(arm)
    if seq is None:
        return None
    try:
        return [int(f) for f in seq["frames"]].index(int(frame))
    except ValueError:
        return None


def show_key(sc) -> bool:
    """At a key frame of the scene's sequence: that drawing's result becomes the armature's
    shown result and its sketch the reference image. True when it changed them."""
    settings = getattr(sc, "sketch2pose", None)
    arm = settings.armature if settings is not None else None
    i = key_index(arm, sc.frame_current) if arm is not None else None
    if i is None:
        return False
    text = sequence_of(arm)["results"][i]
    if arm.get(scene.PROP_RESULT) == text:
        return False
    arm[scene.PROP_RESULT] = text
    result = result_from_text(text)
    ref = settings.reference
    if ref is not None and ref.name in bpy.data.objects and result.image_path:
        try:
            image = bpy.data.images.load(result.image_path, check_existing=True)
            coll = scene.ensure_collection(sc)
            settings.reference = scene.ensure_reference(coll, result.image_path, result, ref,
                                                        image=image)
        except RuntimeError:         # the drawing's file is gone: keep the sketch shown
            pass
    return True


def rekey_current(context, result) -> bool:
    """After a correction put ``result`` into the scene: at a key frame of the sequence, that
    key becomes the corrected pose (the armature's and the rig's keys, the stored result).
    True when a key was replaced."""
    sc = context.scene
    arm = sc.sketch2pose.armature
    i = key_index(arm, sc.frame_current) if arm is not None else None
    if i is None:
        return False
    seq = sequence_of(arm)
    frame = int(seq["frames"][i])
    _key_one(context, arm, result, frame, rig_of(arm))
    seq["results"][i] = result_to_text(result)
    arm[PROP_SEQUENCE] = json.dumps(seq)
    return True


@bpy.app.handlers.persistent
def _on_frame_change(sc, *args):
    try:
        show_key(sc)
    except (ReferenceError, AttributeError, KeyError):
        pass


def register():
    if _on_frame_change not in bpy.app.handlers.frame_change_post:
        bpy.app.handlers.frame_change_post.append(_on_frame_change)


def unregister():
    if _on_frame_change in bpy.app.handlers.frame_change_post:
        bpy.app.handlers.frame_change_post.remove(_on_frame_change)
