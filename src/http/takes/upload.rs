//! `POST /v1/takes`: an upload in any format (C3D, BVH, JSON frames, ASF/AMC as multipart), its
//! tags and `Idempotency-Key` checked before its body is read, then stored retry-safe
//! ([`store_new`]). The body readers here serve the endpoints that read a file without storing
//! it too (`files.rs`, `estimate.rs`).

use super::{detail, invalid_tags, TakeDetail};
use crate::formats;
use crate::http::body::{take_from_frames, Bounds, FramesBody, Work};
use crate::http::error::ApiError;
use crate::http::served::{Body, Holder};
use crate::http::work::heavy;
use crate::http::AppState;
use crate::ingest::Ingested;
use crate::store::{StoreError, TakeId};
use axum::body::Bytes;
use axum::extract::{Query, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};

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
    /// One that makes the performer no human (outside 1.0-2.3 m) is 422 `implausible_unit`.
    pub unit: Option<String>,
    /// Take `unit` even when it makes the performer no human.
    #[serde(default)]
    pub unit_force: bool,
    /// How labels are read: `auto`, `raw`, or a built-in profile's name.
    pub profile: Option<String>,
    /// Tags, comma-separated ([`crate::store::tag_problem`] says what a tag is).
    pub tags: Option<String>,
    /// The body the take goes to; default: the one its labels name.
    pub body: Option<String>,
    /// Answer the tags the take's nearest tagged takes suggest, as `suggestions`
    /// (`GET /v1/takes/{id}/suggestions`); none are applied.
    #[serde(default)]
    pub suggest: bool,
}

