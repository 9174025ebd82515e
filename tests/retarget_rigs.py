"""Procedural armatures for the retargeting tests and benchmark.

An SMPL-X source armature (55 bones, body frame Y up turned into Blender's Z up by the object
rotation, random bone rolls), and target rigs of each family with their own bone names,
hierarchy, extra bones (twist, end, helper, control bones), T or A rest pose, random rolls or
"imported" local axes (bones not pointing down their chains), with or without fingers.
The bone names here are written out per family independently of retarget/bone_maps.
"""
from __future__ import annotations

import math
import random

import bpy
from mathutils import Matrix, Quaternion, Vector

from retarget.bone_table import CHAIN_CHILDREN, PARENT_OF, SMPLX_JOINT_NAMES

FINGERS = ("thumb", "index", "middle", "ring", "pinky")

# Joint positions of a standing figure, body frame (x = character's left, y up, z forward), m.
_LEFT = {
    "hip": (0.09, 0.86, 0.0), "knee": (0.10, 0.48, 0.01), "ankle": (0.10, 0.08, -0.02),
    "foot": (0.11, 0.02, 0.12),
    "collar": (0.07, 1.38, 0.0), "shoulder": (0.18, 1.40, -0.01), "elbow": (0.44, 1.40, -0.02),
    "wrist": (0.69, 1.40, 0.0), "eye_smplhf": (0.03, 1.64, 0.08),
    "index1": (0.79, 1.39, 0.03), "index2": (0.83, 1.39, 0.03), "index3": (0.86, 1.39, 0.03),
    "middle1": (0.80, 1.39, 0.005), "middle2": (0.845, 1.39, 0.005), "middle3": (0.875, 1.39, 0.005),
    "ring1": (0.79, 1.39, -0.02), "ring2": (0.83, 1.39, -0.02), "ring3": (0.86, 1.39, -0.02),
    "pinky1": (0.77, 1.39, -0.04), "pinky2": (0.80, 1.39, -0.04), "pinky3": (0.82, 1.39, -0.04),
    "thumb1": (0.72, 1.38, 0.04), "thumb2": (0.75, 1.37, 0.06), "thumb3": (0.78, 1.37, 0.07),
}
JOINTS_BODY = {
    "pelvis": (0.0, 0.95, 0.0), "spine1": (0.0, 1.06, -0.01), "spine2": (0.0, 1.19, 0.0),
    "spine3": (0.0, 1.25, 0.01), "neck": (0.0, 1.47, -0.01), "head": (0.0, 1.58, 0.02),
    "jaw": (0.0, 1.55, 0.05),
}
for _k, _v in _LEFT.items():
    JOINTS_BODY["left_" + _k] = _v
    JOINTS_BODY["right_" + _k] = (-_v[0], _v[1], _v[2])
assert set(JOINTS_BODY) == set(SMPLX_JOINT_NAMES)


def body_to_blender(v):
    return Vector((v[0], -v[2], v[1]))


BODY_TO_BLENDER = Matrix.Rotation(math.pi / 2, 4, "X")   # the source object's rotation


def _leaf_tail(joint, head, parent_head):
    if joint == "head":
        return head + Vector((0, 0, 0.14))
    if joint == "jaw":
        return head + Vector((0, -0.06, -0.04))
    if "eye" in joint:
        return head + Vector((0, -0.03, 0))
    if joint.endswith("_foot"):
        return head + Vector((0, -0.07, -0.01))
    d = (head - parent_head).normalized()
    return head + d * 0.025


def _new_armature(name, bones, matrix_world=Matrix.Identity(4), scale=1.0):
    """bones: list of dicts name, parent, head, tail, roll (heads in the object's space)."""
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    obj.matrix_world = matrix_world @ Matrix.Scale(scale, 4)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    made = {}
    for spec in bones:
        eb = arm.edit_bones.new(spec["name"])
        eb.head = spec["head"] / scale
        eb.tail = spec["tail"] / scale
        eb.roll = spec.get("roll", 0.0)
        made[spec["name"]] = eb
    for spec in bones:
        if spec.get("parent"):
            made[spec["name"]].parent = made[spec["parent"]]
            if spec.get("connect") and (made[spec["parent"]].tail - made[spec["name"]].head).length < 1e-6:
                made[spec["name"]].use_connect = True
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def build_smplx_source(name="SMPLX", seed=0):
    """The SMPL-X armature as the add-on might build it: bones in the body frame, tails at the
    child joint, random rolls, object turned so the figure stands in Blender's Z up."""
    rng = random.Random(seed)
    bones = []
    for j in SMPLX_JOINT_NAMES:
        head = Vector(JOINTS_BODY[j])
        kids = CHAIN_CHILDREN[j]
        if kids:
            tail = Vector(JOINTS_BODY[kids[0]])
        else:
            # leaves in the body frame: reuse the Blender-frame helper in body axes
            p = Vector(JOINTS_BODY[PARENT_OF[j]])
            tb = _leaf_tail(j, body_to_blender(head), body_to_blender(p))
            tail = Vector((tb.x, tb.z, -tb.y))
        bones.append(dict(name=j, parent=PARENT_OF[j], head=head, tail=tail,
                          roll=rng.uniform(-math.pi, math.pi)))
    return _new_armature(name, bones, BODY_TO_BLENDER)


