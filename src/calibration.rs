//! Performer calibration: a short segment of one performer with every marker known corrects
//! estimation from principal markers for that performer (the way reduced-marker capture is done:
//! each actor is first captured briefly with the full set, then with the few markers).
//!
//! The principal type is [`Calibration`]: a residual model fitted on the segment, added to the
//! model's estimate of every later frame. The residual (truth − estimate, in the normalised
//! frame) is modelled as an affine function of the principal features,
//! `r(s) = c + B (s − s̄)`, with `B` a ridge regression shrunk toward zero by [`RIDGE`]: the
//! intercept `c` alone is the mean-residual offset (the floor the issue names); the slope lets
//! the correction depend on the pose (a longer forearm moves the hand further when the elbow
//! bends). Pure, deterministic.

use crate::estimate::{estimate_take, BoneLengths, Correction, Options, Predictor, Smoothing};
/// Who a take's performer is, where it has always been found (defined in the model, which
/// groups its training takes by performer).
pub use crate::model::performer::{performer, performer_of};
use crate::model::{Model, NormalisedTake};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

/// Ridge strength of the slope: `λ = RIDGE · trace(XᵀX) / d` over the segment's centred
/// principal features `X` (`d` of them), so it means the same for any marker set and segment
/// length. Chosen by leave-one-performer-out error on the CMU BVH walks and runs (BENCHMARKS.md).
pub const RIDGE: f64 = 1.0;

/// Which estimate a calibration corrects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Target {
    /// The model: tree + leaf maps.
    Model,
    /// The global linear map (the baseline, calibrated the same way).
    Global,
}

/// How the residual is modelled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The mean residual of the segment (a per-marker offset).
    Offset,
    /// Offset plus a ridge-regressed slope on the principal features.
    Affine,
}

/// A performer's residual model, `r(s) = c + B (s − s̄)`, fitted on a segment by [`calibrate`] and
/// added to `target`'s estimate by [`Calibration::estimate`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The estimate it corrects.
    pub target: Target,
    /// How its residual is modelled.
    pub method: Method,
    /// Frames of the segment used (every marker present, root found).
    pub frames: usize,
    /// Mean principal features of the segment (`s̄`).
    pub mean_principal: Vec<f32>,
    /// Intercept, one per feature (3 per marker).
    pub offset: Vec<f32>,
    /// Slope, `features × principal features`, row-major; empty for [`Method::Offset`].
    pub slope: Vec<f32>,
    /// Residual RMS per marker on the segment itself, before and after (mm): how much the
    /// performer differs from the training set there.
    pub segment_rms_before_mm: f64,
    /// The same with the calibration applied, mm.
    pub segment_rms_after_mm: f64,
    /// The performer's length of each of the model's rigid bones ([`crate::model::rigid`]),
    /// measured on the segment (mm): estimates are held to them. Empty in a calibration stored
    /// before bone lengths were measured, or of a model without rigid bones; such estimates are
    /// held to the take's own lengths instead.
    #[serde(default)]
    pub bone_lengths: Vec<f32>,
}

/// Why a calibration could not be fitted or evaluated.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CalibrationError {
    /// The segment has no frames, or (in [`evaluate_calibrated`]) a performer's first take has
    /// fewer complete frames than the segment length asked for.
    #[error("a calibration needs frames with every model marker present: {0}")]
    NoFrames(String),
}

/// The complete frames (root and every marker present) among frames `range` of `take`, as
/// normalised poses, in order; frames past the take's end are skipped.
pub fn complete_frames(take: &NormalisedTake, range: std::ops::Range<usize>) -> Vec<&[f32]> {
    range
        .filter(|&fr| {
            fr < take.frames() && take.root_ok[fr] && !take.frame_missing(fr).iter().any(|&m| m)
        })
        .map(|fr| take.pose(fr))
        .collect()
}

