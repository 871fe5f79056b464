//! Every source's estimate of one gap (real, or hidden on purpose for a simulation).
//!
//! The principal function is [`estimates`]; [`Setup`] is what it reads of the gap that does not
//! change between the gap and its simulations (the markers the sources may use, the take's
//! regressions, the donors), made once per gap.

use super::gaps::{Gap, MarkerSet};
use super::sources::{self, Source, Track, SOURCES};
use super::{local, rigid, Ctx};
use crate::model::linalg::{cholesky_solve, dot64, gram_cholesky};

/// A gap's take regression: coefficients and the coordinates they read.
pub type Regression = Option<(Vec<f64>, Vec<usize>)>;

/// What a gap's sources read, the same for the gap and its simulations.
pub struct Setup {
    /// The hidden marker.
    pub p: usize,
    /// Markers present through the gap and its context (the hidden one excluded).
    pub given: MarkerSet,
    /// Per marker, not in `given`.
    miss: Vec<bool>,
    /// The take's regression of `p` on `given`.
    reg: Regression,
    /// The model's map may be read: every principal marker is given and `p` is not one.
    use_map: bool,
    /// Principal markers not given, by their regressions on `given` (to classify a frame).
    absent: Vec<(usize, Regression)>,
    /// The rigid source's donors (also the partners whose distances the fill is held to).
    pub(crate) donors: Vec<usize>,
    /// The pattern fill's donors, the one whose offset varies least first.
    pattern: Vec<usize>,
    /// The local regression's donors (the rigid and pattern donors, [`super::local`]) and the
    /// take's regression on them (its coefficients, the local fit's prior).
    local: (Vec<usize>, Option<Vec<f64>>),
}

impl Setup {
    /// The setup of a gap of marker `p` whose sources may read `given`.
    pub fn new(ctx: &Ctx, p: usize, given: MarkerSet) -> Setup {
        let markers = ctx.norm.markers;
        let members = given.members(markers);
        let principal_given = ctx
            .principal
            .0
            .iter()
            .zip(&given.0)
            .all(|(&a, &b)| a & b == a);
        let use_map = principal_given && !ctx.principal.contains(p);
        // Principal markers the model may not read here, estimated by the take's regression so
        // a frame can still be classified (every leaf's fit tried instead costs a leaf count).
        let absent = if use_map {
            Vec::new()
        } else {
            ctx.model
                .principal_markers
                .iter()
                .filter(|&&q| !given.contains(q))
                .map(|&q| (q, ctx.stats.regression(q, &members)))
                .collect()
        };
        let donors = rigid::donors(ctx.stats, p, &given, markers);
        let pattern = sources::pattern_donors(ctx.stats, p, &members);
        let mut near: Vec<usize> = donors.iter().chain(&pattern).copied().collect();
        near.sort_unstable();
        near.dedup();
        let prior = ctx.stats.regression(p, &near).map(|r| r.0);
        Setup {
            p,
            miss: sources::mask_of(&given, markers),
            reg: ctx.stats.regression(p, &members),
            use_map,
            absent,
            donors,
            pattern,
            local: (near, prior),
            given,
        }
    }

    /// The leaf frame `fr` classifies into, its absent principal markers estimated.
    fn leaf_of(&self, ctx: &Ctx, fr: usize) -> Option<usize> {
        if self.use_map {
            return ctx.est.leaves[fr].map(|l| l as usize);
        }
        let mut pose = ctx.norm.pose(fr).to_vec();
        for (q, r) in &self.absent {
            let v = ctx.stats.predict(*q, r.as_ref()?, &pose);
            for (o, x) in pose[3 * q..3 * q + 3].iter_mut().zip(v) {
                *o = x as f32;
            }
        }
        let mut s = Vec::new();
        ctx.model.principal_of(&pose, &mut s);
        Some(ctx.model.tree.classify(&s) as usize)
    }
}

