"""The Blender add-on, driven through the bpy module (background mode).

In background mode timers never fire, so the threaded job is exercised by pumping it here the
way the timer would (``jobs.pump_job``); the plain operator call runs the job to the end.
"""
import json
from pathlib import Path

import bpy
import numpy as np
import pytest
import torch

torch.set_num_threads(1)

import sketch2pose_addon as addon  # noqa: E402
from sketch2pose_addon.core import hands  # noqa: E402
from sketch2pose_addon.core.joint_names import (KEYPOINT_NAMES, SMPLX_INDEX,  # noqa: E402
                                                SMPLX_JOINT_NAMES, SMPLX_PARENTS)

ROOT = Path(__file__).resolve().parent.parent
SKETCH = ROOT / "sketch2pose_addon" / "examples" / "char1.png"


@pytest.fixture(scope="module")
def joints_file(tmp_path_factory):
    """char1's hand-made joints as an 18-name joints file (the annotation's AnimatedDrawings
    names map one to one; it has no chest and no toes, which count as not drawn)."""
    ann = json.loads((ROOT / "sketch2pose_addon" / "examples" / "char1.annotation.json").read_text())["keypoints"]
    kp = {n: list(ann[n]) + [1.0] for n in KEYPOINT_NAMES
          if n in ann and not n.endswith("_toe")}
    path = tmp_path_factory.mktemp("joints") / "char1_joints.json"
    path.write_text(json.dumps({"keypoints": kp}))
    return path


def _use_sketch(joints_file, path=SKETCH):
    """The bundled sketch with its hand-made joints: the add-on's behaviour, independent of
    how well the sketch networks of the day read this drawing (see the networks test)."""
    s = bpy.context.scene.sketch2pose
    s.image_source = "FILE"
    s.image_path = str(path)
    s.keypoints_path = str(joints_file) if joints_file else ""
    return s


@pytest.fixture(scope="module")
def posed_once(registered, joints_file):
    s = _use_sketch(joints_file)
    assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}


@pytest.fixture
def posed(posed_once, joints_file):
    """The posed scene's settings, looked up afresh for each test: an undo replaces every
    data-block, so no test keeps a reference another test made (any order runs)."""
    s = bpy.context.scene.sketch2pose
    if s.armature is None:
        s = _use_sketch(joints_file)
        assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
    return s


def _scene_snapshot():
    """Objects, data-blocks and every pose bone's matrix: what a no-op must leave alone."""
    bpy.context.view_layer.update()
    poses = {(o.name, pb.name): np.array(pb.matrix).round(7).tobytes()
             for o in bpy.data.objects if o.type == "ARMATURE" for pb in o.pose.bones}
    return (sorted(o.name for o in bpy.data.objects), len(bpy.data.meshes),
            len(bpy.data.armatures), len(bpy.data.images), len(bpy.data.curves), poses)


def _pose_matrices(arm):
    bpy.context.view_layer.update()
    return {pb.name: np.array(pb.matrix) for pb in arm.pose.bones}


def _descendants(name):
    out, frontier = {name}, [SMPLX_INDEX[name]]
    while frontier:
        p = frontier.pop()
        for i, q in enumerate(SMPLX_PARENTS):
            if q == p:
                out.add(SMPLX_JOINT_NAMES[i])
                frontier.append(i)
    return out


# ------------------------------------------------------------------------------ registration
@pytest.fixture
def unregistered():
    """The add-on not registered for this test (as before the module's first posed test),
    and registered again afterwards when it was (a later test's posed scene comes back)."""
    was = hasattr(bpy.types.Scene, "sketch2pose")
    if was:
        addon.unregister()
    yield
    if was:
        addon.register()


def test_register_unregister_twice(unregistered):
    for _ in range(2):
        addon.register()
        assert hasattr(bpy.types.Scene, "sketch2pose")
        assert bpy.ops.sketch2pose.pose_from_sketch.get_rna_type().name == "Pose from Sketch"
        assert "SKETCH2POSE_PT_main" in dir(bpy.types)
        addon.unregister()
        assert not hasattr(bpy.types.Scene, "sketch2pose")
        assert "SKETCH2POSE_PT_main" not in dir(bpy.types)


