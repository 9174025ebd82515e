"""Learning curves of sketch-network training runs against wall-clock hours.

    .venv/bin/python -m models.learning_curve --run v3=models/work/v3/snaps_v3 \
        --run v2ft=models/work/v2ft/snaps --views models/work/v3/val_views \
        --out models/work/v3/curve      # -> curve.json, curve.md, curve.png

Each run is a folder of the trainer's snapshots (``train_sketchnet.py --snapshots DIR``,
``snap_sNNNNN.pt``). Every snapshot not yet in ``curve.json`` is exported to ONNX (a temporary
file) and scored as the product runs it (onnxruntime, the six test-time passes):

- ``--views``: synthetic drawings from every azimuth of the *validation* clips (the numbers
  that choose; never the held-out clips): PCK@0.1 / @0.05 over all views and per view, and
  the back views' facing accuracy;
- the real drawings in ``../shared/data/drawings`` (validation only): PCK@0.1.

The hour of a snapshot is its ``elapsed_s`` (the trainer's wall time since its first start,
summed over resumes) or, for snapshots without it, its file time minus the run's first log
line (``--start RUN=HH:MM:SS``).
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from models.eval_drawings import eval_real, eval_views
from models.export_onnx import export
from sketch2pose_addon.core.keypoints import SketchNetworks


def snapshot_hours(path: Path, start: float | None) -> tuple[float, dict]:
    ck = torch.load(path, map_location="cpu", weights_only=False)
    if "elapsed_s" in ck:
        return ck["elapsed_s"] / 3600.0, ck
    if start is None:
        raise SystemExit(f"{path}: no elapsed_s in the snapshot; give --start for its run")
    return (path.stat().st_mtime - start) / 3600.0, ck


def score(onnx: Path, views: Path, threads: int, zooms=None) -> dict:
    nets = SketchNetworks(model_path=onnx, threads=threads)
    if zooms is not None:
        nets.zooms = zooms
    vr = eval_views(nets, views)
    ok, tot, _, _ = eval_real(nets, True, Path(tempfile.mkdtemp(prefix="s2p_curve_")))
    out = dict(real_pck10=float(ok.sum() / tot.sum()))
    for view, r in vr.items():
        out[f"{view}_pck10"], out[f"{view}_pck05"] = r["pck10"], r["pck05"]
        if "facing_acc" in r:
            out[f"{view}_facing_acc"] = r["facing_acc"]
    return out


def plot(rows: list[dict], path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    panels = [("all_pck10", "validation PCK@0.1"), ("all_pck05", "validation PCK@0.05"),
              ("back_facing_acc", "back views read as away"), ("real_pck10", "real drawings PCK@0.1")]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4))
    for ax, (key, title) in zip(axes, panels):
        for run in sorted({r["run"] for r in rows}):
            rs = sorted((r for r in rows if r["run"] == run and key in r), key=lambda r: r["hours"])
            ax.plot([r["hours"] for r in rs], [r[key] for r in rs], marker="o", label=run)
        ax.set_title(title)
        ax.set_xlabel("wall-clock hours (2 shared CPU cores)")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def table(rows: list[dict]) -> str:
    cols = ["run", "hours", "step", "seen", "all_pck10", "all_pck05", "front_pck10", "side_pck10",
            "back_pck10", "front_facing_acc", "back_facing_acc", "real_pck10"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in sorted(rows, key=lambda r: (r["run"], r["hours"])):
        cells = []
        for c in cols:
            v = r.get(c, "")
            cells.append(f"{v:.3f}" if isinstance(v, float) and c != "hours" else
                         f"{v:.2f}" if c == "hours" else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", action="append", required=True, help="NAME=SNAPSHOT_DIR")
    ap.add_argument("--start", action="append", default=[], help="NAME=HH:MM:SS (today) or an "
                    "epoch: the run's start, for snapshots without elapsed_s")
    ap.add_argument("--views", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--passes", choices=["product", "flip"], default="product", help="the "
                    "product's six test-time passes, or the crop and its mirror alone (a third of "
                    "the time; the curve's rows record which)")
    ap.add_argument("--point", action="append", default=[], help="NAME=FILE.onnx@HOURS: an "
                    "exported network scored as one point of run NAME (the committed network at "
                    "hour 0 of its fine-tune, say)")
    ap.add_argument("--every", type=int, default=1, help="score every Nth snapshot of a run "
                    "(its last one always)")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    a.out.mkdir(parents=True, exist_ok=True)
    zooms = (1.0,) if a.passes == "flip" else None
    cache = a.out / "curve.json"
    rows = json.loads(cache.read_text()) if cache.exists() else []
    done = {(r["run"], r["snapshot"]) for r in rows}
    starts = {}
    for s in a.start:
        name, t = s.split("=", 1)
        starts[name] = (float(t) if t.replace(".", "").isdigit() else
                        time.mktime(time.strptime(time.strftime("%Y-%m-%d ") + t, "%Y-%m-%d %H:%M:%S")))
    def add(row):
        rows.append(row)
        print(json.dumps(row), flush=True)
        tmp = cache.with_suffix(".tmp")
        tmp.write_text(json.dumps(rows, indent=1))
        os.replace(tmp, cache)

    for spec in a.point:
        name, rest = spec.split("=", 1)
        onnx, hours = rest.rsplit("@", 1)
        if (name, Path(onnx).name) not in done:
            r = dict(run=name, snapshot=Path(onnx).name, hours=float(hours), step=0, seen=0,
                     passes=a.passes,
                     **score(Path(onnx), a.views, a.threads, zooms))
            add(r)
    for spec in a.run:
        name, folder = spec.split("=", 1)
        snaps = sorted(Path(folder).glob("snap_s*.pt"))
        picked = snaps[::a.every] + ([snaps[-1]] if snaps and snaps[-1] not in snaps[::a.every] else [])
        for snap in picked:
            if (name, snap.name) in done:
                continue
            hours, ck = snapshot_hours(snap, starts.get(name))
            with tempfile.TemporaryDirectory() as tmp:
                onnx = Path(tmp) / "net.onnx"
                export(snap, onnx)
                r = dict(run=name, snapshot=snap.name, hours=round(hours, 3), step=ck.get("step"),
                         seen=ck.get("seen"), passes=a.passes,
                         **score(onnx, a.views, a.threads, zooms))
            add(r)
    (a.out / "curve.md").write_text(table(rows))
    plot(rows, a.out / "curve.png")
    print(table(rows))
    print(f"wrote {a.out}/curve.json, curve.md, curve.png")


if __name__ == "__main__":
    main()