def pose_smplx(obj, rotations, transl=(0.0, 0.0, 0.0)):
    """Pose the source like SMPL-X: rotations {joint: axis-angle (3,) in the body frame,
    relative to the parent}; transl moves the pelvis (body frame)."""
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
        pb.matrix_basis = Matrix.Identity(4)
    for j, rv in rotations.items():
        rv = Vector(rv)
        rot = Quaternion(rv.normalized(), rv.length).to_matrix() if rv.length > 1e-12 else Matrix.Identity(3)
        pb = obj.pose.bones[j]
        rest = pb.bone.matrix_local.to_3x3()
        basis = (rest.transposed() @ rot @ rest).to_4x4()
        if j == "pelvis":
            basis.translation = rest.transposed() @ Vector(transl)
        pb.matrix_basis = basis
    if "pelvis" not in rotations and any(transl):
        pb = obj.pose.bones["pelvis"]
        pb.location = pb.bone.matrix_local.to_3x3().transposed() @ Vector(transl)


# ------------------------------------------------------------------------------------------
# Target rigs.  A family spec: concept names {joint: bone} (sides via {s}/{S}), extra bones
# (name, parent, point) and parent overrides.  Points: a joint name, ("lerp", a, b, t) or
# ("off", joint, (dx, dy, dz)) in Blender axes.

def _fill(v, side, S):
    if isinstance(v, str):
        return v.replace("{S}", S).replace("{s}", side)
    if isinstance(v, tuple):
        return tuple(_fill(x, side, S) for x in v)
    return v


def _sides(table, L, R):
    out = {}
    for k, v in table.items():
        if "{s}" in k or "{S}" in str(v) or "{s}" in str(v):
            for side, S in (("left", L), ("right", R)):
                out[k.replace("{s}", side)] = _fill(v, side, S)
        else:
            out[k] = v
    return out


def _finger_names(fmt, fnames):
    return {f"{{s}}_{f}{k}": fmt.format(n=fnames[f], k=k) for f in FINGERS for k in (1, 2, 3)}


FAMILIES = {}


def _family(key, names, extras=(), parents=None, L="L", R="R", expect="", positions=None):
    FAMILIES[key] = dict(names=_sides(names, L, R),
                         extras=[_sides({"{s}x": e}, L, R) for e in extras],
                         parents=_sides(parents or {}, L, R), expect=expect, L=L, R=R,
                         positions=positions or {})


_family("mixamo", {
    "pelvis": "Hips", "spine1": "Spine", "spine2": "Spine1", "spine3": "Spine2", "neck": "Neck",
    "head": "Head", "{s}_collar": "{S}Shoulder", "{s}_shoulder": "{S}Arm",
    "{s}_elbow": "{S}ForeArm", "{s}_wrist": "{S}Hand", "{s}_hip": "{S}UpLeg",
    "{s}_knee": "{S}Leg", "{s}_ankle": "{S}Foot", "{s}_foot": "{S}ToeBase",
    "{s}_eye_smplhf": "{S}Eye",
    **_finger_names("{{S}}Hand{n}{k}", dict(thumb="Thumb", index="Index", middle="Middle",
                                            ring="Ring", pinky="Pinky")),
}, extras=[("HeadTop_End", "Head", ("off", "head", (0, 0, 0.16))),
           ("{S}Toe_End", "{S}ToeBase", ("off", "{s}_foot", (0, -0.06, 0)))],
   L="Left", R="Right", expect="mixamo")

