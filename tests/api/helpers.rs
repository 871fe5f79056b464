//! `spawn_app`: the real service on 127.0.0.1:0 with a model trained once per test binary.

use mocapdb::http::{self, AppState};
use mocapdb::model::{artifact, Model};
use mocapdb::search::Index;
use mocapdb::store::Store;
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

pub fn sample(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("data/sample")
        .join(name)
}

/// A model trained on three bundled takes (walk, punch, jump-twist); 07_12 stays unseen.
pub fn model() -> Arc<Model> {
    static MODEL: OnceLock<Arc<Model>> = OnceLock::new();
    MODEL
        .get_or_init(|| Arc::new(crate::api::common::three_take_model()))
        .clone()
}

pub struct TestApp {
    pub base: String,
    pub client: crate::client::Client,
    pub dir: std::sync::Arc<tempfile::TempDir>,
    /// The served index and store, for what a test must set up behind the API's back.
    pub index: Arc<http::served::Served>,
    /// The heavy-request slots (`server.max_heavy_requests`), for tests that hold them.
    pub heavy: Arc<tokio::sync::Semaphore>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    server: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

pub struct Options {
    pub body_limit_bytes: usize,
    pub tokens: Vec<String>,
    /// Reuse this store folder (a restart); default: a fresh one.
    pub dir: Option<std::sync::Arc<tempfile::TempDir>>,
    /// Serve the viewer from this folder (`viewer.dir`) instead of the embedded copy.
    pub viewer_dir: Option<PathBuf>,
    /// Heavy requests that may run at once (`server.max_heavy_requests`).
    pub heavy_permits: usize,
    pub timeout: Duration,
    /// Serve this model instead of [`model`].
    pub model: Option<Arc<Model>>,
    /// Bytes one request may make the service hold (`server.max_request_memory_bytes`).
    pub request_memory: usize,
    /// `server.cors_origins`.
    pub cors_origins: Vec<String>,
    /// Keep each upload's bytes (`store.keep_originals`).
    pub keep_originals: bool,
    /// Load the index into memory before serving (as `serve` does).
    pub preload: bool,
    /// More bodies beside the first, each with its own store (sharing one id space), as
    /// `serve` opens them.
    pub extra_bodies: Vec<Arc<Model>>,
    /// Make a body without a model for an upload of a profile no body holds, under
    /// `<dir>/bodies` (as `serve` does); default: such an upload is refused.
    pub make_bodies: bool,
    /// `store.min_free_bytes` of the first store (default: the store's default).
    pub min_free_bytes: Option<u64>,
    /// Serve the first body as `serve` does at start, its background load begun (searches wait
    /// this long for it, then are refused), but leave running the load to the test
    /// (`app.index.get().load()`); overrides `preload`.
    pub loading_wait: Option<Duration>,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            body_limit_bytes: 64 << 20,
            tokens: Vec::new(),
            dir: None,
            viewer_dir: None,
            heavy_permits: 4,
            timeout: Duration::from_secs(30),
            model: None,
            request_memory: 1 << 30,
            cors_origins: Vec::new(),
            keep_originals: true,
            preload: true,
            extra_bodies: Vec::new(),
            make_bodies: false,
            min_free_bytes: None,
            loading_wait: None,
        }
    }
}

pub async fn spawn_app(opts: Options) -> TestApp {
    let dir = opts
        .dir
        .unwrap_or_else(|| std::sync::Arc::new(tempfile::tempdir().unwrap()));
    let ids = Arc::new(mocapdb::store::IdAllocator::new(None, None).unwrap());
    let mut store = Store::open(&dir.path().join("store"), true).unwrap();
    store.share_ids(&ids);
    if let Some(floor) = opts.min_free_bytes {
        store.space().set_min_free_bytes(floor);
    }
    let served = opts.model.clone().unwrap_or_else(model);
    let mut index = Index::bind(store, &artifact::to_bytes(&served), None).unwrap();
    if let Some(wait) = opts.loading_wait {
        index.set_load_wait(wait);
        index.begin_load();
    } else if opts.preload {
        index.preload().unwrap();
    }
    let import = mocapdb::import::ImportOptions::for_model(&index.model);
    let index = Arc::new(http::served::Served::new(index));
    let mut bodies = vec![Arc::new(http::served::Body::new(
        index.clone(),
        import.clone(),
    ))];
    for (i, m) in opts.extra_bodies.iter().enumerate() {
        let mut store = Store::open(&dir.path().join(format!("body-{i}")), true).unwrap();
        store.share_ids(&ids);
        let extra = Index::bind(store, &artifact::to_bytes(m), None).unwrap();
        extra.preload().unwrap();
        let import = mocapdb::import::ImportOptions::for_model(&extra.model);
        bodies.push(Arc::new(http::served::Body::new(
            Arc::new(http::served::Served::new(extra)),
            import,
        )));
    }
    let heavy = Arc::new(tokio::sync::Semaphore::new(opts.heavy_permits));
    let mut bodies = http::served::Bodies::new(bodies);
    if opts.make_bodies {
        bodies = bodies.with_waiting(
            Vec::new(),
            http::served::Places {
                dir: dir.path().join("bodies"),
                ids: ids.clone(),
                import: mocapdb::import::ImportOptions::default(),
            },
        );
    }
    let state = AppState {
        index: index.clone(),
        bodies: Arc::new(bodies),
        metrics: Arc::default(),
        tokens: Arc::new(opts.tokens),
        writes: Arc::default(),
        heavy: heavy.clone(),
        viewer_dir: opts.viewer_dir.map(|p| Arc::from(p.as_path())),
        import: Arc::new(import),
        request_memory: opts.request_memory,
        jobs: Arc::new(http::jobs::Jobs::stored(index.get().store().clone()).unwrap()),
        keep_originals: opts.keep_originals,
    };
    let hosts = http::Hosts::loopback()
        .with_cors_origins(&opts.cors_origins)
        .unwrap();
    let app = http::router_with(state, opts.body_limit_bytes, opts.timeout, hosts);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(http::serve(listener, app, async {
        let _ = rx.await;
    }));
    TestApp {
        base: format!("http://{addr}"),
        client: crate::client::Client::new(),
        dir,
        index,
        heavy,
        stop: Some(tx),
        server: Some(server),
    }
}

