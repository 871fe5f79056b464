//! Which leaf codes each normalised frame: candidates from the tree (or every leaf, scored at
//! once by GEMM), their squared PCA errors, and the choice with hysteresis.

use super::super::geometry::{Geometry, ModelKey};
use super::super::options::{EncodeOptions, LeafSearch};
use crate::model::linalg::dot;
use crate::model::tree::{NodeKind, Tree};
use rayon::prelude::*;

/// The leaf of every normalised frame (0 elsewhere), how often it switches, and how many frames
/// their leaf alone (unquantised PCA) does not hold within ε.
pub(super) struct Leaves {
    pub leaf: Vec<u32>,
    pub switches: usize,
    pub misfit: usize,
}

/// [`LeafSearch::Auto`] ranks every leaf up to this many (`(d+1)·f` products a leaf, every
/// [`SCORE_EVERY`] frames), else the neighbourhood 4 levels up.
const AUTO_ALL_LEAVES: usize = 4096;

/// Leaf choice with hysteresis: a frame keeps the previous frame's leaf while its squared PCA
/// error is within `leaf_stickiness` of the best candidate's, or within half the budget.
///
/// A frame of tracked candidates ([`Candidates::Tracked`]) computes the previous leaf's exact
/// error first and another candidate's only when its lower bound ([`LeafBounds`]) could still
/// take the frame from the previous leaf: the same choice as scoring every candidate
/// ([`choose_scored`]; `tests::the_lazy_choice_is_the_exhaustive_one`).
pub(super) fn choose_leaves(
    g: &Geometry,
    local: &[f64],
    missing: &[bool],
    root_ok: &[bool],
    tol: f64,
    opts: &EncodeOptions,
) -> Leaves {
    choose_leaves_with(g, local, missing, root_ok, tol, opts, true).0
}

/// [`choose_leaves`], and how many exact errors the bounds skipped; with `lazy` false every
/// tracked candidate is scored exactly (the reference the tests hold the lazy choice to).
fn choose_leaves_with(
    g: &Geometry,
    local: &[f64],
    missing: &[bool],
    root_ok: &[bool],
    tol: f64,
    opts: &EncodeOptions,
    lazy: bool,
) -> (Leaves, usize) {
    let (m, f) = (g.markers, g.f);
    let n = root_ok.len();
    let leaves = g.model.tree.leaves.len();
    let search = match opts.leaf_search {
        LeafSearch::Auto if leaves <= AUTO_ALL_LEAVES => LeafSearch::All,
        LeafSearch::Auto => LeafSearch::Neighbourhood(4),
        s => s,
    };
    let cands = leaf_errors(g, local, missing, root_ok, search);
    let mut bounds = (search == LeafSearch::All).then(|| LeafBounds::new(g, local));
    let mut leaf = vec![0u32; n];
    let mut prev: Option<u32> = None;
    let (mut switches, mut misfit) = (0, 0);
    let mut r = vec![0f32; f];
    let mut scored: Vec<(u32, f64)> = Vec::new();
    let stick = opts.leaf_stickiness;
    for fr in 0..n {
        if !root_ok[fr] {
            continue;
        }
        let x = &local[fr * f..(fr + 1) * f];
        let miss = &missing[fr * m..(fr + 1) * m];
        let budget = miss.iter().filter(|&&v| !v).count() as f64 * tol * tol;
        let (chosen, e_chosen) = match &cands[fr] {
            Candidates::None => unreachable!("a normalised frame has candidates"),
            Candidates::Scored(c) => choose_scored(c, prev, stick, budget, |l| {
                masked_error2(g, l, x, miss, &mut r)
            }),
            Candidates::Tracked(ls) => {
                let b = bounds
                    .as_mut()
                    .expect("tracked candidates come with every leaf");
                match prev {
                    Some(p) if lazy => b.choose(fr, ls, p, stick, budget, &mut scored),
                    _ => {
                        b.enter(fr);
                        scored.clear();
                        scored.extend(ls.iter().map(|&l| (l, b.exact(l))));
                        choose_scored(&scored, prev, stick, budget, |l| b.exact(l))
                    }
                }
            }
        };
        if prev.is_some_and(|p| p != chosen) {
            switches += 1;
        }
        if e_chosen > budget {
            misfit += 1;
        }
        leaf[fr] = chosen;
        prev = Some(chosen);
    }
    let skipped = bounds.map_or(0, |b| b.skipped);
    (
        Leaves {
            leaf,
            switches,
            misfit,
        },
        skipped,
    )
}

/// The choice among candidates `c` scored exactly: the best (the first of the smallest
/// errors), unless the previous leaf `prev` is within `stick` of it or within half the budget;
/// `error_of` scores a previous leaf that is not a candidate. The chosen leaf and its error.
fn choose_scored(
    c: &[(u32, f64)],
    prev: Option<u32>,
    stick: f64,
    budget: f64,
    mut error_of: impl FnMut(u32) -> f64,
) -> (u32, f64) {
    let (best, best_e) = c
        .iter()
        .copied()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .expect("at least one candidate leaf");
    match prev {
        Some(p) if p != best => {
            let e = c
                .iter()
                .find(|(cl, _)| *cl == p)
                .map(|c| c.1)
                .unwrap_or_else(|| error_of(p));
            if e <= best_e * stick || e <= 0.5 * budget {
                (p, e)
            } else {
                (best, best_e)
            }
        }
        _ => (best, best_e),
    }
}

/// A frame's candidate leaves: scored exactly, or the [`TRACKED`] leaves of the last ranking
/// (a frame with every marker present), scored as [`choose_leaves`] needs them.
enum Candidates {
    None,
    Scored(Vec<(u32, f64)>),
    Tracked(std::sync::Arc<[u32]>),
}

/// The exact errors of one take's frames with every marker present, and what bounds them
/// without computing them: for each leaf, the frame of its last exact error, that error and
/// the residual's squared norm there ([`error_lower_bound`]), with the distance moved since
/// bounded by the path: the sum of the steps from one such frame to the next (one distance a
/// frame; the distance to each leaf's own frame, one a leaf, was no faster).
struct LeafBounds<'a, 'm> {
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
    skipped: usize,
}

