//! The service under hostile input (issue 16): what an attacker on the network can make it
//! hold (metrics series, connections) and what it refuses (cross-site writes, foreign hosts).

#[path = "common/mod.rs"]
#[allow(dead_code)]
mod common;

use mocapdb::formats;
use mocapdb::http::{self, AppState};
use mocapdb::model::{self, artifact, Model, NoProgress, TrainConfig, TrainingSet};
use mocapdb::search::Index;
use mocapdb::store::Store;
use rand::{Rng, SeedableRng};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

/// Held by the tests that time the server or start `mocapdb serve` processes (which train a
/// model on both cores), so that the ones measuring latency do not measure each other.
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

fn sample(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("data/sample")
        .join(name)
}

/// A small model (one bundled take), trained once per test binary.
fn model() -> Arc<Model> {
    static MODEL: OnceLock<Arc<Model>> = OnceLock::new();
    MODEL
        .get_or_init(|| {
            let takes = vec![formats::load(&sample("c3d/07_12.c3d")).unwrap()];
            let labels = model::default_marker_set(&takes);
            let set = TrainingSet::build(&takes, &labels).unwrap();
            Arc::new(
                model::train(&set, &TrainConfig::default(), &NoProgress)
                    .unwrap()
                    .0,
            )
        })
        .clone()
}

struct App {
    addr: std::net::SocketAddr,
    base: String,
    client: crate::client::Client,
    _dir: tempfile::TempDir,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    server: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

fn state(dir: &std::path::Path) -> AppState {
    let store = Store::open(&dir.join("store"), true).unwrap();
    let index = Index::bind(store, &artifact::to_bytes(&model()), None).unwrap();
    index.preload().unwrap();
    let import = mocapdb::import::ImportOptions::for_model(&index.model);
    let served = Arc::new(http::served::Served::new(index));
    AppState {
        index: served.clone(),
        bodies: Arc::new(http::served::Bodies::one(http::served::Body::new(
            served,
            import.clone(),
        ))),
        metrics: Arc::default(),
        tokens: Arc::new(Vec::new()),
        writes: Arc::default(),
        heavy: Arc::new(tokio::sync::Semaphore::new(2)),
        viewer_dir: None,
        import: Arc::new(import),
        request_memory: 1 << 30,
        jobs: Arc::default(),
        keep_originals: true,
    }
}

async fn spawn() -> App {
    spawn_with(http::Connections::default()).await
}

async fn spawn_with(limits: http::Connections) -> App {
    let dir = tempfile::tempdir().unwrap();
    let app = http::router(state(dir.path()), 64 << 20, Duration::from_secs(30));
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(http::serve_with(
        listener,
        app,
        async {
            let _ = rx.await;
        },
        limits,
    ));
    App {
        addr,
        base: format!("http://{addr}"),
        client: crate::client::Client::new(),
        _dir: dir,
        stop: Some(tx),
        server: Some(server),
    }
}

impl App {
    fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    /// `GET /healthz` on a new connection: its status and how long it took.
    async fn healthz(&self) -> (u16, Duration) {
        let t = std::time::Instant::now();
        let client = crate::client::Client::builder()
            .timeout(Duration::from_secs(10))
            .build()
            .unwrap();
        let s = client
            .get(self.url("/healthz"))
            .send()
            .await
            .map_or(0, |r| r.status().as_u16());
        (s, t.elapsed())
    }

    /// `n` connections that never send a byte.
    fn silent(&self, n: usize) -> Vec<TcpStream> {
        (0..n)
            .map(|_| TcpStream::connect(self.addr).unwrap())
            .collect()
    }

