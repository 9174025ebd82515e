"""Contact regions -> contact vertices (paper Fig. 8) and the self-contact terms (Appendix A)."""
import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from sketch2pose_addon.core.body_model import load_body
from sketch2pose_addon.core.errors import InputError
from sketch2pose_addon.core.contacts import (SKETCH_BONES, assign_vertices, bone_joint_owners,
                                             build_contact_terms, contact_regions)
from sketch2pose_addon.core.joint_names import (KEYPOINT_INDEX, KEYPOINT_SMPLX_INDICES,
                                                SMPLX_INDEX, SMPLX_JOINT_NAMES)
from sketch2pose_addon.core.rough_fit import RoughFit
from sketch2pose_addon.core.contact_search import (INSIDE_OFFSET, body_parts, inside_mask,
                                                   vertex_normals)
from sketch2pose_addon.core.self_contact import SelfContactLoss

torch.set_num_threads(1)

# left hand resting on the raised right knee (found by fitting the wrist onto the knee)
HAND_ON_KNEE = {"left_shoulder": [0.0, -0.461, -0.655], "left_elbow": [0.0, -0.23, -0.327],
                "right_hip": [-1.3, 0.0, 0.0], "right_knee": [1.5, 0.0, 0.0],
                "spine1": [-0.026, -0.591, -0.141], "spine2": [0.078, -0.574, -0.375]}
# left hand pushed through the belly
HAND_IN_TORSO = {"left_shoulder": [0.5, -0.684, -1.262], "left_elbow": [0.531, -1.894, -0.495],
                 "right_hip": [-1.2, 0.0, 0.0], "right_knee": [1.6, 0.0, 0.0]}
# left arm bent forward, the hand 17 cm in front of the chest (over it in the drawing)
HAND_BEFORE_CHEST = {"left_shoulder": [-0.003, -0.904, 1.289], "left_elbow": [0.0, -1.601, 0.0]}
W = H = 512


def body_pose(entries):
    bp = torch.zeros(1, 63)
    for name, v in entries.items():
        i = SMPLX_INDEX[name] - 1
        bp[0, 3 * i:3 * i + 3] = torch.tensor(v)
    return bp


@pytest.fixture(scope="module")
def body():
    return load_body()


def make_rough(body, entries):
    with torch.no_grad():
        v, j = body.forward(torch.zeros(1, 3), body_pose(entries))
    return RoughFit(params={}, joints_viewer=j[0].numpy(), vertices=v[0].numpy(), scale=0.005,
                    center=(256.0, 240.0))


def keypoints_of(rough):
    px = rough.to_pixels(rough.joints_viewer[list(KEYPOINT_SMPLX_INDICES)])
    return np.concatenate([px, np.ones((18, 1))], 1)


def blob(center, sigma=10.0):
    yy, xx = np.mgrid[0:H, 0:W]
    return np.exp(-((xx - center[0]) ** 2 + (yy - center[1]) ** 2) / (2 * sigma ** 2)).astype(
        np.float32)


@pytest.fixture(scope="module")
def knee_case(body):
    rough = make_rough(body, HAND_ON_KNEE)
    kp = keypoints_of(rough)
    c = 0.5 * (kp[KEYPOINT_INDEX["left_wrist"], :2] + kp[KEYPOINT_INDEX["right_knee"], :2])
    far_blob = blob(kp[KEYPOINT_INDEX["head"], :2] + [60, -20], 6.0)    # off the figure
    hm = np.maximum(blob(c), far_blob)
    return rough, kp, hm, build_contact_terms(hm, kp, body, rough)


# ----------------------------------------------------------------------------- mapping

def test_bone_ownership_covers_every_joint():
    own = bone_joint_owners()
    assert own.any(0).all()                               # every SMPL-X joint has a bone
    names = {b[1]: k for k, b in enumerate(SKETCH_BONES)}
    assert own[names["left_wrist"], SMPLX_INDEX["left_elbow"]]        # forearm
    assert own[names["left_wrist"], SMPLX_INDEX["left_index3"]]       # the hand beyond it
    assert own[names["right_knee"], SMPLX_INDEX["right_hip"]]         # thigh
    assert own[names["head"], SMPLX_INDEX["jaw"]]
    assert not own[names["left_wrist"], SMPLX_INDEX["left_shoulder"]]


def test_regions_from_heatmap():
    hm = np.zeros((60, 80), np.float32)
    hm[10:20, 10:20] = 0.9
    hm[40:50, 50:70] = 0.7
    hm[5, 70] = 1.0                                        # a single noisy pixel
    hulls = contact_regions(hm)
    assert len(hulls) == 2
    lo = sorted(h.min(0).tolist() for h in hulls)
    assert lo == [[10.0, 10.0], [50.0, 40.0]]


