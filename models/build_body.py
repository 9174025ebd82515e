"""Build the free body asset ``models/body_free.npz`` from the ``anny`` package.

Anny (NAVER, code Apache-2.0; MakeHuman/MPFB2 mesh, rig and targets CC0) gives a parametric
human with a MakeHuman rig. This script turns it into an SMPL-X-layout body:

* the default anny topology (13,718 vertices, 27,420 triangles) with the ``makehuman`` rig
  (163 bones, the only one with a jaw), adult neutral shape (gender 0.5, age 0.78 ~ 25 y,
  the height phenotype chosen so the body is 1.72 m tall);
* the bones mapped onto the 55 SMPL-X joints (skinning weights of a joint's bones summed);
* a T-pose baked in (arms along +-X, straight elbows, palms down, straight flat fingers), so
  that zero pose is the T-pose as in SMPL-X; body frame Y up, facing +Z, +X the character's
  left, metres, the pelvis joint at the origin;
* ``shapedirs``: a PCA of T-posed bodies of random adult anny phenotypes (betas ~ unit
  variance), with the matching rest-joint directions ``joint_shapedirs``;
* a ~6k-vertex watertight decimated contact mesh (its vertices snapped onto full-mesh
  vertices), a contact mask (no mouth cavity / eyes / tongue) and the packed matrix of
  "geodesic distance > 0.30 m" between contact vertices.

Run (about two minutes after anny's cache exists; the first anny load builds it, ~70 s):
    ANNY_CACHE_DIR=models/cache .venv/bin/python -m models.build_body
"""
import argparse
import os
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
os.environ.setdefault("ANNY_CACHE_DIR", str(REPO / "models" / "cache"))

from sketch2pose_addon.core.joint_names import SMPLX_JOINT_NAMES, SMPLX_PARENTS

TARGET_HEIGHT = 1.72
GEODESIC_FAR_M = 0.30
N_BETAS = 10
THUMB_SPREAD = np.radians(45.0)

LICENCE = ("Derived from anny (https://github.com/naver/anny): code Apache-2.0 by NAVER Corp.; "
           "the MakeHuman/MPFB2 mesh, rig and shape targets it uses are CC0 1.0.")
ATTRIBUTION = ("Body mesh, rig and shape space from 'Anny' by NAVER Corp. (Apache-2.0), built "
               "on MakeHuman / MPFB2 assets (CC0). Converted to an SMPL-X-like joint layout "
               "by models/build_body.py of Sketch2Pose for Blender.")

# anny frame (Z up, -Y forward, +X left)  ->  body frame (Y up, +Z forward, +X left)
ANNY_TO_BODY = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])

# Bones of each SMPL-X joint; the first bone's head is the joint position unless noted.
_SIDE_BONES = {
    "hip": ["upperleg01", "upperleg02"],
    "knee": ["lowerleg01", "lowerleg02"],
    "ankle": ["foot"],
    "collar": ["clavicle", "shoulder01"],
    "shoulder": ["upperarm01", "upperarm02"],
    "elbow": ["lowerarm01", "lowerarm02"],
    "wrist": ["wrist", "metacarpal1", "metacarpal2", "metacarpal3", "metacarpal4"],
}
_FINGERS = {"thumb": 1, "index": 2, "middle": 3, "ring": 4, "pinky": 5}


def joint_bone_map(labels, parents):
    """{smplx joint name: [anny bone labels]} and {smplx joint: position rule}."""
    def subtree(root):
        out = {root}
        changed = True
        while changed:
            changed = False
            for j, p in enumerate(parents):
                if p >= 0 and labels[p] in out and labels[j] not in out:
                    out.add(labels[j])
                    changed = True
        return out

    jaw = subtree("jaw")
    head_all = subtree("head")
    eyes = {"eye.L", "eye.R"}
    m = {
        "pelvis": ["spine05", "root", "pelvis.L", "pelvis.R"],
        "spine1": ["spine04", "spine03"],
        "spine2": ["spine02"],
        "spine3": ["spine01", "breast.L", "breast.R"],
        "neck": ["neck01", "neck02", "neck03"],
        "head": ["head"] + sorted(head_all - jaw - eyes - {"head"}),
        "jaw": ["jaw"] + sorted(jaw - {"jaw"}),
        "left_eye_smplhf": ["eye.L"],
        "right_eye_smplhf": ["eye.R"],
    }
    for side, s in (("left", "L"), ("right", "R")):
        for j, bones in _SIDE_BONES.items():
            m[f"{side}_{j}"] = [f"{b}.{s}" for b in bones]
        m[f"{side}_foot"] = sorted(b for b in labels if b.startswith("toe") and b.endswith(s))
        for f, k in _FINGERS.items():
            for i in (1, 2, 3):
                m[f"{side}_{f}{i}"] = [f"finger{k}-{i}.{s}"]
    assert set(m) == set(SMPLX_JOINT_NAMES)
    return m


