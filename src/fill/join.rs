//! The joins of a gap's fill to the measured samples on either side.
//!
//! The principal function is [`join`]. The mixed fill of a gap meets the measured samples only
//! as well as its sources do at their first frame: a source carried by the root's or the
//! donors' motion moves with their jitter, a model's fit jitters frame to frame, so the first
//! filled sample can sit millimetres off a still marker's last measured one (a pop). After the
//! mix, each side the gap has measured frames on adds a correction that is zero deeper than
//! [`JOIN_S`] into the gap: a cubic Hermite blend of the mix's residual at the edge frame, in
//! position (the measured sample minus the mix's continuation to it) and in velocity (the
//! marker's velocity there minus the mix's), so the fill, continued to the edge frame, leaves the
//! measured sample with the marker's own velocity. Over a reach this short (3.6 frames at
//! 120 Hz) the first filled sample still keeps about a fifth of the position residual and half
//! of the velocity one: the rest is left to the mix, which is the better estimate of it on
//! average (BENCHMARKS.md, "Joins without pops").
//!
//! The marker's velocity at an edge has two estimates ([`Velocity`]): the slope of the measured
//! samples alone, which lags where the marker accelerates, and the slope across the edge through
//! the measured samples and the mix's first ones, which is as good as the mix there. Each side's
//! velocity is their mix, weighted like the sources by the error each makes on the take: on
//! the stretches [`super::weigh::plan`] hides, how far each puts the first filled sample from
//! the truth. The join is made in the world: that is where a pop is seen, and the root's
//! normalisation would add its own jitter. Where the Hermite leaves the first filled sample
//! further from the edge than the marker's measured speed allows (at 30 fps its reach is two
//! frames and it keeps half the residual), [`bound`] pulls it in, tapering the pull into the
//! gap.

use super::gaps::Gap;
use super::sources::edge_velocity;
use super::Ctx;

/// How far a side's correction reaches into the gap, seconds (at least 2 frames, and never past
/// the gap's middle, so the two sides' joins do not overlap): long enough to keep the join
/// smooth, short enough to leave the mix alone where its sources are better than an
/// extrapolation from the edge (a longer reach carries the edge velocity's error deeper:
/// BENCHMARKS.md, "Gaps filled from the whole take"). A gap of one frame is not joined: its
/// sample would be the mean of the two sides' extrapolations, worse than the mix's
/// interpolation between them.
pub const JOIN_S: f64 = 0.03;

/// Measured samples the measured slope is fitted to: the edge's and the ones beyond it.
pub const MEASURED_FRAMES: usize = 3;

/// Samples on each side of the edge the slope across it is fitted to (measured beyond the edge,
/// filled inside the gap), besides the edge's own.
pub const THROUGH_FRAMES: usize = 2;

/// The estimates of a marker's velocity at a gap's edge, in the order of [`Join::weights`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Velocity {
    /// The least-squares slope of the measured samples from the edge away from the gap.
    Measured,
    /// The least-squares slope across the edge: the measured samples beyond it, its own and
    /// the mix's first filled samples.
    Through,
}

/// Every velocity estimate, in the order their weights are kept.
pub const VELOCITIES: [Velocity; 2] = [Velocity::Measured, Velocity::Through];

/// How a gap's fill is joined: the weight of each [`VELOCITIES`] estimate (summing to 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Join {
    /// Per estimate, its share of the edge velocity.
    pub weights: [f64; VELOCITIES.len()],
}

impl Join {
    /// The measured samples' slope alone: for a gap nothing could be simulated for (it does
    /// not depend on the mix, which then has not been checked either).
    pub const MEASURED: Join = Join {
        weights: [1.0, 0.0],
    };

    /// Shares from each estimate's squared first-step error sums `(sum, count)` on simulated
    /// stretches, as the sources' ([`super::weigh::WEIGHT_POWER`]); [`Join::MEASURED`] without
    /// any.
    pub fn from_errors(sums: &[(f64, f64); VELOCITIES.len()]) -> Join {
        if sums.iter().any(|s| s.1 == 0.0) {
            return Join::MEASURED;
        }
        let w = sums.map(|(s, c)| (s / c + 1e-6).powf(-super::weigh::WEIGHT_POWER));
        let total: f64 = w.iter().sum();
        Join {
            weights: w.map(|v| v / total),
        }
    }
}

