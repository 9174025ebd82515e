"""Sketch2Pose for Blender: pose a 3D character from a bitmap sketch.

The Blender layer (the ``*_operators`` modules, ``jobs``, ``properties``, ``ui``, ``scene``,
``preferences``, ``batch`` ...) imports ``bpy`` and is loaded only by ``register()``;
``sketch2pose_addon.core`` and the worker side (``worker``, ``calls``) are pure Python and
import without Blender.

Loaded two ways:
- as a Blender 4.2+ extension (``blender_manifest.toml``; the zip from ``build.py package``
  bundles the wheels, the networks and the body), or
- as a legacy add-on (``bl_info`` below) from a checkout, e.g. with Debian's Blender 3.4:
  link or copy this folder into Blender's ``scripts/addons``. When the folder sits in a
  checkout whose ``.venv/`` matches Blender's Python version, that venv's site-packages is
  appended to ``sys.path`` so torch, onnxruntime and OpenCV come from there.
"""
import sys
from pathlib import Path

bl_info = {
    "name": "Sketch2Pose",
    "author": "Sketch2Pose for Blender contributors",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D View > Sidebar > Sketch2Pose",
    "description": "Estimate a 3D character pose from a bitmap sketch (Brodt & Bessmeltsev 2022)",
    "doc_url": "",
    "category": "Animation",
}

_registered = []


def _add_checkout_venv():
    """In a checkout (legacy add-on in a system Blender): make the repository's retarget/
    package and its .venv packages importable. Appended, so Blender's own modules (numpy)
    keep priority."""
    checkout = Path(__file__).resolve().parent.parent
    v = f"python{sys.version_info.major}.{sys.version_info.minor}"
    site = checkout / ".venv" / "lib" / v / "site-packages"
    if site.is_dir() and str(site) not in sys.path:
        sys.path.append(str(site))
    if (checkout / "retarget" / "__init__.py").is_file() and str(checkout) not in sys.path:
        sys.path.append(str(checkout))


def register():
    _add_checkout_venv()
    from . import (correction_operators, export_operators, pose_operators, preferences,
                   properties, retarget_link, sequence_operators, ui)
    modules = [preferences, properties, pose_operators, sequence_operators, correction_operators,
               export_operators, ui]
    rt = retarget_link.ui_module()
    if rt is not None:
        modules.append(rt)
    for m in modules:
        m.register()
        _registered.append(m)


def unregister():
    while _registered:
        _registered.pop().unregister()
