//! `POST /v1/search`: the k nearest subsequences to a query motion, from the n-gram index and,
//! by default, re-ranked by DTW over the candidates' feature trajectories
//! ([`crate::search::refine`]).

use super::body::{parse_json, read_json, take_from_frames, Bounds, FramesBody, Work};
use super::error::ApiError;
use super::takes::take_filter;
use super::work::{blocking, heavy};
use super::AppState;
use crate::search::refine::{self, Alignment, Features, RefineParams, RefineStats};
use crate::search::{Index, SearchParams};
use crate::store::TakeId;
use axum::extract::State;
use axum::Json;
use serde::{Deserialize, Serialize};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SearchBody {
    /// JSON frames (full marker set, or principal and root markers only).
    pub frames: Option<FramesBody>,
    /// Or a stored take, by id, with an optional frame range.
    pub take: Option<TakeId>,
    pub from: Option<usize>,
    pub to: Option<usize>,
    #[serde(default = "default_k")]
    pub k: usize,
    pub max_distance: Option<u32>,
    /// Index level to start at: 0 = leaves (finest), 1 = a coarser tree level.
    #[serde(default)]
    pub level: usize,
    /// Re-rank the index's candidates by DTW over feature trajectories (default on).
    #[serde(default = "default_true")]
    pub refine: bool,
    /// Index hits refined at most (default [`RefineParams::default`]'s).
    pub candidates: Option<usize>,
    /// Time budget of the refine step (ms); default [`DEFAULT_BUDGET_MS`].
    pub budget_ms: Option<f64>,
    /// Warp paths of the refined hits (default on).
    #[serde(default = "default_true")]
    pub align: bool,
    /// With `take`: never return the query's own take.
    #[serde(default)]
    pub exclude_self: bool,
    /// Only these takes are searched.
    pub takes: Option<Vec<TakeId>>,
    /// Only takes carrying all these tags (at most [`crate::store::MAX_TAG_FILTERS`]).
    #[serde(default)]
    pub tags: Vec<String>,
    /// Only takes whose name starts with this.
    pub name_prefix: Option<String>,
    /// The body searched; default: the stored take's, or the one the frames' labels name.
    #[serde(default)]
    pub body: Option<String>,
    /// Also search the query's mirror image (left and right swapped); hits that match it say
    /// `mirrored`. Refined searches only.
    #[serde(default)]
    pub mirror: bool,
    /// Compare only these parts of the body (`arms`, `legs`, `left_arm`, `right_arm`,
    /// `left_leg`, `right_leg`, `torso`, `head`: those the body has); at most
    /// [`MAX_PARTS`]. Refined searches only.
    #[serde(default)]
    pub parts: Vec<String>,
}

/// Most part names a search may list.
pub const MAX_PARTS: usize = crate::profile::PART_NAMES.len();

/// The refine step's time budget when a request gives none (ms).
pub const DEFAULT_BUDGET_MS: f64 = 20.0;
/// Most takes a request may restrict the search to.
pub const MAX_TAKES: usize = 10_000;

fn default_true() -> bool {
    true
}

/// Largest edit distance a search accepts (signatures of real queries are far shorter).
const MAX_DISTANCE: u32 = 10_000;

fn default_k() -> usize {
    5
}

#[derive(Debug, Serialize)]
pub struct SearchHit {
    pub take: TakeId,
    pub name: String,
    pub from: u32,
    pub to: u32,
    pub distance: u32,
    pub cost: f32,
    pub level: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dtw_cost: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alignment: Option<Alignment>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub edits: Option<String>,
    /// It matched the query's mirror image (`mirror: true`).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub mirrored: bool,
    /// With `parts`: each part's mean distance along the warp path (mm), best first.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub parts: Vec<PartMatch>,
}

/// How closely one part of the body matched along a hit's warp path.
#[derive(Debug, Serialize)]
pub struct PartMatch {
    pub part: String,
    /// Mean distance of the part's feature values along the warp path, mm.
    pub cost: f32,
}

