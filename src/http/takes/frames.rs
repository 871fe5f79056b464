//! A stored take read back: `GET /v1/takes/{id}/frames` (the export path, `export.rs`; with
//! `fill=true` the take's gaps filled first, `filled.rs`) and `GET /v1/takes/{id}/signature`.

use super::parse_id;
use crate::codec;
use crate::estimate::BoneLengths;
use crate::fill::GapReport;
use crate::http::error::ApiError;
use crate::http::export::frame_rows;
use crate::http::filled::{self, FrameFill};
use crate::http::served::{Holder, NoBody, Waiting};
use crate::http::work::{blocking, heavy};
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
    /// `json` (default), `c3d`, `csv`, `trc` or `bvh` (a skeleton take's joint rotations).
    pub format: Option<String>,
    /// The take parsed from its original (the capture as uploaded) instead of its compressed
    /// frames (within the model's ε of it); 404 `no_original` for a take without one.
    #[serde(default)]
    pub exact: bool,
    /// Fill the take's gaps (as `POST /v1/estimate` does) before answering: JSON says how
    /// each sample was filled, C3D carries the expected errors as residuals. Nothing stored
    /// changes.
    #[serde(default)]
    pub fill: bool,
    /// With `fill`: fill even where a measured sample jumps impossibly far.
    #[serde(default)]
    pub allow_jumps: bool,
    /// With `fill`: hold the model's estimates to the performer's bone lengths (`take`, the
    /// default) or not (`off`).
    pub bone_lengths: Option<BoneLengths>,
    /// With `fill`: a stored performer calibration correcting the model's estimates.
    pub calibration: Option<String>,
}

impl FramesQuery {
    /// 422 `invalid_parameter` for options that do not go together.
    fn check(&self, format: crate::http::export::Format) -> Result<(), ApiError> {
        if self.fill && format == crate::http::export::Format::Bvh {
            return Err(ApiError::unprocessable(
                "invalid_parameter",
                "fill=true and format=bvh: a BVH is the skeleton's rotations, with no gaps to fill; \
                 ask for format=json, c3d, csv or trc with fill=true",
            ));
        }
        if !self.fill
            && (self.allow_jumps || self.bone_lengths.is_some() || self.calibration.is_some())
        {
            return Err(ApiError::unprocessable(
                "invalid_parameter",
                "allow_jumps, bone_lengths and calibration are options of fill: add fill=true",
            ));
        }
        Ok(())
    }
}

