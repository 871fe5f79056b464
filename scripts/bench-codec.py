#!/usr/bin/env python3
"""The codec of two builds of mocapdb, in one run (BENCHMARKS.md, "Restructuring (issue 15)").

Trains one model on the CMU C3D takes (with AFTER), then for ROUNDS rounds, alternating which
build goes first, runs `mocapdb compress --json` and `mocapdb decompress` on every take with
each build, and reports per build the median over rounds of the summed compress seconds (as
the command reports them: encode plus the verification decode) and of the summed decompress
wall time, the after/before ratios, and whether the two builds wrote byte-identical streams.

Usage: scripts/bench-codec.py BEFORE_BINARY [AFTER_BINARY, default target/release/mocapdb] [ROUNDS, default 5]
Needs ../shared/data/cmu/c3d.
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
before = sys.argv[1]
after = sys.argv[2] if len(sys.argv) > 2 else "target/release/mocapdb"
rounds = int(sys.argv[3]) if len(sys.argv) > 3 else 5
data = "../shared/data/cmu/c3d"
takes = sorted(os.path.join(data, f) for f in os.listdir(data) if f.endswith(".c3d"))
tmp = tempfile.mkdtemp()
model = os.path.join(tmp, "m.bin")
subprocess.run([after, "train", "--input", data, "--out", model], check=True,
               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

builds = {"before": before, "after": after}
enc = {b: [] for b in builds}
dec = {b: [] for b in builds}
bytes_total = {}
frames = 0
for r in range(rounds):
    order = ["before", "after"] if r % 2 == 0 else ["after", "before"]
    for b in order:
        e = d = 0.0
        total = 0
        frames = 0
        for t in takes:
            out = os.path.join(tmp, f"{b}-{os.path.basename(t)}.mcz")
            p = subprocess.run([builds[b], "compress", "--json", "--model", model, "--input", t,
                                "--out", out], check=True, capture_output=True, text=True)
            j = json.loads(p.stdout)
            e += j["seconds"]
            total += j["stats"]["bytes"]["total"]
            frames += j["stats"]["frames"]
            c3d = os.path.join(tmp, f"{b}-{os.path.basename(t)}")
            t0 = time.perf_counter()
            subprocess.run([builds[b], "decompress", "--model", model, "--input", out,
                            "--out", c3d], check=True, stdout=subprocess.DEVNULL)
            d += time.perf_counter() - t0
        enc[b].append(e)
        dec[b].append(d)
        bytes_total[b] = total

same = all(filecmp.cmp(os.path.join(tmp, f"before-{os.path.basename(t)}.mcz"),
                       os.path.join(tmp, f"after-{os.path.basename(t)}.mcz"), shallow=False)
           for t in takes)
load = os.getloadavg()
print(f"{len(takes)} takes, {frames} frames, {rounds} rounds; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
print("| build | compress s (median) | frames/s | decompress s (median) | stream bytes |")
print("| --- | --- | --- | --- | --- |")
for b in builds:
    me, md = statistics.median(enc[b]), statistics.median(dec[b])
    print(f"| {b} | {me:.2f} | {frames / me:,.0f} | {md:.2f} | {bytes_total[b]:,} |")
print(f"after/before: compress {statistics.median(enc['after']) / statistics.median(enc['before']):.3f}, "
      f"decompress {statistics.median(dec['after']) / statistics.median(dec['before']):.3f}; "
      f"streams byte-identical: {same}")
print("raw compress s per round:", {b: [round(v, 2) for v in enc[b]] for b in builds})
