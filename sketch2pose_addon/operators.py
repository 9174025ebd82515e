"""Operators: Pose from Sketch (a background job), Cancel, and the exports.

A job (``PoseJob``) runs a bpy-free core function off Blender's main thread and then puts its
result into the scene from a ``bpy.app.timers`` callback on the main thread (``pump_job``):
the callback drains the job's event queue (progress, result, error), shows the progress, and
runs the scene update in a few slices of at most ``APPLY_BUDGET_S`` each, then pushes one undo
step for all of it.

Where the core runs (``execution``):

- ``PROCESS``: the worker process (``worker.py``), the default in the UI. Nothing heavy is
  imported into Blender: the press returns at once with "Loading…" while the worker imports
  torch, onnxruntime, OpenCV and scipy (once per Blender session; opening the Sketch2Pose tab
  starts it, see ``prewarm``), and the fit never competes with the UI for the interpreter lock.
- ``THREAD``: a thread of Blender's own Python, after importing the core on the main thread
  (``import_core``); tests pump it themselves.
- ``BLOCKING``: to the end before the operator returns (background mode: timers never fire
  and modal operators get no events). In background mode the core runs in-process when
  Blender's Python is the worker's Python (the bpy module in the checkout's .venv, an official
  Blender with the extension); otherwise (Debian's Blender with a checkout) in the worker
  process, waited for.
"""
from __future__ import annotations

import os
import queue
import sys
import threading
import time
import traceback

import bpy
import numpy as np
from bpy.props import EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from . import preferences, scene, worker
from .core.errors import Cancelled, InputError
from .worker import PoseRequest  # noqa: F401  (the request type, public here as before)

PUMP_INTERVAL_S = 0.05      # timer period while the core runs
APPLY_INTERVAL_S = 0.01     # timer period while the result goes into the scene
APPLY_BUDGET_S = 0.03       # start no new slice after this much main-thread time in a tick
SWITCH_INTERVAL_S = 0.0005  # the interpreter's thread switch interval while a THREAD job runs
REDRAW_EVERY_S = 0.25       # the panel's progress is redrawn at most this often
UNDO_MESSAGE = "Pose from Sketch"
LOADING = "Loading\u2026"   # the stage shown while the worker process starts

_JOB = None                 # the one running job (PoseJob) or None
_WORKER = None              # the worker process (worker.WorkerProcess) or None


def import_core(networks=True, contacts=True):
    """Import the heavy core modules (torch, onnxruntime, OpenCV) into this process, with
    the networks' and the contact terms' modules when the run will use them (THREAD and
    in-process BLOCKING jobs; a worker process does this itself).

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


def _warm_up(part):
    """Import in this thread what a job thread would otherwise import lazily: imports hold
    the import lock and the GIL for long stretches (torch.optim's first step pulls in
    torch._dynamo), which would freeze the UI while the job runs."""
    worker.warm_up(part)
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


def _threads(context) -> int:
    n = preferences.threads(context)
    if n <= 0 and not bpy.app.background:
        n = max(1, (os.cpu_count() or 2) - 1)     # leave a core to Blender's UI
    return n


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
    # worker.run_pose)
    options = dict(mode=settings.mode.lower(), lambda_f=settings.lambda_f,
                   use_contacts=settings.use_contacts, quality=settings.quality.lower(),
                   contact_sure=0.0 if settings.close_unsure_contacts else None,
                   body_path=body_path, facing="auto")
    keypoints_path = bpy.path.abspath(settings.keypoints_path) if settings.keypoints_path \
        else None
    return PoseRequest(path, options, body_path, keypoints_path=keypoints_path,
                       image_name=settings.image.name if settings.image_source == "IMAGE"
                       else None, image_pixels=pixels, threads=_threads(context))


def rest_body(body_path, betas) -> scene.RestBody:
    """The rest geometry for the scene (cached per body and shape). Pure core: worker-safe."""
    return worker.rest_body(body_path, betas)


# ---------------------------------------------------------------------------------- worker
def worker_process(context=None, start=True):
    """The worker process for this Blender session (started when ``start``), or None when
    no Python for it is found. A change of interpreter, package folders or threads restarts
    it."""
    global _WORKER
    preferences.add_site_packages(context)     # Blender's sys.path is the worker's path
    python, path = worker.worker_python()
    if python is None:
        return None
    want = worker.WorkerProcess(python, path, _threads(context or bpy.context))
    if _WORKER is not None and (_WORKER.key != want.key or not _WORKER.alive()):
        _WORKER.stop(timeout=1.0)
        _WORKER = None
    if _WORKER is None and start:
        _WORKER = want.start()
    return _WORKER


def _prewarm():
    if _JOB is None and not bpy.app.background:
        try:
            worker_process()
        except OSError:
            traceback.print_exc()
    return None


def prewarm() -> None:
    """Start the worker soon (the panel calls this when it is first drawn), so that the first
    press finds the core loaded. Never from a draw callback directly: from a timer."""
    if _WORKER is None and not bpy.app.background and \
            not bpy.app.timers.is_registered(_prewarm):
        bpy.app.timers.register(_prewarm, first_interval=0.5)


def stop_worker() -> None:
    global _WORKER
    if _WORKER is not None:
        _WORKER.stop(timeout=2.0)
        _WORKER = None


def _same_python(python) -> bool:
    try:
        return os.path.samefile(python, sys.executable)
    except (OSError, TypeError):
        return False


# ---------------------------------------------------------------------------------- the job
def apply_pose_payload(job, context, value):
    """The default scene update of a job: ``value`` is ``worker.pose_payload``'s dict."""
    job.result, job.rest = value["result"], value["rest"]
    sc = bpy.data.scenes.get(job.scene_name)
    def steps():
        if job.prebuild is not None:          # the body mesh started while the core ran
            yield from job.prebuild
            job.prebuild = None
        name = job.request.image_name if job.request is not None else None
        name = name or job.prebuilt_image
        yield from scene.apply_result_steps(
            context, sc.sketch2pose, job.result, job.rest,
            image=bpy.data.images.get(name) if name else None, body=job.prebuilt_body())
    return steps()


