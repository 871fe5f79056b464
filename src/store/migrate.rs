//! Ordered, idempotent upgrade steps between store layouts; one file per version in
//! `migrations/` at the top of the repository, compiled in here.

#[path = "../../migrations/v0001_initial.rs"]
pub mod v0001_initial;
#[path = "../../migrations/v0002_take_name_index.rs"]
pub mod v0002_take_name_index;
#[path = "../../migrations/v0003_take_import_info.rs"]
pub mod v0003_take_import_info;
#[path = "../../migrations/v0004_model_generations.rs"]
pub mod v0004_model_generations;
#[path = "../../migrations/v0005_take_attrs.rs"]
pub mod v0005_take_attrs;

use super::{StoreError, SCHEMA_VERSION};

type Step = fn(&sled::Db) -> sled::Result<()>;

/// `(version it upgrades to, step)`, in order.
pub const STEPS: &[(u32, Step)] = &[
    (
        v0002_take_name_index::VERSION,
        v0002_take_name_index::upgrade,
    ),
    (
        v0003_take_import_info::VERSION,
        v0003_take_import_info::upgrade,
    ),
    (
        v0004_model_generations::VERSION,
        v0004_model_generations::upgrade,
    ),
    (v0005_take_attrs::VERSION, v0005_take_attrs::upgrade),
];

/// Runs every step above `from`, in order. Each step writes its own version number last.
pub fn upgrade(db: &sled::Db, from: u32) -> Result<(), StoreError> {
    for &(to, step) in STEPS {
        if to > from && to <= SCHEMA_VERSION {
            step(db)?;
        }
    }
    let now = db
        .get(super::KEY_VERSION)?
        .map(|v| u32::from_be_bytes(v[..4].try_into().expect("4 bytes")));
    if now != Some(SCHEMA_VERSION) {
        return Err(StoreError::Corrupt(format!(
            "migration from version {from} ended at {now:?}, expected {SCHEMA_VERSION}"
        )));
    }
    Ok(())
}
