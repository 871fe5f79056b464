//! ARCHITECTURE.md's invariants, checked against the source tree: which crates each room may
//! name, which rooms may depend on which, and how large a file may grow. A rule broken here is
//! either a mistake in the change or a rule ARCHITECTURE.md must now state differently.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Rooms of the pure core: no I/O beyond the file boundaries below, no async, no JSON, and
/// nothing of the rooms built on them.
const CORE: &[&str] = &[
    "take",
    "formats",
    "profile",
    "skeleton",
    "pose",
    "framing",
    "model",
    "calibration",
    "estimate",
    "codec",
    "signature",
    "augment",
    "hash",
    "fill",
];

/// The estimation core in layers (ARCHITECTURE.md, "The estimation core in layers"): what a
/// take describes as a body, the model trained on bodies, and inference with a model. A room
/// may name the rooms of its own layer and of the layers before it, never one after.
const BODY: &[&str] = &["take", "profile", "pose", "skeleton"];
/// The model: training, the tree, the maps.
const MODEL: &[&str] = &["model"];
/// Inference with a model, in order: a room may name the rooms before it, never one after
/// (calibration applies estimation; filling applies both).
const INFERENCE: &[&str] = &["estimate", "calibration", "fill"];

/// Rooms the core must not reach: the index, the store and what drives them.
const ABOVE_CORE: &[&str] = &[
    "store", "search", "ingest", "retrain", "original", "import", "http",
];

/// The core's file boundaries (ARCHITECTURE.md, "Pure core"): reading a take or a folder of
/// them, finding an AMC's ASF beside it, reading a profile file, saving and loading a model.
const CORE_FILE_BOUNDARIES: &[&str] = &[
    "src/formats/mod.rs",
    "src/formats/asf_amc.rs",
    "src/profile/file.rs",
    "src/model/artifact.rs",
];

/// Most lines a source file has unless ARCHITECTURE.md says why it has more.
const MAX_FILE_LINES: usize = 1_000;
/// Most lines a function (outside test modules) has unless ARCHITECTURE.md says why.
const MAX_FN_LINES: usize = 120;

