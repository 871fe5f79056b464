//! One take into the database: classify and sign it, compress its frames, store everything in
//! one atomic, durable write. The HTTP service, `mocapdb index` and the first-start bootstrap
//! all go through [`ingest`], so a take is stored the same way whichever door it came in by.

use crate::codec::{self, CodecError, EncodeOptions};
use crate::import::ImportInfo;
use crate::original::Summary;
use crate::search::{Index, Prepared, SearchError};
use crate::store::TakeId;
use crate::take::Take;

/// Why a take could not be stored.
#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    /// Classifying, signing or storing the take failed.
    #[error(transparent)]
    Search(#[from] SearchError),
    /// Compressing the take's frames failed.
    #[error(transparent)]
    Codec(#[from] CodecError),
    /// The take lacks more of the model's points than can be estimated, or one that defines
    /// the root ([`complete_lacking`]).
    #[error("{take}: lacks the model's points {}: {why}", lacking.join(" "))]
    Lacking {
        /// The take's name.
        take: String,
        /// The model's points it lacks.
        lacking: Vec<String>,
        /// Why they cannot be estimated.
        why: String,
    },
}

/// Most of a model's points a take may lack and still go in, the rest estimated
/// ([`complete_lacking`]): a quarter (a rig without toes or clavicles; not one without arms).
pub const MAX_ESTIMATED_FRACTION: f64 = 0.25;

/// A take that lacks a few of the model's points (a rig without toe joints, a marker set one
/// marker short) as one with every point: the lacking points are estimated in every frame by
/// the model from the rest (`fill`: the principal-marker map, or the leaf subspace fitted to
/// what is there, held to bone lengths), and named in the answer. The take's own gaps stay
/// gaps. Refused ([`IngestError::Lacking`]) when a root point (the pelvis) is lacking, or more
/// than [`MAX_ESTIMATED_FRACTION`] of the points. A take lacking nothing is returned as it is.
pub fn complete_lacking(
    model: &crate::model::Model,
    take: &Take,
) -> Result<(Take, Vec<String>), IngestError> {
    let lacking: Vec<String> = (model.labels.iter())
        .filter(|l| !take.labels.contains(l))
        .cloned()
        .collect();
    if lacking.is_empty() {
        return Ok((take.clone(), lacking));
    }
    let refuse = |why: String| IngestError::Lacking {
        take: take.name.clone(),
        lacking: lacking.clone(),
        why,
    };
    let roots: Vec<&str> = (model.root.points().iter())
        .map(|&i| model.labels[i].as_str())
        .filter(|r| lacking.iter().any(|l| l == r))
        .collect();
    if !roots.is_empty() {
        return Err(refuse(format!(
            "{} define(s) the body's root and heading, which nothing else gives",
            roots.join(" ")
        )));
    }
    let most = (model.labels.len() as f64 * MAX_ESTIMATED_FRACTION).floor() as usize;
    if lacking.len() > most {
        return Err(refuse(format!(
            "{} of the model's {} points are lacking; at most {most} are estimated (is it the body this model is of?)",
            lacking.len(),
            model.labels.len()
        )));
    }
    // The take over the model's points, the lacking ones missing in every frame.
    let (n, m) = (take.frames(), model.labels.len());
    let mut padded = Take {
        name: take.name.clone(),
        fps: take.fps,
        labels: model.labels.clone(),
        positions_mm: vec![f32::NAN; n * m * 3],
        missing: vec![true; n * m],
    };
    let from: Vec<Option<usize>> = (model.labels.iter())
        .map(|l| take.labels.iter().position(|t| t == l))
        .collect();
    for f in 0..n {
        for (j, src) in from.iter().enumerate() {
            if let Some(i) = *src {
                let (a, b) = (f * take.points() + i, f * m + j);
                padded.positions_mm[3 * b..3 * b + 3]
                    .copy_from_slice(&take.positions_mm[3 * a..3 * a + 3]);
                padded.missing[b] = take.missing[a];
            }
        }
    }
    // Filled as a gap fill would, and only the lacking points taken from it.
    let opts = crate::fill::FillOptions {
        allow_jumps: true,
        ..Default::default()
    };
    let filled = crate::fill::fill(model, &padded, &opts)
        .map_err(|e| refuse(format!("they could not be estimated: {e}")))?;
    // Then each frame's lacking points from every point it has (gaps filled), where it has
    // them all: `estimate::lacking`.
    let idx: Vec<usize> = (0..m).filter(|&j| from[j].is_none()).collect();
    let norm = model
        .normalise_take(&filled.take)
        .map_err(|e| refuse(format!("they could not be estimated: {e}")))?;
    let cond = crate::estimate::lacking::conditional(model, &norm, &idx);
    for f in 0..n {
        let mut world = cond.as_ref().and_then(|c| c[f].clone());
        if let Some(w) = world.as_mut() {
            norm.roots[f].to_world(w);
        }
        for (k, &j) in idx.iter().enumerate() {
            let b = f * m + j;
            let xyz = match &world {
                Some(w) => &w[3 * k..3 * k + 3],
                None => &filled.take.positions_mm[3 * b..3 * b + 3],
            };
            padded.positions_mm[3 * b..3 * b + 3].copy_from_slice(xyz);
            padded.missing[b] = world.is_none() && filled.take.missing[b];
        }
    }
    Ok((padded, lacking))
}

/// What was stored.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Ingested {
    /// The stored take's id.
    pub id: TakeId,
    /// The take's name.
    pub name: String,
    /// Frames of the take.
    pub frames: u32,
    /// Frames that had a leaf (root and principal markers present).
    pub classified_frames: u32,
    /// Symbols of the finest-level signature.
    pub signature_length: usize,
    /// Bytes of the compressed frames.
    pub compressed_bytes: usize,
    /// Raw `f32` bytes (frames × markers × 3 × 4) over the compressed bytes.
    pub compression_ratio: f64,
    /// Largest per-frame RMS per-marker error of the decoded frames, mm; at most ε.
    pub max_frame_rms_mm: f64,
    /// What import decided (unit, profile), when the take came from a file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub import: Option<ImportInfo>,
}

