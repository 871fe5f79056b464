#!/usr/bin/env python3
"""Model generations and retraining (BENCHMARKS.md, "Model generations and retraining (issue 13)").

Builds the release binary, then, each part on fresh temporary stores of its own
`target/release/mocapdb serve --bind 127.0.0.1:PORT --store DIR --model FILE`:

  c3d      A store bootstrapped from the bundled sample (data/sample/c3d, 6 takes), loaded over
           HTTP with the 8 shared CMU C3D takes (named shared-<stem>; 6 of them are byte-identical
           copies of bundled takes). POST /v1/model/retrain, poll GET /v1/jobs/{id}: per take
           the compression ratio in the old and new generation (the job's report). Retrain a
           second time: the same new_fingerprint (determinism). Store bytes on disk before and
           after each retrain (server stopped, so sled has flushed). Leave-take-out estimation
           error before/after per distinct take t (see loto()).
  latency  On that C3D store: wrk (2 threads, 8 connections) on POST /v1/search and
           POST /v1/estimate (bodies as scripts/bench-http.sh), idle and while a retrain job
           runs, alternating, RUNS times each; p50/p99/req/s medians; how much of each busy wrk
           run the job covered (its running interval, polled every 0.1 s); load average.
  bvh      A store bootstrapped from data/sample/bvh (5 takes), loaded with the 113 shared CMU
           BVH takes (shared-<stem>) and Bandai takes (set1 and/or set2-normal, as named), retrain:
           per-take ratio medians by set, leaves, store bytes.

Usage: scripts/bench-retrain.py [--parts c3d,latency,bvh] [--wrk-secs S] [--runs N]
                                [--bandai set1,set2-normal] [--no-build] [--json OUT]
Needs ../shared/data (MANIFEST.md) and wrk for the latency part.
"""
import argparse, glob, json, os, re, shutil, signal, socket, statistics, subprocess, sys
import tempfile, threading, time, urllib.error, urllib.request

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = f"{ROOT}/target/release/mocapdb"
SHARED = os.path.normpath(f"{ROOT}/../shared/data")
if not os.path.isdir(SHARED):
    SHARED = "/work/shared/data"


def log(*a):
    print(*a, flush=True)


def loadavg():
    return open("/proc/loadavg").read().split()[:3]


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def disk_bytes(path):
    """(allocated bytes, apparent bytes) of every file under path."""
    alloc = size = 0
    for d, _, files in os.walk(path):
        for f in files:
            st = os.stat(os.path.join(d, f))
            alloc += st.st_blocks * 512
            size += st.st_size
    return alloc, size


class Server:
    def __init__(self, tmp, env=None):
        self.tmp, self.env = tmp, dict(os.environ, **(env or {}))
        self.store, self.model = f"{tmp}/store", f"{tmp}/model.bin"
        self.proc = None

    def start(self, timeout=600):
        port = free_port()
        self.out = open(f"{self.tmp}/serve.out", "a+")
        self.err = open(f"{self.tmp}/serve.err", "a+")
        pos = self.out.tell()
        t0 = time.time()
        self.proc = subprocess.Popen(
            [BIN, "serve", "--bind", f"127.0.0.1:{port}", "--store", self.store, "--model", self.model],
            cwd=ROOT, env=self.env, stdout=self.out, stderr=self.err)
        while time.time() - t0 < timeout:
            if self.proc.poll() is not None:
                self.err.seek(0)
                raise SystemExit(f"server exited {self.proc.returncode}: {self.err.read()[-3000:]}")
            self.out.seek(pos)
            if "mocapdb listening on " in self.out.read():
                self.base = f"http://127.0.0.1:{port}"
                return time.time() - t0
            time.sleep(0.1)
        raise SystemExit("server did not start")

    def stop(self):
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(60)
        self.proc = None

    def req(self, method, path, body=None, ctype="application/json", timeout=600):
        data = body if isinstance(body, (bytes, type(None))) else json.dumps(body).encode()
        r = urllib.request.Request(self.base + path, data=data, method=method,
                                   headers={"content-type": ctype} if data is not None else {})
        try:
            with urllib.request.urlopen(r, timeout=timeout) as resp:
                return resp.status, json.load(resp)
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"null")

    def get(self, path):
        s, v = self.req("GET", path)
        assert s == 200, (path, s, v)
        return v

    def takes(self):
        out, off = [], 0
        while True:
            page = self.get(f"/v1/takes?offset={off}&limit=1000")
            out += page["takes"]
            off += len(page["takes"])
            if off >= page["total"] or not page["takes"]:
                return out

    def upload(self, path, name, fmt):
        with open(path, "rb") as f:
            s, v = self.req("POST", f"/v1/takes?name={name}&format={fmt}", f.read(),
                            "application/octet-stream")
        if s not in (200, 201):
            raise SystemExit(f"upload {path} as {name}: {s} {v}")
        return v

    def start_retrain(self, body=None):
        s, v = self.req("POST", "/v1/model/retrain", body if body is not None else b"")
        assert s == 202, (s, v)
        return v["id"], time.time()

    def wait_job(self, jid, poll=0.1, trace=None):
        while True:
            v = self.get(f"/v1/jobs/{jid}")
            if trace is not None:
                trace.append((time.time(), v["state"], v["phase"], v["progress"]["done"], v["progress"]["total"]))
            if v["state"] != "running":
                if v["state"] != "succeeded":
                    raise SystemExit(f"job {jid} {v['state']}: {v['error']}")
                return v
            time.sleep(poll)


