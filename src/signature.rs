//! Cluster transition signatures (§5.3): a take's per-frame leaves, runs collapsed.
//!
//! The principal type is [`Signature`], a list of [`Run`]s: each run is one symbol (a leaf id, or
//! the id of an ancestor node at a coarser [`Level`]) and the half-open frame range it covers, so a
//! match on symbols maps straight back to frames. Built by [`Signature::build`] from the
//! per-frame leaves of [`classify`], which a take being indexed and a query go through alike.
//!
//! Flicker (a pose near a split hyperplane jumping between neighbouring leaves for a frame or
//! two) is handled twice, both optional and measured by `mocapdb bench-search`:
//! - *hysteresis* at classification ([`SignatureParams::sticky_margin`]): a frame keeps the
//!   previous frame's leaf while it is within the fuzzy margin of every split on that leaf's
//!   path, i.e. inside the region the training gave to both children;
//! - *short-run merging* ([`SignatureParams::min_run`]): runs shorter than `min_run` frames are
//!   merged into a neighbour, shortest first; `A B A` becomes one `A`, otherwise the shorter run
//!   joins its longer neighbour.
//!
//! Frames without a leaf (root or a principal marker missing) form runs of [`GAP`]; gaps up to
//! [`SignatureParams::max_gap`] frames are absorbed by their neighbours, longer ones stay as
//! `GAP` symbols, which the index never puts in an n-gram and which match nothing.

use crate::model::tree::{NodeKind, Tree, NO_PARENT};
use crate::model::{Model, NormalisedTake};
use serde::{Deserialize, Serialize};
use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::ops::Range;

/// The symbol of a run of frames that have no leaf.
pub const GAP: u32 = u32::MAX;

/// One symbol and the frames `start..end` it covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Run {
    /// A leaf id, an ancestor node id at a coarser [`Level`], or [`GAP`].
    pub symbol: u32,
    /// First frame of the run.
    pub start: u32,
    /// Frame after the run's last.
    pub end: u32,
}

impl Run {
    /// Frames the run covers.
    pub fn len(&self) -> u32 {
        self.end - self.start
    }
    /// Whether the run covers no frame.
    pub fn is_empty(&self) -> bool {
        self.end == self.start
    }
}

/// Which symbols a signature is written in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Level {
    /// Leaf ids: the finest clusters.
    Leaf,
    /// Node id of each leaf's ancestor at this depth (a leaf shallower than that is itself):
    /// coarser clusters, a tolerance knob.
    Depth(u16),
}

impl Level {
    /// `leaf` or a depth number.
    pub fn parse(s: &str) -> Option<Level> {
        match s.trim() {
            "leaf" | "leaves" => Some(Level::Leaf),
            d => d.parse().ok().map(Level::Depth),
        }
    }

    /// What [`Level::parse`] reads back: `leaf` or the depth.
    pub fn token(self) -> String {
        match self {
            Level::Leaf => "leaf".to_string(),
            Level::Depth(d) => d.to_string(),
        }
    }

    /// A small code for keys: 0 for leaves, `1 + depth` otherwise.
    pub fn code(self) -> u16 {
        match self {
            Level::Leaf => 0,
            Level::Depth(d) => d.saturating_add(1),
        }
    }

    /// The level [`Level::code`] gave `c`.
    pub fn from_code(c: u16) -> Level {
        if c == 0 {
            Level::Leaf
        } else {
            Level::Depth(c - 1)
        }
    }
}

impl std::fmt::Display for Level {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Level::Leaf => write!(f, "leaf"),
            Level::Depth(d) => write!(f, "depth {d}"),
        }
    }
}

/// How per-frame leaves become a signature. Stored with an index, so that queries are turned
/// into signatures exactly as the indexed takes were.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SignatureParams {
    /// Runs shorter than this many frames are merged into a neighbour (1 or 0: off).
    pub min_run: u32,
    /// Runs of frames without a leaf up to this long are absorbed by their neighbours.
    pub max_gap: u32,
    /// Hysteresis at classification: a frame keeps the previous frame's leaf while within this
    /// fraction of half the centroid distance of every split on its path (`None`: off).
    pub sticky_margin: Option<f64>,
}

