#!/usr/bin/env bash
# The tree against another build of mocapdb (BENCHMARKS.md, "A tree that keeps ε"): training
# figures on the CMU C3D and BVH sets at the defaults, and compression of the C3D takes, for
# both builds in one run. Needs ../shared/data.
# Usage: scripts/bench-tree.sh BEFORE_BINARY [AFTER_BINARY, default target/release/mocapdb]
set -euo pipefail
cd "$(dirname "$0")/.."
BEFORE=$1
AFTER=${2:-target/release/mocapdb}
C=../shared/data/cmu/c3d
T=$(mktemp -d)
echo "| set | build | leaves | depth | train within ε | leaves above ε | frames above ε | leaf PCA RMS mm | model MB | train s |"
echo "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
for set in c3d bvh; do
  for b in before after; do
    bin=$BEFORE; [ $b = after ] && bin=$AFTER
    "$bin" train --input ../shared/data/cmu/$set --out $T/$b-$set.bin --json > $T/$b-$set.json 2>/dev/null
    python3 - "$T" "$b" "$set" <<'PY'
import json, os, sys
t, b, s = sys.argv[1:]
r = json.load(open(f"{t}/{b}-{s}.json"))
size = os.path.getsize(f"{t}/{b}-{s}.bin") / 1e6
print(f"| {s} | {b} | {r['leaves']} | {r['depth']} | {r['train_within_tolerance']:.4f} | {r['leaves_above_tolerance']} | "
      f"{r['frames_above_tolerance']} | {r['train_rms_mm']:.2f} | {size:.1f} | {r['seconds']:.2f} |")
PY
  done
done
echo
echo "| compression (ε = 10 mm) | build | ratio | baseline | max frame mm | escapes | encode frames/s |"
echo "| --- | --- | --- | --- | --- | --- | --- |"
for b in before after; do
  bin=$BEFORE; [ $b = after ] && bin=$AFTER
  "$bin" train --input $C/01_01.c3d $C/02_01.c3d $C/02_05.c3d $C/05_13.c3d $C/85_02.c3d --out $T/$b-ho.bin >/dev/null 2>&1
  for what in training unseen; do
    if [ $what = training ]; then args=(--model $T/$b-c3d.bin --input $C); else args=(--model $T/$b-ho.bin --input $C/85_12.c3d $C/07_01.c3d $C/07_12.c3d); fi
    "$bin" eval "${args[@]}" --json 2>/dev/null | python3 -c "
import json, sys
c = json.load(sys.stdin)['compression']
print(f\"| {sys.argv[1]} | {sys.argv[2]} | {c['ratio']:.1f} | {c['baseline_quantized_delta_zstd_ratio']:.1f} | {c['max_frame_rms_mm']:.2f} | {c['escapes']} | {c['encode_frames_per_second']:.0f} |\")" "$what" "$b"
  done
done
rm -rf "$T"
