"""GUI check of the add-on in a real Blender window (timers fire, the job runs off the main thread).

Run by hand (Debian's Blender 3.4 as a legacy add-on, under Xvfb; imagemagick for the
screenshots):

    apt-get install -y --no-install-recommends blender xvfb libgl1-mesa-dri xauth python3-numpy \\
        imagemagick
    mkdir -p /tmp/s2p_scripts/addons && ln -sfn $PWD/sketch2pose_addon /tmp/s2p_scripts/addons/
    BLENDER_USER_SCRIPTS=/tmp/s2p_scripts S2P_OUT=/tmp/s2p_gui xvfb-run -a \\
        -s "-screen 0 1600x900x24" blender --factory-startup --enable-event-simulate \\
        --python tests/bench/gui_check.py

Environment: ``S2P_SKETCH`` the drawing (default: sketch2pose_addon/examples/char1.png scaled to
250 px on its longer side, written to $S2P_OUT), ``S2P_JOINTS=1`` fits char1's hand-made joints
instead of running the sketch networks, ``S2P_PRESSES`` how many presses (default 2: the first
in a fresh Blender, then one with everything loaded).

What it does: enables the add-on, opens the Sketch2Pose tab, waits until Blender has settled
(an idle Blender 3.4 with software GL under Xvfb blocks its main thread for 0.7-2 s at a time
during its first ~12 s), records 3 s of an idle 10 ms timer (the drawing's own noise), then
presses "Pose from Sketch" through the operator and measures:

- ``press_s``: how long the press held the main thread; the panel's stage right after it and a
  screenshot of the whole screen then (``gui_loading_<n>.png``, imagemagick ``import``);
- ``press_to_posed_s``: press to the result in the scene, next to the core's own time
  (``timings_s.total``: load + networks + fit, imports excluded);
- ``apply_main_s``: main-thread time of the add-on's timer calls from the result's arrival to the
  end (the scene update), and their count;
- the 10 ms timer's gaps while the job runs, each split into the add-on's own main-thread time
  inside it (its timer calls; the rest is Blender drawing and the event loop):
  ``max_gap_ms`` and ``max_addon_ms_in_a_gap``;
- CPU: the Blender process and the worker process (``/proc``), the main thread
  (``time.thread_time``), and the load average.

Then one undo step removes the whole result and redo brings it back, a hand preset and a head
turn are set, and it writes to $S2P_OUT: gui_panel.png (the window with the panel, after the
result), render_front.png / render_side.png (workbench) and gui_check.json.
"""
import json
import os
import subprocess
import sys
import time
import traceback
from pathlib import Path

import addon_utils
import bpy

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gui_common import (char1_joints_file, char1_sketch, click_sidebar_tab,  # noqa: E402
                        close_splash, view3d, watch_draws)

OUT = Path(os.environ.get("S2P_OUT", "/tmp/s2p_gui"))
OUT.mkdir(parents=True, exist_ok=True)
USE_JOINTS = os.environ.get("S2P_JOINTS") == "1"
PRESSES = int(os.environ.get("S2P_PRESSES", "2"))
GAP_S = 0.1        # the budget for one main-thread block
report = {"blender": bpy.app.version_string, "python": sys.version.split()[0],
          "input": "joints file" if USE_JOINTS else "sketch networks", "presses": []}


def sketch_path() -> Path:
    if os.environ.get("S2P_SKETCH"):
        return Path(os.environ["S2P_SKETCH"])
    return char1_sketch(OUT)


