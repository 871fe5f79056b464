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
//! The schema version key and the ordered upgrade steps of `migrations/` (see [`migrate`]):
//! an older store is upgraded in place when opened, a newer one is refused.

pub(crate) mod migrate;

use crate::signature::{Level, Run, Signature, SignatureParams, GAP};
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

/// The layout this build writes; see `migrations/`.
pub const SCHEMA_VERSION: u32 = 5;

pub type TakeId = u32;
/// A model generation's number (from 1).
pub type Generation = u32;

pub(crate) const TAKE: u8 = b'T';
pub(crate) const NAME: u8 = b'N';
pub(crate) const SIG: u8 = b'S';
pub(crate) const POSTING: u8 = b'P';
pub(crate) const IMPORT: u8 = b'I';
pub(crate) const CALIBRATION: u8 = b'C';
pub(crate) const GENERATION: u8 = b'G';
pub(crate) const CLASSIFIED: u8 = b'K';
pub(crate) const ATTRS: u8 = b'A';
pub(crate) const TAG: u8 = b'L';
pub(crate) const IDEMPOTENCY: u8 = b'Y';

/// Trees besides the default one.
pub(crate) const MODEL_TREE: &str = "model";
pub(crate) const FRAMES_TREE: &str = "frames";
pub(crate) const ORIGINALS_TREE: &str = "originals";

pub(crate) const KEY_VERSION: &[u8] = b"Mschema_version";
pub(crate) const KEY_FINGERPRINT: &[u8] = b"Mfingerprint";
pub(crate) const KEY_CONFIG: &[u8] = b"Mconfig";
pub(crate) const KEY_NEXT_TAKE_ID: &[u8] = b"Mnext_take_id";
pub(crate) const KEY_GENERATION: &[u8] = b"Mgeneration";
pub(crate) const KEY_PREVIOUS: &[u8] = b"Mprevious_generation";
pub(crate) const KEY_BUILDING: &[u8] = b"Mbuilding_generation";
pub(crate) const KEY_ORIGINALS_SINCE: &[u8] = b"Moriginals_since";

/// The next take id, in memory: loaded at open from `Mnext_take_id` (or the highest take id
/// plus one, if larger), advanced only after the batch that writes the new value commits.
#[derive(Debug)]
pub struct IdAllocator {
    next: std::sync::Mutex<TakeId>,
}

impl IdAllocator {
    pub fn new(stored: Option<TakeId>, highest_existing: Option<TakeId>) -> Result<IdAllocator> {
        let after_existing = match highest_existing {
            Some(id) => Some(id.checked_add(1).ok_or_else(exhausted)?),
            None => None,
        };
        let next = stored.unwrap_or(0).max(after_existing.unwrap_or(0));
        Ok(IdAllocator {
            next: std::sync::Mutex::new(next),
        })
    }

    /// Runs `write(id, next_id)` with the next id and the counter value to write with it; the
    /// id is used up only when `write` succeeds. Writers are serialised.
    pub fn allocate<T>(&self, write: impl FnOnce(TakeId, TakeId) -> Result<T>) -> Result<T> {
        let mut next = self.next.lock().unwrap_or_else(|p| p.into_inner());
        let id = *next;
        let after = id.checked_add(1).ok_or_else(exhausted)?;
        let out = write(id, after)?;
        *next = after;
        Ok(out)
    }

    /// Runs `f` with writers held off (for deletes and generation switches).
    pub fn locked<T>(&self, f: impl FnOnce() -> Result<T>) -> Result<T> {
        let _next = self.next.lock().unwrap_or_else(|p| p.into_inner());
        f()
    }

