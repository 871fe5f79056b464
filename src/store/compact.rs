//! Compaction: the store copied into a fresh sled database that takes its place, so that the
//! space of swept generations, deleted takes and sled's stale node images comes back.
//!
//! Why a copy: sled 0.34 writes a large value into a new image of its whole leaf node (a file
//! under `blobs/`) and deletes the old image only when the log segment that recorded the
//! replacement is retired; a process that ends first (every `mocapdb retrain`, every restart)
//! leaves those images behind for good, and nothing in sled's API finds them again. A fresh
//! database holds only what is live. The copy is checked (sled's CRC32 of every tree's keys and
//! values, equal in both) before it replaces the store.
//!
//! The swap is two renames, made safe against a crash by [`recover`] (run by every
//! [`Store::open`]): the copy is built in `<store>.compacting`; the store is renamed to
//! `<store>.precompact`, the copy to `<store>`, then the old one is removed. A crash during the
//! copy leaves `.compacting` (removed at the next open), one between the renames leaves only
//! `.precompact` (renamed back), one after leaves both (the old one removed). Either way the
//! store that opens is whole: the old one or the checked copy.
//!
//! Cost: the store is locked (the service stopped) while it runs; it reads every value once and
//! writes the live ones once, and needs free space for the copy (about the store's live bytes;
//! refused before it starts when the disk has less than the store's size free).

use super::{dir_size, Result, Store, StoreError};
use std::path::{Path, PathBuf};

/// What a compaction did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Compacted {
    /// The store folder's bytes before.
    pub before_bytes: u64,
    /// The store folder's bytes after.
    pub after_bytes: u64,
    /// Keys copied, every tree.
    pub keys: u64,
    /// Wall time, seconds.
    pub seconds: f64,
}

/// `path` with `suffix` appended to its last component.
fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

/// Finishes or undoes a compaction a crash cut short (see the module docs).
pub fn recover(path: &Path) -> Result<()> {
    let io = |e: std::io::Error| StoreError::Sled(sled::Error::Io(e));
    let old = sibling(path, ".precompact");
    let copy = sibling(path, ".compacting");
    if old.exists() {
        if path.exists() {
            tracing::warn!(store = %path.display(), "removing the store a compaction replaced");
            std::fs::remove_dir_all(&old).map_err(io)?;
        } else {
            tracing::warn!(store = %path.display(), "a compaction stopped between its renames: the store as it was before is restored");
            std::fs::rename(&old, path).map_err(io)?;
        }
    }
    if copy.exists() {
        tracing::warn!(store = %path.display(), "removing a compaction's unfinished copy");
        std::fs::remove_dir_all(&copy).map_err(io)?;
    }
    Ok(())
}

