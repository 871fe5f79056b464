//! `mocapdb bench-fill`: gap filling against the fills a user already has, on gaps made where
//! the truth is known.
//!
//! Protocol (issue 25): for each gap length (seconds) and count of markers blanked at once,
//! `--trials` gaps are made in the held-out takes, at random non-root markers and times where
//! those markers were measured (with [`CONTEXT`] measured frames on either side). Every method
//! fills the same blanked take: linear interpolation, a natural cubic spline, a PCA fill on the
//! take itself, the model alone (`estimate::complete`: the service's fill before the filler)
//! and the filler. Reported per cell: RMS (3-D distance, mm) over the blanked samples; the
//! largest step at a gap edge over the take's own frame-to-frame motion there (floored at
//! [`MOTION_FLOOR_MM`]), the step being the first filled sample minus the last measured one (or
//! the last filled minus the first measured) and the own motion the truth's step between the
//! same two frames, and how many edges are over twice it; and, for the filler, its expected
//! error over the error it made. With `MOCAPDB_FILL_DEBUG` set, each trial's RMS per method,
//! each of the filler's edges (with the truth's steps around it and the fill's first errors)
//! and each blanked marker's made and expected squared errors are printed to stderr.

use anyhow::{Context, Result};
use mocapdb::fill::{self, baselines, FillOptions};
use mocapdb::formats;
use mocapdb::model::{self, artifact, Model};
use mocapdb::take::Take;
use rand::{Rng, SeedableRng};
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

/// Measured frames required on each side of a made gap.
pub const CONTEXT: usize = 4;
/// The take's own motion at an edge is counted as at least this (mm), so a still marker's
/// sub-millimetre motion does not make any step look large.
pub const MOTION_FLOOR_MM: f64 = 1.0;

/// Which takes a benchmark measures on and the models they are held out from: the inputs by
/// take from `--model`, or by performer (`bench-fill`, `bench-lacking`).
#[derive(clap::Args)]
pub struct HeldOut {
    #[command(flatten)]
    pub import: crate::cli::ImportArgs,
    /// Model file (`mocapdb train`); the inputs are then held out by take. Without it, give
    /// `--holdout-by performer`.
    #[arg(long, short, required_unless_present = "holdout_by")]
    pub model: Option<PathBuf>,
    /// The takes measured on (files or folders).
    #[arg(long, short, required = true, num_args = 1..)]
    pub input: Vec<PathBuf>,
    /// `performer`: for each performer, a model is trained on the others' takes and measured
    /// on that performer's takes.
    #[arg(long, value_enum)]
    pub holdout_by: Option<crate::cli::eval::HoldoutBy>,
    /// How each held-out model is trained (as `train`).
    #[command(flatten)]
    pub train: crate::cli::TrainOptions,
}

impl HeldOut {
    /// The held-out takes with their models ([`groups`]).
    pub(super) fn groups(&self) -> Result<Vec<Group>> {
        groups(
            &self.import,
            self.model.as_ref(),
            &self.input,
            self.holdout_by.is_some(),
            &self.train,
        )
    }
}

