"""The pure-Python core imports and runs without Blender; names come from one place."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

BLOCK_BPY = """
import sys
class NoBlender:
    def find_spec(self, name, path, target=None):
        if name == "bpy" or name.startswith(("bpy.", "bmesh", "mathutils")):
            raise ImportError("bpy is blocked in this test")
sys.meta_path.insert(0, NoBlender())
import sketch2pose_addon
import sketch2pose_addon.cli
from sketch2pose_addon.core import (pipeline, keypoints, image_io, contacts, self_contact,
    rough_fit, foreshortening, losses, final_fit, body_model, prior, hands, preview, result)
assert "bpy" not in sys.modules
print("ok")
"""


def test_core_imports_without_bpy():
    out = subprocess.run([sys.executable, "-c", BLOCK_BPY], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_bpy_only_in_the_blender_layer():
    core = ROOT / "sketch2pose_addon" / "core"
    offenders = [p.name for p in core.glob("*.py")
                 if any(line.strip().startswith(("import bpy", "from bpy"))
                        for line in p.read_text().splitlines())]
    assert offenders == []
