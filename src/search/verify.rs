//! Verification of the filter's candidate regions, best first (issue 28, scale).
//!
//! At 25M frames a long query (100-140 symbols, a walk's repeated grams) left 5,700-6,400
//! regions, about 1M symbols, to Myers' matcher, every one verified although the search keeps
//! only the `keep` nearest clusters. Each region now carries a lower bound on the distance of
//! any match in it (`filter::Counted::bound`: the query gram positions its best pair of bins
//! holds), the regions are verified in the order of that bound, and the loop stops once `keep`
//! clusters at most `D` away are found and the next region's bound exceeds `D`. Exact: every
//! region left has only clusters farther than `D`, which the ranking's cut (`search_level`:
//! the `keep` nearest, then the ties of the `keep`-th's distance) drops anyway, so the kept
//! clusters, their order and the hits are those of verifying every region.

use super::filter::Counted;
use super::{Index, Result, SearchParams, SearchStats, Verified};
use crate::search::matcher::Pattern;
use crate::store::TakeId;

impl Index {
    /// Verifies every candidate region and reads every posting list whole, as the search did
    /// before (the same answers; for measuring the difference, `bench-search --exhaustive`).
    pub fn set_exhaustive(&self, on: bool) {
        (self.exhaustive).store(on, std::sync::atomic::Ordering::Relaxed);
    }

    pub(super) fn exhaustive(&self) -> bool {
        self.exhaustive.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The end positions within `e` of the query (`pattern`) in the regions of level `li`, one
    /// per cluster of consecutive ends (its least distance), at most a few per region when the
    /// search keeps one per take: `(distance, take, end, the take's symbols)`. Regions are
    /// taken by their bound, and those that cannot hold one of the `keep` nearest clusters
    /// are not verified (module doc).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn verify(
        &self,
        li: usize,
        counted: &Counted,
        pattern: &Pattern,
        e: u32,
        keep: usize,
        params: &SearchParams,
        stats: &mut SearchStats,
    ) -> Result<Vec<Verified>> {
        let text = |take| match params.admits(take) {
            true => self.cached(take, li),
            false => Ok(None),
        };
        let per_take = params.per_take;
        verify_regions(
            counted,
            pattern,
            e,
            keep,
            per_take,
            text,
            |c| &c.symbols,
            stats,
        )
    }
}

/// [`Index::verify`] over any texts: `text(take)` gives a take's (`None`: left out), `symbols`
/// its symbols.
#[allow(clippy::too_many_arguments)]
pub(super) fn verify_regions<T: Clone, E>(
    counted: &Counted,
    pattern: &Pattern,
    e: u32,
    keep: usize,
    per_take: usize,
    mut text: impl FnMut(TakeId) -> std::result::Result<Option<T>, E>,
    symbols: impl Fn(&T) -> &[u32],
    stats: &mut SearchStats,
) -> std::result::Result<Vec<(u32, TakeId, usize, T)>, E> {
    let mut order: Vec<usize> = (0..counted.regions.len()).collect();
    order.sort_by_key(|&r| (counted.bound(r), counted.regions[r].0));
    // Clusters found at each distance up to `e`, and the `keep`-th least distance.
    let mut at = vec![0usize; e as usize + 1];
    let mut kth: Option<u32> = None;
    let mut clusters: Vec<(usize, u32)> = Vec::new();
    let mut found = Vec::new();
    let mut checked: Option<TakeId> = None;
    for (n, &ri) in order.iter().enumerate() {
        let (take, ref range) = counted.regions[ri];
        // A region whose bound is past `e` holds no match within it (`keep` unbounded:
        // every region verified, `Index::set_exhaustive`).
        if kth.is_some_and(|d| counted.bound(ri) > d)
            || (keep < usize::MAX && counted.bound(ri) > e)
            || kth.is_some_and(|d| {
                counted.bound(ri) == d && ties_are_cut(&found, &at, d, keep, take, &mut checked)
            })
        {
            stats.regions_skipped += order.len() - n;
            break;
        }
        let Some(c) = text(take)? else {
            continue;
        };
        let s = symbols(&c);
        let r = range.start.min(s.len())..range.end.min(s.len());
        if r.is_empty() {
            continue;
        }
        stats.verified_symbols += r.len();
        let ends = pattern.ends_within(&s[r.clone()], e);
        cluster_ends(&ends, r.start, &mut clusters);
        // With a per-take limit only a take's best few clusters can be returned.
        if per_take > 0 && clusters.len() > per_take + 2 {
            clusters.sort_by_key(|&(end, d)| (d, end));
            clusters.truncate(per_take + 2);
        }
        for &(end, d) in &clusters {
            at[(d as usize).min(e as usize)] += 1;
            found.push((d, take, end, c.clone()));
        }
        if found.len() >= keep {
            let mut sum = 0;
            kth = (0..at.len())
                .find(|&d| {
                    sum += at[d];
                    sum >= keep
                })
                .map(|d| d as u32);
        }
    }
    Ok(found)
}

