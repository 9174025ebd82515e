"""Operators: Pose from Sketch (a background job), Cancel, and the exports.

The job follows Blender's documented pattern for long work: a worker thread that never touches
``bpy`` runs the core (networks + fit) and puts progress and the result into a ``queue.Queue``;
a ``bpy.app.timers`` callback on the main thread drains the queue, shows progress, and puts the
result into the scene in slices of a few milliseconds, then pushes one undo step for all of it.

In background mode (``blender -b``, the ``bpy`` module) timers never fire and modal operators
get no events, so there the operator runs the job to the end before it returns; tests drive
``pump_job`` themselves to exercise the threaded path.
"""
from __future__ import annotations

import dataclasses
import os
import queue
import sys
import tempfile
import threading
import time
import traceback

import bpy
import numpy as np
from bpy.props import EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from . import preferences, scene
from .core.errors import Cancelled, InputError

PUMP_INTERVAL_S = 0.05      # timer period while the worker runs
APPLY_INTERVAL_S = 0.01     # timer period while the result goes into the scene
APPLY_BUDGET_S = 0.01       # start no new slice after this much main-thread time in a tick
SWITCH_INTERVAL_S = 0.0005  # the interpreter's thread switch interval while a job runs
UNDO_MESSAGE = "Pose from Sketch"

_JOB = None                 # the one running job (PoseJob) or None
_REST_CACHE = {}            # body key -> scene.RestBody


def import_core(networks=True, contacts=True):
    """Import the heavy core modules (torch, onnxruntime, OpenCV) on the main thread, with
    the networks' and the contact terms' modules when the run will use them.

    A torch build that carries triton crashes in torch.optim once an OpenGL context exists
    (always, in the GUI): keep triton out before torch is first imported.
    """
    sys.modules.setdefault("triton", None)
    preferences.add_site_packages()
    try:
        import torch  # noqa: F401
    except ImportError:
        raise InputError(preferences.torch_missing_message()) from None
    from .core import body_model, image_io, pipeline  # noqa: F401
    wanted = {"fit"} | ({"networks"} if networks else set()) | ({"contacts"} if contacts else set())
    for part in sorted(wanted - _WARM):
        _warm_up(part)
        _WARM.add(part)
    return pipeline


_WARM = set()
_WARM_MODULES = {
    "networks": ("cv2", "onnxruntime", "{core}.keypoints"),
    "contacts": ("scipy.spatial", "scipy.sparse.csgraph", "trimesh", "trimesh.ray",
                 "{core}.contacts", "{core}.self_contact"),
    "fit": ("{core}.prior", "{core}.rough_fit", "{core}.final_fit"),
}


def _warm_up(part):
    """Import on the main thread what the worker would otherwise import lazily: imports
    hold the import lock and the GIL for long stretches (torch.optim's first step pulls in
    torch._dynamo), which would freeze the UI while the job runs."""
    import importlib

    import torch
    if part == "fit":
        p = torch.zeros(1, requires_grad=True)
        opt = torch.optim.Adam([p], lr=1e-3)
        (p * 2).sum().backward()
        opt.step()
    for name in _WARM_MODULES[part]:
        try:
            importlib.import_module(name.format(core=__package__ + ".core"))
        except ImportError:
            pass
    # Blender disables at quit every module in sys.modules whose ``__addon_enabled__`` is
    # true; torch._ops and torch._classes answer any attribute (module __getattr__), so
    # Blender would call their "unregister". Give them a real False.
    for mod in list(sys.modules.values()):
        try:
            flag = getattr(mod, "__addon_enabled__", False)
        except Exception:
            continue
        if mod is not None and not isinstance(flag, bool):
            try:
                mod.__addon_enabled__ = False
            except (AttributeError, TypeError):
                pass


# ---------------------------------------------------------------------------------- request
def _image_to_file(image) -> str:
    """A file path for a Blender image: its own file, or a temporary PNG of its pixels."""
    path = bpy.path.abspath(image.filepath, library=image.library) if image.filepath else ""
    if path and os.path.isfile(path) and not image.packed_file and not image.is_dirty:
        return path
    w, h = image.size
    if w == 0 or h == 0:
        raise InputError(f"image {image.name!r} has no pixels")
    px = np.empty(w * h * image.channels, np.float32)
    image.pixels.foreach_get(px)
    px = px.reshape(h, w, image.channels)[::-1]            # Blender stores bottom row first
    import cv2
    rgba = np.clip(px * 255 + 0.5, 0, 255).astype(np.uint8)
    if image.channels >= 3:
        rgba[..., :3] = rgba[..., 2::-1][..., :3]           # RGB -> BGR
    fd, tmp = tempfile.mkstemp(prefix="sketch2pose_", suffix=".png")
    os.close(fd)
    cv2.imwrite(tmp, rgba)
    return tmp


