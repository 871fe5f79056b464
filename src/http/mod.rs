//! The HTTP/JSON service: the only module that knows axum and the wire format.
//!
//! The principal function is [`router`], which builds the axum `Router` over an [`AppState`];
//! [`serve`] binds it and runs it until SIGTERM/Ctrl-C. CPU-heavy handlers run on
//! `spawn_blocking` so the async workers stay free for I/O.

pub mod body;
mod calibrations;
pub mod config;
pub mod error;
mod estimate;
mod etag;
mod export;
mod files;
pub mod jobs;
pub mod metrics;
mod model;
mod ops;
mod originals;
mod search;
pub mod served;
mod spec;
mod takes;
pub mod viewer;
mod work;
pub use model::ModelDerived;

use axum::extract::{MatchedPath, Request, State};
use axum::http::{header, HeaderValue, Method};
use axum::middleware::{self, Next};
use axum::response::Response;
use axum::routing::{get, post};
use axum::Router;
use error::ApiError;
use std::future::Future;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tower_http::compression::CompressionLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;

/// What every handler can reach.
#[derive(Clone)]
pub struct AppState {
    /// The store, its search index and the model of the generation being served: take it once
    /// per request, `state.index.get()` ([`served`]).
    pub index: Arc<served::Served>,
    pub metrics: Arc<metrics::Metrics>,
    /// Bearer tokens accepted on write endpoints; empty means writes are open.
    pub tokens: Arc<Vec<String>>,
    /// Held across a write's name check, store write and in-memory index update, so that two
    /// concurrent writes of one name cannot interleave.
    pub writes: Arc<std::sync::Mutex<()>>,
    /// Serve the viewer's files from this folder instead of the embedded copy (page work).
    pub viewer_dir: Option<Arc<std::path::Path>>,
    /// Permits for the CPU- and memory-heavy requests (ingest, import, compress, estimate):
    /// at most this many run at once; the rest wait for a permit until the request timeout
    /// (503). A permit is held by the worker, so a request abandoned at the timeout still
    /// counts until its work ends. Reads (list, fetch, frames, search) do not take one.
    pub heavy: Arc<tokio::sync::Semaphore>,
    /// How uploads are read unless a request says otherwise (`[import]` of the settings, for
    /// the served model).
    pub import: Arc<crate::import::ImportOptions>,
    /// Bytes one request may make the service hold (`server.max_request_memory_bytes`,
    /// [`config::Server::request_memory`]): bodies are parsed and takes admitted against it
    /// ([`body::Bounds`]).
    pub request_memory: usize,
    /// The model jobs (retrain, rollback): at most one runs ([`jobs`]).
    pub jobs: Arc<jobs::Jobs>,
    /// Keep each upload's bytes with its take (`store.keep_originals`).
    pub keep_originals: bool,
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
    ("/openapi.yaml", &["get"]),
    ("/openapi.json", &["get"]),
    ("/v1/model", &["get"]),
    ("/v1/model/leaves", &["get"]),
    ("/v1/model/leaves/{id}", &["get"]),
    ("/v1/model/retrain", &["post"]),
    ("/v1/model/rollback", &["post"]),
    ("/v1/jobs/{id}", &["get"]),
    ("/v1/estimate", &["post"]),
    ("/v1/takes", &["get", "post"]),
    ("/v1/takes/{id}", &["get", "delete", "patch"]),
    ("/v1/takes/{id}/frames", &["get"]),
    ("/v1/takes/{id}/original", &["get"]),
    ("/v1/takes/{id}/signature", &["get"]),
    ("/v1/import", &["post"]),
    ("/v1/compress", &["post"]),
    ("/v1/search", &["post"]),
    ("/v1/calibrations", &["get", "post"]),
    ("/v1/calibrations/{name}", &["get", "delete"]),
];

