//! Refinement: the index's candidates re-ranked by dynamic time warping over feature
//! trajectories, so a search finds the same *kind* of motion (another performer, mood or
//! speed), not only the same take.
//!
//! The principal type is [`Features`]: a take's principal-marker trajectory in the model's
//! normalised frame (pelvis-relative, heading-free) with the motion channels that frame hides
//! (turn and travel per metre of pose motion, [`dtw::MOTION_DIMS`]): the features the
//! brute-force baseline of [`super::dtw`] uses, averaged over blocks of [`step_for`] frames to
//! about [`FEATURE_FPS`] rows per second. The index keeps them in memory beside the postings
//! (`rows × (principal features + 3) × 4` bytes a take: 8 principal markers at 15 rows/s are
//! 1.6 KB per second of motion, about 34 MB for the 2.5M-frame, 120 fps benchmark), with their
//! window descriptors ([`super::window`]: about 31 bytes per feature and second of motion,
//! 837 bytes for 8 markers, plus at most one window per length and take).
//!
//! The candidates come from two sources: the index's hits and, with
//! [`RefineParams::window_candidates`], the takes whose window descriptors are nearest the
//! query's (the regions the signatures miss when a query is in another style).
//!
//! [`refine`] takes candidate regions (an index hit's frames, widened to the query's length at
//! 1.25x speed plus [`RefineParams::widen`] of the query each side), bounds each from below by
//! an envelope of the region (LB_Keogh-style: every query row costs at least its distance to
//! the box the region's rows span), then runs subsequence DTW in the regions best bound first,
//! abandoning a region once every cell of a column and the bound of what is left of the region
//! both exceed the k-th best cost so far, and stopping when the next region's bound does. Over
//! the candidates it is therefore exact: the k best regions by DTW, one per take.

use super::dtw::{self, align_bounded, envelope, Aligned, QueryByDim};
use super::window::{Near, Windows};
use crate::model::{Model, NormalisedTake};
use crate::store::TakeId;
use serde::Serialize;
use std::ops::Range;
use std::time::Instant;

/// Feature rows per second the trajectories are kept at (a take at `fps` averages
/// [`step_for`] frames per row).
pub const FEATURE_FPS: f64 = 15.0;
/// Largest candidate count a refined search accepts.
pub const MAX_CANDIDATES: usize = 1000;
/// Largest time budget (ms) a refined search accepts.
pub const MAX_BUDGET_MS: f64 = 10_000.0;
/// Longest query refined, in feature rows (about 136 s at 15 rows/s).
pub const MAX_QUERY_ROWS: usize = 2048;
/// Largest DP (query rows × hit rows) a warp path is computed for.
const MAX_ALIGN_CELLS: usize = 4 << 20;
/// Warp-path pairs reported at most (the path is subsampled evenly beyond that).
pub const MAX_PATH_POINTS: usize = 64;
/// Default [`RefineParams::warp`]: a step that holds the query or the region costs 1.75 times
/// a diagonal one (see BENCHMARKS.md, "A cost that charges for warping": 2 cost planted
/// queries played 0.8-1.25x their recall, 1.5 the held-out-by-take precision).
pub const WARP: f32 = 1.75;
/// Default [`RefineParams::max_query_rows`]: a query longer than this many rows (about 4 s)
/// is aligned at a coarser rate, so a whole-take query costs what a 4 s one does (see
/// BENCHMARKS.md, "Motion channels"; the warp path stays at the full rate).
pub const MAX_FULL_RATE_ROWS: usize = 64;
/// Largest [`RefineParams::warp`] accepted.
pub const MAX_WARP: f32 = 100.0;

/// `warp` as the alignment uses it: within `[1, MAX_WARP]`, plain DTW for NaN (callers
/// validate; this keeps a NaN from a library caller from turning every cost into NaN).
fn warp_weight(warp: f32) -> f32 {
    if warp.is_nan() {
        dtw::PLAIN
    } else {
        warp.clamp(dtw::PLAIN, MAX_WARP)
    }
}

/// The warp weight of a region of `n` rows for a query of `nq` (see [`RefineParams::fit_short`]):
/// `warp` when the region is at least as long as the query, else `1 + (warp - 1) n / nq`.
fn short_warp(warp: f32, n: usize, nq: usize, fit_short: bool) -> f32 {
    if fit_short && n < nq && nq > 0 {
        dtw::PLAIN + (warp - dtw::PLAIN) * n as f32 / nq as f32
    } else {
        warp
    }
}

/// Frames averaged into one feature row at `fps` for `rows_per_second`.
pub fn step_for(fps: f64, rows_per_second: f64) -> u32 {
    if fps.is_finite() && fps > 0.0 && rows_per_second > 0.0 {
        ((fps / rows_per_second).round() as u32).max(1)
    } else {
        1
    }
}

