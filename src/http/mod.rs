//! The HTTP/JSON service: the only module that knows axum and the wire format.
//!
//! The principal function is [`router`], which builds the axum `Router` over an [`AppState`];
//! [`serve`] binds it and runs it until SIGTERM/Ctrl-C. CPU-heavy handlers run on
//! `spawn_blocking` so the async workers stay free for I/O.

mod backup;
pub mod body;
mod calibrations;
pub mod config;
pub mod error;
mod estimate;
mod etag;
mod export;
mod files;
mod filled;
pub mod jobs;
mod layers;
pub mod metrics;
mod model;
mod ops;
mod originals;
mod search;
pub mod served;
mod server;
mod spec;
mod takes;
pub mod viewer;
mod work;
pub use layers::Hosts;
pub use model::ModelDerived;
pub use server::{
    check_exposure, serve, serve_with, shutdown_signal, Connections, IdleIo, MAX_HEAD_BYTES,
};

use axum::handler::Handler;
use axum::routing::{get, post};
use axum::Router;
use std::sync::Arc;
use std::time::Duration;

/// What every handler can reach.
#[derive(Clone)]
pub struct AppState {
    /// The store, its search index and the model of the generation being served: take it once
    /// per request, `state.index.get()` ([`served`]).
    pub index: Arc<served::Served>,
    /// Every body the service holds (`index` is the first's): a take's, an upload's or a
    /// request's body answers it ([`served::Bodies`]).
    pub bodies: Arc<served::Bodies>,
    /// Request counts and latencies, for `GET /metrics`.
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

/// One method of a route, and whether it is a write: a request that changes the store, which
/// needs a bearer token when tokens are configured and passes the cross-site check only from
/// the service's own origin (`layers`). Search and estimate are reads that carry a body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Op {
    /// Lower case, as `openapi.yaml` spells it.
    pub method: &'static str,
    /// The request changes the store.
    pub write: bool,
    /// A read that may take a heavy-request slot ([`AppState::heavy`]): refused from another
    /// site like a write, so that a page a user opens cannot spend the service's CPU (`GET`
    /// frames takes one only with `fill`).
    pub heavy: bool,
}

impl Op {
    /// A read of `method`.
    pub const fn read(method: &'static str) -> Op {
        Op {
            method,
            write: false,
            heavy: false,
        }
    }
    /// A write of `method`.
    pub const fn write(method: &'static str) -> Op {
        Op {
            method,
            write: true,
            heavy: false,
        }
    }
    /// A read of `method` that may take a heavy-request slot.
    pub const fn heavy(method: &'static str) -> Op {
        Op {
            method,
            write: false,
            heavy: true,
        }
    }
}

/// The method, as `openapi.yaml` spells it.
impl std::fmt::Display for Op {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.method)
    }
}

const GET: Op = Op::read("get");
/// A read that may take a heavy slot (frames with `fill`).
const GET_HEAVY: Op = Op::heavy("get");
/// A read with a body on a heavy slot (search, estimate, import, compress).
const POST_HEAVY: Op = Op::heavy("post");
const POST_WRITE: Op = Op::write("post");
const DELETE: Op = Op::write("delete");
const PATCH: Op = Op::write("patch");
/// A read of the whole store that needs the token like a write (the backup).
const GET_ADMIN: Op = Op::write("get");

