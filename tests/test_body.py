"""The body model: LBS maths against an independent numpy version, the free body asset's
geometry and contact mesh, loading a file in the SMPL-X layout, and bad body files."""
import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from sketch2pose_addon.core import lbs
from sketch2pose_addon.core.body_model import BodyFileError, load_body
from sketch2pose_addon.core.joint_names import SMPLX_INDEX, SMPLX_JOINT_NAMES, SMPLX_PARENTS

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def body():
    return load_body()


# ---------------------------------------------------------------- independent numpy LBS
def np_fk(rotvecs, joints, parents):
    """World 4x4 transforms of each joint (numpy, scipy rotations)."""
    R = Rotation.from_rotvec(rotvecs).as_matrix()
    G = np.zeros((len(parents), 4, 4))
    for j, p in enumerate(parents):
        local = np.eye(4)
        local[:3, :3] = R[j]
        local[:3, 3] = joints[j] - (joints[p] if p >= 0 else 0)
        G[j] = local if p < 0 else G[p] @ local
    return G


def np_lbs(rotvecs, verts, joints, parents, weights, transl=np.zeros(3)):
    G = np_fk(rotvecs, joints, parents)
    A = G.copy()
    for j in range(len(parents)):
        unrest = np.eye(4)
        unrest[:3, 3] = -joints[j]
        A[j] = G[j] @ unrest
    T = np.einsum("vj,jab->vab", weights, A)
    vh = np.concatenate([verts, np.ones((len(verts), 1))], 1)
    posed = np.einsum("vab,vb->va", T, vh)[:, :3] + transl
    return posed, G[:, :3, 3] + transl


