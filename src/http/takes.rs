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
        match e {
            StoreError::IdempotencyKeyTaken(..) => {
                ApiError::unprocessable("idempotency_key_reused", e.to_string())
            }
            other => ApiError::internal(other.to_string()),
        }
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
    /// Tags, comma-separated ([`crate::store::tag_problem`] says what a tag is).
    pub tags: Option<String>,
}

/// What makes an upload retry-safe, read from the request before its body: its tags and its
/// `Idempotency-Key`.
#[derive(Debug, Clone, Default)]
pub(super) struct Retry {
    tags: Vec<String>,
    key: Option<String>,
}

/// The request header that makes an unnamed upload retry-safe.
pub const IDEMPOTENCY_KEY: &str = "idempotency-key";

impl Retry {
    fn of(q: &IngestQuery, headers: &HeaderMap) -> Result<Retry, ApiError> {
        let tags = match q.tags.as_deref() {
            None => Vec::new(),
            Some(list) => split_tags(list)?,
        };
        let key = match headers.get(IDEMPOTENCY_KEY) {
            None => None,
            Some(v) => {
                let k = v
                    .to_str()
                    .map_err(|_| invalid_key("Idempotency-Key: ASCII only".into()))?;
                if let Some(p) = crate::store::idempotency_key_problem(k) {
                    return Err(invalid_key(p));
                }
                Some(k.to_string())
            }
        };
        Ok(Retry { tags, key })
    }
}

fn invalid_key(m: String) -> ApiError {
    ApiError::unprocessable("invalid_idempotency_key", m)
}

fn invalid_tags(m: String) -> ApiError {
    ApiError::unprocessable("invalid_tags", m)
}

/// A comma-separated tag list, checked and normalised (empty items are skipped).
fn split_tags(list: &str) -> Result<Vec<String>, ApiError> {
    let items: Vec<String> = list
        .split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(String::from)
        .collect();
    // Bounded before the items are checked one by one.
    if items.len() > 4 * crate::store::MAX_TAGS_PER_TAKE {
        return Err(invalid_tags(format!(
            "{} tags: a take carries at most {}",
            items.len(),
            crate::store::MAX_TAGS_PER_TAKE
        )));
    }
    crate::store::normalise_tags(items).map_err(invalid_tags)
}

/// Longest `name_prefix` a filter takes, in bytes.
pub const MAX_NAME_PREFIX_BYTES: usize = 256;

/// A listing's or a search's take filter, checked: at most
/// [`crate::store::MAX_TAG_FILTERS`] tags, each a valid tag, and a prefix of at most
/// [`MAX_NAME_PREFIX_BYTES`].
pub(super) fn take_filter(
    tags: Vec<String>,
    name_prefix: Option<String>,
) -> Result<crate::store::TakeFilter, ApiError> {
    use crate::store::MAX_TAG_FILTERS;
    if tags.len() > MAX_TAG_FILTERS {
        return Err(invalid_tags(format!(
            "{} tags in the filter: at most {MAX_TAG_FILTERS}",
            tags.len()
        )));
    }
    let mut tags = tags;
    for t in &tags {
        if let Some(p) = crate::store::tag_problem(t) {
            return Err(invalid_tags(p));
        }
    }
    tags.sort_unstable();
    tags.dedup();
    if name_prefix
        .as_ref()
        .is_some_and(|p| p.len() > MAX_NAME_PREFIX_BYTES)
    {
        return Err(ApiError::unprocessable(
            "invalid_parameter",
            format!("name_prefix is at most {MAX_NAME_PREFIX_BYTES} bytes"),
        ));
    }
    Ok(crate::store::TakeFilter { tags, name_prefix })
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
    /// Sorted.
    pub tags: Vec<String>,
    /// SHA-256 of the uploaded bytes (as `original.sha256` says it), kept whether or not the
    /// original is; `null` for takes stored before mocapdb kept it, without an original.
    pub content_sha256: Option<String>,
}