def test_wrist_on_knee_region(body, knee_case):
    rough, kp, hm, terms = knee_case
    assert len(terms.regions) == 1
    reg = terms.regions[0]
    assert {"left_wrist", "right_knee"} <= set(reg.bones)
    assert not set(reg.bones) & {"head", "left_knee", "left_ankle", "right_wrist", "left_elbow",
                                 "spine", "neck"}
    # the off-figure blob touches no bone and is dropped
    assert [d[1] for d in terms.dropped] == ["touches no drawn bone"]
    segs = {SKETCH_BONES[s.bone][1]: s for s in terms.segments[0]}
    assert segs["left_wrist"].t1 == 1.0 and segs["left_wrist"].t0 > 0.3
    assert segs["left_wrist"].t_peak > 0.9                # heatmap peaks at the wrist end
    assert segs["right_knee"].t1 == 1.0
    hull = reg.points
    assert hull.shape[1] == 2 and (hull.min(0) > 200).all() and (hull.max(0) < 270).all()


def test_wrist_on_knee_vertices(body, knee_case):
    rough, kp, hm, terms = knee_case
    idx = terms.vertex_sets[0]
    cv = body.contact_vertices.numpy()
    V = rough.vertices[cv]
    w = body.lbs_weights[body.contact_vertices].numpy()
    hand = (w[:, [SMPLX_INDEX["left_wrist"]] + list(range(25, 40))].sum(1) > 0.5) \
        & body.contact_mask.numpy()
    knee = np.linalg.norm(V - rough.joints_viewer[SMPLX_INDEX["right_knee"]], axis=1) < 0.06
    sel = np.zeros(len(cv), bool)
    sel[idx] = True
    # the hand where it is drawn over the region (the rough fit's surface projected into the
    # hull grown by the margin): measured 85 % of it; the forearm behind it is not
    assert sel[hand].mean() > 0.8
    assert sel[knee].mean() > 0.9                          # the knee
    # nothing from far-away parts: head, the other leg, the other arm, the upper arm
    for j in ("head", "left_knee", "left_ankle", "right_elbow", "right_wrist", "left_shoulder"):
        near_j = np.linalg.norm(V - rough.joints_viewer[SMPLX_INDEX[j]], axis=1) < 0.08
        assert not sel[near_j].any(), j
    assert not sel[~body.contact_mask.numpy()].any()       # masked vertices never in contact


def test_vertex_assignment_follows_skinning(body, knee_case):
    rough = knee_case[0]
    cv = body.contact_vertices.numpy()
    bone, t = assign_vertices(rough.vertices[cv], body.lbs_weights[body.contact_vertices].numpy(),
                              rough.joints_viewer)
    names = [SKETCH_BONES[b][1] for b in bone]
    V = rough.vertices[cv]
    near_elbow_mid = np.linalg.norm(
        V - 0.5 * (rough.joints_viewer[SMPLX_INDEX["left_elbow"]]
                   + rough.joints_viewer[SMPLX_INDEX["left_wrist"]]), axis=1) < 0.04
    assert near_elbow_mid.any()
    assert all(names[i] == "left_wrist" for i in np.flatnonzero(near_elbow_mid))
    assert np.all(np.abs(t[near_elbow_mid] - 0.5) < 0.2)


def test_undrawn_joints_skip_their_bones(body, knee_case):
    rough, kp, hm, _ = knee_case
    kp = kp.copy()
    kp[KEYPOINT_INDEX["right_ankle"], 2] = 0.0             # shin and foot not drawn
    terms = build_contact_terms(hm, kp, body, rough)
    assert len(terms.regions) == 1
    assert "right_ankle" not in terms.regions[0].bones and "right_toe" not in terms.regions[0].bones
    assert {"left_wrist", "right_knee"} <= set(terms.regions[0].bones)


def test_one_part_region_is_dropped(body):
    rough = make_rough(body, {})                           # T-pose
    kp = keypoints_of(rough)
    mid = 0.5 * (kp[KEYPOINT_INDEX["left_elbow"], :2] + kp[KEYPOINT_INDEX["left_wrist"], :2])
    terms = build_contact_terms(blob(mid, 5.0), kp, body, rough)
    assert terms.empty and len(terms.dropped) == 1
    assert terms.dropped[0][0].bones == ["left_wrist"]     # the forearm alone
    assert "geodesically far" in terms.dropped[0][1]


def test_empty_heatmap_gives_empty_terms(body, knee_case):
    rough, kp, _, _ = knee_case
    for hm in (None, np.zeros((H, W), np.float32), np.full((H, W), 0.3, np.float32)):
        terms = build_contact_terms(hm, kp, body, rough)
        assert terms.empty and terms.regions == []
        v = torch.zeros(1, 100, 3, requires_grad=True)
        j = torch.zeros(1, 55, 3, requires_grad=True)
        assert float(terms.loss_3d(v).detach()) == 0.0
        assert float(terms.loss_2d(j, rough.to_pixels).detach()) == 0.0
        terms.loss(v, j, rough.to_pixels).backward()       # still part of the graph
    with pytest.raises(ValueError):
        build_contact_terms(np.zeros((4, 4, 3)), kp, body, rough)


