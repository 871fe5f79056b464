//! Endpoints that read a motion file and store nothing: `POST /v1/import` (the file as JSON
//! frames over the model's markers) and `POST /v1/compress` (the file compressed and decoded
//! again, with the error the codec actually made). The viewer's compression and search-by-upload
//! views use them; a pipeline can use them to check a file before ingesting it.

use super::body::{Bounds, Work};
use super::error::ApiError;
use super::export::{frame_rows, round_01mm};
use super::takes::{parse_dest, read_motion_body, upload_options};
use super::work::heavy;
use super::AppState;
use crate::codec::{self, EncodeOptions};
use crate::take::Take;
use axum::extract::{Query, State};
use axum::http::HeaderMap;
use axum::Json;
use serde::{Deserialize, Serialize};

#[derive(Serialize)]
pub struct Imported {
    /// The body whose marker set the frames are over.
    pub body: String,
    pub name: String,
    pub fps: f64,
    pub labels: Vec<String>,
    pub frames: Vec<Vec<Option<f32>>>,
    /// What import decided: format, length unit and why, profile.
    pub import: crate::import::ImportInfo,
}

#[derive(Serialize)]
pub struct Compressed {
    /// The body whose model compressed the take.
    pub body: String,
    pub name: String,
    pub fps: f64,
    pub labels: Vec<String>,
    pub frames: usize,
    pub tolerance_mm: f64,
    /// frames × markers × 3 × 4 (f32 coordinates).
    pub raw_bytes: usize,
    pub compressed_bytes: usize,
    pub ratio: f64,
    /// Largest per-frame RMS per-marker error, measured on the decoded take (world, mm).
    pub max_error_mm: f32,
    /// RMS per-marker error over every present sample.
    pub rms_error_mm: f64,
    /// Per frame: RMS per-marker error of the decoded take.
    pub frame_error_mm: Vec<f32>,
    pub original: Vec<Vec<Option<f32>>>,
    pub decoded: Vec<Vec<Option<f32>>>,
}

#[derive(Debug, Deserialize)]
pub struct FileQuery {
    /// `c3d`, `bvh` or `json`; default from the content type, then from the bytes.
    pub format: Option<String>,
    /// Name to report (default `upload`).
    pub name: Option<String>,
    /// `POST /v1/compress` only: ε for this stream, at most the model's (the default).
    pub tolerance_mm: Option<f64>,
    /// BVH length unit; default: decided from the skeleton. One that makes the performer no
    /// human is 422 `implausible_unit`.
    pub unit: Option<String>,
    /// Take `unit` even when it makes the performer no human.
    #[serde(default)]
    pub unit_force: bool,
    /// How labels are read: `auto`, `raw`, or a built-in profile's name.
    pub profile: Option<String>,
    /// The body whose model reads the file; default: the one its labels name.
    pub body: Option<String>,
}

impl FileQuery {
    /// The request's import options ([`upload_options`]).
    fn import_options(&self, state: &AppState) -> Result<crate::import::ImportOptions, ApiError> {
        let (unit, profile) = (self.unit.as_deref(), self.profile.as_deref());
        upload_options(state, unit, self.unit_force, profile)
    }
}

/// Finest tolerance `POST /v1/compress` takes (the codec's quantisers go no finer than ~1e-3 mm).
pub const MIN_TOLERANCE_MM: f64 = 0.01;

/// Longest take import and compress answer (7 minutes at 120 fps): both send every frame back as
/// JSON (compress twice), so the response, not the body limit, bounds their memory.
pub const MAX_FILE_FRAMES: usize = 50_000;

/// The file's points in the model's marker order; a file lacking markers is refused by name.
/// Refuses an empty take and one over [`MAX_FILE_FRAMES`].
fn over_model_markers(take: Take, model: &crate::model::Model) -> Result<Take, ApiError> {
    if take.frames() == 0 {
        return Err(ApiError::unprocessable(
            "empty_take",
            "the take has no frames",
        ));
    }
    if take.frames() > MAX_FILE_FRAMES {
        return Err(ApiError::new(
            axum::http::StatusCode::PAYLOAD_TOO_LARGE,
            "too_many_frames",
            format!(
                "{}: {} frames; import and compress answer at most {MAX_FILE_FRAMES} (ingest the take with POST /v1/takes instead)",
                take.name,
                take.frames()
            ),
        ));
    }
    take.select(&model.labels).map_err(|lacking| {
        ApiError::unprocessable(
            "missing_markers",
            format!(
                "{}: lacks the model's markers {}",
                take.name,
                lacking.join(" ")
            ),
        )
    })
}

