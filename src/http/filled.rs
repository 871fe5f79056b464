//! What a gap fill answers per sample, in every encoding: `POST /v1/estimate` and
//! `GET /v1/takes/{id}/frames?fill=true` both fill with [`run`] and answer with [`Samples`].
//!
//! The principal type is [`Samples`]: per sample of an answer (frame-major, the model's
//! markers), whether it was estimated (absent from the input, present in the answer) and the
//! filler's record of it ([`SampleInfo`]: the shares of the marker's trajectory, the take's
//! other markers and the model, the expected error in mm, low confidence). It makes a frame's
//! JSON fields ([`FrameFill`]), the binary answer's error block ([`Samples::write_block`]) and
//! the C3D residuals ([`Samples::residuals`]); [`Samples::resample`] puts it on an export's
//! time line, as [`Export::make`] does the take.
//!
//! A sample's expected error is 0 where it was measured and `null` (binary: NaN; C3D: residual
//! 0, as a measured sample's) where it was estimated but nothing measured the error; a missing
//! sample (nothing could fill it) has none (`null`, NaN; C3D: residual -1).

use super::error::ApiError;
use super::export::round_01mm;
use crate::calibration::Calibration;
use crate::estimate::BoneLengths;
use crate::fill::{self, FillOptions, Filled, GapReport, SampleInfo};
use crate::formats::export::{Export, Plan};
use crate::model::Model;
use crate::take::Take;
use serde::Serialize;

/// Bit 0 of a binary answer's header flags: the per-sample error block follows the methods.
pub const FLAG_ERROR_BLOCK: u32 = 1;
/// Bit 0 of a sample's flags in the error block: its fill is a low-confidence guess.
pub const SAMPLE_LOW_CONFIDENCE: u8 = 1;
/// Bit 1 of a sample's flags: it was estimated (absent from the input, present in the answer).
pub const SAMPLE_ESTIMATED: u8 = 2;

/// Bytes the error block holds per sample: an f32 expected error, three u8 shares, u8 flags.
pub const BLOCK_BYTES_PER_SAMPLE: usize = 8;

/// How a request asked to fill (its query parameters), the calibration it named loaded.
pub struct Options {
    pub calibration: Option<Calibration>,
    pub bone_lengths: BoneLengths,
    pub allow_jumps: bool,
}

/// Fills `take` (over the model's markers, in the model's order, as a request's frames and a
/// stored take are) and records how each sample of the answer came to be. Errors: 422
/// `impossible_samples` naming the marker and frames ([`fill::FillError::Impossible`]), and the
/// model's as for any estimate.
pub fn run(model: &Model, take: Take, opts: &Options) -> Result<(Filled, Samples), ApiError> {
    debug_assert_eq!(take.labels, model.labels);
    let fill_opts = FillOptions {
        calibration: opts.calibration.as_ref(),
        bone_lengths: opts.bone_lengths,
        allow_jumps: opts.allow_jumps,
        only: None,
    };
    let input_missing = take.missing.clone();
    let mut filled = fill::fill_owned(model, take, &fill_opts)?;
    let info = std::mem::take(&mut filled.samples);
    let samples = Samples::of(&filled.take, info, &input_missing);
    Ok((filled, samples))
}

/// Per sample of an answer: estimated or not, and how (see the module's documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct Samples {
    /// Absent from the input, present in the answer.
    pub estimated: Vec<bool>,
    /// The filler's record: zero for a measured sample; for an estimated one the filler kept
    /// no record of, an unknown error and low confidence.
    pub info: Vec<SampleInfo>,
}

/// One frame's JSON fields of a fill, per marker of the answer's labels.
#[derive(Debug, Clone, Serialize)]
pub struct FrameFill {
    /// 0 for a measured sample, the expected error of an estimated one (mm, to 0.01), `null`
    /// where it is unknown or the sample missing.
    pub expected_error_mm: Vec<Option<f32>>,
    /// `null` for a measured or missing sample, else the shares of the marker's trajectory,
    /// the take's other markers and the model in its estimate (to 0.01).
    pub mix: Vec<Option<[f32; 3]>>,
    /// The indices (into the labels) of the markers whose estimate is a low-confidence guess.
    pub low_confidence: Vec<usize>,
}

