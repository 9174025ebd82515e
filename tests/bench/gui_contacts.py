"""GUI check of the Contacts box in a real Blender window: a drawing with a self-contact posed
through the sketch networks, the contact's X pressed as the button does, one Ctrl+Z.

Run by hand (Debian's Blender 3.4 as a legacy add-on, under Xvfb; imagemagick crops the
sidebar):

    mkdir -p /tmp/s2p_scripts/addons && ln -sfn $PWD/sketch2pose_addon /tmp/s2p_scripts/addons/
    BLENDER_USER_SCRIPTS=/tmp/s2p_scripts S2P_OUT=/tmp/s2p_gui_contacts \\
        S2P_SKETCH=sketch2pose_addon/examples/hand_on_hip.png xvfb-run -a \\
        -s "-screen 0 1600x900x24" blender --factory-startup --enable-event-simulate \\
        --python tests/bench/gui_contacts.py

It enables the add-on, opens the Sketch2Pose tab, poses ``S2P_SKETCH`` (default: the bundled
hand-on-hip drawing) with the networks and waits for the result, takes the window
(``gui_contacts_before.png``: the Contacts box lists each contact with its X, the viewport draws
its points over the sketch). If the fit only suggested a contact (found, not sure enough to be
closed), it first takes ``gui_contacts_suggested.png`` and presses the first suggestion's check
mark (``sketch2pose.accept_contact(index=0)``), measuring ``accept_press_s``, ``accept_s`` and
``accept_max_gap_ms`` the same way. Then it presses the first contact's X
(``sketch2pose.release_contact(index=0)``, ``INVOKE_DEFAULT`` in the 3D View, with undo) and
measures ``release_press_s`` (how long the press held the main thread), ``release_s`` (press to
the new pose in the scene) and the longest gap of a 20 ms ``bpy.app.timers`` probe in between.
Then it takes ``gui_contacts_after.png``, checks that the result lost that contact and lists it
in ``extras.released_contacts``, that one undo brings the contact back and redo lets it go
again. Last it presses Touch for each of ``S2P_TOUCH`` (default ``left:pelvis,right:pelvis``:
both hands on the hips, as the default drawing shows them), records each press, press to pose
and the touch's final gap, takes ``gui_contacts_touched.png`` and writes ``gui_contacts.json``.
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
from gui_common import ROOT, click_sidebar_tab, close_splash, view3d  # noqa: E402

OUT = Path(os.environ.get("S2P_OUT", "/tmp/s2p_gui_contacts"))
OUT.mkdir(parents=True, exist_ok=True)
SKETCH = Path(os.environ.get("S2P_SKETCH", ROOT / "sketch2pose_addon" / "examples"
                             / "hand_on_hip.png")).resolve()
PROBE_S = 0.02
# after the release, the Touch presses: S2P_TOUCH="left:pelvis,right:pelvis" (hand:part, ...)
TOUCHES = [tuple(t.split(":")) for t in os.environ.get(
    "S2P_TOUCH", "left:pelvis,right:pelvis").split(",") if t]
report = {"blender": bpy.app.version_string, "sketch": str(SKETCH)}


def stored():
    from sketch2pose_addon import scene
    arm = bpy.context.scene.sketch2pose.armature
    return json.loads(arm[scene.PROP_RESULT]) if arm is not None else None


def finish(ok):
    report["ok"] = bool(ok)
    (OUT / "gui_contacts.json").write_text(json.dumps(report, indent=1))
    print("GUI CONTACTS", json.dumps(report))
    bpy.ops.wm.quit_blender()


def shot(win, area, name):
    """The window, and the sidebar with the figure beside it (imagemagick crop)."""
    with bpy.context.temp_override(window=win, area=area):
        bpy.ops.screen.screenshot(filepath=str(OUT / f"{name}.png"))
    ui = next(r for r in area.regions if r.type == "UI")
    x0 = max(area.x + area.width // 2 - 420, area.x)
    crop = f"{ui.x + ui.width - x0}x{area.height}+{x0}+{win.height - (area.y + area.height)}"
    try:
        subprocess.run(["convert", str(OUT / f"{name}.png"), "-crop", crop, "+repage",
                        str(OUT / f"{name}_panel.png")], check=True)
    except (OSError, subprocess.CalledProcessError) as e:
        report["crop_error"] = str(e)


class Check:
    def __init__(self):
        self.state, self.t0, self.ticks = "settle", time.perf_counter(), []

    def probe(self):
        self.ticks.append(time.perf_counter())
        return PROBE_S

    def press(self, name, op, **kw):
        """Press ``op`` in the 3D View as its button does: ``<name>_press_s`` is how long the
        press held the main thread, ``<name>`` what the operator returned."""
        win, area, region = view3d()
        with bpy.context.temp_override(window=win, area=area, region=region):
            self.t_press = time.perf_counter()
            r = op("INVOKE_DEFAULT", True, **kw)
            report[f"{name}_press_s"] = round(time.perf_counter() - self.t_press, 3)
        report[name] = sorted(r)

    def landed(self, name, gap_key, message_key):
        """The pressed job's pose is in the scene: ``<name>_s`` from the press, the longest
        probe gap in between and the panel's message."""
        t_end = time.perf_counter()
        report[f"{name}_s"] = round(t_end - self.t_press, 2)
        gaps = [y - x for x, y in zip(self.ticks, self.ticks[1:])
                if y >= self.t_press and x <= t_end]
        report[gap_key] = round(max(gaps) * 1000, 1) if gaps else None
        report[message_key] = bpy.context.window_manager.sketch2pose_job.message

    def step(self):
        try:
            return self._step()
        except Exception:
            report["error"] = traceback.format_exc()
            finish(False)
            return None

    def _step(self):
        from sketch2pose_addon import jobs
        win, area, region = view3d()
        if self.state == "settle":
            if time.perf_counter() - self.t0 < 12:
                return 0.5
            close_splash(win, area)
            self.state = "tab"
            return 3.0
        if self.state == "tab":
            click_sidebar_tab(win, area, os.environ.get("S2P_TAB_Y"))
            s = bpy.context.scene.sketch2pose
            s.image_source, s.image_path, s.keypoints_path = "FILE", str(SKETCH), ""
            with bpy.context.temp_override(window=win, area=area, region=region):
                report["posed"] = sorted(bpy.ops.sketch2pose.pose_from_sketch(
                    "INVOKE_DEFAULT", True))
            self.state = "posing"
            return 0.5
        if self.state == "posing":
            if jobs.current_job() is not None:
                return 0.2
            report["pose_message"] = bpy.context.window_manager.sketch2pose_job.message
            res = stored()
            report["contacts_before"] = [c.get("regions") or c["bones"] for c in
                                         res.get("contacts", [])]
            report["facing"] = res.get("extras", {}).get("facing")
            report["suggested_before"] = [c["bones"] for c in
                                          res.get("extras", {}).get("contacts_suggested", [])]
            if not res.get("contacts") and not report["suggested_before"]:
                report["error"] = "no self-contact found in the drawing: nothing to release"
                finish(False)
                return None
            space = area.spaces[0]
            r3d = space.region_3d
            r3d.view_perspective = "ORTHO"
            import mathutils
            r3d.view_rotation = mathutils.Euler((1.5708, 0, 0)).to_quaternion()
            r3d.view_location = (0, 0, 0.15)
            r3d.view_distance = 2.6
            self.state = "accept" if report["suggested_before"] else "before"
            return 3.0
        if self.state == "accept":          # a suggested contact: its check mark first
            shot(win, area, "gui_contacts_suggested")
            self.press("accept", bpy.ops.sketch2pose.accept_contact, index=0)
            self.state = "accepting"
            return 0.05
        if self.state == "accepting":
            if jobs.current_job() is not None:
                return 0.05
            self.landed("accept", "accept_max_gap_ms", "accept_message")
            res = stored()
            report["contacts_accepted"] = [[c.get("regions") or c["bones"], c.get("gap_m")]
                                           for c in res.get("contacts", [])]
            self.state = "before"
            return 3.0
        if self.state == "before":
            shot(win, area, "gui_contacts_before")
            bpy.ops.ed.undo_push(message="before release")
            self.before = stored()
            self.press("release", bpy.ops.sketch2pose.release_contact, index=0)
            self.state = "releasing"
            return 0.05
        if self.state == "releasing":
            if jobs.current_job() is not None:
                return 0.05
            self.landed("release", "max_gap_ms", "message")
            self.after = stored()
            report["contacts_after"] = [c.get("regions") or c["bones"] for c in
                                        self.after.get("contacts", [])]
            report["released"] = self.after.get("extras", {}).get("released_contacts")
            self.state = "after"
            return 3.0
        if self.state == "after":
            shot(win, area, "gui_contacts_after")
            with bpy.context.temp_override(window=win, area=area, region=region):
                bpy.ops.ed.undo()
                undone = stored()
                bpy.ops.ed.redo()
                redone = stored()
            report["undo_restores"] = undone == self.before
            report["redo_releases"] = redone == self.after
            self.touches = list(TOUCHES)
            report["touches"] = []
            self.state = "touch"
            return 0.5
        if self.state == "touch":
            hand, part = self.touches.pop(0)
            with bpy.context.temp_override(window=win, area=area, region=region):
                self.t_press = time.perf_counter()
                r = bpy.ops.sketch2pose.add_contact("INVOKE_DEFAULT", True, hand=hand,
                                                    part=part)
                press = round(time.perf_counter() - self.t_press, 3)
            report["touches"].append({"hand": hand, "part": part, "press_s": press,
                                      "operator": sorted(r)})
            self.state = "touching"
            return 0.05
        if self.state == "touching":
            if jobs.current_job() is not None:
                return 0.05
            t = report["touches"][-1]
            t["press_to_posed_s"] = round(time.perf_counter() - self.t_press, 2)
            t["message"] = bpy.context.window_manager.sketch2pose_job.message
            res = stored()
            t["gap_m"] = next((c.get("gap_m") for c in res.get("contacts", [])
                               if c.get("touch") == [t["hand"], t["part"]]), None)
            self.state = "touch" if self.touches else "touched"
            return 1.0
        if self.state == "touched":
            shot(win, area, "gui_contacts_touched")
            finish(len(self.after.get("contacts", [])) == len(self.before["contacts"]) - 1
                   and report["released"] and report["undo_restores"]
                   and report["redo_releases"]
                   and all(t["gap_m"] is not None for t in report["touches"]))
            return None


def main():
    addon_utils.enable("sketch2pose_addon", default_set=True)
    check = Check()
    bpy.app.timers.register(check.step, first_interval=1.0)
    bpy.app.timers.register(check.probe, first_interval=PROBE_S)


main()
