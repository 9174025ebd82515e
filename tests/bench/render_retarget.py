"""Draw the SMPL-X source and retargeted rigs side by side (OpenCV, orthographic views).

    PYTHONPATH=. .venv/bin/python tests/bench/render_retarget.py [--out /tmp/retarget_check]

One row per rig family: the posed source, the target at its rest pose, the retargeted target
(front views), and a side view with the retargeted target drawn over the source (scaled to the
same leg length). Left side blue, right side red, middle green.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import bpy  # noqa: E402
import cv2  # noqa: E402
import numpy as np  # noqa: E402

import retarget  # noqa: E402
from retarget_rigs import (HAND_WRITTEN_POSES, build_rig, build_smplx_source,  # noqa: E402
                           clear_scene, pose_smplx)

CASES = (("mixamo", dict(rest_pose="T", prefix="mixamorig:", unit_scale=0.01), "walk"),
         ("ue5", dict(rest_pose="A", scale=1.1), "twist_reach"),
         ("rigify_metarig", dict(rest_pose="A", scale=0.9), "squat"),
         ("mpfb_default", dict(rest_pose="A"), "arms_up"),
         ("ue4", dict(rest_pose="A", axes="imported", unit_scale=0.01, y_up=True), "lying"),
         ("rigify (real, DEF bones)", None, "walk"))
PANEL = 300


def segments(obj, rest=False, prefix=""):
    """(parent head, head, side) per bone in world space; side from the bone name.
    With ``prefix`` (a control rig's "DEF-") only those bones, each from its head to its tail."""
    bpy.context.view_layer.update()
    mw = obj.matrix_world
    out = []
    for pb in obj.pose.bones:
        if prefix:
            if not pb.name.startswith(prefix):
                continue
            if rest:
                h, t = mw @ pb.bone.head_local, mw @ pb.bone.tail_local
            else:
                h, t = mw @ pb.head, mw @ pb.tail
            out.append((np.array(h), np.array(t), _side(pb.name)))
            continue
        if pb.parent is None:
            continue
        # parent's head to this head: the skeleton, whatever way the bones' tails point
        if rest:
            h, t = mw @ pb.parent.bone.head_local, mw @ pb.bone.head_local
        else:
            h, t = mw @ pb.parent.head, mw @ pb.head
        out.append((np.array(h), np.array(t), _side(pb.name)))
    return out


def _side(name):
    n = name.lower()
    if n.startswith("left") or n.endswith((".l", "_l")) or "left" in n or "_l_" in n:
        return "left"
    if n.startswith("right") or n.endswith((".r", "_r")) or "right" in n or "_r_" in n:
        return "right"
    return "mid"


def load_real_rigify():
    blend = ROOT / "tests" / "data" / "rigify_generated_rig.blend"
    with bpy.data.libraries.load(str(blend), link=False) as (data_from, data_to):
        data_to.objects = ["rig"]
    rig = data_to.objects[0]
    bpy.context.scene.collection.objects.link(rig)
    return rig


COLOURS = {"left": (200, 90, 30), "right": (40, 40, 220), "mid": (40, 160, 40)}


def draw(img, segs, view, centre, scale, colour=None, thickness=2):
    def px(p):
        if view == "front":
            x, y = p[0] - centre[0], p[2] - centre[2]
        else:                                   # side: forward (-Y) to the right
            x, y = -(p[1] - centre[1]), p[2] - centre[2]
        return int(PANEL / 2 + x * scale), int(PANEL * 0.55 - y * scale)
    for h, t, side in segs:
        c = colour or COLOURS[side]
        cv2.line(img, px(h), px(t), c, thickness, cv2.LINE_AA)
        cv2.circle(img, px(h), 2, c, -1, cv2.LINE_AA)


def centre_and_scale(segs):
    pts = np.array([p for h, t, _ in segs for p in (h, t)])
    centre = (pts.max(0) + pts.min(0)) / 2
    extent = max(pts.max(0)[2] - pts.min(0)[2], pts.max(0)[0] - pts.min(0)[0], 1e-6)
    return centre, 0.8 * PANEL / extent


def hips_and_scale(tgt, mapping, src, src_centre, src_scale):
    """Centre and scale that put the target's hips on the source's, at its leg length."""
    def heads(obj, names):
        return [np.array(obj.matrix_world @ obj.pose.bones[n].head) for n in names]
    s_hip, s_knee, s_ankle = (np.mean(heads(src, [f"left_{j}", f"right_{j}"]), 0)
                              for j in ("hip", "knee", "ankle"))
    t_hip, t_knee, t_ankle = (np.mean(heads(tgt, [mapping[f"left_{j}"], mapping[f"right_{j}"]]), 0)
                              for j in ("hip", "knee", "ankle"))
    s_leg = np.linalg.norm(s_knee - s_hip) + np.linalg.norm(s_ankle - s_knee)
    t_leg = np.linalg.norm(t_knee - t_hip) + np.linalg.norm(t_ankle - t_knee)
    scale = src_scale * s_leg / t_leg
    return t_hip - (s_hip - src_centre) * (src_scale / scale), scale


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default="/tmp/retarget_check")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    clear_scene()
    src = build_smplx_source()
    rows = []
    for family, kw, pose_name in CASES:
        prefix = "DEF-" if kw is None else ""
        tgt = load_real_rigify() if kw is None else build_rig(family, name=f"{family}_render", **kw)
        rest_segs = segments(tgt, rest=True, prefix=prefix)
        pose_smplx(src, *HAND_WRITTEN_POSES[pose_name])
        bone_map = retarget.detect_bone_map(tgt)
        report = retarget.retarget_pose(src, tgt, bone_map)
        s_segs, t_segs = segments(src), segments(tgt, prefix=prefix)
        panels = []
        for segs, view in ((s_segs, "front"), (rest_segs, "front"), (t_segs, "front")):
            img = np.full((PANEL, PANEL, 3), 255, np.uint8)
            c, k = centre_and_scale(segs)
            draw(img, segs, view, c, k)
            panels.append(img)
        side = np.full((PANEL, PANEL, 3), 255, np.uint8)
        c, k = centre_and_scale(s_segs)
        draw(side, s_segs, "side", c, k, colour=(170, 170, 170), thickness=5)
        # the target over the source: hips on hips, scaled to the same leg length
        legs = bone_map.mapping if not prefix else {
            f"{side}_{j}": f"DEF-{n}.{side[0].upper()}" for side in ("left", "right")
            for j, n in (("hip", "thigh"), ("knee", "shin"), ("ankle", "foot"))}
        c2, k2 = hips_and_scale(tgt, legs, src, c, k)
        draw(side, t_segs, "side", c2, k2, thickness=2)
        panels.append(side)
        for img, title in zip(panels, ("SMPL-X source: " + pose_name, f"{family} rest",
                                       f"{family} retargeted", "side: target over source")):
            cv2.putText(img, title, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                        cv2.LINE_AA)
        cv2.putText(panels[2], f"{len(report.mapped)} bones, {report.seconds * 1000:.1f} ms",
                    (6, PANEL - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        row = np.hstack(panels)
        cv2.imwrite(str(out / f"retarget_{family.split()[0]}.png"), row)
        rows.append(row)
    sheet = np.vstack(rows)
    cv2.imwrite(str(out / "retarget_families.png"), sheet)
    print(f"wrote {out / 'retarget_families.png'}")


if __name__ == "__main__":
    main()
