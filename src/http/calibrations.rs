//! `/v1/calibrations`: named performer calibrations ([`crate::calibration`]), fitted on a short
//! segment of the performer with every model marker present, kept in the store, and used by
//! `POST /v1/estimate?calibration=NAME` to correct estimates from the principal markers.
//!
//! A calibration belongs to the model it was fitted with (its fingerprint is kept with it); a
//! request that would apply it to another model is refused (409), never silently misapplied.

use super::body::{parse_json, read_json, take_from_frames, Bounds, FramesBody, Work};
use super::error::ApiError;
use super::work::{blocking, heavy};
use super::AppState;
use crate::calibration::{self, Calibration, Method, Source, Stored, Target};
use crate::codec;
use crate::search::Index;
use crate::store::TakeId;
use axum::extract::{Path, Query, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationBody {
    pub name: String,
    /// A stored take, by id, and its frame range (default: the whole take)...
    pub take: Option<TakeId>,
    pub from: Option<usize>,
    pub to: Option<usize>,
    /// ...or the segment's frames, every model marker present.
    pub frames: Option<FramesBody>,
    /// `affine` (default: the mean residual plus a slope on the principal markers) or
    /// `offset` (the mean residual alone).
    pub method: Option<String>,
    /// The body whose model it is fitted with; default: the take's, or the frames'.
    #[serde(default)]
    pub body: Option<String>,
}

/// What the API says of a calibration (the fitted numbers stay in the store).
#[derive(Debug, Serialize)]
pub struct CalibrationSummary {
    pub name: String,
    pub model_fingerprint: String,
    /// Whether it was fitted with the model the service runs now (only then is it usable).
    pub current_model: bool,
    pub created_unix_s: u64,
    pub method: Method,
    pub source: Source,
    /// Complete frames the calibration was fitted on.
    pub frames: usize,
    /// RMS per marker (mm) of the model's estimate on the segment, before and after the
    /// correction: how far this performer is from the training set, and what is left.
    pub segment_rms_before_mm: f64,
    pub segment_rms_after_mm: f64,
    /// The model's rigid bones whose length the segment measured (estimates are held to them;
    /// 0 for a calibration stored before bone lengths were measured).
    pub bones_measured: usize,
}

fn summary(s: &Stored, current: &str) -> CalibrationSummary {
    CalibrationSummary {
        name: s.name.clone(),
        model_fingerprint: s.model_fingerprint.clone(),
        current_model: s.model_fingerprint == current,
        created_unix_s: s.created_unix_s,
        method: s.calibration.method,
        source: s.source.clone(),
        frames: s.calibration.frames,
        segment_rms_before_mm: s.calibration.segment_rms_before_mm,
        segment_rms_after_mm: s.calibration.segment_rms_after_mm,
        bones_measured: s.calibration.bone_lengths.len(),
    }
}

#[derive(Debug, Serialize)]
pub struct CalibrationList {
    pub calibrations: Vec<CalibrationSummary>,
    /// Most calibrations the store holds ([`calibration::MAX_STORED`]).
    pub limit: usize,
}

fn fingerprint(index: &Index) -> Result<String, ApiError> {
    index
        .store()
        .fingerprint()?
        .ok_or_else(|| ApiError::internal("the store is not bound to a model"))
}

fn decode_stored(bytes: &[u8], name: &str) -> Result<Stored, ApiError> {
    serde_json::from_slice(bytes)
        .map_err(|e| ApiError::internal(format!("stored calibration {name:?} is unreadable: {e}")))
}

fn checked_name(name: &str) -> Result<(), ApiError> {
    calibration::check_name(name).map_err(|m| ApiError::unprocessable("invalid_name", m))
}

/// The calibration `name`, checked to belong to the served model: what
/// `POST /v1/estimate?calibration=NAME` applies.
pub(super) fn usable(index: &Index, name: &str) -> Result<Calibration, ApiError> {
    checked_name(name)?;
    let bytes = index
        .store()
        .calibration(name)?
        .ok_or_else(|| ApiError::not_found(format!("no calibration named {name:?}")))?;
    let stored = decode_stored(&bytes, name)?;
    let current = fingerprint(index)?;
    if stored.model_fingerprint != current {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "calibration_model_mismatch",
            format!(
                "calibration {name:?} was fitted with model {}, and the service runs model \
                 {current}: calibrate the performer again with this model",
                stored.model_fingerprint
            ),
        ));
    }
    Ok(stored.calibration)
}