/// Refinement's bounds, checked before any work; `parts` resolved against `index`'s body.
fn refine_params(index: &Index, b: &SearchBody) -> Result<Option<RefineParams>, ApiError> {
    let invalid = |m: String| ApiError::unprocessable("invalid_parameter", m);
    if !b.refine {
        if b.candidates.is_some() || b.budget_ms.is_some() || b.mirror || !b.parts.is_empty() {
            return Err(invalid(
                "candidates, budget_ms, mirror and parts apply to refined searches only".into(),
            ));
        }
        return Ok(None);
    }
    if b.parts.len() > MAX_PARTS {
        return Err(invalid(format!(
            "parts may list at most {MAX_PARTS} names; this body's parts are {}",
            index.part_names().join(", ")
        )));
    }
    let parts = index
        .parts_of(&b.parts)
        .map_err(|e| ApiError::unprocessable("unknown_part", e.to_string()))?;
    let d = RefineParams::default();
    let candidates = b.candidates.unwrap_or(d.candidates);
    if candidates == 0 || candidates > refine::MAX_CANDIDATES {
        return Err(invalid(format!(
            "candidates must be between 1 and {}",
            refine::MAX_CANDIDATES
        )));
    }
    let budget = b.budget_ms.unwrap_or(DEFAULT_BUDGET_MS);
    if !(budget.is_finite() && budget > 0.0 && budget <= refine::MAX_BUDGET_MS) {
        return Err(invalid(format!(
            "budget_ms must be above 0 and at most {}",
            refine::MAX_BUDGET_MS
        )));
    }
    Ok(Some(RefineParams {
        candidates,
        budget_ms: Some(budget),
        // Hits report their parts' costs along the warp path.
        align: b.align || !parts.is_empty(),
        parts,
        ..d
    }))
}

/// `POST /v1/search`: the k nearest subsequences to a query motion.
pub async fn search(
    State(state): State<AppState>,
    req: axum::extract::Request,
) -> Result<Json<SearchAnswer>, ApiError> {
    let bytes = read_json(req, &state).await?;
    let budget = state.request_memory;
    let large = bytes.len() > HEAVY_BODY_BYTES;
    let st = state.clone();
    let work = move || {
        // Parsed on a worker, under the request's memory budget.
        let primary = st.bodies.primary().served.get();
        let b: SearchBody = parse_json(
            &bytes,
            Bounds::for_work(budget, &primary.model, Work::Search),
        )?;
        drop(bytes);
        // Within one body: the one named, the stored take's, or the frames'.
        let index = match (&b.body, b.take, &b.frames) {
            (Some(name), _, _) => st.bodies.named(name)?.served.get(),
            (None, Some(id), _) => st.bodies.live_for_take(id)?,
            (None, None, Some(fb)) => st.bodies.of_frame_labels(&fb.labels).served.get(),
            _ => primary,
        };
        run(&index, b)
    };
    if large {
        heavy(&state, work).await
    } else {
        blocking(work).await
    }
}

/// A search body over this many bytes carries frames: it waits for a heavy slot
/// ([`AppState::heavy`]) like the other frame-parsing requests, so that the slots bound the
/// service's memory. Smaller bodies (a stored take's range, or a few frames) parse and search
/// on a blocking worker at once.
pub const HEAVY_BODY_BYTES: usize = 64 << 10;

impl From<crate::search::Hit> for SearchHit {
    fn from(h: crate::search::Hit) -> SearchHit {
        SearchHit {
            take: h.take,
            name: h.name,
            from: h.frames.start,
            to: h.frames.end,
            distance: h.distance,
            cost: h.cost,
            level: h.level,
            dtw_cost: h.dtw_cost,
            alignment: h.alignment,
            edits: h.edits,
            mirrored: h.mirrored,
            parts: h
                .parts
                .into_iter()
                .map(|(part, cost)| PartMatch { part, cost })
                .collect(),
        }
    }
}

