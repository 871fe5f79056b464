//! A stored take read back: `GET /v1/takes/{id}/frames` (the export path, `export.rs`) and
//! `GET /v1/takes/{id}/signature`.

use super::parse_id;
use crate::codec;
use crate::http::error::ApiError;
use crate::http::export::frame_rows;
use crate::http::work::blocking;
use crate::http::AppState;
use crate::store::TakeId;
use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderMap};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};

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
/// decoded poses (with `exact=true`: the original's, [`crate::http::originals::exact_take`]) in world
/// coordinates ([`crate::http::export`]: the range, resampling and the bound on the answer, checked
/// before the take is decoded). `ETag` from the model, the stored frames (and with `exact`, the
/// original's hash) and the resolved request; a matching `If-None-Match` is 304 before anything
/// is decoded.
pub async fn frames(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<FramesQuery>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    use crate::http::export::{self, Format};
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
        let tag = crate::http::etag::of((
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
        if (!q.exact || original.is_some()) && crate::http::etag::matches(&headers, &tag) {
            return Ok(crate::http::etag::not_modified(&tag));
        }
        let take = if q.exact {
            drop(blob);
            crate::http::originals::exact_take(&st, &index, id, budget, |held| {
                req.check_size(format, points, n, held, budget)
            })?
        } else {
            req.check_size(format, points, n, blob.len(), budget)?;
            codec::decode(&index.model, &blob)?
        };
        if format != Format::Json {
            let (bytes, content_type, file) = export::render(&take, &req, format);
            return Ok(crate::http::etag::set(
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
        Ok(crate::http::etag::set(body.into_response(), &tag))
    })
    .await
}

#[derive(Debug, Deserialize)]
pub struct SignatureQuery {
    /// `leaf` (default) or a tree depth the index was built with.
    pub level: Option<String>,
}

/// `GET /v1/takes/{id}/signature`'s answer.
#[derive(Debug, Serialize)]
pub struct SignatureAnswer {
    pub id: TakeId,
    pub level: String,
    pub frames: u32,
    pub runs: Vec<Run>,
    pub transitions: Vec<u32>,
}

/// A run of frames `from..to` on one symbol.
#[derive(Debug, Serialize)]
pub struct Run {
    pub symbol: u32,
    pub from: u32,
    pub to: u32,
}

/// `GET /v1/takes/{id}/signature?level=`: the take's stored cluster transition signature, as
/// runs of frames per symbol, and the frames where the symbol changes.
pub async fn signature(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<SignatureQuery>,
) -> Result<Json<SignatureAnswer>, ApiError> {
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
        Ok(Json(SignatureAnswer {
            id,
            // The token `?level=` accepts, not the display form.
            level: level.token(),
            frames: meta.frames,
            transitions: sig.runs.iter().skip(1).map(|r| r.start).collect(),
            runs: sig
                .runs
                .iter()
                .map(|r| Run {
                    symbol: r.symbol,
                    from: r.start,
                    to: r.end,
                })
                .collect(),
        }))
    })
    .await
}
