"""Natural poses: the 2D->3D lifter, the pose prior, joint limits, keypoint normalisation.

Test poses are written by hand (SMPL-X axis-angle), not taken from the mocap data.
"""
import copy
import math

import numpy as np
import pytest
import torch

from sketch2pose_addon.core import lbs
from sketch2pose_addon.core import prior as P
from sketch2pose_addon.core.body_model import load_body
from sketch2pose_addon.core.joint_names import SKETCH_BONE_INDICES, SMPLX_INDEX

torch.set_num_threads(1)

# Hand-written natural poses: {joint: axis-angle}. Signs (body frame, left side): hip -x =
# flexion, knee +x = flexion, shoulder +z = raise, elbow -y = flexion; right side mirrored.
NATURAL = {
    "stand_arms_down": {"left_shoulder": (0, 0, -1.2), "right_shoulder": (0, 0, 1.2),
                        "left_elbow": (0, -0.2, 0), "right_elbow": (0, 0.2, 0)},
    "walk": {"left_hip": (-0.45, 0, 0), "right_hip": (0.3, 0, 0), "left_knee": (0.25, 0, 0),
             "right_knee": (0.6, 0, 0), "left_shoulder": (0, 0.3, -1.25),
             "right_shoulder": (0, 0.3, 1.25), "left_elbow": (0, -0.4, 0),
             "right_elbow": (0, 0.4, 0)},
    "wave": {"left_shoulder": (0, 0, -1.2), "right_shoulder": (0, 0, -0.8),
             "right_elbow": (0, 1.4, 0), "spine2": (0, 0, 0.1), "neck": (0.1, 0, 0)},
    "sit": {"left_hip": (-1.5, 0, 0.1), "right_hip": (-1.5, 0, -0.1), "left_knee": (1.5, 0, 0),
            "right_knee": (1.5, 0, 0), "left_shoulder": (0, -0.6, -1.0),
            "right_shoulder": (0, 0.6, 1.0), "left_elbow": (0, -0.8, 0),
            "right_elbow": (0, 0.8, 0)},
    "kick": {"left_hip": (-1.1, 0, 0.1), "left_knee": (0.3, 0, 0), "right_knee": (0.15, 0, 0),
             "left_shoulder": (0, -0.5, -0.6), "right_shoulder": (0, 0.5, 0.6),
             "spine1": (-0.1, 0, 0), "spine3": (-0.1, 0, 0)},
}


def body_pose(spec):
    bp = torch.zeros(21, 3)
    for name, aa in spec.items():
        bp[SMPLX_INDEX[name] - 1] = torch.tensor(aa, dtype=torch.float32)
    return bp.reshape(63)


@pytest.fixture(scope="module")
def body():
    return load_body()


@pytest.fixture(scope="module")
def lifter():
    return P.load_lifter()


@pytest.fixture(scope="module")
def pose_prior():
    return P.load_prior()


def yaw(a):
    return torch.tensor([0.0, a, 0.0])


def skeleton_joints(body, global_orient, bp):
    """22 body joints in the viewer frame, pelvis at the origin."""
    _, j = body.forward(global_orient.reshape(-1, 3), bp.reshape(-1, 63), return_verts=False)
    j = j[:, :22]
    return j - j[:, :1]


def project(joints22):
    """Orthographic projection of the 18 keypoints -> (18, 3) pixel keypoints (y down)."""
    kp = joints22[0, P.KEYPOINT_SMPLX_INDICES, :2].numpy()
    px = np.stack([300 + 400 * kp[:, 0], 400 - 400 * kp[:, 1], np.ones(18)], 1)
    return px


def bone_angle_deg(ja, jb):
    a = [i for i, _ in SKETCH_BONE_INDICES]
    b = [j for _, j in SKETCH_BONE_INDICES]
    ka, kb = ja[:, P.KEYPOINT_SMPLX_INDICES], jb[:, P.KEYPOINT_SMPLX_INDICES]
    va = torch.nn.functional.normalize(ka[:, b] - ka[:, a], dim=-1)
    vb = torch.nn.functional.normalize(kb[:, b] - kb[:, a], dim=-1)
    return torch.rad2deg(torch.acos((va * vb).sum(-1).clamp(-1, 1))).mean().item()


