//! Subsequence dynamic time warping over principal-marker trajectories (normalised poses, the
//! model's principal features): the DP kernel refinement runs ([`align_bounded`]: bounded,
//! abandoning, two text columns a step over a query stored by dimension), and the brute-force
//! baseline built on it ([`search`]: the same DP over every take, no bounds).

use crate::model::{Model, NormalisedTake};
use rayon::prelude::*;
use std::ops::Range;

/// Euclidean distance of two rows (see [`sq_dist`]).
#[cfg(test)]
#[inline]
pub(crate) fn dist(a: &[f32], b: &[f32]) -> f32 {
    sq_dist(a, b).sqrt()
}

/// Squared Euclidean distance of two rows, in 8 lanes (so the compiler vectorises the sum;
/// the order of the additions differs from a plain loop by rounding only).
#[inline]
pub(crate) fn sq_dist(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            let t = x[k] - y[k];
            lanes[k] += t * t;
        }
    }
    for (k, (x, y)) in ra.iter().zip(rb).enumerate() {
        let t = x - y;
        lanes[k] += t * t;
    }
    (lanes[0] + lanes[4]) + (lanes[1] + lanes[5]) + (lanes[2] + lanes[6]) + (lanes[3] + lanes[7])
}

/// Per-dimension `[min, max]` of rows `r` of `t`.
pub(crate) fn envelope(t: &[f32], d: usize, r: Range<usize>, lo: &mut [f32], hi: &mut [f32]) {
    lo.fill(f32::INFINITY);
    hi.fill(f32::NEG_INFINITY);
    for row in t[r.start * d..r.end * d].chunks_exact(d) {
        for k in 0..d {
            lo[k] = lo[k].min(row[k]);
            hi[k] = hi[k].max(row[k]);
        }
    }
}

/// Outcome of one bounded alignment.
pub(crate) enum Aligned {
    /// Total cost, start and end row (relative to the text).
    Match(f32, usize, usize),
    /// Stopped: no match in the text can cost less than the threshold.
    Abandoned,
}

/// Subsequence DTW of the query `qt` in `t` (rows of the query's width), Euclidean row
/// distance, each non-diagonal step's distance (the query or the text held while the other
/// advances) counted `warp` times ([`PLAIN`]: plain DTW; at least 1, or the bounds below
/// would not hold), stopped as soon as no match can cost less than the threshold or than the
/// best match so far (the baseline's [`subsequence_dtw`] is this without a threshold or
/// bounds). The bound, refreshed
/// every [`BOUND_EVERY`] columns at a column `j0` and valid for every later column `j`: a path
/// through cell `(i, j)` costs at least `acc[i]` plus, for each later query row, its distance
/// to the box spanned by text rows `j0..` (where it must align); a match starting after `j`
/// at least the sum of those over every query row (a cumulative LB_Keogh with one envelope).
/// `cells` counts DP cells.
pub(crate) fn align_bounded(
    qt: &QueryByDim,
    t: &[f32],
    warp: f32,
    threshold: f32,
    bounds: bool,
    cells: &mut u64,
) -> Aligned {
    align_in(
        &mut Scratch::default(),
        qt,
        t,
        warp,
        threshold,
        bounds,
        cells,
    )
}

/// The buffers of [`align_in`], kept between alignments of one query (a scan over many short
/// texts would otherwise spend its time allocating them).
#[derive(Default)]
pub(crate) struct Scratch {
    slo: Vec<f32>,
    shi: Vec<f32>,
    rest: Vec<f32>,
    box_col: Vec<f32>,
    col_a: Vec<f32>,
    col_b: Vec<f32>,
    prev: Column,
    a: Column,
    b: Column,
}

