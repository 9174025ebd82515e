"""The Blender extension zip, built and installed the way a user gets it.

``build.py package`` builds this machine's zip (``linux-x64-py311``) with Blender's own extension
CLI; the tests install it through Blender's extension install path
(``bpy.ops.extensions.package_install_files``) into the bpy 5.0.1 module of ``.venv`` and into
the newest bpy 4.2 LTS (``build/venv-bpy42``, made on first use), each with an empty user
folder, and run Pose from Sketch with the networks on the bundled sketch. The pip resolution of
all six targets (three platforms x Python 3.11/3.13) is checked here too; building and checking
the other five zips, the Python 3.13 install into bpy 5.2.3 and Blender's refusal of a wrong
zip is ``python3 build.py package --all-platforms`` (1.2 GB of wheels and a Python 3.13 with
bpy 5.2.3; by hand, about 11 minutes here).
"""
import ast
import importlib.util
import subprocess
import zipfile
from pathlib import Path

import pytest

from build_tools import zip_checks

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("build_script", ROOT / "build.py")
build = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(build)

TARGET = "linux-x64-py311"


@pytest.fixture(scope="module")
def linux_zip():
    """This machine's zip, built by ``build.py package`` (without its own install test)."""
    subprocess.run([str(build.PY), str(ROOT / "build.py"), "_package", "--target", TARGET,
                    "--no-install-test"], cwd=ROOT, check=True)
    path = build.zip_name(TARGET)
    assert path.is_file(), path
    return path


def test_zip_holds_what_pip_resolves_and_no_numpy(linux_zip):
    checks = zip_checks.check_zip(linux_zip, TARGET, build.resolve(TARGET))
    assert checks["torch"] and checks["native_files"] > 50, checks
    with zipfile.ZipFile(linux_zip) as z:
        names = z.namelist()
    assert not any(Path(n).name.startswith("numpy-") for n in names)
    for asset in ("models/sketch_keypoints.onnx", "models/body_free.npz",
                  "models/pose_prior.pt", "models/pose_lifter.pt", "retarget/__init__.py",
                  "examples/char1.png", "blender_manifest.toml"):
        assert asset in names, asset
    # the training checkpoints kept beside the assets do not travel with the extension
    assert not [n for n in names if n.startswith("models/sketchnet_")], names


@pytest.mark.parametrize("bpy_version", ["5.0.1", "4.2"])
def test_zip_installs_enables_and_poses(linux_zip, bpy_version):
    python = build.PY if bpy_version == "5.0.1" else build.bpy_venv_42()
    report = build.install_test(linux_zip, python, "run")
    assert report["blender"].startswith(bpy_version), report
    assert report["bones"] == 55 and report["body_vertices"] > 1000, report
    # the add-on's own compiled dependencies came from the extension, not the test's venv
    for name in ("torch", "cv2", "onnxruntime", "scipy", "trimesh", "embreex"):
        assert name in report["imported_from_extension"], (name, report)
    assert report["embree"], report
    assert report["numpy"].startswith("1.26"), report      # Blender's own numpy stayed
    # every sidebar panel of the posed scene drew, with names this Blender knows
    assert {"SKETCH2POSE_PT_main", "SKETCH2POSE_PT_correct", "SKETCH2POSE_PT_contacts",
            "SKETCH2POSE_PT_export"} <= set(report["panels_drawn"]), report["panels_drawn"]
    assert {"sketch2pose.swap_sides", "sketch2pose.flip_facing"} <= set(report["panel_buttons"])
    print(f"\ninstall test, bpy {report['blender']}: {report['wall_seconds']} s")


@pytest.mark.parametrize("target", build.TARGETS)
def test_every_target_resolves_for_its_own_platform(target, tmp_path):
    """pip with the target's markers: torch for Windows/macOS without the nvidia-* CUDA
    wheels, every compiled wheel tagged for the target, numpy never bundled."""
    plat, py = build.split_target(target)
    wheels = build.resolve(target, tmp_path / "report.json")
    names = {w["name"] for w in wheels}
    assert {"onnxruntime", "opencv-contrib-python-headless", "scipy", "trimesh",
            "embreex"} <= names, names
    assert ("torch" in names) == (target not in build.NO_TORCH), names
    assert "numpy" not in names
    assert not any(n.startswith(("nvidia-", "cuda-", "triton")) for n in names), names
    tag = {"linux-x64": "manylinux", "windows-x64": "win_amd64", "macos-arm64": "macosx"}[plat]
    for w in wheels:
        interp, abi, plat_tag = w["file"][:-4].split("-")[-3:]
        if plat_tag == "any":
            continue
        assert tag in plat_tag, w["file"]
        assert abi in (f"cp{py}", "abi3", "none"), w["file"]
        if abi == f"cp{py}":
            assert interp == f"cp{py}", w["file"]


def test_manifest_per_target_names_one_platform_and_the_blender_range():
    import tomllib
    for target in build.TARGETS:
        plat, py = build.split_target(target)
        m = tomllib.loads(build.target_manifest(target, ["a-1-py3-none-any.whl"]))
        assert m["platforms"] == [plat]
        assert m["wheels"] == ["./wheels/a-1-py3-none-any.whl"]
        if py == "311":
            assert (m["blender_version_min"], m["blender_version_max"]) == ("4.2.0", "5.1.0")
        else:
            assert m["blender_version_min"] == "5.1.0" and "blender_version_max" not in m


def test_torch_advice_names_the_pinned_torch():
    """The preferences' install command installs the torch version the add-on is tested with."""
    tree = ast.parse((ROOT / "sketch2pose_addon" / "preferences.py").read_text())
    consts = {t.id: n.value.value for n in tree.body if isinstance(n, ast.Assign)
              for t in n.targets if isinstance(t, ast.Name) and isinstance(n.value, ast.Constant)}
    assert consts["TORCH_REQUIREMENT"] == build.pinned_requirements()["torch"]
    assert consts["TORCH_INDEX"].endswith("/whl/cpu")


def test_addon_imports_are_found_by_the_check():
    mods = zip_checks.addon_imports()
    for name in ("torch", "cv2", "onnxruntime", "scipy.spatial", "trimesh.ray",
                 "embreex.rtcore_scene"):
        assert name in mods, mods
    assert not any(m.split(".")[0] in ("bpy", "numpy", "mathutils") for m in mods), mods
