"""Retargeting: copy a pose from the SMPL-X armature onto the user's own rig.

    import retarget
    result = retarget.detect_bone_map(rig)           # BoneMapResult(family, mapping, unmapped, notes)
    report = retarget.retarget_pose(smplx_armature, rig, bone_map=result, keyframe=True)
    retarget.save_bone_map(result, "my_rig.json"); retarget.load_bone_map("my_rig.json")

Knows nothing of how the source pose was made. ``blender_ui`` holds the operator and panel parts.
"""
from .bone_table import SMPLX_JOINT_NAMES, describe
from .detect import BoneMapResult, detect_bone_map, family_tables, load_bone_map, save_bone_map
from .transfer import RetargetError, RetargetReport, plan_pose, retarget_pose

__all__ = ["BoneMapResult", "RetargetError", "RetargetReport", "SMPLX_JOINT_NAMES", "describe",
           "detect_bone_map", "family_tables", "load_bone_map", "plan_pose", "retarget_pose",
           "save_bone_map"]
