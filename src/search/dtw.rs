//! The brute-force baseline: subsequence dynamic time warping over principal-marker
//! trajectories (normalised poses, the model's principal features), every take scanned.

use crate::model::{Model, NormalisedTake};
use rayon::prelude::*;

/// `frames × principal features` of a normalised take; a frame without root or principal
/// markers repeats the last usable one (zeros before the first).
pub fn principal_trajectory(model: &Model, take: &NormalisedTake) -> Vec<f32> {
    let s = model.tree.principal_features.len();
    let mut out = Vec::with_capacity(take.frames() * s);
    let mut row = Vec::with_capacity(s);
    let mut last = vec![0f32; s];
    for fr in 0..take.frames() {
        let usable = model.classifiable(take, fr);
        if usable {
            model.principal_of(take.pose(fr), &mut row);
            last.copy_from_slice(&row);
        }
        out.extend_from_slice(&last);
    }
    out
}

/// Best subsequence-DTW alignment of `query` (`n_q × d`) inside `text` (`n × d`), Euclidean
/// frame distance: `(cost / n_q, start, end)` with the match `text[start..end)`.
pub fn subsequence_dtw(query: &[f32], text: &[f32], d: usize) -> (f32, usize, usize) {
    let nq = query.len() / d;
    let n = text.len() / d;
    if nq == 0 || n == 0 {
        return (f32::INFINITY, 0, 0);
    }
    let mut prev = vec![f32::INFINITY; nq];
    let mut cur = vec![0f32; nq];
    let mut prev_start = vec![0usize; nq];
    let mut cur_start = vec![0usize; nq];
    let mut cost = vec![0f32; nq];
    let mut best = (f32::INFINITY, 0, 0);
    for j in 0..n {
        let t = &text[j * d..(j + 1) * d];
        for (i, c) in cost.iter_mut().enumerate() {
            let qrow = &query[i * d..(i + 1) * d];
            let mut s = 0f32;
            for (a, b) in qrow.iter().zip(t) {
                s += (a - b) * (a - b);
            }
            *c = s.sqrt();
        }
        // Row 0: a fresh start at any text position is never worse than continuing.
        cur[0] = cost[0];
        cur_start[0] = j;
        for i in 1..nq {
            let diag = prev[i - 1];
            let up = cur[i - 1];
            let left = prev[i];
            let (m, st) = if diag <= up && diag <= left {
                (diag, prev_start[i - 1])
            } else if up <= left {
                (up, cur_start[i - 1])
            } else {
                (left, prev_start[i])
            };
            cur[i] = cost[i] + m;
            cur_start[i] = st;
        }
        if cur[nq - 1] < best.0 {
            best = (cur[nq - 1], cur_start[nq - 1], j + 1);
        }
        std::mem::swap(&mut prev, &mut cur);
        std::mem::swap(&mut prev_start, &mut cur_start);
    }
    (best.0 / nq as f32, best.1, best.2)
}

/// The best match in each of `texts`, ranked: `(text index, cost, start, end)`, best first.
pub fn search(query: &[f32], texts: &[&[f32]], d: usize) -> Vec<(usize, f32, usize, usize)> {
    let mut out: Vec<(usize, f32, usize, usize)> = texts
        .par_iter()
        .enumerate()
        .map(|(i, t)| {
            let (c, s, e) = subsequence_dtw(query, t, d);
            (i, c, s, e)
        })
        .collect();
    out.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_a_planted_slow_copy() {
        let text: Vec<f32> = (0..200).map(|i| ((i as f32) * 0.37).sin()).collect();
        // Frames 50..80 played at half speed.
        let query: Vec<f32> = (0..60).map(|k| text[50 + k / 2]).collect();
        let (c, s, e) = subsequence_dtw(&query, &text, 1);
        assert!(c < 0.05, "{c}");
        assert!((48..=52).contains(&s) && (78..=82).contains(&e), "{s} {e}");
    }
}
