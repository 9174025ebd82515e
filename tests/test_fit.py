"""Pose core: foreshortening, the energy terms, and fits that recover known poses."""
import math
import threading

import numpy as np
import pytest
import torch

from sketch2pose_addon.core import losses, options, pipeline
from sketch2pose_addon.core.errors import Cancelled, InputError
from sketch2pose_addon.core.foreshortening import (LOWER_MASK, UPPER_MASK, bone_screen_angles,
                                                   target_foreshortening, transform_angle)
from sketch2pose_addon.core.joint_names import KEYPOINT_INDEX, KEYPOINT_SMPLX_INDICES, SKETCH_BONES
from sketch2pose_addon.core.rough_fit import body_joints

torch.set_num_threads(1)
IMAGE = (512, 512)
PX_PER_M = 230.0


# ----------------------------------------------------------------------------- foreshortening
def test_foreshortening_function_values():
    beta = np.linspace(0, np.pi / 2, 200)
    f = transform_angle(beta)
    assert transform_angle(0.0) == 0.0
    assert np.all(np.diff(f) > 0), "f must be monotone"
    assert np.all(f >= 0) and np.all(f <= beta + 1e-12), "0 <= f(beta) <= beta"
    # f(beta) = (pi/2) g(2 beta / pi), g(x) = 1.2121 x^3 - 1.1055 x^2 + 0.7879 x
    assert transform_angle(np.pi / 2) == pytest.approx(np.pi / 2 * 0.8945, abs=1e-6)
    assert transform_angle(np.pi / 4) == pytest.approx(np.pi / 2 * 0.2690875, abs=1e-6)
    # the paper's printed coefficients a, b, c are these divided by pi/2 (in beta^n units)
    b = 0.7
    printed = 0.312 * b ** 3 - 0.448 * b ** 2 + 0.503 * b
    assert transform_angle(b) / (np.pi / 2) == pytest.approx(printed, abs=2e-3)


def test_target_foreshortening_subtracts_the_minimum_per_half():
    # every bone leans 20 deg into the screen, one upper-body bone 50 deg
    bones = np.zeros((len(SKETCH_BONES), 3))
    lean = np.radians(20)
    bones[:] = [np.cos(lean), 0.0, np.sin(lean)]
    i = SKETCH_BONES.index(("left_elbow", "left_wrist"))
    bones[i] = [np.cos(np.radians(50)), 0.0, np.sin(np.radians(50))]
    assert bone_screen_angles(bones)[i] == pytest.approx(np.radians(50))
    phi = target_foreshortening(bones)
    others = np.ones(len(bones), bool)
    others[i] = False
    assert np.allclose(phi[others], 1.0), "the common lean is taken out in both halves"
    assert phi[i] == pytest.approx(np.cos(transform_angle(np.radians(30))))
    assert UPPER_MASK.sum() + LOWER_MASK.sum() == len(SKETCH_BONES)
    # undrawn bones do not set the minimum
    valid = np.ones(len(bones), bool)
    j = SKETCH_BONES.index(("spine", "neck"))
    bones[j] = [1.0, 0.0, 0.0]                    # parallel to the screen, but not drawn
    valid[j] = False
    phi2 = target_foreshortening(bones, valid)
    assert np.allclose(phi2[others & valid], 1.0) and phi2[j] == 1.0


# ----------------------------------------------------------------------------- losses
def _bones(seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(1, len(SKETCH_BONES), 3, generator=g)


def test_reprojection_loss_zero_at_ideal_and_drops_missing_joints():
    target = torch.rand(18, 2) * 100
    w = torch.ones(18)
    assert losses.reprojection_loss(target[None], target, w).item() == 0.0
    moved = target.clone()
    moved[3] += 5.0
    assert losses.reprojection_loss(moved[None], target, w).item() == pytest.approx(50.0)
    w[3] = 0.0                                     # that joint is not drawn
    assert losses.reprojection_loss(moved[None], target, w).item() == 0.0


def test_parallel_loss_zero_for_parallel_bones_any_length():
    b3 = _bones()
    drawn = b3[0, :, :2].numpy() * 3.7             # same directions, other lengths
    valid = np.ones(len(SKETCH_BONES), bool)
    assert losses.parallel_loss(b3[..., :2], drawn, valid).item() == pytest.approx(0, abs=1e-9)
    rot = torch.tensor([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]])
    turned = b3[..., :2] @ rot.T
    e = losses.parallel_loss(turned, drawn, valid).item()
    assert e == pytest.approx(len(SKETCH_BONES) * math.sin(0.3) ** 2, rel=1e-4)
    valid[:] = False
    assert losses.parallel_loss(turned, drawn, valid).item() == 0.0