/// A take prepared for storing: its signatures and its compressed frames (pure; parallel-safe).
pub struct Ready {
    prepared: Prepared,
    blob: Vec<u8>,
    stats: codec::CodecStats,
}

/// Classifies, signs and compresses `take` (no I/O).
pub fn prepare(index: &Index, take: &Take, source: &str) -> Result<Ready, IngestError> {
    prepare_imported(index, take, source, None)
}

/// [`prepare`], keeping what import decided with the take (JSON, so fields can be added).
pub fn prepare_imported(
    index: &Index,
    take: &Take,
    source: &str,
    import: Option<&ImportInfo>,
) -> Result<Ready, IngestError> {
    let encoded = codec::encode(&index.model, take, &EncodeOptions::default())?;
    let mut prepared = index.prepare(take, source)?;
    prepared.import = import.map(|i| serde_json::to_vec(i).expect("import info always serialises"));
    Ok(Ready {
        prepared,
        blob: encoded.bytes,
        stats: encoded.stats,
    })
}

impl Ready {
    /// Keeps `original` (the uploaded bytes) with the take, in its stored form.
    pub fn keep_original(&mut self, original: &crate::original::Original) {
        self.keep_stored_original(original.to_stored());
    }

    /// Keeps an original already in its stored form ([`Original::store_parts`]), and its
    /// [`Summary`] beside what import decided (so a list of takes reads no original).
    ///
    /// [`Original::store_parts`]: crate::original::Original::store_parts
    pub fn keep_stored_original(&mut self, stored: Vec<u8>) {
        if let (Some(import), Ok(summary)) = (&self.prepared.import, Summary::of_stored(&stored)) {
            if let Ok(serde_json::Value::Object(mut m)) = serde_json::from_slice(import) {
                m.insert(
                    "original".into(),
                    serde_json::to_value(summary).expect("summaries serialise"),
                );
                self.prepared.import = Some(serde_json::to_vec(&m).expect("maps serialise"));
            }
        }
        self.prepared.original = Some(stored);
    }

    /// Stores `attrs` (tags, content hash, idempotency key) with the take, in its commit.
    pub fn keep_attrs(&mut self, attrs: crate::store::TakeAttrs) {
        self.prepared.attrs = Some(attrs);
    }
}

