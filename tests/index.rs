//! The motion index: exact k-best search against a brute-force edit distance, store round
//! trips, schema versions and migration, model binding, and queries from real takes (bundled
//! sample; more with ../shared when present). The q-gram filter and the matcher are tested
//! against their references beside their code (`src/search/filter.rs`, `matcher.rs`).

use mocapdb::formats;
use mocapdb::model::{self, artifact, NoProgress, TrainConfig, TrainingSet};
use mocapdb::search::{Cost, Index, SearchParams};
use mocapdb::signature::{Level, Signature, SignatureParams, GAP};
use mocapdb::store::{self, IndexConfig, Store, StoreError, SCHEMA_VERSION};
use proptest::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

mod common;
use common::{copy_dir, meta, sig_of};

fn sample_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample")
}

/// A model trained once on the bundled C3D sample: its file bytes.
fn sample_model() -> &'static [u8] {
    static M: OnceLock<Vec<u8>> = OnceLock::new();
    M.get_or_init(|| {
        let files = formats::collect_inputs(&[sample_dir().join("c3d")]).unwrap();
        let takes: Vec<_> = files.iter().map(|p| formats::load(p).unwrap()).collect();
        let labels = model::default_marker_set(&takes);
        let set = TrainingSet::build(&takes, &labels).unwrap();
        let (m, _) = model::train(&set, &TrainConfig::default(), &NoProgress).unwrap();
        artifact::to_bytes(&m)
    })
}

/// Symbol strings: adjacent symbols distinct, as in a signature; an occasional gap.
fn symbols(alphabet: u32, len: std::ops::Range<usize>) -> impl Strategy<Value = Vec<u32>> {
    prop::collection::vec((0..alphabet, 0..30u32), len).prop_map(move |v| {
        let mut out: Vec<u32> = Vec::new();
        for (s, g) in v {
            let s = if g == 0 { GAP } else { s };
            if out.last() != Some(&s) {
                out.push(s);
            }
        }
        out
    })
}

/// Edit distances of `p` against the prefixes of `t` (`out[j]` for `t[..j]`), or with
/// `free_start` against every substring of `t` ending at `j` (the matcher's semi-global
/// distance): the brute-force oracle the index's search is checked against.
fn edit_dp(p: &[u32], t: &[u32], free_start: bool) -> Vec<u32> {
    let mut col: Vec<u32> = (0..=p.len() as u32).collect();
    let mut out = vec![p.len() as u32];
    for (j, &c) in t.iter().enumerate() {
        let mut diag = col[0];
        col[0] = if free_start { 0 } else { j as u32 + 1 };
        for i in 1..=p.len() {
            let v = (diag + u32::from(p[i - 1] != c || c == GAP))
                .min(col[i] + 1)
                .min(col[i - 1] + 1);
            diag = col[i];
            col[i] = v;
        }
        out.push(col[p.len()]);
    }
    out
}

/// A query: a substring of `text` with up to `edits` random edits, or unrelated symbols.
fn mutate(text: &[u32], start: usize, len: usize, edits: &[(u8, u32)]) -> Vec<u32> {
    let s = start.min(text.len());
    let mut q: Vec<u32> = text[s..(s + len).min(text.len())].to_vec();
    for &(kind, v) in edits {
        let at = (v as usize) % (q.len() + 1);
        match kind % 3 {
            0 if at < q.len() => q[at] = v % 7,
            1 => q.insert(at, v % 7),
            _ if at < q.len() => {
                q.remove(at);
            }
            _ => {}
        }
    }
    q
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// Signature runs tile the frames and keep adjacent symbols distinct, whatever the rule.
    #[test]
    fn signatures_tile_frames(
        frames in prop::collection::vec(prop::option::weighted(0.9, 0u32..5), 0..300),
        min_run in 1u32..6, max_gap in 0u32..8,
    ) {
        let s = Signature::build(&frames, &SignatureParams { min_run, max_gap, sticky_margin: None });
        let mut at = 0;
        for r in &s.runs {
            prop_assert_eq!(r.start, at);
            prop_assert!(r.end > r.start);
            at = r.end;
        }
        prop_assert_eq!(at as usize, frames.len());
        for w in s.runs.windows(2) {
            prop_assert_ne!(w[0].symbol, w[1].symbol);
        }
    }
}