def test_contact_overlay_handlers_go_with_unregister(unregistered):
    """The viewport's contact overlay: no draw handler in background mode; handlers added
    (as in a window) are all removed by unregister."""
    from sketch2pose_addon import overlay
    addon.register()
    try:
        assert bpy.app.background and overlay._handles == []
        overlay.add_handlers()
        handles = list(overlay._handles)
        assert len(handles) == 2
    finally:
        addon.unregister()
    assert overlay._handles == []
    for region_type, handle in handles:          # really gone from the 3D View
        with pytest.raises(ValueError):
            bpy.types.SpaceView3D.draw_handler_remove(handle, region_type)


# ------------------------------------------------------------------------------ the result
def test_operator_builds_smplx_armature_matching_core(posed):
    from sketch2pose_addon import scene
    from sketch2pose_addon.core.body_model import load_body
    arm = posed.armature
    assert arm is not None and arm.type == "ARMATURE"
    assert len(arm.data.bones) == 55
    assert sorted(b.name for b in arm.data.bones) == sorted(SMPLX_JOINT_NAMES)
    for name, p in zip(SMPLX_JOINT_NAMES, SMPLX_PARENTS):
        b = arm.data.bones[name]
        assert (b.parent.name if b.parent else None) == (SMPLX_JOINT_NAMES[p] if p >= 0 else None)
    result = scene.result_from_prop(arm)
    joints_b = scene.joints_world(arm)
    # the core's joints_3d, viewer frame -> Blender: (x, y, z) -> (x, -z, y)
    expected = result.joints_3d[:, [0, 2, 1]] * [1, -1, 1]
    assert np.abs(joints_b - expected).max() < 1e-3
    # and the same joints recomputed from the SMPL-X parameters with the body model
    body = load_body()
    params = {k: torch.as_tensor(v)[None] for k, v in result.smplx.items()}
    verts, joints = body.forward(**params)
    assert np.abs(joints_b - scene.to_blender(joints[0].numpy())).max() < 1e-3
    # the body mesh is skinned by the armature exactly like the core's LBS
    body_obj = posed.body
    assert body_obj.parent == arm and body_obj.modifiers[0].object == arm
    assert {g.name for g in body_obj.vertex_groups} == set(SMPLX_JOINT_NAMES)
    mesh = body_obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    assert np.abs(co.reshape(-1, 3) - scene.to_blender(verts[0].numpy())).max() < 1e-3
    # upright figure: head above pelvis in Blender's Z-up frame
    assert joints_b[SMPLX_INDEX["head"], 2] > joints_b[SMPLX_INDEX["pelvis"], 2] + 0.3


def test_reference_image_and_2d_joints_align_with_result(posed):
    from sketch2pose_addon import scene
    from sketch2pose_addon.core.joint_names import KEYPOINT_SMPLX_INDICES
    ref, j2d, arm = posed.reference, posed.joints_2d, posed.armature
    assert ref.empty_display_type == "IMAGE" and tuple(ref.data.size) == (508, 602)
    result = scene.result_from_prop(arm)
    bpy.context.view_layer.update()
    w, h = result.image_size
    side = max(w, h)
    # where each drawn joint's pixel lies in the world on the image Empty (local XY plane,
    # display size = the larger side, offset -0.5 centres it)
    kp = result.keypoints
    drawn = kp[:, 2] > 0
    local = np.stack([(kp[:, 0] - w / 2) / side, (h / 2 - kp[:, 1]) / side,
                      np.zeros(18), np.full(18, 1 / ref.empty_display_size)], 1)
    world = (np.array(ref.matrix_world) @ (local * ref.empty_display_size).T).T[:, :3]
    fitted = scene.joints_world(arm)[list(KEYPOINT_SMPLX_INDICES)]
    # the Empty shows the sketch through the fit's orthographic camera ...
    sc, bx, by = scene.image_similarity(result)
    assert np.allclose(world[:, 0], sc * kp[:, 0] + bx, atol=1e-4)
    assert np.allclose(world[:, 2], -sc * kp[:, 1] + by, atol=1e-4)
    camera = result.extras.get("camera")
    if camera:
        assert np.isclose(sc, camera["metres_per_pixel"])
    # ... so in Blender's Front view (x right, z up) the drawn joints lie on the pose: centred
    # on it, off by a few cm each (a drawing is not exactly a projection of a human body)
    offset = (world - fitted)[drawn][:, [0, 2]]
    assert np.linalg.norm(offset.mean(0)) < 0.01
    assert np.linalg.norm(offset, axis=1).mean() < 0.15
    assert (world[:, 1] > scene.joints_world(arm)[:, 1].max()).all()     # behind the body
    assert j2d.type == "CURVE" and len(j2d.data.splines) >= 10
    pts = np.array([p.co[:3] for sp in j2d.data.splines for p in sp.points])
    assert np.allclose(pts[:, 1], pts[0, 1])                           # in one plane


