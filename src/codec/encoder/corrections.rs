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
    corrections_within(t, tol, step, hysteresis, x, None)
        .expect("corrections without a cost to beat")
}

/// A candidate frame's cost to beat: it is chosen only if its integers' cost `ints` plus its
/// corrections' ([`cost_estimate`]) is at most `beat`.
#[derive(Clone, Copy)]
pub(super) struct Beat {
    pub ints: f64,
    pub beat: f64,
}

/// [`choose_corrections`], or `None` once the corrections it would choose are sure to cost more
/// than `beat` allows (the caller's candidate then loses, so the choice is the same as choosing
/// them all; `x` is then left part-corrected). Sure: the markers the greedy loop must correct
/// before it can stop ([`forced_corrections`], counted before the sort), at
/// [`MIN_CORRECTION_BITS`] each, plus what the corrections made so far cost exactly, checked
/// again after each one.
pub(super) fn choose_corrections_within(
    t: &Target,
    tol: f64,
    step: f64,
    hysteresis: f64,
    x: &mut [f64],
    beat: Beat,
) -> Option<Corrections> {
    corrections_within(t, tol, step, hysteresis, x, Some(beat))
}

fn corrections_within(
    t: &Target,
    tol: f64,
    step: f64,
    hysteresis: f64,
    x: &mut [f64],
    beat: Option<Beat>,
) -> Option<Corrections> {
    let present = t.miss.iter().filter(|&&v| !v).count();
    let budget = present as f64 * tol * tol;
    let (mut err, e2_of, mut total) = marker_errors(t, x, beat.is_some());
    let exact = |x: &[f64]| emitted_error2(t, x);
    // Within the budget for sure, or after checking the emitted coordinates.
    let within = |total: f64, x: &[f64]| {
        total.max(0.0).sqrt() + t.slack <= budget.sqrt() || (total <= budget && exact(x) <= budget)
    };
    let mut corr: Corrections = Vec::new();
    if within(total, x) {
        return Some(corr);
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
    let goal = hysteresis * budget;
    let big = BIG_OF_STEP2 * step * step;
    // At least this many of the markers must be corrected (each of them a marker above `big`).
    let forced = match beat {
        Some(b) => {
            let present = err.iter().map(|&k| e2_of[marker(k)]);
            let forced = forced_corrections(present, total, goal, big);
            if b.ints + MIN_CORRECTION_BITS * forced as f64 > b.beat {
                return None;
            }
            forced
        }
        None => 0,
    };
    // Whether the corrections so far (`spent` bits, `bigs` of the markers reached above `big`)
    // and those still forced cost more than `beat` allows.
    let lost = |spent: f64, bigs: usize| match beat {
        Some(b) => {
            b.ints + spent + MIN_CORRECTION_BITS * forced.saturating_sub(bigs) as f64 > b.beat
        }
        None => false,
    };
    let fix = |j: usize, x: &mut [f64], corr: &mut Corrections| fix_marker(t, step, j, x, corr);
    let n = err.len();
    let next = |i: usize, err: &mut [u128], sorted: &mut usize| {
        if i == *sorted {
            err[i..].sort_unstable();
            *sorted = err.len();
        }
        marker(err[i])
    };
    let mut i = 0;
    let (mut spent, mut bigs) = (0.0f64, 0usize);
    // One marker corrected, the cost so far counted; false once the candidate has lost.
    let mut step_once = |i: usize, x: &mut [f64], total: &mut f64, corr: &mut Corrections| {
        let before = corr.len();
        let j = next(i, &mut err, &mut sorted);
        *total += fix(j, x, corr);
        if beat.is_none() {
            return true;
        }
        bigs += (e2_of[j] > big) as usize;
        if corr.len() > before {
            spent += correction_bits(&corr[before].1);
        }
        !lost(spent, bigs)
    };
    while i < n && total > goal {
        if !step_once(i, x, &mut total, &mut corr) {
            return None;
        }
        i += 1;
    }
    while i < n && !within(total, x) {
        if !step_once(i, x, &mut total, &mut corr) {
            return None;
        }
        i += 1;
    }
    // Each marker is corrected at most once: the keys are distinct.
    corr.sort_unstable_by_key(|c| c.0);
    Some(corr)
}

/// Per present marker of `x` against the target: its squared error and index as one sort key
/// ([`descending_key`]); per marker by index, its squared error when `by_marker` (else empty);
/// and their sum.
fn marker_errors(t: &Target, x: &[f64], by_marker: bool) -> (Vec<u128>, Vec<f64>, f64) {
    let mut err: Vec<u128> = Vec::with_capacity(t.miss.len());
    let mut e2_of = if by_marker {
        vec![0.0f64; t.miss.len()]
    } else {
        Vec::new()
    };
    let mut total = 0.0;
    for (j, &miss) in t.miss.iter().enumerate() {
        if miss {
            continue;
        }
        let e2: f64 = (0..3)
            .map(|a| (t.pose[3 * j + a] - x[3 * j + a]).powi(2))
            .sum();
        total += e2;
        if let Some(o) = e2_of.get_mut(j) {
            *o = e2;
        }
        err.push(descending_key(e2, j));
    }
    (err, e2_of, total)
}

/// Squared error of the f32 world coordinates `x` emits, over the present markers.
fn emitted_error2(t: &Target, x: &[f64]) -> f64 {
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
}

/// Corrects marker `j` of `x` by its error rounded to steps (pushed to `corr` unless all
/// zero); the change of the frame's squared error.
fn fix_marker(t: &Target, step: f64, j: usize, x: &mut [f64], corr: &mut Corrections) -> f64 {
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
}

/// The least [`cost_estimate`] of one correction: three bits of flag and index, one integer
/// not zero (2.5) and two that may be (0.5 each).
const MIN_CORRECTION_BITS: f64 = 6.5;

/// A marker whose squared error is above this many step² has a coordinate off by more than half
/// a step (0.75 exactly, with a margin for the rounding of the squares), which rounds to a
/// correction not zero.
const BIG_OF_STEP2: f64 = 0.76;

/// How many markers the greedy loop is sure to correct, from the present markers' squared
/// errors `e2` (any order), their sum `total`, the `goal` the loop stops at and `big`
/// ([`BIG_OF_STEP2`]·step²). A correction takes at most a marker's whole error off the total,
/// so the loop cannot stop while the errors of the markers not yet reached sum to more than
/// the goal: the markers it never reaches are a run of the smallest errors summing to at most
/// the goal (a relative margin of 1e-9 covers the rounding of the running total). Such a run
/// has fewer than `c` errors above goal/c, so at most `c - 1 + #{e2 ≤ goal/c}` markers, for
/// every `c`; every marker above `big` outside it is reached and corrected. Without a sort:
/// the sort's order is what the loop then reads, when the bound does not already decide.
fn forced_corrections(e2: impl Iterator<Item = f64>, total: f64, goal: f64, big: f64) -> usize {
    const SPLITS: [f64; 6] = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0];
    let reach = goal + 1e-9 * (total.abs() + goal.abs()) + 1e-12;
    let mut below = [0usize; SPLITS.len()];
    let mut bigs = 0usize;
    for v in e2 {
        bigs += (v > big) as usize;
        for (b, c) in below.iter_mut().zip(SPLITS) {
            *b += (v <= reach / c) as usize;
        }
    }
    let unreached = SPLITS
        .iter()
        .zip(below)
        .map(|(&c, b)| c as usize - 1 + b)
        .min()
        .unwrap_or(0);
    bigs.saturating_sub(unreached)
}