impl Default for SignatureParams {
    fn default() -> Self {
        SignatureParams {
            min_run: 1,
            max_gap: 12,
            sticky_margin: Some(0.2),
        }
    }
}

impl SignatureParams {
    /// No flicker handling at all: the paper's plain run collapsing.
    pub fn plain() -> Self {
        SignatureParams {
            min_run: 1,
            max_gap: 0,
            sticky_margin: None,
        }
    }
}

/// Per-frame leaves of a normalised take, from its principal markers (see
/// [`Model::classify_take`]), with the hysteresis of `params.sticky_margin` if set.
pub fn classify(
    model: &Model,
    take: &NormalisedTake,
    params: &SignatureParams,
) -> Vec<Option<u32>> {
    match params.sticky_margin {
        None => model.classify_take(take),
        Some(margin) => {
            let mut s = Vec::with_capacity(model.tree.principal_features.len());
            let mut prev: Option<u32> = None;
            (0..take.frames())
                .map(|fr| {
                    let usable = model.classifiable(take, fr);
                    if !usable {
                        prev = None;
                        return None;
                    }
                    model.principal_of(take.pose(fr), &mut s);
                    let leaf = sticky_classify(&model.tree, &s, prev, margin);
                    prev = Some(leaf);
                    Some(leaf)
                })
                .collect()
        }
    }
}

/// Per-frame leaves of frames of principal features (`rows × principal features`, normalised
/// as [`Model::principal_of`] gives them): a query of principal markers only.
pub fn classify_principal(
    model: &Model,
    rows: &[f32],
    params: &SignatureParams,
) -> Vec<Option<u32>> {
    let s = model.tree.principal_features.len().max(1);
    let mut prev = None;
    rows.chunks_exact(s)
        .map(|r| {
            if r.iter().any(|v| !v.is_finite()) {
                prev = None;
                return None;
            }
            let leaf = match params.sticky_margin {
                Some(m) => sticky_classify(&model.tree, r, prev, m),
                None => model.tree.classify(r),
            };
            prev = Some(leaf);
            Some(leaf)
        })
        .collect()
}

/// The leaf of `s`, keeping `prev` while `s` is within `margin` of every split on its path.
pub fn sticky_classify(tree: &Tree, s: &[f32], prev: Option<u32>, margin: f64) -> u32 {
    if let Some(p) = prev {
        if within_margin(tree, p, s, margin) {
            return p;
        }
    }
    tree.classify(s)
}

/// Whether `s` lies on leaf `leaf`'s side of every split above it, give or take `margin`.
pub fn within_margin(tree: &Tree, leaf: u32, s: &[f32], margin: f64) -> bool {
    let Some(l) = tree.leaves.get(leaf as usize) else {
        return false;
    };
    let mut child = l.node;
    let mut node = tree.nodes[child as usize].parent;
    while node != NO_PARENT {
        if let NodeKind::Split(sp) = &tree.nodes[node as usize].kind {
            let t = sp.side(s);
            let ok = if sp.children[1] == child {
                t >= -margin
            } else {
                t <= margin
            };
            if !ok {
                return false;
            }
        }
        child = node;
        node = tree.nodes[node as usize].parent;
    }
    true
}

/// Maps leaf ids to the symbols of one level of a tree.
#[derive(Debug, Clone)]
pub struct SymbolMap {
    /// The level whose symbols it maps to.
    pub level: Level,
    /// `of_leaf[leaf]`: the symbol.
    pub of_leaf: Vec<u32>,
}

impl SymbolMap {
    /// The map of `tree`'s leaves to their symbols at `level`.
    pub fn new(tree: &Tree, level: Level) -> SymbolMap {
        let of_leaf = tree
            .leaves
            .iter()
            .enumerate()
            .map(|(i, l)| match level {
                Level::Leaf => i as u32,
                Level::Depth(d) => ancestor_at_depth(tree, l.node, d),
            })
            .collect();
        SymbolMap { level, of_leaf }
    }