fn one_level() -> IndexConfig {
    IndexConfig {
        q: 3,
        levels: vec![Level::Leaf],
        signature: SignatureParams::default(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// End to end through sled: with `e` fixed, the hits are exactly the takes whose best
    /// substring distance (brute force) is within `e`, at that distance, best first.
    #[test]
    fn search_is_exact_within_e(
        texts in prop::collection::vec(symbols(6, 5..80), 2..7),
        pick in 0usize..7, start in 0usize..80, len in 3usize..30,
        edits in prop::collection::vec((0u8..3, 0u32..1000), 0..4),
        e in 0u32..4,
    ) {
        let query = mutate(&texts[pick % texts.len()], start, len, &edits);
        prop_assume!(query.len() >= 2 && !query.contains(&GAP));
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path(), true).unwrap();
        let index = Index::bind(store, sample_model(), Some(&one_level())).unwrap();
        let mut ids = Vec::new();
        for (i, t) in texts.iter().enumerate() {
            let s = sig_of(t);
            ids.push(index.store().put_take_unflushed(&meta(&format!("t{i}"), s.frames()), &[s], None, None).unwrap());
        }
        let params = SearchParams {
            k: 100,
            max_distance: Some(e),
            widen: false,
            per_take: 1,
            cost: Cost::Unit,
            durations: false,
            level: 0,
            ..Default::default()
        };
        let res = index.search_signatures(&[sig_of(&query)], &params).unwrap();
        let mut want: Vec<(u32, u32)> = texts
            .iter()
            .zip(&ids)
            .filter_map(|(t, &id)| {
                let d = *edit_dp(&query, t, true)[1..].iter().min()?;
                (d <= e).then_some((d, id))
            })
            .collect();
        want.sort();
        let got: Vec<(u32, u32)> = res.hits.iter().map(|h| (h.distance, h.take)).collect();
        prop_assert_eq!(got, want);
        for h in &res.hits {
            let t = &texts[ids.iter().position(|&i| i == h.take).unwrap()];
            let run = h.runs.start as usize..h.runs.end as usize;
            prop_assert_eq!(*edit_dp(&query, &t[run.clone()], false).last().unwrap(), h.distance);
            prop_assert_eq!(h.frames.clone(), 4 * run.start as u32..4 * run.end as u32);
        }
    }
}

#[test]
fn exact_substring_is_found_at_distance_zero_with_its_frames() {
    let dir = tempfile::tempdir().unwrap();
    let index = Index::bind(
        Store::open(dir.path(), true).unwrap(),
        sample_model(),
        Some(&one_level()),
    )
    .unwrap();
    let a: Vec<u32> = (0..60).map(|i| 200 + i).collect();
    let b: Vec<u32> = (0..60).map(|i| 100 + i).collect();
    index
        .store()
        .put_take(&meta("a", 240), &[sig_of(&a)], None)
        .unwrap();
    let idb = index
        .store()
        .put_take(&meta("b", 240), &[sig_of(&b)], None)
        .unwrap();
    let q = sig_of(&b[20..32]);
    let res = index
        .search_signatures(
            &[q],
            &SearchParams {
                k: 1,
                ..Default::default()
            },
        )
        .unwrap();
    assert_eq!(res.hits.len(), 1);
    let h = &res.hits[0];
    assert_eq!((h.take, h.distance, h.runs.clone()), (idb, 0, 20..32));
    assert_eq!(h.frames, 80..128);
    assert_eq!(res.stats.rounds[0].1, 0);
}

#[test]
fn store_round_trips_replaces_and_deletes() {
    let dir = tempfile::tempdir().unwrap();
    let config = IndexConfig {
        q: 2,
        levels: vec![Level::Leaf, Level::Depth(4)],
        signature: SignatureParams::plain(),
    };
    let s = Store::open(dir.path(), true).unwrap();
    assert_eq!(s.bind(b"model one", Some(&config)).unwrap(), config);
    let sigs = vec![sig_of(&[1, 2, 3, 1, 2]), sig_of(&[7, 8, 7, 8, 9])];
    let m = meta("walk", 20);
    let blob = vec![42u8; 100_000];
    let id = s.put_take(&m, &sigs, Some(blob.clone())).unwrap();
    drop(s);

    let s = Store::open(dir.path(), false).unwrap();
    assert_eq!(s.schema_version().unwrap(), Some(SCHEMA_VERSION));
    assert_eq!(s.config().unwrap(), Some(config.clone()));
    assert_eq!(s.take(id).unwrap(), Some(m.clone()));
    assert_eq!(s.take_id("walk").unwrap(), Some(id));
    assert_eq!(s.signature(id, Level::Leaf).unwrap(), Some(sigs[0].clone()));
    assert_eq!(
        s.signature(id, Level::Depth(4)).unwrap(),
        Some(sigs[1].clone())
    );
    assert_eq!(s.get_frames_blob(id).unwrap(), Some(blob));
    assert_eq!(
        s.postings(Level::Leaf, &[1, 2]).unwrap(),
        vec![(id, 0), (id, 3)]
    );
    assert_eq!(s.postings(Level::Depth(4), &[8, 7]).unwrap(), vec![(id, 1)]);
    assert_eq!(s.model_bytes().unwrap().as_deref(), Some(&b"model one"[..]));

    // Same name again: replaced, old parts gone.
    let sigs2 = vec![sig_of(&[5, 6, 5]), sig_of(&[1, 2, 1])];
    let id2 = s.put_take(&meta("walk", 12), &sigs2, None).unwrap();
    assert_ne!(id, id2);
    assert_eq!(s.take(id).unwrap(), None);
    assert_eq!(s.get_frames_blob(id).unwrap(), None);
    assert_eq!(s.postings(Level::Leaf, &[1, 2]).unwrap(), vec![]);
    assert_eq!(s.takes().unwrap().len(), 1);
    let c = s.check().unwrap();
    assert_eq!(
        (c.orphan_keys, c.orphan_blobs, c.incomplete_takes.len()),
        (0, 0, 0)
    );

    // Delete: nothing of it remains.
    assert!(s.delete_take(id2).unwrap());
    assert!(!s.delete_take(id2).unwrap());
    assert_eq!(s.takes().unwrap(), vec![]);
    assert_eq!(s.take_id("walk").unwrap(), None);
    assert_eq!(s.postings(Level::Leaf, &[5, 6]).unwrap(), vec![]);
    let c = s.check().unwrap();
    assert_eq!((c.postings, c.orphan_keys, c.orphan_blobs), (0, 0, 0));
}

#[test]
fn another_model_or_config_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let s = Store::open(dir.path(), true).unwrap();
    s.bind(b"model one", None).unwrap();
    assert!(matches!(
        s.bind(b"model two", None),
        Err(StoreError::ModelMismatch { .. })
    ));
    let other = IndexConfig {
        q: 5,
        ..Default::default()
    };
    assert!(matches!(
        s.bind(b"model one", Some(&other)),
        Err(StoreError::ConfigMismatch { .. })
    ));
    assert_eq!(s.bind(b"model one", None).unwrap(), IndexConfig::default());
}

