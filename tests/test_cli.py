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


def test_paper_quality_run(tmp_path, capsys):
    """--quality paper: the paper's way (EFT on the lifter, full mesh, cubic f) end to end."""
    good = _write(tmp_path / "good.json", {"keypoints": {k: v + [1.0] for k, v in CHAR1.items()}})
    rc = cli.main([str(EXAMPLE), "--out", str(tmp_path / "o"), "--keypoints", good,
                   "--quality", "paper", *FAST])
    assert rc == 0, capsys.readouterr().err
    d = json.loads((tmp_path / "o" / "char1.json").read_text())
    assert d["extras"]["quality"] == "paper"
    assert d["extras"]["naturalness"] == "lifter (EFT)"
    assert d["extras"]["foreshortening"] == "paper"
    j = np.array([d["joints_3d"][n] for n in SMPLX_JOINT_NAMES])
    assert np.isfinite(j).all() and j[15, 1] > j[0, 1] + 0.3          # upright, head up
    # facing the viewer as drawn: the character's left wrist (image right) at larger x
    lw, rw = SMPLX_JOINT_NAMES.index("left_wrist"), SMPLX_JOINT_NAMES.index("right_wrist")
    assert j[lw, 0] > j[rw, 0], "fitted facing away: left and right swapped"
    # the fitted joints land on the drawn ones through the result's camera
    cam = d["extras"]["camera"]
    s, (cx, cy) = cam["metres_per_pixel"], cam["origin_px"]
    from sketch2pose_addon.core.joint_names import KEYPOINT_SMPLX_INDICES
    px = np.stack([cx + j[list(KEYPOINT_SMPLX_INDICES), 0] / s,
                   cy - j[list(KEYPOINT_SMPLX_INDICES), 1] / s], -1)
    drawn = np.array([CHAR1[n] for n in KEYPOINT_NAMES if n in CHAR1], float)
    fitted = px[[KEYPOINT_NAMES.index(n) for n in KEYPOINT_NAMES if n in CHAR1]]
    assert np.median(np.linalg.norm(fitted - drawn, axis=1)) < 60     # "fast": 42 px


def test_joints_file_for_another_image_size_fits_the_same(tmp_path, capsys):
    """A joints file written for a copy of the sketch twice as big ("image" size) is scaled
    onto the sketch: the same pose as the file in the sketch's own pixels (one process, so
    both fits run the same code)."""
    own = _write(tmp_path / "own.json", {"keypoints": {k: v + [1.0] for k, v in CHAR1.items()}})
    big = _write(tmp_path / "big.json", {"image": {"width": 1016, "height": 1204},
                                         "keypoints": {k: [2 * v[0], 2 * v[1], 1.0]
                                                       for k, v in CHAR1.items()}})
    for name, joints in (("own", own), ("big", big)):
        rc = cli.main([str(EXAMPLE), "--out", str(tmp_path / name), "--keypoints", joints,
                       "--mode", "reprojection", *FAST])
        assert rc == 0, capsys.readouterr().err
    d = json.loads((tmp_path / "own" / "char1.json").read_text())
    d2 = json.loads((tmp_path / "big" / "char1.json").read_text())
    assert d2["keypoints"]["left_wrist"] == [449.0, 278.0, 1.0]
    j = np.array([d["joints_3d"][n] for n in SMPLX_JOINT_NAMES])
    j2 = np.array([d2["joints_3d"][n] for n in SMPLX_JOINT_NAMES])
    assert np.abs(j - j2).max() < 1e-4


def test_joints_file_scaling():
    from sketch2pose_addon.core.joints_file import scale_to_image
    kp = np.array([[10.0, 20.0, 0.5]] * 18)
    assert np.allclose(scale_to_image(kp, None, (50, 50)), kp)
    assert np.allclose(scale_to_image(kp, (50, 50), (50, 50)), kp)
    assert np.allclose(scale_to_image(kp, (100, 40), (50, 80))[0], [5.0, 40.0, 0.5])


