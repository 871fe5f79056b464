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
    seconds: f64,
}

pub fn eval(args: EvalArgs) -> Result<()> {
    let start = Instant::now();
    let model = artifact::load(&args.model)
        .with_context(|| format!("loading model {}", args.model.display()))?;
    let files = formats::collect_inputs(&args.input)?;
    anyhow::ensure!(!files.is_empty(), "no takes under {:?}", args.input);
    let takes = files
        .par_iter()
        .map(|p| {
            let take = formats::load(p)?;
            Ok(model.normalise_take(&take)?)
        })
        .collect::<Result<Vec<_>>>()?;
    let est = estimate::evaluate(&model, &takes);
    let report = EvalReport {
        frames: takes.iter().map(|t| t.frames()).sum(),
        takes: takes.len(),
        take_names: takes.iter().map(|t| t.name.clone()).collect(),
        estimate: est,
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
        println!("in {:.2} s", report.seconds);
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct BenchEstimateArgs {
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
    let takes = files
        .iter()
        .map(|p| Ok(model.normalise_take(&formats::load(p)?)?))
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
