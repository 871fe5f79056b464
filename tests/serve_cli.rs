//! `mocapdb serve` and `mocapdb healthcheck` as processes: bootstrap on a fresh folder,
//! refuse an exposed bind without a token, stop cleanly on SIGTERM; logs as text or JSON lines.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_mocapdb"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

/// Starts the server on an ephemeral port; returns the child and its address.
fn start(dir: &std::path::Path) -> (Child, String) {
    let mut child = bin()
        .args(["serve", "--bind", "127.0.0.1:0", "--store"])
        .arg(dir.join("store"))
        .arg("--model")
        .arg(dir.join("model.bin"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let out = child.stdout.take().unwrap();
    let mut lines = BufReader::new(out).lines();
    let addr = loop {
        let line = lines
            .next()
            .expect("server exited before listening")
            .unwrap();
        if let Some(rest) = line.strip_prefix("mocapdb listening on http://") {
            break rest.trim().to_string();
        }
    };
    // Keep draining stdout so the server never writes into a closed pipe.
    std::thread::spawn(move || for _ in lines {});
    (child, addr)
}

#[test]
fn first_start_bootstraps_a_model_and_answers_healthcheck_then_stops_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let (mut child, addr) = start(dir.path());
    assert!(
        dir.path().join("model.bin").exists(),
        "bootstrap saved the model"
    );
    let ok = bin()
        .args(["healthcheck", "--addr", &addr])
        .output()
        .unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let status = child.wait().unwrap();
    assert!(status.success(), "graceful shutdown exits 0, got {status}");
    let down = bin()
        .args(["healthcheck", "--addr", &addr, "--timeout-secs", "1"])
        .output()
        .unwrap();
    assert!(!down.status.success());
    // Second start reuses the model (no retraining: the file is not rewritten).
    let before = std::fs::metadata(dir.path().join("model.bin"))
        .unwrap()
        .modified()
        .unwrap();
    let (mut child, _) = start(dir.path());
    let after = std::fs::metadata(dir.path().join("model.bin"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(before, after);
    child.kill().unwrap();
    let _ = child.wait();
}

#[test]
fn an_exposed_bind_without_a_token_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = bin()
        .args(["serve", "--bind", "0.0.0.0:0", "--model"])
        .arg(dir.path().join("m.bin"))
        .arg("--store")
        .arg(dir.path().join("s"))
        .env_remove("MOCAPDB__AUTH__TOKENS")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("refusing") && err.contains("token"), "{err}");
}

/// Starts `mocapdb serve` on a copy of the fixture model with no bootstrap (an empty store:
/// quick), with `env`; returns the child, its address and its stderr's lines as they come.
fn start_logging(
    dir: &std::path::Path,
    env: &[(&str, &str)],
) -> (Child, String, std::sync::Arc<std::sync::Mutex<Vec<String>>>) {
    let model = dir.join("model.bin");
    if !model.exists() {
        std::fs::copy(common::root().join("tests/fixtures/model-v2.bin"), &model).unwrap();
    }
    let mut cmd = bin();
    cmd.args(["serve", "--bind", "127.0.0.1:0", "--store"])
        .arg(dir.join("store"))
        .arg("--model")
        .arg(&model)
        .env("MOCAPDB__MODEL__BOOTSTRAP_FROM", "")
        .env("MOCAPDB__MODEL__BOOTSTRAP_MORE", "")
        .env_remove("RUST_LOG")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().unwrap();
    let lines = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let sink = lines.clone();
    let err = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for l in BufReader::new(err).lines().map_while(Result::ok) {
            sink.lock().unwrap().push(l);
        }
    });
    let mut out = BufReader::new(child.stdout.take().unwrap()).lines();
    let addr = loop {
        let Some(Ok(line)) = out.next() else {
            panic!(
                "server exited before listening: {:?}",
                lines.lock().unwrap()
            );
        };
        if let Some(rest) = line.strip_prefix("mocapdb listening on http://") {
            break rest.trim().to_string();
        }
    };
    std::thread::spawn(move || for _ in out {});
    (child, addr, lines)
}

