"""Evaluate the exported sketch network (onnxruntime, as the product runs it).

    .venv/bin/python -m models.eval_drawings [--model models/sketch_keypoints.onnx] [--no-flip]

1. Real drawings (../shared/data/drawings; validation only, never trained on): PCK@0.1 per
   joint and overall (a joint is correct within 0.1 x the longer side of the box of the
   annotated joints), on the joints each set annotates; overlays of every prediction in
   /tmp/sketchnet_eval/. Non-human drawings (char5, char6, garlic.png) must not give a
   confident figure.
2. Held-out synthetic drawings (poses from held-out mocap clips; models/work/sketchnet/val_v2
   made by ``python -m models.synth.generate --out models/work/sketchnet/val_v2 --split heldout
   --seed 999 --shard-size 600 --max-shards 1``, or generated with --synth N): PCK@0.1,
   PCK@0.05, figure-classifier accuracy; and on ``--contact-val`` (val_v3, the same command
   with the generator that labels only the contacts a drawing shows) self-contact pixel and
   region precision / recall at the product's threshold (``contacts.THRESHOLD``).
3. ``--views DIR``: held-out synthetic drawings from every azimuth (``python -m
   models.synth.generate --out models/work/sketchnet_v2/test_uniform --split heldout --seed 3001
   --shard-size 300 --max-shards 3 --neg-p 0 --views uniform``), per view (front: the chest
   within 50 deg of facing the viewer, back: within 50 deg of facing away, side: the rest):
   PCK@0.1, PCK@0.05, median joint error (% of the figure's size) and facing accuracy.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from sketch2pose_addon.core.contacts import SURE as CONTACT_SURE
from sketch2pose_addon.core.contacts import THRESHOLD as CONTACT_THRESHOLD
from sketch2pose_addon.core.image_io import load_image
from sketch2pose_addon.core.joint_names import (KEYPOINT_NAMES, SKETCH_BONE_INDICES,
                                               mirror_name)
from sketch2pose_addon.core.heatmaps import decode_heatmaps, decode_structured
from sketch2pose_addon.core.keypoints import SketchNetworks

DATA = Path(os.environ.get("SKETCH2POSE_DATA", str(ROOT.parent / "shared" / "data"))) / "drawings"
OUT = Path("/tmp/sketchnet_eval")
KI = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
# annotation name -> our keypoint, per set (AnimatedDrawings "hand" = wrist, "foot" = ankle
# are already renamed in the json; its duplicated *_foot / nose / root entries are skipped)
COMMON = ["head", "pelvis", "left_shoulder", "left_elbow", "left_wrist", "right_shoulder",
          "right_elbow", "right_wrist", "left_hip", "left_knee", "left_ankle", "right_hip",
          "right_knee", "right_ankle"]
MAP_AD = {n: n for n in COMMON} | {"neck": "neck"}
MAP_LADY = {n: n for n in COMMON} | {"torso": "spine"}


def real_sets():
    items = []
    for i in range(1, 5):
        p = DATA / "animated_drawings" / f"char{i}" / "texture.png"
        items.append((f"char{i}", p, MAP_AD))
    for p in sorted(glob.glob(str(DATA / "charactergan_lady" / "*.png"))):
        items.append((f"lady_{Path(p).stem}", Path(p), MAP_LADY))
    return items


def nonhuman_sets():
    return [("char5", DATA / "animated_drawings" / "char5" / "texture.png"),
            ("char6", DATA / "animated_drawings" / "char6" / "texture.png"),
            ("garlic", DATA / "animated_drawings" / "drawings" / "garlic.png")]


def draw_overlay(img, kp, gt=None, title=""):
    im = img.copy()
    s = max(1.0, max(im.shape[:2]) / 500)
    col = lambda n: (0, 0, 230) if n.startswith("left") else (230, 80, 0) if n.startswith("right") else (0, 170, 0)
    for a, b in SKETCH_BONE_INDICES:
        pa, pb = kp[a], kp[b]
        cv2.line(im, (int(pa[0]), int(pa[1])), (int(pb[0]), int(pb[1])), col(KEYPOINT_NAMES[b]),
                 max(1, int(2 * s)), cv2.LINE_AA)
    for j, (x, y, c) in enumerate(kp):
        cv2.circle(im, (int(x), int(y)), max(2, int(4 * s)), col(KEYPOINT_NAMES[j]), -1, cv2.LINE_AA)
    if gt:
        for name, (x, y) in gt.items():
            cv2.circle(im, (int(x), int(y)), max(3, int(7 * s)), (0, 0, 0), max(1, int(s)), cv2.LINE_AA)
            j = KI[name]
            cv2.line(im, (int(x), int(y)), (int(kp[j, 0]), int(kp[j, 1])), (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(im, title, (5, int(18 * s)), 0, 0.5 * s, (0, 0, 0), max(1, int(s)), cv2.LINE_AA)
    return im


def _pck_hits(kp, gt, ref):
    return sum(bool(np.hypot(kp[KI[k], 0] - x, kp[KI[k], 1] - y) <= 0.1 * ref)
               for k, (x, y) in gt.items())


def _bone_angle(a, b, gt) -> float:
    """Mean angle (degrees) between the 3D directions (viewer frame) of two results' sketch
    bones whose two joints are annotated in ``gt``."""
    from sketch2pose_addon.core.joint_names import KEYPOINT_SMPLX_INDICES
    ja, jb = (r.joints_3d[list(KEYPOINT_SMPLX_INDICES)] for r in (a, b))
    out = []
    for i, k in SKETCH_BONE_INDICES:
        if KEYPOINT_NAMES[i] in gt and KEYPOINT_NAMES[k] in gt:
            u, v = ja[k] - ja[i], jb[k] - jb[i]
            c = float(u @ v / (np.linalg.norm(u) * np.linalg.norm(v) + 1e-12))
            out.append(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
    return float(np.mean(out))


def eval_real(nets, flip, out_dir: Path, fit: bool = False):
    """PCK@0.1 of the network's joints on the real drawings; with ``fit``, also of the joints
    as the product names them (``pipeline.pose_from_image``: the facing output picks the
    reading, so a figure whose labels came out mirrored is named again the network's way), and
    the 3D bone-direction difference between that fit and the fit from the annotated joints."""
    out_dir.mkdir(parents=True, exist_ok=True)
    ok, tot = np.zeros(18), np.zeros(18)
    ok05 = 0
    fit_hits = []
    per_fig = []
    swaps = []
    tiles = []
    for name, path, mapping in real_sets():
        ann = json.load(open(str(path) + ".json"))["keypoints"]
        gt = {mapping[k]: v for k, v in ann.items() if k in mapping}
        img = load_image(path)
        det = nets.detect(img, flip_test=flip)
        pts = np.array(list(gt.values()))
        ref = max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]))
        good = 0
        for k, (x, y) in gt.items():
            j = KI[k]
            d = np.hypot(det.keypoints[j, 0] - x, det.keypoints[j, 1] - y)
            hit = d <= 0.1 * ref
            ok05 += d <= 0.05 * ref
            ok[j] += hit
            tot[j] += 1
            good += hit
        # diagnostic: would the figure score better with its left and right swapped?
        sw = det.keypoints[[KI[mirror_name(n)] for n in KEYPOINT_NAMES]]
        good_sw = _pck_hits(sw, gt, ref)
        swaps.append(good_sw > good)
        if fit:
            from sketch2pose_addon.core.pipeline import (FitOptions, pose_from_image,
                                                         pose_from_keypoints)
            res = pose_from_image(path, FitOptions(facing="auto"), networks=nets)
            # the same fit from the annotated joints, facing the viewer as every one of these
            # drawings does (looked at: front and three-quarter front views), and how far
            # apart the two 3D poses are
            kp_ann = np.zeros((18, 3))
            for k, (x, y) in gt.items():
                kp_ann[KI[k]] = (x, y, 1.0)
            exact = pose_from_keypoints(kp_ann, img.shape[1::-1], FitOptions(facing="toward"))
            fit_hits.append((name, _pck_hits(res.keypoints, gt, ref), len(gt),
                             res.extras["facing"]["value"], _bone_angle(res, exact, gt)))
        per_fig.append((name, good / len(gt), det.figure_confidence, det.facing))
        ov = draw_overlay(img, det.keypoints, gt, f"{name} pck {good / len(gt):.2f} fig {det.figure_confidence:.2f}")
        cv2.imwrite(str(out_dir / f"{name}.png"), ov)
        tiles.append(ov)
    for name, path in nonhuman_sets():
        img = load_image(path)
        det = nets.detect(img, flip_test=flip)
        per_fig.append((name, None, det.figure_confidence, det.facing))
        ov = draw_overlay(img, det.keypoints, None, f"{name} fig {det.figure_confidence:.2f} "
                                                    f"{'FIGURE' if det.is_figure else 'not a figure'}")
        cv2.imwrite(str(out_dir / f"{name}.png"), ov)
        tiles.append(ov)
    grid = make_grid(tiles, 260)
    cv2.imwrite(str(out_dir / "all.png"), grid)
    print(f"left/right-swapped figures (swapping sides would score better): {int(np.sum(swaps))} of {len(swaps)}")
    print(f"real drawings PCK@0.05 {ok05 / tot.sum():.3f}")
    if fit:
        hits, n = sum(h for _, h, _, _, _ in fit_hits), sum(m for _, _, m, _, _ in fit_hits)
        angles = np.array([a for *_, a in fit_hits])
        print(f"Real drawings, the joints as the product names them (pose_from_image, facing "
              f"from the network): PCK@0.1 {hits / n:.3f}; 3D bone directions against the fit "
              f"from the annotated joints: mean {angles.mean():.1f} deg, median "
              f"{np.median(angles):.1f} deg")
        for name, h, m, fac, ang in fit_hits:
            print(f"  {name:12s} {h / m:.2f}  read as facing {fac}  {ang:5.1f} deg from the "
                  f"annotated joints' fit")
        return ok, tot, per_fig, dict(pck10=hits / n, bone_angle_to_annotated_fit=dict(
            mean=float(angles.mean()), median=float(np.median(angles))),
            per_figure=[(nm, h / m, fac, ang) for nm, h, m, fac, ang in fit_hits])
    return ok, tot, per_fig, None


def make_grid(tiles, h, cols=6):
    rs = []
    for t in tiles:
        s = h / t.shape[0]
        r = cv2.resize(t, (max(1, int(t.shape[1] * s)), h), interpolation=cv2.INTER_AREA)
        w = int(h * 0.9)
        canvas = np.full((h, w, 3), 255, np.uint8)
        r = r[:, :w]
        canvas[:, :r.shape[1]] = r
        rs.append(canvas)
    while len(rs) % cols:
        rs.append(np.full_like(rs[0], 255))
    return np.vstack([np.hstack(rs[i:i + cols]) for i in range(0, len(rs), cols)])


def sure_regions(prob: np.ndarray, above: np.ndarray) -> np.ndarray:
    """The components of ``above`` (a thresholded contact map) whose peak in ``prob`` reaches
    ``contacts.SURE``: the regions the fit closes."""
    n, lab = cv2.connectedComponents(above.astype(np.uint8))
    keep = np.zeros(n, bool)
    for i in range(1, n):
        keep[i] = prob[lab == i].max() >= CONTACT_SURE
    return keep[lab]


def eval_synth(nets, val_dir: Path, n_generate: int = 0, flip: bool = True):
    from models.train_sketchnet import contact_maps, contact_region_pr, load_folder, pck
    if n_generate:
        from models.synth.generate import Generator
        g = Generator(split="heldout", seed=4242)
        ss = [g.sample() for _ in range(n_generate)]
        val = {k: np.stack([s[k] for s in ss]) for k in ss[0]}
    else:
        val = load_folder(val_dir)
    preds, figs, cps, _ = predict_crops(nets, val["image"], flip)
    isf = val["is_figure"].astype(bool)
    ok1, tot = pck(preds[isf], val["kps"][isf], 0.1)
    ok05, _ = pck(preds[isf], val["kps"][isf], 0.05)
    hm_h, hm_w = cps.shape[1:]
    tgt = contact_maps(val["contacts"], val["ncontacts"], hm_h, hm_w) >= 0.5
    pr = cps >= CONTACT_THRESHOLD                      # the product's threshold
    tp = float((pr & tgt).sum())
    # region level (figures only): see train_sketchnet.contact_region_pr
    rp, rr, _, _ = contact_region_pr(pr[isf], tgt[isf])
    rp2, rr2, _, _ = contact_region_pr(pr[isf], tgt[isf], tolerance=2)   # within 2 cells (8 px)
    # the regions the fit closes: those whose peak reaches contacts.SURE (the rest it suggests)
    sure = np.stack([sure_regions(c, p) for c, p in zip(cps[isf], pr[isf])]) if isf.any() \
        else pr[isf]
    sp, sr, _, _ = contact_region_pr(sure, tgt[isf])
    return dict(n=int(isf.sum()), n_neg=int((~isf).sum()),
                pck10=float(ok1.sum() / tot.sum()), pck05=float(ok05.sum() / tot.sum()),
                per_joint=dict(zip(KEYPOINT_NAMES, (ok1 / np.maximum(tot, 1)).round(3).tolist())),
                contact_pixel_p=tp / max(float(pr.sum()), 1), contact_pixel_r=tp / max(float(tgt.sum()), 1),
                contact_region_p=rp, contact_region_r=rr,
                contact_region_p_2cells=rp2, contact_region_r_2cells=rr2,
                contact_sure_region_p=sp, contact_sure_region_r=sr,
                figure_acc=float(((figs >= 0.5) == isf).mean()))


def predict_crops(nets, images, flip=True, subcell=None):
    """Keypoints (N, 18, 3) in crop px as the product decodes them, figure probability (N,),
    contact maps (N, h, w), facing probability (N,) or None."""
    preds, figs, cps, facs = [], [], [], []
    for i in range(0, len(images), 32):
        x = images[i:i + 32].astype(np.float32) / 255.0
        out = nets.infer_all(x, flip)
        hms = out["heatmaps"]
        stride = x.shape[1] / hms.shape[2]
        for hm in hms:
            kp = decode_structured(hm, subcell=subcell) if nets.structured else decode_heatmaps(hm, subcell)
            kp[:, :2] *= stride
            preds.append(kp)
        figs.append(out["figure"])
        cps.append(out["contacts"][:, 0])
        if out["facing"] is not None:
            facs.append(out["facing"])
    return (np.array(preds), np.concatenate(figs), np.concatenate(cps),
            np.concatenate(facs) if facs else None)


VIEW_BINS = (("front", 0.643, 1.01), ("side", -0.643, 0.643), ("back", -1.01, -0.643))


def eval_views(nets, folder: Path, flip=True, subcell=None):
    """Per view: PCK@0.1 / @0.05, median joint error (% of the figure's size), facing accuracy
    (front and back only; side views have no defined answer)."""
    from models.train_sketchnet import load_folder, pck
    d = load_folder(folder)
    isf = d["is_figure"].astype(bool)
    preds, _, _, fac = predict_crops(nets, d["image"][isf], flip, subcell)
    kps, fz = d["kps"][isf], d["facing_z"][isf]
    res = {}
    for name, lo, hi in VIEW_BINS + (("all", -1.01, 1.01),):
        sel = (fz >= lo) & (fz < hi)
        ok1, tot = pck(preds[sel], kps[sel], 0.1)
        ok05, _ = pck(preds[sel], kps[sel], 0.05)
        errs = []
        for p, k in zip(preds[sel], kps[sel]):
            m = k[:, 2] > 0
            if m.sum() < 4:
                continue
            ref = max(np.ptp(k[m, 0]), np.ptp(k[m, 1]), 1.0)
            errs += list(np.hypot(*(p[m, :2] - k[m, :2]).T) / ref)
        r = dict(n=int(sel.sum()), pck10=float(ok1.sum() / max(tot.sum(), 1)),
                 pck05=float(ok05.sum() / max(tot.sum(), 1)), median_err_pct=100 * float(np.median(errs)),
                 mean_err_pct=100 * float(np.mean(errs)))
        sure = sel & (np.abs(fz) >= 0.643)
        if fac is not None and sure.any():
            r["facing_acc"] = float(((fac[sure] >= 0.5) == (fz[sure] > 0)).mean())
            r["facing_n"] = int(sure.sum())
            # read as facing away at a stricter threshold (how often a product rule "away only
            # when facing < 0.3" turns a view around)
            r["facing_away_below_0.3"] = float((fac[sure] < 0.3).mean())
        res[name] = r
    return res


def eval_figure_rule(nets, val_dir: Path, neg_dir: Path):
    """The product's is_figure rule (classifier x joint-confidence ramp, flip-averaged) on
    held-out synthetic figures and non-figures (generate the latter with
    ``python -m models.synth.generate --out models/work/sketchnet/calib_neg_v2 --split heldout
    --seed 777 --shard-size 300 --max-shards 1 --neg-p 1.0``)."""
    from models.train_sketchnet import load_folder
    from sketch2pose_addon.core.keypoints import FIGURE_THRESHOLD, figure_confidence
    res = {}
    for name, folder, want in (("figures", val_dir, 1), ("non-figures", neg_dir, 0)):
        d = load_folder(folder) if folder.exists() else None
        if d is None:
            continue
        sel = d["is_figure"] == want
        imgs = d["image"][sel]
        confs = []
        for i in range(0, len(imgs), 32):
            hm, _, f = nets.infer(imgs[i:i + 32].astype(np.float32) / 255.0)
            for b in range(len(hm)):
                confs.append(figure_confidence(f[b], hm[b].max(axis=(1, 2))))
        confs = np.array(confs)
        res[name] = float(((confs >= FIGURE_THRESHOLD) == bool(want)).mean())
        res[name + "_n"] = int(len(confs))
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, default=ROOT / "models" / "sketch_keypoints.onnx")
    ap.add_argument("--no-flip", action="store_true", help="no flip-test averaging")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--decode", choices=["structured", "argmax"], default="structured")
    ap.add_argument("--zooms", default=None, help="test-time zooms, e.g. '1' or '0.85,1,1.15' "
                    "(default: the product's keypoints.TEST_ZOOMS)")
    ap.add_argument("--val", type=Path, default=ROOT / "models" / "work" / "sketchnet" / "val_v2")
    ap.add_argument("--contact-val", type=Path,
                    default=ROOT / "models" / "work" / "sketchnet" / "val_v3",
                    help="held-out synthetic set whose contact labels are the visible contacts "
                         "(the generator since val_v3); its contact numbers are the ones reported")
    ap.add_argument("--synth", type=int, default=0, help="generate N held-out samples instead of --val")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--views", type=Path, help="per-view held-out synthetic set (see 3. above)")
    ap.add_argument("--subcell", choices=["parabola", "dark"], help="sub-cell refinement "
                    "(default: the product's heatmaps.SUBCELL)")
    ap.add_argument("--views-only", action="store_true", help="only the --views evaluation")
    ap.add_argument("--fit", action="store_true", help="also the real drawings' joints as the "
                    "product names them (the whole pipeline on each: about 2 s a drawing)")
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    nets = SketchNetworks(model_path=a.model, threads=a.threads)
    nets.structured = a.decode == "structured"
    if a.zooms:
        nets.zooms = tuple(float(z) for z in a.zooms.split(","))
    if a.subcell:
        from sketch2pose_addon.core import heatmaps
        heatmaps.SUBCELL = a.subcell
    if a.views:
        vr = eval_views(nets, a.views, not a.no_flip)
        print(f"Held-out synthetic, every azimuth ({a.views.name}):")
        print("| view | n | PCK@0.1 | PCK@0.05 | median error | facing accuracy |\n|---|---|---|---|---|---|")
        for name, r in vr.items():
            fa = (f"{r['facing_acc']:.3f} ({r['facing_n']}); facing < 0.3: {r['facing_away_below_0.3']:.3f}"
                  if "facing_acc" in r else "-")
            print(f"| {name} | {r['n']} | {r['pck10']:.3f} | {r['pck05']:.3f} | {r['median_err_pct']:.2f} % | {fa} |")
        if a.views_only:
            if a.json:
                a.json.write_text(json.dumps(dict(views=vr), indent=1))
            return
    ok, tot, per_fig, as_read = eval_real(nets, not a.no_flip, a.out, fit=a.fit)
    used = tot > 0
    print(f"Real drawings ({sum(1 for f in per_fig if f[1] is not None)} figures), PCK@0.1 "
          f"overall {ok.sum() / tot.sum():.3f}")
    print("| joint | PCK@0.1 | n |\n|---|---|---|")
    for j in np.flatnonzero(used):
        print(f"| {KEYPOINT_NAMES[j]} | {ok[j] / tot[j]:.2f} | {int(tot[j])} |")
    print("per figure (PCK@0.1, figure confidence, facing = P(faces the viewer)):")
    for name, p, c, f in per_fig:
        print(f"  {name:12s} {'-' if p is None else f'{p:.2f}':>5s}  fig {c:.2f}"
              + ("" if f is None else f"  facing {f:.2f}"))
    facings = [f for _, p, _, f in per_fig if p is not None and f is not None]
    if facings:
        print(f"real drawings read as facing the viewer (facing >= 0.5): {np.mean(np.array(facings) >= 0.5):.3f} "
              f"of {len(facings)} (all are drawn from the front or three-quarter front)")
    res = dict(real_pck10=float(ok.sum() / tot.sum()),
               real_per_joint={KEYPOINT_NAMES[j]: float(ok[j] / tot[j]) for j in np.flatnonzero(used)},
               per_figure=per_fig)
    if as_read is not None:
        res["real_as_read"] = as_read
    sets = [("keypoints", a.val)] + ([("contacts", a.contact_val)] if a.contact_val.exists() else [])
    if a.synth or a.val.exists():
        for what, folder in sets:
            m = eval_synth(nets, folder, a.synth if what == "keypoints" else 0, not a.no_flip)
            print(f"Held-out synthetic {folder.name} ({m['n']} figures + {m['n_neg']} negatives): "
                  f"PCK@0.1 {m['pck10']:.3f} PCK@0.05 {m['pck05']:.3f}; contacts pixel P "
                  f"{m['contact_pixel_p']:.2f} R {m['contact_pixel_r']:.2f}, region P "
                  f"{m['contact_region_p']:.2f} R {m['contact_region_r']:.2f} (within 2 cells: P "
                  f"{m['contact_region_p_2cells']:.2f} R {m['contact_region_r_2cells']:.2f}; "
                  f"the sure ones, which the fit closes: P {m['contact_sure_region_p']:.2f} R "
                  f"{m['contact_sure_region_r']:.2f}); "
                  f"figure classifier accuracy {m['figure_acc']:.3f}")
            res["synthetic" if what == "keypoints" else "synthetic_contacts"] = m
        # non-figures: calib_neg_v2 (the negatives the rule was chosen on) and calib_neg_v3
        # (the generator's later negatives, with stout quadrupeds)
        for neg in ("calib_neg_v2", "calib_neg_v3"):
            fr = eval_figure_rule(nets, a.val, a.val.parent / neg)
            if fr:
                print(f"is_figure rule on held-out synthetic: {fr.get('figures', float('nan')):.3f} of "
                      f"{fr.get('figures_n', 0)} figures accepted, {fr.get('non-figures', float('nan')):.3f} of "
                      f"{fr.get('non-figures_n', 0)} non-figures ({neg}) rejected")
                res["figure_rule_" + neg] = fr
    print(f"overlays in {a.out}/")
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
