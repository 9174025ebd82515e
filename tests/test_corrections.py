"""Correcting a fitted pose: depth flips, facing, edited joints, pins, alternatives.

The core (``core/corrections.py``) on char1's hand-made joints, the command line's ``--depth``
and ``--facing``, and the add-on's operators in the bpy module: each changes what it says and
nothing else, and one undo step restores the pose.
"""
import json
import subprocess
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest
import torch

import sketch2pose_addon as addon
from sketch2pose_addon.core import corrections as C
from sketch2pose_addon.core import readings as R
from sketch2pose_addon.core import pipeline
from sketch2pose_addon.core.errors import InputError
from sketch2pose_addon.core.joint_names import (KEYPOINT_INDEX, KEYPOINT_NAMES, SKETCH_BONES,
                                                SMPLX_INDEX, SMPLX_JOINT_NAMES, mirror_name)

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parent.parent
SKETCH = ROOT / "sketch2pose_addon" / "examples" / "char1.png"
SIZE = (508, 602)
FEW_DEG = 5.0          # "a few degrees" of screen direction


def char1_keypoints():
    ann = json.loads((ROOT / "sketch2pose_addon" / "examples"
                      / "char1.annotation.json").read_text())["keypoints"]
    return np.array([list(ann[n]) + [1.0] if n in ann and not n.endswith("_toe") else [0, 0, 0]
                     for n in KEYPOINT_NAMES], float)


def drawn_bones(kp):
    return np.array([kp[KEYPOINT_INDEX[a], 2] > 0 and kp[KEYPOINT_INDEX[b], 2] > 0
                     for a, b in SKETCH_BONES])


def angle_change(a, b):
    """|a - b| of screen angles in degrees, wrapped."""
    return np.abs((np.asarray(b) - np.asarray(a) + 180.0) % 360.0 - 180.0)


@pytest.fixture(scope="module")
def fitted():
    return pipeline.pose_from_keypoints(char1_keypoints(), SIZE, image_path=str(SKETCH))


# ------------------------------------------------------------------------------ the core
def test_flip_bone_negates_depth_and_keeps_every_other_world_direction(fitted):
    body = pipeline.get_body()
    go, bp = fitted.smplx["global_orient"], fitted.smplx["body_pose"]
    for joint in ("left_wrist", "right_elbow", "left_knee", "right_ankle", "head"):
        go2, bp2 = R.flip_bone(body, go, bp, joint)
        with torch.no_grad():
            _, j = body.forward(torch.tensor(go2[None]).float(), torch.tensor(bp2[None]).float(),
                                return_verts=False)
        before = R.keypoint_joints(fitted.joints_3d)
        after = R.keypoint_joints(j[0].numpy())
        b0 = np.array([before[KEYPOINT_INDEX[c]] - before[KEYPOINT_INDEX[a]]
                       for a, c in SKETCH_BONES])
        b1 = np.array([after[KEYPOINT_INDEX[c]] - after[KEYPOINT_INDEX[a]]
                       for a, c in SKETCH_BONES])
        i = R.BONE_INDEX[joint]
        assert np.allclose(b1[i], b0[i] * [1, 1, -1], atol=1e-4)   # reflected in the screen
        others = np.delete(np.arange(len(b0)), i)
        assert np.allclose(b1[others], b0[others], atol=1e-4)      # nothing else turns
        # the sign option only flips a bone pointing the other way
        sign = "toward" if b0[i, 2] > 0 else "away"
        same = R.flip_bone(body, go, bp, joint, sign=sign)
        assert np.allclose(same[1], bp) and np.allclose(same[0], go)


def test_mirror_pose_projects_onto_the_swapped_labels(fitted):
    body = pipeline.get_body()
    go, bp = R.mirror_pose(fitted.smplx["global_orient"], fitted.smplx["body_pose"])
    with torch.no_grad():
        _, j = body.forward(torch.tensor(go[None]).float(), torch.tensor(bp[None]).float(),
                            return_verts=False)
        _, j0 = body.forward(torch.as_tensor(fitted.smplx["global_orient"])[None],
                             torch.as_tensor(fitted.smplx["body_pose"])[None], return_verts=False)
    j, j0 = j[0].numpy(), j0[0].numpy()
    m = [SMPLX_INDEX[mirror_name(n)] for n in SMPLX_JOINT_NAMES[:22]]
    # same drawing (x, y), depth inverted, sides swapped
    assert np.allclose(j[:22, :2], j0[m, :2], atol=1e-4)
    rel = (j[:22] - j[0]) - (j0[m] - j0[0]) * [1, 1, -1]
    assert np.abs(rel).max() < 1e-4
    assert R.facing_of(j)[0] != R.facing_of(j0)[0]
    kp = char1_keypoints()
    km = R.mirror_keypoints(kp)
    assert np.allclose(km[KEYPOINT_INDEX["left_wrist"]], kp[KEYPOINT_INDEX["right_wrist"]])
    assert np.allclose(R.mirror_keypoints(km), kp)


def test_depth_choice_holds_in_the_fit_with_the_drawing_kept(fitted):
    kp = char1_keypoints()
    drawn = drawn_bones(kp)
    for joint in ("left_wrist", "right_knee"):
        before = R.depth_of(fitted.joints_3d, joint)
        want = R.opposite(before)
        res = pipeline.pose_from_keypoints(kp, SIZE, pipeline.FitOptions(depth={joint: want}))
        assert R.depth_of(res.joints_3d, joint) == want
        assert abs(R.bone_depths(res.joints_3d)[R.BONE_INDEX[joint]]) >= R.DEPTH_MARGIN - 0.02
        assert res.extras["depth"] == {joint: want}
        change = angle_change(R.screen_directions(fitted.joints_3d),
                              R.screen_directions(res.joints_3d))
        assert change[R.BONE_INDEX[joint]] < FEW_DEG
        assert np.median(change[drawn]) < FEW_DEG


