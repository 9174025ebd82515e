"""The bad-input corpus: what people feed a sketch tool, through the panel (the operator in the
bpy module) and the batch. Every case gets a clear one-line message naming what is wrong and
leaves the scene -- objects, data-blocks, every pose bone -- exactly as it was.
"""
import json
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import bpy
import cv2
import numpy as np
import pytest
import torch

import sketch2pose_addon as addon
from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parent.parent
SKETCH = ROOT / "sketch2pose_addon" / "examples" / "char1.png"
ANN = json.loads((ROOT / "sketch2pose_addon" / "examples" / "char1.annotation.json")
                 .read_text())["keypoints"]
CHAR1 = {n: list(ANN[n]) + [1.0] for n in KEYPOINT_NAMES if n in ANN and not n.endswith("_toe")}


# ------------------------------------------------------------------------------ the scene
@pytest.fixture(scope="module")
def posed(tmp_path_factory):
    """A registered add-on and a scene that already holds a result (so "unchanged" also
    covers the previous pose)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    addon.register()
    joints = tmp_path_factory.mktemp("good") / "char1_joints.json"
    joints.write_text(json.dumps({"keypoints": CHAR1}))
    s = bpy.context.scene.sketch2pose
    s.image_source, s.image_path, s.keypoints_path = "FILE", str(SKETCH), str(joints)
    s.mode = "REPROJECTION"                   # the quick fit: the scene's state is what counts
    assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
    yield s, joints
    addon.unregister()


def snapshot():
    """Objects, data-blocks, every pose bone's matrix and the result stored on the armature."""
    bpy.context.view_layer.update()
    poses = {(o.name, pb.name): np.array(pb.matrix).round(6).tobytes()
             for o in bpy.data.objects if o.type == "ARMATURE" for pb in o.pose.bones}
    props = {o.name: str(o.get("sketch2pose_result", ""))[:2000] for o in bpy.data.objects}
    return (sorted(o.name for o in bpy.data.objects), len(bpy.data.meshes),
            len(bpy.data.armatures), len(bpy.data.images), len(bpy.data.curves),
            len(bpy.data.cameras), poses, props)


def refused(match, settings=None):
    """Press Pose from Sketch: it must fail with ``match`` in the message, in the panel's
    status line too, and change nothing."""
    before = snapshot()
    with pytest.raises(RuntimeError) as info:
        bpy.ops.sketch2pose.pose_from_sketch()
    msg = str(info.value)
    status = bpy.context.window_manager.sketch2pose_job
    assert match.lower() in msg.lower(), msg
    assert status.message_is_error and match.lower() in status.message.lower(), status.message
    assert "Traceback" not in status.message and "\n" not in status.message.strip()
    assert not status.running
    assert snapshot() == before
    return status.message


@pytest.fixture
def use(posed, tmp_path):
    """Set the panel's inputs for one case; the good inputs are restored afterwards."""
    s, joints = posed

    def _use(image=SKETCH, keypoints=joints, source="FILE", blender_image=None):
        s.image_source = source
        s.image_path = str(image) if image is not None else ""
        s.image = blender_image
        s.keypoints_path = str(keypoints) if keypoints else ""
        return s

    yield _use
    s.image_source, s.image_path, s.image = "FILE", str(SKETCH), None
    s.keypoints_path = str(joints)


def _png_header(w, h):
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return (b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + chunk
            + struct.pack(">I", zlib.crc32(chunk)) + b"\0" * 64)