/// Stores a prepared take atomically; durable when `flush` (else after `Store::flush`).
pub fn commit(index: &Index, r: Ready, flush: bool) -> Result<Ingested, IngestError> {
    let name = r.prepared.meta.name.clone();
    let frames = r.prepared.meta.frames;
    let classified_frames = r.prepared.meta.classified_frames;
    let signature_length = r.prepared.signatures.first().map_or(0, |s| s.len());
    let id = index.put_prepared(r.prepared, Some(r.blob), flush)?;
    Ok(Ingested {
        id,
        name,
        frames,
        classified_frames,
        signature_length,
        compressed_bytes: r.stats.bytes.total,
        compression_ratio: r.stats.ratio,
        max_frame_rms_mm: r.stats.max_frame_rms_mm,
        import: None,
    })
}

/// Stores `take` in a body's store that has no model yet ([`crate::store::Store::put_take_unbound`]):
/// its record, what import decided, the original in its stored form (required: until the
/// body's first retrain it is the only source of the take's frames) and `attrs`; flushed.
/// Nothing is classified or compressed: the figures that need a model are zero.
pub fn commit_unbound(
    store: &crate::store::Store,
    take: &Take,
    source: &str,
    info: &ImportInfo,
    stored_original: Vec<u8>,
    attrs: &crate::store::TakeAttrs,
) -> Result<Ingested, IngestError> {
    let mut import = serde_json::to_value(info).expect("import info always serialises");
    if let (Some(m), Ok(summary)) = (import.as_object_mut(), Summary::of_stored(&stored_original)) {
        m.insert(
            "original".into(),
            serde_json::to_value(summary).expect("summaries serialise"),
        );
    }
    let import = serde_json::to_vec(&import).expect("maps serialise");
    let meta = crate::store::TakeMeta {
        name: take.name.clone(),
        source: source.to_string(),
        fps: take.fps,
        frames: u32::try_from(take.frames()).map_err(|_| {
            IngestError::Search(SearchError::Store(crate::store::StoreError::Corrupt(
                format!(
                    "{}: {} frames is more than a take holds",
                    take.name,
                    take.frames()
                ),
            )))
        })?,
        classified_frames: 0,
    };
    let id = store
        .put_take_unbound(crate::store::NewTake {
            meta: &meta,
            signatures: &[],
            frames_blob: None,
            import: Some(&import),
            original: Some(stored_original),
            attrs: Some(attrs),
        })
        .map_err(SearchError::from)?;
    Ok(Ingested {
        id,
        name: meta.name,
        frames: meta.frames,
        classified_frames: 0,
        signature_length: 0,
        compressed_bytes: 0,
        compression_ratio: 0.0,
        max_frame_rms_mm: 0.0,
        import: Some(info.clone()),
    })
}

/// [`prepare`] then [`commit`] with a flush: when this returns, the take is durable.
pub fn ingest(index: &Index, take: &Take, source: &str) -> Result<Ingested, IngestError> {
    let r = prepare(index, take, source)?;
    commit(index, r, true)
}

/// What import decided about a stored take; `None` for takes stored without it.
pub fn import_info(
    index: &Index,
    id: TakeId,
) -> Result<Option<ImportInfo>, crate::store::StoreError> {
    import_info_in(index.store(), id)
}

/// [`import_info`] of a take of `store` (one with a model or not).
pub fn import_info_in(
    store: &crate::store::Store,
    id: TakeId,
) -> Result<Option<ImportInfo>, crate::store::StoreError> {
    let Some(bytes) = store.import_info(id)? else {
        return Ok(None);
    };
    serde_json::from_slice(&bytes)
        .map(Some)
        .map_err(|e| crate::store::StoreError::Corrupt(format!("take {id}: import info: {e}")))
}

/// What the stored original of take `id` holds ([`Summary`]); `None` when it has none. Read
/// from the take's import record (written with the take by [`Ready::keep_stored_original`]),
/// else from the original's header.
pub fn original_summary(
    index: &Index,
    id: TakeId,
) -> Result<Option<Summary>, crate::store::StoreError> {
    original_summary_in(index.store(), id)
}

/// [`original_summary`] of a take of `store` (one with a model or not).
pub fn original_summary_in(
    store: &crate::store::Store,
    id: TakeId,
) -> Result<Option<Summary>, crate::store::StoreError> {
    #[derive(serde::Deserialize)]
    struct Kept {
        original: Option<Summary>,
    }
    if let Some(bytes) = store.import_info(id)? {
        if let Ok(Kept { original: Some(s) }) = serde_json::from_slice::<Kept>(&bytes) {
            return Ok(Some(s));
        }
    }
    match store.original(id)? {
        None => Ok(None),
        Some(stored) => Summary::of_stored(&stored)
            .map(Some)
            .map_err(|e| crate::store::StoreError::Corrupt(format!("take {id}: {e}"))),
    }
}

