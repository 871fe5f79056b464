//! k-nearest subsequence search over cluster transition signatures (§5.3).
//!
//! The principal type is [`Index`]: a [`Store`] with the model it was built with. A query (a
//! take, a frame range of one, or frames of principal markers only) becomes per-frame leaves
//! and then a signature per level exactly as an indexed take did ([`Index::leaves_of_take`],
//! [`crate::signature`]). [`Index::search`] then, per level and edit-distance bound `e`:
//! 1. takes candidate regions from the n-gram index with the q-gram count filter
//!    (`filter`; it keeps every substring within `e`, and when its threshold is not positive
//!    every take is verified instead);
//! 2. verifies them by semi-global edit distance (Myers' bit-parallel algorithm, `matcher`),
//!    one hit per cluster of end positions within `e`, its start found by a reverse DP;
//! 3. ranks hits by edit distance (or, with [`Cost::Means`], by a weighted edit distance whose
//!    substitution cost is the distance between the two clusters' mean poses), keeps at most
//!    `per_take` per take, and returns the `k` best.
//!
//! Every substring within `e` is found, so the `k` best returned are the exact `k` nearest
//! (by unit edit distance) whenever at least `k` lie within `e`; with `e = 0` they are exact
//! matches. `e` starts at `m/16` (`m` the query's symbols; 0 under 16) and, while fewer than `k`
//! are found, is doubled up to the cap (default `m/2`); then the next coarser level of the tree is tried, its hits ranked after the finer ones.

pub mod ann;
pub mod dtw;
pub mod features;
pub(crate) mod filter;
pub(crate) mod matcher;
pub mod ngram;
pub mod refine;
pub mod resident;
mod stored;
pub mod suggest;
#[cfg(test)]
mod testing;
pub mod unigram;
mod verify;
pub mod window;
mod writes;

use crate::model::artifact::{self, ArtifactError};
use crate::model::{Model, ModelError};
use crate::signature::{self, Level, Signature, SymbolMap};
use crate::store::{IndexConfig, Store, StoreError, TakeId, TakeMeta};
use crate::take::Take;
use matcher::{Pattern, SubstitutionCost};
use rayon::prelude::*;
use refine::{Alignment, Features, RefineParams, RefineStats};
use serde::Serialize;
use std::collections::HashMap;
use std::ops::Range;
use std::sync::{Arc, RwLock};

/// Why an index could not be opened or a search answered.
#[derive(Debug, thiserror::Error)]
pub enum SearchError {
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The query take does not fit the model (it lacks its markers).
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The model the store holds does not load.
    #[error("the model stored in the index: {0}")]
    Artifact(#[from] ArtifactError),
    /// The query's frame range is not within the take.
    #[error("query frames {from}..{to} are outside the take's {frames} frames")]
    Range {
        /// First frame of the range.
        from: usize,
        /// Frame after the range's last.
        to: usize,
        /// Frames of the take.
        frames: usize,
    },
    /// The level index is not one of the configuration's levels.
    #[error("level {0} is not indexed")]
    Level(usize),
    /// Refinement was asked for a query without its feature trajectory.
    #[error("a refined search needs the query's feature trajectory")]
    NoFeatures,
    /// A stored take's frames do not decode (the take's id and why).
    #[error("the frames of stored take {0} cannot be decoded: {1}")]
    Decode(TakeId, String),
    /// The search needs what a background load ([`Index::load`]) has not brought in yet.
    #[error("the index is loading ({phase:?}, {takes_loaded} of {takes} takes' features): try again shortly")]
    Loading {
        /// Where the load is.
        phase: resident::Phase,
        /// Takes loaded so far.
        takes_loaded: usize,
        /// Takes to load.
        takes: usize,
    },
    /// The background load failed; the index answers no search (restart once fixed).
    #[error("the index failed to load: {0}")]
    LoadFailed(String),
}

/// A search's result.
pub type Result<T> = std::result::Result<T, SearchError>;

/// How hits are ranked among those within the edit-distance bound.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Cost {
    /// Unit edit distance; ties in take-id order.
    Unit,
    /// Unit edit distance, ties broken by the weighted distance of [`Cost::Means`].
    UnitThenMeans {
        /// Mean-pose distance at which a substitution costs 1, mm.
        scale_mm: f32,
    },
    /// Weighted edit distance: indels cost 1, substituting cluster `a` by `b` costs
    /// `min(1, d(a, b) / scale_mm)`, `d` the RMS per-marker distance of their mean poses.
    Means {
        /// Mean-pose distance at which a substitution costs 1, mm.
        scale_mm: f32,
    },
}

/// What a k-nearest subsequence search returns and how it ranks.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchParams {
    /// Hits returned, at most.
    pub k: usize,
    /// Largest edit distance accepted; default half the query's signature length (rounded down).
    pub max_distance: Option<u32>,
    /// Index into the configuration's levels to start at (0: the finest).
    pub level: usize,
    /// Widen `e` (and then the level) while fewer than `k` hits are found.
    pub widen: bool,
    /// Hits kept per take (0: no limit).
    pub per_take: usize,
    /// How hits within the bound are ranked.
    pub cost: Cost,
    /// Among hits of equal edit distance, prefer those whose durations fit the query's.
    pub durations: bool,
    /// Takes never returned (e.g. the query's own take).
    pub exclude: Vec<TakeId>,
    /// Only these takes are searched (sorted; `None`: every take).
    pub only: Option<Vec<TakeId>>,
    /// Re-rank the index's best candidates by DTW over feature trajectories
    /// ([`Index::search_with`]); `None`: the index's ranking.
    pub refine: Option<RefineParams>,
    /// No full scan (every take verified, when the filter's threshold is not positive) of a
    /// level holding more symbols than this, once some hit is found: the hits so far are the
    /// answer, no coarser level is tried (`None`: no limit).
    pub full_scan_max_symbols: Option<usize>,
}

impl SearchParams {
    /// Whether `take` may be searched and returned.
    pub fn admits(&self, take: TakeId) -> bool {
        !self.exclude.contains(&take)
            && self
                .only
                .as_ref()
                .is_none_or(|o| o.binary_search(&take).is_ok())
    }
}

impl Default for SearchParams {
    fn default() -> Self {
        SearchParams {
            k: 5,
            max_distance: None,
            level: 0,
            widen: true,
            per_take: 1,
            cost: Cost::UnitThenMeans { scale_mm: 30.0 },
            durations: true,
            exclude: Vec::new(),
            only: None,
            refine: None,
            full_scan_max_symbols: None,
        }
    }
}

/// One matching subsequence.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Hit {
    /// The matched take's id.
    pub take: TakeId,
    /// The matched take's name.
    pub name: String,
    /// Frames of the take the match covers.
    pub frames: Range<u32>,
    /// Symbols (runs) of the take's signature the match covers.
    pub runs: Range<u32>,
    /// Unit edit distance between the query's signature and the match.
    pub distance: u32,
    /// The weighted distance under [`Cost::Means`] / [`Cost::UnitThenMeans`], else `distance`.
    pub cost: f32,
    /// How far the match's durations are from the query's beyond a 1.25x speed change
    /// (`|ln ratio| - ln 1.25`, at least 0); ranks hits of equal distance when
    /// [`SearchParams::durations`] is set.
    pub duration_penalty: f32,
    /// The level the match was found at (`leaf`, `depth 8`, ...).
    pub level: String,
    /// After refinement: the DTW cost per query feature row (the Euclidean distance of the
    /// feature rows, principal markers and motion channels, mm; warping steps charged
    /// [`refine::RefineParams::warp`] times; for a query over `max_query_rows`, per row of the
    /// coarser rate it was aligned at).
    pub dtw_cost: Option<f32>,
    /// After refinement: the warp path and the speed of its segments.
    pub alignment: Option<Alignment>,
    /// The edit script from the query's signature to the hit's runs (finest level; see
    /// [`refine::edit_script`]).
    pub edits: Option<String>,
    /// It matched the query's mirror image ([`Index::search_mirrored`]).
    pub mirrored: bool,
    /// After a refined search of some parts of the body ([`RefineParams::parts`]): each
    /// part's mean distance along the warp path (mm per feature row), best first.
    pub parts: Vec<(String, f32)>,
}

/// What a search did: rounds, postings read, regions and symbols verified.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct SearchStats {
    /// Symbols of the query's signature at the finest level tried.
    pub query_symbols: usize,
    /// `(level, e)` pairs searched, in order.
    pub rounds: Vec<(String, u32)>,
    /// Postings read from the n-gram index.
    pub postings: usize,
    /// Candidate regions the filter kept.
    pub regions: usize,
    /// Of them, regions left unverified: their bound showed they hold none of the clusters
    /// the search keeps (`verify.rs`).
    pub regions_skipped: usize,
    /// Signature symbols the matcher verified over all regions.
    pub verified_symbols: usize,
    /// Some round found every take a candidate (the filter threshold was not positive).
    pub full_scan: bool,
    /// Of the full scans, the takes verified: those holding one of the query's symbols
    /// (`unigram.rs`), or every take.
    pub scan_takes: usize,
    /// A full scan was skipped ([`SearchParams::full_scan_max_symbols`]).
    pub full_scan_refused: bool,
    /// What refinement did, when it ran.
    pub refine: Option<RefineStats>,
    /// Time taken by the index's candidate search (ms), when refinement ran.
    pub filter_ms: Option<f64>,
}

