//! What each source says a gap's marker was, frame by frame, in the model's normalised frame.
//!
//! The principal type is [`Source`]. Each source estimates the hidden marker over the gap and
//! over the measured context frames around it (with the marker hidden there too), and
//! [`edge_corrected`] shifts every source but the trajectory's by its own error at the gap's
//! edges, interpolated across the gap, so each one meets the measured samples on both sides:
//! a source that is biased (another body's leaf, the take's average relation between markers)
//! is biased nearly the same way on either side of a short gap.

use super::gaps::{Gap, MarkerSet};
use crate::model::linalg::{cholesky_solve, masked_least_squares, Basis, Ridge};
use crate::model::{Model, NormalisedTake};

/// The sources of a fill.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Source {
    /// The marker's own trajectory in the world: a cubic across the gap, with the marker's
    /// value and velocity at both edges.
    TimeWorld,
    /// The same in the normalised frame: the root's motion, measured through the gap, carries
    /// the marker along.
    TimeLocal,
    /// A natural cubic spline through the marker's measured samples around the gap (world).
    Spline,
    /// The take's own marker correlations: the marker's conditional mean given the markers
    /// present through the gap, under the take's covariance (Gloersen & Federolf's PCA fill,
    /// as a regression).
    Take,
    /// The same relation fitted on the frames near the gap only ([`super::local`]): the marker
    /// as an affine function of its rigid and pattern donors, Gaussian-weighted in time and
    /// shrunk toward the take's regression on them.
    TakeLocal,
    /// The markers that keep their distance to it (its rigid segment) carry it from the
    /// gap's edges ([`super::rigid`]).
    Rigid,
    /// Its trajectory relative to those markers, interpolated across the gap and carried by
    /// their motion ([`super::rigid::followed`]).
    Followed,
    /// A pattern fill: the marker's offset to each of its pattern donors (the markers the
    /// take shows moving most like it, [`pattern_donors`]) through a natural cubic spline
    /// ([`spline`]) across the gap, added to the donor's measured position, averaged over the
    /// donors. The spline of the offset is the spline of the marker corrected by the donor's
    /// own spline error over the gap, so the motion the marker shares with its neighbours (the
    /// segment's, the root's) is measured, not interpolated.
    Pattern,
    /// The same with the one donor whose offset varies least.
    PatternNearest,
    /// The model's §5.2 map from the principal markers, as [`crate::estimate::from_principal_with`]
    /// makes it (by default over time and held to the take's bone lengths).
    ModelMap,
    /// The model's leaf subspace fitted to every present marker.
    ModelFit,
}

/// Every source, in the order their weights are kept.
pub const SOURCES: [Source; 11] = [
    Source::TimeWorld,
    Source::TimeLocal,
    Source::Spline,
    Source::Take,
    Source::TakeLocal,
    Source::Rigid,
    Source::Followed,
    Source::Pattern,
    Source::PatternNearest,
    Source::ModelMap,
    Source::ModelFit,
];

impl Source {
    /// The least its mean squared error is taken to grow per octave of depth beyond the
    /// octaves a gap's simulations reached: a trajectory's error grows at least linearly with
    /// depth (4 per octave), the take's relations between markers hold less well the further
    /// the pose is from the edges' (2), and the model's does not depend on depth (1). So where
    /// the take cannot show what happens deep in a long gap, the fill leans on the model.
    pub fn growth_floor(self) -> f64 {
        match self {
            Source::TimeWorld
            | Source::TimeLocal
            | Source::Spline
            | Source::Followed
            | Source::Pattern
            | Source::PatternNearest => 4.0,
            Source::Take | Source::TakeLocal | Source::Rigid => 2.0,
            Source::ModelMap | Source::ModelFit => 1.0,
        }
    }

    /// The kind a user is told: `time`, `take` or `model`.
    pub fn family(self) -> usize {
        match self {
            Source::TimeWorld | Source::TimeLocal | Source::Spline => 0,
            Source::Take
            | Source::TakeLocal
            | Source::Rigid
            | Source::Followed
            | Source::Pattern
            | Source::PatternNearest => 1,
            Source::ModelMap | Source::ModelFit => 2,
        }
    }
}

/// A marker's position per frame of a window, `None` where the source has nothing.
pub type Track = Vec<Option<[f64; 3]>>;

