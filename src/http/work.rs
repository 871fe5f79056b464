//! Request work off the async workers: [`heavy`] (CPU- and memory-heavy work, behind a permit
//! of [`AppState::heavy`]) and [`blocking`] (reads), both on tokio's blocking pool, and
//! [`compute`] (heavy work that only computes, behind the same permits, on rayon's pool).
//!
//! Why two pools for heavy work: the estimation core is parallel over frames with rayon. Called
//! from a blocking thread, every parallel pass of a request hands its work to rayon's workers
//! and sleeps until they are done (a wake-up and a context switch each way, several passes a
//! request), and with requests in flight on every core the parallelism buys nothing. Run as a
//! rayon job, a request's passes split only when a worker is idle to steal the other half.
//! Work that waits on disk or locks (uploads, the store's reads) stays on the blocking pool:
//! a rayon worker that blocks holds a core's share of every parallel pass.

use super::error::ApiError;
use super::AppState;

/// Runs heavy request work on a blocking worker once a permit of [`AppState::heavy`] is free.
pub(super) async fn heavy<T: Send + 'static>(
    state: &AppState,
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    let permit = slot(state).await?;
    blocking(move || {
        let _held = permit;
        f()
    })
    .await
}

/// A permit of [`AppState::heavy`], counted as waiting in the metrics until it is free.
async fn slot(state: &AppState) -> Result<tokio::sync::OwnedSemaphorePermit, ApiError> {
    let _waiting = state.metrics.waiting_for_slot();
    state
        .heavy
        .clone()
        .acquire_owned()
        .await
        .map_err(|_| ApiError::internal("the service is shutting down"))
}

/// Runs request work on a blocking worker at once (reads: no permit).
pub(super) async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError::internal(format!("worker failed: {e}")))?
}

/// Runs heavy work that only computes (no disk, no lock held across a parallel pass: a rayon
/// worker waiting in a join may run another request's job) as a job on rayon's global pool
/// once a permit of [`AppState::heavy`] is free. A panic is answered 500, as a blocking
/// worker's is.
pub(super) async fn compute<T: Send + 'static>(
    state: &AppState,
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    let permit = slot(state).await?;
    on_rayon(move || {
        let _held = permit;
        f()
    })
    .await
}

/// Runs `f` as a job on rayon's global pool and waits for it without blocking the async
/// worker; a panic is an internal error.
async fn on_rayon<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    let (tx, rx) = tokio::sync::oneshot::channel();
    rayon::spawn(move || {
        let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
        // The request may have been abandoned (its time limit): nobody waits for the answer.
        let _ = tx.send(out);
    });
    match rx.await {
        Ok(Ok(answer)) => answer,
        Ok(Err(_)) => Err(ApiError::internal("worker failed: it panicked")),
        Err(_) => Err(ApiError::internal(
            "worker failed: it ended without an answer",
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    #[tokio::test]
    async fn rayon_work_answers_its_value_and_a_panic_is_an_internal_error() {
        let sum = on_rayon(|| Ok((0..10_000u64).into_par_iter().sum::<u64>()))
            .await
            .unwrap();
        assert_eq!(sum, 49_995_000);
        let failed = on_rayon(|| -> Result<(), ApiError> { panic!("a bug") })
            .await
            .unwrap_err();
        assert_eq!(failed.status, axum::http::StatusCode::INTERNAL_SERVER_ERROR);
        // The pool lives on after the panic.
        assert!(on_rayon(|| Ok(rayon::current_num_threads() > 0))
            .await
            .unwrap());
    }
}
