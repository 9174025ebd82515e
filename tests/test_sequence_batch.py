"""A sequence keyed on a rig headless (``python -m sketch2pose_addon.batch --sequence``)."""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import bpy  # noqa: F401  (a failing import must fail the tests, not skip them)
from retarget_rigs import mixamo_rig_file

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data" / "sequence"


def _rig_rotations(path: Path, rig_name: str, frame: int | None = None) -> dict:
    """The rig's bones' rotations (armature space) in a saved .blend, at ``frame``."""
    bpy.ops.wm.open_mainfile(filepath=str(path))
    sc = bpy.context.scene
    if frame is not None:
        sc.frame_set(frame)
    bpy.context.view_layer.update()
    rig = bpy.data.objects[rig_name]
    return {pb.name: pb.matrix.to_quaternion() for pb in rig.pose.bones}


def _key_frames(obj) -> set:
    from sketch2pose_addon.keys import _fcurves
    return {round(kp.co[0]) for fc in _fcurves(obj) for kp in fc.keyframe_points}


def test_eight_drawings_of_a_clip_keyed_on_a_mixamo_rig_equal_each_drawing_alone(tmp_path,
                                                                                 registered):
    """8 drawings of one held-out clip -> one action with 8 keys on the rig, frames 1, 5, ...,
    29; each key, where the neighbours kept the drawing's own reading, equals the batch's
    single-drawing result for that image on the same rig within 1 degree per bone."""
    truth = json.loads((DATA / "truth.json").read_text())
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    rig = mixamo_rig_file(tmp_path / "rig.blend", env, ROOT)
    images, joints = [], []
    for d in truth["drawings"]:
        images.append(str(DATA / d["image"]))
        j = tmp_path / (Path(d["image"]).stem + "_joints.json")
        j.write_text(json.dumps({"keypoints": d["keypoints"]}))
        joints.append(str(j))
    common = [*images, *sum((["--keypoints", j] for j in joints), []), "--rig", str(rig),
              "--rig-object", "Hero", "--threads", "1"]
    seq_out, one_out = tmp_path / "sequence", tmp_path / "alone"
    proc = subprocess.run([sys.executable, "-m", "sketch2pose_addon.batch", *common,
                           "--sequence", "--frame-start", "1", "--frame-step", "4",
                           "--out", str(seq_out)], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "8 sketches keyed" in proc.stdout
    for name in ("sequence.blend", "sequence.bvh", "sequence.fbx"):
        assert (seq_out / name).stat().st_size > 0, name
    bvh = (seq_out / "sequence.bvh").read_text()
    assert "Frames: 29" in bvh and "ROOT Hips" in bvh      # the rig's own bones
    proc = subprocess.run([sys.executable, "-m", "sketch2pose_addon.batch", *common,
                           "--no-preview", "--out", str(one_out)], capture_output=True,
                          text=True, env=env, cwd=tmp_path, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr

    bpy.ops.wm.open_mainfile(filepath=str(seq_out / "sequence.blend"))
    hero = bpy.data.objects["Hero"]
    frames = [1 + 4 * i for i in range(8)]
    assert _key_frames(hero) == set(frames)
    assert hero.animation_data.action is not None
    arm = bpy.context.scene.sketch2pose.armature
    assert _key_frames(arm) == set(frames)
    compared = 0
    for i, d in enumerate(truth["drawings"]):
        stem = Path(d["image"]).stem
        reading = json.loads((seq_out / f"{stem}.json").read_text())["extras"]["sequence"]
        assert reading["index"] == i
        if reading["reading"] != "own":
            continue
        keyed = _rig_rotations(seq_out / "sequence.blend", "Hero", frames[i])
        alone = _rig_rotations(one_out / f"{stem}.blend", "Hero")
        worst = max(math.degrees(keyed[n].rotation_difference(alone[n]).angle) for n in alone)
        assert worst < 1.0, (stem, worst)
        compared += 1
    assert compared >= 6
    bpy.ops.wm.read_homefile(use_empty=True)
