//! `GET /v1/takes/{id}/frames?format=bvh`: a skeleton take as BVH. A take uploaded as BVH comes
//! back from its original ([`from_original`]: its hierarchy as uploaded, the rows cut to the
//! range and resampled to the rate, [`crate::formats::bvh_write::cut`]); any other skeleton
//! take (ASF/AMC, JSON joint positions, no original kept) from its joint positions as the
//! canonical humanoid ([`super::render`], [`crate::formats::bvh_write::from_positions`]). A
//! take of a marker body has no rotations to give: 422 `not_a_skeleton` ([`check_skeleton`]).

use super::{Format, Request};
use crate::formats::{bvh, bvh_write};
use crate::http::error::ApiError;
use crate::http::AppState;
use crate::model::Model;
use crate::profile::skeleton::REQUIRED;
use crate::store::TakeId;

/// The BVH of take `id` (of `frames` frames) made from its original BVH for `req`, and its
/// file name; `None` when the take has no original BVH. Bounded like every export (422
/// `export_too_large`, `original_too_large`) before the original is decompressed and before
/// its rows are read.
pub(in crate::http) fn from_original(
    state: &AppState,
    store: &crate::store::Store,
    id: TakeId,
    frames: usize,
    req: &Request,
    budget: usize,
) -> Result<Option<(Vec<u8>, String)>, ApiError> {
    let is_bvh = crate::ingest::original_summary_in(store, id)?.is_some_and(|o| o.format == "bvh");
    if !is_bvh {
        return Ok(None);
    }
    let stored = crate::http::originals::load(store, id, state.keep_originals)?;
    let held = stored.raw().saturating_add(stored.bytes.len());
    let o = stored.open(id, 1, budget)?;
    let name = stored.meta.name.clone();
    drop(stored);
    let internal = |what: String| ApiError::internal(format!("take {id}: its original {what}"));
    let file = o
        .part("file")
        .ok_or_else(|| internal("has no file part".into()))?;
    let d = bvh::declared_size(&name, file).map_err(|e| internal(e.to_string()))?;
    // Three channels answer like one point of the other formats; the rows read are f64.
    let rows = frames.saturating_mul(d.channels).saturating_mul(8);
    req.check_size(
        Format::Bvh,
        d.channels.div_ceil(3),
        frames,
        held.saturating_add(rows),
        budget,
        false,
    )?;
    let m = bvh::read_motion(&name, file).map_err(|e| internal(e.to_string()))?;
    if m.frames() != frames {
        return Err(internal(format!(
            "has {} rows, the take {frames} frames",
            m.frames()
        )));
    }
    let cut = bvh_write::cut(&m, req.source_fps, req.from, req.to, req.plan);
    Ok(Some((bvh_write::write(&cut), file_name(&name))))
}

/// The download name of take `name`'s BVH.
pub(super) fn file_name(name: &str) -> String {
    format!("{}.bvh", name.replace(['"', '\\', '/'], ""))
}

/// 422 `not_a_skeleton` unless `model`'s points are joints of the canonical humanoid (with its
/// pelvis and hips), which a BVH can be written from.
pub(in crate::http) fn check_skeleton(model: &Model, id: TakeId) -> Result<(), ApiError> {
    let has = |j: &&str| model.labels.iter().any(|l| l == *j);
    if REQUIRED.iter().all(has) {
        return Ok(());
    }
    Err(not_a_skeleton(format!(
        "take {id} is a take of the marker body {:?} ({} points such as {}), not a skeleton: \
         a BVH is a skeleton's joint rotations, and markers have none. Export it as c3d, trc \
         or csv",
        model.profile.name,
        model.labels.len(),
        model
            .labels
            .iter()
            .take(4)
            .cloned()
            .collect::<Vec<_>>()
            .join(" ")
    )))
}

/// The 422 of a take BVH cannot be written for.
pub(super) fn not_a_skeleton(message: String) -> ApiError {
    ApiError::unprocessable("not_a_skeleton", message)
}