#[test]
fn a_newer_store_is_refused_and_a_missing_one_reported() {
    let dir = tempfile::tempdir().unwrap();
    {
        let db = sled::open(dir.path()).unwrap();
        db.insert(b"Mschema_version", &(SCHEMA_VERSION + 1).to_be_bytes())
            .unwrap();
        db.flush().unwrap();
    }
    let err = Store::open(dir.path(), false).err().expect("refused");
    assert!(matches!(err, StoreError::Newer { .. }), "{err:?}");
    assert!(
        err.to_string().contains("newer than this build supports"),
        "{err}"
    );
    let missing = dir.path().join("nothing-here");
    assert!(matches!(
        Store::open(&missing, false),
        Err(StoreError::Missing(_))
    ));
}

#[test]
fn a_store_held_by_another_handle_is_in_use_and_opens_once_released() {
    let dir = tempfile::tempdir().unwrap();
    let held = Store::open(dir.path(), true).unwrap();
    // sled's lock is per process and file: a second open of a held store waits, then says so.
    let err = Store::open(dir.path(), false).err().expect("held");
    assert!(matches!(err, StoreError::InUse(_)), "{err:?}");
    assert!(
        err.to_string().contains("in use by another process"),
        "{err}"
    );
    drop(held);
    // Released from sled's background thread a moment after the drop: the open waits for it.
    Store::open(dir.path(), false).expect("opens once released");
}

