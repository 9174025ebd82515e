"""The worker process: where the panel's jobs run their core calls (``calls.py``), no bpy.

Blender's main thread runs the UI and every Python callback; a core run on a thread of the same
process would share its interpreter lock, and importing torch, onnxruntime, OpenCV and scipy
there holds the lock (and the import lock) for seconds. So in the UI the core runs in a worker
process: ``python -m <add-on>.worker`` with the checkout's ``.venv`` Python when the add-on sits
in a checkout that has one (the environment the tests and the command line use; Debian's
Blender keeps its own older numpy first on its path, which today's scipy refuses), otherwise
Blender's own Python with Blender's ``sys.path``. It imports and warms up the core once, then
serves calls: each call is a bpy-free function of ``calls`` (``calls.run_pose``,
``calls.flip_depth`` ...), sent by its name with keyword arguments and called with
``progress`` and ``cancel``; its progress, result or one-line error come back as messages.

Messages are length-prefixed pickles both ways (stdin / a private copy of stdout; what the
core prints goes to stderr, forwarded to Blender's console). NumPy arrays travel as raw bytes,
so the two ends may have different numpy versions, and classes of the add-on are named
relative to the package, so the two ends may import it under different names (an extension is
``bl_ext.<repo>.<name>`` in Blender and ``<name>`` in the worker).

This module imports only the standard library and numpy at its top: Blender imports it.
"""
from __future__ import annotations

import importlib
import io
import os
import pickle
import queue
import struct
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

import numpy as np

PACKAGE = __package__ or "sketch2pose_addon"
ADDON_DIR = Path(__file__).resolve().parent
PROGRESS_EVERY_S = 0.05      # the worker sends at most one progress message this often
WARM_SKETCH = ADDON_DIR / "examples" / "char1.png"   # posed once while the worker warms up
READY_TIMEOUT_S = 600        # a worker that neither starts nor fails in this time is stopped


# ---------------------------------------------------------------------------------- calls
def call(fn, kwargs: dict, progress=None, cancel=None):
    """Run one job's core function ``fn`` (a function of ``calls``) in this process."""
    return fn(**kwargs, progress=progress, cancel=cancel)


# ---------------------------------------------------------------------------------- warm-up
WARM_MODULES = {
    "networks": ("cv2", "onnxruntime", "{core}.keypoints"),
    "contacts": ("scipy.spatial", "scipy.sparse.csgraph", "trimesh", "trimesh.ray",
                 "{core}.contacts", "{core}.self_contact"),
    "fit": ("{core}.prior", "{core}.rough_fit", "{core}.final_fit", "{core}.joints_file"),
}


def warm_up(part: str) -> None:
    """Import what a run would import lazily, and run one optimizer step (torch.optim's
    first step imports torch._dynamo, seconds)."""
    import torch
    if part == "fit":
        p = torch.zeros(1, requires_grad=True)
        opt = torch.optim.Adam([p], lr=1e-3)
        (p * 2).sum().backward()
        opt.step()
    for name in WARM_MODULES[part]:
        try:
            importlib.import_module(name.format(core=PACKAGE + ".core"))
        except ImportError:
            pass


def _warm_worker(request_came: threading.Event) -> dict:
    """The worker's start: everything a run needs, loaded before the first request. The warm-up
    pose is left out, or stopped, once ``request_came`` is set: a press that comes while the
    worker starts waits for the imports, not for the example's pose as well."""
    t0 = time.perf_counter()
    sys.modules.setdefault("triton", None)     # see jobs.import_core
    from . import calls
    try:
        import torch  # noqa: F401
    except ImportError:
        return {"fatal": "torch"}
    from .core import pipeline
    for part in ("fit", "networks", "contacts"):
        warm_up(part)
    try:
        from .core.keypoints import SketchNetworks
        SketchNetworks.shared()                # the ONNX session
    except Exception:   # no networks installed: a joints file still works
        pass
    for get in (pipeline.get_lifter, pipeline.get_prior):
        get()
    try:
        calls.rest_body(os.environ.get("SKETCH2POSE_BODY") or None, None)
    except Exception:   # a broken user body file is reported by the first run
        pass
    t_fit = time.perf_counter()
    warm_pose = "skipped: a request came first"
    if not request_came.is_set():
        try:
            # one whole pose of the bundled drawing: the first run of each network, loss and
            # optimizer step costs more than the next (allocations, kernel choices), and the
            # artist's first press should not pay for it
            pipeline.pose_from_image(str(WARM_SKETCH), cancel=request_came)
            warm_pose = "done"
        except Exception as e:   # no networks, no example, or stopped for a request
            warm_pose = ("stopped: a request came" if request_came.is_set()
                         else f"failed: {type(e).__name__}")
    return {"warm_up_s": round(time.perf_counter() - t0, 2),
            "warm_fit_s": round(time.perf_counter() - t_fit, 2), "warm_pose": warm_pose,
            "pid": os.getpid(), "python": sys.executable, "rss_mb": resident_mb()}


