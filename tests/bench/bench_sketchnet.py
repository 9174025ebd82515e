"""Sketch networks: inference time per image (load + framing + network + decoding), by hand.

    .venv/bin/python tests/bench/bench_sketchnet.py [--threads 2] [--n 30] [--model FILE.onnx]

Budget: <= 60 ms per image on 2 CPU cores (network and decoding, image already loaded), ONNX
file <= 30 MB. Also times the synthetic-drawing generator (>= 20 labelled images/s wanted).
"""
import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from sketch2pose_addon.core.image_io import load_image  # noqa: E402
from sketch2pose_addon.core.keypoints import (SketchNetworks, find_figure_box,  # noqa: E402
                                              letterbox_transform, to_network_input)


def timeit(fn, n):
    fn()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1000 * float(np.median(ts)), 1000 * float(np.percentile(ts, 90))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--gen", type=int, default=100, help="generator samples to time (0: skip)")
    ap.add_argument("--model", type=Path, default=ROOT / "models" / "sketch_keypoints.onnx")
    a = ap.parse_args()
    cv2.setNumThreads(1)
    model = a.model
    print(f"model {model.name}: {model.stat().st_size / 1e6:.1f} MB")
    t = time.perf_counter()
    nets = SketchNetworks(model_path=model, threads=a.threads)
    print(f"session creation: {1000 * (time.perf_counter() - t):.0f} ms (once per process)")
    img = load_image(ROOT / "sketch2pose_addon" / "examples" / "char1.png")
    rows = []
    zooms = nets.zooms
    for flip, z in ((True, zooms), (True, (1.0,)), (False, (1.0,))):
        nets.zooms = z
        med, p90 = timeit(lambda: nets.detect(img, flip_test=flip), a.n)
        rows.append((f"detect, char1 {img.shape[1]}x{img.shape[0]}, flip-test={flip}, "
                     f"zooms={','.join(str(v) for v in z)}", med, p90))
    nets.zooms = zooms
    box, _ = find_figure_box(img)
    x = to_network_input(img, letterbox_transform(box))[None, None]
    rows.append(("network only (1 crop)", *timeit(lambda: nets.run_crop(x), a.n)))
    rows.append(("framing only (char1)", *timeit(lambda: find_figure_box(img), a.n)))
    # the shared data beside the checkout (../shared)
    garlic = ROOT.parent / "shared" / "data" / "drawings" / "animated_drawings" / "drawings" / "garlic.png"
    if garlic.exists():
        rows.append(("load_image 4032x3024 photo", *timeit(lambda: load_image(garlic), 5)))
        big = load_image(garlic)
        rows.append(("detect on the 4032x3024 photo", *timeit(lambda: nets.detect(big), 5)))
    print(f"threads={a.threads}")
    print("| step | median ms | p90 ms |\n|---|---|---|")
    for name, med, p90 in rows:
        print(f"| {name} | {med:.1f} | {p90:.1f} |")
    if a.gen:
        from models.synth.generate import Generator
        g = Generator(split="train", seed=5)
        g.sample()
        t = time.perf_counter()
        for _ in range(a.gen):
            g.sample()
        dt = time.perf_counter() - t
        print(f"generator: {a.gen / dt:.1f} labelled images/s (1 process, "
              f"{1000 * dt / a.gen:.1f} ms each)")


if __name__ == "__main__":
    main()
