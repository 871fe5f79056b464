//! Sublinear window candidates (issue 28, scale): an inverted file over the window
//! descriptors, so a refined search reads a few percent of the stored windows instead of
//! every window of one length ([`super::window::nearest`], most of a search's time at 25M
//! frames).
//!
//! The principal type is [`WindowAnn`]: for each window length with at least
//! [`AnnConfig::exact_below`] windows, a coarse quantiser (k-means, `k ≈ √windows`
//! centroids, trained on a strided sample) and one list per centroid of the windows nearest
//! it, each window held as 8-bit codes of its `2d` values (per value, the sample's range in
//! 255 steps). A query's descriptor is compared with the centroids, the
//! [`AnnConfig::probe`] nearest lists are scanned by the codes' distance, each take keeps its
//! best window, and the `2m` best takes are ranked again by their window's exact descriptor
//! distance: the `m` first are the candidates, as [`super::window::nearest`]'s are.
//!
//! Why an inverted file and not a graph crate: `instant-distance` (HNSW, 3 crates to build)
//! was measured first, in this module's place: candidates' recall 0.999 of the exact scan's
//! and 10x faster at 2.5M frames, but its graph took 160 s to build over 75,000 windows on
//! the loaded 2-core machine (a 25M-frame archive has about 800,000), it cannot remove a
//! point, and it holds its points by value, so the graph could neither be kept up by
//! uploads and deletes nor stored without the descriptors (which the store does not hold: a
//! load makes them from the decoded frames). The inverted file trains in seconds, takes an
//! upload's windows into their lists at once and drops a deleted take's from the lists its
//! windows are in: nothing to persist but what a load rebuilds (BENCHMARKS.md, "Sublinear
//! window candidates", has the figures). The lists are retrained when a length's windows have
//! grown [`AnnConfig::retrain_growth`]-fold since they were trained.
//!
//! Below the threshold, for a body-part search and for a search restricted to a set of takes
//! (`SearchParams::only`), the exact scan runs as before, so small stores answer exactly what
//! they did.
//!
//! Memory: per indexed window `2d` bytes of codes, its take (4 bytes) and its place (4) (each
//! list sized to its windows when built; uploads grow it by doubling), plus the centroids
//! (`k · 2d · 4`): [`WindowAnn::bytes`], about 73 bytes a window and 1.6 bytes a stored frame
//! at 2.5M frames for the CMU BVH model at 120 fps (BENCHMARKS.md).

use super::dtw::sq_dist;
use super::refine::Features;
use super::window::{self, describe, scale_for, Descriptors, Near};
use crate::store::TakeId;
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::Arc;

/// Every take's descriptors, by take (what [`super::Index`] holds).
pub type Held = HashMap<TakeId, Arc<Descriptors>>;

/// How the inverted files are built and searched.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnnConfig {
    /// A window length gets lists once every take's windows of it reach this many; below,
    /// its windows are scanned exactly.
    pub exact_below: usize,
    /// Lists scanned per query.
    pub probe: usize,
    /// Centroids per square root of the windows.
    pub lists_per_sqrt: f64,
    /// k-means iterations.
    pub iterations: usize,
    /// Sample windows per centroid the k-means trains on.
    pub sample_per_list: usize,
    /// A length's lists are trained again once its windows are this many times those they
    /// were trained on.
    pub retrain_growth: usize,
}

impl Default for AnnConfig {
    fn default() -> Self {
        AnnConfig {
            exact_below: 16_384,
            probe: 24,
            lists_per_sqrt: 1.0,
            iterations: 8,
            sample_per_list: 32,
            retrain_growth: 4,
        }
    }
}

/// One list: its windows' takes, places and codes (`2d` bytes each).
#[derive(Debug, Default, Clone)]
struct List {
    takes: Vec<TakeId>,
    at: Vec<u32>,
    codes: Vec<u8>,
}

/// One window length's quantiser and lists.
#[derive(Debug)]
struct Ivf {
    dim: usize,
    centroids: Vec<f32>,
    lo: Vec<f32>,
    step: Vec<f32>,
    lists: Vec<List>,
    trained_on: usize,
}