impl IngestQuery {
    /// The request's import options ([`upload_options`]).
    fn import_options(&self, state: &AppState) -> Result<crate::import::ImportOptions, ApiError> {
        let (unit, profile) = (self.unit.as_deref(), self.profile.as_deref());
        upload_options(state, unit, self.unit_force, profile)
    }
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

/// The import options of one upload: the service's, with the request's `unit` and `profile`.
/// A request names built-in profiles only (or the configured one), never a file on the server.
/// A unit, the request's or the configured one, that makes the performer no human is refused
/// (422 `implausible_unit`) unless `unit_force`.
pub(in crate::http) fn upload_options(
    state: &AppState,
    unit: Option<&str>,
    unit_force: bool,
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
    o.check_unit = o.unit.is_some() && !unit_force;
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
    if let Some(p) = q.name.as_deref().and_then(crate::store::take_name_problem) {
        return Err(ApiError::unprocessable("invalid_name", p));
    }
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
    let opts = q.import_options(&state)?;
    let suggest = q.suggest;
    let (body, format) = read_motion_body(&state, q.format.as_deref(), &headers, req).await?;
    // A full disk is answered (507) before the parse and the compression, not after.
    let store = state.bodies.primary().served.get().store().clone();
    store.room(body.len() as u64)?;
    let st = state.clone();
    let resp = heavy(&state, move || {
        let name = q.name.clone().unwrap_or_else(|| "take".to_string());
        let bounds = Bounds::for_work(
            st.request_memory,
            &st.bodies.primary().served.get().model,
            Work::Ingest,
        );
        let asked = q.body.as_deref();
        let (to, imp) = parse_dest(&st, format, &body, &opts, asked, &name, bounds, true)?;
        let upload = Upload::new(format, vec![("file", body)]);
        store_new(&st, &to, imp, q.replace, q.name.is_some(), upload, retry)
    })
    .await?;
    with_suggestions(&state, resp, suggest).await
}

/// A motion-file body (C3D, BVH or JSON frames): its bytes and which importer they go to.
/// Empty and oversized bodies are refused here.
pub(in crate::http) async fn read_motion_body(
    state: &AppState,
    format: Option<&str>,
    headers: &HeaderMap,
    req: axum::extract::Request,
) -> Result<(Bytes, &'static str), ApiError> {
    let body = crate::http::body::read_bytes(req, state).await?;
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
pub(in crate::http) fn parse_motion(
    format: &str,
    body: &[u8],
    opts: &crate::import::ImportOptions,
    model: &crate::model::Model,
    name: &str,
    bounds: Bounds,
) -> Result<crate::import::Imported, ApiError> {
    use crate::import::parse_bytes;
    let imp = match format {
        "json" => {
            let fb: FramesBody = crate::http::body::parse_json(body, bounds)?;
            json_take(fb, model, name)?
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

/// JSON frames as a take of `model`'s labels, with what an import of them records.
fn json_take(
    mut fb: FramesBody,
    model: &crate::model::Model,
    name: &str,
) -> Result<crate::import::Imported, ApiError> {
    let performer = fb.performer.take();
    let take = take_from_frames(fb, model, name)?;
    let info = crate::import::ImportInfo {
        format: "json".into(),
        unit: None,
        profile: None,
        canonical: false,
        lacking: Vec::new(),
        source_points: take.points(),
        performer,
        estimated: Vec::new(),
    };
    Ok(crate::import::Imported { take, info })
}

/// Where an upload goes: a body with a model, or one that waits for its first.
#[derive(Clone)]
pub(in crate::http) enum Dest {
    Bound(std::sync::Arc<Body>),
    Waiting(std::sync::Arc<crate::http::served::Waiting>),
}

impl Dest {
    /// The body with a model; 409 `no_model` for one without (the work needs a model).
    pub(in crate::http) fn bound(self) -> Result<std::sync::Arc<Body>, ApiError> {
        match self {
            Dest::Bound(b) => Ok(b),
            Dest::Waiting(w) => Err(crate::http::served::NoBody::Untrained {
                body: w.name.clone(),
                takes: w.store.takes()?.len(),
            }
            .into()),
        }
    }
}

/// The body a take of `labels` goes to: the one `asked` names (`?body=`), else the one its
/// labels name ([`crate::http::served::Bodies::of_labels`]), else, when they read as a profile
/// no body with a model has, the body of that profile waiting for its first model (made on
/// the first such upload, when `make`: [`crate::http::served::Bodies::waiting_for`]; work that
/// stores nothing makes no body).
pub(in crate::http) fn route(
    state: &AppState,
    asked: Option<&str>,
    labels: &[String],
    make: bool,
) -> Result<Dest, ApiError> {
    use crate::http::served::{BodyMismatch, NoBody};
    let waiting = |name: &str, kind| -> Result<Option<Dest>, ApiError> {
        Ok(state.bodies.waiting_for(name, kind)?.map(Dest::Waiting))
    };
    match asked {
        Some(a) => match state.bodies.named(a) {
            Ok(b) => Ok(Dest::Bound(b)),
            Err(NoBody::Untrained { body, .. }) => waiting(&body, None)?
                .ok_or_else(|| ApiError::internal("a body without a model vanished")),
            Err(e) => Err(e.into()),
        },
        None => match state.bodies.of_labels(labels) {
            Ok(b) => Ok(Dest::Bound(b)),
            Err(BodyMismatch::None {
                detected: Some(p),
                labels: shown,
                held,
                nearest,
            }) => match waiting(&p, kind_of(labels).filter(|_| make))? {
                Some(d) => Ok(d),
                None => Err(BodyMismatch::None {
                    detected: Some(p),
                    labels: shown,
                    held,
                    nearest,
                }
                .into()),
            },
            Err(e) => Err(e.into()),
        },
    }
}

/// Markers or joints, as the profile `labels` read as says.
fn kind_of(labels: &[String]) -> Option<crate::profile::ProfileKind> {
    crate::profile::BodyProfile::detect(labels)
        .ok()
        .map(|p| p.kind)
}

/// [`parse_motion`] into the body the motion belongs to ([`route`]; JSON frames, which are in
/// a model's labels already: the body `?body=` names, else the first whose model has every
/// label). An upload (`make`) may go to a body without a model; work that needs one takes
/// [`Dest::bound`] (409 `no_model`).
#[allow(clippy::too_many_arguments)]
pub(in crate::http) fn parse_dest(
    state: &AppState,
    format: &str,
    body: &[u8],
    opts: &crate::import::ImportOptions,
    asked: Option<&str>,
    name: &str,
    bounds: Bounds,
    make: bool,
) -> Result<(Dest, crate::import::Imported), ApiError> {
    if format == "json" {
        let fb: FramesBody = crate::http::body::parse_json(body, bounds)?;
        let to = match asked {
            Some(a) => state.bodies.named(a)?,
            None => state.bodies.of_frame_labels(&fb.labels),
        };
        let imp = json_take(fb, &to.served.get().model, name)?;
        return Ok((Dest::Bound(to), imp));
    }
    let primary = state.bodies.primary().served.get();
    let imp = parse_motion(format, body, opts, &primary.model, name, bounds)?;
    let to = route(state, asked, &imp.take.labels, make)?;
    Ok((to, imp))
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
    Err(crate::http::body::over_budget(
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
    let opts = q.import_options(&state)?;
    let suggest = q.suggest;
    let st = state.clone();
    let resp = heavy(&state, move || {
        let name = q.name.clone().unwrap_or_else(|| "take".to_string());
        let bounds = Bounds::for_work(
            st.request_memory,
            &st.bodies.primary().served.get().model,
            Work::Ingest,
        );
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
        let to = route(&st, q.body.as_deref(), &imp.take.labels, true)?;
        let upload = Upload::new("amc", vec![("asf", asf), ("amc", amc)]);
        store_new(&st, &to, imp, q.replace, q.name.is_some(), upload, retry)
    })
    .await?;
    with_suggestions(&state, resp, suggest).await
}

/// The answer of an upload, with `suggestions` ([`super::suggest`]) when `suggest`. The take
/// is stored by then: suggestions that cannot be made (a body without a model) are not an
/// error of the upload; the answer says why in `suggestions_error` instead.
async fn with_suggestions(
    state: &AppState,
    stored: Stored,
    suggest: bool,
) -> Result<Response, ApiError> {
    if !suggest {
        return Ok(stored.into_response());
    }
    let (status, id, mut answer) = match &stored {
        Stored::New(c) => (StatusCode::CREATED, c.ingested.id, serde_json::to_value(c)),
        Stored::Existing(d) => (StatusCode::OK, d.summary.id, serde_json::to_value(d)),
    };
    let answer = answer
        .as_mut()
        .map_err(|e| ApiError::internal(e.to_string()))?;
    let st = state.clone();
    let made = crate::http::work::blocking(move || {
        super::suggest::suggest_for(&st, id, super::suggest::DEFAULT_NEIGHBOURS)
    })
    .await;
    match made {
        Ok(s) => {
            answer["suggestions"] =
                serde_json::to_value(s.suggested).map_err(|e| ApiError::internal(e.to_string()))?;
        }
        Err(e) => {
            tracing::info!(take = id, code = e.code, error = %e.message, "upload: no tag suggestions");
            answer["suggestions_error"] = serde_json::json!({"code": e.code, "message": e.message});
        }
    }
    Ok((status, Json(std::mem::take(answer))).into_response())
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
    /// The body the take went to.
    pub body: String,
    /// Whether that body has a model (`false`: the take waits for the body's first retrain;
    /// its frames, original and tags are served meanwhile).
    pub model: bool,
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
fn content_sha256(store: &crate::store::Store, id: TakeId) -> Result<Option<String>, StoreError> {
    match store.take_attrs(id)?.sha256 {
        Some(h) => Ok(Some(h)),
        None => Ok(crate::ingest::original_summary_in(store, id)?.map(|o| o.sha256)),
    }
}

/// The take an upload retries, when it is one (200 with that take): a take carrying its
/// `Idempotency-Key` with its bytes (and its name, when `named`), or one of its name with its
/// bytes (replace or not: a pipeline run again keeps its takes' ids, tags and calibrations).
/// The key with other bytes or another name is 422 `idempotency_key_reused`.
fn stored_already(
    holder: &Holder,
    retry: &Retry,
    name: &str,
    named: bool,
    sha256: &str,
) -> Result<Option<Stored>, ApiError> {
    let store = holder.store();
    let existing = |id: TakeId| -> Result<Option<Stored>, ApiError> {
        let meta = store
            .take(id)?
            .ok_or_else(|| ApiError::internal(format!("take {id} vanished")))?;
        Ok(Some(Stored::Existing(Box::new(detail(holder, id, meta)?))))
    };
    if let Some(key) = &retry.key {
        if let Some(id) = store.take_of_idempotency_key(key)? {
            let meta = store
                .take(id)?
                .ok_or_else(|| ApiError::internal(format!("take {id} vanished")))?;
            let same_bytes = content_sha256(store, id)?.as_deref() == Some(sha256);
            if same_bytes && (!named || meta.name == name) {
                return existing(id);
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
    match store.take_id(name)? {
        Some(id) if content_sha256(store, id)?.as_deref() == Some(sha256) => existing(id),
        _ => Ok(None),
    }
}

/// The first free `take-<n>` name of `store` (`n` from its next id).
fn unnamed_take_name(store: &crate::store::Store) -> Result<String, StoreError> {
    let mut n = store.next_take_id() as usize + 1;
    while store.take_id(&format!("take-{n}"))?.is_some() {
        n += 1;
    }
    Ok(format!("take-{n}"))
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
    to: &Dest,
    imp: crate::import::Imported,
    replace: bool,
    named: bool,
    upload: Upload,
    retry: Retry,
) -> Result<Stored, ApiError> {
    let crate::import::Imported { mut take, mut info } = imp;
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
    let holder = match to {
        Dest::Bound(b) => Holder::Bound(b.clone(), b.served.get()),
        // Its first retrain switched while this upload waited for the lock.
        Dest::Waiting(w) if w.store.is_bound() => {
            let b = state.bodies.named(&w.name)?;
            let live = b.served.get();
            Holder::Bound(b, live)
        }
        Dest::Waiting(w) => Holder::Waiting(w.clone()),
    };
    let store = holder.store();
    if !named {
        take.name = unnamed_take_name(store)?;
    }
    if let Some(done) = stored_already(&holder, &retry, &take.name, named, &sha256)? {
        return Ok(done);
    }
    if let (false, Some(id)) = (replace, store.take_id(&take.name)?) {
        let stored = content_sha256(store, id)?;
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
    let attrs = crate::store::TakeAttrs {
        tags: retry.tags.clone(),
        sha256: Some(sha256.clone()),
        idempotency_key: retry.key,
    };
    let tags = retry.tags;
    let index = match &holder {
        Holder::Bound(_, live) => live.clone(),
        Holder::Waiting(w) => {
            // Kept whatever `store.keep_originals` says: until the body's first retrain the
            // original is the take's only frames.
            let stored = upload.stored(&take.name);
            drop(upload);
            let done =
                crate::ingest::commit_unbound(&w.store, &take, "http", &info, stored, &attrs)?;
            return Ok(Stored::New(Box::new(Created {
                body: w.name.clone(),
                model: false,
                ingested: done,
                tags,
                content_sha256: sha256,
            })));
        }
    };
    let stored = state.keep_originals.then(|| upload.stored(&take.name));
    drop(upload);
    // A rig lacking a few of the model's points (toes) goes in with them estimated.
    let (take, estimated) = crate::ingest::complete_lacking(&index.model, &take)?;
    info.estimated = estimated;
    let mut ready = crate::ingest::prepare_imported(&index, &take, "http", Some(&info))?;
    if let Some(stored) = stored {
        ready.keep_stored_original(stored);
    }
    ready.keep_attrs(attrs);
    let mut done = crate::ingest::commit(&index, ready, true)?;
    done.import = Some(info);
    Ok(Stored::New(Box::new(Created {
        body: holder.body().to_string(),
        model: true,
        ingested: done,
        tags,
        content_sha256: sha256,
    })))
}
