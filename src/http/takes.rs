//! Take endpoints (ingest, list, fetch, frames, delete).

use super::body::{Bounds, Work};
use super::error::ApiError;
use super::routes::{take_from_frames, FramesBody};
use super::AppState;
use crate::codec;
use crate::formats;
use crate::ingest::{IngestError, Ingested};
use crate::search::SearchError;
use crate::store::{StoreError, TakeId, TakeMeta};
use crate::take::Take;
use axum::body::Bytes;
use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        ApiError::internal(e.to_string())
    }
}

impl From<SearchError> for ApiError {
    fn from(e: SearchError) -> Self {
        match e {
            SearchError::Model(m) => m.into(),
            SearchError::Range { .. } | SearchError::Level(_) => {
                ApiError::unprocessable("invalid_range", e.to_string())
            }
            SearchError::Store(s) => s.into(),
            other => ApiError::internal(other.to_string()),
        }
    }
}

impl From<IngestError> for ApiError {
    fn from(e: IngestError) -> Self {
        match e {
            IngestError::Search(s) => s.into(),
            IngestError::Codec(c) => c.into(),
        }
    }
}

impl From<codec::CodecError> for ApiError {
    fn from(e: codec::CodecError) -> Self {
        match e {
            codec::CodecError::MissingMarkers { .. } => {
                ApiError::unprocessable("missing_markers", e.to_string())
            }
            // Options or a take the stream cannot represent (a tolerance too fine for the
            // quantisers, coordinates beyond f32 at that step): the request's fault.
            codec::CodecError::InvalidOptions(_) | codec::CodecError::Unrepresentable(_) => {
                ApiError::unprocessable("invalid_parameter", e.to_string())
            }
            other => ApiError::internal(other.to_string()),
        }
    }
}

/// Runs heavy request work on a blocking worker once a permit of [`AppState::heavy`] is free.
pub(super) async fn heavy<T: Send + 'static>(
    state: &AppState,
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    let waiting = state.metrics.waiting_for_slot();
    let permit = state
        .heavy
        .clone()
        .acquire_owned()
        .await
        .map_err(|_| ApiError::internal("the service is shutting down"))?;
    drop(waiting);
    blocking(move || {
        let _held = permit;
        f()
    })
    .await
}

pub(super) async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError::internal(format!("worker failed: {e}")))?
}

#[derive(Debug, Deserialize)]
pub struct IngestQuery {
    /// Take name (default: the first free `take-<n>`).
    pub name: Option<String>,
    /// `c3d`, `bvh` or `json`; default from the content type, then from the bytes.
    pub format: Option<String>,
    /// Replace an existing take of the same name instead of answering 409.
    #[serde(default)]
    pub replace: bool,
    /// BVH length unit (`cmu`, `mm`, `cm`, `m`, `inch`); default: decided from the skeleton.
    pub unit: Option<String>,
    /// How labels are read: `auto`, `raw`, or a built-in profile's name.
    pub profile: Option<String>,
}

/// The import options of one upload: the service's, with the request's `unit` and `profile`.
/// A request names built-in profiles only (or the configured one), never a file on the server.
pub(super) fn upload_options(
    state: &AppState,
    unit: Option<&str>,
    profile: Option<&str>,
) -> Result<crate::import::ImportOptions, ApiError> {
    use crate::profile::ProfileChoice;
    let mut o = (*state.import).clone();
    if let Some(u) = unit.filter(|u| !u.trim().is_empty()) {
        o.unit = Some(
            crate::formats::units::LengthUnit::parse(u)
                .map_err(|e| ApiError::unprocessable("invalid_parameter", format!("unit: {e}")))?,
        );
    }
    if let Some(p) = profile.map(str::trim).filter(|p| !p.is_empty()) {
        o.profile = if p == state.import.profile.name() {
            state.import.profile.clone()
        } else {
            ProfileChoice::builtin(p).ok_or_else(|| {
                ApiError::unprocessable(
                    "invalid_parameter",
                    format!("profile {p:?}: name a built-in profile ({}) or the configured one; profile files are set in the service's configuration (import.profile)", crate::profile::builtin_names().join(", ")),
                )
            })?
        };
    }
    Ok(o)
}