def test_contact_points_lie_on_the_sketch(posed):
    """The overlay puts a contact's pixels where the image Empty shows them: through the fit's
    camera on the fitted pose in Front view, in the sketch's plane; it draws nothing when
    switched off, when the result is gone or when the sketch object is deleted, and it never
    writes to the scene."""
    from sketch2pose_addon import overlay, scene
    from sketch2pose_addon.core.result import ContactRegion, contact_json, result_to_text
    arm, ref = posed.armature, posed.reference
    text = arm[scene.PROP_RESULT]
    result = scene.result_from_prop(arm)
    kp = result.keypoints
    wrist, hip = kp[KEYPOINT_NAMES.index("right_wrist"), :2], kp[KEYPOINT_NAMES.index("right_hip"), :2]
    pts = np.stack([wrist, hip, (wrist + hip) / 2 + [5.0, -3.0]])
    result.contacts = [ContactRegion(["right_wrist", "right_hip"], pts,
                                     ["right_wrist", "pelvis"], 0.004)]
    # and one found but not closed: drawn as a suggestion, after the closed ones
    maybe = ContactRegion(["left_knee", "left_wrist"], pts + [40.0, 0.0], confidence=0.64)
    result.extras["contacts_suggested"] = [contact_json(maybe)]
    arm[scene.PROP_RESULT] = result_to_text(result)
    try:
        bpy.context.view_layer.update()
        before = _scene_snapshot()
        data = overlay.contact_draw_data(bpy.context)
        assert data is not None and len(data) == 2
        assert [d["suggested"] for d in data] == [False, True]
        assert data[1]["label"] == "maybe left_wrist-left_knee 64 %"
        c = data[0]
        assert c["label"] == "right_wrist-pelvis 0.4 cm"
        sc, bx, by = scene.image_similarity(result)
        assert np.allclose(c["points"][:, 0], sc * pts[:, 0] + bx, atol=1e-5)
        assert np.allclose(c["points"][:, 2], -sc * pts[:, 1] + by, atol=1e-5)
        assert np.allclose(c["points"][:, 1], ref.matrix_world.translation.y, atol=1e-6)
        # the drawn wrist's pixel lands a few cm from the fitted wrist in Front view (x, z)
        fitted = scene.joints_world(arm)[SMPLX_INDEX["right_wrist"]]
        assert np.linalg.norm((c["points"][0] - fitted)[[0, 2]]) < 0.15
        # the image's corners are the Empty's displayed corners, wherever the Empty is moved
        w, h = result.image_size
        ref.location.x += 0.25
        ref.scale = (2.0, 2.0, 2.0)
        bpy.context.view_layer.update()
        corners = overlay.pixels_to_world(ref, (w, h), [[0, 0], [w, h]])
        side = ref.empty_display_size
        m = np.array(ref.matrix_world)
        local = np.array([[-w / 2 / max(w, h) * side, h / 2 / max(w, h) * side, 0, 1],
                          [w / 2 / max(w, h) * side, -h / 2 / max(w, h) * side, 0, 1]])
        assert np.allclose(corners, (local @ m.T)[:, :3], atol=1e-6)
        moved = overlay.contact_draw_data(bpy.context)[0]["points"]
        assert np.allclose(moved[:, 0] - ref.matrix_world.translation.x,
                           2 * (c["points"][:, 0] - (ref.matrix_world.translation.x - 0.25)),
                           atol=1e-5)
        ref.location.x -= 0.25
        ref.scale = (1.0, 1.0, 1.0)
        bpy.context.view_layer.update()
        assert _scene_snapshot() == before             # reading it wrote nothing
        # the label list in the sidebar and the checkbox
        posed.show_contacts = False
        assert overlay.contact_draw_data(bpy.context) is None
        posed.show_contacts = True
        del arm[scene.PROP_RESULT]                     # a result gone
        assert overlay.contact_draw_data(bpy.context) is None
    finally:
        arm[scene.PROP_RESULT] = text
    # the sketch object deleted: nothing to draw, and the draw callbacks return quietly
    # (before any GPU call, which background mode would refuse)
    image = ref.data
    bpy.data.objects.remove(ref)
    assert overlay.contact_draw_data(bpy.context) is None
    overlay.draw_view()
    overlay.draw_labels()
    # a re-run brings the sketch object back
    posed.image_source, posed.image = "IMAGE", image
    try:
        assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
    finally:
        posed.image_source = "FILE"
    assert posed.reference is not None and posed.reference.name in bpy.context.scene.objects