fn summary(
    index: &crate::search::Index,
    id: TakeId,
    m: TakeMeta,
) -> Result<TakeSummary, StoreError> {
    let attrs = index.store().take_attrs(id)?;
    let original = crate::ingest::original_summary(index, id)?;
    Ok(TakeSummary {
        content_sha256: attrs
            .sha256
            .or_else(|| original.as_ref().map(|o| o.sha256.clone())),
        tags: attrs.tags,
        original,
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

/// `POST /v1/takes`: parse, normalise, classify, compress and index one take atomically
/// (201); a retry of a stored upload answers that take (200, see [`store_new`]).
pub async fn ingest(
    State(state): State<AppState>,
    Query(q): Query<IngestQuery>,
    headers: HeaderMap,
    req: axum::extract::Request,
) -> Result<Response, ApiError> {
    use axum::extract::FromRequest;
    let retry = Retry::of(&q, &headers)?;
    let multipart = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|c| c.starts_with("multipart/form-data"));
    if multipart {
        let mp = axum::extract::Multipart::from_request(req, &state)
            .await
            .map_err(|e| ApiError::bad_request(e.body_text()))?;
        return ingest_asf_amc(state, q, retry, mp).await;
    }
    let opts = upload_options(&state, q.unit.as_deref(), q.profile.as_deref())?;
    let (body, format) = read_motion_body(&state, q.format.as_deref(), &headers, req).await?;
    let st = state.clone();
    let resp = heavy(&state, move || {
        let name = q.name.clone().unwrap_or_else(|| "take".to_string());
        let model = &st.index.get().model;
        let bounds = Bounds::for_work(st.request_memory, model, Work::Ingest);
        let imp = parse_motion(format, &body, &opts, model, &name, bounds)?;
        let upload = Upload::new(format, vec![("file", body)]);
        store_new(&st, imp, q.replace, q.name.is_some(), upload, retry)
    })
    .await?;
    Ok(resp.into_response())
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
    retry: Retry,
    mut mp: axum::extract::Multipart,
) -> Result<Response, ApiError> {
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
        let upload = Upload::new("amc", vec![("asf", asf), ("amc", amc)]);
        store_new(&st, imp, q.replace, q.name.is_some(), upload, retry)
    })
    .await?;
    Ok(resp.into_response())
}

/// An upload's bytes as they came, kept with its take (`store.keep_originals`): `format` is
/// `c3d`, `bvh`, `json` (one part, `file`) or `amc` (parts `asf` and `amc`).
pub(super) struct Upload {
    format: &'static str,
    parts: Vec<(&'static str, Bytes)>,
}

impl Upload {
    fn new(format: &'static str, parts: Vec<(&'static str, Bytes)>) -> Upload {
        Upload { format, parts }
    }

