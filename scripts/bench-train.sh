#!/usr/bin/env bash
# Training throughput and peak memory, as recorded in BENCHMARKS.md.
# Usage: scripts/bench-train.sh [runs-per-case]   (needs ../shared/data for the real sets)
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-3}
cargo build --release --quiet
bin=target/release/mocapdb
shared=../shared/data/cmu
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT

case_run() { # name, then train arguments
  local name=$1; shift
  for i in $(seq "$runs"); do
    "$bin" train --json --out "$out/m.bin" "$@" > "$out/$name.$i.json"
  done
  python3 - "$name" "$out" "$runs" <<'PY'
import json, statistics, sys
name, out, runs = sys.argv[1], sys.argv[2], int(sys.argv[3])
rs = [json.load(open(f"{out}/{name}.{i}.json")) for i in range(1, runs + 1)]
med = lambda k: statistics.median(r[k] for r in rs)
r = rs[0]
print(f"| {name} | {r['frames']} | {r['takes']} | {len(r['markers'])} | {len(r['principal_markers'])} | "
      f"{r['leaves']} | {r['depth']} | {med('seconds'):.2f} | {med('frames_per_second'):,.0f} | "
      f"{max(x['peak_rss_mb'] for x in rs):.0f} | {r['threads']} |")
PY
}

echo "| set | frames | takes | markers | principal | leaves | depth | median s | frames/s | peak RSS MiB | threads |"
echo "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
case_run sample-c3d --input data/sample/c3d
if [ -d "$shared" ]; then
  case_run cmu-c3d --input "$shared/c3d"
  case_run cmu-bvh --input "$shared/bvh"
  case_run cmu-asfamc --input "$shared/asfamc"
  case_run c3d-augmented-1M --input "$shared/c3d" --augment-to 1000000
  case_run bvh-augmented-1M --input "$shared/bvh" --augment-to 1000000
  case_run bvh-augmented-1M-no-cv --input "$shared/bvh" --augment-to 1000000 --shrinkage 3000
fi
