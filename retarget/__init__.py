"""Retargeting: copy a pose from the SMPL-X armature onto the user's own rig.

    import retarget
    result = retarget.detect_bone_map(rig)           # BoneMapResult(family, mapping, unmapped, notes)
    report = retarget.retarget_pose(smplx_armature, rig, bone_map=result, keyframe=True)
    retarget.save_bone_map(result, "my_rig.json"); retarget.load_bone_map("my_rig.json")

Knows nothing of how the source pose was made. ``bone_table`` and ``detect`` are pure Python;
``transfer`` (the pose copy) and ``blender_ui`` (the operator and panel parts) need Blender.
"""
from .bone_table import SMPLX_JOINT_NAMES, describe
from .detect import BoneMapResult, detect_bone_map, family_tables, load_bone_map, save_bone_map

# the pose transfer needs Blender (bpy, mathutils): imported on first use, so that the bone
# tables and the detection import without it
_TRANSFER = ("RetargetError", "RetargetReport", "plan_pose", "retarget_pose")


def __getattr__(name):
    if name in _TRANSFER:
        from . import transfer
        return getattr(transfer, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["BoneMapResult", "RetargetError", "RetargetReport", "SMPLX_JOINT_NAMES", "describe",
           "detect_bone_map", "family_tables", "load_bone_map", "plan_pose", "retarget_pose",
           "save_bone_map"]
