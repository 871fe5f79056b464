//! The rigid-segment source: a hidden marker carried by the markers that keep their distance to
//! it, as a technician's "rigid body fill" does.
//!
//! The principal function is [`carried`]. Its donors are the [`DONORS`] markers present through
//! the gap whose distance to the hidden one varies least over the take (markers on one segment
//! keep theirs within a few millimetres; a joint skeleton's neighbours exactly). In each frame
//! of the gap the rigid motion that takes the donors from a measured edge frame to this frame
//! (Kabsch: least-squares rotation) carries the marker from where it was in the edge frame;
//! from both edges, blended across the gap, so the estimate is exact at both edges.

use super::gaps::{Gap, MarkerSet};
use super::sources::{TakeStats, Track};
use nalgebra::{Matrix3, Vector3};

/// A rigid motion as Kabsch finds it: rotation, the source points' centroid, the target's.
type Motion = (Matrix3<f64>, Vector3<f64>, Vector3<f64>);

/// Donor markers a rigid fill uses: three define a rotation, a fourth steadies it.
pub const DONORS: usize = 4;

/// The donors of marker `p` among `given`: the [`DONORS`] whose distance to `p` varies least
/// (at least 3, or none).
pub fn donors(stats: &TakeStats, p: usize, given: &MarkerSet, markers: usize) -> Vec<usize> {
    let c: Vec<(f64, usize)> = given
        .members(markers)
        .into_iter()
        .filter(|&q| q != p)
        .map(|q| (stats.distance_spread_mm[p * markers + q], q))
        .filter(|(s, _)| s.is_finite())
        .collect();
    least_spread(c)
}

/// The [`DONORS`] candidates `(distance spread, marker)` that spread least (ties by marker), at
/// least 3 of them, or none.
pub fn least_spread(mut c: Vec<(f64, usize)>) -> Vec<usize> {
    c.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    c.truncate(DONORS);
    if c.len() < 3 {
        return Vec::new();
    }
    c.into_iter().map(|(_, q)| q).collect()
}

