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

/// Where a body's model and store are, and the files that bootstrap it on a first start.
struct Place {
    /// The model file: the bootstrap's model (a bound store serves its own generations).
    model: PathBuf,
    /// The store folder.
    store: PathBuf,
    /// What bootstraps it, for messages.
    from: String,
    /// The files that bootstrap it (read when it has no model yet, or its bootstrap was cut
    /// short).
    files: Vec<PathBuf>,
}

/// The folder holding the bodies other than the first: `<store.path>.bodies`.
pub fn bodies_dir(store: &Path) -> PathBuf {
    let mut p = store.as_os_str().to_owned();
    p.push(".bodies");
    PathBuf::from(p)
}

/// Loads the body's model file, or trains one on its bootstrap files when there is none. The
/// flag says whether the bootstrap takes still have to be ingested (a fresh bootstrap, or one
/// an earlier start did not finish).
fn load_or_bootstrap_model(
    place: &Place,
    opts: &mocapdb::import::ImportOptions,
) -> Result<(model::Model, bool)> {
    let marker = bootstrap_marker(&place.model);
    if place.model.exists() {
        let m = artifact::load(&place.model)
            .with_context(|| format!("loading model {}", place.model.display()))?;
        let resume = marker.exists();
        if resume {
            anyhow::ensure!(
                !place.files.is_empty(),
                "an earlier first start was interrupted before it stored the bootstrap takes \
                 ({} exists), and the bootstrap files ({}) are not there to finish it",
                marker.display(),
                place.from
            );
            tracing::warn!(from = %place.from, "an earlier first start was interrupted: storing the rest of the bootstrap takes");
        }
        return Ok((m, resume));
    }
    anyhow::ensure!(
        !place.files.is_empty(),
        "no model at {} and no bootstrap takes (model.bootstrap_from = {:?}); train one with `mocapdb train`",
        place.model.display(),
        place.from
    );
    tracing::info!(from = %place.from, "no model yet: training one on the bootstrap takes");
    let takes: Vec<_> = mocapdb::import::load_all(&place.files, opts)?
        .into_iter()
        .map(|i| i.take)
        .collect();
    anyhow::ensure!(!takes.is_empty(), "no takes in {}", place.from);
    let labels = model::default_marker_set(&takes);
    let set = match &opts.profile {
        mocapdb::profile::ProfileChoice::Markers(mp) => {
            TrainingSet::build_with(&takes, &labels, mp.body(&labels))?
        }
        _ => TrainingSet::build(&takes, &labels)?,
    };
    let (m, report) = model::train(&set, &TrainConfig::default(), &NoProgress)?;
    if let Some(dir) = place.model.parent() {
        std::fs::create_dir_all(dir)?;
    }
    // The marker before the model: a model file without its takes is never taken for done.
    write_marker(&marker, Path::new(&place.from))?;
    artifact::save(&m, &place.model)?;
    tracing::info!(body = %m.profile.name, frames = report.frames, leaves = report.leaves, path = %place.model.display(), "model trained and saved");
    Ok((m, true))
}

/// Opens (or creates) the body's store; `share_ids` makes every body's take one id space.
fn open_store(place: &Place, ids: &Arc<mocapdb::store::IdAllocator>) -> Result<Store> {
    let mut store = Store::open(&place.store, true)
        .with_context(|| format!("opening store {}", place.store.display()))?;
    store.share_ids(ids);
    Ok(store)
}

/// The index of the store bound to the body's model (the store's own generation once bound: the
/// model file only binds a new store; after a retrain the store's model is not the file's).
fn open_index(place: &Place, store: Store) -> Result<Index> {
    let bytes = std::fs::read(&place.model)
        .with_context(|| format!("reading model {}", place.model.display()))?;
    if store.fingerprint()?.is_some() {
        let given = mocapdb::store::fingerprint(&bytes);
        let index = Index::open(store)
            .with_context(|| format!("opening store {}", place.store.display()))?;
        if index.store().fingerprint()?.as_deref() != Some(given.as_str()) {
            tracing::info!(
                generation = index.generation(),
                model_file = %place.model.display(),
                "serving the store's own model generation, not the model file (retrained since the bootstrap)"
            );
        }
        Ok(index)
    } else {
        Index::bind(store, &bytes, None).with_context(|| {
            format!(
                "store {} with model {}",
                place.store.display(),
                place.model.display()
            )
        })
    }
}

