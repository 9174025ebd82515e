"""Retargeting: bone maps for each rig family, pose transfer, messages, undo-able operator.

Every rig is built procedurally (tests/retarget_rigs.py): the family's bone names and
hierarchy with its extra bones, T or A rest pose (the A pose also turns the rest hands), random
bone rolls or imported local axes, with and without fingers, in metres or centimetres, Z or Y
up. The source is an SMPL-X armature posed with hand-written and random held-out poses.
"""
import json
import math
import random
from pathlib import Path

import pytest

import bpy  # noqa: E402  (a failing import fails these tests, it does not skip them)
from mathutils import Matrix, Vector  # noqa: E402

import retarget  # noqa: E402
from retarget.bone_table import CHAIN_CHILDREN, SMPLX_JOINT_NAMES, TWIST_REFERENCES  # noqa: E402
from retarget_rigs import (HAND_WRITTEN_POSES, RIGIFY_ORG, build_rig,  # noqa: E402
                           build_smplx_source, pose_smplx, random_pose)

TOLERANCE_DEG = 2.0


@pytest.fixture(scope="module")
def source():
    src = build_smplx_source("SMPLX_retarget_test")
    yield src
    arm = src.data
    bpy.data.objects.remove(src, do_unlink=True)
    bpy.data.armatures.remove(arm)


@pytest.fixture
def fresh(source):
    made = []
    yield made
    for obj in made:
        arm = obj.data
        bpy.data.objects.remove(obj, do_unlink=True)
        bpy.data.armatures.remove(arm)
    pose_smplx(source, {})


def _rig(fresh, *args, **kw):
    obj = build_rig(*args, **kw)
    fresh.append(obj)
    return obj


def _heads(obj):
    bpy.context.view_layer.update()
    return {pb.name: obj.matrix_world @ pb.head for pb in obj.pose.bones}


def _y_axis(obj, name):
    return (obj.matrix_world.to_3x3() @ obj.pose.bones[name].matrix.to_3x3()
            @ Vector((0, 1, 0))).normalized()


def _leg(heads, m):
    return ((heads[m["left_knee"]] - heads[m["left_hip"]]).length
            + (heads[m["left_ankle"]] - heads[m["left_knee"]]).length)


def direction_errors(src, tgt, mapping, check_leaves=True):
    """Angle (deg) between source and target world directions for every mapped bone: along
    the chain to the next mapped joint, along the bone for leaves, and the twist lines."""
    sh, th = _heads(src), _heads(tgt)
    errors = {}
    for j, b in mapping.items():
        for c in CHAIN_CHILDREN[j]:
            if c in mapping:
                ds, dt = sh[c] - sh[j], th[mapping[c]] - th[b]
                if ds.length > 1e-3 and dt.length > 1e-3:
                    errors[j] = math.degrees(ds.angle(dt))
                    break
        else:
            if check_leaves:
                errors[j] = math.degrees(_y_axis(src, j).angle(_y_axis(tgt, b)))
    for j, (a, c) in TWIST_REFERENCES.items():
        if j in mapping and a in mapping and c in mapping:
            ds, dt = sh[c] - sh[a], th[mapping[c]] - th[mapping[a]]
            errors[j + " twist"] = math.degrees(ds.angle(dt))
    return errors


def landing_errors(src, tgt, mapping):
    """Hands and feet relative to the middle of the hips, in leg lengths, source vs target."""
    sh, th = _heads(src), _heads(tgt)
    s_leg = _leg(sh, {j: j for j in SMPLX_JOINT_NAMES})
    t_leg = _leg(th, mapping)
    s_mid = (sh["left_hip"] + sh["right_hip"]) / 2
    t_mid = (th[mapping["left_hip"]] + th[mapping["right_hip"]]) / 2
    out = {}
    for j in ("left_wrist", "right_wrist", "left_ankle", "right_ankle", "head"):
        if j in mapping:
            out[j] = ((sh[j] - s_mid) / s_leg - (th[mapping[j]] - t_mid) / t_leg).length
    return out


