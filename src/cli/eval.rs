//! `mocapdb eval`: how well a model estimates (and, with the codec, compresses) takes.

use anyhow::{Context, Result};
use mocapdb::estimate::{self, EstimateReport};
use mocapdb::formats;
use mocapdb::model::{self, artifact};
use rayon::prelude::*;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub import: super::ImportArgs,
    /// Model file written by `mocapdb train` (not with `--holdout-by performer`, which trains
    /// one per performer).
    #[arg(long, short, required_unless_present = "holdout_by")]
    pub model: Option<PathBuf>,
    /// Takes to evaluate (files or folders); use takes the model never saw for honest figures.
    #[arg(long, short, required = true, num_args = 1..)]
    pub input: Vec<PathBuf>,
    /// Calibrate each performer on the first N complete frames of their first take (by name)
    /// and report, on the remaining frames, the plain and calibrated model and global map.
    #[arg(long)]
    pub calibrate_frames: Option<usize>,
    /// Ridge strength of the calibration's slope (0: least squares; large: the mean offset).
    #[arg(long, default_value_t = mocapdb::calibration::RIDGE)]
    pub calibration_ridge: f64,
    /// `performer`: leave one performer out: for each performer of the input, train a model
    /// (with the training flags below) on the others and evaluate on them.
    #[arg(long, value_enum)]
    pub holdout_by: Option<HoldoutBy>,
    /// With `--holdout-by performer`: how each performer's model is trained (as `train`).
    #[command(flatten)]
    pub train: super::TrainOptions,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `--holdout-by`: what `mocapdb eval` leaves out in turn.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldoutBy {
    /// One performer at a time.
    Performer,
}

/// Takes grouped by performer (the one the source names, else from the name), groups and
/// takes in name order. `items`: (name, the source's performer, take).
pub(crate) fn by_performer<T>(
    items: Vec<(String, Option<String>, T)>,
    group_by: Option<&regex::Regex>,
) -> Result<Vec<(String, Vec<T>)>> {
    let mut groups: std::collections::BTreeMap<String, Vec<(String, T)>> = Default::default();
    for (name, source, t) in items {
        let p = mocapdb::calibration::performer(source.as_deref(), &name, group_by).with_context(|| {
            format!("take {name}: neither its file nor its name says the performer; give --group-by REGEX (its first group names the performer)")
        })?;
        groups.entry(p).or_default().push((name, t));
    }
    Ok(groups
        .into_iter()
        .map(|(p, mut v)| {
            v.sort_by(|a, b| a.0.cmp(&b.0));
            (p, v.into_iter().map(|(_, t)| t).collect())
        })
        .collect())
}

/// One performer held out (`--holdout-by performer`).
#[derive(serde::Serialize)]
struct HeldOut {
    performer: String,
    takes: usize,
    training_takes: usize,
    leaves: usize,
    principal_markers: Vec<String>,
    /// The shrinkage the performer's model chose (or was given).
    shrinkage: model::Shrinkage,
    estimate: EstimateReport,
    calibrated: Option<mocapdb::calibration::PerformerFigures>,
}

#[derive(serde::Serialize)]
struct HoldoutReport {
    holdout_by: &'static str,
    performers: Vec<HeldOut>,
    /// Frame-weighted over the performers: model and global map (plain), and with calibration.
    overall_model_mm: f64,
    overall_global_mm: f64,
    overall_calibrated: Option<mocapdb::calibration::PerformerFigures>,
    seconds: f64,
}