    /// The id the next take gets.
    pub fn peek(&self) -> TakeId {
        *self.next.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// How long opening waits for sled's file lock. Dropping a `sled::Db` releases the lock from a
/// background thread, a moment later (sled #1289), so a store closed and reopened in one
/// process can meet its own lock; a lock still held after this is another process's.
const LOCK_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

fn open_waiting_for_lock(path: &Path) -> Result<sled::Db> {
    let start = std::time::Instant::now();
    loop {
        match sled::Config::new().path(path).open() {
            // sled 0.34 reports the failed flock as `Other` with this text (config.rs).
            Err(sled::Error::Io(e)) if e.to_string().starts_with("could not acquire lock") => {
                if start.elapsed() >= LOCK_WAIT {
                    return Err(StoreError::InUse(path.to_path_buf()));
                }
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            other => return Ok(other?),
        }
    }
}

fn exhausted() -> StoreError {
    StoreError::Corrupt("take ids exhausted (u32)".into())
}

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("store: {0}")]
    Sled(#[from] sled::Error),
    #[error("{0} is in use by another process (a running `mocapdb serve`?): stop it, or point this command at its HTTP API")]
    InUse(PathBuf),
    #[error("no store at {0} (create one with `mocapdb index`)")]
    Missing(PathBuf),
    #[error("{0}: not a mocapdb store (it has data but no schema version key)")]
    NotAStore(PathBuf),
    #[error("store schema version {found} is newer than this build supports ({supported}); upgrade mocapdb to open it")]
    Newer { found: u32, supported: u32 },
    #[error("the store serves model {stored}, but this model is {given}: a store holds signatures of its own model generations only (after a retrain, the store's model is not the file it was built with); use a new store, or the model it serves")]
    ModelMismatch { stored: String, given: String },
    #[error("the index was built with {stored}, not {given}; a new store is needed to change it")]
    ConfigMismatch { stored: String, given: String },
    #[error("the store holds no model yet: index some takes first")]
    Unbound,
    #[error("take signatures are for levels {given:?}, the index has {stored:?}")]
    Levels {
        stored: Vec<Level>,
        given: Vec<Level>,
    },
    #[error("store corrupt: {0}")]
    Corrupt(String),
    #[error("generation {given} is not the one being served ({served}): the model changed while this take was prepared; prepare it again")]
    StaleGeneration {
        given: Generation,
        served: Generation,
    },
    #[error("generation {0}: {1}")]
    Generation(Generation, String),
    #[error("idempotency key {0:?} belongs to take {1}")]
    IdempotencyKeyTaken(String, TakeId),
}

pub type Result<T> = std::result::Result<T, StoreError>;

/// What a take's record holds besides its signatures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TakeMeta {
    /// Unique in a store: putting a take of the same name replaces it.
    pub name: String,
    /// Where it was read from (a path), informational.
    pub source: String,
    pub fps: f64,
    pub frames: u32,
    /// Frames that had a leaf (root and principal markers present).
    pub classified_frames: u32,
}

/// Longest tag, in bytes (tags are ASCII: [`tag_problem`]).
pub const MAX_TAG_BYTES: usize = 64;
/// Most tags one take carries.
pub const MAX_TAGS_PER_TAKE: usize = 32;
/// Most tags one filter names (a take must carry all of them).
pub const MAX_TAG_FILTERS: usize = 8;
/// Longest idempotency key, in bytes (same charset as tags, without `/`).
pub const MAX_IDEMPOTENCY_KEY_BYTES: usize = 128;

/// What a take carries besides its capture, under its `A` key (JSON, so that a field added
/// later defaults in older records). Takes stored before schema 5 have none: all defaults.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TakeAttrs {
    /// Free-form tags, sorted and unique ([`normalise_tags`]); indexed under `L`.
    #[serde(default)]
    pub tags: Vec<String>,
    /// SHA-256 of the uploaded bytes, hex (as `mocapdb::original` defines it: of the file for a
    /// one-part upload); `None` for takes stored before it was kept.
    #[serde(default)]
    pub sha256: Option<String>,
    /// The `Idempotency-Key` the upload carried; indexed under `Y` while the take lives.
    #[serde(default)]
    pub idempotency_key: Option<String>,
}

/// Why `tag` is not a tag, or `None`: 1 to [`MAX_TAG_BYTES`] bytes of ASCII letters, digits and
/// `_ - . : /` (case kept). No comma (uploads list tags comma-separated) and no 0x00 (the tag
/// index's separator).
pub fn tag_problem(tag: &str) -> Option<String> {
    if tag.is_empty() || tag.len() > MAX_TAG_BYTES {
        return Some(format!("tag {tag:?}: a tag is 1 to {MAX_TAG_BYTES} bytes"));
    }
    if !tag
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"_-.:/".contains(&b))
    {
        return Some(format!(
            "tag {tag:?}: a tag holds ASCII letters, digits and _ - . : / only"
        ));
    }
    None
}

/// Why `key` is not an idempotency key, or `None`: 1 to [`MAX_IDEMPOTENCY_KEY_BYTES`] bytes of
/// ASCII letters, digits and `_ - . :` (a UUID is one).
pub fn idempotency_key_problem(key: &str) -> Option<String> {
    if key.is_empty() || key.len() > MAX_IDEMPOTENCY_KEY_BYTES {
        return Some(format!(
            "Idempotency-Key: 1 to {MAX_IDEMPOTENCY_KEY_BYTES} bytes"
        ));
    }
    if !key
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"_-.:".contains(&b))
    {
        return Some("Idempotency-Key: ASCII letters, digits and _ - . : only".into());
    }
    None
}