def test_rerun_replaces_the_pose(posed, joints_file):
    names = sorted(o.name for o in bpy.data.objects)
    arm = posed.armature
    for coll in list(posed.joints_2d.users_collection):     # "deleted" by the user
        coll.objects.unlink(posed.joints_2d)
    posed.mode = "REPROJECTION"
    try:
        assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
    finally:
        posed.mode = "SKETCH2POSE"
    assert sorted(o.name for o in bpy.data.objects) == names
    assert posed.armature == arm and len(bpy.data.armatures) == 1
    assert posed.joints_2d.name in bpy.context.scene.objects


# ------------------------------------------------------------------------------ live sliders
@pytest.mark.parametrize("prop, value, bones", [
    ("left_hand_preset", "FIST", "left_hand"),
    ("right_hand_preset", "PALMAR_FLEXION", "right_hand"),
    ("head_turn", np.radians(40), "head"),
])
def test_sliders_move_only_their_bones(posed, prop, value, bones):
    from sketch2pose_addon import scene
    arm = posed.armature
    before = _pose_matrices(arm)
    setattr(posed, prop, value)
    try:
        after = _pose_matrices(arm)
        moved = {n for n in SMPLX_JOINT_NAMES
                 if not np.allclose(before[n], after[n], atol=1e-6)}
        if bones == "head":
            expected = _descendants("neck")
            # the turn is about the neck's axis: the head joint stays put
            assert np.allclose(before["head"][:3, 3], after["head"][:3, 3], atol=1e-5)
        else:
            expected = set(scene.HAND_JOINTS[bones.split("_")[0]])
        assert moved == expected
    finally:
        setattr(posed, prop, "FITTED" if prop.endswith("preset") else 0.0)
    restored = _pose_matrices(arm)
    assert all(np.allclose(before[n], restored[n], atol=1e-6) for n in SMPLX_JOINT_NAMES)


def test_fist_curls_fingers_towards_the_palm():
    from sketch2pose_addon.core.body_model import load_body
    body = load_body()
    zeros = torch.zeros(1, 63)
    go = torch.zeros(1, 3)
    _, flat = body.forward(go, zeros, return_verts=False)
    for side in ("left", "right"):
        pose = torch.as_tensor(hands.hand_pose("fist", 1.0, side))[None]
        _, fist = body.forward(go, zeros, **{f"{side}_hand_pose": pose}, return_verts=False)
        tip = SMPLX_INDEX[f"{side}_middle3"]
        # T-pose, palms down: curling the fingers brings the tips down (-Y) and inwards
        assert fist[0, tip, 1] < flat[0, tip, 1] - 0.03
        assert abs(fist[0, tip, 0]) < abs(flat[0, tip, 0]) - 0.03
    assert np.allclose(hands.hand_pose("flat", 1.0, "left"), 0)
    assert np.allclose(hands.hand_pose("fist", 0.0, "right"), 0)
    half = hands.hand_pose("relaxed", 0.5, "left")
    assert np.allclose(half * 2, hands.hand_pose("relaxed", 1.0, "left"), atol=1e-6)
    left, right = hands.hand_pose("fist", 1, "left"), hands.hand_pose("fist", 1, "right")
    assert np.allclose(right.reshape(15, 3), left.reshape(15, 3) * [1, -1, -1])
    with pytest.raises(ValueError):
        hands.hand_pose("claw")