fn holdout_by_performer(args: &EvalArgs, group_by: Option<&regex::Regex>) -> Result<()> {
    let mut stdout = std::io::stdout().lock();
    let start = Instant::now();
    let files = formats::collect_inputs(&args.input)?;
    anyhow::ensure!(!files.is_empty(), "no takes under {:?}", args.input);
    let opts = args.import.options(None)?;
    let takes: Vec<_> = mocapdb::import::load_all(&files, &opts)?
        .into_iter()
        .map(|i| (i.take.name.clone(), i.info.performer, i.take))
        .collect();
    let groups = by_performer(takes, group_by)?;
    anyhow::ensure!(
        groups.len() >= 2,
        "leave-one-performer-out needs at least 2 performers, found {}",
        groups.len()
    );
    let mut performers = Vec::new();
    let (mut sse_m, mut sse_g, mut frames) = (0f64, 0f64, 0usize);
    let mut cal_rows = Vec::new();
    for (i, (p, held)) in groups.iter().enumerate() {
        let others = || groups.iter().enumerate().filter(|(j, _)| *j != i);
        let train_takes: Vec<_> = others().flat_map(|(_, (_, v))| v.iter().cloned()).collect();
        // The folds of the model's own cross-validation follow the same performers.
        let train_performers = others()
            .flat_map(|(_, (q, v))| std::iter::repeat_n(Some(q.clone()), v.len()))
            .collect();
        let labels = model::default_marker_set(&train_takes);
        let set =
            model::TrainingSet::build(&train_takes, &labels)?.with_performers(train_performers);
        let cfg = args.train.config()?;
        let (m, _) = model::train(&set, &cfg, &model::NoProgress)?;
        let normalised = held
            .iter()
            .map(|t| Ok(m.normalise_take(t)?))
            .collect::<Result<Vec<_>>>()?;
        let est = estimate::evaluate(&m, &normalised);
        let calibrated = match args.calibrate_frames {
            Some(n) => {
                let refs: Vec<&mocapdb::model::NormalisedTake> = normalised.iter().collect();
                let r = mocapdb::calibration::evaluate_calibrated(
                    &m,
                    &[(p.clone(), refs)],
                    n,
                    args.calibration_ridge,
                )?;
                r.performers.into_iter().next()
            }
            None => None,
        };
        if !args.json {
            match &calibrated {
                Some(c) => writeln!(stdout,
                    "performer {p}: {} takes, {} frames after {} calibration frames: model {:.1} mm (calibrated {:.1}, offset only {:.1}, affine without bone lengths {:.1}) | global map {:.1} mm (calibrated the same way {:.1}, offset only {:.1}, affine without bone lengths {:.1})",
                    held.len(), c.frames, c.calibration_frames, c.model_mm, c.model_calibrated_mm, c.model_offset_mm, c.model_calibrated_without_bone_lengths_mm, c.global_mm, c.global_calibrated_mm, c.global_offset_mm, c.global_calibrated_without_bone_lengths_mm
                )?,
                None => writeln!(stdout,
                    "performer {p}: {} takes, {} frames: model {:.1} mm (without bone lengths {:.1}) | global map {:.1} mm ({:.2}x; held to the same bone lengths {:.1}) | nearest pose {:.1} mm",
                    held.len(), est.frames, est.rms_mm, est.rms_without_bone_lengths_mm, est.baseline_global_linear_rms_mm,
                    est.rms_mm / est.baseline_global_linear_rms_mm.max(1e-9), est.baseline_global_linear_bone_lengths_rms_mm, est.baseline_nearest_neighbor_rms_mm
                )?,
            }
        }
        sse_m += est.rms_mm.powi(2) * est.frames as f64;
        sse_g += est.baseline_global_linear_rms_mm.powi(2) * est.frames as f64;
        frames += est.frames;
        if let Some(c) = &calibrated {
            cal_rows.push(c.clone());
        }
        performers.push(HeldOut {
            performer: p.clone(),
            takes: held.len(),
            training_takes: train_takes.len(),
            leaves: m.tree.leaves.len(),
            principal_markers: m.principal_labels(),
            shrinkage: m.shrinkage,
            estimate: est,
            calibrated,
        });
    }
    let overall_calibrated = (!cal_rows.is_empty()).then(|| {
        let n: usize = cal_rows.iter().map(|c| c.frames).sum();
        let w = |f: &dyn Fn(&mocapdb::calibration::PerformerFigures) -> f64| {
            (cal_rows
                .iter()
                .map(|c| f(c).powi(2) * c.frames as f64)
                .sum::<f64>()
                / n.max(1) as f64)
                .sqrt()
        };
        mocapdb::calibration::PerformerFigures {
            performer: "all".into(),
            calibration_take: String::new(),
            calibration_frames: cal_rows.iter().map(|c| c.calibration_frames).sum(),
            frames: n,
            model_mm: w(&|c| c.model_mm),
            model_calibrated_mm: w(&|c| c.model_calibrated_mm),
            model_offset_mm: w(&|c| c.model_offset_mm),
            global_mm: w(&|c| c.global_mm),
            global_calibrated_mm: w(&|c| c.global_calibrated_mm),
            global_offset_mm: w(&|c| c.global_offset_mm),
            model_calibrated_without_bone_lengths_mm: w(&|c| {
                c.model_calibrated_without_bone_lengths_mm
            }),
            global_calibrated_without_bone_lengths_mm: w(&|c| {
                c.global_calibrated_without_bone_lengths_mm
            }),
            model_calibrated_each_frame_alone_mm: w(&|c| c.model_calibrated_each_frame_alone_mm),
            global_calibrated_over_time_mm: w(&|c| c.global_calibrated_over_time_mm),
        }
    });
    let report = HoldoutReport {
        holdout_by: "performer",
        overall_model_mm: (sse_m / frames.max(1) as f64).sqrt(),
        overall_global_mm: (sse_g / frames.max(1) as f64).sqrt(),
        performers,
        overall_calibrated,
        seconds: start.elapsed().as_secs_f64(),
    };
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        writeln!(stdout,
            "leave one performer out, {} performers, {frames} frames: model {:.2} mm, global map {:.2} mm ({:.2}x)",
            report.performers.len(),
            report.overall_model_mm,
            report.overall_global_mm,
            report.overall_model_mm / report.overall_global_mm.max(1e-9)
        )?;
        if let Some(c) = &report.overall_calibrated {
            writeln!(stdout,
                "  calibrated ({} frames): model {:.2} mm = {:.2}x the plain global map, {:.2}x the calibrated one; offset only {:.2} mm; global calibrated {:.2} mm, offset only {:.2} mm",
                c.frames, c.model_calibrated_mm, c.model_calibrated_mm / c.global_mm.max(1e-9), c.model_calibrated_mm / c.global_calibrated_mm.max(1e-9), c.model_offset_mm, c.global_calibrated_mm, c.global_offset_mm
            )?;
        }
        writeln!(stdout, "in {:.1} s", report.seconds)?;
    }
    Ok(())
}

