"""Depicted self-contacts (paper Sec. 4.3, Fig. 8) and the contact terms of Eq. 4.

contact heatmap (H, W, original image pixels)
  -> threshold (``THRESHOLD``) -> connected components (OpenCV) = contact regions
  -> convex hull of each region (OpenCV)
  -> intersection of each hull with the drawn 2D skeleton (``SKETCH_BONES``; bones with an
     undrawn end are skipped): per bone an arc-length interval [t0, t1]
  -> the same interval on the rough fit's 3D skeleton (sketch keypoint -> SMPL-X joint)
  -> contact vertices: contact-mesh vertices skinned to that bone (LBS weights) whose
     projection onto the 3D bone falls in [t0, t1].

Choices (documented, all keyword arguments of ``build_contact_terms``):
- The hull is grown by a margin before it is cut with the skeleton, 5 % of the drawn figure's
  size (about half a limb's drawn width): a contact is drawn on the outline, the skeleton runs
  inside the limb. The released code of the paper does the same (a 12 px buffer at 224 px).
- A vertex belongs to the sketch bone whose SMPL-X joints carry its skinning weight (a bone
  owns the joints on the kinematic path from its parent keypoint to its child keypoint; joints
  past an end keypoint — hand, skull, toes — belong to the bone ending there). When a joint is
  shared (the pelvis starts three bones) the nearest 3D segment decides. Hand, head and toe
  vertices count for their bone when the 2D interval reaches its end (t1 = 1).
- Regions in which no two vertices are geodesically far apart (> 30 cm: a contact of one body
  part, or of parts adjacent in the kinematic tree, e.g. a blob over the elbow only) are dropped:
  L_C~ pulls each region vertex toward the nearest geodesically-far vertex *of the same region*
  (Müller et al.'s mimicked-contact loss, as in the paper's released code), which is undefined
  for such a region, and a limb cannot be in self-contact with itself. They are kept in
  ``ContactTerms.dropped`` for diagnostics.
- A region's vertex pairs need one vertex on a limb's end (a hand, a forearm's distal half, a
  shin or a foot, ``limb_ends``): the contacts the training labels mark
  (``models/synth/mesh.py``). A region over the hip and thigh alone is dropped, so the fit
  never folds a thigh onto the pelvis to close it.
- A region that reaches a hand (its interval on the forearm runs to the wrist) also closes that
  hand: a gap term from the hand's vertices (skinned to the wrist or fingers) to the region's
  vertices off that arm, beside the region's own gap. A region over a hand and the waist is
  otherwise closed as well by the elbow touching the waist. On the validation clips' drawings
  the detected true hand contacts ending within 2 cm went from 75 % to 96 %
  (``tests/bench/bench_end_to_end.py``, models/README.md).
- E_cont2D (points = heatmap maximum along each bone inside the region, all pairs within a
  region, ``sum |c - c^|^2``) is measured in pixels of the frame the paper's networks see: the
  image scaled so that its larger side is 224 px; with it lambda_2D = 1e-3 has the paper's
  meaning whatever the input resolution.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from .joint_names import (KEYPOINT_NAMES, KEYPOINT_SMPLX_INDICES, SKETCH_BONE_INDICES,
                          SKETCH_BONES, SMPLX_JOINT_NAMES, SMPLX_PARENTS)
from .contact_terms import PAPER_FRAME_PX, ContactTerms
from .result import ContactRegion
from .contact_search import body_parts
from .self_contact import SelfContactLoss

# The contact map's threshold: the paper's 0.5. Measured end to end on the validation clips'
# drawings (tests/bench/bench_end_to_end.py, models/README.md) against 0.55 and 0.6: true hand
# contacts kept 47 / 45 / 36 %, free hands ending on the body 13 / 11 / 7 %; correct hands
# (kept minus invented) 38 / 38 / 32, so the paper's value stays.
THRESHOLD = 0.5
# A found region is closed by the fit when the heatmap's peak in it reaches SURE; a region
# under it (0.5 <= peak < SURE) is only suggested (``ContactTerms.suggested``, the result's
# ``extras.contacts_suggested``): the artist closes it in one click
# (``corrections.accept_contact``). Chosen on the validation clips' drawings (``e2e_val`` and
# ``e2e_shaded_val``, tests/bench/bench_end_to_end.py, models/README.md "Sure and suggested
# contacts"): of the hands in a found region, touching / free (over 10 cm from the body) at a
# peak >= 0.5: 102 / 34, >= 0.6: 76 / 19, >= 0.65: 50 / 10, >= 0.7: 33 / 2, >= 0.75: 15 / 0;
# 0.7 is the lowest that keeps the free hands the contact terms close under 2 % of the 239.
# 0 closes every found region.
SURE = 0.7
MIN_REGION_PX = 4               # components smaller than this are noise


# ----------------------------------------------------------------------------- bone ownership

def _path(a: int, b: int, parents) -> list:
    """SMPL-X joints on the kinematic-tree path from a to b (both included)."""
    def up(j):
        out = [j]
        while parents[j] >= 0:
            j = parents[j]
            out.append(j)
        return out
    ua, ub = up(a), up(b)
    common = next(j for j in ua if j in ub)
    return ua[:ua.index(common) + 1] + ub[:ub.index(common)][::-1]


def bone_joint_owners(parents=SMPLX_PARENTS) -> np.ndarray:
    """(17, 55) bool: which SMPL-X joints' skinning weights count for each sketch bone."""
    parents = [int(p) for p in parents]
    nj = len(parents)
    own = np.zeros((len(SKETCH_BONES), nj), bool)
    kp_joint = list(KEYPOINT_SMPLX_INDICES)
    for k, (a, b) in enumerate(SKETCH_BONE_INDICES):
        path = _path(kp_joint[a], kp_joint[b], parents)
        own[k, path[:-1]] = True
    # joints on no path: owned by the bone ending at their nearest keypoint ancestor (or self)
    end_bone = {kp_joint[b]: k for k, (a, b) in enumerate(SKETCH_BONE_INDICES)}
    for j in range(nj):
        if own[:, j].any():
            continue
        a = j
        while a >= 0 and a not in end_bone:
            a = parents[a]
        if a >= 0:
            own[end_bone[a], j] = True
    return own