/// [`cost_estimate`]'s bits of one correction.
fn correction_bits(v: &[i64; 3]) -> f64 {
    3.0 + v.iter().map(|&a| int_bits(a)).sum::<f64>()
}

/// [`cost_estimate`]'s bits of one integer.
fn int_bits(v: i64) -> f64 {
    if v == 0 {
        0.5
    } else {
        2.5 + 2.0 * (63 - v.unsigned_abs().leading_zeros()) as f64
    }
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
    let c: f64 = corr.iter().map(|(_, v)| correction_bits(v)).sum();
    c + ints.iter().map(|&v| int_bits(v)).sum::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The bound never changes a choice: on random frames (markers off by amounts from far
    /// below a step to far above ε, some missing, with and without a root, every hysteresis),
    /// against random costs to beat around the exhaustive corrections' own cost, the bounded
    /// search returns exactly the exhaustive corrections and pose, or `None` only when those
    /// cost more than the beat.
    #[test]
    fn the_bounded_corrections_are_the_exhaustive_ones_or_sure_to_lose() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(29);
        let (mut kept, mut lost, mut lost_before_any) = (0, 0, 0);
        for case in 0..4000 {
            let m = rng.gen_range(1..64);
            let tol = 10.0;
            let step = tol * rng.gen_range(0.2..1.0);
            let hysteresis = [1.0, 1.0, 0.8, 0.5, 0.0][case % 5];
            let miss: Vec<bool> = (0..m).map(|_| rng.gen_bool(0.1)).collect();
            let pose: Vec<f64> = (0..3 * m).map(|_| rng.gen_range(-900.0..900.0)).collect();
            let mut x = pose.clone();
            let spread = [0.01, 0.3, 1.0, 3.0, 10.0, 40.0][rng.gen_range(0..6)];
            for j in 0..m {
                let s = tol * spread * [0.05, 0.5, 1.0, 2.0][rng.gen_range(0..4)];
                for a in 0..3 {
                    x[3 * j + a] += rng.gen_range(-s..s);
                }
            }
            let root = Root::from_ints(&[rng.gen_range(-500..500), 7, 1_800, 1_234], 2.0, 0.004);
            let root = (case % 2 == 0).then_some(root);
            let world: Vec<f64> = match &root {
                Some(r) => pose.chunks_exact(3).flat_map(|v| r.world_of(v)).collect(),
                None => pose.clone(),
            };
            let t = Target {
                pose: &pose,
                world: &world,
                root: root.as_ref(),
                miss: &miss,
                slack: 1e-4,
            };
            let mut x_full = x.clone();
            let full = choose_corrections(&t, tol, step, hysteresis, &mut x_full);
            let ints = 0.5 * rng.gen_range(0..200) as f64;
            let cost = ints + cost_estimate(&full, &[]);
            let beat = cost + 0.5 * rng.gen_range(-80..20) as f64 + [0.0, 0.1][case % 2];
            let mut x_bounded = x.clone();
            let bounded = choose_corrections_within(
                &t,
                tol,
                step,
                hysteresis,
                &mut x_bounded,
                Beat { ints, beat },
            );
            match bounded {
                Some(c) => {
                    assert_eq!(c, full, "case {case}");
                    assert_eq!(x_bounded, x_full, "case {case}");
                    kept += 1;
                }
                None => {
                    assert!(cost > beat, "case {case}: lost at {cost} against {beat}");
                    lost += 1;
                    lost_before_any += (x_bounded == x) as usize;
                }
            }
        }
        // Both outcomes, and losers found before their first correction, are exercised.
        assert!(
            kept > 500 && lost > 500 && lost_before_any >= 50,
            "{kept} {lost} {lost_before_any}"
        );
    }

    /// The forced count is at most the big markers the greedy loop really reaches, whatever the
    /// errors' distribution (exhaustively: the loop's reach from the sorted errors).
    #[test]
    fn the_forced_count_is_at_most_what_the_loop_reaches() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for _ in 0..20_000 {
            let n = rng.gen_range(0..50);
            let scale = [0.1, 10.0, 1e3, 1e5][rng.gen_range(0..4)];
            let mut e2: Vec<f64> = (0..n).map(|_| rng.gen_range(0.0..scale)).collect();
            let total: f64 = e2.iter().sum();
            let goal = rng.gen_range(0.0..total.max(1.0));
            let big = rng.gen_range(0.0..scale);
            let forced = forced_corrections(e2.iter().copied(), total, goal, big);
            // The loop with every correction taking a marker's whole error off: the fewest it
            // can reach.
            e2.sort_by(|a, b| b.total_cmp(a));
            let (mut left, mut reached) = (total, 0);
            for &v in &e2 {
                if left <= goal {
                    break;
                }
                left -= v;
                reached += (v > big) as usize;
            }
            assert!(
                forced <= reached,
                "{forced} > {reached}: {e2:?} goal {goal} big {big}"
            );
        }
    }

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