/// One measured side of a gap, in the world: the edge sample, the velocity estimates there
/// (mm per frame, pointing away from the gap: back in time on the left side), and the frame of
/// the first filled sample next to it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Side {
    /// The measured sample next to the gap.
    pub at: [f64; 3],
    /// Per [`VELOCITIES`] estimate, the velocity away from the gap, mm per frame.
    pub outward: [[f64; 3]; VELOCITIES.len()],
    /// The gap frame next to the edge.
    pub first: usize,
    /// The marker's last measured step, away from the gap (the sample beyond the edge minus
    /// the edge's), mm per frame: what [`bound`] holds the first filled sample's step to;
    /// `None` where only the edge is measured (a marker seen in one frame between two gaps:
    /// its speed is unknown, not nought, so that side is not bounded).
    pub last_step: Option<[f64; 3]>,
}

impl Side {
    /// The velocity away from the gap under `join`'s weights.
    fn velocity(&self, join: &Join) -> [f64; 3] {
        let mut v = [0.0; 3];
        for (o, w) in self.outward.iter().zip(join.weights) {
            for k in 0..3 {
                v[k] += w * o[k];
            }
        }
        v
    }
}

/// One side of a gap: `sample(frame)` reads the marker's measured samples (`None` where not
/// measured), `edge` is the measured frame next to the gap, `step` −1 on the left (away from the
/// gap is back in time) and +1 on the right, and `fill` the gap's fill from the edge inward.
/// `None` where the edge is not measured.
pub fn side(
    sample: &dyn Fn(usize) -> Option<[f64; 3]>,
    edge: usize,
    step: isize,
    frames: usize,
    fill: &[Option<[f64; 3]>],
) -> Option<Side> {
    let at = sample(edge)?;
    // Measured samples from the edge outward, `i` frames from it, while measured.
    let reach = MEASURED_FRAMES.max(THROUGH_FRAMES + 1);
    let mut out: Vec<(f64, [f64; 3])> = Vec::with_capacity(reach);
    for i in 0..reach {
        let fr = edge as isize + step * i as isize;
        if fr < 0 || fr as usize >= frames {
            break;
        }
        match sample(fr as usize) {
            Some(x) => out.push((i as f64, x)),
            None => break,
        }
    }
    let measured = edge_velocity(&out[..out.len().min(MEASURED_FRAMES)]);
    // Across the edge: the same abscissa, the fill at −1, −2, ... (into the gap).
    let mut through: Vec<(f64, [f64; 3])> = out[..out.len().min(THROUGH_FRAMES + 1)].to_vec();
    through.extend(
        fill.iter()
            .take(THROUGH_FRAMES)
            .map_while(|x| *x)
            .enumerate()
            .map(|(i, x)| (-(i as f64) - 1.0, x)),
    );
    let through = edge_velocity(&through);
    let first = (edge as isize - step) as usize;
    let last_step = (out.len() >= 2).then(|| edge_velocity(&out[..2]));
    Some(Side {
        at,
        outward: [measured, through],
        first,
        last_step,
    })
}

/// The sides of `gap` (those its kind has, where measured), given its fill in the world.
/// `sample` must not read inside the gap, so a simulated gap is joined as a real one is.
pub fn sides(
    sample: &dyn Fn(usize) -> Option<[f64; 3]>,
    gap: &Gap,
    frames: usize,
    world: &[Option<[f64; 3]>],
) -> [Option<Side>; 2] {
    let reversed: Vec<Option<[f64; 3]>> = world.iter().rev().copied().collect();
    [
        (gap.kind.left() && gap.start > 0)
            .then(|| side(sample, gap.start - 1, -1, frames, world))
            .flatten(),
        (gap.kind.right() && gap.end < frames)
            .then(|| side(sample, gap.end, 1, frames, &reversed))
            .flatten(),
    ]
}

/// Corrects `values` (a gap's fill in the world, one per gap frame) so that it meets the sides
/// (`[left, right]`) in position and velocity (`join`'s mix of the estimates): see the module's
/// documentation. `span` is [`JOIN_S`] in frames; frames without a value are left alone, and a
/// side the fill has no value next to is not joined.
pub fn join_world(
    values: &mut [Option<[f64; 3]>],
    sides: &[Option<Side>; 2],
    join: &Join,
    span: f64,
) {
    hermite_join(values, sides, join, span);
    bound(values, sides, span);
}

