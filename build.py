#!/usr/bin/env python3
"""Set up, demo, test and package the Sketch2Pose add-on.

    python3 build.py demo      # set up .venv/ and pose the bundled example sketch
    python3 build.py test      # set up .venv/ and run the test suite
    python3 build.py package   # build the Blender extension zip into dist/
    python3 build.py setup     # only create/refresh .venv/

Runs under any Python 3.11; everything else happens inside ``.venv/``.
"""
from __future__ import annotations

import argparse
import base64
import csv
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import textwrap
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
PY = VENV / "bin" / "python"
STAMP = VENV / ".requirements.sha1"
REQUIREMENTS = ROOT / "requirements.txt"
EXAMPLE = ROOT / "sketch2pose_addon" / "examples" / "char1.png"


def run(*cmd, check=True, **kw):
    print("+", " ".join(map(str, cmd)), flush=True)
    return subprocess.run([str(c) for c in cmd], check=check, **kw)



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


def package(args) -> None:
    setup()
    # inside .venv: bpy's bundled extension CLI and the install test need it
    run(PY, Path(__file__).resolve(), "_package", *args, cwd=ROOT)


# ---- packaging (runs inside .venv) ----------------------------------------------------------

PACKAGE_DOC = """Build the Blender extension zip and test-install it (``python3 build.py package``).

    python3 build.py package [--with-torch] [--no-install-test]

1. Stages ``build/extension/sketch2pose/``: the add-on package (``sketch2pose_addon/``) as the
   extension's root package, ``retarget/`` inside it, the committed assets (``models/*.onnx``,
   the body ``models/body_free.npz``, the pose prior/lifter ``models/*.pt``) under
   ``<package>/models`` (where ``core.paths.models_dir`` looks), the wheels the manifest
   lists under ``wheels/`` and ``blender_manifest.toml``.
2. Wheels come from ``build/wheelhouse/``; missing ones are fetched once with
   ``pip download`` (pinned by the file names in the manifest). ``--with-torch`` also repacks
   the .venv's CPU torch (from its installed RECORD) and its pure-Python dependencies into
   wheels and lists them: a zip of ~300 MB instead of ~120 MB.
3. Validates and builds with the extension CLI bundled with bpy 5.0.1
   (``bl_pkg/cli/blender_ext.py validate|build``) into ``dist/``.
4. Install test: a fresh Python with ``BLENDER_USER_RESOURCES`` pointing at an empty temporary
   folder installs the zip with ``bpy.ops.extensions.package_install_files(repo="user_default",
   enable_on_install=True)``, checks the add-on, its wheels and its models come from the
   installed extension, and runs "Pose from Sketch" on the bundled example.
"""



STAGE = ROOT / "build" / "extension" / "sketch2pose"
WHEELHOUSE = ROOT / "build" / "wheelhouse"
DIST = ROOT / "dist"
MANIFEST = ROOT / "blender_manifest.toml"
SITE = ROOT / ".venv" / "lib" / "python3.11" / "site-packages"
EXT_CLI = SITE / "bpy" / "5.0" / "scripts" / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
ASSET_PATTERNS = ("*.onnx", "body_free.npz", "*.pt")
TORCH_DEPS = ("sympy", "mpmath", "networkx", "jinja2", "markupsafe", "filelock", "fsspec",
              "typing_extensions")
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.blend1")




def wheel_requirement(filename: str) -> str:
    """``scipy-1.17.1-cp311-...whl`` -> ``scipy==1.17.1``."""
    name, version = filename.split("-")[:2]
    return f"{name.replace('_', '-')}=={version}"


def ensure_wheels(names) -> None:
    WHEELHOUSE.mkdir(parents=True, exist_ok=True)
    missing = [n for n in names if not (WHEELHOUSE / n).exists()]
    if missing:
        run(sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
            "-d", WHEELHOUSE, *[wheel_requirement(n) for n in missing])
    still = [n for n in names if not (WHEELHOUSE / n).exists()]
    if still:
        sys.exit(f"wheels not found after pip download: {', '.join(still)}")


def _record_hash(data: bytes) -> str:
    return "sha256=" + base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(
        b"=").decode()