def _poses(n_random, seed):
    rng = random.Random(seed)
    poses = list(HAND_WRITTEN_POSES.items())
    poses += [(f"random{i}", random_pose(rng)) for i in range(n_random)]
    return poses


# ------------------------------------------------------------------------------------------
# Names and tables.

def test_joint_names_match_the_project_interface():
    from sketch2pose_addon.core import joint_names
    assert retarget.SMPLX_JOINT_NAMES == joint_names.SMPLX_JOINT_NAMES
    from retarget.bone_table import SMPLX_PARENTS
    assert SMPLX_PARENTS == joint_names.SMPLX_PARENTS


def test_alias_tables_are_plain_json_keyed_by_smplx_names():
    tables = retarget.family_tables()
    families = {t["family"] for t in tables}
    assert {"mixamo", "rigify_metarig", "rigify_fk", "rigify_def", "ue4_mannequin",
            "ue5_mannequin", "mpfb_default", "mpfb_game_engine", "vrm", "character_creator",
            "daz_genesis"} <= families
    for t in tables:
        assert set(t["bones"]) <= set(SMPLX_JOINT_NAMES), t["family"]
        assert all(isinstance(a, list) and a for a in t["bones"].values())


# ------------------------------------------------------------------------------------------
# Detection.

DETECT_CASES = [
    ("mixamo", dict(prefix="mixamorig:", unit_scale=0.01)),
    ("mixamo", dict(fingers=False)),
    ("rigify_metarig", dict(rest_pose="A")),
    ("rigify_generated", dict(rest_pose="A")),
    ("ue4", dict(rest_pose="A", axes="imported", unit_scale=0.01, y_up=True)),
    ("ue5", dict(rest_pose="A")),
    ("mpfb_default", dict(rest_pose="A")),
    ("mpfb_game_engine", dict(fingers=False)),
    ("vrm", dict()),
    ("character_creator", dict(rest_pose="A")),
    ("daz_genesis", dict(rest_pose="A", axes="imported")),
]


@pytest.mark.parametrize("family,kw", DETECT_CASES, ids=[f"{f}-{i}" for i, (f, _) in
                                                          enumerate(DETECT_CASES)])
def test_detects_each_rig_family(fresh, family, kw):
    tgt = _rig(fresh, family, **kw)
    result = retarget.detect_bone_map(tgt)
    assert result.family == tgt["expect_family"]
    expected = dict(tgt["concept_bones"])
    assert result.mapping == expected
    assert set(result.unmapped) == set(SMPLX_JOINT_NAMES) - set(expected)
    assert result.missing_required == []


def _rigify_chain(tgt, prefix):
    """The rig's own ORG-/DEF- chain, which its FK controls move: what a generated rig deforms
    with. (The FK controls below the spine pivot sit above the part they turn.)"""
    names = {b.name for b in tgt.data.bones}
    return {j: prefix + b[4:] for j, b in RIGIFY_ORG.items() if prefix + b[4:] in names}


def test_rigify_generated_rig_moves_its_org_chain_like_the_source(fresh, source):
    tgt = _rig(fresh, "rigify_generated", rest_pose="A")
    bone_map = retarget.detect_bone_map(tgt)
    chain = _rigify_chain(tgt, "ORG-")
    assert len(chain) == 22
    for name, (rotations, transl) in _poses(3, seed=11):
        pose_smplx(source, rotations, transl)
        retarget.retarget_pose(source, tgt, bone_map)
        errors = direction_errors(source, tgt, chain)
        worst = max(errors, key=errors.get)
        assert errors[worst] < TOLERANCE_DEG, (name, worst, errors[worst])
        assert max(landing_errors(source, tgt, chain).values()) < 0.02


RIGIFY_BLEND = Path(__file__).resolve().parent / "data" / "rigify_generated_rig.blend"


