//! Window descriptors: a second candidate source for refinement, beside the n-gram index, so
//! the refine step also sees regions whose leaf sequences share little with the query's (a
//! motion in another style, by another performer) but whose poses and motion are close.
//!
//! The principal type is [`Windows`]: for each of the [`WINDOW_SECONDS`] lengths, a take's
//! feature trajectory ([`super::refine::Features`]) cut into windows of that length at half a
//! window's stride (the last window ends at the take's end; a take shorter than the length is
//! one window), each described by the per-feature mean and standard deviation of its rows. The
//! distance of two descriptors is their Euclidean distance, which is the 2-Wasserstein
//! distance of the two windows' per-feature Gaussian approximations: in millimetres like the
//! DTW cost, invariant to time warping inside the window (a slower copy has the same means
//! and spreads), and needing no weights to tune.
//!
//! [`nearest`] describes the whole query the same way, scans the windows of the length nearest
//! the query's (brute force, `windows × 2d` per query) and returns the best window of each of
//! the nearest takes; [`super::Index::search_with`] unions them with the index's candidates
//! before refinement. At scale the index asks [`super::ann`]'s inverted lists instead, which
//! scan a few percent of the windows; this scan stays the answer below their threshold.
//!
//! Memory: a window holds `2d` f32s; at `r` rows per second a length of `s` seconds has about
//! `2 / s` windows per second of motion, so the five lengths (1, 2, 4, 8, 16 s) hold about
//! `2 · (1 + 1/2 + 1/4 + 1/8 + 1/16) · 2d · 4 = 31 d` bytes per second of motion whatever the
//! row rate: 837 bytes for the 8 principal markers and 3 motion channels (`d` = 27) of the CMU
//! model, about half of the feature trajectory's own 15 × 27 × 4 = 1,620 (17.6 MB for the
//! 2.5M-frame, 120 fps benchmark's 20,973 s of motion).

use super::dtw::sq_dist as dist2;
use super::refine::Features;
use crate::store::TakeId;
use std::ops::Range;

/// Window lengths (seconds) a take's descriptors are kept at.
pub const WINDOW_SECONDS: [f64; 5] = [1.0, 2.0, 4.0, 8.0, 16.0];

/// One window length's descriptors of a take.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Scale {
    /// Window length and stride, in feature rows.
    pub len: usize,
    /// Window stride, feature rows.
    pub stride: usize,
    /// `windows × 2d` values: each window's `d` means, then its `d` standard deviations.
    pub desc: Vec<f32>,
}

impl Scale {
    /// Windows held.
    pub fn windows(&self, d: usize) -> usize {
        self.desc.len().checked_div(2 * d).unwrap_or(0)
    }

    /// Rows of window `w` of a take of `n` rows.
    pub fn rows(&self, w: usize, n: usize) -> Range<usize> {
        if n <= self.len {
            return 0..n;
        }
        let s = (w * self.stride).min(n - self.len);
        s..s + self.len
    }
}

/// A take's window descriptors, one [`Scale`] per [`WINDOW_SECONDS`] length.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Windows {
    /// One per [`WINDOW_SECONDS`] length, in its order.
    pub scales: Vec<Scale>,
}

impl Windows {
    /// The descriptors of `rows` (`n × d`) at `rows_per_second`.
    pub fn of(rows: &[f32], d: usize, rows_per_second: f64) -> Windows {
        let n = rows.len().checked_div(d).unwrap_or(0);
        if n == 0 || d == 0 {
            return Windows::default();
        }
        let scales = WINDOW_SECONDS
            .iter()
            .map(|&s| {
                let len = window_rows(s, rows_per_second);
                let stride = len.div_ceil(2).max(1);
                let count = if n <= len {
                    1
                } else {
                    (n - len).div_ceil(stride) + 1
                };
                let mut sc = Scale {
                    len,
                    stride,
                    desc: Vec::with_capacity(count * 2 * d),
                };
                for w in 0..count {
                    let r = sc.rows(w, n);
                    let at = sc.desc.len();
                    sc.desc.resize(at + 2 * d, 0.0);
                    describe(&rows[r.start * d..r.end * d], d, &mut sc.desc[at..]);
                }
                sc
            })
            .collect();
        Windows { scales }
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.scales.iter().map(|s| s.desc.len() * 4).sum()
    }
}

