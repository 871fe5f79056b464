//! What `GET /v1/takes/{id}/frames` answers: the range (in frames or seconds), the output rate,
//! the format, and the bound on the answer, checked before anything is decoded or made.
//!
//! The principal function is [`resolve`], which turns the query into a [`Request`] or a 422;
//! [`Request::check_size`] refuses (422 `export_too_large`) an answer that would make the
//! request hold more than `server.max_request_memory_bytes` or have more than 2^26
//! coordinates (the most a take may have), naming the largest rate that fits
//! (with the fill's work too for an answer with the take's gaps filled, `fill=true`);
//! [`render`] makes the answer with [`crate::formats::export`] (and a BVH from joint positions
//! with [`crate::formats::bvh_write`]; from an original BVH, [`bvh`]).

pub(super) mod bvh;

use super::body::{fill_fixed_bytes, FILL_BYTES_PER_POINT_FRAME};
use super::error::ApiError;
use super::filled::Samples;
use crate::formats::export::{self, Export, Origin, Plan};
use crate::take::{check_fps, Take};

/// The formats the frames endpoint answers in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Json,
    C3d,
    Csv,
    Trc,
    Bvh,
}

impl Format {
    pub fn parse(s: &str) -> Result<Format, ApiError> {
        match s {
            "json" => Ok(Format::Json),
            "c3d" => Ok(Format::C3d),
            "csv" => Ok(Format::Csv),
            "trc" => Ok(Format::Trc),
            "bvh" => Ok(Format::Bvh),
            other => Err(ApiError::bad_request(format!(
                "format {other:?}: expected json, c3d, csv, trc or bvh"
            ))),
        }
    }

    /// Bytes each output point-frame (one marker in one frame) makes the request hold: the
    /// frames at the output rate (13: f32 x, y, z and a missing flag) and the answer (JSON: the
    /// rows as `Option<f32>`, 24, and their text, at most 33; CSV, TRC: text, at most 30, with
    /// room for the buffer's growth; C3D: four f32; BVH, per joint: its three channels as f64,
    /// 24, and their text, at most 36, with the buffer's growth). Upper bounds from the layouts.
    pub const fn bytes_per_point_frame(self) -> usize {
        match self {
            Format::Json => 72,
            Format::Csv | Format::Trc => 64,
            Format::C3d => 32,
            Format::Bvh => 96,
        }
    }

    /// What a point of the answer is, for messages.
    const fn points_are(self) -> &'static str {
        match self {
            Format::Bvh => "joints",
            _ => "markers",
        }
    }
}

impl Format {
    /// Bytes each output point-frame of a filled answer (`fill=true`) holds beyond
    /// [`Format::bytes_per_point_frame`]: the samples' records at the output rate (21), the
    /// two copies of them that resampling makes (26), and in JSON the expected errors and
    /// shares (`Option<f32>` and `Option<[f32; 3]>`, 24) and their text (at most about 32);
    /// in C3D the residuals (4). CSV and TRC carry the filled values alone; a BVH is not
    /// filled.
    pub const fn fill_bytes_per_point_frame(self) -> usize {
        match self {
            Format::Json => 104,
            Format::C3d => 56,
            Format::Csv | Format::Trc | Format::Bvh => 0,
        }
    }
}

/// Bytes each output frame holds beyond its points (a JSON row's vector, a text row's frame
/// number and time).
const BYTES_PER_FRAME: usize = 64;

/// The query of the frames endpoint, as the handler received it.
#[derive(Debug, Clone, Default)]
pub struct Query {
    pub from: Option<usize>,
    pub to: Option<usize>,
    pub from_s: Option<f64>,
    pub to_s: Option<f64>,
    pub fps: Option<f64>,
}

/// A resolved request: source frames `from..to` of the stored take, on the output time line
/// `plan`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Request {
    /// The stored take's rate.
    pub source_fps: f64,
    pub from: usize,
    pub to: usize,
    pub plan: Plan,
}

fn invalid(msg: String) -> ApiError {
    ApiError::unprocessable("invalid_parameter", msg)
}

/// Frame index of a time in seconds on a take at `fps`: the first frame at or after `t`.
fn frame_at(t: f64, fps: f64) -> usize {
    (t * fps - 1e-9).ceil().max(0.0) as usize
}

