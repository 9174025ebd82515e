"""Synthetic labelled drawings for the sketch networks.

    .venv/bin/python -m models.synth.generate --out models/work/shards --split train --seed 1
    .venv/bin/python -m models.synth.generate --preview /tmp/synth_preview.png --n 24
    .venv/bin/python -m models.synth.generate --bench 200

Each sample: the network-input crop (NET_H x NET_W uint8 ink map, made by the same framing
and normalisation the product runs on a user's image), the 18 keypoints in crop pixels with a
flag (0 = not drawn / out of frame, 1 = occluded, 2 = visible), the self-contact points in crop
pixels, and whether it is one humanoid figure (negatives: animals, insects, many-armed
creatures, blobs, text, empty paper).
Shards (``--out``) are written atomically as ``shard_<seed>_<n>.npz`` of ``--shard-size``
samples, forever or until ``--max-shards``.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")   # tiny matrices: BLAS threads only contend for the cores

import cv2
import numpy as np


from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES, SKETCH_BONE_INDICES
from sketch2pose_addon.core.keypoints import (NET_H, NET_W, find_figure_box,
                                              letterbox_transform, to_network_input)
from models.synth import body as B
from models.synth import drawing as D
from models.synth.poses import augment, clip_weights, load_poses, rodrigues

MAX_CONTACTS = 24
KP = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
LIMB_DROP = {  # parts removed from the drawing -> joints then not drawn
    "l_arm": (("l_farm", "l_hand"), ("left_wrist",)),
    "r_arm": (("r_farm", "r_hand"), ("right_wrist",)),
    "l_arm_all": (("l_uarm", "l_farm", "l_hand"), ("left_elbow", "left_wrist")),
    "r_arm_all": (("r_uarm", "r_farm", "r_hand"), ("right_elbow", "right_wrist")),
    "l_foot": (("l_foot",), ("left_toe",)),
    "r_foot": (("r_foot",), ("right_toe",)),
    "feet": (("l_foot", "r_foot"), ("left_toe", "right_toe")),
    "l_leg": (("l_shin", "l_foot"), ("left_ankle", "left_toe")),
    "r_leg": (("r_shin", "r_foot"), ("right_ankle", "right_toe")),
}
# "shaded" (value sketches) and "hatched" (pen hatching) are off in the default mix, so older
# shards stay reproducible; "shaded" is trained on with --styles shaded=p, "hatched" never: it is
# the held-out style of the evaluation (models/README.md)
STYLES = ("contour", "filled", "fill_only", "stick", "mannequin", "sketchy", "shaded", "hatched")
STYLE_P = (0.38, 0.18, 0.07, 0.12, 0.10, 0.15, 0.0, 0.0)


# view mix (front +-50 deg, side 50-130 deg either way, back 130-230 deg); "uniform": every
# azimuth equally (the held-out per-view evaluation)
VIEW_MIXES = {"default": (0.40, 0.28, 0.32), "v1": (0.50, 0.32, 0.18), "uniform": None}


def style_mix(spec: str = "default"):
    """Shares of ``STYLES`` from "default" (``STYLE_P``), one style's name (that style alone:
    a held-out style set) or "name=p,..." (those shares; the other styles keep their default
    proportions in what is left)."""
    if spec in ("", "default"):
        return STYLE_P
    if "=" not in spec:
        if spec not in STYLES:
            raise ValueError(f"unknown style {spec!r}; styles: {', '.join(STYLES)}")
        return tuple(float(s == spec) for s in STYLES)
    set_p = {}
    for part in spec.split(","):
        name, val = part.split("=")
        if name not in STYLES:
            raise ValueError(f"unknown style {name!r}; styles: {', '.join(STYLES)}")
        set_p[name] = float(val)
    rest = 1.0 - sum(set_p.values())
    free = sum(p for s, p in zip(STYLES, STYLE_P) if s not in set_p)
    if rest < 0 or (rest > 0 and free <= 0):
        raise ValueError(f"style shares {spec!r} do not add up to 1")
    return tuple(set_p[s] if s in set_p else (p * rest / free if free else 0.0)
                 for s, p in zip(STYLES, STYLE_P))


def view_rotation(rng, mix="default"):
    """Front / three-quarter / side / back views, some from above or below."""
    p = VIEW_MIXES[mix]
    if p is None:
        yaw = rng.uniform(-180, 180)
    else:
        r = rng.random()
        if r < p[0]:
            yaw = rng.uniform(-50, 50)
        elif r < p[0] + p[1]:
            yaw = rng.choice([-1, 1]) * rng.uniform(50, 130)
        else:
            yaw = rng.uniform(130, 230)
    pitch = rng.normal(0, 8) if rng.random() < 0.85 else rng.uniform(-50, 50)
    roll = rng.normal(0, 6)
    return (rodrigues([0, 0, 1], np.radians(roll)) @ rodrigues([1, 0, 0], np.radians(pitch))
            @ rodrigues([0, 1, 0], np.radians(yaw)))


def torso_facing(labels3d, R) -> float:
    """Component toward the viewer of the torso's forward direction (+1: the chest faces the
    viewer, -1: the back does). Forward = (character's left) x up, from the labelled joints."""
    L = np.asarray(labels3d, np.float64)
    lat = (L[KP["left_hip"]] - L[KP["right_hip"]]) + (L[KP["left_shoulder"]] - L[KP["right_shoulder"]])
    up = L[KP["neck"]] - L[KP["pelvis"]]
    f = np.cross(lat, up)
    f /= np.linalg.norm(f) + 1e-9
    return float((R @ f)[2])


class Projector:
    """Body frame (metres) -> canvas (x right, y down, z toward the viewer, pixels)."""

    def __init__(self, R, s, t):
        self.R, self.s, self.t = R, s, np.asarray(t, np.float64)
        self.F = np.diag([s, -s, s]) @ R

    def pts(self, X):
        return np.asarray(X) @ self.F.T + self.t

    def prims(self, prims):
        out = []
        for p in prims:
            if p[0] == "cap":
                out.append(("cap", p[1], self.pts(p[2]), self.pts(p[3]), p[4] * self.s, p[5] * self.s))
            else:
                out.append(("ell", p[1], self.pts(p[2]), self.F @ p[3]))
        return out


def _prim_points(prims):
    pts = []
    for p in prims:
        if p[0] == "cap":
            r = max(p[4], p[5])
            dirs = np.vstack([np.eye(3), -np.eye(3)])
            pts += list(p[2] + dirs * r) + list(p[3] + dirs * r)
        else:
            for k in range(3):
                pts += [p[2] + p[3][:, k], p[2] - p[3][:, k]]
    return np.array(pts)


PALETTE = [(60, 60, 200), (50, 150, 230), (200, 120, 40), (80, 170, 80), (170, 80, 160),
           (40, 40, 40), (220, 220, 220), (30, 90, 160), (150, 150, 150), (80, 200, 230),
           (200, 60, 60), (120, 200, 255), (100, 60, 20)]
SKIN = [(180, 200, 240), (150, 180, 225), (100, 140, 190), (80, 110, 150), (200, 220, 250)]


class Generator:
    def __init__(self, split: str = "train", seed: int = 0, neg_p: float = 0.12, views: str = "default",
                 mesh_p: float = 0.0, style_p=STYLE_P):
        """``mesh_p``: fraction of the figures drawn from the free body's mesh
        (``models/synth/mesh.py``) instead of the primitive body; ``style_p``: the share of
        each of ``STYLES`` (``style_mix``)."""
        self.style_p = np.asarray(style_p, np.float64) / np.sum(style_p)
        # "val": held-out primitive poses, mesh poses from the validation share of the
        # lifter's held-out clips (models/synth/mesh.py)
        self.poses, keys = load_poses("heldout" if split == "val" else split)
        self.mesh_p = mesh_p
        self.mesh = None
        if mesh_p > 0:
            from models.synth.mesh import MeshBody
            self.mesh = MeshBody(split)
        self.w = clip_weights(keys)
        self.cdf = np.cumsum(self.w)
        self.rng = np.random.default_rng(seed)
        self.neg_p = neg_p
        self.views = views
        self.keep_canvas = False
        self.contact_kind = None    # mesh figures: always this pose (MeshBody.CONTACT_KINDS)

    # ------------------------------------------------------------------ one sample
    def sample(self):
        rng = self.rng
        for _ in range(5):
            try:
                return self._sample(rng)
            except (ValueError, cv2.error, np.linalg.LinAlgError, IndexError, ZeroDivisionError):
                continue
        return self._sample(rng)

    def _sample(self, rng):
        negative = rng.random() < self.neg_p
        style = STYLES[rng.choice(len(STYLES), p=self.style_p)]
        drawn = np.ones(18, bool)
        labels3d = None
        head = None
        fig = None
        mesh_pts = None
        cartoon = False
        if negative:
            kind = rng.choice(["creature"] * 5 + ["text", "empty", "scribble"])
            cface = None
            prims, cface = B.build_creature(rng) if kind == "creature" else ([], None)
            if style == "stick":
                style = "contour"
        elif self.mesh is not None and rng.random() < self.mesh_p:
            from models.synth.mesh import extra_prims
            kind = "human"
            cartoon = rng.random() < 0.2
            fig = self.mesh.sample_figure(rng, cartoon=cartoon, contact_kind=self.contact_kind)
            labels3d, head, contacts3d = fig.labels3d, fig.head, fig.contacts3d
            prims = extra_prims(fig, rng, cartoon)
            mesh_pts = fig.verts[::4]
        else:
            kind = "human"
            i = min(int(np.searchsorted(self.cdf, rng.random())), len(self.poses) - 1)
            P, tags = augment(self.poses[i], rng)
            cartoon = rng.random() < 0.45
            Q, prop = B.scale_skeleton(P.astype(np.float64), rng, cartoon)
            cfg = {}
            cfg["hair"] = rng.choice([None, "short", "long", "bun"], p=[0.35, 0.35, 0.2, 0.1])
            if rng.random() < (0.2 if cartoon else 0.1):
                cfg["dress"] = rng.uniform(0.35, 1.05)
            if rng.random() < (0.18 if cartoon else 0.03):
                cfg["blob"] = True
            if cartoon and rng.random() < 0.07:
                cfg["costume"] = True
            if cartoon:
                cfg["hand_s"] = rng.uniform(0.7, 2.0)
                cfg["foot_s"] = rng.uniform(0.7, 2.0)
            prims, labels3d, head = B.build_body(Q, prop, rng, cfg)
            # contacts are measured on a body of ordinary thickness (same bones): fat cartoon
            # limbs overlapping the torso are not what people mark as a self-contact
            nominal, _, _ = B.build_body(Q, dict(prop, limb_r=1.0, torso_w=1.0), rng, {})
            if rng.random() < 0.07:
                key = list(LIMB_DROP)[rng.integers(len(LIMB_DROP))]
                parts, joints = LIMB_DROP[key]
                ids = {B.P_ID[p] for p in parts}
                prims = [p for p in prims if p[1] not in ids]
                nominal = [p for p in nominal if p[1] not in ids]
                for j in joints:
                    drawn[KP[j]] = False
            contacts3d, _ = B.self_contacts(nominal)

        # ---------------------------------------------------------- view and canvas
        R = view_rotation(rng, self.views)
        pts3 = _prim_points(prims) if prims else np.array([[-0.3, 0, 0], [0.3, 1.7, 0]])
        if mesh_pts is not None:
            pts3 = np.vstack([mesh_pts, pts3]) if prims else mesh_pts
        if labels3d is not None:
            pts3 = np.vstack([pts3, labels3d])
        v = pts3 @ (np.diag([1, -1, 1]) @ R).T
        lo, hi = v[:, :2].min(0), v[:, :2].max(0)
        ext = max(hi[0] - lo[0], hi[1] - lo[1], 1e-3)
        fig_px = rng.uniform(150, 330)
        s = fig_px / ext
        marg = rng.uniform(0.04, 0.45, size=4) * fig_px
        Wc = int(np.clip((hi[0] - lo[0]) * s + marg[0] + marg[1], 64, 520))
        Hc = int(np.clip((hi[1] - lo[1]) * s + marg[2] + marg[3], 64, 520))
        t = np.array([marg[0] - lo[0] * s, marg[2] - lo[1] * s, 0.0])
        proj = Projector(R, s, t)
        p2 = proj.prims(prims)
        scale = fig_px / 256.0

        crease = None
        if fig is not None:
            from models.synth.mesh import add_prims
            depth, label, crease = self.mesh.render(fig, proj, Hc, Wc, crease_deg=rng.uniform(45, 70))
            depth, label = add_prims(depth, label, p2)
        else:
            depth, label = D.raster(p2, Hc, Wc)
        paper = D.make_paper(Hc, Wc, rng)
        layer = np.zeros((Hc, Wc), np.uint8)       # ink alpha
        img = paper.copy()
        ink = np.array(D.INK_COLOURS[rng.integers(len(D.INK_COLOURS))], np.float32)
        if rng.random() < 0.15:
            ink = rng.uniform(0, 200, size=3).astype(np.float32)
        st = D.stroke_style(rng, scale)
        kp2 = proj.pts(labels3d)[:, :2] if labels3d is not None else np.zeros((0, 2))
        con2 = proj.pts(contacts3d)[:, :2] if (labels3d is not None and len(contacts3d)) else np.zeros((0, 2))

        if kind in ("text", "empty", "scribble"):
            if kind == "text":
                self._text(img, rng, n=rng.integers(1, 6))
            elif kind == "scribble":
                D.scribble(layer, np.ones((Hc, Wc), bool), rng, rng.integers(1, 12), st["value"],
                           st["width"])
        elif style == "stick":
            self._stick(layer, kp2, head, proj, rng, st, drawn)
        else:
            seams = style == "mannequin"
            E = D.edge_map(depth, label, 0.08 * s, seams)
            if crease is not None and rng.random() < 0.75:
                # folds of the surface (nose, chin, knees, between the fingers), not on hair/skirt
                E |= crease & (label >= 0) & (label < B.P_ID["hair"])
            if style in ("filled", "fill_only"):
                img = self._fill(img, label, rng, soft=(style == "fill_only"))
            if style == "shaded":
                tone = np.array(D.INK_COLOURS[rng.integers(len(D.INK_COLOURS))], np.float32)
                if rng.random() < 0.5:
                    tone = np.full(3, rng.uniform(10, 90), np.float32)
                a = D.shade(depth, label, rng)[:, :, None]
                img = img * (1 - a) + tone * a
                st["value"] *= rng.uniform(0.25, 0.9)       # light construction outlines
            if style == "hatched":      # a pen drawing shaded by hatching and cross-hatching
                D.hatch_shading(layer, depth, label, rng, scale, st["value"] * rng.uniform(0.5, 0.9),
                                max(1, st["width"] * rng.uniform(0.4, 0.8)))
            if style == "sketchy":
                st["double"] = max(st["double"], 0.5)
                st["overshoot"] = max(st["overshoot"], 4 * scale)
                st["stroke_len"] = (10 * scale, 50 * scale)
                st["wobble"] = max(st["wobble"], 0.8 * scale)
                st["break_p"] = max(st["break_p"], 0.2)
            if style not in ("fill_only", "shaded") or rng.random() < (0.3 if style == "fill_only" else 0.6):
                if style == "fill_only":
                    st["value"] *= 0.5
                runs = D.contour_runs(label, E)
                D.draw_strokes(layer, runs, rng, st)
            if style in ("sketchy", "mannequin") or rng.random() < 0.12:
                self._construction(layer, kp2, head, proj, rng, st, style == "mannequin")
            if rng.random() < (0.4 if style == "sketchy" else 0.12):
                for pid in rng.choice(B.N_PARTS, size=rng.integers(1, 5)):
                    m = label == pid
                    if m.any():
                        D.hatch(layer, m, rng, rng.uniform(3, 7) * scale, rng.uniform(0, np.pi),
                                st["value"] * 0.6, max(1, st["width"] * 0.5))
            hair = label == B.P_ID["hair"]
            if hair.any() and rng.random() < 0.5:
                D.scribble(layer, hair, rng, int(rng.integers(3, 15)), st["value"], max(1, st["width"] * 0.7))
            if head is not None and rng.random() < 0.85:
                self._face(layer, img, label, head, proj, rng, st, style)
            if kind == "human" and style not in ("fill_only", "shaded") and rng.random() < 0.45:
                self._torso_marks(layer, label, kp2, torso_facing(labels3d, R), rng, st)
            if negative and kind == "creature" and cface is not None and rng.random() < 0.8:
                fc = proj.pts(cface[0])
                fr = cface[1] * proj.s
                for sgn in (-1, 1):
                    e = fc[:2] + np.array([sgn * 0.35 * fr, -0.2 * fr])
                    cv2.circle(layer, (int(e[0] * 16), int(e[1] * 16)), int(max(1.0, 0.12 * fr) * 16),
                               int(st["value"]), -1, cv2.LINE_AA, shift=4)
                D.ellipse(layer, fc[:2] + np.array([0, 0.3 * fr]), (0.35 * fr, 0.15 * fr), 0, st["value"],
                          max(1, st["width"] * 0.8), rng, arc=(0, 180))

        a = (layer.astype(np.float32) / 255.0)[:, :, None]
        img = img * (1 - a) + ink * a
        if rng.random() < 0.12 and kind != "empty":
            self._text(img, rng, n=rng.integers(1, 3), margin_only=True, fig_box=self._box(kp2, label))
        warp_list = [kp2, con2]
        img = D.light_and_camera(img, rng, warp_list)
        img_u8 = D.jpeg(np.clip(img, 0, 255).astype(np.uint8), rng)

        # ---------------------------------------------------------- framing (as at run time)
        if kind == "human" and rng.random() < 0.3:
            ys, xs = np.nonzero(label >= 0) if style != "stick" else (kp2[:, 1], kp2[:, 0])
            if len(xs) == 0:
                raise ValueError("empty")
            box = np.array([min(xs.min(), kp2[:, 0].min()), min(ys.min(), kp2[:, 1].min()),
                            max(xs.max(), kp2[:, 0].max()), max(ys.max(), kp2[:, 1].max())], np.float64)
            m = rng.uniform(0.02, 0.15) * max(box[2] - box[0], box[3] - box[1])
            box = box + np.array([-m, -m, m, m]) + rng.normal(0, 0.03, 4) * (box[3] - box[1])
        else:
            box, _ = find_figure_box(img_u8, margin=rng.uniform(0.03, 0.14))
            box = np.array(box)
        if rng.random() < 0.07:  # cropped drawing: part of the figure outside the frame
            bw, bh = box[2] - box[0], box[3] - box[1]
            side = rng.integers(4)
            cut = rng.uniform(0.1, 0.35)
            if side == 0:
                box[3] -= cut * bh
            elif side == 1:
                box[1] += cut * bh
            elif side == 2:
                box[0] += cut * bw
            else:
                box[2] -= cut * bw
        M = letterbox_transform(tuple(box))
        x = to_network_input(img_u8, M)
        crop = np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)

        kps = np.zeros((18, 3), np.float32)
        if kind == "human":
            kc = kp2 @ M[:, :2].T + M[:, 2]
            vis = self._visibility(proj.pts(labels3d), depth, label, s)
            inside = (kc[:, 0] >= 0) & (kc[:, 0] < NET_W) & (kc[:, 1] >= 0) & (kc[:, 1] < NET_H)
            # outside the box the network sees paper: not drawn there
            kps[:, :2] = kc
            kps[:, 2] = np.where(drawn & inside, np.where(vis, 2, 1), 0)
        cons = np.zeros((MAX_CONTACTS, 2), np.float32)
        nc = 0
        if len(con2):
            cc = con2 @ M[:, :2].T + M[:, 2]
            ok = (cc[:, 0] >= 0) & (cc[:, 0] < NET_W) & (cc[:, 1] >= 0) & (cc[:, 1] < NET_H)
            # only contacts the drawing shows: a hand on the hip behind the torso is not
            # perceivable (same depth test as the joints' visibility flag)
            ok &= self._visibility(proj.pts(contacts3d), depth, label, s)
            cc = cc[ok][:MAX_CONTACTS]
            nc = len(cc)
            cons[:nc] = cc
        facing_z = np.float32(torso_facing(labels3d, R)) if kind == "human" else np.float32(0.0)
        out = dict(image=crop, kps=kps, contacts=cons, ncontacts=nc,
                   is_figure=int(kind == "human"), style=STYLES.index(style), facing_z=facing_z,
                   mesh=np.uint8(fig is not None))
        if self.keep_canvas:    # the end-to-end test set: the whole drawing and the 3D truth
            out["canvas"] = img_u8
            out["canvas_kps"] = np.concatenate([kp2, kps[:, 2:]], 1).astype(np.float32) if kind == "human" else None
            out["joints3d_view"] = (labels3d @ R.T).astype(np.float32) if kind == "human" else None
            out["figure"] = fig
            out["view_R"] = R
            out["cartoon"] = np.uint8(cartoon)
        return out

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _box(kp2, label):
        ys, xs = np.nonzero(label >= 0)
        if len(xs) == 0:
            return None
        return (xs.min(), ys.min(), xs.max(), ys.max())

    @staticmethod
    def _visibility(k3, depth, label, s):
        H, W = depth.shape
        vis = np.zeros(len(k3), bool)
        for j, (x, y, z) in enumerate(k3):
            xi, yi = int(round(x)), int(round(y))
            if 0 <= xi < W and 0 <= yi < H:
                vis[j] = depth[yi, xi] <= z + 0.12 * s
        return vis

    def _fill(self, img, label, rng, soft):
        n = B.N_PARTS
        cols = np.zeros((n + 1, 3), np.float32)
        skin = np.array(SKIN[rng.integers(len(SKIN))], np.float32)
        shirt, pants, hair, extra = (np.array(PALETTE[rng.integers(len(PALETTE))], np.float32)
                                     for _ in range(4))
        for name in ("head", "neck", "l_hand", "r_hand"):
            cols[B.P_ID[name]] = skin
        for name in ("chest", "waist", "l_uarm", "r_uarm"):
            cols[B.P_ID[name]] = shirt
        for name in ("l_farm", "r_farm"):
            cols[B.P_ID[name]] = shirt if rng.random() < 0.5 else skin
        for name in ("pelvis", "l_thigh", "r_thigh"):
            cols[B.P_ID[name]] = pants
        for name in ("l_shin", "r_shin"):
            cols[B.P_ID[name]] = pants if rng.random() < 0.6 else skin
        for name in ("l_foot", "r_foot"):
            cols[B.P_ID[name]] = np.array(PALETTE[rng.integers(len(PALETTE))], np.float32)
        cols[B.P_ID["hair"]] = hair
        cols[B.P_ID["dress"]] = extra
        cols[B.P_ID["extra"]] = extra
        if rng.random() < 0.25:  # one colour for everything (a silhouette / monochrome fill)
            cols[:n] = np.array(PALETTE[rng.integers(len(PALETTE))], np.float32)
        cols += rng.normal(0, 10, size=cols.shape).astype(np.float32)
        if soft and rng.random() < 0.5:   # watercolour: pale washes, skin nearly paper-white
            cols = 255 - (255 - cols) * rng.uniform(0.15, 0.6)
        lab = np.where(label < 0, n, label)
        fill = cols[lab]
        mask = (label >= 0).astype(np.float32)
        if soft:
            mask = cv2.GaussianBlur(mask, (0, 0), rng.uniform(0.8, 2.5))
            fill = cv2.GaussianBlur(fill, (0, 0), 1.5)
            if rng.random() < 0.5:
                dx, dy = rng.normal(0, 2, size=2)
                Mt = np.float32([[1, 0, dx], [0, 1, dy]])
                mask = cv2.warpAffine(mask, Mt, mask.shape[::-1])
                fill = cv2.warpAffine(fill, Mt, mask.shape[::-1], borderMode=cv2.BORDER_REPLICATE)
        alpha = mask[:, :, None] * rng.uniform(0.6, 1.0)
        tex = 1 + rng.normal(0, rng.uniform(0, 0.06), size=(img.shape[0], img.shape[1], 1)).astype(np.float32)
        return img * (1 - alpha) + fill * tex * alpha

    def _stick(self, layer, kp2, head, proj, rng, st, drawn):
        w = max(1.0, st["width"] * rng.uniform(0.8, 1.6))
        v = st["value"]
        if rng.random() < 0.4:
            # children's stick figure: arms start on the neck line and legs at the pelvis, no
            # shoulder or hip bar; the shoulders / hips are then marked where the lines start
            for sh, el, root in (("left_shoulder", "left_elbow", "neck"), ("right_shoulder", "right_elbow", "neck"),
                                 ("left_hip", "left_knee", "pelvis"), ("right_hip", "right_knee", "pelvis")):
                r0 = kp2[KP[root]] + (rng.uniform(0.0, 0.3) * (kp2[KP["pelvis"]] - kp2[KP["neck"]])
                                      if root == "neck" else 0.0)
                kp2[KP[sh]] = r0 + 0.12 * (kp2[KP[el]] - r0)
        for a, b in SKETCH_BONE_INDICES:
            if not (drawn[a] and drawn[b]):
                continue
            name_b = KEYPOINT_NAMES[b]
            if name_b == "head":
                continue
            pts = np.array([kp2[a], kp2[b]], np.float32)
            pts += rng.normal(0, 0.8 * st["wobble"] + 0.2, size=pts.shape)
            if st["overshoot"] > 0:
                d = pts[1] - pts[0]
                d /= np.linalg.norm(d) + 1e-6
                pts[1] += d * rng.uniform(0, st["overshoot"])
            D.draw_polyline(layer, pts, w, v)
        hc, HF, hr = head
        c2 = proj.pts(hc)[:2]
        r = hr * proj.s * rng.uniform(0.8, 1.1)
        D.ellipse(layer, c2, (r, r * rng.uniform(1.0, 1.25)), rng.normal(0, 10), v, w, rng)
        if rng.random() < 0.4:  # a body outline: oval torso
            ctr = 0.5 * (kp2[KP["neck"]] + kp2[KP["pelvis"]])
            d = kp2[KP["neck"]] - kp2[KP["pelvis"]]
            L = np.linalg.norm(d) / 2
            ang = np.degrees(np.arctan2(d[1], d[0]))
            D.ellipse(layer, ctr, (L * 1.05, L * rng.uniform(0.3, 0.7)), ang, v, w, rng)
        self._face(layer, None, None, head, proj, rng, st, "stick")

    def _construction(self, layer, kp2, head, proj, rng, st, joints):
        v = st["value"] * rng.uniform(0.3, 0.6)
        w = max(1, st["width"] * 0.6)
        chain = [KP["head"], KP["neck"], KP["spine"], KP["pelvis"]]
        pts = kp2[chain] + rng.normal(0, 2, size=(4, 2))
        D.draw_polyline(layer, pts, w, v)
        if rng.random() < 0.6:
            D.draw_polyline(layer, kp2[[KP["left_shoulder"], KP["right_shoulder"]]], w, v)
            D.draw_polyline(layer, kp2[[KP["left_hip"], KP["right_hip"]]], w, v)
        if joints or rng.random() < 0.3:
            r = max(2.0, 0.03 * proj.s)
            for j in range(18):
                if KEYPOINT_NAMES[j] in ("head", "spine"):
                    continue
                D.ellipse(layer, kp2[j], (r, r), 0, v, w, rng)
        if head is not None and rng.random() < 0.5:
            hc, HF, hr = head
            c2 = proj.pts(hc)[:2]
            D.ellipse(layer, c2, (hr * proj.s, hr * proj.s * 1.2), rng.normal(0, 15), v, w, rng)

    def _face(self, layer, img, label, head, proj, rng, st, style):
        """Facing cues: eyes and mouth on a face turned to the viewer, one eye and a nose in
        profile, hair strokes on the back of the head."""
        hc, HF, hr = head
        F = proj.F / proj.s          # rotation part with y flipped
        fwd = F @ HF[:, 2]           # head forward in the canvas frame (z toward viewer)
        up = F @ HF[:, 1]
        lat = F @ HF[:, 0]
        r = hr * proj.s
        c = proj.pts(hc)
        v = st["value"]
        w = max(1.0, st["width"] * 0.8)
        dot = max(1.0, 0.1 * r)
        if fwd[2] > 0.2:
            for sgn in (1, -1):
                e = c + r * (0.85 * fwd + 0.35 * sgn * lat + 0.15 * up) * np.array([1, 1, 1])
                if self._on_head(label, e):
                    cv2.circle(layer, (int(round(e[0] * 16)), int(round(e[1] * 16))), int(dot * 16),
                               int(v), -1 if rng.random() < 0.7 else max(1, int(w)), cv2.LINE_AA, shift=4)
            m = c + r * (0.8 * fwd - 0.45 * up)
            if rng.random() < 0.8 and self._on_head(label, m):
                ang = np.degrees(np.arctan2(lat[1], lat[0]))
                D.ellipse(layer, m[:2], (0.3 * r, 0.12 * r), ang, v, w, rng, arc=(0, 180))
            if rng.random() < 0.4:
                n = c + r * (1.0 * fwd)
                if self._on_head(label, n):
                    D.draw_polyline(layer, np.array([n[:2], n[:2] - 0.15 * r * up[:2]], np.float32), w, v)
        elif fwd[2] > -0.35:
            e = c + r * (0.7 * fwd + 0.2 * up)
            cv2.circle(layer, (int(round(e[0] * 16)), int(round(e[1] * 16))), int(dot * 16), int(v), -1,
                       cv2.LINE_AA, shift=4)
            tip = c + r * (1.12 * fwd)
            D.draw_polyline(layer, np.array([c[:2] + r * (0.95 * fwd[:2] + 0.1 * up[:2]), tip[:2],
                                             c[:2] + r * (0.95 * fwd[:2] - 0.15 * up[:2])], np.float32), w, v)
        else:
            if label is not None:
                m = label == B.P_ID["head"]
                if (label == B.P_ID["hair"]).any():
                    m = m | (label == B.P_ID["hair"])
            else:
                yy, xx = np.mgrid[0:layer.shape[0], 0:layer.shape[1]]
                m = (xx - c[0]) ** 2 + (yy - c[1]) ** 2 < r * r
            if rng.random() < 0.8:
                D.hatch(layer, m, rng, max(2.0, 0.12 * r), rng.uniform(1.2, 1.9), v * 0.8, max(1, w * 0.7))

    @staticmethod
    def _torso_marks(layer, label, kp2, facing_z, rng, st):
        """Which side of the torso the viewer sees: on the back, shoulder blades and the line
        of the spine; on the front, collarbones, the chest's centre line or a navel. Drawn
        only on the visible chest / waist / pelvis."""
        if abs(facing_z) < 0.35:
            return
        torso = np.isin(label, [B.P_ID["chest"], B.P_ID["waist"], B.P_ID["pelvis"]])
        if not torso.any():
            return
        v = st["value"] * rng.uniform(0.5, 0.9)
        w = max(1.0, st["width"] * rng.uniform(0.5, 0.8))
        nk, sp, pv = kp2[KP["neck"]], kp2[KP["spine"]], kp2[KP["pelvis"]]
        ls, rs = kp2[KP["left_shoulder"]], kp2[KP["right_shoulder"]]
        jit = lambda p, amt=0.04: p + rng.normal(0, amt, 2) * np.linalg.norm(ls - rs + 1e-6)  # noqa: E731
        if facing_z < 0:       # the back
            if rng.random() < 0.75:
                for sh in (ls, rs):
                    top = jit(nk + 0.55 * (sh - nk) + 0.15 * (sp - nk))
                    bot = jit(top + 0.55 * (sp - nk) + 0.15 * (nk + 0.5 * (sh - nk) - top))
                    u, w2 = bot - top, sp - top      # 2D cross product (numpy 2 has no 2-vector np.cross)
                    side = np.sign(u[0] * w2[1] - u[1] * w2[0]) or 1.0
                    D.masked_polyline(layer, D.arc_points(top, bot, -0.25 * side), w, v, torso)
            if rng.random() < 0.6:
                mid = jit(0.5 * (sp + pv), 0.03)
                D.masked_polyline(layer, np.array([jit(nk + 0.2 * (sp - nk), 0.02), jit(sp, 0.02), mid,
                                                   jit(pv + 0.15 * (sp - pv), 0.02)]), w, v, torso)
        else:                  # the front
            r = rng.random()
            if r < 0.6:
                for sh in (ls, rs):
                    a = jit(nk + 0.12 * (sp - nk), 0.02)
                    b = jit(nk + 0.8 * (sh - nk) + 0.05 * (sp - nk), 0.02)
                    D.masked_polyline(layer, D.arc_points(a, b, 0.12), w, v, torso)
            if r > 0.4:
                c = sp + 0.65 * (pv - sp)
                if rng.random() < 0.5:
                    D.masked_polyline(layer, np.array([jit(nk + 0.35 * (sp - nk), 0.02), jit(sp, 0.02)]),
                                      w, v, torso)
                dot = np.zeros_like(layer)
                cv2.circle(dot, (int(round(c[0] * 16)), int(round(c[1] * 16))),
                           int(max(1.0, 1.2 * w) * 16), int(v), -1 if rng.random() < 0.5 else max(1, int(w)),
                           cv2.LINE_AA, shift=4)
                dot[~torso] = 0
                np.maximum(layer, dot, out=layer)

    @staticmethod
    def _on_head(label, p):
        if label is None:
            return True
        x, y = int(round(p[0])), int(round(p[1]))
        H, W = label.shape
        return 0 <= x < W and 0 <= y < H and label[y, x] in (B.P_ID["head"], B.P_ID["hair"], B.P_ID["extra"])

    def _text(self, img, rng, n=3, margin_only=False, fig_box=None):
        H, W = img.shape[:2]
        letters = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789 "
        for _ in range(n):
            s = "".join(rng.choice(list(letters), size=rng.integers(3, 14)))
            fs = rng.uniform(0.3, 0.9)
            x, y = int(rng.uniform(0, W * 0.7)), int(rng.uniform(10, H - 2))
            if margin_only and fig_box is not None:
                if fig_box[1] > 25:
                    y = int(rng.uniform(12, max(13, fig_box[1] - 4)))
                elif H - fig_box[3] > 25:
                    y = int(rng.uniform(fig_box[3] + 14, H - 2))
                else:
                    return
            col = tuple(float(c) for c in rng.uniform(0, 120, size=3))
            cv2.putText(img, s, (x, y), int(rng.choice([0, 1, 2, 3, 4, 6, 7])), fs, col, 1, cv2.LINE_AA)