def pa_mpjpe_mm(X, Y):
    X, Y = X[0].double(), Y[0].double()
    Xc, Yc = X - X.mean(0), Y - Y.mean(0)
    U, S, Vt = torch.linalg.svd(Xc.T @ Yc)
    d = torch.sign(torch.linalg.det(Vt.T @ U.T))
    D = torch.diag(torch.tensor([1.0, 1.0, d], dtype=X.dtype))
    R = Vt.T @ D @ U.T
    s = (S * torch.diagonal(D)).sum() / (Xc ** 2).sum()
    return ((s * Xc @ R.T - Yc).norm(dim=-1).mean() * 1000).item()


# ---------------------------------------------------------------------------------------------

def test_rotation_conversions_round_trip():
    g = torch.Generator().manual_seed(0)
    axis = torch.nn.functional.normalize(torch.randn(500, 3, generator=g), dim=-1)
    angle = torch.rand(500, 1, generator=g) * 3.0
    aa = axis * angle
    aa[0] = 0.0
    R = lbs.batch_rodrigues(aa)
    assert torch.allclose(P.matrix_to_axis_angle(R), aa, atol=1e-4)
    assert torch.allclose(P.rot6d_to_matrix(P.matrix_to_rot6d(R)), R, atol=1e-5)
    # finite gradients at the identity (an untrained lifter outputs exactly the identity)
    eye = torch.eye(3).repeat(3, 1, 1).requires_grad_(True)
    P.matrix_to_axis_angle(eye).sum().backward()
    assert torch.isfinite(eye.grad).all()


def test_normalize_keypoints_round_trip():
    rng = np.random.default_rng(0)
    kp = np.concatenate([rng.uniform(50, 700, (18, 2)), np.ones((18, 1))], 1)
    kp[3, 2] = 0.0                              # not drawn
    kp[5, :2] = np.nan                          # broken
    kp2d, vis, center, scale = P.normalize_keypoints(kp)
    assert vis.tolist() == [0.0 if i in (3, 5) else 1.0 for i in range(18)]
    m = vis > 0
    assert np.abs(kp2d[m]).max() == pytest.approx(1.0, abs=1e-6)
    assert np.all(kp2d[~m] == 0)
    back = P.denormalize_keypoints(kp2d, center, scale)
    assert np.allclose(back[m], kp[m, :2], atol=1e-3)
    # y up: the highest point in the image (smallest y) gets the largest normalised y
    assert kp2d[m, 1].argmax() == kp[m, 1].argmin()
    with pytest.raises(ValueError):
        P.normalize_keypoints(np.zeros((18, 3)))
    with pytest.raises(ValueError):
        P.normalize_keypoints(np.zeros((17, 3)))


def test_fit_scale_translation_recovers_known_camera():
    g = torch.Generator().manual_seed(1)
    x = torch.randn(2, 18, 2, generator=g)
    y = 2.5 * x + torch.tensor([0.3, -0.7])
    vis = torch.ones(2, 18)
    s, t = P.fit_scale_translation(x, y, vis)
    assert torch.allclose(s, torch.full((2,), 2.5), atol=1e-4)
    assert torch.allclose(t, torch.tensor([[0.3, -0.7]] * 2), atol=1e-4)


def test_joint_limits_penalise_hyperextension_only():
    natural = torch.stack([body_pose(s) for s in NATURAL.values()])
    assert torch.all(P.joint_limit_penalty(natural) == 0)
    assert P.joint_limit_penalty(torch.zeros(1, 63)).item() == 0
    knee = SMPLX_INDEX["left_knee"] - 1
    elbow = SMPLX_INDEX["right_elbow"] - 1
    pens = []
    for bend in (0.2, 0.5, 0.8):
        bp = torch.zeros(1, 21, 3)
        bp[0, knee, 0] = -bend                   # knee bent backwards
        pens.append(P.joint_limit_penalty(bp.reshape(1, 63)).item())
    assert 0 < pens[0] < pens[1] < pens[2]
    bp = torch.zeros(1, 21, 3)
    bp[0, elbow, 1] = -0.8                       # right elbow bent the wrong way
    assert P.joint_limit_penalty(bp.reshape(1, 63)).item() > 0.3
    bp = torch.zeros(1, 21, 3)
    bp[0, elbow, 1] = 2.0                        # right elbow flexed: fine
    assert P.joint_limit_penalty(bp.reshape(1, 63)).item() == 0


