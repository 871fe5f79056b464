//! The generation being served: [`Served`] holds one [`Live`] (a store opened at one model
//! generation, with what the model endpoints derive from that model) and swaps it whole when a
//! retrain switches generations.
//!
//! A handler takes its [`Live`] once, at its start (`let index = state.index.get();`), and uses
//! that one throughout: a request that began before a switch answers from the old generation
//! whole (model, signatures, frames), and one that begins after it from the new.

use super::model::ModelDerived;
use crate::search::Index;
use std::ops::Deref;
use std::sync::{Arc, RwLock};

/// One generation's index and the model-derived values computed on first use.
pub struct Live {
    /// The generation's index (store, model, configuration).
    pub index: Index,
    /// Values derived from the model, computed on first use.
    pub derived: ModelDerived,
}

impl Live {
    /// `index` with nothing derived yet.
    pub fn new(index: Index) -> Live {
        Live {
            index,
            derived: ModelDerived::default(),
        }
    }
}

impl Deref for Live {
    type Target = Index;
    fn deref(&self) -> &Index {
        &self.index
    }
}

/// The [`Live`] generation, replaced whole by [`Served::swap`].
pub struct Served {
    current: RwLock<Arc<Live>>,
}

impl Served {
    /// Serving `index`'s generation.
    pub fn new(index: Index) -> Served {
        Served {
            current: RwLock::new(Arc::new(Live::new(index))),
        }
    }

    /// The generation serving now; keep it for the whole request.
    pub fn get(&self) -> Arc<Live> {
        self.current
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Serves `index` from now on; requests holding the old one finish with it.
    pub fn swap(&self, index: Index) -> Arc<Live> {
        let next = Arc::new(Live::new(index));
        let mut cur = self.current.write().unwrap_or_else(|p| p.into_inner());
        std::mem::replace(&mut *cur, next)
    }
}
