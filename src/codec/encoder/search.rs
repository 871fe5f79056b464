//! The setting search: coordinate descent over the settings the caller left free, each candidate
//! encoded on sample blocks of the take (in parallel) and the smallest estimated stream kept.
//! It is sized to cost about half an encode of the take: takes under [`SEARCH_MIN_FRAMES`] are
//! coded with the defaults (the search gained 0-5% on them, at 6-12 encodes of the take), longer
//! ones try a few values per axis on a tenth of their frames.

use super::super::options::Steps;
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

/// Takes shorter than this are not searched.
pub(super) const SEARCH_MIN_FRAMES: usize = 2048;
/// Takes at least this long may carry extra motion vectors (their `K·f` bytes pay off only
/// over many frames).
pub(super) const EXTRA_MIN_FRAMES: usize = 8192;

/// Starting from `base`, tries each free axis's values in turn (in parallel) and keeps any that
/// makes the sampled stream smaller; `cap` is the largest correction step the bound allows.
pub(super) fn best_settings(coder: &Coder, base: Params, steps: &Steps, cap: f64) -> Settings {
    let prep = coder.prep;
    if prep.frames < SEARCH_MIN_FRAMES {
        return Settings {
            params: base,
            candidates: 1,
        };
    }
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
            .map(|&v| (axis.tweak)(&best, v).stored())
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

/// The stream size `p` gives, estimated from the sample blocks: their bytes scaled to the
/// take's length, plus the extra vectors.
fn sampled_size(coder: &Coder, blocks: &[std::ops::Range<usize>], p: &Params) -> f64 {
    let (bytes, basis) = coder.sample_bytes(p, blocks);
    let frames: usize = blocks.iter().map(|r| r.len()).sum();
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
        let ks: Vec<f64> = [12usize]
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
            [0.6, 1.0].iter().map(|k| (k * tol).min(cap)).collect(),
            |p, v| Params {
                s_r: v,
                ..p.clone()
            },
            false,
        ));
    }
    if steps.hysteresis.is_none() {
        axes.push(axis(
            vec![0.8],
            |p, v| Params {
                hysteresis: v,
                ..p.clone()
            },
            false,
        ));
    }
    axes.push(axis(
        vec![1.0],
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

/// Four blocks spread over the take, a tenth of its frames in all (at most 4 × 256).
fn sample_blocks(n: usize) -> Vec<std::ops::Range<usize>> {
    const COUNT: usize = 4;
    let block = (n / (10 * COUNT)).clamp(1, 256);
    if n <= block * COUNT {
        return std::iter::once(0..n).collect();
    }
    (0..COUNT)
        .map(|i| {
            let s = i * (n - block) / (COUNT - 1);
            s..s + block
        })
        .collect()
}
