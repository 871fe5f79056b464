//! `mocapdb bench-estimate`: full-pose estimation throughput in-process.

use anyhow::{Context, Result};
use mocapdb::estimate;
use mocapdb::formats;
use mocapdb::model::artifact;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct BenchEstimateArgs {
    #[command(flatten)]
    pub import: crate::cli::ImportArgs,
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

/// Estimation throughput (frames/s) in-process, one thread and all threads: as served (over
/// time and held to each take's bone lengths), held each frame alone, and each frame alone not
/// held (the same run, alternating).
pub fn bench_estimate(args: BenchEstimateArgs) -> Result<()> {
    let model = artifact::load(&args.model)
        .with_context(|| format!("loading model {}", args.model.display()))?;
    let files = formats::collect_inputs(&args.input)?;
    let opts = args.import.options(Some(&model))?;
    let takes = mocapdb::import::load_all(&files, &opts)?
        .iter()
        .map(|i| Ok(model.normalise_take(&i.take)?))
        .collect::<Result<Vec<_>>>()?;
    let frames: usize = takes.iter().map(|t| t.frames()).sum();
    let served = estimate::Options::default();
    let variants = [
        served,
        served.with_time(estimate::Smoothing::Off),
        estimate::Options::from(estimate::BoneLengths::Off),
    ];
    // Median seconds per pass over the takes, per variant, the three interleaved.
    let run = |pool: &rayon::ThreadPool| -> [f64; 3] {
        let mut times = [Vec::new(), Vec::new(), Vec::new()];
        for _ in 0..args.repeat.max(1) {
            for (k, &opts) in variants.iter().enumerate() {
                let t0 = Instant::now();
                pool.install(|| {
                    for t in &takes {
                        std::hint::black_box(estimate::from_principal_opts(
                            &model,
                            t,
                            None::<&dyn estimate::Correction>,
                            opts,
                        ));
                    }
                });
                times[k].push(t0.elapsed().as_secs_f64());
            }
        }
        times.map(|mut v| {
            v.sort_by(|a, b| a.total_cmp(b));
            v[v.len() / 2]
        })
    };
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let all = rayon::ThreadPoolBuilder::new().build()?;
    let ([t1, t1_alone, t1_off], [tn, tn_alone, tn_off]) = (run(&one), run(&all));
    let report = serde_json::json!({
        "frames": frames,
        "leaves": model.tree.leaves.len(),
        "principal_markers": model.principal_markers.len(),
        "one_thread_frames_per_second": frames as f64 / t1,
        "all_threads": all.current_num_threads(),
        "all_threads_frames_per_second": frames as f64 / tn,
        "median_seconds_one_thread": t1,
        "median_seconds_all_threads": tn,
        "held_bones": model.rigid.bones.len(),
        "held_each_frame_alone_one_thread_frames_per_second": frames as f64 / t1_alone,
        "held_each_frame_alone_all_threads_frames_per_second": frames as f64 / tn_alone,
        "bone_lengths_off_one_thread_frames_per_second": frames as f64 / t1_off,
        "bone_lengths_off_all_threads_frames_per_second": frames as f64 / tn_off,
    });
    writeln!(
        std::io::stdout().lock(),
        "{}",
        serde_json::to_string_pretty(&report)?
    )?;
    Ok(())
}