def pose_message(job) -> str:
    """The finish message of a pose job."""
    t = job.result.timings_s.get("total")
    unsure = job.result.extras.get("joints_not_fitted") or []
    return "Posed" + (f" in {t:.1f} s" if t else "") + (
        "; not fitted (unsure): " + ", ".join(n.replace("_", " ") for n in unsure)
        if unsure else "")


class PoseJob:
    """One run: a core call off the main thread, an event queue, and the main-thread pump.

    ``PoseJob(request, scene_name)`` poses a sketch (``worker.run_pose``). Other jobs give
    ``call``, a bpy-free function named relative to the add-on package and called as
    ``function(**kwargs, progress=..., cancel=...)`` in the worker; ``apply(job, context,
    value)`` turns its return value into the scene update (a generator of slices, or None
    for none; default: ``apply_pose_payload``, for a function that returns
    ``worker.pose_payload``), and ``message(job)`` gives the finish message.
    """

    def __init__(self, request: PoseRequest | None, scene_name: str, call="worker.run_pose",
                 kwargs=None, apply=apply_pose_payload, message=pose_message,
                 undo_message=UNDO_MESSAGE):
        self.request = request
        self.scene_name = scene_name
        self.call = call
        self.kwargs = dict(kwargs) if kwargs is not None else {"request": request}
        self.apply = apply
        self.finish_message = message
        self.undo_message = undo_message
        self.events = queue.Queue()
        self.cancel_event = threading.Event()
        self.thread = None           # THREAD execution: the job's thread
        self.worker = None           # PROCESS execution: the worker process
        self.job_id = None
        self.steps = None            # generator putting the result into the scene
        self.value = None            # what the core call returned
        self.result = None
        self.rest = None
        self.outcome = None          # "finished" | "cancelled" | "error"
        self.message = ""
        self.started = time.perf_counter()
        self.max_block_s = 0.0       # longest single pump call (main-thread block)
        self.main_s = 0.0            # main-thread time of all pump calls
        self.apply_s = 0.0           # of which putting the result into the scene
        self.apply_calls = 0
        self.arrived = None          # perf_counter when the result arrived
        self.blocking = False        # run_blocking: no undo step of its own
        self.prebuild = None         # generator building the body mesh while the core runs
        self.prebuilt = None
        self.prebuilt_name = None    # that body object (outside the scene until the result)
        self.prebuilt_image = None   # the sketch's image, loaded then
        self.image_is_new = False

    # where the core runs ------------------------------------------------------------
    def work(self):
        """Run the core call in this thread (THREAD and in-process BLOCKING)."""
        def progress(stage, fraction):
            self.events.put(("progress", stage, fraction))
        def emit(kind, value):
            self.events.put((kind, value))
        try:
            value = worker.call(self.call, self.kwargs, progress, self.cancel_event, emit)
            if self.cancel_event.is_set():
                raise Cancelled()
            self.events.put(("result", value))
        except Cancelled:
            self.events.put(("cancelled",))
        except InputError as e:
            self.events.put(("error", str(e)))
        except Exception as e:     # a bug: report it, keep Blender alive
            traceback.print_exc()
            self.events.put(("error", f"{type(e).__name__}: {e}"))

    def _import_in_process(self):
        parts = self.request.parts() if self.request is not None else {}
        import_core(networks=parts.get("networks", True), contacts=parts.get("contacts", True))

    def start_thread(self):
        self._import_in_process()
        # Blender's UI takes the GIL once per Python draw callback; with the default 5 ms
        # switch interval each take can wait that long behind the busy worker, and a redraw
        # runs dozens of them. A short interval while the job runs keeps the UI fluid.
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self.thread = threading.Thread(target=self.work, name="sketch2pose-job", daemon=True)
        self.thread.start()

    def start_process(self, proc: worker.WorkerProcess):
        self.worker = proc
        self.job_id = proc.submit(self.call, self.kwargs, self.events)

    def loading(self) -> bool:
        """True while the worker process is still starting (importing, warming up)."""
        return self.worker is not None and not self.worker.ready.is_set()

    def cancel(self):
        if self.outcome is None and self.steps is None:
            self.cancel_event.set()
            if self.worker is not None and self.job_id is not None:
                self.worker.cancel(self.job_id)
            _status().stage = "Cancelling"

    # main thread side ---------------------------------------------------------------
    def pump(self, budget_s=APPLY_BUDGET_S) -> bool:
        """Drain the queue and advance the scene update; True when the job is over."""
        t0 = time.perf_counter()
        applying = self.steps is not None
        try:
            return self._pump(budget_s)
        finally:
            dt = time.perf_counter() - t0
            self.max_block_s = max(self.max_block_s, dt)
            self.main_s += dt
            if applying or self.steps is not None:
                self.apply_s += dt
                self.apply_calls += 1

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
                if self.cancel_event.is_set():
                    self._finish("cancelled", "Cancelled: the scene was not changed")
                    break
                self.arrived = time.perf_counter()
                self.value = event[1]
                if bpy.data.scenes.get(self.scene_name) is None:
                    self._finish("error", f"scene {self.scene_name!r} is gone")
                    break
                with _context_override(self.scene_name) as ctx:
                    # bpy.context is read at each step, inside that step's context override
                    self.steps = self.apply(self, ctx, self.value) or iter(())
                status.stage, status.progress = "Scene", max(status.progress, 0.99)
            elif kind == "rest":
                self._start_prebuild(event[1])
            elif kind == "cancelled":
                self._finish("cancelled", "Cancelled: the scene was not changed")
            elif kind == "error":
                self._finish("error", event[1])
            elif kind == "fatal":
                self._finish("error", preferences.torch_missing_message()
                             if event[1] == "torch" else str(event[1]))
        if self.prebuild is not None and self.steps is None and self.outcome is None:
            try:
                if scene.run_steps(self.prebuild, budget_s):
                    self.prebuild = None
            except (ReferenceError, RuntimeError):   # its data went (an undo): build later
                self.prebuild, self.prebuilt = None, None
        if self.steps is not None and self.outcome is None:
            with _context_override(self.scene_name):
                done = scene.run_steps(self.steps, budget_s)
            if done:
                self._finish("finished", self.finish_message(self))
        if self.outcome is None and status.stage == LOADING and not self.loading():
            status.stage = "Starting"
        # redraw on a new stage or outcome, and for progress at most every REDRAW_EVERY_S
        shown = (status.stage, self.outcome, self.steps is None)
        now = time.perf_counter()
        if shown != getattr(self, "_shown", None) or (
                round(status.progress, 2) != getattr(self, "_shown_progress", None)
                and now - getattr(self, "_shown_at", 0.0) >= REDRAW_EVERY_S):
            self._shown, self._shown_progress, self._shown_at = \
                shown, round(status.progress, 2), now
            _redraw()
        return self.outcome is not None

    def _start_prebuild(self, rest):
        """Build the skinned body mesh outside the scene while the core runs (its faces and
        weights do not depend on the fit), when the scene has no body to reuse."""
        sc = bpy.data.scenes.get(self.scene_name)
        if self.apply is not apply_pose_payload or sc is None or \
                scene.existing_body(sc.sketch2pose.body) is not None:
            return
        self.prebuilt = scene.body_mesh_steps(None, rest, None)
        self.prebuild = self._prebuild_steps()

    def _prebuild_steps(self):
        for obj in self.prebuilt:
            if obj is not None:
                self.prebuilt_name = obj.name
            yield
        req = self.request
        if req is not None and req.image_name is None and req.image_pixels is None and \
                os.path.isfile(req.image_path):          # the sketch, read by Blender
            yield                                        # the first load sets up colour
            existing = {im.name for im in bpy.data.images}   # management: a slice of its own
            image = bpy.data.images.load(req.image_path, check_existing=True)
            self.prebuilt_image = image.name
            self.image_is_new = image.name not in existing

    def _prebuilt_name(self, obj):
        self.prebuilt_name = obj.name if obj is not None else self.prebuilt_name
        return obj

    def prebuilt_body(self):
        """The body object built while the core ran, or None."""
        if self.prebuild is not None or not self.prebuilt_name:
            return None
        obj = bpy.data.objects.get(self.prebuilt_name)
        return obj if obj is not None and obj.get(scene.PROP_BODY_WEIGHTS) else None

    def _drop_prebuilt(self):
        """Remove a prebuilt body that did not go into the scene (cancel, error)."""
        self.prebuild = None
        obj = bpy.data.objects.get(self.prebuilt_name) if self.prebuilt_name else None
        if obj is not None and obj.users == 0:
            mesh = obj.data
            bpy.data.objects.remove(obj)
            if mesh is not None and mesh.users == 0:
                bpy.data.meshes.remove(mesh)
        self.prebuilt_name = None
        image = bpy.data.images.get(self.prebuilt_image) if self.prebuilt_image else None
        if image is not None and self.image_is_new and image.users == 0:
            bpy.data.images.remove(image)
        self.prebuilt_image = None

    def _finish(self, outcome, message):
        self.outcome, self.message = outcome, message
        if outcome != "finished":
            try:
                self._drop_prebuilt()
            except ReferenceError:
                pass
        if getattr(self, "_switch_interval", None):
            sys.setswitchinterval(self._switch_interval)
        status = _status()
        status.running = False
        status.stage = "" if outcome != "finished" else "Done"
        status.progress = 1.0 if outcome == "finished" else 0.0
        status.message = message
        status.message_is_error = outcome == "error"
        # undo_message None: the job's operator waits for it and pushes the step itself
        # a blocking run (a script, the batch) pushes none: its caller owns the undo
        if outcome == "finished" and not self.blocking and self.undo_message:
            with _context_override(self.scene_name):
                try:
                    bpy.ops.ed.undo_push(message=self.undo_message)
                except RuntimeError:
                    pass
        print(f"Sketch2Pose: {message}")

    def run_blocking(self, proc: worker.WorkerProcess | None = None) -> bool:
        """Do the whole job before returning: in this thread, or in ``proc`` (waited for)."""
        self.blocking = True
        if proc is None:
            self._import_in_process()
            self.work()
        else:
            self.start_process(proc)
        while not self.pump(budget_s=None):
            self.wait(0.02)
        return self.outcome == "finished"

    def wait(self, timeout=0.02) -> None:
        """Give the core time to get on (the job's thread, or a short sleep)."""
        if self.thread is not None:
            self.thread.join(timeout)
        else:
            time.sleep(timeout)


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
    """Redraw the panels and put the progress in the status bar of every window.

    Only the sidebars are tagged, not the 3D views: a viewport redraw costs far more than a
    panel (seconds with software OpenGL), and progress does not change what it shows."""
    wm = bpy.context.window_manager
    status = wm.sketch2pose_job
    text = None
    if status.running:
        text = f"Sketch2Pose: {status.stage}" + (
            "" if status.stage == LOADING else f" {status.progress * 100:.0f}%")
    for win in getattr(wm, "windows", []):
        for area in win.screen.areas:
            if area.type == "VIEW_3D":
                for region in area.regions:
                    if region.type == "UI":
                        region.tag_redraw()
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


