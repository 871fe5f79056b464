//! The service's model-job records ([`Store::put_job`]), in a tree of their own (`jobs`: key the
//! job id, u64 big-endian; value the record, JSON, opaque here) of the first body's store, so
//! that a restart knows which jobs finished and which one it cut short. One record a job, each
//! written in one insert and flushed: sled makes the insert atomic, so a record is the old one or
//! the new one after a crash, never half of either. The service keeps the newest
//! `http::jobs::MAX_JOBS` and removes the rest.

use super::{Result, Store};

/// The tree of job records.
pub(crate) const JOBS_TREE: &str = "jobs";

impl Store {
    /// Writes job `id`'s record (replacing the one before), flushed; refused like every write
    /// when the disk cannot hold it ([`super::StoreError::Full`]).
    pub fn put_job(&self, id: u64, record: &[u8]) -> Result<()> {
        self.room(record.len() as u64)?;
        let r = (|| -> Result<()> {
            self.db
                .open_tree(JOBS_TREE)?
                .insert(id.to_be_bytes(), record)?;
            self.db.flush()?;
            Ok(())
        })();
        self.space.note(r)
    }

    /// Every job record, by id.
    pub fn jobs(&self) -> Result<Vec<(u64, Vec<u8>)>> {
        let mut out = Vec::new();
        for kv in self.db.open_tree(JOBS_TREE)?.iter() {
            let (k, v) = kv?;
            if let Ok(id) = <[u8; 8]>::try_from(&k[..]) {
                out.push((u64::from_be_bytes(id), v.to_vec()));
            }
        }
        Ok(out)
    }

    /// Removes job `id`'s record (not flushed: the next record written flushes it).
    pub fn remove_job(&self, id: u64) -> Result<()> {
        self.db.open_tree(JOBS_TREE)?.remove(id.to_be_bytes())?;
        Ok(())
    }
}