def test_flip_depth_resolves_warm_within_a_few_degrees(fitted):
    kp = char1_keypoints()
    drawn = drawn_bones(kp)
    for joint in ("left_wrist", "right_elbow", "left_ankle"):
        out = C.flip_depth(fitted, joint)
        i = R.BONE_INDEX[joint]
        z0, z1 = R.bone_depths(fitted.joints_3d)[i], R.bone_depths(out.joints_3d)[i]
        assert np.sign(z0) != np.sign(z1) and abs(z1) >= R.DEPTH_MARGIN - 0.02
        change = angle_change(R.screen_directions(fitted.joints_3d),
                              R.screen_directions(out.joints_3d))
        assert change[i] < FEW_DEG, change[i]
        others = drawn.copy()
        others[i] = False
        assert change[others].max() < FEW_DEG, dict(zip(np.array(R.DEPTH_JOINTS)[others],
                                                        change[others].round(1)))
        assert out.extras["depth"] == {joint: "toward" if z1 > 0 else "away"}
        # flipping again goes back to the first reading
        back = C.flip_depth(out, joint)
        assert np.sign(R.bone_depths(back.joints_3d)[i]) == np.sign(z0)


def test_facing_choices(fitted):
    kp = char1_keypoints()
    away = pipeline.pose_from_keypoints(kp, SIZE, pipeline.FitOptions(facing="away"))
    toward = pipeline.pose_from_keypoints(kp, SIZE, pipeline.FitOptions(facing="toward"))
    assert R.facing_of(away.joints_3d)[0] == "away" and away.extras["facing"]["value"] == "away"
    assert R.facing_of(toward.joints_3d)[0] == "toward"
    # the mirrored reading swaps the labels: the character's left wrist is drawn on the left
    assert np.allclose(away.keypoints[KEYPOINT_INDEX["left_wrist"]],
                       kp[KEYPOINT_INDEX["right_wrist"]])
    # a confident network facing decides alone
    net = pipeline.pose_from_keypoints(kp, SIZE, pipeline.FitOptions(facing="auto",
                                                                     facing_prob=0.1))
    assert net.extras["facing"] == {"value": "away", "confidence": pytest.approx(0.9),
                                    "source": "network", "unsure": False}
    # an unsure one decides too, and says so (the panel lights Flip Facing)
    unsure = pipeline.pose_from_keypoints(kp, SIZE, pipeline.FitOptions(facing="auto",
                                                                        facing_prob=0.65))
    assert unsure.extras["facing"]["value"] == "toward" and unsure.extras["facing"]["unsure"]
    # without it (a joints file), the reading its labels give: char1 is drawn facing the
    # viewer, and the same joints with left and right swapped face away
    auto = pipeline.pose_from_keypoints(kp, SIZE, pipeline.FitOptions(facing="auto"))
    assert auto.extras["facing"] == {"value": "toward", "confidence": None, "source": "labels"}
    swapped = pipeline.pose_from_keypoints(R.mirror_keypoints(kp), SIZE,
                                           pipeline.FitOptions(facing="auto"))
    assert swapped.extras["facing"]["value"] == "away" == R.facing_of(swapped.joints_3d)[0]
    # flip_facing turns a result to the other reading
    flipped = C.flip_facing(fitted)
    assert R.facing_of(flipped.joints_3d)[0] != R.facing_of(fitted.joints_3d)[0]


def test_bad_choices_are_refused():
    with pytest.raises(InputError, match="pelvis"):
        R.parse_depth(["pelvis=toward"])
    with pytest.raises(InputError, match="toward"):
        R.parse_depth(["left_wrist=up"])
    with pytest.raises(InputError, match="JOINT=toward"):
        R.parse_depth(["left_wrist"])
    with pytest.raises(InputError, match="facing"):
        pipeline.FitOptions(facing="sideways").check()
    with pytest.raises(InputError, match="pin"):
        pipeline.FitOptions(pins={"left_index1": [0, 0, 0]}).check()


def test_pinned_rotation_is_kept_and_its_bone_leaves_the_drawing(fitted):
    pin = np.array([0.3, -0.6, 0.2])
    n = SMPLX_INDEX["left_elbow"] - 1
    out = C.resolve(fitted, pins={"left_elbow": pin}, rough_iterations=10)
    assert np.allclose(out.smplx["body_pose"].reshape(21, 3)[n], pin, atol=1e-6)
    assert out.extras["pinned"] == ["left_elbow"]
    assert not R.pinned_bone_mask({"left_elbow": pin})[R.BONE_INDEX["left_wrist"]]
    assert R.pinned_keypoints({"left_elbow": pin}) == ["left_wrist"]


def test_alternatives_are_distinct_readings_lowest_energy_first(fitted):
    alts = C.alternatives(fitted, k=4)
    assert 2 <= len(alts) <= 4
    readings = [C.depth_reading(a) for a in alts]
    assert len(set(readings)) == len(readings)
    assert C.depth_reading(fitted) in readings
    energies = [a.extras["reading_energy"] for a in alts]
    assert energies == sorted(energies)