impl Samples {
    /// The samples of `out` (a fill's answer), whose input had `input_missing`, with the
    /// filler's records `info` (both frame-major, as `out.missing`).
    pub fn of(out: &Take, info: Vec<SampleInfo>, input_missing: &[bool]) -> Samples {
        let estimated: Vec<bool> = input_missing
            .iter()
            .zip(&out.missing)
            .map(|(&was, &is)| was && !is)
            .collect();
        let info = info
            .into_iter()
            .zip(&estimated)
            .map(|(i, &e)| {
                if e && i.mix == [0.0; 3] {
                    SampleInfo {
                        mix: [0.0; 3],
                        expected_mm: f32::NAN,
                        low_confidence: true,
                    }
                } else {
                    i
                }
            })
            .collect();
        Samples { estimated, info }
    }

    /// Frame `fr`'s fields for the JSON answer of `take` (the answer's frames: `null` where
    /// its samples are missing).
    pub fn frame(&self, take: &Take, fr: usize) -> FrameFill {
        let m = take.points();
        let range = fr * m..(fr + 1) * m;
        let mut f = FrameFill {
            expected_error_mm: Vec::with_capacity(m),
            mix: Vec::with_capacity(m),
            low_confidence: Vec::new(),
        };
        for (p, i) in range.enumerate() {
            let (missing, estimated, info) = (take.missing[i], self.estimated[i], self.info[i]);
            f.expected_error_mm.push(match (missing, estimated) {
                (true, _) => None,
                (false, false) => Some(0.0),
                (false, true) => Some(info.expected_mm)
                    .filter(|e| e.is_finite())
                    .map(round_01mm),
            });
            f.mix.push(
                (!missing && estimated).then(|| info.mix.map(|v| (v * 100.0).round() / 100.0)),
            );
            if !missing && estimated && info.low_confidence {
                f.low_confidence.push(p);
            }
        }
        f
    }

    /// Appends the binary answer's error block for `take` (the answer's frames): zero bytes up
    /// to a multiple of 4 of `out`'s length, then per sample an f32 expected error (mm; 0
    /// measured, NaN unknown or missing), then per sample three u8 shares (time, take, model,
    /// 0-255; 0 for measured and missing samples), then per sample u8 flags
    /// ([`SAMPLE_LOW_CONFIDENCE`], [`SAMPLE_ESTIMATED`]).
    pub fn write_block(&self, take: &Take, out: &mut Vec<u8>) {
        let n = self.estimated.len();
        // The zips below stop at the shortest: the three are one per sample of `take`.
        debug_assert!(take.missing.len() == n && self.info.len() == n);
        let at = out.len().next_multiple_of(4);
        out.resize(at + n * BLOCK_BYTES_PER_SAMPLE, 0);
        let (errors, rest) = out[at..].split_at_mut(4 * n);
        let (mixes, flags) = rest.split_at_mut(3 * n);
        // The ends of the scale need no rounding (most shares are 0 or 1: the model alone).
        let byte = |v: f32| {
            let v = v.clamp(0.0, 1.0);
            if v == 0.0 {
                0
            } else if v == 1.0 {
                255
            } else {
                (v * 255.0).round() as u8
            }
        };
        // The three parts in one pass over the samples (each made whole and copied on was
        // three passes and three allocations; a zeroed block written value by value, most of
        // its cost when the writes were checked one by one).
        let samples = take.missing.iter().zip(&self.estimated).zip(&self.info);
        let places = errors
            .chunks_exact_mut(4)
            .zip(mixes.chunks_exact_mut(3))
            .zip(flags.iter_mut());
        for (((&missing, &estimated), info), ((e, x), f)) in samples.zip(places) {
            let error = match (missing, estimated) {
                (true, _) => f32::NAN,
                (false, false) => 0.0,
                (false, true) => info.expected_mm,
            };
            e.copy_from_slice(&error.to_le_bytes());
            if !missing && estimated {
                x.copy_from_slice(&info.mix.map(byte));
                *f = if info.low_confidence {
                    SAMPLE_ESTIMATED | SAMPLE_LOW_CONFIDENCE
                } else {
                    SAMPLE_ESTIMATED
                };
            }
        }
    }

    /// Per sample, its C3D residual: the expected error of an estimated sample, 0 for a
    /// measured one and where the error is unknown (the writer makes missing samples -1).
    pub fn residuals(&self) -> Vec<f32> {
        self.estimated
            .iter()
            .zip(&self.info)
            .map(|(&e, i)| {
                if e && i.expected_mm.is_finite() {
                    i.expected_mm
                } else {
                    0.0
                }
            })
            .collect()
    }

