//! How much to trust each source on a gap, measured on the take itself.
//!
//! The principal function is [`plan`]: the gap's marker is hidden where it was measured, over
//! the same number of frames, with the same markers absent and the same sides measured, at up
//! to [`SIMULATIONS`] places of the take; every source fills each hidden stretch, and its error
//! is kept by depth (frames to the nearest measured side, in [`BINS`] octaves). Each source's
//! weight at a depth is its mean squared error there to the power −[`WEIGHT_POWER`]
//! (MocapRecovery weighs by the inverse error; here by depth, and sharper), and the error the
//! weighted fill made on the same stretches, held to the marker's distances
//! ([`super::constrain`], with the mix's own error there as its certainty) and joined to their
//! edges as the gap's fill is ([`super::join`]), is the expected error reported for the gap's
//! samples at that depth. The same stretches weigh the join's two estimates of the marker's
//! velocity at an edge, by how far each puts the first filled sample from the truth. The
//! expected errors are then scaled by how fast the marker moves across the gap (the chord
//! between its edge samples) against across the stretches ([`motion_scale`]): a gap where
//! the marker moves faster than where it was simulated is expected to err more.

use super::gaps::{Gap, MarkerSet};
use super::join::{self, Join, VELOCITIES};
use super::sources::{Source, SOURCES};
use super::Ctx;

/// Places of the take a gap is simulated at (fewer where the take has fewer).
pub const SIMULATIONS: usize = 12;

/// Depth octaves: 1, 2, 3-4, 5-8, ..., 257 and deeper.
pub const BINS: usize = 10;

/// The depth octave of a sample `depth` frames from its gap's nearest measured side.
pub fn bin(depth: usize) -> usize {
    let d = depth.max(1);
    ((usize::BITS - (d - 1).leading_zeros()) as usize).min(BINS - 1)
}

/// What the simulations of one gap found.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Per depth octave, each source's weight (summing to 1 over the sources with an estimate).
    pub weights: [[f64; SOURCES.len()]; BINS],
    /// Per depth octave, the RMS error (mm, 3-D distance) of the weighted fill on the
    /// simulated stretches; `None` where nothing was simulated.
    pub expected_mm: [Option<f64>; BINS],
    /// Stretches simulated.
    pub simulated: usize,
    /// Frames each simulated stretch had (the gap's own length unless the take had no room).
    pub simulated_frames: usize,
    /// How the mixed fill is joined to the measured samples ([`super::join`]).
    pub join: Join,
    /// Per depth octave, the mean squared error (mm², 3-D) of the mix before it is held to the
    /// distances its marker keeps ([`super::constrain`]) and joined; `None` where not known.
    pub mix_mse: [Option<f64>; BINS],
    /// The marker's motion at the gap's measured edges and the simulated stretches' mean of
    /// theirs ([`Motion`]); what the expected errors were scaled by ([`motion_scale`]).
    pub motion: Option<(Motion, Motion)>,
}

/// How fast a marker moves across a gap, mm/s (the cue its expected errors are scaled by).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motion {
    /// The chord: the distance between the two edges' samples, in the world, over the frames
    /// between them; where only one side is measured, the speed of its last
    /// [`join::MEASURED_FRAMES`] samples' slope. Of the cues compared (the edges' speeds in the
    /// world and relative to the root, the chord), the one that calibrated the tuning sets
    /// best (BENCHMARKS.md, "Joins and expected errors, eighth pass").
    pub chord: f64,
}

