//! Which leaf codes each normalised frame: candidates from the tree (or every leaf, scored at
//! once by GEMM), their squared PCA errors, and the choice with hysteresis.

use super::super::geometry::{model_key, Geometry};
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
pub(super) fn choose_leaves(
    g: &Geometry,
    local: &[f64],
    missing: &[bool],
    root_ok: &[bool],
    tol: f64,
    opts: &EncodeOptions,
) -> Leaves {
    let (m, f) = (g.markers, g.f);
    let n = root_ok.len();
    let leaves = g.model.tree.leaves.len();
    let search = match opts.leaf_search {
        LeafSearch::Auto if leaves <= AUTO_ALL_LEAVES => LeafSearch::All,
        LeafSearch::Auto => LeafSearch::Neighbourhood(4),
        s => s,
    };
    let cands = leaf_errors(g, local, missing, root_ok, search);
    let mut leaf = vec![0u32; n];
    let mut prev: Option<u32> = None;
    let (mut switches, mut misfit) = (0, 0);
    let mut r = vec![0f32; f];
    for fr in 0..n {
        if !root_ok[fr] {
            continue;
        }
        let c = &cands[fr];
        let (best, best_e) = c
            .iter()
            .copied()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("at least one candidate leaf");
        let miss = &missing[fr * m..(fr + 1) * m];
        let budget = miss.iter().filter(|&&x| !x).count() as f64 * tol * tol;
        let error_of = |l: u32, r: &mut Vec<f32>| {
            c.iter()
                .find(|(cl, _)| *cl == l)
                .map(|c| c.1)
                .unwrap_or_else(|| masked_error2(g, l, &local[fr * f..(fr + 1) * f], miss, r))
        };
        let chosen = match prev {
            Some(p) if p != best => {
                let e = error_of(p, &mut r);
                if e <= best_e * opts.leaf_stickiness || e <= 0.5 * budget {
                    p
                } else {
                    best
                }
            }
            _ => best,
        };
        if prev.is_some_and(|p| p != chosen) {
            switches += 1;
        }
        if error_of(chosen, &mut r) > budget {
            misfit += 1;
        }
        leaf[fr] = chosen;
        prev = Some(chosen);
    }
    Leaves {
        leaf,
        switches,
        misfit,
    }
}

/// Every this many frames all leaves are scored; the frames between score the best
/// [`TRACKED`] of the last scoring (motion is smooth from one frame to the next: the best leaf
/// of a frame is almost always among the best few of a frame a few before it).
const SCORE_EVERY: usize = 8;
/// Leaves a full scoring keeps as the candidates of the frames after it.
const TRACKED: usize = 16;

/// Per normalised frame: candidate leaves and their squared PCA errors. With every leaf as
/// candidate, every [`SCORE_EVERY`]-th frame with no marker missing scores all leaves at once
/// from `W·x` (one f32 GEMM per block of frames, `W` stacking each leaf's mean and basis:
/// `‖x-μ‖² - Σ_k (b_k·x - b_k·μ)²`, a ranking); the [`TRACKED`] best are the candidates of it
/// and of the frames up to the next scoring, their errors computed exactly.
fn leaf_errors(
    g: &Geometry,
    local: &[f64],
    missing: &[bool],
    root_ok: &[bool],
    search: LeafSearch,
) -> Vec<Vec<(u32, f64)>> {
    let (m, f) = (g.markers, g.f);
    let n = root_ok.len();
    let full = |fr: usize| missing[fr * m..(fr + 1) * m].iter().all(|&x| !x);
    let slow = |fr: usize| -> Vec<(u32, f64)> {
        let x = &local[fr * f..(fr + 1) * f];
        let miss = &missing[fr * m..(fr + 1) * m];
        let mut r = vec![0f32; f];
        candidate_leaves(g, x, miss, search)
            .into_iter()
            .map(|l| (l, masked_error2(g, l, x, miss, &mut r)))
            .collect()
    };
    if search != LeafSearch::All {
        return (0..n)
            .into_par_iter()
            .map(|fr| if root_ok[fr] { slow(fr) } else { Vec::new() })
            .collect();
    }
    let scorer = Scorer::cached(g);
    // Large blocks: each GEMM packs all of `W` once.
    const BLOCK: usize = 2048;
    let blocks: Vec<usize> = (0..n).step_by(BLOCK).collect();
    let parts: Vec<Vec<Vec<(u32, f64)>>> = blocks
        .par_iter()
        .map(|&start| {
            let end = (start + BLOCK).min(n);
            let scored: Vec<usize> = (start..end)
                .filter(|&fr| root_ok[fr] && full(fr))
                .step_by(SCORE_EVERY)
                .collect();
            let mut tops = scorer.best(local, &scored).into_iter();
            let mut next = scored.iter().copied().peekable();
            let mut tracked: Vec<u32> = Vec::new();
            let mut r = vec![0f32; f];
            (start..end)
                .map(|fr| {
                    if !root_ok[fr] {
                        return Vec::new();
                    }
                    if !full(fr) {
                        return slow(fr);
                    }
                    if next.peek() == Some(&fr) {
                        next.next();
                        tracked = tops.next().expect("one ranking per scored frame");
                    }
                    let x = &local[fr * f..(fr + 1) * f];
                    let miss = &missing[fr * m..(fr + 1) * m];
                    tracked
                        .iter()
                        .map(|&l| (l, masked_error2(g, l, x, miss, &mut r)))
                        .collect()
                })
                .collect()
        })
        .collect();
    parts.into_iter().flatten().collect()
}