def resident_mb(pid="self"):
    """The resident memory of a process in MB (Linux ``/proc``; None elsewhere)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            kb = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
    except (OSError, StopIteration, ValueError):
        return None
    return round(kb / 1024, 1)


# ---------------------------------------------------------------------------------- messages
def _array(dtype, shape, data):
    return np.frombuffer(data, np.dtype(dtype)).reshape(shape).copy()


def _scalar(dtype, data):
    return np.frombuffer(data, np.dtype(dtype))[0]


class _Pickler(pickle.Pickler):
    def reducer_override(self, obj):
        if type(obj) is np.ndarray and not obj.dtype.hasobject:
            return _array, (obj.dtype.str, obj.shape, np.ascontiguousarray(obj).tobytes())
        if isinstance(obj, np.generic) and not isinstance(obj, np.object_):
            return _scalar, (obj.dtype.str, obj.tobytes())
        return NotImplemented


class _Unpickler(pickle.Unpickler):
    def __init__(self, file, other_package):
        super().__init__(file)
        self.other = other_package

    def find_class(self, module, name):
        if module == self.other or module.startswith(self.other + "."):
            module = PACKAGE + module[len(self.other):]
        return super().find_class(module, name)


def _dumps(obj) -> bytes:
    buf = io.BytesIO()
    _Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return buf.getvalue()


class Channel:
    """Length-prefixed pickles over a pair of byte streams."""

    def __init__(self, rfile, wfile, other_package):
        self.rfile, self.wfile, self.other = rfile, wfile, other_package
        self.lock = threading.Lock()

    def send(self, obj) -> None:
        data = _dumps(obj)
        with self.lock:
            self.wfile.write(struct.pack("<Q", len(data)) + data)
            self.wfile.flush()

    def recv(self):
        """The next message, or None at the end of the stream."""
        head = self._read(8)
        if head is None:
            return None
        data = self._read(struct.unpack("<Q", head)[0])
        if data is None:
            return None
        return _Unpickler(io.BytesIO(data), self.other).load()

    def _read(self, n):
        parts, got = [], 0
        while got < n:
            chunk = self.rfile.read(n - got)
            if not chunk:
                return None
            parts.append(chunk)
            got += len(chunk)
        return b"".join(parts)


# ---------------------------------------------------------------------------------- the worker
def serve(parent_package: str) -> None:
    """The worker process: warm up, then run the calls sent on stdin until it closes."""
    from .core.errors import Cancelled, InputError
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)                              # prints of the core go to the console
    chan = Channel(sys.stdin.buffer, out, parent_package)
    jobs, cancels = queue.Queue(), {}
    request_came = threading.Event()           # stops the warm-up pose (_warm_worker)

    def read():
        while True:
            try:
                msg = chan.recv()
            except Exception:    # a message that does not unpickle: Blender is told the exit
                traceback.print_exc()
                sys.stderr.flush()
                os._exit(1)
            if msg is None or msg[0] == "stop":
                # Blender quits, the add-on is disabled, or Blender is gone (the end of the
                # pipe): end now, even while warming up or in a call (its result is unwanted)
                sys.stderr.flush()
                os._exit(0)
            if msg[0] == "run":
                cancels[msg[1]] = threading.Event()
                jobs.put(msg)
                request_came.set()
            elif msg[0] == "cancel" and msg[1] in cancels:
                cancels[msg[1]].set()
    threading.Thread(target=read, name="sketch2pose-requests", daemon=True).start()

    try:
        info = _warm_worker(request_came)
    except Exception as e:     # a broken install: every call gets the reason
        traceback.print_exc()
        info = {"error": f"the pose core could not be loaded ({type(e).__name__}: {e})"}
    chan.send(("ready", info))
    while True:
        msg = jobs.get()
        _, job_id, fn, kwargs = msg
        cancel = cancels[job_id]
        if "fatal" in info:
            chan.send(("fatal", job_id, info["fatal"]))
            continue
        if "error" in info:
            chan.send(("error", job_id, info["error"]))
            continue
        last = [None, 0.0]

        def progress(stage, fraction, job_id=job_id, last=last):
            now = time.perf_counter()
            if stage != last[0] or now - last[1] >= PROGRESS_EVERY_S:
                last[0], last[1] = stage, now
                chan.send(("progress", job_id, stage, float(fraction)))
        try:
            value = call(fn, kwargs, progress, cancel)
            if cancel.is_set():
                raise Cancelled()
            chan.send(("result", job_id, value))
        except Cancelled:
            chan.send(("cancelled", job_id))
        except InputError as e:
            chan.send(("error", job_id, str(e)))
        except Exception as e:     # a bug: report it, keep serving
            traceback.print_exc()
            chan.send(("error", job_id, f"{type(e).__name__}: {e}"))
        finally:
            cancels.pop(job_id, None)


# ---------------------------------------------------------------------------------- client
def worker_python():
    """The interpreter for the worker: the checkout's .venv Python, else Blender's own Python
    (when it is a Python executable), else None (the job then runs on a thread)."""
    checkout = ADDON_DIR.parent
    for venv in (checkout / ".venv" / "bin" / "python", checkout / ".venv" / "Scripts"
                 / "python.exe"):
        if venv.is_file():
            return str(venv), [str(checkout)]
    exe = sys.executable or ""
    if os.path.isfile(exe) and Path(exe).name.lower().startswith("python"):
        return exe, [str(ADDON_DIR.parent)] + [p for p in sys.path if p and os.path.isdir(p)]
    return None, []


class WorkerProcess:
    """Blender's handle on the worker process: start it, send calls, route what comes back
    to each job's queue (a reader thread that sleeps in ``read`` between messages)."""

    def __init__(self, python: str, path: list, threads: int = 0, extra_path=()):
        self.python = python
        self.path = list(path) + [p for p in extra_path if p and p not in path]
        self.threads = threads
        self.proc = None
        self.chan = None
        self.sinks = {}                  # job id -> queue.Queue of the job's events
        self.lock = threading.Lock()
        self.ready = threading.Event()
        self.info = {}
        self.stderr_tail = []
        self.exit_message = None
        self._next_id = 0

    def start(self) -> "WorkerProcess":
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONHOME", "PYTHONPATH")}
        env["PYTHONPATH"] = os.pathsep.join(self.path)
        env["PYTHONUNBUFFERED"] = "1"
        if self.threads > 0:
            env["OMP_NUM_THREADS"] = env["MKL_NUM_THREADS"] = str(self.threads)
        module = f"{ADDON_DIR.name}.worker"
        self.proc = subprocess.Popen(
            [self.python, "-m", module, "--parent-package", PACKAGE],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            env=env, cwd=str(ADDON_DIR.parent), close_fds=True)
        self.chan = Channel(self.proc.stdout, self.proc.stdin, ADDON_DIR.name)
        threading.Thread(target=self._read, name="sketch2pose-worker-out", daemon=True).start()
        threading.Thread(target=self._stderr, name="sketch2pose-worker-err",
                         daemon=True).start()
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None and self.exit_message is None

    def submit(self, fn, kwargs: dict, sink: queue.Queue) -> int:
        """Send the call ``fn(**kwargs)`` (a function of ``calls``, pickled by its name);
        its events go to ``sink``."""
        with self.lock:
            self._next_id += 1
            job_id = self._next_id
            if self.exit_message is not None:
                sink.put(("error", self.exit_message))
                return job_id
            self.sinks[job_id] = sink
        try:
            self.chan.send(("run", job_id, fn, kwargs))
        except (OSError, ValueError):
            self._fail(self._exit_text())
        return job_id

    def cancel(self, job_id: int) -> None:
        try:
            self.chan.send(("cancel", job_id))
        except (OSError, ValueError, AttributeError):
            pass

    def stop(self, timeout=2.0) -> None:
        """Ask the worker to end (it does at once, a running call dropped), and wait for it;
        kill it when it does not end within ``timeout`` seconds."""
        if self.proc is None:
            return
        try:
            self.chan.send(("stop",))
            self.proc.stdin.close()
        except (OSError, ValueError):
            pass
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout)

    # reader threads ---------------------------------------------------------------
    def _read(self):
        while True:
            try:
                msg = self.chan.recv()
            except Exception as e:     # a message that does not unpickle: stop cleanly
                traceback.print_exc()
                msg = None
                self.stderr_tail.append(f"unreadable message from the worker ({e})")
            if msg is None:
                try:
                    self.proc.wait(5)
                except subprocess.TimeoutExpired:
                    pass
                self._fail(self._exit_text())
                return
            kind = msg[0]
            if kind == "ready":
                self.info = msg[1]
                self.ready.set()
                continue
            with self.lock:
                sink = self.sinks.get(msg[1])
                if kind in ("result", "cancelled", "error", "fatal"):
                    self.sinks.pop(msg[1], None)
            if sink is not None:
                sink.put((kind,) + tuple(msg[2:]))

    def _stderr(self):
        for line in iter(self.proc.stderr.readline, b""):
            text = line.decode("utf-8", "replace")
            sys.stderr.write(text)
            self.stderr_tail = (self.stderr_tail + [text.rstrip()])[-20:]

    def _exit_text(self):
        code = self.proc.poll() if self.proc is not None else None
        last = next((ln for ln in reversed(self.stderr_tail) if ln.strip()), "")
        return (f"the Sketch2Pose worker process stopped (exit code {code})"
                + (f": {last.strip()[:200]}" if last else "") + "; see the console")

    def _fail(self, message):
        with self.lock:
            self.exit_message = message
            sinks, self.sinks = list(self.sinks.values()), {}
        self.ready.set()
        for sink in sinks:
            sink.put(("error", message))


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parent = argv[argv.index("--parent-package") + 1] if "--parent-package" in argv \
        else PACKAGE
    serve(parent)
    sys.stderr.flush()
    os._exit(0)      # not through interpreter shutdown: the request reader sleeps in stdin


if __name__ == "__main__":
    # run as the package's module, not as __main__: what it pickles names worker.<class>
    sys.exit(importlib.import_module(f"{__package__}.worker").main())