/// `POST /v1/calibrations` (a write): fits and stores a calibration from a take range or
/// frames. 201 with the summary; 409 when the name is taken or the store holds
/// [`calibration::MAX_STORED`]; 422 when the segment has no frame with every marker.
pub async fn create(
    State(state): State<AppState>,
    req: axum::extract::Request,
) -> Result<Response, ApiError> {
    let bytes = read_json(req, &state).await?;
    let writes = state.writes.clone();
    let budget = state.request_memory;
    let st = state.clone();
    let stored = heavy(&state, move || {
        // Parsed on the worker, under the request's memory budget (as an estimate's frames).
        let primary = st.bodies.primary().served.get();
        let body: CalibrationBody = parse_json(
            &bytes,
            Bounds::for_work(budget, &primary.model, Work::Estimate),
        )?;
        drop(bytes);
        // Kept in the store of the body whose model it is fitted with.
        let index = match (&body.body, body.take, &body.frames) {
            (Some(name), _, _) => st.bodies.named(name)?.served.get(),
            (None, Some(id), _) => st.bodies.live_for_take(id)?,
            (None, None, Some(fb)) => st.bodies.of_frame_labels(&fb.labels).served.get(),
            _ => primary,
        };
        let stored = fit(&index, body)?;
        keep(&index, &writes, &stored)?;
        Ok(stored)
    })
    .await?;
    let current = stored.model_fingerprint.clone();
    Ok((
        StatusCode::CREATED,
        [(
            header::LOCATION,
            format!("/v1/calibrations/{}", stored.name),
        )],
        Json(summary(&stored, &current)),
    )
        .into_response())
}

/// The body's `method`: `affine` (the default) or `offset`.
fn method_of(method: Option<&str>) -> Result<Method, ApiError> {
    match method {
        None | Some("affine") => Ok(Method::Affine),
        Some("offset") => Ok(Method::Offset),
        Some(other) => Err(ApiError::unprocessable(
            "invalid_parameter",
            format!("method {other:?}: expected affine or offset"),
        )),
    }
}

/// The segment a calibration is fitted on: the take it is part of, its frames there, and where
/// it came from.
struct Segment {
    take: crate::take::Take,
    range: std::ops::Range<usize>,
    source: Source,
}

/// A segment given as frames (the whole of them).
fn frames_segment(
    frames: FramesBody,
    from: Option<usize>,
    to: Option<usize>,
    model: &crate::model::Model,
) -> Result<Segment, ApiError> {
    if from.is_some() || to.is_some() {
        return Err(ApiError::unprocessable(
            "invalid_parameter",
            "from/to go with take; send only the segment's frames",
        ));
    }
    let take = take_from_frames(frames, model, "calibration")?;
    let n = take.frames();
    check_segment(n)?;
    Ok(Segment {
        take,
        range: 0..n,
        source: Source::Frames { frames: n },
    })
}

/// A stored take's range (default: the whole take), checked before the take is decoded.
fn take_segment(
    index: &Index,
    id: TakeId,
    from: Option<usize>,
    to: Option<usize>,
) -> Result<Segment, ApiError> {
    let meta = index
        .store()
        .take(id)?
        .ok_or_else(|| ApiError::not_found(format!("no take with id {id}")))?;
    let from = from.unwrap_or(0);
    let to = to.unwrap_or(meta.frames as usize);
    if from >= to || to > meta.frames as usize {
        return Err(ApiError::unprocessable(
            "invalid_range",
            format!(
                "frames {from}..{to} are not a non-empty range of the take's {} frames",
                meta.frames
            ),
        ));
    }
    check_segment(to - from)?;
    let blob = index
        .frames_blob(id)?
        .ok_or_else(|| ApiError::not_found(format!("no take with id {id}")))?;
    Ok(Segment {
        take: codec::decode(&index.model, &blob)?,
        range: from..to,
        source: Source::Take {
            take: id,
            take_name: meta.name,
            from,
            to,
        },
    })
}

