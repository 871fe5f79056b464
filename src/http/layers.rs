//! The router's middleware, outermost first as [`stack`] applies it: CORS, request id, trace
//! span (and the access-log line of each answer), gzip, timeout, body limit, metrics, the
//! refusal of a declared `Content-Length` over the limit ([`BodyLimit`]), the refusal of
//! encoded bodies, the `Host` allow-list and cross-site check of writes and heavy requests
//! ([`Hosts`]), the internal-error log, the JSON error bodies, and innermost the bearer token
//! on writes (the write flag of [`super::ROUTES`]).

use super::error::{self, ApiError};
use super::{body, AppState};
use axum::extract::{MatchedPath, Request, State};
use axum::http::{header, HeaderValue, Method};
use axum::middleware::{self, Next};
use axum::response::Response;
use axum::Router;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tower_http::compression::predicate::{DefaultPredicate, NotForContentType, Predicate};
use tower_http::compression::CompressionLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::{DefaultOnResponse, TraceLayer};

/// The middleware around `routes`, and the state they all read.
pub(super) fn stack(
    routes: Router<AppState>,
    state: AppState,
    body_limit_bytes: usize,
    timeout: Duration,
    hosts: Hosts,
) -> Router {
    let x_request_id = header::HeaderName::from_static("x-request-id");
    let cors = cors_layer(&hosts);
    let app = routes
        .layer(middleware::from_fn_with_state(state.clone(), require_token))
        .layer(middleware::map_response(json_errors))
        .layer(middleware::from_fn(log_internal))
        .layer(middleware::from_fn_with_state(Arc::new(hosts), same_site))
        .layer(middleware::from_fn(body::refuse_encoded))
        .layer(middleware::from_fn_with_state(
            BodyLimit::server(body_limit_bytes),
            BodyLimit::refuse_declared_over,
        ))
        .layer(middleware::from_fn_with_state(state.clone(), track))
        .layer(axum::extract::DefaultBodyLimit::max(body_limit_bytes))
        .layer(middleware::from_fn_with_state(timeout, deadline))
        // A backup's archive holds compressed stores: gzip would cost CPU for nothing.
        .layer(CompressionLayer::new().gzip(true).compress_when(
            DefaultPredicate::new().and(NotForContentType::const_new("application/x-tar")),
        ))
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(|req: &Request| {
                    let id = req
                        .headers()
                        .get("x-request-id")
                        .and_then(|v| v.to_str().ok())
                        .unwrap_or("-");
                    tracing::info_span!("request", method = %req.method(), uri = %req.uri(), request_id = %id)
                })
                // One line per answered request at `info` (an access log): its status and
                // latency, inside the request's span, so it carries the request id.
                .on_response(
                    DefaultOnResponse::new()
                        .level(tracing::Level::INFO)
                        .latency_unit(tower_http::LatencyUnit::Millis),
                ),
        )
        .layer(PropagateRequestIdLayer::new(x_request_id.clone()))
        .layer(SetRequestIdLayer::new(x_request_id, MakeRequestUuid))
        .with_state(state);
    // Outermost, so a preflight is answered before the checks (it carries no token).
    match cors {
        Some(c) => app.layer(c),
        None => app,
    }
}

/// A route's body limit, as [`BodyLimit::refuse_declared_over`] enforces it from the request's
/// `Content-Length` before the body is read. axum's `DefaultBodyLimit` (kept beside it, for
/// bodies without a length: chunked) only fails once the reading passes the limit, so a client
/// declaring a body over it was kept waiting for the body it should not send: a 1 GB upload
/// sent its first 64 MiB before its 413.
#[derive(Debug, Clone, Copy)]
pub(super) struct BodyLimit {
    /// Bytes a body may have.
    pub bytes: usize,
    /// Where the limit comes from, for the message.
    pub from: &'static str,
}

impl BodyLimit {
    /// The service's limit (`server.body_limit_bytes`).
    pub fn server(bytes: usize) -> BodyLimit {
        BodyLimit {
            bytes,
            from: "server.body_limit_bytes",
        }
    }

    /// Answers 413 `body_too_large` when the request's `Content-Length` is over the limit,
    /// before reading any of the body (the answer carries `Connection: close`: the body not
    /// read, the connection is not reused, `server.rs`).
    pub async fn refuse_declared_over(
        State(limit): State<BodyLimit>,
        req: Request,
        next: Next,
    ) -> Response {
        use axum::response::IntoResponse;
        // hyper has refused a request whose Content-Length is not one number already.
        let declared = req
            .headers()
            .get(header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.trim().parse::<u64>().ok());
        match declared {
            Some(n) if n > limit.bytes as u64 => ApiError::new(
                axum::http::StatusCode::PAYLOAD_TOO_LARGE,
                "body_too_large",
                format!(
                    "the body's Content-Length is {n} bytes, over this request's limit of {} \
                     bytes ({}); nothing was read: send a smaller body",
                    limit.bytes, limit.from
                ),
            )
            .into_response(),
            _ => next.run(req).await,
        }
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
    let body = error::ErrorBody::new("internal", error::internal_message(&id));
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

/// Whether the request changes the store (what [`require_token`] guards): its route's method
/// is flagged a write in [`super::ROUTES`]. A method its route lacks (405), or a request no route
/// matches (404), is a write when it is `PUT`, `DELETE` or `PATCH`, as it would be on any
/// route, so the token is asked for before the method is refused.
fn is_write(req: &Request) -> bool {
    match route_op(req) {
        Some(op) => op.write,
        None => matches!(*req.method(), Method::PUT | Method::DELETE | Method::PATCH),
    }
}

/// The operation of [`super::ROUTES`] the request's matched route and method name, if any.
fn route_op(req: &Request) -> Option<&'static super::Op> {
    let ops = super::ops_of(req.extensions().get::<MatchedPath>()?.as_str())?;
    ops.iter()
        .find(|o| o.method.eq_ignore_ascii_case(req.method().as_str()))
}

/// Whether the request may take a heavy-request slot: its route's method is flagged heavy in
/// [`super::ROUTES`] (a `GET` only with a `fill` parameter that is not `false`: frames are
/// decoded without a slot otherwise).
fn is_heavy(req: &Request) -> bool {
    let heavy = route_op(req).is_some_and(|o| o.heavy);
    if !heavy || *req.method() != Method::GET {
        return heavy;
    }
    req.uri().query().unwrap_or("").split('&').any(|kv| {
        let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
        k == "fill" && v != "false"
    })
}

/// Refuses a request for a `Host` the service does not answer (421), and a write or heavy
/// request ([`is_heavy`]) that a browser says comes from another site (403): `Sec-Fetch-Site`
/// other than `same-origin` or `none`, or an `Origin` other than the service's own
/// (`http(s)://` + its `Host`). A "simple" cross-origin request (`text/plain`, no preflight)
/// would otherwise reach the store when no token is configured, or spend a heavy slot's CPU
/// (an import, a search) for a page the user happens to open. Clients that are not browsers
/// send neither header.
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
    if (is_write(&req) || is_heavy(&req)) && !listed {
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
            "writes and heavy requests (import, compress, estimate, search, filled frames) are \
             accepted from this service's own origin only, not from another site ({why})"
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
