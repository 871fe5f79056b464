//! §5.2 full-pose estimation from principal markers, and (beyond the paper) gap filling.
//!
//! The principal functions are [`from_principal`]: classify each frame by the tree from its
//! principal markers and apply the leaf's map `T`, then smooth the estimates across the frames
//! where the leaf changes ([`Smoothing::Time`], `time.rs`) and hold them to the performer's bone
//! lengths; and [`complete`]: keep the measured markers and estimate the missing ones, by the
//! map when every principal marker is present, else (gap filling) by a ridge least-squares fit
//! of the present markers in the best leaf's `d`-dim subspace. Frames with too little to decide
//! are reported, not guessed.

use crate::model::descent::Descent;
use crate::model::linalg::{masked_least_squares, Basis, Ridge};
use crate::model::linear_map::LinearMap;
use crate::model::rigid::{self, BlockScratch};
use crate::model::{Model, ModelError, NormalisedTake};
use crate::take::Take;
use rayon::prelude::*;

pub mod lacking;
mod time;

/// Full normalised poses estimated from principal markers.
pub struct Estimated {
    /// `frames × f`; zeros where `leaves` is `None`.
    pub poses: Vec<f32>,
    /// The leaf each frame was classified into; `None` where its root or a principal marker is
    /// missing.
    pub leaves: Vec<Option<u32>>,
    /// The bone lengths the estimates were held to (one per rigid bone of the model); `None`
    /// when they were not held.
    pub lengths: Option<Vec<f32>>,
}

/// Whether estimates are held to the performer's bone lengths ([`crate::model::rigid`]).
/// As an argument of [`from_principal_with`] and [`complete_with`] it also says whether the
/// estimates use the neighbouring frames ([`Options::from`]): `Take` uses the take (its lengths
/// and [`Smoothing::Time`]), `Off` estimates each frame alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoneLengths {
    /// Held: to a calibration's measured lengths when it has them, else to the take's own
    /// (each bone's median over the take's estimates).
    #[default]
    Take,
    /// Not held: each frame as its map gives it.
    Off,
}

/// Whether an estimate from principal markers uses the neighbouring frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Smoothing {
    /// Over time, across leaf switches: within each run of consecutive estimated frames (a run
    /// ends at a frame that could not be estimated and where a principal marker jumps faster
    /// than [`JUMP_MM_PER_S`]), a frame with a frame of another leaf within the kernel's support
    /// gets `e + S(e) − T(S(s))`: its estimate `e`, plus the estimates of the
    /// frames around it smoothed (`S`: a local linear fit with a bell-shaped kernel of σ =
    /// [`SMOOTHING_SECONDS`]), minus what its own leaf's map `T` (with the calibration's
    /// correction) gives for the principal markers smoothed the same way. Where every frame
    /// around has its leaf, that difference is nought (the map is affine), so the motion the
    /// principal markers show is never smoothed away: what is averaged is the jump between two
    /// leaves' maps, which a frame-by-frame classification makes where the motion is smooth.
    /// Done in the normalised frame, before the estimates are held to bone lengths.
    #[default]
    Time,
    /// Each frame alone.
    Off,
}

/// How estimates from principal markers are made beyond each frame's map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Options {
    /// Held to bone lengths or not.
    pub lengths: BoneLengths,
    /// Over time or each frame alone.
    pub time: Smoothing,
}

impl Options {
    /// These options, over time or each frame alone as `time` says.
    pub fn with_time(self, time: Smoothing) -> Options {
        Options { time, ..self }
    }
}

impl From<BoneLengths> for Options {
    /// `Take`: held and over time (the default); `Off`: each frame alone, not held.
    fn from(lengths: BoneLengths) -> Options {
        let time = match lengths {
            BoneLengths::Take => Smoothing::Time,
            BoneLengths::Off => Smoothing::Off,
        };
        Options { lengths, time }
    }
}

