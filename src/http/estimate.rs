//! `POST /v1/estimate`: full poses from principal-marker frames or frames with gaps, in three
//! encodings.
//!
//! The principal function is [`estimate`]. A request's frames come as JSON ([`FramesBody`]),
//! as binary frames (little-endian `f32`, the layout below) or as a C3D file; all three become
//! the same [`FramesBody`] and go through [`take_from_frames`] (the same checks: unknown,
//! duplicate and root markers, non-finite values, fps) and the gap filler
//! ([`crate::fill::fill`], through [`super::filled::run`]: a gap with measured frames around
//! it from the marker's trajectory, the take's other markers and the model; a marker never
//! given from the model alone), so they estimate the same numbers. The answer is JSON, binary
//! poses or a C3D file, each saying how every sample was filled and the error expected of it
//! ([`super::filled::Samples`]). Given samples no body marker can have (a marker jumping
//! metres in a frame) are 422 `impossible_samples` unless `allow_jumps=true`.
//!
//! **Binary layout** (version 1, every field little-endian; `openapi.yaml` says the same):
//!
//! | offset | type | field |
//! |---|---|---|
//! | 0 | 4 bytes | magic `MCPF` |
//! | 4 | u16 | version, 1 |
//! | 6 | u16 | kind: 1 = frames (a request), 2 = estimated poses (an answer) |
//! | 8 | u32 | frames `N` |
//! | 12 | u32 | markers `L` |
//! | 16 | f64 | fps (0: 120, the JSON default) |
//! | 24 | u32 | `data_offset`: where the coordinates start, a multiple of 4 |
//! | 28 | u32 | flags: 0 in a request; in an answer bit 0 = the error block follows |
//! | 32 | | `L` labels, each a u8 byte length and that many UTF-8 bytes; zeros up to `data_offset` |
//! | `data_offset` | f32 × `N·L·3` | frame-major, per marker x, y, z (mm, world, Z up); NaN = missing |
//!
//! An answer (kind 2) names the model's markers in its order and follows the coordinates with
//! `N` i32 leaves (−1: none) and `N` u8 methods (0 measured, 1 principal_map, 2 subspace_fit,
//! 3 undecided, 4 filled). Its coordinates are not rounded (JSON's are, to 0.01 mm). With flags
//! bit 0 (every answer of this version sets it), the per-sample error block follows: zero
//! bytes up to a multiple of 4, then `N·L` f32 expected errors (mm; 0 measured, NaN unknown or
//! missing), `N·L·3` u8 shares of time, take and model (0-255; 0, 0, 0 for measured and
//! missing samples) and `N·L` u8 flags (bit 0 low confidence, bit 1 estimated: absent from the
//! request), each frame-major. A reader of the older answer (flags 0) stops after the methods.
//!
//! Bounds: a binary body's size is known from its header, so the memory budget (`Work::Estimate`
//! per frame, the body and its values, as for JSON) and `Content-Length` are checked before the
//! rest of the body is read; reading stops at the declared size.

use super::body::{
    over_budget, parse_json, read_bytes, read_json, take_from_frames, Bounds, FramesBody, Rows,
    Work, MAX_COORDINATE_MM,
};
use super::error::ApiError;
use super::export::round_01mm;
use super::filled::{self, FrameFill, Samples};
use super::AppState;
use crate::estimate::{self, Method};
use crate::fill::{Filled, GapReport};
use axum::extract::State;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

/// The binary layout's magic bytes.
pub const MAGIC: [u8; 4] = *b"MCPF";
/// The binary layout's version.
pub const VERSION: u16 = 1;
/// A binary request: frames of some markers.
pub const KIND_FRAMES: u16 = 1;
/// A binary answer: estimated poses of the model's markers.
pub const KIND_POSES: u16 = 2;
/// Bytes of the fixed part of the binary header (before the labels).
pub const FIXED_HEADER: usize = 32;
/// The media type of binary frames and poses.
pub const BINARY: &str = "application/octet-stream";
/// The media type of a C3D body (also `?format=c3d`). C3D answers go out as
/// `application/octet-stream`, as the frames export's do.
pub const C3D: &str = "application/vnd.c3d";

/// One frame of the JSON answer.
#[derive(Serialize)]
pub struct EstimatedFrame {
    pub leaf: Option<u32>,
    pub method: Method,
    /// `3·markers` values (mm, world), `null` where undecided.
    pub pose: Vec<Option<f32>>,
    /// Per marker, how its sample was filled and the error expected of it.
    #[serde(flatten)]
    pub fill: FrameFill,
}

