//! The Python client's tests (`clients/python/tests`, unittest) against the `mocapdb` binary
//! cargo built, so `cargo test` (and CI) runs them (issue 14). They start one `mocapdb serve`
//! themselves (`MOCAPDB_BIN`); the package is found through `PYTHONPATH`, no install needed.
//! Without `python3` the test says so and skips, unless `MOCAPDB_PYTHON_TESTS=required`.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `python3` (or `$MOCAPDB_PYTHON`) when it runs and is at least 3.9.
fn python() -> Option<String> {
    let exe = std::env::var("MOCAPDB_PYTHON").unwrap_or_else(|_| "python3".into());
    let out = Command::new(&exe)
        .args([
            "-c",
            "import sys; sys.exit(0 if sys.version_info >= (3, 9) else 1)",
        ])
        .output()
        .ok()?;
    out.status.success().then_some(exe)
}

#[test]
fn python_client_tests_pass_against_the_served_binary() {
    let required = std::env::var("MOCAPDB_PYTHON_TESTS").is_ok_and(|v| v == "required");
    let Some(py) = python() else {
        assert!(
            !required,
            "MOCAPDB_PYTHON_TESTS=required but no python3 (3.9+) runs here"
        );
        eprintln!("skipping: no python3 (3.9+) on PATH; the Python client's tests did not run");
        return;
    };
    let t = Instant::now();
    let out = Command::new(&py)
        .current_dir(root())
        .args([
            "-m",
            "unittest",
            "discover",
            "-s",
            "clients/python/tests",
            "-t",
            "clients/python/tests",
            "-v",
        ])
        .env("MOCAPDB_BIN", env!("CARGO_BIN_EXE_mocapdb"))
        .env("PYTHONPATH", root().join("clients/python"))
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .expect("running python3 -m unittest");
    let took = t.elapsed();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}");
    // unittest reports on stderr.
    println!("{stderr}");
    println!("python client tests: {:.1} s", took.as_secs_f64());
    assert!(
        out.status.success(),
        "the Python client's tests failed ({})",
        out.status
    );
    // Every test ran: none skipped for want of the binary (MOCAPDB_BIN is set here).
    assert!(
        !stderr.contains("MOCAPDB_BIN is not set"),
        "the Python tests did not find the binary"
    );
    let ran: usize = stderr
        .lines()
        .find_map(|l| l.strip_prefix("Ran ")?.split(' ').next()?.parse().ok())
        .expect("no unittest summary in the output");
    assert!(ran >= 20, "only {ran} Python tests ran");
}
