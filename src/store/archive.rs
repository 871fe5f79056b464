//! The backup archive's container ([`Writer`], [`Reader`], [`verify`]): a POSIX ustar file of
//! regular files, each hashed (SHA-256) as it is written, and a manifest listing every entry
//! with its size and hash, written last (`manifest.json`), followed by the manifest's own hash
//! (`manifest.sha256`) and the end-of-archive marker (two zero blocks).
//!
//! Why ustar written here rather than the `tar` crate: the archive holds only what this module
//! writes (regular files, paths under 100 bytes, no links, owners or extended headers), so the
//! writer is a 512-byte header per entry; and the reader must refuse everything else anyway
//! (links, devices, PAX and GNU headers, a path that climbs out), which is simpler to state as
//! "only what we write" than as a list of what a general reader accepts. It also keeps the
//! build free of another dependency (`tar` brings `filetime` and, by default, `xattr`). Any
//! standard `tar` lists and extracts the archive (`tar -tvf backup.tar`).
//!
//! Why the manifest is last: the archive is streamed while it is made, so an entry's hash is
//! known only once it is written. A reader therefore reads the whole archive before it trusts
//! any entry ([`verify`]); restore reads it twice (verify, then load).

use sha2::{Digest, Sha256};
use std::io::{self, Read, Write};

/// The manifest's entry name.
pub const MANIFEST: &str = "manifest.json";
/// The entry holding the manifest's SHA-256 (hex, and a newline).
pub const MANIFEST_SUM: &str = "manifest.sha256";
/// Longest entry path (ustar's `name` field; the `prefix` field is not used).
pub const MAX_PATH_BYTES: usize = 100;
/// Largest entry (ustar's 11 octal digits of size).
pub const MAX_ENTRY_BYTES: u64 = (1 << 33) - 1;
/// Most bytes a manifest may have when read back (so a hostile archive cannot make the
/// reader hold an unbounded manifest): 64 MiB, about 400,000 entries.
pub const MAX_MANIFEST_BYTES: u64 = 64 << 20;

const BLOCK: usize = 512;

/// One archived file, as the manifest lists it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Entry {
    /// Its path in the archive.
    pub path: String,
    /// Its size.
    pub bytes: u64,
    /// SHA-256 of its bytes, hex.
    pub sha256: String,
}

/// Why an archive cannot be read or trusted.
#[derive(Debug, thiserror::Error)]
pub enum ArchiveError {
    /// Reading or writing failed.
    #[error("backup archive: {0}")]
    Io(#[from] io::Error),
    /// The archive ends early.
    #[error("backup archive truncated: it ends at byte {offset}, inside {what}; the archive is incomplete (a backup cut short, or a partial copy): take the backup again")]
    Truncated {
        /// Bytes read before the end.
        offset: u64,
        /// What was being read.
        what: String,
    },
    /// A header or the layout is not what this module writes.
    #[error("backup archive malformed at byte {offset}: {what}")]
    Malformed {
        /// Where.
        offset: u64,
        /// What is wrong.
        what: String,
    },
    /// An entry's bytes do not have the hash the manifest lists.
    #[error("backup archive altered: {path} has SHA-256 {found}, the manifest says {expected}; the archive was changed or damaged after it was written")]
    Digest {
        /// The entry.
        path: String,
        /// The manifest's hash.
        expected: String,
        /// The hash of the bytes read.
        found: String,
    },
    /// The manifest and the entries disagree.
    #[error("backup archive inconsistent: {0}")]
    Manifest(String),
}

fn hex(d: &[u8]) -> String {
    d.iter().map(|b| format!("{b:02x}")).collect()
}

/// A ustar header of a regular file.
fn header(path: &str, size: u64) -> io::Result<[u8; BLOCK]> {
    let bad = |what: String| io::Error::new(io::ErrorKind::InvalidInput, what);
    if path.is_empty() || path.len() > MAX_PATH_BYTES || path.bytes().any(|b| b == 0) {
        return Err(bad(format!(
            "archive path {path:?}: 1 to {MAX_PATH_BYTES} bytes"
        )));
    }
    if size > MAX_ENTRY_BYTES {
        return Err(bad(format!(
            "archive entry {path}: {size} bytes, most {MAX_ENTRY_BYTES}"
        )));
    }
    let mut h = [0u8; BLOCK];
    h[..path.len()].copy_from_slice(path.as_bytes());
    h[100..108].copy_from_slice(b"0000644\0");
    h[108..116].copy_from_slice(b"0000000\0");
    h[116..124].copy_from_slice(b"0000000\0");
    h[124..136].copy_from_slice(format!("{size:011o}\0").as_bytes());
    h[136..148].copy_from_slice(b"00000000000\0");
    h[156] = b'0';
    h[257..263].copy_from_slice(b"ustar\0");
    h[263..265].copy_from_slice(b"00");
    h[148..156].copy_from_slice(b"        ");
    let sum: u32 = h.iter().map(|&b| b as u32).sum();
    h[148..156].copy_from_slice(format!("{sum:06o}\0 ").as_bytes());
    Ok(h)
}

/// Writes an archive entry by entry, hashing each; [`Writer::finish`] adds the manifest.
pub struct Writer<W: Write> {
    out: W,
    entries: Vec<Entry>,
}

impl<W: Write> Writer<W> {
    /// An archive written into `out` (buffer it: entries are written in small pieces).
    pub fn new(out: W) -> Writer<W> {
        Writer {
            out,
            entries: Vec::new(),
        }
    }

