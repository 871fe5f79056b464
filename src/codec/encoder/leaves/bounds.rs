//! What bounds a leaf's exact error without computing it ([`LeafBounds`]): the choice of
//! [`super::choose_leaves`] computes another candidate's error only where its bound could
//! still take the frame from the previous leaf.

use super::*;

/// The exact errors of one take's frames with every marker present, and what bounds them
/// without computing them: for each leaf, the frame of its last exact error, that error and
/// the residual's squared norm there ([`error_lower_bound`]), with the distance moved since
/// bounded by the path: the sum of the steps from one such frame to the next (one distance a
/// frame; the distance to each leaf's own frame, one a leaf, was no faster).
pub(super) struct LeafBounds<'a, 'm> {
    g: &'a Geometry<'m>,
    local: &'a [f64],
    scorer: std::sync::Arc<Scorer>,
    /// Per leaf: `(path, error, ‖r‖²)` at its last exact error, if any.
    last: Vec<Option<(f64, f64, f64)>>,
    /// The current frame, and the path's length up to it (each step rounded up).
    frame: Option<usize>,
    path: f64,
    r: Vec<f32>,
    miss: Vec<bool>,
    /// Exact errors the bounds made unnecessary.
    pub(super) skipped: usize,
}

impl<'a, 'm> LeafBounds<'a, 'm> {
    pub(super) fn new(g: &'a Geometry<'m>, local: &'a [f64]) -> LeafBounds<'a, 'm> {
        LeafBounds {
            g,
            local,
            scorer: Scorer::cached(g),
            last: vec![None; g.model.tree.leaves.len()],
            frame: None,
            path: 0.0,
            r: vec![0f32; g.f],
            miss: vec![false; g.markers],
            skipped: 0,
        }
    }

    pub(super) fn x(&self, fr: usize) -> &'a [f64] {
        let f = self.g.f;
        &self.local[fr * f..(fr + 1) * f]
    }

    /// Moves to frame `fr` (every marker present; frames in increasing order): the path grows
    /// by the step from the last such frame, rounded up.
    pub(super) fn enter(&mut self, fr: usize) {
        if let Some(at) = self.frame.filter(|&at| at != fr) {
            let margin = 1.0 + 1e-12 + self.g.f as f64 * 2.3e-16;
            self.path += distance(self.x(fr), self.x(at)) * margin;
        }
        self.frame = Some(fr);
    }

    /// Leaf `l`'s exact error at the current frame, remembered for its bound.
    pub(super) fn exact(&mut self, l: u32) -> f64 {
        let x = self.x(self.frame.expect("a frame entered"));
        let (e2, rr) = exact_error2(self.g, l, x, &self.miss, &mut self.r);
        self.last[l as usize] = Some((self.path, e2, rr));
        e2
    }

    /// A lower bound on leaf `l`'s exact error at the current frame from its last one; 0 when
    /// it has none.
    pub(super) fn lower_bound(&mut self, l: u32) -> f64 {
        let Some((at, e2, rr)) = self.last[l as usize] else {
            return 0.0;
        };
        // The path since, at least the distance (triangle inequality), rounded up.
        let dist = (self.path - at) * (1.0 + 1e-12) + 1e-12 * self.path;
        error_lower_bound(e2, rr, dist, self.scorer.slack_of(self.g, l))
    }

    /// [`choose_scored`] over the tracked leaves `ls` of frame `fr` after leaf `p`: `p`'s
    /// exact error first, then each other candidate's unless its lower bound times `stick`
    /// is already at least `p`'s (then it could neither be the best nor take the frame from `p`,
    /// whatever its exact error: `fl(b·stick)` does not decrease with `b`). Without those
    /// candidates the best of the rest is the best of all when `p` loses, and `p` wins
    /// otherwise, as with every error known. `scored` is scratch.
    pub(super) fn choose(
        &mut self,
        fr: usize,
        ls: &[u32],
        p: u32,
        stick: f64,
        budget: f64,
        scored: &mut Vec<(u32, f64)>,
    ) -> (u32, f64) {
        self.enter(fr);
        let e_p = self.exact(p);
        if e_p <= 0.5 * budget {
            self.skipped += ls.iter().filter(|&&l| l != p).count();
            return (p, e_p);
        }
        scored.clear();
        for &l in ls {
            if l == p {
                scored.push((l, e_p));
            } else {
                // NaN-safe: a bound that is not a number skips nothing.
                let skip = self.lower_bound(l) * stick >= e_p;
                if skip {
                    self.skipped += 1;
                } else {
                    let e = self.exact(l);
                    scored.push((l, e));
                }
            }
        }
        if scored.is_empty() {
            return (p, e_p);
        }
        choose_scored(scored, Some(p), stick, budget, |_| e_p)
    }
}

