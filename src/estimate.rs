//! §5.2 full-pose estimation from principal markers, and (beyond the paper) gap filling.
//!
//! The principal functions are [`from_principal`]: classify each frame by the tree from its
//! principal markers and apply the leaf's map `T`; and [`complete`]: keep the measured markers
//! and estimate the missing ones, by the map when every principal marker is present, else (gap
//! filling) by a ridge least-squares fit of the present markers in the best leaf's `d`-dim
//! subspace. Frames with too little to decide are reported, not guessed.

use crate::calibration::Calibration;
use crate::model::linalg::{masked_least_squares, Basis, Ridge};
use crate::model::{Model, ModelError, NormalisedTake};
use crate::take::Take;
use rayon::prelude::*;

/// Full normalised poses estimated from principal markers.
pub struct Estimated {
    /// `frames × f`; zeros where `leaves` is `None`.
    pub poses: Vec<f32>,
    /// The leaf each frame was classified into; `None` where its root or a principal marker is
    /// missing.
    pub leaves: Vec<Option<u32>>,
}

/// Estimates every usable frame of `take` from its principal markers alone.
pub fn from_principal(model: &Model, take: &NormalisedTake) -> Estimated {
    from_principal_with(model, take, None)
}

/// [`from_principal`], each estimate corrected by a performer's calibration when given.
pub fn from_principal_with(
    model: &Model,
    take: &NormalisedTake,
    calibration: Option<&Calibration>,
) -> Estimated {
    let f = model.features();
    let mut poses = vec![0f32; take.frames() * f];
    let mut leaves = vec![None; take.frames()];
    const CHUNK: usize = 1024;
    poses
        .par_chunks_mut(f * CHUNK)
        .zip(leaves.par_chunks_mut(CHUNK))
        .enumerate()
        .for_each(|(c, (out, lv))| {
            let mut s = Vec::with_capacity(model.tree.principal_features.len());
            for (k, (out, leaf)) in out.chunks_mut(f).zip(lv.iter_mut()).enumerate() {
                let fr = c * CHUNK + k;
                let usable = model.classifiable(take, fr);
                if usable {
                    model.principal_of(take.pose(fr), &mut s);
                    *leaf = Some(model.estimate(&s, out));
                    if let Some(c) = calibration {
                        c.correct(&s, out);
                    }
                }
            }
        });
    Estimated { poses, leaves }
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
    /// RMS per marker (mm) over all evaluated frames and the markers that were not given.
    pub rms_mm: f64,
    /// RMS (mm) of each marker that was not given, over the evaluated frames, by label.
    pub per_marker_rms_mm: std::collections::BTreeMap<String, f64>,
    /// 95th percentile over frames of the frame's RMS per marker.
    pub p95_frame_rms_mm: f64,
    /// One least-squares map over the whole training set (a single-leaf model).
    pub baseline_global_linear_rms_mm: f64,
    /// The training pose whose principal markers are nearest (among the model's reference poses).
    pub baseline_nearest_neighbor_rms_mm: f64,
    /// Reference poses the nearest-neighbour baseline searched.
    pub reference_frames: usize,
}

/// A way to estimate frame `i` from its principal features into a full pose.
type EstimateFn<'a> = dyn Fn(usize, &[f32], &mut [f32]) + Sync + 'a;