def test_a_real_rigify_rig_deforms_like_the_source(fresh, source):
    """Blender's own Rigify output (tests/data/make_rigify_rig.py): constraints, MCH bones,
    IK/FK switches, the reversed hips-side FK chain. Its DEF bones must follow the source."""
    with bpy.data.libraries.load(str(RIGIFY_BLEND), link=False) as (data_from, data_to):
        data_to.objects = ["rig"]
    rig = data_to.objects[0]
    bpy.context.scene.collection.objects.link(rig)
    fresh.append(rig)
    bpy.context.view_layer.update()
    bone_map = retarget.detect_bone_map(rig)
    assert bone_map.family == "rigify_fk" and bone_map.drive == "FK controls"
    chain = _rigify_chain(rig, "DEF-")
    fingers = {j: "DEF-" + b for j, b in bone_map.mapping.items() if j[-1] in "123"
               and ("DEF-" + b) in rig.data.bones}
    chain.update(fingers)
    assert len(chain) >= 50
    s_rest = source.matrix_world @ source.data.bones["pelvis"].head_local
    t_rest = rig.matrix_world @ rig.data.bones["DEF-spine"].head_local
    for name, (rotations, transl) in _poses(1, seed=3)[1:4] + _poses(1, seed=3)[-1:]:
        pose_smplx(source, rotations, transl)
        report = retarget.retarget_pose(source, rig, bone_map)
        assert report.refined and report.max_error_deg < 0.05
        errors = direction_errors(source, rig, chain)
        bones = {k: v for k, v in errors.items() if not k.endswith("twist")}
        worst = max(bones, key=bones.get)
        assert bones[worst] < TOLERANCE_DEG, (name, worst, bones[worst])
        # the hips land where the source's went, scaled by leg length
        bpy.context.view_layer.update()
        s_now = source.matrix_world @ source.pose.bones["pelvis"].head
        t_now = rig.matrix_world @ rig.pose.bones["DEF-spine"].head
        assert (t_now - t_rest - (s_now - s_rest) * report.leg_scale).length < 0.01
    assert rig.pose.bones["upper_arm_parent.L"]["IK_FK"] == 1.0


def test_rigify_generated_rig_drives_fk_controls_and_says_so(fresh, source):
    tgt = _rig(fresh, "rigify_generated", rest_pose="A")
    result = retarget.detect_bone_map(tgt)
    assert result.drive == "FK controls"
    assert result.mapping["left_elbow"] == "forearm_fk.L"
    assert any("FK controls" in n for n in result.notes)
    pose_smplx(source, *HAND_WRITTEN_POSES["walk"])
    report = retarget.retarget_pose(source, tgt, result)
    assert tgt.pose.bones["upper_arm_parent.L"]["IK_FK"] == 1.0
    assert tgt.pose.bones["thigh_parent.R"]["IK_FK"] == 1.0
    assert any("IK_FK" in n for n in report.notes)


# ------------------------------------------------------------------------------------------
# Transfer.

TRANSFER_CASES = [
    ("mixamo", dict(rest_pose="T", prefix="mixamorig:", unit_scale=0.01)),
    ("mixamo", dict(rest_pose="A", fingers=False, scale=1.2)),
    ("rigify_metarig", dict(rest_pose="A", scale=0.9)),
    ("ue4", dict(rest_pose="A", axes="imported", unit_scale=0.01, y_up=True)),
    ("ue5", dict(rest_pose="A", scale=1.1)),
    ("mpfb_default", dict(rest_pose="A")),
    ("mpfb_game_engine", dict(rest_pose="T", fingers=False)),
    ("vrm", dict(rest_pose="T", scale=0.8)),
    ("character_creator", dict(rest_pose="A", y_up=True)),
    ("daz_genesis", dict(rest_pose="A", axes="imported")),
]


@pytest.mark.parametrize("family,kw", TRANSFER_CASES, ids=[f"{f}-{i}" for i, (f, _) in
                                                            enumerate(TRANSFER_CASES)])