def test_contact_2d_term(body, knee_case):
    rough, kp, hm, terms = knee_case
    j = torch.tensor(rough.joints_viewer, dtype=torch.float32)[None]
    assert len(terms.pairs_2d) == len(terms.segments[0]) * (len(terms.segments[0]) - 1) // 2
    assert float(terms.loss_2d(j, rough.to_pixels)) < 1e-6            # ideal: the drawn vectors
    shifted = j + torch.tensor([0.3, -0.2, 0.1])                       # relative vectors only
    assert float(terms.loss_2d(shifted, rough.to_pixels)) < 1e-6
    moved = j.clone()
    moved[0, SMPLX_INDEX["left_wrist"], 0] += 0.05                     # 5 cm = 10 px = 4.4 px
    e = float(terms.loss_2d(moved, rough.to_pixels))                   # in the 224-px frame
    e2 = float(terms.loss_2d(moved, (rough.scale, rough.center)))
    assert e > 1.0 and e == pytest.approx(e2, rel=1e-5)
    # the pairs as one batch of tensors: the sum of |c - c^|^2 over the pairs, one by one
    from sketch2pose_addon.core.joint_names import SKETCH_BONE_INDICES
    px = rough.to_pixels(moved[:, list(KEYPOINT_SMPLX_INDICES)]) * terms.frame_scale
    ref = 0.0
    for b1, t1, b2, t2, target in terms.pairs_2d:
        (a1, e1), (a2, e2_) = SKETCH_BONE_INDICES[b1], SKETCH_BONE_INDICES[b2]
        c = torch.lerp(px[:, a2], px[:, e2_], t2) - torch.lerp(px[:, a1], px[:, e1], t1)
        ref += float(((c - target) ** 2).sum())
    assert e == pytest.approx(ref, rel=1e-5)


def test_a_hand_drawn_touching_gets_its_own_closing(body, knee_case):
    """Where a region reaches the hand (past the wrist), the hand's vertices get their own gap
    term to the region off that arm; a region that stops short of the wrist gives none."""
    rough, kp, _, terms = knee_case
    wrist, elbow = kp[KEYPOINT_INDEX["left_wrist"], :2], kp[KEYPOINT_INDEX["left_elbow"], :2]
    knee = kp[KEYPOINT_INDEX["right_knee"], :2]
    on_hand = build_contact_terms(np.maximum(blob(wrist + 0.4 * (wrist - elbow), 8.0),
                                             blob(knee, 8.0)), kp, body, rough)
    assert len(on_hand.regions) == 1 and len(on_hand.hand_sets) == 1
    hand, others = on_hand.hand_sets[0]
    cv = body.contact_vertices.numpy()
    owner = np.asarray(SMPLX_JOINT_NAMES)[body.lbs_weights.numpy()[cv].argmax(1)]
    assert all(o == "left_wrist" or o.startswith("left_") and o[-1].isdigit()
               for o in owner[hand]), set(owner[hand])
    assert not set(owner[others]) & {"left_wrist", "left_elbow", "left_shoulder"}
    sc = on_hand.self_contact
    v = torch.as_tensor(rough.vertices[cv], dtype=torch.float32)
    (gap,) = sc.hand_gaps(v)
    assert gap < 0.02                                     # this pose has the hand on the knee
    away = v.clone()
    away[hand] += torch.tensor([0.0, 0.0, 0.15])          # the hand 15 cm toward the viewer
    (gap_away,) = sc.hand_gaps(away)
    assert gap_away > 0.1
    assert float(sc.loss(away)["closing"]) > float(sc.loss(v)["closing"]) + 0.5 * gap_away ** 2
    near_elbow = elbow + 0.2 * (wrist - elbow)
    on_forearm = build_contact_terms(blob(near_elbow, 5.0), kp, body, rough)   # on the waist
    assert len(on_forearm.regions) == 1 and on_forearm.hand_sets == []
    assert max(s.t1 for s in on_forearm.segments[0]
               if SKETCH_BONES[s.bone][1] == "left_wrist") < 1.0


def test_a_region_without_a_limb_end_is_dropped(body, knee_case):
    """A drawn contact is made with a hand, a forearm's end, a shin or a foot (the training
    labels' definition): a blob over the hip and thigh alone, whose far vertex pairs lie on
    two bones (so it passes the one-part rule), is dropped, and closes no pelvis-thigh fold."""
    rough, kp, _, _ = knee_case
    t = build_contact_terms(blob(kp[KEYPOINT_INDEX["left_hip"], :2], 8.0), kp, body, rough)
    assert t.regions == []
    assert [d[1] for d in t.dropped] == ["no hand, forearm end, shin or foot in it"]


