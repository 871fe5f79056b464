#!/usr/bin/env bash
# Container smoke test (.ci/run): the Dockerfile's runtime stage, without Docker.
#
# Builds the release binary, makes a minimal Debian bookworm root with
# `debootstrap --variant=minbase` from the Debian mirror this machine's apt uses (cached under
# $MOCAPDB_SMOKE_CACHE, default <target dir>/container-smoke, so reruns skip it), then replays the
# Dockerfile's last stage in a copy of that root: its RUN lines (in the root), WORKDIR, COPY
# (the build stage's binary is our release binary; other sources come from this tree), ENV,
# USER, ENTRYPOINT/CMD and HEALTHCHECK, all read from the Dockerfile itself; an instruction it
# does not know fails the test. The service then runs in the root (chroot) as the Dockerfile's
# user, with the Dockerfile's environment, in its own network namespace (so its port 8080 is
# its own), and must:
#   1. refuse to start on the public bind without a token (exit != 0, saying so);
#   2. start with MOCAPDB__AUTH__TOKENS set, bootstrap into /data (files owned by the user),
#      answer /readyz, pass the Dockerfile's HEALTHCHECK command, refuse a write without the
#      token (401) and accept it with the token (201), and let the backup jobs' `mocapdb
#      fetch-backup` keep a checked archive in /backups as the user (deploy/);
#   3. stop on SIGTERM with exit 0 within 20 s.
# Needs root (chroot, namespaces), debootstrap (installed with apt-get when missing), python3.
# Usage: scripts/container-smoke.sh
set -euo pipefail
cd "$(dirname "$0")/.."
t0=$(date +%s)
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo -E"; fi
target=${CARGO_TARGET_DIR:-$PWD/target}
cache=${MOCAPDB_SMOKE_CACHE:-$target/container-smoke}

echo "-- release binary"
cargo build --release --locked --bin mocapdb --quiet
bin="$target/release/mocapdb"

echo "-- minimal Debian root (debootstrap --variant=minbase bookworm)"
if ! command -v debootstrap >/dev/null 2>&1; then
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get update -qq
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends debootstrap >/dev/null
fi
# The Debian mirror apt is configured with (deb822 .sources or one-line .list files).
mirror=$(python3 - <<'PY'
import glob, re
for f in sorted(glob.glob("/etc/apt/sources.list.d/*.sources")) + ["/etc/apt/sources.list"] + sorted(glob.glob("/etc/apt/sources.list.d/*.list")):
    try:
        text = open(f).read()
    except OSError:
        continue
    if f.endswith(".sources"):
        for stanza in re.split(r"\n\s*\n", text):
            fields = dict(re.findall(r"(?m)^(\w[\w-]*):\s*(.*)$", stanza))
            if fields.get("Enabled", "yes") != "no" and "bookworm" in fields.get("Suites", "").split() \
                    and "deb" in fields.get("Types", "").split():
                print(fields["URIs"].split()[0]); raise SystemExit
    else:
        for line in text.splitlines():
            m = re.match(r"\s*deb\s+(?:\[[^]]*\]\s+)?(\S+)\s+bookworm\s", line)
            if m:
                print(m.group(1)); raise SystemExit
raise SystemExit("no Debian bookworm mirror in /etc/apt/sources.list*")
PY
)
base="$cache/bookworm-minbase"
if [ ! -e "$base/.complete" ]; then
  echo "   from $mirror (cached in $base)"
  $SUDO rm -rf "$base.partial"
  mkdir -p "$cache"
  $SUDO debootstrap --variant=minbase bookworm "$base.partial" "$mirror" > "$cache/debootstrap.log" 2>&1 \
    || { tail -20 "$cache/debootstrap.log"; exit 1; }
  $SUDO rm -rf "$base"
  $SUDO mv "$base.partial" "$base"
  $SUDO touch "$base/.complete"
else
  echo "   cached: $base"
fi
run=$(mktemp -d "$cache/run.XXXXXX")
cleanup() { $SUDO rm -rf "$run"; }
trap cleanup EXIT
$SUDO cp -a "$base" "$run/root"

echo "-- the Dockerfile's runtime stage, replayed in the root; the service checked in it"
$SUDO unshare --net python3 - "$run/root" "$bin" "$PWD" <<'PY'
import atexit, glob, json, os, shlex, signal, socket, struct, subprocess, sys, time, urllib.request, urllib.error, fcntl