# How far past its end joint a drawn bone's flesh reaches, in bone lengths: the hand past the
# wrist (a hand is ~0.75 forearm), the foot past the ankle is the toe bone already.
END_REACH = {k: 0.75 for k, (a, b) in enumerate(SKETCH_BONES) if b.endswith("_wrist")}

# A forearm bone's arm (shoulder, upper arm, forearm): a touching hand's partners are off it.
ARM_BONES = {k: [j for j, (a2, b2) in enumerate(SKETCH_BONES)
                 if b2 in (b, b.replace("wrist", "elbow"), b.replace("wrist", "shoulder"))]
             for k, (a, b) in enumerate(SKETCH_BONES) if b.endswith("_wrist")}

# A forearm bone's hand: the wrist and finger joints of that side (a vertex is the hand's when
# one of them carries most of its skin).
HAND_JOINTS = {k: [j for j, n in enumerate(SMPLX_JOINT_NAMES)
                   if n == b or (n.startswith(b.split("_")[0] + "_") and n[-1].isdigit())]
               for k, (a, b) in enumerate(SKETCH_BONES) if b.endswith("_wrist")}

# The limbs' ends a drawn contact is made with, as the training labels define them
# (models/synth/mesh.py): the hands, the distal half of the forearms, the shins and the feet.
_SHIN_FOOT = [SMPLX_JOINT_NAMES.index(f"{s}_{j}") for s in ("left", "right")
              for j in ("knee", "ankle", "foot")]
_ELBOWS = {k: SMPLX_JOINT_NAMES.index(b.replace("wrist", "elbow"))
           for k, (a, b) in enumerate(SKETCH_BONES) if b.endswith("_wrist")}


def limb_ends(owner, bone_of, t_of) -> np.ndarray:
    """Contact-mesh vertices on a limb's end (bool): skinned mostly to a hand, a shin or a
    foot, or to an elbow and past the forearm's middle. A region's pairs need one of them."""
    ends = np.isin(owner, _SHIN_FOOT + [j for v in HAND_JOINTS.values() for j in v])
    for bone, elbow in _ELBOWS.items():
        ends |= (owner == elbow) & (bone_of == bone) & (t_of > 0.5)
    return ends


TERMINAL_BONES = frozenset(
    k for k, (a, b) in enumerate(SKETCH_BONE_INDICES)
    if not any(p == b for p, _ in SKETCH_BONE_INDICES))         # head, wrists, toes


