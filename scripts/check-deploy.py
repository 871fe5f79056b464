#!/usr/bin/env python3
"""CI check (.ci/run) of deploy/: the Kubernetes manifests and the Compose file, offline.

Kubernetes: every document of deploy/kubernetes/*.yaml is validated by `kubernetes-validate`
(PyPI; it bundles the Kubernetes API's JSON schemas, so no cluster and no network are needed)
in strict mode (unknown fields refused) against the oldest and the newest API version named
below. Compose: deploy/compose.yaml is parsed by `compose-spec` (PyPI; the `compose_spec` Rust
crate's typed model of the Compose specification: unknown keys, bad durations, sizes and
types are refused), whose reference check is run too.

Schemas cannot see what this service needs, so the script also checks, against
config/default.toml and the Dockerfile:
- the StatefulSet: one replica (sled locks the store), its governing Service headless, every
  Service's selector matching the pod's labels, liveness on /healthz, readiness on /readyz, a
  startup probe, the claim template mounted where the Dockerfile puts the store;
- the token: from the Secret (name and key present) in the pod, the CronJob and Compose's env
  file, never a literal value;
- every MOCAPDB__SECTION__KEY variable naming a setting of config/default.toml;
- memory: request = limit; the heavy slots' budgets (max_heavy_requests x
  max_request_memory_bytes) at most half the limit, and each budget at least twice
  server.body_limit_bytes (what the service itself refuses at start otherwise);
- the backup CronJob: `mocapdb fetch-backup` (GET /v1/backup with the bearer token, the archive
  checked before it is kept) from a host the service answers (server.allowed_hosts), written to
  a mounted persistent volume, never two at once;
- Compose: the same settings and memory limit as the StatefulSet, the data on a declared named
  volume at /data, the Dockerfile's healthcheck command, the backup service likewise.

Then it breaks copies of the files in ways each check must catch (--no-self-test skips this),
so a check that cannot fail shows. Usage: scripts/check-deploy.py [project dir]
"""

import copy
import glob
import os
import re
import sys
import tomllib

import kubernetes_validate
import yaml
from compose_spec import PyCompose

# CronJob.spec.timeZone is GA from 1.27; the newest schemas kubernetes-validate bundles.
K8S_VERSIONS = ["1.27.0", kubernetes_validate.utils.latest_version()]


def mem_bytes(q):
    """A Kubernetes memory quantity (Mi, Gi, M, G, plain bytes) or a Compose size (2g, 512m)."""
    q = str(q).strip()
    m = re.fullmatch(r"([0-9.]+)\s*([A-Za-z]*)", q)
    if not m:
        raise ValueError(f"not a memory quantity: {q!r}")
    units = {"": 1, "b": 1, "k": 10**3, "m": 10**6, "g": 10**9, "ki": 2**10, "mi": 2**20,
             "gi": 2**30, "ti": 2**40, "kb": 2**10, "mb": 2**20, "gb": 2**30}
    unit = m.group(2).lower()
    if unit not in units:
        raise ValueError(f"unknown unit in {q!r}")
    return int(float(m.group(1)) * units[unit])


class Project:
    def __init__(self, root):
        self.root = root
        with open(os.path.join(root, "config/default.toml"), "rb") as f:
            self.config = tomllib.load(f)
        dockerfile = open(os.path.join(root, "Dockerfile")).read()
        self.docker_env = dict(re.findall(r"(MOCAPDB__[A-Z_]+)=(\S+)", dockerfile))
        self.manifests = {}
        for path in sorted(glob.glob(os.path.join(root, "deploy/kubernetes/*.yaml"))):
            docs = [d for d in yaml.safe_load_all(open(path)) if d is not None]
            self.manifests[os.path.relpath(path, root)] = docs
        self.compose_text = open(os.path.join(root, "deploy/compose.yaml")).read()
        env_example = os.path.join(root, "deploy/mocapdb.env.example")
        self.env_example = open(env_example).read() if os.path.exists(env_example) else ""


def docs_of(p, kind):
    return [d for docs in p.manifests.values() for d in docs if d.get("kind") == kind]


