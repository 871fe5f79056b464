//! The durable motion index, in sled (pinned `=0.34.7`): the only module that knows sled.
//!
//! The principal type is [`Store`]. sled's default tree holds the index under one-byte key
//! prefixes (all integers big-endian, so keys sort numerically and prefix scans are ranges):
//!
//! | key | value |
//! | --- | --- |
//! | `M` name | store metadata: `schema_version` (u32), `fingerprint` (16 hex digits, of the model file), `config` ([`IndexConfig`], bincode), `next_take_id` (u32; see below) |
//! | `T` take | [`TakeMeta`] (bincode) |
//! | `N` name | take id (u32): the name index (added in schema 2) |
//! | `I` take | what import decided (format, unit, profile), JSON, opaque here (added in schema 3) |
//! | `C` name | a named performer calibration, JSON, opaque here (no schema version: older builds ignore the prefix) |
//! | `S` take level | the take's [`Signature`] runs at that level (bincode) |
//! | `P` level gram take pos | empty: one posting of the n-gram index (`gram` = q symbols, u32 each) |
//!
//! Two more trees hold the large values, so that no write to the index ever rewrites them
//! (sled rewrites a whole leaf node, up to 16 neighbouring values, when it consolidates one):
//! `model` (key `model`: the model file's bytes) and `frames` (key: take id; the take's
//! compressed frames, an opaque blob written by `mocapdb::codec`).
//!
//! Postings are keyed `(level, n-gram, take, position)`, so the postings of one n-gram are one
//! prefix scan in take order, and adding a take inserts small keys without rewriting any large
//! value. A take is written as: its frames blob (if any) into `frames`, then every other part
//! (metadata, name, signatures, postings) in one sled batch, which sled recovers atomically and
//! which is the commit: a take is visible only through its `T` record. Then the store is
//! flushed before [`Store::put_take`] returns: an acknowledged take survives a crash, and a
//! take cut short by one is absent (a frames blob written before the crash, owned by no `T`
//! record, is removed when the store is next opened). [`Store::delete_take`] removes the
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

pub mod migrate;

use crate::signature::{Level, Run, Signature, SignatureParams, GAP};
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

/// The layout this build writes; see `migrations/`.
pub const SCHEMA_VERSION: u32 = 3;

pub type TakeId = u32;

pub(crate) const TAKE: u8 = b'T';
pub(crate) const NAME: u8 = b'N';
pub(crate) const SIG: u8 = b'S';
pub(crate) const POSTING: u8 = b'P';
pub(crate) const IMPORT: u8 = b'I';
pub(crate) const CALIBRATION: u8 = b'C';

/// Trees besides the default one.
pub(crate) const MODEL_TREE: &str = "model";
pub(crate) const FRAMES_TREE: &str = "frames";

pub(crate) const KEY_VERSION: &[u8] = b"Mschema_version";
pub(crate) const KEY_MODEL: &[u8] = b"model";
pub(crate) const KEY_FINGERPRINT: &[u8] = b"Mfingerprint";
pub(crate) const KEY_CONFIG: &[u8] = b"Mconfig";
pub(crate) const KEY_NEXT_TAKE_ID: &[u8] = b"Mnext_take_id";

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

    /// The id the next take gets.
    pub fn peek(&self) -> TakeId {
        *self.next.lock().unwrap_or_else(|p| p.into_inner())
    }
}

fn exhausted() -> StoreError {
    StoreError::Corrupt("take ids exhausted (u32)".into())
}

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("store: {0}")]
    Sled(#[from] sled::Error),
    #[error("no store at {0} (create one with `mocapdb index`)")]
    Missing(PathBuf),
    #[error("{0}: not a mocapdb store (it has data but no schema version key)")]
    NotAStore(PathBuf),
    #[error("store schema version {found} is newer than this build supports ({supported}); upgrade mocapdb to open it")]
    Newer { found: u32, supported: u32 },
    #[error("the index was built with model {stored}, but this model is {given}: one index holds signatures of one model only; index into a new --db or use the same model")]
    ModelMismatch { stored: String, given: String },
    #[error("the index was built with {stored}, not {given}; index into a new --db to change it")]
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

pub(crate) fn sig_key(id: TakeId, level: Level) -> Vec<u8> {
    let mut k = take_key(SIG, id);
    k.extend_from_slice(&level.code().to_be_bytes());
    k
}

pub(crate) fn name_key(name: &str) -> Vec<u8> {
    let mut k = vec![NAME];
    k.extend_from_slice(name.as_bytes());
    k
}

pub(crate) fn gram_prefix(level: Level, gram: &[u32]) -> Vec<u8> {
    let mut k = Vec::with_capacity(3 + 4 * gram.len() + 8);
    k.push(POSTING);
    k.extend_from_slice(&level.code().to_be_bytes());
    for s in gram {
        k.extend_from_slice(&s.to_be_bytes());
    }
    k
}

pub(crate) fn posting_key(level: Level, gram: &[u32], id: TakeId, pos: u32) -> Vec<u8> {
    let mut k = gram_prefix(level, gram);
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
    /// Frames blobs no take owns (removed at the next open).
    pub orphan_blobs: usize,
    /// Committed takes lacking a signature, a posting or their name entry.
    pub incomplete_takes: Vec<String>,
}

/// Sizes of the parts of a store.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct StoreStats {
    pub takes: usize,
    pub postings: usize,
    /// Total symbols over all stored signatures, per level.
    pub symbols: Vec<(String, usize)>,
    pub frames_blob_bytes: u64,
    /// Bytes of the store's files on disk.
    pub disk_bytes: u64,
}

