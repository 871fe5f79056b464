//! Entropy coding of the stream's sections, behind one pair of traits: a [`Sink`] the encoder
//! writes binary decisions, integers and symbols to, and a [`Source`] the decoder reads them
//! from.
//!
//! [`RangeEncoder`]/[`RangeDecoder`] are an adaptive binary range coder (LZMA style: 12-bit
//! probabilities, shift-5 adaptation, carry propagation through a cache byte), with a context per
//! syntax element ([`Bit`], and [`IntCtx`] for an integer channel: a zero flag, a sign, Elias-gamma
//! length bits, the leading mantissa bit, the rest sent directly). [`ByteSink`]/[`ByteSource`]
//! write the same symbols as bytes for zstd ([`Entropy::Zstd`](super::Entropy::Zstd)): flags as
//! bytes, integers as zigzag LEB128. Nothing here knows the frame syntax.

use super::error::{corrupt, CodecError};

/// Integer magnitudes are below `2^MAX_LEN`.
const MAX_LEN: usize = 48;
const PROB_BITS: u32 = 12;
const PROB_ONE: u32 = 1 << PROB_BITS;
const MOVE_BITS: u32 = 5;

/// An adaptive binary context: the probability of a 0, in 1/4096, and how many decisions it
/// has seen (up to [`WARM`]).
#[derive(Clone, Copy)]
pub(super) struct Bit(u16, u8);

impl Default for Bit {
    fn default() -> Bit {
        Bit((PROB_ONE / 2) as u16, 0)
    }
}

/// Decisions after which a context adapts at the steady rate (`MOVE_BITS`) under
/// [`Adapt::Warming`].
const WARM: u8 = 15;
/// The probability range the steady rate keeps to (a rate-5 context never leaves it): warming
/// contexts are held in it too, so a decision always costs at least 0.01 bit (what the decoder's
/// work limit assumes).
const P_MIN: u16 = (1 << MOVE_BITS) - 1;
const P_MAX: u16 = (PROB_ONE - (1 << MOVE_BITS) + 1) as u16;

/// How contexts adapt. `Steady` (formats 1 and 2): every decision moves the probability 1/32 of
/// the way. `Warming` (format 3): a context's first decisions move it further (1/2, then 1/4,
/// 1/8, 1/16 after 1, 3 and 7 decisions, 1/32 from the 15th on), close to counting, so a key
/// frame and a short take do not pay for starting every context at p = 1/2.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(super) enum Adapt {
    Steady,
    Warming,
}

impl Adapt {
    pub fn of_version(version: u32) -> Adapt {
        if version >= 3 {
            Adapt::Warming
        } else {
            Adapt::Steady
        }
    }
}

/// The adaptation shift of a context that has seen `n` decisions (up to [`WARM`]), per
/// [`Adapt`]: `Steady` always 5; `Warming` `1 + ⌊log2(n + 1)⌋` before [`WARM`] decisions, 5
/// from then on.
const SHIFTS: [[u8; WARM as usize + 1]; 2] = [
    [MOVE_BITS as u8; WARM as usize + 1],
    [1, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 4, 4, 4, 4, MOVE_BITS as u8],
];

impl Adapt {
    #[inline(always)]
    fn shifts(self) -> &'static [u8; WARM as usize + 1] {
        &SHIFTS[(self == Adapt::Warming) as usize]
    }
}

impl Bit {
    /// The probability after coding `one`, as the definition [`Bit::update_reference`] says,
    /// without a branch on the decision (the coder's decisions are often unpredictable: a
    /// mispredicted branch per decision was most of the range decoder's time). The steady rate
    /// keeps `p` within `[P_MIN, P_MAX]` by itself, so clamping every update changes nothing
    /// there (`tests::the_branchless_update_is_the_reference_update`).
    #[inline(always)]
    fn update(&mut self, one: bool, shifts: &[u8; WARM as usize + 1]) {
        let n = self.1.min(WARM);
        let shift = shifts[n as usize] as u32;
        let p = self.0 as u32;
        let down = p - (p >> shift);
        let up = p + ((PROB_ONE - p) >> shift);
        let p = if one { down } else { up };
        self.0 = (p as u16).clamp(P_MIN, P_MAX);
        self.1 = n + (n < WARM) as u8;
    }