def test_turn_head_keeps_neck_direction():
    neck_pose = np.array([0.2, -0.1, 0.3])
    axis = np.array([0.0, 1.0, 0.05])
    turned = hands.turn_head(neck_pose, 30, axis)
    from scipy.spatial.transform import Rotation

    def R(aa):
        return Rotation.from_rotvec(np.asarray(aa, float)).as_matrix()
    a = axis / np.linalg.norm(axis)
    assert np.allclose(R(turned) @ a, R(neck_pose) @ a, atol=1e-6)
    angle = np.degrees(np.arccos((np.trace(R(neck_pose).T @ R(turned)) - 1) / 2))
    assert abs(angle - 30) < 1e-4
    assert np.allclose(hands.turn_head(neck_pose, 0, axis), neck_pose, atol=1e-6)
    # any turn: the neck's rotation then the turn about its axis (scipy's composition)
    for deg in (-170, 95, 179):
        want = (Rotation.from_rotvec(neck_pose) * Rotation.from_rotvec(a * np.radians(deg)))
        assert np.allclose(R(hands.turn_head(neck_pose, deg, axis)), want.as_matrix(), atol=1e-5)


def test_hand_and_head_sliders_need_no_torch():
    """The sliders run on Blender's main thread: hands must not pull in torch (seconds)."""
    import subprocess
    import sys
    code = ("import sys; sys.modules['torch'] = None; from sketch2pose_addon.core import hands; "
            "print(hands.turn_head([0.1, 0.2, 0.3], 40, [0, 1, 0]).shape, "
            "hands.hand_pose('fist', 1, 'left').shape)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": ""})
    assert out.stdout.strip() == "(3,) (45,)", out.stderr


# ------------------------------------------------------------------------------ the job
def test_cancel_mid_run_leaves_the_scene_as_it_was(posed):
    from sketch2pose_addon import jobs
    before = _scene_snapshot()
    assert bpy.ops.sketch2pose.pose_from_sketch(execution="THREAD") == {"FINISHED"}
    job = jobs.current_job()
    assert job is not None and not bpy.ops.sketch2pose.pose_from_sketch.poll()
    status = bpy.context.window_manager.sketch2pose_job
    # pump as the timer would until the fit reports progress, then cancel
    while job.thread.is_alive() and status.progress <= 0.0:
        assert jobs.pump_job() is not None
        job.thread.join(0.02)
    assert bpy.ops.sketch2pose.cancel() == {"FINISHED"}
    while jobs.pump_job() is not None:
        job.thread.join(0.02)
    assert job.outcome == "cancelled", job.message
    assert jobs.current_job() is None and not status.running
    assert _scene_snapshot() == before


def test_threaded_job_applies_result_in_slices(posed):
    from sketch2pose_addon import jobs, scene
    posed.mode = "REPROJECTION"
    try:
        assert bpy.ops.sketch2pose.pose_from_sketch(execution="THREAD") == {"FINISHED"}
        job = jobs.current_job()
        while jobs.pump_job() is not None:
            job.thread.join(0.01)
    finally:
        posed.mode = "SKETCH2POSE"
    assert job.outcome == "finished", job.message
    result = scene.result_from_prop(posed.armature)
    assert result.extras.get("mode") == "reprojection"
    expected = result.joints_3d[:, [0, 2, 1]] * [1, -1, 1]
    assert np.abs(scene.joints_world(posed.armature) - expected).max() < 1e-3


def test_corrupt_image_is_reported_and_changes_nothing(posed, joints_file, tmp_path):
    bad = tmp_path / "broken.png"
    bad.write_bytes(SKETCH.read_bytes()[:2000])
    before = _scene_snapshot()
    _use_sketch(joints_file, bad)
    try:
        with pytest.raises(RuntimeError, match="broken.png"):
            bpy.ops.sketch2pose.pose_from_sketch()
        status = bpy.context.window_manager.sketch2pose_job
        assert status.message_is_error and "broken.png" in status.message
    finally:
        _use_sketch(joints_file)
    assert _scene_snapshot() == before


