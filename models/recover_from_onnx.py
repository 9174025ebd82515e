"""Recover a torch checkpoint of the sketch network from an exported ONNX file.

    .venv/bin/python -m models.recover_from_onnx --onnx models/sketch_keypoints.onnx \
        --out models/work/sketchnet_v2/sketchnet_recovered.pt

The export folds every BatchNorm into the convolution before it, so the ONNX initializers are
fused (weight, bias) pairs. They are put back into ``SketchNet`` in the order the convolutions
run (forward hooks on the torch side, graph order on the ONNX side, shapes checked one by one);
each folded BatchNorm becomes the identity (scale 1, shift = the fused bias, running mean 0,
running variance 1 - eps). The recovered network reproduces the ONNX outputs to float
precision (checked on random and synthetic-looking inputs before the file is written). Train
from it with BatchNorm statistics frozen (``train_sketchnet.py --init ... --freeze-bn``): the
folded layers have no batch statistics of their own.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

ROOT = Path(__file__).resolve().parents[1]

from models.sketchnet import SketchNet


def conv_call_order(net: nn.Module, h: int, w: int):
    """Names of the Conv2d / Linear modules in the order the forward pass runs them."""
    order = []
    hooks = []
    for name, m in net.named_modules():
        if isinstance(m, (nn.Conv2d, nn.Linear)):
            hooks.append(m.register_forward_hook(lambda mod, i, o, n=name: order.append(n)))
    with torch.no_grad():
        net(torch.zeros(1, 1, h, w))
    for hk in hooks:
        hk.remove()
    return order


def following_bn(net: nn.Module, conv_name: str):
    """The BatchNorm2d that follows a convolution in this architecture (or None)."""
    mods = dict(net.named_modules())
    parent, _, leaf = conv_name.rpartition(".")
    cands = []
    if leaf.startswith("c") and leaf[1:].isdigit():                  # Block.c1 -> Block.b1
        cands.append(f"{parent}.b{leaf[1:]}" if parent else f"b{leaf[1:]}")
    if leaf.isdigit():                                               # Sequential i -> i + 1
        cands.append(f"{parent}.{int(leaf) + 1}")
    for c in cands:
        if isinstance(mods.get(c), nn.BatchNorm2d):
            return c
    return None


def recover(onnx_path: Path, contact_refiner: bool = True) -> SketchNet:
    """SketchNet with the file's weights, with the 1/2-resolution heatmap head when the file's
    heatmaps are at 1/2 resolution and the facing head when it has a ``facing`` output; its
    input size (rows, cols) as ``net.input_size``."""
    import onnx
    from onnx import numpy_helper
    model = onnx.load(str(onnx_path))
    dims = model.graph.input[0].type.tensor_type.shape.dim
    h, w = int(dims[2].dim_value), int(dims[3].dim_value)
    init = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    outs = {o.name: o for o in model.graph.output}
    facing = "facing" in outs
    hires = "net.hires.out.weight" in init   # 1/2-resolution heatmap head (its last layer has no BatchNorm)
    net = SketchNet(1.0, contact_refiner=contact_refiner, hires=hires, facing=facing).eval()
    mods = dict(net.named_modules())
    order = conv_call_order(net, h, w)
    # ONNX weight-bearing nodes in graph order: Conv (weight, bias) and Gemm / MatMul+Add
    onnx_params = []
    for node in model.graph.node:
        if node.op_type == "Conv":
            onnx_params.append((node.op_type, node.input[1], node.input[2] if len(node.input) > 2 else None))
        elif node.op_type == "Gemm":
            onnx_params.append((node.op_type, node.input[1], node.input[2] if len(node.input) > 2 else None))
    if len(onnx_params) != len(order):
        raise RuntimeError(f"{len(onnx_params)} weight nodes in the ONNX file, {len(order)} in SketchNet")
    sd = {}
    for name, (op, wn, bn) in zip(order, onnx_params):
        m = mods[name]
        W = torch.from_numpy(init[wn].copy())
        b = torch.from_numpy(init[bn].copy()) if bn is not None else torch.zeros(W.shape[0])
        if op == "Gemm" and W.shape != m.weight.shape and W.T.shape == m.weight.shape:
            W = W.T.contiguous()
        if W.shape != m.weight.shape:
            raise RuntimeError(f"{name}: ONNX weight {tuple(W.shape)} vs torch {tuple(m.weight.shape)}")
        sd[f"{name}.weight"] = W
        bn_name = following_bn(net, name)
        if m.bias is not None:
            sd[f"{name}.bias"] = b
        elif bn_name is not None:
            bnm = mods[bn_name]
            sd[f"{bn_name}.weight"] = torch.ones_like(bnm.weight)
            sd[f"{bn_name}.bias"] = b
            sd[f"{bn_name}.running_mean"] = torch.zeros_like(bnm.running_mean)
            sd[f"{bn_name}.running_var"] = torch.full_like(bnm.running_var, 1.0 - bnm.eps)
        else:
            raise RuntimeError(f"{name}: has no bias and no BatchNorm after it")
    full = net.state_dict()
    missing = [k for k in full if k not in sd and not k.endswith("num_batches_tracked")]
    if missing:
        raise RuntimeError(f"not recovered: {missing}")
    for k in full:
        if k.endswith("num_batches_tracked"):
            sd[k] = full[k]
    net.load_state_dict(sd)
    net.input_size = (h, w)
    return net


def check_against_onnx(net: SketchNet, onnx_path: Path, inputs: np.ndarray) -> float:
    import onnxruntime as ort
    from models.sketchnet import ExportWrapper
    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    got = dict(zip(names, sess.run(None, {sess.get_inputs()[0].name: inputs})))
    with torch.no_grad():
        outs = ExportWrapper(net.eval())(torch.from_numpy(inputs))
    ref = dict(zip(["heatmaps", "contacts", "figure", "facing"], [o.numpy() for o in outs]))
    if sorted(ref) != sorted(got):
        raise RuntimeError(f"outputs differ: torch {sorted(ref)}, onnx {sorted(got)}")
    return max(float(np.abs(ref[k] - got[k]).max()) for k in ref)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--onnx", type=Path, default=ROOT / "models" / "sketch_keypoints.onnx")
    ap.add_argument("--out", type=Path, default=ROOT / "models" / "work" / "sketchnet_v2" / "sketchnet_recovered.pt")
    ap.add_argument("--step", type=int, default=19500, help="training step the ONNX file was exported at")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    net = recover(a.onnx)
    h, w = net.input_size
    rng = np.random.default_rng(0)
    x = rng.random((4, 1, h, w), dtype=np.float32)
    x[2:] = (x[2:] > 0.93).astype(np.float32)            # sparse ink-like inputs
    err = check_against_onnx(net, a.onnx, x)
    print(f"recovered {a.onnx.name}: max abs diff torch vs onnxruntime {err:.2e}")
    if err > 1e-4:
        raise SystemExit("recovered network does not reproduce the ONNX outputs")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    sd = net.state_dict()
    torch.save(dict(model=sd, ema=sd, step=a.step, seen=0, best=-1.0, width=1.0, net_h=h, net_w=w,
                    contact_refiner=True, hires=net.hires is not None, facing=net.facing is not None,
                    recovered_from=a.onnx.name, max_diff=err), a.out)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
