"""The body model: SMPL-X joint layout and parameters over a skinned mesh (torch, float32).

``load_body()`` gives the free body shipped as ``models/body_free.npz`` (built from anny by
``models/build_body.py``); ``load_body("…/SMPLX_NEUTRAL.npz")`` loads a user's own SMPL-X
model file (the standard layout) through the same interface.
"""
import functools
from pathlib import Path

import numpy as np
import torch

from . import lbs as _lbs
from .joint_names import SMPLX_JOINT_NAMES, SMPLX_PARAM_SIZES, SMPLX_PARENTS
from .paths import model_file

FREE_BODY_FILE = "body_free.npz"
N_JOINTS = 55
_POSE_ORDER = ("global_orient", "body_pose", "jaw_pose", "leye_pose", "reye_pose",
               "left_hand_pose", "right_hand_pose")


class BodyFileError(ValueError):
    """A body model file that is missing or not a body model."""


class BodyModel:
    """A skinned body in the SMPL-X joint layout.

    Attributes (torch): v_template (V,3), faces (F,3) long, joints_rest (55,3), parents (55,)
    long, lbs_weights (V,55), shapedirs (V,3,B) or None, joint_shapedirs (55,3,B) or None,
    posedirs (P,V*3) or None (SMPL-X pose correctives), contact_vertices (Vc,) long,
    contact_faces (Fc,3) long into contact_vertices order, contact_mask (Vc,) bool.
    """

    def __init__(self, v_template, faces, joints_rest, lbs_weights, parents=SMPLX_PARENTS,
                 shapedirs=None, joint_shapedirs=None, posedirs=None, contact_vertices=None,
                 contact_faces=None, contact_mask=None, contact_geodesic_far_bits=None,
                 geodesic_far_m=0.30, name="body", licence="", attribution=""):
        f32 = lambda x: None if x is None else torch.as_tensor(np.asarray(x), dtype=torch.float32)  # noqa: E731
        self.v_template = f32(v_template)
        self.faces = torch.as_tensor(np.asarray(faces), dtype=torch.long)
        self.joints_rest = f32(joints_rest)
        self.parents = torch.as_tensor(np.asarray(parents), dtype=torch.long)
        self.lbs_weights = f32(lbs_weights)
        self.shapedirs = f32(shapedirs)
        self.joint_shapedirs = f32(joint_shapedirs)
        self.posedirs = f32(posedirs)
        V = self.v_template.shape[0]
        if contact_vertices is None:
            contact_vertices = np.arange(V)
            contact_faces = self.faces.numpy()
        self.contact_vertices = torch.as_tensor(np.asarray(contact_vertices), dtype=torch.long)
        self.contact_faces = torch.as_tensor(np.asarray(contact_faces), dtype=torch.long)
        if contact_mask is None:
            contact_mask = np.ones(len(self.contact_vertices), dtype=bool)
        self.contact_mask = torch.as_tensor(np.asarray(contact_mask), dtype=torch.bool)
        self._far_bits = contact_geodesic_far_bits
        self._far = None
        self.geodesic_far_m = float(geodesic_far_m)
        self.name = name
        self.licence = licence
        self.attribution = attribution
        self.joint_names = SMPLX_JOINT_NAMES
        self._parent_list = [int(p) for p in self.parents.tolist()]
        self._check()
        # contact-vertex slices for fast skinning of the contact mesh only
        self.contact_weights = self.lbs_weights[self.contact_vertices]
        self.contact_template = self.v_template[self.contact_vertices]
        self.contact_shapedirs = (None if self.shapedirs is None
                                  else self.shapedirs[self.contact_vertices])

    def _check(self):
        V = self.v_template.shape[0]
        problems = []
        if self.v_template.shape != (V, 3):
            problems.append(f"v_template has shape {tuple(self.v_template.shape)}")
        if self.joints_rest.shape != (N_JOINTS, 3):
            problems.append(f"joints_rest has shape {tuple(self.joints_rest.shape)}, not (55, 3)")
        if self.lbs_weights.shape != (V, N_JOINTS):
            problems.append(f"lbs_weights has shape {tuple(self.lbs_weights.shape)}, "
                            f"not ({V}, 55)")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or int(self.faces.max()) >= V:
            problems.append("faces are not (F, 3) indices into the vertices")
        if self._parent_list != list(SMPLX_PARENTS):
            problems.append("parents are not the SMPL-X kinematic tree")
        if self.shapedirs is not None and self.shapedirs.shape[:2] != (V, 3):
            problems.append(f"shapedirs has shape {tuple(self.shapedirs.shape)}")
        if int(self.contact_vertices.max()) >= V or int(self.contact_faces.max()) >= len(
                self.contact_vertices):
            problems.append("contact mesh indices out of range")
        if problems:
            raise BodyFileError(f"{self.name}: not a usable body model: " + "; ".join(problems))

    # ------------------------------------------------------------------ properties
    @property
    def num_betas(self) -> int:
        return 0 if self.shapedirs is None else int(self.shapedirs.shape[2])

    @property
    def contact_geodesic_far(self) -> torch.Tensor:
        """(Vc, Vc) bool: geodesic distance on the contact mesh > geodesic_far_m (computed
        on first use when the file does not store it)."""
        if self._far is None:
            n = len(self.contact_vertices)
            if self._far_bits is not None:
                far = np.unpackbits(np.asarray(self._far_bits), axis=1, count=n).astype(bool)
            else:
                far = geodesic_far(self.contact_template.numpy(), self.contact_faces.numpy(),
                                   self.geodesic_far_m)
            self._far = torch.from_numpy(far)
        return self._far

    # ------------------------------------------------------------------ posing
    def rotations(self, global_orient, body_pose, left_hand_pose=None, right_hand_pose=None,
                  jaw_pose=None, leye_pose=None, reye_pose=None):
        """SMPL-X axis-angle parameters -> local rotation matrices (B, 55, 3, 3)."""
        params = dict(global_orient=global_orient, body_pose=body_pose, jaw_pose=jaw_pose,
                      leye_pose=leye_pose, reye_pose=reye_pose,
                      left_hand_pose=left_hand_pose, right_hand_pose=right_hand_pose)
        B, ref = None, None
        for k in _POSE_ORDER:
            if params[k] is not None:
                x = torch.as_tensor(params[k])
                if x.ndim == 1:
                    x = x.unsqueeze(0)
                if x.shape[-1] != SMPLX_PARAM_SIZES[k]:
                    raise ValueError(f"{k} must have {SMPLX_PARAM_SIZES[k]} values per body, "
                                     f"got shape {tuple(x.shape)}")
                params[k] = x
                B = x.shape[0] if B is None else max(B, x.shape[0])
                ref = x if ref is None else ref
        if B is None:
            raise ValueError("no pose parameters given")
        dtype = ref.dtype if ref.is_floating_point() else torch.float32
        full = torch.cat([
            (params[k] if params[k] is not None
             else torch.zeros(B, SMPLX_PARAM_SIZES[k], dtype=dtype, device=ref.device)
             ).to(dtype).expand(B, -1)
            for k in _POSE_ORDER], dim=1)
        return _lbs.batch_rodrigues(full.reshape(B, N_JOINTS, 3))

    def shaped(self, betas, B, dtype=torch.float32):
        """Rest vertices (B|1, V, 3) and rest joints (B|1, 55, 3) for ``betas``."""
        v = self.v_template.to(dtype).unsqueeze(0)
        j = self.joints_rest.to(dtype).unsqueeze(0)
        if betas is not None and self.shapedirs is not None:
            betas = torch.as_tensor(betas).to(dtype)
            if betas.ndim == 1:
                betas = betas.unsqueeze(0)
            k = min(betas.shape[1], self.num_betas)
            v = v + torch.einsum("vck,bk->bvc", self.shapedirs[..., :k].to(dtype), betas[:, :k])
            if self.joint_shapedirs is not None:
                j = j + torch.einsum("jck,bk->bjc", self.joint_shapedirs[..., :k].to(dtype),
                                     betas[:, :k])
        return v, j

    def _pose(self, global_orient, body_pose, left_hand_pose, right_hand_pose, jaw_pose,
              leye_pose, reye_pose, betas, transl):
        R = self.rotations(global_orient, body_pose, left_hand_pose, right_hand_pose,
                           jaw_pose, leye_pose, reye_pose)
        B = R.shape[0]
        j_rest = self.joints_rest.to(R.dtype).unsqueeze(0)
        if betas is not None and self.shapedirs is not None and self.joint_shapedirs is not None:
            _, j_rest = self.shaped(betas, B, R.dtype)
        j_rest = j_rest.expand(B, -1, -1)
        joints, world = _lbs.forward_kinematics(R, j_rest, self._parent_list)
        A = _lbs.skinning_transforms(world, j_rest)
        if transl is not None:
            t = torch.as_tensor(transl).to(R.dtype).reshape(-1, 1, 3)
            joints = joints + t
            A = A.clone()
            A[..., :3, 3] = A[..., :3, 3] + t
        return R, A, joints

    def forward(self, global_orient, body_pose, left_hand_pose=None, right_hand_pose=None,
                jaw_pose=None, leye_pose=None, reye_pose=None, betas=None, transl=None,
                return_verts=True):
        """Pose the body. Arguments are batched (B, n) axis-angle in SMPL-X order and
        names (``body_pose`` (B, 63): the 21 body joints after the pelvis). Returns
        (vertices (B, V, 3) or None, joints (B, 55, 3)) in the body frame rotated by
        ``global_orient`` about the pelvis and moved by ``transl``."""
        R, A, joints = self._pose(global_orient, body_pose, left_hand_pose, right_hand_pose,
                                  jaw_pose, leye_pose, reye_pose, betas, transl)
        if not return_verts:
            return None, joints
        B = R.shape[0]
        v, _ = self.shaped(betas, B, R.dtype)
        if self.posedirs is not None:
            eye = torch.eye(3, dtype=R.dtype, device=R.device)
            feat = (R[:, 1:] - eye).reshape(B, -1)
            v = v + (feat @ self.posedirs.to(R.dtype)).reshape(B, -1, 3)
        verts = _lbs.skin_points(v.expand(B, -1, -1), A, weights=self.lbs_weights.to(R.dtype))
        return verts, joints

    __call__ = forward

    def contact_forward(self, global_orient, body_pose, left_hand_pose=None,
                        right_hand_pose=None, jaw_pose=None, leye_pose=None, reye_pose=None,
                        betas=None, transl=None):
        """Like ``forward`` but skins only the contact mesh vertices: returns
        (contact vertices (B, Vc, 3), joints (B, 55, 3)). Pose correctives are left out."""
        R, A, joints = self._pose(global_orient, body_pose, left_hand_pose, right_hand_pose,
                                  jaw_pose, leye_pose, reye_pose, betas, transl)
        v = self.contact_template.to(R.dtype).unsqueeze(0)
        if betas is not None and self.contact_shapedirs is not None:
            betas = torch.as_tensor(betas).to(R.dtype)
            betas = betas.reshape(-1, betas.shape[-1])
            k = min(betas.shape[1], self.num_betas)
            v = v + torch.einsum("vck,bk->bvc", self.contact_shapedirs[..., :k].to(R.dtype),
                                 betas[:, :k])
        verts = _lbs.skin_points(v.expand(R.shape[0], -1, -1), A,
                                 weights=self.contact_weights.to(R.dtype))
        return verts, joints

    def zero_pose(self, batch_size=1):
        """A dict of zero SMPL-X parameters (the T-pose)."""
        return {k: torch.zeros(batch_size, n) for k, n in SMPLX_PARAM_SIZES.items()}


