//! What an [`super::Index`] keeps in memory of the stored takes, and how it gets there without
//! holding up the service's start (issue 27: start-up memory and time grew with the archive,
//! because every take's feature trajectory was decoded before `/readyz` answered).
//!
//! The principal type is [`FeatureCache`]: the takes' feature rows (the trajectories refinement
//! aligns, 15 rows a second of `d` f32s: 1,620 bytes a second of motion for the CMU model's
//! `d = 27`), least recently used first out once their bytes pass a limit
//! (`search.max_feature_memory_bytes`). A take whose rows are not cached is decoded again from
//! its stored frames, so a search answers the same whether its candidates' rows were cached or
//! not; only its time differs.
//!
//! What stays in memory of every take regardless of the limit, because a search reads it for
//! every take: its window descriptors ([`super::window::Descriptors`], the second candidate
//! source scans them all; about 31 d bytes a second of motion), its signatures and n-gram
//! postings (the q-gram filter and the verification read them; a few bytes a run and a
//! posting), and its name.
//!
//! [`Load`] is the state of a background load ([`super::Index::load`]): the postings first,
//! then every take's descriptors. A search that needs what is not loaded yet waits for it up
//! to [`LOAD_WAIT`], then is refused with [`super::SearchError::Loading`] (503 with
//! `Retry-After` over HTTP) rather than answering from part of the archive.

use super::refine::Features;
use crate::store::TakeId;
use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicU64, AtomicU8, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

/// The feature rows' memory limit when none is set (`search.max_feature_memory_bytes`):
/// 256 MiB, the rows of about 165,000 seconds (46 hours) of motion of the CMU model.
pub const DEFAULT_MAX_FEATURE_MEMORY_BYTES: u64 = 256 << 20;

static DEFAULT_LIMIT: AtomicU64 = AtomicU64::new(DEFAULT_MAX_FEATURE_MEMORY_BYTES);

/// Sets the feature-row limit of every [`super::Index`] opened from now on (the service sets
/// `search.max_feature_memory_bytes` once at start, before opening its stores, so the indexes
/// a retrain opens later get it too).
pub fn set_default_max_feature_memory_bytes(bytes: u64) {
    DEFAULT_LIMIT.store(bytes, Ordering::Relaxed);
}

/// The limit [`set_default_max_feature_memory_bytes`] set.
pub fn default_max_feature_memory_bytes() -> u64 {
    DEFAULT_LIMIT.load(Ordering::Relaxed)
}

/// How long a search waits for a background load to bring in what it needs before it is
/// refused with [`super::SearchError::Loading`]: long enough that a small store's load (tens
/// of milliseconds) is never seen, short against the request timeout.
pub const LOAD_WAIT: Duration = Duration::from_secs(10);

/// Feature rows of takes, least recently used out first past `limit` bytes.
#[derive(Debug, Default)]
pub struct FeatureCache {
    limit: usize,
    bytes: usize,
    tick: u64,
    held: HashMap<TakeId, (Arc<Features>, u64)>,
    order: BTreeMap<u64, TakeId>,
}

impl FeatureCache {
    /// An empty cache keeping at most `limit` bytes of rows.
    pub fn new(limit: usize) -> FeatureCache {
        FeatureCache {
            limit,
            ..Default::default()
        }
    }

    /// Take `id`'s rows, if held (now the most recently used).
    pub fn get(&mut self, id: TakeId) -> Option<Arc<Features>> {
        let tick = self.next_tick();
        let (f, used) = self.held.get_mut(&id)?;
        self.order.remove(used);
        *used = tick;
        self.order.insert(tick, id);
        Some(f.clone())
    }

    /// Keeps take `id`'s rows (replacing any held), dropping the least recently used past the
    /// limit; rows larger than the limit alone are not kept.
    pub fn put(&mut self, id: TakeId, f: Arc<Features>) {
        self.remove(id);
        let b = f.bytes();
        if b > self.limit {
            return;
        }
        let tick = self.next_tick();
        self.bytes += b;
        self.held.insert(id, (f, tick));
        self.order.insert(tick, id);
        while self.bytes > self.limit {
            let Some((_, old)) = self.order.pop_first() else {
                break;
            };
            if let Some((f, _)) = self.held.remove(&old) {
                self.bytes -= f.bytes();
            }
        }
    }

