//! The README's quick start (the block between `<!-- quickstart -->` and `<!-- /quickstart -->`)
//! run as written, line by line, by bash against a fresh service: a user can paste it.
//! Everything but `cargo install --path .`: the binary this build made is put on the `PATH`.

mod common;

/// The quick start's shell block.
fn quickstart() -> String {
    let readme =
        std::fs::read_to_string(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md"))
            .unwrap();
    let start = readme
        .find("<!-- quickstart -->")
        .expect("the README marks its quick start");
    let end = readme.find("<!-- /quickstart -->").expect("and its end");
    let block = &readme[start..end];
    let code = block
        .split_once("```sh\n")
        .and_then(|(_, rest)| rest.split_once("```"))
        .expect("a sh block")
        .0;
    code.to_string()
}

fn have(cmd: &str) -> bool {
    std::process::Command::new(cmd)
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn the_readme_quick_start_runs_as_written() {
    for cmd in ["bash", "curl", "python3"] {
        if !have(cmd) {
            eprintln!("skipped: the quick start needs {cmd}");
            return;
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let mut child = common::serve_process(dir.path(), &[]);
    let (addr, _) = common::listening(&mut child);
    let work = tempfile::tempdir().unwrap();
    // Run at the repository's root (the sample paths), writing into a scratch folder: the
    // block's output files are relative names, so they are written where it runs; copy the
    // sample so nothing lands in the repository.
    common::copy_dir(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample"),
        &work.path().join("data/sample"),
    );
    let bin = std::path::Path::new(env!("CARGO_BIN_EXE_mocapdb"))
        .parent()
        .unwrap()
        .to_path_buf();
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let script = format!("set -euo pipefail\n{}", quickstart());
    let out = std::process::Command::new("bash")
        .arg("-c")
        .arg(&script)
        .current_dir(work.path())
        .env("URL", format!("http://{addr}"))
        .env("PATH", path)
        .output()
        .unwrap();
    let _ = child.kill();
    let _ = child.wait();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "the quick start failed ({}):\nstdout:\n{stdout}\nstderr:\n{stderr}",
        out.status
    );
    // What the lines answered: both bodies, the upload in the marker body, the reduced C3D
    // estimated back to the full marker set, the BVH library stored (again: 200), a retrain.
    assert!(stdout.contains("\"canonical-humanoid\""), "{stdout}");
    assert!(stdout.contains("\"body\":\"cmu-41\""), "{stdout}");
    assert!(stdout.contains("\"hits\""), "{stdout}");
    for f in ["few.c3d", "full.c3d", "my-walk.trc", "07_02.csv"] {
        let n = std::fs::metadata(work.path().join(f)).map_or(0, |m| m.len());
        assert!(n > 0, "{f} was not written");
    }
    let full = mocapdb::formats::load(&work.path().join("full.c3d")).unwrap();
    let few = mocapdb::formats::load(&work.path().join("few.c3d")).unwrap();
    assert!(
        few.points() <= 12 && full.points() == 41,
        "{} -> {}",
        few.points(),
        full.points()
    );
    assert_eq!(
        stdout.matches("200 data/sample/bvh/").count(),
        5,
        "{stdout}"
    );
    assert_eq!(stdout.trim_end().lines().last(), Some("2"), "{stdout}");
    assert!(
        stdout.contains("\"body\":\"canonical-humanoid\",\"labels\""),
        "{stdout}"
    );
}