# ------------------------------------------------------------------------------ image files
def _write_image(kind, folder: Path) -> Path:
    png = SKETCH.read_bytes()
    p = folder / f"{kind}.png"
    if kind == "missing":
        return folder / "missing.png"
    if kind == "folder":
        p = folder / "a_folder.png"
        p.mkdir()
    elif kind == "empty_file":
        p.write_bytes(b"")
    elif kind == "text_named_png":
        p.write_text("this is a shopping list, not a sketch\n")
    elif kind == "cut_png":
        p.write_bytes(png[:2000])
    elif kind == "cut_jpeg":
        ok, buf = cv2.imencode(".jpg", cv2.imread(str(SKETCH)))
        p = p.with_suffix(".jpg")
        p.write_bytes(buf.tobytes()[:600])
    elif kind == "jpeg_garbage":
        p = p.with_suffix(".jpg")
        p.write_bytes(b"\xff\xd8\xff\xe0" + np.random.default_rng(0).bytes(4000))
    elif kind == "blank_page":
        cv2.imwrite(str(p), np.full((600, 500, 3), 255, np.uint8))
    elif kind == "flat_grey":
        cv2.imwrite(str(p), np.full((300, 300), 128, np.uint8))
    elif kind == "tiny":
        cv2.imwrite(str(p), np.zeros((8, 8, 3), np.uint8))
    elif kind == "thin_strip":
        cv2.imwrite(str(p), np.random.default_rng(1).integers(0, 255, (4, 2000), np.uint8))
    elif kind == "huge_header":
        p.write_bytes(_png_header(60000, 60000))
    elif kind == "transparent":
        rgba = np.zeros((300, 300, 4), np.uint8)          # black ink, but all of it invisible
        cv2.imwrite(str(p), rgba)
    elif kind == "cut_gif":
        p = p.with_suffix(".gif")
        p.write_bytes(b"GIF89a\x10\x00\x10\x00\xf7\x00\x00" + b"\x00" * 30)
    elif kind == "svg":
        p = p.with_suffix(".svg")
        p.write_text('<svg xmlns="http://www.w3.org/2000/svg"><line x1="0" y1="0" x2="9" '
                     'y2="9" stroke="black"/></svg>')
    elif kind == "pdf":
        p = p.with_suffix(".pdf")
        p.write_bytes(b"%PDF-1.4\n1 0 obj << /Type /Catalog >> endobj\n%%EOF\n")
    return p


IMAGE_CASES = {            # kind -> what the message says
    "missing": "no such file",
    "folder": "not a file",
    "empty_file": "the file is empty",
    "text_named_png": "not a readable image",
    "cut_png": "not a readable image",
    "cut_jpeg": "not a readable image",
    "jpeg_garbage": "not a readable image",
    "blank_page": "the image is empty",
    "flat_grey": "the image is empty",
    "tiny": "too small",
    "thin_strip": "too small",
    "huge_header": "too large",
    "transparent": "the image is empty",
    "cut_gif": "not a readable image",
    "svg": "not a readable image",
    "pdf": "not a readable image",
}


@pytest.mark.parametrize("kind", sorted(IMAGE_CASES))
def test_bad_image_file(use, tmp_path, kind):
    path = _write_image(kind, tmp_path)
    use(image=path)
    msg = refused(IMAGE_CASES[kind])
    assert path.name in msg