_family("rigify_metarig", {
    "pelvis": "spine", "spine1": "spine.001", "spine2": "spine.002", "spine3": "spine.003",
    "neck": "spine.004", "head": "spine.006", "{s}_collar": "shoulder.{S}",
    "{s}_shoulder": "upper_arm.{S}", "{s}_elbow": "forearm.{S}", "{s}_wrist": "hand.{S}",
    "{s}_hip": "thigh.{S}", "{s}_knee": "shin.{S}", "{s}_ankle": "foot.{S}", "{s}_foot": "toe.{S}",
    **{f"{{s}}_{f}{k}": (f"f_{f}.0{k}.{{S}}" if f != "thumb" else f"thumb.0{k}.{{S}}")
       for f in FINGERS for k in (1, 2, 3)},
}, extras=[("spine.005", "spine.004", ("lerp", "neck", "head", 0.5)),
           ("pelvis.{S}", "spine", ("lerp", "pelvis", "{s}_hip", 0.5)),
           ("breast.{S}", "spine.003", ("off", "spine3", (0.0, -0.1, 0.0))),
           ("heel.02.{S}", "foot.{S}", ("off", "{s}_ankle", (0, 0.05, -0.06))),
           ("palm.01.{S}", "hand.{S}", ("lerp", "{s}_wrist", "{s}_index1", 0.3)),
           ("palm.02.{S}", "hand.{S}", ("lerp", "{s}_wrist", "{s}_middle1", 0.3))],
   parents={"{s}_index1": "palm.01.{S}", "{s}_middle1": "palm.02.{S}", "head": "spine.005"},
   expect="rigify_metarig")

# A generated Rigify rig, as its FK controls hang together (constraints replaced by parents):
# below the spine pivot the FK controls sit at the top of the part they move (spine_fk at the
# lower back's foot turns the hips segment, spine_fk.001 at the pivot turns the lower back),
# torso is the master, and each ORG bone follows its control.
_rigify_gen_names = {
    "pelvis": "spine_fk", "spine1": "spine_fk.001", "spine2": "spine_fk.002",
    "spine3": "spine_fk.003", "neck": "neck", "head": "head", "{s}_collar": "shoulder.{S}",
    "{s}_shoulder": "upper_arm_fk.{S}", "{s}_elbow": "forearm_fk.{S}", "{s}_wrist": "hand_fk.{S}",
    "{s}_hip": "thigh_fk.{S}", "{s}_knee": "shin_fk.{S}", "{s}_ankle": "foot_fk.{S}",
    "{s}_foot": "toe_fk.{S}",
    **{f"{{s}}_{f}{k}": (f"f_{f}.0{k}.{{S}}" if f != "thumb" else f"thumb.0{k}.{{S}}")
       for f in FINGERS for k in (1, 2, 3)},
}
RIGIFY_ORG = {"pelvis": "spine", "spine1": "spine.001", "spine2": "spine.002",
              "spine3": "spine.003", "neck": "spine.004", "head": "spine.006",
              "{s}_collar": "shoulder.{S}", "{s}_shoulder": "upper_arm.{S}",
              "{s}_elbow": "forearm.{S}", "{s}_wrist": "hand.{S}", "{s}_hip": "thigh.{S}",
              "{s}_knee": "shin.{S}", "{s}_ankle": "foot.{S}", "{s}_foot": "toe.{S}"}
_rigify_extras = [("root", None, ("off", "pelvis", (0, 0, -0.95))),
                  ("torso", "root", ("lerp", "pelvis", "spine1", 0.5)),
                  ("hips", "torso", "spine2"), ("chest", "torso", "spine2"),
                  ("upper_arm_parent.{S}", "shoulder.{S}", "{s}_shoulder"),
                  ("thigh_parent.{S}", "ORG-spine", "{s}_hip"),
                  ("hand_ik.{S}", "root", "{s}_wrist"), ("foot_ik.{S}", "root", "{s}_ankle")]
_rigify_extras += [("ORG-" + n, _rigify_gen_names[j], j,
                    CHAIN_CHILDREN[j.replace("{s}", "left")][0].replace("left", "{s}")
                    if CHAIN_CHILDREN[j.replace("{s}", "left")] else None)
                   for j, n in RIGIFY_ORG.items()]
RIGIFY_ORG = _sides({j: "ORG-" + n for j, n in RIGIFY_ORG.items()}, "L", "R")
_family("rigify_generated", _rigify_gen_names, extras=_rigify_extras,
        parents={"pelvis": "spine_fk.001", "spine1": "torso", "spine2": "torso",
                 "{s}_shoulder": "upper_arm_parent.{S}", "{s}_hip": "thigh_parent.{S}"},
        positions={"pelvis": "spine1", "spine1": "spine2"},
        expect="rigify_fk")