/// Evaluates estimation from principal markers on `takes` (normalised against `model`).
pub fn evaluate(model: &Model, takes: &[NormalisedTake]) -> EstimateReport {
    let (m, f) = (model.labels.len(), model.features());
    let pf = &model.tree.principal_features;
    let given: Vec<bool> = (0..m)
        .map(|p| model.principal_markers.contains(&p))
        .collect();
    let mut truth = Vec::new();
    let mut skipped = 0;
    for t in takes {
        for fr in 0..t.frames() {
            if t.root_ok[fr] && !t.frame_missing(fr).iter().any(|&x| x) {
                truth.extend_from_slice(t.pose(fr));
            } else {
                skipped += 1;
            }
        }
    }
    let n = truth.len() / f.max(1);
    let queries: Vec<f32> = (0..n)
        .flat_map(|i| pf.iter().map(move |&c| (i, c)))
        .map(|(i, c)| truth[i * f + c])
        .collect();
    // Per-marker squared errors of one method over all frames, and each frame's mean.
    let score = |estimate: &EstimateFn| -> (Vec<f64>, Vec<f64>) {
        let per_frame: Vec<(Vec<f64>, f64)> = (0..n)
            .into_par_iter()
            .map_init(
                || vec![0f32; f],
                |out, i| {
                    let s = &queries[i * pf.len()..(i + 1) * pf.len()];
                    estimate(i, s, out);
                    let pose = &truth[i * f..(i + 1) * f];
                    let mut e = vec![0f64; m];
                    let mut sum = 0.0;
                    for p in (0..m).filter(|&p| !given[p]) {
                        e[p] = (0..3)
                            .map(|a| (pose[3 * p + a] as f64 - out[3 * p + a] as f64).powi(2))
                            .sum();
                        sum += e[p];
                    }
                    (e, sum)
                },
            )
            .collect();
        let mut per_marker = vec![0f64; m];
        let mut frame_rms = Vec::with_capacity(n);
        let others = given.iter().filter(|&&g| !g).count().max(1) as f64;
        for (e, sum) in per_frame {
            for (a, b) in per_marker.iter_mut().zip(e) {
                *a += b;
            }
            frame_rms.push((sum / others).sqrt());
        }
        (per_marker, frame_rms)
    };
    let total_rms = |per_marker: &[f64]| {
        let others = given.iter().filter(|&&g| !g).count().max(1);
        (per_marker.iter().sum::<f64>() / (n.max(1) * others) as f64).sqrt()
    };
    let (model_pm, mut frame_rms) = score(&|_, s, out| {
        model.estimate(s, out);
    });
    let (global_pm, _) = score(&|_, s, out| model.global_map.predict(s, out));
    let reference = &model.reference_poses;
    let nearest = nearest_reference(model, &queries, pf.len());
    let (nn_pm, _) = score(&|i, _, out| {
        let r = nearest[i];
        out.copy_from_slice(&reference[r * f..(r + 1) * f]);
    });
    frame_rms.sort_by(|a, b| a.total_cmp(b));
    let p95 = if frame_rms.is_empty() {
        0.0
    } else {
        frame_rms[((frame_rms.len() - 1) as f64 * 0.95).round() as usize]
    };
    EstimateReport {
        frames: n,
        skipped_frames: skipped,
        rms_mm: total_rms(&model_pm),
        per_marker_rms_mm: (0..m)
            .filter(|&p| !given[p])
            .map(|p| {
                (
                    model.labels[p].clone(),
                    (model_pm[p] / n.max(1) as f64).sqrt(),
                )
            })
            .collect(),
        p95_frame_rms_mm: p95,
        baseline_global_linear_rms_mm: total_rms(&global_pm),
        baseline_nearest_neighbor_rms_mm: total_rms(&nn_pm),
        reference_frames: reference.len() / f.max(1),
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
    complete_with(model, take, None)
}

/// [`complete`] for a calibrated performer: the estimates from principal markers are corrected
/// by `calibration` (a [`Target::Model`](crate::calibration::Target) calibration of `model`);
/// gap filling is not.
pub fn complete_with(
    model: &Model,
    take: &Take,
    calibration: Option<&Calibration>,
) -> Result<Completed, ModelError> {
    let norm = model.normalise_take(take)?;
    let est = from_principal_with(model, &norm, calibration);
    let (m, f) = (model.labels.len(), model.features());
    let d = model.tree.dim;
    let per_frame: Vec<(Method, Option<u32>, Option<Vec<f32>>)> = (0..norm.frames())
        .into_par_iter()
        .map(|fr| {
            let miss = norm.frame_missing(fr);
            if !miss.iter().any(|&x| x) {
                return (Method::Measured, est.leaves[fr], None);
            }
            if !norm.root_ok[fr] {
                return (Method::Undecided, None, None);
            }
            let (method, leaf, mut pose) = match est.leaves[fr] {
                Some(leaf) => (
                    Method::PrincipalMap,
                    leaf,
                    est.poses[fr * f..(fr + 1) * f].to_vec(),
                ),
                None => {
                    let present = miss.iter().filter(|&&x| !x).count();
                    if present * 3 < d + 3 {
                        return (Method::Undecided, None, None);
                    }
                    let (leaf, pose) = best_subspace_fit(model, norm.pose(fr), miss);
                    (Method::SubspaceFit, leaf, pose)
                }
            };
            norm.roots[fr].to_world(&mut pose);
            (method, Some(leaf), Some(pose))
        })
        .collect();
    let mut out = take
        .select(&model.labels)
        .map_err(|lacking| ModelError::MissingMarkers {
            take: take.name.clone(),
            lacking,
        })?;
    let mut leaves = Vec::with_capacity(per_frame.len());
    let mut methods = Vec::with_capacity(per_frame.len());
    for (fr, (method, leaf, pose)) in per_frame.into_iter().enumerate() {
        if let Some(pose) = pose {
            for p in 0..m {
                if out.missing[fr * m + p] {
                    out.positions_mm[fr * f + 3 * p..fr * f + 3 * p + 3]
                        .copy_from_slice(&pose[3 * p..3 * p + 3]);
                    out.missing[fr * m + p] = false;
                }
            }
        }
        leaves.push(leaf);
        methods.push(method);
    }
    Ok(Completed {
        take: out,
        leaves,
        methods,
    })
}
