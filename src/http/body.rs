//! Request bodies under a memory budget (`server.max_request_memory_bytes`).
//!
//! The principal types are [`Bounds`], what one request may make the service hold, and
//! [`FramesBody`], JSON frames parsed into compact storage (`f32`, `NaN` for `null`) that count
//! against the budget *as they are read*: a body whose frames would need more than the budget
//! for the work that follows (normalising, classifying, compressing, answering) is refused with
//! 413 `over_memory_budget` before that memory is allocated. The budget covers the body's bytes,
//! the parsed values, and per frame what the request's kind of work costs ([`Work`], measured:
//! BENCHMARKS.md, "Memory per request").
//!
//! Use: read the bytes with [`read_json`] on the async side (content type, body limit), then on
//! a blocking worker (the `heavy` pool) [`parse_json`] with the request's [`Bounds`]. Any type
//! holding a [`FramesBody`] (or [`Rows`]) is bounded that way; other fields cost at most a small
//! multiple of their bytes. Do not put a [`FramesBody`] under `#[serde(flatten)]`: serde buffers
//! flattened fields in its own untyped form before they reach the bounded visitor.

use super::error::ApiError;
use axum::http::{header, HeaderMap, StatusCode};
use serde::de::{self, Deserializer, SeqAccess, Visitor};
use serde::Deserialize;
use std::cell::RefCell;
use std::fmt;

/// What one request may make the service hold, and what each frame it parses will cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    /// Bytes one request may make the service hold (`server.max_request_memory_bytes`).
    pub budget: usize,
    /// Bytes each parsed frame costs the work after parsing.
    pub frame_cost: usize,
    /// Most labels a frames body may name (the model's marker count: a label the model lacks
    /// is refused anyway).
    pub max_labels: usize,
    /// Bytes the work holds whatever the frames ([`Work::fixed_bytes`]), charged before the
    /// first frame.
    pub fixed: usize,
}

/// Bytes per point-frame (one marker of one frame of the model's markers) of the gap filler's
/// work ([`crate::fill::fill`]), from its layout: the take selected to the model's markers
/// (13: f32 x, y, z and a missing flag), each sample's fill record (20), the per-frame
/// estimate's completed take (13), the take normalised against the model (13) and the model's
/// estimate from its principal markers (12 a point), while the per-frame estimate briefly
/// holds its own normalised copy and estimates (25), rounded up: 96. What `POST /v1/estimate`
/// and `GET /v1/takes/{id}/frames?fill=true` charge for the fill itself, beside the take
/// they fill and their answer.
pub const FILL_BYTES_PER_POINT_FRAME: usize = 96;

// The estimate's charge holds the request's take beside the filler's work, and the filled take
// and its records (33) beside the largest answer (55 a point, twice while it grows).
const _: () = assert!(Work::Estimate.bytes_per_point_frame() >= 13 + FILL_BYTES_PER_POINT_FRAME);
const _: () = assert!(Work::Estimate.bytes_per_point_frame() >= 33 + 2 * 55);

/// Bytes the gap filler holds for a take of `markers` markers whatever its frames: the take's
/// covariance of every coordinate with every other (`(3·markers)²` f64).
pub const fn fill_fixed_bytes(markers: usize) -> usize {
    markers.saturating_mul(markers).saturating_mul(9 * 8)
}

/// The kinds of work a body of frames goes to; each has a measured cost per point-frame (one
/// marker of one frame of the model's marker set), peak resident bytes over the whole request,
/// parsed take, pipeline and response included (BENCHMARKS.md, "Memory per request").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Work {
    /// `POST /v1/takes`: normalise, classify, sign, compress (and decode to check), store.
    Ingest,
    /// `POST /v1/estimate`: fill every gap, complete every frame and answer every pose with
    /// how each sample was filled.
    Estimate,
    /// `POST /v1/import`, `POST /v1/compress`: the take back as JSON (compress: twice, plus
    /// the codec's work).
    Compress,
    /// `POST /v1/search` with frames: normalise and classify the query, sign it.
    Search,
}