/// A motion index in a sled database directory.
pub struct Store {
    db: sled::Db,
    model: sled::Tree,
    frames: sled::Tree,
    path: PathBuf,
    ids: IdAllocator,
}

impl Store {
    /// Opens the store at `path`, creating it if `create`; an older layout is upgraded in place,
    /// a newer one refused.
    pub fn open(path: &Path, create: bool) -> Result<Store> {
        if !create && !path.join("conf").exists() {
            return Err(StoreError::Missing(path.to_path_buf()));
        }
        let db = sled::Config::new().path(path).open()?;
        let mut store = Store {
            model: db.open_tree(MODEL_TREE)?,
            frames: db.open_tree(FRAMES_TREE)?,
            db,
            path: path.to_path_buf(),
            ids: IdAllocator::new(None, None)?,
        };
        match store.schema_version()? {
            None if store.db.is_empty() => {
                store
                    .db
                    .insert(KEY_VERSION, &SCHEMA_VERSION.to_be_bytes())?;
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
        store.ids = IdAllocator::new(stored, highest)?;
        Ok(store)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn schema_version(&self) -> Result<Option<u32>> {
        Ok(self.db.get(KEY_VERSION)?.map(|v| be_u32(&v)))
    }

    /// Binds the store to a model and an index configuration: recorded on first use, checked
    /// after. Returns the configuration in force (the stored one when `config` is `None`).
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
                // The model first; the fingerprint (written with the config) commits it.
                self.model.insert(KEY_MODEL, model_bytes)?;
                let mut b = sled::Batch::default();
                b.insert(KEY_FINGERPRINT, given.as_bytes());
                b.insert(KEY_CONFIG, encode(&c));
                b.insert(KEY_NEXT_TAKE_ID, &self.ids.peek().to_be_bytes());
                self.db.apply_batch(b)?;
                self.db.flush()?;
                Ok(c)
            }
        }
    }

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

    /// The bytes of the model file the index was built with.
    pub fn model_bytes(&self) -> Result<Option<Vec<u8>>> {
        if self.fingerprint()?.is_none() {
            return Ok(None);
        }
        Ok(self.model.get(KEY_MODEL)?.map(|v| v.to_vec()))
    }

