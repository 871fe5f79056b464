//! Per-marker corrections: which markers of a frame the encoder corrects (the largest errors
//! first, then the exact check on the emitted f32 coordinates), and a rough cost to choose
//! between a carry and a reset frame.

use super::super::geometry::round_i64;
use super::super::root::Root;
use super::super::syntax::{emit, Corrections};

/// One frame's target: the pose to reach (local for normalised frames, world otherwise), the
/// take's world coordinates, its decoded root and missing mask, and `slack`: a bound on how much
/// the f32 rounding of the output can move the frame's error norm (mm).
pub(super) struct Target<'a> {
    pub pose: &'a [f64],
    pub world: &'a [f64],
    pub root: Option<&'a Root>,
    pub miss: &'a [bool],
    pub slack: f64,
}

/// Chooses per-marker corrections of `x` toward the target with step `step`: none if the frame is
/// within the budget, else the largest errors first until the squared error is at most
/// `hysteresis × budget`; then the exact check on the emitted f32 world coordinates, correcting
/// more markers while it fails. Applies them to `x` and returns them sorted by marker.
pub(super) fn choose_corrections(
    t: &Target,
    tol: f64,
    step: f64,
    hysteresis: f64,
    x: &mut [f64],
) -> Corrections {
    let present = t.miss.iter().filter(|&&v| !v).count();
    let budget = present as f64 * tol * tol;
    // Per present marker, its squared error and index as one sort key (below).
    let mut err: Vec<u128> = Vec::with_capacity(t.miss.len());
    let mut total = 0.0;
    for (j, &miss) in t.miss.iter().enumerate() {
        if miss {
            continue;
        }
        let e2: f64 = (0..3)
            .map(|a| (t.pose[3 * j + a] - x[3 * j + a]).powi(2))
            .sum();
        total += e2;
        err.push(descending_key(e2, j));
    }
    let exact = |x: &[f64]| -> f64 {
        let mut s = 0.0;
        for (j, &miss) in t.miss.iter().enumerate() {
            if miss {
                continue;
            }
            let o = emit(t.root, &x[3 * j..3 * j + 3]);
            for a in 0..3 {
                s += (o[a] as f64 - t.world[3 * j + a]).powi(2);
            }
        }
        s
    };
    // Within the budget for sure, or after checking the emitted coordinates.
    let within = |total: f64, x: &[f64]| {
        total.max(0.0).sqrt() + t.slack <= budget.sqrt() || (total <= budget && exact(x) <= budget)
    };
    let mut corr: Corrections = Vec::new();
    if within(total, x) {
        return corr;
    }
    // The largest errors first, equal ones by marker: the order a stable sort of the errors
    // (built by marker) gives, so the stream is the same, as one integer key a marker (no
    // comparison closure: the sort was 10% of a short C3D take's encode). The [`PARTIAL`]
    // smallest keys are sorted first, the rest only if the frame needs more (the keys are
    // distinct, so this is the full sort's order).
    let mut sorted = PARTIAL.min(err.len());
    if sorted < err.len() {
        err.select_nth_unstable(sorted - 1);
    }
    err[..sorted].sort_unstable();
    let marker = |k: u128| k as u64 as usize;
    let fix = |j: usize, x: &mut [f64], corr: &mut Corrections| -> f64 {
        let mut v = [0i64; 3];
        let (mut old, mut new) = (0.0, 0.0);
        for a in 0..3 {
            let e = t.pose[3 * j + a] - x[3 * j + a];
            v[a] = round_i64(e / step);
            old += e * e;
            new += (e - v[a] as f64 * step).powi(2);
        }
        if v == [0; 3] {
            return 0.0;
        }
        for a in 0..3 {
            x[3 * j + a] += v[a] as f64 * step;
        }
        corr.push((j, v));
        new - old
    };
    let goal = hysteresis * budget;
    let mut i = 0;
    let next = |i: usize, err: &mut [u128], sorted: &mut usize| {
        if i == *sorted {
            err[i..].sort_unstable();
            *sorted = err.len();
        }
        marker(err[i])
    };
    while i < err.len() && total > goal {
        total += fix(next(i, &mut err, &mut sorted), x, &mut corr);
        i += 1;
    }
    while i < err.len() && !within(total, x) {
        total += fix(next(i, &mut err, &mut sorted), x, &mut corr);
        i += 1;
    }
    // Each marker is corrected at most once: the keys are distinct.
    corr.sort_unstable_by_key(|c| c.0);
    corr
}

/// Markers of a frame sorted by error before the corrections start (the rest sorted when more
/// are needed): a 30 fps C3D frame (07_01, 07_12) corrects 13-17 of its 41 on average.
const PARTIAL: usize = 20;

/// A key whose ascending order is `e2` descending by [`f64::total_cmp`], then `j` ascending.
#[inline]
fn descending_key(e2: f64, j: usize) -> u128 {
    // `total_cmp` compares these bits as an i64; flipping the sign bit orders them as a u64.
    let b = e2.to_bits() as i64;
    let t = b ^ ((((b >> 63) as u64) >> 1) as i64);
    let ascending = (t as u64) ^ (1 << 63);
    ((!ascending as u128) << 64) | j as u128
}

/// Rough bit cost of corrections and coded integers, to choose between carry and reset.
pub(super) fn cost_estimate(corr: &Corrections, ints: &[i64]) -> f64 {
    let bits = |v: i64| {
        if v == 0 {
            0.5
        } else {
            2.5 + 2.0 * (63 - v.unsigned_abs().leading_zeros()) as f64
        }
    };
    let c: f64 = corr
        .iter()
        .map(|(_, v)| 3.0 + v.iter().map(|&a| bits(a)).sum::<f64>())
        .sum();
    c + ints.iter().map(|&v| bits(v)).sum::<f64>()
}

#[cfg(test)]
mod tests {
    use super::descending_key;

    #[test]
    fn the_sort_key_orders_as_total_cmp_descending_then_marker() {
        let vals = [
            0.0,
            -0.0,
            1.0,
            1.0,
            0.5,
            f64::INFINITY,
            f64::NAN,
            -f64::NAN,
            f64::MIN_POSITIVE,
            5e-324,
            -3.0,
            1e300,
            2.0,
            2.0,
        ];
        let mut by_cmp: Vec<(f64, usize)> = vals.iter().copied().zip(0..).collect();
        by_cmp.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let mut by_key: Vec<(u128, usize)> = vals
            .iter()
            .enumerate()
            .map(|(j, &v)| (descending_key(v, j), j))
            .collect();
        by_key.sort_unstable();
        let a: Vec<usize> = by_cmp.iter().map(|v| v.1).collect();
        let b: Vec<usize> = by_key.iter().map(|v| v.1).collect();
        assert_eq!(a, b);
    }
}
