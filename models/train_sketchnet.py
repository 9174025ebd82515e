"""Train the sketch network on synthetic drawings (models/synth), resumable, CPU or GPU.

    # CPU here (2 shared cores): one generator process feeding shards, 2 torch threads
    nohup .venv/bin/python -m models.train_sketchnet --work models/work --gen-workers 1 \
        --threads 2 --batch 32 --hours 6 > models/work/train_cpu.log 2>&1 &
    # GPU: more generator workers, bigger batches
    .venv/bin/python -m models.train_sketchnet --device cuda --batch 128 --gen-workers 12 --threads 4

Data: shards of ``models.synth.generate`` in <work>/shards (the script starts ``--gen-workers``
generator processes writing there and stops them on exit); a memory pool of the newest
``--pool`` samples is drawn with replacement and re-augmented (affine, flip with left/right
swap, contrast, erasing), so training never waits for the generator. Held-out synthetic
validation: <work>/val (poses from held-out mocap clips). Checkpoints: <work>/sketchnet_last.pt
(every ``--ckpt-min`` minutes and at exit; ``--resume`` continues from it) and
<work>/sketchnet_best.pt (best validation PCK@0.1, EMA weights). Export with
models/export_onnx.py.
"""
from __future__ import annotations

import argparse
import glob
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

# On shared, oversubscribed cores OpenMP's spin-waiting makes 2 threads 3x slower than 1;
# passive waiting keeps 2 threads useful. Must be set before torch is imported.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from models.sketchnet import ENCODER_WEIGHTS, SketchNet, SketchNetV3  # noqa: E402
from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES, mirror_name  # noqa: E402
from sketch2pose_addon.core.heatmaps import decode_heatmaps  # noqa: E402
from sketch2pose_addon.core.keypoints import NET_H, NET_W, STRIDE  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

HM_H, HM_W = NET_H // STRIDE, NET_W // STRIDE
FLIP = np.array([KEYPOINT_NAMES.index(mirror_name(n)) for n in KEYPOINT_NAMES])
SIGMA = 1.5
HI_STRIDE = 2          # version 2: heatmaps at 1/2 resolution
SIGMA_HI = 2.0         # in 1/2-resolution cells (4 crop px; the 1/4 maps' sigma is 6 crop px)
FACING_SURE = 0.3      # facing loss weight ramps from 0 (side view) to 1 at |facing_z| >= this


def log(msg):
    print(f"{time.strftime('%H:%M:%S')} {msg}", flush=True)


# ----------------------------------------------------------------------------- data
class Pool:
    """The newest ``cap`` samples from the shard folder, refreshed as shards appear."""

    def __init__(self, folder: Path, cap: int):
        self.folder, self.cap = folder, cap
        self.seen = set()
        self.arr = None
        self.n = 0
        self.write = 0
        self.total_loaded = 0

    def refresh(self):
        files = sorted(f for f in glob.glob(str(self.folder / "*.npz")) if not f.endswith(".tmp.npz"))
        new = [f for f in files if f not in self.seen]
        new.sort(key=os.path.getmtime)
        for f in new:
            try:
                d = dict(np.load(f))
            except Exception:
                continue
            self.seen.add(f)
            self._add(d)
        return len(new)

    def _add(self, d):
        m = len(d["image"])
        if self.arr is None:
            self.arr = {k: np.zeros((self.cap,) + v.shape[1:], v.dtype) for k, v in d.items()}
        for i in range(m):
            for k in self.arr:
                if k in d:      # shards of older generator versions lack the newer keys
                    self.arr[k][self.write] = d[k][i]
            self.write = (self.write + 1) % self.cap
            self.n = min(self.n + 1, self.cap)
        self.total_loaded += m


def load_folder(folder: Path):
    files = sorted(glob.glob(str(folder / "*.npz")))
    ds = [dict(np.load(f)) for f in files if not f.endswith(".tmp.npz")]
    if not ds:
        return None
    keys = set.intersection(*(set(d) for d in ds))
    return {k: np.concatenate([d[k] for d in ds]) for k in ds[0] if k in keys}