@dataclasses.dataclass
class PoseRequest:
    """Everything the worker needs, as plain values (read from Blender on the main thread)."""
    image_path: str
    image_size: tuple
    keypoints: np.ndarray | None
    options: object
    body_path: str | None
    image_name: str | None = None     # the Blender image used as the sketch, if any


def make_request(context) -> PoseRequest:
    """Read the panel's settings into a request; raises InputError for bad input."""
    settings = context.scene.sketch2pose
    if settings.image_source == "IMAGE":
        if settings.image is None:
            raise InputError("choose a sketch image")
        path = _image_to_file(settings.image)
    else:
        if not settings.image_path:
            raise InputError("choose a sketch file")
        path = bpy.path.abspath(settings.image_path)
    use_networks = not settings.keypoints_path
    pipeline = import_core(networks=use_networks,
                           contacts=use_networks and settings.use_contacts
                           and settings.mode == "SKETCH2POSE")
    from .core import image_io
    img = image_io.load_image(path)           # refuses missing/corrupt/empty/huge images
    keypoints = None
    if settings.keypoints_path:
        from .core.joints_file import joints_for_image     # the CLI's and batch's reader
        keypoints = joints_for_image(bpy.path.abspath(settings.keypoints_path),
                                     (img.shape[1], img.shape[0]))
    body_path = preferences.body_path(context)
    if body_path and not os.path.isfile(body_path):
        raise InputError(f"SMPL-X model file not found: {body_path} (add-on preferences)")
    wanted = dict(mode=settings.mode.lower(), lambda_f=settings.lambda_f,
                  use_contacts=settings.use_contacts, quality=settings.quality.lower(),
                  body_path=body_path)
    names = {f.name for f in dataclasses.fields(pipeline.FitOptions)}
    options = pipeline.FitOptions(**{k: v for k, v in wanted.items() if k in names})
    n = preferences.threads(context)
    if n <= 0 and not bpy.app.background:
        n = max(1, (os.cpu_count() or 2) - 1)     # leave a core to Blender's UI
    if n > 0:
        import torch
        torch.set_num_threads(n)
    return PoseRequest(path, (img.shape[1], img.shape[0]), keypoints, options, body_path,
                       settings.image.name if settings.image_source == "IMAGE" else None)


def rest_body(body_path, betas) -> scene.RestBody:
    """The rest geometry for the scene (cached per body and shape). Pure core: worker-safe."""
    from .core import pipeline
    key = (body_path or "free", tuple(np.round(np.asarray(betas, float).ravel(), 5)))
    if key not in _REST_CACHE:
        body = pipeline.get_body(body_path)        # the fit's own (cached) body
        _REST_CACHE[key] = scene.RestBody.from_body(body, betas, key=body_path or "free")
    return _REST_CACHE[key]