fn predict(model: &Model, target: Target, s: &[f32], out: &mut [f32]) {
    match target {
        Target::Model => {
            model.estimate(s, out);
        }
        Target::Global => model.global_map.predict(s, out),
    }
}

/// Fits a calibration of `target`'s estimate on `poses` (normalised full poses of one
/// performer, every marker present).
pub fn calibrate(
    model: &Model,
    target: Target,
    method: Method,
    poses: &[&[f32]],
) -> Result<Calibration, CalibrationError> {
    calibrate_with(model, target, method, RIDGE, poses)
}

/// [`calibrate`] with a given ridge strength (see [`RIDGE`]).
pub fn calibrate_with(
    model: &Model,
    target: Target,
    method: Method,
    ridge: f64,
    poses: &[&[f32]],
) -> Result<Calibration, CalibrationError> {
    let n = poses.len();
    if n == 0 {
        return Err(CalibrationError::NoFrames("the segment has none".into()));
    }
    let f = model.features();
    let pf = &model.tree.principal_features;
    let d = pf.len();
    let mut s_all = DMatrix::<f64>::zeros(n, d);
    let mut r_all = DMatrix::<f64>::zeros(n, f);
    let mut s = Vec::with_capacity(d);
    let mut est = vec![0f32; f];
    for (i, pose) in poses.iter().enumerate() {
        model.principal_of(pose, &mut s);
        predict(model, target, &s, &mut est);
        for (k, &v) in s.iter().enumerate() {
            s_all[(i, k)] = v as f64;
        }
        for c in 0..f {
            r_all[(i, c)] = pose[c] as f64 - est[c] as f64;
        }
    }
    let mean_s: Vec<f64> = (0..d).map(|k| s_all.column(k).mean()).collect();
    let offset: Vec<f64> = (0..f).map(|c| r_all.column(c).mean()).collect();
    let markers = model.labels.len().max(1) as f64;
    let rms = |sse: f64| (sse / (n as f64 * markers)).sqrt();
    let before = rms(r_all.iter().map(|v| v * v).sum());
    let slope = match method {
        Method::Offset => DMatrix::<f64>::zeros(0, 0),
        Method::Affine => {
            let mut x = s_all.clone();
            for k in 0..d {
                for i in 0..n {
                    x[(i, k)] -= mean_s[k];
                }
            }
            let mut y = r_all.clone();
            for c in 0..f {
                for i in 0..n {
                    y[(i, c)] -= offset[c];
                }
            }
            let mut xtx = x.transpose() * &x;
            let lambda = ridge * (0..d).map(|k| xtx[(k, k)]).sum::<f64>() / d.max(1) as f64;
            for k in 0..d {
                xtx[(k, k)] += lambda.max(1e-9);
            }
            let xty = x.transpose() * &y;
            match xtx.cholesky() {
                Some(ch) => ch.solve(&xty).transpose(),
                None => DMatrix::<f64>::zeros(f, d),
            }
        }
    };
    let cal = Calibration {
        target,
        method,
        frames: n,
        mean_principal: mean_s.iter().map(|&v| v as f32).collect(),
        offset: offset.iter().map(|&v| v as f32).collect(),
        slope: if slope.is_empty() {
            Vec::new()
        } else {
            // Row-major f × d.
            (0..f)
                .flat_map(|c| (0..d).map(move |k| (c, k)))
                .map(|(c, k)| slope[(c, k)] as f32)
                .collect()
        },
        segment_rms_before_mm: before,
        segment_rms_after_mm: 0.0,
        bone_lengths: model.rigid.measured_lengths(poses.iter().copied()),
    };
    let mut sse = 0.0;
    let mut out = vec![0f32; f];
    for pose in poses {
        model.principal_of(pose, &mut s);
        cal.estimate(model, &s, &mut out);
        sse += pose
            .iter()
            .zip(&out)
            .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
            .sum::<f64>();
    }
    Ok(Calibration {
        segment_rms_after_mm: rms(sse),
        ..cal
    })
}

