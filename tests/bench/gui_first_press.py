"""The first press after Blender starts, timed as the artist waits, in a real Blender window.

Run by hand (Debian's Blender 3.4 as a legacy add-on, under Xvfb), the add-on enabled when
Blender starts (``--addons``), as it is for an artist who installed it:

    apt-get install -y --no-install-recommends blender xvfb libgl1-mesa-dri xauth python3-numpy
    mkdir -p /tmp/s2p_scripts/addons && ln -sfn $PWD/sketch2pose_addon /tmp/s2p_scripts/addons/
    BLENDER_USER_SCRIPTS=/tmp/s2p_scripts S2P_OUT=/tmp/s2p_first xvfb-run -a \\
        -s "-screen 0 1600x900x24" blender --factory-startup --enable-event-simulate \\
        --addons sketch2pose_addon --python tests/bench/gui_first_press.py

What the artist does, and when: Blender starts; ``S2P_PRESS_AT`` seconds after the Blender
process started (default 30: closing the splash, finding the drawing) they open the sidebar's
Sketch2Pose tab, pick the drawing (``S2P_SKETCH``; default: the bundled char1.png scaled to
768 px on its longer side, through the sketch networks) and, one second later, press Pose from
Sketch. Measured: from the press to the posed armature in the scene (``press_to_posed_s``),
next to the core's own time for this run (``core_total_s``: load + networks + fit); when the
worker process started and when it was ready (seconds after Blender's start); the worker's
resident memory (``/proc``) while it idled before the press; the load average. Writes
$S2P_OUT/gui_first_press.json and prints it, then quits Blender (and checks that the worker
ended with it: ``worker_left_after_quit`` in the printed line, from an atexit hook).
"""
import json
import os
import sys
import time
from pathlib import Path

import bpy

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gui_common import (char1_sketch, click_sidebar_tab, close_splash, view3d,  # noqa: E402
                        watch_draws)

OUT = Path(os.environ.get("S2P_OUT", "/tmp/s2p_first"))
OUT.mkdir(parents=True, exist_ok=True)
PRESS_AT_S = float(os.environ.get("S2P_PRESS_AT", "30"))
report = {"blender": bpy.app.version_string, "press_at_s": PRESS_AT_S}


def since_start(pid="self") -> float:
    """Seconds since this Blender process (or process ``pid``) started (Linux /proc)."""
    ticks = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
    uptime = float(Path("/proc/uptime").read_text().split()[0])
    return uptime - ticks / os.sysconf("SC_CLK_TCK")


def sketch_768() -> Path:
    if os.environ.get("S2P_SKETCH"):
        return Path(os.environ["S2P_SKETCH"])
    return char1_sketch(OUT, 768)


def rss_mb(pid):
    try:
        line = next(ln for ln in Path(f"/proc/{pid}/status").read_text().splitlines()
                    if ln.startswith("VmRSS:"))
        return round(int(line.split()[1]) / 1024, 1)
    except (OSError, StopIteration):
        return None


def worker():
    """The add-on's worker process handle, or None (it may not have started yet)."""
    from sketch2pose_addon import jobs
    return getattr(jobs, "_WORKER", None)