/// [`align_bounded`] with the buffers of `scratch`.
pub(crate) fn align_in(
    scratch: &mut Scratch,
    qt: &QueryByDim,
    t: &[f32],
    warp: f32,
    threshold: f32,
    bounds: bool,
    cells: &mut u64,
) -> Aligned {
    debug_assert!(warp >= 1.0, "the bounds need a warp weight of at least 1");
    let (nq, d) = (qt.nq, qt.d);
    let n = t.len().checked_div(d).unwrap_or(0);
    if nq == 0 || n == 0 {
        return Aligned::Abandoned;
    }
    let Scratch {
        slo,
        shi,
        rest,
        box_col,
        col_a,
        col_b,
        prev,
        a,
        b,
    } = scratch;
    let (mut prev, mut a, mut b) = (prev, a, b);
    // Suffix envelopes of the text.
    if bounds {
        refill(slo, (n + 1) * d, f32::INFINITY);
        refill(shi, (n + 1) * d, f32::NEG_INFINITY);
        for j in (0..n).rev() {
            for k in 0..d {
                let v = t[j * d + k];
                slo[j * d + k] = slo[(j + 1) * d + k].min(v);
                shi[j * d + k] = shi[(j + 1) * d + k].max(v);
            }
        }
    }
    // rest[i]: the bound of query rows i.. against the current suffix envelope.
    refill(rest, nq + 1, 0.0);
    refill(box_col, qt.padded, 0.0);
    refill(col_a, qt.padded, 0.0);
    refill(col_b, qt.padded, 0.0);
    // Columns j - 1 (`prev`), j (`a`) and j + 1 (`b`): the DP advances two columns a step.
    prev.reset(nq, f32::INFINITY);
    a.reset(nq, 0.0);
    b.reset(nq, 0.0);
    let mut best = (f32::INFINITY, 0, 0);
    let mut j = 0;
    while j < n {
        if bounds && j % BOUND_EVERY == 0 {
            let (lo, hi) = (&slo[j * d..(j + 1) * d], &shi[j * d..(j + 1) * d]);
            qt.box_dists(lo, hi, box_col);
            for i in (0..nq).rev() {
                rest[i] = rest[i + 1] + box_col[i];
            }
            // Every match from here on, through this column or starting later.
            let limit = threshold.min(best.0);
            let through = (0..nq)
                .map(|i| prev.cost[i] + rest[i + 1])
                .fold(f32::INFINITY, f32::min);
            if j > 0 && through.min(rest[0]) >= limit {
                break;
            }
        }
        // Two columns at once when both are before the next bound refresh (`BOUND_EVERY` is
        // even, so a pair never straddles one).
        let pair = j + 1 < n;
        qt.dists(&t[j * d..(j + 1) * d], col_a);
        if pair {
            qt.dists(&t[(j + 1) * d..(j + 2) * d], col_b);
            step_pair(prev, a, b, (col_a, col_b), warp, j as u32);
        } else {
            step(prev, a, col_a, warp, j as u32);
        }
        for (c, jj) in [(&a, j), (&b, j + 1)]
            .into_iter()
            .take(1 + usize::from(pair))
        {
            if c.cost[nq - 1] < best.0 {
                best = (c.cost[nq - 1], c.start[nq - 1] as usize, jj + 1);
            }
        }
        if pair {
            *cells += 2 * nq as u64;
            std::mem::swap(&mut prev, &mut b);
            j += 2;
        } else {
            *cells += nq as u64;
            std::mem::swap(&mut prev, &mut a);
            j += 1;
        }
    }
    if best.0 < threshold || !bounds {
        Aligned::Match(best.0, best.1, best.2)
    } else {
        Aligned::Abandoned
    }
}

/// `v` as `len` copies of `fill`, reusing its allocation.
fn refill(v: &mut Vec<f32>, len: usize, fill: f32) {
    v.clear();
    v.resize(len, fill);
}

/// One DP column: each query row's cumulative cost and the text row its path starts at.
#[derive(Default)]
struct Column {
    cost: Vec<f32>,
    start: Vec<u32>,
}

impl Column {
    fn reset(&mut self, nq: usize, fill: f32) {
        refill(&mut self.cost, nq, fill);
        self.start.clear();
        self.start.resize(nq, 0);
    }
}

/// A cell's cost and path start from its three predecessors: the diagonal plus the cell's
/// distance `c`, or the cheaper of the cell above and the cell to the left (ties: above) plus
/// `wc`, the distance times the warp weight; ties to the diagonal (written without branches:
/// the choice is data-dependent and mispredicts). With a weight of 1 the cost is
/// `c + min(diag, up, left)` to the bit (adding `c` keeps the order of floats); the start
/// chosen on an exact tie can differ from a DP that adds first.
#[inline(always)]
fn cell(diag: (f32, u32), up: (f32, u32), left: (f32, u32), c: f32, wc: f32) -> (f32, u32) {
    let mut held = left;
    if up.0 <= held.0 {
        held = up;
    }
    let (d, h) = (diag.0 + c, held.0 + wc);
    if d <= h {
        (d, diag.1)
    } else {
        (h, held.1)
    }
}