    /// Per-frame leaves to per-frame symbols; a frame without a leaf (or with a leaf id beyond
    /// the tree's) has none.
    pub fn map(&self, leaves: &[Option<u32>]) -> Vec<Option<u32>> {
        leaves
            .iter()
            .map(|l| l.and_then(|l| self.of_leaf.get(l as usize).copied()))
            .collect()
    }

    /// Mean normalised pose of every symbol (the frame-weighted mean of its leaves' means),
    /// indexed by symbol; for the substitution costs.
    pub fn symbol_means(&self, tree: &Tree) -> std::collections::HashMap<u32, Vec<f32>> {
        let mut acc: std::collections::HashMap<u32, (Vec<f64>, f64)> = Default::default();
        for (leaf, &sym) in tree.leaves.iter().zip(&self.of_leaf) {
            let w = leaf.frames.max(1) as f64;
            let e = acc
                .entry(sym)
                .or_insert_with(|| (vec![0.0; leaf.mean.len()], 0.0));
            for (a, &m) in e.0.iter_mut().zip(&leaf.mean) {
                *a += w * m as f64;
            }
            e.1 += w;
        }
        acc.into_iter()
            .map(|(s, (v, w))| (s, v.iter().map(|x| (x / w) as f32).collect()))
            .collect()
    }
}

/// The ancestor of `node` at depth `depth`, or `node` itself if it is not deeper.
pub fn ancestor_at_depth(tree: &Tree, mut node: u32, depth: u16) -> u32 {
    while tree.nodes[node as usize].depth > depth {
        node = tree.nodes[node as usize].parent;
    }
    node
}

/// A cluster transition signature: runs of one symbol each, adjacent runs distinct, covering
/// the frames of a take in order.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Signature {
    /// The runs, in frame order.
    pub runs: Vec<Run>,
}

impl Signature {
    /// From per-frame symbols (leaf ids or, through [`SymbolMap::map`], coarser ones).
    pub fn build(frames: &[Option<u32>], params: &SignatureParams) -> Signature {
        let mut runs: Vec<Run> = Vec::new();
        for (f, s) in frames.iter().enumerate() {
            let sym = s.unwrap_or(GAP);
            match runs.last_mut() {
                Some(r) if r.symbol == sym => r.end = f as u32 + 1,
                _ => runs.push(Run {
                    symbol: sym,
                    start: f as u32,
                    end: f as u32 + 1,
                }),
            }
        }
        if params.max_gap > 0 {
            runs = absorb_gaps(runs, params.max_gap);
        }
        if params.min_run > 1 {
            runs = merge_short(runs, params.min_run);
        }
        Signature { runs }
    }

    /// From per-frame leaves straight to a level's signature.
    pub fn of_level(leaves: &[Option<u32>], map: &SymbolMap, params: &SignatureParams) -> Self {
        Signature::build(&map.map(leaves), params)
    }

    /// Runs in the signature (not frames).
    pub fn len(&self) -> usize {
        self.runs.len()
    }

    /// Whether the signature has no run.
    pub fn is_empty(&self) -> bool {
        self.runs.is_empty()
    }

    /// The runs' symbols, in order.
    pub fn symbols(&self) -> Vec<u32> {
        self.runs.iter().map(|r| r.symbol).collect()
    }

    /// Frames covered by runs `runs` (half-open run indices).
    pub fn frame_range(&self, runs: Range<usize>) -> Range<u32> {
        if runs.is_empty() || runs.start >= self.runs.len() {
            return 0..0;
        }
        self.runs[runs.start].start..self.runs[runs.end.min(self.runs.len()) - 1].end
    }

    /// The part of the signature over `frames` (runs clipped to it, frame numbers kept): what a
    /// query of that frame range of the take would give, without classifying it again.
    pub fn slice(&self, frames: Range<u32>) -> Signature {
        let runs = self
            .runs
            .iter()
            .filter(|r| r.start < frames.end && r.end > frames.start)
            .map(|r| Run {
                symbol: r.symbol,
                start: r.start.max(frames.start),
                end: r.end.min(frames.end),
            })
            .collect();
        Signature { runs }
    }

    /// Frames covered by the whole signature.
    pub fn frames(&self) -> u32 {
        self.runs.last().map_or(0, |r| r.end)
    }
}

