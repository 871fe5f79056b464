//! The setting search: coordinate descent over the settings the caller left free, each candidate
//! encoded on sample blocks of the take (in parallel) and the smallest estimated stream kept.

use super::super::options::{Entropy, Steps};
use super::super::syntax::Params;
use super::Coder;
use rayon::prelude::*;

/// The settings chosen and how many were encoded (on sample blocks) to choose them.
pub(super) struct Settings {
    pub params: Params,
    pub candidates: usize,
}

/// One axis of the descent: values to try, how one applies to the best settings so far, and
/// whether it only matters with extra vectors.
struct Axis {
    values: Vec<f64>,
    tweak: fn(&Params, f64) -> Params,
    needs_extra: bool,
}

/// Starting from `base`, tries each free axis's values in turn (in parallel) and keeps any that
/// makes the sampled stream smaller; `cap` is the largest correction step the bound allows.
pub(super) fn best_settings(coder: &Coder, base: Params, steps: &Steps, cap: f64) -> Settings {
    let prep = coder.prep;
    let blocks = sample_blocks(prep.frames);
    let cost = |p: &Params| sampled_size(coder, &blocks, p);
    let mut candidates = 1usize;
    let mut best_cost = cost(&base);
    let mut best = base;
    let k_all = prep.extra.len() / coder.g.f.max(1);
    for axis in axes(steps, best.tolerance, cap, k_all) {
        if axis.needs_extra && best.extra_k == 0 {
            continue;
        }
        let trials: Vec<Params> = axis
            .values
            .iter()
            .map(|&v| (axis.tweak)(&best, v))
            .filter(|p| *p != best)
            .collect();
        candidates += trials.len();
        let costs: Vec<f64> = trials.par_iter().map(&cost).collect();
        for (p, c) in trials.into_iter().zip(costs) {
            if c < best_cost {
                best_cost = c;
                best = p;
            }
        }
    }
    Settings {
        params: best,
        candidates,
    }
}

/// The stream size `p` gives, estimated from the sample blocks: their section bytes scaled to
/// the take's length, plus the extra vectors.
fn sampled_size(coder: &Coder, blocks: &[std::ops::Range<usize>], p: &Params) -> f64 {
    let mut bytes = 0usize;
    let mut frames = 0usize;
    let mut basis = 0usize;
    for r in blocks {
        let (sections, _, b) = coder.sections(p, r.clone());
        bytes += match coder.entropy {
            Entropy::Range => sections.iter().map(|s| s.len()).sum::<usize>(),
            Entropy::Zstd => sections
                .iter()
                .map(|s| zstd::bulk::compress(s, 19).map_or(s.len(), |c| c.len()))
                .sum(),
        };
        frames += r.len();
        basis = b.len();
    }
    bytes as f64 * coder.prep.frames as f64 / frames.max(1) as f64 + basis as f64
}

/// The axes, in the order they are descended; settings given in `steps` are not searched.
fn axes(steps: &Steps, tol: f64, cap: f64, k_all: usize) -> Vec<Axis> {
    let axis = |values: Vec<f64>, tweak: fn(&Params, f64) -> Params, needs_extra: bool| Axis {
        values,
        tweak,
        needs_extra,
    };
    let mut axes: Vec<Axis> = Vec::new();
    if steps.extra_vectors.is_none() {
        let ks: Vec<f64> = [6usize, 12, 24]
            .into_iter()
            .filter(|&k| k <= k_all)
            .map(|k| k as f64)
            .collect();
        axes.push(axis(
            ks,
            |p, v| Params {
                extra_k: v as usize,
                ..p.clone()
            },
            false,
        ));
    }
    if steps.extra_mm.is_none() {
        axes.push(axis(
            vec![0.5 * tol, 2.0 * tol],
            |p, v| Params {
                s_e: v,
                ..p.clone()
            },
            true,
        ));
    }
    if steps.residual_mm.is_none() {
        axes.push(axis(
            [0.6, 1.0, 1.15]
                .iter()
                .map(|k| (k * tol).min(cap))
                .collect(),
            |p, v| Params {
                s_r: v,
                ..p.clone()
            },
            false,
        ));
    }
    if steps.coef_mm.is_none() {
        axes.push(axis(
            vec![1.0 * tol, 4.0 * tol],
            |p, v| Params {
                s_c: v,
                ..p.clone()
            },
            false,
        ));
    }
    if steps.hysteresis.is_none() {
        axes.push(axis(
            vec![0.3, 0.7],
            |p, v| Params {
                hysteresis: v,
                ..p.clone()
            },
            false,
        ));
    }
    axes.push(axis(
        vec![2.0],
        |p, v| Params {
            coef_order: v as u8,
            ..p.clone()
        },
        false,
    ));
    axes.push(axis(
        vec![1.0],
        |p, v| Params {
            extra_order: v as u8,
            ..p.clone()
        },
        true,
    ));
    axes
}

/// Up to four blocks of 300 frames spread over the take (the whole take when short).
fn sample_blocks(n: usize) -> Vec<std::ops::Range<usize>> {
    const BLOCK: usize = 300;
    const COUNT: usize = 4;
    if n <= BLOCK * COUNT {
        return std::iter::once(0..n).collect();
    }
    (0..COUNT)
        .map(|i| {
            let s = i * (n - BLOCK) / (COUNT - 1);
            s..s + BLOCK
        })
        .collect()
}
