#!/usr/bin/env bash
# HTTP load benchmark (BENCHMARKS.md): wrk against search and estimate on loopback, bounded in
# time. Starts its own server on a fresh store (bootstrapped from the bundled sample).
# Usage: scripts/bench-http.sh [seconds per run] [connections] [frames per estimate request]
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-15}; conns=${2:-32}; frames=${3:-100}
command -v wrk >/dev/null || { echo "needs wrk (apt-get install wrk)"; exit 1; }
cargo build --release --quiet
dir=$(mktemp -d)
port=18181
target/release/mocapdb serve --bind 127.0.0.1:$port --store "$dir/store" --model "$dir/model.bin" \
  > "$dir/out" 2> "$dir/err" &
pid=$!
trap 'kill $pid 2>/dev/null; rm -rf "$dir"' EXIT
for _ in $(seq 100); do grep -q listening "$dir/out" 2>/dev/null && break; sleep 0.2; done
base=http://127.0.0.1:$port
rss() { awk '/VmRSS/ {print $2/1024 " MiB"}' /proc/$pid/status; }
echo "server RSS after start: $(rss)"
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