/// The hits of a search, best first, and what it did.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct SearchResult {
    /// The hits, best first.
    pub hits: Vec<Hit>,
    /// What the search did.
    pub stats: SearchStats,
}

/// One level's inverted index in memory: n-gram to `(take, position)` postings.
type PostingLists = HashMap<Vec<u32>, Vec<(TakeId, u32)>>;

/// Every level's postings and the takes they hold, as read by [`Index::postings_snapshot`].
#[derive(Default)]
struct PostingsSnapshot {
    lists: Vec<PostingLists>,
    ids: Vec<std::collections::HashSet<TakeId>>,
}

/// A take classified and turned into signatures, ready to store.
pub struct Prepared {
    /// The take's record.
    pub meta: TakeMeta,
    /// One per level of the configuration, in its order.
    pub signatures: Vec<Signature>,
    /// Stored with the take, opaque here (see [`Store::import_info`]).
    pub import: Option<Vec<u8>>,
    /// The uploaded bytes, stored with the take, opaque here (see [`Store::original`]).
    pub original: Option<Vec<u8>>,
    /// Tags, content hash, idempotency key (see [`crate::store::TakeAttrs`]).
    pub attrs: Option<crate::store::TakeAttrs>,
    /// The feature trajectory refinement aligns (its descriptors kept in memory, its rows
    /// cached; not stored: decoded again from the frames when needed).
    pub features: Features,
}

/// A query: per-frame leaves (for the signatures) and the feature trajectory (for refinement).
#[derive(Debug, Clone)]
pub struct Query {
    /// Per frame, the leaf it classifies into (`None`: root or a principal marker missing).
    pub leaves: Vec<Option<u32>>,
    /// The feature trajectory refinement aligns.
    pub features: Features,
}

/// A verified end: (distance, take, end position, the take's cached symbols).
type Verified = (u32, TakeId, usize, Arc<Cached>);

struct Cached {
    sig: Signature,
    symbols: Vec<u32>,
}

/// A store opened for indexing and search at one model generation, with that generation's
/// model: it reads and writes that generation's parts only.
pub struct Index {
    store: Store,
    generation: crate::store::Generation,
    /// The model of the index's generation.
    pub model: Model,
    /// How the index was built (n-gram length, levels, signature parameters).
    pub config: IndexConfig,
    maps: Vec<SymbolMap>,
    /// Substitution costs per (level, scale in mm as f32 bits), made on first use.
    costs: RwLock<HashMap<(usize, u32), Arc<SubstitutionCost>>>,
    cache: RwLock<HashMap<(TakeId, usize), Arc<Cached>>>,
    names: RwLock<HashMap<TakeId, String>>,
    /// The inverted index in memory, per level, once [`Index::preload`] has run.
    postings: RwLock<Option<Vec<PostingLists>>>,
    /// Window descriptors per take (every take's once loaded; see [`resident`]).
    descriptors: Arc<RwLock<ann::Held>>,
    /// Inverted lists over the descriptors (see [`ann`]; built by a load, kept up by the
    /// writes under the `descriptors` lock, retrained on a thread of their own).
    ann: Arc<RwLock<Option<ann::WindowAnn>>>,
    /// Held by whoever builds lists for `ann`, so two builds never race.
    ann_build: Arc<std::sync::Mutex<()>>,
    /// The background retrain of the lists, while one runs (see [`Index::maintain_ann`]).
    ann_retrain: std::sync::Mutex<Option<std::thread::JoinHandle<()>>>,
    /// Run by the next background retrain between its build and its install (tests).
    ann_pause: std::sync::Mutex<Option<Box<dyn FnOnce() + Send>>>,
    /// How the lists are built.
    ann_config: ann::AnnConfig,
    /// Feature rows of the takes used last, for refinement (see [`resident::FeatureCache`]).
    rows: std::sync::Mutex<resident::FeatureCache>,
    /// A background load's state.
    load: resident::Load,
    /// How long a search waits for a background load ([`resident::LOAD_WAIT`] unless set).
    load_wait: std::time::Duration,
    /// Held shared by a write from its store write to its in-memory update, exclusively by a
    /// load installing its postings: a write is in the postings once, loaded or kept.
    gate: RwLock<()>,
    /// Rows per second of the feature trajectories ([`refine::FEATURE_FPS`] unless set).
    feature_fps: f64,
    /// What a feature row holds ([`features::FeatureSpec::of`] the model).
    spec: features::FeatureSpec,
    /// Verify every region and read every posting list ([`Index::set_exhaustive`]).
    exhaustive: std::sync::atomic::AtomicBool,
    /// Posting lists read from the store before a preload, kept (`stored.rs`).
    stored: stored::StoredLists,
    /// The takes holding each symbol, per level (`unigram.rs`): what a search the q-gram
    /// filter cannot prune verifies.
    unigrams: unigram::Unigrams,
}

impl Index {
    /// Binds `store` to a model (the model file's bytes) and configuration, or checks that it
    /// already is bound to the same; see [`Store::bind`].
    pub fn bind(store: Store, model_bytes: &[u8], config: Option<&IndexConfig>) -> Result<Index> {
        let model = artifact::from_bytes(model_bytes)?;
        let config = store.bind(model_bytes, config)?;
        let generation = store.generation()?;
        Ok(Index::with(store, generation, model, config))
    }

    /// Opens a bound store at the generation it serves, with that generation's model.
    pub fn open(store: Store) -> Result<Index> {
        let generation = store.generation()?;
        Index::open_at(store, generation)
    }

    /// Opens a store at generation `generation` (served, previous, or one being built).
    pub fn open_at(store: Store, generation: crate::store::Generation) -> Result<Index> {
        let bytes = store
            .model_bytes_of(generation)?
            .ok_or(StoreError::Unbound)?;
        let model = artifact::from_bytes(&bytes)?;
        let config = store.config()?.ok_or(StoreError::Unbound)?;
        Ok(Index::with(store, generation, model, config))
    }

    /// The model generation this index reads and writes.
    pub fn generation(&self) -> crate::store::Generation {
        self.generation
    }

    /// A take's compressed frames in this index's generation.
    pub fn frames_blob(&self, id: TakeId) -> Result<Option<Vec<u8>>> {
        Ok(self.store.frames_blob_in(self.generation, id)?)
    }

    /// A take's signature at `level` in this index's generation.
    pub fn signature(&self, id: TakeId, level: Level) -> Result<Option<Signature>> {
        Ok(self.store.signature_in(self.generation, id, level)?)
    }

    fn with(
        store: Store,
        generation: crate::store::Generation,
        model: Model,
        config: IndexConfig,
    ) -> Index {
        let maps: Vec<SymbolMap> = config
            .levels
            .iter()
            .map(|&l| SymbolMap::new(&model.tree, l))
            .collect();
        let spec = features::FeatureSpec::of(&model);
        Index {
            store,
            generation,
            config,
            maps,
            costs: Default::default(),
            cache: Default::default(),
            names: Default::default(),
            postings: Default::default(),
            descriptors: Default::default(),
            ann: Default::default(),
            ann_build: Default::default(),
            ann_retrain: Default::default(),
            ann_pause: Default::default(),
            ann_config: Default::default(),
            rows: std::sync::Mutex::new(resident::FeatureCache::new(
                resident::default_max_feature_memory_bytes() as usize,
            )),
            load: Default::default(),
            load_wait: resident::LOAD_WAIT,
            gate: Default::default(),
            feature_fps: refine::FEATURE_FPS,
            spec,
            exhaustive: Default::default(),
            stored: Default::default(),
            unigrams: Default::default(),
            model,
        }
    }

    /// Sets the rows per second of feature trajectories (for benchmarks; before any take is
    /// added or preloaded, as trajectories already held keep their rate).
    pub fn set_feature_fps(&mut self, fps: f64) {
        self.feature_fps = fps;
    }

    /// Rows per second of the feature trajectories.
    pub fn feature_fps(&self) -> f64 {
        self.feature_fps
    }

    /// What the feature rows hold.
    pub fn feature_spec(&self) -> &features::FeatureSpec {
        &self.spec
    }

    /// Sets what the feature rows hold (for benchmarks; before any take is added or
    /// preloaded, as trajectories already held keep theirs).
    pub fn set_feature_options(&mut self, opts: &features::FeatureOptions) {
        self.spec = features::FeatureSpec::with_options(&self.model, opts);
    }

