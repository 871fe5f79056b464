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
    let nq = query.len() / d.max(1);
    if nq == 0 || text.len() < d.max(1) {
        return (f32::INFINITY, 0, 0);
    }
    let mut cells = 0;
    match super::refine::align_bounded(query, text, d, f32::INFINITY, false, &mut cells) {
        super::refine::Aligned::Match(c, s, e) => (c / nq as f32, s, e),
        super::refine::Aligned::Abandoned => (f32::INFINITY, 0, 0),
    }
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