def setting_known(p, var):
    """Whether MOCAPDB__SECTION__KEY names a key of config/default.toml."""
    parts = var.split("__")
    if len(parts) != 3 or parts[0] != "MOCAPDB":
        return False
    section, key = parts[1].lower(), parts[2].lower()
    return key in p.config.get(section, {})


def check_env(p, where, env, errors):
    for name in env:
        if name.startswith("MOCAPDB__") and not setting_known(p, name):
            errors.append(f"{where}: {name} names no setting of config/default.toml")


def check_memory(p, where, limit, request, env, errors):
    if request is not None and request != limit:
        errors.append(f"{where}: memory request {request} != limit {limit}")
    server = p.config["server"]
    body = int(env.get("MOCAPDB__SERVER__BODY_LIMIT_BYTES", server["body_limit_bytes"]))
    slots = int(env.get("MOCAPDB__SERVER__MAX_HEAVY_REQUESTS", server["max_heavy_requests"]))
    budget = int(env.get("MOCAPDB__SERVER__MAX_REQUEST_MEMORY_BYTES",
                         server["max_request_memory_bytes"]))
    if slots == 0 or budget == 0:
        errors.append(f"{where}: set MAX_HEAVY_REQUESTS and MAX_REQUEST_MEMORY_BYTES explicitly "
                      "(derived, they follow the node where the cgroup cannot be read)")
        return
    if budget < 2 * body:
        errors.append(f"{where}: max_request_memory_bytes {budget} < 2 x body_limit_bytes {body}"
                      " (the service refuses to start)")
    if slots * budget > limit // 2:
        errors.append(f"{where}: {slots} heavy slots x {budget} B = {slots * budget} B is more "
                      f"than half the memory limit {limit} B (the rest is the resident store)")


def container_env(c):
    return {e["name"]: e for e in c.get("env", [])}


def check_token_ref(p, where, env, errors):
    tok = env.get("MOCAPDB__AUTH__TOKENS")
    if tok is None:
        errors.append(f"{where}: no MOCAPDB__AUTH__TOKENS")
        return
    ref = tok.get("valueFrom", {}).get("secretKeyRef")
    if "value" in tok or ref is None:
        errors.append(f"{where}: MOCAPDB__AUTH__TOKENS must come from a Secret, not a value")
        return
    secrets = {s["metadata"]["name"]: s for s in docs_of(p, "Secret")}
    s = secrets.get(ref.get("name"))
    keys = set((s or {}).get("stringData", {})) | set((s or {}).get("data", {}))
    if s is None or ref.get("key") not in keys:
        errors.append(f"{where}: secretKeyRef {ref} names no Secret key in deploy/kubernetes")


def allowed_hosts(env_value):
    return {h.strip().lower() for h in env_value.split(",") if h.strip()}


