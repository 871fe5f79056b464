//! The root markers' gaps, filled first and from their own trajectories: until they are known a
//! frame cannot be put in the model's frame, so nothing else can be read there.

use super::gaps::{Gap, GapKind, CONTEXT_FRAMES};
use super::sources::{self, Track};
use super::weigh::{bin, BINS, SIMULATIONS};
use super::{GapReport, SampleInfo};
use crate::take::Take;

/// Fills the gaps of `roots` that have measured frames on both sides (in `take`, world
/// coordinates) by a cubic through the edges, and records each sample's expected error,
/// measured by hiding the marker where it was seen over as many frames. A gap at either end of
/// the take stays missing: extrapolating a root moves the whole body.
pub fn fill(take: &mut Take, roots: &[usize], samples: &mut [SampleInfo]) -> Vec<GapReport> {
    let (n, m) = (take.frames(), take.points());
    let mut reports = Vec::new();
    for &p in roots {
        let visible: Vec<bool> = (0..n).map(|fr| !take.is_missing(fr, p)).collect();
        let track: Track = (0..n)
            .map(|fr| visible[fr].then(|| take.position(fr, p).map(|v| v as f64)))
            .collect();
        let mut fr = 0;
        while fr < n {
            if visible[fr] {
                fr += 1;
                continue;
            }
            let start = fr;
            while fr < n && !visible[fr] {
                fr += 1;
            }
            if start == 0 || fr == n {
                continue;
            }
            let g = Gap {
                marker: p,
                start,
                end: fr,
                kind: GapKind::Interior,
            };
            let expected = simulate(&track, &visible, g.len());
            let win = sources::window(&g, n);
            let est = sources::hermite(&track[win.clone()].to_vec(), &win, &g);
            for f in g.start..g.end {
                let Some(v) = est[f - win.start] else {
                    continue;
                };
                let i = (f * m + p) * 3;
                for (o, x) in take.positions_mm[i..i + 3].iter_mut().zip(v) {
                    *o = x as f32;
                }
                take.missing[f * m + p] = false;
                samples[f * m + p] = SampleInfo {
                    mix: [1.0, 0.0, 0.0],
                    expected_mm: expected[bin(g.depth(f))].map_or(f32::NAN, |e| e as f32),
                    low_confidence: expected.iter().all(Option::is_none),
                };
            }
            let known: Vec<f64> = (g.start..g.end)
                .filter_map(|f| expected[bin(g.depth(f))])
                .collect();
            reports.push(GapReport {
                marker: take.labels[p].clone(),
                start: g.start,
                frames: g.len(),
                kind: g.kind,
                mix: [1.0, 0.0, 0.0],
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

/// The cubic's RMS error by depth octave over stretches of `len` frames hidden where the
/// marker was measured (with its context), at up to [`SIMULATIONS`] places.
fn simulate(track: &Track, visible: &[bool], len: usize) -> [Option<f64>; BINS] {
    let n = track.len();
    let c = CONTEXT_FRAMES;
    let need = len + 2 * c;
    let mut run = vec![0usize; n + 1];
    for i in (0..n).rev() {
        run[i] = if visible[i] { run[i + 1] + 1 } else { 0 };
    }
    let valid: Vec<usize> = (0..n.saturating_sub(need) + usize::from(need <= n))
        .filter(|&w| run[w] >= need)
        .map(|w| w + c)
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
            marker: 0,
            start,
            end: start + len,
            kind: GapKind::Interior,
        };
        let win = sources::window(&g, n);
        let mut hidden: Track = track[win.clone()].to_vec();
        for f in g.start..g.end {
            hidden[f - win.start] = None;
        }
        let est = sources::hermite(&hidden, &win, &g);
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
