"""The free body's own mesh as a drawn figure: posed by linear blend skinning from the
retargeted CMU poses (``models/work/cmu_smplx.npz``, made by ``models/prepare_mocap.py``) with a
random shape (the body's ``betas``: heavy, thin, tall, short), a drawn head scale, sometimes
hair or a skirt; the poses people draw most (hands on the hips, on the head or face, clasped,
arms crossed, a hand on a knee, hands on the thighs) are made by a small inverse-kinematics
solve on the arm joints.

It renders into the same depth / part-id maps as the primitive bodies
(``drawing.raster``), so every drawing style applies, plus a crease map (folds of the surface:
nose, chin, knees, the fingers' gaps) from the surface normals. Labels are measured on the
mesh itself: the 18 keypoints (the SMPL-X joints of ``KEYPOINT_TO_SMPLX``, the head's centre
for ``head``) and the self-contacts (surfaces closer than 2 cm, far apart along the body).

Units: metres, body frame (Y up, faces +Z, +X = the character's left), pelvis at the origin.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from scipy.spatial import cKDTree

from sketch2pose_addon.core import lbs
from sketch2pose_addon.core.body_model import load_body
from sketch2pose_addon.core.joint_names import (KEYPOINT_INDEX, KEYPOINT_SMPLX_INDICES,
                                                SMPLX_INDEX, SMPLX_JOINT_NAMES)
from sketch2pose_addon.core.prior import joint_limit_penalty
from . import body as B
from . import drawing as D
from .poses import DATA_DIR, HELDOUT_FRACTION, SPLIT_SEED

ROOT = Path(__file__).resolve().parents[2]
POSES_FILE = ROOT / "models" / "work" / "cmu_smplx.npz"
CONTACT_M = 0.02            # surfaces closer than this touch (the contact labels)

# SMPL-X joint -> drawn part (the part map the drawing styles use)
_PART_OF_JOINT = {
    "pelvis": "pelvis", "spine1": "waist", "spine2": "waist", "spine3": "chest",
    "neck": "neck", "head": "head", "jaw": "head", "left_eye_smplhf": "head",
    "right_eye_smplhf": "head", "left_collar": "chest", "right_collar": "chest",
}
for _s, _p in (("left", "l"), ("right", "r")):
    _PART_OF_JOINT.update({f"{_s}_shoulder": f"{_p}_uarm", f"{_s}_elbow": f"{_p}_farm",
                           f"{_s}_wrist": f"{_p}_hand", f"{_s}_hip": f"{_p}_thigh",
                           f"{_s}_knee": f"{_p}_shin", f"{_s}_ankle": f"{_p}_foot",
                           f"{_s}_foot": f"{_p}_foot"})
PART_OF_JOINT = np.array([B.P_ID[_PART_OF_JOINT.get(n, ("l_hand" if n.startswith("left_")
                                                        else "r_hand"))]
                          for n in SMPLX_JOINT_NAMES])

J = SMPLX_INDEX
ARM_JOINTS = {"l": [J["left_collar"], J["left_shoulder"], J["left_elbow"], J["left_wrist"]],
              "r": [J["right_collar"], J["right_shoulder"], J["right_elbow"], J["right_wrist"]]}


def generator_heldout_clips() -> set:
    """Clip names ("<source>:<clip>") the primitive generator holds out (``poses.load_poses``)."""
    held = set()
    for fi, (name, source) in enumerate((("cmu_poses.npz", "main"), ("cmu_poses_extra.npz", "extra"))):
        d = np.load(DATA_DIR / "mocap" / name)
        clips = np.unique(d["clip_index"])
        rng = np.random.default_rng(SPLIT_SEED + fi)
        n_held = max(1, int(round(HELDOUT_FRACTION * len(clips))))
        held |= {f"{source}:{d['clip_names'][c]}" for c in rng.choice(clips, size=n_held, replace=False)}
    return held


def load_smplx_poses(split: str, frames: bool = False):
    """(global_orient (N,3), body_pose (N,63), clip (N,)) of the retargeted poses; ``frames``:
    also each pose's frame in its clip (N,) (the file's ``frame_index``; -1 for the poses of
    the augmentation, which belong to no clip's frames: ``kind`` other than "cmu").

    "train": clips held out by neither the pose lifter / prior (``heldout`` in the file) nor
    the primitive generator; the lifter's held-out clips (never seen by the lifter or the
    prior, never drawn from the mesh for training) are split in two: "val" (every fourth, for
    choosing checkpoints) and "heldout" (the rest, for the reported numbers)."""
    d = np.load(POSES_FILE)
    clip = d["clip"]
    held = sorted(set(d["heldout_clips"].tolist()))
    val = held[::4]
    if split == "train":
        sel = ~d["heldout"] & ~np.isin(clip, sorted(generator_heldout_clips()))
    elif split == "heldout":
        sel = np.isin(clip, [c for c in held if c not in val])
    elif split == "val":
        sel = np.isin(clip, val)
    else:
        raise ValueError(f"split must be 'train', 'val' or 'heldout', not {split!r}")
    if frames:
        frame = np.where(d["kind"] == "cmu", d["frame_index"], -1)
        return d["global_orient"][sel], d["body_pose"][sel], clip[sel], frame[sel]
    return d["global_orient"][sel], d["body_pose"][sel], clip[sel]


class MeshFigure:
    """One posed body: contact-mesh vertices (V,3), joints (55,3), the 18 keypoint labels,
    head (centre, frame, radius) as the primitive bodies give it, and self-contacts."""

    def __init__(self, verts, joints, labels3d, head, contacts3d, hand_gap, params):
        self.verts, self.joints, self.labels3d = verts, joints, labels3d
        self.head, self.contacts3d, self.hand_gap, self.params = head, contacts3d, hand_gap, params


class MeshBody:
    def __init__(self, split: str = "train", poses=None):
        """``poses``: (global_orient (N,3), body_pose (N,63), clip (N,)) instead of the split's."""
        self.body = load_body()
        self.go, self.bp, self.clip = poses if poses is not None else load_smplx_poses(split)
        b = self.body
        self.faces = b.contact_faces.numpy().astype(np.int64)
        W = b.contact_weights.numpy()
        self.vpart = PART_OF_JOINT[W.argmax(1)]
        # a face takes the part of its first vertex that belongs to the majority
        fp = self.vpart[self.faces]
        self.fpart = np.where(fp[:, 1] == fp[:, 2], fp[:, 1], fp[:, 0])
        self.far = b.contact_geodesic_far.numpy()
        self.mask = b.contact_mask.numpy()
        self.w_head = W[:, [J["head"], J["jaw"], J["left_eye_smplhf"], J["right_eye_smplhf"]]].sum(1)
        # contact candidates: hands, the distal half of the forearms, shins and feet
        # float64 throughout: numpy 1 and 2 (NEP 50) then compute the same numbers
        rest = b.contact_template.numpy().astype(np.float64)
        jr = b.joints_rest.numpy().astype(np.float64)
        self.rest = rest
        cand = np.isin(self.vpart, [B.P_ID[p] for p in ("l_hand", "r_hand", "l_shin", "r_shin",
                                                        "l_foot", "r_foot")])
        for s in ("left", "right"):
            el, wr = jr[J[f"{s}_elbow"]], jr[J[f"{s}_wrist"]]
            t = (rest - el) @ (wr - el) / (np.linalg.norm(wr - el) ** 2)
            cand |= (self.vpart == B.P_ID[("l" if s == "left" else "r") + "_farm"]) & (t > 0.5)
        self.cand = cand & self.mask
        head_v = self.vpart == B.P_ID["head"]
        lo, hi = rest[head_v].min(0), rest[head_v].max(0)
        self.head_offset = 0.5 * (lo + hi) - jr[J["head"]]      # rest frame, about the head joint
        self.head_r = float(0.5 * (hi[1] - lo[1]) * 0.95)
        self.hand_v = {s: np.nonzero(self.vpart == B.P_ID[s + "_hand"])[0] for s in ("l", "r")}
        self.arm_v = {s: np.isin(self.vpart, [B.P_ID[s + p] for p in ("_uarm", "_farm", "_hand")])
                      for s in ("l", "r")}

    # ------------------------------------------------------------------ posing
    def _forward(self, go, bp, betas, head_s):
        b = self.body
        _, A, joints = b._pose(go, bp, None, None, None, None, None, betas, None)
        v = b.contact_template.unsqueeze(0) + torch.einsum("vck,bk->bvc", b.contact_shapedirs, betas)
        if head_s != 1.0:   # a drawn (bigger) head: scaled about the head's centre before skinning
            jr = b.shaped(betas, 1)[1][0, J["head"]]
            c = jr + torch.as_tensor(self.head_offset, dtype=v.dtype)
            w = torch.as_tensor(self.w_head, dtype=v.dtype)[None, :, None]
            v = v + (head_s - 1.0) * w * (v - c)
        verts = lbs.skin_points(v, A, weights=b.contact_weights)
        return verts[0], joints[0], A[0]

    CONTACT_KINDS = ("hips", "head", "face", "clasp", "cross", "knee", "thighs")

    def _solve_contact(self, go, bp, betas, rng, kind=None):
        """Bring one or both hands onto the body (the poses people draw most)."""
        if kind is None:
            kind = rng.choice(self.CONTACT_KINDS, p=[0.24, 0.16, 0.12, 0.14, 0.12, 0.1, 0.12])
        side = rng.choice(["l", "r"])
        both = kind in ("clasp", "cross", "thighs") or (kind in ("hips", "head") and rng.random() < 0.5)
        sides = ["l", "r"] if both else [side]
        go_t = torch.as_tensor(go)[None]
        bp0 = torch.as_tensor(bp)[None]
        with torch.no_grad():
            verts, _, _ = self._forward(go_t, bp0, betas, 1.0)
        verts = verts.numpy()
        targets = {}
        for s in sides:
            o = "r" if s == "l" else "l"
            if kind == "hips":
                part, pick = "pelvis", lambda v, s=s: v[:, 0] * (1 if s == "l" else -1)
            elif kind == "head":
                part, pick = "head", lambda v: v[:, 1]
            elif kind == "face":
                part, pick = "head", lambda v: v[:, 2]
            elif kind == "cross":
                part, pick = o + "_uarm", lambda v: -np.abs(v[:, 1] - np.median(v[:, 1]))
            elif kind == "knee":
                part, pick = rng.choice([s, o]) + "_shin", lambda v: v[:, 1]
            elif kind == "thighs":
                part, pick = s + "_thigh", lambda v: v[:, 2]
            else:
                part, pick = None, None
            if part is not None:
                idx = np.nonzero((self.vpart == B.P_ID[part]) & self.mask)[0]
                # a point among the best 10 % of the region's surface in the wanted direction
                sc = pick(verts[idx] - verts[idx].mean(0))
                top = idx[np.argsort(sc)[-max(3, len(idx) // 10):]]
                targets[s] = top[rng.integers(len(top))]
        var = torch.zeros(1, 21, 3, requires_grad=True)
        free = torch.zeros(21, 3)
        for s in sides:
            for j in ARM_JOINTS[s]:
                free[j - 1] = 1.0
        opt = torch.optim.Adam([var], lr=0.06)
        # only the hands are skinned in the loop: the targets are held where they start
        tv = [int(targets[s]) for s in sides if s in targets]
        hv = np.concatenate([self.hand_v[s] for s in sides] + [np.array(tv, np.int64)])
        b = self.body
        v_rest = (b.contact_template[hv].unsqueeze(0)
                  + torch.einsum("vck,bk->bvc", b.contact_shapedirs[hv], betas))
        w_rest = b.contact_weights[hv]
        n_l = len(self.hand_v[sides[0]])
        n_h = len(hv) - len(tv)
        for _ in range(45):
            bpv = bp0 + (var * free).reshape(1, 63)
            _, A, _ = b._pose(go_t, bpv, None, None, None, None, None, betas, None)
            v = lbs.skin_points(v_rest, A, weights=w_rest)[0]
            loss = 0.0
            palm = {sides[0]: v[:n_l].mean(0)}
            if len(sides) == 2:
                palm[sides[1]] = v[n_l:n_h].mean(0)
            for k, s in enumerate(s for s in sides if s in targets):
                # the target moves with its own limb (arms crossed): followed, not pulled
                loss = loss + ((palm[s] - v[n_h + k].detach()) ** 2).sum()
            if kind == "clasp":
                loss = loss + ((palm["l"] - palm["r"]) ** 2).sum()
            loss = loss + 0.02 * joint_limit_penalty(bpv).sum() + 1e-4 * (var ** 2).sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
        return (bp0 + (var * free).reshape(1, 63)).detach()[0].numpy().astype(np.float32), str(kind)

    def random_build(self, rng, cartoon: bool = False) -> dict:
        """A random shape: ``betas`` (10,) and the drawn head's scale ``head_s``."""
        betas = np.zeros(10, np.float32)
        betas[:] = rng.normal(0, 1.0, 10) * rng.uniform(0.5, 1.8)
        return {"betas": betas, "head_s": float(rng.uniform(1.0, 1.25) if not cartoon
                                                else rng.uniform(1.2, 1.7))}

    def sample_figure(self, rng, cartoon: bool = False, contact_p: float = 0.3, index=None,
                      contact_kind=None, build=None):
        """One posed figure: pose ``index`` (default: a random one), its shape ``build``
        (``random_build``'s; default: a fresh random one, so the figures of a sequence keep
        one character by passing the same)."""
        i = int(rng.integers(len(self.go))) if index is None else int(index)
        go, bp = self.go[i].astype(np.float32), self.bp[i].astype(np.float32).copy()
        betas = np.zeros(10, np.float32)
        if build is None:
            betas[:] = rng.normal(0, 1.0, 10) * rng.uniform(0.5, 1.8)
        else:
            betas[:] = build["betas"]
        betas = torch.as_tensor(betas)[None]
        pose_kind = "mocap"
        if contact_kind is not None or rng.random() < contact_p:
            bp, pose_kind = self._solve_contact(go, bp, betas, rng, contact_kind)
        if build is None:
            head_s = float(rng.uniform(1.0, 1.25) if not cartoon else rng.uniform(1.2, 1.7))
        else:
            head_s = float(build["head_s"])
        with torch.no_grad():
            v, jts, A = self._forward(torch.as_tensor(go)[None], torch.as_tensor(bp)[None], betas, head_s)
        v, jts, A = v.numpy().astype(np.float64), jts.numpy().astype(np.float64), A.numpy()
        # pelvis at the origin
        off = jts[0].copy()
        v -= off
        jts -= off
        labels = jts[list(KEYPOINT_SMPLX_INDICES)].copy()
        Rh = A[J["head"], :3, :3]
        hc = jts[J["head"]] + Rh @ self.head_offset * head_s
        labels[KEYPOINT_INDEX["head"]] = hc
        head = (hc, Rh.copy(), self.head_r * head_s)     # frame columns: left, up, forward
        contacts3d, hand_gap = self.contacts(v)
        return MeshFigure(v, jts, labels, head, contacts3d, hand_gap,
                          dict(global_orient=go, body_pose=bp, betas=betas[0].numpy(),
                               head_scale=head_s, pose_kind=pose_kind, clip=str(self.clip[i])))

    # ------------------------------------------------------------------ labels
    def contacts(self, v, max_points: int = 24):
        """Contact points (surfaces within CONTACT_M, geodesically far, outside the touching
        part's own limb) and each hand's gap to the rest of the body (m)."""
        tree = cKDTree(v[self.mask])
        midx = np.nonzero(self.mask)[0]
        cidx = np.nonzero(self.cand)[0]
        near = tree.query_ball_point(v[cidx], CONTACT_M)
        pts = []
        for a, lst in zip(cidx, near):
            if not lst:
                continue
            bb = midx[np.asarray(lst)]
            ok = self.far[a, bb] & B.CONTACT_OK[self.vpart[a], self.vpart[bb]]
            if ok.any():
                k = bb[ok][np.argmin(np.linalg.norm(v[bb[ok]] - v[a], axis=1))]
                pts.append(0.5 * (v[a] + v[k]))
        pts = np.array(pts).reshape(-1, 3)
        if len(pts) > max_points:      # spread over the contact area: farthest-point sampling
            sel = [0]
            d = np.linalg.norm(pts - pts[0], axis=1)
            for _ in range(max_points - 1):
                sel.append(int(d.argmax()))
                d = np.minimum(d, np.linalg.norm(pts - pts[sel[-1]], axis=1))
            pts = pts[sel]
        gaps = []
        for s in ("l", "r"):
            other = self.mask & ~self.arm_v[s]
            oi = np.nonzero(other)[0]
            hv = self.hand_v[s]
            dd, kk = cKDTree(v[oi]).query(v[hv])
            far = self.far[hv, oi[kk]]
            gaps.append(float(dd[far].min()) if far.any() else float(dd.min()))
        return pts, np.array(gaps, np.float32)

    # ------------------------------------------------------------------ rendering
    def render(self, fig: MeshFigure, proj, H: int, W: int, crease_deg: float = 55.0):
        """depth (H,W) float32 (-inf empty), part id (H,W) int16 (-1), crease mask (H,W) bool,
        for vertices in the projector's canvas (x right, y down, z toward the viewer)."""
        P = proj.pts(fig.verts)
        tri = P[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        # the canvas frame flips y: a face toward the viewer has its normal's z < 0 here
        front = n[:, 2] < 0
        order = np.nonzero(front)[0]
        order = order[np.argsort(tri[order, :, 2].mean(1))]
        fid = np.full((H, W), -1, np.int32)
        pts = np.round(tri[:, :, :2] * 4).astype(np.int32)
        for f in order:
            cv2.fillConvexPoly(fid, pts[f], int(f), lineType=cv2.LINE_8, shift=2)
        inside = fid >= 0
        zf = tri[:, :, 2].mean(1).astype(np.float32)
        depth = np.where(inside, zf[np.maximum(fid, 0)], -np.inf).astype(np.float32)
        label = np.where(inside, self.fpart[np.maximum(fid, 0)], -1).astype(np.int16)
        nn = -n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-12)
        N = nn[np.maximum(fid, 0)]
        crease = np.zeros((H, W), bool)
        c = np.cos(np.radians(crease_deg))
        for dy, dx in ((0, 1), (1, 0)):
            a = N[: H - dy, : W - dx]
            bb = N[dy:, dx:]
            both = inside[: H - dy, : W - dx] & inside[dy:, dx:]
            sharp = both & ((a * bb).sum(-1) < c)
            crease[: H - dy, : W - dx] |= sharp
        return depth, label, crease


def add_prims(depth, label, prims2d):
    """Hair or a skirt (primitives in canvas space) merged over the mesh's maps."""
    if not prims2d:
        return depth, label
    d2, l2 = D.raster(prims2d, *depth.shape)
    win = d2 > depth
    return np.where(win, d2, depth), np.where(win, l2, label).astype(np.int16)


def extra_prims(fig: MeshFigure, rng, cartoon: bool):
    """Hair on the head, sometimes a skirt from the waist (body frame primitives)."""
    out = []
    hc, HF, hr = fig.head
    r = rng.random()
    if r < 0.45:
        up, fwd, lat = HF[:, 1], HF[:, 2], HF[:, 0]
        c = hc + hr * (0.12 * up - 0.18 * fwd)
        ax = np.stack([lat * hr * rng.uniform(0.95, 1.15), up * hr * rng.uniform(0.95, 1.1),
                       fwd * hr * rng.uniform(0.9, 1.05)], 1)
        out.append(("ell", B.P_ID["hair"], c, ax))
        if rng.random() < 0.3:   # long hair down the back
            a = hc - hr * 0.4 * fwd
            out.append(("cap", B.P_ID["hair"], a, a - up * hr * rng.uniform(1.5, 3.0) - fwd * hr * 0.2,
                        hr * 0.8, hr * 0.9))
    if rng.random() < (0.2 if cartoon else 0.1):
        j = fig.joints
        waist = j[J["spine1"]]
        knees = 0.5 * (j[J["left_knee"]] + j[J["right_knee"]])
        hips = np.linalg.norm(j[J["left_hip"]] - j[J["right_hip"]])
        length = rng.uniform(0.4, 1.1)
        out.append(("cap", B.P_ID["dress"], waist, waist + length * (knees - waist) * 1.1,
                    hips * 0.6, hips * rng.uniform(0.8, 1.25)))
    return out
