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
