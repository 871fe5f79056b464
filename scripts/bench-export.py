#!/usr/bin/env python3
"""Frames export per format (BENCHMARKS.md, "Frames export per format (MB/s)").

Starts `target/release/mocapdb serve` on a fresh store bootstrapped from the bundled sample,
stores one long take (the sample takes' frames over the model's markers, end to end, repeated to
about FRAMES frames, uploaded as JSON), then times `GET /v1/takes/{id}/frames` of the whole take
as json, c3d, csv and trc, round robin over R repeats (so a burst of load on a shared machine
falls on every format alike), plus csv resampled to twice the rate. Reports per format the
answer's size, the median, min and max time, and the median MB/s (answer bytes / wall time on
loopback, uncompressed: no Accept-Encoding). 1 MB = 10^6 bytes.

Then the memory of one export per format resampled to 4x the rate (4x the frames): the
server's peak resident memory (VmHWM, reset through /proc/PID/clear_refs before each request)
over its resident memory before it, against the bound the service checks before answering
(src/http/export.rs: the decoded take at 13 bytes per point-frame plus the output's frames at
the format's bytes per point-frame and 64 per frame).

Usage: scripts/bench-export.py [repeats] [frames]   (after `cargo build --release`)
"""
import json, os, statistics, subprocess, sys, tempfile, time, urllib.request

repeats = int(sys.argv[1]) if len(sys.argv) > 1 else 9
want = int(sys.argv[2]) if len(sys.argv) > 2 else 20000
root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
d = tempfile.mkdtemp()
srv = subprocess.Popen(
    [f"{root}/target/release/mocapdb", "serve", "--bind", "127.0.0.1:0",
     "--store", f"{d}/store", "--model", f"{d}/model.bin"],
    cwd=root, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
try:
    for line in srv.stdout:
        if line.startswith("mocapdb listening on "):
            base = line.split()[-1]
            break

    def get(path):
        t = time.perf_counter()
        with urllib.request.urlopen(base + path) as r:
            raw = r.read()
        return raw, time.perf_counter() - t

    takes = json.loads(get("/v1/takes?limit=1000")[0])["takes"]
    labels, fps, rows = None, None, []
    for t in takes:
        fr = json.loads(get(f"/v1/takes/{t['id']}/frames")[0])
        labels, fps = fr["labels"], fr["fps"]
        rows += fr["frames"]
    base_rows = rows
    while len(rows) < want:
        rows = rows + base_rows
    rows = rows[:want]
    body = json.dumps({"labels": labels, "fps": fps, "frames": rows}).encode()
    r = urllib.request.Request(base + "/v1/takes?name=export-bench", data=body,
                               headers={"content-type": "application/json"})
    with urllib.request.urlopen(r) as resp:
        tid = json.load(resp)["id"]
    print(f"take: {len(rows)} frames of {len(labels)} markers at {fps} Hz; {repeats} repeats, medians")
    cases = [("json", ""), ("c3d", ""), ("csv", ""), ("trc", ""), ("csv", f"&fps={2 * fps:g}")]
    times = {c: [] for c in cases}
    size = {}
    for _ in range(repeats):
        for c in cases:
            raw, dt = get(f"/v1/takes/{tid}/frames?format={c[0]}{c[1]}")
            times[c].append(dt)
            size[c] = len(raw)
    print(f"{'format':14} {'MB':>7} {'median ms':>9} {'min ms':>7} {'max ms':>7} {'MB/s':>6}")
    for c in cases:
        ts = times[c]
        med = statistics.median(ts)
        print(f"{c[0] + (' ' + c[1][1:] if c[1] else ''):14} {size[c] / 1e6:7.2f} {med * 1e3:9.1f} "
              f"{min(ts) * 1e3:7.1f} {max(ts) * 1e3:7.1f} {size[c] / 1e6 / med:6.1f}")

    # Memory: one request per format at 4x the rate; peak over the resident memory before it.
    def status_kb(key):
        for line in open(f"/proc/{srv.pid}/status"):
            if line.startswith(key + ":"):
                return int(line.split()[1])
    per_point = {"json": 72, "c3d": 32, "csv": 64, "trc": 64}
    m, n_out = len(labels), 4 * (len(rows) - 1) + 1
    print(f"memory of one export at {4 * fps:g} Hz ({n_out} frames): peak over resident before it")
    print(f"{'format':8} {'peak MiB':>8} {'bound MiB':>9}")
    for f in ("json", "c3d", "csv", "trc"):
        with open(f"/proc/{srv.pid}/clear_refs", "w") as c:
            c.write("5")
        before = status_kb("VmRSS")
        get(f"/v1/takes/{tid}/frames?format={f}&fps={4 * fps:g}")
        peak = status_kb("VmHWM") - before
        bound = len(rows) * m * 13 + n_out * (m * per_point[f] + 64)
        print(f"{f:8} {peak / 1024:8.1f} {bound / 2**20:9.1f}")
finally:
    srv.terminate()
    srv.wait()