impl<'a, 'm> LeafBounds<'a, 'm> {
    fn new(g: &'a Geometry<'m>, local: &'a [f64]) -> LeafBounds<'a, 'm> {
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

    fn x(&self, fr: usize) -> &'a [f64] {
        let f = self.g.f;
        &self.local[fr * f..(fr + 1) * f]
    }

    /// Moves to frame `fr` (every marker present; frames in increasing order): the path grows
    /// by the step from the last such frame, rounded up.
    fn enter(&mut self, fr: usize) {
        if let Some(at) = self.frame.filter(|&at| at != fr) {
            let margin = 1.0 + 1e-12 + self.g.f as f64 * 2.3e-16;
            self.path += distance(self.x(fr), self.x(at)) * margin;
        }
        self.frame = Some(fr);
    }

    /// Leaf `l`'s exact error at the current frame, remembered for its bound.
    fn exact(&mut self, l: u32) -> f64 {
        let x = self.x(self.frame.expect("a frame entered"));
        let (e2, rr) = exact_error2(self.g, l, x, &self.miss, &mut self.r);
        self.last[l as usize] = Some((self.path, e2, rr));
        e2
    }

    /// A lower bound on leaf `l`'s exact error at the current frame from its last one; 0 when
    /// it has none.
    fn lower_bound(&mut self, l: u32) -> f64 {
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
    fn choose(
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
fn distance(a: &[f64], b: &[f64]) -> f64 {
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
const U32: f64 = 1.0 / (1u64 << 24) as f64;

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
fn error_lower_bound(e2: f64, rr: f64, dist: f64, slack: f64) -> f64 {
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
fn error_slack(basis: &[f32], f: usize, d: usize) -> f64 {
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

/// Every this many frames all leaves are scored; the frames between score the best
/// [`TRACKED`] of the last scoring (motion is smooth from one frame to the next: the best leaf
/// of a frame is almost always among the best few of a frame a few before it).
const SCORE_EVERY: usize = 8;
/// Leaves a full scoring keeps as the candidates of the frames after it.
const TRACKED: usize = 16;

/// Per normalised frame: candidate leaves, and for a frame with a missing marker (or a search
/// other than every leaf) their squared PCA errors. With every leaf as candidate, every
/// [`SCORE_EVERY`]-th frame with no marker missing scores all leaves at once from `W·x` (one
/// f32 GEMM per block of frames, `W` stacking each leaf's mean and basis: `‖x-μ‖² - Σ_k (b_k·x
/// - b_k·μ)²`, a ranking); the [`TRACKED`] best are the candidates of it and of the frames up
/// to the next scoring, their exact errors computed by [`choose_leaves`] as it needs them.
fn leaf_errors(
    g: &Geometry,
    local: &[f64],
    missing: &[bool],
    root_ok: &[bool],
    search: LeafSearch,
) -> Vec<Candidates> {
    let (m, f) = (g.markers, g.f);
    let n = root_ok.len();
    let full = |fr: usize| missing[fr * m..(fr + 1) * m].iter().all(|&x| !x);
    let slow = |fr: usize| -> Candidates {
        let x = &local[fr * f..(fr + 1) * f];
        let miss = &missing[fr * m..(fr + 1) * m];
        let mut r = vec![0f32; f];
        Candidates::Scored(
            candidate_leaves(g, x, miss, search)
                .into_iter()
                .map(|l| (l, masked_error2(g, l, x, miss, &mut r)))
                .collect(),
        )
    };
    if search != LeafSearch::All {
        return (0..n)
            .into_par_iter()
            .with_min_len(super::prepare::MIN_PAR_FRAMES)
            .map(|fr| {
                if root_ok[fr] {
                    slow(fr)
                } else {
                    Candidates::None
                }
            })
            .collect();
    }
    let scorer = Scorer::cached(g);
    // Large blocks: each GEMM packs all of `W` once.
    const BLOCK: usize = 2048;
    let blocks: Vec<usize> = (0..n).step_by(BLOCK).collect();
    let parts: Vec<Vec<Candidates>> = blocks
        .par_iter()
        .map(|&start| {
            let end = (start + BLOCK).min(n);
            let scored: Vec<usize> = (start..end)
                .filter(|&fr| root_ok[fr] && full(fr))
                .step_by(SCORE_EVERY)
                .collect();
            let mut tops = scorer.best(g, local, &scored).into_iter();
            let mut next = scored.iter().copied().peekable();
            let mut tracked: std::sync::Arc<[u32]> = std::sync::Arc::new([]);
            (start..end)
                .map(|fr| {
                    if !root_ok[fr] {
                        return Candidates::None;
                    }
                    if !full(fr) {
                        return slow(fr);
                    }
                    if next.peek() == Some(&fr) {
                        next.next();
                        tracked = tops.next().expect("one ranking per scored frame").into();
                    }
                    Candidates::Tracked(tracked.clone())
                })
                .collect()
        })
        .collect();
    parts.into_iter().flatten().collect()
}

/// Every leaf's mean and basis, to rank all leaves for many frames at once.
///
/// The ranking is `W·xᵀ` for the scored frames of a block (`W`: each leaf's mean then its basis
/// rows, `nl·(d+1) × f`). Each element of it is the f32 sum `Σ_k w_k x_k` fused-multiply-added
/// in order of `k` from zero: what `matrixmultiply`'s kernels compute on a CPU with FMA (for
/// `f` up to its depth block of 256), so the same top [`TRACKED`] and a byte-identical stream.
/// With FMA the kernel here reads `W`'s rows where the model holds them, eight frames in the
/// lanes of a vector ([`lane_products`]): no copy of `W` to build or pack (`matrixmultiply`
/// packed `W` again for every GEMM, 40% of a short take's encode, and stacking it was most
/// of the first encode's setup). Without FMA (or `f` above 256) `W` is stacked once per model
/// and the ranking stays `matrixmultiply::sgemm`.
pub(in crate::codec) struct Scorer {
    nl: usize,
    d: usize,
    f: usize,
    /// `W` row-major, when `sgemm` ranks; `None` for the FMA kernel.
    w: Option<Vec<f32>>,
    mu2: Vec<f32>,
    bmu: Vec<f32>,
    /// Per leaf: how far [`exact_error2`] may be from the true squared distance to its
    /// subspace, as a fraction of `‖r‖²` ([`error_slack`]), computed when first needed (most
    /// leaves never are: all of them was 2 ms of a model's first encode).
    slack: Vec<std::sync::OnceLock<f64>>,
}

/// Frames a vector holds (AVX, f32).
const LANES: usize = 8;
/// Rows of `W` the FMA kernel works on at once (independent chains to hide its latency).
const ROWS_AT_ONCE: usize = 8;
/// `matrixmultiply`'s sgemm depth block: up to this `f` its result is one FMA chain per element.
const SGEMM_KC: usize = 256;

impl Scorer {
    /// The scorer of `g`'s model, built once per model (the last two kept).
    fn cached(g: &Geometry) -> std::sync::Arc<Scorer> {
        use std::sync::{Arc, Mutex};
        type Entry = (ModelKey, Arc<Scorer>);
        static CACHE: Mutex<Vec<Entry>> = Mutex::new(Vec::new());
        let key = g.key;
        let mut cache = CACHE.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, s)) = cache.iter().find(|c| c.0 == key) {
            return Arc::clone(s);
        }
        let s = Arc::new(Scorer::new(g, fma_available() && g.f <= SGEMM_KC));
        if cache.len() >= 2 {
            cache.remove(0);
        }
        cache.push((key, Arc::clone(&s)));
        s
    }

    fn new(g: &Geometry, lanes: bool) -> Scorer {
        let (f, d) = (g.f, g.d);
        let leaves = &g.model.tree.leaves;
        let nl = leaves.len();
        let mut mu2 = vec![0.0f32; nl];
        let mut bmu = vec![0.0f32; nl * d];
        for (l, leaf) in leaves.iter().enumerate() {
            mu2[l] = dot(&leaf.mean[..f], &leaf.mean[..f]);
            for (k, row) in leaf.basis.chunks_exact(f).take(d).enumerate() {
                bmu[l * d + k] = dot(row, &leaf.mean[..f]);
            }
        }
        let w = (!lanes).then(|| {
            let mut w = Vec::with_capacity(nl * (d + 1) * f);
            for row in w_rows(g) {
                w.extend_from_slice(row);
            }
            w
        });
        let slack = (0..nl).map(|_| std::sync::OnceLock::new()).collect();
        Scorer {
            nl,
            d,
            f,
            w,
            mu2,
            bmu,
            slack,
        }
    }

    /// Leaf `l`'s [`error_slack`].
    fn slack_of(&self, g: &Geometry, l: u32) -> f64 {
        *self.slack[l as usize].get_or_init(|| {
            let (_, basis) = g.leaf(l);
            error_slack(&basis[..self.d * self.f], self.f, self.d)
        })
    }

    /// For each frame of `frames`: the [`TRACKED`] leaves of smallest ranked error.
    fn best(&self, g: &Geometry, local: &[f64], frames: &[usize]) -> Vec<Vec<u32>> {
        let (f, d, nl) = (self.f, self.d, self.nl);
        let rows = nl * (d + 1);
        let b = frames.len();
        if b == 0 {
            return Vec::new();
        }
        let mut x = vec![0.0f32; b * f];
        for (o, &fr) in x.chunks_exact_mut(f).zip(frames) {
            for (a, &v) in o.iter_mut().zip(&local[fr * f..(fr + 1) * f]) {
                *a = v as f32;
            }
        }
        // `y[offset(j) + r·step]`: row `r` of `W` against frame `j`.
        let (y, lanes) = match &self.w {
            Some(w) => (sgemm_rows(w, rows, f, &x, b), 1),
            None => lane_products(&w_rows(g), f, &x, b),
        };
        let group = if lanes == 1 { rows } else { rows * lanes };
        let keep = TRACKED.min(nl);
        let x2: Vec<f32> = x.chunks_exact(f).map(|xr| dot(xr, xr)).collect();
        // `scores[j·nl + l]`: leaf `l`'s ranked error for frame `j`.
        let mut scores = vec![0f32; b * nl];
        if lanes == 1 {
            for (j, out) in scores.chunks_exact_mut(nl).enumerate() {
                let yj = &y[j * group..];
                for (l, o) in out.iter_mut().enumerate() {
                    *o = ranked_error(x2[j], self.mu2[l], &self.bmu[l * d..(l + 1) * d], |r| {
                        yj[l * (d + 1) + r]
                    });
                }
            }
        } else {
            for gr in 0..b.div_ceil(lanes) {
                let frames = gr * lanes..((gr + 1) * lanes).min(b);
                let yg = &y[gr * group..(gr + 1) * group];
                let out = &mut scores[frames.start * nl..frames.end * nl];
                let x2g = &x2[frames];
                // SAFETY: lanes above one come from `lane_products`, used only when
                // `fma_available()` said the CPU has AVX2.
                #[cfg(target_arch = "x86_64")]
                unsafe {
                    if lanes == 2 * LANES {
                        group_scores_avx2::<{ 2 * LANES }>(self, yg, x2g, out);
                    } else {
                        group_scores_avx2::<LANES>(self, yg, x2g, out);
                    }
                }
            }
        }
        let mut e: Vec<(f32, u32)> = Vec::with_capacity(nl);
        scores
            .chunks_exact(nl)
            .map(|sj| {
                e.clear();
                e.extend(sj.iter().enumerate().map(|(l, &v)| (v, l as u32)));
                if keep < nl {
                    e.select_nth_unstable_by(keep - 1, |a, b| a.0.total_cmp(&b.0));
                }
                e[..keep].iter().map(|v| v.1).collect()
            })
            .collect()
    }
}

/// The ranking of one leaf for one frame: `‖x‖² - 2·(μ·x) + ‖μ‖² - Σ_k (b_k·x - b_k·μ)²` in
/// f32, from `y(0) = μ·x` and `y(k+1) = b_k·x`. The scalar reference [`group_scores`] keeps to.
#[inline(always)]
fn ranked_error(x2: f32, mu2: f32, bmu: &[f32], y: impl Fn(usize) -> f32) -> f32 {
    let mut e2 = x2 - 2.0 * y(0) + mu2;
    for (k, &bm) in bmu.iter().enumerate() {
        let c = y(k + 1) - bm;
        e2 -= c * c;
    }
    e2
}

/// [`ranked_error`] of every leaf for the `L` frames of one lane group (`yg[row][lane]`, as
/// [`lane_products`] writes it), into `out[frame][leaf]` for the group's `x2.len()` frames:
/// the same operations in the same order, lane by lane, so bit for bit the scalar scores, with
/// the lanes in one vector (the scalar loop read `y` with a stride of `L`: 8% of a short
/// take's encode).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn group_scores_avx2<const L: usize>(s: &Scorer, yg: &[f32], x2: &[f32], out: &mut [f32]) {
    group_scores::<L>(s, yg, x2, out)
}

#[inline(always)]
fn group_scores<const L: usize>(s: &Scorer, yg: &[f32], x2: &[f32], out: &mut [f32]) {
    let (nl, d) = (s.nl, s.d);
    let n = x2.len();
    assert!(n <= L && yg.len() >= nl * (d + 1) * L && out.len() >= n * nl);
    let mut x2l = [0f32; L];
    x2l[..n].copy_from_slice(x2);
    for l in 0..nl {
        let r0 = l * (d + 1);
        let row = |r: usize| -> &[f32; L] {
            yg[(r0 + r) * L..(r0 + r + 1) * L]
                .try_into()
                .expect("L values")
        };
        let (y0, mu2) = (row(0), s.mu2[l]);
        let mut e2 = [0f32; L];
        for k in 0..L {
            e2[k] = x2l[k] - 2.0 * y0[k] + mu2;
        }
        for (i, &bm) in s.bmu[l * d..(l + 1) * d].iter().enumerate() {
            let yk = row(i + 1);
            for k in 0..L {
                let c = yk[k] - bm;
                e2[k] -= c * c;
            }
        }
        for (j, &v) in e2[..n].iter().enumerate() {
            out[j * nl + l] = v;
        }
    }
}

/// The rows of `W` where the model holds them: each leaf's mean, then its `d` basis rows.
fn w_rows<'a>(g: &'a Geometry) -> Vec<&'a [f32]> {
    let f = g.f;
    let mut rows = Vec::with_capacity(g.model.tree.leaves.len() * (g.d + 1));
    for leaf in &g.model.tree.leaves {
        rows.push(&leaf.mean[..f]);
        rows.extend(leaf.basis.chunks_exact(f).take(g.d));
    }
    rows
}

/// Whether this CPU has the fused multiply-add the lane kernel uses.
fn fma_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `W·xᵀ` by `matrixmultiply` (`W` row-major `rows × f`), frame-major `b × rows`.
fn sgemm_rows(w: &[f32], rows: usize, f: usize, x: &[f32], b: usize) -> Vec<f32> {
    assert!(w.len() >= rows * f && x.len() >= b * f);
    let mut y = vec![0.0f32; b * rows];
    // yᵀ (rows × b) = W (rows × f) · Xᵀ (f × b), `y` stored frame-major (W, the large
    // operand, is packed along its rows).
    // SAFETY: the pointers and strides describe the live `w`, `x` and `y` buffers with
    // exactly these shapes (checked above); `y` aliases neither input.
    unsafe {
        matrixmultiply::sgemm(
            rows,
            f,
            b,
            1.0,
            w.as_ptr(),
            f as isize,
            1,
            x.as_ptr(),
            1,
            f as isize,
            0.0,
            y.as_mut_ptr(),
            1,
            rows as isize,
        );
    }
    y
}

/// `W·xᵀ` (`W` given by its rows, each `f` long; `x` `b × f`) as `y[group][row][lane]` with the
/// frames `lanes` to a group (the second value): every element one FMA chain over `k` from zero, as `sgemm_rows` on a CPU with FMA. Only called
/// when [`fma_available`]; sixteen frames to a vector with AVX-512, eight with AVX2 (a short
/// take scores few frames: its 12 of 90 frames fill one AVX-512 vector instead of two).
fn lane_products(w: &[&[f32]], f: usize, x: &[f32], b: usize) -> (Vec<f32>, usize) {
    #[cfg(target_arch = "x86_64")]
    let wide = std::arch::is_x86_feature_detected!("avx512f");
    #[cfg(not(target_arch = "x86_64"))]
    let wide = false;
    lane_products_with(w, f, x, b, wide)
}

fn lane_products_with(
    w: &[&[f32]],
    f: usize,
    x: &[f32],
    b: usize,
    wide: bool,
) -> (Vec<f32>, usize) {
    assert!(w.iter().all(|r| r.len() == f) && x.len() == b * f && f > 0);
    let lanes = if wide { 2 * LANES } else { LANES };
    // The frames transposed, `lanes` to a group: `xt[group][k][lane]`, zero past the last.
    let groups = b.div_ceil(lanes);
    let mut xt = vec![0.0f32; groups * f * lanes];
    for (j, xr) in x.chunks_exact(f).enumerate() {
        let (gr, lane) = (j / lanes, j % lanes);
        for (k, &v) in xr.iter().enumerate() {
            xt[(gr * f + k) * lanes + lane] = v;
        }
    }
    let rows = w.len();
    // `y[group][row][lane]`.
    let per_group = rows * lanes;
    let mut y = vec![0.0f32; groups * per_group];
    let mut sums = vec![0.0f32; ROWS_AT_ONCE * lanes];
    for r0 in (0..rows).step_by(ROWS_AT_ONCE) {
        let n = ROWS_AT_ONCE.min(rows - r0);
        let rs: [&[f32]; ROWS_AT_ONCE] = std::array::from_fn(|i| w[r0 + i.min(n - 1)]);
        for gr in 0..groups {
            let xg = &xt[gr * f * lanes..(gr + 1) * f * lanes];
            // SAFETY: only called when `fma_available()` said the CPU has AVX2 and FMA, and
            // with `wide` when it has AVX-512F; `xg` is `f · lanes` long, every row `f` long
            // and `sums` `ROWS_AT_ONCE · lanes` long, as the kernels need.
            #[cfg(target_arch = "x86_64")]
            unsafe {
                if wide {
                    lane_kernel_16(&rs, f, xg, &mut sums);
                } else {
                    lane_kernel_8(&rs, f, xg, &mut sums);
                }
            }
            let at = gr * per_group + r0 * lanes;
            y[at..at + n * lanes].copy_from_slice(&sums[..n * lanes]);
        }
    }
    (y, lanes)
}

/// Eight rows against eight frames: `sums[i·8 + lane] = Σ_k rows[i][k] · xg[k·8 + lane]`,
/// `acc = w_k · x_k + acc` for `k` in order.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn lane_kernel_8(rows: &[&[f32]; ROWS_AT_ONCE], f: usize, xg: &[f32], sums: &mut [f32]) {
    use std::arch::x86_64::*;
    assert!(xg.len() >= f * LANES && sums.len() >= ROWS_AT_ONCE * LANES);
    assert!(rows.iter().all(|r| r.len() >= f));
    let mut acc = [_mm256_setzero_ps(); ROWS_AT_ONCE];
    for k in 0..f {
        // SAFETY: `k < f`, `xg` is at least `f · LANES` long and every row `f` long.
        let xv = unsafe { _mm256_loadu_ps(xg.as_ptr().add(k * LANES)) };
        for i in 0..ROWS_AT_ONCE {
            let wv = _mm256_set1_ps(unsafe { *rows[i].get_unchecked(k) });
            acc[i] = _mm256_fmadd_ps(wv, xv, acc[i]);
        }
    }
    for (i, a) in acc.iter().enumerate() {
        // SAFETY: `sums` holds `ROWS_AT_ONCE · LANES` values.
        unsafe { _mm256_storeu_ps(sums.as_mut_ptr().add(i * LANES), *a) };
    }
}