/// [`join_world`]'s first part: the Hermite blends of the residuals at the edges.
fn hermite_join(
    values: &mut [Option<[f64; 3]>],
    sides: &[Option<Side>; 2],
    join: &Join,
    span: f64,
) {
    let n = values.len();
    if n == 0 {
        return;
    }
    // One side's residuals at its edge frame: the edge's sample minus the fill's continuation
    // to it (its first sample plus its velocity there), and the edge's velocity minus the
    // fill's (both pointing away from the gap). `fill`: the fill from the edge inward.
    let residual = |s: &Side, fill: &mut dyn Iterator<Item = Option<[f64; 3]>>| {
        let first = fill.next().flatten()?;
        let v = s.velocity(join);
        // The fill's velocity away from the gap; a one-frame fill has none and takes the edge's.
        let fv = match fill.next().flatten() {
            Some(second) => [0, 1, 2].map(|k| first[k] - second[k]),
            None => v,
        };
        let r = [0, 1, 2].map(|k| s.at[k] - (first[k] + fv[k]));
        let dr = [0, 1, 2].map(|k| v[k] - fv[k]);
        Some((r, dr))
    };
    let res = [
        sides[0]
            .as_ref()
            .and_then(|s| residual(s, &mut values.iter().copied())),
        sides[1]
            .as_ref()
            .and_then(|s| residual(s, &mut values.iter().rev().copied())),
    ];
    // A side's correction `tau` frames into the gap from its edge frame: the cubic Hermite from
    // the residuals there to zero, with zero slope, `reach` frames in.
    let reach = span.max(2.0).min((n + 1) as f64 / 2.0);
    let hermite = |tau: f64, (r, dr): ([f64; 3], [f64; 3])| -> [f64; 3] {
        let u = tau / reach;
        if u >= 1.0 {
            return [0.0; 3];
        }
        let h00 = 2.0 * u.powi(3) - 3.0 * u * u + 1.0;
        let h10 = u.powi(3) - 2.0 * u * u + u;
        // Into the gap, a velocity away from it changes sign.
        [0, 1, 2].map(|k| h00 * r[k] - h10 * reach * dr[k])
    };
    for (i, v) in values.iter_mut().enumerate() {
        let Some(v) = v else { continue };
        for (r, tau) in [(res[0], i + 1), (res[1], n - i)] {
            if let Some(r) = r {
                let c = hermite(tau as f64, r);
                for k in 0..3 {
                    v[k] += c[k];
                }
            }
        }
    }
}

/// The first filled step next to a measured side is at most this many times the marker's last
/// measured step there (plus [`BOUND_FLOOR_MM`]): a marker's speed seldom triples from one
/// frame to the next, and a fill that steps further is a pop (BENCHMARKS.md, "Joins and
/// expected errors, eighth pass").
pub const BOUND_STEPS: f64 = 3.0;

/// What [`bound`] allows a still marker's first filled step, mm: about a measured sample's
/// noise.
pub const BOUND_FLOOR_MM: f64 = 0.5;