def finish():
    report["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    (OUT / "gui_first_press.json").write_text(json.dumps(report, indent=1))
    w = worker()
    pid = w.proc.pid if w is not None and w.proc is not None else None

    def left():            # after Blender's Python has stopped the add-on at quit
        alive = pid is not None and Path(f"/proc/{pid}").exists() and "zombie" not in \
            Path(f"/proc/{pid}/status").read_text().lower()
        print("GUI FIRST PRESS worker_left_after_quit", alive, flush=True)
    import atexit
    atexit.register(left)
    print("GUI FIRST PRESS", json.dumps(report), flush=True)
    bpy.ops.wm.quit_blender()


class FirstPress:
    def __init__(self):
        self.state = "splash"
        self.seen = {}

    def watch_worker(self):
        w = worker()
        if w is not None and "worker_started_s" not in self.seen:
            self.seen["worker_started_s"] = round(since_start() - since_start(w.proc.pid), 2)
        if w is not None and w.ready.is_set() and "worker_ready_s" not in self.seen:
            self.seen["worker_ready_s"] = round(since_start(), 2)
            report["worker_info"] = dict(w.info)

    def wrap_pump(self):
        """Log each call of the add-on's timer from the press on: (seconds after the press,
        its main-thread time, what the job was doing: waiting, building the body while the
        core runs, or putting the result into the scene)."""
        from sketch2pose_addon import jobs
        inner, self.pumps = jobs.pump_job, []

        def pump_job():
            job = jobs.current_job()
            what = "scene" if getattr(job, "steps", None) is not None else \
                "prebuild" if getattr(job, "prebuild", None) is not None else "wait"
            t0 = time.perf_counter()
            try:
                return inner()
            finally:
                if what != "wait" or getattr(job, "steps", None) is not None:
                    self.pumps.append((round(t0 - self.t_press, 3),
                                       round(time.perf_counter() - t0, 3), what))
        jobs.pump_job = pump_job

    def step(self):
        self.watch_worker()
        win, area, region = view3d()
        s = bpy.context.scene.sketch2pose
        if self.state == "splash":
            close_splash(win, area)
            report["sketch"] = str(sketch_768())
            self.state = "wait"
            return 0.1
        if self.state == "wait":
            if since_start() < PRESS_AT_S - 1.0:
                return 0.05
            w = worker()
            report["worker_rss_mb_before_tab"] = rss_mb(w.proc.pid) if w is not None else None
            report["worker_ready_before_tab"] = bool(w is not None and w.ready.is_set())
            click_sidebar_tab(win, area, os.environ.get("S2P_TAB_Y"))
            s.image_source, s.image_path, s.keypoints_path = "FILE", report["sketch"], ""
            report["tab_opened_s"] = round(since_start(), 2)
            self.state = "press"
            return 1.0
        if self.state == "press":
            report["load_average_press"] = [round(x, 2) for x in os.getloadavg()]
            self.wrap_pump()
            self.draws = []
            watch_draws(self.draws)
            with bpy.context.temp_override(window=win, area=area, region=region):
                self.t_press = time.perf_counter()
                report["pressed_s"] = round(since_start(), 2)
                r = bpy.ops.sketch2pose.pose_from_sketch("INVOKE_DEFAULT")
            report["press_s"] = round(time.perf_counter() - self.t_press, 3)
            from sketch2pose_addon import jobs
            self.job = jobs.current_job()
            report["operator"] = sorted(r)
            report["stage_after_press"] = bpy.context.window_manager.sketch2pose_job.stage
            self.state = "running"
            return 0.01
        if self.state == "running":
            from sketch2pose_addon import jobs
            if jobs.current_job() is not None:
                return 0.01
            report["press_to_posed_s"] = round(time.perf_counter() - self.t_press, 3)
            status = bpy.context.window_manager.sketch2pose_job
            report["message"] = status.message
            from sketch2pose_addon import scene
            res = scene.result_from_prop(s.armature) if s.armature is not None else None
            report["core_timings_s"] = {k: round(v, 3) for k, v in res.timings_s.items()} \
                if res else {}
            report["core_total_s"] = report["core_timings_s"].get("total")
            if res:
                report["over_core_s"] = round(report["press_to_posed_s"]
                                              - report["core_total_s"], 3)
            job = self.job
            if job is not None and job.arrived is not None:
                # the result's arrival from the worker, and the scene update after it
                report["result_arrived_s"] = round(job.arrived - self.t_press, 3)
                report["scene_update_main_s"] = round(job.apply_s, 3)
                report["scene_update_calls"] = job.apply_calls
            report["addon_calls_after_press"] = self.pumps
            # the 3D viewport's draws from the press on: (start, seconds) after the press
            report["viewport_draws"] = [(round(a - self.t_press, 2), round(b - a, 2))
                                        for kind, a, b in self.draws if kind == "view" and b]
            # the sidebar's draws (their start only)
            report["sidebar_draws"] = [round(a - self.t_press, 2)
                                       for kind, a, b in self.draws if kind == "sidebar"]
            report.update(self.seen)
            w = worker()
            report["worker_rss_mb_after"] = rss_mb(w.proc.pid) if w is not None else None
            self.state = "done"
            finish()
            return None


def main():
    report["addon_enabled_at_start"] = hasattr(bpy.types.Scene, "sketch2pose")
    check = FirstPress()
    bpy.app.timers.register(check.step, first_interval=0.5)
    bpy.app.timers.register(lambda: finish() if check.state != "done" else None,
                            first_interval=PRESS_AT_S + 240)


main()
