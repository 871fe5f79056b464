//! The choice of the shrinkage `τ` by cross-validation over whole takes (or performers): a
//! tree fitted per fold, the held-out estimation error from the principal markers over the
//! other markers, for each `τ` of [`TAU_GRID`] and for the global map in every leaf.

use super::effects::{map_stats, performer_groups, take_performers};
use super::leaf_maps;
use super::linalg::Rows;
use super::linear_map::LinearMap;
use super::tree::{self, Tree};
use super::{non_principal_mask, squared_error, CvPoint, Progress, Shrinkage};
use super::{TrainConfig, TrainingSet, TAU_GRID};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The shrinkage `cfg` asks for, with the cross-validation that chose it (none for a fixed
/// one, or for `Auto` on one take: nothing to hold out, so a moderate default).
pub(super) fn choose_shrinkage(
    set: &TrainingSet,
    pf: &[usize],
    cfg: &TrainConfig,
    progress: &dyn Progress,
) -> (Shrinkage, Vec<CvPoint>, Option<CvFolds>) {
    match cfg.shrinkage {
        Shrinkage::Auto if set.takes.len() >= 2 && cfg.cv_folds >= 2 => {
            let (cv, by) = cross_validate(set, pf, cfg, progress);
            let best = cv
                .iter()
                .min_by(|a, b| a.rms_mm.total_cmp(&b.rms_mm))
                .expect("non-empty grid");
            let s = best.tau.map_or(Shrinkage::Global, Shrinkage::Fixed);
            (s, cv, Some(by))
        }
        Shrinkage::Auto => (Shrinkage::Fixed(100.0), Vec::new(), None),
        s => (s, Vec::new(), None),
    }
}

/// Whether the cross-validation folds hold out performers or takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CvFolds {
    /// Every used take's performer is known and there are at least as many performers as
    /// folds (and at least 3): a fold holds out whole performers, so τ is chosen for people the
    /// model has not seen.
    Performer,
    /// Otherwise: whole takes, round-robin.
    Take,
}

/// The fold of each used take (`usize::MAX` for unused), the fold count, and how they were made.
fn cv_folds(set: &TrainingSet, used: &[bool], cfg: &TrainConfig) -> (Vec<usize>, usize, CvFolds) {
    let mut fold_of = vec![usize::MAX; set.takes.len()];
    let n_used = used.iter().filter(|&&u| u).count();
    let folds = cfg.cv_folds.min(n_used).max(1);
    let performers = take_performers(set, cfg.group_by.as_ref());
    let mut distinct: Vec<&String> = performers
        .iter()
        .zip(used)
        .filter(|(_, &u)| u)
        .filter_map(|(p, _)| p.as_ref())
        .collect();
    distinct.sort();
    distinct.dedup();
    let all_known = performers.iter().zip(used).all(|(p, &u)| !u || p.is_some());
    if !cfg.cv_by_take && all_known && distinct.len() >= folds.max(3) {
        for (t, &u) in used.iter().enumerate() {
            if u {
                let p = performers[t].as_ref().expect("known");
                fold_of[t] = distinct.binary_search(&p).expect("listed") % folds;
            }
        }
        return (fold_of, folds, CvFolds::Performer);
    }
    let mut next = 0;
    for (t, &u) in used.iter().enumerate() {
        if u {
            fold_of[t] = next % folds;
            next += 1;
        }
    }
    (fold_of, folds, CvFolds::Take)
}