fn norm3(v: &[f64; 3]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// The motion of `g`'s marker at its measured edges ([`Motion`]); `None` without a measured
/// side.
pub fn motion(ctx: &Ctx, g: &Gap) -> Option<Motion> {
    let fps = ctx.norm.fps;
    let chord = match join::sides_of(ctx, g, &[]) {
        [Some(l), Some(r)] => norm3(&[0, 1, 2].map(|k| r.at[k] - l.at[k])) / (g.len() + 1) as f64,
        [Some(s), None] | [None, Some(s)] => norm3(&s.outward[0]),
        [None, None] => return None,
    };
    Some(Motion { chord: chord * fps })
}

/// What a gap's expected errors are scaled by: its marker's motion at its edges against the
/// simulated stretches' mean, `((gap + floor) / (stretches + floor))^power`, within
/// [1/`MOTION_SCALE_MAX`, `MOTION_SCALE_MAX`].
pub fn motion_scale(gap: &Motion, sims: &Motion) -> f64 {
    let r = ((gap.chord + MOTION_FLOOR_MM_S) / (sims.chord + MOTION_FLOOR_MM_S)).powf(MOTION_POWER);
    r.clamp(1.0 / MOTION_SCALE_MAX, MOTION_SCALE_MAX)
}

/// [`motion_scale`]'s floor of a speed, mm/s: a still marker's error is not nil.
pub const MOTION_FLOOR_MM_S: f64 = 100.0;

/// [`motion_scale`]'s power.
pub const MOTION_POWER: f64 = 1.0;

/// [`motion_scale`]'s bound.
pub const MOTION_SCALE_MAX: f64 = 4.0;

impl Plan {
    /// The gap could not be measured as it is: simulated shorter, or not at all.
    pub fn low_confidence(&self, gap: &Gap) -> bool {
        self.simulated < 3 || self.simulated_frames < gap.len()
    }

    /// Keeps only the weights of `only` (renormalised; a bin left without one weighs them
    /// equally). The expected errors stay those of the full mix.
    pub fn restrict(&mut self, only: &[Source]) {
        for w in self.weights.iter_mut() {
            for (s, ws) in SOURCES.iter().zip(w.iter_mut()) {
                if !only.contains(s) {
                    *ws = 0.0;
                }
            }
            let total: f64 = w.iter().sum();
            for (s, ws) in SOURCES.iter().zip(w.iter_mut()) {
                *ws = if total > 0.0 {
                    *ws / total
                } else if only.contains(s) {
                    1.0
                } else {
                    0.0
                };
            }
        }
    }

    /// Weights by prior belief for a gap nothing could be simulated for: the trajectory for
    /// the first tenth of a second from a side, the take and the model beyond.
    fn prior(fps: f64) -> Plan {
        let mut weights = [[0.0; SOURCES.len()]; BINS];
        for (b, w) in weights.iter_mut().enumerate() {
            let depth = 1usize << b;
            for (s, ws) in SOURCES.iter().zip(w.iter_mut()) {
                *ws = match s {
                    Source::TimeLocal if (depth as f64) < 0.1 * fps => 1.0,
                    Source::Take | Source::Rigid | Source::Followed | Source::ModelFit
                        if (depth as f64) >= 0.1 * fps =>
                    {
                        1.0
                    }
                    _ => 0.0,
                };
            }
        }
        Plan {
            weights,
            expected_mm: [None; BINS],
            simulated: 0,
            simulated_frames: 0,
            join: Join::MEASURED,
            mix_mse: [None; BINS],
            motion: None,
        }
    }
}

/// Frames where `p` and every marker of `given` are present (and the root known).
fn usable(ctx: &Ctx, p: usize, given: &MarkerSet) -> Vec<bool> {
    (0..ctx.norm.frames())
        .map(|fr| ctx.presence.has(fr, p) && ctx.presence.has_all(fr, given))
        .collect()
}

/// Up to [`SIMULATIONS`] starts of a stretch of `len` hidden frames with `before` and `after`
/// usable frames around it: the places nearest the gap at `near` first (the motion there is
/// most like the motion in the gap), at least half a stretch apart.
fn starts(good: &[bool], len: usize, before: usize, after: usize, near: usize) -> Vec<usize> {
    let n = good.len();
    let need = before + len + after;
    if need > n {
        return Vec::new();
    }
    // run[i]: usable frames from i on, up to the next unusable one.
    let mut run = vec![0usize; n + 1];
    for i in (0..n).rev() {
        run[i] = if good[i] { run[i + 1] + 1 } else { 0 };
    }
    let mut valid: Vec<usize> = (0..=n - need)
        .filter(|&w| run[w] >= need)
        .map(|w| w + before)
        .collect();
    valid.sort_by_key(|&s| (s.abs_diff(near), s));
    let spacing = (len / 2).max(1);
    let mut out: Vec<usize> = Vec::with_capacity(SIMULATIONS);
    for s in valid {
        if out.iter().all(|&o| o.abs_diff(s) >= spacing) {
            out.push(s);
            if out.len() == SIMULATIONS {
                break;
            }
        }
    }
    out.sort_unstable();
    out
}

/// Squared 3-D distance.
fn d2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum()
}

