#!/usr/bin/env python3
"""Start-up against the stored frames (BENCHMARKS.md, "Start-up against the stored frames (issue 27)").

Builds three stores once, under WORK (default /tmp/mocapdb-bench-startup): 1, 100 and 1,000 takes,
each a symlinked copy of one of the six bundled C3D takes (data/sample/c3d, 41 markers, 120 fps,
6,337 frames together) under a name of its own (c<i>_<stem>), cycling through the six; a model
trained on those six (`mocapdb train`); `mocapdb index --no-originals` (so the stores hold the
compressed frames, signatures and postings, not the uploads' bytes).

Then, ROUNDS times, alternating the builds (BEFORE then AFTER, then AFTER then BEFORE, ...), for
each store: `BIN serve --store COPY --model model.bin` on a fresh copy of the store, and measures
  ready_s    process start to the first 200 of GET /readyz (polled every 20 ms);
  rss_ready  VmRSS right then;
  loaded_s   (AFTER only) process start until GET /readyz says "features": "loaded" (BEFORE
             loads everything before it is ready), and
  rss_loaded VmRSS then;
  search_s   then one POST /v1/search {"take": 0, "from": 0, "to": 240} (refined, the default),
  rss_search VmRSS after it.
Medians over the rounds are printed as a Markdown table.

With --long, also a store of one long take (the issue's case): the longest bundled BVH take
(data/sample/bvh/07_02.bvh, 330 frames) played forwards and backwards to 253,000 frames (35 min
at 120 fps), indexed with a model trained on data/sample/bvh.

Usage: scripts/bench-startup.py [--before BIN] [--after BIN] [--rounds N] [--takes 1,100,1000]
                                [--long] [--work DIR] [--env K=V ...] [--json OUT]
Defaults: --before /work/main/target/release/mocapdb, --after target/release/mocapdb (built
first with cargo build --release unless --no-build).
"""
import argparse, json, os, shutil, socket, statistics, subprocess, sys, time
import urllib.error, urllib.request

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = f"{ROOT}/data/sample/c3d"


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def rss_kb(pid):
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def get(url, body=None, timeout=120):
    req = urllib.request.Request(url, data=body, method="POST" if body else "GET")
    if body:
        req.add_header("content-type", "application/json")
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()
    except (urllib.error.URLError, ConnectionError, OSError):
        return None, b""


def build_stores(binary, work, counts):
    model = f"{work}/model.bin"
    if not os.path.exists(model):
        subprocess.run([binary, "train", "-i", SAMPLE, "-o", model], check=True,
                       stdout=subprocess.DEVNULL)
    files = sorted(f for f in os.listdir(SAMPLE) if f.endswith(".c3d"))
    for n in counts:
        store = f"{work}/store-{n}"
        if os.path.isdir(store):
            continue
        inp = f"{work}/in-{n}"
        shutil.rmtree(inp, ignore_errors=True)
        os.makedirs(inp)
        for i in range(n):
            f = files[i % len(files)]
            os.symlink(f"{SAMPLE}/{f}", f"{inp}/c{i:04d}_{f}")
        t0 = time.time()
        subprocess.run([binary, "index", "-m", model, "--db", store + ".tmp", "--no-originals",
                        "-i", inp], check=True, stdout=subprocess.DEVNULL)
        os.rename(store + ".tmp", store)
        log(f"store of {n} takes built in {time.time() - t0:.1f} s")
    return model


def build_long(binary, work, frames=253000):
    """A store of one take of `frames` frames (a bundled BVH take, forwards then backwards)."""
    model = f"{work}/model-bvh.bin"
    if not os.path.exists(model):
        subprocess.run([binary, "train", "-i", f"{ROOT}/data/sample/bvh", "-o", model],
                       check=True, stdout=subprocess.DEVNULL)
    store = f"{work}/store-long"
    if os.path.isdir(store):
        return model
    lines = open(f"{ROOT}/data/sample/bvh/07_02.bvh").read().split("\n")
    i = lines.index("MOTION")
    motion = [l for l in lines[i + 3:] if l.strip()]
    out, k = [], 0
    while len(out) < frames:
        out.extend(motion if k % 2 == 0 else motion[::-1])
        k += 1
    os.makedirs(f"{work}/long", exist_ok=True)
    with open(f"{work}/long/long_take.bvh", "w") as f:
        f.write("\n".join(lines[:i + 1] + [f"Frames: {frames}", lines[i + 2]] + out[:frames]) + "\n")
    subprocess.run([binary, "index", "-m", model, "--db", store + ".tmp", "--no-originals",
                    "-i", f"{work}/long"], check=True, stdout=subprocess.DEVNULL)
    os.rename(store + ".tmp", store)
    return model