    /// [`crate::original::Original::sha256`] of the upload.
    fn sha256(&self) -> String {
        let parts: Vec<(&str, &[u8])> = self.parts.iter().map(|(n, b)| (*n, &b[..])).collect();
        crate::original::Original::sha256_of_parts(&parts)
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

/// What an upload did: stored a new take (201), or found the take it retries (200).
pub(super) enum Stored {
    New(Box<Created>),
    Existing(Box<TakeDetail>),
}

/// A new take: what ingest reports, with the take's tags and content hash.
#[derive(Debug, Serialize)]
pub struct Created {
    #[serde(flatten)]
    pub ingested: Ingested,
    pub tags: Vec<String>,
    pub content_sha256: String,
}

impl IntoResponse for Stored {
    fn into_response(self) -> Response {
        match self {
            Stored::New(c) => (StatusCode::CREATED, Json(c)).into_response(),
            Stored::Existing(d) => (StatusCode::OK, Json(d)).into_response(),
        }
    }
}

/// The content hash of a stored take: the one kept with it, else its original's.
fn content_sha256(index: &crate::search::Index, id: TakeId) -> Result<Option<String>, StoreError> {
    match index.store().take_attrs(id)?.sha256 {
        Some(h) => Ok(Some(h)),
        None => Ok(crate::ingest::original_summary(index, id)?.map(|o| o.sha256)),
    }
}

fn detail(index: &crate::search::Index, id: TakeId, m: TakeMeta) -> Result<TakeDetail, ApiError> {
    Ok(TakeDetail {
        summary: summary(index, id, m)?,
        import: crate::ingest::import_info(index, id)?,
    })
}

/// Stores an upload, retry-safe, under the write lock (so two uploads of one name or one
/// idempotency key are serialised and make one take):
/// - an `Idempotency-Key` already carried by a take: that take (200) when this upload has its
///   bytes (and its name, when one is given), else 422 `idempotency_key_reused`;
/// - an existing name: with `replace`, the take is replaced; without, the existing take (200)
///   when it has these bytes, else 409 `exists`;
/// - otherwise the take is ingested (201), keeping `upload` when the service keeps originals
///   (compressed before the work on the take, and the raw bytes dropped: the request holds the
///   compressed copy where it held the body), its tags, content hash and key.
fn store_new(
    state: &AppState,
    imp: crate::import::Imported,
    replace: bool,
    named: bool,
    upload: Upload,
    retry: Retry,
) -> Result<Stored, ApiError> {
    let crate::import::Imported { mut take, info } = imp;
    if take.frames() == 0 {
        return Err(ApiError::unprocessable(
            "empty_take",
            format!("{}: the take has no frames", take.name),
        ));
    }
    let sha256 = upload.sha256();
    let _guard = state.writes.lock().unwrap_or_else(|p| p.into_inner());
    // Taken under the lock: a retrain switches generations under it too, so a take is
    // prepared and committed with one generation's model.
    let index = state.index.get();
    let store = index.store();
    if let Some(key) = &retry.key {
        if let Some(id) = store.take_of_idempotency_key(key)? {
            let meta = store
                .take(id)?
                .ok_or_else(|| ApiError::internal(format!("take {id} vanished")))?;
            let same_bytes = content_sha256(&index, id)?.as_deref() == Some(sha256.as_str());
            if same_bytes && (!named || meta.name == take.name) {
                return Ok(Stored::Existing(Box::new(detail(&index, id, meta)?)));
            }
            let what = if same_bytes {
                "another name"
            } else {
                "other bytes"
            };
            return Err(ApiError::unprocessable(
                "idempotency_key_reused",
                format!(
                    "Idempotency-Key {key:?} was sent with take {id} ({:?}), not with {what}: a new upload needs a new key",
                    meta.name
                ),
            ));
        }
    }
    if !named {
        // No name given: the first free `take-<n>` from one past the next take id (ids are
        // dense and never reused, so this is the take count when nothing was deleted), without
        // reading every take record.
        let mut n = store.next_take_id() as usize + 1;
        while store.take_id(&format!("take-{n}"))?.is_some() {
            n += 1;
        }
        take.name = format!("take-{n}");
    }
    if let (false, Some(id)) = (replace, store.take_id(&take.name)?) {
        let stored = content_sha256(&index, id)?;
        if stored.as_deref() == Some(sha256.as_str()) {
            let meta = store
                .take(id)?
                .ok_or_else(|| ApiError::internal(format!("take {id} vanished")))?;
            return Ok(Stored::Existing(Box::new(detail(&index, id, meta)?)));
        }
        let why = match stored {
            Some(h) => format!("with other bytes (SHA-256 {h}, this upload's {sha256})"),
            None => "(stored without a content hash, so a retry cannot be told apart)".into(),
        };
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "exists",
            format!(
                "a take named {:?} exists {why}; pass ?replace=true or another ?name=",
                take.name
            ),
        ));
    }
    let stored = state.keep_originals.then(|| upload.stored(&take.name));
    drop(upload);
    let mut ready = crate::ingest::prepare_imported(&index, &take, "http", Some(&info))?;
    if let Some(stored) = stored {
        ready.keep_stored_original(stored);
    }
    let tags = retry.tags.clone();
    ready.keep_attrs(crate::store::TakeAttrs {
        tags: retry.tags,
        sha256: Some(sha256.clone()),
        idempotency_key: retry.key,
    });
    let mut done = crate::ingest::commit(&index, ready, true)?;
    done.import = Some(info);
    Ok(Stored::New(Box::new(Created {
        ingested: done,
        tags,
        content_sha256: sha256,
    })))
}

