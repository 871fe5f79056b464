#!/usr/bin/env python3
"""Cross-source estimation and compression: canonical models trained on one source, evaluated
on takes of performers, formats and studios they never saw (BENCHMARKS.md, "Any studio's files").

    cargo build --release && python3 scripts/bench-studio.py [--data ../shared/data]

Models (each trained with `mocapdb train` defaults; the canonical humanoid):
- cmu-bvh: CMU BVH subjects 02 05 07 08 26 27 29 32 (subjects 35 and 49 held out);
- bandai-1: Bandai Namco dataset 1 (set1, 17 contents x 15 styles).
Evaluations (`mocapdb eval`): held-out CMU BVH subjects (same source, unseen performers), CMU
ASF/AMC of those subjects and of subjects the BVH set does not have (another format), Bandai
dataset 2 (another studio's rig and performers), and back.

Bandai data: Bandai Namco Research Motion Dataset, CC BY-NC 4.0 (Kobayashi et al.,
arXiv:2306.08861).
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile


def run(cmd):
    out = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="../shared/data")
    ap.add_argument("--bin", default="target/release/mocapdb")
    a = ap.parse_args()
    d = a.data
    cmu = lambda *subs: [f"{d}/cmu/bvh/{s}" for s in subs]
    amc = lambda *subs: [f"{d}/cmu/asfamc/{s}" for s in subs]
    # CMU's skeletons have no clavicle joint: the Bandai model that is evaluated on CMU takes
    # models the 19 joints both have (a 21-joint model refuses them, naming the clavicles).
    joints19 = ("pelvis,spine,chest,neck,head,left_shoulder,left_elbow,left_wrist,right_shoulder,"
                "right_elbow,right_wrist,left_hip,left_knee,left_ankle,left_toe,right_hip,right_knee,"
                "right_ankle,right_toe")
    train_sets = {
        "cmu-bvh": (cmu("02", "05", "07", "08", "26", "27", "29", "32"), []),
        "bandai-1": ([f"{d}/bandai/set1"], []),
        "bandai-1 (19 joints)": ([f"{d}/bandai/set1"], ["--markers", joints19]),
    }
    evals = {
        "cmu-bvh": [
            ("CMU BVH, subjects 35 49 (unseen performers)", cmu("35", "49")),
            ("CMU AMC, subjects 35 49 (same people, other format)", amc("35", "49")),
            ("CMU AMC, subjects 17 18 55 (unseen, other format)", amc("17", "18", "55")),
            ("Bandai dataset 2 (other studio)", [f"{d}/bandai/set2-normal"]),
        ],
        "bandai-1": [
            ("Bandai dataset 2 (other dataset, same studio)", [f"{d}/bandai/set2-normal"]),
        ],
        "bandai-1 (19 joints)": [
            ("Bandai dataset 2 (other dataset, same studio)", [f"{d}/bandai/set2-normal"]),
            ("CMU BVH, subjects 35 49 (other studio)", cmu("35", "49")),
        ],
    }
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, (inputs, extra)) in enumerate(train_sets.items()):
            path = os.path.join(tmp, f"model-{k}.bin")
            t = run([a.bin, "train", "--input", *inputs, "--out", path, "--json", *extra])
            print(f"model {name}: {t['takes']} takes, {t['frames']} frames, {t['leaves']} leaves, "
                  f"{len(t['markers'])} joints, principal {' '.join(t['principal_markers'])}",
                  file=sys.stderr)
            for label, ev in evals[name]:
                r = run([a.bin, "eval", "--model", path, "--input", *ev, "--json"])
                e, c = r["estimate"], r["compression"]
                rows.append((name, label, r["takes"], e["frames"], e["rms_mm"],
                             e["baseline_global_linear_rms_mm"], e["baseline_nearest_neighbor_rms_mm"],
                             c["ratio"], c["baseline_quantized_delta_zstd_ratio"]))
    print("| model | evaluated on | takes | frames | mocapdb mm | global linear mm | ratio | "
          "nearest pose mm | compression ratio | quantised-delta-zstd |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for (m, label, takes, frames, ours, glob, nn, ratio, base) in rows:
        print(f"| {m} | {label} | {takes} | {frames} | {ours:.1f} | {glob:.1f} | {ours / glob:.2f}x | "
              f"{nn:.1f} | {ratio:.1f}:1 | {base:.1f}:1 |")


if __name__ == "__main__":
    main()