_ue_common = {
    "pelvis": "pelvis", "neck": "neck_01", "head": "head", "{s}_collar": "clavicle_{S}",
    "{s}_shoulder": "upperarm_{S}", "{s}_elbow": "lowerarm_{S}", "{s}_wrist": "hand_{S}",
    "{s}_hip": "thigh_{S}", "{s}_knee": "calf_{S}", "{s}_ankle": "foot_{S}", "{s}_foot": "ball_{S}",
    **{f"{{s}}_{f}{k}": f"{f}_0{k}_{{S}}" for f in FINGERS for k in (1, 2, 3)},
}
_twists = [("upperarm_twist_01_{S}", "upperarm_{S}", ("lerp", "{s}_shoulder", "{s}_elbow", 0.5)),
           ("lowerarm_twist_01_{S}", "lowerarm_{S}", ("lerp", "{s}_elbow", "{s}_wrist", 0.6)),
           ("thigh_twist_01_{S}", "thigh_{S}", ("lerp", "{s}_hip", "{s}_knee", 0.4)),
           ("calf_twist_01_{S}", "calf_{S}", ("lerp", "{s}_knee", "{s}_ankle", 0.5))]
_family("ue4", {**_ue_common, "spine1": "spine_01", "spine2": "spine_02", "spine3": "spine_03"},
        extras=[("root", None, ("off", "pelvis", (0, 0, -0.95))),
                ("ik_foot_root", "root", ("off", "pelvis", (0, 0, -0.95))),
                ("ik_foot_{S}", "ik_foot_root", "{s}_ankle"),
                ("ik_hand_root", "root", ("off", "pelvis", (0, 0, -0.95))),
                ("ik_hand_gun", "ik_hand_root", "right_wrist"),
                ("ik_hand_{S}", "ik_hand_gun", "{s}_wrist")] + _twists,
        parents={"pelvis": "root"}, L="l", R="r", expect="ue4_mannequin")
_family("ue5", {**_ue_common, "spine1": "spine_01", "spine2": "spine_03", "spine3": "spine_05"},
        extras=[("root", None, ("off", "pelvis", (0, 0, -0.95))),
                ("spine_02", "spine_01", ("lerp", "spine1", "spine2", 0.5)),
                ("spine_04", "spine_03", ("lerp", "spine2", "spine3", 0.5)),
                ("neck_02", "neck_01", ("lerp", "neck", "head", 0.5)),
                ("index_metacarpal_{S}", "hand_{S}", ("lerp", "{s}_wrist", "{s}_index1", 0.2)),
                ("middle_metacarpal_{S}", "hand_{S}", ("lerp", "{s}_wrist", "{s}_middle1", 0.2)),
                ("ring_metacarpal_{S}", "hand_{S}", ("lerp", "{s}_wrist", "{s}_ring1", 0.2)),
                ("pinky_metacarpal_{S}", "hand_{S}", ("lerp", "{s}_wrist", "{s}_pinky1", 0.2)),
                ("upperarm_twist_02_{S}", "upperarm_{S}", ("lerp", "{s}_shoulder", "{s}_elbow", 0.7))]
        + _twists,
        parents={"pelvis": "root", "spine2": "spine_02", "spine3": "spine_04", "head": "neck_02",
                 "{s}_index1": "index_metacarpal_{S}", "{s}_middle1": "middle_metacarpal_{S}",
                 "{s}_ring1": "ring_metacarpal_{S}", "{s}_pinky1": "pinky_metacarpal_{S}"},
        L="l", R="r", expect="ue5_mannequin")
_family("mpfb_game_engine", {**_ue_common, "spine1": "spine_01", "spine2": "spine_02",
                             "spine3": "spine_03"},
        extras=[("Root", None, ("off", "pelvis", (0, 0, -0.95)))], parents={"pelvis": "Root"},
        L="l", R="r", expect="mpfb_game_engine")