root, binary, tree = sys.argv[1:4]

def fail(msg):
    print("FAIL: " + msg)
    sys.exit(1)

# The new network namespace has its loopback down: bring it up (SIOCSIFFLAGS, IFF_UP).
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
ifr = fcntl.ioctl(s, 0x8913, struct.pack("16sH14s", b"lo", 0, b""))
flags = struct.unpack("16sH14s", ifr)[1] | 0x1
fcntl.ioctl(s, 0x8914, struct.pack("16sH14s", b"lo", flags, b""))

# The Dockerfile's instructions: continuation lines joined, comments dropped.
lines, cur = [], ""
for raw in open(os.path.join(tree, "Dockerfile")):
    line = raw.rstrip("\n")
    if not cur and (line.strip().startswith("#") or not line.strip()):
        continue
    if line.rstrip().endswith("\\"):
        cur += line.rstrip()[:-1] + " "
        continue
    cur += line
    lines.append(cur.strip())
    cur = ""
stages = [i for i, l in enumerate(lines) if l.split()[0].upper() == "FROM"]
stage = lines[stages[-1] + 1:]
workdir, env, user, entry, cmd, health = "/", {}, "0", [], [], None
env["PATH"] = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"

def in_root(p):
    return os.path.join(root, os.path.join(workdir, p).lstrip("/"))

def sh_in_root(command):
    r = subprocess.run(["chroot", root, "/bin/sh", "-c", f"cd {shlex.quote(workdir)} && {command}"],
                       env={"PATH": env["PATH"]}, capture_output=True, text=True)
    if r.returncode != 0:
        fail(f"RUN {command}: {r.returncode}\n{r.stdout}{r.stderr}")

def exec_form(rest):
    rest = rest.strip()
    return json.loads(rest) if rest.startswith("[") else ["/bin/sh", "-c", rest]

for l in stage:
    op, _, rest = l.partition(" ")
    op = op.upper()
    if op == "RUN":
        sh_in_root(rest)
    elif op == "WORKDIR":
        workdir = os.path.join(workdir, rest.strip())
        os.makedirs(in_root("."), exist_ok=True)
    elif op == "COPY":
        args = shlex.split(rest)
        opts = [a for a in args if a.startswith("--")]
        src, dst = [a for a in args if not a.startswith("--")]
        if any(o.startswith("--from=") for o in opts):
            if src != "/src/target/release/mocapdb":
                fail(f"COPY from the build stage of {src}: only the release binary is known")
            src = binary
        else:
            src = os.path.join(tree, src)
        dst = in_root(dst)
        os.makedirs(os.path.dirname(dst.rstrip("/")), exist_ok=True)
        subprocess.run(["cp", "-a", src, dst], check=True)
    elif op == "ENV":
        for kv in shlex.split(rest):
            k, _, v = kv.partition("=")
            env[k] = v
    elif op == "USER":
        user = rest.strip()
    elif op == "ENTRYPOINT":
        entry = exec_form(rest)
    elif op == "CMD":
        cmd = exec_form(rest)
    elif op == "HEALTHCHECK":
        health = exec_form(rest.split(" CMD ", 1)[1])
    elif op in ("VOLUME", "EXPOSE", "LABEL"):
        pass
    else:
        fail(f"the runtime stage has {op}, which this test does not replay")
print("   replayed:", ", ".join(sorted({l.split()[0].upper() for l in stage})))
print("   ENV:", " ".join(f"{k}={v}" for k, v in env.items() if k != "PATH"))

# The user as Docker resolves it: a name or uid, its group and home from the root's passwd.
uid, gid, home = None, 0, "/"
for row in open(os.path.join(root, "etc/passwd")):
    f = row.strip().split(":")
    if user in (f[0], f[2]):
        uid, gid, home = int(f[2]), int(f[3]), f[5]
if uid is None:
    uid = int(user)
env.setdefault("HOME", home)
print(f"   user {user}: uid {uid} gid {gid}, workdir {workdir}")

def enter():
    os.chroot(root)
    os.chdir(workdir)
    os.setgroups([])
    os.setgid(gid)
    os.setuid(uid)

