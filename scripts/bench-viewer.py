#!/usr/bin/env python3
"""What opening a take in the viewer costs the service (BENCHMARKS.md, "Viewer").

Starts `target/release/mocapdb serve` on a fresh store bootstrapped from the bundled sample, then
for every stored take times, over N repeats (median), the requests the play view makes:
GET frames (JSON, in ranges of 2000 frames), POST /v1/estimate?body= of the principal and root markers of the take's
body's model, every frame (in chunks of 2000, as the page sends them), GET signature. Also reports the JSON size of the frames against
the same frames as C3D, and against printing every f32 widened to f64 (what a `serde_json::Value`
body printed before frames went out through typed structs), computed here from the same response.

Usage: scripts/bench-viewer.py [repeats]   (after `cargo build --release`)
"""
import json, os, statistics, struct, subprocess, sys, tempfile, time, urllib.request

repeats = int(sys.argv[1]) if len(sys.argv) > 1 else 5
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
    def req(path, body=None):
        r = urllib.request.Request(base + path, data=body, headers={"content-type": "application/json"} if body else {})
        t = time.perf_counter()
        with urllib.request.urlopen(r) as resp:
            raw = resp.read()
        return raw, (time.perf_counter() - t) * 1000
    # What the page sends of a take to estimate: its body's model's principal and root markers.
    given_of = {}
    for b in json.loads(req("/v1/bodies")[0])["bodies"]:
        model = json.loads(req(f"/v1/model?body={b['name']}")[0])
        given_of[b["name"]] = list(dict.fromkeys(model["principal_markers"] + model["root_markers"]))
    takes = json.loads(req("/v1/takes?limit=1000")[0])["takes"]
    print(f"{'take':8} {'body':18} {'frames':>6} {'frames ms':>9} {'estimate ms':>11} {'signature ms':>12} {'total ms':>8} {'JSON MB':>7} {'C3D MB':>6} {'as f64':>6}")
    for t in takes:
        tf, te, ts = [], [], []
        for _ in range(repeats):
            # In ranges of 2000 frames, as the page fetches a take.
            fr, ms, raw = None, 0.0, b""
            for a in range(0, t["frames"], 2000):
                part, dt = req(f"/v1/takes/{t['id']}/frames?from={a}&to={min(t['frames'], a + 2000)}")
                ms += dt; raw += part
                p = json.loads(part)
                if fr is None: fr = p
                else: fr["frames"] += p["frames"]
            tf.append(ms)
            given = given_of[t["body"]]
            idx = [fr["labels"].index(l) for l in given]
            rows = [[row[3 * i + a] for i in idx for a in range(3)] for row in fr["frames"]]
            total = 0.0
            for c in range(0, len(rows), 2000):
                body = json.dumps({"labels": given, "fps": fr["fps"], "frames": rows[c:c + 2000]}).encode()
                total += req(f"/v1/estimate?body={t['body']}", body)[1]
            te.append(total)
            ts.append(req(f"/v1/takes/{t['id']}/signature")[1])
        c3d, _ = req(f"/v1/takes/{t['id']}/frames?format=c3d")
        widen = lambda x: None if x is None else struct.unpack("f", struct.pack("f", x))[0]
        whole, _ = req(f"/v1/takes/{t['id']}/frames")
        as_f64 = json.dumps({**fr, "frames": [[widen(v) for v in row] for row in fr["frames"]]}, separators=(",", ":"))
        raw = whole
        m = statistics.median
        print(f"{t['name']:8} {t['body']:18} {t['frames']:6} {m(tf):9.1f} {m(te):11.1f} {m(ts):12.2f} {m(tf) + m(te) + m(ts):8.1f} "
              f"{len(raw) / 1e6:7.2f} {len(c3d) / 1e6:6.2f} {len(as_f64) / len(raw):5.2f}x")
    print(f"(medians of {repeats} repeats; 'as f64' = JSON size if each f32 were printed widened to f64, over the typed output)")
finally:
    srv.terminate()
    srv.wait()
