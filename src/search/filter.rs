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

/// The gap symbols of `query`: a lower bound on the edit distance of any of its matches.
pub fn gaps(query: &[u32]) -> u32 {
    query.iter().filter(|&&s| s == GAP).count() as u32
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
    hits: Vec<Hit>,
    pub postings: usize,
}

/// One q-gram hit: `(take, diagonal, the query's gram position)`.
type Hit = (TakeId, i64, u32);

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
                        hits.push((take, j as i64 - i as i64, i));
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
    #[cfg(test)]
    pub fn regions(&self, e: u32) -> Option<Regions> {
        self.counted(e).map(|c| c.regions)
    }

    /// The query's symbols.
    pub fn query(&self) -> &[u32] {
        &self.query
    }

    /// [`Hits::regions`] with each region's gram positions ([`Counted`]).
    pub fn counted(&self, e: u32) -> Option<Counted> {
        let t = threshold(&self.query, self.q, e)? as u32;
        Some(bin_regions(&self.hits, &self.query, self.q, e, t))
    }
}

/// Candidate regions and, for each, the most distinct gram positions of the query that one
/// pair of its adjacent bins holds: a lower bound on the distance of any match found in it
/// ([`Counted::bound`]), so the verification can take the regions best first and stop.
pub struct Counted {
    pub regions: Regions,
    pub positions: Vec<u32>,
    /// The query's gram positions without a gap (`m - q + 1` less those lost to gaps).
    usable: u32,
    q: u32,
    /// The query's gap symbols: a gap matches nothing, so each costs an edit.
    floor: u32,
}

impl Counted {
    /// The least edit distance a match in region `r` can have. A match at distance `d` keeps
    /// at least `usable - q·d` of the query's gram positions, each hit on a diagonal of the
    /// match's band, which lies in one pair of the region's bins (module doc; a match within
    /// `e` is inside the region of its band's pair, and merged regions are disjoint), so
    /// `d >= (usable - positions) / q`. Distinct positions, not hits: a repeated gram of a
    /// cyclic motion hits many diagonals and would make the count (and the bound) useless.
    /// Each of the query's gap symbols costs an edit too (a gap equals nothing, see
    /// `matcher`), so the bound is at least their number.
    pub fn bound(&self, r: usize) -> u32 {
        (self.usable.saturating_sub(self.positions[r]))
            .div_ceil(self.q)
            .max(self.floor)
    }

    /// Every take whole (a full scan: no bound but the query's gaps, `floor`).
    pub fn whole(ids: impl IntoIterator<Item = TakeId>, query: &[u32]) -> Counted {
        let regions: Regions = ids.into_iter().map(|id| (id, 0..usize::MAX)).collect();
        Counted {
            positions: vec![0; regions.len()],
            regions,
            usable: 0,
            q: 1,
            floor: gaps(query),
        }
    }
}

/// The regions of sorted hits where two adjacent bins of `2e + 1` diagonals hold at least
/// `t` hits, in order, each with the most distinct query gram positions a qualifying pair of
/// its bins holds.
fn bin_regions(hits: &[Hit], query: &[u32], q: usize, e: u32, t: u32) -> Counted {
    let mut out = Counted::empty(query, q);
    let mut seen = vec![0u64; query.len().div_ceil(64).max(1)];
    let mut bins: Vec<(i64, u32, usize)> = Vec::new();
    let mut i = 0;
    while i < hits.len() {
        let take = hits[i].0;
        let from = i;
        while i < hits.len() && hits[i].0 == take {
            i += 1;
        }
        bin_take(
            &hits[from..i],
            query.len(),
            e,
            t,
            (&mut bins, &mut seen),
            &mut out,
        );
    }
    out
}