    async fn stop(mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(h) = self.server.take() {
            h.await.unwrap().unwrap();
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn random_methods_leave_metrics_small() {
    let app = spawn().await;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(16);
    let methods: Vec<String> = (0..10_000)
        .map(|_| {
            let len = rng.gen_range(1..=200);
            (0..len)
                .map(|_| rng.gen_range(b'A'..=b'Z') as char)
                .collect()
        })
        .collect();
    let app = Arc::new(app);
    let mut tasks = Vec::new();
    for chunk in methods.chunks(1250) {
        let chunk = chunk.to_vec();
        let app = app.clone();
        tasks.push(tokio::spawn(async move {
            for (i, m) in chunk.iter().enumerate() {
                let method = crate::client::Method::from_bytes(m.as_bytes()).unwrap();
                // Odd requests on no route, even ones on a route (`% 2 == 1`: no MSRV-bound lint).
                let path = if i % 2 == 1 {
                    format!("/no/such/{m}")
                } else {
                    "/v1/takes".to_string()
                };
                let r = app
                    .client
                    .request(method, app.url(&path))
                    .send()
                    .await
                    .unwrap();
                assert!(r.status().is_client_error(), "{m}: {}", r.status());
            }
        }));
    }
    for t in tasks {
        t.await.unwrap();
    }
    let text = app
        .client
        .get(app.url("/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        text.len() < 32 << 10,
        "/metrics is {} bytes after 10,000 random methods",
        text.len()
    );
    assert!(text.contains("method=\"OTHER\""), "{text}");
    assert!(text.contains("route=\"unmatched\""), "{text}");
    let app = Arc::into_inner(app).unwrap();
    app.stop().await;
}

/// Waits until the server closes `s` (EOF or reset); `None` if it is still open at `limit`.
/// Blocks (in place: the server runs on the same runtime).
fn closed_within(s: &mut TcpStream, limit: Duration) -> Option<Duration> {
    tokio::task::block_in_place(|| {
        let t = std::time::Instant::now();
        let mut buf = [0u8; 1024];
        loop {
            let left = limit.saturating_sub(t.elapsed());
            if left.is_zero() {
                return None;
            }
            s.set_read_timeout(Some(left)).unwrap();
            match s.read(&mut buf) {
                Ok(0) => return Some(t.elapsed()),
                Ok(_) => {} // an error answer (408) before the close
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(_) => return Some(t.elapsed()),
            }
        }
    })
}

fn limits(header_secs: f64, idle_secs: f64, max: usize, grace_secs: f64) -> http::Connections {
    http::Connections {
        header_read_timeout: Duration::from_secs_f64(header_secs),
        idle_timeout: Duration::from_secs_f64(idle_secs),
        max_connections: max,
        shutdown_grace: Duration::from_secs_f64(grace_secs),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silent_sockets_are_closed_after_the_header_timeout_and_healthz_answers_meanwhile() {
    let _serial = SERIAL.lock().await;
    let app = spawn_with(limits(2.0, 60.0, 512, 5.0)).await;
    let mut socks = app.silent(200);
    // A slow-header client: half a request line, then nothing.
    socks[0].write_all(b"GET /healthz HT").unwrap();
    for _ in 0..3 {
        let (status, took) = app.healthz().await;
        assert_eq!(status, 200);
        assert!(took < Duration::from_secs(1), "healthz took {took:?}");
    }
    let mut slowest = Duration::ZERO;
    for (i, s) in socks.iter_mut().enumerate() {
        let t = closed_within(s, Duration::from_secs(6))
            .unwrap_or_else(|| panic!("silent socket {i} still open after 6 s"));
        slowest = slowest.max(t);
    }
    eprintln!("200 silent sockets closed; the last {slowest:?} after the first was checked");
    assert_eq!(app.healthz().await.0, 200);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_upload_is_closed_after_the_idle_timeout() {
    let _serial = SERIAL.lock().await;
    let app = spawn_with(limits(30.0, 1.5, 512, 5.0)).await;
    let mut s = TcpStream::connect(app.addr).unwrap();
    s.write_all(
        b"POST /v1/search HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n\
          Content-Length: 1000\r\n\r\n{\"take\":",
    )
    .unwrap();
    let t = closed_within(&mut s, Duration::from_secs(6))
        .expect("a stalled upload still open after 6 s");
    assert!(
        t >= Duration::from_secs(1),
        "closed after {t:?}, before the idle timeout"
    );
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn at_the_connection_limit_idle_connections_make_room_and_healthz_answers() {
    let _serial = SERIAL.lock().await;
    let app = spawn_with(limits(30.0, 60.0, 50, 5.0)).await;
    // Four times the limit of silent sockets, all well within the 30 s header timeout.
    let mut socks = app.silent(200);
    for _ in 0..5 {
        let (status, took) = app.healthz().await;
        assert_eq!(status, 200);
        assert!(took < Duration::from_secs(1), "healthz took {took:?}");
    }
    // The oldest ones were closed to admit the newer ones, and no more than the limit stay.
    assert!(closed_within(&mut socks[0], Duration::from_secs(2)).is_some());
    std::thread::sleep(Duration::from_millis(300));
    let mut open = 0;
    for s in socks.iter_mut() {
        if closed_within(s, Duration::from_millis(5)).is_none() {
            open += 1;
        }
    }
    assert!(
        open <= 50,
        "{open} of 200 silent sockets open at a limit of 50"
    );
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silent_connections_do_not_delay_shutdown() {
    let _serial = SERIAL.lock().await;
    let app = spawn_with(limits(60.0, 120.0, 512, 2.0)).await;
    let _socks = app.silent(5);
    // A kept-alive connection that served a request and is idle now.
    let client = crate::client::Client::new();
    assert!(client
        .get(app.url("/healthz"))
        .send()
        .await
        .unwrap()
        .status()
        .is_success());
    let t = std::time::Instant::now();
    app.stop().await;
    let took = t.elapsed();
    assert!(took < Duration::from_secs(2), "shutdown took {took:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_lets_a_request_in_flight_finish_within_the_grace() {
    let _serial = SERIAL.lock().await;
    let app = spawn_with(limits(60.0, 120.0, 512, 5.0)).await;
    // A request whose body is still coming when shutdown starts: it is in flight.
    let mut s = TcpStream::connect(app.addr).unwrap();
    let body = br#"{"take": 999999, "from": 0, "to": 10}"#;
    let head = format!(
        "POST /v1/search HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes()).unwrap();
    s.write_all(&body[..5]).unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let stopping = tokio::spawn(app.stop());
    tokio::time::sleep(Duration::from_millis(300)).await;
    s.write_all(&body[5..]).unwrap();
    let mut answer = Vec::new();
    s.set_read_timeout(Some(Duration::from_secs(4))).unwrap();
    let _ = tokio::task::block_in_place(|| s.read_to_end(&mut answer));
    let answer = String::from_utf8_lossy(&answer);
    assert!(answer.starts_with("HTTP/1.1 404"), "{answer}");
    tokio::time::timeout(Duration::from_secs(6), stopping)
        .await
        .expect("shutdown within the grace")
        .unwrap();
}

/// Opens the store at `path`, waiting while the last one's background flusher (sled's thread
/// outlives the handle for a moment) still holds the lock, as a restarted process would.
fn reopen(path: &std::path::Path) -> Store {
    let t = std::time::Instant::now();
    loop {
        match Store::open(path, true) {
            Ok(s) => return s,
            Err(e) if t.elapsed() < Duration::from_secs(10) && e.to_string().contains("lock") => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => panic!("{e}"),
        }
    }
}

#[test]
fn take_ids_stay_dense_over_100_open_ingest_close_cycles_and_are_never_reused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("store");
    let bytes = artifact::to_bytes(&model());
    let mut take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let mut ids = Vec::new();
    for cycle in 0..100u32 {
        let store = reopen(&path);
        assert_eq!(store.next_take_id(), cycle, "cycle {cycle}");
        let index = Index::bind(store, &bytes, None).unwrap();
        take.name = format!("take-{cycle}");
        let done = mocapdb::ingest::ingest(&index, &take, "hostile").unwrap();
        ids.push(done.id);
        if cycle % 10 == 9 {
            // The newest take goes; its id must not come back.
            assert!(index.store().delete_take(done.id).unwrap());
        }
    }
    assert_eq!(ids, (0..100).collect::<Vec<_>>());
    let store = reopen(&path);
    let kept: Vec<u32> = store
        .takes()
        .unwrap()
        .into_iter()
        .map(|(id, _)| id)
        .collect();
    let want: Vec<u32> = (0..100).filter(|i| i % 10 != 9).collect();
    assert_eq!(kept, want);
    assert_eq!(store.next_take_id(), 100);
    let c = store.check().unwrap();
    assert_eq!((c.orphan_keys, c.orphan_blobs), (0, 0));
    assert!(c.incomplete_takes.is_empty());
}

/// Sends `head` (request line and headers, without the final blank line) and `body` on a
/// connection of its own; returns the status and the body as JSON (Null when it is not).
fn raw(addr: std::net::SocketAddr, head: &str, body: &[u8]) -> (u16, serde_json::Value) {
    tokio::task::block_in_place(|| {
        let mut s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        let req = format!(
            "{head}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
            body.len()
        );
        s.write_all(req.as_bytes()).unwrap();
        s.write_all(body).unwrap();
        let mut out = Vec::new();
        s.read_to_end(&mut out).unwrap();
        let text = String::from_utf8_lossy(&out);
        let status = text
            .split(' ')
            .nth(1)
            .and_then(|c| c.parse().ok())
            .unwrap_or(0);
        let body = text.split("\r\n\r\n").nth(1).unwrap_or("");
        (status, serde_json::from_str(body).unwrap_or_default())
    })
}

fn code(v: &serde_json::Value) -> &str {
    v["error"]["code"].as_str().unwrap_or("<no error code>")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cross_site_writes_are_refused_and_same_origin_ones_accepted() {
    let app = spawn().await;
    let port = app.addr.port();
    let c3d = std::fs::read(sample("c3d/07_12.c3d")).unwrap();
    // A "simple" cross-origin request a page can send without a preflight.
    let (s, v) = raw(
        app.addr,
        &format!(
            "POST /v1/takes?name=evil HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\
             Content-Type: text/plain\r\nOrigin: http://evil.example"
        ),
        &c3d,
    );
    assert_eq!((s, code(&v)), (403, "cross_site"), "{v}");
    let (s, v) = raw(
        app.addr,
        &format!(
            "POST /v1/takes?name=evil HTTP/1.1\r\nHost: localhost:{port}\r\n\
             Content-Type: text/plain\r\nSec-Fetch-Site: cross-site"
        ),
        &c3d,
    );
    assert_eq!((s, code(&v)), (403, "cross_site"), "{v}");
    // Another port of the same host is another origin.
    let (s, v) = raw(
        app.addr,
        &format!(
            "DELETE /v1/takes/0 HTTP/1.1\r\nHost: localhost:{port}\r\nOrigin: http://localhost:1"
        ),
        b"",
    );
    assert_eq!((s, code(&v)), (403, "cross_site"), "{v}");
    let (s, v) = raw(
        app.addr,
        &format!("DELETE /v1/takes/0 HTTP/1.1\r\nHost: localhost:{port}\r\nOrigin: null"),
        b"",
    );
    assert_eq!((s, code(&v)), (403, "cross_site"), "{v}");
    let listed = app
        .client
        .get(app.url("/v1/takes"))
        .send()
        .await
        .unwrap()
        .json::<serde_json::Value>()
        .await
        .unwrap();
    assert!(!listed.to_string().contains("evil"), "{listed}");
    // The service's own page (same origin) and clients that are not browsers may write.
    let (s, v) = raw(
        app.addr,
        &format!(
            "POST /v1/takes?name=mine HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\
             Origin: http://127.0.0.1:{port}\r\nSec-Fetch-Site: same-origin"
        ),
        &c3d,
    );
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_u64().unwrap();
    let r = app
        .client
        .delete(app.url(&format!("/v1/takes/{id}")))
        .send()
        .await
        .unwrap();
    assert!(r.status().is_success(), "{}", r.status());
    // Reads carry no such check (a page cannot read a cross-origin answer without CORS).
    let (s, _) = raw(
        app.addr,
        &format!("GET /v1/takes HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nOrigin: http://evil.example"),
        b"",
    );
    assert_eq!(s, 200);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn foreign_host_headers_are_refused() {
    let app = spawn().await;
    let port = app.addr.port();
    for host in [
        format!("rebound.example:{port}"),
        "evil.example".to_string(),
        format!("localhost.evil.example:{port}"),
        format!("10.9.8.7:{port}"),
    ] {
        for path in ["/v1/takes", "/healthz", "/"] {
            let (s, v) = raw(
                app.addr,
                &format!("GET {path} HTTP/1.1\r\nHost: {host}"),
                b"",
            );
            assert_eq!(
                (s, code(&v)),
                (421, "host_not_allowed"),
                "{host} {path}: {v}"
            );
        }
    }
    for host in [
        format!("127.0.0.1:{port}"),
        format!("localhost:{port}"),
        format!("[::1]:{port}"),
        "LocalHost".to_string(),
    ] {
        let (s, v) = raw(
            app.addr,
            &format!("GET /v1/takes HTTP/1.1\r\nHost: {host}"),
            b"",
        );
        assert_eq!(s, 200, "{host}: {v}");
    }
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn configured_host_names_are_answered() {
    let dir = tempfile::tempdir().unwrap();
    let bind: std::net::SocketAddr = "127.0.0.1:0".parse().unwrap();
    let hosts = http::Hosts::for_bind(&bind, &["mocap.studio.lan".to_string()]);
    let app = http::router_with(state(dir.path()), 64 << 20, Duration::from_secs(30), hosts);
    let listener = tokio::net::TcpListener::bind(bind).await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(http::serve(listener, app, async {
        let _ = rx.await;
    }));
    let (s, _) = raw(
        addr,
        "GET /healthz HTTP/1.1\r\nHost: mocap.studio.lan:8080",
        b"",
    );
    assert_eq!(s, 200);
    let (s, _) = raw(
        addr,
        "GET /healthz HTTP/1.1\r\nHost: other.studio.lan:8080",
        b"",
    );
    assert_eq!(s, 421);
    let _ = tx.send(());
    server.await.unwrap().unwrap();
}

/// `mocapdb serve` on a fresh port over `dir` (model and store there, bootstrapping from the
/// bundled sample), stdout piped.
fn serve_process(dir: &std::path::Path) -> std::process::Child {
    serve_process_with(dir, &[])
}

use common::listening;

/// The names of the takes `addr` serves.
fn served_takes(addr: std::net::SocketAddr) -> Vec<String> {
    let (s, v) = raw(addr, "GET /v1/takes HTTP/1.1\r\nHost: 127.0.0.1", b"");
    assert_eq!(s, 200, "{v}");
    let list = v
        .get("takes")
        .and_then(|t| t.as_array())
        .or_else(|| v.as_array())
        .cloned()
        .unwrap_or_default();
    let mut names: Vec<String> = list
        .iter()
        .map(|t| t["name"].as_str().unwrap_or("?").to_string())
        .collect();
    names.sort();
    names
}

/// Takes a first start stores: the bundled sample's C3D (the marker body), BVH and AMC (the
/// skeleton body, `model.bootstrap_more`).
fn sample_takes() -> usize {
    [("c3d", "c3d"), ("bvh", "bvh"), ("asfamc", "amc")]
        .iter()
        .map(|(dir, ext)| {
            std::fs::read_dir(sample(dir))
                .unwrap()
                .filter(|e| {
                    e.as_ref()
                        .unwrap()
                        .path()
                        .extension()
                        .is_some_and(|x| x.eq_ignore_ascii_case(ext))
                })
                .count()
        })
        .sum()
}

fn stop_process(mut child: std::process::Child) {
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let _ = child.wait();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_first_start_interrupted_after_saving_its_model_is_completed_by_the_next() {
    let _serial = SERIAL.lock().await;
    let full = tempfile::tempdir().unwrap();
    let mut child = serve_process(full.path());
    let (addr, took) = listening(&mut child);
    let want = served_takes(addr);
    assert_eq!(want.len(), sample_takes());
    stop_process(child);
    eprintln!("a first start took {took:?}");
    // The state a kill leaves between saving the model and storing the takes.
    let cut = tempfile::tempdir().unwrap();
    std::fs::copy(full.path().join("model.bin"), cut.path().join("model.bin")).unwrap();
    std::fs::write(cut.path().join("model.bin.bootstrapping"), b"").unwrap();
    let mut child = serve_process(cut.path());
    let (addr, _) = listening(&mut child);
    assert_eq!(served_takes(addr), want);
    stop_process(child);
    assert!(!cut.path().join("model.bin.bootstrapping").exists());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_first_start_killed_at_random_points_always_ends_with_the_whole_sample() {
    let _serial = SERIAL.lock().await;
    let dir = tempfile::tempdir().unwrap();
    let probe = tempfile::tempdir().unwrap();
    let mut child = serve_process(probe.path());
    let (_, first_start) = listening(&mut child);
    stop_process(child);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let rounds = 10;
    for _ in 0..rounds {
        let mut child = serve_process(dir.path());
        let at = first_start.mul_f64(rng.gen_range(0.0..1.2));
        std::thread::sleep(at);
        let _ = child.kill(); // SIGKILL
        let _ = child.wait();
    }
    let mut child = serve_process(dir.path());
    let (addr, _) = listening(&mut child);
    assert_eq!(served_takes(addr).len(), sample_takes());
    stop_process(child);
    assert!(!dir.path().join("model.bin.bootstrapping").exists());
}

/// A served process's `VmHWM` (peak resident set) and `VmRSS`, in bytes.
fn memory_of(pid: u32) -> (usize, usize) {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let kb = |key: &str| -> usize {
        status
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<usize>().ok())
            .unwrap_or_else(|| panic!("no {key} in /proc/{pid}/status"))
            * 1024
    };
    (kb("VmHWM:"), kb("VmRSS:"))
}

/// Resets the process's peak RSS to its current RSS (`clear_refs` 5, Linux 4.0+).
fn reset_peak(pid: u32) -> bool {
    std::fs::write(format!("/proc/{pid}/clear_refs"), "5").is_ok()
}

fn serve_process_with(dir: &std::path::Path, env: &[(&str, String)]) -> std::process::Child {
    common::serve_process(dir, env)
}

/// A served process under a memory budget, its peak RSS measured per request. Killed when
/// dropped (a failing test leaves no server behind).
struct Budgeted {
    child: std::process::Child,
    addr: std::net::SocketAddr,
    client: crate::client::Client,
}

impl Drop for Budgeted {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Budgeted {
    /// Stops the server with SIGTERM, as an operator would.
    fn stop(mut self) {
        let _ = std::process::Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let _ = self.child.wait();
    }

    /// Starts (bootstrapping in `dir`) with `server.max_request_memory_bytes = budget` and two
    /// heavy slots, and waits until it listens with its peak reset.
    fn start(dir: &std::path::Path, budget: usize) -> Budgeted {
        let env = [
            (
                "MOCAPDB__SERVER__MAX_REQUEST_MEMORY_BYTES",
                budget.to_string(),
            ),
            ("MOCAPDB__SERVER__MAX_HEAVY_REQUESTS", "2".to_string()),
            ("MOCAPDB__SERVER__REQUEST_TIMEOUT_SECS", "50".to_string()),
        ];
        let mut child = serve_process_with(dir, &env);
        let (mut addr, _) = listening(&mut child);
        if !reset_peak(child.id()) {
            // No clear_refs: a second start, which reuses the model and store (no training).
            stop_process(child);
            child = serve_process_with(dir, &env);
            addr = listening(&mut child).0;
        }
        Budgeted {
            child,
            addr,
            client: crate::client::Client::builder()
                .timeout(Duration::from_secs(120))
                .build()
                .unwrap(),
        }
    }

    /// Sends a request with the peak reset first; answers its status, JSON body, and how far
    /// the peak RSS rose above the RSS before it.
    async fn send(&self, r: crate::client::RequestBuilder) -> (u16, serde_json::Value, usize) {
        let pid = self.child.id();
        let before = if reset_peak(pid) {
            memory_of(pid).1
        } else {
            memory_of(pid).0
        };
        let resp = r.send().await.unwrap();
        let status = resp.status().as_u16();
        let body = resp.json().await.unwrap_or_default();
        let rise = memory_of(pid).0.saturating_sub(before);
        (status, body, rise)
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    /// [`Budgeted::start`] in a new folder; also answers `GET /v1/model` and its markers.
    async fn started(
        budget: usize,
    ) -> (tempfile::TempDir, Budgeted, serde_json::Value, Vec<String>) {
        let dir = tempfile::tempdir().unwrap();
        let s = Budgeted::start(dir.path(), budget);
        let model = s.get("/v1/model").await;
        let markers = strings(&model["markers"]);
        (dir, s, model, markers)
    }

    /// A JSON `POST` of `body` to `path`.
    fn post_json(&self, path: &str, body: Vec<u8>) -> crate::client::RequestBuilder {
        self.client
            .post(self.url(path))
            .header("content-type", "application/json")
            .body(body)
    }

    async fn get(&self, path: &str) -> serde_json::Value {
        self.client
            .get(self.url(path))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap()
    }
}

fn strings(v: &serde_json::Value) -> Vec<String> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap().to_string())
        .collect()
}

/// The hostile-input issue's JSON bomb: root markers only, zeros, `bytes` long.
fn zero_frames_json(roots: &[String], bytes: usize, wrap: bool) -> Vec<u8> {
    let row = format!("[{}]", vec!["0"; roots.len() * 3].join(","));
    let n = bytes / (row.len() + 1);
    let frames = vec![row.as_str(); n].join(",");
    let labels = serde_json::to_string(roots).unwrap();
    let frames_body = format!(r#"{{"labels":{labels},"fps":120,"frames":[{frames}]}}"#);
    if wrap {
        format!(r#"{{"frames":{frames_body},"k":5}}"#).into_bytes()
    } else {
        frames_body.into_bytes()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bombs_at_each_endpoint_are_refused_and_peak_rss_stays_under_the_budget() {
    let _serial = SERIAL.lock().await;
    let budget = 256usize << 20;
    let (_dir, s, model, markers) = Budgeted::started(budget).await;
    let roots = strings(&model["root_markers"]);
    let json_bomb = zero_frames_json(&roots, 60 << 20, false);
    let search_bomb = zero_frames_json(&roots, 60 << 20, true);
    // A C3D of the model's markers over as many frames as fit in 60 MB (float storage).
    let frames = (60 << 20) / (markers.len() * 16);
    let c3d_bomb = formats::c3d::write(&mocapdb::take::Take {
        name: "bomb".into(),
        fps: 120.0,
        labels: markers.clone(),
        positions_mm: vec![0.0; frames * markers.len() * 3],
        missing: vec![false; frames * markers.len()],
    });
    // An AMC of 3 million frame lines without values, for the sample skeleton.
    let asf = std::fs::read(sample("asfamc/02.asf")).unwrap();
    let mut amc = String::from(":FULLY-SPECIFIED\n:DEGREES\n");
    for f in 1..=3_000_000 {
        amc.push_str(&f.to_string());
        amc.push('\n');
    }
    let c = &s.client;
    let json = |path: &str, body: &[u8]| s.post_json(path, body.to_vec());
    let bytes = |path: &str, body: &[u8]| c.post(s.url(path)).body(body.to_vec());
    let cases: Vec<(&str, crate::client::RequestBuilder, &[u16])> = vec![
        ("ingest JSON", json("/v1/takes?name=b1", &json_bomb), &[413]),
        ("estimate", json("/v1/estimate", &json_bomb), &[413]),
        ("import JSON", json("/v1/import", &json_bomb), &[413]),
        ("compress JSON", json("/v1/compress", &json_bomb), &[413]),
        ("search", json("/v1/search", &search_bomb), &[413]),
        (
            "ingest C3D",
            bytes("/v1/takes?format=c3d&name=b2", &c3d_bomb),
            &[413],
        ),
        (
            "compress C3D",
            bytes("/v1/compress?format=c3d", &c3d_bomb),
            &[413],
        ),
        (
            "ingest BVH",
            bytes("/v1/takes?format=bvh&name=b3", &common::bvh_bomb()),
            &[413, 422],
        ),
        (
            "compress BVH",
            bytes("/v1/compress?format=bvh", &common::bvh_bomb()),
            &[413, 422],
        ),
        (
            "ingest ASF/AMC",
            c.post(s.url("/v1/takes?name=b4")).multipart(
                crate::client::multipart::Form::new()
                    .part("asf", crate::client::multipart::Part::bytes(asf))
                    .part(
                        "amc",
                        crate::client::multipart::Part::bytes(amc.into_bytes()),
                    ),
            ),
            &[413],
        ),
    ];
    let mut worst = 0;
    for (what, req, want) in cases {
        let (status, v, rise) = s.send(req).await;
        eprintln!(
            "{what}: {status} {} ; peak RSS rose {} MiB (budget {} MiB)",
            code(&v),
            rise >> 20,
            budget >> 20
        );
        assert!(want.contains(&status), "{what}: {status} {v}");
        let msg = v["error"]["message"].as_str().unwrap_or("");
        if status == 413 {
            assert_eq!(code(&v), "over_memory_budget", "{what}: {v}");
        }
        assert!(
            msg.contains("budget") || msg.contains("too large"),
            "{what}: {msg}"
        );
        assert!(rise <= budget, "{what}: peak RSS rose {rise} bytes");
        worst = worst.max(rise);
    }
    // Nothing was stored.
    assert!(served_takes(s.addr).iter().all(|n| !n.starts_with('b')));
    eprintln!("worst rise {} MiB", worst >> 20);
    s.stop();
}

/// Rows of `frame` (a full pose, as the service answers it) as a frames body of `n` frames.
fn repeated_frames(labels: &[String], frame: &serde_json::Value, n: usize) -> Vec<u8> {
    let row = serde_json::to_string(frame).unwrap();
    let frames = vec![row.as_str(); n].join(",");
    format!(
        r#"{{"labels":{},"fps":120,"frames":[{frames}]}}"#,
        serde_json::to_string(labels).unwrap()
    )
    .into_bytes()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_largest_requests_the_budget_admits_succeed_within_it() {
    use mocapdb::http::body::{Bounds, Work};
    let _serial = SERIAL.lock().await;
    let budget = 192usize << 20;
    let (_dir, s, _, markers) = Budgeted::started(budget).await;
    let one = s.get("/v1/takes/1/frames?from=0&to=1").await;
    let frame = &one["frames"][0];
    let row_bytes = serde_json::to_string(frame).unwrap().len() + 1;
    for (work, path, ok) in [
        (Work::Ingest, "/v1/takes?name=largest", 201),
        (Work::Estimate, "/v1/estimate", 200),
        (Work::Compress, "/v1/compress", 200),
    ] {
        // What the service charges per frame: the body's row, its values (f32, up to twice
        // over while the storage grows) and the work's cost.
        let b = Bounds {
            budget,
            frame_cost: markers.len() * work.bytes_per_point_frame(),
            max_labels: markers.len(),
            fixed: work.fixed_bytes(markers.len()),
        };
        let per_frame = row_bytes + 2 * 4 * markers.len() * 3 + b.frame_cost;
        let n = ((budget - b.fixed) / per_frame * 9 / 10).min(50_000);
        let req = s.post_json(path, repeated_frames(&markers, frame, n));
        let (status, v, rise) = s.send(req).await;
        eprintln!(
            "{work:?}: {n} frames ({} MiB body): {status}; peak RSS rose {} MiB (budget {} MiB)",
            (n * row_bytes) >> 20,
            rise >> 20,
            budget >> 20
        );
        assert_eq!(status, ok, "{work:?}: {v}");
        assert!(rise <= budget, "{work:?}: peak RSS rose {rise} bytes");
        // Twice as many frames are refused before the work.
        let req = s.post_json(path, repeated_frames(&markers, frame, 2 * n));
        let (status, v, rise) = s.send(req).await;
        assert_eq!((status, code(&v)), (413, "over_memory_budget"), "{work:?}");
        assert!(
            rise <= budget,
            "{work:?}: refused, peak RSS rose {rise} bytes"
        );
    }
    // The largest C3D ingest admitted, its coordinates jittered so that its original (kept
    // by default, zstd) compresses little: the compressed copy fits the budget too.
    let m = markers.len();
    let per_frame = m * (Work::Ingest.bytes_per_point_frame() + 13 + 16);
    let n = budget / per_frame * 9 / 10;
    let pose: Vec<f32> = frame
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap_or(0.0) as f32)
        .collect();
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut jitter = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 40) as f32 / (1u64 << 24) as f32 * 20.0 - 10.0
    };
    let take = mocapdb::take::Take {
        name: "jittered".into(),
        fps: 120.0,
        labels: markers.clone(),
        positions_mm: (0..n * 3 * m)
            .map(|i| pose[i % (3 * m)] + jitter())
            .collect(),
        missing: vec![false; n * m],
    };
    let c3d = mocapdb::formats::c3d::write(&take);
    drop(take);
    let sha = {
        use sha2::Digest;
        sha2::Sha256::digest(&c3d)
            .iter()
            .map(|x| format!("{x:02x}"))
            .collect::<String>()
    };
    let req = s
        .client
        .post(s.url("/v1/takes?name=largest-c3d&format=c3d"))
        .body(c3d.clone());
    let (status, v, rise) = s.send(req).await;
    eprintln!(
        "Ingest C3D: {n} frames ({} MiB body, its original kept): {status}; peak RSS rose {} MiB \
         (budget {} MiB)",
        c3d.len() >> 20,
        rise >> 20,
        budget >> 20
    );
    assert_eq!(status, 201, "{v}");
    assert!(rise <= budget, "C3D ingest: peak RSS rose {rise} bytes");
    let t = s.get(&format!("/v1/takes/{}", v["id"])).await;
    assert_eq!(t["original"]["sha256"], sha.as_str(), "{t}");
    assert!(t["original"]["stored_bytes"].as_u64().unwrap() > c3d.len() as u64 / 2);
    s.stop();
}

/// Sends `r`; its status and JSON body (Null when it is not JSON).
async fn answer(r: crate::client::RequestBuilder) -> (u16, serde_json::Value) {
    let resp = r.send().await.unwrap();
    let status = resp.status().as_u16();
    (status, resp.json().await.unwrap_or_default())
}

/// One frame of the bundled walk over `model`'s markers, as a JSON frames body at `fps`.
fn one_frame_body(model: &Model, fps: f64) -> serde_json::Value {
    let take = formats::load(&sample("c3d/07_12.c3d"))
        .unwrap()
        .select(&model.labels)
        .unwrap();
    let row: Vec<f32> = take.positions_mm[..model.labels.len() * 3].to_vec();
    serde_json::json!({"labels": model.labels, "fps": fps, "frames": [row]})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn extreme_frame_rates_are_refused_wherever_they_enter() {
    let app = spawn().await;
    let m = model();
    let c = &app.client;
    for fps in [1e308, 5e-324, 0.5, 20_000.0] {
        for path in ["/v1/takes?name=fast", "/v1/estimate", "/v1/compress"] {
            let (status, v) = answer(c.post(app.url(path)).json(&one_frame_body(&m, fps))).await;
            assert_eq!(
                (status, code(&v)),
                (422, "invalid_fps"),
                "{path} at {fps}: {v}"
            );
            let msg = v["error"]["message"].as_str().unwrap();
            assert!(msg.contains("between 1 and 10000 Hz"), "{msg}");
        }
    }
    // The bounds themselves are accepted.
    for fps in [1.0, 10_000.0] {
        assert_eq!(
            answer(
                c.post(app.url("/v1/estimate"))
                    .json(&one_frame_body(&m, fps))
            )
            .await
            .0,
            200,
            "{fps}"
        );
    }
    // A BVH Frame Time and a C3D point rate outside the range.
    let bvh = std::fs::read_to_string(sample("bvh/07_01.bvh")).unwrap();
    let at = bvh.find("Frame Time:").unwrap();
    let end = at + bvh[at..].find('\n').unwrap();
    for frame_time in ["1e-300", "1e300"] {
        let body = format!("{}Frame Time: {frame_time}{}", &bvh[..at], &bvh[end..]);
        let (status, v) = answer(c.post(app.url("/v1/compress?format=bvh")).body(body)).await;
        assert_eq!(status, 422, "Frame Time {frame_time}: {v}");
        assert!(
            v["error"]["message"].as_str().unwrap().contains("Hz"),
            "{v}"
        );
    }
    let mut take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    take.fps = 1e30;
    let (status, v) = answer(
        c.post(app.url("/v1/takes?format=c3d&name=fast"))
            .body(formats::c3d::write(&take)),
    )
    .await;
    assert_eq!((status, code(&v)), (422, "malformed_file"), "{v}");
    assert!(v["error"]["message"]
        .as_str()
        .unwrap()
        .contains("between 1 and 10000 Hz"));
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn encoded_request_bodies_are_refused_with_415() {
    let app = spawn().await;
    let body = serde_json::to_vec(&one_frame_body(&model(), 120.0)).unwrap();
    for (path, encoding) in [
        ("/v1/takes?name=gz", "gzip"),
        ("/v1/estimate", "gzip"),
        ("/v1/search", "br"),
        ("/v1/compress", "deflate, gzip"),
    ] {
        let (status, v) = answer(
            app.client
                .post(app.url(path))
                .header("content-type", "application/json")
                .header("content-encoding", encoding)
                .body(body.clone()),
        )
        .await;
        assert_eq!(
            (status, code(&v)),
            (415, "unsupported_encoding"),
            "{path}: {v}"
        );
        assert!(v["error"]["message"].as_str().unwrap().contains(encoding));
    }
    // `identity` is no encoding.
    assert_eq!(
        answer(
            app.client
                .post(app.url("/v1/estimate"))
                .header("content-type", "application/json")
                .header("content-encoding", "identity")
                .body(body)
        )
        .await
        .0,
        200
    );
    // Nothing was stored.
    let (_, list) = answer(app.client.get(app.url("/v1/takes"))).await;
    assert_eq!(list["total"], 0, "{list}");
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn requests_hyper_cannot_parse_get_the_json_error_body() {
    let app = spawn().await;
    let long_uri = format!(
        "GET /v1/takes?{} HTTP/1.1\r\nHost: 127.0.0.1",
        "a".repeat(70_000)
    );
    let big_header = format!(
        "GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: {}",
        "b".repeat(http::MAX_HEAD_BYTES + 1)
    );
    for (head, status, want) in [
        (
            // A second, different Content-Length (raw() sends one).
            "GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 5".to_string(),
            400,
            "bad_request",
        ),
        (long_uri, 414, "uri_too_long"),
        (big_header, 431, "headers_too_large"),
    ] {
        let (s, v) = raw(app.addr, &head, b"");
        assert_eq!((s, code(&v)), (status, want), "{}: {v}", &head[..60]);
    }
    // The service still answers.
    assert_eq!(app.healthz().await.0, 200);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn eleven_hundred_idle_sockets_against_a_1024_descriptor_limit_leave_healthz_answering() {
    let _serial = SERIAL.lock().await;
    let dir = tempfile::tempdir().unwrap();
    // The default connection limit (512), and one above the descriptor limit, so that accept
    // itself runs out of descriptors and idle connections must make room.
    for max_connections in [512, 5000] {
        let mut child = std::process::Command::new("sh")
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .args(["-c", "ulimit -n 1024 && exec \"$@\"", "sh"])
            .arg(env!("CARGO_BIN_EXE_mocapdb"))
            .args(["serve", "--bind", "127.0.0.1:0", "--store"])
            .arg(dir.path().join("store"))
            .arg("--model")
            .arg(dir.path().join("model.bin"))
            .env(
                "MOCAPDB__SERVER__MAX_CONNECTIONS",
                max_connections.to_string(),
            )
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let (addr, _) = listening(&mut child);
        // Killed if an assertion below fails, so a failing run leaves no server behind.
        let child = KillOnDrop(Some(child));
        let pid = child.0.as_ref().map_or(0, |c| c.id());
        let limits = std::fs::read_to_string(format!("/proc/{pid}/limits")).unwrap();
        assert!(
            limits
                .lines()
                .any(|l| l.starts_with("Max open files") && l.contains(" 1024 ")),
            "{limits}"
        );
        let healthz = || {
            let t = std::time::Instant::now();
            let (s, _) = raw(addr, "GET /healthz HTTP/1.1\r\nHost: 127.0.0.1", b"");
            (s, t.elapsed())
        };
        let mut socks = Vec::new();
        let mut slowest = Duration::ZERO;
        for batch in 0..11 {
            for _ in 0..100 {
                socks.push(TcpStream::connect(addr).unwrap());
            }
            let (s, took) = healthz();
            assert_eq!(s, 200, "after {} sockets", (batch + 1) * 100);
            assert!(
                took < Duration::from_secs(1),
                "healthz took {took:?} after {} sockets",
                (batch + 1) * 100
            );
            slowest = slowest.max(took);
        }
        eprintln!(
            "max_connections {max_connections}: 1,100 idle sockets at a 1,024 descriptor \
             limit, slowest healthz {slowest:?}"
        );
        drop(socks);
        stop_process(child.take());
    }
}

/// A child process killed when dropped unless taken.
struct KillOnDrop(Option<std::process::Child>);

impl KillOnDrop {
    fn take(mut self) -> std::process::Child {
        self.0.take().expect("taken once")
    }
}

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Status, headers and body of an answer.
type Answer = (u16, Vec<(String, String)>, Vec<u8>);

/// One answer read from a kept-alive connection: status, headers (names lower case) and the
/// body (by its `Content-Length`); `None` when the connection closed first.
fn read_answer(s: &mut TcpStream) -> Option<Answer> {
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        match s.read(&mut byte) {
            Ok(1) => head.push(byte[0]),
            _ => return None,
        }
    }
    let text = String::from_utf8_lossy(&head).to_string();
    let mut lines = text.split("\r\n");
    let status = lines.next()?.split(' ').nth(1)?.parse().ok()?;
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let len: usize = headers
        .iter()
        .find(|(k, _)| k == "content-length")
        .map_or(0, |(_, v)| v.parse().unwrap());
    let mut body = vec![0u8; len];
    s.read_exact(&mut body).ok()?;
    Some((status, headers, body))
}

fn says_close(headers: &[(String, String)]) -> bool {
    headers
        .iter()
        .any(|(k, v)| k == "connection" && v.eq_ignore_ascii_case("close"))
}

/// An answer given before the request's body is read (404, 405, 413, 415) ends the connection
/// (hyper cannot tell the rest of the body from the next request), and says so with
/// `Connection: close`, so a keep-alive client opens a new connection for its next request
/// rather than failing it; an answer after the body is read keeps the connection for the next.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn early_answers_say_connection_close_and_read_bodies_keep_the_connection() {
    let app = spawn().await;
    let port = app.addr.port();
    let declared = 1usize << 20;
    // (request line, extra headers, status, body bytes sent of the 1 MiB declared): a PATCH
    // body is refused once it passes 16 KiB, the rest unread.
    let early = [
        ("PUT /v1/takes", "", 405, 0),
        ("POST /v1/nowhere", "", 404, 0),
        (
            "POST /v1/takes?name=gz",
            "Content-Encoding: gzip\r\n",
            415,
            0,
        ),
        ("PATCH /v1/takes/0", "", 413, 17_000),
    ];
    for (line, extra, want, sent) in early {
        tokio::task::block_in_place(|| {
            let mut s = TcpStream::connect(app.addr).unwrap();
            s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
            let head = format!(
                "{line} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\n\
                 {extra}Content-Length: {declared}\r\n\r\n"
            );
            s.write_all(head.as_bytes()).unwrap();
            // The answer comes before the whole body is sent (sending more could reset the
            // connection the server is closing, and lose the answer).
            s.write_all(&vec![b' '; sent]).unwrap();
            let (status, headers, _) = read_answer(&mut s).expect("an answer");
            assert_eq!(status, want, "{line}");
            assert!(says_close(&headers), "{line}: {headers:?}");
            // And the server closes the connection after it, as it said.
            assert!(
                closed_within(&mut s, Duration::from_secs(10)).is_some(),
                "{line}"
            );
        });
    }
    // Two requests on one socket: an upload whose body is read, then a read.
    let c3d = std::fs::read(sample("c3d/07_12.c3d")).unwrap();
    tokio::task::block_in_place(|| {
        let mut s = TcpStream::connect(app.addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        let head = format!(
            "POST /v1/takes?name=kept HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\
             Content-Length: {}\r\n\r\n",
            c3d.len()
        );
        s.write_all(head.as_bytes()).unwrap();
        s.write_all(&c3d).unwrap();
        let (status, headers, _) = read_answer(&mut s).expect("the upload's answer");
        assert_eq!(status, 201);
        assert!(!says_close(&headers), "{headers:?}");
        // A 4xx after the body was read keeps the connection too.
        let bad = b"{\"frames\": 3}";
        let head = format!(
            "POST /v1/search HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\
             Content-Type: application/json\r\nContent-Length: {}\r\n\r\n",
            bad.len()
        );
        s.write_all(head.as_bytes()).unwrap();
        s.write_all(bad).unwrap();
        let (status, headers, _) = read_answer(&mut s).expect("the search's answer");
        assert!((400..500).contains(&status), "{status}");
        assert!(!says_close(&headers), "{headers:?}");
        s.write_all(format!("GET /v1/takes HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n").as_bytes())
            .unwrap();
        let (status, _, body) = read_answer(&mut s).expect("the second request's answer");
        assert_eq!(status, 200);
        assert!(String::from_utf8_lossy(&body).contains("kept"));
    });
    app.stop().await;
}

/// Every request that may take a heavy slot is refused from another site like a write: a
/// simple `text/plain` POST from another `Origin`, or one a browser marks `Sec-Fetch-Site:
/// cross-site`, is 403 before any work; the same requests from the service's own origin, or
/// from a client that is not a browser, are served, and cheap cross-site reads still are.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cross_site_heavy_requests_are_refused_like_writes() {
    let app = spawn().await;
    let port = app.addr.port();
    let c3d = std::fs::read(sample("c3d/07_12.c3d")).unwrap();
    let (s, v) = raw(
        app.addr,
        &format!("POST /v1/takes?name=w HTTP/1.1\r\nHost: 127.0.0.1:{port}"),
        &c3d,
    );
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_u64().unwrap();
    let frames = serde_json::to_vec(&one_frame_body(&model(), 120.0)).unwrap();
    let query = serde_json::to_vec(&serde_json::json!({
        "frames": one_frame_body(&model(), 120.0)
    }))
    .unwrap();
    let heavy: [(&str, &[u8]); 5] = [
        ("POST /v1/import?format=c3d", &c3d),
        ("POST /v1/compress?format=c3d", &c3d),
        ("POST /v1/estimate", &frames),
        ("POST /v1/search", &query),
        ("GET /v1/takes/ID/frames?fill=true", b""),
    ];
    for (line, body) in heavy {
        let line = line.replace("ID", &id.to_string());
        for browser in [
            "Content-Type: text/plain\r\nOrigin: http://evil.example",
            "Content-Type: text/plain\r\nSec-Fetch-Site: cross-site",
            "Origin: http://localhost:1",
        ] {
            let head = format!("{line} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n{browser}");
            let (s, v) = raw(app.addr, &head, body);
            assert_eq!((s, code(&v)), (403, "cross_site"), "{line} {browser}: {v}");
        }
        // Same origin, and no browser at all: served (whatever the answer, not refused).
        for own in [
            format!("\r\nOrigin: http://127.0.0.1:{port}\r\nSec-Fetch-Site: same-origin"),
            String::new(),
        ] {
            let ct = if line.contains("estimate") || line.contains("search") {
                "\r\nContent-Type: application/json"
            } else {
                ""
            };
            let head = format!("{line} HTTP/1.1\r\nHost: 127.0.0.1:{port}{ct}{own}");
            let (s, v) = raw(app.addr, &head, body);
            assert!(s != 403 && s < 500, "{line} {own:?}: {s} {v}");
        }
    }
    // Cheap reads from another site are still answered (a page cannot read them without CORS).
    for line in [
        format!("GET /v1/takes/{id}/frames?to=3"),
        format!("GET /v1/takes/{id}/frames?to=3&fill=false"),
        format!("GET /v1/takes/{id}"),
    ] {
        let head = format!(
            "{line} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nSec-Fetch-Site: cross-site\r\n\
             Origin: http://evil.example"
        );
        let (s, v) = raw(app.addr, &head, b"");
        assert_eq!(s, 200, "{line}: {v}");
    }
    app.stop().await;
}
