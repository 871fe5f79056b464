//! The take's regression fitted near the gap: the hidden marker as an affine function of its
//! donors over the frames around the gap only, weighted by their nearness in time.
//!
//! The principal function is [`fit`]; [`LocalFit::predict`] reads it. The `Take` source
//! regresses a marker on every present marker under the covariance of the whole take; over a
//! short stretch the relation between a marker and the markers near it is nearly linear even
//! where it is not over the take (soft tissue slides, a segment turns far from where it was).
//! A marker on a rigid segment is an exact affine function of four non-coplanar markers of the
//! segment in any motion (its position is a fixed affine combination of theirs), so where the
//! segment is rigid over the window the fit is exact; where the relation drifts over the take,
//! the window follows it. The coefficients are shrunk toward the whole take's regression on the
//! same donors (a ridge toward it, not toward zero), so a window that shows the donors barely
//! moving falls back on the take's relation.

use super::sources::cholesky_ridged;
use crate::model::linalg::cholesky_solve;

/// One frame of a local fit: its weight, the donors' coordinates and the marker's.
pub struct Sample<'a> {
    /// Weight (nearness in time).
    pub w: f64,
    /// The donors' coordinates (3 per donor).
    pub z: &'a [f32],
    /// The marker.
    pub y: [f64; 3],
}

/// An affine map from the donors' coordinates to the marker's.
#[derive(Debug, Clone)]
pub struct LocalFit {
    mean_z: Vec<f64>,
    mean_y: [f64; 3],
    /// Per axis, `k` coefficients (row-major `3 × k`).
    coef: Vec<f64>,
}

/// Standard deviation of the time weights, seconds: the frames within about this of the gap's
/// edges carry the fit.
pub const SIGMA_S: f64 = 0.5;

/// Frames further than this many standard deviations from the gap are not read.
pub const REACH_SIGMAS: f64 = 2.0;

/// The ridge toward the take's regression, relative to the mean weighted variance of the
/// donors' coordinates.
pub const RIDGE: f64 = 1e-2;

/// Fewest frames a fit is made from (an affine map of `k` coordinates needs more than `k`).
pub const MIN_FRAMES: usize = 8;

/// The weighted least-squares affine map from `samples`' donor coordinates (`k` each) to the
/// marker, its coefficients shrunk toward `prior` (`3 × k`, row-major; zero when `None`) by
/// [`RIDGE`]. `None` with fewer than [`MIN_FRAMES`] samples or no weight.
pub fn fit(samples: &[Sample], k: usize, prior: Option<&[f64]>) -> Option<LocalFit> {
    fit_with(samples, k, prior, RIDGE)
}

/// [`fit`] with the ridge `relative` to the donors' mean weighted variance.
fn fit_with(
    samples: &[Sample],
    k: usize,
    prior: Option<&[f64]>,
    relative: f64,
) -> Option<LocalFit> {
    let total: f64 = samples.iter().map(|s| s.w).sum();
    if samples.len() < MIN_FRAMES.max(k / 3 + 2) || total <= 0.0 || k == 0 {
        return None;
    }
    let mut mean_z = vec![0f64; k];
    let mut mean_y = [0f64; 3];
    for s in samples {
        for (m, &z) in mean_z.iter_mut().zip(s.z) {
            *m += s.w * z as f64;
        }
        for (m, y) in mean_y.iter_mut().zip(s.y) {
            *m += s.w * y;
        }
    }
    mean_z.iter_mut().for_each(|m| *m /= total);
    mean_y.iter_mut().for_each(|m| *m /= total);
    let mut szz = vec![0f64; k * k];
    let mut szy = vec![0f64; 3 * k];
    let mut c = vec![0f64; k];
    for s in samples {
        for (ci, (&z, m)) in c.iter_mut().zip(s.z.iter().zip(&mean_z)) {
            *ci = z as f64 - m;
        }
        for i in 0..k {
            let wi = s.w * c[i];
            for j in 0..=i {
                szz[i * k + j] += wi * c[j];
            }
            for a in 0..3 {
                szy[a * k + i] += wi * (s.y[a] - mean_y[a]);
            }
        }
    }
    for i in 0..k {
        for j in 0..i {
            szz[j * k + i] = szz[i * k + j];
        }
    }
    let trace: f64 = (0..k).map(|i| szz[i * k + i]).sum();
    let ridge = relative * trace / k as f64 + 1e-6 * total;
    let lo = cholesky_ridged(&mut szz, k, ridge)?;
    let mut coef = vec![0f64; 3 * k];
    for a in 0..3 {
        let mut b: Vec<f64> = (0..k)
            .map(|i| szy[a * k + i] + prior.map_or(0.0, |p| ridge * p[a * k + i]))
            .collect();
        cholesky_solve(&lo, &mut b);
        coef[a * k..(a + 1) * k].copy_from_slice(&b);
    }
    Some(LocalFit {
        mean_z,
        mean_y,
        coef,
    })
}