#[derive(clap::Args)]
pub struct BenchFillArgs {
    #[command(flatten)]
    pub held_out: HeldOut,
    /// Gap lengths, seconds.
    #[arg(long, value_delimiter = ',', default_value = "0.1,0.5,2")]
    pub gaps: Vec<f64>,
    /// Markers blanked at once.
    #[arg(long, value_delimiter = ',', default_value = "1,3")]
    pub markers: Vec<usize>,
    /// Gaps per cell (spread over the held-out groups).
    #[arg(long, default_value_t = 12)]
    pub trials: usize,
    /// Seed of the gaps' places.
    #[arg(long, default_value_t = 1)]
    pub gap_seed: u64,
    /// Also fill with each of the filler's sources alone (edge-corrected), as more columns.
    #[arg(long)]
    pub per_source: bool,
    /// Instead of the protocol: time the filler on the first input take tiled to this many
    /// frames with `--speed-missing` of its non-root samples blanked in gaps of 0.05-0.5 s,
    /// beside the plain estimate of the same take (alternating, median of 5).
    #[arg(long)]
    pub speed_frames: Option<usize>,
    /// Fraction of samples blanked for `--speed-frames`.
    #[arg(long, default_value_t = 0.05)]
    pub speed_missing: f64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The filler's sources, as `--per-source` columns.
const SOURCES: [(&str, fill::Source); 11] = [
    ("time_world", fill::Source::TimeWorld),
    ("time_local", fill::Source::TimeLocal),
    ("spline", fill::Source::Spline),
    ("take", fill::Source::Take),
    ("take_local", fill::Source::TakeLocal),
    ("rigid", fill::Source::Rigid),
    ("followed", fill::Source::Followed),
    ("pattern", fill::Source::Pattern),
    ("pattern_nearest", fill::Source::PatternNearest),
    ("model_map", fill::Source::ModelMap),
    ("model_fit", fill::Source::ModelFit),
];

/// The methods compared, in the report's order.
pub const METHODS: [&str; 5] = ["linear", "spline", "take_pca", "model_alone", "filler"];

/// One cell's sums.
#[derive(Default, Clone, serde::Serialize)]
pub struct Cell {
    pub gap_s: f64,
    pub markers: usize,
    pub trials: usize,
    /// Per method: RMS over the blanked samples, mm.
    pub rms_mm: Vec<f64>,
    /// Per method: the largest edge step over the take's own motion there.
    pub max_edge_ratio: Vec<f64>,
    /// Per method: the edges whose step is over twice the take's own motion there.
    pub edges_over_2x: Vec<usize>,
    /// Edges measured per method (two a blanked marker).
    pub edges: usize,
    /// The filler's mean expected error over its RMS (per trial, averaged).
    pub expected_over_actual: f64,
    /// The filler's RMS expected error over its RMS error, over all the cell's blanked samples
    /// (the calibration of an RMS: the per-trial mean above is above 1 for a calibrated
    /// expectation whenever the trials' errors vary about it).
    pub expected_rms_over_actual_rms: f64,
    /// The filler's frames per second on these takes (whole-take fills, median trial).
    pub filler_fps: f64,
    #[serde(skip)]
    expected_sse: (f64, f64),
    #[serde(skip)]
    sse: Vec<f64>,
    #[serde(skip)]
    count: Vec<f64>,
    #[serde(skip)]
    ratios: Vec<f64>,
    #[serde(skip)]
    speeds: Vec<f64>,
}

/// A held-out group: the model that never saw it and its takes.
/// Held-out takes and the model they are held out from.
pub(super) struct Group {
    pub(super) name: String,
    pub(super) model: Model,
    pub(super) takes: Vec<Take>,
}

pub fn bench_fill(args: BenchFillArgs) -> Result<()> {
    let start = Instant::now();
    let groups = args.held_out.groups()?;
    if let Some(frames) = args.speed_frames {
        return speed(&groups[0], frames, args.speed_missing, args.gap_seed);
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.gap_seed);
    let mut cells = Vec::new();
    let mut methods: Vec<&str> = METHODS.to_vec();
    if args.per_source {
        methods.extend(SOURCES.iter().map(|s| s.0));
    }
    let nm = methods.len();
    for &gap_s in &args.gaps {
        for &k in &args.markers {
            let mut cell = Cell {
                gap_s,
                markers: k,
                sse: vec![0.0; nm],
                count: vec![0.0; nm],
                max_edge_ratio: vec![0.0; nm],
                edges_over_2x: vec![0; nm],
                ..Default::default()
            };
            for t in 0..args.trials {
                let g = &groups[t % groups.len()];
                trial(g, gap_s, k, &mut rng, &mut cell, args.per_source)?;
            }
            finish(&mut cell);
            cells.push(cell);
        }
    }
    let out = std::io::stdout();
    let mut out = out.lock();
    if args.json {
        let names: Vec<&str> = groups.iter().map(|g| g.name.as_str()).collect();
        serde_json::to_writer_pretty(
            &mut out,
            &serde_json::json!({
                "methods": methods, "held_out": names, "cells": cells,
                "seconds": start.elapsed().as_secs_f64(),
            }),
        )?;
        writeln!(out)?;
        return Ok(());
    }
    writeln!(
        out,
        "held out: {}",
        groups
            .iter()
            .map(|g| g.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    )?;
    writeln!(
        out,
        "gap_s markers trials | RMS mm: {} | filler/best-simple | edge step/own motion (max): {} | edges over 2x own motion: {} (of each method's edges) | expected/actual | filler frames/s",
        methods.join(" "),
        methods.join(" "),
        methods.join(" ")
    )?;
    for c in &cells {
        let best = c.rms_mm[..3].iter().cloned().fold(f64::INFINITY, f64::min);
        writeln!(
            out,
            "{:>5} {:>7} {:>6} | {} | {:.2} | {} | {} (of {}) | {:.2} | {:.0}",
            c.gap_s,
            c.markers,
            c.trials,
            c.rms_mm
                .iter()
                .map(|v| format!("{v:.1}"))
                .collect::<Vec<_>>()
                .join(" "),
            c.rms_mm[4] / best,
            c.max_edge_ratio
                .iter()
                .map(|v| format!("{v:.2}"))
                .collect::<Vec<_>>()
                .join(" "),
            c.edges_over_2x
                .iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .join(" "),
            c.edges,
            c.expected_over_actual,
            c.filler_fps
        )?;
    }
    writeln!(out, "{:.1} s", start.elapsed().as_secs_f64())?;
    Ok(())
}

/// The inputs held out by take from `model`, or (`by_performer`) by performer: for each, a
/// model trained on the others' takes.
pub(super) fn groups(
    import: &crate::cli::ImportArgs,
    model: Option<&PathBuf>,
    input: &[PathBuf],
    by_performer: bool,
    train: &crate::cli::TrainOptions,
) -> Result<Vec<Group>> {
    let files = formats::collect_inputs(input)?;
    anyhow::ensure!(!files.is_empty(), "no takes under {:?}", input);
    if let (Some(path), false) = (model, by_performer) {
        let model = artifact::load(path).with_context(|| format!("loading {}", path.display()))?;
        let opts = import.options(Some(&model))?;
        let takes = mocapdb::import::load_all(&files, &opts)?
            .into_iter()
            .map(|i| i.take)
            .collect();
        return Ok(vec![Group {
            name: "inputs (held out by take)".into(),
            model,
            takes,
        }]);
    }
    let opts = import.options(None)?;
    let items: Vec<_> = mocapdb::import::load_all(&files, &opts)?
        .into_iter()
        .map(|i| (i.take.name.clone(), i.info.performer, i.take))
        .collect();
    let group_by = train.group_by()?;
    let by = crate::cli::eval::by_performer(items, group_by.as_ref())?;
    anyhow::ensure!(by.len() >= 2, "leave-one-performer-out needs 2 performers");
    let cfg = train.config()?;
    let mut out = Vec::new();
    for (i, (p, held)) in by.iter().enumerate() {
        let others = || by.iter().enumerate().filter(|(j, _)| *j != i);
        let train: Vec<Take> = others().flat_map(|(_, (_, v))| v.iter().cloned()).collect();
        let performers = others()
            .flat_map(|(_, (q, v))| std::iter::repeat_n(Some(q.clone()), v.len()))
            .collect();
        let labels = model::default_marker_set(&train);
        let set = model::TrainingSet::build(&train, &labels)?.with_performers(performers);
        let (m, _) = model::train(&set, &cfg, &model::NoProgress)?;
        out.push(Group {
            name: format!("performer {p}"),
            model: m,
            takes: held.clone(),
        });
    }
    Ok(out)
}

/// One made gap in a take of `g`: every method fills it, the cell accumulates.
fn trial(
    g: &Group,
    gap_s: f64,
    k: usize,
    rng: &mut impl Rng,
    cell: &mut Cell,
    per_source: bool,
) -> Result<()> {
    let model = &g.model;
    let roots = model.root.points();
    // Up to 200 tries for a take, markers and start with the context measured.
    for _ in 0..200 {
        let take = &g.takes[rng.gen_range(0..g.takes.len())];
        let sel = take
            .select(&model.labels)
            .map_err(|l| anyhow::anyhow!("lacks {l:?}"))?;
        let len = ((gap_s * sel.fps).round() as usize).max(1);
        let n = sel.frames();
        if n < len + 2 * CONTEXT + 2 {
            continue;
        }
        let candidates: Vec<usize> = (0..sel.points()).filter(|p| !roots.contains(p)).collect();
        if candidates.len() < k {
            anyhow::bail!("the model has fewer than {k} non-root markers");
        }
        let mut markers = Vec::new();
        while markers.len() < k {
            let p = candidates[rng.gen_range(0..candidates.len())];
            if !markers.contains(&p) {
                markers.push(p);
            }
        }
        let s = rng.gen_range(CONTEXT..n - len - CONTEXT);
        let ok = (s - CONTEXT..s + len + CONTEXT).all(|fr| {
            markers
                .iter()
                .chain(&roots)
                .all(|&p| !sel.is_missing(fr, p))
        });
        if !ok {
            continue;
        }
        run_trial(model, &sel, &markers, s..s + len, cell, per_source)?;
        return Ok(());
    }
    anyhow::bail!(
        "no place for a {gap_s} s gap with {k} markers in {}",
        g.name
    )
}

fn run_trial(
    model: &Model,
    truth: &Take,
    markers: &[usize],
    gap: std::ops::Range<usize>,
    cell: &mut Cell,
    per_source: bool,
) -> Result<()> {
    let m = truth.points();
    let mut blank = truth.clone();
    for fr in gap.clone() {
        for &p in markers {
            blank.missing[fr * m + p] = true;
        }
    }
    let t0 = Instant::now();
    let filled = fill::fill(model, &blank, &FillOptions::default())?;
    cell.speeds
        .push(truth.frames() as f64 / t0.elapsed().as_secs_f64());
    let alone = mocapdb::estimate::complete(model, &blank)?.take;
    let mut outs: Vec<Option<Take>> = vec![
        Some(baselines::linear(&blank)),
        Some(baselines::cubic_spline(&blank)),
        baselines::take_pca(&blank),
        Some(alone),
        Some(filled.take.clone()),
    ];
    if per_source {
        for (_, s) in SOURCES {
            let only = [s];
            let opts = FillOptions {
                only: Some(&only),
                ..FillOptions::default()
            };
            outs.push(Some(fill::fill(model, &blank, &opts)?.take));
        }
    }
    let debug = std::env::var_os("MOCAPDB_FILL_DEBUG").is_some();
    let (mut expected, mut actual) = (0.0, 0.0);
    for (k, out) in outs.iter().enumerate() {
        let Some(out) = out else { continue };
        for &p in markers {
            for fr in gap.clone() {
                let e = d(&out.position(fr, p), &truth.position(fr, p));
                let e = if out.is_missing(fr, p) || !e.is_finite() {
                    1e4
                } else {
                    e
                };
                cell.sse[k] += e * e;
                cell.count[k] += 1.0;
                if k == 4 {
                    actual += e * e;
                    let x = filled.samples[fr * m + p].expected_mm as f64;
                    expected += if x.is_finite() { x * x } else { 0.0 };
                }
            }
            if k == 4 && debug {
                debug_gap(out, truth, &filled, p, &gap, cell);
            }
            // Steps at the two edges against the truth's own motion across them.
            let (a, b) = (gap.start, gap.end);
            let edges = [(a - 1, a), (b - 1, b)];
            for (i, j) in edges {
                let step = d(&out.position(i, p), &out.position(j, p));
                let own = d(&truth.position(i, p), &truth.position(j, p)).max(MOTION_FLOOR_MM);
                cell.max_edge_ratio[k] = cell.max_edge_ratio[k].max(step / own);
                if step / own > 2.0 {
                    cell.edges_over_2x[k] += 1;
                }
                if k == 4 {
                    cell.edges += 1;
                    if debug {
                        debug_edge(out, truth, p, (i, j), a, cell);
                    }
                }
            }
        }
    }
    if actual > 0.0 {
        cell.ratios.push((expected / actual).sqrt());
        cell.expected_sse.0 += expected;
        cell.expected_sse.1 += actual;
    }
    if debug {
        let per: Vec<String> = outs
            .iter()
            .map(|o| {
                let Some(o) = o else { return "-".into() };
                let (mut s, mut c) = (0.0, 0.0);
                for &p in markers {
                    for fr in gap.clone() {
                        s += d(&o.position(fr, p), &truth.position(fr, p)).powi(2);
                        c += 1.0;
                    }
                }
                format!("{:.1}", (s / c).sqrt())
            })
            .collect();
        eprintln!(
            "trial {} {:?} {:?}: {}",
            truth.name,
            markers,
            gap,
            per.join(" ")
        );
    }
    cell.trials += 1;
    Ok(())
}

/// `MOCAPDB_FILL_DEBUG`: a blanked marker's made and expected squared errors.
fn debug_gap(
    out: &Take,
    truth: &Take,
    filled: &fill::Filled,
    p: usize,
    gap: &std::ops::Range<usize>,
    cell: &Cell,
) {
    let m = truth.points();
    let (mut a, mut e) = (0.0, 0.0);
    for fr in gap.clone() {
        a += d(&out.position(fr, p), &truth.position(fr, p)).powi(2);
        let x = filled.samples[fr * m + p].expected_mm as f64;
        e += if x.is_finite() { x * x } else { 0.0 };
    }
    eprintln!(
        "gapact {} {} {} actual_ss {a:.4} expected_ss {e:.4} cell {} {}",
        truth.labels[p],
        gap.start,
        gap.len(),
        cell.gap_s,
        cell.markers
    );
}

/// `MOCAPDB_FILL_DEBUG`: the filler's edge `(i, j)` of marker `p` (the gap starting at
/// `start`): its step, the truth's, the first filled sample's error, the truth's steps from
/// two frames outside the edge to two inside, and the fill's errors over its first three
/// samples.
fn debug_edge(
    out: &Take,
    truth: &Take,
    p: usize,
    (i, j): (usize, usize),
    start: usize,
    cell: &Cell,
) {
    let step = d(&out.position(i, p), &out.position(j, p));
    let own = d(&truth.position(i, p), &truth.position(j, p)).max(MOTION_FLOOR_MM);
    let f = if i + 1 == start { j } else { i };
    let dir: isize = if i + 1 == start { 1 } else { -1 };
    let at = |o: isize| (f as isize + dir * o) as usize;
    let steps: Vec<String> = (-3..2)
        .map(|o| {
            format!(
                "{:.1}",
                d(&truth.position(at(o), p), &truth.position(at(o + 1), p))
            )
        })
        .collect();
    let errs: Vec<String> = (0..3)
        .map(|o| {
            format!(
                "{:.1}",
                d(&out.position(at(o), p), &truth.position(at(o), p))
            )
        })
        .collect();
    eprintln!(
        "edge {} {} {i}-{j}: step {step:.2} own {own:.2} first sample off {:.2} ratio {:.2} cell {} {} truth steps {} fill errors {}",
        truth.name,
        truth.labels[p],
        d(&out.position(f, p), &truth.position(f, p)),
        step / own,
        cell.gap_s,
        cell.markers,
        steps.join(","),
        errs.join(",")
    );
}

fn finish(cell: &mut Cell) {
    cell.rms_mm = cell
        .sse
        .iter()
        .zip(&cell.count)
        .map(|(s, c)| if *c > 0.0 { (s / c).sqrt() } else { f64::NAN })
        .collect();
    cell.expected_over_actual = if cell.ratios.is_empty() {
        f64::NAN
    } else {
        cell.ratios.iter().sum::<f64>() / cell.ratios.len() as f64
    };
    cell.expected_rms_over_actual_rms = if cell.expected_sse.1 > 0.0 {
        (cell.expected_sse.0 / cell.expected_sse.1).sqrt()
    } else {
        f64::NAN
    };
    cell.speeds.sort_by(|a, b| a.total_cmp(b));
    cell.filler_fps = cell
        .speeds
        .get(cell.speeds.len() / 2)
        .copied()
        .unwrap_or(0.0);
}

fn d(a: &[f32; 3], b: &[f32; 3]) -> f64 {
    (0..3)
        .map(|k| (a[k] as f64 - b[k] as f64).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// `--speed-frames`: the filler's frames/s on a long take with gaps, beside the plain estimate.
fn speed(g: &Group, frames: usize, missing: f64, seed: u64) -> Result<()> {
    let model = &g.model;
    let src = g
        .takes
        .iter()
        .max_by_key(|t| t.frames())
        .context("no take")?
        .select(&model.labels)
        .map_err(|l| anyhow::anyhow!("lacks {l:?}"))?;
    let (m, n0) = (src.points(), src.frames());
    let mut take = Take {
        name: format!("{} tiled", src.name),
        fps: src.fps,
        labels: src.labels.clone(),
        positions_mm: Vec::with_capacity(frames * m * 3),
        missing: Vec::with_capacity(frames * m),
    };
    for fr in 0..frames {
        // Tiled forwards and backwards, so the joins are continuous.
        let k = fr % (2 * n0);
        let k = if k < n0 { k } else { 2 * n0 - 1 - k };
        take.positions_mm
            .extend_from_slice(&src.positions_mm[k * m * 3..(k + 1) * m * 3]);
        take.missing
            .extend_from_slice(&src.missing[k * m..(k + 1) * m]);
    }
    let roots = model.root.points();
    let free: Vec<usize> = (0..m).filter(|p| !roots.contains(p)).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let target = (missing * (frames * m) as f64) as usize;
    let mut blanked = take.missing.iter().filter(|&&x| x).count();
    while blanked < target {
        let p = free[rng.gen_range(0..free.len())];
        let len = ((rng.gen_range(0.05..0.5) * take.fps) as usize).max(1);
        let s = rng.gen_range(1..frames.saturating_sub(len + 1).max(2));
        for fr in s..(s + len).min(frames - 1) {
            if !take.missing[fr * m + p] {
                take.missing[fr * m + p] = true;
                blanked += 1;
            }
        }
    }
    let (mut tf, mut te) = (Vec::new(), Vec::new());
    let mut gaps = 0;
    for _ in 0..5 {
        let t0 = Instant::now();
        let f = fill::fill(model, &take, &FillOptions::default())?;
        tf.push(t0.elapsed().as_secs_f64());
        gaps = f.gaps.len();
        let t0 = Instant::now();
        std::hint::black_box(mocapdb::estimate::complete(model, &take)?);
        te.push(t0.elapsed().as_secs_f64());
    }
    tf.sort_by(|a, b| a.total_cmp(b));
    te.sort_by(|a, b| a.total_cmp(b));
    println!(
        "{} frames x {} markers, {:.1}% missing ({} gaps): filler {:.0} frames/s, plain estimate {:.0} frames/s (median of 5, alternating; {} threads)",
        frames,
        m,
        100.0 * blanked as f64 / (frames * m) as f64,
        gaps,
        frames as f64 / tf[2],
        frames as f64 / te[2],
        rayon::current_num_threads()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_expected_error_is_compared_per_trial_and_over_the_cell() {
        // Trial 1: expected 1 mm, made 2; trial 2: expected 3, made 1 (one sample each).
        let mut cell = Cell::default();
        for (e, a) in [(1.0f64, 2.0f64), (3.0, 1.0)] {
            cell.ratios.push(e / a);
            cell.expected_sse.0 += e * e;
            cell.expected_sse.1 += a * a;
        }
        finish(&mut cell);
        assert!((cell.expected_over_actual - 1.75).abs() < 1e-12);
        assert!((cell.expected_rms_over_actual_rms - 2f64.sqrt()).abs() < 1e-12);
    }
}
