#!/usr/bin/env python3
"""Training, search and codec figures of two builds of mocapdb, in one run
(BENCHMARKS.md, "Restructuring (issue 15)").

For ROUNDS rounds, alternating which build goes first:
- training: `mocapdb train --input ../shared/data/cmu/bvh --json` with each build (wall time;
  the two builds' model files compared byte for byte);
- search: `mocapdb bench-search --input ../shared/data/cmu/bvh --model M --manifest
  ../shared/data/MANIFEST.md --queries Q --dtw-queries 0 --no-variants --json` with each build
  on the same model (planted recall@1 and median, class-retrieval precision@5 of the index and
  of the default refined search, with their medians).
Then `scripts/bench-codec.py BEFORE AFTER ROUNDS` (compress and decompress of the CMU C3D takes).
Prints the medians over rounds per build and the after/before ratios.

Usage: scripts/bench-restructure.py BEFORE_BINARY [AFTER_BINARY, default target/release/mocapdb]
       [ROUNDS, default 3] [QUERIES, default 100]
Needs ../shared/data (cmu/bvh, cmu/c3d, MANIFEST.md).
"""
import filecmp
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
os.chdir(root)
before = os.path.abspath(sys.argv[1])
after = os.path.abspath(sys.argv[2]) if len(sys.argv) > 2 else os.path.abspath("target/release/mocapdb")
rounds = int(sys.argv[3]) if len(sys.argv) > 3 else 3
queries = int(sys.argv[4]) if len(sys.argv) > 4 else 100
bvh = "../shared/data/cmu/bvh"
manifest = "../shared/data/MANIFEST.md"
for need in (bvh, manifest, "../shared/data/cmu/c3d"):
    if not os.path.exists(need):
        sys.exit(f"needs {need}")
builds = {"before": before, "after": after}
tmp = tempfile.mkdtemp(prefix="mocapdb-bench-restructure-")


def run_json(cmd):
    t0 = time.perf_counter()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return time.perf_counter() - t0, json.loads(out)


train_s = {b: [] for b in builds}
identical_models = []
search = {b: [] for b in builds}
model = None
for r in range(rounds):
    order = ["before", "after"] if r % 2 == 0 else ["after", "before"]
    paths = {}
    for b in order:
        paths[b] = os.path.join(tmp, f"model-{b}-{r}.bin")
        secs, _ = run_json([builds[b], "train", "--input", bvh, "--out", paths[b], "--json"])
        train_s[b].append(secs)
        print(f"round {r + 1} train {b}: {secs:.1f} s", file=sys.stderr)
    identical_models.append(filecmp.cmp(paths["before"], paths["after"], shallow=False))
    model = model or paths["after"]
    for b in order:
        secs, rep = run_json([builds[b], "bench-search", "--input", bvh, "--model", model,
                              "--manifest", manifest, "--queries", str(queries),
                              "--dtw-queries", "0", "--no-variants", "--json"])
        planted = rep["planted"][0]
        cls = rep["class"]
        refined = cls["refined"][0] if cls["refined"] else None
        search[b].append({
            "planted_recall_at_1": planted["recall_at_1"],
            "planted_median_ms": planted["latency"]["median_ms"],
            "class_index_p5": cls["precision_at_5"],
            "class_index_median_ms": cls["latency"]["median_ms"],
            "class_refined_p5": refined["precision_at_5"] if refined else float("nan"),
            "class_refined_median_ms": refined["total_latency"]["median_ms"] if refined else float("nan"),
        })
        print(f"round {r + 1} search {b}: {secs:.1f} s", file=sys.stderr)


def med(xs):
    return statistics.median(xs)


print(f"rounds: {rounds}, planted queries: {queries}, load average at the end: "
      f"{os.getloadavg()[0]:.1f}")
print("\n| figure | before | after | after/before |")
print("| --- | --- | --- | --- |")
b_t, a_t = med(train_s["before"]), med(train_s["after"])
print(f"| train CMU BVH, s (median) | {b_t:.1f} | {a_t:.1f} | {a_t / b_t:.3f} |")
for key in search["before"][0]:
    bv = med([s[key] for s in search["before"]])
    av = med([s[key] for s in search["after"]])
    ratio = av / bv if bv else float("nan")
    print(f"| {key} | {bv:.3f} | {av:.3f} | {ratio:.3f} |")
print(f"\nmodel files byte-identical in {sum(identical_models)} of {rounds} rounds")
sys.stdout.flush()
print("\ncodec (scripts/bench-codec.py):")
sys.stdout.flush()
subprocess.run([sys.executable, "scripts/bench-codec.py", before, after, str(rounds)], check=True)