/// σ of the kernel of [`Smoothing::Time`], seconds (9.6 frames at 120 Hz). Chosen by
/// leave-one-performer-out error on the CMU BVH walks and runs (BENCHMARKS.md, "Estimation over
/// time (issue 25)").
pub const SMOOTHING_SECONDS: f64 = 0.08;

/// Widest σ of [`Smoothing::Time`] in frames, whatever the frame rate (above 800 Hz the kernel
/// spans less than [`SMOOTHING_SECONDS`]): the frames near a run's ends cost the kernel's width.
pub const MAX_SMOOTHING_FRAMES: f64 = 64.0;

/// A principal marker moving faster than this between two frames (in the normalised frame,
/// mm/s; 20 m/s) ends a run of [`Smoothing::Time`]: a cut, a rest pose before the motion, or a
/// marker swapped for another is not smoothed across.
pub const JUMP_MM_PER_S: f64 = 20_000.0;

/// A correction of the model's estimates for one performer, and the bone lengths it holds them
/// to: what estimation needs of a performer's calibration (which implements it, a layer above
/// this module, so that estimation never names calibration).
pub trait Correction: Sync {
    /// Corrects `out`, the model's estimate of a normalised pose from its principal features
    /// `principal`, in place.
    fn correct(&self, principal: &[f32], out: &mut [f32]);
    /// Adds to `diff` the correction at principal features `s` minus the correction at `t`
    /// (what [`Smoothing::Time`] needs of it). By default the two corrections, each of nought.
    fn correct_difference(&self, s: &[f32], t: &[f32], diff: &mut [f32]) {
        let (mut a, mut b) = (vec![0f32; diff.len()], vec![0f32; diff.len()]);
        self.correct(s, &mut a);
        self.correct(t, &mut b);
        for ((d, &x), &y) in diff.iter_mut().zip(&a).zip(&b) {
            *d += x - y;
        }
    }
    /// The performer's length of each of `model`'s rigid bones, when known (one per bone);
    /// `None`: estimates are held to the take's own lengths.
    fn bone_lengths(&self, model: &Model) -> Option<&[f32]>;
}

/// Estimates every usable frame of `take` from its principal markers alone, over time and held
/// to the take's bone lengths.
pub fn from_principal(model: &Model, take: &NormalisedTake) -> Estimated {
    from_principal_with(model, take, None::<&dyn Correction>, BoneLengths::Take)
}

/// [`from_principal`], each estimate corrected by a performer's calibration when given, and
/// made as `lengths` says: `Take`, over time and held to bone lengths; `Off`, each frame alone
/// ([`Options::from`]). The principal markers of each estimate are the measured ones.
pub fn from_principal_with<C: Correction + ?Sized>(
    model: &Model,
    take: &NormalisedTake,
    calibration: Option<&C>,
    lengths: BoneLengths,
) -> Estimated {
    from_principal_opts(model, take, calibration, lengths.into())
}

/// [`from_principal_with`] with the bone lengths and the smoothing over time chosen apart.
pub fn from_principal_opts<C: Correction + ?Sized>(
    model: &Model,
    take: &NormalisedTake,
    calibration: Option<&C>,
    opts: Options,
) -> Estimated {
    calibrated(model, take, calibration, opts, false)
}

/// The model's estimates of `take`, corrected by `calibration` and held to its lengths when it
/// has them ([`estimate_take`]; `keep_measured`: see there).
fn calibrated<C: Correction + ?Sized>(
    model: &Model,
    take: &NormalisedTake,
    calibration: Option<&C>,
    opts: Options,
    keep_measured: bool,
) -> Estimated {
    estimate_take(
        model,
        take,
        &Predictor::leaves(model, calibration),
        opts,
        calibration.and_then(|c| c.bone_lengths(model)),
        keep_measured,
    )
}

/// A way to estimate a full pose from principal features: the map of the leaf they classify
/// into (or of a given leaf), or the global map (one leaf, 0), then a performer's correction
/// when there is one.
pub(crate) struct Predictor<'a, C: Correction + ?Sized> {
    model: &'a Model,
    global: bool,
    correction: Option<&'a C>,
}