def repack_installed(dist_name: str) -> str:
    """Rebuild a wheel from an installed distribution in the .venv (its RECORD lists the files).
    Returns the wheel's file name in the wheelhouse."""
    info = next(SITE.glob(f"{dist_name}-*.dist-info"), None) or next(
        (p for p in SITE.glob("*.dist-info")
         if p.name.lower().startswith(dist_name.lower().replace("-", "_") + "-")), None)
    if info is None:
        sys.exit(f"{dist_name} is not installed in {SITE}")
    tags = [line.split(":", 1)[1].strip() for line in (info / "WHEEL").read_text().splitlines()
            if line.startswith("Tag:")]
    name, version = info.name[:-len(".dist-info")].rsplit("-", 1)
    wheel = f"{name}-{version}-{tags[0]}.whl"
    target = WHEELHOUSE / wheel
    if target.exists():
        return wheel
    files = []
    for row in csv.reader((info / "RECORD").read_text().splitlines()):
        rel = row[0]
        if rel.startswith("..") or rel.endswith(".pyc") or "__pycache__" in rel:
            continue
        if (SITE / rel).is_file():
            files.append(rel)
    record_name = f"{info.name}/RECORD"
    tmp = target.with_suffix(".tmp")
    rows = []
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=6) as z:
        for rel in files:
            if rel == record_name:
                continue
            data = (SITE / rel).read_bytes()
            z.writestr(rel, data)
            rows.append((rel, _record_hash(data), str(len(data))))
        rows.append((record_name, "", ""))
        text = "".join(",".join(r) + "\n" for r in rows)
        z.writestr(record_name, text)
    tmp.rename(target)
    print(f"repacked {dist_name} from the .venv: {wheel} ({target.stat().st_size / 1e6:.0f} MB)")
    return wheel


def stage(with_torch: bool) -> list[str]:
    manifest = tomllib.loads(MANIFEST.read_text())
    wheels = [Path(w).name for w in manifest.get("wheels", [])]
    ensure_wheels(wheels)
    extra = []
    if with_torch:
        extra = [repack_installed("torch")] + [repack_installed(d) for d in TORCH_DEPS]
    if STAGE.exists():
        shutil.rmtree(STAGE)
    shutil.copytree(ROOT / "sketch2pose_addon", STAGE, ignore=IGNORE)
    if (ROOT / "retarget" / "__init__.py").exists():
        shutil.copytree(ROOT / "retarget", STAGE / "retarget", ignore=IGNORE)
    models = STAGE / "models"
    models.mkdir()
    assets = sorted({p for pat in ASSET_PATTERNS for p in (ROOT / "models").glob(pat)})
    for p in assets:
        shutil.copy2(p, models / p.name)
    for name in ("README.md",):
        if (ROOT / "models" / name).exists():
            shutil.copy2(ROOT / "models" / name, models / name)
    (STAGE / "wheels").mkdir()
    for w in wheels + extra:
        shutil.copy2(WHEELHOUSE / w, STAGE / "wheels" / w)
    text = MANIFEST.read_text()
    if extra:
        listed = "".join(f'  "./wheels/{w}",\n' for w in extra)
        text = re.sub(r"(wheels = \[\n)", lambda m: m.group(1) + listed, text, count=1)
    (STAGE / "blender_manifest.toml").write_text(text)
    print(f"staged {STAGE}: assets {[p.name for p in assets]}, {len(wheels + extra)} wheels")
    return wheels + extra


