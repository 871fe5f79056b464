#!/usr/bin/env bash
# Estimation speed, issue 29 (BENCHMARKS.md, "Fast at the defaults"): `mocapdb bench-estimate`
# of this tree's build and of BEFORE (another build), alternating which goes first, ROUNDS
# rounds, on two sets: the CMU C3D takes 85_12 07_01 07_12 with a model of the other five
# (held out: the model never saw these takes; 07 is a performer it never saw) and the CMU BVH
# set with a model of itself. Each bench-estimate run alternates the four variants (as served,
# held each frame alone, over time not held, each frame alone not held) in one process and
# reports wall and CPU medians; this script prints the medians over the rounds.
# Usage: scripts/bench-estimate-speed.sh BEFORE_BINARY [rounds] [repeat]
set -euo pipefail
cd "$(dirname "$0")/.."
before=$1; rounds=${2:-3}; repeat=${3:-31}
after=target/release/mocapdb
data=../shared/data/cmu
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
c3d=$data/c3d
"$after" train --input $c3d/01_01.c3d $c3d/02_01.c3d $c3d/02_05.c3d $c3d/05_13.c3d $c3d/85_02.c3d \
  --out "$dir/c3d.model" > /dev/null
"$after" train --input $data/bvh --out "$dir/bvh.model" > /dev/null
echo "load before: $(cut -d' ' -f1-3 /proc/loadavg) ($(nproc) cores)"
for round in $(seq "$rounds"); do
  order="before after"; [ $((round % 2)) = 0 ] && order="after before"
  for who in $order; do
    bin=$after; [ "$who" = before ] && bin=$before
    "$bin" bench-estimate --model "$dir/c3d.model" --input $c3d/85_12.c3d $c3d/07_01.c3d \
      $c3d/07_12.c3d --repeat "$repeat" > "$dir/$who-c3d-$round.json"
    "$bin" bench-estimate --model "$dir/bvh.model" --input $data/bvh --repeat "$repeat" \
      > "$dir/$who-bvh-$round.json"
  done
  echo "round $round done (load $(cut -d' ' -f1 /proc/loadavg))"
done
python3 - "$dir" "$rounds" <<'PY'
import json, statistics, sys
d, rounds = sys.argv[1], int(sys.argv[2])
variants = ["served", "held_each_frame_alone", "over_time_not_held", "bone_lengths_off"]
for data in ("c3d", "bvh"):
    print(f"\n{data}:")
    print("| build | variant | 1 thread frames/s | 2 threads frames/s | frames per CPU-second (2 threads) | / not held, 2 threads | / not held, CPU |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for who in ("before", "after"):
        runs = [json.load(open(f"{d}/{who}-{data}-{r}.json")) for r in range(1, rounds + 1)]
        med = lambda k: statistics.median(r[k] for r in runs) if k in runs[0] else float("nan")
        # Both builds name the served variant's throughput without a prefix; the build before
        # has no "over time, not held" and no CPU figures (nan).
        key = lambda v, k: k if v == "served" else f"{v}_{k}"
        off = med("bone_lengths_off_all_threads_frames_per_second")
        for v in variants:
            one = med(key(v, "one_thread_frames_per_second"))
            two = med(key(v, "all_threads_frames_per_second"))
            cpu = med(f"{v}_frames_per_cpu_second_all_threads")
            rcpu = med(f"{v}_over_off_cpu_all_threads")
            print(f"| {who} | {v} | {one:,.0f} | {two:,.0f} | {cpu:,.0f} | {two / off:.2f} | {rcpu:.2f} |")
PY
