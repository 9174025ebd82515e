"""Copy the SMPL-X armature's pose onto a target armature through a bone map.

For every mapped joint the target bone gets the source bone's world-space rotation since rest,
applied after a rest-pose compensation that turns the target's rest direction (and, where both
rigs have a reference line across the part, its twist) onto the source's. So a T-pose source
drives an A-pose target, whatever the bone rolls and whichever local axis the bones point
along; the target's bone lengths stay as they are. The hips also move by the source hips'
motion, scaled by the ratio of leg lengths. Helper bones a family names as followers (UE's IK
bones) stay on their joint's bone.

The maths works on pose-bone matrices directly: forward kinematics from each bone's rest
matrix and ``matrix_basis`` (Blender's own composition for bones that inherit rotation and
scale), so a retarget needs no depsgraph update and no constraint (measured against
constraints + bake in tests/bench/bench_retarget.py: faster and more exact). After writing,
the evaluated pose is read back once; mapped bones that missed (bones that do not inherit
rotation, parents driven by constraints) are set again level by level through
``PoseBone.matrix``, and bones held by their own constraints are named in the report.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import bpy
from mathutils import Matrix, Vector

from .bone_table import (CHAIN_CHILDREN, PARENT_OF, REQUIRED, SMPLX_JOINT_NAMES,
                         TWIST_REFERENCES, describe, missing_required)
from .detect import BoneMapResult, detect_bone_map, load_bone_map

Y_AXIS = Vector((0.0, 1.0, 0.0))
REFINE_TOLERANCE_DEG = 0.05


class RetargetError(ValueError):
    """Retargeting cannot run; the message says what is needed. The target is unchanged."""


@dataclass
class RetargetReport:
    family: str
    mapped: dict                      # SMPL-X joint -> target bone that was posed
    skipped: list                     # SMPL-X joints not posed (no target bone or no source bone)
    root_bone: str = ""
    root_motion: tuple = (0.0, 0.0, 0.0)   # metres in world space, after leg scaling
    leg_scale: float = 1.0
    keyframed: bool = False
    frame: int | None = None
    max_error_deg: float | None = None     # largest mapped-bone error in the evaluated pose
    refined: bool = False
    seconds: float = 0.0
    notes: list = field(default_factory=list)

    def summary(self) -> str:
        text = f"Retargeted {len(self.mapped)} bones ({self.family})"
        if self.keyframed:
            text += f", keyed at frame {self.frame}"
        if self.max_error_deg is not None:
            text += f", max error {self.max_error_deg:.3f} deg"
        return text


def _rotation(matrix) -> Matrix:
    """The pure rotation (3x3) of a matrix that may carry scale."""
    return matrix.to_quaternion().to_matrix()


def _frame_align(a1, a2, b1, b2):
    """Rotation taking the frame (a1, a2 orthogonalised) onto (b1, b2); None if degenerate."""
    def frame(u, v):
        u = u.normalized()
        v = v - u * u.dot(v)
        if v.length < 1e-6:
            return None
        v.normalize()
        return Matrix((u, v, u.cross(v))).transposed()
    fa, fb = frame(a1, a2), frame(b1, b2)
    if fa is None or fb is None:
        return None
    return fb @ fa.transposed()


def _swing(a, b) -> Matrix:
    return a.rotation_difference(b).to_matrix()


def _topological(bones):
    order, seen = [], set()
    for bone in bones:
        chain = []
        while bone is not None and bone.name not in seen:
            chain.append(bone)
            bone = bone.parent
        for b in reversed(chain):
            seen.add(b.name)
            order.append(b)
    return order


def _forward_kinematics(order, rest, basis):
    """Pose matrices (armature space) from rest matrices and matrix_basis, parents first."""
    pose = {}
    for bone in order:
        name = bone.name
        if bone.parent is None:
            pose[name] = rest[name] @ basis[name]
        else:
            p = bone.parent.name
            pose[name] = pose[p] @ (rest[p].inverted_safe() @ rest[name]) @ basis[name]
    return pose


def _resolve_map(target_obj, bone_map) -> BoneMapResult:
    if bone_map is None:
        return detect_bone_map(target_obj)
    if isinstance(bone_map, BoneMapResult):
        return bone_map
    if isinstance(bone_map, (str, Path)):
        return load_bone_map(bone_map)
    if isinstance(bone_map, dict):
        if "mapping" in bone_map:
            return BoneMapResult.from_dict(bone_map)
        return BoneMapResult.from_dict({"mapping": bone_map})
    raise RetargetError("bone_map must be None (detect), a BoneMapResult, a {joint: bone} "
                        "dict or the path of a bone-map JSON file")


def _direction_pair(joint, s_heads, s_rot, t_heads, t_rot, mapping, eps_s, eps_t):
    """Rest directions of a joint's bone on source and target, along the same chain: to the
    first joint further down that both rigs have apart from this one; else each bone's +Y.
    Returns (source direction, target direction, found along the chain)."""
    hs, ht = s_heads[joint], t_heads[mapping[joint]]
    for child in CHAIN_CHILDREN[joint]:
        bone = mapping.get(child)
        if bone is None or child not in s_heads:
            continue
        ds, dt = s_heads[child] - hs, t_heads[bone] - ht
        if ds.length > eps_s and dt.length > eps_t:
            return ds.normalized(), dt.normalized(), True
    return ((s_rot[joint] @ Y_AXIS).normalized(), (t_rot[mapping[joint]] @ Y_AXIS).normalized(),
            False)


def _rig_height(heads):
    zs = [v.z for v in heads.values()]
    return max(max(zs) - min(zs), 1e-6)


def _leg_length(heads, mapping):
    total = []
    for side in ("left", "right"):
        names = [mapping.get(f"{side}_{j}") for j in ("hip", "knee", "ankle")]
        if all(n is not None and n in heads for n in names):
            total.append((heads[names[1]] - heads[names[0]]).length
                         + (heads[names[2]] - heads[names[1]]).length)
    return sum(total) / len(total) if total else None


def plan_pose(source_obj, target_obj, bone_map: BoneMapResult):
    """Work out the target's new matrix_basis per bone, touching nothing.

    Returns (basis {bone: Matrix}, desired pose matrices {bone: Matrix}, info dict)."""
    src_bones = source_obj.data.bones
    src_names = {b.name for b in src_bones}
    tgt_bones = target_obj.data.bones
    tgt_names = {b.name for b in tgt_bones}
    src_map = {j: j for j in SMPLX_JOINT_NAMES if j in src_names}
    mapping = {j: b for j, b in bone_map.mapping.items() if b in tgt_names and j in src_map}

    # Source: rest and posed, world space.
    s_order = _topological(src_bones)
    s_rest = {b.name: b.matrix_local.copy() for b in s_order}
    s_basis = {pb.name: pb.matrix_basis.copy() for pb in source_obj.pose.bones}
    s_pose = _forward_kinematics(s_order, s_rest, s_basis)
    sw = source_obj.matrix_world
    sw_rot = _rotation(sw)
    s_head_rest = {j: sw @ s_rest[j].translation for j in src_map}
    s_head_pose = {j: sw @ s_pose[j].translation for j in src_map}
    s_rot_rest = {j: sw_rot @ _rotation(s_rest[j]) for j in src_map}
    s_rot_pose = {j: sw_rot @ _rotation(s_pose[j]) for j in src_map}

    # Target rest, world space.
    t_order = _topological(tgt_bones)
    t_rest = {b.name: b.matrix_local.copy() for b in t_order}
    tw = target_obj.matrix_world
    tw_rot = _rotation(tw)
    t_head_rest = {n: tw @ t_rest[n].translation for n in tgt_names}
    t_rot_rest = {n: tw_rot @ _rotation(t_rest[n]) for n in tgt_names}
    eps_s = 1e-3 * _rig_height(s_head_rest)
    eps_t = 1e-3 * _rig_height(t_head_rest)

    # Rest directions on both sides, and whether the target's bones point down their chains
    # (Blender-made rigs) or along some other local axis (many imported rigs).
    d_src, d_tgt, chain_dir = {}, {}, {}
    for j in mapping:
        d_src[j], d_tgt[j], chain_dir[j] = _direction_pair(
            j, s_head_rest, s_rot_rest, t_head_rest, t_rot_rest, mapping, eps_s, eps_t)
    # A control that sits above the part it moves (Rigify's hips-side FK) takes the rest
    # direction of the part, from a bone the table names (its head to its tail).
    for j, names in getattr(bone_map, "segments", {}).items():
        seg = next((n for n in names if n in tgt_names), None)
        if j in mapping and seg is not None and CHAIN_CHILDREN[j]:
            d = (tw @ tgt_bones[seg].tail_local) - t_head_rest[seg]
            child = next((c for c in CHAIN_CHILDREN[j] if c in src_map), None)
            if d.length > eps_t and child is not None:
                d_tgt[j] = d.normalized()
                d_src[j] = (s_head_rest[child] - s_head_rest[j]).normalized()
                chain_dir[j] = True
    aligned = [(t_rot_rest[mapping[j]] @ Y_AXIS).angle(d_tgt[j], 0.0)
               for j in mapping if chain_dir[j]]
    axes_follow_chain = bool(aligned) and sorted(aligned)[len(aligned) // 2] < math.radians(10)

    def reference(j, heads, names):
        ref = TWIST_REFERENCES.get(j)
        if ref is None or ref[0] not in names or ref[1] not in names:
            return None
        return heads[names[ref[1]]] - heads[names[ref[0]]]

    # Rest-pose compensation per joint (world space): A @ target rest -> source rest.
    align = {}
    glob = Matrix.Identity(3)
    if "pelvis" in mapping:
        rs, rt = reference("pelvis", s_head_rest, src_map), reference("pelvis", t_head_rest, mapping)
        if rs is not None and rt is not None:
            g = _frame_align(d_tgt["pelvis"], rt, d_src["pelvis"], rs)
            if g is not None:
                glob = g
    for j in SMPLX_JOINT_NAMES:
        if j not in mapping:
            continue
        rs, rt = reference(j, s_head_rest, src_map), reference(j, t_head_rest, mapping)
        a = None
        trusted = chain_dir[j] or axes_follow_chain
        if rs is not None and rt is not None:
            if trusted:
                a = _frame_align(d_tgt[j], rt, d_src[j], rs)
            else:   # a leaf with an unknown axis: take the line from its parent instead
                p = PARENT_OF[j]
                if p in mapping and chain_dir.get(p):
                    a = _frame_align(d_tgt[p], rt, d_src[p], rs)
        if a is None and j == "pelvis":
            a = _swing(glob @ d_tgt[j], d_src[j]) @ glob
        if a is None and trusted:
            a = _swing(glob @ d_tgt[j], d_src[j]) @ glob
        if a is None:      # a leaf bone pointing along an unknown axis: turn with its parent
            p = PARENT_OF[j]
            while p is not None and p not in align:
                p = PARENT_OF[p]
            a = align[p] if p is not None else glob
        align[j] = a

    # Desired world rotations, into the target's armature space.
    tw_rot_inv = tw_rot.transposed()
    desired_rot = {}
    for j, bone in mapping.items():
        q = s_rot_pose[j] @ s_rot_rest[j].transposed()
        desired_rot[bone] = tw_rot_inv @ q @ align[j] @ t_rot_rest[bone]

    # Root motion: the source hips' displacement from rest, scaled by leg length. It goes on
    # the table's root bone (a control rig's master, e.g. Rigify's torso: moved, not turned)
    # or else on the bone mapped to the pelvis; the hips pivot (a table-named bone's head,
    # else the root's own head) lands where the source hips went.
    root_bone = next((n for n in getattr(bone_map, "root_bone", []) if n in tgt_names),
                     mapping.get("pelvis"))
    pivot = next((n for n in bone_map.root_pivot if n in tgt_names), root_bone)
    info = {"mapping": mapping, "notes": [], "leg_scale": 1.0, "root_motion": Vector(),
            "root_bone": root_bone or "", "pivot": pivot, "followers": {},
            "pivot_target": None}
    root_offset = Vector()
    if root_bone is not None and "pelvis" in mapping:
        leg_s, leg_t = _leg_length(s_head_rest, src_map), _leg_length(t_head_rest, mapping)
        if leg_s and leg_t:
            info["leg_scale"] = leg_t / leg_s
        else:
            info["notes"].append("legs not mapped: root motion not scaled")
        disp = (s_head_pose["pelvis"] - s_head_rest["pelvis"]) * info["leg_scale"]
        info["root_motion"] = disp
        root_offset = tw.to_3x3().inverted_safe() @ disp
        if tgt_bones[root_bone].use_connect and root_offset.length > 1e-9:
            info["notes"].append(f"'{root_bone}' is connected to its parent: root motion skipped")
            root_offset = Vector()
        info["pivot_target"] = True

    # Forward kinematics on the target, writing mapped bones as we go. Helper bones that
    # follow a joint (UE's ik_hand_l, ik_foot_l ...) keep their rest offset to its bone; they
    # are placed in a second pass, once their joint's bone has its pose. A last pass moves the
    # root so that the pivot is where it should be, when turning the pelvis moved it.
    t_basis = {pb.name: pb.matrix_basis.copy() for pb in target_obj.pose.bones}
    followers = _followers(bone_map, mapping, tgt_bones)

    def run(offset, glued):
        return _target_pass(t_order, t_rest, t_basis, desired_rot, root_bone, offset, glued)

    pose, basis, desired = run(root_offset, {})
    if info["pivot_target"] is not None:
        # where the pivot would be with the root's parents as they are and nothing turned
        rb = tgt_bones[root_bone]
        inherited = t_rest[root_bone] if rb.parent is None else (
            pose[rb.parent.name] @ t_rest[rb.parent.name].inverted_safe() @ t_rest[root_bone])
        target = inherited @ (t_rest[root_bone].inverted_safe() @ t_rest[pivot].translation)
        info["pivot_target"] = target + root_offset
        miss = info["pivot_target"] - pose[pivot].translation
        if miss.length > 1e-6 and not (tgt_bones[root_bone].use_connect):
            root_offset = root_offset + miss
            pose, basis, desired = run(root_offset, {})
    if followers:
        glued = {}
        for name, joint in followers.items():
            anchor = mapping[joint]
            glued[name] = pose[anchor] @ t_rest[anchor].inverted_safe() @ t_rest[name]
        pose, basis, desired = run(root_offset, glued)
        info["followers"] = dict(followers)
    return basis, desired, info


def _followers(bone_map, mapping, tgt_bones):
    """Helper bones to glue to joints: present, unmapped, and no ancestor of a mapped bone."""
    mapped = set(mapping.values())
    out = {}
    for name, joint in getattr(bone_map, "followers", {}).items():
        bone = tgt_bones.get(name)
        if bone is None or name in mapped or joint not in mapping:
            continue
        if any(b.name in mapped for b in bone.children_recursive):
            continue
        out[name] = joint
    return out


def _target_pass(t_order, t_rest, t_basis, desired_rot, root_bone, root_offset, glued):
    pose, basis, desired = {}, {}, {}
    for bone in t_order:
        name = bone.name
        if bone.parent is None:
            inherited = t_rest[name].copy()
        else:
            p = bone.parent.name
            inherited = pose[p] @ (t_rest[p].inverted_safe() @ t_rest[name])
        if name in desired_rot:
            m = desired_rot[name].to_4x4()
            m.translation = inherited.translation
        elif name in glued:
            m = glued[name].copy()
        elif name == root_bone:             # moved, not turned: its basis starts afresh
            m = inherited.copy()
        else:
            pose[name] = inherited @ t_basis[name]
            continue
        if name == root_bone:
            m.translation = m.translation + root_offset
        desired[name] = m
        basis[name] = inherited.inverted_safe() @ m
        pose[name] = m
    return pose, basis, desired


def _check_inputs(source_obj, target_obj):
    for role, obj in (("source", source_obj), ("target", target_obj)):
        if obj is None:
            raise RetargetError(f"no {role} armature given")
        if getattr(obj, "type", None) != "ARMATURE":
            raise RetargetError(f"the {role} '{getattr(obj, 'name', obj)}' is not an armature")
    if source_obj == target_obj:
        raise RetargetError("source and target are the same armature: pick the rig to pose")
    for role, obj in (("source", source_obj), ("target", target_obj)):
        if obj.mode == "EDIT":
            raise RetargetError(f"the {role} '{obj.name}' is in Edit Mode: leave it first")
    names = {b.name for b in source_obj.data.bones}
    missing = [j for j in ("pelvis", "left_hip", "right_hip", "spine3", "left_shoulder",
                           "right_shoulder") if j not in names]
    if missing:
        raise RetargetError(f"the source '{source_obj.name}' is not an SMPL-X armature "
                            "(bones named as the SMPL-X joints); it lacks " + ", ".join(missing))


def _failure_message(target_obj, bone_map, missing):
    lines = [f"Cannot retarget onto '{target_obj.name}': the bone map "
             f"({bone_map.label or bone_map.family}, {len(bone_map.mapping)} bones) has no "
             f"target bone for {len(missing)} of the {len(REQUIRED)} joints a retarget needs:"]
    for m in missing:
        lines.append("  - " + (describe(m) if " or " not in m else m))
    lines.append("Give each a bone in the map (the panel's bone-map list, or a bone-map JSON "
                 "file: {\"mapping\": {\"left_elbow\": \"MyForearm.L\", ...}}).")
    return "\n".join(lines)


def _rotation_path(pb):
    return {"QUATERNION": "rotation_quaternion",
            "AXIS_ANGLE": "rotation_axis_angle"}.get(pb.rotation_mode, "rotation_euler")


def _errors(target_obj, desired):
    """Degrees between the evaluated and the wanted rotation, per mapped bone."""
    out = {}
    for name, m in desired.items():
        got = target_obj.pose.bones[name].matrix
        q = (_rotation(got).transposed() @ m.to_3x3()).to_quaternion()
        out[name] = math.degrees(2 * math.atan2(Vector((q.x, q.y, q.z)).length, abs(q.w)))
    return out


def retarget_pose(source_obj, target_obj, bone_map=None, keyframe=False, frame=None,
                  verify=True, context=None) -> RetargetReport:
    """Pose ``target_obj`` like ``source_obj`` (an SMPL-X armature). See the module doc.

    bone_map: None (detect), a BoneMapResult, a {joint: bone} dict or a JSON path.
    keyframe: insert keys on the posed bones at ``frame`` (default: the current frame).
    verify: read the evaluated pose back once and correct bones driven through constraints.
    Raises RetargetError, leaving the target untouched, when it cannot run."""
    started = time.perf_counter()
    _check_inputs(source_obj, target_obj)
    try:
        bmap = _resolve_map(target_obj, bone_map)
    except ValueError as exc:
        raise RetargetError(str(exc)) from None
    tgt_names = {b.name for b in target_obj.data.bones}
    absent = {j: b for j, b in bmap.mapping.items() if b not in tgt_names}
    present = {j: b for j, b in bmap.mapping.items() if b in tgt_names}
    missing = missing_required(present)
    if missing:
        message = _failure_message(target_obj, bmap, missing)
        if absent:
            message += "\nBones the map names that the target lacks: " + ", ".join(
                f"{j} -> {b}" for j, b in absent.items())
        raise RetargetError(message)

    basis, desired, info = plan_pose(source_obj, target_obj, bmap)
    context = context or bpy.context
    scene = context.scene
    frame = scene.frame_current if frame is None else int(frame)
    pbones = target_obj.pose.bones
    snapshot = {pb.name: pb.matrix_basis.copy() for pb in pbones}
    switched = {}
    report = RetargetReport(family=bmap.family, mapped=dict(info["mapping"]),
                            skipped=[j for j in SMPLX_JOINT_NAMES if j not in info["mapping"]],
                            root_bone=info["root_bone"], leg_scale=info["leg_scale"],
                            root_motion=tuple(info["root_motion"]), notes=list(info["notes"]),
                            frame=frame)
    if info["followers"]:
        report.notes.append("helper bones kept on their joints: " + ", ".join(sorted(info["followers"])))
    if absent:
        report.notes.append("map names bones the target lacks (skipped): "
                            + ", ".join(f"{j} -> {b}" for j, b in absent.items()))
    try:
        for sw in bmap.switches:
            pb = pbones.get(sw.get("bone", ""))
            prop = sw.get("property", "")
            if pb is not None and prop in pb.keys():
                switched[(pb.name, prop)] = pb[prop]
                pb[prop] = sw.get("value", 1.0)
        if switched:
            report.notes.append("set " + ", ".join(f"{b}[\"{p}\"]" for b, p in switched)
                                + " to FK")
        for name, m in basis.items():
            pbones[name].matrix_basis = m
        evaluated = False
        if verify:
            depsgraph = context.evaluated_depsgraph_get()      # evaluates the new pose
            # a rig disabled in the viewport or in an excluded collection is not evaluated:
            # its pose matrices are stale, so there is nothing to check against
            evaluated = target_obj.evaluated_get(depsgraph) != target_obj
            if not evaluated:
                report.notes.append("the target is not evaluated (disabled in the viewport or "
                                    "in an excluded collection): result not checked")
        if evaluated:
            errors = _errors(target_obj, desired)
            joint_of = {b: j for j, b in info["mapping"].items()}
            joint_of.update(info["followers"])
            joint_of.setdefault(report.root_bone, "pelvis")
            for sweep in range(3):
                # later sweeps only redo bones still off: a control rig may drive a joint's
                # bone from a joint further down the SMPL-X tree (Rigify: hips above spine_fk)
                off = {n for n, e in errors.items() if e > REFINE_TOLERANCE_DEG}
                if not off:
                    break
                _refine(target_obj, {n: desired[n] for n in desired if sweep == 0 or n in off},
                        context, joint_of, placed={report.root_bone, *info["followers"]})
                report.refined = True
                errors = _errors(target_obj, desired)
                report.notes.append("some bones inherit differently or hang from constraint-"
                                    "driven parents: set again level by level")
            _place_pivot(target_obj, info, context)
            report.max_error_deg = max(errors.values(), default=0.0)
            stuck = sorted((n for n, e in errors.items() if e > 1.0), key=errors.get,
                           reverse=True)
            if stuck:
                report.notes.append(
                    f"{len(stuck)} bones do not take their pose because their own "
                    "constraints override it: " + ", ".join(
                        f"{n} ({', '.join(c.type for c in pbones[n].constraints if not c.mute) or 'driven'}, "
                        f"{errors[n]:.0f} deg off)" for n in stuck[:6])
                    + ". Mute those constraints or switch the rig to FK, then retarget again.")
        if keyframe:
            for name in basis:
                pb = pbones[name]
                pb.keyframe_insert(_rotation_path(pb), frame=frame, group=name)
                if name == report.root_bone or name in info["followers"]:
                    pb.keyframe_insert("location", frame=frame, group=name)
            report.keyframed = True
    except Exception:
        for name, m in snapshot.items():
            pbones[name].matrix_basis = m
        for (name, prop), value in switched.items():
            pbones[name][prop] = value
        raise
    report.seconds = time.perf_counter() - started
    return report


def _place_pivot(target_obj, info, context):
    """Move the root bone so that the evaluated pivot is where the plan wants it (a control
    rig's constraints can carry the hips elsewhere than plain parenting would)."""
    if info.get("pivot_target") is None or not info["root_bone"]:
        return
    pbones = target_obj.pose.bones
    miss = info["pivot_target"] - pbones[info["pivot"]].head
    if miss.length > 1e-5 and not pbones[info["root_bone"]].bone.use_connect:
        root = pbones[info["root_bone"]]
        m = root.matrix.copy()
        m.translation = m.translation + miss
        root.matrix = m
        context.view_layer.update()


def _joint_depth(joint):
    d = 0
    while PARENT_OF[joint] is not None:
        joint, d = PARENT_OF[joint], d + 1
    return d


def _refine(target_obj, desired, context, joint_of, placed=()):
    """Set mapped bones through PoseBone.matrix, one level at a time, so each sees its
    evaluated (constraint-driven) parents. Levels follow the SMPL-X tree (pelvis, spine1 and
    hips, ...), not the rig's hierarchy: control rigs route a hand's fingers through
    constraints, not through parents. Only the rotation is set: a bone's head stays where its
    evaluated parents put it, except for ``placed`` bones (root, helper bones)."""
    depth = {}
    for name in desired:
        depth.setdefault(_joint_depth(joint_of[name]), []).append(name)
    pbones = target_obj.pose.bones
    for d in sorted(depth):
        for name in depth[d]:
            m = desired[name]
            if name not in placed:
                m = m.copy()
                m.translation = pbones[name].matrix.translation
            pbones[name].matrix = m
        context.view_layer.update()