/// Column `j` (`cur`) from column `j - 1` (`prev`) and its distances `col`; the cell above
/// and the diagonal are carried in registers.
fn step(prev: &Column, cur: &mut Column, col: &[f32], w: f32, j: u32) {
    let nq = cur.cost.len();
    let (pc, ps) = (&prev.cost[..nq], &prev.start[..nq]);
    let (cc, cs) = (&mut cur.cost[..nq], &mut cur.start[..nq]);
    let col = &col[..nq];
    let mut up = (col[0], j);
    let mut diag = (pc[0], ps[0]);
    (cc[0], cs[0]) = up;
    for i in 1..nq {
        let left = (pc[i], ps[i]);
        up = cell(diag, up, left, col[i], w * col[i]);
        (cc[i], cs[i]) = up;
        diag = left;
    }
}

/// Columns `j` (`a`) and `j + 1` (`b`) in one pass: `b`'s row `i` waits only for `a`'s row
/// `i`, so the two dependency chains overlap in the processor (two cells per chain latency).
fn step_pair(
    prev: &Column,
    a: &mut Column,
    b: &mut Column,
    (ca, cb): (&[f32], &[f32]),
    w: f32,
    j: u32,
) {
    let nq = a.cost.len();
    let (pc, ps) = (&prev.cost[..nq], &prev.start[..nq]);
    let (ac, ast) = (&mut a.cost[..nq], &mut a.start[..nq]);
    let (bc, bs) = (&mut b.cost[..nq], &mut b.start[..nq]);
    let (ca, cb) = (&ca[..nq], &cb[..nq]);
    let mut a_up = (ca[0], j);
    let mut b_up = (cb[0], j + 1);
    let mut p_diag = (pc[0], ps[0]);
    (ac[0], ast[0]) = a_up;
    (bc[0], bs[0]) = b_up;
    for i in 1..nq {
        let p_left = (pc[i], ps[i]);
        let a_cur = cell(p_diag, a_up, p_left, ca[i], w * ca[i]);
        let b_cur = cell(a_up, b_up, a_cur, cb[i], w * cb[i]);
        (ac[i], ast[i]) = a_cur;
        (bc[i], bs[i]) = b_cur;
        (a_up, b_up, p_diag) = (a_cur, b_cur, p_left);
    }
}

/// Query rows per block of [`QueryByDim`]'s distance loops.
const LANES: usize = 8;

/// The query by dimension (`d × padded`, rows padded with zeros to a multiple of [`LANES`]), so
/// a text row's distances to every query row are computed a block of rows at a time, with the
/// block's sums in registers: the loops vectorise, and the DP is left with a min and an add
/// per cell.
pub(crate) struct QueryByDim {
    d: usize,
    nq: usize,
    padded: usize,
    rows: Vec<f32>,
    /// The processor has AVX2 (detected once per query).
    #[cfg(target_arch = "x86_64")]
    avx2: bool,
}

impl QueryByDim {
    /// `q` (`nq × d`, row-major) by dimension.
    pub(crate) fn new(q: &[f32], d: usize) -> QueryByDim {
        let nq = q.len().checked_div(d).unwrap_or(0);
        let padded = nq.div_ceil(LANES) * LANES;
        let mut rows = vec![0f32; d * padded];
        for (i, row) in q.chunks_exact(d.max(1)).take(nq).enumerate() {
            for (k, &v) in row.iter().enumerate() {
                rows[k * padded + i] = v;
            }
        }
        QueryByDim {
            d,
            nq,
            padded,
            rows,
            #[cfg(target_arch = "x86_64")]
            avx2: std::is_x86_feature_detected!("avx2"),
        }
    }

    /// Query rows with the padding: the length [`QueryByDim::dists`] writes.
    pub(crate) fn padded(&self) -> usize {
        self.padded
    }

