"""How a scanned or photographed sketch reads: the shared real drawings under the marks of
capture (uneven light, a shadow, faint pencil, toned paper, a phone photo...), by hand.

    .venv/bin/python tests/bench/bench_capture.py [--kinds orig,gradient,...] [--out DIR]

Each kind is applied to every one of the 19 annotated real drawings (``../shared/data/drawings``,
validation only), which then go through ``SketchNetworks.detect`` as the product runs it. Printed
per kind: PCK@0.1 over the annotated joints (``models/eval_drawings.py``'s measure), the worst
figure's and how many figures fall under half their joints. ``--out`` keeps the degraded images.
The degradations are fixed (seed 0), so two runs print the same.
"""
import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from models.eval_drawings import KI, real_sets  # noqa: E402
from sketch2pose_addon.core.image_io import load_image  # noqa: E402
from sketch2pose_addon.core.keypoints import SketchNetworks  # noqa: E402

KINDS = {
    "orig": "as drawn",
    "gradient": "light from one side: the paper darkens to half across the page",
    "vignette": "a phone's vignetting: corners at about half the light",
    "shadow": "a soft-edged shadow over a third of the page (55 % light)",
    "lowcontrast": "faint pencil: the strokes 35 % as dark",
    "warm_paper": "yellowish paper, darker toward the bottom",
    "noise_jpeg": "a light gradient, sensor noise (sd 8) and JPEG quality 40",
    "inverted": "white strokes on black (chalkboard, dark-mode drawing apps)",
    "gray_paper": "mid-grey toned paper with grain",
    "phone": "vignette, tilt of the light, blur, a colour cast and JPEG 60",
}


def degrade(img: np.ndarray, kind: str, rng) -> np.ndarray:
    """``img`` (BGR uint8) with the marks of one kind of capture."""
    img = img.astype(np.float32)
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r = np.hypot((xx - w / 2) / (w / 2), (yy - h / 2) / (h / 2))

    def jpeg(a, q):
        ok, buf = cv2.imencode(".jpg", np.clip(a, 0, 255).astype(np.uint8),
                               [cv2.IMWRITE_JPEG_QUALITY, q])
        return cv2.imdecode(buf, cv2.IMREAD_COLOR).astype(np.float32)

    if kind == "orig":
        out = img
    elif kind == "gradient":
        out = img * (1.0 - 0.5 * xx / w)[..., None]
    elif kind == "vignette":
        out = img * np.clip(1 - 0.45 * np.clip(r, 0, 1.5) ** 2 / 1.125, 0.35, 1)[..., None]
    elif kind == "shadow":
        g = cv2.GaussianBlur(np.where(xx + 0.5 * yy > 0.8 * w, 0.55, 1.0).astype(np.float32),
                             (0, 0), w / 40)
        out = img * g[..., None]
    elif kind == "lowcontrast":
        out = 255 - (255 - img) * 0.35
    elif kind == "warm_paper":
        out = img * np.array([0.78, 0.9, 0.98], np.float32) * (1 - 0.35 * yy / h)[..., None]
    elif kind == "noise_jpeg":
        out = jpeg(img * (1 - 0.3 * xx / w)[..., None] + rng.normal(0, 8, img.shape), 40)
    elif kind == "inverted":
        out = 255 - img
    elif kind == "gray_paper":
        out = 150 + img / 255.0 * 90 + rng.normal(0, 6, img.shape)
    elif kind == "phone":
        g = (1 - 0.3 * np.clip(r, 0, 1.5) ** 2) * (1 - 0.25 * yy / h)
        out = cv2.GaussianBlur(img * g[..., None], (0, 0), 1.2) * np.array([0.85, 0.92, 1.0],
                                                                          np.float32)
        out = jpeg(out, 60)
    else:
        raise ValueError(f"unknown kind {kind!r}; kinds: {', '.join(KINDS)}")
    return np.clip(out, 0, 255).astype(np.uint8)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, help="keep the degraded drawings here")
    a = ap.parse_args(argv)
    nets = SketchNetworks(threads=a.threads)
    print("| capture | PCK@0.1 | worst figure | figures under 0.5 |\n|---|---|---|---|")
    for kind in a.kinds.split(","):
        rng = np.random.default_rng(0)
        hit = total = 0
        per_figure = []
        for name, path, mapping in real_sets():
            ann = json.load(open(str(path) + ".json"))["keypoints"]
            gt = {mapping[k]: v for k, v in ann.items() if k in mapping}
            img = degrade(load_image(path), kind, rng)
            if a.out is not None:
                a.out.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(a.out / f"{kind}_{name}.jpg"), img)
            kp = nets.detect(img).keypoints
            pts = np.array(list(gt.values()), float)
            ref = max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]))
            n = sum(bool(np.hypot(kp[KI[k], 0] - x, kp[KI[k], 1] - y) <= 0.1 * ref)
                    for k, (x, y) in gt.items())
            hit, total = hit + n, total + len(gt)
            per_figure.append(n / len(gt))
        print(f"| {kind} ({KINDS[kind]}) | {hit / total:.3f} | {min(per_figure):.2f} | "
              f"{sum(f < 0.5 for f in per_figure)} of {len(per_figure)} |", flush=True)


if __name__ == "__main__":
    main()