/// The JSON answer, `{labels, frames, undecided_frames, gaps}`, serialised from the filled
/// take frame by frame (no copy of every frame's fields is made first).
pub struct EstimateResponse<'a> {
    /// The body whose model answered.
    pub body: &'a str,
    pub labels: &'a [String],
    pub filled: &'a Filled,
    pub samples: &'a Samples,
}

impl EstimateResponse<'_> {
    fn frame(&self, fr: usize) -> EstimatedFrame {
        let t = &self.filled.take;
        let m = self.labels.len();
        EstimatedFrame {
            leaf: self.filled.leaves[fr],
            method: self.filled.methods[fr],
            pose: (0..m * 3)
                .map(|i| {
                    (!t.missing[fr * m + i / 3]).then(|| round_01mm(t.positions_mm[fr * m * 3 + i]))
                })
                .collect(),
            fill: self.samples.frame(t, fr),
        }
    }
}

impl Serialize for EstimateResponse<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        struct Frames<'a>(&'a EstimateResponse<'a>);
        impl Serialize for Frames<'_> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.collect_seq((0..self.0.filled.take.frames()).map(|fr| self.0.frame(fr)))
            }
        }
        let undecided: Vec<usize> = (self.filled.methods.iter().enumerate())
            .filter(|(_, &m)| m == Method::Undecided)
            .map(|(fr, _)| fr)
            .collect();
        let mut st = s.serialize_struct("EstimateResponse", 5)?;
        st.serialize_field("body", self.body)?;
        st.serialize_field("labels", self.labels)?;
        st.serialize_field("frames", &Frames(self))?;
        st.serialize_field("undecided_frames", &undecided)?;
        st.serialize_field::<[GapReport]>("gaps", &self.filled.gaps)?;
        st.end()
    }
}

/// `POST /v1/estimate?calibration=NAME&bone_lengths=take|off&allow_jumps=&format=json|f32|c3d`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimateQuery {
    /// A stored performer calibration of the served model (`/v1/calibrations`): estimates
    /// from the principal markers are corrected by it.
    pub calibration: Option<String>,
    /// `take` (the default): estimates are held to the performer's bone lengths, the
    /// calibration's when it measured them, else each bone's median over the request's
    /// estimated frames; `off`: each frame as its leaf's map gives it.
    pub bone_lengths: Option<estimate::BoneLengths>,
    /// Fill even where a given sample jumps impossibly far (default: 422
    /// `impossible_samples`, naming the marker and frames).
    #[serde(default)]
    pub allow_jumps: bool,
    /// The body's encoding; default from the `Content-Type`.
    pub format: Option<String>,
    /// The body whose model estimates; default: the one the frames' labels name.
    pub body: Option<String>,
}

/// How the frames come in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Input {
    Json,
    Binary,
    C3d,
}

/// How the poses go out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Output {
    Json,
    Binary,
    C3d,
}

fn media_type(v: &str) -> String {
    v.split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase()
}

/// The body's encoding: `?format=` when given, else the `Content-Type` (415 otherwise).
fn input_of(format: Option<&str>, headers: &HeaderMap) -> Result<Input, ApiError> {
    if let Some(f) = format {
        return match f.to_ascii_lowercase().as_str() {
            "json" => Ok(Input::Json),
            "f32" => Ok(Input::Binary),
            "c3d" => Ok(Input::C3d),
            other => Err(ApiError::unprocessable(
                "invalid_parameter",
                format!("format {other:?}: expected json, f32 or c3d"),
            )),
        };
    }
    let ct = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .map(media_type)
        .unwrap_or_default();
    if super::body::is_json(headers) {
        Ok(Input::Json)
    } else if ct == BINARY {
        Ok(Input::Binary)
    } else if ct == C3D {
        Ok(Input::C3d)
    } else {
        Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            "send the body as JSON with `Content-Type: application/json`, as binary frames with \
             `Content-Type: application/octet-stream` (layout in openapi.yaml), or as a C3D file \
             with `?format=c3d` or `Content-Type: application/vnd.c3d`",
        ))
    }
}