    /// The update as formats 1 to 3 define it (the reference [`Bit::update`] keeps to).
    #[cfg(test)]
    fn update_reference(&mut self, one: bool, adapt: Adapt) {
        let n = self.1;
        if adapt == Adapt::Steady || n >= WARM {
            // The steady rate keeps p within [P_MIN, P_MAX] by itself.
            if one {
                self.0 -= self.0 >> MOVE_BITS;
            } else {
                self.0 += ((PROB_ONE - self.0 as u32) >> MOVE_BITS) as u16;
            }
            return;
        }
        let shift = 1 + (n as u32 + 1).ilog2();
        self.1 = n + 1;
        if one {
            self.0 -= self.0 >> shift;
        } else {
            self.0 += ((PROB_ONE - self.0 as u32) >> shift) as u16;
        }
        self.0 = self.0.clamp(P_MIN, P_MAX);
    }
}

/// Contexts of one integer channel: zero flag (by whether the last value was zero), sign,
/// Elias-gamma length bits and the leading mantissa bit per length.
#[derive(Clone)]
pub(super) struct IntCtx {
    zero: [Bit; 2],
    sign: [Bit; 3],
    len: [Bit; MAX_LEN],
    top: [Bit; MAX_LEN],
    last: i64,
}

impl Default for IntCtx {
    fn default() -> IntCtx {
        IntCtx {
            zero: [Bit::default(); 2],
            sign: [Bit::default(); 3],
            len: [Bit::default(); MAX_LEN],
            top: [Bit::default(); MAX_LEN],
            last: 0,
        }
    }
}

impl IntCtx {
    fn sign_ctx(&self) -> usize {
        match self.last.signum() {
            -1 => 0,
            0 => 1,
            _ => 2,
        }
    }
}

/// Where the encoder writes symbols.
pub(super) trait Sink {
    /// The syntax section the following symbols belong to (a coder shared by every section
    /// counts each one's cost apart; one coder per section ignores it).
    fn section(&mut self, _section: usize) {}
    fn bit(&mut self, ctx: &mut Bit, one: bool);
    fn int(&mut self, ctx: &mut IntCtx, v: i64);
    /// An integer whose sign is coded in `sign` instead of the channel's own sign contexts.
    fn int_sign(&mut self, ctx: &mut IntCtx, _sign: &mut Bit, v: i64) {
        self.int(ctx, v)
    }
    /// `v < 2^nbits` through a binary tree of `2^nbits` contexts.
    fn symbol(&mut self, tree: &mut [Bit], nbits: u32, v: u32);
    /// Bits written per section so far, when the sink counts them.
    fn costs(&self) -> Option<[f64; COST_SECTIONS]> {
        None
    }
    fn finish(self) -> Vec<u8>;
}

/// Where the decoder reads them.
pub(super) trait Source {
    fn bit(&mut self, ctx: &mut Bit) -> Result<bool, CodecError>;
    fn int(&mut self, ctx: &mut IntCtx) -> Result<i64, CodecError>;
    /// See [`Sink::int_sign`].
    fn int_sign(&mut self, ctx: &mut IntCtx, _sign: &mut Bit) -> Result<i64, CodecError> {
        self.int(ctx)
    }
    fn symbol(&mut self, tree: &mut [Bit], nbits: u32) -> Result<u32, CodecError>;
    /// Errors unless the section was consumed exactly.
    fn done(&self) -> Result<(), CodecError>;
}

/// Sections whose cost a [`RangeEncoder`] counts apart.
pub(super) const COST_SECTIONS: usize = 8;

pub(super) struct RangeEncoder {
    low: u64,
    range: u32,
    cache: u8,
    pending: u64,
    out: Vec<u8>,
    /// Information written per section, in units of 2^-[`COST_FRAC`] bit, and the section
    /// being written.
    cost: [u64; COST_SECTIONS],
    section: usize,
    shifts: &'static [u8; WARM as usize + 1],
    costs: &'static [u32],
}