impl Work {
    /// Peak bytes per point-frame of the model's markers (measured, with headroom).
    ///
    /// `Estimate`: the request's take (13) and the filler's work
    /// ([`FILL_BYTES_PER_POINT_FRAME`], 96) while it fills, then the filled take and its
    /// sample records (33) under the answer: JSON text of a pose, its expected errors, source
    /// mixes and low-confidence markers (at most about 55 bytes a point, up to twice that
    /// while the buffer grows); the binary answer holds 20 bytes a point, C3D 16. At most
    /// about 145; 160 with headroom (120 before the filler, measured at 39-80).
    pub const fn bytes_per_point_frame(self) -> usize {
        match self {
            Work::Ingest => 160,
            Work::Estimate => 160,
            Work::Compress => 200,
            Work::Search => 100,
        }
    }

    /// Bytes the work holds whatever the frames, for a model of `markers` markers: the gap
    /// filler's covariance for `Estimate` ([`fill_fixed_bytes`]), nothing for the others.
    pub const fn fixed_bytes(self, markers: usize) -> usize {
        match self {
            Work::Estimate => fill_fixed_bytes(markers),
            Work::Ingest | Work::Compress | Work::Search => 0,
        }
    }
}

impl Bounds {
    /// The bounds of `work` on `model`'s takes under `budget` bytes per request.
    pub fn for_work(budget: usize, model: &crate::model::Model, work: Work) -> Bounds {
        let markers = model.labels.len().max(1);
        Bounds {
            budget,
            frame_cost: markers.saturating_mul(work.bytes_per_point_frame()),
            max_labels: markers,
            fixed: work.fixed_bytes(markers),
        }
    }

    /// No limit (tests, trusted callers).
    pub const fn unlimited() -> Bounds {
        Bounds {
            budget: usize::MAX,
            frame_cost: 0,
            max_labels: usize::MAX,
            fixed: 0,
        }
    }

    /// The most frames a request holding `fixed` bytes otherwise (besides the work's own
    /// [`Bounds::fixed`]) can carry.
    pub fn max_frames(&self, fixed: usize) -> usize {
        self.budget.saturating_sub(fixed.saturating_add(self.fixed)) / self.frame_cost.max(1)
    }

    /// Refuses (413) a parsed take of `frames` frames of `points` points (13 bytes each: f32
    /// x, y, z and a missing flag) from a body of `body_bytes`, before the work on it starts.
    pub fn check_take(
        &self,
        body_bytes: usize,
        frames: usize,
        points: usize,
    ) -> Result<(), ApiError> {
        let per_frame = self.frame_cost.saturating_add(points.saturating_mul(13));
        let held = body_bytes.saturating_add(self.fixed);
        let need = frames.saturating_mul(per_frame).saturating_add(held);
        if need <= self.budget {
            return Ok(());
        }
        Err(over_budget(
            self,
            format!(
                "the take's {frames} frames of {points} points would need about {} MiB to \
                 process",
                need >> 20
            ),
            self.budget
                .saturating_sub(held)
                .checked_div(per_frame.max(1))
                .unwrap_or(0),
        ))
    }
}

/// 413 `over_memory_budget`, saying what the request would have needed, the limit, and the
/// frames it could carry.
pub fn over_budget(b: &Bounds, what: String, max_frames: usize) -> ApiError {
    ApiError::new(
        StatusCode::PAYLOAD_TOO_LARGE,
        "over_memory_budget",
        format!(
            "{what}, over the memory budget of a request, {} MiB (server.max_request_memory_bytes \
             = {}): about {max_frames} frames of this model's markers fit. Send the take in parts",
            b.budget >> 20,
            b.budget
        ),
    )
}

/// The budget of the body being parsed on this thread (set by [`parse_json`]).
struct Meter {
    bounds: Bounds,
    used: usize,
    frames: usize,
    /// Set when the budget ran out (the parse then fails with a serde error).
    exceeded: Option<String>,
}

thread_local! {
    static METER: RefCell<Option<Meter>> = const { RefCell::new(None) };
}

/// Charges `bytes` (and `frames` frames) to this thread's meter; the error message when the
/// budget is exceeded. Without a meter (a plain `serde_json::from_slice`) nothing is counted.
fn charge(bytes: usize, frames: usize, what: &str) -> Result<(), String> {
    METER.with(|m| {
        let mut m = m.borrow_mut();
        let Some(m) = m.as_mut() else {
            return Ok(());
        };
        m.frames += frames;
        m.used = m
            .used
            .saturating_add(bytes)
            .saturating_add(frames.saturating_mul(m.bounds.frame_cost));
        if m.used <= m.bounds.budget {
            return Ok(());
        }
        let msg = format!(
            "over the request memory budget at {what} (frame {}): {} MiB needed so far",
            m.frames,
            m.used >> 20
        );
        m.exceeded = Some(msg.clone());
        Err(msg)
    })
}

