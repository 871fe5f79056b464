//! The root markers' gaps, filled first: until they are known a frame cannot be put in the
//! model's frame, so nothing else can be read there.
//!
//! A root marker sits on the pelvis with the others, so where at least three markers keep their
//! distance to it through the gap ([`rigid::donors`]'s rule, in world coordinates) they carry it
//! ([`rigid::carried`]), from both edges or, at an end of the take, from the one it has; else an
//! interior gap follows the marker's own trajectory ([`sources::hermite`]), and a gap at an end
//! with no rigid donors stays missing (extrapolating a root moves the whole body). Each sample's
//! expected error is measured the same way as the other markers': the marker hidden where it was
//! seen, over as many frames, filled by the same method.

use super::gaps::{Gap, GapKind, CONTEXT_FRAMES};
use super::rigid;
use super::sources::{self, Track};
use super::weigh::{bin, BINS, SIMULATIONS};
use super::{GapReport, SampleInfo};
use crate::take::Take;

/// Fills the gaps of `roots` in `take` (world coordinates) and records each filled sample.
pub fn fill(take: &mut Take, roots: &[usize], samples: &mut [SampleInfo]) -> Vec<GapReport> {
    let (n, m) = (take.frames(), take.points());
    let mut reports = Vec::new();
    let original = take.clone();
    let at = |fr: usize, q: usize| original.position(fr, q).map(|v| v as f64);
    for &p in roots {
        let visible: Vec<bool> = (0..n).map(|fr| !original.is_missing(fr, p)).collect();
        let track: Track = (0..n).map(|fr| visible[fr].then(|| at(fr, p))).collect();
        let runs = super::gaps::runs(n, p, &|fr| visible[fr], &|_| true);
        for g in runs.into_iter().filter(|g| g.kind != GapKind::Isolated) {
            let win = sources::window(&g, n);
            let donors = donors_through(&original, p, win.clone());
            let method = |hidden: &Track, g: &Gap, win: &std::ops::Range<usize>| -> Track {
                if donors.len() >= 3 {
                    rigid::carried(&at, &donors, hidden, win, g)
                } else if g.kind == GapKind::Interior {
                    sources::hermite(hidden, win, g)
                } else {
                    hidden.clone()
                }
            };
            if donors.len() < 3 && g.kind != GapKind::Interior {
                continue;
            }
            let usable: Vec<bool> = (0..n)
                .map(|fr| visible[fr] && donors.iter().all(|&q| !original.is_missing(fr, q)))
                .collect();
            let expected = simulate(&track, &usable, &g, &method);
            let est = method(&track[win.clone()].to_vec(), &g, &win);
            let mix = if donors.len() >= 3 {
                [0.0, 1.0, 0.0]
            } else {
                [1.0, 0.0, 0.0]
            };
            let mut known = Vec::new();
            for f in g.start..g.end {
                let Some(v) = est[f - win.start] else {
                    continue;
                };
                let i = (f * m + p) * 3;
                for (o, x) in take.positions_mm[i..i + 3].iter_mut().zip(v) {
                    *o = x as f32;
                }
                take.missing[f * m + p] = false;
                let e = expected[bin(g.depth(f))];
                known.extend(e);
                samples[f * m + p] = SampleInfo {
                    mix,
                    expected_mm: e.map_or(f32::NAN, |e| e as f32),
                    low_confidence: e.is_none(),
                };
            }
            reports.push(GapReport {
                marker: take.labels[p].clone(),
                start: g.start,
                frames: g.len(),
                kind: g.kind,
                mix,
                expected_mm: (!known.is_empty()).then(|| {
                    (known.iter().map(|e| e * e).sum::<f64>() / known.len() as f64).sqrt() as f32
                }),
                simulated: 0,
                low_confidence: known.is_empty(),
            });
        }
    }
    reports
}

/// The [`rigid::DONORS`] markers measured through `frames` whose distance to `p` varies least over
/// the take (world coordinates; every frame measuring both), at least 3 of them or none.
fn donors_through(take: &Take, p: usize, frames: std::ops::Range<usize>) -> Vec<usize> {
    let (n, m) = (take.frames(), take.points());
    let c: Vec<(f64, usize)> = (0..m)
        .filter(|&q| q != p && frames.clone().all(|fr| !take.is_missing(fr, q)))
        .filter_map(|q| {
            let (mut s1, mut s2, mut k) = (0.0, 0.0, 0.0);
            for fr in (0..n).filter(|&fr| !take.is_missing(fr, p) && !take.is_missing(fr, q)) {
                let (a, b) = (take.position(fr, p), take.position(fr, q));
                let d = (0..3)
                    .map(|i| (a[i] as f64 - b[i] as f64).powi(2))
                    .sum::<f64>()
                    .sqrt();
                s1 += d;
                s2 += d * d;
                k += 1.0;
            }
            (k >= 2.0).then(|| ((s2 / k - (s1 / k).powi(2)).max(0.0).sqrt(), q))
        })
        .collect();
    rigid::least_spread(c)
}

/// The method's RMS error by depth octave over stretches like `gap` (as long, the same sides
/// measured) hidden where the marker and what the method reads were `usable`, at up to
/// [`SIMULATIONS`] places.
fn simulate(
    track: &Track,
    usable: &[bool],
    gap: &Gap,
    method: &dyn Fn(&Track, &Gap, &std::ops::Range<usize>) -> Track,
) -> [Option<f64>; BINS] {
    let n = track.len();
    let c = CONTEXT_FRAMES;
    let (before, after) = (
        if gap.kind.left() { c } else { 0 },
        if gap.kind.right() { c } else { 0 },
    );
    let need = gap.len() + before + after;
    let mut run = vec![0usize; n + 1];
    for i in (0..n).rev() {
        run[i] = if usable[i] { run[i + 1] + 1 } else { 0 };
    }
    let valid: Vec<usize> = (0..(n + 1).saturating_sub(need))
        .filter(|&w| run[w] >= need)
        .map(|w| w + before)
        .collect();
    let picks: Vec<usize> = if valid.len() <= SIMULATIONS {
        valid
    } else {
        (0..SIMULATIONS)
            .map(|k| valid[(k * (valid.len() - 1)) / (SIMULATIONS - 1)])
            .collect()
    };
    let mut sse = [0.0f64; BINS];
    let mut cnt = [0.0f64; BINS];
    for start in picks {
        let g = Gap {
            start,
            end: start + gap.len(),
            ..gap.clone()
        };
        let win = sources::window(&g, n);
        let mut hidden: Track = track[win.clone()].to_vec();
        for f in g.start..g.end {
            hidden[f - win.start] = None;
        }
        let est = method(&hidden, &g, &win);
        for f in g.start..g.end {
            if let (Some(e), Some(t)) = (est[f - win.start], track[f]) {
                let b = bin(g.depth(f));
                sse[b] += (0..3).map(|k| (e[k] - t[k]).powi(2)).sum::<f64>();
                cnt[b] += 1.0;
            }
        }
    }
    let mut out = [None; BINS];
    for b in 0..BINS {
        if cnt[b] > 0.0 {
            out[b] = Some((sse[b] / cnt[b]).sqrt());
        }
    }
    out
}