    /// Writes a take (replacing one of the same name) in one atomic batch and flushes it:
    /// when this returns, the take is durable. `signatures` holds one signature per level of
    /// the configuration, in its order.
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
        let config = self.config()?.ok_or(StoreError::Unbound)?;
        if signatures.len() != config.levels.len() {
            return Err(StoreError::Levels {
                stored: config.levels.clone(),
                given: config.levels[..signatures.len().min(config.levels.len())].to_vec(),
            });
        }
        self.ids.allocate(|id, next| {
            if let Some(blob) = frames_blob {
                // Not visible until the batch below commits the take.
                self.frames.insert(id.to_be_bytes(), blob)?;
            }
            let mut batch = sled::Batch::default();
            let old = self.take_id(&meta.name)?;
            if let Some(old) = old {
                self.delete_parts(old, &config, &mut batch)?;
            }
            batch.insert(take_key(TAKE, id), encode(meta));
            batch.insert(name_key(&meta.name), &id.to_be_bytes());
            batch.insert(KEY_NEXT_TAKE_ID, &next.to_be_bytes());
            if let Some(info) = import {
                batch.insert(take_key(IMPORT, id), info);
            }
            for (&level, sig) in config.levels.iter().zip(signatures) {
                batch.insert(sig_key(id, level), encode(&sig.runs));
                let symbols = sig.symbols();
                for (pos, g) in grams(&symbols, config.q as usize) {
                    batch.insert(posting_key(level, g, id, pos), &[]);
                }
            }
            self.db.apply_batch(batch)?;
            if let Some(old) = old {
                self.frames.remove(old.to_be_bytes())?;
            }
            Ok(id)
        })
    }

    /// The id the next take written gets.
    pub fn next_take_id(&self) -> TakeId {
        self.ids.peek()
    }

    /// Makes every write so far durable.
    pub fn flush(&self) -> Result<()> {
        self.db.flush()?;
        Ok(())
    }

    /// Removes a take and all its parts in one batch, flushed; false if there was none.
    pub fn delete_take(&self, id: TakeId) -> Result<bool> {
        let Some(config) = self.config()? else {
            return Ok(false);
        };
        if self.take(id)?.is_none() {
            return Ok(false);
        }
        let mut batch = sled::Batch::default();
        self.delete_parts(id, &config, &mut batch)?;
        self.db.apply_batch(batch)?;
        self.frames.remove(id.to_be_bytes())?;
        self.db.flush()?;
        Ok(true)
    }

    fn delete_parts(
        &self,
        id: TakeId,
        config: &IndexConfig,
        batch: &mut sled::Batch,
    ) -> Result<()> {
        if let Some(meta) = self.take(id)? {
            if self.take_id(&meta.name)? == Some(id) {
                batch.remove(name_key(&meta.name));
            }
        }
        batch.remove(take_key(TAKE, id));
        batch.remove(take_key(IMPORT, id));
        for &level in &config.levels {
            if let Some(sig) = self.signature(id, level)? {
                let symbols = sig.symbols();
                for (pos, g) in grams(&symbols, config.q as usize) {
                    batch.remove(posting_key(level, g, id, pos));
                }
            }
            batch.remove(sig_key(id, level));
        }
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

    pub fn signature(&self, id: TakeId, level: Level) -> Result<Option<Signature>> {
        self.db
            .get(sig_key(id, level))?
            .map(|v| decode::<Vec<Run>>("signature", &v).map(|runs| Signature { runs }))
            .transpose()
    }

    pub fn get_frames_blob(&self, id: TakeId) -> Result<Option<Vec<u8>>> {
        if self.db.get(take_key(TAKE, id))?.is_none() {
            return Ok(None);
        }
        Ok(self.frames.get(id.to_be_bytes())?.map(|v| v.to_vec()))
    }

    /// The postings `(take, position)` of one n-gram at one level, in take then position order.
    pub fn postings(&self, level: Level, gram: &[u32]) -> Result<Vec<(TakeId, u32)>> {
        let prefix = gram_prefix(level, gram);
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

    /// Checks that every key belongs to a committed take and every committed take is whole.
    pub fn check(&self) -> Result<Consistency> {
        let config = self.config()?;
        let takes: HashMap<TakeId, TakeMeta> = self.takes()?.into_iter().collect();
        let mut c = Consistency {
            takes: takes.len(),
            ..Default::default()
        };
        let mut posted: HashMap<(TakeId, u16), usize> = HashMap::new();
        for kv in self.db.iter() {
            let (k, v) = kv?;
            let owner = match k.first() {
                Some(&SIG) | Some(&IMPORT) => Some(be_u32(&k[1..])),
                Some(&NAME) => Some(be_u32(&v)),
                Some(&POSTING) => {
                    c.postings += 1;
                    let id = be_u32(&k[k.len() - 8..]);
                    let level = u16::from_be_bytes([k[1], k[2]]);
                    *posted.entry((id, level)).or_default() += 1;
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
            if !takes.contains_key(&be_u32(&k)) {
                c.orphan_blobs += 1;
            }
        }
        let Some(config) = config else {
            return Ok(c);
        };
        let mut ids: Vec<&TakeId> = takes.keys().collect();
        ids.sort();
        for &id in ids {
            let meta = &takes[&id];
            let mut whole = self.take_id(&meta.name)? == Some(id);
            for &level in &config.levels {
                match self.signature(id, level)? {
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
        let mut symbols: Vec<(String, usize)> = config
            .levels
            .iter()
            .map(|l| (l.to_string(), 0usize))
            .collect();
        for (id, _) in &takes {
            for (i, &level) in config.levels.iter().enumerate() {
                symbols[i].1 += self.signature(*id, level)?.map_or(0, |s| s.len());
            }
        }
        let postings = self.db.scan_prefix([POSTING]).count();
        let mut frames_blob_bytes = 0;
        for kv in self.frames.iter() {
            frames_blob_bytes += kv?.1.len() as u64;
        }
        Ok(StoreStats {
            takes: takes.len(),
            postings,
            symbols,
            frames_blob_bytes,
            disk_bytes: dir_size(&self.path),
        })
    }

    /// Removes frames blobs that no committed take owns (left by a crash mid-write).
    fn sweep_orphan_blobs(&self) -> Result<()> {
        let mut orphans = Vec::new();
        for kv in self.frames.iter() {
            let (k, _) = kv?;
            if self.db.get(take_key(TAKE, be_u32(&k)))?.is_none() {
                orphans.push(k);
            }
        }
        if !orphans.is_empty() {
            for k in orphans {
                self.frames.remove(k)?;
            }
            self.db.flush()?;
        }
        Ok(())
    }

    /// Ids of all takes with a signature at `level`, with the signatures; for a full scan.
    pub fn all_signatures(&self, level: Level) -> Result<Vec<(TakeId, Signature)>> {
        let ids: HashSet<TakeId> = self.takes()?.into_iter().map(|(id, _)| id).collect();
        let mut out = Vec::new();
        for kv in self.db.scan_prefix([SIG]) {
            let (k, v) = kv?;
            let id = be_u32(&k[1..]);
            let code = u16::from_be_bytes([k[5], k[6]]);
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