_family("mpfb_default", {
    "pelvis": "root", "spine1": "spine04", "spine2": "spine03", "spine3": "spine01",
    "neck": "neck01", "head": "head", "jaw": "jaw", "{s}_eye_smplhf": "eye.{S}",
    "{s}_collar": "clavicle.{S}", "{s}_shoulder": "upperarm01.{S}", "{s}_elbow": "lowerarm01.{S}",
    "{s}_wrist": "wrist.{S}", "{s}_hip": "upperleg01.{S}", "{s}_knee": "lowerleg01.{S}",
    "{s}_ankle": "foot.{S}", "{s}_foot": "toe3-1.{S}",
    **_finger_names("finger{n}-{k}.{{S}}", dict(thumb=1, index=2, middle=3, ring=4, pinky=5)),
}, extras=[("spine05", "root", ("lerp", "pelvis", "spine1", 0.4)),
           ("spine02", "spine03", ("lerp", "spine2", "spine3", 0.5)),
           ("neck02", "neck01", ("lerp", "neck", "head", 0.4)),
           ("neck03", "neck02", ("lerp", "neck", "head", 0.7)),
           ("pelvis.{S}", "root", ("lerp", "pelvis", "{s}_hip", 0.3)),
           ("shoulder01.{S}", "clavicle.{S}", ("lerp", "{s}_collar", "{s}_shoulder", 0.8)),
           ("upperarm02.{S}", "upperarm01.{S}", ("lerp", "{s}_shoulder", "{s}_elbow", 0.5)),
           ("lowerarm02.{S}", "lowerarm01.{S}", ("lerp", "{s}_elbow", "{s}_wrist", 0.5)),
           ("upperleg02.{S}", "upperleg01.{S}", ("lerp", "{s}_hip", "{s}_knee", 0.5)),
           ("lowerleg02.{S}", "lowerleg01.{S}", ("lerp", "{s}_knee", "{s}_ankle", 0.5)),
           ("metacarpal1.{S}", "wrist.{S}", ("lerp", "{s}_wrist", "{s}_index1", 0.2)),
           ("metacarpal2.{S}", "wrist.{S}", ("lerp", "{s}_wrist", "{s}_middle1", 0.2)),
           ("metacarpal3.{S}", "wrist.{S}", ("lerp", "{s}_wrist", "{s}_ring1", 0.2)),
           ("metacarpal4.{S}", "wrist.{S}", ("lerp", "{s}_wrist", "{s}_pinky1", 0.2)),
           ("toe1-1.{S}", "foot.{S}", ("off", "{s}_foot", (-0.03, 0, 0)))],
   parents={"spine1": "spine05", "spine3": "spine02", "neck": "spine01", "head": "neck03",
            "{s}_shoulder": "shoulder01.{S}", "{s}_elbow": "upperarm02.{S}",
            "{s}_wrist": "lowerarm02.{S}", "{s}_knee": "upperleg02.{S}",
            "{s}_ankle": "lowerleg02.{S}", "{s}_hip": "pelvis.{S}",
            "{s}_index1": "metacarpal1.{S}", "{s}_middle1": "metacarpal2.{S}",
            "{s}_ring1": "metacarpal3.{S}", "{s}_pinky1": "metacarpal4.{S}"},
   expect="mpfb_default")

_family("vrm", {
    "pelvis": "J_Bip_C_Hips", "spine1": "J_Bip_C_Spine", "spine2": "J_Bip_C_Chest",
    "spine3": "J_Bip_C_UpperChest", "neck": "J_Bip_C_Neck", "head": "J_Bip_C_Head",
    "{s}_eye_smplhf": "J_Adj_{S}_FaceEye",
    "{s}_collar": "J_Bip_{S}_Shoulder", "{s}_shoulder": "J_Bip_{S}_UpperArm",
    "{s}_elbow": "J_Bip_{S}_LowerArm", "{s}_wrist": "J_Bip_{S}_Hand",
    "{s}_hip": "J_Bip_{S}_UpperLeg", "{s}_knee": "J_Bip_{S}_LowerLeg",
    "{s}_ankle": "J_Bip_{S}_Foot", "{s}_foot": "J_Bip_{S}_ToeBase",
    **_finger_names("J_Bip_{{S}}_{n}{k}", dict(thumb="Thumb", index="Index", middle="Middle",
                                               ring="Ring", pinky="Little")),
}, extras=[("Root", None, ("off", "pelvis", (0, 0, -0.95)))], parents={"pelvis": "Root"},
   expect="vrm")

