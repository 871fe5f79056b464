//! Gap filling that uses the whole take: the marker's own trajectory, the take's other markers,
//! and the model, each weighed by the error it makes on this take.
//!
//! The principal function is [`fill`]. A take's gaps ([`gaps::find`]) are filled one marker run
//! at a time. Every source ([`sources::Source`]) estimates the hidden marker across the gap;
//! all but the trajectory's are shifted by their own error at the gap's edges, so each meets the
//! measured samples on both sides; the estimates are mixed with weights measured on the take by
//! hiding the same marker where it was seen, over as many frames, with the same markers absent
//! ([`weigh::plan`]), so a short gap follows the trajectory and a long one leans on the take's
//! correlations and the model; the mix is held to the distances the marker keeps to the markers
//! of its own segment ([`constrain`]: a skeleton's joints keep them exactly); and it is joined
//! to the measured samples on both sides in position and velocity ([`join`]: no pop). The same
//! simulations, held and joined the same way, give each filled sample an expected error. Root markers are filled first, by the markers rigid with
//! them or their own trajectories (`roots`), so the frames around them can be normalised.
//! Markers with no measured frame around them (estimation from the principal markers, a marker
//! the request never gives) are estimated as [`crate::estimate::complete_with`] does, from the
//! model alone: from the principal markers over time and held to bone lengths where every
//! principal marker is there, else by the best-fitting leaf's subspace.

pub mod baselines;
pub mod constrain;
mod estimates;
pub mod gaps;
pub mod join;
pub mod local;
pub mod rigid;
pub mod sources;
pub mod weigh;

use crate::calibration::Calibration;
use crate::estimate::{self, BoneLengths, Estimated, Method};
use crate::model::{Model, ModelError, NormalisedTake};
use crate::take::Take;
use gaps::{Gap, GapKind, MarkerSet, Presence};
use rayon::prelude::*;
pub use sources::Source;
use sources::{TakeStats, SOURCES};

/// Most impossible jumps an error lists.
pub const MAX_JUMPS_LISTED: usize = 20;

/// How to fill.
#[derive(Clone, Copy, Default)]
pub struct FillOptions<'a> {
    /// A performer calibration of the model: the model's estimates from the principal markers
    /// are corrected by it.
    pub calibration: Option<&'a Calibration>,
    /// How the model's estimates from the principal markers are made: over time and held to
    /// the performer's bone lengths, or each frame alone ([`BoneLengths`]).
    pub bone_lengths: BoneLengths,
    /// Fill even where a measured sample jumps impossibly far ([`gaps::jumps`]).
    pub allow_jumps: bool,
    /// Mix only these sources (all when `None`): for measuring what each contributes.
    pub only: Option<&'a [Source]>,
}

/// Why a take could not be filled.
#[derive(Debug, thiserror::Error)]
pub enum FillError {
    /// The take lacks the model's markers.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Measured samples no body marker can have (relative to the body's root).
    #[error("{}", describe_jumps(.labels, .jumps))]
    Impossible {
        /// The take's labels (the model's).
        labels: Vec<String>,
        /// The jumps, at most [`MAX_JUMPS_LISTED`].
        jumps: Vec<gaps::Jump>,
    },
}

fn describe_jumps(labels: &[String], jumps: &[gaps::Jump]) -> String {
    let list: Vec<String> = jumps
        .iter()
        .map(|j| {
            format!(
                "{} jumps {:.0} mm from frame {} to frame {} (at most {:.0} mm)",
                labels[j.marker], j.step_mm, j.from_frame, j.frame, j.limit_mm
            )
        })
        .collect();
    format!(
        "measured samples no body marker can have (moving faster than {} m/s, and over {} m in a step, relative to the body's root; allow_jumps fills anyway): {}",
        gaps::MAX_MARKER_SPEED_M_S,
        gaps::MIN_IMPOSSIBLE_STEP_MM / 1000.0,
        list.join("; ")
    )
}

