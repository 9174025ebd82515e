"""Train the facing head alone on a frozen sketch network: the keypoints, contacts and figure
score stay exactly those of the starting checkpoint.

    .venv/bin/python -m models.train_facing_head --ckpt models/work/sketchnet_v2/sketchnet_recovered.pt \
        --shards models/work/sketchnet_v2/shards --val models/work/sketchnet_v2/val \
        --out models/work/sketchnet_v2/sketchnet_facing.pt
    .venv/bin/python -m models.export_onnx --ckpt models/work/sketchnet_v2/sketchnet_facing.pt

The facing head (``SketchNet.facing``: 256 -> 64 -> 1 on the pooled bottleneck, the same input
as the figure logit) reads whether the figure faces the viewer. The network's bottleneck
already has to know it (the keypoints are named by the character's own sides, so a back view
puts the character's left on the image's left), so the frozen encoder features are computed
once per drawing and its mirror image (a mirrored drawing faces the same way; validation
averages both, as the flip test does), and the head is fitted on them: BCE on ``facing_z > 0``, weighted down toward side views (``train_sketchnet.FACING_SURE``).
Selected by facing accuracy on ``--val`` (drawings whose chest is within 50 deg of facing
toward or away from the viewer).
"""
from __future__ import annotations

import argparse
import copy
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402


from models.sketchnet import SketchNet
from models.train_sketchnet import FACING_SURE, load_folder, log


def pooled_features(net: SketchNet, images: np.ndarray, batch: int = 64, mirror: bool = False) -> np.ndarray:
    """(N, 256) pooled bottleneck features of uint8 ink crops (optionally mirrored)."""
    out = []
    net.eval()
    with torch.no_grad():
        for i in range(0, len(images), batch):
            x = torch.from_numpy(images[i:i + batch].astype(np.float32) / 255.0)[:, None]
            if mirror:
                x = torch.flip(x, dims=[3])
            # the encoder only (the pooled bottleneck does not depend on the decoder)
            f3 = net.d3(net.d2(net.d1(net.stem(x))))
            f3, g = net.ctx(f3)
            out.append(torch.cat([g, f3.amax(dim=(2, 3))], 1).numpy())
    return np.concatenate(out)


def facing_accuracy(prob: np.ndarray, fz: np.ndarray, sure: float = 0.643) -> float:
    m = np.abs(fz) >= sure
    return float(((prob[m] >= 0.5) == (fz[m] > 0)).mean())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", type=Path, required=True)
    ap.add_argument("--shards", type=Path, required=True, help="training shards (train split)")
    ap.add_argument("--val", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--max-train", type=int, default=0, help="use at most this many training figures")
    ap.add_argument("--no-mirror", action="store_true", help="no mirrored copies of the training drawings")
    ap.add_argument("--test", type=Path, help="also report facing accuracy per view on this set")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    ck = torch.load(a.ckpt, map_location="cpu", weights_only=False)
    net = SketchNet(ck.get("width", 1.0), contact_refiner=ck.get("contact_refiner", False),
                    hires=ck.get("hires", False), facing=True)
    res = net.load_state_dict(ck["ema"], strict=False)
    assert not res.unexpected_keys, res.unexpected_keys
    net.eval()

    t0 = time.time()
    tr = load_folder(a.shards)
    va = load_folder(a.val)
    ft = np.flatnonzero(tr["is_figure"].astype(bool))
    if a.max_train:
        ft = np.random.default_rng(0).permutation(ft)[:a.max_train]
    fv = va["is_figure"].astype(bool)
    Xt = pooled_features(net, tr["image"][ft])
    zt = tr["facing_z"][ft]
    if not a.no_mirror:          # a mirrored drawing faces the same way
        Xt = np.concatenate([Xt, pooled_features(net, tr["image"][ft], mirror=True)])
        zt = np.concatenate([zt, zt])
    Xv = pooled_features(net, va["image"][fv])
    Xv_m = pooled_features(net, va["image"][fv], mirror=True)
    zv = va["facing_z"][fv]
    log(f"features: {len(Xt)} training (incl. mirrored), {len(Xv)} validation, {time.time() - t0:.0f} s")

    head = copy.deepcopy(net.facing)
    opt = torch.optim.AdamW(head.parameters(), lr=a.lr, weight_decay=1e-3)
    Xt_t, yt = torch.from_numpy(Xt), torch.from_numpy((zt > 0).astype(np.float32))
    wt = torch.from_numpy(np.clip(np.abs(zt) / FACING_SURE, 0, 1).astype(np.float32))
    Xv_t, Xv_mt = torch.from_numpy(Xv), torch.from_numpy(Xv_m)
    best, best_state = -1.0, None
    n = len(Xt)
    steps_per_epoch = max(1, n // 256)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, a.lr, total_steps=a.epochs * steps_per_epoch)
    for ep in range(a.epochs):
        head.train()
        perm = torch.randperm(n)
        for s in range(steps_per_epoch):
            idx = perm[s * 256:(s + 1) * 256]
            logit = head(Xt_t[idx])[:, 0]
            loss = (F.binary_cross_entropy_with_logits(logit, yt[idx], reduction="none") * wt[idx]).sum() \
                / wt[idx].sum().clamp(min=1.0)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
        head.eval()
        with torch.no_grad():
            pv = 0.5 * (torch.sigmoid(head(Xv_t)) + torch.sigmoid(head(Xv_mt)))[:, 0].numpy()
        acc = facing_accuracy(pv, zv)
        if acc > best:
            best, best_state = acc, copy.deepcopy(head.state_dict())
        if ep % 10 == 0 or ep == a.epochs - 1:
            log(f"epoch {ep}: loss {loss.item():.3f} val facing accuracy {acc:.3f} (best {best:.3f})")
    head.load_state_dict(best_state)
    net.facing = head
    if a.test is not None:
        te = load_folder(a.test)
        fe = te["is_figure"].astype(bool)
        with torch.no_grad():
            pt = 0.5 * (torch.sigmoid(head(torch.from_numpy(pooled_features(net, te["image"][fe]))))
                        + torch.sigmoid(head(torch.from_numpy(pooled_features(net, te["image"][fe], mirror=True)))))
        pt, zte = pt[:, 0].numpy(), te["facing_z"][fe]
        for name, m in (("front", zte >= 0.643), ("back", zte <= -0.643)):
            log(f"{a.test.name} {name}: facing accuracy {((pt[m] >= 0.5) == (zte[m] > 0)).mean():.3f} "
                f"({int(m.sum())} drawings, flip-averaged)")
    sd = net.state_dict()
    out = dict(ck, model=sd, ema=sd, facing=True, facing_val_acc=best, facing_from=str(a.ckpt))
    out.pop("opt", None)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(out, a.out)
    log(f"wrote {a.out}: val facing accuracy {best:.3f}")


if __name__ == "__main__":
    main()