def check_statefulset(p, errors):
    sets = docs_of(p, "StatefulSet")
    if len(sets) != 1:
        errors.append(f"one StatefulSet expected, found {len(sets)}")
        return None
    st = sets[0]
    spec = st["spec"]
    where = f"statefulset/{st['metadata']['name']}"
    if spec.get("replicas") != 1:
        errors.append(f"{where}: replicas must be 1 (one process holds the sled store)")
    labels = spec["template"]["metadata"].get("labels", {})
    if any(labels.get(k) != v for k, v in spec["selector"]["matchLabels"].items()):
        errors.append(f"{where}: selector does not match the pod's labels")
    services = {s["metadata"]["name"]: s for s in docs_of(p, "Service")}
    gov = services.get(spec.get("serviceName"))
    if gov is None or gov["spec"].get("clusterIP") != "None":
        errors.append(f"{where}: serviceName {spec.get('serviceName')!r} is no headless Service")
    for name, s in services.items():
        if any(labels.get(k) != v for k, v in s["spec"].get("selector", {}).items()):
            errors.append(f"service/{name}: selector matches no label of the pod")
    c = next((c for c in spec["template"]["spec"]["containers"] if c["name"] == "mocapdb"), None)
    if c is None:
        errors.append(f"{where}: no container named mocapdb")
        return None
    ports = {pt.get("name") for pt in c.get("ports", [])}
    for probe, path in [("livenessProbe", "/healthz"), ("readinessProbe", "/readyz"),
                        ("startupProbe", "/healthz")]:
        get = c.get(probe, {}).get("httpGet", {})
        if get.get("path") != path or get.get("port") not in ports | {8080}:
            errors.append(f"{where}: {probe} must be GET {path} on the container's port")
    for name, s in services.items():
        for pt in s["spec"]["ports"]:
            if pt.get("targetPort") not in ports | {8080}:
                errors.append(f"service/{name}: targetPort {pt.get('targetPort')} is no port")
    claims = {t["metadata"]["name"] for t in spec.get("volumeClaimTemplates", [])}
    data = os.path.dirname(p.docker_env.get("MOCAPDB__STORE__PATH", "/data/store"))
    mounts = {m["name"]: m["mountPath"] for m in c.get("volumeMounts", [])}
    if not any(mounts.get(cl) == data for cl in claims):
        errors.append(f"{where}: no volumeClaimTemplate mounted at {data} (the store's folder)")
    env = container_env(c)
    check_token_ref(p, where, env, errors)
    check_env(p, where, env, errors)
    plain = {k: v.get("value") for k, v in env.items() if "value" in v}
    res = c.get("resources", {})
    try:
        limit = mem_bytes(res["limits"]["memory"])
        request = mem_bytes(res.get("requests", {}).get("memory", res["limits"]["memory"]))
        check_memory(p, where, limit, request, plain, errors)
    except (KeyError, ValueError) as e:
        errors.append(f"{where}: memory limit: {e}")
        limit = None
    return {"env": plain, "limit": limit}


def check_backup_script(where, script, hosts, errors):
    """A backup command: `mocapdb fetch-backup` (it sends the bearer token and checks the
    archive before it keeps it), from a host the service answers."""
    if "fetch-backup" not in script:
        errors.append(f"{where}: does not run `mocapdb fetch-backup`, which checks the archive"
                      " before it keeps it")
    if "--url" not in script or "--dir" not in script:
        errors.append(f"{where}: fetch-backup needs --url and --dir")
    for host in re.findall(r"https?://([A-Za-z0-9.-]+)", script):
        if host.lower() not in hosts:
            errors.append(f"{where}: {host} is not in server.allowed_hosts {sorted(hosts)}")


def check_cronjob(p, st, errors):
    jobs = docs_of(p, "CronJob")
    if len(jobs) != 1:
        errors.append(f"one backup CronJob expected, found {len(jobs)}")
        return
    cj = jobs[0]
    where = f"cronjob/{cj['metadata']['name']}"
    if cj["spec"].get("concurrencyPolicy") != "Forbid":
        errors.append(f"{where}: concurrencyPolicy must be Forbid (one backup at a time)")
    pod = cj["spec"]["jobTemplate"]["spec"]["template"]["spec"]
    c = pod["containers"][0]
    env = container_env(c)
    check_token_ref(p, where, env, errors)
    script = " ".join(c.get("command", []) + c.get("args", []))
    for k, v in env.items():
        # Kubernetes expands $(NAME) in command and args; a shell would expand $NAME.
        for ref in (f"$({k})", f"${k}"):
            script = script.replace(ref, str(v.get("value", ref)))
    hosts = allowed_hosts(st["env"].get("MOCAPDB__SERVER__ALLOWED_HOSTS", "")) if st else set()
    check_backup_script(where, script, hosts, errors)
    claims = {d["metadata"]["name"] for d in docs_of(p, "PersistentVolumeClaim")}
    vols = {v["name"]: v for v in pod.get("volumes", [])}
    for m in c.get("volumeMounts", []):
        claim = vols.get(m["name"], {}).get("persistentVolumeClaim", {}).get("claimName")
        if claim in claims and f"--dir {m['mountPath'].rstrip('/')}" in script:
            return
    errors.append(f"{where}: the archive is not written to a mounted PersistentVolumeClaim")


