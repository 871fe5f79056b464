//! `GET /v1/backup`: the online backup of every body's store, streamed as a tar archive
//! (`store::backup` says what it holds and what consistent means).
//!
//! The archive is written on a blocking thread into a channel of [`CHANNEL_FRAMES`] pieces of
//! [`PIECE_BYTES`] each, which the response body drains: the client's pace is the backup's
//! (the thread waits when the channel is full), and the service holds at most the channel,
//! one piece being filled and what `store::backup::write` holds (a 4 MiB chunk and the value
//! being read), about 6 MiB, whatever the stores hold. One backup runs at a time (409
//! `backup_running`); a generation switch of a body waits for it (`Store::exclude_backups`),
//! uploads, deletes and reads do not. A failure after the first byte (a disk error, a switch
//! that did not wait) ends the response without the archive's end, so the client sees a
//! broken transfer and `mocapdb verify-backup` refuses what it got.

use super::error::ApiError;
use super::AppState;
use axum::body::{Body, Bytes};
use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::Response;
use http_body_util::channel::{Channel, Sender};
use std::io::{self, Write};
use std::sync::Arc;

/// Pieces of the archive the channel holds.
pub const CHANNEL_FRAMES: usize = 4;
/// Bytes of one piece.
pub const PIECE_BYTES: usize = 256 << 10;

/// The stores to back up: the first body's, then every other body's with its folder's files.
fn sources(state: &AppState) -> Vec<crate::store::backup::Source> {
    let primary = state.bodies.primary().clone();
    let mut stores: Vec<(String, crate::store::Store)> =
        vec![(primary.name.clone(), primary.served.get().store().clone())];
    for b in state.bodies.all() {
        stores.push((b.name.clone(), b.served.get().store().clone()));
    }
    for w in state.bodies.waiting() {
        stores.push((w.name.clone(), w.store.clone()));
    }
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::new();
    for (i, (body, store)) in stores.into_iter().enumerate() {
        if !seen.insert(store.path().to_path_buf()) {
            continue;
        }
        // The service's layout is `<store.path>.bodies/<folder>/store` beside the folder's
        // `body.json` and `model.bin`; a store elsewhere is named by its own folder.
        let path = store.path().to_path_buf();
        let named = |p: &std::path::Path| {
            p.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        };
        let (dir, files) = match (i, path.parent()) {
            (0, _) | (_, None) => (String::new(), Vec::new()),
            (_, Some(folder)) if path.file_name() == Some("store".as_ref()) => {
                let files = [super::served::BODY_FILE, "model.bin"]
                    .iter()
                    .map(|f| folder.join(f))
                    .filter(|f| f.is_file())
                    .collect();
                (named(folder), files)
            }
            _ => (named(&path), Vec::new()),
        };
        out.push(crate::store::backup::Source {
            store,
            dir,
            body,
            files,
        });
    }
    out
}

/// Writes into the response's channel, a piece at a time.
struct Pieces {
    tx: Option<Sender<Bytes, io::Error>>,
    rt: tokio::runtime::Handle,
    buf: Vec<u8>,
}

impl Pieces {
    fn send(&mut self) -> io::Result<()> {
        if self.buf.is_empty() {
            return Ok(());
        }
        let piece = std::mem::replace(&mut self.buf, Vec::with_capacity(PIECE_BYTES));
        let tx = self.tx.as_mut().expect("not aborted");
        self.rt
            .block_on(tx.send_data(Bytes::from(piece)))
            .map_err(|_| io::Error::new(io::ErrorKind::BrokenPipe, "the client went away"))
    }
}

impl Write for Pieces {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        let n = data.len().min(PIECE_BYTES - self.buf.len());
        self.buf.extend_from_slice(&data[..n]);
        if self.buf.len() >= PIECE_BYTES {
            self.send()?;
        }
        Ok(n)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.send()
    }
}

/// `GET /v1/backup`: 200 with the archive, streamed; 409 while another backup runs.
pub async fn backup(State(state): State<AppState>) -> Result<Response, ApiError> {
    let slot = state.jobs.backup_slot().ok_or_else(|| {
        ApiError::new(
            StatusCode::CONFLICT,
            "backup_running",
            "a backup is being taken; one runs at a time: retry when it has ended",
        )
    })?;
    let sources = sources(&state);
    let (tx, body) = Channel::<Bytes, io::Error>::new(CHANNEL_FRAMES);
    let mut out = Pieces {
        tx: Some(tx),
        rt: tokio::runtime::Handle::current(),
        buf: Vec::with_capacity(PIECE_BYTES),
    };
    tokio::task::spawn_blocking(move || {
        let _slot = slot;
        let start = std::time::Instant::now();
        match crate::store::backup::write(&sources, &mut out) {
            Ok(m) => tracing::info!(
                stores = m.stores.len(),
                takes = m.stores.iter().map(|s| s.takes).sum::<usize>(),
                entries = m.entries.len(),
                seconds = start.elapsed().as_secs_f64(),
                "backup written"
            ),
            Err(e) => {
                tracing::error!(error = %e, "backup failed: the response ends without the archive's end");
                if let Some(tx) = out.tx.take() {
                    tx.abort(io::Error::other(e.to_string()));
                }
            }
        }
    });
    let name = format!(
        "attachment; filename=\"mocapdb-backup-{}.tar\"",
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs())
    );
    Response::builder()
        .header(header::CONTENT_TYPE, "application/x-tar")
        .header(header::CONTENT_DISPOSITION, name)
        .header(header::CACHE_CONTROL, "no-store")
        .body(Body::new(body))
        .map_err(|e| ApiError::internal(e.to_string()))
}

/// Held while a backup runs ([`super::jobs::Jobs::backup_slot`]).
pub struct Slot(pub(super) Arc<super::jobs::Jobs>);

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.end_backup();
    }
}
