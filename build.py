#!/usr/bin/env python3
"""Set up, demo, test and package the Sketch2Pose add-on.

    python3 build.py demo      # set up .venv/ and pose the bundled example sketch
    python3 build.py test      # set up .venv/ and run the test suite
    python3 build.py package   # build the Blender extension zip into dist/
    python3 build.py setup     # only create/refresh .venv/

Runs under any Python 3.11; everything else happens inside ``.venv/``.
"""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
PY = VENV / "bin" / "python"
STAMP = VENV / ".requirements.sha1"
REQUIREMENTS = ROOT / "requirements.txt"
EXAMPLE = ROOT / "examples" / "char1.png"


def run(*cmd, **kw):
    print("+", " ".join(map(str, cmd)), flush=True)
    subprocess.run([str(c) for c in cmd], check=True, **kw)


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
    run(PY, ROOT / "tools" / "package_extension.py", *args, cwd=ROOT)


COMMANDS = {"setup": lambda a: setup(), "demo": demo, "test": test, "package": package}

if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in COMMANDS:
        sys.exit(__doc__)
    try:
        COMMANDS[sys.argv[1]](sys.argv[2:])
    except subprocess.CalledProcessError as e:
        sys.exit(e.returncode)