def test_mapped_bones_follow_the_source_within_2_degrees(fresh, source, family, kw):
    tgt = _rig(fresh, family, **kw)
    bone_map = retarget.detect_bone_map(tgt)
    leaves = kw.get("axes", "chain") == "chain"
    for name, (rotations, transl) in _poses(3, seed=sum(map(ord, family))):
        pose_smplx(source, rotations, transl)
        report = retarget.retarget_pose(source, tgt, bone_map)
        errors = direction_errors(source, tgt, bone_map.mapping, check_leaves=leaves)
        worst = max(errors, key=errors.get)
        assert errors[worst] < TOLERANCE_DEG, (name, worst, errors[worst])
        assert len(errors) >= 20
        landing = landing_errors(source, tgt, bone_map.mapping)
        assert max(landing.values()) < 0.02, (name, landing)
        assert report.max_error_deg is not None and report.max_error_deg < 0.05


def test_source_at_rest_puts_an_a_pose_target_in_a_t_pose(fresh, source):
    pose_smplx(source, {})
    same = _rig(fresh, "mixamo", rest_pose="T", scale=1.2)      # same rest: stays at rest
    retarget.retarget_pose(source, same)
    bpy.context.view_layer.update()
    for pb in same.pose.bones:
        diff = pb.matrix - pb.bone.matrix_local
        assert max(abs(v) for row in diff for v in row) < 1e-4, pb.name
    a_pose = _rig(fresh, "ue5", rest_pose="A")
    retarget.retarget_pose(source, a_pose)
    heads = _heads(a_pose)
    for side in ("l", "r"):
        arm = heads[f"hand_{side}"] - heads[f"upperarm_{side}"]
        assert abs(arm.z) < 1e-3 * arm.length            # arms level, as in the T pose
        rest = a_pose.data.bones[f"hand_{side}"].head_local - a_pose.data.bones[f"upperarm_{side}"].head_local
        assert rest.z < -0.5 * rest.length               # they hung down at rest


def test_target_bone_lengths_are_kept_and_root_moves_by_leg_ratio(fresh, source):
    tgt = _rig(fresh, "mixamo", scale=1.3)
    rest_len = {b.name: b.length for b in tgt.data.bones}
    rotations, transl = HAND_WRITTEN_POSES["squat"]
    pose_smplx(source, rotations, transl)
    s_rest = source.matrix_world @ source.data.bones["pelvis"].head_local
    report = retarget.retarget_pose(source, tgt)
    bpy.context.view_layer.update()
    s_now = source.matrix_world @ source.pose.bones["pelvis"].head
    t_rest = tgt.matrix_world @ tgt.data.bones["Hips"].head_local
    t_now = tgt.matrix_world @ tgt.pose.bones["Hips"].head
    assert report.leg_scale == pytest.approx(1.3, rel=1e-3)
    assert (t_now - t_rest - (s_now - s_rest) * 1.3).length < 1e-4
    assert (s_now - s_rest).length > 0.3
    for pb in tgt.pose.bones:
        assert (pb.tail - pb.head).length == pytest.approx(rest_len[pb.name], abs=1e-5)


def test_hand_twist_is_matched_where_both_rigs_have_knuckles(fresh, source):
    tgt = _rig(fresh, "vrm", rest_pose="A")      # A pose: rest hands turned 40 degrees
    rotations = {"left_elbow": (math.radians(75), 0.0, 0.0), "left_wrist": (0.0, 0.5, 0.0)}
    pose_smplx(source, rotations)
    bone_map = retarget.detect_bone_map(tgt)
    retarget.retarget_pose(source, tgt, bone_map)
    errors = direction_errors(source, tgt, bone_map.mapping)
    assert errors["left_wrist twist"] < 0.1
    sh, th = _heads(source), _heads(tgt)
    m = bone_map.mapping
    knuckles_s = sh["left_pinky1"] - sh["left_index1"]
    knuckles_t = th[m["left_pinky1"]] - th[m["left_index1"]]
    assert math.degrees(knuckles_s.angle(knuckles_t)) < 0.1