    /// Adds an entry of exactly `size` bytes read from `data`.
    pub fn add(&mut self, path: &str, size: u64, data: &mut dyn Read) -> io::Result<()> {
        self.out.write_all(&header(path, size)?)?;
        let mut hash = Sha256::new();
        let mut left = size;
        let mut buf = vec![0u8; 64 << 10];
        while left > 0 {
            let want = left.min(buf.len() as u64) as usize;
            let n = data.read(&mut buf[..want])?;
            if n == 0 {
                return Err(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    format!("{path}: its source ended {left} bytes short of {size}"),
                ));
            }
            hash.update(&buf[..n]);
            self.out.write_all(&buf[..n])?;
            left -= n as u64;
        }
        let pad = (BLOCK - (size % BLOCK as u64) as usize) % BLOCK;
        self.out.write_all(&[0u8; BLOCK][..pad])?;
        self.entries.push(Entry {
            path: path.to_string(),
            bytes: size,
            sha256: hex(&hash.finalize()),
        });
        Ok(())
    }

    /// Adds an entry holding `bytes`.
    pub fn add_bytes(&mut self, path: &str, bytes: &[u8]) -> io::Result<()> {
        self.add(path, bytes.len() as u64, &mut &bytes[..])
    }

    /// The entries written so far.
    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// Writes the manifest (which must list [`Writer::entries`]), its hash and the end marker,
    /// and flushes.
    pub fn finish(mut self, manifest: &[u8]) -> io::Result<W> {
        let sum = format!("{}\n", hex(&Sha256::digest(manifest)));
        self.add_bytes(MANIFEST, manifest)?;
        self.add_bytes(MANIFEST_SUM, sum.as_bytes())?;
        self.out.write_all(&[0u8; 2 * BLOCK])?;
        self.out.flush()?;
        Ok(self.out)
    }
}

/// An entry's header as read.
#[derive(Debug, Clone)]
pub struct Header {
    /// Its path.
    pub path: String,
    /// Its size.
    pub size: u64,
}

/// Reads an archive [`Writer`] wrote, entry by entry.
pub struct Reader<R: Read> {
    inp: R,
    offset: u64,
}

impl<R: Read> Reader<R> {
    /// Reads `inp` from its start.
    pub fn new(inp: R) -> Reader<R> {
        Reader { inp, offset: 0 }
    }

    fn fill(&mut self, buf: &mut [u8], what: &str) -> Result<(), ArchiveError> {
        let mut got = 0;
        while got < buf.len() {
            match self.inp.read(&mut buf[got..]) {
                Ok(0) => {
                    return Err(ArchiveError::Truncated {
                        offset: self.offset + got as u64,
                        what: what.to_string(),
                    })
                }
                Ok(n) => got += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e.into()),
            }
        }
        self.offset += got as u64;
        Ok(())
    }

    /// The next entry's header, or `None` at the end marker. Anything but a ustar regular file
    /// with a plain relative path is refused.
    pub fn next_entry(&mut self) -> Result<Option<Header>, ArchiveError> {
        let at = self.offset;
        let mut h = [0u8; BLOCK];
        self.fill(&mut h, "a header (the end-of-archive marker is missing)")?;
        if h.iter().all(|&b| b == 0) {
            self.fill(&mut h, "the end-of-archive marker")?;
            return if h.iter().all(|&b| b == 0) {
                Ok(None)
            } else {
                Err(malformed(at, "a zero block not followed by another"))
            };
        }
        let stored = octal(&h[148..156]).ok_or_else(|| malformed(at, "no header checksum"))?;
        let mut sum: u64 = h.iter().map(|&b| b as u64).sum();
        sum = sum - h[148..156].iter().map(|&b| b as u64).sum::<u64>() + 8 * b' ' as u64;
        if sum != stored {
            return Err(malformed(
                at,
                &format!(
                    "header checksum {stored} is not its bytes' {sum} (the header was altered)"
                ),
            ));
        }
        if &h[257..263] != b"ustar\0" || !matches!(h[156], b'0' | 0) || h[345] != 0 {
            return Err(malformed(
                at,
                "not a ustar regular file (a link, a device, an extended header or a path prefix)",
            ));
        }
        let end = h[..100].iter().position(|&b| b == 0).unwrap_or(100);
        let path = std::str::from_utf8(&h[..end])
            .map_err(|_| malformed(at, "a path that is not UTF-8"))?
            .to_string();
        if path.is_empty()
            || path.starts_with('/')
            || path
                .split('/')
                .any(|p| p.is_empty() || p == "." || p == "..")
        {
            return Err(malformed(
                at,
                &format!("path {path:?} is not a plain relative path"),
            ));
        }
        let size = octal(&h[124..136]).ok_or_else(|| malformed(at, "no size"))?;
        Ok(Some(Header { path, size }))
    }

    /// The bytes of the entry `next_entry` returned, hashed as they are read.
    pub fn data(&mut self, h: &Header) -> Data<'_, R> {
        Data {
            what: h.path.clone(),
            reader: self,
            left: h.size,
            pad: (BLOCK as u64 - h.size % BLOCK as u64) % BLOCK as u64,
            hash: Sha256::new(),
        }
    }

    /// Skips the entry `next_entry` returned, returning its SHA-256.
    pub fn skip(&mut self, h: &Header) -> Result<String, ArchiveError> {
        self.data(h).finish()
    }
}