def test_sketch_image_through_the_networks(posed, joints_file):
    """No joints file: the committed ONNX networks read the bundled sketch inside Blender and
    the armature takes the pose fitted to the joints they found, which lie on the drawing."""
    from sketch2pose_addon import scene
    _use_sketch(None)
    try:
        assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
    finally:
        _use_sketch(joints_file)
    result = scene.result_from_prop(posed.armature)
    assert result.extras.get("figure_confidence", 0) >= 0.5
    assert "keypoints" in result.timings_s and result.timings_s["keypoints"] > 0
    ann = json.loads((ROOT / "sketch2pose_addon" / "examples" / "char1.annotation.json")
                     .read_text())["keypoints"]
    names = [n for n in KEYPOINT_NAMES if n in ann and not n.endswith("_toe")]
    found = result.keypoints[[KEYPOINT_NAMES.index(n) for n in names]]
    drawn = np.array([ann[n] for n in names], float)
    near = np.linalg.norm(found[:, :2] - drawn, axis=1) < 0.1 * 500      # PCK@0.1 of the figure
    assert (found[:, 2] > 0).sum() >= 12 and near.mean() >= 0.6, near
    expected = result.joints_3d[:, [0, 2, 1]] * [1, -1, 1]
    assert np.abs(scene.joints_world(posed.armature) - expected).max() < 1e-3
    assert bpy.context.window_manager.sketch2pose_job.message.startswith("Posed")
    # the facing is the network's, as on the command line (before: the labels' own reading,
    # the facing head unused in Blender)
    facing = result.extras["facing"]
    assert facing["source"] == "network" and facing["value"] == "toward", facing


def test_joints_file_of_another_image_size_fits_as_in_the_cli(posed, tmp_path):
    """A joints file written for a copy of the sketch twice as big: the panel scales it onto
    the sketch like the command line does -- the same pose (measured before the fix: 586 mm
    apart)."""
    from sketch2pose_addon import cli, scene
    ann = json.loads((ROOT / "sketch2pose_addon" / "examples" / "char1.annotation.json")
                     .read_text())["keypoints"]
    kp = {n: [2 * ann[n][0], 2 * ann[n][1], 1.0] for n in KEYPOINT_NAMES
          if n in ann and not n.endswith("_toe")}
    big = tmp_path / "big.json"
    big.write_text(json.dumps({"image": {"width": 1016, "height": 1204}, "keypoints": kp}))
    _use_sketch(big)
    posed.mode = "REPROJECTION"
    try:
        assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
    finally:
        posed.mode = "SKETCH2POSE"
    panel = scene.result_from_prop(posed.armature)
    assert np.allclose(panel.keypoints[KEYPOINT_NAMES.index("left_wrist")], [449, 278, 1])
    assert cli.main([str(SKETCH), "--out", str(tmp_path / "cli"), "--keypoints", str(big),
                     "--mode", "reprojection", "--threads", "1"]) == 0
    d = json.loads((tmp_path / "cli" / "char1.json").read_text())
    j = np.array([d["joints_3d"][n] for n in SMPLX_JOINT_NAMES])
    assert np.abs(j - panel.joints_3d).max() < 1e-4          # metres: the same fit


def test_sketch_from_an_image_in_the_blend(posed, joints_file):
    image = bpy.data.images.load(str(SKETCH), check_existing=True)
    n_images = len(bpy.data.images)
    s = posed
    s.image_source, s.image = "IMAGE", image
    s.keypoints_path = str(joints_file)
    try:
        assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
    finally:
        s.image_source = "FILE"
    assert s.reference.data == image and len(bpy.data.images) == n_images


def test_a_users_smplx_model_file_rebuilds_the_result(posed, joints_file, tmp_path,
                                                      monkeypatch):
    """Preferences > Body = SMPL-X model file (here through $SKETCH2POSE_BODY, the add-on is
    registered without being enabled): the armature and mesh are rebuilt for that body, the
    joints still match the core's; back on the free body they are rebuilt again."""
    from sketch2pose_addon import scene
    from test_body import write_fake_smplx
    path = tmp_path / "SMPLX_NEUTRAL.npz"
    write_fake_smplx(path, np.random.default_rng(3))
    names = sorted(o.name for o in bpy.data.objects)
    monkeypatch.setenv("SKETCH2POSE_BODY", str(path))
    assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
    arm = posed.armature
    assert arm[scene.PROP_BODY].startswith(str(path)) and len(posed.body.data.vertices) == 220
    result = scene.result_from_prop(arm)
    expected = result.joints_3d[:, [0, 2, 1]] * [1, -1, 1]
    assert np.abs(scene.joints_world(arm) - expected).max() < 1e-3
    monkeypatch.delenv("SKETCH2POSE_BODY")
    assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
    assert arm[scene.PROP_BODY] == "free" and len(posed.body.data.vertices) == 13718
    assert sorted(o.name for o in bpy.data.objects) == names