def check_kubernetes(p, errors):
    for path, docs in p.manifests.items():
        for d in docs:
            for v in K8S_VERSIONS:
                try:
                    kubernetes_validate.validate(d, v, strict=True)
                except kubernetes_validate.ValidationError as e:
                    where = ".".join(str(x) for x in e.path)
                    errors.append(f"{path}: {d.get('kind')}/{d.get('metadata', {}).get('name')}"
                                  f" against Kubernetes {v}: {where}: {e.message}")
                except (kubernetes_validate.SchemaNotFoundError,
                        kubernetes_validate.utils.SchemaNotFoundError) as e:
                    errors.append(f"{path}: {e.message}")
    st = check_statefulset(p, errors)
    check_cronjob(p, st, errors)
    return st


def check_compose(p, st, errors):
    try:
        c = PyCompose.from_yaml(p.compose_text)
        c.validate()
    except ValueError as e:
        errors.append(f"deploy/compose.yaml: {e}")
        return
    d = c.to_dict()
    services = d.get("services", {})
    svc = services.get("mocapdb")
    if svc is None:
        errors.append("deploy/compose.yaml: no service mocapdb")
        return
    where = "compose mocapdb"
    declared = set((d.get("volumes") or {}).keys())
    data = os.path.dirname(p.docker_env.get("MOCAPDB__STORE__PATH", "/data/store"))
    mounts = [v.split(":") if isinstance(v, str) else [v.get("source"), v.get("target")]
              for v in svc.get("volumes", [])]
    if not any(m[0] in declared and m[1] == data for m in mounts):
        errors.append(f"{where}: no declared named volume mounted at {data}")
    for s_name, s in services.items():
        for m in s.get("volumes", []):
            src = m.split(":")[0] if isinstance(m, str) else m.get("source")
            if not src.startswith((".", "/")) and src not in declared:
                errors.append(f"compose {s_name}: volume {src!r} is not declared")
    env = svc.get("environment") or {}
    if isinstance(env, list):
        env = dict(e.split("=", 1) for e in env)
    check_env(p, where, env, errors)
    if "MOCAPDB__AUTH__TOKENS" in env or not svc.get("env_file"):
        errors.append(f"{where}: the token must come from env_file, not environment")
    if not re.search(r"^MOCAPDB__AUTH__TOKENS=", p.env_example, re.M):
        errors.append("deploy/mocapdb.env.example: does not set MOCAPDB__AUTH__TOKENS")
    test = (svc.get("healthcheck") or {}).get("test", [])
    if test[:3] != ["CMD", "mocapdb", "healthcheck"]:
        errors.append(f"{where}: healthcheck must run `mocapdb healthcheck` (got {test})")
    limit = mem_bytes(svc["mem_limit"]) if "mem_limit" in svc else None
    if limit is None:
        errors.append(f"{where}: no mem_limit")
    else:
        check_memory(p, where, limit, None, env, errors)
    if st:
        if limit is not None and st["limit"] is not None and limit != st["limit"]:
            errors.append(f"{where}: mem_limit {limit} != the StatefulSet's {st['limit']}")
        for k, v in st["env"].items():
            if k != "MOCAPDB__SERVER__ALLOWED_HOSTS" and str(env.get(k)) != str(v):
                errors.append(f"{where}: {k}={env.get(k)!r}, the StatefulSet says {v!r}")
    backup = services.get("backup")
    if backup is None:
        errors.append("deploy/compose.yaml: no backup service")
        return
    script = " ".join(backup.get("entrypoint", []) + backup.get("command", [])).replace("$$", "$")
    hosts = allowed_hosts(env.get("MOCAPDB__SERVER__ALLOWED_HOSTS", ""))
    check_backup_script("compose backup", script, hosts, errors)
    if not backup.get("env_file"):
        errors.append("compose backup: the token must come from env_file")


def check(p):
    errors = []
    st = check_kubernetes(p, errors)
    check_compose(p, st, errors)
    return errors


def first(p, kind):
    return docs_of(p, kind)[0]