/// `tags` checked ([`tag_problem`]), sorted and deduplicated, at most [`MAX_TAGS_PER_TAKE`].
pub fn normalise_tags(
    tags: impl IntoIterator<Item = String>,
) -> std::result::Result<Vec<String>, String> {
    let mut out = Vec::new();
    for t in tags {
        if let Some(p) = tag_problem(&t) {
            return Err(p);
        }
        out.push(t);
    }
    out.sort_unstable();
    out.dedup();
    if out.len() > MAX_TAGS_PER_TAKE {
        return Err(format!(
            "{} tags: a take carries at most {MAX_TAGS_PER_TAKE}",
            out.len()
        ));
    }
    Ok(out)
}

/// Which takes a listing or a search is about: all of `tags` (at most [`MAX_TAG_FILTERS`]) and
/// a name starting with `name_prefix`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TakeFilter {
    pub tags: Vec<String>,
    pub name_prefix: Option<String>,
}

impl TakeFilter {
    pub fn is_empty(&self) -> bool {
        self.tags.is_empty() && self.name_prefix.as_deref().is_none_or(str::is_empty)
    }
}

/// How the index was built; fixed for the life of a store.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IndexConfig {
    /// n-gram length of the inverted index.
    pub q: u8,
    /// Levels a signature is stored and indexed at; the first is the finest.
    pub levels: Vec<Level>,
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
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in model_bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// The q-grams of `symbols` with their start positions, leaving out any that holds a [`GAP`].
pub fn grams(symbols: &[u32], q: usize) -> impl Iterator<Item = (u32, &[u32])> + '_ {
    symbols
        .windows(q.max(1))
        .enumerate()
        .filter(|(_, g)| !g.contains(&GAP))
        .map(|(i, g)| (i as u32, g))
}

pub(crate) fn take_key(prefix: u8, id: TakeId) -> Vec<u8> {
    let mut k = Vec::with_capacity(5);
    k.push(prefix);
    k.extend_from_slice(&id.to_be_bytes());
    k
}

pub(crate) fn sig_key(gen: Generation, id: TakeId, level: Level) -> Vec<u8> {
    let mut k = gen_key(SIG, gen);
    k.extend_from_slice(&id.to_be_bytes());
    k.extend_from_slice(&level.code().to_be_bytes());
    k
}

/// `prefix gen`: where a generation's keys of one kind start.
pub(crate) fn gen_key(prefix: u8, gen: Generation) -> Vec<u8> {
    let mut k = Vec::with_capacity(16);
    k.push(prefix);
    k.extend_from_slice(&gen.to_be_bytes());
    k
}

pub(crate) fn classified_key(gen: Generation, id: TakeId) -> Vec<u8> {
    let mut k = gen_key(CLASSIFIED, gen);
    k.extend_from_slice(&id.to_be_bytes());
    k
}

pub(crate) fn frames_key(gen: Generation, id: TakeId) -> [u8; 8] {
    let mut k = [0u8; 8];
    k[..4].copy_from_slice(&gen.to_be_bytes());
    k[4..].copy_from_slice(&id.to_be_bytes());
    k
}

pub(crate) fn name_key(name: &str) -> Vec<u8> {
    let mut k = vec![NAME];
    k.extend_from_slice(name.as_bytes());
    k
}

pub(crate) fn tag_key(tag: &str, id: TakeId) -> Vec<u8> {
    let mut k = tag_prefix(tag);
    k.extend_from_slice(&id.to_be_bytes());
    k
}

/// `L tag 0x00`: where the takes of one tag start (a tag holds no 0x00).
pub(crate) fn tag_prefix(tag: &str) -> Vec<u8> {
    let mut k = Vec::with_capacity(2 + tag.len() + 4);
    k.push(TAG);
    k.extend_from_slice(tag.as_bytes());
    k.push(0);
    k
}

pub(crate) fn idempotency_key(key: &str) -> Vec<u8> {
    let mut k = vec![IDEMPOTENCY];
    k.extend_from_slice(key.as_bytes());
    k
}

pub(crate) fn gram_prefix(gen: Generation, level: Level, gram: &[u32]) -> Vec<u8> {
    let mut k = Vec::with_capacity(7 + 4 * gram.len() + 8);
    k.push(POSTING);
    k.extend_from_slice(&gen.to_be_bytes());
    k.extend_from_slice(&level.code().to_be_bytes());
    for s in gram {
        k.extend_from_slice(&s.to_be_bytes());
    }
    k
}

pub(crate) fn posting_key(
    gen: Generation,
    level: Level,
    gram: &[u32],
    id: TakeId,
    pos: u32,
) -> Vec<u8> {
    let mut k = gram_prefix(gen, level, gram);
    k.extend_from_slice(&id.to_be_bytes());
    k.extend_from_slice(&pos.to_be_bytes());
    k
}

fn be_u32(b: &[u8]) -> u32 {
    u32::from_be_bytes(b[..4].try_into().expect("4 bytes"))
}

pub(crate) fn encode<T: Serialize>(v: &T) -> Vec<u8> {
    bincode::serialize(v).expect("store values always serialise")
}

