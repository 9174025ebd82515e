"""Self-contact terms: inside-test agreement and speed, per-iteration cost of E_cont3D, and the
cost of the contact terms inside a whole fit.

    .venv/bin/python tests/bench/bench_self_contact.py [--out /tmp/self_contact_bench] [--skip-fit]
    .venv/bin/python tests/bench/bench_self_contact.py --heldout 20   # contacts on held-out poses

On the free body's contact mesh, posed with a hand pushed into the torso (and one with the
hand resting on the belly): compares the three inside tests of ``contact_search.inside_mask``
against brute-force generalized winding numbers (agreement, ms), then times the contact terms
over a 60-iteration loop (forward + backward, refresh every k iterations). Writes a PNG of the
posed body with contact / inside / region vertices coloured. One thread for the terms.
Last, ``pose_from_keypoints`` on keypoints projected from a hand-on-knee pose with a heatmap blob
over the wrist and the knee: fit time with and without contacts (2 threads), the wrist-knee
distance, and a picture of both results.
``--heldout N``: N held-out CMU poses (``models/work/cmu_smplx.npz``) with a hand within 2 cm of
the body outside its own arm, from random views, exact joints, a contact heatmap made from the
true pose's contacts (a blob at each contact); fitted with and without the contact terms:
contacts kept, gaps, penetration, free hands pulled onto the body, bone error, time.
"""
import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from sketch2pose_addon.core.body_model import load_body  # noqa: E402
from sketch2pose_addon.core.joint_names import SMPLX_INDEX  # noqa: E402
from sketch2pose_addon.core.contact_search import (  # noqa: E402
    INSIDE_OFFSET, inside_mask, vertex_normals)
from sketch2pose_addon.core.self_contact import SelfContactLoss  # noqa: E402

# body_pose entries (axis-angle) of the test poses, SMPL-X joint names
POSES = {
    "hand_in_torso": {"left_shoulder": [0.5, -0.684, -1.262], "left_elbow": [0.531, -1.894, -0.495],
                      "right_hip": [-1.2, 0.0, 0.0], "right_knee": [1.6, 0.0, 0.0]},
    "hand_on_belly": {"left_shoulder": [0.292, -0.729, -0.952],
                      "left_elbow": [0.446, -1.878, -0.433],
                      "right_hip": [-1.2, 0.0, 0.0], "right_knee": [1.6, 0.0, 0.0]},
}


def body_pose(entries: dict) -> torch.Tensor:
    bp = torch.zeros(1, 63)
    for name, v in entries.items():
        i = SMPLX_INDEX[name] - 1
        bp[0, 3 * i:3 * i + 3] = torch.tensor(v)
    return bp


def posed_contact_mesh(body, entries):
    v, j = body.contact_forward(torch.zeros(1, 3), body_pose(entries))
    return v[0], j[0]