/// `rows` (`n × d`) averaged over blocks of `factor` rows (the last block may be shorter).
fn block_means(rows: &[f32], d: usize, factor: usize) -> Vec<f32> {
    let d = d.max(1);
    let factor = factor.max(1);
    let mut out = Vec::with_capacity((rows.len() / d).div_ceil(factor) * d);
    for block in rows.chunks(factor * d) {
        let n = (block.len() / d).max(1) as f32;
        let at = out.len();
        out.resize(at + d, 0.0);
        for r in block.chunks_exact(d) {
            for (a, &b) in out[at..].iter_mut().zip(r) {
                *a += b;
            }
        }
        for a in &mut out[at..] {
            *a /= n;
        }
    }
    out
}

/// Feature rows averaged into one row of a take's sketch ([`Features::sketch`]).
pub const SKETCH_FACTOR: usize = 3;

/// A take's feature trajectory: rows of `d` values, row `r` the mean of frames
/// `r*step..(r+1)*step`.
#[derive(Debug, Clone, PartialEq)]
pub struct Features {
    /// Frames per row.
    pub step: u32,
    /// Values per row: the principal features, then the motion channels
    /// ([`dtw::feature_dims`]).
    pub d: usize,
    /// Frames of the take the rows cover.
    pub frames: u32,
    /// Frames per second of the take.
    pub fps: f64,
    /// `rows × d` block means, mm.
    pub rows: Vec<f32>,
    /// Window descriptors of the rows (see [`super::window`]), the second candidate source.
    pub windows: Windows,
}

impl Features {
    /// The features of a normalised take under the model's default feature rows
    /// ([`super::features::FeatureSpec::of`], what an [`super::Index`] holds).
    pub fn of(model: &Model, take: &NormalisedTake) -> Features {
        let spec = super::features::FeatureSpec::of(model);
        Features::from_trajectory(&spec.trajectory(model, take), spec.dims(), take.fps)
    }

    /// Block means of a `frames × d` trajectory at `fps`, [`FEATURE_FPS`] rows per second.
    pub fn from_trajectory(traj: &[f32], d: usize, fps: f64) -> Features {
        Features::from_trajectory_at(traj, d, fps, FEATURE_FPS)
    }

    /// Block means of a `frames × d` trajectory at `fps`, about `rows_per_second` rows a second.
    pub fn from_trajectory_at(traj: &[f32], d: usize, fps: f64, rows_per_second: f64) -> Features {
        let step = step_for(fps, rows_per_second);
        let frames = traj.len().checked_div(d).unwrap_or(0);
        let rows = block_means(traj, d, step as usize);
        Features {
            frames: frames as u32,
            ..Features::from_rows(rows, d, fps, step)
        }
    }

    /// Features of feature rows (`n × d`, each the mean of `step` frames at `fps`), with
    /// their window descriptors.
    pub fn from_rows(rows: Vec<f32>, d: usize, fps: f64, step: u32) -> Features {
        let n = rows.len().checked_div(d).unwrap_or(0);
        let windows = Windows::of(&rows, d, fps / f64::from(step.max(1)));
        Features {
            step,
            d,
            frames: n as u32 * step,
            fps,
            rows,
            windows,
        }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.rows.len().checked_div(self.d).unwrap_or(0)
    }

    /// No rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.rows.len() * 4 + self.windows.bytes()
    }

    /// Rows covering frames `frames` (at least one row when the take has any).
    pub fn rows_of(&self, frames: Range<u32>) -> Range<usize> {
        let n = self.len();
        let s = (frames.start / self.step) as usize;
        let e = (frames.end.div_ceil(self.step) as usize).max(s + 1);
        s.min(n)..e.min(n)
    }

    /// Frames of rows `rows`.
    pub fn frames_of(&self, rows: Range<usize>) -> Range<u32> {
        let f = |r: usize| (r as u32 * self.step).min(self.frames);
        f(rows.start)..f(rows.end)
    }

    /// The rows averaged over blocks of [`SKETCH_FACTOR`] (`ceil(rows / SKETCH_FACTOR) × d`),
    /// the third candidate source: [`sketch_nearest`] aligns the query's sketch to every
    /// take's. Made when asked for (that source is off by default), not kept.
    pub fn sketch(&self) -> Vec<f32> {
        block_means(&self.rows, self.d, SKETCH_FACTOR)
    }

    /// Every `factor` rows averaged into one (the last block may be shorter); no window
    /// descriptors (for aligning at a coarser rate, not for indexing).
    pub fn coarsened(&self, factor: usize) -> Features {
        let factor = factor.max(1);
        Features {
            step: self.step * factor as u32,
            d: self.d,
            frames: self.frames,
            fps: self.fps,
            rows: block_means(&self.rows, self.d, factor),
            windows: Windows::default(),
        }
    }

    /// The features of frames `frames` (whole rows).
    pub fn slice_frames(&self, frames: Range<u32>) -> Features {
        let r = self.rows_of(frames);
        Features {
            frames: self.frames_of(r.clone()).len() as u32,
            ..Features::from_rows(
                self.rows[r.start * self.d..r.end * self.d].to_vec(),
                self.d,
                self.fps,
                self.step,
            )
        }
    }
}