    /// Drops take `id`'s rows.
    pub fn remove(&mut self, id: TakeId) {
        if let Some((f, used)) = self.held.remove(&id) {
            self.order.remove(&used);
            self.bytes -= f.bytes();
        }
    }

    /// Takes held and their bytes.
    pub fn usage(&self) -> (usize, usize) {
        (self.held.len(), self.bytes)
    }

    /// The limit, bytes.
    pub fn limit(&self) -> usize {
        self.limit
    }

    fn next_tick(&mut self) -> u64 {
        self.tick += 1;
        self.tick
    }
}

/// Where a background load is (see [`Load`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// No background load was asked for: searches read what is in memory, else the store.
    Idle,
    /// The postings are being read: every search waits.
    LoadingPostings,
    /// The postings are in; the window descriptors are being made: refined searches wait.
    LoadingFeatures,
    /// Everything a search needs is in memory.
    Loaded,
    /// The load failed (the log and [`LoadStatus::error`] say why): searches are refused.
    Failed,
}

impl Phase {
    fn of(v: u8) -> Phase {
        match v {
            1 => Phase::LoadingPostings,
            2 => Phase::LoadingFeatures,
            3 => Phase::Loaded,
            4 => Phase::Failed,
            _ => Phase::Idle,
        }
    }
}

/// A background load's progress, for `/readyz`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LoadStatus {
    /// Where the load is.
    pub phase: Phase,
    /// Takes whose descriptors are made, of [`LoadStatus::takes`] (those made when the take
    /// was written count from the start).
    pub takes_loaded: usize,
    /// Takes stored when the load began its second part.
    pub takes: usize,
    /// Why the load failed.
    pub error: Option<String>,
}

/// The state of an index's background load, and the waits of searches on it.
#[derive(Debug, Default)]
pub struct Load {
    phase: AtomicU8,
    done: AtomicUsize,
    total: AtomicUsize,
    error: Mutex<Option<String>>,
    changed: Condvar,
    lock: Mutex<()>,
}

impl Load {
    /// Moves to `phase`, waking the searches waiting.
    pub fn set(&self, phase: Phase) {
        let _g = self.lock.lock().unwrap_or_else(|p| p.into_inner());
        self.phase.store(phase as u8, Ordering::SeqCst);
        self.changed.notify_all();
    }

    /// Fails the load with `why`.
    pub fn fail(&self, why: String) {
        *self.error.lock().unwrap_or_else(|p| p.into_inner()) = Some(why);
        self.set(Phase::Failed);
    }

    /// Where the load is.
    pub fn phase(&self) -> Phase {
        Phase::of(self.phase.load(Ordering::SeqCst))
    }

    /// Sets the progress of the second part.
    pub fn progress(&self, done: usize, total: usize) {
        self.total.store(total, Ordering::Relaxed);
        self.done.store(done, Ordering::Relaxed);
    }

    /// The load's progress.
    pub fn status(&self) -> LoadStatus {
        LoadStatus {
            phase: self.phase(),
            takes_loaded: self.done.load(Ordering::Relaxed),
            takes: self.total.load(Ordering::Relaxed),
            error: self.error.lock().unwrap_or_else(|p| p.into_inner()).clone(),
        }
    }

