"""Blender's windows for a job that runs from a timer: the context its scene update runs in,
its progress in the status bar and the sidebars, and the box that shows its error."""
import bpy

LOADING = "Loading\u2026"   # the stage shown while the worker process starts


class context_override:
    """A context for the scene update from a timer: the job's scene, a window if any."""

    def __init__(self, scene_name):
        self.scene_name = scene_name
        self.override = None

    def __enter__(self):
        wm = bpy.context.window_manager
        kw = {}
        win = bpy.context.window or (wm.windows[0] if wm and len(wm.windows) else None)
        if win is not None:
            kw["window"] = win
            area = next((a for a in win.screen.areas if a.type == "VIEW_3D"), None)
            if area is not None:
                kw["area"] = area
                kw["region"] = next((r for r in area.regions if r.type == "WINDOW"), None)
        sc = bpy.data.scenes.get(self.scene_name)
        if sc is not None and (win is None or win.scene != sc):
            kw["scene"] = sc
            kw["view_layer"] = sc.view_layers[0]
        self.override = bpy.context.temp_override(**kw)
        self.override.__enter__()
        return bpy.context

    def __exit__(self, *exc):
        return self.override.__exit__(*exc)


def job_status():
    """The running job's progress on the window manager (``properties``)."""
    return bpy.context.window_manager.sketch2pose_job


def redraw():
    """Redraw the panels and put the progress in the status bar of every window.

    Only the sidebars are tagged, not the 3D views: a viewport redraw costs far more than a
    panel (seconds with software OpenGL), and progress does not change what it shows."""
    wm = bpy.context.window_manager
    status = wm.sketch2pose_job
    text = None
    if status.running:
        text = f"Sketch2Pose: {status.stage}" + (
            "" if status.stage == LOADING else f" {status.progress * 100:.0f}%")
    for win in getattr(wm, "windows", []):
        for area in win.screen.areas:
            if area.type == "VIEW_3D":
                for region in area.regions:
                    if region.type == "UI":
                        region.tag_redraw()
        try:
            with bpy.context.temp_override(window=win):
                win.workspace.status_text_set(text)
        except (RuntimeError, TypeError, AttributeError):
            pass


def popup(message):
    """An error box under the mouse, in the first window (none in background mode)."""
    wm = bpy.context.window_manager
    if not wm.windows:
        return
    with bpy.context.temp_override(window=wm.windows[0]):
        wm.popup_menu(lambda self, ctx: self.layout.label(text=message),
                      title="Sketch2Pose", icon="ERROR")
