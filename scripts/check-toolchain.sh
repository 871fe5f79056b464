#!/usr/bin/env bash
# CI check (.ci/run): the toolchain the project claims is the one Cargo.lock needs.
# `rust-version` in Cargo.toml and the Dockerfile's build image (`FROM rust:X...`) must both
# equal the newest `rust_version` among Cargo.lock's packages (read with
# `cargo metadata --locked`, every platform's packages, the workspace's own left out): an older
# claim is false (that toolchain cannot build the lock file), a newer one asks more than needed.
# Other toolchains cannot be installed here, so this is read, not built.
# Usage: scripts/check-toolchain.sh [project dir]   (exit 1 with the disagreement)
set -euo pipefail
cd "${1:-$(dirname "$0")/..}"
meta=$(mktemp)
trap 'rm -f "$meta"' EXIT
cargo metadata --locked --format-version 1 > "$meta"
python3 - "$meta" <<'PY'
import json, re, sys

meta = json.load(open(sys.argv[1]))
own = set(meta["workspace_members"])
ver = lambda s: tuple(int(x) for x in s.split("."))
norm = lambda s: ver(s) + (0,) * (3 - len(ver(s)))
needs = [(norm(p["rust_version"]), p["name"], p["version"], p["rust_version"])
         for p in meta["packages"] if p["id"] not in own and p.get("rust_version")]
if not needs:
    sys.exit("no package in Cargo.lock states a rust_version")
newest = max(needs)[0]
who = sorted(f"{n} {v}" for r, n, v, _ in needs if r == newest)
want = max(needs)[3]
root = [p for p in meta["packages"] if p["id"] in own]
claimed = [(p["name"], p.get("rust_version")) for p in root]
text = open("Dockerfile").read()
images = re.findall(r"(?im)^\s*FROM\s+(?:--platform=\S+\s+)?rust:([0-9][0-9.]*)\S*", text)
errors = []
for name, rv in claimed:
    if rv is None:
        errors.append(f"Cargo.toml ({name}) states no rust-version; Cargo.lock needs {want}")
    elif norm(rv) != newest:
        errors.append(f"Cargo.toml ({name}) says rust-version {rv}; Cargo.lock needs {want}")
if not images:
    errors.append("the Dockerfile has no FROM rust:<version> stage")
for img in images:
    if norm(img) != newest:
        errors.append(f"the Dockerfile builds FROM rust:{img}; Cargo.lock needs {want}")
print(f"Cargo.lock needs rustc {want} ({len(needs)} packages state one; newest: {', '.join(who)})")
print(f"Cargo.toml rust-version: {', '.join(str(rv) for _, rv in claimed)}; Dockerfile: rust:{', rust:'.join(images) or '-'}")
if errors:
    print("\n".join("MISMATCH: " + e for e in errors))
    sys.exit(1)
print("ok")
PY