fn malformed(offset: u64, what: &str) -> ArchiveError {
    ArchiveError::Malformed {
        offset,
        what: what.to_string(),
    }
}

/// A ustar number: octal digits, padded with spaces or NULs.
fn octal(field: &[u8]) -> Option<u64> {
    let s = std::str::from_utf8(field).ok()?;
    let s = s.trim_matches(|c| c == ' ' || c == '\0');
    if s.is_empty() {
        return None;
    }
    u64::from_str_radix(s, 8).ok()
}

/// One entry's bytes; `Read` them, then [`Data::finish`].
pub struct Data<'a, R: Read> {
    what: String,
    reader: &'a mut Reader<R>,
    left: u64,
    pad: u64,
    hash: Sha256,
}

impl<R: Read> Data<'_, R> {
    /// Bytes of the entry not read yet.
    pub fn left(&self) -> u64 {
        self.left
    }

    /// Reads exactly `buf.len()` bytes of the entry (a truncated archive is an error).
    pub fn fill(&mut self, buf: &mut [u8]) -> Result<(), ArchiveError> {
        if buf.len() as u64 > self.left {
            return Err(ArchiveError::Malformed {
                offset: self.reader.offset,
                what: format!("{}: a record runs past the entry's end", self.what),
            });
        }
        let what = self.what.clone();
        self.reader.fill(buf, &what)?;
        self.hash.update(&*buf);
        self.left -= buf.len() as u64;
        Ok(())
    }

    /// Reads the rest of the entry and its padding; returns the entry's SHA-256.
    pub fn finish(mut self) -> Result<String, ArchiveError> {
        let mut buf = vec![0u8; 64 << 10];
        while self.left > 0 {
            let n = self.left.min(buf.len() as u64) as usize;
            self.fill(&mut buf[..n])?;
        }
        let mut pad = [0u8; BLOCK];
        let what = format!("{}'s padding", self.what);
        self.reader.fill(&mut pad[..self.pad as usize], &what)?;
        Ok(hex(&self.hash.finalize()))
    }
}

/// A verified archive: its manifest's bytes (its hash checked) and its entries (each hash
/// checked against the manifest's list, which names every entry and no other).
#[derive(Debug)]
pub struct Verified {
    /// `manifest.json`'s bytes.
    pub manifest: Vec<u8>,
    /// The entries, in archive order (without the manifest and its hash).
    pub entries: Vec<Entry>,
}

#[derive(serde::Deserialize)]
struct Listed {
    entries: Vec<Entry>,
}