_family("character_creator", {
    "pelvis": "CC_Base_Hip", "spine1": "CC_Base_Waist", "spine2": "CC_Base_Spine01",
    "spine3": "CC_Base_Spine02", "neck": "CC_Base_NeckTwist01", "head": "CC_Base_Head",
    "jaw": "CC_Base_JawRoot", "{s}_eye_smplhf": "CC_Base_{S}_Eye",
    "{s}_collar": "CC_Base_{S}_Clavicle", "{s}_shoulder": "CC_Base_{S}_Upperarm",
    "{s}_elbow": "CC_Base_{S}_Forearm", "{s}_wrist": "CC_Base_{S}_Hand",
    "{s}_hip": "CC_Base_{S}_Thigh", "{s}_knee": "CC_Base_{S}_Calf",
    "{s}_ankle": "CC_Base_{S}_Foot", "{s}_foot": "CC_Base_{S}_ToeBase",
    **_finger_names("CC_Base_{{S}}_{n}{k}", dict(thumb="Thumb", index="Index", middle="Mid",
                                                 ring="Ring", pinky="Pinky")),
}, extras=[("CC_Base_BoneRoot", None, ("off", "pelvis", (0, 0, -0.95))),
           ("CC_Base_Pelvis", "CC_Base_Hip", ("off", "pelvis", (0, 0, -0.02))),
           ("CC_Base_NeckTwist02", "CC_Base_NeckTwist01", ("lerp", "neck", "head", 0.5)),
           ("CC_Base_{S}_UpperarmTwist01", "CC_Base_{S}_Upperarm", ("lerp", "{s}_shoulder", "{s}_elbow", 0.3)),
           ("CC_Base_{S}_ForearmTwist01", "CC_Base_{S}_Forearm", ("lerp", "{s}_elbow", "{s}_wrist", 0.7))],
   parents={"pelvis": "CC_Base_BoneRoot", "{s}_hip": "CC_Base_Pelvis", "head": "CC_Base_NeckTwist02"},
   expect="character_creator")

_family("daz_genesis", {
    "pelvis": "hip", "spine1": "abdomenLower", "spine2": "abdomenUpper", "spine3": "chestUpper",
    "neck": "neckLower", "head": "head", "{s}_eye_smplhf": "{S}Eye",
    "{s}_collar": "{S}Collar", "{s}_shoulder": "{S}ShldrBend", "{s}_elbow": "{S}ForearmBend",
    "{s}_wrist": "{S}Hand", "{s}_hip": "{S}ThighBend", "{s}_knee": "{S}Shin",
    "{s}_ankle": "{S}Foot", "{s}_foot": "{S}Toe",
    **_finger_names("{{S}}{n}{k}", dict(thumb="Thumb", index="Index", middle="Mid", ring="Ring",
                                        pinky="Pinky")),
}, extras=[("pelvis", "hip", ("off", "pelvis", (0, 0, -0.03))),
           ("chestLower", "abdomenUpper", ("lerp", "spine2", "spine3", 0.5)),
           ("neckUpper", "neckLower", ("lerp", "neck", "head", 0.5)),
           ("{S}ThighTwist", "{S}ThighBend", ("lerp", "{s}_hip", "{s}_knee", 0.4)),
           ("{S}ShldrTwist", "{S}ShldrBend", ("lerp", "{s}_shoulder", "{s}_elbow", 0.4)),
           ("{S}ForearmTwist", "{S}ForearmBend", ("lerp", "{s}_elbow", "{s}_wrist", 0.4))],
   parents={"{s}_hip": "pelvis", "spine3": "chestLower", "head": "neckUpper",
            "{s}_knee": "{S}ThighTwist", "{s}_elbow": "{S}ShldrTwist", "{s}_wrist": "{S}ForearmTwist"},
   L="l", R="r", expect="daz_genesis")


def _rest_joints(rest_pose):
    """Joint positions (Blender axes, metres) for a T or an A rest pose. The A pose lowers
    the arms 45 degrees, bends the elbows 10 degrees and turns each hand 40 degrees about
    the forearm, so the rest hands do not lie the way the source's do."""
    J = {j: body_to_blender(v) for j, v in JOINTS_BODY.items()}
    if rest_pose == "A":
        for side, sign in (("left", 1), ("right", -1)):
            arm = [j for j in J if j.startswith(side) and any(
                k in j for k in ("shoulder", "elbow", "wrist") + FINGERS)]
            down = Matrix.Rotation(sign * math.radians(45), 3, "Y")
            pivot = J[f"{side}_shoulder"].copy()
            for j in arm:
                J[j] = pivot + down @ (J[j] - pivot)
            bend = Matrix.Rotation(math.radians(10), 3, "Z")
            pivot = J[f"{side}_elbow"].copy()
            for j in arm:
                if "shoulder" not in j and "elbow" not in j:
                    J[j] = pivot + bend @ (J[j] - pivot)
            axis = (J[f"{side}_wrist"] - J[f"{side}_elbow"]).normalized()
            twist = Matrix.Rotation(math.radians(40), 3, axis)
            pivot = J[f"{side}_wrist"].copy()
            for j in arm:
                if any(f in j for f in FINGERS):
                    J[j] = pivot + twist @ (J[j] - pivot)
    return J