/// Every route: (path, methods, each flagged read or write). The router is built from this
/// table, the token and cross-site checks read its write flags, and a test checks it against
/// `openapi.yaml`, so the code and the spec cannot drift apart.
pub const ROUTES: &[(&str, &[Op])] = &[
    ("/", &[GET]),
    ("/assets/{path}", &[GET]),
    ("/healthz", &[GET]),
    ("/readyz", &[GET]),
    ("/metrics", &[GET]),
    ("/openapi.yaml", &[GET]),
    ("/openapi.json", &[GET]),
    ("/v1/bodies", &[GET]),
    ("/v1/model", &[GET]),
    ("/v1/model/leaves", &[GET]),
    ("/v1/model/leaves/{id}", &[GET]),
    ("/v1/model/retrain", &[POST_WRITE]),
    ("/v1/model/rollback", &[POST_WRITE]),
    ("/v1/jobs", &[GET]),
    ("/v1/jobs/{id}", &[GET]),
    ("/v1/estimate", &[POST_HEAVY]),
    ("/v1/takes", &[GET, POST_WRITE]),
    ("/v1/takes/{id}", &[GET, DELETE, PATCH]),
    ("/v1/takes/{id}/frames", &[GET_HEAVY]),
    ("/v1/takes/{id}/original", &[GET]),
    ("/v1/takes/{id}/signature", &[GET]),
    ("/v1/takes/{id}/suggestions", &[GET]),
    ("/v1/import", &[POST_HEAVY]),
    ("/v1/compress", &[POST_HEAVY]),
    ("/v1/search", &[POST_HEAVY]),
    ("/v1/calibrations", &[GET, POST_WRITE]),
    ("/v1/calibrations/{name}", &[GET, DELETE]),
    ("/v1/backup", &[GET_ADMIN]),
];

/// The axum pattern of a `ROUTES` path: `{path}` of the assets route spans slashes (`{*path}`).
fn pattern(path: &str) -> String {
    path.replace("{path}", "{*path}")
}

/// The methods of the route whose axum pattern is `matched` ([`axum::extract::MatchedPath`]).
fn ops_of(matched: &str) -> Option<&'static [Op]> {
    ROUTES
        .iter()
        .find(|(path, _)| pattern(path) == matched)
        .map(|(_, ops)| *ops)
}

fn handlers(path: &str) -> axum::routing::MethodRouter<AppState> {
    match path {
        "/" => get(viewer::index),
        "/assets/{path}" => get(viewer::asset),
        "/healthz" => get(ops::healthz),
        "/readyz" => get(ops::readyz),
        "/metrics" => get(ops::metrics),
        "/openapi.yaml" => get(spec::yaml),
        "/openapi.json" => get(spec::json),
        "/v1/bodies" => get(model::bodies),
        "/v1/model" => get(model::model),
        "/v1/model/leaves" => get(model::model_leaves),
        "/v1/model/leaves/{id}" => get(model::model_leaf),
        "/v1/model/retrain" => post(jobs::retrain),
        "/v1/model/rollback" => post(jobs::rollback),
        "/v1/jobs" => get(jobs::list_jobs),
        "/v1/jobs/{id}" => get(jobs::get_job),
        "/v1/estimate" => post(estimate::estimate),
        "/v1/takes" => get(takes::list).post(takes::ingest),
        "/v1/takes/{id}" => get(takes::get_take).delete(takes::delete_take).patch(
            takes::patch_take
                .layer(axum::extract::DefaultBodyLimit::max(
                    takes::MAX_PATCH_BODY_BYTES,
                ))
                .layer(axum::middleware::from_fn_with_state(
                    layers::BodyLimit {
                        bytes: takes::MAX_PATCH_BODY_BYTES,
                        from: "a PATCH of a take's attributes",
                    },
                    layers::BodyLimit::refuse_declared_over,
                )),
        ),
        "/v1/takes/{id}/frames" => get(takes::frames),
        "/v1/takes/{id}/original" => get(originals::original),
        "/v1/takes/{id}/signature" => get(takes::signature),
        "/v1/takes/{id}/suggestions" => get(takes::suggestions),
        "/v1/import" => post(files::import),
        "/v1/compress" => post(files::compress),
        "/v1/calibrations" => get(calibrations::list).post(calibrations::create),
        "/v1/calibrations/{name}" => get(calibrations::get_one).delete(calibrations::delete),
        "/v1/search" => post(search::search),
        "/v1/backup" => get(backup::backup),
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
        reads = reads.route(&pattern(path), handlers(path));
    }
    layers::stack(
        reads.fallback(ops::not_found),
        state,
        body_limit_bytes,
        timeout,
        hosts,
    )
}
