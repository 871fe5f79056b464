//! `mocapdb train`: a model (principal markers and the hierarchy) from takes, with its report.

use super::{ImportArgs, TrainOptions};
use anyhow::{bail, Result};
use indicatif::{ProgressBar, ProgressStyle};
use mocapdb::formats;
use mocapdb::model::tree::LeafCause;
use mocapdb::model::{self, artifact, Progress, TrainReport};
use std::io::{IsTerminal, Write};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct TrainArgs {
    /// C3D, BVH or AMC files, or folders searched recursively.
    #[arg(long, short, required = true, num_args = 1..)]
    pub input: Vec<PathBuf>,
    /// Where to write the model.
    #[arg(long, short)]
    pub out: PathBuf,
    #[command(flatten)]
    pub train: TrainOptions,
    /// Markers to model, comma-separated; default: the 41 CMU markers when present, else all.
    #[arg(long)]
    pub markers: Option<String>,
    /// Benchmarking: before training, grow the input to at least this many frames with
    /// time-scaled (0.8-1.25x), mirrored and jittered (±2 mm) copies of the takes.
    #[arg(long)]
    pub augment_to: Option<usize>,
    /// Print one JSON object instead of the text report.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub import: ImportArgs,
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

pub fn train(args: TrainArgs) -> Result<()> {
    let files = formats::collect_inputs(&args.input)?;
    if files.is_empty() {
        bail!("no .c3d, .bvh or .amc files under {:?}", args.input);
    }
    let opts = args.import.options(None)?;
    let imported = mocapdb::import::load_all(&files, &opts)?;
    let imports = import_summary(&imported);
    let performers: Vec<_> = imported.iter().map(|i| i.info.performer.clone()).collect();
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
    // Augmented copies have no source performer: their names (`SS_TT@...`) still say it.
    let set = if takes.len() == performers.len() {
        set.with_performers(performers)
    } else {
        set
    };
    let cfg = args.train.config()?;
    let bar = Bar::new();
    let (model, report) = model::train(&set, &cfg, &bar).map_err(|e| match e {
        model::ModelError::NoFrames(_) => anyhow::anyhow!("{e} (--markers names the marker set)"),
        e => e.into(),
    })?;
    if let Some(pb) = &bar.0 {
        pb.finish_and_clear();
    }
    artifact::save(&model, &args.out)?;
    let mut stdout = std::io::stdout().lock();
    if args.json {
        let mut v = serde_json::to_value(&report)?;
        v["peak_rss_mb"] = serde_json::json!(peak_rss_mb());
        v["threads"] = serde_json::json!(rayon::current_num_threads());
        v["profile"] = serde_json::json!(model.profile.name);
        v["imports"] = serde_json::to_value(&imports)?;
        writeln!(stdout, "{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        for g in &imports {
            writeln!(
                stdout,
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
            )?;
        }
        writeln!(stdout, "model profile: {}", model.profile.name)?;
        print_report(&mut stdout, &report, &args.out)?;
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

fn print_report(
    stdout: &mut dyn Write,
    r: &TrainReport,
    out: &std::path::Path,
) -> std::io::Result<()> {
    writeln!(stdout,
        "trained on {} frames from {} takes ({} frames with missing markers left out) in {:.2} s ({:.0} frames/s)",
        r.frames, r.takes, r.dropped_frames, r.seconds, r.frames_per_second
    )?;
    writeln!(
        stdout,
        "markers ({}): {}",
        r.markers.len(),
        r.markers.join(" ")
    )?;
    writeln!(
        stdout,
        "principal markers ({}, by {}): {}",
        r.principal_markers.len(),
        r.principal.chosen_by,
        r.principal_markers.join(" ")
    )?;
    if r.principal.chosen_by == "pfa" {
        writeln!(
            stdout,
            "  PCA: q = {} eigenvectors explain {:.1}% of pose variance; K = {} feature clusters",
            r.principal.pca_q,
            100.0 * r.principal.pca_variance,
            r.principal.clusters
        )?;
    }
    writeln!(
        stdout,
        "  one linear map from them explains {:.1}% of the variance ({:.1} mm RMS per marker)",
        100.0 * r.principal.linear_variance_explained,
        r.principal.linear_rms_mm
    )?;
    writeln!(
        stdout,
        "hierarchy: {} leaves, {} nodes, depth {}, d = {}, ε = {} mm, fuzzy margin {}",
        r.leaves, r.nodes, r.depth, r.dim, r.tolerance_mm, r.fuzzy_margin
    )?;
    writeln!(
        stdout,
        "  leaf PCA reconstruction: {:.2} mm RMS per marker; {:.1}% of frames within ε",
        r.train_rms_mm,
        100.0 * r.train_within_tolerance
    )?;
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
        writeln!(
            stdout,
            "  {} leaves hold frames above ε ({} training frames): {}",
            r.leaves_above_tolerance,
            r.frames_above_tolerance,
            causes.join("; ")
        )?;
    }
    writeln!(
        stdout,
        "  full pose from principal markers: {:.2} mm RMS per marker (training frames)",
        r.train_estimate_rms_mm
    )?;
    writeln!(stdout, "leaf-map shrinkage: {:?}", r.shrinkage)?;
    let by = match r.cv_folds_by {
        Some(model::CvFolds::Performer) => "by performer",
        _ => "by take",
    };
    for p in &r.cv {
        let name = p.tau.map_or("global".to_string(), |t| format!("tau {t}"));
        writeln!(
            stdout,
            "  held-out ({by}) estimate {name:>12}: {:.2} mm",
            p.rms_mm
        )?;
    }
    writeln!(stdout, "model written to {}", out.display())
}
