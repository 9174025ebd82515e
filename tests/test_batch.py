"""Headless batch posing (``python -m sketch2pose_addon.batch``, the bpy module)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parent.parent
SKETCH = ROOT / "sketch2pose_addon" / "examples" / "char1.png"


def test_batch_on_a_folder_with_one_bad_file_and_a_rig(tmp_path):
    from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES
    from sketch2pose_addon.core.result import read_result
    images = tmp_path / "sketches"
    images.mkdir()
    (images / "char1.png").write_bytes(SKETCH.read_bytes())
    (images / "torn.png").write_bytes(SKETCH.read_bytes()[:3000])
    args = [str(p) for p in sorted(images.iterdir())]
    # the hand-made joints: batch behaviour, not the networks' accuracy
    ann = json.loads((ROOT / "sketch2pose_addon" / "examples" / "char1.annotation.json").read_text())["keypoints"]
    kp = {n: list(ann[n]) + [1.0] for n in KEYPOINT_NAMES
          if n in ann and not n.endswith("_toe")}
    joints = tmp_path / "char1_joints.json"
    joints.write_text(json.dumps({"keypoints": kp}))
    args += ["--keypoints", str(joints)]
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    # the user's rig: a Mixamo-named character in an A-pose, in its own .blend
    rig = tmp_path / "rig.blend"
    make_rig = ("import sys, bpy; sys.path.insert(0, 'tests'); "
                "from retarget_rigs import build_rig; bpy.ops.wm.read_homefile(use_empty=True); "
                "build_rig('mixamo', rest_pose='A', name='Hero'); "
                f"bpy.ops.wm.save_as_mainfile(filepath={str(rig)!r})")
    subprocess.run([sys.executable, "-c", make_rig], check=True, env=env, cwd=ROOT,
                   capture_output=True, timeout=120)
    args += ["--rig", str(rig), "--rig-object", "Hero"]
    proc = subprocess.run([sys.executable, "-m", "sketch2pose_addon.batch", *args,
                           "--out", str(out)], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=300)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "torn.png: FAILED" in proc.stderr and "not a readable image" in proc.stderr
    assert "1 of 2 sketches posed" in proc.stdout
    assert "Retargeted" in proc.stdout and "(mixamo)" in proc.stdout
    for name in ("char1.blend", "char1.json", "char1.npz", "char1_preview.png"):
        assert (out / name).stat().st_size > 0, name
    assert not list(out.glob("torn*"))
    res = read_result(out / "char1.json")
    assert res.joints_3d.shape == (55, 3) and np.isfinite(res.joints_3d).all()
    import cv2
    preview = cv2.imread(str(out / "char1_preview.png"))
    assert preview.shape[0] == 480 and preview.shape[1] > 3 * 300
    # the .blend holds the posed armature, the body, the packed sketch and the posed rig
    check = ("import bpy, sys; a = bpy.data.objects['Sketch2Pose Armature']; "
             "hero = bpy.data.objects['Hero']; "
             "posed = sum(pb.matrix_basis.to_quaternion().angle > 0.05 for pb in hero.pose.bones); "
             "print(posed > 10, len(a.data.bones), bpy.data.objects['Sketch2Pose Body'].type, "
             "bool(bpy.data.objects['Sketch2Pose Sketch'].data.packed_file))")
    proc = subprocess.run([sys.executable, "-c",
                           f"import bpy; bpy.ops.wm.open_mainfile(filepath={str(out / 'char1.blend')!r}); " + check],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.stdout.split()[-4:] == ["True", "55", "MESH", "True"], proc.stdout + proc.stderr