impl<C: Correction + ?Sized> Clone for Predictor<'_, C> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<C: Correction + ?Sized> Copy for Predictor<'_, C> {}

impl<'a, C: Correction + ?Sized> Predictor<'a, C> {
    /// The model's leaf maps, corrected by `correction` when given.
    pub(crate) fn leaves(model: &'a Model, correction: Option<&'a C>) -> Self {
        Predictor {
            model,
            global: false,
            correction,
        }
    }

    /// The global map (a single leaf), corrected by `correction` when given.
    pub(crate) fn global(model: &'a Model, correction: Option<&'a C>) -> Self {
        Predictor {
            model,
            global: true,
            correction,
        }
    }

    /// The leaf principal features `s` are estimated by.
    pub(crate) fn leaf(&self, s: &[f32]) -> u32 {
        if self.global {
            0
        } else {
            self.model.tree.classify(s)
        }
    }

    /// The leaf of `s`, the frame after those `descent` classified: [`Predictor::leaf`]`(s)`,
    /// by way of the splits the frame could have crossed ([`Descent`]).
    pub(crate) fn next_leaf(&self, descent: &mut Descent, s: &[f32]) -> u32 {
        if self.global {
            0
        } else {
            descent.classify(s)
        }
    }

    fn map(&self, leaf: u32) -> &'a LinearMap {
        if self.global {
            &self.model.global_map
        } else {
            &self.model.maps[leaf as usize]
        }
    }

    /// The estimate from `s` by `leaf`'s map (else by the leaf `s` classifies into) into `out`;
    /// returns the leaf.
    pub(crate) fn predict(&self, s: &[f32], leaf: Option<u32>, out: &mut [f32]) -> u32 {
        let leaf = leaf.unwrap_or_else(|| self.leaf(s));
        self.map(leaf).predict(s, out);
        if let Some(c) = self.correction {
            c.correct(s, out);
        }
        leaf
    }

    /// The estimate from `s` by `leaf` into `out`, and into `diff` that estimate minus the one
    /// from `t` by the same leaf (the map read once for both).
    pub(crate) fn predict_with_difference(
        &self,
        s: &[f32],
        t: &[f32],
        leaf: u32,
        out: &mut [f32],
        diff: &mut [f32],
    ) {
        self.map(leaf).predict_with_difference(s, t, out, diff);
        if let Some(c) = self.correction {
            c.correct(s, out);
            c.correct_difference(s, t, diff);
        }
    }
}

/// Frames estimated together in parallel (per task).
const CHUNK: usize = 512;

/// Every usable frame of `take` by `predict`, its principal markers set to the measured ones,
/// then (with [`Smoothing::Time`]) smoothed across leaf switches (`time::estimate`), then
/// (with [`BoneLengths::Take`] and a model with rigid bones) held to `measured` lengths, or to
/// the take's own where none are given. `keep_measured`: every marker a frame measured is put
/// in its estimate and held too (what [`complete`] answers), not only the principal ones.
/// Every pass is parallel over frames; the projection holds [`rigid::LANES`] frames at once.
pub(crate) fn estimate_take<C: Correction + ?Sized>(
    model: &Model,
    take: &NormalisedTake,
    predict: &Predictor<C>,
    opts: Options,
    measured: Option<&[f32]>,
    keep_measured: bool,
) -> Estimated {
    let f = model.features();
    let mut poses = vec![0f32; take.frames() * f];
    let mut leaves = vec![None; take.frames()];
    let held = opts.lengths == BoneLengths::Take && !model.rigid.is_empty();
    // The take's bone lengths, measured by the estimate over time as it goes when it runs.
    let mut parts = Vec::new();
    let own_lengths = (held && measured.is_none()).then_some((&model.rigid, &mut parts));
    let over_time = opts.time == Smoothing::Time
        && time::estimate(model, take, predict, &mut poses, &mut leaves, own_lengths);
    if !over_time {
        each_frame_alone(model, take, predict, &mut poses, &mut leaves);
    }
    let mut held_to = None;
    if held {
        let target = match measured {
            Some(l) => l.to_vec(),
            None if over_time => model.rigid.medians_of_parts(&parts),
            None => model
                .rigid
                .take_lengths_of(&poses, f, CHUNK, |fr| leaves[fr].is_some()),
        };
        hold(model, take, &mut poses, &leaves, &target, keep_measured);
        held_to = Some(target);
    }
    Estimated {
        poses,
        leaves,
        lengths: held_to,
    }
}

