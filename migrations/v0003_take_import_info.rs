//! Schema version 3: what import decided about each take (format, length unit and why, the
//! profile that read its labels), under a key of its own.
//!
//! Changes from version 2:
//! - New keys `I` take(u32 BE) → the take's `ImportInfo` (`mocapdb::import`, JSON), written in
//!   the take's commit batch and removed with it. Takes stored before version 3 have none (the
//!   API says `import: null`); nothing is rewritten.
//!
//! Upgrade: set the version (idempotent). A version-2 binary would not remove the `I` key of a
//! take it deletes, which is why the version changes at all.

/// The schema version this step upgrades to.
pub const VERSION: u32 = 3;

/// Upgrades a version-2 store to version 3: sets the version.
pub fn upgrade(db: &sled::Db) -> sled::Result<()> {
    db.insert(b"Mschema_version", &VERSION.to_be_bytes())?;
    Ok(())
}