#[derive(Debug, Serialize)]
pub struct TakeSummary {
    pub id: TakeId,
    pub name: String,
    pub fps: f64,
    pub frames: u32,
    pub classified_frames: u32,
    pub source: String,
    /// The uploaded bytes kept with the take (`GET /v1/takes/{id}/original`); `null` when
    /// none were.
    pub original: Option<crate::original::Summary>,
}

fn summary(
    index: &crate::search::Index,
    id: TakeId,
    m: TakeMeta,
) -> Result<TakeSummary, StoreError> {
    Ok(TakeSummary {
        original: crate::ingest::original_summary(index, id)?,
        id,
        name: m.name,
        fps: m.fps,
        frames: m.frames,
        classified_frames: m.classified_frames,
        source: m.source,
    })
}

/// Which importer a body goes to.
fn body_format(
    format: Option<&str>,
    headers: &HeaderMap,
    body: &[u8],
) -> Result<&'static str, ApiError> {
    if let Some(f) = format {
        return match f.to_ascii_lowercase().as_str() {
            "c3d" => Ok("c3d"),
            "bvh" => Ok("bvh"),
            "json" => Ok("json"),
            other => Err(ApiError::bad_request(format!(
                "format {other:?}: expected c3d, bvh or json (ASF/AMC: upload the AMC converted, or use the CLI)"
            ))),
        };
    }
    let ct = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    if ct.starts_with("application/json") {
        return Ok("json");
    }
    if body.len() > 1 && body[1] == 0x50 {
        return Ok("c3d");
    }
    if body.trim_ascii_start().starts_with(b"HIERARCHY") {
        return Ok("bvh");
    }
    Err(ApiError::new(
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        "unsupported_media_type",
        "send C3D or BVH bytes (with ?format=c3d|bvh) or JSON frames (Content-Type: application/json)",
    ))
}

/// `POST /v1/takes`: parse, normalise, classify, compress and index one take atomically.
pub async fn ingest(
    State(state): State<AppState>,
    Query(q): Query<IngestQuery>,
    headers: HeaderMap,
    req: axum::extract::Request,
) -> Result<(StatusCode, Json<Ingested>), ApiError> {
    use axum::extract::FromRequest;
    let multipart = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|c| c.starts_with("multipart/form-data"));
    if multipart {
        let mp = axum::extract::Multipart::from_request(req, &state)
            .await
            .map_err(|e| ApiError::bad_request(e.body_text()))?;
        return ingest_asf_amc(state, q, mp).await;
    }
    let opts = upload_options(&state, q.unit.as_deref(), q.profile.as_deref())?;
    let (body, format) = read_motion_body(&state, q.format.as_deref(), &headers, req).await?;
    let st = state.clone();
    let resp = heavy(&state, move || {
        let name = q.name.clone().unwrap_or_else(|| "take".to_string());
        let model = &st.index.get().model;
        let bounds = Bounds::for_work(st.request_memory, model, Work::Ingest);
        let imp = parse_motion(format, &body, &opts, model, &name, bounds)?;
        let upload = Upload::kept(&st, format, vec![("file", body)]);
        store_new(&st, imp, q.replace, q.name.is_some(), upload)
    })
    .await?;
    Ok((StatusCode::CREATED, Json(resp)))
}

/// A motion-file body (C3D, BVH or JSON frames): its bytes and which importer they go to.
/// Empty and oversized bodies are refused here.
pub(super) async fn read_motion_body(
    state: &AppState,
    format: Option<&str>,
    headers: &HeaderMap,
    req: axum::extract::Request,
) -> Result<(Bytes, &'static str), ApiError> {
    let body = super::body::read_bytes(req, state).await?;
    if body.is_empty() {
        return Err(ApiError::unprocessable(
            "empty_take",
            "the request body is empty",
        ));
    }
    let format = body_format(format, headers, &body)?;
    Ok((body, format))
}