def test_mirror_is_an_involution_and_reflects_the_skeleton(body):
    bp = body_pose(NATURAL["wave"])[None]
    go = torch.tensor([[0.1, 0.4, -0.2]])
    mbp, mgo = P.mirror_body_pose(bp, go)
    assert torch.allclose(P.mirror_body_pose(mbp), bp)
    j = skeleton_joints(body, go, bp)[0]
    jm = skeleton_joints(body, mgo, mbp)[0]
    swap = [SMPLX_INDEX[n.replace("left_", "#").replace("right_", "left_").replace("#", "right_")]
            for n in ["pelvis"] + list(P.BODY_JOINT_NAMES)]
    reflected = jm[swap] * torch.tensor([-1.0, 1.0, 1.0])
    assert (reflected - j).abs().max() < 0.01     # the body's rest skeleton is symmetric


def test_prior_prefers_natural_poses(pose_prior):
    natural = torch.stack([body_pose(s) for s in NATURAL.values()])
    nll = pose_prior.neg_log_prob(natural)
    bad = natural.clone().reshape(-1, 21, 3)
    for side in ("left", "right"):
        bad[:, SMPLX_INDEX[f"{side}_knee"] - 1, 0] = -0.8      # knees bent backwards
    nll_bad = pose_prior.neg_log_prob(bad.reshape(-1, 63))
    assert torch.all(nll < nll_bad)
    g = torch.Generator().manual_seed(2)
    lo, hi = P.JOINT_LIMITS_LO.reshape(-1), P.JOINT_LIMITS_HI.reshape(-1)
    random = lo + (hi - lo) * torch.rand(64, 63, generator=g)
    assert nll.max() < pose_prior.neg_log_prob(random).min()
    # the mixture alone (no limits) already separates natural poses from noisy ones
    noisy = natural + 0.3 * torch.randn(natural.shape, generator=g)
    assert torch.all(pose_prior.gmm_neg_log_prob(natural)
                     < pose_prior.gmm_neg_log_prob(noisy))
    assert nll.max() < pose_prior.stats["heldout_nll_p95"] + 40
    # differentiable, and a gradient step lowers the energy of a perturbed pose
    x = (natural[1:2] + 0.2 * torch.randn(1, 63, generator=g)).requires_grad_(True)
    e = pose_prior.neg_log_prob(x).sum()
    e.backward()
    assert torch.isfinite(x.grad).all()
    with torch.no_grad():
        step = x - 1e-3 * x.grad / x.grad.norm()
        assert pose_prior.neg_log_prob(step).item() < e.item()


def test_lifter_recovers_poses_from_their_exact_projections(body, lifter):
    pa, bone = [], []
    for spec in NATURAL.values():
        bp = body_pose(spec)
        go = yaw(math.radians(30))
        j_gt = skeleton_joints(body, go, bp)
        kp2d, vis, _, _ = P.normalize_keypoints(project(j_gt))
        with torch.no_grad():
            out = lifter(torch.as_tensor(kp2d)[None], torch.as_tensor(vis)[None])
        assert out["global_orient"].shape == (1, 3) and out["body_pose"].shape == (1, 63)
        j = skeleton_joints(body, out["global_orient"], out["body_pose"])
        pa.append(pa_mpjpe_mm(j, j_gt))
        bone.append(bone_angle_deg(j, j_gt))
    assert max(pa) < LIFTER_PA_MM and max(bone) < LIFTER_BONE_DEG, (pa, bone)
    assert np.mean(pa) < LIFTER_MEAN_PA_MM and np.mean(bone) < LIFTER_MEAN_BONE_DEG, (pa, bone)


