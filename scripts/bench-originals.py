#!/usr/bin/env python3
"""What keeping originals costs (BENCHMARKS.md, "Originals"), on the shared CMU C3D and BVH sets.

1. Store size: `mocapdb index` of each set into a fresh store with originals (the default) and
   with `--no-originals`; the store's disk bytes, its originals' bytes (`Store::stats`, as
   stored: zstd) and the files' bytes.
2. Upload throughput: a fresh `mocapdb serve` per run, `store.keep_originals` true or false,
   every file of the set POSTed once, one after the other on one kept-alive connection; the
   runs alternate (true, false, true, ...) and the medians of `rounds` runs are printed.

Usage: scripts/bench-originals.py [rounds=3] [sets=c3d,bvh]   (needs ../shared/data; builds the
release binary)
"""

import http.client
import json
import os
import pathlib
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared" / "data" / "cmu"
TARGET = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
BIN = TARGET / "release" / "mocapdb"
ROUNDS = int(sys.argv[1]) if len(sys.argv) > 1 else 3
ONLY = sys.argv[2].split(",") if len(sys.argv) > 2 else None

SETS = {
    # name: (folder, files, model training input)
    "c3d": (SHARED / "c3d", "*.c3d", [SHARED / "c3d"]),
    "bvh": (SHARED / "bvh", "*/*.bvh", [ROOT / "data" / "sample" / "bvh"]),
}


def run(*args, **kw):
    return subprocess.run([str(BIN), *map(str, args)], check=True, capture_output=True, text=True, **kw)


def index(model, files, db, extra=()):
    t = time.monotonic()
    out = run("index", "--model", model, "--db", db, "--json", *extra, "--input", *files)
    secs = time.monotonic() - t
    return json.loads(out.stdout)["store"], secs


def serve(model, store, keep):
    env = dict(os.environ, MOCAPDB__STORE__KEEP_ORIGINALS="true" if keep else "false",
               MOCAPDB__LOG__LEVEL="warn")
    p = subprocess.Popen([str(BIN), "serve", "--bind", "127.0.0.1:0", "--store", str(store),
                          "--model", str(model)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                         text=True, env=env)
    for line in p.stdout:
        if "listening" in line:
            addr = line.split("http://")[1].split()[0].rstrip("/")
            return p, addr
    raise SystemExit("serve did not start")


def upload_all(addr, files, keep):
    host, port = addr.split(":")
    c = http.client.HTTPConnection(host, int(port), timeout=300)
    total = 0
    t = time.monotonic()
    for i, f in enumerate(files):
        body = f.read_bytes()
        total += len(body)
        c.request("POST", f"/v1/takes?name=u{i}&format={f.suffix[1:]}", body=body,
                  headers={"content-type": "application/octet-stream"})
        r = c.getresponse()
        answer = json.loads(r.read())
        if r.status != 201:
            raise SystemExit(f"{f}: {r.status} {answer}")
    secs = time.monotonic() - t
    c.request("GET", "/v1/takes?limit=1000")
    listed = json.loads(c.getresponse().read())["takes"]
    kept = sum(1 for x in listed if x["original"] is not None)
    assert kept == (len(files) if keep else 0), kept
    return secs, total


def main():
    subprocess.run(["cargo", "build", "--release", "--quiet"], cwd=ROOT, check=True)
    work = pathlib.Path(tempfile.mkdtemp(prefix="bench-originals-"))
    try:
        for name, (folder, pattern, train_on) in SETS.items():
            if ONLY and name not in ONLY:
                continue
            files = sorted(folder.glob(pattern))
            raw = sum(f.stat().st_size for f in files)
            model = work / f"{name}.bin"
            run("train", "--input", *train_on, "--out", model)
            with_o, t_with = index(model, files, work / f"{name}-with")
            without, t_without = index(model, files, work / f"{name}-without", ["--no-originals"])
            print(f"== {name}: {len(files)} files, {raw / 1e6:.1f} MB")
            print(f"index with originals:    disk {with_o['disk_bytes'] / 1e6:.1f} MB, "
                  f"originals {with_o['original_bytes'] / 1e6:.2f} MB "
                  f"({with_o['original_bytes'] / raw:.3f} of the files), "
                  f"frames {with_o['frames_blob_bytes'] / 1e6:.2f} MB, {t_with:.1f} s")
            print(f"index --no-originals:    disk {without['disk_bytes'] / 1e6:.1f} MB, "
                  f"originals {without['original_bytes']} B, "
                  f"frames {without['frames_blob_bytes'] / 1e6:.2f} MB, {t_without:.1f} s")
            times = {True: [], False: []}
            for _ in range(ROUNDS):
                for keep in (True, False):
                    store = work / f"serve-{name}"
                    shutil.rmtree(store, ignore_errors=True)
                    p, addr = serve(model, store, keep)
                    try:
                        secs, total = upload_all(addr, files, keep)
                    finally:
                        p.terminate()
                        p.wait()
                    times[keep].append(secs)
            for keep in (True, False):
                secs = statistics.median(times[keep])
                print(f"upload keep_originals={str(keep).lower():5}: median of {ROUNDS}: "
                      f"{secs:.2f} s, {len(files) / secs:.1f} req/s, {raw / 1e6 / secs:.1f} MB/s "
                      f"(runs: {', '.join(f'{t:.2f}' for t in times[keep])} s)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