    /// The full-rate feature trajectory (`frames × feature_spec().dims()`) of a take, padded to
    /// the model's markers (the rows refinement block-averages, and the DTW baseline's).
    pub fn trajectory(&self, take: &Take) -> Result<Vec<f32>> {
        let nt = self
            .model
            .normalise_take(&pad_to_model(&self.model, take))?;
        Ok(self.spec.trajectory(&self.model, &nt))
    }

    /// The mean-distance substitution costs of level `li` at `scale_mm`.
    pub fn substitution_cost(&self, li: usize, scale_mm: f32) -> Arc<SubstitutionCost> {
        let key = (li, scale_mm.to_bits());
        if let Some(c) = self.costs.read().expect("costs").get(&key) {
            return c.clone();
        }
        let c = Arc::new(SubstitutionCost::new(
            self.maps[li].symbol_means(&self.model.tree),
            scale_mm,
        ));
        self.costs.write().expect("costs").insert(key, c.clone());
        c
    }

    /// The store underneath.
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// The configuration's levels, the finest first.
    pub fn levels(&self) -> &[Level] {
        &self.config.levels
    }

    /// Per-frame leaves of `take` (or of its frames `range`), classified from its principal
    /// markers with the index's hysteresis. Markers the take lacks count as missing, so a take
    /// of the principal (and root) markers only is a valid query.
    pub fn leaves_of_take(
        &self,
        take: &Take,
        range: Option<Range<usize>>,
    ) -> Result<Vec<Option<u32>>> {
        let padded = pad_to_model(&self.model, take);
        let nt = self.model.normalise_take(&padded)?;
        let leaves = signature::classify(&self.model, &nt, &self.config.signature);
        match range {
            None => Ok(leaves),
            Some(r) if r.start <= r.end && r.end <= leaves.len() => Ok(leaves[r].to_vec()),
            Some(r) => Err(SearchError::Range {
                from: r.start,
                to: r.end,
                frames: leaves.len(),
            }),
        }
    }

    /// Per-frame leaves of frames of principal features (`frames × principal features`,
    /// normalised as the model's `principal_of` gives them).
    pub fn leaves_of_principal(&self, rows: &[f32]) -> Vec<Option<u32>> {
        signature::classify_principal(&self.model, rows, &self.config.signature)
    }

    /// The signature of per-frame leaves at each indexed level.
    pub fn signatures(&self, leaves: &[Option<u32>]) -> Vec<Signature> {
        self.maps
            .iter()
            .map(|m| Signature::of_level(leaves, m, &self.config.signature))
            .collect()
    }

    /// Classifies and stores a take; durable when this returns (see [`Store::put_take`]).
    pub fn add_take(
        &self,
        take: &Take,
        source: &str,
        frames_blob: Option<Vec<u8>>,
    ) -> Result<TakeId> {
        self.add_take_inner(take, source, frames_blob, true)
    }

    /// As [`Index::add_take`] but without the flush: call [`Store::flush`] after a bulk load.
    pub fn add_take_unflushed(
        &self,
        take: &Take,
        source: &str,
        frames_blob: Option<Vec<u8>>,
    ) -> Result<TakeId> {
        self.add_take_inner(take, source, frames_blob, false)
    }

    fn add_take_inner(
        &self,
        take: &Take,
        source: &str,
        frames_blob: Option<Vec<u8>>,
        flush: bool,
    ) -> Result<TakeId> {
        let p = self.prepare(take, source)?;
        self.put_prepared(p, frames_blob, flush)
    }

    /// Classifies a take and builds its signatures (no I/O; can run in parallel).
    pub fn prepare(&self, take: &Take, source: &str) -> Result<Prepared> {
        let q = self.query_of_take(take, None)?;
        let (leaves, features) = (q.leaves, q.features);
        let signatures = self.signatures(&leaves);
        Ok(Prepared {
            meta: TakeMeta {
                name: take.name.clone(),
                source: source.to_string(),
                fps: take.fps,
                frames: leaves.len() as u32,
                classified_frames: leaves.iter().filter(|l| l.is_some()).count() as u32,
            },
            signatures,
            import: None,
            original: None,
            attrs: None,
            features,
        })
    }

    /// A query from a take (or its frames `range`): per-frame leaves, as
    /// [`Index::leaves_of_take`], and the feature trajectory refinement aligns.
    pub fn query_of_take(&self, take: &Take, range: Option<Range<usize>>) -> Result<Query> {
        let padded = pad_to_model(&self.model, take);
        let nt = self.model.normalise_take(&padded)?;
        let leaves = signature::classify(&self.model, &nt, &self.config.signature);
        let d = self.spec.dims();
        let traj = self.spec.trajectory(&self.model, &nt);
        let r = match range {
            None => 0..leaves.len(),
            Some(r) if r.start <= r.end && r.end <= leaves.len() => r,
            Some(r) => {
                return Err(SearchError::Range {
                    from: r.start,
                    to: r.end,
                    frames: leaves.len(),
                })
            }
        };
        Ok(Query {
            leaves: leaves[r.clone()].to_vec(),
            features: Features::from_trajectory_at(
                &traj[r.start * d..r.end * d],
                d,
                take.fps,
                self.feature_fps,
            ),
        })
    }

    /// The feature trajectory of a stored take (its rows; its window descriptors are kept
    /// apart, see [`resident`]): from the cache, else decoded from its stored frames (and
    /// cached). `None` when the store holds no frames for it.
    pub fn take_features(&self, id: TakeId) -> Result<Option<Arc<Features>>> {
        if let Some(f) = self.rows.lock().expect("rows").get(id) {
            return Ok(Some(f));
        }
        let Some(f) = self.decode_features(id)? else {
            return Ok(None);
        };
        Ok(Some(self.keep_features(id, f)?))
    }

    /// Keeps a stored take's decoded features: its descriptors, and its rows in the cache;
    /// nothing when the take was deleted meanwhile (a delete forgets the take under the same
    /// lock after removing it from the store, so nothing of it is left behind).
    fn keep_features(&self, id: TakeId, mut f: Features) -> Result<Arc<Features>> {
        let d = window::Descriptors::take_from(&mut f);
        let f = Arc::new(f);
        let mut held = self.descriptors.write().expect("descriptors");
        if self.store.take(id)?.is_some() {
            let d = Arc::new(d);
            // New to the index (not decoded again after its rows left the cache): into the
            // lists too, as a write's windows go.
            if held.insert(id, d.clone()).is_none() {
                if let Some(a) = self.ann.write().expect("ann").as_mut() {
                    a.added(id, &d);
                }
            }
            self.rows.lock().expect("rows").put(id, f.clone());
        }
        Ok(f)
    }

    fn decode_features(&self, id: TakeId) -> Result<Option<Features>> {
        let Some(take) = self.decoded_take(id)? else {
            return Ok(None);
        };
        Ok(Some(self.query_of_take(&take, None)?.features))
    }

    /// A stored take decoded from its frames in this generation (`None`: none stored).
    pub fn decoded_take(&self, id: TakeId) -> Result<Option<Take>> {
        let Some(blob) = self.store.frames_blob_in(self.generation, id)? else {
            return Ok(None);
        };
        let take = crate::codec::decode(&self.model, &blob)
            .map_err(|e| SearchError::Decode(id, e.to_string()))?;
        Ok(Some(take))
    }

    /// Features held in memory: the takes with descriptors, and the bytes of the descriptors
    /// and of the cached rows together.
    pub fn feature_memory(&self) -> (usize, usize) {
        let d = self.descriptors.read().expect("descriptors");
        let rows = self.rows.lock().expect("rows").usage().1;
        (d.len(), d.values().map(|x| x.bytes()).sum::<usize>() + rows)
    }

    /// What [`Index::feature_memory`] holds, apart: (descriptor bytes, cached row bytes, the
    /// rows' limit).
    pub fn feature_memory_parts(&self) -> (usize, usize, usize) {
        let d = self.descriptors.read().expect("descriptors");
        let rows = self.rows.lock().expect("rows");
        (
            d.values().map(|x| x.bytes()).sum(),
            rows.usage().1,
            rows.limit(),
        )
    }

    /// Sets the bytes of feature rows kept in memory (see [`resident::FeatureCache`]); rows
    /// held beyond it are dropped.
    pub fn set_max_feature_memory_bytes(&self, bytes: usize) {
        *self.rows.lock().expect("rows") = resident::FeatureCache::new(bytes);
    }