/// The rotation and translation taking `from` onto `to` (point lists of one length) in the
/// least-squares sense; `None` when the points are degenerate (collinear).
fn kabsch(
    from: &[Vector3<f64>],
    to: &[Vector3<f64>],
) -> Option<(Matrix3<f64>, Vector3<f64>, Vector3<f64>)> {
    let n = from.len() as f64;
    let cf = from.iter().sum::<Vector3<f64>>() / n;
    let ct = to.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (a, b) in from.iter().zip(to) {
        h += (a - cf) * (b - ct).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let s = svd.singular_values;
    if s[1] < 1e-6 * s[0].max(1e-12) {
        return None;
    }
    let mut d = Matrix3::identity();
    if (vt.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    Some((vt.transpose() * d * u.transpose(), cf, ct))
}

/// A marker's position in a frame, by `(frame, marker)`.
pub type Positions<'a> = dyn Fn(usize, usize) -> [f64; 3] + 'a;

/// A donor-driven estimate of a gap's marker over its window (`carried`, `followed`).
pub type Carry = fn(&Positions, &[usize], &Track, &std::ops::Range<usize>, &Gap) -> Track;

/// Marker `p` over `win` carried by `donors` (positions by `at(frame, marker)`), from the gap's
/// measured edge frames; `truth` gives `p` in the context frames. `None` where the donors are
/// degenerate.
pub fn carried(
    at: &Positions,
    donors: &[usize],
    truth: &Track,
    win: &std::ops::Range<usize>,
    gap: &Gap,
) -> Track {
    let v = |x: [f64; 3]| Vector3::new(x[0], x[1], x[2]);
    let pts = |fr: usize| -> Vec<Vector3<f64>> { donors.iter().map(|&q| v(at(fr, q))).collect() };
    let edge = |fr: usize| -> Option<(Vec<Vector3<f64>>, Vector3<f64>)> {
        Some((pts(fr), v(truth[fr - win.start]?)))
    };
    let left = (gap.kind.left() && gap.start > win.start)
        .then(|| edge(gap.start - 1))
        .flatten();
    let right = (gap.kind.right() && gap.end < win.end)
        .then(|| edge(gap.end))
        .flatten();
    let mut out = truth.clone();
    let span = (gap.end - gap.start + 1) as f64;
    for fr in gap.start..gap.end {
        let now = pts(fr);
        let carry = |e: &Option<(Vec<Vector3<f64>>, Vector3<f64>)>| -> Option<Vector3<f64>> {
            let (d, x) = e.as_ref()?;
            let (r, cf, ct) = kabsch(d, &now)?;
            Some(r * (x - cf) + ct)
        };
        let u = (fr + 1 - gap.start) as f64 / span;
        let est = match (carry(&left), carry(&right)) {
            (Some(l), Some(r)) => Some(l * (1.0 - u) + r * u),
            (Some(l), None) => Some(l),
            (None, Some(r)) => Some(r),
            (None, None) => None,
        };
        out[fr - win.start] = est.map(|e| [e.x, e.y, e.z]);
    }
    out
}

/// Marker `p` over `win` followed through time in its donors' frame: its position relative to
/// the donors (the rigid motion of the donors from the gap's first edge frame to each frame
/// taken out) is interpolated across the gap like a trajectory ([`super::sources::hermite`]),
/// then carried back by the donors' motion in each gap frame. On a rigid segment the relative
/// position is constant and this is [`carried`]; elsewhere the relative motion is slower and
/// smoother than the world's.
pub fn followed(
    at: &Positions,
    donors: &[usize],
    truth: &Track,
    win: &std::ops::Range<usize>,
    gap: &Gap,
) -> Track {
    let v = |x: [f64; 3]| Vector3::new(x[0], x[1], x[2]);
    let pts = |fr: usize| -> Vec<Vector3<f64>> { donors.iter().map(|&q| v(at(fr, q))).collect() };
    let reference = pts(if gap.kind.left() {
        gap.start - 1
    } else {
        gap.end.min(win.end - 1)
    });
    let motion: Vec<Option<Motion>> = win.clone().map(|fr| kabsch(&reference, &pts(fr))).collect();
    let relative: Track = win
        .clone()
        .map(|fr| {
            let (r, cf, ct) = motion[fr - win.start]?;
            let x = v(truth[fr - win.start]?);
            let y = r.transpose() * (x - ct) + cf;
            Some([y.x, y.y, y.z])
        })
        .collect();
    let mut inside = super::sources::hermite(&relative, win, gap);
    for fr in gap.start..gap.end {
        let i = fr - win.start;
        inside[i] = match (inside[i], motion[i]) {
            (Some(y), Some((r, cf, ct))) => {
                let x = r * (v(y) - cf) + ct;
                Some([x.x, x.y, x.z])
            }
            _ => None,
        };
    }
    for fr in win.clone().filter(|fr| !(gap.start..gap.end).contains(fr)) {
        inside[fr - win.start] = truth[fr - win.start];
    }
    inside
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fill::gaps::GapKind;

    #[test]
    fn a_marker_on_a_rigid_body_is_carried_exactly() {
        // Four donors and the hidden marker on one body that turns and moves.
        let body = [
            [0.0, 0.0, 0.0],
            [100.0, 0.0, 0.0],
            [0.0, 80.0, 0.0],
            [0.0, 0.0, 60.0],
            [40.0, 30.0, 20.0],
        ];
        let pose = |fr: usize, q: usize| -> [f64; 3] {
            let a = fr as f64 * 0.05;
            let (s, c) = a.sin_cos();
            let b = body[q];
            [
                c * b[0] - s * b[1] + fr as f64 * 3.0,
                s * b[0] + c * b[1],
                b[2] + 10.0,
            ]
        };
        let gap = Gap {
            marker: 4,
            start: 5,
            end: 15,
            kind: GapKind::Interior,
        };
        let win = 2..18;
        let truth: Track = win
            .clone()
            .map(|fr| (!(5..15).contains(&fr)).then(|| pose(fr, 4)))
            .collect();
        for out in [
            carried(&pose, &[0, 1, 2, 3], &truth, &win, &gap),
            followed(&pose, &[0, 1, 2, 3], &truth, &win, &gap),
        ] {
            for fr in 5..15 {
                let (e, t) = (out[fr - 2].unwrap(), pose(fr, 4));
                let err: f64 = (0..3).map(|k| (e[k] - t[k]).powi(2)).sum::<f64>().sqrt();
                assert!(err < 1e-6, "frame {fr}: {err}");
            }
        }
    }

    #[test]
    fn collinear_donors_give_nothing() {
        let pose = |_: usize, q: usize| -> [f64; 3] { [q as f64 * 10.0, 0.0, 0.0] };
        let gap = Gap {
            marker: 3,
            start: 1,
            end: 2,
            kind: GapKind::Interior,
        };
        let truth: Track = vec![Some([0.0; 3]), None, Some([0.0; 3])];
        let out = carried(&pose, &[0, 1, 2], &truth, &(0..3), &gap);
        assert_eq!(out[1], None);
    }
}
