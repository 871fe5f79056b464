//! The durable motion index, in sled (pinned `=0.34.7`): the only module that knows sled.
//!
//! The principal type is [`Store`]. sled's default tree holds the index under one-byte key
//! prefixes (all integers big-endian, so keys sort numerically and prefix scans are ranges):
//!
//! | key | value |
//! | --- | --- |
//! | `M` name | store metadata: `schema_version` (u32), `fingerprint` (16 hex digits, of the served generation's model file), `config` ([`IndexConfig`], bincode), `next_take_id` (u32; see below), `generation` / `previous_generation` / `building_generation` (u32; see below), `originals_since` (u32) |
//! | `T` take | [`TakeMeta`] (bincode); its `classified_frames` are the served generation's |
//! | `N` name | take id (u32): the name index (added in schema 2) |
//! | `I` take | what import decided (format, unit, profile), JSON, opaque here (added in schema 3) |
//! | `A` take | the take's [`TakeAttrs`]: tags, content hash, idempotency key (JSON, fields defaulted; schema 5) |
//! | `L` tag 0x00 take | empty: the tag index, one key per tag of a take (schema 5) |
//! | `Y` key | take id (u32): the idempotency key an upload carried, dropped with its take (schema 5) |
//! | `C` name | a named performer calibration, JSON, opaque here (no schema version: older builds ignore the prefix) |
//! | `G` gen | a model generation's record ([`GenerationInfo`], JSON) (schema 4) |
//! | `K` gen take | the take's classified frames in that generation (u32): the take is whole in it |
//! | `S` gen take level | the take's [`Signature`] runs at that level, in that generation (bincode) |
//! | `P` gen level gram take pos | empty: one posting of that generation's n-gram index (`gram` = q symbols, u32 each) |
//!
//! More trees hold the large values, so that no write to the index ever rewrites them (sled
//! rewrites a whole leaf node, up to 16 neighbouring values, when it consolidates one): `model`
//! (key: generation; the model file's bytes), `frames` (key: generation, take id; the take's
//! compressed frames, an opaque blob written by `mocapdb::codec`) and `originals` (key: take
//! id; the uploaded bytes, opaque here: `mocapdb::original`).
//!
//! **Generations.** What a model decides about a take (signatures, postings, compressed frames,
//! classified frames) belongs to one numbered model generation; a take's own record (`T`, `N`,
//! `I`, `A`, `L`, `Y`, its original) belongs to none, so a retrain carries a take's tags and
//! keys by leaving them alone. `Mgeneration` names the one being served. A retrain
//! ([`Store::begin_generation`], [`Store::put_generation_parts`]) writes the next generation
//! beside it, invisible to readers (an [`crate::search::Index`] reads the generation it was
//! opened at), and [`Store::switch_generation`] makes it the served one in one batch, after
//! checking it holds every take; the one it replaces is kept as `Mprevious_generation` (for
//! rollback: a switch back to it) and the one before that is swept. When the store is opened,
//! every generation other than the served and previous ones (a retrain a crash cut short, a
//! sweep it interrupted) is swept. A take written while a retrain runs goes into the served
//! generation; the retrain carries it over before it switches (the switch refuses a generation
//! that lacks a take). Deleting a take removes its parts from every generation.
//!
//! Postings are keyed `(generation, level, n-gram, take, position)`, so the postings of one
//! n-gram are one prefix scan in take order, and adding a take inserts small keys without
//! rewriting any large value. A take is written as: its frames blob and original (if any) into
//! their trees, then every other part (metadata, name, signatures, postings) in one sled batch,
//! which sled recovers atomically and which is the commit: a take is visible only through its
//! `T` record. Then the store is
//! flushed before [`Store::put_take`] returns: an acknowledged take survives a crash, and a
//! take cut short by one is absent (a frames blob or original written before the crash, owned
//! by no `T` record, is removed when the store is next opened). [`Store::delete_take`] removes the
//! index parts in one batch, then the blob.
//!
//! Take ids are dense: `Mnext_take_id` holds the id the next take gets and is written in the
//! take's commit batch, so a restart or a crash never skips an id and a deleted take's id is
//! never reused; the store keeps it in memory under a lock held across the write (see
//! [`IdAllocator`]). (Until it, ids came from sled's `generate_id`, which skips about 2,000,000
//! ids per process lifetime, so the u32 ids ran out after ~2,150 lifetimes.) The key needs no
//! schema version: an older build ignores it, and at open the counter is raised to the
//! highest take id plus one when that is larger, so takes an older build wrote in between are
//! never overwritten. A store without the key that is already bound to a model (written by an
//! older build) starts its counter above every id sled may have handed out (`generate_id`,
//! monotonic across restarts) and records it at once; a new store records 0 when it is bound.
//!
//! The schema version key and the ordered upgrade steps of `migrations/` (see `migrate`):
//! an older store is upgraded in place when opened, a newer one is refused.
//!
//! Files: this one has the [`Store`] and every write with its atomic batch; `keys.rs` the key
//! layout and value encodings; `readers.rs` the reads, the consistency check and the sizes;
//! `ids.rs` the [`IdAllocator`]; `tags.rs` the [`TakeAttrs`] and the rules for tags and keys;
//! `space.rs` the free-space check every write passes ([`Space`]); `compact.rs` the copy into a
//! fresh database that gives back the space sled leaves behind ([`compact`]); `backup.rs` the
//! online backup, its verification and the restore ([`backup`]), in the archive of
//! `archive.rs`; `jobs.rs` the service's model-job records.
//! Which q-grams a signature's postings hold is the index's tokeniser ([`crate::search::ngram`]).

pub mod archive;
pub mod backup;
mod compact;
mod ids;
mod jobs;
mod keys;
pub(crate) mod migrate;
mod readers;
mod space;
mod tags;

use crate::signature::{Level, Run, Signature, SignatureParams};
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use crate::search::ngram::grams;
pub use compact::{compact, Compacted};
pub use ids::IdAllocator;
use keys::*;
pub use readers::{dir_size, Consistency, StoreStats};
pub use space::{
    set_default_min_free_bytes, Probe, Space, Writability, DEFAULT_MIN_FREE_BYTES,
    MODEL_WRITE_FACTOR, WRITE_FACTOR,
};
pub use tags::{
    idempotency_key_problem, normalise_tags, tag_problem, take_name_problem, TakeAttrs, TakeFilter,
    MAX_IDEMPOTENCY_KEY_BYTES, MAX_TAGS_PER_TAKE, MAX_TAG_BYTES, MAX_TAG_FILTERS,
    MAX_TAKE_NAME_BYTES,
};