/// Bounds for frames parsed outside [`parse_json`] (an axum `Json` extractor): set by the
/// router from the served model and budget, as for [`Work::Search`]. The body's bytes are not
/// counted then (the body limit bounds them), only what the frames make.
static DEFAULT_BOUNDS: std::sync::Mutex<Option<Bounds>> = std::sync::Mutex::new(None);

/// Sets the bounds of frames parsed without [`parse_json`] (see `DEFAULT_BOUNDS`).
pub fn set_default_bounds(b: Bounds) {
    *DEFAULT_BOUNDS.lock().unwrap_or_else(|p| p.into_inner()) = Some(b);
}

/// While alive, a meter from `DEFAULT_BOUNDS` on a thread that had none.
struct DefaultMeter(bool);

impl DefaultMeter {
    fn enter() -> DefaultMeter {
        let active = METER.with(|m| m.borrow().is_some());
        if active {
            return DefaultMeter(false);
        }
        let Some(bounds) = *DEFAULT_BOUNDS.lock().unwrap_or_else(|p| p.into_inner()) else {
            return DefaultMeter(false);
        };
        METER.with(|m| {
            *m.borrow_mut() = Some(Meter {
                bounds,
                used: 0,
                frames: 0,
                exceeded: None,
            })
        });
        DefaultMeter(true)
    }
}

impl Drop for DefaultMeter {
    fn drop(&mut self) {
        if self.0 {
            METER.with(|m| m.borrow_mut().take());
        }
    }
}

fn max_labels() -> usize {
    METER.with(|m| {
        m.borrow()
            .as_ref()
            .map_or(usize::MAX, |m| m.bounds.max_labels)
    })
}

/// Parses `bytes` as JSON into `T` under `bounds` (blocking work: call it on a worker thread).
/// The body's bytes count against the budget from the start. Errors: 413
/// `over_memory_budget` once the budget runs out, 400 `invalid_json` for a syntax error, 422
/// `invalid_json` for well-formed JSON of the wrong shape.
pub fn parse_json<T: serde::de::DeserializeOwned>(
    bytes: &[u8],
    bounds: Bounds,
) -> Result<T, ApiError> {
    struct Reset;
    impl Drop for Reset {
        fn drop(&mut self) {
            METER.with(|m| m.borrow_mut().take());
        }
    }
    if bytes.len() > bounds.budget {
        return Err(over_budget(
            &bounds,
            format!("the body alone is {} MiB", bytes.len() >> 20),
            0,
        ));
    }
    METER.with(|m| {
        *m.borrow_mut() = Some(Meter {
            bounds,
            used: bytes.len().saturating_add(bounds.fixed),
            frames: 0,
            exceeded: None,
        })
    });
    let _reset = Reset;
    let parsed = serde_json::from_slice::<T>(bytes);
    let exceeded = METER.with(|m| m.borrow_mut().as_mut().and_then(|m| m.exceeded.take()));
    match parsed {
        Ok(v) => Ok(v),
        Err(_) if exceeded.is_some() => {
            let fixed = bytes.len();
            Err(over_budget(
                &bounds,
                exceeded.unwrap_or_default(),
                bounds.max_frames(fixed),
            ))
        }
        Err(e) => {
            let status = match e.classify() {
                serde_json::error::Category::Data => StatusCode::UNPROCESSABLE_ENTITY,
                _ => StatusCode::BAD_REQUEST,
            };
            Err(ApiError::new(
                status,
                "invalid_json",
                format!("invalid JSON body: {e}"),
            ))
        }
    }
}

/// Whether a `Content-Type` value is JSON (`application/json`, `application/<x>+json`).
pub fn is_json(headers: &HeaderMap) -> bool {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .map(|m| m.trim().to_ascii_lowercase())
        .is_some_and(|m| {
            m == "application/json" || (m.starts_with("application/") && m.ends_with("+json"))
        })
}