def gaussian_maps(kps, hm_h, hm_w, sigma=SIGMA, stride=STRIDE):
    """(B, 18, 3) crop px + flag -> (B, 18, h, w) targets (0 where not drawn); crop pixel p
    is heatmap cell p / stride."""
    ys = np.arange(hm_h, dtype=np.float32)[None, None, :, None]
    xs = np.arange(hm_w, dtype=np.float32)[None, None, None, :]
    cx = (kps[:, :, 0] / stride)[:, :, None, None]
    cy = (kps[:, :, 1] / stride)[:, :, None, None]
    g = np.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (2 * sigma * sigma))
    g *= (kps[:, :, 2] > 0)[:, :, None, None]
    return g.astype(np.float32)


def contact_maps(cons, ncon, hm_h, hm_w, sigma=1.2):
    B = len(cons)
    out = np.zeros((B, hm_h, hm_w), np.float32)
    ys = np.arange(hm_h, dtype=np.float32)[:, None]
    xs = np.arange(hm_w, dtype=np.float32)[None, :]
    for b in range(B):
        for x, y in cons[b, :ncon[b]]:
            g = np.exp(-((xs - x / STRIDE) ** 2 + (ys - y / STRIDE) ** 2) / (2 * sigma * sigma))
            np.maximum(out[b], g, out=out[b])
    return out


def draw_batch(pool, batch, rng):
    """A training batch drawn with replacement from the pool, freshly augmented: (indices,
    images (B, H, W) float32, keypoints (B, 18, 3) crop px, contact target maps (B, h, w))."""
    idx = rng.integers(0, pool.n, size=batch)
    A = pool.arr
    x, kps, cons = augment_batch(A["image"][idx], A["kps"][idx], A["contacts"][idx],
                                 A["ncontacts"][idx], rng)
    return idx, x, kps, contact_maps(cons, A["ncontacts"][idx], HM_H, HM_W)


def augment_batch(img, kps, cons, ncon, rng, strong=True):
    """Random affine (about the crop centre), horizontal flip with left/right swap, contrast,
    blur and erasing, on uint8 ink maps (0 = paper)."""
    B = len(img)
    out = np.empty((B, NET_H, NET_W), np.float32)
    kps = kps.copy()
    cons = cons.copy()
    for b in range(B):
        im = img[b]
        if strong:
            ang = rng.normal(0, 12) if rng.random() < 0.7 else 0.0
            sc = np.exp(rng.normal(0, 0.12))
            tx, ty = rng.normal(0, 0.05, size=2) * (NET_W, NET_H)
            M = cv2.getRotationMatrix2D((NET_W / 2, NET_H / 2), ang, sc)
            M[:, 2] += (tx, ty)
            flip = rng.random() < 0.5
            if flip:
                Fm = np.array([[-1, 0, NET_W - 1], [0, 1, 0], [0, 0, 1]], np.float64)
                M = (np.vstack([M, [0, 0, 1]]) @ Fm)[:2]
            im = cv2.warpAffine(im, M, (NET_W, NET_H), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            k = kps[b]
            k[:, :2] = k[:, :2] @ M[:, :2].T + M[:, 2]
            if flip:
                kps[b] = k[FLIP]
                k = kps[b]
            inside = (k[:, 0] >= 0) & (k[:, 0] < NET_W) & (k[:, 1] >= 0) & (k[:, 1] < NET_H)
            k[~inside, 2] = 0
            n = ncon[b]
            if n:
                cons[b, :n] = cons[b, :n] @ M[:, :2].T + M[:, 2]
        x = im.astype(np.float32) / 255.0
        if strong:
            if rng.random() < 0.5:
                x = np.clip(x * rng.uniform(0.6, 1.3), 0, 1) ** rng.uniform(0.7, 1.4)
            if rng.random() < 0.15:
                x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.4, 1.0))
            if rng.random() < 0.1:  # an occluding blank patch
                h, w = int(rng.uniform(0.1, 0.35) * NET_H), int(rng.uniform(0.1, 0.35) * NET_W)
                y0, x0 = rng.integers(0, NET_H - h), rng.integers(0, NET_W - w)
                x[y0:y0 + h, x0:x0 + w] = 0
            if rng.random() < 0.1:
                x = np.clip(x + rng.normal(0, 0.05, size=x.shape).astype(np.float32), 0, 1)
        out[b] = x
    return out, kps, cons