/// Every source's estimate of `gap`'s marker over the gap's frames (outer: frame, inner: the
/// [`SOURCES`] in order), each meeting the measured samples at the gap's edges.
pub fn estimates(ctx: &Ctx, gap: &Gap, setup: &Setup) -> Vec<Vec<Option<[f64; 3]>>> {
    let p = setup.p;
    let win = sources::window(gap, ctx.norm.frames());
    let inside = |fr: usize| (gap.start..gap.end).contains(&fr);
    let truth: Track = win
        .clone()
        .map(|fr| (!inside(fr)).then(|| ctx.local(fr, p)))
        .collect();
    let world: Track = win
        .clone()
        .map(|fr| (!inside(fr)).then(|| ctx.world(fr, p)))
        .collect();
    let to_local = |t: Track| -> Track {
        t.into_iter()
            .zip(win.clone())
            .map(|(x, fr)| x.map(|x| ctx.to_local(fr, x)))
            .collect()
    };
    let mut tracks: Vec<Track> = Vec::with_capacity(SOURCES.len());
    for s in SOURCES {
        tracks.push(match s {
            Source::TimeWorld => to_local(sources::hermite(&world, &win, gap)),
            Source::TimeLocal => sources::hermite(&truth, &win, gap),
            Source::Spline => {
                let sample = |fr: usize| ctx.presence.has(fr, p).then(|| ctx.world(fr, p));
                let mut t = truth.clone();
                for (fr, x) in
                    (gap.start..gap.end).zip(sources::spline(&sample, gap, ctx.norm.frames()))
                {
                    t[fr - win.start] = x.map(|x| ctx.to_local(fr, x));
                }
                t
            }
            Source::Pattern | Source::PatternNearest => {
                let donors = match s {
                    Source::Pattern => &setup.pattern[..],
                    _ => &setup.pattern[..setup.pattern.len().min(1)],
                };
                let sample = |fr: usize, q: usize| {
                    (!(q == p && inside(fr)) && ctx.presence.has(fr, q)).then(|| ctx.world(fr, q))
                };
                let mut t = truth.clone();
                for (fr, x) in (gap.start..gap.end).zip(sources::pattern(
                    &sample,
                    p,
                    donors,
                    gap,
                    ctx.norm.frames(),
                )) {
                    t[fr - win.start] = x.map(|x| ctx.to_local(fr, x));
                }
                t
            }
            Source::Rigid | Source::Followed if setup.donors.is_empty() => vec![None; win.len()],
            Source::Rigid => to_local(rigid::carried(
                &|fr, q| ctx.world(fr, q),
                &setup.donors,
                &world,
                &win,
                gap,
            )),
            Source::Followed => to_local(rigid::followed(
                &|fr, q| ctx.world(fr, q),
                &setup.donors,
                &world,
                &win,
                gap,
            )),
            Source::TakeLocal => {
                let est = local_track(ctx, setup, gap, &win);
                sources::edge_corrected(&est, &truth, &win, gap, [0.0; 3], None)
            }
            Source::Take | Source::ModelMap | Source::ModelFit => {
                let est = per_frame(ctx, setup, s, &win);
                // The take's regression keeps its edge error across the gap (it is fitted on
                // this take: its error there is the take's, not another body's); the model's
                // relaxes toward its usual error on this take.
                let (bias, memory) = match s {
                    Source::ModelMap => (ctx.map_bias[p], Some(ctx.norm.fps)),
                    Source::ModelFit => ([0.0; 3], Some(ctx.norm.fps)),
                    _ => ([0.0; 3], None),
                };
                sources::edge_corrected(&est, &truth, &win, gap, bias, memory)
            }
        });
    }
    (gap.start..gap.end)
        .map(|fr| tracks.iter().map(|t| t[fr - win.start]).collect())
        .collect()
}