impl Calibration {
    /// The calibrated estimate of a normalised pose from its principal features `s`: the
    /// target's estimate, corrected, its principal markers the measured ones, held to the
    /// segment's bone lengths when it measured them.
    pub fn estimate(&self, model: &Model, s: &[f32], out: &mut [f32]) {
        predict(model, self.target, s, out);
        self.correct(s, out);
        for (&col, &v) in model.tree.principal_features.iter().zip(s) {
            out[col] = v;
        }
        if let Some(lengths) = self.bone_lengths(model) {
            let held = model
                .rigid
                .held(&model.principal_markers, model.labels.len());
            model.rigid.project(out, &held, lengths);
        }
    }

    /// The segment's bone lengths, when it measured one per rigid bone of `model`.
    pub fn bone_lengths(&self, model: &Model) -> Option<&[f32]> {
        (!model.rigid.is_empty() && self.bone_lengths.len() == model.rigid.bones.len())
            .then_some(self.bone_lengths.as_slice())
    }

    /// Adds the residual model to an estimate made from `s`.
    pub fn correct(&self, s: &[f32], out: &mut [f32]) {
        let d = self.mean_principal.len();
        for (c, o) in out.iter_mut().enumerate() {
            let mut r = self.offset[c];
            if !self.slope.is_empty() {
                let row = &self.slope[c * d..(c + 1) * d];
                for k in 0..d {
                    r += row[k] * (s[k] - self.mean_principal[k]);
                }
            }
            *o += r;
        }
    }
}

/// What estimation applies ([`crate::estimate::from_principal_with`],
/// [`crate::estimate::complete_with`]): the residual model and the segment's bone lengths.
impl Correction for Calibration {
    fn correct(&self, principal: &[f32], out: &mut [f32]) {
        Calibration::correct(self, principal, out)
    }

    fn correct_difference(&self, s: &[f32], t: &[f32], diff: &mut [f32]) {
        // The offset cancels; the slope times `s − t`.
        let d = self.mean_principal.len();
        if self.slope.is_empty() || d == 0 {
            return;
        }
        let e: Vec<f32> = s.iter().zip(t).map(|(&a, &b)| a - b).collect();
        for (row, o) in self.slope.chunks_exact(d).zip(diff.iter_mut()) {
            *o += row.iter().zip(&e).map(|(&w, &x)| w * x).sum::<f32>();
        }
    }

    fn bone_lengths(&self, model: &Model) -> Option<&[f32]> {
        Calibration::bone_lengths(self, model)
    }
}

/// Longest calibration segment, in frames (100 s at 120 Hz): a calibration is a short capture,
/// and its fit costs `frames × features × principal features`.
pub const MAX_SEGMENT_FRAMES: usize = 12_000;

/// Most calibrations one store holds.
pub const MAX_STORED: usize = 1_000;

/// Longest calibration name, in bytes.
pub const MAX_NAME_BYTES: usize = 64;

/// A calibration name is 1-64 characters of `A-Z a-z 0-9 . _ -`, so it can be a path segment.
pub fn check_name(name: &str) -> Result<(), String> {
    if name.is_empty() || name.len() > MAX_NAME_BYTES {
        return Err(format!(
            "a calibration name has 1 to {MAX_NAME_BYTES} characters; {name:?} has {}",
            name.len()
        ));
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-')))
    {
        return Err(format!(
            "calibration name {name:?}: {c:?} is not allowed (letters, digits, '.', '_' and '-' only)"
        ));
    }
    Ok(())
}

/// Where a stored calibration's segment came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Source {
    /// Frames `from..to` of a stored take (as the store keeps it: within ε of the capture).
    Take {
        /// Id of the take.
        take: u32,
        /// Name of the take when the calibration was fitted.
        take_name: String,
        /// First frame of the segment.
        from: usize,
        /// Frame after the segment's last.
        to: usize,
    },
    /// Frames sent with the request.
    Frames {
        /// Frames sent (complete or not).
        frames: usize,
    },
}

