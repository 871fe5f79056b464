//! `mocapdb fill`: a take's gaps filled from the marker's trajectory, the take's other markers
//! and the model ([`mocapdb::fill`]), written as C3D with each filled sample's expected error as
//! its residual (or as CSV or TRC), with a summary of what was filled and how sure it is.

use anyhow::{bail, Context, Result};
use mocapdb::estimate::BoneLengths;
use mocapdb::fill::{self, FillOptions, GapReport};
use mocapdb::formats::c3d;
use mocapdb::formats::export::{self, Export, Origin, Plan};
use mocapdb::model::artifact;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct FillArgs {
    #[command(flatten)]
    pub import: super::ImportArgs,
    /// Model file written by `mocapdb train`.
    #[arg(long, short)]
    pub model: PathBuf,
    /// The take: a C3D, BVH or AMC file with the model's markers (one missing in every
    /// frame is estimated by the model alone).
    #[arg(long, short)]
    pub input: PathBuf,
    /// Where to write the filled take: `.c3d` (each filled sample's residual is its expected
    /// error in mm, measured samples 0, samples nothing could fill missing), `.csv` or `.trc`.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Fill even where a measured sample jumps impossibly far (by default such a take is
    /// refused, naming the marker and frames).
    #[arg(long)]
    pub allow_jumps: bool,
    /// Estimate the model's part without holding it to the performer's bone lengths.
    #[arg(long)]
    pub no_bone_lengths: bool,
    /// Print one JSON object (the gaps and the totals) instead of text.
    #[arg(long)]
    pub json: bool,
}

/// What `--json` prints.
#[derive(serde::Serialize)]
struct Report {
    input: String,
    out: String,
    take: String,
    frames: usize,
    markers: usize,
    fps: f64,
    /// Every gap with measured frames around it, in marker then frame order.
    gaps: Vec<GapReport>,
    /// Samples the input lacked that the output has.
    filled_samples: usize,
    /// Of them, the ones whose fill is a low-confidence guess.
    low_confidence_samples: usize,
    /// Samples nothing could fill (frames without their root markers).
    missing_samples: usize,
    /// RMS of the filled samples' expected errors, mm, over those that have one.
    expected_rms_mm: Option<f64>,
    /// The largest expected error of a filled sample, mm.
    expected_max_mm: Option<f64>,
    seconds: f64,
    frames_per_second: f64,
}

/// The output's kind, from `--out`'s extension.
#[derive(Clone, Copy, PartialEq)]
enum Out {
    C3d,
    Csv,
    Trc,
}