/// Every classifiable frame by its leaf's map, each alone, principal markers as measured.
fn each_frame_alone<C: Correction + ?Sized>(
    model: &Model,
    take: &NormalisedTake,
    predict: &Predictor<C>,
    poses: &mut [f32],
    leaves: &mut [Option<u32>],
) {
    let f = model.features();
    let pf = &model.tree.principal_features;
    if f == 0 {
        return;
    }
    poses
        .par_chunks_mut(f * CHUNK)
        .zip(leaves.par_chunks_mut(CHUNK))
        .enumerate()
        .for_each(|(c, (out, lv))| {
            let mut s = Vec::with_capacity(pf.len());
            let mut descent = Descent::new(&model.tree);
            for (k, (out, leaf)) in out.chunks_mut(f).zip(lv.iter_mut()).enumerate() {
                let fr = c * CHUNK + k;
                if model.classifiable(take, fr) {
                    model.principal_of(take.pose(fr), &mut s);
                    let l = predict.next_leaf(&mut descent, &s);
                    *leaf = Some(predict.predict(&s, Some(l), out));
                    for (&col, &v) in pf.iter().zip(&s) {
                        out[col] = v;
                    }
                }
            }
        });
}

/// Holds every estimated frame of `poses` to `target` (`keep_measured`: with the markers it
/// measured put back and held), [`rigid::LANES`] frames at a time.
fn hold(
    model: &Model,
    take: &NormalisedTake,
    poses: &mut [f32],
    leaves: &[Option<u32>],
    target: &[f32],
    keep_measured: bool,
) {
    let f = model.features();
    let held = model
        .rigid
        .held(&model.principal_markers, model.labels.len());
    poses
        .par_chunks_mut(f * CHUNK)
        .zip(leaves.par_chunks(CHUNK))
        .enumerate()
        .for_each_init(
            || (BlockScratch::default(), vec![held.clone(); rigid::LANES]),
            |(scratch, masks), (c, (ps, lv))| {
                let mut frames = ps
                    .chunks_mut(f)
                    .zip(lv)
                    .enumerate()
                    .filter(|(_, (_, l))| l.is_some())
                    .map(|(k, (pose, _))| (c * CHUNK + k, pose))
                    .peekable();
                let mut block: Vec<&mut [f32]> = Vec::with_capacity(rigid::LANES);
                while frames.peek().is_some() {
                    block.clear();
                    for (l, (fr, pose)) in frames.by_ref().take(rigid::LANES).enumerate() {
                        if keep_measured {
                            // The markers measured in this frame are kept as measured: hold the
                            // estimated ones to them, not to the map's guess of them.
                            let miss = take.frame_missing(fr);
                            for (p, h) in masks[l].iter_mut().enumerate() {
                                *h = held[p] || !miss[p];
                                if !miss[p] {
                                    pose[3 * p..3 * p + 3]
                                        .copy_from_slice(&take.pose(fr)[3 * p..3 * p + 3]);
                                }
                            }
                        }
                        block.push(pose);
                    }
                    let mine: [&[bool]; rigid::LANES] = std::array::from_fn(|l| &masks[l][..]);
                    let k = block.len();
                    model
                        .rigid
                        .project_block(&mut block, &mine[..k], target, scratch);
                }
            },
        );
}

