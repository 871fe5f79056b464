//! The model endpoints: `GET /v1/model` (with its `bones`), its leaves and one leaf's mean, axes
//! and spread; [`ModelDerived`] holds what they compute once per served model.

use super::error::ApiError;
use super::export::round_01mm;
use super::served::Live;
use super::AppState;
use axum::extract::{Query, State};
use axum::Json;
use serde::Serialize;
use std::sync::Arc;

/// Constants of the loaded model that take a pass over its reference poses, computed once (on a
/// blocking worker) by the first request that needs them.
#[derive(Default)]
pub struct ModelDerived {
    /// A spanning tree over the poses for an unknown marker set: tens of milliseconds.
    bones: std::sync::OnceLock<crate::skeleton::Bones>,
    /// Per leaf, the standard deviation along each of its axes.
    leaf_stddev: std::sync::OnceLock<Vec<Vec<f32>>>,
}

impl ModelDerived {
    /// Both, computing what is missing on a blocking worker.
    async fn get(live: &Arc<Live>) -> Result<(&crate::skeleton::Bones, &[Vec<f32>]), ApiError> {
        let d = &live.derived;
        if d.bones.get().is_none() || d.leaf_stddev.get().is_none() {
            let live = live.clone();
            tokio::task::spawn_blocking(move || {
                let m = &live.model;
                live.derived.bones.get_or_init(|| {
                    crate::skeleton::bones_of(&m.labels, &m.profile.bones, &m.reference_poses)
                });
                live.derived.leaf_stddev.get_or_init(|| m.leaf_spreads_mm());
            })
            .await
            .map_err(|e| ApiError::internal(format!("worker failed: {e}")))?;
        }
        Ok((
            d.bones.get().expect("initialised above"),
            d.leaf_stddev.get().expect("initialised above"),
        ))
    }
}

/// `?body=` of the model endpoints: whose model (default: the first body's).
#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyQuery {
    /// A body's name (`GET /v1/bodies`).
    pub body: Option<String>,
}

/// The served generation of the body `q` names (the first when it names none).
fn live_of(state: &AppState, q: &BodyQuery) -> Result<Arc<Live>, ApiError> {
    Ok(state.bodies.chosen(q.body.as_deref())?.served.get())
}

/// The answer carries an `ETag` of its contents (a swapped model is another tag); a matching
/// `If-None-Match` is 304.
pub async fn model(
    State(state): State<AppState>,
    Query(q): Query<BodyQuery>,
    headers: axum::http::HeaderMap,
) -> Result<axum::response::Response, ApiError> {
    let live = live_of(&state, &q)?;
    let (bones, _) = ModelDerived::get(&live).await?;
    let m = &live.model;
    let frames: usize = m
        .trained_on
        .iter()
        .map(|t| t.frames - t.dropped_frames)
        .sum();
    let store = live.store();
    let gens = store.generations();
    let root = m.root.points();
    let body = serde_json::to_vec(&ModelAnswer {
        body: &m.profile.name,
        generation: live.generation(),
        previous_generation: gens.previous,
        fingerprint: store
            .generation_info(live.generation())?
            .map(|g| g.fingerprint),
        markers: &m.labels,
        principal_markers: m.principal_labels(),
        root_markers: root.iter().map(|&i| m.labels[i].clone()).collect(),
        leaves: m.tree.leaves.len(),
        leaves_above_tolerance: m.leaves_above_tolerance(),
        rigid_bones: m
            .rigid
            .bones
            .iter()
            .map(|b| {
                [
                    m.labels[b.a as usize].clone(),
                    m.labels[b.b as usize].clone(),
                ]
            })
            .collect(),
        depth: m.tree.depth(),
        tolerance_mm: m.params.tolerance_mm,
        dim: m.tree.dim,
        trained_on: TrainedOn {
            takes: m.trained_on.len(),
            frames,
            names: m.trained_on.iter().map(|t| t.name.clone()).collect(),
        },
        principal_indices: &m.principal_markers,
        root_indices: root,
        bones: &bones.pairs,
        bones_source: &bones.source,
        profile: ProfileAnswer {
            name: &m.profile.name,
            kind: &m.profile.kind,
            pairs: &m.profile.pairs,
        },
    })
    .map_err(|e| ApiError::internal(format!("the model's answer: {e}")))?;
    let tag = super::etag::of(&body);
    if super::etag::matches(&headers, &tag) {
        return Ok(super::etag::not_modified(&tag));
    }
    let r = (
        [(
            axum::http::header::CONTENT_TYPE,
            axum::http::HeaderValue::from_static("application/json"),
        )],
        body,
    );
    Ok(super::etag::set(
        axum::response::IntoResponse::into_response(r),
        &tag,
    ))
}

