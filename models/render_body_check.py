"""Render the body asset for a visual check: T-pose front/side with joints, hand close-ups,
a posed example and the contact mesh. Writes PNGs into --out (default /tmp/body_check).

    .venv/bin/python -m models.render_body_check [--body models/body_free.npz]
"""
import argparse
from pathlib import Path

import cv2
import numpy as np
import torch


from sketch2pose_addon.core.body_model import load_body
from sketch2pose_addon.core.joint_names import SMPLX_INDEX


def view_matrix(name):
    """Rows: image right, image up, toward the camera (orthographic)."""
    if name == "front":
        return np.eye(3)
    if name == "side":  # camera on the character's right (-X), face toward image right
        return np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]])
    if name == "top":
        return np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    raise ValueError(name)


def render(verts, faces, joints=None, parents=None, view="front", size=700, box=None,
           color=(200, 180, 160), face_colors=None):
    M = view_matrix(view)
    p = verts @ M.T
    pj = None if joints is None else joints @ M.T
    if box is None:
        lo, hi = p[:, :2].min(0), p[:, :2].max(0)
    else:
        lo, hi = np.asarray(box[0]), np.asarray(box[1])
    scale = 0.9 * size / (hi - lo).max()
    ctr = (lo + hi) / 2

    def px(q):
        x = (q[:, 0] - ctr[0]) * scale + size / 2
        y = size / 2 - (q[:, 1] - ctr[1]) * scale
        return np.stack([x, y], 1)

    img = np.full((size, size, 3), 255, np.uint8)
    tri = p[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    front = n[:, 2] > 0
    light = np.clip(0.25 + 0.75 * n @ np.array([0.3, 0.4, 0.87]), 0.1, 1.0)
    depth = tri[:, :, 2].mean(1)
    order = np.argsort(depth)
    P2 = px(p)
    for f in order:
        if not front[f]:
            continue
        c = np.asarray(face_colors[f] if face_colors is not None else color) * light[f]
        cv2.fillConvexPoly(img, np.round(P2[faces[f]] * 4).astype(np.int32),
                           tuple(int(x) for x in c[::-1]), lineType=cv2.LINE_AA, shift=2)
    if pj is not None:
        J2 = px(pj)
        for j, par in enumerate(parents):
            if par >= 0:
                cv2.line(img, tuple(np.round(J2[j]).astype(int)),
                         tuple(np.round(J2[par]).astype(int)), (40, 40, 200), 1, cv2.LINE_AA)
        for j in range(len(J2)):
            cv2.circle(img, tuple(np.round(J2[j]).astype(int)), 3, (0, 0, 255), -1,
                       cv2.LINE_AA)
    return img


def label(img, text):
    cv2.putText(img, text, (10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 2)
    return img


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--body", default=None)
    ap.add_argument("--out", default="/tmp/body_check")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    body = load_body(args.body)
    V = body.v_template.numpy()
    F = body.faces.numpy()
    J = body.joints_rest.numpy()
    par = body.parents.tolist()

    front = label(render(V, F, J, par, "front"), "T-pose front")
    side = label(render(V, F, J, par, "side"), "T-pose side (faces right)")
    cv2.imwrite(str(out / "tpose_front_side.png"), np.concatenate([front, side], 1))

    # hand close-ups (left hand from above and from the front)
    wr = J[SMPLX_INDEX["left_wrist"]]
    box = ([wr[0] - 0.03, wr[1] - 0.12], [wr[0] + 0.22, wr[1] + 0.12])
    top = render(V, F, J, par, "front", box=box)
    boxt = ([wr[0] - 0.03, -wr[2] - 0.12], [wr[0] + 0.22, -wr[2] + 0.12])
    up = render(V, F, J, par, "top", box=boxt)
    cv2.imwrite(str(out / "left_hand_front_top.png"),
                np.concatenate([label(top, "left hand, front"), label(up, "left hand, top")], 1))

    # a posed example: arms down and forward, knee raised, head turned, fingers curled
    z = body.zero_pose()
    bp = z["body_pose"].reshape(21, 3)

    def setj(name, aa):
        bp[SMPLX_INDEX[name] - 1] = torch.tensor(aa, dtype=torch.float32)
    setj("left_shoulder", [0, 0, -1.1])
    setj("right_shoulder", [0, -0.8, 0.6])
    setj("right_elbow", [0, -1.6, 0])
    setj("left_hip", [-1.2, 0, 0])
    setj("left_knee", [1.5, 0, 0])
    setj("neck", [0, 0.5, 0])
    setj("spine2", [0.2, 0, 0])
    z["body_pose"] = bp.reshape(1, 63)
    lh = torch.zeros(15, 3)
    lh[[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11], 2] = 0.9
    z["left_hand_pose"] = lh.reshape(1, 45)
    z["global_orient"] = torch.tensor([[0.0, 0.4, 0.0]])
    v, j = body(**z)
    v, j = v[0].numpy(), j[0].numpy()
    pf = label(render(v, F, j, par, "front"), "posed front")
    ps = label(render(v, F, j, par, "side"), "posed side")
    cv2.imwrite(str(out / "posed_front_side.png"), np.concatenate([pf, ps], 1))

    # contact mesh with masked vertices in blue
    cvid = body.contact_vertices.numpy()
    cf = body.contact_faces.numpy()
    mask = body.contact_mask.numpy()
    fc = np.where((~mask[cf]).any(1)[:, None], [[90, 120, 230]], [[200, 180, 160]])
    cfr = label(render(V[cvid], cf, view="front", face_colors=fc), "contact mesh")
    head = J[SMPLX_INDEX["head"]]
    hb = ([-0.13, head[1] - 0.08], [0.13, head[1] + 0.18])
    chd = label(render(V[cvid], cf, view="front", box=hb, face_colors=fc), "contact mesh head")
    cv2.imwrite(str(out / "contact_mesh.png"), np.concatenate([cfr, chd], 1))
    # shape space: betas 0 and 1 at -2 / +2 standard deviations, front view, same scale
    imgs = []
    if body.num_betas:
        box = ([-1.0, -1.15], [1.0, 1.1])
        for k in (0, 1, 2):
            for s in (-2.0, 2.0):
                b = torch.zeros(1, body.num_betas)
                b[0, k] = s
                vb, jb = body(**{**body.zero_pose(), "betas": b})
                im = render(vb[0].numpy(), F, jb[0].numpy(), par, "front", size=400, box=box)
                imgs.append(label(im, f"beta{k} {s:+.0f}"))
        cv2.imwrite(str(out / "shape_space.png"),
                    np.concatenate([np.concatenate(imgs[:3], 1), np.concatenate(imgs[3:], 1)]))

    # shoulder and armpit close-up (front and back) of the baked T-pose
    sh = J[SMPLX_INDEX["left_shoulder"]]
    boxs = ([sh[0] - 0.2, sh[1] - 0.2], [sh[0] + 0.2, sh[1] + 0.15])
    back = np.array([[-1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]])
    fr = label(render(V, F, J, par, "front", box=boxs), "left shoulder, front")
    bk = label(render(V @ back.T, F, J @ back.T, par, "front",
                      box=([-sh[0] - 0.2, sh[1] - 0.2], [-sh[0] + 0.2, sh[1] + 0.15])),
               "left shoulder, back")
    cv2.imwrite(str(out / "shoulder.png"), np.concatenate([fr, bk], 1))
    print("wrote", sorted(str(p) for p in out.glob("*.png")))


if __name__ == "__main__":
    main()