/// The frames a source is run over for `gap`: the gap and up to [`super::gaps::CONTEXT_FRAMES`]
/// measured frames on each side it has.
pub fn window(gap: &Gap, frames: usize) -> std::ops::Range<usize> {
    let c = super::gaps::CONTEXT_FRAMES;
    let lo = if gap.kind.left() {
        gap.start.saturating_sub(c)
    } else {
        gap.start
    };
    let hi = if gap.kind.right() {
        (gap.end + c).min(frames)
    } else {
        gap.end
    };
    lo..hi
}

/// Cubic Hermite across the gap through the track's edge values with its edge velocities
/// (each a least-squares slope over the context frames); one side held constant when only one
/// side is measured. `track` covers `win`, measured (`Some`) in the context frames.
pub fn hermite(track: &Track, win: &std::ops::Range<usize>, gap: &Gap) -> Track {
    let at = |fr: usize| track[fr - win.start];
    let side = |frames: Vec<usize>| -> Option<([f64; 3], [f64; 3])> {
        let pts: Vec<(f64, [f64; 3])> = frames
            .iter()
            .filter_map(|&fr| at(fr).map(|x| (fr as f64, x)))
            .collect();
        let edge = pts.first()?.1;
        Some((edge, edge_velocity(&pts)))
    };
    let left = gap
        .kind
        .left()
        .then(|| side((win.start..gap.start).rev().collect()))
        .flatten();
    let right = gap
        .kind
        .right()
        .then(|| side((gap.end..win.end).collect()))
        .flatten();
    let mut out: Track = (win.start..win.end).map(at).collect();
    let span = (gap.end - gap.start + 1) as f64;
    for fr in gap.start..gap.end {
        let v =
            match (left, right) {
                (Some((x0, v0)), Some((x1, v1))) => {
                    let u = (fr + 1 - gap.start) as f64 / span;
                    let (h00, h10) = (
                        2.0 * u.powi(3) - 3.0 * u * u + 1.0,
                        u.powi(3) - 2.0 * u * u + u,
                    );
                    let (h01, h11) = (-2.0 * u.powi(3) + 3.0 * u * u, u.powi(3) - u * u);
                    Some([0, 1, 2].map(|k| {
                        h00 * x0[k] + h10 * span * v0[k] + h01 * x1[k] + h11 * span * v1[k]
                    }))
                }
                (Some((x0, _)), None) => Some(x0),
                (None, Some((x1, _))) => Some(x1),
                (None, None) => None,
            };
        out[fr - win.start] = v;
    }
    out
}

/// How long a source's error at a gap's edge says something about its error inside, seconds:
/// the correction decays from the edge's error to the source's usual error over the take with
/// this time constant. A model's error depends on the pose, and a long gap's middle is another
/// pose than its edges (BENCHMARKS.md, "Gaps filled from the whole take").
pub const EDGE_MEMORY_S: f64 = 0.5;

/// The velocity at the edge of the points `(t, x)` (frames, the edge first): the least-squares
/// slope through them (zero for one point). Fitted over the few context frames, it smooths the
/// markers' noise; a quadratic's slope at the edge was tried and amplified the noise
/// (BENCHMARKS.md, "Gaps filled from the whole take").
pub(crate) fn edge_velocity(pts: &[(f64, [f64; 3])]) -> [f64; 3] {
    let mut v = [0.0; 3];
    if pts.len() >= 2 {
        let tm = pts.iter().map(|p| p.0).sum::<f64>() / pts.len() as f64;
        let stt: f64 = pts.iter().map(|p| (p.0 - tm).powi(2)).sum();
        for (k, vk) in v.iter_mut().enumerate() {
            let xm = pts.iter().map(|p| p.1[k]).sum::<f64>() / pts.len() as f64;
            let stx: f64 = pts.iter().map(|p| (p.0 - tm) * (p.1[k] - xm)).sum();
            *vk = stx / stt;
        }
    }
    v
}

