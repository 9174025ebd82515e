"""A sheet of four figures against each figure posed alone (``--figures all``, core/figures.py).

    PYTHONPATH=. .venv/bin/python tests/bench/bench_sheet.py --sheets 3 --seed 500 \
        [--picture out/sheet.png] [--threads 1]

Each sheet: four held-out drawings of the project's generator (``models.synth.generate``, paper
made white, as if drawn on one page) at a quarter size each (half width and height), centred in
the cells of a 2x2 grid. The sheet is posed with ``sheet.pose_figures``; each figure is also
posed alone with ``pipeline.pose_from_image``, three times: its own picture alone (its cell
enlarged as the sheet enlarges a thumbnail, ``figures.working_picture``: the sheet's logic
exactly), its cell alone (the same drawing at the same size, on a page of the cell's size) and
the whole drawing at full size. Printed per figure:
the largest and mean angle between the 3D bone directions (17 sketch bones, viewer frame) of
the sheet's result and each alone result, and whether the figures came back in reading order.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from test_figures import bone_angles, cells_of, generated, grid, white_paper  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sheets", type=int, default=3)
    ap.add_argument("--seed", type=int, default=500)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--picture", help="write the first sheet with its skeletons here")
    ap.add_argument("--images", nargs="+", metavar="IMAGE",
                    help="drawings to make the sheets of, four a sheet, instead of generated ones")
    a = ap.parse_args(argv)
    import torch
    torch.set_num_threads(a.threads)
    from sketch2pose_addon.core import figures, pipeline
    from sketch2pose_addon.core.errors import InputError
    from sketch2pose_addon.core.keypoints import SketchNetworks
    from sketch2pose_addon.core.sheet import pose_figures
    nets = SketchNetworks.shared(threads=a.threads)
    tmp = Path(tempfile.mkdtemp())
    rows = []
    print(f"{'sheet':>5} {'fig':>3} {'order':>5} {'own max':>8} {'own mean':>9} "
          f"{'cell max':>8} {'cell mean':>9} {'full max':>8} {'full mean':>9}")
    n_sheets = len(a.images) // 4 if a.images else a.sheets
    for n in range(n_sheets):
        drawings = ([white_paper(cv2.imread(f)) for f in a.images[4 * n:4 * n + 4]] if a.images
                    else [white_paper(generated(a.seed + 4 * n + k)) for k in range(4)])
        cells = cells_of(drawings)
        page = grid(cells)
        sheet = pose_figures(f"sheet{n}.png", image=page, networks=nets)
        if n == 0 and a.picture:
            cv2.imwrite(a.picture, figures.sheet_picture(page, sheet))
        ch, cw = cells[0].shape[:2]
        last = -1
        for r in sheet.results:
            x0, y0, x1, y1 = r.extras["figure"]["box"]
            k = int((y0 + y1) / 2 // ch) * 2 + int((x0 + x1) / 2 // cw)
            # in reading order: each figure found in a later cell than the one before it
            in_order = k > last
            last = k
            out = []
            own = figures.working_picture(cells[k])[0]
            for what, img in (("own", own), ("cell", cells[k]), ("full", drawings[k])):
                path = tmp / f"{n}_{k}_{what}.png"
                cv2.imwrite(str(path), img)
                try:
                    d = bone_angles(r, pipeline.pose_from_image(str(path), networks=nets))
                    out += [float(d.max()), float(d.mean())]
                except InputError:                 # alone, it is not read as a figure
                    out += [float("nan"), float("nan")]
            rows.append(out)
            print(f"{n:>5} {k + 1:>3} {'yes' if in_order else 'NO':>5} "
                  + " ".join(f"{v:8.2f} {m:9.2f}" for v, m in zip(out[::2], out[1::2])),
                  flush=True)
        for s in sheet.skipped:
            print(f"{n:>5}   - skipped: {s.message(f'sheet{n}.png')}")
        if len(sheet.results) != 4:
            print(f"{n:>5} found {len(sheet.results)} figures of 4")
    r = np.array(rows)
    print(f"not read as a figure alone: own picture {np.isnan(r[:, 0]).sum()}, cell "
          f"{np.isnan(r[:, 2]).sum()}, full size {np.isnan(r[:, 4]).sum()}")
    r = np.where(np.isnan(r), np.inf, r)
    for c, what in ((0, "its own picture alone"), (2, "its cell alone"), (4, "full size alone")):
        print(f"figures {len(r)}; sheet vs {what}: largest bone difference: median "
              f"{np.median(r[:, c]):.2f} deg, max {r[:, c].max():.2f} deg, within 3 deg "
              f"{(r[:, c] <= 3).mean() * 100:.0f} %")


if __name__ == "__main__":
    main()
