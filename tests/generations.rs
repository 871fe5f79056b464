//! Model generations: the store's switch, carry-over, sweeps and deletes across generations
//! (synthetic takes), and retraining a store of real takes from their originals
//! (`mocapdb::retrain`): deterministic, within ε of the captures, reversible.

use mocapdb::formats;
use mocapdb::ingest;
use mocapdb::model::{self, artifact, NoProgress, TrainConfig, TrainingSet};
use mocapdb::original::Original;
use mocapdb::retrain::{self, Progress, RetrainError, RetrainOptions};
use mocapdb::search::Index;
use mocapdb::signature::Level;
use mocapdb::store::{CarriedTake, IndexConfig, NewTake, Store, StoreError, TakeMeta};
use std::path::PathBuf;

mod common;
use common::sig_of;

fn meta(name: &str) -> TakeMeta {
    common::meta(name, 24)
}

fn config() -> IndexConfig {
    IndexConfig {
        q: 2,
        levels: vec![Level::Leaf],
        ..Default::default()
    }
}

fn carried(id: u32, symbols: &[u32]) -> CarriedTake {
    CarriedTake {
        id,
        classified_frames: 20,
        signatures: vec![sig_of(symbols)],
        frames_blob: vec![9; 16],
    }
}

#[test]
fn a_generation_is_switched_to_whole_and_the_one_before_the_previous_is_swept() {
    let dir = tempfile::tempdir().unwrap();
    let s = Store::open(dir.path(), true).unwrap();
    s.bind(b"model one", Some(&config())).unwrap();
    assert_eq!(s.generation().unwrap(), 1);
    let sig = sig_of(&[1, 2, 3, 4, 5, 6]);
    let ids: Vec<u32> = ["a", "b", "c"]
        .iter()
        .map(|n| {
            s.put_take(&meta(n), std::slice::from_ref(&sig), Some(vec![1; 8]))
                .unwrap()
        })
        .collect();
    let g2 = s.begin_generation(b"model two", "retrain", None).unwrap();
    assert_eq!(g2, 2);
    // One build at a time.
    assert!(s.begin_generation(b"model 2b", "retrain", None).is_err());
    for &id in &ids[..2] {
        assert!(s
            .put_generation_parts(g2, id, 20, &[sig_of(&[7, 8, 9, 10, 11, 12])], vec![2; 8])
            .unwrap());
    }
    // Readers of the served generation see none of it.
    assert_eq!(s.signature(ids[0], Level::Leaf).unwrap(), Some(sig.clone()));
    assert_eq!(s.postings(Level::Leaf, &[7, 8]).unwrap(), vec![]);
    assert_eq!(s.takes_missing_from(g2).unwrap(), vec![ids[2]]);
    // A switch that cannot carry the missing take is refused, nothing switched.
    let err = s.switch_generation(g2, |_| Ok(Vec::new())).unwrap_err();
    assert!(matches!(err, StoreError::Generation(2, _)), "{err}");
    assert_eq!(s.generation().unwrap(), 1);
    // With the take carried, it switches: every take whole, classified frames from gen 2.
    let replaced = s
        .switch_generation(g2, |missing| {
            assert_eq!(missing, &ids[2..]);
            Ok(vec![carried(ids[2], &[7, 8, 9, 10, 11, 12])])
        })
        .unwrap();
    assert_eq!(replaced, Some(1));
    assert_eq!(s.generation().unwrap(), 2);
    assert_eq!(s.generations().previous, Some(1));
    assert_eq!(
        s.fingerprint().unwrap(),
        Some(mocapdb::store::fingerprint(b"model two"))
    );
    assert_eq!(s.model_bytes().unwrap().as_deref(), Some(&b"model two"[..]));
    assert_eq!(s.take(ids[0]).unwrap().unwrap().classified_frames, 20);
    assert_eq!(s.postings(Level::Leaf, &[7, 8]).unwrap().len(), 3);
    let c = s.check().unwrap();
    assert!(c.incomplete_takes.is_empty(), "{c:?}");
    assert_eq!((c.orphan_keys, c.orphan_blobs), (0, 0), "{c:?}");
    // A take prepared with generation 1's model is refused now, not committed into it.
    let stale = s.put_take_in(
        1,
        NewTake {
            meta: &meta("late"),
            signatures: std::slice::from_ref(&sig),
            frames_blob: None,
            import: None,
            original: None,
            attrs: None,
        },
    );
    assert!(matches!(
        stale,
        Err(StoreError::StaleGeneration {
            given: 1,
            served: 2
        })
    ));
    assert_eq!(s.take_id("late").unwrap(), None);

    // A delete removes the take from every generation kept.
    assert!(s.delete_take(ids[0]).unwrap());
    for g in [1, 2] {
        assert_eq!(s.signature_in(g, ids[0], Level::Leaf).unwrap(), None);
    }
    assert!(s.takes_missing_from(1).unwrap().is_empty());
    // A take written after the switch is in generation 2 only: a rollback must carry it.
    let d = s
        .put_take(&meta("d"), &[sig_of(&[7, 8, 1, 2, 3, 4])], Some(vec![3; 8]))
        .unwrap();
    assert_eq!(s.takes_missing_from(1).unwrap(), vec![d]);
    s.switch_generation(1, |m| {
        Ok(m.iter()
            .map(|&id| carried(id, &[1, 2, 3, 4, 5, 6]))
            .collect())
    })
    .unwrap();
    assert_eq!(
        (s.generation().unwrap(), s.generations().previous),
        (1, Some(2))
    );
    assert_eq!(s.model_bytes().unwrap().as_deref(), Some(&b"model one"[..]));
    assert!(s.check().unwrap().incomplete_takes.is_empty());

    // Two more switches: generation 1, now two switches old, is swept.
    let g3 = s.begin_generation(b"model three", "retrain", None).unwrap();
    assert_eq!(g3, 3);
    s.switch_generation(g3, |m| {
        Ok(m.iter()
            .map(|&id| carried(id, &[5, 6, 7, 8, 9, 10]))
            .collect())
    })
    .unwrap();
    assert_eq!(
        (s.generation().unwrap(), s.generations().previous),
        (3, Some(1))
    );
    assert!(
        s.generation_info(2).unwrap().is_none(),
        "generation 2 swept"
    );
    assert_eq!(s.model_bytes_of(2).unwrap(), None);
    assert_eq!(s.signature_in(2, ids[1], Level::Leaf).unwrap(), None);
    let c = s.check().unwrap();
    assert_eq!((c.orphan_keys, c.orphan_blobs), (0, 0), "{c:?}");
}

