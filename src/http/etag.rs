//! Entity tags: `ETag` on answers that only change when what they are made from changes, and
//! `If-None-Match` answered with 304 Not Modified before the answer is made.
//!
//! A tag is a hash of everything the answer's bytes depend on (the caller names them), plus the
//! service's version (a new writer may print the same data differently). Tags are weak
//! (`W/"…"`): the compression layer may gzip the same answer on the way out (by
//! `Accept-Encoding`), and a strong tag would then name two different byte sequences; weak
//! comparison is what `If-None-Match` uses anyway, and nothing here serves byte ranges.

use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use std::hash::{Hash, Hasher};

/// The weak tag (`W/"…"`, 16 hex digits) of an answer made from `inputs`.
pub fn of(inputs: impl Hash) -> String {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    env!("CARGO_PKG_VERSION").hash(&mut h);
    inputs.hash(&mut h);
    format!("W/\"{:016x}\"", h.finish())
}

/// Whether the request's `If-None-Match` names `tag` (or is `*`), by weak comparison (RFC 9110:
/// `W/"x"` and `"x"` match).
pub fn matches(headers: &HeaderMap, tag: &str) -> bool {
    let tag = tag.strip_prefix("W/").unwrap_or(tag);
    headers
        .get_all(header::IF_NONE_MATCH)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .map(str::trim)
        .any(|t| t == "*" || t.strip_prefix("W/").unwrap_or(t) == tag)
}

/// 304 Not Modified carrying the tag, no body.
pub fn not_modified(tag: &str) -> Response {
    let mut r = StatusCode::NOT_MODIFIED.into_response();
    if let Ok(v) = HeaderValue::from_str(tag) {
        r.headers_mut().insert(header::ETAG, v);
    }
    r
}

/// Puts `tag` on `r` as its `ETag`.
pub fn set(mut r: Response, tag: &str) -> Response {
    if let Ok(v) = HeaderValue::from_str(tag) {
        r.headers_mut().insert(header::ETAG, v);
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_follow_their_inputs_and_if_none_match_lists_are_read() {
        let a = of(("take", 1u64, 7u32));
        assert_eq!(a, of(("take", 1u64, 7u32)));
        assert_ne!(a, of(("take", 1u64, 8u32)));
        let mut h = HeaderMap::new();
        assert!(!matches(&h, &a));
        h.insert(
            header::IF_NONE_MATCH,
            HeaderValue::from_str(&format!("\"x\", {}", a.trim_start_matches("W/"))).unwrap(),
        );
        assert!(matches(&h, &a));
        assert!(!matches(&h, "\"y\""));
        h.insert(header::IF_NONE_MATCH, HeaderValue::from_static("*"));
        assert!(matches(&h, "\"anything\""));
    }
}
