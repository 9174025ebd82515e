"""Changes to how the network is run and its joints used, measured on rendered drawings with
their truth (run by hand; none of them is in the product, models/README.md says why).

    .venv/bin/python tests/bench/bench_detection_variants.py --what facing|rotations|upper|lifter \
        --data models/work/e2e_val [--data models/work/e2e_shaded_val ...]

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

from sketch2pose_addon.core import keypoints as K  # noqa: E402
from sketch2pose_addon.core.image_io import load_image  # noqa: E402
from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES, KEYPOINT_SMPLX_INDICES  # noqa: E402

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
    from sketch2pose_addon.core.prior import fit_scale_translation, load_lifter, normalize_keypoints
    from sketch2pose_addon.core.rough_fit import body_joints
    lift, body = load_lifter(), load_body()
    bands = [(0.1, 0.2), (0.2, 0.3), (0.3, 0.5), (0.5, 1.01)]
    rows = []
    for img, tk, size, _ in drawings(data):
        kp = net.detect(img).keypoints.astype(float)
        kp[kp[:, 2] < 0.1, 2] = 0
        used = np.flatnonzero((kp[:, 2] > 0) & (tk[:, 2] > 0))
        ins = []
        for j in used:                               # each joint left out in turn
            k = kp.copy()
            k[j, 2] = 0
            ins.append(normalize_keypoints(k))
        kp2d = torch.tensor(np.array([a[0] for a in ins]))
        vis = torch.tensor(np.array([a[1] for a in ins]))
        with torch.no_grad():
            out = lift(kp2d, vis)
            joints = body_joints(body, out["global_orient"], out["body_pose"])
            j2d = joints[:, list(KEYPOINT_SMPLX_INDICES), :2]
            s, t = fit_scale_translation(j2d, kp2d, vis)
            pred = (s[:, None, None] * j2d + t[:, None]).numpy()
        net_err = errors(kp, tk, size)
        for r, j in enumerate(used):
            centre, scale = ins[r][2], ins[r][3]
            px = np.array([pred[r, j, 0] * scale + centre[0], centre[1] - pred[r, j, 1] * scale])
            rows.append((kp[j, 2], net_err[j], np.linalg.norm(px - tk[j, :2]) / size))
    rows = np.array(rows)
    for lo, hi in bands:
        m = (rows[:, 0] >= lo) & (rows[:, 0] < hi)
        print(f"| {data.name} | {lo}-{min(hi, 1.0)} | {m.sum()} | {np.mean(rows[m, 1] > 0.1):.2f} / "
              f"{rows[m, 1].mean():.3f} | {np.mean(rows[m, 2] > 0.1):.2f} / {rows[m, 2].mean():.3f} |",
              flush=True)


HEADERS = {
    "facing": "| set | gamma | front views read toward | back views read away | AUC |\n|---|---|---|---|---|",
    "rotations": "| set | PCK@0.1 upright | the strongest of four turns | the best of four |\n|---|---|---|---|",
    "upper": "| set | arm joints | PCK@0.1 | PCK@0.05 |\n|---|---|---|---|",
    "lifter": "| set | confidence | joints | network: off by > 0.1 / mean error | lifter from the "
              "others: off by > 0.1 / mean error |\n|---|---|---|---|---|",
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--what", required=True, choices=tuple(HEADERS))
    ap.add_argument("--data", type=Path, action="append", required=True)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    net = K.SketchNetworks(threads=a.threads)
    print(HEADERS[a.what])
    for data in a.data:
        globals()[a.what](net, data)


if __name__ == "__main__":
    main()