def test_lifter_eft_fine_tuning_reduces_the_reprojection_error(body, lifter):
    bp = body_pose(NATURAL["sit"])
    go = yaw(math.radians(-60))
    j_gt = skeleton_joints(body, go, bp)
    kp2d, vis, _, _ = P.normalize_keypoints(project(j_gt))
    kp, v = torch.as_tensor(kp2d)[None], torch.as_tensor(vis)[None]
    net = copy.deepcopy(lifter)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    rest = body.joints_rest[:22]

    def e2d():
        R = net(kp, v)["rotmats"]
        j2 = lbs.forward_kinematics(R, rest, P.BODY_PARENTS)[0][:, P.KEYPOINT_SMPLX_INDICES, :2]
        s, t = P.fit_scale_translation(j2, kp, v)
        return ((s[:, None, None] * j2 + t[:, None] - kp) ** 2).sum()

    with torch.no_grad():
        out0 = net(kp, v)
    j0 = skeleton_joints(body, out0["global_orient"], out0["body_pose"])
    before = e2d().item()
    for _ in range(150):
        opt.zero_grad()
        loss = e2d()
        loss.backward()
        opt.step()
    after = e2d().item()
    assert after < 0.5 * before
    out = net(kp, v)
    j = skeleton_joints(body, out["global_orient"].detach(), out["body_pose"].detach())
    # from an exact projection, fitting it brings the 3D bones closer to the truth
    assert bone_angle_deg(j, j_gt) < bone_angle_deg(j0, j_gt)
    assert bone_angle_deg(j, j_gt) < 6.0          # measured 1.2 deg (lifter alone 5.6)


# Measured on the committed lifter for these five poses seen from 30 degrees: PA-MPJPE 20-51 mm
# (mean 32), bone-direction error 4.6-14.8 deg (mean 8.0). An undertrained lifter (250 steps)
# gives a mean of 53 mm / 14.8 deg. Thresholds with margin:
LIFTER_PA_MM = 70.0
LIFTER_BONE_DEG = 20.0
LIFTER_MEAN_PA_MM = 45.0
LIFTER_MEAN_BONE_DEG = 11.0


# sketch2pose_addon/examples/char1.png (a child's drawing: legs x0.7, shoulders x1.8, hips x2.2, head x3.8 the
# torso-relative lengths of the body), its annotated joints in pixels. Drawn frontally, standing.
CHAR1 = {"head": (231, 119), "neck": (247, 232), "pelvis": (264, 397),
         "left_shoulder": (343, 218), "left_elbow": (396, 245), "left_wrist": (449, 278),
         "right_shoulder": (151, 245), "right_elbow": (99, 278), "right_wrist": (46, 311),
         "left_hip": (337, 390), "left_knee": (376, 456), "left_ankle": (409, 549),
         "right_hip": (191, 404), "right_knee": (165, 476), "right_ankle": (138, 556)}


def depth_tilts(j):
    """Out-of-image-plane angles (deg, + toward the viewer) of the torso (pelvis->neck) and the
    legs (hip->ankle), joints (22, 3) in the viewer frame."""
    def tilt(a, b):
        d = j[SMPLX_INDEX[b]] - j[SMPLX_INDEX[a]]
        return math.degrees(math.asin(float(d[2] / d.norm())))
    return np.array([tilt("pelvis", "neck"), tilt("left_hip", "left_ankle"),
                     tilt("right_hip", "right_ankle")])


def test_lifter_keeps_a_figure_with_child_proportions_upright(body, lifter):
    # Short legs and wide shoulders must not read as foreshortening (the figure lying back with
    # its legs toward the viewer). Committed lifter (proportion fine-tune): torso -6.5 deg, legs
    # +3.5 deg on average; the lifter before that fine-tune: torso -11.3, legs +32.9.
    from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES
    kp = np.array([[*CHAR1[n], 1.0] if n in CHAR1 else [0, 0, 0] for n in KEYPOINT_NAMES])
    kp2d, vis, _, _ = P.normalize_keypoints(kp)
    with torch.no_grad():
        o = lifter(torch.as_tensor(kp2d)[None], torch.as_tensor(vis)[None])
    torso, left, right = depth_tilts(skeleton_joints(body, o["global_orient"], o["body_pose"])[0])
    assert abs(torso) < 10.0 and abs(left + right) / 2 < 12.0, (torso, left, right)