fn fixture_v1() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/store-v1")
}

/// The takes of the version-1 fixture, as `migrations/v0001_initial.rs`'s fixture writer
/// wrote them: (name, leaf symbols, coarse symbols, blob).
type FixtureTake = (String, Vec<u32>, Vec<u32>, Option<Vec<u8>>);

fn v1_takes() -> Vec<FixtureTake> {
    vec![
        (
            "walk_a".into(),
            vec![1, 2, 3, 4, 5, 6],
            vec![1, 2, 1],
            Some(b"frames of walk_a".to_vec()),
        ),
        ("run_b".into(), vec![9, 8, 7, 9, 8, 7], vec![3, 2], None),
        (
            "jump_c".into(),
            vec![4, 5, 6, 1, 2, 3, 4],
            vec![2, 1, 2],
            Some(vec![7u8; 3000]),
        ),
    ]
}

#[test]
fn a_version_1_store_is_upgraded_when_opened() {
    let fixture = fixture_v1();
    assert!(
        fixture.join("conf").exists(),
        "fixture missing: {}",
        fixture.display()
    );
    let dir = tempfile::tempdir().unwrap();
    copy_dir(&fixture, dir.path());
    let s = Store::open(dir.path(), false).unwrap();
    // Upgraded through every step, to this build's layout.
    assert_eq!(s.schema_version().unwrap(), Some(SCHEMA_VERSION));
    assert_eq!(SCHEMA_VERSION, 5);
    // Version 4: what the model decided is generation 1's; the takes predate originals.
    assert_eq!(s.generation().unwrap(), 1);
    assert_eq!(s.generations().previous, None);
    let g1 = s
        .generation_info(1)
        .unwrap()
        .expect("generation 1's record");
    assert_eq!(g1.made_by, "migrated");
    assert_eq!(
        g1.fingerprint,
        store::fingerprint(b"version-1 fixture model")
    );
    assert!(s.originals_since().unwrap() > 12);
    assert_eq!(s.model_bytes_of(2).unwrap(), None);
    assert_eq!(
        s.model_bytes().unwrap().as_deref(),
        Some(&b"version-1 fixture model"[..])
    );
    assert_eq!(
        s.fingerprint().unwrap(),
        Some(store::fingerprint(b"version-1 fixture model"))
    );
    let takes = s.takes().unwrap();
    assert_eq!(takes.len(), 3);
    for (name, a, b, blob) in v1_takes() {
        let id = s
            .take_id(&name)
            .unwrap()
            .expect("name index built by the upgrade");
        assert_eq!(s.signature(id, Level::Leaf).unwrap().unwrap().symbols(), a);
        assert_eq!(
            s.signature(id, Level::Depth(2)).unwrap().unwrap().symbols(),
            b
        );
        assert_eq!(s.get_frames_blob(id).unwrap(), blob);
    }
    assert_eq!(
        s.postings(Level::Leaf, &[4, 5]).unwrap(),
        vec![(10, 3), (12, 0)]
    );
    let c = s.check().unwrap();
    assert_eq!((c.orphan_keys, c.orphan_blobs), (0, 0), "{c:?}");
    assert!(c.incomplete_takes.is_empty(), "{c:?}");
    // Running the step again changes nothing (idempotent), and the store takes new writes.
    drop(s);
    let s = Store::open(dir.path(), false).unwrap();
    assert_eq!(s.takes().unwrap(), takes);
    let id = s
        .put_take(
            &meta("walk_a", 24),
            &[sig_of(&[1, 2, 3, 4, 5, 6]), sig_of(&[1, 2])],
            None,
        )
        .unwrap();
    assert_eq!(s.take_id("walk_a").unwrap(), Some(id));
    assert_eq!(s.takes().unwrap().len(), 3);
    // Version 5: takes of an older layout have no tags, no hash and no key, and take tags.
    let (old, _) = s.takes().unwrap()[0].clone();
    assert_eq!(s.take_attrs(old).unwrap(), store::TakeAttrs::default());
    let all = s.matching_takes(&store::TakeFilter::default()).unwrap();
    assert_eq!(all.len(), 3);
    let tagged = s
        .update_tags(old, |_| Ok(vec!["legacy".into()]))
        .unwrap()
        .expect("the take exists")
        .unwrap();
    assert_eq!(tagged.tags, ["legacy"]);
    let filter = store::TakeFilter {
        tags: vec!["legacy".into()],
        name_prefix: None,
    };
    assert_eq!(s.matching_takes(&filter).unwrap(), [old]);
    assert!(s.delete_take(old).unwrap());
    assert!(s.matching_takes(&filter).unwrap().is_empty());
    let c = s.check().unwrap();
    assert_eq!(c.orphan_keys, 0, "{c:?}");
}