/// A calibration as a store keeps it: named, and tied to the model it was fitted with (a
/// calibration corrects one model's estimates and means nothing to another).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stored {
    /// Name of the calibration, unique in the store (see [`check_name`]).
    pub name: String,
    /// Fingerprint of the model file the calibration was fitted with.
    pub model_fingerprint: String,
    /// When it was fitted, seconds since the Unix epoch.
    pub created_unix_s: u64,
    /// Where its segment came from.
    pub source: Source,
    /// The fitted residual model.
    pub calibration: Calibration,
}

/// One performer's figures in [`evaluate_calibrated`]: RMS per marker (mm) over the markers not
/// given, on the frames after the calibration segment.
#[derive(Debug, Clone, Serialize)]
pub struct PerformerFigures {
    /// The performer (`all` in the overall row).
    pub performer: String,
    /// The take whose first complete frames calibrate (empty in the overall row).
    pub calibration_take: String,
    /// Complete frames in the calibration segment (summed in the overall row).
    pub calibration_frames: usize,
    /// Complete frames evaluated: those after the segment in the first take and all of the others.
    pub frames: usize,
    /// The model's estimate, uncalibrated (over time and held to each take's own bone lengths,
    /// as served).
    pub model_mm: f64,
    /// The model's estimate with an affine calibration ([`Method::Affine`]), over time and held
    /// to the segment's bone lengths (as served).
    pub model_calibrated_mm: f64,
    /// The model's estimate with the mean offset alone ([`Method::Offset`]), over time and held
    /// to the segment's bone lengths.
    pub model_offset_mm: f64,
    /// The global linear map's estimate, uncalibrated, each frame alone and not held to bone
    /// lengths (the baseline as it is).
    pub global_mm: f64,
    /// The global map's estimate calibrated the same way as the model's (affine, bone lengths),
    /// each frame alone (the calibrated baseline as it is).
    pub global_calibrated_mm: f64,
    /// The global map's estimate with the mean offset alone, held to the bone lengths, each
    /// frame alone.
    pub global_offset_mm: f64,
    /// The model's affine calibration alone, each frame alone and not held to bone lengths.
    pub model_calibrated_without_bone_lengths_mm: f64,
    /// The global map's affine calibration alone, each frame alone and not held.
    pub global_calibrated_without_bone_lengths_mm: f64,
    /// The model's affine calibration held to the segment's lengths, each frame alone
    /// ([`Smoothing::Off`]: as served before estimates used the neighbouring frames).
    pub model_calibrated_each_frame_alone_mm: f64,
    /// The global map's affine calibration held to the segment's lengths and over time, exactly
    /// as the model's is served: the model's share is `model_calibrated_mm` against this.
    pub global_calibrated_over_time_mm: f64,
}

/// Figures [`evaluate_calibrated`] sums per performer (the fields of [`PerformerFigures`] in
/// mm, in the order it adds them).
const FIGURES: usize = 10;

/// Over every performer: the same figures, frame-weighted.
#[derive(Debug, Clone, Serialize)]
pub struct CalibratedReport {
    /// Complete frames each performer's segment has (`n`).
    pub calibrate_frames: usize,
    /// Ridge strength of the affine calibrations (see [`RIDGE`]).
    pub ridge: f64,
    /// Every performer together, frame-weighted.
    pub overall: PerformerFigures,
    /// One row per performer, in the given order (performers without takes are left out).
    pub performers: Vec<PerformerFigures>,
}