/// A natural cubic spline through the marker's measured samples within [`SPLINE_REACH`] frames
/// of the gap (`sample(frame)`: the sample, `None` where not measured or inside the gap), read
/// inside the gap: the spline every tool has, local so its cost is the gap's.
pub fn spline(sample: &dyn Fn(usize) -> Option<[f64; 3]>, gap: &Gap, frames: usize) -> Track {
    let lo = gap.start.saturating_sub(SPLINE_REACH);
    let hi = (gap.end + SPLINE_REACH).min(frames);
    let known: Vec<(f64, [f64; 3])> = (lo..hi)
        .filter(|fr| !(gap.start..gap.end).contains(fr))
        .filter_map(|fr| sample(fr).map(|x| (fr as f64, x)))
        .collect();
    let before = known.iter().any(|k| (k.0 as usize) < gap.start);
    let after = known.iter().any(|k| (k.0 as usize) >= gap.end);
    if !(before && after) || known.len() < 3 {
        return vec![None; gap.len()];
    }
    let xs: Vec<f64> = known.iter().map(|k| k.0).collect();
    let per_axis: Vec<Vec<f64>> = (0..3)
        .map(|a| {
            let ys: Vec<f64> = known.iter().map(|k| k.1[a]).collect();
            let m = super::baselines::natural_second_derivatives(&xs, &ys);
            (gap.start..gap.end)
                .map(|fr| super::baselines::spline_at(&xs, &ys, &m, fr as f64))
                .collect()
        })
        .collect();
    (0..gap.len())
        .map(|i| Some([per_axis[0][i], per_axis[1][i], per_axis[2][i]]))
        .collect()
}

/// Donors a pattern fill averages over.
pub const PATTERN_DONORS: usize = 4;

/// The pattern donors of marker `p` among `given`: the [`PATTERN_DONORS`] markers whose
/// offset to `p` varies least over the take (normalised frame; the trace of the offset's
/// covariance), the least first.
pub fn pattern_donors(stats: &TakeStats, p: usize, given: &[usize]) -> Vec<usize> {
    let mut c: Vec<(f64, usize)> = given
        .iter()
        .filter(|&&q| q != p)
        .map(|&q| (stats.offset_variance(p, q), q))
        .filter(|(v, _)| v.is_finite())
        .collect();
    c.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    c.into_iter().take(PATTERN_DONORS).map(|(_, q)| q).collect()
}

/// A pattern fill of a gap (world): per donor `q`, `q` plus the natural spline ([`spline`])
/// of the offset `p − q` through the samples measuring both, averaged over the donors that
/// give one; `sample(frame, marker)` reads measured samples (`None` where not measured).
pub fn pattern(
    sample: &dyn Fn(usize, usize) -> Option<[f64; 3]>,
    p: usize,
    donors: &[usize],
    gap: &Gap,
    frames: usize,
) -> Track {
    let mut sum = vec![([0f64; 3], 0usize); gap.len()];
    for &q in donors {
        let offset = |fr: usize| -> Option<[f64; 3]> {
            let (a, b) = (sample(fr, p)?, sample(fr, q)?);
            Some([a[0] - b[0], a[1] - b[1], a[2] - b[2]])
        };
        for (i, o) in spline(&offset, gap, frames).into_iter().enumerate() {
            let (Some(o), Some(d)) = (o, sample(gap.start + i, q)) else {
                continue;
            };
            for k in 0..3 {
                sum[i].0[k] += o[k] + d[k];
            }
            sum[i].1 += 1;
        }
    }
    sum.into_iter()
        .map(|(s, n)| (n > 0).then(|| s.map(|v| v / n as f64)))
        .collect()
}

/// Measured frames on each side a gap's spline reads.
pub const SPLINE_REACH: usize = 24;