fn handlers(path: &str) -> axum::routing::MethodRouter<AppState> {
    match path {
        "/" => get(viewer::index),
        "/assets/{path}" => get(viewer::asset),
        "/healthz" => get(ops::healthz),
        "/readyz" => get(ops::readyz),
        "/metrics" => get(ops::metrics),
        "/openapi.yaml" => get(spec::yaml),
        "/openapi.json" => get(spec::json),
        "/v1/model" => get(model::model),
        "/v1/model/leaves" => get(model::model_leaves),
        "/v1/model/leaves/{id}" => get(model::model_leaf),
        "/v1/model/retrain" => post(jobs::retrain),
        "/v1/model/rollback" => post(jobs::rollback),
        "/v1/jobs/{id}" => get(jobs::get_job),
        "/v1/estimate" => post(estimate::estimate),
        "/v1/takes" => get(takes::list).post(takes::ingest),
        "/v1/takes/{id}" => get(takes::get_take)
            .delete(takes::delete_take)
            .patch(takes::patch_take),
        "/v1/takes/{id}/frames" => get(takes::frames),
        "/v1/takes/{id}/original" => get(originals::original),
        "/v1/takes/{id}/signature" => get(takes::signature),
        "/v1/import" => post(files::import),
        "/v1/compress" => post(files::compress),
        "/v1/calibrations" => get(calibrations::list).post(calibrations::create),
        "/v1/calibrations/{name}" => get(calibrations::get_one).delete(calibrations::delete),
        "/v1/search" => post(search::search),
        other => unreachable!("route {other} is in ROUTES but has no handlers"),
    }
}

/// The service's routes and middleware, answering the loopback names only
/// ([`Hosts::loopback`]).
pub fn router(state: AppState, body_limit_bytes: usize, timeout: Duration) -> Router {
    router_with(state, body_limit_bytes, timeout, Hosts::loopback())
}

/// [`router`], answering the `Host` names `hosts` allows.
pub fn router_with(
    state: AppState,
    body_limit_bytes: usize,
    timeout: Duration,
    hosts: Hosts,
) -> Router {
    // Frames a handler parses with axum's `Json` (not `body::parse_json`) are bounded too.
    body::set_default_bounds(body::Bounds::for_work(
        state.request_memory,
        &state.index.get().model,
        body::Work::Search,
    ));
    let mut reads = Router::new();
    for (path, _) in ROUTES {
        // `{path}` of the assets route spans slashes (axum's `{*path}`).
        let pattern = path.replace("{path}", "{*path}");
        reads = reads.route(&pattern, handlers(path));
    }
    let x_request_id = header::HeaderName::from_static("x-request-id");
    let cors = cors_layer(&hosts);
    let app = reads
        .fallback(ops::not_found)
        .layer(middleware::from_fn_with_state(state.clone(), require_token))
        .layer(middleware::map_response(json_errors))
        .layer(middleware::from_fn(log_internal))
        .layer(middleware::from_fn_with_state(Arc::new(hosts), same_site))
        .layer(middleware::from_fn(body::refuse_encoded))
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
        .with_state(state);
    // Outermost, so a preflight is answered before the checks (it carries no token).
    match cors {
        Some(c) => app.layer(c),
        None => app,
    }
}

/// CORS for `server.cors_origins` (none when the list is empty: no CORS headers at all): the
/// listed origins are echoed in `Access-Control-Allow-Origin`, others get no CORS headers; the
/// API's methods and request headers are allowed, and the headers a client reads
/// (`ETag`, `Retry-After`, `Content-Disposition`, `X-Request-Id`) exposed.
fn cors_layer(hosts: &Hosts) -> Option<tower_http::cors::CorsLayer> {
    use tower_http::cors::{AllowOrigin, CorsLayer};
    if hosts.cors.is_empty() {
        return None;
    }
    let origins: Vec<HeaderValue> = hosts
        .cors
        .iter()
        .filter_map(|o| HeaderValue::from_str(o).ok())
        .collect();
    Some(
        CorsLayer::new()
            .allow_origin(AllowOrigin::list(origins))
            .allow_methods([Method::GET, Method::POST, Method::DELETE, Method::PATCH])
            .allow_headers([
                header::CONTENT_TYPE,
                header::AUTHORIZATION,
                header::IF_NONE_MATCH,
                header::HeaderName::from_static("idempotency-key"),
            ])
            .expose_headers([
                header::ETAG,
                header::RETRY_AFTER,
                header::CONTENT_DISPOSITION,
                header::HeaderName::from_static("x-request-id"),
            ])
            .max_age(Duration::from_secs(600)),
    )
}