/// The body's bounds on `k` and `max_distance`, and `exclude_self` only with a stored take.
fn check_limits(b: &SearchBody) -> Result<(), ApiError> {
    if b.k == 0 || b.k > 100 {
        return Err(ApiError::unprocessable(
            "invalid_parameter",
            "k must be between 1 and 100",
        ));
    }
    if b.max_distance.is_some_and(|e| e > MAX_DISTANCE) {
        return Err(ApiError::unprocessable(
            "invalid_parameter",
            format!("max_distance must be at most {MAX_DISTANCE}"),
        ));
    }
    Ok(())
}

/// The takes a search may return (`SearchParams::only`): the listed `takes`, narrowed by the
/// tag and name filter, which restricts the candidates before anything is ranked, so the k hits
/// are the k best of the takes it admits. `None`: every take.
fn admitted(index: &Index, b: &mut SearchBody) -> Result<Option<Vec<TakeId>>, ApiError> {
    if b.exclude_self && b.take.is_none() {
        return Err(ApiError::unprocessable(
            "invalid_parameter",
            "exclude_self needs a stored take as the query (`take`)",
        ));
    }
    let only = match b.takes.take() {
        Some(v) if v.len() > MAX_TAKES => {
            return Err(ApiError::unprocessable(
                "invalid_parameter",
                format!("takes may list at most {MAX_TAKES} takes"),
            ))
        }
        Some(mut v) => {
            v.sort_unstable();
            v.dedup();
            Some(v)
        }
        None => None,
    };
    let filter = take_filter(std::mem::take(&mut b.tags), b.name_prefix.take())?;
    if filter.is_empty() {
        return Ok(only);
    }
    let admitted = index.store().matching_takes(&filter)?;
    Ok(Some(match only {
        Some(listed) => admitted
            .into_iter()
            .filter(|id| listed.binary_search(id).is_ok())
            .collect(),
        None => admitted,
    }))
}

/// A query given as frames: classified like a take; with `mirror`, its mirror image too.
fn frames_query(index: &Index, fb: FramesBody, mirror: bool) -> Result<Query, ApiError> {
    let take = take_from_frames(fb, &index.model, "query")?;
    let q = index.query_of_take(&take, None)?;
    Ok(Query {
        sigs: index.signatures(&q.leaves),
        frames: q.leaves.len(),
        features: Some(q.features),
        mirrored: mirror.then(|| mirrored(index, &take, None)).transpose()?,
    })
}

/// The signatures and features of `take`'s mirror image (frames `range`).
fn mirrored(
    index: &Index,
    take: &crate::take::Take,
    range: Option<std::ops::Range<usize>>,
) -> Result<(Vec<crate::signature::Signature>, Features), ApiError> {
    let m = index.mirrored_query(take, range)?;
    Ok((index.signatures(&m.leaves), m.features))
}

/// A stored take's range as the query: its stored signatures cut to the range (the same
/// classification a decoded query would get, without decoding and classifying it again), and
/// for a refined search its stored features.
pub(in crate::http) fn stored_query(
    index: &Index,
    id: TakeId,
    from: Option<usize>,
    to: Option<usize>,
    refined: bool,
    mirror: bool,
) -> Result<Query, ApiError> {
    let Some(meta) = index.store().take(id)? else {
        return Err(ApiError::not_found(format!("no take with id {id}")));
    };
    let n = meta.frames as usize;
    let (from, to) = (from.unwrap_or(0), to.unwrap_or(n));
    if from >= to || to > n {
        return Err(ApiError::unprocessable(
            "invalid_range",
            format!("frames {from}..{to} are not a non-empty range of the take's {n} frames"),
        ));
    }
    let range = from as u32..to as u32;
    let mut sigs = Vec::new();
    for &level in index.levels() {
        let sig = index
            .signature(id, level)?
            .ok_or_else(|| ApiError::internal(format!("take {id} has no signature")))?;
        sigs.push(sig.slice(range.clone()));
    }
    let features = if refined {
        let stored = index.take_features(id)?.ok_or_else(|| {
            ApiError::unprocessable(
                "no_frames",
                format!("take {id} has no stored frames to refine with"),
            )
        })?;
        Some(stored.slice_frames(range))
    } else {
        None
    };
    // The mirror image needs the poses: the take decoded from its stored frames.
    let mirrored = if mirror {
        let take = index.decoded_take(id)?.ok_or_else(|| {
            ApiError::unprocessable(
                "no_frames",
                format!("take {id} has no stored frames to mirror"),
            )
        })?;
        Some(self::mirrored(index, &take, Some(from..to))?)
    } else {
        None
    };
    Ok(Query {
        sigs,
        frames: to - from,
        features,
        mirrored,
    })
}

