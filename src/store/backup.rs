//! Online backup and restore of a service's stores: [`write`] streams one archive of every
//! body's store while the service runs, [`verify`] checks an archive without a store, and
//! [`restore`] builds the stores again from it.
//!
//! **What is archived.** Each store's trees, key for key, exported by the one walk over a whole
//! database that compaction uses (`compact::walk_trees`): take records, names, import
//! decisions, attributes and tags, calibrations, the generation records and the served and
//! previous generations' parts and model files, the compressed frames, the originals, and the
//! store's metadata (schema version, fingerprint, generations, the id counter). Beside them the
//! files of a body's folder (`body.json`, `model.bin`). A tree's keys go into entries of about
//! [`CHUNK_BYTES`] (`stores/<i>/trees/<tree>/<n>.kv`: records of a u32 key length, the key, a
//! u64 value length, the value, big-endian); a value larger than that is an entry of its own,
//! streamed from sled's copy without another. The manifest (`archive`) lists every entry with
//! its SHA-256 and says, per store, its body, folder, schema version, generations, fingerprint
//! and takes.
//!
//! **Consistent means**: every take acknowledged before the backup began, and not deleted
//! while it ran, is in the archive whole, and nothing of a take is there without the rest.
//! sled 0.34 has no snapshot, so the walk reads live trees and the backup makes its cut
//! itself: at its start it reads the next take id (`N`, one space across the bodies) and each
//! store's served and previous generations, and leaves out every key of a take `>= N` (a take
//! uploaded meanwhile) and of any other generation (one a retrain is building). A generation
//! switch would change which generations those are, so a switch waits while a backup of its
//! store runs ([`Store::exclude_backups`], taken by the service's retrain and rollback jobs
//! before they hold uploads back); a backup that finds the generations changed all the same
//! fails rather than end with a mixed archive. What may still change under the walk is a take
//! `< N` being deleted (or replaced by an upload of its name) or its tags edited: the backup
//! lists at its end the takes whose record it archived that are gone by then
//! (`deleted_during`), and a restore removes every key of those and of any take whose record it
//! lacks, and rebuilds the name, tag and idempotency-key indexes from the take records and
//! attributes, so a take is restored whole or not at all, with tags as they were at some
//! moment of the backup. A store restored is then checked (`Store::check`: no orphan key or
//! blob, every take whole in its served generation) before it is kept.
//!
//! **Memory** of a backup: one chunk buffer ([`CHUNK_BYTES`], 4 MiB), the archive writer's
//! 64 KiB copy buffer, sled's copy of the value being read (the largest is an original or a
//! compressed take, bounded by the upload limit), and 4 bytes per archived take (the ids
//! checked at the end); the HTTP side adds its channel (`http::backup`). A restore holds one
//! record and a batch of at most 16 MiB.
//!
//! **A restore is all or nothing, across a crash.** The stores are built and checked in
//! `<target>.restoring`, which then gets a [`RESTORED`] mark (written and synced) before
//! anything moves; the moves are two renames (the other bodies' folder, then the first body's
//! store). A crash before the mark leaves a build that [`recover`] removes; one after it leaves
//! a restore that [`recover`] finishes, whichever rename it stopped at. [`recover`] runs in every
//! [`Store::open`] of the target and at the start of every restore, so no service ever opens
//! the other bodies of a restore without its first store, or the reverse.

use super::archive::{self, ArchiveError, Entry};
use super::compact::{walk_trees, Loader};
use super::keys::*;
use super::{Generation, Result, Store, StoreError, TakeId, TakeMeta, SCHEMA_VERSION};
use std::collections::HashSet;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// The manifest's `format`.
pub const FORMAT: &str = "mocapdb-backup";
/// The manifest's `version`: the layout of this module.
pub const FORMAT_VERSION: u32 = 1;
/// About how many bytes of records one tree entry holds.
pub const CHUNK_BYTES: usize = 4 << 20;
/// Free space a restore needs: the archive's bytes this many times (sled's files for a freshly
/// loaded database were at most 1.3 times the archive here, BENCHMARKS.md "Backup and restore"),
/// above the store's floor.
pub const RESTORE_WRITE_FACTOR: u64 = 2;