/// Gap filling's ridge: a little keeps coefficients sane when the present markers barely see
/// an axis.
const SUBSPACE_RIDGE: Ridge = Ridge {
    relative: 1e-3,
    absolute: 1e-9,
};

/// The leaf whose subspace fits the present markers of `pose` best (`miss` per marker), and
/// the full pose it gives (present markers kept as measured).
fn best_subspace_fit(model: &Model, pose: &[f32], miss: &[bool]) -> (u32, Vec<f32>) {
    let f = model.features();
    let d = model.tree.dim;
    let present = |i: usize| !miss[i / 3];
    let mut best: Option<(f64, u32, Vec<f64>)> = None;
    let mut r = vec![0f64; f];
    for (li, leaf) in model.tree.leaves.iter().enumerate() {
        for ((o, &x), &m) in r.iter_mut().zip(pose).zip(&leaf.mean) {
            *o = x as f64 - m as f64;
        }
        let basis = Basis {
            rows: &leaf.basis[..d * f],
            f,
            orthonormal: true,
            chol: None,
            ridge: SUBSPACE_RIDGE,
        };
        let mut c = vec![0f64; d];
        masked_least_squares(&basis, &r, miss, &mut c);
        let resid: f64 = (0..f)
            .filter(|&i| present(i))
            .map(|i| {
                let fit: f64 = (0..d).map(|k| leaf.basis[k * f + i] as f64 * c[k]).sum();
                (fit - r[i]).powi(2)
            })
            .sum();
        if best.as_ref().is_none_or(|(e, _, _)| resid < *e) {
            best = Some((resid, li as u32, c));
        }
    }
    let (_, leaf_id, c) = best.expect("a model has at least one leaf");
    let leaf = &model.tree.leaves[leaf_id as usize];
    let mut out = pose.to_vec();
    for (j, o) in out.iter_mut().enumerate() {
        if !present(j) {
            let v: f64 = (0..d).map(|k| leaf.basis[k * f + j] as f64 * c[k]).sum();
            *o = (leaf.mean[j] as f64 + v) as f32;
        }
    }
    (leaf_id, out)
}

/// Estimation quality on a set of takes, with the baselines a user would otherwise reach for,
/// computed on the same frames (what `mocapdb eval` reports under `estimate`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct EstimateReport {
    /// Frames evaluated: every model marker present (the truth is known) and the root found.
    pub frames: usize,
    /// Frames left out because a marker was missing.
    pub skipped_frames: usize,
    /// RMS per marker (mm) over all evaluated frames and the markers that were not given: the
    /// model's estimate as served (over time and held to each take's bone lengths,
    /// [`BoneLengths::Take`]).
    pub rms_mm: f64,
    /// RMS (mm) of each marker that was not given, over the evaluated frames, by label.
    pub per_marker_rms_mm: std::collections::BTreeMap<String, f64>,
    /// 95th percentile over frames of the frame's RMS per marker.
    pub p95_frame_rms_mm: f64,
    /// Bones the estimates are held to (the model's rigid bones; 0: none, as in a model from
    /// format 2 or older).
    pub held_bones: usize,
    /// The model's estimate each frame alone, not held to bone lengths ([`BoneLengths::Off`]).
    pub rms_without_bone_lengths_mm: f64,
    /// The model's estimate held to the take's bone lengths, each frame alone
    /// ([`Smoothing::Off`]: what was served before estimates used the neighbouring frames).
    pub rms_each_frame_alone_mm: f64,
    /// One least-squares map over the whole training set (a single-leaf model), as it is: each
    /// frame alone, not held.
    pub baseline_global_linear_rms_mm: f64,
    /// The global map's estimate held to the take's bone lengths the same way as the model's,
    /// each frame alone.
    pub baseline_global_linear_bone_lengths_rms_mm: f64,
    /// The global map's estimate over time and held to the take's bone lengths: exactly as the
    /// model's is served, so the model's share is `rms_mm` against this.
    pub baseline_global_linear_over_time_rms_mm: f64,
    /// The training pose whose principal markers are nearest (among the model's reference poses).
    pub baseline_nearest_neighbor_rms_mm: f64,
    /// Reference poses the nearest-neighbour baseline searched.
    pub reference_frames: usize,
}