    /// Stores a prepared take (atomically; durable when `flush`).
    pub fn put_prepared(
        &self,
        mut p: Prepared,
        frames_blob: Option<Vec<u8>>,
        flush: bool,
    ) -> Result<TakeId> {
        let mut features =
            std::mem::replace(&mut p.features, Features::from_trajectory(&[], 1, 0.0));
        // From the store write to the in-memory update: a load installing its postings
        // meanwhile sees this take in both or in neither.
        let _gate = self.gate.read().expect("gate");
        let replaced = self.store.take_id(&p.meta.name)?;
        let id = self.store.put_take_in(
            self.generation,
            crate::store::NewTake {
                meta: &p.meta,
                signatures: &p.signatures,
                frames_blob,
                import: p.import.as_deref(),
                original: p.original.take(),
                attrs: p.attrs.as_ref(),
            },
        )?;
        self.stored.changed();
        let symbols: Vec<Vec<u32>> = p.signatures.iter().map(|s| s.symbols()).collect();
        self.unigrams.added(id, &symbols);
        if flush {
            self.store.flush()?;
        }
        if let Some(old) = replaced {
            self.forget(old);
        }
        // Keep a preloaded in-memory index in step with the store.
        if let Some(lists) = self.postings.write().expect("postings").as_mut() {
            let q = self.config.q as usize;
            let mut cache = self.cache.write().expect("cache");
            for (li, sig) in p.signatures.iter().enumerate() {
                let symbols = sig.symbols();
                for (pos, g) in ngram::grams(&symbols, q) {
                    let list = lists[li].entry(g.to_vec()).or_default();
                    let at = list.partition_point(|&x| x < (id, pos));
                    list.insert(at, (id, pos));
                }
                cache.insert(
                    (id, li),
                    Arc::new(Cached {
                        sig: sig.clone(),
                        symbols,
                    }),
                );
            }
        }
        self.names.write().expect("names").insert(id, p.meta.name);
        let d = Arc::new(window::Descriptors::take_from(&mut features));
        {
            // The lists change under the descriptors' lock, as a rebuild installs its own.
            let mut held = self.descriptors.write().expect("descriptors");
            if let Some(a) = self.ann.write().expect("ann").as_mut() {
                a.added(id, &d);
            }
            held.insert(id, d);
        }
        self.rows.lock().expect("rows").put(id, Arc::new(features));
        self.maintain_ann();
        Ok(id)
    }

    /// Drops a deleted (or replaced) take from the in-memory caches and preloaded postings.
    pub fn forget(&self, id: TakeId) {
        self.stored.changed();
        self.unigrams.removed(id);
        self.names.write().expect("names").remove(&id);
        {
            let mut held = self.descriptors.write().expect("descriptors");
            if let (Some(d), Some(a)) = (held.remove(&id), self.ann.write().expect("ann").as_mut())
            {
                a.removed(id, &d);
            }
        }
        self.rows.lock().expect("rows").remove(id);
        self.cache
            .write()
            .expect("cache")
            .retain(|&(t, _), _| t != id);
        if let Some(lists) = self.postings.write().expect("postings").as_mut() {
            for map in lists.iter_mut() {
                map.retain(|_, list| {
                    list.retain(|&(t, _)| t != id);
                    !list.is_empty()
                });
            }
        }
    }

    /// Loads every signature and the inverted index into memory (a few bytes per run and per
    /// posting), and makes every take's window descriptors (its feature rows cached up to the
    /// limit, see [`resident`]); searches then read no storage but the rows of takes not
    /// cached. Writes through this index meanwhile and after keep it in step.
    pub fn preload(&self) -> Result<()> {
        let snapshot = self.postings_snapshot()?;
        self.install_postings(snapshot)?;
        self.build_unigrams();
        self.load_descriptors()?;
        if self.load.phase() == resident::Phase::Idle {
            self.load.set(resident::Phase::Loaded);
        }
        self.rebuild_ann();
        Ok(())
    }

    /// Fails a background load that cannot run (searches are refused with `why`).
    pub fn fail_load(&self, why: String) {
        self.load.fail(why);
    }

    /// Marks a background load begun: searches wait (up to [`resident::LOAD_WAIT`]) for what
    /// they need from now on, until [`Index::load`] has brought it in. Call it before the
    /// index is served, then run [`Index::load`] on a thread of its own.
    pub fn begin_load(&self) {
        self.load.set(resident::Phase::LoadingPostings);
    }

    /// [`Index::preload`] as a background load: the postings, then the descriptors, the
    /// phase moving on ([`Index::load_status`]) and waiting searches woken at each step. A
    /// failure fails the load (and every search after it) and is returned.
    pub fn load(&self) -> Result<()> {
        self.load_then(|| ())
    }

    /// [`Index::load`], calling `before_loaded` once everything is in, before the phase says
    /// so (the service hands the load's freed heap back there).
    /// The whole load runs on the retrain's pool of half the cores (`writes::on_retrain_pool`):
    /// its decoding reads the store, and the global pool is the requests' (estimates run on it).
    pub fn load_then(&self, before_loaded: impl FnOnce() + Send) -> Result<()> {
        let run = || -> Result<()> {
            let snapshot = self.postings_snapshot()?;
            self.install_postings(snapshot)?;
            self.build_unigrams();
            self.load.set(resident::Phase::LoadingFeatures);
            self.load_descriptors()?;
            before_loaded();
            self.load.set(resident::Phase::Loaded);
            // Searches meanwhile scan the windows exactly.
            self.rebuild_ann();
            Ok(())
        };
        writes::on_retrain_pool(run).inspect_err(|e| self.load.fail(e.to_string()))
    }

    /// Sets how long a search waits for a background load before it is refused.
    pub fn set_load_wait(&mut self, wait: std::time::Duration) {
        self.load_wait = wait;
    }

    /// Where a background load is.
    pub fn load_status(&self) -> resident::LoadStatus {
        self.load.status()
    }

    /// Waits (up to [`resident::LOAD_WAIT`]) until a background load has brought in what a
    /// search needs: the postings, and with `descriptors` every take's window descriptors.
    fn wait_loaded(&self, descriptors: bool) -> Result<()> {
        use resident::Phase;
        let ready = |p: Phase| match p {
            Phase::Idle | Phase::Loaded => true,
            Phase::LoadingFeatures => !descriptors,
            Phase::LoadingPostings | Phase::Failed => false,
        };
        if ready(self.load.phase()) {
            return Ok(());
        }
        let p = self.load.wait_for(ready, self.load_wait);
        if ready(p) {
            return Ok(());
        }
        let st = self.load.status();
        if p == Phase::Failed {
            return Err(SearchError::LoadFailed(st.error.unwrap_or_default()));
        }
        Err(SearchError::Loading {
            phase: p,
            takes_loaded: st.takes_loaded,
            takes: st.takes,
        })
    }

    /// Every level's postings and signatures as the store holds them now, read without
    /// holding writes up (see [`Index::install_postings`]).
    fn postings_snapshot(&self) -> Result<PostingsSnapshot> {
        let q = self.config.q as usize;
        let mut snap = PostingsSnapshot::default();
        for (li, &level) in self.config.levels.iter().enumerate() {
            let all = self.store.all_signatures_in(self.generation, level)?;
            let mut cache = self.cache.write().expect("cache");
            let mut map: PostingLists = HashMap::new();
            let mut ids = std::collections::HashSet::new();
            for (id, sig) in all {
                let symbols = sig.symbols();
                for (pos, g) in ngram::grams(&symbols, q) {
                    map.entry(g.to_vec()).or_default().push((id, pos));
                }
                cache.insert((id, li), Arc::new(Cached { sig, symbols }));
                ids.insert(id);
            }
            for v in map.values_mut() {
                v.sort_unstable();
            }
            snap.lists.push(map);
            snap.ids.push(ids);
        }
        Ok(snap)
    }

    /// Installs a snapshot's postings, brought up to the store's takes under the write gate
    /// (no write between its store write and its in-memory update): takes stored since the
    /// snapshot are added, takes deleted since are dropped, so each stored take is in the
    /// postings exactly once, and the writes after keep them in step.
    fn install_postings(&self, mut snap: PostingsSnapshot) -> Result<()> {
        let q = self.config.q as usize;
        let _gate = self.gate.write().expect("gate");
        // The lists kept from store reads serve no search once every list is in memory.
        self.stored.changed();
        let takes = self.store.takes()?;
        let now: std::collections::HashSet<TakeId> = takes.iter().map(|t| t.0).collect();
        for (li, &level) in self.config.levels.iter().enumerate() {
            let (map, seen) = (&mut snap.lists[li], &snap.ids[li]);
            if seen.iter().any(|id| !now.contains(id)) {
                map.retain(|_, list| {
                    list.retain(|(t, _)| now.contains(t));
                    !list.is_empty()
                });
            }
            for &id in now.iter().filter(|id| !seen.contains(id)) {
                let Some(sig) = self.store.signature_in(self.generation, id, level)? else {
                    continue;
                };
                let symbols = sig.symbols();
                for (pos, g) in ngram::grams(&symbols, q) {
                    let list = map.entry(g.to_vec()).or_default();
                    let at = list.partition_point(|&x| x < (id, pos));
                    list.insert(at, (id, pos));
                }
                let c = Arc::new(Cached { sig, symbols });
                self.cache.write().expect("cache").insert((id, li), c);
            }
        }
        (self.cache.write().expect("cache")).retain(|(t, _), _| now.contains(t));
        *self.postings.write().expect("postings") = Some(snap.lists);
        let mut names = self.names.write().expect("names");
        names.clear();
        names.extend(takes.into_iter().map(|(id, m)| (id, m.name)));
        Ok(())
    }