def merged_weights(labels, parents, wi, ww, bone_map):
    """Dense (V, 55) weights: sum of the weights of each joint's bones; a bone no joint lists
    goes to its nearest listed ancestor."""
    bone_to_joint = {}
    for j, name in enumerate(SMPLX_JOINT_NAMES):
        for b in bone_map[name]:
            bone_to_joint[b] = j
    lut = np.zeros(len(labels), dtype=np.int64)
    for b, lab in enumerate(labels):
        k = b
        while labels[k] not in bone_to_joint:
            k = parents[k]
        lut[b] = bone_to_joint[labels[k]]
    V = wi.shape[0]
    W = np.zeros((V, 55))
    np.add.at(W, (np.repeat(np.arange(V), wi.shape[1]), lut[wi].ravel()), ww.ravel())
    return W / W.sum(1, keepdims=True)


def joint_positions(labels, heads, bone_map):
    idx = {b: i for i, b in enumerate(labels)}
    J = np.zeros((55, 3))
    for j, name in enumerate(SMPLX_JOINT_NAMES):
        if name.endswith("_foot"):
            s = "L" if name.startswith("left") else "R"
            J[j] = np.mean([heads[idx[f"toe{k}-1.{s}"]] for k in range(1, 6)], axis=0)
        else:
            J[j] = heads[idx[bone_map[name][0]]]
    return J