def test_contact_3d_term_prefers_touching(body, knee_case):
    rough, kp, hm, terms = knee_case
    v_touch = torch.tensor(rough.vertices, dtype=torch.float32)[None]
    raised = dict(HAND_ON_KNEE, left_shoulder=[0.0, 0.0, 0.3], left_elbow=[0.0, 0.0, 0.0])
    with torch.no_grad():
        v_apart, _ = body.forward(torch.zeros(1, 3), body_pose(raised))
    terms.self_contact.reset()
    e_touch = terms.loss_3d_terms(v_touch)["contact_set"]
    terms.self_contact.reset()
    e_apart = terms.loss_3d_terms(v_apart)["contact_set"]
    assert 0 < float(e_touch) < 0.5 * float(e_apart)
    scores = terms.region_scores(torch.cat([v_touch, v_apart]))        # batch, stateless
    assert scores[0] == pytest.approx(float(e_touch), rel=1e-4)
    assert scores[1] == pytest.approx(float(e_apart), rel=1e-4)
    # differentiable through the posed body
    bp = body_pose(HAND_ON_KNEE).requires_grad_(True)
    v, _ = body.forward(torch.zeros(1, 3), bp)
    terms.self_contact.reset()
    terms.loss_3d(v).backward()
    i = SMPLX_INDEX["left_shoulder"] - 1
    assert bp.grad[0, 3 * i:3 * i + 3].abs().sum() > 0


# ----------------------------------------------------------------------------- Müller terms

def two_spheres(offset, rotate_b_deg=0.0):
    """Two coarse unit spheres, each with a vertex on the x axis facing the other; B is moved
    by ``offset`` and rotated about its contact vertex."""
    s = trimesh.creation.icosphere(2, 1.0)
    v0 = s.vertices[np.argmax(s.vertices[:, 0])]
    R = Rotation.align_vectors([[1.0, 0, 0]], [v0])[0]
    va = R.apply(s.vertices)
    vb = -va + [2.0, 0, 0]                                  # mirrored: its pole at (1, 0, 0)
    fb = s.faces[:, ::-1]                                   # keep B's faces outward
    if rotate_b_deg:
        rb = Rotation.from_euler("z", rotate_b_deg, degrees=True)
        vb = rb.apply(vb - [1.0, 0, 0]) + [1.0, 0, 0]
    vb = vb + offset
    n = len(va)
    verts = np.vstack([va, vb])
    faces = np.vstack([s.faces, fb + n])
    lab = np.r_[np.zeros(n, int), np.ones(n, int)]
    pole_a, pole_b = int(np.argmax(va[:, 0])), n + int(np.argmin(vb[:, 0] - offset[0]))
    return verts, faces, lab, (pole_a, pole_b)


def sphere_terms(offset, rotate=0.0, inside="rays"):
    verts, faces, lab, poles = two_spheres(np.asarray(offset, float), rotate)
    far = lab[:, None] != lab[None]
    loss = SelfContactLoss(faces, far, regions=[list(poles)], parts=lab, inside=inside)
    v = torch.tensor(verts, dtype=torch.float32, requires_grad=True)
    terms = loss(v[None])
    return {k: float(x.detach()) for k, x in terms.items()}, terms, v


def test_self_contact_terms_zero_at_ideal():
    t, _, _ = sphere_terms([0.0, 0, 0])                    # touching poles, opposed normals
    for k in ("contact_set", "pull", "push", "align", "total"):
        assert t[k] == pytest.approx(0.0, abs=1e-6), k


def test_self_contact_terms_positive_away_from_ideal():
    gap, terms, v = sphere_terms([0.01, 0, 0])             # 1 cm apart: pulled together
    assert gap["contact_set"] > 0 and gap["pull"] > 0 and gap["push"] == 0
    assert gap["align"] == pytest.approx(0.0, abs=1e-6)
    terms["total"].backward()
    n = len(v) // 2
    assert v.grad[:n, 0].sum() < 0 and v.grad[n:, 0].sum() > 0   # descent closes the gap
    tilt, _, _ = sphere_terms([0.0, 0, 0], rotate=30.0)    # poles touch, normals 30 deg apart
    assert tilt["align"] >= 2 * (1 - np.cos(np.radians(30))) - 1e-3   # the pole pair, both ways
    deep, _, _ = sphere_terms([-0.03, 0, 0])               # 3 cm interpenetration: pushed
    assert deep["push"] > 0
    far_apart, _, _ = sphere_terms([0.5, 0, 0])            # nothing near: only L_C~ remains
    assert far_apart["pull"] == far_apart["push"] == far_apart["align"] == 0.0
    assert far_apart["contact_set"] == pytest.approx(np.tanh(0.5), rel=1e-4)