def test_a_constraint_on_an_unmapped_parent_is_corrected(fresh, source):
    tgt = _rig(fresh, "ue4", rest_pose="A")
    empty = bpy.data.objects.new("Turner", None)
    bpy.context.scene.collection.objects.link(empty)
    empty.rotation_euler = (0.0, 0.0, math.radians(30))
    con = tgt.pose.bones["root"].constraints.new("COPY_ROTATION")   # the root turns 30 deg
    con.target = empty
    bpy.context.view_layer.update()
    pose_smplx(source, *HAND_WRITTEN_POSES["twist_reach"])
    bone_map = retarget.detect_bone_map(tgt)
    report = retarget.retarget_pose(source, tgt, bone_map)
    assert report.refined
    errors = direction_errors(source, tgt, bone_map.mapping)
    assert max(errors.values()) < TOLERANCE_DEG
    bpy.data.objects.remove(empty, do_unlink=True)


def test_bones_that_do_not_inherit_rotation_are_set_through_blender(fresh, source):
    tgt = _rig(fresh, "mixamo")
    tgt.data.bones["LeftForeArm"].use_inherit_rotation = False
    pose_smplx(source, *HAND_WRITTEN_POSES["twist_reach"])
    bone_map = retarget.detect_bone_map(tgt)
    report = retarget.retarget_pose(source, tgt, bone_map)
    assert report.refined and report.max_error_deg < 0.05
    assert max(direction_errors(source, tgt, bone_map.mapping).values()) < TOLERANCE_DEG


def test_bones_held_by_their_own_ik_are_named_in_the_report(fresh, source):
    tgt = _rig(fresh, "mixamo")
    ik = tgt.pose.bones["LeftForeArm"].constraints.new("IK")
    ik.target, ik.subtarget, ik.chain_count = tgt, "RightHand", 2
    pose_smplx(source, *HAND_WRITTEN_POSES["arms_up"])
    report = retarget.retarget_pose(source, tgt)
    assert report.max_error_deg > 10
    note = next(n for n in report.notes if "own constraints" in n)
    assert "LeftForeArm (IK" in note and "Mute those constraints" in note


def test_rigify_deform_only_export_drives_the_def_chain(fresh):
    tgt = _rig(fresh, "rigify_metarig", rest_pose="A", prefix="DEF-")
    result = retarget.detect_bone_map(tgt)
    assert result.family == "rigify_def" and result.drive == "DEF deform chain"
    assert result.mapping["left_elbow"] == "DEF-forearm.L"
    assert result.mapping == dict(tgt["concept_bones"])


def test_a_target_disabled_in_the_viewport_is_posed_and_not_misjudged(fresh, source):
    tgt = _rig(fresh, "mixamo")
    tgt.hide_viewport = True              # not evaluated: its pose matrices stay stale
    pose_smplx(source, *HAND_WRITTEN_POSES["walk"])
    bone_map = retarget.detect_bone_map(tgt)
    report = retarget.retarget_pose(source, tgt, bone_map)
    assert not report.refined and report.max_error_deg is None
    assert any("not evaluated" in n for n in report.notes)
    tgt.hide_viewport = False
    assert max(direction_errors(source, tgt, bone_map.mapping).values()) < TOLERANCE_DEG


def test_unreal_ik_helper_bones_stay_on_the_hands_and_feet(fresh, source):
    tgt = _rig(fresh, "ue4", rest_pose="A", unit_scale=0.01)
    pose_smplx(source, *HAND_WRITTEN_POSES["walk"])
    report = retarget.retarget_pose(source, tgt)
    assert set(report.mapped.values()).isdisjoint({"ik_hand_l", "ik_foot_r"})
    heads = _heads(tgt)
    for helper, bone in (("ik_hand_l", "hand_l"), ("ik_hand_r", "hand_r"),
                         ("ik_hand_gun", "hand_r"), ("ik_foot_l", "foot_l"),
                         ("ik_foot_r", "foot_r")):
        assert (heads[helper] - heads[bone]).length < 1e-4, helper
    assert (heads["ik_hand_l"] - tgt.matrix_world @ tgt.data.bones["ik_hand_l"].head_local).length > 0.1


