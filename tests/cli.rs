//! The command line as a program, and where its code lives: every command that prints exits
//! quietly (status 0, no panic) when its stdout is closed; `mocapdb fill` fills a gap made where
//! the truth is known; a `--unit` that makes the performer no human is refused unless
//! `--unit-force`; the library names no `anyhow` and holds no benchmark code
//! (`src/cli/bench/`), and `search` does not use `augment`.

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
    let filled = dir.path().join("07_01.filled.c3d").display().to_string();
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
        vec![
            "fill", "--model", &model, "--input", query, "--out", &filled,
        ],
        vec![
            "fill", "--model", &model, "--input", query, "--out", &filled, "--json",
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

/// `mocapdb fill` on a C3D with a gap made in a non-root marker where the truth is known: the
/// C3D it writes reads back with the gap filled near the truth and each filled sample's
/// expected error as its residual; `--json` lists the gap; other outputs are refused.
#[test]
fn fill_writes_a_c3d_that_reads_back_with_the_gap_filled() {
    use mocapdb::formats::{self, c3d};
    let dir = tempfile::tempdir().unwrap();
    let m = common::three_take_model();
    let model_path = dir.path().join("model.bin");
    mocapdb::model::artifact::save(&m, &model_path).unwrap();
    // 07_12, a walk the model never saw, with RELB blanked for 0.1 s.
    let truth = formats::load(&common::root().join("data/sample/c3d/07_12.c3d"))
        .unwrap()
        .select(&m.labels)
        .unwrap();
    let p = truth.point_index("RELB").unwrap();
    let (n, pts) = (truth.frames(), truth.points());
    let mut gappy = truth.clone();
    for fr in 150..162 {
        gappy.missing[fr * pts + p] = true;
    }
    let input = dir.path().join("gappy.c3d");
    std::fs::write(&input, c3d::write(&gappy)).unwrap();
    // `mocapdb fill` into `out` (a file of `dir`): its output, stdout as text.
    let fill = |out: &str, more: &[&str]| {
        let (model, input) = (model_path.display(), input.display());
        let (model, input, out) = (model.to_string(), input.to_string(), dir.path().join(out));
        let out = out.display().to_string();
        let mut args = vec!["fill", "--model", &model, "--input", &input, "--out", &out];
        args.extend(more);
        let run = mocapdb(&args).output().unwrap();
        let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
        let stderr = String::from_utf8_lossy(&run.stderr).into_owned();
        (run.status.success(), stdout, stderr)
    };
    let (ok, stdout, stderr) = fill("filled.c3d", &[]);
    assert!(ok, "{stderr}");
    assert!(
        stdout.contains("RELB frames 150..162") && stdout.contains("frames/s"),
        "{stdout}"
    );
    let bytes = std::fs::read(dir.path().join("filled.c3d")).unwrap();
    let filled = c3d::parse("filled", &bytes).unwrap();
    let residuals = c3d::residuals("filled", &bytes).unwrap();
    assert_eq!(
        (filled.frames(), filled.labels.clone()),
        (n, m.labels.clone())
    );
    let mut se = 0.0;
    for fr in 150..162 {
        assert!(!filled.is_missing(fr, p), "frame {fr}");
        let (a, b) = (filled.position(fr, p), truth.position(fr, p));
        se += (0..3).map(|k| (a[k] - b[k]).powi(2) as f64).sum::<f64>();
        assert!(
            residuals[fr * pts + p] > 0.0,
            "frame {fr}: an expected error"
        );
    }
    let rms = (se / 12.0).sqrt();
    assert!(rms < 10.0, "filled RMS {rms} mm");
    // Measured samples are kept, with residual 0.
    assert_eq!(filled.position(149, p), truth.position(149, p));
    assert_eq!(residuals[149 * pts + p], 0.0);

    let (ok, stdout, stderr) = fill("filled.csv", &["--json"]);
    assert!(ok, "{stderr}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let gap = v["gaps"]
        .as_array()
        .unwrap()
        .iter()
        .find(|g| g["marker"] == "RELB")
        .unwrap_or_else(|| panic!("{v}"));
    assert_eq!(
        (gap["start"].as_u64(), gap["frames"].as_u64()),
        (Some(150), Some(12))
    );
    assert!(gap["expected_mm"].as_f64().unwrap() > 0.0, "{gap}");
    // The 12 samples blanked and the 8 07_12 lacks.
    assert_eq!(v["filled_samples"], 20, "{v}");
    let csv = std::fs::read_to_string(dir.path().join("filled.csv")).unwrap();
    assert_eq!(csv.lines().count(), n + 1);

    let (ok, _, stderr) = fill("filled.bvh", &[]);
    assert!(!ok && stderr.contains(".c3d, .csv or .trc"), "{stderr}");
}

/// The bundled CMU BVH given as inches makes a 0.75 m performer: refused, naming the height and
/// the unit that fits; `--unit-force` takes it.
#[test]
fn an_implausible_unit_is_refused_naming_the_height_unless_forced() {
    let dir = tempfile::tempdir().unwrap();
    let out_model = dir.path().join("m.bin").display().to_string();
    let run = |extra: &[&str]| {
        let mut args = vec![
            "train",
            "--input",
            "data/sample/bvh/07_02.bvh",
            "--out",
            &out_model,
            "--unit",
            "inch",
        ];
        args.extend_from_slice(extra);
        mocapdb(&args).output().unwrap()
    };
    let out = run(&[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    for word in [
        "07_02.bvh",
        "0.75 m tall",
        "in cmu",
        "1.67 m",
        "--unit-force",
    ] {
        assert!(stderr.contains(word), "{word}: {stderr}");
    }
    assert!(!dir.path().join("m.bin").exists());
    let out = run(&["--unit-force"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("unit inch (given as inch"), "{stdout}");
    assert!(dir.path().join("m.bin").exists());
}
