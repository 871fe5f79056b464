//! The envelope shared by mocapdb's binary files (the model file, compressed takes):
//! magic (8 bytes) | format version `u32` | payload length `u64` | CRC-32 of the payload `u32` |
//! payload, little-endian. [`open`] tells apart a file of another kind, a truncated one, a newer
//! or older format, a corrupt one; each file type maps these to its own error.

/// Bytes before the payload.
pub const HEADER: usize = 8 + 4 + 8 + 4;

/// Why [`open`] refused a file's envelope.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameError {
    /// Not this kind of file.
    BadMagic,
    /// The file ends inside the header (or inside the magic) or before the payload length the
    /// header announces; says how many bytes there are and how many were expected.
    Truncated(String),
    /// The file's format version is above the one this build reads.
    Newer {
        /// Format version in the file.
        found: u32,
        /// Format version this build reads and writes.
        supported: u32,
    },
    /// The file's format version is below the one this build reads.
    Older {
        /// Format version in the file.
        found: u32,
        /// Format version this build reads and writes.
        supported: u32,
    },
    /// Bytes after the payload the header announces.
    Trailing(u64),
    /// The payload's CRC-32 differs from the one in the header.
    Checksum,
}

/// Wraps `payload` in the envelope.
pub fn seal(magic: &[u8; 8], version: u32, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER + payload.len());
    out.extend_from_slice(magic);
    out.extend_from_slice(&version.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// Checks the envelope and returns the payload.
pub fn open<'a>(bytes: &'a [u8], magic: &[u8; 8], version: u32) -> Result<&'a [u8], FrameError> {
    if bytes.len() < 8 || &bytes[..8] != magic {
        if !bytes.is_empty() && bytes.len() < 8 && magic.starts_with(bytes) {
            return Err(FrameError::Truncated(format!(
                "{} bytes, the header alone is {HEADER}",
                bytes.len()
            )));
        }
        return Err(FrameError::BadMagic);
    }
    if bytes.len() < HEADER {
        return Err(FrameError::Truncated(format!(
            "{} bytes, the header alone is {HEADER}",
            bytes.len()
        )));
    }
    let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().expect("4 bytes"));
    let found = u32_at(8);
    if found > version {
        return Err(FrameError::Newer {
            found,
            supported: version,
        });
    }
    if found < version {
        return Err(FrameError::Older {
            found,
            supported: version,
        });
    }
    let len = u64::from_le_bytes(bytes[12..20].try_into().expect("8 bytes"));
    let crc = u32_at(20);
    let payload = &bytes[HEADER..];
    if (payload.len() as u64) < len {
        return Err(FrameError::Truncated(format!(
            "payload is {} bytes, the header says {len}",
            payload.len()
        )));
    }
    if payload.len() as u64 > len {
        return Err(FrameError::Trailing(payload.len() as u64 - len));
    }
    if crc32fast::hash(payload) != crc {
        return Err(FrameError::Checksum);
    }
    Ok(payload)
}
