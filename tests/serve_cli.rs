//! `mocapdb serve` and `mocapdb healthcheck` as processes: bootstrap on a fresh folder,
//! refuse an exposed bind without a token, stop cleanly on SIGTERM; logs as text or JSON lines.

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
) -> (
    Child,
    String,
    std::sync::Arc<std::sync::Mutex<Vec<String>>>,
) {
    let model = dir.join("model.bin");
    std::fs::copy(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/model-v2.bin"),
        &model,
    )
    .unwrap();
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
            panic!("server exited before listening: {:?}", lines.lock().unwrap());
        };
        if let Some(rest) = line.strip_prefix("mocapdb listening on http://") {
            break rest.trim().to_string();
        }
    };
    std::thread::spawn(move || for _ in out {});
    (child, addr, lines)
}

/// `GET path` over a plain connection: the status line and the `x-request-id` header.
fn get_request_id(addr: &str, path: &str) -> (String, String) {
    use std::io::{Read, Write};
    let mut c = std::net::TcpStream::connect(addr).unwrap();
    write!(
        c,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut answer = String::new();
    c.read_to_string(&mut answer).unwrap();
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
    panic!(
        "no log line mentions {needle}: {:?}",
        lines.lock().unwrap()
    );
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
    assert!(serde_json::from_str::<serde_json::Value>(line).is_err(), "{line}");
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
    assert!(err.contains("log.format") && err.contains("\"json\""), "{err}");
}
