//! `mocapdb serve` and `mocapdb healthcheck` as processes: bootstrap on a fresh folder,
//! refuse an exposed bind without a token, stop cleanly on SIGTERM.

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