/// The answer's encoding: C3D for a C3D body; else the first of JSON and binary that `Accept`
/// names, or the body's own encoding when it names neither.
fn output_of(input: Input, headers: &HeaderMap) -> Output {
    if input == Input::C3d {
        return Output::C3d;
    }
    let named = headers
        .get_all(header::ACCEPT)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .map(media_type)
        .find_map(|m| match m.as_str() {
            "application/json" => Some(Output::Json),
            BINARY => Some(Output::Binary),
            _ => None,
        });
    named.unwrap_or(match input {
        Input::Binary => Output::Binary,
        _ => Output::Json,
    })
}

/// `POST /v1/estimate`: principal-marker frames (or frames with gaps) in, full poses out.
pub async fn estimate(
    State(state): State<AppState>,
    query: Result<axum::extract::Query<EstimateQuery>, axum::extract::rejection::QueryRejection>,
    req: axum::extract::Request,
) -> Result<Response, ApiError> {
    let axum::extract::Query(query) =
        query.map_err(|e| ApiError::unprocessable("invalid_parameter", e.body_text()))?;
    let input = input_of(query.format.as_deref(), req.headers())?;
    let output = output_of(input, req.headers());
    let primary = state.bodies.primary().served.get();
    let bounds = Bounds::for_work(state.request_memory, &primary.model, Work::Estimate);
    let bodies = state.bodies.clone();
    // What the worker parses: the body as read (binary: already checked against the budget).
    enum Body {
        Json(axum::body::Bytes),
        Binary(Header, Vec<u8>),
        C3d(axum::body::Bytes),
    }
    let body = match input {
        Input::Json if query.format.is_some() => Body::Json(read_bytes(req, &state).await?),
        Input::Json => Body::Json(read_json(req, &state).await?),
        Input::Binary => {
            let (h, data) = read_binary(req, bounds).await?;
            Body::Binary(h, data)
        }
        Input::C3d => Body::C3d(read_bytes(req, &state).await?),
    };
    let opts = super::takes::upload_options(&state, None, false, None)?;
    // A calibration is read from the store: that request waits on disk, so it runs on the
    // blocking pool; the others only compute (`work::compute`), unless large: a rayon worker
    // waiting inside one request's parallel pass may take up another whole request queued on
    // the pool, so only requests of a few milliseconds' work go there (a 1,000-frame binary
    // body is 132 kB).
    let body_len = match &body {
        Body::Json(b) | Body::C3d(b) => b.len(),
        Body::Binary(_, d) => d.len(),
    };
    let reads_store = query.calibration.is_some() || body_len > COMPUTE_MAX_BODY_BYTES;
    let work =
        move || -> Result<Answer, ApiError> {
            // Parsed on the worker, under the request's memory budget.
            let frames: FramesBody = match body {
                Body::Json(bytes) => parse_json(&bytes, bounds)?,
                Body::Binary(h, data) => h.frames_body(&data),
                Body::C3d(bytes) => {
                    let imp = super::takes::parse_motion(
                        "c3d",
                        &bytes,
                        &opts,
                        &primary.model,
                        "query",
                        bounds,
                    )?;
                    drop(bytes);
                    frames_of_take(imp.take)
                }
            };
            let index = match &query.body {
                Some(name) => bodies.named(name)?.served.get(),
                None => bodies.of_frame_labels(&frames.labels).served.get(),
            };
            let model = &index.model;
            let calibration = query
                .calibration
                .map(|name| super::calibrations::usable(&index, &name))
                .transpose()?;
            let take = take_from_frames(frames, model, "query")?;
            let opts = filled::Options {
                calibration,
                bone_lengths: query.bone_lengths.unwrap_or_default(),
                allow_jumps: query.allow_jumps,
            };
            let (done, samples) = filled::run(model, take, &opts)?;
            Ok(match output {
                Output::Json => {
                    let r = EstimateResponse {
                        body: &model.profile.name,
                        labels: &model.labels,
                        filled: &done,
                        samples: &samples,
                    };
                    Answer::Json(serde_json::to_vec(&r).map_err(|e| {
                        ApiError::internal(format!("writing the answer failed: {e}"))
                    })?)
                }
                Output::Binary => Answer::Binary(binary_answer(&done, &samples)),
                Output::C3d => Answer::C3d(crate::formats::c3d::write_with_residuals(
                    &done.take,
                    &samples.residuals(),
                )),
            })
        };
    let answer = if reads_store {
        super::work::heavy(&state, work).await?
    } else {
        super::work::compute(&state, work).await?
    };
    Ok(match answer {
        Answer::Json(bytes) => {
            ([(header::CONTENT_TYPE, "application/json")], bytes).into_response()
        }
        Answer::Binary(bytes) => ([(header::CONTENT_TYPE, BINARY)], bytes).into_response(),
        Answer::C3d(bytes) => (
            [
                (header::CONTENT_TYPE, BINARY),
                (
                    header::CONTENT_DISPOSITION,
                    "attachment; filename=\"estimate.c3d\"",
                ),
            ],
            bytes,
        )
            .into_response(),
    })
}