def pod_container(p):
    return first(p, "StatefulSet")["spec"]["template"]["spec"]["containers"][0]


def set_env(c, name, value):
    for e in c["env"]:
        if e["name"] == name:
            e.clear()
            e.update({"name": name, "value": value})


def breakages():
    """(what, how to break a copy of the project, text the error must contain)."""
    yield ("a port that is not a number",
           lambda p: pod_container(p)["ports"][0].update(containerPort="http8080"),
           "is not of type 'integer'")
    yield ("an unknown field (strict schemas)",
           lambda p: pod_container(p).update(livenessprobe={}), "livenessprobe")
    yield ("liveness on another path",
           lambda p: pod_container(p)["livenessProbe"]["httpGet"].update(path="/"), "livenessProbe")
    yield ("a literal token", lambda p: set_env(pod_container(p), "MOCAPDB__AUTH__TOKENS", "x"),
           "must come from a Secret")
    yield ("a setting that does not exist",
           lambda p: pod_container(p)["env"].append({"name": "MOCAPDB__SERVER__MAX_HEAVY", "value": "1"}),
           "names no setting")
    yield ("too little memory for the heavy slots",
           lambda p: pod_container(p)["resources"]["limits"].update(memory="1Gi"),
           "more than half the memory limit")
    yield ("two replicas", lambda p: first(p, "StatefulSet")["spec"].update(replicas=2),
           "replicas must be 1")
    yield ("a backup host the service does not answer",
           lambda p: first(p, "CronJob")["spec"]["jobTemplate"]["spec"]["template"]["spec"]
           ["containers"][0]["env"][1].update(value="http://mocapdb.other.svc:8080"),
           "not in server.allowed_hosts")
    yield ("a backup written outside its volume",
           lambda p: first(p, "CronJob")["spec"]["jobTemplate"]["spec"]["template"]["spec"]
           ["containers"][0]["volumeMounts"][0].update(mountPath="/srv"),
           "not written to a mounted PersistentVolumeClaim")
    yield ("a backup job that keeps an archive unchecked",
           lambda p: first(p, "CronJob")["spec"]["jobTemplate"]["spec"]["template"]["spec"]
           ["containers"][0].update(args=["-o", "/backups/mocapdb-x.tar", "--url", "--dir"]),
           "does not run `mocapdb fetch-backup`")
    yield ("a compose key that does not exist",
           lambda p: setattr(p, "compose_text", p.compose_text.replace("healthcheck:", "helthcheck:", 1)),
           "helthcheck")
    yield ("a compose volume not declared",
           lambda p: setattr(p, "compose_text", p.compose_text.replace("- mocapdb-data:/data", "- mocapdb-dat:/data")),
           "mocapdb-dat")
    yield ("compose settings unlike the StatefulSet's",
           lambda p: setattr(p, "compose_text", p.compose_text.replace('MAX_HEAVY_REQUESTS: "4"', 'MAX_HEAVY_REQUESTS: "8"')),
           "the StatefulSet says")


def self_test(p):
    """Every breakage must be caught; returns what was not."""
    missed = []
    for what, breaks, expect in breakages():
        q = copy.deepcopy(p)
        breaks(q)
        errors = check(q)
        if not any(expect in e for e in errors):
            missed.append(f"{what}: not caught (errors: {errors})")
    return missed


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    root = args[0] if args else os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
    p = Project(root)
    errors = check(p)
    for e in errors:
        print(f"deploy: {e}", file=sys.stderr)
    n = sum(len(d) for d in p.manifests.values())
    print(f"deploy: {n} Kubernetes objects valid against {', '.join(K8S_VERSIONS)} (strict); "
          f"compose.yaml valid; {len(errors)} problems")
    if "--no-self-test" not in sys.argv:
        missed = self_test(p)
        for m in missed:
            print(f"deploy self-test: {m}", file=sys.stderr)
        print(f"deploy self-test: {len(list(breakages())) - len(missed)} of "
              f"{len(list(breakages()))} breakages caught")
        errors += missed
    sys.exit(1 if errors else 0)


if __name__ == "__main__":
    main()
