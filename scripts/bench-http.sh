#!/usr/bin/env bash
# HTTP load benchmark (BENCHMARKS.md): wrk against search and estimate on loopback, bounded in
# time. Starts its own server on a fresh store (bootstrapped from the bundled sample).
# Usage: scripts/bench-http.sh [seconds per run] [connections] [frames per estimate request]
#        scripts/bench-http.sh estimate [seconds per run] [connections] [rounds]
# The second form compares the estimate's encodings (issue 14): JSON with 100 frames a request
# (the baseline), JSON with 1,000, binary f32 in and out with the same 1,000 (the principal and
# root markers of the longest stored take); the three round robin for [rounds] rounds (default
# 3), with the binary 1,000 again as `?bone_lengths=off` (each frame alone, issue 11); the
# medians of requests/s, frames/s, p50 and p99 are printed, and the server's CPU seconds per
# run (utime + stime), so frames per server CPU-second, which other work on the machine
# changes less than requests/s. MOCAPDB_BIN=path serves another build (no cargo build);
# ENDPOINTS="f32-1000 ..." runs only those of the estimate's four (e.g. under `perf record`).
set -euo pipefail
cd "$(dirname "$0")/.."
mode=load
if [ "${1:-}" = estimate ]; then mode=estimate; shift; fi
secs=${1:-15}; conns=${2:-32}; frames=${3:-100}
rounds=${3:-3}
command -v wrk >/dev/null || { echo "needs wrk (apt-get install wrk)"; exit 1; }
bin=${MOCAPDB_BIN:-target/release/mocapdb}
[ -n "${MOCAPDB_BIN:-}" ] || cargo build --release --quiet
dir=$(mktemp -d)
port=18181
"$bin" serve --bind 127.0.0.1:$port --store "$dir/store" --model "$dir/model.bin" \
  > "$dir/out" 2> "$dir/err" &
pid=$!
trap 'kill $pid 2>/dev/null; rm -rf "$dir"' EXIT
for _ in $(seq 100); do grep -q listening "$dir/out" 2>/dev/null && break; sleep 0.2; done
base=http://127.0.0.1:$port
rss() { awk '/VmRSS/ {print $2/1024 " MiB"}' /proc/$pid/status; }
echo "server RSS after start: $(rss)"
if [ "$mode" = estimate ]; then
  python3 - "$base" "$dir" <<'PY'
import json, struct, sys, urllib.request
base, d = sys.argv[1], sys.argv[2]
get = lambda p: json.load(urllib.request.urlopen(base + p))
model = get("/v1/model")
takes = get("/v1/takes")["takes"]
given = model["principal_markers"] + [m for m in model["root_markers"] if m not in model["principal_markers"]]
def rows(take, n):
    fr = get(f"/v1/takes/{take['id']}/frames?from=0&to={n}")
    idx = [fr["labels"].index(l) for l in given]
    return fr["fps"], [[row[3 * i + a] for i in idx for a in range(3)] for row in fr["frames"]]
walk = next(t for t in takes if t["name"] == "02_01")
long = max(takes, key=lambda t: t["frames"])
assert long["frames"] >= 1000, long
def lua(name, ctype, body, accept=None):
    with open(f"{d}/{name}.body", "wb") as f:
        f.write(body)
    with open(f"{d}/{name}.lua", "w") as f:
        f.write(f'wrk.method = "POST"\nwrk.headers["Content-Type"] = "{ctype}"\n')
        if accept:
            f.write(f'wrk.headers["Accept"] = "{accept}"\n')
        f.write(f'local f = io.open("{d}/{name}.body", "rb")\nwrk.body = f:read("*all")\nf:close()\n')
def binary(fps, rs):
    # openapi.yaml, /v1/estimate: MCPF, version 1, kind 1, N, L, fps, data_offset, flags, labels.
    text = b"".join(bytes([len(l)]) + l.encode() for l in given)
    off = (32 + len(text) + 3) // 4 * 4
    head = b"MCPF" + struct.pack("<HHIIdII", 1, 1, len(rs), len(given), fps, off, 0) + text
    head += bytes(off - len(head))
    return head + struct.pack(f"<{len(rs) * len(given) * 3}f", *[float("nan") if v is None else v for r in rs for v in r])
fps, r100 = rows(walk, 100)
lua("json-100", "application/json", json.dumps({"labels": given, "fps": fps, "frames": r100}).encode())
fps, r1000 = rows(long, 1000)
lua("json-1000", "application/json", json.dumps({"labels": given, "fps": fps, "frames": r1000}).encode())
lua("f32-1000", "application/octet-stream", binary(fps, r1000), "application/octet-stream")
# The same frames estimated each alone (not held to the request's bone lengths, issue 11).
lua("f32-1000-off", "application/octet-stream", binary(fps, r1000), "application/octet-stream")
for name in ("json-100", "json-1000", "f32-1000"):
    body = open(f"{d}/{name}.body", "rb").read()
    ctype = "application/octet-stream" if name.startswith("f32") else "application/json"
    req = urllib.request.Request(f"{base}/v1/estimate", body, {"Content-Type": ctype})
    with urllib.request.urlopen(req) as r:
        print(f"{name}: request {len(body)} bytes, answer {len(r.read())} bytes, {r.status}")
