//! A fill held to the distances the take keeps: a marker's distance to the markers on its own
//! segment (a skeleton's neighbouring joints exactly, a marker set's within the skin's motion).
//!
//! The principal function is [`hold`]. The mix of the sources says where the marker is, with
//! the error the simulations measured for it at that depth; the marker's donors
//! ([`super::rigid::donors`], the markers whose distance to it varies least over the take) say
//! how far from each of them it is, within the spread the take shows for that distance. Each
//! filled sample is moved to the position most probable under both (independent Gaussian
//! errors): the mix's error across the directions the distances fix is removed, the rest kept.
//! The distances are the ones at the gap's edges, interpolated across it: a marker set's
//! distances drift with the skin, and the edges are the nearest measurement of them.

use super::gaps::Gap;
use super::Ctx;
use nalgebra::{Matrix3, Vector3};

/// The least spread a distance is trusted to (mm): a skeleton's joints keep theirs exactly,
/// and a weight of 1/spread² needs a floor.
pub const MIN_SPREAD_MM: f64 = 0.1;

/// One partner of a gap's marker: its index, its distance to the marker at each edge of the gap
/// (the one edge's on both where only one side is measured) and the take's spread of it.
#[derive(Debug, Clone, Copy)]
pub struct Partner {
    q: usize,
    edges: [f64; 2],
    spread: f64,
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

/// The partners of `gap`'s marker among `donors` (present through the gap and its edges); none
/// for a gap without a measured side.
pub fn partners(ctx: &Ctx, gap: &Gap, donors: &[usize]) -> Vec<Partner> {
    let (p, m) = (gap.marker, ctx.norm.markers);
    let at = |fr: usize, q: usize| dist(ctx.local(fr, p), ctx.local(fr, q));
    let left = gap.kind.left() && gap.start > 0;
    let right = gap.kind.right() && gap.end < ctx.norm.frames();
    donors
        .iter()
        .filter_map(|&q| {
            let edges = match (left, right) {
                (true, true) => [at(gap.start - 1, q), at(gap.end, q)],
                (true, false) => [at(gap.start - 1, q); 2],
                (false, true) => [at(gap.end, q); 2],
                (false, false) => return None,
            };
            let spread = ctx.stats.distance_spread_mm[p * m + q];
            spread.is_finite().then_some(Partner {
                q,
                edges,
                spread: spread.max(MIN_SPREAD_MM),
            })
        })
        .collect()
}

/// Moves each of `values` (the gap's fill, normalised frame, one per gap frame) to the most
/// probable position given the fill (its 3-D mean squared error `mse(frame)`, mm²; a frame
/// without one is left alone) and the partners' distances.
pub fn hold(
    ctx: &Ctx,
    gap: &Gap,
    partners: &[Partner],
    values: &mut [Option<[f64; 3]>],
    mse: &dyn Fn(usize) -> Option<f64>,
) {
    if partners.is_empty() {
        return;
    }
    let span = (gap.len() + 1) as f64;
    // One buffer for every sample's terms (not an allocation per filled sample).
    let mut terms: Vec<(Vector3<f64>, f64, f64)> = Vec::with_capacity(partners.len());
    for (i, (v, fr)) in values.iter_mut().zip(gap.start..gap.end).enumerate() {
        let (Some(x0), Some(mse)) = (*v, mse(fr)) else {
            continue;
        };
        let u = (i + 1) as f64 / span;
        // Per coordinate, the mix's variance is a third of its 3-D mean squared error.
        let wm = 3.0 / mse.max(1e-6);
        terms.clear();
        terms.extend(partners.iter().map(|pt| {
            let q = ctx.local(fr, pt.q);
            let target = pt.edges[0] * (1.0 - u) + pt.edges[1] * u;
            (Vector3::new(q[0], q[1], q[2]), target, pt.spread.powi(-2))
        }));
        let m = Vector3::new(x0[0], x0[1], x0[2]);
        let x = posterior_mean(m, wm, &terms, most_probable(m, wm, &terms));
        if x.iter().all(|c| c.is_finite()) {
            *v = Some([x.x, x.y, x.z]);
        }
    }
}

/// Directions [`posterior_mean`] sums over where the posterior is broad (a Fibonacci sphere).
pub const MEAN_DIRECTIONS: usize = 512;

/// Below this concentration the posterior on a partner's sphere is summed over
/// [`MEAN_DIRECTIONS`] directions; above it, the von Mises-Fisher mean's closed form.
pub const MEAN_SUM_KAPPA: f64 = 20.0;

/// `A(κ) = coth κ − 1/κ`: the mean resultant length of a von Mises-Fisher distribution on the
/// sphere (how far inside the sphere, as a fraction of its radius, its mean lies).
fn mean_resultant(kappa: f64) -> f64 {
    if kappa < 1e-3 {
        kappa / 3.0
    } else if kappa > 30.0 {
        1.0 - 1.0 / kappa
    } else {
        1.0 / kappa.tanh() - 1.0 / kappa
    }
}

/// The mean of the posterior whose mode [`most_probable`] found at `mode`, where one partner
/// (the tightest of `terms`) fixes the distance far better than the mix `m` (weight `wm`,
/// per coordinate) fixes the position and no other partner does: the marker is then on that
/// partner's sphere, in a direction the mix says little about when the mix's error is near the
/// sphere's radius (a foot's joint filled across a fast turn), and the mode, on the sphere,
/// is up to a diameter from the truth where the mean, inside it, is at most a radius and on
/// average nearer (it is what minimises the expected squared error). Where the posterior is
/// concentrated (concentration `κ = wm · radius · |m − q|` above [`MEAN_SUM_KAPPA`]) the mean
/// is the von Mises-Fisher mean, `q + A(κ)(mode − q)`, a shift of `radius / κ` toward the
/// partner; below, the posterior summed over [`MEAN_DIRECTIONS`] directions on the sphere
/// (the other partners' terms included). With two or more tight partners (a knee between
/// its hip and ankle) the mode is kept: the posterior is on a circle, not a sphere.
fn posterior_mean(
    m: Vector3<f64>,
    wm: f64,
    terms: &[(Vector3<f64>, f64, f64)],
    mode: Vector3<f64>,
) -> Vector3<f64> {
    // The one tight partner, if exactly one (no allocation: this runs per filled sample).
    let mut tight = (0..terms.len()).filter(|&i| terms[i].2 > 4.0 * wm);
    let (Some(i), None) = (tight.next(), tight.next()) else {
        return mode;
    };
    let (q, r, _) = terms[i];
    let kappa = wm * r * (m - q).norm();
    if !(kappa.is_finite() && r > 0.0) {
        return mode;
    }
    if kappa >= MEAN_SUM_KAPPA {
        return q + (mode - q) * mean_resultant(kappa);
    }
    // Minus twice the log posterior on the sphere, up to a constant (the tight term is nil).
    let energy = |x: &Vector3<f64>| -> f64 {
        wm * (x - m).norm_squared()
            + terms
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(_, (q, t, w))| w * ((x - q).norm() - t).powi(2))
                .sum::<f64>()
    };
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let n = MEAN_DIRECTIONS as f64;
    let points: Vec<(Vector3<f64>, f64)> = (0..MEAN_DIRECTIONS)
        .map(|k| {
            let z = 1.0 - (2.0 * k as f64 + 1.0) / n;
            let rho = (1.0 - z * z).sqrt();
            let a = golden * k as f64;
            let x = q + Vector3::new(rho * a.cos(), rho * a.sin(), z) * r;
            let e = energy(&x);
            (x, e)
        })
        .collect();
    let e0 = points.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let (mut sum, mut total) = (Vector3::zeros(), 0.0);
    for (x, e) in &points {
        let w = (-(e - e0) / 2.0).exp();
        sum += x * w;
        total += w;
    }
    if total > 0.0 && sum.iter().all(|c| c.is_finite()) {
        sum / total
    } else {
        mode
    }
}

