"""Pose many sketches without the UI: one .blend, result JSON/npz and a preview PNG per image.

    blender -b --python-exit-code 1 --python sketch2pose_addon/batch.py -- \\
        IMAGE [IMAGE ...] --out DIR [--rig FILE.blend --rig-object NAME] [options]
    python -m sketch2pose_addon.batch IMAGE [IMAGE ...] --out DIR [...]    # the bpy module

Per image ``<stem>``: ``DIR/<stem>.blend`` (SMPL-X armature, skinned body, the sketch packed as
the reference image, and the retargeted rig when ``--rig`` is given), ``DIR/<stem>.json`` and
``DIR/<stem>.npz`` (interfaces.md) and ``DIR/<stem>_preview.png`` (the sketch with its 2D
joints, the pose over the sketch, and the pose from the side). A bad image is reported on
stderr and the others go on; the exit code is 0 when every image was posed, 1 otherwise,
2 for bad usage.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import traceback
from pathlib import Path

if __package__ in (None, ""):            # run as a script by ``blender --python``
    _root = Path(__file__).resolve().parent.parent
    sys.path.insert(0, str(_root))
    import sketch2pose_addon
    sketch2pose_addon._add_checkout_venv()
    __package__ = "sketch2pose_addon"     # noqa: A001  (relative imports below)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from . import operators, scene  # noqa: E402
from .core.errors import InputError  # noqa: E402
from .core.joint_names import KEYPOINT_INDEX, SKETCH_BONES  # noqa: E402

PREVIEW_HEIGHT = 480


def parse_args(argv):
    ap = argparse.ArgumentParser(
        prog="sketch2pose batch",
        description="Pose SMPL-X (and optionally your rig) from sketches, one .blend per image.")
    ap.add_argument("images", nargs="+", help="sketch images (PNG, JPEG, ...)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--keypoints", metavar="FILE.json", action="append",
                    help="fit to these joints instead of detecting them: once for all "
                         "images, or once per image in order")
    ap.add_argument("--rig", metavar="FILE.blend", help="a .blend holding your rigged character")
    ap.add_argument("--rig-object", metavar="NAME", help="the armature object in --rig")
    ap.add_argument("--mode", choices=("sketch2pose", "reprojection"), default="sketch2pose")
    ap.add_argument("--quality", choices=("fast", "paper"), default="fast")
    ap.add_argument("--lambda-f", type=float, default=10.0)
    ap.add_argument("--no-contacts", action="store_true")
    ap.add_argument("--body", metavar="SMPLX_NEUTRAL.npz", help="a user's SMPL-X model file")
    ap.add_argument("--no-preview", action="store_true")
    args = ap.parse_args(argv)
    if bool(args.rig) != bool(args.rig_object):
        ap.error("--rig and --rig-object go together")
    if args.keypoints and len(args.keypoints) not in (1, len(args.images)):
        ap.error(f"give --keypoints once, or once per image ({len(args.images)} images, "
                 f"{len(args.keypoints)} joints files)")
    return args


def _ensure_registered():
    if not hasattr(bpy.types.Scene, "sketch2pose"):
        import importlib
        importlib.import_module(__package__).register()


def _load_rig(path, name):
    """Append the rig object (and the meshes parented to it) from a .blend into the scene."""
    path = os.path.abspath(path)
    if not os.path.isfile(path):
        raise InputError(f"{path}: no such rig file")
    try:
        with bpy.data.libraries.load(path, link=False) as (src, dst):
            if name not in src.objects:
                raise InputError(f"{path}: has no object {name!r} "
                                 f"(objects: {', '.join(sorted(src.objects)[:8])})")
            dst.objects = list(src.objects)
    except OSError as e:
        raise InputError(f"{path}: cannot read the rig file ({str(e).split(': ')[-1]}; "
                         f"saved by a newer Blender than {bpy.app.version_string}?)") from None
    rig = None
    coll = bpy.context.scene.collection
    for obj in dst.objects:
        if obj is None:
            continue
        if obj.name.split(".")[0] == name or obj.name == name:
            rig = rig or obj
    if rig is None or rig.type != "ARMATURE":
        raise InputError(f"{path}: {name!r} is not an armature")
    keep = [o for o in dst.objects if o is not None and (o is rig or o.parent is rig or any(
        m.type == "ARMATURE" and m.object is rig for m in getattr(o, "modifiers", [])))]
    for obj in dst.objects:
        if obj is not None and obj not in keep:
            bpy.data.objects.remove(obj)
    for obj in keep:
        coll.objects.link(obj)
    return rig


def _retarget(source, target):
    """Pose ``target`` from the SMPL-X armature with the retarget package (detected map)."""
    try:
        from . import retarget as rt           # bundled inside the extension
    except ImportError:
        import retarget as rt                  # a checkout: the repo's retarget/
    try:
        report = rt.retarget_pose(source, target)
    except rt.RetargetError as e:
        raise InputError(f"retarget onto {target.name!r}: {e}") from None
    print(f"  {report.summary()}", flush=True)
    return report


# ---------------------------------------------------------------------------------- preview
def _render(sc, cam_obj, path, res_x, res_y, transparent):
    sc.camera = cam_obj
    r = sc.render
    r.engine = "BLENDER_WORKBENCH"
    r.resolution_x, r.resolution_y, r.resolution_percentage = int(res_x), int(res_y), 100
    r.film_transparent = transparent
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "RGBA"
    r.filepath = str(path)
    sc.display.shading.light = "STUDIO"
    sc.display.shading.color_type = "SINGLE"
    sc.display.shading.single_color = (0.8, 0.72, 0.62)
    bpy.ops.render.render(write_still=True)


def write_preview(context, result, path):
    """Sketch + 2D joints | pose over the sketch (front, the sketch's camera) | side view."""
    import cv2
    settings = context.scene.sketch2pose
    sc = context.scene
    hidden = [o for o in (settings.joints_2d, settings.reference) if o is not None]
    for o in hidden:
        o.hide_render = True
    s, bx, by = scene.image_similarity(result)
    w, h = result.image_size
    k = PREVIEW_HEIGHT / h
    pw, ph = max(int(round(w * k)), 8), PREVIEW_HEIGHT
    cam_data = bpy.data.cameras.new("Sketch2Pose Preview")
    cam_data.type = "ORTHO"
    cam = bpy.data.objects.new("Sketch2Pose Preview", cam_data)
    sc.collection.objects.link(cam)
    tmp = Path(path).with_suffix("")
    try:
        # front: the sketch's own frame, so the render lies on the sketch pixel for pixel
        cam_data.ortho_scale = s * max(w, h)
        centre = np.array([s * w / 2 + bx, -s * h / 2 + by, 10.0])
        cam.location = scene.to_blender(centre)
        cam.rotation_euler = (np.pi / 2, 0, 0)
        cam_data.clip_end = 100
        _render(sc, cam, f"{tmp}_front.png", pw, ph, True)
        # side: from the character's left (Blender Right view, looking along -X)
        j = scene.to_blender(result.joints_3d)
        lo, hi = j.min(0) - 0.15, j.max(0) + 0.15
        cam_data.ortho_scale = float(max(hi[1] - lo[1], hi[2] - lo[2]) * 1.1)
        cam.location = (hi[0] + 10.0, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2)
        cam.rotation_euler = (np.pi / 2, 0, np.pi / 2)
        _render(sc, cam, f"{tmp}_side.png", ph, ph, True)
        sketch = cv2.imread(str(result.image_path), cv2.IMREAD_COLOR)
        if sketch is None:
            sketch = np.full((h, w, 3), 255, np.uint8)
        sketch = cv2.resize(sketch, (pw, ph), interpolation=cv2.INTER_AREA)
        joints = sketch.copy()
        kp = np.asarray(result.keypoints, float)
        for a, b in SKETCH_BONES:
            pa, pb = kp[KEYPOINT_INDEX[a]], kp[KEYPOINT_INDEX[b]]
            if pa[2] > 0 and pb[2] > 0:
                cv2.line(joints, tuple(int(v) for v in pa[:2] * k),
                         tuple(int(v) for v in pb[:2] * k), (0, 90, 255), 2, cv2.LINE_AA)
        # the ortho scale spans the larger side: the render covers exactly the sketch
        front = cv2.resize(cv2.imread(f"{tmp}_front.png", cv2.IMREAD_UNCHANGED), (pw, ph))
        alpha = front[:, :, 3:4].astype(np.float32) / 255 * 0.8
        over = (front[:, :, :3] * alpha + sketch * (1 - alpha)).astype(np.uint8)
        side = cv2.imread(f"{tmp}_side.png", cv2.IMREAD_UNCHANGED)
        a = side[:, :, 3:4].astype(np.float32) / 255
        side = (side[:, :, :3] * a + 255 * (1 - a)).astype(np.uint8)
        cv2.imwrite(str(path), np.concatenate([joints, over, side], axis=1))
    finally:
        bpy.data.objects.remove(cam)
        bpy.data.cameras.remove(cam_data)
        for o in hidden:
            o.hide_render = False
        for suffix in ("_front.png", "_side.png"):
            Path(f"{tmp}{suffix}").unlink(missing_ok=True)


# ---------------------------------------------------------------------------------- main
def pose_one(image, keypoints, args, out_dir: Path) -> Path:
    """Pose one sketch into a fresh scene and write its files; raises InputError."""
    bpy.ops.wm.read_homefile(use_empty=True)
    context = bpy.context
    settings = context.scene.sketch2pose
    settings.image_source = "FILE"
    settings.image_path = os.path.abspath(image)
    settings.keypoints_path = os.path.abspath(keypoints) if keypoints else ""
    settings.mode = args.mode.upper()
    settings.quality = args.quality.upper()
    settings.lambda_f = args.lambda_f
    settings.use_contacts = not args.no_contacts
    rig = _load_rig(args.rig, args.rig_object) if args.rig else None
    if args.body:
        os.environ["SKETCH2POSE_BODY"] = os.path.abspath(args.body)
    request = operators.make_request(context)
    job = operators.PoseJob(request, context.scene.name)
    if not job.run_blocking():
        raise InputError(job.message)
    stem = Path(image).stem
    result = operators.current_result(context)
    result.image_path = str(Path(image).resolve())
    result.timings_s = job.result.timings_s
    result.extras = job.result.extras
    result.contacts = job.result.contacts
    result.write(out_dir, stem)
    if rig is not None:
        _retarget(settings.armature, rig)
    if not args.no_preview:
        write_preview(context, result, out_dir / f"{stem}_preview.png")
    ref = settings.reference
    if ref is not None and ref.data is not None and not ref.data.packed_file:
        ref.data.pack()
    blend = out_dir / f"{stem}.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    return blend


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    try:
        args = parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    _ensure_registered()
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    failed = []
    for i, image in enumerate(args.images):
        t0 = time.perf_counter()
        kp = None
        if args.keypoints:
            kp = args.keypoints[0] if len(args.keypoints) == 1 else args.keypoints[i]
        try:
            blend = pose_one(image, kp, args, out_dir)
            print(f"{image}: {blend} ({time.perf_counter() - t0:.1f} s)", flush=True)
        except InputError as e:
            failed.append(image)
            print(f"{image}: FAILED: {e}", file=sys.stderr, flush=True)
        except Exception as e:         # keep going with the other images
            failed.append(image)
            traceback.print_exc()
            print(f"{image}: FAILED: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
    n = len(args.images)
    print(f"{n - len(failed)} of {n} sketches posed" + (
        f"; failed: {', '.join(failed)}" if failed else ""), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.exit(code)
