//! Principal Feature Analysis (§3): picks the few markers whose coordinates best explain the rest.
//!
//! 1. PCA of the normalised poses; keep the `q` leading eigenvectors that explain
//!    `variance_fraction` of the variance (`A_q`, one row `V_i` per feature = marker axis).
//! 2. k-means on the absolute rows `|V_i|` with `K = q + extra_clusters`: features that move
//!    together land in one cluster. Many restarts, the lowest inertia wins, so the choice does not
//!    hinge on one random seed.
//! 3. The paper's cover step: a marker covers every cluster that holds one of its three features;
//!    pick a **minimum** set of markers covering all clusters (exact branch and bound). Many
//!    minimum covers usually exist; the paper's "heuristic to weight the importance" is here the
//!    measure that matters downstream: the cover whose markers, through one linear map, explain
//!    the most pose variance (computed from the covariance, so it is cheap to try thousands).

use super::kmeans::kmeans;
use super::linalg::sorted_eigen;
use nalgebra::DMatrix;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// How principal feature analysis picks the principal markers.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PfaConfig {
    /// Fraction of the pose variance the `q` leading eigenvectors must explain.
    pub variance_fraction: f64,
    /// `K = q + extra_clusters` ("K slightly greater than the number of leading eigenvectors").
    pub extra_clusters: usize,
    /// k-means restarts; the lowest inertia wins.
    pub restarts: usize,
}

impl Default for PfaConfig {
    fn default() -> Self {
        PfaConfig {
            variance_fraction: 0.98,
            extra_clusters: 2,
            restarts: 64,
        }
    }
}

/// The markers PFA picked, and the PCA they came from.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PfaChoice {
    /// Marker indices, ascending.
    pub markers: Vec<usize>,
    /// `q`: leading eigenvectors kept.
    pub q: usize,
    /// Variance fraction the `q` eigenvectors explain.
    pub pca_variance: f64,
    /// Clusters of the k-means, `q + extra_clusters`.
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
    let markers = f / 3;
    let importance: Vec<f64> = (0..markers)
        .map(|m| {
            (3 * m..3 * m + 3)
                .map(|i| rows[i * q..(i + 1) * q].iter().map(|v| v * v).sum::<f64>())
                .sum()
        })
        .collect();
    // Every restart's clustering proposes its minimum covers; the pool, not one lucky
    // clustering, decides.
    let mut sizes = Vec::new();
    let mut pool: Vec<Vec<usize>> = Vec::new();
    let per_restart: Vec<Vec<Vec<usize>>> = (0..cfg.restarts.max(1))
        .into_par_iter()
        .map(|r| {
            let km = kmeans(&rows, q, k, 1, 100, seed.wrapping_add(r as u64));
            let mut covers = vec![0u128; markers];
            for (i, &c) in km.assignment.iter().enumerate() {
                covers[i / 3] |= 1u128 << c;
            }
            minimum_covers(&covers, &importance, COVERS_PER_RESTART)
        })
        .collect();
    for found in per_restart {
        sizes.push(found[0].len());
        pool.extend(found);
    }
    sizes.sort_unstable();
    let size = sizes[sizes.len() / 2];
    let score = |set: &[usize]| linear_explained(cov, set).0;
    let mut chosen = pool
        .into_par_iter()
        .filter(|c| c.len() == size)
        .map(|c| (score(&c), c))
        .collect::<Vec<_>>()
        .into_iter()
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, c)| c)
        .unwrap_or_default();
    polish(cov, &mut chosen, markers);
    chosen.sort_unstable();
    PfaChoice {
        markers: chosen,
        q,
        pca_variance,
        clusters: k,
    }
}

/// Minimum covers each k-means restart contributes to the pool.
const COVERS_PER_RESTART: usize = 32;

/// Local search at fixed size: swap one chosen marker for an unchosen one while that raises the
/// variance the set explains. PFA decides how many markers and where to start; this step makes
/// the final set a local optimum of what the markers are for, which restarts agree on.
pub fn polish(cov: &DMatrix<f64>, chosen: &mut Vec<usize>, markers: usize) {
    let mut best = linear_explained(cov, chosen).0;
    loop {
        let mut improved = None;
        for slot in 0..chosen.len() {
            for cand in 0..markers {
                if chosen.contains(&cand) {
                    continue;
                }
                let mut trial = chosen.clone();
                trial[slot] = cand;
                let e = linear_explained(cov, &trial).0;
                if e > best + 1e-9 && improved.as_ref().is_none_or(|(b, _)| e > *b) {
                    improved = Some((e, trial));
                }
            }
        }
        match improved {
            Some((e, trial)) => {
                best = e;
                *chosen = trial;
            }
            None => return,
        }
    }
}