# ----------------------------------------------------------------------------- metrics
def pck(pred, kps, thr):
    """PCK over drawn joints; the reference length is the longer side of the joints' box."""
    ok, tot = np.zeros(18), np.zeros(18)
    for p, k in zip(pred, kps):
        m = k[:, 2] > 0
        if m.sum() < 4:
            continue
        box = k[m, :2]
        ref = max(np.ptp(box[:, 0]), np.ptp(box[:, 1]), 1.0)
        d = np.linalg.norm(p[:, :2] - k[:, :2], axis=1)
        ok += (d <= thr * ref) & m
        tot += m
    return ok, tot


def set_train(net, freeze_bn: bool):
    """Training mode; with ``freeze_bn`` the BatchNorm layers keep their running statistics
    (a network recovered from ONNX has folded BatchNorms without batch statistics). Version
    3's frozen first blocks keep theirs too (``SketchNetV3.train``)."""
    net.train()
    if freeze_bn:
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.eval()


def evaluate(net, val, device, batch=64, freeze_bn=False):
    net.eval()
    preds, figs, cps, facs = [], [], [], []
    with torch.no_grad():
        for i in range(0, len(val["image"]), batch):
            x = torch.from_numpy(val["image"][i:i + batch].astype(np.float32) / 255.0)[:, None].to(device)
            out = net(x)
            c, f = out[1], out[2]
            h = (out[3] if len(out) > 3 else out[0]).float().cpu().numpy()
            stride = NET_H / h.shape[2]
            for hm in h:
                kp = decode_heatmaps(hm)
                kp[:, :2] *= stride
                preds.append(kp)
            figs.append(torch.sigmoid(f).float().cpu().numpy()[:, 0])
            cps.append(torch.sigmoid(c).float().cpu().numpy()[:, 0])
            if len(out) > 3:
                facs.append(torch.sigmoid(out[4]).float().cpu().numpy()[:, 0])
    set_train(net, freeze_bn)
    preds = np.array(preds)
    figs = np.concatenate(figs)
    cps = np.concatenate(cps)
    isf = val["is_figure"].astype(bool)
    ok1, tot = pck(preds[isf], val["kps"][isf], 0.1)
    ok05, _ = pck(preds[isf], val["kps"][isf], 0.05)
    facing_acc = float("nan")
    if facs and "facing_z" in val:
        fz = val["facing_z"][isf]
        sure = np.abs(fz) >= 0.5
        facing_acc = float(((np.concatenate(facs)[isf] >= 0.5) == (fz > 0))[sure].mean())
    # figure classifier accuracy and contact pixel precision / recall (threshold 0.5)
    fig_acc = float(((figs >= 0.5) == isf).mean())
    tgt = contact_maps(val["contacts"], val["ncontacts"], HM_H, HM_W) >= 0.5
    pr = cps >= 0.5
    tp = float((pr & tgt).sum())
    prec = tp / max(float(pr.sum()), 1.0)
    rec = tp / max(float(tgt.sum()), 1.0)
    return dict(pck10=float(ok1.sum() / max(tot.sum(), 1)), pck05=float(ok05.sum() / max(tot.sum(), 1)),
                per_joint=(ok1 / np.maximum(tot, 1)).round(3).tolist(), fig_acc=fig_acc,
                contact_p=prec, contact_r=rec, facing_acc=facing_acc)