/// [`lane_kernel_8`] with sixteen frames a vector (AVX-512F).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn lane_kernel_16(rows: &[&[f32]; ROWS_AT_ONCE], f: usize, xg: &[f32], sums: &mut [f32]) {
    use std::arch::x86_64::*;
    const L: usize = 2 * LANES;
    assert!(xg.len() >= f * L && sums.len() >= ROWS_AT_ONCE * L);
    assert!(rows.iter().all(|r| r.len() >= f));
    let mut acc = [_mm512_setzero_ps(); ROWS_AT_ONCE];
    for k in 0..f {
        // SAFETY: `k < f`, `xg` is at least `f · L` long and every row `f` long.
        let xv = unsafe { _mm512_loadu_ps(xg.as_ptr().add(k * L)) };
        for i in 0..ROWS_AT_ONCE {
            let wv = _mm512_set1_ps(unsafe { *rows[i].get_unchecked(k) });
            acc[i] = _mm512_fmadd_ps(wv, xv, acc[i]);
        }
    }
    for (i, a) in acc.iter().enumerate() {
        // SAFETY: `sums` holds `ROWS_AT_ONCE · L` values.
        unsafe { _mm512_storeu_ps(sums.as_mut_ptr().add(i * L), *a) };
    }
}

fn candidate_leaves(g: &Geometry, x: &[f64], miss: &[bool], search: LeafSearch) -> Vec<u32> {
    let tree = &g.model.tree;
    if search == LeafSearch::All {
        return (0..tree.leaves.len() as u32).collect();
    }
    // The tree's leaf from the principal features (a missing marker's at the root's origin).
    let s: Vec<f32> = tree
        .principal_features
        .iter()
        .map(|&c| if miss[c / 3] { 0.0 } else { x[c] as f32 })
        .collect();
    let path = tree.path(&s);
    let own = match tree.nodes[*path.last().expect("non-empty path") as usize].kind {
        NodeKind::Leaf(l) => l,
        NodeKind::Split(_) => 0,
    };
    let LeafSearch::Neighbourhood(up) = search else {
        return vec![own];
    };
    let mut anc = path.len().saturating_sub(1 + up as usize);
    loop {
        let mut out = Vec::new();
        collect_leaves(tree, path[anc] as usize, &mut out, 256);
        if out.len() <= 256 || anc + 1 >= path.len() {
            if !out.contains(&own) {
                out.push(own);
            }
            return out;
        }
        anc += 1;
    }
}