# ------------------------------------------------------------------------------ exports
def test_exports(posed, tmp_path):
    from sketch2pose_addon.core.result import read_result
    posed.left_hand_preset = "FIST"
    try:
        assert bpy.ops.sketch2pose.export_smplx(filepath=str(tmp_path / "pose.json")) == {
            "FINISHED"}
    finally:
        posed.left_hand_preset = "FITTED"
    res = read_result(tmp_path / "pose.json")
    assert np.allclose(res.smplx["left_hand_pose"], hands.hand_pose("fist", 1, "left"))
    npz = np.load(tmp_path / "pose.npz")
    assert npz["body_pose"].shape == (1, 63) and str(npz["gender"]) == "neutral"
    assert bpy.ops.sketch2pose.keyframe_pose() == {"FINISHED"}
    action = posed.armature.animation_data.action
    curves = getattr(action, "fcurves", None)
    if curves is None:          # Blender 4.4+: slotted actions
        curves = [fc for layer in action.layers for strip in layer.strips
                  for bag in strip.channelbags for fc in bag.fcurves]
    assert len(curves) == 55 * 4 + 3


def _world_bones(arm) -> dict:
    """Each pose bone's head and unit direction in world space (metres)."""
    m = arm.matrix_world
    out = {}
    for pb in arm.pose.bones:
        head, tail = np.array(m @ pb.head), np.array(m @ pb.tail)
        out[pb.name] = (head, (tail - head) / np.linalg.norm(tail - head))
    return out


def _read_back(importer, path, frame):
    """Import ``path`` with Blender's own ``importer`` into a fresh scene and give the
    imported armature's bones (``_world_bones``) at ``frame`` and its meshes' vertex counts
    with their armature; the scene and all it imported are removed again."""
    win, home = bpy.context.window, bpy.context.scene
    known = {id(o) for o in bpy.data.objects}
    counts = {k: len(getattr(bpy.data, k)) for k in ("armatures", "meshes", "actions")}
    sc = bpy.data.scenes.new("Read Back")
    win.scene = sc
    try:
        assert importer(filepath=str(path)) == {"FINISHED"}
        new = [o for o in bpy.data.objects if id(o) not in known]
        arms = [o for o in new if o.type == "ARMATURE"]
        assert len(arms) == 1, [o.name for o in new]
        sc.frame_set(frame)
        bones = _world_bones(arms[0])
        meshes = [(len(o.data.vertices), {m.object.name for m in o.modifiers
                                          if m.type == "ARMATURE"} == {arms[0].name})
                  for o in new if o.type == "MESH"]
    finally:
        win.scene = home
        for o in [o for o in bpy.data.objects if id(o) not in known]:
            bpy.data.objects.remove(o)
        bpy.data.scenes.remove(sc)
        for kind in counts:                       # the orphaned data the import made
            for block in [b for b in getattr(bpy.data, kind) if b.users == 0]:
                getattr(bpy.data, kind).remove(block)
    assert {k: len(getattr(bpy.data, k)) for k in counts} == counts
    return bones, meshes


def _moved_from_rest(arm) -> float:
    """How far the posed bones' heads are from their rest positions at most (metres): a
    comparison with the pose is no comparison with the rest pose."""
    m = arm.matrix_world
    return max((m @ pb.head - m @ pb.bone.head_local).length for pb in arm.pose.bones)