# ----------------------------------------------------------------------------- CLI
def write_shards(out: Path, split: str, seed: int, shard_size: int, max_shards: int | None,
                 neg_p: float = 0.12, keep: int | None = None, views: str = "default",
                 mesh_p: float = 0.0, styles: str = "default"):
    out.mkdir(parents=True, exist_ok=True)
    gen = Generator(split=split, seed=seed, neg_p=neg_p, views=views, mesh_p=mesh_p,
                    style_p=style_mix(styles))
    k = 0
    while max_shards is None or k < max_shards:
        name = out / f"shard_{split}_{seed:04d}_{k:05d}.npz"
        if name.exists():
            k += 1
            continue
        t0 = time.time()
        samples = [gen.sample() for _ in range(shard_size)]
        arrs = {key: np.stack([s[key] for s in samples]) for key in samples[0]}
        tmp = name.with_suffix(".tmp.npz")
        np.savez(tmp, **arrs)
        os.replace(tmp, name)
        dt = time.time() - t0
        print(f"{time.strftime('%H:%M:%S')} wrote {name.name}: {shard_size} samples in {dt:.1f}s "
              f"({shard_size / dt:.1f}/s)", flush=True)
        k += 1
        if keep:   # bounded disk use for a generator left running: drop the oldest shards
            files = sorted(out.glob("shard_*.npz"), key=os.path.getmtime)
            for f in files[:max(0, len(files) - keep)]:
                f.unlink(missing_ok=True)


