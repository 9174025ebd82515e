"""The extension's targets (platforms x Pythons) and what its zips carry: one table for
``build.py``'s packaging and ``zip_checks``. Standard library only (``build.py`` runs before
``.venv`` exists)."""
from __future__ import annotations

import sys

# What the add-on imports at run time and Blender does not bring (pins from requirements.txt).
RUNTIME = ("torch", "onnxruntime", "opencv-contrib-python-headless", "scipy", "trimesh",
           "embreex")
# Imported indirectly: trimesh.ray uses Embree through embreex when it is importable.
INDIRECT_IMPORTS = ("embreex.rtcore_scene",)
# Imported only inside try/except with a fallback (EXIF orientation of phone photos).
OPTIONAL_IMPORTS = ("PIL",)
# Brought by Blender itself (bpy, mathutils, bpy_extras) or by Blender's Python (numpy).
BLENDER_MODULES = ("bpy", "bpy_extras", "bpy_types", "bmesh", "mathutils", "gpu", "gpu_extras",
                   "blf", "bgl", "bl_math", "bl_ui", "bl_operators", "addon_utils", "idprop",
                   "imbuf", "aud", "freestyle", "rna_prop_ui", "numpy",
                   "sketch2pose_addon", "retarget")

PLATFORMS = {
    # Blender 4.2+ needs glibc 2.28 on Linux: manylinux_2_28 and everything older
    "linux-x64": {
        "pip": tuple(f"manylinux_2_{n}_x86_64" for n in range(28, 4, -1))
        + ("manylinux2014_x86_64", "manylinux2010_x86_64", "manylinux1_x86_64"),
        "markers": {"sys_platform": "linux", "platform_system": "Linux", "os_name": "posix",
                    "platform_machine": "x86_64"},
        "ext": lambda xy: (f".cpython-{xy}-x86_64-linux-gnu.so", ".abi3.so", ".so"),
        "binary": "elf-x86_64",
    },
    "windows-x64": {
        "pip": ("win_amd64",),
        "markers": {"sys_platform": "win32", "platform_system": "Windows", "os_name": "nt",
                    "platform_machine": "AMD64"},
        "ext": lambda xy: (f".cp{xy}-win_amd64.pyd", ".pyd"),
        "binary": "pe-amd64",
    },
    # Apple Silicon; torch 2.13, onnxruntime and scipy ship arm64 wheels for macOS 14+ only
    # (pip also takes the older macOS and universal2 tags)
    "macos-arm64": {
        "pip": ("macosx_14_0_arm64",),
        "markers": {"sys_platform": "darwin", "platform_system": "Darwin", "os_name": "posix",
                    "platform_machine": "arm64"},
        "ext": lambda xy: (f".cpython-{xy}-darwin.so", ".abi3.so", ".so"),
        "binary": "macho-arm64",
    },
}
PYTHONS = {
    # Blender 4.2-5.0: Python 3.11, numpy 1.26.4; Blender 5.1+: Python 3.13, numpy 2.x
    # (bpy 5.2.3 needs numpy >= 2.2): the resolution is pinned to the oldest of these.
    "311": {"version": "3.11", "blender_min": "4.2.0", "blender_max": "5.1.0",
            "numpy": "numpy==1.26.4"},
    "313": {"version": "3.13", "blender_min": "5.1.0", "blender_max": None,
            "numpy": "numpy==2.2.6"},
}
TARGETS = tuple(f"{p}-py{xy}" for xy in PYTHONS for p in PLATFORMS)
# PyPI's torch for Linux Python 3.13 is the CUDA build (several GB with its nvidia-* wheels)
NO_TORCH = ("linux-x64-py313",)



def split_target(target: str) -> tuple[str, str]:
    plat, py = target.rsplit("-py", 1)
    if plat not in PLATFORMS or py not in PYTHONS:
        sys.exit(f"unknown target {target!r}; one of {', '.join(TARGETS)}")
    return plat, py
