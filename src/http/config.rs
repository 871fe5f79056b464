//! Service settings: `config/default.toml` (compiled in), or the file given with `--config`,
//! then `MOCAPDB__SECTION__KEY` environment variables, then command-line flags.

use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The built-in settings, `config/default.toml`: every key with its default.
pub const DEFAULT_TOML: &str = include_str!("../../config/default.toml");

/// The service's settings, one field per section of the TOML file.
#[derive(Debug, Clone, Deserialize)]
pub struct Settings {
    /// `[server]`: listening, limits, timeouts, hosts.
    pub server: Server,
    /// `[store]`: where the store is and what it keeps.
    pub store: StoreSettings,
    /// `[model]`: the model file, and what to train it on when it is absent.
    pub model: ModelSettings,
    /// `[auth]`: bearer tokens for writes.
    pub auth: Auth,
    /// `[log]`: log format and filter.
    pub log: Log,
    /// `[viewer]`: where the motion viewer's files come from.
    pub viewer: ViewerSettings,
    /// `[import]`: how uploaded and bootstrap files are read.
    pub import: ImportSettings,
    /// `[search]`: what the search keeps in memory.
    #[serde(default)]
    pub search: SearchSettings,
}

/// `[search]` settings.
#[derive(Debug, Clone, Deserialize)]
pub struct SearchSettings {
    /// Bytes of feature rows (the trajectories a refined search aligns) kept in memory per
    /// body, least recently used out first; rows not held are decoded again from the frames.
    #[serde(default = "default_max_feature_memory_bytes")]
    pub max_feature_memory_bytes: u64,
}

impl Default for SearchSettings {
    fn default() -> Self {
        SearchSettings {
            max_feature_memory_bytes: default_max_feature_memory_bytes(),
        }
    }
}

fn default_max_feature_memory_bytes() -> u64 {
    crate::search::resident::DEFAULT_MAX_FEATURE_MEMORY_BYTES
}

/// How uploaded and bootstrap files are read (see `mocapdb::import`).
#[derive(Debug, Clone, Deserialize)]
pub struct ImportSettings {
    /// Length unit of BVH files; empty: decided from the skeleton.
    pub unit: String,
    /// `auto`, `raw`, a built-in profile's name, or a profile TOML file.
    pub profile: String,
}

/// `[viewer]` settings: the motion viewer at `GET /`.
#[derive(Debug, Clone, Deserialize)]
pub struct ViewerSettings {
    /// Serve the viewer from this folder instead of the embedded copy; empty: embedded.
    pub dir: PathBuf,
}

/// `[server]` settings.
#[derive(Debug, Clone, Deserialize)]
pub struct Server {
    /// Address to listen on; default `127.0.0.1:8080`. A non-loopback address needs an auth token
    /// unless `allow_public_without_token`.
    pub bind: String,
    /// Allow a non-loopback bind with no auth token (writes open to the network); default false.
    pub allow_public_without_token: bool,
    /// Largest request body accepted, bytes (larger: 413); default 64 MiB.
    pub body_limit_bytes: usize,
    /// A request taking longer than this many seconds is answered 503 and abandoned; default 30.
    pub request_timeout_secs: u64,
    /// Heavy requests (ingest, import, compress, estimate) run at once; 0: two per core.
    pub max_heavy_requests: usize,
    /// A request's head must arrive within this many seconds of the server starting to wait
    /// for it (which includes the wait between requests on a kept-alive connection).
    pub header_read_timeout_secs: u64,
    /// A connection on which no byte moves either way for this long is closed (a stalled
    /// upload, a client not reading its answer); must exceed `request_timeout_secs`.
    pub idle_timeout_secs: u64,
    /// Open connections at most; at the limit the oldest one without a request in flight is
    /// closed to admit a new one (and the new one is closed when every one is busy).
    pub max_connections: usize,
    /// After SIGTERM/Ctrl-C, requests in flight get this many seconds; then every connection
    /// still open is closed.
    pub shutdown_grace_secs: u64,
    /// `Host` names answered besides the loopback names and the bind address; `*`: any.
    pub allowed_hosts: Vec<String>,
    /// Origins (`https://app.example:8443`) whose pages may call the API from a browser (CORS);
    /// empty: none, no CORS headers at all.
    pub cors_origins: Vec<String>,
    /// Bytes one request may make the service hold (body, parsed take, the work on it, its
    /// answer); 0: derived from the machine ([`Server::request_memory`]).
    pub max_request_memory_bytes: usize,
}

/// The derived per-request budget at most.
pub const MAX_DERIVED_REQUEST_MEMORY: usize = 2 << 30;