def test_same_named_images_get_their_own_outputs():
    assert cli.output_stems(["a/char1.png", "b/char1.png", "c/char1.jpg", "x.png"]) == [
        "char1", "char1_", "char1__", "x"]


def test_batch_takes_the_command_lines_fit_options():
    """One parser for the fit options: what the CLI accepts the batch accepts, same values."""
    import argparse
    argv = ["a.png", "--out", "o", "--mode", "reprojection", "--quality", "paper",
            "--lambda-f", "3", "--no-contacts", "--foreshortening", "lifter", "--threads", "1"]
    ap = cli.add_fit_arguments(argparse.ArgumentParser())
    ours = vars(cli.parse_args(argv))
    shared = vars(ap.parse_args(argv))
    assert {k: ours[k] for k in shared} == shared
    opt = cli.fit_options(cli.parse_args(argv))
    assert (opt.mode, opt.quality, opt.lambda_f, opt.use_contacts, opt.foreshortening) == (
        "reprojection", "paper", 3.0, False, "lifter")
    src = (ROOT / "sketch2pose_addon" / "batch.py").read_text()
    assert "cli.add_fit_arguments(ap)" in src and "cli.fit_options(" in src
    assert "--lambda-f" not in src and "--quality" not in src


def test_animated_gif_is_posed_from_its_first_frame(tmp_path, capsys):
    """OpenCV's image codecs refuse GIF: the first frame is read (FFmpeg), the second
    (mirrored) frame is not what gets fitted."""
    import cv2
    from sketch2pose_addon.core.image_io import load_image
    src = cv2.imread(str(EXAMPLE), cv2.IMREAD_GRAYSCALE)
    gif = tmp_path / "anim.gif"            # OpenCV writes no GIF: written here by hand
    _write_gif(gif, [src, np.ascontiguousarray(src[:, ::-1])])
    first = load_image(gif)
    assert first.shape == src.shape + (3,)
    assert np.abs(first[:, :, 0].astype(int) - src).max() <= 1           # the first frame
    assert (first[:, :, 0] == first[:, :, 2]).all()
    good = _write(tmp_path / "good.json", {"keypoints": {k: v + [1.0] for k, v in CHAR1.items()}})
    rc = cli.main([str(gif), "--out", str(tmp_path / "o"), "--keypoints", good,
                   "--mode", "reprojection", *FAST])
    assert rc == 0, capsys.readouterr().err
    assert json.loads((tmp_path / "o" / "anim.json").read_text())["image"]["width"] == 508


def _write_gif(path, frames_grey):
    """A minimal animated GIF89a of grey frames (a 256-grey palette, so lossless): one LZW
    stream per frame with a clear code before every 254 codes (the code size stays 9 bits)."""
    h, w = frames_grey[0].shape[:2]
    pal = np.repeat(np.arange(256, dtype=np.uint8)[:, None], 3, 1)
    out = bytearray(b"GIF89a" + w.to_bytes(2, "little") + h.to_bytes(2, "little")
                    + bytes([0xF7, 0, 0]) + pal.tobytes())
    out += b"\x21\xff\x0bNETSCAPE2.0\x03\x01\x00\x00\x00"            # loop forever
    for idx in frames_grey:
        out += b"\x21\xf9\x04\x00\x0a\x00\x00\x00"                    # 0.1 s per frame
        out += b"\x2c" + bytes(4) + w.to_bytes(2, "little") + h.to_bytes(2, "little") + b"\x00"
        out += b"\x08"                                                # LZW minimum code size
        codes, bits, nbits = bytearray(), 0, 0
        clear, end = 256, 257

        def put(code):
            nonlocal bits, nbits
            bits |= code << nbits
            nbits += 9
            while nbits >= 8:
                codes.append(bits & 0xFF)
                bits >>= 8
                nbits -= 8

        flat = idx.ravel()
        for i in range(0, len(flat), 254):
            put(clear)
            for v in flat[i:i + 254]:
                put(int(v))
        put(end)
        if nbits:
            codes.append(bits & 0xFF)
        for i in range(0, len(codes), 255):
            chunk = codes[i:i + 255]
            out += bytes([len(chunk)]) + chunk
        out += b"\x00"
    out += b"\x3b"
    path.write_bytes(bytes(out))


