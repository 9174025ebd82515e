"""The batch at scale (run by hand, not by pytest):

    PYTHONPATH=. .venv/bin/python tests/bench/bench_batch.py --n 500 [--corrupt 0.05]
        [--keypoints] [--no-preview] [--out DIR]

Writes ``--n`` sketches: copies of the bundled char1 drawing, each one a little different
(scaled 0.6-1.4x, rotated up to +-8 degrees, mirrored half of the time, shifted on a bigger
page) and a share ``--corrupt`` of bad files of several kinds (cut-off PNG, text named .png,
empty file, blank page, 8 px image, JPEG header with garbage). Runs one
``python -m sketch2pose_addon.batch`` process on all of them (the networks read every sketch;
``--keypoints``: one joints file for all instead, which fits the undistorted copies only
approximately) and follows it: the process's resident memory (VmRSS) and peak (VmHWM) as the
sketches get done, read from /proc.

Checks: every bad file is named on stderr with FAILED, every good one has its .json and .blend,
and the summary line counts them. Prints the memory at 50 and at ``--n`` sketches as JSON.
"""
import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent.parent
SKETCH = ROOT / "sketch2pose_addon" / "examples" / "char1.png"
BAD_KINDS = ("cut", "text", "empty", "blank", "tiny", "garbage_jpeg")


def make_inputs(folder: Path, n: int, corrupt: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    src = cv2.imread(str(SKETCH))
    png = SKETCH.read_bytes()
    n_bad = int(round(n * corrupt))
    bad_at = set(rng.choice(n, size=n_bad, replace=False).tolist())
    good, bad = [], []
    for i in range(n):
        if i in bad_at:
            kind = BAD_KINDS[len(bad) % len(BAD_KINDS)]
            path = folder / f"sketch_{i:04d}_{kind}.png"
            if kind == "cut":
                path.write_bytes(png[: len(png) // 3])
            elif kind == "text":
                path.write_text("not an image\n")
            elif kind == "empty":
                path.write_bytes(b"")
            elif kind == "blank":
                cv2.imwrite(str(path), np.full((400, 300, 3), 255, np.uint8))
            elif kind == "tiny":
                cv2.imwrite(str(path), np.zeros((8, 8, 3), np.uint8))
            else:
                path = path.with_suffix(".jpg")
                path.write_bytes(b"\xff\xd8\xff\xe0" + rng.bytes(5000))
            bad.append(path)
            continue
        s = rng.uniform(0.6, 1.4)
        img = cv2.resize(src, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        if rng.random() < 0.5:
            img = img[:, ::-1]
        h, w = img.shape[:2]
        M = cv2.getRotationMatrix2D((w / 2, h / 2), rng.uniform(-8, 8), 1.0)
        img = cv2.warpAffine(img, M, (w, h), borderValue=(255, 255, 255))
        page = np.full((int(h * 1.3), int(w * 1.3), 3), 255, np.uint8)
        y, x = int(rng.integers(0, page.shape[0] - h)), int(rng.integers(0, page.shape[1] - w))
        page[y:y + h, x:x + w] = img
        path = folder / f"sketch_{i:04d}.png"
        cv2.imwrite(str(path), page)
        good.append(path)
    return good, bad


def proc_memory(pid):
    """(VmRSS, VmHWM) of a process in MiB, or None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    vals = {k: int(v) / 1024 for k, v in re.findall(r"^(VmRSS|VmHWM):\s+(\d+) kB", text, re.M)}
    return vals.get("VmRSS"), vals.get("VmHWM")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--corrupt", type=float, default=0.05)
    ap.add_argument("--keypoints", action="store_true")
    ap.add_argument("--no-preview", action="store_true")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", help="work folder (default: a new temporary one)")
    args = ap.parse_args()
    work = Path(args.out or tempfile.mkdtemp(prefix="bench_batch_"))
    images = work / "sketches"
    images.mkdir(parents=True, exist_ok=True)
    good, bad = make_inputs(images, args.n, args.corrupt)
    all_images = sorted(good + bad)
    out = work / "out"
    cmd = [sys.executable, "-m", "sketch2pose_addon.batch", *map(str, all_images),
           "--out", str(out), "--threads", str(args.threads)]
    if args.keypoints:
        ann = json.loads((ROOT / "sketch2pose_addon" / "examples" / "char1.annotation.json")
                         .read_text())["keypoints"]
        from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES
        joints = work / "char1_joints.json"
        joints.write_text(json.dumps({"image": {"width": 508, "height": 602}, "keypoints": {
            n: ann[n] for n in KEYPOINT_NAMES if n in ann and not n.endswith("_toe")}}))
        cmd += ["--keypoints", str(joints)]
    if args.no_preview:
        cmd.append("--no-preview")
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS=str(args.threads))
    print(f"{len(good)} good and {len(bad)} bad sketches in {images}", flush=True)
    t0 = time.perf_counter()
    log_out, log_err = open(work / "stdout.log", "w"), open(work / "stderr.log", "w")
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=env, cwd=ROOT)
    done = [0]
    marks, samples = {}, []
    err_lines = []

    def read_err():
        for line in p.stderr:
            log_err.write(line)
            err_lines.append(line)
            if ": FAILED:" in line:
                done[0] += 1

    t_err = threading.Thread(target=read_err, daemon=True)
    t_err.start()
    out_lines = []
    for line in p.stdout:
        log_out.write(line)
        log_out.flush()
        out_lines.append(line)
        if re.match(r".+: .+\.blend \(\d+\.\d s\)$", line.strip()):
            done[0] += 1
        mem = proc_memory(p.pid)
        if mem is not None:
            samples.append((done[0], time.perf_counter() - t0, *mem))
            for mark in (10, 50, 100, 200, 300, 400, args.n):
                if done[0] >= mark and mark not in marks:
                    marks[mark] = {"rss_mib": round(mem[0]), "peak_mib": round(mem[1]),
                                   "wall_s": round(time.perf_counter() - t0)}
                    print(f"  {mark} sketches: RSS {mem[0]:.0f} MiB, peak {mem[1]:.0f} MiB, "
                          f"{time.perf_counter() - t0:.0f} s", flush=True)
    p.wait()
    t_err.join(10)
    if samples and args.n not in marks:      # the last sketches failed: no stdout line after
        n_done, t, rss, peak = samples[-1]
        marks[f"{n_done} (last sample)"] = {"rss_mib": round(rss), "peak_mib": round(peak),
                                            "wall_s": round(t)}
    wall = time.perf_counter() - t0
    stderr = "".join(err_lines)
    failed_named = [b for b in bad if f"{b}: FAILED:" in stderr]
    missing = [g for g in good if not (out / f"{g.stem}.json").exists()
               or not (out / f"{g.stem}.blend").exists()]
    wrongly_failed = [g for g in good if f"{g}: FAILED:" in stderr]
    summary = next((l.strip() for l in reversed(out_lines) if "sketches posed" in l), "")
    report = {"n": args.n, "bad": len(bad), "bad_named": len(failed_named),
              "good": len(good), "good_missing": len(missing),
              "good_failed": [str(g.name) for g in wrongly_failed][:20],
              "summary": summary, "exit": p.returncode, "wall_s": round(wall),
              "s_per_sketch": round(wall / args.n, 2), "memory": marks,
              "keypoints": "joints file" if args.keypoints else "networks",
              "work": str(work)}
    print(json.dumps(report, indent=1))
    (work / "report.json").write_text(json.dumps({**report, "samples": samples}))
    ok = len(failed_named) == len(bad) and p.returncode == 1
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
