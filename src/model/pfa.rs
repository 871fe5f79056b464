//! Principal Feature Analysis (§3): picks the few markers whose coordinates best explain the rest.
//!
//! 1. PCA of the normalised poses; keep the `q` leading eigenvectors that explain
//!    `variance_fraction` of the variance (`A_q`, one row `V_i` per feature = marker axis).
//! 2. k-means on the absolute rows `|V_i|` with `K = q + extra_clusters`: features that move
//!    together land in one cluster. Many restarts, the lowest inertia wins, so the choice does not
//!    hinge on one random seed.
//! 3. The paper's cover step: a marker covers every cluster that holds one of its three features;
//!    pick a **minimum** set of markers covering all clusters (exact branch and bound), ties broken
//!    by importance (the marker's share of the retained variance, `Σ_axis |V_i|²`).

use super::kmeans::kmeans;
use super::linalg::sorted_eigen;
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PfaConfig {
    /// Fraction of the pose variance the `q` leading eigenvectors must explain.
    pub variance_fraction: f64,
    /// `K = q + extra_clusters` ("K slightly greater than the number of leading eigenvectors").
    pub extra_clusters: usize,
    pub restarts: usize,
}

impl Default for PfaConfig {
    fn default() -> Self {
        PfaConfig {
            variance_fraction: 0.95,
            extra_clusters: 2,
            restarts: 64,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PfaChoice {
    /// Marker indices, ascending.
    pub markers: Vec<usize>,
    pub q: usize,
    /// Variance fraction the `q` eigenvectors explain.
    pub pca_variance: f64,
    pub clusters: usize,
}

/// Runs PFA on the per-frame covariance `cov` (`3m × 3m`) of `m` markers.
pub fn select(cov: &DMatrix<f64>, cfg: &PfaConfig, seed: u64) -> PfaChoice {
    let f = cov.nrows();
    let (values, vectors) = sorted_eigen(cov);
    let total: f64 = values.iter().sum::<f64>().max(f64::MIN_POSITIVE);
    let mut q = 0;
    let mut acc = 0.0;
    while q < f && acc / total < cfg.variance_fraction {
        acc += values[q];
        q += 1;
    }
    let q = q.max(1);
    let pca_variance = values[..q].iter().sum::<f64>() / total;
    let k = (q + cfg.extra_clusters).min(f).min(128);
    let mut rows = Vec::with_capacity(f * q);
    for i in 0..f {
        for j in 0..q {
            rows.push(vectors[(i, j)].abs());
        }
    }
    let km = kmeans(&rows, q, k, cfg.restarts, 100, seed);
    let markers = f / 3;
    let importance: Vec<f64> = (0..markers)
        .map(|m| {
            (3 * m..3 * m + 3)
                .map(|i| rows[i * q..(i + 1) * q].iter().map(|v| v * v).sum::<f64>())
                .sum()
        })
        .collect();
    let mut covers = vec![0u128; markers];
    for (i, &c) in km.assignment.iter().enumerate() {
        covers[i / 3] |= 1u128 << c;
    }
    let mut chosen = minimum_cover(&covers, &importance);
    chosen.sort_unstable();
    PfaChoice {
        markers: chosen,
        q,
        pca_variance,
        clusters: k,
    }
}

/// A minimum-size set of items whose masks together cover the union of all masks; among sets of
/// that size, the one of largest total importance (exact search with a node budget, then greedy).
pub fn minimum_cover(covers: &[u128], importance: &[f64]) -> Vec<usize> {
    let universe = covers.iter().fold(0u128, |a, &b| a | b);
    let mut order: Vec<usize> = (0..covers.len()).filter(|&i| covers[i] != 0).collect();
    order.sort_by(|&a, &b| importance[b].total_cmp(&importance[a]));
    let greedy = greedy_cover(covers, &order, universe);
    let mut search = CoverSearch {
        covers,
        importance,
        order: &order,
        best: greedy.clone(),
        best_score: score(&greedy, importance),
        budget: 2_000_000,
    };
    let mut current = Vec::new();
    search.dfs(universe, &mut current);
    search.best
}

fn score(set: &[usize], importance: &[f64]) -> (usize, f64) {
    (set.len(), set.iter().map(|&i| importance[i]).sum())
}

fn greedy_cover(covers: &[u128], order: &[usize], universe: u128) -> Vec<usize> {
    let mut left = universe;
    let mut set = Vec::new();
    while left != 0 {
        // `order` is by importance, so `max_by_key` on the first maximum keeps the important one.
        let Some(&best) = order
            .iter()
            .rev()
            .max_by_key(|&&i| (covers[i] & left).count_ones())
        else {
            break;
        };
        set.push(best);
        left &= !covers[best];
    }
    set
}

struct CoverSearch<'a> {
    covers: &'a [u128],
    importance: &'a [f64],
    order: &'a [usize],
    best: Vec<usize>,
    best_score: (usize, f64),
    budget: usize,
}

impl CoverSearch<'_> {
    fn better(&self, set: &[usize]) -> bool {
        let (n, imp) = score(set, self.importance);
        n < self.best_score.0 || (n == self.best_score.0 && imp > self.best_score.1 + 1e-12)
    }

    fn dfs(&mut self, left: u128, current: &mut Vec<usize>) {
        if self.budget == 0 {
            return;
        }
        self.budget -= 1;
        if left == 0 {
            if self.better(current) {
                self.best_score = score(current, self.importance);
                self.best = current.clone();
            }
            return;
        }
        if current.len() + 1 > self.best_score.0 {
            return;
        }
        // Branch on the uncovered cluster with the fewest candidates.
        let mut pick = (u32::MAX, 0u32);
        let mut bits = left;
        while bits != 0 {
            let c = bits.trailing_zeros();
            bits &= bits - 1;
            let n = self
                .order
                .iter()
                .filter(|&&i| self.covers[i] >> c & 1 == 1)
                .count() as u32;
            if n < pick.0 {
                pick = (n, c);
            }
        }
        let c = pick.1;
        for &i in self.order {
            if self.covers[i] >> c & 1 == 1 && !current.contains(&i) {
                current.push(i);
                self.dfs(left & !self.covers[i], current);
                current.pop();
            }
        }
    }
}

/// How well a linear map from the markers in `chosen` explains all features, from the per-frame
/// covariance: `(fraction of variance explained, residual RMS per marker in mm)`.
pub fn linear_explained(cov: &DMatrix<f64>, chosen: &[usize]) -> (f64, f64) {
    let f = cov.nrows();
    let s: Vec<usize> = chosen.iter().flat_map(|&m| 3 * m..3 * m + 3).collect();
    let css = DMatrix::from_fn(s.len(), s.len(), |a, b| cov[(s[a], s[b])]);
    let csy = DMatrix::from_fn(s.len(), f, |a, b| cov[(s[a], b)]);
    let ridge = 1e-9 * css.trace().max(1e-12);
    let reg = css + DMatrix::identity(s.len(), s.len()) * ridge;
    let total = cov.trace();
    let Some(chol) = reg.cholesky() else {
        return (0.0, (total / (f / 3) as f64).sqrt());
    };
    let w = chol.solve(&csy);
    // Residual covariance trace: tr(Cyy) - tr(Cysᵀ W).
    let explained: f64 = csy.component_mul(&w).sum();
    let residual = (total - explained).max(0.0);
    (
        explained / total.max(f64::MIN_POSITIVE),
        (residual / (f / 3) as f64).sqrt(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimum_cover_beats_greedy_trap() {
        // Greedy takes item 0 (covers 4 of 6) then needs two more; {1, 2} covers all with two.
        let covers = [0b011110u128, 0b000111, 0b111000];
        let chosen = minimum_cover(&covers, &[3.0, 1.0, 1.0]);
        let mut c = chosen.clone();
        c.sort();
        assert_eq!(c, vec![1, 2]);
    }

    #[test]
    fn ties_in_size_go_to_the_more_important_markers() {
        let covers = [0b01u128, 0b01, 0b10];
        let chosen = minimum_cover(&covers, &[1.0, 2.0, 1.0]);
        assert!(chosen.contains(&1) && !chosen.contains(&0));
    }
}