/// How refinement runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RefineParams {
    /// Index hits (candidate regions) asked for and refined at most.
    pub candidates: usize,
    /// Hits per take among the candidates.
    pub per_take: usize,
    /// A region is the hit's rows, grown to 1.25 times the query's length, plus this fraction
    /// of the query's length on each side.
    pub widen: f32,
    /// Envelope bounds and early abandoning (off: every candidate aligned in full; the same
    /// answer, for measuring what the bounds save).
    pub lower_bounds: bool,
    /// Time budget of the refine step (ms); regions past it are left unrefined.
    pub budget_ms: Option<f64>,
    /// Compute the warp path of each returned hit.
    pub align: bool,
    /// Fraction of the candidates taken from the next coarser level (takes not found at the
    /// finer one).
    pub coarse_share: f32,
    /// Takes nearest the query by window descriptors ([`super::window::nearest`]), each with its
    /// best window, added to the index's candidates (0: the index's candidates only; by
    /// default as many as the index's candidates: the two sources get equal shares).
    pub window_candidates: usize,
    /// Queries longer than this many feature rows are aligned at a coarser rate (query and
    /// regions averaged over `ceil(rows / max_query_rows)` rows), so a region's DP costs at most
    /// `max_query_rows` query rows (0: always at the full rate). Default
    /// [`MAX_FULL_RATE_ROWS`].
    pub max_query_rows: usize,
    /// Takes nearest the query by DTW of the sketches ([`sketch_nearest`]), each with its
    /// match, added to the candidates (0, the default: none). A scan of every admitted take in
    /// memory, its sketch made per query (a pass over all feature rows): for small databases.
    pub sketch_candidates: usize,

    /// What a step of the alignment that holds the query or the region while the other
    /// advances costs, as a multiple of its rows' distance (a diagonal step costs the distance
    /// once; [`dtw::PLAIN`], 1: plain DTW). Above 1 a match has to earn its time warping, so a
    /// held pose or a stretch of the region played at another speed is not a free way to cover
    /// the query's rows. At least 1 (the bounds assume it).
    pub warp: f32,
    /// Parts of the body compared alone (`(part, values of a feature row)`, from
    /// [`super::features::FeatureSpec::parts`]); empty: the whole row. The window candidates
    /// and the alignment use the union of their values; each hit reports every part's distance
    /// along its warp path.
    pub parts: Vec<(String, Vec<usize>)>,
    /// A region shorter than the query (its take is) is charged for warping only in
    /// proportion to the share of the query it can cover (`1 + (warp - 1) · rows / query
    /// rows`): such a take must hold rows for the query to pass, which says nothing about how
    /// alike the motions are (another studio's takes are often a cycle or two long).
    pub fit_short: bool,
}

impl RefineParams {
    /// The values of a feature row the parts use, ascending (empty: the whole row).
    pub fn part_values(&self) -> Vec<usize> {
        let mut v: Vec<usize> = self
            .parts
            .iter()
            .flat_map(|p| p.1.iter().copied())
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    }

    /// Rows averaged into one for a query of `rows` rows (see [`RefineParams::max_query_rows`]).
    pub fn coarsening(&self, rows: usize) -> usize {
        if self.max_query_rows == 0 {
            1
        } else {
            rows.div_ceil(self.max_query_rows).max(1)
        }
    }
}

impl Default for RefineParams {
    fn default() -> Self {
        RefineParams {
            candidates: 32,
            per_take: 1,
            widen: 2.0,
            lower_bounds: true,
            budget_ms: None,
            align: true,
            coarse_share: 0.0,
            window_candidates: 32,
            max_query_rows: MAX_FULL_RATE_ROWS,
            sketch_candidates: 0,
            warp: WARP,
            parts: Vec::new(),
            fit_short: true,
        }
    }
}

/// A region of a take to align the query in.
#[derive(Debug, Clone)]
pub struct Region<'a> {
    /// The take's id.
    pub take: TakeId,
    /// Rank of the index hit it came from.
    pub rank: usize,
    /// The take's feature trajectory.
    pub features: &'a Features,
    /// Rows of the trajectory to align in.
    pub rows: Range<usize>,
}