/// Most takes one page of `GET /v1/takes` holds.
pub const MAX_PAGE: usize = 1000;

/// `GET /v1/takes`'s parameters.
#[derive(Debug, Default)]
pub struct ListQuery {
    pub offset: Option<usize>,
    pub limit: usize,
    /// Takes after this one (the `next` of the page before).
    pub after: Option<TakeId>,
    pub filter: crate::store::TakeFilter,
}

impl ListQuery {
    /// From the query's pairs: `tag` (repeated, or comma-separated; `tags` too), `name_prefix`,
    /// `limit` (1 to [`MAX_PAGE`], default 50), and `cursor` or `offset` (not both).
    fn parse(pairs: Vec<(String, String)>) -> Result<ListQuery, ApiError> {
        let number = |k: &str, v: &str| {
            v.parse::<usize>()
                .map_err(|_| ApiError::bad_request(format!("{k}={v:?} is not a count")))
        };
        let (mut q, mut tags, mut prefix) = (
            ListQuery {
                limit: 50,
                ..Default::default()
            },
            Vec::new(),
            None,
        );
        for (k, v) in pairs {
            match k.as_str() {
                "tag" | "tags" => {
                    for t in v.split(',').map(str::trim).filter(|t| !t.is_empty()) {
                        if tags.len() == crate::store::MAX_TAG_FILTERS {
                            return Err(invalid_tags(format!(
                                "more than {} tags in the filter",
                                crate::store::MAX_TAG_FILTERS
                            )));
                        }
                        tags.push(t.to_string());
                    }
                }
                "name_prefix" => prefix = Some(v),
                "limit" => q.limit = number(&k, &v)?,
                "offset" => q.offset = Some(number(&k, &v)?),
                "cursor" => q.after = Some(parse_cursor(&v)?),
                other => {
                    return Err(ApiError::bad_request(format!(
                        "unknown parameter {other:?}: GET /v1/takes takes tag, name_prefix, limit, cursor or offset"
                    )))
                }
            }
        }
        if q.limit == 0 || q.limit > MAX_PAGE {
            return Err(ApiError::bad_request(format!(
                "limit must be between 1 and {MAX_PAGE}"
            )));
        }
        if q.offset.is_some() && q.after.is_some() {
            return Err(ApiError::bad_request(
                "give cursor or offset, not both (cursor is the one stable under inserts and deletes)",
            ));
        }
        q.filter = take_filter(tags, prefix)?;
        Ok(q)
    }
}

/// A cursor names the last take of a page. Opaque to clients: a version letter and the id.
fn cursor_of(id: TakeId) -> String {
    format!("t{id:x}")
}

fn parse_cursor(c: &str) -> Result<TakeId, ApiError> {
    c.strip_prefix('t')
        .filter(|h| !h.is_empty() && h.len() <= 8)
        .and_then(|h| TakeId::from_str_radix(h, 16).ok())
        .ok_or_else(|| {
            ApiError::bad_request(format!(
                "cursor {c:?} is not one this service gave (pass a page's `next` as it is)"
            ))
        })
}

#[derive(Debug, Serialize)]
pub struct TakeList {
    pub takes: Vec<TakeSummary>,
    /// Takes the filter admits, over all pages.
    pub total: usize,
    pub offset: usize,
    pub limit: usize,
    /// The cursor of the next page; `null` on the last one.
    pub next: Option<String>,
}

