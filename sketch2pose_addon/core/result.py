"""The result of one sketch: the ``sketch2pose-result/1`` JSON and the SMPL-X ``.npz``.

Layout fixed by ``interfaces.md``. ``PoseResult`` is what the pipeline returns, what the CLI
writes and what the Blender layer reads back.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .joint_names import KEYPOINT_NAMES, SMPLX_JOINT_NAMES, SMPLX_PARAM_SIZES

FORMAT = "sketch2pose-result/1"


@dataclass
class ContactRegion:
    """One perceived self-contact: the sketch bones it touches and its 2D points (pixels);
    after the fit, the two body parts that touch and how far apart they ended up."""
    bones: list            # sketch-bone names, e.g. ["left_wrist", "right_knee"]
    points: np.ndarray     # (P, 2) pixels, x right, y down
    regions: list = field(default_factory=list)   # the two body parts (SMPL-X joint names
    #                        that carry their skin), e.g. ["right_wrist", "left_knee"]
    gap_m: float | None = None     # final 3D gap between them (metres; < 0.02: touching)
    touch: list | None = None      # the artist's contact ["left" | "right", body part]
    #                                (corrections.add_contact); None: found in the drawing
    confidence: float | None = None    # found in the drawing: the contact heatmap's peak in it


@dataclass
class PoseResult:
    image_path: str
    image_size: tuple                      # (width, height) pixels
    keypoints: np.ndarray                  # (18, 3): x, y, confidence (0 = not drawn)
    smplx: dict                            # SMPL-X parameter name -> float32 array
    joints_3d: np.ndarray                  # (55, 3) viewer frame, metres
    contacts: list = field(default_factory=list)    # list[ContactRegion]
    timings_s: dict = field(default_factory=dict)
    extras: dict = field(default_factory=dict)      # free-form diagnostics (JSON-safe)

    def to_json_dict(self) -> dict:
        kp = {name: [float(v) for v in self.keypoints[i]] for i, name in enumerate(KEYPOINT_NAMES)}
        out = {
            "format": FORMAT,
            "image": {"path": str(self.image_path), "width": int(self.image_size[0]),
                      "height": int(self.image_size[1])},
            "keypoints": kp,
            "contacts": [contact_json(c) for c in self.contacts],
            "smplx": {k: np.asarray(self.smplx[k], np.float32).reshape(-1).tolist()
                      for k in SMPLX_PARAM_SIZES},
            "joints_3d": {name: [float(v) for v in self.joints_3d[i]]
                          for i, name in enumerate(SMPLX_JOINT_NAMES)},
            "timings_s": {k: round(float(v), 4) for k, v in self.timings_s.items()},
        }
        if self.extras:
            out["extras"] = self.extras
        return out

    def write(self, out_dir, stem: str | None = None) -> tuple[Path, Path]:
        """Write ``<stem>.json`` and ``<stem>.npz`` into ``out_dir``; returns both paths."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        stem = stem or Path(self.image_path).stem
        json_path, npz_path = out_dir / f"{stem}.json", out_dir / f"{stem}.npz"
        json_path.write_text(json.dumps(self.to_json_dict(), indent=1))
        arrays = {k: np.asarray(self.smplx[k], np.float32).reshape(1, -1)
                  for k in SMPLX_PARAM_SIZES}
        np.savez(npz_path, gender=np.array("neutral"), **arrays)
        return json_path, npz_path


def contact_json(c: ContactRegion) -> dict:
    out = {"bones": list(c.bones), "points": np.asarray(c.points, float).round(2).tolist()}
    if c.regions:
        out["regions"] = list(c.regions)
    if c.gap_m is not None:
        out["gap_m"] = round(float(c.gap_m), 4)
    if c.touch:
        out["touch"] = list(c.touch)
    if c.confidence is not None:
        out["confidence"] = round(float(c.confidence), 3)
    return out


def contact_from_json(c: dict) -> ContactRegion:
    """The inverse of ``contact_json``."""
    return ContactRegion(c["bones"], np.asarray(c["points"], float).reshape(-1, 2),
                         list(c.get("regions", [])), c.get("gap_m"), c.get("touch"),
                         c.get("confidence"))


def suggested_contacts(result: PoseResult) -> list:
    """The contacts the result found but did not close (``extras.contacts_suggested``: the
    heatmap's peak in them is under ``contacts.SURE``), as ContactRegions."""
    return [contact_from_json(c) for c in (result.extras or {}).get("contacts_suggested") or []]


def check_smplx(smplx: dict) -> dict:
    """Validate and normalise an SMPL-X parameter dict (sizes from ``SMPLX_PARAM_SIZES``)."""
    out = {}
    for k, n in SMPLX_PARAM_SIZES.items():
        v = np.asarray(smplx.get(k, np.zeros(n)), np.float32).reshape(-1)
        if v.size != n:
            raise ValueError(f"SMPL-X parameter {k!r} has {v.size} values, expected {n}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"SMPL-X parameter {k!r} is not finite")
        out[k] = v
    return out


def read_result(json_path) -> PoseResult:
    """Read a result JSON back (the CLI's output, or one edited by hand)."""
    d = json.loads(Path(json_path).read_text())
    if d.get("format") != FORMAT:
        raise ValueError(f"{json_path}: not a {FORMAT} file")
    return result_from_json_dict(d)


def result_from_json_dict(d: dict) -> PoseResult:
    """A PoseResult from its ``to_json_dict`` form (a result file, or the copy a scene keeps)."""
    kp = np.array([d["keypoints"].get(n, [0, 0, 0]) for n in KEYPOINT_NAMES], float)
    j3 = np.array([d["joints_3d"][n] for n in SMPLX_JOINT_NAMES], float)
    return PoseResult(
        image_path=d["image"]["path"], image_size=(d["image"]["width"], d["image"]["height"]),
        keypoints=kp, smplx=check_smplx(d["smplx"]), joints_3d=j3,
        contacts=[contact_from_json(c) for c in d.get("contacts", [])],
        timings_s=d.get("timings_s", {}), extras=d.get("extras", {}))


def result_to_text(result: PoseResult) -> str:
    """The result as compact JSON text (what a scene keeps on the result armature)."""
    return json.dumps(result.to_json_dict())


def result_from_text(text: str) -> PoseResult:
    return result_from_json_dict(json.loads(text))