/// Reads a JSON request's body (async side): 415 `unsupported_media_type` unless the content
/// type is JSON, 413 `body_too_large` over `server.body_limit_bytes`. Parse it with
/// [`parse_json`] on a worker.
pub async fn read_json<S: Send + Sync>(
    req: axum::extract::Request,
    state: &S,
) -> Result<axum::body::Bytes, ApiError> {
    if !is_json(req.headers()) {
        return Err(super::error::not_json());
    }
    read_bytes(req, state).await
}

/// Reads a request's body under the body limit (413 `body_too_large`).
pub async fn read_bytes<S: Send + Sync>(
    req: axum::extract::Request,
    state: &S,
) -> Result<axum::body::Bytes, ApiError> {
    use axum::extract::FromRequest;
    axum::body::Bytes::from_request(req, state)
        .await
        .map_err(|e| {
            let status = e.status();
            if status == StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::new(status, "body_too_large", e.body_text())
            } else {
                ApiError::bad_request(e.body_text())
            }
        })
}

/// Middleware: a request body with a `Content-Encoding` other than `identity` is refused with
/// 415 `unsupported_encoding` (bodies are read as they come; a compressed one would be taken
/// for raw bytes, and decompressing it would escape the body limit).
pub async fn refuse_encoded(
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> axum::response::Response {
    use axum::response::IntoResponse;
    let encodings: Vec<String> = req
        .headers()
        .get_all(header::CONTENT_ENCODING)
        .iter()
        .flat_map(|v| {
            v.to_str()
                .unwrap_or("?")
                .split(',')
                .map(|e| e.trim().to_ascii_lowercase())
                .collect::<Vec<_>>()
        })
        .filter(|e| !e.is_empty() && e != "identity")
        .collect();
    if !encodings.is_empty() {
        return ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_encoding",
            format!(
                "request bodies are read uncompressed; Content-Encoding {} is not accepted \
                 (send the body without it)",
                encodings.join(", ")
            ),
        )
        .into_response();
    }
    next.run(req).await
}

/// Frames as JSON: `labels` names the points of each frame, `frames[i]` holds `3·labels`
/// coordinates in mm (world, Z up); `null` marks a missing coordinate (its marker is missing).
/// `fps` must be within [`crate::take::FPS_RANGE`]; `performer` (at most
/// [`MAX_PERFORMER_CHARS`]) names who was captured, kept with an uploaded take.
#[derive(Debug, Deserialize)]
pub struct FramesBody {
    /// The points' labels, one per point.
    #[serde(deserialize_with = "bounded_labels")]
    pub labels: Vec<String>,
    /// Frames per second; default 120.
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// Per frame, `3·labels` coordinates, mm.
    pub frames: Rows,
    /// Who was captured.
    #[serde(default, deserialize_with = "bounded_performer")]
    pub performer: Option<String>,
}

/// Longest performer name a JSON body may give, in characters.
pub const MAX_PERFORMER_CHARS: usize = 256;

fn bounded_performer<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
    let p: Option<String> = Option::deserialize(d)?;
    match p {
        Some(p) if p.chars().count() > MAX_PERFORMER_CHARS => Err(serde::de::Error::custom(
            format!("performer is over {MAX_PERFORMER_CHARS} characters"),
        )),
        Some(p) if p.trim().is_empty() || p.chars().any(char::is_control) => Err(
            serde::de::Error::custom("performer must be a name: not blank, no control characters"),
        ),
        p => Ok(p.map(|p| p.trim().to_string())),
    }
}

fn default_fps() -> f64 {
    120.0
}

/// Rows of coordinates, stored compactly: one `f32` per value, `NaN` for `null` (JSON has no
/// NaN), values beyond ±1e7 (or f32) as infinity (refused later, by marker). Every row is as
/// long as the first; the first row that is not is remembered (and nothing after it stored).
#[derive(Debug, Default)]
pub struct Rows {
    /// Values per row (the first row's length).
    pub width: usize,
    /// `frames × width` values.
    pub values: Vec<f32>,
    /// Rows read (also those after a row of another width).
    pub frames: usize,
    /// The first row whose length is not `width`: (row, its length).
    pub bad_row: Option<(usize, usize)>,
}