impl LocalFit {
    /// The marker given the donors' coordinates `z`.
    pub fn predict(&self, z: &[f32]) -> [f64; 3] {
        let k = self.mean_z.len();
        [0, 1, 2].map(|a| {
            self.mean_y[a]
                + self.coef[a * k..(a + 1) * k]
                    .iter()
                    .zip(z.iter().zip(&self.mean_z))
                    .map(|(c, (&z, m))| c * (z as f64 - m))
                    .sum::<f64>()
        })
    }
}

/// The Gaussian time weight of a frame `dist` frames from the gap at `fps`.
pub fn weight(dist: usize, fps: f64) -> f64 {
    let sigma = (SIGMA_S * fps).max(1.0);
    (-0.5 * (dist as f64 / sigma).powi(2)).exp()
}

/// Frames read on each side of a gap at `fps`.
pub fn reach(fps: f64) -> usize {
    (REACH_SIGMAS * SIGMA_S * fps).ceil().max(MIN_FRAMES as f64) as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A marker fixed to four non-coplanar donors of a turning, moving segment is an affine
    /// function of them; here it slides to another place on the segment halfway through the
    /// take, so the relation over the whole take is wrong on both halves, and the fit over the
    /// frames of one half is exact there without a ridge whatever the prior, and within the
    /// ridge's pull toward the prior (under a millimetre here) with it.
    #[test]
    fn a_marker_rigid_with_its_donors_over_the_window_is_fitted_exactly() {
        let body = [
            [0.0, 0.0, 0.0],
            [100.0, 0.0, 0.0],
            [0.0, 80.0, 0.0],
            [0.0, 0.0, 60.0],
        ];
        let place = |fr: usize| {
            if fr < 200 {
                [30.0, 20.0, 10.0]
            } else {
                [60.0, -25.0, 40.0]
            }
        };
        // Rotation about a slowly tilting axis and a translation, per frame.
        let pose = |fr: usize, x: [f64; 3]| -> [f64; 3] {
            let t = fr as f64 * 0.02;
            let (c, s) = (t.cos(), t.sin());
            let (c2, s2) = ((0.3 * t).cos(), (0.3 * t).sin());
            let r = [x[0] * c - x[1] * s, x[0] * s + x[1] * c, x[2]];
            let r = [r[0], r[1] * c2 - r[2] * s2, r[1] * s2 + r[2] * c2];
            [
                r[0] + 5.0 * t,
                r[1] - 3.0 * t * t,
                r[2] + 40.0 * (0.5 * t).sin(),
            ]
        };
        let donors: Vec<Vec<f32>> = (0..400)
            .map(|fr| {
                body.iter()
                    .flat_map(|&b| pose(fr, b))
                    .map(|v| v as f32)
                    .collect()
            })
            .collect();
        let marker = |fr: usize| pose(fr, place(fr));
        // Time-weighted (`near`) or every frame alike.
        let samples = |frames: std::ops::Range<usize>, near: bool| -> Vec<Sample> {
            frames
                .filter(|fr| !(300..312).contains(fr))
                .map(|fr| Sample {
                    w: if near {
                        weight(fr.abs_diff(306), 120.0)
                    } else {
                        1.0
                    },
                    z: &donors[fr],
                    y: marker(fr),
                })
                .collect()
        };
        let err = |f: &LocalFit| -> f64 {
            (300..312)
                .map(|fr| {
                    let (a, b) = (f.predict(&donors[fr]), marker(fr));
                    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
                })
                .fold(0.0, f64::max)
        };
        let whole = fit(&samples(0..400, false), 12, None).expect("a fit");
        let near = samples(240..372, true);
        let prior: Vec<f64> = (0..36).map(|i| (i % 5) as f64 * 0.1).collect();
        let exact = fit_with(&near, 12, None, 0.0).expect("a fit");
        let exact_prior = fit_with(&near, 12, Some(&prior), 0.0).expect("a fit");
        let ridged = fit(&near, 12, Some(&prior)).expect("a fit");
        assert!(err(&whole) > 5.0, "the whole take's fit {}", err(&whole));
        assert!(err(&exact) < 0.01, "the local fit {}", err(&exact));
        assert!(
            err(&exact_prior) < 0.01,
            "with a prior {}",
            err(&exact_prior)
        );
        assert!(
            err(&ridged) < 1.0,
            "ridged toward the prior {}",
            err(&ridged)
        );
        // Too few frames: no fit.
        assert!(fit(&samples(300..316, true), 12, None).is_none());
    }
}