def _segment_params(points, a, b):
    ab = b - a
    L2 = max(float(ab @ ab), 1e-12)
    t = (points - a) @ ab / L2
    closest = a + np.clip(t, 0, 1)[:, None] * ab
    return t, np.linalg.norm(points - closest, axis=1)


def assign_vertices(vertices: np.ndarray, weights: np.ndarray, joints: np.ndarray,
                    parents=SMPLX_PARENTS):
    """Sketch bone (Vc,) and bone parameter t (Vc,) of each vertex of a posed mesh.

    vertices (Vc, 3) posed, weights (Vc, 55) LBS weights, joints (55, 3) posed joints.
    """
    own = bone_joint_owners(parents).astype(np.float64)       # (17, 55)
    w = np.asarray(weights, np.float64) @ own.T               # (Vc, 17)
    kj = np.asarray(KEYPOINT_SMPLX_INDICES)
    ts, ds = [], []
    for a, b in SKETCH_BONE_INDICES:
        t, d = _segment_params(vertices, joints[kj[a]], joints[kj[b]])
        ts.append(t)
        ds.append(d)
    ts, ds = np.stack(ts, 1), np.stack(ds, 1)
    cand = w >= 0.5 * w.max(1, keepdims=True)
    score = np.where(cand, ds, np.inf)
    bone = score.argmin(1)
    return bone, ts[np.arange(len(bone)), bone]


# ----------------------------------------------------------------------------- 2D regions

@dataclass
class BoneSegment:
    bone: int            # index into SKETCH_BONES
    t0: float
    t1: float
    t_peak: float        # heatmap maximum along the bone within [t0, t1]


