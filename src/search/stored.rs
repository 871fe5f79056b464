//! Posting lists read from the store, kept for the searches after (issue 28, third pass).
//!
//! Before [`Index::preload`] (or without it: a one-off `mocapdb search`) a search read each of
//! its grams' lists from sled, one key per posting: at 25M frames a long query's common grams
//! hold 400,000-630,000 postings, 25-330 ms of sled iteration each time (`PageCache::get`,
//! `Iter::next`, key comparisons) for lists that the next query reads again. The lists read
//! are now kept, up to [`MAX_POSTINGS`] postings (8 bytes each: 64 MiB; a 25M-frame archive
//! holds 4.3M postings at every level, 34 MB), and dropped whole when full. Any write through
//! the index (an upload, a delete) drops them all and moves the version on, and a list read
//! from the store is kept only if no write came between the read and the keeping, so a kept
//! list is never older than the store.

use super::{Index, Result};
use crate::store::TakeId;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Postings kept at most (8 bytes each in memory).
pub const MAX_POSTINGS: usize = 8 << 20;

/// One gram's sorted `(take, position)` postings at one level.
pub(super) type StoredList = Arc<Vec<(TakeId, u32)>>;

/// The kept lists by `(level index, gram)`, their postings, and the write version.
#[derive(Default)]
pub(super) struct StoredLists {
    inner: Mutex<Kept>,
}

#[derive(Default)]
struct Kept {
    version: u64,
    postings: usize,
    lists: HashMap<(usize, Vec<u32>), StoredList>,
}

impl StoredLists {
    /// A write went to the store: nothing kept before it is kept after.
    pub(super) fn changed(&self) {
        let mut k = self.inner.lock().expect("stored lists");
        k.version += 1;
        k.lists.clear();
        k.postings = 0;
    }

    /// The postings kept.
    #[cfg(test)]
    pub(super) fn postings(&self) -> usize {
        self.inner.lock().expect("stored lists").postings
    }
}

impl Index {
    /// The posting lists of `grams` at level `li`: those kept, the others read from the store
    /// (and kept, when no write came meanwhile and there is room).
    pub(super) fn stored_lists<'g>(
        &self,
        li: usize,
        grams: impl IntoIterator<Item = &'g [u32]>,
    ) -> Result<HashMap<&'g [u32], StoredList>> {
        let level = self.config.levels[li];
        let mut out = HashMap::new();
        let mut missing = Vec::new();
        let version = {
            let k = self.stored.inner.lock().expect("stored lists");
            for g in grams {
                match k.lists.get(&(li, g.to_vec())) {
                    Some(l) => drop(out.insert(g, l.clone())),
                    None => missing.push(g),
                }
            }
            k.version
        };
        let mut read = Vec::with_capacity(missing.len());
        for g in missing {
            let list = self.store.postings_in(self.generation, level, g)?;
            read.push((g, Arc::new(list)));
        }
        let mut k = self.stored.inner.lock().expect("stored lists");
        for (g, list) in read {
            if k.version == version && !self.exhaustive() {
                if k.postings + list.len() > MAX_POSTINGS {
                    k.lists.clear();
                    k.postings = 0;
                }
                k.postings += list.len();
                k.lists.insert((li, g.to_vec()), list.clone());
            }
            out.insert(g, list);
        }
        Ok(out)
    }
}
