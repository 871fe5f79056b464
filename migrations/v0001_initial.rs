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

/// The schema version of this layout.
#[cfg(test)]
pub const VERSION: u32 = 1;

#[cfg(test)]
use crate::signature::Run;

/// One take of a version-1 store: id, `TakeMeta` bytes, runs per level, frames blob.
#[cfg(test)]
pub type V1Take = (u32, Vec<u8>, Vec<Vec<Run>>, Option<Vec<u8>>);

/// Writes a version-1 store holding `takes`, indexed
/// with `q`-grams at the level codes `levels`. `meta` holds the model bytes, fingerprint and
/// config bytes. Frozen: it must keep writing the version-1 layout whatever the current one is.
#[cfg(test)]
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::signature::{Level, Signature, SignatureParams};
    use crate::store::{fingerprint, IndexConfig, TakeMeta};

    /// Writes `tests/fixtures/store-v1` with the frozen version-1 writer (the takes
    /// `tests/index.rs` expects after the upgrade). Run by hand when the fixture must be
    /// remade: `cargo test --lib write_v1_fixture -- --ignored`.
    #[test]
    #[ignore]
    fn write_v1_fixture() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/store-v1");
        let _ = std::fs::remove_dir_all(&dir);
        let db = sled::Config::new().path(&dir).open().unwrap();
        let model = b"version-1 fixture model".to_vec();
        let fp = fingerprint(&model);
        let config = bincode::serialize(&IndexConfig {
            q: 2,
            levels: vec![Level::Leaf, Level::Depth(2)],
            signature: SignatureParams::default(),
        })
        .unwrap();
        let sig_of = |symbols: &[u32]| Signature {
            runs: (0..symbols.len() as u32)
                .map(|i| Run {
                    symbol: symbols[i as usize],
                    start: 4 * i,
                    end: 4 * i + 4,
                })
                .collect(),
        };
        // (name, leaf symbols, coarse symbols, blob)
        type Fixture = (&'static str, Vec<u32>, Vec<u32>, Option<Vec<u8>>);
        let fixture: [Fixture; 3] = [
            (
                "walk_a",
                vec![1, 2, 3, 4, 5, 6],
                vec![1, 2, 1],
                Some(b"frames of walk_a".to_vec()),
            ),
            ("run_b", vec![9, 8, 7, 9, 8, 7], vec![3, 2], None),
            (
                "jump_c",
                vec![4, 5, 6, 1, 2, 3, 4],
                vec![2, 1, 2],
                Some(vec![7u8; 3000]),
            ),
        ];
        let takes: Vec<V1Take> = fixture
            .into_iter()
            .enumerate()
            .map(|(i, (name, a, b, blob))| {
                let (sa, sb) = (sig_of(&a), sig_of(&b));
                let frames = sa.frames();
                let mut sb_runs = sb.runs;
                sb_runs.last_mut().unwrap().end = frames;
                let meta = TakeMeta {
                    name: name.into(),
                    source: format!("test/{name}"),
                    fps: 120.0,
                    frames,
                    classified_frames: frames,
                };
                let m = bincode::serialize(&meta).unwrap();
                (i as u32 + 10, m, vec![sa.runs, sb_runs], blob)
            })
            .collect();
        write_store(&db, (&model, &fp, &config), 2, &[0, 3], &takes).unwrap();
    }
}