/// `POST /v1/import`: a C3D, BVH or JSON body as JSON frames over the model's marker set.
pub async fn import(
    State(state): State<AppState>,
    Query(q): Query<FileQuery>,
    headers: HeaderMap,
    req: axum::extract::Request,
) -> Result<Json<Imported>, ApiError> {
    let opts = q.import_options(&state)?;
    let (body, format) = read_motion_body(&state, q.format.as_deref(), &headers, req).await?;
    let budget = state.request_memory;
    let st = state.clone();
    heavy(&state, move || {
        let name = q.name.unwrap_or_else(|| "upload".into());
        let primary = st.bodies.primary().served.get();
        let bounds = Bounds::for_work(budget, &primary.model, Work::Compress);
        let asked = q.body.as_deref();
        let (to, imp) = parse_dest(&st, format, &body, &opts, asked, &name, bounds, false)?;
        let to = to.bound()?;
        drop(body);
        let index = to.served.get();
        let take = over_model_markers(imp.take, &index.model)?;
        Ok(Json(Imported {
            body: to.name.clone(),
            frames: frame_rows(&take),
            name: take.name,
            fps: take.fps,
            labels: take.labels,
            import: imp.info,
        }))
    })
    .await
}

/// `POST /v1/compress?tolerance_mm=`: compresses the body's take with the served model, decodes
/// it, and answers both with the error measured frame by frame (RMS per marker, the quantity the
/// tolerance bounds) and the sizes. Nothing is stored.
pub async fn compress(
    State(state): State<AppState>,
    Query(q): Query<FileQuery>,
    headers: HeaderMap,
    req: axum::extract::Request,
) -> Result<Json<Compressed>, ApiError> {
    // The tolerance is checked against the largest a body's model allows before the body is
    // read, and against the answering model's once it is known.
    let model_tol = (state.bodies.all().iter())
        .map(|b| b.served.get().model.params.tolerance_mm)
        .fold(0.0, f64::max);
    let asked = q.tolerance_mm;
    let check_tolerance = move |model_tol: f64| {
        match asked {
        Some(t) if !(t.is_finite() && (MIN_TOLERANCE_MM..=model_tol).contains(&t)) => {
            Err(ApiError::unprocessable(
                "invalid_parameter",
                format!(
                    "tolerance_mm {t}: must be between {MIN_TOLERANCE_MM} mm and the model's tolerance, {model_tol} mm"
                ),
            ))
        }
        _ => Ok(()),
    }
    };
    check_tolerance(model_tol)?;
    let opts = q.import_options(&state)?;
    let (body, format) = read_motion_body(&state, q.format.as_deref(), &headers, req).await?;
    let budget = state.request_memory;
    let st = state.clone();
    heavy(&state, move || {
        let name = q.name.clone().unwrap_or_else(|| "upload".into());
        let primary = st.bodies.primary().served.get();
        let bounds = Bounds::for_work(budget, &primary.model, Work::Compress);
        let asked = q.body.as_deref();
        let (to, imp) = parse_dest(&st, format, &body, &opts, asked, &name, bounds, false)?;
        let to = to.bound()?;
        drop(body);
        let index = to.served.get();
        let model = &index.model;
        check_tolerance(model.params.tolerance_mm)?;
        let original = over_model_markers(imp.take, model)?;
        let opts = EncodeOptions {
            tolerance_mm: q.tolerance_mm,
            ..EncodeOptions::default()
        };
        // The encoder decoded its stream and measured every frame to prove the bound: that
        // decoded take and those errors are what is answered.
        let encoded = codec::encode(model, &original, &opts)?;
        let frame_error: Vec<f32> = encoded.frame_rms_mm.iter().map(|&e| e as f32).collect();
        let max_error = frame_error.iter().copied().fold(0f32, f32::max);
        let decoded = &encoded.decoded;
        let s = &encoded.stats;
        Ok(Json(Compressed {
            body: to.name.clone(),
            frames: original.frames(),
            tolerance_mm: s.tolerance_mm,
            raw_bytes: s.raw_f32_bytes,
            compressed_bytes: s.bytes.total,
            ratio: s.ratio,
            max_error_mm: max_error,
            rms_error_mm: s.rms_mm,
            frame_error_mm: frame_error.iter().map(|&e| round_01mm(e)).collect(),
            original: frame_rows(&original),
            decoded: frame_rows(decoded),
            name: original.name,
            fps: original.fps,
            labels: original.labels,
        }))
    })
    .await
}