/// [`bin_regions`] for one take's hits (sorted), pushed to `out`; `scratch`: the bins'
/// buffer and a cleared bitset over the query's positions.
fn bin_take(
    hits: &[Hit],
    m: usize,
    e: u32,
    t: u32,
    (bins, seen): (&mut Vec<(i64, u32, usize)>, &mut [u64]),
    out: &mut Counted,
) {
    let Some(&(take, _, _)) = hits.first() else {
        return;
    };
    let b = 2 * e as i64 + 1;
    // (bin, hits, the bin's first hit)
    bins.clear();
    for (i, h) in hits.iter().enumerate() {
        let bin = h.1.div_euclid(b);
        match bins.last_mut() {
            Some((k, c, _)) if *k == bin => *c += 1,
            _ => bins.push((bin, 1, i)),
        }
    }
    let bin_end = |x: usize| bins.get(x + 1).map_or(hits.len(), |n| n.2);
    let mut cur = Merging::new(take, m, e, b);
    // Pairs (k-1, k) and (k, k+1) of adjacent bins; regions come out in order.
    for (x, &(k, c, _)) in bins.iter().enumerate() {
        let before = (x > 0 && bins[x - 1].0 == k - 1).then(|| bins[x - 1].1);
        let after = bins.get(x + 1).filter(|n| n.0 == k + 1).map(|n| n.1);
        // Each pair with the first and last of its bins present.
        let (lo, hi) = (
            x - usize::from(before.is_some()),
            x + usize::from(after.is_some()),
        );
        for (lower, total, span) in [
            (k - 1, before.unwrap_or(0) + c, lo..x),
            (k, c + after.unwrap_or(0), x..hi),
        ] {
            if total < t {
                continue;
            }
            let distinct = distinct_positions(&hits[bins[span.start].2..bin_end(span.end)], seen);
            cur.pair(lower, distinct, out);
        }
    }
    cur.finish(out);
}

/// The region of a qualifying pair of bins (lower bin `lower`), merged with the region before
/// it when they overlap.
struct Merging {
    take: TakeId,
    m: i64,
    e: i64,
    b: i64,
    cur: Option<(Range<i64>, u32)>,
}

impl Merging {
    fn new(take: TakeId, m: usize, e: u32, b: i64) -> Merging {
        Merging {
            take,
            m: m as i64,
            e: e as i64,
            b,
            cur: None,
        }
    }

    fn pair(&mut self, lower: i64, distinct: u32, out: &mut Counted) {
        let r = lower * self.b..lower * self.b + 2 * self.b + self.m + self.e;
        self.cur = match self.cur.take() {
            Some((c, p)) if r.start <= c.end => Some((c.start..c.end.max(r.end), p.max(distinct))),
            Some((c, p)) => {
                out.push(self.take, c, p);
                Some((r, distinct))
            }
            None => Some((r, distinct)),
        };
    }

    fn finish(self, out: &mut Counted) {
        if let Some((c, p)) = self.cur {
            out.push(self.take, c, p);
        }
    }
}

impl Counted {
    fn empty(query: &[u32], q: usize) -> Counted {
        Counted {
            regions: Vec::new(),
            positions: Vec::new(),
            usable: query.windows(q).filter(|g| !g.contains(&GAP)).count() as u32,
            q: q as u32,
            floor: gaps(query),
        }
    }

    fn push(&mut self, take: TakeId, r: Range<i64>, positions: u32) {
        (self.regions).push((take, r.start.max(0) as usize..r.end.max(0) as usize));
        self.positions.push(positions);
    }
}

/// The distinct query positions among `hits` (`seen`: a cleared bitset over them, left
/// cleared).
fn distinct_positions(hits: &[Hit], seen: &mut [u64]) -> u32 {
    let mut n = 0;
    for h in hits {
        let (w, bit) = (h.2 as usize / 64, 1u64 << (h.2 % 64));
        n += u32::from(seen[w] & bit == 0);
        seen[w] |= bit;
    }
    for h in hits {
        seen[h.2 as usize / 64] = 0;
    }
    n
}

/// One posting list: `(take, position)` pairs sorted.
pub type List = [(TakeId, u32)];

/// The q-gram hits of one query over posting lists held in memory, read rarest list first
/// (issue 28, scale: at 25M frames, collecting and sorting every posting of the query's
/// grams was most of a search's candidate step; the lists of common grams run to hundreds
/// of thousands of postings).
///
/// Why it is exact. A substring within `e` keeps at least `t` of the query's `N` gram
/// positions without a gap (`t = N - q·e`, see the module doc), so it has a hit among any
/// `N - t + 1 = q·e + 1` of them. The rarest grams covering that many positions are read
/// whole; only the takes they name can hold a match within `e`, and for those takes every
/// gram's postings are gathered (a galloping search in each sorted list), so their regions
/// are exactly those of [`Hits::regions`]; the other takes' regions (passing by repeated
/// grams alone) hold no end within `e`. When those takes would cost more than reading every
/// list, every list is read ([`Hits`]), once.
pub struct Lists<'a> {
    query: Vec<u32>,
    q: usize,
    /// Each distinct gram's list and its positions in the query, shortest list first.
    grams: Vec<(&'a List, Vec<u32>)>,
    all: std::cell::OnceCell<All>,
    /// Postings read (the counts of lists read whole, and of the takes' ranges gathered).
    pub postings: std::cell::Cell<usize>,
    /// [`GALLOP_COST`] (tests set others, to take each way).
    gallop_cost: usize,
}

