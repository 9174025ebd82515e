"""A sheet of several figures in the scene: one armature (with its skinned body) per figure.

The first figure in reading order is the panel's result (``scene.apply_result_steps``: the
armature in the panel's slot, the body, the sketch and its 2D joints), so every correction
works on it. Each further figure k gets an armature "Sketch2Pose Armature k" carrying its own
result (``scene.PROP_RESULT``) and figure number (``PROP_FIGURE``), and a body that shares the
first body's mesh; it is placed where it stands on the sheet: the sketch is shown with the
first figure's camera, so the armature is moved until its pelvis lies on the sketch where that
figure's pelvis is drawn.
"""
from __future__ import annotations

import bpy
import numpy as np
from mathutils import Vector

from . import scene
from .core.joint_names import KEYPOINT_SMPLX_INDICES, KEYPOINT_INDEX

PROP_FIGURE = "sketch2pose_figure"     # figure number on the sheet (2, 3, ...) of an armature


def pixel_of(result, point_viewer) -> np.ndarray:
    """The sketch pixel (u right, v down) where ``result``'s camera puts a viewer point."""
    s, bx, by = scene.image_similarity(result)
    p = np.asarray(point_viewer, float)
    return np.array([(p[0] - bx) / s, (by - p[1]) / s])


def placement(first, other) -> np.ndarray:
    """Viewer-frame offset that puts ``other``'s body where it is drawn on the sketch shown
    with ``first``'s camera: its pelvis onto its drawn pelvis."""
    pelvis = np.asarray(other.joints_3d, float)[KEYPOINT_SMPLX_INDICES[KEYPOINT_INDEX["pelvis"]]]
    u, v = pixel_of(other, pelvis)
    s, bx, by = scene.image_similarity(first)
    return np.array([s * u + bx - pelvis[0], -s * v + by - pelvis[1], 0.0])


def figure_armatures(coll) -> dict:
    """The sheet's further armatures in ``coll``: figure number -> object."""
    return {int(o[PROP_FIGURE]): o for o in coll.objects
            if o.type == "ARMATURE" and o.get(PROP_FIGURE)}


def _remove_figure(arm):
    for child in list(arm.children):
        if child.type == "MESH" and child.get(scene.PROP_BODY_WEIGHTS):
            bpy.data.objects.remove(child)
    data = arm.data
    bpy.data.objects.remove(arm)
    if data is not None and data.users == 0:
        bpy.data.armatures.remove(data)


def apply_figures_steps(context, settings, first, others):
    """Generator (like ``scene.apply_result_steps``, run after it): an armature and a body
    per further figure, ``others`` = [(PoseResult, RestBody)] in reading order (figure 2, 3,
    ...), placed where each stands on the sheet. The armatures of an earlier sheet are reused
    by figure number; those beyond this sheet's figures are removed."""
    coll = scene.ensure_collection(context.scene)
    old = figure_armatures(coll)
    body1 = settings.body
    for k, (result, rest) in enumerate(others, 2):
        arm = scene.ensure_armature(context, coll, rest, old.pop(k, None))
        arm.name = f"{scene.ARMATURE_NAME} {k}"
        arm[PROP_FIGURE] = k
        arm[scene.PROP_RESULT] = scene.result_to_text(result)
        scene.apply_pose(arm, result.smplx, pelvis_viewer=result.joints_3d[0])
        arm.location = Vector(scene.to_blender(placement(first, result)))
        body = next((c for c in arm.children if c.type == "MESH"
                     and c.get(scene.PROP_BODY_WEIGHTS)), None)
        if body is None and body1 is not None:
            body = body1.copy()                 # shares the mesh, its groups and weights
            body.name = f"{scene.BODY_NAME} {k}"
            coll.objects.link(body)
        elif body is not None and body1 is not None and body.data is not body1.data:
            body.data = body1.data
        if body is not None:
            scene._bind_to_armature(body, arm)
        yield
    for arm in old.values():
        _remove_figure(arm)
