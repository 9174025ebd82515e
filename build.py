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
import time
import tomllib
from pathlib import Path
from urllib.parse import unquote

from build_tools.targets import (NO_TORCH, PLATFORMS, PYTHONS, RUNTIME, TARGETS,
                                 split_target)
from build_tools.zip_checks import check_zip

ROOT = Path(__file__).resolve().parent
TOOLS = ROOT / "build_tools"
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
        log = Path(tmp) / "outcomes.txt"
        log.touch()
        env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{TOOLS}", S2P_TEST313_LOG=str(log))
        rc = run(PY313, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "torch_probe",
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
# what the core loads (keypoints.MODEL_NAME, body_model.FREE_BODY_FILE, prior.LIFTER_FILE /
# PRIOR_FILE); training checkpoints kept in models/ (sketchnet_v3_*.pt) stay out of the zip
ASSET_PATTERNS = ("*.onnx", "body_free.npz", "pose_lifter.pt", "pose_prior.pt")
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.blend1")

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
        run(sys.executable, TOOLS / "pip_with_markers.py", json.dumps(markers), "install", "-q",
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


# ---- install tests through Blender's extension install path ---------------------------------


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
        t0 = time.time()
        proc = run(python, TOOLS / "install_test.py", zip_path, EXAMPLE, mode, ROOT / "tests" / "panel_check.py",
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
