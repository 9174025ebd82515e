"""Blender UI for retargeting: settings, operators, the bone-map list and a panel box.

The add-on registers this module (``retarget.blender_ui.register()``) and calls
``draw_retarget_box(layout, context)`` from its own sidebar panel. Settings live in
``context.scene.retarget_settings`` (a RetargetSettings PropertyGroup): ``source`` (the SMPL-X
armature; the add-on sets it), ``target`` (the user's rig), the bone-map rows, ``keyframe``.
"""
from __future__ import annotations

import bpy
from bpy.props import (BoolProperty, CollectionProperty, IntProperty, PointerProperty,
                       StringProperty)
from bpy_extras.io_utils import ExportHelper, ImportHelper

from .bone_table import DESCRIPTIONS, SMPLX_JOINT_NAMES
from .detect import (BoneMapResult, apply_table, detect_bone_map, family_tables, load_bone_map,
                     save_bone_map)
from .transfer import RetargetError, retarget_pose


def _is_armature(_self, obj):
    return obj.type == "ARMATURE"


class RetargetMapRow(bpy.types.PropertyGroup):
    """One row of the bone map: an SMPL-X joint and the target bone that carries it."""
    joint: StringProperty(name="Joint", description="SMPL-X joint")
    bone: StringProperty(name="Bone", description="Target bone that follows this joint "
                                                  "(empty: not posed)")


class RetargetSettings(bpy.types.PropertyGroup):
    source: PointerProperty(name="Source", type=bpy.types.Object, poll=_is_armature,
                            description="The SMPL-X armature whose pose is copied (empty: "
                                        "the scene's SMPL-X armature)")
    target: PointerProperty(name="Retarget to", type=bpy.types.Object, poll=_is_armature,
                            description="Your rig: the armature that gets the pose")
    rows: CollectionProperty(type=RetargetMapRow)
    row_index: IntProperty(name="Row", default=0)
    map_target: StringProperty(name="Map made for", description="Armature the rows belong to")
    family: StringProperty(name="Rig family")
    drive: StringProperty(name="Driving")
    keyframe: BoolProperty(name="Insert keyframe", default=False,
                           description="Key the posed bones at the current frame")
    show_map: BoolProperty(name="Show bone map", default=False)
    last_report: StringProperty(name="Last result")


CLASSES_DATA = (RetargetMapRow, RetargetSettings)


def settings_of(context) -> RetargetSettings:
    return context.scene.retarget_settings


_SOURCE_BONES = ("pelvis", "left_hip", "right_hip", "spine3", "left_shoulder", "right_shoulder",
                 "left_wrist", "right_wrist")


def source_of(context):
    """The panel's source, or else the scene's SMPL-X armature (bones named as the joints)."""
    settings = settings_of(context)
    if settings.source is not None:
        return settings.source
    for obj in context.scene.objects:
        if obj.type == "ARMATURE" and obj != settings.target and all(
                n in obj.data.bones for n in _SOURCE_BONES):
            return obj
    return None


def rows_to_map(settings) -> BoneMapResult:
    """The rows as a map, with the rig-level settings of the family they were detected as."""
    result = BoneMapResult.from_dict({"family": settings.family or "custom",
                                      "mapping": {r.joint: r.bone for r in settings.rows if r.bone}})
    table = next((t for t in family_tables() if t["family"] == settings.family), None)
    if table is not None:
        apply_table(result, table)
    return result


def map_to_rows(settings, bone_map: BoneMapResult, target_name: str):
    settings.rows.clear()
    for joint in SMPLX_JOINT_NAMES:
        row = settings.rows.add()
        row.joint = joint
        row.bone = bone_map.mapping.get(joint, "")
    settings.family = bone_map.family
    settings.drive = bone_map.drive
    settings.map_target = target_name


def _current_map(settings):
    """The rows when they belong to the chosen target, else a freshly detected map."""
    if settings.rows and settings.map_target == settings.target.name:
        return rows_to_map(settings)
    result = detect_bone_map(settings.target)
    map_to_rows(settings, result, settings.target.name)
    return result


class RETARGET_OT_detect_map(bpy.types.Operator):
    """Detect which bone of the target rig carries each SMPL-X joint"""
    bl_idname = "retarget.detect_map"
    bl_label = "Detect Bone Map"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return settings_of(context).target is not None

    def execute(self, context):
        settings = settings_of(context)
        result = detect_bone_map(settings.target)
        map_to_rows(settings, result, settings.target.name)
        settings.show_map = True
        level = {"WARNING"} if result.missing_required else {"INFO"}
        self.report(level, result.summary() + (". " + result.notes[-1] if result.notes else ""))
        return {"FINISHED"}