impl<'a> Lists<'a> {
    /// The query's grams and their lists (`list(gram)`: `None` when no take has it).
    pub fn new(query: &[u32], q: usize, list: impl Fn(&[u32]) -> Option<&'a List>) -> Lists<'a> {
        let mut grams: Vec<(&'a List, Vec<u32>)> = if query.len() >= q && q > 0 {
            (query_grams(query, q).into_iter())
                .map(|(g, pos)| (list(g).unwrap_or(&[]), pos))
                .collect()
        } else {
            Vec::new()
        };
        grams.sort_by_key(|(l, pos)| (l.len(), pos[0]));
        Lists {
            query: query.to_vec(),
            q,
            grams,
            all: Default::default(),
            postings: Default::default(),
            gallop_cost: GALLOP_COST,
        }
    }

    /// Every posting of every gram, read once: grouped by take ([`ByTake`]), or as
    /// [`Hits`] where the takes' ids are too sparse for that.
    fn all(&self) -> &All {
        self.all.get_or_init(|| {
            let n = self.grams.iter().map(|(l, _)| l.len()).sum();
            self.postings.set(self.postings.get() + n);
            if let Some(g) = ByTake::of(&self.grams) {
                return All::ByTake(g);
            }
            let h = merge_by_take(&self.grams);
            All::Hits(Hits {
                query: self.query.clone(),
                q: self.q,
                hits: h,
                postings: n,
            })
        })
    }

    /// [`Lists::counted`] over every posting: grouped by take, for the takes the first
    /// `named` (rarest) lists name; as [`Hits`], for every take.
    fn all_counted(&self, e: u32, named: usize) -> Option<Counted> {
        match self.all() {
            All::Hits(h) => h.counted(e),
            All::ByTake(g) => {
                let t = threshold(&self.query, self.q, e)? as u32;
                Some(g.counted(&self.grams, (&self.query, self.q), (e, t), named))
            }
        }
    }

    /// Candidate regions for distance `e`, or `None` when the filter cannot prune: as
    /// [`Hits::regions`] for every take that can hold a match within `e`.
    #[cfg(test)]
    pub fn regions(&self, e: u32) -> Option<Regions> {
        self.counted(e).map(|c| c.regions)
    }

    /// The query's symbols.
    pub fn query(&self) -> &[u32] {
        &self.query
    }

    /// [`Lists::regions`] with each region's gram positions ([`Counted`]).
    pub fn counted(&self, e: u32) -> Option<Counted> {
        let t = threshold(&self.query, self.q, e)?;
        let positions: usize = self.grams.iter().map(|(_, p)| p.len()).sum();
        let need = positions + 1 - t.min(positions);
        let (mut covered, mut prefix) = (0, 0);
        while covered < need && prefix < self.grams.len() {
            covered += self.grams[prefix].1.len();
            prefix += 1;
        }
        if self.all.get().is_some() {
            return self.all_counted(e, prefix);
        }
        let read: usize = self.grams[..prefix].iter().map(|(l, _)| l.len()).sum();
        let total: usize = self.grams.iter().map(|(l, _)| l.len()).sum();
        let mut takes: Vec<TakeId> = (self.grams[..prefix].iter())
            .flat_map(|(l, _)| l.iter().map(|p| p.0))
            .collect();
        takes.sort_unstable();
        takes.dedup();
        // Each take costs a galloping search per list, its hits' sort and their binning, where
        // grouping every posting by take costs a counting pass and the named takes' dense
        // bins: past [`GALLOP_COST`] postings a galloping search, read all (when the ids are
        // dense enough to group; else reading all costs a merge and a sort of every hit, about
        // 17 comparisons a posting at 100,000 hits).
        let per_search = match dense_ids(&self.grams) && !OLD_PATH.load(Relaxed) {
            true => self.gallop_cost,
            false => 1,
        };
        let searches = takes.len() * self.grams.len();
        if read * 2 >= total || searches.saturating_mul(per_search) >= total {
            return self.all_counted(e, prefix);
        }
        // Take by take, each list's cursor galloping forwards; each take's hits sorted alone.
        let mut hits: Vec<Hit> = Vec::new();
        let mut n = read;
        let mut at = vec![0usize; self.grams.len()];
        for &take in &takes {
            let from = hits.len();
            for ((l, pos), at) in self.grams.iter().zip(&mut at) {
                *at += gallop(&l[*at..], take);
                let end = *at + gallop(&l[*at..], take + 1);
                n += end - *at;
                for &(_, j) in &l[*at..end] {
                    hits.extend(pos.iter().map(|&i| (take, j as i64 - i as i64, i)));
                }
                *at = end;
            }
            hits[from..].sort_unstable();
        }
        self.postings.set(self.postings.get() + n);
        Some(bin_regions(&hits, &self.query, self.q, e, t as u32))
    }
}

/// Every posting of `grams` as hits in order (take, diagonal, query position): the sorted
/// lists merged take by take (a heap of each list's next take) and each take's hits sorted
/// alone. The same order as one sort of every hit, which at 25M frames (a long query's
/// 400,000-630,000 postings, several hits each) was most of its search: a few hundred hits
/// sort in cache, millions do not.
fn merge_by_take(grams: &[(&List, Vec<u32>)]) -> Vec<Hit> {
    use std::cmp::Reverse;
    let total: usize = grams.iter().map(|(l, p)| l.len() * p.len()).sum();
    let mut hits: Vec<Hit> = Vec::with_capacity(total);
    let mut at = vec![0usize; grams.len()];
    let mut next: std::collections::BinaryHeap<Reverse<(TakeId, usize)>> = (grams.iter())
        .enumerate()
        .filter_map(|(g, (l, _))| l.first().map(|p| Reverse((p.0, g))))
        .collect();
    while let Some(&Reverse((take, _))) = next.peek() {
        let from = hits.len();
        while let Some(&Reverse((t, g))) = next.peek() {
            if t != take {
                break;
            }
            next.pop();
            let (l, pos) = &grams[g];
            let end = at[g] + gallop(&l[at[g]..], take + 1);
            for &(_, j) in &l[at[g]..end] {
                hits.extend(pos.iter().map(|&i| (take, j as i64 - i as i64, i)));
            }
            at[g] = end;
            if let Some(p) = l.get(end) {
                next.push(Reverse((p.0, g)));
            }
        }
        hits[from..].sort_unstable();
    }
    hits
}

/// Every posting of a query's lists read whole: as [`Hits`], or grouped by take.
enum All {
    Hits(Hits),
    ByTake(ByTake),
}

/// Every posting of a query's grams grouped by take, in no order within a take, and binned
/// take by take in a dense array of bins (issue 28, scale): no hit is materialised or
/// sorted. At 25M frames a long walk query's 400,000-630,000 postings made millions of hits
/// (each posting once per position of its gram in the query), which were merged from the
/// lists by a heap, sorted take by take and binned again at every `e`; that was most of its
/// search. The regions and their positions are exactly [`bin_regions`]'s (the same pairs of
/// bins in the same order; a bin's distinct positions are a bitset over the query's).
struct ByTake {
    takes: Vec<TakeId>,
    /// Where each take's postings start in `postings` (one more entry at the end).
    starts: Vec<u32>,
    /// `(position in the take, the gram's index in the query's lists)`.
    postings: Vec<(u32, u32)>,
}

/// Postings that grouping by take ([`ByTake`]) reads in the time of one galloping search of
/// one take in one list (its steps' cache misses, the hits it yields sorted and binned): at
/// 25M frames the galloping gather of a long walk query's named takes in its first rounds
/// took 58-99 ms, where grouping all its 633,446 postings took 1.6 ms.
const GALLOP_COST: usize = 16;

/// The fourth pass's path (gallop while `takes × grams < postings`; no unigram lists), for
/// measuring against it in one process (`bench-search --alternate` with
/// `MOCAPDB_ALTERNATE_OLD` set; issue 28, fifth pass). The same hits either way.
pub static OLD_PATH: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
use std::sync::atomic::Ordering::Relaxed;

/// Whether the take ids of `grams`' lists are dense enough for [`ByTake`]'s array over them.
fn dense_ids(grams: &[(&List, Vec<u32>)]) -> bool {
    let total: usize = grams.iter().map(|(l, _)| l.len()).sum();
    let max = (grams
        .iter()
        .filter_map(|(l, _)| l.last())
        .map(|p| p.0)
        .max())
    .unwrap_or(0);
    max as usize <= 4 * total + 4096
}

/// A take's dense bins are used while they number at most this many times its hits (plus a
/// constant); a take with far more bins than hits (a long take, small `e`) is sorted instead.
const DENSE_BINS_PER_HIT: usize = 4;

impl ByTake {
    /// `None` when the take ids are too sparse for an array over them.
    fn of(grams: &[(&List, Vec<u32>)]) -> Option<ByTake> {
        if !dense_ids(grams) {
            return None;
        }
        let total: usize = grams.iter().map(|(l, _)| l.len()).sum();
        let max = (grams.iter().filter_map(|(l, _)| l.last()).map(|p| p.0)).max();
        let max = max.unwrap_or(0);
        let mut at = vec![0u32; max as usize + 2];
        for (l, _) in grams {
            for p in l.iter() {
                at[p.0 as usize + 1] += 1;
            }
        }
        let (mut takes, mut starts) = (Vec::new(), Vec::new());
        for (id, &c) in at.iter().enumerate().skip(1) {
            if c > 0 {
                takes.push(id as TakeId - 1);
                starts.push(0);
            }
        }
        for id in 1..at.len() {
            at[id] += at[id - 1];
        }
        for (x, &t) in takes.iter().enumerate() {
            starts[x] = at[t as usize];
        }
        starts.push(total as u32);
        let mut postings = vec![(0u32, 0u32); total];
        for (g, (l, _)) in grams.iter().enumerate() {
            for &(t, j) in l.iter() {
                let slot = &mut at[t as usize];
                postings[*slot as usize] = (j, g as u32);
                *slot += 1;
            }
        }
        Some(ByTake {
            takes,
            starts,
            postings,
        })
    }

