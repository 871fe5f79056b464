//! `POST /v1/search`: the k nearest subsequences to a query motion.

use super::error::ApiError;
use super::routes::{json_error, take_from_frames, FramesBody};
use super::takes::blocking;
use super::AppState;
use crate::search::SearchParams;
use crate::store::TakeId;
use axum::extract::State;
use axum::Json;
use serde::{Deserialize, Serialize};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SearchBody {
    /// JSON frames (full marker set, or principal and root markers only).
    pub frames: Option<FramesBody>,
    /// Or a stored take, by id, with an optional frame range.
    pub take: Option<TakeId>,
    pub from: Option<usize>,
    pub to: Option<usize>,
    #[serde(default = "default_k")]
    pub k: usize,
    pub max_distance: Option<u32>,
    /// Index level to start at: 0 = leaves (finest), 1 = a coarser tree level.
    #[serde(default)]
    pub level: usize,
}

/// Largest edit distance a search accepts (signatures of real queries are far shorter).
const MAX_DISTANCE: u32 = 10_000;

fn default_k() -> usize {
    5
}

#[derive(Debug, Serialize)]
pub struct SearchHit {
    pub take: TakeId,
    pub name: String,
    pub from: u32,
    pub to: u32,
    pub distance: u32,
    pub cost: f32,
    pub level: String,
}

/// `POST /v1/search`: the k nearest subsequences to a query motion.
pub async fn search(
    State(state): State<AppState>,
    body: Result<Json<SearchBody>, axum::extract::rejection::JsonRejection>,
) -> Result<Json<serde_json::Value>, ApiError> {
    let Json(b) = body.map_err(json_error)?;
    if b.k == 0 || b.k > 100 {
        return Err(ApiError::bad_request("k must be between 1 and 100"));
    }
    if b.max_distance.is_some_and(|e| e > MAX_DISTANCE) {
        return Err(ApiError::unprocessable(
            "invalid_parameter",
            format!("max_distance must be at most {MAX_DISTANCE}"),
        ));
    }
    let index = state.index.clone();
    blocking(move || {
        let params = SearchParams {
            k: b.k,
            max_distance: b.max_distance,
            level: b.level,
            ..Default::default()
        };
        let (sigs, query_frames) = match (b.frames, b.take) {
            (Some(fb), None) => {
                let take = take_from_frames(fb, &index.model, "query")?;
                let leaves = index.leaves_of_take(&take, None)?;
                (index.signatures(&leaves), leaves.len())
            }
            (None, Some(id)) => {
                // A stored take's range: cut its stored signatures (the same classification a
                // decoded query would get, without decoding and classifying it again).
                let Some(meta) = index.store().take(id)? else {
                    return Err(ApiError::not_found(format!("no take with id {id}")));
                };
                let n = meta.frames as usize;
                let (from, to) = (b.from.unwrap_or(0), b.to.unwrap_or(n));
                if from >= to || to > n {
                    return Err(ApiError::unprocessable(
                        "invalid_range",
                        format!("frames {from}..{to} are not a non-empty range of the take's {n} frames"),
                    ));
                }
                let mut sigs = Vec::new();
                for &level in index.levels() {
                    let sig = index
                        .store()
                        .signature(id, level)?
                        .ok_or_else(|| ApiError::internal(format!("take {id} has no signature")))?;
                    sigs.push(sig.slice(from as u32..to as u32));
                }
                (sigs, to - from)
            }
            _ => {
                return Err(ApiError::bad_request(
                    "give exactly one of `frames` (JSON frames) or `take` (a stored take's id, with optional from/to)",
                ))
            }
        };
        let signature: Vec<u32> = sigs.first().map(|s| s.symbols()).unwrap_or_default();
        let result = index.search_signatures(&sigs, &params)?;
        let hits: Vec<SearchHit> = result
            .hits
            .into_iter()
            .map(|h| SearchHit {
                take: h.take,
                name: h.name,
                from: h.frames.start,
                to: h.frames.end,
                distance: h.distance,
                cost: h.cost,
                level: h.level,
            })
            .collect();
        Ok(Json(serde_json::json!({
            "hits": hits,
            "query_signature": signature,
            "query_frames": query_frames,
        })))
    })
    .await
}