/// Evaluates calibration: for each performer (a group of takes, the first of which in the
/// given order calibrates), the first `n` complete frames of its first take calibrate, and every
/// later complete frame of its takes is estimated plainly, with the calibration ([`Method::Affine`]),
/// and with the mean offset alone, for the model and for the global map.
pub fn evaluate_calibrated(
    model: &Model,
    groups: &[(String, Vec<&NormalisedTake>)],
    n: usize,
    ridge: f64,
) -> Result<CalibratedReport, CalibrationError> {
    let m = model.labels.len();
    let given: Vec<bool> = (0..m)
        .map(|p| model.principal_markers.contains(&p))
        .collect();
    let others = given.iter().filter(|&&g| !g).count().max(1) as f64;
    let mut performers = Vec::new();
    // SSE sums for the overall row, in PerformerFigures' order (FIGURES of them).
    let mut total = [0f64; FIGURES];
    let mut total_frames = 0usize;
    for (name, takes) in groups {
        let Some(first) = takes.first() else { continue };
        // The segment: the first n complete frames of the first take.
        let mut seg_end = 0;
        let mut segment = Vec::new();
        for fr in 0..first.frames() {
            if segment.len() == n {
                break;
            }
            seg_end = fr + 1;
            if first.root_ok[fr] && !first.frame_missing(fr).iter().any(|&x| x) {
                segment.push(first.pose(fr));
            }
        }
        if segment.len() < n {
            return Err(CalibrationError::NoFrames(format!(
                "performer {name}: {} of {n} complete frames in {}",
                segment.len(),
                first.name
            )));
        }
        let cals = [
            calibrate_with(model, Target::Model, Method::Affine, ridge, &segment)?,
            calibrate_with(model, Target::Model, Method::Offset, ridge, &segment)?,
            calibrate_with(model, Target::Global, Method::Affine, ridge, &segment)?,
            calibrate_with(model, Target::Global, Method::Offset, ridge, &segment)?,
        ];
        let (sse, frames) = score_performer(model, takes, seg_end, &cals, &given);
        let rms = |v: f64, n: usize| (v / (n.max(1) as f64 * others)).sqrt();
        performers.push(PerformerFigures {
            performer: name.clone(),
            calibration_take: first.name.clone(),
            calibration_frames: segment.len(),
            frames,
            model_mm: rms(sse[0], frames),
            model_calibrated_mm: rms(sse[1], frames),
            model_offset_mm: rms(sse[2], frames),
            global_mm: rms(sse[3], frames),
            global_calibrated_mm: rms(sse[4], frames),
            global_offset_mm: rms(sse[5], frames),
            model_calibrated_without_bone_lengths_mm: rms(sse[6], frames),
            global_calibrated_without_bone_lengths_mm: rms(sse[7], frames),
            model_calibrated_each_frame_alone_mm: rms(sse[8], frames),
            global_calibrated_over_time_mm: rms(sse[9], frames),
        });
        for k in 0..FIGURES {
            total[k] += sse[k];
        }
        total_frames += frames;
    }
    let rms = |v: f64| (v / (total_frames.max(1) as f64 * others)).sqrt();
    Ok(CalibratedReport {
        calibrate_frames: n,
        ridge,
        overall: PerformerFigures {
            performer: "all".into(),
            calibration_take: String::new(),
            calibration_frames: performers.iter().map(|p| p.calibration_frames).sum(),
            frames: total_frames,
            model_mm: rms(total[0]),
            model_calibrated_mm: rms(total[1]),
            model_offset_mm: rms(total[2]),
            global_mm: rms(total[3]),
            global_calibrated_mm: rms(total[4]),
            global_offset_mm: rms(total[5]),
            model_calibrated_without_bone_lengths_mm: rms(total[6]),
            global_calibrated_without_bone_lengths_mm: rms(total[7]),
            model_calibrated_each_frame_alone_mm: rms(total[8]),
            global_calibrated_over_time_mm: rms(total[9]),
        },
        performers,
    })
}