def test_keyframe_at_current_frame(fresh, source):
    tgt = _rig(fresh, "mixamo")
    bpy.context.scene.frame_set(7)
    pose_smplx(source, *HAND_WRITTEN_POSES["walk"])
    report = retarget.retarget_pose(source, tgt, keyframe=True)
    assert report.keyframed and report.frame == 7
    bone_map = retarget.detect_bone_map(tgt)
    for pb in tgt.pose.bones:
        pb.matrix_basis = Matrix.Identity(4)
    bpy.context.scene.frame_set(1)
    bpy.context.scene.frame_set(7)        # the keys bring the pose back
    assert max(direction_errors(source, tgt, bone_map.mapping).values()) < TOLERANCE_DEG
    tgt.animation_data_clear()
    bpy.context.scene.frame_set(1)


# ------------------------------------------------------------------------------------------
# Structural fallback, unknown and half-known rigs.

@pytest.mark.parametrize("family,kw", [("ue5", dict(rest_pose="A")),
                                       ("daz_genesis", dict(rest_pose="A", axes="imported")),
                                       ("mixamo", dict(fingers=False))])
def test_unknown_names_are_mapped_from_the_shape(fresh, source, family, kw):
    tgt = _rig(fresh, family, **kw)
    expected = dict(tgt["concept_bones"])
    renamed = {}
    for i, bone in enumerate(list(tgt.data.bones)):
        old = bone.name
        bone.name = f"Bone.{i:03d}"
        renamed[old] = bone.name
    result = retarget.detect_bone_map(tgt)
    assert result.family == "structural"
    body = {j: renamed[b] for j, b in expected.items() if "eye" not in j and j != "jaw"}
    assert {j: result.mapping.get(j) for j in body} == body
    assert "left_eye_smplhf" in result.unmapped
    pose_smplx(source, *HAND_WRITTEN_POSES["squat"])
    retarget.retarget_pose(source, tgt, result)
    errors = direction_errors(source, tgt, result.mapping, kw.get("axes", "chain") == "chain")
    assert max(errors.values()) < TOLERANCE_DEG


def _snapshot(obj):
    return {pb.name: [list(r) for r in pb.matrix_basis] for pb in obj.pose.bones}


