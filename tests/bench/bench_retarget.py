"""Retargeting speed and exactness on a 100-bone rig: direct pose-bone maths vs constraints+bake.

    PYTHONPATH=. .venv/bin/python tests/bench/bench_retarget.py [--repeats 30]

Rig: UE5-style mannequin, A rest pose, fingers, twist and metacarpal bones, padded with face
leaves under the head to exactly 100 bones; source: the SMPL-X armature (55 bones) in held-out
poses. Methods:
  direct          retarget.retarget_pose(..., verify=False): FK on matrices, write matrix_basis
  direct+verify   the default: also one depsgraph update to read the evaluated pose back
  constraints     Blender's machinery: an empty per mapped bone parented to its source bone
                  (holding the rest-pose compensation), a Copy Rotation (world) on each target
                  bone, then bake the visual pose (pose.visual_transform_apply) and remove the
                  constraints and empties. Root translation set directly.
Error: largest angle between a mapped target bone's world direction and the source's.
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import bpy  # noqa: E402
from mathutils import Matrix, Vector  # noqa: E402

import retarget  # noqa: E402
from retarget.bone_table import CHAIN_CHILDREN  # noqa: E402
from retarget.transfer import plan_pose  # noqa: E402
from retarget_rigs import (HAND_WRITTEN_POSES, build_rig, build_smplx_source,  # noqa: E402
                           clear_scene, pose_smplx, random_pose)


def pad_to(obj, count):
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    head = obj.data.edit_bones["head"]
    i = 0
    while len(obj.data.edit_bones) < count:
        eb = obj.data.edit_bones.new(f"face_{i:02d}")
        eb.head = head.head + Vector((0.01 * (i % 5 - 2), -0.08, 0.05 + 0.01 * (i // 5)))
        eb.tail = eb.head + Vector((0, -0.02, 0))
        eb.parent = head
        i += 1
    bpy.ops.object.mode_set(mode="OBJECT")


def add_skinned_mesh(rig, rings=128):
    """A UV sphere (~32k vertices) deformed by the rig, every vertex on one of its bones."""
    mesh = bpy.data.meshes.new("skin")
    import bmesh
    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=2 * rings, v_segments=rings, radius=0.5)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new("skin", mesh)
    bpy.context.scene.collection.objects.link(obj)
    names = [b.name for b in rig.data.bones]
    groups = [obj.vertex_groups.new(name=n) for n in names]
    for i in range(len(mesh.vertices)):
        groups[i % len(groups)].add([i], 1.0, "REPLACE")
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = rig
    return obj


def max_direction_error(src, tgt, mapping):
    bpy.context.view_layer.update()
    sh = {pb.name: src.matrix_world @ pb.head for pb in src.pose.bones}
    th = {pb.name: tgt.matrix_world @ pb.head for pb in tgt.pose.bones}
    worst = 0.0
    for j, b in mapping.items():
        for c in CHAIN_CHILDREN[j]:
            if c in mapping:
                ds, dt = sh[c] - sh[j], th[mapping[c]] - th[b]
                if ds.length > 1e-3 and dt.length > 1e-3:
                    # atan2 keeps resolution near zero, where acos of a dot product has none
                    worst = max(worst, math.degrees(math.atan2(ds.cross(dt).length, ds.dot(dt))))
                    break
    return worst


def retarget_with_constraints(src, tgt, bone_map):
    """The same retarget through Copy Rotation constraints and a visual-transform bake."""
    basis, desired, info = plan_pose(src, tgt, bone_map)     # only for the root translation
    mapping = info["mapping"]
    tw = tgt.matrix_world
    empties = []
    for j, bone in mapping.items():
        # rest-pose compensated orientation at the source's rest, carried by the source bone
        empty = bpy.data.objects.new(f"rt_{j}", None)
        bpy.context.scene.collection.objects.link(empty)
        empty.parent = src
        empty.parent_type = "BONE"
        empty.parent_bone = j
        empties.append(empty)
    bpy.context.view_layer.update()
    # place each empty so that, with the source at its current pose, it has the desired
    # world rotation: the constraint then follows the source live, as a constraint rig does
    for empty, (j, bone) in zip(empties, mapping.items()):
        empty.matrix_world = tw @ desired[bone]
        con = tgt.pose.bones[bone].constraints.new("COPY_ROTATION")
        con.name = "retarget"
        con.target = empty
    root = info["root_bone"]
    bpy.context.view_layer.update()
    bpy.context.view_layer.objects.active = tgt
    bpy.ops.object.mode_set(mode="POSE")
    for pb in tgt.pose.bones:
        pb.select = pb.name in mapping.values() if hasattr(pb, "select") else None
        if not hasattr(pb, "select"):
            pb.bone.select = pb.name in mapping.values()
    bpy.ops.pose.visual_transform_apply()
    for bone in mapping.values():
        pb = tgt.pose.bones[bone]
        pb.constraints.remove(pb.constraints["retarget"])
    if root:
        tgt.pose.bones[root].location = basis[root].translation
    bpy.ops.object.mode_set(mode="OBJECT")
    for empty in empties:
        bpy.data.objects.remove(empty, do_unlink=True)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    clear_scene()
    src = build_smplx_source()
    tgt = build_rig("ue5", rest_pose="A", fingers=True, name="UE5_100")
    pad_to(tgt, 100)
    assert len(tgt.data.bones) == 100
    bone_map = retarget.detect_bone_map(tgt)
    import random
    rng = random.Random(0)
    poses = list(HAND_WRITTEN_POSES.values()) + [random_pose(rng) for _ in range(5)]
    rows = []
    for method in ("direct", "direct+verify", "constraints+bake"):
        times, errors = [], []
        for r in range(args.repeats):
            rotations, transl = poses[r % len(poses)]
            pose_smplx(src, rotations, transl)
            for pb in tgt.pose.bones:          # start from rest so nothing stale is measured
                pb.matrix_basis = Matrix.Identity(4)
            bpy.context.view_layer.update()
            t0 = time.perf_counter()
            if method == "constraints+bake":
                retarget_with_constraints(src, tgt, bone_map)
            else:
                retarget.retarget_pose(src, tgt, bone_map, verify=(method == "direct+verify"))
            times.append((time.perf_counter() - t0) * 1000)
            errors.append(max_direction_error(src, tgt, bone_map.mapping))
        rows.append((method, statistics.median(times), max(times), max(errors)))
    for method in ("detect+direct+verify", "direct+verify, skinned mesh"):
        if method.endswith("mesh"):
            skin = add_skinned_mesh(tgt)
        times, errors = [], []
        for r in range(args.repeats):
            rotations, transl = poses[r % len(poses)]
            pose_smplx(src, rotations, transl)
            for pb in tgt.pose.bones:
                pb.matrix_basis = Matrix.Identity(4)
            bpy.context.view_layer.update()
            t0 = time.perf_counter()
            retarget.retarget_pose(src, tgt, None if method.startswith("detect") else bone_map)
            times.append((time.perf_counter() - t0) * 1000)
            errors.append(max_direction_error(src, tgt, bone_map.mapping))
        rows.append((method, statistics.median(times), max(times), max(errors)))
    print(f"skinned mesh: {len(skin.data.vertices)} vertices")
    # a real control rig: Blender's Rigify output (tests/data), driven through its FK controls
    blend = ROOT / "tests" / "data" / "rigify_generated_rig.blend"
    with bpy.data.libraries.load(str(blend), link=False) as (data_from, data_to):
        data_to.objects = ["rig"]
    rig = data_to.objects[0]
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.update()
    rig_map = retarget.detect_bone_map(rig)
    deform = {j: "DEF-" + b for j, b in retarget.detect_bone_map(rig).mapping.items()}
    deform = {j: b for j, b in deform.items() if b in rig.data.bones}
    for j, b in (("pelvis", "DEF-spine"), ("spine1", "DEF-spine.001"), ("spine2", "DEF-spine.002"),
                 ("spine3", "DEF-spine.003"), ("neck", "DEF-spine.004"), ("head", "DEF-spine.006")):
        deform[j] = b
    times, errors = [], []
    for r in range(max(3, args.repeats // 6)):
        rotations, transl = poses[r % len(poses)]
        pose_smplx(src, rotations, transl)
        bpy.context.view_layer.update()
        t0 = time.perf_counter()
        retarget.retarget_pose(src, rig, rig_map)
        times.append((time.perf_counter() - t0) * 1000)
        errors.append(max_direction_error(src, rig, deform))
    rows.append((f"Rigify rig ({len(rig.data.bones)} bones), DEF", statistics.median(times),
                 max(times), max(errors)))
    detect_t = []
    for _ in range(10):
        t0 = time.perf_counter()
        retarget.detect_bone_map(tgt)
        detect_t.append((time.perf_counter() - t0) * 1000)
    print(f"rig: {len(tgt.data.bones)} bones, {len(bone_map.mapping)} mapped "
          f"({bone_map.family}); source 55 bones; {args.repeats} poses per method")
    print(f"{'method':30s} {'median ms':>10s} {'max ms':>8s} {'max error deg':>14s}")
    for method, med, worst, err in rows:
        print(f"{method:30s} {med:10.2f} {worst:8.2f} {err:14.2e}")
    print(f"detect_bone_map: median {statistics.median(detect_t):.2f} ms")
    print("command: PYTHONPATH=. .venv/bin/python tests/bench/bench_retarget.py")


if __name__ == "__main__":
    main()