# ------------------------------------------------------------------------------ joints files
JOINTS_CASES = {           # kind -> (file text or None for special, what the message says)
    "not_json": ("{'head': [1, 2]", "not a JSON file"),
    "empty_json_file": ("", "not a JSON file"),
    "list_at_top": ("[[1, 2], [3, 4]]", "no 'keypoints' object"),
    "no_keypoints": (json.dumps({"joints": CHAR1}), "no 'keypoints' object"),
    "keypoints_is_a_list": (json.dumps({"keypoints": [[1, 2]] * 18}), "no 'keypoints' object"),
    "unknown_names": (json.dumps({"keypoints": {**CHAR1, "nose": [1, 2], "tail": [3, 4]}}),
                      "nose, tail are not in the 18-keypoint"),
    "short_joint": (json.dumps({"keypoints": {**CHAR1, "head": [231]}}), "'head' must be"),
    "text_coordinate": (json.dumps({"keypoints": {**CHAR1, "neck": ["247", 232]}}),
                        "'neck' must be"),
    "bool_coordinate": (json.dumps({"keypoints": {**CHAR1, "neck": [True, 232]}}),
                        "'neck' must be"),
    "nan_coordinate": ('{"keypoints": {"head": [NaN, 3, 1], "neck": [1, 2, 1]}}',
                       "non-finite"),
    "infinite_coordinate": ('{"keypoints": {"head": [Infinity, 3], "neck": [1, 2]}}',
                            "non-finite"),
    "too_few_joints": (json.dumps({"keypoints": {"head": [1, 2], "neck": [5, 50]}}),
                       "only 2 of 18 joints"),
    "all_null": (json.dumps({"keypoints": {n: None for n in KEYPOINT_NAMES}}), "only 0 of 18"),
    "all_unsure": (json.dumps({"keypoints": {n: v[:2] + [0.01] for n, v in CHAR1.items()}}),
                   "only 0 of 18"),
    "one_point": (json.dumps({"keypoints": {n: [100, 100] for n in CHAR1}}),
                  "within a few pixels"),
    "no_bone": (json.dumps({"keypoints": {n: CHAR1[n] for n in (
        "head", "pelvis", "left_wrist", "right_wrist", "left_ankle", "right_ankle")}}),
        "no bone has both"),
    "outside_the_image": (json.dumps({"keypoints": {n: [v[0] + 5000, v[1], 1.0]
                                                    for n, v in CHAR1.items()}}),
                          "outside"),
    "binary": (None, "cannot read the joints file"),
    "missing": (None, "no such joints file"),
    "folder": (None, "is a folder"),
}


@pytest.mark.parametrize("kind", sorted(JOINTS_CASES))
def test_bad_joints_file(use, tmp_path, kind):
    text, reason = JOINTS_CASES[kind]
    path = tmp_path / f"{kind}.json"
    if kind == "binary":
        path.write_bytes(b"\xff\xfe\x00\x81" * 50)
    elif kind == "folder":
        path.mkdir()
    elif text is not None:
        path.write_text(text)
    use(keypoints=path)
    msg = refused(reason)
    assert path.name in msg


# ------------------------------------------------------------------------------ panel side
def test_no_sketch_file_chosen(use):
    use(image=None)
    refused("choose a sketch file")


def test_no_sketch_image_chosen(use):
    use(source="IMAGE", blender_image=None)
    refused("choose a sketch image")


def test_image_with_no_pixels(use, tmp_path):
    """A Blender image whose file is gone (a broken link): no pixels to read."""
    gone = tmp_path / "gone.png"
    gone.write_bytes(SKETCH.read_bytes())
    image = bpy.data.images.load(str(gone))
    gone.unlink()
    try:
        use(source="IMAGE", blender_image=image)
        refused("has no pixels")
    finally:
        use()
        bpy.data.images.remove(image)


def test_packed_image_is_read_from_its_pixels(use, tmp_path):
    """A packed image (no file on disk): its own pixels are the sketch. Packed with a blank
    page, the message says the image is empty and nothing changes."""
    blank = tmp_path / "blank_packed.png"
    cv2.imwrite(str(blank), np.full((200, 160, 3), 255, np.uint8))
    image = bpy.data.images.load(str(blank))
    image.pack()
    blank.unlink()
    try:
        use(source="IMAGE", blender_image=image)
        assert image.packed_file is not None
        refused("empty")
    finally:
        use()
        bpy.data.images.remove(image)


def test_edited_unsaved_image_uses_the_edits(use, tmp_path):
    """The sketch painted over in Blender and not saved: the edited pixels are what is read
    (here: painted white, so "empty"), not the file on disk (a good sketch)."""
    copy = tmp_path / "edited.png"
    copy.write_bytes(SKETCH.read_bytes())
    image = bpy.data.images.load(str(copy))
    px = np.ones(len(image.pixels), np.float32)
    image.pixels.foreach_set(px)
    image.update()
    try:
        assert image.is_dirty
        use(source="IMAGE", blender_image=image)
        refused("empty")
    finally:
        use()
        bpy.data.images.remove(image)