#[test]
fn real_takes_index_and_find_their_own_windows() {
    let files = formats::collect_inputs(&[sample_dir().join("c3d")]).unwrap();
    let takes: Vec<_> = files.iter().map(|p| formats::load(p).unwrap()).collect();
    let dir = tempfile::tempdir().unwrap();
    let index = Index::bind(Store::open(dir.path(), true).unwrap(), sample_model(), None).unwrap();
    let mut ids = Vec::new();
    for t in &takes {
        ids.push(index.add_take(t, &t.name, None).unwrap());
    }
    assert_eq!(
        index.store().check().unwrap().incomplete_takes,
        Vec::<String>::new()
    );
    // A window of each take, played back as it is: the take itself comes first.
    for (t, &id) in takes.iter().zip(&ids) {
        let n = t.frames();
        let range = n / 4..(n / 4 + 240).min(n);
        let leaves = index.leaves_of_take(t, Some(range.clone())).unwrap();
        let res = index.search(&leaves, &SearchParams::default()).unwrap();
        let top = &res.hits[0];
        assert_eq!(
            (top.take, top.distance),
            (id, 0),
            "{}: {:?}",
            t.name,
            res.hits
        );
        assert!(
            top.frames.start <= range.start as u32 + 12 && top.frames.end + 12 >= range.end as u32
        );
    }
    // Principal (and root) markers only: the same leaves as the full take.
    let m = &index.model;
    let mut keep = m.principal_labels();
    for l in ["LFWT", "RFWT", "LBWT", "RBWT"] {
        keep.push(l.to_string());
    }
    keep.sort();
    keep.dedup();
    let t = &takes[1];
    let reduced = t.select(&keep).unwrap();
    assert_eq!(
        index.leaves_of_take(&reduced, None).unwrap(),
        index.leaves_of_take(t, None).unwrap()
    );
    // And a query as bare principal features.
    let nt = m.normalise_take(t).unwrap();
    let mut rows = Vec::new();
    let mut s = Vec::new();
    for fr in 0..nt.frames() {
        m.principal_of(nt.pose(fr), &mut s);
        rows.extend_from_slice(&s);
    }
    let direct = index.leaves_of_principal(&rows);
    let from_take = index.leaves_of_take(t, None).unwrap();
    let agree = direct
        .iter()
        .zip(&from_take)
        .filter(|(a, b)| a == b)
        .count();
    assert!(
        agree * 100 >= from_take.len() * 99,
        "{agree}/{}",
        from_take.len()
    );
    // Reopened from disk, with the model it holds.
    drop(index);
    let index = Index::open(Store::open(dir.path(), false).unwrap()).unwrap();
    let leaves = index.leaves_of_take(t, Some(50..250)).unwrap();
    assert_eq!(
        index
            .search(&leaves, &SearchParams::default())
            .unwrap()
            .hits[0]
            .take,
        ids[1]
    );
}

/// Frames `range` of `take` (the benchmark's windowing, which lives beside the CLI).
fn frames_of(take: &mocapdb::take::Take, range: std::ops::Range<usize>) -> mocapdb::take::Take {
    mocapdb::take::Take {
        name: format!("{}[{}..{}]", take.name, range.start, range.end),
        ..take.slice(range)
    }
}