def _walking_side_view():
    """A hand-written stride seen from the character's left: the left arm swung forward and the
    right one back, the right leg forward. Its exact joints (pixels) and 3D joints (viewer
    frame, pelvis at the origin), in the keypoint order."""
    from sketch2pose_addon.core.joint_names import KEYPOINT_SMPLX_INDICES
    from sketch2pose_addon.core.rough_fit import body_joints
    bp = torch.zeros(1, 63)

    def put(name, aa):
        i = (SMPLX_INDEX[name] - 1) * 3
        bp[0, i:i + 3] = torch.tensor(aa)
    put("left_shoulder", [-0.9, 0.0, -1.2])     # down from the T-pose, swung forward
    put("right_shoulder", [0.7, 0.0, 1.2])      # down, swung back
    put("left_elbow", [0.0, -0.9, 0.0])
    put("right_hip", [-0.6, 0.0, 0.0])
    put("left_hip", [0.35, 0.0, 0.0])
    put("left_knee", [0.7, 0.0, 0.0])
    go = torch.tensor([[0.0, -1.45, 0.0]])        # turned about 83 degrees: a side view
    body = pipeline.get_body()
    with torch.no_grad():
        j = body_joints(body, go, bp)[0, list(KEYPOINT_SMPLX_INDICES)].numpy().astype(float)
    j -= j[KEYPOINT_INDEX["pelvis"]]
    kp = np.ones((18, 3))
    kp[:, 0], kp[:, 1] = 256 + 300 * j[:, 0], 300 - 300 * j[:, 1]
    return kp, j


def _limb_error_deg(result, truth, joints):
    """Mean 3D direction error (degrees) of the sketch bones ending at ``joints``."""
    from sketch2pose_addon.core.joint_names import KEYPOINT_SMPLX_INDICES
    pred = result.joints_3d[list(KEYPOINT_SMPLX_INDICES)]
    out = []
    for a, b in SKETCH_BONES:
        if b in joints:
            u = pred[KEYPOINT_INDEX[b]] - pred[KEYPOINT_INDEX[a]]
            v = truth[KEYPOINT_INDEX[b]] - truth[KEYPOINT_INDEX[a]]
            c = u @ v / np.linalg.norm(u) / np.linalg.norm(v)
            out.append(np.degrees(np.arccos(np.clip(c, -1, 1))))
    return float(np.mean(out))


def test_swap_keypoints_relabels_only_the_limbs():
    kp = np.arange(54, dtype=float).reshape(18, 3)
    arms = R.swap_keypoints(kp, "arms")
    for n in KEYPOINT_NAMES:
        want = mirror_name(n) if n.split("_", 1)[-1] in ("elbow", "wrist") else n
        assert np.array_equal(arms[KEYPOINT_INDEX[n]], kp[KEYPOINT_INDEX[want]]), n
    legs = R.swap_keypoints(kp, ["legs"])
    assert np.array_equal(legs[KEYPOINT_INDEX["left_toe"]], kp[KEYPOINT_INDEX["right_toe"]])
    assert np.array_equal(legs[KEYPOINT_INDEX["left_hip"]], kp[KEYPOINT_INDEX["left_hip"]])
    assert np.array_equal(R.swap_keypoints(R.swap_keypoints(kp, ("arms", "legs")),
                                           ("legs", "arms")), kp)
    # both pairs and the torso's mirror make the whole mirrored labelling
    both = R.swap_keypoints(kp, ("arms", "legs"))
    torso = [KEYPOINT_INDEX[n] for n in KEYPOINT_NAMES if n.split("_", 1)[-1] in
             ("shoulder", "hip")]
    both[torso] = R.mirror_keypoints(kp)[torso]
    assert np.array_equal(both, R.mirror_keypoints(kp))
    # a touch's body part follows its limb; the shoulder joint is a torso keypoint
    assert R.swapped_name("left_shoulder", "arms") == "left_shoulder"
    assert R.swapped_name("left_shoulder", "arms", part=True) == "right_shoulder"
    assert R.swapped_name("left_hip", "legs", part=True) == "right_hip"
    assert R.swapped_name("left_wrist", "legs") == "left_wrist"
    with pytest.raises(InputError, match="arms"):
        R.check_swap(["hands"])
    with pytest.raises(InputError, match="arms"):
        pipeline.FitOptions(swap=("feet",)).check()


def test_swap_sides_fixes_arms_read_the_wrong_way_round():
    """A side view whose arms were read swapped (the left label on the right arm): the fit
    follows the labels, and one swap brings the arms to where the body really has them."""
    kp, truth = _walking_side_view()
    arm_bones = ("left_elbow", "left_wrist", "right_elbow", "right_wrist")
    read = pipeline.pose_from_keypoints(R.swap_keypoints(kp, "arms"), (512, 600),
                                        pipeline.FitOptions(facing="toward"))
    wrong = _limb_error_deg(read, truth, arm_bones)
    fixed = C.swap_sides(read, "arms")
    right = _limb_error_deg(fixed, truth, arm_bones)
    # as good as a fit that had the labels right from the start, far better than the one read
    truly = pipeline.pose_from_keypoints(kp, (512, 600), pipeline.FitOptions(facing="toward"))
    direct = _limb_error_deg(truly, truth, arm_bones)
    assert right < direct + FEW_DEG and wrong > right + 20.0, (wrong, right, direct)
    assert np.array_equal(fixed.keypoints, R.swap_keypoints(read.keypoints, "arms"))
    assert fixed.extras["swapped"] == ["arms"]
    assert R.facing_of(fixed.joints_3d)[0] == R.facing_of(read.joints_3d)[0]
    # the legs as they were read: within a few degrees
    legs = ("left_knee", "left_ankle", "right_knee", "right_ankle")
    assert abs(_limb_error_deg(fixed, truth, legs) - _limb_error_deg(read, truth, legs)) < FEW_DEG
    # pressed again it is the first labelling, and says so
    back = C.swap_sides(fixed, "arms")
    assert np.array_equal(back.keypoints, read.keypoints) and back.extras["swapped"] == []
    # the option (the command line's --swap) does the same as the button
    opt = C.fit_then_swap(lambda o, p: pipeline.pose_from_keypoints(
        R.swap_keypoints(kp, "arms"), (512, 600), o, progress=p),
        pipeline.FitOptions(facing="toward", swap=("arms",)))
    assert opt.extras["swapped"] == ["arms"]
    assert np.array_equal(opt.keypoints, fixed.keypoints)
    assert _limb_error_deg(opt, truth, arm_bones) < direct + FEW_DEG