/// What refinement did, for one query.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RefineStats {
    /// Index hits handed to refinement, and the regions they made (overlaps merged).
    pub candidates: usize,
    /// Regions the candidates made, overlaps merged.
    pub regions: usize,
    /// Regions aligned (in part or in full).
    pub aligned: usize,
    /// Regions never aligned because their envelope bound exceeded the k-th best cost.
    pub pruned_by_bound: usize,
    /// Regions whose alignment stopped early.
    pub abandoned: usize,
    /// The takes the candidates came from (for measuring the candidate set's recall).
    #[serde(skip)]
    pub candidate_takes: Vec<TakeId>,
    /// DP cells computed, and the cells a full alignment of every region would have.
    pub cells: u64,
    /// DP cells a full alignment of every region would have computed.
    pub cells_full: u64,
    /// Candidates from the window descriptors, and the time their scan took (ms).
    pub window_candidates: usize,
    /// Time the window descriptors' scan took, ms.
    pub window_ms: f64,
    /// Candidates from the sketches ([`sketch_nearest`]).
    pub sketch_candidates: usize,
    /// Time the sketches' alignment took, ms.
    pub sketch_ms: f64,
    /// DP cells the sketches' alignment computed.
    pub sketch_cells: u64,
    /// The budget ran out before every region was settled.
    pub budget_exhausted: bool,
    /// Feature rows of the query.
    pub query_rows: usize,
    /// Time refinement took, ms.
    pub ms: f64,
}

/// One refined match: the region's take, DTW cost per query row, the rows matched.
#[derive(Debug, Clone, PartialEq)]
pub struct Refined {
    /// The region's take.
    pub take: TakeId,
    /// Rank of the index hit the region came from.
    pub rank: usize,
    /// DTW cost per query row, mm.
    pub cost: f32,
    /// Rows of the take's trajectory matched.
    pub rows: Range<usize>,
}

/// A piece of the warp path: query frames, the hit frames aligned to them, and the hit's
/// duration over the query's (seconds over seconds; above 1: the hit is slower).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Segment {
    /// First query frame of the segment.
    pub query_from: u32,
    /// Query frame after the segment's last.
    pub query_to: u32,
    /// First hit frame aligned to the segment.
    pub hit_from: u32,
    /// Hit frame after the last aligned to the segment.
    pub hit_to: u32,
    /// The hit's duration over the query's in this segment (above 1: the hit is slower).
    pub speed_ratio: f32,
}

/// How a refined hit lines up with the query.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Alignment {
    /// `[query frame, hit frame]` pairs along the warp path (at most [`MAX_PATH_POINTS`]).
    pub path: Vec<[u32; 2]>,
    /// The path cut into pieces of about a second of the query (at most 16).
    pub segments: Vec<Segment>,
    /// The hit's duration over the query's, whole match.
    pub speed_ratio: f32,
}

/// The k best per-take totals so far (ascending), for the abandoning threshold.
struct TopK {
    k: usize,
    best: Vec<(f32, TakeId)>,
}

impl TopK {
    fn threshold(&self) -> f32 {
        if self.best.len() >= self.k {
            self.best[self.k - 1].0
        } else {
            f32::INFINITY
        }
    }
    fn offer(&mut self, take: TakeId, cost: f32) {
        if let Some(p) = self.best.iter().position(|b| b.1 == take) {
            if self.best[p].0 <= cost {
                return;
            }
            self.best.remove(p);
        }
        let at = self.best.partition_point(|b| b.0 <= cost);
        self.best.insert(at, (cost, take));
        self.best.truncate(self.k.max(1) * 2);
    }
}