def run_cli(*args):
    p = subprocess.run([BIN, *args], capture_output=True, text=True, cwd=ROOT)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(args)}: {p.stderr[-3000:]}")
    return json.loads(p.stdout)


def linkdir(d, files):
    """A folder of symlinks: name -> file (the names are what the takes are called)."""
    os.makedirs(d)
    for name, f in files:
        os.symlink(f, f"{d}/{name}")
    return d


def generations(store):
    """`mocapdb model generations` (server stopped)."""
    p = subprocess.run([BIN, "model", "generations", "--store", store], capture_output=True, text=True)
    log("  mocapdb model generations: " + " ".join(p.stdout.split()) + p.stderr[-500:])


def originals(takes):
    """The originals the store keeps, from the take summaries (`original`: bytes uploaded, stored)."""
    o = [t["original"] for t in takes if t.get("original")]
    up, st = sum(x["bytes"] for x in o), sum(x["stored_bytes"] for x in o)
    log(f"originals kept: {len(o)} of {len(takes)} takes, {up:,} bytes uploaded, {st:,} bytes stored (zstd) = "
        f"{st / max(up, 1):.3f} of the files")
    return {"takes": len(o), "bytes": up, "stored_bytes": st}


def median(xs):
    return statistics.median(xs) if xs else float("nan")


def report_takes(rep, group):
    """Per-take rows of a retrain report, with the set each take belongs to."""
    return [dict(t, set=group(t["name"])) for t in rep["takes"]]


