"""Export the sketch network checkpoint to ONNX (the file the product runs with onnxruntime).

    .venv/bin/python -m models.export_onnx                       # newest of best/last -> models/sketch_keypoints.onnx
    .venv/bin/python -m models.export_onnx --ckpt models/work/sketchnet_v2/sketchnet_last.pt

Uses the EMA weights. One file, input ``image`` (N, 1, NET_H, NET_W) float32 ink map; outputs
``heatmaps`` (N, 18, H/4, W/4; version 2: H/2, W/2), ``contacts`` (N, 1, H/4, W/4) probability,
``figure`` (N, 1) logit, and in version 2 ``facing`` (N, 1) logit (figure faces the viewer).
Checks onnxruntime against torch on random input before replacing the output file.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]

from models.sketchnet import ExportWrapper, net_from_checkpoint

WORK = ROOT / "models" / "work" / "sketchnet_v2"


def pick_checkpoint(which: str) -> Path:
    cands = {"best": WORK / "sketchnet_best.pt", "last": WORK / "sketchnet_last.pt"}
    if which in cands:
        return cands[which]
    return Path(which)


def export(ckpt: Path, out: Path, weights: str = "ema") -> dict:
    ck = torch.load(ckpt, map_location="cpu", weights_only=False)
    net = net_from_checkpoint(ck)
    net.load_state_dict(ck[weights])
    net.eval()
    h, w = ck.get("net_h", 160), ck.get("net_w", 128)
    model = ExportWrapper(net).eval()
    x = torch.rand(2, 1, h, w)
    tmp = out.with_suffix(".tmp.onnx")
    names = ["heatmaps", "contacts", "figure"] + (["facing"] if net.facing is not None else [])
    torch.onnx.export(model, (x,), str(tmp), input_names=["image"], output_names=names,
                      dynamic_axes={k: {0: "n"} for k in ["image"] + names},
                      opset_version=17, dynamo=False)
    import onnxruntime as ort
    sess = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
    ref = [t.detach().numpy() for t in model(x)]
    got = sess.run(None, {"image": x.numpy()})
    err = max(float(np.abs(a - b).max()) for a, b in zip(ref, got))
    if err > 1e-3:
        os.remove(tmp)
        raise RuntimeError(f"onnxruntime disagrees with torch (max abs diff {err:.2e})")
    os.replace(tmp, out)
    return dict(step=ck.get("step"), seen=ck.get("seen"), val=ck.get("val"), max_diff=err,
                size_mb=out.stat().st_size / 1e6)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", default="last", help="'best', 'last' or a path")
    ap.add_argument("--out", type=Path, default=ROOT / "models" / "sketch_keypoints.onnx")
    ap.add_argument("--weights", default="ema", choices=["ema", "model"])
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    info = export(pick_checkpoint(a.ckpt), a.out, a.weights)
    print(f"exported {a.out} ({info['size_mb']:.1f} MB) from step {info['step']} "
          f"({info['seen']} images seen); onnxruntime vs torch max diff {info['max_diff']:.1e}")


if __name__ == "__main__":
    main()