def start_job(job: PoseJob, execution="AUTO", timer=True) -> bool:
    """Run ``job`` as ``execution`` says (see the module docstring). Returns True when it is
    over (BLOCKING), False when it runs on (its timer pumps it; ``timer=False``: the caller
    calls ``pump_job``, as a modal operator does). Raises InputError when the
    core cannot be imported in-process."""
    global _JOB
    status = _status()
    status.running, status.progress = True, 0.0
    status.message, status.message_is_error = "", False
    status.stage = "Starting"
    if execution == "AUTO":
        execution = "BLOCKING" if bpy.app.background else "PROCESS"
    proc = None
    if execution in ("PROCESS", "BLOCKING"):
        python, _ = worker.worker_python()
        in_process = execution == "BLOCKING" and (python is None or _same_python(python))
        proc = None if in_process else worker_process()
        if proc is None and execution == "PROCESS":
            execution = "THREAD"                 # no Python for a worker: a thread
    try:
        if execution == "BLOCKING":
            job.run_blocking(proc)
            return True
        if execution == "THREAD":
            job.start_thread()
        else:
            job.start_process(proc)
            if job.loading():
                status.stage = LOADING
    except BaseException:
        status.running, status.stage = False, ""
        raise
    _JOB = job
    _redraw()
    if timer:
        bpy.app.timers.register(pump_job, first_interval=PUMP_INTERVAL_S)
    return False