impl Rows {
    /// Row `i` (of the rows before any [`Rows::bad_row`]).
    pub fn row(&self, i: usize) -> &[f32] {
        &self.values[i * self.width..(i + 1) * self.width]
    }

    /// Rows stored (all of them unless a row had another width).
    pub fn stored(&self) -> usize {
        self.values.len().checked_div(self.width).unwrap_or(0)
    }
}

/// Largest coordinate magnitude accepted (mm): 10 km.
pub const MAX_COORDINATE_MM: f64 = 1e7;

impl<'de> Deserialize<'de> for Rows {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Rows, D::Error> {
        struct RowsVisitor;
        impl<'de> Visitor<'de> for RowsVisitor {
            type Value = Rows;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an array of frames, each an array of numbers or nulls")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Rows, A::Error> {
                let _default = DefaultMeter::enter();
                let mut rows = Rows::default();
                loop {
                    let store = rows.bad_row.is_none();
                    let start = rows.values.len();
                    let seed = RowSeed {
                        rows: &mut rows,
                        store,
                    };
                    let Some(n) = seq.next_element_seed(seed)? else {
                        return Ok(rows);
                    };
                    // What the work after parsing will need for this frame, before the next.
                    charge(0, 1, "frames").map_err(de::Error::custom)?;
                    if rows.frames == 0 {
                        rows.width = n;
                    } else if store && n != rows.width {
                        rows.values.truncate(start);
                        rows.bad_row = Some((rows.frames, n));
                    }
                    rows.frames += 1;
                }
            }
        }
        d.deserialize_seq(RowsVisitor)
    }
}

/// One row: appends its values to `rows.values` (when `store`) and answers its length.
struct RowSeed<'a> {
    rows: &'a mut Rows,
    store: bool,
}

impl<'de> de::DeserializeSeed<'de> for RowSeed<'_> {
    type Value = usize;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<usize, D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for RowSeed<'_> {
    type Value = usize;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a frame: an array of numbers or nulls")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<usize, A::Error> {
        let first = self.rows.frames == 0;
        let width = self.rows.width;
        let values = &mut self.rows.values;
        let mut n = 0usize;
        let mut store = self.store;
        while let Some(v) = seq.next_element::<Option<f64>>()? {
            n += 1;
            if !store {
                continue;
            }
            if !first && n > width {
                store = false;
                continue;
            }
            if values.len() == values.capacity() {
                // Grow by doubling, charged before the allocation.
                let add = values.capacity().max(1024);
                charge(add.saturating_mul(4), 0, "frames").map_err(de::Error::custom)?;
                values.reserve_exact(add);
            }
            values.push(match v {
                None => f32::NAN,
                Some(x) if x.is_finite() && x.abs() <= MAX_COORDINATE_MM => x as f32,
                Some(_) => f32::INFINITY,
            });
        }
        Ok(n)
    }
}

/// `labels`: strings, at most the meter's `max_labels`, each charged.
fn bounded_labels<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<String>, D::Error> {
    struct LabelsVisitor;
    impl<'de> Visitor<'de> for LabelsVisitor {
        type Value = Vec<String>;
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("an array of marker labels")
        }
        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<String>, A::Error> {
            let _default = DefaultMeter::enter();
            let max = max_labels();
            let mut out = Vec::new();
            while let Some(l) = seq.next_element::<String>()? {
                if out.len() == max {
                    return Err(de::Error::custom(format!(
                        "more labels than the model's {max} markers"
                    )));
                }
                charge(l.len() + std::mem::size_of::<String>(), 0, "labels")
                    .map_err(de::Error::custom)?;
                out.push(l);
            }
            Ok(out)
        }
    }
    d.deserialize_seq(LabelsVisitor)
}

/// Reads a stored JSON-frames original (a [`crate::retrain::JsonReader`]): the body as it was
/// uploaded, parsed again into `model`'s labels. Reading is bounded by the body itself (it was
/// admitted once, under the request budget): the parsed values (f32, each at least two bytes
/// of text) and the take (13 bytes per point-frame of the model, a frame at least two bytes)
/// are charged, not the ingest work an upload is (which would refuse a body naming few of the
/// model's markers at any fixed multiple of its size).
pub fn read_json_original(
    bytes: &[u8],
    model: &crate::model::Model,
    name: &str,
) -> Result<crate::take::Take, String> {
    let markers = model.labels.len().max(1);
    let bounds = Bounds {
        budget: bytes
            .len()
            .saturating_mul(8 + 13 * markers)
            .saturating_add(1 << 20),
        frame_cost: 13 * markers,
        max_labels: markers,
        fixed: 0,
    };
    let fb: FramesBody = parse_json(bytes, bounds).map_err(|e| e.message)?;
    take_from_frames(fb, model, name).map_err(|e| e.message)
}