def measure(binary, work, n, model, env, after):
    store = f"{work}/run-store"
    shutil.rmtree(store, ignore_errors=True)
    shutil.copytree(f"{work}/store-{n}", store)
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    e = dict(os.environ, MOCAPDB__MODEL__BOOTSTRAP_FROM="", MOCAPDB__LOG__LEVEL="warn")
    e.update(env)
    t0 = time.time()
    proc = subprocess.Popen([binary, "serve", "--bind", f"127.0.0.1:{port}", "--store", store,
                             "--model", model], cwd=work, env=e,
                            stdout=subprocess.DEVNULL, stderr=open(f"{work}/serve.err", "a"))
    out = {}
    try:
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"{binary} exited {proc.returncode}; see {work}/serve.err")
            code, body = get(f"{base}/readyz", timeout=5)
            if code == 200:
                out["ready_s"] = time.time() - t0
                out["rss_ready"] = rss_kb(proc.pid)
                break
            time.sleep(0.02)
        code, body = get(f"{base}/metrics")
        out["frames"] = next(int(float(l.split()[1])) for l in body.decode().splitlines()
                             if l.startswith("mocapdb_frames "))
        if after:
            while True:
                code, body = get(f"{base}/readyz", timeout=5)
                if code == 200 and json.loads(body).get("features") == "loaded":
                    break
                time.sleep(0.02)
            out["loaded_s"] = time.time() - t0
            out["rss_loaded"] = rss_kb(proc.pid)
        t1 = time.time()
        q = json.dumps({"take": 0, "from": 0, "to": 240}).encode()
        code, body = get(f"{base}/v1/search", q)
        if code != 200:
            raise RuntimeError(f"search: {code} {body[:300]!r}")
        out["search_s"] = time.time() - t1
        out["search_hits"] = [h["take"] for h in json.loads(body)["hits"]]
        out["rss_search"] = rss_kb(proc.pid)
    finally:
        proc.terminate()
        proc.wait()
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--before", default="/work/main/target/release/mocapdb")
    ap.add_argument("--after", default=f"{ROOT}/target/release/mocapdb")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--takes", default="1,100,1000")
    ap.add_argument("--work", default="/tmp/mocapdb-bench-startup")
    ap.add_argument("--env", action="append", default=[], help="K=V for the AFTER build only")
    ap.add_argument("--no-build", action="store_true")
    ap.add_argument("--long", action="store_true")
    ap.add_argument("--json")
    a = ap.parse_args()
    if not a.no_build:
        subprocess.run(["cargo", "build", "--release", "--quiet"], cwd=ROOT, check=True)
    counts = [int(x) for x in a.takes.split(",")]
    os.makedirs(a.work, exist_ok=True)
    builder = a.before if os.path.exists(a.before) else a.after
    model = build_stores(builder, a.work, counts)
    models = {n: model for n in counts}
    if a.long:
        models["long"] = build_long(builder, a.work)
        counts.append("long")
    env_after = dict(kv.split("=", 1) for kv in a.env)
    runs = {(b, n): [] for b in ("before", "after") for n in counts}
    for r in range(a.rounds):
        order = ["before", "after"] if r % 2 == 0 else ["after", "before"]
        for n in counts:
            for b in order:
                binary = a.before if b == "before" else a.after
                m = measure(binary, a.work, n, models[n], env_after if b == "after" else {},
                            b == "after")
                log(f"round {r} {n} takes {b}: {m}")
                runs[(b, n)].append(m)
    med = lambda xs: statistics.median(xs) if xs else float("nan")
    print("| takes (frames) | build | ready (s) | RSS at ready (MB) | all loaded (s) | RSS then (MB) | first search (s) | RSS after it (MB) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for n in counts:
        frames = runs[("before", n)][0]["frames"]
        for b in ("before", "after"):
            xs = runs[(b, n)]
            row = [f"{n} ({frames:,})" if n != "long" else f"1 long ({frames:,})", b,
                   f"{med([x['ready_s'] for x in xs]):.2f}",
                   f"{med([x['rss_ready'] for x in xs]) / 1024:.0f}"]
            if b == "after":
                row += [f"{med([x['loaded_s'] for x in xs]):.2f}",
                        f"{med([x['rss_loaded'] for x in xs]) / 1024:.0f}"]
            else:
                row += ["(= ready)", "(= ready)"]
            row += [f"{med([x['search_s'] for x in xs]):.3f}",
                    f"{med([x['rss_search'] for x in xs]) / 1024:.0f}"]
            print("| " + " | ".join(row) + " |")
    same = all(runs[("before", n)][0]["search_hits"] == runs[("after", n)][0]["search_hits"]
               for n in counts)
    print(f"\nsame hits before and after: {same}")
    if a.json:
        json.dump({f"{b}-{n}": v for (b, n), v in runs.items()}, open(a.json, "w"), indent=1)


if __name__ == "__main__":
    main()