/// An internal error ([`error::InternalDetail`] on the response) is logged with the request id
/// and what went wrong, and answered with a generic message naming the id: the client sees no
/// internals.
async fn log_internal(req: Request, next: Next) -> Response {
    use axum::response::IntoResponse;
    let id = req
        .headers()
        .get("x-request-id")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("-")
        .to_string();
    let mut resp = next.run(req).await;
    let Some(error::InternalDetail(detail)) = resp.extensions_mut().remove() else {
        return resp;
    };
    tracing::error!(request_id = %id, error = %detail, "internal error");
    let body = serde_json::json!({
        "error": {"code": "internal", "message": error::internal_message(&id)}
    });
    let mut out = (resp.status(), axum::Json(body)).into_response();
    for (k, v) in resp.headers() {
        if k != header::CONTENT_LENGTH && k != header::CONTENT_TYPE {
            out.headers_mut().insert(k.clone(), v.clone());
        }
    }
    out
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
    let _in_flight = state.metrics.in_flight();
    let resp = next.run(req).await;
    state.metrics.record(
        method.as_str(),
        &route,
        resp.status().as_u16(),
        start.elapsed().as_secs_f64(),
    );
    resp
}

/// The `Host` names the service answers (a page on another name that resolves here, by DNS
/// rebinding, must not read or write): names compared without their port, ASCII case ignored.
#[derive(Debug, Clone, PartialEq)]
pub struct Hosts {
    names: Vec<String>,
    /// `server.cors_origins`, lower case: answered with CORS headers, and their writes pass
    /// the cross-site check.
    cors: Vec<String>,
    /// Any IP literal (the service listens on every address; rebinding needs a name).
    any_ip: bool,
    /// `*` was configured: no check.
    any: bool,
}

impl Hosts {
    /// `localhost`, `127.0.0.1` and `[::1]`.
    pub fn loopback() -> Hosts {
        Hosts {
            names: vec!["localhost".into(), "127.0.0.1".into(), "[::1]".into()],
            any_ip: false,
            any: false,
            cors: Vec::new(),
        }
    }

    /// The loopback names, the bind address (any IP literal when it is unspecified, `0.0.0.0`
    /// or `[::]`) and `configured` (`server.allowed_hosts`; `*` turns the check off).
    pub fn for_bind(bind: &std::net::SocketAddr, configured: &[String]) -> Hosts {
        let mut h = Hosts::loopback();
        if bind.ip().is_unspecified() {
            h.any_ip = true;
        } else {
            h.names.push(match bind.ip() {
                std::net::IpAddr::V4(ip) => ip.to_string(),
                std::net::IpAddr::V6(ip) => format!("[{ip}]"),
            });
        }
        for c in configured {
            let c = c.trim();
            if c == "*" {
                h.any = true;
            } else if !c.is_empty() {
                h.names.push(host_name(c).to_string());
            }
        }
        h
    }

    /// These hosts, answering CORS for `origins` (`server.cors_origins`): each
    /// `http(s)://host[:port]`, no path, no `*`; an error names the first that is not.
    pub fn with_cors_origins(mut self, origins: &[String]) -> Result<Hosts, String> {
        for o in origins {
            let o = o.trim();
            let rest = o
                .strip_prefix("https://")
                .or_else(|| o.strip_prefix("http://"));
            let ok = rest.is_some_and(|r| {
                !r.is_empty()
                    && r.chars()
                        .all(|c| c.is_ascii_alphanumeric() || "-.:[]".contains(c))
            });
            if !ok {
                return Err(format!(
                    "server.cors_origins: {o:?} is not an origin: scheme://host[:port] as a \
                     browser sends it (https://tools.studio.lan), no path, no \"*\""
                ));
            }
            self.cors.push(o.to_ascii_lowercase());
        }
        Ok(self)
    }

    /// Whether `origin` is one of `server.cors_origins`.
    fn cors_allows(&self, origin: &str) -> bool {
        self.cors
            .iter()
            .any(|c| c.eq_ignore_ascii_case(origin.trim()))
    }

    /// Whether a request with this `Host` header value is answered.
    pub fn allows(&self, host: &str) -> bool {
        if self.any {
            return true;
        }
        let name = host_name(host);
        if self.names.iter().any(|n| n.eq_ignore_ascii_case(name)) {
            return true;
        }
        let literal = name.trim_start_matches('[').trim_end_matches(']');
        self.any_ip && literal.parse::<std::net::IpAddr>().is_ok()
    }
}