def test_result_armature_slot_holding_a_mesh(posed, use):
    """The panel's result armature slot pointed (from Python) at a mesh: refused with a
    message, the mesh is not touched."""
    s, _ = posed
    arm = s.armature
    mesh = bpy.data.objects.new("Not a Rig", bpy.data.meshes.new("Not a Rig"))
    bpy.context.scene.collection.objects.link(mesh)
    try:
        s.armature = mesh
        refused("not an armature")
        assert mesh.type == "MESH" and len(mesh.data.vertices) == 0
    finally:
        s.armature = arm
        bpy.data.objects.remove(mesh)


def test_retarget_onto_something_that_is_not_an_armature(posed):
    s, _ = posed
    settings = bpy.context.scene.retarget_settings
    mesh = bpy.data.objects.new("Not a Rig", bpy.data.meshes.new("Not a Rig"))
    bpy.context.scene.collection.objects.link(mesh)
    prev = (settings.source, settings.target)
    try:
        settings.source, settings.target = s.armature, mesh
        before = snapshot()
        with pytest.raises(RuntimeError, match="(?i)armature"):
            bpy.ops.retarget.copy_pose()
        assert snapshot() == before
    finally:
        settings.source, settings.target = prev
        bpy.data.objects.remove(mesh)


def _start_thread_job():
    from sketch2pose_addon import jobs
    assert bpy.ops.sketch2pose.pose_from_sketch(execution="THREAD") == {"FINISHED"}
    job = jobs.current_job()
    assert job is not None
    return jobs, job


def _pump_until(jobs, job, predicate, timeout=120):
    import time
    t0 = time.perf_counter()
    while not predicate():
        assert time.perf_counter() - t0 < timeout, "the job did not get there"
        if jobs.pump_job() is None:
            # the timer returned None: Blender would drop it (background mode fires no timers)
            if bpy.app.timers.is_registered(jobs.pump_job):
                bpy.app.timers.unregister(jobs.pump_job)
            return False
        if job.thread is not None:
            job.thread.join(0.01)
    return True


def test_two_jobs_at_once(posed):
    """A second press while a sketch is being posed is refused and the first job goes on."""
    s, _ = posed
    jobs, job = _start_thread_job()
    try:
        assert not bpy.ops.sketch2pose.pose_from_sketch.poll()
        with pytest.raises(RuntimeError, match="being posed"):
            bpy.ops.sketch2pose.pose_from_sketch()
        assert jobs.current_job() is job
    finally:
        _pump_until(jobs, job, lambda: False)
    assert job.outcome == "finished", job.message


def test_cancel_after_the_fit_before_the_result_is_in(posed):
    """Cancel pressed when the fit is done but its result is not yet in the scene: the result
    is dropped, the message says the scene was not changed, and it was not."""
    jobs, job = _start_thread_job()
    before = snapshot()
    job.thread.join(120)                       # the worker is done; nothing pumped yet
    assert not job.thread.is_alive()
    assert bpy.ops.sketch2pose.cancel() == {"FINISHED"}
    _pump_until(jobs, job, lambda: False)
    assert job.outcome == "cancelled", job.message
    assert "not changed" in job.message.lower()
    assert snapshot() == before


def test_cancel_while_the_result_is_applied(posed):
    """Cancel pressed while the result goes into the scene (between two timer slices): the
    scene is never left half-changed -- either as it was (cancelled) or the whole result."""
    s, _ = posed
    jobs, job = _start_thread_job()
    before = snapshot()
    _pump_until(jobs, job, lambda: job.steps is not None or job.outcome)
    if job.outcome is None:
        bpy.ops.sketch2pose.cancel()
    _pump_until(jobs, job, lambda: False)
    if job.outcome == "cancelled":
        assert "not changed" in job.message.lower() and snapshot() == before
    else:
        from sketch2pose_addon import scene
        assert job.outcome == "finished", job.message
        res = scene.result_from_prop(s.armature)
        assert res is not None and res.extras.get("mode") == "reprojection"
        expected = res.joints_3d[:, [0, 2, 1]] * [1, -1, 1]
        assert np.abs(scene.joints_world(s.armature) - expected).max() < 1e-3
        assert s.body is not None and s.reference is not None and s.joints_2d is not None


