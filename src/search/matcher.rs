//! Approximate substring matching of a query signature in a take's signature: semi-global edit
//! distance (free start and end in the text), by Myers' bit-parallel algorithm in Hyyrö's
//! multi-word form, with a plain dynamic-programming reference, the start of a match, and a
//! weighted variant whose substitution cost comes from the distance between cluster means.
//!
//! Symbols are `u32`; [`GAP`] matches nothing, itself included.

use crate::signature::GAP;
use std::collections::HashMap;

/// Reference: `out[j]` (for `j` in `0..=t.len()`) is the least edit distance between `p` and a
/// substring of `t` ending at `j`.
#[cfg(test)]
pub fn semi_global_reference(p: &[u32], t: &[u32]) -> Vec<u32> {
    let m = p.len();
    let mut col: Vec<u32> = (0..=m as u32).collect();
    let mut out = Vec::with_capacity(t.len() + 1);
    out.push(m as u32);
    for &c in t {
        let mut diag = col[0];
        col[0] = 0;
        for i in 1..=m {
            let sub = diag + u32::from(p[i - 1] != c || c == GAP);
            let v = sub.min(col[i] + 1).min(col[i - 1] + 1);
            diag = col[i];
            col[i] = v;
        }
        out.push(col[m]);
    }
    out
}

/// Plain edit distance (global), for tests.
#[cfg(test)]
pub fn edit_distance(a: &[u32], b: &[u32]) -> u32 {
    let mut col: Vec<u32> = (0..=a.len() as u32).collect();
    for (j, &c) in b.iter().enumerate() {
        let mut diag = col[0];
        col[0] = j as u32 + 1;
        for i in 1..=a.len() {
            let sub = diag + u32::from(a[i - 1] != c || c == GAP);
            let v = sub.min(col[i] + 1).min(col[i - 1] + 1);
            diag = col[i];
            col[i] = v;
        }
    }
    col[a.len()]
}

/// A query preprocessed for Myers' algorithm: one bit-vector per distinct symbol and block.
pub struct Pattern {
    m: usize,
    blocks: usize,
    /// `peq[s * blocks + b]`: bits of block `b` where the pattern holds symbol `s`, for every
    /// `s` up to the largest symbol of the pattern (a dense table: no hashing per text symbol).
    peq: Vec<u64>,
    zero: Vec<u64>,
}

impl Pattern {
    pub fn new(p: &[u32]) -> Pattern {
        let m = p.len();
        let blocks = m.div_ceil(64).max(1);
        let top = p
            .iter()
            .filter(|&&s| s != GAP)
            .max()
            .map_or(0, |&s| s as usize + 1);
        let mut peq = vec![0u64; top * blocks];
        for (i, &s) in p.iter().enumerate() {
            if s == GAP {
                continue;
            }
            peq[s as usize * blocks + i / 64] |= 1u64 << (i % 64);
        }
        Pattern {
            m,
            blocks,
            peq,
            zero: vec![0; blocks],
        }
    }

    /// `out[j]` as the reference DP's: the least edit distance of the pattern against a
    /// substring of `t` ending at `j`, for `j` in `0..=t.len()`.
    pub fn scores(&self, t: &[u32]) -> Vec<u32> {
        let mut out = Vec::with_capacity(t.len() + 1);
        out.push(self.m as u32);
        self.scan(t, |_, d| out.push(d));
        out
    }

    /// End positions `j` (1-based: the match is `t[..j]`'s suffix) with distance `<= k`.
    pub fn ends_within(&self, t: &[u32], k: u32) -> Vec<(usize, u32)> {
        let mut out = Vec::new();
        self.scan(t, |j, d| {
            if d <= k {
                out.push((j, d))
            }
        });
        out
    }

    /// Calls `f(j, D[j])` for `j` in `1..=t.len()`.
    fn scan(&self, t: &[u32], f: impl FnMut(usize, u32)) {
        self.scan_iter(t.iter().copied(), false, f)
    }

