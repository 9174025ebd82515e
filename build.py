#!/usr/bin/env python3
"""Set up, demo, test and package the Sketch2Pose add-on.

    python3 build.py demo      # set up .venv/ and pose the bundled example sketch
    python3 build.py test      # set up .venv/ and run the test suite
    python3 build.py package   # build the Blender extension zip for this machine into dist/
    python3 build.py package --all-platforms   # all six zips (3 platforms x 2 Pythons)
    python3 build.py setup     # only create/refresh .venv/
    python3 build.py setup313  # only create/refresh .venv313/ (Python 3.13, bpy 5.2.3)
    python3 build.py test313   # set up .venv313/ and run the tests that run without torch

Runs under any Python 3.11; everything else happens inside ``.venv/`` (Python 3.11: torch CPU,
bpy 5.0.1, numpy 1.26 -- Blender 4.2-5.0) or ``.venv313/`` (Python 3.13: bpy 5.2.3, numpy 2.x,
no torch -- Blender 5.1+).
"""
from __future__ import annotations

import argparse
import ast
import glob
import hashlib
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
import tomllib
import zipfile
from pathlib import Path
from urllib.parse import unquote

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
PY = VENV / "bin" / "python"
STAMP = VENV / ".requirements.sha1"
REQUIREMENTS = ROOT / "requirements.txt"
EXAMPLE = ROOT / "sketch2pose_addon" / "examples" / "char1.png"

VENV313 = ROOT / ".venv313"
PY313 = VENV313 / "bin" / "python"
BPY313 = "bpy==5.2.3"          # the Python 3.13 bpy module (Blender 5.2)
# in .venv313: every requirement but these (torch: PyPI has only the CUDA build for Linux
# Python 3.13; numpy: bpy 5.2.3 brings numpy 2.x; bpy: BPY313 instead)
NOT_IN_313 = ("torch", "numpy", "bpy")


def run(*cmd, check=True, **kw):
    print("+", " ".join(map(str, cmd)), flush=True)
    return subprocess.run([str(c) for c in cmd], check=check, **kw)


def pinned_requirements() -> dict[str, str]:
    """requirements.txt as {normalised name: "name==version"}."""
    pins = {}
    for line in REQUIREMENTS.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name = re.split(r"[=<>!~\[; ]", line, maxsplit=1)[0]
            pins[name.lower().replace("_", "-")] = line
    return pins


def setup() -> None:
    """Create .venv/ and install the pinned requirements (skipped when already up to date)."""
    digest = hashlib.sha1(REQUIREMENTS.read_bytes()).hexdigest()
    if PY.exists() and STAMP.exists() and STAMP.read_text() == digest:
        return
    if not PY.exists():
        run(sys.executable, "-m", "venv", VENV)
    run(PY, "-m", "pip", "install", "-q", "--upgrade", "pip")
    run(PY, "-m", "pip", "install", "-q", "-r", REQUIREMENTS)
    STAMP.write_text(digest)


PY313_WHERE = "python3.13 on PATH, then $PYENV_ROOT/versions/3.13*/bin/python3.13 (~/.pyenv)"


def find_python313() -> str | None:
    """A Python 3.13 interpreter with venv and ensurepip: python3.13 on PATH, else one of
    pyenv's versions (PY313_WHERE)."""
    candidates = [shutil.which("python3.13")]
    pyenv_root = os.environ.get("PYENV_ROOT", str(Path.home() / ".pyenv"))
    candidates += sorted(glob.glob(f"{pyenv_root}/versions/3.13*/bin/python3.13"), reverse=True)
    for c in filter(None, candidates):
        ok = subprocess.run([c, "-c", "import sys, venv, ensurepip; "
                             "assert sys.version_info[:2] == (3, 13)"], capture_output=True)
        if ok.returncode == 0:
            return c
    return None


def requirements313() -> list[str]:
    pins = pinned_requirements()
    return [p for n, p in pins.items() if n not in NOT_IN_313] + [BPY313]


