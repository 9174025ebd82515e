"""The result in the Blender scene: SMPL-X armature, skinned body, reference image, 2D joints.

Frames. The core's results are in the viewer frame (+X image right, +Y image up, +Z toward the
viewer; with ``global_orient = 0`` it is also the body frame: Y up, facing +Z). Blender is Z up
and its Front view (numpad 1) looks along +Y, so the viewer sits at -Y. The map is the rotation
by +90 degrees about X:

    Blender (x, y, z) = (x_viewer, -z_viewer, y_viewer)

so a front-view sketch is seen, unmirrored, in Blender's Front view: image right = +X, image up
= +Z, toward the viewer = -Y. The armature object keeps an identity transform; its armature
space is this Blender frame.

Bones. One bone per SMPL-X joint, named exactly as ``SMPLX_JOINT_NAMES``, head at the joint,
tail at its main child (or an extension for the leaves), roll so that each bone's Z axis points
forward. A bone's rest orientation B (its ``matrix_local`` rotation) is not the SMPL-X joint
frame (which is the body frame for every joint), so an SMPL-X local rotation R becomes the pose
bone rotation ``B^T C R C^T B`` (C: viewer -> Blender); the root also gets the translation that
puts its head on the fitted pelvis. This is exact: the armature's joints equal the core's
``joints_3d`` (converted), and the armature modifier's linear blend skinning equals the core's
(SMPL-X pose correctives of a user's model file are not reproduced).

Nothing here runs on a worker thread: the operators call these functions on the main thread,
and nothing here imports torch (a first import would hold Blender's UI for seconds): rotations
are Blender's ``mathutils``, the mesh is written with ``foreach_set``.
"""
from __future__ import annotations

import time

import bpy
import numpy as np
from mathutils import Matrix, Vector

from . import calls
from .core import hands
from .core.joint_names import (KEYPOINT_INDEX, KEYPOINT_SMPLX_INDICES,
                               SKETCH_BONES, SMPLX_INDEX, SMPLX_JOINT_NAMES, SMPLX_PARENTS)
from .core.result import PoseResult, result_from_text, result_to_text

# viewer/body frame -> Blender frame
C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
C_MAT = Matrix(C.tolist())

COLLECTION_NAME = "Sketch2Pose"
ARMATURE_NAME = "Sketch2Pose Armature"
BODY_NAME = "Sketch2Pose Body"
REFERENCE_NAME = "Sketch2Pose Sketch"
JOINTS_2D_NAME = "Sketch2Pose Joints 2D"

# custom properties on the armature object
PROP_RESULT = "sketch2pose_result"    # the fitted result, sketch2pose-result/1 JSON text
PROP_BODY = "sketch2pose_body"        # which body the bones were built from
PROP_BODY_WEIGHTS = "sketch2pose_body_weights"   # which body's faces and weights a mesh has

HAND_JOINTS = {side: tuple(n for n in SMPLX_JOINT_NAMES
                           if n.startswith(side + "_") and n[len(side) + 1:].rstrip("123")
                           in hands.HAND_FINGERS)
               for side in ("left", "right")}

# (joint, main child) pairs for bone tails; other joints get an extension
_MAIN_CHILD = {
    "pelvis": "spine1", "spine1": "spine2", "spine2": "spine3", "spine3": "neck",
    "neck": "head", "left_wrist": "left_middle1", "right_wrist": "right_middle1",
}
_FORWARD_LEAVES = {"jaw": 0.06, "left_eye_smplhf": 0.03, "right_eye_smplhf": 0.03,
                   "left_foot": 0.06, "right_foot": 0.06}
_UP_LEAVES = {"head": 0.16}


def to_blender(points) -> np.ndarray:
    """Viewer/body-frame points (..., 3) -> Blender frame."""
    return np.asarray(points, float) @ C.T


def from_blender(points) -> np.ndarray:
    """Blender-frame points (..., 3) -> viewer frame."""
    return np.asarray(points, float) @ C