/// How [`ingest_files`] stores a list of files.
#[derive(Debug, Clone)]
pub struct Bulk<'a> {
    /// How each file is read (unit, profile).
    pub import: &'a crate::import::ImportOptions,
    /// Keep each file's bytes with its take (compressed before the take's work).
    pub keep_originals: bool,
    /// Leave out the files whose take name the store already holds (a resumed bootstrap);
    /// otherwise a take of a stored name replaces it.
    pub skip_stored_names: bool,
    /// Flush after every take, so each is durable when reported; else once at the end.
    pub flush_each: bool,
}

/// Files prepared in parallel this many at a time, then committed in order.
const BULK_CHUNK: usize = 64;

/// Why a file of [`ingest_files`] was not stored.
#[derive(Debug, thiserror::Error)]
pub enum BulkError {
    /// The file could not be imported (its profile does not fit).
    #[error(transparent)]
    Import(#[from] crate::import::ImportError),
    /// The file could not be read or parsed.
    #[error(transparent)]
    Format(#[from] crate::formats::FormatError),
    /// Preparing the take of this file failed.
    #[error("{path}")]
    Prepare {
        /// The file's path.
        path: String,
        /// Why preparing failed.
        #[source]
        source: IngestError,
    },
    /// Storing the prepared take failed.
    #[error(transparent)]
    Ingest(#[from] IngestError),
    /// The store failed (looking up stored names, flushing).
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
}

/// What [`ingest_files`] did.
#[derive(Debug, Clone, Copy, Default)]
pub struct BulkDone {
    /// Takes stored.
    pub stored: usize,
    /// Files left out because their take name was stored already.
    pub skipped: usize,
}

/// Imports `files` and stores each take (prepared in parallel, in chunks; committed in file
/// order, each commit atomic), calling `each` with every stored take: the bulk ingest of
/// `mocapdb index` and of the service's first-start bootstrap. Flushed before it returns.
pub fn ingest_files<E: From<BulkError>>(
    index: &Index,
    files: &[std::path::PathBuf],
    bulk: &Bulk<'_>,
    mut each: impl FnMut(&Ingested) -> Result<(), E>,
) -> Result<BulkDone, E> {
    use rayon::prelude::*;
    let mut done = BulkDone::default();
    for chunk in files.chunks(BULK_CHUNK) {
        let ready = chunk
            .par_iter()
            .map(|p| prepare_file(index, p, bulk))
            .collect::<Result<Vec<_>, BulkError>>()?;
        for r in ready {
            let Some(r) = r else {
                done.skipped += 1;
                continue;
            };
            let stored = commit(index, r, bulk.flush_each).map_err(BulkError::from)?;
            done.stored += 1;
            each(&stored)?;
        }
    }
    index.store().flush().map_err(BulkError::from)?;
    Ok(done)
}

/// One file of [`ingest_files`]: `None` when its name is stored and `bulk` skips those.
fn prepare_file(
    index: &Index,
    path: &std::path::Path,
    bulk: &Bulk<'_>,
) -> Result<Option<Ready>, BulkError> {
    let mut imp = crate::import::load(path, bulk.import)?;
    if bulk.skip_stored_names && index.store().take_id(&imp.take.name)?.is_some() {
        return Ok(None);
    }
    let source = path.display().to_string();
    let (take, estimated) =
        complete_lacking(&index.model, &imp.take).map_err(|source_err| BulkError::Prepare {
            path: source.clone(),
            source: source_err,
        })?;
    imp.take = take;
    imp.info.estimated = estimated;
    let stored = if bulk.keep_originals {
        Some(crate::original::Original::of_file(path)?.to_stored())
    } else {
        None
    };
    let mut ready =
        prepare_imported(index, &imp.take, &source, Some(&imp.info)).map_err(|source_err| {
            BulkError::Prepare {
                path: source.clone(),
                source: source_err,
            }
        })?;
    if let Some(stored) = stored {
        ready.keep_stored_original(stored);
    }
    Ok(Some(ready))
}
