//! The HTTP/JSON service: the only module that knows axum and the wire format.
//!
//! The principal function is [`router`], which builds the axum `Router` over an [`AppState`];
//! [`serve`] binds it and runs it until SIGTERM/Ctrl-C. CPU-heavy handlers run on
//! `spawn_blocking` so the async workers stay free for I/O.

pub mod config;
pub mod error;
mod files;
pub mod metrics;
mod routes;
mod takes;
pub mod viewer;
pub use routes::ModelDerived;

use crate::search::Index;
use axum::extract::{MatchedPath, Request, State};
use axum::http::{header, HeaderValue, Method};
use axum::middleware::{self, Next};
use axum::response::Response;
use axum::routing::{get, post};
use axum::Router;
use error::ApiError;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tower_http::compression::CompressionLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;

/// What every handler can reach.
#[derive(Clone)]
pub struct AppState {
    /// The store, its search index and the model it was built with.
    pub index: Arc<Index>,
    pub metrics: Arc<metrics::Metrics>,
    /// Bearer tokens accepted on write endpoints; empty means writes are open.
    pub tokens: Arc<Vec<String>>,
    /// Held across a write's name check, store write and in-memory index update, so that two
    /// concurrent writes of one name cannot interleave.
    pub writes: Arc<std::sync::Mutex<()>>,
    /// Serve the viewer's files from this folder instead of the embedded copy (page work).
    pub viewer_dir: Option<Arc<std::path::Path>>,
    /// What the model endpoints derive from the model, computed on first use.
    pub derived: Arc<routes::ModelDerived>,
    /// Permits for the CPU- and memory-heavy requests (ingest, import, compress, estimate):
    /// at most this many run at once; the rest wait for a permit until the request timeout
    /// (503). A permit is held by the worker, so a request abandoned at the timeout still
    /// counts until its work ends. Reads (list, fetch, frames, search) do not take one.
    pub heavy: Arc<tokio::sync::Semaphore>,
    /// How uploads are read unless a request says otherwise (`[import]` of the settings, for
    /// the served model).
    pub import: Arc<crate::import::ImportOptions>,
}

/// `server.max_heavy_requests`, with 0 meaning two per core: part of each request (parsing the
/// body, writing the response) runs outside the permit, so one per core left the cores idle
/// (BENCHMARKS.md, "Heavy-request slots").
pub fn heavy_permits(configured: usize) -> usize {
    if configured > 0 {
        configured
    } else {
        2 * std::thread::available_parallelism().map_or(1, |n| n.get())
    }
}

/// Every route: (path, methods). The router is built from this table, and a test checks it
/// against `openapi.yaml`, so the code and the spec cannot drift apart.
pub const ROUTES: &[(&str, &[&str])] = &[
    ("/", &["get"]),
    ("/assets/{path}", &["get"]),
    ("/healthz", &["get"]),
    ("/readyz", &["get"]),
    ("/metrics", &["get"]),
    ("/v1/model", &["get"]),
    ("/v1/model/leaves", &["get"]),
    ("/v1/model/leaves/{id}", &["get"]),
    ("/v1/estimate", &["post"]),
    ("/v1/takes", &["get", "post"]),
    ("/v1/takes/{id}", &["get", "delete"]),
    ("/v1/takes/{id}/frames", &["get"]),
    ("/v1/takes/{id}/signature", &["get"]),
    ("/v1/import", &["post"]),
    ("/v1/compress", &["post"]),
    ("/v1/search", &["post"]),
];

fn handlers(path: &str) -> axum::routing::MethodRouter<AppState> {
    match path {
        "/" => get(viewer::index),
        "/assets/{path}" => get(viewer::asset),
        "/healthz" => get(routes::healthz),
        "/readyz" => get(routes::readyz),
        "/metrics" => get(routes::metrics),
        "/v1/model" => get(routes::model),
        "/v1/model/leaves" => get(routes::model_leaves),
        "/v1/model/leaves/{id}" => get(routes::model_leaf),
        "/v1/estimate" => post(routes::estimate),
        "/v1/takes" => get(takes::list).post(takes::ingest),
        "/v1/takes/{id}" => get(takes::get_take).delete(takes::delete_take),
        "/v1/takes/{id}/frames" => get(takes::frames),
        "/v1/takes/{id}/signature" => get(takes::signature),
        "/v1/import" => post(files::import),
        "/v1/compress" => post(files::compress),
        "/v1/search" => post(takes::search),
        other => unreachable!("route {other} is in ROUTES but has no handlers"),
    }
}