def test_swap_sides_moves_depth_choices_and_touches_with_their_limbs(fitted):
    res = C.flip_depth(fitted, "left_wrist")
    res = C.add_contact(res, "left", "right_elbow")
    out = C.swap_sides(res, "arms")
    assert out.extras["depth"] == {"right_wrist": res.extras["depth"]["left_wrist"]}
    assert [c.touch for c in out.contacts if c.touch] == [["right", "left_elbow"]]
    legs = C.swap_sides(res, "legs")
    assert legs.extras["depth"] == res.extras["depth"]
    assert [c.touch for c in legs.contacts if c.touch] == [["left", "right_elbow"]]
    with pytest.raises(InputError, match="arms"):
        C.swap_sides(res, ())


# ------------------------------------------------------------------------------ command line
def _cli(*args):
    return subprocess.run([sys.executable, "-m", "sketch2pose_addon.cli", *map(str, args),
                           "--threads", "1"], capture_output=True, text=True, cwd=ROOT,
                          env={"PYTHONPATH": str(ROOT), "PATH": "", "OMP_NUM_THREADS": "1"})


def test_cli_depth_and_facing_are_recorded_and_reproduced(tmp_path):
    joints = tmp_path / "char1_joints.json"
    kp = char1_keypoints()
    joints.write_text(json.dumps({"keypoints": {n: kp[i].tolist() for i, n in
                                                enumerate(KEYPOINT_NAMES) if kp[i, 2] > 0}}))
    out = _cli(SKETCH, "--keypoints", joints, "--out", tmp_path / "a",
               "--depth", "left_wrist=away", "--depth", "right_knee=away", "--facing", "toward")
    assert out.returncode == 0, out.stderr
    a = json.loads((tmp_path / "a" / "char1.json").read_text())
    assert a["extras"]["depth"] == {"left_wrist": "away", "right_knee": "away"}
    assert a["extras"]["facing"]["value"] == "toward"
    j = np.array([a["joints_3d"][n] for n in SMPLX_JOINT_NAMES])
    assert R.depth_of(j, "left_wrist") == "away" and R.depth_of(j, "right_knee") == "away"
    assert R.facing_of(j)[0] == "toward"
    # the result file as the joints file fits again the same way
    again = _cli(SKETCH, "--keypoints", tmp_path / "a" / "char1.json", "--out", tmp_path / "b")
    assert again.returncode == 0, again.stderr
    b = json.loads((tmp_path / "b" / "char1.json").read_text())
    assert b["extras"]["depth"] == a["extras"]["depth"]
    assert b["extras"]["facing"]["value"] == "toward"
    assert np.allclose(b["smplx"]["body_pose"], a["smplx"]["body_pose"], atol=1e-4)
    # a flag on the command line wins over the file
    away = _cli(SKETCH, "--keypoints", tmp_path / "a" / "char1.json", "--out", tmp_path / "c",
                "--facing", "away")
    assert away.returncode == 0, away.stderr
    c = json.loads((tmp_path / "c" / "char1.json").read_text())
    assert c["extras"]["facing"]["value"] == "away"
    assert R.facing_of(np.array([c["joints_3d"][n] for n in SMPLX_JOINT_NAMES]))[0] == "away"


def test_cli_swap_reads_the_limbs_the_other_way_round(tmp_path):
    joints = tmp_path / "char1_joints.json"
    kp = char1_keypoints()
    joints.write_text(json.dumps({"keypoints": {n: kp[i].tolist() for i, n in
                                                enumerate(KEYPOINT_NAMES) if kp[i, 2] > 0}}))
    out = _cli(SKETCH, "--keypoints", joints, "--out", tmp_path / "a", "--swap", "legs",
               "--facing", "toward")
    assert out.returncode == 0, out.stderr
    a = json.loads((tmp_path / "a" / "char1.json").read_text())
    assert a["extras"]["swapped"] == ["legs"]
    got = np.array([a["keypoints"][n][:2] if n in a["keypoints"] else [0, 0]
                    for n in KEYPOINT_NAMES])
    want = R.swap_keypoints(kp, "legs")
    drawn = kp[:, 2] > 0
    assert np.allclose(got[drawn], want[drawn, :2], atol=1e-3)
    bad = _cli(SKETCH, "--keypoints", joints, "--out", tmp_path / "b", "--swap", "hands")
    assert bad.returncode == 2 and "--swap" in bad.stderr
    assert not (tmp_path / "b").exists()


def test_cli_refuses_a_bad_depth(tmp_path):
    out = _cli(SKETCH, "--out", tmp_path, "--depth", "left_wrist=sideways")
    assert out.returncode == 2 and "left_wrist='sideways'" in out.stderr
    out = _cli(SKETCH, "--out", tmp_path, "--depth", "tail=toward")
    assert out.returncode == 2 and "'tail' is not a keypoint" in out.stderr
    assert not any(tmp_path.iterdir())


