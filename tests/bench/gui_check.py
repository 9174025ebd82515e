"""GUI check of the add-on in a real Blender window (timers fire, the job runs threaded).

Run by hand (Debian's Blender 3.4 as a legacy add-on, under Xvfb):

    apt-get install -y --no-install-recommends blender xvfb libgl1-mesa-dri xauth python3-numpy
    mkdir -p /tmp/s2p_scripts/addons && ln -sfn $PWD/sketch2pose_addon /tmp/s2p_scripts/addons/
    BLENDER_USER_SCRIPTS=/tmp/s2p_scripts S2P_OUT=/tmp/s2p_gui xvfb-run -a \\
        -s "-screen 0 1600x900x24" blender --factory-startup --enable-event-simulate \\
        --python tests/bench/gui_check.py

It enables the add-on, presses "Pose from Sketch" on sketch2pose_addon/examples/char1.png through the event
loop, measures how late a 10 ms main-thread timer gets while the job runs (the longest the UI
is blocked), checks one undo step removes the whole result and redo brings it back, sets a
hand preset and a head turn, and writes to $S2P_OUT: gui_panel.png (screenshot of the window
with the Sketch2Pose tab), render_front.png / render_side.png (workbench) and gui_check.json.
"""
import json
import os
import sys
import time
import traceback
from pathlib import Path

import addon_utils
import bpy

ROOT = Path(__file__).resolve().parent.parent.parent
OUT = Path(os.environ.get("S2P_OUT", "/tmp/s2p_gui"))
OUT.mkdir(parents=True, exist_ok=True)
SKETCH = ROOT / "sketch2pose_addon" / "examples" / "char1.png"
report = {"blender": bpy.app.version_string, "python": sys.version.split()[0]}


def joints_file():
    ann = json.loads((ROOT / "sketch2pose_addon" / "examples" / "char1.annotation.json").read_text())["keypoints"]
    names = ("head", "neck", "pelvis", "left_shoulder", "left_elbow", "left_wrist",
             "right_shoulder", "right_elbow", "right_wrist", "left_hip", "left_knee",
             "left_ankle", "right_hip", "right_knee", "right_ankle")
    path = OUT / "char1_joints.json"
    path.write_text(json.dumps({"keypoints": {n: ann[n] for n in names}}))
    return path


def view3d():
    win = bpy.context.window_manager.windows[0]
    area = max((a for a in win.screen.areas if a.type == "VIEW_3D"),
               key=lambda a: a.width * a.height)
    region = next(r for r in area.regions if r.type == "WINDOW")
    return win, area, region


def finish(ok=True):
    report["ok"] = ok
    (OUT / "gui_check.json").write_text(json.dumps(report, indent=1))
    print("GUI CHECK", json.dumps(report))
    bpy.ops.wm.quit_blender()