def test_rodrigues_matches_scipy_and_is_smooth_at_zero():
    rng = np.random.default_rng(0)
    aa = np.concatenate([rng.normal(size=(50, 3)) * 1.5, rng.normal(size=(5, 3)) * 1e-6,
                         np.zeros((1, 3))])
    R = lbs.batch_rodrigues(torch.tensor(aa, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(R, Rotation.from_rotvec(aa).as_matrix(), atol=1e-10)
    x = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    lbs.batch_rodrigues(x)[0, 2, 1].backward()  # d R_zy / d x = 1 at zero
    assert torch.isfinite(x.grad).all()
    np.testing.assert_allclose(x.grad.numpy(), [[1.0, 0, 0]], atol=1e-12)


def test_fk_and_lbs_match_numpy(body):
    rng = np.random.default_rng(1)
    rv = rng.normal(size=(55, 3)) * 0.4
    J = body.joints_rest.double().numpy()
    V = body.v_template.double().numpy()[::7]
    W = body.lbs_weights.double().numpy()[::7]
    Rm = lbs.batch_rodrigues(torch.tensor(rv)[None])
    joints, world = lbs.forward_kinematics(Rm, torch.tensor(J), body.parents)
    G = np_fk(rv, J, SMPLX_PARENTS)
    np.testing.assert_allclose(world[0].numpy(), G, atol=1e-10)
    verts, joints2, _ = lbs.lbs(Rm, torch.tensor(V), torch.tensor(J), body.parents,
                                torch.tensor(W))
    ref_v, ref_j = np_lbs(rv, V, J, SMPLX_PARENTS, W)
    np.testing.assert_allclose(verts[0].numpy(), ref_v, atol=1e-10)
    np.testing.assert_allclose(joints2[0].numpy(), ref_j, atol=1e-10)


def test_fk_on_body_subtree(body):
    """The first 22 joints (body without hands/face) are a valid tree on their own."""
    rng = np.random.default_rng(5)
    rv = rng.normal(size=(22, 3)) * 0.5
    J = body.joints_rest.double().numpy()[:22]
    joints, _ = lbs.forward_kinematics(lbs.batch_rodrigues(torch.tensor(rv)[None]),
                                       torch.tensor(J), body.parents[:22])
    G = np_fk(rv, J, SMPLX_PARENTS[:22])
    np.testing.assert_allclose(joints[0].numpy(), G[:, :3, 3], atol=1e-10)


def test_body_forward_parameters_match_numpy(body):
    rng = np.random.default_rng(2)
    rv = rng.normal(size=(2, 55, 3)) * 0.3
    transl = rng.normal(size=(2, 3))
    t = lambda a: torch.tensor(a, dtype=torch.float32)  # noqa: E731
    v, j = body(global_orient=t(rv[:, 0]), body_pose=t(rv[:, 1:22].reshape(2, -1)),
                jaw_pose=t(rv[:, 22]), leye_pose=t(rv[:, 23]), reye_pose=t(rv[:, 24]),
                left_hand_pose=t(rv[:, 25:40].reshape(2, -1)),
                right_hand_pose=t(rv[:, 40:55].reshape(2, -1)), transl=t(transl))
    J = body.joints_rest.double().numpy()
    W = body.lbs_weights.double().numpy()
    for b in range(2):
        ref_v, ref_j = np_lbs(rv[b], body.v_template.double().numpy(), J, SMPLX_PARENTS, W,
                              transl[b])
        np.testing.assert_allclose(v[b].numpy(), ref_v, atol=2e-5)
        np.testing.assert_allclose(j[b].numpy(), ref_j, atol=2e-5)
    betas = t(rng.normal(size=(2, 10)))
    cv, cj = body.contact_forward(global_orient=t(rv[:, 0]),
                                  body_pose=t(rv[:, 1:22].reshape(2, -1)), transl=t(transl),
                                  betas=betas)
    v2, j2 = body(global_orient=t(rv[:, 0]), body_pose=t(rv[:, 1:22].reshape(2, -1)),
                  transl=t(transl), betas=betas)
    np.testing.assert_allclose(cv.numpy(), v2[:, body.contact_vertices].numpy(), atol=1e-5)
    _, j3 = body(global_orient=t(rv[:, 0]), body_pose=t(rv[:, 1:22].reshape(2, -1)),
                 transl=t(transl), betas=betas, return_verts=False)
    np.testing.assert_allclose(j3.numpy(), j2.numpy(), atol=1e-6)


def test_zero_pose_is_rest_and_gradients_flow(body):
    z = body.zero_pose(3)
    z["body_pose"].requires_grad_(True)
    v, j = body(**z)
    assert v.shape == (3, body.v_template.shape[0], 3) and j.shape == (3, 55, 3)
    np.testing.assert_allclose(v[1].detach().numpy(), body.v_template.numpy(), atol=1e-6)
    np.testing.assert_allclose(j[2].detach().numpy(), body.joints_rest.numpy(), atol=1e-6)
    v.sum().backward()
    assert torch.isfinite(z["body_pose"].grad).all()


def test_shape_space_moves_body_and_joints(body):
    assert body.num_betas == 10
    z = body.zero_pose(1)
    betas = torch.zeros(1, 10)
    betas[0, 0] = 2.0
    v, j = body(**{**z, "betas": betas})
    dv = (v[0] - body.v_template).norm(dim=1)
    assert 0.01 < dv.mean() < 0.2  # two standard deviations of shape change: centimetres
    assert (j[0] - body.joints_rest).norm(dim=1).max() > 0.005
    # joints follow the surface: the hip joint stays inside the shaped thigh
    hip = j[0, SMPLX_INDEX["left_hip"]]
    assert (v[0] - hip).norm(dim=1).min() > 0.02


def test_joint_layout(body):
    assert body.joint_names == SMPLX_JOINT_NAMES and len(SMPLX_JOINT_NAMES) == 55
    assert body.parents.tolist() == list(SMPLX_PARENTS)
    assert body.joints_rest.shape == (55, 3)
    w = body.lbs_weights
    np.testing.assert_allclose(w.sum(1).numpy(), 1.0, atol=1e-5)
    assert (w >= 0).all()
    # every joint drives some skin (the eyes drive the eyeballs; the collars share with
    # the chest)
    assert (w.max(0).values > 0.4).all()


def test_tpose_geometry(body):
    J = {n: body.joints_rest[i].numpy() for i, n in enumerate(SMPLX_JOINT_NAMES)}
    V = body.v_template.numpy()
    height = V[:, 1].max() - V[:, 1].min()
    assert 1.6 < height < 1.85
    for side, sx in (("left", 1), ("right", -1)):
        chain = [J[f"{side}_{n}"] for n in ("shoulder", "elbow", "wrist", "middle1",
                                             "middle3")]
        xs = [sx * p[0] for p in chain]
        assert all(a < b for a, b in zip(xs, xs[1:])), f"{side} arm not along {sx:+d}X"
        for p in chain[1:]:  # horizontal and straight: same height and depth as shoulder
            assert abs(p[1] - chain[0][1]) < 0.02 and abs(p[2] - chain[0][2]) < 0.03
        for f in ("index", "middle", "ring", "pinky"):  # flat fingers, palm down
            ys = [J[f"{side}_{f}{i}"][1] for i in (1, 2, 3)]
            assert np.ptp(ys) < 0.01
        assert J[f"{side}_index1"][2] > J[f"{side}_pinky1"][2] + 0.02  # thumb side forward
        assert J[f"{side}_thumb3"][2] > J[f"{side}_thumb1"][2]
        assert J[f"{side}_foot"][2] > J[f"{side}_ankle"][2] + 0.08  # feet point +Z
        assert sx * J[f"{side}_hip"][0] > 0.04
        assert J[f"{side}_ankle"][1] < J[f"{side}_knee"][1] < J[f"{side}_hip"][1]
    assert J["head"][1] > J["neck"][1] > J["spine3"][1] > J["spine2"][1] > J["pelvis"][1]
    assert J["left_eye_smplhf"][2] > J["head"][2] + 0.03  # eyes in front: the body faces +Z
    # the face is the front of the head: nose tip is the head's most forward point
    head_v = V[V[:, 1] > J["head"][1]]
    nose = head_v[np.argmax(head_v[:, 2])]
    assert abs(nose[0]) < 0.01 and nose[2] > J["head"][2] + 0.05
    # toes are in front of the heels
    left_foot_v = V[(V[:, 1] < J["left_ankle"][1]) & (V[:, 0] > 0)]
    assert left_foot_v[:, 2].max() - J["left_ankle"][2] > 2 * (J["left_ankle"][2] -
                                                               left_foot_v[:, 2].min())
    np.testing.assert_allclose(J["pelvis"], 0.0, atol=1e-6)


def test_contact_mesh(body):
    cv = body.contact_vertices.numpy()
    cf = body.contact_faces.numpy()
    assert 5000 < len(cv) < 7000
    assert len(np.unique(cv)) == len(cv) and cv.max() < body.v_template.shape[0]
    assert cf.max() == len(cv) - 1 and cf.min() == 0
    mesh = trimesh.Trimesh(body.v_template.numpy()[cv], cf, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.euler_number == 2
    assert 0.04 < mesh.volume < 0.1  # outward normals, a person's volume (m^3)
    mask = body.contact_mask.numpy()
    assert mask.dtype == bool and 0 < (~mask).sum() < 0.15 * len(mask)
    # masked vertices are in the face (mouth/eyes), near the head
    Vm = body.v_template.numpy()[cv[~mask]]
    head = body.joints_rest[SMPLX_INDEX["head"]].numpy()
    assert np.linalg.norm(Vm - head, axis=1).max() < 0.15


def test_geodesic_far(body):
    far = body.contact_geodesic_far
    n = len(body.contact_vertices)
    assert far.shape == (n, n) and far.dtype == torch.bool
    assert not far.diagonal().any()
    assert torch.equal(far, far.T)
    V = body.v_template[body.contact_vertices]
    x = V[:, 0]
    lh, rh = int(torch.argmax(x)), int(torch.argmin(x))
    assert far[lh, rh]
    # neighbours along an edge are near
    e = body.contact_faces[:, :2]
    assert not far[e[:, 0], e[:, 1]].any()
    # hand near thigh in Euclidean terms but geodesically far: the property the contact
    # terms rely on; here simply: a vertex 5 cm away on the same limb is near
    d = (V - V[lh]).norm(dim=1)
    close = torch.nonzero((d > 0.03) & (d < 0.05))[:, 0]
    assert len(close) and not far[lh, close].all()


# ---------------------------------------------------------------- SMPL-X file layout
def write_fake_smplx(path, rng):
    """A small model in the standard SMPL-X .npz layout (not SMPL-X's data)."""
    parents = np.array(SMPLX_PARENTS)
    J = np.zeros((55, 3))
    for j in range(1, 55):
        J[j] = J[parents[j]] + rng.normal(size=3) * 0.1
    nv = 55 * 4
    owner = np.repeat(np.arange(55), 4)
    v = J[owner] + rng.normal(size=(nv, 3)) * 0.02
    v[::4] = J  # one vertex exactly on each joint
    Jreg = np.zeros((55, nv))
    Jreg[np.arange(55), np.arange(0, nv, 4)] = 1.0
    W = np.zeros((nv, 55))
    W[np.arange(nv), owner] = 0.7
    W[np.arange(nv), parents[owner].clip(0)] += 0.3
    kintree = np.stack([parents, np.arange(55)]).astype(np.int64)
    kintree[0, 0] = 4294967295
    f = np.stack([np.arange(nv - 2), np.arange(1, nv - 1), np.arange(2, nv)], 1)
    np.savez(path, v_template=v, f=f.astype(np.uint32), J_regressor=Jreg, weights=W,
             kintree_table=kintree, shapedirs=rng.normal(size=(nv, 3, 20)) * 0.01,
             posedirs=rng.normal(size=(nv, 3, 486)) * 1e-3,
             hands_meanl=rng.normal(size=45), hands_meanr=rng.normal(size=45),
             joint2num=np.array({"pelvis": 0}, dtype=object))
    return v, f, Jreg, W


def test_load_smplx_layout_file(tmp_path):
    rng = np.random.default_rng(3)
    path = tmp_path / "SMPLX_NEUTRAL.npz"
    v, f, Jreg, W = write_fake_smplx(path, rng)
    data = np.load(path, allow_pickle=True)
    b = load_body(path)
    assert b.v_template.shape == v.shape and b.faces.shape == f.shape
    np.testing.assert_allclose(b.joints_rest.numpy(), Jreg @ v, atol=1e-6)
    assert b.parents.tolist() == list(SMPLX_PARENTS)
    assert b.num_betas == 10 and b.contact_vertices.shape[0] == v.shape[0]
    # zero pose (flat hands, hand means ignored) is the template
    vz, jz = b(**b.zero_pose())
    np.testing.assert_allclose(vz[0].numpy(), v, atol=1e-6)
    # a pose with betas: SMPL-X's forward (shape, pose correctives, joints from the
    # shaped mesh, LBS) done in numpy
    rv = rng.normal(size=(55, 3)) * 0.3
    betas = rng.normal(size=10)
    t = lambda a: torch.tensor(a[None], dtype=torch.float32)  # noqa: E731
    vp, jp = b(global_orient=t(rv[0]), body_pose=t(rv[1:22].ravel()), jaw_pose=t(rv[22]),
               leye_pose=t(rv[23]), reye_pose=t(rv[24]),
               left_hand_pose=t(rv[25:40].ravel()), right_hand_pose=t(rv[40:].ravel()),
               betas=t(betas))
    vs = v + data["shapedirs"][:, :, :10] @ betas
    Js = Jreg @ vs
    Rm = Rotation.from_rotvec(rv).as_matrix()
    feat = (Rm[1:] - np.eye(3)).reshape(-1)
    vposed = vs + (data["posedirs"].reshape(-1, 486) @ feat).reshape(-1, 3)
    ref_v, ref_j = np_lbs(rv, vposed, Js, SMPLX_PARENTS, W)
    np.testing.assert_allclose(jp[0].numpy(), ref_j, atol=1e-5)
    np.testing.assert_allclose(vp[0].numpy(), ref_v, atol=1e-5)


def test_bad_body_files(tmp_path):
    with pytest.raises(BodyFileError, match="not found"):
        load_body(tmp_path / "nope.npz")
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"this is not a zip file")
    with pytest.raises(BodyFileError, match="cannot read"):
        load_body(bad)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(BodyFileError, match="missing SMPL-X keys"):
        load_body(other)
    pkl = tmp_path / "SMPLX_NEUTRAL.pkl"
    pkl.write_bytes(b"\x80\x04")
    with pytest.raises(BodyFileError, match=r"\.npz"):
        load_body(pkl)
    # right keys, wrong tree
    rng = np.random.default_rng(4)
    p = tmp_path / "wrongtree.npz"
    write_fake_smplx(p, rng)
    d = dict(np.load(p, allow_pickle=True))
    d["kintree_table"] = d["kintree_table"].copy()
    d["kintree_table"][0, 5] = 3
    d.pop("joint2num")
    np.savez(p, **d)
    with pytest.raises(BodyFileError, match="kinematic tree"):
        load_body(p)
    with pytest.raises(ValueError, match="body_pose must have 63"):
        load_body()(global_orient=torch.zeros(1, 3), body_pose=torch.zeros(1, 60))