/// `‖a - b‖` in f64, four sums side by side (one chain of additions was most of a bound's
/// cost); in any order within `(len + 2)·2⁻⁵³` of its value, which [`LeafBounds::enter`]
/// rounds up by.
pub(super) fn distance(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ta, tb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            let d = x[k] - y[k];
            acc[k] += d * d;
        }
    }
    let tail: f64 = ta.iter().zip(tb).map(|(x, y)| (x - y) * (x - y)).sum();
    (acc[0] + acc[1] + acc[2] + acc[3] + tail).sqrt()
}

/// The unit roundoff of f32.
pub(super) const U32: f64 = 1.0 / (1u64 << 24) as f64;

/// A lower bound on [`exact_error2`] of a leaf at a frame `x`, from its exact error `e2` and
/// the f32 `‖r‖²` it computed (`rr`) at a frame `x'` with every marker present, `dist ≥ ‖x -
/// x'‖`, and the leaf's `slack` ([`Scorer::slack`]).
///
/// Why it holds: let `y = x - μ`, `P` the orthogonal projection on the span of the leaf's
/// basis rows `B` and `σ(x) = ‖(I-P)y‖`, which is 1-Lipschitz in `x`. The computed error
/// `ê` of `r = fl32(y)` (`‖r - y‖ ≤ u'‖y‖`, `u' = 1.01·2⁻²⁴`) satisfies `|ê - ‖(I-P)r‖²| ≤
/// slack·‖r‖²`: the f32 dot products are each within `γ_f Σ|terms|` of their value, so
/// `r·r` within `γ_f‖r‖²` and each `(b_k·r)²` within `γ_f(2+γ_f)‖b_k‖²‖r‖²`, `Σ‖b_k‖² ≤
/// d(1+η)`, and `|‖Br‖² - ‖Pr‖²| ≤ η‖r‖²` with every eigenvalue of `BBᵀ` within `η` of 1
/// (clamping at 0 only raises `ê`). So `σ(x') ≥ √(ê' - slack·‖r'‖²) - u'‖y'‖`,
/// `σ(x) ≥ σ(x') - dist`, `‖y‖ ≤ ‖y'‖ + dist`, and `ê ≥ (σ(x) - u'‖y‖)² - slack·‖r‖²`; the
/// f64 arithmetic of this function is covered by a margin of `1e-12` of the squares involved.
pub(super) fn error_lower_bound(e2: f64, rr: f64, dist: f64, slack: f64) -> f64 {
    let u = 1.01 * U32;
    let dist = dist * (1.0 + 1e-12);
    // ‖r'‖² from its f32 value (within γ_f: `slack` exceeds γ_f), ‖y'‖ from ‖r'‖.
    if slack.is_nan() || slack >= 0.5 {
        return 0.0;
    }
    let r2_ref = rr / (1.0 - slack);
    let y_ref = r2_ref.sqrt() / (1.0 - u);
    let sigma_ref = (e2 - slack * r2_ref).max(0.0).sqrt() - u * y_ref;
    let y = y_ref + dist;
    let sigma = (sigma_ref - dist - u * y).max(0.0);
    let r2 = (1.0 + u) * (1.0 + u) * y * y;
    sigma * sigma - slack * r2 - 1e-12 * (y * y + e2.abs() + 1.0)
}

/// The slack of [`error_lower_bound`] for a leaf with basis rows `basis` (`d × f`): `2·(γ_f +
/// (2+γ_f)·γ_f·d·(1+η) + η) + 1e-12`, with `γ_f = f·u/(1 - f·u)` (`u = 2⁻²⁴`) and `η` a
/// Gershgorin bound on how far the eigenvalues of `BBᵀ` are from 1 (its entries summed in f64
/// from exact products, within `1e-12` for any `f` a model has); twice what the proof needs.
/// 1 (no bound) when `f·u` is not small.
pub(super) fn error_slack(basis: &[f32], f: usize, d: usize) -> f64 {
    let fu = f as f64 * U32;
    if fu >= 0.01 {
        return 1.0;
    }
    let gamma = fu / (1.0 - fu);
    let mut eta = 0.0f64;
    for i in 0..d {
        let bi = &basis[i * f..(i + 1) * f];
        let mut row = 0.0;
        for j in 0..d {
            let bj = &basis[j * f..(j + 1) * f];
            let gij: f64 = bi.iter().zip(bj).map(|(&a, &b)| a as f64 * b as f64).sum();
            row += if i == j { (gij - 1.0).abs() } else { gij.abs() };
        }
        eta = eta.max(row + 1e-12 + 4e-16 * (d * f) as f64);
    }
    2.0 * (gamma + (2.0 + gamma) * gamma * d as f64 * (1.0 + eta) + eta) + 1e-12
}