/// The name of a `Host` value: without its port, a trailing dot, or surrounding space.
fn host_name(host: &str) -> &str {
    let host = host.trim();
    let name = if host.starts_with('[') {
        host.find(']').map_or(host, |i| &host[..=i])
    } else if host.matches(':').count() == 1 {
        host.split(':').next().unwrap_or(host)
    } else {
        host
    };
    name.strip_suffix('.').unwrap_or(name)
}

/// Whether the request changes the store (what [`require_token`] guards).
fn is_write(req: &Request) -> bool {
    (*req.method() == Method::POST
        && matches!(
            req.uri().path(),
            "/v1/takes" | "/v1/calibrations" | "/v1/model/retrain" | "/v1/model/rollback"
        ))
        || matches!(*req.method(), Method::PUT | Method::DELETE | Method::PATCH)
}

/// Refuses a request for a `Host` the service does not answer (421), and a write that a
/// browser says comes from another site (403): `Sec-Fetch-Site` other than `same-origin` or
/// `none`, or an `Origin` other than the service's own (`http(s)://` + its `Host`). A "simple"
/// cross-origin request (`text/plain`, no preflight) would otherwise reach the store when no
/// token is configured. Clients that are not browsers send neither header.
async fn same_site(State(hosts): State<Arc<Hosts>>, req: Request, next: Next) -> Response {
    use axum::http::StatusCode;
    use axum::response::IntoResponse;
    let host = req
        .headers()
        .get(header::HOST)
        .and_then(|v| v.to_str().ok())
        .map(str::to_string)
        .or_else(|| req.uri().authority().map(|a| a.to_string()));
    if let Some(host) = &host {
        if !hosts.allows(host) {
            return ApiError::new(
                StatusCode::MISDIRECTED_REQUEST,
                "host_not_allowed",
                format!(
                    "this service does not answer for host {:?}; add the name to \
                     server.allowed_hosts (MOCAPDB__SERVER__ALLOWED_HOSTS) to allow it",
                    host_name(host)
                ),
            )
            .into_response();
        }
    }
    let listed = req
        .headers()
        .get(header::ORIGIN)
        .and_then(|o| o.to_str().ok())
        .is_some_and(|o| hosts.cors_allows(o));
    if is_write(&req) && !listed {
        let fetch_site = req
            .headers()
            .get("sec-fetch-site")
            .map(|v| v.to_str().unwrap_or("?").to_ascii_lowercase());
        if let Some(site) = fetch_site.filter(|s| s != "same-origin" && s != "none") {
            return cross_site(format!("Sec-Fetch-Site: {site}"));
        }
        if let Some(origin) = req.headers().get(header::ORIGIN) {
            let origin = origin.to_str().unwrap_or("?").trim().to_ascii_lowercase();
            let own = host.as_deref().map(|h| h.trim().to_ascii_lowercase());
            let same = own.is_some_and(|h| {
                origin == format!("http://{h}") || origin == format!("https://{h}")
            });
            if !same {
                return cross_site(format!("Origin: {origin}"));
            }
        }
    }
    next.run(req).await
}

fn cross_site(why: String) -> Response {
    use axum::response::IntoResponse;
    ApiError::new(
        axum::http::StatusCode::FORBIDDEN,
        "cross_site",
        format!(
            "writes are accepted from this service's own origin only, not from another site \
             ({why})"
        ),
    )
    .into_response()
}