/// The layout this build writes; see `migrations/`.
pub const SCHEMA_VERSION: u32 = 5;

/// A take's number in a store, unique for the life of the store (ids are not reused).
pub type TakeId = u32;
/// A model generation's number (from 1).
pub type Generation = u32;

/// How long opening waits for sled's file lock. Dropping a `sled::Db` releases the lock from a
/// background thread, a moment later (sled #1289), so a store closed and reopened in one
/// process can meet its own lock; a lock still held after this is another process's.
const LOCK_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

/// sled's page cache per store when none is set (`store.cache_capacity_bytes`): sled's own
/// default, 1 GiB. The cache fills with the pages a store reads and writes, so a service's
/// resident memory can grow by up to this much per body's store.
pub const DEFAULT_CACHE_CAPACITY_BYTES: u64 = 1 << 30;

static CACHE_CAPACITY: std::sync::atomic::AtomicU64 =
    std::sync::atomic::AtomicU64::new(DEFAULT_CACHE_CAPACITY_BYTES);

/// Sets sled's page cache of the stores opened from now on (the service's
/// `store.cache_capacity_bytes`).
pub fn set_default_cache_capacity_bytes(bytes: u64) {
    CACHE_CAPACITY.store(bytes, std::sync::atomic::Ordering::Relaxed);
}

fn open_waiting_for_lock(path: &Path) -> Result<sled::Db> {
    let start = std::time::Instant::now();
    let cache = CACHE_CAPACITY.load(std::sync::atomic::Ordering::Relaxed);
    loop {
        match sled::Config::new().path(path).cache_capacity(cache).open() {
            // sled 0.34 reports the failed flock as `Other` with this text (config.rs).
            Err(sled::Error::Io(e)) if e.to_string().starts_with("could not acquire lock") => {
                if start.elapsed() >= LOCK_WAIT {
                    return Err(StoreError::InUse(path.to_path_buf()));
                }
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            other => return other.map_err(|e| space::opening_error(path, e)),
        }
    }
}

/// Why a store operation failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// sled failed (I/O, or its own corruption).
    #[error("store: {0}")]
    Sled(#[from] sled::Error),
    /// Another process holds the store's lock (after waiting two seconds for it).
    #[error("{0} is in use by another process (a running `mocapdb serve`?): stop it, or point this command at its HTTP API")]
    InUse(PathBuf),
    /// No store at the path (opening without creating).
    #[error("no store at {0} (create one with `mocapdb index`)")]
    Missing(PathBuf),
    /// The directory holds data but no schema version key.
    #[error("{0}: not a mocapdb store (it has data but no schema version key)")]
    NotAStore(PathBuf),
    /// The store's schema version is newer than [`SCHEMA_VERSION`].
    #[error("store schema version {found} is newer than this build supports ({supported}); upgrade mocapdb to open it")]
    Newer {
        /// The store's schema version.
        found: u32,
        /// [`SCHEMA_VERSION`].
        supported: u32,
    },
    /// Binding a model other than the one the store serves.
    #[error("the store serves model {stored}, but this model is {given}: a store holds signatures of its own model generations only (after a retrain, the store's model is not the file it was built with); use a new store, or the model it serves")]
    ModelMismatch {
        /// Fingerprint of the served generation's model.
        stored: String,
        /// Fingerprint of the model given.
        given: String,
    },
    /// Binding an index configuration other than the store's.
    #[error("the index was built with {stored}, not {given}; a new store is needed to change it")]
    ConfigMismatch {
        /// The store's configuration.
        stored: String,
        /// The configuration given.
        given: String,
    },
    /// The store holds no model yet (it was never bound).
    #[error("the store holds no model yet: index some takes first")]
    Unbound,
    /// A take's signatures are for other levels than the index's.
    #[error("take signatures are for levels {given:?}, the index has {stored:?}")]
    Levels {
        /// The index's levels.
        stored: Vec<Level>,
        /// The levels of the take's signatures.
        given: Vec<Level>,
    },
    /// A stored record or key does not decode.
    #[error("store corrupt: {0}")]
    Corrupt(String),
    /// A take prepared for one generation is committed while another is served.
    #[error("generation {given} is not the one being served ({served}): the model changed while this take was prepared; prepare it again")]
    StaleGeneration {
        /// The generation the take was prepared for.
        given: Generation,
        /// The generation being served.
        served: Generation,
    },
    /// A generation cannot take the step asked of it (built already, served already, not live,
    /// incomplete).
    #[error("generation {0}: {1}")]
    Generation(Generation, String),
    /// The idempotency key is another take's (the key and that take's id).
    #[error("idempotency key {0:?} belongs to take {1}")]
    IdempotencyKeyTaken(String, TakeId),
    /// A write for a store without a model reached one that has one now (its first retrain
    /// switched meanwhile).
    #[error(
        "the store has a model now: the take must be written with its model's parts; send it again"
    )]
    Bound,
    /// The write would leave less free space than the floor ([`space`]): refused before
    /// anything was written.
    #[error("the store's disk has {free_bytes} bytes free; this write needs {needed_bytes} and must leave {min_free_bytes} free (store.min_free_bytes): free space (delete takes, or grow the volume), then retry")]
    Full {
        /// Bytes free on the store's file system.
        free_bytes: u64,
        /// Bytes the write needs (its size, counted [`WRITE_FACTOR`] times).
        needed_bytes: u64,
        /// The floor a write must leave free.
        min_free_bytes: u64,
    },
    /// sled failed a write in this process (see [`space`]): every write is refused until a
    /// restart; reads go on.
    #[error("the store takes no writes: {0}")]
    Unwritable(String),
    /// The disk was too full for sled to open the store (it writes when it opens one).
    #[error("cannot open the store {}: the disk holding it has {} bytes free, and opening a store writes to it (sled starts a new log segment, up to {} KiB): free space on that disk or grow the volume, then start again (a store opened with less than store.min_free_bytes free serves reads and refuses writes)", .path.display(), .free_bytes.map_or_else(|| "an unknown number of".to_string(), |b| b.to_string()), space::OPEN_BYTES >> 10)]
    NoSpaceToOpen {
        /// The store's folder.
        path: PathBuf,
        /// Bytes free on its file system after the failed open (`None`: unreadable).
        free_bytes: Option<u64>,
    },
    /// A backup archive cannot be written, read or trusted ([`backup`]).
    #[error(transparent)]
    Archive(archive::ArchiveError),
}

/// A store operation's result.
pub type Result<T> = std::result::Result<T, StoreError>;

