//! Lloyd's k-means with k-means++ seeding and restarts, deterministic for a given seed.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[derive(Debug, Clone)]
pub struct KMeans {
    /// `k × dim`, row-major.
    pub centroids: Vec<f64>,
    pub assignment: Vec<usize>,
    /// Sum of squared distances of points to their centroids.
    pub inertia: f64,
}

fn dist2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Clusters the `n × dim` row-major `points` into `k` groups: the best of `restarts` runs.
/// `k` is clamped to the number of points.
pub fn kmeans(
    points: &[f64],
    dim: usize,
    k: usize,
    restarts: usize,
    max_iter: usize,
    seed: u64,
) -> KMeans {
    let n = points.len() / dim;
    let k = k.clamp(1, n.max(1));
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut best: Option<KMeans> = None;
    for _ in 0..restarts.max(1) {
        let run = lloyd(points, dim, k, max_iter, &mut rng);
        if best.as_ref().is_none_or(|b| run.inertia < b.inertia) {
            best = Some(run);
        }
    }
    best.expect("at least one restart")
}

fn lloyd(points: &[f64], dim: usize, k: usize, max_iter: usize, rng: &mut ChaCha8Rng) -> KMeans {
    let n = points.len() / dim;
    let pt = |i: usize| &points[i * dim..(i + 1) * dim];
    // k-means++ seeding.
    let mut centroids = Vec::with_capacity(k * dim);
    centroids.extend_from_slice(pt(rng.gen_range(0..n)));
    let mut d2: Vec<f64> = (0..n).map(|i| dist2(pt(i), &centroids[0..dim])).collect();
    for c in 1..k {
        let total: f64 = d2.iter().sum();
        let pick = if total > 0.0 {
            let mut t = rng.gen::<f64>() * total;
            let mut pick = n - 1;
            for (i, &d) in d2.iter().enumerate() {
                if t < d {
                    pick = i;
                    break;
                }
                t -= d;
            }
            pick
        } else {
            rng.gen_range(0..n)
        };
        centroids.extend_from_slice(pt(pick));
        let new = &centroids[c * dim..(c + 1) * dim];
        for (i, d) in d2.iter_mut().enumerate() {
            *d = d.min(dist2(pt(i), new));
        }
    }
    let mut assignment = vec![usize::MAX; n];
    for _ in 0..max_iter.max(1) {
        let mut changed = false;
        for (i, a) in assignment.iter_mut().enumerate() {
            let p = pt(i);
            let mut best = (f64::INFINITY, 0);
            for c in 0..k {
                let d = dist2(p, &centroids[c * dim..(c + 1) * dim]);
                if d < best.0 {
                    best = (d, c);
                }
            }
            if *a != best.1 {
                *a = best.1;
                changed = true;
            }
        }
        if !changed {
            break;
        }
        let mut sums = vec![0.0; k * dim];
        let mut counts = vec![0usize; k];
        for (i, &a) in assignment.iter().enumerate() {
            counts[a] += 1;
            for (s, v) in sums[a * dim..(a + 1) * dim].iter_mut().zip(pt(i)) {
                *s += v;
            }
        }
        for c in 0..k {
            if counts[c] == 0 {
                // An empty cluster takes the point farthest from its centroid.
                let far = (0..n)
                    .max_by(|&a, &b| {
                        let da = dist2(pt(a), &centroids[assignment[a] * dim..][..dim]);
                        let db = dist2(pt(b), &centroids[assignment[b] * dim..][..dim]);
                        da.total_cmp(&db)
                    })
                    .unwrap_or(0);
                centroids[c * dim..(c + 1) * dim].copy_from_slice(pt(far));
            } else {
                for (dst, s) in centroids[c * dim..(c + 1) * dim]
                    .iter_mut()
                    .zip(&sums[c * dim..(c + 1) * dim])
                {
                    *dst = s / counts[c] as f64;
                }
            }
        }
    }
    let inertia = (0..n)
        .map(|i| dist2(pt(i), &centroids[assignment[i] * dim..][..dim]))
        .sum();
    KMeans {
        centroids,
        assignment,
        inertia,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separates_well_separated_blobs_deterministically() {
        let mut pts = Vec::new();
        for i in 0..30 {
            let j = (i % 5) as f64 * 0.1;
            pts.extend_from_slice(&[j, j]);
            pts.extend_from_slice(&[10.0 + j, 10.0 - j]);
        }
        let a = kmeans(&pts, 2, 2, 4, 50, 7);
        let b = kmeans(&pts, 2, 2, 4, 50, 7);
        assert_eq!(a.assignment, b.assignment);
        for i in (0..60).step_by(2) {
            assert_ne!(a.assignment[i], a.assignment[i + 1]);
            assert_eq!(a.assignment[i], a.assignment[0]);
        }
    }
}