#[test]
fn a_generation_left_half_built_is_swept_when_the_store_opens() {
    let dir = tempfile::tempdir().unwrap();
    let id;
    {
        let s = Store::open(dir.path(), true).unwrap();
        s.bind(b"model one", Some(&config())).unwrap();
        id = s
            .put_take(&meta("a"), &[sig_of(&[1, 2, 3])], Some(vec![1; 8]))
            .unwrap();
        let g = s.begin_generation(b"model two", "retrain", None).unwrap();
        s.put_generation_parts(g, id, 24, &[sig_of(&[4, 5, 6])], vec![2; 8])
            .unwrap();
        s.flush().unwrap();
        // Dropped here without a switch: as a crash would leave it.
    }
    let s = Store::open(dir.path(), false).unwrap();
    assert_eq!(s.generation().unwrap(), 1);
    assert_eq!(s.generations().building, None);
    assert!(s.generation_info(2).unwrap().is_none());
    assert_eq!(s.model_bytes_of(2).unwrap(), None);
    assert_eq!(s.signature_in(2, id, Level::Leaf).unwrap(), None);
    assert_eq!(s.frames_blob_in(2, id).unwrap(), None);
    assert_eq!(
        s.signature(id, Level::Leaf).unwrap(),
        Some(sig_of(&[1, 2, 3]))
    );
    // And the next build takes the number again, from a clean slate.
    assert_eq!(
        s.begin_generation(b"model two", "retrain", None).unwrap(),
        2
    );
}

