//! Least-squares maps `T` from principal features to the full pose (§4, equation 1), one per
//! node, each shrunk toward its parent's so that thin leaves do no worse than the global map.
//!
//! A node's map minimises `‖Y − S·W‖² + τ·tr((W − W_parent)ᵀ Σ_parent (W − W_parent))` over its
//! centred frames, where `Σ_parent` is the parent's per-frame covariance of the principal
//! features: the same as adding `τ` pseudo-frames drawn like the parent's data and labelled by the
//! parent's map. `τ = 0` gives independent per-leaf least squares; `τ → ∞` gives the global map
//! with a per-leaf intercept. The root's map is plain (near-unregularised) least squares: the
//! single global linear model.

use super::tree::{NodeStats, Tree, NO_PARENT};
use nalgebra::DMatrix;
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
    match a.clone().cholesky() {
        Some(ch) => ch.solve(b),
        None => a
            .pseudo_inverse(1e-12)
            .map(|p| p * b)
            .unwrap_or_else(|_| DMatrix::zeros(s, b.ncols())),
    }
}

fn principal_block(st: &NodeStats, pf: &[usize]) -> DMatrix<f64> {
    DMatrix::from_fn(pf.len(), pf.len(), |a, b| st.scatter_sf[(a, pf[b])])
}

/// Weight matrices (`s × f`) of every node, top-down, with shrinkage `tau` (pseudo-frames).
pub fn fit_weights(tree: &Tree, stats: &[NodeStats], tau: f64) -> Vec<DMatrix<f64>> {
    let pf = &tree.principal_features;
    let mut out: Vec<DMatrix<f64>> = Vec::with_capacity(tree.nodes.len());
    // Nodes are stored breadth-first, so a parent always precedes its children.
    for (i, node) in tree.nodes.iter().enumerate() {
        let st = &stats[i];
        let sss = principal_block(st, pf);
        let w = if node.parent == NO_PARENT || tau == 0.0 {
            solve(sss, &st.scatter_sf)
        } else {
            let p = node.parent as usize;
            let sigma_p = principal_block(&stats[p], pf) / stats[p].n.max(1) as f64;
            let prior = &sigma_p * tau;
            let b = &st.scatter_sf + &prior * &out[p];
            solve(sss + prior, &b)
        };
        out.push(w);
    }
    out
}

/// The map of node `node` from its moments and weights.
pub fn to_map(tree: &Tree, st: &NodeStats, w: &DMatrix<f64>) -> LinearMap {
    let pf = &tree.principal_features;
    let f = st.mean.len();
    let mut weights = Vec::with_capacity(pf.len() * f);
    for j in 0..pf.len() {
        weights.extend((0..f).map(|c| w[(j, c)] as f32));
    }
    LinearMap {
        s_mean: pf.iter().map(|&c| st.mean[c] as f32).collect(),
        y_mean: st.mean.iter().map(|&v| v as f32).collect(),
        weights,
    }
}
