"""A drawn body made of primitives around a 27-joint skeleton, with cartoon proportions, and
the 18 keypoint labels and self-contacts measured on that same (scaled) body.

Primitives are tapered capsules ('cap': a, b, ra, rb) and ellipsoids ('ell': centre, 3x3 matrix
whose columns are the semi-axes). Units: metres, body frame (Y up, faces +Z, +X = left).
"""
from __future__ import annotations

import numpy as np

from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES
from .poses import J, PARENTS, _unit

# parts: name -> index. Order matters only for ids in the part map.
PARTS = ("head", "neck", "chest", "waist", "pelvis",
         "l_uarm", "l_farm", "l_hand", "r_uarm", "r_farm", "r_hand",
         "l_thigh", "l_shin", "l_foot", "r_thigh", "r_shin", "r_foot",
         "hair", "dress", "extra")
P_ID = {n: i for i, n in enumerate(PARTS)}
N_PARTS = len(PARTS)

# pairs joined at a joint: no line is drawn between them where the surface is continuous
_ADJ = [("head", "neck"), ("neck", "chest"), ("chest", "waist"), ("waist", "pelvis"),
        ("chest", "l_uarm"), ("chest", "r_uarm"), ("l_uarm", "l_farm"), ("l_farm", "l_hand"),
        ("r_uarm", "r_farm"), ("r_farm", "r_hand"), ("pelvis", "l_thigh"), ("pelvis", "r_thigh"),
        ("l_thigh", "l_shin"), ("l_shin", "l_foot"), ("r_thigh", "r_shin"), ("r_shin", "r_foot"),
        ("chest", "pelvis"), ("neck", "l_uarm"), ("neck", "r_uarm"), ("dress", "waist"),
        ("dress", "pelvis"), ("head", "hair"), ("extra", "chest"), ("extra", "waist"), ("extra", "pelvis")]
ADJ = np.zeros((N_PARTS + 1, N_PARTS + 1), bool)   # last row/col: background
for a, b in _ADJ:
    ADJ[P_ID[a], P_ID[b]] = ADJ[P_ID[b], P_ID[a]] = True

# body regions for self-contact: two parts may "touch" only when far apart along the surface
_REGION = {"head": "head", "neck": "head", "hair": "head", "chest": "torso", "waist": "torso",
           "pelvis": "torso", "dress": "torso", "extra": "torso",
           "l_uarm": "larm", "l_farm": "larm", "l_hand": "larm",
           "r_uarm": "rarm", "r_farm": "rarm", "r_hand": "rarm",
           "l_thigh": "lleg", "l_shin": "lleg", "l_foot": "lleg",
           "r_thigh": "rleg", "r_shin": "rleg", "r_foot": "rleg"}


def _contact_ok(a: str, b: str) -> bool:
    ra, rb = _REGION[a], _REGION[b]
    if ra == rb:
        return False
    pair = {a, b}
    # always-touching or geodesically near pairs: upper arm / torso, thigh / thigh, thigh / torso,
    # dress (it covers the legs), neck / shoulders
    if ("l_uarm" in pair or "r_uarm" in pair) and ({ra, rb} & {"torso", "head"}):
        return False
    if pair == {"l_thigh", "r_thigh"}:
        return False
    if {ra, rb} == {"head", "torso"}:
        return False
    if ({ra, rb} == {"torso", "lleg"} or {ra, rb} == {"torso", "rleg"}) and \
            (pair & {"l_thigh", "r_thigh", "dress", "extra"}):
        return False
    if "dress" in pair or "extra" in pair or "hair" in pair:
        return False
    return True


CONTACT_OK = np.array([[_contact_ok(a, b) for b in PARTS] for a in PARTS])

KP = {n: i for i, n in enumerate(KEYPOINT_NAMES)}


