//! The service under hostile input (issue 16): what an attacker on the network can make it
//! hold (metrics series, connections) and what it refuses (cross-site writes, foreign hosts).

use mocapdb::formats;
use mocapdb::http::{self, AppState};
use mocapdb::model::{self, artifact, Model, NoProgress, TrainConfig, TrainingSet};
use mocapdb::search::Index;
use mocapdb::store::Store;
use rand::{Rng, SeedableRng};
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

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
    base: String,
    client: reqwest::Client,
    _dir: tempfile::TempDir,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    server: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

fn state(dir: &std::path::Path) -> AppState {
    let store = Store::open(&dir.join("store"), true).unwrap();
    let index = Index::bind(store, &artifact::to_bytes(&model()), None).unwrap();
    index.preload().unwrap();
    let import = mocapdb::import::ImportOptions::for_model(&index.model);
    AppState {
        index: Arc::new(index),
        metrics: Arc::default(),
        tokens: Arc::new(Vec::new()),
        writes: Arc::default(),
        derived: Arc::default(),
        heavy: Arc::new(tokio::sync::Semaphore::new(2)),
        viewer_dir: None,
        import: Arc::new(import),
    }
}

async fn spawn() -> App {
    let dir = tempfile::tempdir().unwrap();
    let app = http::router(state(dir.path()), 64 << 20, Duration::from_secs(30));
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(http::serve(listener, app, async {
        let _ = rx.await;
    }));
    App {
        base: format!("http://{addr}"),
        client: reqwest::Client::new(),
        _dir: dir,
        stop: Some(tx),
        server: Some(server),
    }
}

impl App {
    fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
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
                let method = reqwest::Method::from_bytes(m.as_bytes()).unwrap();
                let path = if i % 2 == 0 {
                    "/v1/takes".to_string()
                } else {
                    format!("/no/such/{m}")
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
