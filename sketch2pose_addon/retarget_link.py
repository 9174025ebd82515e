"""The retarget package beside the add-on: bundled inside the extension, or the checkout's
``retarget/`` (``__init__._add_checkout_venv`` puts the checkout on the path)."""
from importlib import import_module


def package():
    """The retarget package, or None when it is not installed."""
    try:
        return import_module(f"{__package__}.retarget")      # bundled inside the extension
    except ImportError:
        try:
            return import_module("retarget")                 # a checkout: the repo's retarget/
        except ImportError:
            return None


def ui_module():
    """The retarget package's Blender UI module (``register``, ``draw_retarget_box``), or
    None."""
    rt = package()
    if rt is None:
        return None
    try:
        ui = import_module(rt.__name__ + ".blender_ui")
    except ImportError:
        return None
    return ui if hasattr(ui, "register") else None