/// Evaluates estimation from principal markers on `takes` (normalised against `model`): the
/// model and the global map, each as served (over time, held to the take's bone lengths), held
/// each frame alone, and each frame alone not held, and the nearest reference pose. One take at
/// a time: memory is a take's estimates, not the set's.
pub fn evaluate(model: &Model, takes: &[NormalisedTake]) -> EstimateReport {
    let (m, f) = (model.labels.len(), model.features());
    let pf = &model.tree.principal_features;
    let given: Vec<bool> = (0..m)
        .map(|p| model.principal_markers.contains(&p))
        .collect();
    let others = given.iter().filter(|&&g| !g).count().max(1);
    let model_predict = Predictor::leaves(model, None::<&dyn Correction>);
    let global_predict = Predictor::global(model, None::<&dyn Correction>);
    // Per method, per marker, SSE: model as served, not held, held each frame alone; global
    // map as served, held each frame alone, as it is; nearest pose.
    let mut sse = [(); 7].map(|_| vec![0f64; m]);
    let mut frame_rms = Vec::new();
    let (mut n, mut skipped) = (0usize, 0usize);
    for t in takes {
        let complete: Vec<usize> = (0..t.frames())
            .filter(|&fr| t.root_ok[fr] && !t.frame_missing(fr).iter().any(|&x| x))
            .collect();
        skipped += t.frames() - complete.len();
        if complete.is_empty() {
            continue;
        }
        n += complete.len();
        let served = Options::default();
        let not_held = Options::from(BoneLengths::Off);
        let alone = served.with_time(Smoothing::Off);
        let est = [
            (&model_predict, served),
            (&model_predict, not_held),
            (&model_predict, alone),
            (&global_predict, served),
            (&global_predict, alone),
            (&global_predict, not_held),
        ]
        .map(|(p, opts)| estimate_take(model, t, p, opts, None, false));
        let queries: Vec<f32> = complete
            .iter()
            .flat_map(|&fr| pf.iter().map(move |&c| t.pose(fr)[c]))
            .collect();
        let nearest = nearest_reference(model, &queries, pf.len());
        let reference = &model.reference_poses;
        let err = |pose: &[f32], out: &[f32], p: usize| -> f64 {
            (0..3)
                .map(|a| (pose[3 * p + a] as f64 - out[3 * p + a] as f64).powi(2))
                .sum()
        };
        for (i, &fr) in complete.iter().enumerate() {
            let pose = t.pose(fr);
            let r = nearest[i];
            let mut outs = est
                .each_ref()
                .map(|e| &e.poses[fr * f..(fr + 1) * f])
                .to_vec();
            outs.push(&reference[r * f..(r + 1) * f]);
            let mut frame = 0.0;
            for (k, out) in outs.iter().enumerate() {
                for p in (0..m).filter(|&p| !given[p]) {
                    let e = err(pose, out, p);
                    sse[k][p] += e;
                    if k == 0 {
                        frame += e;
                    }
                }
            }
            frame_rms.push((frame / others as f64).sqrt());
        }
    }
    let total_rms =
        |per_marker: &[f64]| (per_marker.iter().sum::<f64>() / (n.max(1) * others) as f64).sqrt();
    frame_rms.sort_by(|a, b| a.total_cmp(b));
    let p95 = if frame_rms.is_empty() {
        0.0
    } else {
        frame_rms[((frame_rms.len() - 1) as f64 * 0.95).round() as usize]
    };
    EstimateReport {
        frames: n,
        skipped_frames: skipped,
        rms_mm: total_rms(&sse[0]),
        per_marker_rms_mm: (0..m)
            .filter(|&p| !given[p])
            .map(|p| {
                (
                    model.labels[p].clone(),
                    (sse[0][p] / n.max(1) as f64).sqrt(),
                )
            })
            .collect(),
        p95_frame_rms_mm: p95,
        held_bones: model.rigid.bones.len(),
        rms_without_bone_lengths_mm: total_rms(&sse[1]),
        rms_each_frame_alone_mm: total_rms(&sse[2]),
        baseline_global_linear_over_time_rms_mm: total_rms(&sse[3]),
        baseline_global_linear_bone_lengths_rms_mm: total_rms(&sse[4]),
        baseline_global_linear_rms_mm: total_rms(&sse[5]),
        baseline_nearest_neighbor_rms_mm: total_rms(&sse[6]),
        reference_frames: model.reference_poses.len() / f.max(1),
    }
}

