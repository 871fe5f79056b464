#!/usr/bin/env bash
# Principal-marker choice: count, variance explained, and stability over seeds (BENCHMARKS.md).
# Usage: scripts/bench-pfa.sh [input folder]   (default ../shared/data/cmu/c3d)
set -euo pipefail
cd "$(dirname "$0")/.."
input=${1:-../shared/data/cmu/c3d}
cargo build --release --quiet
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
echo "| variance | q | markers | principal markers (seed 1) | linear RMS mm | distinct sets over seeds 1-10 |"
echo "| --- | --- | --- | --- | --- | --- |"
for v in 0.95 0.97 0.98 0.99; do
  for seed in $(seq 10); do
    target/release/mocapdb train --json --input "$input" --out "$out/m" --pfa-variance "$v" \
      --seed "$seed" --shrinkage global > "$out/$v.$seed.json"
  done
  python3 - "$out" "$v" <<'PY'
import json, sys
out, v = sys.argv[1], sys.argv[2]
rs = [json.load(open(f"{out}/{v}.{s}.json")) for s in range(1, 11)]
r = rs[0]
sets = {" ".join(x["principal_markers"]) for x in rs}
print(f"| {v} | {r['principal']['pca_q']} | {len(r['principal_markers'])} | {' '.join(r['principal_markers'])} | "
      f"{r['principal']['linear_rms_mm']:.1f} | {len(sets)} |")
PY
done