def test_foreshortening_loss_zero_at_target_length():
    b2 = _bones()[..., :2]
    n = len(SKETCH_BONES)
    lengths = np.full(n, 0.3)
    phi = b2[0].norm(dim=-1).numpy() / 0.3
    valid = np.ones(n, bool)
    assert losses.foreshortening_loss(b2, lengths, phi, valid).item() == pytest.approx(0, abs=1e-8)
    assert losses.foreshortening_loss(b2 * 1.2, lengths, phi, valid).item() > 1e-3


def test_regularity_zero_when_parallel_and_positive_otherwise():
    n = len(SKETCH_BONES)
    la = SKETCH_BONES.index(("left_elbow", "left_wrist"))
    ra = SKETCH_BONES.index(("right_elbow", "right_wrist"))
    foot = SKETCH_BONES.index(("left_ankle", "left_toe"))
    drawn = np.tile([[0.0, 1.0]], (n, 1)) + np.arange(n)[:, None] * [0.5, 0.0]   # all distinct
    drawn[la] = [1.0, 0.1]
    drawn[ra] = [-1.0, -0.12]                     # anti-parallel forearms: within 17 deg
    drawn[foot] = [1.0, 0.05]                      # a flat foot
    pairs, signs, feet = losses.regularity_targets(drawn, np.ones(n, bool), scope="all")
    assert (la, ra) in [tuple(p) for p in pairs.tolist()]
    assert foot in feet.tolist()
    assert signs[[tuple(p) for p in pairs.tolist()].index((la, ra))] == -1
    b3 = torch.zeros(1, n, 3)
    b3[..., 0] = 1.0
    b3[0, la] = torch.tensor([0.3, 0.0, 0.9])
    b3[0, ra] = -b3[0, la] * 2.0                    # parallel (opposite), other length
    one = lambda p, s, f: losses.regularity_loss(b3, p, s, f).item()
    sel = [[tuple(p) for p in pairs.tolist()].index((la, ra))]
    assert one(pairs[sel], signs[sel], feet) == pytest.approx(0, abs=1e-9)
    b3[0, ra] = torch.tensor([-0.3, 0.5, -0.9])
    assert one(pairs[sel], signs[sel], feet) > 0.05
    b3[0, foot] = torch.tensor([0.8, 0.6, 0.0])     # foot tilted off the floor
    assert one(pairs[:0], signs[:0], feet) == pytest.approx(0.36, rel=1e-4)


def test_missing_spine_is_bridged_to_the_nearest_drawn_joint():
    vis = np.ones(18, bool)
    vis[KEYPOINT_INDEX["spine"]] = False
    parents, valid = losses.drawn_bones(vis)
    i = SKETCH_BONES.index(("spine", "neck"))
    assert valid[i] and parents[i] == KEYPOINT_INDEX["pelvis"]
    assert not valid[SKETCH_BONES.index(("pelvis", "spine"))]


# ----------------------------------------------------------------------------- fits
def _test_pose():
    """A hand-written pose (not from CMU): a lunge with the left arm raised forward, the
    right forearm bent across, the torso turned, seen from 30 deg right and a little above."""
    bp = torch.zeros(1, 63)
    j = lambda name: (pipeline_joint_index(name) - 1) * 3
    bp[0, j("left_hip"):j("left_hip") + 3] = torch.tensor([-0.9, 0.0, 0.1])
    bp[0, j("left_knee")] = 1.1
    bp[0, j("right_hip"):j("right_hip") + 3] = torch.tensor([0.35, 0.0, -0.1])
    bp[0, j("right_knee")] = 0.4
    bp[0, j("spine2") + 1] = 0.35
    bp[0, j("left_shoulder"):j("left_shoulder") + 3] = torch.tensor([0.0, -0.9, 0.9])
    bp[0, j("right_shoulder"):j("right_shoulder") + 3] = torch.tensor([0.0, 0.3, 1.1])
    bp[0, j("right_elbow") + 1] = 1.6
    go = torch.tensor([[0.25, 0.55, 0.0]])
    return go, bp