/// The local regression's estimate over `win` ([`super::local`]): fitted on the frames within
/// [`local::reach`] of `gap` (not in it) that measure the marker and its donors.
fn local_track(ctx: &Ctx, setup: &Setup, gap: &Gap, win: &std::ops::Range<usize>) -> Track {
    let (p, donors) = (setup.p, &setup.local.0);
    let n = ctx.norm.frames();
    let reach = local::reach(ctx.norm.fps);
    let (lo, hi) = (gap.start.saturating_sub(reach), (gap.end + reach).min(n));
    let k = 3 * donors.len();
    let coords = |fr: usize, out: &mut Vec<f32>| {
        let x = ctx.norm.pose(fr);
        for &q in donors {
            out.extend_from_slice(&x[3 * q..3 * q + 3]);
        }
    };
    let mut z: Vec<f32> = Vec::with_capacity(k * (hi - lo));
    let mut kept: Vec<(usize, usize)> = Vec::new();
    for fr in lo..hi {
        let inside = (gap.start..gap.end).contains(&fr);
        if inside || !ctx.presence.has(fr, p) || !donors.iter().all(|&q| ctx.presence.has(fr, q)) {
            continue;
        }
        let dist = if fr < gap.start {
            gap.start - fr
        } else {
            fr + 1 - gap.end
        };
        kept.push((fr, dist));
        coords(fr, &mut z);
    }
    let samples: Vec<local::Sample> = kept
        .iter()
        .enumerate()
        .map(|(i, &(fr, dist))| local::Sample {
            w: local::weight(dist, ctx.norm.fps),
            z: &z[i * k..(i + 1) * k],
            y: ctx.local(fr, p),
        })
        .collect();
    let Some(fit) = local::fit(&samples, k, setup.local.1.as_deref()) else {
        return vec![None; win.len()];
    };
    let mut buf = Vec::with_capacity(k);
    win.clone()
        .map(|fr| {
            buf.clear();
            coords(fr, &mut buf);
            Some(fit.predict(&buf))
        })
        .collect()
}

/// A per-frame source (the take's regression, the model's map or its leaf fit) over `win`.
fn per_frame(ctx: &Ctx, setup: &Setup, s: Source, win: &std::ops::Range<usize>) -> Track {
    let (p, f) = (setup.p, ctx.model.features());
    match s {
        Source::Take => win
            .clone()
            .map(|fr| {
                let r = setup.reg.as_ref()?;
                Some(ctx.stats.predict(p, r, ctx.norm.pose(fr)))
            })
            .collect(),
        Source::ModelMap => win
            .clone()
            .map(|fr| {
                let pose = &ctx.est.poses[fr * f..(fr + 1) * f];
                (setup.use_map && ctx.est.leaves[fr].is_some())
                    .then(|| [0, 1, 2].map(|k| pose[3 * p + k] as f64))
            })
            .collect(),
        _ => leaf_fits(ctx, setup, win),
    }
}

/// The model's leaf subspace fitted to the given markers of each frame of `win`, read at the
/// hidden marker: one masked Gram factor per leaf the window visits (the mask is the gap's).
fn leaf_fits(ctx: &Ctx, setup: &Setup, win: &std::ops::Range<usize>) -> Track {
    let (p, f, d) = (setup.p, ctx.model.features(), ctx.model.tree.dim);
    let mut factors: Vec<(usize, Vec<f64>)> = Vec::new();
    win.clone()
        .map(|fr| {
            let x = ctx.norm.pose(fr);
            let Some(leaf) = setup.leaf_of(ctx, fr) else {
                return Some(sources::best_subspace_fit(ctx.model, x, &setup.miss, p));
            };
            let l = &ctx.model.tree.leaves[leaf];
            let rows = &l.basis[..d * f];
            let lo = match factors.iter().position(|(k, _)| *k == leaf) {
                Some(i) => &factors[i].1,
                None => {
                    let lo = gram_cholesky(rows, f, d, Some(&setup.miss), sources::SUBSPACE_RIDGE);
                    factors.push((leaf, lo));
                    &factors[factors.len() - 1].1
                }
            };
            let r: Vec<f64> = (0..f)
                .map(|i| {
                    if setup.miss[i / 3] {
                        0.0
                    } else {
                        x[i] as f64 - l.mean[i] as f64
                    }
                })
                .collect();
            let mut c: Vec<f64> = rows.chunks_exact(f).map(|row| dot64(row, &r)).collect();
            cholesky_solve(lo, &mut c);
            Some([0, 1, 2].map(|k| {
                let j = 3 * p + k;
                l.mean[j] as f64 + (0..d).map(|a| rows[a * f + j] as f64 * c[a]).sum::<f64>()
            }))
        })
        .collect()
}
