"""Blender add-on budgets (run by hand, not by pytest):

    PYTHONPATH=. .venv/bin/python tests/bench/bench_addon.py [--threads N]

1. Main thread while a job runs: the bpy module's main thread plays Blender's event loop
   (pump the job as the timer would, sleep 10 ms, repeat) while the core fits, once with the
   worker process (``execution="PROCESS"``, the UI's default) and once with a thread of the
   same interpreter (``THREAD``). Reported: the press (main-thread time of the operator), the
   longest gap between two loop iterations (how long the UI would be frozen at once: the GIL
   held by a job thread, or a slice of the scene update), the longest single pump call, the
   main-thread time of putting the result into the scene, for the first job in a fresh
   process and for a second one.
2. First run in a fresh Blender: a new process with bpy imported and the add-on registered
   presses "Pose from Sketch" (blocking); overhead = wall time to the result in the scene minus
   the core's own time for that run (``timings_s.total``). Also the same fit through the CLI in a
   fresh process (imports included), for scale.
3. Batch peak memory: ``python -m sketch2pose_addon.batch`` on 3 sketches, peak RSS of the
   process (ru_maxrss).

Prints a table and the numbers as JSON. Budgets: press <= 0.3 s, gap <= 100 ms, result into the
scene <= 0.5 s of main thread, first-run overhead <= 3 s, batch peak <= 1.5 GB.
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent.parent
SKETCH = ROOT / "sketch2pose_addon" / "examples" / "char1.png"
NETWORKS = False
NAMES = ("head", "neck", "pelvis", "left_shoulder", "left_elbow", "left_wrist",
         "right_shoulder", "right_elbow", "right_wrist", "left_hip", "left_knee",
         "left_ankle", "right_hip", "right_knee", "right_ankle")


def joints_file(tmp: Path) -> str:
    """The hand-made joints of char1 (``--networks``: '' = let the networks read the sketch)."""
    if NETWORKS:
        return ""
    ann = json.loads((ROOT / "sketch2pose_addon" / "examples" / "char1.annotation.json").read_text())["keypoints"]
    path = tmp / "char1_joints.json"
    path.write_text(json.dumps({"keypoints": {n: ann[n] for n in NAMES}}))
    return str(path)


MAIN_LOOP = r'''
import json, sys, time
t_start = time.perf_counter()
import bpy
import sketch2pose_addon as addon
import torch
torch.set_num_threads(int(sys.argv[3]))
addon.register()
from sketch2pose_addon import jobs
s = bpy.context.scene.sketch2pose
s.image_path, s.keypoints_path = sys.argv[1], sys.argv[2]
out = {}
last, gaps = time.perf_counter(), []          # the same loop with no job: the machine's noise
while len(gaps) < 200:
    time.sleep(0.01)
    now = time.perf_counter()
    gaps.append(now - last - 0.01)
    last = now
out["idle"] = {"max_gap_ms": round(max(gaps) * 1000, 1),
               "p99_gap_ms": round(sorted(gaps)[int(0.99 * len(gaps))] * 1000, 1)}
for run in ("first", "second"):
    t0 = time.perf_counter()
    c0 = time.thread_time()
    bpy.ops.sketch2pose.pose_from_sketch(execution=sys.argv[4])
    t_press = time.perf_counter() - t0          # main thread: imports + request (first run)
    job = jobs.current_job()
    last, gaps = time.perf_counter(), []
    while jobs.current_job() is not None:
        jobs.pump_job()
        time.sleep(0.01)
        now = time.perf_counter()
        gaps.append(now - last - 0.01)
        last = now
    out[run] = {"press_s": round(t_press, 3), "max_gap_ms": round(max(gaps) * 1000, 1),
                "main_thread_cpu_s": round(time.thread_time() - c0, 2),
                "apply_main_s": round(job.apply_s, 3), "apply_calls": job.apply_calls,
                "p99_gap_ms": round(sorted(gaps)[int(0.99 * len(gaps))] * 1000, 1),
                "max_pump_ms": round(job.max_block_s * 1000, 1),
                "job_s": round(time.perf_counter() - t0, 2),
                "core_total_s": job.result.timings_s.get("total"), "outcome": job.outcome}
print("RESULT " + json.dumps(out))
'''

CORE_COLD = r'''
import json, sys, time
import bpy                      # Blender is up; the core's imports and fit are timed
t0 = time.perf_counter()
sys.modules.setdefault("triton", None)
from sketch2pose_addon.core import pipeline
from sketch2pose_addon.core.joints_file import load_joints_file
if sys.argv[2]:
    kp, _ = load_joints_file(sys.argv[2])
    res = pipeline.pose_from_keypoints(kp, (508, 602), image_path=sys.argv[1])
else:
    res = pipeline.pose_from_image(sys.argv[1])
print("RESULT " + json.dumps({"wall_s": round(time.perf_counter() - t0, 2),
                              "core_total_s": res.timings_s["total"]}))
'''

FIRST_RUN = r'''
import json, sys, time
import bpy
import sketch2pose_addon as addon
addon.register()
s = bpy.context.scene.sketch2pose
s.image_path, s.keypoints_path = sys.argv[1], sys.argv[2]
t0 = time.perf_counter()
assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
wall = time.perf_counter() - t0
from sketch2pose_addon import scene
res = scene.result_from_prop(s.armature)
print("RESULT " + json.dumps({"wall_s": round(wall, 2), "core_total_s": res.timings_s["total"]}))
'''


def run_py(code, *args, threads=1):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS=str(threads))
    proc = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True,
                          text=True, env=env, cwd=ROOT, timeout=600)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        raise RuntimeError(proc.stdout[-2000:] + proc.stderr[-2000:])
    return json.loads(line[7:])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--networks", action="store_true",
                    help="detect the joints with the sketch networks instead of the joints file")
    ap.add_argument("--main-thread-only", action="store_true",
                    help="only part 1 (the main thread while a job runs)")
    args = ap.parse_args()
    global NETWORKS
    NETWORKS = args.networks
    tmp = Path(tempfile.mkdtemp(prefix="bench_addon_"))
    joints = joints_file(tmp)
    numbers = {"threads": args.threads, "input": "joints file" if joints else "image"}

    for execution in ("PROCESS", "THREAD"):
        numbers["main_thread_" + execution.lower()] = run_py(
            MAIN_LOOP, SKETCH, joints, args.threads, execution, threads=args.threads)
    numbers["main_thread"] = numbers["main_thread_process"]
    if args.main_thread_only:
        print(json.dumps(numbers))
        return
    # alternate fresh processes (the machine is shared: take the best of 2 each)
    firsts, cores = [], []
    for _ in range(2):
        firsts.append(run_py(FIRST_RUN, SKETCH, joints, threads=args.threads))
        cores.append(run_py(CORE_COLD, SKETCH, joints, threads=args.threads))
    first = min(firsts, key=lambda r: r["wall_s"])
    core = min(cores, key=lambda r: r["wall_s"])
    first["core_cold_wall_s"] = core["wall_s"]
    first["overhead_s"] = round(first["wall_s"] - core["wall_s"], 2)
    numbers["first_run"] = first
    t0 = time.perf_counter()
    cli = [sys.executable, "-m", "sketch2pose_addon.cli", str(SKETCH), "--out", str(tmp / "cli")]
    if joints:
        cli += ["--keypoints", joints]
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS=str(args.threads))
    subprocess.run(cli, check=True, env=env, capture_output=True, cwd=ROOT)
    numbers["first_run"]["cli_fresh_process_s"] = round(time.perf_counter() - t0, 2)

    images = []
    for i in range(3):
        p = tmp / f"sketch{i}.png"
        p.write_bytes(SKETCH.read_bytes())
        images.append(str(p))
    batch = [sys.executable, "-m", "sketch2pose_addon.batch", *images, "--out",
             str(tmp / "batch")] + (["--keypoints", joints] if joints else [])
    t0 = time.perf_counter()
    subprocess.run(batch, check=True, env=env, capture_output=True, cwd=ROOT)
    peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    numbers["batch"] = {"images": 3, "seconds": round(time.perf_counter() - t0, 1),
                        "peak_rss_mb": round(peak_kb / 1024)}

    f, b = numbers["first_run"], numbers["batch"]
    print(f"\nBlender add-on budgets (bpy {__import__('importlib.metadata').metadata.version('bpy')}"
          f", torch threads {args.threads}, input: {numbers['input']}, load average "
          f"{os.getloadavg()[0]:.1f})")
    print("| measure | value | budget |\n|---|---|---|")
    for execution in ("process", "thread"):
        m = numbers["main_thread_" + execution]
        for run in ("first", "second"):
            print(f"| {execution}: longest main-thread gap while a job runs ({run} job) | "
                  f"{m[run]['max_gap_ms']} ms (p99 {m[run]['p99_gap_ms']} ms, longest pump "
                  f"{m[run]['max_pump_ms']} ms) | <= 100 ms |")
            print(f"| {execution}: press ({run} job); press to result; core | "
                  f"{m[run]['press_s']} s; {m[run]['job_s']} s; {m[run]['core_total_s']:.2f} s"
                  f" | <= 0.3 s; core + 2 s |")
            print(f"| {execution}: result into the scene, main thread ({run} job) | "
                  f"{m[run]['apply_main_s']} s in {m[run]['apply_calls']} timer calls | "
                  f"<= 0.5 s |")
        print(f"| {execution}: the same loop with no job (machine noise) | "
              f"{m['idle']['max_gap_ms']} ms (p99 {m['idle']['p99_gap_ms']} ms) | - |")
    print(f"| first run in a fresh Blender: press to result in the scene | {f['wall_s']} s "
          f"(of which fit {f['core_total_s']:.2f} s) | - |")
    print(f"| the core alone in a fresh Blender: imports + fit | {f['core_cold_wall_s']} s | - |")
    print(f"| first run: what the add-on adds to the core's own time | {f['overhead_s']} s "
          f"| <= 3 s |")
    print(f"| same fit through the CLI in a fresh process | {f['cli_fresh_process_s']} s | - |")
    print(f"| batch, 3 sketches: peak RSS | {b['peak_rss_mb']} MB ({b['seconds']} s) | "
          f"<= 1536 MB |")
    print(json.dumps(numbers))


if __name__ == "__main__":
    main()
