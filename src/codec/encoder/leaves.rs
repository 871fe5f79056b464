//! Which leaf codes each normalised frame: candidates from the tree (or every leaf, scored at
//! once by GEMM), their squared PCA errors, and the choice with hysteresis.

use super::super::geometry::{Geometry, ModelKey};
use super::super::options::{EncodeOptions, LeafSearch};
use crate::model::linalg::dot;
use crate::model::tree::{NodeKind, Tree};
use rayon::prelude::*;

mod bounds;
use bounds::{error_slack, LeafBounds};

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
mod tests;