def pipeline_joint_index(name):
    from sketch2pose_addon.core.joint_names import SMPLX_INDEX
    return SMPLX_INDEX[name]


def _project(j):
    kp = np.ones((18, 3))
    kp[:, 0] = IMAGE[0] / 2 + j[:, 0] * PX_PER_M
    kp[:, 1] = IMAGE[1] / 2 - j[:, 1] * PX_PER_M
    return kp


def _bone_error_deg(pred, gt):
    pa = [KEYPOINT_INDEX[a] for a, _ in SKETCH_BONES]
    ch = [KEYPOINT_INDEX[b] for _, b in SKETCH_BONES]
    a, b = pred[ch] - pred[pa], gt[ch] - gt[pa]
    c = (a * b).sum(-1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))).mean())


@pytest.fixture(scope="module")
def known_pose():
    body = pipeline.get_body()
    go, bp = _test_pose()
    with torch.no_grad():
        gt = body_joints(body, go, bp)[0, list(KEYPOINT_SMPLX_INDICES)].numpy()
    return gt - gt[KEYPOINT_INDEX["pelvis"]], _project(gt - gt[KEYPOINT_INDEX["pelvis"]])


# Measured (free body, installed lifter and prior): reprojection 12.7 deg, full 8.9 deg mean
# bone-direction error on this pose (the lifter's own guess 9.4; a T-pose 45); the thresholds
# leave margin.
@pytest.mark.parametrize("mode,limit", [("reprojection", 20.0), ("sketch2pose", 14.0)])
def test_fit_recovers_a_known_pose(known_pose, mode, limit):
    gt, kp = known_pose
    r = pipeline.pose_from_keypoints(kp, IMAGE, pipeline.FitOptions(mode=mode))
    pred = r.joints_3d[list(KEYPOINT_SMPLX_INDICES)]
    err = _bone_error_deg(pred, gt)
    assert err < limit, f"{mode}: mean bone-direction error {err:.1f} deg"
    # the fitted skeleton lands on the drawing through the reported camera
    cam = r.extras["camera"]
    s, (cx, cy) = cam["metres_per_pixel"], cam["origin_px"]
    px = np.stack([cx + pred[:, 0] / s, cy - pred[:, 1] / s], -1)
    assert np.median(np.linalg.norm(px - kp[:, :2], axis=1)) < 0.06 * PX_PER_M * 1.7
    assert np.allclose(r.smplx["betas"], 0) and r.smplx["body_pose"].shape == (63,)
    # joints_3d is the body's forward pass of the returned parameters
    body = pipeline.get_body()
    p = {k: torch.tensor(v)[None] for k, v in r.smplx.items()}
    with torch.no_grad():
        _, j = body.forward(p["global_orient"], p["body_pose"], transl=p["transl"],
                            return_verts=False)
    assert np.allclose(j[0].numpy(), r.joints_3d, atol=1e-4)


def test_missing_joints_are_dropped(known_pose):
    gt, kp = known_pose
    kp = kp.copy()
    for name in ("spine", "left_toe", "right_toe"):
        kp[KEYPOINT_INDEX[name]] = [0.0, 0.0, 0.0]        # not drawn (and a bogus position)
    r = pipeline.pose_from_keypoints(kp, IMAGE, pipeline.FitOptions(final_iterations=30))
    pred = r.joints_3d[list(KEYPOINT_SMPLX_INDICES)]
    assert _bone_error_deg(pred, gt) < 30.0
    assert np.isfinite(r.joints_3d).all()


def test_unsure_joints_are_not_fitted(known_pose):
    # a wrist the network is unsure of, put far off: fitted as not drawn, reported as detected
    gt, kp = known_pose
    kp = kp.copy()
    w = KEYPOINT_INDEX["right_wrist"]
    kp[w] = [kp[w, 0] + 150.0, kp[w, 1] - 150.0, 0.5 * pipeline.MIN_CONFIDENCE]
    opt = pipeline.FitOptions(final_iterations=30)
    r = pipeline.pose_from_keypoints(kp, IMAGE, opt)
    assert r.extras["joints_not_fitted"] == ["right_wrist"]
    assert r.keypoints[w, 2] == pytest.approx(0.5 * pipeline.MIN_CONFIDENCE)
    kp[w, 2] = 1.0                                         # the same point, sure: it pulls
    r_sure = pipeline.pose_from_keypoints(kp, IMAGE, opt)
    assert r_sure.extras["joints_not_fitted"] == []
    err = {k: _bone_error_deg(x.joints_3d[list(KEYPOINT_SMPLX_INDICES)], gt) for k, x in (("unsure", r), ("sure", r_sure))}
    assert err["unsure"] < err["sure"], err