impl Server {
    /// The per-request memory budget for `heavy_slots` heavy requests at once: the configured
    /// `max_request_memory_bytes`, or (0) half the machine's memory ([`machine_memory`])
    /// shared by the slots, at most 2 GiB. The other half is left to the model, the store's
    /// cache, the reads and the system. A body is held twice while it is collected, so the
    /// budget is at least twice `body_limit_bytes`: a derived one is raised to that (with a
    /// warning when the slots then exceed half the machine), a configured one below it is
    /// refused, as is a configured budget whose slots together exceed the machine's memory.
    pub fn request_memory(&self, heavy_slots: usize) -> Result<usize, String> {
        let slots = heavy_slots.max(1);
        let machine = machine_memory();
        let least = self.body_limit_bytes.saturating_mul(2);
        if self.max_request_memory_bytes == 0 {
            let b = (machine / 2 / slots)
                .min(MAX_DERIVED_REQUEST_MEMORY)
                .max(least);
            if b.saturating_mul(slots) > machine / 2 {
                tracing::warn!(
                    budget = b,
                    slots,
                    machine,
                    "the per-request memory budget is raised to twice server.body_limit_bytes: \
                     the heavy slots together may use more than half the machine's memory \
                     (lower server.body_limit_bytes or server.max_heavy_requests)"
                );
            }
            return Ok(b);
        }
        let b = self.max_request_memory_bytes;
        if b < least {
            return Err(format!(
                "server.max_request_memory_bytes = {b} is less than twice \
                 server.body_limit_bytes ({}), which a body needs while it is read; lower the \
                 body limit or raise the budget (0 derives it)",
                self.body_limit_bytes
            ));
        }
        if b.saturating_mul(slots) > machine {
            return Err(format!(
                "server.max_request_memory_bytes = {b} times {slots} heavy slots \
                 (server.max_heavy_requests) is more than this machine's {machine} bytes of \
                 memory; lower either, or set it to 0 to derive it"
            ));
        }
        Ok(b)
    }
}

