//! The `mocapdb` command line. Parses arguments and calls the library; nothing else.

mod cli;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use mocapdb::formats;
use mocapdb::model::tree::LeafCause;
use mocapdb::model::{self, artifact, Progress, TrainReport};
use std::io::IsTerminal;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "mocapdb",
    version,
    about = "Human motion-capture database: principal markers, a hierarchical piecewise-linear pose model, compression and search"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train a model (principal markers + hierarchical piecewise-linear model) on takes.
    Train(TrainArgs),
    /// Compress a take with a model, within the model's error tolerance on every frame.
    Compress(cli::codec::CompressArgs),
    /// Decompress a take into a C3D file (world coordinates, the model's labels).
    Decompress(cli::codec::DecompressArgs),
    /// Classify takes, build their cluster transition signatures and index them in a store.
    Index(cli::index::IndexArgs),
    /// Find the k nearest subsequences to a query take in an index.
    Search(cli::index::SearchArgs),
    /// Retrieval quality and latency of the index against a subsequence-DTW baseline.
    BenchSearch(cli::bench::BenchSearchArgs),
    /// Evaluate full-pose estimation from principal markers on takes, against baselines.
    Eval(cli::eval::EvalArgs),
    /// Time full-pose estimation from principal markers (frames/s, one thread and all).
    BenchEstimate(cli::bench::estimate::BenchEstimateArgs),
    /// Run the HTTP/JSON service (trains and ingests the bundled sample on first start).
    Serve(cli::serve::ServeArgs),
    /// Train a new model generation on the takes a store holds, re-encode every take into it,
    /// and switch to it (the service must be stopped; it does the same as a job).
    Retrain(cli::retrain::RetrainArgs),
    /// A store's model generations: list them, roll back to the previous one.
    #[command(subcommand)]
    Model(cli::retrain::ModelCommand),
    /// Exit 0 when the service at --addr answers /healthz (for container health checks).
    Healthcheck(cli::serve::HealthcheckArgs),
    /// Print what a model file holds.
    Inspect {
        /// Model file written by `mocapdb train`.
        model: PathBuf,
        #[arg(long)]
        json: bool,
    },
}

