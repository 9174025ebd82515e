"""The correction operators: the fitted pose re-solved in the scene (depth flips, facing,
edited joints, pins, alternatives).

Operators (each one undo step): ``sketch2pose.flip_depth(joint=KEYPOINT)``,
``sketch2pose.flip_facing``, ``sketch2pose.swap_sides(limbs="arms" | "legs")`` (the drawn arms
or legs read with left and right exchanged), ``sketch2pose.refit``, ``sketch2pose.next_solution``,
``sketch2pose.release_contact(index=I)`` (fit again without one self-contact),
``sketch2pose.accept_contact(index=I)`` (fit again with one suggested self-contact closed),
``sketch2pose.add_contact(hand="left", part="pelvis")`` (fit again with a hand put on a body
part), and the
helpers ``sketch2pose.edit_joints`` (the drawn joints as an editable mesh on the sketch),
``sketch2pose.mark_joints`` (selected joints drawn / not drawn) and ``sketch2pose.pin_bones``.

Each re-solve is warm-started from the shown pose (``core.corrections``) and is a job
(``jobs.Job`` calling its function of ``calls``). Pressed in the UI the operator is modal: the
job runs in the warm worker process and a window timer pumps it, so the panel goes on (no
main-thread block over a few milliseconds, tests/bench/README.md); Esc cancels. From a script or
in background mode it waits for the job (in-process in the bpy module). Either way the
operator's own undo step covers the change. The result goes into the scene
through ``scene.apply_result_steps``, as a fit does. A bone is pinned by its
``sketch2pose_pinned`` flag (Pose Mode, the panel's Pin): a re-solve keeps its rotation as the
artist set it. The joints mesh and the refit after its edit are ``joints_mesh``.
"""
from __future__ import annotations

import json
import time

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, IntProperty

from . import calls, jobs, joints_mesh, keys, properties, scene
from .core.errors import InputError
from .core.joint_names import (BONE_END_JOINTS, BONE_ROTATED_BY, KEYPOINT_NAMES,
                               SMPLX_JOINT_NAMES, TOUCH_PARTS, own_arm)
from .core.result import suggested_contacts
from .joints_mesh import NOT_DRAWN_GROUP, ensure_joints_edit, joints_object, read_joints_edit
from .properties import HAND_ITEMS, PART_ITEMS

PROP_ALTERNATIVES = "sketch2pose_alternatives"   # on the armature: JSON list of result texts
MODAL_PUMP_S = 0.02          # the window timer that pumps a correction's job in the UI
LIMB_BUTTONS = (("Upper Arm", "elbow"), ("Forearm", "wrist"), ("Thigh", "knee"),
                ("Shin", "ankle"))


DEPTH_ITEMS = [(j, j.replace("_", " ").title(), f"The bone that ends at the {j.replace('_', ' ')}")
               for j in BONE_END_JOINTS]


# ---------------------------------------------------------------------------------- reading
def pins_of(arm) -> dict:
    """The pinned bones' rotations, as SMPL-X local axis-angle (the inverse of
    ``scene.apply_pose``: R = C^T B Q B^T C)."""
    from mathutils import Matrix
    pins = {}
    for name in SMPLX_JOINT_NAMES[:22]:
        pb = arm.pose.bones.get(name)
        if pb is None or not getattr(pb, "sketch2pose_pinned", False):
            continue
        B = np.array(pb.bone.matrix_local.to_3x3())
        Q = np.array(pb.matrix_basis.to_3x3())
        R = scene.C.T @ (B @ Q @ B.T) @ scene.C
        axis, angle = Matrix(R.tolist()).to_quaternion().to_axis_angle()
        pins[name] = np.array(axis) * angle
    return pins


def keypoint_of_bone(bone_name: str) -> str | None:
    """The sketch bone a Blender (SMPL-X) bone turns, by the keypoint it ends at: the bone
    ``left_elbow`` (elbow to wrist) is the forearm, ``left_wrist``."""
    for joint, rotated_by in BONE_ROTATED_BY.items():
        if rotated_by == bone_name:
            return joint
    return None