/// Refined search on the sample takes (issue 12): a slowed window finds its take first with a
/// small DTW cost and a speed ratio near the slowdown; `exclude` and `only` filter takes; a
/// full-scan cap of 0 symbols stops the candidate search at the first round that finds anything.
#[test]
fn refined_search_finds_filters_and_caps_its_full_scan() {
    use mocapdb::search::refine::RefineParams;
    let files = formats::collect_inputs(&[sample_dir().join("c3d")]).unwrap();
    let takes: Vec<_> = files.iter().map(|p| formats::load(p).unwrap()).collect();
    let dir = tempfile::tempdir().unwrap();
    let index = Index::bind(Store::open(dir.path(), true).unwrap(), sample_model(), None).unwrap();
    let ids: Vec<u32> = takes
        .iter()
        .map(|t| index.add_take(t, &t.name, None).unwrap())
        .collect();
    index.preload().unwrap();
    let (t, id) = (&takes[0], ids[0]);
    let window = frames_of(t, 100..340);
    let slow = mocapdb::augment::time_scale(&window, 0.8);
    let q = index.query_of_take(&slow, None).unwrap();
    let sigs = index.signatures(&q.leaves);
    let refined = SearchParams {
        refine: Some(RefineParams::default()),
        ..Default::default()
    };
    let res = index
        .search_with(&sigs, Some(&q.features), &refined)
        .unwrap();
    let top = &res.hits[0];
    assert_eq!(top.take, id, "{:?}", res.hits);
    assert!(top.dtw_cost.is_some() && top.edits.is_some(), "{top:?}");
    let speed = top.alignment.as_ref().unwrap().speed_ratio;
    assert!((0.65..0.95).contains(&speed), "{speed}");
    assert!(top.frames.start < 140 && top.frames.end > 300, "{top:?}");
    // Excluded, the take is never returned; restricted to another, only that one is.
    let ex = SearchParams {
        exclude: vec![id],
        ..refined.clone()
    };
    let res = index.search_with(&sigs, Some(&q.features), &ex).unwrap();
    assert!(!res.hits.is_empty() && res.hits.iter().all(|h| h.take != id));
    let only = SearchParams {
        only: Some(vec![ids[1]]),
        ..refined.clone()
    };
    let res = index.search_with(&sigs, Some(&q.features), &only).unwrap();
    assert!(!res.hits.is_empty() && res.hits.iter().all(|h| h.take == ids[1]));
    // Refinement needs the query's features.
    assert!(index.search_with(&sigs, None, &refined).is_err());
    // Many hits asked for: without a cap the candidate search reaches a full scan; with a cap
    // of 0 symbols it stops at the first round that finds anything.
    let many = SearchParams {
        k: 50,
        per_take: 0,
        ..Default::default()
    };
    let free = index.search_signatures(&sigs, &many).unwrap();
    assert!(
        free.stats.full_scan && !free.stats.full_scan_refused,
        "{:?}",
        free.stats
    );
    let capped = SearchParams {
        full_scan_max_symbols: Some(0),
        ..many
    };
    let res = index.search_signatures(&sigs, &capped).unwrap();
    assert!(
        !res.stats.full_scan && res.stats.full_scan_refused,
        "{:?}",
        res.stats
    );
    assert_eq!(res.hits[0].take, id);
}

