"""GUI check of the pose corrections in a real Blender window (the UI's own undo stack).

Run by hand (Debian's Blender 3.4 as a legacy add-on, under Xvfb; imagemagick crops the
README picture):

    mkdir -p /tmp/s2p_scripts/addons && ln -sfn $PWD/sketch2pose_addon /tmp/s2p_scripts/addons/
    BLENDER_USER_SCRIPTS=/tmp/s2p_scripts S2P_OUT=/tmp/s2p_gui_correct xvfb-run -a \\
        -s "-screen 0 1600x900x24" blender --factory-startup --enable-event-simulate \\
        --python tests/bench/gui_corrections.py

It enables the add-on, poses char1 from its hand-made joints, opens the Sketch2Pose tab,
selects the left elbow bone in Pose Mode, records 3 s of an idle 20 ms ``bpy.app.timers`` probe
(the drawing's own noise), then presses Flip Depth for the left forearm the way a button does
(``INVOKE_DEFAULT`` in the 3D View, with undo) and measures:

- ``flip_press_s``: how long the press held the main thread, and ``flip_s``: press to the
  pose in the scene;
- the probe's gaps from the press to the end: ``max_gap_ms`` (all of them: the add-on's and
  Blender's drawing) and ``addon_max_block_ms`` (the longest single main-thread call of the
  add-on: the press or one pump of the job);
- a second press while the re-solve runs (refused, with the poll's message);
- Esc during a second flip: the operator ends cancelled and the pose is unchanged.

Then it checks that the forearm's depth flipped and that one Ctrl+Z (``ed.undo`` on the
window's undo stack) brings the pose back and redo the flip, presses Swap Arms the same way
(``swap_press_s``, ``swap_s``, ``swap_addon_max_block_ms``; the result then says
``extras.swapped == ["arms"]``), and writes $S2P_OUT/gui_correct.png
(the window), gui_correct_panel.png (the sidebar and the figure) and gui_correct.json (times,
checks).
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
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gui_common import (char1_joints_file, char1_sketch, click_sidebar_tab,  # noqa: E402
                        close_splash, view3d, watch_draws)

OUT = Path(os.environ.get("S2P_OUT", "/tmp/s2p_gui_correct"))
OUT.mkdir(parents=True, exist_ok=True)
PROBE_S = 0.02     # the main-thread probe's period
GAP_S = 0.1        # the budget for one main-thread block
report = {"blender": bpy.app.version_string}


def pose_state():
    from sketch2pose_addon import scene
    arm = bpy.context.scene.sketch2pose.armature
    bpy.context.view_layer.update()
    return scene.from_blender(scene.joints_world(arm)), arm[scene.PROP_RESULT]


def finish(ok):
    report["ok"] = ok
    (OUT / "gui_correct.json").write_text(json.dumps(report, indent=1))
    print("GUI CORRECT", json.dumps(report))
    bpy.ops.wm.quit_blender()


class Check:
    def __init__(self):
        self.state, self.t0 = "settle", time.perf_counter()
        self.ticks, self.running = [], []

    def probe(self):
        """A 20 ms timer: how late it fires is how long the main thread was held (and whether
        a job runs then)."""
        from sketch2pose_addon import jobs
        self.ticks.append(time.perf_counter())
        self.running.append(jobs.current_job() is not None)
        return PROBE_S

    def watch(self):
        """Time every call of the add-on's pump (what the add-on does on the main thread while
        a job runs), and the 3D viewport's draws and the sidebar's (draw handlers)."""
        from sketch2pose_addon import jobs
        inner = jobs.pump_job
        self.calls, self.draws = [], []

        def pump_job():
            t0 = time.perf_counter()
            try:
                return inner()
            finally:
                self.calls.append((t0, time.perf_counter()))
        pump_job.__wrapped__ = inner
        jobs.pump_job = pump_job

        watch_draws(self.draws)

    def addon_in(self, a, b):
        """The add-on's main-thread time inside (a, b): its pump calls and the press."""
        calls = self.calls + [(self.t_press, self.t_press + report["flip_press_s"])]
        return sum(max(0.0, min(b, y) - max(a, x)) for x, y in calls)

    def draws_in(self, a, b):
        return [k for k, t, _ in self.draws if a <= t <= b]

    def gaps(self, t_from, t_to):
        """The probe's gaps that overlap [t_from, t_to]."""
        return [(x, y) for x, y in zip(self.ticks, self.ticks[1:]) if y >= t_from and x <= t_to]

    def job_end(self, t_from):
        """The first probe tick after ``t_from`` that found no job running."""
        return next((t for t, r in zip(self.ticks, self.running) if t > t_from and not r), None)

    def step(self):
        try:
            return self._step()
        except Exception:
            report["error"] = traceback.format_exc()
            finish(False)
            return None

    def _step(self):
        from sketch2pose_addon.core import readings as R
        win, area, region = view3d()
        if self.state == "settle":
            if time.perf_counter() - self.t0 < 12:
                return 0.5
            close_splash(win, area)
            self.state = "tab"
            return 3.0
        if self.state == "tab":
            report["tab_click"] = click_sidebar_tab(win, area, os.environ.get("S2P_TAB_Y"))
            self.state = "pose"
            return 1.5
        if self.state == "pose":
            s = bpy.context.scene.sketch2pose
            s.image_source, s.image_path = "FILE", str(char1_sketch(OUT))
            s.keypoints_path = str(char1_joints_file(OUT))
            with bpy.context.temp_override(window=win, area=area, region=region):
                r = bpy.ops.sketch2pose.pose_from_sketch("INVOKE_DEFAULT", True)
            report["posed"] = sorted(r)
            self.state = "posing"
            return 0.2
        if self.state == "posing":
            from sketch2pose_addon import jobs
            if jobs.current_job() is not None:
                return 0.2
            s = bpy.context.scene.sketch2pose
            report["pose_message"] = bpy.context.window_manager.sketch2pose_job.message
            arm = s.armature
            for o in bpy.context.view_layer.objects:
                o.select_set(False)
            arm.select_set(True)
            bpy.context.view_layer.objects.active = arm
            with bpy.context.temp_override(window=win, area=area, region=region):
                bpy.ops.object.mode_set(mode="POSE")
            arm.data.bones.active = arm.data.bones["left_elbow"]
            arm.data.bones["left_elbow"].select = True
            space = area.spaces[0]
            r3d = space.region_3d
            r3d.view_perspective = "ORTHO"
            import mathutils
            r3d.view_rotation = mathutils.Euler((1.5708, 0, 0)).to_quaternion()
            r3d.view_location = (0, 0, 0.15)
            r3d.view_distance = 2.6
            self.state = "idle"
            return 1.5
        if self.state == "idle":
            # Blender settles after Pose Mode and the view change (software GL draws for
            # seconds): wait for 3 s without a gap over 100 ms (at most 60 s), the idle noise
            now = time.perf_counter()
            if not hasattr(self, "t_idle"):
                self.t_idle = now
            g = [y - x for x, y in self.gaps(now - 3.0, now)] + [now - self.ticks[-1]]
            if now - self.t_idle < 60 and (now - self.t_idle < 3.0 or max(g) > GAP_S):
                return 0.25
            report["idle_wait_s"] = round(now - self.t_idle, 1)
            report["idle_max_gap_ms"] = round(max(g) * 1000, 1)
            self.state = "flip"
            return 0.1
        if self.state == "flip":
            from sketch2pose_addon import jobs
            self.watch()
            self.before = pose_state()
            with bpy.context.temp_override(window=win, area=area, region=region):
                self.t_press = time.perf_counter()
                # as the panel's button: invoked in the 3D View, with its undo step
                r = bpy.ops.sketch2pose.flip_depth("INVOKE_DEFAULT", True, joint="left_wrist")
                report["flip_press_s"] = round(time.perf_counter() - self.t_press, 3)
                report["flip"] = sorted(r)
                self.job = jobs.current_job()
                if self.job is not None:
                    # a second press while the re-solve runs is refused, and says why
                    try:
                        bpy.ops.sketch2pose.flip_depth("INVOKE_DEFAULT", True,
                                                       joint="right_wrist")
                        report["second_press"] = "accepted"
                    except RuntimeError as e:
                        report["second_press"] = str(e).strip()
            self.state = "flipping"
            return 0.05
        if self.state == "flipping":
            from sketch2pose_addon import jobs
            if jobs.current_job() is not None:
                return 0.05
            # the end: the press's return (blocking), or the probe's first tick without the job
            t_end = self.t_press + report["flip_press_s"] if self.job is None else \
                self.job_end(self.t_press)
            if t_end is None or self.ticks[-1] <= t_end:
                return 0.02                  # the probe has not ticked since
            report["flip_s"] = round(t_end - self.t_press, 3)
            # the probe's gaps from the press (its own block included) to the pose in the scene
            g = sorted(((y - x, x, y) for x, y in self.gaps(self.t_press, t_end)), reverse=True)
            report["max_gap_ms"] = round(g[0][0] * 1000, 1) if g else None
            report["gaps_over_100ms"] = len([d for d, *_ in g if d > GAP_S])
            # each gap split into the add-on's own time and Blender's drawing
            report["max_addon_ms_in_a_gap"] = round(max(
                self.addon_in(x, y) for _, x, y in g) * 1000, 1)
            report["longest_gaps"] = [{"at_s": round(x - self.t_press, 2),
                                       "gap_ms": round(d * 1000),
                                       "addon_ms": round(self.addon_in(x, y) * 1000, 1),
                                       "draws": self.draws_in(x, y)} for d, x, y in g[:6]]
            drawn = self.draws_in(self.t_press, t_end)
            report["draws_during_flip"] = {k: drawn.count(k) for k in ("view", "sidebar")}
            job = self.job
            report["addon_max_block_ms"] = round(1000 * max(
                report["flip_press_s"], job.max_block_s if job is not None else 0.0), 1)
            if job is not None:
                report["pump_calls_apply"] = job.apply_calls
                report["core_to_scene_s"] = round(t_end - job.arrived, 3)
                # while the core runs nothing in the scene changes: those gaps are the
                # add-on's pumps and the sidebar's progress redraws
                w = [y - x for x, y in self.gaps(self.t_press + report["flip_press_s"],
                                                 job.arrived)]
                report["max_gap_while_core_runs_ms"] = round(max(w) * 1000, 1) if w else None
            self.after = pose_state()
            i = R.BONE_INDEX["left_wrist"]
            z0, z1 = R.bone_depths(self.before[0])[i], R.bone_depths(self.after[0])[i]
            change = np.abs((R.screen_directions(self.after[0])
                             - R.screen_directions(self.before[0]) + 180) % 360 - 180)
            report["forearm_depth"] = [round(float(z0), 3), round(float(z1), 3)]
            report["forearm_screen_change_deg"] = round(float(change[i]), 2)
            report["message"] = bpy.context.window_manager.sketch2pose_job.message
            self.state = "shot"
            return 1.5
        if self.state == "esc":
            from sketch2pose_addon import jobs
            if self.job is None:             # a blocking operator: nothing to press Esc in
                report["esc"] = "n/a (the press blocks)"
                self.state = "undo"
                return 0.1
            with bpy.context.temp_override(window=win, area=area, region=region):
                r = bpy.ops.sketch2pose.flip_depth("INVOKE_DEFAULT", True, joint="right_wrist")
            self.esc_job = jobs.current_job()
            report["esc_press"] = sorted(r)
            self.state = "esc_press"
            return 0.05     # a flip takes 0.2-0.5 s: Esc while it runs
        if self.state == "esc_press":
            x, y = area.x + area.width // 2, area.y + area.height // 2
            win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
            win.event_simulate(type="ESC", value="PRESS", x=x, y=y)
            win.event_simulate(type="ESC", value="RELEASE", x=x, y=y)
            self.t_esc = time.perf_counter()
            self.state = "esc_wait"
            return 0.05
        if self.state == "esc_wait":
            from sketch2pose_addon import jobs
            if jobs.current_job() is not None:
                if time.perf_counter() - self.t_esc > 20:
                    raise RuntimeError("Esc did not end the job")
                return 0.05
            now = pose_state()
            report["esc"] = {
                "outcome": getattr(self.esc_job, "outcome", None),
                "ended_after_s": round(time.perf_counter() - self.t_esc, 2),
                "pose_unchanged": bool(now[1] == self.after[1]
                                       and np.allclose(now[0], self.after[0], atol=1e-6)),
                "message": bpy.context.window_manager.sketch2pose_job.message}
            self.state = "undo"
            return 0.5
        if self.state == "undo":
            with bpy.context.temp_override(window=win, area=area, region=region):
                bpy.ops.ed.undo()
                undone = pose_state()
                bpy.ops.ed.redo()
                redone = pose_state()
            report["undo_restores"] = bool(undone[1] == self.before[1] and np.allclose(
                undone[0], self.before[0], atol=1e-5))
            report["redo_reflips"] = bool(redone[1] == self.after[1])
            self.state = "swap"
            return 0.5
        if self.state == "swap":
            from sketch2pose_addon import jobs
            with bpy.context.temp_override(window=win, area=area, region=region):
                self.t_swap = time.perf_counter()
                r = bpy.ops.sketch2pose.swap_sides("INVOKE_DEFAULT", True, limbs="arms")
                report["swap_press_s"] = round(time.perf_counter() - self.t_swap, 3)
                report["swap"] = sorted(r)
            self.swap_job = jobs.current_job()
            self.state = "swapping"
            return 0.05
        if self.state == "swapping":
            from sketch2pose_addon import jobs, scene
            if jobs.current_job() is not None:
                return 0.05
            t_end = (self.t_swap + report["swap_press_s"] if self.swap_job is None else
                     self.job_end(self.t_swap))
            if t_end is None or self.ticks[-1] <= t_end:
                return 0.02
            report["swap_s"] = round(t_end - self.t_swap, 3)
            if self.swap_job is not None:
                report["swap_addon_max_block_ms"] = round(1000 * max(
                    report["swap_press_s"], self.swap_job.max_block_s), 1)
            res = scene.result_from_prop(bpy.context.scene.sketch2pose.armature)
            report["swapped"] = (res.extras or {}).get("swapped")
            report["swap_message"] = bpy.context.window_manager.sketch2pose_job.message
            esc = report.get("esc")
            finish(report.get("undo_restores", False) and report.get("redo_reflips", False)
                   and report["forearm_depth"][0] * report["forearm_depth"][1] < 0
                   and (not isinstance(esc, dict) or (esc["outcome"] == "cancelled"
                                                      and esc["pose_unchanged"]))
                   and report["swapped"] == ["arms"])
            return None
        if self.state == "shot":
            with bpy.context.temp_override(window=win, area=area):
                bpy.ops.screen.screenshot(filepath=str(OUT / "gui_correct.png"))
            ui = next(r for r in area.regions if r.type == "UI")
            h = win.height
            # the sidebar and the figure: from the view's middle to the sidebar's right edge
            x0 = max(area.x + area.width // 2 - 420, area.x)
            crop = f"{ui.x + ui.width - x0}x{area.height}+{x0}+{h - (area.y + area.height)}"
            report["crop"] = crop
            try:
                subprocess.run(["convert", str(OUT / "gui_correct.png"), "-crop", crop,
                                "+repage", str(OUT / "gui_correct_panel.png")], check=True)
            except (OSError, subprocess.CalledProcessError) as e:
                report["crop_error"] = str(e)
            self.state = "esc"
            return 0.5


def main():
    addon_utils.enable("sketch2pose_addon", default_set=True)
    check = Check()
    bpy.app.timers.register(check.step, first_interval=1.0)
    bpy.app.timers.register(check.probe, first_interval=PROBE_S)


main()
