#!/usr/bin/env python3
"""The codec on takes and performers its model never saw, at 120, 60 and 30 fps, beside the
quantised-delta-zstd baseline of the same run (BENCHMARKS.md, "Compression with time in it
(issue 29)").

Models (trained with `mocapdb train` defaults by the first build given):
- c3d: the CMU C3D takes of performers other than 07 (01_01 02_01 02_05 05_13 85_02 85_12);
  encoded: 07_01 and 07_12 (performer `liu`, held out by performer), 120 fps;
- bvh: CMU BVH subjects 02 05 07 08 26 27 29 32; encoded: subjects 35 and 49 (held out by
  performer), 120 fps;
- bandai: Bandai set2-normal (dataset 2, style normal); encoded: dataset 1's takes in the 14
  other styles (held out by style and dataset), 30 fps. Bandai Namco Research Motion Dataset,
  CC BY-NC 4.0 (Kobayashi et al., arXiv:2306.08861).
Each take goes through `mocapdb compress --json` (with `--fps R` for a resampled row: linear
interpolation, the baseline then codes the same resampled take); sums over the takes: stream
bytes, the baseline's bytes at ε, the largest frame error, encode and verification-decode
seconds as the stats report them (wall), the CPU seconds of encoding with its check (every
thread's, as `compress --json` reports them: `cpu_seconds`) and of one more decode alone
(`decode_seconds`, `decode_cpu_seconds`); "warm": the CPU seconds of encoding the take a
second time in the same process (`warm_cpu_seconds`), as a service encodes its next take with
a model whose leaf ranking and fingerprint are built.

Usage: scripts/bench-codec-time.py [--bin B] [--before B2] [--groups c3d,bvh,bandai]
       [--rates native,60,30] [--extra "--flag value"] [--models DIR] [--every K [--others]]
       [--repeat N]
With --before, every (group, rate) row runs with both builds, alternating which goes first per
take, and the line after a row pair counts the takes whose two streams are byte-identical; a
build that lacks `--fps` gets the native rows only. With --repeat N every take is compressed N
times by each build (the order alternating each time), and each rate column is the median over
the N passes of the pass's sum (a short take's single encode moves by 10-20% at this machine's
load; the stream columns are the same every pass, and a take counts as identical only when
its streams are in every pass).
"""
import argparse
import glob
import json
import os
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(ROOT, "..", "shared", "data")


def groups():
    c3d = os.path.join(DATA, "cmu", "c3d")
    bvh = os.path.join(DATA, "cmu", "bvh")
    band = os.path.join(DATA, "bandai")
    styles = [s.split("_", 1)[-1] for s in
              open(os.path.join(band, "set1", "style_label.txt")).read().split()]
    styles = [s for s in styles if s != "normal"]
    held = sorted(f for s in styles for f in glob.glob(os.path.join(band, "set1", f"*_{s}_*.bvh")))
    return {
        "c3d": ([os.path.join(c3d, f"{t}.c3d") for t in
                 ["01_01", "02_01", "02_05", "05_13", "85_02", "85_12"]],
                [os.path.join(c3d, "07_01.c3d"), os.path.join(c3d, "07_12.c3d")], 120),
        "bvh": ([os.path.join(bvh, s) for s in ["02", "05", "07", "08", "26", "27", "29", "32"]],
                sorted(glob.glob(os.path.join(bvh, "35", "*.bvh"))
                       + glob.glob(os.path.join(bvh, "49", "*.bvh"))), 120),
        "bandai": ([os.path.join(band, "set2-normal")], held, 30),
    }