def setup313() -> None:
    """Create .venv313/ (Python 3.13, bpy 5.2.3, numpy 2.x, every requirement but torch)."""
    reqs = requirements313()
    digest = hashlib.sha1("\n".join(reqs).encode()).hexdigest()
    stamp = VENV313 / ".requirements.sha1"
    if PY313.exists() and stamp.exists() and stamp.read_text() == digest:
        return
    if not PY313.exists():
        py = find_python313()
        if py is None:
            # Debian 12 packages only Python 3.11: a 3.13 comes from pyenv or a source build
            sys.exit("build.py setup313: no Python 3.13 with venv and ensurepip found (looked "
                     f"for {PY313_WHERE}). .venv313/, the Blender 5.1+ test environment, is "
                     "made with it: install one (e.g. `pyenv install 3.13`, or build "
                     "python.org's 3.13 source with `make altinstall`) and run this again")
        run(py, "-m", "venv", VENV313)
    run(PY313, "-m", "pip", "install", "-q", "--upgrade", "pip")
    run(PY313, "-m", "pip", "install", "-q", *reqs)
    stamp.write_text(digest)


def demo(args) -> None:
    setup()
    out = ROOT / "out" / "demo"
    images = args or [str(EXAMPLE)]
    run(PY, "-m", "sketch2pose_addon.cli", *images, "--out", out, "--preview")
    print(f"results in {out}")


def test(args) -> None:
    setup()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    run(PY, "-m", "pytest", "-q", "tests", *args, cwd=ROOT, env=env)


TORCH_PROBE = textwrap.dedent(r'''
    # pytest plugin for test313: records each test's outcome, and whether it failed (or was
    # skipped) only because torch is missing -- in the test process or in a process whose
    # result the test was handed (a fixture's subprocess.CompletedProcess). Such a failure
    # is reported to pytest as a skip that says so; any other failure stays a failure.
    import os, subprocess
    import pytest
    MARKS = ("No module named 'torch'", "No module named \\'torch\\'",
             "could not import 'torch'")
    REASON = "needs torch, which .venv313 (Python 3.13) does not have"
    def _texts(obj, depth=0):
        if isinstance(obj, subprocess.CompletedProcess):
            yield f"{obj.stdout}{obj.stderr}"
        elif isinstance(obj, (tuple, list)) and depth < 3:
            for o in obj:
                yield from _texts(o, depth + 1)
    def _log(kind, nodeid):
        with open(os.environ["S2P_TEST313_LOG"], "a") as f:
            f.write(f"{kind} {nodeid}\n")
    def _kind(text):
        return "torch" if any(m in text for m in MARKS) else "failed"
    def _as_skip(rep, path, lineno):
        rep.outcome = "skipped"
        rep.longrepr = (str(path), lineno, f"Skipped: {REASON}")
    @pytest.hookimpl(hookwrapper=True)    # the report as made: before anything counts it
    def pytest_make_collect_report(collector):
        report = (yield).get_result()
        if report.failed or report.skipped:
            kind = _kind(str(report.longrepr))
            _log(kind, report.nodeid)
            if kind == "torch" and report.failed:
                _as_skip(report, report.nodeid, 0)
    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_makereport(item, call):
        rep = (yield).get_result()
        if rep.failed or rep.skipped:
            text = str(rep.longrepr) + "".join(
                t for v in getattr(item, "funcargs", {}).values() for t in _texts(v))
            kind = _kind(text)
            _log(kind, item.nodeid)
            if kind == "torch" and rep.failed:
                _as_skip(rep, item.location[0], (item.location[1] or 0) + 1)
        elif rep.when == "call":
            _log("passed", item.nodeid)
''')


def test313(args) -> None:
    """The whole test suite in .venv313 (Python 3.13, numpy 2.x, bpy 5.2.3, no torch). A test
    that fails only because torch is missing there is skipped with that reason and listed by
    name as not run; any other failure fails the command. Ends on a closing line
    ``test313: N passed, N failed, N skipped``. (tests/test_install.py drives .venv's bpy 5.0.1
    and bpy 4.2 itself; the Python 3.13 install test is ``build.py package --target
    linux-x64-py313``.)"""
    setup313()
    files = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "tests").glob("test_*.py")
                   if p.name != "test_install.py")
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "s2p_torch_probe.py").write_text(TORCH_PROBE)
        log = Path(tmp) / "outcomes.txt"
        log.touch()
        env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{tmp}", S2P_TEST313_LOG=str(log))
        rc = run(PY313, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "s2p_torch_probe",
                 "--continue-on-collection-errors", *files, *args, cwd=ROOT, env=env,
                 check=False).returncode
        outcomes = {}
        for line in log.read_text().splitlines():
            kind, nodeid = line.split(" ", 1)
            if outcomes.get(nodeid) != "failed":    # a failed phase wins over the others
                outcomes[nodeid] = kind
    by_kind = {k: sorted(n for n, v in outcomes.items() if v == k)
               for k in ("passed", "torch", "failed")}
    print(f"\n.venv313 (Python 3.13, numpy 2.x, bpy 5.2.3): {len(by_kind['passed'])} passed; "
          f"{len(by_kind['torch'])} not run (skipped), they need torch, which .venv313 does not "
          "have:")
    for n in by_kind["torch"]:
        print("  not run:", n)
    for n in by_kind["failed"]:
        print("  FAILED:", n)
    if rc != 0 and not by_kind["failed"]:
        print(f"  pytest exited with {rc}")
    print(f"test313: {len(by_kind['passed'])} passed, {len(by_kind['failed'])} failed, "
          f"{len(by_kind['torch'])} skipped")
    if by_kind["failed"] or not by_kind["passed"] or rc != 0:
        sys.exit(1)