/// Every leaf's mean and basis rows stacked (f32), to rank all leaves for many frames at once.
struct Scorer {
    nl: usize,
    d: usize,
    f: usize,
    /// `nl·(d+1) × f`: each leaf's mean then its basis rows.
    w: Vec<f32>,
    mu2: Vec<f32>,
    bmu: Vec<f32>,
}

impl Scorer {
    /// The scorer of `g`'s model, built once per model (the last two kept).
    fn cached(g: &Geometry) -> std::sync::Arc<Scorer> {
        use std::sync::{Arc, Mutex};
        type Entry = ((usize, u64), Arc<Scorer>);
        static CACHE: Mutex<Vec<Entry>> = Mutex::new(Vec::new());
        let key = model_key(g.model);
        let mut cache = CACHE.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, s)) = cache.iter().find(|c| c.0 == key) {
            return Arc::clone(s);
        }
        let s = Arc::new(Scorer::new(g));
        if cache.len() >= 2 {
            cache.remove(0);
        }
        cache.push((key, Arc::clone(&s)));
        s
    }

    fn new(g: &Geometry) -> Scorer {
        let (f, d) = (g.f, g.d);
        let leaves = &g.model.tree.leaves;
        let nl = leaves.len();
        let mut w = vec![0.0f32; nl * (d + 1) * f];
        let mut mu2 = vec![0.0f32; nl];
        let mut bmu = vec![0.0f32; nl * d];
        for (l, leaf) in leaves.iter().enumerate() {
            let base = l * (d + 1) * f;
            w[base..base + f].copy_from_slice(&leaf.mean[..f]);
            mu2[l] = dot(&leaf.mean[..f], &leaf.mean[..f]);
            for (k, row) in leaf.basis.chunks_exact(f).take(d).enumerate() {
                w[base + (k + 1) * f..base + (k + 2) * f].copy_from_slice(row);
                bmu[l * d + k] = dot(row, &leaf.mean[..f]);
            }
        }
        Scorer {
            nl,
            d,
            f,
            w,
            mu2,
            bmu,
        }
    }

    /// For each frame of `frames`: the [`TRACKED`] leaves of smallest ranked error.
    fn best(&self, local: &[f64], frames: &[usize]) -> Vec<Vec<u32>> {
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
        let mut y = vec![0.0f32; b * rows];
        // yᵀ (rows × b) = W (rows × f) · Xᵀ (f × b), `y` stored frame-major (W, the large
        // operand, is packed along its rows).
        // SAFETY: the pointers and strides describe the live `self.w`, `x` and `y` buffers with
        // exactly these shapes; `y` aliases neither input.
        unsafe {
            matrixmultiply::sgemm(
                rows,
                f,
                b,
                1.0,
                self.w.as_ptr(),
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
        let keep = TRACKED.min(nl);
        x.chunks_exact(f)
            .zip(y.chunks_exact(rows))
            .map(|(xr, yr)| {
                let x2 = dot(xr, xr);
                let mut e: Vec<(f32, u32)> = (0..nl)
                    .map(|l| {
                        let yl = &yr[l * (d + 1)..(l + 1) * (d + 1)];
                        let mut e2 = x2 - 2.0 * yl[0] + self.mu2[l];
                        for k in 0..d {
                            let c = yl[k + 1] - self.bmu[l * d + k];
                            e2 -= c * c;
                        }
                        (e2, l as u32)
                    })
                    .collect();
                if keep < nl {
                    e.select_nth_unstable_by(keep - 1, |a, b| a.0.total_cmp(&b.0));
                }
                e.truncate(keep);
                e.into_iter().map(|v| v.1).collect()
            })
            .collect()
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
fn masked_error2(g: &Geometry, l: u32, x: &[f64], miss: &[bool], r: &mut Vec<f32>) -> f64 {
    let (mean, basis) = g.leaf(l);
    let f = g.f;
    r.clear();
    r.extend(x.iter().zip(mean).enumerate().map(|(i, (&xi, &mi))| {
        if miss[i / 3] {
            0.0
        } else {
            (xi - mi as f64) as f32
        }
    }));
    let mut e2 = dot(r, r) as f64;
    for row in basis.chunks_exact(f).take(g.d) {
        let c = dot(row, r) as f64;
        e2 -= c * c;
    }
    e2.max(0.0)
}
