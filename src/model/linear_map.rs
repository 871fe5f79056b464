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
    pub fn predict(&self, s: &[f32], out: &mut [f32]) {
        out.copy_from_slice(&self.y_mean);
        let f = self.y_mean.len();
        for (j, (&sj, &mj)) in s.iter().zip(&self.s_mean).enumerate() {
            let d = sj - mj;
            let w = &self.weights[j * f..(j + 1) * f];
            for (o, &wv) in out.iter_mut().zip(w) {
                *o += d * wv;
            }
        }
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