def test_inside_test_agrees_with_winding_numbers(body):
    with torch.no_grad():
        v, _ = body.contact_forward(torch.zeros(1, 3), body_pose(HAND_IN_TORSO))
    v = v[0]
    loss = SelfContactLoss.for_body(body)
    st = loss._refresh(v)
    cand = st["cand"].numpy()
    assert len(cand) > 200
    vn = v.numpy().astype(np.float64)
    faces = body.contact_faces.numpy()
    normals = vertex_normals(v[None], body.contact_faces)[0].numpy()
    pts = vn[cand] + INSIDE_OFFSET * normals[cand]
    sub = np.arange(0, len(cand), 3)                       # winding numbers are ~1 µs/pair
    ref = inside_mask(vn, faces, pts[sub], "winding")
    assert 50 < ref.sum() < len(sub) - 50                  # both kinds present
    rays = inside_mask(vn, faces, pts[sub], "rays")
    assert (rays == ref).mean() > 0.99
    assert np.array_equal(st["inside"].numpy()[sub], rays)
    # what is inside is the left forearm / hand in the torso, or the torso in them
    parts = body_parts(body.lbs_weights[body.contact_vertices].numpy())[cand[sub]][ref]
    arm_or_torso = {SMPLX_INDEX[j] for j in ("left_elbow", "left_wrist", "pelvis", "spine1",
                                             "spine2", "spine3", "right_hip", "left_hip")}
    assert set(parts.tolist()) <= arm_or_torso


def test_kept_partners_equal_the_full_search(body):
    """Keeping each candidate's 16 nearest far vertices (the default) gives, on a refresh, the
    candidates, nearest partners, terms and gradient of the search over every far vertex
    within the radius, which match a brute-force search; the incidence-table normals are the
    mesh's vertex normals."""
    from sketch2pose_addon.core.contact_search import CANDIDATE_RADIUS, normals_at
    with torch.no_grad():
        v, _ = body.contact_forward(torch.zeros(1, 3), body_pose(HAND_IN_TORSO))
    kept = SelfContactLoss.for_body(body, inside="rays")
    full = SelfContactLoss.for_body(body, inside="rays", max_partners=None)
    sk, sf = kept._refresh(v[0]), full._refresh(v[0])
    assert torch.equal(sk["cand"], sf["cand"]) and len(sk["cand"]) > 200
    assert sk["nbr"].shape[1] == 16 < sf["nbr"].shape[1]
    cand = sk["cand"]
    d_kept = (v[0, cand, None] - v[0, sk["nbr"]]).norm(dim=-1)
    assert torch.all(d_kept[:, 1:] >= d_kept[:, :1])              # the nearest comes first
    # brute force over the far matrix: the nearest valid far vertex of every valid vertex
    far = body.contact_geodesic_far.clone()
    ok = body.contact_mask.bool()
    far[:, ~ok] = False
    d = torch.cdist(v[0], v[0], compute_mode="donot_use_mm_for_euclid_dist")
    d = d.masked_fill(~far, float("inf")).amin(1)
    d[~ok] = float("inf")
    assert torch.equal(torch.nonzero(d < CANDIDATE_RADIUS)[:, 0], cand)
    assert torch.allclose(d_kept[:, 0], d[cand], atol=1e-6)
    x_k, x_f = v.clone().requires_grad_(True), v.clone().requires_grad_(True)
    tk, tf = kept(x_k), full(x_f)
    for k in ("pull", "push", "align", "total"):
        assert float(tk[k].detach()) == pytest.approx(float(tf[k].detach()), rel=1e-5,
                                                      abs=1e-7), k
    assert float(tk["push"].detach()) > 0 and float(tk["align"].detach()) > 0
    tk["total"].backward()
    tf["total"].backward()
    assert torch.allclose(x_k.grad, x_f.grad, atol=1e-6)
    vn = vertex_normals(v, body.contact_faces)[0]
    assert torch.allclose(normals_at(v[0], cand, kept._vf, kept._faces_pad), vn[cand],
                          atol=1e-5)


def test_push_resolves_interpenetration(body):
    bp = body_pose(HAND_IN_TORSO).requires_grad_(True)
    loss = SelfContactLoss.for_body(body, refresh_every=5)

    def n_inside():
        with torch.no_grad():
            v, _ = body.contact_forward(torch.zeros(1, 3), bp)
        return int(loss.contact_state(v[0])["inside"].sum())
    n0 = n_inside()
    opt = torch.optim.Adam([bp], lr=0.02)
    for _ in range(20):
        opt.zero_grad()
        v, _ = body.contact_forward(torch.zeros(1, 3), bp)
        loss(v)["push"].backward()
        opt.step()
    n1 = n_inside()
    assert n0 > 100 and n1 < 0.4 * n0


def _inside_count(body, vertices, parts=(18, 20)):
    """Exact count (winding numbers) of the left forearm's and hand's vertices inside the body,
    each offset 1 mm along its normal as the terms test them."""
    labels = body_parts(body.lbs_weights[body.contact_vertices].numpy())
    idx = np.flatnonzero(np.isin(labels, parts))
    v = vertices.detach().reshape(-1, 3)
    n = vertex_normals(v[None], body.contact_faces)[0]
    pts = (v[idx] + INSIDE_OFFSET * n[idx]).numpy()
    return int(inside_mask(v.numpy(), body.contact_faces.numpy(), pts, "winding").sum())


