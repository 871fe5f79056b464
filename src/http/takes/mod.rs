//! Take endpoints, one file per concern: [`upload`] (`POST /v1/takes` in every format, with its
//! retry and idempotency rules), [`list`] (`GET /v1/takes`: filters and cursor), [`edit`]
//! (`PATCH` and `DELETE`), [`frames`] (a take's frames and signature); here, what they share:
//! a take's summary and detail, and `GET /v1/takes/{id}`.

mod edit;
mod frames;
mod list;
mod suggest;
mod upload;

pub use edit::{delete_take, patch_take, MAX_PATCH_BODY_BYTES};
pub use frames::{frames, signature};
pub use list::list;
pub(super) use list::take_filter;
pub use suggest::suggestions;
pub use upload::ingest;
pub(super) use upload::{parse_dest, parse_motion, read_motion_body, upload_options};

use super::error::ApiError;
use super::served::Holder;
use super::work::blocking;
use super::AppState;
use crate::store::{StoreError, TakeId, TakeMeta};
use axum::extract::{Path, State};
use axum::Json;
use serde::Serialize;

pub(super) fn invalid_tags(m: String) -> ApiError {
    ApiError::unprocessable("invalid_tags", m)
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
    /// The body holding the take (its model's profile: `cmu-41`, `canonical-humanoid`...).
    pub body: String,
    /// Whether the body has a model (`false`: the take waits for the body's first retrain;
    /// frames, original and tags are served, search and estimates are not).
    pub model: bool,
}

pub(super) fn summary(holder: &Holder, id: TakeId, m: TakeMeta) -> Result<TakeSummary, StoreError> {
    let store = holder.store();
    let attrs = store.take_attrs(id)?;
    let original = crate::ingest::original_summary_in(store, id)?;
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
        body: holder.body().to_string(),
        model: matches!(holder, Holder::Bound(..)),
    })
}

pub(super) fn detail(holder: &Holder, id: TakeId, m: TakeMeta) -> Result<TakeDetail, ApiError> {
    Ok(TakeDetail {
        summary: summary(holder, id, m)?,
        import: crate::ingest::import_info_in(holder.store(), id)?,
    })
}

/// The store holding take `id` (its body with a model or not); 404 when none does.
pub(super) fn holder_of(state: &AppState, id: TakeId) -> Result<Holder, ApiError> {
    state
        .bodies
        .holder_of_take(id)?
        .ok_or_else(|| ApiError::not_found(format!("no take with id {id}")))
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
    blocking(move || {
        let holder = holder_of(&state, id)?;
        match holder.store().take(id)? {
            Some(m) => Ok(Json(detail(&holder, id, m)?)),
            None => Err(ApiError::not_found(format!("no take with id {id}"))),
        }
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