def render(verts, faces, vcolors, view=np.eye(3), size=600):
    """Orthographic painter's-algorithm raster (OpenCV), per-vertex colours averaged per face."""
    p = verts @ view.T
    lo, hi = p[:, :2].min(0), p[:, :2].max(0)
    s = 0.92 * size / (hi - lo).max()
    c = (lo + hi) / 2
    P = np.stack([(p[:, 0] - c[0]) * s + size / 2, size / 2 - (p[:, 1] - c[1]) * s], 1)
    tri = p[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    light = np.clip(0.3 + 0.7 * n @ np.array([0.3, 0.4, 0.87]), 0.15, 1.0)
    img = np.full((size, size, 3), 255, np.uint8)
    fcol = vcolors[faces].mean(1)
    for f in np.argsort(tri[:, :, 2].mean(1)):
        if n[f, 2] <= 0:
            continue
        col = tuple(int(x) for x in (fcol[f] * light[f])[::-1])
        cv2.fillConvexPoly(img, np.round(P[faces[f]] * 4).astype(np.int32), col,
                           cv2.LINE_AA, shift=2)
    return img


SIDE = np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]])   # camera on the character's right


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="/tmp/self_contact_bench")
    ap.add_argument("--iterations", type=int, default=60)
    ap.add_argument("--skip-fit", action="store_true")
    ap.add_argument("--heldout", type=int, default=0,
                    help="only the held-out contact fits, on this many poses")
    ap.add_argument("--threads", type=int, default=1, help="torch threads for the held-out fits")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    body = load_body()
    if args.heldout:
        return heldout_contacts(body, Path(args.out), args.heldout, threads=args.threads)
    faces = body.contact_faces.numpy()
    print(f"contact mesh: {len(body.contact_vertices)} vertices, {len(faces)} faces; "
          f"load average {os.getloadavg()[0]:.1f}")

    for name, entries in POSES.items():
        v, _ = posed_contact_mesh(body, entries)
        vn = v.numpy().astype(np.float64)
        normals = vertex_normals(v[None], body.contact_faces)[0].numpy()
        pts = vn + INSIDE_OFFSET * normals
        loss = SelfContactLoss.for_body(body)
        st = loss._refresh(v)
        cand = st["cand"].numpy()
        print(f"\n[{name}] candidates (far vertex within {loss.radius * 100:.0f} cm): {len(cand)}")
        t = time.perf_counter()
        ref_all = inside_mask(vn, faces, pts, "winding")
        t_wn_all = time.perf_counter() - t
        print(f"  winding numbers, all {len(vn)} vertices: {t_wn_all * 1e3:.0f} ms, "
              f"{int(ref_all.sum())} inside")
        ref = ref_all[cand]
        for method in ("winding", "rays", "normal"):
            partner = None
            if method == "normal":
                partner = st["nbr"][:, 0].numpy()          # the nearest far vertex
            reps = 1 if method == "winding" else 5
            t = time.perf_counter()
            for _ in range(reps):
                got = inside_mask(vn, faces, pts[cand], method, partner, normals)
            ms = (time.perf_counter() - t) / reps * 1e3
            agree = (got == ref).mean() * 100
            fp, fn = int((got & ~ref).sum()), int((~got & ref).sum())
            print(f"  {method:8s} on candidates: {ms:7.1f} ms, agreement {agree:6.2f} % "
                  f"({int(got.sum())} inside, {fp} false +, {fn} false -)")
        t = time.perf_counter()
        rays_all = inside_mask(vn, faces, pts, "rays")
        print(f"  rays on all vertices: {(time.perf_counter() - t) * 1e3:.1f} ms, agreement "
              f"{(rays_all == ref_all).mean() * 100:.2f} %")

        # per-iteration cost: forward + backward of the terms (contact set = the hand + belly)
        hand = np.flatnonzero(body.contact_weights[:, [SMPLX_INDEX["left_wrist"]] + list(
            range(25, 40))].sum(1).numpy() > 0.5)
        belly = np.flatnonzero((np.abs(body.contact_template[:, 1].numpy() - 0.25) < 0.08)
                               & (body.contact_template[:, 2].numpy() > 0.05)
                               & (np.abs(body.contact_template[:, 0].numpy()) < 0.12))
        region = np.concatenate([hand, belly])
        t = time.perf_counter()
        for _ in range(args.iterations):
            vv, _ = body.contact_forward(torch.zeros(1, 3),
                                         body_pose(entries).requires_grad_())
            vv.sum().backward()
        ms_lbs = (time.perf_counter() - t) / args.iterations * 1e3
        print(f"  (reference: contact-mesh LBS forward+backward {ms_lbs:.1f} ms)")
        for inside, k in (("rays", 1), ("rays", 5), ("rays", 10), ("normal", 10), ("auto", 5),
                          ("auto", 10)):
            loss = SelfContactLoss.for_body(body, [region], refresh_every=k, inside=inside)
            x = v.clone().requires_grad_(True)
            t = time.perf_counter()
            for _ in range(args.iterations):
                terms = loss(x[None])
                terms["total"].backward()
            ms = (time.perf_counter() - t) / args.iterations * 1e3
            print(f"  E_cont3D fwd+bwd, inside {inside:6s} refresh every {k:2d}: {ms:6.1f} ms/it "
                  f"({ms / ms_lbs:.1f}x LBS; terms: " + ", ".join(
                      f"{n} {float(val.detach()):.3f}" for n, val in terms.items()) + ")")
        loss = SelfContactLoss.for_body(body, [region])
        x = v.clone().requires_grad_(True)
        loss(x[None])
        t = time.perf_counter()
        for _ in range(args.iterations):
            loss.step = 1                                  # never refresh: the per-iteration part
            loss(x[None])["total"].backward()
        print(f"  E_cont3D fwd+bwd without refreshes: "
              f"{(time.perf_counter() - t) / args.iterations * 1e3:.1f} ms/it")

        state = loss.contact_state(v)
        col = np.tile([200.0, 185.0, 165.0], (len(vn), 1))
        col[region] = [90, 140, 230]
        col[state["in_contact"]] = [60, 190, 60]
        col[state["inside"]] = [220, 40, 40]
        img = np.concatenate([render(vn, faces, col), render(vn, faces, col, SIDE)], 1)
        cv2.putText(img, f"{name}: blue region, green in contact, red inside", (10, 25),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.imwrite(str(out / f"{name}.png"), img)
    if not args.skip_fit:
        bench_fit(body, out)
    print(f"\npictures in {out}")


HAND_ON_KNEE = {"left_shoulder": [0.0, -0.461, -0.655], "left_elbow": [0.0, -0.23, -0.327],
                "right_hip": [-1.3, 0.0, 0.0], "right_knee": [1.5, 0.0, 0.0],
                "spine1": [-0.026, -0.591, -0.141], "spine2": [0.078, -0.574, -0.375]}


def bench_fit(body, out, repeats=3):
    from sketch2pose_addon.core.contacts import build_contact_terms
    from sketch2pose_addon.core.joint_names import KEYPOINT_INDEX, KEYPOINT_SMPLX_INDICES
    from sketch2pose_addon.core.pipeline import FitOptions, pose_from_keypoints
    from sketch2pose_addon.core.rough_fit import RoughFit
    torch.set_num_threads(2)
    with torch.no_grad():
        v, j = body.forward(torch.zeros(1, 3), body_pose(HAND_ON_KNEE))
    gt = RoughFit(params={}, joints_viewer=j[0].numpy(), vertices=v[0].numpy(), scale=0.005,
                  center=(256.0, 240.0))
    kp = np.concatenate([gt.to_pixels(gt.joints_viewer[list(KEYPOINT_SMPLX_INDICES)]),
                         np.ones((18, 1))], 1)
    c = 0.5 * (kp[KEYPOINT_INDEX["left_wrist"], :2] + kp[KEYPOINT_INDEX["right_knee"], :2])
    yy, xx = np.mgrid[0:512, 0:512]
    hm = np.exp(-((xx - c[0]) ** 2 + (yy - c[1]) ** 2) / 200.0).astype(np.float32)
    terms_gt = build_contact_terms(hm, kp, body, gt)
    print(f"\n[fit] hand-on-knee keypoints + heatmap blob, 2 threads; region bones: "
          f"{[r.bones for r in terms_gt.regions]}")
    pose_from_keypoints(kp, (512, 512), FitOptions(use_contacts=False))      # warm-up
    imgs = []
    for use in (False, True):
        times, res = [], None
        for _ in range(repeats):
            t = time.perf_counter()
            res = pose_from_keypoints(kp, (512, 512), FitOptions(use_contacts=use),
                                      contacts_heatmap=hm)
            times.append(time.perf_counter() - t)
        J = res.joints_3d
        d = np.linalg.norm(J[SMPLX_INDEX["left_wrist"]] - J[SMPLX_INDEX["right_knee"]])
        p = {k: torch.tensor(val)[None] for k, val in res.smplx.items()}
        with torch.no_grad():
            vv, _ = body.contact_forward(p["global_orient"], p["body_pose"], transl=p["transl"])
        terms_gt.self_contact.reset()
        e = terms_gt.loss_3d_terms(vv)
        st = terms_gt.self_contact.contact_state(vv[0])
        print(f"  contacts {'on ' if use else 'off'}: total {np.median(times):.2f} s "
              f"(median of {repeats}; contacts stage {res.timings_s.get('contacts', 0):.3f} s), "
              f"wrist-knee {d * 100:.1f} cm, L_C~ {float(e['contact_set']):.3f}, "
              f"{int(st['in_contact'].sum())} vertices in contact, {int(st['inside'].sum())} inside")
        col = np.tile([200.0, 185.0, 165.0], (len(vv[0]), 1))
        for vs in terms_gt.vertex_sets:
            col[vs] = [90, 140, 230]
        col[st["in_contact"]] = [60, 190, 60]
        col[st["inside"]] = [220, 40, 40]
        vn = vv[0].numpy().astype(np.float64)
        faces = body.contact_faces.numpy()
        im = np.concatenate([render(vn, faces, col), render(vn, faces, col, SIDE)], 1)
        cv2.putText(im, f"fit, contacts {'on' if use else 'off'}: blue region, green contact, "
                    "red inside", (10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1,
                    cv2.LINE_AA)
        imgs.append(im)
    cv2.imwrite(str(out / "fit_hand_on_knee.png"), np.concatenate(imgs, 0))


# ----------------------------------------------------------------------------- held-out contacts
DEBUG = bool(os.environ.get("BENCH_DEBUG"))
ARM_PARTS = {20: (13, 16, 18, 20), 21: (14, 17, 19, 21)}   # hand part -> its own arm's parts


def hand_gaps(verts: np.ndarray, parts: np.ndarray, hand: int):
    """Gap (m) from the hand's vertices to the body outside its own arm, and the closest pair
    (hand vertex, body vertex). verts (Vc, 3)."""
    from scipy.spatial import cKDTree
    h = np.flatnonzero(parts == hand)
    body = np.flatnonzero(~np.isin(parts, ARM_PARTS[hand]))
    d, k = cKDTree(verts[body]).query(verts[h])
    i = int(np.argmin(d))
    return float(d[i]), int(h[i]), int(body[k[i]])


def penetration(verts: np.ndarray, faces: np.ndarray, parts: np.ndarray, hand: int) -> float:
    """Deepest hand vertex inside the body outside its own arm (m; 0: none inside)."""
    from scipy.spatial import cKDTree
    h = np.flatnonzero(parts == hand)
    normals = vertex_normals(torch.tensor(verts, dtype=torch.float32)[None],
                             torch.tensor(faces))[0].numpy()
    inside = inside_mask(verts, faces, verts[h] + INSIDE_OFFSET * normals[h], "rays")
    if not inside.any():
        return 0.0
    body = np.flatnonzero(~np.isin(parts, ARM_PARTS[hand]))
    d, _ = cKDTree(verts[body]).query(verts[h][inside])
    return float(d.max())


def heldout_contacts(body, out: Path, n: int, seed: int = 0, sigma_px: float = 8.0,
                     threads: int = 1):
    """Fits of held-out CMU poses with a hand in true contact, contact heatmap made from the
    true pose's contacts (a blob on the projected midpoint of each contact's closest pair, all
    contacts, visible or not), with and without the contact terms."""
    sys.path.insert(0, str(REPO / "tests" / "bench"))
    import bench_fit as bf
    from sketch2pose_addon.core.lbs import batch_rodrigues
    from sketch2pose_addon.core.joint_names import KEYPOINT_SMPLX_INDICES
    from sketch2pose_addon.core.pipeline import FitOptions, pose_from_keypoints
    from sketch2pose_addon.core.contact_search import body_parts
    torch.set_num_threads(threads)     # 1: CPU time is not inflated by spinning threads
    d = np.load(REPO / "models" / "work" / "cmu_smplx.npz")
    sel = np.flatnonzero(d["heldout"] & (d["kind"] == "cmu"))
    rng = np.random.default_rng(seed)
    parts = body_parts(body.lbs_weights[body.contact_vertices].numpy())
    faces = body.contact_faces.numpy()
    cases = []
    for chunk in np.array_split(rng.permutation(sel), max(1, len(sel) // 256)):
        with torch.no_grad():
            v, _ = body.contact_forward(torch.tensor(d["global_orient"][chunk]),
                                        torch.tensor(d["body_pose"][chunk]))
        for k, vv in zip(chunk, v.numpy()):
            g = {hand: hand_gaps(vv, parts, hand) for hand in (20, 21)}
            if min(x[0] for x in g.values()) < 0.02:
                cases.append((k, g))
        if len(cases) >= n:
            break
    print(f"\n[held-out contacts] {len(cases)} held-out CMU poses with a hand within 2 cm of "
          f"the body outside its arm (of {len(sel)}), random views, exact joints, {threads} torch "
          f"thread(s), load average {os.getloadavg()[0]:.1f}")
    res = {use: [] for use in (False, True)}
    vrng = np.random.default_rng(seed + 1)
    for ci, (k, g) in enumerate(cases[:n]):
        Rv = bf.random_view(vrng)
        R = Rv @ batch_rodrigues(torch.tensor(d["global_orient"][k])[None].float())[0].numpy()
        go = torch.tensor(bf.rotation_to_axis_angle(R))[None].float()
        bp = torch.tensor(d["body_pose"][k])[None]
        with torch.no_grad():
            v, j = body.contact_forward(go, bp)
        v, j = v[0].numpy(), j[0].numpy()
        root = j[0]
        kp = bf.project(j[list(KEYPOINT_SMPLX_INDICES)] - root)
        gt18 = j[list(KEYPOINT_SMPLX_INDICES)] - root
        yy, xx = np.mgrid[:bf.IMAGE[1], :bf.IMAGE[0]]
        hm = np.zeros(bf.IMAGE[::-1], np.float32)
        for hand, (gap, a, b) in g.items():
            if gap < 0.02:
                p = bf.project((0.5 * (v[a] + v[b]) - root)[None])[0]
                hm = np.maximum(hm, np.exp(-((xx - p[0]) ** 2 + (yy - p[1]) ** 2)
                                           / (2 * sigma_px ** 2)).astype(np.float32))
        for use in (False, True):
            t0, c0 = time.perf_counter(), time.process_time()
            r = pose_from_keypoints(kp, bf.IMAGE, FitOptions(use_contacts=use),
                                    contacts_heatmap=hm)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            p = {key: torch.tensor(val)[None] for key, val in r.smplx.items()}
            with torch.no_grad():
                fv, _ = body.contact_forward(p["global_orient"], p["body_pose"])
            fv = fv[0].numpy()
            if DEBUG:
                print("   regions", [(c.bones, c.regions, c.gap_m) for c in r.contacts],
                      "energies", r.extras["energies"])
            row = {"wall": wall, "cpu": cpu, "regions": len(r.contacts),
                   "angle": bf.bone_angle_error(r.joints_3d[list(KEYPOINT_SMPLX_INDICES)], gt18),
                   "gaps": [r_.gap_m for r_ in r.contacts]}
            for hand, (gap, _, _) in g.items():
                fgap = hand_gaps(fv, parts, hand)[0]
                kind = "contact" if gap < 0.02 else ("free" if gap > 0.10 else "near")
                row.setdefault(kind, []).append(fgap)
                if kind == "contact":
                    row.setdefault("pen", []).append(penetration(fv, faces, parts, hand))
            res[use].append(row)
        print(f"  {ci + 1}/{min(n, len(cases))}: gaps off/on "
              f"{res[False][-1].get('contact')} / {res[True][-1].get('contact')}", flush=True)
    print("| contact terms | true contacts kept (< 2 cm) | mean gap cm | kept < 3 cm | "
          "deepest penetration cm (mean / max) | free hands pulled on (< 2 cm) | "
          "bone error deg | wall s/fit | CPU s/fit |")
    for use in (False, True):
        rows = res[use]
        cg = np.array([x for r_ in rows for x in r_.get("contact", [])])
        fg = np.array([x for r_ in rows for x in r_.get("free", [])])
        pen = np.array([x for r_ in rows for x in r_.get("pen", [])])
        print(f"| {'on' if use else 'off'} | {np.sum(cg < 0.02)}/{len(cg)} | "
              f"{cg.mean() * 100:.1f} | {np.sum(cg < 0.03)}/{len(cg)} | "
              f"{pen.mean() * 100:.1f} / {pen.max() * 100:.1f} | "
              f"{np.sum(fg < 0.02)}/{len(fg)} | {np.mean([r_['angle'] for r_ in rows]):.1f} | "
              f"{np.mean([r_['wall'] for r_ in rows]):.2f} | "
              f"{np.mean([r_['cpu'] for r_ in rows]):.2f} |")
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")
    on = res[True]
    print(f"fits with contact regions: {sum(r_['regions'] > 0 for r_ in on)}/{len(on)}; "
          f"reported gap_m (mean): {np.mean([x for r_ in on for x in r_['gaps']] or [np.nan]):.3f}")


if __name__ == "__main__":
    main()
