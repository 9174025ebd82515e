"""Add-on preferences: which body the poses are fitted to, where PyTorch comes from."""
import importlib.util
import os
import sys

import bpy
from bpy.props import EnumProperty, IntProperty, StringProperty

ADDON_ID = __package__      # "sketch2pose_addon" as a legacy add-on, "bl_ext.<repo>.sketch2pose"

# PyTorch's CPU build, for the zips that cannot bundle it (Linux, Blender 5.1+: PyPI has only
# the multi-GB CUDA build for Python 3.13). Same version as requirements.txt.
TORCH_REQUIREMENT = "torch==2.13.0"
TORCH_INDEX = "https://download.pytorch.org/whl/cpu"


def torch_folder() -> str:
    """Where the one-line command installs torch; used without setting any preference."""
    if ADDON_ID.startswith("bl_ext."):
        return bpy.utils.extension_path_user(ADDON_ID, path="torch", create=False)
    return bpy.utils.user_resource("DATAFILES", path=os.path.join("sketch2pose", "torch"))


def torch_install_command() -> str:
    """One command, run in a terminal, that installs the CPU torch for Blender's own Python."""
    return (f'"{sys.executable}" -m pip install --target "{torch_folder()}" '
            f"{TORCH_REQUIREMENT} --index-url {TORCH_INDEX}")


def torch_missing_message() -> str:
    return ("PyTorch is not installed for Blender's Python "
            f"{sys.version_info.major}.{sys.version_info.minor}: run in a terminal "
            f"{torch_install_command()} -- then Pose from Sketch again (or set Extra Python "
            "Packages in the add-on preferences to a folder with torch; the command is also "
            "there, with a Copy button)")


def torch_available() -> bool:
    add_site_packages()
    return importlib.util.find_spec("torch") is not None


class Sketch2PosePreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_ID

    body: EnumProperty(
        name="Body",
        description="The body model the pose is fitted to and shown on",
        items=[("FREE", "Free Body", "The free body that ships with the add-on (from anny, "
                "CC0 assets), in the SMPL-X joint layout"),
               ("SMPLX", "SMPL-X Model File", "Your own SMPL-X model file "
                "(SMPLX_NEUTRAL.npz, licensed separately by the SMPL-X authors)")],
        default="FREE")
    smplx_path: StringProperty(
        name="SMPL-X Model File", subtype="FILE_PATH",
        description="Path of an SMPL-X model file in the standard .npz layout")
    site_packages: StringProperty(
        name="Extra Python Packages", subtype="DIR_PATH",
        description="A folder with PyTorch 2.x (CPU) for Blender's own Python version, e.g. "
                    "a virtual environment's site-packages, when the extension does not "
                    "bundle torch (Linux, Blender 5.1+)")
    threads: IntProperty(
        name="Threads", description="CPU threads for the networks and the fit (0 = automatic)",
        default=0, min=0, max=64)

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "body")
        if self.body == "SMPLX":
            layout.prop(self, "smplx_path")
            if self.smplx_path and not os.path.isfile(bpy.path.abspath(self.smplx_path)):
                layout.label(text="File not found", icon="ERROR")
        layout.prop(self, "site_packages")
        if not torch_available():
            box = layout.box()
            box.label(text=f"PyTorch is missing for Blender's Python {sys.version_info.major}."
                           f"{sys.version_info.minor}: install its CPU build with", icon="ERROR")
            box.label(text=torch_install_command())
            box.label(text="in a terminal (the add-on finds that folder by itself), or set "
                           "Extra Python Packages to a folder with torch.")
            box.operator(CopyTorchCommand.bl_idname, icon="COPYDOWN")
        layout.prop(self, "threads")


class CopyTorchCommand(bpy.types.Operator):
    """Copy the command that installs PyTorch (CPU) for Blender's Python to the clipboard"""
    bl_idname = "sketch2pose.copy_torch_command"
    bl_label = "Copy Install Command"

    def execute(self, context):
        context.window_manager.clipboard = torch_install_command()
        self.report({"INFO"}, "Copied; paste it into a terminal")
        return {"FINISHED"}


def get(context=None):
    """The preferences, or None when the add-on runs without being enabled (tests, batch)."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_ID)
    return addon.preferences if addon is not None else None


def body_path(context=None):
    """The user's SMPL-X model file when chosen in the preferences, else None (free body)."""
    prefs = get(context)
    if prefs is None or prefs.body != "SMPLX" or not prefs.smplx_path:
        return os.environ.get("SKETCH2POSE_BODY") or None
    return bpy.path.abspath(prefs.smplx_path)


def package_folders(context=None) -> list:
    """The package folders the add-on adds to Python's path, those that exist: the user's
    extra package folder (preferences, or $SKETCH2POSE_SITE_PACKAGES) and the folder
    torch_install_command() installs into."""
    prefs = get(context)
    folder = (prefs.site_packages if prefs is not None else "") or os.environ.get(
        "SKETCH2POSE_SITE_PACKAGES", "")
    folder = bpy.path.abspath(folder) if folder else ""
    return [f for f in (folder, torch_folder()) if f and os.path.isdir(f)]


def add_site_packages(context=None) -> None:
    """Append ``package_folders`` to Python's path. Appended: Blender's numpy stays first."""
    for f in package_folders(context):
        if f not in sys.path:
            sys.path.append(f)


def threads(context=None) -> int:
    prefs = get(context)
    return prefs.threads if prefs is not None else 0


def run_threads(context=None) -> int:
    """Torch threads for a run: the preferences' count, or all cores but one in the UI."""
    n = threads(context)
    if n <= 0 and not bpy.app.background:
        n = max(1, (os.cpu_count() or 2) - 1)     # leave a core to Blender's UI
    return n


CLASSES = (CopyTorchCommand, Sketch2PosePreferences)


register, unregister = bpy.utils.register_classes_factory(CLASSES)
