"""The add-on's state: a PropertyGroup on the scene (options, live sliders, the result's
objects), the corrections' one beside it (the joints mesh, the Touch box), the pose bones' pin
flag, one on the window manager (the running job's progress, never saved), and what the
operators read of them: the fit options, the result armature and its pose."""
import math

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, PointerProperty,
                       StringProperty)

from . import preferences, scene
from .core.joint_names import TOUCH_PARTS

_HAND_ITEMS = [
    ("FITTED", "As Fitted", "Keep the hand pose of the result (the fit does not infer hands)"),
    ("RELAXED", "Relaxed", "A hand at rest, fingers gently curled"),
    ("FLAT", "Flat Palm", "An open flat palm"),
    ("FIST", "Fist", "A closed fist, thumb over the fingers"),
    ("PALMAR_FLEXION", "Palmar Flexion",
     "Straight fingers bent towards the palm at the knuckles"),
]


def _update_left_hand(self, context):
    scene.update_live_pose(self.armature, self, "left_hand")


def _update_right_hand(self, context):
    scene.update_live_pose(self.armature, self, "right_hand")


def _update_head(self, context):
    scene.update_live_pose(self.armature, self, "head")


def _redraw_views(self, context):
    from . import overlay
    overlay.redraw_views(context)


def _poll_armature(self, obj):
    return obj.type == "ARMATURE"


class Sketch2PoseSettings(bpy.types.PropertyGroup):
    image_source: EnumProperty(
        name="Sketch", description="Where the sketch comes from",
        items=[("FILE", "File", "A bitmap file on disk"),
               ("IMAGE", "Image", "An image already in this .blend file")],
        default="FILE")
    image_path: StringProperty(
        name="Sketch File", description="The bitmap sketch of one character (PNG, JPEG, ...)",
        subtype="FILE_PATH")
    image: PointerProperty(
        name="Sketch Image", type=bpy.types.Image,
        description="An image in this .blend file to use as the sketch")
    figures: EnumProperty(
        name="Figures", description="How many figures the sketch holds",
        items=[("ONE", "One", "The sketch is one figure"),
               ("ALL", "All", "A sheet of several figures: pose every human figure on it, in "
                "reading order (rows top to bottom, then left to right), each with its own "
                "armature placed where it stands; drawings that are not a human figure are "
                "skipped and named")],
        default="ONE")
    keypoints_path: StringProperty(
        name="Joints File",
        description="Optional: fit to the joints in this JSON file (a result JSON or any "
                    "object with a 'keypoints' member) instead of detecting them",
        subtype="FILE_PATH")

    mode: EnumProperty(
        name="Method", description="How the 3D pose is fitted to the drawn joints",
        items=[("SKETCH2POSE", "Sketch2Pose",
                "The paper's method: bone foreshortening, parallel bones, self-contacts"),
               ("REPROJECTION", "Reprojection",
                "Plain L2 reprojection of the joints (the baseline), for comparison")],
        default="SKETCH2POSE")
    lambda_f: FloatProperty(
        name="Foreshortening Trust",
        description="How strongly the fit follows the foreshortening read from the drawn "
                    "bone lengths (the paper's lambda_f; 0 ignores it)",
        default=10.0, min=0.0, soft_max=50.0)
    use_contacts: BoolProperty(
        name="Use Contacts",
        description="Make body parts that touch in the sketch touch in 3D (self-contacts), "
                    "and keep the hands out of the body",
        default=True)
    close_unsure_contacts: BoolProperty(
        name="Close Unsure Contacts",
        description="Also close the self-contacts the network is not sure of (otherwise they "
                    "are only suggested in the Contacts box, each closed with one click)",
        default=False)
    quality: EnumProperty(
        name="Quality", description="Speed of the fit",
        items=[("FAST", "Fast", "The learned lifter starts the fit and sets the foreshortening; "
                 "contacts on the decimated contact mesh: a second or two"),
               ("PAPER", "Paper-faithful", "The paper's way: the lifter fine-tuned per sketch "
                 "(EFT), the cubic foreshortening transform f, contacts on the full mesh: slower")],
        default="FAST")

    left_hand_preset: EnumProperty(name="Left Hand", items=_HAND_ITEMS, default="FITTED",
                                   description="Hand pose of the character's left hand",
                                   update=_update_left_hand)
    left_hand_curl: FloatProperty(name="Curl", description="How far the left hand preset "
                                  "is applied (0 = flat, 1 = full)",
                                  default=1.0, min=0.0, max=1.0, subtype="FACTOR",
                                  update=_update_left_hand)
    right_hand_preset: EnumProperty(name="Right Hand", items=_HAND_ITEMS, default="FITTED",
                                    description="Hand pose of the character's right hand",
                                    update=_update_right_hand)
    right_hand_curl: FloatProperty(name="Curl", description="How far the right hand preset "
                                   "is applied (0 = flat, 1 = full)",
                                   default=1.0, min=0.0, max=1.0, subtype="FACTOR",
                                   update=_update_right_hand)
    head_turn: FloatProperty(
        name="Head Turn", description="Turn the head about the neck's axis (positive: towards "
        "the character's left)", default=0.0, min=-math.radians(90), max=math.radians(90),
        subtype="ANGLE", unit="ROTATION", update=_update_head)

    show_contacts: BoolProperty(
        name="Show Contacts",
        description="Draw the self-contacts found in the sketch over the reference sketch in "
                    "the 3D View (the two body parts that touch and their gap)",
        default=True, update=_redraw_views)

    armature: PointerProperty(name="Result Armature", type=bpy.types.Object,
                              poll=_poll_armature,
                              description="The SMPL-X armature the last result posed")
    body: PointerProperty(name="Result Body", type=bpy.types.Object)
    reference: PointerProperty(name="Reference Image", type=bpy.types.Object)
    joints_2d: PointerProperty(name="2D Joints", type=bpy.types.Object)


