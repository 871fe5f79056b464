#!/usr/bin/env bash
# Estimation from principal markers on takes held out by take (BENCHMARKS.md).
# Needs ../shared/data. Usage: scripts/bench-eval.sh [extra train args...]
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
export BIN=target/release/mocapdb SHARED=../shared/data/cmu
python3 - "$@" <<'PY'
import glob, json, math, os, subprocess, sys, tempfile
extra = sys.argv[1:]
BIN, S = os.environ["BIN"], os.environ["SHARED"]
tmp = tempfile.mkdtemp()
def run(*args):
    return json.loads(subprocess.run([BIN, *args, "--json"], check=True, capture_output=True, text=True).stdout)
def train(files, out):
    return run("train", "--input", *files, "--out", out, *extra)
def evaluate(model, files):
    return run("eval", "--model", model, "--input", *files)["estimate"]

# 1. BVH walks and runs of subjects 07, 08, 35: every 5th take (by name) held out.
takes = sorted(glob.glob(f"{S}/bvh/0[78]/*.bvh") + glob.glob(f"{S}/bvh/35/*.bvh"))
held = takes[2::5]
train_set = [t for t in takes if t not in held]
r = train(train_set, f"{tmp}/walks.bin")
e = evaluate(f"{tmp}/walks.bin", held)
names = " ".join(os.path.basename(t)[:-4] for t in held)
print(f"walks/runs 07+08+35: trained on {len(train_set)} takes ({r['frames']} frames), "
      f"{len(r['principal_markers'])} principal markers {' '.join(r['principal_markers'])}, {r['leaves']} leaves, shrinkage {r['shrinkage']}")
print(f"  held out ({len(held)} takes, {e['frames']} frames): {names}")
print(f"  model {e['rms_mm']:.2f} mm (p95 frame {e['p95_frame_rms_mm']:.2f}) | global linear {e['baseline_global_linear_rms_mm']:.2f} mm | "
      f"nearest neighbour {e['baseline_nearest_neighbor_rms_mm']:.2f} mm | model/global {e['rms_mm']/e['baseline_global_linear_rms_mm']:.2f}")

# 2. Leave one take out over the six CMU C3D takes of the first pass.
six = [f"{S}/c3d/{n}.c3d" for n in ["01_01", "02_01", "02_05", "05_13", "85_02", "85_12"]]
acc = {"rms_mm": 0.0, "baseline_global_linear_rms_mm": 0.0, "baseline_nearest_neighbor_rms_mm": 0.0}
frames = 0
print("leave-one-take-out, six C3D takes (41 markers):")
print("| held out | frames | principal | model mm | global linear mm | nearest neighbour mm |")
print("| --- | --- | --- | --- | --- | --- |")
for t in six:
    rest = [x for x in six if x != t]
    r = train(rest, f"{tmp}/loto.bin")
    e = evaluate(f"{tmp}/loto.bin", [t])
    print(f"| {os.path.basename(t)[:-4]} | {e['frames']} | {len(r['principal_markers'])} | {e['rms_mm']:.1f} | "
          f"{e['baseline_global_linear_rms_mm']:.1f} | {e['baseline_nearest_neighbor_rms_mm']:.1f} |")
    for k in acc:
        acc[k] += e[k] ** 2 * e["frames"]
    frames += e["frames"]
q = {k: math.sqrt(v / frames) for k, v in acc.items()}
print(f"| all (frame-weighted RMS) | {frames} | | {q['rms_mm']:.1f} | {q['baseline_global_linear_rms_mm']:.1f} | {q['baseline_nearest_neighbor_rms_mm']:.1f} |")
PY