/// What [`nearest`] reads of a take: its rows' width and count and its window descriptors.
/// Implemented by a take's whole [`Features`] and by its [`Descriptors`] alone (what an
/// [`super::Index`] keeps of every take while the rows come and go in its cache).
pub trait Described {
    /// Values per feature row.
    fn dims(&self) -> usize;
    /// Feature rows of the take.
    fn row_count(&self) -> usize;
    /// The take's window descriptors.
    fn descriptors(&self) -> &Windows;
}

impl Described for Features {
    fn dims(&self) -> usize {
        self.d
    }
    fn row_count(&self) -> usize {
        self.len()
    }
    fn descriptors(&self) -> &Windows {
        &self.windows
    }
}

/// A take's window descriptors with what places a window in the take (rows' width, count and
/// frames per row): what stays in memory of every take (about 31 d bytes per second of motion,
/// see the module doc) while its feature rows are cached ([`super::resident`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Descriptors {
    /// Values per feature row.
    pub d: usize,
    /// Feature rows of the take.
    pub rows: usize,
    /// Frames per row.
    pub step: u32,
    /// Frames of the take the rows cover.
    pub frames: u32,
    /// The descriptors.
    pub windows: Windows,
}

impl Descriptors {
    /// The descriptors of `f`, moved out of it (`f` keeps its rows and no descriptors).
    pub fn take_from(f: &mut Features) -> Descriptors {
        Descriptors {
            d: f.d,
            rows: f.len(),
            step: f.step,
            frames: f.frames,
            windows: std::mem::take(&mut f.windows),
        }
    }

    /// Frames of rows `rows` (as [`Features::frames_of`]).
    pub fn frames_of(&self, rows: Range<usize>) -> Range<u32> {
        let f = |r: usize| (r as u32 * self.step).min(self.frames);
        f(rows.start)..f(rows.end)
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        std::mem::size_of::<Self>() + self.windows.bytes()
    }
}

impl Described for Descriptors {
    fn dims(&self) -> usize {
        self.d
    }
    fn row_count(&self) -> usize {
        self.rows
    }
    fn descriptors(&self) -> &Windows {
        &self.windows
    }
}

/// Rows of a window of `seconds` at `rows_per_second` (at least 1).
pub fn window_rows(seconds: f64, rows_per_second: f64) -> usize {
    if rows_per_second.is_finite() && rows_per_second > 0.0 {
        ((seconds * rows_per_second).round() as usize).max(1)
    } else {
        1
    }
}

/// Per-feature mean and standard deviation of `rows` (`n × d`) into `out` (`2d`).
pub fn describe(rows: &[f32], d: usize, out: &mut [f32]) {
    let n = rows.len().checked_div(d).unwrap_or(0);
    out[..2 * d].fill(0.0);
    if n == 0 {
        return;
    }
    let (mean, sd) = out[..2 * d].split_at_mut(d);
    let mut acc = vec![0f64; d];
    for r in rows.chunks_exact(d) {
        for (a, &v) in acc.iter_mut().zip(r) {
            *a += f64::from(v);
        }
    }
    let inv = 1.0 / n as f64;
    for (m, a) in mean.iter_mut().zip(&acc) {
        *m = (a * inv) as f32;
    }
    acc.fill(0.0);
    for r in rows.chunks_exact(d) {
        for ((a, &v), &m) in acc.iter_mut().zip(r).zip(mean.iter()) {
            let e = f64::from(v - m);
            *a += e * e;
        }
    }
    for (s, a) in sd.iter_mut().zip(&acc) {
        *s = (a * inv).sqrt() as f32;
    }
}

/// The index into [`WINDOW_SECONDS`] of the length nearest (by ratio) `seconds`.
pub fn scale_for(seconds: f64) -> usize {
    let s = seconds.max(1e-6);
    (0..WINDOW_SECONDS.len())
        .min_by(|&a, &b| {
            let da = (WINDOW_SECONDS[a] / s).ln().abs();
            let db = (WINDOW_SECONDS[b] / s).ln().abs();
            da.total_cmp(&db)
        })
        .unwrap_or(0)
}

/// One take's best window for a query ([`nearest`]), or its best match by DTW of the sketches
/// ([`super::refine::sketch_nearest`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Near {
    /// The take's id.
    pub take: TakeId,
    /// Descriptor distance (mm), or the sketches' alignment cost (total, not per row).
    pub distance: f32,
    /// The window's rows in the take's feature trajectory.
    pub rows: Range<usize>,
}