/// One performer's squared errors over the markers not `given`, in [`PerformerFigures`]' order,
/// and the frames scored: every complete frame of `takes` from `seg_end` of the first take on.
/// `cals`: model affine, model offset, global affine, global offset. The model's estimates are
/// as served (over time, [`Smoothing::Time`]); the global map's each frame alone, as it is,
/// except in the last figure.
fn score_performer(
    model: &Model,
    takes: &[&NormalisedTake],
    seg_end: usize,
    cals: &[Calibration; 4],
    given: &[bool],
) -> ([f64; FIGURES], usize) {
    let (m, f) = (model.labels.len(), model.features());
    let served = Options::default();
    let alone = served.with_time(Smoothing::Off);
    // The affine calibrations as they were before bone lengths: the same fit, not held.
    let not_held = Options::from(BoneLengths::Off);
    let mut sse = [0f64; FIGURES];
    let mut frames = 0usize;
    for (ti, t) in takes.iter().enumerate() {
        let start = if ti == 0 { seg_end } else { 0 };
        // `target`'s estimates of the take, corrected by `cal` and held to its lengths.
        let run = |target: Target, cal: Option<&Calibration>, opts: Options| {
            let p = match target {
                Target::Model => Predictor::leaves(model, cal),
                Target::Global => Predictor::global(model, cal),
            };
            let lengths = cal.and_then(|c| c.bone_lengths(model));
            estimate_take(model, t, &p, opts, lengths, false)
        };
        let (mine, global) = (Target::Model, Target::Global);
        // In PerformerFigures' order.
        let est = [
            run(mine, None, served),
            run(mine, Some(&cals[0]), served),
            run(mine, Some(&cals[1]), served),
            run(global, None, not_held),
            run(global, Some(&cals[2]), alone),
            run(global, Some(&cals[3]), alone),
            run(mine, Some(&cals[0]), not_held),
            run(global, Some(&cals[2]), not_held),
            run(mine, Some(&cals[0]), alone),
            run(global, Some(&cals[2]), served),
        ];
        for fr in start..t.frames() {
            if !t.root_ok[fr] || t.frame_missing(fr).iter().any(|&x| x) {
                continue;
            }
            let pose = t.pose(fr);
            for (k, e) in est.iter().enumerate() {
                let out = &e.poses[fr * f..(fr + 1) * f];
                sse[k] += (0..m)
                    .filter(|&p| !given[p])
                    .map(|p| {
                        (0..3)
                            .map(|a| (pose[3 * p + a] as f64 - out[3 * p + a] as f64).powi(2))
                            .sum::<f64>()
                    })
                    .sum::<f64>();
            }
            frames += 1;
        }
    }
    (sse, frames)
}

#[cfg(test)]
mod calibration_tests {
    use super::*;
    use crate::model::performer::synthetic::take;
    use crate::model::{self, NoProgress, TrainConfig, TrainingSet};
    use crate::take::Take;

    #[test]
    fn a_performer_offset_from_the_training_set_is_corrected_by_the_segment() {
        let train: Vec<Take> = (0..3)
            .map(|i| take(&format!("1{i}_01"), 400, [0.0; 3], i as f32))
            .collect();
        let labels = model::default_marker_set(&train);
        let set = TrainingSet::build(&train, &labels).unwrap();
        let (m, _) = model::train(&set, &TrainConfig::default(), &NoProgress).unwrap();
        // Another performer: every marker 30 mm further forward and 20 mm higher.
        let other = m
            .normalise_take(&take("20_01", 400, [0.0, 30.0, 20.0], 7.0))
            .unwrap();
        let groups = vec![("20".to_string(), vec![&other])];
        let r = evaluate_calibrated(&m, &groups, 120, RIDGE).unwrap();
        let c = &r.overall;
        assert_eq!(c.calibration_frames, 120);
        assert_eq!(c.frames, 280);
        assert!(c.model_mm > 15.0, "the shift shows uncalibrated: {c:?}");
        assert!(c.model_offset_mm < 0.3 * c.model_mm, "{c:?}");
        assert!(c.model_calibrated_mm < 0.3 * c.model_mm, "{c:?}");
        // Too short a segment is an error that says so.
        let e = evaluate_calibrated(&m, &groups, 1000, RIDGE).unwrap_err();
        assert!(e.to_string().contains("of 1000 complete frames"), "{e}");
    }
}