# ----------------------------------------------------------------------------- rotations
def rot_between(a, b):
    """Smallest rotation taking direction a onto direction b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    s = np.linalg.norm(v)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K * ((1 - c) / s ** 2)


def frame_align(a1, a2, b1, b2):
    """Rotation taking a1 exactly onto b1 and the plane (a1, a2) onto the plane (b1, b2)."""
    def frame(u, w):
        u = u / np.linalg.norm(u)
        w = w - u * np.dot(u, w)
        w /= np.linalg.norm(w)
        return np.stack([u, w, np.cross(u, w)], axis=1)
    return frame(b1, b2) @ frame(a1, a2).T


def tpose_rotations(J, tips):
    """World rotations (55, 3, 3) that take the rest (A-)pose to the T-pose.

    J: rest joints (body frame); tips: {joint index of a finger's 3rd segment: tip position}.
    """
    ix = {n: i for i, n in enumerate(SMPLX_JOINT_NAMES)}
    G = np.tile(np.eye(3), (55, 1, 1))
    fwd = np.array([0, 0, 1.0])
    for side, sx in (("left", 1.0), ("right", -1.0)):
        out = np.array([sx, 0, 0])
        sh, el, wr = ix[f"{side}_shoulder"], ix[f"{side}_elbow"], ix[f"{side}_wrist"]
        upper = J[el] - J[sh]
        fore = J[wr] - J[el]
        # shoulder: upper arm along +-X, the elbow's bending plane horizontal (forearm bends
        # forward, toward +Z)
        G[sh] = frame_align(upper, fore, out, out * 0.5 + fwd)
        # elbow: straighten about its hinge
        G[el] = rot_between(G[sh] @ fore, out) @ G[sh]
        # wrist: hand along +-X, knuckle line (pinky -> index) along +Z: palm down
        hand = J[ix[f"{side}_middle1"]] - J[wr]
        knuck = J[ix[f"{side}_index1"]] - J[ix[f"{side}_pinky1"]]
        G[wr] = frame_align(hand, knuck, out, fwd)
        for f in ("index", "middle", "ring", "pinky", "thumb"):
            j1, j2, j3 = (ix[f"{side}_{f}{i}"] for i in (1, 2, 3))
            d = G[wr] @ (J[j2] - J[j1])
            if f == "thumb":
                # lift the thumb toward the palm plane (SMPL-X flat hand: thumb ~20 deg
                # below it), keeping its spread
                flat = d - np.array([0, d[1], 0])
                flat /= np.linalg.norm(flat)
                # and at most 45 deg away from the hand's axis in that plane
                spread = np.arctan2(flat[2], sx * flat[0])
                spread = np.clip(spread, -THUMB_SPREAD, THUMB_SPREAD)
                flat = np.array([sx * np.cos(spread), 0, np.sin(spread)])
                target = np.cos(0.35) * flat + np.sin(0.35) * np.array([0, -1.0, 0])
                target = target * np.linalg.norm(d)
                G[j1] = rot_between(d, target) @ G[wr]
            else:
                # flat: the finger in the horizontal palm plane, keeping its spread
                target = d - np.array([0, d[1], 0])
                G[j1] = rot_between(d, target) @ G[wr]
            G[j2] = rot_between(G[j1] @ (J[j3] - J[j2]), target) @ G[j1]
            G[j3] = rot_between(G[j2] @ (tips[j3] - J[j3]), target) @ G[j2]
    return G


def apply_world_rotations(G, J, W, V, extra_points=()):
    """Pose vertices V (and extra points, skinned with given weights) by world rotations G
    about the rest joints J through the SMPL-X tree (numpy LBS)."""
    parents = SMPLX_PARENTS
    Jp = J.copy()
    for j in range(1, 55):
        p = parents[j]
        Jp[j] = Jp[p] + G[p] @ (J[j] - J[p])
    # skinning transforms: x -> G_j (x - J_j) + Jp_j
    t = Jp - np.einsum("jab,jb->ja", G, J)
    Rv = np.einsum("vj,jab->vab", W, G)
    tv = W @ t
    Vp = np.einsum("vab,vb->va", Rv, V) + tv
    extras = []
    for pts, w in extra_points:
        R = np.einsum("vj,jab->vab", w, G)
        extras.append(np.einsum("vab,vb->va", R, pts) + w @ t)
    return Vp, Jp, extras


# ----------------------------------------------------------------------------- anny side
class AnnySource:
    def __init__(self):
        import torch
        torch.set_num_threads(max(1, int(os.environ.get("BODY_BUILD_THREADS", "1"))))
        import anny
        self.torch = torch
        t = time.time()
        self.model = anny.Anny(rig="makehuman")
        self.load_s = time.time() - t
        m = self.model
        self.labels = list(m.bone_labels)
        self.parents = [int(p) for p in m.bone_parents]
        self.faces = m.get_triangular_faces().cpu().numpy().astype(np.int64)
        self.wi = m.vertex_bone_indices.cpu().numpy().astype(np.int64)
        self.ww = m.vertex_bone_weights.cpu().numpy().astype(np.float64)
        self.bone_map = joint_bone_map(self.labels, self.parents)
        self.W = merged_weights(self.labels, self.parents, self.wi, self.ww, self.bone_map)
        idx = {b: i for i, b in enumerate(self.labels)}
        self.tip_bones = {}
        for j, name in enumerate(SMPLX_JOINT_NAMES):
            if name[-1] == "3" and any(f in name for f in _FINGERS):
                self.tip_bones[j] = idx[self.model_bone(name)]

    def model_bone(self, joint_name):
        return self.bone_map[joint_name][0]

    def rest(self, phenotypes):
        """Rest (A-pose) vertices, bone heads and tails in the body frame for a list of
        phenotype dicts; float64 arrays (B, V, 3), (B, 163, 3), (B, 163, 3)."""
        torch = self.torch
        keys = self.model.phenotype_labels
        kw = {k: torch.tensor([float(p.get(k, 0.5)) for p in phenotypes],
                              dtype=torch.float64) for k in keys}
        with torch.no_grad():
            out = self.model(phenotype_kwargs=kw, return_bone_ends=True)
        conv = lambda x: x.cpu().numpy().astype(np.float64) @ ANNY_TO_BODY.T  # noqa: E731
        return conv(out["rest_vertices"]), conv(out["rest_bone_heads"]), conv(
            out["rest_bone_tails"])

    def tposed(self, phenotypes):
        """T-posed vertices (B, V, 3) and joints (B, 55, 3), pelvis at the origin."""
        Vs, Hs, Ts = self.rest(phenotypes)
        outV, outJ = [], []
        for V, H, T in zip(Vs, Hs, Ts):
            J = joint_positions(self.labels, H, self.bone_map)
            tips = {j: T[b] for j, b in self.tip_bones.items()}
            G = tpose_rotations(J, tips)
            Vp, Jp, _ = apply_world_rotations(G, J, self.W, V)
            off = Jp[0].copy()
            outV.append(Vp - off)
            outJ.append(Jp - off)
        return np.stack(outV), np.stack(outJ)

    def face_labels_mask(self, labels):
        from anny.face_segmentation import get_face_segmentation_mask
        return get_face_segmentation_mask(self.model, labels).cpu().numpy()


def solve_height(src, base):
    """Height phenotype that gives TARGET_HEIGHT (T-pose, floor to crown)."""
    def h(x):
        V, _ = src.tposed([dict(base, height=x)])
        return V[0, :, 1].max() - V[0, :, 1].min()
    lo, hi = 0.0, 1.0
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        if h(mid) < TARGET_HEIGHT:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


# ----------------------------------------------------------------------------- contact mesh
def body_component_faces(faces, n_vertices):
    """Faces of the largest connected piece (the skin; eyeballs and tongue are separate)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices,) * 2)
    n, lab = connected_components(A, directed=False)
    sizes = np.bincount(lab[faces[:, 0]], minlength=n)
    main = np.argmax(sizes)
    return faces[lab[faces[:, 0]] == main], n


