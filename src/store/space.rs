//! Free space: a write the disk cannot hold is refused before sled sees it.
//!
//! sled 0.34 cannot resume after a failed write: the first I/O error of a write (ENOSPC from a
//! blob file or the log) is kept as its "global error" until the database is opened again, and
//! a flush waiting on a log position that will never be stable can park for good
//! (`make_stable_inner` waits on a condition variable that the failing path does not always
//! signal). So the store never lets sled run out: before each write it asks the file system
//! how much is free (`statvfs`) and refuses the write ([`StoreError::Full`], an HTTP 507) when
//! what it needs would leave less than the floor (`store.min_free_bytes`,
//! [`DEFAULT_MIN_FREE_BYTES`]). What a write needs is its bytes times [`WRITE_FACTOR`]: sled
//! writes a value into a new image of the whole leaf node that holds it (up to 16 values: the
//! takes stored just before it, of like size), and frees the old image only later. Measured on a
//! 40 MiB tmpfs (BENCHMARKS.md, "Operations (issue 27)"): uploads of a 215 KB C3D took ~210 KB
//! of disk each, and every ninth one ~3.1 MB, when sled rewrote a node. Nothing was written, so
//! once space is freed the next write goes through, with no restart. Deletes are not checked
//! (they free space; the floor leaves room for their log records).
//!
//! A start on a disk under the floor opens the store and serves reads, writes refused. sled
//! itself writes when it opens a store (its log's next segment, [`OPEN_BYTES`]), so on a disk
//! too full for that the open fails: [`opening_error`] makes that a [`StoreError::NoSpaceToOpen`]
//! naming the folder and the free bytes, and `serve` exits with it (status 1).
//!
//! Should sled fail a write all the same (another process filled the disk between the check
//! and the write), the store records it ([`Space::broken`]) and refuses every later write at
//! once ([`StoreError::Unwritable`]), rather than letting writers queue behind a flush that
//! never returns; reads go on (sled's reads do not look at its global error); a restart, once
//! space is freed, clears it.

use super::{Result, StoreError};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// The free space a write must leave by default: 64 MiB (room for deletes, sled's snapshot and
/// the rewrite of a node holding large values).
pub const DEFAULT_MIN_FREE_BYTES: u64 = 64 << 20;

/// How many times a write's bytes it needs free: sled writes a value into a new image of its
/// leaf node, which holds up to 16 values (the value and 16 like it), and frees the old image
/// only later.
pub const WRITE_FACTOR: u64 = 17;

/// [`WRITE_FACTOR`] of a model file: its tree's node holds at most the served, previous and
/// building generations' models, and the new image is written before the old is freed.
pub const MODEL_WRITE_FACTOR: u64 = 4;

/// What sled may write when it opens a store: its log's next segment (sled 0.34's default
/// segment size, 512 KiB). Measured on a tmpfs: a store whose log was 3 KB could not be opened
/// with 192 KiB free (ENOSPC) and could with 256 KiB, after which its log was 512 KiB and it
/// opened again with 0 bytes free.
pub const OPEN_BYTES: u64 = 512 << 10;

/// sled's error opening the store at `path`, or, when it ran out of space (ENOSPC, EDQUOT),
/// [`StoreError::NoSpaceToOpen`] naming the folder and the bytes free on its disk.
pub fn opening_error(path: &Path, e: sled::Error) -> StoreError {
    let sled::Error::Io(io) = &e else {
        return e.into();
    };
    if !matches!(io.raw_os_error(), Some(28 | 122)) {
        return e.into();
    }
    // The nearest folder that exists (a store not created yet has none of its own).
    let free = path
        .ancestors()
        .find(|p| p.exists())
        .and_then(|p| statvfs_free(p).ok());
    StoreError::NoSpaceToOpen {
        path: path.to_path_buf(),
        free_bytes: free,
    }
}

/// The floor stores opened from now on start with (`store.min_free_bytes`).
static MIN_FREE_BYTES: AtomicU64 = AtomicU64::new(DEFAULT_MIN_FREE_BYTES);

/// Sets the floor of the stores opened from now on (the service's `store.min_free_bytes`).
pub fn set_default_min_free_bytes(bytes: u64) {
    MIN_FREE_BYTES.store(bytes, Ordering::Relaxed);
}

