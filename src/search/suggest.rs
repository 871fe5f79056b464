//! Tags suggested for a take from the tags of its nearest tagged takes (issue 28).
//!
//! The nearest takes come from the refined search ([`crate::search::Index::search_with`], one
//! hit per take); this module is the vote: a k-nearest-neighbour classifier weighted by rank,
//! the nearest take counting 1, the second 1/2, the third 1/3. With the default k = 5 the
//! nearest take's tags win unless three of the other four agree on another, so the answer is
//! the 1-nearest-neighbour rule (the time-series classification standard) where the
//! neighbourhood is split, and the neighbourhood's where it is not. Ranks, not costs, weigh the
//! votes: refined costs are in mm of feature distance and their scale differs between bodies
//! and motions, ranks do not.
//!
//! A suggestion's confidence is the share of the vote its tag got (1: every neighbour carries
//! it). Nothing here writes: a suggestion is applied by `PATCH /v1/takes/{id}` only.

use super::refine::{Features, RefineParams};
use super::{Index, Result, SearchParams};
use crate::signature::Signature;
use crate::store::TakeId;
use serde::Serialize;

/// Most neighbours a suggestion may be drawn from.
pub const MAX_NEIGHBOURS: usize = 50;

/// One of the nearest tagged takes, nearest first.
#[derive(Debug, Clone, Serialize)]
pub struct Neighbour {
    /// The take's id.
    pub take: TakeId,
    /// The take's name.
    pub name: String,
    /// The refined search's cost of the match (mm per query row), or the index's when the
    /// search was not refined.
    pub cost: f32,
    /// The take's tags.
    pub tags: Vec<String>,
}

/// A tag suggested by the vote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Suggestion {
    /// The tag.
    pub tag: String,
    /// Share of the rank-weighted vote, in (0, 1].
    pub confidence: f64,
    /// The neighbours carrying the tag, nearest first.
    pub from: Vec<TakeId>,
}

/// The tags of `neighbours` (nearest first), each with its share of the rank-weighted vote,
/// best first (ties: the tag of the nearer take first, then by name). Tags in `held` (the take's
/// own) are not suggested.
pub fn vote(neighbours: &[Neighbour], held: &[String]) -> Vec<Suggestion> {
    let weight = |rank: usize| 1.0 / (rank + 1) as f64;
    let total: f64 = (0..neighbours.len()).map(weight).sum();
    // (tag, weight, nearest rank, takes): few tags per take, a handful of takes.
    let mut tally: Vec<(&str, f64, usize, Vec<TakeId>)> = Vec::new();
    for (rank, n) in neighbours.iter().enumerate() {
        for tag in &n.tags {
            if held.contains(tag) {
                continue;
            }
            match tally.iter_mut().find(|t| t.0 == tag) {
                Some(t) if !t.3.contains(&n.take) => {
                    t.1 += weight(rank);
                    t.3.push(n.take);
                }
                Some(_) => {}
                None => tally.push((tag, weight(rank), rank, vec![n.take])),
            }
        }
    }
    tally.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.2.cmp(&b.2)).then(a.0.cmp(b.0)));
    tally
        .into_iter()
        .map(|(tag, w, _, from)| Suggestion {
            tag: tag.to_string(),
            confidence: w / total,
            from,
        })
        .collect()
}

/// The nearest tagged takes of a query and the tags they suggest.
#[derive(Debug, Clone, Serialize)]
pub struct Suggested {
    /// Takes carrying a tag that the search could return (the query's own excluded).
    pub tagged_takes: usize,
    /// The nearest of them, nearest first.
    pub neighbours: Vec<Neighbour>,
    /// Their tags by [`vote`], best first.
    pub suggestions: Vec<Suggestion>,
}

impl Index {
    /// The `k` nearest tagged takes to the query `(sigs, features)` by the search refined
    /// with `refine` (one hit per take; `own`, the query's take, excluded and its tags not
    /// suggested) and their tags' [`vote`]. No tagged take: no neighbours, no suggestion.
    pub fn suggest(
        &self,
        (sigs, features): (&[Signature], &Features),
        k: usize,
        own: Option<TakeId>,
        refine: RefineParams,
    ) -> Result<Suggested> {
        let tagged: Vec<TakeId> = self
            .store()
            .tagged_takes()?
            .into_iter()
            .filter(|&t| Some(t) != own)
            .collect();
        let tagged_takes = tagged.len();
        let held = match own {
            Some(id) => self.store().take_attrs(id)?.tags,
            None => Vec::new(),
        };
        if tagged.is_empty() || k == 0 {
            return Ok(Suggested {
                tagged_takes,
                neighbours: Vec::new(),
                suggestions: Vec::new(),
            });
        }
        let params = SearchParams {
            k: k.min(MAX_NEIGHBOURS),
            exclude: own.into_iter().collect(),
            only: Some(tagged),
            refine: Some(RefineParams {
                align: false,
                ..refine
            }),
            ..SearchParams::default()
        };
        let hits = self.search_with(sigs, Some(features), &params)?.hits;
        let mut neighbours: Vec<Neighbour> = Vec::with_capacity(hits.len());
        for h in hits {
            if neighbours.iter().any(|n| n.take == h.take) {
                continue;
            }
            neighbours.push(Neighbour {
                take: h.take,
                tags: self.store().take_attrs(h.take)?.tags,
                name: h.name,
                cost: h.dtw_cost.unwrap_or(h.cost),
            });
        }
        let suggestions = vote(&neighbours, &held);
        Ok(Suggested {
            tagged_takes,
            neighbours,
            suggestions,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn n(take: TakeId, tags: &[&str]) -> Neighbour {
        Neighbour {
            take,
            name: format!("t{take}"),
            cost: take as f32,
            tags: tags.iter().map(|t| t.to_string()).collect(),
        }
    }

    #[test]
    fn the_nearest_take_wins_unless_three_others_agree() {
        let split = [
            n(1, &["walk"]),
            n(2, &["run"]),
            n(3, &["run"]),
            n(4, &["jump"]),
            n(5, &["bow"]),
        ];
        let v = vote(&split, &[]);
        assert_eq!(v[0].tag, "walk");
        assert_eq!(v[1].tag, "run");
        assert_eq!(v[1].from, vec![2, 3]);
        let agreed = [
            n(1, &["walk"]),
            n(2, &["run"]),
            n(3, &["run"]),
            n(4, &["run"]),
            n(5, &["bow"]),
        ];
        assert_eq!(vote(&agreed, &[])[0].tag, "run");
    }

    #[test]
    fn confidences_are_shares_of_the_vote_and_held_tags_are_not_suggested() {
        let all = [n(1, &["walk", "tired"]), n(2, &["walk"]), n(3, &["walk"])];
        let v = vote(&all, &[]);
        assert_eq!(v[0].tag, "walk");
        assert!((v[0].confidence - 1.0).abs() < 1e-12, "{v:?}");
        let total = 1.0 + 0.5 + 1.0 / 3.0;
        assert!((v[1].confidence - 1.0 / total).abs() < 1e-12, "{v:?}");
        let v = vote(&all, &["walk".to_string()]);
        assert_eq!(v.len(), 1);
        assert_eq!(v[0].tag, "tired");
        assert!(vote(&[], &[]).is_empty());
    }

    #[test]
    fn a_tag_listed_twice_on_one_take_counts_once() {
        let v = vote(&[n(1, &["walk", "walk"]), n(2, &["run"])], &[]);
        assert_eq!(v[0].from, vec![1]);
        assert!((v[0].confidence - 1.0 / 1.5).abs() < 1e-12, "{v:?}");
    }
}
