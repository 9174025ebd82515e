"""A second stage for the joint heatmaps, trained on the frozen committed network: measured, not
shipped (models/README.md, "Running the network differently: measured, not kept").

    .venv/bin/python -m models.recover_from_onnx --out models/work/sketchnet_recovered.pt
    .venv/bin/python -m models.synth.generate --out models/work/kref/shards --split train \
        --seed 911 --shard-size 250 --mesh-p 0.6 --styles shaded=0.25 --max-shards 8   # and 912
    .venv/bin/python -m models.synth.generate --out models/work/kref/val --split val \
        --seed 2801 --shard-size 250 --max-shards 2 --mesh-p 0.6 --styles shaded=0.25
    .venv/bin/python -m models.train_keypoint_refiner --work models/work/kref --minutes 12 [--loss ce]

The network reads each joint's heatmap off the decoder features with one 1x1 convolution, so
nothing after the decoder weighs one joint's map against another's. The refiner does: dilated
3x3 convolutions (dilation 1, 2, 4, 8, 1; 48 channels) over the decoder features and the 18
quarter-resolution heatmaps, adding a correction to those heatmaps (its last layer starts at
zero, so it starts as the identity); the network's own half-resolution head then reads the
corrected maps. The frozen network's features are computed once for the training drawings and
their mirror images. Loss: the heatmap MSE of the keypoint training (``mse``), or that plus a
cross-entropy over each drawn joint's map (``ce``), which moves peaks rather than their height.
Each 300 steps the trainer's own validation (the plain crop, argmax decoding) is printed for the
network as it is and with the refiner; the best refiner is written to <work>/refiner.pt.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

ROOT = Path(__file__).resolve().parents[1]

from models.sketchnet import N_JOINTS, SketchNet
from models.train_sketchnet import FLIP, gaussian_maps, load_folder, pck
from sketch2pose_addon.core.heatmaps import decode_heatmaps


class KeypointRefiner(nn.Module):
    def __init__(self, cin: int = 32, c: int = 48, dilations=(1, 2, 4, 8, 1)):
        super().__init__()
        layers, prev = [], cin + N_JOINTS
        for d in dilations:
            layers += [nn.Conv2d(prev, c, 3, padding=d, dilation=d), nn.ReLU(inplace=True)]
            prev = c
        self.body = nn.Sequential(*layers)
        self.out = nn.Conv2d(c, N_JOINTS, 3, padding=1)
        with torch.no_grad():
            self.out.weight.zero_()
            self.out.bias.zero_()

    def forward(self, y, heat):
        return heat + self.out(self.body(torch.cat([y, heat], 1)))


def load_net(path: Path) -> SketchNet:
    ck = torch.load(path, map_location="cpu", weights_only=False)
    net = SketchNet(width=ck["width"], contact_refiner=ck["contact_refiner"], hires=ck["hires"],
                    facing=ck["facing"])
    net.load_state_dict(ck["ema"])
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return net


def features(net, folder: Path, mirrors: bool):
    """Decoder features and quarter-resolution heatmaps of the figures in a shard folder, in
    half precision, with their keypoints (crop px). ``mirrors`` (training) adds each crop's
    mirror image (keypoints mirrored, left and right swapped); without it (validation) the
    stem's half-resolution features come too, for the network's half-resolution head."""
    d = load_folder(folder)
    isf = d["is_figure"].astype(bool)
    img, kps = d["image"][isf], d["kps"][isf].astype(np.float32)
    W = img.shape[2]
    out = {"y": [], "heat": [], "h2": [], "kps": []}
    for mirror in ((False, True) if mirrors else (False,)):
        im, k = (img[:, :, ::-1], kps.copy()) if mirror else (img, kps)
        if mirror:
            k[:, :, 0] = W - 1 - k[:, :, 0]
            k = k[:, FLIP]
        with torch.no_grad():
            for i in range(0, len(im), 64):
                x = torch.from_numpy(np.ascontiguousarray(im[i:i + 64]).astype(np.float32) / 255.0)[:, None]
                y, heat, _, _, h2, _ = net.features(x)
                out["y"].append(y.half())
                out["heat"].append(heat.half())
                if not mirrors:
                    out["h2"].append(h2.half())
        out["kps"].append(torch.from_numpy(k))
    return {key: torch.cat(v) for key, v in out.items() if v}


def validate(net, refiner, v, batch: int = 64):
    """PCK@0.1 and @0.05 of the half-resolution maps read from the heatmaps as they are and,
    with ``refiner``, from the corrected ones."""
    preds = {"as is": [], "refined": []}
    with torch.no_grad():
        for i in range(0, len(v["y"]), batch):
            y, heat, h2 = (v[k][i:i + batch].float() for k in ("y", "heat", "h2"))
            for name, h in (("as is", heat), ("refined", refiner(y, heat) if refiner else None)):
                if h is None:
                    continue
                for hm in net.hires(y, h, h2).numpy():
                    kp = decode_heatmaps(hm)
                    kp[:, :2] *= 2.0
                    preds[name].append(kp)
    res = {}
    for name, p in preds.items():
        if p:
            a, t = pck(np.array(p), v["kps"].numpy(), 0.1)
            b, _ = pck(np.array(p), v["kps"].numpy(), 0.05)
            res[name] = (round(float(a.sum() / t.sum()), 4), round(float(b.sum() / t.sum()), 4))
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=ROOT / "models" / "work" / "kref")
    ap.add_argument("--ckpt", type=Path, default=ROOT / "models" / "work" / "sketchnet_recovered.pt")
    ap.add_argument("--minutes", type=float, default=12.0)
    ap.add_argument("--loss", choices=("mse", "ce"), default="mse")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    net = load_net(a.ckpt)
    tr = features(net, a.work / "shards", mirrors=True)
    va = features(net, a.work / "val", mirrors=False)
    print(f"{len(tr['y'])} training crops, {len(va['y'])} validation crops; {validate(net, None, va)}", flush=True)
    refiner = KeypointRefiner()
    opt = torch.optim.Adam(refiner.parameters(), a.lr)
    rng = np.random.default_rng(0)
    t0, step, best = time.time(), 0, -1.0

    def check():
        nonlocal best
        r = validate(net, refiner, va)
        print(f"{time.time() - t0:.0f} s, step {step}: {r}", flush=True)
        if r["refined"][0] > best:
            best = r["refined"][0]
            torch.save(refiner.state_dict(), a.work / "refiner.pt")

    while time.time() - t0 < a.minutes * 60:
        idx = rng.integers(0, len(tr["y"]), a.batch)
        y, heat, k = tr["y"][idx].float(), tr["heat"][idx].float(), tr["kps"][idx].numpy()
        tgt = torch.from_numpy(gaussian_maps(k, heat.shape[2], heat.shape[3]))
        for g in opt.param_groups:                        # cosine over the wall time
            g["lr"] = a.lr * 0.5 * (1 + np.cos(np.pi * min((time.time() - t0) / (a.minutes * 60), 1.0)))
        out = refiner(y, heat)
        loss = ((out - tgt) ** 2).mean() * 1000.0
        if a.loss == "ce":
            drawn = torch.from_numpy(k[:, :, 2] > 0)
            t = tgt.flatten(2)[drawn]
            t = t / t.sum(1, keepdim=True).clamp_min(1e-6)
            loss = loss - (t * F.log_softmax((out / 0.05).flatten(2)[drawn], 1)).sum(1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        if step % 300 == 0:
            check()
    check()


if __name__ == "__main__":
    main()
