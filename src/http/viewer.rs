//! The motion viewer (`GET /`): static files from `viewer/`, compiled into the binary so the
//! service needs nothing beside itself, and the page works offline on an intranet.
//!
//! For work on the page, `viewer.dir` (`MOCAPDB__VIEWER__DIR=viewer`) serves the files from disk
//! instead, so an edit shows on reload without a rebuild.

use super::{error::ApiError, AppState};
use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, HeaderValue};
use axum::response::{IntoResponse, Response};
use include_dir::{include_dir, Dir};

static VIEWER: Dir<'_> = include_dir!("$CARGO_MANIFEST_DIR/viewer");

/// The page loads and talks to nothing but this service, runs no inline script or style, and is
/// not framed by other sites.
const CSP: &str = "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; \
                   connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'none'; \
                   frame-ancestors 'none'";

/// `GET /`: the page.
pub async fn index(
    State(state): State<AppState>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    file(&state, "index.html", &headers).await
}

/// `GET /assets/{*path}`: its scripts, styles and icon.
pub async fn asset(
    State(state): State<AppState>,
    Path(path): Path<String>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    file(&state, &path, &headers).await
}

/// A file with an `ETag` of its contents; a matching `If-None-Match` is 304 (the page
/// revalidates on every load: `Cache-Control: no-cache`).
async fn file(state: &AppState, path: &str, headers: &HeaderMap) -> Result<Response, ApiError> {
    // Only plain relative names: no `..`, no absolute paths, no backslashes.
    let safe = !path.is_empty()
        && !path.starts_with('/')
        && !path.contains('\\')
        && path
            .split('/')
            .all(|part| !part.is_empty() && part != "." && part != "..");
    if !safe {
        return Err(ApiError::not_found(format!("no viewer file {path:?}")));
    }
    let bytes: Vec<u8> = match &state.viewer_dir {
        Some(dir) => tokio::fs::read(dir.join(path))
            .await
            .map_err(|_| ApiError::not_found(format!("no viewer file {path:?}")))?,
        None => VIEWER
            .get_file(path)
            .map(|f| f.contents().to_vec())
            .ok_or_else(|| ApiError::not_found(format!("no viewer file {path:?}")))?,
    };
    let cache = if state.viewer_dir.is_some() {
        "no-store"
    } else {
        // Embedded files change only with the binary; revalidate so an upgrade shows at once.
        "no-cache"
    };
    let tag = super::etag::of(&bytes);
    if super::etag::matches(headers, &tag) {
        let mut r = super::etag::not_modified(&tag);
        r.headers_mut()
            .insert(header::CACHE_CONTROL, HeaderValue::from_static(cache));
        return Ok(r);
    }
    Ok(super::etag::set(
        (
            [
                (
                    header::CONTENT_TYPE,
                    HeaderValue::from_static(content_type(path)),
                ),
                (header::CACHE_CONTROL, HeaderValue::from_static(cache)),
                (
                    header::X_CONTENT_TYPE_OPTIONS,
                    HeaderValue::from_static("nosniff"),
                ),
                (
                    header::CONTENT_SECURITY_POLICY,
                    HeaderValue::from_static(CSP),
                ),
            ],
            bytes,
        )
            .into_response(),
        &tag,
    ))
}

fn content_type(path: &str) -> &'static str {
    match path.rsplit('.').next().unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "svg" => "image/svg+xml",
        "png" => "image/png",
        "json" => "application/json",
        _ => "text/plain; charset=utf-8",
    }
}

/// Every embedded file's path (for tests).
pub fn embedded_files() -> Vec<String> {
    fn walk(d: &Dir<'_>, out: &mut Vec<String>) {
        for f in d.files() {
            out.push(f.path().display().to_string());
        }
        for sub in d.dirs() {
            walk(sub, out);
        }
    }
    let mut out = Vec::new();
    walk(&VIEWER, &mut out);
    out.sort();
    out
}
