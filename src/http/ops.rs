//! Operations endpoints: liveness, readiness, Prometheus metrics and the unmatched route.

use super::error::ApiError;
use super::AppState;
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use axum::Json;
use serde::Serialize;

/// `GET /healthz`.
#[derive(Serialize)]
pub struct Alive {
    pub status: &'static str,
}

/// `GET /readyz`.
#[derive(Serialize)]
pub struct Ready {
    /// `ready`, or `read_only` when a store takes no writes (reads, search and estimate are
    /// served all the same, so the service stays ready).
    pub status: &'static str,
    pub model_leaves: usize,
    pub schema_version: u32,
    /// Every body's store takes writes (free space above `store.min_free_bytes`, no failed
    /// write).
    pub writable: bool,
    /// Bytes free on the stores' disks (the least of them; `null` where it cannot be read).
    pub free_bytes: Option<u64>,
    /// The floor a write must leave free (`store.min_free_bytes`).
    pub min_free_bytes: u64,
    /// Why writes are refused, when they are (the first body refusing).
    pub not_writable_because: Option<String>,
    /// Where the background load of the indexes is (the least advanced body's):
    /// `loading_postings` (every search waits), `loading_features` (refined searches wait),
    /// `loaded`, or `idle` (nothing loaded; searches read the store). A search waits up to
    /// 10 s for what it needs, then is answered 503 `loading` with `Retry-After`.
    pub features: crate::search::resident::Phase,
    /// Takes whose window descriptors are made, every body's.
    pub features_takes_loaded: usize,
    /// Takes the load makes descriptors for, every body's.
    pub features_takes: usize,
}

/// Every body's load status, folded: the least advanced phase, takes summed; the first
/// failure's reason.
fn load_status(state: &AppState) -> (crate::search::resident::LoadStatus, Option<String>) {
    use crate::search::resident::Phase;
    let rank = |p: Phase| match p {
        Phase::Failed => 0,
        Phase::LoadingPostings => 1,
        Phase::LoadingFeatures => 2,
        Phase::Idle => 3,
        Phase::Loaded => 4,
    };
    let mut all: Option<crate::search::resident::LoadStatus> = None;
    let mut failed = None;
    for b in state.bodies.all() {
        let st = b.served.get().load_status();
        if let (None, Some(e)) = (&failed, &st.error) {
            failed = Some(format!("body {}: {e}", b.name));
        }
        all = Some(match all {
            None => st,
            Some(a) => crate::search::resident::LoadStatus {
                phase: if rank(st.phase) < rank(a.phase) {
                    st.phase
                } else {
                    a.phase
                },
                takes_loaded: a.takes_loaded + st.takes_loaded,
                takes: a.takes + st.takes,
                error: a.error.or(st.error),
            },
        });
    }
    (all.expect("one body at least"), failed)
}

/// Every body's store's [`crate::store::Writability`], folded: writable when all are, the
/// least free space, the first refusal.
fn writability(state: &AppState) -> crate::store::Writability {
    let mut all: Option<crate::store::Writability> = None;
    for b in state.bodies.all() {
        let w = b.served.get().store().writability();
        all = Some(match all {
            None => w,
            Some(a) => crate::store::Writability {
                writable: a.writable && w.writable,
                free_bytes: match (a.free_bytes, w.free_bytes) {
                    (Some(x), Some(y)) => Some(x.min(y)),
                    (x, y) => x.or(y),
                },
                min_free_bytes: a.min_free_bytes.max(w.min_free_bytes),
                reason: a.reason.or(w.reason),
            },
        });
    }
    all.expect("one body at least")
}

pub async fn healthz() -> Json<Alive> {
    Json(Alive { status: "alive" })
}

pub async fn readyz(State(state): State<AppState>) -> Result<Json<Ready>, ApiError> {
    for b in state.bodies.all() {
        let version = b.served.get().store().schema_version()?;
        if version != Some(crate::store::SCHEMA_VERSION) {
            return Err(ApiError::new(
                axum::http::StatusCode::SERVICE_UNAVAILABLE,
                "not_ready",
                format!(
                    "body {}: store schema version {version:?}, expected {}",
                    b.name,
                    crate::store::SCHEMA_VERSION
                ),
            ));
        }
    }
    let (load, failed) = load_status(&state);
    if let Some(why) = failed {
        return Err(ApiError::new(
            axum::http::StatusCode::SERVICE_UNAVAILABLE,
            "not_ready",
            format!("loading the index failed ({why}); searches are refused: see the log"),
        ));
    }
    let index = state.index.get();
    let w = writability(&state);
    Ok(Json(Ready {
        status: if w.writable { "ready" } else { "read_only" },
        model_leaves: index.model.tree.leaves.len(),
        schema_version: crate::store::SCHEMA_VERSION,
        writable: w.writable,
        free_bytes: w.free_bytes,
        min_free_bytes: w.min_free_bytes,
        not_writable_because: w.reason,
        features: load.phase,
        features_takes_loaded: load.takes_loaded,
        features_takes: load.takes,
    }))
}

pub async fn metrics(State(state): State<AppState>) -> Result<impl IntoResponse, ApiError> {
    let index = state.index.get();
    let leaves = index.model.tree.leaves.len();
    let lives: Vec<_> = state.bodies.all().iter().map(|b| b.served.get()).collect();
    // Takes, frames, postings and bytes of every body's store together.
    let (stats, frames) = tokio::task::spawn_blocking(move || {
        let mut frames = 0u64;
        let mut all: Option<crate::store::StoreStats> = None;
        for live in &lives {
            frames += (live.store().takes()?.iter())
                .map(|(_, m)| m.frames as u64)
                .sum::<u64>();
            let s = live.store().stats()?;
            all = Some(match all {
                None => s,
                Some(a) => a.plus(&s),
            });
        }
        Ok::<_, crate::store::StoreError>((all.expect("one body at least"), frames))
    })
    .await
    .map_err(|e| ApiError::internal(e.to_string()))??;
    let space = writability(&state);
    let gauges = [
        (
            "mocapdb_model_leaves",
            "Leaves of the loaded model.",
            leaves as f64,
        ),
        ("mocapdb_takes", "Takes in the store.", stats.takes as f64),
        (
            "mocapdb_frames",
            "Frames of the stored takes.",
            frames as f64,
        ),
        (
            "mocapdb_index_postings",
            "n-gram postings in the index.",
            stats.postings as f64,
        ),
        (
            "mocapdb_store_disk_bytes",
            "Bytes of the store on disk.",
            stats.disk_bytes as f64,
        ),
        (
            "mocapdb_store_writable",
            "1 when every store takes writes; 0 when one refuses them (disk under store.min_free_bytes, or a failed write: GET /readyz says why).",
            if space.writable { 1.0 } else { 0.0 },
        ),
        (
            "mocapdb_store_free_bytes",
            "Bytes free on the stores' disks (the least of them; -1 where it cannot be read).",
            space.free_bytes.map_or(-1.0, |b| b as f64),
        ),
        (
            "mocapdb_heavy_slots_free",
            "Heavy-request slots free now (server.max_heavy_requests).",
            state.heavy.available_permits() as f64,
        ),
        (
            "process_resident_memory_bytes",
            "Resident memory of the process (VmRSS; 0 where /proc is absent).",
            resident_bytes() as f64,
        ),
    ];
    Ok((
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        state.metrics.render(&gauges),
    ))
}

pub async fn not_found() -> ApiError {
    ApiError::not_found("no such route; see openapi.yaml for the API")
}

/// The process's resident memory (`VmRSS` of `/proc/self/status`), 0 where it cannot be read.
fn resident_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}
