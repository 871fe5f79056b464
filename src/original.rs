//! A take's uploaded bytes, kept losslessly: [`Original`] (what came in: its format, file
//! name and parts) and its stored form ([`Original::to_stored`], zstd per part).
//!
//! The store keeps the stored form opaque, beside the take ([`crate::store::Store::original`]).
//! It lets the service answer `GET /v1/takes/{id}/original` with the very bytes uploaded, and a
//! retrain read every take again from its capture rather than from the compressed stream
//! (which is within ε of it, not equal).
//!
//! Stored form: `MOR1`, a u32 LE length, that many bytes of JSON (the header), then each
//! part's zstd frame in the header's order. The header records each part's raw length and
//! SHA-256, so reading allocates no more than was uploaded and checks what it decompressed.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

const MAGIC: &[u8; 4] = b"MOR1";
/// zstd level: 3 compresses a C3D by about 2x and a BVH by 4-5x at a few hundred MB/s.
const LEVEL: i32 = 3;
/// A stored original's header (JSON) is at most this long.
const MAX_HEADER_BYTES: usize = 64 << 10;
/// Parts of one original at most (ASF/AMC has two).
const MAX_PARTS: usize = 8;

/// The bytes of one uploaded take.
#[derive(Debug, Clone, PartialEq)]
pub struct Original {
    /// `c3d`, `bvh`, `amc` (parts `asf`, `amc`) or `json`.
    pub format: String,
    /// The name a download offers (`<take>.c3d`, `<take>.bvh`, `<take>.json`, `<take>.zip`
    /// is not made: ASF/AMC is served as multipart).
    pub file_name: String,
    /// The uploaded files: one `file`, or `asf` then `amc`.
    pub parts: Vec<Part>,
}

/// One uploaded file of an [`Original`].
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    /// `file` for single-file formats; `asf` and `amc` for ASF/AMC.
    pub name: String,
    /// The file's bytes as uploaded.
    pub bytes: Vec<u8>,
}

#[derive(Debug, Serialize, Deserialize)]
struct Header {
    format: String,
    file_name: String,
    parts: Vec<PartHeader>,
}

#[derive(Debug, Serialize, Deserialize)]
struct PartHeader {
    name: String,
    raw_bytes: u64,
    stored_bytes: u64,
    sha256: String,
}

/// Why [`Original::from_stored`] refused a stored form.
#[derive(Debug, thiserror::Error)]
pub enum OriginalError {
    /// The stored form does not parse (magic, header, part lengths) or a part does not
    /// decompress to the length and SHA-256 its header records.
    #[error("stored original: {0}")]
    Corrupt(String),
    /// The parts' raw lengths add up to more than the caller's limit.
    #[error("stored original of {raw} bytes is above the {limit}-byte limit for reading it")]
    TooLarge {
        /// The parts' raw lengths in all, bytes.
        raw: u64,
        /// The caller's limit, bytes.
        limit: u64,
    },
}

impl Original {
    /// One file's bytes.
    pub fn file(format: &str, file_name: &str, bytes: Vec<u8>) -> Original {
        Original {
            format: format.into(),
            file_name: file_name.into(),
            parts: vec![Part {
                name: "file".into(),
                bytes,
            }],
        }
    }

    /// A motion file's bytes as `mocapdb index` and the bootstrap read it: a C3D or BVH file,
    /// or an AMC file with the ASF skeleton beside it.
    pub fn of_file(path: &std::path::Path) -> Result<Original, crate::formats::FormatError> {
        let (kind, name) = crate::formats::kind_and_name(path)?;
        let read = crate::formats::read;
        Ok(match kind {
            crate::formats::Kind::C3d => Original::file("c3d", &format!("{name}.c3d"), read(path)?),
            crate::formats::Kind::Bvh => Original::file("bvh", &format!("{name}.bvh"), read(path)?),
            crate::formats::Kind::Amc => {
                let asf = crate::formats::asf_amc::find_skeleton(path)?;
                Original {
                    format: "amc".into(),
                    file_name: format!("{name}.amc"),
                    parts: vec![
                        Part {
                            name: "asf".into(),
                            bytes: read(&asf)?,
                        },
                        Part {
                            name: "amc".into(),
                            bytes: read(path)?,
                        },
                    ],
                }
            }
        })
    }

