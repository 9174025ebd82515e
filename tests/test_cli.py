"""The command line on given joints: result files per interfaces.md, bad input, feeding back."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sketch2pose_addon import cli
from sketch2pose_addon.core.errors import InputError
from sketch2pose_addon.core.joints_file import load_joints_file
from sketch2pose_addon.core.joint_names import (KEYPOINT_NAMES, SMPLX_JOINT_NAMES,
                                                SMPLX_PARAM_SIZES)

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "sketch2pose_addon" / "examples" / "char1.png"

# char1's drawn joints (sketch2pose_addon/examples/char1.annotation.json), in the 18-keypoint names
CHAR1 = {"head": [231, 119], "neck": [247, 232], "pelvis": [264, 397],
         "left_shoulder": [343, 218], "left_elbow": [396, 245], "left_wrist": [449, 278],
         "right_shoulder": [151, 245], "right_elbow": [99, 278], "right_wrist": [46, 311],
         "left_hip": [337, 390], "left_knee": [376, 456], "left_ankle": [409, 549],
         "right_hip": [191, 404], "right_knee": [165, 476], "right_ankle": [138, 556]}
FAST = ["--threads", "1"]


def _write(path, obj):
    path.write_text(json.dumps(obj) if not isinstance(obj, str) else obj)
    return str(path)


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    """One CLI process (as a user runs it): a good image + four bad inputs; the good one
    completes, each bad one gets one stderr line, exit status 1."""
    tmp = tmp_path_factory.mktemp("cli")
    good = _write(tmp / "good.json", {"keypoints": {k: v + [1.0] for k, v in CHAR1.items()}})
    nan = _write(tmp / "nan.json", '{"keypoints": {"head": [NaN, 3, 1], "neck": [1, 2, 1]}}')
    other = _write(tmp / "other.json", {"keypoints": {"nose": [1, 2], "root": [3, 4],
                                                      **CHAR1}})
    few = _write(tmp / "few.json", {"keypoints": {"head": [1, 2], "neck": [5, 50]}})
    broken = tmp / "broken.png"
    broken.write_bytes(b"this is not an image, only text")
    out = tmp / "out"
    images = [str(EXAMPLE), str(EXAMPLE), str(EXAMPLE), str(EXAMPLE), str(broken)]
    cmd = [sys.executable, "-m", "sketch2pose_addon.cli", *images, "--out", str(out),
           "--preview", *FAST]
    for k in (good, nan, other, few, good):
        cmd += ["--keypoints", k]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    return p, out, tmp


def test_bad_inputs_fail_alone_with_one_line_each(good_run):
    p, out, _ = good_run
    assert p.returncode == 1, p.stderr
    lines = [l for l in p.stderr.splitlines() if l.startswith("sketch2pose:")]
    assert len(lines) == 4, p.stderr
    assert "non-finite" in lines[0] or "not finite" in lines[0]
    assert "nose" in lines[1] and "18-keypoint" in lines[1]
    assert "only 2 of 18 joints" in lines[2]
    assert "broken.png" in lines[3] and "readable" in lines[3]
    assert (out / "char1.json").exists() and (out / "char1.npz").exists()
    assert (out / "char1_preview.png").stat().st_size > 1000
    assert not (out / "broken.json").exists()


def test_result_json_matches_interfaces(good_run):
    _, out, _ = good_run
    d = json.loads((out / "char1.json").read_text())
    assert d["format"] == "sketch2pose-result/1"
    assert d["image"] == {"path": str(EXAMPLE), "width": 508, "height": 602}
    assert list(d["keypoints"]) == list(KEYPOINT_NAMES)
    assert d["keypoints"]["left_wrist"] == [449.0, 278.0, 1.0]
    assert d["keypoints"]["spine"][2] == 0.0 and d["keypoints"]["left_toe"][2] == 0.0
    assert isinstance(d["contacts"], list)
    assert set(d["smplx"]) == set(SMPLX_PARAM_SIZES)
    for k, n in SMPLX_PARAM_SIZES.items():
        assert len(d["smplx"][k]) == n and all(np.isfinite(d["smplx"][k]))
    assert d["smplx"]["betas"] == [0.0] * 10
    assert list(d["joints_3d"]) == list(SMPLX_JOINT_NAMES)
    j = np.array([d["joints_3d"][n] for n in SMPLX_JOINT_NAMES])
    assert j.shape == (55, 3) and np.isfinite(j).all()
    # viewer frame: head above pelvis, the character's left (image right) at larger x
    assert j[15, 1] > j[0, 1] + 0.3
    assert j[SMPLX_JOINT_NAMES.index("left_wrist"), 0] > j[SMPLX_JOINT_NAMES.index("right_wrist"), 0]
    height = j[:, 1].max() - j[:, 1].min()
    assert 1.0 < height < 2.2, f"metres: figure spans {height:.2f} m"
    assert set(d["timings_s"]) >= {"load", "keypoints", "contacts", "fit", "total"}
    npz = np.load(out / "char1.npz")
    assert str(npz["gender"]) == "neutral"
    for k, n in SMPLX_PARAM_SIZES.items():
        assert npz[k].dtype == np.float32 and npz[k].reshape(-1).shape == (n,)
        assert np.allclose(npz[k].reshape(-1), d["smplx"][k], atol=1e-6)


def test_result_json_feeds_back(good_run, tmp_path, capsys):
    _, out, _ = good_run
    d = json.loads((out / "char1.json").read_text())
    d["keypoints"]["left_wrist"] = [455.0, 200.0, 1.0]         # edited by hand
    edited = _write(tmp_path / "edited.json", d)
    rc = cli.main([str(EXAMPLE), "--out", str(tmp_path / "o"), "--keypoints", edited,
                   "--mode", "reprojection", *FAST])
    assert rc == 0, capsys.readouterr().err
    d2 = json.loads((tmp_path / "o" / "char1.json").read_text())
    assert d2["keypoints"]["left_wrist"] == [455.0, 200.0, 1.0]
    # the raised wrist is higher (viewer y up) than in the first fit
    w = SMPLX_JOINT_NAMES.index("left_wrist")
    e = SMPLX_JOINT_NAMES.index("left_elbow")
    lift = lambda r: r["joints_3d"][SMPLX_JOINT_NAMES[w]][1] - r["joints_3d"][SMPLX_JOINT_NAMES[e]][1]
    assert lift(d2) > lift(d) + 0.05


def test_keypoints_file_loader(tmp_path):
    f = _write(tmp_path / "k.json", {"image": {"width": 100, "height": 80},
                                     "keypoints": {"head": [1, 2], "neck": [3, 4, 0.5],
                                                   "pelvis": None}})
    kp, size = load_joints_file(f)
    assert size == (100, 80) and kp.shape == (18, 3)
    assert kp[0].tolist() == [1, 2, 1] and kp[1].tolist() == [3, 4, 0.5]
    assert kp[3].tolist() == [0, 0, 0] and kp[2].tolist() == [0, 0, 0]
    for text, reason in [("{", "not a JSON"), ('{"points": {}}', "no 'keypoints'"),
                         ('{"keypoints": {"head": [1]}}', "must be"),
                         ('{"keypoints": {"head": ["a", 2]}}', "must be")]:
        with pytest.raises(InputError, match=reason):
            load_joints_file(_write(tmp_path / "b.json", text))
    with pytest.raises(InputError, match="no such"):
        load_joints_file(tmp_path / "missing.json")
