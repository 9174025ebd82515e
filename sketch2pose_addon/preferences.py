"""Add-on preferences: which body the poses are fitted to."""
import os
import sys

import bpy
from bpy.props import EnumProperty, IntProperty, StringProperty

ADDON_ID = __package__      # "sketch2pose_addon" as a legacy add-on, "bl_ext.<repo>.sketch2pose"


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
        description="A folder with PyTorch 2.x (CPU) for Blender's Python 3.11, e.g. a "
                    "virtual environment's site-packages, when the extension was built "
                    "without torch")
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
        layout.prop(self, "threads")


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


def add_site_packages(context=None) -> None:
    """Append the user's extra package folder (preferences, or $SKETCH2POSE_SITE_PACKAGES)."""
    prefs = get(context)
    folder = (prefs.site_packages if prefs is not None else "") or os.environ.get(
        "SKETCH2POSE_SITE_PACKAGES", "")
    folder = bpy.path.abspath(folder) if folder else ""
    if folder and os.path.isdir(folder) and folder not in sys.path:
        sys.path.append(folder)


def threads(context=None) -> int:
    prefs = get(context)
    return prefs.threads if prefs is not None else 0


CLASSES = (Sketch2PosePreferences,)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