    /// The samples of an export of frames `from..to` on `plan` from a take at `fps` of
    /// `markers` markers ([`Export::make`]). Resampled between two frames, a sample is
    /// estimated (or a low-confidence guess) when either neighbour is, and its expected error
    /// and shares are interpolated as its position is (a measured neighbour's error and shares
    /// are 0, so an error stays an upper bound of the interpolated position's; an unknown one
    /// stays unknown).
    pub fn resample(&self, fps: f64, markers: usize, from: usize, to: usize, plan: Plan) -> Self {
        let m = markers;
        if plan.fps == fps {
            let at = plan.first * m..(plan.first + plan.count) * m;
            return Samples {
                estimated: self.estimated[at.clone()].to_vec(),
                info: self.info[at].to_vec(),
            };
        }
        let n = self.estimated.len() / m.max(1);
        let channels = |f: &dyn Fn(usize) -> [f32; 3]| -> Vec<f32> {
            let t = Take {
                name: String::new(),
                fps,
                labels: vec![String::new(); m],
                positions_mm: (0..n * m).flat_map(f).collect(),
                missing: vec![false; n * m],
            };
            Export::make(&t, from, to, plan).take.positions_mm
        };
        let shares = channels(&|i| self.info[i].mix);
        let rest = channels(&|i| {
            let info = &self.info[i];
            let flag = |b: bool| if b { 1.0 } else { 0.0 };
            [
                info.expected_mm,
                flag(info.low_confidence),
                flag(self.estimated[i]),
            ]
        });
        let (estimated, info) = shares
            .chunks_exact(3)
            .zip(rest.chunks_exact(3))
            .map(|(s, r)| {
                let info = SampleInfo {
                    mix: [s[0], s[1], s[2]],
                    expected_mm: r[0],
                    low_confidence: r[1] > 0.0,
                };
                (r[2] > 0.0, info)
            })
            .unzip();
        Samples { estimated, info }
    }
}

/// The gaps of `gaps` with a frame in `from..to`.
pub fn gaps_within(gaps: &[GapReport], from: usize, to: usize) -> Vec<GapReport> {
    gaps.iter()
        .filter(|g| g.start < to && g.start + g.frames > from)
        .cloned()
        .collect()
}

/// Appends `values` to `out` as little-endian f32s (the binary answers' byte order).
pub fn extend_f32_le(out: &mut Vec<u8>, values: &[f32]) {
    #[cfg(target_endian = "little")]
    out.extend_from_slice(bytemuck::cast_slice(values));
    #[cfg(not(target_endian = "little"))]
    out.extend(values.iter().flat_map(|v| v.to_le_bytes()));
}