/// The best match of each of the `m` takes nearest `query` by subsequence DTW of the
/// sketches (rows averaged over [`SKETCH_FACTOR`], non-diagonal steps weighted `warp`), best
/// first (ties by take id), as [`Near`]s whose `distance` is the alignment's total cost and
/// whose rows are in the take's full-rate trajectory: the same cost as refinement's, at a third of its rate, over every
/// take, abandoning a take once it cannot beat the `m`-th best so far. Takes whose rows differ
/// in width from the query's are skipped. `cells` counts DP cells.
pub fn sketch_nearest<'a>(
    query: &Features,
    takes: impl IntoIterator<Item = (TakeId, &'a Features)>,
    m: usize,
    warp: f32,
    cells: &mut u64,
) -> Vec<Near> {
    let d = query.d;
    if m == 0 || query.is_empty() || d == 0 {
        return Vec::new();
    }
    let qt = QueryByDim::new(&query.sketch(), d);
    let warp = warp_weight(warp);
    // Best bound first (each take's cost is at least the query's distance to the box its
    // sketch spans), so the m-th best cost falls fast and the rest stop at their bound.
    let (mut buf, mut lo, mut hi) = (Vec::new(), vec![0f32; d], vec![0f32; d]);
    let mut order: Vec<(f32, TakeId, Vec<f32>, usize)> = takes
        .into_iter()
        .filter(|(_, f)| f.d == d && !f.is_empty())
        .map(|(take, f)| {
            let sketch = f.sketch();
            envelope(&sketch, d, 0..sketch.len() / d, &mut lo, &mut hi);
            (qt.box_bound_with(&lo, &hi, &mut buf), take, sketch, f.len())
        })
        .collect();
    let mut scratch = dtw::Scratch::default();
    order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut best: Vec<Near> = Vec::new();
    for (bound, take, sketch, rows) in order {
        let thr = if best.len() >= m {
            best[m - 1].distance
        } else {
            f32::INFINITY
        };
        if bound >= thr {
            break;
        }
        let Aligned::Match(cost, s, e) =
            dtw::align_in(&mut scratch, &qt, &sketch, warp, thr, true, cells)
        else {
            continue;
        };
        let near = Near {
            take,
            distance: cost,
            rows: (s * SKETCH_FACTOR).min(rows)..(e * SKETCH_FACTOR).min(rows),
        };
        let key = |n: &Near| (n.distance, n.take);
        if best.len() >= m && key(&near) >= key(&best[m - 1]) {
            continue;
        }
        let at = best.partition_point(|b| key(b) <= key(&near));
        best.insert(at, near);
        best.truncate(m);
    }
    best
}

/// Regions from hits: `(take, rank, features, hit rows)`, each grown to `1.25 nq` rows plus
/// `widen · nq` each side, overlapping regions of one take merged.
pub fn regions<'a>(
    hits: impl IntoIterator<Item = (TakeId, usize, &'a Features, Range<usize>)>,
    nq: usize,
    widen: f32,
) -> Vec<Region<'a>> {
    let mut out: Vec<Region<'a>> = Vec::new();
    let pad = (widen.max(0.0) * nq as f32).ceil() as usize;
    let want = (1.25 * nq as f32).ceil() as usize;
    for (take, rank, features, r) in hits {
        let n = features.len();
        if n == 0 {
            continue;
        }
        let len = r.len().max(want) + 2 * pad;
        let centre = (r.start + r.end) / 2;
        let s = centre.saturating_sub(len / 2);
        let e = (s + len).min(n);
        let s = e.saturating_sub(len);
        let rows = s..e;
        if let Some(o) = out
            .iter_mut()
            .find(|o| o.take == take && o.rows.start <= rows.end && rows.start <= o.rows.end)
        {
            o.rows = o.rows.start.min(rows.start)..o.rows.end.max(rows.end);
            o.rank = o.rank.min(rank);
        } else {
            out.push(Region {
                take,
                rank,
                features,
                rows,
            });
        }
    }
    out
}