    /// The content type a download of a single-file original carries.
    pub fn content_type(&self) -> &'static str {
        match self.format.as_str() {
            "json" => "application/json",
            "bvh" => "text/plain; charset=utf-8",
            _ => "application/octet-stream",
        }
    }

    /// Bytes uploaded, over all parts.
    pub fn raw_bytes(&self) -> u64 {
        self.parts.iter().map(|p| p.bytes.len() as u64).sum()
    }

    /// SHA-256 over the parts (each part's hash, in order), as hex: equal for equal uploads.
    pub fn content_hash(&self) -> String {
        let mut h = Sha256::new();
        for p in &self.parts {
            h.update(p.name.as_bytes());
            h.update([0]);
            h.update(Sha256::digest(&p.bytes));
        }
        hex(&h.finalize())
    }

    /// The stored form (see the module doc).
    pub fn to_stored(&self) -> Vec<u8> {
        let parts: Vec<(&str, &[u8])> = self
            .parts
            .iter()
            .map(|p| (p.name.as_str(), p.bytes.as_slice()))
            .collect();
        Original::store_parts(&self.format, &self.file_name, &parts)
    }

    /// The stored form of an original given as borrowed parts (`(name, bytes)`), without
    /// copying them into an [`Original`] first: what an upload keeps while its body is still
    /// held.
    pub fn store_parts(format: &str, file_name: &str, parts: &[(&str, &[u8])]) -> Vec<u8> {
        let frames: Vec<Vec<u8>> = parts
            .iter()
            .map(|(_, b)| zstd::bulk::compress(b, LEVEL).expect("zstd compresses in memory"))
            .collect();
        let header = Header {
            format: format.into(),
            file_name: file_name.into(),
            parts: parts
                .iter()
                .zip(&frames)
                .map(|((name, b), f)| PartHeader {
                    name: (*name).into(),
                    raw_bytes: b.len() as u64,
                    stored_bytes: f.len() as u64,
                    sha256: hex(&Sha256::digest(b)),
                })
                .collect(),
        };
        let h = serde_json::to_vec(&header).expect("headers always serialise");
        let mut out = Vec::with_capacity(8 + h.len() + frames.iter().map(Vec::len).sum::<usize>());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&(h.len() as u32).to_le_bytes());
        out.extend_from_slice(&h);
        for f in frames {
            out.extend_from_slice(&f);
        }
        out
    }

    /// Reads a stored form back, refusing one whose parts add up to more than `limit` bytes
    /// before decompressing anything, and checking each part's hash.
    pub fn from_stored(b: &[u8], limit: u64) -> Result<Original, OriginalError> {
        let corrupt = |m: &str| OriginalError::Corrupt(m.to_string());
        let (header, n) = read_header(b)?;
        let raw: u64 = header.parts.iter().map(|p| p.raw_bytes).sum();
        if raw > limit {
            return Err(OriginalError::TooLarge { raw, limit });
        }
        let mut at = 8 + n;
        let mut parts = Vec::with_capacity(header.parts.len());
        for p in &header.parts {
            let end = usize::try_from(p.stored_bytes)
                .ok()
                .and_then(|s| at.checked_add(s))
                .filter(|&e| e <= b.len())
                .ok_or_else(|| corrupt("part length"))?;
            let bytes = zstd::bulk::decompress(&b[at..end], p.raw_bytes as usize)
                .map_err(|e| OriginalError::Corrupt(format!("part {}: {e}", p.name)))?;
            if bytes.len() as u64 != p.raw_bytes || hex(&Sha256::digest(&bytes)) != p.sha256 {
                return Err(OriginalError::Corrupt(format!(
                    "part {}: its bytes do not match the recorded hash",
                    p.name
                )));
            }
            parts.push(Part {
                name: p.name.clone(),
                bytes,
            });
            at = end;
        }
        Ok(Original {
            format: header.format,
            file_name: header.file_name,
            parts,
        })
    }

    /// The part named `name`.
    pub fn part(&self, name: &str) -> Option<&[u8]> {
        self.parts
            .iter()
            .find(|p| p.name == name)
            .map(|p| p.bytes.as_slice())
    }
}

/// What a stored original holds, read from its header alone (nothing decompressed).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Summary {
    /// `c3d`, `bvh`, `amc` or `json`.
    pub format: String,
    /// Bytes uploaded, over all parts.
    pub bytes: u64,
    /// Bytes stored (the compressed form, header included).
    pub stored_bytes: u64,
    /// [`Original::sha256`] of the uploaded bytes.
    pub sha256: String,
}

impl Summary {
    /// The summary of a stored form, from its header (checked as [`Original::from_stored`]
    /// checks it).
    pub fn of_stored(b: &[u8]) -> Result<Summary, OriginalError> {
        let (header, _) = read_header(b)?;
        let hashes = header
            .parts
            .iter()
            .map(|p| {
                unhex(&p.sha256)
                    .map(|h| (p.name.as_str(), h))
                    .ok_or_else(|| OriginalError::Corrupt(format!("part {}: hash", p.name)))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Summary {
            format: header.format.clone(),
            bytes: header.parts.iter().map(|p| p.raw_bytes).sum(),
            stored_bytes: b.len() as u64,
            sha256: sha256_of(&hashes),
        })
    }
}

impl Original {
    /// The SHA-256 a client can check the download against, as hex: of the file itself for a
    /// one-part original (what `sha256sum` prints for the uploaded file), else
    /// [`Original::content_hash`] (over each part's name and hash, in order).
    pub fn sha256(&self) -> String {
        let parts: Vec<(&str, &[u8])> = self
            .parts
            .iter()
            .map(|p| (p.name.as_str(), p.bytes.as_slice()))
            .collect();
        Original::sha256_of_parts(&parts)
    }