def test_bvh_export_reads_back_as_the_same_pose(posed, tmp_path):
    """The BVH file, read back with Blender's BVH importer into a fresh scene: the same 55
    bones, each joint where the posed armature has it (to 0.1 mm)."""
    arm = posed.armature
    frame = bpy.context.scene.frame_current
    assert bpy.ops.sketch2pose.export_bvh(filepath=str(tmp_path / "pose.bvh")) == {"FINISHED"}
    bpy.context.view_layer.update()
    want = _world_bones(arm)
    assert _moved_from_rest(arm) > 0.05
    # the exporter writes Blender's axes (Z up); read them back as they are
    bones, meshes = _read_back(lambda **kw: bpy.ops.import_anim.bvh(
        **kw, axis_forward="Y", axis_up="Z", rotate_mode="NATIVE", frame_start=frame),
        tmp_path / "pose.bvh", frame)
    assert set(bones) == set(want) == set(SMPLX_JOINT_NAMES) and meshes == []
    err = {n: np.linalg.norm(bones[n][0] - want[n][0]) for n in want}
    assert max(err.values()) < 1e-4, sorted(err.items(), key=lambda kv: -kv[1])[:3]


def test_fbx_export_reads_back_as_the_same_posed_armature_and_body(posed, tmp_path):
    """The FBX file, read back with Blender's FBX importer into a fresh scene: the same 55
    bones, each where the posed armature has it (head to 0.1 mm, direction to 0.1 degree),
    and the body mesh skinned to that armature."""
    arm = posed.armature
    assert bpy.ops.sketch2pose.export_fbx(filepath=str(tmp_path / "pose.fbx")) == {"FINISHED"}
    bpy.context.view_layer.update()
    want = _world_bones(arm)
    assert _moved_from_rest(arm) > 0.05
    bones, meshes = _read_back(bpy.ops.import_scene.fbx, tmp_path / "pose.fbx",
                               bpy.context.scene.frame_current)
    assert set(bones) == set(want) == set(SMPLX_JOINT_NAMES)
    err = {n: np.linalg.norm(bones[n][0] - want[n][0]) for n in want}
    assert max(err.values()) < 1e-4, sorted(err.items(), key=lambda kv: -kv[1])[:3]
    turn = {n: np.degrees(np.arccos(np.clip(bones[n][1] @ want[n][1], -1, 1))) for n in want}
    assert max(turn.values()) < 0.1, sorted(turn.items(), key=lambda kv: -kv[1])[:3]
    assert meshes == [(len(posed.body.data.vertices), True)]


# ------------------------------------------------------------------------------ undo
def test_one_undo_step_removes_the_whole_result_and_redo_brings_it_back(posed, joints_file):
    """The threaded job (as in the UI) pushes one undo step when the result is in: one undo
    gives back the scene as it was before the press, one redo the new pose."""
    from sketch2pose_addon import jobs
    posed.mode = "REPROJECTION"
    bpy.ops.ed.undo_push(message="before the press")
    before = _scene_snapshot()
    assert bpy.ops.sketch2pose.pose_from_sketch(execution="THREAD") == {"FINISHED"}
    job = jobs.current_job()
    while jobs.pump_job() is not None:
        job.thread.join(0.01)
    assert job.outcome == "finished", job.message
    after = _scene_snapshot()
    assert after != before                                    # the pose changed
    bpy.ops.ed.undo()
    assert _scene_snapshot() == before
    assert bpy.context.scene.sketch2pose.mode == "REPROJECTION"
    bpy.ops.ed.redo()
    assert _scene_snapshot() == after
    bpy.context.scene.sketch2pose.mode = "SKETCH2POSE"     # as the other tests expect it


def test_every_panel_draws_with_names_this_blender_knows(posed):
    """Each sidebar panel's draw on a posed scene, in the Blender version under test: every
    icon, operator, operator property and scene property it names exists here."""
    from panel_check import draw_panels

    from sketch2pose_addon import ui
    drawn = draw_panels(ui)
    assert {"SKETCH2POSE_PT_main", "SKETCH2POSE_PT_correct", "SKETCH2POSE_PT_contacts",
            "SKETCH2POSE_PT_adjust", "SKETCH2POSE_PT_export"} <= set(drawn)
    buttons = {d[1] for items in drawn.values() for d in items if d[0] == "operator"}
    assert {"sketch2pose.pose_from_sketch", "sketch2pose.flip_facing", "sketch2pose.swap_sides",
            "sketch2pose.flip_depth", "sketch2pose.add_contact"} <= buttons
