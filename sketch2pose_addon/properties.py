"""The add-on's state: one PropertyGroup on the scene (options, live sliders, the result's
objects) and one on the window manager (the running job's progress, never saved)."""
import math

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, PointerProperty,
                       StringProperty)

from . import scene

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


class Sketch2PoseJobStatus(bpy.types.PropertyGroup):
    """Progress of the running job (window manager: not saved, not undone)."""
    running: BoolProperty(default=False)
    stage: StringProperty(default="")
    progress: FloatProperty(default=0.0, min=0.0, max=1.0, subtype="FACTOR")
    message: StringProperty(default="")
    message_is_error: BoolProperty(default=False)


CLASSES = (Sketch2PoseSettings, Sketch2PoseJobStatus)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.sketch2pose = PointerProperty(type=Sketch2PoseSettings)
    bpy.types.WindowManager.sketch2pose_job = PointerProperty(type=Sketch2PoseJobStatus)


def unregister():
    del bpy.types.WindowManager.sketch2pose_job
    del bpy.types.Scene.sketch2pose
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
