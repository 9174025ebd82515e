"""The README's self-contact picture: a hand-on-hip drawing posed with and without the contact
terms, the two ``--preview`` pictures of the command line stacked, each labelled with the gap
the fitted body leaves between the two body parts of the detected contact.

Run by hand (a few minutes on a busy 2-core machine):

    .venv/bin/python tests/bench/render_contacts_picture.py [--draw --seed 450] [--work DIR] [--reuse]

``--draw`` first makes the drawing, ``sketch2pose_addon/examples/hand_on_hip.png``, with the
project's own generator (``models/synth``: a held-out mesh figure forced into the "hips" hand
contact, the whole drawing kept; needs ``models/work/cmu_smplx.npz``), saved in grey levels
(a third of the bytes). Without it the committed drawing is used.

Then the command line poses the drawing twice into ``--work`` with its defaults (``--preview``;
the second time with ``--no-contacts``). The gap is measured the same way on both fitted
bodies: the closest distance between the vertices of the two body parts the first run's
contact names (``core.preview.closest_between_parts``, the parts as the contact terms label
them); the first run's own ``gap_m`` (its contact region only) is printed beside it. The
picture without contacts gets the same two closest points marked on its body views (its
result has no contact to draw). Writes
``sketch2pose_addon/examples/hand_on_hip_contacts.png`` and prints one JSON line with the gaps,
each run's wall and CPU seconds and the load average.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent.parent
sys.path.insert(0, str(ROOT))
EXAMPLES = ROOT / "sketch2pose_addon" / "examples"
DRAWING = EXAMPLES / "hand_on_hip.png"
PICTURE = EXAMPLES / "hand_on_hip_contacts.png"


def make_drawing(seed: int, path: Path = DRAWING) -> dict:
    """The generator's hand-on-hip drawing for ``seed``, saved in grey levels."""
    from models.synth.generate import STYLES, Generator
    g = Generator(split="heldout", seed=seed, neg_p=0.0, views="default", mesh_p=1.0)
    g.keep_canvas = True
    g.contact_kind = "hips"
    s = g.sample()
    grey = cv2.cvtColor(s["canvas"], cv2.COLOR_BGR2GRAY)
    cv2.imwrite(str(path), grey, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    fwd = s["view_R"] @ np.array([0.0, 0.0, 1.0])
    return {"seed": seed, "style": STYLES[s["style"]],
            "yaw_deg": round(float(np.degrees(np.arctan2(fwd[0], fwd[2]))), 1),
            "hand_gap_cm (left, right)": [round(100 * float(v), 2)
                                          for v in s["figure"].hand_gap],
            "size": [int(grey.shape[1]), int(grey.shape[0])], "bytes": path.stat().st_size}


def run_cli(drawing: Path, out: Path, *extra) -> dict:
    """The command line on one drawing; its wall time and the CPU time it used."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "sketch2pose_addon.cli", str(drawing), "--out", str(out),
           "--preview", "--threads", "2", *extra]
    subprocess.run(cmd, cwd=ROOT, check=True)
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {"wall_s": round(time.perf_counter() - t0, 1),
            "cpu_s": round(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime, 1)}


def part_gap(result, body, regions):
    """(gap metres, the two closest points (2, 3) viewer frame, the posed vertices)."""
    from sketch2pose_addon.core.preview import closest_between_parts, posed_vertices
    v, _, parts = posed_vertices(result, body)
    d, i, j = closest_between_parts(v, parts, *regions)
    return d, v[[i, j]], v


def mark_gap(preview, points, vertices):
    """Mark the two closest points on the front and side panels of a preview picture (the
    same pixel map as ``preview_image``): what the picture without contacts lacks."""
    from sketch2pose_addon.core.preview import (PANEL, draw_contact_mark, mesh_panel_map,
                                                rotation_y)
    for k, view in ((1, np.eye(3)), (2, rotation_y(-np.pi / 2))):
        m = mesh_panel_map(vertices, PANEL, view)(points) + [k * PANEL, 0]
        draw_contact_mark(preview, m[0], m[1])
    return preview


def label_bar(width: int, text: str, height: int = 30) -> np.ndarray:
    bar = np.full((height, width, 3), 255, np.uint8)
    cv2.putText(bar, text, (10, height - 9), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (30, 30, 30), 1,
                cv2.LINE_AA)
    return bar


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--draw", action="store_true", help="make the drawing first")
    ap.add_argument("--seed", type=int, default=450)
    ap.add_argument("--work", default=str(ROOT / "out" / "contacts_picture"))
    ap.add_argument("--out", default=str(PICTURE))
    ap.add_argument("--reuse", action="store_true",
                    help="compose from the results already in --work (no new fits)")
    args = ap.parse_args(argv)
    from sketch2pose_addon.core.pipeline import get_body
    from sketch2pose_addon.core.result import read_result

    report = {"load_average": [round(x, 2) for x in os.getloadavg()]}
    if args.draw:
        report["drawing"] = make_drawing(args.seed)
    work = Path(args.work)
    runs = {"contacts": (work / "contacts", ()), "no_contacts": (work / "no_contacts",
                                                                 ("--no-contacts",))}
    for name, (out, extra) in runs.items():
        report[name] = {} if args.reuse else run_cli(DRAWING, out, *extra)
    with_c = read_result(runs["contacts"][0] / f"{DRAWING.stem}.json")
    without = read_result(runs["no_contacts"][0] / f"{DRAWING.stem}.json")
    found = [c for c in with_c.contacts if len(c.regions) == 2]
    if not found:
        raise SystemExit("no self-contact was detected in the drawing: nothing to compare")
    contact = found[0]
    body = get_body()
    measured = {"contacts": part_gap(with_c, body, contact.regions),
                "no_contacts": part_gap(without, body, contact.regions)}
    gaps = {k: v[0] for k, v in measured.items()}
    report.update({"regions": contact.regions, "bones": contact.bones,
                   "result_gap_m": contact.gap_m,
                   "part_gap_cm": {k: round(100 * v, 2) for k, v in gaps.items()}})
    for name, run in runs.items():
        res = with_c if name == "contacts" else without
        report[name]["fit_s"] = round(res.timings_s.get("fit", 0.0), 1)

    pair = "-".join(contact.regions)
    rows = []
    for name, title in (("contacts", "with contacts"), ("no_contacts", "--no-contacts")):
        img = cv2.imread(str(runs[name][0] / f"{DRAWING.stem}_preview.png"))
        if name == "no_contacts":            # its result has no contact: mark the gap here
            img = np.ascontiguousarray(img)
            mark_gap(img, measured[name][1], measured[name][2])
        rows += [label_bar(img.shape[1], f"{title}: {pair} gap {100 * gaps[name]:.1f} cm"), img]
    picture = np.concatenate(rows, 0)
    cv2.imwrite(args.out, picture, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    report["picture"] = {"path": str(Path(args.out).relative_to(ROOT))
                         if Path(args.out).is_relative_to(ROOT) else args.out,
                         "bytes": Path(args.out).stat().st_size,
                         "size": [int(picture.shape[1]), int(picture.shape[0])]}
    print(json.dumps(report))


if __name__ == "__main__":
    main()
