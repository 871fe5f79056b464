//! Schema version 1: the first layout.
//!
//! One sled tree, one-byte key prefixes, integers big-endian:
//! - `Mschema_version` → `1u32`; `Mmodel` → model file bytes; `Mfingerprint` → 16 hex digits
//!   (FNV-1a 64 of the model bytes); `Mconfig` → `IndexConfig` (bincode).
//! - `T` take(u32) → `TakeMeta` (bincode)
//! - `S` take(u32) level(u16) → `Vec<Run>` (bincode)
//! - `P` level(u16) gram(q × u32) take(u32) pos(u32) → empty
//! - `F` take(u32) → frames blob
//!
//! Version 1 has no name index: finding a take by name scans the `T` records.
//!
//! Nothing upgrades *to* version 1; [`write_store`] writes a store in this layout exactly as the
//! version-1 code did, for the migration test fixture.

pub const VERSION: u32 = 1;

use crate::signature::Run;

/// One take of a version-1 store: id, `TakeMeta` bytes, runs per level, frames blob.
pub type V1Take = (u32, Vec<u8>, Vec<Vec<Run>>, Option<Vec<u8>>);

/// Writes a version-1 store holding `takes`, indexed
/// with `q`-grams at the level codes `levels`. `meta` holds the model bytes, fingerprint and
/// config bytes. Frozen: it must keep writing the version-1 layout whatever the current one is.
pub fn write_store(
    db: &sled::Db,
    meta: (&[u8], &str, &[u8]),
    q: usize,
    levels: &[u16],
    takes: &[V1Take],
) -> sled::Result<()> {
    let mut b = sled::Batch::default();
    b.insert(&b"Mschema_version"[..], &VERSION.to_be_bytes()[..]);
    b.insert(&b"Mmodel"[..], meta.0);
    b.insert(&b"Mfingerprint"[..], meta.1.as_bytes());
    b.insert(&b"Mconfig"[..], meta.2);
    for (id, take_meta, sigs, blob) in takes {
        let mut k = vec![b'T'];
        k.extend_from_slice(&id.to_be_bytes());
        b.insert(k, take_meta.as_slice());
        if let Some(blob) = blob {
            let mut k = vec![b'F'];
            k.extend_from_slice(&id.to_be_bytes());
            b.insert(k, blob.as_slice());
        }
        for (&level, runs) in levels.iter().zip(sigs) {
            let mut k = vec![b'S'];
            k.extend_from_slice(&id.to_be_bytes());
            k.extend_from_slice(&level.to_be_bytes());
            b.insert(k, bincode::serialize(runs).expect("runs serialise"));
            let symbols: Vec<u32> = runs.iter().map(|r| r.symbol).collect();
            for (pos, g) in symbols.windows(q).enumerate() {
                if g.contains(&u32::MAX) {
                    continue;
                }
                let mut k = vec![b'P'];
                k.extend_from_slice(&level.to_be_bytes());
                for s in g {
                    k.extend_from_slice(&s.to_be_bytes());
                }
                k.extend_from_slice(&id.to_be_bytes());
                k.extend_from_slice(&(pos as u32).to_be_bytes());
                b.insert(k, &[][..]);
            }
        }
    }
    db.apply_batch(b)?;
    db.flush()?;
    Ok(())
}