def build(suffix: str = "") -> Path:
    run(sys.executable, EXT_CLI, "validate", STAGE)
    DIST.mkdir(exist_ok=True)
    manifest = tomllib.loads(MANIFEST.read_text())
    out = DIST / f"{manifest['id']}-{manifest['version']}{suffix}.zip"
    out.unlink(missing_ok=True)
    run(sys.executable, EXT_CLI, "build", "--source-dir", STAGE, "--output-filepath", out)
    run(sys.executable, EXT_CLI, "validate", out)
    print(f"built {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return out


INSTALL_TEST = textwrap.dedent(r'''
    import json, os, sys, time
    t0 = time.time()
    sys.modules.setdefault("triton", None)
    import bpy
    zip_path, sketch, joints = sys.argv[1:4]
    user = os.environ["BLENDER_USER_RESOURCES"]
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                             enable_on_install=True)
    mod = "bl_ext.user_default.sketch2pose"
    assert mod in bpy.context.preferences.addons, sorted(bpy.context.preferences.addons.keys())
    pkg = sys.modules[mod]
    assert pkg.__file__.startswith(user), pkg.__file__
    from importlib import import_module
    paths = import_module(mod + ".core.paths")
    assert str(paths.models_dir()).startswith(user), paths.models_dir()
    # the wheels were installed into the extensions' site-packages; put it before the
    # .venv that runs this test so the add-on really runs on the bundled wheels
    ext_site = next(p for p in sys.path if p.startswith(user) and p.endswith("site-packages"))
    sys.path.remove(ext_site)
    sys.path.insert(0, ext_site)
    import cv2, onnxruntime, scipy, trimesh
    mods = [cv2, onnxruntime, scipy, trimesh]
    if os.environ.get("S2P_WITH_TORCH"):      # torch must come from the zip too
        sys.modules.pop("torch", None)
        import torch
        mods.append(torch)
    from_ext = {m.__name__: m.__file__.startswith(user) for m in mods}
    assert all(from_ext.values()), from_ext
    import_module(mod + ".retarget")          # the retarget package travels inside
    shipped = sorted(p.name for p in paths.models_dir().iterdir())
    assert "body_free.npz" in shipped, shipped
    s = bpy.context.scene.sketch2pose
    s.image_path = sketch
    s.keypoints_path = joints
    assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
    arm = s.armature
    print(json.dumps({"installed": pkg.__file__, "models": str(paths.models_dir()),
                      "wheels_from_extension": from_ext, "bones": len(arm.data.bones),
                      "body_vertices": len(s.body.data.vertices), "models_shipped": shipped,
                      "seconds": round(time.time() - t0, 1)}))
''')


def install_test(zip_path: Path, with_torch: bool = False) -> None:
    sketch = EXAMPLE
    # the hand-made joints: tests the install, not the networks' accuracy
    ann = json.loads(EXAMPLE.with_name("char1.annotation.json").read_text())["keypoints"]
    names = ("head", "neck", "pelvis", "left_shoulder", "left_elbow", "left_wrist",
             "right_shoulder", "right_elbow", "right_wrist", "left_hip", "left_knee",
             "left_ankle", "right_hip", "right_knee", "right_ankle")
    joints_file = Path(tempfile.mkdtemp()) / "char1_joints.json"
    joints_file.write_text(json.dumps({"keypoints": {n: ann[n] for n in names}}))
    joints = str(joints_file)
    with tempfile.TemporaryDirectory(prefix="sketch2pose_user_") as user:
        env = dict(os.environ, BLENDER_USER_RESOURCES=user, OMP_NUM_THREADS="1")
        if with_torch:
            env["S2P_WITH_TORCH"] = "1"
        env.pop("PYTHONPATH", None)        # the add-on must come from the installed zip
        script = Path(user) / "install_test.py"
        script.write_text(INSTALL_TEST)
        proc = run(sys.executable, script, zip_path, sketch, joints, env=env, cwd=user,
                   capture_output=True, text=True, check=False)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
        if proc.returncode != 0 or not lines:
            print(proc.stdout[-3000:], proc.stderr[-3000:])
            sys.exit("install test FAILED")
        report = json.loads(lines[-1])
        print("install test OK:", json.dumps(report, indent=1))
        if report["bones"] != 55:
            sys.exit("install test FAILED: the armature does not have 55 bones")


def package_in_venv(argv) -> int:
    """Build the Blender extension zip and test-install it (``python3 build.py package``)."""
    ap = argparse.ArgumentParser(prog="build.py package", description=PACKAGE_DOC.split("\n\n")[0])
    ap.add_argument("--with-torch", action="store_true",
                    help="repack the .venv's CPU torch into the zip (~+200 MB)")
    ap.add_argument("--no-install-test", action="store_true")
    args = ap.parse_args(argv)
    stage(args.with_torch)
    zip_path = build("-with-torch" if args.with_torch else "")
    if not args.no_install_test:
        install_test(zip_path, args.with_torch)
    return 0


COMMANDS = {"setup": lambda a: setup(), "demo": demo, "test": test, "package": package,
            "_package": package_in_venv}

if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in COMMANDS:
        sys.exit(__doc__)
    try:
        COMMANDS[sys.argv[1]](sys.argv[2:])
    except subprocess.CalledProcessError as e:
        sys.exit(e.returncode)