def test_unknown_rig_gets_a_message_listing_what_it_needs_and_stays_untouched(fresh, source):
    arm = bpy.data.armatures.new("Tentacle")
    obj = bpy.data.objects.new("Tentacle", arm)
    bpy.context.scene.collection.objects.link(obj)
    fresh.append(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    parent = None
    for i in range(14):
        eb = arm.edit_bones.new(f"seg{i}")
        eb.head, eb.tail = (0, 0, 0.1 * i), (0, 0, 0.1 * i + 0.1)
        eb.parent = parent
        parent = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    obj.pose.bones["seg3"].rotation_mode = "XYZ"
    obj.pose.bones["seg3"].rotation_euler = (0.3, 0, 0)
    before = _snapshot(obj)
    result = retarget.detect_bone_map(obj)
    assert result.family == "structural"
    assert "left_elbow" in result.unmapped
    pose_smplx(source, *HAND_WRITTEN_POSES["walk"])
    with pytest.raises(retarget.RetargetError) as err:
        retarget.retarget_pose(source, obj)
    message = str(err.value)
    assert "Cannot retarget onto 'Tentacle'" in message
    for need in ("left_elbow (left forearm)", "right_knee (right shin / calf)", "pelvis"):
        assert need in message
    assert _snapshot(obj) == before


def test_half_known_rig_names_the_missing_bones(fresh, source):
    tgt = _rig(fresh, "mixamo", drop=("left_hip", "left_knee", "left_ankle", "left_foot",
                                      "right_hip", "right_knee", "right_ankle", "right_foot"))
    tgt.pose.bones["Spine1"].rotation_mode = "XYZ"
    tgt.pose.bones["Spine1"].rotation_euler = (0.2, 0.1, 0)
    before = _snapshot(tgt)
    result = retarget.detect_bone_map(tgt)
    assert result.family == "mixamo"
    assert set(result.missing_required) == {"left_hip", "left_knee", "left_ankle", "right_hip",
                                            "right_knee", "right_ankle"}
    assert any("left_knee (left shin / calf)" in n for n in result.notes)
    with pytest.raises(retarget.RetargetError) as err:
        retarget.retarget_pose(source, tgt, result)
    assert "left_ankle (left foot)" in str(err.value)
    assert "left_elbow (" not in str(err.value)
    assert _snapshot(tgt) == before


def test_map_naming_absent_bones_fails_cleanly(fresh, source):
    tgt = _rig(fresh, "mixamo")
    mapping = dict(retarget.detect_bone_map(tgt).mapping)
    mapping["left_elbow"] = "NoSuchBone"
    before = _snapshot(tgt)
    with pytest.raises(retarget.RetargetError) as err:
        retarget.retarget_pose(source, tgt, mapping)
    assert "NoSuchBone" in str(err.value) and "left_elbow" in str(err.value)
    assert _snapshot(tgt) == before
    with pytest.raises(retarget.RetargetError):
        retarget.retarget_pose(source, source)
    with pytest.raises(retarget.RetargetError, match="not an SMPL-X armature"):
        retarget.retarget_pose(tgt, source)


# ------------------------------------------------------------------------------------------
# JSON maps.

def test_bone_map_saves_as_editable_json_and_loads_back(fresh, source, tmp_path):
    tgt = _rig(fresh, "ue4", rest_pose="A")
    result = retarget.detect_bone_map(tgt)
    path = retarget.save_bone_map(result, tmp_path / "rig.json")
    data = json.loads(path.read_text())
    assert data["format"] == "retarget-bone-map/1" and data["family"] == "ue4_mannequin"
    assert data["mapping"]["left_elbow"] == "lowerarm_l"
    # the user fixes one row by hand: the forearm twist bone carries the elbow instead
    data["mapping"]["left_elbow"] = "lowerarm_twist_01_l"
    path.write_text(json.dumps(data))
    loaded = retarget.load_bone_map(path)
    assert loaded.mapping["left_elbow"] == "lowerarm_twist_01_l"
    pose_smplx(source, *HAND_WRITTEN_POSES["arms_up"])
    report = retarget.retarget_pose(source, tgt, path)
    assert report.mapped["left_elbow"] == "lowerarm_twist_01_l"
    # a control rig's settings travel with its map
    rigify = retarget.detect_bone_map(_rig(fresh, "rigify_generated", rest_pose="A"))
    again = retarget.load_bone_map(retarget.save_bone_map(rigify, tmp_path / "rigify.json"))
    assert again.root_bone == ["torso"] and again.segments["pelvis"][0] == "ORG-spine"
    assert again.switches == rigify.switches and again.drive == "FK controls"
    assert retarget.load_bone_map(path).followers["ik_hand_l"] == "left_wrist"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"mapping": {"left_forearm": "x"}}))
    with pytest.raises(ValueError, match="left_forearm"):
        retarget.load_bone_map(bad)
    bad.write_text(json.dumps({"mapping": {"left_elbow": "x", "right_elbow": "x"}}))
    with pytest.raises(ValueError, match="both"):
        retarget.load_bone_map(bad)


# ------------------------------------------------------------------------------------------
# The operator.

