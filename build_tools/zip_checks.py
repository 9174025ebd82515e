"""The checks of a built extension zip that need no Blender: its manifest, its wheels against
pip's resolution, their native files' platform and Python, and every module the add-on imports.
"""
from __future__ import annotations

import ast
import re
import sys
import tempfile
import tomllib
import zipfile
from pathlib import Path

from .targets import (BLENDER_MODULES, INDIRECT_IMPORTS, NO_TORCH, OPTIONAL_IMPORTS, PLATFORMS,
                      PYTHONS, split_target)

ROOT = Path(__file__).resolve().parent.parent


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
    for p in (ROOT / "sketch2pose_addon").glob("*.py"):
        found.update(re.findall(r'"((?:scipy|trimesh|cv2|onnxruntime)(?:\.\w+)*)"',
                                p.read_text()))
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


def check_zip(zip_path: Path, target: str, resolution: list[dict]) -> dict:
    """The checks that need no Blender, against what pip resolved for the target
    (``build.resolve``); raises AssertionError naming what is wrong."""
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