/// Appends `values` to `out` as little-endian i32s.
pub fn extend_i32_le(out: &mut Vec<u8>, values: &[i32]) {
    #[cfg(target_endian = "little")]
    out.extend_from_slice(bytemuck::cast_slice(values));
    #[cfg(not(target_endian = "little"))]
    out.extend(values.iter().flat_map(|v| v.to_le_bytes()));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn take(missing: Vec<bool>) -> Take {
        let n = missing.len();
        Take {
            name: "t".into(),
            fps: 100.0,
            labels: vec!["A".into()],
            positions_mm: (0..3 * n).map(|v| v as f32).collect(),
            missing,
        }
    }

    fn info(mix: [f32; 3], expected_mm: f32, low: bool) -> SampleInfo {
        SampleInfo {
            mix,
            expected_mm,
            low_confidence: low,
        }
    }

    /// Four frames of one marker: measured, filled, filled without a record, left missing.
    fn four() -> (Take, Samples) {
        let out = take(vec![false, false, false, true]);
        let records = vec![
            SampleInfo::default(),
            info([0.5, 0.25, 0.25], 7.5, false),
            SampleInfo::default(),
            SampleInfo::default(),
        ];
        let s = Samples::of(&out, records, &[false, true, true, true]);
        (out, s)
    }

    #[test]
    fn every_encoding_says_how_each_sample_came_to_be() {
        let (out, s) = four();
        assert_eq!(s.estimated, vec![false, true, true, false]);
        let f: Vec<FrameFill> = (0..4).map(|fr| s.frame(&out, fr)).collect();
        let expected: Vec<_> = f.iter().map(|f| f.expected_error_mm[0]).collect();
        assert_eq!(expected, vec![Some(0.0), Some(7.5), None, None]);
        assert_eq!(f[0].mix[0], None);
        assert_eq!(f[1].mix[0], Some([0.5, 0.25, 0.25]));
        // No record: the error is unknown and the guess flagged.
        assert_eq!(f[2].low_confidence, vec![0]);
        assert!(f[1].low_confidence.is_empty() && f[3].mix[0].is_none());
        let mut block = vec![9u8; 5];
        s.write_block(&out, &mut block);
        assert_eq!(block.len(), 8 + 4 * BLOCK_BYTES_PER_SAMPLE);
        assert_eq!(&block[5..8], &[0, 0, 0]);
        let e: Vec<f32> = block[8..24]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect();
        assert_eq!(e[..2], [0.0, 7.5]);
        assert!(e[2].is_nan() && e[3].is_nan());
        assert_eq!(&block[24..36], &[0, 0, 0, 128, 64, 64, 0, 0, 0, 0, 0, 0]);
        assert_eq!(&block[36..], &[0, 2, 3, 0]);
        assert_eq!(s.residuals(), vec![0.0, 7.5, 0.0, 0.0]);
    }

    /// The block as it was written before the one-pass writer: three parts made whole.
    fn reference_block(s: &Samples, take: &Take, out: &mut Vec<u8>) {
        out.resize(out.len().next_multiple_of(4), 0);
        let n = s.estimated.len();
        let shown = |i: usize| !take.missing[i] && s.estimated[i];
        let errors: Vec<f32> = (0..n)
            .map(|i| match (take.missing[i], s.estimated[i]) {
                (true, _) => f32::NAN,
                (false, false) => 0.0,
                (false, true) => s.info[i].expected_mm,
            })
            .collect();
        extend_f32_le(out, &errors);
        let byte = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
        for i in 0..n {
            out.extend(if shown(i) {
                s.info[i].mix.map(byte)
            } else {
                [0; 3]
            });
        }
        out.extend((0..n).map(|i| match (shown(i), s.info[i].low_confidence) {
            (false, _) => 0,
            (true, true) => SAMPLE_ESTIMATED | SAMPLE_LOW_CONFIDENCE,
            (true, false) => SAMPLE_ESTIMATED,
        }));
    }

    #[test]
    fn the_one_pass_block_is_the_three_part_block_byte_for_byte() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for trial in 0..40 {
            let n = rng.gen_range(0..300);
            let out = take((0..n).map(|_| rng.gen_bool(0.2)).collect());
            let shares = [0.0, 1.0, 0.25, 0.5, 1.0 / 3.0, -0.1, 1.2];
            let records: Vec<SampleInfo> = (0..n)
                .map(|_| {
                    let mix = [0; 3].map(|_| shares[rng.gen_range(0..shares.len())]);
                    let e = [0.0, 3.25, f32::NAN, 120.0][rng.gen_range(0..4)];
                    info(mix, e, rng.gen_bool(0.5))
                })
                .collect();
            let input_missing: Vec<bool> = (0..n).map(|_| rng.gen_bool(0.6)).collect();
            let s = Samples::of(&out, records, &input_missing);
            let lead = trial % 7;
            let (mut a, mut b) = (vec![1u8; lead], vec![1u8; lead]);
            s.write_block(&out, &mut a);
            reference_block(&s, &out, &mut b);
            assert_eq!(a, b, "trial {trial}");
        }
    }

    #[test]
    fn resampled_samples_follow_their_neighbours() {
        let (_, s) = four();
        // At the take's rate: a slice.
        let same = s.resample(100.0, 1, 1, 3, Plan::new(100.0, 1, 3, 100.0));
        assert_eq!(same.estimated, s.estimated[1..3]);
        // At twice the rate, halfway between the measured frame and the filled one.
        let twice = s.resample(100.0, 1, 0, 2, Plan::new(100.0, 0, 2, 200.0));
        assert_eq!(twice.estimated, vec![false, true, true]);
        assert_eq!(twice.info[1].expected_mm, 3.75);
        assert_eq!(twice.info[1].mix, [0.25, 0.125, 0.125]);
        assert_eq!(twice.info[2], s.info[1]);
    }
}