# ---------------------------------------------------------------------------------- body
RestBody = calls.RestBody      # what the scene needs of a body, plain numpy (made in the job)


# ---------------------------------------------------------------------------------- objects
def ensure_collection(scene) -> bpy.types.Collection:
    coll = bpy.data.collections.get(COLLECTION_NAME)
    if coll is None:
        coll = bpy.data.collections.new(COLLECTION_NAME)
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def _new_object(coll, name, data):
    obj = bpy.data.objects.new(name, data)
    if coll is not None:
        coll.objects.link(obj)
    return obj


def _bone_tails(joints_b: np.ndarray) -> np.ndarray:
    """Bone tail positions (Blender frame) for joint heads ``joints_b`` (55,3)."""
    children = {i: [] for i in range(55)}
    for i, p in enumerate(SMPLX_PARENTS):
        if p >= 0:
            children[p].append(i)
    fwd, up = to_blender([0, 0, 1]), to_blender([0, 1, 0])
    tails = np.zeros_like(joints_b)
    for i, name in enumerate(SMPLX_JOINT_NAMES):
        head = joints_b[i]
        if name in _MAIN_CHILD:
            tails[i] = joints_b[SMPLX_INDEX[_MAIN_CHILD[name]]]
        elif name in _FORWARD_LEAVES:
            tails[i] = head + fwd * _FORWARD_LEAVES[name]
        elif name in _UP_LEAVES:
            tails[i] = head + up * _UP_LEAVES[name]
        elif len(children[i]) == 1:
            tails[i] = joints_b[children[i][0]]
        else:   # fingertips: continue the parent bone at 80% of its length
            p = SMPLX_PARENTS[i]
            tails[i] = head + (head - joints_b[p]) * 0.8
        if np.linalg.norm(tails[i] - head) < 1e-4:
            tails[i] = head + up * 0.02
    return tails


def build_bones(context, arm_obj, rest: RestBody) -> None:
    """(Re)build the 55 SMPL-X bones of ``arm_obj`` from a rest body (needs edit mode)."""
    joints_b = to_blender(rest.joints)
    tails = _bone_tails(joints_b)
    fwd, up = Vector(to_blender([0, 0, 1])), Vector(to_blender([0, 1, 0]))
    view_layer = context.view_layer
    prev_active = view_layer.objects.active
    prev_mode = context.mode
    if prev_mode != "OBJECT" and prev_active is not None:
        bpy.ops.object.mode_set(mode="OBJECT")
    arm_obj.hide_set(False)
    view_layer.objects.active = arm_obj
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        ebones = arm_obj.data.edit_bones
        for eb in list(ebones):
            ebones.remove(eb)
        created = []
        for i, name in enumerate(SMPLX_JOINT_NAMES):
            eb = ebones.new(name)
            eb.head = Vector(joints_b[i])
            eb.tail = Vector(tails[i])
            direction = (eb.tail - eb.head).normalized()
            eb.align_roll(up if abs(direction.dot(fwd)) > 0.7 else fwd)
            created.append(eb)
        for i, p in enumerate(SMPLX_PARENTS):
            if p >= 0:
                created[i].parent = created[p]
                created[i].use_connect = bool(
                    np.linalg.norm(tails[p] - joints_b[i]) < 1e-6)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        if prev_active is not None and prev_active.name in view_layer.objects:
            view_layer.objects.active = prev_active
    arm_obj[PROP_BODY] = rest.key
    for pb in arm_obj.pose.bones:
        pb.rotation_mode = "QUATERNION"


def ensure_armature(context, coll, rest: RestBody, arm_obj=None):
    """The result armature: ``arm_obj`` reused when built from the same body, else rebuilt."""
    if arm_obj is None or arm_obj.type != "ARMATURE" or arm_obj.name not in bpy.data.objects:
        data = bpy.data.armatures.new("SMPL-X")
        data.display_type = "OCTAHEDRAL"
        arm_obj = _new_object(coll, ARMATURE_NAME, data)
        arm_obj.show_in_front = True
        build_bones(context, arm_obj, rest)
    elif arm_obj.get(PROP_BODY) != rest.key or len(arm_obj.data.bones) != 55:
        build_bones(context, arm_obj, rest)
    return arm_obj