/// What a take's record holds besides its signatures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TakeMeta {
    /// Unique in a store: putting a take of the same name replaces it.
    pub name: String,
    /// Where it was read from (a path), informational.
    pub source: String,
    /// Frames per second of the take.
    pub fps: f64,
    /// Frames of the take.
    pub frames: u32,
    /// Frames that had a leaf (root and principal markers present).
    pub classified_frames: u32,
}

/// How the index was built; fixed for the life of a store.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IndexConfig {
    /// n-gram length of the inverted index.
    pub q: u8,
    /// Levels a signature is stored and indexed at; the first is the finest.
    pub levels: Vec<Level>,
    /// How signatures are made from the frames' leaves.
    pub signature: SignatureParams,
}

impl Default for IndexConfig {
    fn default() -> Self {
        IndexConfig {
            q: 3,
            levels: vec![Level::Leaf, Level::Depth(8)],
            signature: SignatureParams::default(),
        }
    }
}

/// A 64-bit FNV-1a hash of a model file's bytes, as 16 hex digits.
pub fn fingerprint(model_bytes: &[u8]) -> String {
    let mut h = crate::hash::Fnv64::new();
    h.bytes(model_bytes);
    format!("{:016x}", h.finish())
}

/// How a generation came to be, kept under its `G` key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerationInfo {
    /// [`fingerprint`] of its model file.
    pub fingerprint: String,
    /// When it was made, Unix time in seconds.
    pub created_unix_s: u64,
    /// `bind` (the store's first model), `migrated` (the model of a version-3 store) or
    /// `retrain`.
    pub made_by: String,
    /// The generation served when it was made.
    pub parent: Option<Generation>,
    /// What made it (a retrain's report), opaque here.
    pub report: Option<serde_json::Value>,
}

/// The generations the store holds, as last read or written.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Generations {
    /// The one being served (`None` until the store is bound).
    pub served: Option<Generation>,
    /// Kept for rollback.
    pub previous: Option<Generation>,
    /// One a retrain is writing.
    pub building: Option<Generation>,
}

impl Generations {
    fn live(&self) -> impl Iterator<Item = Generation> {
        [self.served, self.previous, self.building]
            .into_iter()
            .flatten()
    }
}

/// What one take's commit writes ([`Store::put_take_in`]).
pub struct NewTake<'a> {
    /// The take's record.
    pub meta: &'a TakeMeta,
    /// One per level of the configuration, in its order.
    pub signatures: &'a [Signature],
    /// The take's compressed frames (the codec's bytes), in the `frames` tree.
    pub frames_blob: Option<Vec<u8>>,
    /// What import decided (opaque), under the take's `I` key.
    pub import: Option<&'a [u8]>,
    /// The uploaded bytes (opaque), in the `originals` tree.
    pub original: Option<Vec<u8>>,
    /// Tags, content hash and idempotency key, under `A` (and indexed under `L` and `Y`).
    pub attrs: Option<&'a TakeAttrs>,
}

impl NewTake<'_> {
    /// About how many bytes the commit writes: the blobs, and the index parts (a posting per
    /// run and level, ~32 bytes with its key, and 64 KiB for the rest).
    pub fn bytes(&self) -> u64 {
        let blobs = self.frames_blob.as_ref().map_or(0, Vec::len)
            + self.original.as_ref().map_or(0, Vec::len);
        let postings: usize = self.signatures.iter().map(|s| s.runs.len() * 32).sum();
        (blobs + postings) as u64 + (64 << 10)
    }
}

/// A motion index in a sled database directory. Cloning is cheap and shares the database
/// (and the id allocator and generation state: one writer discipline for all clones).
#[derive(Clone)]
pub struct Store {
    db: sled::Db,
    model: sled::Tree,
    frames: sled::Tree,
    originals: sled::Tree,
    path: PathBuf,
    ids: std::sync::Arc<IdAllocator>,
    gens: std::sync::Arc<std::sync::Mutex<Generations>>,
    space: std::sync::Arc<Space>,
    /// Held shared by a running backup, exclusively by a generation switch ([`backup`]).
    backups: std::sync::Arc<std::sync::RwLock<()>>,
}

impl Store {
    /// Opens the store at `path`, creating it if `create`; an older layout is upgraded in place,
    /// a newer one refused. Generations other than the served and previous ones are swept. A
    /// restore or a compaction a crash cut short is finished or undone first
    /// ([`backup::recover`], [`compact::recover`]).
    pub fn open(path: &Path, create: bool) -> Result<Store> {
        backup::recover(path)?;
        compact::recover(path)?;
        if !create && !path.join("conf").exists() {
            return Err(StoreError::Missing(path.to_path_buf()));
        }
        let db = open_waiting_for_lock(path)?;
        let mut store = Store {
            model: db.open_tree(MODEL_TREE)?,
            frames: db.open_tree(FRAMES_TREE)?,
            originals: db.open_tree(ORIGINALS_TREE)?,
            db,
            path: path.to_path_buf(),
            ids: std::sync::Arc::new(IdAllocator::new(None, None)?),
            gens: Default::default(),
            space: Default::default(),
            backups: Default::default(),
        };
        match store.schema_version()? {
            None if store.db.is_empty() => {
                let mut b = sled::Batch::default();
                b.insert(KEY_VERSION, &SCHEMA_VERSION.to_be_bytes());
                b.insert(KEY_ORIGINALS_SINCE, &0u32.to_be_bytes());
                store.db.apply_batch(b)?;
                store.db.flush()?;
            }
            None => return Err(StoreError::NotAStore(path.to_path_buf())),
            Some(v) if v > SCHEMA_VERSION => {
                return Err(StoreError::Newer {
                    found: v,
                    supported: SCHEMA_VERSION,
                })
            }
            Some(v) if v < SCHEMA_VERSION => migrate::upgrade(&store.db, v)?,
            Some(_) => {}
        }
        let gens = Generations {
            served: store.get_u32(KEY_GENERATION)?,
            previous: store.get_u32(KEY_PREVIOUS)?,
            building: None,
        };
        *store.gens.lock().unwrap_or_else(|p| p.into_inner()) = gens;
        store.sweep_dead_generations()?;
        store.sweep_orphan_blobs()?;
        let highest = match store.db.scan_prefix([TAKE]).keys().next_back() {
            Some(k) => Some(be_u32(&k?[1..])),
            None => None,
        };
        let stored = match store.db.get(KEY_NEXT_TAKE_ID)? {
            Some(v) => Some(be_u32(&v)),
            None if store.fingerprint()?.is_some() => {
                // Written by a build that took ids from sled: start above all of them.
                let sled_next = store.db.generate_id()?;
                let after = highest.map_or(0, |id| id as u64 + 1);
                let next = match u32::try_from(sled_next) {
                    Ok(n) => n.max(u32::try_from(after).unwrap_or(u32::MAX)),
                    Err(_) => u32::try_from(after).unwrap_or(u32::MAX),
                };
                store.db.insert(KEY_NEXT_TAKE_ID, &next.to_be_bytes())?;
                store.db.flush()?;
                Some(next)
            }
            None => None,
        };
        store.ids = std::sync::Arc::new(IdAllocator::new(stored, highest)?);
        Ok(store)
    }