def package(args) -> None:
    setup()
    # inside .venv: bpy's bundled extension CLI and the install test need it
    run(PY, Path(__file__).resolve(), "_package", *args, cwd=ROOT)


# ---- packaging (runs inside .venv) ----------------------------------------------------------

PACKAGE_DOC = """Build the Blender extension zips and test-install them (``python3 build.py package``).

    python3 build.py package [--all-platforms | --target T ...] [--no-install-test]

Targets are ``<platform>-py<XY>``: platform ``linux-x64``, ``windows-x64`` or ``macos-arm64``;
XY ``311`` (Blender 4.2-5.0, numpy 1.26) or ``313`` (Blender 5.1+, numpy 2.x). Without options
only this machine's target (``linux-x64-py311`` here) is built.

1. Resolves the runtime requirements of ``requirements.txt`` (torch, onnxruntime, OpenCV,
   scipy, trimesh, embreex) for the target with ``pip install --dry-run --only-binary=:all:
   --platform ... --python-version ... --report`` (environment markers evaluated for the
   target, not this machine), pinned against the numpy that Blender brings; numpy itself is
   dropped: Blender's own numpy stays. torch is left out of ``linux-x64-py313`` (PyPI has
   only its multi-GB CUDA build); the add-on then says what to install (preferences).
2. Downloads the resolved wheels unmodified into ``build/wheelhouse/`` (``pip download
   --no-deps``, once).
3. Stages ``build/extension/<target>/sketch2pose/``: the add-on package (``sketch2pose_addon/``)
   as the extension's root package, ``retarget/`` inside it, the committed assets under
   ``<package>/models``, the wheels under ``wheels/`` and ``blender_manifest.toml`` with the
   target's one platform, its Blender range and its wheels.
4. Validates and builds with the extension CLI bundled with bpy 5.0.1
   (``bl_pkg/cli/blender_ext.py validate|build``) into ``dist/sketch2pose-<version>-<target>.zip``.
5. Checks every zip without Blender: its manifest; its wheels equal a fresh resolution; no
   numpy; every module the add-on imports is in a wheel, and every compiled file is built for
   the target (file-name tag and binary format: ELF x86-64, PE AMD64, Mach-O arm64).
6. Install tests through Blender's own extension install path
   (``bpy.ops.extensions.package_install_files`` into an empty ``BLENDER_USER_RESOURCES``):
   ``linux-x64-py311`` in bpy 5.0.1 (.venv) and bpy 4.2 LTS (``build/venv-bpy42``): install,
   enable, Pose from Sketch with the networks on the bundled sketch; ``linux-x64-py313`` in
   bpy 5.2.3 (.venv313): install, enable, import every bundled package, and Pose from Sketch
   answers with the torch advice; and Blender refuses a zip for another platform or Blender
   (linux-x64-py311 in bpy 5.2.3, linux-x64-py313 and windows-x64-py311 in bpy 5.0.1).
"""

DIST = ROOT / "dist"
BUILD = ROOT / "build"
WHEELHOUSE = BUILD / "wheelhouse"
MANIFEST = ROOT / "blender_manifest.toml"
SITE = VENV / "lib" / "python3.11" / "site-packages"
EXT_CLI = SITE / "bpy" / "5.0" / "scripts" / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
ASSET_PATTERNS = ("*.onnx", "body_free.npz", "*.pt")
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.blend1")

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