class RETARGET_OT_copy_pose(bpy.types.Operator):
    """Copy the SMPL-X armature's pose onto the target rig (one undo step)"""
    bl_idname = "retarget.copy_pose"
    bl_label = "Retarget Pose"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        s = settings_of(context)
        if s.target is None:
            cls.poll_message_set("Pick the rig to pose in 'Retarget to'")
            return False
        if source_of(context) is None:
            cls.poll_message_set("No SMPL-X armature in the scene: pose a sketch first")
            return False
        return True

    def execute(self, context):
        settings = settings_of(context)
        try:
            bone_map = _current_map(settings)
            report = retarget_pose(source_of(context), settings.target, bone_map=bone_map,
                                   keyframe=settings.keyframe, context=context)
        except (RetargetError, ValueError) as exc:
            settings.last_report = str(exc).splitlines()[0]
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        settings.last_report = report.summary()
        self.report({"INFO"}, report.summary())
        return {"FINISHED"}


class RETARGET_OT_save_map(bpy.types.Operator, ExportHelper):
    """Save the bone map as a JSON file you can edit"""
    bl_idname = "retarget.save_map"
    bl_label = "Save Bone Map"
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        return len(settings_of(context).rows) > 0

    def execute(self, context):
        try:
            path = save_bone_map(rows_to_map(settings_of(context)), self.filepath)
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Saved {path}")
        return {"FINISHED"}


class RETARGET_OT_load_map(bpy.types.Operator, ImportHelper):
    """Load a bone map JSON file for the target rig"""
    bl_idname = "retarget.load_map"
    bl_label = "Load Bone Map"
    bl_options = {"REGISTER", "UNDO"}
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        return settings_of(context).target is not None

    def execute(self, context):
        settings = settings_of(context)
        try:
            bone_map = load_bone_map(self.filepath)
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        map_to_rows(settings, bone_map, settings.target.name)
        settings.show_map = True
        names = {b.name for b in settings.target.data.bones}
        absent = [b for b in bone_map.mapping.values() if b not in names]
        if absent:
            self.report({"WARNING"}, "The target has no bones named: " + ", ".join(absent))
        return {"FINISHED"}


class RETARGET_UL_bone_map(bpy.types.UIList):
    """Rows of the bone map: joint name, and a bone picker from the target armature."""
    bl_idname = "RETARGET_UL_bone_map"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        target = settings_of(context).target
        row = layout.row(align=True)
        split = row.split(factor=0.45)
        split.label(text=item.joint, icon="BONE_DATA" if item.bone else "BLANK1")
        if target is not None and target.type == "ARMATURE":
            split.prop_search(item, "bone", target.data, "bones", text="")
        else:
            split.prop(item, "bone", text="")

    def filter_items(self, context, data, propname):
        items = getattr(data, propname)
        flags = [self.bitflag_filter_item] * len(items)
        if self.filter_name:
            needle = self.filter_name.lower()
            for i, item in enumerate(items):
                if needle not in item.joint.lower() and needle not in item.bone.lower():
                    flags[i] = 0
        return flags, []


def draw_retarget_box(layout, context):
    """The retarget box for a sidebar panel: source, target, map, options and the button."""
    settings = settings_of(context)
    box = layout.box()
    box.label(text="Retarget", icon="ARMATURE_DATA")
    col = box.column(align=True)
    col.prop(settings, "source")
    if settings.source is None:
        found = source_of(context)
        col.label(text=f"Using '{found.name}'" if found else "No SMPL-X armature yet",
                  icon="INFO")
    col.prop(settings, "target")
    row = box.row(align=True)
    row.operator(RETARGET_OT_detect_map.bl_idname, icon="VIEWZOOM")
    row.operator(RETARGET_OT_load_map.bl_idname, text="", icon="FILE_FOLDER")
    row.operator(RETARGET_OT_save_map.bl_idname, text="", icon="FILE_TICK")
    if settings.rows and settings.target is not None:
        mapped = sum(1 for r in settings.rows if r.bone)
        header = box.row()
        header.prop(settings, "show_map", icon="TRIA_DOWN" if settings.show_map else "TRIA_RIGHT",
                    emboss=False, text=f"{settings.family}: {mapped} of {len(settings.rows)} mapped")
        if settings.map_target != settings.target.name:
            box.label(text=f"Map was made for '{settings.map_target}'", icon="ERROR")
        if settings.drive:
            box.label(text=f"Driving {settings.drive}", icon="CON_ARMATURE")
        if settings.show_map:
            box.template_list(RETARGET_UL_bone_map.bl_idname, "", settings, "rows", settings,
                              "row_index", rows=6)
            if 0 <= settings.row_index < len(settings.rows):
                row = settings.rows[settings.row_index]
                box.label(text=DESCRIPTIONS.get(row.joint, row.joint))
    box.prop(settings, "keyframe")
    box.operator(RETARGET_OT_copy_pose.bl_idname, icon="POSE_HLT")
    if settings.last_report:
        box.label(text=settings.last_report)


CLASSES = CLASSES_DATA + (RETARGET_OT_detect_map, RETARGET_OT_copy_pose, RETARGET_OT_save_map,
                          RETARGET_OT_load_map, RETARGET_UL_bone_map)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.retarget_settings = PointerProperty(type=RetargetSettings)


def unregister():
    del bpy.types.Scene.retarget_settings
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
