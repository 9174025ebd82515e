"""Join two exported sketch networks into one ONNX file that averages them.

    .venv/bin/python -m models.ensemble_onnx --a models/sketch_keypoints.onnx \
        --b models/work/sketchnet_v2/v2.onnx --out /tmp/ensemble.onnx [--weight-b 0.5]

Both files take ``image`` (N, 1, H, W) and give ``heatmaps``, ``contacts``, ``figure`` and
``facing`` (see export_onnx.py). The joined file has the same input and outputs, so the product
runs it unchanged:
- ``heatmaps`` on the finer of the two grids: the coarser maps are resampled with the
  training convention (crop pixel p is cell p / stride, ONNX Resize "asymmetric", linear),
  then the two are averaged with weights (1 - w, w);
- ``contacts`` (probabilities) averaged on their common grid;
- ``figure`` and ``facing`` logits averaged.
Checks the joined file against the two files run separately before writing it.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, compose, helper, numpy_helper

OUTPUTS = ("heatmaps", "contacts", "figure", "facing")


def _out_shapes(path: Path) -> dict:
    """Output shapes (batch 1) found by running the file: exported shapes can be symbolic."""
    import onnxruntime as ort
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    dims = sess.get_inputs()[0].shape
    x = np.zeros((1, 1, dims[2], dims[3]), np.float32)
    return {o.name: list(v.shape) for o, v in zip(sess.get_outputs(), sess.run(None, {"image": x}))}


def join(path_a: Path, path_b: Path, weight_b: float = 0.5) -> onnx.ModelProto:
    shapes_a, shapes_b = _out_shapes(path_a), _out_shapes(path_b)
    a, b = onnx.load(str(path_a)), onnx.load(str(path_b))
    for m in (a, b):
        names = [o.name for o in m.graph.output]
        if tuple(names) != OUTPUTS:
            raise ValueError(f"expected outputs {OUTPUTS}, got {names}")
    if a.opset_import[0].version != b.opset_import[0].version:
        raise ValueError("the two files use different opsets")
    a = compose.add_prefix(a, "a_")
    b = compose.add_prefix(b, "b_")
    nodes = list(a.graph.node) + list(b.graph.node)
    inits = list(a.graph.initializer) + list(b.graph.initializer)
    for n in nodes:                      # both read the one shared input
        n.input[:] = ["image" if i in ("a_image", "b_image") else i for i in n.input]
    wa, wb = 1.0 - weight_b, weight_b
    inits += [numpy_helper.from_array(np.array(wa, np.float32), "w_a"),
              numpy_helper.from_array(np.array(wb, np.float32), "w_b")]

    def mix(name, xa, xb):
        nodes.extend([helper.make_node("Mul", [xa, "w_a"], [f"{name}_wa"]),
                      helper.make_node("Mul", [xb, "w_b"], [f"{name}_wb"]),
                      helper.make_node("Add", [f"{name}_wa", f"{name}_wb"], [name])])

    outputs = []
    for name in OUTPUTS:
        sa, sb = shapes_a[name], shapes_b[name]
        xa, xb = "a_" + name, "b_" + name
        if sa[2:] != sb[2:]:             # resample the coarser maps onto the finer grid
            coarse, fine = (xa, xb) if sa[2] < sb[2] else (xb, xa)
            sc, sf = (sa, sb) if sa[2] < sb[2] else (sb, sa)
            scale = numpy_helper.from_array(
                np.array([1, 1, sf[2] / sc[2], sf[3] / sc[3]], np.float32), f"{name}_scale")
            inits.append(scale)
            nodes.append(helper.make_node("Resize", [coarse, "", f"{name}_scale"], [f"{coarse}_up"],
                                          mode="linear",
                                          coordinate_transformation_mode="asymmetric"))
            if coarse == xa:
                xa = f"{coarse}_up"
            else:
                xb = f"{coarse}_up"
            shape = sf
        else:
            shape = sa
        mix(name, xa, xb)
        outputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, ["n"] + shape[1:]))
    graph = helper.make_graph(nodes, "sketch_keypoints_ensemble",
                              [helper.make_tensor_value_info("image", TensorProto.FLOAT,
                                                             ["n", 1] + _out_shape_input(a))],
                              outputs, inits)
    model = helper.make_model(graph, opset_imports=list(a.opset_import),
                              producer_name="sketch2pose ensemble_onnx")
    model.ir_version = min(a.ir_version, b.ir_version)
    onnx.checker.check_model(model)
    return model


def _out_shape_input(model):
    dims = model.graph.input[0].type.tensor_type.shape.dim
    return [dims[2].dim_value, dims[3].dim_value]


def check(joined: Path, path_a: Path, path_b: Path, weight_b: float) -> float:
    """Largest difference between the joined file and the two files averaged by hand (on the
    outputs that share a grid)."""
    import onnxruntime as ort
    sess = [ort.InferenceSession(str(p), providers=["CPUExecutionProvider"])
            for p in (joined, path_a, path_b)]
    h, w = sess[0].get_inputs()[0].shape[2:]
    x = np.random.default_rng(0).random((2, 1, h, w), dtype=np.float32)
    j, ra, rb = [dict(zip(OUTPUTS, s.run(None, {"image": x}))) for s in sess]
    err = 0.0
    for k in OUTPUTS:
        if ra[k].shape == rb[k].shape:
            err = max(err, float(np.abs(j[k] - ((1 - weight_b) * ra[k] + weight_b * rb[k])).max()))
    return err


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--a", type=Path, required=True)
    ap.add_argument("--b", type=Path, required=True)
    ap.add_argument("--weight-b", type=float, default=0.5)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    model = join(a.a, a.b, a.weight_b)
    tmp = a.out.with_suffix(".tmp.onnx")
    onnx.save(model, str(tmp))
    err = check(tmp, a.a, a.b, a.weight_b)
    if err > 1e-4:
        os.remove(tmp)
        raise SystemExit(f"the joined file disagrees with its parts (max abs diff {err:.2e})")
    os.replace(tmp, a.out)
    print(f"wrote {a.out} ({a.out.stat().st_size / 1e6:.1f} MB), max diff vs parts {err:.1e}")


if __name__ == "__main__":
    main()