pub(crate) fn decode<T: serde::de::DeserializeOwned>(what: &str, b: &[u8]) -> Result<T> {
    bincode::deserialize(b).map_err(|e| StoreError::Corrupt(format!("{what}: {e}")))
}

/// Parts of the store that no committed take owns, and committed takes with parts lacking.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Consistency {
    pub takes: usize,
    pub postings: usize,
    /// Keys of a take id with no `T` record (a partial write would leave these).
    pub orphan_keys: usize,
    /// Frames blobs and originals no take owns (removed at the next open).
    pub orphan_blobs: usize,
    /// Committed takes lacking a signature, a posting or their name entry in the served
    /// generation.
    pub incomplete_takes: Vec<String>,
}

/// Sizes of the parts of a store.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct StoreStats {
    pub takes: usize,
    /// Postings of the served generation.
    pub postings: usize,
    /// Total symbols over all stored signatures of the served generation, per level.
    pub symbols: Vec<(String, usize)>,
    /// Compressed frames of the served generation.
    pub frames_blob_bytes: u64,
    /// Stored originals (as stored: compressed).
    pub original_bytes: u64,
    /// Bytes of the store's files on disk.
    pub disk_bytes: u64,
}

/// How a generation came to be, kept under its `G` key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerationInfo {
    /// [`fingerprint`] of its model file.
    pub fingerprint: String,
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
    pub meta: &'a TakeMeta,
    /// One per level of the configuration, in its order.
    pub signatures: &'a [Signature],
    pub frames_blob: Option<Vec<u8>>,
    /// What import decided (opaque), under the take's `I` key.
    pub import: Option<&'a [u8]>,
    /// The uploaded bytes (opaque), in the `originals` tree.
    pub original: Option<Vec<u8>>,
    /// Tags, content hash and idempotency key, under `A` (and indexed under `L` and `Y`).
    pub attrs: Option<&'a TakeAttrs>,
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
}