def scale_skeleton(P, rng, cartoon: bool):
    """Per-segment bone scaling (long legs, short arms, long torso...) applied down the tree;
    returns the scaled joint positions and the proportion parameters used."""
    if cartoon:
        prop = dict(leg=rng.uniform(0.6, 1.35), arm=rng.uniform(0.6, 1.3), torso=rng.uniform(0.7, 1.4),
                    head=rng.choice([rng.uniform(1.0, 1.6), rng.uniform(1.6, 2.8)]),
                    limb_r=rng.uniform(0.6, 2.2), torso_w=rng.uniform(0.8, 2.0), neck=rng.uniform(0.2, 1.2))
    else:
        prop = dict(leg=rng.uniform(0.9, 1.12), arm=rng.uniform(0.9, 1.1), torso=rng.uniform(0.9, 1.1),
                    head=rng.uniform(0.9, 1.25), limb_r=rng.uniform(0.75, 1.35),
                    torso_w=rng.uniform(0.85, 1.35), neck=rng.uniform(0.8, 1.1))
    seg = np.ones(len(PARENTS))
    for n in ("lThigh", "lShin", "lFoot", "rThigh", "rShin", "rFoot"):
        seg[J[n]] = prop["leg"]
    for n in ("lForeArm", "lHand", "rForeArm", "rHand"):
        seg[J[n]] = prop["arm"]
    for n in ("abdomen", "chest"):
        seg[J[n]] = prop["torso"]
    seg[J["neck"]] = prop["torso"]
    seg[J["head"]] = prop["neck"]
    for n in ("leftEye", "rightEye"):
        seg[J[n]] = prop["head"]
    for n in ("lMid1", "rMid1", "lFoot_end", "rFoot_end"):
        seg[J[n]] = np.sqrt(prop["limb_r"]) * 0.5 + 0.5
    # a wide body carries its limbs at its sides (children's drawings): hip and shoulder
    # joints move out with the torso width
    for n in ("lButtock", "rButtock"):
        seg[J[n]] = prop["torso_w"] ** 0.8
    for n in ("lShldr", "rShldr"):
        seg[J[n]] = prop["torso_w"]
    Q = P.copy()
    for j in range(1, len(PARENTS)):
        p = PARENTS[j]
        Q[j] = Q[p] + seg[j] * (P[j] - P[p])
    return Q, prop


def _frame(x_axis, up):
    x = _unit(x_axis)
    y = _unit(up - x * (up @ x))
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=1)    # columns


def head_frame(Q):
    up = _unit(Q[J["head"]] - Q[J["neck"]])
    eyes = 0.5 * (Q[J["leftEye"]] + Q[J["rightEye"]])
    lat = Q[J["leftEye"]] - Q[J["rightEye"]]
    F = _frame(lat, up)                  # columns: left, up, forward
    fwd = F[:, 2]
    if fwd @ (eyes - Q[J["head"]]) < 0:
        F[:, 2] = -fwd
    return F


