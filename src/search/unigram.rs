//! The takes that hold each symbol, per level (issue 28, fifth pass): what a search whose
//! q-gram filter cannot prune verifies instead of every take.
//!
//! The lemma. An alignment of the query `Q` (`m` symbols) with a substring `S` at edit
//! distance `d` pairs at least `m - d` of `Q`'s symbols with equal symbols of `S` (every other
//! symbol of `Q` is substituted or deleted, one edit each), and a [`GAP`] equals nothing. So
//! when `d <= e < m`, `S`, and the take it is in, holds one of `Q`'s symbols other than a gap:
//! only the takes in the union of the query's symbols' lists can hold a match within `e`.
//!
//! Why. The queries of one or two symbols (fewer than the n-gram length, `q = 3`) and every
//! query at an `e` past the filter's reach verified every take ("full scan"): at 25M frames
//! 36,951 takes, 3.17M symbols, 220-900 ms, the p99 of the index's search from sled and
//! preloaded. Their symbols are rare (fewer than the 200 exact matches the cut keeps in the
//! whole archive, so no stop of the verification applies), and the takes holding them are a
//! few hundred.
//!
//! Memory: one take id (4 bytes) per distinct symbol of each take at each level, at most
//! [`MAX_ENTRIES`] in all (64 MiB); a store past it gets no lists and its searches scan as
//! before. At 25M frames of CMU BVH, see BENCHMARKS.md ("Search at scale, fifth pass").
//! Built from the signatures in memory by a preload, or by the first search that needs them
//! without one (it reads every signature, as the full scan it replaces would); kept in step by
//! the writes through the index, and a build that a write overtook is not installed.

use crate::signature::GAP;
use crate::store::TakeId;
use std::collections::HashMap;
use std::sync::RwLock;

/// `(take, symbol)` entries held at most, over every level (4 bytes each: 64 MiB).
pub const MAX_ENTRIES: usize = 16 << 20;

/// Per level, symbol → the sorted ids of the takes holding it; the write version.
#[derive(Default)]
pub(super) struct Unigrams {
    inner: RwLock<State>,
    /// The entry limit ([`MAX_ENTRIES`] unless set, for tests).
    limit: std::sync::atomic::AtomicUsize,
}

#[derive(Default)]
struct State {
    /// Moved on by every write through the index.
    version: u64,
    /// By level index; `None`: not built (or dropped past the limit).
    levels: Vec<Option<Level>>,
    entries: usize,
    /// The version at which a build was found past the limit: none is tried again until a
    /// write moves the version on.
    over: Option<u64>,
}

/// One level's lists.
#[derive(Default, Clone)]
struct Level {
    by_symbol: HashMap<u32, Vec<TakeId>>,
    /// The highest take id in any list, plus one (the size of a bitset over the ids).
    ids: usize,
}

impl Level {
    fn entries(&self) -> usize {
        self.by_symbol.values().map(Vec::len).sum()
    }
}

impl Unigrams {
    fn limit(&self) -> usize {
        match self.limit.load(std::sync::atomic::Ordering::Relaxed) {
            0 => MAX_ENTRIES,
            n => n,
        }
    }

    /// Sets the entry limit (tests).
    #[cfg(test)]
    pub(super) fn set_limit(&self, n: usize) {
        self.limit.store(n, std::sync::atomic::Ordering::Relaxed);
    }

    /// The write version, for a build to check against before it installs ([`Unigrams::install`]).
    pub(super) fn version(&self) -> u64 {
        self.inner.read().expect("unigrams").version
    }

    /// Whether the lists of level `li` are held.
    #[cfg(test)]
    pub(super) fn built(&self, li: usize) -> bool {
        let st = self.inner.read().expect("unigrams");
        st.levels.get(li).is_some_and(|l| l.is_some())
    }

    /// Whether a search should build the lists of level `li`: not held, and no build past the
    /// limit since the last write.
    pub(super) fn to_build(&self, li: usize) -> bool {
        let st = self.inner.read().expect("unigrams");
        !st.levels.get(li).is_some_and(|l| l.is_some()) && st.over != Some(st.version)
    }

    /// The entries held (4 bytes each).
    pub(super) fn entries(&self) -> usize {
        self.inner.read().expect("unigrams").entries
    }

