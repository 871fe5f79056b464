//! The command line as a program, and where its code lives: the library names no `anyhow` and
//! holds no benchmark code (`src/cli/bench/`), and `search` does not use `augment`.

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