def build_body(Q, prop, rng, cfg):
    """Primitives list [(kind, part, params...)], labels (18, 3) 3D, head centre/frame/radius."""
    prims = []
    lr, tw, hs = prop["limb_r"], prop["torso_w"], prop["head"]
    # head: centre above/behind the skull-base joint, scaled with the head
    HF = head_frame(Q)
    head_r = 0.095 * hs
    hc = Q[J["head"]] + HF[:, 1] * 0.075 * hs + HF[:, 2] * 0.015 * hs
    ax = HF @ np.diag([0.085, 0.11, 0.095]) * hs * rng.uniform(0.9, 1.1, size=3)
    prims.append(("ell", P_ID["head"], hc, ax))
    prims.append(("cap", P_ID["neck"], Q[J["neck"]], Q[J["head"]] + HF[:, 1] * 0.02 * hs,
                  0.05 * min(lr, 1.4), 0.045 * min(lr, 1.4)))
    if cfg.get("hair"):
        k = cfg["hair"]
        hax = HF @ np.diag([1.08, 1.05 if k != "bun" else 0.6, 1.0]) @ np.diag([0.085, 0.11, 0.095]) * hs
        off = HF[:, 1] * 0.02 * hs - HF[:, 2] * 0.025 * hs
        if k == "bun":
            off = HF[:, 1] * 0.1 * hs - HF[:, 2] * 0.05 * hs
        prims.append(("ell", P_ID["hair"], hc + off, hax * rng.uniform(0.95, 1.15)))
        if k == "long":
            prims.append(("cap", P_ID["hair"], hc - HF[:, 2] * 0.04 * hs,
                          hc - HF[:, 1] * rng.uniform(0.15, 0.35) * hs - HF[:, 2] * 0.06 * hs,
                          0.08 * hs, 0.07 * hs))
    # torso
    lat = Q[J["lShldr"]] - Q[J["rShldr"]]
    up_c = Q[J["neck"]] - Q[J["abdomen"]]
    Fc = _frame(lat, up_c)
    chest_c = 0.5 * (Q[J["chest"]] + Q[J["neck"]]) - Fc[:, 1] * 0.03
    shoulder_w = 0.5 * np.linalg.norm(lat)
    prims.append(("ell", P_ID["chest"], chest_c,
                  Fc @ np.diag([max(shoulder_w * 0.95, 0.12 * tw), 0.17 * prop["torso"], 0.11 * tw])))
    Fw = _frame(Q[J["lThigh"]] - Q[J["rThigh"]], Q[J["chest"]] - Q[J["hip"]])
    prims.append(("ell", P_ID["waist"], Q[J["abdomen"]] + Fw[:, 1] * 0.02,
                  Fw @ np.diag([0.125 * tw, 0.13 * prop["torso"], 0.095 * tw])))
    pel_c = Q[J["hip"]] + Fw[:, 1] * 0.03
    prims.append(("ell", P_ID["pelvis"], pel_c, Fw @ np.diag([0.16 * tw, 0.11, 0.105 * tw])))
    if cfg.get("blob"):   # one big rounded body (children's drawings, costumes)
        bc = 0.5 * (chest_c + pel_c)
        h = 0.5 * np.linalg.norm(chest_c - pel_c) + 0.18
        prims.append(("ell", P_ID["extra"], bc, Fw @ np.diag([0.26 * tw, h, 0.2 * tw])))
    if cfg.get("costume"):   # one big shape from above the head to the hips (a candy, a bag)
        top = hc + HF[:, 1] * 0.12 * hs
        bot = 0.5 * (Q[J["hip"]] + 0.5 * (Q[J["lShin"]] + Q[J["rShin"]]))
        prims.append(("cap", P_ID["extra"], top, bot, rng.uniform(0.05, 0.12) * hs,
                      rng.uniform(0.2, 0.32) * max(tw, 1.0)))
    if cfg.get("dress"):
        knees = 0.5 * (Q[J["lShin"]] + Q[J["rShin"]])
        top = Q[J["abdomen"]]
        t = cfg["dress"]
        bottom = top + t * (knees - top)
        rb = 0.16 + 0.35 * t * rng.uniform(0.6, 1.2)
        prims.append(("cap", P_ID["dress"], top, bottom, 0.13 * tw, rb * max(tw, 1.0)))
    # limbs
    for s, side in (("l", "l_"), ("r", "r_")):
        prims.append(("cap", P_ID[side + "uarm"], Q[J[s + "Shldr"]], Q[J[s + "ForeArm"]],
                      0.052 * lr, 0.042 * lr))
        prims.append(("cap", P_ID[side + "farm"], Q[J[s + "ForeArm"]], Q[J[s + "Hand"]],
                      0.042 * lr, 0.032 * lr))
        hand_end = Q[J[s + "Hand"]] + 0.9 * (Q[J[s + "Mid1"]] - Q[J[s + "Hand"]])
        prims.append(("cap", P_ID[side + "hand"], Q[J[s + "Hand"]], hand_end,
                      0.036 * max(lr, 0.8) * cfg.get("hand_s", 1.0), 0.03 * max(lr, 0.8) * cfg.get("hand_s", 1.0)))
        prims.append(("cap", P_ID[side + "thigh"], Q[J[s + "Thigh"]], Q[J[s + "Shin"]],
                      0.085 * lr, 0.058 * lr))
        prims.append(("cap", P_ID[side + "shin"], Q[J[s + "Shin"]], Q[J[s + "Foot"]],
                      0.056 * lr, 0.04 * lr))
        heel = Q[J[s + "Foot"]] - 0.25 * (Q[J[s + "Foot_end"]] - Q[J[s + "Foot"]])
        prims.append(("cap", P_ID[side + "foot"], heel, Q[J[s + "Foot_end"]],
                      0.045 * max(lr, 0.8) * cfg.get("foot_s", 1.0), 0.035 * max(lr, 0.8) * cfg.get("foot_s", 1.0)))
    labels = keypoint_labels(Q, hc)
    return prims, labels, (hc, HF, head_r)


