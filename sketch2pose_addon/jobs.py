"""The job engine and the worker process's lifecycle: a core call off Blender's main thread,
then its result into the scene.

A job (``Job``) runs a bpy-free function of ``calls`` off the main thread and then puts its
result into the scene from a ``bpy.app.timers`` callback on the main thread (``pump_job``):
the callback drains the job's event queue (progress, result, error), shows the progress, and
runs the scene update in a few slices of at most ``APPLY_BUDGET_S`` each, then pushes one undo
step for all of it. The operators make the jobs: ``pose_operators`` (Pose from Sketch,
``PoseJob``), ``correction_operators`` (the re-solves).

Where the core runs (``execution``):

- ``PROCESS``: the worker process (``worker.py``), the default in the UI. Nothing heavy is
  imported into Blender, and the fit never competes with the UI for the interpreter lock. The
  worker starts when the add-on is enabled (``start_worker``; or when the panel is first
  drawn, ``prewarm``) and loads the core on its own, so the first press finds it ready; a
  press before that returns at once with "Loading…". It stops with the add-on and with
  Blender, and one that died is started again by the next press, which says so.
- ``THREAD``: a thread of Blender's own Python, after importing the core on the main thread
  (``import_core``); tests pump it themselves.
- ``BLOCKING``: to the end before the operator returns (background mode: timers never fire
  and modal operators get no events). In background mode the core runs in-process when
  Blender's Python is the worker's Python (the bpy module in the checkout's .venv, an official
  Blender with the extension); otherwise (Debian's Blender with a checkout) in the worker
  process, waited for.
"""
from __future__ import annotations

import atexit
import os
import queue
import sys
import threading
import time
import traceback

import bpy

from . import preferences, scene, windows, worker
from .core.errors import Cancelled, InputError

PUMP_INTERVAL_S = 0.05      # timer period while the core runs
APPLY_INTERVAL_S = 0.01     # timer period while the result goes into the scene
APPLY_BUDGET_S = 0.1        # start no new slice after this much main-thread time in a tick
                            # (few ticks: each lets the viewport redraw, 1-2 s in llvmpipe)
SWITCH_INTERVAL_S = 0.0005  # the interpreter's thread switch interval while a THREAD job runs
REDRAW_EVERY_S = 0.25       # the panel's progress is redrawn at most this often
UNDO_MESSAGE = "Pose from Sketch"
PREWARM_AFTER_S = 0.2       # the worker starts this long after the add-on is enabled

_JOB = None                 # the one running job (Job) or None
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


# ---------------------------------------------------------------------------------- worker
def worker_process(context=None, start=True):
    """The worker process for this Blender session (started when ``start``), or None when
    no Python for it is found. A change of interpreter or threads restarts it, and so does a
    package folder of the add-on's own that its path lacks (folders other add-ons put on
    Blender's path later do not); so does a worker that stopped by itself (it crashed, or was
    killed), and ``take_restart_note`` then says so."""
    global _WORKER, _RESTART_NOTE
    preferences.add_site_packages(context)     # Blender's sys.path is the worker's path
    python, path = worker.worker_python()
    if python is None:
        return None
    want = worker.WorkerProcess(python, path,
                                preferences.run_threads(context or bpy.context))
    same = _WORKER is not None and (_WORKER.python, _WORKER.threads) == (
        want.python, want.threads) and set(preferences.package_folders(context)) & set(
        want.path) <= set(_WORKER.path)
    if _WORKER is not None and (not same or not _WORKER.alive()):
        if not _WORKER.alive() and start:
            code = _WORKER.proc.poll() if _WORKER.proc is not None else None
            _RESTART_NOTE = ("the worker process had stopped" + (
                f" (exit code {code})" if code is not None else "") + " and was started again")
        _WORKER.stop(timeout=1.0)
        _WORKER = None
    if _WORKER is None and start:
        _WORKER = want.start()
    return _WORKER


_RESTART_NOTE = None        # why the running worker is a new one (the last one had died)


def take_restart_note():
    """The note that the worker had died and was started again, once, or None."""
    global _RESTART_NOTE
    note, _RESTART_NOTE = _RESTART_NOTE, None
    return note


def _prewarm():
    if _JOB is None and not bpy.app.background:
        try:
            worker_process()
        except OSError:
            traceback.print_exc()
    return None


def prewarm() -> None:
    """Start the worker in the background soon (the panel, when it is first drawn), so that
    the first press finds the core loaded. Never from a draw callback directly: from a timer,
    which starts the process and returns (the worker loads the core on its own)."""
    if _WORKER is None and not bpy.app.background and \
            not bpy.app.timers.is_registered(_prewarm):
        bpy.app.timers.register(_prewarm, first_interval=PREWARM_AFTER_S, persistent=True)


def start_worker() -> None:
    """Start the worker now, in the background (the add-on is enabled: the process starts and
    this returns; it loads the core while the artist opens a file and finds the drawing); from
    a timer when this context cannot start it. None in background mode (the batch, the tests:
    their jobs start it, or run in-process)."""
    if _WORKER is not None or bpy.app.background:
        return
    try:
        worker_process()
    except Exception:     # Blender still starting (a restricted context): a moment later
        prewarm()


def stop_worker() -> None:
    global _WORKER
    if _WORKER is not None:
        _WORKER.stop(timeout=2.0)
        _WORKER = None


# when Blender's Python ends, however Blender quits (a normal quit disables the add-on first)
atexit.register(stop_worker)