def screenshot(name):
    """The whole X screen, taken by imagemagick in its own process (the main thread goes on)."""
    try:
        return subprocess.Popen(["import", "-window", "root", str(OUT / name)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        report.setdefault("notes", []).append("no imagemagick: no screenshot " + name)
        return None


def cpu_of(pid):
    """User + system CPU seconds of a process (Linux /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def finish(ok=True):
    report["ok"] = ok
    (OUT / "gui_check.json").write_text(json.dumps(report, indent=1))
    print("GUI CHECK", json.dumps(report))
    bpy.ops.wm.quit_blender()


class Check:
    def __init__(self):
        self.state = "start"
        self.ticks = []
        self.calls = []            # (start, end, thread CPU s, phase) of each add-on timer call
        self.press = None
        self.n = 0
        self.t_settle = None

    def watch_draws(self):
        """Time stamps of the 3D viewport's and the sidebar's draws (draw handlers): which
        gaps are Blender drawing."""
        self.draws = []
        watch_draws(self.draws)

    # a 10 ms timer: how late it fires is how long the main thread was blocked
    def heartbeat(self):
        self.ticks.append(time.perf_counter())
        return 0.01 if self.state not in ("done",) else None

    def wrap_pump(self):
        """Time every call of the add-on's timer callback (what the add-on does on the main
        thread while a job runs)."""
        from sketch2pose_addon import jobs
        inner = jobs.pump_job

        def pump_job():
            job = jobs.current_job()
            phase = "apply" if job is not None and getattr(job, "steps", None) is not None \
                else "wait"
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                return inner()
            finally:
                t1 = time.perf_counter()
                if phase == "wait" and job is not None and getattr(job, "steps", None) is not None:
                    phase = "apply"          # the result arrived in this call
                self.calls.append((t0, t1, time.thread_time() - c0, phase))
        pump_job.__wrapped__ = inner
        jobs.pump_job = pump_job

    def step(self):
        try:
            return self._step()
        except Exception:
            traceback.print_exc()
            report["error"] = traceback.format_exc()
            finish(False)
            return None

    def gaps(self, t_from, t_to):
        ticks = [t for t in self.ticks if t_from <= t <= t_to]
        return [(a, b) for a, b in zip(ticks, ticks[1:])]

    def _step(self):
        from sketch2pose_addon import jobs
        win, area, region = view3d()
        s = bpy.context.scene.sketch2pose
        status = bpy.context.window_manager.sketch2pose_job
        if self.state == "start":
            close_splash(win, area)
            s.image_source = "FILE"
            s.image_path = str(sketch_path())
            s.keypoints_path = str(char1_joints_file(OUT)) if USE_JOINTS else ""
            report["sketch"] = s.image_path
            self.state = "tab"
            return 0.5
        if self.state == "tab":
            ui = next(r for r in area.regions if r.type == "UI")
            report["sidebar"] = [ui.x, ui.y, ui.width, ui.height]
            click_sidebar_tab(win, area, os.environ.get("S2P_TAB_Y"))
            bpy.app.timers.register(self.heartbeat, first_interval=0.01)
            self.t_settle = time.perf_counter()
            self.state = "settle"
            return 0.5
        if self.state == "settle":
            # Blender's own start-up turbulence: wait for 3 s without a 50 ms gap (at most 60 s)
            now = time.perf_counter()
            recent = self.gaps(now - 3.0, now)
            calm = recent and max(b - a for a, b in recent) < 0.05 and \
                recent[0][0] < now - 2.9
            if calm or now - self.t_settle > 60:
                report["settle_s"] = round(now - self.t_settle, 1)
                self.t_idle = now
                self.state = "idle"
                return 3.0
            return 0.2
        if self.state == "idle":
            now = time.perf_counter()
            g = [b - a for a, b in self.gaps(self.t_idle, now)]
            report["idle"] = {"max_gap_ms": round(max(g) * 1000, 1),
                              "p99_gap_ms": round(sorted(g)[int(0.99 * len(g))] * 1000, 1),
                              "ticks": len(g)}
            self.wrap_pump()
            self.watch_draws()
            self.state = "press"
            return 0.1
        if self.state == "press":
            self.n += 1
            bpy.ops.ed.undo_push(message="before")
            p = {"n": self.n, "load_average": [round(x, 2) for x in os.getloadavg()],
                 "objects_before": len(bpy.data.objects)}
            self.calls = []
            self.draws = []
            self.cpu0 = (time.process_time(), time.thread_time())
            with bpy.context.temp_override(window=win, area=area, region=region):
                t0 = time.perf_counter()
                r = bpy.ops.sketch2pose.pose_from_sketch("INVOKE_DEFAULT")
                self.t_press = t0
            p["press_s"] = round(time.perf_counter() - t0, 3)
            p["operator"] = sorted(r)
            p["stage_after_press"] = status.stage
            job = jobs.current_job()
            worker = getattr(job, "worker", None) if job is not None else None
            self.worker_pid = getattr(getattr(worker, "proc", None), "pid", None)
            self.worker_cpu0 = cpu_of(self.worker_pid) if self.worker_pid else None
            p["worker_process"] = self.worker_pid is not None
            p["stages"] = [status.stage]
            self.press = p
            self.shot = None
            self.state = "running"
            return 0.05
        if self.state == "running":
            p = self.press
            job = jobs.current_job()
            if job is not None:
                if status.stage and status.stage != p["stages"][-1]:
                    p["stages"].append(status.stage)
                    p.setdefault("stage_at_s", []).append(
                        round(time.perf_counter() - self.t_press, 2))
                if self.shot is None and time.perf_counter() - self.t_press > 0.15:
                    p["stage_in_loading_screenshot"] = status.stage
                    self.shot = screenshot(f"gui_loading_{self.n}.png")
                return 0.02
            now = time.perf_counter()
            p["press_to_posed_s"] = round(now - self.t_press, 3)
            p["message"] = status.message
            arm = s.armature
            p["bones"] = len(arm.data.bones) if arm else 0
            p["objects_after"] = len(bpy.data.objects)
            from sketch2pose_addon import scene
            res = scene.result_from_prop(arm) if arm else None
            p["core_total_s"] = round(res.timings_s.get("total"), 3) if res else None
            p["core_timings_s"] = {k: round(v, 3) for k, v in res.timings_s.items()} if res else {}
            cpu = (time.process_time() - self.cpu0[0], time.thread_time() - self.cpu0[1])
            p["blender_cpu_s"], p["main_thread_cpu_s"] = round(cpu[0], 2), round(cpu[1], 2)
            if self.worker_pid:
                c = cpu_of(self.worker_pid)
                p["worker_cpu_s"] = round(c - self.worker_cpu0, 2) if c is not None else None
            apply = [c for c in self.calls if c[3] == "apply"]
            p["apply_main_s"] = round(sum(c[1] - c[0] for c in apply), 3)
            p["apply_main_cpu_s"] = round(sum(c[2] for c in apply), 3)
            p["apply_calls"] = len(apply)
            p["apply_span_s"] = round(apply[-1][1] - apply[0][0], 3) if apply else None
            p["addon_timer_calls"] = len(self.calls)
            p["addon_timer_main_s"] = round(sum(c[1] - c[0] for c in self.calls), 3)
            p["longest_addon_call_ms"] = round(max((c[1] - c[0] for c in self.calls),
                                                   default=0) * 1000, 1)
            p["longest_addon_call_cpu_ms"] = round(max((c[2] for c in self.calls),
                                                       default=0) * 1000, 1)
            p["addon_timer_cpu_s"] = round(sum(c[2] for c in self.calls), 3)
            # gaps of the 10 ms timer, from the press (its own block included) to the result
            gaps = self.gaps(self.t_press - 0.011, now)
            press_end = self.t_press + p["press_s"]

            def addon_in(a, b):
                t = sum(max(0.0, min(b, c[1]) - max(a, c[0])) for c in self.calls)
                return t + max(0.0, min(b, press_end) - max(a, self.t_press))
            rows = sorted(((b - a, addon_in(a, b), a) for a, b in gaps), reverse=True)
            p["max_gap_ms"] = round(rows[0][0] * 1000, 1) if rows else None
            p["p99_gap_ms"] = round(sorted(r[0] for r in rows)[int(0.99 * len(rows))] * 1000,
                                    1) if rows else None
            p["max_addon_ms_in_a_gap"] = round(max(r[1] for r in rows) * 1000, 1) \
                if rows else None
            p["gaps_over_100ms"] = len([r for r in rows if r[0] > GAP_S])
            def draws_in(a, b):
                return sum(1 for d in self.draws if a <= d[1] <= b and d[0] == "view")
            p["longest_gaps"] = [{"at_s": round(a - self.t_press, 2), "gap_ms": round(g * 1000),
                                  "addon_ms": round(ad * 1000),
                                  "viewport_draws": draws_in(a, a + g)}
                                 for g, ad, a in rows[:6]]
            p["viewport_draws"] = sum(1 for d in self.draws if d[0] == "view")
            p["viewport_draw_at_s"] = [round(d[1] - self.t_press, 2) for d in self.draws
                                       if d[0] == "view"][:20]
            p["sidebar_draws"] = sum(1 for d in self.draws if d[0] == "sidebar")
            if self.worker_pid:
                job_worker = getattr(jobs, "_WORKER", None)
                p["worker_info"] = getattr(job_worker, "info", None)
            report["presses"].append(p)
            self.shot_after = screenshot(f"gui_result_{self.n}.png")
            self.state = "press" if self.n < PRESSES else "undo"
            return 1.0
        if self.state == "undo":
            # one undo step removes the whole result, redo brings it back
            with bpy.context.temp_override(window=win, area=area, region=region):
                bpy.ops.ed.undo()
                report["objects_after_undo"] = len(bpy.data.objects)
                bpy.ops.ed.redo()
                report["objects_after_redo"] = len(bpy.data.objects)
            s = bpy.context.scene.sketch2pose
            s.left_hand_preset = "FIST"
            s.right_hand_preset = "RELAXED"
            s.head_turn = 0.5
            # front orthographic view framed on the result, the sidebar open
            space = area.spaces[0]
            space.show_region_ui = True
            r3d = space.region_3d
            r3d.view_perspective = "ORTHO"
            import mathutils
            r3d.view_rotation = mathutils.Euler((1.5708, 0, 0)).to_quaternion()
            r3d.view_location = (0, 0, 0.2)
            r3d.view_distance = 2.6
            space.shading.type = "SOLID"
            self.state = "shot"
            return 1.0
        if self.state == "shot":
            self.state = "done"
            with bpy.context.temp_override(window=win, area=area):
                bpy.ops.screen.screenshot(filepath=str(OUT / "gui_panel.png"))
            self.render()
            finish(True)
            return None

    def render(self):
        sc = bpy.context.scene
        s = sc.sketch2pose
        from sketch2pose_addon import scene
        j = scene.joints_world(s.armature)
        lo, hi = j.min(0) - 0.2, j.max(0) + 0.2
        cam = bpy.data.objects.new("check cam", bpy.data.cameras.new("check cam"))
        sc.collection.objects.link(cam)
        cam.data.type = "ORTHO"
        cam.data.ortho_scale = float(max(hi - lo)) * 1.1
        sc.camera = cam
        sc.render.engine = "BLENDER_WORKBENCH"
        sc.render.resolution_x = sc.render.resolution_y = 600
        sc.display.shading.color_type = "OBJECT"
        c = (lo + hi) / 2
        for name, loc, rot in (("front", (c[0], lo[1] - 5, c[2]), (1.5708, 0, 0)),
                               ("side", (hi[0] + 5, c[1], c[2]), (1.5708, 0, 1.5708))):
            cam.location, cam.rotation_euler = loc, rot
            sc.render.filepath = str(OUT / f"render_{name}.png")
            bpy.ops.render.render(write_still=True)


def main():
    addon_utils.enable("sketch2pose_addon", default_set=True)
    report["addon_enabled"] = "sketch2pose_addon" in bpy.context.preferences.addons
    check = Check()
    bpy.app.timers.register(check.step, first_interval=1.0)
    bpy.app.timers.register(lambda: finish(False) if check.state != "done" else None,
                            first_interval=300)


main()