# ---------------------------------------------------------------------------------- applying
def _apply(job, context, value):
    """The scene update of a correction job (``PoseJob.apply``): the result as a fit puts it,
    then the pins, the joints mesh and the cycle of readings."""
    settings = context.scene.sketch2pose
    job.result, job.rest = value["result"], value["rest"]
    image = settings.reference.data if settings.reference is not None else None
    arm = settings.armature
    pinned = value.get("pinned")
    if pinned is None:
        pinned = [pb.name for pb in arm.pose.bones if getattr(pb, "sketch2pose_pinned", False)]
    yield from scene.apply_result_steps(context, settings, job.result, job.rest, image=image)
    arm = settings.armature
    for pb in arm.pose.bones:                   # a rebuilt armature keeps the pins
        pb.sketch2pose_pinned = pb.name in pinned
    # at a key of a sequence (Pose from Sketches) the corrected pose is that key's now
    keys.rekey_current(context, job.result)
    if value.get("texts") is not None:
        arm[PROP_ALTERNATIVES] = json.dumps(value["texts"])
        arm[scene.PROP_RESULT] = value["text"]
    if joints_object(context) is not None:
        context.scene.sketch2pose_correct.joints = ensure_joints_edit(
            context, job.result, joints_object(context))


def busy_message(job) -> str:
    """Why a correction cannot start while ``job`` runs."""
    if job.request is None:
        return "The pose is being re-solved: wait for it, or press Esc to cancel"
    return "A sketch is being posed: wait for it, or cancel it"