def contact_region_pr(pred, tgt, tolerance: int = 0):
    """Region-level self-contact precision / recall over (B, h, w) bool maps: a predicted
    region (8-connected component) is right when it overlaps a true one (grown by
    ``tolerance`` cells); a true region is found when a predicted one (grown the same) overlaps
    it. Returns (precision, recall, n predicted, n true)."""
    rp = rpt = rr = rrt = 0
    k = np.ones((2 * tolerance + 1, 2 * tolerance + 1), np.uint8)
    grow = (lambda m: cv2.dilate(m.astype(np.uint8), k) > 0) if tolerance else (lambda m: m)
    for b in range(len(pred)):
        tb, pb = grow(tgt[b]), grow(pred[b])
        n, lab = cv2.connectedComponents(pred[b].astype(np.uint8))
        for i in range(1, n):
            rpt += 1
            rp += bool(tb[lab == i].any())
        n, lab = cv2.connectedComponents(tgt[b].astype(np.uint8))
        for i in range(1, n):
            rrt += 1
            rr += bool(pb[lab == i].any())
    return rp / max(rpt, 1), rr / max(rrt, 1), rpt, rrt


# ----------------------------------------------------------------------------- training
def losses(out, hm_t, kp_flag, con_t, fig_t, is_fig, hm_hi_t=None, facing_z=None):
    """Heatmap MSE (x 1000), contact BCE (positives x 10), figure BCE; version 2 adds the
    1/2-resolution heatmap MSE and the facing BCE (figures only, weighted down toward side
    views, where toward / away is undefined). Returns the total and the parts."""
    heat, contact, fig = out[:3]
    w = torch.ones_like(kp_flag)                     # all joints supervised (absent -> zero map)
    l_hm = (((heat - hm_t) ** 2).mean(dim=(2, 3)) * w).mean() * 1000.0
    pos = con_t > 0.3
    wc = torch.where(pos, torch.full_like(con_t, 10.0), torch.ones_like(con_t))
    l_con = (F.binary_cross_entropy_with_logits(contact[:, 0], con_t, reduction="none") * wc).mean()
    l_fig = F.binary_cross_entropy_with_logits(fig[:, 0], fig_t)
    total = l_hm + 2.0 * l_con + 0.5 * l_fig
    l_hi = l_fac = torch.zeros(())
    if len(out) > 3:
        l_hi = ((out[3] - hm_hi_t) ** 2).mean() * 1000.0
        wf = is_fig * torch.clamp(facing_z.abs() / FACING_SURE, max=1.0)
        l_fac = (F.binary_cross_entropy_with_logits(out[4][:, 0], (facing_z > 0).float(), reduction="none")
                 * wf).sum() / wf.sum().clamp(min=1.0)
        total = 0.5 * l_hm + l_hi + 2.0 * l_con + 0.5 * l_fig + 0.5 * l_fac
    return total, (l_hm.item(), l_con.item(), l_fig.item(), l_hi.item(), l_fac.item())