/// Estimate bodies up to this size run as rayon jobs (`work::compute`); larger ones on the
/// blocking pool. 4 MiB: about 30,000 binary frames of the principal and root markers.
const COMPUTE_MAX_BODY_BYTES: usize = 4 << 20;

enum Answer {
    Json(Vec<u8>),
    Binary(Vec<u8>),
    C3d(Vec<u8>),
}

/// The binary answer (kind 2, flags [`filled::FLAG_ERROR_BLOCK`]): the filled take's
/// coordinates (NaN where still missing), each frame's leaf and method, then the error block.
fn binary_answer(done: &Filled, samples: &Samples) -> Vec<u8> {
    let t = &done.take;
    let (n, m) = (t.frames(), t.labels.len());
    let mut out = Header::encode(KIND_POSES, n, &t.labels, t.fps, filled::FLAG_ERROR_BLOCK);
    out.reserve_exact(n * m * (12 + filled::BLOCK_BYTES_PER_SAMPLE) + n * 5 + 3);
    // The coordinates copied whole, then NaN over the samples still missing (most answers
    // have none): a value-by-value write was 6.5% of the server's CPU on binary estimates.
    let at = out.len();
    filled::extend_f32_le(&mut out, &t.positions_mm);
    let nan = [f32::NAN.to_le_bytes(); 3];
    for (o, _) in out[at..]
        .chunks_exact_mut(12)
        .zip(&t.missing)
        .filter(|(_, &miss)| miss)
    {
        o.copy_from_slice(nan.as_flattened());
    }
    let leaves: Vec<i32> = done
        .leaves
        .iter()
        .map(|l| l.map_or(-1, |l| l as i32))
        .collect();
    filled::extend_i32_le(&mut out, &leaves);
    out.extend(done.methods.iter().map(|&m| method_code(m)));
    samples.write_block(t, &mut out);
    out
}

/// A method's code in the binary answer.
pub fn method_code(m: Method) -> u8 {
    match m {
        Method::Measured => 0,
        Method::PrincipalMap => 1,
        Method::SubspaceFit => 2,
        Method::Undecided => 3,
        Method::Filled => 4,
    }
}

/// A parsed file's points as frames of its labels (NaN where missing), for [`take_from_frames`].
fn frames_of_take(take: crate::take::Take) -> FramesBody {
    let n = take.frames();
    let mut values = take.positions_mm;
    for (xyz, &miss) in values.chunks_exact_mut(3).zip(&take.missing) {
        if miss {
            xyz.fill(f32::NAN);
        }
    }
    FramesBody {
        frames: Rows {
            width: take.labels.len() * 3,
            values,
            frames: n,
            bad_row: None,
        },
        labels: take.labels,
        fps: take.fps,
        performer: None,
    }
}

/// A binary body's header.
#[derive(Debug, Clone, PartialEq)]
pub struct Header {
    pub kind: u16,
    pub frames: usize,
    pub labels: Vec<String>,
    pub fps: f64,
    pub data_offset: usize,
}

fn invalid(msg: String) -> ApiError {
    ApiError::new(StatusCode::BAD_REQUEST, "invalid_binary", msg)
}