/// A store to back up: the store, where its body lives and the files of its folder.
pub struct Source {
    /// The body's store.
    pub store: Store,
    /// Its folder under `<store.path>.bodies/` (`""` for the first body, at `store.path`).
    pub dir: String,
    /// The body's name.
    pub body: String,
    /// Files of the body's folder to keep (`body.json`, `model.bin`), by path.
    pub files: Vec<PathBuf>,
}

/// One store as the manifest describes it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StoreSummary {
    /// Its folder under `<store.path>.bodies/` (`""`: the first body's, `store.path` itself).
    pub dir: String,
    /// The body's name.
    pub body: String,
    /// Its schema version.
    pub schema_version: u32,
    /// The generation served when the backup began.
    pub generation: Option<Generation>,
    /// The previous one, kept for rollback.
    pub previous_generation: Option<Generation>,
    /// The served generation's model fingerprint.
    pub fingerprint: Option<String>,
    /// Takes below this id were acknowledged before the backup began; none above is archived.
    pub takes_below: TakeId,
    /// Takes archived whole.
    pub takes: usize,
    /// Takes whose record was archived but which were deleted before the backup ended (a
    /// restore leaves them out).
    pub deleted_during: Vec<TakeId>,
    /// Keys archived, every tree.
    pub keys: u64,
    /// Files of the body's folder archived.
    pub files: Vec<String>,
}

/// The archive's manifest (`manifest.json`).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Manifest {
    /// [`FORMAT`].
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub version: u32,
    /// The build that wrote it.
    pub mocapdb_version: String,
    /// When the backup began, Unix time in seconds.
    pub created_unix_s: u64,
    /// Every store, the first body's first.
    pub stores: Vec<StoreSummary>,
    /// Every entry before the manifest, with its SHA-256.
    pub entries: Vec<Entry>,
}

impl From<ArchiveError> for StoreError {
    fn from(e: ArchiveError) -> Self {
        StoreError::Archive(e)
    }
}

fn io(e: std::io::Error) -> StoreError {
    StoreError::Archive(ArchiveError::Io(e))
}

fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// Writes the backup of `sources` (the first body's first) into `out`; returns its manifest.
/// `out` should be buffered. Generation switches of these stores wait until it returns.
pub fn write<W: Write>(sources: &[Source], out: W) -> Result<Manifest> {
    let _held: Vec<_> = sources
        .iter()
        .map(|s| s.store.backups.read().unwrap_or_else(|p| p.into_inner()))
        .collect();
    let takes_below = sources
        .iter()
        .map(|s| s.store.next_take_id())
        .max()
        .unwrap_or(0);
    let gens: Vec<_> = sources.iter().map(|s| s.store.generations()).collect();
    let created_unix_s = unix_now();
    let mut w = archive::Writer::new(out);
    let mut stores = Vec::new();
    for (i, s) in sources.iter().enumerate() {
        stores.push(export(&mut w, i, s, takes_below, gens[i])?);
    }
    let manifest = Manifest {
        format: FORMAT.into(),
        version: FORMAT_VERSION,
        mocapdb_version: env!("CARGO_PKG_VERSION").into(),
        created_unix_s,
        stores,
        entries: w.entries().to_vec(),
    };
    let bytes = serde_json::to_vec_pretty(&manifest).expect("a manifest serialises");
    w.finish(&bytes).map_err(io)?;
    Ok(manifest)
}