pub fn fill(args: FillArgs) -> Result<()> {
    let ext = args
        .out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let kind = match ext.as_deref() {
        Some("c3d") => Out::C3d,
        Some("csv") => Out::Csv,
        Some("trc") => Out::Trc,
        _ => bail!(
            "--out {}: fill writes a .c3d, .csv or .trc file",
            args.out.display()
        ),
    };
    let model =
        artifact::load(&args.model).with_context(|| format!("loading {}", args.model.display()))?;
    let opts = args.import.options(Some(&model))?;
    let take = mocapdb::import::load(&args.input, &opts)?.take;
    let take = take.select(&model.labels).map_err(|lacking| {
        anyhow::anyhow!(
            "{} lacks the model's markers {}",
            args.input.display(),
            lacking.join(" ")
        )
    })?;
    let fill_opts = FillOptions {
        allow_jumps: args.allow_jumps,
        bone_lengths: if args.no_bone_lengths {
            BoneLengths::Off
        } else {
            BoneLengths::Take
        },
        ..Default::default()
    };
    let start = Instant::now();
    let filled = fill::fill(&model, &take, &fill_opts)
        .with_context(|| format!("filling {}", args.input.display()))?;
    let seconds = start.elapsed().as_secs_f64();
    let out = &filled.take;
    // Filled: absent from the input, present in the output.
    let was_filled: Vec<bool> = (take.missing.iter().zip(&out.missing))
        .map(|(&was, &is)| was && !is)
        .collect();
    // A filled sample the filler kept no record of (no shares) has an unknown error.
    let residuals: Vec<f32> = (was_filled.iter().zip(&filled.samples))
        .map(|(&f, s)| match f {
            true if s.mix != [0.0; 3] => s.expected_mm,
            true => f32::NAN,
            false => 0.0,
        })
        .collect();
    let bytes = match kind {
        Out::C3d => c3d::write_with_residuals(out, &residuals),
        Out::Csv | Out::Trc => {
            let n = out.frames();
            let e = Export::make(out, 0, n, Plan::new(out.fps, 0, n, out.fps));
            if kind == Out::Csv {
                export::write_csv(&e).into_bytes()
            } else {
                let file = args
                    .out
                    .file_name()
                    .map_or_else(String::new, |f| f.to_string_lossy().into_owned());
                let origin = Origin {
                    fps: out.fps,
                    start_frame: 1,
                    frames: n,
                };
                export::write_trc(&e, &file, origin).into_bytes()
            }
        }
    };
    super::codec::write_atomic(&args.out, &bytes)?;
    let known: Vec<f64> = (was_filled.iter().zip(&residuals))
        .filter(|(&f, r)| f && r.is_finite())
        .map(|(_, &r)| f64::from(r))
        .collect();
    let report = Report {
        input: args.input.display().to_string(),
        out: args.out.display().to_string(),
        take: out.name.clone(),
        frames: out.frames(),
        markers: out.points(),
        fps: out.fps,
        filled_samples: was_filled.iter().filter(|&&f| f).count(),
        low_confidence_samples: (was_filled.iter().zip(&filled.samples))
            .filter(|(&f, s)| f && (s.low_confidence || s.mix == [0.0; 3]))
            .count(),
        missing_samples: out.missing.iter().filter(|&&m| m).count(),
        expected_rms_mm: (!known.is_empty())
            .then(|| (known.iter().map(|e| e * e).sum::<f64>() / known.len() as f64).sqrt()),
        expected_max_mm: known.iter().copied().reduce(f64::max),
        seconds,
        frames_per_second: out.frames() as f64 / seconds.max(1e-9),
        gaps: filled.gaps,
    };
    let mut w = std::io::stdout().lock();
    if args.json {
        writeln!(w, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        print_report(&mut w, &report)?;
    }
    Ok(())
}

fn print_report(w: &mut impl Write, r: &Report) -> std::io::Result<()> {
    let mm = |v: Option<f64>| v.map_or_else(|| "unknown".to_string(), |v| format!("{v:.1} mm"));
    writeln!(
        w,
        "{}: {} frames × {} markers at {} fps; {} gaps, {} samples filled ({} low-confidence), \
         {} left missing; expected error RMS {}, max {}; {:.2} s ({:.0} frames/s)",
        r.take,
        r.frames,
        r.markers,
        r.fps,
        r.gaps.len(),
        r.filled_samples,
        r.low_confidence_samples,
        r.missing_samples,
        mm(r.expected_rms_mm),
        mm(r.expected_max_mm),
        r.seconds,
        r.frames_per_second
    )?;
    for g in r.gaps.iter().take(GAPS_LISTED) {
        writeln!(
            w,
            "  {} frames {}..{} ({}, {} frames): time {:.2}, take {:.2}, model {:.2}; expected \
             {}{}",
            g.marker,
            g.start,
            g.start + g.frames,
            format!("{:?}", g.kind).to_lowercase(),
            g.frames,
            g.mix[0],
            g.mix[1],
            g.mix[2],
            mm(g.expected_mm.map(f64::from)),
            if g.low_confidence {
                " (low confidence)"
            } else {
                ""
            }
        )?;
    }
    if r.gaps.len() > GAPS_LISTED {
        writeln!(
            w,
            "  ... and {} more gaps (--json lists them all)",
            r.gaps.len() - GAPS_LISTED
        )?;
    }
    writeln!(w, "written to {}", r.out)
}

/// Gaps the text summary lists.
const GAPS_LISTED: usize = 20;
