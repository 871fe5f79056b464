//! A new model generation trained on what the store holds: [`build`] trains a model on the
//! stored takes (their originals where kept, else their decoded frames), writes every take's
//! signatures and compressed frames into a new generation beside the served one, and returns a
//! [`Built`] generation; [`Built::switch`] carries over the takes written meanwhile and makes
//! it the served one (see [`crate::store`], "Generations"). [`rollback`] does the same for the
//! generation kept from before the last switch.
//!
//! The caller decides what "meanwhile" means: the HTTP service holds its write lock across
//! [`Built::switch`] and the swap of the served index, so that no upload is prepared with one
//! generation's model and committed after the switch; `mocapdb retrain` runs with the service
//! stopped (sled admits one process).
//!
//! Readers never see a half-built generation: an [`Index`] reads the generation it was opened
//! at, and the store switches in one batch. An error (or a crash) before the switch leaves the
//! served generation as it was; the half-built one is swept ([`Store::abandon_generation`], or
//! at the next open).

use crate::codec::{self, EncodeOptions};
use crate::import::{ImportInfo, ImportOptions};
use crate::model::{self, artifact, Model, NoProgress, TrainConfig, TrainingSet};
use crate::original::Original;
use crate::search::Index;
use crate::store::{CarriedTake, Generation, Store, TakeId, TakeMeta};
use crate::take::Take;
use rayon::prelude::*;
use serde::Serialize;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Reads a JSON-frames original into a take in `model`'s labels (the service's frames parser;
/// the library has none of its own).
pub type JsonReader = dyn Fn(&[u8], &Model, &str) -> std::result::Result<Take, String> + Sync;

/// Largest original read back for a retrain (bytes uploaded); the service's body limit is far
/// below it.
pub const MAX_ORIGINAL_BYTES: u64 = 4 << 30;

/// Default bound on a retrain's training frames: 2,000,000 frames (4.6 hours at 120 fps),
/// about 2 GB of training set for 41 markers.
pub const MAX_TRAINING_FRAMES: usize = 2_000_000;

/// How a retrain trains.
#[derive(Debug, Clone, Default)]
pub struct RetrainOptions {
    /// How the new model is trained (tree, leaves, tolerance, seed).
    pub train: TrainConfig,
    /// Train on at most this many takes (a deterministic sample by take, seeded by
    /// `train.tree.seed`); every take is re-encoded whatever the sample.
    pub sample_takes: Option<usize>,
    /// Train on takes holding at most this many frames in all (in a seeded shuffle's order,
    /// a take that would pass the budget is skipped; none fitting is refused): the training
    /// set is held in memory, at least 1 KB per frame for 41 markers (3 f64 per marker).
    /// 0: [`MAX_TRAINING_FRAMES`].
    pub max_training_frames: usize,
    /// How files are read when the import recorded with a take does not say (the service's
    /// `[import]` settings).
    pub import: ImportOptions,
}