/// How one missing sample was filled: each family's share (time, take, model) and the error
/// expected of it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SampleInfo {
    /// Shares of the marker's trajectory, the take's markers and the model; all zero for a
    /// measured sample or one left missing.
    pub mix: [f32; 3],
    /// Expected error, mm (3-D distance); 0 for a measured sample, NaN where nothing measured
    /// it (left missing, or no simulation possible).
    pub expected_mm: f32,
    /// The fill is a guess the take could not check: its gap could not be simulated at its own
    /// length, or it has no measured frame around it and comes from the model alone.
    pub low_confidence: bool,
}

/// One gap as filled, for a report.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GapReport {
    /// The marker's label.
    pub marker: String,
    /// First missing frame.
    pub start: usize,
    /// Frames missing.
    pub frames: usize,
    /// Which sides had measured frames.
    pub kind: GapKind,
    /// Mean share of each family over the gap's samples: time, take, model.
    pub mix: [f32; 3],
    /// RMS of the samples' expected errors, mm; `None` where none was measured.
    pub expected_mm: Option<f32>,
    /// Stretches of the take the gap was simulated on.
    pub simulated: usize,
    /// True when the gap could not be simulated at its own length (or at all).
    pub low_confidence: bool,
}

/// A take with its gaps filled.
#[derive(Debug, Clone)]
pub struct Filled {
    /// The model's labels, world coordinates; `missing` only where nothing could fill.
    pub take: Take,
    /// Per frame: the leaf of the model's estimate, where it has one.
    pub leaves: Vec<Option<u32>>,
    /// Per frame: how it was completed ([`Method::Filled`] when any sample came from a gap fill).
    pub methods: Vec<Method>,
    /// Per sample (`frames × markers`), how it was filled.
    pub samples: Vec<SampleInfo>,
    /// Every gap that had measured frames around it, in marker then frame order.
    pub gaps: Vec<GapReport>,
}

/// What the sources read: the take normalised against the model, in the world, and as the model
/// estimates it from its principal markers.
pub struct Ctx<'a> {
    pub(crate) model: &'a Model,
    pub(crate) norm: &'a NormalisedTake,
    pub(crate) world: &'a Take,
    pub(crate) est: &'a Estimated,
    pub(crate) stats: &'a TakeStats,
    pub(crate) presence: &'a Presence,
    pub(crate) principal: MarkerSet,
    /// Per marker: the mean error (measured minus estimated, normalised) of the model's map
    /// over the frames that measured it: the performer's offset from the model's bodies.
    pub(crate) map_bias: Vec<[f64; 3]>,
}

impl Ctx<'_> {
    /// Marker `p` of frame `fr`, normalised.
    pub fn local(&self, fr: usize, p: usize) -> [f64; 3] {
        let x = self.norm.pose(fr);
        [0, 1, 2].map(|k| x[3 * p + k] as f64)
    }

    /// Marker `p` of frame `fr` in the world.
    fn world(&self, fr: usize, p: usize) -> [f64; 3] {
        let x = self.world.position(fr, p);
        x.map(|v| v as f64)
    }

    /// A normalised position of frame `fr` in the world.
    fn to_world(&self, fr: usize, x: [f64; 3]) -> [f64; 3] {
        let mut v = x.map(|v| v as f32);
        self.norm.roots[fr].to_world(&mut v);
        v.map(|v| v as f64)
    }

    /// A world position in frame `fr`'s normalised frame.
    fn to_local(&self, fr: usize, x: [f64; 3]) -> [f64; 3] {
        let mut v = x.map(|v| v as f32);
        self.norm.roots[fr].to_local(&mut v);
        v.map(|v| v as f64)
    }
}