    /// Makes the window descriptors of every stored take that has none yet, decoding its
    /// frames one take per thread at a time (the memory of a decoded take per thread, not of
    /// all; the rows go to the cache), with the load's progress.
    fn load_descriptors(&self) -> Result<()> {
        // Progress counts every stored take, those given descriptors when they were written
        // (a first start's bootstrap, uploads before the load) already done.
        let (missing, total): (Vec<TakeId>, usize) = {
            let d = self.descriptors.read().expect("descriptors");
            let stored = self.store.takes()?;
            let total = stored.len();
            let missing = (stored.into_iter())
                .map(|t| t.0)
                .filter(|id| !d.contains_key(id))
                .collect();
            (missing, total)
        };
        let already = total - missing.len();
        let done = std::sync::atomic::AtomicUsize::new(already);
        self.load.progress(already, total);
        missing.par_iter().try_for_each(|&id| {
            if let Some(f) = self.decode_features(id)? {
                self.keep_features(id, f)?;
            }
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            self.load.progress(n, total);
            Ok::<_, SearchError>(())
        })?;
        Ok(())
    }

    fn cached(&self, id: TakeId, li: usize) -> Result<Option<Arc<Cached>>> {
        if let Some(c) = self.cache.read().expect("cache").get(&(id, li)) {
            return Ok(Some(c.clone()));
        }
        let Some(sig) = self
            .store
            .signature_in(self.generation, id, self.config.levels[li])?
        else {
            return Ok(None);
        };
        let symbols = sig.symbols();
        let c = Arc::new(Cached { sig, symbols });
        self.cache
            .write()
            .expect("cache")
            .insert((id, li), c.clone());
        Ok(Some(c))
    }

    /// Symbols of level `li` held in memory (`None` before [`Index::preload`]: `preloaded`
    /// says, read by the caller, who may hold the postings).
    fn level_symbols(&self, li: usize, preloaded: bool) -> Option<usize> {
        if !preloaded {
            return None;
        }
        let cache = self.cache.read().expect("cache");
        Some(
            cache
                .iter()
                .filter(|((_, l), _)| *l == li)
                .map(|(_, c)| c.symbols.len())
                .sum(),
        )
    }

    /// The name of a take.
    pub fn name(&self, id: TakeId) -> Result<String> {
        if let Some(n) = self.names.read().expect("names").get(&id) {
            return Ok(n.clone());
        }
        let n = self.store.take(id)?.map(|m| m.name).unwrap_or_default();
        self.names.write().expect("names").insert(id, n.clone());
        Ok(n)
    }

    /// The `k` nearest subsequences to a query given as per-frame leaves.
    pub fn search(&self, leaves: &[Option<u32>], params: &SearchParams) -> Result<SearchResult> {
        let sigs = self.signatures(leaves);
        self.search_signatures(&sigs, params)
    }

    /// The `k` nearest subsequences to a query given as one signature per indexed level.
    pub fn search_signatures(
        &self,
        sigs: &[Signature],
        params: &SearchParams,
    ) -> Result<SearchResult> {
        let mut result = self.index_search(sigs, params)?;
        for h in &mut result.hits {
            h.edits = self.edits(sigs, h)?;
        }
        Ok(result)
    }

    /// [`Index::search_signatures`] without the edit scripts.
    fn index_search(&self, sigs: &[Signature], params: &SearchParams) -> Result<SearchResult> {
        self.index_search_in(sigs, params, false)
    }

    /// [`Index::index_search`]; with `other_sources` (a refined search's candidates, which
    /// the window descriptors propose too) a full scan over
    /// [`SearchParams::full_scan_max_symbols`] is refused even when nothing is found yet
    /// (a query of one or two symbols, where the filter cannot prune: at 10M frames such a
    /// scan verified 1.27M symbols, 190-280 ms, and proposed takes in id order), and the next
    /// coarser level is tried instead.
    fn index_search_in(
        &self,
        sigs: &[Signature],
        params: &SearchParams,
        other_sources: bool,
    ) -> Result<SearchResult> {
        if params.level >= self.config.levels.len() {
            return Err(SearchError::Level(params.level));
        }
        self.wait_loaded(false)?;
        let mut result = SearchResult::default();
        result.stats.query_symbols = sigs[params.level].len();
        // Held for the search: the hits read the lists in place.
        let memory = self.postings.read().expect("postings");
        let last_level = if params.widen {
            self.config.levels.len()
        } else {
            params.level + 1
        };
        #[allow(clippy::needless_range_loop)]
        for li in params.level..last_level {
            let symbols = sigs[li].symbols();
            let m = symbols.len() as u32;
            if m == 0 {
                continue;
            }
            let cap = params.max_distance.unwrap_or(m / 2);
            let schedule: Vec<u32> = if params.widen {
                // From m/16 (0 for queries under 16 symbols), doubling up to the cap.
                let mut e = (m / 16).min(cap);
                let mut s = vec![e];
                e = (2 * e).max(1);
                while e < cap {
                    s.push(e);
                    e = e.saturating_mul(2);
                }
                s.push(cap);
                s.dedup();
                s
            } else {
                vec![cap]
            };
            let mut ranked = Vec::new();
            let q = self.config.q as usize;
            // The q-gram hits of the query, read once for all the rounds of this level.
            let stored;
            let qhits = match memory.as_ref() {
                Some(lists) => LevelHits::Lists(filter::Lists::new(&symbols, q, |g| {
                    lists[li].get(g).map(|v| v.as_slice())
                })),
                None if self.exhaustive() => LevelHits::Read(self.hits_from_store(li, &symbols)?),
                None => {
                    let grams = filter::query_grams(&symbols, q).into_iter().map(|g| g.0);
                    stored = self.stored_lists(li, grams)?;
                    LevelHits::Stored(filter::Lists::new(&symbols, q, |g| {
                        stored.get(g).map(|v| v.as_slice())
                    }))
                }
            };
            for &e in &schedule {
                // Past the filter's reach every take is verified anyway: go straight to the cap.
                let e = if filter::threshold(&symbols, q, e).is_none() {
                    // A full scan is refused beyond `full_scan_max_symbols` once anything is
                    // found: the hits so far stand.
                    if let Some(max) = params.full_scan_max_symbols {
                        if (other_sources || !(result.hits.is_empty() && ranked.is_empty()))
                            && self
                                .level_symbols(li, memory.is_some())
                                .is_some_and(|n| n > max)
                        {
                            result.stats.full_scan_refused = true;
                            break;
                        }
                    }
                    cap
                } else {
                    e
                };
                let (qsig, stats) = (&sigs[li], &mut result.stats);
                let hits = self.search_level(li, qsig, e, params, &qhits, stats)?;
                ranked = select(hits, &result.hits, params);
                if result.hits.len() + ranked.len() >= params.k || e == cap {
                    break;
                }
            }
            result.stats.postings += qhits.postings();
            result.hits.extend(ranked);
            // A refused full scan ends the search once something is found: the coarser level
            // would cost as much.
            if result.hits.len() >= params.k
                || (result.stats.full_scan_refused && !result.hits.is_empty())
            {
                break;
            }
        }
        result.hits.truncate(params.k);
        for h in &mut result.hits {
            h.name = self.name(h.take)?;
        }
        Ok(result)
    }

    /// The edit script of a hit against the query's signature at the hit's level.
    fn edits(&self, sigs: &[Signature], h: &Hit) -> Result<Option<String>> {
        let Some(li) = self
            .config
            .levels
            .iter()
            .position(|l| l.to_string() == h.level)
        else {
            return Ok(None);
        };
        let Some(c) = self.cached(h.take, li)? else {
            return Ok(None);
        };
        let r = h.runs.start as usize..(h.runs.end as usize).min(c.symbols.len());
        Ok(refine::edit_script(&sigs[li].symbols(), &c.symbols[r]))
    }