# ---------------------------------------------------------------------------------- the job
class PoseJob:
    """One run: a worker thread for the core, a queue, and the main-thread pump."""

    def __init__(self, request: PoseRequest, scene_name: str):
        self.request = request
        self.scene_name = scene_name
        self.events = queue.Queue()
        self.cancel_event = threading.Event()
        self.thread = None
        self.steps = None            # generator putting the result into the scene
        self.result = None
        self.rest = None
        self.outcome = None          # "finished" | "cancelled" | "error"
        self.message = ""
        self.started = time.perf_counter()
        self.max_block_s = 0.0       # longest single pump call (main-thread block)

    # worker side: no bpy here -----------------------------------------------------
    def work(self):
        req = self.request
        progress = lambda stage, fraction: self.events.put(("progress", stage, fraction))  # noqa: E731
        try:
            from .core import pipeline
            if req.keypoints is not None:
                result = pipeline.pose_from_keypoints(
                    req.keypoints, req.image_size, options=req.options,
                    progress=progress, cancel=self.cancel_event, image_path=req.image_path)
            else:
                result = pipeline.pose_from_image(req.image_path, options=req.options,
                                                  progress=progress, cancel=self.cancel_event)
            if self.cancel_event.is_set():
                raise Cancelled()
            progress("scene", 0.99)
            rest = rest_body(req.body_path, result.smplx.get("betas"))
            self.events.put(("result", result, rest))
        except Cancelled:
            self.events.put(("cancelled",))
        except InputError as e:
            self.events.put(("error", str(e)))
        except Exception as e:     # a bug: report it, keep Blender alive
            traceback.print_exc()
            self.events.put(("error", f"{type(e).__name__}: {e}"))

    def start_thread(self):
        # Blender's UI takes the GIL once per Python draw callback; with the default 5 ms
        # switch interval each take can wait that long behind the busy worker, and a redraw
        # runs dozens of them. A short interval while the job runs keeps the UI fluid.
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self.thread = threading.Thread(target=self.work, name="sketch2pose-job", daemon=True)
        self.thread.start()

    def cancel(self):
        if self.outcome is None and self.steps is None:
            self.cancel_event.set()
            _status().stage = "Cancelling"

    # main thread side ---------------------------------------------------------------
    def pump(self, budget_s=APPLY_BUDGET_S) -> bool:
        """Drain the queue and advance the scene update; True when the job is over."""
        t0 = time.perf_counter()
        try:
            return self._pump(budget_s)
        finally:
            self.max_block_s = max(self.max_block_s, time.perf_counter() - t0)

    def _pump(self, budget_s) -> bool:
        status = _status()
        while self.steps is None and self.outcome is None:
            try:
                event = self.events.get_nowait()
            except queue.Empty:
                break
            kind = event[0]
            if kind == "progress":
                if not self.cancel_event.is_set():
                    status.stage = str(event[1]).replace("_", " ").capitalize()
                status.progress = float(min(max(event[2], 0.0), 1.0))
            elif kind == "result":
                self.result, self.rest = event[1], event[2]
                sc = bpy.data.scenes.get(self.scene_name)
                if sc is None:
                    self._finish("error", f"scene {self.scene_name!r} is gone")
                    break
                # bpy.context is read at each step, inside that step's context override
                name = self.request.image_name
                self.steps = scene.apply_result_steps(
                    bpy.context, sc.sketch2pose, self.result, self.rest,
                    image=bpy.data.images.get(name) if name else None)
            elif kind == "cancelled":
                self._finish("cancelled", "Cancelled: the scene was not changed")
            elif kind == "error":
                self._finish("error", event[1])
        if self.steps is not None and self.outcome is None:
            with _context_override(self.scene_name):
                done = scene.run_steps(self.steps, budget_s)
            if done:
                t = self.result.timings_s.get("total")
                unsure = self.result.extras.get("joints_not_fitted") or []
                self._finish("finished", "Posed" + (f" in {t:.1f} s" if t else "") + (
                    "; not fitted (unsure): " + ", ".join(n.replace("_", " ") for n in unsure)
                    if unsure else ""))
        shown = (status.stage, round(status.progress, 2), self.outcome, self.steps is None)
        if shown != getattr(self, "_shown", None):
            self._shown = shown
            _redraw()
        return self.outcome is not None

    def _finish(self, outcome, message):
        self.outcome, self.message = outcome, message
        if getattr(self, "_switch_interval", None):
            sys.setswitchinterval(self._switch_interval)
        status = _status()
        status.running = False
        status.stage = "" if outcome != "finished" else "Done"
        status.progress = 1.0 if outcome == "finished" else 0.0
        status.message = message
        status.message_is_error = outcome == "error"
        if outcome == "finished" and not bpy.app.background:
            with _context_override(self.scene_name):
                try:
                    bpy.ops.ed.undo_push(message=UNDO_MESSAGE)
                except RuntimeError:
                    pass
        print(f"Sketch2Pose: {message}")

    def run_blocking(self) -> bool:
        """Background mode: do the whole job in the calling thread."""
        self.work()
        while not self.pump(budget_s=None):
            pass
        return self.outcome == "finished"


class _context_override:
    """A context for the scene update from a timer: the job's scene, a window if any."""

    def __init__(self, scene_name):
        self.scene_name = scene_name
        self.override = None

    def __enter__(self):
        wm = bpy.context.window_manager
        kw = {}
        win = bpy.context.window or (wm.windows[0] if wm and len(wm.windows) else None)
        if win is not None:
            kw["window"] = win
            area = next((a for a in win.screen.areas if a.type == "VIEW_3D"), None)
            if area is not None:
                kw["area"] = area
                kw["region"] = next((r for r in area.regions if r.type == "WINDOW"), None)
        sc = bpy.data.scenes.get(self.scene_name)
        if sc is not None and (win is None or win.scene != sc):
            kw["scene"] = sc
            kw["view_layer"] = sc.view_layers[0]
        self.override = bpy.context.temp_override(**kw)
        self.override.__enter__()
        return bpy.context

    def __exit__(self, *exc):
        return self.override.__exit__(*exc)


def _status():
    return bpy.context.window_manager.sketch2pose_job


