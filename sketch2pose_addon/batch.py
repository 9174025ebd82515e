"""Pose many sketches without the UI: one .blend, result JSON/npz and a preview PNG per image.

    blender -b --python-exit-code 1 --python sketch2pose_addon/batch.py -- \\
        IMAGE [IMAGE ...] --out DIR [--rig FILE.blend --rig-object NAME] [options]
    python -m sketch2pose_addon.batch IMAGE [IMAGE ...] --out DIR [...]    # the bpy module

Per image ``<stem>``: ``DIR/<stem>.blend`` (SMPL-X armature, skinned body, the sketch packed as
the reference image, and the retargeted rig when ``--rig`` is given), ``DIR/<stem>.json`` and
``DIR/<stem>.npz`` (interfaces.md) and ``DIR/<stem>_preview.png`` (the command line's
``--preview`` picture). With ``--figures all`` the .blend holds one armature per figure of the
sheet, placed where it stands, and each figure k writes ``DIR/<stem>_<k>.json`` / ``.npz`` /
``_preview.png`` (one figure found: the plain names) plus ``DIR/<stem>_figures.png``. The fit
options and the output names (``_`` appended to a stem taken by an earlier image) are the
command line's. A bad image is reported on stderr and the others
go on; the exit code is 0 when every image was posed, 1 otherwise, 2 for bad usage.

``--sequence [--frame-start 1] [--frame-step 4]``: the images, in the order given, are one
sequence: ``DIR/sequence.blend`` holds one action on the rig (or on the SMPL-X armature
without ``--rig``) with image i keyed at ``frame_start + i * frame_step``, each image read
with its neighbours' help where its own reading is unsure (``core.sequence``;
``--no-neighbours``: as each image alone), plus ``DIR/sequence.bvh`` and ``DIR/sequence.fbx``
(Blender's own exporters) and each image's ``<stem>.json`` / ``.npz``. One image that cannot be
posed fails the sequence (exit code 1, named on stderr).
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
import torch  # noqa: E402

from . import calls, cli, export_operators, pose_operators  # noqa: E402
from . import properties, retarget_link  # noqa: E402
from .core.errors import InputError  # noqa: E402


def parse_args(argv):
    ap = argparse.ArgumentParser(
        prog="sketch2pose batch",
        description="Pose SMPL-X (and optionally your rig) from sketches, one .blend per image.")
    cli.add_fit_arguments(ap)                # the command line's options, the same meaning
    ap.add_argument("--rig", metavar="FILE.blend", help="a .blend holding your rigged character")
    ap.add_argument("--rig-object", metavar="NAME", help="the armature object in --rig")
    ap.add_argument("--body", metavar="SMPLX_NEUTRAL.npz", help="a user's SMPL-X model file")
    ap.add_argument("--no-preview", action="store_true")
    ap.add_argument("--sequence", action="store_true",
                    help="the images are a sequence, in the order given: one DIR/sequence.blend "
                         "with one key per image (on the rig, or on the SMPL-X armature), and "
                         "DIR/sequence.bvh / .fbx")
    ap.add_argument("--frame-start", type=int, default=1, metavar="F",
                    help="--sequence: the first image's frame (default 1)")
    ap.add_argument("--frame-step", type=int, default=4, metavar="N",
                    help="--sequence: frames from one image's key to the next (default 4)")
    ap.add_argument("--no-neighbours", action="store_true",
                    help="--sequence: every image keeps its own reading (by default an unsure "
                         "facing or depth is read as its neighbours' poses suggest)")
    args = ap.parse_args(argv)
    cli.check_fit_arguments(ap, args)
    if bool(args.rig) != bool(args.rig_object):
        ap.error("--rig and --rig-object go together")
    if args.frame_step < 1:
        ap.error("--frame-step must be at least 1")
    if args.figures == "all" and args.rig:
        ap.error("--figures all gives each figure its own SMPL-X armature; --rig retargets "
                 "one figure onto one rig: leave one of them out")
    if args.figures == "all" and getattr(args, "sequence", False):
        ap.error("--sequence keys one figure per drawing; --figures all poses every figure "
                 "of a sheet: leave one of them out")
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
    rt = retarget_link.package()
    if rt is None:
        raise InputError("the retarget package is not installed beside the add-on")
    try:
        report = rt.retarget_pose(source, target)
    except rt.RetargetError as e:
        raise InputError(f"retarget onto {target.name!r}: {e}") from None
    print(f"  {report.summary()}", flush=True)
    return report


# ---------------------------------------------------------------------------------- main
def pose_one(image, keypoints, args, out_dir: Path, stem: str) -> Path:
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
    settings.close_unsure_contacts = args.all_contacts
    settings.figures = args.figures.upper()
    rig = _load_rig(args.rig, args.rig_object) if args.rig else None
    if args.body:
        os.environ["SKETCH2POSE_BODY"] = os.path.abspath(args.body)
    request = pose_operators.make_request(context)        # the panel's reading of the inputs
    request.options = cli.fit_options(args, body_path=request.body_path)   # the CLI's fit
    request.options = cli.with_file_choices(request.options, keypoints, args)
    torch.set_num_threads(args.threads)
    job = pose_operators.PoseJob(request, context.scene.name)
    if not job.run_blocking():
        raise InputError(job.message)
    result = properties.current_result(context)
    result.image_path = str(Path(image).resolve())
    result.timings_s = job.result.timings_s
    result.extras = job.result.extras
    result.contacts = job.result.contacts
    results = [result] + [r for r, _ in getattr(job, "others", None) or ()]
    for line in getattr(job, "skipped", None) or ():
        print(f"{image}: {line}", file=sys.stderr, flush=True)
    names = cli.figure_stems(stem, len(results)) if args.figures == "all" else [stem]
    for r, name in zip(results, names):
        r.image_path = str(Path(image).resolve())
        try:
            r.write(out_dir, name)
        except OSError as e:
            raise InputError(f"cannot write {out_dir / name}.json ({e.strerror or e})") from None
    if rig is not None:
        _retarget(settings.armature, rig)
    if not args.no_preview:
        from .core.image_io import load_image
        from .core.pipeline import get_body
        from .core.preview import write_preview
        picture = load_image(image)
        for r, name in zip(results, names):
            write_preview(r, out_dir / f"{name}_preview.png", image=picture,
                          body=get_body(request.options.body_path))
        if args.figures == "all":
            from .core import figures
            figures.write_sheet_picture(out_dir / f"{stem}_figures.png", picture,
                                        figures.SheetResult(results, [], [], picture.shape[1::-1]))
    ref = settings.reference
    if ref is not None and ref.data is not None and not ref.data.packed_file:
        ref.data.pack()
    blend = out_dir / f"{stem}.blend"
    try:
        bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    except RuntimeError as e:
        raise InputError(f"cannot write {blend} ({_one_line(e)})") from None
    return blend


def pose_sequence(args, out_dir: Path) -> Path:
    """The images as one sequence: each fitted as ``pose_one`` fits it, the unsure readings
    settled by the neighbours (``core.sequence``), one key per image on the rig (or the SMPL-X
    armature) at ``frame_start + i * frame_step``; writes DIR/sequence.blend, .bvh and .fbx
    and each image's result (``<stem>.json`` / ``.npz``, the reading keyed). Raises
    InputError naming the image that could not be posed."""
    from . import keys
    from .core import sequence
    from .core.errors import Cancelled
    bpy.ops.wm.read_homefile(use_empty=True)
    context = bpy.context
    settings = context.scene.sketch2pose
    settings.image_source = "FILE"
    settings.image_path = os.path.abspath(args.images[0])
    rig = _load_rig(args.rig, args.rig_object) if args.rig else None
    if args.body:
        os.environ["SKETCH2POSE_BODY"] = os.path.abspath(args.body)
    request = pose_operators.make_request(context)   # the panel's reading (the body file)
    options = cli.fit_options(args, body_path=request.body_path)
    torch.set_num_threads(args.threads)
    n = len(args.images)
    results = []
    for i, image in enumerate(args.images):
        t0 = time.perf_counter()
        kp_file = cli.joints_file_of(args, i)
        try:
            results.append(cli.fit_one(image, kp_file, cli.with_file_choices(
                options, kp_file, args), args))
        except InputError as e:
            raise InputError(f"{image} (image {i + 1} of {n}): {_one_line(e)}") from None
        print(f"{image}: fitted ({time.perf_counter() - t0:.1f} s)", flush=True)
    t0 = time.perf_counter()
    try:
        results = sequence.settle(results, options, neighbours=not args.no_neighbours)
    except Cancelled:
        raise InputError("cancelled") from None
    changed = [f"{Path(args.images[i]).name}: {r.extras['sequence']['reading']}"
               for i, r in enumerate(results) if r.extras["sequence"]["reading"] != "own"]
    print(f"neighbours: {len(changed)} of {n} readings changed"
          + (f" ({', '.join(changed)})" if changed else "")
          + f" ({time.perf_counter() - t0:.1f} s)", flush=True)
    for result, stem in zip(results, cli.output_stems(args.images)):
        result.image_path = str(Path(result.image_path).resolve())
        try:
            result.write(out_dir, stem)
        except OSError as e:
            raise InputError(f"cannot write {out_dir / stem}.json ({e.strerror or e})") from None
    frames = sequence.key_frames(n, args.frame_start, args.frame_step)
    rest = calls.rest_body(request.body_path, results[0].smplx.get("betas"))
    for _ in keys.key_sequence_steps(context, settings, results, frames, rest, rig):
        pass
    if rig is not None:
        print(f"  keyed {n} poses on {rig.name!r} at frames {frames[0]}-{frames[-1]}",
              flush=True)
    ref = settings.reference
    if ref is not None and ref.data is not None and not ref.data.packed_file:
        ref.data.pack()
    blend = out_dir / "sequence.blend"
    target = rig if rig is not None else settings.armature
    meshes = [o for o in context.scene.objects if o.type == "MESH" and (
        o.parent is target or any(m.type == "ARMATURE" and m.object is target
                                  for m in o.modifiers))]
    try:
        bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
        with export_operators._selection(context, [target]):
            with context.temp_override(active_object=target, object=target,
                                       selected_objects=[target]):
                bpy.ops.export_anim.bvh(filepath=str(out_dir / "sequence.bvh"),
                                        frame_start=frames[0], frame_end=frames[-1],
                                        rotate_mode="NATIVE", root_transform_only=True)
        with export_operators._selection(context, [target] + meshes):
            bpy.ops.export_scene.fbx(filepath=str(out_dir / "sequence.fbx"),
                                     use_selection=True, object_types={"ARMATURE", "MESH"},
                                     add_leaf_bones=False, bake_anim=True,
                                     bake_anim_use_all_actions=False,
                                     bake_anim_use_nla_strips=False)
    except RuntimeError as e:
        raise InputError(f"cannot write the sequence to {out_dir} ({_one_line(e)})") from None
    return blend


def _one_line(exc) -> str:
    return " ".join(str(exc).replace("Error: ", "").split()) or type(exc).__name__


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    try:
        args = parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    _ensure_registered()
    out_dir = Path(args.out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"sketch2pose batch: cannot create the output folder {out_dir}: "
              f"{e.strerror or e}", file=sys.stderr, flush=True)
        return 1
    if not os.access(out_dir, os.W_OK):
        print(f"sketch2pose batch: the output folder {out_dir} is not writable",
              file=sys.stderr, flush=True)
        return 1
    if args.sequence:
        t0 = time.perf_counter()
        try:
            blend = pose_sequence(args, out_dir)
        except InputError as e:
            print(f"sequence: FAILED: {_one_line(e)}", file=sys.stderr, flush=True)
            return 1
        print(f"{len(args.images)} sketches keyed: {blend}, sequence.bvh, sequence.fbx "
              f"({time.perf_counter() - t0:.1f} s)", flush=True)
        return 0
    failed = []
    for i, (image, stem) in enumerate(zip(args.images, cli.output_stems(args.images))):
        t0 = time.perf_counter()
        try:
            blend = pose_one(image, cli.joints_file_of(args, i), args, out_dir, stem)
            print(f"{image}: {blend} ({time.perf_counter() - t0:.1f} s)", flush=True)
        except InputError as e:
            failed.append(image)
            print(f"{image}: FAILED: {_one_line(e)}", file=sys.stderr, flush=True)
        except Exception as e:         # keep going with the other images
            failed.append(image)
            traceback.print_exc()
            print(f"{image}: FAILED: {type(e).__name__}: {_one_line(e)}", file=sys.stderr,
                  flush=True)
    n = len(args.images)
    print(f"{n - len(failed)} of {n} sketches posed" + (
        f"; failed: {', '.join(failed)}" if failed else ""), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.exit(code)