/// The request for a take of `frames` frames at `fps` (422 for values out of range, a range
/// given twice, or outside the take).
pub fn resolve(q: &Query, frames: usize, fps: f64) -> Result<Request, ApiError> {
    let duration = frames as f64 / fps;
    let seconds = |name: &str, v: Option<f64>| -> Result<Option<usize>, ApiError> {
        let Some(t) = v else { return Ok(None) };
        if !t.is_finite() || t < 0.0 {
            return Err(invalid(format!(
                "{name} {t}: a time in seconds from the take's start, 0 or more"
            )));
        }
        if t > duration + 1e-9 {
            return Err(ApiError::unprocessable(
                "invalid_range",
                format!(
                    "{name} {t} s is past the take's end, {duration} s ({frames} frames at {fps} Hz)"
                ),
            ));
        }
        Ok(Some(frame_at(t, fps)))
    };
    if q.from.is_some() && q.from_s.is_some() {
        return Err(invalid(
            "give from (frames) or from_s (seconds), not both".into(),
        ));
    }
    if q.to.is_some() && q.to_s.is_some() {
        return Err(invalid(
            "give to (frames) or to_s (seconds), not both".into(),
        ));
    }
    let from = q.from.or(seconds("from_s", q.from_s)?).unwrap_or(0);
    let to = q.to.or(seconds("to_s", q.to_s)?).unwrap_or(frames);
    if from > to || to > frames {
        return Err(ApiError::unprocessable(
            "invalid_range",
            format!("frames {from}..{to} are outside the take's {frames} frames"),
        ));
    }
    let out_fps = match q.fps {
        Some(f) => {
            check_fps(f).map_err(invalid)?;
            f
        }
        None => fps,
    };
    Ok(Request {
        source_fps: fps,
        from,
        to,
        plan: Plan::new(fps, from, to, out_fps),
    })
}

impl Request {
    /// Refuses (422 `export_too_large`) an answer in `format` over `budget` bytes (with the
    /// decoded take of `source_frames` frames and its `blob_bytes`) or over 2^26 coordinates,
    /// before anything is made. The message names the limit and the most frames (and, when
    /// resampling, the highest rate) that fit. `filled`: the answer has the take's gaps filled
    /// (`fill=true`): the whole take is filled (the gap filler's work per source point-frame,
    /// [`FILL_BYTES_PER_POINT_FRAME`], and its fixed work), and each output point-frame holds
    /// [`Format::fill_bytes_per_point_frame`] more.
    pub fn check_size(
        &self,
        format: Format,
        points: usize,
        source_frames: usize,
        blob_bytes: usize,
        budget: usize,
        filled: bool,
    ) -> Result<(), ApiError> {
        let (out_extra, source_extra, fill_fixed) = if filled {
            (
                format.fill_bytes_per_point_frame(),
                FILL_BYTES_PER_POINT_FRAME,
                fill_fixed_bytes(points),
            )
        } else {
            (0, 0, 0)
        };
        let per_frame = points
            .saturating_mul(format.bytes_per_point_frame() + out_extra)
            .saturating_add(BYTES_PER_FRAME);
        let fixed = source_frames
            .saturating_mul(points.saturating_mul(13 + source_extra))
            .saturating_add(blob_bytes)
            .saturating_add(fill_fixed);
        let by_budget = budget.saturating_sub(fixed) / per_frame;
        let by_values = crate::formats::bvh::MAX_TAKE_VALUES / (3 * points.max(1));
        let count = self.plan.count;
        if count <= by_budget && count <= by_values {
            return Ok(());
        }
        let fit = by_budget.min(by_values);
        // The highest whole rate at which this range makes at most `fit` frames: a range of
        // `span_s` seconds makes floor(span_s * fps) + 1 of them.
        let span_s = self.to.saturating_sub(self.from + 1) as f64 / self.source_fps;
        let max_fps = if span_s > 0.0 {
            (fit.saturating_sub(1) as f64 / span_s).floor()
        } else {
            0.0
        };
        let limit = if count > by_values {
            format!(
                "over the {} coordinates a take may have",
                crate::formats::bvh::MAX_TAKE_VALUES
            )
        } else {
            format!(
                "about {} MiB, over the memory budget of a request, {} MiB \
                 (server.max_request_memory_bytes = {budget})",
                fixed.saturating_add(count.saturating_mul(per_frame)) >> 20,
                budget >> 20
            )
        };
        Err(ApiError::unprocessable(
            "export_too_large",
            format!(
                "frames {}..{} at {} Hz are {count} frames of {points} {}, {limit}: at most \
                 {fit} frames fit ({} Hz or less over this range); ask for a shorter range or a \
                 lower fps",
                self.from,
                self.to,
                self.plan.fps,
                format.points_are(),
                max_fps
            ),
        ))
    }
}

/// The answer's bytes, content type and file name for `format` (JSON is answered by the
/// handler); with `samples` (a filled take's, at its own rate), a C3D's residuals are their
/// expected errors. A BVH is the canonical humanoid solved from the take's joints (422
/// `not_a_skeleton` for points that are not).
pub fn render(
    take: &Take,
    req: &Request,
    format: Format,
    samples: Option<&Samples>,
) -> Result<(Vec<u8>, &'static str, String), ApiError> {
    let e = Export::make(take, req.from, req.to, req.plan);
    let name = take.name.replace(['"', '\\', '/'], "");
    Ok(match format {
        Format::Bvh => {
            let m = crate::formats::bvh_write::from_positions(&e.take)
                .map_err(|err| bvh::not_a_skeleton(format!("{}: {err}", take.name)))?;
            (
                crate::formats::bvh_write::write(&m),
                "text/plain; charset=utf-8",
                bvh::file_name(&take.name),
            )
        }
        Format::Csv => (
            export::write_csv(&e).into_bytes(),
            "text/csv; charset=utf-8",
            format!("{name}.csv"),
        ),
        Format::Trc => {
            let file = format!("{name}.trc");
            let origin = Origin {
                fps: take.fps,
                start_frame: req.from + 1,
                frames: req.to - req.from,
            };
            (
                export::write_trc(&e, &file, origin).into_bytes(),
                "text/plain; charset=utf-8",
                file,
            )
        }
        Format::C3d | Format::Json => {
            let residuals = samples.map_or_else(Vec::new, |s| {
                let at = s.resample(take.fps, take.points(), req.from, req.to, req.plan);
                at.residuals()
            });
            (
                crate::formats::c3d::write_with_residuals(&e.take, &residuals),
                "application/octet-stream",
                format!("{name}.c3d"),
            )
        }
    })
}