/// The weighted fill of one frame from the sources' estimates (`None`: no source has one).
pub fn mix(weights: &[f64; SOURCES.len()], est: &[Option<[f64; 3]>]) -> Option<[f64; 3]> {
    let mut acc = [0.0; 3];
    let mut total = 0.0;
    for (w, e) in weights.iter().zip(est) {
        if let (Some(e), true) = (e, *w > 0.0) {
            for k in 0..3 {
                acc[k] += w * e[k];
            }
            total += w;
        }
    }
    (total > 0.0).then(|| acc.map(|v| v / total))
}

/// A source's weight is its mean squared error to this power, inverted: sharper than inverse
/// variance (power 1), because the sources' errors are heavy-tailed and correlated, so a mix
/// of a good source with a poor one mostly inherits the poor one's bad days (BENCHMARKS.md,
/// "Gaps filled from the whole take").
pub const WEIGHT_POWER: f64 = 2.0;

/// Per edge velocity estimate: squared first-step error sum and count ([`join::step_errors`]).
type StepSums = [(f64, f64); VELOCITIES.len()];

/// A simulated stretch's frames: each one's depth octave, the sources' estimates and the truth.
type Frames = Vec<(usize, Vec<Option<[f64; 3]>>, [f64; 3])>;

/// The join of a gap whose simulated `stretches` were filled `mixes` (their `frames` holding the
/// truth), and per depth octave the squared error sum and count of those fills joined as the
/// gap's is: each stretch with the join the other stretches' first-step errors give (leave one
/// out, as the sources' weights).
fn joined_stretches(
    ctx: &Ctx,
    stretches: &[Gap],
    mixes: Vec<Vec<Option<[f64; 3]>>>,
    frames: &[&Frames],
) -> (Join, [(f64, f64); BINS]) {
    let errors: Vec<StepSums> = stretches
        .iter()
        .zip(&mixes)
        .map(|(g, values)| {
            let sides = join::sides_of(ctx, g, values);
            join::step_errors(&sides, &|fr| ctx.world(fr, g.marker))
        })
        .collect();
    let step_total = |skip: Option<usize>| -> StepSums {
        let mut t: StepSums = [(0.0, 0.0); VELOCITIES.len()];
        for (i, e) in errors.iter().enumerate() {
            if Some(i) != skip {
                for (a, b) in t.iter_mut().zip(e) {
                    a.0 += b.0;
                    a.1 += b.1;
                }
            }
        }
        t
    };
    let joined = Join::from_errors(&step_total(None));
    let mut esse = [(0.0f64, 0.0f64); BINS];
    for (i, (mut values, g)) in mixes.into_iter().zip(stretches).enumerate() {
        let j = if stretches.len() > 1 {
            Join::from_errors(&step_total(Some(i)))
        } else {
            joined
        };
        join::join(ctx, g, &mut values, &j);
        for ((b, _, truth), v) in frames[i].iter().zip(values) {
            if let Some(v) = v {
                esse[*b].0 += d2(&v, truth);
                esse[*b].1 += 1.0;
            }
        }
    }
    (joined, esse)
}

/// Per depth octave and source: squared error sum and count over simulated stretches.
type Sums = [[(f64, f64); SOURCES.len()]; BINS];