/// Store `i`'s files and trees into the archive (see the module docs for what is left out).
fn export<W: Write>(
    w: &mut archive::Writer<W>,
    i: usize,
    s: &Source,
    takes_below: TakeId,
    gens: super::Generations,
) -> Result<StoreSummary> {
    let store = &s.store;
    let mut files = Vec::new();
    for f in &s.files {
        let name = f
            .file_name()
            .and_then(|n| n.to_str())
            .filter(|n| safe_name(n))
            .ok_or_else(|| {
                StoreError::Corrupt(format!("{}: not a file to back up", f.display()))
            })?;
        let mut file = std::fs::File::open(f).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        w.add(&format!("stores/{i}/files/{name}"), len, &mut file)
            .map_err(io)?;
        files.push(name.to_string());
    }
    let live = |g: Generation| gens.served == Some(g) || gens.previous == Some(g);
    let default_tree = store.db.name();
    let mut chunks = Chunks::new(format!("stores/{i}/trees"));
    let mut archived = Vec::new();
    walk_trees(&store.db, |tree, k, v| {
        let keep = match tree {
            b"model" => k.len() == 4 && live(be_u32(&k)),
            b"frames" => k.len() == 8 && live(be_u32(&k)) && be_u32(&k[4..]) < takes_below,
            b"originals" => k.len() == 4 && be_u32(&k) < takes_below,
            t if t == &*default_tree => {
                &*k != KEY_BUILDING
                    && owner_of(&k, &v).is_none_or(|id| id < takes_below)
                    && generation_of(&k).is_none_or(live)
            }
            _ => true,
        };
        if !keep {
            return Ok(());
        }
        if tree == &*default_tree && k.first() == Some(&TAKE) && k.len() == 5 {
            archived.push(be_u32(&k[1..]));
        }
        chunks.push(w, tree, &k, &v)
    })?;
    chunks.flush(w)?;
    let mut deleted_during = Vec::new();
    for &id in &archived {
        if store.take(id)?.is_none() {
            deleted_during.push(id);
        }
    }
    let now = store.generations();
    if (now.served, now.previous) != (gens.served, gens.previous) {
        return Err(StoreError::Generation(
            now.served.unwrap_or(0),
            "the store switched generations while it was backed up: the backup is abandoned; take it again".into(),
        ));
    }
    Ok(StoreSummary {
        dir: s.dir.clone(),
        body: s.body.clone(),
        schema_version: store.schema_version()?.unwrap_or(SCHEMA_VERSION),
        generation: gens.served,
        previous_generation: gens.previous,
        fingerprint: match gens.served {
            Some(g) => store.generation_info(g)?.map(|gi| gi.fingerprint),
            None => None,
        },
        takes_below,
        takes: archived.len() - deleted_during.len(),
        deleted_during,
        keys: chunks.keys,
        files,
    })
}