/// Held-out estimation error for each shrinkage in [`TAU_GRID`] and for the global map, with
/// folds that hold out whole takes or performers ([`cv_folds`]).
fn cross_validate(
    set: &TrainingSet,
    pf: &[usize],
    cfg: &TrainConfig,
    progress: &dyn Progress,
) -> (Vec<CvPoint>, CvFolds) {
    let rows = set.rows();
    // On a large set, cross-validate on a subset of whole takes: τ counts pseudo-frames against
    // leaf sizes, which ε and min_leaf_frames set, not the size of the set.
    let mut used = vec![set.frames() <= cfg.cv_max_frames; set.takes.len()];
    if set.frames() > cfg.cv_max_frames {
        let mut order: Vec<usize> = (0..set.takes.len()).collect();
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(cfg.tree.seed);
        rand::seq::SliceRandom::shuffle(order.as_mut_slice(), &mut rng);
        let mut frames = 0;
        for t in order {
            if frames >= cfg.cv_max_frames {
                break;
            }
            used[t] = true;
            frames += set.takes[t].frames - set.takes[t].dropped_frames;
        }
    }
    let (fold_of, folds, folds_by) = cv_folds(set, &used, cfg);
    let groups = performer_groups(set, cfg);
    let m_out = (set.labels.len() - pf.len() / 3).max(1);
    progress.stage("cross-validation", (set.frames() * (folds - 1)) as u64);
    let advance = |k: u64| progress.advance(k);
    let candidates: Vec<Shrinkage> = TAU_GRID
        .iter()
        .map(|&t| Shrinkage::Fixed(t))
        .chain(std::iter::once(Shrinkage::Global))
        .collect();
    // Folds run in parallel; results are added in fold order, so the sum is deterministic.
    let per_fold: Vec<(Vec<f64>, usize)> = (0..folds)
        .into_par_iter()
        .map(|fold| {
            let (mut test, mut train) = (Vec::new(), Vec::new());
            for i in 0..set.frames() as u32 {
                match fold_of[set.frame_take[i as usize] as usize] {
                    usize::MAX => {}
                    f if f == fold => test.push(i),
                    _ => train.push(i),
                }
            }
            if test.is_empty() || train.is_empty() {
                return (vec![0.0; candidates.len()], 0);
            }
            let of_frame = groups.as_ref().map(|g| g.of_frame.as_slice());
            let tree::Fitted { tree, stats, .. } =
                tree::fit_grouped(rows, &train, pf, &cfg.tree, of_frame, &advance);
            // Performer effects from the fold's training frames only: held-out people get none.
            let (global, stats) = map_stats(stats, rows, &train, groups.as_ref(), pf, cfg);
            let sse = candidates
                .par_iter()
                .map(|&s| {
                    let maps = leaf_maps(&tree, &stats, &global, s);
                    estimate_sse(&tree, &maps, rows, &test, pf)
                })
                .collect();
            (sse, test.len())
        })
        .collect();
    let mut sse = vec![0.0; candidates.len()];
    let mut count = 0usize;
    for (fold_sse, n) in per_fold {
        for (acc, v) in sse.iter_mut().zip(fold_sse) {
            *acc += v;
        }
        count += n;
    }
    let denom = (count * m_out).max(1) as f64;
    let points = TAU_GRID
        .iter()
        .map(|&t| Some(t))
        .chain(std::iter::once(None))
        .zip(sse)
        .map(|(tau, s)| CvPoint {
            tau,
            rms_mm: (s / denom).sqrt(),
        })
        .collect();
    (points, folds_by)
}

/// Sum of squared errors over non-principal features of estimating `idx` frames with `maps`.
fn estimate_sse(tree: &Tree, maps: &[LinearMap], rows: Rows, idx: &[u32], pf: &[usize]) -> f64 {
    let mask = non_principal_mask(rows.dim, pf);
    let parts: Vec<f64> = idx
        .par_chunks(4096)
        .map(|chunk| {
            let mut s = Vec::with_capacity(pf.len());
            let mut out = vec![0f32; rows.dim];
            let mut sse = 0.0;
            for &i in chunk {
                let pose = rows.row(i as usize);
                s.clear();
                s.extend(pf.iter().map(|&c| pose[c]));
                let leaf = tree.classify(&s);
                maps[leaf as usize].predict(&s, &mut out);
                sse += squared_error(pose, &out, &mask);
            }
            sse
        })
        .collect();
    parts.iter().sum()
}