#[derive(serde::Serialize)]
struct EvalReport {
    frames: usize,
    takes: usize,
    take_names: Vec<String>,
    estimate: EstimateReport,
    compression: CompressionReport,
    /// With `--calibrate-frames`: per performer and overall, on the frames after each
    /// performer's calibration segment.
    calibrated: Option<mocapdb::calibration::CalibratedReport>,
    seconds: f64,
}

/// §5.1 on the evaluated takes, summed over them.
#[derive(serde::Serialize)]
struct CompressionReport {
    tolerance_mm: f64,
    /// Raw f32 positions over the per-frame streams.
    ratio: f64,
    /// Raw f32 positions over the streams plus the model file (without the reference poses it
    /// keeps for the nearest-neighbour baseline, which decoding does not need).
    ratio_with_model: f64,
    rms_mm: f64,
    max_frame_rms_mm: f64,
    /// Bytes of the streams.
    bytes: usize,
    model_bytes: usize,
    raw_f32_bytes: usize,
    /// Raw values (N·f) over the paper's count C·f·k + N·k.
    paper_count_ratio: f64,
    /// Positions quantised so every marker is within ε, deltas per channel, zstd -19.
    baseline_quantized_delta_zstd_ratio: f64,
    escapes: usize,
    encode_frames_per_second: f64,
    decode_frames_per_second: f64,
}

fn compression(
    model: &mocapdb::model::Model,
    takes: &[mocapdb::take::Take],
) -> Result<CompressionReport> {
    use mocapdb::codec;
    let eps = model.params.tolerance_mm;
    let results = takes
        .par_iter()
        .map(|t| {
            let enc = codec::encode(model, t, &codec::EncodeOptions::default())?;
            let base = codec::baseline_quantized_delta_zstd(t, &model.labels, eps);
            Ok((enc.stats, base))
        })
        .collect::<Result<Vec<_>>>()?;
    let (mut bytes, mut raw, mut base_bytes, mut present, mut sse) =
        (0usize, 0usize, 0usize, 0usize, 0f64);
    let (mut max, mut escapes, mut frames, mut enc_s, mut dec_s) =
        (0f64, 0usize, 0usize, 0f64, 0f64);
    let model_bytes = {
        let mut m = model.clone();
        m.reference_poses = Vec::new();
        mocapdb::model::artifact::to_bytes(&m).len()
    };
    for (st, b) in &results {
        bytes += st.bytes.total;
        raw += st.raw_f32_bytes;
        base_bytes += b.bytes;
        present += st.present_samples;
        sse += st.rms_mm.powi(2) * st.present_samples as f64;
        max = max.max(st.max_frame_rms_mm);
        escapes += st.escapes.residual_frames + st.escapes.raw_frames;
        frames += st.frames;
        enc_s += st.encode_seconds;
        dec_s += st.decode_seconds;
    }
    let f = model.features() as f64;
    Ok(CompressionReport {
        tolerance_mm: eps,
        ratio: raw as f64 / bytes.max(1) as f64,
        ratio_with_model: raw as f64 / (bytes + model_bytes).max(1) as f64,
        rms_mm: (sse / present.max(1) as f64).sqrt(),
        max_frame_rms_mm: max,
        bytes,
        model_bytes,
        raw_f32_bytes: raw,
        paper_count_ratio: frames as f64 * f / codec::paper_count(model, frames).max(1) as f64,
        baseline_quantized_delta_zstd_ratio: raw as f64 / base_bytes.max(1) as f64,
        escapes,
        encode_frames_per_second: frames as f64 / enc_s.max(1e-9),
        decode_frames_per_second: frames as f64 / dec_s.max(1e-9),
    })
}