def compress(binary, model, take, fps, extra, out):
    cmd = [binary, "compress", "--json", "--model", model, "--input", take, "--out", out] + extra
    if fps is not None:
        cmd += ["--fps", str(fps)]
    p = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return json.loads(p.stdout)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "mocapdb"))
    ap.add_argument("--before")
    ap.add_argument("--groups", default="c3d,bvh,bandai")
    ap.add_argument("--rates", default="native,60,30")
    ap.add_argument("--extra", default="")
    ap.add_argument("--models")
    ap.add_argument("--every", type=int, default=1, help="every K-th take only (a quick look)")
    ap.add_argument("--others", action="store_true",
                    help="with --every K: the takes that subset leaves out (tune on one, report both)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="compress every take N times per build; rates are medians over the passes")
    a = ap.parse_args()
    tmp = tempfile.mkdtemp()
    models = a.models or tmp
    builds = [("after", a.bin)] + ([("before", a.before)] if a.before else [])
    extra = a.extra.split()
    print("| set | fps | build | takes | frames | stream bytes | baseline bytes | x baseline "
          "| max frame mm | encode frames/s | with check frames/s | per CPU-s | warm, per CPU-s "
          "| decode frames/s | per CPU-s |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name in a.groups.split(","):
        train, takes, native = groups()[name]
        takes = [t for i, t in enumerate(takes) if (i % a.every == 0) != a.others]
        model = os.path.join(models, f"{name}.model")
        if not os.path.exists(model):
            subprocess.run([a.bin, "train", "--input", *train, "--out", model], check=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for rate in a.rates.split(","):
            fps = None if rate == "native" else float(rate)
            if fps is not None and fps >= native:
                continue
            n = max(a.repeat, 1)
            timed = ("enc", "all", "dec", "cpu", "dcpu", "dwall", "warm")
            sums = {b: dict(frames=0, bytes=0, base=0, max=0.0, **{k: [0.0] * n for k in timed})
                    for b, _ in builds}
            skip = set()
            same = 0
            for i, t in enumerate(takes):
                alike = True
                for r in range(n):
                    order = builds if (i + r) % 2 == 0 else builds[::-1]
                    for b, binary in order:
                        if b in skip:
                            continue
                        try:
                            j = compress(binary, model, t, fps, extra,
                                         os.path.join(tmp, f"{b}.mcz"))
                        except subprocess.CalledProcessError as e:
                            if fps is not None and "--fps" in e.stderr:
                                skip.add(b)
                                continue
                            sys.exit(f"{binary} on {t}: {e.stderr}")
                        s, base, acc = j["stats"], j["baseline_at_tolerance"], sums[b]
                        if r == 0:
                            acc["frames"] += s["frames"]
                            acc["bytes"] += s["bytes"]["total"]
                            acc["base"] += base["bytes"]
                        acc["max"] = max(acc["max"], s["max_frame_rms_mm"])
                        acc["enc"][r] += s["encode_seconds"]
                        acc["all"][r] += j["seconds"]
                        acc["dec"][r] += s["decode_seconds"]
                        acc["cpu"][r] += j.get("cpu_seconds", float("nan"))
                        acc["warm"][r] += j.get("warm_cpu_seconds", float("nan"))
                        acc["dcpu"][r] += j.get("decode_cpu_seconds", float("nan"))
                        acc["dwall"][r] += j.get("decode_seconds", float("nan"))
                    if len(builds) == 2 and not skip:
                        outs = [open(os.path.join(tmp, f"{b}.mcz"), "rb").read() for b, _ in builds]
                        alike = alike and outs[0] == outs[1]
                same += alike
            for b, _ in builds:
                if b in skip:
                    continue
                s = sums[b]
                f = s["frames"]

                def rate(k):
                    return statistics.median(f / max(v, 1e-9) for v in s[k])
                print(f"| {name} | {fps or native:g} | {b} | {len(takes)} | {f:,} | {s['bytes']:,} "
                      f"| {s['base']:,} | {s['base'] / max(s['bytes'], 1):.3f} | {s['max']:.2f} "
                      f"| {rate('enc'):,.0f} | {rate('all'):,.0f} "
                      f"| {rate('cpu'):,.0f} | {rate('warm'):,.0f} "
                      f"| {rate('dwall'):,.0f} "
                      f"| {rate('dcpu'):,.0f} |", flush=True)
            if len(builds) == 2 and not skip:
                print(f"identical streams ({name}, {fps or native:g} fps): {same} of {len(takes)} takes",
                      flush=True)
    load = os.getloadavg()
    print(f"load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")


if __name__ == "__main__":
    main()