/// Ingests the bootstrap takes the store does not hold yet (by name: each commit is atomic),
/// flushes, and removes the bootstrap marker.
fn ingest_bootstrap(s: &Settings, place: &Place, index: &Index) -> Result<()> {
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
    let done = ingest::ingest_files(index, &place.files, &bulk, |done| -> Result<()> {
        tracing::info!(body = %index.model.profile.name, name = %done.name, id = done.id, frames = done.frames, ratio = done.compression_ratio, "ingested");
        Ok(())
    })?;
    if done.skipped > 0 {
        tracing::info!(present = done.skipped, "bootstrap takes already stored");
    }
    let marker = bootstrap_marker(&place.model);
    match std::fs::remove_file(&marker) {
        Ok(()) => sync_dir(marker.parent().unwrap_or(Path::new(".")))?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => {
            return Err(e).with_context(|| format!("removing {}", marker.display()));
        }
    }
    Ok(())
}

/// The places of the bodies beside the first: those stored under `<store.path>.bodies/`, and
/// those `model.bootstrap_more`'s files name that have no folder yet (`first` is the first
/// body's name: its files there are left to it). The bootstrap files are grouped by the body
/// their labels name; a file that does not import is skipped with a warning.
fn other_places(s: &Settings, first: &str) -> Result<Vec<Place>> {
    let dir = bodies_dir(&s.store.path);
    let mut places = Vec::new();
    let mut held = std::collections::BTreeSet::new();
    let mut made = std::collections::BTreeSet::new();
    for (folder, p) in body_folders(&dir)? {
        if p.join("model.bin").exists() {
            held.insert(folder);
        } else if p.join(http::served::BODY_FILE).exists() {
            // A body an upload made (`open_modelless`): no bootstrap goes there.
            made.insert(folder);
        }
    }
    let folders: Vec<PathBuf> = s
        .model
        .bootstrap_more
        .iter()
        .filter(|p| !p.as_os_str().is_empty())
        .filter(|p| {
            let there = p.is_dir();
            if !there {
                tracing::info!(folder = %p.display(), "model.bootstrap_more: no such folder, skipped");
            }
            there
        })
        .cloned()
        .collect();
    // The bootstrap files are read when a body is new or its bootstrap was cut short.
    let resuming = held
        .iter()
        .any(|b| bootstrap_marker(&dir.join(b).join("model.bin")).exists());
    let mut groups: std::collections::BTreeMap<String, Vec<PathBuf>> = Default::default();
    if !folders.is_empty() {
        let files = formats::collect_inputs(&folders)?;
        let opts = s.import_options().map_err(anyhow::Error::msg)?;
        let known_new = |body: &str| {
            let folder = http::served::folder_name(body);
            !made.contains(&folder) && (!held.contains(&folder) || resuming)
        };
        use rayon::prelude::*;
        let named: Vec<(PathBuf, Option<String>)> = files
            .par_iter()
            .map(|f| {
                let body = match mocapdb::import::load(f, &opts) {
                    Ok(imp) => match mocapdb::profile::BodyProfile::detect(&imp.take.labels) {
                        Ok(p) => Some(p.name),
                        Err(e) => {
                            tracing::warn!(file = %f.display(), error = %e, "bootstrap file names no body: skipped");
                            None
                        }
                    },
                    Err(e) => {
                        tracing::warn!(file = %f.display(), error = %e, "bootstrap file does not import: skipped");
                        None
                    }
                };
                (f.clone(), body)
            })
            .collect();
        for (f, body) in named {
            if let Some(b) = body.filter(|b| b != first && known_new(b)) {
                groups.entry(b).or_default().push(f);
            }
        }
    }
    let mut names: std::collections::BTreeSet<String> = held.clone();
    names.extend(groups.keys().map(|b| http::served::folder_name(b)));
    for folder in names {
        let files = groups
            .iter()
            .find(|(b, _)| http::served::folder_name(b) == folder)
            .map(|(_, f)| f.clone())
            .unwrap_or_default();
        places.push(Place {
            model: dir.join(&folder).join("model.bin"),
            store: dir.join(&folder).join("store"),
            from: format!("model.bootstrap_more ({} files)", files.len()),
            files,
        });
    }
    Ok(places)
}