/// `GET /v1/takes/{id}/frames?from=&to=&from_s=&to_s=&fps=&format=json|c3d|csv|trc|bvh&exact=&fill=`:
/// decoded poses (with `exact=true`: the original's, [`crate::http::originals::exact_take`]) in world
/// coordinates ([`crate::http::export`]: the range, resampling and the bound on the answer, checked
/// before the take is decoded). With `fill=true` the whole take's gaps are filled first (on a
/// heavy-request slot, [`filled::run`]) and the range made from the filled take. A BVH comes
/// from the original BVH when there is one ([`crate::http::export::bvh`]). `ETag` from the
/// model, the stored frames (and with `exact`, the original's hash) and the resolved request; a
/// matching `If-None-Match` is 304 before anything is decoded.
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
    q.check(format)?;
    if let Some(Holder::Waiting(w)) = state.bodies.holder_of_take(id)? {
        if q.fill {
            return Err(NoBody::Untrained {
                body: w.name.clone(),
                takes: w.store.takes()?.len(),
            }
            .into());
        }
        return blocking(move || unbound_frames(&state, &w, id, format, &query, &headers)).await;
    }
    let index = state.bodies.live_for_take(id)?;
    let budget = state.request_memory;
    let st = state.clone();
    let fill = q.fill;
    let work = move || {
        // A take exists only through its committed record; a blob alone (a write cut short
        // before its commit, swept at the next open) is not served.
        let (meta, blob) = match (index.store().take(id)?, index.frames_blob(id)?) {
            (Some(meta), Some(blob)) => (meta, blob),
            _ => return Err(ApiError::not_found(format!("no take with id {id}"))),
        };
        let (n, points) = (meta.frames as usize, index.model.labels.len());
        let req = export::resolve(&query, n, meta.fps)?;
        // With `exact` (and a BVH, made from an original BVH), the answer is made from the
        // original: its hash is in the tag.
        let original = if q.exact || format == Format::Bvh {
            crate::ingest::original_summary(&index, id)?.map(|o| o.sha256)
        } else {
            None
        };
        // A calibration's name may be given to another one later: its bytes are in the tag.
        let calibration_crc = match q.calibration.as_deref() {
            Some(name) => index
                .store()
                .calibration(name)?
                .map(|b| crc32fast::hash(&b)),
            None => None,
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
            (
                q.fill,
                q.allow_jumps,
                q.bone_lengths == Some(BoneLengths::Off),
            ),
            (q.calibration.as_deref(), calibration_crc),
        ));
        // A take without an original answers exact requests 404, never 304.
        if (!q.exact || original.is_some()) && crate::http::etag::matches(&headers, &tag) {
            return Ok(crate::http::etag::not_modified(&tag));
        }
        if format == Format::Bvh {
            use crate::http::export::bvh;
            if let Some((bytes, file)) =
                bvh::from_original(&st, index.store(), id, n, &req, budget)?
            {
                return Ok(attachment(bytes, "text/plain; charset=utf-8", &file, &tag));
            }
            bvh::check_skeleton(&index.model, id)?;
        }
        let check = |held: usize| req.check_size(format, points, n, held, budget, fill);
        let take = if q.exact {
            drop(blob);
            crate::http::originals::exact_take(&st, &index, id, budget, check)?
        } else {
            check(blob.len())?;
            codec::decode(&index.model, &blob)?
        };
        let (take, filled) = if fill {
            let (take, f) = filled_take(&index, take, &q, &req)?;
            (take, Some(f))
        } else {
            (take, None)
        };
        let samples = filled.as_ref().map(|f| &f.0);
        if format != Format::Json {
            let (bytes, content_type, file) = export::render(&take, &req, format, samples)?;
            return Ok(attachment(bytes, content_type, &file, &tag));
        }
        let body = json_answer(id, take, &req, filled);
        Ok(crate::http::etag::set(Json(body).into_response(), &tag))
    };
    if fill {
        heavy(&state, work).await
    } else {
        blocking(work).await
    }
}

/// The frames of a take whose body has no model yet: read from its original (every point the
/// file has, as its profile read them; `exact` is what they are anyway), in any format; a BVH
/// from an original BVH only. `ETag` from the original's hash and the resolved request.
fn unbound_frames(
    state: &AppState,
    w: &Waiting,
    id: TakeId,
    format: crate::http::export::Format,
    query: &crate::http::export::Query,
    headers: &HeaderMap,
) -> Result<Response, ApiError> {
    use crate::http::export::{self, Format};
    let budget = state.request_memory;
    let meta = w
        .store
        .take(id)?
        .ok_or_else(|| ApiError::not_found(format!("no take with id {id}")))?;
    let n = meta.frames as usize;
    let req = export::resolve(query, n, meta.fps)?;
    let original = crate::ingest::original_summary_in(&w.store, id)?;
    let tag = crate::http::etag::of((
        "unbound",
        id,
        original.as_ref().map(|o| o.sha256.clone()),
        format!("{format:?}"),
        (req.from, req.to, req.plan.first, req.plan.count),
        req.plan.fps.to_bits(),
    ));
    if crate::http::etag::matches(headers, &tag) {
        return Ok(crate::http::etag::not_modified(&tag));
    }
    if format == Format::Bvh {
        if let Some((bytes, file)) =
            crate::http::export::bvh::from_original(state, &w.store, id, n, &req, budget)?
        {
            return Ok(attachment(bytes, "text/plain; charset=utf-8", &file, &tag));
        }
        return Err(ApiError::unprocessable(
            "not_a_skeleton",
            format!("take {id} has no BVH original and its body {:?} has no model yet to write one from: ask for format=json, c3d, csv or trc", w.name),
        ));
    }
    // Points in the file: the profile keeps at most these.
    let points = crate::ingest::import_info_in(&w.store, id)?.map_or(0, |i| i.source_points);
    let check = |held: usize| req.check_size(format, points, n, held, budget, false);
    let take = crate::http::originals::unbound_take(state, &w.store, &w.import, id, budget, check)?;
    if format != Format::Json {
        let (bytes, content_type, file) = export::render(&take, &req, format, None)?;
        return Ok(attachment(bytes, content_type, &file, &tag));
    }
    let body = json_answer(id, take, &req, None);
    Ok(crate::http::etag::set(Json(body).into_response(), &tag))
}

