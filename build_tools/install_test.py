"""Run inside a bpy module by ``build.py``'s install test: install the extension zip through
Blender's extension install path and report what it found, as one JSON line.

    python install_test.py ZIP SKETCH MODE PANEL_CHECK
"""
import json, os, sys, time, zipfile
t0 = time.time()
sys.modules.setdefault("triton", None)
import bpy
zip_path, sketch, mode, panel_check = sys.argv[1:5]
user = os.environ["BLENDER_USER_RESOURCES"]
bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                         enable_on_install=True)
mod = "bl_ext.user_default.sketch2pose"
if mode == "refuse":                      # a zip for another platform or Blender version
    assert mod not in bpy.context.preferences.addons
    assert not os.path.exists(os.path.join(user, "extensions", "user_default", "sketch2pose"))
    print(json.dumps({"refused": True, "blender": bpy.app.version_string,
                      "seconds": round(time.time() - t0, 1)}))
    sys.exit(0)
assert mod in bpy.context.preferences.addons, sorted(bpy.context.preferences.addons.keys())
pkg = sys.modules[mod]
assert pkg.__file__.startswith(user), pkg.__file__
from importlib import import_module
paths = import_module(mod + ".core.paths")
assert str(paths.models_dir()).startswith(user), paths.models_dir()
import_module(mod + ".retarget")          # the retarget package travels inside
shipped = sorted(p.name for p in paths.models_dir().iterdir())
assert "body_free.npz" in shipped, shipped
# the wheels were installed into the extensions' site-packages; put it before the
# environment that runs this test so the add-on really runs on the bundled wheels
ext_site = next(p for p in sys.path if p.startswith(user) and p.endswith("site-packages"))
sys.path.remove(ext_site)
sys.path.insert(0, ext_site)
# every top-level package of every bundled wheel
top = set()
with zipfile.ZipFile(zip_path) as z:
    wheels = [n for n in z.namelist() if n.startswith("wheels/") and n.endswith(".whl")]
for entry in os.listdir(ext_site):
    p = os.path.join(ext_site, entry)
    if entry.endswith((".dist-info", ".libs", ".data")) or entry.startswith(("_", ".")):
        continue
    if os.path.isdir(p) and os.path.isfile(os.path.join(p, "__init__.py")):
        top.add(entry)
    elif entry.endswith(".py"):
        top.add(entry[:-3])
for name in ("torch", "numpy"):           # torch: imported by the run below, if bundled
    sys.modules.pop(name, None) if name == "torch" else None
imported = {}
for name in sorted(top):
    m = import_module(name)
    imported[name] = m.__file__.startswith(user)
assert all(imported.values()), imported
assert "numpy" not in top, "a bundled wheel brought numpy"
import numpy
assert not numpy.__file__.startswith(user), numpy.__file__
import trimesh.ray
report = {"installed": pkg.__file__, "blender": bpy.app.version_string,
          "python": sys.version.split()[0], "numpy": numpy.__version__,
          "wheels": len(wheels), "imported_from_extension": sorted(imported),
          "embree": bool(getattr(trimesh.ray, "has_embree", False)),
          "models_shipped": shipped}
s = bpy.context.scene.sketch2pose
s.image_path = sketch
if mode == "run":                         # the real networks on the bundled sketch
    s.keypoints_path = ""
    assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
    import torch
    assert torch.__file__.startswith(user), torch.__file__
    arm = s.armature
    report.update(bones=len(arm.data.bones), body_vertices=len(s.body.data.vertices),
                  torch=torch.__version__)
else:                                     # no torch bundled: the advice, scene untouched
    before = len(bpy.data.objects)
    try:
        bpy.ops.sketch2pose.pose_from_sketch()
        raise AssertionError("Pose from Sketch ran without torch")
    except RuntimeError as e:
        message = str(e)
    prefs = import_module(mod + ".preferences")
    assert prefs.TORCH_REQUIREMENT in message and prefs.TORCH_INDEX in message, message
    assert len(bpy.data.objects) == before
    # the add-on preferences show the same command, and a Copy button for it
    shown = []
    class Layout:
        def label(self, text="", **kw): shown.append(text)
        def operator(self, idname, **kw): shown.append(idname)
        def prop(self, *a, **kw): pass
        def box(self): return self
    addon_prefs = bpy.context.preferences.addons[mod].preferences
    fake = type("Prefs", (), {"layout": Layout(), "body": "FREE", "smplx_path": "",
                              "site_packages": ""})()
    type(addon_prefs).draw(fake, bpy.context)
    assert prefs.torch_install_command() in shown, shown
    assert prefs.CopyTorchCommand.bl_idname in shown, shown
    report.update(torch_advice=message)
# the sidebar (of the posed scene in "run"), every name it uses looked up in this Blender
import importlib.util
spec = importlib.util.spec_from_file_location("panel_check", panel_check)
check = importlib.util.module_from_spec(spec)
spec.loader.exec_module(check)
drawn = check.draw_panels(import_module(mod + ".ui"))
report["panels_drawn"] = sorted(drawn)
report["panel_buttons"] = sorted({d[1] for v in drawn.values() for d in v
                                  if d[0] == "operator"})
report["seconds"] = round(time.time() - t0, 1)
print(json.dumps(report))