    /// A search of [`Index::search_signatures`], refined when `params.refine` says so: the
    /// index's best `candidates` hits become regions of their takes' feature trajectories,
    /// re-ranked by DTW against `features` (the query's, see [`Index::query_of_take`]); see
    /// [`refine`].
    pub fn search_with(
        &self,
        sigs: &[Signature],
        features: Option<&Features>,
        params: &SearchParams,
    ) -> Result<SearchResult> {
        let Some(rp) = &params.refine else {
            return self.search_signatures(sigs, params);
        };
        let full_query = features.ok_or(SearchError::NoFeatures)?;
        if params.level >= self.config.levels.len() {
            return Err(SearchError::Level(params.level));
        }
        // The window and sketch sources read every take's descriptors.
        self.wait_loaded(rp.window_candidates > 0 || rp.sketch_candidates > 0)?;
        let (mut res, mut st) = self.refine_candidates(sigs, full_query, params, rp)?;
        let mut full: HashMap<TakeId, Arc<Features>> = HashMap::new();
        for h in &res.hits {
            if let std::collections::hash_map::Entry::Vacant(v) = full.entry(h.take) {
                if let Some(f) = self.take_features(h.take)? {
                    v.insert(f);
                }
            }
        }
        // Some parts of the body: the query and the candidates cut to their values.
        let keep = rp.part_values();
        let (projected, fine) = if keep.is_empty() {
            (None, full.clone())
        } else {
            let cut = |f: &Features| Arc::new(features::project_features(f, &keep));
            let fine = full.iter().map(|(&id, f)| (id, cut(f))).collect();
            (Some(features::project_features(full_query, &keep)), fine)
        };
        let qf = projected.as_ref().unwrap_or(full_query);
        // A long query is aligned at a coarser rate (its regions too), the warp path at the
        // full rate.
        let factor = rp.coarsening(qf.len());
        let mut feats = fine.clone();
        let coarse_query = (factor > 1).then(|| qf.coarsened(factor));
        let q_used = coarse_query.as_ref().unwrap_or(qf);
        if factor > 1 {
            for f in feats.values_mut() {
                *f = Arc::new(f.coarsened(factor));
            }
        }
        let regions = refine::regions(
            res.hits.iter().enumerate().filter_map(|(rank, h)| {
                let f = feats.get(&h.take)?;
                Some((h.take, rank, f.as_ref(), f.rows_of(h.frames.clone())))
            }),
            q_used.len(),
            rp.widen,
        );
        let mut candidate_takes: Vec<TakeId> = res.hits.iter().map(|h| h.take).collect();
        candidate_takes.sort_unstable();
        candidate_takes.dedup();
        st.candidates = res.hits.len();
        st.candidate_takes = candidate_takes;
        let refined = refine::refine(q_used, &regions, params.k, rp, &mut st);
        let mut hits = Vec::with_capacity(params.k);
        for r in &refined {
            let f = &feats[&r.take];
            let frames = f.frames_of(r.rows.clone());
            let mut hit = self.refined_hit(&res.hits[r.rank], r, frames.clone())?;
            if rp.align {
                let f = &fine[&r.take];
                hit.alignment = refine::align(qf, f, f.rows_of(frames), rp.warp);
            }
            if let (Some(a), false) = (&hit.alignment, rp.parts.is_empty()) {
                hit.parts = features::part_costs(full_query, &full[&r.take], &a.path, &rp.parts);
            }
            hits.push(hit);
        }
        // Short of k refined (a budget that ran out): the index's next hits, unrefined.
        for h in std::mem::take(&mut res.hits) {
            if hits.len() >= params.k {
                break;
            }
            if !hits.iter().any(|x: &Hit| x.take == h.take) {
                hits.push(h);
            }
        }
        for h in &mut hits {
            h.edits = self.edits(sigs, h)?;
        }
        res.hits = hits;
        res.stats.refine = Some(st);
        Ok(res)
    }

    /// The hit of refined match `r` (frames `frames`) of the index's candidate `src`.
    fn refined_hit(&self, src: &Hit, r: &refine::Refined, frames: Range<u32>) -> Result<Hit> {
        let c = self.cached(r.take, 0)?;
        let runs = c.as_ref().map_or(0..0, |c| runs_covering(&c.sig, &frames));
        Ok(Hit {
            take: r.take,
            name: src.name.clone(),
            frames,
            runs: runs.start as u32..runs.end as u32,
            distance: src.distance,
            cost: src.cost,
            duration_penalty: src.duration_penalty,
            level: self.config.levels[0].to_string(),
            dtw_cost: Some(r.cost),
            alignment: None,
            edits: None,
            mirrored: false,
            parts: Vec::new(),
        })
    }

    /// A refined search ([`Index::search_with`]) of the query and of its mirror image
    /// (`mirrored`: the query's signatures and features with left and right swapped, from
    /// [`Index::query_of_take`] of the mirrored take), merged: each take's better match by
    /// DTW cost, the mirror's marked [`Hit::mirrored`], k best.
    pub fn search_mirrored(
        &self,
        query: (&[Signature], &Features),
        mirrored: (&[Signature], &Features),
        params: &SearchParams,
    ) -> Result<SearchResult> {
        let mut res = self.search_with(query.0, Some(query.1), params)?;
        let other = self.search_with(mirrored.0, Some(mirrored.1), params)?;
        let key = |h: &Hit| h.dtw_cost.unwrap_or(f32::INFINITY);
        for mut h in other.hits {
            h.mirrored = true;
            match res.hits.iter().position(|x| x.take == h.take) {
                Some(i) if key(&res.hits[i]) <= key(&h) => {}
                Some(i) => res.hits[i] = h,
                None => res.hits.push(h),
            }
        }
        res.hits
            .sort_by(|a, b| key(a).total_cmp(&key(b)).then(a.take.cmp(&b.take)));
        res.hits.truncate(params.k);
        Ok(res)
    }

    /// The filter step of a refined search: the index's candidates at a looser bound, a share
    /// from the next coarser level, and those of the window (and sketch) sources; with the
    /// filter's time in the result's stats and the sources' counts in the refine stats.
    fn refine_candidates(
        &self,
        sigs: &[Signature],
        qf: &Features,
        params: &SearchParams,
        rp: &RefineParams,
    ) -> Result<(SearchResult, RefineStats)> {
        let t0 = std::time::Instant::now();
        let m = sigs[params.level].len() as u32;
        // A looser bound than the index's own (every substring within the query's length is
        // a candidate), so the widening reaches takes whose signature shares little.
        let cand = SearchParams {
            k: rp.candidates.max(params.k),
            per_take: rp.per_take,
            max_distance: Some(params.max_distance.unwrap_or(m)),
            refine: None,
            // The leaf-mean tie-break orders hits DTW re-ranks anyway; it is the costly part
            // of a search for many hits.
            cost: Cost::Unit,
            full_scan_max_symbols: params.full_scan_max_symbols.or(Some(FULL_SCAN_MAX_SYMBOLS)),
            ..params.clone()
        };
        let others = rp.window_candidates > 0 || rp.sketch_candidates > 0;
        let mut res = self.index_search_in(sigs, &cand, others)?;
        // A share of the candidates from the next coarser level, whose clusters tolerate more
        // variation of style (takes already found are excluded there).
        let coarse = (rp.coarse_share.clamp(0.0, 1.0) * cand.k as f32).round() as usize;
        if coarse > 0 && params.level + 1 < self.config.levels.len() {
            self.coarse_candidates(sigs, &cand, coarse, others, &mut res)?;
        }
        // The second candidate source: the takes nearest by window descriptors.
        let (window_candidates, window_ms) = self.window_hits(sigs, qf, params, rp, &mut res)?;
        // The third (off by default): the takes nearest by DTW of the sketches.
        let (sketch_candidates, sketch_ms, sketch_cells) =
            self.sketch_hits(sigs, qf, params, rp, &mut res)?;
        res.stats.filter_ms = Some(t0.elapsed().as_secs_f64() * 1e3);
        let st = RefineStats {
            window_candidates,
            window_ms,
            sketch_candidates,
            sketch_ms,
            sketch_cells,
            ..Default::default()
        };
        Ok((res, st))
    }

    /// Replaces the last `coarse` of the `cand.k` candidates in `res` by the best `coarse` of
    /// the next coarser level (takes already found excluded).
    fn coarse_candidates(
        &self,
        sigs: &[Signature],
        cand: &SearchParams,
        coarse: usize,
        others: bool,
        res: &mut SearchResult,
    ) -> Result<()> {
        res.hits.truncate(cand.k - coarse);
        let mut exclude = cand.exclude.clone();
        exclude.extend(res.hits.iter().map(|h| h.take));
        let more = self.index_search_in(
            sigs,
            &SearchParams {
                k: coarse,
                level: cand.level + 1,
                exclude,
                ..cand.clone()
            },
            others,
        )?;
        res.hits.extend(more.hits);
        res.stats.rounds.extend(more.stats.rounds);
        res.stats.regions += more.stats.regions;
        res.stats.verified_symbols += more.stats.verified_symbols;
        res.stats.full_scan |= more.stats.full_scan;
        res.stats.scan_takes += more.stats.scan_takes;
        res.stats.full_scan_refused |= more.stats.full_scan_refused;
        Ok(())
    }