def body_mesh_steps(coll, rest: RestBody, body_obj=None):
    """Generator building the skinned body mesh in slices (each step a few ms of main thread).

    A new object is linked to ``coll`` (None: left out of every scene, for the caller to link:
    a viewport does not redraw for objects it does not show).

    Reuses ``body_obj`` when it has the same body: as it is for the same shape, with the new
    vertex positions for another shape (faces and skinning weights depend on the body alone);
    returns (through StopIteration.value and the last yield) the mesh object.
    """
    verts = to_blender(rest.vertices).astype(np.float32)
    if (body_obj is not None and body_obj.name in bpy.data.objects and body_obj.type == "MESH"
            and body_obj.get(PROP_BODY_WEIGHTS) == rest.body_key
            and len(body_obj.data.vertices) == len(rest.vertices)
            and len(body_obj.vertex_groups) == len(SMPLX_JOINT_NAMES)):
        if body_obj.get(PROP_BODY) != rest.key:
            body_obj.data.vertices.foreach_set("co", verts.ravel())
            body_obj.data.update()
            body_obj[PROP_BODY] = rest.key
        yield body_obj
        return body_obj
    faces = rest.faces.astype(np.int32)
    mesh = bpy.data.meshes.new("Sketch2Pose Body")
    mesh.vertices.add(len(verts))
    mesh.vertices.foreach_set("co", verts.ravel())
    yield None
    mesh.loops.add(faces.size)
    mesh.loops.foreach_set("vertex_index", faces.ravel())
    yield None
    mesh.polygons.add(len(faces))
    mesh.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
    if not bpy.types.MeshPolygon.bl_rna.properties["loop_total"].is_readonly:   # Blender < 4.0
        mesh.polygons.foreach_set("loop_total", np.full(len(faces), 3, np.int32))
    mesh.update()
    yield None
    mesh.polygons.foreach_set("use_smooth", np.ones(len(faces), bool))
    yield None
    if body_obj is not None and body_obj.name in bpy.data.objects and body_obj.type == "MESH":
        old = body_obj.data
        body_obj.data = mesh
        if old.users == 0:
            bpy.data.meshes.remove(old)
        body_obj.vertex_groups.clear()
    else:
        body_obj = _new_object(coll, BODY_NAME, mesh)
    weights = rest.lbs_weights
    for j, name in enumerate(SMPLX_JOINT_NAMES):
        group = body_obj.vertex_groups.new(name=name)
        idx = np.flatnonzero(weights[:, j] > 1e-4)
        w = weights[idx, j]
        # vertex_groups.add takes one weight per call: group equal weights (rigid parts
        # share weight 1.0), the rest one by one
        ones = idx[w >= 0.9999]
        if len(ones):
            group.add(ones.tolist(), 1.0, "REPLACE")
        # (measured: Blender's attribute-to-vertex-group operator, 55 calls, is 4x slower)
        add = group.add
        for i, wi in zip(idx[w < 0.9999].tolist(), w[w < 0.9999].tolist()):
            add((i,), wi, "REPLACE")
        if j % 2 == 1:
            yield None
    body_obj[PROP_BODY] = rest.key
    body_obj[PROP_BODY_WEIGHTS] = rest.body_key
    yield body_obj
    return body_obj


def _bind_to_armature(body_obj, arm_obj):
    mod = next((m for m in body_obj.modifiers if m.type == "ARMATURE"), None)
    if mod is None:
        mod = body_obj.modifiers.new("Armature", "ARMATURE")
    mod.object = arm_obj
    mod.use_vertex_groups = True
    mod.use_deform_preserve_volume = False
    body_obj.parent = arm_obj
    body_obj.matrix_parent_inverse = Matrix.Identity(4)


