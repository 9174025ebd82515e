"""Changes to how the network is run and its joints used, measured on rendered drawings with
their truth (run by hand; none of them is in the product, models/README.md says why).

    .venv/bin/python tests/bench/bench_detection_variants.py --what facing|rotations|upper|lifter|peaks \
        --data models/work/e2e_val [--data models/work/e2e_shaded_val ...]
    .venv/bin/python tests/bench/bench_detection_variants.py --what select --train SET [--train SET] \
        --data models/work/e2e_val2 [--data ...]

The sets are ``models/synth/generate.py --export-dir`` sets (whole drawings + ``labels.npz``).
Every joint measure is over the joints drawn in the truth, in fractions of the longer side of
the true joints' box (PCK@0.1 as in ``bench_end_to_end.py``).

* ``facing``: the facing output on the network crop darkened by a gamma (ink ** g; paper 0,
  ink 1), g in 1 (as run), 0.7, 0.5, 0.4: right on the front / back views (|facing_z| > 0.64),
  and the ranking (AUC) of toward over away, per set.
* ``rotations``: the drawing turned by 0, 90, 180 and 270 degrees, the reading with the
  strongest joints (mean of the 12 highest peaks) kept: PCK@0.1 upright, kept, and the best
  of the four.
* ``upper``: a second pass framed on the first pass's upper body (head to pelvis and the arms,
  grown by 25 %), its elbows and wrists taken: arm PCK@0.1 / @0.05.
* ``lifter``: each joint the network places, against where the pose lifter puts it from the
  other joints (leave one out, the lifter's own weak-perspective alignment), per confidence band:
  the share off by more than 0.1 and the mean error of each.
* ``peaks``: each joint's other candidates, the strongest local maxima of the averaged heatmaps
  (``heatmaps.peaks``: 3 of the joint's own map, 2 of the other side's): PCK@0.1 as decoded,
  and where the best candidate were always taken (an oracle: the truth picks).
* ``select``: a small classifier (an MLP, trained on the ``--train`` sets: drawings of the
  training clips) scores each candidate from its heat, its rank, its distance to the decoded
  joint, to its decoded parent and mate and to the pose lifter's leave-one-out guess; a joint
  moves to the best-scored candidate when it beats the decoded one by a margin. PCK@0.1 /
  @0.05 as decoded and for each margin.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from sketch2pose_addon.core import heatmaps as H  # noqa: E402
from sketch2pose_addon.core import keypoints as K  # noqa: E402
from sketch2pose_addon.core.image_io import load_image  # noqa: E402
from sketch2pose_addon.core.joint_names import (KEYPOINT_NAMES, KEYPOINT_SMPLX_INDICES,  # noqa: E402
                                                SKETCH_BONES, mirror_name)

GAMMAS = (1.0, 0.7, 0.5, 0.4)
ARMS = [KEYPOINT_NAMES.index(n) for n in ("left_elbow", "right_elbow", "left_wrist", "right_wrist")]
UPPER = [KEYPOINT_NAMES.index(n) for n in ("head", "neck", "spine", "pelvis", "left_shoulder",
                                           "right_shoulder")] + ARMS
TURNS = (None, cv2.ROTATE_90_CLOCKWISE, cv2.ROTATE_180, cv2.ROTATE_90_COUNTERCLOCKWISE)


def drawings(data: Path):
    """(image, true keypoints (18, 3), figure size px, facing_z) for each drawing of a set."""
    lab = np.load(data / "labels.npz", allow_pickle=True)
    for i, name in enumerate(lab["name"]):
        tk = lab["keypoints"][i]
        pts = tk[tk[:, 2] > 0, :2]
        yield load_image(data / "images" / str(name)), tk, float(np.ptp(pts, 0).max()), \
            float(lab["facing_z"][i])


def errors(xy, tk, size):
    return np.linalg.norm(np.asarray(xy, float)[:, :2] - tk[:, :2], axis=1) / size


def auc(score, positive) -> float:
    s, y = np.asarray(score), np.asarray(positive, bool)
    pos, neg = s[y], s[~y]
    return float(np.mean((pos[:, None] > neg[None]) + 0.5 * (pos[:, None] == neg[None])))


def facing(net, data):
    rows = []
    for img, _, _, fz in drawings(data):
        if abs(fz) <= 0.64:
            continue
        box, _ = K.find_figure_box(img)
        M = K.letterbox_transform(box, net.net_h, net.net_w)
        x = np.clip(K.to_network_input(img, M, net.net_h, net.net_w)[None], 0, 1)
        rows.append([fz > 0] + [float(net.infer_all((x ** g).astype(np.float32))["facing"][0])
                                for g in GAMMAS])
    y = np.array([r[0] for r in rows])
    for k, g in enumerate(GAMMAS):
        p = np.array([r[k + 1] for r in rows])
        print(f"| {data.name} | {g} | {np.sum((p > 0.5) & y)} of {y.sum()} | "
              f"{np.sum((p <= 0.5) & ~y)} of {(~y).sum()} | {auc(p, y):.3f} |", flush=True)
    p = np.array([r[1] for r in rows])           # as run, read "toward" only above 0.6
    print(f"| {data.name} | 1.0, toward above 0.6 | {np.sum((p > 0.6) & y)} of {y.sum()} | "
          f"{np.sum((p <= 0.6) & ~y)} of {(~y).sum()} | {auc(p, y):.3f} |", flush=True)


def _turned_back(xy, k, w, h):
    x, y = xy[:, 0], xy[:, 1]
    return [xy, np.stack([y, h - 1 - x], 1), np.stack([w - 1 - x, h - 1 - y], 1),
            np.stack([w - 1 - y, x], 1)][k]


def rotations(net, data):
    up, kept, best, switched = [], [], [], 0
    for img, tk, size, _ in drawings(data):
        h, w = img.shape[:2]
        drawn = tk[:, 2] > 0
        pck, score = [], []
        for k, turn in enumerate(TURNS):
            det = net.detect(img if turn is None else cv2.rotate(img, turn))
            xy = _turned_back(det.keypoints[:, :2].astype(float), k, w, h)
            pck.append(float((errors(xy, tk, size)[drawn] < 0.1).mean()))
            score.append(float(np.sort(det.keypoints[:, 2])[-12:].mean()))
        pick = int(np.argmax(score))
        switched += pick > 0
        up.append(pck[0]), kept.append(pck[pick]), best.append(max(pck))
    print(f"| {data.name} | {np.mean(up):.4f} | {np.mean(kept):.4f} ({switched} turned) | "
          f"{np.mean(best):.4f} |", flush=True)


def upper(net, data):
    hits = {"one pass": [0, 0], "upper-body pass": [0, 0]}
    n = 0
    for img, tk, size, _ in drawings(data):
        kp = net.detect(img).keypoints
        lo, hi = kp[UPPER, :2].min(0), kp[UPPER, :2].max(0)
        c, half = (lo + hi) / 2, (hi - lo) / 2 * 1.25 + 0.03 * size
        second = net.detect(img, box=(c[0] - half[0], c[1] - half[1],
                                      c[0] + half[0], c[1] + half[1])).keypoints
        drawn = tk[ARMS, 2] > 0
        for name, xy in (("one pass", kp[ARMS]), ("upper-body pass", second[ARMS])):
            e = errors(xy, tk[ARMS], size)[drawn]
            hits[name][0] += int((e < 0.1).sum())
            hits[name][1] += int((e < 0.05).sum())
        n += int(drawn.sum())
    for name, (a, b) in hits.items():
        print(f"| {data.name} | {name} | {a / n:.3f} | {b / n:.3f} |", flush=True)


def lifter(net, data):
    from sketch2pose_addon.core.body_model import load_body
    from sketch2pose_addon.core.prior import load_lifter
    lift, body = load_lifter(), load_body()
    bands = [(0.1, 0.2), (0.2, 0.3), (0.3, 0.5), (0.5, 1.01)]
    rows = []
    for img, tk, size, _ in drawings(data):
        kp = net.detect(img).keypoints.astype(float)
        kp[kp[:, 2] < 0.1, 2] = 0
        guess = _lifter_guesses(lift, body, kp)      # each joint left out in turn
        net_err = errors(kp, tk, size)
        for j in np.flatnonzero((kp[:, 2] > 0) & (tk[:, 2] > 0) & np.isfinite(guess[:, 0])):
            rows.append((kp[j, 2], net_err[j], np.linalg.norm(guess[j] - tk[j, :2]) / size))
    rows = np.array(rows)
    for lo, hi in bands:
        m = (rows[:, 0] >= lo) & (rows[:, 0] < hi)
        print(f"| {data.name} | {lo}-{min(hi, 1.0)} | {m.sum()} | {np.mean(rows[m, 1] > 0.1):.2f} / "
              f"{rows[m, 1].mean():.3f} | {np.mean(rows[m, 2] > 0.1):.2f} / {rows[m, 2].mean():.3f} |",
              flush=True)


# ----------------------------------------------------------------------------- other peaks
MATE = [KEYPOINT_NAMES.index(mirror_name(n)) for n in KEYPOINT_NAMES]
# each joint's parent along the sketch bones (the pelvis's: the spine)
PARENT = [KEYPOINT_NAMES.index({b: a for a, b in SKETCH_BONES}.get(n, "spine")) for n in KEYPOINT_NAMES]
KINDS = sorted({n.replace("left_", "").replace("right_", "") for n in KEYPOINT_NAMES})


def _lifter_guesses(lift, body, kp):
    """(18, 2) where the lifter puts each joint from the others (leave one out), NaN where the
    joint is not used or too few joints are."""
    from sketch2pose_addon.core.prior import fit_scale_translation, normalize_keypoints
    from sketch2pose_addon.core.rough_fit import body_joints
    used = np.flatnonzero(kp[:, 2] > 0)
    guess = np.full((18, 2), np.nan)
    if len(used) < 4:
        return guess
    ins = []
    for j in used:
        k = kp.copy()
        k[j, 2] = 0
        ins.append(normalize_keypoints(k))
    kp2d = torch.tensor(np.array([q[0] for q in ins]))
    vis = torch.tensor(np.array([q[1] for q in ins]))
    with torch.no_grad():
        out = lift(kp2d, vis)
        j2d = body_joints(body, out["global_orient"], out["body_pose"])[:, list(KEYPOINT_SMPLX_INDICES), :2]
        s, t = fit_scale_translation(j2d, kp2d, vis)
        pred = (s[:, None, None] * j2d + t[:, None]).numpy()
    for r, j in enumerate(used):
        c, sc = ins[r][2], ins[r][3]
        guess[j] = (pred[r, j, 0] * sc + c[0], c[1] - pred[r, j, 1] * sc)
    return guess


def candidates(net, data, lifter=False):
    """Per drawing: the decoded joints (18, 3) in image px, their candidates (rows: joint,
    source 0 own map / 1 the other side's / -1 the decoded joint itself, rank, x, y, heat), the
    lifter's leave-one-out guesses (or None), the true keypoints and the true figure size."""
    lift = body = None
    if lifter:
        from sketch2pose_addon.core.body_model import load_body
        from sketch2pose_addon.core.prior import load_lifter
        lift, body = load_lifter(), load_body()
    for img, tk, size, _ in drawings(data):
        res, M, _ = net.read_figure(img)
        hm = res["heatmaps"][0]
        kp = H.decode_structured(hm)
        inv = cv2.invertAffineTransform(M)
        st = np.array([net.net_w / hm.shape[2], net.net_h / hm.shape[1]])

        def px(xy):
            xy = np.asarray(xy, float).reshape(-1, 2) * st
            return np.c_[xy, np.ones(len(xy))] @ inv.T
        dec = np.c_[px(kp[:, :2]), kp[:, 2]]
        rows = []
        for j in range(18):
            rows.append((j, -1, 0, dec[j, 0], dec[j, 1], dec[j, 2]))
            for src, m, k in ((0, hm[j], 3), (1, hm[MATE[j]], 2)):
                for r, (x, y, v) in enumerate(H.peaks(m, k=k)):
                    q = px((x, y))[0]
                    rows.append((j, src, r, q[0], q[1], v))
        guess = None
        if lifter:
            d = dec.copy()
            d[d[:, 2] < 0.1, 2] = 0
            guess = _lifter_guesses(lift, body, d)
        yield dec, np.array(rows), guess, tk, size


def peaks(net, data):
    n = dec_ok = own_ok = all_ok = own_fix = mate_fix = 0
    for dec, rows, _, tk, size in candidates(net, data):
        for j in np.flatnonzero(tk[:, 2] > 0):
            r = rows[rows[:, 0] == j]
            e = np.hypot(r[:, 3] - tk[j, 0], r[:, 4] - tk[j, 1]) / size
            d, own, every = e[0] < 0.1, (e[r[:, 1] <= 0] < 0.1).any(), (e < 0.1).any()
            n += 1
            dec_ok += d
            own_ok += own
            all_ok += every
            own_fix += own and not d
            mate_fix += every and not own
    print(f"| {data.name} | {n} | {dec_ok / n:.3f} | {own_ok / n:.3f} | {all_ok / n:.3f} | "
          f"{own_fix} / {mate_fix} of {n - dec_ok} |", flush=True)


def _candidate_table(net, data):
    """Features (one row a candidate), label (within PCK@0.1 of the truth, NaN where the joint is
    not drawn), and (drawing, joint, is the decoded joint, error) per row."""
    X, Y, meta = [], [], []
    for di, (dec, rows, guess, tk, size) in enumerate(candidates(net, data, lifter=True)):
        sure = dec[:, 2] >= 0.1
        if sure.sum() < 2:
            continue
        S = max(float(np.ptp(dec[sure, :2], 0).max()), 1.0)       # the figure as detected
        for j in range(18):
            r = rows[rows[:, 0] == j]
            vmax = max(float(r[r[:, 1] == 0, 5].max()), 1e-6)
            keep = [r[0]]                                         # the decoded joint first
            for c in r[1:]:
                if all(np.hypot(c[3] - k[3], c[4] - k[4]) > 0.02 * S for k in keep):
                    keep.append(c)
            d0 = dec[j, :2]
            g = guess[j] if np.isfinite(guess[j]).all() else None
            gd0 = np.hypot(*(d0 - g)) / S if g is not None else 0.5
            for c in keep:
                xy = c[3:5]
                gd = np.hypot(*(xy - g)) / S if g is not None else 0.5
                f = [c[5], c[5] / vmax, float(c[1] == 1), float(c[1] == -1), max(c[2], 0.0),
                     np.hypot(*(xy - d0)) / S, gd, gd0, gd - gd0,
                     np.hypot(*(xy - dec[PARENT[j], :2])) / S, np.hypot(*(d0 - dec[PARENT[j], :2])) / S,
                     np.hypot(*(xy - dec[MATE[j], :2])) / S if MATE[j] != j else 1.0,
                     dec[j, 2], dec[MATE[j], 2]]
                kind = KEYPOINT_NAMES[j].replace("left_", "").replace("right_", "")
                f += [float(kind == k) for k in KINDS]
                drawn = tk[j, 2] > 0
                err = np.hypot(*(xy - tk[j, :2])) / size if drawn else np.nan
                X.append(f)
                Y.append(float(err < 0.1) if drawn else np.nan)
                meta.append((di, j, float(c[1] == -1), err))
    return np.array(X, np.float32), np.array(Y, np.float32), np.array(meta)


def _chosen(meta, score, margin):
    """Per (drawing, joint): the decoded candidate unless another scores more than margin higher."""
    choice = np.zeros(len(meta), bool)
    key = meta[:, 0] * 100 + meta[:, 1]
    for k in np.unique(key):
        idx = np.flatnonzero(key == k)
        d = idx[meta[idx, 2] == 1][0]
        b = idx[np.argmax(score[idx])]
        choice[b if score[b] > score[d] + margin else d] = True
    return choice


def select(net, train_sets, sets):
    parts = [_candidate_table(net, t) for t in train_sets]
    X = np.concatenate([p[0] for p in parts])
    Y = np.concatenate([p[1] for p in parts])
    m = np.isfinite(Y)
    mu, sd = X[m].mean(0), X[m].std(0) + 1e-6
    torch.manual_seed(0)
    mlp = torch.nn.Sequential(torch.nn.Linear(X.shape[1], 32), torch.nn.ReLU(),
                              torch.nn.Linear(32, 32), torch.nn.ReLU(), torch.nn.Linear(32, 1))
    opt = torch.optim.Adam(mlp.parameters(), 3e-3, weight_decay=1e-4)
    x, y = torch.tensor((X[m] - mu) / sd), torch.tensor(Y[m])
    for _ in range(300):
        opt.zero_grad()
        torch.nn.functional.binary_cross_entropy_with_logits(mlp(x)[:, 0], y).backward()
        opt.step()
    print(f"classifier: {int(m.sum())} candidates of {', '.join(t.name for t in train_sets)}")
    print(HEADERS["select"])
    for data in sets:
        Xd, _, meta = _candidate_table(net, data)
        with torch.no_grad():
            score = torch.sigmoid(mlp(torch.tensor((Xd - mu) / sd))[:, 0]).numpy()
        for margin in (None, 0.0, 0.1, 0.2, 0.3):
            ch = meta[:, 2] == 1 if margin is None else _chosen(meta, score, margin)
            e = meta[ch, 3]
            e = e[np.isfinite(e)]
            print(f"| {data.name} | {'as decoded' if margin is None else margin} | "
                  f"{np.mean(e < 0.1):.3f} | {np.mean(e < 0.05):.3f} |", flush=True)


HEADERS = {
    "facing": "| set | gamma | front views read toward | back views read away | AUC |\n|---|---|---|---|---|",
    "rotations": "| set | PCK@0.1 upright | the strongest of four turns | the best of four |\n|---|---|---|---|",
    "upper": "| set | arm joints | PCK@0.1 | PCK@0.05 |\n|---|---|---|---|",
    "peaks": "| set | joints | PCK@0.1 as decoded | best of own 3 peaks | best of own 3 and other "
             "side's 2 | wrong joints right among own other peaks / the other side's |\n|---|---|---|---|---|---|",
    "select": "| set | margin | PCK@0.1 | PCK@0.05 |\n|---|---|---|---|",
    "lifter": "| set | confidence | joints | network: off by > 0.1 / mean error | lifter from the "
              "others: off by > 0.1 / mean error |\n|---|---|---|---|---|",
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--what", required=True, choices=tuple(HEADERS))
    ap.add_argument("--data", type=Path, action="append", required=True)
    ap.add_argument("--train", type=Path, action="append", default=[],
                    help="select: sets of the training clips the classifier learns from")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    net = K.SketchNetworks(threads=a.threads)
    if a.what == "select":
        if not a.train:
            ap.error("--what select needs --train")
        select(net, a.train, a.data)
        return
    print(HEADERS[a.what])
    for data in a.data:
        globals()[a.what](net, data)


if __name__ == "__main__":
    main()