impl TestApp {
    /// Stops the server gracefully and waits until it (and its store) is closed.
    pub async fn stop(mut self) -> std::sync::Arc<tempfile::TempDir> {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(h) = self.server.take() {
            h.await.unwrap().unwrap();
        }
        self.dir.clone()
    }
}

impl TestApp {
    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    pub async fn get_json(&self, path: &str) -> (u16, serde_json::Value) {
        let r = self.client.get(self.url(path)).send().await.unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap())
    }

    pub async fn post_json(
        &self,
        path: &str,
        body: &serde_json::Value,
    ) -> (u16, serde_json::Value) {
        let r = self
            .client
            .post(self.url(path))
            .json(body)
            .send()
            .await
            .unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap())
    }

    /// GETs `path`: the status, the content type and the body's bytes.
    pub async fn get_raw(&self, path: &str) -> (u16, String, Vec<u8>) {
        let r = self.client.get(self.url(path)).send().await.unwrap();
        let status = r.status().as_u16();
        let ct = r
            .headers()
            .get("content-type")
            .map(|v| v.to_str().unwrap().to_string())
            .unwrap_or_default();
        (status, ct, r.bytes().await.unwrap().to_vec())
    }

    /// POSTs the bundled ASF/AMC take (`asfamc/02.asf`, `asfamc/02_01.amc`) as the form parts
    /// `asf` and `amc`.
    pub async fn post_asf_amc(&self, path: &str) -> (u16, serde_json::Value) {
        let part =
            |f: &str| crate::client::multipart::Part::bytes(std::fs::read(sample(f)).unwrap());
        let form = crate::client::multipart::Form::new()
            .part("asf", part("asfamc/02.asf"))
            .part("amc", part("asfamc/02_01.amc"));
        let r = self
            .client
            .post(self.url(path))
            .multipart(form)
            .send()
            .await
            .unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap())
    }

    /// POSTs a bundled sample file (`c3d/07_12.c3d`, ...) as the raw body.
    pub async fn post_file(&self, path: &str, file: &str) -> (u16, serde_json::Value) {
        let bytes = std::fs::read(sample(file)).unwrap();
        let r = self
            .client
            .post(self.url(path))
            .body(bytes)
            .send()
            .await
            .unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap())
    }
}

/// Frames of `take` restricted to `labels`, as the JSON body of /v1/estimate.
pub fn frames_body(
    take: &mocapdb::take::Take,
    labels: &[String],
    frames: std::ops::Range<usize>,
) -> serde_json::Value {
    let idx: Vec<usize> = labels
        .iter()
        .map(|l| take.point_index(l).unwrap())
        .collect();
    let rows: Vec<Vec<Option<f32>>> = frames
        .map(|f| {
            idx.iter()
                .flat_map(|&p| {
                    let missing = take.is_missing(f, p);
                    take.position(f, p).map(|v| (!missing).then_some(v))
                })
                .collect()
        })
        .collect();
    serde_json::json!({"labels": labels, "fps": take.fps, "frames": rows})
}

/// The code of an error body.
pub fn code(v: &serde_json::Value) -> &str {
    v["error"]["code"].as_str().unwrap_or("<no error code>")
}

/// The model's principal markers and root markers: what a reduced-marker capture gives.
pub fn given_labels() -> Vec<String> {
    let m = model();
    let mut l = m.principal_labels();
    for &r in &m.root.points() {
        if !l.contains(&m.labels[r]) {
            l.push(m.labels[r].clone());
        }
    }
    l
}
