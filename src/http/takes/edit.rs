//! `PATCH /v1/takes/{id}` (tags) and `DELETE /v1/takes/{id}`: the take writes after upload.

use super::{invalid_tags, parse_id, summary, TakeSummary};
use crate::http::error::{ApiError, AppJson};
use crate::http::work::blocking;
use crate::http::AppState;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::Json;
use serde::Deserialize;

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
    patch: Result<AppJson<TagsPatch>, ApiError>,
) -> Result<Json<TakeSummary>, ApiError> {
    let id = parse_id(&id)?;
    // The body is limited to MAX_PATCH_BODY_BYTES by the route (`super::super::handlers`).
    let AppJson(patch) = patch.map_err(|e| match e.status {
        StatusCode::PAYLOAD_TOO_LARGE => ApiError::new(
            e.status,
            "body_too_large",
            format!("a PATCH body is at most {MAX_PATCH_BODY_BYTES} bytes"),
        ),
        _ => e,
    })?;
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
        let holder = super::holder_of(&st, id)?;
        let edited = holder.store().update_tags(id, |now| match set {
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
                let m = holder
                    .store()
                    .take(id)?
                    .ok_or_else(|| ApiError::not_found(format!("no take with id {id}")))?;
                Ok(Json(summary(&holder, id, m)?))
            }
        }
    })
    .await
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
        let deleted = match super::holder_of(&st, id)? {
            crate::http::served::Holder::Bound(_, index) => index.delete(id)?,
            crate::http::served::Holder::Waiting(w) => w.store.delete_take(id)?,
        };
        if deleted {
            Ok(StatusCode::NO_CONTENT)
        } else {
            Err(ApiError::not_found(format!("no take with id {id}")))
        }
    })
    .await
}