def test_hand_push_out_pushes_only_forearms_and_hands(body):
    """``HandPushOut``: L_P alone, searched only between the forearms / hands and the rest of
    the body. The hand through the belly is seen and pushed out; the rest pose has nothing
    inside; every candidate pair has a forearm or hand vertex on one side."""
    from sketch2pose_addon.core.self_contact import PUSH_OUT_PARTS, HandPushOut
    push = HandPushOut.for_body(body)
    with torch.no_grad():
        rest, _ = body.contact_forward(torch.zeros(1, 3), torch.zeros(1, 63))
    assert not push.hands_inside(rest[0]) and float(push.push(rest)) == 0.0
    bp = body_pose(HAND_IN_TORSO).requires_grad_(True)
    with torch.no_grad():
        v0, _ = body.contact_forward(torch.zeros(1, 3), bp)
    push.reset()
    assert push.hands_inside(v0[0])
    st = push._refresh(v0[0])
    labels = body_parts(body.lbs_weights[body.contact_vertices].numpy())
    ends = np.isin(labels, PUSH_OUT_PARTS)
    assert len(st["cand"]) and (ends[st["cand"].numpy()] | ends[st["nbr"][:, 0].numpy()]).all()
    n0 = _inside_count(body, v0[0])
    opt = torch.optim.Adam([bp], lr=0.02)
    push.reset()
    for _ in range(20):
        opt.zero_grad()
        v, _ = body.contact_forward(torch.zeros(1, 3), bp)
        push.push(v).backward()
        opt.step()
    with torch.no_grad():
        v1, _ = body.contact_forward(torch.zeros(1, 3), bp)
    assert n0 > 100 and _inside_count(body, v1[0]) < 0.4 * n0


def test_a_hand_the_fit_leaves_inside_the_body_is_pushed_out(body):
    """A fit that closes no contact has no push-out, so a hand drawn over the belly can end
    inside it (here: a re-solve from a pose with the left hand 4-5 cm into the belly, its own
    joints as the drawing). With contacts on (the default) the fit runs again with the hands'
    push-out: the hand comes out, the joints still follow the drawing, and the result's
    energies say so. A fit that leaves no hand inside is the fit without the push-out."""
    from sketch2pose_addon.core import pipeline
    pose = dict(HAND_IN_TORSO, left_elbow=[0.6 * x for x in HAND_IN_TORSO["left_elbow"]])
    rough = make_rough(body, pose)
    kp = keypoints_of(rough)
    warm = {"global_orient": np.zeros(3), "body_pose": body_pose(pose)[0].numpy(),
            "camera": (rough.scale, np.zeros(2))}

    def inside(result):
        p = {k: torch.as_tensor(np.asarray(result.smplx[k], np.float32)).reshape(1, -1)
             for k in ("global_orient", "body_pose")}
        with torch.no_grad():
            v, _ = body.contact_forward(p["global_orient"], p["body_pose"])
        return _inside_count(body, v[0])

    def drawing_error(result):
        cam = result.extras["camera"]
        s, (cx, cy) = cam["metres_per_pixel"], cam["origin_px"]
        j = result.joints_3d[list(KEYPOINT_SMPLX_INDICES)]
        px = np.stack([cx + j[:, 0] / s, cy - j[:, 1] / s], 1)
        return float(np.linalg.norm(px - kp[:, :2], axis=1).mean())

    sunk = pipeline.pose_from_keypoints(kp, (W, H), pipeline.FitOptions(
        warm_start=warm, use_contacts=False))
    out = pipeline.pose_from_keypoints(kp, (W, H), pipeline.FitOptions(warm_start=warm))
    assert "push_out" not in sunk.extras["energies"] and "push_out" in out.extras["energies"]
    assert inside(sunk) > 100 and inside(out) < 0.25 * inside(sunk), (inside(sunk), inside(out))
    assert drawing_error(out) < drawing_error(sunk) + 3.0, (drawing_error(sunk),
                                                            drawing_error(out))
    free = pipeline.pose_from_keypoints(kp, (W, H), pipeline.FitOptions(use_contacts=False))
    cold = pipeline.pose_from_keypoints(kp, (W, H), pipeline.FitOptions())
    assert inside(cold) == 0 and "push_out" not in cold.extras["energies"]
    np.testing.assert_allclose(cold.smplx["body_pose"], free.smplx["body_pose"], atol=1e-5)


def test_body_parts_labels(body):
    parts = body_parts(body.lbs_weights[body.contact_vertices].numpy())
    assert parts.min() >= 0 and parts.max() <= 21
    V = body.contact_template.numpy()
    tip = np.argmax(V[:, 0])                               # left fingertip in the T-pose
    assert parts[tip] == SMPLX_INDEX["left_wrist"]