def leave_take_out(work, tag, sample, store_files, stems, sources):
    """Leave-take-out estimation error of each take t in stems, before and after:
    before: `mocapdb train` (default flags) on the bundled sample minus t, `mocapdb eval` on t;
    after:  `mocapdb train` (default flags) on the files the store holds (named as in the store)
            minus every copy of t, `mocapdb eval` on t. The error is eval's estimate.rms_mm: RMS
            per marker, over the markers not given, of the full pose estimated from the principal
            markers alone (its global-map baseline beside it)."""
    stem = lambda f: os.path.basename(f).rsplit(".", 1)[0]
    ext = os.path.basename(sample[0]).rsplit(".", 1)[1]
    rows = []
    for s in stems:
        target = next(f for f in sources if stem(f) == s)
        row = {"take": s, "in_sample": s in {stem(f) for f in sample}}
        for when, files in (("before", [(f"{stem(f)}.{ext}", f) for f in sample]), ("after", store_files)):
            rest = [(n, f) for n, f in files if stem(f) != s]
            d = linkdir(f"{work}/loto-{tag}-{when}-{s}", rest)
            tr = run_cli("train", "--input", d, "--out", f"{d}.bin", "--json")
            e = run_cli("eval", "--model", f"{d}.bin", "--input", target, "--json")["estimate"]
            os.remove(f"{d}.bin")
            row[when] = {"train_takes": len(rest), "train_frames": tr["frames"], "leaves": tr["leaves"],
                         "rms_mm": e["rms_mm"], "global_mm": e["baseline_global_linear_rms_mm"],
                         "frames": e["frames"], "principal": len(tr["principal_markers"])}
        rows.append(row)
        b, af = row["before"], row["after"]
        log(f"  loto {s}: before {b['rms_mm']:.1f} mm (global {b['global_mm']:.1f}; {b['train_takes']} takes, {b['leaves']} leaves) "
            f"after {af['rms_mm']:.1f} mm (global {af['global_mm']:.1f}; {af['train_takes']} takes, {af['leaves']} leaves)")
    log("| held out | frames | in bundled sample | before mm (global map) | after mm (global map) | after / before |")
    log("| --- | --- | --- | --- | --- | --- |")
    acc = {"b": 0.0, "a": 0.0, "bg": 0.0, "ag": 0.0, "n": 0}
    for r in rows:
        b, af = r["before"], r["after"]
        log(f"| {r['take']} | {b['frames']} | {'yes' if r['in_sample'] else 'no'} | {b['rms_mm']:.1f} ({b['global_mm']:.1f}) | "
            f"{af['rms_mm']:.1f} ({af['global_mm']:.1f}) | {af['rms_mm'] / b['rms_mm']:.2f} |")
        n = b["frames"]
        acc["b"] += b["rms_mm"] ** 2 * n; acc["a"] += af["rms_mm"] ** 2 * n
        acc["bg"] += b["global_mm"] ** 2 * n; acc["ag"] += af["global_mm"] ** 2 * n; acc["n"] += n
    q = {k: (acc[k] / acc["n"]) ** 0.5 for k in ("b", "a", "bg", "ag")}
    log(f"| all (frame-weighted RMS) | {acc['n']} | | {q['b']:.1f} ({q['bg']:.1f}) | {q['a']:.1f} ({q['ag']:.1f}) | {q['a'] / q['b']:.2f} |")
    return rows