/// Parses a body [`read_motion_body`] accepted (blocking work: call from a worker thread),
/// within `bounds`: JSON frames are counted as they are parsed, a file's size is checked from
/// its header before it is read, and the parsed take again before the work on it
/// ([`Bounds::check_take`]). JSON frames are in the model's labels already; files go through
/// the import options.
pub(super) fn parse_motion(
    format: &str,
    body: &[u8],
    opts: &crate::import::ImportOptions,
    model: &crate::model::Model,
    name: &str,
    bounds: Bounds,
) -> Result<crate::import::Imported, ApiError> {
    use crate::import::{parse_bytes, ImportInfo, Imported};
    let imp = match format {
        "json" => {
            let fb: FramesBody = super::body::parse_json(body, bounds)?;
            let take = take_from_frames(fb, model, name)?;
            let info = ImportInfo {
                format: "json".into(),
                unit: None,
                profile: None,
                canonical: false,
                lacking: Vec::new(),
                source_points: take.points(),
            };
            Imported { take, info }
        }
        "c3d" => {
            // Parsing holds the take's points (13 bytes per point-frame).
            let (frames, points) = formats::c3d::declared_size(name, body)?;
            bounds.check_take(body.len(), frames, points)?;
            parse_bytes(formats::Kind::C3d, name, body, opts)?
        }
        _ => {
            // Parsing holds every row's channels (f64) and the take's points, twice while a
            // profile renames them.
            let d = formats::bvh::declared_size(name, body)?;
            check_parse(
                &bounds,
                body.len(),
                d.frames,
                8 * d.channels + 26 * d.points,
            )?;
            parse_bytes(formats::Kind::Bvh, name, body, opts)?
        }
    };
    bounds.check_take(body.len(), imp.take.frames(), imp.take.points())?;
    Ok(imp)
}

/// Refuses (413) a file whose parse alone would hold more than the budget: `frames` rows of
/// `row_bytes` beside the body.
fn check_parse(
    bounds: &Bounds,
    body_bytes: usize,
    frames: usize,
    row_bytes: usize,
) -> Result<(), ApiError> {
    let need = frames.saturating_mul(row_bytes).saturating_add(body_bytes);
    if need <= bounds.budget {
        return Ok(());
    }
    Err(super::body::over_budget(
        bounds,
        format!(
            "the file declares {frames} frames, which would need about {} MiB to read",
            need >> 20
        ),
        bounds.budget.saturating_sub(body_bytes) / row_bytes.max(1),
    ))
}

/// ASF/AMC: a `multipart/form-data` body with the skeleton in a part named `asf` and the motion
/// in a part named `amc`.
async fn ingest_asf_amc(
    state: AppState,
    q: IngestQuery,
    mut mp: axum::extract::Multipart,
) -> Result<(StatusCode, Json<Ingested>), ApiError> {
    let (mut asf, mut amc) = (None, None);
    while let Some(field) = mp
        .next_field()
        .await
        .map_err(|e| ApiError::bad_request(e.body_text()))?
    {
        let name = field.name().unwrap_or("").to_string();
        let bytes = field.bytes().await.map_err(|e| {
            if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::new(e.status(), "body_too_large", e.body_text())
            } else {
                ApiError::bad_request(e.body_text())
            }
        })?;
        match name.as_str() {
            "asf" => asf = Some(bytes),
            "amc" => amc = Some(bytes),
            other => {
                return Err(ApiError::bad_request(format!(
                    "unexpected form part {other:?}: send parts named asf and amc"
                )))
            }
        }
    }
    let (Some(asf), Some(amc)) = (asf, amc) else {
        return Err(ApiError::bad_request(
            "an ASF/AMC upload needs two form parts, asf (the skeleton) and amc (the motion)",
        ));
    };
    let opts = upload_options(&state, q.unit.as_deref(), q.profile.as_deref())?;
    let st = state.clone();
    let resp = heavy(&state, move || {
        let name = q.name.clone().unwrap_or_else(|| "take".to_string());
        let bounds = Bounds::for_work(st.request_memory, &st.index.get().model, Work::Ingest);
        // The skeleton (small) says a frame's values and points; the motion's frame lines are
        // counted before it is parsed: each frame holds its values (f64) and points twice.
        let sk = formats::asf_amc::parse_asf(&format!("{name}.asf"), &asf)?;
        let frames = formats::asf_amc::declared_frames(&amc);
        check_parse(
            &bounds,
            asf.len() + amc.len(),
            frames,
            8 * sk.dof_count() + 26 * (sk.bones.len() + 1),
        )?;
        let imp = crate::import::parse_asf_amc(&name, &asf, &amc, &opts)?;
        bounds.check_take(asf.len() + amc.len(), imp.take.frames(), imp.take.points())?;
        let upload = Upload::kept(&st, "amc", vec![("asf", asf), ("amc", amc)]);
        store_new(&st, imp, q.replace, q.name.is_some(), upload)
    })
    .await?;
    Ok((StatusCode::CREATED, Json(resp)))
}