    /// `out[i]`: the Euclidean distance of query row `i` to `row` (`out` holds `padded`).
    /// With AVX2 the same loop runs 8 lanes an instruction; each lane adds in the same order
    /// either way (no fused multiply-add), so the results are bit-identical.
    #[inline]
    pub(crate) fn dists(&self, row: &[f32], out: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is set only where the processor reports AVX2.
            unsafe { self.dists_avx2(row, out) };
            return;
        }
        self.dists_portable(row, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn dists_avx2(&self, row: &[f32], out: &mut [f32]) {
        self.dists_portable(row, out)
    }

    #[inline(always)]
    fn dists_portable(&self, row: &[f32], out: &mut [f32]) {
        for (blk, o) in out.chunks_exact_mut(LANES).enumerate() {
            let mut acc = [0f32; LANES];
            for (qk, &v) in self.rows.chunks_exact(self.padded).zip(row) {
                let q: &[f32; LANES] = qk[blk * LANES..(blk + 1) * LANES]
                    .try_into()
                    .expect("a block");
                for (a, &x) in acc.iter_mut().zip(q) {
                    let e = x - v;
                    *a += e * e;
                }
            }
            for (o, a) in o.iter_mut().zip(acc) {
                *o = a.sqrt();
            }
        }
    }

    /// Sum over query rows of the distance to the box `[lo, hi]`: a lower bound of the DTW
    /// cost of any alignment of the whole query to rows inside the box.
    pub(crate) fn box_bound(&self, lo: &[f32], hi: &[f32]) -> f32 {
        self.box_bound_with(lo, hi, &mut Vec::new())
    }

    /// [`QueryByDim::box_bound`] with a buffer kept between calls.
    pub(crate) fn box_bound_with(&self, lo: &[f32], hi: &[f32], buf: &mut Vec<f32>) -> f32 {
        refill(buf, self.padded, 0.0);
        self.box_dists(lo, hi, buf);
        buf[..self.nq].iter().sum()
    }

    /// `out[i]`: the distance of query row `i` to the box `[lo, hi]`.
    #[inline]
    fn box_dists(&self, lo: &[f32], hi: &[f32], out: &mut [f32]) {
        for (blk, o) in out.chunks_exact_mut(LANES).enumerate() {
            let mut acc = [0f32; LANES];
            for (k, (&l, &h)) in lo.iter().zip(hi).enumerate().take(self.d) {
                let at = k * self.padded + blk * LANES;
                for (a, &x) in acc.iter_mut().zip(&self.rows[at..at + LANES]) {
                    let e = (l - x).max(x - h).max(0.0);
                    *a += e * e;
                }
            }
            for (o, a) in o.iter_mut().zip(acc) {
                *o = a.sqrt();
            }
        }
    }
}

/// Columns between refreshes of [`align_bounded`]'s bound.
const BOUND_EVERY: usize = 8;

/// Values per frame of [`principal_trajectory`]: the principal features and the
/// [`MOTION_DIMS`] motion channels.
pub fn feature_dims(model: &Model) -> usize {
    model.tree.principal_features.len() + MOTION_DIMS
}

/// Motion channels after the principal features: what the pelvis-relative, heading-free pose
/// cannot show, the turn (left positive) and the root's travel in the facing frame (forward,
/// to the left), each
/// per metre the principal features move (so a take played faster or slower keeps its values:
/// a walk stays a walk at 0.8x or 1.25x, while walking forwards, sideways, back, turning left
/// and turning right differ). Measured over [`MOTION_WINDOW_S`] around each frame.
pub const MOTION_DIMS: usize = 3;
/// Seconds the motion channels are measured over (about a stride of a walk; shifted inside the
/// take at its ends so a query cut from a take sees the same values as the take).
pub const MOTION_WINDOW_S: f64 = 1.0;
/// A radian of turn weighs as much as this much root travel (mm).
pub const TURN_MM_PER_RAD: f64 = 1000.0;
/// Pose motion (mm/s) added to the measured one, so standing still (where both the travel and
/// the pose path are near zero) gives channels near zero rather than a ratio of noise.
pub const MOTION_DAMP_MM_PER_S: f64 = 200.0;
/// Rate (per second) the pose path is measured at: finer steps add the markers' noise to it.
const PATH_RATE: f64 = 30.0;

/// `frames × feature_dims` of a normalised take: per frame, the principal features (a frame
/// without root or principal markers repeats the last usable one, zeros before the first),
/// then the [`MOTION_DIMS`] motion channels (zeros where the root is missing at either end
/// of the frame's window, or the take is shorter than two frames).
pub fn principal_trajectory(model: &Model, take: &NormalisedTake) -> Vec<f32> {
    let s = model.tree.principal_features.len();
    let n = take.frames();
    let mut pose = Vec::with_capacity(n * s);
    let mut row = Vec::with_capacity(s);
    let mut last = vec![0f32; s];
    let mut first = None;
    for fr in 0..n {
        if model.classifiable(take, fr) {
            model.principal_of(take.pose(fr), &mut row);
            last.copy_from_slice(&row);
            first.get_or_insert(fr);
        }
        pose.extend_from_slice(&last);
    }
    with_motion_channels(take, pose, s, s, first.unwrap_or(n))
}

/// `pose` (`frames × s` values of `take`'s frames, the frames before `first` fillers) with the
/// [`MOTION_DIMS`] motion channels of `take` after each row, per metre of the path of the
/// rows' first `path_s` values (the principal features).
pub(crate) fn with_motion_channels(
    take: &NormalisedTake,
    pose: Vec<f32>,
    s: usize,
    path_s: usize,
    first: usize,
) -> Vec<f32> {
    let motion = motion_channels(take, &pose, s, path_s.min(s), first);
    if s == 0 {
        return motion;
    }
    let mut out = Vec::with_capacity(pose.len() + motion.len());
    for (p, m) in pose.chunks_exact(s).zip(motion.chunks_exact(MOTION_DIMS)) {
        out.extend_from_slice(p);
        out.extend_from_slice(m);
    }
    out
}

/// `frames × MOTION_DIMS`: the motion channels of `take` (see [`MOTION_DIMS`]), its principal
/// features `pose` (`frames × s`, of which the first `path_s` values of a row measure the pose's
/// path; the frames before `first` are fillers and do not count as pose motion).
fn motion_channels(
    take: &NormalisedTake,
    pose: &[f32],
    s: usize,
    path_s: usize,
    first: usize,
) -> Vec<f32> {
    let n = take.frames();
    let mut out = vec![0f32; n * MOTION_DIMS];
    if n < 2 || s == 0 || !(take.fps.is_finite() && take.fps > 0.0) {
        return out;
    }
    let half = ((take.fps * MOTION_WINDOW_S / 2.0).round() as usize).max(1);
    let sub = ((take.fps / PATH_RATE).round() as usize).max(1);
    let at = |f: usize| &pose[f * s..f * s + path_s];
    // path[i]: the pose's path length (mm) from frame 0 to frame i·sub, in steps of `sub`.
    let mut path = vec![0f64; n.div_ceil(sub)];
    for i in 1..path.len() {
        if (i - 1) * sub < first {
            path[i] = path[i - 1];
            continue;
        }
        let d2: f64 = at((i - 1) * sub)
            .iter()
            .zip(at(i * sub))
            .map(|(x, y)| f64::from(x - y).powi(2))
            .sum();
        path[i] = path[i - 1] + d2.sqrt();
    }
    for (fr, m) in out.chunks_exact_mut(MOTION_DIMS).enumerate() {
        let b = (fr.saturating_sub(half) + 2 * half).min(n - 1);
        let a = b.saturating_sub(2 * half);
        let (a, b) = (a.div_ceil(sub) * sub, b / sub * sub);
        if b <= a || !take.root_ok[a] || !take.root_ok[b] {
            continue;
        }
        let seconds = (b - a) as f64 / take.fps;
        let metres = (path[b / sub] - path[a / sub] + MOTION_DAMP_MM_PER_S * seconds) / 1000.0;
        let (ra, rb) = (&take.roots[a], &take.roots[b]);
        let mut turn = rb.heading_rad - ra.heading_rad;
        turn -= (turn / std::f64::consts::TAU).round() * std::f64::consts::TAU;
        // The heading is the angle of the left-to-right hip axis `(cos, sin)`; the body faces
        // `(-sin, cos)`. The frame's own heading, or the window start's where it has no root.
        let own = if take.root_ok[fr] {
            &take.roots[fr]
        } else {
            ra
        };
        let (sn, cs) = own.heading_rad.sin_cos();
        let dx = rb.origin_mm[0] - ra.origin_mm[0];
        let dy = rb.origin_mm[1] - ra.origin_mm[1];
        m[0] = (turn * TURN_MM_PER_RAD / metres) as f32;
        m[1] = ((-sn * dx + cs * dy) / metres) as f32;
        m[2] = ((-cs * dx - sn * dy) / metres) as f32;
    }
    out
}

/// The warp weight of plain DTW: a step that holds the query or the text costs what a
/// diagonal one does.
pub const PLAIN: f32 = 1.0;

/// Best subsequence-DTW alignment of `query` (`n_q × d`) inside `text` (`n × d`), Euclidean
/// frame distance, non-diagonal steps weighted `warp` (see [`align_bounded`]; [`PLAIN`] for
/// plain DTW): `(cost / n_q, start, end)` with the match `text[start..end)`.
pub fn subsequence_dtw(query: &[f32], text: &[f32], d: usize, warp: f32) -> (f32, usize, usize) {
    let nq = query.len() / d.max(1);
    if nq == 0 || text.len() < d.max(1) {
        return (f32::INFINITY, 0, 0);
    }
    let mut cells = 0;
    let qt = QueryByDim::new(query, d);
    match align_bounded(&qt, text, warp.max(PLAIN), f32::INFINITY, false, &mut cells) {
        Aligned::Match(c, s, e) => (c / nq as f32, s, e),
        Aligned::Abandoned => (f32::INFINITY, 0, 0),
    }
}

/// The best match in each of `texts` by [`subsequence_dtw`], ranked: `(text index, cost,
/// start, end)`, best first.
pub fn search(
    query: &[f32],
    texts: &[&[f32]],
    d: usize,
    warp: f32,
) -> Vec<(usize, f32, usize, usize)> {
    let mut out: Vec<(usize, f32, usize, usize)> = texts
        .par_iter()
        .enumerate()
        .map(|(i, t)| {
            let (c, s, e) = subsequence_dtw(query, t, d, warp);
            (i, c, s, e)
        })
        .collect();
    out.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The textbook subsequence DTW (full matrix, row-wise distances; a non-diagonal step's
    /// distance counted `w` times; ties to the diagonal, then up, then left): what
    /// [`align_bounded`] computes column by column.
    fn reference_dtw(q: &[f32], t: &[f32], d: usize, w: f32) -> (f32, usize, usize) {
        let (nq, n) = (q.len() / d, t.len() / d);
        let mut acc = vec![(0f32, 0usize); nq * n];
        let mut best = (f32::INFINITY, 0, 0);
        for j in 0..n {
            for i in 0..nq {
                let c = dist(&q[i * d..(i + 1) * d], &t[j * d..(j + 1) * d]);
                acc[i * n + j] = if i == 0 {
                    (c, j)
                } else if j == 0 {
                    (w * c + acc[(i - 1) * n].0, 0)
                } else {
                    let (diag, up, left) = (
                        acc[(i - 1) * n + j - 1],
                        acc[(i - 1) * n + j],
                        acc[i * n + j - 1],
                    );
                    let held = if up.0 <= left.0 { up } else { left };
                    if diag.0 + c <= held.0 + w * c {
                        (diag.0 + c, diag.1)
                    } else {
                        (held.0 + w * c, held.1)
                    }
                };
            }
            let last = acc[(nq - 1) * n + j];
            if last.0 < best.0 {
                best = (last.0, last.1, j + 1);
            }
        }
        best
    }

    #[test]
    fn vector_widths_give_the_same_bits() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        for d in [1, 3, 18, 24] {
            let q: Vec<f32> = (0..37 * d).map(|_| rng.gen_range(-900.0..900.0)).collect();
            let row: Vec<f32> = (0..d).map(|_| rng.gen_range(-900.0..900.0)).collect();
            let qt = QueryByDim::new(&q, d);
            let (mut a, mut b) = (vec![0f32; qt.padded], vec![0f32; qt.padded]);
            qt.dists(&row, &mut a);
            qt.dists_portable(&row, &mut b);
            assert_eq!(a, b);
            for (i, r) in q.chunks_exact(d).enumerate() {
                assert!((a[i] - dist(r, &row)).abs() <= 1e-3 * a[i].max(1.0));
            }
        }
    }

    #[test]
    fn column_kernel_agrees_with_the_textbook_dp() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        for case in 0..90 {
            let d = 1 + case % 19;
            let w = [PLAIN, 2.0, 1.37][case % 3];
            let (nq, n) = (1 + rng.gen_range(0..40), 1 + rng.gen_range(0..90));
            let q: Vec<f32> = (0..nq * d).map(|_| rng.gen_range(-50.0..50.0)).collect();
            let t: Vec<f32> = (0..n * d).map(|_| rng.gen_range(-50.0..50.0)).collect();
            let (c, s, e) = reference_dtw(&q, &t, d, w);
            let mut cells = 0;
            let Aligned::Match(c2, s2, e2) = align_bounded(
                &QueryByDim::new(&q, d),
                &t,
                w,
                f32::INFINITY,
                false,
                &mut cells,
            ) else {
                panic!("unbounded alignment abandoned");
            };
            assert!(
                (c - c2).abs() <= 1e-4 * c.max(1.0),
                "case {case}: {c} against {c2}"
            );
            assert_eq!((s, e), (s2, e2), "case {case}");
            assert_eq!(cells, (nq * n) as u64);
        }
    }