/// Fills every gap of `take` against `model`: see the module's documentation.
pub fn fill(model: &Model, take: &Take, opts: &FillOptions) -> Result<Filled, FillError> {
    let mut sel = selected(model, take)?;
    let (n, m) = (sel.frames(), sel.points());
    let mut samples = vec![SampleInfo::default(); n * m];
    let root_points = model.root.points();
    let mut reports = roots::fill(&mut sel, &root_points, &mut samples);
    let norm = model.normalise_take(&sel)?;
    if !opts.allow_jumps {
        let jumps = gaps::jumps(&norm, &root_points, MAX_JUMPS_LISTED);
        if !jumps.is_empty() {
            return Err(FillError::Impossible {
                labels: sel.labels.clone(),
                jumps,
            });
        }
    }
    let found = gaps::find(&norm, &root_points);
    // The take's statistics and the model's estimates are what the sources read; a request
    // whose gaps have no measured frame around them (estimation from the principal markers)
    // needs neither: those markers are `complete_with`'s below.
    let any_context = found.iter().any(|g| g.kind != GapKind::Isolated);
    let est = (any_context || !sel.missing.iter().any(|&x| x))
        .then(|| estimate::from_principal_with(model, &norm, opts.calibration, opts.bone_lengths));
    let filled = match &est {
        Some(est) if any_context => fill_gaps(model, &norm, &sel, est, found, opts),
        _ => found.into_iter().map(|g| (g, None)).collect(),
    };
    let (with_context, mut touched) = apply(sel, &norm, &filled, &mut samples, &mut reports);
    for (fr, t) in touched.iter_mut().enumerate() {
        *t |= root_points
            .iter()
            .any(|&p| samples[fr * m + p].mix.iter().any(|&w| w > 0.0));
    }
    let filled_any = filled.iter().any(|(_, r)| r.is_some());
    let (out, leaves, mut methods) = complete(
        model,
        &norm,
        with_context,
        est,
        &mut samples,
        opts,
        filled_any,
    )?;
    for (fr, method) in methods.iter_mut().enumerate() {
        if touched[fr] {
            *method = Method::Filled;
        }
    }
    reports.sort_by(|a, b| (&a.marker, a.start).cmp(&(&b.marker, b.start)));
    Ok(Filled {
        take: out,
        leaves,
        methods,
        samples,
        gaps: reports,
    })
}

/// `take`'s markers the model has, in the model's order; a sample that is not finite is
/// missing.
fn selected(model: &Model, take: &Take) -> Result<Take, FillError> {
    let mut sel = take
        .select(&model.labels)
        .map_err(|lacking| ModelError::MissingMarkers {
            take: take.name.clone(),
            lacking,
        })?;
    for (xyz, miss) in sel.positions_mm.chunks_exact(3).zip(sel.missing.iter_mut()) {
        if xyz.iter().any(|v| !v.is_finite()) {
            *miss = true;
        }
    }
    Ok(sel)
}

/// Every gap of `found` with a measured frame around it filled from the sources (in parallel);
/// the others `None`.
fn fill_gaps(
    model: &Model,
    norm: &NormalisedTake,
    world: &Take,
    est: &Estimated,
    found: Vec<Gap>,
    opts: &FillOptions,
) -> Vec<(Gap, Option<GapFill>)> {
    let stats = TakeStats::measure(norm);
    let presence = Presence::of(norm);
    let mut principal = MarkerSet(vec![0; norm.markers.div_ceil(64).max(1)]);
    for &p in &model.principal_markers {
        principal.0[p / 64] |= 1 << (p % 64);
    }
    let ctx = Ctx {
        map_bias: map_bias(model, norm, est),
        model,
        norm,
        world,
        est,
        stats: &stats,
        presence: &presence,
        principal,
    };
    found
        .into_par_iter()
        .map(|g| {
            let r = (g.kind != GapKind::Isolated).then(|| fill_gap(&ctx, &g, opts.only));
            (g, r)
        })
        .collect()
}

/// The gaps' fills written into the world take `sel` (their samples' infos into
/// `samples`, a report each into `reports`), and per frame whether a fill touched it.
fn apply(
    sel: Take,
    norm: &NormalisedTake,
    filled: &[(Gap, Option<GapFill>)],
    samples: &mut [SampleInfo],
    reports: &mut Vec<GapReport>,
) -> (Take, Vec<bool>) {
    let m = sel.points();
    let mut touched = vec![false; sel.frames()];
    let mut with_context = sel;
    for (g, r) in filled {
        let Some(r) = r else { continue };
        let p = g.marker;
        for (i, fr) in (g.start..g.end).enumerate() {
            let Some(local) = r.values[i] else { continue };
            let mut v = local.map(|v| v as f32);
            norm.roots[fr].to_world(&mut v);
            with_context.positions_mm[(fr * m + p) * 3..(fr * m + p) * 3 + 3].copy_from_slice(&v);
            with_context.missing[fr * m + p] = false;
            samples[fr * m + p] = r.info[i];
            touched[fr] = true;
        }
        reports.push(report(g, r, &with_context.labels[p]));
    }
    (with_context, touched)
}