def decimate_contact_mesh(V, faces, target_vertices, seed_reduction=None):
    """Quadric decimation to ~target_vertices, vertices snapped to distinct full-mesh
    vertices. Returns (contact_vertices (Vc,), contact_faces (Fc, 3))."""
    import fast_simplification
    import trimesh
    from scipy.spatial import cKDTree
    used = np.unique(faces)
    nv = len(used)
    remap = -np.ones(len(V), dtype=np.int64)
    remap[used] = np.arange(nv)
    sub_f = remap[faces]
    sub_v = V[used]
    reduction = seed_reduction or 1.0 - target_vertices / nv
    for attempt in range(6):
        pts, fcs = fast_simplification.simplify(sub_v.astype(np.float32), sub_f.astype(np.int32),
                                                target_reduction=reduction, agg=5)
        # distinct snapping: nearest unused full-mesh vertex, closest pairs first
        tree = cKDTree(sub_v)
        d, nn = tree.query(pts, k=16)
        order = np.argsort(d[:, 0])
        taken = np.zeros(nv, dtype=bool)
        snap = -np.ones(len(pts), dtype=np.int64)
        for i in order:
            for c in nn[i]:
                if not taken[c]:
                    taken[c] = True
                    snap[i] = c
                    break
        if (snap < 0).any():
            reduction -= 0.01
            continue
        mesh = trimesh.Trimesh(sub_v[snap], fcs, process=False)
        area = mesh.area_faces
        if mesh.is_watertight and mesh.is_winding_consistent and area.min() > 1e-10:
            return used[snap], fcs.astype(np.int64), mesh
        print(f"  decimation attempt {attempt}: watertight={mesh.is_watertight} "
              f"winding={mesh.is_winding_consistent} min_area={area.min():.2e}; retrying")
        reduction -= 0.005
    raise RuntimeError("could not build a watertight contact mesh")