def build_rig(family, rest_pose="T", fingers=True, axes="chain", scale=1.0, prefix="",
              unit_scale=1.0, name=None, seed=1, drop=(), y_up=False):
    """A target rig of ``family`` (key of FAMILIES).

    axes: "chain" (bones point at their child, random rolls) or "imported" (each bone points
    along a random local axis). scale: size of the character relative to the source.
    unit_scale: bones stored in other units with the object scaled back (0.01 = centimetres).
    drop: SMPL-X joints left out (with their bones).
    y_up: bones stored Y up with the object turned 90 degrees about X (an FBX import)."""
    rng = random.Random(seed)
    fam = FAMILIES[family]
    J = {j: v * scale for j, v in _rest_joints(rest_pose).items()}
    J = {j: v + Vector((0.5, 0.3, 0.0)) for j, v in J.items()}     # not at the origin

    def point(p):
        if isinstance(p, str):
            return J[p].copy()
        if p[0] == "lerp":
            return J[p[1]].lerp(J[p[2]], p[3])
        return J[p[1]] + Vector(p[2]) * scale

    concept = {j: b for j, b in fam["names"].items()
               if j not in drop and (fingers or not any(f in j for f in FINGERS))}
    specs = {}
    for j, bone in concept.items():
        parent = PARENT_OF[j]
        while parent is not None and parent not in concept:
            parent = PARENT_OF[parent]
        at = fam["positions"].get(j, j)     # a control placed at another joint
        specs[bone] = dict(name=bone, parent=concept.get(parent), head=J[at], joint=j)
    for extra in fam["extras"]:
        for side_key in ("leftx", "rightx", "{s}x"):
            if side_key in extra:
                nm, par, pt, *tail_pt = extra[side_key]
                try:
                    h = point(pt)
                except KeyError:
                    continue
                if nm in specs:
                    continue
                if not fingers and any(f in str(pt) for f in FINGERS):
                    continue
                along = point(("lerp", pt[1], pt[2], 1.0)) if isinstance(pt, tuple) and \
                    pt[0] == "lerp" else None
                if tail_pt and tail_pt[0]:
                    along = point(tail_pt[0])          # a bone spanning to the next joint
                elif tail_pt and isinstance(pt, str) and pt in J and PARENT_OF[pt]:
                    along = _leaf_tail(pt, h, point(PARENT_OF[pt]))    # a leaf joint's bone
                specs[nm] = dict(name=nm, parent=par, head=h, joint=None, along=along)
    for j, par in fam["parents"].items():
        if j in concept and par is not None and par in specs:
            specs[concept[j]]["parent"] = par
    for spec in specs.values():
        if spec["parent"] is not None and spec["parent"] not in specs:
            spec["parent"] = None
    # tails
    kids = {}
    for n, spec in specs.items():
        if spec["parent"]:
            kids.setdefault(spec["parent"], []).append(n)
    for n, spec in specs.items():
        j = spec["joint"]
        tail = None
        if axes == "chain" and j is not None:
            for c in CHAIN_CHILDREN[j]:
                if c in concept and (J[c] - spec["head"]).length > 1e-4:
                    # the next bone along the chain in this rig (a twist bone may come first)
                    tail = J[c]
                    for k in kids.get(n, []):
                        hk = specs[k]["head"]
                        if (hk - spec["head"]).length > 1e-4 and (hk - spec["head"]).normalized().dot(
                                (J[c] - spec["head"]).normalized()) > 0.999 and \
                                (hk - spec["head"]).length < (tail - spec["head"]).length:
                            tail = hk
                    break
            if tail is None:
                par = PARENT_OF[j]
                tail = _leaf_tail(j, spec["head"], J[par] if par else spec["head"] - Vector((0, 0, 1)))
        if tail is None:
            if axes == "chain" and spec.get("along") is not None and \
                    (spec["along"] - spec["head"]).length > 1e-4:
                tail = spec["along"]                     # twist/helper bones lie along the limb
            elif axes == "chain":
                tail = spec["head"] + Vector((0, 0.1 * scale, 0))   # controls point back
            else:
                d = Vector((rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(0, 1))).normalized()
                tail = spec["head"] + d * 0.06 * scale
        spec["tail"] = tail
        spec["roll"] = rng.uniform(-math.pi, math.pi)
        spec["connect"] = axes == "chain" and j is not None and j != "pelvis"
    order = list(specs.values())
    for spec in order:
        spec["name"] = prefix + spec["name"]
        if spec["parent"]:
            spec["parent"] = prefix + spec["parent"]
    world = Matrix.Identity(4)
    if y_up:
        world = Matrix.Rotation(math.pi / 2, 4, "X")
        to_local = world.inverted()
        for spec in order:
            spec["head"] = to_local @ spec["head"]
            spec["tail"] = to_local @ spec["tail"]
    obj = _new_armature(name or f"{family}_{rest_pose}", order, world, scale=unit_scale)
    if family == "rigify_generated":
        for b in ("upper_arm_parent.L", "upper_arm_parent.R", "thigh_parent.L", "thigh_parent.R"):
            if prefix + b in obj.pose.bones:
                obj.pose.bones[prefix + b]["IK_FK"] = 0.0
    for pb in obj.pose.bones:
        pb.rotation_mode = rng.choice(["QUATERNION", "XYZ", "ZXY"])
    obj["expect_family"] = fam["expect"]
    obj["concept_bones"] = {j: prefix + b for j, b in concept.items()}
    return obj