/// Index of the reference pose nearest to each query in principal-feature space, by blocked
/// GEMM on `‖r‖² − 2 q·r`.
fn nearest_reference(model: &Model, queries: &[f32], s: usize) -> Vec<usize> {
    let f = model.features();
    let pf = &model.tree.principal_features;
    let nr = model.reference_poses.len() / f.max(1);
    if nr == 0 || s == 0 {
        return vec![0; queries.len() / s.max(1)];
    }
    let refs: Vec<f32> = (0..nr)
        .flat_map(|i| pf.iter().map(move |&c| (i, c)))
        .map(|(i, c)| model.reference_poses[i * f + c])
        .collect();
    let norms: Vec<f32> = refs
        .chunks(s)
        .map(|r| r.iter().map(|v| v * v).sum())
        .collect();
    const BLOCK: usize = 64;
    queries
        .par_chunks(BLOCK * s)
        .flat_map_iter(|qb| {
            let nq = qb.len() / s;
            let mut dots = vec![0f32; nq * nr];
            // SAFETY: `qb` is nq×s, `refs` nr×s (both row-major), `dots` nq×nr; no aliasing.
            unsafe {
                matrixmultiply::sgemm(
                    nq,
                    s,
                    nr,
                    1.0,
                    qb.as_ptr(),
                    s as isize,
                    1,
                    refs.as_ptr(),
                    1,
                    s as isize,
                    0.0,
                    dots.as_mut_ptr(),
                    nr as isize,
                    1,
                );
            }
            (0..nq)
                .map(|q| {
                    let row = &dots[q * nr..(q + 1) * nr];
                    let mut best = (f32::INFINITY, 0);
                    for (r, (&dq, &nrm)) in row.iter().zip(&norms).enumerate() {
                        let d = nrm - 2.0 * dq;
                        if d < best.0 {
                            best = (d, r);
                        }
                    }
                    best.1
                })
                .collect::<Vec<_>>()
        })
        .collect()
}

/// How a frame's missing markers were estimated by [`complete`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Nothing was missing.
    Measured,
    /// §5.2: the tree classified the principal markers, the leaf's map gave the rest.
    PrincipalMap,
    /// Some principal markers missing: least squares in the best-fitting leaf's subspace.
    SubspaceFit,
    /// Root markers missing or too few markers present: left unestimated.
    Undecided,
    /// Gaps with measured frames around them filled by [`crate::fill`] from the marker's
    /// trajectory, the take's other markers and the model.
    Filled,
}

/// A take with every decidable frame completed, in world coordinates.
#[derive(Debug, Clone)]
pub struct Completed {
    /// The model's labels; `missing` is set only on undecided frames' missing samples.
    pub take: Take,
    /// Per frame: the leaf the estimate came from (or the principal markers' leaf of a measured
    /// frame); `None` where there is none.
    pub leaves: Vec<Option<u32>>,
    /// Per frame: how its missing markers were estimated.
    pub methods: Vec<Method>,
}