def geodesic_far_bits(verts, faces, limit):
    """Packed bits (Vc, ceil(Vc/8)) of 'geodesic distance over mesh edges > limit'."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    w = np.linalg.norm(verts[e[:, 0]] - verts[e[:, 1]], axis=1)
    n = len(verts)
    G = sp.csr_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n))
    rows = []
    for s in range(0, n, 512):
        D = dijkstra(G, directed=False, indices=np.arange(s, min(n, s + 512)), limit=limit)
        rows.append(np.packbits(~(D <= limit), axis=1))
    return np.concatenate(rows)


# ----------------------------------------------------------------------------- main
def build(out_path, n_shape_samples=160, contact_target=6000, seed=0):
    t0 = time.time()
    src = AnnySource()
    print(f"anny loaded in {src.load_s:.1f} s; {len(src.labels)} bones, "
          f"{src.W.shape[0]} vertices, {len(src.faces)} triangles")
    base = dict(gender=0.5, age=0.78, muscle=0.5, weight=0.5, proportions=0.5)
    height_param = solve_height(src, base)
    pheno = dict(base, height=height_param)
    Vt, Jt = src.tposed([pheno])
    Vt, Jt = Vt[0], Jt[0]
    height = Vt[:, 1].max() - Vt[:, 1].min()
    print(f"height phenotype {height_param:.4f} -> {height:.4f} m")

    # sparse top-4 weights
    W = src.W
    top = np.argsort(-W, axis=1)[:, :4]
    topw = np.take_along_axis(W, top, 1)
    lost = 1.0 - topw.sum(1)
    topw /= topw.sum(1, keepdims=True)
    print(f"top-4 weights: max dropped weight {lost.max():.4f}, mean {lost.mean():.2e}")

    # shape space: PCA of T-posed random adults about the template
    rng = np.random.default_rng(seed)
    samples = []
    for _ in range(n_shape_samples):
        # adults: the height phenotype is steep (0.1 ~ 11 cm), so it is drawn narrowly
        # (about 8 cm standard deviation of stature together with the gender spread)
        samples.append(dict(gender=rng.uniform(0, 1), age=rng.uniform(0.7, 1.0),
                            muscle=rng.uniform(0.2, 0.8), weight=rng.uniform(0.2, 0.8),
                            height=float(np.clip(rng.normal(height_param, 0.065), 0.2, 0.6)),
                            proportions=rng.uniform(0.2, 0.8)))
    Vs, Js = [], []
    for i in range(0, n_shape_samples, 16):
        v, j = src.tposed(samples[i:i + 16])
        Vs.append(v)
        Js.append(j)
    Vs, Js = np.concatenate(Vs), np.concatenate(Js)
    X = np.concatenate([(Vs - Vt).reshape(len(Vs), -1), (Js - Jt).reshape(len(Js), -1)], 1)
    U, S, Vh = np.linalg.svd(X, full_matrices=False)
    std = S / np.sqrt(len(X))
    dirs = (Vh[:N_BETAS] * std[:N_BETAS, None]).T  # (3V + 3J, K)
    nV = Vt.shape[0]
    shapedirs = dirs[:3 * nV].reshape(nV, 3, N_BETAS)
    joint_shapedirs = dirs[3 * nV:].reshape(55, 3, N_BETAS)
    expl = (S[:N_BETAS] ** 2).sum() / (S ** 2).sum()
    hs = Vs[:, :, 1].max(1) - Vs[:, :, 1].min(1)
    print(f"shape PCA over {len(X)} bodies (stature {hs.mean():.3f} +- {hs.std():.3f} m, "
          f"{hs.min():.2f}..{hs.max():.2f}): {N_BETAS} components explain {expl:.4f} of "
          f"the variance; per-component std {np.round(std[:N_BETAS], 3).tolist()}")

    # contact mesh on the skin piece
    skin_faces, n_pieces = body_component_faces(src.faces, nV)
    cv, cf, cmesh = decimate_contact_mesh(Vt, skin_faces, contact_target)
    print(f"mesh pieces {n_pieces}; skin {len(np.unique(skin_faces))} verts; contact mesh "
          f"{len(cv)} verts {len(cf)} faces watertight={cmesh.is_watertight} "
          f"euler={cmesh.euler_number} volume={cmesh.volume:.4f}")
    # mask: no mouth cavity, eyes or tongue
    bad_faces = src.face_labels_mask(["mouth_cavity", "eye_cavity.L", "eye_cavity.R",
                                      "eye_front.L", "eye_back.L", "eye_front.R",
                                      "eye_back.R", "tongue"])
    bad_verts = np.zeros(nV, dtype=bool)
    bad_verts[np.unique(src.faces[bad_faces])] = True
    contact_mask = ~bad_verts[cv]
    print(f"contact mask: {int((~contact_mask).sum())} of {len(cv)} contact vertices masked")

    t = time.time()
    far = geodesic_far_bits(Vt[cv], cf, GEODESIC_FAR_M)
    print(f"geodesic far matrix in {time.time() - t:.1f} s")

    out = dict(
        v_template=Vt.astype(np.float32), faces=src.faces.astype(np.int32),
        joints_rest=Jt.astype(np.float32), parents=np.array(SMPLX_PARENTS, dtype=np.int32),
        joint_names=np.array(SMPLX_JOINT_NAMES),
        lbs_idx=top.astype(np.int16), lbs_w=topw.astype(np.float32),
        shapedirs=shapedirs.astype(np.float32), joint_shapedirs=joint_shapedirs.astype(np.float32),
        contact_vertices=cv.astype(np.int32), contact_faces=cf.astype(np.int32),
        contact_mask=contact_mask, contact_geodesic_far=far,
        contact_geodesic_far_m=np.float32(GEODESIC_FAR_M),
        licence=np.array(LICENCE), attribution=np.array(ATTRIBUTION),
        source=np.array(f"anny {_anny_version()} rig=makehuman topology=default "
                        f"phenotype {pheno}"),
    )
    np.savez_compressed(out_path, **out)
    size = Path(out_path).stat().st_size
    print(f"wrote {out_path} ({size / 1e6:.2f} MB) in {time.time() - t0:.1f} s")
    return out


def _anny_version():
    import importlib.metadata
    return importlib.metadata.version("anny")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(REPO / "models" / "body_free.npz"))
    ap.add_argument("--shape-samples", type=int, default=160)
    ap.add_argument("--contact-vertices", type=int, default=6000)
    args = ap.parse_args(argv)
    build(args.out, args.shape_samples, args.contact_vertices)


if __name__ == "__main__":
    main()
