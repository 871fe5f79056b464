//! The fills a user already has, for comparison (`mocapdb bench-fill`): linear interpolation, a
//! cubic spline through the marker's measured samples, and a PCA fill on the take itself.
//!
//! Each takes a world take and returns it with every gap that has measured samples on both
//! sides filled (a gap at an end holds the nearest measured value), as the common tools do.

use crate::model::linalg::{masked_least_squares, sorted_eigen, Basis, Ridge};
use crate::take::Take;

/// Linear interpolation across each gap, per coordinate.
pub fn linear(take: &Take) -> Take {
    per_marker(take, |t, y, known| {
        let mut out = y.to_vec();
        for (i, o) in out.iter_mut().enumerate() {
            if known[i] {
                continue;
            }
            let l = (0..i).rev().find(|&j| known[j]);
            let r = (i + 1..y.len()).find(|&j| known[j]);
            *o = match (l, r) {
                (Some(l), Some(r)) => {
                    let u = (t[i] - t[l]) / (t[r] - t[l]);
                    y[l] + (y[r] - y[l]) * u
                }
                (Some(l), None) => y[l],
                (None, Some(r)) => y[r],
                (None, None) => f64::NAN,
            };
        }
        out
    })
}

/// A natural cubic spline through every measured sample of the marker (per coordinate), read
/// inside the gaps; outside the measured span, the nearest measured value.
pub fn cubic_spline(take: &Take) -> Take {
    per_marker(take, |t, y, known| {
        let xs: Vec<f64> = (0..y.len()).filter(|&i| known[i]).map(|i| t[i]).collect();
        let ys: Vec<f64> = (0..y.len()).filter(|&i| known[i]).map(|i| y[i]).collect();
        if xs.len() < 2 {
            return vec![ys.first().copied().unwrap_or(f64::NAN); y.len()];
        }
        let m = natural_second_derivatives(&xs, &ys);
        (0..y.len())
            .map(|i| {
                if known[i] {
                    y[i]
                } else {
                    spline_at(&xs, &ys, &m, t[i])
                }
            })
            .collect()
    })
}

/// The natural cubic spline through `(xs, ys)` (second derivatives `m`) at `x`; outside the
/// knots, the nearest knot's value.
pub(crate) fn spline_at(xs: &[f64], ys: &[f64], m: &[f64], x: f64) -> f64 {
    let n = xs.len();
    if x <= xs[0] {
        return ys[0];
    }
    if x >= xs[n - 1] {
        return ys[n - 1];
    }
    let seg = xs.partition_point(|&k| k <= x).saturating_sub(1).min(n - 2);
    let h = xs[seg + 1] - xs[seg];
    let (a, b) = ((xs[seg + 1] - x) / h, (x - xs[seg]) / h);
    a * ys[seg]
        + b * ys[seg + 1]
        + ((a.powi(3) - a) * m[seg] + (b.powi(3) - b) * m[seg + 1]) * h * h / 6.0
}

/// The second derivatives of the natural cubic spline through `(xs, ys)` (tridiagonal solve).
pub(crate) fn natural_second_derivatives(xs: &[f64], ys: &[f64]) -> Vec<f64> {
    let n = xs.len();
    let mut m = vec![0.0; n];
    if n < 3 {
        return m;
    }
    let mut c = vec![0.0; n];
    let mut d = vec![0.0; n];
    for i in 1..n - 1 {
        let (h0, h1) = (xs[i] - xs[i - 1], xs[i + 1] - xs[i]);
        let a = h0 / 6.0;
        let b = (h0 + h1) / 3.0;
        let cc = h1 / 6.0;
        let r = (ys[i + 1] - ys[i]) / h1 - (ys[i] - ys[i - 1]) / h0;
        let denom = b - a * c[i - 1];
        c[i] = cc / denom;
        d[i] = (r - a * d[i - 1]) / denom;
    }
    for i in (1..n - 1).rev() {
        m[i] = d[i] - c[i] * m[i + 1];
    }
    m
}

/// Runs `fill(times, values, known)` on every coordinate of every marker with a missing sample.
fn per_marker(take: &Take, fill: impl Fn(&[f64], &[f64], &[bool]) -> Vec<f64>) -> Take {
    let (n, m) = (take.frames(), take.points());
    let t: Vec<f64> = (0..n).map(|i| i as f64).collect();
    let mut out = take.clone();
    for p in 0..m {
        let known: Vec<bool> = (0..n).map(|fr| !take.is_missing(fr, p)).collect();
        if known.iter().all(|&k| k) || !known.iter().any(|&k| k) {
            continue;
        }
        for k in 0..3 {
            let y: Vec<f64> = (0..n)
                .map(|fr| take.positions_mm[(fr * m + p) * 3 + k] as f64)
                .collect();
            let v = fill(&t, &y, &known);
            for fr in (0..n).filter(|&fr| !known[fr]) {
                out.positions_mm[(fr * m + p) * 3 + k] = v[fr] as f32;
            }
        }
        for fr in 0..n {
            out.missing[fr * m + p] = false;
        }
    }
    out
}