    /// Calls `f(j, D[j])` for each text symbol `j` (1-based) of `t`: with `anchored` false the
    /// text start is free (`D[0][j] = 0`, semi-global), with it true the match must begin at the
    /// text's first symbol (`D[0][j] = j`, the global distance to each prefix of the text: the
    /// top block's horizontal carry-in is +1 in every column, Hyyrö's formulation).
    fn scan_iter(
        &self,
        t: impl IntoIterator<Item = u32>,
        anchored: bool,
        mut f: impl FnMut(usize, u32),
    ) {
        if self.m == 0 {
            for (j, _) in t.into_iter().enumerate() {
                f(j + 1, if anchored { j as u32 + 1 } else { 0 });
            }
            return;
        }
        let b = self.blocks;
        let last_bit = (self.m - 1) % 64;
        let mut pv = vec![!0u64; b];
        let mut mv = vec![0u64; b];
        let mut score = self.m as i64;
        let top = i32::from(anchored);
        for (j, c) in t.into_iter().enumerate() {
            let at = c as usize * b;
            let eqs = self.peq.get(at..at + b).unwrap_or(&self.zero);
            let mut hin: i32 = top;
            for blk in 0..b {
                let (p, mm, eq) = (pv[blk], mv[blk], eqs[blk]);
                let hin_neg = u64::from(hin < 0);
                let xv = eq | mm;
                let eq = eq | hin_neg;
                let xh = ((eq & p).wrapping_add(p) ^ p) | eq;
                let mut ph = mm | !(xh | p);
                let mut mh = p & xh;
                if blk == b - 1 {
                    score += ((ph >> last_bit) & 1) as i64 - ((mh >> last_bit) & 1) as i64;
                }
                let hout = ((ph >> 63) & 1) as i32 - ((mh >> 63) & 1) as i32;
                ph <<= 1;
                mh <<= 1;
                mh |= hin_neg;
                ph |= u64::from(hin > 0);
                pv[blk] = mh | !(xv | ph);
                mv[blk] = ph & xv;
                hin = hout;
            }
            f(j + 1, score as u32);
        }
    }
}

/// Finds where matches of one query start ([`Starts::best_start`]): the query reversed and
/// preprocessed once for Myers' algorithm, so a start costs `⌈m/64⌉` words per text symbol
/// scanned instead of `m` DP cells.
pub struct Starts {
    reversed: Pattern,
}

impl Starts {
    /// Preprocesses `p`.
    pub fn new(p: &[u32]) -> Starts {
        let r: Vec<u32> = p.iter().rev().copied().collect();
        Starts {
            reversed: Pattern::new(&r),
        }
    }

    /// The start `s` of a best match of the query ending at `end` in `t`: the `s` minimising
    /// `ed(p, t[s..end])` over `s >= end - 2m - 1`, ties going to the length closest to
    /// `p.len()` (the same answer as [`best_start`]). `ed(p, t[end-r..end])` is the anchored
    /// distance of the reversed query to the reversed text's prefix of length `r`.
    pub fn best_start(&self, t: &[u32], end: usize) -> (usize, u32) {
        let m = self.reversed.m;
        let mut best = (end, m as u32);
        let lo = end.saturating_sub(2 * m + 1);
        self.reversed
            .scan_iter(t[lo..end].iter().rev().copied(), true, |r, d| {
                let closer = (r as i64 - m as i64).abs() < ((end - best.0) as i64 - m as i64).abs();
                if d < best.1 || (d == best.1 && closer) {
                    best = (end - r, d);
                }
            });
        best
    }
}

/// Reference for [`Starts::best_start`] (a plain DP): the start `s` of a best match of `p`
/// ending at `end` in `t`: the `s` minimising
/// `ed(p, t[s..end])`, ties going to the length closest to `p.len()`. Returns `(s, distance)`.
#[cfg(test)]
pub fn best_start(p: &[u32], t: &[u32], end: usize) -> (usize, u32) {
    let m = p.len();
    // Reverse DP anchored at `end`: col[i] = ed(p[m-i..], t[end-r..end]) for growing r.
    let mut col: Vec<u32> = (0..=m as u32).collect();
    let mut best = (end, col[m]);
    let lo = end.saturating_sub(2 * m + 1);
    for r in 1..=end - lo {
        let c = t[end - r];
        let mut diag = col[0];
        col[0] = r as u32;
        for i in 1..=m {
            let sub = diag + u32::from(p[m - i] != c || c == GAP);
            let v = sub.min(col[i] + 1).min(col[i - 1] + 1);
            diag = col[i];
            col[i] = v;
        }
        let s = end - r;
        let closer = (r as i64 - m as i64).abs() < ((end - best.0) as i64 - m as i64).abs();
        if col[m] < best.1 || (col[m] == best.1 && closer) {
            best = (s, col[m]);
        }
    }
    best
}

