"""Joint names as data: the 18 sketch keypoints and the 55 SMPL-X joints.

These names are the project's API (see ``interfaces.md``): they appear unchanged in the
result JSON, in the Blender armature's bone names and in the retargeting bone maps.
"""

KEYPOINT_NAMES = (
    "head", "neck", "spine", "pelvis",
    "left_shoulder", "left_elbow", "left_wrist",
    "right_shoulder", "right_elbow", "right_wrist",
    "left_hip", "left_knee", "left_ankle", "left_toe",
    "right_hip", "right_knee", "right_ankle", "right_toe",
)

_HAND_JOINTS = ("index1", "index2", "index3", "middle1", "middle2", "middle3",
                "pinky1", "pinky2", "pinky3", "ring1", "ring2", "ring3",
                "thumb1", "thumb2", "thumb3")

SMPLX_JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "jaw",
    "left_eye_smplhf", "right_eye_smplhf",
) + tuple("left_" + j for j in _HAND_JOINTS) + tuple("right_" + j for j in _HAND_JOINTS)

# SMPL-X kinematic tree (parent index per joint, -1 for the root), the standard layout.
SMPLX_PARENTS = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
    # left hand: index, middle, pinky, ring, thumb chains rooted at left_wrist (20)
    20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
    # right hand rooted at right_wrist (21)
    21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53,
)

SMPLX_INDEX = {name: i for i, name in enumerate(SMPLX_JOINT_NAMES)}
KEYPOINT_INDEX = {name: i for i, name in enumerate(KEYPOINT_NAMES)}

# Which SMPL-X joint each sketch keypoint is (interfaces.md).
KEYPOINT_TO_SMPLX = {
    "head": "head", "neck": "neck", "spine": "spine3", "pelvis": "pelvis",
    "left_shoulder": "left_shoulder", "left_elbow": "left_elbow", "left_wrist": "left_wrist",
    "right_shoulder": "right_shoulder", "right_elbow": "right_elbow",
    "right_wrist": "right_wrist",
    "left_hip": "left_hip", "left_knee": "left_knee", "left_ankle": "left_ankle",
    "left_toe": "left_foot",
    "right_hip": "right_hip", "right_knee": "right_knee", "right_ankle": "right_ankle",
    "right_toe": "right_foot",
}
KEYPOINT_SMPLX_INDICES = tuple(SMPLX_INDEX[KEYPOINT_TO_SMPLX[k]] for k in KEYPOINT_NAMES)

# The drawn skeleton: bones between sketch keypoints (parent, child), a tree rooted at pelvis.
SKETCH_BONES = (
    ("pelvis", "spine"), ("spine", "neck"), ("neck", "head"),
    ("neck", "left_shoulder"), ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
    ("neck", "right_shoulder"), ("right_shoulder", "right_elbow"),
    ("right_elbow", "right_wrist"),
    ("pelvis", "left_hip"), ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
    ("left_ankle", "left_toe"),
    ("pelvis", "right_hip"), ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
    ("right_ankle", "right_toe"),
)
SKETCH_BONE_INDICES = tuple((KEYPOINT_INDEX[a], KEYPOINT_INDEX[b]) for a, b in SKETCH_BONES)


def _rotated_by(parent: str, child: str) -> str:
    if parent == "pelvis" and child == "spine":
        return "spine1"
    if parent == "neck" and child.endswith("_shoulder"):
        return child.replace("shoulder", "collar")
    return KEYPOINT_TO_SMPLX[parent]


# A sketch bone is named by the keypoint it ends at ("left_wrist" = the left forearm, "neck" =
# the torso); BONE_ROTATED_BY: the SMPL-X joint (= Blender bone) whose rotation turns it.
BONE_END_JOINTS = tuple(b for _, b in SKETCH_BONES)
BONE_ROTATED_BY = {b: _rotated_by(a, b) for a, b in SKETCH_BONES}

# Paper Sec. 4.4: foreshortening is normalised separately over the upper and lower body.
UPPER_BODY_BONES = tuple(b for b in SKETCH_BONES
                         if not any(s in b[1] for s in ("hip", "knee", "ankle", "toe")))
LOWER_BODY_BONES = tuple(b for b in SKETCH_BONES if b not in UPPER_BODY_BONES)

# The SMPL-X parameter names, as the smplx package's SMPLX.forward arguments, with sizes.
SMPLX_PARAM_SIZES = {
    "global_orient": 3, "body_pose": 63, "left_hand_pose": 45, "right_hand_pose": 45,
    "jaw_pose": 3, "leye_pose": 3, "reye_pose": 3, "betas": 10, "transl": 3,
}


def mirror_name(name: str) -> str:
    """The same joint on the character's other side (``left_knee`` <-> ``right_knee``)."""
    if name.startswith("left_"):
        return "right_" + name[5:]
    if name.startswith("right_"):
        return "left_" + name[6:]
    return name


# the body parts a hand can be put on (SMPL-X joints carrying their skin, as the contact terms
# label them) and their names in the panel
TOUCH_PARTS = {"head": "Head", "neck": "Neck", "spine3": "Chest", "spine2": "Belly",
               "spine1": "Waist", "pelvis": "Hips", "left_hip": "Left Thigh",
               "right_hip": "Right Thigh", "left_knee": "Left Shin", "right_knee": "Right Shin",
               "left_shoulder": "Left Upper Arm", "right_shoulder": "Right Upper Arm",
               "left_elbow": "Left Forearm", "right_elbow": "Right Forearm",
               "left_wrist": "Left Hand", "right_wrist": "Right Hand"}


def own_arm(hand: str, part: str) -> bool:
    """Whether the body part ``part`` is on the ``hand``'s own arm (a hand cannot touch it)."""
    return part in (f"{hand}_wrist", f"{hand}_elbow", f"{hand}_shoulder")
