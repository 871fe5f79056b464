//! Schema version 2: a take-name index, and the large values moved out of the index tree.
//!
//! Changes from version 1:
//! - New keys `N` name(utf-8 bytes) → take id (u32 BE), one per `T` record. Putting a take
//!   whose name is already indexed replaces that take in the same batch; lookups by name no
//!   longer scan.
//! - The model file's bytes move from key `Mmodel` of the default tree to key `model` of the
//!   tree `model`, and every frames blob from key `F` take(u32) of the default tree to key
//!   take(u32) of the tree `frames`. sled rewrites a whole leaf node (up to 16 neighbouring
//!   values) when it consolidates one, so in version 1 every write near them rewrote megabytes.
//!
//! Upgrade, idempotent at every point (a crash anywhere and a re-run give the same store):
//! 1. copy `Mmodel` and every `F` value into their trees (a re-run copies the same bytes);
//! 2. one batch of the default tree: insert `N name → id` for every `T` record, remove
//!    `Mmodel` and the `F` keys, and set the version to 2. If two version-1 takes share a name
//!    (version 1 did not prevent it), the highest id (the latest) wins.

/// The schema version this step upgrades to.
pub const VERSION: u32 = 2;

/// Upgrades a version-1 store to version 2 (the steps above); idempotent.
pub fn upgrade(db: &sled::Db) -> sled::Result<()> {
    let model = db.open_tree("model")?;
    let frames = db.open_tree("frames")?;
    let mut b = sled::Batch::default();
    if let Some(m) = db.get(b"Mmodel")? {
        model.insert(b"model", m)?;
        b.remove(&b"Mmodel"[..]);
    }
    for kv in db.scan_prefix([b'F']) {
        let (k, v) = kv?;
        frames.insert(&k[1..], v)?;
        b.remove(k);
    }
    // Step 1 reaches the disk before the batch that removes the originals.
    db.flush()?;
    let mut names = std::collections::BTreeMap::new();
    for kv in db.scan_prefix([b'T']) {
        let (k, v) = kv?;
        let id = u32::from_be_bytes(k[1..5].try_into().expect("take key"));
        // TakeMeta in bincode starts with its name: u64 length, then the bytes.
        if v.len() < 8 {
            continue;
        }
        let len = u64::from_le_bytes(v[..8].try_into().expect("8 bytes")) as usize;
        if let Some(name) = v.get(8..8 + len) {
            names.insert(name.to_vec(), id);
        }
    }
    for (name, id) in names {
        let mut k = vec![b'N'];
        k.extend_from_slice(&name);
        b.insert(k, &id.to_be_bytes()[..]);
    }
    b.insert(&b"Mschema_version"[..], &VERSION.to_be_bytes()[..]);
    db.apply_batch(b)?;
    db.flush()?;
    Ok(())
}