/// The minimum of `wm |x − m|² + Σ w (|x − q| − target)²` over `terms` `(q, target, w)` nearest
/// `m` downhill: Levenberg-Marquardt from `m`, a step taken only where it lowers the sum, so
/// the fill moves to the nearest position that keeps the distances, never across to another
/// (the mirror image of a joint through its neighbours keeps them too).
fn most_probable(m: Vector3<f64>, wm: f64, terms: &[(Vector3<f64>, f64, f64)]) -> Vector3<f64> {
    let energy = |x: &Vector3<f64>| -> f64 {
        wm * (x - m).norm_squared()
            + terms
                .iter()
                .map(|(q, t, w)| w * ((x - q).norm() - t).powi(2))
                .sum::<f64>()
    };
    let mut x = m;
    let mut e = energy(&x);
    let mut lambda = 1e-3;
    for _ in 0..30 {
        let mut h = Matrix3::identity() * wm;
        let mut g = (x - m) * wm;
        for (q, t, w) in terms {
            let d = x - q;
            let n = d.norm();
            if n < 1e-9 {
                continue;
            }
            let dir = d / n;
            h += dir * dir.transpose() * *w;
            g += dir * ((n - t) * w);
        }
        let scale = h.trace() / 3.0;
        let mut moved = false;
        for _ in 0..10 {
            let damped = h + Matrix3::identity() * (lambda * scale);
            let Some(step) = damped.try_inverse().map(|hi| hi * g) else {
                break;
            };
            let y = x - step;
            let ey = energy(&y);
            if ey < e {
                moved = step.norm() > 1e-6;
                x = y;
                e = ey;
                lambda = (lambda / 3.0).max(1e-9);
                break;
            }
            lambda *= 4.0;
        }
        if !moved {
            break;
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fill_is_held_to_its_partners_distances_on_the_near_side() {
        // A knee between a hip and an ankle 400 mm from it each: the true knee is in front
        // (y > 0). A fill 30 mm off, nearly certain distances, an uncertain fill: the result
        // keeps both distances, stays in front, and is nearer the truth than the fill.
        let hip = Vector3::new(0.0, 0.0, 800.0);
        let ankle = Vector3::new(0.0, 0.0, 100.0);
        let z: f64 = 450.0;
        let truth = Vector3::new(0.0, (400.0f64.powi(2) - (800.0 - z).powi(2)).sqrt(), z);
        let fill = truth + Vector3::new(10.0, 20.0, -20.0);
        let terms = [
            (hip, (truth - hip).norm(), 1.0 / 0.01),
            (ankle, (truth - ankle).norm(), 1.0 / 0.01),
        ];
        let x = most_probable(fill, 3.0 / 900.0, &terms);
        for (q, t, _) in &terms {
            assert!(((x - q).norm() - t).abs() < 0.5, "{x:?}");
        }
        assert!(x.y > 0.0);
        assert!((x - truth).norm() < (fill - truth).norm(), "{x:?}");
        // With no partner the fill is kept.
        assert_eq!(most_probable(fill, 1.0, &[]), fill);
    }

    /// A toe 124 mm from its ankle (the only tight partner), the mix 60 mm from the ankle and
    /// as uncertain as the bone is long: the truth is equally likely anywhere the mix allows
    /// on the sphere, and the posterior mean, inside it, is nearer the truth on average over
    /// those directions than the mode on the sphere (the mode was what `hold` gave before).
    /// A certain mix keeps the mode to within a millimetre; two tight partners keep it exactly.
    #[test]
    fn an_uncertain_fill_on_one_exact_distance_is_the_posterior_mean_not_the_mode() {
        let ankle = Vector3::new(0.0, 0.0, 0.0);
        let r = 124.0;
        let mix = Vector3::new(60.0, 0.0, 0.0);
        let terms = [(ankle, r, 1.0 / 0.01)];
        let wm = 3.0 / (100.0f64 * 100.0); // the mix's 3-D RMS error 100 mm
        let mode = most_probable(mix, wm, &terms);
        assert!(((mode - ankle).norm() - r).abs() < 0.5, "{mode:?}");
        let mean = posterior_mean(mix, wm, &terms, mode);
        assert!((mean - ankle).norm() < 0.9 * r, "{mean:?}");
        assert!(mean.x > 0.0, "toward the mix: {mean:?}");
        // Truths drawn from the posterior (the sphere, weighted by the mix): the mean's mean
        // squared error is below the mode's.
        let (mut e_mean, mut e_mode, mut total) = (0.0, 0.0, 0.0);
        for k in 0..4000 {
            let z = 1.0 - (2.0 * k as f64 + 1.0) / 4000.0;
            let a = std::f64::consts::PI * (3.0 - 5f64.sqrt()) * k as f64;
            let t = Vector3::new(
                (1.0 - z * z).sqrt() * a.cos(),
                (1.0 - z * z).sqrt() * a.sin(),
                z,
            ) * r;
            let w = (-wm * (t - mix).norm_squared() / 2.0).exp();
            e_mean += w * (mean - t).norm_squared();
            e_mode += w * (mode - t).norm_squared();
            total += w;
        }
        assert!(
            e_mean / total < 0.8 * e_mode / total,
            "{} {}",
            e_mean / total,
            e_mode / total
        );
        // A mix 2 mm off: the mode, within a millimetre.
        let sure = 3.0 / 4.0;
        let near = Vector3::new(r + 1.0, 1.0, 0.0);
        let mode = most_probable(near, sure, &terms);
        assert!((posterior_mean(near, sure, &terms, mode) - mode).norm() < 1.0);
        // Two tight partners (a circle): the mode.
        let two = [
            (ankle, r, 100.0),
            (Vector3::new(0.0, 0.0, 200.0), 150.0, 100.0),
        ];
        let mode = most_probable(mix, wm, &two);
        assert_eq!(posterior_mean(mix, wm, &two, mode), mode);
    }
}
