//! The listener: hyper's HTTP/1.1 server under the router, with the connection limits of
//! `[server]` ([`Connections`]): header read and idle timeouts, a connection limit (the oldest
//! idle connection makes room) and a shutdown grace.

use super::config;
use super::error;
use axum::extract::Request;
use axum::Router;
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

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
        let stream = match accepted {
            Ok((stream, _peer)) => stream,
            Err(e) => {
                accept_failed(&e, &registry).await;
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
        tasks.spawn(connection(
            stream,
            app.clone(),
            conn,
            limits,
            registry.clone(),
            id,
        ));
    }
    drop(listener);
    drain(&registry, &mut tasks, limits.shutdown_grace).await;
    Ok(())
}

/// After a failed accept: out of file descriptors, or a connection reset before accept; the
/// listener itself is fine. Makes room (when out of descriptors) and backs off a little so a
/// full table does not spin.
async fn accept_failed(e: &std::io::Error, registry: &Registry) {
    tracing::warn!(error = %e, "accept failed");
    // EMFILE, ENFILE (Linux numbering): out of descriptors. When an idle connection was closed
    // to make room, accept again as soon as its task has let the descriptor go (a 10 ms pause
    // per connection waiting in the backlog held /healthz up for a second behind 100 of them).
    if matches!(e.raw_os_error(), Some(23 | 24)) && evict_idle(registry) {
        tokio::task::yield_now().await;
        return;
    }
    tokio::time::sleep(Duration::from_millis(10)).await;
}

/// One connection's stack, outermost first: hyper's HTTP/1.1 server (header read timeout,
/// head size limit, keep-alive), the idle clock ([`IdleIo`]), the JSON bodies of hyper's own
/// error answers ([`error::ParseErrorBodies`]), the socket; each request goes through `app`,
/// counted in flight. Runs until the connection ends or is told to close (a busy connection
/// told at shutdown finishes its request first), then leaves the registry.
async fn connection(
    stream: tokio::net::TcpStream,
    app: Router,
    conn: Arc<Conn>,
    limits: Connections,
    registry: Registry,
    id: u64,
) {
    use std::sync::atomic::Ordering;
    let c = conn.clone();
    let svc = hyper::service::service_fn(move |req: Request<hyper::body::Incoming>| {
        use tower::ServiceExt;
        let guard = InFlight::new(&c);
        let (parts, body) = req.into_parts();
        let (body, read) = ReadToEnd::new(body);
        let fut = app
            .clone()
            .oneshot(Request::from_parts(parts, axum::body::Body::new(body)));
        async move {
            let r = fut.await;
            drop(guard);
            r.map(|resp| read.close_unless_read(resp))
        }
    });
    // hyper's own answers to requests it cannot parse get the JSON error body too.
    let stream = error::ParseErrorBodies::new(stream);
    let io = hyper_util::rt::TokioIo::new(IdleIo::new(stream, limits.idle_timeout));
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(hyper_util::rt::TokioTimer::new())
        .header_read_timeout(limits.header_read_timeout)
        // A request head over this is 431 (by default hyper buffers up to ~400 KB, in practice
        // more, before it gives up).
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
}

/// A request body that says when it has been read to its end. An answer sent before that (a
/// 404, 405, 413 or 415 given before the body is read) makes hyper close the connection
/// after it, since the rest of the body cannot be told from the next request; the answer says
/// so with `Connection: close` ([`BodyRead::close_unless_read`]), or a keep-alive client
/// sends its next request on a socket that is closing, and fails it.
struct ReadToEnd {
    inner: hyper::body::Incoming,
    done: Arc<std::sync::atomic::AtomicBool>,
}

/// Whether a [`ReadToEnd`] body was read to its end.
struct BodyRead(Arc<std::sync::atomic::AtomicBool>);

impl ReadToEnd {
    fn new(inner: hyper::body::Incoming) -> (ReadToEnd, BodyRead) {
        use hyper::body::Body;
        let done = Arc::new(std::sync::atomic::AtomicBool::new(inner.is_end_stream()));
        (
            ReadToEnd {
                inner,
                done: done.clone(),
            },
            BodyRead(done),
        )
    }
}

impl hyper::body::Body for ReadToEnd {
    type Data = hyper::body::Bytes;
    type Error = hyper::Error;

    fn poll_frame(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Result<hyper::body::Frame<Self::Data>, Self::Error>>> {
        use std::task::Poll;
        let r = std::pin::Pin::new(&mut self.inner).poll_frame(cx);
        let ended = match &r {
            Poll::Ready(None) => true,
            Poll::Ready(Some(Ok(_))) => self.inner.is_end_stream(),
            _ => false,
        };
        if ended {
            self.done.store(true, std::sync::atomic::Ordering::SeqCst);
        }
        r
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> hyper::body::SizeHint {
        self.inner.size_hint()
    }
}

impl BodyRead {
    /// `resp`, with `Connection: close` when the request body was not read to its end.
    fn close_unless_read(&self, mut resp: axum::response::Response) -> axum::response::Response {
        if !self.0.load(std::sync::atomic::Ordering::SeqCst) {
            resp.headers_mut().insert(
                axum::http::header::CONNECTION,
                axum::http::HeaderValue::from_static("close"),
            );
        }
        resp
    }
}

/// Shutdown: every open connection is told to close (idle ones at once, busy ones after their
/// request), and those still open after `grace` are closed.
async fn drain(registry: &Registry, tasks: &mut tokio::task::JoinSet<()>, grace: Duration) {
    use std::sync::atomic::Ordering;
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
    let deadline = tokio::time::sleep(grace);
    tokio::pin!(deadline);
    loop {
        tokio::select! {
            r = tasks.join_next() => if r.is_none() { break },
            _ = &mut deadline => {
                tracing::warn!(
                    connections = tasks.len(),
                    grace_secs = grace.as_secs_f64(),
                    "shutdown grace over: closing the connections still open"
                );
                tasks.abort_all();
                while tasks.join_next().await.is_some() {}
                break;
            }
        }
    }
}

/// A stream that fails with `TimedOut` once no byte has moved either way for `timeout`
/// while the connection waits on it (reads or writes pending).
pub struct IdleIo<T> {
    inner: T,
    timeout: Duration,
    sleep: std::pin::Pin<Box<tokio::time::Sleep>>,
}

impl<T> IdleIo<T> {
    /// `inner`, failing once idle for `timeout`.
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