/// Counts of a [`WindowAnn`], for reports.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct AnnStats {
    /// Window lengths with lists (indices into [`window::WINDOW_SECONDS`]).
    pub scales: Vec<usize>,
    /// Lists, over the lengths.
    pub lists: usize,
    /// Windows in the lists.
    pub windows: usize,
    /// Bytes of the lists and centroids.
    pub bytes: usize,
}

/// The inverted files of an index (see the module doc).
#[derive(Debug)]
pub struct WindowAnn {
    cfg: AnnConfig,
    scales: Vec<Option<Ivf>>,
    /// Every held take's windows per length.
    live: Vec<usize>,
}

/// Windows of `d` per length.
fn per_scale(d: &Descriptors) -> Vec<usize> {
    let mut v = vec![0; window::WINDOW_SECONDS.len()];
    for (n, s) in v.iter_mut().zip(&d.windows.scales) {
        *n = s.windows(d.d);
    }
    v
}

/// Window `w` of `d` at length `si`.
fn values(d: &Descriptors, si: usize, w: usize) -> &[f32] {
    let n = 2 * d.d;
    &d.windows.scales[si].desc[w * n..(w + 1) * n]
}

/// The index of the centroid nearest `v`.
fn nearest_centroid(centroids: &[f32], v: &[f32]) -> usize {
    let mut best = (f32::INFINITY, 0);
    for (i, c) in centroids.chunks_exact(v.len()).enumerate() {
        let e = sq_dist(c, v);
        if e < best.0 {
            best = (e, i);
        }
    }
    best.1
}

impl Ivf {
    /// k-means over a strided sample of `windows` (take, place) of `held` at length `si`,
    /// then every window into its list.
    fn train(held: &Held, si: usize, windows: &[(TakeId, u32)], cfg: &AnnConfig) -> Ivf {
        let dim = 2 * held[&windows[0].0].d;
        let n = windows.len();
        let k = (((n as f64).sqrt() * cfg.lists_per_sqrt).round() as usize).clamp(1, 8192);
        let stride = (n / (k * cfg.sample_per_list.max(1))).max(1);
        let sample: Vec<&[f32]> = (windows.iter().step_by(stride))
            .map(|&(t, w)| values(&held[&t], si, w as usize))
            .collect();
        let k = k.min(sample.len());
        let mut centroids: Vec<f32> = (0..k)
            .flat_map(|i| sample[i * sample.len() / k].iter().copied())
            .collect();
        for _ in 0..cfg.iterations {
            let assign: Vec<usize> = (sample.par_iter())
                .map(|v| nearest_centroid(&centroids, v))
                .collect();
            let mut sums = vec![0f64; k * dim];
            let mut counts = vec![0usize; k];
            for (v, &c) in sample.iter().zip(&assign) {
                counts[c] += 1;
                for (s, &x) in sums[c * dim..(c + 1) * dim].iter_mut().zip(v.iter()) {
                    *s += f64::from(x);
                }
            }
            for c in (0..k).filter(|&c| counts[c] > 0) {
                for j in 0..dim {
                    centroids[c * dim + j] = (sums[c * dim + j] / counts[c] as f64) as f32;
                }
            }
        }
        let (mut lo, mut hi) = (vec![f32::INFINITY; dim], vec![f32::NEG_INFINITY; dim]);
        for v in &sample {
            for j in 0..dim {
                lo[j] = lo[j].min(v[j]);
                hi[j] = hi[j].max(v[j]);
            }
        }
        let step = (lo.iter().zip(&hi))
            .map(|(l, h)| ((h - l) / 255.0).max(1e-3))
            .collect();
        let mut ivf = Ivf {
            dim,
            centroids,
            lo,
            step,
            lists: vec![List::default(); k],
            trained_on: n,
        };
        let placed: Vec<(usize, Vec<u8>)> = (windows.par_iter())
            .map(|&(t, w)| {
                let v = values(&held[&t], si, w as usize);
                (nearest_centroid(&ivf.centroids, v), ivf.code(v))
            })
            .collect();
        // Each list sized to what it holds: pushed one by one, the lists kept a third of their
        // bytes as spare capacity (BENCHMARKS.md, "Sublinear window candidates").
        let mut sizes = vec![0usize; k];
        for (c, _) in &placed {
            sizes[*c] += 1;
        }
        for (l, &n) in ivf.lists.iter_mut().zip(&sizes) {
            l.takes.reserve_exact(n);
            l.at.reserve_exact(n);
            l.codes.reserve_exact(n * dim);
        }
        for (&(t, w), (c, code)) in windows.iter().zip(placed) {
            ivf.push(c, t, w, &code);
        }
        ivf
    }