def test_every_term_can_be_switched_off(known_pose):
    _, kp = known_pose
    opt = pipeline.FitOptions(use_parallel=False, use_foreshortening=False,
                              use_regularity=False, use_naturalness=False, use_contacts=False,
                              rough_iterations=20, final_iterations=5)
    r = pipeline.pose_from_keypoints(kp, IMAGE, opt)
    assert set(r.extras["energies"]) <= {"rough_e2d", "regularity_pairs", "flat_feet"}
    r = pipeline.pose_from_keypoints(kp, IMAGE, pipeline.FitOptions(
        use_regularity=False, rough_iterations=20, final_iterations=5))
    assert {"parallel", "foreshortening"} <= set(r.extras["energies"])
    assert "regularity" not in r.extras["energies"]
    # without the learned lifter: T-pose starts and the paper's cubic foreshortening
    r = pipeline.pose_from_keypoints(kp, IMAGE, pipeline.FitOptions(
        use_lifter=False, rough_iterations=20, final_iterations=5))
    assert r.extras["foreshortening"] == "paper" and r.extras["naturalness"] == "pose prior"


def test_progress_and_cancel(known_pose):
    _, kp = known_pose
    seen = []
    pipeline.pose_from_keypoints(kp, IMAGE, pipeline.FitOptions(rough_iterations=20,
                                                                final_iterations=10),
                                 progress=lambda s, f: seen.append((s, f)))
    fr = [f for _, f in seen]
    assert fr == sorted(fr) and fr[-1] == 1.0 and {"rough fit", "final fit"} <= {s for s, _ in seen}
    cancel = threading.Event()
    cancel.set()
    with pytest.raises(Cancelled):
        pipeline.pose_from_keypoints(kp, IMAGE, cancel=cancel)


def test_contact_skin_equals_the_contact_mesh_forward():
    """The final fit's contact-mesh skinning by the 22 body joints (hand, jaw and eye weights
    on their body ancestor) is the body's contact_forward, joints those of body_joints."""
    from sketch2pose_addon.core.final_fit import ContactSkin
    body = pipeline.get_body()
    g = torch.Generator().manual_seed(0)
    go, bp = 0.6 * torch.randn(2, 3, generator=g), 0.5 * torch.randn(2, 63, generator=g)
    transl = torch.randn(2, 3, generator=g)
    v_ref, j_ref = body.contact_forward(go, bp, transl=transl)
    v, j = ContactSkin(body)(go, bp.requires_grad_(True), transl)
    assert v.shape == v_ref.shape and torch.allclose(v, v_ref, atol=1e-5)
    assert torch.allclose(j, j_ref[:, :22], atol=1e-6)
    assert torch.allclose(j, body_joints(body, go, bp, transl), atol=1e-6)
    v.sum().backward()
    assert bp.grad.abs().sum() > 0


def test_bad_keypoints_raise_input_error():
    kp = np.ones((18, 3)) * 10
    with pytest.raises(InputError, match="shape"):
        pipeline.pose_from_keypoints(kp[:17], IMAGE)
    bad = np.random.default_rng(0).uniform(0, 300, (18, 3))
    bad[2, 0] = np.nan
    with pytest.raises(InputError, match="not finite.*spine"):
        pipeline.pose_from_keypoints(bad, IMAGE)
    few = np.random.default_rng(0).uniform(0, 300, (18, 3))
    few[3:, 2] = 0
    with pytest.raises(InputError, match="only 3 of 18"):
        pipeline.pose_from_keypoints(few, IMAGE)
    with pytest.raises(InputError, match="mode"):
        pipeline.pose_from_keypoints(np.ones((18, 3)), IMAGE, pipeline.FitOptions(mode="x"))


