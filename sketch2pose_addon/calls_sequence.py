"""A sequence's worker-side call (no bpy: it runs where the core runs, as the calls of
``calls.py`` do): every drawing fitted alone, the unsure readings settled by the neighbours
(``core.sequence``), and the rest body of the first result's shape. Also the bpy-free helpers
that list a sequence's drawings: the numbered files of an image sequence, a movie's frames.
"""
from __future__ import annotations

import os
import re
import tempfile

from . import calls


def numbered_files(path: str) -> list:
    """The files of an image sequence that ``path`` (one of them, e.g. ``walk_0001.png``) is
    part of: same folder, same name around the frame number, by frame number."""
    folder, name = os.path.split(path)
    m = re.match(r"^(.*?)(\d+)(\.[^.]+)$", name)
    if m is None:
        return [path] if os.path.isfile(path) else []
    head, _, tail = m.groups()
    pattern = re.compile(re.escape(head) + r"(\d+)" + re.escape(tail) + "$")
    found = []
    for other in os.listdir(folder or "."):
        k = pattern.match(other)
        if k is not None and os.path.isfile(os.path.join(folder, other)):
            found.append((int(k.group(1)), os.path.join(folder, other)))
    return [p for _, p in sorted(found)]


def movie_frames(movie: str, folder: str | None = None) -> list:
    """Every frame of a movie file as a PNG in ``folder`` (default: a new temporary one);
    raises InputError when none can be read."""
    import cv2

    from .core.errors import InputError
    cap = cv2.VideoCapture(movie)
    folder = folder or tempfile.mkdtemp(prefix="sketch2pose_movie_")
    paths = []
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            p = os.path.join(folder, f"frame_{len(paths) + 1:05d}.png")
            cv2.imwrite(p, frame)
            paths.append(p)
    finally:
        cap.release()
    if not paths:
        raise InputError(f"{movie}: no frames could be read from the movie")
    return paths


def pose_sequence(images=(), options=None, movie=None, keypoints_paths=None, neighbours=True,
                  threads=0, progress=None, cancel=None) -> dict:
    """``images``: file paths in key order (or ``movie``: its frames); ``options``:
    ``FitOptions`` fields (a dict) or a FitOptions; ``keypoints_paths``: per image None or a
    joints file. Returns {"results": [PoseResult, ...], "rest": RestBody}; raises InputError
    naming the drawing that could not be posed, Cancelled when ``cancel`` is set."""
    from .core import sequence
    from .core.errors import InputError
    from .core.image_io import load_image
    from .core.joints_file import joints_for_image
    if threads > 0:
        import torch
        torch.set_num_threads(threads)
    options = calls.fit_options(options or {})
    images = list(images or ())
    if movie:
        images = movie_frames(movie)
    if not images:
        raise InputError("no drawings to pose: choose image files, a folder or an image "
                         "sequence")
    keypoints = []
    for image, kp_file in zip(images, keypoints_paths or [None] * len(images)):
        if kp_file:
            h, w = load_image(image).shape[:2]
            keypoints.append(joints_for_image(kp_file, (w, h)))
        else:
            keypoints.append(None)
    results = sequence.pose_sequence(images, options, keypoints, neighbours=neighbours,
                                     progress=progress, cancel=cancel)
    return {"results": results,
            "rest": calls.rest_body(options.body_path, results[0].smplx.get("betas"))}