fn collect_leaves(tree: &Tree, node: usize, out: &mut Vec<u32>, cap: usize) {
    if out.len() > cap {
        return;
    }
    match &tree.nodes[node].kind {
        NodeKind::Leaf(l) => out.push(*l),
        NodeKind::Split(sp) => {
            for &c in &sp.children {
                collect_leaves(tree, c as usize, out, cap);
            }
        }
    }
}

/// Squared residual of `x` after projection on leaf `l`, missing markers left out (projected as
/// if the basis were still orthonormal: a ranking proxy). `r` is scratch of length `f`.
///
/// Where the CPU has AVX2 its dot products are [`dots_at_once_avx2`]'s, bit for bit [`dot`]'s
/// (`tests::dots_at_once_are_bit_identical_to_dot`), eight side by side.
fn masked_error2(g: &Geometry, l: u32, x: &[f64], miss: &[bool], r: &mut Vec<f32>) -> f64 {
    exact_error2(g, l, x, miss, r).0
}

/// [`masked_error2`], and the f32 `r·r` it started from (what [`error_lower_bound`] needs of
/// the residual's norm).
fn exact_error2(g: &Geometry, l: u32, x: &[f64], miss: &[bool], r: &mut Vec<f32>) -> (f64, f64) {
    let (mean, basis) = g.leaf(l);
    let f = g.f;
    residual_error2(x, &mean[..f], &basis[..g.d * f], miss, r)
}

