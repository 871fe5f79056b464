//! Least-squares maps `T` from principal features to the full pose (§4, equation 1), one per
//! node, each shrunk toward its parent's so that thin leaves do no worse than the global map.
//!
//! A node's map is the least-squares fit over its own frames plus `τ` pseudo-frames centred on
//! the parent's mean, spread with the whole training set's covariance of the principal features,
//! and labelled by the parent's map. Slope and intercept are both shrunk: `τ = 0` gives independent
//! per-leaf least squares, `τ → ∞` the parent's map, and so, recursively, the global map. The
//! root's map is plain (near-unregularised) least squares: the single global linear model.
//! Everything is computed from the nodes' moments, so trying many `τ` costs no pass over frames.

use super::tree::{NodeStats, Tree, NO_PARENT};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// `pose ≈ y_mean + Σ_j (s_j − s_mean_j) · weights[j, ..]`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct LinearMap {
    pub s_mean: Vec<f32>,
    pub y_mean: Vec<f32>,
    /// `s × f`, row-major.
    pub weights: Vec<f32>,
}

impl LinearMap {
    /// Writes the estimated full pose for principal features `s` into `out` (`f` values).
    ///
    /// Each output adds its terms in the same order (`y_mean`, then `j` ascending, no fused
    /// multiply-add) whichever kernel runs, so the result is the same bit for bit; the
    /// columns are taken [`BLOCK`] at a time so that their sums stay in registers, with AVX2
    /// where the processor has it.
    pub fn predict(&self, s: &[f32], out: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if has_avx2() {
            // SAFETY: `has_avx2` is true only where the processor reports AVX2.
            unsafe { self.predict_avx(s, out) };
            return;
        }
        self.predict_portable(s, out)
    }