/// The service's routes and middleware.
pub fn router(state: AppState, body_limit_bytes: usize, timeout: Duration) -> Router {
    let mut reads = Router::new();
    for (path, _) in ROUTES {
        // `{path}` of the assets route spans slashes (axum's `{*path}`).
        let pattern = path.replace("{path}", "{*path}");
        reads = reads.route(&pattern, handlers(path));
    }
    let x_request_id = header::HeaderName::from_static("x-request-id");
    reads
        .fallback(routes::not_found)
        .layer(middleware::from_fn_with_state(state.clone(), require_token))
        .layer(middleware::map_response(json_errors))
        .layer(middleware::from_fn_with_state(state.clone(), track))
        .layer(axum::extract::DefaultBodyLimit::max(body_limit_bytes))
        .layer(middleware::from_fn_with_state(timeout, deadline))
        .layer(CompressionLayer::new().gzip(true))
        .layer(TraceLayer::new_for_http().make_span_with(|req: &Request| {
            let id = req
                .headers()
                .get("x-request-id")
                .and_then(|v| v.to_str().ok())
                .unwrap_or("-");
            tracing::info_span!("request", method = %req.method(), uri = %req.uri(), request_id = %id)
        }))
        .layer(PropagateRequestIdLayer::new(x_request_id.clone()))
        .layer(SetRequestIdLayer::new(x_request_id, MakeRequestUuid))
        .with_state(state)
}

/// Every error is the `{"error": {code, message}}` body: axum's own rejections (a query string
/// that does not parse, a method a route lacks) come as plain text or empty, and are rewritten
/// here, keeping their status and headers (such as `Allow`).
async fn json_errors(resp: Response) -> Response {
    use axum::response::IntoResponse;
    let status = resp.status();
    let json = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|c| c.starts_with("application/json"));
    if json || !(status.is_client_error() || status.is_server_error()) {
        return resp;
    }
    let (parts, body) = resp.into_parts();
    let text = axum::body::to_bytes(body, 64 << 10)
        .await
        .map(|b| String::from_utf8_lossy(&b).trim().to_string())
        .unwrap_or_default();
    let message = if text.is_empty() {
        status
            .canonical_reason()
            .unwrap_or("error")
            .to_ascii_lowercase()
    } else {
        text
    };
    let code = match status.as_u16() {
        400 => "bad_request",
        404 => "not_found",
        405 => "method_not_allowed",
        413 => "body_too_large",
        415 => "unsupported_media_type",
        _ => "error",
    };
    let mut out = ApiError::new(status, code, message).into_response();
    for (name, value) in parts.headers.iter() {
        if name != header::CONTENT_TYPE && name != header::CONTENT_LENGTH {
            out.headers_mut().insert(name.clone(), value.clone());
        }
    }
    out
}

/// Answers 503 with an error body naming the limit when a request runs past `limit` (the
/// handler's future is dropped; work already on a blocking worker runs to its end).
async fn deadline(State(limit): State<Duration>, req: Request, next: Next) -> Response {
    use axum::response::IntoResponse;
    match tokio::time::timeout(limit, next.run(req)).await {
        Ok(resp) => resp,
        Err(_) => ApiError::new(
            axum::http::StatusCode::SERVICE_UNAVAILABLE,
            "timeout",
            format!(
                "the request took longer than {:.1} s and was abandoned; the service is busy or \
                 the request too large (server.request_timeout_secs, server.max_heavy_requests)",
                limit.as_secs_f64()
            ),
        )
        .into_response(),
    }
}

/// Counts and times every request by its route pattern (not its raw path, which would let ids
/// explode the label set).
async fn track(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_string())
        .unwrap_or_else(|| "unmatched".to_string());
    let method = req.method().clone();
    let start = Instant::now();
    let resp = next.run(req).await;
    state.metrics.record(
        method.as_str(),
        &route,
        resp.status().as_u16(),
        start.elapsed().as_secs_f64(),
    );
    resp
}

/// Rejects a write without a valid bearer token, when tokens are configured. Compared in
/// constant time so response timing does not leak how much of a token matched.
pub async fn require_token(State(state): State<AppState>, req: Request, next: Next) -> Response {
    use axum::response::IntoResponse;
    use subtle::ConstantTimeEq;
    // Search and estimate are reads that carry a body; only ingest and delete change the store.
    let writes = (*req.method() == Method::POST && req.uri().path() == "/v1/takes")
        || matches!(*req.method(), Method::PUT | Method::DELETE | Method::PATCH);
    if writes && !state.tokens.is_empty() {
        let given = req
            .headers()
            .get(header::AUTHORIZATION)
            .and_then(|v: &HeaderValue| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .unwrap_or("");
        let ok = state.tokens.iter().fold(false, |acc, t| {
            acc | bool::from(t.as_bytes().ct_eq(given.as_bytes()))
        });
        if !ok {
            return ApiError::unauthorized().into_response();
        }
    }
    next.run(req).await
}

/// Runs the service on `listener` until `shutdown` resolves, then drains in-flight requests.
pub async fn serve(
    listener: tokio::net::TcpListener,
    app: Router,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    axum::serve(listener, app)
        .with_graceful_shutdown(shutdown)
        .await
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutdown signal received; draining requests");
}

/// Refuses a non-loopback bind without tokens unless explicitly allowed.
pub fn check_exposure(addr: &std::net::SocketAddr, s: &config::Settings) -> Result<(), String> {
    if !addr.ip().is_loopback() && s.auth.tokens.is_empty() && !s.server.allow_public_without_token
    {
        return Err(format!(
            "refusing to listen on {addr} without an auth token: set auth.tokens (MOCAPDB__AUTH__TOKENS) \
             or server.allow_public_without_token = true"
        ));
    }
    Ok(())
}
