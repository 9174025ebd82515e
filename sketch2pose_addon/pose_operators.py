"""Pose from Sketch: the panel's request, the pose job, and the operators that start it,
cancel it and keyframe its pose.

The press reads the panel into a ``calls.PoseRequest`` (plain values), and a ``PoseJob``
(``jobs.Job``) runs ``calls.run_pose`` where the core runs; while the fit runs, the job builds
the skinned body mesh (its faces and weights do not depend on the fit) and loads the sketch,
so that putting the result into the scene is quick.
"""
from __future__ import annotations

import os

import bpy
import numpy as np
from bpy.props import EnumProperty

from . import calls, figures_scene, jobs, preferences, properties, scene, windows
from .calls import PoseRequest
from .core.errors import InputError


# ---------------------------------------------------------------------------------- request
def _image_source(image):
    """(path, pixels) for a Blender image: its own file, or its pixels (float, top row first)
    when it has no file of its own (packed, edited, generated)."""
    path = bpy.path.abspath(image.filepath, library=image.library) if image.filepath else ""
    if path and os.path.isfile(path) and not image.packed_file and not image.is_dirty:
        return path, None
    w, h = image.size
    if w == 0 or h == 0 or image.channels == 0:
        raise InputError(f"image {image.name!r} has no pixels")
    px = np.empty(w * h * image.channels, np.float32)
    image.pixels.foreach_get(px)
    return image.name, px.reshape(h, w, image.channels)[::-1]   # Blender: bottom row first


def make_request(context) -> PoseRequest:
    """Read the panel's settings into a request (plain values; nothing heavy is imported,
    the image and the joints file are read by the job). Raises InputError for bad input."""
    settings = context.scene.sketch2pose
    pixels = None
    if settings.image_source == "IMAGE":
        if settings.image is None:
            raise InputError("choose a sketch image")
        path, pixels = _image_source(settings.image)
    else:
        if not settings.image_path:
            raise InputError("choose a sketch file")
        path = bpy.path.abspath(settings.image_path)
    arm = settings.armature
    if arm is not None and arm.name in bpy.data.objects and arm.type != "ARMATURE":
        raise InputError(f"the result armature slot holds {arm.name!r}, which is not an "
                         "armature: clear the slot (Pose from Sketch makes its armature)")
    body_path = preferences.body_path(context)
    if body_path and not os.path.isfile(body_path):
        raise InputError(f"SMPL-X model file not found: {body_path} (add-on preferences)")
    # facing "auto" as on the command line: the keypoint network's facing (for a joints file,
    # the reading its left/right labels give, or the facing a result file recorded:
    # calls.run_pose)
    options = dict(properties.fit_options(context), facing="auto")
    keypoints_path = bpy.path.abspath(settings.keypoints_path) if settings.keypoints_path \
        else None
    figures = settings.figures.lower()
    if figures == "all" and keypoints_path:
        raise InputError("Figures 'All' reads every figure from the sketch; a joints file holds "
                         "one figure: clear the Joints file or set Figures to One")
    return PoseRequest(path, options, body_path, keypoints_path=keypoints_path,
                       image_name=settings.image.name if settings.image_source == "IMAGE"
                       else None, image_pixels=pixels,
                       threads=preferences.run_threads(context), figures=figures)


def apply_pose_payload(job, context, value):
    """The default scene update of a job: ``value`` is ``calls.pose_payload``'s dict."""
    job.result, job.rest = value["result"], value["rest"]
    job.others = [(o["result"], o["rest"]) for o in value.get("others") or ()]
    job.skipped = list(value.get("skipped") or ())
    sheet = "others" in value
    sc = bpy.data.scenes.get(job.scene_name)
    def steps():
        name = job.request.image_name if job.request is not None else None
        yield from scene.apply_result_steps(
            context, sc.sketch2pose, job.result, job.rest,
            image=bpy.data.images.get(name) if name else None)
        if sheet:                  # a sheet: an armature per further figure, placed
            yield from figures_scene.apply_figures_steps(context, sc.sketch2pose, job.result,
                                                         job.others)
    return steps()


def pose_message(job) -> str:
    """The finish message of a pose job."""
    others = getattr(job, "others", None) or []
    skipped = getattr(job, "skipped", None) or []
    if others or skipped or job.result.extras.get("figure"):
        t = job.result.timings_s.get("sheet_total")
        n = 1 + len(others)
        return (f"Posed {n} figure{'s' if n > 1 else ''}" + (f" in {t:.1f} s" if t else "")
                + "".join(f"; {line}" for line in skipped))
    t = job.result.timings_s.get("total")
    unsure = job.result.extras.get("joints_not_fitted") or []
    on_page = job.result.extras.get("figures_on_page")
    return "Posed" + (f" in {t:.1f} s" if t else "") + (
        "; not fitted (unsure): " + ", ".join(n.replace("_", " ") for n in unsure)
        if unsure else "") + (
        f"; the sketch holds {on_page} human figures: set Figures to All to pose each"
        if on_page else "")