def _redraw():
    """Redraw the panels and put the progress in the status bar of every window."""
    wm = bpy.context.window_manager
    status = wm.sketch2pose_job
    text = f"Sketch2Pose: {status.stage} {status.progress * 100:.0f}%" if status.running else None
    for win in getattr(wm, "windows", []):
        for area in win.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()
        try:
            with bpy.context.temp_override(window=win):
                win.workspace.status_text_set(text)
        except (RuntimeError, TypeError, AttributeError):
            pass


def current_job():
    return _JOB


def pump_job():
    """The timer callback: advance the running job; returns the next interval or None."""
    global _JOB
    job = _JOB
    if job is None:
        return None
    try:
        done = job.pump()
    except Exception:
        traceback.print_exc()
        job._finish("error", "the result could not be put into the scene (see the console)")
        done = True
    if done:
        _JOB = None
        if job.outcome == "error" and not bpy.app.background:
            _popup(job.message)
        return None
    return APPLY_INTERVAL_S if job.steps is not None else PUMP_INTERVAL_S


def _popup(message):
    wm = bpy.context.window_manager
    if not wm.windows:
        return
    with bpy.context.temp_override(window=wm.windows[0]):
        wm.popup_menu(lambda self, ctx: self.layout.label(text=message),
                      title="Sketch2Pose", icon="ERROR")


def stop_job():
    """Cancel the running job and stop its timer (add-on unregister)."""
    global _JOB
    if _JOB is not None:
        _JOB.cancel_event.set()
        if getattr(_JOB, "_switch_interval", None):
            sys.setswitchinterval(_JOB._switch_interval)
        _JOB = None
    if bpy.app.timers.is_registered(pump_job):
        bpy.app.timers.unregister(pump_job)


# ---------------------------------------------------------------------------------- operators
class SKETCH2POSE_OT_pose_from_sketch(bpy.types.Operator):
    """Estimate the 3D pose of the character drawn in the sketch and pose the SMPL-X armature"""
    bl_idname = "sketch2pose.pose_from_sketch"
    bl_label = "Pose from Sketch"
    bl_options = {"REGISTER"}      # the undo step is pushed when the result is in the scene

    execution: EnumProperty(
        name="Execution", options={"HIDDEN", "SKIP_SAVE"},
        items=[("AUTO", "Auto", "Background thread in the UI, blocking in background mode"),
               ("THREAD", "Thread", "Always a background thread (tests pump it themselves)"),
               ("BLOCKING", "Blocking", "Run to the end before returning")],
        default="AUTO")

    @classmethod
    def poll(cls, context):
        if _JOB is not None:
            cls.poll_message_set("A sketch is being posed")
            return False
        return context.scene is not None

    def execute(self, context):
        global _JOB
        status = _status()
        try:
            request = make_request(context)
        except (InputError, ValueError, OSError, ImportError) as e:
            message = str(e)
            if isinstance(e, ImportError):
                message = (f"missing Python package {e.name or ''}: reinstall the extension "
                           "or see the add-on preferences")
            status.message, status.message_is_error = message, True
            self.report({"ERROR"}, message)
            return {"CANCELLED"}
        job = PoseJob(request, context.scene.name)
        status.running, status.stage, status.progress = True, "Starting", 0.0
        status.message, status.message_is_error = "", False
        blocking = self.execution == "BLOCKING" or (self.execution == "AUTO"
                                                    and bpy.app.background)
        if blocking:
            job.run_blocking()
            if job.outcome == "finished":
                self.report({"INFO"}, job.message)
                return {"FINISHED"}
            self.report({"ERROR"} if job.outcome == "error" else {"WARNING"}, job.message)
            return {"CANCELLED"}
        _JOB = job
        job.start_thread()
        bpy.app.timers.register(pump_job, first_interval=PUMP_INTERVAL_S)
        return {"FINISHED"}


class SKETCH2POSE_OT_cancel(bpy.types.Operator):
    """Stop posing the sketch; the scene stays as it was"""
    bl_idname = "sketch2pose.cancel"
    bl_label = "Cancel"
    bl_options = {"INTERNAL"}

    @classmethod
    def poll(cls, context):
        return _JOB is not None

    def execute(self, context):
        _JOB.cancel()
        return {"FINISHED"}


def _result_armature(context):
    arm = context.scene.sketch2pose.armature
    if arm is not None and arm.get(scene.PROP_RESULT):
        return arm
    return None