# ---------------------------------------------------------------- C3D store
def part_c3d(work, res, extra=0):
    sample = sorted(glob.glob(f"{ROOT}/data/sample/c3d/*.c3d"))
    shared = sorted(glob.glob(f"{SHARED}/cmu/c3d/*.c3d"))
    stem = lambda f: os.path.basename(f).rsplit(".", 1)[0]
    dup = [stem(f) for f in shared if stem(f) in {stem(s) for s in sample}]
    log(f"== C3D store: bootstrap {len(sample)} bundled takes ({' '.join(map(stem, sample))}), "
        f"then {len(shared)} shared takes uploaded as shared-<stem>; in both: {' '.join(dup)}")
    srv = Server(f"{work}/c3d")
    os.makedirs(srv.tmp)
    log(f"bootstrap start {srv.start():.1f} s; load {loadavg()}")
    t0 = time.time()
    for f in shared:
        srv.upload(f, f"shared-{stem(f)}", "c3d")
    log(f"uploaded {len(shared)} takes in {time.time() - t0:.1f} s")
    m0 = srv.get("/v1/model")
    takes = srv.takes()
    log(f"store: {len(takes)} takes, {sum(t['frames'] for t in takes)} frames; model generation "
        f"{m0.get('generation')} fingerprint {m0.get('fingerprint')} leaves {len(m0.get('leaves', [])) if isinstance(m0.get('leaves'), list) else m0.get('leaves')}")
    orig = originals(takes)
    srv.stop()
    sizes = [("before any retrain (1 generation)", disk_bytes(srv.store))]
    reports = []
    for i in (1, 2):
        srv.start()
        jid, t = srv.start_retrain()
        trace = []
        v = srv.wait_job(jid, trace=trace)
        rep = v["result"]["bodies"][0]
        m = srv.get("/v1/model")
        log(f"retrain {i}: job {jid} {time.time() - t:.1f} s wall (report {rep['seconds']:.1f} s); generation "
            f"{rep['old_generation']} -> {rep['new_generation']}, fingerprint {rep['old_fingerprint']} -> "
            f"{rep['new_fingerprint']}; GET /v1/model now generation {m.get('generation')} fingerprint {m.get('fingerprint')}")
        assert m.get("fingerprint") == rep["new_fingerprint"]
        reports.append(rep)
        srv.stop()
        sizes.append((f"after retrain {i} (2 generations kept)", disk_bytes(srv.store)))
    for i in range(3, 3 + extra):
        srv.start()
        jid, _ = srv.start_retrain()
        rep = srv.wait_job(jid)["result"]["bodies"][0]
        srv.stop()
        sizes.append((f"after retrain {i} (2 generations kept)", disk_bytes(srv.store)))
        log(f"retrain {i}: generation {rep['old_generation']} -> {rep['new_generation']}, new_fingerprint {rep['new_fingerprint']}")
    r1, r2 = reports[:2]
    log(f"determinism: retrain 1 new_fingerprint {r1['new_fingerprint']}, retrain 2 new_fingerprint "
        f"{r2['new_fingerprint']}: {'SAME' if r1['new_fingerprint'] == r2['new_fingerprint'] else 'DIFFERENT'}")
    tr = r1["training"] or {}
    log(f"retrain 1: leaves {r1['old_leaves']} -> {r1['new_leaves']}, trained on {r1['trained_on_takes']} takes "
        f"({r1['trained_on_frames']} frames), from originals {r1['from_originals']}, from decoded {r1['from_decoded']}; "
        f"principal {tr.get('principal_markers')}, shrinkage {tr.get('shrinkage')}, cv by {tr.get('cv_folds_by')}; "
        f"overall ratio {r1['old_ratio']:.1f} -> {r1['new_ratio']:.1f}")
    log("| take | frames | from original | ratio before (bootstrap model) | ratio after (retrained) |")
    log("| --- | --- | --- | --- | --- |")
    fr = {t["id"]: t["frames"] for t in takes}
    for t in r1["takes"]:
        log(f"| {t['name']} | {fr.get(t['id'])} | {t['from_original']} | {t['old_ratio']:.1f} | {t['new_ratio']:.1f} |")
    log(f"| all (bytes-weighted) | {sum(fr.values())} | | {r1['old_ratio']:.1f} | {r1['new_ratio']:.1f} |")
    log("store bytes on disk (allocated / apparent), server stopped:")
    for what, (a, s) in sizes:
        log(f"  {what}: {a:,} / {s:,}")
    gen_bytes = sum(t["new_bytes"] for t in r1["takes"])
    log(f"  frames of one generation: old {sum(t['old_bytes'] for t in r1['takes']):,} B, new {gen_bytes:,} B")
    generations(srv.store)

    # Leave-take-out estimation error, before and after.
    # before: `mocapdb train` (defaults) on the bundled sample minus t, `mocapdb eval` on t.
    # after:  `mocapdb train` (defaults) on the files the store holds (bundled + shared, named as
    #         in the store) minus every copy of t, `mocapdb eval` on t.
    store_files = [(f"{stem(f)}.c3d", f) for f in sample] + [(f"shared-{stem(f)}.c3d", f) for f in shared]
    full = linkdir(f"{work}/c3d-all", store_files)
    a = run_cli("train", "--input", full, "--out", f"{work}/c3d-all.bin", "--json")
    log(f"check: `mocapdb train` on the store's files: {a['leaves']} leaves, principal {a['principal_markers']}, "
        f"shrinkage {a['shrinkage']}, cv by {a['cv_folds_by']} (retrain: {r1['new_leaves']} leaves); model file "
        f"{os.path.getsize(f'{work}/c3d-all.bin'):,} B (bootstrap model {os.path.getsize(srv.model):,} B)")
    stems = sorted({stem(f) for f in shared} | {stem(f) for f in sample})
    loto = leave_take_out(work, "c3d", sample, store_files, stems, shared + sample)
    res["c3d"] = {"originals": orig, "reports": reports, "sizes": sizes, "loto": loto, "model_before": {k: m0.get(k) for k in ("generation", "fingerprint")}}
    return srv


# ---------------------------------------------------------------- latency
WRK_LINE = re.compile(r"^\s+(50|99)%\s+([\d.]+)(us|ms|s)\s*$")


def wrk(lua, url, secs, conns):
    p = subprocess.run(["wrk", "-t2", f"-c{conns}", f"-d{secs}s", "--latency", "-s", lua, url],
                       capture_output=True, text=True)
    out = {"non2xx": 0, "socket_errors": ""}
    for line in p.stdout.splitlines():
        m = WRK_LINE.match(line)
        if m:
            out[f"p{m.group(1)}_ms"] = float(m.group(2)) * {"us": 1e-3, "ms": 1, "s": 1e3}[m.group(3)]
        elif line.startswith("Requests/sec:"):
            out["rps"] = float(line.split()[1])
        elif "Non-2xx" in line:
            out["non2xx"] = int(line.split()[-1])
        elif "Socket errors" in line:
            out["socket_errors"] = line.strip()
        elif "requests in" in line:
            out["requests"] = int(line.split()[0])
    return out


