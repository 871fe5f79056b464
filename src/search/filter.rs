//! The q-gram count filter: which regions of which takes can hold a substring within edit
//! distance `e` of the query.
//!
//! The lemma. Let `S = T[a..b)` be a substring with `ed(Q, S) <= e`, `|Q| = m`. Each edit
//! touches at most `q` of the `m - q + 1` q-grams of `Q`, so at least
//! `t = m - q + 1 - q·e` of them survive: they occur in `S` exactly, aligned to a position `j`
//! with `j - i` (`i` their position in `Q`) in `[a - e, a + e]`, because an alignment with at most
//! `e` edits shifts by at most `e`. A q-gram of `Q` that holds a [`GAP`] is never indexed, so it
//! is counted as lost too: `t` drops by their number.
//!
//! The filter. Every posting `(take, j)` of a q-gram at query position `i` is a hit on diagonal
//! `j - i`. Diagonals are binned by `B = 2e + 1`; the band `[a - e, a + e]` has width `B`, so it
//! lies in two adjacent bins `k, k + 1` and their counts add up to at least `t`. A take region
//! is verified when some pair of adjacent bins holds `t` hits; the region of bins `k, k+1` is
//! `T[kB .. (k+2)B + m + e)`, which holds every `S` whose band starts in bin `k`. Hits are
//! counted with multiplicity (a query q-gram occurring twice counts twice), which can only
//! raise counts: the filter keeps every true match. When `t <= 0` the filter cannot exclude
//! anything and returns `None`: every take must be verified.

use crate::signature::GAP;
use crate::store::TakeId;
use std::collections::HashMap;
use std::ops::Range;

/// Candidate regions: a take and a range of its signature's symbols.
pub type Regions = Vec<(TakeId, Range<usize>)>;

/// The count threshold, or `None` when the filter cannot prune.
pub fn threshold(query: &[u32], q: usize, e: u32) -> Option<usize> {
    let m = query.len();
    if q == 0 || m < q {
        return None;
    }
    let grams = m - q + 1;
    let lost = query.windows(q).filter(|g| g.contains(&GAP)).count();
    let t = grams as i64 - (q as i64) * e as i64 - lost as i64;
    (t > 0).then_some(t as usize)
}

/// Distinct q-grams of `query` that carry no gap, each with the positions it starts at.
pub fn query_grams(query: &[u32], q: usize) -> Vec<(&[u32], Vec<u32>)> {
    let mut by: HashMap<&[u32], Vec<u32>> = HashMap::new();
    for (i, g) in query.windows(q.max(1)).enumerate() {
        if !g.contains(&GAP) {
            by.entry(g).or_default().push(i as u32);
        }
    }
    let mut v: Vec<_> = by.into_iter().collect();
    v.sort();
    v
}

/// Candidate regions (symbol ranges, not yet clipped to the take's length) per take, sorted
/// and merged. `postings(gram)` gives `(take, position)` pairs.
#[cfg(test)]
pub fn candidates<E>(
    query: &[u32],
    q: usize,
    e: u32,
    postings: impl FnMut(&[u32]) -> Result<Vec<(TakeId, u32)>, E>,
) -> Result<Option<Regions>, E> {
    if threshold(query, q, e).is_none() {
        return Ok(None);
    }
    let hits = Hits::collect(query, q, postings)?;
    Ok(hits.regions(e))
}

/// The q-gram hits of one query, `(take, diagonal)` sorted, collected once and binned for
/// any `e`.
pub struct Hits {
    query: Vec<u32>,
    q: usize,
    hits: Vec<(TakeId, i64)>,
    pub postings: usize,
}

impl Hits {
    /// The hits of `query`'s q-grams, `postings(gram)` giving `(take, position)` pairs.
    #[cfg(test)]
    pub fn collect<E>(
        query: &[u32],
        q: usize,
        mut postings: impl FnMut(&[u32]) -> Result<Vec<(TakeId, u32)>, E>,
    ) -> Result<Hits, E> {
        Hits::collect_with(query, q, |g, sink| {
            for (take, j) in postings(g)? {
                sink(take, j);
            }
            Ok(())
        })
    }