fn norm3(v: &[f64; 3]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// How far from its edge sample a side lets the first filled sample next to it be, mm; `None`
/// where the marker's last step is not known.
fn allowed(s: &Side) -> Option<f64> {
    s.last_step
        .map(|step| BOUND_STEPS * norm3(&step) + BOUND_FLOOR_MM)
}

/// `x` moved onto the ball of `radius` about `center` where it lies outside it; the move.
fn onto_ball(x: &[f64; 3], center: &[f64; 3], radius: f64) -> Option<[f64; 3]> {
    let dev = [0, 1, 2].map(|k| x[k] - center[k]);
    let d = norm3(&dev);
    (d > radius).then(|| dev.map(|v| -v * (1.0 - radius / d)))
}

/// How many frames [`bound`]'s move tapers over, at least: the move over the marker's last
/// step (or 1 mm), times this, so the taper adds at most about ¾ of that step to the fill's
/// steps.
pub const BOUND_TAPER_STEPS: f64 = 2.0;

/// Holds the first filled sample next to each measured side within [`allowed`] of the edge
/// sample ([`BOUND_STEPS`] times the marker's last measured step there, plus
/// [`BOUND_FLOOR_MM`]), so the fill's first step is consistent with the marker's measured
/// velocity; the move tapers into the gap (a cubic from 1 to 0 with zero slopes) over `span`
/// frames, or longer where the move is many of the marker's steps long
/// ([`BOUND_TAPER_STEPS`]), never past the gap's middle when both sides are measured. A gap
/// of one frame has its sample held to both sides at once (about the middle of the two edge
/// samples, within the nearer side's allowance less half their distance).
pub fn bound(values: &mut [Option<[f64; 3]>], sides: &[Option<Side>; 2], span: f64) {
    let n = values.len();
    if n == 0 {
        return;
    }
    if n == 1 {
        let Some(v) = values[0].as_mut() else { return };
        // Only the sides whose last step is known bound the sample.
        let known = |s: &Option<Side>| s.filter(|s| s.last_step.is_some());
        let (c, r) = match [known(&sides[0]), known(&sides[1])] {
            [Some(l), Some(r)] => {
                let half = norm3(&[0, 1, 2].map(|k| r.at[k] - l.at[k])) / 2.0;
                let c = [0, 1, 2].map(|k| (l.at[k] + r.at[k]) / 2.0);
                let a = allowed(&l).unwrap_or(0.0).min(allowed(&r).unwrap_or(0.0));
                (c, (a - half).max(BOUND_FLOOR_MM))
            }
            [Some(s), None] | [None, Some(s)] => (s.at, allowed(&s).unwrap_or(0.0)),
            [None, None] => return,
        };
        if let Some(m) = onto_ball(v, &c, r) {
            for k in 0..3 {
                v[k] += m[k];
            }
        }
        return;
    }
    let cap = if sides.iter().all(|s| s.is_some()) {
        n as f64 / 2.0
    } else {
        n as f64
    };
    for (i, s) in sides.iter().enumerate() {
        let Some(s) = s else { continue };
        let (Some(step), Some(radius)) = (s.last_step, allowed(s)) else {
            continue;
        };
        let at = |k: usize| if i == 0 { k } else { n - 1 - k };
        let Some(first) = values[at(0)] else { continue };
        let Some(m) = onto_ball(&first, &s.at, radius) else {
            continue;
        };
        let reach = (BOUND_TAPER_STEPS * norm3(&m) / norm3(&step).max(1.0))
            .max(span)
            .min(cap)
            .max(1.0);
        for k in 0..n {
            let u = k as f64 / reach;
            if u >= 1.0 {
                break;
            }
            let w = 2.0 * u.powi(3) - 3.0 * u * u + 1.0;
            if let Some(v) = values[at(k)].as_mut() {
                for c in 0..3 {
                    v[c] += w * m[c];
                }
            }
        }
    }
}

/// `gap`'s fill (normalised frame, one per gap frame) in the world.
pub fn to_world(ctx: &Ctx, gap: &Gap, values: &[Option<[f64; 3]>]) -> Vec<Option<[f64; 3]>> {
    values
        .iter()
        .zip(gap.start..gap.end)
        .map(|(v, fr)| v.map(|v| ctx.to_world(fr, v)))
        .collect()
}

/// The marker's measured samples in the world outside `gap` (what a join may read).
fn sample_outside<'a>(ctx: &'a Ctx, gap: &'a Gap) -> impl Fn(usize) -> Option<[f64; 3]> + 'a {
    move |fr: usize| {
        (!(gap.start..gap.end).contains(&fr) && ctx.presence.has(fr, gap.marker))
            .then(|| ctx.world(fr, gap.marker))
    }
}

/// The sides of `gap` as [`sides`] reads them from the take, given its fill (normalised).
pub fn sides_of(ctx: &Ctx, gap: &Gap, values: &[Option<[f64; 3]>]) -> [Option<Side>; 2] {
    sides(
        &sample_outside(ctx, gap),
        gap,
        ctx.norm.frames(),
        &to_world(ctx, gap, values),
    )
}

/// Per velocity estimate, the squared distance from where it puts the first filled sample of
/// each side (the edge's sample plus one frame of its velocity) to `truth(frame)`, and a count:
/// how well each estimate extrapolates the marker into a gap simulated where it was measured.
pub fn step_errors(
    sides: &[Option<Side>; 2],
    truth: &dyn Fn(usize) -> [f64; 3],
) -> [(f64, f64); VELOCITIES.len()] {
    let mut out = [(0.0, 0.0); VELOCITIES.len()];
    for s in sides.iter().flatten() {
        let t = truth(s.first);
        for (o, v) in out.iter_mut().zip(&s.outward) {
            o.0 += (0..3).map(|k| (s.at[k] - v[k] - t[k]).powi(2)).sum::<f64>();
            o.1 += 1.0;
        }
    }
    out
}

/// Joins `values` (the fill of `gap`'s marker in the normalised frame, one per gap frame) to
/// the marker's measured samples on the sides the gap has, in the world ([`join_world`], the
/// edge velocities mixed by `join`), and gives it back in the normalised frame.
pub fn join(ctx: &Ctx, gap: &Gap, values: &mut [Option<[f64; 3]>], join: &Join) {
    let mut world = to_world(ctx, gap, values);
    let sides = sides(&sample_outside(ctx, gap), gap, ctx.norm.frames(), &world);
    if sides.iter().all(|s| s.is_none()) {
        return;
    }
    join_world(&mut world, &sides, join, JOIN_S * ctx.norm.fps);
    for ((v, w), fr) in values.iter_mut().zip(world).zip(gap.start..gap.end) {
        *v = w.map(|w| ctx.to_local(fr, w));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fill::gaps::GapKind;

    /// A marker swinging on an arc while drifting: smooth, its steps 2-9 mm per frame.
    fn swing(fr: usize) -> [f64; 3] {
        let t = fr as f64 / 120.0;
        [
            300.0 * (2.0 * t).sin() + 200.0 * t,
            150.0 * (3.0 * t).cos(),
            900.0 + 40.0 * (5.0 * t).sin(),
        ]
    }

    fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
        (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
    }

    /// The gap 40..52 of `swing`, filled by `fill(frame)`, joined with `join`.
    fn joined(fill: impl Fn(usize) -> [f64; 3], join: &Join) -> (Gap, Vec<Option<[f64; 3]>>) {
        let gap = Gap {
            marker: 0,
            start: 40,
            end: 52,
            kind: GapKind::Interior,
        };
        let sample = |fr: usize| (!(40..52).contains(&fr)).then(|| swing(fr));
        let mut values: Vec<Option<[f64; 3]>> = (40..52).map(|fr| Some(fill(fr))).collect();
        let sides = sides(&sample, &gap, 100, &values);
        assert!(sides.iter().all(|s| s.is_some()));
        join_world(&mut values, &sides, join, JOIN_S * 120.0);
        (gap, values)
    }

    /// The first filled samples next to each edge and the truth's own steps there.
    fn edge_steps(gap: &Gap, v: &[Option<[f64; 3]>]) -> Vec<(f64, f64, f64)> {
        let at = |fr: usize| v[fr - gap.start].unwrap();
        [(gap.start - 1, gap.start), (gap.end, gap.end - 1)]
            .into_iter()
            .map(|(out, inside)| {
                let own = dist(&swing(out), &swing(inside));
                let step = dist(&swing(out), &at(inside));
                (step, own, dist(&at(inside), &swing(inside)))
            })
            .collect()
    }

    #[test]
    fn a_fill_off_in_position_and_velocity_meets_the_edges() {
        // A fill 5 mm off at the edges and drifting 0.5 mm per frame further off into the gap:
        // what a source shifted by its error at the edges does when its velocity there is not
        // the marker's.
        let off = |fr: usize| -> [f64; 3] {
            let t = swing(fr);
            let d = (fr as f64 - 39.0).min(52.0 - fr as f64);
            [t[0] + 4.0 + 0.5 * d, t[1] - 3.0, t[2] + 0.2 * d]
        };
        let raw: Vec<Option<[f64; 3]>> = (40..52).map(|fr| Some(off(fr))).collect();
        for join in [Join::MEASURED, Join::from_errors(&[(4.0, 1.0), (1.0, 1.0)])] {
            let (gap, v) = joined(off, &join);
            let at = |fr: usize| v[fr - gap.start].unwrap();
            // Before the join the first filled samples were 5.6 mm off; after it, the edge
            // steps are within 1.5 times the marker's own, the first samples under half as far
            // off, and no step of the fill near the edges (where the join bends it back to
            // the mix) is more than 1.5 times the marker's own either.
            for ((step, own, err), (_, _, before)) in
                edge_steps(&gap, &v).into_iter().zip(edge_steps(&gap, &raw))
            {
                assert!(step <= 1.5 * own, "{join:?}: step {step:.2} own {own:.2}");
                assert!(
                    before > 5.0 && err < before / 2.0,
                    "{join:?}: {before:.2} -> {err:.2}"
                );
            }
            for fr in (gap.start..gap.start + 5).chain(gap.end - 5..gap.end - 1) {
                let (step, own) = (dist(&at(fr), &at(fr + 1)), dist(&swing(fr), &swing(fr + 1)));
                assert!(
                    step <= 1.5 * own,
                    "{join:?} {fr}: step {step:.2} own {own:.2}"
                );
            }
            // Deeper than the join's reach, the fill is the mix's.
            for fr in gap.start + 5..gap.end - 5 {
                assert_eq!(at(fr), off(fr), "frame {fr}");
            }
        }
    }

    #[test]
    fn a_jittery_fill_does_not_pop_at_the_edges() {
        // A fill 5 mm off with a 1.5 mm jitter frame to frame (a source carried by jittery
        // donors): the steps at the edges come within twice the marker's own.
        let off = |fr: usize| -> [f64; 3] {
            let t = swing(fr);
            let j = if fr.is_multiple_of(2) { 1.5 } else { -1.5 };
            [t[0] + 5.0 + j, t[1] - 3.0, t[2] + j]
        };
        let (gap, v) = joined(off, &Join::MEASURED);
        for (step, own, err) in edge_steps(&gap, &v) {
            assert!(step <= 2.0 * own, "step {step:.2} own {own:.2}");
            assert!(err < 2.0, "first sample {err:.2} mm off");
        }
    }

    #[test]
    fn an_exact_fill_is_left_as_it_is() {
        let (gap, v) = joined(swing, &Join::from_errors(&[(1.0, 1.0), (1.0, 1.0)]));
        for fr in gap.start..gap.end {
            let e = dist(&v[fr - gap.start].unwrap(), &swing(fr));
            assert!(e < 0.3, "frame {fr}: moved {e:.3} mm");
        }
    }

    #[test]
    fn velocity_estimates_at_an_edge() {
        // A marker moving 3 mm per frame along x: both estimates give it, pointing away from
        // the gap (back in time on the left side).
        let line = |fr: usize| [3.0 * fr as f64, 0.0, 0.0];
        let sample = |fr: usize| (!(10..20).contains(&fr)).then(|| line(fr));
        let fill: Vec<Option<[f64; 3]>> = (10..20).map(|fr| Some(line(fr))).collect();
        let gap = Gap {
            marker: 0,
            start: 10,
            end: 20,
            kind: GapKind::Interior,
        };
        let [l, r] = sides(&sample, &gap, 40, &fill);
        let (l, r) = (l.unwrap(), r.unwrap());
        assert_eq!((l.first, r.first, l.at, r.at), (10, 19, line(9), line(20)));
        for k in 0..VELOCITIES.len() {
            assert!((l.outward[k][0] + 3.0).abs() < 1e-9, "{:?}", l.outward);
            assert!((r.outward[k][0] - 3.0).abs() < 1e-9, "{:?}", r.outward);
        }
        // A side not measured, or a trailing gap's missing right side, is none.
        let trailing = Gap {
            kind: GapKind::Trailing,
            ..gap.clone()
        };
        let [l, r] = sides(&sample, &trailing, 40, &fill);
        assert!(l.is_some() && r.is_none());
        let nothing = |_: usize| None;
        assert!(sides(&nothing, &gap, 40, &fill).iter().all(|s| s.is_none()));
        // The first-step errors: exact on the line.
        let e = step_errors(&[Some(l.unwrap()), None], &line);
        assert!(e.iter().all(|&(s, c)| s < 1e-12 && c == 1.0), "{e:?}");
    }

    #[test]
    fn short_gaps_are_joined_no_further_than_their_middle() {
        // One frame: the Hermite leaves it to the mix, and [`bound`] holds it to both sides'
        // extrapolations. Two frames: each side's correction reaches 1.5 frames, so its first
        // sample only moves part of the way (the other side's sample not at all).
        let sample = |fr: usize| (!(10..12).contains(&fr)).then(|| swing(fr));
        for (end, moved) in [(11, true), (12, true)] {
            let gap = Gap {
                marker: 0,
                start: 10,
                end,
                kind: GapKind::Interior,
            };
            let raw: Vec<Option<[f64; 3]>> = (10..end)
                .map(|fr| Some(swing(fr).map(|x| x + 10.0)))
                .collect();
            let mut v = raw.clone();
            let sides = sides(&sample, &gap, 40, &v);
            join_world(&mut v, &sides, &Join::MEASURED, JOIN_S * 120.0);
            assert_eq!(v != raw, moved, "{v:?}");
            for ((a, b), fr) in v.iter().zip(&raw).zip(10..end) {
                let (e, e0) = (dist(&a.unwrap(), &swing(fr)), dist(&b.unwrap(), &swing(fr)));
                assert!(e <= e0 + 1e-9, "frame {fr}: {e:.2} from {e0:.2}");
            }
        }
    }

    /// `values` joined to the measured samples of `truth` around the gap `start..end`.
    fn joined_to(
        truth: &dyn Fn(usize) -> [f64; 3],
        start: usize,
        end: usize,
        fill: &dyn Fn(usize) -> [f64; 3],
    ) -> Vec<Option<[f64; 3]>> {
        let gap = Gap {
            marker: 0,
            start,
            end,
            kind: GapKind::Interior,
        };
        let sample = |fr: usize| (!(start..end).contains(&fr)).then(|| truth(fr));
        let mut v: Vec<Option<[f64; 3]>> = (start..end).map(|fr| Some(fill(fr))).collect();
        let sides = sides(&sample, &gap, 100, &v);
        join_world(&mut v, &sides, &Join::MEASURED, JOIN_S * 30.0);
        v
    }

    #[test]
    fn a_first_sample_far_off_is_pulled_to_a_step_the_edge_velocity_allows() {
        // At 30 fps (the join's reach is 2 frames, so it keeps half the residual at the first
        // sample), a fill 60 mm off the swinging marker everywhere: the first filled step on
        // each side is held within BOUND_STEPS of the marker's last measured step (plus the
        // floor), and the pull tapers into the gap, to nothing by its middle.
        let off = |fr: usize| swing(fr).map(|x| x + 60.0 / 3f64.sqrt());
        let v = joined_to(&swing, 40, 52, &off);
        let at = |fr: usize| v[fr - 40].unwrap();
        for (edge, beyond, first) in [(39, 38, 40), (52, 53, 51)] {
            let last = dist(&swing(edge), &swing(beyond));
            let step = dist(&swing(edge), &at(first));
            assert!(
                step <= BOUND_STEPS * last + BOUND_FLOOR_MM + 1e-9,
                "edge {edge}: step {step:.2}, last measured step {last:.2}"
            );
            assert!(dist(&at(first), &swing(first)) < 30.0);
        }
        // Without the pull the first sample kept several millimetres of the offset more.
        let sample = |fr: usize| (!(40..52).contains(&fr)).then(|| swing(fr));
        let gap = Gap {
            marker: 0,
            start: 40,
            end: 52,
            kind: GapKind::Interior,
        };
        let mut unbound: Vec<Option<[f64; 3]>> = (40..52).map(|fr| Some(off(fr))).collect();
        let sides = sides(&sample, &gap, 100, &unbound);
        hermite_join(&mut unbound, &sides, &Join::MEASURED, JOIN_S * 30.0);
        assert!(dist(&unbound[0].unwrap(), &swing(40)) > dist(&at(40), &swing(40)) + 3.0);
        let moved: Vec<f64> = (0..12)
            .map(|i| dist(&v[i].unwrap(), &unbound[i].unwrap()))
            .collect();
        for i in 0..5 {
            assert!(moved[i + 1] <= moved[i] + 1e-9, "{moved:?}");
            assert!(moved[11 - i - 1] <= moved[11 - i] + 1e-9, "{moved:?}");
        }
        assert!(
            moved[0] > 1.0 && moved[11] > 1.0 && moved[6] < 1e-9,
            "{moved:?}"
        );
    }

    #[test]
    fn a_still_marker_stays_still() {
        // A marker at rest, its fill 8 mm off and jittering: the first filled samples sit
        // within BOUND_FLOOR_MM of the measured ones.
        let still = |_: usize| [100.0, 200.0, 300.0];
        let off = |fr: usize| [108.0 + (fr % 2) as f64, 200.0, 300.0];
        let v = joined_to(&still, 40, 60, &off);
        for i in [0, v.len() - 1] {
            let e = dist(&v[i].unwrap(), &still(0));
            assert!(e <= BOUND_FLOOR_MM + 1e-9, "sample {i}: {e:.3} mm off");
        }
        // An exact fill of it is not moved at all.
        let v = joined_to(&still, 40, 60, &still);
        assert!(v.iter().all(|x| x.unwrap() == still(0)));
    }

    #[test]
    fn a_one_frame_gap_is_held_to_both_sides() {
        // A marker moving 3 mm per frame along x: the sample of a one-frame gap 10 mm off is
        // pulled to within the larger side's distance of both sides' extrapolation; an exact
        // one is left as it is.
        let line = |fr: usize| [3.0 * fr as f64, 0.0, 0.0];
        let v = joined_to(&line, 20, 21, &|fr| [3.0 * fr as f64, 10.0, 0.0]);
        let e = dist(&v[0].unwrap(), &line(20));
        let allowed = BOUND_STEPS * 3.0 + BOUND_FLOOR_MM - 3.0;
        assert!(e <= allowed + 1e-9 && e < 9.0, "{e:.3} mm off");
        assert_eq!(joined_to(&line, 20, 21, &line)[0], Some(line(20)));
    }

    #[test]
    fn a_side_measured_in_one_frame_alone_is_not_bounded() {
        // A marker moving 10 mm per frame along x, seen at frame 20 alone (19 missing) before
        // a gap 21..30: its speed at that edge is unknown, not nought, so an exact fill stays
        // exact there (bounded to 0.5 mm of frame 20 it was pulled 9.5 mm off); the side
        // measured on from frame 30 still bounds its end.
        let line = |fr: usize| [10.0 * fr as f64, 0.0, 0.0];
        let gap = Gap {
            marker: 0,
            start: 21,
            end: 30,
            kind: GapKind::Interior,
        };
        let sample = |fr: usize| (fr == 20 || fr >= 30).then(|| line(fr));
        let mut v: Vec<Option<[f64; 3]>> = (21..30).map(|fr| Some(line(fr))).collect();
        let sides = sides(&sample, &gap, 100, &v);
        assert!(sides[0].is_some_and(|s| s.last_step.is_none()));
        assert!(sides[1].is_some_and(|s| s.last_step.is_some()));
        bound(&mut v, &sides, JOIN_S * 120.0);
        for (fr, x) in (21..30).zip(&v) {
            assert!(dist(&x.unwrap(), &line(fr)) < 1e-9, "frame {fr}: {:?}", x);
        }
        // A fill 40 mm off there is left to the Hermite join on that side, pulled on the other.
        let off = |fr: usize| [10.0 * fr as f64, 40.0, 0.0];
        let mut v: Vec<Option<[f64; 3]>> = (21..30).map(|fr| Some(off(fr))).collect();
        bound(&mut v, &sides, JOIN_S * 120.0);
        assert_eq!(v[0], Some(off(21)));
        let last = dist(&line(30), &line(31));
        assert!(dist(&v[8].unwrap(), &line(30)) <= BOUND_STEPS * last + BOUND_FLOOR_MM + 1e-9);
    }

    #[test]
    fn the_estimate_that_extrapolates_better_weighs_more() {
        let j = Join::from_errors(&[(4.0, 2.0), (1.0, 2.0)]);
        assert!(j.weights[1] > 0.9 && j.weights[0] > 0.0, "{j:?}");
        assert!((j.weights.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert_eq!(Join::from_errors(&[(0.0, 0.0); 2]), Join::MEASURED);
    }
}