/// Why a retrain or rollback did not happen; the served generation is then as it was.
#[derive(Debug, thiserror::Error)]
pub enum RetrainError {
    /// The store holds no takes to train on.
    #[error("the store holds no takes: upload some before retraining")]
    Empty,
    /// A rollback was asked for but no generation is kept from before the last switch.
    #[error("no generation is kept from before the last retrain: nothing to roll back to")]
    NoPrevious,
    /// Another retrain or rollback is building a generation (the one given).
    #[error("a retrain is running already (generation {0} is being built)")]
    Running(Generation),
    /// Every take alone holds more frames than the training budget.
    #[error("no take fits the training budget of {budget} frames: raise max_training_frames")]
    TooLarge {
        /// The budget, frames ([`RetrainOptions::max_training_frames`], or its default).
        budget: usize,
    },
    /// A stored take could not be read back (its original does not parse, it has neither an
    /// original nor frames, its frames do not decode) or encoded with the new model.
    #[error("take {id} ({name}): {reason}")]
    Take {
        /// Id of the take.
        id: TakeId,
        /// Name of the take.
        name: String,
        /// What went wrong with it.
        reason: String,
    },
    /// Reading or writing the store failed.
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    /// Opening a generation's index or preparing a take's signatures failed.
    #[error(transparent)]
    Search(#[from] crate::search::SearchError),
    /// Building the training set or training the model failed.
    #[error(transparent)]
    Model(#[from] model::ModelError),
}

type Result<T> = std::result::Result<T, RetrainError>;

/// Takes done of takes to do, for a progress report.
#[derive(Debug, Default)]
pub struct Progress {
    /// Takes done in the current phase.
    pub done: AtomicUsize,
    /// Takes the current phase has to do.
    pub total: AtomicUsize,
    /// `training`, `encoding`, `switching`, then `done`.
    pub phase: std::sync::Mutex<&'static str>,
}

impl Progress {
    fn phase(&self, p: &'static str) {
        *self.phase.lock().unwrap_or_else(|e| e.into_inner()) = p;
    }
}

/// One take's figures in the old and new generation.
#[derive(Debug, Clone, Serialize)]
pub struct TakeFigures {
    /// Id of the take.
    pub id: TakeId,
    /// Name of the take.
    pub name: String,
    /// Read from its original (else from the old generation's decoded frames).
    pub from_original: bool,
    /// Frames × the model's markers × 12 (f32 x, y, z).
    pub raw_bytes: u64,
    /// Compressed frames in the old and the new generation.
    pub old_bytes: u64,
    /// Compressed frames in the new generation.
    pub new_bytes: u64,
    /// `raw_bytes / old_bytes` (0 with no old frames).
    pub old_ratio: f64,
    /// `raw_bytes / new_bytes`.
    pub new_ratio: f64,
    /// Frames that had a leaf (root and principal markers present) under the old model.
    pub old_classified_frames: u32,
    /// The same under the new model.
    pub new_classified_frames: u32,
}

/// What a retrain (or rollback) did.
#[derive(Debug, Clone, Serialize)]
pub struct RetrainReport {
    /// The generation served before the switch.
    pub old_generation: Generation,
    /// The generation served after it.
    pub new_generation: Generation,
    /// Fingerprint of the old generation's model file (16 hex digits).
    pub old_fingerprint: String,
    /// Fingerprint of the new generation's model file.
    pub new_fingerprint: String,
    /// Leaves of the old model's tree.
    pub old_leaves: usize,
    /// Leaves of the new model's tree.
    pub new_leaves: usize,
    /// Takes the model was trained on (all, or the sample).
    pub trained_on_takes: usize,
    /// Frames in the training set (0 for a rollback).
    pub trained_on_frames: usize,
    /// The new model's training report (`null` for a rollback).
    pub training: Option<model::TrainReport>,
    /// Takes read from their originals, and from decoded frames (stored before originals were
    /// kept): the latter are within ε of their capture, not equal to it.
    pub from_originals: usize,
    /// Takes read from the old generation's decoded frames.
    pub from_decoded: usize,
    /// Takes written into the new generation, those carried over at the switch included.
    pub encoded: usize,
    /// Of those, the takes carried over at the switch (written while the retrain ran).
    pub carried_at_switch: usize,
    /// Compression ratio over all takes (raw f32 bytes / stored bytes), old and new.
    pub old_ratio: f64,
    /// Compression ratio over all takes in the new generation.
    pub new_ratio: f64,
    /// Every take written into the new generation, by id.
    pub takes: Vec<TakeFigures>,
    /// Calibrations fitted on a stored take's frames, fitted again with the new model after
    /// the switch (they belong to one model).
    pub calibrations_refit: Vec<String>,
    /// Calibrations that could not be (fitted on frames sent with a request, which the store
    /// does not keep, or whose take is gone), with why: they answer 409 until fitted again.
    pub calibrations_left: Vec<(String, String)>,
    /// Wall time from the start of the build to the end of the switch, seconds.
    pub seconds: f64,
}

/// A generation written beside the served one, not yet switched to.
pub struct Built {
    index: Index,
    old: Index,
    report: RetrainReport,
    json: &'static JsonReader,
    import: ImportOptions,
    started: Instant,
}

/// Trains a model on the store's takes and writes every take into a new generation. Nothing
/// readers see changes until [`Built::switch`].
pub fn build(
    store: &Store,
    opts: &RetrainOptions,
    json: &'static JsonReader,
    progress: &Progress,
) -> Result<Built> {
    let started = Instant::now();
    let sample = training_sample(store, opts, progress)?;
    let old = Index::open(store.clone())?;
    let reader = Reader {
        store,
        old: &old,
        json,
        import: &opts.import,
    };
    let training: Vec<Take> = sample
        .par_iter()
        .map(|(id, meta)| {
            let t = reader.read(*id, meta).map(|(t, _)| t);
            progress.done.fetch_add(1, Ordering::Relaxed);
            t
        })
        .collect::<Result<_>>()?;
    // The performers the uploads' sources named, for the cross-validation's folds.
    let performers = sample
        .iter()
        .map(|(id, _)| Ok(crate::ingest::import_info(&old, *id)?.and_then(|i| i.performer)))
        .collect::<Result<Vec<_>>>()?;
    let labels = old.model.labels.clone();
    let set = TrainingSet::build_with(&training, &labels, old.model.profile.clone())?
        .with_performers(performers);
    let (new_model, training_report) = model::train(&set, &opts.train, &NoProgress)?;
    drop(training);
    let bytes = artifact::to_bytes(&new_model);
    let gen = store.begin_generation(&bytes, "retrain", None)?;
    let trained = Trained {
        bytes: &bytes,
        takes: sample.len(),
        report: training_report,
        started,
    };
    fill_generation(store, gen, Some(old), trained, opts, json, progress)
}

/// The takes a build trains on ([`sample`] within the options' budget), the progress set to
/// training them; [`RetrainError::Running`] while another build runs, `Empty` without takes,
/// `TooLarge` when none fits.
fn training_sample(
    store: &Store,
    opts: &RetrainOptions,
    progress: &Progress,
) -> Result<Vec<(TakeId, TakeMeta)>> {
    if let Some(b) = store.generations().building {
        return Err(RetrainError::Running(b));
    }
    let takes = store.takes()?;
    if takes.is_empty() {
        return Err(RetrainError::Empty);
    }
    progress.phase("training");
    let budget = match opts.max_training_frames {
        0 => MAX_TRAINING_FRAMES,
        n => n,
    };
    let sample = sample(&takes, opts.sample_takes, budget, opts.train.tree.seed);
    if sample.is_empty() {
        return Err(RetrainError::TooLarge { budget });
    }
    progress.total.store(sample.len(), Ordering::Relaxed);
    Ok(sample)
}

/// What a build trained, for its report.
struct Trained<'a> {
    bytes: &'a [u8],
    takes: usize,
    report: model::TrainReport,
    started: Instant,
}

/// Writes every take into generation `gen` (just begun with `trained`'s model) and returns it
/// built; sweeps it on an error. `old`: the served generation (`None` for a store's first).
fn fill_generation(
    store: &Store,
    gen: Generation,
    old: Option<Index>,
    trained: Trained<'_>,
    opts: &RetrainOptions,
    json: &'static JsonReader,
    progress: &Progress,
) -> Result<Built> {
    let built = (|| {
        let index = Index::open_at(store.clone(), gen)?;
        // A first generation reads its takes back through itself (its model's labels are
        // theirs; it holds no frames of them yet).
        let first = old.is_none();
        let old = match old {
            Some(o) => o,
            None => Index::open_at(store.clone(), gen)?,
        };
        let mut report = RetrainReport {
            trained_on_takes: trained.takes,
            trained_on_frames: trained.report.frames,
            training: Some(trained.report),
            ..RetrainReport::before_filling(
                store,
                &old,
                &index,
                crate::store::fingerprint(trained.bytes),
            )?
        };
        if first {
            // Nothing was served before it.
            report.old_generation = 0;
            report.old_leaves = 0;
        }
        let mut built = Built {
            index,
            old,
            report,
            json,
            import: opts.import.clone(),
            started: trained.started,
        };
        built.fill(store, progress)?;
        Ok(built)
    })();
    if built.is_err() {
        store.abandon_generation(gen)?;
    }
    built
}

/// The first model of a store that holds takes but none (a body the service had no model of
/// when they were uploaded): trained on the takes' originals (read as their import recorded,
/// else with `opts.import`), on the markers every take has ([`model::default_marker_set`]),
/// read with the profile those labels name, which must be `body`'s. Every take is then
/// written into the store's first generation; [`Built::switch`] binds the store to it.
pub fn build_first(
    store: &Store,
    body: &str,
    opts: &RetrainOptions,
    json: &'static JsonReader,
    progress: &Progress,
) -> Result<Built> {
    let started = Instant::now();
    if store.is_bound() {
        return Err(RetrainError::Store(crate::store::StoreError::Bound));
    }
    let sample = training_sample(store, opts, progress)?;
    let training: Vec<Take> = sample
        .par_iter()
        .map(|(id, meta)| {
            let t = read_unbound(store, *id, meta, &opts.import);
            progress.done.fetch_add(1, Ordering::Relaxed);
            t
        })
        .collect::<Result<_>>()?;
    let performers = sample
        .iter()
        .map(|(id, _)| Ok(crate::ingest::import_info_in(store, *id)?.and_then(|i| i.performer)))
        .collect::<Result<Vec<_>>>()?;
    let labels = model::default_marker_set(&training);
    let set = TrainingSet::build(&training, &labels)?.with_performers(performers);
    if set.profile.name != body {
        return Err(RetrainError::Take {
            id: sample[0].0,
            name: sample[0].1.name.clone(),
            reason: format!(
                "the markers every take of the body has read as body {:?}, not {body:?}",
                set.profile.name
            ),
        });
    }
    let (new_model, training_report) = model::train(&set, &opts.train, &NoProgress)?;
    drop(training);
    let bytes = artifact::to_bytes(&new_model);
    let gen = store.begin_first_generation(&bytes, &crate::store::IndexConfig::default())?;
    let trained = Trained {
        bytes: &bytes,
        takes: sample.len(),
        report: training_report,
        started,
    };
    fill_generation(store, gen, None, trained, opts, json, progress)
}

/// A take of a store without a model, read from its original as its import recorded.
pub fn read_unbound(
    store: &Store,
    id: TakeId,
    meta: &TakeMeta,
    import: &ImportOptions,
) -> Result<Take> {
    let err = |reason: String| RetrainError::Take {
        id,
        name: meta.name.clone(),
        reason,
    };
    let stored = store.original(id)?.ok_or_else(|| {
        err("has no original (a take of a body without a model needs one)".into())
    })?;
    let o = Original::from_stored(&stored, MAX_ORIGINAL_BYTES).map_err(|e| err(e.to_string()))?;
    let info = crate::ingest::import_info_in(store, id)?;
    let mut take = parse_original(&o, info.as_ref(), import, &meta.name).map_err(err)?;
    take.name = meta.name.clone();
    Ok(take)
}

/// Makes the generation kept from before the last switch the served one again, first writing
/// into it the takes stored since (encoded with its model). Returns it built, to
/// [`Built::switch`].
pub fn rollback(store: &Store, json: &'static JsonReader, progress: &Progress) -> Result<Built> {
    let started = Instant::now();
    let gens = store.generations();
    if let Some(b) = gens.building {
        return Err(RetrainError::Running(b));
    }
    let prev = gens.previous.ok_or(RetrainError::NoPrevious)?;
    let old = Index::open(store.clone())?;
    let index = Index::open_at(store.clone(), prev)?;
    let new_fingerprint = store
        .generation_info(prev)?
        .map(|g| g.fingerprint)
        .unwrap_or_default();
    let report = RetrainReport::before_filling(store, &old, &index, new_fingerprint)?;
    let mut built = Built {
        index,
        old,
        report,
        json,
        import: ImportOptions::default(),
        started,
    };
    built.fill(store, progress)?;
    Ok(built)
}

impl RetrainReport {
    /// The report of a switch from `old` to `new` before any take is written: the generations,
    /// fingerprints and leaves, no training and every count zero.
    fn before_filling(
        store: &Store,
        old: &Index,
        new: &Index,
        new_fingerprint: String,
    ) -> Result<RetrainReport> {
        Ok(RetrainReport {
            old_generation: old.generation(),
            new_generation: new.generation(),
            old_fingerprint: store.fingerprint()?.unwrap_or_default(),
            new_fingerprint,
            old_leaves: old.model.tree.leaves.len(),
            new_leaves: new.model.tree.leaves.len(),
            trained_on_takes: 0,
            trained_on_frames: 0,
            training: None,
            from_originals: 0,
            from_decoded: 0,
            encoded: 0,
            carried_at_switch: 0,
            old_ratio: 0.0,
            new_ratio: 0.0,
            takes: Vec::new(),
            calibrations_refit: Vec::new(),
            calibrations_left: Vec::new(),
            seconds: 0.0,
        })
    }
}

impl Built {
    /// The generation written, served once [`Built::switch`]ed to.
    pub fn generation(&self) -> Generation {
        self.index.generation()
    }