/// Completes every frame of `take`: measured markers are kept, missing ones estimated from the
/// principal markers when they are all present (the paper's §5.2), else by gap filling.
pub fn complete(model: &Model, take: &Take) -> Result<Completed, ModelError> {
    complete_with(model, take, None::<&dyn Correction>, BoneLengths::Take)
}

/// [`complete`] for a calibrated performer: the estimates from principal markers are corrected
/// by `calibration` (a correction of `model`'s own estimates, not of its global map's); gap
/// filling is not. Estimates from principal markers are made as `lengths` says
/// ([`Options::from`]): `Take`, over time (within each run of frames with every principal
/// marker) and held to bone lengths (a calibration's, else the take's own: each bone's median
/// over the take's estimated frames); `Off`, each frame alone.
pub fn complete_with<C: Correction + ?Sized>(
    model: &Model,
    take: &Take,
    calibration: Option<&C>,
    lengths: BoneLengths,
) -> Result<Completed, ModelError> {
    let norm = model.normalise_take(take)?;
    let out = take
        .select(&model.labels)
        .map_err(|lacking| ModelError::MissingMarkers {
            take: take.name.clone(),
            lacking,
        })?;
    Ok(complete_selected(model, &norm, out, calibration, lengths))
}

/// [`complete_with`] of `take`, already in the model's order (its labels the model's), whose
/// normalisation is `norm`: answered in `take` itself, in parallel over frames, each missing
/// marker written where it goes (no copy of the take, no pose per frame: the service's
/// estimate answers through here, BENCHMARKS.md "Held at the unheld speed, third pass").
pub fn complete_selected<C: Correction + ?Sized>(
    model: &Model,
    norm: &NormalisedTake,
    take: Take,
    calibration: Option<&C>,
    lengths: BoneLengths,
) -> Completed {
    debug_assert_eq!(take.labels, model.labels);
    let mut out = take;
    // Held with the markers each frame measured kept (they are answered as measured).
    let est = calibrated(model, norm, calibration, lengths.into(), true);
    let (m, f) = (model.labels.len(), model.features());
    let d = model.tree.dim;
    let n = norm.frames();
    let mut leaves = vec![None; n];
    let mut methods = vec![Method::Measured; n];
    out.positions_mm
        .par_chunks_mut(f)
        .zip(out.missing.par_chunks_mut(m))
        .zip(leaves.par_iter_mut().zip(methods.par_iter_mut()))
        .enumerate()
        .for_each(|(fr, ((positions, out_missing), (leaf, method)))| {
            let miss = norm.frame_missing(fr);
            if !miss.iter().any(|&x| x) {
                *leaf = est.leaves[fr];
                return;
            }
            if !norm.root_ok[fr] {
                *method = Method::Undecided;
                return;
            }
            let fit;
            let pose: &[f32] = match est.leaves[fr] {
                Some(l) => {
                    (*method, *leaf) = (Method::PrincipalMap, Some(l));
                    &est.poses[fr * f..(fr + 1) * f]
                }
                None => {
                    let present = miss.iter().filter(|&&x| !x).count();
                    if present * 3 < d + 3 {
                        *method = Method::Undecided;
                        return;
                    }
                    let (l, p) = best_subspace_fit(model, norm.pose(fr), miss);
                    (*method, *leaf) = (Method::SubspaceFit, Some(l));
                    fit = p;
                    &fit
                }
            };
            // Each marker to the world on its own (`to_world` is per marker): only the missing,
            // the frame's rotation computed once.
            let root = &norm.roots[fr];
            let sc = root.heading_rad.sin_cos();
            for (p, was) in out_missing.iter_mut().enumerate() {
                if *was {
                    let mut v = [pose[3 * p], pose[3 * p + 1], pose[3 * p + 2]];
                    root.to_world_with(sc, &mut v);
                    positions[3 * p..3 * p + 3].copy_from_slice(&v);
                    *was = false;
                }
            }
        });
    Completed {
        take: out,
        leaves,
        methods,
    }
}
