#!/usr/bin/env bash
# Store size after 1..N retrains (BENCHMARKS.md, "Operations (issue 27)").
#
# A store of the 8 shared CMU C3D takes (../shared/data/cmu/c3d), indexed with a model trained on
# them, then `mocapdb retrain --store` N times (default 6; the service's job does the same work).
# After the index and after each retrain: the store folder's bytes (du -sb, the process gone, so
# sled has flushed). A retrain compacts the store after its switch (since issue 27);
# RETRAIN_FLAGS=--no-compact measures it without, as builds before it did.
#
# Usage: [RETRAIN_FLAGS=--no-compact] scripts/bench-store-growth.sh [BIN] [N]
#        (BIN default target/release/mocapdb)
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
BIN="${1:-$ROOT/target/release/mocapdb}"
N="${2:-6}"
DATA="$ROOT/../shared/data/cmu/c3d"
[ -d "$DATA" ] || DATA=/work/shared/data/cmu/c3d
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
"$BIN" train --input "$DATA" --out "$WORK/model.bin" >/dev/null
"$BIN" index --model "$WORK/model.bin" --db "$WORK/store" --input "$DATA" >/dev/null
size() { du -sb "$WORK/store" | cut -f1; }
mb() { awk -v b="$1" 'BEGIN { printf "%.1f", b / 1e6 }'; }
echo "indexed: $(mb "$(size)") MB"
for i in $(seq 1 "$N"); do
  # A different seed each time, so each retrain writes a new generation (same work as the job).
  # shellcheck disable=SC2086
  "$BIN" retrain --store "$WORK/store" --seed "$i" ${RETRAIN_FLAGS:-} >/dev/null
  echo "retrain $i: $(mb "$(size)") MB"
done
