"""GUI check of the pose corrections in a real Blender window (the UI's own undo stack).

Run by hand (Debian's Blender 3.4 as a legacy add-on, under Xvfb; imagemagick crops the
README picture):

    mkdir -p /tmp/s2p_scripts/addons && ln -sfn $PWD/sketch2pose_addon /tmp/s2p_scripts/addons/
    BLENDER_USER_SCRIPTS=/tmp/s2p_scripts S2P_OUT=/tmp/s2p_gui_correct xvfb-run -a \\
        -s "-screen 0 1600x900x24" blender --factory-startup --enable-event-simulate \\
        --python tests/bench/gui_corrections.py

It enables the add-on, poses char1 from its hand-made joints, opens the Sketch2Pose tab,
selects the left elbow bone in Pose Mode, then presses Flip Depth for the left forearm the way
a button does (``INVOKE_DEFAULT`` in the 3D View, with undo), checks that the forearm's depth flipped and
that one Ctrl+Z (``ed.undo`` on the window's undo stack) brings the pose back and redo the
flip, and writes $S2P_OUT/gui_correct.png (the window), gui_correct_panel.png (the sidebar
and the figure) and gui_correct.json (times, checks).
"""
import json
import os
import subprocess
import time
import traceback
from pathlib import Path

import addon_utils
import bpy
import numpy as np

ROOT = Path(__file__).resolve().parent.parent.parent
OUT = Path(os.environ.get("S2P_OUT", "/tmp/s2p_gui_correct"))
OUT.mkdir(parents=True, exist_ok=True)
SKETCH = ROOT / "sketch2pose_addon" / "examples" / "char1.png"
report = {"blender": bpy.app.version_string}


def joints_file():
    ann = json.loads((ROOT / "sketch2pose_addon" / "examples"
                      / "char1.annotation.json").read_text())["keypoints"]
    names = ("head", "neck", "pelvis", "left_shoulder", "left_elbow", "left_wrist",
             "right_shoulder", "right_elbow", "right_wrist", "left_hip", "left_knee",
             "left_ankle", "right_hip", "right_knee", "right_ankle")
    path = OUT / "char1_joints.json"
    path.write_text(json.dumps({"keypoints": {n: ann[n] for n in names},
                                "image": {"width": 508, "height": 602}}))
    return path


def sketch_path() -> Path:
    """char1 at 250 px on its longer side (as tests/bench/gui_check.py shows it)."""
    path = OUT / "char1_250.png"
    img = bpy.data.images.load(str(SKETCH))
    w, h = img.size
    img.scale(round(w * 250 / max(w, h)), round(h * 250 / max(w, h)))
    img.filepath_raw, img.file_format = str(path), "PNG"
    img.save()
    bpy.data.images.remove(img)
    return path


def view3d():
    win = bpy.context.window_manager.windows[0]
    area = max((a for a in win.screen.areas if a.type == "VIEW_3D"),
               key=lambda a: a.width * a.height)
    return win, area, next(r for r in area.regions if r.type == "WINDOW")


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

    def step(self):
        try:
            return self._step()
        except Exception:
            report["error"] = traceback.format_exc()
            finish(False)
            return None

    def _step(self):
        from sketch2pose_addon.core import corrections as C
        win, area, region = view3d()
        if self.state == "settle":
            if time.perf_counter() - self.t0 < 12:
                return 0.5
            # close the splash screen with a click in the viewport, open the sidebar, and an
            # empty scene (the factory cube gone)
            x, y = area.x + area.width // 3, area.y + area.height // 3
            for t, v in (("MOUSEMOVE", "NOTHING"), ("LEFTMOUSE", "PRESS"),
                         ("LEFTMOUSE", "RELEASE")):
                win.event_simulate(type=t, value=v, x=x, y=y)
            area.spaces[0].show_region_ui = True
            for ob in list(bpy.data.objects):
                bpy.data.objects.remove(ob)
            self.state = "tab"
            return 3.0
        if self.state == "tab":
            ui = next(r for r in area.regions if r.type == "UI")
            x = ui.x + ui.width - 10
            # Object Mode's sidebar tabs run down its right edge: Item, Tool, View,
            # Sketch2Pose (Blender 3.4 has no API to pick one)
            y = int(os.environ.get("S2P_TAB_Y", ui.y + ui.height - 180))
            report["tab_click"] = [x, y]
            for t, v in (("MOUSEMOVE", "NOTHING"), ("LEFTMOUSE", "PRESS"),
                         ("LEFTMOUSE", "RELEASE")):
                win.event_simulate(type=t, value=v, x=x, y=y)
            win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=area.x + 200,
                               y=area.y + 200)
            self.state = "pose"
            return 1.5
        if self.state == "pose":
            s = bpy.context.scene.sketch2pose
            s.image_source, s.image_path = "FILE", str(sketch_path())
            s.keypoints_path = str(joints_file())
            with bpy.context.temp_override(window=win, area=area, region=region):
                r = bpy.ops.sketch2pose.pose_from_sketch("INVOKE_DEFAULT", True)
            report["posed"] = sorted(r)
            self.state = "posing"
            return 0.2
        if self.state == "posing":
            from sketch2pose_addon import operators
            if operators.current_job() is not None:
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
            self.state = "flip"
            return 1.5
        if self.state == "flip":
            self.before = pose_state()
            with bpy.context.temp_override(window=win, area=area, region=region):
                t0 = time.perf_counter()
                # as the panel's button: invoked in the 3D View, with its undo step
                r = bpy.ops.sketch2pose.flip_depth("INVOKE_DEFAULT", True, joint="left_wrist")
                report["flip_s"] = round(time.perf_counter() - t0, 3)
            report["flip"] = sorted(r)
            self.after = pose_state()
            i = C.BONE_INDEX["left_wrist"]
            z0, z1 = C.bone_depths(self.before[0])[i], C.bone_depths(self.after[0])[i]
            change = np.abs((C.screen_directions(self.after[0])
                             - C.screen_directions(self.before[0]) + 180) % 360 - 180)
            report["forearm_depth"] = [round(float(z0), 3), round(float(z1), 3)]
            report["forearm_screen_change_deg"] = round(float(change[i]), 2)
            report["message"] = bpy.context.window_manager.sketch2pose_job.message
            self.state = "shot"
            return 1.5
        if self.state == "undo":
            with bpy.context.temp_override(window=win, area=area, region=region):
                bpy.ops.ed.undo()
                undone = pose_state()
                bpy.ops.ed.redo()
                redone = pose_state()
            report["undo_restores"] = bool(undone[1] == self.before[1] and np.allclose(
                undone[0], self.before[0], atol=1e-5))
            report["redo_reflips"] = bool(redone[1] == self.after[1])
            finish(report.get("undo_restores", False) and report.get("redo_reflips", False)
                   and report["forearm_depth"][0] * report["forearm_depth"][1] < 0)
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
            self.state = "undo"
            return 0.5


def main():
    addon_utils.enable("sketch2pose_addon", default_set=True)
    check = Check()
    bpy.app.timers.register(check.step, first_interval=1.0)


main()