pub fn eval(args: EvalArgs) -> Result<()> {
    let group_by = args.train.group_by()?;
    if args.holdout_by.is_some() {
        return holdout_by_performer(&args, group_by.as_ref());
    }
    let start = Instant::now();
    let model_path = args.model.as_ref().context("--model")?;
    let model = artifact::load(model_path)
        .with_context(|| format!("loading model {}", model_path.display()))?;
    let files = formats::collect_inputs(&args.input)?;
    anyhow::ensure!(!files.is_empty(), "no takes under {:?}", args.input);
    let opts = args.import.options(Some(&model))?;
    let imported = mocapdb::import::load_all(&files, &opts)?;
    let sources: Vec<_> = imported.iter().map(|i| i.info.performer.clone()).collect();
    let raw: Vec<_> = imported.into_iter().map(|i| i.take).collect();
    let takes = raw
        .iter()
        .map(|t| Ok(model.normalise_take(t)?))
        .collect::<Result<Vec<_>>>()?;
    let est = estimate::evaluate(&model, &takes);
    let comp = compression(&model, &raw)?;
    let calibrated = match args.calibrate_frames {
        Some(n) => {
            let items: Vec<_> = takes
                .iter()
                .zip(&sources)
                .map(|(t, p)| (t.name.clone(), p.clone(), t))
                .collect();
            let groups = by_performer(items, group_by.as_ref())?;
            Some(mocapdb::calibration::evaluate_calibrated(
                &model,
                &groups,
                n,
                args.calibration_ridge,
            )?)
        }
        None => None,
    };
    let report = EvalReport {
        frames: takes.iter().map(|t| t.frames()).sum(),
        takes: takes.len(),
        take_names: takes.iter().map(|t| t.name.clone()).collect(),
        estimate: est,
        compression: comp,
        calibrated,
        seconds: start.elapsed().as_secs_f64(),
    };
    let mut stdout = std::io::stdout().lock();
    if args.json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        let e = &report.estimate;
        writeln!(
            stdout,
            "{} takes, {} frames ({} evaluated, {} with missing markers skipped)",
            report.takes, report.frames, e.frames, e.skipped_frames
        )?;
        writeln!(stdout,
            "full pose from {} principal markers: {:.2} mm RMS per other marker (p95 frame {:.2} mm), held to {} bone lengths (each frame alone: {:.2} mm)",
            model.principal_markers.len(),
            e.rms_mm,
            e.p95_frame_rms_mm,
            e.held_bones,
            e.rms_without_bone_lengths_mm
        )?;
        writeln!(stdout,
            "  baselines on the same frames: one global linear map {:.2} mm (held to the same bone lengths {:.2} mm), nearest training pose {:.2} mm ({} reference poses)",
            e.baseline_global_linear_rms_mm, e.baseline_global_linear_bone_lengths_rms_mm, e.baseline_nearest_neighbor_rms_mm, e.reference_frames
        )?;
        let mut worst: Vec<_> = e.per_marker_rms_mm.iter().collect();
        worst.sort_by(|a, b| b.1.total_cmp(a.1));
        let shown: Vec<String> = worst
            .iter()
            .take(5)
            .map(|(l, v)| format!("{l} {v:.1}"))
            .collect();
        writeln!(stdout, "  worst markers (mm): {}", shown.join(", "))?;
        let c = &report.compression;
        writeln!(stdout,
            "compression at ε = {} mm: {:.1}:1 per-frame stream ({:.2}:1 with the model), max frame {:.2} mm, RMS {:.2} mm; quantised-delta-zstd baseline {:.1}:1",
            c.tolerance_mm, c.ratio, c.ratio_with_model, c.max_frame_rms_mm, c.rms_mm, c.baseline_quantized_delta_zstd_ratio
        )?;
        if let Some(r) = &report.calibrated {
            let c = &r.overall;
            writeln!(stdout,
                "calibrated on the first {} frames of each performer's first take ({} performers; {} frames after): model {:.2} mm (offset only {:.2}) against {:.2} plain | global map {:.2} calibrated (offset only {:.2}) against {:.2} plain",
                r.calibrate_frames, r.performers.len(), c.frames, c.model_calibrated_mm, c.model_offset_mm, c.model_mm, c.global_calibrated_mm, c.global_offset_mm, c.global_mm
            )?;
        }
        writeln!(stdout, "in {:.2} s", report.seconds)?;
    }
    Ok(())
}