/// `method path` with `body` over a plain connection: the whole answer, head and body.
fn http(addr: &str, method: &str, path: &str, body: &[u8]) -> String {
    use std::io::{Read, Write};
    let mut c = std::net::TcpStream::connect(addr).unwrap();
    write!(
        c,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    )
    .unwrap();
    c.write_all(body).unwrap();
    let mut answer = Vec::new();
    c.read_to_end(&mut answer).unwrap();
    String::from_utf8_lossy(&answer).into_owned()
}

/// `GET path` over a plain connection: the status line and the `x-request-id` header.
fn get_request_id(addr: &str, path: &str) -> (String, String) {
    let answer = http(addr, "GET", path, b"");
    let status = answer.lines().next().unwrap_or_default().to_string();
    let id = answer
        .lines()
        .find_map(|l| {
            let (k, v) = l.split_once(':')?;
            k.eq_ignore_ascii_case("x-request-id")
                .then(|| v.trim().to_string())
        })
        .unwrap_or_else(|| panic!("no x-request-id in {answer}"));
    (status, id)
}

/// The logged lines once one mentions `needle` (the access-log line is written as the answer
/// goes out, so it may trail the answer by a moment).
fn lines_with(lines: &std::sync::Mutex<Vec<String>>, needle: &str) -> Vec<String> {
    for _ in 0..200 {
        let got = lines.lock().unwrap().clone();
        if got.iter().any(|l| l.contains(needle)) {
            return got;
        }
        std::thread::sleep(std::time::Duration::from_millis(25));
    }
    panic!("no log line mentions {needle}: {:?}", lines.lock().unwrap());
}

#[test]
fn json_logs_are_one_object_a_line_and_a_request_s_lines_carry_its_request_id() {
    let dir = tempfile::tempdir().unwrap();
    let (mut child, addr, lines) = start_logging(dir.path(), &[("MOCAPDB__LOG__FORMAT", "json")]);
    let (status, id) = get_request_id(&addr, "/v1/takes/4242");
    assert!(status.contains(" 404 "), "{status}");
    let (ok, other) = get_request_id(&addr, "/v1/model");
    assert!(ok.contains(" 200 ") && other != id, "{ok} {other}");
    let got = lines_with(&lines, &other);
    let parsed: Vec<serde_json::Value> = got
        .iter()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect();
    assert!(parsed
        .iter()
        .all(|v| v["timestamp"].is_string() && v["level"].is_string()));
    let mine: Vec<&serde_json::Value> = parsed
        .iter()
        .filter(|v| v["span"]["request_id"] == id.as_str())
        .collect();
    let access = mine
        .iter()
        .find(|v| v["fields"]["status"] == 404)
        .unwrap_or_else(|| panic!("no access line of {id}: {got:?}"));
    assert_eq!(access["span"]["uri"], "/v1/takes/4242", "{access}");
    assert_eq!(access["level"], "INFO");
    // The other request's line carries the other id, not this one.
    assert!(parsed
        .iter()
        .any(|v| v["span"]["request_id"] == other.as_str() && v["fields"]["status"] == 200));
    child.kill().unwrap();
    let _ = child.wait();

    // The default stays text, with the id in the request's span.
    let dir = tempfile::tempdir().unwrap();
    let (mut child, addr, lines) = start_logging(dir.path(), &[]);
    let (_, id) = get_request_id(&addr, "/healthz");
    let got = lines_with(&lines, &id);
    let line = got.iter().find(|l| l.contains(&id)).unwrap();
    assert!(
        serde_json::from_str::<serde_json::Value>(line).is_err(),
        "{line}"
    );
    assert!(line.contains("status=200"), "{line}");
    child.kill().unwrap();
    let _ = child.wait();

    // A format it does not know is refused at start, naming the choices.
    let out = bin()
        .args(["serve", "--bind", "127.0.0.1:0", "--store"])
        .arg(dir.path().join("s2"))
        .env("MOCAPDB__LOG__FORMAT", "jsno")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("log.format") && err.contains("\"json\""),
        "{err}"
    );
}