    /// The regions at `e` (threshold `t`), as [`bin_regions`] over the same hits, of the
    /// takes with a posting in one of the first `named` lists ([`Lists`]: only they can hold a
    /// match within `e` when those lists cover `q·e + 1` of the query's positions).
    fn counted(
        &self,
        grams: &[(&List, Vec<u32>)],
        (query, q): (&[u32], usize),
        (e, t): (u32, u32),
        named: usize,
    ) -> Counted {
        let mut out = Counted::empty(query, q);
        let m = query.len();
        let words = m.div_ceil(64).max(1);
        let b = 2 * e as i64 + 1;
        let mut dense = Dense::default();
        let mut sorted: Vec<Hit> = Vec::new();
        let mut bins = Vec::new();
        let mut seen = vec![0u64; words];
        for (x, &take) in self.takes.iter().enumerate() {
            let ps = &self.postings[self.starts[x] as usize..self.starts[x + 1] as usize];
            if !ps.iter().any(|&(_, g)| (g as usize) < named) {
                continue;
            }
            let (mut lo, mut hi, mut hits) = (i64::MAX, i64::MIN, 0usize);
            for &(j, g) in ps {
                let pos = &grams[g as usize].1;
                lo = lo.min(j as i64 - *pos.last().expect("a gram has a position") as i64);
                hi = hi.max(j as i64 - pos[0] as i64);
                hits += pos.len();
            }
            let (k0, k1) = (lo.div_euclid(b), hi.div_euclid(b));
            let nb = (k1 - k0 + 1) as usize;
            if nb * words > DENSE_BINS_PER_HIT * hits + 64 {
                sorted.clear();
                for &(j, g) in ps {
                    let pos = &grams[g as usize].1;
                    sorted.extend(pos.iter().map(|&i| (take, j as i64 - i as i64, i)));
                }
                sorted.sort_unstable();
                bin_take(&sorted, m, e, t, (&mut bins, &mut seen), &mut out);
                continue;
            }
            dense.clear(nb, words);
            for &(j, g) in ps {
                for &i in &grams[g as usize].1 {
                    let k = ((j as i64 - i as i64).div_euclid(b) - k0) as usize;
                    dense.counts[k] += 1;
                    dense.bits[k * words + i as usize / 64] |= 1u64 << (i % 64);
                }
            }
            dense.regions(take, k0, (m, e, b, t), &mut out);
        }
        out
    }
}

/// One take's bins, dense from its first to its last: each bin's hits and distinct query
/// positions (a bitset of `words` words).
#[derive(Default)]
struct Dense {
    counts: Vec<u32>,
    bits: Vec<u64>,
    words: usize,
}

impl Dense {
    fn clear(&mut self, bins: usize, words: usize) {
        self.counts.clear();
        self.counts.resize(bins, 0);
        self.bits.clear();
        self.bits.resize(bins * words, 0);
        self.words = words;
    }