HAND_ITEMS = [("left", "Left Hand", "The character's left hand"),
              ("right", "Right Hand", "The character's right hand")]
PART_ITEMS = [(k, v, f"Put the hand on the {v.lower()}") for k, v in TOUCH_PARTS.items()]


class Sketch2PoseCorrectSettings(bpy.types.PropertyGroup):
    """The corrections' state (``correction_operators``, ``joints_mesh``)."""
    joints: PointerProperty(name="Joints", type=bpy.types.Object,
                            description="The editable drawn joints over the sketch")
    auto_refit: BoolProperty(name="Refit After Edit", default=True,
                             description="Refit when leaving the joints' Edit Mode, while a "
                                         "re-solve takes under a second")
    touch_hand: EnumProperty(name="Hand", items=HAND_ITEMS,
                             description="The hand the Contacts box's Touch puts on the body")
    touch_part: EnumProperty(name="Body Part", items=PART_ITEMS, default="pelvis",
                             description="Where the Contacts box's Touch puts the hand")
    last_solve_s: FloatProperty(name="Last Re-solve", default=0.0, unit="TIME_ABSOLUTE",
                                description="Seconds the last correction took")


class Sketch2PoseJobStatus(bpy.types.PropertyGroup):
    """Progress of the running job (window manager: not saved, not undone)."""
    running: BoolProperty(default=False)
    stage: StringProperty(default="")
    progress: FloatProperty(default=0.0, min=0.0, max=1.0, subtype="FACTOR")
    message: StringProperty(default="")
    message_is_error: BoolProperty(default=False)


# ---------------------------------------------------------------------------------- reading
def fit_options(context) -> dict:
    """The panel's fit settings as ``FitOptions`` fields (``calls.fit_options`` makes the
    core's FitOptions): every operator's one reading of them."""
    settings = context.scene.sketch2pose
    every_contact = {"contact_sure": 0.0} if settings.close_unsure_contacts else {}
    return dict(mode=settings.mode.lower(), lambda_f=settings.lambda_f,
                use_contacts=settings.use_contacts, quality=settings.quality.lower(),
                **every_contact, body_path=preferences.body_path(context))


def result_armature(context):
    """The armature of the last result in this scene, or None (nothing posed yet)."""
    arm = context.scene.sketch2pose.armature
    if arm is not None and arm.get(scene.PROP_RESULT):
        return arm
    return None


def current_result(context):
    """The shown pose as a PoseResult: the fit with the live hand/head edits, joints from the
    armature (viewer frame)."""
    arm = result_armature(context)
    res = scene.result_from_prop(arm)
    res.smplx = scene.effective_smplx(arm, context.scene.sketch2pose, res.smplx)
    res.joints_3d = scene.from_blender(scene.joints_world(arm))
    return res


class NeedsResult:
    """An operator on the posed result: available once a sketch is posed."""

    @classmethod
    def poll(cls, context):
        if result_armature(context) is None:
            cls.poll_message_set("Pose a sketch first")
            return False
        return True


CLASSES = (Sketch2PoseSettings, Sketch2PoseCorrectSettings, Sketch2PoseJobStatus)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.sketch2pose = PointerProperty(type=Sketch2PoseSettings)
    bpy.types.Scene.sketch2pose_correct = PointerProperty(type=Sketch2PoseCorrectSettings)
    bpy.types.PoseBone.sketch2pose_pinned = BoolProperty(
        name="Pin", default=False,
        description="Keep this bone's rotation when the pose is re-solved (Sketch2Pose)")
    bpy.types.WindowManager.sketch2pose_job = PointerProperty(type=Sketch2PoseJobStatus)


def unregister():
    del bpy.types.WindowManager.sketch2pose_job
    del bpy.types.PoseBone.sketch2pose_pinned
    del bpy.types.Scene.sketch2pose_correct
    del bpy.types.Scene.sketch2pose
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
