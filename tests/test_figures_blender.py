"""A sheet of several figures in Blender: the panel's Figures 'All' (through the batch, which
runs the panel's job) gives one armature per figure in reading order, each posed as its own
result and placed where it stands on the sketch."""
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import bpy  # noqa: F401  (a failing import must fail the tests, not skip them)

from test_figures import bone_angles, cells_of, generated, grid, white_paper

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "sketch2pose_addon" / "examples"

# run inside the saved .blend: per armature (reading order) its figure number, its world
# joints (Blender frame), its stored result's joints, and figure 1's sketch camera
CHECK = """
import bpy, json, sys
import numpy as np
from sketch2pose_addon import scene
from sketch2pose_addon.core.result import result_from_text
bpy.ops.wm.open_mainfile(filepath=sys.argv[-1])
arms = sorted((o for o in bpy.data.objects if o.type == 'ARMATURE'),
              key=lambda o: int(o.get('sketch2pose_figure', 1)))
first = result_from_text(arms[0][scene.PROP_RESULT])
out = []
for a in arms:
    r = result_from_text(a[scene.PROP_RESULT])
    bodies = [c.name for c in a.children if c.type == 'MESH']
    mods = [m.object.name for c in a.children for m in c.modifiers if m.type == 'ARMATURE']
    out.append({'name': a.name, 'figure': int(a.get('sketch2pose_figure', 1)),
                'world': scene.from_blender(scene.joints_world(a)).tolist(),
                'result': np.asarray(r.joints_3d).tolist(), 'bodies': bodies, 'mods': mods})
print('CHECK' + json.dumps({'arms': out, 'similarity': list(scene.image_similarity(first))}))
"""


@pytest.fixture(scope="module")
def batch_sheet(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sheet")
    four = [white_paper(cv2.imread(str(EXAMPLES / "char1.png"))),
            white_paper(cv2.imread(str(EXAMPLES / "hand_on_hip.png"))),
            white_paper(generated(31)), white_paper(generated(7))]
    cells = cells_of(four)
    page = grid(cells)
    path = tmp / "sheet.png"
    cv2.imwrite(str(path), page)
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    out = tmp / "out"
    proc = subprocess.run([sys.executable, "-m", "sketch2pose_addon.batch", str(path),
                           "--out", str(out), "--figures", "all", "--threads", "1"],
                          capture_output=True, text=True, env=env, cwd=tmp, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    check = tmp / "check.py"
    check.write_text(CHECK)
    done = subprocess.run([sys.executable, str(check), str(out / "sheet.blend")],
                          capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    line = [l for l in done.stdout.splitlines() if l.startswith("CHECK")]
    assert line, done.stdout + done.stderr
    return json.loads(line[0][5:]), out, cells


def test_four_armatures_in_reading_order_each_with_its_body(batch_sheet):
    seen, out, _ = batch_sheet
    arms = seen["arms"]
    assert [a["figure"] for a in arms] == [1, 2, 3, 4]
    assert [a["name"] for a in arms] == ["Sketch2Pose Armature"] + [
        f"Sketch2Pose Armature {k}" for k in (2, 3, 4)]
    for a in arms:
        assert len(a["bodies"]) == 1 and a["mods"] == [a["name"]]     # its own skinned body
    for k in range(1, 5):
        assert (out / f"sheet_{k}.json").is_file() and (out / f"sheet_{k}_preview.png").is_file()
    assert (out / "sheet_figures.png").is_file() and not (out / "sheet.json").exists()


def test_each_armature_shows_its_figure_placed_where_it_stands(batch_sheet):
    from sketch2pose_addon.core.joint_names import KEYPOINT_INDEX, KEYPOINT_SMPLX_INDICES
    seen, out, cells = batch_sheet
    s, bx, by = seen["similarity"]
    ch, cw = cells[0].shape[:2]
    pelvis = KEYPOINT_SMPLX_INDICES[KEYPOINT_INDEX["pelvis"]]
    for k, a in enumerate(seen["arms"]):
        world, result = np.array(a["world"]), np.array(a["result"])
        # the armature's pose is its figure's result (bone directions), only moved
        assert bone_angles(world, result).max() < 1.0
        written = json.loads((out / f"sheet_{k + 1}.json").read_text())
        joints = np.array([written["joints_3d"][n] for n in written["joints_3d"]])
        assert bone_angles(world, joints).max() < 1.0
        # its pelvis, seen through the sketch's camera, on the drawn pelvis in its own cell
        u, v = (world[pelvis, 0] - bx) / s, (by - world[pelvis, 1]) / s
        drawn = written["keypoints"]["pelvis"][:2]
        row, col = divmod(k, 2)
        assert col * cw <= u < (col + 1) * cw and row * ch <= v < (row + 1) * ch, (k, u, v)
        assert np.hypot(u - drawn[0], v - drawn[1]) < 0.05 * ch, (k, u, v, drawn)


def test_the_panel_refuses_all_figures_with_a_joints_file(registered, tmp_path):
    from sketch2pose_addon import pose_operators
    from sketch2pose_addon.core.errors import InputError
    settings = bpy.context.scene.sketch2pose
    settings.image_source = "FILE"
    settings.image_path = str(EXAMPLES / "char1.png")
    settings.keypoints_path = str(EXAMPLES / "char1.annotation.json")
    settings.figures = "ALL"
    try:
        with pytest.raises(InputError, match="Figures"):
            pose_operators.make_request(bpy.context)
        settings.figures = "ONE"
        assert pose_operators.make_request(bpy.context).figures == "one"
    finally:
        settings.keypoints_path = ""
        settings.figures = "ONE"


def test_the_panel_poses_a_sheet_names_the_skip_and_reuses_its_armatures(registered, tmp_path):
    from sketch2pose_addon import figures_scene, scene
    from sketch2pose_addon.core.result import result_from_text
    animal = white_paper(generated(11, figure=False))        # a sheep-like animal
    a, b = white_paper(generated(31)), white_paper(generated(7))
    sheet = tmp_path / "three.png"
    cv2.imwrite(str(sheet), grid(cells_of([a, animal, b])))
    settings = bpy.context.scene.sketch2pose
    settings.image_source = "FILE"
    settings.image_path = str(sheet)
    settings.figures = "ALL"
    try:
        status = bpy.context.window_manager.sketch2pose_job
        assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
        assert "Posed 2 figures" in status.message, status.message
        assert "skipped drawing 2" in status.message and "not a human figure" in status.message
        coll = scene.ensure_collection(bpy.context.scene)
        extra = figures_scene.figure_armatures(coll)
        assert sorted(extra) == [2]
        second = result_from_text(extra[2][scene.PROP_RESULT])
        assert second.extras["figure"]["index"] == 2 and second.extras["figure"]["drawing"] == 3
        # the same sheet cut to its first figure: one figure, the second armature removed
        single = tmp_path / "single.png"
        cv2.imwrite(str(single), grid(cells_of([a, animal])))
        settings.image_path = str(single)
        assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
        assert figures_scene.figure_armatures(coll) == {}
        assert "Sketch2Pose Body 2" not in bpy.data.objects
    finally:
        settings.figures = "ONE"


def test_the_batch_refuses_all_figures_with_a_rig(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", "sketch2pose_addon.batch",
                           str(EXAMPLES / "char1.png"), "--out", str(tmp_path), "--figures", "all",
                           "--rig", "rig.blend", "--rig-object", "Hero"],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert proc.returncode == 2 and "--figures all" in proc.stderr, proc.stderr
    assert not list(tmp_path.iterdir())