    #[test]
    fn charging_for_warping_prefers_a_take_at_the_query_speed() {
        // A ramp; a copy at its speed, 0.6 to its side; a copy at twice its speed, half a
        // row off everywhere. Plain DTW holds each row of the fast copy for two query rows at
        // no extra charge and ranks it first (0.5 a row against 0.6); charged twice for
        // holding, the fast copy costs 0.75 a row.
        let query: Vec<f32> = (0..10).flat_map(|i| [i as f32, 0.0]).collect();
        let beside: Vec<f32> = (0..10).flat_map(|i| [i as f32, 0.6]).collect();
        let fast: Vec<f32> = (0..5).flat_map(|i| [2.0 * i as f32 + 0.5, 0.0]).collect();
        let texts: [&[f32]; 2] = [&beside, &fast];
        let plain = search(&query, &texts, 2, PLAIN);
        assert_eq!(plain[0].0, 1, "{plain:?}");
        assert!((plain[0].1 - 0.5).abs() < 1e-6, "{plain:?}");
        let charged = search(&query, &texts, 2, 2.0);
        assert_eq!(charged[0].0, 0, "{charged:?}");
        assert!((charged[0].1 - 0.6).abs() < 1e-5, "{charged:?}");
        assert!((charged[1].1 - 0.75).abs() < 1e-5, "{charged:?}");
    }