def test_operator_retargets_in_one_undo_step_and_reports_failures(fresh, source):
    from retarget import blender_ui
    ours = not hasattr(bpy.types.Scene, "retarget_settings")   # the add-on may have done it
    if ours:
        blender_ui.register()
    try:
        assert blender_ui.RETARGET_OT_copy_pose.bl_label == "Retarget Pose"
        assert "UNDO" in blender_ui.RETARGET_OT_copy_pose.bl_options
        tgt = _rig(fresh, "mpfb_default", rest_pose="A")
        settings = bpy.context.scene.retarget_settings
        settings.source, settings.target = None, tgt
        found = blender_ui.source_of(bpy.context)             # found by its SMPL-X bones
        assert found is not None and found != tgt and "left_wrist" in found.data.bones
        settings.source = source
        assert bpy.ops.retarget.detect_map() == {"FINISHED"}
        assert settings.family == "mpfb_default" and len(settings.rows) == 55
        row = next(r for r in settings.rows if r.joint == "left_elbow")
        assert row.bone == "lowerarm01.L"
        pose_smplx(source, *HAND_WRITTEN_POSES["walk"])
        settings.keyframe = False
        assert bpy.ops.retarget.copy_pose() == {"FINISHED"}
        mapping = {r.joint: r.bone for r in settings.rows if r.bone}
        assert max(direction_errors(source, tgt, mapping).values()) < TOLERANCE_DEG
        assert "Retargeted" in settings.last_report
        # a broken row: the operator cancels, says why, and leaves the rig as it was
        row.bone = ""
        next(r for r in settings.rows if r.joint == "left_shoulder").bone = ""
        before = _snapshot(tgt)
        with pytest.raises(RuntimeError, match="left_elbow"):   # background: errors raise
            bpy.ops.retarget.copy_pose()
        assert "Cannot retarget" in settings.last_report
        assert _snapshot(tgt) == before
    finally:
        if ours:
            blender_ui.unregister()


# ------------------------------------------------------------------------------------------
# The add-on's own SMPL-X armature as the source.

def test_retargets_the_addons_smplx_armature(fresh):
    from sketch2pose_addon import scene as scene_mod
    from sketch2pose_addon.core.body_model import load_body
    rest = scene_mod.RestBody.from_body(load_body())          # the committed free body
    coll = scene_mod.ensure_collection(bpy.context.scene)
    arm = scene_mod.ensure_armature(bpy.context, coll, rest)
    fresh.append(arm)
    rng = random.Random(5)
    for family, kw in (("mixamo", dict(rest_pose="A", unit_scale=0.01)),
                       ("rigify_generated", dict(rest_pose="A"))):
        tgt = _rig(fresh, family, **kw)
        bone_map = retarget.detect_bone_map(tgt)
        for _ in range(3):
            smplx = {"global_orient": [rng.gauss(0, 0.3) for _ in range(3)],
                     "body_pose": [rng.gauss(0, 0.35) for _ in range(63)],
                     "left_hand_pose": [rng.gauss(0, 0.2) for _ in range(45)],
                     "right_hand_pose": [rng.gauss(0, 0.2) for _ in range(45)],
                     "jaw_pose": [0.0] * 3, "leye_pose": [0.0] * 3, "reye_pose": [0.0] * 3,
                     "betas": [0.0] * 10, "transl": [rng.gauss(0, 0.2) for _ in range(3)]}
            scene_mod.apply_pose(arm, smplx)
            retarget.retarget_pose(arm, tgt, bone_map)
            checked = _rigify_chain(tgt, "ORG-") if family.startswith("rigify") else bone_map.mapping
            errors = direction_errors(arm, tgt, checked)
            # twist lines compare body proportions here (two different skeletons): bones only
            bones = {k: v for k, v in errors.items() if not k.endswith("twist")}
            worst = max(bones, key=bones.get)
            assert bones[worst] < TOLERANCE_DEG, (family, worst, bones[worst])