/// Fraction bits of the encoder's cost counts: integers, so counting a decision is an integer
/// add (the f64 sum it replaced, one dependent add through memory a decision, was a third of
/// the encoder's coding time); a block's count stays far below 2^64 (at most 12·2^24 a
/// decision).
const COST_FRAC: u32 = 24;

/// `-log2(p / 4096)` for every 12-bit probability `p`, in units of 2^-[`COST_FRAC`] bit.
fn cost_table() -> &'static [u32] {
    static T: std::sync::OnceLock<Vec<u32>> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        (0..=PROB_ONE)
            .map(|p| {
                let bits = -((p.max(1) as f64) / PROB_ONE as f64).log2();
                (bits * (1u64 << COST_FRAC) as f64).round() as u32
            })
            .collect()
    })
}

impl RangeEncoder {
    /// A coder whose contexts adapt as format `version`'s do.
    pub fn new(version: u32) -> RangeEncoder {
        RangeEncoder {
            shifts: Adapt::of_version(version).shifts(),
            costs: cost_table(),
            low: 0,
            range: 0xFFFF_FFFF,
            cache: 0,
            pending: 1,
            out: Vec::new(),
            cost: [0; COST_SECTIONS],
            section: 0,
        }
    }
    fn shift_low(&mut self) {
        if self.low < 0xFF00_0000 || self.low >= 1 << 32 {
            let carry = (self.low >> 32) as u8;
            let mut c = self.cache;
            loop {
                self.out.push(c.wrapping_add(carry));
                c = 0xFF;
                self.pending -= 1;
                if self.pending == 0 {
                    break;
                }
            }
            self.cache = (self.low >> 24) as u8;
        }
        self.pending += 1;
        self.low = (self.low & 0x00FF_FFFF) << 8;
    }
    /// One decision, without a branch on it (see [`Bit::update`]).
    #[inline(always)]
    fn encode(&mut self, ctx: &mut Bit, one: bool) {
        let p0 = ctx.0 as u32;
        let bound = (self.range >> PROB_BITS) * p0;
        let p = if one { PROB_ONE - p0 } else { p0 };
        self.cost[self.section] += self.costs[p as usize] as u64;
        let mask = 0u32.wrapping_sub(one as u32);
        self.low += (bound & mask) as u64;
        self.range = if one { self.range - bound } else { bound };
        ctx.update(one, self.shifts);
        while self.range < 1 << 24 {
            self.range <<= 8;
            self.shift_low();
        }
    }
    fn direct(&mut self, v: u64, nbits: u32) {
        self.cost[self.section] += (nbits as u64) << COST_FRAC;
        for i in (0..nbits).rev() {
            self.range >>= 1;
            if (v >> i) & 1 == 1 {
                self.low += self.range as u64;
            }
            while self.range < 1 << 24 {
                self.range <<= 8;
                self.shift_low();
            }
        }
    }
}

impl Sink for RangeEncoder {
    fn section(&mut self, section: usize) {
        self.section = section.min(COST_SECTIONS - 1);
    }
    fn costs(&self) -> Option<[f64; COST_SECTIONS]> {
        Some(self.cost.map(|c| c as f64 / (1u64 << COST_FRAC) as f64))
    }
    #[inline(always)]
    fn bit(&mut self, ctx: &mut Bit, one: bool) {
        self.encode(ctx, one);
    }
    fn int(&mut self, ctx: &mut IntCtx, v: i64) {
        self.int_with(ctx, None, v)
    }
    fn int_sign(&mut self, ctx: &mut IntCtx, sign: &mut Bit, v: i64) {
        self.int_with(ctx, Some(sign), v)
    }
    fn symbol(&mut self, tree: &mut [Bit], nbits: u32, v: u32) {
        let mut node = 1usize;
        for i in (0..nbits).rev() {
            let b = (v >> i) & 1 == 1;
            self.encode(&mut tree[node], b);
            node = 2 * node + b as usize;
        }
    }
    fn finish(mut self) -> Vec<u8> {
        for _ in 0..5 {
            self.shift_low();
        }
        // The first byte of an LZMA-style range coder is always 0: the decoder assumes it.
        debug_assert_eq!(self.out.first(), Some(&0));
        self.out.remove(0);
        self.out
    }
}