def contact_regions(heatmap: np.ndarray, threshold: float = THRESHOLD,
                    min_area: int = MIN_REGION_PX) -> list:
    """Connected components of ``heatmap > threshold`` as convex hulls (K, 2) float pixels."""
    hm = np.asarray(heatmap, np.float32)
    if hm.ndim != 2:
        raise ValueError(f"contact heatmap must be (H, W), got shape {hm.shape}")
    mask = (np.nan_to_num(hm, nan=0.0) > threshold).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    hulls = []
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < min_area:
            continue
        x0, y0, w, h = (stats[i, k] for k in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP,
                                              cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
        ys, xs = np.nonzero(labels[y0:y0 + h, x0:x0 + w] == i)
        pts = np.stack([xs + x0, ys + y0], 1).astype(np.float32)
        hulls.append(cv2.convexHull(pts).reshape(-1, 2).astype(np.float64))
    return hulls


def region_peak(heatmap: np.ndarray, hull: np.ndarray) -> float:
    """The contact heatmap's highest value inside a region's hull."""
    mask = np.zeros(heatmap.shape, np.uint8)
    cv2.fillConvexPoly(mask, np.round(hull).astype(np.int32), 1)
    vals = heatmap[mask > 0]
    return float(np.nanmax(vals)) if vals.size else 0.0


def _sample_bilinear(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    mx = pts[:, 0].astype(np.float32).reshape(1, -1)
    my = pts[:, 1].astype(np.float32).reshape(1, -1)
    return cv2.remap(img.astype(np.float32), mx, my, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0).reshape(-1)


def hull_bone_segments(hull: np.ndarray, keypoints: np.ndarray, heatmap: np.ndarray | None,
                       margin: float) -> list:
    """Arc-length intervals of the drawn bones inside the hull grown by ``margin`` pixels."""
    kp = np.asarray(keypoints, float)
    drawn = kp[:, 2] > 0
    contour = hull.reshape(-1, 1, 2).astype(np.float32)
    segs = []
    for k, (a, b) in enumerate(SKETCH_BONE_INDICES):
        if not (drawn[a] and drawn[b]):
            continue
        pa, pb = kp[a, :2], kp[b, :2]
        reach = 1.0 + END_REACH.get(k, 0.0)     # a hand or foot goes on past its end joint
        n = int(np.ceil(reach * np.linalg.norm(pb - pa))) + 2
        t = np.linspace(0.0, reach, n)
        pts = pa + t[:, None] * (pb - pa)
        if len(hull) >= 3:
            sd = np.array([cv2.pointPolygonTest(contour, (float(x), float(y)), True)
                           for x, y in pts])
        else:                                   # a degenerate (1-2 px wide) region
            sd = -np.min(np.linalg.norm(pts[:, None] - hull[None], axis=-1), axis=1)
        inside = sd >= -margin
        if not inside.any():
            continue
        traw = t[inside]
        tin = np.minimum(traw, 1.0)
        if heatmap is not None:
            vals = _sample_bilinear(heatmap, pts[inside])
            t_peak = float(traw[int(np.argmax(vals))])     # > 1: on the hand
        else:
            t_peak = float(0.5 * (tin.min() + tin.max()))
        segs.append(BoneSegment(k, float(tin.min()), float(tin.max()), t_peak))
    return segs


def _projects_into(hull: np.ndarray, margin: float, px: np.ndarray, shape) -> np.ndarray:
    """Which points (pixels (N, 2)) fall inside the hull grown by ``margin`` pixels: the surface
    the contact region is drawn over (front or back), not the rest of a bone's flesh."""
    h, w = shape
    m = int(np.ceil(margin)) + 1
    lo = np.floor(hull.min(0)).astype(int) - m
    hi = np.ceil(hull.max(0)).astype(int) + m
    lo, hi = np.maximum(lo, 0), np.minimum(hi, [w - 1, h - 1])
    if (hi < lo).any():
        return np.zeros(len(px), bool)
    img = np.zeros((hi[1] - lo[1] + 1, hi[0] - lo[0] + 1), np.uint8)
    cv2.fillConvexPoly(img, np.round(hull - lo).astype(np.int32).reshape(-1, 1, 2), 1)
    if margin > 0:
        k = 2 * int(round(margin)) + 1
        img = cv2.dilate(img, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    q = np.round(px).astype(int) - lo
    ok = (q[:, 0] >= 0) & (q[:, 1] >= 0) & (q[:, 0] < img.shape[1]) & (q[:, 1] < img.shape[0])
    out = np.zeros(len(px), bool)
    out[ok] = img[q[ok, 1], q[ok, 0]] > 0
    return out


def _np(x):
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


WRIST_BONE = {b.split("_")[0]: k for k, (a, b) in enumerate(SKETCH_BONES) if b.endswith("_wrist")}
TOUCH_DISC_M = 0.04            # a touch's drawn region: this far round each of its two spots


def _add_touch(terms: ContactTerms, hand: str, part: str, owner, mask, verts, rough) -> None:
    """One of the artist's contacts as a region: the hand's vertices and the part's, the hand
    closing onto the part (``hand_sets``); its points are discs round the two closest spots of
    the rough fit, as they are drawn."""
    if hand not in WRIST_BONE:
        raise ValueError(f"unknown hand {hand!r} (use 'left' or 'right')")
    hand_v = np.flatnonzero(np.isin(owner, HAND_JOINTS[WRIST_BONE[hand]]) & mask)
    if part.endswith("_wrist"):
        target = np.isin(owner, HAND_JOINTS[WRIST_BONE[part.split("_")[0]]])
    else:
        target = owner == SMPLX_JOINT_NAMES.index(part)
    target = np.setdiff1d(np.flatnonzero(target & mask), hand_v)
    region = ContactRegion(bones=[f"{hand}_wrist"], points=np.zeros((0, 2)), touch=[hand, part])
    if not len(hand_v) or not len(target):
        terms.dropped.append((region, f"the body has no vertices of the {hand} hand or {part}"))
        return
    d = np.linalg.norm(verts[hand_v][:, None] - verts[target][None], axis=-1)
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    ang = np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False)
    ring = TOUCH_DISC_M * np.stack([np.cos(ang), np.sin(ang), np.zeros(8)], 1)
    spots = rough.to_pixels(np.concatenate([verts[hand_v[i]] + ring, verts[target[j]] + ring]))
    region.points = cv2.convexHull(spots.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    terms.hand_sets.append((hand_v, target))
    terms.regions.append(region)
    terms.segments.append([])
    terms.vertex_sets.append(np.union1d(hand_v, target))


def build_contact_terms(contact_heatmap, keypoints_px, body, rough, *,
                        threshold: float = THRESHOLD, margin_frac: float = 0.05,
                        end_pad_m: float = 0.02, refresh_every: int = 10,
                        inside: str = "auto", general: bool = True, touches=(),
                        image_size=None, sure: float = SURE) -> ContactTerms:
    """Contact regions of a sketch mapped onto the rough fit's body (paper Fig. 8).

    contact_heatmap: (H, W) float in original image pixels, or None (no contacts).
    keypoints_px: (18, 3) pixels + confidence (0 = not drawn).
    body: ``BodyModel`` (lbs_weights, contact_vertices / faces / mask, contact_geodesic_far).
    rough: ``RoughFit`` (joints_viewer (55, 3), vertices (V, 3) viewer frame).
    Each kept region's gap in the rough fit (closest geodesically-far vertex pair on two bones)
    goes to ``rough_gaps``. It is no evidence against a contact: on the validation clips'
    drawings true contacts (hands clasped) start up to 72 cm apart, as far as false ones
    (``tests/bench/bench_end_to_end.py``, ``contacts_detected``), so no region is dropped by it.

    sure: a region the fit could close whose heatmap peak is under it is not closed but goes to
    ``suggested`` (``SURE``; 0: every such region is closed).

    touches: the artist's own contacts, (hand "left" | "right", body part) pairs
    (``corrections.add_contact``): that hand's vertices closed onto the part's (SMPL-X joint
    carrying its skin; the other hand's wrist: its hand), after the heatmap's regions, each one
    a region of its own (drawn where the rough fit has the two closest). ``image_size`` (W, H)
    when there is no heatmap.
    """
    kp = np.asarray(keypoints_px, float).reshape(len(KEYPOINT_NAMES), 3)
    touches = list(touches or ())
    if contact_heatmap is None and not touches:
        return ContactTerms()
    hm = None if contact_heatmap is None else np.asarray(contact_heatmap, np.float32)
    if hm is not None and hm.ndim != 2:
        raise ValueError(f"contact heatmap must be (H, W), got shape {hm.shape}")
    terms = ContactTerms(image_size=(hm.shape[1], hm.shape[0]) if hm is not None
                         else tuple(image_size or (0, 0)))
    drawn = kp[:, 2] > 0
    hulls = []
    if hm is not None and drawn.sum() >= 2 and np.isfinite(hm).any() and \
            np.nanmax(hm) > threshold:
        hulls = contact_regions(hm, threshold)
    if not hulls and not touches:
        return terms
    extent = kp[drawn, :2].max(0) - kp[drawn, :2].min(0)
    margin = margin_frac * float(max(extent.max(), 1.0))
    skin = SkinOnBones.of(body, rough)
    for hull in hulls:
        _add_region(terms, hull, kp, hm, margin, skin, end_pad_m, sure)
    for hand, part in touches:
        _add_touch(terms, hand, part, skin.owner, skin.mask, skin.verts, rough)
    if terms.regions:
        terms.contact_vertices = torch.as_tensor(skin.cv_idx)
        terms.part_of = body_parts(skin.weights)
        terms.self_contact = SelfContactLoss(
            _np(body.contact_faces), skin.far, skin.mask, terms.vertex_sets, parts=terms.part_of,
            refresh_every=refresh_every, inside=inside, general=general,
            region_labels=[skin.bone_of] * len(terms.vertex_sets), hand_sets=terms.hand_sets,
            ends=skin.ends)
        terms.rough_gaps = [g for g, _, _ in terms.self_contact.region_gaps(
            torch.as_tensor(skin.verts, dtype=torch.float32))]
    return terms


@dataclass
class SkinOnBones:
    """The rough fit's contact mesh and, per vertex, the sketch bone it lies along and where."""
    cv_idx: np.ndarray            # (Vc,) full-mesh index of each contact-mesh vertex
    mask: np.ndarray              # (Vc,) bool: allowed in the contact terms
    far: np.ndarray               # (Vc, Vc) bool: geodesically far
    verts: np.ndarray             # (Vc, 3) posed, viewer frame
    weights: np.ndarray           # (Vc, 55) skinning weights
    bone_of: np.ndarray           # (Vc,) sketch bone (``assign_vertices``)
    t_of: np.ndarray              # (Vc,) place along it (0 parent joint, 1 child joint)
    owner: np.ndarray             # (Vc,) the joint carrying each vertex's skin
    ends: np.ndarray              # (Vc,) bool: on a limb's end (``limb_ends``)
    px: np.ndarray                # (Vc, 2) where the rough fit's surface is drawn
    bone_len: np.ndarray          # (17,) the rough fit's 3D sketch-bone lengths

    @classmethod
    def of(cls, body, rough) -> "SkinOnBones":
        cv_idx = _np(body.contact_vertices).astype(np.int64)
        joints = _np(rough.joints_viewer).astype(np.float64).reshape(-1, 3)
        if rough.vertices is None:
            raise ValueError("the rough fit has no vertices; contacts need the posed mesh")
        verts = _np(rough.vertices).astype(np.float64)[cv_idx]
        weights = _np(body.lbs_weights)[cv_idx]
        bone_of, t_of = assign_vertices(verts, weights, joints, _np(body.parents))
        owner = weights.argmax(1)
        kj = np.asarray(KEYPOINT_SMPLX_INDICES)
        bone_len = np.array([np.linalg.norm(joints[kj[b]] - joints[kj[a]])
                             for a, b in SKETCH_BONE_INDICES])
        return cls(cv_idx, np.asarray(_np(body.contact_mask), dtype=bool),
                   np.asarray(_np(body.contact_geodesic_far), dtype=bool), verts, weights,
                   bone_of, t_of, owner, limb_ends(owner, bone_of, t_of),
                   rough.to_pixels(verts), bone_len)


def _region_vertices(segs, hull, margin, shape, skin: SkinOnBones, end_pad_m) -> np.ndarray:
    """The contact-mesh vertices of a drawn region: along its bone segments (padded by
    ``end_pad_m``; a hand drawn touching: the hand, not the forearm) and drawn inside it."""
    sel = np.zeros(len(skin.cv_idx), bool)
    for s in segs:
        pad = end_pad_m / max(skin.bone_len[s.bone], 1e-6)
        lo = s.t0 - pad
        hi = np.inf if (s.t1 >= 1.0 and s.bone in TERMINAL_BONES) else s.t1 + pad
        if s.bone in END_REACH and s.t_peak > 1.0:
            lo = 1.0            # drawn touching with the hand: the hand, not the forearm
        sel |= (skin.bone_of == s.bone) & (skin.t_of >= lo) & (skin.t_of <= hi)
    sel &= skin.mask & _projects_into(hull, margin, skin.px, shape)
    return np.flatnonzero(sel)


def _add_region(terms: ContactTerms, hull, kp, hm, margin, skin: SkinOnBones, end_pad_m,
                sure) -> None:
    """One region the heatmap found: kept (with its vertices, the hands drawn touching in it
    and its 2D pairs), suggested (peak under ``sure``) or dropped (with the reason)."""
    segs = hull_bone_segments(hull, kp, hm, margin)
    region = ContactRegion(bones=[KEYPOINT_NAMES[SKETCH_BONE_INDICES[s.bone][1]]
                                  for s in segs], points=hull.astype(np.float64),
                           confidence=region_peak(hm, hull))
    if not segs:
        terms.dropped.append((region, "touches no drawn bone"))
        return
    idx = _region_vertices(segs, hull, margin, hm.shape, skin, end_pad_m)
    other = skin.bone_of[idx][:, None] != skin.bone_of[idx][None, :]
    pair_ok = skin.far[np.ix_(idx, idx)] & other if len(idx) >= 2 else np.zeros((0, 0), bool)
    if not pair_ok.any():
        terms.dropped.append((region, "no geodesically far vertex pair on two bones "
                                      "(one body part)"))
        return
    pair_ok &= skin.ends[idx][:, None] | skin.ends[idx][None, :]
    if not pair_ok.any():
        terms.dropped.append((region, "no hand, forearm end, shin or foot in it"))
        return
    if region.confidence < sure:
        terms.suggested.append(region)
        return
    for s in segs:               # a hand drawn touching: its vertices, the rest off its arm
        if s.bone in END_REACH and s.t1 >= 1.0:          # the region reaches the hand
            hand = idx[np.isin(skin.owner[idx], HAND_JOINTS[s.bone])]
            others = idx[~np.isin(skin.bone_of[idx], ARM_BONES[s.bone])]
            if len(hand) and len(others):
                terms.hand_sets.append((hand, others))
    terms.regions.append(region)
    terms.segments.append(segs)
    terms.vertex_sets.append(idx)
    fs = PAPER_FRAME_PX / max(hm.shape)
    for s1, s2 in itertools.combinations(segs, 2):
        p = []
        for s in (s1, s2):
            a, b = SKETCH_BONE_INDICES[s.bone]
            p.append(kp[a, :2] + s.t_peak * (kp[b, :2] - kp[a, :2]))
        terms.pairs_2d.append((s1.bone, s1.t_peak, s2.bone, s2.t_peak,
                               torch.tensor((p[1] - p[0]) * fs, dtype=torch.float32)))