    /// Appends to `res` the best window of each of the `rp.window_candidates` takes nearest
    /// the query by window descriptors ([`window::nearest`]; every take's once loaded, see
    /// [`resident`]), as hits at the search's level with the query's edit distance inside the
    /// window. Returns the hits added and the time taken (ms).
    fn window_hits(
        &self,
        sigs: &[Signature],
        qf: &Features,
        params: &SearchParams,
        rp: &RefineParams,
        res: &mut SearchResult,
    ) -> Result<(usize, f64)> {
        if rp.window_candidates == 0 {
            return Ok((0, 0.0));
        }
        let t0 = std::time::Instant::now();
        let keep = rp.part_values();
        let near: Vec<(TakeId, Range<usize>)> = {
            let held = self.descriptors.read().expect("descriptors");
            let admitted = (held.iter())
                .filter(|(id, _)| params.admits(**id))
                .map(|(id, x)| (*id, x.as_ref()));
            // The lists where the query's length has them; exactly for a restricted set.
            let by_ann = (keep.is_empty() && params.only.is_none())
                .then(|| self.ann.read().expect("ann"))
                .and_then(|a| {
                    a.as_ref()?
                        .nearest(qf, &held, |id| params.admits(id), rp.window_candidates)
                });
            if let Some(near) = by_ann {
                near
            } else if keep.is_empty() {
                window::nearest(qf, admitted, rp.window_candidates)
            } else {
                window::nearest_masked(qf, admitted, rp.window_candidates, &keep)
            }
            .into_iter()
            .map(|n| (n.take, n.rows))
            .collect()
        };
        let added = self.nearest_hits(sigs, params, res, near)?;
        Ok((added, t0.elapsed().as_secs_f64() * 1e3))
    }

    /// Appends to `res` the match of each of the `rp.sketch_candidates` takes nearest the query
    /// by DTW of the sketches ([`refine::sketch_nearest`]), as [`Index::window_hits`] does.
    /// The sketches are made from every admitted take's rows, read through the cache (decoded
    /// from the frames when not cached): this source (off by default) costs a pass over the
    /// archive's rows per search. Returns the hits added, the time taken (ms) and the DP cells
    /// computed.
    fn sketch_hits(
        &self,
        sigs: &[Signature],
        qf: &Features,
        params: &SearchParams,
        rp: &RefineParams,
        res: &mut SearchResult,
    ) -> Result<(usize, f64, u64)> {
        if rp.sketch_candidates == 0 {
            return Ok((0, 0.0, 0));
        }
        let t0 = std::time::Instant::now();
        let mut ids: Vec<TakeId> = (self.descriptors.read().expect("descriptors").keys())
            .copied()
            .filter(|&id| params.admits(id))
            .collect();
        ids.sort_unstable();
        let mut feats = Vec::with_capacity(ids.len());
        for id in ids {
            if let Some(f) = self.take_features(id)? {
                feats.push((id, f));
            }
        }
        let mut cells = 0;
        let near: Vec<(TakeId, Range<usize>)> = refine::sketch_nearest(
            qf,
            feats.iter().map(|(id, f)| (*id, f.as_ref())),
            rp.sketch_candidates,
            rp.warp,
            &mut cells,
        )
        .into_iter()
        .map(|n| (n.take, n.rows))
        .collect();
        drop(feats);
        let added = self.nearest_hits(sigs, params, res, near)?;
        Ok((added, t0.elapsed().as_secs_f64() * 1e3, cells))
    }

    /// Appends to `res` a hit at the search's level for each `(take, rows)` of `near` (rows of
    /// its feature trajectory). Returns the hits added.
    fn nearest_hits(
        &self,
        sigs: &[Signature],
        params: &SearchParams,
        res: &mut SearchResult,
        near: Vec<(TakeId, Range<usize>)>,
    ) -> Result<usize> {
        let query = sigs[params.level].symbols();
        let pattern = Pattern::new(&query);
        let mut added = 0;
        for (take, rows) in near {
            let held = self.descriptors.read().expect("descriptors");
            let Some(frames) = held.get(&take).map(|d| d.frames_of(rows)) else {
                continue;
            };
            drop(held);
            self.push_candidate(&query, &pattern, params.level, take, frames, res)?;
            added += 1;
        }
        Ok(added)
    }

    /// Appends frames `frames` of take `take` to `res` as a candidate hit at level `li`, with
    /// the query's edit distance inside them.
    fn push_candidate(
        &self,
        query: &[u32],
        pattern: &Pattern,
        li: usize,
        take: TakeId,
        frames: Range<u32>,
        res: &mut SearchResult,
    ) -> Result<()> {
        let (runs, distance) = match self.cached(take, li)? {
            Some(c) => {
                let runs = runs_covering(&c.sig, &frames);
                let d = if query.is_empty() {
                    0
                } else {
                    let t = &c.symbols[runs.start..runs.end.min(c.symbols.len())];
                    pattern
                        .scores(t)
                        .into_iter()
                        .min()
                        .unwrap_or(query.len() as u32)
                };
                (runs, d)
            }
            None => (0..0, query.len() as u32),
        };
        res.hits.push(Hit {
            take,
            name: self.name(take)?,
            frames,
            runs: runs.start as u32..runs.end as u32,
            distance,
            cost: distance as f32,
            duration_penalty: 0.0,
            level: self.config.levels[li].to_string(),
            dtw_cost: None,
            alignment: None,
            edits: None,
            mirrored: false,
            parts: Vec::new(),
        });
        Ok(())
    }

    /// The q-gram hits of `query` at level `li`, read from the store (not preloaded).
    fn hits_from_store(&self, li: usize, query: &[u32]) -> Result<filter::Hits> {
        let level = self.config.levels[li];
        let q = self.config.q as usize;
        Ok(filter::Hits::collect_with(query, q, |g, sink| {
            for (take, j) in self.store.postings_in(self.generation, level, g)? {
                sink(take, j);
            }
            Ok::<_, StoreError>(())
        })?)
    }

    /// The entries of the lists of the takes holding each symbol ([`unigram`]; 4 bytes
    /// each, at most [`unigram::MAX_ENTRIES`]).
    pub fn unigram_entries(&self) -> usize {
        self.unigrams.entries()
    }

    /// Every level's lists of the takes holding each symbol ([`unigram`]), from the
    /// signatures in memory (after a preload, which holds every take's); not installed if a
    /// write came meanwhile (the first search that needs them builds them then).
    fn build_unigrams(&self) {
        let version = self.unigrams.version();
        let cache = self.cache.read().expect("cache");
        let levels: Vec<usize> = (0..self.config.levels.len()).collect();
        let takes = (cache.iter()).map(|(&(id, li), c)| (id, li, c.symbols.as_slice()));
        self.unigrams.install(&levels, takes, version);
    }

    /// The takes at level `li` holding one of `query`'s symbols, in id order ([`unigram`]):
    /// the lists held, else built now from every take's signature (read from the store if not
    /// in memory, and kept, as the full scan they replace would), `None` past their limit.
    fn unigram_takes(&self, li: usize, query: &[u32]) -> Result<Option<Vec<TakeId>>> {
        if self.unigrams.to_build(li) {
            let version = self.unigrams.version();
            let mut held = Vec::new();
            for (id, _) in self.store.takes()? {
                if let Some(c) = self.cached(id, li)? {
                    held.push((id, c));
                }
            }
            let takes = held.iter().map(|(id, c)| (*id, li, c.symbols.as_slice()));
            self.unigrams.install(&[li], takes, version);
        }
        Ok(self.unigrams.takes(li, query))
    }

    /// The regions the filter keeps at `e`, or, when its threshold is not positive, every take
    /// whole (a full scan): every take holding one of the query's symbols when `e` is below
    /// the query's length ([`unigram`]: no other take can hold a match within `e`).
    fn level_regions(
        &self,
        li: usize,
        qhits: &LevelHits,
        e: u32,
        stats: &mut SearchStats,
    ) -> Result<filter::Counted> {
        let counted = match qhits.counted(e) {
            Some(r) => r,
            // A gap matches nothing: a query with more gaps than `e` has no match within it.
            None if !self.exhaustive() && filter::gaps(qhits.query()) > e => {
                filter::Counted::whole(std::iter::empty(), qhits.query())
            }
            None => {
                stats.full_scan = true;
                let query = qhits.query();
                let old = filter::OLD_PATH.load(std::sync::atomic::Ordering::Relaxed);
                let named = match !self.exhaustive() && !old && (e as usize) < query.len() {
                    true => self.unigram_takes(li, query)?,
                    false => None,
                };
                if let Some(ids) = named {
                    stats.scan_takes += ids.len();
                    stats.regions += ids.len();
                    return Ok(filter::Counted::whole(ids, query));
                }
                let preloaded = matches!(qhits, LevelHits::Lists(_));
                let mut ids: Vec<TakeId> = if preloaded {
                    self.names.read().expect("names").keys().copied().collect()
                } else {
                    self.store.takes()?.into_iter().map(|(id, _)| id).collect()
                };
                ids.sort_unstable();
                stats.scan_takes += ids.len();
                filter::Counted::whole(ids, qhits.query())
            }
        };
        stats.regions += counted.regions.len();
        Ok(counted)
    }