def _same_python(python) -> bool:
    try:
        return os.path.samefile(python, sys.executable)
    except (OSError, TypeError):
        return False


# ---------------------------------------------------------------------------------- the job
class Job:
    """One run: a core call off the main thread, an event queue, and the main-thread pump.

    ``call`` is a bpy-free function of ``calls``, called as ``call(**kwargs, progress=...,
    cancel=...)`` where the core runs; ``apply(job, context, value)`` turns its return value
    into the scene update (a generator of slices, or None for none), and ``message(job)``
    gives the finish message. ``request`` is the pose request of a Pose from Sketch job
    (``pose_operators.PoseJob``), None for a correction.

    Nothing goes into Blender's data while the core runs: a new data-block makes every 3D
    viewport redraw, which with software OpenGL takes the cores the fit runs on (0.3-0.6 s a
    draw on 2 cores) and holds the result back while it draws. The whole scene update waits
    for the result and takes one timer tick (``APPLY_BUDGET_S``).
    """

    def __init__(self, scene_name: str, call, kwargs, apply, message,
                 undo_message=UNDO_MESSAGE, request=None):
        self.request = request
        self.scene_name = scene_name
        self.call = call
        self.kwargs = dict(kwargs)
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
        self.restart_note = None     # the worker had died and was started for this job

    # where the core runs ------------------------------------------------------------
    def work(self):
        """Run the core call in this thread (THREAD and in-process BLOCKING)."""
        def progress(stage, fraction):
            self.events.put(("progress", stage, fraction))
        try:
            value = worker.call(self.call, self.kwargs, progress, self.cancel_event)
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
            windows.job_status().stage = "Cancelling"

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
        status = windows.job_status()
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
                with windows.context_override(self.scene_name) as ctx:
                    # bpy.context is read at each step, inside that step's context override
                    self.steps = self.apply(self, ctx, self.value) or iter(())
                status.stage, status.progress = "Scene", max(status.progress, 0.99)
            elif kind in ("cancelled", "error", "fatal"):
                self._end_event(event)
        if self.steps is not None and self.outcome is None:
            with windows.context_override(self.scene_name):
                done = scene.run_steps(self.steps, budget_s)
            if done:
                self._finish("finished", self.finish_message(self))
        if self.outcome is None and status.stage == windows.LOADING and not self.loading():
            status.stage = "Starting"
        # redraw on a new stage or outcome, and for progress at most every REDRAW_EVERY_S
        shown = (status.stage, self.outcome, self.steps is None)
        now = time.perf_counter()
        if shown != getattr(self, "_shown", None) or (
                round(status.progress, 2) != getattr(self, "_shown_progress", None)
                and now - getattr(self, "_shown_at", 0.0) >= REDRAW_EVERY_S):
            self._shown, self._shown_progress, self._shown_at = \
                shown, round(status.progress, 2), now
            windows.redraw()
        return self.outcome is not None

    def _end_event(self, event):
        kind = event[0]
        if kind == "cancelled":
            self._finish("cancelled", "Cancelled: the scene was not changed")
        elif kind == "error":
            self._finish("error", event[1])
        else:                                   # "fatal": the worker has no torch
            self._finish("error", preferences.torch_missing_message()
                         if event[1] == "torch" else str(event[1]))

    def _finish(self, outcome, message):
        if self.restart_note:
            message = f"{message}; {self.restart_note}"
        self.outcome, self.message = outcome, message
        if getattr(self, "_switch_interval", None):
            sys.setswitchinterval(self._switch_interval)
        status = windows.job_status()
        status.running = False
        status.stage = "" if outcome != "finished" else "Done"
        status.progress = 1.0 if outcome == "finished" else 0.0
        status.message = message
        status.message_is_error = outcome == "error"
        # undo_message None: the job's operator waits for it and pushes the step itself
        # a blocking run (a script, the batch) pushes none: its caller owns the undo
        if outcome == "finished" and not self.blocking and self.undo_message:
            with windows.context_override(self.scene_name):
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
            windows.popup(job.message)
        return None
    return APPLY_INTERVAL_S if job.steps is not None else PUMP_INTERVAL_S


def start_job(job: Job, execution="AUTO", timer=True) -> bool:
    """Run ``job`` as ``execution`` says (see the module docstring). Returns True when it is
    over (BLOCKING), False when it runs on (its timer pumps it; ``timer=False``: the caller
    calls ``pump_job``, as a modal operator does). Raises InputError when the
    core cannot be imported in-process."""
    global _JOB
    status = windows.job_status()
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
        job.restart_note = take_restart_note()
        if job.restart_note:
            print(f"Sketch2Pose: {job.restart_note}")
    try:
        if execution == "BLOCKING":
            job.run_blocking(proc)
            return True
        if execution == "THREAD":
            job.start_thread()
        else:
            job.start_process(proc)
            if job.loading():
                status.stage = windows.LOADING
    except BaseException:
        status.running, status.stage = False, ""
        raise
    _JOB = job
    windows.redraw()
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
            status = windows.job_status()
            status.running, status.stage, status.progress = False, "", 0.0
        except AttributeError:
            pass
    if bpy.app.timers.is_registered(pump_job):
        bpy.app.timers.unregister(pump_job)
    if bpy.app.timers.is_registered(_prewarm):
        bpy.app.timers.unregister(_prewarm)
    stop_worker()