def start_generators(work: Path, n: int, first_seed: int, mesh_p: float = 0.0,
                     styles: str = "default", shard_size: int = 500):
    procs = []
    for i in range(n):
        seed = first_seed + i
        logf = open(work / f"gen_{seed}.log", "a")
        cmd = [sys.executable, "-m", "models.synth.generate", "--out", str(work / "shards"),
               "--split", "train", "--seed", str(seed), "--shard-size", str(shard_size), "--keep", "200",
               "--mesh-p", str(mesh_p), "--styles", styles]
        procs.append(subprocess.Popen(cmd, cwd=str(ROOT), stdout=logf, stderr=subprocess.STDOUT,
                                      env=dict(os.environ, OMP_NUM_THREADS="1")))
    return procs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=ROOT / "models" / "work")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--width", type=float, default=1.0)
    ap.add_argument("--steps", type=int, default=20000, help="length of the LR schedule")
    ap.add_argument("--hours", type=float, default=1e9, help="stop after this wall time")
    ap.add_argument("--pool", type=int, default=40000)
    ap.add_argument("--min-pool", type=int, default=1000)
    ap.add_argument("--gen-workers", type=int, default=0)
    ap.add_argument("--gen-seed", type=int, default=100)
    ap.add_argument("--shard-size", type=int, default=500, help="drawings per shard the "
                    "generators write (the pool sees a shard when it is complete)")
    ap.add_argument("--mesh-p", type=float, default=0.0, help="the generators' share of figures "
                    "drawn from the body mesh (models/synth/mesh.py)")
    ap.add_argument("--styles", default="default", help="the generators' drawing styles "
                    "(generate.py --styles: e.g. shaded=0.25)")
    ap.add_argument("--ckpt-min", type=float, default=5.0)
    ap.add_argument("--eval-every", type=int, default=500)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--val", type=Path, help="validation shards (default <work>/val)")
    ap.add_argument("--reset-best", action="store_true", help="on resume, forget the best score "
                    "(the validation set changed)")
    ap.add_argument("--amp", action="store_true", help="bfloat16 autocast (GPU; on these CPU cores with AVX-512 BF16 too: 1.35x for v3)")
    ap.add_argument("--v2", action="store_true", help="version 2: 1/2-resolution heatmaps + facing "
                    "logit (and the contact refiner)")
    ap.add_argument("--v3", choices=sorted(ENCODER_WEIGHTS), help="version 3 on this "
                    "ImageNet-pretrained EfficientNet-Lite encoder (implies the version-2 outputs)")
    ap.add_argument("--encoder-lr-scale", type=float, default=0.25, help="with --v3: the "
                    "pretrained encoder's learning rate as a share of --lr")
    ap.add_argument("--freeze-blocks", type=int, default=0, help="with --v3: keep the stem and "
                    "the first N encoder blocks fixed (weights and BatchNorm statistics)")
    ap.add_argument("--init", type=Path, help="start from this checkpoint's EMA weights (new heads "
                    "initialised fresh; e.g. the output of models/recover_from_onnx.py)")
    ap.add_argument("--freeze-bn", action="store_true", help="keep BatchNorm running statistics "
                    "fixed (needed when starting from a network recovered from ONNX)")
    ap.add_argument("--ema-decay", type=float, default=0.999)
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--time-schedule", action="store_true", help="cosine over the wall time "
                    "--hours instead of over --steps (whichever is further along)")
    ap.add_argument("--lr-init-scale", type=float, default=1.0, help="with --init: learning-rate "
                    "factor for the weights taken from the initial checkpoint (new heads get --lr)")
    ap.add_argument("--snapshots", type=Path, help="also write the EMA weights alone (a few MB, "
                    "what export_onnx.py needs) to DIR/snap_sNNNNN.pt every --snapshot-min "
                    "minutes and at the end (the device machine's $OUT)")
    ap.add_argument("--snapshot-min", type=float, default=2.0)
    ap.add_argument("--elapsed-s", type=float, help="on resume, the run's wall time so far "
                    "(default: the checkpoint's elapsed_s; learning curves read it)")
    a = ap.parse_args(argv)

    torch.set_num_threads(a.threads)
    cv2.setNumThreads(1)
    work = a.work
    (work / "shards").mkdir(parents=True, exist_ok=True)
    device = torch.device(a.device)
    rng = np.random.default_rng(int(time.time()))
    procs = start_generators(work, a.gen_workers, a.gen_seed, a.mesh_p, a.styles,
                             a.shard_size) if a.gen_workers else []

    def stop(*_):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, stop)

    a.v2 = a.v2 or bool(a.v3)
    if a.v3:
        arch = dict(v3=a.v3, hires=True, facing=True)
        # ImageNet weights from their wheel, unless a checkpoint gives every weight anyway
        fresh = a.init is None and not (a.resume and (work / "sketchnet_last.pt").exists())
        net = SketchNetV3(a.v3, NET_H, NET_W, pretrained=fresh).to(device)
        ema = SketchNetV3(a.v3, NET_H, NET_W, pretrained=False).to(device)
        net.freeze_first(a.freeze_blocks)
    else:
        arch = dict(contact_refiner=True, hires=True, facing=True) if a.v2 else {}
        net = SketchNet(a.width, **arch).to(device)
        ema = SketchNet(a.width, **arch).to(device)
    if a.init is not None:
        ck0 = torch.load(a.init, map_location=device, weights_only=False)
        res = net.load_state_dict(ck0["ema"], strict=False)
        if res.unexpected_keys:
            raise SystemExit(f"--init: unexpected weights {res.unexpected_keys}")
        log(f"initialised from {a.init} (step {ck0.get('step')}); new: "
            f"{sorted({k.split('.')[0] for k in res.missing_keys})}")
    ema.load_state_dict(net.state_dict())
    for p in ema.parameters():
        p.requires_grad_(False)
    init_keys = set(ck0["ema"]) if a.init is not None else set()
    named = [(n, p) for n, p in net.named_parameters() if p.requires_grad]
    if a.v3:      # the pretrained encoder learns slower than the decoder and heads, always
        enc = {id(p) for p in net.encoder_parameters()}
        init_keys = {n for n, p in named if id(p) in enc}
        a.lr_init_scale = a.encoder_lr_scale
    groups = [dict(params=[p for n, p in named if n in init_keys], scale=a.lr_init_scale),
              dict(params=[p for n, p in named if n not in init_keys], scale=1.0)]
    opt = torch.optim.AdamW([g for g in groups if g["params"]], lr=a.lr, weight_decay=1e-4)
    step, best, seen, elapsed0 = 0, -1.0, 0, 0.0
    last = work / "sketchnet_last.pt"
    if a.resume and last.exists():
        ck = torch.load(last, map_location=device, weights_only=False)
        net.load_state_dict(ck["model"])
        ema.load_state_dict(ck["ema"])
        opt.load_state_dict(ck["opt"])
        step, best, seen = ck["step"], ck.get("best", -1.0), ck.get("seen", 0)
        elapsed0 = ck.get("elapsed_s", 0.0)
        if "elapsed_s" not in ck and a.elapsed_s is None:
            log(f"{last} has no elapsed_s (written before the trainer kept it): the run's "
                "clock starts at 0 again; give --elapsed-s to go on from its hours")
        if a.reset_best:
            best = -1.0
        log(f"resumed from {last} at step {step} ({seen} images seen, best {best:.3f})")
    log(f"params {sum(p.numel() for p in net.parameters()) / 1e6:.2f} M, device {device}, "
        f"threads {a.threads}, batch {a.batch}")

    if a.elapsed_s is not None:
        elapsed0 = a.elapsed_s
    t_run = time.time()

    def elapsed():
        """Wall time of the run, over all its resumes."""
        return elapsed0 + time.time() - t_run

    val = load_folder(a.val or (work / "val"))
    if val is None:
        log("no validation shards in <work>/val: validation skipped")
    pool = Pool(work / "shards", a.pool)
    pool.refresh()
    while pool.n < a.min_pool:
        log(f"waiting for data: {pool.n} samples in pool")
        time.sleep(5)
        pool.refresh()

    def save(path, extra=None):
        ck = dict(model=net.state_dict(), ema=ema.state_dict(), opt=opt.state_dict(), step=step,
                  best=best, seen=seen, width=a.width, net_h=NET_H, net_w=NET_W, time=time.time(),
                  elapsed_s=elapsed(),
                  init=str(a.init) if a.init else None, **arch)
        if extra:
            ck.update(extra)
        tmp = str(path) + ".tmp"
        torch.save(ck, tmp)
        os.replace(tmp, path)

    def snapshot():
        if a.snapshots is None:
            return
        a.snapshots.mkdir(parents=True, exist_ok=True)
        path = a.snapshots / f"snap_s{step:05d}.pt"
        torch.save(dict(ema={k: v.detach().cpu() for k, v in ema.state_dict().items()},
                        step=step, seen=seen, width=a.width, net_h=NET_H, net_w=NET_W,
                        elapsed_s=elapsed(),
                        init=str(a.init) if a.init else None, **arch), str(path) + ".tmp")
        os.replace(str(path) + ".tmp", path)
        log(f"snapshot {path}")

    t_start = time.time()
    t_ckpt = time.time()
    t_snap = time.time()
    t_log = time.time()
    acc = np.zeros(6)
    n_acc = 0
    if val is not None and step == 0:
        m = evaluate(ema, val, device)
        log(f"val at start: PCK@0.1 {m['pck10']:.3f} PCK@0.05 {m['pck05']:.3f} figure acc "
            f"{m['fig_acc']:.3f} contact P {m['contact_p']:.2f} R {m['contact_r']:.2f} "
            f"facing acc {m['facing_acc']:.3f}")
    set_train(net, a.freeze_bn)
    try:
        while True:
            if time.time() - t_start > a.hours * 3600:
                log("time limit reached")
                break
            # LR: warm-up then cosine to 5 % over --steps, then stays at the floor
            warm = a.warmup
            if step < warm:
                lr = a.lr * (step + 1) / warm
            else:
                t = min(1.0, (step - warm) / max(1, a.steps - warm))
                if a.time_schedule:
                    t = max(t, min(1.0, (time.time() - t_start) / (a.hours * 3600)))
                lr = a.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * t)))
            for g in opt.param_groups:
                g["lr"] = lr * g.get("scale", 1.0)
            idx, x, kps, con_t = draw_batch(pool, a.batch, rng)
            A = pool.arr
            hm_t = gaussian_maps(kps, HM_H, HM_W)
            xb = torch.from_numpy(x)[:, None].to(device)
            with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=a.amp):
                out = net(xb)
            out = tuple(o.float() for o in out)
            is_fig = torch.from_numpy(A["is_figure"][idx].astype(np.float32)).to(device)
            extra = {}
            if a.v2:
                extra = dict(hm_hi_t=torch.from_numpy(gaussian_maps(kps, NET_H // HI_STRIDE, NET_W // HI_STRIDE,
                                                                    SIGMA_HI, HI_STRIDE)).to(device),
                             facing_z=torch.from_numpy(A["facing_z"][idx].astype(np.float32)).to(device))
            loss, parts = losses(out, torch.from_numpy(hm_t).to(device),
                                 torch.from_numpy((kps[:, :, 2] > 0).astype(np.float32)).to(device),
                                 torch.from_numpy(con_t).to(device), is_fig, is_fig, **extra)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
            opt.step()
            d = min(a.ema_decay, (1 + step) / (10 + step))
            with torch.no_grad():
                for pe, pn in zip(ema.parameters(), net.parameters()):
                    pe.mul_(d).add_(pn.detach(), alpha=1 - d)
                for be, bn in zip(ema.buffers(), net.buffers()):
                    be.copy_(bn)
            step += 1
            seen += a.batch
            acc += (loss.item(),) + parts
            n_acc += 1
            if time.time() - t_log > 60:
                r = acc / max(n_acc, 1)
                el = time.time() - t_log
                log(f"step {step} seen {seen} lr {lr:.2e} loss {r[0]:.3f} (hm {r[1]:.3f} con {r[2]:.3f} "
                    f"fig {r[3]:.3f} hm_hi {r[4]:.3f} facing {r[5]:.3f}) {n_acc * a.batch / el:.1f} img/s "
                    f"pool {pool.n} (loaded {pool.total_loaded})")
                acc[:] = 0
                n_acc = 0
                t_log = time.time()
                pool.refresh()
            if val is not None and step % a.eval_every == 0:
                m = evaluate(ema, val, device)
                log(f"val step {step}: PCK@0.1 {m['pck10']:.3f} PCK@0.05 {m['pck05']:.3f} "
                    f"figure acc {m['fig_acc']:.3f} contact P {m['contact_p']:.2f} R {m['contact_r']:.2f} "
                    f"facing acc {m['facing_acc']:.3f}")
                if m["pck10"] > best:
                    best = m["pck10"]
                    save(work / "sketchnet_best.pt", dict(val=m))
                    log(f"new best {best:.3f} -> sketchnet_best.pt")
            if time.time() - t_ckpt > a.ckpt_min * 60:
                save(last)
                t_ckpt = time.time()
            if time.time() - t_snap > a.snapshot_min * 60:
                snapshot()
                t_snap = time.time()
    except KeyboardInterrupt:
        log("interrupted")
    finally:
        save(last)
        log(f"saved {last} at step {step}")
        snapshot()
        for p in procs:
            p.terminate()


if __name__ == "__main__":
    main()