def write_bodies(srv, work):
    """The wrk bodies from the served model (as scripts/bench-http.sh); returns its principal markers."""
    model = srv.get("/v1/model")
    takes = srv.takes()
    walk = next(t for t in takes if t["name"] == "02_01")
    fr = srv.get(f"/v1/takes/{walk['id']}/frames?from=0&to=100")
    given = model["principal_markers"] + [m for m in model["root_markers"] if m not in model["principal_markers"]]
    idx = [fr["labels"].index(l) for l in given]
    rows = [[row[3 * i + a] for i in idx for a in range(3)] for row in fr["frames"]]
    bodies = {"estimate": {"labels": given, "fps": fr["fps"], "frames": rows},
              "search": {"take": walk["id"], "from": 40, "to": 200, "k": 5}}
    for name, body in bodies.items():
        with open(f"{work}/{name}.lua", "w") as f:
            f.write('wrk.method = "POST"\nwrk.headers["Content-Type"] = "application/json"\n')
            f.write("wrk.body = " + json.dumps(json.dumps(body)) + "\n")
    return given


def part_latency(srv, work, res, secs, runs, conns=8):
    srv.start()
    given = write_bodies(srv, work)
    log(f"== latency: wrk -t2 -c{conns} -d{secs}s, search (take 02_01 frames 40-200, k 5, refined) and estimate "
        f"(100 frames of the {len(given)} principal and root markers); {runs} runs, idle then during a retrain, alternating")
    out = {"search": {"idle": [], "retrain": []}, "estimate": {"idle": [], "retrain": []}}
    fps = set()
    for run in range(runs):
        for ep in ("search", "estimate"):
            for mode in ("idle", "retrain"):
                before = write_bodies(srv, work)
                la = loadavg()
                trace = []
                poller = None
                if mode == "retrain":
                    jid, tj = srv.start_retrain()
                    poller = threading.Thread(target=lambda: trace.append(srv.wait_job(jid, 0.1, trace)))
                    poller.start()
                t0 = time.time()
                w = wrk(f"{work}/{ep}.lua", f"{srv.base}/v1/{ep}", secs, conns)
                t1 = time.time()
                w["load"] = la
                if poller:
                    poller.join()
                    after = write_bodies(srv, work)
                    if after != before:
                        log(f"  NOTE: the retrain changed the given markers {before} -> {after}: estimate requests "
                            "after the switch lacked principal markers (gap filling)")
                    view = trace[-1]
                    ticks = [x for x in trace[:-1] if isinstance(x, tuple)]
                    running = [x[0] for x in ticks if x[1] == "running"]
                    jend = running[-1] if running else tj
                    # the job ran from its start (tj) to its last poll seen running (0.1 s resolution)
                    overlap = max(0.0, min(t1, jend) - max(t0, tj)) / (t1 - t0)
                    w["job_s"] = view["result"]["bodies"][0]["seconds"]
                    w["overlap"] = overlap
                    w["phases"] = sorted({x[2] for x in ticks if t0 <= x[0] <= t1})
                    fps.add(view["result"]["bodies"][0]["new_fingerprint"])
                out[ep][mode].append(w)
                extra = (f" job {w['job_s']:.1f} s, covered {100 * w['overlap']:.0f}% of the wrk run, phases {w['phases']}"
                         if mode == "retrain" else "")
                log(f"  run {run + 1} {ep:8} {mode:7}: p50 {w.get('p50_ms', float('nan')):.2f} ms p99 "
                    f"{w.get('p99_ms', float('nan')):.2f} ms {w.get('rps', 0):.0f} req/s non-2xx {w['non2xx']} "
                    f"{w['socket_errors']} load {' '.join(la)}{extra}")
    log(f"retrain fingerprints during the latency runs: {sorted(fps)}")
    log("| endpoint | state | p50 ms | p99 ms | req/s | p50 / idle | p99 / idle | req/s / idle | job covered wrk run |")
    log("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for ep in ("search", "estimate"):
        base = {k: median([w[k] for w in out[ep]["idle"]]) for k in ("p50_ms", "p99_ms", "rps")}
        for mode in ("idle", "retrain"):
            m = {k: median([w[k] for w in out[ep][mode]]) for k in ("p50_ms", "p99_ms", "rps")}
            cov = (" / ".join(f"{100 * w['overlap']:.0f}%" for w in out[ep][mode]) if mode == "retrain" else "")
            log(f"| {ep} | {mode} | {m['p50_ms']:.2f} | {m['p99_ms']:.2f} | {m['rps']:.0f} | "
                f"{m['p50_ms'] / base['p50_ms']:.2f} | {m['p99_ms'] / base['p99_ms']:.2f} | {m['rps'] / base['rps']:.2f} | {cov} |")
    srv.stop()
    log(f"store bytes on disk after the latency runs' retrains (allocated / apparent): "
        "{:,} / {:,}".format(*disk_bytes(srv.store)))
    generations(srv.store)
    res["latency"] = out


# ---------------------------------------------------------------- BVH store
def part_bvh(work, res, bandai_sets, loto_n):
    sample = sorted(glob.glob(f"{ROOT}/data/sample/bvh/*.bvh"))
    cmu = sorted(glob.glob(f"{SHARED}/cmu/bvh/*/*.bvh"))
    bandai = []
    for s in bandai_sets:
        bandai += sorted(glob.glob(f"{SHARED}/bandai/{s}/*.bvh"))
    stem = lambda f: os.path.basename(f).rsplit(".", 1)[0]
    dup = [stem(f) for f in cmu if stem(f) in {stem(s) for s in sample}]
    log(f"== BVH store: bootstrap {len(sample)} bundled takes, then {len(cmu)} shared CMU BVH takes (shared-<stem>; "
        f"in both: {' '.join(dup)}) and {len(bandai)} Bandai takes ({', '.join(bandai_sets)})")
    srv = Server(f"{work}/bvh", {"MOCAPDB__MODEL__BOOTSTRAP_FROM": "data/sample/bvh"})
    os.makedirs(srv.tmp)
    log(f"bootstrap start {srv.start():.1f} s; load {loadavg()}")
    t0 = time.time()
    for f in cmu:
        srv.upload(f, f"shared-{stem(f)}", "bvh")
    t1 = time.time()
    for f in bandai:
        srv.upload(f, stem(f), "bvh")
    log(f"uploaded {len(cmu)} CMU BVH in {t1 - t0:.1f} s, {len(bandai)} Bandai in {time.time() - t1:.1f} s")
    takes = srv.takes()
    fr = {t["id"]: t["frames"] for t in takes}
    log(f"store: {len(takes)} takes, {sum(fr.values())} frames")
    orig = originals(takes)
    srv.stop()
    sizes = [("before the retrain", disk_bytes(srv.store))]
    srv.start()
    jid, t = srv.start_retrain()
    v = srv.wait_job(jid)
    rep = v["result"]["bodies"][0]
    log(f"retrain: {time.time() - t:.1f} s wall (report {rep['seconds']:.1f} s), leaves {rep['old_leaves']} -> "
        f"{rep['new_leaves']}, trained on {rep['trained_on_takes']} takes ({rep['trained_on_frames']} frames), "
        f"from originals {rep['from_originals']}, decoded {rep['from_decoded']}, overall ratio "
        f"{rep['old_ratio']:.1f} -> {rep['new_ratio']:.1f}; fingerprint {rep['new_fingerprint']}")
    tr = rep["training"] or {}
    log(f"  new model: principal {tr.get('principal_markers')}, shrinkage {tr.get('shrinkage')}, cv by "
        f"{tr.get('cv_folds_by')}, within ε {tr.get('train_within_tolerance')}")
    srv.stop()
    sizes.append(("after the retrain (2 generations kept)", disk_bytes(srv.store)))

    def group(name):
        if name.startswith("shared-"):
            return "CMU BVH (shared)"
        if name.startswith("dataset-"):
            return "Bandai " + ("set1" if name.startswith("dataset-1") else "set2-normal")
        return "bundled sample"
    rows = report_takes(rep, group)
    log("| set | takes | frames | median ratio before | median ratio after | bytes-weighted before | after |")
    log("| --- | --- | --- | --- | --- | --- | --- |")
    for g in ("bundled sample", "CMU BVH (shared)", "Bandai set1", "Bandai set2-normal"):
        rs = [r for r in rows if r["set"] == g]
        if not rs:
            continue
        raw = sum(r["raw_bytes"] for r in rs)
        log(f"| {g} | {len(rs)} | {sum(fr.get(r['id'], 0) for r in rs)} | {median([r['old_ratio'] for r in rs]):.1f} | "
            f"{median([r['new_ratio'] for r in rs]):.1f} | {raw / sum(r['old_bytes'] for r in rs):.1f} | "
            f"{raw / sum(r['new_bytes'] for r in rs):.1f} |")
    res["bvh"] = {"originals": orig, "report": rep, "sizes": sizes}
    log(f"| all | {len(rows)} | {sum(fr.values())} | {median([r['old_ratio'] for r in rows]):.1f} | "
        f"{median([r['new_ratio'] for r in rows]):.1f} | {rep['old_ratio']:.1f} | {rep['new_ratio']:.1f} |")
    log("store bytes on disk (allocated / apparent), server stopped:")
    for what, (a, s) in sizes:
        log(f"  {what}: {a:,} / {s:,}")
    log(f"  frames of one generation: old {sum(r['old_bytes'] for r in rows):,} B, new {sum(r['new_bytes'] for r in rows):,} B")
    generations(srv.store)
    if loto_n:
        store_files = ([(f"{stem(f)}.bvh", f) for f in sample] + [(f"shared-{stem(f)}.bvh", f) for f in cmu]
                       + [(os.path.basename(f), f) for f in bandai])
        full = linkdir(f"{work}/bvh-all", store_files)
        a = run_cli("train", "--input", full, "--out", f"{work}/bvh-all.bin", "--json")
        log(f"check: `mocapdb train` on the store's files: {a['leaves']} leaves, principal {a['principal_markers']}, "
            f"shrinkage {a['shrinkage']}, cv by {a['cv_folds_by']} (retrain: {rep['new_leaves']} leaves); model file "
            f"{os.path.getsize(f'{work}/bvh-all.bin'):,} B (bootstrap model {os.path.getsize(srv.model):,} B)")
        res["bvh"]["loto"] = leave_take_out(work, "bvh", sample, store_files, [stem(f) for f in sample][:loto_n], sample)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--parts", default="c3d,latency,bvh")
    ap.add_argument("--wrk-secs", type=int, default=5)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--bandai", default="set1,set2-normal")
    ap.add_argument("--bvh-loto", type=int, default=5,
                    help="leave-take-out estimation on the BVH store for the first N bundled takes (0: none)")
    ap.add_argument("--extra-retrains", type=int, default=4,
                    help="retrains after the first two on the C3D store, each with its store size")
    ap.add_argument("--no-build", action="store_true")
    ap.add_argument("--json")
    ap.add_argument("--keep", action="store_true", help="keep the temporary stores")
    a = ap.parse_args()
    parts = a.parts.split(",")
    if not a.no_build:
        subprocess.run(["cargo", "build", "--release", "--quiet"], cwd=ROOT, check=True)
    log(f"{time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}; git {subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=ROOT, capture_output=True, text=True).stdout.strip()}; "
        f"{os.cpu_count()} cores; load {' '.join(loadavg())}")
    work = tempfile.mkdtemp(prefix="bench-retrain-")
    res = {}
    srv = None
    try:
        if "c3d" in parts or "latency" in parts:
            srv = part_c3d(work, res, a.extra_retrains)
        if "latency" in parts:
            part_latency(srv, work, res, a.wrk_secs, a.runs)
        if "bvh" in parts:
            part_bvh(work, res, [s for s in a.bandai.split(",") if s], a.bvh_loto)
    finally:
        if srv and srv.proc:
            srv.stop()
        if a.json:
            with open(a.json, "w") as f:
                json.dump(res, f, indent=1)
        if not a.keep:
            shutil.rmtree(work, ignore_errors=True)
        else:
            log(f"kept {work}")
    log(f"done {time.strftime('%H:%M:%S UTC', time.gmtime())}; load {' '.join(loadavg())}")


if __name__ == "__main__":
    main()