PIP_WITH_MARKERS = textwrap.dedent(r'''
    # pip evaluates environment markers (platform_system == "Linux", python_version < "3.12")
    # for the interpreter it runs in, even with --platform/--python-version: evaluate them for
    # the target instead, so torch's nvidia-* wheels stay out of Windows/macOS and setuptools
    # comes in for Python 3.13.
    import json, sys
    from pip._vendor.packaging import markers
    target = json.loads(sys.argv.pop(1))
    default = markers.default_environment
    markers.default_environment = lambda: {**default(), **target}
    from pip._internal.cli.main import main
    sys.exit(main())
''')


def split_target(target: str) -> tuple[str, str]:
    plat, py = target.rsplit("-py", 1)
    if plat not in PLATFORMS or py not in PYTHONS:
        sys.exit(f"unknown target {target!r}; one of {', '.join(TARGETS)}")
    return plat, py


def host_target() -> str:
    machine = platform.machine().lower()
    plat = {("linux", "x86_64"): "linux-x64", ("win32", "amd64"): "windows-x64",
            ("darwin", "arm64"): "macos-arm64"}.get((sys.platform, machine))
    if plat is None:
        sys.exit(f"no extension target for this machine ({sys.platform} {machine}); "
                 f"pass --target, one of {', '.join(TARGETS)}")
    return f"{plat}-py{sys.version_info.major}{sys.version_info.minor}"


def runtime_requirements(target: str) -> list[str]:
    pins = pinned_requirements()
    names = [n for n in RUNTIME if not (n == "torch" and target in NO_TORCH)]
    return [pins[n] for n in names] + [PYTHONS[split_target(target)[1]]["numpy"]]


def pip_flags(target: str) -> list[str]:
    plat, py = split_target(target)
    flags = ["--only-binary=:all:", "--python-version", PYTHONS[py]["version"],
             "--implementation", "cp", "--abi", f"cp{py}", "--abi", "abi3", "--abi", "none"]
    for tag in PLATFORMS[plat]["pip"]:
        flags += ["--platform", tag]
    return flags


def resolve(target: str, report: Path | None = None) -> list[dict]:
    """What pip resolves for the runtime requirements on the target: [{name, version, file}],
    numpy excluded (Blender brings it)."""
    plat, py = split_target(target)
    markers = dict(PLATFORMS[plat]["markers"], python_version=PYTHONS[py]["version"],
                   python_full_version=PYTHONS[py]["version"] + ".0",
                   implementation_name="cpython", platform_python_implementation="CPython")
    report = report or BUILD / "resolve" / f"{target}.json"
    report.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "pip_with_markers.py"
        script.write_text(PIP_WITH_MARKERS)
        run(sys.executable, script, json.dumps(markers), "install", "-q",
            "--dry-run", "--ignore-installed", "--target", tmp, "--report", report,
            *pip_flags(target), *runtime_requirements(target))
    found = []
    for item in json.loads(report.read_text())["install"]:
        name = item["metadata"]["name"].lower().replace("_", "-")
        if name == "numpy":
            continue
        found.append({"name": name, "version": item["metadata"]["version"],
                      "file": unquote(item["download_info"]["url"].split("#")[0].rsplit("/", 1)[-1])})
    return sorted(found, key=lambda w: w["name"])


def download(target: str, wheels: list[dict]) -> None:
    WHEELHOUSE.mkdir(parents=True, exist_ok=True)
    missing = [w for w in wheels if not (WHEELHOUSE / w["file"]).exists()]
    if missing:
        run(sys.executable, "-m", "pip", "download", "-q", "--no-deps", "-d", WHEELHOUSE,
            *pip_flags(target), *[f"{w['name']}=={w['version']}" for w in missing])
    still = [w["file"] for w in wheels if not (WHEELHOUSE / w["file"]).exists()]
    if still:
        sys.exit(f"wheels not found after pip download: {', '.join(still)}")


