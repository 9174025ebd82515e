#!/usr/bin/env python3
"""A keyed sequence as a picture: the drawings above, the rig rendered at each key below.

    .venv/bin/python -m sketch2pose_addon.batch tests/data/sequence/frame_0*.jpg --sequence \\
        --rig HERO.blend --rig-object Hero --out DIR
    PYTHONPATH=. .venv/bin/python tests/bench/render_sequence_picture.py DIR/sequence.blend \\
        --rig Hero --out sketch2pose_addon/examples/sequence.jpg

Opens the batch's ``sequence.blend``, gives each bone of the rig a capsule parented to it (a rig
of bones alone renders nothing; left side blue, right red, middle grey), and renders it with
Workbench from the Front view (orthographic, the viewer looking along +Y, one camera framing
every key) at each key frame of the stored sequence (``keys.sequence_of``). Each drawing is
read back from the path its result names.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402
import cv2  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Matrix, Vector  # noqa: E402

TILE = 260


def _side(name: str) -> str:
    n = name.lower().replace("mixamorig:", "")
    if n.startswith("left") or n.endswith(("_l", ".l")) or "left" in n:
        return "left"
    if n.startswith("right") or n.endswith(("_r", ".r")) or "right" in n:
        return "right"
    return "middle"


def _material(name, rgb):
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    mat.diffuse_color = (*rgb, 1.0)
    return mat


def dress(rig, radius=0.04):
    """A capsule on every bone (parented to it), so that the rig renders."""
    mats = {"left": _material("seq_left", (0.15, 0.35, 0.9)),
            "right": _material("seq_right", (0.85, 0.2, 0.15)),
            "middle": _material("seq_mid", (0.7, 0.7, 0.7))}
    coll = bpy.context.scene.collection
    for bone in rig.data.bones:
        length = bone.length
        if length < 1e-4 or "finger" in bone.name.lower() or "thumb" in bone.name.lower() \
                or any(f in bone.name.lower() for f in ("index", "middle", "ring", "pinky")):
            continue
        r = radius * (0.7 if "hand" in bone.name.lower() or "foot" in bone.name.lower() else 1.0)
        mesh = bpy.data.meshes.new(f"cap_{bone.name}")
        import bmesh
        bm = bmesh.new()
        bmesh.ops.create_cone(bm, cap_ends=True, segments=12, radius1=r, radius2=r * 0.8,
                              depth=length)
        bmesh.ops.translate(bm, verts=bm.verts, vec=(0.0, 0.0, length / 2))
        sph = bmesh.ops.create_uvsphere(bm, u_segments=12, v_segments=8, radius=r * 1.15)
        del sph
        bm.to_mesh(mesh)
        bm.free()
        mesh.materials.append(mats[_side(bone.name)])
        obj = bpy.data.objects.new(f"cap_{bone.name}", mesh)
        coll.objects.link(obj)
        obj.parent = rig
        obj.parent_type = "BONE"
        obj.parent_bone = bone.name
        # a bone child sits at the bone's tail, its Y along the bone: back to the head, and
        # the capsule's Z (its axis) onto the bone's Y
        obj.matrix_parent_inverse = Matrix.Identity(4)
        obj.matrix_basis = Matrix.Translation((0.0, -length, 0.0)) @ \
            Matrix.Rotation(-np.pi / 2, 4, "X")


def render(blend: Path, rig_name: str, out: Path, hide=("Sketch2Pose",)):
    from sketch2pose_addon import keys
    from sketch2pose_addon.core.result import result_from_text
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    sc = bpy.context.scene
    rig = bpy.data.objects[rig_name]
    arm = sc.sketch2pose.armature
    seq = keys.sequence_of(arm)
    frames = seq["frames"]
    images = [result_from_text(t).image_path for t in seq["results"]]
    for coll in bpy.data.collections:             # the SMPL-X armature, body and sketch
        if coll.name.startswith(hide):
            coll.hide_render = True
    dress(rig)
    # one camera for every key: the rig's extent over the keys, from the front
    pts = []
    for f in frames:
        sc.frame_set(f)
        bpy.context.view_layer.update()
        pts += [rig.matrix_world @ pb.head for pb in rig.pose.bones]
        pts += [rig.matrix_world @ pb.tail for pb in rig.pose.bones]
    P = np.array(pts)
    lo, hi = P.min(0), P.max(0)
    centre = (lo + hi) / 2
    cam_data = bpy.data.cameras.new("seq_cam")
    cam_data.type = "ORTHO"
    cam_data.ortho_scale = float(max(hi[0] - lo[0], hi[2] - lo[2]) * 1.15)
    cam = bpy.data.objects.new("seq_cam", cam_data)
    sc.collection.objects.link(cam)
    cam.location = Vector((centre[0], lo[1] - 5.0, centre[2]))
    cam.rotation_euler = (np.pi / 2, 0.0, 0.0)          # looking along +Y: the Front view
    sc.camera = cam
    sc.render.engine = "BLENDER_WORKBENCH"
    sc.display.shading.light = "STUDIO"
    sc.display.shading.color_type = "MATERIAL"
    sc.display.shading.show_shadows = False
    sc.render.resolution_x = sc.render.resolution_y = TILE
    sc.render.film_transparent = False
    sc.world = sc.world or bpy.data.worlds.new("seq_world")
    tiles_top, tiles_bottom = [], []
    tmp = Path(tempfile.mkdtemp(prefix="seq_pic_"))
    for k, (f, image) in enumerate(zip(frames, images)):
        sc.frame_set(f)
        sc.render.filepath = str(tmp / f"f{k:02d}.png")
        bpy.ops.render.render(write_still=True)
        rendered = cv2.imread(sc.render.filepath)
        cv2.putText(rendered, f"frame {f}", (8, TILE - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (255, 255, 255), 1, cv2.LINE_AA)
        tiles_bottom.append(rendered)
        drawing = cv2.imread(image)
        h, w = drawing.shape[:2]
        s = TILE / max(h, w)
        drawing = cv2.resize(drawing, (max(1, int(w * s)), max(1, int(h * s))),
                             interpolation=cv2.INTER_AREA)
        tile = np.full((TILE, TILE, 3), 255, np.uint8)
        y0, x0 = (TILE - drawing.shape[0]) // 2, (TILE - drawing.shape[1]) // 2
        tile[y0:y0 + drawing.shape[0], x0:x0 + drawing.shape[1]] = drawing
        tiles_top.append(tile)
    picture = np.vstack([np.hstack(tiles_top), np.hstack(tiles_bottom)])
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), picture, [cv2.IMWRITE_JPEG_QUALITY, 88])
    print(json.dumps({"out": str(out), "frames": frames}))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("blend", type=Path)
    ap.add_argument("--rig", required=True, help="the rig object's name")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    import sketch2pose_addon
    if not hasattr(bpy.types.Scene, "sketch2pose"):
        sketch2pose_addon.register()
    render(a.blend, a.rig, a.out)


if __name__ == "__main__":
    main()
