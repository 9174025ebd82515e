"""Command line: pose SMPL-X from sketches, no Blender needed.

    python -m sketch2pose_addon.cli IMAGE [IMAGE ...] --out DIR [--keypoints FILE.json]
        [--mode reprojection] [--preview] [--no-contacts] [--lambda-f X] [--quality fast|paper]

Writes DIR/<stem>.json and DIR/<stem>.npz per image (``interfaces.md``); exits 0 when every
image produced a result, 1 when any failed (each failure: one line on stderr), 2 on bad usage.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from .core.errors import InputError
from .core.joint_names import KEYPOINT_NAMES

PROG = "sketch2pose"


def load_keypoints_file(path) -> tuple[np.ndarray, tuple | None]:
    """Read a joints file: a JSON object whose ``keypoints`` member maps the 18 keypoint names
    to [x, y] or [x, y, confidence] (pixels); omitted or null joints are not drawn.
    Returns (keypoints (18, 3), (width, height) or None). Raises InputError."""
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(f"{p}: no such joints file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read the joints file ({exc})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{p}: not a JSON file (line {exc.lineno}: {exc.msg})") from None
    if not isinstance(d, dict) or not isinstance(d.get("keypoints"), dict):
        raise InputError(f"{p}: no 'keypoints' object (expected {{\"keypoints\": "
                         "{\"head\": [x, y, confidence], ...}})")
    joints = d["keypoints"]
    unknown = [k for k in joints if k not in KEYPOINT_NAMES]
    if unknown:
        raise InputError(f"{p}: joints {', '.join(map(str, unknown[:6]))} are not in the "
                         f"18-keypoint sketch skeleton ({', '.join(KEYPOINT_NAMES)})")
    kp = np.zeros((len(KEYPOINT_NAMES), 3))
    for i, name in enumerate(KEYPOINT_NAMES):
        v = joints.get(name)
        if v is None:
            continue
        if (not isinstance(v, (list, tuple)) or len(v) not in (2, 3)
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
            raise InputError(f"{p}: joint {name!r} must be [x, y] or [x, y, confidence], "
                             f"not {json.dumps(v)[:40]}")
        if not all(math.isfinite(x) for x in v):
            raise InputError(f"{p}: joint {name!r} has a non-finite coordinate ({v})")
        kp[i, :len(v)] = v
        if len(v) == 2:
            kp[i, 2] = 1.0
    size = None
    img = d.get("image") if isinstance(d.get("image"), dict) else d
    try:
        w, h = int(img["width"]), int(img["height"])
        if w > 0 and h > 0:
            size = (w, h)
    except (KeyError, TypeError, ValueError):
        pass
    return kp, size


def read_image(path):
    """The image as BGR (raises InputError when it cannot be read)."""
    try:
        from .core.image_io import load_image
    except ImportError:
        load_image = None
    if load_image is not None:
        return load_image(path)
    import cv2
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{path}: not a readable image")
    return img


def parse_args(argv=None):
    ap = argparse.ArgumentParser(prog="python -m sketch2pose_addon.cli",
                                 description="Estimate a 3D SMPL-X pose from character sketches.")
    ap.add_argument("images", nargs="+", metavar="IMAGE", help="sketch image files")
    ap.add_argument("--out", required=True, metavar="DIR", help="output folder")
    ap.add_argument("--keypoints", action="append", metavar="FILE.json",
                    help="fit to these joints instead of running the keypoint network "
                         "(once for all images, or once per image in order)")
    ap.add_argument("--mode", choices=("sketch2pose", "reprojection"), default="sketch2pose",
                    help="reprojection: the plain L2 baseline of the paper")
    ap.add_argument("--preview", action="store_true",
                    help="also write DIR/<stem>_preview.png (fit over sketch, body front/side)")
    ap.add_argument("--no-contacts", action="store_true", help="switch off the contact terms")
    ap.add_argument("--lambda-f", type=float, default=10.0, help="foreshortening weight")
    ap.add_argument("--quality", choices=("fast", "paper"), default="fast",
                    help="fast: lifter start + pose prior, decimated contact mesh; paper: the "
                         "paper's way (EFT, full mesh, cubic foreshortening transform f)")
    ap.add_argument("--foreshortening", choices=("lifter", "paper"), default=None,
                    help="where the target bone foreshortening comes from: the learned lifter, "
                         "or the rough fit through the paper's cubic f (default: from --quality)")
    ap.add_argument("--threads", type=int, default=2, help="CPU threads (default 2)")
    args = ap.parse_args(argv)
    if args.keypoints and len(args.keypoints) not in (1, len(args.images)):
        ap.error(f"give --keypoints once, or once per image ({len(args.images)} images, "
                 f"{len(args.keypoints)} joints files)")
    if not math.isfinite(args.lambda_f) or args.lambda_f < 0:
        ap.error("--lambda-f must be a non-negative number")
    return args


def run_one(image_path: str, kp_file: str | None, out_dir: Path, options, preview: bool,
            stem: str):
    from .core import pipeline
    if kp_file is None:
        result = pipeline.pose_from_image(image_path, options)
        image = None
        if preview:
            image = read_image(image_path)
    else:
        t0 = time.perf_counter()
        kp, size = load_keypoints_file(kp_file)
        image = read_image(image_path)
        h, w = image.shape[:2]
        if size is not None and size != (w, h):
            kp = kp * np.array([w / size[0], h / size[1], 1.0])   # joints for a resized copy
        t_load = time.perf_counter() - t0
        result = pipeline.pose_from_keypoints(kp, (w, h), options, image_path=image_path,
                                              timings={"load": t_load, "keypoints": 0.0})
        result.timings_s["total"] = time.perf_counter() - t0
    json_path, _ = result.write(out_dir, stem)
    if preview:
        from .core.preview import write_preview
        write_preview(result, out_dir / f"{stem}_preview.png", image=image)
    return json_path


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch
    torch.set_num_threads(max(1, args.threads))
    from .core.pipeline import FitOptions
    options = FitOptions(mode=args.mode, lambda_f=args.lambda_f,
                         use_contacts=not args.no_contacts, quality=args.quality,
                         foreshortening=args.foreshortening)
    out_dir = Path(args.out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"{PROG}: cannot create the output folder {out_dir}: {exc.strerror}",
              file=sys.stderr)
        return 1
    failures, stems = 0, set()
    for i, image in enumerate(args.images):
        kp_file = None
        if args.keypoints:
            kp_file = args.keypoints[0] if len(args.keypoints) == 1 else args.keypoints[i]
        stem = Path(image).stem
        while stem in stems:
            stem += "_"
        stems.add(stem)
        try:
            path = run_one(image, kp_file, out_dir, options, args.preview, stem)
            print(f"{image}: wrote {path}")
        except InputError as exc:
            failures += 1
            msg = _one_line(exc)
            named = str(image) in msg or Path(image).name in msg
            print(f"{PROG}: {msg}" if named else f"{PROG}: {image}: {msg}", file=sys.stderr)
        except Exception as exc:  # keep going: one image's failure must not stop the rest
            failures += 1
            print(f"{PROG}: {image}: failed ({type(exc).__name__}: {_one_line(exc)})",
                  file=sys.stderr)
    return 0 if failures == 0 else 1


def _one_line(exc) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


if __name__ == "__main__":
    sys.exit(main())