/// The memory this process may use: the machine's (`MemTotal` of `/proc/meminfo`), or the
/// cgroup's limit (`/sys/fs/cgroup/memory.max`) when that is lower; 4 GiB when neither can be
/// read.
pub fn machine_memory() -> usize {
    let total = std::fs::read_to_string("/proc/meminfo").ok().and_then(|s| {
        s.lines()
            .find_map(|l| l.strip_prefix("MemTotal:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<usize>().ok())
            .map(|kb| kb.saturating_mul(1024))
    });
    let cgroup = std::fs::read_to_string("/sys/fs/cgroup/memory.max")
        .ok()
        .and_then(|s| s.trim().parse::<usize>().ok());
    match (total, cgroup) {
        (Some(t), Some(c)) => t.min(c),
        (Some(t), None) => t,
        (None, Some(c)) => c,
        (None, None) => 4 << 30,
    }
}

/// `[store]` settings.
#[derive(Debug, Clone, Deserialize)]
pub struct StoreSettings {
    /// Folder of the embedded store, created when absent; default `mocapdb-data/store`.
    pub path: PathBuf,
    /// Keep each take's uploaded bytes (zstd), for `GET /v1/takes/{id}/original` and for
    /// retraining from the captures rather than the compressed frames.
    #[serde(default = "yes")]
    pub keep_originals: bool,
    /// Free space, in bytes, a write must leave on the store's disk: one that would leave less
    /// is refused with 507 before anything is written (`crate::store::Space`).
    #[serde(default = "default_min_free_bytes")]
    pub min_free_bytes: u64,
    /// sled's page cache per store, bytes (`sled::Config::cache_capacity`).
    #[serde(default = "default_cache_capacity_bytes")]
    pub cache_capacity_bytes: u64,
}

fn default_cache_capacity_bytes() -> u64 {
    crate::store::DEFAULT_CACHE_CAPACITY_BYTES
}

fn default_min_free_bytes() -> u64 {
    crate::store::DEFAULT_MIN_FREE_BYTES
}

fn yes() -> bool {
    true
}

/// `[model]` settings.
#[derive(Debug, Clone, Deserialize)]
pub struct ModelSettings {
    /// The model file (from `mocapdb train`); default `mocapdb-data/model.bin`.
    pub path: PathBuf,
    /// Empty string: no bootstrap.
    pub bootstrap_from: PathBuf,
    /// Folders whose takes bootstrap the service's other bodies on a first start: each file
    /// goes to the body its labels name (a skeleton to the canonical humanoid, a marker set to
    /// its own), and each body that has no store yet is trained on its files and stored beside
    /// the first, under `<store.path>.bodies/<body>/`. A folder that is not there is skipped.
    #[serde(default)]
    pub bootstrap_more: Vec<PathBuf>,
}

/// `[auth]` settings.
#[derive(Debug, Clone, Deserialize)]
pub struct Auth {
    /// Bearer tokens accepted on writes (POST, DELETE); empty (the default): writes are open,
    /// allowed on a loopback bind only.
    pub tokens: Vec<String>,
}

/// `[log]` settings.
#[derive(Debug, Clone, Deserialize)]
pub struct Log {
    /// `text` (the default) or `json` (one JSON object per line).
    pub format: String,
    /// A tracing filter (`info`, the default; `mocapdb=debug,tower_http=info`).
    pub level: String,
}

impl Settings {
    /// The configured import options (unit, profile), before any model is known.
    pub fn import_options(&self) -> Result<crate::import::ImportOptions, String> {
        let mut o = crate::import::ImportOptions::default();
        self.apply_import(&mut o)?;
        Ok(o)
    }

    /// The import options for `model`'s takes: the configured ones, or what the model needs.
    pub fn import_options_for(
        &self,
        model: &crate::model::Model,
    ) -> Result<crate::import::ImportOptions, String> {
        let mut o = crate::import::ImportOptions::for_model(model);
        self.apply_import(&mut o)?;
        Ok(o)
    }

    fn apply_import(&self, o: &mut crate::import::ImportOptions) -> Result<(), String> {
        if !self.import.unit.trim().is_empty() {
            o.unit = Some(
                crate::formats::units::LengthUnit::parse(&self.import.unit)
                    .map_err(|e| format!("import.unit: {e}"))?,
            );
        }
        let p = self.import.profile.trim();
        if !p.is_empty() && p != "auto" {
            o.profile = crate::profile::ProfileChoice::parse(p)
                .map_err(|e| format!("import.profile: {e}"))?;
        }
        Ok(())
    }
}

/// Flags of `mocapdb serve` that override single settings.
#[derive(Debug, Default, Clone)]
pub struct Overrides {
    /// A settings file replacing `config/default.toml`'s values (`--config`; missing keys keep the
    /// defaults).
    pub config_file: Option<PathBuf>,
    /// `--bind`: `server.bind`.
    pub bind: Option<String>,
    /// `--store`: `store.path`.
    pub store: Option<PathBuf>,
    /// `--model`: `model.path`.
    pub model: Option<PathBuf>,
}

impl Settings {
    /// The settings: the defaults, then the `--config` file, then `MOCAPDB__SECTION__KEY`
    /// environment variables, then the flags in `o`; blank tokens are dropped.
    pub fn load(o: &Overrides) -> Result<Settings, config::ConfigError> {
        let env = config::Environment::with_prefix("MOCAPDB")
            .prefix_separator("__")
            .separator("__")
            .list_separator(",")
            .with_list_parse_key("auth.tokens")
            .with_list_parse_key("model.bootstrap_more")
            .with_list_parse_key("server.allowed_hosts")
            .with_list_parse_key("server.cors_origins")
            .try_parsing(true);
        // Defaults first, so a partial --config file still yields every key.
        let mut b = config::Config::builder().add_source(config::File::from_str(
            DEFAULT_TOML,
            config::FileFormat::Toml,
        ));
        if let Some(p) = &o.config_file {
            b = b.add_source(config::File::from(Path::new(p)).required(true));
        }
        b = b.add_source(env);
        if let Some(v) = &o.bind {
            b = b.set_override("server.bind", v.as_str())?;
        }
        if let Some(v) = &o.store {
            b = b.set_override("store.path", v.display().to_string())?;
        }
        if let Some(v) = &o.model {
            b = b.set_override("model.path", v.display().to_string())?;
        }
        let mut s: Settings = b.build()?.try_deserialize()?;
        s.auth.tokens.retain(|t| !t.trim().is_empty());
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_compiled_in_defaults_parse() {
        let s = Settings::load(&Overrides::default()).unwrap();
        assert_eq!(s.server.bind, "127.0.0.1:8080");
        assert!(s.auth.tokens.is_empty());
    }

    #[test]
    fn the_request_memory_budget_is_derived_or_checked_against_the_machine() {
        let mut s = Settings::load(&Overrides::default()).unwrap().server;
        assert_eq!(s.max_request_memory_bytes, 0);
        let machine = machine_memory();
        s.body_limit_bytes = 1 << 20;
        let derived = s.request_memory(4).unwrap();
        assert!(derived <= MAX_DERIVED_REQUEST_MEMORY && derived * 4 <= machine / 2);
        // Many slots on a small machine: raised to what a body needs, not refused.
        assert_eq!(s.request_memory(machine >> 20).unwrap(), 2 << 20);
        s.max_request_memory_bytes = 256 << 20;
        assert_eq!(s.request_memory(1).unwrap(), 256 << 20);
        s.max_request_memory_bytes = machine;
        assert!(s.request_memory(2).unwrap_err().contains("heavy slots"));
        s.max_request_memory_bytes = 1 << 20;
        assert!(s.request_memory(1).unwrap_err().contains("twice"));
    }

    #[test]
    fn flags_override_the_file() {
        let s = Settings::load(&Overrides {
            bind: Some("127.0.0.1:0".into()),
            ..Default::default()
        })
        .unwrap();
        assert_eq!(s.server.bind, "127.0.0.1:0");
    }
}
