//! Schema version 4: numbered model generations, and the uploaded originals.
//!
//! Changes from version 3:
//! - Everything a model decides about a take belongs to one model **generation** (u32, from 1),
//!   so that a retrain can build the next generation beside the one being served and switch in
//!   one batch. The generation follows the prefix byte in every such key:
//!   - `S` gen take level → signature runs (was `S` take level);
//!   - `P` gen level gram take pos → posting (was `P` level gram take pos);
//!   - new `K` gen take → classified frames (u32 BE): the take is whole in that generation;
//!   - new `G` gen → the generation's record (JSON: fingerprint, when, how it was made);
//!   - tree `model`: key gen (u32 BE) → the model file's bytes (was key `model`);
//!   - tree `frames`: key gen take (2 × u32 BE) → compressed frames (was key take).
//! - `Mgeneration` (u32 BE): the generation being served; `Mprevious_generation`: the one kept
//!   for rollback; `Mbuilding_generation`: one a retrain is writing (swept when the store is
//!   opened, as are any generation parts not of the served or previous one).
//! - New tree `originals`: key take (u32 BE) → the uploaded bytes (opaque here, zstd inside).
//!   `Moriginals_since` (u32 BE): the first take id stored by a build that keeps originals;
//!   takes below it were uploaded before originals were kept.
//!
//! Upgrade of a bound store (one with `Mfingerprint`), idempotent at every point: each key is
//! converted only while it has its version-3 length (and the new key is inserted before the
//! old one is removed), so a re-run after a crash converts what is left and nothing twice.
//! 1. frames blobs and the model into their generation-1 keys (flushed);
//! 2. signatures and postings, in batches of the default tree;
//! 3. one batch: `K 1 take` for every `T` record (its classified frames), `G 1`,
//!    `Mgeneration = 1`, `Moriginals_since` = the id after every take, and the version.
//!
//! An unbound store only gets `Moriginals_since = 0` and the version.

/// The schema version this step upgrades to.
pub const VERSION: u32 = 4;

const BATCH: usize = 10_000;

/// Upgrades a version-3 store to version 4 (the steps above); idempotent.
pub fn upgrade(db: &sled::Db) -> sled::Result<()> {
    let bound = db.get(b"Mfingerprint")?;
    let Some(fingerprint) = bound else {
        let mut b = sled::Batch::default();
        b.insert(&b"Moriginals_since"[..], &0u32.to_be_bytes()[..]);
        b.insert(&b"Mschema_version"[..], &VERSION.to_be_bytes()[..]);
        db.apply_batch(b)?;
        return db.flush().map(|_| ());
    };
    let gen = 1u32.to_be_bytes();
    let model = db.open_tree("model")?;
    if let Some(m) = model.get(b"model")? {
        model.insert(gen, m)?;
        model.remove(b"model")?;
    }
    let frames = db.open_tree("frames")?;
    let old: Vec<_> = frames
        .iter()
        .keys()
        .filter(|k| k.as_ref().map_or(true, |k| k.len() == 4))
        .collect::<sled::Result<_>>()?;
    for k in old {
        if let Some(v) = frames.get(&k)? {
            let mut nk = gen.to_vec();
            nk.extend_from_slice(&k);
            frames.insert(nk, v)?;
            frames.remove(&k)?;
        }
    }
    db.flush()?;
    // Version 3's key lengths: S take level = 7; P level gram take pos = 11 + 4q.
    let q = q_of(db)?;
    rekey(db, b'S', |k| k.len() == 7, &gen)?;
    rekey(db, b'P', |k| q.is_some_and(|q| k.len() == 11 + 4 * q), &gen)?;
    let mut b = sled::Batch::default();
    for kv in db.scan_prefix([b'T']) {
        let (k, v) = kv?;
        // TakeMeta (bincode) ends with its classified frames, a u32 little-endian.
        let Some(tail) = v.len().checked_sub(4).and_then(|at| v.get(at..)) else {
            continue;
        };
        let classified = u32::from_le_bytes(tail.try_into().expect("4 bytes"));
        let mut kk = vec![b'K'];
        kk.extend_from_slice(&gen);
        kk.extend_from_slice(&k[1..5]);
        b.insert(kk, &classified.to_be_bytes()[..]);
    }
    let record = format!(
        "{{\"fingerprint\":{:?},\"created_unix_s\":0,\"made_by\":\"migrated\",\"parent\":null,\"report\":null}}",
        String::from_utf8_lossy(&fingerprint)
    );
    let mut gk = vec![b'G'];
    gk.extend_from_slice(&gen);
    b.insert(gk, record.as_bytes());
    b.insert(&b"Mgeneration"[..], &gen[..]);
    // Above every take there is (older stores have no id counter).
    let counter = db.get(b"Mnext_take_id")?.map_or(0, |v| {
        u32::from_be_bytes(v[..4].try_into().expect("4 bytes"))
    });
    let after_highest = match db.scan_prefix([b'T']).keys().next_back() {
        Some(k) => u32::from_be_bytes(k?[1..5].try_into().expect("take key")).saturating_add(1),
        None => 0,
    };
    let since = counter.max(after_highest);
    b.insert(&b"Moriginals_since"[..], &since.to_be_bytes()[..]);
    b.insert(&b"Mschema_version"[..], &VERSION.to_be_bytes()[..]);
    db.apply_batch(b)?;
    db.flush()?;
    Ok(())
}

/// The n-gram length of the stored index configuration (bincode: `q` is its first byte).
fn q_of(db: &sled::Db) -> sled::Result<Option<usize>> {
    Ok(db
        .get(b"Mconfig")?
        .and_then(|c| c.first().copied())
        .map(usize::from))
}

/// Moves every key under `prefix` that `old` says is version 3's to `prefix gen rest`, in one
/// pass (converted keys have other lengths, so the scan skips them if it meets them).
fn rekey(db: &sled::Db, prefix: u8, old: impl Fn(&[u8]) -> bool, gen: &[u8]) -> sled::Result<()> {
    let mut b = sled::Batch::default();
    let mut n = 0;
    for kv in db.scan_prefix([prefix]) {
        let (k, v) = kv?;
        if !old(&k) {
            continue;
        }
        let mut nk = vec![prefix];
        nk.extend_from_slice(gen);
        nk.extend_from_slice(&k[1..]);
        b.insert(nk, v);
        b.remove(k);
        n += 1;
        if n == BATCH {
            db.apply_batch(std::mem::take(&mut b))?;
            n = 0;
        }
    }
    db.apply_batch(b)
}