    fn code(&self, v: &[f32]) -> Vec<u8> {
        (v.iter().zip(&self.lo).zip(&self.step))
            .map(|((x, l), s)| ((x - l) / s).round().clamp(0.0, 255.0) as u8)
            .collect()
    }

    fn push(&mut self, c: usize, take: TakeId, at: u32, code: &[u8]) {
        let l = &mut self.lists[c];
        l.takes.push(take);
        l.at.push(at);
        l.codes.extend_from_slice(code);
    }

    /// Take `id`'s windows (`d`, at length `si`) into their lists.
    fn add(&mut self, id: TakeId, d: &Descriptors, si: usize) {
        if 2 * d.d != self.dim {
            return;
        }
        for w in 0..d.windows.scales[si].windows(d.d) {
            let v = values(d, si, w);
            let c = nearest_centroid(&self.centroids, v);
            let code = self.code(v);
            self.push(c, id, w as u32, &code);
        }
    }

    /// Take `id`'s windows out of the lists they went into.
    fn remove(&mut self, id: TakeId, d: &Descriptors, si: usize) {
        if 2 * d.d != self.dim {
            return;
        }
        let mut lists: Vec<usize> = (0..d.windows.scales[si].windows(d.d))
            .map(|w| nearest_centroid(&self.centroids, values(d, si, w)))
            .collect();
        lists.sort_unstable();
        lists.dedup();
        let dim = self.dim;
        for c in lists {
            let l = &mut self.lists[c];
            let keep: Vec<bool> = l.takes.iter().map(|&t| t != id).collect();
            let mut i = 0;
            l.codes.retain(|_| {
                i += 1;
                keep[(i - 1) / dim]
            });
            let mut i = 0;
            l.at.retain(|_| {
                i += 1;
                keep[i - 1]
            });
            l.takes.retain(|&t| t != id);
        }
    }

    /// Squared code distance of the query (`q`, in code units) to every window of the
    /// `probe` lists nearest `qd`: each admitted take's best (distance, place).
    fn scan(
        &self,
        qd: &[f32],
        probe: usize,
        admits: &dyn Fn(TakeId) -> bool,
    ) -> HashMap<TakeId, (f32, u32)> {
        let mut order: Vec<(f32, usize)> = (self.centroids.chunks_exact(self.dim))
            .map(|c| sq_dist(c, qd))
            .zip(0..)
            .collect();
        let probe = probe.clamp(1, order.len());
        order.select_nth_unstable_by(probe - 1, |a, b| a.0.total_cmp(&b.0));
        let q: Vec<f32> = (qd.iter().zip(&self.lo).zip(&self.step))
            .map(|((x, l), s)| (x - l) / s)
            .collect();
        let w2: Vec<f32> = self.step.iter().map(|s| s * s).collect();
        let mut best: HashMap<TakeId, (f32, u32)> = HashMap::new();
        for &(_, c) in &order[..probe] {
            let l = &self.lists[c];
            for (i, code) in l.codes.chunks_exact(self.dim).enumerate() {
                let take = l.takes[i];
                if !admits(take) {
                    continue;
                }
                let mut e = 0f32;
                for ((&x, &y), &w) in q.iter().zip(code).zip(&w2) {
                    let t = x - f32::from(y);
                    e += w * t * t;
                }
                let b = best.entry(take).or_insert((f32::INFINITY, 0));
                if (e, l.at[i]) < *b {
                    *b = (e, l.at[i]);
                }
            }
        }
        best
    }

    fn windows(&self) -> usize {
        self.lists.iter().map(|l| l.takes.len()).sum()
    }

    fn bytes(&self) -> usize {
        let lists: usize = (self.lists.iter())
            .map(|l| l.codes.capacity() + l.takes.capacity() * 4 + l.at.capacity() * 4)
            .sum();
        lists + self.lists.len() * std::mem::size_of::<List>() + self.centroids.len() * 12
    }
}