# ----------------------------------------------------------------------------- whole fit
def test_fit_with_a_contact_heatmap_keeps_the_hand_on_the_knee(body, knee_case):
    """The pipeline's final fit with the contact terms (the networks' heatmap path): the drawn
    self-contact is listed in the result, its energy is in the fit, and the fitted hand's
    surface touches the knee's (the drawn contact holds in 3D)."""
    from scipy.spatial import cKDTree

    from sketch2pose_addon.core import pipeline
    from sketch2pose_addon.core.joint_names import SMPLX_JOINT_NAMES
    _, kp, hm, _ = knee_case
    with_hm = pipeline.pose_from_keypoints(kp, (W, H), pipeline.FitOptions(), contacts_heatmap=hm)
    assert len(with_hm.contacts) == 1
    assert {"left_wrist", "right_knee"} <= set(with_hm.contacts[0].bones)
    assert "contacts" in with_hm.extras["energies"]
    off = pipeline.pose_from_keypoints(kp, (W, H), pipeline.FitOptions(use_contacts=False),
                                       contacts_heatmap=hm)
    assert off.contacts == [] and "contacts" not in off.extras["energies"]
    owner = body.lbs_weights.detach().numpy().argmax(1)
    fingers = ("index", "middle", "ring", "pinky", "thumb")
    hand = np.isin(owner, [i for i, n in enumerate(SMPLX_JOINT_NAMES) if n == "left_wrist"
                           or (n.startswith("left_") and any(f in n for f in fingers))])
    leg = np.isin(owner, [SMPLX_INDEX["right_knee"], SMPLX_INDEX["right_hip"]])
    p = {k: torch.as_tensor(v)[None] for k, v in with_hm.smplx.items()}
    with torch.no_grad():
        v = body.forward(**p)[0][0].numpy()
    gap = cKDTree(v[leg]).query(v[hand])[0].min()
    assert gap < 0.01, f"hand to knee surface: {gap * 1000:.0f} mm"
    # the result reports the two touching parts and the final gap (contact mesh), also in JSON
    c = with_hm.contacts[0]
    assert "left_wrist" in c.regions and set(c.regions) & {"right_knee", "right_hip"}, c.regions
    assert 0.0 <= c.gap_m < 0.02 and abs(c.gap_m - gap) < 0.01, (c.gap_m, gap)
    js = with_hm.to_json_dict()["contacts"][0]
    assert js["regions"] == c.regions and js["gap_m"] == pytest.approx(c.gap_m, abs=1e-4)
    assert {"bones", "points"} <= set(js)
    # every region the heatmap gave is listed: the kept one with the gap the rough fit left
    # (the final fit closed it), the off-figure blob dropped with its reason
    det = with_hm.extras["contacts_detected"]
    kept = [d for d in det if d["kept"]]
    assert len(kept) == 1 and kept[0]["bones"] == list(c.bones)
    assert kept[0]["rough_gap_m"] >= c.gap_m - 1e-3
    assert [d["reason"] for d in det if not d["kept"]] == ["touches no drawn bone"]


def test_releasing_a_contact_fits_as_if_it_had_not_been_found(body):
    """A contact the drawing does not show (the left hand held 17 cm in front of the chest, a
    heatmap blob over it) pulls the hand onto the body; releasing it (the sidebar's X, one
    click) fits again without it: the hand ends where the fit without contacts puts it, the
    facing stays, and the result says what was let go."""
    from sketch2pose_addon.core import corrections, pipeline
    from sketch2pose_addon.core.preview import closest_between_parts, posed_vertices
    rough = make_rough(body, HAND_BEFORE_CHEST)
    kp = keypoints_of(rough)
    hm = blob(kp[KEYPOINT_INDEX["left_wrist"], :2] + [0.0, 4.0], 8.0)
    pulled = pipeline.pose_from_keypoints(kp, (W, H), pipeline.FitOptions(), contacts_heatmap=hm)
    free = pipeline.pose_from_keypoints(kp, (W, H), pipeline.FitOptions(use_contacts=False))
    assert len(pulled.contacts) == 1
    parts = pulled.contacts[0].regions
    assert "left_wrist" in parts

    def gap(result):
        v, _, labels = posed_vertices(result, body)
        return closest_between_parts(v, labels, *parts)[0]

    assert gap(pulled) < 0.02 and gap(free) > 0.10, (gap(pulled), gap(free))
    released = corrections.release_contact(pulled, 0, pipeline.FitOptions())
    assert released.contacts == [] and "contacts" not in released.extras["energies"]
    assert released.extras["released_contacts"] == [
        {"bones": list(pulled.contacts[0].bones), "regions": parts}]
    assert released.extras["facing"]["value"] == pulled.extras["facing"]["value"]
    assert abs(gap(released) - gap(free)) < 0.02, (gap(released), gap(free))
    with pytest.raises(InputError, match="no contact 1 to release: the result has 1"):
        corrections.release_contact(pulled, 1)