/// Each source's mean squared error by octave, from `sums`, extrapolated to the octaves no
/// stretch reached: shallower ones take the shallowest measured; deeper ones grow from the
/// deepest measured by the source's own growth per octave over its last two (at least 1, at
/// most 16: a cubic's error grows as the square of the depth). `None`: never measured.
fn mse_by_bin(sums: &Sums) -> [[Option<f64>; SOURCES.len()]; BINS] {
    let mut out = [[None; SOURCES.len()]; BINS];
    for s in 0..SOURCES.len() {
        let seen: Vec<usize> = (0..BINS).filter(|&b| sums[b][s].1 > 0.0).collect();
        let (Some(&first), Some(&last)) = (seen.first(), seen.last()) else {
            continue;
        };
        let at = |b: usize| sums[b][s].0 / sums[b][s].1;
        let measured = if seen.len() >= 2 {
            let prev = seen[seen.len() - 2];
            let per = (at(last) / at(prev).max(1e-9)).powf(1.0 / (last - prev) as f64);
            per.clamp(1.0, 16.0)
        } else {
            1.0
        };
        // Past the octaves a short take allows, a source is assumed to get worse at least as
        // fast as its kind does ([`Source::growth_floor`]).
        let growth = measured.max(SOURCES[s].growth_floor());
        for (b, o) in out.iter_mut().enumerate() {
            o[s] = Some(if b < first {
                at(first)
            } else if b > last {
                at(last) * growth.powi((b - last) as i32)
            } else if sums[b][s].1 > 0.0 {
                at(b)
            } else {
                // A hole between measured octaves: the deeper neighbour's.
                at(*seen.iter().find(|&&o| o > b).expect("last is deeper"))
            });
        }
    }
    out
}

/// Weights from mean squared errors ([`WEIGHT_POWER`]), summing to 1 over measured sources.
fn weights_of(mse: &[Option<f64>; SOURCES.len()]) -> [f64; SOURCES.len()] {
    let mut w = [0.0; SOURCES.len()];
    for (wi, m) in w.iter_mut().zip(mse) {
        if let Some(m) = m {
            *wi = (m + 1e-6).powf(-WEIGHT_POWER);
        }
    }
    let total: f64 = w.iter().sum();
    if total > 0.0 {
        w.iter_mut().for_each(|v| *v /= total);
    }
    w
}

/// Per depth octave, the squared error sum and count of the stretches' `mixes` (before they
/// are held and joined) against the truth in their `frames`.
fn mix_errors(mixes: &[Vec<Option<[f64; 3]>>], frames: &[&Frames]) -> [(f64, f64); BINS] {
    let mut mix_sums = [(0.0f64, 0.0f64); BINS];
    for (values, fs) in mixes.iter().zip(frames) {
        for (v, (b, _, truth)) in values.iter().zip(fs.iter()) {
            if let Some(v) = v {
                mix_sums[*b].0 += d2(v, truth);
                mix_sums[*b].1 += 1.0;
            }
        }
    }
    mix_sums
}

/// Per depth octave, the mix's mean squared error: measured (`mix_sums`) where a stretch
/// reached, else the weighted extrapolated errors of its sources.
fn mix_mse_of(
    mix_sums: &[(f64, f64); BINS],
    weights: &[[f64; SOURCES.len()]; BINS],
    mse: &[[Option<f64>; SOURCES.len()]; BINS],
) -> [Option<f64>; BINS] {
    std::array::from_fn(|b| {
        if mix_sums[b].1 > 0.0 {
            Some(mix_sums[b].0 / mix_sums[b].1)
        } else {
            let m: f64 = (0..SOURCES.len())
                .map(|s| weights[b][s] * mse[b][s].unwrap_or(0.0))
                .sum();
            (m > 0.0).then_some(m)
        }
    })
}