def test_unregistering_mid_job(posed):
    """Disabling the add-on while a job runs: no error, the job stops, the scene keeps its
    state, and the add-on registers again."""
    s, joints = posed
    jobs, job = _start_thread_job()
    before = snapshot()
    addon.unregister()
    try:
        if job.thread is not None:
            job.thread.join(60)
            assert not job.thread.is_alive()
        assert jobs.current_job() is None
        assert not bpy.app.timers.is_registered(jobs.pump_job)
        assert snapshot() == before
    finally:
        addon.register()
    s = bpy.context.scene.sketch2pose
    assert s.armature is not None and s.keypoints_path == str(joints)


def test_export_to_an_unwritable_path(posed, tmp_path):
    """Exports into a path that cannot be written (a file where a folder should be): a clear
    message naming the path, not a traceback, and no half-written files."""
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    for op, ext in ((bpy.ops.sketch2pose.export_smplx, "json"),
                    (bpy.ops.sketch2pose.export_bvh, "bvh"),
                    (bpy.ops.sketch2pose.export_fbx, "fbx")):
        before = snapshot()
        with pytest.raises(RuntimeError, match="(?i)cannot write") as info:
            op(filepath=str(blocker / f"pose.{ext}"))
        assert "a_file" in str(info.value) and "Traceback" not in str(info.value)
        assert snapshot() == before


# ------------------------------------------------------------------------------ the batch
def _batch(args, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "sketch2pose_addon.batch", *args],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)


def test_batch_output_folder_not_writable(posed, tmp_path):
    """The batch's output .blend folder cannot be made (a file is in the way): one line
    naming it, exit status 1, nothing posed and no traceback."""
    _, joints = posed
    blocker = tmp_path / "results"
    blocker.write_text("a file, not a folder")
    p = _batch([str(SKETCH), "--keypoints", str(joints), "--out", str(blocker / "out")],
               tmp_path)
    assert p.returncode == 1, p.stdout + p.stderr
    assert "cannot create the output folder" in p.stderr and str(blocker) in p.stderr
    assert "Traceback" not in p.stderr


def test_batch_bad_usage(posed, tmp_path):
    _, joints = posed
    p = _batch([str(SKETCH), str(SKETCH), "--out", str(tmp_path / "o"), "--keypoints",
                str(joints), "--keypoints", str(joints), "--keypoints", str(joints)], tmp_path)
    assert p.returncode == 2 and "once per image" in p.stderr
    p = _batch([str(SKETCH), "--out", str(tmp_path / "o"), "--rig", "x.blend"], tmp_path)
    assert p.returncode == 2 and "--rig and --rig-object go together" in p.stderr
    assert not (tmp_path / "o").exists()


def test_batch_rig_object_that_is_not_an_armature(posed, tmp_path):
    _, joints = posed
    rig = tmp_path / "props.blend"
    make = ("import bpy; bpy.ops.wm.read_homefile(use_empty=True); "
            "o = bpy.data.objects.new('Hero', bpy.data.meshes.new('Hero')); "
            "bpy.context.scene.collection.objects.link(o); "
            f"bpy.ops.wm.save_as_mainfile(filepath={str(rig)!r})")
    subprocess.run([sys.executable, "-c", make], check=True, capture_output=True, timeout=120)
    p = _batch([str(SKETCH), "--keypoints", str(joints), "--out", str(tmp_path / "o"),
                "--rig", str(rig), "--rig-object", "Hero"], tmp_path)
    assert p.returncode == 1
    assert "'Hero' is not an armature" in p.stderr and "props.blend" in p.stderr
    assert not list((tmp_path / "o").glob("char1*"))