/// Whether every cluster of a region of bound `d` (the `keep`-th least distance found, `at`:
/// the clusters found at each distance) and take `take` or later would fall past [`cut`]'s
/// limit: the regions are taken by bound then take, so nothing nearer than `d` is left and
/// a cluster at `d` of this take or a later one sorts after every cluster at `d` of an
/// earlier take; when those and the nearer ones already fill the limit, the rest are cut.
/// (A search of a query of one or two symbols, which the filter cannot prune, verified every
/// take although its first few hundred takes fill the cut with exact matches.) Counted again
/// only when the take changes (`checked`).
fn ties_are_cut<T>(
    found: &[(u32, TakeId, usize, T)],
    at: &[usize],
    d: u32,
    keep: usize,
    take: TakeId,
    checked: &mut Option<TakeId>,
) -> bool {
    let below: usize = at[..d as usize].iter().sum();
    let limit = below.max(keep).saturating_add(keep.saturating_mul(4));
    if below + at[d as usize] < limit || *checked == Some(take) {
        return false;
    }
    *checked = Some(take);
    let earlier = found.iter().filter(|f| f.0 == d && f.1 < take).count();
    below + earlier >= limit
}

/// The clusters that can make the k best, in order: all of distance below that of the
/// `keep`-th, and of that distance a bounded number (they tie on distance; the cap only limits
/// the tie-breaking among very many).
pub(super) fn cut<T>(found: &mut Vec<(u32, TakeId, usize, T)>, keep: usize) {
    found.sort_by_key(|f| (f.0, f.1, f.2));
    if found.len() > keep {
        let boundary = found[keep - 1].0;
        let below = found.partition_point(|f| f.0 < boundary);
        let upto = found.partition_point(|f| f.0 <= boundary);
        found.truncate(upto.min(below.max(keep) + 4 * keep));
    }
}