/// Fills the file system holding `dir` to its last byte with a file; returns its path.
fn fill_disk(dir: &std::path::Path) -> std::path::PathBuf {
    use std::io::Write;
    let path = dir.join("filler");
    let mut f = std::fs::File::create(&path).unwrap();
    let chunk = vec![7u8; 4096];
    while f.write_all(&chunk).and_then(|_| f.flush()).is_ok() {}
    path
}

/// A start on a disk with nothing free fails with a message naming the folder and the free
/// bytes (status 1, no panic); with less free than `store.min_free_bytes` it serves reads and
/// refuses writes (507) until space is freed, then takes them with no restart. A real tmpfs
/// (sled's own open must fail: the simulated free-space probe cannot reach it); skipped where
/// this process may not mount one.
#[test]
fn a_start_on_a_full_disk_says_so_and_one_under_the_floor_serves_reads_only() {
    let Some(mount) = common::Mount::tmpfs(16 << 20) else {
        eprintln!("skipped: this process cannot mount a tmpfs (not root)");
        return;
    };
    let dir = mount.0.clone();
    let floor = [("MOCAPDB__STORE__MIN_FREE_BYTES", "1048576")];
    let (mut child, addr, _) = start_logging(&dir, &floor);
    let c3d = std::fs::read(common::root().join("data/sample/c3d/07_01.c3d")).unwrap();
    let up = http(&addr, "POST", "/v1/takes?name=walk&format=c3d", &c3d);
    assert!(up.starts_with("HTTP/1.1 201"), "{up}");
    assert!(Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap()
        .success());
    assert!(child.wait().unwrap().success());

    let filler = fill_disk(&dir);
    let store = dir.join("store");
    let mut full = bin()
        .args(["serve", "--bind", "127.0.0.1:0", "--store"])
        .arg(&store)
        .arg("--model")
        .arg(dir.join("model.bin"))
        .envs(floor)
        .env("MOCAPDB__MODEL__BOOTSTRAP_FROM", "")
        .env("MOCAPDB__MODEL__BOOTSTRAP_MORE", "")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let started = std::time::Instant::now();
    let status = loop {
        if let Some(s) = full.try_wait().unwrap() {
            break s;
        }
        if started.elapsed() > std::time::Duration::from_secs(30) {
            full.kill().unwrap();
            panic!("started on a disk with 0 bytes free (sled found room in its log)");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(&mut full.stderr.take().unwrap(), &mut err).unwrap();
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        err.contains(&format!("cannot open the store {}", store.display()))
            && err.contains(" bytes free")
            && err.contains("free space on that disk"),
        "{err}"
    );

    // 2 MiB freed, the floor at 4 MiB: reads are served, writes refused.
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(&filler)
        .unwrap();
    f.set_len(f.metadata().unwrap().len() - (2 << 20)).unwrap();
    drop(f); // an open file keeps its space after the unlink below
    let (mut child, addr, _) =
        start_logging(&dir, &[("MOCAPDB__STORE__MIN_FREE_BYTES", "4194304")]);
    let ready = http(&addr, "GET", "/readyz", b"");
    assert!(
        ready.starts_with("HTTP/1.1 200") && ready.contains(r#""status":"read_only""#),
        "{ready}"
    );
    let list = http(&addr, "GET", "/v1/takes", b"");
    assert!(list.contains(r#""name":"walk""#), "{list}");
    let frames = http(&addr, "GET", "/v1/takes/0/frames?to=3", b"");
    assert!(frames.starts_with("HTTP/1.1 200"), "{frames}");
    let refused = http(&addr, "POST", "/v1/takes?name=more&format=c3d", &c3d);
    assert!(
        refused.starts_with("HTTP/1.1 507") && refused.contains("insufficient_storage"),
        "{refused}"
    );
    // Space freed: the next upload is taken, no restart.
    std::fs::remove_file(&filler).unwrap();
    let up = http(&addr, "POST", "/v1/takes?name=more&format=c3d", &c3d);
    assert!(up.starts_with("HTTP/1.1 201"), "{up}");
    child.kill().unwrap();
    let _ = child.wait();
    drop(mount);
}