impl Header {
    /// The header's bytes (padded to `data_offset`) for `frames` frames of `labels`, with
    /// `flags`; a label over 255 bytes is cut at a character boundary.
    pub fn encode(kind: u16, frames: usize, labels: &[String], fps: f64, flags: u32) -> Vec<u8> {
        let labels: Vec<&str> = labels.iter().map(|l| cut(l, 255)).collect();
        let text: usize = labels.iter().map(|l| 1 + l.len()).sum();
        let data_offset = (FIXED_HEADER + text).next_multiple_of(4);
        let mut out = Vec::with_capacity(data_offset);
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&kind.to_le_bytes());
        out.extend_from_slice(&(frames as u32).to_le_bytes());
        out.extend_from_slice(&(labels.len() as u32).to_le_bytes());
        out.extend_from_slice(&fps.to_le_bytes());
        out.extend_from_slice(&(data_offset as u32).to_le_bytes());
        out.extend_from_slice(&flags.to_le_bytes());
        for l in labels {
            out.push(l.len() as u8);
            out.extend_from_slice(l.as_bytes());
        }
        out.resize(data_offset, 0);
        out
    }

    /// Reads the fixed part from `b` (at least [`FIXED_HEADER`] bytes): the header without its
    /// labels, and `data_offset`. `max_labels` is the model's marker count.
    fn parse_fixed(
        b: &[u8],
        max_labels: usize,
    ) -> Result<(u16, usize, usize, f64, usize), ApiError> {
        check_magic(b)?;
        let u16_at = |i: usize| u16::from_le_bytes([b[i], b[i + 1]]);
        let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]) as usize;
        let version = u16_at(4);
        if version != VERSION {
            return Err(invalid(format!(
                "binary layout version {version}; this service reads version {VERSION}"
            )));
        }
        let kind = u16_at(6);
        if kind != KIND_FRAMES {
            return Err(invalid(format!(
                "binary body of kind {kind}; a request carries frames, kind {KIND_FRAMES}"
            )));
        }
        let (frames, markers) = (u32_at(8), u32_at(12));
        let fps = f64::from_le_bytes(b[16..24].try_into().expect("8 bytes"));
        let (data_offset, flags) = (u32_at(24), u32_at(28));
        if flags != 0 {
            return Err(invalid(format!("header flags {flags:#x}: must be 0")));
        }
        if markers > max_labels {
            return Err(ApiError::unprocessable(
                "invalid_binary",
                format!("the header names {markers} markers, more than the model's {max_labels}"),
            ));
        }
        let most = FIXED_HEADER + markers * 256;
        if !data_offset.is_multiple_of(4)
            || data_offset < FIXED_HEADER + markers
            || data_offset > most
        {
            return Err(invalid(format!(
                "data_offset {data_offset}: must be a multiple of 4 past the {markers} labels \
                 (between {} and {most})",
                FIXED_HEADER + markers
            )));
        }
        Ok((kind, frames, markers, fps, data_offset))
    }

    /// Reads the labels of a header whose fixed part said `markers` and `data_offset`, from
    /// `b` (at least `data_offset` bytes).
    fn parse_labels(b: &[u8], markers: usize, data_offset: usize) -> Result<Vec<String>, ApiError> {
        let mut at = FIXED_HEADER;
        let mut labels = Vec::with_capacity(markers);
        for k in 0..markers {
            let len = usize::from(b[at]);
            let end = at + 1 + len;
            if end > data_offset {
                return Err(invalid(format!(
                    "label {k} runs past data_offset {data_offset}"
                )));
            }
            let l = std::str::from_utf8(&b[at + 1..end])
                .map_err(|_| invalid(format!("label {k} is not UTF-8")))?;
            labels.push(l.to_string());
            at = end;
        }
        Ok(labels)
    }

    /// Bytes of the whole body this header declares.
    fn body_bytes(&self) -> usize {
        self.frames
            .saturating_mul(self.labels.len())
            .saturating_mul(12)
            .saturating_add(self.data_offset)
    }

    /// The coordinates after the header as rows (values beyond ±1e7 mm or infinite become
    /// infinity, refused by marker later; NaN stays: missing), as JSON's are stored.
    fn frames_body(self, body: &[u8]) -> FramesBody {
        let values = body[self.data_offset..]
            .chunks_exact(4)
            .map(|b| {
                let v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                if v.is_nan() || f64::from(v.abs()) <= MAX_COORDINATE_MM {
                    v
                } else {
                    f32::INFINITY
                }
            })
            .collect();
        let fps = if self.fps == 0.0 { 120.0 } else { self.fps };
        FramesBody {
            frames: Rows {
                width: self.labels.len() * 3,
                values,
                frames: self.frames,
                bad_row: None,
            },
            labels: self.labels,
            fps,
            performer: None,
        }
    }
}