struct Source {
    /// Relative to the crate root, with `/` separators.
    path: String,
    /// The file with its comments removed (line and block comments; strings are kept, which
    /// is conservative: a crate named in a string counts as named).
    code: String,
    lines: usize,
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            walk(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

fn strip_comments(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let b = s.as_bytes();
    let (mut i, mut depth) = (0, 0usize);
    while i < b.len() {
        if depth > 0 {
            if b[i..].starts_with(b"*/") {
                depth -= 1;
                i += 2;
            } else if b[i..].starts_with(b"/*") {
                depth += 1;
                i += 2;
            } else {
                if b[i] == b'\n' {
                    out.push('\n');
                }
                i += 1;
            }
        } else if b[i..].starts_with(b"//") {
            while i < b.len() && b[i] != b'\n' {
                i += 1;
            }
        } else if b[i..].starts_with(b"/*") {
            depth = 1;
            i += 2;
        } else {
            let ch = s[i..].chars().next().unwrap();
            out.push(ch);
            i += ch.len_utf8();
        }
    }
    out
}

fn sources(under: &[&str]) -> Vec<Source> {
    let mut files = Vec::new();
    for d in under {
        walk(&root().join(d), &mut files);
    }
    files.sort();
    files
        .into_iter()
        .map(|p| {
            let text = std::fs::read_to_string(&p).unwrap();
            Source {
                path: p
                    .strip_prefix(root())
                    .unwrap()
                    .to_string_lossy()
                    .replace('\\', "/"),
                code: strip_comments(&text),
                lines: text.lines().count(),
            }
        })
        .collect()
}

/// The top-level room of a library source: `src/codec/encode.rs` is in `codec`.
fn room(path: &str) -> &str {
    let rest = path.strip_prefix("src/").unwrap_or(path);
    let first = rest.split('/').next().unwrap();
    first.strip_suffix(".rs").unwrap_or(first)
}

/// Whether `code` names the crate or module path `name` as a path root (`name::` not preceded
/// by an identifier character or `::`, so `crate::name::` and `my_name::` do not count).
fn names_path(code: &str, name: &str) -> bool {
    let pat = format!("{name}::");
    code.match_indices(&pat).any(|(i, _)| {
        let before = &code[..i];
        !before.ends_with("::")
            && !before
                .chars()
                .next_back()
                .is_some_and(|c| c.is_alphanumeric() || c == '_')
    })
}

/// A room's place in the layers (`BODY` rooms share one, then `MODEL`, then each `INFERENCE`
/// room its own); `None` for rooms outside them.
fn rank(room: &str) -> Option<usize> {
    if BODY.contains(&room) {
        Some(0)
    } else if MODEL.contains(&room) {
        Some(1)
    } else {
        INFERENCE.iter().position(|r| *r == room).map(|i| 2 + i)
    }
}

/// The crate's top-level modules a source names, with the path that names each: `crate::` and
/// `mocapdb::` paths (each name of a `crate::{a, b::c}` group), and `super::` chains that climb
/// out of the file's room (as many as the file is deep; a chain from a test module inside it
/// may climb one more, so any that reaches a room other than the file's own counts).
fn named_modules(path: &str, code: &str) -> Vec<(String, String)> {
    let ident = |s: &str| -> String {
        s.trim_start()
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect()
    };
    let shown = |s: &str| -> String {
        s.chars()
            .take_while(|c| !matches!(c, ';' | '\n' | '(' | ')' | ','))
            .take(80)
            .collect::<String>()
            .trim_end()
            .to_string()
    };
    // Module depth of the file: `src/estimate.rs` and `src/model/mod.rs` 1, `src/model/tree.rs` 2.
    let depth =
        path.trim_start_matches("src/").split('/').count() - usize::from(path.ends_with("/mod.rs"));
    let mut out = Vec::new();
    for root in ["crate::", "mocapdb::", "super::"] {
        for (i, _) in code.match_indices(root) {
            let before = &code[..i];
            if before.ends_with("::")
                || before
                    .chars()
                    .next_back()
                    .is_some_and(|c| c.is_alphanumeric() || c == '_')
            {
                continue;
            }
            let mut rest = &code[i + root.len()..];
            if root == "super::" {
                let mut up = 1;
                while let Some(r) = rest.trim_start().strip_prefix("super::") {
                    rest = r;
                    up += 1;
                }
                if up < depth {
                    continue;
                }
            }
            let prefix = &code[i..code.len() - rest.len()];
            let names = match rest.trim_start().strip_prefix('{') {
                None => vec![(ident(rest), shown(&code[i..]))],
                Some(group) => {
                    // The group's top-level items: commas at brace depth 0, up to its `}`.
                    let (mut level, mut start, mut items) = (0usize, 0, Vec::new());
                    for (j, c) in group.char_indices() {
                        match c {
                            '{' => level += 1,
                            '}' if level == 0 => {
                                items.push(ident(&group[start..j]));
                                break;
                            }
                            '}' => level -= 1,
                            ',' if level == 0 => {
                                items.push(ident(&group[start..j]));
                                start = j + 1;
                            }
                            _ => {}
                        }
                    }
                    items
                        .into_iter()
                        .map(|n| {
                            let p = format!("{prefix}{{{n}, ..}}");
                            (n, p)
                        })
                        .collect()
                }
            };
            out.extend(
                names
                    .into_iter()
                    .filter(|(n, _)| !n.is_empty() && n != "self"),
            );
        }
    }
    out
}

fn is_binary(path: &str) -> bool {
    path == "src/main.rs" || path.starts_with("src/cli/")
}

fn offenders(srcs: &[Source], allowed: impl Fn(&str) -> bool, crates: &[&str]) -> Vec<String> {
    let mut bad = Vec::new();
    for s in srcs {
        if allowed(&s.path) {
            continue;
        }
        for c in crates {
            if names_path(&s.code, c) || s.code.contains(&format!("use {c};")) {
                bad.push(format!("{} names {c}", s.path));
            }
        }
    }
    bad
}

#[test]
fn only_the_store_knows_sled() {
    let srcs = sources(&["src", "migrations"]);
    let bad = offenders(
        &srcs,
        |p| p.starts_with("src/store/") || p.starts_with("migrations/"),
        &["sled"],
    );
    assert!(
        bad.is_empty(),
        "sled outside src/store and migrations: {bad:#?}"
    );
}

#[test]
fn only_the_service_knows_axum_and_async() {
    let srcs = sources(&["src"]);
    // The binary starts the runtime (`mocapdb serve`); the library's async lives in `http`.
    let bad = offenders(
        &srcs,
        |p| p.starts_with("src/http/") || is_binary(p),
        &["axum", "tower", "tower_http", "hyper", "tokio"],
    );
    assert!(
        bad.is_empty(),
        "the service's crates outside src/http: {bad:#?}"
    );
}

#[test]
fn the_pure_core_does_no_io_no_json_and_reaches_nothing_above_it() {
    let srcs: Vec<Source> = sources(&["src"])
        .into_iter()
        .filter(|s| CORE.contains(&room(&s.path)))
        .collect();
    assert!(
        srcs.len() >= CORE.len(),
        "every core room has a source: {}",
        srcs.len()
    );
    let mut bad = offenders(
        &srcs,
        |_| false,
        &["serde_json", "tokio", "reqwest", "anyhow"],
    );
    for s in &srcs {
        if !CORE_FILE_BOUNDARIES.contains(&s.path.as_str())
            && (s.code.contains("std::fs")
                || names_path(&s.code, "fs")
                || s.code.contains("std::net"))
        {
            bad.push(format!("{} does file or network I/O", s.path));
        }
        for up in ABOVE_CORE {
            if s.code.contains(&format!("crate::{up}::"))
                || s.code.contains(&format!("crate::{up};"))
                || s.code.contains(&format!("crate::{{{up}"))
            {
                bad.push(format!("{} ({}) reaches {up}", s.path, room(&s.path)));
            }
        }
    }
    assert!(bad.is_empty(), "{bad:#?}");
}

#[test]
fn estimation_core_is_layered() {
    let srcs: Vec<Source> = sources(&["src"])
        .into_iter()
        .filter(|s| rank(room(&s.path)).is_some())
        .collect();
    // Every room of the layers has a source, except `fill` while it is being written: the rule
    // checks the files that exist.
    for r in BODY.iter().chain(MODEL).chain(INFERENCE) {
        assert!(
            *r == "fill" || srcs.iter().any(|s| room(&s.path) == *r),
            "the layered room {r} has no source"
        );
    }
    let mut bad = Vec::new();
    for s in &srcs {
        let own = room(&s.path);
        let mine = rank(own).expect("filtered");
        for (name, path) in named_modules(&s.path, &s.code) {
            if name != own && rank(&name).is_some_and(|theirs| theirs > mine) {
                bad.push(format!(
                    "{} ({own}) names {path}: {name} is in a layer above (body -> model -> \
                     inference: {})",
                    s.path,
                    INFERENCE.join(" -> ")
                ));
            }
        }
    }
    assert!(bad.is_empty(), "{bad:#?}");
}

#[test]
fn nothing_in_the_library_reaches_into_the_service() {
    let bad: Vec<String> = sources(&["src"])
        .into_iter()
        .filter(|s| room(&s.path) != "http" && !is_binary(&s.path) && s.path != "src/lib.rs")
        .filter(|s| s.code.contains("crate::http"))
        .map(|s| s.path)
        .collect();
    assert!(bad.is_empty(), "library rooms using crate::http: {bad:#?}");
}

/// An ARCHITECTURE.md section's `- `item`: why` lines.
fn listed(heading: &str) -> BTreeMap<String, String> {
    let doc = std::fs::read_to_string(root().join("ARCHITECTURE.md")).unwrap();
    let section = doc
        .split("\n## ")
        .find(|s| s.starts_with(heading))
        .unwrap_or_else(|| panic!("ARCHITECTURE.md has a '{heading}' section"));
    section
        .lines()
        .filter_map(|l| {
            let l = l.strip_prefix("- `")?;
            let (path, why) = l.split_once("`:")?;
            Some((path.to_string(), why.trim().to_string()))
        })
        .collect()
}

#[test]
fn a_file_over_a_thousand_lines_is_listed_with_its_reason_and_the_list_is_current() {
    let listed = listed("Files over 1,000 lines");
    let srcs = sources(&["src"]);
    let mut bad = Vec::new();
    for s in &srcs {
        match (s.lines > MAX_FILE_LINES, listed.get(&s.path)) {
            (true, None) => bad.push(format!(
                "{} has {} lines: split it, or say why in ARCHITECTURE.md",
                s.path, s.lines
            )),
            (true, Some(why)) if why.len() < 20 => bad.push(format!(
                "{}: the reason given is too short: {why:?}",
                s.path
            )),
            (false, Some(_)) => bad.push(format!(
                "{} is listed as large but has {} lines: take it off the list",
                s.path, s.lines
            )),
            _ => {}
        }
    }
    for path in listed.keys() {
        if !srcs.iter().any(|s| &s.path == path) {
            bad.push(format!("{path} is listed but does not exist"));
        }
    }
    assert!(bad.is_empty(), "{bad:#?}");
}

/// The functions of a source (comments stripped, so line numbers hold) outside its test
/// module, as `(name, lines)`: from the `fn` line to the `}` at the same indentation, as
/// rustfmt writes them (declarations without a body are skipped). The test module is the first
/// `#[cfg(test)]` inline `mod … {`; a `#[cfg(test)] mod support;` line is not.
fn functions(code: &str) -> Vec<(String, usize)> {
    let lines: Vec<&str> = code.lines().collect();
    let end = lines
        .windows(2)
        .position(|w| {
            w[0].trim() == "#[cfg(test)]"
                && w[1].starts_with("mod ")
                && w[1].trim_end().ends_with('{')
        })
        .unwrap_or(lines.len());
    let mut out = Vec::new();
    for (i, l) in lines[..end].iter().enumerate() {
        let t = l.trim_start();
        let indent = &l[..l.len() - t.len()];
        let mut rest = t;
        for q in [
            "pub(crate) ",
            "pub(super) ",
            "pub ",
            "const ",
            "async ",
            "unsafe ",
        ] {
            rest = rest.strip_prefix(q).unwrap_or(rest);
        }
        let Some(sig) = rest.strip_prefix("fn ") else {
            continue;
        };
        let name: String = sig
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect();
        let close = format!("{indent}}}");
        let mut j = i;
        let mut body = false;
        while j < end {
            let lj = lines[j].trim_end();
            if lj.ends_with('{') || lj.contains("{}") {
                body = true;
            }
            if !body && lj.ends_with(';') {
                break;
            }
            if body && (lj == close || (j == i && lj.ends_with('}'))) {
                out.push((name.clone(), j - i + 1));
                break;
            }
            j += 1;
        }
    }
    out
}

#[test]
fn a_function_over_120_lines_is_listed_with_its_reason_and_the_list_is_current() {
    let listed = listed("Functions over 120 lines");
    let mut seen = BTreeMap::new();
    let mut bad = Vec::new();
    for s in sources(&["src"]) {
        for (name, n) in functions(&s.code) {
            let key = format!("{}::{name}", s.path);
            let long = n > MAX_FN_LINES;
            if long {
                seen.insert(key.clone(), n);
            }
            match (long, listed.get(&key)) {
                (true, None) => bad.push(format!(
                    "{key} has {n} lines: split it, or say why in ARCHITECTURE.md"
                )),
                (true, Some(why)) if why.len() < 20 => {
                    bad.push(format!("{key}: the reason given is too short: {why:?}"))
                }
                _ => {}
            }
        }
    }
    for key in listed.keys() {
        if !seen.contains_key(key) {
            bad.push(format!(
                "{key} is listed as long but is not (or is gone): take it off the list"
            ));
        }
    }
    assert!(bad.is_empty(), "{bad:#?}");
}

#[test]
fn the_checks_see_what_they_check() {
    let code = "#[cfg(test)]\nmod support;\npub fn a() {\n    x();\n}\n\nfn decl();\n    pub(crate) async fn b(\n        y: u8,\n    ) -> u8 {\n        y\n    }\nfn c() {}\n#[cfg(test)]\nmod tests {\n    fn t() {\n    }\n}\n";
    assert_eq!(
        functions(code),
        vec![("a".into(), 3), ("b".into(), 5), ("c".into(), 1)]
    );
    // The helpers themselves: a rule that matched nothing would pass for the wrong reason.
    assert!(names_path("let db = sled::open(p);", "sled"));
    assert!(!names_path(
        "let x = crate::sled::y; let my_sled::z;",
        "sled"
    ));
    assert_eq!(
        strip_comments("a // sled::x\nb /* sled:: /* nested */ */ c"),
        "a \nb  c"
    );
    let named = |path, code| {
        named_modules(path, code)
            .into_iter()
            .map(|(n, _)| n)
            .collect::<Vec<_>>()
    };
    assert_eq!(
        named(
            "src/model/tree.rs",
            "use crate::{model::{self, X}, take::Take};\nlet a = super::super::calibration::c;\n\
             b = super::linalg::d; e = my_crate::fill::f; mocapdb::estimate::g"
        ),
        vec!["model", "take", "estimate", "calibration"]
    );
    assert_eq!(
        named("src/estimate.rs", "use super::*; super::fill::x"),
        vec!["fill"]
    );
    assert_eq!(rank("profile"), Some(0));
    assert!(rank("model") < rank("estimate") && rank("estimate") < rank("calibration"));
    assert_eq!(rank("codec"), None);
    assert_eq!(room("src/codec/encode.rs"), "codec");
    assert_eq!(room("src/take.rs"), "take");
    let store = sources(&["src/store"]);
    assert!(store.iter().any(|s| names_path(&s.code, "sled")));
}

/// The test files are not found by Cargo (`autotests = false`): one neither a `[[test]]` of
/// `Cargo.toml` nor a module of `tests/suite.rs` would never run.
#[test]
fn every_test_file_is_run() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let manifest = std::fs::read_to_string(root.join("Cargo.toml")).unwrap();
    let suite = std::fs::read_to_string(root.join("tests/suite.rs")).unwrap();
    let mut missing = Vec::new();
    for e in std::fs::read_dir(root.join("tests")).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        // `tests/common/` is not a test module: the helpers every module includes itself.
        let (target, module) = if p.is_dir() && p.join("mod.rs").exists() && name != "common" {
            (format!("tests/{name}/mod.rs"), format!("{name}/mod.rs"))
        } else if p.is_dir() && p.join("main.rs").exists() {
            (format!("tests/{name}/main.rs"), format!("{name}/main.rs"))
        } else if name.ends_with(".rs") && name != "suite.rs" {
            (format!("tests/{name}"), name.clone())
        } else {
            continue;
        };
        let listed = suite.contains(&format!("#[path = \"{module}\"]"))
            || manifest.contains(&format!("path = \"{target}\""));
        if !listed {
            missing.push(target);
        }
    }
    assert!(
        missing.is_empty(),
        "never run: {missing:?}; add each to tests/suite.rs or as a [[test]] in Cargo.toml"
    );
}
