//! `mocapdb eval`: how well a model estimates (and, with the codec, compresses) takes.

use anyhow::{Context, Result};
use mocapdb::estimate::{self, EstimateReport};
use mocapdb::formats;
use mocapdb::model::artifact;
use rayon::prelude::*;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub import: super::ImportArgs,
    /// Model file written by `mocapdb train`.
    #[arg(long, short)]
    pub model: PathBuf,
    /// Takes to evaluate (files or folders); use takes the model never saw for honest figures.
    #[arg(long, short, required = true, num_args = 1..)]
    pub input: Vec<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(serde::Serialize)]
struct EvalReport {
    frames: usize,
    takes: usize,
    take_names: Vec<String>,
    estimate: EstimateReport,
    compression: CompressionReport,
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
        base_bytes += b.bytes + b.mask_bytes;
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
    let start = Instant::now();
    let model = artifact::load(&args.model)
        .with_context(|| format!("loading model {}", args.model.display()))?;
    let files = formats::collect_inputs(&args.input)?;
    anyhow::ensure!(!files.is_empty(), "no takes under {:?}", args.input);
    let opts = args.import.options(Some(&model))?;
    let raw: Vec<_> = mocapdb::import::load_all(&files, &opts)?
        .into_iter()
        .map(|i| i.take)
        .collect();
    let takes = raw
        .iter()
        .map(|t| Ok(model.normalise_take(t)?))
        .collect::<Result<Vec<_>>>()?;
    let est = estimate::evaluate(&model, &takes);
    let comp = compression(&model, &raw)?;
    let report = EvalReport {
        frames: takes.iter().map(|t| t.frames()).sum(),
        takes: takes.len(),
        take_names: takes.iter().map(|t| t.name.clone()).collect(),
        estimate: est,
        compression: comp,
        seconds: start.elapsed().as_secs_f64(),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let e = &report.estimate;
        println!(
            "{} takes, {} frames ({} evaluated, {} with missing markers skipped)",
            report.takes, report.frames, e.frames, e.skipped_frames
        );
        println!(
            "full pose from {} principal markers: {:.2} mm RMS per other marker (p95 frame {:.2} mm)",
            model.principal_markers.len(),
            e.rms_mm,
            e.p95_frame_rms_mm
        );
        println!(
            "  baselines on the same frames: one global linear map {:.2} mm, nearest training pose {:.2} mm ({} reference poses)",
            e.baseline_global_linear_rms_mm, e.baseline_nearest_neighbor_rms_mm, e.reference_frames
        );
        let mut worst: Vec<_> = e.per_marker_rms_mm.iter().collect();
        worst.sort_by(|a, b| b.1.total_cmp(a.1));
        let shown: Vec<String> = worst
            .iter()
            .take(5)
            .map(|(l, v)| format!("{l} {v:.1}"))
            .collect();
        println!("  worst markers (mm): {}", shown.join(", "));
        let c = &report.compression;
        println!(
            "compression at ε = {} mm: {:.1}:1 per-frame stream ({:.2}:1 with the model), max frame {:.2} mm, RMS {:.2} mm; quantised-delta-zstd baseline {:.1}:1",
            c.tolerance_mm, c.ratio, c.ratio_with_model, c.max_frame_rms_mm, c.rms_mm, c.baseline_quantized_delta_zstd_ratio
        );
        println!("in {:.2} s", report.seconds);
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct BenchEstimateArgs {
    #[command(flatten)]
    pub import: super::ImportArgs,
    /// Model file written by `mocapdb train`.
    #[arg(long, short)]
    pub model: PathBuf,
    /// Takes whose frames are estimated (files or folders).
    #[arg(long, short, required = true, num_args = 1..)]
    pub input: Vec<PathBuf>,
    /// Timed repetitions per thread setting; the median is reported.
    #[arg(long, default_value_t = 5)]
    pub repeat: usize,
}

/// Estimation throughput (frames/s) in-process, one thread and all threads.
pub fn bench_estimate(args: BenchEstimateArgs) -> Result<()> {
    let model = artifact::load(&args.model)
        .with_context(|| format!("loading model {}", args.model.display()))?;
    let files = formats::collect_inputs(&args.input)?;
    let opts = args.import.options(Some(&model))?;
    let takes = files
        .iter()
        .map(|p| Ok(model.normalise_take(&mocapdb::import::load(p, &opts)?.take)?))
        .collect::<Result<Vec<_>>>()?;
    let frames: usize = takes.iter().map(|t| t.frames()).sum();
    let run = |pool: &rayon::ThreadPool| -> f64 {
        let mut times: Vec<f64> = (0..args.repeat.max(1))
            .map(|_| {
                let t0 = Instant::now();
                pool.install(|| {
                    for t in &takes {
                        std::hint::black_box(estimate::from_principal(&model, t));
                    }
                });
                t0.elapsed().as_secs_f64()
            })
            .collect();
        times.sort_by(|a, b| a.total_cmp(b));
        times[times.len() / 2]
    };
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let all = rayon::ThreadPoolBuilder::new().build()?;
    let (t1, tn) = (run(&one), run(&all));
    let report = serde_json::json!({
        "frames": frames,
        "leaves": model.tree.leaves.len(),
        "principal_markers": model.principal_markers.len(),
        "one_thread_frames_per_second": frames as f64 / t1,
        "all_threads": all.current_num_threads(),
        "all_threads_frames_per_second": frames as f64 / tn,
        "median_seconds_one_thread": t1,
        "median_seconds_all_threads": tn,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
