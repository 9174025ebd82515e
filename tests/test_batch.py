"""Headless batch posing (``python -m sketch2pose_addon.batch``, the bpy module)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

import bpy  # noqa: F401  (a failing import must fail the tests, not skip them)
from retarget_rigs import mixamo_rig_file

ROOT = Path(__file__).resolve().parent.parent
SKETCH = ROOT / "sketch2pose_addon" / "examples" / "char1.png"


def test_batch_on_a_folder_with_one_bad_file_and_a_rig(tmp_path):
    from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES
    from sketch2pose_addon.core.result import read_result
    images = tmp_path / "sketches"
    images.mkdir()
    (images / "char1.png").write_bytes(SKETCH.read_bytes())
    (images / "torn.png").write_bytes(SKETCH.read_bytes()[:3000])
    other = tmp_path / "other"
    other.mkdir()
    (other / "char1.png").write_bytes(SKETCH.read_bytes())   # same name, another folder
    args = [str(p) for p in sorted(images.iterdir())] + [str(other / "char1.png")]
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
    rig = mixamo_rig_file(tmp_path / "rig.blend", env, ROOT)
    args += ["--rig", str(rig), "--rig-object", "Hero"]
    proc = subprocess.run([sys.executable, "-m", "sketch2pose_addon.batch", *args,
                           "--out", str(out)], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=300)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "torn.png: FAILED" in proc.stderr and "not a readable image" in proc.stderr
    assert "2 of 3 sketches posed" in proc.stdout
    assert "Retargeted" in proc.stdout and "(mixamo)" in proc.stdout
    for name in ("char1.blend", "char1.json", "char1.npz", "char1_preview.png",
                 "char1_.blend", "char1_.json", "char1_.npz", "char1__preview.png"):
        assert (out / name).stat().st_size > 0, name
    # the second char1.png did not overwrite the first: each result names its own file
    assert json.loads((out / "char1.json").read_text())["image"]["path"] == str(images / "char1.png")
    assert json.loads((out / "char1_.json").read_text())["image"]["path"] == str(other / "char1.png")
    assert not list(out.glob("torn*"))
    res = read_result(out / "char1.json")
    assert res.joints_3d.shape == (55, 3) and np.isfinite(res.joints_3d).all()
    import cv2
    preview = cv2.imread(str(out / "char1_preview.png"))
    # the command line's preview: sketch + fit | front | side, each panel 360 px
    assert preview.shape == (360, 3 * 360, 3)
    from sketch2pose_addon.core.preview import preview_image
    from sketch2pose_addon.core.image_io import load_image
    again = preview_image(res, image=load_image(SKETCH))
    assert np.abs(again.astype(int) - preview.astype(int)).mean() < 3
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