def keypoint_labels(Q, head_centre):
    """The 18 keypoints on the drawn body. 'head' is the drawn head's centre (what people
    annotate); pelvis = the Daz hip joint raised 2.6 cm."""
    L = np.zeros((18, 3))
    up = _unit(Q[J["abdomen"]] - Q[J["hip"]])
    L[KP["head"]] = head_centre
    L[KP["neck"]] = Q[J["neck"]]
    L[KP["spine"]] = Q[J["chest"]]
    L[KP["pelvis"]] = Q[J["hip"]] + 0.026 * up
    for s, name in (("l", "left_"), ("r", "right_")):
        L[KP[name + "shoulder"]] = Q[J[s + "Shldr"]]
        L[KP[name + "elbow"]] = Q[J[s + "ForeArm"]]
        L[KP[name + "wrist"]] = Q[J[s + "Hand"]]
        L[KP[name + "hip"]] = Q[J[s + "Thigh"]]
        L[KP[name + "knee"]] = Q[J[s + "Shin"]]
        L[KP[name + "ankle"]] = Q[J[s + "Foot"]]
        L[KP[name + "toe"]] = Q[J[s + "Foot_end"]]
    return L


FOREARMS = (P_ID["l_farm"], P_ID["r_farm"])


def _axis_samples(prim, n=9):
    """Points along a primitive's axis with the local radius (ellipsoids: longest axis).
    Forearms only from mid-forearm to the wrist: an elbow resting on the waist is not what
    people mark as a self-contact, a hand or forearm across the body is."""
    if prim[0] == "cap":
        _, pid, a, b, ra, rb = prim
        t = np.linspace(0.5 if pid in FOREARMS else 0.0, 1, n)[:, None]
        return a + t * (b - a), (ra + t[:, 0] * (rb - ra))
    _, _, c, ax = prim
    lens = np.linalg.norm(ax, axis=0)
    k = int(np.argmax(lens))
    others = [i for i in range(3) if i != k]
    r = float(np.sqrt(lens[others[0]] * lens[others[1]]))
    half = max(lens[k] - r, 0.0)
    u = ax[:, k] / (lens[k] + 1e-12)
    t = np.linspace(-1, 1, n)[:, None]
    # radius shrinks toward the ends of the long axis
    rr = r * np.sqrt(np.clip(1 - (t[:, 0] * half / max(lens[k], 1e-6)) ** 2, 0.05, 1))
    return c + t * half * u, rr


def _ellipsoid_gap(ell, centres, radii, shrink=0.9):
    """Gap between spheres (centres, radii) and an ellipsoid (radial approximation), and the
    contact points midway between the surfaces."""
    _, _, c, ax = ell
    Minv = np.linalg.inv(ax * shrink)
    v = centres - c
    k = np.linalg.norm(v @ Minv.T, axis=1)           # 1 on the ellipsoid surface
    dist = np.linalg.norm(v, axis=1)
    d_surf = dist * (1 - 1 / np.maximum(k, 1e-6))    # radial distance to the surface
    gap = d_surf - radii
    u = v / np.maximum(dist, 1e-9)[:, None]
    surf = c + v / np.maximum(k, 1e-6)[:, None]
    return gap, 0.5 * (surf + centres - u * radii[:, None])