# ---------------------------------------------------------------------------------- pose
def full_pose(smplx: dict) -> np.ndarray:
    """SMPL-X parameter dict -> (55,3) local axis-angle in joint order."""
    return np.concatenate([
        np.asarray(smplx[k], float).reshape(-1, 3) for k in
        ("global_orient", "body_pose", "jaw_pose", "leye_pose", "reye_pose",
         "left_hand_pose", "right_hand_pose")])


def apply_pose(arm_obj, smplx: dict, pelvis_viewer=None, bones=None) -> None:
    """Pose the armature with SMPL-X parameters; ``bones`` limits it to those joint names.

    ``pelvis_viewer``: where the root goes (viewer frame; default: rest pelvis + transl).
    """
    pose = full_pose(smplx)
    angles = np.linalg.norm(pose, axis=1)
    R = np.array([Matrix.Rotation(a, 3, Vector(v / a)) if a > 1e-12 else Matrix.Identity(3)
                  for v, a in zip(pose, angles)])      # axis-angle -> matrix (Rodrigues)
    Rb = np.einsum("ab,nbc,dc->nad", C, R, C)          # C R C^T, Blender frame
    pbones = arm_obj.pose.bones
    names = SMPLX_JOINT_NAMES if bones is None else bones
    for name in names:
        i = SMPLX_INDEX[name]
        pb = pbones[name]
        B = np.array(pb.bone.matrix_local.to_3x3())
        pb.rotation_mode = "QUATERNION"
        pb.rotation_quaternion = Matrix((B.T @ Rb[i] @ B).tolist()).to_quaternion()
        if i == 0:
            head = np.array(pb.bone.head_local)
            if pelvis_viewer is None:
                target = head + to_blender(np.asarray(smplx["transl"], float))
            else:
                target = to_blender(pelvis_viewer)
            pb.location = Vector(B.T @ (target - head))
        else:
            pb.location = (0.0, 0.0, 0.0)
        pb.scale = (1.0, 1.0, 1.0)


def joints_world(arm_obj, depsgraph_update=True) -> np.ndarray:
    """World-space (Blender frame) head of each of the 55 SMPL-X bones, (55,3)."""
    if depsgraph_update:
        bpy.context.view_layer.update()
    mw = np.array(arm_obj.matrix_world)
    heads = np.array([arm_obj.pose.bones[n].head for n in SMPLX_JOINT_NAMES])
    return heads @ mw[:3, :3].T + mw[:3, 3]


# ---------------------------------------------------------------------------------- result
def result_from_prop(arm_obj) -> PoseResult | None:
    """The fitted result stored on an armature built by ``apply_result_steps``."""
    text = arm_obj.get(PROP_RESULT) if arm_obj is not None else None
    if not text:
        return None
    return result_from_text(text)


HAND_PRESET_ITEMS = ("FITTED",) + tuple(p.upper() for p in hands.HAND_PRESETS)


def effective_smplx(arm_obj, settings, fitted: dict | None = None) -> dict:
    """The fitted SMPL-X parameters with the live hand presets and head turn applied."""
    if fitted is None:
        res = result_from_prop(arm_obj)
        fitted = res.smplx
    smplx = {k: np.array(v, np.float32) for k, v in fitted.items()}
    for side in ("left", "right"):
        preset = getattr(settings, f"{side}_hand_preset")
        if preset != "FITTED":
            smplx[f"{side}_hand_pose"] = hands.hand_pose(
                preset.lower(), getattr(settings, f"{side}_hand_curl"), side)
    if abs(settings.head_turn) > 1e-9:
        pb = arm_obj.pose.bones
        neck_axis = from_blender(np.array(pb["head"].bone.head_local)
                                 - np.array(pb["neck"].bone.head_local))
        n = SMPLX_INDEX["neck"] - 1
        body = smplx["body_pose"].reshape(21, 3).copy()
        body[n] = hands.turn_head(body[n], np.degrees(settings.head_turn), neck_axis)
        smplx["body_pose"] = body.reshape(63)
    return smplx