/// Fits the body's calibration on its segment, with the served model.
fn fit(index: &Index, body: CalibrationBody) -> Result<Stored, ApiError> {
    let model = &index.model;
    checked_name(&body.name)?;
    let method = method_of(body.method.as_deref())?;
    let Segment {
        take,
        range,
        source,
    } = match (body.take, body.frames) {
        (Some(_), Some(_)) | (None, None) => {
            return Err(ApiError::unprocessable(
                "invalid_parameter",
                "give either take (with from/to) or frames",
            ))
        }
        (None, Some(frames)) => frames_segment(frames, body.from, body.to, model)?,
        (Some(id), None) => take_segment(index, id, body.from, body.to)?,
    };
    let norm = model.normalise_take(&take)?;
    let segment = range.len();
    let poses = calibration::complete_frames(&norm, range);
    if poses.is_empty() {
        return Err(ApiError::unprocessable(
            "missing_markers",
            format!(
                "none of the segment's {} frames has every one of the model's {} markers \
                 (and its root): a calibration is fitted on frames captured with the full \
                 marker set",
                segment,
                model.labels.len()
            ),
        ));
    }
    let fitted = calibration::calibrate(model, Target::Model, method, &poses)
        .map_err(|e| ApiError::unprocessable("missing_markers", e.to_string()))?;
    Ok(Stored {
        name: body.name,
        model_fingerprint: fingerprint(index)?,
        created_unix_s: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs()),
        source,
        calibration: fitted,
    })
}

/// Stores a fitted calibration: the count check and the insert under the write lock, so two
/// creations cannot both pass the limit; 409 over the limit or for a name taken.
fn keep(index: &Index, writes: &std::sync::Mutex<()>, stored: &Stored) -> Result<(), ApiError> {
    let bytes = serde_json::to_vec(stored)
        .map_err(|e| ApiError::internal(format!("calibration does not serialise: {e}")))?;
    let _w = writes
        .lock()
        .map_err(|_| ApiError::internal("write lock poisoned"))?;
    if index.store().calibration_count() >= calibration::MAX_STORED {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "too_many_calibrations",
            format!(
                "the store holds {} calibrations, its limit: delete some first",
                calibration::MAX_STORED
            ),
        ));
    }
    if !index.store().insert_calibration(&stored.name, &bytes)? {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "exists",
            format!(
                "a calibration named {:?} exists; delete it first or choose another name",
                stored.name
            ),
        ));
    }
    Ok(())
}

fn check_segment(frames: usize) -> Result<(), ApiError> {
    if frames > calibration::MAX_SEGMENT_FRAMES {
        return Err(ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "segment_too_long",
            format!(
                "a calibration segment has at most {} frames; this one has {frames} (a second \
                 or two of the performer is enough)",
                calibration::MAX_SEGMENT_FRAMES
            ),
        ));
    }
    Ok(())
}

/// `?body=` of the calibration reads and deletes: whose calibrations (default: the first body's).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyQuery {
    /// A body's name.
    pub body: Option<String>,
}

/// `GET /v1/calibrations[?body=]`: every calibration stored with the body's model, by name.
pub async fn list(
    State(state): State<AppState>,
    Query(q): Query<BodyQuery>,
) -> Result<Json<CalibrationList>, ApiError> {
    let index = state.bodies.chosen(q.body.as_deref())?.served.get();
    blocking(move || {
        let current = fingerprint(&index)?;
        let calibrations = index
            .store()
            .calibrations()?
            .iter()
            .map(|(name, bytes)| Ok(summary(&decode_stored(bytes, name)?, &current)))
            .collect::<Result<_, ApiError>>()?;
        Ok(Json(CalibrationList {
            calibrations,
            limit: calibration::MAX_STORED,
        }))
    })
    .await
}

/// `GET /v1/calibrations/{name}`.
pub async fn get_one(
    State(state): State<AppState>,
    Path(name): Path<String>,
    Query(q): Query<BodyQuery>,
) -> Result<Json<CalibrationSummary>, ApiError> {
    checked_name(&name)?;
    let index = state.bodies.chosen(q.body.as_deref())?.served.get();
    blocking(move || {
        let bytes = index
            .store()
            .calibration(&name)?
            .ok_or_else(|| ApiError::not_found(format!("no calibration named {name:?}")))?;
        Ok(Json(summary(
            &decode_stored(&bytes, &name)?,
            &fingerprint(&index)?,
        )))
    })
    .await
}

/// `DELETE /v1/calibrations/{name}` (a write): 204, or 404 when there is none.
pub async fn delete(
    State(state): State<AppState>,
    Path(name): Path<String>,
    Query(q): Query<BodyQuery>,
) -> Result<StatusCode, ApiError> {
    checked_name(&name)?;
    let index = state.bodies.chosen(q.body.as_deref())?.served.get();
    blocking(move || {
        if index.store().delete_calibration(&name)? {
            Ok(StatusCode::NO_CONTENT)
        } else {
            Err(ApiError::not_found(format!(
                "no calibration named {name:?}"
            )))
        }
    })
    .await
}
