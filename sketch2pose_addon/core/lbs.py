"""Linear blend skinning maths (torch): axis-angle, forward kinematics, skinning.

Conventions are SMPL-X's: each joint's rotation is relative to its parent and acts about the
joint's rest position; the rest (zero) pose is the template itself.
"""
import torch


def batch_rodrigues(axis_angle: torch.Tensor) -> torch.Tensor:
    """Axis-angle vectors (..., 3) -> rotation matrices (..., 3, 3).

    Safe and differentiable at zero: for small angles the Taylor series of sin(t)/t and
    (1 - cos t)/t^2 is used, so the gradient at the zero pose is exact.
    """
    shape = axis_angle.shape[:-1]
    aa = axis_angle.reshape(-1, 3)
    theta2 = (aa * aa).sum(-1, keepdim=True)
    small = theta2 < 1e-8
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = torch.sqrt(theta2_safe)
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2_safe)
    x, y, z = aa.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(-1, 3, 3)
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand_as(K)
    R = eye + a[..., None] * K + b[..., None] * (K @ K)
    return R.reshape(*shape, 3, 3)


def _parent_list(parents):
    if isinstance(parents, torch.Tensor):
        return [int(p) for p in parents.tolist()]
    return [int(p) for p in parents]


_LEVELS = {}


def _levels(par):
    """Joints grouped by depth in the tree: [(joint indices, their parents)], cached."""
    key = tuple(par)
    if key not in _LEVELS:
        depth = [0] * len(par)
        for j in range(1, len(par)):
            if not 0 <= par[j] < j:
                raise ValueError("parents must list every parent before its children")
            depth[j] = depth[par[j]] + 1
        levels = []
        for d in range(1, max(depth) + 1):
            js = [j for j in range(len(par)) if depth[j] == d]
            levels.append((torch.tensor(js), torch.tensor([par[j] for j in js])))
        _LEVELS[key] = levels
    return _LEVELS[key]


def forward_kinematics(rot_mats: torch.Tensor, joints_rest: torch.Tensor, parents):
    """Pose a skeleton.

    rot_mats (B, J, 3, 3) local rotations (joint 0: the root's global rotation);
    joints_rest (J, 3) or (B, J, 3); parents (J,) with parents[0] == -1 and every parent
    listed before its children.
    Returns posed joints (B, J, 3) and world transforms (B, J, 4, 4) (rotation and posed
    joint position of each joint frame).
    """
    par = _parent_list(parents)
    B, J = rot_mats.shape[:2]
    if joints_rest.dim() == 2:
        joints_rest = joints_rest.unsqueeze(0).expand(B, -1, -1)
    rel = torch.cat([joints_rest[:, :1],
                     joints_rest[:, 1:] - joints_rest[:, torch.tensor(par[1:])]], dim=1)
    # one batched step per tree level (11 for SMPL-X) instead of one per joint
    Rw = rot_mats
    tw = rel
    for js, ps in _levels(par):
        Rp = Rw[:, ps]
        Rw = Rw.index_copy(1, js, Rp @ rot_mats[:, js])
        tw = tw.index_copy(1, js, tw[:, ps] + (Rp @ rel[:, js, :, None])[..., 0])
    T = torch.cat([torch.cat([Rw, tw[..., None]], dim=-1),
                   torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=Rw.dtype,
                                device=Rw.device).expand(B, J, 1, 4)], dim=-2)
    return tw, T


def skinning_transforms(world: torch.Tensor, joints_rest: torch.Tensor) -> torch.Tensor:
    """World transforms (B, J, 4, 4) -> transforms that map rest points to posed points."""
    if joints_rest.dim() == 2:
        joints_rest = joints_rest.unsqueeze(0).expand(world.shape[0], -1, -1)
    A = world.clone()
    A[..., :3, 3] = world[..., :3, 3] - (world[..., :3, :3] @ joints_rest[..., None])[..., 0]
    return A


def skin_points(points: torch.Tensor, A: torch.Tensor, weights=None, idx=None, w=None):
    """Blend the skinning transforms A (B, J, 4, 4) over rest points (B|1, N, 3).

    Either dense ``weights`` (N, J) or sparse ``idx`` (N, K) long + ``w`` (N, K).
    """
    B = A.shape[0]
    if weights is not None:
        T = torch.einsum("nj,bjk->bnk", weights, A.reshape(B, -1, 16)).reshape(B, -1, 4, 4)
    else:
        T = (A[:, idx] * w[None, :, :, None, None]).sum(2)
    return (T[..., :3, :3] @ points[..., None])[..., 0] + T[..., :3, 3]


def lbs(rot_mats: torch.Tensor, v_template: torch.Tensor, joints_rest: torch.Tensor, parents,
        lbs_weights: torch.Tensor, shapedirs=None, betas=None, joint_shapedirs=None):
    """Linear blend skinning.

    rot_mats (B, J, 3, 3); v_template (V, 3); joints_rest (J, 3); lbs_weights (V, J).
    With ``betas`` (B, K) and ``shapedirs`` (V, 3, K) the rest shape is v_template +
    shapedirs @ betas, and the rest joints move by ``joint_shapedirs`` (J, 3, K) when given.
    Returns (vertices (B, V, 3), joints (B, J, 3), world transforms (B, J, 4, 4)).
    """
    B = rot_mats.shape[0]
    v = v_template.unsqueeze(0)
    j = joints_rest.unsqueeze(0)
    if betas is not None and shapedirs is not None:
        v = v + torch.einsum("vck,bk->bvc", shapedirs, betas)
        if joint_shapedirs is not None:
            j = j + torch.einsum("jck,bk->bjc", joint_shapedirs, betas)
    j = j.expand(B, -1, -1)
    joints, world = forward_kinematics(rot_mats, j, parents)
    A = skinning_transforms(world, j)
    verts = skin_points(v.expand(B, -1, -1), A, weights=lbs_weights)
    return verts, joints, world
