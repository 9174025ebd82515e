"""The exports of the posed result: SMPL-X parameters (.json + .npz), BVH and FBX (Blender's
own exporters), each one operator on one base (``_Exporter``): the path is checked before
anything is written, and a failure is a one-line message."""
from __future__ import annotations

import os

import bpy
from bpy.props import StringProperty
from bpy_extras.io_utils import ExportHelper

from . import properties


def _unwritable(path):
    """Why ``path`` cannot be written (its folder is missing, a file, or read-only), or None."""
    folder = os.path.dirname(os.path.abspath(path)) or "."
    probe = folder
    while not os.path.exists(probe) and os.path.dirname(probe) != probe:
        probe = os.path.dirname(probe)                   # the first part that exists
    if not os.path.isdir(probe):
        return f"{probe} is a file, not a folder"
    if not os.access(probe, os.W_OK):
        return f"{probe} is not writable"
    if os.path.isdir(path):
        return "it is a folder"
    return None


class _selection:
    """Select exactly ``objects`` (first active) for an exporter; restore afterwards."""

    def __init__(self, context, objects):
        self.context, self.objects = context, [o for o in objects if o is not None]

    def __enter__(self):
        vl = self.context.view_layer
        self.prev_active = vl.objects.active
        self.prev_selected = [o for o in vl.objects if o.select_get()]
        for o in self.prev_selected:
            o.select_set(False)
        for o in self.objects:
            o.select_set(True)
        vl.objects.active = self.objects[0]

    def __exit__(self, *exc):
        vl = self.context.view_layer
        for o in self.objects:
            o.select_set(False)
        for o in self.prev_selected:
            if o.name in vl.objects:
                o.select_set(True)
        vl.objects.active = self.prev_active


class _Exporter(properties.NeedsResult):
    """An export of the posed result to ``self.filepath``: ``write(context)`` writes the files
    and returns their paths, reported as saved."""

    def execute(self, context):
        why = _unwritable(self.filepath)
        if why is None:
            try:
                written = self.write(context)
            except (OSError, RuntimeError) as e:
                why = " ".join(str(getattr(e, "strerror", None) or e).split())[:200]
            else:
                names = " and ".join(os.path.basename(str(p)) for p in written)
                self.report({"INFO"}, f"Saved {names}")
                return {"FINISHED"}
        self.report({"ERROR"}, f"cannot write {self.filepath}: {why}")
        return {"CANCELLED"}

    def write(self, context) -> list:
        raise NotImplementedError


class SKETCH2POSE_OT_export_smplx(_Exporter, bpy.types.Operator, ExportHelper):
    """Save the pose as SMPL-X parameters: a result .json and an .npz (smplx package names)"""
    bl_idname = "sketch2pose.export_smplx"
    bl_label = "Export SMPL-X"
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json;*.npz", options={"HIDDEN"})

    def write(self, context):
        out_dir, name = os.path.split(self.filepath)
        json_path, npz_path = properties.current_result(context).write(
            out_dir or ".", os.path.splitext(name)[0])
        return [json_path, npz_path]


class SKETCH2POSE_OT_export_bvh(_Exporter, bpy.types.Operator, ExportHelper):
    """Save the pose on the SMPL-X skeleton as BVH (Blender's BVH exporter, current frame)"""
    bl_idname = "sketch2pose.export_bvh"
    bl_label = "Export BVH"
    filename_ext = ".bvh"
    filter_glob: StringProperty(default="*.bvh", options={"HIDDEN"})

    def write(self, context):
        arm = properties.result_armature(context)
        frame = context.scene.frame_current
        with _selection(context, [arm]):
            with context.temp_override(active_object=arm, object=arm, selected_objects=[arm]):
                bpy.ops.export_anim.bvh(filepath=self.filepath, frame_start=frame,
                                        frame_end=frame, rotate_mode="NATIVE",
                                        root_transform_only=True)
        return [self.filepath]


class SKETCH2POSE_OT_export_fbx(_Exporter, bpy.types.Operator, ExportHelper):
    """Save the posed armature and body as FBX (Blender's FBX exporter)"""
    bl_idname = "sketch2pose.export_fbx"
    bl_label = "Export FBX"
    filename_ext = ".fbx"
    filter_glob: StringProperty(default="*.fbx", options={"HIDDEN"})

    def write(self, context):
        arm = properties.result_armature(context)
        with _selection(context, [arm, context.scene.sketch2pose.body]):
            bpy.ops.export_scene.fbx(filepath=self.filepath, use_selection=True,
                                     object_types={"ARMATURE", "MESH"},
                                     add_leaf_bones=False, bake_anim=False)
        return [self.filepath]


CLASSES = (SKETCH2POSE_OT_export_smplx, SKETCH2POSE_OT_export_bvh, SKETCH2POSE_OT_export_fbx)


register, unregister = bpy.utils.register_classes_factory(CLASSES)