/// Gaps of at most `max_gap` frames go to their neighbours: all to the one neighbour at a take's
/// ends or when both neighbours carry the same symbol, else split down the middle.
fn absorb_gaps(runs: Vec<Run>, max_gap: u32) -> Vec<Run> {
    let mut out: Vec<Run> = Vec::with_capacity(runs.len());
    let n = runs.len();
    let mut i = 0;
    while i < n {
        let r = runs[i];
        if r.symbol != GAP || r.len() > max_gap {
            push_run(&mut out, r);
            i += 1;
            continue;
        }
        let left = out.last().filter(|l| l.symbol != GAP).copied();
        let right = runs.get(i + 1).filter(|r| r.symbol != GAP).copied();
        match (left, right) {
            (Some(_), Some(nx)) => {
                let mid = r.start + r.len() / 2;
                out.last_mut().expect("left exists").end = mid;
                push_run(
                    &mut out,
                    Run {
                        symbol: nx.symbol,
                        start: mid,
                        end: nx.end,
                    },
                );
                i += 2;
            }
            (Some(_), None) => {
                out.last_mut().expect("left exists").end = r.end;
                i += 1;
            }
            (None, Some(nx)) => {
                push_run(
                    &mut out,
                    Run {
                        symbol: nx.symbol,
                        start: r.start,
                        end: nx.end,
                    },
                );
                i += 2;
            }
            (None, None) => {
                push_run(&mut out, r);
                i += 1;
            }
        }
    }
    out
}

/// Appends `r`, extending the last run instead when it has the same symbol.
fn push_run(out: &mut Vec<Run>, r: Run) {
    if r.is_empty() {
        return;
    }
    match out.last_mut() {
        Some(l) if l.symbol == r.symbol => l.end = r.end,
        _ => out.push(r),
    }
}

/// Merges runs shorter than `min_run` frames into neighbours, shortest (then earliest) first.
/// A short run between two runs of one symbol joins them into one run; otherwise it joins its
/// longer neighbour (the left one on a tie). Gap runs are never merged, nor merged into.
fn merge_short(runs: Vec<Run>, min_run: u32) -> Vec<Run> {
    let n = runs.len();
    if n < 2 {
        return runs;
    }
    let mut runs = runs;
    let mut alive = vec![true; n];
    let mut prev: Vec<usize> = (0..n).map(|i| i.wrapping_sub(1)).collect();
    let mut next: Vec<usize> = (1..=n).collect();
    let none = usize::MAX;
    prev[0] = none;
    next[n - 1] = none;
    let mut heap: BinaryHeap<Reverse<(u32, u32, usize)>> = runs
        .iter()
        .enumerate()
        .filter(|(_, r)| r.symbol != GAP && r.len() < min_run)
        .map(|(i, r)| Reverse((r.len(), r.start, i)))
        .collect();
    while let Some(Reverse((len, start, i))) = heap.pop() {
        if !alive[i] || runs[i].len() != len || runs[i].start != start {
            continue; // stale entry
        }
        let l = (prev[i] != none && runs[prev[i]].symbol != GAP).then_some(prev[i]);
        let r = (next[i] != none && runs[next[i]].symbol != GAP).then_some(next[i]);
        // Unlink `i` (and `r` when it is absorbed too) and grow the survivor.
        let survivor = match (l, r) {
            (Some(l), Some(r)) if runs[l].symbol == runs[r].symbol => {
                runs[l].end = runs[r].end;
                alive[i] = false;
                alive[r] = false;
                next[l] = next[r];
                if next[r] != none {
                    prev[next[r]] = l;
                }
                l
            }
            (Some(l), Some(r)) => {
                if runs[r].len() > runs[l].len() {
                    absorb_left_into_right(&mut runs, &mut alive, &mut prev, &mut next, i, r)
                } else {
                    absorb_right_into_left(&mut runs, &mut alive, &mut prev, &mut next, l, i)
                }
            }
            (Some(l), None) => {
                absorb_right_into_left(&mut runs, &mut alive, &mut prev, &mut next, l, i)
            }
            (None, Some(r)) => {
                absorb_left_into_right(&mut runs, &mut alive, &mut prev, &mut next, i, r)
            }
            (None, None) => continue,
        };
        let s = runs[survivor];
        if s.len() < min_run {
            heap.push(Reverse((s.len(), s.start, survivor)));
        }
    }
    runs.into_iter()
        .zip(alive)
        .filter_map(|(r, a)| a.then_some(r))
        .collect()
}