# ----------------------------------------------------------------------------- detected joints
def test_parallel_weights_trust_long_confident_bones():
    kp = np.zeros((18, 3))
    kp[:, 2] = 1.0
    rng = np.random.default_rng(3)
    kp[:, :2] = rng.uniform(0, 400, (18, 2))
    parents, valid = losses.drawn_bones(kp[:, 2] > 0)
    assert np.allclose(losses.parallel_weights(kp, parents, valid), valid)   # exact joints
    w = losses.parallel_weights(kp, parents, valid, noise=0.06)
    length = np.linalg.norm(kp[[KEYPOINT_INDEX[b] for _, b in SKETCH_BONES], :2]
                            - kp[parents, :2], axis=1)
    order = np.argsort(length)
    assert np.all(np.diff(w[order]) >= -1e-12), "longer drawn bones weigh more"
    assert 0 < w.min() and w.max() < 1
    kp[KEYPOINT_INDEX["left_wrist"], 2] = 0.3                # an unsure wrist
    w2 = losses.parallel_weights(kp, parents, valid, noise=0.06)
    i = SKETCH_BONES.index(("left_elbow", "left_wrist"))
    assert w2[i] == pytest.approx(0.3 * w[i]) and np.allclose(np.delete(w2, i), np.delete(w, i))


def test_robust_parallel_loss_is_bounded():
    drawn = np.tile([[1.0, 0.0]], (len(SKETCH_BONES), 1))
    valid = np.ones(len(SKETCH_BONES), bool)
    e = []
    for deg in (2.0, 10.0, 60.0, 90.0):
        a = math.radians(deg)
        b = torch.tensor([[math.cos(a), math.sin(a)]]).repeat(len(SKETCH_BONES), 1)[None]
        e.append(losses.parallel_loss(b, drawn, valid, robust=0.2).item() / len(SKETCH_BONES))
    assert e[0] == pytest.approx(math.sin(math.radians(2)) ** 2, rel=0.05)   # L2 near the line
    assert e == sorted(e) and e[-1] < 0.2 ** 2                             # bounded by tau^2


def test_depth_angle_loss_holds_bones_in_the_picture_plane():
    b = torch.zeros(1, len(SKETCH_BONES), 3)
    b[..., 1] = 1.0
    w = np.zeros(len(SKETCH_BONES))
    w[:3] = 1.0
    sin_t = np.zeros(len(SKETCH_BONES))
    assert losses.depth_angle_loss(b, sin_t, w).item() == pytest.approx(0, abs=1e-8)
    b[0, 1] = torch.tensor([0.0, math.cos(0.1), math.sin(0.1)])           # 0.1 rad into depth
    assert losses.depth_angle_loss(b, sin_t, w).item() == pytest.approx(math.sin(0.1) ** 2,
                                                                         rel=1e-3)
    sin_t[1] = math.sin(0.1)                                               # that lean is drawn
    assert losses.depth_angle_loss(b, sin_t, w).item() == pytest.approx(0, abs=1e-6)


def test_shown_foreshortening_reads_proportions_not_depth():
    from sketch2pose_addon.core.foreshortening import (HEAD_BONES, TORSO_BONES,
                                                       shown_foreshortening)
    model = np.full(len(SKETCH_BONES), 0.3)
    drawn = model * 200.0                     # 200 px per metre, all in the picture plane
    valid = np.ones(len(SKETCH_BONES), bool)
    legs = [SKETCH_BONES.index(b) for b in (("left_hip", "left_knee"), ("left_knee", "left_ankle"),
                                            ("right_hip", "right_knee"),
                                            ("right_knee", "right_ankle"))]
    drawn[legs] *= 0.6                        # a cartoon's short legs: not the scale
    drawn[HEAD_BONES[0]] *= 3.0               # and a big head: in the picture plane
    phi = shown_foreshortening(drawn, model, valid, TORSO_BONES + HEAD_BONES)
    assert phi[HEAD_BONES[0]] == 1.0 and np.all(phi[list(TORSO_BONES)] == 1.0)
    drawn = model * 200.0
    drawn[list(TORSO_BONES)] *= 0.5           # a torso drawn half as long: it leans
    drawn[HEAD_BONES[0]] *= 3.0
    phi = shown_foreshortening(drawn, model, valid, TORSO_BONES + HEAD_BONES)
    assert np.allclose(phi[list(TORSO_BONES)], 0.5) and phi[HEAD_BONES[0]] == 1.0
    drawn[HEAD_BONES[0]] /= 2.0               # a head a little big: realistic proportions,
    phi = shown_foreshortening(drawn, model, valid, TORSO_BONES + HEAD_BONES)
    assert np.all(phi == 0)                   # the lifter reads the depth
    assert np.all(np.delete(phi, TORSO_BONES + HEAD_BONES) == 0)


