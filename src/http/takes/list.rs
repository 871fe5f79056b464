//! `GET /v1/takes`: the listing, its filters (shared with `POST /v1/search`) and its cursor.

use super::{invalid_tags, summary, TakeSummary};
use crate::http::error::ApiError;
use crate::http::work::blocking;
use crate::http::AppState;
use crate::store::TakeId;
use axum::extract::{Query, State};
use axum::Json;
use serde::Serialize;

/// Longest `name_prefix` a filter takes, in bytes.
pub const MAX_NAME_PREFIX_BYTES: usize = 256;

/// A listing's or a search's take filter, checked: at most
/// [`crate::store::MAX_TAG_FILTERS`] tags, each a valid tag, and a prefix of at most
/// [`MAX_NAME_PREFIX_BYTES`].
pub(in crate::http) fn take_filter(
    tags: Vec<String>,
    name_prefix: Option<String>,
) -> Result<crate::store::TakeFilter, ApiError> {
    use crate::store::MAX_TAG_FILTERS;
    if tags.len() > MAX_TAG_FILTERS {
        return Err(invalid_tags(format!(
            "{} tags in the filter: at most {MAX_TAG_FILTERS}",
            tags.len()
        )));
    }
    let mut tags = tags;
    for t in &tags {
        if let Some(p) = crate::store::tag_problem(t) {
            return Err(invalid_tags(p));
        }
    }
    tags.sort_unstable();
    tags.dedup();
    if name_prefix
        .as_ref()
        .is_some_and(|p| p.len() > MAX_NAME_PREFIX_BYTES)
    {
        return Err(ApiError::unprocessable(
            "invalid_parameter",
            format!("name_prefix is at most {MAX_NAME_PREFIX_BYTES} bytes"),
        ));
    }
    Ok(crate::store::TakeFilter { tags, name_prefix })
}

/// Most takes one page of `GET /v1/takes` holds.
pub const MAX_PAGE: usize = 1000;

/// `GET /v1/takes`'s parameters.
#[derive(Debug, Default)]
pub struct ListQuery {
    pub offset: Option<usize>,
    pub limit: usize,
    /// Takes after this one (the `next` of the page before).
    pub after: Option<TakeId>,
    pub filter: crate::store::TakeFilter,
    /// Only this body's takes.
    pub body: Option<String>,
}

impl ListQuery {
    /// From the query's pairs: `tag` (repeated, or comma-separated; `tags` too), `name_prefix`,
    /// `limit` (1 to [`MAX_PAGE`], default 50), and `cursor` or `offset` (not both).
    fn parse(pairs: Vec<(String, String)>) -> Result<ListQuery, ApiError> {
        let number = |k: &str, v: &str| {
            v.parse::<usize>()
                .map_err(|_| ApiError::bad_request(format!("{k}={v:?} is not a count")))
        };
        let (mut q, mut tags, mut prefix) = (
            ListQuery {
                limit: 50,
                ..Default::default()
            },
            Vec::new(),
            None,
        );
        for (k, v) in pairs {
            match k.as_str() {
                "tag" | "tags" => {
                    for t in v.split(',').map(str::trim).filter(|t| !t.is_empty()) {
                        if tags.len() == crate::store::MAX_TAG_FILTERS {
                            return Err(invalid_tags(format!(
                                "more than {} tags in the filter",
                                crate::store::MAX_TAG_FILTERS
                            )));
                        }
                        tags.push(t.to_string());
                    }
                }
                "name_prefix" => prefix = Some(v),
                "limit" => q.limit = number(&k, &v)?,
                "offset" => q.offset = Some(number(&k, &v)?),
                "cursor" => q.after = Some(parse_cursor(&v)?),
                "body" => q.body = Some(v),
                other => {
                    return Err(ApiError::bad_request(format!(
                        "unknown parameter {other:?}: GET /v1/takes takes tag, name_prefix, body, limit, cursor or offset"
                    )))
                }
            }
        }
        if q.limit == 0 || q.limit > MAX_PAGE {
            return Err(ApiError::bad_request(format!(
                "limit must be between 1 and {MAX_PAGE}"
            )));
        }
        if q.offset.is_some() && q.after.is_some() {
            return Err(ApiError::bad_request(
                "give cursor or offset, not both (cursor is the one stable under inserts and deletes)",
            ));
        }
        q.filter = take_filter(tags, prefix)?;
        Ok(q)
    }
}

/// A cursor names the last take of a page. Opaque to clients: a version letter and the id.
fn cursor_of(id: TakeId) -> String {
    format!("t{id:x}")
}

fn parse_cursor(c: &str) -> Result<TakeId, ApiError> {
    c.strip_prefix('t')
        .filter(|h| !h.is_empty() && h.len() <= 8)
        .and_then(|h| TakeId::from_str_radix(h, 16).ok())
        .ok_or_else(|| {
            ApiError::bad_request(format!(
                "cursor {c:?} is not one this service gave (pass a page's `next` as it is)"
            ))
        })
}

#[derive(Debug, Serialize)]
pub struct TakeList {
    pub takes: Vec<TakeSummary>,
    /// Takes the filter admits, over all pages.
    pub total: usize,
    pub offset: usize,
    pub limit: usize,
    /// The cursor of the next page; `null` on the last one.
    pub next: Option<String>,
}

/// `GET /v1/takes?tag=&name_prefix=&limit=&cursor=` (or `offset=`): the takes the filter
/// admits, in id order. Ids only grow and are never reused, so a cursor (the last id of a
/// page) is stable under concurrent inserts (they come on later pages) and deletes (no take
/// moves); an offset is not.
pub async fn list(
    State(state): State<AppState>,
    Query(pairs): Query<Vec<(String, String)>>,
) -> Result<Json<TakeList>, ApiError> {
    let p = ListQuery::parse(pairs)?;
    // One id space across the bodies: their takes merged in id order.
    let lives = state.bodies.holders(p.body.as_deref())?;
    blocking(move || {
        let mut ids: Vec<(TakeId, usize)> = Vec::new();
        for (i, live) in lives.iter().enumerate() {
            ids.extend(
                live.store()
                    .matching_takes(&p.filter)?
                    .into_iter()
                    .map(|id| (id, i)),
            );
        }
        ids.sort_unstable();
        let total = ids.len();
        let start = match (p.after, p.offset) {
            (Some(after), _) => ids.partition_point(|&(id, _)| id <= after),
            (None, offset) => offset.unwrap_or(0).min(total),
        };
        let page = &ids[start..(start + p.limit).min(total)];
        let mut takes = Vec::with_capacity(page.len());
        for &(id, i) in page {
            // A take deleted since the ids were read is left out.
            let holder = &lives[i];
            if let Some(m) = holder.store().take(id)? {
                takes.push(summary(holder, id, m)?);
            }
        }
        let next = (start + page.len() < total)
            .then(|| page.last().map(|&(id, _)| cursor_of(id)))
            .flatten();
        Ok(Json(TakeList {
            takes,
            total,
            offset: start,
            limit: p.limit,
            next,
        }))
    })
    .await
}
