//! Request work off the async workers: [`heavy`] (CPU- and memory-heavy work, behind a permit
//! of [`AppState::heavy`]) and [`blocking`] (reads), both on tokio's blocking pool.

use super::error::ApiError;
use super::AppState;

/// Runs heavy request work on a blocking worker once a permit of [`AppState::heavy`] is free.
pub(super) async fn heavy<T: Send + 'static>(
    state: &AppState,
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    let waiting = state.metrics.waiting_for_slot();
    let permit = state
        .heavy
        .clone()
        .acquire_owned()
        .await
        .map_err(|_| ApiError::internal("the service is shutting down"))?;
    drop(waiting);
    blocking(move || {
        let _held = permit;
        f()
    })
    .await
}

/// Runs request work on a blocking worker at once (reads: no permit).
pub(super) async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError::internal(format!("worker failed: {e}")))?
}