/// `GET /v1/model`'s answer.
#[derive(Serialize)]
struct ModelAnswer<'a> {
    /// The body whose model this is.
    body: &'a str,
    generation: crate::store::Generation,
    previous_generation: Option<crate::store::Generation>,
    fingerprint: Option<String>,
    markers: &'a [String],
    principal_markers: Vec<String>,
    root_markers: Vec<String>,
    leaves: usize,
    leaves_above_tolerance: usize,
    /// The bones estimates are held to ([`crate::model::rigid`]).
    rigid_bones: Vec<[String; 2]>,
    depth: usize,
    tolerance_mm: f64,
    dim: usize,
    trained_on: TrainedOn,
    principal_indices: &'a [usize],
    root_indices: Vec<usize>,
    bones: &'a [[usize; 2]],
    bones_source: &'a crate::skeleton::BoneSource,
    profile: ProfileAnswer<'a>,
}

#[derive(Serialize)]
struct TrainedOn {
    takes: usize,
    frames: usize,
    names: Vec<String>,
}

#[derive(Serialize)]
struct ProfileAnswer<'a> {
    name: &'a str,
    kind: &'a crate::profile::ProfileKind,
    pairs: &'a [[String; 2]],
}

/// `GET /v1/model/leaves`: one leaf.
#[derive(Serialize)]
pub struct LeafSummary {
    pub id: usize,
    pub depth: u16,
    pub frames: u32,
    pub max_error_mm: f32,
}

/// `GET /v1/model/leaves`.
#[derive(Serialize)]
pub struct LeafList {
    /// The body whose model this is.
    pub body: String,
    pub leaves: Vec<LeafSummary>,
}

/// `GET /v1/model/leaves`: every leaf of the tree, by id.
pub async fn model_leaves(
    State(state): State<AppState>,
    Query(q): Query<BodyQuery>,
) -> Result<Json<LeafList>, ApiError> {
    let live = live_of(&state, &q)?;
    let t = &live.model.tree;
    let leaves = t
        .leaves
        .iter()
        .enumerate()
        .map(|(id, l)| LeafSummary {
            id,
            depth: t.nodes[l.node as usize].depth,
            frames: l.frames,
            max_error_mm: l.max_error_mm,
        })
        .collect();
    Ok(Json(LeafList {
        body: live.model.profile.name.clone(),
        leaves,
    }))
}

/// A typed body (not `json!`), so the f32s print short.
#[derive(Serialize)]
pub struct LeafDetail {
    pub id: usize,
    pub depth: u16,
    pub frames: u32,
    pub max_error_mm: f32,
    pub labels: Vec<String>,
    pub mean: Vec<f32>,
    pub axes: Vec<Vec<f32>>,
    pub stddev_mm: Vec<f32>,
}