/// A file or folder name the archive may hold: 1-64 of `A-Za-z0-9._-`, not `.` or `..`.
fn safe_name(n: &str) -> bool {
    (1..=64).contains(&n.len())
        && n != "."
        && n != ".."
        && n.bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// A tree's records gathered into entries of about [`CHUNK_BYTES`].
struct Chunks {
    dir: String,
    tree: Vec<u8>,
    buf: Vec<u8>,
    seq: u64,
    keys: u64,
}

/// A record's head: the key's length, the key, the value's length.
fn record_head(k: &[u8], v: &[u8]) -> Vec<u8> {
    let mut h = Vec::with_capacity(12 + k.len());
    h.extend_from_slice(&(k.len() as u32).to_be_bytes());
    h.extend_from_slice(k);
    h.extend_from_slice(&(v.len() as u64).to_be_bytes());
    h
}

impl Chunks {
    fn new(dir: String) -> Chunks {
        Chunks {
            dir,
            tree: Vec::new(),
            buf: Vec::new(),
            seq: 0,
            keys: 0,
        }
    }

    fn path(&mut self) -> Result<String> {
        let tree = std::str::from_utf8(&self.tree)
            .ok()
            .filter(|t| safe_name(t))
            .ok_or_else(|| {
                StoreError::Corrupt(format!("tree {:?}: a name a backup cannot hold", self.tree))
            })?;
        self.seq += 1;
        Ok(format!("{}/{tree}/{:08}.kv", self.dir, self.seq))
    }

    fn push<W: Write>(
        &mut self,
        w: &mut archive::Writer<W>,
        tree: &[u8],
        k: &[u8],
        v: &[u8],
    ) -> Result<()> {
        if tree != self.tree {
            self.flush(w)?;
            self.tree = tree.to_vec();
        }
        self.keys += 1;
        let head = record_head(k, v);
        if self.buf.len() + head.len() + v.len() > CHUNK_BYTES {
            self.flush(w)?;
        }
        if head.len() + v.len() > CHUNK_BYTES {
            let path = self.path()?;
            let size = (head.len() + v.len()) as u64;
            return w.add(&path, size, &mut (&head[..]).chain(v)).map_err(io);
        }
        self.buf.extend_from_slice(&head);
        self.buf.extend_from_slice(v);
        Ok(())
    }

    fn flush<W: Write>(&mut self, w: &mut archive::Writer<W>) -> Result<()> {
        if self.buf.is_empty() {
            return Ok(());
        }
        let path = self.path()?;
        w.add_bytes(&path, &self.buf).map_err(io)?;
        self.buf.clear();
        Ok(())
    }
}

/// What [`verify`] found: the manifest, checked, and the archive's size.
#[derive(Debug, Clone)]
pub struct Checked {
    /// The manifest.
    pub manifest: Manifest,
    /// The archive's bytes.
    pub bytes: u64,
}

/// Checks the archive at `path` without a store: every entry's SHA-256 against the manifest
/// (which must list every entry and no other), the manifest's own hash, its format, and that
/// each entry is a store's file or tree chunk a restore knows.
pub fn verify(path: &Path) -> Result<Checked> {
    let file = std::fs::File::open(path).map_err(io)?;
    let bytes = file.metadata().map_err(io)?.len();
    let v = archive::verify(std::io::BufReader::with_capacity(1 << 20, file))?;
    let bad = |what: String| StoreError::Archive(ArchiveError::Manifest(what));
    let manifest: Manifest = serde_json::from_slice(&v.manifest)
        .map_err(|e| bad(format!("manifest.json is not a mocapdb backup's: {e}")))?;
    if manifest.format != FORMAT || manifest.version > FORMAT_VERSION {
        return Err(bad(format!(
            "format {:?} version {}: this build reads {FORMAT:?} up to version {FORMAT_VERSION}",
            manifest.format, manifest.version
        )));
    }
    let mut dirs = HashSet::new();
    for (i, s) in manifest.stores.iter().enumerate() {
        if s.schema_version > SCHEMA_VERSION {
            return Err(StoreError::Newer {
                found: s.schema_version,
                supported: SCHEMA_VERSION,
            });
        }
        let ok = if i == 0 {
            s.dir.is_empty()
        } else {
            safe_name(&s.dir)
        };
        if !ok || !dirs.insert(s.dir.clone()) {
            return Err(bad(format!(
                "store {i}'s folder {:?} is not one a restore can make",
                s.dir
            )));
        }
    }
    if manifest.stores.is_empty() {
        return Err(bad("the manifest lists no store".into()));
    }
    for e in &v.entries {
        part(&e.path, manifest.stores.len())?;
    }
    Ok(Checked { manifest, bytes })
}

/// What an entry holds.
enum Part<'a> {
    /// A chunk of a tree's records.
    Tree(&'a str),
    /// A file of the body's folder.
    File(&'a str),
}

/// Store `i` and what `path` (`stores/<i>/trees/<tree>/<n>.kv`, `stores/<i>/files/<name>`) holds.
fn part(path: &str, stores: usize) -> Result<(usize, Part<'_>)> {
    let p: Vec<&str> = path.split('/').collect();
    let i = p
        .get(1)
        .and_then(|i| i.parse::<usize>().ok())
        .filter(|&i| i < stores);
    match (p.first(), i, p.get(2), p.len()) {
        (Some(&"stores"), Some(i), Some(&"trees"), 5) if safe_name(p[3]) => {
            Ok((i, Part::Tree(p[3])))
        }
        (Some(&"stores"), Some(i), Some(&"files"), 4) if safe_name(p[3]) => {
            Ok((i, Part::File(p[3])))
        }
        _ => Err(StoreError::Archive(ArchiveError::Manifest(format!(
            "entry {path} is not a store's tree or file"
        )))),
    }
}

/// What a restore built.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Restored {
    /// Each store as restored: its folder (`""`: the one at the target), body, takes,
    /// generation and fingerprint.
    pub stores: Vec<RestoredStore>,
    /// The archive's bytes.
    pub archive_bytes: u64,
    /// Wall time, seconds.
    pub seconds: f64,
}

/// One store restored, read back from it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RestoredStore {
    /// Its folder under `<target>.bodies/`, `""` for the target itself.
    pub dir: String,
    /// The body.
    pub body: String,
    /// Takes it holds.
    pub takes: usize,
    /// The generation it serves.
    pub generation: Option<Generation>,
    /// The served generation's model fingerprint.
    pub fingerprint: Option<String>,
    /// Bytes on disk.
    pub bytes: u64,
}