impl RangeEncoder {
    fn int_with(&mut self, ctx: &mut IntCtx, sign: Option<&mut Bit>, v: i64) {
        let z = (ctx.last == 0) as usize;
        self.encode(&mut ctx.zero[z], v != 0);
        if v != 0 {
            let s = ctx.sign_ctx();
            match sign {
                Some(b) => self.encode(b, v < 0),
                None => self.encode(&mut ctx.sign[s], v < 0),
            }
            let m = v.unsigned_abs();
            let n = 63 - m.leading_zeros() as usize;
            debug_assert!(n < MAX_LEN);
            for i in 0..n {
                self.encode(&mut ctx.len[i], true);
            }
            if n + 1 < MAX_LEN {
                self.encode(&mut ctx.len[n], false);
            }
            if n >= 1 {
                self.encode(&mut ctx.top[n], (m >> (n - 1)) & 1 == 1);
                self.direct(m, n as u32 - 1);
            }
        }
        ctx.last = v;
    }
}

pub(super) struct RangeDecoder<'a> {
    data: &'a [u8],
    pos: usize,
    range: u32,
    code: u32,
    shifts: &'static [u8; WARM as usize + 1],
}

impl<'a> RangeDecoder<'a> {
    /// A decoder of a section written by format `version`.
    pub fn new(data: &'a [u8], version: u32) -> Result<RangeDecoder<'a>, CodecError> {
        if data.len() < 4 {
            return Err(corrupt("entropy-coded section shorter than 4 bytes"));
        }
        let code = u32::from_be_bytes(data[..4].try_into().expect("4 bytes"));
        Ok(RangeDecoder {
            data,
            pos: 4,
            range: 0xFFFF_FFFF,
            code,
            shifts: Adapt::of_version(version).shifts(),
        })
    }
    #[inline(always)]
    fn normalize(&mut self) -> Result<(), CodecError> {
        while self.range < 1 << 24 {
            let b = *self
                .data
                .get(self.pos)
                .ok_or_else(|| corrupt("entropy-coded section ends early"))?;
            self.pos += 1;
            self.range <<= 8;
            self.code = (self.code << 8) | b as u32;
        }
        Ok(())
    }
    /// One decision, without a branch on it (see [`Bit::update`]): inlined into every
    /// syntax element (a call per decision before).
    #[inline(always)]
    fn decode(&mut self, ctx: &mut Bit) -> Result<bool, CodecError> {
        let bound = (self.range >> PROB_BITS) * ctx.0 as u32;
        let one = self.code >= bound;
        let mask = 0u32.wrapping_sub(one as u32);
        self.code -= bound & mask;
        self.range = if one { self.range - bound } else { bound };
        ctx.update(one, self.shifts);
        self.normalize()?;
        Ok(one)
    }
    fn direct(&mut self, nbits: u32) -> Result<u64, CodecError> {
        let mut v = 0u64;
        for _ in 0..nbits {
            self.range >>= 1;
            let one = self.code >= self.range;
            self.code -= self.range & 0u32.wrapping_sub(one as u32);
            v = (v << 1) | one as u64;
            self.normalize()?;
        }
        Ok(v)
    }
}

impl Source for RangeDecoder<'_> {
    #[inline(always)]
    fn bit(&mut self, ctx: &mut Bit) -> Result<bool, CodecError> {
        self.decode(ctx)
    }
    fn int(&mut self, ctx: &mut IntCtx) -> Result<i64, CodecError> {
        self.int_with(ctx, None)
    }
    fn int_sign(&mut self, ctx: &mut IntCtx, sign: &mut Bit) -> Result<i64, CodecError> {
        self.int_with(ctx, Some(sign))
    }
    fn symbol(&mut self, tree: &mut [Bit], nbits: u32) -> Result<u32, CodecError> {
        let mut node = 1usize;
        for _ in 0..nbits {
            let b = self.decode(&mut tree[node])?;
            node = 2 * node + b as usize;
        }
        Ok((node - (1 << nbits)) as u32)
    }
    fn done(&self) -> Result<(), CodecError> {
        if self.pos == self.data.len() {
            Ok(())
        } else {
            Err(corrupt(format!(
                "entropy-coded section has {} unused bytes",
                self.data.len() - self.pos
            )))
        }
    }
}