# ------------------------------------------------------------------------------ the add-on
@pytest.fixture(scope="module")
def posed_once(tmp_path_factory):
    kp = char1_keypoints()
    path = tmp_path_factory.mktemp("joints") / "char1_joints.json"
    path.write_text(json.dumps({"keypoints": {n: kp[i].tolist() for i, n in
                                              enumerate(KEYPOINT_NAMES) if kp[i, 2] > 0}}))
    bpy.ops.wm.read_homefile(use_empty=True)
    addon.register()
    s = bpy.context.scene.sketch2pose
    s.image_source, s.image_path, s.keypoints_path = "FILE", str(SKETCH), str(path)
    assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
    yield _fit_of(_arm())
    addon.unregister()


def _fit_of(arm):
    """The stored result of ``arm`` without its timings (what a re-run of the fit repeats)."""
    if arm is None or not arm.get("sketch2pose_result"):
        return None
    d = json.loads(arm["sketch2pose_result"])
    d.pop("timings_s", None)
    return d


def _same_fit(a, b):
    """The same pose and the same choices (depth, facing, swaps, edits, contacts)."""
    def choices(d):
        extras = d.get("extras") or {}
        return ([extras.get(k) for k in ("depth", "swapped", "edited_joints",
                                         "released_contacts")],
                (extras.get("facing") or {}).get("value"),
                [(c.get("bones"), c.get("touch")) for c in d.get("contacts") or []])
    return a is not None and b is not None and choices(a) == choices(b) and all(
        np.allclose(a["joints_3d"][n], b["joints_3d"][n], atol=1e-4) for n in b["joints_3d"])


@pytest.fixture
def posed(posed_once):
    """Each test starts from the fit as first posed (any order runs): after a test that left
    a correction, a pin or the joints mesh, the sketch is posed again."""
    from sketch2pose_addon import joints_mesh
    arm = _arm()
    joints = joints_mesh.joints_object(bpy.context)
    if bpy.context.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    if not _same_fit(_fit_of(arm), posed_once) or joints is not None or \
            any(pb.sketch2pose_pinned for pb in arm.pose.bones):
        if joints is not None:
            bpy.data.objects.remove(joints)
        if arm is not None:
            for pb in arm.pose.bones:
                pb.sketch2pose_pinned = False
            arm.pop("sketch2pose_alternatives", None)
        assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
        assert _same_fit(_fit_of(_arm()), posed_once)       # the same fit again
        bpy.ops.ed.undo_push(message="as first posed")


def _arm():
    """The result armature, looked up afresh: an undo replaces every data-block, so no
    reference may be kept across one."""
    return bpy.context.scene.sketch2pose.armature


def _state(arm):
    """Every pose bone's matrix and the stored result text."""
    from sketch2pose_addon import scene
    bpy.context.view_layer.update()
    return ({pb.name: np.array(pb.matrix) for pb in arm.pose.bones}, arm[scene.PROP_RESULT])


def _same_state(a, b):
    return a[1] == b[1] and all(np.allclose(a[0][n], b[0][n], atol=1e-6) for n in a[0])


def _scene_joints(arm):
    """The armature's keypoints in the viewer frame (what the artist sees in Front view)."""
    from sketch2pose_addon import scene
    return scene.from_blender(scene.joints_world(arm))


def _run(op, **kw):
    """Run an operator as a button does: with undo (``op(context, True)``), so Blender pushes
    the operator's undo step when it is flagged UNDO."""
    assert {"REGISTER", "UNDO"} <= _op_class(op).bl_options
    assert op("EXEC_DEFAULT", True, **kw) == {"FINISHED"}


def _op_class(op):
    from sketch2pose_addon import correction_operators
    name = op.idname_py().split(".")[1]
    return next(c for c in correction_operators.CLASSES if getattr(c, "bl_idname", "") == f"sketch2pose.{name}")


def _undo_restores(before):
    """One undo step takes the scene back to ``before``; redo brings the change back."""
    after = _state(_arm())
    bpy.ops.ed.undo()
    assert _same_state(_state(_arm()), before)
    bpy.ops.ed.redo()
    assert _same_state(_state(_arm()), after)


def test_operators_are_registered(posed):
    for op in ("flip_depth", "flip_facing", "swap_sides", "refit", "next_solution",
               "release_contact", "accept_contact", "add_contact"):
        assert getattr(bpy.ops.sketch2pose, op).poll()
    assert bpy.ops.sketch2pose.flip_depth.get_rna_type().bl_rna.properties[
        "joint"].enum_items.get("left_wrist") is not None


def test_flip_depth_operator_flips_one_bone_and_undoes(posed):
    from sketch2pose_addon import scene
    arm = _arm()
    kp = scene.result_from_prop(arm).keypoints
    bpy.ops.ed.undo_push(message="before flip")
    before = _state(arm)
    j0 = _scene_joints(arm)
    _run(bpy.ops.sketch2pose.flip_depth, joint="left_wrist")
    j1 = _scene_joints(arm)
    i = R.BONE_INDEX["left_wrist"]
    assert np.sign(R.bone_depths(j0)[i]) != np.sign(R.bone_depths(j1)[i])
    change = angle_change(R.screen_directions(j0), R.screen_directions(j1))
    others = drawn_bones(kp)
    others[i] = False
    assert change[i] < FEW_DEG and change[others].max() < FEW_DEG, change.round(1)
    assert others.sum() >= 10
    res = scene.result_from_prop(arm)
    assert res.extras["depth"]["left_wrist"] == R.depth_of(j1, "left_wrist")
    # the shown pose is the stored result
    assert np.abs(j1 - res.joints_3d).max() < 1e-3
    assert bpy.context.scene.sketch2pose_correct.last_solve_s > 0   # its time: tests/bench
    _undo_restores(before)