# ------------------------------------------------------------------------------------------
# Poses.

def _rx(d):
    return (math.radians(d), 0.0, 0.0)


def _ry(d):
    return (0.0, math.radians(d), 0.0)


def _rz(d):
    return (0.0, 0.0, math.radians(d))


HAND_WRITTEN_POSES = {
    "arms_up": ({"left_shoulder": _rz(80), "right_shoulder": _rz(-80), "left_elbow": _ry(-30),
                 "right_elbow": _ry(30), "head": _rx(-15)}, (0, 0, 0)),
    "squat": ({"left_hip": _rx(-95), "right_hip": _rx(-95), "left_knee": _rx(110),
               "right_knee": _rx(110), "left_ankle": _rx(-15), "right_ankle": _rx(-15),
               "spine1": _rx(25), "left_shoulder": _ry(60), "right_shoulder": _ry(-60)},
              (0, -0.38, 0.05)),
    "walk": ({"left_hip": _rx(-30), "right_hip": _rx(20), "left_knee": _rx(20),
              "right_knee": _rx(45), "left_shoulder": (0.3, 0.0, -1.2),
              "right_shoulder": (-0.3, 0.0, 1.2), "left_elbow": _ry(-25), "right_elbow": _ry(25),
              "pelvis": _ry(10)}, (0.0, -0.02, 0.1)),
    "twist_reach": ({"pelvis": _ry(40), "spine2": _ry(20), "left_shoulder": (0.0, 0.6, 0.3),
                     "left_elbow": (math.radians(70), 0.0, 0.0), "left_wrist": _rz(30),
                     "right_wrist": _ry(-40), "neck": _ry(-30), "left_index1": _rz(-40),
                     "left_thumb2": _ry(30), "right_middle2": _rz(50)}, (0.1, 0.0, -0.1)),
    "lying": ({"pelvis": _rx(-90), "left_shoulder": _rz(-30), "left_knee": _rx(40)},
              (0.0, -0.7, -0.3)),
}


def random_pose(rng: random.Random):
    """Random rotations within loose joint limits plus a global turn and translation."""
    rot = {}
    for j in SMPLX_JOINT_NAMES:
        if j == "pelvis":
            yaw = rng.uniform(-math.pi, math.pi)
            q = Quaternion((0, 1, 0), yaw) @ Quaternion(
                Vector((rng.gauss(0, 1), 0, rng.gauss(0, 1))).normalized(), rng.uniform(0, 0.4))
            axis, angle = q.to_axis_angle()
            rot[j] = tuple(axis * angle)
            continue
        limit = 0.3 if "spine" in j or j in ("neck", "jaw") or "eye" in j else 0.9
        if any(f in j for f in FINGERS):
            limit = 0.6
        axis = Vector((rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(0, 1))).normalized()
        rot[j] = tuple(axis * rng.uniform(0, limit))
    transl = (rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.1), rng.uniform(-0.3, 0.3))
    return rot, transl


def clear_scene():
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj, do_unlink=True)
    for arm in list(bpy.data.armatures):
        bpy.data.armatures.remove(arm)


def mixamo_rig_file(path, env, cwd):
    """``path``: a .blend holding only a Mixamo-named character "Hero" in an A-pose, saved by a
    Blender process of its own (the batch's ``--rig`` input, as a user's rig file)."""
    import subprocess
    import sys
    make_rig = ("import sys, bpy; sys.path.insert(0, 'tests'); "
                "from retarget_rigs import build_rig; bpy.ops.wm.read_homefile(use_empty=True); "
                "build_rig('mixamo', rest_pose='A', name='Hero'); "
                f"bpy.ops.wm.save_as_mainfile(filepath={str(path)!r})")
    subprocess.run([sys.executable, "-c", make_rig], check=True, env=env, cwd=cwd,
                   capture_output=True, timeout=120)
    return path