def stop_job():
    """Cancel the running job, stop its timer and the worker process (add-on unregister)."""
    global _JOB
    if _JOB is not None:
        _JOB.cancel_event.set()
        if _JOB.worker is not None and _JOB.job_id is not None:
            _JOB.worker.cancel(_JOB.job_id)
        if getattr(_JOB, "_switch_interval", None):
            sys.setswitchinterval(_JOB._switch_interval)
        _JOB = None
        try:
            status = _status()
            status.running, status.stage, status.progress = False, "", 0.0
        except AttributeError:
            pass
    if bpy.app.timers.is_registered(pump_job):
        bpy.app.timers.unregister(pump_job)
    if bpy.app.timers.is_registered(_prewarm):
        bpy.app.timers.unregister(_prewarm)
    stop_worker()


# ---------------------------------------------------------------------------------- operators
class SKETCH2POSE_OT_pose_from_sketch(bpy.types.Operator):
    """Estimate the 3D pose of the character drawn in the sketch and pose the SMPL-X armature"""
    bl_idname = "sketch2pose.pose_from_sketch"
    bl_label = "Pose from Sketch"
    bl_options = {"REGISTER"}      # the undo step is pushed when the result is in the scene

    execution: EnumProperty(
        name="Execution", options={"HIDDEN", "SKIP_SAVE"},
        items=[("AUTO", "Auto", "Worker process in the UI, blocking in background mode"),
               ("PROCESS", "Process", "The worker process (tests pump it themselves)"),
               ("THREAD", "Thread", "A thread of Blender's Python (tests pump it themselves)"),
               ("BLOCKING", "Blocking", "Run to the end before returning")],
        default="AUTO")

    @classmethod
    def poll(cls, context):
        if _JOB is not None:
            cls.poll_message_set("A sketch is being posed")
            return False
        return context.scene is not None

    def execute(self, context):
        status = _status()
        try:
            request = make_request(context)
            job = PoseJob(request, context.scene.name)
            over = start_job(job, self.execution)
        except (InputError, ValueError, OSError, ImportError) as e:
            message = str(e)
            if isinstance(e, ImportError):
                message = (f"missing Python package {e.name or ''}: reinstall the extension "
                           "or see the add-on preferences")
            status.message, status.message_is_error = message, True
            self.report({"ERROR"}, message)
            return {"CANCELLED"}
        if not over:
            return {"FINISHED"}
        if job.outcome == "finished":
            self.report({"INFO"}, job.message)
            return {"FINISHED"}
        self.report({"ERROR"} if job.outcome == "error" else {"WARNING"}, job.message)
        return {"CANCELLED"}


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


def _unwritable(path):
    """Why ``path`` cannot be written (its folder is missing, a file, or read-only), or None."""
    folder = os.path.dirname(os.path.abspath(path)) or "."
    probe = folder
    while not os.path.exists(probe) and os.path.dirname(probe) != probe:
        probe = os.path.dirname(probe)                   # the first part that exists
    if not os.path.isdir(probe):
        return f"{probe} is a file, not a folder"
    if not os.access(probe, os.W_OK):
        return f"{probe} is not writable"
    if os.path.isdir(path):
        return "it is a folder"
    return None


class _ResultOperator:
    def execute(self, context):
        """An export: ``self.export`` when the path can be written, else a one-line message."""
        why = _unwritable(self.filepath)
        if why is None:
            try:
                return self.export(context)
            except (OSError, RuntimeError) as e:
                why = " ".join(str(getattr(e, "strerror", None) or e).split())[:200]
        self.report({"ERROR"}, f"cannot write {self.filepath}: {why}")
        return {"CANCELLED"}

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

    def export(self, context):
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

    def export(self, context):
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

    def export(self, context):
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