/// `GET /v1/model/leaves/{id}`: one leaf's linear model, in the model's local frame (root at
/// the origin, facing +X, Z up, mm): its mean pose, its `d` axes of variation (unit vectors over
/// all coordinates) and the standard deviation along each over the training poses it holds.
pub async fn model_leaf(
    State(state): State<AppState>,
    axum::extract::Path(id): axum::extract::Path<String>,
    Query(q): Query<BodyQuery>,
) -> Result<Json<LeafDetail>, ApiError> {
    let index = live_of(&state, &q)?;
    let n_leaves = index.model.tree.leaves.len();
    let id: usize = id
        .parse()
        .map_err(|_| ApiError::bad_request(format!("leaf id {id:?} is not a number")))?;
    if id >= n_leaves {
        return Err(ApiError::not_found(format!(
            "no leaf {id}: the model has leaves 0..{}",
            n_leaves.saturating_sub(1)
        )));
    }
    let stddev = ModelDerived::get(&index).await?.1[id].clone();
    let resp = tokio::task::spawn_blocking(move || {
        let m = &index.model;
        let leaf = &m.tree.leaves[id];
        let f = m.features();
        let d = leaf.basis.len() / f.max(1);
        LeafDetail {
            id,
            depth: m.tree.nodes[leaf.node as usize].depth,
            frames: leaf.frames,
            max_error_mm: leaf.max_error_mm,
            labels: m.labels.clone(),
            mean: leaf.mean.iter().map(|&v| round_01mm(v)).collect(),
            axes: (0..d)
                .map(|k| leaf.basis[k * f..(k + 1) * f].to_vec())
                .collect(),
            stddev_mm: stddev,
        }
    })
    .await
    .map_err(|e| ApiError::internal(format!("worker failed: {e}")))?;
    Ok(Json(resp))
}

/// One body of `GET /v1/bodies`.
#[derive(Serialize)]
pub struct BodyView {
    /// Its name (its model's profile): what `?body=` takes.
    pub name: String,
    /// `markers` (an optical marker set) or `skeleton` (the canonical humanoid).
    pub kind: crate::profile::ProfileKind,
    /// The first body answers requests that name none and carry nothing to tell by.
    pub default: bool,
    /// Whether it has a model (`false`: its takes wait for its first retrain; the model's
    /// fields are empty).
    pub model: bool,
    /// Takes it holds.
    pub takes: usize,
    /// The model generation served; `None` without a model.
    pub generation: Option<crate::store::Generation>,
    /// The model's points.
    pub markers: Vec<String>,
    /// Its principal markers.
    pub principal_markers: Vec<String>,
    /// Takes the model was trained on.
    pub trained_on_takes: usize,
}

/// `GET /v1/bodies`.
#[derive(Serialize)]
pub struct BodyList {
    /// The default body first.
    pub bodies: Vec<BodyView>,
}

/// `GET /v1/bodies`: the bodies the service holds, each with its model and its takes.
pub async fn bodies(State(state): State<AppState>) -> Result<Json<BodyList>, ApiError> {
    let lives: Vec<_> = state.bodies.all().iter().map(|b| b.served.get()).collect();
    let waiting = state.bodies.waiting();
    super::work::blocking(move || {
        let mut bodies = Vec::with_capacity(lives.len() + waiting.len());
        for (i, live) in lives.iter().enumerate() {
            let m = &live.model;
            bodies.push(BodyView {
                name: m.profile.name.clone(),
                kind: m.profile.kind,
                default: i == 0,
                model: true,
                takes: live.store().takes()?.len(),
                generation: Some(live.generation()),
                markers: m.labels.clone(),
                principal_markers: m.principal_labels(),
                trained_on_takes: m.trained_on.len(),
            });
        }
        for w in &waiting {
            bodies.push(BodyView {
                name: w.name.clone(),
                kind: w.kind,
                default: false,
                model: false,
                takes: w.store.takes()?.len(),
                generation: None,
                markers: Vec::new(),
                principal_markers: Vec::new(),
                trained_on_takes: 0,
            });
        }
        Ok(Json(BodyList { bodies }))
    })
    .await
}
