//! The command line as a program, and where its code lives: every command that prints exits
//! quietly (status 0, no panic) when its stdout is closed; the library names no `anyhow` and
//! holds no benchmark code (`src/cli/bench/`), and `search` does not use `augment`.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

mod common;

/// Files under `src/` (outside `exempt`) whose text contains `word`.
fn files_naming(word: &str, under: &str, exempt: &[&str]) -> Vec<String> {
    let src = common::root().join("src");
    common::files_with_extension(&src.join(under), "rs")
        .into_iter()
        .filter_map(|p| {
            let rel = p.strip_prefix(&src).unwrap().to_string_lossy().into_owned();
            let text = std::fs::read_to_string(&p).unwrap();
            (!exempt.iter().any(|e| rel.starts_with(e)) && text.contains(word)).then_some(rel)
        })
        .collect()
}

#[test]
fn only_the_binary_uses_anyhow() {
    let lib = files_naming("anyhow", "", &["main.rs", "cli/"]);
    assert!(lib.is_empty(), "library files naming anyhow: {lib:?}");
    // The check itself sees the binary's use, so it would see the library's.
    assert!(!files_naming("anyhow", "cli", &[]).is_empty());
}

#[test]
fn search_does_not_use_augment_or_hold_benchmarks() {
    let uses = files_naming("augment", "search", &[]);
    assert!(uses.is_empty(), "search files naming augment: {uses:?}");
    assert!(!common::root().join("src/search/bench.rs").exists());
    assert!(!files_naming("augment", "cli/bench", &[]).is_empty());
}

/// `mocapdb` with `args`, run from the crate's root.
fn mocapdb(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_mocapdb"));
    c.current_dir(common::root()).args(args);
    c
}

/// Runs `cmd` with stdout a pipe whose reading end is already closed, so its first write
/// fails with a broken pipe; asserts it exits with status 0 and says nothing on stderr about it.
fn assert_quiet_on_closed_stdout(mut cmd: Command, what: &str) {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = cmd.stdout(writer).stderr(Stdio::piped()).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.contains("panicked")
            && !stderr.contains("Broken pipe")
            && !stderr.contains("error:"),
        "{what}: {stderr}"
    );
    assert_eq!(out.status.code(), Some(0), "{what}: {stderr}");
}

/// A model trained on the bundled BVH sample and an index of it, in `dir`.
fn model_and_index(dir: &Path) -> (String, String) {
    let model = dir.join("model.bin").display().to_string();
    let db = dir.join("db").display().to_string();
    let ok = |args: &[&str]| {
        let out = mocapdb(args).output().unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    ok(&["train", "--input", "data/sample/bvh", "--out", &model]);
    ok(&[
        "index",
        "--model",
        &model,
        "--db",
        &db,
        "--input",
        "data/sample/bvh",
    ]);
    (model, db)
}

/// Every command that prints, its output cut off before the first byte (`| head -0`): a
/// clean exit, no panic.
#[test]
fn commands_exit_quietly_when_their_stdout_is_closed() {
    let dir = tempfile::tempdir().unwrap();
    let (model, db) = model_and_index(dir.path());
    let out2 = dir.path().join("model2.bin").display().to_string();
    let query = "data/sample/bvh/07_01.bvh";
    let packed = dir.path().join("07_01.mcz").display().to_string();
    let unpacked = dir.path().join("07_01.c3d").display().to_string();
    let runs: Vec<Vec<&str>> = vec![
        vec![
            "compress", "--model", &model, "--input", query, "--out", &packed,
        ],
        vec![
            "compress",
            "--model",
            &model,
            "--input",
            query,
            "--out",
            &packed,
            "--entropy",
            "zstd",
            "--json",
        ],
        vec![
            "decompress",
            "--model",
            &model,
            "--input",
            &packed,
            "--out",
            &unpacked,
        ],
        vec!["train", "--input", "data/sample/bvh", "--out", &out2],
        vec![
            "train",
            "--input",
            "data/sample/bvh",
            "--out",
            &out2,
            "--json",
        ],
        vec!["inspect", &model],
        vec!["inspect", &model, "--json"],
        vec!["eval", "--model", &model, "--input", "data/sample/bvh"],
        vec![
            "eval",
            "--model",
            &model,
            "--input",
            "data/sample/bvh",
            "--json",
        ],
        vec!["index", "--db", &db, "--input", query],
        vec!["index", "--db", &db, "--input", query, "--json"],
        vec!["search", "--db", &db, "--query", query, "--to", "200"],
        vec![
            "search", "--db", &db, "--query", query, "--to", "200", "--json",
        ],
        vec!["model", "generations", "--store", &db],
        vec![
            "bench-estimate",
            "--model",
            &model,
            "--input",
            query,
            "--repeat",
            "1",
        ],
        vec![
            "bench-search",
            "--input",
            "data/sample/bvh",
            "--model",
            &model,
            "--queries",
            "4",
            "--dtw-queries",
            "1",
            "--no-variants",
        ],
    ];
    for args in &runs {
        assert_quiet_on_closed_stdout(mocapdb(args), &args.join(" "));
    }
}

/// `mocapdb search ... --json | head -1`: the first line is read, then the pipe is dropped
/// while the command may still be writing; it exits 0 without a panic either way.
#[test]
fn search_json_piped_into_head_reads_one_line_and_exits_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let (_, db) = model_and_index(dir.path());
    let mut child = mocapdb(&[
        "search",
        "--db",
        &db,
        "--query",
        "data/sample/bvh/07_01.bvh",
        "-k",
        "20",
        "--per-take",
        "0",
        "--json",
    ])
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    assert_eq!(first.trim(), "{");
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(out.status.code(), Some(0), "{stderr}");
}