class _CorrectionOperator:
    """A correction: its core call (``call``, a function of ``calls``) as a job, then the
    result into the scene, as one undo step.

    Pressed in the UI (``invoke``) it is a modal operator: the job runs in the worker process
    while a window timer pumps it in ``modal`` (each pump a few milliseconds; other events pass
    through), and the operator finishes when the result is in the scene, so Blender pushes its
    undo step then. Esc (or the panel's Cancel) cancels: the pose stays and no undo step is
    pushed. From a script (``execute``, and always in background mode, where timers never
    fire) it waits for the job before returning.
    """
    call = None

    @classmethod
    def poll(cls, context):
        job = jobs.current_job()
        if job is not None:
            cls.poll_message_set(busy_message(job))
            return False
        if properties.result_armature(context) is None:
            cls.poll_message_set("Pose a sketch first")
            return False
        return True

    def _job(self, context):
        """The job of this correction, or None after reporting why it cannot run."""
        status = context.window_manager.sketch2pose_job
        arm = properties.result_armature(context)
        try:
            kwargs = self.job_kwargs(context, arm)
        except (InputError, ValueError) as e:
            status.message, status.message_is_error = str(e), True
            self.report({"ERROR"}, str(e))
            return None
        kwargs.update(text=arm[scene.PROP_RESULT], options=properties.fit_options(context),
                      pins=pins_of(arm))
        return jobs.Job(context.scene.name, self.call, kwargs, apply=_apply,
                        message=lambda j: j.value["message"], undo_message=None)

    def _start(self, context, job, execution) -> bool:
        try:
            jobs.start_job(job, execution, timer=False)
        except (InputError, OSError) as e:
            status = context.window_manager.sketch2pose_job
            status.message, status.message_is_error = str(e), True
            self.report({"ERROR"}, str(e))
            return False
        return True

    def _end(self, context, job, t0):
        if job.outcome != "finished":
            self.report({"ERROR"} if job.outcome == "error" else {"WARNING"}, job.message)
            return {"CANCELLED"}
        context.scene.sketch2pose_correct.last_solve_s = time.perf_counter() - t0
        self.report({"INFO"}, job.message)
        return {"FINISHED"}

    def execute(self, context):
        job = self._job(context)
        t0 = time.perf_counter()
        if job is None or not self._start(context, job, "BLOCKING"):
            return {"CANCELLED"}
        return self._end(context, job, t0)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        job = self._job(context)
        self._t0 = time.perf_counter()
        if job is None or not self._start(context, job, "PROCESS"):
            return {"CANCELLED"}
        self._pose_job = job
        wm = context.window_manager
        self._timer = wm.event_timer_add(MODAL_PUMP_S, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = self._pose_job
        if event.type == "TIMER":
            if jobs.current_job() is job:
                jobs.pump_job()          # a few ms: drain events, one slice of the scene
            elif job.outcome is None:         # stopped from outside (the add-on unregistered)
                job.outcome, job.message = "cancelled", "Cancelled: the scene was not changed"
            if job.outcome is None:
                return {"RUNNING_MODAL"}
            self._remove_timer(context)
            return self._end(context, job, self._t0)
        if event.type == "ESC" and event.value == "PRESS":
            if job.steps is None:             # not yet applying: cancel (the pose stays)
                job.cancel()
            return {"RUNNING_MODAL"}
        if event.type == "Z" and (event.ctrl or event.oskey) and event.value == "PRESS":
            self.report({"WARNING"}, busy_message(job))   # no undo under a running re-solve
            return {"RUNNING_MODAL"}
        return {"PASS_THROUGH"}

    def cancel(self, context):
        """Blender ends the operator (a file is loaded, the window closes): cancel the job and
        let the add-on's own timer drain it."""
        job = getattr(self, "_pose_job", None)
        self._remove_timer(context)
        if job is not None and job.outcome is None:
            job.cancel()
            if jobs.current_job() is job and \
                    not bpy.app.timers.is_registered(jobs.pump_job):
                bpy.app.timers.register(jobs.pump_job,
                                        first_interval=jobs.PUMP_INTERVAL_S)

    def _remove_timer(self, context):
        timer = getattr(self, "_timer", None)
        if timer is not None:
            context.window_manager.event_timer_remove(timer)
            self._timer = None

    def job_kwargs(self, context, arm) -> dict:
        return {}


class SKETCH2POSE_OT_flip_depth(_CorrectionOperator, bpy.types.Operator):
    """Flip the bone ending at this joint through the screen plane (toward <-> away from the
    viewer): its screen direction stays, the rest of the pose is re-solved"""
    bl_idname = "sketch2pose.flip_depth"
    bl_label = "Flip Depth"
    bl_options = {"REGISTER", "UNDO"}
    call = staticmethod(calls.flip_depth)

    joint: EnumProperty(name="Joint", items=DEPTH_ITEMS,
                        description="The keypoint the bone ends at (left_wrist = left forearm)")

    def job_kwargs(self, context, arm):
        return {"joint": self.joint}


class SKETCH2POSE_OT_flip_facing(_CorrectionOperator, bpy.types.Operator):
    """Turn the figure to the other facing (seen from the front <-> from the back): the
    joints' left and right are swapped and the pose re-solved"""
    bl_idname = "sketch2pose.flip_facing"
    bl_label = "Flip Facing"
    bl_options = {"REGISTER", "UNDO"}
    call = staticmethod(calls.flip_facing)


SWAP_ITEMS = [("arms", "Arms", "The drawn elbows and wrists: the left arm's labelled right "
                "and the right's left"),
              ("legs", "Legs", "The drawn knees, ankles and toes: the left leg's labelled right "
               "and the right's left")]


class SKETCH2POSE_OT_swap_sides(_CorrectionOperator, bpy.types.Operator):
    """Read the drawn arms (or legs) the other way round: the limb drawn as the left one is
    the right one and the other way round, the torso as it is (near and far limbs mixed up
    in a side view); the pose is fitted again, keeping the depth choices, touches and pins"""
    bl_idname = "sketch2pose.swap_sides"
    bl_label = "Swap Sides"
    bl_options = {"REGISTER", "UNDO"}
    call = staticmethod(calls.swap_sides)

    limbs: EnumProperty(name="Limbs", items=SWAP_ITEMS)

    def job_kwargs(self, context, arm):
        return {"limbs": self.limbs}


class SKETCH2POSE_OT_refit(_CorrectionOperator, bpy.types.Operator):
    """Re-solve the pose from the edited joints and the pinned bones, starting from the
    shown pose"""
    bl_idname = "sketch2pose.refit"
    bl_label = "Refit"
    bl_options = {"REGISTER", "UNDO"}
    call = staticmethod(calls.refit)

    def job_kwargs(self, context, arm):
        result = scene.result_from_prop(arm)
        joints = joints_object(context)
        kp = np.asarray(result.keypoints, float)
        edited = set((result.extras or {}).get("edited_joints") or [])
        if joints is not None:
            new = read_joints_edit(joints, result)
            moved = (np.linalg.norm(new[:, :2] - kp[:, :2], axis=1) > 0.5) | (
                (new[:, 2] > 0) != (kp[:, 2] > 0))
            edited |= {KEYPOINT_NAMES[i] for i in np.nonzero(moved)[0]}
            kp = new
        return {"keypoints": kp, "edited": sorted(edited)}


class SKETCH2POSE_OT_release_contact(_CorrectionOperator, bpy.types.Operator):
    """Let go of this self-contact (the drawing does not show it): the pose is fitted again
    without it, keeping the facing, the depth choices, the pins and the other contacts"""
    bl_idname = "sketch2pose.release_contact"
    bl_label = "Release Contact"
    bl_options = {"REGISTER", "UNDO"}
    call = staticmethod(calls.release_contact)

    index: IntProperty(name="Contact", min=0, description="The contact's place in the "
                       "result's list (the Contacts box, top first)")

    def job_kwargs(self, context, arm):
        n = len(scene.result_from_prop(arm).contacts)
        if self.index >= n:
            raise InputError(f"no contact {self.index} to release: the result has {n}")
        return {"index": self.index}


class SKETCH2POSE_OT_accept_contact(_CorrectionOperator, bpy.types.Operator):
    """Close this suggested self-contact (found in the drawing, but not sure enough to be
    closed at once): the pose is fitted again with it, keeping the facing, the depth choices,
    the pins and the other contacts"""
    bl_idname = "sketch2pose.accept_contact"
    bl_label = "Close Contact"
    bl_options = {"REGISTER", "UNDO"}
    call = staticmethod(calls.accept_contact)

    index: IntProperty(name="Suggestion", min=0, description="The suggestion's place in the "
                       "result's list (the Contacts box, under the closed ones, top first)")

    @classmethod
    def description(cls, context, props):
        """The tooltip names the whole suggestion (the box's label is cut to its width)."""
        doc = " ".join(cls.__doc__.split())
        try:
            arm = properties.result_armature(context)
            c = suggested_contacts(scene.result_from_prop(arm))[props.index]
        except (AttributeError, IndexError, KeyError, TypeError, ValueError):
            return doc
        return (f"{doc}. Found on the sketch bones {', '.join(c.bones)}, heatmap peak "
                f"{100 * float(c.confidence or 0.0):.0f} %")

    def job_kwargs(self, context, arm):
        n = len(suggested_contacts(scene.result_from_prop(arm)))
        if self.index >= n:
            raise InputError(f"no suggested contact {self.index} to close: the result has {n}")
        return {"index": self.index}


class SKETCH2POSE_OT_add_contact(_CorrectionOperator, bpy.types.Operator):
    """Put the hand on this body part (a touch the drawing shows that was not found): the pose
    is fitted again with the hand closed onto it, keeping the facing, the depth choices, the
    pins and the other contacts"""
    bl_idname = "sketch2pose.add_contact"
    bl_label = "Touch"
    bl_options = {"REGISTER", "UNDO"}
    call = staticmethod(calls.add_contact)

    hand: EnumProperty(name="Hand", items=HAND_ITEMS)
    part: EnumProperty(name="Body Part", items=PART_ITEMS, default="pelvis")

    def job_kwargs(self, context, arm):
        if own_arm(self.hand, self.part):             # said at once, before any job
            raise InputError(f"the {self.hand} hand cannot touch its own arm "
                             f"({TOUCH_PARTS[self.part].lower()})")
        return {"hand": self.hand, "part": self.part}


class SKETCH2POSE_OT_next_solution(_CorrectionOperator, bpy.types.Operator):
    """Show the next of the lowest-energy depth readings of the drawing (found on the first
    press, from flips of the most foreshortened limbs: a few seconds)"""
    bl_idname = "sketch2pose.next_solution"
    bl_label = "Next Solution"
    bl_options = {"REGISTER", "UNDO"}
    call = staticmethod(calls.next_solution)

    def job_kwargs(self, context, arm):
        return {"texts": json.loads(arm.get(PROP_ALTERNATIVES) or "[]")}


class SKETCH2POSE_OT_edit_joints(properties.NeedsResult, bpy.types.Operator):
    """Show the drawn joints as points on the sketch and edit them (Edit Mode: move them,
    mark them not drawn); then Refit"""
    bl_idname = "sketch2pose.edit_joints"
    bl_label = "Edit Joints"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        correct = context.scene.sketch2pose_correct
        result = scene.result_from_prop(properties.result_armature(context))
        if context.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        obj = ensure_joints_edit(context, result, joints_object(context))
        correct.joints = obj
        for o in context.view_layer.objects:
            o.select_set(False)
        obj.hide_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        bpy.ops.object.mode_set(mode="EDIT")
        return {"FINISHED"}


class SKETCH2POSE_OT_mark_joints(bpy.types.Operator):
    """Mark the selected joints as not drawn (the fit places them) or as drawn"""
    bl_idname = "sketch2pose.mark_joints"
    bl_label = "Mark Joints"
    bl_options = {"REGISTER", "UNDO"}

    drawn: BoolProperty(name="Drawn", default=False)

    @classmethod
    def poll(cls, context):
        obj = joints_object(context)
        return obj is not None and context.edit_object == obj

    def execute(self, context):
        import bmesh
        obj = context.edit_object
        group = obj.vertex_groups.get(NOT_DRAWN_GROUP) or obj.vertex_groups.new(
            name=NOT_DRAWN_GROUP)
        bm = bmesh.from_edit_mesh(obj.data)
        deform = bm.verts.layers.deform.verify()
        n = 0
        for v in bm.verts:
            if v.select:
                n += 1
                if self.drawn:
                    v[deform].pop(group.index, None)
                else:
                    v[deform][group.index] = 1.0
        bmesh.update_edit_mesh(obj.data)
        if n == 0:
            self.report({"WARNING"}, "Select joints first")
            return {"CANCELLED"}
        return {"FINISHED"}


class SKETCH2POSE_OT_pin_bones(properties.NeedsResult, bpy.types.Operator):
    """Pin (or unpin) the selected bones: a re-solve keeps their rotations as set by hand"""
    bl_idname = "sketch2pose.pin_bones"
    bl_label = "Pin Bones"
    bl_options = {"REGISTER", "UNDO"}

    pin: BoolProperty(name="Pin", default=True)

    def execute(self, context):
        arm = properties.result_armature(context)
        bones = [pb for pb in arm.pose.bones if pb.bone.select]
        if not bones and context.active_pose_bone is not None:
            bones = [context.active_pose_bone]
        bones = [pb for pb in bones if pb.name in SMPLX_JOINT_NAMES[:22]]
        if not bones:
            self.report({"WARNING"}, "Select body bones in Pose Mode first")
            return {"CANCELLED"}
        for pb in bones:
            pb.sketch2pose_pinned = self.pin
        return {"FINISHED"}


CLASSES = (SKETCH2POSE_OT_flip_depth, SKETCH2POSE_OT_flip_facing, SKETCH2POSE_OT_swap_sides,
           SKETCH2POSE_OT_refit, SKETCH2POSE_OT_next_solution, SKETCH2POSE_OT_release_contact,
           SKETCH2POSE_OT_accept_contact, SKETCH2POSE_OT_add_contact, SKETCH2POSE_OT_edit_joints,
           SKETCH2POSE_OT_mark_joints, SKETCH2POSE_OT_pin_bones)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    joints_mesh.register()


def unregister():
    joints_mesh.unregister()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