/// Up to `limit` distinct minimum-size covers (see [`minimum_cover`]), most important first.
pub fn minimum_covers(covers: &[u128], importance: &[f64], limit: usize) -> Vec<Vec<usize>> {
    let best = minimum_cover(covers, importance);
    let universe = covers.iter().fold(0u128, |a, &b| a | b);
    let mut order: Vec<usize> = (0..covers.len()).filter(|&i| covers[i] != 0).collect();
    order.sort_by(|&a, &b| importance[b].total_cmp(&importance[a]));
    let mut found = vec![best.clone()];
    let mut seen = std::collections::HashSet::new();
    let mut key = best.clone();
    key.sort_unstable();
    seen.insert(key);
    enumerate_covers(
        covers,
        &order,
        universe,
        best.len(),
        0,
        &mut Vec::new(),
        &mut found,
        &mut seen,
        limit,
        &mut 2_000_000usize,
    );
    found
}

#[allow(clippy::too_many_arguments)]
fn enumerate_covers(
    covers: &[u128],
    order: &[usize],
    left: u128,
    size: usize,
    from: usize,
    current: &mut Vec<usize>,
    found: &mut Vec<Vec<usize>>,
    seen: &mut std::collections::HashSet<Vec<usize>>,
    limit: usize,
    budget: &mut usize,
) {
    if found.len() >= limit || *budget == 0 {
        return;
    }
    *budget -= 1;
    if left == 0 {
        let mut key = current.clone();
        key.sort_unstable();
        if seen.insert(key) {
            found.push(current.clone());
        }
        return;
    }
    if current.len() >= size {
        return;
    }
    // The lowest uncovered cluster must be covered by one of the remaining items.
    let c = left.trailing_zeros();
    for (k, &i) in order.iter().enumerate().skip(from) {
        let _ = k;
        if covers[i] >> c & 1 == 1 && !current.contains(&i) {
            current.push(i);
            enumerate_covers(
                covers,
                order,
                left & !covers[i],
                size,
                0,
                current,
                found,
                seen,
                limit,
                budget,
            );
            current.pop();
        }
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
    // Explained variance tr(Cysᵀ Css⁻¹ Csy) = ‖L⁻¹ Csy‖² with Css = L Lᵀ: one triangular solve.
    let explained = chol
        .l()
        .solve_lower_triangular(&csy)
        .map_or(0.0, |half| half.norm_squared());
    let residual = (total - explained).max(0.0);
    (
        explained / total.max(f64::MIN_POSITIVE),
        (residual / (f / 3) as f64).sqrt(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Four independent markers with 12 uncorrelated coordinates, and four exact copies (offset).
    #[test]
    fn pfa_picks_one_marker_of_each_dependent_group_and_explains_everything() {
        let n = 2400;
        let markers = 8;
        let mut data = vec![0f32; n * markers * 3];
        for i in 0..n {
            let t = i as f64 / n as f64 * std::f64::consts::TAU;
            for m in 0..4 {
                for a in 0..3 {
                    let latent = m * 3 + a;
                    // Distinct frequencies over whole periods: exactly uncorrelated, distinct variances.
                    let v = (latent as f64 + 1.0) * 20.0 * ((latent + 1) as f64 * t).sin();
                    data[(i * markers + m) * 3 + a] = v as f32;
                    data[(i * markers + m + 4) * 3 + a] = (v + 100.0) as f32;
                }
            }
        }
        let rows = crate::model::linalg::Rows::new(&data, markers * 3);
        let idx: Vec<u32> = (0..n as u32).collect();
        let mu = crate::model::linalg::mean(rows, &idx);
        let cov = crate::model::linalg::scatter(rows, &idx, &mu) / n as f64;
        let cfg = PfaConfig {
            variance_fraction: 0.9999,
            extra_clusters: 0,
            restarts: 32,
        };
        let choice = select(&cov, &cfg, 5);
        assert_eq!(choice.q, 12);
        assert_eq!(choice.markers.len(), 4, "{:?}", choice.markers);
        let groups: std::collections::BTreeSet<usize> =
            choice.markers.iter().map(|m| m % 4).collect();
        assert_eq!(groups.len(), 4, "one of each group: {:?}", choice.markers);
        let (explained, rms) = linear_explained(&cov, &choice.markers);
        assert!(explained > 0.999_99 && rms < 0.1, "{explained} {rms}");
    }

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
