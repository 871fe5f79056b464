//! `mocapdb serve`: load (or bootstrap) the model and the store, then run the HTTP service.

use anyhow::{Context, Result};
use mocapdb::formats;
use mocapdb::http::{self, config::Overrides, config::Settings, AppState};
use mocapdb::ingest;
use mocapdb::model::{self, artifact, NoProgress, TrainConfig, TrainingSet};
use mocapdb::search::Index;
use mocapdb::store::Store;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

#[derive(clap::Args)]
pub struct ServeArgs {
    /// Settings file (TOML); default: the compiled-in config/default.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Address to listen on (overrides server.bind).
    #[arg(long)]
    pub bind: Option<String>,
    /// Store folder (overrides store.path).
    #[arg(long)]
    pub store: Option<PathBuf>,
    /// Model file (overrides model.path).
    #[arg(long)]
    pub model: Option<PathBuf>,
}

pub fn load_settings(args: &ServeArgs) -> Result<Settings> {
    Settings::load(&Overrides {
        config_file: args.config.clone(),
        bind: args.bind.clone(),
        store: args.store.clone(),
        model: args.model.clone(),
    })
    .context("reading settings")
}

/// `<model file>.bootstrapping`: written (and synced) before a first start saves the model it
/// trained, removed once every bootstrap take is in the store. A start that finds it resumes
/// the bootstrap, so a first start killed at any point is completed by the next one instead of
/// leaving an empty store for good.
pub fn bootstrap_marker(model: &Path) -> PathBuf {
    let mut p = model.as_os_str().to_owned();
    p.push(".bootstrapping");
    PathBuf::from(p)
}

/// Makes a file's creation or removal in `dir` durable.
fn sync_dir(dir: &Path) -> Result<()> {
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .with_context(|| format!("syncing {}", dir.display()))
}

fn write_marker(marker: &Path, from: &Path) -> Result<()> {
    use std::io::Write;
    let mut f =
        std::fs::File::create(marker).with_context(|| format!("writing {}", marker.display()))?;
    writeln!(
        f,
        "a first start is bootstrapping from {}; the next start completes it",
        from.display()
    )?;
    f.sync_all()?;
    sync_dir(marker.parent().unwrap_or(Path::new(".")))
}

/// Loads the model file, or trains one on `bootstrap_from` when there is none. The flag says
/// whether the bootstrap takes still have to be ingested (a fresh bootstrap, or one an earlier
/// start did not finish).
fn load_or_bootstrap_model(s: &Settings) -> Result<(model::Model, bool)> {
    let marker = bootstrap_marker(&s.model.path);
    let from = &s.model.bootstrap_from;
    if s.model.path.exists() {
        let m = artifact::load(&s.model.path)
            .with_context(|| format!("loading model {}", s.model.path.display()))?;
        let resume = marker.exists();
        if resume {
            anyhow::ensure!(
                !from.as_os_str().is_empty() && from.is_dir(),
                "an earlier first start was interrupted before it stored the bootstrap takes \
                 ({} exists), and the bootstrap folder {:?} is not there to finish it",
                marker.display(),
                from
            );
            tracing::warn!(from = %from.display(), "an earlier first start was interrupted: storing the rest of the bootstrap takes");
        }
        return Ok((m, resume));
    }
    anyhow::ensure!(
        !from.as_os_str().is_empty() && from.is_dir(),
        "no model at {} and no bootstrap folder (model.bootstrap_from = {:?}); train one with `mocapdb train`",
        s.model.path.display(),
        from
    );
    tracing::info!(from = %from.display(), "no model yet: training one on the bootstrap takes");
    let files = formats::collect_inputs(std::slice::from_ref(from))?;
    let opts = s.import_options().map_err(anyhow::Error::msg)?;
    let takes: Vec<_> = mocapdb::import::load_all(&files, &opts)?
        .into_iter()
        .map(|i| i.take)
        .collect();
    anyhow::ensure!(!takes.is_empty(), "no takes under {}", from.display());
    let labels = model::default_marker_set(&takes);
    let set = match &opts.profile {
        mocapdb::profile::ProfileChoice::Markers(mp) => {
            TrainingSet::build_with(&takes, &labels, mp.body(&labels))?
        }
        _ => TrainingSet::build(&takes, &labels)?,
    };
    let (m, report) = model::train(&set, &TrainConfig::default(), &NoProgress)?;
    if let Some(dir) = s.model.path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    // The marker before the model: a model file without its takes is never taken for done.
    write_marker(&marker, from)?;
    artifact::save(&m, &s.model.path)?;
    tracing::info!(frames = report.frames, leaves = report.leaves, path = %s.model.path.display(), "model trained and saved");
    Ok((m, true))
}

