"""Second stage of the sketch network: train the self-contact refiner with everything else
frozen (the keypoints and the figure score stay exactly as trained by train_sketchnet.py).

    nohup .venv/bin/python -m models.train_contact_head --ckpt models/work/sketchnet/sketchnet_best.pt \
        --minutes 25 > models/work/sketchnet/train_contact.log 2>&1 &
    .venv/bin/python -m models.export_onnx --ckpt models/work/sketchnet/sketchnet_contact.pt

The first-stage contact head (a 2-layer 3x3 head on the decoder features) fires wherever a hand
is near the body: on held-out synthetic drawings its strongest response was as high on
drawings without any contact as on drawings with one. The refiner (``sketchnet.ContactRefiner``)
sees the decoder features, the 18 joint heatmaps and the first head's logit, with dilated
convolutions for context. Data: the same synthetic shards and augmentation as the keypoint
training. Loss: BCE on the Gaussian contact targets, positives weighted ``--pos-weight``.
Selection: region F1 at the paper's 0.5 threshold on a held-out synthetic set of its own
(``--select``, default models/work/sketchnet/val_c2, generated with ``python -m
models.synth.generate --out models/work/sketchnet/val_c2 --split heldout --seed 1001
--shard-size 600 --max-shards 1``), so the numbers reported on val_v3 are not the ones it was
chosen on. Output: <work>/sketchnet_contact.pt (the full network's EMA weights + refiner).
"""
from __future__ import annotations

import argparse
import copy
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

from models.sketchnet import SketchNet
from models.train_sketchnet import (HM_H, HM_W, Pool, contact_maps,
                                    contact_region_pr, draw_batch, load_folder, log)

WORK = ROOT / "models" / "work" / "sketchnet"


