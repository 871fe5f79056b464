//! The index's own write rules beside [`Index::put_prepared`]: a delete that updates the
//! in-memory state with the store, and the name an unnamed take is given.

use super::{Index, SearchError};
use crate::store::TakeId;

impl Index {
    /// Deletes take `id` from the store (every generation) and from this index's in-memory
    /// postings, features and caches; `false` when there is no such take. Callers serialise
    /// it with their other writes (the service holds its write lock, under which it also
    /// swaps generations, so this is the index served from now on).
    pub fn delete(&self, id: TakeId) -> Result<bool, SearchError> {
        // As a write's (see [`Index::put_prepared`]): a load installing its postings sees the
        // take in the store and in memory, or in neither.
        let _gate = self.gate.read().expect("gate");
        if self.store().delete_take(id)? {
            self.forget(id);
            self.maintain_ann();
            Ok(true)
        } else {
            Ok(false)
        }
    }

    /// The name an unnamed take gets: the first free `take-<n>` from one past the next take id
    /// (ids are dense and never reused, so this is the take count when nothing was deleted),
    /// found without reading every take record. Call it under the writers' lock, with the
    /// write that uses the name.
    pub fn unnamed_take_name(&self) -> Result<String, SearchError> {
        let store = self.store();
        let mut n = store.next_take_id() as usize + 1;
        while store.take_id(&format!("take-{n}"))?.is_some() {
            n += 1;
        }
        Ok(format!("take-{n}"))
    }
}

/// The window lists ([`super::ann`]): built by a load, kept up by the writes.
impl Index {
    /// Sets how the window lists are built (before a load; for benchmarks).
    pub fn set_ann_config(&mut self, cfg: super::ann::AnnConfig) {
        self.ann_config = cfg;
    }

    /// Builds the window lists again over the takes held (what a load does; for measuring
    /// the build).
    pub fn rebuild_window_lists(&self) {
        self.rebuild_ann();
    }

    /// The window lists' counts (`None`: not built).
    pub fn ann_stats(&self) -> Option<super::ann::AnnStats> {
        self.ann.read().expect("ann").as_ref().map(|a| a.stats())
    }

    /// Builds the window lists over every take held now, then installs them brought up to
    /// the takes held then (searches meanwhile use the lists there were, or the exact scan).
    pub(super) fn rebuild_ann(&self) {
        let _one = self.ann_build.lock().expect("ann build");
        self.rebuild_ann_locked();
    }

    /// [`Index::rebuild_ann`] under `ann_build`, held by the caller.
    fn rebuild_ann_locked(&self) {
        let snapshot = self.descriptors.read().expect("descriptors").clone();
        let mut built = super::ann::WindowAnn::build(&snapshot, self.ann_config);
        let held = self.descriptors.read().expect("descriptors");
        built.catch_up(&snapshot, &held);
        *self.ann.write().expect("ann") = Some(built);
    }

    /// After a write: trains the window lists again when due ([`super::ann::WindowAnn::due`]:
    /// a length reached the threshold or grew 4-fold), in the writer (20-40 s at 25M frames,
    /// rarely); skipped while another build runs (the next write tries again).
    pub(super) fn maintain_ann(&self) {
        let due = (self.ann.read().expect("ann").as_ref()).is_some_and(|a| a.due());
        if !due {
            return;
        }
        if let Ok(_one) = self.ann_build.try_lock() {
            self.rebuild_ann_locked();
        }
    }

    /// The best window of each of the `m` takes nearest `query` by window descriptors, by the
    /// lists (as a search does) or by the exact scan (for measuring the lists' recall).
    pub fn window_nearest(
        &self,
        query: &super::refine::Features,
        m: usize,
        exact: bool,
    ) -> Vec<super::window::Near> {
        let held = self.descriptors.read().expect("descriptors");
        let by_ann = (!exact)
            .then(|| self.ann.read().expect("ann"))
            .and_then(|a| a.as_ref()?.nearest(query, &held, |_| true, m));
        by_ann.unwrap_or_else(|| {
            super::window::nearest(query, held.iter().map(|(id, d)| (*id, d.as_ref())), m)
        })
    }
}