    /// [`LinearMap::predict`] at `s` into `out`, and into `diff` the map at `s` minus the map at
    /// `t` (`Σ_j (s_j − t_j) · weights[j, ..]`: the intercept cancels), reading the weights once.
    pub fn predict_with_difference(&self, s: &[f32], t: &[f32], out: &mut [f32], diff: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if has_avx2() {
            // SAFETY: as in `predict`.
            unsafe { self.predict_with_difference_avx(s, t, out, diff) };
            return;
        }
        self.predict_with_difference_portable(s, t, out, diff)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn predict_avx(&self, s: &[f32], out: &mut [f32]) {
        self.predict_portable(s, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn predict_with_difference_avx(
        &self,
        s: &[f32],
        t: &[f32],
        out: &mut [f32],
        diff: &mut [f32],
    ) {
        self.predict_with_difference_portable(s, t, out, diff)
    }

    #[inline(always)]
    fn predict_portable(&self, s: &[f32], out: &mut [f32]) {
        let (mut buf, mut heap) = ([0f32; STACK_FEATURES], Vec::new());
        let d = differences(s, &self.s_mean, &mut buf, &mut heap);
        self.predict_centred(d, out)
    }

    /// `y_mean + Σ_j d_j · weights[j, ..]` into `out`: [`BLOCK`] columns at a time, then the
    /// rest 16 and 8 at a time, each block's sums in registers (the rest was summed in `out`,
    /// read and written again for every `j`), the last few columns one by one.
    #[inline(always)]
    fn predict_centred(&self, d: &[f32], out: &mut [f32]) {
        let f = self.y_mean.len();
        let mut c0 = 0;
        while c0 + BLOCK <= f {
            self.block::<BLOCK>(d, c0, out);
            c0 += BLOCK;
        }
        if c0 + 16 <= f {
            self.block::<16>(d, c0, out);
            c0 += 16;
        }
        if c0 + 8 <= f {
            self.block::<8>(d, c0, out);
            c0 += 8;
        }
        for (c, o) in out.iter_mut().enumerate().take(f).skip(c0) {
            let mut acc = self.y_mean[c];
            for (j, &dj) in d.iter().enumerate() {
                acc += dj * self.weights[j * f + c];
            }
            *o = acc;
        }
    }

    /// Columns `c0..c0 + W` of [`LinearMap::predict_centred`].
    #[inline(always)]
    fn block<const W: usize>(&self, d: &[f32], c0: usize, out: &mut [f32]) {
        let f = self.y_mean.len();
        let mut acc: [f32; W] = self.y_mean[c0..c0 + W].try_into().expect("a block");
        for (j, &dj) in d.iter().enumerate() {
            let w = &self.weights[j * f + c0..j * f + c0 + W];
            for (a, &wv) in acc.iter_mut().zip(w) {
                *a += dj * wv;
            }
        }
        out[c0..c0 + W].copy_from_slice(&acc);
    }

    #[inline(always)]
    fn predict_with_difference_portable(
        &self,
        s: &[f32],
        t: &[f32],
        out: &mut [f32],
        diff: &mut [f32],
    ) {
        let (mut buf, mut heap) = ([0f32; STACK_FEATURES], Vec::new());
        let d = differences(s, &self.s_mean, &mut buf, &mut heap);
        let (mut buf2, mut heap2) = ([0f32; STACK_FEATURES], Vec::new());
        let e = differences(s, t, &mut buf2, &mut heap2);
        self.predict_centred_with(d, e, out, diff)
    }

    /// [`LinearMap::predict_centred`] at `d` into `out` and `Σ_j e_j · weights[j, ..]` into
    /// `diff`, blocked the same way.
    #[inline(always)]
    fn predict_centred_with(&self, d: &[f32], e: &[f32], out: &mut [f32], diff: &mut [f32]) {
        let f = self.y_mean.len();
        let mut c0 = 0;
        while c0 + BLOCK <= f {
            self.block_with::<BLOCK>(d, e, c0, out, diff);
            c0 += BLOCK;
        }
        if c0 + 16 <= f {
            self.block_with::<16>(d, e, c0, out, diff);
            c0 += 16;
        }
        if c0 + 8 <= f {
            self.block_with::<8>(d, e, c0, out, diff);
            c0 += 8;
        }
        for c in c0..f {
            let (mut acc, mut dacc) = (self.y_mean[c], 0f32);
            for (j, (&dj, &ej)) in d.iter().zip(e).enumerate() {
                let wv = self.weights[j * f + c];
                acc += dj * wv;
                dacc += ej * wv;
            }
            out[c] = acc;
            diff[c] = dacc;
        }
    }

    /// Columns `c0..c0 + W` of [`LinearMap::predict_centred_with`].
    #[inline(always)]
    fn block_with<const W: usize>(
        &self,
        d: &[f32],
        e: &[f32],
        c0: usize,
        out: &mut [f32],
        diff: &mut [f32],
    ) {
        let f = self.y_mean.len();
        let mut acc: [f32; W] = self.y_mean[c0..c0 + W].try_into().expect("a block");
        let mut dacc = [0f32; W];
        for (j, (&dj, &ej)) in d.iter().zip(e).enumerate() {
            let w = &self.weights[j * f + c0..j * f + c0 + W];
            for ((a, da), &wv) in acc.iter_mut().zip(dacc.iter_mut()).zip(w) {
                *a += dj * wv;
                *da += ej * wv;
            }
        }
        out[c0..c0 + W].copy_from_slice(&acc);
        diff[c0..c0 + W].copy_from_slice(&dacc);
    }
}

/// Output columns a map's kernel sums at once (in registers: four AVX vectors).
const BLOCK: usize = 32;

/// Whether the processor has AVX2 (std caches the answer).
#[cfg(target_arch = "x86_64")]
fn has_avx2() -> bool {
    std::is_x86_feature_detected!("avx2")
}

/// Principal features a map's kernel keeps on the stack (more go to the heap).
const STACK_FEATURES: usize = 96;

/// `a_j − b_j`, in `buf` when there are few, else in `heap`. Inlined (not a closure) so that
/// it is compiled with the calling kernel's target features.
#[inline(always)]
fn differences<'a>(
    a: &[f32],
    b: &[f32],
    buf: &'a mut [f32; STACK_FEATURES],
    heap: &'a mut Vec<f32>,
) -> &'a [f32] {
    let n = a.len().min(b.len());
    if n <= STACK_FEATURES {
        for ((o, &x), &y) in buf.iter_mut().zip(a).zip(b) {
            *o = x - y;
        }
        &buf[..n]
    } else {
        heap.extend(a.iter().zip(b).map(|(&x, &y)| x - y));
        heap
    }
}

/// Relative ridge added to every system, for numerical safety on degenerate nodes.
const RIDGE: f64 = 1e-6;

fn solve(a: DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    let s = a.nrows();
    let scale = (a.trace() / s.max(1) as f64).max(1e-12);
    let a = a + DMatrix::identity(s, s) * (RIDGE * scale);
    // One small inverse and a GEMM beat `f` triangular solves (the right-hand sides are many).
    match a.clone().cholesky() {
        Some(ch) => ch.inverse() * b,
        None => a
            .pseudo_inverse(1e-12)
            .map(|p| p * b)
            .unwrap_or_else(|_| DMatrix::zeros(s, b.ncols())),
    }
}

/// A map in `f64`: `y = y_mean + wᵀ (s − s_mean)`.
pub struct NodeMap {
    pub s_mean: DVector<f64>,
    pub y_mean: DVector<f64>,
    /// `s × f`.
    pub w: DMatrix<f64>,
}

fn principal_block(st: &NodeStats, pf: &[usize]) -> DMatrix<f64> {
    DMatrix::from_fn(pf.len(), pf.len(), |a, b| st.scatter_sf[(a, pf[b])])
}

/// The plain least-squares map of one node (the root's is the global linear model).
pub fn plain_map(st: &NodeStats, pf: &[usize]) -> NodeMap {
    NodeMap {
        s_mean: DVector::from_iterator(pf.len(), pf.iter().map(|&c| st.mean[c])),
        y_mean: DVector::from_column_slice(&st.mean),
        w: solve(principal_block(st, pf), &st.scatter_sf),
    }
}

/// Maps of every node, top-down, with shrinkage `tau` (pseudo-frames of the parent).
pub fn fit_node_maps(tree: &Tree, stats: &[NodeStats], tau: f64) -> Vec<NodeMap> {
    let pf = &tree.principal_features;
    let mut out: Vec<NodeMap> = Vec::with_capacity(tree.nodes.len());
    let cov_root = principal_block(&stats[0], pf) / stats[0].n.max(1) as f64;
    // Nodes are stored breadth-first, so a parent always precedes its children.
    for (i, node) in tree.nodes.iter().enumerate() {
        let st = &stats[i];
        let n = st.n as f64;
        let mu_y = DVector::from_column_slice(&st.mean);
        let mu_s = DVector::from_iterator(pf.len(), pf.iter().map(|&c| st.mean[c]));
        let sss = principal_block(st, pf);
        if node.parent == NO_PARENT || tau == 0.0 {
            let w = solve(sss, &st.scatter_sf);
            out.push(NodeMap {
                s_mean: mu_s,
                y_mean: mu_y,
                w,
            });
            continue;
        }
        let p = node.parent as usize;
        let ps = &stats[p];
        let pm = &out[p];
        let mu_sp = DVector::from_iterator(pf.len(), pf.iter().map(|&c| ps.mean[c]));
        // Spread like the whole training set: a narrow parent must still pin the slope in
        // directions it barely varies in, or unseen poses there get an unconstrained leaf slope.
        let cov_sp = &cov_root;
        // Raw (uncentred) moments of own frames plus τ parent-like pseudo-frames.
        let total = n + tau;
        let sum_s = &mu_s * n + &mu_sp * tau;
        // Parent's prediction at its own mean, and its pseudo-frames' s·yᵀ moment.
        let y_at_mu_sp = &pm.y_mean + pm.w.transpose() * (&mu_sp - &pm.s_mean);
        let sum_y = &mu_y * n + &y_at_mu_sp * tau;
        let raw_ss =
            &sss + &mu_s * mu_s.transpose() * n + (cov_sp + &mu_sp * mu_sp.transpose()) * tau;
        let raw_sy = &st.scatter_sf
            + &mu_s * mu_y.transpose() * n
            + (cov_sp * &pm.w + &mu_sp * y_at_mu_sp.transpose()) * tau;
        let s_mean = sum_s / total;
        let y_mean = sum_y / total;
        let css = raw_ss - &s_mean * s_mean.transpose() * total;
        let csy = raw_sy - &s_mean * y_mean.transpose() * total;
        let w = solve(css, &csy);
        out.push(NodeMap { s_mean, y_mean, w });
    }
    out
}

/// The `f32` map used at query time.
pub fn to_map(m: &NodeMap) -> LinearMap {
    let (s, f) = (m.w.nrows(), m.w.ncols());
    let mut weights = Vec::with_capacity(s * f);
    for j in 0..s {
        weights.extend((0..f).map(|c| m.w[(j, c)] as f32));
    }
    LinearMap {
        s_mean: m.s_mean.iter().map(|&v| v as f32).collect(),
        y_mean: m.y_mean.iter().map(|&v| v as f32).collect(),
        weights,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every width's blocks (32, 16, 8 and the last few) give what one sum per column in the
    /// documented order gives, bit for bit, with and without the difference.
    #[test]
    fn the_blocked_maps_are_one_sum_per_column_bit_for_bit() {
        let mut seed = 5u32;
        let mut next = || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1 << 24) as f32 - 0.5
        };
        for (p, f) in [
            (3, 1),
            (5, 7),
            (24, 123),
            (6, 57),
            (4, 63),
            (2, 88),
            (9, 32),
            (130, 41),
        ] {
            let map = LinearMap {
                s_mean: (0..p).map(|_| next()).collect(),
                y_mean: (0..f).map(|_| 100.0 * next()).collect(),
                weights: (0..p * f).map(|_| next()).collect(),
            };
            let (s, t): (Vec<f32>, Vec<f32>) = (0..p).map(|_| (next(), next())).unzip();
            let (mut want, mut want_diff) = (vec![0f32; f], vec![0f32; f]);
            for c in 0..f {
                let (mut acc, mut dacc) = (map.y_mean[c], 0f32);
                for j in 0..p {
                    acc += (s[j] - map.s_mean[j]) * map.weights[j * f + c];
                    dacc += (s[j] - t[j]) * map.weights[j * f + c];
                }
                (want[c], want_diff[c]) = (acc, dacc);
            }
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            let (mut out, mut out2, mut diff) = (vec![0f32; f], vec![0f32; f], vec![0f32; f]);
            map.predict(&s, &mut out);
            map.predict_with_difference(&s, &t, &mut out2, &mut diff);
            assert_eq!(bits(&out), bits(&want), "{p} x {f}");
            assert_eq!(bits(&out2), bits(&want), "{p} x {f}");
            assert_eq!(bits(&diff), bits(&want_diff), "{p} x {f}");
            map.predict_portable(&s, &mut out);
            assert_eq!(bits(&out), bits(&want), "{p} x {f}, portable");
        }
    }
}