/// [`exact_error2`] of `x` against a mean and basis rows (each `x.len()` long).
fn residual_error2(
    x: &[f64],
    mean: &[f32],
    basis: &[f32],
    miss: &[bool],
    r: &mut Vec<f32>,
) -> (f64, f64) {
    let f = x.len();
    let avx2 = masked_residual(x, mean, miss, r);
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: the CPU has AVX2 (`masked_residual` said so).
        return unsafe { projection_error_avx2(r, basis) };
    }
    let rr = dot(r, r) as f64;
    let mut e2 = rr;
    for row in basis.chunks_exact(f) {
        let c = dot(row, r) as f64;
        e2 -= c * c;
    }
    (e2.max(0.0), rr)
}

/// `r = x - μ` in f32, 0 at the missing markers' coordinates (`r` resized to `x`'s length);
/// whether the CPU has AVX2 (which computed it, [`residual_avx2`], then zeroed the missing
/// markers: a frame with one scores every leaf this way, most of the exact errors' time on a
/// take with a few such frames).
fn masked_residual(x: &[f64], mean: &[f32], miss: &[bool], r: &mut Vec<f32>) -> bool {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        r.resize(x.len(), 0.0);
        // SAFETY: the CPU has AVX2 (checked just above).
        unsafe { residual_avx2(x, mean, r) };
        for (j, _) in miss.iter().enumerate().filter(|(_, &m)| m) {
            r[3 * j..3 * j + 3].fill(0.0);
        }
        return true;
    }
    r.clear();
    if miss.iter().any(|&m| m) {
        r.extend(x.iter().zip(mean).enumerate().map(|(i, (&xi, &mi))| {
            if miss[i / 3] {
                0.0
            } else {
                (xi - mi as f64) as f32
            }
        }));
    } else {
        r.extend(x.iter().zip(mean).map(|(&xi, &mi)| (xi - mi as f64) as f32));
    }
    false
}