def _char1_joints():
    import json
    from pathlib import Path
    from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES
    ann = json.loads((Path(pipeline.__file__).parents[1] / "examples" /
                      "char1.annotation.json").read_text())["keypoints"]
    return np.array([list(ann[n]) + [1.0] if n in ann and not n.endswith("_toe") else [0, 0, 0]
                     for n in KEYPOINT_NAMES], float)


# Measured: torso lean -0.4 deg, head pitch -0.3 deg (before the proportion rule: -21.7 and
# -33.4, the figure leaning back with the head thrown back).
def test_cartoon_example_stands_upright():
    from sketch2pose_addon.core.joint_names import SMPLX_INDEX
    r = pipeline.pose_from_keypoints(_char1_joints(), (508, 602), pipeline.FitOptions())
    J = r.joints_3d
    t = J[SMPLX_INDEX["neck"]] - J[SMPLX_INDEX["pelvis"]]
    h = J[SMPLX_INDEX["head"]] - J[SMPLX_INDEX["neck"]]
    lean = math.degrees(math.atan2(t[2], t[1]))          # side view: + toward the viewer
    pitch = math.degrees(math.atan2(h[2], h[1]))
    assert abs(lean) < 5.0 and abs(pitch) < 10.0, (lean, pitch)


def test_rough_fit_runs_the_iterations_the_mode_asks_for(known_pose, monkeypatch):
    """quality fast: its own rough count; --mode reprojection (Eq. 1 alone): the longer
    REPROJECTION_ITERATIONS; an explicit count in reprojection: rough + final, as asked."""
    _, kp = known_pose
    counts = []
    real = pipeline.rough_fit

    def counting(*a, iterations, **kw):
        counts.append(iterations)
        return real(*a, iterations=iterations, **kw)

    monkeypatch.setattr(pipeline, "rough_fit", counting)
    no_contacts = dict(use_contacts=False)
    pipeline.pose_from_keypoints(kp, IMAGE, pipeline.FitOptions(final_iterations=5, **no_contacts))
    assert counts == [options.QUALITY["fast"]["rough_iterations"]]
    counts.clear()
    pipeline.pose_from_keypoints(kp, IMAGE, pipeline.FitOptions(mode="reprojection", **no_contacts))
    assert counts == [options.REPROJECTION_ITERATIONS]
    counts.clear()
    pipeline.pose_from_keypoints(kp, IMAGE, pipeline.FitOptions(
        mode="reprojection", rough_iterations=20, final_iterations=10, **no_contacts))
    assert counts == [30]


def test_fit_options_take_their_defaults_once():
    """A field left out takes the quality preset's (or the warm start's) value when the options
    are made; after that no field says "look elsewhere", and a copy keeps what was resolved."""
    import dataclasses

    from sketch2pose_addon.core.contacts import SURE
    paper = options.FitOptions(quality="paper")
    assert (paper.rough_iterations, paper.final_iterations, paper.eft, paper.foreshortening) == (
        150, 60, True, "paper")
    fast = options.FitOptions()
    assert (fast.rough_iterations, fast.eft, fast.foreshortening, fast.contact_sure,
            fast.keypoint_noise) == (90, False, "lifter", SURE, 0.0)
    assert options.FitOptions(eft=False, quality="paper").eft is False
    assert options.FitOptions(mode="reprojection").iterations() == (
        options.REPROJECTION_ITERATIONS, 60)
    assert options.FitOptions(warm_start={}).rough_iterations == options.WARM_ROUGH_ITERATIONS
    again = dataclasses.replace(options.FitOptions(mode="reprojection"), lambda_f=3.0)
    assert again.iterations() == (options.REPROJECTION_ITERATIONS, 60)
    assert not hasattr(fast, "extras")
    with pytest.raises(InputError, match="foreshortening"):
        options.FitOptions(foreshortening="cubic").check()


def test_the_worker_calls_refuse_an_unknown_option():
    """The panel's options reach the fit by name: a key that is no option is an error, not
    dropped."""
    from sketch2pose_addon import calls
    assert calls.fit_options({"quality": "paper"}).eft is True
    with pytest.raises(InputError, match="'colour'"):
        calls.fit_options({"quality": "paper", "colour": "red"})