/// A file answer: `bytes` as an attachment named `file`, with the `ETag`.
fn attachment(bytes: Vec<u8>, content_type: &str, file: &str, tag: &str) -> Response {
    crate::http::etag::set(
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
        tag,
    )
}

/// `take` (the stored one, or its original's) with its gaps filled, the whole take so that a
/// range's answer is part of the whole take's; the samples' records and the gaps in the range.
fn filled_take(
    index: &crate::search::Index,
    take: crate::take::Take,
    q: &FramesQuery,
    req: &crate::http::export::Request,
) -> Result<(crate::take::Take, (filled::Samples, Vec<GapReport>)), ApiError> {
    let calibration = q
        .calibration
        .as_deref()
        .map(|name| crate::http::calibrations::usable(index, name))
        .transpose()?;
    let opts = filled::Options {
        calibration,
        bone_lengths: q.bone_lengths.unwrap_or_default(),
        allow_jumps: q.allow_jumps,
    };
    let (done, samples) = filled::run(&index.model, take, &opts)?;
    let gaps = filled::gaps_within(&done.gaps, req.from, req.to);
    Ok((done.take, (samples, gaps)))
}

/// The JSON answer of frames `req` of `take`, with a fill's fields when it was filled.
fn json_answer(
    id: TakeId,
    take: crate::take::Take,
    req: &crate::http::export::Request,
    filled: Option<(filled::Samples, Vec<GapReport>)>,
) -> Frames {
    let part = crate::http::export::frames(&take, req);
    let (samples, gaps) = filled.unzip();
    let fills: Option<Vec<FrameFill>> = samples.map(|s| {
        let at = s.resample(take.fps, take.points(), req.from, req.to, req.plan);
        (0..part.frames()).map(|fr| at.frame(&part, fr)).collect()
    });
    drop(take);
    let mut body = Frames {
        id,
        frames: frame_rows(&part),
        name: part.name,
        labels: part.labels,
        fps: part.fps,
        from: req.plan.first,
        to: req.plan.first + req.plan.count,
        expected_error_mm: None,
        mix: None,
        low_confidence: None,
        gaps,
    };
    if let Some(fills) = fills {
        let (mut e, mut x, mut l) = (Vec::new(), Vec::new(), Vec::new());
        for f in fills {
            e.push(f.expected_error_mm);
            x.push(f.mix);
            l.push(f.low_confidence);
        }
        (body.expected_error_mm, body.mix, body.low_confidence) = (Some(e), Some(x), Some(l));
    }
    body
}

/// The JSON answer of the frames endpoint; the fill's fields only with `fill=true`.
#[derive(Serialize)]
struct Frames {
    id: TakeId,
    name: String,
    labels: Vec<String>,
    fps: f64,
    from: usize,
    to: usize,
    frames: Vec<Vec<Option<f32>>>,
    /// Per frame, per marker ([`FrameFill::expected_error_mm`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    expected_error_mm: Option<Vec<Vec<Option<f32>>>>,
    /// Per frame, per marker ([`FrameFill::mix`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    mix: Option<Vec<Vec<Option<[f32; 3]>>>>,
    /// Per frame, the low-confidence markers ([`FrameFill::low_confidence`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    low_confidence: Option<Vec<Vec<usize>>>,
    /// The take's gaps with a frame in the range (frames at the take's own rate).
    #[serde(skip_serializing_if = "Option::is_none")]
    gaps: Option<Vec<GapReport>>,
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
    let index = state.bodies.live_for_take(id)?;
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
