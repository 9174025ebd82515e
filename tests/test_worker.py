"""The worker process the panel's jobs run in (``jobs`` and ``worker``), through the bpy
module: calls sent to it as functions, its start in the background, its restart after it
died, and its end with the add-on or with Blender."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import bpy
import pytest

import sketch2pose_addon as addon
from sketch2pose_addon import calls, correction_operators, jobs, properties, worker
from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES

ROOT = Path(__file__).resolve().parent.parent
SKETCH = ROOT / "sketch2pose_addon" / "examples" / "char1.png"


@pytest.fixture(scope="module")
def joints_file(tmp_path_factory):
    ann = json.loads((ROOT / "sketch2pose_addon" / "examples" / "char1.annotation.json")
                     .read_text())["keypoints"]
    kp = {n: list(ann[n]) + [1.0] for n in KEYPOINT_NAMES if n in ann and not n.endswith("_toe")}
    path = tmp_path_factory.mktemp("joints") / "char1_joints.json"
    path.write_text(json.dumps({"keypoints": kp}))
    return path


@pytest.fixture
def scene_with_sketch(registered, joints_file):
    s = bpy.context.scene.sketch2pose
    s.image_source, s.image_path, s.keypoints_path = "FILE", str(SKETCH), str(joints_file)
    yield s
    jobs.stop_worker()


def _run(job=None, timeout=300):
    """Pump the running job to its end, as the add-on's timer does in a window."""
    job = job or jobs.current_job()
    t0 = time.perf_counter()
    while jobs.pump_job() is not None:
        assert time.perf_counter() - t0 < timeout, "the job did not end"
        time.sleep(0.02)
    return job


def _pose_in_worker():
    assert bpy.ops.sketch2pose.pose_from_sketch(execution="PROCESS") == {"FINISHED"}
    job = jobs.current_job()
    assert job.worker is not None and job.worker is jobs._WORKER
    return _run(job)


def test_pose_and_correction_calls_run_in_the_worker(scene_with_sketch):
    """Pose from Sketch and a correction, each sent to the worker process as its function of
    ``calls``: the result goes into the scene as in-process."""
    job = _pose_in_worker()
    assert job.outcome == "finished", job.message
    assert job.call is calls.run_pose and job.worker.proc.pid != os.getpid()
    arm = scene_with_sketch.armature
    before = arm["sketch2pose_result"]
    fix = jobs.Job(bpy.context.scene.name, calls.flip_facing,
                   dict(text=before, options=properties.fit_options(bpy.context), pins={}),
                   apply=correction_operators._apply, message=lambda j: j.value["message"],
                   undo_message=None)
    assert jobs.start_job(fix, "PROCESS", timer=False) is False
    _run(fix)
    assert fix.outcome == "finished" and fix.message.startswith("Facing"), fix.message
    assert scene_with_sketch.armature["sketch2pose_result"] != before


def test_the_worker_starts_without_waiting_for_it(scene_with_sketch):
    """Starting the worker (what the add-on's timer does in a window when the add-on is
    enabled or the panel first drawn; background mode starts none by itself) returns at once;
    the worker loads the core on its own and then idles."""
    jobs.stop_worker()
    jobs.prewarm()
    assert jobs._WORKER is None and not bpy.app.timers.is_registered(jobs._prewarm)
    t0 = time.perf_counter()
    jobs.worker_process()
    took = time.perf_counter() - t0
    proc = jobs._WORKER
    assert proc is not None and proc.alive()
    assert took < 0.5 and not proc.ready.is_set(), took       # loading goes on without us
    assert proc.ready.wait(300) and "error" not in proc.info, proc.info
    assert proc.info["warm_up_s"] > took and proc.info["rss_mb"] > 100
    assert proc.info["warm_pose"] == "done"           # nobody pressed: the example was posed


def test_a_press_while_the_worker_starts_does_not_wait_for_its_warm_up_pose(scene_with_sketch):
    """A press while the worker is still loading is answered after the imports: the warm-up's
    pose of the bundled example is left out (or stopped) for it."""
    jobs.stop_worker()
    proc = jobs.worker_process()
    assert not proc.ready.is_set()
    job = _pose_in_worker()
    assert job.worker is proc and job.outcome == "finished", job.message
    assert proc.info["warm_pose"].startswith(("skipped", "stopped")), proc.info


def test_a_dead_worker_is_started_again_on_the_next_press_with_a_message(scene_with_sketch):
    first = jobs.worker_process()
    assert first.ready.wait(300)
    os.kill(first.proc.pid, signal.SIGKILL)                   # it crashed, or was killed
    first.proc.wait(10)
    t0 = time.perf_counter()
    while first.alive() and time.perf_counter() - t0 < 10:   # its reader sees the end
        time.sleep(0.01)
    job = _pose_in_worker()
    assert job.outcome == "finished", job.message
    assert job.worker is not first and job.worker.proc.pid != first.proc.pid
    assert "had stopped (exit code -9) and was started again" in job.message, job.message
    assert bpy.context.window_manager.sketch2pose_job.message == job.message
    job = _pose_in_worker()                                   # said once, not every time
    assert job.outcome == "finished" and "started again" not in job.message, job.message


def test_the_worker_stops_with_the_add_on(scene_with_sketch):
    proc = jobs.worker_process()
    addon.unregister()
    try:
        assert proc.proc.poll() is not None and jobs._WORKER is None
    finally:
        addon.register()


def test_the_worker_ends_when_blender_is_gone_even_while_loading():
    """The end of its input (Blender quit or crashed) ends the worker at once, also in the
    middle of its warm-up."""
    python, path = worker.worker_python()
    proc = worker.WorkerProcess(python, path, threads=1).start()
    time.sleep(0.5)
    assert proc.proc.poll() is None and not proc.ready.is_set()
    proc.proc.stdin.close()
    t0 = time.perf_counter()
    proc.proc.wait(10)
    assert proc.proc.returncode == 0 and time.perf_counter() - t0 < 5


def test_blender_quitting_stops_the_worker(tmp_path):
    """A Blender that quits (here the bpy module in a process of its own, the add-on
    registered and its worker running) leaves no worker behind."""
    code = ("import bpy, sketch2pose_addon as a; a.register(); "
            "from sketch2pose_addon import jobs; w = jobs.worker_process(); "
            "print('PID', w.proc.pid, flush=True)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=300)
    pid = int(next(ln.split()[1] for ln in out.stdout.splitlines() if ln.startswith("PID")))
    t0 = time.perf_counter()
    while Path(f"/proc/{pid}").exists() and time.perf_counter() - t0 < 10:
        time.sleep(0.05)
    assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(
        f"/proc/{pid}/status").read_text().lower()