/// Shifts `est` (a source's estimate over `win`) by its error at the gap's edges: the measured
/// `truth` minus `est` at the last measured frame before the gap and the first after it,
/// interpolated across the gap, relaxing toward `bias` (the source's mean error over the take)
/// with depth ([`EDGE_MEMORY_S`] at `fps`; never, without `fps`). The corrected estimate is `None` inside the gap where
/// `est` is, and equal to `truth` in the context frames.
pub fn edge_corrected(
    est: &Track,
    truth: &Track,
    win: &std::ops::Range<usize>,
    gap: &Gap,
    bias: [f64; 3],
    fps: Option<f64>,
) -> Track {
    let resid = |fr: usize| -> Option<[f64; 3]> {
        let (e, t) = (est[fr - win.start]?, truth[fr - win.start]?);
        Some([t[0] - e[0], t[1] - e[1], t[2] - e[2]])
    };
    let left = (gap.kind.left() && gap.start > win.start)
        .then(|| resid(gap.start - 1))
        .flatten();
    let right = (gap.kind.right() && gap.end < win.end)
        .then(|| resid(gap.end))
        .flatten();
    let mut out: Track = truth.clone();
    let span = (gap.end - gap.start + 1) as f64;
    let tau = fps.map_or(f64::INFINITY, |fps| (EDGE_MEMORY_S * fps).max(1.0));
    for fr in gap.start..gap.end {
        let c = match (left, right) {
            (Some(l), Some(r)) => {
                let u = (fr + 1 - gap.start) as f64 / span;
                Some([0, 1, 2].map(|k| l[k] * (1.0 - u) + r[k] * u))
            }
            (Some(l), None) => Some(l),
            (None, Some(r)) => Some(r),
            (None, None) => None,
        };
        let keep = (-((gap.depth(fr) - 1) as f64) / tau).exp();
        let c = c.map_or(bias, |c| {
            [0, 1, 2].map(|k| bias[k] + (c[k] - bias[k]) * keep)
        });
        out[fr - win.start] = est[fr - win.start].map(|e| [e[0] + c[0], e[1] + c[1], e[2] + c[2]]);
    }
    out
}

/// The take's own statistics in the normalised frame: the mean and covariance of every
/// coordinate over the frames where it (and, for a covariance entry, its partner) is present.
pub struct TakeStats {
    f: usize,
    mean: Vec<f64>,
    cov: Vec<f64>,
    /// Per marker pair (`m × m`): how much their distance varies over the frames measuring
    /// both (standard deviation, mm); infinite for a pair never measured together twice.
    pub distance_spread_mm: Vec<f64>,
}

/// The take regression's ridge, relative to the mean variance of the predictors: the take's
/// covariance is estimated from its own frames, so a little shrinkage keeps a short take from
/// fitting noise.
pub const TAKE_RIDGE: f64 = 1e-3;