    /// What the switch will report, so far.
    pub fn report(&self) -> &RetrainReport {
        &self.report
    }

    /// Writes every take the generation lacks, until none is left or a pass finds only takes
    /// written during the pass (those are carried at the switch).
    fn fill(&mut self, store: &Store, progress: &Progress) -> Result<()> {
        progress.phase("encoding");
        progress.done.store(0, Ordering::Relaxed);
        progress.total.store(0, Ordering::Relaxed);
        let gen = self.generation();
        for _pass in 0..3 {
            let missing = store.takes_missing_from(gen)?;
            if missing.is_empty() {
                break;
            }
            progress.total.fetch_add(missing.len(), Ordering::Relaxed);
            let figures: Vec<Option<TakeFigures>> = missing
                .par_iter()
                .map(|&id| {
                    let Some(c) = self.encode(store, id)? else {
                        return Ok(None);
                    };
                    let (parts, fig) = c;
                    let stored = store.put_generation_parts(
                        gen,
                        parts.id,
                        parts.classified_frames,
                        &parts.signatures,
                        parts.frames_blob,
                    )?;
                    progress.done.fetch_add(1, Ordering::Relaxed);
                    Ok(stored.then_some(fig))
                })
                .collect::<Result<_>>()?;
            for f in figures.into_iter().flatten() {
                self.count(f);
            }
        }
        store.flush()?;
        Ok(())
    }