logs, procs = [], []
# A failed check leaves no service behind.
atexit.register(lambda: [q.kill() for q in procs if q.poll() is None])
def start(extra_env):
    # Output to a file, not a pipe: a bootstrap's log lines could fill a pipe nobody reads.
    log = os.path.join(os.path.dirname(root), f"serve-{len(logs)}.log")
    logs.append(log)
    procs.append(subprocess.Popen(entry + cmd, env={**env, **extra_env}, preexec_fn=enter,
                                  stdout=open(log, "w"), stderr=subprocess.STDOUT))
    return procs[-1]

def output():
    return open(logs[-1]).read()[-3000:]

port = env["MOCAPDB__SERVER__BIND"].rsplit(":", 1)[1]
base = f"http://127.0.0.1:{port}"

# 1. The public bind without a token is refused.
p = start({})
try:
    p.wait(timeout=60)
    out = output()
except subprocess.TimeoutExpired:
    p.kill()
    fail("without a token on the public bind the service did not stop within 60 s")
if p.returncode == 0 or "token" not in out.lower():
    fail(f"public bind without a token: exit {p.returncode}\n{out[-2000:]}")
print(f"   ok: public bind without a token refused (exit {p.returncode}): {out.strip().splitlines()[-1][:160]}")

# 2. With a token: bootstraps into /data, answers /readyz, passes the healthcheck.
token = "smoke-test-token"
p = start({"MOCAPDB__AUTH__TOKENS": token})
t = time.time()
while True:
    if p.poll() is not None:
        fail(f"the service exited ({p.returncode}) before /readyz answered\n{output()}")
    try:
        with urllib.request.urlopen(base + "/readyz", timeout=2) as r:
            if r.status == 200:
                break
    except (urllib.error.URLError, OSError):
        pass
    if time.time() - t > 240:
        p.kill()
        fail(f"/readyz did not answer 200 within 240 s\n{output()}")
    time.sleep(0.5)
print(f"   ok: bootstrapped and ready in {time.time() - t:.1f} s")
for f in ("data/model.bin", "data/store"):
    st = os.stat(os.path.join(root, f))
    if st.st_uid != uid:
        fail(f"/{f} is owned by uid {st.st_uid}, not {uid}")
print("   ok: /data/model.bin and /data/store made, owned by", uid)
if health:
    h = subprocess.run(health, env=env, preexec_fn=enter, capture_output=True, text=True, timeout=30)
    if h.returncode != 0:
        fail(f"HEALTHCHECK {health}: exit {h.returncode}\n{h.stdout}{h.stderr}")
    print(f"   ok: HEALTHCHECK {' '.join(health)}")
sample = os.path.join(tree, "data/sample/c3d/07_12.c3d")
def post(headers):
    r = urllib.request.Request(base + "/v1/takes?name=smoke&format=c3d", data=open(sample, "rb").read(),
                               headers=headers, method="POST")
    try:
        with urllib.request.urlopen(r, timeout=60) as resp:
            return resp.status
    except urllib.error.HTTPError as e:
        return e.code
if (s := post({})) != 401:
    fail(f"a write without the token answered {s}, not 401")
if (s := post({"Authorization": f"Bearer {token}"})) != 201:
    fail(f"a write with the token answered {s}, not 201")
print("   ok: a write without the token 401, with it 201")
# The backup job's command (deploy/): into /backups, which the image makes the user's.
fb = subprocess.run(["mocapdb", "fetch-backup", "--url", base, "--dir", "/backups", "--keep", "2"],
                    env={**env, "MOCAPDB__AUTH__TOKENS": token}, preexec_fn=enter,
                    capture_output=True, text=True, timeout=120)
kept = sorted(glob.glob(os.path.join(root, "backups", "mocapdb-*.tar")))
if fb.returncode != 0 or len(kept) != 1 or os.stat(kept[0]).st_uid != uid:
    fail(f"fetch-backup into /backups: exit {fb.returncode}, kept {kept}\n{fb.stdout}{fb.stderr}")
print(f"   ok: fetch-backup kept {os.path.basename(kept[0])} in /backups, owned by", uid)

# 3. SIGTERM stops it.
p.send_signal(signal.SIGTERM)
try:
    p.wait(timeout=20)
except subprocess.TimeoutExpired:
    p.kill()
    fail("SIGTERM did not stop the service within 20 s")
if p.returncode != 0:
    fail(f"after SIGTERM the service exited {p.returncode}\n{output()}")
print("   ok: SIGTERM stopped it (exit 0)")
PY
echo "container smoke test passed in $(( $(date +%s) - t0 )) s"