impl Store {
    /// Opens the store at `path`, creating it if `create`; an older layout is upgraded in place,
    /// a newer one refused. Generations other than the served and previous ones are swept.
    pub fn open(path: &Path, create: bool) -> Result<Store> {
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

    fn get_u32(&self, key: &[u8]) -> Result<Option<u32>> {
        Ok(self.db.get(key)?.map(|v| be_u32(&v)))
    }

    fn gens(&self) -> std::sync::MutexGuard<'_, Generations> {
        self.gens.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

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

    pub fn generation_info(&self, gen: Generation) -> Result<Option<GenerationInfo>> {
        self.db
            .get(gen_key(GENERATION, gen))?
            .map(|v| {
                serde_json::from_slice(&v)
                    .map_err(|e| StoreError::Corrupt(format!("generation {gen}: {e}")))
            })
            .transpose()
    }

    /// Binds the store to a model and an index configuration: recorded on first use (as
    /// generation 1), checked against the served generation after. Returns the configuration
    /// in force (the stored one when `config` is `None`).
    pub fn bind(&self, model_bytes: &[u8], config: Option<&IndexConfig>) -> Result<IndexConfig> {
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
            None => {
                let c = config.cloned().unwrap_or_default();
                let gen: Generation = 1;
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

    /// The served generation's model fingerprint.
    pub fn fingerprint(&self) -> Result<Option<String>> {
        Ok(self
            .db
            .get(KEY_FINGERPRINT)?
            .map(|v| String::from_utf8_lossy(&v).into_owned()))
    }

    pub fn config(&self) -> Result<Option<IndexConfig>> {
        self.db
            .get(KEY_CONFIG)?
            .map(|v| decode("config", &v))
            .transpose()
    }

    /// The bytes of the served generation's model file.
    pub fn model_bytes(&self) -> Result<Option<Vec<u8>>> {
        match self.gens().served {
            None => Ok(None),
            Some(gen) => self.model_bytes_of(gen),
        }
    }

    /// The bytes of generation `gen`'s model file.
    pub fn model_bytes_of(&self, gen: Generation) -> Result<Option<Vec<u8>>> {
        Ok(self.model.get(gen.to_be_bytes())?.map(|v| v.to_vec()))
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
        self.db.flush()?;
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
            // One take per idempotency key (the one a same-name replace removes aside).
            if let Some(key) = t.attrs.and_then(|a| a.idempotency_key.as_deref()) {
                if let Some(owner) = self.take_of_idempotency_key(key)? {
                    if Some(owner) != self.take_id(&t.meta.name)? {
                        return Err(StoreError::IdempotencyKeyTaken(key.into(), owner));
                    }
                }
            }
            // Not visible until the batch below commits the take.
            if let Some(blob) = t.frames_blob {
                self.frames.insert(frames_key(gen, id), blob)?;
            }
            if let Some(original) = t.original {
                self.originals.insert(id.to_be_bytes(), original)?;
            }
            let mut batch = sled::Batch::default();
            let old = self.take_id(&t.meta.name)?;
            if let Some(old) = old {
                self.delete_parts(old, &config, &gens, &mut batch)?;
            }
            batch.insert(take_key(TAKE, id), encode(t.meta));
            batch.insert(name_key(&t.meta.name), &id.to_be_bytes());
            batch.insert(KEY_NEXT_TAKE_ID, &next.to_be_bytes());
            if let Some(info) = t.import {
                batch.insert(take_key(IMPORT, id), info);
            }
            if let Some(attrs) = t.attrs {
                self.attr_parts(id, attrs, &mut batch);
            }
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
        self.db.flush()?;
        Ok(())
    }

    /// Removes a take and all its parts, in every generation, in one batch, flushed; false if
    /// there was none.
    pub fn delete_take(&self, id: TakeId) -> Result<bool> {
        let Some(config) = self.config()? else {
            return Ok(false);
        };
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

    /// The take's [`TakeAttrs`] (all defaults for a take stored before schema 5, or none).
    pub fn take_attrs(&self, id: TakeId) -> Result<TakeAttrs> {
        match self.db.get(take_key(ATTRS, id))? {
            None => Ok(TakeAttrs::default()),
            Some(v) => serde_json::from_slice(&v)
                .map_err(|e| StoreError::Corrupt(format!("take {id}: attributes: {e}"))),
        }
    }

    /// Replaces take `id`'s tags with `edit(current)` (normalised by the caller), in one batch,
    /// flushed; `None`, nothing written, when there is no such take. Serialised with writers.
    pub fn update_tags(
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

    /// The live take that carried idempotency key `key`.
    pub fn take_of_idempotency_key(&self, key: &str) -> Result<Option<TakeId>> {
        match self.db.get(idempotency_key(key))? {
            Some(v) if self.take(be_u32(&v))?.is_some() => Ok(Some(be_u32(&v))),
            _ => Ok(None),
        }
    }

    /// Ids of the takes `filter` admits, in id order. Reads the index of the filter's first
    /// tag (or the name index for a prefix alone), so it costs the takes of that tag (or
    /// prefix), not the store.
    pub fn matching_takes(&self, filter: &TakeFilter) -> Result<Vec<TakeId>> {
        let prefix = filter.name_prefix.as_deref().filter(|p| !p.is_empty());
        let mut ids: Vec<TakeId> = match (filter.tags.first(), prefix) {
            (Some(tag), _) => {
                let start = tag_prefix(tag);
                let n = start.len();
                let mut ids = Vec::new();
                for k in self.db.scan_prefix(&start).keys() {
                    let k = k?;
                    if k.len() == n + 4 {
                        ids.push(be_u32(&k[n..]));
                    }
                }
                ids
            }
            (None, Some(p)) => {
                let mut ids = Vec::new();
                for v in self.db.scan_prefix(name_key(p)).values() {
                    ids.push(be_u32(&v?));
                }
                ids.sort_unstable();
                ids
            }
            (None, None) => self
                .db
                .scan_prefix([TAKE])
                .keys()
                .map(|k| k.map(|k| be_u32(&k[1..])))
                .collect::<std::result::Result<_, _>>()?,
        };
        let mut out = Vec::with_capacity(ids.len());
        for id in ids.drain(..) {
            let mut ok = true;
            for t in filter.tags.iter().skip(1) {
                ok &= self.db.get(tag_key(t, id))?.is_some();
            }
            if ok && !filter.tags.is_empty() {
                ok = match (self.take(id)?, prefix) {
                    (None, _) => false,
                    (Some(m), Some(p)) => m.name.starts_with(p),
                    (Some(_), None) => true,
                };
            }
            if ok {
                out.push(id);
            }
        }
        Ok(out)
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

    pub fn take(&self, id: TakeId) -> Result<Option<TakeMeta>> {
        self.db
            .get(take_key(TAKE, id))?
            .map(|v| decode("take", &v))
            .transpose()
    }

    /// The bytes stored with the take at commit (`put_take_unflushed`'s `import`).
    pub fn import_info(&self, id: TakeId) -> Result<Option<Vec<u8>>> {
        Ok(self.db.get(take_key(IMPORT, id))?.map(|v| v.to_vec()))
    }

    /// The take's original (as [`NewTake::original`] gave it), if it is stored.
    pub fn original(&self, id: TakeId) -> Result<Option<Vec<u8>>> {
        if self.db.get(take_key(TAKE, id))?.is_none() {
            return Ok(None);
        }
        Ok(self.originals.get(id.to_be_bytes())?.map(|v| v.to_vec()))
    }

    pub fn take_id(&self, name: &str) -> Result<Option<TakeId>> {
        Ok(self.db.get(name_key(name))?.map(|v| be_u32(&v)))
    }

    /// Every committed take, in id order.
    pub fn takes(&self) -> Result<Vec<(TakeId, TakeMeta)>> {
        self.db
            .scan_prefix([TAKE])
            .map(|kv| {
                let (k, v) = kv?;
                Ok((be_u32(&k[1..]), decode("take", &v)?))
            })
            .collect()
    }

    /// The take's signature at `level` in the served generation.
    pub fn signature(&self, id: TakeId, level: Level) -> Result<Option<Signature>> {
        self.signature_in(self.generation()?, id, level)
    }

    pub fn signature_in(
        &self,
        gen: Generation,
        id: TakeId,
        level: Level,
    ) -> Result<Option<Signature>> {
        self.db
            .get(sig_key(gen, id, level))?
            .map(|v| decode::<Vec<Run>>("signature", &v).map(|runs| Signature { runs }))
            .transpose()
    }

    /// The take's compressed frames in the served generation.
    pub fn get_frames_blob(&self, id: TakeId) -> Result<Option<Vec<u8>>> {
        self.frames_blob_in(self.generation()?, id)
    }

    pub fn frames_blob_in(&self, gen: Generation, id: TakeId) -> Result<Option<Vec<u8>>> {
        if self.db.get(take_key(TAKE, id))?.is_none() {
            return Ok(None);
        }
        Ok(self.frames.get(frames_key(gen, id))?.map(|v| v.to_vec()))
    }

    /// The postings `(take, position)` of one n-gram at one level of the served generation,
    /// in take then position order.
    pub fn postings(&self, level: Level, gram: &[u32]) -> Result<Vec<(TakeId, u32)>> {
        self.postings_in(self.generation()?, level, gram)
    }

    pub fn postings_in(
        &self,
        gen: Generation,
        level: Level,
        gram: &[u32],
    ) -> Result<Vec<(TakeId, u32)>> {
        let prefix = gram_prefix(gen, level, gram);
        let n = prefix.len();
        let mut out = Vec::new();
        for kv in self.db.scan_prefix(&prefix) {
            let (k, _) = kv?;
            if k.len() != n + 8 {
                return Err(StoreError::Corrupt("posting key length".into()));
            }
            out.push((be_u32(&k[n..]), be_u32(&k[n + 4..])));
        }
        Ok(out)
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
        self.ids.locked(|| {
            let gens = self.generations();
            let served = gens.served.ok_or(StoreError::Unbound)?;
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
                .max(served)
                .max(gens.previous.unwrap_or(0))
                .checked_add(1)
                .ok_or_else(|| StoreError::Corrupt("generation numbers exhausted".into()))?;
            let info = GenerationInfo {
                fingerprint: fingerprint(model_bytes),
                created_unix_s: unix_now(),
                made_by: made_by.into(),
                parent: Some(served),
                report,
            };
            // The record first: a sweep finds a generation by its record and removes it last.
            let mut b = sled::Batch::default();
            b.insert(gen_key(GENERATION, gen), json(&info));
            b.insert(KEY_BUILDING, &gen.to_be_bytes());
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

    /// The takes that have no parts in generation `gen`, in id order.
    pub fn takes_missing_from(&self, gen: Generation) -> Result<Vec<TakeId>> {
        let have: HashSet<TakeId> = self
            .db
            .scan_prefix(gen_key(CLASSIFIED, gen))
            .keys()
            .map(|k| k.map(|k| be_u32(&k[5..])))
            .collect::<std::result::Result<_, _>>()?;
        Ok(self
            .db
            .scan_prefix([TAKE])
            .keys()
            .map(|k| k.map(|k| be_u32(&k[1..])))
            .collect::<std::result::Result<Vec<_>, _>>()?
            .into_iter()
            .filter(|id| !have.contains(id))
            .collect())
    }

    /// Makes generation `gen` (the one built, or the previous one) the served one, in one
    /// batch, flushed; the one it replaces becomes the previous; the generation that was
    /// previous before (if any, and not `gen`) is swept. Writers wait meanwhile: `carry` runs first,
    /// with the takes `gen` still lacks (written since it was filled; few, when the caller has
    /// carried what it could before), and returns their parts in `gen`, which go in before the
    /// switch. Refused, nothing switched, when `gen` still lacks a take after `carry`. Returns
    /// the generation replaced.
    pub fn switch_generation(
        &self,
        gen: Generation,
        carry: impl FnOnce(&[TakeId]) -> Result<Vec<CarriedTake>>,
    ) -> Result<Generation> {
        let config = self.config()?.ok_or(StoreError::Unbound)?;
        let (replaced, swept) = self.ids.locked(|| {
            let gens = self.generations();
            let served = gens.served.ok_or(StoreError::Unbound)?;
            if gen == served {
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
            b.insert(KEY_PREVIOUS, &served.to_be_bytes());
            b.insert(KEY_FINGERPRINT, fp.as_bytes());
            b.remove(KEY_BUILDING);
            self.db.apply_batch(b)?;
            self.db.flush()?;
            let swept = gens.previous.filter(|&p| p != gen);
            *self.gens() = Generations {
                served: Some(gen),
                previous: Some(served),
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

    pub fn calibration(&self, name: &str) -> Result<Option<Vec<u8>>> {
        Ok(self.db.get(calibration_key(name))?.map(|v| v.to_vec()))
    }

    /// Every calibration, by name.
    pub fn calibrations(&self) -> Result<Vec<(String, Vec<u8>)>> {
        self.db
            .scan_prefix([CALIBRATION])
            .map(|kv| {
                let (k, v) = kv?;
                Ok((String::from_utf8_lossy(&k[1..]).into_owned(), v.to_vec()))
            })
            .collect()
    }

    pub fn calibration_count(&self) -> usize {
        self.db.scan_prefix([CALIBRATION]).count()
    }

    /// Removes calibration `name`; `false` when there was none. Flushed before it returns.
    pub fn delete_calibration(&self, name: &str) -> Result<bool> {
        let existed = self.db.remove(calibration_key(name))?.is_some();
        if existed {
            self.db.flush()?;
        }
        Ok(existed)
    }

    /// Checks that every key belongs to a committed take and every committed take is whole in
    /// the served generation.
    pub fn check(&self) -> Result<Consistency> {
        let config = self.config()?;
        let served = self.generations().served;
        let takes: HashMap<TakeId, TakeMeta> = self.takes()?.into_iter().collect();
        let mut c = Consistency {
            takes: takes.len(),
            ..Default::default()
        };
        let mut posted: HashMap<(TakeId, u16), usize> = HashMap::new();
        for kv in self.db.iter() {
            let (k, v) = kv?;
            let owner = match k.first() {
                Some(&IMPORT) | Some(&ATTRS) => Some(be_u32(&k[1..])),
                Some(&TAG) => Some(be_u32(&k[k.len() - 4..])),
                Some(&IDEMPOTENCY) => Some(be_u32(&v)),
                Some(&SIG) | Some(&CLASSIFIED) => Some(be_u32(&k[5..])),
                Some(&NAME) => Some(be_u32(&v)),
                Some(&POSTING) => {
                    let id = be_u32(&k[k.len() - 8..]);
                    if Some(be_u32(&k[1..])) == served {
                        c.postings += 1;
                        let level = u16::from_be_bytes([k[5], k[6]]);
                        *posted.entry((id, level)).or_default() += 1;
                    }
                    Some(id)
                }
                _ => None,
            };
            if let Some(id) = owner {
                if !takes.contains_key(&id) {
                    c.orphan_keys += 1;
                }
            }
        }
        for kv in self.frames.iter() {
            let (k, _) = kv?;
            if !takes.contains_key(&be_u32(&k[4..])) {
                c.orphan_blobs += 1;
            }
        }
        for kv in self.originals.iter() {
            let (k, _) = kv?;
            if !takes.contains_key(&be_u32(&k)) {
                c.orphan_blobs += 1;
            }
        }
        let (Some(config), Some(gen)) = (config, served) else {
            return Ok(c);
        };
        let mut ids: Vec<&TakeId> = takes.keys().collect();
        ids.sort();
        for &id in ids {
            let meta = &takes[&id];
            let mut whole = self.take_id(&meta.name)? == Some(id)
                && self.db.get(classified_key(gen, id))?.is_some();
            for &level in &config.levels {
                match self.signature_in(gen, id, level)? {
                    None => whole = false,
                    Some(sig) => {
                        let want = grams(&sig.symbols(), config.q as usize).count();
                        let have = posted.get(&(id, level.code())).copied().unwrap_or(0);
                        whole &= want == have && sig.frames() == meta.frames;
                    }
                }
            }
            if !whole {
                c.incomplete_takes.push(meta.name.clone());
            }
        }
        Ok(c)
    }

    pub fn stats(&self) -> Result<StoreStats> {
        let config = self.config()?.unwrap_or_default();
        let takes = self.takes()?;
        let gen = self.generations().served;
        let mut symbols: Vec<(String, usize)> = config
            .levels
            .iter()
            .map(|l| (l.to_string(), 0usize))
            .collect();
        let mut postings = 0;
        let mut frames_blob_bytes = 0;
        if let Some(gen) = gen {
            for (id, _) in &takes {
                for (i, &level) in config.levels.iter().enumerate() {
                    symbols[i].1 += self.signature_in(gen, *id, level)?.map_or(0, |s| s.len());
                }
            }
            postings = self.db.scan_prefix(gen_key(POSTING, gen)).count();
            for kv in self.frames.scan_prefix(gen.to_be_bytes()) {
                frames_blob_bytes += kv?.1.len() as u64;
            }
        }
        let mut original_bytes = 0;
        for kv in self.originals.iter() {
            original_bytes += kv?.1.len() as u64;
        }
        Ok(StoreStats {
            takes: takes.len(),
            postings,
            symbols,
            frames_blob_bytes,
            original_bytes,
            disk_bytes: dir_size(&self.path),
        })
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

    /// Ids of all takes with a signature at `level` in generation `gen`, with the signatures;
    /// for a full scan.
    pub fn all_signatures_in(
        &self,
        gen: Generation,
        level: Level,
    ) -> Result<Vec<(TakeId, Signature)>> {
        let ids: HashSet<TakeId> = self.takes()?.into_iter().map(|(id, _)| id).collect();
        let mut out = Vec::new();
        for kv in self.db.scan_prefix(gen_key(SIG, gen)) {
            let (k, v) = kv?;
            let id = be_u32(&k[5..]);
            let code = u16::from_be_bytes([k[9], k[10]]);
            if code == level.code() && ids.contains(&id) {
                out.push((
                    id,
                    Signature {
                        runs: decode("signature", &v)?,
                    },
                ));
            }
        }
        Ok(out)
    }

    /// [`Store::all_signatures_in`] the served generation.
    pub fn all_signatures(&self, level: Level) -> Result<Vec<(TakeId, Signature)>> {
        self.all_signatures_in(self.generation()?, level)
    }
}

/// A take's parts in a generation, made by a switch's `carry`.
pub struct CarriedTake {
    pub id: TakeId,
    pub classified_frames: u32,
    pub signatures: Vec<Signature>,
    pub frames_blob: Vec<u8>,
}

fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

fn json<T: Serialize>(v: &T) -> Vec<u8> {
    serde_json::to_vec(v).expect("store records always serialise")
}

fn calibration_key(name: &str) -> Vec<u8> {
    let mut k = Vec::with_capacity(1 + name.len());
    k.push(CALIBRATION);
    k.extend_from_slice(name.as_bytes());
    k
}

/// Bytes allocated on disk to the files under `path` (sled files are sparse).
pub fn dir_size(path: &Path) -> u64 {
    use std::os::unix::fs::MetadataExt;
    let Ok(entries) = std::fs::read_dir(path) else {
        return 0;
    };
    entries
        .flatten()
        .map(|e| match e.metadata() {
            Ok(m) if m.is_dir() => dir_size(&e.path()),
            Ok(m) => m.blocks() * 512,
            Err(_) => 0,
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_allocator_is_dense_and_keeps_an_id_a_failed_write_did_not_use() {
        let a = IdAllocator::new(None, None).unwrap();
        let mut got = Vec::new();
        for i in 0..1000u32 {
            if i % 7 == 3 {
                let r: Result<()> = a.allocate(|_, _| Err(StoreError::Corrupt("disk".into())));
                assert!(r.is_err());
            }
            got.push(
                a.allocate(|id, next| {
                    assert_eq!(next, id + 1);
                    Ok(id)
                })
                .unwrap(),
            );
        }
        assert_eq!(got, (0..1000).collect::<Vec<_>>());
        assert_eq!(a.peek(), 1000);
    }

    #[test]
    fn the_allocator_starts_after_the_counter_and_every_existing_take() {
        // The counter survives deletes: the highest take may be gone.
        assert_eq!(IdAllocator::new(Some(10), Some(4)).unwrap().peek(), 10);
        // A take above the counter (never written by this build) is not overwritten.
        assert_eq!(IdAllocator::new(Some(3), Some(7)).unwrap().peek(), 8);
        assert_eq!(IdAllocator::new(None, Some(0)).unwrap().peek(), 1);
        assert!(IdAllocator::new(None, Some(u32::MAX)).is_err());
        let full = IdAllocator::new(Some(u32::MAX), None).unwrap();
        assert!(full.allocate(|id, _| Ok(id)).is_err());
    }

    #[test]
    fn many_threads_get_distinct_dense_ids() {
        let a = std::sync::Arc::new(IdAllocator::new(Some(5), None).unwrap());
        let handles: Vec<_> = (0..4)
            .map(|_| {
                let a = a.clone();
                std::thread::spawn(move || {
                    (0..250)
                        .map(|_| a.allocate(|id, _| Ok(id)).unwrap())
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        let mut all: Vec<u32> = handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect();
        all.sort();
        assert_eq!(all, (5..1005).collect::<Vec<_>>());
    }
}
