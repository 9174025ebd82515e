"""The training drawings made from the body's own mesh (models/synth/mesh.py): contact labels
measured on the surface, the poses people draw with hands on the body, and a render whose part
map and labels agree."""
import numpy as np
import pytest

from sketch2pose_addon.core.joint_names import KEYPOINT_INDEX
from models.synth import body as B
from models.synth.generate import Projector
from models.synth.mesh import CONTACT_M, MeshBody
from models.synth.poses import rodrigues

T_POSE = (np.zeros((1, 3), np.float32), np.zeros((1, 63), np.float32), np.array(["t-pose"]))


@pytest.fixture(scope="module")
def mesh():
    return MeshBody(poses=T_POSE)


def test_t_pose_has_no_contact(mesh):
    fig = mesh.sample_figure(np.random.default_rng(0), contact_p=0.0, index=0)
    assert fig.params["pose_kind"] == "mocap"
    assert (fig.hand_gap > 0.3).all()          # arms straight out
    assert len(fig.contacts3d) == 0


@pytest.mark.parametrize("kind", ["clasp", "hips", "head"])
def test_hands_brought_onto_the_body_are_labelled_as_contacts(mesh, kind):
    rng = np.random.default_rng(1)
    fig = mesh.sample_figure(rng, contact_p=0.0, index=0, contact_kind=kind)
    assert fig.params["pose_kind"] == kind
    # at least one hand ends on the body; its contact points sit near the hand
    assert fig.hand_gap.min() < CONTACT_M
    assert len(fig.contacts3d) > 0
    hand = fig.joints[[20, 21]]                 # left_wrist, right_wrist
    d = np.linalg.norm(fig.contacts3d[:, None] - hand[None], axis=2).min(1)
    assert np.median(d) < 0.15
    if kind == "clasp":
        assert (fig.hand_gap < CONTACT_M).all()


def test_render_part_map_agrees_with_the_labels(mesh):
    fig = mesh.sample_figure(np.random.default_rng(2), contact_p=0.0, index=0)
    R = rodrigues([0, 1, 0], np.radians(20.0))
    s = 180.0                                   # px per metre
    proj = Projector(R, s, (200.0, 220.0, 0.0))
    H, W = 440, 400
    depth, label, crease = mesh.render(fig, proj, H, W)
    inside = label >= 0
    assert 0.05 < inside.mean() < 0.6
    kp = proj.pts(fig.labels3d)
    for name in ("head", "pelvis", "left_knee", "right_knee", "left_elbow", "right_elbow"):
        x, y, z = kp[KEYPOINT_INDEX[name]]
        xi, yi = int(round(x)), int(round(y))
        assert inside[yi, xi], name
        assert depth[yi, xi] > z                # the surface is in front of the joint
    x, y, _ = kp[KEYPOINT_INDEX["head"]]
    assert label[int(round(y)), int(round(x))] == B.P_ID["head"]
    # folds are lines, not areas; and they lie on the body
    assert 0 < crease.sum() < 0.2 * inside.sum()
    assert not (crease & ~inside).any()