/// `r[i] = (x[i] - mean[i] as f64) as f32`, four at a time: the same conversions and
/// subtraction as the scalar expression (exact widening, one IEEE subtraction, round to nearest),
/// so bit for bit its values (`tests::the_residual_is_bit_identical_to_the_scalar_one`); one
/// leaf's residual a value at a time was half the exact errors' time on a short take.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn residual_avx2(x: &[f64], mean: &[f32], r: &mut [f32]) {
    use std::arch::x86_64::*;
    let n = r.len();
    assert!(x.len() >= n && mean.len() >= n);
    let whole = n / 4 * 4;
    for i in (0..whole).step_by(4) {
        // SAFETY: `i + 4 <= n`, and `x`, `mean` and `r` are at least `n` long.
        unsafe {
            let xv = _mm256_loadu_pd(x.as_ptr().add(i));
            let mv = _mm256_cvtps_pd(_mm_loadu_ps(mean.as_ptr().add(i)));
            _mm_storeu_ps(
                r.as_mut_ptr().add(i),
                _mm256_cvtpd_ps(_mm256_sub_pd(xv, mv)),
            );
        }
    }
    for i in whole..n {
        r[i] = (x[i] - mean[i] as f64) as f32;
    }
}

/// `r·r - Σ_k (b_k·r)²` over the rows `b_k` of `basis` (each `r.len()` long), in f64 from the
/// f32 dot products, as [`exact_error2`]'s scalar path computes it; and `r·r`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn projection_error_avx2(r: &[f32], basis: &[f32]) -> (f64, f64) {
    let f = r.len();
    let mut rows = basis.chunks_exact(f);
    let (mut e2, mut rr) = (0.0f64, 0.0f64);
    let mut first = true;
    loop {
        // `r` itself first (its square), then up to eight rows a round.
        let mut v: [&[f32]; DOTS_AT_ONCE] = [r; DOTS_AT_ONCE];
        let mut used = first as usize;
        while used < DOTS_AT_ONCE {
            match rows.next() {
                Some(row) => v[used] = row,
                None => break,
            }
            used += 1;
        }
        if used == 0 {
            break;
        }
        // SAFETY: the CPU has AVX2 (this function's own requirement).
        let sums = unsafe { dots_at_once_avx2(r, &v) };
        for (i, &s) in sums[..used].iter().enumerate() {
            if first && i == 0 {
                e2 = s as f64;
                rr = e2;
            } else {
                let c = s as f64;
                e2 -= c * c;
            }
        }
        first = false;
        if used < DOTS_AT_ONCE {
            break;
        }
    }
    (e2.max(0.0), rr)
}

/// Dot products [`dots_at_once_avx2`] computes side by side.
const DOTS_AT_ONCE: usize = 8;