/// Scales `expected` by the gap's own motion against the stretches' ([`motion_scale`]): a gap
/// where the marker moves faster than where it was simulated is expected to err more. Gives the
/// two motions, where both were measured.
fn scale_by_motion(
    ctx: &Ctx,
    gap: &Gap,
    stretches: &[Gap],
    expected: &mut [Option<f64>; BINS],
) -> Option<(Motion, Motion)> {
    let sims_motion: Vec<Motion> = stretches.iter().filter_map(|g| motion(ctx, g)).collect();
    if sims_motion.is_empty() {
        return None;
    }
    let m = motion(ctx, gap)?;
    let mean = Motion {
        chord: sims_motion.iter().map(|s| s.chord).sum::<f64>() / sims_motion.len() as f64,
    };
    let scale = motion_scale(&m, &mean);
    for e in expected.iter_mut().flatten() {
        *e *= scale;
    }
    Some((m, mean))
}

/// The weights and expected errors for `gap` (its marker hidden and `given` the markers its
/// sources may use), simulated on the take.
pub fn plan(ctx: &Ctx, gap: &Gap, setup: &super::estimates::Setup) -> Plan {
    let p = gap.marker;
    let good = usable(ctx, p, &setup.given);
    let c = super::gaps::CONTEXT_FRAMES;
    let (before, after) = (
        if gap.kind.left() { c } else { 0 },
        if gap.kind.right() { c } else { 0 },
    );
    let mut len = gap.len();
    let mut at = starts(&good, len, before, after, gap.start);
    while at.len() < 3 && len > 2 {
        len /= 2;
        at = starts(&good, len, before, after, gap.start);
    }
    if at.is_empty() {
        return Plan::prior(ctx.norm.fps);
    }
    // Per simulated stretch: its per-bin sums, and each frame's bin, estimates and truth.
    let stretch = |start: usize| Gap {
        marker: p,
        start,
        end: start + len,
        kind: gap.kind,
    };
    let sims: Vec<(Sums, Frames)> = at
        .iter()
        .map(|&start| {
            let g = stretch(start);
            let est = super::estimates::estimates(ctx, &g, setup);
            let mut sums: Sums = [[(0.0, 0.0); SOURCES.len()]; BINS];
            let frames: Frames = (g.start..g.end)
                .zip(est)
                .map(|(fr, e)| {
                    let truth = ctx.local(fr, p);
                    let b = bin(g.depth(fr));
                    for (s, v) in e.iter().enumerate() {
                        if let Some(v) = v {
                            sums[b][s].0 += d2(v, &truth);
                            sums[b][s].1 += 1.0;
                        }
                    }
                    (b, e, truth)
                })
                .collect();
            (sums, frames)
        })
        .collect();
    let total = |skip: Option<usize>| -> Sums {
        let mut t: Sums = [[(0.0, 0.0); SOURCES.len()]; BINS];
        for (i, (s, _)) in sims.iter().enumerate() {
            if Some(i) == skip {
                continue;
            }
            for b in 0..BINS {
                for k in 0..SOURCES.len() {
                    t[b][k].0 += s[b][k].0;
                    t[b][k].1 += s[b][k].1;
                }
            }
        }
        t
    };
    let mse = mse_by_bin(&total(None));
    let weights: [[f64; SOURCES.len()]; BINS] = mse.map(|m| weights_of(&m));
    // Each stretch filled with the weights the other stretches give (leave one out), so a lucky
    // source on one stretch does not vouch for itself.
    let mut mixes: Vec<Vec<Option<[f64; 3]>>> = sims
        .iter()
        .enumerate()
        .map(|(i, (_, frames))| {
            let w: [[f64; SOURCES.len()]; BINS] = if sims.len() > 1 {
                mse_by_bin(&total(Some(i))).map(|m| weights_of(&m))
            } else {
                weights
            };
            frames.iter().map(|(b, est, _)| mix(&w[*b], est)).collect()
        })
        .collect();
    let stretches: Vec<Gap> = at.iter().map(|&s| stretch(s)).collect();
    let frames: Vec<&Frames> = sims.iter().map(|(_, f)| f).collect();
    let mix_sums = mix_errors(&mixes, &frames);
    let mix_mse = mix_mse_of(&mix_sums, &weights, &mse);
    // Each stretch's mix held to the distances its marker keeps, as the gap's will be.
    for (values, g) in mixes.iter_mut().zip(&stretches) {
        let partners = super::constrain::partners(ctx, g, &setup.donors);
        super::constrain::hold(ctx, g, &partners, values, &|fr| mix_mse[bin(g.depth(fr))]);
    }
    let (joined, esse) = joined_stretches(ctx, &stretches, mixes, &frames);
    // What holding and joining did to the mix's error at the deepest octave the stretches
    // reached: carried to the octaves deeper than any stretch, whose expected error is the
    // mix's extrapolated one (so a long gap in a short take is not charged the error of a
    // mix that was never held to its distances).
    let gain = (0..BINS)
        .rev()
        .find(|&b| esse[b].1 > 0.0 && mix_sums[b].0 > 0.0)
        .map_or(1.0, |b| {
            (esse[b].0 / esse[b].1) / (mix_sums[b].0 / mix_sums[b].1)
        });
    let mut expected = [None; BINS];
    for b in 0..BINS {
        expected[b] = if esse[b].1 > 0.0 {
            Some((esse[b].0 / esse[b].1).sqrt())
        } else {
            // Deeper than any stretch: the mix's weighted extrapolated error.
            let m: f64 = (0..SOURCES.len())
                .map(|s| weights[b][s] * mse[b][s].unwrap_or(0.0))
                .sum();
            (m > 0.0).then(|| (m * gain).sqrt())
        };
    }
    Plan {
        motion: scale_by_motion(ctx, gap, &stretches, &mut expected),
        weights,
        expected_mm: expected,
        simulated: sims.len(),
        simulated_frames: len,
        join: joined,
        mix_mse,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_octaves() {
        let b: Vec<usize> = [1, 2, 3, 4, 5, 8, 9, 16, 17, 300, 100_000]
            .iter()
            .map(|&d| bin(d))
            .collect();
        assert_eq!(b, vec![0, 1, 2, 2, 3, 3, 4, 4, 5, 9, 9]);
    }

    #[test]
    fn starts_spread_over_usable_runs() {
        let mut good = vec![true; 100];
        good[50] = false;
        // Stretches of 10 with 3 usable frames either side fit in 0..50 and 51..100.
        let s = starts(&good, 10, 3, 3, 50);
        assert!(s.len() == SIMULATIONS, "{s:?}");
        for &st in &s {
            assert!(
                (st >= 3 && st + 13 <= 50) || (st >= 54 && st + 13 <= 100),
                "{st}"
            );
        }
        for w in s.windows(2) {
            assert!(w[1] - w[0] >= 5, "{s:?}");
        }
        // The nearest places to the gap come first: both sides of frame 50 are used.
        assert!(s.contains(&37) && s.contains(&54), "{s:?}");
        assert!(starts(&good, 60, 3, 3, 0).is_empty());
    }

    #[test]
    fn a_gap_where_the_marker_moves_faster_expects_more_error() {
        let at = |v: f64| Motion { chord: v };
        let sims = at(300.0);
        assert_eq!(motion_scale(&at(300.0), &sims), 1.0);
        let (fast, slow) = (
            motion_scale(&at(900.0), &sims),
            motion_scale(&at(0.0), &sims),
        );
        assert!(fast > 1.2 && slow < 0.9, "{fast} {slow}");
        // Monotone, and bounded both ways however still or fast the gap.
        assert!(motion_scale(&at(600.0), &sims) < fast);
        assert!(motion_scale(&at(1e9), &sims) <= MOTION_SCALE_MAX);
        assert!(motion_scale(&at(0.0), &at(1e9)) >= 1.0 / MOTION_SCALE_MAX);
    }

    #[test]
    fn weighted_mix_skips_sources_without_an_estimate() {
        let mut w = [0.0; SOURCES.len()];
        w[0] = 0.5;
        w[1] = 0.5;
        let mut est = [None; SOURCES.len()];
        est[0] = Some([2.0, 0.0, 0.0]);
        assert_eq!(mix(&w, &est), Some([2.0, 0.0, 0.0]));
        assert_eq!(mix(&w, &[None; SOURCES.len()]), None);
    }
}
