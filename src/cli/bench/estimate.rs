//! `mocapdb bench-estimate`: full-pose estimation throughput in-process.

use anyhow::{Context, Result};
use mocapdb::estimate;
use mocapdb::formats;
use mocapdb::model::artifact;
use mocapdb::model::descent::Descent;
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
/// time and held to each take's bone lengths), held each frame alone, over time not held, and
/// each frame alone not held (the same run, alternating; each ratio against the last).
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
    let off = estimate::Options::from(estimate::BoneLengths::Off);
    let variants = [
        ("served", served),
        (
            "held_each_frame_alone",
            served.with_time(estimate::Smoothing::Off),
        ),
        (
            "over_time_not_held",
            off.with_time(estimate::Smoothing::Time),
        ),
        ("bone_lengths_off", off),
    ];
    // Median wall and CPU seconds (every thread of the process) per pass over the takes, per
    // variant, the four interleaved. On a machine shared with other work the CPU seconds are
    // what the passes cost; the wall time also counts the waits of a pass whose other thread
    // was descheduled.
    let run = |pool: &rayon::ThreadPool| -> Result<[(f64, f64); 4]> {
        let mut times = [(); 4].map(|_| (Vec::new(), Vec::new()));
        for _ in 0..args.repeat.max(1) {
            for (k, (_, opts)) in variants.iter().enumerate() {
                let (t0, c0) = (Instant::now(), process_cpu_seconds()?);
                pool.install(|| {
                    for t in &takes {
                        std::hint::black_box(estimate::from_principal_opts(
                            &model,
                            t,
                            None::<&dyn estimate::Correction>,
                            *opts,
                        ));
                    }
                });
                times[k].0.push(t0.elapsed().as_secs_f64());
                times[k].1.push(process_cpu_seconds()? - c0);
            }
        }
        let median = |mut v: Vec<f64>| {
            v.sort_by(|a, b| a.total_cmp(b));
            v[v.len() / 2]
        };
        Ok(times.map(|(w, c)| (median(w), median(c))))
    };
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let all = rayon::ThreadPoolBuilder::new().build()?;
    let (t1, tn) = (run(&one)?, run(&all)?);
    let mut report = serde_json::json!({
        "frames": frames,
        "leaves": model.tree.leaves.len(),
        "principal_markers": model.principal_markers.len(),
        "held_bones": model.rigid.bones.len(),
        "all_threads": all.current_num_threads(),
        "one_thread_frames_per_second": frames as f64 / t1[0].0,
        "all_threads_frames_per_second": frames as f64 / tn[0].0,
        "median_seconds_one_thread": t1[0].0,
        "median_seconds_all_threads": tn[0].0,
    });
    let fps = |t: f64| frames as f64 / t;
    for (k, (name, _)) in variants.iter().enumerate() {
        report[format!("{name}_one_thread_frames_per_second")] = fps(t1[k].0).into();
        report[format!("{name}_all_threads_frames_per_second")] = fps(tn[k].0).into();
        report[format!("{name}_frames_per_cpu_second_all_threads")] = fps(tn[k].1).into();
        // Against each frame alone not held, in the same run.
        report[format!("{name}_over_off_one_thread")] = (t1[3].0 / t1[k].0).into();
        report[format!("{name}_over_off_all_threads")] = (tn[3].0 / tn[k].0).into();
        report[format!("{name}_over_off_cpu_all_threads")] = (tn[3].1 / tn[k].1).into();
    }
    classification(&model, &takes, args.repeat.max(1), &mut report);
    writeln!(
        std::io::stdout().lock(),
        "{}",
        serde_json::to_string_pretty(&report)?
    )?;
    Ok(())
}

/// The tree's classification alone, one thread: every classifiable frame by
/// `Tree::classify` and by a [`Descent`] per take (the estimates' way), alternating, median
/// frames/s of each; the levels the descents computed of those the frames' paths hold. Both
/// must give the same leaves (checked).
fn classification(
    model: &mocapdb::model::Model,
    takes: &[mocapdb::model::NormalisedTake],
    repeat: usize,
    report: &mut serde_json::Value,
) {
    let rows: Vec<Vec<Vec<f32>>> = takes
        .iter()
        .map(|t| {
            (0..t.frames())
                .filter(|&fr| model.classifiable(t, fr))
                .map(|fr| {
                    let mut s = Vec::new();
                    model.principal_of(t.pose(fr), &mut s);
                    s
                })
                .collect()
        })
        .collect();
    let frames: usize = rows.iter().map(Vec::len).sum();
    let tree = &model.tree;
    let levels: usize = rows.iter().flatten().map(|s| tree.path(s).len() - 1).sum();
    let (mut each, mut descended) = (Vec::new(), Vec::new());
    let mut computed = 0u64;
    for _ in 0..repeat {
        let t0 = Instant::now();
        let a: Vec<u32> = rows.iter().flatten().map(|s| tree.classify(s)).collect();
        each.push(t0.elapsed().as_secs_f64());
        let t0 = Instant::now();
        let mut b = Vec::with_capacity(frames);
        computed = 0;
        for take in &rows {
            let mut d = Descent::new(tree);
            b.extend(take.iter().map(|s| d.classify(s)));
            computed += d.splits_computed();
        }
        descended.push(t0.elapsed().as_secs_f64());
        assert_eq!(b, a, "the descent's leaves are the tree's");
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    let (each, descended) = (median(each), median(descended));
    report["classify_each_frame_frames_per_second"] = (frames as f64 / each).into();
    report["classify_descent_frames_per_second"] = (frames as f64 / descended).into();
    report["classify_descent_over_each_frame"] = (each / descended).into();
    report["classify_levels_computed_share"] = (computed as f64 / levels.max(1) as f64).into();
}

/// CPU seconds every thread of this process has run so far (`/proc/self/task/*/schedstat`,
/// nanoseconds on a CPU).
fn process_cpu_seconds() -> Result<f64> {
    let mut ns = 0u64;
    for task in std::fs::read_dir("/proc/self/task")? {
        let path = task?.path().join("schedstat");
        // A thread may end between the listing and the read.
        if let Ok(text) = std::fs::read_to_string(&path) {
            ns += text
                .split_whitespace()
                .next()
                .and_then(|v| v.parse::<u64>().ok())
                .with_context(|| format!("reading {}", path.display()))?;
        }
    }
    Ok(ns as f64 * 1e-9)
}