def target_manifest(target: str, wheels: list[str]) -> str:
    """blender_manifest.toml for one target: its platform, Blender range and wheels."""
    plat, py = split_target(target)
    text = MANIFEST.read_text()
    keys = {"platforms": f'platforms = ["{plat}"]',
            "blender_version_min": f'blender_version_min = "{PYTHONS[py]["blender_min"]}"'}
    if PYTHONS[py]["blender_max"]:
        keys["blender_version_max"] = f'blender_version_max = "{PYTHONS[py]["blender_max"]}"'
    # the template's own values of these keys go; the target's come before [permissions]
    text = re.sub(r"(?ms)^wheels = \[.*?^\]\n", "", text)
    text = re.sub(r"(?m)^(platforms|blender_version_min|blender_version_max) = .*\n", "", text)
    text = re.sub(r"(?m)^# Values for .*\n", "", text)
    text = re.sub(r"\n{3,}", "\n\n", text)
    block = "\n".join(keys.values()) + "\n"
    block += "wheels = [\n" + "".join(f'  "./wheels/{w}",\n' for w in wheels) + "]\n"
    text = text.replace("\n[permissions]", "\n" + block + "\n[permissions]", 1)
    parsed = tomllib.loads(text)
    assert parsed["platforms"] == [plat] and len(parsed["wheels"]) == len(wheels), parsed
    return text


def stage(target: str, wheels: list[str]) -> Path:
    root = BUILD / "extension" / target / "sketch2pose"
    if root.exists():
        shutil.rmtree(root)
    shutil.copytree(ROOT / "sketch2pose_addon", root, ignore=IGNORE)
    if (ROOT / "retarget" / "__init__.py").exists():
        shutil.copytree(ROOT / "retarget", root / "retarget", ignore=IGNORE)
    models = root / "models"
    models.mkdir()
    assets = sorted({p for pat in ASSET_PATTERNS for p in (ROOT / "models").glob(pat)})
    for p in assets:
        shutil.copy2(p, models / p.name)
    if (ROOT / "models" / "README.md").exists():
        shutil.copy2(ROOT / "models" / "README.md", models / "README.md")
    (root / "wheels").mkdir()
    for w in wheels:
        shutil.copy2(WHEELHOUSE / w, root / "wheels" / w)
    (root / "blender_manifest.toml").write_text(target_manifest(target, wheels))
    print(f"staged {root}: assets {[p.name for p in assets]}, {len(wheels)} wheels")
    return root


def zip_name(target: str) -> Path:
    manifest = tomllib.loads(MANIFEST.read_text())
    return DIST / f"{manifest['id']}-{manifest['version']}-{target}.zip"


def build(target: str, staged: Path) -> Path:
    run(sys.executable, EXT_CLI, "validate", staged)
    DIST.mkdir(exist_ok=True)
    out = zip_name(target)
    out.unlink(missing_ok=True)
    run(sys.executable, EXT_CLI, "build", "--source-dir", staged, "--output-filepath", out)
    run(sys.executable, EXT_CLI, "validate", out)
    shutil.rmtree(staged.parent)          # the zip has it all; the wheelhouse keeps the wheels
    print(f"built {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return out


# ---- checks without Blender -------------------------------------------------------------------

def addon_imports() -> list[str]:
    """Every module the add-on (and retarget/) imports that neither the standard library nor
    Blender brings, from the sources, plus the indirect imports."""
    found = set(INDIRECT_IMPORTS)
    for p in [*(ROOT / "sketch2pose_addon").rglob("*.py"), *(ROOT / "retarget").rglob("*.py")]:
        for node in ast.walk(ast.parse(p.read_text(), str(p))):
            if isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module)
    # module names in strings that are imported by name (the worker's warm-up list)
    text = (ROOT / "sketch2pose_addon" / "worker.py").read_text()
    found.update(re.findall(r'"((?:scipy|trimesh|cv2|onnxruntime)(?:\.\w+)*)"', text))
    skip = set(sys.stdlib_module_names) | set(BLENDER_MODULES) | set(OPTIONAL_IMPORTS)
    return sorted(m for m in found if m.split(".")[0] not in skip)


def binary_kind(head: bytes) -> str | None:
    """The format and CPU of a native binary from its first bytes, None if not native."""
    if head[:4] == b"\x7fELF":
        return "elf-x86_64" if int.from_bytes(head[18:20], "little") == 0x3E else "elf-other"
    if head[:2] == b"MZ":
        return "pe"                     # machine read from the PE header by pe_machine()
    magic = int.from_bytes(head[:4], "little")
    if magic == 0xFEEDFACF:             # 64-bit Mach-O, little endian
        return "macho-arm64" if int.from_bytes(head[4:8], "little") == 0x0100000C else "macho-other"
    if head[:4] == b"\xca\xfe\xba\xbe":  # universal binary: big-endian list of architectures
        n = int.from_bytes(head[4:8], "big")
        cpus = {int.from_bytes(head[8 + 20 * i:12 + 20 * i], "big") for i in range(min(n, 8))}
        return "macho-arm64" if 0x0100000C in cpus else "macho-other"
    return None