    fn count(&mut self, f: TakeFigures) {
        if f.from_original {
            self.report.from_originals += 1;
        } else {
            self.report.from_decoded += 1;
        }
        self.report.encoded += 1;
        self.report.takes.push(f);
    }

    /// Reads take `id` and encodes it with this generation's model; `None` if it is gone.
    fn encode(&self, store: &Store, id: TakeId) -> Result<Option<(CarriedTake, TakeFigures)>> {
        let Some(meta) = store.take(id)? else {
            return Ok(None);
        };
        let reader = Reader {
            store,
            old: &self.old,
            json: self.json,
            import: &self.import,
        };
        let (take, from_original) = reader.read(id, &meta)?;
        let take_err = |reason: String| RetrainError::Take {
            id,
            name: meta.name.clone(),
            reason,
        };
        let encoded = codec::encode(&self.index.model, &take, &EncodeOptions::default())
            .map_err(|e| take_err(e.to_string()))?;
        let prepared = self.index.prepare(&take, &meta.source)?;
        let old_bytes = self.old.frames_blob(id)?.map_or(0, |b| b.len() as u64);
        let new_bytes = encoded.bytes.len() as u64;
        let raw_bytes = (take.frames() * self.index.model.labels.len() * 12) as u64;
        let fig = TakeFigures {
            id,
            name: meta.name.clone(),
            from_original,
            raw_bytes,
            old_bytes,
            new_bytes,
            old_ratio: ratio(raw_bytes, old_bytes),
            new_ratio: ratio(raw_bytes, new_bytes),
            old_classified_frames: meta.classified_frames,
            new_classified_frames: prepared.meta.classified_frames,
        };
        Ok(Some((
            CarriedTake {
                id,
                classified_frames: prepared.meta.classified_frames,
                signatures: prepared.signatures,
                frames_blob: encoded.bytes,
            },
            fig,
        )))
    }