/// Refuses a body whose first bytes (as many as there are, up to 4) are not the magic, with a
/// hint when it looks like C3D or JSON.
fn check_magic(b: &[u8]) -> Result<(), ApiError> {
    let n = b.len().min(4);
    if b[..n] == MAGIC[..n] {
        return Ok(());
    }
    let hint = if b.len() > 1 && b[1] == 0x50 {
        "; this looks like a C3D file: send it with ?format=c3d"
    } else if b.trim_ascii_start().starts_with(b"{") {
        "; this looks like JSON: send it with Content-Type: application/json"
    } else {
        ""
    };
    Err(invalid(format!(
        "binary frames start with the magic bytes \"MCPF\" (layout in openapi.yaml){hint}"
    )))
}

/// `s` cut to at most `max` bytes at a character boundary.
fn cut(s: &str, max: usize) -> &str {
    let mut end = s.len().min(max);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

/// Reads a binary body: its header first, then, once the size it declares is checked against
/// `Content-Length` and the request's memory budget (`bounds`: the body, its values as `f32`
/// rows and the estimate's work per frame), the rest, stopping at the declared size. The body
/// limit (`server.body_limit_bytes`) applies as to every body (413 `body_too_large`).
async fn read_binary(
    req: axum::extract::Request,
    bounds: Bounds,
) -> Result<(Header, Vec<u8>), ApiError> {
    use axum::RequestExt;
    use http_body_util::BodyExt;
    let content_length = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<usize>().ok());
    let mut body = req.into_limited_body();
    let mut buf: Vec<u8> = Vec::with_capacity(4096);
    let mut header: Option<Header> = None;
    let mut fixed: Option<(usize, usize, f64, usize)> = None;
    loop {
        let chunk = match body.frame().await {
            None => break,
            Some(Err(e)) => return Err(body_error(e)),
            Some(Ok(frame)) => match frame.into_data() {
                Ok(data) => data,
                Err(_) => continue,
            },
        };
        if let Some(h) = &header {
            if buf.len() + chunk.len() > h.body_bytes() {
                return Err(invalid(format!(
                    "the body is longer than the {} bytes its header declares ({} frames of {} \
                     markers after a {}-byte header)",
                    h.body_bytes(),
                    h.frames,
                    h.labels.len(),
                    h.data_offset
                )));
            }
        }
        buf.extend_from_slice(&chunk);
        if fixed.is_none() {
            check_magic(&buf)?;
        }
        if fixed.is_none() && buf.len() >= FIXED_HEADER {
            let (_, frames, markers, fps, data_offset) =
                Header::parse_fixed(&buf, bounds.max_labels)?;
            fixed = Some((frames, markers, fps, data_offset));
        }
        if let (None, Some((frames, markers, fps, data_offset))) = (&header, fixed) {
            if buf.len() >= data_offset {
                let h = Header {
                    kind: KIND_FRAMES,
                    frames,
                    labels: Header::parse_labels(&buf, markers, data_offset)?,
                    fps,
                    data_offset,
                };
                admit(&h, content_length, bounds)?;
                // The body limit, before the rest is read: what the limited body may still
                // carry (a chunked body's hint is the limit's remainder).
                let room = axum::body::HttpBody::size_hint(&body).upper();
                if room.is_some_and(|r| buf.len() as u64 + r < h.body_bytes() as u64) {
                    return Err(ApiError::new(
                        StatusCode::PAYLOAD_TOO_LARGE,
                        "body_too_large",
                        format!(
                            "the header declares a body of {} bytes, over the service's body \
                             limit (server.body_limit_bytes)",
                            h.body_bytes()
                        ),
                    ));
                }
                if buf.len() > h.body_bytes() {
                    return Err(invalid(format!(
                        "the body is longer than the {} bytes its header declares",
                        h.body_bytes()
                    )));
                }
                buf.reserve_exact(h.body_bytes() - buf.len());
                header = Some(h);
            }
        }
    }
    let Some(h) = header else {
        return Err(invalid(format!(
            "the body ends after {} bytes, inside the binary header",
            buf.len()
        )));
    };
    if buf.len() < h.body_bytes() {
        let width = h.labels.len() * 12;
        let whole = (buf.len() - h.data_offset).checked_div(width).unwrap_or(0);
        let what = if (buf.len() - h.data_offset).is_multiple_of(width.max(1)) {
            "truncated"
        } else {
            "truncated and misaligned"
        };
        return Err(invalid(format!(
            "the body is {what}: {} bytes hold {whole} whole frames of the {} the header declares \
             ({} markers, {width} bytes a frame, after a {}-byte header)",
            buf.len(),
            h.frames,
            h.labels.len(),
            h.data_offset
        )));
    }
    Ok((h, buf))
}

