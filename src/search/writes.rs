//! The index's own write rules beside [`Index::put_prepared`]: a delete that updates the
//! in-memory state with the store, the name an unnamed take is given, and the window lists'
//! upkeep: built by a load, retrained on a thread of their own when the writes make it due
//! (issue 28: at 25M frames the write that made it due waited 20-40 s for it).

use super::ann::{AnnConfig, Held, WindowAnn};
use super::{Index, SearchError};
use crate::store::TakeId;
use std::sync::RwLock;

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

/// Threads a background retrain of the window lists uses: half the cores (at least one), so
/// searches and writes keep the others while it runs (at 25M frames it takes 20-40 s of both
/// cores of a 2-core machine; on one core about twice that, in the background).
pub(super) fn retrain_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| (n.get() / 2).max(1))
}

/// Runs `run` on a rayon pool of [`retrain_threads`] of its own, so the window lists' k-means
/// leaves the other cores to searches, estimates and writes (no pool to be had: on the global
/// one).
pub(super) fn on_retrain_pool<T: Send>(run: impl FnOnce() -> T + Send) -> T {
    match rayon::ThreadPoolBuilder::new()
        .num_threads(retrain_threads())
        .thread_name(|i| format!("ann-retrain-{i}"))
        .build()
    {
        Ok(pool) => pool.install(run),
        Err(_) => run(),
    }
}

/// Window lists built over a snapshot of `held`, then installed in `ann` caught up, under
/// `held`'s lock (which every write takes before changing `ann`), with the takes added and
/// removed since the snapshot: each take held then is in them once, no other. `pause` runs
/// between the build and the install.
fn retrain(
    held: &RwLock<Held>,
    ann: &RwLock<Option<WindowAnn>>,
    cfg: AnnConfig,
    pause: impl FnOnce(),
) {
    let snapshot = held.read().expect("descriptors").clone();
    let mut built = WindowAnn::build(&snapshot, cfg);
    pause();
    let now = held.read().expect("descriptors");
    built.catch_up(&snapshot, &now);
    *ann.write().expect("ann") = Some(built);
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
        let _one = self.ann_build.lock().unwrap_or_else(|p| p.into_inner());
        retrain(&self.descriptors, &self.ann, self.ann_config, || ());
    }

    /// After a write: trains the window lists again when due ([`super::ann::WindowAnn::due`]:
    /// a length reached the threshold or grew 4-fold) on a thread of its own (20-40 s at 25M
    /// frames; the write that made them due returns at once), one retrain at a time: while
    /// one runs, writes go into the lists being used and searches read them, and the retrain
    /// installs its lists brought up to the takes held at its install.
    pub(super) fn maintain_ann(&self) {
        let due = (self.ann.read().expect("ann").as_ref()).is_some_and(|a| a.due());
        if !due {
            return;
        }
        let mut running = self.ann_retrain.lock().unwrap_or_else(|p| p.into_inner());
        if running.as_ref().is_some_and(|h| !h.is_finished()) {
            return;
        }
        let (held, ann, build) = (
            self.descriptors.clone(),
            self.ann.clone(),
            self.ann_build.clone(),
        );
        let cfg = self.ann_config;
        let pause = (self.ann_pause.lock().unwrap_or_else(|p| p.into_inner())).take();
        let spawned = std::thread::Builder::new()
            .name("ann-retrain".into())
            .spawn(move || {
                let _one = build.lock().unwrap_or_else(|p| p.into_inner());
                on_retrain_pool(move || {
                    retrain(&held, &ann, cfg, move || pause.map_or((), |f| f()))
                });
            });
        // No thread to be had: the lists there are stay, the next write tries again.
        *running = spawned.ok();
    }

    /// Waits for a background retrain of the window lists, if one runs (tests, benchmarks).
    pub fn wait_window_lists(&self) {
        let h = (self.ann_retrain.lock().unwrap_or_else(|p| p.into_inner())).take();
        if let Some(h) = h {
            let _ = h.join();
        }
    }

    /// Whether a background retrain of the window lists is running.
    pub fn retraining_window_lists(&self) -> bool {
        let running = self.ann_retrain.lock().unwrap_or_else(|p| p.into_inner());
        running.as_ref().is_some_and(|h| !h.is_finished())
    }

    /// Runs `f` in the next background retrain between its build and its install (tests).
    #[cfg(test)]
    pub(super) fn pause_next_retrain(&self, f: impl FnOnce() + Send + 'static) {
        *self.ann_pause.lock().expect("ann pause") = Some(Box::new(f));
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

#[cfg(test)]
mod tests {
    /// The lists' builds (a retrain, a background load's) run on half the cores, not on the
    /// global pool the requests use.
    #[test]
    fn window_list_builds_run_on_a_pool_of_half_the_cores() {
        let threads = super::on_retrain_pool(rayon::current_num_threads);
        assert_eq!(threads, super::retrain_threads());
        let name = super::on_retrain_pool(|| std::thread::current().name().map(String::from));
        assert!(name.is_some_and(|n| n.starts_with("ann-retrain-")));
    }
}
