//! The store's key layout (see the table in the module doc of `store`): one-byte prefixes,
//! big-endian integers, and the value encodings.

use super::{Generation, Result, StoreError, TakeId};
use crate::signature::Level;
use serde::Serialize;

pub(crate) const TAKE: u8 = b'T';
pub(crate) const NAME: u8 = b'N';
pub(crate) const SIG: u8 = b'S';
pub(crate) const POSTING: u8 = b'P';
pub(crate) const IMPORT: u8 = b'I';
pub(crate) const CALIBRATION: u8 = b'C';
pub(crate) const GENERATION: u8 = b'G';
pub(crate) const CLASSIFIED: u8 = b'K';
pub(crate) const ATTRS: u8 = b'A';
pub(crate) const TAG: u8 = b'L';
pub(crate) const IDEMPOTENCY: u8 = b'Y';

/// Trees besides the default one.
pub(crate) const MODEL_TREE: &str = "model";
pub(crate) const FRAMES_TREE: &str = "frames";
pub(crate) const ORIGINALS_TREE: &str = "originals";

pub(crate) const KEY_VERSION: &[u8] = b"Mschema_version";
pub(crate) const KEY_FINGERPRINT: &[u8] = b"Mfingerprint";
pub(crate) const KEY_CONFIG: &[u8] = b"Mconfig";
pub(crate) const KEY_NEXT_TAKE_ID: &[u8] = b"Mnext_take_id";
pub(crate) const KEY_GENERATION: &[u8] = b"Mgeneration";
pub(crate) const KEY_PREVIOUS: &[u8] = b"Mprevious_generation";
pub(crate) const KEY_BUILDING: &[u8] = b"Mbuilding_generation";
pub(crate) const KEY_ORIGINALS_SINCE: &[u8] = b"Moriginals_since";

pub(crate) fn take_key(prefix: u8, id: TakeId) -> Vec<u8> {
    let mut k = Vec::with_capacity(5);
    k.push(prefix);
    k.extend_from_slice(&id.to_be_bytes());
    k
}

pub(crate) fn sig_key(gen: Generation, id: TakeId, level: Level) -> Vec<u8> {
    let mut k = gen_key(SIG, gen);
    k.extend_from_slice(&id.to_be_bytes());
    k.extend_from_slice(&level.code().to_be_bytes());
    k
}

/// `prefix gen`: where a generation's keys of one kind start.
pub(crate) fn gen_key(prefix: u8, gen: Generation) -> Vec<u8> {
    let mut k = Vec::with_capacity(16);
    k.push(prefix);
    k.extend_from_slice(&gen.to_be_bytes());
    k
}

pub(crate) fn classified_key(gen: Generation, id: TakeId) -> Vec<u8> {
    let mut k = gen_key(CLASSIFIED, gen);
    k.extend_from_slice(&id.to_be_bytes());
    k
}

pub(crate) fn frames_key(gen: Generation, id: TakeId) -> [u8; 8] {
    let mut k = [0u8; 8];
    k[..4].copy_from_slice(&gen.to_be_bytes());
    k[4..].copy_from_slice(&id.to_be_bytes());
    k
}

pub(crate) fn name_key(name: &str) -> Vec<u8> {
    let mut k = vec![NAME];
    k.extend_from_slice(name.as_bytes());
    k
}

pub(crate) fn tag_key(tag: &str, id: TakeId) -> Vec<u8> {
    let mut k = tag_prefix(tag);
    k.extend_from_slice(&id.to_be_bytes());
    k
}

/// `L tag 0x00`: where the takes of one tag start (a tag holds no 0x00).
pub(crate) fn tag_prefix(tag: &str) -> Vec<u8> {
    let mut k = Vec::with_capacity(2 + tag.len() + 4);
    k.push(TAG);
    k.extend_from_slice(tag.as_bytes());
    k.push(0);
    k
}

pub(crate) fn idempotency_key(key: &str) -> Vec<u8> {
    let mut k = vec![IDEMPOTENCY];
    k.extend_from_slice(key.as_bytes());
    k
}

pub(crate) fn gram_prefix(gen: Generation, level: Level, gram: &[u32]) -> Vec<u8> {
    let mut k = Vec::with_capacity(7 + 4 * gram.len() + 8);
    k.push(POSTING);
    k.extend_from_slice(&gen.to_be_bytes());
    k.extend_from_slice(&level.code().to_be_bytes());
    for s in gram {
        k.extend_from_slice(&s.to_be_bytes());
    }
    k
}

pub(crate) fn posting_key(
    gen: Generation,
    level: Level,
    gram: &[u32],
    id: TakeId,
    pos: u32,
) -> Vec<u8> {
    let mut k = gram_prefix(gen, level, gram);
    k.extend_from_slice(&id.to_be_bytes());
    k.extend_from_slice(&pos.to_be_bytes());
    k
}

/// The take a key of the default tree belongs to (by its key, or its value for the name and
/// idempotency indexes); `None` for store-wide keys (`M`, `C`, `G`).
pub(super) fn owner_of(k: &[u8], v: &[u8]) -> Option<TakeId> {
    let tail = |from_end: usize| (k.len() >= from_end).then(|| be_u32(&k[k.len() - from_end..]));
    match *k.first()? {
        TAKE | IMPORT | ATTRS if k.len() >= 5 => Some(be_u32(&k[1..])),
        TAG => tail(4),
        SIG | CLASSIFIED if k.len() >= 9 => Some(be_u32(&k[5..])),
        NAME | IDEMPOTENCY if v.len() >= 4 => Some(be_u32(v)),
        POSTING => tail(8),
        _ => None,
    }
}

/// The generation a key of the default tree belongs to (`G`, `K`, `S`, `P`), if any.
pub(super) fn generation_of(k: &[u8]) -> Option<Generation> {
    match *k.first()? {
        GENERATION | CLASSIFIED | SIG | POSTING if k.len() >= 5 => Some(be_u32(&k[1..])),
        _ => None,
    }
}

pub(super) fn be_u32(b: &[u8]) -> u32 {
    u32::from_be_bytes(b[..4].try_into().expect("4 bytes"))
}

pub(crate) fn encode<T: Serialize>(v: &T) -> Vec<u8> {
    bincode::serialize(v).expect("store values always serialise")
}

pub(crate) fn decode<T: serde::de::DeserializeOwned>(what: &str, b: &[u8]) -> Result<T> {
    bincode::deserialize(b).map_err(|e| StoreError::Corrupt(format!("{what}: {e}")))
}

pub(super) fn json<T: Serialize>(v: &T) -> Vec<u8> {
    serde_json::to_vec(v).expect("store records always serialise")
}

pub(super) fn calibration_key(name: &str) -> Vec<u8> {
    let mut k = Vec::with_capacity(1 + name.len());
    k.push(CALIBRATION);
    k.extend_from_slice(name.as_bytes());
    k
}