impl WindowAnn {
    /// Lists over every take of `held`, at each length with at least `cfg.exact_below`
    /// windows of the takes' most common width (none: every search scans exactly).
    pub fn build(held: &Held, cfg: AnnConfig) -> WindowAnn {
        let mut ann = WindowAnn {
            cfg,
            scales: Vec::new(),
            live: vec![0; window::WINDOW_SECONDS.len()],
        };
        for d in held.values() {
            for (l, n) in ann.live.iter_mut().zip(per_scale(d)) {
                *l += n;
            }
        }
        let mut widths: HashMap<usize, usize> = HashMap::new();
        for d in held.values() {
            *widths.entry(d.d).or_default() += 1;
        }
        let d = widths.into_iter().max_by_key(|&(d, n)| (n, d)).map(|x| x.0);
        let mut takes: Vec<TakeId> = (held.iter())
            .filter(|(_, h)| Some(h.d) == d)
            .map(|(id, _)| *id)
            .collect();
        takes.sort_unstable();
        ann.scales = (0..window::WINDOW_SECONDS.len())
            .map(|si| {
                if ann.live[si] < cfg.exact_below {
                    return None;
                }
                let windows: Vec<(TakeId, u32)> = (takes.iter())
                    .flat_map(|&t| {
                        let h = &held[&t];
                        (0..h.windows.scales[si].windows(h.d)).map(move |w| (t, w as u32))
                    })
                    .collect();
                (!windows.is_empty()).then(|| Ivf::train(held, si, &windows, &cfg))
            })
            .collect();
        ann
    }

    /// The best window of each of the `m` takes nearest `query` among those `admits` keeps
    /// (by the lists' codes, the `2m` best ranked again by exact distance), as
    /// [`window::nearest`] over `held` would return them; `None` when the query's length has
    /// no lists (the caller scans exactly).
    pub fn nearest(
        &self,
        query: &Features,
        held: &Held,
        admits: impl Fn(TakeId) -> bool,
        m: usize,
    ) -> Option<Vec<Near>> {
        let (d, nq) = (query.d, query.len());
        if m == 0 || nq == 0 || d == 0 {
            return Some(Vec::new());
        }
        let rate = query.fps / f64::from(query.step.max(1));
        let si = scale_for(nq as f64 / rate.max(1e-9));
        let ivf = self.scales.get(si)?.as_ref().filter(|v| v.dim == 2 * d)?;
        let mut qd = vec![0f32; 2 * d];
        describe(&query.rows, d, &mut qd);
        let best = ivf.scan(&qd, self.cfg.probe, &|t| admits(t) && held.contains_key(&t));
        let mut by_code: Vec<(f32, TakeId, u32)> =
            best.into_iter().map(|(t, (e, w))| (e, t, w)).collect();
        by_code.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        by_code.truncate(2 * m);
        let mut near: Vec<Near> = (by_code.into_iter())
            .filter_map(|(_, take, w)| {
                let h = held.get(&take)?;
                let w = w as usize;
                Some(Near {
                    take,
                    distance: sq_dist(&qd, values(h, si, w)).sqrt(),
                    rows: h.windows.scales[si].rows(w, h.rows),
                })
            })
            .collect();
        near.sort_by(|a, b| a.distance.total_cmp(&b.distance).then(a.take.cmp(&b.take)));
        near.truncate(m);
        Some(near)
    }

    /// Take `id` (descriptors `d`) was added to the index: its windows into their lists.
    pub fn added(&mut self, id: TakeId, d: &Descriptors) {
        for (l, n) in self.live.iter_mut().zip(per_scale(d)) {
            *l += n;
        }
        for (si, ivf) in self.scales.iter_mut().enumerate() {
            if let Some(ivf) = ivf {
                ivf.add(id, d, si);
            }
        }
    }

    /// Take `id` (descriptors `d`) was removed from the index: its windows out of the lists.
    pub fn removed(&mut self, id: TakeId, d: &Descriptors) {
        for (l, n) in self.live.iter_mut().zip(per_scale(d)) {
            *l = l.saturating_sub(n);
        }
        for (si, ivf) in self.scales.iter_mut().enumerate() {
            if let Some(ivf) = ivf {
                ivf.remove(id, d, si);
            }
        }
    }