/// `path` with `suffix` appended to its last component.
fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

/// Refuses a folder that exists and holds anything.
fn refuse_nonempty(dir: &Path) -> Result<()> {
    let held = std::fs::read_dir(dir).is_ok_and(|mut d| d.next().is_some());
    match held {
        true => Err(StoreError::Archive(ArchiveError::Manifest(format!(
            "{} is not empty: a restore builds new stores and never writes over one (move it away, or restore elsewhere)",
            dir.display()
        )))),
        false => Ok(()),
    }
}

/// Builds the stores of the archive at `archive_path`: the first body's at `target`, the others
/// under `<target>.bodies/<folder>/store` with their folder's files. Both must be absent or
/// empty. The archive is verified first; the stores are built in `<target>.restoring` and
/// renamed into place only when every one of them has been checked, so a failed restore leaves
/// nothing but the error (an interrupted one leaves `<target>.restoring`, removed by the next).
pub fn restore(archive_path: &Path, target: &Path) -> Result<Restored> {
    let start = std::time::Instant::now();
    let bodies = sibling(target, ".bodies");
    if recover(target)? {
        return Err(StoreError::Archive(ArchiveError::Manifest(format!(
            "an earlier restore into {} was interrupted after its stores were checked, and has \
             now been finished: that restore is in place (move it away to restore again)",
            target.display()
        ))));
    }
    refuse_nonempty(target)?;
    refuse_nonempty(&bodies)?;
    let checked = verify(archive_path)?;
    let parent = match target.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).map_err(io)?;
    super::Space::default().check_times(&parent, checked.bytes, RESTORE_WRITE_FACTOR)?;
    let tmp = sibling(target, ".restoring");
    std::fs::create_dir_all(&tmp).map_err(io)?;
    let built = load(archive_path, &checked.manifest, &tmp);
    let stores = match built {
        Ok(s) => s,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    mark_restored(&tmp).map_err(io)?;
    finish(&tmp, target)?;
    Ok(Restored {
        stores,
        archive_bytes: checked.bytes,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// The file in `<target>.restoring` that says its stores are all built and checked: from then
/// on the restore is finished, never undone ([`recover`]).
pub const RESTORED: &str = "restored";

/// Writes the [`RESTORED`] mark in `tmp` and syncs it and the folder.
fn mark_restored(tmp: &Path) -> std::io::Result<()> {
    let mut f = std::fs::File::create(tmp.join(RESTORED))?;
    f.write_all(b"every store of this folder is built and checked\n")?;
    f.sync_all()?;
    std::fs::File::open(tmp)?.sync_all()
}

/// Moves a marked restore's stores from `tmp` into place: the other bodies first, the first
/// body's store last (it is what a service opens), each only if still there, so it finishes a
/// restore stopped at either rename. A destination that holds something else is an error that
/// names both folders, and nothing moves.
fn finish(tmp: &Path, target: &Path) -> Result<()> {
    let bodies = sibling(target, ".bodies");
    let (built_bodies, built_store) = (tmp.join("bodies"), tmp.join("store"));
    for (from, to) in [
        (&built_bodies, &bodies),
        (&built_store, &target.to_path_buf()),
    ] {
        if from.exists() && std::fs::read_dir(to).is_ok_and(|mut d| d.next().is_some()) {
            return Err(StoreError::Archive(ArchiveError::Manifest(format!(
                "a restore checked in {} cannot be finished: {} holds something else (move it away \
                 and open the store again)",
                tmp.display(),
                to.display()
            ))));
        }
    }
    let moved = (|| -> std::io::Result<()> {
        if built_bodies.exists() {
            let _ = std::fs::remove_dir(&bodies);
            std::fs::rename(&built_bodies, &bodies)?;
        }
        if built_store.exists() {
            let _ = std::fs::remove_dir(target);
            std::fs::rename(&built_store, target)?;
        }
        std::fs::remove_dir_all(tmp)?;
        match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => std::fs::File::open(p)?.sync_all(),
            _ => std::fs::File::open(".")?.sync_all(),
        }
    })();
    moved.map_err(io)
}

/// Finishes or removes what an interrupted restore into `target` left (`<target>.restoring`):
/// finished when it has the [`RESTORED`] mark (returns true), removed when it has not (a build
/// that stopped before its stores were checked; nothing of it was in place). Nothing to do:
/// false.
pub fn recover(target: &Path) -> Result<bool> {
    let tmp = sibling(target, ".restoring");
    if !tmp.exists() {
        return Ok(false);
    }
    if tmp.join(RESTORED).exists() {
        tracing::warn!(folder = %tmp.display(), "a restore stopped while moving its checked stores into place: finishing it");
        finish(&tmp, target)?;
        return Ok(true);
    }
    tracing::warn!(folder = %tmp.display(), "removing what an interrupted restore left");
    std::fs::remove_dir_all(&tmp).map_err(io)?;
    Ok(false)
}

/// Where store `i` of `m` is built under `tmp`.
fn store_dir(tmp: &Path, m: &Manifest, i: usize) -> PathBuf {
    match i {
        0 => tmp.join("store"),
        _ => tmp.join("bodies").join(&m.stores[i].dir).join("store"),
    }
}

/// The second pass: every entry loaded (its hash checked again), then each store mended and
/// checked.
fn load(path: &Path, m: &Manifest, tmp: &Path) -> Result<Vec<RestoredStore>> {
    let file = std::fs::File::open(path).map_err(io)?;
    let mut r = archive::Reader::new(std::io::BufReader::with_capacity(1 << 20, file));
    let mut dbs: Vec<Option<sled::Db>> = (0..m.stores.len()).map(|_| None).collect();
    let mut n = 0;
    while let Some(h) = r.next_entry()? {
        if h.path == archive::MANIFEST || h.path == archive::MANIFEST_SUM {
            r.skip(&h)?;
            continue;
        }
        let want = m
            .entries
            .get(n)
            .filter(|e| e.path == h.path)
            .ok_or_else(|| {
                StoreError::Archive(ArchiveError::Manifest(format!(
                    "{} is not where the manifest lists it",
                    h.path
                )))
            })?;
        n += 1;
        let (i, what) = part(&h.path, m.stores.len())?;
        let dir = store_dir(tmp, m, i);
        if dbs[i].is_none() {
            std::fs::create_dir_all(&dir).map_err(io)?;
            dbs[i] = Some(sled::Config::new().path(&dir).open()?);
        }
        let mut d = r.data(&h);
        match what {
            Part::Tree(tree) => load_records(dbs[i].as_ref().expect("opened"), tree, &mut d)?,
            Part::File(name) => {
                let folder = dir.parent().expect("a store folder has a parent");
                let mut f = std::fs::File::create(folder.join(name)).map_err(io)?;
                let mut buf = vec![0u8; 64 << 10];
                while d.left() > 0 {
                    let k = d.left().min(buf.len() as u64) as usize;
                    d.fill(&mut buf[..k])?;
                    f.write_all(&buf[..k]).map_err(io)?;
                }
                f.sync_all().map_err(io)?;
            }
        }
        let found = d.finish()?;
        if found != want.sha256 {
            return Err(StoreError::Archive(ArchiveError::Digest {
                path: h.path,
                expected: want.sha256.clone(),
                found,
            }));
        }
    }
    let mut out = Vec::new();
    for (i, db) in dbs.into_iter().enumerate() {
        let db = db.ok_or_else(|| {
            StoreError::Archive(ArchiveError::Manifest(format!(
                "store {i} has no trees in the archive"
            )))
        })?;
        db.flush()?;
        drop(db);
        out.push(mend(&store_dir(tmp, m, i), &m.stores[i])?);
    }
    Ok(out)
}

/// One tree entry's records into `db`'s tree `tree`.
fn load_records<R: Read>(db: &sled::Db, tree: &str, d: &mut archive::Data<'_, R>) -> Result<()> {
    let mut load = Loader::new(db);
    while d.left() > 0 {
        let mut n4 = [0u8; 4];
        d.fill(&mut n4)?;
        let mut k = vec![0u8; u32::from_be_bytes(n4) as usize];
        d.fill(&mut k)?;
        let mut n8 = [0u8; 8];
        d.fill(&mut n8)?;
        let len = u64::from_be_bytes(n8);
        if len > d.left() {
            return Err(StoreError::Archive(ArchiveError::Manifest(format!(
                "a record of tree {tree} claims {len} bytes, more than its entry holds"
            ))));
        }
        let mut v = vec![0u8; len as usize];
        d.fill(&mut v)?;
        load.insert(tree.as_bytes(), k, v)?;
    }
    load.finish()?;
    Ok(())
}

/// Opens a loaded store, removes what a take deleted during the backup left, rebuilds the
/// derived indexes, and checks it whole.
fn mend(dir: &Path, s: &StoreSummary) -> Result<RestoredStore> {
    let store = Store::open(dir, false)?;
    store.mend_restored(&s.deleted_during)?;
    store.sweep_orphan_blobs()?;
    let c = store.check()?;
    let gens = store.generations();
    let fingerprint = store.fingerprint()?;
    if c.orphan_keys > 0
        || c.orphan_blobs > 0
        || !c.incomplete_takes.is_empty()
        || c.takes != s.takes
    {
        return Err(StoreError::Corrupt(format!(
            "the restored store of body {:?} does not check: {} takes (the backup has {}), {} orphan keys, {} orphan blobs, incomplete: {:?}",
            s.body, c.takes, s.takes, c.orphan_keys, c.orphan_blobs, c.incomplete_takes
        )));
    }
    if gens.served != s.generation || fingerprint != s.fingerprint {
        return Err(StoreError::Corrupt(format!(
            "the restored store of body {:?} serves generation {:?} ({:?}); the backup says {:?} ({:?})",
            s.body, gens.served, fingerprint, s.generation, s.fingerprint
        )));
    }
    store.flush()?;
    Ok(RestoredStore {
        dir: s.dir.clone(),
        body: s.body.clone(),
        takes: c.takes,
        generation: gens.served,
        fingerprint,
        bytes: super::dir_size(dir),
    })
}

impl Store {
    /// Makes a store loaded from a backup whole: every key of a take in `deleted` or without
    /// its record removed, and the name, tag and idempotency-key indexes rebuilt from the take
    /// records and attributes (they may have been read at different moments of the backup).
    fn mend_restored(&self, deleted: &[TakeId]) -> Result<()> {
        let deleted: HashSet<TakeId> = deleted.iter().copied().collect();
        let mut kept = HashSet::new();
        for kv in self.db.scan_prefix([TAKE]) {
            let (k, _) = kv?;
            if k.len() == 5 && !deleted.contains(&be_u32(&k[1..])) {
                kept.insert(be_u32(&k[1..]));
            }
        }
        let mut batch = sled::Batch::default();
        let mut ops = 0usize;
        for kv in self.db.iter() {
            let (k, v) = kv?;
            let derived = matches!(k.first(), Some(&NAME | &TAG | &IDEMPOTENCY));
            let orphan = owner_of(&k, &v).is_some_and(|id| !kept.contains(&id));
            if derived || orphan {
                batch.remove(k);
                ops += 1;
                if ops.is_multiple_of(10_000) {
                    self.db.apply_batch(std::mem::take(&mut batch))?;
                }
            }
        }
        self.db.apply_batch(batch)?;
        let mut batch = sled::Batch::default();
        let mut ids: Vec<TakeId> = kept.into_iter().collect();
        ids.sort_unstable();
        for (n, id) in ids.into_iter().enumerate() {
            let meta: TakeMeta = match self.db.get(take_key(TAKE, id))? {
                Some(b) => decode("take record", &b)?,
                None => continue,
            };
            batch.insert(name_key(&meta.name), &id.to_be_bytes());
            if self.db.get(take_key(ATTRS, id))?.is_some() {
                self.attr_parts(id, &self.take_attrs(id)?, &mut batch);
            }
            if n % 10_000 == 9_999 {
                self.db.apply_batch(std::mem::take(&mut batch))?;
            }
        }
        self.db.apply_batch(batch)?;
        self.db.flush()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests;