/// The folders under `dir` (`<store.path>.bodies`), by name; none when it is not there.
fn body_folders(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let mut out: Vec<(String, PathBuf)> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .map(|e| e.map(|e| (e.file_name().to_string_lossy().into_owned(), e.path())))
        .collect::<std::io::Result<_>>()?;
    out.sort();
    Ok(out)
}

/// Every body's index, the first (at `store.path`) first: models loaded or bootstrapped, the
/// stores opened sharing one id space, bootstrap takes ingested. Nothing is preloaded: the
/// service loads the indexes in the background once it listens ([`load_in_background`]).
pub fn open_bodies(s: &Settings) -> Result<Opened> {
    let first_files =
        if s.model.bootstrap_from.as_os_str().is_empty() || !s.model.bootstrap_from.is_dir() {
            Vec::new()
        } else {
            formats::collect_inputs(std::slice::from_ref(&s.model.bootstrap_from))?
        };
    let first = Place {
        model: s.model.path.clone(),
        store: s.store.path.clone(),
        from: format!("{:?}", s.model.bootstrap_from),
        files: first_files,
    };
    let opts = s.import_options().map_err(anyhow::Error::msg)?;
    let (m, boot) = load_or_bootstrap_model(&first, &opts)?;
    let mut places = vec![(first, boot)];
    for p in other_places(s, &m.profile.name)? {
        let (m2, boot) = load_or_bootstrap_model(&p, &opts)?;
        anyhow::ensure!(
            m2.profile.name != m.profile.name,
            "{} is a second model of the body {:?} (the first is {}): one model per body",
            p.model.display(),
            m.profile.name,
            s.model.path.display()
        );
        places.push((p, boot));
    }
    // Every store joins one id allocator before any of them is written.
    let ids = Arc::new(mocapdb::store::IdAllocator::new(None, None)?);
    let stores = places
        .iter()
        .map(|(p, _)| open_store(p, &ids))
        .collect::<Result<Vec<_>>>()?;
    let mut out = Vec::new();
    for ((place, boot), store) in places.iter().zip(stores) {
        let index = open_index(place, store)?;
        if *boot {
            ingest_bootstrap(s, place, &index)?;
        }
        out.push(index);
    }
    let (trained, waiting) = open_modelless(s, &ids)?;
    out.extend(trained);
    Ok(Opened {
        indexes: out,
        waiting,
        ids,
    })
}

/// What [`open_bodies`] opened.
pub struct Opened {
    /// Every body with a model, the first (at `store.path`) first.
    pub indexes: Vec<Index>,
    /// The bodies without a model yet.
    pub waiting: Vec<http::served::Waiting>,
    /// The take-id allocator every store shares.
    pub ids: Arc<mocapdb::store::IdAllocator>,
}

/// The bodies made by uploads (a folder under `<store.path>.bodies/` with a store and no
/// model file, named by its `body.json`): those whose first retrain bound their store, opened
/// at their generation, and those still without a model. A folder whose store holds nothing
/// is left alone.
fn open_modelless(
    s: &Settings,
    ids: &Arc<mocapdb::store::IdAllocator>,
) -> Result<(Vec<Index>, Vec<http::served::Waiting>)> {
    let dir = bodies_dir(&s.store.path);
    let (mut trained, mut waiting) = (Vec::new(), Vec::new());
    for (_, p) in body_folders(&dir)? {
        let named = p.join(http::served::BODY_FILE);
        if p.join("model.bin").exists() || !named.exists() || !p.join("store").is_dir() {
            continue;
        }
        let (name, kind) = http::served::read_body_file(&named).map_err(anyhow::Error::msg)?;
        let mut store = Store::open(&p.join("store"), false)
            .with_context(|| format!("opening store {}", p.join("store").display()))?;
        store.share_ids(ids);
        if store.fingerprint()?.is_some() {
            let index = Index::open(store)
                .with_context(|| format!("opening store {}", p.join("store").display()))?;
            trained.push(index);
        } else if !store.takes()?.is_empty() {
            tracing::info!(body = %name, takes = store.takes()?.len(), "a body without a model yet: POST /v1/model/retrain trains it");
            waiting.push(http::served::Waiting {
                name,
                kind,
                import: Arc::new(s.import_options().map_err(anyhow::Error::msg)?),
                store,
            });
        }
    }
    Ok((trained, waiting))
}

