"""CLI vs panel vs batch on one joints file written for another image size (run by hand):

    PYTHONPATH=. .venv/bin/python tests/bench/bench_one_path.py [--scale 2.0]

The joints file gives char1's hand-made joints for a copy of the sketch ``--scale`` times
larger (``"image": {"width", "height"}`` of that copy); the fit runs on the bundled sketch
itself. The command line, the panel (the operator, bpy module) and the batch each fit it; the
report is the largest distance between their fitted SMPL-X joints (mm, viewer frame).
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent.parent
SKETCH = ROOT / "sketch2pose_addon" / "examples" / "char1.png"

PANEL = r'''
import json, sys
import bpy, torch
torch.set_num_threads(1)
import sketch2pose_addon as addon
addon.register()
from sketch2pose_addon import scene
s = bpy.context.scene.sketch2pose
s.image_source, s.image_path, s.keypoints_path = "FILE", sys.argv[1], sys.argv[2]
assert bpy.ops.sketch2pose.pose_from_sketch() == {"FINISHED"}
res = scene.result_from_prop(s.armature)
print("JOINTS", json.dumps([list(map(float, j)) for j in res.joints_3d]))
'''


def joints_of(result_json):
    d = json.loads(Path(result_json).read_text())
    return np.array(list(d["joints_3d"].values()), float)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scale", type=float, default=2.0)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="one_path_"))
    ann = json.loads((ROOT / "sketch2pose_addon" / "examples" / "char1.annotation.json")
                     .read_text())["keypoints"]
    k = args.scale
    from sketch2pose_addon.core.joint_names import KEYPOINT_NAMES
    kp = {n: [ann[n][0] * k, ann[n][1] * k, 1.0] for n in KEYPOINT_NAMES
          if n in ann and not n.endswith("_toe")}
    joints = tmp / "joints.json"
    joints.write_text(json.dumps({"image": {"width": round(508 * k), "height": round(602 * k)},
                                  "keypoints": kp}))
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    py = sys.executable
    subprocess.run([py, "-m", "sketch2pose_addon.cli", str(SKETCH), "--keypoints", str(joints),
                    "--out", str(tmp / "cli"), "--threads", "1"], check=True, env=env)
    cli = joints_of(tmp / "cli" / "char1.json")
    p = subprocess.run([py, "-c", PANEL, str(SKETCH), str(joints)], capture_output=True,
                       text=True, env=env, cwd=ROOT)
    line = next((l for l in p.stdout.splitlines() if l.startswith("JOINTS ")), None)
    if line is None:
        sys.exit(p.stdout + p.stderr)
    panel = np.array(json.loads(line[7:]), float)
    b = subprocess.run([py, "-m", "sketch2pose_addon.batch", str(SKETCH), "--keypoints",
                        str(joints), "--out", str(tmp / "batch"), "--no-preview"],
                       capture_output=True, text=True, env=env, cwd=ROOT)
    if b.returncode != 0:
        sys.exit(b.stdout + b.stderr)
    batch = joints_of(tmp / "batch" / "char1.json")
    out = {"scale": k,
           "cli_vs_panel_mm": float(np.linalg.norm(cli - panel, axis=1).max() * 1000),
           "cli_vs_batch_mm": float(np.linalg.norm(cli - batch, axis=1).max() * 1000)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
