//! The one 64-bit FNV hash the crate keeps: [`Fnv64`], the FNV-1a offset basis and prime, fed
//! bytes (a model file's fingerprint in the store) or whole words (the codec's fingerprint of
//! what decoding depends on). Both outputs are stored (in stores and in every compressed
//! stream), so neither may change.

/// FNV-1a, 64 bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fnv64(u64);

const OFFSET_BASIS: u64 = 0xcbf2_9ce4_8422_2325;
const PRIME: u64 = 0x0000_0100_0000_01b3;

impl Default for Fnv64 {
    fn default() -> Self {
        Fnv64::new()
    }
}

impl Fnv64 {
    /// A hash of nothing yet (the offset basis).
    pub fn new() -> Fnv64 {
        Fnv64(OFFSET_BASIS)
    }

    /// Feeds `bytes` one at a time: plain FNV-1a.
    pub fn bytes(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(PRIME);
        }
    }

    /// Feeds one 64-bit word in a single FNV-1a step, then folds the high bits down
    /// (`h ^= h >> 29`), so that words differing only in high bits still spread.
    pub fn word(&mut self, w: u64) {
        self.0 = (self.0 ^ w).wrapping_mul(PRIME);
        self.0 ^= self.0 >> 29;
    }

    /// The hash.
    pub fn finish(self) -> u64 {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytes_are_fnv_1a_64() {
        // The published FNV-1a 64 test vectors.
        let of = |b: &[u8]| {
            let mut h = Fnv64::new();
            h.bytes(b);
            h.finish()
        };
        assert_eq!(of(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(of(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(of(b"foobar"), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn words_hash_as_the_codec_always_did() {
        // Pinned: the codec's fingerprint is in every stored stream.
        let mut h = Fnv64::new();
        for w in [3u64, 0x4142, u64::MAX, 0] {
            h.word(w);
        }
        assert_eq!(h.finish(), WORDS_PINNED);
    }

    const WORDS_PINNED: u64 = 0xd1de128e2520b412;
}