class Check:
    def __init__(self):
        self.state = "start"
        self.ticks = []
        self.job_seen = False
        self.t_press = None
        self.events = []

    def note(self, what):
        if self.t_press is not None:
            self.events.append((round(time.perf_counter() - self.t_press, 2), what))

    # a 10 ms timer: how late it fires is how long the main thread was blocked
    def heartbeat(self):
        self.ticks.append(time.perf_counter())
        return 0.01 if self.state in ("running", "start") else None

    def step(self):
        try:
            return self._step()
        except Exception:
            traceback.print_exc()
            report["error"] = traceback.format_exc()
            finish(False)
            return None

    def _step(self):
        from sketch2pose_addon import operators
        win, area, region = view3d()
        s = bpy.context.scene.sketch2pose
        if self.state == "start":
            # close the splash screen with a click in the viewport
            x, y = area.x + area.width // 3, area.y + area.height // 3
            win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
            win.event_simulate(type="LEFTMOUSE", value="PRESS", x=x, y=y)
            win.event_simulate(type="LEFTMOUSE", value="RELEASE", x=x, y=y)
            area.spaces[0].show_region_ui = True
            self.state = "tab0"
            return 0.5
        if self.state == "tab0":
            self.click_tab(win, area)
            self.state = "press"
            return 0.5
        if self.state == "press":
            for ob in list(bpy.data.objects):       # an empty scene, the factory cube gone
                bpy.data.objects.remove(ob)
            report["objects_before"] = len(bpy.data.objects)
            s.image_path = str(SKETCH)
            s.keypoints_path = str(joints_file())     # deterministic: the hand-made joints
            bpy.ops.ed.undo_push(message="before")
            with bpy.context.temp_override(window=win, area=area, region=region):
                self.t_press = time.perf_counter()
                r = bpy.ops.sketch2pose.pose_from_sketch("INVOKE_DEFAULT")
            report["operator_returned_s"] = round(time.perf_counter() - self.t_press, 3)
            report["operator"] = sorted(r)
            self.state = "running"
            bpy.app.timers.register(self.heartbeat, first_interval=0.01)
            return 0.05
        if self.state == "running":
            job = operators.current_job()
            self.note("step " + bpy.context.window_manager.sketch2pose_job.stage)
            if job is not None:
                self.job_seen = True
                report.setdefault("stages", [])
                st = bpy.context.window_manager.sketch2pose_job.stage
                if st and st not in report["stages"]:
                    report["stages"].append(st)
                if "running_screenshot" not in report and \
                        bpy.context.window_manager.sketch2pose_job.progress > 0.3:
                    with bpy.context.temp_override(window=win, area=area):
                        bpy.ops.screen.screenshot(filepath=str(OUT / "gui_running.png"))
                    report["running_screenshot"] = True
                return 0.05
            self.state = "done"
            report["press_to_result_s"] = round(time.perf_counter() - self.t_press, 3)
            gaps = [b - a for a, b in zip(self.ticks, self.ticks[1:])]
            top = sorted(zip(gaps, self.ticks), reverse=True)[:5]
            report["longest_gaps"] = [(round(a - self.t_press, 2), round(g * 1000))
                                      for g, a in top]
            report["events"] = self.events
            report["heartbeat_ticks"] = len(gaps)
            report["max_main_thread_gap_ms"] = round(max(gaps) * 1000, 1) if gaps else None
            report["p99_gap_ms"] = round(sorted(gaps)[int(len(gaps) * 0.99)] * 1000, 1) \
                if gaps else None
            report["message"] = bpy.context.window_manager.sketch2pose_job.message
            arm = s.armature
            report["bones"] = len(arm.data.bones) if arm else 0
            report["objects_after"] = len(bpy.data.objects)
            from sketch2pose_addon import scene
            res = scene.result_from_prop(arm)
            report["core_total_s"] = res.timings_s.get("total")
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
            self.state = "tab"
            return 0.5
        if self.state == "tab":
            self.click_tab(win, area)
            self.state = "shot"
            return 0.5
        if self.state == "shot":
            with bpy.context.temp_override(window=win, area=area):
                bpy.ops.screen.screenshot(filepath=str(OUT / "gui_panel.png"))
            self.render()
            finish(True)
            return None

    def click_tab(self, win, area):
        """Click the sidebar's "Sketch2Pose" tab (Blender 3.4 has no API to pick a tab; its
        tabs run down the sidebar's right edge: Item, Tool, View, Sketch2Pose)."""
        ui = next(r for r in area.regions if r.type == "UI")
        report["sidebar"] = [ui.x, ui.y, ui.width, ui.height]
        x = ui.x + ui.width - 10
        y = int(os.environ.get("S2P_TAB_Y", ui.y + ui.height - 180))
        win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
        win.event_simulate(type="LEFTMOUSE", value="PRESS", x=x, y=y)
        win.event_simulate(type="LEFTMOUSE", value="RELEASE", x=x, y=y)
        win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=area.x + 200, y=area.y + 200)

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
                            first_interval=240)


main()