/// An upload's bytes as they came, kept with its take (`store.keep_originals`): `format` is
/// `c3d`, `bvh`, `json` (one part, `file`) or `amc` (parts `asf` and `amc`).
pub(super) struct Upload {
    format: &'static str,
    parts: Vec<(&'static str, Bytes)>,
}

impl Upload {
    /// The upload to keep, or `None` when the service keeps no originals (the bytes are
    /// dropped here then).
    fn kept(
        state: &AppState,
        format: &'static str,
        parts: Vec<(&'static str, Bytes)>,
    ) -> Option<Upload> {
        state.keep_originals.then_some(Upload { format, parts })
    }

    /// The stored form ([`crate::original`]), for a take named `name`.
    fn stored(&self, name: &str) -> Vec<u8> {
        let parts: Vec<(&str, &[u8])> = self.parts.iter().map(|(n, b)| (*n, &b[..])).collect();
        crate::original::Original::store_parts(
            self.format,
            &format!("{name}.{}", self.format),
            &parts,
        )
    }
}

/// Refuses an existing name (409) unless `replace`, then ingests, keeping `upload` (compressed
/// before the work on the take, and the raw bytes dropped: the request holds the compressed
/// copy where it held the body).
fn store_new(
    state: &AppState,
    imp: crate::import::Imported,
    replace: bool,
    named: bool,
    upload: Option<Upload>,
) -> Result<Ingested, ApiError> {
    let crate::import::Imported { mut take, info } = imp;
    if take.frames() == 0 {
        return Err(ApiError::unprocessable(
            "empty_take",
            format!("{}: the take has no frames", take.name),
        ));
    }
    // Check and write under the write lock, so two writes of one name cannot interleave.
    let _guard = state.writes.lock().unwrap_or_else(|p| p.into_inner());
    // Taken under the lock: a retrain switches generations under it too, so a take is
    // prepared and committed with one generation's model.
    let index = state.index.get();
    if !named {
        // No name given: the first free `take-<n>`.
        let mut n = index.store().takes()?.len() + 1;
        while index.store().take_id(&format!("take-{n}"))?.is_some() {
            n += 1;
        }
        take.name = format!("take-{n}");
    }
    if !replace && index.store().take_id(&take.name)?.is_some() {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "exists",
            format!(
                "a take named {:?} exists; pass ?replace=true or another ?name=",
                take.name
            ),
        ));
    }
    let stored = upload.map(|u| u.stored(&take.name));
    let mut ready = crate::ingest::prepare_imported(&index, &take, "http", Some(&info))?;
    if let Some(stored) = stored {
        ready.keep_stored_original(stored);
    }
    let mut done = crate::ingest::commit(&index, ready, true)?;
    done.import = Some(info);
    Ok(done)
}

#[derive(Debug, Deserialize)]
pub struct Page {
    #[serde(default)]
    pub offset: usize,
    #[serde(default = "default_limit")]
    pub limit: usize,
}

fn default_limit() -> usize {
    50
}

#[derive(Debug, Serialize)]
pub struct TakeList {
    pub takes: Vec<TakeSummary>,
    pub total: usize,
    pub offset: usize,
    pub limit: usize,
}

/// `GET /v1/takes?offset=&limit=` (limit at most 1000).
pub async fn list(
    State(state): State<AppState>,
    Query(p): Query<Page>,
) -> Result<Json<TakeList>, ApiError> {
    if p.limit == 0 || p.limit > 1000 {
        return Err(ApiError::bad_request("limit must be between 1 and 1000"));
    }
    let index = state.index.get();
    blocking(move || {
        let all = index.store().takes()?;
        let total = all.len();
        let takes = all
            .into_iter()
            .skip(p.offset)
            .take(p.limit)
            .map(|(id, m)| summary(&index, id, m))
            .collect::<Result<_, _>>()?;
        Ok(Json(TakeList {
            takes,
            total,
            offset: p.offset,
            limit: p.limit,
        }))
    })
    .await
}