/// Reads the whole archive: every entry hashed, the manifest's hash checked, and the manifest's
/// list of entries compared with what was read (names, sizes, hashes, order).
pub fn verify<R: Read>(inp: R) -> Result<Verified, ArchiveError> {
    let mut r = Reader::new(inp);
    let mut seen = Vec::new();
    let mut manifest: Option<Vec<u8>> = None;
    let mut sum: Option<String> = None;
    while let Some(h) = r.next_entry()? {
        if sum.is_some() {
            return Err(ArchiveError::Manifest(format!(
                "{} follows the manifest's hash",
                h.path
            )));
        }
        if h.path == MANIFEST || h.path == MANIFEST_SUM {
            if h.size > MAX_MANIFEST_BYTES {
                return Err(ArchiveError::Manifest(format!(
                    "{}: {} bytes, most {MAX_MANIFEST_BYTES}",
                    h.path, h.size
                )));
            }
            let mut bytes = vec![0u8; h.size as usize];
            let mut d = r.data(&h);
            d.fill(&mut bytes)?;
            d.finish()?;
            if h.path == MANIFEST {
                manifest = Some(bytes);
            } else {
                sum = Some(String::from_utf8_lossy(&bytes).trim().to_string());
            }
            continue;
        }
        if manifest.is_some() {
            return Err(ArchiveError::Manifest(format!(
                "{} follows the manifest",
                h.path
            )));
        }
        let sha256 = r.skip(&h)?;
        seen.push(Entry {
            path: h.path,
            bytes: h.size,
            sha256,
        });
    }
    let (Some(manifest), Some(sum)) = (manifest, sum) else {
        return Err(ArchiveError::Manifest(
            "no manifest (or no manifest hash) before the end marker: not a complete mocapdb backup".into(),
        ));
    };
    let found = hex(&Sha256::digest(&manifest));
    if found != sum {
        return Err(ArchiveError::Digest {
            path: MANIFEST.into(),
            expected: sum,
            found,
        });
    }
    let listed: Listed = serde_json::from_slice(&manifest)
        .map_err(|e| ArchiveError::Manifest(format!("manifest.json does not parse: {e}")))?;
    check_listed(&listed.entries, &seen)?;
    Ok(Verified {
        manifest,
        entries: seen,
    })
}

/// The manifest's list against the entries read.
fn check_listed(listed: &[Entry], seen: &[Entry]) -> Result<(), ArchiveError> {
    for (i, s) in seen.iter().enumerate() {
        let Some(l) = listed.get(i) else {
            return Err(ArchiveError::Manifest(format!(
                "{} is not in the manifest",
                s.path
            )));
        };
        if l.path != s.path || l.bytes != s.bytes {
            return Err(ArchiveError::Manifest(format!(
                "entry {i} is {} ({} bytes); the manifest lists {} ({} bytes)",
                s.path, s.bytes, l.path, l.bytes
            )));
        }
        if l.sha256 != s.sha256 {
            return Err(ArchiveError::Digest {
                path: s.path.clone(),
                expected: l.sha256.clone(),
                found: s.sha256.clone(),
            });
        }
    }
    if let Some(l) = listed.get(seen.len()) {
        return Err(ArchiveError::Manifest(format!(
            "the manifest lists {} entries, the archive holds {}: {} is missing",
            listed.len(),
            seen.len(),
            l.path
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Vec<u8> {
        let mut w = Writer::new(Vec::new());
        w.add_bytes("a/one.bin", b"hello").unwrap();
        w.add_bytes("a/two.bin", &vec![7u8; 1000]).unwrap();
        let manifest = serde_json::to_vec(&serde_json::json!({ "entries": w.entries() })).unwrap();
        w.finish(&manifest).unwrap()
    }

    #[test]
    fn an_archive_reads_back_and_each_damage_is_named() {
        let bytes = sample();
        assert_eq!(bytes.len() % BLOCK, 0);
        let v = verify(&bytes[..]).unwrap();
        assert_eq!(v.entries.len(), 2);
        assert_eq!(v.entries[1].bytes, 1000);
        // Cut anywhere: truncated (or, cut at an entry boundary, no manifest).
        for cut in [10, 512, 1024, 1500, bytes.len() - 1024, bytes.len() - 1] {
            let e = verify(&bytes[..cut]).unwrap_err();
            assert!(
                matches!(e, ArchiveError::Truncated { .. }),
                "cut {cut}: {e}"
            );
        }
        // A byte of an entry's data altered: its hash no longer matches.
        let mut altered = bytes.clone();
        altered[512 + 1] ^= 1;
        let e = verify(&altered[..]).unwrap_err();
        assert!(
            matches!(e, ArchiveError::Digest { ref path, .. } if path == "a/one.bin"),
            "{e}"
        );
        // A header byte altered: its checksum fails.
        let mut altered = bytes.clone();
        altered[3] ^= 1;
        let e = verify(&altered[..]).unwrap_err();
        assert!(matches!(e, ArchiveError::Malformed { .. }), "{e}");
    }

    #[test]
    fn octal_sizes_and_checksums_are_what_tar_writes() {
        let h = header("x", 0o1234).unwrap();
        assert_eq!(&h[124..136], b"00000001234\0");
        assert_eq!(
            octal(&h[148..156]).unwrap(),
            h.iter()
                .enumerate()
                .map(|(i, &b)| if (148..156).contains(&i) {
                    32
                } else {
                    b as u64
                })
                .sum::<u64>()
        );
        assert!(header(&"p".repeat(101), 1).is_err());
    }
}