def test_an_unsure_facing_gets_a_line_naming_the_other_reading(tmp_path):
    from sketch2pose_addon.cli import facing_note
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"extras": {"facing": {"value": "toward", "confidence": 0.62,
                                                      "source": "network", "unsure": True}}}))
    assert facing_note(path) == ("facing unsure (62 %, read as toward): if the figure faces "
                                 "away, run again with --facing away")
    path.write_text(json.dumps({"extras": {"facing": {"value": "away", "confidence": 0.9,
                                                      "source": "network", "unsure": False}}}))
    assert facing_note(path) == ""


def test_unsure_contacts_get_a_line_and_all_contacts_closes_them(tmp_path):
    """A result with contacts found but not closed says so, naming them and the two ways to
    close them; ``--all-contacts`` is the fit that closes every found contact."""
    from sketch2pose_addon.cli import suggestions_note
    path = tmp_path / "r.json"
    maybe = {"bones": ["left_knee", "left_wrist"], "points": [[1, 2], [3, 4], [5, 1]],
             "confidence": 0.64}
    path.write_text(json.dumps({"extras": {"contacts_suggested": [maybe]}}))
    assert suggestions_note(path) == (
        "1 contact(s) not sure enough to close (maybe left_wrist-left_knee 64 %): "
        "--all-contacts closes them, --touch HAND:PART puts one hand on a part")
    path.write_text(json.dumps({"extras": {}}))
    assert suggestions_note(path) == ""
    from sketch2pose_addon.core.contacts import SURE
    assert cli.fit_options(cli.parse_args(["a.png", "--out", "o"])).contact_sure == SURE
    assert cli.fit_options(cli.parse_args(["a.png", "--out", "o", "--all-contacts"])
                           ).contact_sure == 0.0


def test_touch_closes_a_hand_and_a_result_file_keeps_it(good_run, tmp_path, capsys):
    """``--touch left:head``: the result lists the artist's contact with its gap, and the result
    fed back as ``--keypoints`` fits it again; a malformed or own-arm touch is a usage error."""
    _, out, _ = good_run
    good = str(out.parent / "good.json")
    args = [str(EXAMPLE), "--keypoints", good, "--facing", "toward", *FAST]
    assert cli.main([*args, "--out", str(tmp_path / "t"), "--touch", "left:head"]) == 0
    d = json.loads((tmp_path / "t" / "char1.json").read_text())
    (c,) = [c for c in d["contacts"] if c.get("touch")]
    assert c["touch"] == ["left", "head"] and c["gap_m"] >= 0.0
    assert cli.main([str(EXAMPLE), "--keypoints", str(tmp_path / "t" / "char1.json"), *FAST,
                     "--out", str(tmp_path / "again")]) == 0
    d2 = json.loads((tmp_path / "again" / "char1.json").read_text())
    assert [c["touch"] for c in d2["contacts"] if c.get("touch")] == [["left", "head"]]
    free = json.loads((out / "char1.json").read_text())
    w, h = (np.array(r["joints_3d"]["left_wrist"]) for r in (d, free))
    head = np.array(free["joints_3d"]["head"])
    assert np.linalg.norm(w - np.array(d["joints_3d"]["head"])) < np.linalg.norm(h - head)
    capsys.readouterr()
    for bad, why in (("left-head", "give HAND:PART"), ("left:left_elbow", "own arm")):
        with pytest.raises(SystemExit) as e:
            cli.main([*args, "--out", str(tmp_path / "bad"), "--touch", bad])
        assert e.value.code == 2 and why in capsys.readouterr().err