    /// Carries over the takes written since [`build`] (holding off writers meanwhile) and
    /// makes this generation the served one. Returns its index (to serve) and the report.
    pub fn switch(mut self, store: &Store) -> Result<(Index, RetrainReport)> {
        let mut carried = Vec::new();
        let mut failed = None;
        store
            .switch_generation(self.generation(), |missing| {
                let mut out = Vec::new();
                for &id in missing {
                    match self.encode(store, id) {
                        Ok(Some((parts, fig))) => {
                            out.push(parts);
                            carried.push(fig);
                        }
                        Ok(None) => {}
                        Err(e) => {
                            failed = Some(e);
                            return Err(crate::store::StoreError::Generation(
                                self.index.generation(),
                                format!("take {id} could not be carried over"),
                            ));
                        }
                    }
                }
                Ok(out)
            })
            .map_err(|e| failed.take().unwrap_or(RetrainError::Store(e)))?;
        self.report.carried_at_switch = carried.len();
        for f in carried {
            self.count(f);
        }
        self.report.takes.sort_by_key(|f| f.id);
        let sum = |f: fn(&TakeFigures) -> u64| self.report.takes.iter().map(f).sum::<u64>();
        let (raw, old, new) = (
            sum(|f| f.raw_bytes),
            sum(|f| f.old_bytes),
            sum(|f| f.new_bytes),
        );
        self.report.old_ratio = ratio(raw, old);
        self.report.new_ratio = ratio(raw, new);
        self.refit_calibrations(store)?;
        self.report.seconds = self.started.elapsed().as_secs_f64();
        Ok((self.index, self.report))
    }