def test_an_unsure_contact_is_suggested_and_closed_in_one_click(body):
    """A contact region whose heatmap peak is under ``contacts.SURE`` (0.6 here: the left hand
    held 17 cm in front of the chest) is not closed: the hand stays where the drawing alone
    puts it, and the result suggests the contact (``extras.contacts_suggested``, with its
    peak). The suggestion lives through a result file and a depth flip; accepting it (the
    Contacts box's check mark, one click) closes it; releasing it then lets it go for good.
    ``contact_sure=0`` (``--all-contacts``) closes it at once."""
    from sketch2pose_addon.core import contacts, corrections, pipeline
    from sketch2pose_addon.core.preview import (closest_between_parts, posed_vertices,
                                                suggestion_label)
    from sketch2pose_addon.core.result import (result_from_text, result_to_text,
                                               suggested_contacts)
    assert contacts.SURE > 0.6
    kp = keypoints_of(make_rough(body, HAND_BEFORE_CHEST))
    hm = 0.6 * blob(kp[KEYPOINT_INDEX["left_wrist"], :2] + [0.0, 4.0], 8.0)

    def gap(result):
        v, _, labels = posed_vertices(result, body)
        return closest_between_parts(v, labels, "left_wrist", "spine3")[0]

    unsure = pipeline.pose_from_keypoints(kp, (W, H), pipeline.FitOptions(), contacts_heatmap=hm)
    assert unsure.contacts == [] and "contacts" not in unsure.extras["energies"]
    (s,) = suggested_contacts(unsure)
    assert "left_wrist" in s.bones and s.confidence == pytest.approx(0.6, abs=0.01)
    assert suggestion_label(s).startswith("maybe left_wrist") and "60 %" in suggestion_label(s)
    assert [d.get("suggested") for d in unsure.extras["contacts_detected"]] == [True]
    assert gap(unsure) > 0.10, gap(unsure)
    again = result_from_text(result_to_text(unsure))
    assert [c.bones for c in suggested_contacts(again)] == [s.bones]
    flipped = corrections.flip_depth(again, "right_knee", pipeline.FitOptions())
    assert flipped.contacts == [] and len(suggested_contacts(flipped)) == 1
    closed = corrections.accept_contact(again, 0, pipeline.FitOptions())
    (c,) = closed.contacts
    assert suggested_contacts(closed) == [] and c.confidence == pytest.approx(s.confidence)
    assert gap(closed) < 0.02 and c.gap_m < 0.02, (gap(closed), c.gap_m)
    with pytest.raises(InputError, match="no suggested contact 0 to close: the result has 0"):
        corrections.accept_contact(closed, 0)
    released = corrections.release_contact(closed, 0, pipeline.FitOptions())
    assert released.contacts == [] and suggested_contacts(released) == []
    assert gap(released) > 0.10
    every = pipeline.pose_from_keypoints(kp, (W, H), pipeline.FitOptions(contact_sure=0.0),
                                         contacts_heatmap=hm)
    assert len(every.contacts) == 1 and suggested_contacts(every) == []
    assert every.contacts[0].gap_m < 0.02 and gap(every) < 0.03, (every.contacts[0].gap_m,
                                                                  gap(every))


def test_a_hand_put_on_a_part_is_closed_kept_through_a_flip_and_released(body):
    """The artist's own contact (the Contacts box's Touch): with no heatmap at all, the left
    hand 42 cm from the hips is closed onto them; the result lists it (``touch``), a result
    file keeps it, a depth flip keeps it, releasing it lets the hand go back; a hand on its own
    arm, an unknown part and the same touch twice are refused."""
    from sketch2pose_addon.core import corrections, pipeline
    from sketch2pose_addon.core.preview import closest_between_parts, posed_vertices
    from sketch2pose_addon.core.result import result_from_text, result_to_text
    kp = keypoints_of(make_rough(body, HAND_BEFORE_CHEST))
    free = pipeline.pose_from_keypoints(kp, (W, H), pipeline.FitOptions())

    def gap(result):
        v, _, labels = posed_vertices(result, body)
        return closest_between_parts(v, labels, "left_wrist", "pelvis")[0]

    assert free.contacts == [] and gap(free) > 0.3
    touched = corrections.add_contact(free, "left", "pelvis", pipeline.FitOptions())
    (c,) = touched.contacts
    assert c.touch == ["left", "pelvis"] and set(c.regions) == {"left_wrist", "pelvis"}
    assert gap(touched) < 0.02 and abs(c.gap_m - gap(touched)) < 0.01, (gap(touched), c.gap_m)
    assert len(c.points) >= 3                         # drawn where the two spots are
    again = result_from_text(result_to_text(touched))
    assert again.contacts[0].touch == ["left", "pelvis"]
    flipped = corrections.flip_depth(again, "right_knee", pipeline.FitOptions())
    assert [k.touch for k in flipped.contacts] == [["left", "pelvis"]] and gap(flipped) < 0.03
    released = corrections.release_contact(again, 0, pipeline.FitOptions())
    assert released.contacts == [] and gap(released) > 0.3
    for hand, part, why in (("left", "left_elbow", "cannot touch its own arm"),
                            ("left", "tail", "unknown body part 'tail'"),
                            ("left", "pelvis", "already on the hips")):
        with pytest.raises(InputError, match=why):
            corrections.add_contact(touched, hand, part)