# ---------------------------------------------------------------------------------- the job
class PoseJob(jobs.Job):
    """Pose a sketch: ``calls.run_pose(request)``, its result into the scene as a new pose
    (``apply_pose_payload``). ``call``, ``kwargs``, ``apply`` and ``message`` as for
    ``jobs.Job``, for a call whose result goes into the scene like a pose
    (``calls.pose_payload``)."""

    def __init__(self, request: PoseRequest | None, scene_name: str, call=calls.run_pose,
                 kwargs=None, apply=None, message=None, undo_message=jobs.UNDO_MESSAGE):
        super().__init__(scene_name, call, {"request": request} if kwargs is None else kwargs,
                         apply or apply_pose_payload, message or pose_message, undo_message,
                         request=request)


# ---------------------------------------------------------------------------------- operators
class PosesSketches:
    """What the operators that pose sketches share: where the job runs (``execution``, see
    ``jobs``) and a poll that waits while a sketch is being posed."""

    execution: EnumProperty(
        name="Execution", options={"HIDDEN", "SKIP_SAVE"},
        items=[("AUTO", "Auto", "Worker process in the UI, blocking in background mode"),
               ("PROCESS", "Process", "The worker process (tests pump it themselves)"),
               ("THREAD", "Thread", "A thread of Blender's Python (tests pump it themselves)"),
               ("BLOCKING", "Blocking", "Run to the end before returning")],
        default="AUTO")

    @classmethod
    def poll(cls, context):
        if jobs.current_job() is not None:
            cls.poll_message_set("A sketch is being posed")
            return False
        return context.scene is not None

    def start(self, make_job):
        """Start the job ``make_job()`` builds, and report as the operator finishes: a bad
        input or a missing package in the status line and the report, the job's outcome when
        it ran to the end here (background mode)."""
        status = windows.job_status()
        try:
            job = make_job()
            over = jobs.start_job(job, self.execution)
        except (InputError, ValueError, OSError, ImportError) as e:
            message = str(e)
            if isinstance(e, ImportError):
                message = (f"missing Python package {e.name or ''}: reinstall the extension "
                           "or see the add-on preferences")
            status.message, status.message_is_error = message, True
            self.report({"ERROR"}, message)
            return {"CANCELLED"}
        if getattr(job, "restart_note", None):
            self.report({"WARNING"}, f"Sketch2Pose: {job.restart_note}")
        if not over:
            return {"FINISHED"}
        if job.outcome == "finished":
            self.report({"INFO"}, job.message)
            return {"FINISHED"}
        self.report({"ERROR"} if job.outcome == "error" else {"WARNING"}, job.message)
        return {"CANCELLED"}


class SKETCH2POSE_OT_pose_from_sketch(PosesSketches, bpy.types.Operator):
    """Estimate the 3D pose of the character drawn in the sketch and pose the SMPL-X armature"""
    bl_idname = "sketch2pose.pose_from_sketch"
    bl_label = "Pose from Sketch"
    bl_options = {"REGISTER"}      # the undo step is pushed when the result is in the scene

    def execute(self, context):
        return self.start(lambda: PoseJob(make_request(context), context.scene.name))


class SKETCH2POSE_OT_cancel(bpy.types.Operator):
    """Stop posing the sketch; the scene stays as it was"""
    bl_idname = "sketch2pose.cancel"
    bl_label = "Cancel"
    bl_options = {"INTERNAL"}

    @classmethod
    def poll(cls, context):
        return jobs.current_job() is not None

    def execute(self, context):
        jobs.current_job().cancel()
        return {"FINISHED"}


class SKETCH2POSE_OT_keyframe_pose(properties.NeedsResult, bpy.types.Operator):
    """Insert a keyframe of the SMPL-X armature's pose at the current frame"""
    bl_idname = "sketch2pose.keyframe_pose"
    bl_label = "Keyframe Pose"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        arm = properties.result_armature(context)
        frame = context.scene.frame_current
        for pb in arm.pose.bones:
            pb.keyframe_insert("rotation_quaternion", frame=frame, group=pb.name)
        arm.pose.bones["pelvis"].keyframe_insert("location", frame=frame, group="pelvis")
        return {"FINISHED"}


CLASSES = (SKETCH2POSE_OT_pose_from_sketch, SKETCH2POSE_OT_cancel, SKETCH2POSE_OT_keyframe_pose)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    jobs.start_worker()            # it loads the core while the artist finds the drawing


def unregister():
    jobs.stop_job()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