/// A store without a model (a body the service had none of): takes kept without generation
/// parts; a bind refused; its first generation built beside them and switched to in one step
/// (unbound until then, swept if cut short).
#[test]
fn a_store_without_a_model_is_bound_by_its_first_generation_whole_or_not_at_all() {
    let dir = tempfile::tempdir().unwrap();
    let new_take = |name: &'static str, m: &'static TakeMeta| NewTake {
        meta: m,
        signatures: &[],
        frames_blob: None,
        import: None,
        original: Some(name.as_bytes().to_vec()),
        attrs: None,
    };
    let (ma, mb) = (
        Box::leak(Box::new(meta("a"))),
        Box::leak(Box::new(meta("b"))),
    );
    let ids = {
        let s = Store::open(dir.path(), true).unwrap();
        let a = s.put_take_unbound(new_take("a", ma)).unwrap();
        let b = s.put_take_unbound(new_take("b", mb)).unwrap();
        assert!(!s.is_bound());
        assert_eq!(s.takes().unwrap().len(), 2);
        // A take without its original has no frames at all: refused.
        let bare = NewTake {
            original: None,
            ..new_take("c", ma)
        };
        assert!(s.put_take_unbound(bare).is_err());
        // Binding would serve takes that have no parts: refused.
        assert!(s.bind(b"model one", Some(&config())).is_err());
        // A first generation cut short (no switch): swept at the next open, takes kept.
        s.begin_first_generation(b"model one", &config()).unwrap();
        assert!(!s.is_bound());
        vec![a, b]
    };
    let s = Store::open(dir.path(), false).unwrap();
    assert_eq!((s.is_bound(), s.generations().building), (false, None));
    assert_eq!(s.takes().unwrap().len(), 2);
    // Built whole: every take's parts, then the switch binds the store.
    let g = s.begin_first_generation(b"model one", &config()).unwrap();
    s.put_generation_parts(g, ids[0], 20, &[sig_of(&[1, 2, 3, 4, 5, 6])], vec![1; 8])
        .unwrap();
    // A take that came meanwhile (the only write a first build lets in) is carried at the
    // switch; with it missing, nothing switches.
    let err = s.switch_generation(g, |_| Ok(Vec::new())).unwrap_err();
    assert!(matches!(err, StoreError::Generation(..)), "{err}");
    assert!(!s.is_bound());
    let replaced = s
        .switch_generation(g, |missing| {
            assert_eq!(missing, &ids[1..]);
            Ok(vec![carried(ids[1], &[4, 5, 6, 7, 8, 9])])
        })
        .unwrap();
    assert_eq!(replaced, None);
    assert_eq!(s.generation().unwrap(), g);
    assert_eq!(s.generations().previous, None);
    assert_eq!(
        s.fingerprint().unwrap(),
        Some(mocapdb::store::fingerprint(b"model one"))
    );
    assert!(s.check().unwrap().incomplete_takes.is_empty());
    assert_eq!(s.take(ids[1]).unwrap().unwrap().classified_frames, 20);
    // Bound now: an unbound write is refused, naming why.
    let late = Box::leak(Box::new(meta("late")));
    assert!(matches!(
        s.put_take_unbound(new_take("late", late)),
        Err(StoreError::Bound)
    ));
}

fn sample(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("data/sample")
        .join(name)
}

/// A store bound to a model of two sample takes, holding four takes with their originals.
fn real_store(dir: &std::path::Path) -> Store {
    let takes: Vec<_> = ["c3d/02_01.c3d", "c3d/85_02.c3d"]
        .iter()
        .map(|f| formats::load(&sample(f)).unwrap())
        .collect();
    let labels = model::default_marker_set(&takes);
    let set = TrainingSet::build(&takes, &labels).unwrap();
    let m = model::train(&set, &TrainConfig::default(), &NoProgress)
        .unwrap()
        .0;
    let store = Store::open(dir, true).unwrap();
    let index = Index::bind(store.clone(), &artifact::to_bytes(&m), None).unwrap();
    for f in [
        "c3d/02_01.c3d",
        "c3d/02_05.c3d",
        "c3d/07_12.c3d",
        "c3d/85_02.c3d",
    ] {
        let path = sample(f);
        let opts = mocapdb::import::ImportOptions::for_model(&index.model);
        let imp = mocapdb::import::load(&path, &opts).unwrap();
        let mut ready = ingest::prepare_imported(&index, &imp.take, f, Some(&imp.info)).unwrap();
        ready.keep_original(&Original::of_file(&path).unwrap());
        ingest::commit(&index, ready, true).unwrap();
    }
    store
}

fn json_reader() -> &'static retrain::JsonReader {
    &mocapdb::http::body::read_json_original
}

