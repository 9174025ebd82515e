"""Pose from Sketches in Blender: drawings keyed on the active rig, a key corrected afterwards,
and a cancelled run that leaves the scene as it was."""
import math
import sys
import time
from pathlib import Path

import bpy  # noqa: F401  (a failing import must fail the tests, not skip them)

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data" / "sequence"
NAMES = ("frame_01.jpg", "frame_02.jpg", "frame_03.jpg")


def _hero():
    sys.path.insert(0, str(ROOT / "tests"))
    from retarget_rigs import build_rig
    bpy.ops.wm.read_homefile(use_empty=True)
    rig = build_rig("mixamo", rest_pose="A", name="Hero")
    bpy.context.view_layer.objects.active = rig
    rig.select_set(True)
    return rig


def _rotations(rig, frame):
    bpy.context.scene.frame_set(frame)
    bpy.context.view_layer.update()
    return {pb.name: pb.matrix.to_quaternion() for pb in rig.pose.bones}


def _worst(a, b):
    return max(math.degrees(a[n].rotation_difference(b[n]).angle) for n in a)


def test_three_drawings_keyed_on_the_rig_and_one_key_flipped_afterwards(registered):
    from sketch2pose_addon import keys, scene
    from sketch2pose_addon.core import corrections
    from sketch2pose_addon.keys import _fcurves
    rig = _hero()
    res = bpy.ops.sketch2pose.pose_from_sketches(
        directory=str(DATA), files=[{"name": n} for n in NAMES], frame_start=1, frame_step=4,
        execution="BLOCKING")
    assert res == {"FINISHED"}
    sc = bpy.context.scene
    arm = sc.sketch2pose.armature
    seq = keys.sequence_of(arm)
    assert seq["frames"] == [1, 5, 9] and seq["rig"] == "Hero" and len(seq["results"]) == 3
    for obj in (rig, arm):
        assert {round(k.co[0]) for fc in _fcurves(obj) for k in fc.keyframe_points} == {1, 5, 9}
    assert (sc.frame_start, sc.frame_end) == (1, 9)
    before = {f: _rotations(rig, f) for f in (1, 5, 9)}
    assert _worst(before[1], before[5]) > 5          # the keys are the drawings' own poses
    # at a key's frame, that drawing is the shown result (its sketch behind the armature)
    sc.frame_set(5)
    shown = scene.result_from_prop(arm)
    assert Path(shown.image_path).name == "frame_02.jpg"
    facing = corrections.facing_of(shown.joints_3d)[0]
    # Flip Facing there re-solves that drawing and re-keys frame 5 only
    assert bpy.ops.sketch2pose.flip_facing() == {"FINISHED"}
    after = {f: _rotations(rig, f) for f in (1, 5, 9)}
    assert _worst(before[1], after[1]) < 0.01 and _worst(before[9], after[9]) < 0.01
    assert _worst(before[5], after[5]) > 20
    seq = keys.sequence_of(arm)
    from sketch2pose_addon.core.result import result_from_text
    assert corrections.facing_of(result_from_text(seq["results"][1]).joints_3d)[0] != facing
    # the rig's pose at frame 5 is the corrected reading retargeted: the SMPL-X armature's
    # key and the rig's agree with a fresh retarget of it
    sc.frame_set(5)
    bpy.context.view_layer.update()
    keyed = {pb.name: pb.matrix.to_quaternion() for pb in rig.pose.bones}
    keys.retarget_onto(arm, rig)
    bpy.context.view_layer.update()
    fresh = {pb.name: pb.matrix.to_quaternion() for pb in rig.pose.bones}
    assert _worst(keyed, fresh) < 1.0


def test_a_cancelled_sequence_leaves_the_scene_as_it_was(registered):
    from sketch2pose_addon import jobs
    rig = _hero()
    objects = sorted(o.name for o in bpy.data.objects)
    actions = len(bpy.data.actions)
    res = bpy.ops.sketch2pose.pose_from_sketches(
        directory=str(DATA), files=[{"name": n} for n in NAMES], execution="THREAD")
    assert res == {"FINISHED"}
    job = jobs.current_job()
    assert job is not None
    job.cancel()
    t0 = time.perf_counter()
    while jobs.current_job() is not None and time.perf_counter() - t0 < 300:
        jobs.pump_job()
        time.sleep(0.05)
    assert job.outcome == "cancelled"
    assert sorted(o.name for o in bpy.data.objects) == objects
    assert len(bpy.data.actions) == actions and rig.animation_data is None


def test_no_drawings_is_refused_with_a_message(registered, tmp_path):
    import pytest
    _hero()
    with pytest.raises(RuntimeError, match="no drawings to pose"):    # the operator's report
        bpy.ops.sketch2pose.pose_from_sketches(directory=str(tmp_path), execution="BLOCKING")
    assert "no drawings" in bpy.context.window_manager.sketch2pose_job.message
    assert not bpy.data.actions