/// `GET /v1/takes?tag=&name_prefix=&limit=&cursor=` (or `offset=`): the takes the filter
/// admits, in id order. Ids only grow and are never reused, so a cursor (the last id of a
/// page) is stable under concurrent inserts (they come on later pages) and deletes (no take
/// moves); an offset is not.
pub async fn list(
    State(state): State<AppState>,
    Query(pairs): Query<Vec<(String, String)>>,
) -> Result<Json<TakeList>, ApiError> {
    let p = ListQuery::parse(pairs)?;
    let index = state.index.get();
    blocking(move || {
        let ids = index.store().matching_takes(&p.filter)?;
        let total = ids.len();
        let start = match (p.after, p.offset) {
            (Some(after), _) => ids.partition_point(|&id| id <= after),
            (None, offset) => offset.unwrap_or(0).min(total),
        };
        let page = &ids[start..(start + p.limit).min(total)];
        let mut takes = Vec::with_capacity(page.len());
        for &id in page {
            // A take deleted since the ids were read is left out.
            if let Some(m) = index.store().take(id)? {
                takes.push(summary(&index, id, m)?);
            }
        }
        let next = (start + page.len() < total)
            .then(|| page.last().map(|&id| cursor_of(id)))
            .flatten();
        Ok(Json(TakeList {
            takes,
            total,
            offset: start,
            limit: p.limit,
            next,
        }))
    })
    .await
}

/// Largest `PATCH /v1/takes/{id}` body (its tags are far smaller).
pub const MAX_PATCH_BODY_BYTES: usize = 16 << 10;

/// `PATCH /v1/takes/{id}`'s body: `tags` (the new set) or `add` and/or `remove`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TagsPatch {
    pub tags: Option<Vec<String>>,
    #[serde(default)]
    pub add: Vec<String>,
    #[serde(default)]
    pub remove: Vec<String>,
}

/// `PATCH /v1/takes/{id}`: sets or edits the take's tags, durable when it answers (the take's
/// summary). A write: it needs a token when tokens are set.
pub async fn patch_take(
    State(state): State<AppState>,
    Path(id): Path<String>,
    req: axum::extract::Request,
) -> Result<Json<TakeSummary>, ApiError> {
    let id = parse_id(&id)?;
    if !super::body::is_json(req.headers()) {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            "send the body as JSON with `Content-Type: application/json`",
        ));
    }
    let bytes = axum::body::to_bytes(req.into_body(), MAX_PATCH_BODY_BYTES)
        .await
        .map_err(|_| {
            ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                "body_too_large",
                format!("a PATCH body is at most {MAX_PATCH_BODY_BYTES} bytes"),
            )
        })?;
    let patch: TagsPatch = serde_json::from_slice(&bytes)
        .map_err(|e| ApiError::unprocessable("invalid_body", e.to_string()))?;
    let set = match (patch.tags, patch.add.is_empty() && patch.remove.is_empty()) {
        (Some(_), false) => {
            return Err(ApiError::unprocessable(
                "invalid_body",
                "give tags (the new set) or add/remove, not both",
            ))
        }
        (None, true) => {
            return Err(ApiError::unprocessable(
                "invalid_body",
                "give tags (the new set) or add/remove",
            ))
        }
        (Some(t), true) => Some(crate::store::normalise_tags(t).map_err(invalid_tags)?),
        (None, false) => None,
    };
    for t in patch.add.iter().chain(&patch.remove) {
        if let Some(p) = crate::store::tag_problem(t) {
            return Err(invalid_tags(p));
        }
    }
    let st = state.clone();
    blocking(move || {
        let _guard = st.writes.lock().unwrap_or_else(|p| p.into_inner());
        let index = st.index.get();
        let edited = index.store().update_tags(id, |now| match set {
            Some(t) => Ok(t),
            None => crate::store::normalise_tags(
                now.iter()
                    .chain(&patch.add)
                    .filter(|t| !patch.remove.contains(t))
                    .cloned(),
            ),
        })?;
        match edited {
            None => Err(ApiError::not_found(format!("no take with id {id}"))),
            Some(Err(e)) => Err(invalid_tags(e)),
            Some(Ok(_)) => {
                let m = index
                    .store()
                    .take(id)?
                    .ok_or_else(|| ApiError::not_found(format!("no take with id {id}")))?;
                Ok(Json(summary(&index, id, m)?))
            }
        }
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
