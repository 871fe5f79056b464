#!/usr/bin/env python3
"""Leave one performer out over the CMU sets of ../shared/data (BENCHMARKS.md, "People the
model never saw"). Each row trains one model per performer on the others' takes
(`mocapdb eval --holdout-by performer`) and scores that performer's takes, plain and with a
120-frame calibration, against the global linear map on the same frames. The model is scored as
served (over time and held to bone lengths) and each frame alone (the estimate before issue 25);
the global map as it is (each frame alone, the issue's baseline) and over time as the model is.

Usage: scripts/bench-performers.py [--sets bvh-walks,amc,c3d] [--budget] [extra train flags...]
e.g.   scripts/bench-performers.py --min-leaf-frames 40
--budget: the marker budget report instead: for each PFA variance fraction (more variance, more
principal markers), the leave-one-performer-out error of the model and the global map.
The BVH walks and runs are the takes whose MANIFEST description says walk, run or jog.
"""
import json, math, os, re, subprocess, sys, time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(ROOT, "..", "shared", "data")
BIN = os.environ.get("BIN", os.path.join(ROOT, "target", "release", "mocapdb"))

def walks_and_runs():
    rows = open(os.path.join(DATA, "MANIFEST.md"), encoding="utf-8").read().splitlines()
    out = []
    for r in rows:
        m = re.match(r"\| `cmu/bvh/(\d+/\d+_\d+\.bvh)` \| [^|]* \| \d+_\d+ \(([^)]*)\)", r)
        if m and re.search(r"\b(walk|run|jog)", m.group(2)):
            out.append(os.path.join(DATA, "cmu", "bvh", m.group(1)))
    return sorted(out)

SETS = {
    "bvh-walks": ("CMU BVH walks and runs", walks_and_runs),
    "amc": ("CMU ASF/AMC", lambda: [os.path.join(DATA, "cmu", "asfamc")]),
    "c3d": ("CMU C3D, 41 markers", lambda: [os.path.join(DATA, "cmu", "c3d")]),
}