def contact_scores(net, data, threshold=0.5, batch=64):
    """Pixel and region precision / recall of the contact map at ``threshold`` on figures."""
    isf = data["is_figure"].astype(bool)
    probs = []
    net.eval()
    with torch.no_grad():
        for i in range(0, len(data["image"]), batch):
            x = torch.from_numpy(data["image"][i:i + batch].astype(np.float32) / 255.0)[:, None]
            probs.append(torch.sigmoid(net(x)[1]).numpy()[:, 0])
    p = np.concatenate(probs)[isf]
    tgt = contact_maps(data["contacts"][isf], data["ncontacts"][isf], HM_H, HM_W) >= 0.5
    pr = p >= threshold
    tp = float((pr & tgt).sum())
    rp, rr, n_pred, n_true = contact_region_pr(pr, tgt)
    f1 = 2 * rp * rr / max(rp + rr, 1e-9)
    rp2, rr2, _, _ = contact_region_pr(pr, tgt, tolerance=2)
    has = data["ncontacts"][isf] > 0
    false_img = float(pr[~has].reshape(int((~has).sum()), -1).any(1).mean()) if (~has).any() else 0.0
    return dict(pixel_p=tp / max(float(pr.sum()), 1.0), pixel_r=tp / max(float(tgt.sum()), 1.0),
                region_p=rp, region_r=rr, region_f1=f1, n_pred=n_pred, n_true=n_true,
                region_p_2cells=rp2, region_r_2cells=rr2,
                images_without_contact_with_a_region=false_img)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", type=Path, default=WORK / "sketchnet_best.pt")
    ap.add_argument("--work", type=Path, default=WORK)
    ap.add_argument("--out", type=Path, default=WORK / "sketchnet_contact.pt")
    ap.add_argument("--select", type=Path, default=WORK / "val_c2")
    ap.add_argument("--minutes", type=float, default=25.0)
    ap.add_argument("--steps", type=int, default=100000)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--pos-weight", type=float, default=10.0)
    ap.add_argument("--eval-every", type=int, default=300)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--pool", type=int, default=40000)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    cv2.setNumThreads(1)
    rng = np.random.default_rng(int(time.time()))

    ck = torch.load(a.ckpt, map_location="cpu", weights_only=False)
    net = SketchNet(ck.get("width", 1.0), contact_refiner=True, hires=ck.get("hires", False),
                    facing=ck.get("facing", False))
    missing, unexpected = net.load_state_dict(ck["ema"], strict=False)
    assert not unexpected and all(k.startswith("refiner.") for k in missing), (missing, unexpected)
    for name, p in net.named_parameters():
        p.requires_grad_(name.startswith("refiner."))
    params = [p for p in net.parameters() if p.requires_grad]
    ema = copy.deepcopy(net)            # evaluated and saved: EMA of the refiner's weights
    opt = torch.optim.AdamW(params, lr=a.lr, weight_decay=1e-4)
    log(f"contact refiner on {a.ckpt} (step {ck.get('step')}): {sum(p.numel() for p in params)} "
        f"trainable parameters, pos weight {a.pos_weight}, batch {a.batch}, threads {a.threads}")

    sel = load_folder(a.select)
    base = contact_scores(net, sel) if sel is not None else None
    if base:
        log(f"before (refiner untrained): {base}")
    pool = Pool(a.work / "shards", a.pool)
    pool.refresh()
    best, step, t0, t_log = -1.0, 0, time.time(), time.time()
    run = None
    total_s = a.minutes * 60
    while step < a.steps and time.time() - t0 < total_s:
        frac = min(1.0, (time.time() - t0) / total_s)
        lr = a.lr * (0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * frac)))   # cosine over the time budget
        for g in opt.param_groups:
            g["lr"] = lr
        _, x, _, con_t = draw_batch(pool, a.batch, rng)
        con_t = torch.from_numpy(con_t)
        xb = torch.from_numpy(x)[:, None]
        net.eval()                      # frozen trunk: batch-norm statistics stay as trained
        with torch.no_grad():
            y, heat, c0, _ = net.trunk(xb)
        net.refiner.train()
        logit = net.refiner(y, heat, c0)[:, 0]
        w = torch.where(con_t > 0.3, torch.full_like(con_t, a.pos_weight), torch.ones_like(con_t))
        loss = (F.binary_cross_entropy_with_logits(logit, con_t, reduction="none") * w).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        d = min(0.995, (1 + step) / (10 + step))
        with torch.no_grad():
            for pe, pn in zip(ema.refiner.parameters(), net.refiner.parameters()):
                pe.mul_(d).add_(pn.detach(), alpha=1 - d)
            for be, bn in zip(ema.refiner.buffers(), net.refiner.buffers()):
                be.copy_(bn)
        step += 1
        run = loss.item() if run is None else 0.98 * run + 0.02 * loss.item()
        if time.time() - t_log > 60:
            log(f"step {step} lr {lr:.2e} loss {run:.4f} pool {pool.n}")
            t_log = time.time()
            pool.refresh()
        if sel is not None and (step % a.eval_every == 0):
            m = contact_scores(ema, sel)
            log(f"select step {step}: region P {m['region_p']:.3f} R {m['region_r']:.3f} "
                f"F1 {m['region_f1']:.3f} pixel P {m['pixel_p']:.3f} R {m['pixel_r']:.3f} "
                f"contact-free drawings with a region {m['images_without_contact_with_a_region']:.2f}")
            if m["region_f1"] > best:
                best = m["region_f1"]
                out = dict(ck)
                out.update(ema=ema.state_dict(), contact_refiner=True, opt=None,
                           contact_stage=dict(step=step, select=m, pos_weight=a.pos_weight,
                                              source=str(a.ckpt)))
                torch.save(out, str(a.out) + ".tmp")
                os.replace(str(a.out) + ".tmp", a.out)
                log(f"new best region F1 {best:.3f} -> {a.out}")
    log(f"done: {step} steps in {time.time() - t0:.0f} s, best region F1 {best:.3f}")


if __name__ == "__main__":
    main()