/// `dot(v[i], r)` for each `v[i]` (each at least `r.len()` long), bit for bit [`dot`]'s: the
/// same products, added in eight lanes over the whole chunks of eight (multiply, then add: no
/// fused multiply-add), the lanes summed in order, then the tail's products in order. One
/// `dot` after another waited on each one's chain of additions; side by side they overlap
/// (`masked_error2` was 13-20% of a short take's encode).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn dots_at_once_avx2(r: &[f32], v: &[&[f32]; DOTS_AT_ONCE]) -> [f32; DOTS_AT_ONCE] {
    use std::arch::x86_64::*;
    let n = r.len();
    let whole = n / 8 * 8;
    assert!(v.iter().all(|x| x.len() >= n));
    let mut acc = [_mm256_setzero_ps(); DOTS_AT_ONCE];
    for c in (0..whole).step_by(8) {
        // SAFETY: `c + 8 <= n`, and `r` and every `v[i]` are at least `n` long.
        let rc = unsafe { _mm256_loadu_ps(r.as_ptr().add(c)) };
        for (a, vi) in acc.iter_mut().zip(v) {
            let vc = unsafe { _mm256_loadu_ps(vi.as_ptr().add(c)) };
            *a = _mm256_add_ps(*a, _mm256_mul_ps(vc, rc));
        }
    }
    let mut out = [0f32; DOTS_AT_ONCE];
    for ((o, a), vi) in out.iter_mut().zip(&acc).zip(v) {
        let mut lanes = [0f32; 8];
        // SAFETY: `lanes` holds eight values.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), *a) };
        let tail: f32 = vi[whole..n]
            .iter()
            .zip(&r[whole..])
            .map(|(x, y)| x * y)
            .sum();
        *o = lanes.iter().sum::<f32>() + tail;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values of varied sign and magnitude, reproducible, with every f32 rounding in play.
    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let u = (s >> 40) as f32 / (1u64 << 24) as f32;
                (u - 0.5) * 900.0 * if s & 1 == 0 { 1.0 } else { 0.01 }
            })
            .collect()
    }

    #[test]
    fn dots_at_once_are_bit_identical_to_dot() {
        // The shared models' f (57, 63, 123), lengths below, at and between chunks of eight.
        for n in [57, 63, 123, 1, 7, 8, 9, 16, 0] {
            let r = values(n, n as u64 + 3);
            let rows: Vec<Vec<f32>> = (0..DOTS_AT_ONCE)
                .map(|i| values(n + i % 2, 100 + i as u64))
                .collect();
            let v: [&[f32]; DOTS_AT_ONCE] = std::array::from_fn(|i| &rows[i][..]);
            #[cfg(target_arch = "x86_64")]
            if !std::arch::is_x86_feature_detected!("avx2") {
                return;
            }
            #[cfg(target_arch = "x86_64")]
            {
                // SAFETY: the CPU has AVX2 (checked above).
                let g = unsafe { dots_at_once_avx2(&r, &v) };
                for i in 0..DOTS_AT_ONCE {
                    let want = dot(&v[i][..n], &r);
                    assert_eq!(g[i].to_bits(), want.to_bits(), "n {n} row {i}");
                }
            }
        }
    }

    #[test]
    fn the_residual_is_bit_identical_to_the_scalar_one() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            for n in [123, 63, 57, 1, 3, 4, 5, 0] {
                let mean = values(n, 7 + n as u64);
                // f64 values no f32 holds, of every size, with some exactly a mean's.
                let x: Vec<f64> = values(n, 900 + n as u64)
                    .iter()
                    .zip(&mean)
                    .enumerate()
                    .map(|(i, (&v, &m))| match i % 3 {
                        0 => v as f64 * 1.000_000_123_456_7 + 1e-9,
                        1 => m as f64,
                        _ => v as f64 * 1e5 + 0.333_333_333_333,
                    })
                    .collect();
                let mut r = vec![0f32; n];
                // SAFETY: the CPU has AVX2 (checked above).
                unsafe { residual_avx2(&x, &mean, &mut r) };
                for i in 0..n {
                    let want = (x[i] - mean[i] as f64) as f32;
                    assert_eq!(r[i].to_bits(), want.to_bits(), "n {n} i {i}");
                }
                // With missing markers (every 4th, the first), as the scalar path masks them.
                let miss: Vec<bool> = (0..n / 3).map(|j| j % 4 == 0).collect();
                let (x, mean) = (&x[..3 * miss.len()], &mean[..3 * miss.len()]);
                let mut r = Vec::new();
                assert!(masked_residual(x, mean, &miss, &mut r));
                for (i, &v) in r.iter().enumerate() {
                    let want = if miss[i / 3] {
                        0.0
                    } else {
                        (x[i] - mean[i] as f64) as f32
                    };
                    assert_eq!(v.to_bits(), want.to_bits(), "n {n} i {i} masked");
                }
            }
        }
    }

    #[test]
    fn the_projection_error_is_bit_identical_to_the_dot_path() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // d = 0, within the first round of eight (r and 7 rows), exactly it, and beyond.
            for (f, d) in [(63, 0), (63, 6), (123, 7), (57, 8), (123, 15), (9, 20)] {
                let r = values(f, f as u64);
                // Small rows, so the error stays positive (not clipped to 0 on both paths).
                let basis: Vec<f32> = values(f * d, d as u64 + 11)
                    .iter()
                    .map(|v| v * 1e-4)
                    .collect();
                let mut want = dot(&r, &r) as f64;
                for row in basis.chunks_exact(f) {
                    let c = dot(row, &r) as f64;
                    want -= c * c;
                }
                // SAFETY: the CPU has AVX2 (checked above).
                let (got, rr) = unsafe { projection_error_avx2(&r, &basis) };
                assert_eq!(rr.to_bits(), (dot(&r, &r) as f64).to_bits(), "f {f} d {d}");
                assert!(want > 0.0, "f {f} d {d}: {want}");
                assert_eq!(got.to_bits(), want.to_bits(), "f {f} d {d}");
            }
        }
    }

    #[test]
    fn lane_group_scores_are_bit_identical_to_the_scalar_ranking() {
        let (nl, d) = (37, 6);
        let s = Scorer {
            nl,
            d,
            f: 0,
            w: None,
            mu2: values(nl, 5).iter().map(|v| v.abs()).collect(),
            bmu: values(nl * d, 6),
            slack: Vec::new(),
        };
        #[cfg(target_arch = "x86_64")]
        if !std::arch::is_x86_feature_detected!("avx2") {
            return;
        }
        #[cfg(not(target_arch = "x86_64"))]
        return;
        for (lanes, n) in [
            (LANES, LANES),
            (LANES, 3),
            (2 * LANES, 2 * LANES),
            (2 * LANES, 13),
        ] {
            let yg = values(nl * (d + 1) * lanes, lanes as u64 + n as u64);
            let x2: Vec<f32> = values(n, 9).iter().map(|v| v * v).collect();
            let mut got = vec![0f32; n * nl];
            // SAFETY: the CPU has AVX2 (checked above).
            #[cfg(target_arch = "x86_64")]
            unsafe {
                if lanes == LANES {
                    group_scores_avx2::<LANES>(&s, &yg, &x2, &mut got);
                } else {
                    group_scores_avx2::<{ 2 * LANES }>(&s, &yg, &x2, &mut got);
                }
            }
            for j in 0..n {
                for l in 0..nl {
                    let y = |r: usize| yg[(l * (d + 1) + r) * lanes + j];
                    let want = ranked_error(x2[j], s.mu2[l], &s.bmu[l * d..(l + 1) * d], y);
                    assert_eq!(
                        got[j * nl + l].to_bits(),
                        want.to_bits(),
                        "frame {j} leaf {l}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_lane_ranking_is_bit_identical_to_sgemm() {
        // Shapes of the shared models (f = 57, 63, 123) and odd ones: rows not a multiple of
        // eight, frames not a multiple of a vector.
        for (rows, f, b) in [
            (7 * 37, 63, 13),
            (7 * 5, 123, 1),
            (7 * 1447, 57, 9),
            (3, 5, 5),
        ] {
            let w = values(rows * f, rows as u64);
            let x = values(b * f, f as u64 + 7);
            let want = sgemm_rows(&w, rows, f, &x, b);
            if !fma_available() {
                // The lane kernel is never used here: the ranking is `sgemm_rows` itself.
                continue;
            }
            let rows: Vec<&[f32]> = w.chunks_exact(f).collect();
            let mut widths = vec![false];
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx512f") {
                widths.push(true);
            }
            for wide in widths {
                let (got, lanes) = lane_products_with(&rows, f, &x, b, wide);
                for j in 0..b {
                    for r in 0..rows.len() {
                        let a = got[(j / lanes) * rows.len() * lanes + r * lanes + j % lanes];
                        let e = want[j * rows.len() + r];
                        assert_eq!(a.to_bits(), e.to_bits(), "row {r} frame {j} (wide {wide})");
                    }
                }
            }
        }
    }

    /// Orthonormal rows in f64 (Gram-Schmidt), as f32, `perturb` off orthonormal.
    fn random_basis(rng: &mut impl rand::Rng, f: usize, d: usize, perturb: f64) -> Vec<f32> {
        let mut rows: Vec<Vec<f64>> = Vec::new();
        while rows.len() < d {
            let mut v: Vec<f64> = (0..f).map(|_| rng.gen_range(-1.0..1.0)).collect();
            for u in &rows {
                let c: f64 = v.iter().zip(u).map(|(a, b)| a * b).sum();
                v.iter_mut().zip(u).for_each(|(a, b)| *a -= c * b);
            }
            let n = v.iter().map(|a| a * a).sum::<f64>().sqrt();
            if n > 1e-3 {
                rows.push(v.iter().map(|a| a / n).collect());
            }
        }
        rows.iter()
            .flatten()
            .map(|&b| (b + rng.gen_range(-1.0..1.0) * perturb) as f32)
            .collect()
    }

    /// The bound is at most the exact error, on random leaves (orthonormal and not, `d` 0-8,
    /// the shared models' `f`) and frames near their subspace and far from it (where f32
    /// rounding is most of the error), moved by nothing to far more than the error; and it is
    /// not vacuous (often above half the exact error).
    #[test]
    fn the_lower_bound_is_at_most_the_exact_error() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(71);
        let (mut tight, cases) = (0, 6000);
        for case in 0..cases {
            let f = [57, 63, 123, 9, 3][case % 5];
            let d = rng.gen_range(0..=8.min(f));
            let perturb = [0.0, 1e-6, 1e-3, 3e-2][rng.gen_range(0..4)];
            let basis = random_basis(&mut rng, f, d, perturb);
            let mean: Vec<f32> = (0..f).map(|_| rng.gen_range(-500.0..500.0)).collect();
            let inside = [0.0, 100.0, 1000.0][rng.gen_range(0..3)];
            let off = [0.0, 1e-3, 1.0, 30.0, 300.0][rng.gen_range(0..5)];
            let mut x_ref: Vec<f64> = mean
                .iter()
                .map(|&m| m as f64 + off * rng.gen_range(-1.0..1.0))
                .collect();
            for row in basis.chunks_exact(f) {
                let c = inside * rng.gen_range(-1.0..1.0);
                x_ref
                    .iter_mut()
                    .zip(row)
                    .for_each(|(x, &b)| *x += c * b as f64);
            }
            let step = [0.0, 1e-6, 1e-2, 1.0, 30.0, 300.0][rng.gen_range(0..6)];
            let x: Vec<f64> = x_ref
                .iter()
                .map(|&v| v + step * rng.gen_range(-1.0..1.0))
                .collect();
            let miss = vec![false; f / 3];
            let mut r = Vec::new();
            let (e_ref, rr) = residual_error2(&x_ref, &mean, &basis, &miss, &mut r);
            let (e, _) = residual_error2(&x, &mean, &basis, &miss, &mut r);
            let lb = error_lower_bound(e_ref, rr, distance(&x, &x_ref), error_slack(&basis, f, d));
            assert!(
                lb <= e,
                "case {case}: bound {lb} above exact {e} (f {f} d {d})"
            );
            tight += (lb > 0.5 * e) as usize;
        }
        assert!(tight > cases / 10, "{tight} of {cases}");
    }

    /// The lazy choice is the exhaustive one: a model of one sample take, the leaves of other
    /// sample takes (every frame, every 4th: 30 fps, and with noise of 5-60 mm on every
    /// coordinate), stickiness 1-3, ε 10 and 60 mm (half the budget then often holds): the
    /// same leaves, switches and misfits, with exact errors skipped.
    #[test]
    fn the_lazy_choice_is_the_exhaustive_one() {
        use rand::{Rng, SeedableRng};
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/data/sample/c3d/");
        let load =
            |t: &str| crate::formats::load(std::path::Path::new(&format!("{dir}{t}.c3d"))).unwrap();
        let train = [load("02_01")];
        let labels = crate::model::default_marker_set(&train);
        let set = crate::model::TrainingSet::build(&train, &labels).unwrap();
        let cfg = crate::model::TrainConfig::default();
        let (model, _) = crate::model::train(&set, &cfg, &crate::model::NoProgress).unwrap();
        let g = Geometry::new(&model);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut skipped = 0;
        for t in ["07_12", "01_01"] {
            let sel = load(t).select(&model.labels).unwrap();
            let opts = EncodeOptions::default();
            let prep = super::super::prepare::prepare(&g, &sel, 10.0, 2.0, 0.004, &opts).unwrap();
            let (m, f) = (g.markers, g.f);
            for (every, noise) in [(1, 0.0), (4, 0.0), (4, 5.0), (1, 20.0), (2, 60.0)] {
                let frames: Vec<usize> = (0..prep.frames).step_by(every).collect();
                let mut local = Vec::new();
                let (mut missing, mut root_ok) = (Vec::new(), Vec::new());
                for &fr in &frames {
                    local.extend(
                        prep.local[fr * f..(fr + 1) * f]
                            .iter()
                            .map(|&v| v + noise * rng.gen_range(-1.0..1.0)),
                    );
                    missing.extend_from_slice(&prep.missing[fr * m..(fr + 1) * m]);
                    root_ok.push(prep.root_ok[fr]);
                }
                for stick in [1.0, 1.2, 1.5, 3.0] {
                    for tol in [10.0, 60.0] {
                        let o = EncodeOptions {
                            leaf_stickiness: stick,
                            ..EncodeOptions::default()
                        };
                        let args = (&g, &local[..], &missing[..], &root_ok[..], tol, &o);
                        let (lazy, s) = choose_leaves_with(
                            args.0, args.1, args.2, args.3, args.4, args.5, true,
                        );
                        let (full, _) = choose_leaves_with(
                            args.0, args.1, args.2, args.3, args.4, args.5, false,
                        );
                        let what = format!("{t} every {every} noise {noise} stick {stick} ε {tol}");
                        assert_eq!(lazy.leaf, full.leaf, "{what}");
                        assert_eq!(lazy.switches, full.switches, "{what}");
                        assert_eq!(lazy.misfit, full.misfit, "{what}");
                        skipped += s;
                    }
                }
            }
        }
        assert!(skipped > 1000, "{skipped} exact errors skipped");
    }
}