def test_exported_result_records_the_choices(posed, tmp_path):
    """The panel's SMPL-X export carries extras.depth / extras.facing, and the command line
    and the batch take them from it as a joints file."""
    import argparse
    from sketch2pose_addon import cli
    _run(bpy.ops.sketch2pose.flip_depth, joint="left_wrist")
    assert bpy.ops.sketch2pose.export_smplx(filepath=str(tmp_path / "pose.json")) == {
        "FINISHED"}
    d = json.loads((tmp_path / "pose.json").read_text())
    flipped = {"left_wrist": R.depth_of(_scene_joints(_arm()), "left_wrist")}
    assert d["extras"]["depth"] == flipped
    assert d["extras"]["facing"]["value"] in ("toward", "away")
    opts = cli.with_file_choices(pipeline.FitOptions(facing="auto"), tmp_path / "pose.json",
                                 argparse.Namespace(facing=None))
    assert opts.depth == flipped
    assert opts.facing == d["extras"]["facing"]["value"]


def test_flip_facing_operator(posed):
    arm = _arm()
    bpy.ops.ed.undo_push(message="before facing")
    before = _state(arm)
    j0 = _scene_joints(arm)
    _run(bpy.ops.sketch2pose.flip_facing)
    j1 = _scene_joints(arm)
    assert R.facing_of(j0)[0] != R.facing_of(j1)[0]
    # the same drawing: the character's left is now where its right was drawn
    m = [SMPLX_INDEX[mirror_name(n)] for n in SMPLX_JOINT_NAMES]
    d0 = R.screen_directions(j0[m])
    d1 = R.screen_directions(j1)
    kp = char1_keypoints()
    assert np.median(angle_change(d0, d1)[drawn_bones(kp)]) < FEW_DEG
    _undo_restores(before)


def test_swap_sides_operator_relabels_the_arms_and_undoes(posed):
    from sketch2pose_addon import scene
    arm = _arm()
    kp0 = scene.result_from_prop(arm).keypoints
    bpy.ops.ed.undo_push(message="before swap")
    before = _state(arm)
    j0 = _scene_joints(arm)
    _run(bpy.ops.sketch2pose.swap_sides, limbs="arms")
    res = scene.result_from_prop(_arm())
    assert res.extras["swapped"] == ["arms"]
    assert np.allclose(res.keypoints, R.swap_keypoints(kp0, "arms"))
    # each hand reaches across to the side the other one was drawn on (char1 is drawn from
    # the front with its arms out, so the swapped reading crosses them over the chest)
    j1 = _scene_joints(_arm())
    lw, rw = SMPLX_INDEX["left_wrist"], SMPLX_INDEX["right_wrist"]
    apart0, apart1 = j0[lw, 0] - j0[rw, 0], j1[lw, 0] - j1[rw, 0]
    assert abs(apart0) > 0.6 and apart0 * apart1 < 0, (apart0, apart1)
    _undo_restores(before)
    bpy.ops.ed.undo()                  # the later tests start from the arms as first read
    assert _same_state(_state(_arm()), before)


def test_dragged_joint_refits_and_is_recorded(posed):
    from sketch2pose_addon import joints_mesh, scene
    arm = _arm()
    assert bpy.ops.sketch2pose.edit_joints() == {"FINISHED"}
    obj = joints_mesh.joints_object(bpy.context)
    assert obj is not None and obj.mode == "EDIT" and len(obj.data.vertices) == 18
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.ed.undo_push(message="before drag")
    before = _state(arm)
    res = scene.result_from_prop(arm)
    # drag the left wrist 60 px down on the sketch, mark the left ankle not drawn
    i, k = KEYPOINT_INDEX["left_wrist"], KEYPOINT_INDEX["left_ankle"]
    target = res.keypoints[i, :2] + [0.0, 60.0]
    obj.data.vertices[i].co = joints_mesh.pixels_to_blender(res, target[None])[0]
    obj.vertex_groups[joints_mesh.NOT_DRAWN_GROUP].add([k], 1.0, "REPLACE")
    assert joints_mesh.joints_edited(obj)
    _run(bpy.ops.sketch2pose.refit)
    out = scene.result_from_prop(arm)
    assert np.allclose(out.keypoints[i, :2], target, atol=0.5)
    assert out.keypoints[k, 2] == 0
    assert out.extras["edited_joints"] == ["left_ankle", "left_wrist"]
    # the forearm now follows the dragged joint on screen
    j = _scene_joints(arm)
    e = KEYPOINT_INDEX["left_elbow"]
    drawn = out.keypoints[i, :2] - out.keypoints[e, :2]
    want = np.degrees(np.arctan2(-drawn[1], drawn[0]))
    assert angle_change(want, R.screen_directions(j)[R.BONE_INDEX["left_wrist"]]) < 8.0
    assert not joints_mesh.joints_edited(obj)       # the joints object moved with the new fit
    _undo_restores(before)


def test_pinned_bone_keeps_its_hand_set_rotation(posed):
    from mathutils import Quaternion
    arm = _arm()
    pb = arm.pose.bones["left_elbow"]
    bpy.ops.ed.undo_push(message="before pin")
    pb.rotation_quaternion = Quaternion((0.0, 1.0, 0.0), 0.8) @ pb.rotation_quaternion
    pb.sketch2pose_pinned = True
    set_by_hand = np.array(pb.rotation_quaternion)
    try:
        assert bpy.ops.sketch2pose.flip_depth(joint="left_elbow") == {"FINISHED"}
        q = np.array(arm.pose.bones["left_elbow"].rotation_quaternion)
        assert min(np.abs(q - set_by_hand).max(), np.abs(q + set_by_hand).max()) < 1e-4
        assert arm.pose.bones["left_elbow"].sketch2pose_pinned
        from sketch2pose_addon import scene
        assert scene.result_from_prop(arm).extras["pinned"] == ["left_elbow"]
    finally:
        arm.pose.bones["left_elbow"].sketch2pose_pinned = False
        bpy.ops.ed.undo_push(message="unpinned")