pub(super) fn parse_id(id: &str) -> Result<TakeId, ApiError> {
    id.parse::<TakeId>()
        .map_err(|_| ApiError::bad_request(format!("take id {id:?} is not a number")))
}

/// `GET /v1/takes/{id}`.
pub async fn get_take(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<TakeDetail>, ApiError> {
    let id = parse_id(&id)?;
    let index = state.index.get();
    blocking(move || match index.store().take(id)? {
        Some(m) => Ok(Json(TakeDetail {
            summary: summary(&index, id, m)?,
            import: crate::ingest::import_info(&index, id)?,
        })),
        None => Err(ApiError::not_found(format!("no take with id {id}"))),
    })
    .await
}

/// `GET /v1/takes/{id}`: the summary and what import decided (`null` for takes stored before
/// mocapdb kept it).
#[derive(Debug, Serialize)]
pub struct TakeDetail {
    #[serde(flatten)]
    pub summary: TakeSummary,
    pub import: Option<crate::import::ImportInfo>,
}

/// `DELETE /v1/takes/{id}`: removes every part of the take.
pub async fn delete_take(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    let id = parse_id(&id)?;
    let st = state.clone();
    blocking(move || {
        let _guard = st.writes.lock().unwrap_or_else(|p| p.into_inner());
        // Under the lock: a retrain swaps generations under it, so the index whose in-memory
        // postings forget the take is the one served from now on.
        let index = st.index.get();
        if index.store().delete_take(id)? {
            index.forget(id);
            Ok(StatusCode::NO_CONTENT)
        } else {
            Err(ApiError::not_found(format!("no take with id {id}")))
        }
    })
    .await
}

#[derive(Debug, Deserialize)]
pub struct FramesQuery {
    /// First and end frame (exclusive) of the stored take.
    pub from: Option<usize>,
    pub to: Option<usize>,
    /// The range in seconds from the take's start instead (the frames at or after `from_s`
    /// and before `to_s`).
    pub from_s: Option<f64>,
    pub to_s: Option<f64>,
    /// Resample to this rate (linear interpolation, gaps kept).
    pub fps: Option<f64>,
    /// `json` (default), `c3d`, `csv` or `trc`.
    pub format: Option<String>,
    /// The take parsed from its original (the capture as uploaded) instead of its compressed
    /// frames (within the model's ε of it); 404 `no_original` for a take without one.
    #[serde(default)]
    pub exact: bool,
}

/// `GET /v1/takes/{id}/frames?from=&to=&from_s=&to_s=&fps=&format=json|c3d|csv|trc&exact=`:
/// decoded poses (with `exact=true`: the original's, [`super::originals::exact_take`]) in world
/// coordinates ([`super::export`]: the range, resampling and the bound on the answer, checked
/// before the take is decoded). `ETag` from the model, the stored frames (and with `exact`, the
/// original's hash) and the resolved request; a matching `If-None-Match` is 304 before anything
/// is decoded.
pub async fn frames(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<FramesQuery>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    use super::export::{self, Format};
    let id = parse_id(&id)?;
    let format = Format::parse(q.format.as_deref().unwrap_or("json"))?;
    let query = export::Query {
        from: q.from,
        to: q.to,
        from_s: q.from_s,
        to_s: q.to_s,
        fps: q.fps,
    };
    let index = state.index.get();
    let budget = state.request_memory;
    let st = state.clone();
    blocking(move || {
        // A take exists only through its committed record; a blob alone (a write cut short
        // before its commit, swept at the next open) is not served.
        let (meta, blob) = match (index.store().take(id)?, index.frames_blob(id)?) {
            (Some(meta), Some(blob)) => (meta, blob),
            _ => return Err(ApiError::not_found(format!("no take with id {id}"))),
        };
        let (n, points) = (meta.frames as usize, index.model.labels.len());
        let req = export::resolve(&query, n, meta.fps)?;
        // With `exact`, the answer is made from the original: its hash is in the tag.
        let original = if q.exact {
            crate::ingest::original_summary(&index, id)?.map(|o| o.sha256)
        } else {
            None
        };
        let tag = super::etag::of((
            index.store().fingerprint()?,
            id,
            crc32fast::hash(&blob),
            blob.len(),
            format!("{format:?}"),
            (req.from, req.to, req.plan.first, req.plan.count),
            req.plan.fps.to_bits(),
            (q.exact, original.as_deref()),
        ));
        // A take without an original answers exact requests 404, never 304.
        if (!q.exact || original.is_some()) && super::etag::matches(&headers, &tag) {
            return Ok(super::etag::not_modified(&tag));
        }
        let take = if q.exact {
            drop(blob);
            super::originals::exact_take(&st, &index, id, budget, |held| {
                req.check_size(format, points, n, held, budget)
            })?
        } else {
            req.check_size(format, points, n, blob.len(), budget)?;
            codec::decode(&index.model, &blob)?
        };
        if format != Format::Json {
            let (bytes, content_type, file) = export::render(&take, &req, format);
            return Ok(super::etag::set(
                (
                    [
                        (header::CONTENT_TYPE, content_type.to_string()),
                        (
                            header::CONTENT_DISPOSITION,
                            format!("attachment; filename=\"{file}\""),
                        ),
                    ],
                    bytes,
                )
                    .into_response(),
                &tag,
            ));
        }
        let part = export::frames(&take, &req);
        #[derive(Serialize)]
        struct Frames {
            id: TakeId,
            name: String,
            labels: Vec<String>,
            fps: f64,
            from: usize,
            to: usize,
            frames: Vec<Vec<Option<f32>>>,
        }
        let body = Json(Frames {
            id,
            frames: frame_rows(&part),
            name: part.name,
            labels: part.labels,
            fps: part.fps,
            from: req.plan.first,
            to: req.plan.first + req.plan.count,
        });
        Ok(super::etag::set(body.into_response(), &tag))
    })
    .await
}

/// A take's frames as JSON rows: `3·labels` coordinates (0.01 mm), `null` where missing.
/// Serialise them in a typed struct, not through `serde_json::json!`: a `Value` holds numbers
/// as f64 and would print every f32 with 17 digits.
pub(super) fn frame_rows(take: &Take) -> Vec<Vec<Option<f32>>> {
    let m = take.labels.len();
    (0..take.frames())
        .map(|f| {
            (0..m * 3)
                .map(|i| {
                    (!take.missing[f * m + i / 3])
                        .then(|| super::routes::round_01mm(take.positions_mm[f * m * 3 + i]))
                })
                .collect()
        })
        .collect()
}

#[derive(Debug, Deserialize)]
pub struct SignatureQuery {
    /// `leaf` (default) or a tree depth the index was built with.
    pub level: Option<String>,
}

/// `GET /v1/takes/{id}/signature?level=`: the take's stored cluster transition signature, as
/// runs of frames per symbol, and the frames where the symbol changes.
pub async fn signature(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<SignatureQuery>,
) -> Result<Json<serde_json::Value>, ApiError> {
    let id = parse_id(&id)?;
    let index = state.index.get();
    blocking(move || {
        let wanted = q.level.as_deref().unwrap_or("leaf");
        let level = crate::signature::Level::parse(wanted)
            .filter(|l| index.levels().contains(l))
            .ok_or_else(|| {
                let known: Vec<String> = index.levels().iter().map(|l| l.token()).collect();
                ApiError::unprocessable(
                    "invalid_parameter",
                    format!(
                        "level {wanted:?}: the index has levels {}",
                        known.join(", ")
                    ),
                )
            })?;
        let Some(meta) = index.store().take(id)? else {
            return Err(ApiError::not_found(format!("no take with id {id}")));
        };
        let sig = index
            .signature(id, level)?
            .ok_or_else(|| ApiError::internal(format!("take {id} has no signature")))?;
        let runs: Vec<serde_json::Value> = sig
            .runs
            .iter()
            .map(|r| serde_json::json!({"symbol": r.symbol, "from": r.start, "to": r.end}))
            .collect();
        let transitions: Vec<u32> = sig.runs.iter().skip(1).map(|r| r.start).collect();
        Ok(Json(serde_json::json!({
            "id": id,
            // The token `?level=` accepts, not the display form.
            "level": level.token(),
            "frames": meta.frames,
            "runs": runs,
            "transitions": transitions,
        })))
    })
    .await
}