/// Refuses a declared body that `Content-Length` contradicts (400) or whose estimate would
/// exceed the memory budget (413 `over_memory_budget`), before it is read.
fn admit(h: &Header, content_length: Option<usize>, bounds: Bounds) -> Result<(), ApiError> {
    let total = h.body_bytes();
    if let Some(cl) = content_length.filter(|&cl| cl != total) {
        return Err(invalid(format!(
            "Content-Length is {cl} bytes, but the header declares {} frames of {} markers: {total} \
             bytes ({}-byte header, {} bytes a frame)",
            h.frames,
            h.labels.len(),
            h.data_offset,
            h.labels.len() * 12
        )));
    }
    // The body is held while its values are stored as rows (as many bytes again: 24 bytes a
    // point), then the estimate's work per frame, and the filler's fixed work.
    let per_frame = bounds
        .frame_cost
        .saturating_add(bounds.max_labels.saturating_mul(13))
        .saturating_add(h.labels.len() * 24);
    let held = h.data_offset.saturating_add(bounds.fixed);
    let need = h.frames.saturating_mul(per_frame).saturating_add(held);
    if need <= bounds.budget {
        return Ok(());
    }
    Err(over_budget(
        &bounds,
        format!(
            "the header declares {} frames, which would need about {} MiB to estimate",
            h.frames,
            need >> 20
        ),
        bounds.budget.saturating_sub(held) / per_frame.max(1),
    ))
}

/// A body read error: 413 `body_too_large` over `server.body_limit_bytes`, else 400.
fn body_error(e: axum::Error) -> ApiError {
    let mut source: Option<&(dyn std::error::Error + 'static)> = Some(&e);
    while let Some(s) = source {
        if s.is::<http_body_util::LengthLimitError>() {
            return ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                "body_too_large",
                "the body is over the service's body limit (server.body_limit_bytes)",
            );
        }
        source = s.source();
    }
    ApiError::bad_request(format!("reading the body failed: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(l: &[&str]) -> Vec<String> {
        l.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn a_header_reads_back_as_written() {
        let l = labels(&["LFWT", "RFWT", "Ünï"]);
        let b = Header::encode(KIND_FRAMES, 7, &l, 60.0, 0);
        assert_eq!(b.len() % 4, 0);
        let (kind, frames, markers, fps, off) = Header::parse_fixed(&b, 41).unwrap();
        assert_eq!((kind, frames, markers, fps, off), (1, 7, 3, 60.0, b.len()));
        assert_eq!(Header::parse_labels(&b, markers, off).unwrap(), l);
    }

    #[test]
    fn bad_headers_are_refused_naming_the_field() {
        let good = Header::encode(KIND_FRAMES, 1, &labels(&["A"]), 0.0, 0);
        let with = |at: usize, bytes: &[u8]| {
            let mut b = good.clone();
            b[at..at + bytes.len()].copy_from_slice(bytes);
            Header::parse_fixed(&b, 41).unwrap_err().message
        };
        assert!(with(0, b"XXXX").contains("MCPF"));
        assert!(with(0, &[2, 0x50]).contains("C3D"));
        assert!(with(4, &2u16.to_le_bytes()).contains("version 2"));
        assert!(with(6, &2u16.to_le_bytes()).contains("kind 2"));
        assert!(with(28, &1u32.to_le_bytes()).contains("flags"));
        assert!(with(24, &33u32.to_le_bytes()).contains("data_offset 33"));
        let e = Header::parse_fixed(&good, 0).unwrap_err();
        assert_eq!(e.status.as_u16(), 422);
    }

    #[test]
    fn accept_picks_the_answer_and_c3d_answers_c3d() {
        let h = |accept: &str| {
            let mut m = HeaderMap::new();
            m.insert(header::ACCEPT, accept.parse().unwrap());
            m
        };
        let none = HeaderMap::new();
        assert_eq!(output_of(Input::Json, &none), Output::Json);
        assert_eq!(output_of(Input::Binary, &none), Output::Binary);
        assert_eq!(output_of(Input::Binary, &h("*/*")), Output::Binary);
        assert_eq!(
            output_of(Input::Binary, &h("application/json")),
            Output::Json
        );
        assert_eq!(
            output_of(Input::Json, &h("application/octet-stream;q=1, */*")),
            Output::Binary
        );
        assert_eq!(output_of(Input::C3d, &h("application/json")), Output::C3d);
    }
}