    /// The distinct positions of bins `a` and `a + 1` (either may be out of range: empty).
    fn distinct(&self, a: Option<usize>, b: usize) -> u32 {
        let w = self.words;
        let row = |x: usize| self.bits.get(x * w..(x + 1) * w);
        match (a.and_then(row), row(b)) {
            (Some(x), Some(y)) => x.iter().zip(y).map(|(p, q)| (p | q).count_ones()).sum(),
            (Some(x), None) | (None, Some(x)) => x.iter().map(|p| p.count_ones()).sum(),
            (None, None) => 0,
        }
    }

    /// As [`bin_take`]'s loop: every non-empty bin `k`, the pairs `(k-1, k)` then `(k, k+1)`.
    fn regions(
        &self,
        take: TakeId,
        k0: i64,
        (m, e, b, t): (usize, u32, i64, u32),
        out: &mut Counted,
    ) {
        let mut cur = Merging::new(take, m, e, b);
        let n = self.counts.len();
        for (x, &c) in self.counts.iter().enumerate() {
            if c == 0 {
                continue;
            }
            let before = if x > 0 { self.counts[x - 1] } else { 0 };
            let after = if x + 1 < n { self.counts[x + 1] } else { 0 };
            let k = x as i64 + k0;
            if before + c >= t {
                cur.pair(k - 1, self.distinct(x.checked_sub(1), x), out);
            }
            if c + after >= t {
                cur.pair(k, self.distinct(Some(x), x + 1), out);
            }
        }
        cur.finish(out);
    }
}

/// The first index of `l` (sorted) whose take is at least `take`: an exponential search then
/// a binary one, so a walk over sorted takes costs the log of the gaps, not of the list.
fn gallop(l: &List, take: TakeId) -> usize {
    let mut hi = 1;
    while hi < l.len() && l[hi - 1].0 < take {
        hi *= 2;
    }
    let lo = hi / 2;
    let hi = hi.min(l.len());
    lo + l[lo..hi].partition_point(|p| p.0 < take)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::search::matcher::semi_global_reference;
    use crate::search::testing::{mutate, postings_of, symbols};
    use proptest::prelude::*;

    /// The rarest-first reading's regions at `e`: those of every posting read, for the takes
    /// it keeps; every take it leaves out has no end within `e` (brute force).
    fn lists_agree(texts: &[Vec<u32>], query: &[u32], q: usize, e: u32) -> Result<(), String> {
        // Galloping whenever the rare lists are short, at the default cost, and never.
        for cost in [0, GALLOP_COST, usize::MAX] {
            lists_agree_at(texts, query, q, e, cost)?;
        }
        Ok(())
    }

    /// [`lists_agree`] with [`Lists::gallop_cost`] `cost`.
    fn lists_agree_at(
        texts: &[Vec<u32>],
        query: &[u32],
        q: usize,
        e: u32,
        cost: usize,
    ) -> Result<(), String> {
        let mut post = postings_of(texts, q);
        for v in post.values_mut() {
            v.sort_unstable();
        }
        let mut lists = Lists::new(query, q, |g| post.get(g).map(|v| v.as_slice()));
        lists.gallop_cost = cost;
        let all = Hits::collect(query, q, |g| {
            Ok::<_, ()>(post.get(g).cloned().unwrap_or_default())
        })
        .unwrap();
        let (got, want) = (lists.regions(e), all.regions(e));
        let (Some(got), Some(want)) = (got, want.clone()) else {
            return (lists.regions(e).is_none() && want.is_none())
                .then_some(())
                .ok_or("one pruned, the other not".into());
        };
        let kept: std::collections::HashSet<TakeId> = got.iter().map(|r| r.0).collect();
        let want_kept: Regions = want
            .iter()
            .filter(|r| kept.contains(&r.0))
            .cloned()
            .collect();
        if got != want_kept {
            return Err(format!("{got:?} != {want_kept:?}"));
        }
        for (t, text) in texts.iter().enumerate() {
            let t = t as TakeId;
            let within = semi_global_reference(query, text)
                .iter()
                .skip(1)
                .any(|&d| d <= e);
            if within && !kept.contains(&t) {
                return Err(format!(
                    "take {t} holds a match within {e} and was left out"
                ));
            }
        }
        Ok(())
    }

    /// Many takes of few symbols (long lists, as at scale) and a few unlike them: the lists
    /// read rarest first keep exactly the regions of the takes that can match.
    #[test]
    fn rarest_first_reading_keeps_the_regions_of_every_take_that_can_match() {
        let mut texts: Vec<Vec<u32>> = Vec::new();
        for t in 0..200u32 {
            // Common motion: symbols 0..4 cycling, each take its own phase.
            texts.push((0..60).map(|i| (i + t) % 4).collect());
        }
        let rare: Vec<u32> = (0..40)
            .map(|i| [7, 9, 11, 8, 10][i % 5] + (i as u32 / 5) % 3)
            .collect();
        texts.push(rare.clone());
        let mut noisy = rare.clone();
        noisy[10] = 2;
        noisy.insert(20, 1);
        texts.push(noisy);
        let mut query = rare[5..30].to_vec();
        query.splice(3..3, [0, 1, 2, 3]);
        for e in 0..6 {
            lists_agree(&texts, &query, 3, e).unwrap();
        }
        // Only the rare takes are gathered: far fewer postings than every list holds.
        let mut post = postings_of(&texts, 3);
        for v in post.values_mut() {
            v.sort_unstable();
        }
        let mut lists = Lists::new(&query, 3, |g| post.get(g).map(|v| v.as_slice()));
        lists.gallop_cost = 0;
        let got = lists.regions(2).unwrap();
        assert!(got.iter().all(|r| r.0 >= 200), "{got:?}");
        let every = Hits::collect(&query, 3, |g| {
            Ok::<_, ()>(post.get(g).cloned().unwrap_or_default())
        })
        .unwrap()
        .postings;
        assert!(
            lists.postings.get() * 4 < every,
            "{} of {every}",
            lists.postings.get()
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        /// The rarest-first reading ([`Lists`]) against every posting read ([`Hits`]).
        #[test]
        fn rarest_first_reading_agrees_with_reading_every_list(
            texts in prop::collection::vec(symbols(5, 0..120), 1..12),
            pick in 0usize..12, start in 0usize..120, len in 1usize..40,
            edits in prop::collection::vec((0u8..3, 0u32..1000), 0..5),
            e in 0u32..5, q in 1usize..5,
        ) {
            let source = &texts[pick % texts.len()];
            let query = mutate(source, start, len, &edits);
            prop_assume!(!query.is_empty());
            prop_assert!(lists_agree(&texts, &query, q, e).is_ok(), "{:?}", lists_agree(&texts, &query, q, e));
        }

        /// Postings grouped by take and binned densely ([`ByTake`]) give exactly the regions
        /// and positions of the sorted hits ([`bin_regions`]), takes sorted instead included.
        #[test]
        fn grouped_binning_is_binning_the_sorted_hits(
            texts in prop::collection::vec(symbols(5, 0..400), 1..12),
            pick in 0usize..12, start in 0usize..120, len in 1usize..90,
            edits in prop::collection::vec((0u8..3, 0u32..1000), 0..5),
            e in 0u32..8, q in 1usize..4,
        ) {
            let source = &texts[pick % texts.len()];
            let query = mutate(source, start, len, &edits);
            prop_assume!(!query.is_empty());
            let mut post = postings_of(&texts, q);
            for v in post.values_mut() {
                v.sort_unstable();
            }
            let grams: Vec<(&List, Vec<u32>)> = query_grams(&query, q).into_iter()
                .map(|(g, pos)| (post.get(g).map_or(&[][..], |v| v.as_slice()), pos))
                .collect();
            let Some(t) = threshold(&query, q, e) else {
                return Ok(());
            };
            let by = ByTake::of(&grams).expect("dense ids");
            let got = by.counted(&grams, (&query, q), (e, t as u32), grams.len());
            let want = bin_regions(&merge_by_take(&grams), &query, q, e, t as u32);
            prop_assert_eq!(&got.regions, &want.regions);
            prop_assert_eq!(&got.positions, &want.positions);
        }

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