impl RangeDecoder<'_> {
    fn int_with(&mut self, ctx: &mut IntCtx, sign: Option<&mut Bit>) -> Result<i64, CodecError> {
        let z = (ctx.last == 0) as usize;
        let v = if self.decode(&mut ctx.zero[z])? {
            let s = ctx.sign_ctx();
            let neg = match sign {
                Some(b) => self.decode(b)?,
                None => self.decode(&mut ctx.sign[s])?,
            };
            let mut n = 0usize;
            while n + 1 < MAX_LEN && self.decode(&mut ctx.len[n])? {
                n += 1;
            }
            let mut m = 1u64;
            if n >= 1 {
                m = (m << 1) | self.decode(&mut ctx.top[n])? as u64;
                m = (m << (n - 1)) | self.direct(n as u32 - 1)?;
            }
            let m = m as i64;
            if neg {
                -m
            } else {
                m
            }
        } else {
            0
        };
        ctx.last = v;
        Ok(v)
    }
}

/// Byte symbols for zstd.
pub(super) struct ByteSink(pub Vec<u8>);

impl ByteSink {
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }
}

impl Sink for ByteSink {
    fn bit(&mut self, _: &mut Bit, one: bool) {
        self.0.push(one as u8);
    }
    fn int(&mut self, _: &mut IntCtx, v: i64) {
        self.varint(((v << 1) ^ (v >> 63)) as u64);
    }
    fn symbol(&mut self, _: &mut [Bit], _: u32, v: u32) {
        self.varint(v as u64);
    }
    fn finish(self) -> Vec<u8> {
        self.0
    }
}

pub(super) struct ByteSource {
    data: Vec<u8>,
    pos: usize,
}

impl ByteSource {
    pub fn new(data: Vec<u8>) -> ByteSource {
        ByteSource { data, pos: 0 }
    }
    fn byte(&mut self) -> Result<u8, CodecError> {
        let b = *self
            .data
            .get(self.pos)
            .ok_or_else(|| corrupt("section ends early"))?;
        self.pos += 1;
        Ok(b)
    }
    fn varint(&mut self) -> Result<u64, CodecError> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = self.byte()?;
            v |= ((b & 0x7F) as u64) << shift;
            if b < 0x80 {
                return Ok(v);
            }
        }
        Err(corrupt("varint longer than 10 bytes"))
    }
}