/// `mocapdb index` keeps each file's bytes with its take (the store can serve them and be
/// retrained from its captures); `--no-originals` keeps none.
#[test]
fn the_index_command_keeps_each_files_original_unless_told_not_to() {
    use mocapdb::original::{Original, Summary};
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.bin");
    std::fs::write(&model, sample_model()).unwrap();
    let files = [
        sample_dir().join("c3d/07_12.c3d"),
        sample_dir().join("c3d/02_01.c3d"),
    ];
    let run = |db: &Path, extra: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_mocapdb"))
            .arg("index")
            .arg("--model")
            .arg(&model)
            .arg("--db")
            .arg(db)
            .arg("--input")
            .args(&files)
            .args(extra)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let kept = dir.path().join("kept");
    run(&kept, &[]);
    let s = Store::open(&kept, false).unwrap();
    let takes = s.takes().unwrap();
    assert_eq!(takes.len(), 2);
    for (id, meta) in &takes {
        let file = files
            .iter()
            .find(|f| f.file_stem().unwrap().to_str() == Some(meta.name.as_str()))
            .unwrap();
        let bytes = std::fs::read(file).unwrap();
        let stored = s.original(*id).unwrap().expect("the file's original");
        let o = Original::from_stored(&stored, 1 << 30).unwrap();
        assert_eq!(o.format, "c3d");
        assert_eq!(o.file_name, format!("{}.c3d", meta.name));
        assert_eq!(o.part("file"), Some(&bytes[..]), "byte for byte");
        let sum = Summary::of_stored(&stored).unwrap();
        assert_eq!(sum.bytes, bytes.len() as u64);
        assert_eq!(sum.sha256, o.sha256());
    }
    assert!(s.stats().unwrap().original_bytes > 0);
    drop(s);

    let none = dir.path().join("none");
    run(&none, &["--no-originals"]);
    let s = Store::open(&none, false).unwrap();
    assert_eq!(s.takes().unwrap().len(), 2);
    for (id, _) in s.takes().unwrap() {
        assert_eq!(s.original(id).unwrap(), None);
    }
    assert_eq!(s.stats().unwrap().original_bytes, 0);
}

/// An AMC file's original holds its ASF and itself, as read.
#[test]
fn an_amc_files_original_holds_its_skeleton_and_its_motion() {
    let amc = sample_dir().join("asfamc/02_01.amc");
    let o = mocapdb::original::Original::of_file(&amc).unwrap();
    assert_eq!(
        (o.format.as_str(), o.file_name.as_str()),
        ("amc", "02_01.amc")
    );
    assert_eq!(
        o.part("asf"),
        Some(&std::fs::read(sample_dir().join("asfamc/02.asf")).unwrap()[..])
    );
    assert_eq!(o.part("amc"), Some(&std::fs::read(&amc).unwrap()[..]));
}

/// `mocapdb retrain` then `mocapdb index` on the same store: the retrain switches the store to
/// a new generation (trained on the kept originals), after which indexing with the first model
/// file is refused with a message naming the way out, and indexing without `--model` uses the
/// generation the store serves.
#[test]
fn after_a_cli_retrain_the_index_command_uses_the_served_generation() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.bin");
    std::fs::write(&model, sample_model()).unwrap();
    let db = dir.path().join("db");
    let mocapdb = |args: &[&std::ffi::OsStr]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_mocapdb"))
            .args(args)
            .output()
            .unwrap()
    };
    let os = |s: &str| std::ffi::OsString::from(s);
    let walk = sample_dir().join("c3d/07_12.c3d");
    let punch = sample_dir().join("c3d/02_05.c3d");
    let out = mocapdb(&[
        &os("index"),
        &os("--model"),
        model.as_os_str(),
        &os("--db"),
        db.as_os_str(),
        &os("--input"),
        walk.as_os_str(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = mocapdb(&[
        &os("retrain"),
        &os("--store"),
        db.as_os_str(),
        &os("--json"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        (r["old_generation"].as_u64(), r["new_generation"].as_u64()),
        (Some(1), Some(2))
    );
    assert_eq!(r["from_originals"], 1, "{r}");
    // The first model file no longer fits the store.
    let out = mocapdb(&[
        &os("index"),
        &os("--model"),
        model.as_os_str(),
        &os("--db"),
        db.as_os_str(),
        &os("--input"),
        punch.as_os_str(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("leave the model out"), "{err}");
    // Without --model: the served generation's model.
    let out = mocapdb(&[
        &os("index"),
        &os("--db"),
        db.as_os_str(),
        &os("--input"),
        punch.as_os_str(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = Store::open(&db, false).unwrap();
    assert_eq!(s.generation().unwrap(), 2);
    assert_eq!(s.takes().unwrap().len(), 2);
    assert!(s.check().unwrap().incomplete_takes.is_empty());
    assert_eq!(
        s.fingerprint().unwrap().as_deref(),
        r["new_fingerprint"].as_str()
    );
    // And a new index without a model is a clear error.
    let out = mocapdb(&[
        &os("index"),
        &os("--db"),
        dir.path().join("new").as_os_str(),
        &os("--input"),
        punch.as_os_str(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("needs --model"));
}