    /// Brings lists built from `built_from` up to `now` (the takes held when they are
    /// installed): takes added since go into them, takes removed since out.
    pub fn catch_up(&mut self, built_from: &Held, now: &Held) {
        for (id, d) in now.iter().filter(|(id, _)| !built_from.contains_key(id)) {
            self.added(*id, d);
        }
        for (id, d) in built_from.iter().filter(|(id, _)| !now.contains_key(id)) {
            self.removed(*id, d);
        }
    }

    /// Whether the lists should be trained again: a length without lists has reached the
    /// threshold, or one has grown [`AnnConfig::retrain_growth`]-fold since its training.
    pub fn due(&self) -> bool {
        let growth = self.cfg.retrain_growth.max(2);
        (self.live.iter().zip(&self.scales)).any(|(&n, s)| match s {
            None => n >= self.cfg.exact_below,
            Some(ivf) => n >= growth * ivf.trained_on,
        })
    }

    /// Every window in the lists: (length, take, place), sorted (tests).
    #[cfg(test)]
    pub(crate) fn entries(&self) -> Vec<(usize, TakeId, u32)> {
        let mut v: Vec<(usize, TakeId, u32)> = (self.scales.iter().enumerate())
            .filter_map(|(si, s)| Some((si, s.as_ref()?)))
            .flat_map(|(si, ivf)| {
                (ivf.lists.iter())
                    .flat_map(move |l| (l.takes.iter().zip(&l.at)).map(move |(&t, &w)| (si, t, w)))
            })
            .collect();
        v.sort_unstable();
        v
    }

    /// Counts, for reports.
    pub fn stats(&self) -> AnnStats {
        let on = || self.scales.iter().flatten();
        AnnStats {
            scales: (0..self.scales.len())
                .filter(|&s| self.scales[s].is_some())
                .collect(),
            lists: on().map(|v| v.lists.len()).sum(),
            windows: on().map(|v| v.windows()).sum(),
            bytes: self.bytes(),
        }
    }