fn absorb_right_into_left(
    runs: &mut [Run],
    alive: &mut [bool],
    prev: &mut [usize],
    next: &mut [usize],
    l: usize,
    i: usize,
) -> usize {
    runs[l].end = runs[i].end;
    alive[i] = false;
    next[l] = next[i];
    if next[i] != usize::MAX {
        prev[next[i]] = l;
    }
    l
}

fn absorb_left_into_right(
    runs: &mut [Run],
    alive: &mut [bool],
    prev: &mut [usize],
    next: &mut [usize],
    i: usize,
    r: usize,
) -> usize {
    runs[r].start = runs[i].start;
    alive[i] = false;
    prev[r] = prev[i];
    if prev[i] != usize::MAX {
        next[prev[i]] = r;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sig(frames: &[Option<u32>], p: SignatureParams) -> Vec<(u32, u32, u32)> {
        Signature::build(frames, &p)
            .runs
            .iter()
            .map(|r| (r.symbol, r.start, r.end))
            .collect()
    }

    fn some(v: &[u32]) -> Vec<Option<u32>> {
        v.iter().map(|&x| Some(x)).collect()
    }

    #[test]
    fn plain_collapses_runs_and_keeps_ranges() {
        let f = some(&[1, 1, 2, 2, 2, 1]);
        assert_eq!(
            sig(&f, SignatureParams::plain()),
            vec![(1, 0, 2), (2, 2, 5), (1, 5, 6)]
        );
    }

    #[test]
    fn flicker_between_two_runs_of_one_symbol_is_removed() {
        let f = some(&[1, 1, 1, 1, 2, 1, 1, 1, 3, 3, 3, 3]);
        let p = SignatureParams {
            min_run: 3,
            max_gap: 0,
            sticky_margin: None,
        };
        assert_eq!(sig(&f, p), vec![(1, 0, 8), (3, 8, 12)]);
    }

    #[test]
    fn boundary_flicker_joins_the_longer_neighbour() {
        // 1111 2 3 33333 : the lone 2 goes to the 3s, which are longer.
        let f = some(&[1, 1, 1, 1, 2, 3, 3, 3, 3, 3]);
        let p = SignatureParams {
            min_run: 2,
            max_gap: 0,
            sticky_margin: None,
        };
        assert_eq!(sig(&f, p), vec![(1, 0, 4), (3, 4, 10)]);
    }

    #[test]
    fn short_gaps_are_absorbed_long_gaps_kept() {
        let mut f = some(&[1, 1, 1]);
        f.extend([None, None]);
        f.extend(some(&[2, 2, 2]));
        f.extend([None; 5]);
        f.extend(some(&[2, 2]));
        let p = SignatureParams {
            min_run: 1,
            max_gap: 2,
            sticky_margin: None,
        };
        assert_eq!(
            sig(&f, p),
            vec![(1, 0, 4), (2, 4, 8), (GAP, 8, 13), (2, 13, 15)]
        );
    }

    #[test]
    fn runs_cover_every_frame_in_order() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let n = rng.gen_range(0..80);
            let f: Vec<Option<u32>> = (0..n)
                .map(|_| (rng.gen_range(0..10) > 0).then(|| rng.gen_range(0..4)))
                .collect();
            for p in [
                SignatureParams::plain(),
                SignatureParams::default(),
                SignatureParams {
                    min_run: 6,
                    max_gap: 3,
                    sticky_margin: None,
                },
            ] {
                let s = Signature::build(&f, &p);
                let mut at = 0;
                for w in s.runs.windows(2) {
                    assert_ne!(w[0].symbol, w[1].symbol);
                }
                for r in &s.runs {
                    assert_eq!(r.start, at);
                    assert!(r.end > r.start);
                    at = r.end;
                }
                assert_eq!(at as usize, n);
            }
        }
    }
}