/// The `k` best regions by DTW cost per query row (one per take), best first; see the module doc.
pub fn refine(
    query: &Features,
    regions: &[Region<'_>],
    k: usize,
    params: &RefineParams,
    stats: &mut RefineStats,
) -> Vec<Refined> {
    let t0 = Instant::now();
    let d = query.d;
    let nq = query.len();
    stats.regions = regions.len();
    stats.query_rows = nq;
    if nq == 0 || d == 0 {
        return Vec::new();
    }
    // The query by dimension once, for every region's bound and alignment.
    let qt = QueryByDim::new(&query.rows, d);
    let warp = warp_weight(params.warp);
    let mut order: Vec<(f32, usize)> = Vec::with_capacity(regions.len());
    let (mut lo, mut hi) = (vec![0f32; d], vec![0f32; d]);
    for (i, r) in regions.iter().enumerate() {
        stats.cells_full += (nq * r.rows.len()) as u64;
        let lb = if params.lower_bounds {
            envelope(&r.features.rows, d, r.rows.clone(), &mut lo, &mut hi);
            qt.box_bound(&lo, &hi)
        } else {
            0.0
        };
        order.push((lb, i));
    }
    if params.lower_bounds {
        order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    }
    let mut top = TopK {
        k: k.max(1),
        best: Vec::new(),
    };
    let mut found: Vec<Refined> = Vec::new();
    for (n_done, &(lb, i)) in order.iter().enumerate() {
        if let Some(b) = params.budget_ms {
            if n_done > 0 && t0.elapsed().as_secs_f64() * 1e3 > b {
                stats.budget_exhausted = true;
                break;
            }
        }
        let thr = top.threshold();
        if params.lower_bounds && lb >= thr {
            // Sorted by bound: none of the rest can do better either.
            stats.pruned_by_bound += order.len() - n_done;
            break;
        }
        let r = &regions[i];
        let t = &r.features.rows[r.rows.start * d..r.rows.end * d];
        stats.aligned += 1;
        // A region shorter than the query (a take shorter than it) has to hold rows for the
        // query to pass: charged in proportion to how much of the query it can cover.
        let w = short_warp(warp, r.rows.len(), nq, params.fit_short);
        match align_bounded(&qt, t, w, thr, params.lower_bounds, &mut stats.cells) {
            Aligned::Match(cost, s, e) => {
                top.offer(r.take, cost);
                found.push(Refined {
                    take: r.take,
                    rank: r.rank,
                    cost: cost / nq as f32,
                    rows: r.rows.start + s..r.rows.start + e,
                });
            }
            Aligned::Abandoned => stats.abandoned += 1,
        }
    }
    found.sort_by(|a, b| {
        a.cost
            .total_cmp(&b.cost)
            .then(a.take.cmp(&b.take))
            .then(a.rows.start.cmp(&b.rows.start))
    });
    let mut seen = std::collections::HashSet::new();
    found.retain(|f| seen.insert(f.take));
    found.truncate(k);
    stats.ms += t0.elapsed().as_secs_f64() * 1e3;
    found
}

/// The warp path of `query` against rows `rows` of `hit` (global DTW over the matched rows,
/// non-diagonal steps weighted `warp` as in [`RefineParams::warp`]), in frames, with
/// per-segment speed ratios. `None` when the DP would be too large.
pub fn align(query: &Features, hit: &Features, rows: Range<usize>, warp: f32) -> Option<Alignment> {
    let d = query.d;
    let (nq, n) = (query.len(), rows.len());
    if nq == 0 || n == 0 || nq * n > MAX_ALIGN_CELLS || hit.d != d {
        return None;
    }
    let t = &hit.rows[rows.start * d..rows.end * d];
    // Every cell's distance, a hit row at a time (the DP kernel's vectorised loop): `n × padded`.
    let qt = QueryByDim::new(&query.rows, d);
    let pad = qt.padded();
    let mut cost = vec![0f32; n * pad];
    for (row, out) in t.chunks_exact(d).zip(cost.chunks_exact_mut(pad)) {
        qt.dists(row, out);
    }
    let w = warp_weight(warp);
    let mut acc = vec![f32::INFINITY; nq * n];
    for i in 0..nq {
        for j in 0..n {
            let c = cost[j * pad + i];
            acc[i * n + j] = match (i, j) {
                (0, 0) => c,
                (0, _) => acc[j - 1] + w * c,
                (_, 0) => acc[(i - 1) * n] + w * c,
                _ => (acc[(i - 1) * n + j - 1] + c)
                    .min(acc[(i - 1) * n + j].min(acc[i * n + j - 1]) + w * c),
            };
        }
    }
    let (mut i, mut j) = (nq - 1, n - 1);
    let mut path = vec![(i, j)];
    while i > 0 || j > 0 {
        (i, j) = if i == 0 {
            (0, j - 1)
        } else if j == 0 {
            (i - 1, 0)
        } else {
            let c = cost[j * pad + i];
            let diag = acc[(i - 1) * n + j - 1] + c;
            let up = acc[(i - 1) * n + j];
            let left = acc[i * n + j - 1];
            if diag <= up.min(left) + w * c {
                (i - 1, j - 1)
            } else if up <= left {
                (i - 1, j)
            } else {
                (i, j - 1)
            }
        };
        path.push((i, j));
    }
    path.reverse();
    let qf = |r: usize| r as u32 * query.step;
    let hf = |r: usize| (rows.start + r) as u32 * hit.step;
    let secs_q = |a: usize, b: usize| (qf(b) - qf(a)) as f64 / query.fps.max(1e-9);
    let secs_h = |a: usize, b: usize| (hf(b) - hf(a)) as f64 / hit.fps.max(1e-9);
    // Segments of about a second of the query, at most 16.
    let per = (FEATURE_FPS as usize).max(nq.div_ceil(16)).max(1);
    let mut segments = Vec::new();
    let mut s = 0;
    while s < nq {
        let e = (s + per).min(nq);
        let on: Vec<usize> = path
            .iter()
            .filter(|p| p.0 >= s && p.0 < e)
            .map(|p| p.1)
            .collect();
        let (h0, h1) = (on[0], on[on.len() - 1] + 1);
        segments.push(Segment {
            query_from: qf(s),
            query_to: qf(e),
            hit_from: hf(h0),
            hit_to: hf(h1),
            speed_ratio: (secs_h(h0, h1) / secs_q(s, e).max(1e-9)) as f32,
        });
        s = e;
    }
    let every = path.len().div_ceil(MAX_PATH_POINTS).max(1);
    let mut pts: Vec<[u32; 2]> = path
        .iter()
        .step_by(every)
        .map(|&(a, b)| [qf(a), hf(b)])
        .collect();
    let last = *path.last().expect("non-empty");
    if pts.last() != Some(&[qf(last.0), hf(last.1)]) {
        pts.push([qf(last.0), hf(last.1)]);
    }
    Some(Alignment {
        path: pts,
        segments,
        speed_ratio: (secs_h(0, n) / secs_q(0, nq).max(1e-9)) as f32,
    })
}

/// The edit script turning the query's symbols into the hit's: `=` same symbol, `s`
/// substituted, `d` a query symbol the hit lacks, `i` a hit symbol the query lacks; runs of one
/// operation written with a count (`=3 s1 =2 i1`). `None` past 512 × 512 symbols.
pub fn edit_script(query: &[u32], hit: &[u32]) -> Option<String> {
    let (m, n) = (query.len(), hit.len());
    if m > 512 || n > 512 {
        return None;
    }
    let w = n + 1;
    let mut dp = vec![0u32; (m + 1) * w];
    for i in 0..=m {
        dp[i * w] = i as u32;
    }
    for (j, v) in dp[..=n].iter_mut().enumerate() {
        *v = j as u32;
    }
    for i in 1..=m {
        for j in 1..=n {
            let sub = dp[(i - 1) * w + j - 1] + u32::from(query[i - 1] != hit[j - 1]);
            dp[i * w + j] = sub.min(dp[(i - 1) * w + j] + 1).min(dp[i * w + j - 1] + 1);
        }
    }
    let (mut i, mut j) = (m, n);
    let mut ops = Vec::new();
    while i > 0 || j > 0 {
        if i > 0 && j > 0 {
            let same = query[i - 1] == hit[j - 1];
            if dp[i * w + j] == dp[(i - 1) * w + j - 1] + u32::from(!same) {
                ops.push(if same { '=' } else { 's' });
                i -= 1;
                j -= 1;
                continue;
            }
        }
        if i > 0 && dp[i * w + j] == dp[(i - 1) * w + j] + 1 {
            ops.push('d');
            i -= 1;
        } else {
            ops.push('i');
            j -= 1;
        }
    }
    ops.reverse();
    let mut out = String::new();
    let mut k = 0;
    while k < ops.len() {
        let mut e = k;
        while e < ops.len() && ops[e] == ops[k] {
            e += 1;
        }
        if !out.is_empty() {
            out.push(' ');
        }
        out.push(ops[k]);
        out.push_str(&(e - k).to_string());
        k = e;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feats(rows: Vec<f32>, d: usize) -> Features {
        Features::from_rows(rows, d, 30.0, 1)
    }

    fn wave(n: usize, phase: f32) -> Vec<f32> {
        (0..n)
            .flat_map(|i| {
                let x = i as f32 * 0.21 + phase;
                [x.sin() * 100.0, (x * 0.7).cos() * 50.0]
            })
            .collect()
    }

    #[test]
    fn bounds_and_abandoning_change_nothing() {
        let query = feats(wave(40, 1.0), 2);
        let texts: Vec<Features> = (0..30)
            .map(|k| feats(wave(120, k as f32 * 0.37), 2))
            .collect();
        let regs: Vec<Region> = texts
            .iter()
            .enumerate()
            .map(|(i, f)| Region {
                take: i as TakeId,
                rank: i,
                features: f,
                rows: 0..f.len(),
            })
            .collect();
        let mut with = RefineStats::default();
        let mut without = RefineStats::default();
        let a = refine(&query, &regs, 5, &RefineParams::default(), &mut with);
        let b = refine(
            &query,
            &regs,
            5,
            &RefineParams {
                lower_bounds: false,
                ..Default::default()
            },
            &mut without,
        );
        assert_eq!(a.len(), 5);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.take, y.take);
            assert!((x.cost - y.cost).abs() < 1e-3, "{x:?} {y:?}");
        }
        // The brute-force baseline agrees on each take's best cost.
        for x in &a {
            let t = &texts[x.take as usize];
            let (c, _, _) = dtw::subsequence_dtw(&query.rows, &t.rows, 2, WARP);
            assert!((c - x.cost).abs() < 1e-3, "{c} {}", x.cost);
        }
        assert_eq!(without.cells, without.cells_full);
        assert!(with.cells < without.cells, "{with:?}");
    }

    #[test]
    fn the_sketch_scan_keeps_the_brute_force_best() {
        let query = feats(wave(45, 0.4), 2);
        let texts: Vec<Features> = (0..40)
            .map(|k| feats(wave(30 + 7 * (k % 9), k as f32 * 0.29), 2))
            .collect();
        assert_eq!(query.sketch().len(), 15 * 2);
        let mut cells = 0;
        let got = sketch_nearest(
            &query,
            texts.iter().enumerate().map(|(i, f)| (i as TakeId, f)),
            6,
            WARP,
            &mut cells,
        );
        // Every take's sketch aligned in full, no bounds.
        let mut all: Vec<(f32, TakeId)> = texts
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let (c, _, _) = dtw::subsequence_dtw(&query.sketch(), &f.sketch(), 2, WARP);
                (c * 15.0, i as TakeId)
            })
            .collect();
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        assert_eq!(got.len(), 6);
        for (g, w) in got.iter().zip(&all) {
            assert_eq!(g.take, w.1, "{got:?} {all:?}");
            assert!(
                (g.distance - w.0).abs() <= 1e-3 * w.0.max(1.0),
                "{g:?} {w:?}"
            );
            let f = &texts[g.take as usize];
            assert!(g.rows.start < g.rows.end && g.rows.end <= f.len(), "{g:?}");
        }
        let full: usize = texts.iter().map(|f| 15 * f.sketch().len() / 2).sum();
        assert!(
            cells < full as u64,
            "the bounds saved nothing: {cells} of {full}"
        );
    }

    #[test]
    fn a_slow_copy_aligns_at_half_speed() {
        let text = feats(wave(200, 0.0), 2);
        // Rows 50..90 played at half speed.
        let q: Vec<f32> = (0..80)
            .flat_map(|k| text.rows[(50 + k / 2) * 2..(50 + k / 2) * 2 + 2].to_vec())
            .collect();
        let query = feats(q, 2);
        let regs = regions([(0 as TakeId, 0usize, &text, 60..70)], query.len(), 0.5);
        let mut st = RefineStats::default();
        let r = refine(&query, &regs, 1, &RefineParams::default(), &mut st);
        assert_eq!(r.len(), 1);
        assert!((48..=52).contains(&r[0].rows.start), "{:?}", r[0]);
        let a = align(&query, &text, r[0].rows.clone(), WARP).unwrap();
        assert!((a.speed_ratio - 0.5).abs() < 0.1, "{a:?}");
        assert!(a.segments.iter().all(|s| s.speed_ratio < 0.8), "{a:?}");
        // A NaN warp weight from a library caller aligns as plain DTW, not as all-NaN costs.
        let nan = RefineParams {
            warp: f32::NAN,
            ..RefineParams::default()
        };
        let r = refine(&query, &regs, 1, &nan, &mut st);
        assert!(r.len() == 1 && r[0].cost.is_finite(), "{r:?}");
        assert!(align(&query, &text, r[0].rows.clone(), f32::NAN).is_some());
    }

    #[test]
    fn block_means_and_row_ranges() {
        let traj: Vec<f32> = (0..10).map(|i| i as f32).collect();
        let f = Features::from_trajectory_at(&traj, 1, 120.0, 30.0);
        assert_eq!(f.step, 4);
        assert_eq!(f.rows, vec![1.5, 5.5, 8.5]);
        assert_eq!(f.rows_of(4..9), 1..3);
        assert_eq!(f.frames_of(1..3), 4..10);
        assert_eq!(f.slice_frames(0..4).rows, vec![1.5]);
    }

    #[test]
    fn coarser_rows_for_long_queries() {
        let f = Features::from_rows((0..10).map(|i| i as f32).collect(), 1, 30.0, 2);
        let c = f.coarsened(4);
        assert_eq!((c.step, c.frames, c.len()), (8, 20, 3));
        assert_eq!(c.rows, vec![1.5, 5.5, 8.5]);
        assert_eq!(c.rows_of(8..20), 1..3);
        assert_eq!(f.coarsened(1).rows, f.rows);
        let p = RefineParams {
            max_query_rows: 48,
            ..Default::default()
        };
        assert_eq!((p.coarsening(30), p.coarsening(48)), (1, 1));
        assert_eq!((p.coarsening(49), p.coarsening(150)), (2, 4));
        let full = RefineParams {
            max_query_rows: 0,
            ..Default::default()
        };
        assert_eq!(full.coarsening(1000), 1);
        let d = RefineParams::default();
        assert_eq!((d.coarsening(64), d.coarsening(65)), (1, 2));
    }

    #[test]
    fn edit_scripts() {
        assert_eq!(edit_script(&[1, 2, 3], &[1, 2, 3]).unwrap(), "=3");
        assert_eq!(edit_script(&[1, 2, 3], &[1, 9, 3]).unwrap(), "=1 s1 =1");
        assert_eq!(edit_script(&[1, 2, 3], &[1, 3]).unwrap(), "=1 d1 =1");
        assert_eq!(edit_script(&[1, 3], &[1, 2, 3]).unwrap(), "=1 i1 =1");
    }
}