/// Opens (or creates) the store bound to `model`; when `bootstrap`, ingests the bootstrap takes
/// the store does not hold yet (by name: each commit is atomic), flushes, and removes the
/// bootstrap marker.
fn open_index(s: &Settings, bootstrap: bool) -> Result<Index> {
    let bytes = std::fs::read(&s.model.path)
        .with_context(|| format!("reading model {}", s.model.path.display()))?;
    let store = Store::open(&s.store.path, true)
        .with_context(|| format!("opening store {}", s.store.path.display()))?;
    // A bound store serves its own generation: the model file only bootstraps a new store (a
    // retrain makes the store's model differ from it).
    let index = if store.fingerprint()?.is_some() {
        let given = mocapdb::store::fingerprint(&bytes);
        let index = Index::open(store)
            .with_context(|| format!("opening store {}", s.store.path.display()))?;
        if index.store().fingerprint()?.as_deref() != Some(given.as_str()) {
            tracing::info!(
                generation = index.generation(),
                model_file = %s.model.path.display(),
                "serving the store's own model generation, not the model file (retrained since the bootstrap)"
            );
        }
        index
    } else {
        Index::bind(store, &bytes, None).with_context(|| {
            format!(
                "store {} with model {}",
                s.store.path.display(),
                s.model.path.display()
            )
        })?
    };
    if bootstrap {
        let files = formats::collect_inputs(std::slice::from_ref(&s.model.bootstrap_from))?;
        let opts = s
            .import_options_for(&index.model)
            .map_err(anyhow::Error::msg)?;
        let bulk = ingest::Bulk {
            import: &opts,
            // Kept like an upload's, so a retrain reads the sample from its capture.
            keep_originals: s.store.keep_originals,
            skip_stored_names: true,
            flush_each: false,
        };
        let done = ingest::ingest_files(&index, &files, &bulk, |done| -> Result<()> {
            tracing::info!(name = %done.name, id = done.id, frames = done.frames, ratio = done.compression_ratio, "ingested");
            Ok(())
        })?;
        if done.skipped > 0 {
            tracing::info!(present = done.skipped, "bootstrap takes already stored");
        }
        let marker = bootstrap_marker(&s.model.path);
        match std::fs::remove_file(&marker) {
            Ok(()) => sync_dir(marker.parent().unwrap_or(Path::new(".")))?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                return Err(e).with_context(|| format!("removing {}", marker.display()));
            }
        }
    }
    index.preload()?;
    Ok(index)
}