def geodesic_far(verts, faces, limit):
    """(V, V) bool: edge-path (Dijkstra) distance over the mesh > limit; disconnected = far."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra
    faces = np.asarray(faces)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    w = np.linalg.norm(verts[e[:, 0]] - verts[e[:, 1]], axis=1)
    n = len(verts)
    G = sp.csr_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n))
    out = np.empty((n, n), dtype=bool)
    for s in range(0, n, 512):
        D = dijkstra(G, directed=False, indices=np.arange(s, min(n, s + 512)), limit=limit)
        out[s:s + 512] = ~(D <= limit)
    return out


# ---------------------------------------------------------------------- loading
def _text(x):
    return str(np.asarray(x)) if x is not None else ""


def _load_free(data, name):
    V = data["v_template"].shape[0]
    W = np.zeros((V, N_JOINTS), dtype=np.float32)
    idx = data["lbs_idx"].astype(np.int64)
    np.put_along_axis(W, idx, data["lbs_w"].astype(np.float32), axis=1)
    # np.put_along_axis keeps the last write on repeated indices; top-k indices are distinct
    return BodyModel(
        v_template=data["v_template"], faces=data["faces"], joints_rest=data["joints_rest"],
        lbs_weights=W, parents=data["parents"],
        shapedirs=data["shapedirs"] if "shapedirs" in data else None,
        joint_shapedirs=data["joint_shapedirs"] if "joint_shapedirs" in data else None,
        contact_vertices=data["contact_vertices"], contact_faces=data["contact_faces"],
        contact_mask=data["contact_mask"],
        contact_geodesic_far_bits=data["contact_geodesic_far"]
        if "contact_geodesic_far" in data else None,
        geodesic_far_m=float(data["contact_geodesic_far_m"])
        if "contact_geodesic_far_m" in data else 0.30,
        name=name, licence=_text(data.get("licence")),
        attribution=_text(data.get("attribution")))


def _load_smplx(data, name, num_betas=10):
    v = data["v_template"].astype(np.float64)
    Jreg = data["J_regressor"]
    if hasattr(Jreg, "toarray"):
        Jreg = Jreg.toarray()
    Jreg = np.asarray(Jreg, dtype=np.float64)
    if Jreg.shape[0] < N_JOINTS:
        raise BodyFileError(f"{name}: J_regressor has {Jreg.shape[0]} joints; an SMPL-X "
                            "model has 55")
    Jreg = Jreg[:N_JOINTS]
    parents = np.asarray(data["kintree_table"])[0][:N_JOINTS].astype(np.int64)
    parents[0] = -1
    if list(parents) != list(SMPLX_PARENTS):
        raise BodyFileError(f"{name}: kintree_table is not the SMPL-X kinematic tree")
    W = np.asarray(data["weights"], dtype=np.float64)[:, :N_JOINTS]
    shapedirs = joint_shapedirs = None
    if "shapedirs" in data:
        sd = np.asarray(data["shapedirs"], dtype=np.float64)[:, :, :num_betas]
        shapedirs = sd
        joint_shapedirs = np.einsum("jv,vck->jck", Jreg, sd)
    posedirs = None
    if "posedirs" in data:
        pd = np.asarray(data["posedirs"], dtype=np.float64)
        P = pd.shape[-1]
        posedirs = pd.reshape(-1, P).T  # (P, V*3)
        if P != 9 * (N_JOINTS - 1):
            raise BodyFileError(f"{name}: posedirs has {P} pose features, expected "
                                f"{9 * (N_JOINTS - 1)}")
    return BodyModel(v_template=v, faces=np.asarray(data["f"]).astype(np.int64),
                     joints_rest=Jreg @ v, lbs_weights=W, parents=parents,
                     shapedirs=shapedirs, joint_shapedirs=joint_shapedirs, posedirs=posedirs,
                     name=name, licence="user-supplied SMPL-X model (its own licence applies)")


def load_body(path=None) -> BodyModel:
    """Load the free body (``path`` None) or a body model file.

    A ``.npz`` holding ``v_template, f, J_regressor, weights, kintree_table`` (the standard
    SMPL-X layout, e.g. ``SMPLX_NEUTRAL.npz``) is loaded as SMPL-X with flat-hand-mean
    semantics (zero hand pose = flat hand); a file in this project's layout (as written by
    ``models/build_body.py``) as the free body. Raises ``BodyFileError`` (a ValueError) with
    a one-line reason for a missing or unusable file.
    """
    if path is None:
        try:
            path = model_file(FREE_BODY_FILE)
        except FileNotFoundError as e:
            raise BodyFileError(str(e)) from None
    path = Path(path)
    if not path.is_file():
        raise BodyFileError(f"body model file not found: {path}")
    if path.suffix.lower() != ".npz":
        raise BodyFileError(f"{path.name}: a body model must be an .npz file "
                            "(e.g. SMPLX_NEUTRAL.npz)")
    wanted = {"v_template", "faces", "f", "joints_rest", "parents", "lbs_idx", "lbs_w",
              "shapedirs", "joint_shapedirs", "posedirs", "contact_vertices", "contact_faces",
              "contact_mask", "contact_geodesic_far", "contact_geodesic_far_m", "licence",
              "attribution", "J_regressor", "weights", "kintree_table"}
    try:
        # only the arrays a body needs: SMPL-X files also hold pickled extras
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files if k in wanted}
    except Exception as e:  # zipfile/pickle/format errors all mean the same to the user
        raise BodyFileError(f"{path.name}: cannot read as a body model ({e})") from None
    smplx_keys = {"v_template", "f", "J_regressor", "weights", "kintree_table"}
    free_keys = {"v_template", "faces", "joints_rest", "lbs_idx", "lbs_w", "contact_vertices",
                 "contact_faces", "contact_mask"}
    try:
        if free_keys <= set(data):
            return _load_free(data, path.name)
        if smplx_keys <= set(data):
            return _load_smplx(data, path.name)
    except BodyFileError:
        raise
    except (ValueError, IndexError, KeyError, TypeError) as e:
        raise BodyFileError(f"{path.name}: not a usable body model ({e})") from None
    missing = sorted(smplx_keys - set(data))
    raise BodyFileError(f"{path.name}: not a body model file (missing SMPL-X keys: "
                        f"{', '.join(missing)})")


@functools.lru_cache(maxsize=4)
def get_body(path=None) -> BodyModel:
    """``load_body(path)`` loaded once per path and shared (the fit's, the preview's, the
    scene's body)."""
    return load_body(path)

