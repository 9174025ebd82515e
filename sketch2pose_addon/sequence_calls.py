"""A sequence's core call, for ``operators.PoseJob`` (no bpy: it runs in the worker process, or
in Blender's own Python for the bpy module): every drawing fitted alone, the unsure readings
settled by the neighbours (``core.sequence``), and the rest body of the first result's shape.
"""
from __future__ import annotations

from . import worker


def pose_sequence(images, options, keypoints_paths=None, neighbours=True, threads=0,
                  progress=None, cancel=None) -> dict:
    """``images``: file paths in key order; ``options``: ``FitOptions`` fields (a dict) or
    a FitOptions; ``keypoints_paths``: per image None or a joints file. Returns
    {"results": [PoseResult, ...], "rest": RestBody}; raises InputError naming the drawing
    that could not be posed, Cancelled when ``cancel`` is set."""
    from .core import sequence
    from .core.errors import InputError
    from .core.image_io import load_image
    from .core.joints_file import joints_for_image
    if threads > 0:
        import torch
        torch.set_num_threads(threads)
    options = worker.fit_options(options)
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
    results = sequence.pose_sequence(list(images), options, keypoints, neighbours=neighbours,
                                     progress=progress, cancel=cancel)
    return {"results": results,
            "rest": worker.rest_body(options.body_path, results[0].smplx.get("betas"))}