#[test]
fn a_retrain_reads_the_originals_is_deterministic_and_rolls_back() {
    let dir = tempfile::tempdir().unwrap();
    let store = real_store(dir.path());
    let first = store.fingerprint().unwrap().unwrap();
    let opts = RetrainOptions::default();
    let built = retrain::build(&store, &opts, json_reader(), &Progress::default()).unwrap();
    let (index, r) = built.switch(&store).unwrap();
    assert_eq!((r.old_generation, r.new_generation), (1, 2));
    assert_eq!((r.from_originals, r.from_decoded, r.encoded), (4, 0, 4));
    assert_eq!(r.trained_on_takes, 4);
    assert_eq!(
        store.fingerprint().unwrap().as_deref(),
        Some(r.new_fingerprint.as_str())
    );
    assert_ne!(r.new_fingerprint, first);
    // Each take re-encoded from its capture: decoded, within ε of the file, frame by frame.
    let tol = index.model.params.tolerance_mm;
    for (id, meta) in store.takes().unwrap() {
        let file = formats::load(&sample(&meta.source)).unwrap();
        let got =
            mocapdb::codec::decode(&index.model, &index.frames_blob(id).unwrap().unwrap()).unwrap();
        assert_eq!(got.frames(), file.frames());
        let m = index.model.labels.len();
        for f in 0..got.frames() {
            let (mut sum, mut n) = (0.0f64, 0);
            for (j, label) in index.model.labels.iter().enumerate() {
                let Some(k) = file.labels.iter().position(|l| l == label) else {
                    continue;
                };
                if got.missing[f * m + j] || file.missing[f * file.points() + k] {
                    continue;
                }
                for c in 0..3 {
                    let d = got.positions_mm[(f * m + j) * 3 + c] as f64
                        - file.positions_mm[(f * file.points() + k) * 3 + c] as f64;
                    sum += d * d;
                }
                n += 1;
            }
            let rms = (sum / n.max(1) as f64).sqrt();
            assert!(rms <= tol + 1e-3, "{}: frame {f} at {rms} mm", meta.name);
        }
    }
    // The same store retrained again: the same model (training reads the originals, not the
    // generation it replaces).
    let again = retrain::build(&store, &opts, json_reader(), &Progress::default()).unwrap();
    let (_, r2) = again.switch(&store).unwrap();
    assert_eq!(r2.new_generation, 3);
    assert_eq!(r2.new_fingerprint, r.new_fingerprint);
    // Rolling back serves generation 2 again; with nothing before it kept now but 3.
    let back = retrain::rollback(&store, json_reader(), &Progress::default()).unwrap();
    let (_, rb) = back.switch(&store).unwrap();
    assert_eq!((rb.old_generation, rb.new_generation), (3, 2));
    assert_eq!(store.generations().previous, Some(3));
    assert!(store.check().unwrap().incomplete_takes.is_empty());
}

#[test]
fn retraining_nothing_and_rolling_back_to_nothing_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path(), true).unwrap();
    let takes = vec![formats::load(&sample("c3d/02_01.c3d")).unwrap()];
    let labels = model::default_marker_set(&takes);
    let set = TrainingSet::build(&takes, &labels).unwrap();
    let m = model::train(&set, &TrainConfig::default(), &NoProgress)
        .unwrap()
        .0;
    Index::bind(store.clone(), &artifact::to_bytes(&m), None).unwrap();
    let e = retrain::build(
        &store,
        &RetrainOptions::default(),
        json_reader(),
        &Progress::default(),
    )
    .err()
    .expect("an empty store is refused");
    assert!(matches!(e, RetrainError::Empty), "{e}");
    assert!(e.to_string().contains("no takes"), "{e}");
    let e = retrain::rollback(&store, json_reader(), &Progress::default())
        .err()
        .expect("no previous generation");
    assert!(matches!(e, RetrainError::NoPrevious), "{e}");
    // Nothing was left behind by either.
    assert_eq!(store.generations().building, None);
    assert!(store.generation_info(2).unwrap().is_none());
}

/// A take as a store serves it: id, record, frames blob, original.
type ServedTake = (u32, TakeMeta, Option<Vec<u8>>, Option<Vec<u8>>);

/// Everything a store serves, to compare a store before and after compaction: generation,
/// fingerprint, each take's record, frames blob and original.
fn served(store: &Store) -> Vec<ServedTake> {
    let gen = store.generation().unwrap();
    store
        .takes()
        .unwrap()
        .into_iter()
        .map(|(id, meta)| {
            let frames = store.frames_blob_in(gen, id).unwrap();
            let original = store.original(id).unwrap();
            (id, meta, frames, original)
        })
        .collect()
}

/// Retrains leave sled's replaced node images behind; compaction gives their space back and
/// leaves the store serving exactly what it served (takes, frames, originals, generations).
#[test]
fn compaction_after_retrains_gives_space_back_and_changes_nothing_served() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("store");
    let store = real_store(&path);
    for seed in 1..=2 {
        let mut opts = RetrainOptions::default();
        opts.train.tree.seed = seed;
        let built = retrain::build(&store, &opts, json_reader(), &Progress::default()).unwrap();
        built.switch(&store).unwrap();
    }
    let before = served(&store);
    let gens = store.generations();
    let fingerprint = store.fingerprint().unwrap();
    let next = store.next_take_id();
    drop(store);
    let c = mocapdb::store::compact(&path).unwrap();
    assert!(c.after_bytes < c.before_bytes, "{c:?}");
    let store = Store::open(&path, false).unwrap();
    assert_eq!(served(&store), before);
    assert_eq!(store.generations(), gens);
    assert_eq!(store.fingerprint().unwrap(), fingerprint);
    assert_eq!(store.next_take_id(), next);
    let check = store.check().unwrap();
    assert!(check.incomplete_takes.is_empty(), "{check:?}");
    assert_eq!((check.orphan_keys, check.orphan_blobs), (0, 0));
    // A store another process holds is not compacted.
    let err = mocapdb::store::compact(&path).unwrap_err();
    assert!(matches!(err, StoreError::InUse(_)), "{err}");
}
