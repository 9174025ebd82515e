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
import sketch2pose_addon.calls, sketch2pose_addon.worker   # the worker side of the jobs
from sketch2pose_addon.core import (pipeline, keypoints, image_io, contacts, self_contact,
    rough_fit, foreshortening, losses, final_fit, body_model, prior, hands, preview, result,
    options, readings, corrections, optimise, joints_file)
import retarget.detect
assert "bpy" not in sys.modules
print("ok")
"""


def test_core_imports_without_bpy():
    out = subprocess.run([sys.executable, "-c", BLOCK_BPY], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def _core_imports() -> dict:
    """core module -> the core modules it imports (at its top or inside a function)."""
    import ast
    core = ROOT / "sketch2pose_addon" / "core"
    graph = {}
    for path in core.glob("*.py"):
        names = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                if node.module:
                    names.add(node.module.split(".")[0])
                else:
                    names.update(a.name for a in node.names)
        graph[path.stem] = {n for n in names if (core / f"{n}.py").exists()}
    return graph


def test_functions_read_in_one_screen():
    """No function or method of the add-on runs over 80 lines: a long one is cut into named
    steps (the pipeline's stages, the fits' targets and energies)."""
    import ast
    long = []
    for path in sorted((ROOT / "sketch2pose_addon").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > 80:
                    long.append(f"{path.relative_to(ROOT)}:{node.name} ({n} lines)")
    assert long == []


def test_core_has_no_import_circle():
    """The core's modules import in layers: no module reaches, through others, back to itself
    (the pipeline below the artist's re-solves, the readings and the options below both)."""
    graph = _core_imports()
    assert "corrections" not in graph["pipeline"]
    assert graph["readings"] <= {"errors", "joint_names", "prior"}

    def reach(start):
        seen, todo = set(), list(graph[start])
        while todo:
            m = todo.pop()
            if m not in seen:
                seen.add(m)
                todo.extend(graph[m])
        return seen
    circles = sorted(m for m in graph if m in reach(m))
    assert circles == [], f"modules importing themselves through others: {circles}"


def test_bpy_only_in_the_blender_layer():
    core = ROOT / "sketch2pose_addon" / "core"
    offenders = [p.name for p in core.glob("*.py")
                 if any(line.strip().startswith(("import bpy", "from bpy"))
                        for line in p.read_text().splitlines())]
    assert offenders == []


def _source_files():
    """The checkout's own text files (git's view: tracked and new, not ignored)."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for line in out.stdout.splitlines():
        rel, p = Path(line), ROOT / line
        if p.is_file() and p.suffix in (".py", ".md", ".toml", ".txt", ".cfg", ".sh", "") \
                and p.stat().st_size < 2e6:
            yield rel, p


def test_no_machine_paths():
    """Shared data is ``../shared`` beside the checkout, never a machine's absolute path."""
    import re
    pattern = re.compile(r"(^|[^A-Za-z0-9_./-])/(work|root|home|Users)/")
    found = [f"{rel}:{i}" for rel, p in _source_files()
             for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1)
             if pattern.search(line)]
    assert found == []


def test_one_name_and_one_implementation_per_concept():
    """The keypoint -> SMPL-X index list has one name; Rodrigues' formula is written once
    (core/lbs.py); the tests never skip."""
    import re
    pkg = [(rel, p.read_text()) for rel, p in _source_files() if rel.suffix == ".py"]
    assert [str(r) for r, t in pkg if r.name != "test_layout.py"
            and re.search(r"\b(KP_IDX|KEYPOINT_IDX)\b", t)] == []
    rodrigues = [str(r) for r, t in pkg if r.parts[0] == "sketch2pose_addon"
                 and re.search(r"np\.sin\(theta\)|torch\.sin\(theta\)", t)]
    assert rodrigues == ["sketch2pose_addon/core/lbs.py"]
    tests = [str(r) for r, t in pkg if r.parts[0] == "tests" and r.name != "test_layout.py"
             and re.search(r"importorskip|pytest\.skip\(|mark\.skip", t)]
    assert tests == []