    /// Makes this store take its ids from `ids`, shared by the stores of one service (one id
    /// space across its bodies), first raising it to this store's own next id. Call it on a
    /// store just opened, before it is cloned or written. Each store still records the next
    /// id in its take's commit batch, so after a restart the largest of the stores' counters
    /// is where the shared one resumes: ids stay unique and are never reused.
    pub fn share_ids(&mut self, ids: &std::sync::Arc<IdAllocator>) {
        ids.raise(self.ids.peek());
        self.ids = ids.clone();
    }

    fn get_u32(&self, key: &[u8]) -> Result<Option<u32>> {
        Ok(self.db.get(key)?.map(|v| be_u32(&v)))
    }

    fn gens(&self) -> std::sync::MutexGuard<'_, Generations> {
        self.gens.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The store's directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Waits until no backup of this store runs and keeps new ones from starting while the
    /// guard lives: the service's model jobs hold it across a generation switch (taken before
    /// uploads are held back, so that they do not wait for a backup), since a backup's cut is
    /// the generations served when it began ([`backup`]).
    pub fn exclude_backups(&self) -> std::sync::RwLockWriteGuard<'_, ()> {
        self.backups.write().unwrap_or_else(|p| p.into_inner())
    }

    /// The store's free-space state ([`space`]): its floor, how free space is read.
    pub fn space(&self) -> &Space {
        &self.space
    }

    /// Refuses a write of about `bytes` the disk cannot hold above the floor
    /// ([`StoreError::Full`]), or any write once sled failed one ([`StoreError::Unwritable`]).
    /// Every write checks this itself; a caller checks it early to spare work it would lose.
    pub fn room(&self, bytes: u64) -> Result<()> {
        self.space.check(&self.path, bytes)
    }

    /// Runs the write `f` once `check` (a [`Store::room`] for its size, or
    /// [`Space::working`] for a write that frees space) let it, and notes its sled errors: after
    /// one, every write is refused ([`StoreError::Unwritable`]). The writes requests make go
    /// through here.
    fn write<T>(&self, check: Result<()>, f: impl FnOnce() -> Result<T>) -> Result<T> {
        check?;
        self.space.note(f())
    }

    /// Whether the store takes writes now, with the free space and the floor.
    pub fn writability(&self) -> Writability {
        self.space.writability(&self.path, 0)
    }

    /// The schema version the store records (`None` for a new, empty store).
    pub fn schema_version(&self) -> Result<Option<u32>> {
        self.get_u32(KEY_VERSION)
    }

    /// The generations held: served, previous, building.
    pub fn generations(&self) -> Generations {
        *self.gens()
    }

    /// The generation being served.
    pub fn generation(&self) -> Result<Generation> {
        self.gens().served.ok_or(StoreError::Unbound)
    }

    /// Binds the store to a model and an index configuration: recorded on first use (as
    /// generation 1), checked against the served generation after. Returns the configuration
    /// in force (the stored one when `config` is `None`).
    pub fn bind(&self, model_bytes: &[u8], config: Option<&IndexConfig>) -> Result<IndexConfig> {
        self.write(Ok(()), || self.bind_written(model_bytes, config))
    }

    /// The write of [`Store::bind`], its sled errors not yet noted.
    fn bind_written(
        &self,
        model_bytes: &[u8],
        config: Option<&IndexConfig>,
    ) -> Result<IndexConfig> {
        let given = fingerprint(model_bytes);
        match self.fingerprint()? {
            Some(stored) if stored != given => Err(StoreError::ModelMismatch { stored, given }),
            Some(_) => {
                let stored = self.config()?.ok_or(StoreError::Unbound)?;
                match config {
                    Some(c) if *c != stored => Err(StoreError::ConfigMismatch {
                        stored: format!("{stored:?}"),
                        given: format!("{c:?}"),
                    }),
                    _ => Ok(stored),
                }
            }
            None if self.db.scan_prefix([TAKE]).next().is_some() => Err(StoreError::Generation(
                1,
                "the store holds takes stored without a model: its first retrain binds it (Store::begin_first_generation), not a bind".into(),
            )),
            None => {
                let c = config.cloned().unwrap_or_default();
                let gen: Generation = 1;
                self.space
                    .check_times(&self.path, model_bytes.len() as u64, MODEL_WRITE_FACTOR)?;
                // The model first; the fingerprint (written with the config) commits it.
                self.model.insert(gen.to_be_bytes(), model_bytes)?;
                let info = GenerationInfo {
                    fingerprint: given.clone(),
                    created_unix_s: unix_now(),
                    made_by: "bind".into(),
                    parent: None,
                    report: None,
                };
                let mut b = sled::Batch::default();
                b.insert(gen_key(GENERATION, gen), json(&info));
                b.insert(KEY_GENERATION, &gen.to_be_bytes());
                b.insert(KEY_FINGERPRINT, given.as_bytes());
                b.insert(KEY_CONFIG, encode(&c));
                b.insert(KEY_NEXT_TAKE_ID, &self.ids.peek().to_be_bytes());
                self.db.apply_batch(b)?;
                self.db.flush()?;
                self.gens().served = Some(gen);
                Ok(c)
            }
        }
    }

    /// Writes a take into the served generation (replacing one of the same name) in one atomic
    /// batch and flushes it: when this returns, the take is durable. `signatures` holds one
    /// signature per level of the configuration, in its order.
    pub fn put_take(
        &self,
        meta: &TakeMeta,
        signatures: &[Signature],
        frames_blob: Option<Vec<u8>>,
    ) -> Result<TakeId> {
        let id = self.put_take_unflushed(meta, signatures, frames_blob, None)?;
        self.flush()?;
        Ok(id)
    }

    /// [`Store::put_take`] without the flush: atomic, but durable only after [`Store::flush`].
    /// For bulk loads. `import` (opaque bytes) is kept under the take's `I` key.
    pub fn put_take_unflushed(
        &self,
        meta: &TakeMeta,
        signatures: &[Signature],
        frames_blob: Option<Vec<u8>>,
        import: Option<&[u8]>,
    ) -> Result<TakeId> {
        let gen = self.generation()?;
        self.put_take_in(
            gen,
            NewTake {
                meta,
                signatures,
                frames_blob,
                import,
                original: None,
                attrs: None,
            },
        )
    }

    /// Writes a take prepared with generation `gen`'s model (unflushed, atomic). Refused with
    /// [`StoreError::StaleGeneration`] when `gen` is no longer the served one: writers and
    /// [`Store::switch_generation`] are serialised, so a take is never committed into a
    /// generation that a switch has just replaced.
    pub fn put_take_in(&self, gen: Generation, t: NewTake<'_>) -> Result<TakeId> {
        self.write(self.room(t.bytes()), || self.put_take_in_written(gen, t))
    }

    /// The write of [`Store::put_take_in`], its sled errors not yet noted.
    fn put_take_in_written(&self, gen: Generation, mut t: NewTake<'_>) -> Result<TakeId> {
        let config = self.config()?.ok_or(StoreError::Unbound)?;
        if t.signatures.len() != config.levels.len() {
            return Err(StoreError::Levels {
                stored: config.levels.clone(),
                given: config.levels[..t.signatures.len().min(config.levels.len())].to_vec(),
            });
        }
        self.ids.allocate(|id, next| {
            let gens = self.generations();
            let served = gens.served.ok_or(StoreError::Unbound)?;
            if served != gen {
                return Err(StoreError::StaleGeneration { given: gen, served });
            }
            self.check_idempotency_key(&t)?;
            // Not visible until the batch below commits the take.
            if let Some(blob) = t.frames_blob.take() {
                self.frames.insert(frames_key(gen, id), blob)?;
            }
            if let Some(original) = t.original.take() {
                self.originals.insert(id.to_be_bytes(), original)?;
            }
            let mut batch = sled::Batch::default();
            let old = self.record_parts(id, next, &t, &config, &gens, &mut batch)?;
            self.gen_parts(
                gen,
                id,
                t.meta.classified_frames,
                t.signatures,
                &config,
                &mut batch,
            );
            self.db.apply_batch(batch)?;
            if let Some(old) = old {
                self.delete_blobs(old, &gens)?;
            }
            Ok(id)
        })
    }

    /// Writes a take into a store no model is bound to yet (a body the service has no model
    /// of): its record, name, import decisions, attributes and original, atomically, flushed;
    /// no generation parts (the store's first generation writes them, [`Store::begin_first_generation`]).
    /// A take of the same name is replaced. Refused with [`StoreError::Bound`] once the store is
    /// bound, and for a take without its original (the only source of its frames until then).
    pub fn put_take_unbound(&self, t: NewTake<'_>) -> Result<TakeId> {
        self.write(self.room(t.bytes()), || self.put_take_unbound_written(t))
    }

    /// The write of [`Store::put_take_unbound`], its sled errors not yet noted.
    fn put_take_unbound_written(&self, mut t: NewTake<'_>) -> Result<TakeId> {
        let Some(original) = t.original.take() else {
            return Err(StoreError::Corrupt(format!(
                "take {:?}: a store without a model keeps a take only with its original",
                t.meta.name
            )));
        };
        let id = self.ids.allocate(|id, next| {
            let gens = self.generations();
            if gens.served.is_some() {
                return Err(StoreError::Bound);
            }
            self.check_idempotency_key(&t)?;
            // Not visible until the batch below commits the take.
            self.originals.insert(id.to_be_bytes(), original)?;
            let mut batch = sled::Batch::default();
            let config = self.config()?.unwrap_or_default();
            let old = self.record_parts(id, next, &t, &config, &gens, &mut batch)?;
            self.db.apply_batch(batch)?;
            if let Some(old) = old {
                self.delete_blobs(old, &gens)?;
            }
            Ok(id)
        })?;
        self.db.flush()?;
        Ok(id)
    }

    /// One take per idempotency key (the one a same-name replace removes aside).
    fn check_idempotency_key(&self, t: &NewTake<'_>) -> Result<()> {
        if let Some(key) = t.attrs.and_then(|a| a.idempotency_key.as_deref()) {
            if let Some(owner) = self.take_of_idempotency_key(key)? {
                if Some(owner) != self.take_id(&t.meta.name)? {
                    return Err(StoreError::IdempotencyKeyTaken(key.into(), owner));
                }
            }
        }
        Ok(())
    }

    /// Into `batch`: take `id`'s record, name, import and attributes, the next id, and the
    /// removal of the take of the same name (returned: its blobs go after the batch).
    fn record_parts(
        &self,
        id: TakeId,
        next: TakeId,
        t: &NewTake<'_>,
        config: &IndexConfig,
        gens: &Generations,
        batch: &mut sled::Batch,
    ) -> Result<Option<TakeId>> {
        let old = self.take_id(&t.meta.name)?;
        if let Some(old) = old {
            self.delete_parts(old, config, gens, batch)?;
        }
        batch.insert(take_key(TAKE, id), encode(t.meta));
        batch.insert(name_key(&t.meta.name), &id.to_be_bytes());
        batch.insert(KEY_NEXT_TAKE_ID, &next.to_be_bytes());
        if let Some(info) = t.import {
            batch.insert(take_key(IMPORT, id), info);
        }
        if let Some(attrs) = t.attrs {
            self.attr_parts(id, attrs, batch);
        }
        Ok(old)
    }

    /// Whether a model is bound (a generation is served).
    pub fn is_bound(&self) -> bool {
        self.gens().served.is_some()
    }

    fn gen_parts(
        &self,
        gen: Generation,
        id: TakeId,
        classified_frames: u32,
        signatures: &[Signature],
        config: &IndexConfig,
        batch: &mut sled::Batch,
    ) {
        batch.insert(classified_key(gen, id), &classified_frames.to_be_bytes());
        for (&level, sig) in config.levels.iter().zip(signatures) {
            batch.insert(sig_key(gen, id, level), encode(&sig.runs));
            let symbols = sig.symbols();
            for (pos, g) in grams(&symbols, config.q as usize) {
                batch.insert(posting_key(gen, level, g, id, pos), &[]);
            }
        }
    }

    /// The id the next take written gets.
    pub fn next_take_id(&self) -> TakeId {
        self.ids.peek()
    }

    /// The first take id stored by a build that keeps originals (takes below it have none
    /// because they were uploaded before).
    pub fn originals_since(&self) -> Result<TakeId> {
        Ok(self.get_u32(KEY_ORIGINALS_SINCE)?.unwrap_or(0))
    }

    /// Makes every write so far durable.
    pub fn flush(&self) -> Result<()> {
        self.write(Ok(()), || Ok(self.db.flush().map(drop)?))
    }

    /// Removes a take and all its parts, in every generation, in one batch, flushed; false if
    /// there was none.
    pub fn delete_take(&self, id: TakeId) -> Result<bool> {
        self.write(self.space.working(), || self.delete_take_written(id))
    }

    /// The write of [`Store::delete_take`], its sled errors not yet noted.
    fn delete_take_written(&self, id: TakeId) -> Result<bool> {
        // A store without a model has no generation parts: its configuration's levels are
        // those its first generation is being built with, if any.
        let config = self.config()?.unwrap_or_default();
        // Serialised with writers and switches, so no generation is missed.
        self.ids.locked(|| {
            if self.take(id)?.is_none() {
                return Ok(false);
            }
            let gens = self.generations();
            let mut batch = sled::Batch::default();
            self.delete_parts(id, &config, &gens, &mut batch)?;
            self.db.apply_batch(batch)?;
            self.delete_blobs(id, &gens)?;
            self.db.flush()?;
            Ok(true)
        })
    }

    fn delete_parts(
        &self,
        id: TakeId,
        config: &IndexConfig,
        gens: &Generations,
        batch: &mut sled::Batch,
    ) -> Result<()> {
        if let Some(meta) = self.take(id)? {
            if self.take_id(&meta.name)? == Some(id) {
                batch.remove(name_key(&meta.name));
            }
        }
        self.delete_attr_parts(id, batch)?;
        batch.remove(take_key(TAKE, id));
        batch.remove(take_key(IMPORT, id));
        for gen in gens.live() {
            self.delete_gen_parts(gen, id, config, batch)?;
        }
        Ok(())
    }

    fn attr_parts(&self, id: TakeId, attrs: &TakeAttrs, batch: &mut sled::Batch) {
        batch.insert(take_key(ATTRS, id), json(attrs));
        for t in &attrs.tags {
            batch.insert(tag_key(t, id), &[]);
        }
        if let Some(key) = &attrs.idempotency_key {
            batch.insert(idempotency_key(key), &id.to_be_bytes());
        }
    }

    /// Removes the take's `A` record and what indexes it (a key another take holds stays).
    fn delete_attr_parts(&self, id: TakeId, batch: &mut sled::Batch) -> Result<()> {
        let attrs = self.take_attrs(id)?;
        for t in &attrs.tags {
            batch.remove(tag_key(t, id));
        }
        if let Some(key) = &attrs.idempotency_key {
            if self
                .db
                .get(idempotency_key(key))?
                .is_some_and(|v| be_u32(&v) == id)
            {
                batch.remove(idempotency_key(key));
            }
        }
        batch.remove(take_key(ATTRS, id));
        Ok(())
    }

    /// Replaces take `id`'s tags with `edit(current)` (normalised by the caller), in one batch,
    /// flushed; `None`, nothing written, when there is no such take. Serialised with writers.
    pub fn update_tags(
        &self,
        id: TakeId,
        edit: impl FnOnce(&[String]) -> std::result::Result<Vec<String>, String>,
    ) -> Result<Option<std::result::Result<TakeAttrs, String>>> {
        self.write(self.room(4096), || self.update_tags_written(id, edit))
    }

    /// The write of [`Store::update_tags`], its sled errors not yet noted.
    fn update_tags_written(
        &self,
        id: TakeId,
        edit: impl FnOnce(&[String]) -> std::result::Result<Vec<String>, String>,
    ) -> Result<Option<std::result::Result<TakeAttrs, String>>> {
        self.ids.locked(|| {
            if self.take(id)?.is_none() {
                return Ok(None);
            }
            let mut attrs = self.take_attrs(id)?;
            let tags = match edit(&attrs.tags) {
                Ok(t) => t,
                Err(e) => return Ok(Some(Err(e))),
            };
            let mut batch = sled::Batch::default();
            for t in &attrs.tags {
                batch.remove(tag_key(t, id));
            }
            attrs.tags = tags;
            self.attr_parts(id, &attrs, &mut batch);
            self.db.apply_batch(batch)?;
            self.db.flush()?;
            Ok(Some(Ok(attrs)))
        })
    }

    fn delete_gen_parts(
        &self,
        gen: Generation,
        id: TakeId,
        config: &IndexConfig,
        batch: &mut sled::Batch,
    ) -> Result<()> {
        batch.remove(classified_key(gen, id));
        for &level in &config.levels {
            if let Some(sig) = self.signature_in(gen, id, level)? {
                let symbols = sig.symbols();
                for (pos, g) in grams(&symbols, config.q as usize) {
                    batch.remove(posting_key(gen, level, g, id, pos));
                }
            }
            batch.remove(sig_key(gen, id, level));
        }
        Ok(())
    }

    fn delete_blobs(&self, id: TakeId, gens: &Generations) -> Result<()> {
        for gen in gens.live() {
            self.frames.remove(frames_key(gen, id))?;
        }
        self.originals.remove(id.to_be_bytes())?;
        Ok(())
    }

    /// Starts a new generation for `model_bytes`, beside the served one, and records it as the
    /// one being built (a crash before its switch leaves it to be swept at the next open).
    /// Refused while another is being built.
    pub fn begin_generation(
        &self,
        model_bytes: &[u8],
        made_by: &str,
        report: Option<serde_json::Value>,
    ) -> Result<Generation> {
        self.write(
            self.space
                .check_times(&self.path, model_bytes.len() as u64, MODEL_WRITE_FACTOR),
            || self.begin(model_bytes, made_by, report, None),
        )
    }

    /// Starts the first generation of a store that holds takes but no model (a body stored
    /// before the service had its model), with index configuration `config`, recorded as the
    /// one being built: [`Store::put_generation_parts`] writes every take's parts into it and
    /// [`Store::switch_generation`] binds the store to it. Until the switch the store answers
    /// as unbound; a crash before it leaves the generation to be swept at the next open (and
    /// the takes as they were).
    pub fn begin_first_generation(
        &self,
        model_bytes: &[u8],
        config: &IndexConfig,
    ) -> Result<Generation> {
        self.write(
            self.space
                .check_times(&self.path, model_bytes.len() as u64, MODEL_WRITE_FACTOR),
            || self.begin(model_bytes, "bind", None, Some(config)),
        )
    }

    /// The write of [`Store::begin_generation`] and [`Store::begin_first_generation`], its
    /// sled errors not yet noted.
    fn begin(
        &self,
        model_bytes: &[u8],
        made_by: &str,
        report: Option<serde_json::Value>,
        first: Option<&IndexConfig>,
    ) -> Result<Generation> {
        self.ids.locked(|| {
            let gens = self.generations();
            let served = match (gens.served, first) {
                (Some(s), None) => Some(s),
                (None, Some(_)) => None,
                (None, None) => return Err(StoreError::Unbound),
                (Some(_), Some(_)) => return Err(StoreError::Bound),
            };
            if let Some(b) = gens.building {
                return Err(StoreError::Generation(b, "is being built already".into()));
            }
            let highest = self
                .db
                .scan_prefix([GENERATION])
                .keys()
                .next_back()
                .transpose()?
                .map_or(0, |k| be_u32(&k[1..]));
            let gen = highest
                .max(served.unwrap_or(0))
                .max(gens.previous.unwrap_or(0))
                .checked_add(1)
                .ok_or_else(|| StoreError::Corrupt("generation numbers exhausted".into()))?;
            let info = GenerationInfo {
                fingerprint: fingerprint(model_bytes),
                created_unix_s: unix_now(),
                made_by: made_by.into(),
                parent: served,
                report,
            };
            // The record first: a sweep finds a generation by its record and removes it last.
            let mut b = sled::Batch::default();
            b.insert(gen_key(GENERATION, gen), json(&info));
            b.insert(KEY_BUILDING, &gen.to_be_bytes());
            if let Some(c) = first {
                // Read by the parts' writers; the store stays unbound until the switch
                // writes the fingerprint.
                b.insert(KEY_CONFIG, encode(c));
            }
            self.db.apply_batch(b)?;
            self.model.insert(gen.to_be_bytes(), model_bytes)?;
            self.db.flush()?;
            self.gens().building = Some(gen);
            Ok(gen)
        })
    }

    /// Writes an existing take's parts (signatures, postings, classified frames, compressed
    /// frames) into generation `gen` (one being built, or the previous one being completed for
    /// a rollback); `false`, nothing written, when the take is gone. Not flushed.
    pub fn put_generation_parts(
        &self,
        gen: Generation,
        id: TakeId,
        classified_frames: u32,
        signatures: &[Signature],
        frames_blob: Vec<u8>,
    ) -> Result<bool> {
        self.write(self.room(frames_blob.len() as u64 + (64 << 10)), || {
            self.put_generation_parts_written(gen, id, classified_frames, signatures, frames_blob)
        })
    }

    /// The write of [`Store::put_generation_parts`], its sled errors not yet noted.
    fn put_generation_parts_written(
        &self,
        gen: Generation,
        id: TakeId,
        classified_frames: u32,
        signatures: &[Signature],
        frames_blob: Vec<u8>,
    ) -> Result<bool> {
        let config = self.config()?.ok_or(StoreError::Unbound)?;
        if signatures.len() != config.levels.len() {
            return Err(StoreError::Levels {
                stored: config.levels.clone(),
                given: config.levels[..signatures.len().min(config.levels.len())].to_vec(),
            });
        }
        // Serialised with deletes: a take deleted meanwhile gets no parts.
        self.ids.locked(|| {
            let gens = self.generations();
            if gens.served == Some(gen) || !gens.live().any(|g| g == gen) {
                return Err(StoreError::Generation(
                    gen,
                    "is not a generation being built or kept".into(),
                ));
            }
            if self.take(id)?.is_none() {
                return Ok(false);
            }
            self.frames.insert(frames_key(gen, id), frames_blob)?;
            let mut batch = sled::Batch::default();
            if self.db.get(classified_key(gen, id))?.is_some() {
                self.delete_gen_parts(gen, id, &config, &mut batch)?;
            }
            self.gen_parts(gen, id, classified_frames, signatures, &config, &mut batch);
            self.db.apply_batch(batch)?;
            Ok(true)
        })
    }

    /// Makes generation `gen` (the one built, or the previous one) the served one, in one
    /// batch, flushed; the one it replaces becomes the previous; the generation that was
    /// previous before (if any, and not `gen`) is swept. Writers wait meanwhile: `carry` runs first,
    /// with the takes `gen` still lacks (written since it was filled; few, when the caller has
    /// carried what it could before), and returns their parts in `gen`, which go in before the
    /// switch. Refused, nothing switched, when `gen` still lacks a take after `carry`. Returns
    /// the generation replaced (`None` when `gen` is the first, [`Store::begin_first_generation`],
    /// which binds the store).
    pub fn switch_generation(
        &self,
        gen: Generation,
        carry: impl FnOnce(&[TakeId]) -> Result<Vec<CarriedTake>>,
    ) -> Result<Option<Generation>> {
        self.write(self.room(64 << 10), || {
            self.switch_generation_written(gen, carry)
        })
    }

    /// The write of [`Store::switch_generation`], its sled errors not yet noted.
    fn switch_generation_written(
        &self,
        gen: Generation,
        carry: impl FnOnce(&[TakeId]) -> Result<Vec<CarriedTake>>,
    ) -> Result<Option<Generation>> {
        let config = self.config()?.ok_or(StoreError::Unbound)?;
        let (replaced, swept) = self.ids.locked(|| {
            let gens = self.generations();
            // `None`: the first generation of a store that held takes without a model.
            let served = gens.served;
            if served.is_none() && gens.building != Some(gen) {
                return Err(StoreError::Unbound);
            }
            if Some(gen) == served {
                return Err(StoreError::Generation(gen, "is served already".into()));
            }
            if gens.building != Some(gen) && gens.previous != Some(gen) {
                return Err(StoreError::Generation(
                    gen,
                    "is neither being built nor kept for rollback".into(),
                ));
            }
            let missing = self.takes_missing_from(gen)?;
            if !missing.is_empty() {
                for c in carry(&missing)? {
                    if self.take(c.id)?.is_none() {
                        continue;
                    }
                    self.frames.insert(frames_key(gen, c.id), c.frames_blob)?;
                    let mut batch = sled::Batch::default();
                    self.gen_parts(
                        gen,
                        c.id,
                        c.classified_frames,
                        &c.signatures,
                        &config,
                        &mut batch,
                    );
                    self.db.apply_batch(batch)?;
                }
                let still = self.takes_missing_from(gen)?;
                if !still.is_empty() {
                    return Err(StoreError::Generation(
                        gen,
                        format!(
                            "lacks {} take(s) (first: {}); not switched",
                            still.len(),
                            still[0]
                        ),
                    ));
                }
            }
            let fp = self
                .generation_info(gen)?
                .ok_or_else(|| StoreError::Corrupt(format!("generation {gen} has no record")))?
                .fingerprint;
            // Every part of `gen` reaches the disk before the batch that switches to it.
            self.db.flush()?;
            let mut b = sled::Batch::default();
            for kv in self.db.scan_prefix(gen_key(CLASSIFIED, gen)) {
                let (k, v) = kv?;
                let id = be_u32(&k[5..]);
                if let Some(mut meta) = self.take(id)? {
                    meta.classified_frames = be_u32(&v);
                    b.insert(take_key(TAKE, id), encode(&meta));
                }
            }
            b.insert(KEY_GENERATION, &gen.to_be_bytes());
            if let Some(served) = served {
                b.insert(KEY_PREVIOUS, &served.to_be_bytes());
            }
            b.insert(KEY_FINGERPRINT, fp.as_bytes());
            b.remove(KEY_BUILDING);
            self.db.apply_batch(b)?;
            self.db.flush()?;
            let swept = gens.previous.filter(|&p| p != gen);
            *self.gens() = Generations {
                served: Some(gen),
                previous: served,
                building: None,
            };
            Ok((served, swept))
        })?;
        if let Some(old) = swept {
            self.sweep_generation(old)?;
        }
        Ok(replaced)
    }

    /// Gives up a generation being built: sweeps it.
    pub fn abandon_generation(&self, gen: Generation) -> Result<()> {
        // A sled that failed a write may never finish a flush: the next open sweeps it.
        self.space.working()?;
        let building = self.ids.locked(|| {
            let mut gens = self.gens();
            if gens.building != Some(gen) {
                return Ok(false);
            }
            gens.building = None;
            drop(gens);
            self.db.remove(KEY_BUILDING)?;
            Ok(true)
        })?;
        if building {
            self.sweep_generation(gen)?;
        }
        Ok(())
    }

    /// Removes every part of generation `gen`, its record last, flushed.
    fn sweep_generation(&self, gen: Generation) -> Result<()> {
        for prefix in [CLASSIFIED, SIG, POSTING] {
            let mut b = sled::Batch::default();
            let mut n = 0;
            for k in self.db.scan_prefix(gen_key(prefix, gen)).keys() {
                b.remove(k?);
                n += 1;
                if n == 10_000 {
                    self.db.apply_batch(std::mem::take(&mut b))?;
                    n = 0;
                }
            }
            self.db.apply_batch(b)?;
        }
        for k in self.frames.scan_prefix(gen.to_be_bytes()).keys() {
            self.frames.remove(k?)?;
        }
        self.model.remove(gen.to_be_bytes())?;
        self.db.flush()?;
        self.db.remove(gen_key(GENERATION, gen))?;
        self.db.flush()?;
        Ok(())
    }

    /// Sweeps every generation with a record that is neither served nor previous (called at
    /// open, when no retrain can be running in this process).
    fn sweep_dead_generations(&self) -> Result<()> {
        let gens = self.generations();
        let mut dead = Vec::new();
        for k in self.db.scan_prefix([GENERATION]).keys() {
            let g = be_u32(&k?[1..]);
            if gens.served != Some(g) && gens.previous != Some(g) {
                dead.push(g);
            }
        }
        for g in dead {
            tracing::warn!(
                generation = g,
                "sweeping a model generation that was never switched to (a retrain cut short) or was replaced"
            );
            self.sweep_generation(g)?;
        }
        if self.db.get(KEY_BUILDING)?.is_some() {
            self.db.remove(KEY_BUILDING)?;
            self.db.flush()?;
        }
        Ok(())
    }

    /// Stores calibration `name` unless one of that name exists (then `false`, nothing
    /// written); flushed before it returns.
    pub fn insert_calibration(&self, name: &str, value: &[u8]) -> Result<bool> {
        self.write(self.room(value.len() as u64), || {
            self.insert_calibration_written(name, value)
        })
    }

    /// The write of [`Store::insert_calibration`], its sled errors not yet noted.
    fn insert_calibration_written(&self, name: &str, value: &[u8]) -> Result<bool> {
        let key = calibration_key(name);
        let created = self
            .db
            .compare_and_swap(key, None as Option<&[u8]>, Some(value))?
            .is_ok();
        if created {
            self.db.flush()?;
        }
        Ok(created)
    }

    /// Replaces calibration `name` if it exists (`false`, nothing written, if not: a delete
    /// meanwhile wins); flushed before it returns.
    pub fn replace_calibration(&self, name: &str, value: &[u8]) -> Result<bool> {
        self.write(self.room(value.len() as u64), || {
            self.replace_calibration_written(name, value)
        })
    }

    /// The write of [`Store::replace_calibration`], its sled errors not yet noted.
    fn replace_calibration_written(&self, name: &str, value: &[u8]) -> Result<bool> {
        let key = calibration_key(name);
        let Some(old) = self.db.get(&key)? else {
            return Ok(false);
        };
        let replaced = self
            .db
            .compare_and_swap(key, Some(old), Some(value))?
            .is_ok();
        if replaced {
            self.db.flush()?;
        }
        Ok(replaced)
    }

    /// Removes calibration `name`; `false` when there was none. Flushed before it returns.
    pub fn delete_calibration(&self, name: &str) -> Result<bool> {
        self.write(self.space.working(), || {
            self.delete_calibration_written(name)
        })
    }

    /// The write of [`Store::delete_calibration`], its sled errors not yet noted.
    fn delete_calibration_written(&self, name: &str) -> Result<bool> {
        let existed = self.db.remove(calibration_key(name))?.is_some();
        if existed {
            self.db.flush()?;
        }
        Ok(existed)
    }

    /// Removes frames blobs and originals that no committed take owns (left by a crash
    /// mid-write), and frames of no live generation.
    fn sweep_orphan_blobs(&self) -> Result<()> {
        let gens = self.generations();
        let mut orphans = Vec::new();
        for kv in self.frames.iter() {
            let (k, _) = kv?;
            let live = k.len() == 8 && gens.live().any(|g| g == be_u32(&k));
            if !live || self.db.get(take_key(TAKE, be_u32(&k[4..])))?.is_none() {
                orphans.push(k);
            }
        }
        let mut lost_originals = Vec::new();
        for kv in self.originals.iter() {
            let (k, _) = kv?;
            if self.db.get(take_key(TAKE, be_u32(&k)))?.is_none() {
                lost_originals.push(k);
            }
        }
        if !orphans.is_empty() || !lost_originals.is_empty() {
            for k in orphans {
                self.frames.remove(k)?;
            }
            for k in lost_originals {
                self.originals.remove(k)?;
            }
            self.db.flush()?;
        }
        Ok(())
    }
}

/// A take's parts in a generation, made by a switch's `carry`.
pub struct CarriedTake {
    /// The take's id.
    pub id: TakeId,
    /// Frames that had a leaf in the generation's model.
    pub classified_frames: u32,
    /// One per level of the configuration, in its order.
    pub signatures: Vec<Signature>,
    /// The take's compressed frames under the generation's model.
    pub frames_blob: Vec<u8>,
}

fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}