    #[test]
    fn finds_a_planted_slow_copy() {
        let text: Vec<f32> = (0..200).map(|i| ((i as f32) * 0.37).sin()).collect();
        // Frames 50..80 played at half speed.
        let query: Vec<f32> = (0..60).map(|k| text[50 + k / 2]).collect();
        for w in [PLAIN, 2.0] {
            let (c, s, e) = subsequence_dtw(&query, &text, 1, w);
            assert!(c < 0.05 * w, "{c}");
            assert!((48..=52).contains(&s) && (78..=82).contains(&e), "{s} {e}");
        }
    }

    /// A synthetic take at `fps` of `seconds`: one marker whose pose cycles once a second
    /// `speed` times faster, the root travelling `forward` and `side` mm and turning `turn`
    /// radians per cycle (forward and to the left in its own facing frame; the heading is the
    /// left-to-right axis's angle, as [`crate::pose::RootDef`] measures it).
    fn gait(
        fps: f64,
        seconds: f64,
        speed: f64,
        forward: f64,
        side: f64,
        turn: f64,
    ) -> NormalisedTake {
        let n = (fps * seconds) as usize;
        let (mut x, mut y, mut h) = (0f64, 0f64, 0.3f64);
        let mut roots = Vec::with_capacity(n);
        let mut poses = Vec::with_capacity(n * 3);
        for f in 0..n {
            let phase = std::f64::consts::TAU * speed * f as f64 / fps;
            poses.extend_from_slice(&[
                (300.0 * phase.sin()) as f32,
                (200.0 * phase.cos()) as f32,
                0.0,
            ]);
            roots.push(crate::pose::RootTransform {
                origin_mm: [x, y, 900.0],
                heading_rad: h,
            });
            let per_frame = speed / fps;
            let (sn, cs) = h.sin_cos();
            x += (-sn * forward - cs * side) * per_frame;
            y += (cs * forward - sn * side) * per_frame;
            h += turn * per_frame;
        }
        NormalisedTake {
            name: "gait".into(),
            fps,
            markers: 1,
            missing: vec![false; n],
            root_ok: vec![true; n],
            poses,
            roots,
        }
    }