def pe_machine(data: bytes) -> str:
    off = int.from_bytes(data[0x3C:0x40], "little")
    ok = data[off:off + 4] == b"PE\0\0" and int.from_bytes(data[off + 4:off + 6], "little") == 0x8664
    return "pe-amd64" if ok else "pe-other"


NATIVE = re.compile(r"\.(so(\.[\d.]+)?|pyd|dll|dylib)$")


def check_zip(zip_path: Path, target: str, resolution: list[dict] | None = None) -> dict:
    """The checks that need no Blender; raises AssertionError naming what is wrong."""
    plat, py = split_target(target)
    ext = PLATFORMS[plat]["ext"](py)
    want_binary = PLATFORMS[plat]["binary"]
    other_tags = [f"cpython-{xy}" for xy in PYTHONS if xy != py] + [
        f"cp{xy}-" for xy in PYTHONS if xy != py]
    with zipfile.ZipFile(zip_path) as z:
        manifest = tomllib.loads(z.read("blender_manifest.toml").decode())
        assert manifest["platforms"] == [plat], manifest["platforms"]
        assert manifest["blender_version_min"] == PYTHONS[py]["blender_min"]
        assert manifest.get("blender_version_max") == PYTHONS[py]["blender_max"]
        in_zip = sorted(n[len("wheels/"):] for n in z.namelist()
                        if n.startswith("wheels/") and n.endswith(".whl"))
        listed = sorted(Path(w).name for w in manifest["wheels"])
        assert in_zip == listed, (in_zip, listed)
        resolution = resolution if resolution is not None else resolve(target)
        resolved = sorted(w["file"] for w in resolution)
        assert in_zip == resolved, {"zip only": sorted(set(in_zip) - set(resolved)),
                                    "resolution only": sorted(set(resolved) - set(in_zip))}
        files, natives, bad = {}, 0, []
        with tempfile.TemporaryDirectory() as tmp:
            for w in in_zip:
                z.extract(f"wheels/{w}", tmp)
                with zipfile.ZipFile(Path(tmp) / "wheels" / w) as wz:
                    names = wz.namelist()
                    assert not any(n.startswith("numpy/") for n in names), f"{w} carries numpy"
                    for n in names:
                        files[n] = w
                        if not NATIVE.search(n):
                            continue
                        natives += 1
                        data = wz.read(n)
                        kind = binary_kind(data[:64])
                        kind = pe_machine(data) if kind == "pe" else kind
                        if kind != want_binary:
                            bad.append(f"{w}: {n} is {kind}")
                        elif any(t in n for t in other_tags):
                            bad.append(f"{w}: {n} is for another Python")
                (Path(tmp) / "wheels" / w).unlink()
    assert not bad, bad[:10]
    missing = []
    for mod in addon_imports():
        if target in NO_TORCH and mod.split(".")[0] == "torch":
            continue                    # the user installs it (preferences.torch_install_command)
        rel = mod.replace(".", "/")
        cands = [f"{rel}/__init__.py", f"{rel}.py"] + [rel + s for s in ext]
        if not any(c in files for c in cands):
            missing.append(mod)
    assert not missing, f"modules the add-on imports that the zip lacks: {missing}"
    return {"wheels": len(in_zip), "native_files": natives,
            "modules_checked": len(addon_imports()),
            "torch": any(w.startswith("torch-") for w in in_zip)}


# ---- install tests through Blender's extension install path ---------------------------------

INSTALL_TEST = textwrap.dedent(r'''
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
''')


def bpy_venv_42() -> Path:
    """build/venv-bpy42: Python 3.11 with only the newest bpy 4.2 LTS (and its numpy 1.26)."""
    venv = BUILD / "venv-bpy42"
    py = venv / "bin" / "python"
    if not (py.exists() and subprocess.run([py, "-c", "import bpy"], capture_output=True,
                                           env=dict(os.environ, PYTHONPATH="")).returncode == 0):
        run(getattr(sys, "_base_executable", sys.executable), "-m", "venv", venv)
        run(py, "-m", "pip", "install", "-q", BPY42, "numpy==1.26.4")
    return py


BPY42 = "bpy==4.2.23"       # the newest bpy 4.2.x (LTS) on PyPI