PY
  echo "load before: $(cut -d' ' -f1-3 /proc/loadavg) ($(nproc) cores)"
  out="$dir/runs"
  for round in $(seq "$rounds"); do
    for ep in ${ENDPOINTS:-json-100 json-1000 f32-1000 f32-1000-off}; do
      url="$base/v1/estimate"; [ "$ep" = f32-1000-off ] && url="$url?bone_lengths=off"
      cpu0=$(awk '{print $14 + $15}' /proc/$pid/stat)
      wrk -t2 -c"$conns" -d"${secs}s" --latency -s "$dir/$ep.lua" "$url" > "$dir/wrk"
      cpu=$(( $(awk '{print $14 + $15}' /proc/$pid/stat) - cpu0 ))
      grep -q "Non-2xx" "$dir/wrk" && { echo "$ep: non-2xx answers"; cat "$dir/wrk"; exit 1; }
      rps=$(awk '/Requests\/sec/ {print $2}' "$dir/wrk")
      p50=$(awk '$1 == "50%" {print $2}' "$dir/wrk"); p99=$(awk '$1 == "99%" {print $2}' "$dir/wrk")
      reqs=$(awk '/requests in/ {print $1}' "$dir/wrk")
      echo "$ep $rps $p50 $p99 $reqs $cpu" >> "$out"
      echo "round $round $ep: $rps requests/s, p50 $p50, p99 $p99, server CPU $cpu ticks (load $(cut -d' ' -f1 /proc/loadavg))"
    done
  done
  echo "server RSS: $(rss)"
  python3 - "$out" "$conns" "$secs" "$rounds" <<'PY'
import statistics, sys
def ms(v):
    for unit, f in (("us", 1e-3), ("ms", 1.0), ("s", 1e3)):
        if v.endswith(unit) and not (unit == "s" and v.endswith(("ms", "us"))):
            return float(v[: -len(unit)]) * f
    raise ValueError(v)
import os
tick = os.sysconf("SC_CLK_TCK")
runs = {}
for line in open(sys.argv[1]):
    ep, rps, p50, p99, reqs, cpu = line.split()
    n = int(ep.split("-")[1])
    runs.setdefault(ep, []).append((float(rps), ms(p50), ms(p99), int(reqs) * n / max(int(cpu) / tick, 1e-9)))
base = statistics.median(r[0] for r in runs["json-100"]) * 100 if "json-100" in runs else float("nan")
print(f"medians of {sys.argv[4]} runs, {sys.argv[2]} connections, {sys.argv[3]} s each:")
print("| request | requests/s | frames/s | x JSON-100 frames/s | p50 ms | p99 ms | frames per server CPU-s |")
print("|---|---:|---:|---:|---:|---:|---:|")
for ep, rs in runs.items():
    n = int(ep.split("-")[1])
    rps = statistics.median(r[0] for r in rs)
    print(f"| {ep} | {rps:,.0f} | {rps * n:,.0f} | {rps * n / base:.2f} | "
          f"{statistics.median(r[1] for r in rs):.1f} | {statistics.median(r[2] for r in rs):.1f} | "
          f"{statistics.median(r[3] for r in rs):,.0f} |")
PY
  exit 0
fi
python3 - "$base" "$frames" "$dir" <<'PY'
import json, sys, urllib.request
base, n, d = sys.argv[1], int(sys.argv[2]), sys.argv[3]
get = lambda p: json.load(urllib.request.urlopen(base + p))
model = get("/v1/model")
takes = get("/v1/takes")["takes"]
walk = next(t for t in takes if t["name"] == "02_01")
fr = get(f"/v1/takes/{walk['id']}/frames?from=0&to={n}")
given = model["principal_markers"] + [m for m in model["root_markers"] if m not in model["principal_markers"]]
idx = [fr["labels"].index(l) for l in given]
rows = [[row[3 * i + a] for i in idx for a in range(3)] for row in fr["frames"]]
est = json.dumps({"labels": given, "fps": fr["fps"], "frames": rows})
search = json.dumps({"take": walk["id"], "from": 40, "to": 200, "k": 5})
index_only = json.dumps({"take": walk["id"], "from": 40, "to": 200, "k": 5, "refine": False})
for name, body in (("estimate", est), ("search", search), ("search-index-only", index_only)):
    with open(f"{d}/{name}.lua", "w") as f:
        f.write('wrk.method = "POST"\nwrk.headers["Content-Type"] = "application/json"\n')
        f.write("wrk.body = " + json.dumps(body) + "\n")
PY
# search: refined (the default); search-index-only: the same query with "refine": false.
for ep in search search-index-only estimate; do
  echo "== POST /v1/${ep%-index-only} ($ep): $conns connections, ${secs}s"
  wrk -t2 -c"$conns" -d"${secs}s" --latency -s "$dir/$ep.lua" "$base/v1/${ep%-index-only}" \
    | grep -E "Requests/sec|Latency|50%|90%|99%|requests in|Non-2xx|Socket errors"
  echo "server RSS: $(rss)"
done
echo "(estimate requests carry $frames frames each: frames/s = requests/s x $frames)"
