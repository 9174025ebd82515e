"""The source side as data: the SMPL-X armature's 55 bones and what each one means.

The names are a copy of the SMPL-X joint names (the project's interface; a test checks the copy
against ``sketch2pose_addon.core.joint_names``) so that this package stands alone. Bone ``name``
on the source armature has its head at SMPL-X joint ``name`` and turns at that joint: the bone
named ``left_shoulder`` is the upper arm, ``left_knee`` the shin, ``left_foot`` the toes.
"""

_HAND = ("index1", "index2", "index3", "middle1", "middle2", "middle3",
         "pinky1", "pinky2", "pinky3", "ring1", "ring2", "ring3",
         "thumb1", "thumb2", "thumb3")

SMPLX_JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "jaw",
    "left_eye_smplhf", "right_eye_smplhf",
) + tuple("left_" + j for j in _HAND) + tuple("right_" + j for j in _HAND)

SMPLX_PARENTS = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
    20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
    21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53,
)
SMPLX_INDEX = {n: i for i, n in enumerate(SMPLX_JOINT_NAMES)}
PARENT_OF = {n: (SMPLX_JOINT_NAMES[p] if p >= 0 else None)
             for n, p in zip(SMPLX_JOINT_NAMES, SMPLX_PARENTS)}

FINGERS = ("thumb", "index", "middle", "ring", "pinky")
FINGER_JOINTS = frozenset(s + f + str(k) for s in ("left_", "right_")
                          for f in FINGERS for k in (1, 2, 3))


def _sided(table):
    out = {}
    for key, value in table.items():
        if "{s}" in key:
            for side in ("left", "right"):
                out[key.format(s=side)] = tuple(v.format(s=side) for v in value)
        else:
            out[key] = tuple(value)
    return out


# Where a bone points: the joints further down its chain, nearest first. The bone's direction
# is the line from its head to the first of these the armature has (a joint at the same spot is
# skipped). Joints with none are leaves: they point along their own bone.
CHAIN_CHILDREN = _sided({
    "pelvis": ("spine1", "spine2", "spine3", "neck"),
    "spine1": ("spine2", "spine3", "neck"),
    "spine2": ("spine3", "neck"),
    "spine3": ("neck", "head"),
    "neck": ("head",),
    "head": (), "jaw": (), "{s}_eye_smplhf": (),
    "{s}_collar": ("{s}_shoulder", "{s}_elbow"),
    "{s}_shoulder": ("{s}_elbow", "{s}_wrist"),
    "{s}_elbow": ("{s}_wrist",),
    "{s}_wrist": ("{s}_middle1", "{s}_ring1", "{s}_index1"),
    "{s}_hip": ("{s}_knee", "{s}_ankle"),
    "{s}_knee": ("{s}_ankle",),
    "{s}_ankle": ("{s}_foot",),
    "{s}_foot": (),
    **{f"{{s}}_{f}1": (f"{{s}}_{f}2", f"{{s}}_{f}3") for f in FINGERS},
    **{f"{{s}}_{f}2": (f"{{s}}_{f}3",) for f in FINGERS},
    **{f"{{s}}_{f}3": () for f in FINGERS},
})

# A second line across the body part (from the first joint to the second) fixes its twist at
# rest, where both rigs have both joints: the hip line for the pelvis, the shoulder line for
# the chest, the knuckle line for each hand, the eye line for the head.
TWIST_REFERENCES = _sided({
    "pelvis": ("left_hip", "right_hip"),
    "spine3": ("left_shoulder", "right_shoulder"),
    "head": ("left_eye_smplhf", "right_eye_smplhf"),
    "{s}_wrist": ("{s}_index1", "{s}_pinky1"),
})

# What a retarget needs on the target: each group is satisfied by any one of its joints.
REQUIRED = (
    ("pelvis",), ("spine1", "spine2", "spine3"), ("neck", "head"),
    ("left_shoulder",), ("left_elbow",), ("left_wrist",),
    ("right_shoulder",), ("right_elbow",), ("right_wrist",),
    ("left_hip",), ("left_knee",), ("left_ankle",),
    ("right_hip",), ("right_knee",), ("right_ankle",),
)

# The body part each joint turns, in the words a user looks for in their rig.
DESCRIPTIONS = _sided({
    "pelvis": ("hips / pelvis (root)",), "spine1": ("lower spine",),
    "spine2": ("middle spine",), "spine3": ("chest / upper spine",),
    "neck": ("neck",), "head": ("head",), "jaw": ("jaw",),
    "{s}_eye_smplhf": ("{s} eye",),
    "{s}_collar": ("{s} clavicle",), "{s}_shoulder": ("{s} upper arm",),
    "{s}_elbow": ("{s} forearm",), "{s}_wrist": ("{s} hand",),
    "{s}_hip": ("{s} thigh",), "{s}_knee": ("{s} shin / calf",),
    "{s}_ankle": ("{s} foot",), "{s}_foot": ("{s} toes",),
    **{f"{{s}}_{f}{k}": (f"{{s}} {f} finger, segment {k}",) for f in FINGERS for k in (1, 2, 3)},
})
DESCRIPTIONS = {k: v[0] for k, v in DESCRIPTIONS.items()}


def describe(joint: str) -> str:
    """``left_elbow (left forearm)``: the SMPL-X name with the body part it turns."""
    return f"{joint} ({DESCRIPTIONS.get(joint, joint)})"


def missing_required(mapping) -> list:
    """The REQUIRED groups a mapping leaves empty, one joint name per group (its first)."""
    return [group[0] if len(group) == 1 else " or ".join(group)
            for group in REQUIRED if not any(j in mapping for j in group)]