pub fn serve(args: ServeArgs) -> Result<()> {
    let s = load_settings(&args)?;
    init_tracing(&s.log.format, &s.log.level);
    let addr: std::net::SocketAddr = s.server.bind.parse().with_context(|| {
        format!(
            "server.bind {:?} is not an address like 127.0.0.1:8080",
            s.server.bind
        )
    })?;
    http::check_exposure(&addr, &s).map_err(anyhow::Error::msg)?;
    let connections = http::Connections::from_settings(&s.server).map_err(anyhow::Error::msg)?;
    let heavy_slots = http::heavy_permits(s.server.max_heavy_requests);
    let request_memory = s
        .server
        .request_memory(heavy_slots)
        .map_err(anyhow::Error::msg)?;
    tracing::info!(
        heavy_slots,
        request_memory_mib = request_memory >> 20,
        "per-request memory budget"
    );
    // The index deserialises its own copy of the model (the one the store is bound to).
    let (_, bootstrapped) = load_or_bootstrap_model(&s)?;
    let index = open_index(&s, bootstrapped)?;
    let first = index.store().takes()?.first().map_or(0, |(id, _)| *id);
    let import = s
        .import_options_for(&index.model)
        .map_err(anyhow::Error::msg)?;
    let state = AppState {
        index: Arc::new(http::served::Served::new(index)),
        metrics: Arc::default(),
        tokens: Arc::new(s.auth.tokens.clone()),
        writes: Arc::default(),
        heavy: Arc::new(tokio::sync::Semaphore::new(heavy_slots)),
        viewer_dir: (!s.viewer.dir.as_os_str().is_empty())
            .then(|| Arc::from(s.viewer.dir.as_path())),
        import: Arc::new(import),
        request_memory,
        jobs: Arc::default(),
        keep_originals: s.store.keep_originals,
    };
    let app = http::router_with(
        state,
        s.server.body_limit_bytes,
        Duration::from_secs(s.server.request_timeout_secs),
        http::Hosts::for_bind(&addr, &s.server.allowed_hosts)
            .with_cors_origins(&s.server.cors_origins)
            .map_err(anyhow::Error::msg)?,
    );
    use std::io::Write;
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .with_context(|| format!("binding {addr}"))?;
        let local = listener.local_addr()?;
        // A closed stdout (a supervisor that stopped reading) must not take the service down.
        let mut out = std::io::stdout();
        let _ = writeln!(out, "mocapdb listening on http://{local}");
        let _ = writeln!(out, "motion viewer: open http://{local}/ in a browser");
        let _ = writeln!(out, "try: curl http://{local}/v1/model");
        let _ = writeln!(out, "     curl http://{local}/v1/takes");
        let _ = writeln!(
            out,
            "     curl -X POST http://{local}/v1/search -H 'content-type: application/json' -d '{{\"take\": {first}, \"from\": 0, \"to\": 120}}'"
        );
        let _ = out.flush();
        http::serve_with(listener, app, http::shutdown_signal(), connections).await?;
        anyhow::Ok(())
    })?;
    // Work a closed connection left on a blocking worker does not hold the exit up for long
    // (every acknowledged write was flushed when it was acknowledged).
    rt.shutdown_timeout(connections.shutdown_grace);
    Ok(())
}

fn init_tracing(format: &str, level: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    use std::io::IsTerminal;
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr);
    let _ = if format == "json" {
        builder.json().try_init()
    } else {
        builder.try_init()
    };
}

#[derive(clap::Args)]
pub struct HealthcheckArgs {
    /// The service's address.
    #[arg(
        long,
        default_value = "127.0.0.1:8080",
        env = "MOCAPDB_HEALTHCHECK_ADDR"
    )]
    pub addr: String,
    /// Seconds to wait for an answer.
    #[arg(long, default_value_t = 3)]
    pub timeout_secs: u64,
}

/// `GET /healthz` over a plain TCP connection (a container needs no curl); exit 0 on 200.
pub fn healthcheck(args: HealthcheckArgs) -> Result<()> {
    use std::io::{Read, Write};
    use std::net::ToSocketAddrs;
    let timeout = Duration::from_secs(args.timeout_secs.max(1));
    let addr = args
        .addr
        .to_socket_addrs()
        .with_context(|| format!("resolving {}", args.addr))?
        .next()
        .with_context(|| format!("{} resolves to no address", args.addr))?;
    let mut conn = std::net::TcpStream::connect_timeout(&addr, timeout)
        .with_context(|| format!("connecting to {addr}"))?;
    conn.set_read_timeout(Some(timeout))?;
    conn.set_write_timeout(Some(timeout))?;
    write!(
        conn,
        "GET /healthz HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )?;
    let mut head = [0u8; 64];
    let n = conn.read(&mut head)?;
    let status = String::from_utf8_lossy(&head[..n]);
    anyhow::ensure!(
        status.starts_with("HTTP/1.1 200"),
        "unhealthy: {}",
        status.lines().next().unwrap_or("no answer")
    );
    writeln!(std::io::stdout().lock(), "healthy")?;
    Ok(())
}