_ARM = {P_ID[n] for n in ("l_farm", "l_hand", "r_farm", "r_hand")}
_BODY = {P_ID[n] for n in ("chest", "waist", "pelvis", "l_thigh", "r_thigh", "l_shin", "r_shin")}


def _axis_dir(prim):
    if prim[0] == "cap":
        return _unit(prim[3] - prim[2])
    return _unit(prim[3][:, 1])       # torso ellipsoids: column 1 is the body's up


def _alongside(p, q, max_deg=35.0):
    """An arm hanging along the torso or thigh (parallel to it) touches it physically, but it is
    not a depicted self-contact (hands on hips, arms crossed are not parallel)."""
    a, b = p[1], q[1]
    if not ((a in _ARM and b in _BODY) or (b in _ARM and a in _BODY)):
        return False
    return abs(float(_axis_dir(p) @ _axis_dir(q))) > np.cos(np.radians(max_deg))


def self_contacts(prims, threshold=0.01, max_points=24, shrink=0.9):
    """3D contact points: surfaces of two far-apart parts closer than ``threshold`` metres.
    Returns (M, 3) points (midway between the two surfaces) and the part pairs."""
    samples = [(_axis_samples(p), p[1]) for p in prims]
    samples = [((c, r * shrink), pid) for (c, r), pid in samples]
    # bounding spheres: most part pairs are far apart and are skipped without sampling
    bc = np.array([c.mean(axis=0) for (c, r), _ in samples])
    br = np.array([np.max(np.linalg.norm(c - c.mean(axis=0), axis=1) + r) for (c, r), _ in samples])
    far = np.linalg.norm(bc[:, None] - bc[None], axis=2) > br[:, None] + br[None] + threshold
    pts, pairs = [], []
    for i in range(len(samples)):
        (ci, ri), pi = samples[i]
        for j in range(i + 1, len(samples)):
            (cj, rj), pj = samples[j]
            if not CONTACT_OK[pi, pj] or far[i, j]:
                continue
            if _alongside(prims[i], prims[j]):
                continue
            kinds = (prims[i][0], prims[j][0])
            if kinds == ("cap", "cap"):
                d = np.linalg.norm(ci[:, None] - cj[None], axis=2)
                gap = d - ri[:, None] - rj[None]
                close = np.argwhere(gap < threshold)
                if len(close) == 0:
                    continue
                for a, b in close[:: max(1, len(close) // 6)]:
                    u = _unit(cj[b] - ci[a])
                    pts.append(0.5 * ((ci[a] + u * ri[a]) + (cj[b] - u * rj[b])))
            elif "cap" in kinds:
                e, c = (prims[i], j) if kinds[0] == "ell" else (prims[j], i)
                cc, rc = samples[c][0]
                gap, surf = _ellipsoid_gap(e, cc, rc, shrink)
                close = np.flatnonzero(gap < threshold)
                if len(close) == 0:
                    continue
                for a in close[:: max(1, len(close) // 6)]:
                    pts.append(surf[a])
            else:
                continue
            pairs.append((PARTS[pi], PARTS[pj]))
    if not pts:
        return np.zeros((0, 3)), pairs
    pts = np.array(pts)[:max_points]
    return pts, pairs


# ----------------------------------------------------------------------------- non-humans
def build_creature(rng):
    """Primitives for a non-human figure (quadruped, insect, many-armed humanoid, snake/blob)
    reusing the same part ids so the same renderer draws it. Returns prims."""
    kind = rng.choice(["quadruped", "insect", "manyarms", "blob", "bird", "blobman"],
                      p=[0.35, 0.13, 0.17, 0.08, 0.09, 0.18])
    prims = []
    I3 = np.eye(3)
    face = None
    if kind == "blobman":
        # an object with a face and stick arms and legs but no head (a vegetable, a bag):
        # not a humanoid figure
        c = np.array([0, 0.9, 0.0])
        rad = np.array([rng.uniform(0.25, 0.45), rng.uniform(0.3, 0.55), rng.uniform(0.2, 0.35)])
        prims.append(("ell", P_ID["chest"], c, np.diag(rad)))
        face = (c + np.array([0, 0.1 * rad[1], rad[2]]), 0.5 * rad[0])
        thin = rng.uniform(0.008, 0.02)
        for sgn, part in ((1, "l_uarm"), (-1, "r_uarm")):
            a = c + np.array([sgn * rad[0] * 0.95, rng.uniform(-0.2, 0.3) * rad[1], 0])
            e = a + np.array([sgn * rng.uniform(0.15, 0.35), rng.uniform(-0.1, 0.35), 0])
            prims.append(("cap", P_ID[part], a, e, thin, thin))
            for k in range(3):   # three-pronged hand
                d = np.array([sgn * 0.06, 0.06 * (k - 1) + 0.03, 0])
                prims.append(("cap", P_ID[part.replace("uarm", "hand")], e, e + d, thin, thin))
        for sgn, part in ((1, "l_thigh"), (-1, "r_thigh")):
            a = c + np.array([sgn * rad[0] * 0.4, -rad[1] * 0.95, 0])
            f = a + np.array([sgn * rng.uniform(0.0, 0.15), -rng.uniform(0.25, 0.5), 0])
            prims.append(("cap", P_ID[part], a, f, thin, thin))
            prims.append(("cap", P_ID[part.replace("thigh", "foot")], f, f + np.array([sgn * 0.08, 0, 0.02]), thin, thin))
        if rng.random() < 0.5:
            prims.append(("cap", P_ID["hair"], c + np.array([0, rad[1] * 0.9, 0]),
                          c + np.array([0, rad[1] * 1.3, 0]), 0.08, 0.05))
        return prims, face
    if kind == "quadruped":
        # slim (dog, horse) or stout (pig, sheep, cow as children draw them: a big oval body
        # on four stubby legs, the head at the front at body height)
        stout = rng.random() < 0.5
        L = rng.uniform(0.5, 1.2) if not stout else rng.uniform(0.7, 1.3)
        h = rng.uniform(0.3, 0.8) if not stout else rng.uniform(0.12, 0.35)
        r = 0.2 if not stout else rng.uniform(0.25, 0.45)
        c = np.array([0, h + r, 0.0])
        prims.append(("ell", P_ID["chest"], c, np.diag([r, r, L / 2]) * rng.uniform(0.8, 1.3)))
        hc = c + (np.array([0, 0.15, L / 2 + 0.12]) if not stout else
                  np.array([0, rng.uniform(-0.05, 0.25), L / 2 + rng.uniform(0.0, 0.1)]))
        head_r = rng.uniform(0.12, 0.22) if not stout else rng.uniform(0.15, 0.28)
        prims.append(("ell", P_ID["head"], hc, I3 * head_r))
        if stout and rng.random() < 0.6:         # ears
            for sgn in (1, -1):
                prims.append(("ell", P_ID["hair"], hc + np.array([sgn * 0.6, 0.8, -0.2]) * head_r,
                              np.diag([0.35, 0.45, 0.2]) * head_r))
        leg_r = (0.07, 0.05) if not stout else (rng.uniform(0.06, 0.1),) * 2
        for k, (x, z) in enumerate([(0.12, L / 2.5), (-0.12, L / 2.5), (0.12, -L / 2.5), (-0.12, -L / 2.5)]):
            top = c + np.array([x * (r / 0.2) ** 0.5, -0.05 - (r - 0.2), z])
            knee = top + np.array([0, -h / 2, rng.normal(0, 0.08)])
            foot = top + np.array([0, -h - 0.1, rng.normal(0, 0.1)])
            part = ["l_thigh", "r_thigh", "l_uarm", "r_uarm"][k]
            prims.append(("cap", P_ID[part], top, knee, leg_r[0], leg_r[1]))
            prims.append(("cap", P_ID[part.replace("thigh", "shin").replace("uarm", "farm")], knee, foot, leg_r[1], 0.9 * leg_r[1]))
        prims.append(("cap", P_ID["extra"], c - np.array([0, -0.05, L / 2]),
                      c - np.array([0, rng.uniform(-0.3, 0.2), L / 2 + rng.uniform(0.1, 0.4)]), 0.03, 0.015))
    elif kind in ("insect", "manyarms"):
        c = np.array([0, 1.0, 0.0])
        prims.append(("ell", P_ID["chest"], c, np.diag([0.18, 0.3, 0.15]) * rng.uniform(0.8, 1.4)))
        prims.append(("ell", P_ID["head"], c + np.array([0, 0.45, 0]), I3 * rng.uniform(0.12, 0.2)))
        n_arms = 3 if kind == "manyarms" else rng.integers(3, 5)
        for k in range(n_arms):
            for sgn, part in ((1, "l_uarm"), (-1, "r_uarm")):
                y = c[1] + 0.2 - 0.22 * k
                a = np.array([0.15 * sgn, y, 0])
                b = a + np.array([0.3 * sgn, rng.normal(0, 0.2), rng.normal(0, 0.1)])
                e = b + np.array([0.2 * sgn, rng.normal(0, 0.25), rng.normal(0, 0.1)])
                prims.append(("cap", P_ID[part], a, b, 0.04, 0.035))
                prims.append(("cap", P_ID[part.replace("uarm", "farm")], b, e, 0.035, 0.03))
        if kind == "manyarms":
            for sgn, part in ((1, "l_thigh"), (-1, "r_thigh")):
                a = c + np.array([0.08 * sgn, -0.3, 0])
                prims.append(("cap", P_ID[part], a, a + np.array([0.05 * sgn, -0.45, 0]), 0.06, 0.05))
        for sgn in (1, -1):
            a = c + np.array([0.05 * sgn, 0.55, 0])
            prims.append(("cap", P_ID["hair"], a, a + np.array([0.12 * sgn, 0.25, 0]), 0.015, 0.03))
    elif kind == "bird":
        c = np.array([0, 0.6, 0.0])
        prims.append(("ell", P_ID["chest"], c, np.diag([0.18, 0.22, 0.3])))
        prims.append(("ell", P_ID["head"], c + np.array([0, 0.3, 0.2]), I3 * 0.12))
        prims.append(("cap", P_ID["extra"], c + np.array([0, 0.3, 0.3]), c + np.array([0, 0.28, 0.5]), 0.04, 0.01))
        for sgn, part in ((1, "l_uarm"), (-1, "r_uarm")):
            prims.append(("ell", P_ID[part], c + np.array([0.2 * sgn, 0.05, -0.05]),
                          np.diag([0.05, 0.12, 0.25]) @ np.eye(3)))
            prims.append(("cap", P_ID[part.replace("uarm", "thigh")], c + np.array([0.06 * sgn, -0.2, 0]),
                          c + np.array([0.06 * sgn, -0.55, 0.05]), 0.02, 0.015))
    else:   # blobs / snake
        p = np.array([0, 0.5, 0.0])
        for k in range(rng.integers(2, 7)):
            q = p + rng.normal(0, 0.25, size=3)
            prims.append(("cap", P_ID[PARTS[k % 17]], p, q, rng.uniform(0.05, 0.2), rng.uniform(0.05, 0.2)))
            p = q
    if rng.random() < 0.4 and kind != "blob":     # a face on the creature's head
        hd = [p for p in prims if p[1] == P_ID["head"]]
        if hd:
            face = (hd[0][2] + np.array([0, 0, np.linalg.norm(hd[0][3][:, 2])]), 0.6 * np.linalg.norm(hd[0][3][:, 0]))
    return prims, face