/// A completed take, its frames' leaves and how each frame was completed.
type Completed = (Take, Vec<Option<u32>>, Vec<Method>);

/// What is left missing in `with_context` (markers with no measured frame around them) from
/// the model alone: the estimate from the principal markers, over time, where the frame has
/// them all, else the best leaf's subspace fit; marked as the model's in `samples`. Gives the
/// completed take, its leaves and how each frame was completed.
fn complete(
    model: &Model,
    norm: &NormalisedTake,
    with_context: Take,
    est: Option<Estimated>,
    samples: &mut [SampleInfo],
    opts: &FillOptions,
    filled_any: bool,
) -> Result<Completed, FillError> {
    if !with_context.missing.iter().any(|&x| x) {
        let methods = vec![Method::Measured; with_context.frames()];
        let leaves = match est {
            Some(est) => est.leaves,
            None => model.classify_take(norm),
        };
        return Ok((with_context, leaves, methods));
    }
    // `norm` is `with_context`'s normalisation when no gap was filled in it (a request of
    // principal markers alone): not normalised again, and answered in `with_context` itself.
    let was_missing = with_context.missing.clone();
    let renormalised;
    let norm = if filled_any {
        renormalised = model.normalise_take(&with_context)?;
        &renormalised
    } else {
        norm
    };
    let base = estimate::complete_selected(
        model,
        norm,
        with_context,
        opts.calibration,
        opts.bone_lengths,
    );
    let model_expected = model_expected_mm(model);
    for (i, info) in samples.iter_mut().enumerate() {
        if was_missing[i] && !base.take.missing[i] {
            *info = SampleInfo {
                mix: [0.0, 0.0, 1.0],
                expected_mm: model_expected,
                low_confidence: true,
            };
        }
    }
    Ok((base.take, base.leaves, base.methods))
}

/// Per marker, the mean of measured minus the map's estimate over the frames where both are.
fn map_bias(model: &Model, norm: &NormalisedTake, est: &Estimated) -> Vec<[f64; 3]> {
    let (m, f) = (norm.markers, model.features());
    let mut sum = vec![[0f64; 3]; m];
    let mut cnt = vec![0f64; m];
    for fr in (0..norm.frames()).filter(|&fr| est.leaves[fr].is_some()) {
        let (x, e, miss) = (
            norm.pose(fr),
            &est.poses[fr * f..(fr + 1) * f],
            norm.frame_missing(fr),
        );
        for p in (0..m).filter(|&p| !miss[p]) {
            for k in 0..3 {
                sum[p][k] += (x[3 * p + k] - e[3 * p + k]) as f64;
            }
            cnt[p] += 1.0;
        }
    }
    sum.iter()
        .zip(&cnt)
        .map(|(s, &c)| if c > 0.0 { s.map(|v| v / c) } else { [0.0; 3] })
        .collect()
}

/// The model's own cross-validated error (mm per marker, RMS), what an estimate from it alone
/// is expected to err by: a marker's 3-D error is about √3 times that.
fn model_expected_mm(model: &Model) -> f32 {
    model
        .cv
        .iter()
        .map(|c| c.rms_mm)
        .min_by(|a, b| a.total_cmp(b))
        .map_or(f32::NAN, |v| (v * 3f64.sqrt()) as f32)
}

/// One gap's fill: values (normalised frame) and what each sample is.
struct GapFill {
    values: Vec<Option<[f64; 3]>>,
    info: Vec<SampleInfo>,
    simulated: usize,
    low_confidence: bool,
}