    fn mean_motion(take: &NormalisedTake) -> [f32; MOTION_DIMS] {
        let m = motion_channels(take, &take.poses, 3, 3, 0);
        let n = (m.len() / MOTION_DIMS) as f32;
        let mut out = [0f32; MOTION_DIMS];
        for r in m.chunks_exact(MOTION_DIMS) {
            for (o, v) in out.iter_mut().zip(r) {
                *o += v / n;
            }
        }
        out
    }

    #[test]
    fn motion_channels_tell_direction_and_turn_but_not_playback_speed() {
        let close = |a: [f32; 3], b: [f32; 3]| {
            a.iter()
                .zip(&b)
                .all(|(x, y)| (x - y).abs() <= 0.03 * x.abs().max(y.abs()).max(10.0))
        };
        // Forward, sideways to the left, turning left.
        let fwd = mean_motion(&gait(120.0, 6.0, 1.0, 700.0, 0.0, 0.0));
        assert!(
            fwd[1] > 100.0 && fwd[0].abs() < 1.0 && fwd[2].abs() < 1.0,
            "{fwd:?}"
        );
        let left = mean_motion(&gait(120.0, 6.0, 1.0, 0.0, 700.0, 0.0));
        assert!(left[2] > 100.0 && left[1].abs() < 1.0, "{left:?}");
        let right = mean_motion(&gait(120.0, 6.0, 1.0, 0.0, -700.0, 0.0));
        assert!(
            close(right, [left[0], left[1], -left[2]]),
            "{left:?} {right:?}"
        );
        let turning = mean_motion(&gait(120.0, 6.0, 1.0, 700.0, 0.0, 0.5));
        assert!(
            turning[0] > 50.0 && close([0.0, turning[1], 0.0], [0.0, fwd[1], 0.0]),
            "{turning:?}"
        );
        // The same motions played 1.25x faster, or at another frame rate, keep their values.
        for (take, base) in [
            (gait(120.0, 6.0, 1.25, 700.0, 0.0, 0.0), fwd),
            (gait(30.0, 6.0, 0.8, 700.0, 0.0, 0.0), fwd),
            (gait(120.0, 6.0, 1.25, 0.0, 700.0, 0.0), left),
            (gait(120.0, 6.0, 0.8, 700.0, 0.0, 0.5), turning),
        ] {
            let m = mean_motion(&take);
            assert!(close(m, base), "{m:?} against {base:?}");
        }
        // A frame without a root of its own, inside a window whose ends have one, measures
        // in the window start's facing frame (not the world's).
        let mut t = gait(120.0, 6.0, 1.0, 700.0, 0.0, 0.0);
        t.root_ok[300] = false;
        t.roots[300] = crate::pose::RootTransform::default();
        let m = motion_channels(&t, &t.poses, 3, 3, 0);
        let (at, next) = (&m[300 * MOTION_DIMS..][..3], &m[301 * MOTION_DIMS..][..3]);
        assert!(
            next[1] > 100.0 && (at[1] - next[1]).abs() < 0.02 * next[1] && at[2].abs() < 1.0,
            "{at:?} {next:?}"
        );
        // Filler rows before the first usable frame do not count as pose motion: the jump from
        // them to the first real pose would shrink the channels of the windows around it.
        let mut t = gait(120.0, 6.0, 1.0, 700.0, 0.0, 0.0);
        t.poses[..3 * 120].iter_mut().for_each(|v| *v = 0.0);
        let with_jump = motion_channels(&t, &t.poses, 3, 3, 0);
        let without = motion_channels(&t, &t.poses, 3, 3, 120);
        let fwd_at = |m: &[f32], f: usize| m[f * MOTION_DIMS + 1];
        assert!(fwd_at(&without, 150) > 1.05 * fwd_at(&with_jump, 150));
        assert_eq!(fwd_at(&without, 400), fwd_at(&with_jump, 400));
        // A root that is missing at a window's end leaves the channels at zero there.
        let mut t = gait(30.0, 3.0, 1.0, 700.0, 0.0, 0.0);
        t.root_ok.iter_mut().for_each(|r| *r = false);
        assert!(motion_channels(&t, &t.poses, 3, 3, 0)
            .iter()
            .all(|&v| v == 0.0));
        // Too short a take, or none, has zero channels, one row per frame.
        let one = gait(30.0, 1.0 / 30.0, 1.0, 700.0, 0.0, 0.0);
        assert_eq!(
            motion_channels(&one, &one.poses, 3, 3, 0),
            vec![0.0; MOTION_DIMS]
        );
    }
}