def update_live_pose(arm_obj, settings, part: str) -> None:
    """Re-pose only the bones a slider drives: ``part`` in left_hand / right_hand / head."""
    if arm_obj is None or not arm_obj.get(PROP_RESULT):
        return
    smplx = effective_smplx(arm_obj, settings)
    bones = {"left_hand": HAND_JOINTS["left"], "right_hand": HAND_JOINTS["right"],
             "head": ("neck",)}[part]
    apply_pose(arm_obj, smplx, bones=bones)


def image_similarity(result: PoseResult):
    """(scale, bx, by): pixels (u right, v down) -> viewer x = s*u + bx, y = -s*v + by.

    The fit's own orthographic camera when the result carries it (``extras["camera"]``),
    else least squares between the drawn keypoints and the fitted joints' x, y.
    """
    cam = (result.extras or {}).get("camera") or {}
    if cam.get("metres_per_pixel") and cam.get("origin_px") is not None:
        s = float(cam["metres_per_pixel"])
        cx, cy = (float(c) for c in cam["origin_px"])
        return s, -s * cx, s * cy
    kp = np.asarray(result.keypoints, float)
    j = np.asarray(result.joints_3d, float)[list(KEYPOINT_SMPLX_INDICES)]
    ok = kp[:, 2] > 0
    if ok.sum() >= 2:
        u, v = kp[ok, 0], kp[ok, 1]
        A = np.zeros((2 * ok.sum(), 3))
        A[0::2, 0], A[0::2, 1] = u, 1
        A[1::2, 0], A[1::2, 2] = -v, 1
        b = np.empty(2 * ok.sum())
        b[0::2], b[1::2] = j[ok, 0], j[ok, 1]
        s, bx, by = np.linalg.lstsq(A, b, rcond=None)[0]
        if s > 1e-6:
            return float(s), float(bx), float(by)
    # no usable joints: fit the image height to the body height
    w, h = result.image_size
    s = 1.8 / max(h, 1)
    return s, -s * w / 2, s * h / 2


def _image_plane_depth(result: PoseResult) -> float:
    """Viewer-frame z of the plane the sketch and its 2D joints are shown in (behind the body)."""
    return float(np.min(np.asarray(result.joints_3d)[:, 2])) - 0.3


def ensure_reference(coll, image_path: str, result: PoseResult, ref_obj=None,
                     image=None):
    """The sketch as an image Empty in the XZ plane, aligned with the result in front view."""
    if image is None:
        image = bpy.data.images.load(image_path, check_existing=True)
    if ref_obj is None or ref_obj.name not in bpy.data.objects or ref_obj.type != "EMPTY":
        ref_obj = _new_object(coll, REFERENCE_NAME, None)
    ref_obj.empty_display_type = "IMAGE"
    ref_obj.data = image
    s, bx, by = image_similarity(result)
    w, h = result.image_size
    centre = np.array([s * w / 2 + bx, -s * h / 2 + by, _image_plane_depth(result)])
    ref_obj.location = Vector(to_blender(centre))
    ref_obj.rotation_euler = (np.pi / 2, 0.0, 0.0)    # local XY plane -> Blender XZ, facing -Y
    ref_obj.scale = (1.0, 1.0, 1.0)
    ref_obj.empty_display_size = s * max(w, h)          # the image's larger side
    ref_obj.empty_image_offset = (-0.5, -0.5)
    ref_obj.empty_image_depth = "BACK"
    ref_obj.use_empty_image_alpha = True
    ref_obj.color[3] = 0.85
    ref_obj.hide_select = True
    return ref_obj