/// Substitution costs in `[0, 1]` between symbols, from the distance between their cluster
/// means: `min(1, rms / scale_mm)` where `rms` is the RMS per-marker distance (mm).
pub struct SubstitutionCost {
    means: HashMap<u32, Vec<f32>>,
    scale_mm: f32,
    markers: f32,
}

impl SubstitutionCost {
    pub fn new(means: HashMap<u32, Vec<f32>>, scale_mm: f32) -> Self {
        let markers = means.values().next().map_or(1, |v| v.len() / 3).max(1) as f32;
        SubstitutionCost {
            means,
            scale_mm,
            markers,
        }
    }

    pub fn cost(&self, a: u32, b: u32) -> f32 {
        if a == b && a != GAP {
            return 0.0;
        }
        match (self.means.get(&a), self.means.get(&b)) {
            (Some(x), Some(y)) => {
                let d2: f32 = x.iter().zip(y).map(|(u, v)| (u - v) * (u - v)).sum();
                ((d2 / self.markers).sqrt() / self.scale_mm).min(1.0)
            }
            _ => 1.0,
        }
    }
}

/// Least weighted semi-global cost of `p` in `t` (insertions and deletions cost 1,
/// substitutions `cost(a, b)`), with the end position of the best match; `memo` holds, per
/// text symbol, its substitution costs against `p`'s symbols: reuse it across calls with the
/// same `p`.
pub fn weighted_semi_global_memo(
    p: &[u32],
    t: &[u32],
    cost: &SubstitutionCost,
    memo: &mut HashMap<u32, Vec<f32>>,
) -> (f32, usize) {
    let m = p.len();
    let mut col: Vec<f32> = (0..=m).map(|i| i as f32).collect();
    let mut best = (col[m], 0);
    for (j, &c) in t.iter().enumerate() {
        let row = memo
            .entry(c)
            .or_insert_with(|| p.iter().map(|&a| cost.cost(a, c)).collect());
        let mut diag = col[0];
        col[0] = 0.0;
        for i in 1..=m {
            let sub = diag + row[i - 1];
            let v = sub.min(col[i] + 1.0).min(col[i - 1] + 1.0);
            diag = col[i];
            col[i] = v;
        }
        if col[m] < best.0 {
            best = (col[m], j + 1);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::search::testing::symbols;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        /// Myers' bit-parallel scores equal the reference DP's at every end position, across
        /// block boundaries, and the start found for an end has the same distance.
        #[test]
        fn matcher_agrees_with_reference(
            p in symbols(5, 1..150),
            t in symbols(5, 0..300),
        ) {
            prop_assume!(!p.is_empty());
            let reference = semi_global_reference(&p, &t);
            prop_assert_eq!(Pattern::new(&p).scores(&t), reference.clone());
            let starts = Starts::new(&p);
            for (j, &d) in reference.iter().enumerate().skip(1).step_by(7) {
                let (s, ds) = best_start(&p, &t, j);
                prop_assert_eq!(ds, d);
                prop_assert_eq!(edit_distance(&p, &t[s..j]), d);
                prop_assert_eq!(starts.best_start(&t, j), (s, ds));
            }
        }
    }

    #[test]
    fn myers_matches_reference_on_small_cases() {
        let p = [1, 2, 3, 4];
        let t = [9, 1, 2, 9, 3, 4, 1, 2, 3, 4, 7];
        assert_eq!(Pattern::new(&p).scores(&t), semi_global_reference(&p, &t));
        assert_eq!(*semi_global_reference(&p, &t).iter().min().unwrap(), 0);
    }

    #[test]
    fn long_patterns_span_blocks() {
        let p: Vec<u32> = (0..150).map(|i| i % 7).collect();
        let mut t: Vec<u32> = (0..400).map(|i| (i * 3) % 11).collect();
        t.splice(100..100, p.iter().copied().filter(|&x| x != 3));
        assert_eq!(Pattern::new(&p).scores(&t), semi_global_reference(&p, &t));
    }

    #[test]
    fn start_of_a_match() {
        let p = [1, 2, 3];
        let t = [5, 5, 1, 2, 3, 5];
        assert_eq!(best_start(&p, &t, 5), (2, 0));
        assert_eq!(Starts::new(&p).best_start(&t, 5), (2, 0));
        // An empty query starts where it ends.
        assert_eq!(Starts::new(&[]).best_start(&t, 4), (4, 0));
        assert_eq!(best_start(&[], &t, 4), (4, 0));
    }
}