def preview(path: str, n: int, seed: int, split: str, views: str = "default", mesh_p: float = 0.0,
            styles: str = "default"):
    gen = Generator(split=split, seed=seed, views=views, mesh_p=mesh_p, style_p=style_mix(styles))
    tiles = []
    for _ in range(n):
        s = gen.sample()
        im = cv2.cvtColor(255 - s["image"], cv2.COLOR_GRAY2BGR)
        for j, (x, y, f) in enumerate(s["kps"]):
            if f == 0:
                continue
            name = KEYPOINT_NAMES[j]
            col = (0, 0, 255) if name.startswith("left") else (255, 0, 0) if name.startswith("right") else (0, 160, 0)
            cv2.circle(im, (int(x), int(y)), 2 if f == 2 else 1, col, -1)
        for x, y in s["contacts"][:s["ncontacts"]]:
            cv2.drawMarker(im, (int(x), int(y)), (0, 200, 255), cv2.MARKER_CROSS, 6, 1)
        if not s["is_figure"]:
            cv2.putText(im, "NEG", (3, 12), 0, 0.4, (0, 0, 255), 1)
        cv2.putText(im, STYLES[s["style"]][:5], (3, NET_H - 4), 0, 0.3, (0, 120, 0), 1)
        if s["is_figure"]:
            cv2.putText(im, f"facing {s['facing_z']:+.1f}", (60, NET_H - 4), 0, 0.3, (0, 120, 0), 1)
        tiles.append(im)
    cols = 8
    while len(tiles) % cols:
        tiles.append(np.full_like(tiles[0], 255))
    rows = [np.hstack(tiles[i:i + cols]) for i in range(0, len(tiles), cols)]
    cv2.imwrite(path, np.vstack(rows))


