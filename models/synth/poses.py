"""Natural poses for the synthetic drawings: CMU mocap joint positions (27-joint Daz skeleton),
a fixed held-out split by clip, and joint-limit-respecting augmentation (mirroring, more bent
knees/elbows, leaning, crouching/kneeling, lying, hands brought into contact).

All positions are metres in the body frame (Y up, faces +Z, +X = character's left).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

# the shared data sits beside the checkout (../shared/data); SKETCH2POSE_DATA overrides it
DATA_DIR = Path(os.environ.get("SKETCH2POSE_DATA",
                               Path(__file__).resolve().parents[3] / "shared" / "data"))
SPLIT_SEED = 20261213
HELDOUT_FRACTION = 0.1

JOINTS = ('hip', 'abdomen', 'chest', 'neck', 'head', 'leftEye', 'rightEye', 'lCollar', 'lShldr',
          'lForeArm', 'lHand', 'lMid1', 'rCollar', 'rShldr', 'rForeArm', 'rHand', 'rMid1',
          'lButtock', 'lThigh', 'lShin', 'lFoot', 'lFoot_end', 'rButtock', 'rThigh', 'rShin',
          'rFoot', 'rFoot_end')
J = {n: i for i, n in enumerate(JOINTS)}
PARENTS = np.array([-1, 0, 1, 2, 3, 4, 4, 2, 7, 8, 9, 10, 2, 12, 13, 14, 15, 0, 17, 18, 19, 20,
                    0, 22, 23, 24, 25])


def _mirror_perm():
    perm = []
    for n in JOINTS:
        if n.startswith('l') and n[1].isupper():
            m = 'r' + n[1:]
        elif n.startswith('r') and n[1].isupper():
            m = 'l' + n[1:]
        elif n == 'leftEye':
            m = 'rightEye'
        elif n == 'rightEye':
            m = 'leftEye'
        else:
            m = n
        perm.append(J[m])
    return np.array(perm)


MIRROR = _mirror_perm()


def _descendants():
    ch = [[] for _ in JOINTS]
    for j, p in enumerate(PARENTS):
        if p >= 0:
            ch[p].append(j)
    out = []
    for j in range(len(JOINTS)):
        stack, d = list(ch[j]), []
        while stack:
            k = stack.pop()
            d.append(k)
            stack.extend(ch[k])
        out.append(np.array(sorted(d), int))
    return out


DESC = _descendants()


def load_poses(split: str = "train"):
    """(N, 27, 3) positions and per-pose clip keys for 'train' or 'heldout' (fixed seed, by
    clip: 10% of clips of each file never reach training)."""
    pos, keys = [], []
    for fi, name in enumerate(("cmu_poses.npz", "cmu_poses_extra.npz")):
        d = np.load(DATA_DIR / "mocap" / name, allow_pickle=False)
        ci = d["clip_index"].astype(np.int64)
        clips = np.unique(ci)
        rng = np.random.default_rng(SPLIT_SEED + fi)
        n_held = max(1, int(round(HELDOUT_FRACTION * len(clips))))
        held = set(rng.choice(clips, size=n_held, replace=False).tolist())
        sel = np.array([(c in held) == (split == "heldout") for c in ci])
        pos.append(d["positions"][sel].astype(np.float32))
        keys.append(ci[sel] + 1000 * fi)
    return np.concatenate(pos), np.concatenate(keys)


def clip_weights(keys: np.ndarray) -> np.ndarray:
    """Sampling weights: 1/sqrt(frames in clip), so salsa-heavy clips do not dominate."""
    _, inv, cnt = np.unique(keys, return_inverse=True, return_counts=True)
    w = 1.0 / np.sqrt(cnt[inv].astype(np.float64))
    return w / w.sum()


# ----------------------------------------------------------------------------- rotations
def rodrigues(axis, angle):
    a = np.asarray(axis, np.float64)
    a = a / (np.linalg.norm(a) + 1e-12)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def random_rotation(rng, max_angle):
    return rodrigues(rng.normal(size=3), rng.uniform(0, max_angle))


def _unit(v):
    return v / (np.linalg.norm(v) + 1e-12)


def rotate_subtree(P, j, R, pivot=None):
    """Rotate every descendant of joint j about joint j (or ``pivot``) by R."""
    c = P[j] if pivot is None else pivot
    d = DESC[j]
    P[d] = (P[d] - c) @ R.T + c
    return P


def body_frame(P):
    """Pelvis lateral (+X left), up and forward axes of the current pose."""
    lat = _unit(P[J['lThigh']] - P[J['rThigh']])
    up = _unit(P[J['chest']] - P[J['hip']])
    up = _unit(up - lat * (up @ lat))
    fwd = np.cross(lat, up)
    return lat, up, fwd


def bend(P, joint, child, grand, rng, add_deg, max_flex_deg, default_dir):
    """Bend a hinge (knee/elbow) at ``joint`` by ``add_deg`` more, keeping flexion within
    [0, max_flex_deg]. ``default_dir`` is where the child moves when the limb is straight."""
    a, b, c = P[joint], P[child], P[grand]
    u, v = _unit(b - a), _unit(c - b)
    flex = np.degrees(np.arccos(np.clip(u @ v, -1, 1)))
    ax = np.cross(u, v)
    if np.linalg.norm(ax) < 0.15:
        d = default_dir - u * (default_dir @ u)
        ax = np.cross(u, _unit(d))
    new = np.clip(flex + add_deg, 0.0, max_flex_deg)
    rotate_subtree(P, child, rodrigues(ax, np.radians(new - flex)))
    return P


def two_bone_ik(P, root, mid, end, target):
    """Move ``end`` to ``target`` (clamped to reach) keeping bone lengths; the elbow/knee stays
    in the plane of its current bend."""
    a, b, c = P[root].copy(), P[mid].copy(), P[end].copy()
    l1, l2 = np.linalg.norm(b - a), np.linalg.norm(c - b)
    t = target - a
    dist = np.clip(np.linalg.norm(t), abs(l1 - l2) + 1e-3, (l1 + l2) * 0.999)
    t = _unit(t)
    pole = (b - a) - t * ((b - a) @ t)
    if np.linalg.norm(pole) < 1e-4:
        pole = np.cross(t, [0.0, 0.0, 1.0])
    pole = _unit(pole)
    cos_a = (l1 ** 2 + dist ** 2 - l2 ** 2) / (2 * l1 * dist)
    ang = np.arccos(np.clip(cos_a, -1, 1))
    nb = a + l1 * (np.cos(ang) * t + np.sin(ang) * pole)
    nc = a + dist * t
    # carry the hand/foot along rigidly with the last bone
    R1 = _align(c - b, nc - nb)
    rest = DESC[end]
    off = P[rest] - c
    P[mid], P[end] = nb, nc
    P[rest] = nc + off @ R1.T
    return P


def _align(u, v):
    u, v = _unit(u), _unit(v)
    ax = np.cross(u, v)
    s = np.linalg.norm(ax)
    if s < 1e-8:
        return np.eye(3)
    return rodrigues(ax, np.arctan2(s, u @ v))


def augment(P, rng, contact_prob=0.22):
    """A new plausible pose from a mocap pose. Returns (P, tags)."""
    P = P.astype(np.float64).copy()
    tags = []
    if rng.random() < 0.5:
        P = P[MIRROR] * np.array([-1.0, 1.0, 1.0])
        tags.append("mirror")
    lat, up, fwd = body_frame(P)
    r = rng.random()
    if r < 0.10:     # crouch / kneel / sit on the floor: hips and knees flex together
        tags.append("crouch")
        for s in ('l', 'r'):
            hip_flex = np.radians(rng.uniform(40, 115))
            rotate_subtree(P, J[s + 'Thigh'], rodrigues(lat, -hip_flex) @ random_rotation(rng, 0.2))
            bend(P, J[s + 'Shin'], J[s + 'Foot'], J[s + 'Foot_end'], rng, rng.uniform(60, 150),
                 150, -fwd)
    else:
        for s in ('l', 'r'):
            if rng.random() < 0.35:
                rotate_subtree(P, J[s + 'Thigh'],
                               rodrigues(lat, -np.radians(rng.uniform(-15, 60))) @ random_rotation(rng, 0.25))
            if rng.random() < 0.35:
                bend(P, J[s + 'Shin'], J[s + 'Foot'], J[s + 'Foot_end'], rng,
                     rng.uniform(-20, 80), 150, -fwd)
    for s in ('l', 'r'):
        if rng.random() < 0.4:
            rotate_subtree(P, J[s + 'Shldr'], random_rotation(rng, np.radians(50)))
        if rng.random() < 0.4:
            bend(P, J[s + 'ForeArm'], J[s + 'Hand'], J[s + 'Mid1'], rng, rng.uniform(-40, 90),
                 150, fwd)
    if rng.random() < 0.14:  # the children's-drawing stance: arms out to the sides, legs apart
        tags.append("spread")
        for s, sgn in (('l', 1.0), ('r', -1.0)):
            elev = np.radians(rng.uniform(-60, 70))
            d = lat * sgn * np.cos(elev) + up * np.sin(elev) + fwd * rng.normal(0, 0.25)
            cur = P[J[s + 'ForeArm']] - P[J[s + 'Shldr']]
            rotate_subtree(P, J[s + 'Shldr'], _align(cur, d))
            bend(P, J[s + 'ForeArm'], J[s + 'Hand'], J[s + 'Mid1'], rng, rng.uniform(-60, 40), 150,
                 up if rng.random() < 0.5 else fwd)
            if rng.random() < 0.7:
                thigh = P[J[s + 'Shin']] - P[J[s + 'Thigh']]
                ab = np.radians(rng.uniform(5, 30))
                want = -up * np.cos(ab) + lat * sgn * np.sin(ab)
                rotate_subtree(P, J[s + 'Thigh'], _align(thigh, want))
    if rng.random() < 0.3:   # lean / twist the upper body
        R = rodrigues(lat, np.radians(rng.uniform(-15, 35))) @ rodrigues(fwd, np.radians(rng.normal(0, 10))) \
            @ rodrigues(up, np.radians(rng.normal(0, 15)))
        rotate_subtree(P, J['abdomen'], R)
    if rng.random() < 0.3:
        rotate_subtree(P, J['neck'], random_rotation(rng, np.radians(30)))
    if rng.random() < contact_prob:
        P = make_contact(P, rng)
        tags.append("contact")
    if rng.random() < 0.08:  # lying (on back, front or side) or tumbling
        axis = [np.array([1.0, 0, 0]), np.array([0, 0, 1.0])][rng.integers(2)]
        sign = rng.choice([-1.0, 1.0])
        P = (P - P[0]) @ rodrigues(axis, sign * np.radians(rng.uniform(60, 110))).T
        tags.append("lying")
    return P.astype(np.float32), tags


def make_contact(P, rng):
    """Bring a hand onto another body part (hands together, hand on hip/knee/head, arms
    crossed) with two-bone IK; the hand's centre ends a little off the target's surface."""
    lat, up, fwd = body_frame(P)
    s = 'l' if rng.random() < 0.5 else 'r'
    o = 'r' if s == 'l' else 'l'
    hip_side = P[J['hip']] + (0.16 if s == 'l' else -0.16) * lat + 0.06 * up
    choices = [
        (P[J[o + 'Hand']], 0.07),                       # hands together
        (hip_side, 0.06),                               # hand on own hip
        (P[J['hip']] + (-0.16 if s == 'l' else 0.16) * lat + 0.06 * up, 0.08),  # other hip
        (P[J['head']] + 0.08 * up, 0.10),               # hand on head
        (P[J[o + 'ForeArm']], 0.08),                    # arms crossed / hand on elbow
        (P[J[o + 'Shldr']], 0.08),                      # hand on shoulder
        (P[J[s + 'Shin']], 0.09),                       # hand on own knee
        (P[J[o + 'Shin']], 0.09),
        (P[J['chest']] + 0.1 * fwd, 0.04),              # hand on chest
    ]
    tgt, off = choices[rng.integers(len(choices))]
    d = _unit(P[J[s + 'Hand']] - tgt + 0.02 * rng.normal(size=3))
    two_bone_ik(P, J[s + 'Shldr'], J[s + 'ForeArm'], J[s + 'Hand'], tgt + off * d)
    if rng.random() < 0.25:  # both hands
        d = _unit(P[J[o + 'Hand']] - P[J[s + 'Hand']] + 0.02 * rng.normal(size=3))
        two_bone_ik(P, J[o + 'Shldr'], J[o + 'ForeArm'], J[o + 'Hand'], P[J[s + 'Hand']] + 0.07 * d)
    return P