    /// Fits every calibration whose segment is a stored take's frames again, with this (now
    /// served) generation's model, on the take as a retrain reads it (its original where kept).
    fn refit_calibrations(&mut self, store: &Store) -> Result<()> {
        use crate::calibration::{Source, Stored};
        let fingerprint = store.fingerprint()?.unwrap_or_default();
        for (name, bytes) in store.calibrations()? {
            let mut stored: Stored = match serde_json::from_slice(&bytes) {
                Ok(s) => s,
                Err(e) => {
                    self.report
                        .calibrations_left
                        .push((name, format!("unreadable: {e}")));
                    continue;
                }
            };
            if stored.model_fingerprint == fingerprint {
                continue;
            }
            let Source::Take { take, from, to, .. } = stored.source else {
                self.report.calibrations_left.push((
                    name,
                    "fitted on frames sent with the request, which the store does not keep: fit it again".into(),
                ));
                continue;
            };
            let reader = Reader {
                store,
                old: &self.index,
                json: self.json,
                import: &self.import,
            };
            let refit = (|| -> std::result::Result<_, String> {
                let meta = store
                    .take(take)
                    .map_err(|e| e.to_string())?
                    .ok_or("its take is gone")?;
                let (t, _) = reader.read(take, &meta).map_err(|e| e.to_string())?;
                let model = &self.index.model;
                let norm = model.normalise_take(&t).map_err(|e| e.to_string())?;
                let poses = crate::calibration::complete_frames(&norm, from..to.min(t.frames()));
                crate::calibration::calibrate(
                    model,
                    stored.calibration.target,
                    stored.calibration.method,
                    &poses,
                )
                .map_err(|e| e.to_string())
            })();
            match refit {
                Ok(c) => {
                    stored.calibration = c;
                    stored.model_fingerprint = fingerprint.clone();
                    let bytes = serde_json::to_vec(&stored).expect("calibrations serialise");
                    if store.replace_calibration(&name, &bytes)? {
                        self.report.calibrations_refit.push(name);
                    }
                }
                Err(why) => self.report.calibrations_left.push((name, why)),
            }
        }
        Ok(())
    }
}

fn ratio(raw: u64, stored: u64) -> f64 {
    if stored == 0 {
        0.0
    } else {
        raw as f64 / stored as f64
    }
}

/// Reads a stored take back: from its original, else from the served generation's frames.
struct Reader<'a> {
    store: &'a Store,
    old: &'a Index,
    json: &'a JsonReader,
    import: &'a ImportOptions,
}