/// Compacts the store at `path` (which no process may hold open): copies every tree into a
/// fresh database, checks the copy, and swaps it in (see the module docs).
pub fn compact(path: &Path) -> Result<Compacted> {
    let io = |e: std::io::Error| StoreError::Sled(sled::Error::Io(e));
    let start = std::time::Instant::now();
    let store = Store::open(path, false)?;
    let before = dir_size(path);
    let free = store.space.free_bytes(path).unwrap_or(u64::MAX);
    let floor = store.space.min_free_bytes();
    if free < before.saturating_add(floor) {
        return Err(StoreError::Full {
            free_bytes: free,
            needed_bytes: before,
            min_free_bytes: floor,
        });
    }
    let copy = sibling(path, ".compacting");
    let keys = {
        let fresh = sled::Config::new().path(&copy).open()?;
        let keys = copy_trees(&store.db, &fresh)?;
        fresh.flush()?;
        let (a, b) = (store.db.checksum()?, fresh.checksum()?);
        if a != b {
            drop(fresh);
            let _ = std::fs::remove_dir_all(&copy);
            return Err(StoreError::Corrupt(format!(
                "the compacted copy's checksum {b:08x} is not the store's {a:08x}: the store is left as it was"
            )));
        }
        keys
    };
    drop(store);
    sync_tree(&copy).map_err(io)?;
    let old = sibling(path, ".precompact");
    std::fs::rename(path, &old).map_err(io)?;
    std::fs::rename(&copy, path).map_err(io)?;
    if let Some(parent) = path.parent() {
        if let Ok(d) = std::fs::File::open(parent) {
            let _ = d.sync_all();
        }
    }
    std::fs::remove_dir_all(&old).map_err(io)?;
    Ok(Compacted {
        before_bytes: before,
        after_bytes: dir_size(path),
        keys,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// Every tree of `from` into `to`, in batches of at most 16 MiB; returns the keys copied.
fn copy_trees(from: &sled::Db, to: &sled::Db) -> Result<u64> {
    // Every tree made, the empty ones too: sled's checksum hashes the trees' names.
    for name in from.tree_names() {
        to.open_tree(name)?;
    }
    let mut load = Loader::new(to);
    walk_trees(from, |tree, k, v| load.insert(tree, k, v))?;
    load.finish()
}

/// Visits every key and value of every tree of `db`, tree by tree (the default one first),
/// each tree in key order: the one walk over a whole database (compaction, backup).
pub(super) fn walk_trees(
    db: &sled::Db,
    mut visit: impl FnMut(&[u8], sled::IVec, sled::IVec) -> Result<()>,
) -> Result<()> {
    for name in db.tree_names() {
        for kv in db.open_tree(&name)?.iter() {
            let (k, v) = kv?;
            visit(&name, k, v)?;
        }
    }
    Ok(())
}

/// Writes keys into the trees of a database in batches of at most 16 MiB (compaction's copy,
/// a restore's load).
pub(super) struct Loader<'a> {
    to: &'a sled::Db,
    tree: Option<(Vec<u8>, sled::Tree)>,
    batch: sled::Batch,
    bytes: usize,
    keys: u64,
}

impl<'a> Loader<'a> {
    pub(super) fn new(to: &'a sled::Db) -> Loader<'a> {
        Loader {
            to,
            tree: None,
            batch: sled::Batch::default(),
            bytes: 0,
            keys: 0,
        }
    }

    /// Inserts `k -> v` into the tree named `tree` (made when missing).
    pub(super) fn insert(
        &mut self,
        tree: &[u8],
        k: impl Into<sled::IVec>,
        v: impl Into<sled::IVec>,
    ) -> Result<()> {
        if self.tree.as_ref().is_none_or(|(n, _)| n != tree) {
            self.apply()?;
            self.tree = Some((tree.to_vec(), self.to.open_tree(tree)?));
        }
        let (k, v) = (k.into(), v.into());
        self.bytes += k.len() + v.len();
        self.batch.insert(k, v);
        self.keys += 1;
        if self.bytes >= 16 << 20 {
            self.apply()?;
        }
        Ok(())
    }

    fn apply(&mut self) -> Result<()> {
        if let Some((_, t)) = &self.tree {
            t.apply_batch(std::mem::take(&mut self.batch))?;
        }
        self.bytes = 0;
        Ok(())
    }

    /// Applies what is left; returns the keys inserted.
    pub(super) fn finish(mut self) -> Result<u64> {
        self.apply()?;
        Ok(self.keys)
    }
}

/// fsyncs every file under `dir`, and the folders.
fn sync_tree(dir: &Path) -> std::io::Result<()> {
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        if e.file_type()?.is_dir() {
            sync_tree(&e.path())?;
        } else {
            std::fs::File::open(e.path())?.sync_all()?;
        }
    }
    std::fs::File::open(dir)?.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_interrupted_swap_is_undone_or_finished_at_the_next_open() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("store");
        {
            let s = Store::open(&path, true).unwrap();
            s.db.insert(b"x", b"1").unwrap();
            s.flush().unwrap();
        }
        // Stopped between the renames: only `.precompact` is left; it comes back.
        std::fs::rename(&path, sibling(&path, ".precompact")).unwrap();
        std::fs::create_dir_all(sibling(&path, ".compacting")).unwrap();
        let s = Store::open(&path, false).unwrap();
        assert_eq!(s.db.get(b"x").unwrap().as_deref(), Some(&b"1"[..]));
        assert!(!sibling(&path, ".compacting").exists());
        drop(s);
        // Stopped after the swap: the old copy is removed.
        std::fs::create_dir_all(sibling(&path, ".precompact")).unwrap();
        let s = Store::open(&path, false).unwrap();
        assert!(!sibling(&path, ".precompact").exists());
        drop(s);
        let c = compact(&path).unwrap();
        assert!(c.keys >= 2, "{c:?}");
        let s = Store::open(&path, false).unwrap();
        assert_eq!(s.db.get(b"x").unwrap().as_deref(), Some(&b"1"[..]));
    }
}