impl TakeStats {
    /// Mean and pairwise-complete covariance of `take`'s present coordinates.
    pub fn measure(take: &NormalisedTake) -> TakeStats {
        let (m, f) = (take.markers, take.markers * 3);
        let mut sum = vec![0f64; f];
        let mut cnt = vec![0f64; m];
        let usable: Vec<usize> = (0..take.frames()).filter(|&fr| take.root_ok[fr]).collect();
        for &fr in &usable {
            let (x, miss) = (take.pose(fr), take.frame_missing(fr));
            for p in (0..m).filter(|&p| !miss[p]) {
                cnt[p] += 1.0;
                for k in 0..3 {
                    sum[3 * p + k] += x[3 * p + k] as f64;
                }
            }
        }
        let mean: Vec<f64> = (0..f).map(|i| sum[i] / cnt[i / 3].max(1.0)).collect();
        // Pairwise sums of centred products and their counts, per marker pair.
        let mut cov = vec![0f64; f * f];
        let mut pair = vec![0f64; m * m];
        let mut dist = vec![(0f64, 0f64); m * m];
        let mut c = vec![0f64; f];
        for &fr in &usable {
            let (x, miss) = (take.pose(fr), take.frame_missing(fr));
            for i in 0..f {
                c[i] = if miss[i / 3] {
                    0.0
                } else {
                    x[i] as f64 - mean[i]
                };
            }
            let present: Vec<usize> = (0..m).filter(|&p| !miss[p]).collect();
            for &p in &present {
                for &q in &present {
                    pair[p * m + q] += 1.0;
                    let d: f64 = (0..3)
                        .map(|k| (x[3 * p + k] as f64 - x[3 * q + k] as f64).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    dist[p * m + q].0 += d;
                    dist[p * m + q].1 += d * d;
                }
                for i in 3 * p..3 * p + 3 {
                    let row = &mut cov[i * f..(i + 1) * f];
                    for &q in &present {
                        for j in 3 * q..3 * q + 3 {
                            row[j] += c[i] * c[j];
                        }
                    }
                }
            }
        }
        for i in 0..f {
            for j in 0..f {
                let n = pair[(i / 3) * m + j / 3];
                cov[i * f + j] = if n > 1.0 { cov[i * f + j] / n } else { 0.0 };
            }
        }
        let distance_spread_mm = dist
            .iter()
            .zip(&pair)
            .map(|(&(s1, s2), &n)| {
                if n < 2.0 {
                    f64::INFINITY
                } else {
                    (s2 / n - (s1 / n).powi(2)).max(0.0).sqrt()
                }
            })
            .collect();
        TakeStats {
            f,
            mean,
            cov,
            distance_spread_mm,
        }
    }

    /// How much marker `p`'s offset to marker `q` varies over the take (normalised frame, mm²:
    /// the trace of the offset's covariance); infinite for a pair never measured together.
    pub fn offset_variance(&self, p: usize, q: usize) -> f64 {
        let m = self.f / 3;
        if self.distance_spread_mm[p * m + q].is_infinite() {
            return f64::INFINITY;
        }
        let c = |i: usize, j: usize| self.cov[i * self.f + j];
        (0..3)
            .map(|k| {
                c(3 * p + k, 3 * p + k) + c(3 * q + k, 3 * q + k) - 2.0 * c(3 * p + k, 3 * q + k)
            })
            .sum()
    }

    /// The regression of marker `p` on the markers of `given`: `(coefficients 3 × 3|given|,
    /// given's coordinates)`, or `None` when `given` is empty.
    pub fn regression(&self, p: usize, given: &[usize]) -> Option<(Vec<f64>, Vec<usize>)> {
        if given.is_empty() {
            return None;
        }
        let f = self.f;
        let cols: Vec<usize> = given.iter().flat_map(|&q| 3 * q..3 * q + 3).collect();
        let k = cols.len();
        let mut a = vec![0f64; k * k];
        for (r, &i) in cols.iter().enumerate() {
            for (c, &j) in cols.iter().enumerate() {
                a[r * k + c] = self.cov[i * f + j];
            }
        }
        let trace: f64 = (0..k).map(|i| a[i * k + i]).sum();
        let ridge = TAKE_RIDGE * trace / k as f64 + 1e-6;
        let lo = cholesky_ridged(&mut a, k, ridge)?;
        let mut coef = vec![0f64; 3 * k];
        for axis in 0..3 {
            let mut b: Vec<f64> = cols
                .iter()
                .map(|&j| self.cov[(3 * p + axis) * f + j])
                .collect();
            cholesky_solve(&lo, &mut b);
            coef[axis * k..(axis + 1) * k].copy_from_slice(&b);
        }
        Some((coef, cols))
    }

    /// Marker `p` in frame pose `x` (normalised) by a [`TakeStats::regression`].
    pub fn predict(&self, p: usize, reg: &(Vec<f64>, Vec<usize>), x: &[f32]) -> [f64; 3] {
        let (coef, cols) = reg;
        let k = cols.len();
        let centred: Vec<f64> = cols.iter().map(|&j| x[j] as f64 - self.mean[j]).collect();
        [0, 1, 2].map(|axis| {
            self.mean[3 * p + axis]
                + coef[axis * k..(axis + 1) * k]
                    .iter()
                    .zip(&centred)
                    .map(|(a, b)| a * b)
                    .sum::<f64>()
        })
    }
}

/// The lower Cholesky factor of `a + ridge·I` (`k × k`, row-major, overwritten), with the ridge
/// grown tenfold until it factors (a pairwise-complete covariance need not be positive
/// definite); `None` if it never does.
pub(crate) fn cholesky_ridged(a: &mut [f64], k: usize, ridge: f64) -> Option<Vec<f64>> {
    let mut r = ridge.max(1e-9);
    for _ in 0..8 {
        let mut lo = a.to_vec();
        for i in 0..k {
            lo[i * k + i] += r;
        }
        if factor_in_place(&mut lo, k) {
            return Some(lo);
        }
        r *= 10.0;
    }
    None
}

/// Cholesky in place (lower triangle, the upper zeroed); false if not positive definite.
fn factor_in_place(a: &mut [f64], k: usize) -> bool {
    for j in 0..k {
        let mut d = a[j * k + j];
        for t in 0..j {
            d -= a[j * k + t] * a[j * k + t];
        }
        if d <= 0.0 || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        a[j * k + j] = d;
        for i in j + 1..k {
            let mut s = a[i * k + j];
            for t in 0..j {
                s -= a[i * k + t] * a[j * k + t];
            }
            a[i * k + j] = s / d;
        }
        for t in j + 1..k {
            a[j * k + t] = 0.0;
        }
    }
    true
}

/// The leaf-subspace fit's ridge (the same as the per-frame gap filling's).
pub const SUBSPACE_RIDGE: Ridge = Ridge {
    relative: 1e-3,
    absolute: 1e-9,
};

/// Marker `p` of the normalised pose `x` from `leaf`'s subspace fitted to the markers of
/// `given` (`miss` is its complement, per marker), and the fit's squared residual over them.
pub fn subspace_fit(
    model: &Model,
    leaf: usize,
    x: &[f32],
    miss: &[bool],
    p: usize,
) -> ([f64; 3], f64) {
    let f = model.features();
    let d = model.tree.dim;
    let l = &model.tree.leaves[leaf];
    let r: Vec<f64> = x
        .iter()
        .zip(&l.mean)
        .map(|(&v, &m)| v as f64 - m as f64)
        .collect();
    let basis = Basis {
        rows: &l.basis[..d * f],
        f,
        orthonormal: true,
        chol: None,
        ridge: SUBSPACE_RIDGE,
    };
    let mut c = vec![0f64; d];
    masked_least_squares(&basis, &r, miss, &mut c);
    let at = |j: usize| -> f64 { (0..d).map(|k| l.basis[k * f + j] as f64 * c[k]).sum() };
    let resid: f64 = (0..f)
        .filter(|&j| !miss[j / 3])
        .map(|j| (at(j) - r[j]).powi(2))
        .sum();
    (
        [0, 1, 2].map(|k| l.mean[3 * p + k] as f64 + at(3 * p + k)),
        resid,
    )
}

/// The leaf whose subspace fits the markers of `miss`'s complement best, and its estimate of
/// `p` (every leaf tried).
pub fn best_subspace_fit(model: &Model, x: &[f32], miss: &[bool], p: usize) -> [f64; 3] {
    let mut best = (f64::INFINITY, [0.0; 3]);
    for leaf in 0..model.tree.leaves.len() {
        let (v, e) = subspace_fit(model, leaf, x, miss, p);
        if e < best.0 {
            best = (e, v);
        }
    }
    best.1
}

/// Per-marker "missing" flags for a source that may use only the markers of `given`.
pub fn mask_of(given: &MarkerSet, markers: usize) -> Vec<bool> {
    (0..markers).map(|q| !given.contains(q)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fill::gaps::GapKind;

    #[test]
    fn a_pattern_fill_carries_the_motion_a_marker_shares_with_its_donor() {
        // Marker 1 keeps a slowly turning offset to marker 0, which moves in a way no cubic
        // follows over a 12-frame gap; marker 2 is a donor that gives nothing in the gap.
        let donor = |fr: usize| {
            let t = fr as f64;
            [30.0 * (t * 0.4).sin() + t, 20.0 * (t * 0.7).cos(), 5.0 * t]
        };
        let offset = |fr: usize| {
            let a = fr as f64 * 0.01;
            [100.0 * a.cos(), 100.0 * a.sin(), 40.0]
        };
        let truth = |fr: usize| {
            let (d, o) = (donor(fr), offset(fr));
            [d[0] + o[0], d[1] + o[1], d[2] + o[2]]
        };
        let gap = Gap {
            marker: 1,
            start: 40,
            end: 52,
            kind: GapKind::Interior,
        };
        let sample = |fr: usize, q: usize| -> Option<[f64; 3]> {
            match q {
                0 => Some(donor(fr)),
                1 => (!(40..52).contains(&fr)).then(|| truth(fr)),
                _ => None,
            }
        };
        let err = |t: &Track| -> f64 {
            t.iter()
                .enumerate()
                .map(|(i, x)| {
                    let (x, y) = (x.expect("filled"), truth(40 + i));
                    (0..3).map(|k| (x[k] - y[k]).powi(2)).sum::<f64>()
                })
                .fold(0.0, f64::max)
                .sqrt()
        };
        let filled = pattern(&sample, 1, &[0, 2], &gap, 100);
        let own = spline(&|fr| sample(fr, 1), &gap, 100);
        assert!(err(&filled) < 0.05, "pattern {}", err(&filled));
        assert!(err(&own) > 5.0, "the marker's own spline {}", err(&own));
        // Without a donor measured in the gap, nothing.
        assert!(pattern(&sample, 1, &[2], &gap, 100)
            .iter()
            .all(Option::is_none));
    }
}