def export_testset(out: Path, n: int, seed: int, split: str, views: str, mesh_p: float,
                   styles: str = "default"):
    """Whole drawings with their 3D truth, for the end-to-end evaluation
    (``tests/bench/bench_end_to_end.py``): ``out/images/NNNNN.png`` and ``out/labels.npz`` with
    keypoints (N,18,3) canvas px + flag (0 not drawn, 1 occluded, 2 visible), joints3d (N,18,3)
    metres in the viewer frame (x right, y up, z toward the viewer, pelvis-relative as drawn),
    facing_z, yaw_deg (0 = chest to the viewer), style, mesh, cartoon (1: cartoon proportions:
    a big head, and on primitive figures limbs and torso out of scale), hand_gap (N,2) m (left,
    right: a hand's 3D gap to the body outside its own arm; NaN for primitive figures), contacts3d
    (N,24,3) viewer frame + ncontacts, and the SMPL-X parameters of mesh figures (global_orient
    in the body frame, body_pose, betas) with view_R (N,3,3) body -> viewer."""
    out = Path(out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    gen = Generator(split=split, seed=seed, neg_p=0.0, views=views, mesh_p=mesh_p,
                    style_p=style_mix(styles))
    gen.keep_canvas = True
    rows = []
    while len(rows) < n:
        smp = gen.sample()
        if not smp["is_figure"]:
            continue
        k = len(rows)
        name = f"{k:05d}.png"
        cv2.imwrite(str(out / "images" / name), smp["canvas"])
        fig, R = smp["figure"], smp["view_R"]
        fwd = R @ np.array([0.0, 0.0, 1.0])
        c3 = np.zeros((MAX_CONTACTS, 3), np.float32)
        nc = 0
        if fig is not None and len(fig.contacts3d):
            cc = fig.contacts3d[:MAX_CONTACTS] @ R.T
            nc = len(cc)
            c3[:nc] = cc
        rows.append(dict(
            name=name, keypoints=smp["canvas_kps"], joints3d=smp["joints3d_view"],
            facing_z=smp["facing_z"], yaw_deg=np.float32(np.degrees(np.arctan2(fwd[0], fwd[2]))),
            style=STYLES[smp["style"]], mesh=smp["mesh"], cartoon=smp["cartoon"],
            hand_gap=(fig.hand_gap if fig is not None else np.full(2, np.nan, np.float32)),
            contacts3d=c3, ncontacts=np.int32(nc),
            global_orient=(fig.params["global_orient"] if fig is not None else np.zeros(3, np.float32)),
            body_pose=(fig.params["body_pose"] if fig is not None else np.zeros(63, np.float32)),
            betas=(fig.params["betas"] if fig is not None else np.zeros(10, np.float32)),
            pose_kind=(fig.params["pose_kind"] if fig is not None else "primitive"),
            view_R=R.astype(np.float32)))
        if (k + 1) % 50 == 0:
            print(f"{time.strftime('%H:%M:%S')} {k + 1}/{n}", flush=True)
    arrs = {key: np.stack([r[key] for r in rows]) for key in rows[0]}
    np.savez(out / "labels.npz", **arrs)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--split", default="train", choices=["train", "heldout", "val"])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--shard-size", type=int, default=500)
    ap.add_argument("--max-shards", type=int)
    ap.add_argument("--preview")
    ap.add_argument("--n", type=int, default=24)
    ap.add_argument("--bench", type=int)
    ap.add_argument("--neg-p", type=float, default=0.12, help="fraction of non-figure samples")
    ap.add_argument("--keep", type=int, help="keep only the newest N shards in --out")
    ap.add_argument("--views", default="default", choices=sorted(VIEW_MIXES),
                    help="view mix: default (40 %% front, 28 %% side, 32 %% back), v1 (the first "
                    "network's 50/32/18), uniform (every azimuth)")
    ap.add_argument("--mesh-p", type=float, default=0.0,
                    help="fraction of the figures drawn from the body mesh (models/synth/mesh.py)")
    ap.add_argument("--styles", default="default",
                    help="drawing styles: default, one style's name (that style alone, e.g. "
                    "shaded), or shares 'name=p,...' (the others keep their proportions)")
    ap.add_argument("--export-dir", type=Path,
                    help="write --n whole drawings with their 3D truth (end-to-end test set)")
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    if a.preview:
        preview(a.preview, a.n, a.seed, a.split, a.views, a.mesh_p, a.styles)
    if a.bench:
        gen = Generator(split=a.split, seed=a.seed, views=a.views, mesh_p=a.mesh_p,
                        style_p=style_mix(a.styles))
        gen.sample()
        t0 = time.time()
        for _ in range(a.bench):
            gen.sample()
        dt = time.time() - t0
        print(f"{a.bench} samples in {dt:.2f}s: {a.bench / dt:.1f} samples/s (1 process)")
    if a.export_dir:
        export_testset(a.export_dir, a.n, a.seed, a.split, a.views, a.mesh_p, a.styles)
    if a.out:
        write_shards(a.out, a.split, a.seed, a.shard_size, a.max_shards, a.neg_p, a.keep, a.views,
                     a.mesh_p, a.styles)


if __name__ == "__main__":
    main()