    /// [`Original::sha256`] of an upload given as its parts (name, bytes), without keeping it.
    pub fn sha256_of_parts(parts: &[(&str, &[u8])]) -> String {
        let hashes: Vec<(&str, [u8; 32])> = parts
            .iter()
            .map(|(n, b)| (*n, Sha256::digest(b).into()))
            .collect();
        sha256_of(&hashes)
    }

    /// The hex SHA-256 of one part.
    pub fn part_sha256(bytes: &[u8]) -> String {
        hex(&Sha256::digest(bytes))
    }
}

/// [`Original::sha256`] from the parts' hashes.
fn sha256_of(parts: &[(&str, [u8; 32])]) -> String {
    if let [(_, h)] = parts {
        return hex(h);
    }
    let mut h = Sha256::new();
    for (name, digest) in parts {
        h.update(name.as_bytes());
        h.update([0]);
        h.update(digest);
    }
    hex(&h.finalize())
}

/// The header of a stored form and its length.
fn read_header(b: &[u8]) -> Result<(Header, usize), OriginalError> {
    let corrupt = |m: &str| OriginalError::Corrupt(m.to_string());
    if b.len() < 8 || &b[..4] != MAGIC {
        return Err(corrupt("no MOR1 header"));
    }
    let n = u32::from_le_bytes(b[4..8].try_into().expect("4 bytes")) as usize;
    if n > MAX_HEADER_BYTES || 8 + n > b.len() {
        return Err(corrupt("header length"));
    }
    let header: Header = serde_json::from_slice(&b[8..8 + n])
        .map_err(|e| OriginalError::Corrupt(format!("header: {e}")))?;
    if header.parts.len() > MAX_PARTS {
        return Err(corrupt("too many parts"));
    }
    Ok((header, n))
}

fn unhex(s: &str) -> Option<[u8; 32]> {
    if s.len() != 64 {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(s.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    Some(out)
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_original_comes_back_byte_for_byte_and_damage_is_caught() {
        let o = Original {
            format: "amc".into(),
            file_name: "07_01.amc".into(),
            parts: vec![
                Part {
                    name: "asf".into(),
                    bytes: b":version 1.10\n".repeat(50),
                },
                Part {
                    name: "amc".into(),
                    bytes: (0..20_000u32).flat_map(|i| i.to_le_bytes()).collect(),
                },
            ],
        };
        let s = o.to_stored();
        assert!(s.len() < o.raw_bytes() as usize);
        assert_eq!(Original::from_stored(&s, 1 << 20).unwrap(), o);
        assert_eq!(o.content_hash(), o.clone().content_hash());
        let mut other = o.clone();
        other.parts[1].bytes[7] ^= 1;
        assert_ne!(other.content_hash(), o.content_hash());
        // Over the limit: refused from the header, before any decompression.
        assert!(matches!(
            Original::from_stored(&s, 1000),
            Err(OriginalError::TooLarge { .. })
        ));
        // A flipped byte in a part's frame, a cut, garbage: each an error, never a panic.
        let mut bad = s.clone();
        let last = bad.len() - 3;
        bad[last] ^= 0x55;
        assert!(Original::from_stored(&bad, 1 << 20).is_err());
        assert!(Original::from_stored(&s[..s.len() / 2], 1 << 20).is_err());
        assert!(Original::from_stored(b"MOR1\xff\xff\xff\xff", 1 << 20).is_err());
        assert!(Original::from_stored(b"", 1 << 20).is_err());
    }

    #[test]
    fn the_summary_is_read_from_the_header_and_names_the_download_hash() {
        let one = Original::file("c3d", "walk.c3d", vec![7u8; 10_000]);
        let s = one.to_stored();
        let sum = Summary::of_stored(&s).unwrap();
        // One file: the hash `sha256sum` prints for it.
        assert_eq!(sum.sha256, hex(&Sha256::digest([7u8; 10_000])));
        assert_eq!(sum.sha256, one.sha256());
        assert_eq!(
            (sum.format.as_str(), sum.bytes, sum.stored_bytes),
            ("c3d", 10_000, s.len() as u64)
        );
        // Borrowed parts make the same stored form as an owned original.
        let two = Original {
            format: "amc".into(),
            file_name: "x.amc".into(),
            parts: vec![
                Part {
                    name: "asf".into(),
                    bytes: b"asf".to_vec(),
                },
                Part {
                    name: "amc".into(),
                    bytes: b"amc".to_vec(),
                },
            ],
        };
        let stored = Original::store_parts("amc", "x.amc", &[("asf", b"asf"), ("amc", b"amc")]);
        assert_eq!(stored, two.to_stored());
        // Several parts: the content hash.
        assert_eq!(
            Summary::of_stored(&stored).unwrap().sha256,
            two.content_hash()
        );
        assert!(Summary::of_stored(&stored[..6]).is_err());
    }
}
