//! Schema version 5: tags, content hashes and idempotency keys of takes.
//!
//! Changes from version 4:
//! - New keys `A` take(u32 BE) → the take's `TakeAttrs` (JSON: `tags`, `sha256`,
//!   `idempotency_key`, each defaulted when absent), written in the take's commit batch and
//!   removed with it. Takes stored before version 5 have none (no tags, no hash); nothing is
//!   rewritten.
//! - New keys `L` tag 0x00 take(u32 BE) → empty: the tag index, written and removed with the
//!   take's tags.
//! - New keys `Y` key → take id (u32 BE): the idempotency key an upload carried, removed with
//!   the take.
//!
//! Upgrade: set the version (idempotent). A version-4 binary would not remove these keys of a
//! take it deletes (a tag listing it, an idempotency key answering for it), which is why the
//! version changes at all: it refuses a version-5 store.

/// The schema version this step upgrades to.
pub const VERSION: u32 = 5;

/// Upgrades a version-4 store to version 5: sets the version.
pub fn upgrade(db: &sled::Db) -> sled::Result<()> {
    db.insert(b"Mschema_version", &VERSION.to_be_bytes())?;
    Ok(())
}
