"""Where the committed assets (ONNX networks, body model, pose prior) live.

In a checkout they are in ``<repo>/models``; inside the installed Blender extension they are
in ``<package>/models``. ``SKETCH2POSE_MODELS`` overrides both.
"""
import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent.parent


def models_dir() -> Path:
    env = os.environ.get("SKETCH2POSE_MODELS")
    if env:
        return Path(env)
    bundled = PACKAGE_DIR / "models"
    if bundled.is_dir():
        return bundled
    return PACKAGE_DIR.parent / "models"


def model_file(name: str) -> Path:
    """Path of a committed asset by file name; raises a clear error when it is missing."""
    path = models_dir() / name
    if not path.exists():
        raise FileNotFoundError(
            f"model file {name!r} not found in {models_dir()} "
            "(set SKETCH2POSE_MODELS to the folder that holds it)")
    return path
