"""What the two GUI checks (gui_check.py, gui_corrections.py) share: the bundled example as the
panel shows it, its hand-made joints as a joints file, the largest 3D View, and time stamps of
the viewport's and the sidebar's draws. Runs inside Blender (imported by those scripts)."""
import json
import time
from pathlib import Path

import bpy

ROOT = Path(__file__).resolve().parent.parent.parent
EXAMPLE = ROOT / "sketch2pose_addon" / "examples" / "char1.png"


def char1_sketch(out: Path, size=250) -> Path:
    """char1 at ``size`` px on its longer side, written into ``out``."""
    path = out / f"char1_{size}.png"
    img = bpy.data.images.load(str(EXAMPLE))
    w, h = img.size
    s = size / max(w, h)
    img.scale(round(w * s), round(h * s))
    img.filepath_raw, img.file_format = str(path), "PNG"
    img.save()
    bpy.data.images.remove(img)
    return path


def char1_joints_file(out: Path) -> Path:
    """char1's hand-made annotation as a joints file (15 joints), written into ``out``."""
    ann = json.loads((ROOT / "sketch2pose_addon" / "examples"
                      / "char1.annotation.json").read_text())["keypoints"]
    names = ("head", "neck", "pelvis", "left_shoulder", "left_elbow", "left_wrist",
             "right_shoulder", "right_elbow", "right_wrist", "left_hip", "left_knee",
             "left_ankle", "right_hip", "right_knee", "right_ankle")
    path = out / "char1_joints.json"
    path.write_text(json.dumps({"keypoints": {n: ann[n] for n in names},
                                "image": {"width": 508, "height": 602}}))
    return path


def view3d():
    """(window, the largest 3D View area, its main region)."""
    win = bpy.context.window_manager.windows[0]
    area = max((a for a in win.screen.areas if a.type == "VIEW_3D"),
               key=lambda a: a.width * a.height)
    return win, area, next(r for r in area.regions if r.type == "WINDOW")


def watch_draws(draws: list):
    """Append [kind, start, end] to ``draws`` for every draw of the 3D viewport ("view") and
    of the sidebar ("sidebar", start only): which main-thread gaps are Blender drawing."""
    def pre(kind):
        draws.append([kind, time.perf_counter(), None])

    def post(kind):
        if draws and draws[-1][0] == kind and draws[-1][2] is None:
            draws[-1][2] = time.perf_counter()
    sv = bpy.types.SpaceView3D
    sv.draw_handler_add(pre, ("view",), "WINDOW", "PRE_VIEW")
    sv.draw_handler_add(post, ("view",), "WINDOW", "POST_PIXEL")
    sv.draw_handler_add(pre, ("sidebar",), "UI", "POST_PIXEL")


def click(win, x, y):
    """A left click at window pixel (x, y), as the user's mouse gives it."""
    for t, v in (("MOUSEMOVE", "NOTHING"), ("LEFTMOUSE", "PRESS"), ("LEFTMOUSE", "RELEASE")):
        win.event_simulate(type=t, value=v, x=x, y=y)


def close_splash(win, area):
    """Close the splash screen with a click in the viewport, open the sidebar, and empty the
    scene (the factory cube gone)."""
    click(win, area.x + area.width // 3, area.y + area.height // 3)
    area.spaces[0].show_region_ui = True
    for ob in list(bpy.data.objects):
        bpy.data.objects.remove(ob)


def click_sidebar_tab(win, area, y=None) -> list:
    """Click the sidebar's "Sketch2Pose" tab (Blender 3.4 has no API to pick a tab; Object
    Mode's tabs run down the sidebar's right edge: Item, Tool, View, Sketch2Pose), then move
    the mouse off the sidebar. Returns the click's [x, y]."""
    ui = next(r for r in area.regions if r.type == "UI")
    x = ui.x + ui.width - 10
    y = int(y if y is not None else ui.y + ui.height - 180)
    click(win, x, y)
    win.event_simulate(type="MOUSEMOVE", value="NOTHING", x=area.x + 200, y=area.y + 200)
    return [x, y]