def install_test(zip_path: Path, python: Path, mode: str) -> dict:
    """Install the zip into a bpy module through Blender's extension install path, in a fresh
    user folder; mode "run": Pose from Sketch with the networks, "import": no torch bundled,
    "refuse": a zip for another platform or Blender, which Blender must refuse."""
    with tempfile.TemporaryDirectory(prefix="sketch2pose_user_") as user:
        env = dict(os.environ, BLENDER_USER_RESOURCES=user, OMP_NUM_THREADS="1")
        env.pop("PYTHONPATH", None)        # the add-on must come from the installed zip
        env.pop("SKETCH2POSE_SITE_PACKAGES", None)
        script = Path(user) / "install_test.py"
        script.write_text(INSTALL_TEST)
        t0 = time.time()
        proc = run(python, script, zip_path, EXAMPLE, mode, ROOT / "tests" / "panel_check.py",
                   env=env, cwd=user,
                   capture_output=True, text=True, check=False)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
        if proc.returncode != 0 or not lines:
            raise AssertionError(f"install test of {zip_path.name} in {python} failed:\n"
                                 f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
        report = json.loads(lines[-1])
        report["wall_seconds"] = round(time.time() - t0, 1)
    if mode == "run":
        assert report["bones"] == 55, report
    if mode == "refuse":                  # Blender's own message says why
        said = [ln for ln in (proc.stdout + proc.stderr).splitlines() if "sketch2pose:" in ln]
        assert any("isn't one of" in ln or "version" in ln for ln in said), said
        report["message"] = said[0].strip()
    return report


def package_in_venv(argv) -> int:
    """Build the Blender extension zips and test-install them (``python3 build.py package``)."""
    ap = argparse.ArgumentParser(prog="build.py package", description=PACKAGE_DOC.split("\n\n")[0],
                                 epilog=f"targets: {', '.join(TARGETS)}")
    ap.add_argument("--all-platforms", action="store_true", help="build all six zips")
    ap.add_argument("--target", action="append", choices=TARGETS,
                    help="build this target (repeatable); default: this machine's")
    ap.add_argument("--no-install-test", action="store_true")
    args = ap.parse_args(argv)
    targets = list(TARGETS) if args.all_platforms else (args.target or [host_target()])
    summary = {}
    for target in targets:
        t0 = time.time()
        wheels = resolve(target)
        download(target, wheels)
        zip_path = build(target, stage(target, [w["file"] for w in wheels]))
        checks = check_zip(zip_path, target, resolve(target, BUILD / "resolve" / f"{target}.check.json"))
        summary[target] = {"zip": str(zip_path.relative_to(ROOT)),
                           "MB": round(zip_path.stat().st_size / 1e6, 1), **checks,
                           "build_seconds": round(time.time() - t0, 1)}
        print(f"checked {zip_path.name}: {json.dumps(checks)}", flush=True)
    if not args.no_install_test:
        tests = []
        if "linux-x64-py311" in targets:
            z = zip_name("linux-x64-py311")
            tests += [("bpy 5.0.1", z, PY, "run"), ("bpy 4.2", z, bpy_venv_42(), "run")]
        if "linux-x64-py313" in targets:
            setup313()
            tests.append(("bpy 5.2.3", zip_name("linux-x64-py313"), PY313, "import"))
        # the wrong zip gets Blender's own refusal
        if {"linux-x64-py311", "linux-x64-py313"} <= set(targets):
            tests += [("bpy 5.2.3", zip_name("linux-x64-py311"), PY313, "refuse"),
                      ("bpy 5.0.1", zip_name("linux-x64-py313"), PY, "refuse")]
        if "windows-x64-py311" in targets:
            tests.append(("bpy 5.0.1", zip_name("windows-x64-py311"), PY, "refuse"))
        for label, z, python, mode in tests:
            report = install_test(z, python, mode)
            print(f"install test OK ({label}, {z.name}):", json.dumps(report, indent=1), flush=True)
            key = "refused by" if mode == "refuse" else "install"
            summary[z.stem.split("-", 2)[2]][f"{key} {report['blender']}"] = report["wall_seconds"]
    print(json.dumps(summary, indent=1))
    return 0


COMMANDS = {"setup": lambda a: setup(), "setup313": lambda a: setup313(), "demo": demo,
            "test": test, "test313": test313, "package": package, "_package": package_in_venv}

if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in COMMANDS:
        sys.exit(__doc__)
    try:
        COMMANDS[sys.argv[1]](sys.argv[2:])
    except subprocess.CalledProcessError as e:
        sys.exit(e.returncode)