/// The answer of `POST /v1/search`.
#[derive(Debug, Serialize)]
pub struct SearchAnswer {
    /// The body searched (its model's profile).
    pub body: String,
    pub hits: Vec<SearchHit>,
    pub query_signature: Vec<u32>,
    pub query_frames: usize,
    /// What refinement did; absent for an unrefined search.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub refine: Option<RefineReport>,
}

/// What refinement did ([`RefineStats`], with the index's filter time).
#[derive(Debug, Serialize)]
pub struct RefineReport {
    pub candidates: usize,
    pub regions: usize,
    pub aligned: usize,
    pub pruned_by_bound: usize,
    pub abandoned: usize,
    pub budget_exhausted: bool,
    pub filter_ms: f64,
    pub refine_ms: f64,
}

/// A search's query resolved: its signatures (one per index level), its length in frames and,
/// for a refined search, its feature trajectory.
pub(in crate::http) struct Query {
    pub sigs: Vec<crate::signature::Signature>,
    pub frames: usize,
    pub features: Option<Features>,
    /// With `mirror`: the signatures and features of the query's mirror image.
    pub mirrored: Option<(Vec<crate::signature::Signature>, Features)>,
}

fn run(index: &Index, mut b: SearchBody) -> Result<Json<SearchAnswer>, ApiError> {
    check_limits(&b)?;
    let refine = refine_params(index, &b)?;
    let only = admitted(index, &mut b)?;
    let params = SearchParams {
        k: b.k,
        max_distance: b.max_distance,
        level: b.level,
        exclude: b.take.filter(|_| b.exclude_self).into_iter().collect(),
        only,
        refine,
        ..Default::default()
    };
    let refined = params.refine.is_some();
    let q = match (b.frames, b.take) {
        (Some(fb), None) => frames_query(index, fb, b.mirror)?,
        (None, Some(id)) => stored_query(index, id, b.from, b.to, refined, b.mirror)?,
        _ => {
            return Err(ApiError::bad_request(
                "give exactly one of `frames` (JSON frames) or `take` (a stored take's id, with optional from/to)",
            ))
        }
    };
    if refined
        && q.features
            .as_ref()
            .is_some_and(|f| f.len() > refine::MAX_QUERY_ROWS)
    {
        return Err(ApiError::unprocessable(
            "query_too_long",
            format!(
                "a refined query is at most {} feature rows ({:.0} s of motion); search a shorter range or set refine to false",
                refine::MAX_QUERY_ROWS,
                refine::MAX_QUERY_ROWS as f64 / index.feature_fps()
            ),
        ));
    }
    let result = match (&q.mirrored, &q.features) {
        (Some((ms, mf)), Some(f)) => index.search_mirrored((&q.sigs, f), (ms, mf), &params)?,
        _ => index.search_with(&q.sigs, q.features.as_ref(), &params)?,
    };
    let refine = result.stats.refine.map(|r: RefineStats| RefineReport {
        candidates: r.candidates,
        regions: r.regions,
        aligned: r.aligned,
        pruned_by_bound: r.pruned_by_bound,
        abandoned: r.abandoned,
        budget_exhausted: r.budget_exhausted,
        filter_ms: result.stats.filter_ms.unwrap_or(0.0),
        refine_ms: r.ms,
    });
    let hits = result.hits.into_iter().map(SearchHit::from).collect();
    Ok(Json(SearchAnswer {
        body: index.model.profile.name.clone(),
        hits,
        query_signature: q.sigs.first().map(|s| s.symbols()).unwrap_or_default(),
        query_frames: q.frames,
        refine,
    }))
}