/// How a store learns the free bytes of its file system: `statvfs` unless replaced
/// ([`Space::set_probe`]: a test's simulated disk).
pub type Probe = dyn Fn(&Path) -> std::io::Result<u64> + Send + Sync;

/// One store's free-space state, shared by its clones.
pub struct Space {
    min_free_bytes: AtomicU64,
    probe: Mutex<Option<Box<Probe>>>,
    broken: Mutex<Option<String>>,
}

impl Default for Space {
    fn default() -> Self {
        Space {
            min_free_bytes: AtomicU64::new(MIN_FREE_BYTES.load(Ordering::Relaxed)),
            probe: Mutex::new(None),
            broken: Mutex::new(None),
        }
    }
}

/// Whether a store takes writes, and the figures behind it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Writability {
    /// Writes are accepted (the free space is above the floor and sled has failed none).
    pub writable: bool,
    /// Bytes free on the store's file system (`None` where it cannot be read).
    pub free_bytes: Option<u64>,
    /// The floor a write must leave free (`store.min_free_bytes`).
    pub min_free_bytes: u64,
    /// Why writes are refused, when they are.
    pub reason: Option<String>,
}

impl Space {
    /// Bytes free on the file system holding `path`.
    pub fn free_bytes(&self, path: &Path) -> std::io::Result<u64> {
        match &*self.probe.lock().unwrap_or_else(|p| p.into_inner()) {
            Some(probe) => probe(path),
            None => statvfs_free(path),
        }
    }

    /// Replaces how free space is read (a test's simulated disk; `None`: `statvfs` again).
    pub fn set_probe(&self, probe: Option<Box<Probe>>) {
        *self.probe.lock().unwrap_or_else(|p| p.into_inner()) = probe;
    }

    /// The floor a write must leave free.
    pub fn min_free_bytes(&self) -> u64 {
        self.min_free_bytes.load(Ordering::Relaxed)
    }

    /// Sets this store's floor.
    pub fn set_min_free_bytes(&self, bytes: u64) {
        self.min_free_bytes.store(bytes, Ordering::Relaxed);
    }

    /// Why sled can take no more writes in this process, if it failed one.
    pub fn broken(&self) -> Option<String> {
        self.broken
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Refuses any write once sled has failed one (a delete, which frees space, needs no more).
    pub fn working(&self) -> Result<()> {
        match self.broken() {
            Some(reason) => Err(StoreError::Unwritable(reason)),
            None => Ok(()),
        }
    }

    /// Refuses a write of about `bytes` that would leave less than the floor free, or any write
    /// once sled has failed one. A file system whose free space cannot be read is not refused.
    pub fn check(&self, path: &Path, bytes: u64) -> Result<()> {
        self.check_times(path, bytes, WRITE_FACTOR)
    }

    /// [`Space::check`] of a write needing `factor` times its bytes (a model file: its tree
    /// holds the served, previous and building generations' models, [`MODEL_WRITE_FACTOR`]).
    pub fn check_times(&self, path: &Path, bytes: u64, factor: u64) -> Result<()> {
        self.working()?;
        let Ok(free) = self.free_bytes(path) else {
            return Ok(());
        };
        let needed = bytes.saturating_mul(factor);
        let floor = self.min_free_bytes();
        if free < needed.saturating_add(floor) {
            return Err(StoreError::Full {
                free_bytes: free,
                needed_bytes: needed,
                min_free_bytes: floor,
            });
        }
        Ok(())
    }

    /// `r`, remembering a failure of sled's I/O: from then on every write is refused
    /// ([`StoreError::Unwritable`]); an ENOSPC or EDQUOT is reported as that, the rest as
    /// they were.
    pub fn note<T>(&self, r: Result<T>) -> Result<T> {
        let Err(StoreError::Sled(sled::Error::Io(e))) = &r else {
            return r;
        };
        let reason = format!(
            "sled failed a write ({e}); it cannot take writes again in this process: free \
             space, then restart the service (reads go on meanwhile)"
        );
        tracing::error!(error = %e, "store write failed: writes are refused until a restart");
        let full = matches!(e.raw_os_error(), Some(28 | 122));
        *self.broken.lock().unwrap_or_else(|p| p.into_inner()) = Some(reason.clone());
        if full {
            return Err(StoreError::Unwritable(reason));
        }
        r
    }

    /// Whether writes are accepted now, with the free space and the floor.
    pub fn writability(&self, path: &Path, bytes: u64) -> Writability {
        let free = self.free_bytes(path).ok();
        let reason = match self.check(path, bytes) {
            Ok(()) => None,
            Err(e) => Some(e.to_string()),
        };
        Writability {
            writable: reason.is_none(),
            free_bytes: free,
            min_free_bytes: self.min_free_bytes(),
            reason,
        }
    }
}

/// Bytes available to an unprivileged writer on the file system holding `path` (`f_bavail` ×
/// `f_frsize`).
#[cfg(unix)]
#[allow(clippy::unnecessary_cast)] // the field types differ between platforms
fn statvfs_free(path: &Path) -> std::io::Result<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes())
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a valid NUL-terminated path and `s` a valid out-pointer.
    let rc = unsafe { libc::statvfs(c.as_ptr(), &mut s) };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok((s.f_bavail as u64).saturating_mul(s.f_frsize as u64))
}