    /// The lists of the levels `levels` (indices) over `takes` (`(take, level index,
    /// symbols)`, every take of those levels), installed if no write came since `version`
    /// was read and they fit the limit with those held; whether they were.
    pub(super) fn install<'a>(
        &self,
        levels: &[usize],
        takes: impl IntoIterator<Item = (TakeId, usize, &'a [u32])>,
        version: u64,
    ) -> bool {
        let held: usize = {
            let st = self.inner.read().expect("unigrams");
            let others = (st.levels.iter().enumerate())
                .filter(|(li, _)| !levels.contains(li))
                .filter_map(|(_, l)| l.as_ref());
            others.map(Level::entries).sum()
        };
        let limit = self.limit().saturating_sub(held);
        let n = levels.iter().max().map_or(0, |&l| l + 1);
        let mut built: Vec<Option<Level>> = vec![None; n];
        for &li in levels {
            built[li] = Some(Level::default());
        }
        let mut entries = 0usize;
        let mut distinct = Vec::new();
        for (id, li, symbols) in takes {
            let Some(Some(level)) = built.get_mut(li) else {
                continue;
            };
            distinct.clear();
            distinct.extend(symbols.iter().copied().filter(|&s| s != GAP));
            distinct.sort_unstable();
            distinct.dedup();
            entries += distinct.len();
            if entries > limit {
                let mut st = self.inner.write().expect("unigrams");
                if st.version == version {
                    st.over = Some(version);
                }
                return false;
            }
            for &s in &distinct {
                level.by_symbol.entry(s).or_default().push(id);
            }
            level.ids = level.ids.max(id as usize + 1);
        }
        for level in built.iter_mut().flatten() {
            for list in level.by_symbol.values_mut() {
                list.sort_unstable();
                list.dedup();
            }
        }
        let mut st = self.inner.write().expect("unigrams");
        if st.version != version {
            return false;
        }
        if st.levels.len() < n {
            st.levels.resize(n, None);
        }
        for (li, level) in built.into_iter().enumerate() {
            if level.is_some() {
                st.levels[li] = level;
            }
        }
        st.entries = st.levels.iter().flatten().map(Level::entries).sum();
        true
    }

    /// Take `id` was written with these symbols per level (moves the version on; held
    /// lists get it, or are dropped past the limit).
    pub(super) fn added(&self, id: TakeId, symbols: &[Vec<u32>]) {
        let limit = self.limit();
        let mut st = self.inner.write().expect("unigrams");
        st.version += 1;
        let State {
            levels, entries, ..
        } = &mut *st;
        for (level, symbols) in levels.iter_mut().zip(symbols) {
            let Some(level) = level.as_mut() else {
                continue;
            };
            let mut distinct: Vec<u32> = symbols.iter().copied().filter(|&s| s != GAP).collect();
            distinct.sort_unstable();
            distinct.dedup();
            for s in distinct {
                let list = level.by_symbol.entry(s).or_default();
                if let Err(at) = list.binary_search(&id) {
                    list.insert(at, id);
                    *entries += 1;
                }
            }
            level.ids = level.ids.max(id as usize + 1);
        }
        if *entries > limit {
            levels.clear();
            *entries = 0;
        }
    }

    /// Take `id` was deleted (moves the version on; it leaves every list).
    pub(super) fn removed(&self, id: TakeId) {
        let mut st = self.inner.write().expect("unigrams");
        st.version += 1;
        let State {
            levels, entries, ..
        } = &mut *st;
        for level in levels.iter_mut().flatten() {
            level.by_symbol.retain(|_, list| {
                if let Ok(at) = list.binary_search(&id) {
                    list.remove(at);
                    *entries -= 1;
                }
                !list.is_empty()
            });
        }
    }

    /// The takes at level `li` holding one of `query`'s symbols other than a gap, in id
    /// order; `None` when no lists are held.
    pub(super) fn takes(&self, li: usize, query: &[u32]) -> Option<Vec<TakeId>> {
        let st = self.inner.read().expect("unigrams");
        let level = st.levels.get(li)?.as_ref()?;
        let mut distinct: Vec<u32> = query.iter().copied().filter(|&s| s != GAP).collect();
        distinct.sort_unstable();
        distinct.dedup();
        let lists: Vec<&Vec<TakeId>> = (distinct.iter())
            .filter_map(|s| level.by_symbol.get(s))
            .collect();
        let total: usize = lists.iter().map(|l| l.len()).sum();
        // A sort when the lists are short against the ids, else a bitset over the ids.
        Some(union(&lists, level.ids, total >= level.ids / 64))
    }
}