pub fn serve(args: ServeArgs) -> Result<()> {
    let s = load_settings(&args)?;
    init_tracing(&s.log.format, &s.log.level)?;
    mocapdb::store::set_default_min_free_bytes(s.store.min_free_bytes);
    mocapdb::store::set_default_cache_capacity_bytes(s.store.cache_capacity_bytes);
    mocapdb::search::resident::set_default_max_feature_memory_bytes(
        s.search.max_feature_memory_bytes,
    );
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
    // Each index deserialises its own copy of the model (the one its store is bound to).
    let Opened {
        indexes,
        waiting,
        ids,
    } = open_bodies(&s)?;
    let first = indexes[0].store().takes()?.first().map_or(0, |(id, _)| *id);
    let mut bodies = Vec::new();
    for index in indexes {
        let import = s
            .import_options_for(&index.model)
            .map_err(anyhow::Error::msg)?;
        tracing::info!(body = %index.model.profile.name, takes = index.store().takes()?.len(), generation = index.generation(), "serving body");
        if let Some(why) = index.store().writability().reason {
            tracing::warn!(body = %index.model.profile.name, reason = %why, "the store takes no writes: serving reads only until space is freed");
        }
        bodies.push(Arc::new(http::served::Body::new(
            Arc::new(http::served::Served::new(index)),
            import,
        )));
    }
    let bodies = http::served::Bodies::new(bodies).with_waiting(
        waiting,
        http::served::Places {
            dir: bodies_dir(&s.store.path),
            ids,
            import: s.import_options().map_err(anyhow::Error::msg)?,
        },
    );
    // Held to the exit: a store whose sled failed a write may never finish the flush its drop
    // makes (`mocapdb::store::Space`), so the process ends without dropping it.
    let stores: Vec<Store> = (bodies.all().iter())
        .map(|b| b.served.get().store().clone())
        .collect();
    load_in_background(&bodies);
    let primary = bodies.primary().clone();
    let state = AppState {
        index: primary.served.clone(),
        bodies: Arc::new(bodies),
        metrics: Arc::default(),
        tokens: Arc::new(s.auth.tokens.clone()),
        writes: Arc::default(),
        heavy: Arc::new(tokio::sync::Semaphore::new(heavy_slots)),
        viewer_dir: (!s.viewer.dir.as_os_str().is_empty())
            .then(|| Arc::from(s.viewer.dir.as_path())),
        import: primary.import.clone(),
        request_memory,
        jobs: Arc::new(
            http::jobs::Jobs::stored(primary.served.get().store().clone())
                .context("reading the model jobs' records")?,
        ),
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
    if let Some(why) = stores.iter().find_map(|s| s.space().broken()) {
        tracing::warn!(reason = %why, "exiting without closing the store (every acknowledged write was flushed)");
        std::process::exit(0);
    }
    Ok(())
}

/// Loads every body's index (postings, then every take's window descriptors) on a thread of its
/// own, the first body first, so the service answers `/readyz` at once whatever the store holds;
/// searches wait for what they need (up to `mocapdb::search::resident::LOAD_WAIT`, then 503).
/// Each index is marked loading before this returns, so no search sees a partial index.
fn load_in_background(bodies: &http::served::Bodies) {
    let lives: Vec<_> = bodies.all().iter().map(|b| b.served.get()).collect();
    for live in &lives {
        live.begin_load();
    }
    let unloaded = lives.clone();
    let spawned = std::thread::Builder::new()
        .name("mocapdb-load".into())
        .spawn(move || {
            for live in lives {
                let t0 = std::time::Instant::now();
                let body = live.model.profile.name.clone();
                match live.load_then(release_freed_memory) {
                    Ok(()) => {
                        let (takes, bytes) = live.feature_memory();
                        tracing::info!(body = %body, takes, feature_bytes = bytes, secs = t0.elapsed().as_secs_f64(), "index loaded");
                    }
                    Err(e) => {
                        tracing::error!(body = %body, error = %e, "loading the index failed: searches are refused (GET /readyz says so)");
                    }
                }
            }
        });
    if let Err(e) = spawned {
        tracing::error!(error = %e, "could not start the index's loader");
        for live in unloaded {
            live.fail_load(format!("could not start the loader: {e}"));
        }
    }
}

/// Hands the heap the allocator holds free back to the system (glibc's `malloc_trim`): a load
/// decodes every take's frames, and the freed buffers of those decodes otherwise stay in the
/// process's resident memory (tens of MB at 1M stored frames, BENCHMARKS.md "Start-up against
/// the stored frames").
fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only returns free memory of the allocator's own arenas.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// Logs to stderr: `text`, or `json` (one object per line; the lines of a request carry its
/// span, `"span": {"request_id": ...}`, the id its answer's `X-Request-Id` names). Any other
/// `log.format` is refused, rather than silently logging text to a pipeline that parses JSON.
fn init_tracing(format: &str, level: &str) -> Result<()> {
    anyhow::ensure!(
        matches!(format, "text" | "json"),
        "log.format = {format:?}: use \"text\" or \"json\" (MOCAPDB__LOG__FORMAT)"
    );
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
    Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A body an upload made without a model comes back at the next start with its name, kind
    /// and takes; one whose store holds nothing is left alone.
    #[test]
    fn bodies_without_a_model_are_opened_again_at_start() {
        let tmp = tempfile::tempdir().unwrap();
        let mut s = Settings::load(&Overrides::default()).unwrap();
        s.store.path = tmp.path().join("store");
        let ids = Arc::new(mocapdb::store::IdAllocator::new(None, None).unwrap());
        let places = || http::served::Places {
            dir: bodies_dir(&s.store.path),
            ids: ids.clone(),
            import: mocapdb::import::ImportOptions::default(),
        };
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample/c3d/07_01.c3d");
        let bytes = std::fs::read(&file).unwrap();
        let take = formats::c3d::parse("walk", &bytes).unwrap();
        {
            // A service holding no body of these labels' kind: `Bodies` needs one with a model.
            let model = mocapdb::model::artifact::load(
                Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join("tests/fixtures/model-v2.bin")
                    .as_path(),
            )
            .unwrap();
            let store = Store::open(&tmp.path().join("first"), true).unwrap();
            let index = Index::bind(store, &artifact::to_bytes(&model), None).unwrap();
            let body = http::served::Body::new(
                Arc::new(http::served::Served::new(index)),
                mocapdb::import::ImportOptions::default(),
            );
            let bodies = http::served::Bodies::one(body).with_waiting(Vec::new(), places());
            let w = bodies
                .waiting_for("plug-in-gait", Some(mocapdb::profile::ProfileKind::Markers))
                .unwrap()
                .unwrap();
            let info = mocapdb::import::ImportInfo {
                format: "c3d".into(),
                unit: None,
                profile: None,
                canonical: false,
                lacking: Vec::new(),
                source_points: take.points(),
                performer: None,
                estimated: Vec::new(),
            };
            let original = mocapdb::original::Original::file("c3d", "walk.c3d", bytes.clone());
            ingest::commit_unbound(
                &w.store,
                &take,
                "test",
                &info,
                original.to_stored(),
                &Default::default(),
            )
            .unwrap();
            // An empty one beside it.
            bodies
                .waiting_for("asis-pelvis", Some(mocapdb::profile::ProfileKind::Markers))
                .unwrap()
                .unwrap();
        }
        let (trained, waiting) = open_modelless(&s, &ids).unwrap();
        assert!(trained.is_empty());
        assert_eq!(waiting.len(), 1);
        let w = &waiting[0];
        assert_eq!(
            (w.name.as_str(), w.kind),
            ("plug-in-gait", mocapdb::profile::ProfileKind::Markers)
        );
        let takes = w.store.takes().unwrap();
        assert_eq!(takes.len(), 1);
        assert_eq!(takes[0].1.frames as usize, take.frames());
        assert!(w.store.original(takes[0].0).unwrap().is_some());
    }
}
