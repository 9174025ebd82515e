"""Joints files: the 18 drawn joints given by hand instead of the keypoint network.

One reader for the command line, the panel and the batch, so the same file fits the same way
everywhere: ``joints_for_image`` reads the file and, when it was written for a copy of the
sketch of another size (its ``image`` width/height), scales the joints onto the image fitted.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .errors import InputError
from .joint_names import KEYPOINT_NAMES


def load_joints_file(path) -> tuple[np.ndarray, tuple | None]:
    """Read a joints file: a JSON object whose ``keypoints`` member maps the 18 keypoint names
    to [x, y] or [x, y, confidence] (pixels); omitted or null joints are not drawn.
    Returns (keypoints (18, 3), (width, height) of the image it was written for, or None).
    Raises InputError."""
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(f"{p}: no such joints file") from None
    except IsADirectoryError:
        raise InputError(f"{p}: is a folder, not a joints file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read the joints file ({exc})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{p}: not a JSON file (line {exc.lineno}: {exc.msg})") from None
    except RecursionError:
        raise InputError(f"{p}: not a joints file (nested too deeply)") from None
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
    except (KeyError, TypeError, ValueError, OverflowError):
        pass
    return kp, size


def scale_to_image(keypoints: np.ndarray, file_size, image_size) -> np.ndarray:
    """Joints written for an image of ``file_size`` (w, h; None = this image) moved onto an
    image of ``image_size``: a resized copy keeps the drawing at the same relative place."""
    kp = np.asarray(keypoints, float)
    if file_size is None or tuple(file_size) == tuple(image_size):
        return kp.copy()
    (fw, fh), (w, h) = file_size, image_size
    return kp * np.array([w / fw, h / fh, 1.0])


def joints_for_image(path, image_size) -> np.ndarray:
    """The joints of ``path`` in the pixels of the image fitted (``image_size`` = (w, h)).
    Raises InputError (naming the file) for joints the fit refuses, and when a drawn joint lies
    far outside the image (more than the image's own width or height beyond its border): a
    file written for another image."""
    from .pipeline import check_keypoints        # too few joints, collapsed, no bone...
    kp, size = load_joints_file(path)
    kp = scale_to_image(kp, size, image_size)
    check_keypoints(kp, str(Path(path)))           # ... named after the joints file
    w, h = image_size
    drawn = kp[:, 2] > 0
    out = drawn & ((kp[:, 0] < -w) | (kp[:, 0] > 2 * w) | (kp[:, 1] < -h) | (kp[:, 1] > 2 * h))
    if out.any():
        i = int(np.nonzero(out)[0][0])
        raise InputError(f"{Path(path)}: joint {KEYPOINT_NAMES[i]!r} at ({kp[i, 0]:.0f}, "
                         f"{kp[i, 1]:.0f}) lies far outside the {w}x{h} image (joints of "
                         "another image? give its size as \"image\": {\"width\", \"height\"})")
    return kp