/// Rejects a write without a valid bearer token, when tokens are configured. Compared in
/// constant time so response timing does not leak how much of a token matched.
pub async fn require_token(State(state): State<AppState>, req: Request, next: Next) -> Response {
    use axum::response::IntoResponse;
    use subtle::ConstantTimeEq;
    // Search and estimate are reads that carry a body; only ingest and delete change the store.
    if is_write(&req) && !state.tokens.is_empty() {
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

/// How connections are held (`[server]`: `header_read_timeout_secs`, `idle_timeout_secs`,
/// `max_connections`, `shutdown_grace_secs`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Connections {
    /// A request's head must arrive within this of the server starting to wait for it (hyper's
    /// `header_read_timeout`; it also runs between requests on a kept-alive connection).
    pub header_read_timeout: Duration,
    /// No byte moving either way for this long closes the connection.
    pub idle_timeout: Duration,
    /// Open connections at most.
    pub max_connections: usize,
    /// How long shutdown waits for requests in flight.
    pub shutdown_grace: Duration,
}

impl Default for Connections {
    /// The defaults of `config/default.toml`.
    fn default() -> Self {
        Connections {
            header_read_timeout: Duration::from_secs(10),
            idle_timeout: Duration::from_secs(60),
            max_connections: 512,
            shutdown_grace: Duration::from_secs(10),
        }
    }
}

impl Connections {
    /// From the settings, checked: every limit positive, the idle timeout longer than the
    /// request timeout (a request still being worked on moves no bytes).
    pub fn from_settings(s: &config::Server) -> Result<Connections, String> {
        if s.header_read_timeout_secs == 0 || s.idle_timeout_secs == 0 || s.max_connections == 0 {
            return Err(
                "server.header_read_timeout_secs, server.idle_timeout_secs and \
                        server.max_connections must be positive"
                    .into(),
            );
        }
        if s.idle_timeout_secs <= s.request_timeout_secs {
            return Err(format!(
                "server.idle_timeout_secs ({}) must exceed server.request_timeout_secs ({}): a \
                 request being worked on moves no bytes",
                s.idle_timeout_secs, s.request_timeout_secs
            ));
        }
        Ok(Connections {
            header_read_timeout: Duration::from_secs(s.header_read_timeout_secs),
            idle_timeout: Duration::from_secs(s.idle_timeout_secs),
            max_connections: s.max_connections,
            shutdown_grace: Duration::from_secs(s.shutdown_grace_secs),
        })
    }
}

/// Runs the service on `listener` with the default [`Connections`] until `shutdown` resolves.
pub async fn serve(
    listener: tokio::net::TcpListener,
    app: Router,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    serve_with(listener, app, shutdown, Connections::default()).await
}

/// Largest request head (request line and headers) a connection takes: 128 KiB (431 over
/// it; a URI over 65,534 bytes is 414 first).
pub const MAX_HEAD_BYTES: usize = 128 << 10;

/// One open connection, as the accept loop sees it.
struct Conn {
    /// Requests whose handler has not answered yet.
    in_flight: std::sync::atomic::AtomicUsize,
    /// Asks the connection's task to close (eviction, shutdown).
    close: tokio::sync::Notify,
    /// Set at shutdown: a connection with a request in flight finishes it, then closes.
    draining: std::sync::atomic::AtomicBool,
}

type Registry = Arc<std::sync::Mutex<std::collections::BTreeMap<u64, Arc<Conn>>>>;

/// Closes the oldest connection with no request in flight; false if every one has one. It
/// leaves the registry at once, so the next call picks another.
fn evict_idle(registry: &Registry) -> bool {
    use std::sync::atomic::Ordering;
    let mut reg = registry.lock().unwrap_or_else(|p| p.into_inner());
    let idle = reg
        .iter()
        .find(|(_, c)| c.in_flight.load(Ordering::SeqCst) == 0)
        .map(|(&id, _)| id);
    match idle.and_then(|id| reg.remove(&id)) {
        Some(c) => {
            c.close.notify_one();
            true
        }
        None => false,
    }
}

/// Decrements a connection's in-flight count when the handler's future ends or is dropped.
struct InFlight(Arc<Conn>);

impl InFlight {
    fn new(c: &Arc<Conn>) -> InFlight {
        c.in_flight
            .fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        InFlight(c.clone())
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        self.0
            .in_flight
            .fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
    }
}

/// Runs the service on `listener` until `shutdown` resolves, HTTP/1.1 only, holding
/// connections as `limits` says: hyper's header read timeout, an I/O idle timeout
/// ([`IdleIo`]), at most `max_connections` open (at the limit, the oldest connection with no
/// request in flight is closed to admit the new one; when all are busy the new one is
/// closed). At shutdown it stops accepting, closes idle connections at once, lets requests in
/// flight finish for `shutdown_grace`, then closes whatever is left.
pub async fn serve_with(
    listener: tokio::net::TcpListener,
    app: Router,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
    limits: Connections,
) -> std::io::Result<()> {
    use std::sync::atomic::Ordering;
    let registry: Registry = Arc::default();
    let mut tasks = tokio::task::JoinSet::new();
    let mut next_id: u64 = 0;
    let mut shutdown = std::pin::pin!(shutdown);
    loop {
        let accepted = tokio::select! {
            _ = &mut shutdown => break,
            Some(_) = tasks.join_next(), if !tasks.is_empty() => continue,
            a = listener.accept() => a,
        };
        let (stream, _peer) = match accepted {
            Ok(a) => a,
            Err(e) => {
                // Out of file descriptors, or a connection reset before accept: the listener
                // itself is fine. Make room (when out of descriptors) and back off a little so
                // a full table does not spin.
                tracing::warn!(error = %e, "accept failed");
                // EMFILE, ENFILE (Linux numbering): out of descriptors. When an idle
                // connection was closed to make room, accept again as soon as its task has
                // let the descriptor go (a 10 ms pause per connection waiting in the backlog
                // held /healthz up for a second behind 100 of them).
                if matches!(e.raw_os_error(), Some(23 | 24)) && evict_idle(&registry) {
                    tokio::task::yield_now().await;
                    continue;
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
                continue;
            }
        };
        let full =
            registry.lock().unwrap_or_else(|p| p.into_inner()).len() >= limits.max_connections;
        if full && !evict_idle(&registry) {
            tracing::warn!(
                limit = limits.max_connections,
                "connection refused: every connection has a request in flight"
            );
            continue;
        }
        let _ = stream.set_nodelay(true);
        let id = next_id;
        next_id += 1;
        let conn = Arc::new(Conn {
            in_flight: Default::default(),
            close: tokio::sync::Notify::new(),
            draining: Default::default(),
        });
        registry
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(id, conn.clone());
        let registry = registry.clone();
        let app = app.clone();
        tasks.spawn(async move {
            let c = conn.clone();
            let svc = hyper::service::service_fn(move |req: Request<hyper::body::Incoming>| {
                use tower::ServiceExt;
                let guard = InFlight::new(&c);
                let fut = app.clone().oneshot(req.map(axum::body::Body::new));
                async move {
                    let r = fut.await;
                    drop(guard);
                    r
                }
            });
            // hyper's own answers to requests it cannot parse get the JSON error body too.
            let stream = error::ParseErrorBodies::new(stream);
            let io = hyper_util::rt::TokioIo::new(IdleIo::new(stream, limits.idle_timeout));
            let mut builder = hyper::server::conn::http1::Builder::new();
            builder
                .timer(hyper_util::rt::TokioTimer::new())
                .header_read_timeout(limits.header_read_timeout)
                // A request head over this is 431 (by default hyper buffers up to ~400 KB, in
                // practice more, before it gives up).
                .max_header_size(MAX_HEAD_BYTES)
                .keep_alive(true);
            let mut http = std::pin::pin!(builder.serve_connection(io, svc));
            tokio::select! {
                _ = http.as_mut() => {}
                _ = conn.close.notified() => {
                    let busy = conn.in_flight.load(Ordering::SeqCst) > 0;
                    if busy && conn.draining.load(Ordering::SeqCst) {
                        http.as_mut().graceful_shutdown();
                        let _ = http.as_mut().await;
                    }
                }
            }
            registry
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .remove(&id);
        });
    }
    drop(listener);
    let open: Vec<Arc<Conn>> = registry
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .values()
        .cloned()
        .collect();
    for c in &open {
        c.draining.store(true, Ordering::SeqCst);
        c.close.notify_one();
    }
    drop(open);
    let deadline = tokio::time::sleep(limits.shutdown_grace);
    tokio::pin!(deadline);
    loop {
        tokio::select! {
            r = tasks.join_next() => if r.is_none() { break },
            _ = &mut deadline => {
                tracing::warn!(
                    connections = tasks.len(),
                    grace_secs = limits.shutdown_grace.as_secs_f64(),
                    "shutdown grace over: closing the connections still open"
                );
                tasks.abort_all();
                while tasks.join_next().await.is_some() {}
                break;
            }
        }
    }
    Ok(())
}

/// A stream that fails with `TimedOut` once no byte has moved either way for `timeout`
/// while the connection waits on it (reads or writes pending).
pub struct IdleIo<T> {
    inner: T,
    timeout: Duration,
    sleep: std::pin::Pin<Box<tokio::time::Sleep>>,
}

impl<T> IdleIo<T> {
    pub fn new(inner: T, timeout: Duration) -> IdleIo<T> {
        IdleIo {
            inner,
            timeout,
            sleep: Box::pin(tokio::time::sleep(timeout)),
        }
    }

    /// A write's outcome: bytes moved reset the idle clock; a write still pending past the
    /// idle timeout fails the connection.
    fn written(
        &mut self,
        cx: &mut std::task::Context<'_>,
        r: std::task::Poll<std::io::Result<usize>>,
    ) -> std::task::Poll<std::io::Result<usize>> {
        use std::task::Poll;
        match r {
            Poll::Ready(Ok(n)) => {
                if n > 0 {
                    self.moved();
                }
                Poll::Ready(Ok(n))
            }
            Poll::Ready(Err(e)) => Poll::Ready(Err(e)),
            Poll::Pending if self.expired(cx) => Poll::Ready(Err(idle_error())),
            Poll::Pending => Poll::Pending,
        }
    }

    fn moved(&mut self) {
        let at = tokio::time::Instant::now() + self.timeout;
        self.sleep.as_mut().reset(at);
    }

    fn expired(&mut self, cx: &mut std::task::Context<'_>) -> bool {
        self.sleep.as_mut().poll(cx).is_ready()
    }
}

fn idle_error() -> std::io::Error {
    std::io::Error::new(std::io::ErrorKind::TimedOut, "connection idle too long")
}

impl<T: tokio::io::AsyncRead + Unpin> tokio::io::AsyncRead for IdleIo<T> {
    fn poll_read(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        use std::task::Poll;
        let before = buf.filled().len();
        match std::pin::Pin::new(&mut self.inner).poll_read(cx, buf) {
            Poll::Ready(r) => {
                if buf.filled().len() > before {
                    self.moved();
                }
                Poll::Ready(r)
            }
            Poll::Pending if self.expired(cx) => Poll::Ready(Err(idle_error())),
            Poll::Pending => Poll::Pending,
        }
    }
}

impl<T: tokio::io::AsyncWrite + Unpin> tokio::io::AsyncWrite for IdleIo<T> {
    fn poll_write(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        let r = std::pin::Pin::new(&mut self.inner).poll_write(cx, buf);
        self.written(cx, r)
    }

    fn poll_write_vectored(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> std::task::Poll<std::io::Result<usize>> {
        let r = std::pin::Pin::new(&mut self.inner).poll_write_vectored(cx, bufs);
        self.written(cx, r)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }

    fn poll_flush(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        use std::task::Poll;
        match std::pin::Pin::new(&mut self.inner).poll_shutdown(cx) {
            Poll::Pending if self.expired(cx) => Poll::Ready(Err(idle_error())),
            other => other,
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hosts_are_compared_by_name_without_port() {
        let h = Hosts::loopback();
        for ok in [
            "localhost",
            "LOCALHOST:8080",
            "127.0.0.1:1",
            "[::1]:8080",
            "[::1]",
            "localhost.",
        ] {
            assert!(h.allows(ok), "{ok}");
        }
        for no in [
            "evil.example",
            "evil.example:8080",
            "127.0.0.2",
            "10.0.0.1:8080",
            "localhost.evil.example",
            "",
        ] {
            assert!(!h.allows(no), "{no}");
        }
        let bind: std::net::SocketAddr = "10.1.2.3:8080".parse().unwrap();
        let h = Hosts::for_bind(&bind, &["mocap.studio.lan".into()]);
        assert!(h.allows("10.1.2.3:8080") && h.allows("Mocap.Studio.Lan:8080"));
        assert!(!h.allows("10.1.2.4:8080"));
        let any: std::net::SocketAddr = "0.0.0.0:8080".parse().unwrap();
        let h = Hosts::for_bind(&any, &[]);
        assert!(h.allows("192.168.1.20:8080") && h.allows("[fe80::1]:8080"));
        assert!(!h.allows("rebound.example:8080"));
        assert!(Hosts::for_bind(&bind, &["*".into()]).allows("anything.example"));
    }
}