def test_next_solution_cycles_through_distinct_readings(posed):
    from sketch2pose_addon import scene
    arm = _arm()
    first = arm[scene.PROP_RESULT]
    seen = [C.depth_reading(scene.result_from_prop(arm))]
    bpy.ops.ed.undo_push(message="before next")
    before = _state(arm)
    _run(bpy.ops.sketch2pose.next_solution)
    second = _state(arm)
    seen.append(C.depth_reading(scene.result_from_prop(arm)))
    assert seen[1] != seen[0]
    n = len(json.loads(arm["sketch2pose_alternatives"]))
    for _ in range(n - 1):
        _run(bpy.ops.sketch2pose.next_solution)
        seen.append(C.depth_reading(scene.result_from_prop(arm)))
    assert arm[scene.PROP_RESULT] == first          # round the cycle, back to the start
    assert len(set(seen[:-1])) == n
    for _ in range(n):
        bpy.ops.ed.undo()
    assert _same_state(_state(_arm()), before)
    bpy.ops.ed.redo()
    assert _same_state(_state(_arm()), second)


def test_mark_joints_and_refit_after_leaving_edit_mode(posed):
    """Mark a joint Not Drawn in Edit Mode; leaving Edit Mode refits by itself (the
    depsgraph handler's timer, called here as the UI's timer would); an undo is not an edit."""
    import bmesh
    from sketch2pose_addon import joints_mesh, scene
    assert bpy.ops.sketch2pose.edit_joints() == {"FINISHED"}
    obj = joints_mesh.joints_object(bpy.context)
    k = KEYPOINT_INDEX["right_ankle"]
    undrawn = [i for i, c in enumerate(scene.result_from_prop(_arm()).keypoints[:, 2]) if c <= 0]
    assert k not in undrawn
    bm = bmesh.from_edit_mesh(obj.data)
    bm.verts.ensure_lookup_table()
    for v in bm.verts:
        v.select_set(v.index == k)
    assert bpy.ops.sketch2pose.mark_joints(drawn=False) == {"FINISHED"}
    bpy.ops.object.mode_set(mode="OBJECT")
    obj = joints_mesh.joints_object(bpy.context)
    assert [v.index for v in obj.data.vertices
            if any(g.weight > 0.5 for g in v.groups)] == sorted(undrawn + [k])
    bpy.context.scene.sketch2pose_correct.last_solve_s = 0.5
    bpy.ops.ed.undo_push(message="marked")
    before = _state(_arm())
    joints_mesh._on_depsgraph_update(bpy.context.scene, None)
    assert bpy.app.timers.is_registered(joints_mesh._auto_refit)
    bpy.app.timers.unregister(joints_mesh._auto_refit)
    joints_mesh._auto_refit()
    out = scene.result_from_prop(_arm())
    assert out.keypoints[k, 2] == 0 and "right_ankle" in out.extras["edited_joints"]
    assert not joints_mesh.joints_edited(joints_mesh.joints_object(bpy.context))
    _undo_restores(before)
    # back at the edited joints after an undo: no refit is started
    bpy.ops.ed.undo()
    joints_mesh._on_undo(bpy.context.scene)
    joints_mesh._on_depsgraph_update(bpy.context.scene, None)
    assert not bpy.app.timers.is_registered(joints_mesh._auto_refit)
    bpy.ops.ed.redo()


def test_a_second_correction_while_one_runs_is_refused_and_cancel_keeps_the_pose(posed):
    """While a correction's job runs (pumped by its caller, as the modal operator does) a
    second press is refused with the reason; cancelling it leaves the pose as it was."""
    import time
    from sketch2pose_addon import calls, correction_operators, jobs, properties
    arm = _arm()
    before = _state(arm)
    kwargs = dict(text=before[1], joint="left_knee", options=properties.fit_options(bpy.context),
                  pins=correction_operators.pins_of(arm))
    job = jobs.Job(bpy.context.scene.name, calls.flip_depth, kwargs,
                   apply=correction_operators._apply, message=lambda j: j.value["message"],
                   undo_message=None)
    assert jobs.start_job(job, "THREAD", timer=False) is False
    try:
        assert jobs.current_job() is job
        assert not bpy.app.timers.is_registered(jobs.pump_job)
        assert not bpy.ops.sketch2pose.flip_depth.poll()
        with pytest.raises(RuntimeError, match="being re-solved.*Esc"):
            bpy.ops.sketch2pose.flip_depth(joint="left_knee")
        with pytest.raises(RuntimeError, match="being re-solved"):
            bpy.ops.sketch2pose.refit()
        job.cancel()
    finally:
        t0 = time.perf_counter()
        while jobs.pump_job() is not None and time.perf_counter() - t0 < 60:
            job.wait(0.02)
    assert job.outcome == "cancelled" and jobs.current_job() is None
    assert _same_state(_state(_arm()), before)
    assert bpy.ops.sketch2pose.flip_depth.poll()