def current_result(context):
    """The shown pose as a PoseResult: the fit with the live hand/head edits, joints from the
    armature (viewer frame)."""
    arm = _result_armature(context)
    res = scene.result_from_prop(arm)
    res.smplx = scene.effective_smplx(arm, context.scene.sketch2pose, res.smplx)
    res.joints_3d = scene.from_blender(scene.joints_world(arm))
    return res


class _ResultOperator:
    @classmethod
    def poll(cls, context):
        if _result_armature(context) is None:
            cls.poll_message_set("Pose a sketch first")
            return False
        return True


class SKETCH2POSE_OT_export_smplx(_ResultOperator, bpy.types.Operator, ExportHelper):
    """Save the pose as SMPL-X parameters: a result .json and an .npz (smplx package names)"""
    bl_idname = "sketch2pose.export_smplx"
    bl_label = "Export SMPL-X"
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json;*.npz", options={"HIDDEN"})

    def execute(self, context):
        res = current_result(context)
        out_dir, name = os.path.split(self.filepath)
        stem = os.path.splitext(name)[0]
        json_path, npz_path = res.write(out_dir or ".", stem)
        self.report({"INFO"}, f"Saved {json_path.name} and {npz_path.name}")
        return {"FINISHED"}


class _selection:
    """Select exactly ``objects`` (first active) for an exporter; restore afterwards."""

    def __init__(self, context, objects):
        self.context, self.objects = context, [o for o in objects if o is not None]

    def __enter__(self):
        vl = self.context.view_layer
        self.prev_active = vl.objects.active
        self.prev_selected = [o for o in vl.objects if o.select_get()]
        for o in self.prev_selected:
            o.select_set(False)
        for o in self.objects:
            o.select_set(True)
        vl.objects.active = self.objects[0]

    def __exit__(self, *exc):
        vl = self.context.view_layer
        for o in self.objects:
            o.select_set(False)
        for o in self.prev_selected:
            if o.name in vl.objects:
                o.select_set(True)
        vl.objects.active = self.prev_active


class SKETCH2POSE_OT_export_bvh(_ResultOperator, bpy.types.Operator, ExportHelper):
    """Save the pose on the SMPL-X skeleton as BVH (Blender's BVH exporter, current frame)"""
    bl_idname = "sketch2pose.export_bvh"
    bl_label = "Export BVH"
    filename_ext = ".bvh"
    filter_glob: StringProperty(default="*.bvh", options={"HIDDEN"})

    def execute(self, context):
        arm = _result_armature(context)
        frame = context.scene.frame_current
        with _selection(context, [arm]):
            with context.temp_override(active_object=arm, object=arm, selected_objects=[arm]):
                bpy.ops.export_anim.bvh(filepath=self.filepath, frame_start=frame,
                                        frame_end=frame, rotate_mode="NATIVE",
                                        root_transform_only=True)
        self.report({"INFO"}, f"Saved {os.path.basename(self.filepath)}")
        return {"FINISHED"}


class SKETCH2POSE_OT_export_fbx(_ResultOperator, bpy.types.Operator, ExportHelper):
    """Save the posed armature and body as FBX (Blender's FBX exporter)"""
    bl_idname = "sketch2pose.export_fbx"
    bl_label = "Export FBX"
    filename_ext = ".fbx"
    filter_glob: StringProperty(default="*.fbx", options={"HIDDEN"})

    def execute(self, context):
        settings = context.scene.sketch2pose
        arm = _result_armature(context)
        with _selection(context, [arm, settings.body]):
            bpy.ops.export_scene.fbx(filepath=self.filepath, use_selection=True,
                                     object_types={"ARMATURE", "MESH"},
                                     add_leaf_bones=False, bake_anim=False)
        self.report({"INFO"}, f"Saved {os.path.basename(self.filepath)}")
        return {"FINISHED"}


class SKETCH2POSE_OT_keyframe_pose(_ResultOperator, bpy.types.Operator):
    """Insert a keyframe of the SMPL-X armature's pose at the current frame"""
    bl_idname = "sketch2pose.keyframe_pose"
    bl_label = "Keyframe Pose"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        arm = _result_armature(context)
        frame = context.scene.frame_current
        for pb in arm.pose.bones:
            pb.keyframe_insert("rotation_quaternion", frame=frame, group=pb.name)
        arm.pose.bones["pelvis"].keyframe_insert("location", frame=frame, group="pelvis")
        return {"FINISHED"}


CLASSES = (SKETCH2POSE_OT_pose_from_sketch, SKETCH2POSE_OT_cancel, SKETCH2POSE_OT_export_smplx,
           SKETCH2POSE_OT_export_bvh, SKETCH2POSE_OT_export_fbx, SKETCH2POSE_OT_keyframe_pose)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    stop_job()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