impl Reader<'_> {
    fn read(&self, id: TakeId, meta: &TakeMeta) -> Result<(Take, bool)> {
        let err = |reason: String| RetrainError::Take {
            id,
            name: meta.name.clone(),
            reason,
        };
        if let Some(stored) = self.store.original(id)? {
            let o = Original::from_stored(&stored, MAX_ORIGINAL_BYTES)
                .map_err(|e| err(e.to_string()))?;
            let info = crate::ingest::import_info(self.old, id)?;
            let mut take = read_original(
                &o,
                info.as_ref(),
                self.import,
                &self.old.model,
                &meta.name,
                self.json,
            )
            .map_err(err)?;
            take.name = meta.name.clone();
            return Ok((take, true));
        }
        let blob = self
            .old
            .frames_blob(id)?
            .ok_or_else(|| err("has neither an original nor frames".into()))?;
        let mut take = codec::decode(&self.old.model, &blob).map_err(|e| err(e.to_string()))?;
        take.name = meta.name.clone();
        Ok((take, false))
    }
}

/// Reads an original as it was imported: the unit and profile recorded with the take (so a
/// reread decides the same), else `import`. Points of `model` the file lacks (a rig without
/// toes) are estimated by `model` as the take's storing did ([`crate::ingest::complete_lacking`]):
/// a retrain reads such a take with those points as the served model estimated them.
pub fn read_original(
    o: &Original,
    info: Option<&ImportInfo>,
    import: &ImportOptions,
    model: &Model,
    name: &str,
    json: &JsonReader,
) -> std::result::Result<Take, String> {
    if o.format == "json" {
        let file = o.part("file").ok_or("the original has no file part")?;
        return json(file, model, name);
    }
    let take = parse_original(o, info, import, name)?;
    if model.labels.iter().all(|l| take.labels.contains(l)) {
        return Ok(take);
    }
    crate::ingest::complete_lacking(model, &take)
        .map(|(t, _)| t)
        .map_err(|e| e.to_string())
}