def test_release_contact_operator_drops_one_contact_and_undoes(posed):
    """The Contacts box's X on the second of two contacts: the stored result keeps the first,
    lists the second as released, and one undo step brings both back. An index past the
    list is refused with the reason and changes nothing."""
    from sketch2pose_addon import scene
    from sketch2pose_addon.core.result import ContactRegion, result_from_text, result_to_text
    arm = _arm()
    original = arm[scene.PROP_RESULT]
    result = scene.result_from_prop(arm)
    kp = result.keypoints

    def region(a, b, parts):
        pa, pb = kp[KEYPOINT_INDEX[a], :2], kp[KEYPOINT_INDEX[b], :2]
        return ContactRegion([a, b], np.stack([pa, pb, (pa + pb) / 2 + [4.0, -3.0]]), parts,
                             0.01)

    result.contacts = [region("right_wrist", "right_hip", ["right_wrist", "pelvis"]),
                       region("left_wrist", "left_knee", ["left_wrist", "left_knee"])]
    arm[scene.PROP_RESULT] = result_to_text(result)
    bpy.ops.ed.undo_push(message="two contacts")
    before = _state(_arm())
    _run(bpy.ops.sketch2pose.release_contact, index=1)
    after = result_from_text(_arm()[scene.PROP_RESULT])
    # the kept one is fitted again from its points (the bones it touches found afresh)
    assert len(after.contacts) == 1 and {"right_wrist", "right_hip"} <= set(after.contacts[0].bones)
    assert after.extras["released_contacts"] == [{"bones": ["left_wrist", "left_knee"],
                                                  "regions": ["left_wrist", "left_knee"]}]
    assert "released the contact left_wrist-left_knee" in \
        bpy.context.window_manager.sketch2pose_job.message.lower()
    _undo_restores(before)
    bpy.ops.ed.undo()
    assert _same_state(_state(_arm()), before)
    with pytest.raises(RuntimeError, match="no contact 5 to release: the result has 2"):
        bpy.ops.sketch2pose.release_contact(index=5)
    assert _same_state(_state(_arm()), before)
    _arm()[scene.PROP_RESULT] = original           # the made-up contacts gone again
    bpy.ops.ed.undo_push(message="contacts as fitted")


def test_accept_contact_operator_closes_a_suggestion_and_undoes(posed):
    """The Contacts box's check mark on a suggested contact (found, under ``contacts.SURE``):
    the stored result has it among its contacts, closed, and no suggestion left; one undo step
    brings the suggestion back. An index past the list is refused and changes nothing."""
    from sketch2pose_addon import scene
    from sketch2pose_addon.core.result import (ContactRegion, contact_json, result_from_text,
                                               result_to_text, suggested_contacts)
    arm = _arm()
    original = arm[scene.PROP_RESULT]
    result = scene.result_from_prop(arm)
    kp = result.keypoints
    pa, pb = kp[KEYPOINT_INDEX["right_wrist"], :2], kp[KEYPOINT_INDEX["right_hip"], :2]
    maybe = ContactRegion(["right_wrist", "right_hip"],
                          np.stack([pa, pb, (pa + pb) / 2 + [4.0, -3.0]]), confidence=0.6)
    result.contacts = []
    result.extras["contacts_suggested"] = [contact_json(maybe)]
    arm[scene.PROP_RESULT] = result_to_text(result)
    bpy.ops.ed.undo_push(message="one suggestion")
    before = _state(_arm())
    from types import SimpleNamespace

    from sketch2pose_addon.correction_operators import SKETCH2POSE_OT_accept_contact as accept
    tip = accept.description(bpy.context, SimpleNamespace(index=0))
    assert tip.startswith("Close this suggested self-contact") and \
        tip.endswith("sketch bones right_wrist, right_hip, heatmap peak 60 %"), tip
    assert accept.description(bpy.context, SimpleNamespace(index=4)).startswith("Close this")
    _run(bpy.ops.sketch2pose.accept_contact, index=0)
    after = result_from_text(_arm()[scene.PROP_RESULT])
    assert len(after.contacts) == 1 and {"right_wrist", "right_hip"} <= set(after.contacts[0].bones)
    assert after.contacts[0].confidence == pytest.approx(0.6)
    assert suggested_contacts(after) == []
    assert "closed the contact" in bpy.context.window_manager.sketch2pose_job.message.lower()
    _undo_restores(before)
    bpy.ops.ed.undo()
    assert _same_state(_state(_arm()), before)
    assert len(suggested_contacts(result_from_text(_arm()[scene.PROP_RESULT]))) == 1
    with pytest.raises(RuntimeError, match="no suggested contact 3 to close: the result has 1"):
        bpy.ops.sketch2pose.accept_contact(index=3)
    assert _same_state(_state(_arm()), before)
    _arm()[scene.PROP_RESULT] = original           # the made-up suggestion gone again
    bpy.ops.ed.undo_push(message="contacts as fitted")


def test_touch_operator_puts_a_hand_on_a_part_and_undoes(posed):
    """The Contacts box's Touch: the left hand onto the head; the stored result lists the
    artist's contact, its hand nearer the head than before; one undo step takes it away. A
    hand on its own arm is refused with the reason and changes nothing."""
    from sketch2pose_addon import scene
    from sketch2pose_addon.core.preview import closest_between_parts, posed_vertices
    from sketch2pose_addon.core.result import result_from_text
    body = pipeline.get_body()

    def gap(result):
        v, _, labels = posed_vertices(result, body)
        return closest_between_parts(v, labels, "left_wrist", "head")[0]

    bpy.ops.ed.undo_push(message="before touch")
    before = _state(_arm())
    _run(bpy.ops.sketch2pose.add_contact, hand="left", part="head")
    after = result_from_text(_arm()[scene.PROP_RESULT])
    assert [c.touch for c in after.contacts if c.touch] == [["left", "head"]]
    assert gap(after) < gap(result_from_text(before[1])) - 0.05
    assert "put the left hand on the head" in \
        bpy.context.window_manager.sketch2pose_job.message.lower()
    _undo_restores(before)
    bpy.ops.ed.undo()
    assert _same_state(_state(_arm()), before)
    with pytest.raises(RuntimeError, match="cannot touch its own arm"):
        bpy.ops.sketch2pose.add_contact(hand="left", part="left_elbow")
    assert _same_state(_state(_arm()), before)