/// One cluster per run of consecutive end positions (`ends`, relative to `offset`): its least
/// distance, the first end with it.
fn cluster_ends(ends: &[(usize, u32)], offset: usize, clusters: &mut Vec<(usize, u32)>) {
    clusters.clear();
    let mut i = 0;
    while i < ends.len() {
        let mut j = i;
        let mut best = ends[i];
        while j + 1 < ends.len() && ends[j + 1].0 == ends[j].0 + 1 {
            j += 1;
            if ends[j].1 < best.1 {
                best = ends[j];
            }
        }
        clusters.push((offset + best.0, best.1));
        i = j + 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::search::filter::Hits;
    use crate::search::matcher::semi_global_reference;
    use crate::search::testing::{mutate, postings_of, symbols};
    use proptest::prelude::*;

    /// The regions of `query` in `texts` at `e` (`None`: the filter cannot prune).
    fn counted(texts: &[Vec<u32>], query: &[u32], q: usize, e: u32) -> Option<Counted> {
        let post = postings_of(texts, q);
        let hits = Hits::collect(query, q, |g| {
            Ok::<_, ()>(post.get(g).cloned().unwrap_or_default())
        })
        .unwrap();
        hits.counted(e)
    }

    /// Verified and cut: best first with `keep`, or every region.
    fn run(
        c: &Counted,
        texts: &[Vec<u32>],
        query: &[u32],
        e: u32,
        keep: usize,
        best_first: bool,
        per_take: usize,
    ) -> (Vec<(u32, TakeId, usize)>, SearchStats) {
        let pattern = Pattern::new(query);
        let mut stats = SearchStats::default();
        let stop = if best_first { keep } else { usize::MAX };
        let text = |t: TakeId| Ok::<_, ()>(Some(std::rc::Rc::new(texts[t as usize].clone())));
        fn symbols(v: &std::rc::Rc<Vec<u32>>) -> &[u32] {
            v
        }
        let mut found =
            verify_regions(c, &pattern, e, stop, per_take, text, symbols, &mut stats).unwrap();
        cut(&mut found, keep);
        (found.into_iter().map(|f| (f.0, f.1, f.2)).collect(), stats)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        /// Best first with the stop keeps exactly the clusters verifying every region keeps
        /// (the same distances, takes, ends, in the same order), on random takes with many
        /// near copies of the query's source, for any `keep`.
        #[test]
        fn best_first_keeps_what_verifying_every_region_keeps(
            base in prop::collection::vec(symbols(6, 20..120), 1..6),
            copies in prop::collection::vec((0usize..6, prop::collection::vec((0u8..3, 0u32..1000), 0..8)), 0..40),
            pick in 0usize..6, start in 0usize..120, len in 4usize..60,
            edits in prop::collection::vec((0u8..3, 0u32..1000), 0..6),
            e in 0u32..12, q in 1usize..4, keep in 1usize..24, per_take in 0usize..3,
        ) {
            let mut texts = base.clone();
            for (b, ed) in &copies {
                let src = &base[b % base.len()];
                texts.push(mutate(src, 0, src.len(), ed));
            }
            let source = &texts[pick % texts.len()];
            let query = mutate(source, start, len, &edits);
            prop_assume!(!query.is_empty());
            let Some(c) = counted(&texts, &query, q, e) else {
                return Ok(());
            };
            let (got, _) = run(&c, &texts, &query, e, keep, true, per_take);
            let (want, _) = run(&c, &texts, &query, e, keep, false, per_take);
            prop_assert_eq!(got, want);
        }

        /// No match in a region is nearer than the region's bound (brute force over its
        /// symbols).
        #[test]
        fn a_region_holds_no_match_nearer_than_its_bound(
            texts in prop::collection::vec(symbols(5, 0..120), 1..8),
            pick in 0usize..8, start in 0usize..120, len in 1usize..50,
            edits in prop::collection::vec((0u8..3, 0u32..1000), 0..6),
            e in 0u32..10, q in 1usize..4,
        ) {
            let source = &texts[pick % texts.len()];
            let query = mutate(source, start, len, &edits);
            prop_assume!(!query.is_empty());
            let Some(c) = counted(&texts, &query, q, e) else {
                return Ok(());
            };
            for (r, (t, range)) in c.regions.iter().enumerate() {
                let text = &texts[*t as usize];
                let range = range.start.min(text.len())..range.end.min(text.len());
                let least = semi_global_reference(&query, &text[range]).into_iter().skip(1).min();
                if let Some(d) = least.filter(|&d| d <= e) {
                    prop_assert!(d >= c.bound(r), "region {r} of take {t}: {d} < bound {}", c.bound(r));
                }
            }
        }
    }

    /// A query whose source has many exact copies among takes that hold only part of it: the
    /// copies' clusters (distance 0) fill `keep`, so the partial takes' regions (bound above
    /// 0) are left unverified, and the answer is the same.
    #[test]
    fn regions_that_cannot_make_the_cut_are_not_verified() {
        let source: Vec<u32> = (0..60).map(|i| (i * 7 + i / 5) % 23).collect();
        let mut texts = vec![source.clone(); 20];
        for t in 0..30u32 {
            // The first 45 symbols of the source, then unrelated ones.
            let mut v = source[..45].to_vec();
            v.extend((0..30).map(|i| 30 + (i + t) % 9));
            texts.push(v);
        }
        let query = source[5..55].to_vec();
        let c = counted(&texts, &query, 3, 12).expect("prunes");
        let (got, stats) = run(&c, &texts, &query, 12, 10, true, 1);
        let (want, every) = run(&c, &texts, &query, 12, 10, false, 1);
        assert_eq!(got, want);
        assert!(stats.regions_skipped >= 30, "{stats:?}");
        assert!(stats.verified_symbols * 2 < every.verified_symbols);
        assert!(got.iter().all(|f| f.0 == 0 && f.1 < 20), "{got:?}");
    }

    /// A query of one symbol, which the filter cannot prune (every take whole, bound 0):
    /// exact matches in nearly every take fill the cut from the first takes, so the later
    /// takes are not verified, and the clusters kept are those of verifying every take.
    #[test]
    fn a_full_scan_stops_once_exact_matches_of_earlier_takes_fill_the_cut() {
        let texts: Vec<Vec<u32>> = (0..400u32)
            .map(|t| (0..30).map(|i| (i * 3 + t) % 11).collect())
            .collect();
        for query in [vec![4u32], vec![4, 7]] {
            let c = Counted::whole(0..texts.len() as TakeId, &query);
            for (keep, per_take) in [(40, 1), (8, 0), (40, 3)] {
                let (got, stats) = run(&c, &texts, &query, 0, keep, true, per_take);
                let (want, every) = run(&c, &texts, &query, 0, keep, false, per_take);
                assert_eq!(got, want, "{query:?} keep {keep}");
                assert!(stats.regions_skipped > 200, "{stats:?}");
                assert!(stats.verified_symbols * 2 < every.verified_symbols);
            }
        }
    }
}