def main():
    args = sys.argv[1:]
    sets = list(SETS)
    if args[:1] == ["--sets"]:
        sets, args = args[1].split(","), args[2:]
    if args[:1] == ["--budget"]:
        return budget(sets, args[1:])
    print(f"train flags: {' '.join(args) or '(defaults)'}")
    print("Plain: the model as served (over time, held to each take's own bone lengths), held each frame alone, each frame alone not held; "
          "the global map as it is (each frame alone, not held), held each frame alone, and over time and held as the model is served.")
    print("| set | performers | frames | model mm | model, each frame alone | model, lengths off | global mm | global, take lengths | global over time | model/global | each frame alone / global | model / global over time | performers worse than global | s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    cal_rows = []
    for key in sets:
        title, inputs = SETS[key]
        files = inputs()
        t = time.time()
        out = subprocess.run([BIN, "eval", "--holdout-by", "performer", "--calibrate-frames", "120",
                              "--json", "--input", *files, *args],
                             check=True, capture_output=True, text=True).stdout
        r = json.loads(out)
        ps = r["performers"]
        frames = sum(p["estimate"]["frames"] for p in ps)
        def over(k):
            return math.sqrt(sum(p["estimate"][k] ** 2 * p["estimate"]["frames"] for p in ps) / frames)
        worse = [p["performer"] for p in ps
                 if p["estimate"]["rms_mm"] > p["estimate"]["baseline_global_linear_rms_mm"]]
        model, alone, off = over("rms_mm"), over("rms_each_frame_alone_mm"), over("rms_without_bone_lengths_mm")
        glob, gheld = over("baseline_global_linear_rms_mm"), over("baseline_global_linear_bone_lengths_rms_mm")
        gtime = over("baseline_global_linear_over_time_rms_mm")
        print(f"| {title} ({len(files) if key == 'bvh-walks' else 'all'} takes) | {len(ps)} | {frames} | "
              f"{model:.2f} | {alone:.2f} | {off:.2f} | {glob:.2f} | {gheld:.2f} | {gtime:.2f} | {model / glob:.3f}x | "
              f"{alone / glob:.3f}x | {model / gtime:.3f}x | {len(worse)} ({' '.join(worse)}) | {time.time() - t:.0f} |", flush=True)
        for p in ps:
            e = p["estimate"]
            g = e["baseline_global_linear_rms_mm"]
            print(f"|   {p['performer']} | | {e['frames']} | {e['rms_mm']:.2f} | {e['rms_each_frame_alone_mm']:.2f} | "
                  f"{e['rms_without_bone_lengths_mm']:.2f} | {g:.2f} | {e['baseline_global_linear_bone_lengths_rms_mm']:.2f} | "
                  f"{e['baseline_global_linear_over_time_rms_mm']:.2f} | {e['rms_mm'] / g:.3f}x | "
                  f"{e['rms_each_frame_alone_mm'] / g:.3f}x | "
                  f"{e['rms_mm'] / e['baseline_global_linear_over_time_rms_mm']:.3f}x | | |")
        cal_rows.append((title, r["overall_calibrated"], ps))
    print()
    print("Calibrated (120 frames), over the frames after each segment: affine correction and the segment's bone lengths, "
          "the model as served (over time) and each frame alone; the global map calibrated the same way, each frame alone (as it is) "
          "and over time; the affine correction alone (the previous calibration, each frame alone, not held).")
    print("| set | model calibrated mm | each frame alone | / plain global | global calibrated mm | / global calibrated | each frame alone / global calibrated | global calibrated over time | / global over time | model, affine alone | global, affine alone | offset + lengths | plain global mm |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for title, c, ps in cal_rows:
        rows = [("**" + title + "**", c)] + [("  " + p["performer"], p["calibrated"]) for p in ps]
        for name, c in rows:
            print(f"| {name} | {c['model_calibrated_mm']:.2f} | {c['model_calibrated_each_frame_alone_mm']:.2f} | "
                  f"{c['model_calibrated_mm'] / c['global_mm']:.3f}x | "
                  f"{c['global_calibrated_mm']:.2f} | {c['model_calibrated_mm'] / c['global_calibrated_mm']:.3f}x | "
                  f"{c['model_calibrated_each_frame_alone_mm'] / c['global_calibrated_mm']:.3f}x | "
                  f"{c['global_calibrated_over_time_mm']:.2f} | {c['model_calibrated_mm'] / c['global_calibrated_over_time_mm']:.3f}x | "
                  f"{c['model_calibrated_without_bone_lengths_mm']:.2f} | {c['global_calibrated_without_bone_lengths_mm']:.2f} | "
                  f"{c['model_offset_mm']:.2f} | {c['global_mm']:.2f} |")

def lopo(files, args):
    out = subprocess.run([BIN, "eval", "--holdout-by", "performer", "--json", "--input", *files, *args],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out)

def budget(sets, args):
    print(f"train flags: {' '.join(args) or '(defaults)'}")
    print("| set | PFA variance | principal markers (per fold) | model mm | global mm | model/global | performers worse than global |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for key in sets:
        title, inputs = SETS[key]
        for var in ["0.9", "0.95", "0.98", "0.99", "0.995"]:
            r = lopo(inputs(), ["--pfa-variance", var, *args])
            ks = sorted({len(p["principal_markers"]) for p in r["performers"]})
            worse = sum(p["estimate"]["rms_mm"] > p["estimate"]["baseline_global_linear_rms_mm"] for p in r["performers"])
            print(f"| {title} | {var} | {'-'.join(map(str, (ks[0], ks[-1]))) if len(ks) > 1 else ks[0]} | "
                  f"{r['overall_model_mm']:.2f} | {r['overall_global_mm']:.2f} | "
                  f"{r['overall_model_mm'] / r['overall_global_mm']:.2f}x | {worse} of {len(r['performers'])} |", flush=True)

if __name__ == "__main__":
    main()