/// Turns a JSON body into a take over the model's full marker set: markers the body does not
/// name are missing. Rejects unknown labels, wrong frame widths, non-finite or out-of-range
/// values, an fps outside [`crate::take::FPS_RANGE`], no frames.
pub fn take_from_frames(
    body: FramesBody,
    model: &crate::model::Model,
    name: &str,
) -> Result<crate::take::Take, ApiError> {
    if body.frames.frames == 0 {
        return Err(ApiError::unprocessable(
            "empty_take",
            "the take has no frames",
        ));
    }
    crate::take::check_fps(body.fps).map_err(|e| ApiError::unprocessable("invalid_fps", e))?;
    let unknown: Vec<&str> = body
        .labels
        .iter()
        .filter(|l| !model.labels.contains(l))
        .map(String::as_str)
        .collect();
    if !unknown.is_empty() {
        return Err(ApiError::unprocessable(
            "unknown_markers",
            format!(
                "labels not in the model's marker set: {} (the model has: {})",
                unknown.join(" "),
                model.labels.join(" ")
            ),
        ));
    }
    let mut seen = std::collections::HashSet::new();
    if let Some(dup) = body.labels.iter().find(|l| !seen.insert(l.as_str())) {
        return Err(ApiError::unprocessable(
            "duplicate_marker",
            format!("label {dup} appears twice"),
        ));
    }
    let roots: Vec<&str> = model
        .root
        .points()
        .iter()
        .map(|&i| model.labels[i].as_str())
        .filter(|l| !body.labels.iter().any(|b| b == l))
        .collect();
    if !roots.is_empty() {
        return Err(ApiError::unprocessable(
            "missing_markers",
            format!(
                "the frames lack the root markers {}, needed to place each pose in the world",
                roots.join(" ")
            ),
        ));
    }
    let width = body.labels.len() * 3;
    let rows = &body.frames;
    let bad = if rows.width != width {
        Some((0, rows.width))
    } else {
        rows.bad_row
    };
    if let Some((fr, n)) = bad {
        return Err(ApiError::bad_request(format!(
            "frame {fr} has {n} values; {} labels need {width}",
            body.labels.len()
        )));
    }
    let m = model.labels.len();
    let slot: Vec<usize> = body
        .labels
        .iter()
        .map(|l| {
            model
                .labels
                .iter()
                .position(|x| x == l)
                .expect("checked above")
        })
        .collect();
    let n = rows.frames;
    let mut positions_mm = vec![0f32; n * m * 3];
    let mut missing = vec![true; n * m];
    for fr in 0..n {
        let values = rows.row(fr);
        for (k, &p) in slot.iter().enumerate() {
            let xyz = &values[3 * k..3 * k + 3];
            if xyz.iter().any(|v| v.is_nan()) {
                continue;
            }
            if xyz.iter().any(|v| v.is_infinite()) {
                return Err(ApiError::unprocessable(
                    "invalid_value",
                    format!(
                        "frame {fr}, marker {}: a coordinate is not a finite position in mm \
                         (at most {MAX_COORDINATE_MM:e} in magnitude)",
                        body.labels[k]
                    ),
                ));
            }
            positions_mm[(fr * m + p) * 3..(fr * m + p) * 3 + 3].copy_from_slice(xyz);
            missing[fr * m + p] = false;
        }
    }
    Ok(crate::take::Take {
        name: name.to_string(),
        fps: body.fps,
        labels: model.labels.clone(),
        positions_mm,
        missing,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bounds(budget: usize, frame_cost: usize) -> Bounds {
        Bounds {
            budget,
            frame_cost,
            max_labels: 4,
            fixed: 0,
        }
    }

    fn unbounded(body: &[u8]) -> FramesBody {
        parse_json(body, Bounds::unlimited()).unwrap()
    }

    #[test]
    fn rows_are_stored_compactly_with_nulls_as_nan() {
        let b = unbounded(br#"{"labels": ["A"], "frames": [[1, null, 3], [4, 5.5, 1e300]]}"#);
        assert_eq!((b.frames.width, b.frames.frames), (3, 2));
        let v = &b.frames.values;
        assert_eq!((v[0], v[2], v[3], v[4]), (1.0, 3.0, 4.0, 5.5));
        assert!(v[1].is_nan() && v[5].is_infinite());
        assert_eq!(b.fps, 120.0);
    }

    #[test]
    fn a_row_of_another_width_is_remembered_and_not_stored() {
        let b = unbounded(br#"{"labels": ["A"], "frames": [[1, 2, 3], [4, 5], [6, 7, 8]]}"#);
        assert_eq!(b.frames.bad_row, Some((1, 2)));
        assert_eq!((b.frames.frames, b.frames.stored()), (3, 1));
    }

    #[test]
    fn the_budget_stops_the_parse_at_the_frame_that_exceeds_it() {
        let body = format!(
            r#"{{"labels": ["A"], "frames": [{}]}}"#,
            vec!["[0,0,0]"; 1000].join(",")
        );
        // 1000 frames at 100 bytes each do not fit 50 kB beside the body.
        let e = parse_json::<FramesBody>(body.as_bytes(), bounds(50_000, 100)).unwrap_err();
        assert_eq!((e.status.as_u16(), e.code), (413, "over_memory_budget"));
        assert!(
            e.message.contains("server.max_request_memory_bytes"),
            "{}",
            e.message
        );
        // Under a budget that holds them, the same body parses.
        let b = parse_json::<FramesBody>(body.as_bytes(), bounds(200_000, 100)).unwrap();
        assert_eq!(b.frames.frames, 1000);
        // The meter is gone after the parse: a plain parse counts nothing.
        let b: FramesBody = serde_json::from_str(&body).unwrap();
        assert_eq!(b.frames.frames, 1000);
    }

    #[test]
    fn more_labels_than_the_model_has_are_refused_while_parsing() {
        let e = parse_json::<FramesBody>(
            br#"{"labels": ["A","B","C","D","E"], "frames": []}"#,
            bounds(1 << 20, 1),
        )
        .unwrap_err();
        assert_eq!(e.status.as_u16(), 422, "{}", e.message);
        assert!(e.message.contains("4 markers"), "{}", e.message);
    }

    #[test]
    fn json_errors_are_400_for_syntax_and_422_for_shape() {
        let e = parse_json::<FramesBody>(b"{nope", Bounds::unlimited()).unwrap_err();
        assert_eq!((e.status.as_u16(), e.code), (400, "invalid_json"));
        let e = parse_json::<FramesBody>(br#"{"frames": []}"#, Bounds::unlimited()).unwrap_err();
        assert_eq!((e.status.as_u16(), e.code), (422, "invalid_json"));
        assert!(e.message.contains("labels"), "{}", e.message);
    }

    #[test]
    fn a_parsed_take_over_the_budget_is_refused_before_its_work() {
        let b = bounds(1 << 20, 100);
        assert!(b.check_take(1000, 1000, 41).is_ok());
        let e = b.check_take(1000, 100_000, 41).unwrap_err();
        assert_eq!(e.code, "over_memory_budget");
        // The work's fixed bytes count too: what fitted no longer does.
        let fixed = Bounds {
            fixed: 1 << 20,
            ..b
        };
        assert!(fixed.check_take(1000, 1000, 41).is_err());
        assert_eq!(fixed.max_frames(0), 0);
    }

    #[test]
    fn the_estimate_charges_the_fillers_work_and_its_covariance() {
        // 41 markers: a 123 x 123 covariance of f64.
        assert_eq!(Work::Estimate.fixed_bytes(41), 123 * 123 * 8);
        assert_eq!(Work::Ingest.fixed_bytes(41), 0);
        let b = bounds(1 << 20, 100);
        assert_eq!(
            Bounds {
                fixed: Work::Estimate.fixed_bytes(41),
                ..b
            }
            .max_frames(0),
            ((1 << 20) - 123 * 123 * 8) / 100
        );
    }
}
