//! The take id allocator: dense ids, never skipped at a restart, never reused after a delete.

use super::{Result, StoreError, TakeId};

/// The next take id, in memory: loaded at open from `Mnext_take_id` (or the highest take id
/// plus one, if larger), advanced only after the batch that writes the new value commits.
#[derive(Debug)]
pub struct IdAllocator {
    next: std::sync::Mutex<TakeId>,
}

impl IdAllocator {
    /// The allocator from the stored next id and the highest take id the store holds: the larger of
    /// the stored id and one past the highest (an error if ids are exhausted).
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

    /// Raises the next id to `next` when it is lower (a store joining a shared allocator brings
    /// its own counter).
    pub fn raise(&self, next: TakeId) {
        let mut n = self.next.lock().unwrap_or_else(|p| p.into_inner());
        *n = (*n).max(next);
    }

    /// The id the next take gets.
    pub fn peek(&self) -> TakeId {
        *self.next.lock().unwrap_or_else(|p| p.into_inner())
    }
}

pub(super) fn exhausted() -> StoreError {
    StoreError::Corrupt("take ids exhausted (u32)".into())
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
    fn a_raised_allocator_never_goes_below_what_it_was() {
        let a = IdAllocator::new(Some(10), None).unwrap();
        a.raise(4);
        assert_eq!(a.peek(), 10);
        a.raise(25);
        assert_eq!(a.peek(), 25);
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