    /// Waits up to `wait` until `ready` holds of the phase; the phase then (ready or not).
    pub fn wait_for(&self, ready: impl Fn(Phase) -> bool, wait: Duration) -> Phase {
        let deadline = std::time::Instant::now() + wait;
        let mut g = self.lock.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            let p = self.phase();
            let now = std::time::Instant::now();
            if ready(p) || p == Phase::Failed || now >= deadline {
                return p;
            }
            g = self
                .changed
                .wait_timeout(g, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::search::{Index, SearchError, SearchParams};
    use crate::store::Store;
    use crate::take::Take;

    /// The bundled C3D takes and a model trained on them (trained once for these tests).
    fn fixture() -> &'static (Vec<u8>, Vec<Take>) {
        static F: std::sync::OnceLock<(Vec<u8>, Vec<Take>)> = std::sync::OnceLock::new();
        F.get_or_init(|| {
            use crate::model::{self, artifact, NoProgress, TrainConfig, TrainingSet};
            let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample/c3d");
            let files = crate::formats::collect_inputs(&[dir]).unwrap();
            let takes: Vec<Take> = (files.iter())
                .map(|p| crate::formats::load(p).unwrap())
                .collect();
            let labels = model::default_marker_set(&takes);
            let set = TrainingSet::build(&takes, &labels).unwrap();
            let (m, _) = model::train(&set, &TrainConfig::default(), &NoProgress).unwrap();
            (artifact::to_bytes(&m), takes)
        })
    }

    /// A store holding the bundled takes, each also under a second name (12 takes).
    fn stored() -> (tempfile::TempDir, Index) {
        let (model, takes) = fixture();
        let tmp = tempfile::tempdir().unwrap();
        let index = Index::bind(Store::open(tmp.path(), true).unwrap(), model, None).unwrap();
        for copy in ["a", "b"] {
            for t in takes {
                let mut t = t.clone();
                t.name = format!("{copy}-{}", t.name);
                let blob = crate::codec::encode(&index.model, &t, &Default::default())
                    .unwrap()
                    .bytes;
                index.add_take_unflushed(&t, &t.name, Some(blob)).unwrap();
            }
        }
        index.store().flush().unwrap();
        (tmp, index)
    }

    /// Frames `r` of `t`, as a query.
    fn window(t: &Take, r: std::ops::Range<usize>) -> Take {
        let p = t.points();
        let r = r.start.min(t.frames() / 2)..r.end.min(t.frames());
        Take {
            name: "query".into(),
            fps: t.fps,
            labels: t.labels.clone(),
            positions_mm: t.positions_mm[r.start * p * 3..r.end * p * 3].to_vec(),
            missing: t.missing[r.start * p..r.end * p].to_vec(),
        }
    }

    fn refined() -> SearchParams {
        SearchParams {
            k: 6,
            refine: Some(Default::default()),
            ..Default::default()
        }
    }

    /// Every level's postings, each list sorted (as a preload makes them).
    /// One level's postings as a sorted list: (gram, its postings).
    type Sorted = Vec<(Vec<u32>, Vec<(TakeId, u32)>)>;

    fn postings_of(index: &Index) -> Vec<Sorted> {
        let p = index.postings.read().unwrap();
        (p.as_ref().unwrap().iter())
            .map(|m| {
                let mut v: Vec<_> = m.iter().map(|(g, l)| (g.clone(), l.clone())).collect();
                v.sort();
                v
            })
            .collect()
    }

    /// The window lists (issue 28, `ann.rs`) are built by a load and kept up by the writes: a
    /// deleted take leaves them at once and is never a candidate or a hit, an upload is in
    /// them at once; a store opened again (its descriptors decoded from the stored frames)
    /// builds lists that answer exactly as another opening's do.
    #[test]
    fn window_lists_follow_the_writes_and_are_rebuilt_at_load() {
        use crate::search::ann::AnnConfig;
        let (_, takes) = fixture();
        let (_tmp, built) = stored();
        let every = AnnConfig {
            exact_below: 1,
            probe: 2,
            ..Default::default()
        };
        let open = || {
            let mut i = Index::open(built.store().clone()).unwrap();
            i.set_ann_config(every);
            i.preload().unwrap();
            i
        };
        let (index, twin) = (open(), open());
        let before = index.ann_stats().unwrap();
        assert!(
            before.windows > 0 && !before.scales.is_empty(),
            "{before:?}"
        );
        let q = index
            .query_of_take(&window(&takes[1], 100..340), None)
            .unwrap();
        let near = index.window_nearest(&q.features, 6, false);
        assert_eq!(near, twin.window_nearest(&q.features, 6, false));
        let exact = index.window_nearest(&q.features, 6, true);
        assert_eq!(near[0].take, exact[0].take, "{near:?} {exact:?}");
        // Deleted: out of the lists, never a candidate nor a hit.
        let top = near[0].take;
        assert!(index.delete(top).unwrap());
        assert!(index.ann_stats().unwrap().windows < before.windows);
        let sigs = index.signatures(&q.leaves);
        let res = index
            .search_with(&sigs, Some(&q.features), &refined())
            .unwrap();
        assert!(res.hits.iter().all(|h| h.take != top), "{:?}", res.hits);
        let near = index.window_nearest(&q.features, 12, false);
        assert!(near.iter().all(|n| n.take != top), "{near:?}");
        // Uploaded again: in the lists at once, the nearest take.
        let id = index.add_take(&takes[1], "again", None).unwrap();
        assert_eq!(index.ann_stats().unwrap().windows, before.windows);
        let near = index.window_nearest(&q.features, 3, false);
        assert!(near.iter().any(|n| n.take == id), "{near:?}");
    }

    /// The window lists' retrain (issue 28) runs beside the writes: the write that makes it
    /// due returns while it runs, uploads and deletes made meanwhile are in the installed
    /// lists exactly as in lists built afresh over the takes then, and a take deleted while it
    /// ran (one its snapshot held) is never a candidate nor a hit, before or after.
    #[test]
    fn a_retrain_runs_beside_the_writes_and_misses_none_of_them() {
        use crate::search::ann::AnnConfig;
        use std::sync::mpsc;
        let (_, takes) = fixture();
        let (_tmp, built) = stored();
        let cfg = AnnConfig {
            exact_below: 1,
            probe: 2,
            retrain_growth: 2,
            ..Default::default()
        };
        let mut index = Index::open(built.store().clone()).unwrap();
        index.set_ann_config(cfg);
        index.preload().unwrap();
        let before = index.ann_stats().unwrap();
        let (built_tx, built_rx) = mpsc::channel();
        let (go_tx, go_rx) = mpsc::channel::<()>();
        let (held_tx, held_rx) = mpsc::channel();
        index.pause_next_retrain(move || {
            let _ = built_tx.send(rayon::current_num_threads());
            // Released by the test once its writes are done (never, were the retrain run
            // by the write that made it due: the test fails on the flag then).
            let _ = held_tx.send(go_rx.recv_timeout(Duration::from_secs(20)).is_ok());
        });
        // Stored with their frames, so that a fresh opening decodes them all.
        let blob = |t: &Take| {
            let b = crate::codec::encode(&index.model, t, &Default::default());
            Some(b.unwrap().bytes)
        };
        // Every take again under a third name: the windows double, the lists are due.
        let mut copies = Vec::new();
        for t in takes.iter().chain(takes) {
            let mut t = t.clone();
            t.name = format!("c-{}-{}", copies.len(), t.name);
            copies.push(index.add_take(&t, &t.name, blob(&t)).unwrap());
            if index.retraining_window_lists() {
                break;
            }
        }
        assert!(index.retraining_window_lists(), "{} uploads", copies.len());
        // On a pool of its own, of half the cores (the global pool has them all).
        let threads = built_rx.recv_timeout(Duration::from_secs(20)).unwrap();
        assert_eq!(threads, super::super::writes::retrain_threads());
        // While it runs: an upload, a delete of a take its snapshot held, and an upload
        // deleted again; searches answer from the lists there were, without the deleted take.
        let gone = 0;
        let mut extra = takes[1].clone();
        extra.name = "during-retrain".into();
        let added = index.add_take(&extra, "test", blob(&extra)).unwrap();
        assert!(index.delete(gone).unwrap());
        extra.name = "during-retrain-deleted".into();
        let brief = index.add_take(&extra, "test", blob(&extra)).unwrap();
        assert!(index.delete(brief).unwrap());
        // The query: a stretch of the uploaded take's motion.
        let q = index
            .query_of_take(&window(&takes[1], 100..340), None)
            .unwrap();
        let near = index.window_nearest(&q.features, 40, false);
        assert!(near.iter().all(|n| n.take != gone && n.take != brief));
        assert!(near.iter().any(|n| n.take == added), "{near:?}");
        assert!(index.retraining_window_lists());
        go_tx.send(()).unwrap();
        index.wait_window_lists();
        assert!(held_rx.recv().unwrap(), "the write waited for the retrain");
        let after = index.ann_stats().unwrap();
        assert!(after.lists > before.lists, "{before:?} {after:?}");
        // Each take held now in the lists once, as in lists built afresh over them.
        let mut fresh = Index::open(built.store().clone()).unwrap();
        fresh.set_ann_config(cfg);
        fresh.preload().unwrap();
        let entries = |i: &Index| i.ann.read().unwrap().as_ref().unwrap().entries();
        assert_eq!(entries(&index), entries(&fresh));
        assert_eq!(after.windows, fresh.ann_stats().unwrap().windows);
        let near = index.window_nearest(&q.features, 40, false);
        assert!(near.iter().all(|n| n.take != gone && n.take != brief));
        let sigs = index.signatures(&q.leaves);
        let res = index
            .search_with(&sigs, Some(&q.features), &refined())
            .unwrap();
        assert!(res.hits.iter().all(|h| h.take != gone && h.take != brief));
        let cands = &res.stats.refine.as_ref().unwrap().candidate_takes;
        assert!(
            !cands.contains(&gone) && !cands.contains(&brief),
            "{cands:?}"
        );
    }

    /// A refined search whose index candidates would need a full scan over the bound (a query
    /// of fewer symbols than the n-gram length: the filter cannot prune) is answered from the
    /// window candidates without the scan, even though the index found nothing; without the
    /// window source the scan runs as before.
    #[test]
    fn a_refined_search_refuses_a_full_scan_when_the_windows_propose_candidates() {
        let (_, takes) = fixture();
        let (_tmp, index) = stored();
        index.preload().unwrap();
        let q = index
            .query_of_take(&window(&takes[2], 200..212), None)
            .unwrap();
        let sigs = index.signatures(&q.leaves);
        assert!(sigs[0].len() < index.config.q as usize, "{}", sigs[0].len());
        let capped = SearchParams {
            full_scan_max_symbols: Some(0),
            ..refined()
        };
        let res = index
            .search_with(&sigs, Some(&q.features), &capped)
            .unwrap();
        assert!(
            !res.stats.full_scan && res.stats.full_scan_refused,
            "{:?}",
            res.stats
        );
        assert!(!res.hits.is_empty());
        let rp = capped.refine.clone().unwrap();
        let alone = SearchParams {
            refine: Some(crate::search::refine::RefineParams {
                window_candidates: 0,
                ..rp
            }),
            ..capped
        };
        let res = index.search_with(&sigs, Some(&q.features), &alone).unwrap();
        assert!(res.stats.full_scan, "{:?}", res.stats);
    }

    #[test]
    fn the_load_counts_every_stored_take_those_written_in_process_included() {
        let (_tmp, built) = stored();
        // Every take got its descriptors when it was written (a first start's bootstrap).
        built.preload().unwrap();
        let st = built.load_status();
        assert_eq!((st.takes_loaded, st.takes), (12, 12), "{st:?}");
        // Opened afresh, the load makes them all.
        let fresh = Index::open(built.store().clone()).unwrap();
        fresh.preload().unwrap();
        let st = fresh.load_status();
        assert_eq!(
            (st.phase, st.takes_loaded, st.takes),
            (Phase::Loaded, 12, 12)
        );
    }

    #[test]
    fn refined_hits_are_the_same_from_the_cache_and_decoded_from_the_frames() {
        let (_tmp, built) = stored();
        let (_, takes) = fixture();
        // Both as after a restart: every feature decoded from the stored frames; one keeps
        // every take's rows, the other none (each search decodes its candidates again).
        let cached = Index::open(built.store().clone()).unwrap();
        cached.preload().unwrap();
        let uncached = Index::open(built.store().clone()).unwrap();
        uncached.set_max_feature_memory_bytes(0);
        uncached.preload().unwrap();
        assert_eq!(cached.feature_memory().0, 12);
        assert!(cached.feature_memory_parts().1 > 0);
        assert_eq!(uncached.feature_memory_parts().1, 0, "no rows kept");
        assert_eq!(
            cached.feature_memory_parts().0,
            uncached.feature_memory_parts().0,
            "the descriptors of every take stay regardless"
        );
        let mut compared = 0;
        for (t, r) in [(0, 100..340), (2, 400..700), (5, 0..300), (3, 20..200)] {
            let q = cached.query_of_take(&window(&takes[t], r), None).unwrap();
            let sigs = cached.signatures(&q.leaves);
            let a = cached
                .search_with(&sigs, Some(&q.features), &refined())
                .unwrap();
            let b = uncached
                .search_with(&sigs, Some(&q.features), &refined())
                .unwrap();
            assert!(!a.hits.is_empty());
            assert!(a.stats.refine.as_ref().unwrap().window_candidates > 0);
            assert_eq!(a.hits, b.hits);
            compared += a.hits.len();
        }
        assert!(compared >= 12, "{compared} hits compared");
        // A cache of a few takes' rows, filled and emptied as the searches go: the same again.
        let one = cached.take_features(0).unwrap().unwrap().bytes();
        let small = Index::open(built.store().clone()).unwrap();
        small.set_max_feature_memory_bytes(3 * one);
        small.preload().unwrap();
        assert!(small.feature_memory_parts().1 <= 3 * one);
        let q = small
            .query_of_take(&window(&takes[1], 50..400), None)
            .unwrap();
        let sigs = small.signatures(&q.leaves);
        let a = cached
            .search_with(&sigs, Some(&q.features), &refined())
            .unwrap();
        let b = small
            .search_with(&sigs, Some(&q.features), &refined())
            .unwrap();
        assert_eq!(a.hits, b.hits);
        assert!(small.feature_memory_parts().1 <= 3 * one);
    }

    /// Before a preload the posting lists a search reads from the store are kept
    /// (`stored.rs`): the searches after answer from them as the store and a preloaded index
    /// do, and a write (an upload, a delete) drops them, so the next search sees it.
    #[test]
    fn lists_read_from_the_store_are_kept_until_a_write() {
        let (_tmp, built) = stored();
        let (_, takes) = fixture();
        let index = Index::open(built.store().clone()).unwrap();
        let params = SearchParams {
            k: 6,
            ..Default::default()
        };
        let answers = |i: &Index| {
            let mut out = Vec::new();
            for (t, r) in [(0, 100..340), (2, 400..700), (4, 0..250)] {
                let q = i.query_of_take(&window(&takes[t], r), None).unwrap();
                out.push(
                    i.search_signatures(&i.signatures(&q.leaves), &params)
                        .unwrap()
                        .hits,
                );
            }
            out
        };
        let fresh = |i: &Index| {
            let f = Index::open(i.store().clone()).unwrap();
            f.set_exhaustive(true);
            answers(&f)
        };
        let first = answers(&index);
        assert!(first.iter().all(|h| !h.is_empty()));
        let kept = index.stored.postings();
        assert!(kept > 0, "the lists read are kept");
        assert_eq!(answers(&index), first, "answered from the kept lists");
        assert_eq!(index.stored.postings(), kept, "nothing read again");
        assert_eq!(fresh(&index), first, "as read from the store");
        let pre = Index::open(built.store().clone()).unwrap();
        pre.preload().unwrap();
        assert_eq!(answers(&pre), first, "as preloaded");
        // An upload of a copy of take 0: dropped, and the copy is found.
        let mut copy = takes[0].clone();
        copy.name = "c-copy".into();
        let id = index.add_take_unflushed(&copy, &copy.name, None).unwrap();
        assert_eq!(index.stored.postings(), 0, "an upload drops the kept lists");
        let after = answers(&index);
        assert!(after[0].iter().any(|h| h.take == id), "{:?}", after[0]);
        assert_eq!(after, fresh(&index));
        index.delete(id).unwrap();
        assert_eq!(index.stored.postings(), 0, "a delete drops them");
        assert_eq!(answers(&index), first);
    }

    /// The queries the q-gram filter cannot prune (fewer symbols than `q`) verify only the
    /// takes holding one of their symbols (`unigram.rs`), from sled and preloaded, across an
    /// upload and a delete: the same hits as verifying every take.
    #[test]
    fn short_queries_verify_the_takes_holding_their_symbols_with_the_same_hits() {
        let (_tmp, built) = stored();
        let (_, takes) = fixture();
        // One level (the finest), so a search's scan is of that level's takes.
        let params = SearchParams {
            k: 6,
            widen: false,
            ..Default::default()
        };
        let q = built.config.q as usize;
        let mut queries = Vec::new();
        for t in takes {
            for from in (0..t.frames().saturating_sub(40)).step_by(37) {
                let lv = built.query_of_take(&window(t, from..from + 14), None);
                let sigs = built.signatures(&lv.unwrap().leaves);
                if (1..q).contains(&sigs[0].len()) {
                    queries.push(sigs);
                }
            }
        }
        assert!(queries.len() >= 10, "{}", queries.len());
        // Per query: the hits, and the takes a search verifies (brute force: those holding
        // one of its symbols).
        let check = |index: &Index, what: &str| -> usize {
            let every = Index::open(index.store().clone()).unwrap();
            every.set_exhaustive(true);
            let ids: Vec<TakeId> = index.store().takes().unwrap().iter().map(|t| t.0).collect();
            let mut fewer = 0;
            for sigs in &queries {
                let got = index.search_signatures(sigs, &params).unwrap();
                let want = every.search_signatures(sigs, &params).unwrap();
                assert_eq!(got.hits, want.hits, "{what}");
                assert!(got.stats.full_scan && want.stats.scan_takes == ids.len());
                let query = sigs[0].symbols();
                let holding = (ids.iter())
                    .filter(|&&id| {
                        let c = index.cached(id, 0).unwrap().unwrap();
                        c.symbols.iter().any(|s| query.contains(s))
                    })
                    .count();
                assert_eq!(got.stats.scan_takes, holding, "{what}");
                fewer += usize::from(holding < ids.len());
            }
            fewer
        };
        // Each index then takes an upload and a delete (one index writing at a time: the
        // other's memory would not see them), its lists built before them.
        let write = |index: &Index, gone: TakeId| {
            let mut copy = takes[1].clone();
            copy.name = format!("c-copy-{gone}");
            let blob = crate::codec::encode(&index.model, &copy, &Default::default())
                .unwrap()
                .bytes;
            let id = index
                .add_take_unflushed(&copy, &copy.name, Some(blob))
                .unwrap();
            check(index, "after an upload");
            assert!(index.delete(id).unwrap() && index.delete(gone).unwrap());
            check(index, "after a delete");
        };
        let pre = Index::open(built.store().clone()).unwrap();
        pre.preload().unwrap();
        assert!(pre.unigram_entries() > 0);
        assert!(
            check(&pre, "preloaded") > 0,
            "some query's symbols are not in every take"
        );
        write(&pre, 2);
        drop(pre);
        let sled = Index::open(built.store().clone()).unwrap();
        assert_eq!(sled.unigram_entries(), 0);
        assert!(check(&sled, "from sled") > 0);
        assert!(sled.unigram_entries() > 0, "built by the first scan");
        write(&sled, 3);
    }

    #[test]
    fn writes_during_a_load_are_in_the_postings_once() {
        let (_tmp, built) = stored();
        let (_, takes) = fixture();
        let mut extra = takes[4].clone();
        // A load that takes its snapshot, then sees a take added and one deleted, then
        // installs: the added take is in the postings once, the deleted one not at all.
        let loading = Index::open(built.store().clone()).unwrap();
        loading.begin_load();
        let snap = loading.postings_snapshot().unwrap();
        extra.name = "added-during-load".into();
        let blob = |t: &Take| {
            Some(
                crate::codec::encode(&built.model, t, &Default::default())
                    .unwrap()
                    .bytes,
            )
        };
        let added = loading.add_take(&extra, "test", blob(&extra)).unwrap();
        assert!(loading.delete(3).unwrap());
        loading.install_postings(snap).unwrap();
        loading.load.set(Phase::LoadingFeatures);
        loading.load_descriptors().unwrap();
        loading.load.set(Phase::Loaded);
        let fresh = Index::open(built.store().clone()).unwrap();
        fresh.preload().unwrap();
        assert_eq!(postings_of(&loading), postings_of(&fresh));
        let mut held: Vec<TakeId> = loading
            .descriptors
            .read()
            .unwrap()
            .keys()
            .copied()
            .collect();
        held.sort_unstable();
        let mut want: Vec<TakeId> = built.store().takes().unwrap().iter().map(|t| t.0).collect();
        want.sort_unstable();
        assert_eq!(held, want);
        assert!(held.contains(&added) && !held.contains(&3));
        // Postings already in memory (a second load) and a write between the snapshot and
        // the install: once, not twice.
        let snap = loading.postings_snapshot().unwrap();
        extra.name = "added-during-reload".into();
        loading.add_take(&extra, "test", blob(&extra)).unwrap();
        loading.install_postings(snap).unwrap();
        let fresh = Index::open(built.store().clone()).unwrap();
        fresh.preload().unwrap();
        assert_eq!(postings_of(&loading), postings_of(&fresh));
        // And a load running on its own thread while takes are added.
        let loading = std::sync::Arc::new(Index::open(built.store().clone()).unwrap());
        loading.begin_load();
        let l = loading.clone();
        let t = std::thread::spawn(move || l.load());
        for i in 0..3 {
            extra.name = format!("added-while-loading-{i}");
            loading.add_take(&extra, "test", blob(&extra)).unwrap();
        }
        t.join().unwrap().unwrap();
        let fresh = Index::open(built.store().clone()).unwrap();
        fresh.preload().unwrap();
        assert_eq!(postings_of(&loading), postings_of(&fresh));
        assert_eq!(
            loading.feature_memory().0,
            built.store().takes().unwrap().len()
        );
    }

    #[test]
    fn a_search_waits_for_what_it_needs_then_is_refused() {
        let (_tmp, built) = stored();
        let (_, takes) = fixture();
        let mut index = Index::open(built.store().clone()).unwrap();
        index.set_load_wait(Duration::from_millis(30));
        let q = index
            .query_of_take(&window(&takes[0], 100..340), None)
            .unwrap();
        let sigs = index.signatures(&q.leaves);
        index.begin_load();
        let plain = SearchParams::default();
        let refused = index.search(&q.leaves, &plain).unwrap_err();
        assert!(
            matches!(
                refused,
                SearchError::Loading {
                    phase: Phase::LoadingPostings,
                    ..
                }
            ),
            "{refused}"
        );
        index
            .install_postings(index.postings_snapshot().unwrap())
            .unwrap();
        index.load.set(Phase::LoadingFeatures);
        // The postings are in: an unrefined search is answered, a refined one waits.
        let early = index.search(&q.leaves, &plain).unwrap();
        assert!(!early.hits.is_empty());
        let refused = (index.search_with(&sigs, Some(&q.features), &refined())).unwrap_err();
        assert!(matches!(refused, SearchError::Loading { .. }), "{refused}");
        index.load_descriptors().unwrap();
        index.load.set(Phase::Loaded);
        assert!(index
            .search_with(&sigs, Some(&q.features), &refined())
            .is_ok());
        assert_eq!(early.hits, index.search(&q.leaves, &plain).unwrap().hits);
        index.fail_load("a test".into());
        let failed = index.search(&q.leaves, &plain).unwrap_err();
        assert!(matches!(failed, SearchError::LoadFailed(_)), "{failed}");
    }

    fn rows(n: usize) -> Arc<Features> {
        Arc::new(Features::from_rows(vec![1.0; n * 2], 2, 120.0, 8))
    }

    #[test]
    fn the_cache_drops_the_least_recently_used_past_its_limit() {
        let one = rows(10).bytes();
        let mut c = FeatureCache::new(3 * one);
        for id in 0..3 {
            c.put(id, rows(10));
        }
        assert!(c.get(0).is_some(), "0 is now the most recent");
        c.put(3, rows(10));
        assert!(c.get(1).is_none(), "1 was the least recently used");
        assert!(c.get(0).is_some() && c.get(2).is_some() && c.get(3).is_some());
        assert_eq!(c.usage(), (3, 3 * one));
        c.remove(2);
        assert_eq!(c.usage(), (2, 2 * one));
    }

    #[test]
    fn rows_larger_than_the_limit_are_not_kept() {
        let mut c = FeatureCache::new(rows(10).bytes() - 1);
        c.put(7, rows(10));
        assert_eq!(c.usage(), (0, 0));
        assert!(c.get(7).is_none());
    }

    #[test]
    fn a_wait_ends_when_the_phase_comes_or_the_time_runs_out() {
        let l = Arc::new(Load::default());
        l.set(Phase::LoadingPostings);
        let p = l.wait_for(|p| p == Phase::Loaded, Duration::from_millis(20));
        assert_eq!(p, Phase::LoadingPostings);
        let l2 = l.clone();
        let t = std::thread::spawn(move || {
            l2.wait_for(|p| p == Phase::Loaded, Duration::from_secs(30))
        });
        std::thread::sleep(Duration::from_millis(20));
        l.set(Phase::Loaded);
        assert_eq!(t.join().unwrap(), Phase::Loaded);
    }
}