#[cfg(not(unix))]
fn statvfs_free(_path: &Path) -> std::io::Result<u64> {
    Err(std::io::Error::new(
        std::io::ErrorKind::Unsupported,
        "free space is read on Unix only",
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_write_leaving_less_than_the_floor_is_refused_with_the_figures() {
        let space = Space::default();
        space.set_min_free_bytes(1000);
        let free = std::sync::Arc::new(AtomicU64::new(5000));
        let f = free.clone();
        space.set_probe(Some(Box::new(move |_| Ok(f.load(Ordering::SeqCst)))));
        let p = Path::new(".");
        assert!(space.check(p, 235).is_ok(), "17 x 235 + 1000 <= 5000");
        match space.check(p, 236) {
            Err(StoreError::Full {
                free_bytes,
                needed_bytes,
                min_free_bytes,
            }) => assert_eq!(
                (free_bytes, needed_bytes, min_free_bytes),
                (5000, 4012, 1000)
            ),
            other => panic!("{other:?}"),
        }
        assert!(space.writability(p, 0).writable, "a write of nothing fits");
        free.store(999, Ordering::SeqCst);
        assert!(!space.writability(p, 0).writable, "under the floor");
        free.store(10_000, Ordering::SeqCst);
        assert!(space.check(p, 236).is_ok(), "space freed: accepted again");
        // A failure of sled's I/O refuses every later write, whatever is free.
        let enospc = std::io::Error::from_raw_os_error(28);
        let r: Result<()> = Err(StoreError::Sled(sled::Error::Io(enospc)));
        assert!(matches!(space.note(r), Err(StoreError::Unwritable(_))));
        assert!(matches!(space.check(p, 1), Err(StoreError::Unwritable(_))));
        assert!(!space.writability(p, 0).writable);
    }

    #[test]
    fn a_full_disk_at_open_names_the_folder_and_the_free_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path().join("not-yet").join("store");
        let enospc = sled::Error::Io(std::io::Error::from_raw_os_error(28));
        let e = opening_error(&store, enospc);
        let text = e.to_string();
        assert!(
            matches!(
                e,
                StoreError::NoSpaceToOpen {
                    free_bytes: Some(_),
                    ..
                }
            ),
            "the free space of the nearest existing folder is read: {e:?}"
        );
        assert!(
            text.contains(&store.display().to_string()) && text.contains("bytes free"),
            "{text}"
        );
        // Other failures are sled's, as they were.
        let other = sled::Error::Io(std::io::Error::from_raw_os_error(13));
        assert!(matches!(opening_error(&store, other), StoreError::Sled(_)));
    }

    #[cfg(unix)]
    #[test]
    fn statvfs_reads_the_free_space_of_a_real_folder() {
        let free = statvfs_free(Path::new(env!("CARGO_MANIFEST_DIR"))).unwrap();
        assert!(free > 0);
        assert!(statvfs_free(Path::new("/no/such/folder/anywhere")).is_err());
    }
}