    /// The hits within `e` at level `li`, ranked: every one that can be among the k best (of a
    /// very large group tied on distance, a bounded number).
    #[allow(clippy::too_many_arguments)]
    fn search_level(
        &self,
        li: usize,
        qsig: &Signature,
        e: u32,
        params: &SearchParams,
        qhits: &LevelHits,
        stats: &mut SearchStats,
    ) -> Result<Vec<Hit>> {
        let level = self.config.levels[li];
        let cost = params.cost;
        let qsymbols = qsig.symbols();
        let query = qsymbols.as_slice();
        stats.rounds.push((level.to_string(), e));
        let regions = self.level_regions(li, qhits, e, stats)?;
        let pattern = Pattern::new(query);
        let sub = match cost {
            Cost::Unit => None,
            Cost::Means { scale_mm } | Cost::UnitThenMeans { scale_mm } => {
                Some(self.substitution_cost(li, scale_mm))
            }
        };
        let mut hits = Vec::new();
        // Expand (start, frames, durations) only the clusters that can make the k best
        // (`verify::cut`); the verification leaves out the regions that hold none of them.
        let keep = 8 * params.k.max(1) * params.per_take.max(1);
        let stop = if self.exhaustive() { usize::MAX } else { keep };
        let mut found = self.verify(li, &regions, &pattern, e, stop, params, stats)?;
        verify::cut(&mut found, keep);
        let starts = matcher::Starts::new(query);
        for (d, take, end, c) in found {
            let (start, ds) = starts.best_start(&c.symbols, end);
            let d = ds.min(d);
            hits.push(Hit {
                take,
                name: String::new(),
                frames: c.sig.frame_range(start..end),
                runs: start as u32..end as u32,
                distance: d,
                cost: d as f32,
                level: level.to_string(),
                duration_penalty: duration_penalty(qsig, &c.sig, start..end),
                dtw_cost: None,
                alignment: None,
                edits: None,
                mirrored: false,
                parts: Vec::new(),
            });
        }
        let dur = |h: &Hit| {
            if params.durations {
                h.duration_penalty
            } else {
                0.0
            }
        };
        let order = |a: &Hit, b: &Hit| (a.take, a.runs.start).cmp(&(b.take, b.runs.start));
        let unit = |a: &Hit, b: &Hit| a.distance.cmp(&b.distance).then(dur(a).total_cmp(&dur(b)));
        hits.sort_by(|a, b| unit(a, b).then(order(a, b)));
        if let Some(sc) = &sub {
            // The weighted distance, for the hits where it can matter: all of them when it
            // ranks (it can reorder any two), else the leading ones tied with a neighbour.
            let upto = match cost {
                Cost::Means { .. } => hits.len(),
                _ => hits.len().min(8 * params.k.max(1) * params.per_take.max(1)),
            };
            let tied: Vec<bool> = (0..upto)
                .map(|i| {
                    let same = |j: usize| unit(&hits[i], &hits[j]).is_eq();
                    matches!(cost, Cost::Means { .. })
                        || (i > 0 && same(i - 1))
                        || (i + 1 < hits.len() && same(i + 1))
                })
                .collect();
            let mut memo = HashMap::new();
            for (h, _) in hits[..upto].iter_mut().zip(&tied).filter(|(_, &t)| t) {
                let c = self.cached(h.take, li)?.expect("cached above");
                let lo = (h.runs.start as usize).saturating_sub(e as usize);
                let hi = (h.runs.end as usize + e as usize).min(c.symbols.len());
                h.cost =
                    matcher::weighted_semi_global_memo(query, &c.symbols[lo..hi], sc, &mut memo).0;
            }
            match cost {
                Cost::Means { .. } => hits
                    .sort_by(|a, b| a.cost.total_cmp(&b.cost).then(unit(a, b)).then(order(a, b))),
                _ => hits[..upto]
                    .sort_by(|a, b| unit(a, b).then(a.cost.total_cmp(&b.cost)).then(order(a, b))),
            }
        }
        Ok(hits)
    }
}

/// How far the durations of the match (runs `runs` of `db`) are from the query's, beyond a
/// 1.25x speed change. The query's first and last runs are cut by its window, so with three or
/// more runs on both sides the interior runs are compared (frames of the query's runs
/// `1..m-1` against the match's); otherwise the query must fit in the match: only a query
/// longer than 1.25 times the match is penalised.
pub fn duration_penalty(q: &Signature, db: &Signature, runs: Range<usize>) -> f32 {
    let tol = 1.25f32.ln();
    let m = q.runs.len();
    if m == 0 || runs.is_empty() {
        return 0.0;
    }
    let span = |s: &Signature, r: Range<usize>| -> f32 {
        s.runs[r]
            .iter()
            .map(|x| x.len() as f32)
            .sum::<f32>()
            .max(1.0)
    };
    if m >= 3 && runs.len() >= 3 {
        let ratio = span(q, 1..m - 1) / span(db, runs.start + 1..runs.end - 1);
        (ratio.ln().abs() - tol).max(0.0)
    } else {
        let ratio = span(q, 0..m) / span(db, runs);
        (ratio.ln() - tol).max(0.0)
    }
}

/// A query's q-gram hits at one level: over the lists in memory (read rarest first, see
/// [`filter::Lists`]), or read from the store.
enum LevelHits<'a> {
    Lists(filter::Lists<'a>),
    /// Lists read from the store (or kept from an earlier read, `stored.rs`).
    Stored(filter::Lists<'a>),
    Read(filter::Hits),
}

impl LevelHits<'_> {
    fn counted(&self, e: u32) -> Option<filter::Counted> {
        match self {
            LevelHits::Lists(l) | LevelHits::Stored(l) => l.counted(e),
            LevelHits::Read(h) => h.counted(e),
        }
    }

    fn query(&self) -> &[u32] {
        match self {
            LevelHits::Lists(l) | LevelHits::Stored(l) => l.query(),
            LevelHits::Read(h) => h.query(),
        }
    }

    fn postings(&self) -> usize {
        match self {
            LevelHits::Lists(l) | LevelHits::Stored(l) => l.postings.get(),
            LevelHits::Read(h) => h.postings,
        }
    }
}

/// Searches take the fourth pass's path ([`filter::OLD_PATH`]; for measuring, the same hits).
pub fn set_old_path(on: bool) {
    filter::OLD_PATH.store(on, std::sync::atomic::Ordering::Relaxed);
}

/// A refined search's candidate search scans every take of a level only up to this many
/// symbols (about 850,000 frames of CMU BVH at the finest level); beyond, the hits found before
/// the full scan stand (no coarser level either). At 2.5M frames the full scan was 90% of a
/// refined search's time, and the coarser level after it most of the rest.
pub const FULL_SCAN_MAX_SYMBOLS: usize = 100_000;

/// The runs of `sig` overlapping frames `frames`.
fn runs_covering(sig: &Signature, frames: &Range<u32>) -> Range<usize> {
    let s = sig.runs.partition_point(|r| r.end <= frames.start);
    let e = sig.runs.partition_point(|r| r.start < frames.end).max(s);
    s..e
}

/// Ranked `hits` less those over frames an earlier (finer-level) hit already covers, at most
/// `per_take` per take counting the earlier ones.
fn select(hits: Vec<Hit>, earlier: &[Hit], params: &SearchParams) -> Vec<Hit> {
    let mut per: HashMap<TakeId, usize> = HashMap::new();
    for h in earlier {
        *per.entry(h.take).or_default() += 1;
    }
    let mut out: Vec<Hit> = Vec::new();
    for h in hits {
        if out.len() + earlier.len() >= params.k {
            break;
        }
        let overlaps = earlier.iter().chain(&out).any(|o| {
            o.take == h.take && o.frames.start < h.frames.end && h.frames.start < o.frames.end
        });
        let n = per.entry(h.take).or_default();
        if overlaps || (params.per_take > 0 && *n >= params.per_take) {
            continue;
        }
        *n += 1;
        out.push(h);
    }
    out
}

/// The take with every model marker it lacks added as missing, so the model can normalise it.
pub fn pad_to_model(model: &Model, take: &Take) -> Take {
    let lacking: Vec<&String> = model
        .labels
        .iter()
        .filter(|l| take.point_index(l).is_none())
        .collect();
    if lacking.is_empty() {
        return take.clone();
    }
    let (n, p) = (take.frames(), take.points());
    let q = p + lacking.len();
    let mut positions_mm = Vec::with_capacity(n * q * 3);
    let mut missing = Vec::with_capacity(n * q);
    for f in 0..n {
        positions_mm.extend_from_slice(&take.positions_mm[f * p * 3..(f + 1) * p * 3]);
        positions_mm.extend(std::iter::repeat_n(f32::NAN, lacking.len() * 3));
        missing.extend_from_slice(&take.missing[f * p..(f + 1) * p]);
        missing.extend(std::iter::repeat_n(true, lacking.len()));
    }
    let mut labels = take.labels.clone();
    labels.extend(lacking.into_iter().cloned());
    Take {
        name: take.name.clone(),
        fps: take.fps,
        labels,
        positions_mm,
        missing,
    }
}
