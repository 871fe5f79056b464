#!/usr/bin/env bash
# Filler speed, issue 29 (BENCHMARKS.md, "Held at the unheld speed"): `mocapdb bench-fill
# --speed-frames 10000` (85_12 tiled to 10,000 frames, 5% of the samples blanked in gaps of
# 0.05-0.5 s; the filler beside the plain estimate, median of 5, both cores) of this tree's build
# and of BEFORE, alternating which goes first, ROUNDS rounds; a model of the bundled C3D sample.
# Usage: scripts/bench-fill-speed.sh BEFORE_BINARY [rounds]
set -euo pipefail
cd "$(dirname "$0")/.."
before=$1; rounds=${2:-3}
after=target/release/mocapdb
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
"$after" train --input data/sample/c3d --out "$dir/sample.model" > /dev/null
echo "load before: $(cut -d' ' -f1-3 /proc/loadavg)"
for round in $(seq "$rounds"); do
  order="before after"; [ $((round % 2)) = 0 ] && order="after before"
  for who in $order; do
    bin=$after; [ "$who" = before ] && bin=$before
    echo "$who: $("$bin" bench-fill -m "$dir/sample.model" -i ../shared/data/cmu/c3d/85_12.c3d \
      --speed-frames 10000 2>&1 | tail -1)"
  done
  echo "round $round done (load $(cut -d' ' -f1 /proc/loadavg))"
done