/// The ids in any of `lists` (each sorted), in order, once each: by a bitset over `ids`
/// (every id is below it) or by a sort.
fn union(lists: &[&Vec<TakeId>], ids: usize, by_bits: bool) -> Vec<TakeId> {
    if lists.len() <= 1 {
        return lists.first().map_or(Vec::new(), |l| l.to_vec());
    }
    if !by_bits {
        let mut out: Vec<TakeId> = lists.iter().flat_map(|l| l.iter().copied()).collect();
        out.sort_unstable();
        out.dedup();
        return out;
    }
    let mut bits = vec![0u64; ids.div_ceil(64)];
    for l in lists {
        for &t in l.iter() {
            bits[t as usize / 64] |= 1 << (t % 64);
        }
    }
    let mut out = Vec::new();
    for (w, &word) in bits.iter().enumerate() {
        let mut x = word;
        while x != 0 {
            out.push((w * 64) as TakeId + x.trailing_zeros());
            x &= x - 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::search::matcher::semi_global_reference;
    use crate::search::testing::{mutate, symbols};
    use proptest::prelude::*;

    fn built(texts: &[Vec<u32>]) -> Unigrams {
        let u = Unigrams::default();
        let v = u.version();
        let takes = (texts.iter().enumerate()).map(|(t, s)| (t as TakeId, 0, s.as_slice()));
        assert!(u.install(&[0], takes, v));
        u
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        /// Every take holding a match within `e < m` (brute force) is among the takes
        /// named, and the takes named are exactly those holding one of the query's symbols.
        #[test]
        fn every_take_with_a_match_within_e_below_m_holds_a_query_symbol(
            texts in prop::collection::vec(symbols(9, 0..60), 1..40),
            pick in 0usize..40, start in 0usize..60, len in 1usize..4,
            edits in prop::collection::vec((0u8..3, 0u32..1000), 0..3),
            e in 0u32..3,
        ) {
            let query = mutate(&texts[pick % texts.len()], start, len, &edits);
            prop_assume!(!query.is_empty() && (e as usize) < query.len());
            let u = built(&texts);
            let named = u.takes(0, &query).expect("built");
            for (t, text) in texts.iter().enumerate() {
                let holds = text.iter().any(|s| *s != GAP && query.contains(s));
                prop_assert_eq!(named.binary_search(&(t as TakeId)).is_ok(), holds);
                let within = semi_global_reference(&query, text).iter().skip(1).any(|&d| d <= e);
                prop_assert!(!within || holds, "take {} matches within {} unnamed", t, e);
            }
            prop_assert!(named.windows(2).all(|w| w[0] < w[1]));
        }
    }

    /// Writes keep the lists as a build over the takes then would make them; a build that a
    /// write overtook is not installed; past the limit nothing is held.
    #[test]
    fn writes_keep_the_lists_and_the_limit_is_enforced() {
        let texts: Vec<Vec<u32>> = (0..50u32).map(|t| vec![t % 7, GAP, 10 + t % 3]).collect();
        let u = built(&texts);
        assert_eq!(u.entries(), 100);
        u.added(50, &[vec![3, 11, 3]]);
        u.removed(3);
        u.removed(10);
        let mut now = texts.clone();
        now.push(vec![3, 11, 3]);
        let alive = |t: usize| t != 3 && t != 10;
        for s in [0, 3, 6, 10, 11, 12, GAP] {
            let want: Vec<TakeId> = (0..now.len())
                .filter(|&t| alive(t) && now[t].contains(&s) && s != GAP)
                .map(|t| t as TakeId)
                .collect();
            assert_eq!(u.takes(0, &[s]).unwrap(), want, "symbol {s}");
        }
        // Two symbols: the union, in order, by either way of forming it.
        let want: Vec<TakeId> = (0..now.len())
            .filter(|&t| alive(t) && (now[t].contains(&0) || now[t].contains(&12)))
            .map(|t| t as TakeId)
            .collect();
        assert_eq!(u.takes(0, &[0, 12]).unwrap(), want);
        let (a, b) = (vec![1, 5, 9, 64, 200], vec![0, 5, 64, 65, 199]);
        let both = [&a, &b];
        let want = vec![0, 1, 5, 9, 64, 65, 199, 200];
        assert_eq!(union(&both, 201, true), want);
        assert_eq!(union(&both, 201, false), want);
        // A build overtaken by a write is not installed.
        let stale = Unigrams::default();
        let v = stale.version();
        stale.added(1, &[vec![1]]);
        assert!(!stale.install(&[0], [(0, 0, &[1u32][..])], v));
        assert!(!stale.built(0) && stale.takes(0, &[1]).is_none());
        // The limit: a build past it holds nothing, and a write past it drops the lists.
        let small = Unigrams::default();
        small.set_limit(99);
        let takes = (texts.iter().enumerate()).map(|(t, s)| (t as TakeId, 0, s.as_slice()));
        assert!(!small.install(&[0], takes, small.version()));
        assert!(small.takes(0, &[1]).is_none() && !small.to_build(0));
        small.set_limit(100);
        small.removed(99);
        assert!(small.to_build(0), "a write moves the version on");
        let takes = (texts.iter().enumerate()).map(|(t, s)| (t as TakeId, 0, s.as_slice()));
        assert!(small.install(&[0], takes, small.version()));
        // A second level is built only within what the first leaves of the limit.
        let one = [(0, 1, &[1u32][..])];
        assert!(!small.install(&[1], one, small.version()) && !small.built(1));
        small.added(60, &[vec![1]]);
        assert!(!small.built(0) && small.entries() == 0);
    }
}