/// A file original (C3D, BVH, ASF/AMC; not JSON frames) parsed as it was imported: the unit
/// and profile recorded with the take, else `import`'s.
pub fn parse_original(
    o: &Original,
    info: Option<&ImportInfo>,
    import: &ImportOptions,
    name: &str,
) -> std::result::Result<Take, String> {
    let mut opts = import.clone();
    if let Some(info) = info {
        if let Some(u) = &info.unit {
            opts.unit = Some(u.unit);
        }
        if let Some(p) = info.profile.as_deref() {
            if let Some(c) = crate::profile::ProfileChoice::builtin(p) {
                opts.profile = c;
            }
        }
    }
    let file = || {
        o.part("file")
            .ok_or_else(|| "the original has no file part".to_string())
    };
    let imported = match o.format.as_str() {
        "c3d" => crate::import::parse_bytes(crate::formats::Kind::C3d, name, file()?, &opts),
        "bvh" => crate::import::parse_bytes(crate::formats::Kind::Bvh, name, file()?, &opts),
        "amc" => {
            let asf = o.part("asf").ok_or("the original has no asf part")?;
            let amc = o.part("amc").ok_or("the original has no amc part")?;
            crate::import::parse_asf_amc(name, asf, amc, &opts)
        }
        f => {
            return Err(format!(
                "original of format {f:?} cannot be read without a model"
            ))
        }
    };
    imported.map(|i| i.take).map_err(|e| e.to_string())
}

/// At most `n` takes (all when `None`) holding at most `max_frames` frames in all, taken in a
/// seeded shuffle's order (so a sample is by take, and the same for the same store and seed),
/// returned in id order.
fn sample(
    takes: &[(TakeId, TakeMeta)],
    n: Option<usize>,
    max_frames: usize,
    seed: u64,
) -> Vec<(TakeId, TakeMeta)> {
    use rand::seq::SliceRandom;
    use rand::SeedableRng;
    let mut order: Vec<(TakeId, TakeMeta)> = takes.to_vec();
    let total: usize = takes.iter().map(|(_, m)| m.frames as usize).sum();
    if n.is_some_and(|n| n < takes.len()) || total > max_frames {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        order.shuffle(&mut rng);
    }
    let mut picked = Vec::new();
    let mut frames = 0usize;
    for t in order {
        if n.is_some_and(|n| picked.len() >= n) {
            break;
        }
        if frames + t.1.frames as usize > max_frames {
            continue;
        }
        frames += t.1.frames as usize;
        picked.push(t);
    }
    picked.sort_by_key(|(id, _)| *id);
    picked
}

#[cfg(test)]
mod tests {
    use super::*;

    fn takes(frames: &[u32]) -> Vec<(TakeId, TakeMeta)> {
        frames
            .iter()
            .enumerate()
            .map(|(i, &f)| {
                (
                    i as TakeId,
                    TakeMeta {
                        name: format!("t{i}"),
                        source: String::new(),
                        fps: 120.0,
                        frames: f,
                        classified_frames: f,
                    },
                )
            })
            .collect()
    }

    #[test]
    fn the_training_sample_is_by_take_seeded_and_within_the_frame_budget() {
        let all = takes(&[100, 200, 300, 400, 500, 600]);
        let ids = |v: Vec<(TakeId, TakeMeta)>| v.into_iter().map(|(i, _)| i).collect::<Vec<_>>();
        // Everything fits: every take, in order.
        assert_eq!(ids(sample(&all, None, 10_000, 1)), vec![0, 1, 2, 3, 4, 5]);
        // A count: that many, the same for the same seed, in id order.
        let a = ids(sample(&all, Some(3), 10_000, 1));
        assert_eq!(a.len(), 3);
        assert_eq!(a, ids(sample(&all, Some(3), 10_000, 1)));
        assert!(a.windows(2).all(|w| w[0] < w[1]));
        // A frame budget: never passed, and filled as far as whole takes allow.
        for seed in 0..20 {
            let s = sample(&all, None, 1000, seed);
            let f: u32 = s.iter().map(|(_, m)| m.frames).sum();
            assert!((500..=1000).contains(&f), "seed {seed}: {f}");
        }
        // Nothing fits: empty (build refuses it with TooLarge).
        assert!(sample(&all, None, 50, 1).is_empty());
    }
}