def ensure_joints_2d(coll, result: PoseResult, obj=None):
    """The fitted 2D joints (what the networks saw) as a thin curve skeleton on the sketch."""
    s, bx, by = image_similarity(result)
    z = _image_plane_depth(result) + 0.01
    kp = np.asarray(result.keypoints, float)
    if obj is None or obj.name not in bpy.data.objects or obj.type != "CURVE":
        curve = bpy.data.curves.new(JOINTS_2D_NAME, "CURVE")
        curve.dimensions = "3D"
        obj = _new_object(coll, JOINTS_2D_NAME, curve)
        mat = bpy.data.materials.get("Sketch2Pose Joints 2D") or bpy.data.materials.new(
            "Sketch2Pose Joints 2D")
        mat.diffuse_color = (1.0, 0.35, 0.05, 1.0)
        curve.materials.append(mat)
        obj.color = (1.0, 0.35, 0.05, 1.0)
        obj.show_in_front = True
        obj.hide_select = True
    curve = obj.data
    curve.splines.clear()
    curve.bevel_depth = 0.004
    curve.bevel_resolution = 2
    for a, b in SKETCH_BONES:
        ia, ib = KEYPOINT_INDEX[a], KEYPOINT_INDEX[b]
        if kp[ia, 2] <= 0 or kp[ib, 2] <= 0:
            continue
        spline = curve.splines.new("POLY")
        spline.points.add(1)
        for p, k in zip(spline.points, (ia, ib)):
            x, y = s * kp[k, 0] + bx, -s * kp[k, 1] + by
            p.co = (*to_blender([x, y, z]), 1.0)
    return obj


def existing_body(body_obj):
    """``body_obj`` when it is still a mesh object (the previous result's body), else None."""
    if body_obj is None or body_obj.name not in bpy.data.objects or body_obj.type != "MESH":
        return None
    return body_obj


def apply_result_steps(context, settings, result: PoseResult, rest: RestBody,
                       image=None):
    """Generator: put a result into the scene, a slice per step (the timer pump calls
    ``next`` until it is exhausted; background mode runs it to the end at once).

    What takes long (a new body mesh and its 55 vertex groups, the sketch image) is built in
    slices outside the scene; then one slice links it all, builds the bones and poses them,
    so the viewport redraws once for the whole result, not once per slice.

    Reuses the previous result's objects (pointers in ``settings``): a re-run replaces the
    pose instead of piling up objects.
    """
    scene = context.scene
    body_obj = None
    for body_obj in body_mesh_steps(None, rest, existing_body(settings.body)):
        yield
    if image is None:
        image = bpy.data.images.load(result.image_path, check_existing=True)
        yield
    coll = ensure_collection(scene)
    for obj in (settings.armature, settings.body, settings.reference, settings.joints_2d):
        # deleted in the outliner, the object lives on through our pointer: bring it back
        if obj is not None and obj.name not in scene.objects:
            coll.objects.link(obj)
    if body_obj.name not in scene.objects:
        coll.objects.link(body_obj)
    arm_obj = ensure_armature(context, coll, rest, settings.armature)
    settings.armature = arm_obj
    _bind_to_armature(body_obj, arm_obj)
    settings.body = body_obj
    arm_obj[PROP_RESULT] = result_to_text(result)
    apply_pose(arm_obj, effective_smplx(arm_obj, settings, result.smplx),
               pelvis_viewer=result.joints_3d[0])
    settings.reference = ensure_reference(coll, result.image_path, result, settings.reference,
                                          image=image)
    settings.joints_2d = ensure_joints_2d(coll, result, settings.joints_2d)
    retarget = getattr(scene, "retarget_settings", None)     # the retarget panel's source
    if retarget is not None and getattr(retarget, "source", True) is None:
        retarget.source = arm_obj


def run_steps(steps, budget_s=None) -> bool:
    """Advance a step generator; with ``budget_s`` stop after that much time.
    Returns True when the generator is exhausted."""
    t0 = time.perf_counter()
    for _ in steps:
        if budget_s is not None and time.perf_counter() - t0 > budget_s:
            return False
    return True
