//! `GET /v1/takes/{id}/suggestions`, and `?suggest=true` on an upload: tags for a take from
//! its nearest tagged takes ([`crate::search::suggest`]). Read-only: a suggestion becomes a tag
//! by `PATCH /v1/takes/{id}` only.

use super::{holder_of, parse_id};
use crate::http::error::ApiError;
use crate::http::search::{stored_query, DEFAULT_BUDGET_MS};
use crate::http::served::Holder;
use crate::http::work::blocking;
use crate::http::AppState;
use crate::search::refine::{RefineParams, MAX_QUERY_ROWS};
use crate::search::suggest::{Suggested, MAX_NEIGHBOURS};
use crate::search::Index;
use crate::store::TakeId;
use axum::extract::{Path, Query, State};
use axum::Json;
use serde::{Deserialize, Serialize};

/// Neighbours the vote draws on when a request names none.
pub const DEFAULT_NEIGHBOURS: usize = 5;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SuggestQuery {
    /// Nearest tagged takes that vote, 1 to [`MAX_NEIGHBOURS`]; default [`DEFAULT_NEIGHBOURS`].
    pub k: Option<usize>,
}

/// The answer: the take, its body, and [`Suggested`].
#[derive(Debug, Serialize)]
pub struct Suggestions {
    pub take: TakeId,
    pub body: String,
    #[serde(flatten)]
    pub suggested: Suggested,
}

/// `GET /v1/takes/{id}/suggestions?k=`: the tags of the take's `k` nearest tagged takes,
/// each with its confidence and the takes it came from.
pub async fn suggestions(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<SuggestQuery>,
) -> Result<Json<Suggestions>, ApiError> {
    let id = parse_id(&id)?;
    let k = q.k.unwrap_or(DEFAULT_NEIGHBOURS);
    if k == 0 || k > MAX_NEIGHBOURS {
        return Err(ApiError::unprocessable(
            "invalid_parameter",
            format!("k must be between 1 and {MAX_NEIGHBOURS}"),
        ));
    }
    blocking(move || suggest_for(&state, id, k).map(Json)).await
}

/// [`suggestions`] of stored take `id`: 404 for no such take, 409 `no_model` for a take of a
/// body without a model.
pub(in crate::http) fn suggest_for(
    state: &AppState,
    id: TakeId,
    k: usize,
) -> Result<Suggestions, ApiError> {
    let index = match holder_of(state, id)? {
        Holder::Bound(_, live) => live,
        Holder::Waiting(_) => state.bodies.live_for_take(id)?,
    };
    let suggested = suggest_in(&index, id, k)?;
    Ok(Suggestions {
        take: id,
        body: index.model.profile.name.clone(),
        suggested,
    })
}

/// The suggestions of take `id` of `index`. The query is the whole take, or its middle
/// [`MAX_QUERY_ROWS`] feature rows when it is longer (what a refined query may hold).
fn suggest_in(index: &Index, id: TakeId, k: usize) -> Result<Suggested, ApiError> {
    let Some(meta) = index.store().take(id)? else {
        return Err(ApiError::not_found(format!("no take with id {id}")));
    };
    let n = meta.frames as usize;
    let rows = index.take_features(id)?.map_or(0, |f| f.len());
    let (from, to) = if rows > MAX_QUERY_ROWS {
        // Frames per feature row, rounded up, so the range holds at most the rows allowed.
        let per_row = n.div_ceil(rows);
        let keep = (MAX_QUERY_ROWS - 1) * n / rows / per_row * per_row;
        let from = (n - keep) / 2;
        (from, from + keep)
    } else {
        (0, n)
    };
    let q = stored_query(index, id, Some(from), Some(to), true, false)?;
    let features = q.features.as_ref().ok_or_else(|| {
        ApiError::unprocessable(
            "no_frames",
            format!("take {id} has no stored frames to compare"),
        )
    })?;
    let refine = RefineParams {
        budget_ms: Some(DEFAULT_BUDGET_MS),
        ..RefineParams::default()
    };
    Ok(index.suggest((&q.sigs, features), k, Some(id), refine)?)
}