/// The best window of each of the `m` takes nearest `query` by descriptor distance at the
/// window length nearest the query's duration, nearest first (ties by take id). Takes whose
/// rows differ in width from the query's are skipped.
pub fn nearest<'a, D: Described + 'a>(
    query: &Features,
    takes: impl IntoIterator<Item = (TakeId, &'a D)>,
    m: usize,
) -> Vec<Near> {
    let d = query.d;
    let nq = query.len();
    if m == 0 || nq == 0 || d == 0 {
        return Vec::new();
    }
    let rate = query.fps / f64::from(query.step.max(1));
    let si = scale_for(nq as f64 / rate.max(1e-9));
    let mut qd = vec![0f32; 2 * d];
    describe(&query.rows, d, &mut qd);
    // Ascending by (squared distance, take): the m best so far.
    let mut best: Vec<Near> = Vec::new();
    for (take, f) in takes {
        if f.dims() != d {
            continue;
        }
        let Some(sc) = f.descriptors().scales.get(si) else {
            continue;
        };
        // A window can only matter below this take's best so far and the m-th take's; the
        // means' part of the distance (the first half of each descriptor) is a lower bound of
        // the whole, so most windows are dismissed without reading their spreads (the scan is
        // memory-bound at scale). The margin keeps rounding from dismissing a tie.
        let global = if best.len() >= m {
            best[m - 1].distance
        } else {
            f32::INFINITY
        };
        let mut top = (f32::INFINITY, 0usize);
        for (w, desc) in sc.desc.chunks_exact(2 * d).enumerate() {
            let bound = top.0.min(global) * (1.0 + 1e-4);
            if dist2(&qd[..d], &desc[..d]) > bound {
                continue;
            }
            let c = dist2(&qd, desc);
            if c < top.0 {
                top = (c, w);
            }
        }
        if top.0 == f32::INFINITY && !sc.desc.is_empty() {
            // Every window dismissed: the take cannot be among the m best.
            continue;
        }
        keep_best(
            &mut best,
            Near {
                take,
                distance: top.0,
                rows: sc.rows(top.1, f.row_count()),
            },
            m,
        );
    }
    for b in &mut best {
        b.distance = b.distance.sqrt();
    }
    best
}

/// [`nearest`] comparing only the values `keep` of each row (a search of some parts of the
/// body): the query's descriptor and every window's cut to those values' means and spreads.
pub fn nearest_masked<'a, D: Described + 'a>(
    query: &Features,
    takes: impl IntoIterator<Item = (TakeId, &'a D)>,
    m: usize,
    keep: &[usize],
) -> Vec<Near> {
    let d = query.d;
    let nq = query.len();
    if m == 0 || nq == 0 || d == 0 || keep.iter().any(|&k| k >= d) {
        return Vec::new();
    }
    let rate = query.fps / f64::from(query.step.max(1));
    let si = scale_for(nq as f64 / rate.max(1e-9));
    let mut full = vec![0f32; 2 * d];
    describe(&query.rows, d, &mut full);
    let cut = |desc: &[f32], out: &mut Vec<f32>| {
        out.clear();
        out.extend(keep.iter().map(|&k| desc[k]));
        out.extend(keep.iter().map(|&k| desc[d + k]));
    };
    let (mut qd, mut wd) = (Vec::new(), Vec::new());
    cut(&full, &mut qd);
    let mut best: Vec<Near> = Vec::new();
    for (take, f) in takes {
        let Some(sc) = f.descriptors().scales.get(si).filter(|_| f.dims() == d) else {
            continue;
        };
        let mut top = (f32::INFINITY, 0usize);
        for (w, desc) in sc.desc.chunks_exact(2 * d).enumerate() {
            cut(desc, &mut wd);
            let c = dist2(&qd, &wd);
            if c < top.0 {
                top = (c, w);
            }
        }
        if top.0 == f32::INFINITY {
            continue;
        }
        keep_best(
            &mut best,
            Near {
                take,
                distance: top.0,
                rows: sc.rows(top.1, f.row_count()),
            },
            m,
        );
    }
    for b in &mut best {
        b.distance = b.distance.sqrt();
    }
    best
}

/// Puts `near` into `best`, the `m` nearest so far in order of (distance, take), if it is one
/// of them.
fn keep_best(best: &mut Vec<Near>, near: Near, m: usize) {
    let key = |n: &Near| (n.distance, n.take);
    if best.len() >= m && key(&near) >= key(&best[m - 1]) {
        return;
    }
    let at = best.partition_point(|b| key(b) <= key(&near));
    best.insert(at, near);
    best.truncate(m);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feats(rows: Vec<f32>, d: usize, fps: f64) -> Features {
        Features::from_rows(rows, d, fps, 1)
    }

    /// A smooth 3-feature signal whose shape depends on `kind` and whose phase on `phase`.
    fn motion(n: usize, kind: f32, phase: f32) -> Vec<f32> {
        (0..n)
            .flat_map(|i| {
                let x = i as f32 * 0.3 + phase;
                [
                    100.0 * kind + (x * (1.0 + kind)).sin() * 40.0,
                    -50.0 * kind + (x * 0.5).cos() * 20.0 * (1.0 + kind),
                    (x * 0.2 + kind).sin() * 30.0,
                ]
            })
            .collect()
    }

    #[test]
    fn descriptors_are_means_and_spreads() {
        let mut out = vec![0f32; 4];
        describe(&[1.0, 10.0, 3.0, 10.0], 2, &mut out);
        assert_eq!(out, vec![2.0, 10.0, 1.0, 0.0]);
        // Windows of 2 rows at stride 1, the last ending at the take's end.
        let w = Windows::of(&[0.0, 2.0, 4.0, 6.0, 8.0], 1, 2.0);
        let one_s = &w.scales[0];
        assert_eq!((one_s.len, one_s.stride, one_s.windows(1)), (2, 1, 4));
        assert_eq!(one_s.rows(3, 5), 3..5);
        assert_eq!(&one_s.desc[6..8], &[7.0, 1.0]);
        // Longer than the take: one window, the whole take.
        let long = &w.scales[4];
        assert_eq!((long.windows(1), long.rows(0, 5)), (1, 0..5));
        assert_eq!(&long.desc[..], &[4.0, 8f32.sqrt()]);
        assert_eq!(
            w.bytes(),
            4 * w.scales.iter().map(|s| s.desc.len()).sum::<usize>()
        );
    }

    #[test]
    fn scales_by_ratio() {
        assert_eq!(scale_for(0.2), 0);
        assert_eq!(scale_for(1.3), 0);
        assert_eq!(scale_for(1.5), 1);
        assert_eq!(scale_for(3.0), 2);
        assert_eq!(scale_for(5.0), 2);
        assert_eq!(scale_for(100.0), 4);
    }

    /// A window cut from one take, played 1.2x slower, is found in that take first and at the
    /// place it was cut from; a take of another kind of motion ranks after the other takes of
    /// its kind.
    #[test]
    fn the_planted_window_comes_first() {
        let fps = 15.0;
        let mut takes: Vec<Features> = (0..20)
            .map(|k| feats(motion(400, (k % 4) as f32, k as f32 * 0.9), 3, fps))
            .collect();
        // Take 7's rows 200..260 (4 s) become a distinct motion, then the query cuts them.
        let odd = motion(60, 7.0, 0.0);
        let mut rows = takes[7].rows.clone();
        rows[200 * 3..260 * 3].copy_from_slice(&odd);
        takes[7] = feats(rows, 3, fps);
        let slow: Vec<f32> = (0..72)
            .flat_map(|i| {
                let r = (i as f32 / 1.2) as usize;
                odd[r * 3..r * 3 + 3].to_vec()
            })
            .collect();
        let q = feats(slow, 3, fps);
        let near = nearest(
            &q,
            takes.iter().enumerate().map(|(i, f)| (i as TakeId, f)),
            5,
        );
        assert_eq!(near.len(), 5);
        assert_eq!(near[0].take, 7, "{near:?}");
        assert!(
            near[0].rows.start >= 180 && near[0].rows.end <= 280,
            "{near:?}"
        );
        assert!(near.windows(2).all(|w| w[0].distance <= w[1].distance));
        // A query of kind 2 motion: the kind-2 takes (2, 6, 10, 14, 18) first.
        let q = feats(motion(60, 2.0, 0.4), 3, fps);
        let near = nearest(
            &q,
            takes.iter().enumerate().map(|(i, f)| (i as TakeId, f)),
            5,
        );
        let mut got: Vec<TakeId> = near.iter().map(|n| n.take).collect();
        got.sort_unstable();
        assert_eq!(got, vec![2, 6, 10, 14, 18], "{near:?}");
    }

    /// The scan agrees with a sort of every window's distance.
    #[test]
    fn nearest_is_exact_over_the_windows() {
        let fps = 15.0;
        let takes: Vec<Features> = (0..30)
            .map(|k| feats(motion(100 + 7 * k, (k % 5) as f32 * 0.3, k as f32), 3, fps))
            .collect();
        let q = feats(motion(30, 0.5, 2.0), 3, fps);
        let near = nearest(
            &q,
            takes.iter().enumerate().map(|(i, f)| (i as TakeId, f)),
            7,
        );
        let si = scale_for(2.0);
        let mut qd = vec![0f32; 6];
        describe(&q.rows, 3, &mut qd);
        let mut all: Vec<(f32, TakeId)> = takes
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let c = f.windows.scales[si]
                    .desc
                    .chunks_exact(6)
                    .map(|w| dist2(&qd, w))
                    .fold(f32::INFINITY, f32::min);
                (c.sqrt(), i as TakeId)
            })
            .collect();
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let want: Vec<TakeId> = all.iter().take(7).map(|a| a.1).collect();
        let got: Vec<TakeId> = near.iter().map(|n| n.take).collect();
        assert_eq!(got, want);
        // The means-first dismissal changes no distance either.
        for (n, a) in near.iter().zip(&all) {
            assert_eq!(n.distance, a.0);
        }
    }

    /// In a refined search, the window candidates reach a take the index's candidates miss:
    /// the query's signatures come from one take (so the single index candidate is that take)
    /// and its features from a slowed window of another, which only the windows find.
    #[test]
    fn window_candidates_reach_what_the_signatures_miss() {
        use crate::model::{self, artifact, NoProgress, TrainConfig, TrainingSet};
        use crate::search::refine::RefineParams;
        use crate::search::{Index, SearchParams};
        use crate::store::Store;
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample/c3d");
        let files = crate::formats::collect_inputs(&[dir]).unwrap();
        let takes: Vec<_> = files
            .iter()
            .map(|p| crate::formats::load(p).unwrap())
            .collect();
        let labels = model::default_marker_set(&takes);
        let set = TrainingSet::build(&takes, &labels).unwrap();
        let (m, _) = model::train(&set, &TrainConfig::default(), &NoProgress).unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let store = Store::open(tmp.path(), true).unwrap();
        let index = Index::bind(store, &artifact::to_bytes(&m), None).unwrap();
        let ids: Vec<TakeId> = takes
            .iter()
            .map(|t| index.add_take(t, &t.name, None).unwrap())
            .collect();
        index.preload().unwrap();
        let window = |t: &crate::take::Take, r: Range<usize>| {
            let p = t.points();
            crate::take::Take {
                name: format!("{}[{:?}]", t.name, r),
                fps: t.fps,
                labels: t.labels.clone(),
                positions_mm: t.positions_mm[r.start * p * 3..r.end * p * 3].to_vec(),
                missing: t.missing[r.start * p..r.end * p].to_vec(),
            }
        };
        let (a, b) = (0, 1);
        // Played at 0.8x: every fourth frame twice.
        let w = window(&takes[a], 100..340);
        let p = w.points();
        let mut slow = w.clone();
        slow.positions_mm.clear();
        slow.missing.clear();
        for f in 0..w.frames() {
            for _ in 0..1 + usize::from(f % 4 == 3) {
                slow.positions_mm
                    .extend_from_slice(&w.positions_mm[f * p * 3..(f + 1) * p * 3]);
                slow.missing
                    .extend_from_slice(&w.missing[f * p..(f + 1) * p]);
            }
        }
        let features = index.query_of_take(&slow, None).unwrap().features;
        let other = index
            .query_of_take(&window(&takes[b], 100..340), None)
            .unwrap();
        let sigs = index.signatures(&other.leaves);
        let params = |w: usize| SearchParams {
            k: 1,
            refine: Some(RefineParams {
                candidates: 1,
                window_candidates: w,
                ..Default::default()
            }),
            ..Default::default()
        };
        let without = index
            .search_with(&sigs, Some(&features), &params(0))
            .unwrap();
        assert_eq!(without.hits[0].take, ids[b], "{:?}", without.hits);
        let with = index
            .search_with(&sigs, Some(&features), &params(1))
            .unwrap();
        let top = &with.hits[0];
        assert_eq!(top.take, ids[a], "{:?}", with.hits);
        assert!(top.frames.start < 140 && top.frames.end > 300, "{top:?}");
        assert!(top.dtw_cost.unwrap() < without.hits[0].dtw_cost.unwrap());
        let st = with.stats.refine.unwrap();
        assert_eq!(st.window_candidates, 1);
        assert!(st.candidate_takes.contains(&ids[a]) && st.candidate_takes.contains(&ids[b]));
        // Excluded, the take is not a window candidate either.
        let ex = SearchParams {
            exclude: vec![ids[a]],
            ..params(1)
        };
        let res = index.search_with(&sigs, Some(&features), &ex).unwrap();
        assert!(res.hits.iter().all(|h| h.take != ids[a]), "{:?}", res.hits);
    }
}