fn fill_gap(ctx: &Ctx, g: &Gap, only: Option<&[Source]>) -> GapFill {
    let p = g.marker;
    let win = sources::window(g, ctx.norm.frames());
    let setup = estimates::Setup::new(ctx, p, ctx.presence.common(win).without(p));
    let mut plan = weigh::plan(ctx, g, &setup);
    if let Some(only) = only {
        plan.restrict(only);
    }
    let est = estimates::estimates(ctx, g, &setup);
    let low = plan.low_confidence(g);
    let mut values: Vec<Option<[f64; 3]>> = (g.start..g.end)
        .enumerate()
        .map(|(i, fr)| weigh::mix(&plan.weights[weigh::bin(g.depth(fr))], &est[i]))
        .collect();
    let partners = constrain::partners(ctx, g, &setup.donors);
    constrain::hold(ctx, g, &partners, &mut values, &|fr| {
        plan.mix_mse[weigh::bin(g.depth(fr))]
    });
    join::join(ctx, g, &mut values, &plan.join);
    let mut info = Vec::with_capacity(g.len());
    for (i, fr) in (g.start..g.end).enumerate() {
        let b = weigh::bin(g.depth(fr));
        let w = &plan.weights[b];
        let mut mix = [0f32; 3];
        let total: f64 = SOURCES
            .iter()
            .zip(w)
            .zip(&est[i])
            .filter(|(_, e)| e.is_some())
            .map(|((_, w), _)| *w)
            .sum();
        for ((s, w), e) in SOURCES.iter().zip(w).zip(&est[i]) {
            if e.is_some() && total > 0.0 {
                mix[s.family()] += (w / total) as f32;
            }
        }
        info.push(SampleInfo {
            mix,
            expected_mm: plan.expected_mm[b].map_or(f32::NAN, |e| e as f32),
            low_confidence: low,
        });
    }
    GapFill {
        values,
        info,
        simulated: plan.simulated,
        low_confidence: low,
    }
}

fn report(g: &Gap, r: &GapFill, label: &str) -> GapReport {
    let n = r.info.len().max(1) as f32;
    let mut mix = [0f32; 3];
    for i in &r.info {
        for (a, v) in mix.iter_mut().zip(i.mix) {
            *a += v / n;
        }
    }
    let known: Vec<f32> = r
        .info
        .iter()
        .map(|i| i.expected_mm)
        .filter(|e| e.is_finite())
        .collect();
    let expected_mm = (!known.is_empty())
        .then(|| (known.iter().map(|e| e * e).sum::<f32>() / known.len() as f32).sqrt());
    GapReport {
        marker: label.to_string(),
        start: g.start,
        frames: g.len(),
        kind: g.kind,
        mix,
        expected_mm,
        simulated: r.simulated,
        low_confidence: r.low_confidence,
    }
}

mod roots;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{self, NoProgress, TrainConfig, TrainingSet};

    /// The filler given principal markers alone (no gap with measured frames around it: the
    /// take normalised once, completed in place) answers `estimate::complete_with` on the same
    /// take bit for bit (itself held to the frame-by-frame completion in the estimate's tests).
    #[test]
    fn principal_markers_alone_are_answered_as_the_completion_answers_them() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample/c3d");
        let load = |name: &str| crate::formats::load(&dir.join(name)).unwrap();
        let train = [load("02_01.c3d"), load("85_02.c3d")];
        let set = TrainingSet::build(&train, &model::default_marker_set(&train)).unwrap();
        let m = model::train(&set, &TrainConfig::default(), &NoProgress)
            .unwrap()
            .0;
        let mut given = load("07_12.c3d").select(&m.labels).unwrap();
        let (mm, roots) = (m.labels.len(), m.root.points());
        for (i, miss) in given.missing.iter_mut().enumerate() {
            let p = i % mm;
            if !m.principal_markers.contains(&p) && !roots.contains(&p) {
                *miss = true;
                given.positions_mm[3 * i..3 * i + 3].fill(f32::NAN);
            }
        }
        let opts = FillOptions {
            calibration: None,
            bone_lengths: BoneLengths::Take,
            allow_jumps: true,
            only: None,
        };
        let filled = fill(&m, &given, &opts).unwrap();
        let none = None::<&dyn estimate::Correction>;
        let want = estimate::complete_with(&m, &given, none, BoneLengths::Take).unwrap();
        let bits = |t: &Take| {
            t.positions_mm
                .iter()
                .map(|x| x.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&filled.take), bits(&want.take));
        assert_eq!(filled.take.missing, want.take.missing);
        assert_eq!(
            (&filled.leaves, &filled.methods),
            (&want.leaves, &want.methods)
        );
        assert!(filled.methods.contains(&Method::PrincipalMap));
    }
}