    /// Bytes of the lists and centroids.
    pub fn bytes(&self) -> usize {
        self.scales.iter().flatten().map(|v| v.bytes()).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` takes of a smooth 4-value signal, of 6 kinds of motion, each its own phase.
    fn held(n: usize) -> Held {
        (0..n as TakeId)
            .map(|t| {
                let kind = (t % 6) as f32;
                let rows: Vec<f32> = (0..300)
                    .flat_map(|i| {
                        let x = i as f32 * 0.21 + t as f32 * 0.7;
                        [
                            80.0 * kind + (x * (1.0 + kind * 0.3)).sin() * 40.0,
                            -30.0 * kind + (x * 0.5).cos() * 25.0,
                            (x * 0.13 + kind).sin() * 60.0,
                            (x * 1.7).sin() * (10.0 + 5.0 * kind),
                        ]
                    })
                    .collect();
                let mut f = Features::from_rows(rows, 4, 15.0, 1);
                (t, Arc::new(Descriptors::take_from(&mut f)))
            })
            .collect()
    }

    /// A query: 2 s of motion of `kind` at phase `phase`.
    fn query(kind: f32, phase: f32) -> Features {
        let rows = (0..30)
            .flat_map(|i| {
                let x = i as f32 * 0.21 + phase;
                [
                    80.0 * kind + (x * (1.0 + kind * 0.3)).sin() * 40.0,
                    -30.0 * kind + (x * 0.5).cos() * 25.0,
                    (x * 0.13 + kind).sin() * 60.0,
                    (x * 1.7).sin() * (10.0 + 5.0 * kind),
                ]
            })
            .collect();
        Features::from_rows(rows, 4, 15.0, 1)
    }

    fn cfg() -> AnnConfig {
        AnnConfig {
            exact_below: 1_000,
            probe: 6,
            ..Default::default()
        }
    }

    fn exact(q: &Features, held: &Held, m: usize) -> Vec<Near> {
        window::nearest(q, held.iter().map(|(id, d)| (*id, d.as_ref())), m)
    }

    /// The lists return nearly every take the exact scan does, with the exact distances of
    /// the windows they pick, in order, and the exact nearest first.
    #[test]
    fn recall_against_the_exact_scan() {
        let h = held(240);
        let ann = WindowAnn::build(&h, cfg());
        let st = ann.stats();
        assert!(st.scales.contains(&1), "{st:?}");
        let (mut found, mut wanted) = (0, 0);
        for k in 0..12 {
            let q = query((k % 6) as f32, k as f32 * 1.3);
            let want = exact(&q, &h, 10);
            let got = ann.nearest(&q, &h, |_| true, 10).unwrap();
            assert_eq!(got.len(), 10);
            assert_eq!(got[0].take, want[0].take, "{got:?} {want:?}");
            assert!(got.windows(2).all(|w| w[0].distance <= w[1].distance));
            // A true distance of one of the take's windows: never below its best window's.
            for g in &got {
                let own: Held = [(g.take, h[&g.take].clone())].into();
                assert!(g.distance >= exact(&q, &own, 1)[0].distance - 1e-3, "{g:?}");
            }
            wanted += want.len();
            found += want
                .iter()
                .filter(|w| got.iter().any(|g| g.take == w.take))
                .count();
        }
        let recall = found as f64 / wanted as f64;
        assert!(recall >= 0.9, "recall {recall}");
        // Every list probed: the exact nearest take at its exact distance (the codes only
        // choose among the windows).
        let all = WindowAnn::build(
            &h,
            AnnConfig {
                probe: usize::MAX,
                ..cfg()
            },
        );
        let q = query(2.0, 0.4);
        let (got, want) = (
            all.nearest(&q, &h, |_| true, 10).unwrap(),
            exact(&q, &h, 10),
        );
        assert_eq!(
            (got[0].take, got[0].distance),
            (want[0].take, want[0].distance)
        );
    }

    /// A removed take is never returned, an added one is found, and the counts follow.
    #[test]
    fn deletes_and_uploads_are_honoured() {
        let mut h = held(120);
        let mut ann = WindowAnn::build(&h, cfg());
        let q = query(3.0, 3.0 * 0.7 + 0.2);
        let first = ann.nearest(&q, &h, |_| true, 5).unwrap()[0].take;
        let before = ann.stats().windows;
        let gone = h.remove(&first).unwrap();
        ann.removed(first, &gone);
        let after = ann.stats().windows;
        assert!(after < before, "{after} {before}");
        // Not returned even when the caller's map still held it.
        h.insert(first, gone.clone());
        let got = ann.nearest(&q, &h, |_| true, 20).unwrap();
        assert!(got.iter().all(|n| n.take != first), "{got:?}");
        // The same motion uploaded again under a new id: found first.
        h.remove(&first);
        h.insert(999, gone.clone());
        ann.added(999, &gone);
        assert_eq!(ann.stats().windows, before);
        let got = ann.nearest(&q, &h, |_| true, 5).unwrap();
        assert_eq!(got[0].take, 999, "{got:?}");
        // Filtered out by the caller's rule.
        let got = ann.nearest(&q, &h, |t| t != 999, 5).unwrap();
        assert!(got.iter().all(|n| n.take != 999));
    }

    /// Lists rebuilt from the same descriptors (what a load does) answer the same; lists
    /// caught up with takes added and removed since their snapshot answer as lists built on
    /// the takes now would, for the takes they return.
    #[test]
    fn rebuilt_lists_answer_the_same() {
        let h = held(150);
        let (a, b) = (WindowAnn::build(&h, cfg()), WindowAnn::build(&h, cfg()));
        for k in 0..6 {
            let q = query(k as f32, 0.3 * k as f32);
            assert_eq!(
                a.nearest(&q, &h, |_| true, 8),
                b.nearest(&q, &h, |_| true, 8)
            );
        }
        let mut now = h.clone();
        let moved = now.remove(&7).unwrap();
        now.insert(500, moved);
        let mut c = WindowAnn::build(&h, cfg());
        c.catch_up(&h, &now);
        let q = query(1.0, 7.0 * 0.7);
        let got = c.nearest(&q, &now, |_| true, 8).unwrap();
        assert!(got.iter().all(|n| n.take != 7));
        assert_eq!(got[0].take, 500, "{got:?}");
        assert_eq!(c.stats().windows, a.stats().windows);
        // Below the threshold: no lists, the caller scans exactly.
        let small = WindowAnn::build(&held(3), cfg());
        assert_eq!(small.nearest(&q, &now, |_| true, 8), None);
        assert!(!small.due());
    }
}