/// The frames of the request at the output rate (for the JSON answer).
pub fn frames(take: &Take, req: &Request) -> Take {
    Export::make(take, req.from, req.to, req.plan).take
}

/// Positions go out rounded to 0.01 mm (far below any model tolerance): shorter JSON, and
/// float formatting is most of the cost of a large response.
pub fn round_01mm(v: f32) -> f32 {
    (v * 100.0).round() / 100.0
}

/// A take's frames as JSON rows: `3·labels` coordinates (0.01 mm), `null` where missing.
/// Serialise them in a typed struct, not through `serde_json::json!`: a `Value` holds numbers
/// as f64 and would print every f32 with 17 digits.
pub fn frame_rows(take: &Take) -> Vec<Vec<Option<f32>>> {
    let m = take.labels.len();
    (0..take.frames())
        .map(|f| {
            (0..m * 3)
                .map(|i| {
                    (!take.missing[f * m + i / 3])
                        .then(|| round_01mm(take.positions_mm[f * m * 3 + i]))
                })
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn q() -> Query {
        Query::default()
    }

    #[test]
    fn seconds_pick_the_frames_at_or_after_them_and_bad_values_are_refused() {
        let r = resolve(
            &Query {
                from_s: Some(0.5),
                to_s: Some(1.0),
                ..q()
            },
            263,
            120.0,
        )
        .unwrap();
        assert_eq!((r.from, r.to), (60, 120));
        let whole = resolve(&q(), 263, 120.0).unwrap();
        assert_eq!((whole.from, whole.to, whole.plan.count), (0, 263, 263));
        for bad in [
            Query {
                from: Some(1),
                from_s: Some(0.1),
                ..q()
            },
            Query {
                to_s: Some(-1.0),
                ..q()
            },
            Query {
                from_s: Some(f64::NAN),
                ..q()
            },
            Query {
                fps: Some(0.5),
                ..q()
            },
            Query {
                fps: Some(f64::INFINITY),
                ..q()
            },
        ] {
            let e = resolve(&bad, 263, 120.0).unwrap_err();
            assert_eq!(
                (e.status.as_u16(), e.code),
                (422, "invalid_parameter"),
                "{bad:?}"
            );
        }
        let e = resolve(
            &Query {
                to_s: Some(3.0),
                ..q()
            },
            263,
            120.0,
        )
        .unwrap_err();
        assert_eq!(e.code, "invalid_range");
        assert!(e.message.contains("2.19"), "{}", e.message);
    }

    #[test]
    fn an_answer_over_the_budget_is_refused_naming_a_rate_that_fits() {
        let r = resolve(
            &Query {
                fps: Some(10_000.0),
                ..q()
            },
            263,
            120.0,
        )
        .unwrap();
        // 21,909 frames of 41 markers as CSV: ~57 MB.
        let budget = 16 << 20;
        let e = r
            .check_size(Format::Csv, 41, 263, 0, budget, false)
            .unwrap_err();
        assert_eq!(e.code, "export_too_large");
        let max_fps: f64 = e
            .message
            .split(" Hz or less")
            .next()
            .and_then(|s| s.rsplit('(').next())
            .unwrap()
            .parse()
            .unwrap();
        let fits = resolve(
            &Query {
                fps: Some(max_fps),
                ..q()
            },
            263,
            120.0,
        )
        .unwrap();
        fits.check_size(Format::Csv, 41, 263, 0, budget, false)
            .unwrap();
        let over = resolve(
            &Query {
                fps: Some(max_fps + 2.0),
                ..q()
            },
            263,
            120.0,
        )
        .unwrap();
        assert!(over
            .check_size(Format::Csv, 41, 263, 0, budget, false)
            .is_err());
        // Filled, the take's fill and the larger answer count: the rate that fitted does not.
        assert!(fits
            .check_size(Format::Json, 41, 263, 0, budget, true)
            .is_err());
        let plain = resolve(&q(), 263, 120.0).unwrap();
        plain
            .check_size(Format::Json, 41, 263, 0, budget, true)
            .unwrap();
        // The coordinate limit, whatever the budget.
        let e = r
            .check_size(Format::C3d, 1 << 20, 263, 0, usize::MAX, false)
            .unwrap_err();
        assert!(
            e.message.contains("coordinates a take may have"),
            "{}",
            e.message
        );
    }
}