impl Source for ByteSource {
    fn bit(&mut self, _: &mut Bit) -> Result<bool, CodecError> {
        match self.byte()? {
            0 => Ok(false),
            1 => Ok(true),
            b => Err(corrupt(format!("flag byte {b}"))),
        }
    }
    fn int(&mut self, _: &mut IntCtx) -> Result<i64, CodecError> {
        let z = self.varint()?;
        Ok(((z >> 1) as i64) ^ -((z & 1) as i64))
    }
    fn symbol(&mut self, _: &mut [Bit], nbits: u32) -> Result<u32, CodecError> {
        let v = self.varint()?;
        if v >> nbits != 0 {
            return Err(corrupt("symbol out of range"));
        }
        Ok(v as u32)
    }
    fn done(&self) -> Result<(), CodecError> {
        if self.pos == self.data.len() {
            Ok(())
        } else {
            Err(corrupt("section has unused bytes"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A xorshift stream of (kind, value): bits, signed integers up to 2^44, 6-bit symbols.
    fn symbols(seed: u64, n: usize) -> Vec<(u8, i64)> {
        let mut rng = seed;
        let mut next = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            rng
        };
        (0..n)
            .map(|_| {
                let kind = (next() % 3) as u8;
                let v = match kind {
                    0 => (next() % 7 == 0) as i64,
                    1 => {
                        let mag = next() % (1 << (next() % 44));
                        if next() % 2 == 0 {
                            mag as i64
                        } else {
                            -(mag as i64)
                        }
                    }
                    _ => (next() % 37) as i64,
                };
                (kind, v)
            })
            .collect()
    }

    fn write<S: Sink>(mut s: S, vals: &[(u8, i64)]) -> Vec<u8> {
        let (mut b, mut ic, mut tree) =
            (Bit::default(), IntCtx::default(), vec![Bit::default(); 64]);
        for &(k, v) in vals {
            match k {
                0 => s.bit(&mut b, v == 1),
                1 => s.int(&mut ic, v),
                _ => s.symbol(&mut tree, 6, v as u32),
            }
        }
        s.finish()
    }

    fn read<S: Source>(s: &mut S, vals: &[(u8, i64)]) -> Result<Vec<i64>, CodecError> {
        let (mut b, mut ic, mut tree) =
            (Bit::default(), IntCtx::default(), vec![Bit::default(); 64]);
        vals.iter()
            .map(|&(k, _)| {
                Ok(match k {
                    0 => s.bit(&mut b)? as i64,
                    1 => s.int(&mut ic)?,
                    _ => s.symbol(&mut tree, 6)? as i64,
                })
            })
            .collect()
    }

    #[test]
    fn range_coder_round_trips_bits_ints_and_symbols() {
        for trial in 0..50u64 {
            let vals = symbols(12345 + trial, (trial as usize * 613) % 3000);
            let version = 2 + (trial % 2) as u32;
            let bytes = write(RangeEncoder::new(version), &vals);
            let mut dec = RangeDecoder::new(&bytes, version).unwrap();
            let got = read(&mut dec, &vals).unwrap();
            for (g, &(_, v)) in got.iter().zip(&vals) {
                assert_eq!(*g, v, "trial {trial}");
            }
            dec.done().unwrap();
        }
    }

    #[test]
    fn warming_contexts_code_a_short_skewed_run_in_fewer_bytes_and_stay_in_range() {
        // 200 decisions, one in 20 a 1: a rate-1/32 context needs ~60 decisions to get there.
        let vals: Vec<(u8, i64)> = (0..200).map(|i| (0, (i % 20 == 7) as i64)).collect();
        let steady = write(RangeEncoder::new(2), &vals).len();
        let warming = write(RangeEncoder::new(3), &vals).len();
        assert!(warming < steady, "warming {warming} bytes, steady {steady}");
        let mut b = Bit::default();
        for _ in 0..10_000 {
            b.update(false, Adapt::Warming.shifts());
        }
        assert_eq!(b.0, P_MAX);
        for _ in 0..10_000 {
            b.update(true, Adapt::Warming.shifts());
        }
        assert_eq!(b.0, P_MIN);
    }

    #[test]
    fn the_branchless_update_is_the_reference_update() {
        // Every probability a context can hold, every count, both decisions, both rates: the
        // same probability after (and the same count while warming; a steady context's count
        // is never read).
        for adapt in [Adapt::Steady, Adapt::Warming] {
            for p in P_MIN..=P_MAX {
                for n in 0..=WARM {
                    for one in [false, true] {
                        let (mut a, mut b) = (Bit(p, n), Bit(p, n));
                        a.update(one, adapt.shifts());
                        b.update_reference(one, adapt);
                        assert_eq!(a.0, b.0, "{adapt:?} p {p} n {n} one {one}");
                        if adapt == Adapt::Warming {
                            assert_eq!(a.1, b.1, "{adapt:?} p {p} n {n} one {one}");
                        }
                    }
                }
            }
        }
        // Long random runs from the initial state stay in step too.
        let mut rng = 0x9E37_79B9_7F4A_7C15u64;
        for adapt in [Adapt::Steady, Adapt::Warming] {
            let (mut a, mut b) = (Bit::default(), Bit::default());
            for _ in 0..100_000 {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                let one = rng % 7 < (rng >> 32) % 7;
                a.update(one, adapt.shifts());
                b.update_reference(one, adapt);
                assert_eq!(a.0, b.0);
            }
        }
    }

    #[test]
    fn the_branchless_decoder_reads_what_a_branching_one_wrote() {
        // A reference coder written as formats 1 to 3 define it (a branch per decision, the
        // reference update): the branchless encoder writes its bytes, and the branchless decoder
        // reads them back.
        for version in [2u32, 3] {
            let adapt = Adapt::of_version(version);
            let vals = symbols(4242 + version as u64, 5000);
            let mut reference = ReferenceEncoder::new(adapt);
            let mut ctx = [Bit::default(); 8];
            let mut bits = Vec::new();
            for (i, &(_, v)) in vals.iter().enumerate() {
                let one = v & 1 == 1;
                reference.encode(&mut ctx[i % 8], one);
                bits.push(one);
            }
            let want = reference.finish();
            let mut enc = RangeEncoder::new(version);
            let mut ctx = [Bit::default(); 8];
            for (i, &one) in bits.iter().enumerate() {
                enc.bit(&mut ctx[i % 8], one);
            }
            assert_eq!(enc.finish(), want, "version {version}");
            let mut dec = RangeDecoder::new(&want, version).unwrap();
            let mut ctx = [Bit::default(); 8];
            for (i, &one) in bits.iter().enumerate() {
                assert_eq!(dec.bit(&mut ctx[i % 8]).unwrap(), one, "decision {i}");
            }
            dec.done().unwrap();
        }
    }

    /// The range encoder's decision as it was written before the branchless one (its carry and
    /// output are the encoder's own, unchanged).
    struct ReferenceEncoder {
        inner: RangeEncoder,
        adapt: Adapt,
    }

    impl ReferenceEncoder {
        fn new(adapt: Adapt) -> Self {
            ReferenceEncoder {
                inner: RangeEncoder::new(3),
                adapt,
            }
        }
        fn encode(&mut self, ctx: &mut Bit, one: bool) {
            let e = &mut self.inner;
            let bound = (e.range >> PROB_BITS) * ctx.0 as u32;
            if one {
                e.low += bound as u64;
                e.range -= bound;
            } else {
                e.range = bound;
            }
            ctx.update_reference(one, self.adapt);
            while e.range < 1 << 24 {
                e.range <<= 8;
                e.shift_low();
            }
        }
        fn finish(self) -> Vec<u8> {
            self.inner.finish()
        }
    }

    #[test]
    fn byte_symbols_round_trip_bits_ints_and_symbols() {
        for trial in 0..20u64 {
            let vals = symbols(777 + trial, (trial as usize * 97) % 2000);
            let mut src = ByteSource::new(write(ByteSink(Vec::new()), &vals));
            let got = read(&mut src, &vals).unwrap();
            assert!(
                got.iter().zip(&vals).all(|(g, v)| *g == v.1),
                "trial {trial}"
            );
            src.done().unwrap();
        }
    }

    #[test]
    fn a_truncated_or_padded_section_is_an_error_not_a_panic() {
        let vals = symbols(99, 2000);
        let bytes = write(RangeEncoder::new(3), &vals);
        assert!(RangeDecoder::new(&bytes[..3], 3).is_err());
        let mut short = RangeDecoder::new(&bytes[..bytes.len() / 2], 3).unwrap();
        assert!(read(&mut short, &vals).is_err());
        let mut padded = bytes.clone();
        padded.push(0);
        let mut dec = RangeDecoder::new(&padded, 3).unwrap();
        read(&mut dec, &vals).unwrap();
        assert!(dec.done().is_err());

        let bytes = write(ByteSink(Vec::new()), &vals);
        let mut short = ByteSource::new(bytes[..bytes.len() / 2].to_vec());
        assert!(read(&mut short, &vals).is_err());
        let mut bad_flag = ByteSource::new(vec![2]);
        assert!(bad_flag.bit(&mut Bit::default()).is_err());
        let mut wide = ByteSource::new(vec![64]);
        assert!(wide.symbol(&mut [], 6).is_err());
        let mut long = ByteSource::new(vec![0x80; 11]);
        assert!(long.int(&mut IntCtx::default()).is_err());
    }
}