#[derive(clap::Args)]
struct TrainArgs {
    /// C3D, BVH or AMC files, or folders searched recursively.
    #[arg(long, short, required = true, num_args = 1..)]
    input: Vec<PathBuf>,
    /// Where to write the model.
    #[arg(long, short)]
    out: PathBuf,
    #[command(flatten)]
    train: cli::TrainOptions,
    /// Markers to model, comma-separated; default: the 41 CMU markers when present, else all.
    #[arg(long)]
    markers: Option<String>,
    /// Benchmarking: before training, grow the input to at least this many frames with
    /// time-scaled (0.8-1.25x), mirrored and jittered (±2 mm) copies of the takes.
    #[arg(long)]
    augment_to: Option<usize>,
    /// Print one JSON object instead of the text report.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    import: cli::ImportArgs,
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train(args) => train(args),
        Command::Inspect { model, json } => inspect(model, json),
        Command::Eval(args) => cli::eval::eval(args),
        Command::Compress(args) => cli::codec::compress(args),
        Command::Decompress(args) => cli::codec::decompress(args),
        Command::Index(args) => cli::index::index(args),
        Command::Search(args) => cli::index::search(args),
        Command::BenchSearch(args) => cli::bench::bench_search(args),
        Command::Serve(args) => cli::serve::serve(args),
        Command::Healthcheck(args) => cli::serve::healthcheck(args),
        Command::Retrain(args) => cli::retrain::retrain(args),
        Command::Model(cmd) => cli::retrain::model(cmd),
        Command::BenchEstimate(args) => cli::bench::estimate::bench_estimate(args),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

struct Bar(Option<ProgressBar>);

impl Bar {
    fn new() -> Bar {
        if !std::io::stderr().is_terminal() {
            return Bar(None);
        }
        let pb = ProgressBar::new(0);
        pb.set_style(
            ProgressStyle::with_template("{msg:32} [{bar:40}] {pos}/{len} frames {elapsed}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        Bar(Some(pb))
    }
}

impl Progress for Bar {
    fn stage(&self, name: &str, total: u64) {
        if let Some(pb) = &self.0 {
            pb.set_message(name.to_string());
            pb.set_length(total);
            pb.set_position(0);
        }
    }
    fn advance(&self, frames: u64) {
        if let Some(pb) = &self.0 {
            pb.inc(frames);
        }
    }
}

fn split_list(s: &str) -> Vec<String> {
    s.split(',')
        .map(|x| x.trim().to_string())
        .filter(|x| !x.is_empty())
        .collect()
}

fn train(args: TrainArgs) -> Result<()> {
    let files = formats::collect_inputs(&args.input)?;
    if files.is_empty() {
        bail!("no .c3d, .bvh or .amc files under {:?}", args.input);
    }
    let opts = args.import.options(None)?;
    let imported = mocapdb::import::load_all(&files, &opts)?;
    let imports = import_summary(&imported);
    let mut takes: Vec<_> = imported.into_iter().map(|i| i.take).collect();
    let marker_profile = match &opts.profile {
        mocapdb::profile::ProfileChoice::Markers(mp) => Some(mp),
        _ => None,
    };
    if let Some(frames) = args.augment_to {
        let body = marker_profile.and_then(|mp| takes.first().map(|t| mp.body(&t.labels)));
        takes =
            mocapdb::augment::to_frames_with(&takes, frames, 2.0, args.train.seed, body.as_ref());
    }
    let labels = match &args.markers {
        Some(list) => split_list(list),
        None => {
            let (labels, sparse) = model::default_markers_with(&takes, marker_profile);
            for (l, frac) in sparse {
                eprintln!(
                    "marker {l} left out: missing in {:.0}% of the frames (name it in --markers to keep it)",
                    100.0 * frac
                );
            }
            labels
        }
    };
    let set = match &opts.profile {
        mocapdb::profile::ProfileChoice::Markers(mp) => {
            model::TrainingSet::build_with(&takes, &labels, mp.body(&labels))?
        }
        _ => model::TrainingSet::build(&takes, &labels)?,
    };
    let cfg = args.train.config()?;
    let bar = Bar::new();
    let (model, report) = model::train(&set, &cfg, &bar)?;
    if let Some(pb) = &bar.0 {
        pb.finish_and_clear();
    }
    artifact::save(&model, &args.out)?;
    if args.json {
        let mut v = serde_json::to_value(&report)?;
        v["peak_rss_mb"] = serde_json::json!(peak_rss_mb());
        v["threads"] = serde_json::json!(rayon::current_num_threads());
        v["profile"] = serde_json::json!(model.profile.name);
        v["imports"] = serde_json::to_value(&imports)?;
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        for g in &imports {
            println!(
                "read {} {} file(s): unit {} ({}), profile {}{}",
                g.files,
                g.format,
                g.unit,
                g.reason,
                g.profile,
                if g.lacking.is_empty() {
                    String::new()
                } else {
                    format!(", lacking {}", g.lacking.join(" "))
                }
            );
        }
        println!("model profile: {}", model.profile.name);
        print_report(&report, &args.out);
    }
    Ok(())
}

/// Files read alike (format, unit, profile), counted; the reason of the first of each group.
#[derive(serde::Serialize)]
struct ImportGroup {
    format: String,
    unit: String,
    decided_by: String,
    reason: String,
    profile: String,
    canonical: bool,
    lacking: Vec<String>,
    files: usize,
}

fn import_summary(imported: &[mocapdb::import::Imported]) -> Vec<ImportGroup> {
    let mut groups: Vec<ImportGroup> = Vec::new();
    for i in imported {
        let info = &i.info;
        let unit = info
            .unit
            .as_ref()
            .map_or("mm".to_string(), |u| u.unit.name().to_string());
        let decided_by = info
            .unit
            .as_ref()
            .map_or("file".to_string(), |u| u.decided_by.clone());
        let profile = info
            .profile
            .clone()
            .unwrap_or_else(|| "none (labels kept)".into());
        match groups.iter_mut().find(|g| {
            g.format == info.format
                && g.unit == unit
                && g.profile == profile
                && g.lacking == info.lacking
        }) {
            Some(g) => g.files += 1,
            None => groups.push(ImportGroup {
                format: info.format.clone(),
                unit,
                decided_by,
                reason: info
                    .unit
                    .as_ref()
                    .map_or(String::new(), |u| u.reason.clone()),
                profile,
                canonical: info.canonical,
                lacking: info.lacking.clone(),
                files: 1,
            }),
        }
    }
    groups
}

/// Peak resident set size of this process (Linux `VmHWM`), in MiB.
fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn print_report(r: &TrainReport, out: &std::path::Path) {
    println!(
        "trained on {} frames from {} takes ({} frames with missing markers left out) in {:.2} s ({:.0} frames/s)",
        r.frames, r.takes, r.dropped_frames, r.seconds, r.frames_per_second
    );
    println!("markers ({}): {}", r.markers.len(), r.markers.join(" "));
    println!(
        "principal markers ({}, by {}): {}",
        r.principal_markers.len(),
        r.principal.chosen_by,
        r.principal_markers.join(" ")
    );
    if r.principal.chosen_by == "pfa" {
        println!(
            "  PCA: q = {} eigenvectors explain {:.1}% of pose variance; K = {} feature clusters",
            r.principal.pca_q,
            100.0 * r.principal.pca_variance,
            r.principal.clusters
        );
    }
    println!(
        "  one linear map from them explains {:.1}% of the variance ({:.1} mm RMS per marker)",
        100.0 * r.principal.linear_variance_explained,
        r.principal.linear_rms_mm
    );
    println!(
        "hierarchy: {} leaves, {} nodes, depth {}, d = {}, ε = {} mm, fuzzy margin {}",
        r.leaves, r.nodes, r.depth, r.dim, r.tolerance_mm, r.fuzzy_margin
    );
    println!(
        "  leaf PCA reconstruction: {:.2} mm RMS per marker; {:.1}% of frames within ε",
        r.train_rms_mm,
        100.0 * r.train_within_tolerance
    );
    if r.leaves_above_tolerance > 0 {
        let causes: Vec<String> = r
            .above_tolerance_by_cause
            .iter()
            .map(|a| {
                let why = match a.cause {
                    LeafCause::TooSmall => "too small to split",
                    LeafCause::MaxDepth => "at the depth limit",
                    LeafCause::NoSplit => "no usable split over the principal markers",
                    LeafCause::WithinTolerance => "within ε",
                };
                format!("{} {why} ({} frames)", a.leaves, a.frames)
            })
            .collect();
        println!(
            "  {} leaves hold frames above ε ({} training frames): {}",
            r.leaves_above_tolerance,
            r.frames_above_tolerance,
            causes.join("; ")
        );
    }
    println!(
        "  full pose from principal markers: {:.2} mm RMS per marker (training frames)",
        r.train_estimate_rms_mm
    );
    println!("leaf-map shrinkage: {:?}", r.shrinkage);
    let by = match r.cv_folds_by {
        Some(model::CvFolds::Performer) => "by performer",
        _ => "by take",
    };
    for p in &r.cv {
        let name = p.tau.map_or("global".to_string(), |t| format!("tau {t}"));
        println!("  held-out ({by}) estimate {name:>12}: {:.2} mm", p.rms_mm);
    }
    println!("model written to {}", out.display());
}

fn inspect(path: PathBuf, json: bool) -> Result<()> {
    let m = artifact::load(&path).with_context(|| format!("loading {}", path.display()))?;
    let summary = serde_json::json!({
        "markers": m.labels,
        "principal_markers": m.principal_labels(),
        "leaves": m.tree.leaves.len(),
        "depth": m.tree.depth(),
        "tolerance_mm": m.params.tolerance_mm,
        "dim": m.tree.dim,
        "shrinkage": m.shrinkage,
        "trained_on": m.trained_on,
    });
    if json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!(
            "{}: {} markers, {} leaves, depth {}, d = {}, ε = {} mm",
            path.display(),
            m.labels.len(),
            m.tree.leaves.len(),
            m.tree.depth(),
            m.tree.dim,
            m.params.tolerance_mm
        );
        println!("principal markers: {}", m.principal_labels().join(" "));
        let frames: usize = m
            .trained_on
            .iter()
            .map(|t| t.frames - t.dropped_frames)
            .sum();
        println!(
            "trained on {} takes, {frames} frames; leaf-map shrinkage {:?}",
            m.trained_on.len(),
            m.shrinkage
        );
    }
    Ok(())
}