    /// As [`Hits::collect`], with `postings(gram, sink)` calling `sink(take, position)` for
    /// each posting (no list to allocate).
    pub fn collect_with<E>(
        query: &[u32],
        q: usize,
        mut postings: impl FnMut(&[u32], &mut dyn FnMut(TakeId, u32)) -> Result<(), E>,
    ) -> Result<Hits, E> {
        let mut hits = Vec::new();
        let mut n = 0;
        if query.len() >= q && q > 0 {
            for (g, positions) in query_grams(query, q) {
                postings(g, &mut |take, j| {
                    n += 1;
                    for &i in &positions {
                        hits.push((take, j as i64 - i as i64));
                    }
                })?;
            }
        }
        hits.sort_unstable();
        Ok(Hits {
            query: query.to_vec(),
            q,
            hits,
            postings: n,
        })
    }

    /// Candidate regions for distance `e`, or `None` when the filter cannot prune.
    pub fn regions(&self, e: u32) -> Option<Regions> {
        let t = threshold(&self.query, self.q, e)? as u32;
        let m = self.query.len() as i64;
        let b = 2 * e as i64 + 1;
        let mut out: Vec<(TakeId, Range<usize>)> = Vec::new();
        let mut i = 0;
        let mut bins: Vec<(i64, u32)> = Vec::new();
        while i < self.hits.len() {
            let take = self.hits[i].0;
            bins.clear();
            while i < self.hits.len() && self.hits[i].0 == take {
                let bin = self.hits[i].1.div_euclid(b);
                match bins.last_mut() {
                    Some((k, c)) if *k == bin => *c += 1,
                    _ => bins.push((bin, 1)),
                }
                i += 1;
            }
            // Pairs (k-1, k) and (k, k+1) of adjacent bins; regions come out in order.
            let mut cur: Option<Range<i64>> = None;
            for (x, &(k, c)) in bins.iter().enumerate() {
                let before = (x > 0 && bins[x - 1].0 == k - 1).then(|| bins[x - 1].1);
                let after = bins.get(x + 1).filter(|n| n.0 == k + 1).map(|n| n.1);
                for (lower, total) in [
                    (k - 1, before.unwrap_or(0) + c),
                    (k, c + after.unwrap_or(0)),
                ] {
                    if total < t {
                        continue;
                    }
                    let r = lower * b..lower * b + 2 * b + m + e as i64;
                    cur = match cur {
                        Some(c) if r.start <= c.end => Some(c.start..c.end.max(r.end)),
                        Some(c) => {
                            out.push((take, c.start.max(0) as usize..c.end.max(0) as usize));
                            Some(r)
                        }
                        None => Some(r),
                    };
                }
            }
            if let Some(c) = cur {
                out.push((take, c.start.max(0) as usize..c.end.max(0) as usize));
            }
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::search::matcher::semi_global_reference;
    use crate::search::testing::{mutate, postings_of, symbols};
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        /// Every end position of every substring within `e` (brute force over every take) is
        /// inside a candidate region, and verifying the region finds it at the same distance.
        #[test]
        fn filter_keeps_every_match_within_e(
            texts in prop::collection::vec(symbols(7, 0..120), 1..6),
            pick in 0usize..6, start in 0usize..120, len in 1usize..40,
            edits in prop::collection::vec((0u8..3, 0u32..1000), 0..5),
            e in 0u32..5, q in 1usize..5,
        ) {
            let source = &texts[pick % texts.len()];
            let query = mutate(source, start, len, &edits);
            prop_assume!(!query.is_empty());
            let post = postings_of(&texts, q);
            let regions = candidates(&query, q, e, |g| {
                Ok::<_, ()>(post.get(g).cloned().unwrap_or_default())
            }).unwrap();
            let Some(regions) = regions else {
                // Threshold not positive: the caller verifies everything.
                prop_assert!(threshold(&query, q, e).is_none());
                return Ok(());
            };
            for (t, text) in texts.iter().enumerate() {
                let full = semi_global_reference(&query, text);
                for (j, &d) in full.iter().enumerate().skip(1) {
                    if d > e {
                        continue;
                    }
                    let found = regions.iter().any(|(rt, r)| {
                        let r = r.start.min(text.len())..r.end.min(text.len());
                        *rt == t as u32 && r.start < j && j <= r.end
                            && semi_global_reference(&query, &text[r.start..j]).last() == Some(&d)
                    });
                    prop_assert!(found, "take {t} end {j} distance {d} missed; regions {regions:?}");
                }
            }
        }
    }
}