/// Variance a PCA fill keeps (of the take's complete frames).
pub const PCA_VARIANCE: f64 = 0.99;

/// The PCA fill on the take itself (after Gløersen & Federolf 2016): principal components of
/// the take's complete frames (world coordinates, centred), enough for [`PCA_VARIANCE`]; each
/// frame's missing markers from the least-squares fit of its present ones in that subspace.
/// `None` when the take has fewer than 2 complete frames.
pub fn take_pca(take: &Take) -> Option<Take> {
    let (n, m) = (take.frames(), take.points());
    let f = 3 * m;
    let complete: Vec<usize> = (0..n)
        .filter(|&fr| (0..m).all(|p| !take.is_missing(fr, p)))
        .collect();
    if complete.len() < 2 {
        return None;
    }
    let row = |fr: usize| &take.positions_mm[fr * f..(fr + 1) * f];
    let mut mean = vec![0f64; f];
    for &fr in &complete {
        for (a, &v) in mean.iter_mut().zip(row(fr)) {
            *a += v as f64;
        }
    }
    mean.iter_mut().for_each(|v| *v /= complete.len() as f64);
    let mut cov = nalgebra::DMatrix::<f64>::zeros(f, f);
    for &fr in &complete {
        let c: Vec<f64> = row(fr)
            .iter()
            .zip(&mean)
            .map(|(&v, mu)| v as f64 - mu)
            .collect();
        for i in 0..f {
            for j in 0..=i {
                cov[(i, j)] += c[i] * c[j];
            }
        }
    }
    for i in 0..f {
        for j in 0..i {
            cov[(j, i)] = cov[(i, j)];
        }
    }
    let (values, vectors) = sorted_eigen(&cov);
    let total: f64 = values.iter().map(|v| v.max(0.0)).sum();
    let mut d = 0;
    let mut acc = 0.0;
    while d < f && acc < PCA_VARIANCE * total {
        acc += values[d].max(0.0);
        d += 1;
    }
    let rows: Vec<f64> = (0..d)
        .flat_map(|k| (0..f).map(move |i| (k, i)))
        .map(|(k, i)| vectors[(i, k)])
        .collect();
    let mut out = take.clone();
    for fr in 0..n {
        let miss: Vec<bool> = (0..m).map(|p| take.is_missing(fr, p)).collect();
        let present = miss.iter().filter(|&&x| !x).count();
        if present == m || present == 0 {
            continue;
        }
        let dk = d.min(3 * present);
        let r: Vec<f64> = row(fr)
            .iter()
            .zip(&mean)
            .map(|(&v, mu)| v as f64 - mu)
            .collect();
        let basis = Basis {
            rows: &rows[..dk * f],
            f,
            orthonormal: true,
            chol: None,
            ridge: Ridge {
                relative: 1e-6,
                absolute: 1e-9,
            },
        };
        let mut c = vec![0f64; dk];
        masked_least_squares(&basis, &r, &miss, &mut c);
        for p in (0..m).filter(|&p| miss[p]) {
            for k in 0..3 {
                let i = 3 * p + k;
                let v: f64 = (0..dk).map(|j| rows[j * f + i] * c[j]).sum();
                out.positions_mm[fr * f + i] = (mean[i] + v) as f32;
            }
            out.missing[fr * m + p] = false;
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn take(values: &[f64], missing: &[bool]) -> Take {
        Take {
            name: "b".into(),
            fps: 120.0,
            labels: vec!["A".into()],
            positions_mm: values.iter().flat_map(|&v| [v as f32, 0.0, 0.0]).collect(),
            missing: missing.to_vec(),
        }
    }

    #[test]
    fn linear_and_spline_are_exact_on_their_own_curves() {
        let line: Vec<f64> = (0..10).map(|i| 3.0 * i as f64).collect();
        let mut miss = vec![false; 10];
        miss[4] = true;
        miss[5] = true;
        let l = linear(&take(&line, &miss));
        assert_eq!(l.positions_mm[3 * 4], 12.0);
        // A natural spline reproduces a straight line exactly, and a smooth curve nearly.
        let s = cubic_spline(&take(&line, &miss));
        assert!((s.positions_mm[3 * 5] - 15.0).abs() < 1e-4);
        let curve: Vec<f64> = (0..40).map(|i| (i as f64 * 0.2).sin() * 100.0).collect();
        let mut miss = vec![false; 40];
        miss[20..24].iter_mut().for_each(|m| *m = true);
        let s = cubic_spline(&take(&curve, &miss));
        for (i, &c) in curve.iter().enumerate().take(24).skip(20) {
            assert!((s.positions_mm[3 * i] as f64 - c).abs() < 0.5, "{i}");
        }
        assert!(!s.missing.iter().any(|&m| m));
    }
}
