//! §5.1 motion compression with a guaranteed error bound.
//!
//! The principal functions are [`encode`] and [`decode`]. A take is coded against a trained
//! [`Model`]: every frame whose root markers are present is normalised (§3) by a quantised root
//! trajectory, assigned a leaf, and coded as quantised coefficients on that leaf's `d`-dim basis,
//! plus what the leaf cannot hold: coefficients on a few take-specific motion vectors (a PCA of
//! the motion the leaves miss, stored in the stream) and sparse quantised per-marker corrections.
//! Frames whose root markers are missing are coded in world coordinates. After everything is
//! quantised, every decoded frame's RMS per-marker error (over the markers present in it, world
//! coordinates, mm) is at most ε; [`encode`] proves it by decoding its own output.
//!
//! # How a frame is predicted
//!
//! The decoder keeps the previous decoded pose `x̂ₜ₋₁` (in its local, root-relative frame) and a
//! per-coordinate drift `v`. For a frame in leaf `l` with mean `μ` and orthonormal basis `B`
//! (`d × f`) it forms either
//!
//! * **carry**: `x̂ₜ₋₁ + v + Bᵀ(ĉₜ - ĉ_ref) + Eᵀûₜ`: the motion inside the leaf's subspace comes
//!   from the coefficients (`ĉ_ref` is the previous frame's coefficients in the same leaf, or the
//!   projection of `x̂ₜ₋₁` on the new leaf after a switch), motion along the take's extra vectors
//!   `E` from `ûₜ`, and whatever neither holds is carried over from the last frame, or
//! * **reset**: `μ + Bᵀĉₜ`, the leaf's own reconstruction (§5.1 exactly as in the paper),
//!
//! then adds per-marker corrections (quantised with a step chosen from ε). The encoder picks the
//! cheaper of carry and reset per frame, and corrects the largest marker errors first, to a
//! fraction of the budget so that the following frames need none. A correction `δ` of a marker
//! last corrected `Δt` frames ago also adds `β·δ/(Δt + lag)` to its drift. The root error is
//! absorbed exactly: the target local pose is computed with the *decoded* root, so the world
//! error equals the local error, and the final check is on the emitted `f32` world coordinates.
//!
//! # Why the bound holds
//!
//! A frame gets corrections until its squared error, recomputed from the `f32` coordinates the
//! decoder will emit, is within `present markers × ε²`. That always terminates: the correction
//! step is at most `2/√3 · (ε - 2√3·u)` (`u` the f32 spacing of the take's coordinates), so once
//! every marker is corrected each is within `ε` even after rounding. The encoder runs the
//! decoder's own prediction code, and [`encode`] then decodes the finished stream and checks
//! every frame again ([`CodecError::BoundViolated`] would report a bug; it is never expected).
//! The root trajectory may be anything (a lightly smoothed one is cheaper to code): targets are
//! taken relative to the decoded root.
//!
//! # Stream layout (version 1, little-endian)
//!
//! ```text
//! magic "MOCAPCDC" | format version u32 | payload length u64 | CRC-32 of payload u32 | payload
//! payload: model fingerprint u64 | coder u8 | frames u32 | markers u32 | fps f64 | ε f64
//!          | steps: coefficient, origin, heading, residual, raw, extra (f64 each)
//!          | drift gain, decay, lag (f64 each) | coefficient, root, extra prediction orders (u8)
//!          | name (u16 length + UTF-8)
//!          | extra vectors: count K u8, per vector a scale f32 and 3·markers i8
//!          | section count u8 | per section: length u32 (+ decoded length u32 for zstd)
//!          | sections: missing mask, root, leaf ids, coefficients, residual, raw
//! ```
//!
//! Each section is an independent entropy-coded stream: an adaptive binary range coder (LZMA
//! style, a context per syntax element, channel and neighbour state) by default, or zstd over
//! byte symbols ([`Entropy::Zstd`], kept to measure against). Per frame, in stream order:
//!
//! * mask: "same missing mask as the previous frame", else one toggle bit per marker;
//! * root markers present: root origin (3) and heading (1) as quantised integers predicted from
//!   the previous one or two frames; the leaf (same-as-previous flag, else its id); the
//!   carry/reset flag; `d` coefficient integers predicted from the previous frame's (or the
//!   projection of the previous pose after a leaf switch); in carry frames `K` extra integers;
//!   corrections: an "any" flag, a flag per present marker, three integers per corrected marker;
//! * root markers missing: corrections of the previous decoded world pose, same syntax.
//!
//! Decoding checks magic, version, CRC, the model fingerprint and every count and index, so a
//! wrong model, a truncated, corrupt or newer stream each give a distinct [`CodecError`]; the
//! decoder never panics and its work and memory are bounded by the stream's length. Decoded
//! values do not depend on the platform's maths library (the heading's sine and cosine are
//! computed here).

// Numeric kernels index several parallel arrays by the same loop variable.
#![allow(clippy::needless_range_loop)]

use crate::framing::{self, FrameError, HEADER};
use crate::model::Model;
use crate::take::Take;
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

pub const MAGIC: &[u8; 8] = b"MOCAPCDC";
/// Bump when the stream syntax changes; other versions are refused, not misread.
pub const FORMAT_VERSION: u32 = 1;
/// Coordinates beyond this (mm, 1000 km) are refused: the bound needs f32 spacing under ε.
pub const MAX_ABS_MM: f64 = 1e9;
/// Sections, in stream order.
const SECTIONS: usize = 6;
const S_MASK: usize = 0;
const S_ROOT: usize = 1;
const S_LEAF: usize = 2;
const S_COEF: usize = 3;
const S_RESID: usize = 4;
const S_RAW: usize = 5;
/// The cheapest binary decision of the range coder costs more than this many bits, so a section
/// of `n` bytes holds fewer than `8n / MIN_DECISION_BITS` decisions (every frame makes one in
/// the mask section).
const MIN_DECISION_BITS: f64 = 0.01;
/// Integer magnitudes are below `2^MAX_LEN`.
const MAX_LEN: usize = 48;
/// Largest number of extra (take-specific) motion vectors.
pub const MAX_EXTRA: usize = 32;

#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    #[error("not a mocapdb compressed take (bad magic bytes)")]
    NotACodecStream,
    #[error("compressed take truncated: {0}")]
    Truncated(String),
    #[error("compressed take format {found} is newer than this build supports ({supported}); upgrade mocapdb")]
    Newer { found: u32, supported: u32 },
    #[error("compressed take format {found} is older than this build supports ({supported})")]
    Older { found: u32, supported: u32 },
    #[error("compressed take corrupt: checksum mismatch")]
    Checksum,
    #[error("compressed take was encoded with a different model (fingerprint {found:016x}; this model's is {expected:016x})")]
    WrongModel { expected: u64, found: u64 },
    #[error("compressed take corrupt: {0}")]
    Corrupt(String),
    #[error("{take}: lacks the model's markers {}", lacking.join(" "))]
    MissingMarkers { take: String, lacking: Vec<String> },
    #[error("invalid encode options: {0}")]
    InvalidOptions(String),
    #[error("cannot encode: {0}")]
    Unrepresentable(String),
    #[error(
        "internal error: frame {frame} decodes at {rms_mm:.4} mm RMS, above ε = {tolerance_mm} mm"
    )]
    BoundViolated {
        frame: usize,
        rms_mm: f64,
        tolerance_mm: f64,
    },
}

fn corrupt(what: impl Into<String>) -> CodecError {
    CodecError::Corrupt(what.into())
}

/// Which entropy coder the sections use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Entropy {
    /// Adaptive binary range coding with per-element contexts (the default; smaller).
    Range,
    /// zstd (level 19) over byte symbols: flags as bytes, integers as zigzag LEB128.
    Zstd,
}

impl Entropy {
    fn id(self) -> u8 {
        match self {
            Entropy::Range => 0,
            Entropy::Zstd => 1,
        }
    }
}

/// Which leaves the encoder considers for a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum LeafSearch {
    /// The tree's leaf from the principal markers only (what a query would get).
    Tree,
    /// The leaves under the tree leaf's ancestor this many levels up (at most 256 leaves).
    Neighbourhood(u8),
    /// Every leaf.
    All,
    /// Every leaf when the model has at most 512, else the neighbourhood 4 levels up.
    Auto,
}

/// Quantisation and prediction settings; `None` picks from ε (and the search tries a few).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Steps {
    /// Leaf coefficients (mm along a unit basis vector of the whole pose).
    pub coef_mm: Option<f64>,
    /// Root origin, per axis.
    pub origin_mm: Option<f64>,
    /// Root heading.
    pub heading_rad: Option<f64>,
    /// Per-marker corrections of normalised frames, per axis; capped at `2ε/√3` (less the f32
    /// spacing of the take's coordinates) so that correcting every marker always suffices.
    pub residual_mm: Option<f64>,
    /// Per-marker corrections of frames without a root (world), per axis; same cap.
    pub raw_mm: Option<f64>,
    /// Coefficients on the extra motion vectors.
    pub extra_mm: Option<f64>,
    /// Number of extra motion vectors (0 to [`MAX_EXTRA`]).
    pub extra_vectors: Option<usize>,
    /// After correcting a frame, its squared error is at most this fraction of the budget.
    pub hysteresis: Option<f64>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct EncodeOptions {
    /// ε for this stream; at most the model's tolerance (the default).
    pub tolerance_mm: Option<f64>,
    pub entropy: Entropy,
    pub leaf_search: LeafSearch,
    pub steps: Steps,
    /// Try a few settings (coordinate descent on sample blocks of the take, in parallel) and keep
    /// the smallest; settings given in `steps` are not searched.
    pub search: bool,
    /// Leaf hysteresis: keep the previous frame's leaf while its squared PCA error is within this
    /// factor of the best leaf's (or within half the budget).
    pub leaf_stickiness: f64,
    /// Drift gain `β` (0 turns drift prediction off).
    pub velocity_gain: f64,
    /// The drift decays by this factor per frame.
    pub velocity_decay: f64,
    /// Frames added to `Δt` in the drift gain.
    pub velocity_lag: f64,
    /// Half-width (frames) of the moving average applied to the root trajectory before it is
    /// quantised (0: none).
    pub root_smoothing: usize,
}

impl Default for EncodeOptions {
    fn default() -> Self {
        EncodeOptions {
            tolerance_mm: None,
            entropy: Entropy::Range,
            leaf_search: LeafSearch::Auto,
            steps: Steps::default(),
            search: true,
            leaf_stickiness: 1.5,
            velocity_gain: 1.0,
            velocity_decay: 0.95,
            velocity_lag: 0.0,
            root_smoothing: 3,
        }
    }
}

/// Frames that needed more than the leaf's coefficients.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct EscapeStats {
    /// Normalised frames that carry per-marker corrections (a quantised residual).
    pub residual_frames: usize,
    /// Marker corrections in those frames.
    pub residual_markers: usize,
    /// Frames whose root markers are missing: coded as quantised corrections of world positions.
    pub raw_frames: usize,
    pub raw_markers: usize,
    /// Normalised frames that used extra coefficients (carry frames when `K > 0`).
    pub extra_coefficient_frames: usize,
    /// Normalised frames coded from the leaf reconstruction rather than the carried pose.
    pub resets: usize,
    pub leaf_switches: usize,
    /// Normalised frames whose chosen leaf alone (unquantised PCA) is not within ε.
    pub leaf_misfit_frames: usize,
}

/// Bytes of each part of the stream.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct PartBytes {
    /// Fixed header, stream parameters, name and section table.
    pub header: usize,
    /// The take's extra motion vectors.
    pub extra_basis: usize,
    pub missing_mask: usize,
    pub root_trajectory: usize,
    pub leaf_ids: usize,
    /// Leaf and extra coefficients.
    pub coefficients: usize,
    /// Escapes: carry/reset flags and per-marker corrections of normalised frames.
    pub residual_escapes: usize,
    /// Escapes: frames without a root.
    pub raw_escapes: usize,
    pub total: usize,
}

/// The settings actually used.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct StepStats {
    pub coef_mm: f64,
    pub origin_mm: f64,
    pub heading_rad: f64,
    pub residual_mm: f64,
    pub raw_mm: f64,
    pub extra_mm: f64,
    pub extra_vectors: usize,
    pub hysteresis: f64,
    pub velocity_gain: f64,
    pub velocity_decay: f64,
    pub coef_order: u8,
    pub root_order: u8,
    pub extra_order: u8,
}

#[derive(Debug, Clone, Serialize)]
pub struct CodecStats {
    pub take: String,
    pub frames: usize,
    pub markers: usize,
    pub fps: f64,
    pub tolerance_mm: f64,
    pub entropy: Entropy,
    pub leaf_search: LeafSearch,
    pub steps: StepStats,
    pub escapes: EscapeStats,
    pub bytes: PartBytes,
    /// frames × markers × 3 × 4.
    pub raw_f32_bytes: usize,
    /// raw_f32_bytes / bytes.total.
    pub ratio: f64,
    /// Bytes of the model file ([`crate::model::artifact::to_bytes`]), all of it, including what
    /// decoding does not read.
    pub model_bytes: usize,
    /// raw_f32_bytes / (bytes.total + model_bytes).
    pub ratio_with_model: f64,
    /// What decoding reads of the model: the leaves' means and bases as f32, and the labels.
    pub decoder_model_bytes: usize,
    /// raw_f32_bytes / (bytes.total + decoder_model_bytes).
    pub ratio_with_decoder_model: f64,
    /// RMS per-marker error over every present sample (decoded, world, mm).
    pub rms_mm: f64,
    /// Largest per-frame RMS per-marker error (decoded, world, mm); at most `tolerance_mm`.
    pub max_frame_rms_mm: f64,
    pub present_samples: usize,
    /// §5.1's count of numbers, C·f·k + N·k.
    pub paper_count: u64,
    /// Settings encoded (on sample blocks) to pick the smallest.
    pub candidates: usize,
    /// Wall time of encoding, without the verification decode.
    pub encode_seconds: f64,
    /// The verification decode inside [`encode`].
    pub decode_seconds: f64,
}

pub struct Encoded {
    pub bytes: Vec<u8>,
    pub stats: CodecStats,
}

/// §5.1: the number of values the paper counts for `frames` poses, `C·f·k + N·k` (C leaves, f
/// features, k = d coefficients; leaf means, root trajectory and escapes are not counted).
pub fn paper_count(model: &Model, frames: usize) -> u64 {
    let c = model.tree.leaves.len() as u64;
    let f = model.features() as u64;
    let k = model.tree.dim as u64;
    c * f * k + frames as u64 * k
}

/// A 64-bit fingerprint of what decoding depends on: labels, root definition, leaf means and
/// bases. A stream decodes only with a model of the same fingerprint.
pub fn model_fingerprint(model: &Model) -> u64 {
    let mut h = Fnv::new();
    h.word(model.labels.len() as u64);
    for l in &model.labels {
        h.word(l.len() as u64);
        for b in l.bytes() {
            h.word(b as u64);
        }
    }
    h.word(match model.root {
        crate::pose::RootDef::Pelvis { .. } => 1,
        crate::pose::RootDef::Joint { .. } => 2,
    });
    let pts = model.root.points();
    h.word(pts.len() as u64);
    for p in pts {
        h.word(p as u64);
    }
    h.word(model.tree.dim as u64);
    h.word(model.tree.leaves.len() as u64);
    for leaf in &model.tree.leaves {
        h.word(leaf.mean.len() as u64);
        h.word(leaf.basis.len() as u64);
        for v in leaf.mean.iter().chain(&leaf.basis) {
            h.word(v.to_bits() as u64);
        }
    }
    h.0
}

struct Fnv(u64);

impl Fnv {
    fn new() -> Fnv {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    fn word(&mut self, w: u64) {
        self.0 = (self.0 ^ w).wrapping_mul(0x0000_0100_0000_01b3);
        self.0 ^= self.0 >> 29;
    }
}

/// The shapes the codec relies on: labels, root points among them, every leaf's mean of `3m` and
/// basis of at least `d × 3m` values.
fn check_model(model: &Model) -> Result<(), CodecError> {
    let m = model.labels.len();
    let f = 3 * m;
    let bad = |what: String| {
        Err(CodecError::InvalidOptions(format!(
            "unusable model: {what}"
        )))
    };
    if m == 0 || model.tree.leaves.is_empty() {
        return bad("no markers or no leaves".into());
    }
    if model.root.points().iter().any(|&p| p >= m) {
        return bad("root points beyond the markers".into());
    }
    let d = model.tree.dim;
    for (i, l) in model.tree.leaves.iter().enumerate() {
        if l.mean.len() != f || l.basis.len() < d * f {
            return bad(format!(
                "leaf {i} has {} mean and {} basis values",
                l.mean.len(),
                l.basis.len()
            ));
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Deterministic trigonometry: decoded values must not depend on the platform's libm.

/// `(sin x, cos x)` from IEEE operations only (fdlibm kernels after a Cody-Waite reduction).
fn sin_cos(x: f64) -> (f64, f64) {
    const PIO2_1: f64 = 1.570_796_326_734_125_6;
    const PIO2_2: f64 = 6.077_100_506_303_966e-11;
    const PIO2_3: f64 = 2.022_266_248_711_166_5e-21;
    let k = (x * std::f64::consts::FRAC_2_PI).round();
    let r = ((x - k * PIO2_1) - k * PIO2_2) - k * PIO2_3;
    let z = r * r;
    let s = r + r
        * z
        * (-1.666_666_666_666_663_2e-1
            + z * (8.333_333_333_322_49e-3
                + z * (-1.984_126_982_985_795e-4
                    + z * (2.755_731_370_707_006_8e-6
                        + z * (-2.505_076_025_340_686_3e-8 + z * 1.589_690_995_211_55e-10)))));
    let c = 1.0 - 0.5 * z
        + z * z
            * (4.166_666_666_666_66e-2
                + z * (-1.388_888_888_887_411e-3
                    + z * (2.480_158_728_947_673e-5
                        + z * (-2.755_731_435_139_066_3e-7
                            + z * (2.087_572_321_298_175e-9 + z * -1.135_964_755_778_819_5e-11)))));
    match (k as i64).rem_euclid(4) {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// A decoded root: origin and the sine/cosine of the heading.
#[derive(Clone, Copy, Debug)]
struct Root {
    o: [f64; 3],
    s: f64,
    c: f64,
}

impl Root {
    fn from_ints(q: &[i64; 4], s_o: f64, s_h: f64) -> Root {
        let (s, c) = sin_cos(q[3] as f64 * s_h);
        Root {
            o: [q[0] as f64 * s_o, q[1] as f64 * s_o, q[2] as f64 * s_o],
            s,
            c,
        }
    }
    fn world_of(&self, v: &[f64]) -> [f64; 3] {
        [
            self.c * v[0] - self.s * v[1] + self.o[0],
            self.s * v[0] + self.c * v[1] + self.o[1],
            v[2] + self.o[2],
        ]
    }
    fn local_of(&self, w: &[f64]) -> [f64; 3] {
        let (x, y, z) = (w[0] - self.o[0], w[1] - self.o[1], w[2] - self.o[2]);
        [self.c * x + self.s * y, -self.s * x + self.c * y, z]
    }
}

// ---------------------------------------------------------------------------------------------
// Entropy coding.

const PROB_BITS: u32 = 12;
const PROB_ONE: u32 = 1 << PROB_BITS;
const MOVE_BITS: u32 = 5;

/// An adaptive binary context: the probability of a 0, in 1/4096.
#[derive(Clone, Copy)]
struct Bit(u16);

impl Default for Bit {
    fn default() -> Bit {
        Bit((PROB_ONE / 2) as u16)
    }
}

impl Bit {
    #[inline]
    fn update(&mut self, one: bool) {
        if one {
            self.0 -= self.0 >> MOVE_BITS;
        } else {
            self.0 += ((PROB_ONE - self.0 as u32) >> MOVE_BITS) as u16;
        }
    }
}

/// Contexts of one integer channel: zero flag (by whether the last value was zero), sign,
/// Elias-gamma length bits and the leading mantissa bit per length.
#[derive(Clone)]
struct IntCtx {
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
trait Sink {
    fn bit(&mut self, ctx: &mut Bit, one: bool);
    fn int(&mut self, ctx: &mut IntCtx, v: i64);
    /// `v < 2^nbits` through a binary tree of `2^nbits` contexts.
    fn symbol(&mut self, tree: &mut [Bit], nbits: u32, v: u32);
    fn finish(self) -> Vec<u8>;
}

/// Where the decoder reads them.
trait Source {
    fn bit(&mut self, ctx: &mut Bit) -> Result<bool, CodecError>;
    fn int(&mut self, ctx: &mut IntCtx) -> Result<i64, CodecError>;
    fn symbol(&mut self, tree: &mut [Bit], nbits: u32) -> Result<u32, CodecError>;
    /// Errors unless the section was consumed exactly.
    fn done(&self) -> Result<(), CodecError>;
}

struct RangeEncoder {
    low: u64,
    range: u32,
    cache: u8,
    pending: u64,
    out: Vec<u8>,
}

impl RangeEncoder {
    fn new() -> RangeEncoder {
        RangeEncoder {
            low: 0,
            range: 0xFFFF_FFFF,
            cache: 0,
            pending: 1,
            out: Vec::new(),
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
    #[inline]
    fn encode(&mut self, ctx: &mut Bit, one: bool) {
        let bound = (self.range >> PROB_BITS) * ctx.0 as u32;
        if one {
            self.low += bound as u64;
            self.range -= bound;
        } else {
            self.range = bound;
        }
        ctx.update(one);
        while self.range < 1 << 24 {
            self.range <<= 8;
            self.shift_low();
        }
    }
    fn direct(&mut self, v: u64, nbits: u32) {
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
    fn bit(&mut self, ctx: &mut Bit, one: bool) {
        self.encode(ctx, one);
    }
    fn int(&mut self, ctx: &mut IntCtx, v: i64) {
        let z = (ctx.last == 0) as usize;
        self.encode(&mut ctx.zero[z], v != 0);
        if v != 0 {
            let s = ctx.sign_ctx();
            self.encode(&mut ctx.sign[s], v < 0);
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

struct RangeDecoder<'a> {
    data: &'a [u8],
    pos: usize,
    range: u32,
    code: u32,
}

impl<'a> RangeDecoder<'a> {
    fn new(data: &'a [u8]) -> Result<RangeDecoder<'a>, CodecError> {
        if data.len() < 4 {
            return Err(corrupt("entropy-coded section shorter than 4 bytes"));
        }
        let code = u32::from_be_bytes(data[..4].try_into().expect("4 bytes"));
        Ok(RangeDecoder {
            data,
            pos: 4,
            range: 0xFFFF_FFFF,
            code,
        })
    }
    #[inline]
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
    #[inline]
    fn decode(&mut self, ctx: &mut Bit) -> Result<bool, CodecError> {
        let bound = (self.range >> PROB_BITS) * ctx.0 as u32;
        let one = if self.code < bound {
            self.range = bound;
            false
        } else {
            self.code -= bound;
            self.range -= bound;
            true
        };
        ctx.update(one);
        self.normalize()?;
        Ok(one)
    }
    fn direct(&mut self, nbits: u32) -> Result<u64, CodecError> {
        let mut v = 0u64;
        for _ in 0..nbits {
            self.range >>= 1;
            let one = self.code >= self.range;
            if one {
                self.code -= self.range;
            }
            v = (v << 1) | one as u64;
            self.normalize()?;
        }
        Ok(v)
    }
}

impl Source for RangeDecoder<'_> {
    fn bit(&mut self, ctx: &mut Bit) -> Result<bool, CodecError> {
        self.decode(ctx)
    }
    fn int(&mut self, ctx: &mut IntCtx) -> Result<i64, CodecError> {
        let z = (ctx.last == 0) as usize;
        let v = if self.decode(&mut ctx.zero[z])? {
            let s = ctx.sign_ctx();
            let neg = self.decode(&mut ctx.sign[s])?;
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

/// Byte symbols for zstd.
struct ByteSink(Vec<u8>);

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

struct ByteSource {
    data: Vec<u8>,
    pos: usize,
}

impl ByteSource {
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

// ---------------------------------------------------------------------------------------------
// The frame syntax shared by encoder and decoder.

/// Stream parameters (all in the payload preamble).
#[derive(Debug, Clone, PartialEq)]
struct Params {
    tolerance: f64,
    s_c: f64,
    s_o: f64,
    s_h: f64,
    s_r: f64,
    s_w: f64,
    s_e: f64,
    /// Drift gain, decay per frame, and lag (frames added to `Δt`).
    beta: f64,
    gamma: f64,
    lag: f64,
    coef_order: u8,
    root_order: u8,
    extra_order: u8,
    /// Encoder only: extra vectors used and the correction target (fraction of the budget).
    extra_k: usize,
    hysteresis: f64,
}

/// Buckets of "frames since the marker's last correction", the context of its flag.
const SINCE_BUCKETS: usize = 3;

fn since_bucket(since: u32) -> usize {
    match since {
        0 | 1 => 0,
        2..=4 => 1,
        _ => 2,
    }
}

/// Contexts of one kind of corrections.
struct CorrCtx {
    any: [Bit; 2],
    marker: Vec<[Bit; SINCE_BUCKETS]>,
    ints: [IntCtx; 3],
}

impl CorrCtx {
    fn new(markers: usize) -> CorrCtx {
        CorrCtx {
            any: [Bit::default(); 2],
            marker: vec![[Bit::default(); SINCE_BUCKETS]; markers],
            ints: Default::default(),
        }
    }
}

/// Every adaptive context of the frame syntax.
struct Contexts {
    mask_same: Bit,
    mask_toggle: Vec<[Bit; 2]>,
    root: [IntCtx; 4],
    leaf_same: [Bit; 2],
    leaf_tree: Vec<Bit>,
    reset: [Bit; 2],
    coef: Vec<[IntCtx; 2]>,
    extra: Vec<IntCtx>,
    resid: CorrCtx,
    raw: CorrCtx,
}

impl Contexts {
    fn new(markers: usize, d: usize, k: usize, leaf_bits: u32) -> Contexts {
        Contexts {
            mask_same: Bit::default(),
            mask_toggle: vec![[Bit::default(); 2]; markers],
            root: Default::default(),
            leaf_same: [Bit::default(); 2],
            leaf_tree: vec![Bit::default(); 1 << leaf_bits],
            reset: [Bit::default(); 2],
            coef: vec![Default::default(); d],
            extra: vec![Default::default(); k],
            resid: CorrCtx::new(markers),
            raw: CorrCtx::new(markers),
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Prev {
    None,
    Model(u32),
    Raw,
}

/// What the decoder remembers between frames.
#[derive(Clone)]
struct State {
    prev: Prev,
    /// The last decoded pose in the local frame of the last normalised frame.
    x_local: Vec<f64>,
    /// The last decoded pose in the world.
    x_world: Vec<f64>,
    q1: Vec<i64>,
    q2: Vec<i64>,
    /// Consecutive normalised frames in the current leaf, ending at the previous frame.
    coef_run: u32,
    /// The previous carry frame's extra integers (zero after any other frame).
    u1: Vec<i64>,
    r1: [i64; 4],
    r2: [i64; 4],
    /// Consecutive normalised frames ending at the previous one; `r1` holds the last root seen
    /// once `root_seen`.
    root_run: u32,
    root_seen: bool,
    mask: Vec<bool>,
    any_corrected: bool,
    /// Per coordinate: drift of the carried pose per frame (local frame).
    vel: Vec<f64>,
    /// Per marker: frames since its last correction (capped).
    since: Vec<u32>,
}

impl State {
    fn new(markers: usize, d: usize, k: usize) -> State {
        State {
            prev: Prev::None,
            x_local: vec![0.0; 3 * markers],
            x_world: vec![0.0; 3 * markers],
            q1: vec![0; d],
            q2: vec![0; d],
            coef_run: 0,
            u1: vec![0; k],
            r1: [0; 4],
            r2: [0; 4],
            root_run: 0,
            root_seen: false,
            mask: vec![false; markers],
            any_corrected: false,
            vel: vec![0.0; 3 * markers],
            since: vec![1; markers],
        }
    }

    fn root_prediction(&self, order: u8) -> [i64; 4] {
        let mut p = [0i64; 4];
        if self.root_seen {
            for (ch, v) in p.iter_mut().enumerate() {
                *v = if order >= 2 && self.root_run >= 2 {
                    self.r1[ch].saturating_mul(2).saturating_sub(self.r2[ch])
                } else {
                    self.r1[ch]
                };
            }
        }
        p
    }
}

/// The model's leaves and the stream's extra vectors, as the codec reads them.
struct Geometry<'m> {
    model: &'m Model,
    markers: usize,
    f: usize,
    d: usize,
    leaf_bits: u32,
    root_points: Vec<usize>,
    /// `k × f`, row-major: the extra motion vectors (dequantised).
    extra: Vec<f64>,
    k: usize,
    /// Cholesky factor of the extra vectors' Gram matrix (encoder).
    extra_chol: Vec<f64>,
}

impl<'m> Geometry<'m> {
    fn new(model: &'m Model) -> Geometry<'m> {
        let markers = model.labels.len();
        let leaves = model.tree.leaves.len().max(1);
        Geometry {
            model,
            markers,
            f: 3 * markers,
            d: model.tree.dim,
            leaf_bits: (usize::BITS - (leaves - 1).leading_zeros()).max(1),
            root_points: model.root.points(),
            extra: Vec::new(),
            k: 0,
            extra_chol: Vec::new(),
        }
    }
    fn with_extra(&self, extra: Vec<f64>, chol: bool) -> Geometry<'m> {
        let k = extra.len() / self.f.max(1);
        Geometry {
            extra_chol: if chol {
                gram_cholesky(&extra, self.f, k, None)
            } else {
                Vec::new()
            },
            model: self.model,
            markers: self.markers,
            f: self.f,
            d: self.d,
            leaf_bits: self.leaf_bits,
            root_points: self.root_points.clone(),
            k: extra.len() / self.f.max(1),
            extra,
        }
    }
    fn leaf(&self, l: u32) -> (&[f32], &[f32]) {
        let leaf = &self.model.tree.leaves[l as usize];
        (&leaf.mean, &leaf.basis)
    }
    fn root_ok(&self, missing: &[bool]) -> bool {
        self.root_points.iter().all(|&p| !missing[p])
    }
    /// `round(B (x - μ) / step)`: the quantised coefficients of `x` in leaf `l`.
    fn project_ints(&self, l: u32, x: &[f64], step: f64, out: &mut [i64]) {
        let (mean, basis) = self.leaf(l);
        for (k, o) in out.iter_mut().enumerate() {
            let row = &basis[k * self.f..(k + 1) * self.f];
            let mut acc = 0.0f64;
            for ((&b, &xi), &m) in row.iter().zip(x).zip(mean) {
                acc += b as f64 * (xi - m as f64);
            }
            *o = (acc / step).round() as i64;
        }
    }
}

/// `out += Σ_k c_k row_k` over `rows` (`c.len() × f`).
fn add_rows<T: Copy + Into<f64>>(rows: &[T], c: &[f64], out: &mut [f64]) {
    let f = out.len();
    for (k, &ck) in c.iter().enumerate() {
        if ck == 0.0 {
            continue;
        }
        for (o, &b) in out.iter_mut().zip(&rows[k * f..(k + 1) * f]) {
            *o += ck * b.into();
        }
    }
}

/// The decoder's prediction for a normalised frame (shared by the encoder): carry or reset.
struct Frame<'a> {
    leaf: u32,
    reset: bool,
    q: &'a [i64],
    ref_q: &'a [i64],
    u: &'a [i64],
}

fn predict_model(
    g: &Geometry,
    st: &State,
    p: &Params,
    fr: &Frame,
    prev_local: &[f64],
    out: &mut [f64],
) {
    let (mean, basis) = g.leaf(fr.leaf);
    let dc: Vec<f64> = if fr.reset {
        for (o, &m) in out.iter_mut().zip(mean) {
            *o = m as f64;
        }
        fr.q.iter().map(|&v| v as f64 * p.s_c).collect()
    } else {
        for ((o, &x), &v) in out.iter_mut().zip(prev_local).zip(&st.vel) {
            *o = x + v;
        }
        fr.q.iter()
            .zip(fr.ref_q)
            .map(|(&a, &b)| (a - b) as f64 * p.s_c)
            .collect()
    };
    add_rows(basis, &dc, out);
    if !fr.reset && g.k > 0 {
        let de: Vec<f64> = fr.u.iter().map(|&v| v as f64 * p.s_e).collect();
        add_rows(&g.extra, &de, out);
    }
}

/// Coefficient prediction `pred` and carry reference `ref_q` for a frame in `leaf`;
/// `prev_local` is the previous decoded pose in this frame's local coordinates.
fn coef_prediction(
    g: &Geometry,
    st: &State,
    p: &Params,
    leaf: u32,
    prev_local: &[f64],
    pred: &mut [i64],
    ref_q: &mut [i64],
) {
    match st.prev {
        Prev::Model(l) if l == leaf => {
            for k in 0..g.d {
                ref_q[k] = st.q1[k];
                pred[k] = if p.coef_order >= 2 && st.coef_run >= 2 {
                    st.q1[k].saturating_mul(2).saturating_sub(st.q2[k])
                } else {
                    st.q1[k]
                };
            }
        }
        Prev::None => {
            pred.fill(0);
            ref_q.fill(0);
        }
        _ => {
            g.project_ints(leaf, prev_local, p.s_c, pred);
            ref_q.copy_from_slice(pred);
        }
    }
}

fn extra_prediction(st: &State, p: &Params, out: &mut [i64]) {
    if p.extra_order >= 2 {
        out.copy_from_slice(&st.u1);
    } else {
        out.fill(0);
    }
}

/// The previous decoded pose in the local frame of a frame with root `root`.
fn previous_local(st: &State, root: &Root, out: &mut [f64]) {
    match st.prev {
        Prev::Model(_) => out.copy_from_slice(&st.x_local),
        Prev::Raw => {
            for (o, w) in out.chunks_exact_mut(3).zip(st.x_world.chunks_exact(3)) {
                o.copy_from_slice(&root.local_of(w));
            }
        }
        Prev::None => out.fill(0.0),
    }
}

/// After a frame's corrections: the drift (zeroed by a reset, decayed, gains from the
/// corrections) and the frames since each marker's last correction.
fn after_corrections(
    st: &mut State,
    p: &Params,
    reset: bool,
    corr: &Corrections,
    step: f64,
    model: bool,
) {
    if model {
        if reset {
            st.vel.fill(0.0);
        } else if p.gamma != 1.0 {
            st.vel.iter_mut().for_each(|v| *v *= p.gamma);
        }
        for (j, v) in corr {
            let k = p.beta / (st.since[*j] as f64 + p.lag);
            for a in 0..3 {
                st.vel[3 * j + a] += k * v[a] as f64 * step;
            }
        }
    }
    for s in st.since.iter_mut() {
        *s = (*s + 1).min(1000);
    }
    for (j, _) in corr {
        st.since[*j] = 1;
    }
}

fn commit_model(st: &mut State, fr: &Frame, root_q: [i64; 4], root: &Root, x: &[f64]) {
    let same = st.prev == Prev::Model(fr.leaf);
    st.coef_run = if same { st.coef_run + 1 } else { 1 };
    st.q2.copy_from_slice(&st.q1);
    st.q1.copy_from_slice(fr.q);
    if fr.reset {
        st.u1.fill(0);
    } else {
        st.u1.copy_from_slice(fr.u);
    }
    st.r2 = st.r1;
    st.r1 = root_q;
    st.root_run += 1;
    st.root_seen = true;
    st.x_local.copy_from_slice(x);
    for (w, v) in st.x_world.chunks_exact_mut(3).zip(x.chunks_exact(3)) {
        w.copy_from_slice(&root.world_of(v));
    }
    st.prev = Prev::Model(fr.leaf);
}

fn commit_raw(st: &mut State, x: &[f64]) {
    st.x_world.copy_from_slice(x);
    st.prev = Prev::Raw;
    st.coef_run = 0;
    st.root_run = 0;
    st.u1.fill(0);
}

/// World output of one marker, as the decoder writes it.
#[inline]
fn emit(root: Option<&Root>, v: &[f64]) -> [f32; 3] {
    match root {
        Some(r) => {
            let w = r.world_of(v);
            [w[0] as f32, w[1] as f32, w[2] as f32]
        }
        None => [v[0] as f32, v[1] as f32, v[2] as f32],
    }
}

/// Marker corrections: `(marker, integers)`, sorted by marker.
type Corrections = Vec<(usize, [i64; 3])>;

fn write_mask<S: Sink>(s: &mut S, cx: &mut Contexts, st: &mut State, missing: &[bool]) {
    let same = st.mask.as_slice() == missing;
    s.bit(&mut cx.mask_same, !same);
    if !same {
        for (j, (&was, &now)) in st.mask.iter().zip(missing).enumerate() {
            s.bit(&mut cx.mask_toggle[j][was as usize], was != now);
        }
        st.mask.copy_from_slice(missing);
    }
}

fn read_mask<S: Source>(s: &mut S, cx: &mut Contexts, st: &mut State) -> Result<(), CodecError> {
    if s.bit(&mut cx.mask_same)? {
        for (m, ctx) in st.mask.iter_mut().zip(cx.mask_toggle.iter_mut()) {
            if s.bit(&mut ctx[*m as usize])? {
                *m = !*m;
            }
        }
    }
    Ok(())
}

fn write_corrections<S: Sink>(s: &mut S, cx: &mut CorrCtx, st: &mut State, corr: &Corrections) {
    s.bit(&mut cx.any[st.any_corrected as usize], !corr.is_empty());
    st.any_corrected = !corr.is_empty();
    if corr.is_empty() {
        return;
    }
    let mut it = corr.iter().peekable();
    for (j, &miss) in st.mask.iter().enumerate() {
        if miss {
            continue;
        }
        let b = since_bucket(st.since[j]);
        let on = it.peek().is_some_and(|c| c.0 == j);
        s.bit(&mut cx.marker[j][b], on);
        if on {
            let (_, v) = it.next().expect("peeked");
            for (ctx, &val) in cx.ints.iter_mut().zip(v) {
                s.int(ctx, val);
            }
        }
    }
    debug_assert!(it.peek().is_none());
}

fn read_corrections<S: Source>(
    s: &mut S,
    cx: &mut CorrCtx,
    st: &mut State,
    corr: &mut Corrections,
) -> Result<(), CodecError> {
    corr.clear();
    st.any_corrected = s.bit(&mut cx.any[st.any_corrected as usize])?;
    if !st.any_corrected {
        return Ok(());
    }
    for (j, &miss) in st.mask.iter().enumerate() {
        if miss {
            continue;
        }
        let b = since_bucket(st.since[j]);
        if s.bit(&mut cx.marker[j][b])? {
            let mut v = [0i64; 3];
            for (o, ctx) in v.iter_mut().zip(cx.ints.iter_mut()) {
                *o = s.int(ctx)?;
            }
            corr.push((j, v));
        }
    }
    Ok(())
}

fn apply_corrections(corr: &Corrections, step: f64, x: &mut [f64]) {
    for (j, v) in corr {
        for (xa, &va) in x[3 * j..3 * j + 3].iter_mut().zip(v) {
            *xa += va as f64 * step;
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Decoding.

struct Header {
    coder: u8,
    frames: usize,
    fps: f64,
    name: String,
    params: Params,
    extra: Vec<f64>,
    sections: Vec<(usize, usize)>,
    body: usize,
}

struct Reader<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], CodecError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.b.len())
            .ok_or_else(|| corrupt("payload preamble runs past the payload"))?;
        let s = &self.b[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, CodecError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, CodecError> {
        Ok(u16::from_le_bytes(
            self.take(2)?.try_into().expect("2 bytes"),
        ))
    }
    fn u32(&mut self) -> Result<u32, CodecError> {
        Ok(u32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }
    fn f32(&mut self) -> Result<f32, CodecError> {
        Ok(f32::from_bits(self.u32()?))
    }
    fn u64(&mut self) -> Result<u64, CodecError> {
        Ok(u64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }
    fn f64(&mut self) -> Result<f64, CodecError> {
        Ok(f64::from_bits(self.u64()?))
    }
}

/// Checks the fixed header and CRC; returns the payload.
fn open(bytes: &[u8]) -> Result<&[u8], CodecError> {
    framing::open(bytes, MAGIC, FORMAT_VERSION).map_err(|e| match e {
        FrameError::BadMagic => CodecError::NotACodecStream,
        FrameError::Truncated(what) => CodecError::Truncated(what),
        FrameError::Newer { found, supported } => CodecError::Newer { found, supported },
        FrameError::Older { found, supported } => CodecError::Older { found, supported },
        FrameError::Trailing(n) => corrupt(format!("{n} bytes after the end of the payload")),
        FrameError::Checksum => CodecError::Checksum,
    })
}

fn parse_header(payload: &[u8], markers_expected: usize) -> Result<Header, CodecError> {
    let mut r = Reader { b: payload, pos: 0 };
    let _fingerprint = r.u64()?;
    let coder = r.u8()?;
    if coder > 1 {
        return Err(corrupt(format!("unknown entropy coder {coder}")));
    }
    let frames = r.u32()? as usize;
    let markers = r.u32()? as usize;
    let fps = r.f64()?;
    let tolerance = r.f64()?;
    let mut steps = [0.0; 6];
    for s in &mut steps {
        *s = r.f64()?;
        if !(s.is_finite() && *s > 1e-9 && *s < 1e12) {
            return Err(corrupt("quantisation step out of range"));
        }
    }
    let (beta, gamma, lag) = (r.f64()?, r.f64()?, r.f64()?);
    let ok = |v: f64, hi: f64| v.is_finite() && (0.0..=hi).contains(&v);
    if !(ok(beta, 16.0) && ok(gamma, 1.0) && ok(lag, 1e6)) {
        return Err(corrupt("drift parameters out of range"));
    }
    let (coef_order, root_order, extra_order) = (r.u8()?, r.u8()?, r.u8()?);
    let name_len = r.u16()? as usize;
    let name = String::from_utf8_lossy(r.take(name_len)?).into_owned();
    if markers != markers_expected {
        return Err(corrupt(format!(
            "{markers} markers, the model has {markers_expected}"
        )));
    }
    let f = 3 * markers;
    let k = r.u8()? as usize;
    if k > MAX_EXTRA {
        return Err(corrupt(format!("{k} extra vectors, at most {MAX_EXTRA}")));
    }
    let mut extra = Vec::with_capacity(k * f);
    for _ in 0..k {
        let scale = r.f32()? as f64;
        if !(scale.is_finite() && scale >= 0.0) {
            return Err(corrupt("extra vector scale not a number"));
        }
        extra.extend(r.take(f)?.iter().map(|&b| b as i8 as f64 * scale));
    }
    let count = r.u8()? as usize;
    if count != SECTIONS {
        return Err(corrupt(format!(
            "{count} sections, this version has {SECTIONS}"
        )));
    }
    let mut sections = Vec::with_capacity(count);
    for _ in 0..count {
        let len = r.u32()? as usize;
        let raw = if coder == 1 { r.u32()? as usize } else { 0 };
        sections.push((len, raw));
    }
    let body = sections
        .iter()
        .try_fold(r.pos, |a, s| a.checked_add(s.0))
        .ok_or_else(|| corrupt("section lengths overflow"))?;
    if body != payload.len() {
        return Err(corrupt("section lengths do not add up to the payload"));
    }
    Ok(Header {
        coder,
        frames,
        fps,
        name,
        params: Params {
            tolerance,
            s_c: steps[0],
            s_o: steps[1],
            s_h: steps[2],
            s_r: steps[3],
            s_w: steps[4],
            s_e: steps[5],
            beta,
            gamma,
            lag,
            coef_order,
            root_order,
            extra_order,
            extra_k: k,
            hysteresis: 0.0,
        },
        extra,
        sections,
        body: r.pos,
    })
}

/// Decodes a stream written by [`encode`] with the same model (checked by fingerprint). The take
/// has the model's labels, world coordinates (mm, Z up), and the encoded name, fps and missing
/// mask; missing samples are (0, 0, 0).
pub fn decode(model: &Model, bytes: &[u8]) -> Result<Take, CodecError> {
    let payload = open(bytes)?;
    let mut fp = Reader { b: payload, pos: 0 };
    let found = fp.u64()?;
    let expected = model_fingerprint(model);
    if found != expected {
        return Err(CodecError::WrongModel { expected, found });
    }
    check_model(model)?;
    let h = parse_header(payload, model.labels.len())?;
    let mut offset = h.body;
    let mut slices = Vec::with_capacity(SECTIONS);
    for &(len, _) in &h.sections {
        slices.push(&payload[offset..offset + len]);
        offset += len;
    }
    let g = Geometry::new(model).with_extra(h.extra.clone(), false);
    if h.coder == 0 {
        // A normalised frame makes at least 4 decisions in the root section, any other frame
        // one in the raw section, and every frame one in the mask section.
        let cap = |bytes: usize, per_frame: f64| {
            (bytes as f64 * 8.0 / (MIN_DECISION_BITS * per_frame)) as usize + 64
        };
        let max_frames = cap(slices[S_MASK].len(), 1.0)
            .min(cap(slices[S_ROOT].len(), 4.0) + cap(slices[S_RAW].len(), 1.0));
        if h.frames > max_frames {
            return Err(corrupt(format!(
                "{} frames cannot fit in sections of {} bytes",
                h.frames,
                payload.len()
            )));
        }
        let srcs = slices
            .iter()
            .map(|s| RangeDecoder::new(s))
            .collect::<Result<Vec<_>, _>>()?;
        decode_frames(&g, &h, srcs)
    } else {
        // Every frame writes at least one byte to the mask section.
        if h.frames > h.sections[S_MASK].1 {
            return Err(corrupt("more frames than mask symbols"));
        }
        let srcs = slices
            .iter()
            .zip(&h.sections)
            .map(|(s, &(_, raw))| unzstd(s, raw, h.frames, g.markers))
            .collect::<Result<Vec<_>, _>>()?;
        decode_frames(&g, &h, srcs)
    }
}

fn unzstd(
    data: &[u8],
    raw: usize,
    frames: usize,
    markers: usize,
) -> Result<ByteSource, CodecError> {
    use std::io::Read;
    // No frame writes more than a few bytes per marker coordinate to any section.
    let cap = (frames as u64 + 1) * (markers as u64 * 3 * 11 + 128);
    if raw as u64 > cap {
        return Err(corrupt("section larger than its frames can produce"));
    }
    let mut out = Vec::new();
    let dec = zstd::stream::read::Decoder::new(data).map_err(|e| corrupt(format!("zstd: {e}")))?;
    dec.take(raw as u64 + 1)
        .read_to_end(&mut out)
        .map_err(|e| corrupt(format!("zstd: {e}")))?;
    if out.len() != raw {
        return Err(corrupt("zstd section length mismatch"));
    }
    Ok(ByteSource { data: out, pos: 0 })
}

fn checked_add(a: i64, b: i64) -> Result<i64, CodecError> {
    a.checked_add(b)
        .filter(|v| v.unsigned_abs() < 1 << 52)
        .ok_or_else(|| corrupt("quantised value out of range"))
}

fn decode_frames<S: Source>(g: &Geometry, h: &Header, mut src: Vec<S>) -> Result<Take, CodecError> {
    let p = &h.params;
    let (m, f, d, k) = (g.markers, g.f, g.d, g.k);
    let leaves = g.model.tree.leaves.len();
    let mut cx = Contexts::new(m, d, k, g.leaf_bits);
    let mut st = State::new(m, d, k);
    // Capacity is grown as frames decode, so a lying frame count costs nothing up front.
    let mut positions = Vec::with_capacity(h.frames.min(1 << 16) * f);
    let mut missing_out = Vec::with_capacity(h.frames.min(1 << 16) * m);
    let mut x = vec![0.0f64; f];
    let mut prev_local = vec![0.0f64; f];
    let mut pred_q = vec![0i64; d];
    let mut ref_q = vec![0i64; d];
    let mut q = vec![0i64; d];
    let mut pred_u = vec![0i64; k];
    let mut u = vec![0i64; k];
    let mut corr: Corrections = Vec::new();
    for _ in 0..h.frames {
        read_mask(&mut src[S_MASK], &mut cx, &mut st)?;
        let root = if g.root_ok(&st.mask) {
            let rp = st.root_prediction(p.root_order);
            let mut rq = [0i64; 4];
            for ch in 0..4 {
                rq[ch] = checked_add(rp[ch], src[S_ROOT].int(&mut cx.root[ch])?)?;
            }
            let root = Root::from_ints(&rq, p.s_o, p.s_h);
            let fresh = (st.coef_run <= 1) as usize;
            let leaf = match st.prev {
                Prev::Model(l) if !src[S_LEAF].bit(&mut cx.leaf_same[fresh])? => l,
                _ => {
                    let id = src[S_LEAF].symbol(&mut cx.leaf_tree, g.leaf_bits)?;
                    if id as usize >= leaves {
                        return Err(corrupt(format!("leaf {id}, the model has {leaves}")));
                    }
                    id
                }
            };
            previous_local(&st, &root, &mut prev_local);
            coef_prediction(g, &st, p, leaf, &prev_local, &mut pred_q, &mut ref_q);
            let same = st.prev == Prev::Model(leaf);
            let reset = match st.prev {
                Prev::None => true,
                _ => src[S_RESID].bit(&mut cx.reset[same as usize])?,
            };
            for i in 0..d {
                let v = src[S_COEF].int(&mut cx.coef[i][(!same) as usize])?;
                q[i] = checked_add(pred_q[i], v)?;
            }
            if !reset {
                extra_prediction(&st, p, &mut pred_u);
                for i in 0..k {
                    u[i] = checked_add(pred_u[i], src[S_COEF].int(&mut cx.extra[i])?)?;
                }
            }
            let frame = Frame {
                leaf,
                reset,
                q: &q,
                ref_q: &ref_q,
                u: &u,
            };
            predict_model(g, &st, p, &frame, &prev_local, &mut x);
            read_corrections(&mut src[S_RESID], &mut cx.resid, &mut st, &mut corr)?;
            apply_corrections(&corr, p.s_r, &mut x);
            after_corrections(&mut st, p, reset, &corr, p.s_r, true);
            commit_model(&mut st, &frame, rq, &root, &x);
            Some(root)
        } else {
            x.copy_from_slice(&st.x_world);
            read_corrections(&mut src[S_RAW], &mut cx.raw, &mut st, &mut corr)?;
            apply_corrections(&corr, p.s_w, &mut x);
            after_corrections(&mut st, p, false, &corr, p.s_w, false);
            commit_raw(&mut st, &x);
            None
        };
        for (j, &miss) in st.mask.iter().enumerate() {
            missing_out.push(miss);
            if miss {
                positions.extend_from_slice(&[0.0; 3]);
            } else {
                positions.extend_from_slice(&emit(root.as_ref(), &x[3 * j..3 * j + 3]));
            }
        }
    }
    for s in &src {
        s.done()?;
    }
    Ok(Take {
        name: h.name.clone(),
        fps: h.fps,
        labels: g.model.labels.clone(),
        positions_mm: positions,
        missing: missing_out,
    })
}

// ---------------------------------------------------------------------------------------------
// Encoding.

/// What encoding needs of every frame, computed once (in parallel) for all settings.
struct Prepared {
    frames: usize,
    /// frames × markers.
    missing: Vec<bool>,
    /// frames × 3·markers, world, as in the take (zero where missing).
    world: Vec<f64>,
    root_ok: Vec<bool>,
    root_q: Vec<[i64; 4]>,
    roots: Vec<Root>,
    /// frames × 3·markers: the world pose in the local frame of the *decoded* root.
    local: Vec<f64>,
    leaf: Vec<u32>,
    /// Unquantised coefficients of `local` in `leaf` (least squares over present markers).
    coef: Vec<f64>,
    leaf_misfit: usize,
    leaf_switches: usize,
    /// Largest |coordinate|, for the f32 rounding margin.
    max_abs: f64,
    /// `MAX_EXTRA × f`: the take's motion vectors, best first, unquantised.
    extra: Vec<f64>,
}

fn step_or(name: &str, v: Option<f64>, default: f64) -> Result<f64, CodecError> {
    let s = v.unwrap_or(default);
    if !(s.is_finite() && (1e-6..1e9).contains(&s)) {
        return Err(CodecError::InvalidOptions(format!(
            "{name} must be a number in [1e-6, 1e9), got {s}"
        )));
    }
    Ok(s)
}

/// Compresses `take` (its markers selected by the model's labels) so that every decoded frame is
/// within ε RMS per marker, then decodes the result to prove it and to measure the errors.
pub fn encode(model: &Model, take: &Take, opts: &EncodeOptions) -> Result<Encoded, CodecError> {
    let start = Instant::now();
    let model_tol = model.params.tolerance_mm;
    let tol = opts.tolerance_mm.unwrap_or(model_tol);
    if !(tol.is_finite() && tol > 0.0) || tol > model_tol {
        return Err(CodecError::InvalidOptions(format!(
            "tolerance {tol} mm: must be positive and at most the model's ε = {model_tol} mm"
        )));
    }
    let ok = |v: f64, lo: f64, hi: f64| v.is_finite() && (lo..=hi).contains(&v);
    if !(ok(opts.velocity_gain, 0.0, 16.0)
        && ok(opts.velocity_decay, 0.0, 1.0)
        && ok(opts.velocity_lag, 0.0, 1e6)
        && ok(opts.leaf_stickiness, 1.0, f64::MAX))
    {
        return Err(CodecError::InvalidOptions(
            "velocity gain in [0, 16], decay in [0, 1], lag in [0, 1e6], leaf stickiness ≥ 1"
                .into(),
        ));
    }
    if !take.fps.is_finite() {
        return Err(CodecError::Unrepresentable(format!(
            "{}: fps {} is not a number",
            take.name, take.fps
        )));
    }
    let sel = take
        .select(&model.labels)
        .map_err(|lacking| CodecError::MissingMarkers {
            take: take.name.clone(),
            lacking,
        })?;
    if sel.frames() > u32::MAX as usize {
        return Err(CodecError::Unrepresentable("more than 2^32 frames".into()));
    }
    check_model(model)?;
    let g = Geometry::new(model);
    let st = &opts.steps;
    // Root: origin steps a fifth of ε; heading so that a point 0.5 m from the root moves as much.
    let s_o = step_or("origin step", st.origin_mm, 0.2 * tol)?;
    let s_h = step_or("heading step", st.heading_rad, s_o / 500.0)?;
    let prep = prepare(&g, &sel, tol, s_o, s_h, opts)?;
    // The largest correction step that still bounds every marker by ε after f32 rounding.
    let ulp = f32_spacing(prep.max_abs + 10.0 * tol);
    let cap = 2.0 / 3f64.sqrt() * (tol - 2.0 * 3f64.sqrt() * ulp);
    if cap <= 0.0 {
        return Err(CodecError::Unrepresentable(format!(
            "ε = {tol} mm is below the f32 resolution of coordinates up to {:.0} mm",
            prep.max_abs
        )));
    }
    let k_max = match st.extra_vectors {
        Some(k) if k > MAX_EXTRA => {
            return Err(CodecError::InvalidOptions(format!(
                "at most {MAX_EXTRA} extra vectors"
            )))
        }
        Some(k) => k,
        None => 0,
    };
    let base = Params {
        tolerance: tol,
        s_c: step_or("coefficient step", st.coef_mm, 2.0 * tol)?,
        s_o,
        s_h,
        s_r: step_or("residual step", st.residual_mm, 0.8 * tol)?.min(cap),
        s_w: step_or("raw step", st.raw_mm, cap)?.min(cap),
        s_e: step_or("extra step", st.extra_mm, tol)?,
        beta: opts.velocity_gain,
        gamma: opts.velocity_decay,
        lag: opts.velocity_lag,
        coef_order: 1,
        root_order: 2,
        extra_order: 2,
        extra_k: k_max.min(prep.extra.len() / g.f.max(1)),
        hysteresis: st.hysteresis.unwrap_or(0.5),
    };
    if !(0.0..=1.0).contains(&base.hysteresis) {
        return Err(CodecError::InvalidOptions(
            "hysteresis must be in [0, 1]".into(),
        ));
    }
    let fingerprint = model_fingerprint(model);
    let build = |p: &Params, range: std::ops::Range<usize>| {
        let extra = quantise_extra(&prep.extra, g.f, p.extra_k);
        let ge = g.with_extra(extra.1, true);
        let (sections, esc) = match opts.entropy {
            Entropy::Range => run_encoder(&ge, &prep, p, range, RangeEncoder::new),
            Entropy::Zstd => run_encoder(&ge, &prep, p, range, || ByteSink(Vec::new())),
        };
        (sections, esc, extra.0)
    };

    // Coordinate descent over the free settings, on sample blocks of the take.
    let mut candidates = 1usize;
    let mut best = base.clone();
    if opts.search && prep.frames > 0 {
        let blocks = sample_blocks(prep.frames);
        let cost = |p: &Params| -> f64 {
            let mut bytes = 0usize;
            let mut frames = 0usize;
            let mut basis = 0usize;
            for r in &blocks {
                let (sections, _, b) = build(p, r.clone());
                bytes += match opts.entropy {
                    Entropy::Range => sections.iter().map(|s| s.len()).sum::<usize>(),
                    Entropy::Zstd => sections
                        .iter()
                        .map(|s| zstd::bulk::compress(s, 19).map_or(s.len(), |c| c.len()))
                        .sum(),
                };
                frames += r.len();
                basis = b.len();
            }
            bytes as f64 * prep.frames as f64 / frames.max(1) as f64 + basis as f64
        };
        let mut best_cost = cost(&best);
        let k_all = prep.extra.len() / g.f.max(1);
        type Tweak = fn(&Params, f64) -> Params;
        // (values, how to apply one, only worth trying with extra vectors)
        let mut axes: Vec<(Vec<f64>, Tweak, bool)> = Vec::new();
        if st.extra_vectors.is_none() {
            let ks: Vec<f64> = [6usize, 12, 24]
                .into_iter()
                .filter(|&k| k <= k_all)
                .map(|k| k as f64)
                .collect();
            axes.push((
                ks,
                |p, v| Params {
                    extra_k: v as usize,
                    ..p.clone()
                },
                false,
            ));
        }
        if st.extra_mm.is_none() {
            axes.push((
                vec![0.5 * tol, 2.0 * tol],
                |p, v| Params {
                    s_e: v,
                    ..p.clone()
                },
                true,
            ));
        }
        if st.residual_mm.is_none() {
            axes.push((
                [0.6, 1.0, 1.15]
                    .iter()
                    .map(|k| (k * tol).min(cap))
                    .collect(),
                |p, v| Params {
                    s_r: v,
                    ..p.clone()
                },
                false,
            ));
        }
        if st.coef_mm.is_none() {
            axes.push((
                vec![1.0 * tol, 4.0 * tol],
                |p, v| Params {
                    s_c: v,
                    ..p.clone()
                },
                false,
            ));
        }
        if st.hysteresis.is_none() {
            axes.push((
                vec![0.3, 0.7],
                |p, v| Params {
                    hysteresis: v,
                    ..p.clone()
                },
                false,
            ));
        }
        axes.push((
            vec![2.0],
            |p, v| Params {
                coef_order: v as u8,
                ..p.clone()
            },
            false,
        ));
        axes.push((
            vec![1.0],
            |p, v| Params {
                extra_order: v as u8,
                ..p.clone()
            },
            true,
        ));
        for (values, tweak, needs_extra) in axes {
            if needs_extra && best.extra_k == 0 {
                continue;
            }
            let trials: Vec<Params> = values
                .iter()
                .map(|&v| tweak(&best, v))
                .filter(|p| *p != best)
                .collect();
            candidates += trials.len();
            let costs: Vec<f64> = trials.par_iter().map(&cost).collect();
            for (p, c) in trials.into_iter().zip(costs) {
                if c < best_cost {
                    best_cost = c;
                    best = p;
                }
            }
        }
    }
    let (sections, mut escapes, extra_bytes) = build(&best, 0..prep.frames);
    let (bytes, mut parts) = assemble(
        &sel,
        fingerprint,
        &best,
        opts.entropy,
        &extra_bytes,
        sections,
    );
    parts.extra_basis = extra_bytes.len();
    parts.header -= extra_bytes.len();
    escapes.leaf_misfit_frames = prep.leaf_misfit;
    escapes.leaf_switches = prep.leaf_switches;
    let encode_seconds = start.elapsed().as_secs_f64();

    // Prove the bound: decode and measure every frame.
    let t0 = Instant::now();
    let out = decode(model, &bytes)?;
    let decode_seconds = t0.elapsed().as_secs_f64();
    let (m, n) = (g.markers, prep.frames);
    if out.frames() != n || out.missing != prep.missing {
        return Err(CodecError::Corrupt(
            "internal error: the decoded frames or missing mask differ".into(),
        ));
    }
    let mut sse = 0.0;
    let mut present = 0usize;
    let mut max_frame = 0.0f64;
    for fr in 0..n {
        let mut e2 = 0.0;
        let mut count = 0usize;
        for j in 0..m {
            if prep.missing[fr * m + j] {
                continue;
            }
            count += 1;
            let i = (fr * m + j) * 3;
            for a in 0..3 {
                let dlt = out.positions_mm[i + a] as f64 - prep.world[i + a];
                e2 += dlt * dlt;
            }
        }
        if count == 0 {
            continue;
        }
        sse += e2;
        present += count;
        let rms = (e2 / count as f64).sqrt();
        if rms.is_nan() || rms > tol {
            return Err(CodecError::BoundViolated {
                frame: fr,
                rms_mm: rms,
                tolerance_mm: tol,
            });
        }
        max_frame = max_frame.max(rms);
    }
    let raw_f32_bytes = n * m * 12;
    let model_bytes = model_file_bytes(model);
    let decoder_model_bytes = model
        .tree
        .leaves
        .iter()
        .map(|l| 4 * (l.mean.len() + l.basis.len()))
        .sum::<usize>()
        + model.labels.iter().map(|l| l.len() + 1).sum::<usize>();
    let stats = CodecStats {
        take: sel.name.clone(),
        frames: n,
        markers: m,
        fps: sel.fps,
        tolerance_mm: tol,
        entropy: opts.entropy,
        leaf_search: opts.leaf_search,
        steps: StepStats {
            coef_mm: best.s_c,
            origin_mm: best.s_o,
            heading_rad: best.s_h,
            residual_mm: best.s_r,
            raw_mm: best.s_w,
            extra_mm: best.s_e,
            extra_vectors: best.extra_k,
            hysteresis: best.hysteresis,
            velocity_gain: best.beta,
            velocity_decay: best.gamma,
            coef_order: best.coef_order,
            root_order: best.root_order,
            extra_order: best.extra_order,
        },
        escapes,
        ratio: raw_f32_bytes as f64 / parts.total as f64,
        ratio_with_model: raw_f32_bytes as f64 / (parts.total + model_bytes) as f64,
        ratio_with_decoder_model: raw_f32_bytes as f64 / (parts.total + decoder_model_bytes) as f64,
        decoder_model_bytes,
        bytes: parts,
        raw_f32_bytes,
        model_bytes,
        rms_mm: if present > 0 {
            (sse / present as f64).sqrt()
        } else {
            0.0
        },
        max_frame_rms_mm: max_frame,
        present_samples: present,
        paper_count: paper_count(model, n),
        candidates,
        encode_seconds,
        decode_seconds,
    };
    Ok(Encoded { bytes, stats })
}

/// Size of the model file [`crate::model::artifact::to_bytes`] writes (its 24-byte header and the
/// bincode payload), computed without serialising the model.
fn model_file_bytes(model: &Model) -> usize {
    use bincode::Options;
    24 + bincode::DefaultOptions::new()
        .serialized_size(model)
        .map_or(0, |n| n as usize)
}

/// The spacing of f32 values at magnitude `v`.
fn f32_spacing(v: f64) -> f64 {
    let b = (v.abs().max(1.0) as f32).to_bits();
    (f32::from_bits(b + 1) - f32::from_bits(b)) as f64
}

/// Up to four blocks of 400 frames spread over the take (the whole take when short).
fn sample_blocks(n: usize) -> Vec<std::ops::Range<usize>> {
    const BLOCK: usize = 300;
    const COUNT: usize = 4;
    if n <= BLOCK * COUNT {
        return std::iter::once(0..n).collect();
    }
    (0..COUNT)
        .map(|i| {
            let s = i * (n - BLOCK) / (COUNT - 1);
            s..s + BLOCK
        })
        .collect()
}

/// The first `k` extra vectors quantised to i8 with a scale each: (stream bytes, dequantised).
fn quantise_extra(extra: &[f64], f: usize, k: usize) -> (Vec<u8>, Vec<f64>) {
    let k = k.min(extra.len() / f.max(1)).min(MAX_EXTRA);
    let mut bytes = vec![k as u8];
    let mut deq = Vec::with_capacity(k * f);
    for row in extra.chunks_exact(f).take(k) {
        let max = row.iter().fold(0.0f64, |a, &v| a.max(v.abs()));
        let scale = (max / 127.0) as f32;
        bytes.extend_from_slice(&scale.to_bits().to_le_bytes());
        let s = scale as f64;
        for &v in row {
            let q = if s > 0.0 {
                (v / s).round().clamp(-127.0, 127.0) as i8
            } else {
                0
            };
            bytes.push(q as u8);
            deq.push(q as f64 * s);
        }
    }
    (bytes, deq)
}

fn assemble(
    take: &Take,
    fingerprint: u64,
    p: &Params,
    entropy: Entropy,
    extra: &[u8],
    sections: Vec<Vec<u8>>,
) -> (Vec<u8>, PartBytes) {
    let sections: Vec<(Vec<u8>, usize)> = match entropy {
        Entropy::Range => sections.into_iter().map(|s| (s, 0)).collect(),
        Entropy::Zstd => sections
            .into_iter()
            .map(|s| {
                let raw = s.len();
                let c = zstd::bulk::compress(&s, 19).expect("zstd compresses to memory");
                (c, raw)
            })
            .collect(),
    };
    let mut pre = Vec::new();
    pre.extend_from_slice(&fingerprint.to_le_bytes());
    pre.push(entropy.id());
    pre.extend_from_slice(&(take.frames() as u32).to_le_bytes());
    pre.extend_from_slice(&(take.points() as u32).to_le_bytes());
    pre.extend_from_slice(&take.fps.to_le_bytes());
    pre.extend_from_slice(&p.tolerance.to_le_bytes());
    for s in [
        p.s_c, p.s_o, p.s_h, p.s_r, p.s_w, p.s_e, p.beta, p.gamma, p.lag,
    ] {
        pre.extend_from_slice(&s.to_le_bytes());
    }
    pre.extend_from_slice(&[p.coef_order, p.root_order, p.extra_order]);
    let name = truncate_utf8(&take.name, u16::MAX as usize);
    pre.extend_from_slice(&(name.len() as u16).to_le_bytes());
    pre.extend_from_slice(name.as_bytes());
    pre.extend_from_slice(extra);
    pre.push(SECTIONS as u8);
    for (s, raw) in &sections {
        pre.extend_from_slice(&(s.len() as u32).to_le_bytes());
        if entropy == Entropy::Zstd {
            pre.extend_from_slice(&(*raw as u32).to_le_bytes());
        }
    }
    let header = HEADER + pre.len();
    let mut payload = pre;
    for (s, _) in &sections {
        payload.extend_from_slice(s);
    }
    let out = framing::seal(MAGIC, FORMAT_VERSION, &payload);
    let len = |i: usize| sections[i].0.len();
    let parts = PartBytes {
        header,
        extra_basis: 0,
        missing_mask: len(S_MASK),
        root_trajectory: len(S_ROOT),
        leaf_ids: len(S_LEAF),
        coefficients: len(S_COEF),
        residual_escapes: len(S_RESID),
        raw_escapes: len(S_RAW),
        total: out.len(),
    };
    (out, parts)
}

fn truncate_utf8(s: &str, max: usize) -> &str {
    if s.len() <= max {
        return s;
    }
    let mut end = max;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

/// Per frame: mask, root quantisation, local targets, leaf choice and coefficients; then the
/// take's extra motion vectors.
fn prepare(
    g: &Geometry,
    sel: &Take,
    tol: f64,
    s_o: f64,
    s_h: f64,
    opts: &EncodeOptions,
) -> Result<Prepared, CodecError> {
    let (m, f) = (g.markers, g.f);
    let n = sel.frames();
    let mut missing = sel.missing.clone();
    let mut world = vec![0.0f64; n * f];
    let mut max_abs = 0.0f64;
    for ((v, w), miss) in sel
        .positions_mm
        .chunks_exact(3)
        .zip(world.chunks_exact_mut(3))
        .zip(missing.iter_mut())
    {
        if v.iter().any(|c| !c.is_finite()) {
            *miss = true;
        }
        if *miss {
            continue;
        }
        for (o, &c) in w.iter_mut().zip(v) {
            max_abs = max_abs.max((c as f64).abs());
            *o = c as f64;
        }
    }
    if max_abs > MAX_ABS_MM {
        return Err(CodecError::Unrepresentable(format!(
            "{}: a coordinate of {max_abs:.3e} mm is beyond ±{MAX_ABS_MM:.0e} mm",
            sel.name
        )));
    }
    let root_ok: Vec<bool> = missing
        .chunks_exact(m)
        .map(|miss| g.root_ok(miss))
        .collect();
    // Root: quantise, unwrapping the heading against the previous decoded heading.
    let mut root_q = vec![[0i64; 4]; n];
    let identity = Root {
        o: [0.0; 3],
        s: 0.0,
        c: 1.0,
    };
    let mut roots = vec![identity; n];
    // The pelvis root of every normalised frame, heading unwrapped along the take.
    let mut raw_root = vec![[0.0f64; 4]; n];
    let mut last_heading: Option<f64> = None;
    let tau = std::f64::consts::TAU;
    let mut pose = vec![0f32; f];
    for fr in 0..n {
        if !root_ok[fr] {
            continue;
        }
        for (p, &w) in pose.iter_mut().zip(&world[fr * f..(fr + 1) * f]) {
            *p = w as f32;
        }
        let t = g.model.root.transform(&pose);
        let mut h = t.heading_rad;
        if !h.is_finite() {
            h = last_heading.unwrap_or(0.0);
        }
        if let Some(prev) = last_heading {
            h = prev + (h - prev - tau * ((h - prev) / tau).round());
        }
        last_heading = Some(h);
        raw_root[fr] = [t.origin_mm[0], t.origin_mm[1], t.origin_mm[2], h];
    }
    // Any root trajectory decodes exactly (the local targets follow it), so a smoothed one is
    // used: cheaper to predict. A centred moving average within runs of normalised frames.
    let w = opts.root_smoothing;
    let mut smooth = raw_root.clone();
    if w > 0 {
        let mut start = 0;
        while start < n {
            if !root_ok[start] {
                start += 1;
                continue;
            }
            let mut end = start;
            while end < n && root_ok[end] {
                end += 1;
            }
            for fr in start..end {
                let (lo, hi) = (fr.saturating_sub(w).max(start), (fr + w + 1).min(end));
                let mut acc = [0.0f64; 4];
                for r in &raw_root[lo..hi] {
                    for (a, v) in acc.iter_mut().zip(r) {
                        *a += v;
                    }
                }
                for (o, a) in smooth[fr].iter_mut().zip(acc) {
                    *o = a / (hi - lo) as f64;
                }
            }
            start = end;
        }
    }
    for fr in 0..n {
        if !root_ok[fr] {
            continue;
        }
        let r = smooth[fr];
        let q = [
            (r[0] / s_o).round() as i64,
            (r[1] / s_o).round() as i64,
            (r[2] / s_o).round() as i64,
            (r[3] / s_h).round() as i64,
        ];
        if q.iter().any(|v| v.unsigned_abs() >= 1 << 50) {
            return Err(CodecError::Unrepresentable(
                "root trajectory out of range for its quantisation".into(),
            ));
        }
        root_q[fr] = q;
        roots[fr] = Root::from_ints(&q, s_o, s_h);
    }
    // Local targets under the decoded roots.
    let mut local = vec![0.0f64; n * f];
    local.par_chunks_mut(f).enumerate().for_each(|(fr, out)| {
        if !root_ok[fr] {
            return;
        }
        let miss = &missing[fr * m..(fr + 1) * m];
        for (j, (o, w)) in out
            .chunks_exact_mut(3)
            .zip(world[fr * f..(fr + 1) * f].chunks_exact(3))
            .enumerate()
        {
            if !miss[j] {
                o.copy_from_slice(&roots[fr].local_of(w));
            }
        }
    });
    // Leaf candidates and their squared PCA errors.
    let leaves = g.model.tree.leaves.len();
    let search = match opts.leaf_search {
        LeafSearch::Auto if leaves <= 512 => LeafSearch::All,
        LeafSearch::Auto => LeafSearch::Neighbourhood(4),
        s => s,
    };
    let cands = leaf_errors(g, &local, &missing, &root_ok, search);
    // Leaf choice with hysteresis.
    let mut leaf = vec![0u32; n];
    let mut prev: Option<u32> = None;
    let (mut switches, mut misfit) = (0, 0);
    let mut r = vec![0f32; f];
    for fr in 0..n {
        if !root_ok[fr] {
            continue;
        }
        let c = &cands[fr];
        let (best, best_e) = c
            .iter()
            .copied()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("at least one candidate leaf");
        let miss = &missing[fr * m..(fr + 1) * m];
        let budget = miss.iter().filter(|&&x| !x).count() as f64 * tol * tol;
        let error_of = |l: u32, r: &mut Vec<f32>| {
            c.iter()
                .find(|(cl, _)| *cl == l)
                .map(|c| c.1)
                .unwrap_or_else(|| masked_error2(g, l, &local[fr * f..(fr + 1) * f], miss, r))
        };
        let chosen = match prev {
            Some(p) if p != best => {
                let e = error_of(p, &mut r);
                if e <= best_e * opts.leaf_stickiness || e <= 0.5 * budget {
                    p
                } else {
                    best
                }
            }
            _ => best,
        };
        if prev.is_some_and(|p| p != chosen) {
            switches += 1;
        }
        if error_of(chosen, &mut r) > budget {
            misfit += 1;
        }
        leaf[fr] = chosen;
        prev = Some(chosen);
    }
    // Coefficients (least squares over present markers) in the chosen leaves.
    let d = g.d;
    let mut coef = vec![0.0f64; n * d];
    if d > 0 {
        coef.par_chunks_mut(d).enumerate().for_each(|(fr, out)| {
            if !root_ok[fr] {
                return;
            }
            let x = &local[fr * f..(fr + 1) * f];
            let miss = &missing[fr * m..(fr + 1) * m];
            let (mean, basis) = g.leaf(leaf[fr]);
            let r: Vec<f64> = x.iter().zip(mean).map(|(&a, &b)| a - b as f64).collect();
            masked_ls(basis, f, &r, miss, true, None, out);
        });
    }
    let wanted = match opts.steps.extra_vectors {
        Some(k) => k,
        None if opts.search => 24,
        None => 0,
    };
    let extra = motion_vectors(g, &local, &missing, &root_ok, &leaf, wanted.min(MAX_EXTRA));
    Ok(Prepared {
        frames: n,
        missing,
        world,
        root_ok,
        root_q,
        roots,
        local,
        leaf,
        coef,
        leaf_misfit: misfit,
        leaf_switches: switches,
        max_abs,
        extra,
    })
}

/// The take's motion the leaves miss: the leading eigenvectors of the covariance of
/// `(I - BᵀB)(xₜ - xₜ₋₁)` over consecutive normalised frames with every marker present.
fn motion_vectors(
    g: &Geometry,
    local: &[f64],
    missing: &[bool],
    root_ok: &[bool],
    leaf: &[u32],
    k: usize,
) -> Vec<f64> {
    let (m, f, d) = (g.markers, g.f, g.d);
    let n = root_ok.len();
    let full = |fr: usize| root_ok[fr] && missing[fr * m..(fr + 1) * m].iter().all(|&x| !x);
    let pairs: Vec<usize> = (1..n).filter(|&fr| full(fr) && full(fr - 1)).collect();
    if pairs.len() < 2 || k == 0 {
        return Vec::new();
    }
    // At most ~20000 samples, evenly spread.
    let stride = pairs.len().div_ceil(20_000);
    let chosen: Vec<usize> = pairs.iter().step_by(stride).copied().collect();
    // Z: one row per sample, then the covariance ZᵀZ by GEMM.
    let mut z = vec![0.0f64; chosen.len() * f];
    z.par_chunks_mut(f).zip(&chosen).for_each(|(zr, &fr)| {
        for (o, (a, b)) in zr.iter_mut().zip(
            local[fr * f..(fr + 1) * f]
                .iter()
                .zip(&local[(fr - 1) * f..fr * f]),
        ) {
            *o = a - b;
        }
        let (_, basis) = g.leaf(leaf[fr]);
        for row in basis.chunks_exact(f).take(d) {
            let c: f64 = row.iter().zip(zr.iter()).map(|(&b, &v)| b as f64 * v).sum();
            for (o, &b) in zr.iter_mut().zip(row) {
                *o -= c * b as f64;
            }
        }
    });
    let mut cov = vec![0.0f64; f * f];
    let s = chosen.len();
    // SAFETY: `z` is s × f and `cov` f × f, row-major, as the strides say; no aliasing.
    unsafe {
        matrixmultiply::dgemm(
            f,
            s,
            f,
            1.0,
            z.as_ptr(),
            1,
            f as isize,
            z.as_ptr(),
            f as isize,
            1,
            0.0,
            cov.as_mut_ptr(),
            f as isize,
            1,
        );
    }
    let eig = nalgebra::SymmetricEigen::new(nalgebra::DMatrix::from_vec(f, f, cov));
    let mut order: Vec<usize> = (0..f).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let mut out = Vec::with_capacity(k * f);
    for &i in order.iter().take(k.min(f)) {
        if eig.eigenvalues[i] <= 0.0 {
            break;
        }
        out.extend(eig.eigenvectors.column(i).iter());
    }
    out
}

/// Per normalised frame: candidate leaves and their squared PCA errors. With every leaf as
/// candidate and no marker missing, all leaves are scored at once from `W·x` (one GEMM per block
/// of frames, `W` stacking each leaf's mean and basis): `‖x-μ‖² - Σ_k (b_k·x - b_k·μ)²`.
fn leaf_errors(
    g: &Geometry,
    local: &[f64],
    missing: &[bool],
    root_ok: &[bool],
    search: LeafSearch,
) -> Vec<Vec<(u32, f64)>> {
    let (m, f, d) = (g.markers, g.f, g.d);
    let n = root_ok.len();
    let leaves = &g.model.tree.leaves;
    let nl = leaves.len();
    let full = |fr: usize| missing[fr * m..(fr + 1) * m].iter().all(|&x| !x);
    let slow = |fr: usize| -> Vec<(u32, f64)> {
        let x = &local[fr * f..(fr + 1) * f];
        let miss = &missing[fr * m..(fr + 1) * m];
        let mut r = vec![0f32; f];
        candidate_leaves(g, x, miss, search)
            .into_iter()
            .map(|l| (l, masked_error2(g, l, x, miss, &mut r)))
            .collect()
    };
    if search != LeafSearch::All {
        return (0..n)
            .into_par_iter()
            .map(|fr| if root_ok[fr] { slow(fr) } else { Vec::new() })
            .collect();
    }
    // W: nl·(d+1) rows of f: each leaf's mean then its basis rows.
    let rows = nl * (d + 1);
    let mut w = vec![0.0f64; rows * f];
    let mut mu2 = vec![0.0f64; nl];
    let mut bmu = vec![0.0f64; nl * d];
    for (l, leaf) in leaves.iter().enumerate() {
        let base = l * (d + 1) * f;
        for (o, &v) in w[base..base + f].iter_mut().zip(&leaf.mean) {
            *o = v as f64;
        }
        mu2[l] = leaf.mean.iter().map(|&v| (v as f64).powi(2)).sum();
        for (k, row) in leaf.basis.chunks_exact(f).take(d).enumerate() {
            let o = &mut w[base + (k + 1) * f..base + (k + 2) * f];
            for (a, &v) in o.iter_mut().zip(row) {
                *a = v as f64;
            }
            bmu[l * d + k] = row
                .iter()
                .zip(&leaf.mean)
                .map(|(&b, &mm)| b as f64 * mm as f64)
                .sum();
        }
    }
    const BLOCK: usize = 256;
    let blocks: Vec<usize> = (0..n).step_by(BLOCK).collect();
    let parts: Vec<Vec<Vec<(u32, f64)>>> = blocks
        .par_iter()
        .map(|&start| {
            let end = (start + BLOCK).min(n);
            let b = end - start;
            let mut y = vec![0.0f64; b * rows];
            // y (b × rows) = X (b × f) · Wᵀ (f × rows).
            // SAFETY: the pointers and strides describe the live `local`, `w` and `y` buffers
            // with exactly these shapes; `y` aliases neither input.
            unsafe {
                matrixmultiply::dgemm(
                    b,
                    f,
                    rows,
                    1.0,
                    local[start * f..].as_ptr(),
                    f as isize,
                    1,
                    w.as_ptr(),
                    1,
                    f as isize,
                    0.0,
                    y.as_mut_ptr(),
                    rows as isize,
                    1,
                );
            }
            (start..end)
                .map(|fr| {
                    if !root_ok[fr] {
                        return Vec::new();
                    }
                    if !full(fr) {
                        return slow(fr);
                    }
                    let x = &local[fr * f..(fr + 1) * f];
                    let x2: f64 = x.iter().map(|v| v * v).sum();
                    let yr = &y[(fr - start) * rows..(fr - start + 1) * rows];
                    (0..nl)
                        .map(|l| {
                            let yl = &yr[l * (d + 1)..(l + 1) * (d + 1)];
                            let mut e2 = x2 - 2.0 * yl[0] + mu2[l];
                            for k in 0..d {
                                let c = yl[k + 1] - bmu[l * d + k];
                                e2 -= c * c;
                            }
                            (l as u32, e2.max(0.0))
                        })
                        .collect()
                })
                .collect()
        })
        .collect();
    parts.into_iter().flatten().collect()
}

fn candidate_leaves(g: &Geometry, x: &[f64], miss: &[bool], search: LeafSearch) -> Vec<u32> {
    use crate::model::tree::NodeKind;
    let tree = &g.model.tree;
    if search == LeafSearch::All {
        return (0..tree.leaves.len() as u32).collect();
    }
    // The tree's leaf from the principal features (a missing marker's at the root's origin).
    let s: Vec<f32> = tree
        .principal_features
        .iter()
        .map(|&c| if miss[c / 3] { 0.0 } else { x[c] as f32 })
        .collect();
    let path = tree.path(&s);
    let own = match tree.nodes[*path.last().expect("non-empty path") as usize].kind {
        NodeKind::Leaf(l) => l,
        NodeKind::Split(_) => 0,
    };
    let LeafSearch::Neighbourhood(up) = search else {
        return vec![own];
    };
    let mut anc = path.len().saturating_sub(1 + up as usize);
    loop {
        let mut out = Vec::new();
        collect_leaves(tree, path[anc] as usize, &mut out, 256);
        if out.len() <= 256 || anc + 1 >= path.len() {
            if !out.contains(&own) {
                out.push(own);
            }
            return out;
        }
        anc += 1;
    }
}

fn collect_leaves(tree: &crate::model::tree::Tree, node: usize, out: &mut Vec<u32>, cap: usize) {
    use crate::model::tree::NodeKind;
    if out.len() > cap {
        return;
    }
    match &tree.nodes[node].kind {
        NodeKind::Leaf(l) => out.push(*l),
        NodeKind::Split(sp) => {
            for &c in &sp.children {
                collect_leaves(tree, c as usize, out, cap);
            }
        }
    }
}

/// Squared residual of `x` after projection on leaf `l`, missing markers left out (projected as
/// if the basis were still orthonormal: a ranking proxy). `r` is scratch of length `f`.
fn masked_error2(g: &Geometry, l: u32, x: &[f64], miss: &[bool], r: &mut Vec<f32>) -> f64 {
    let (mean, basis) = g.leaf(l);
    let f = g.f;
    r.clear();
    r.extend(x.iter().zip(mean).enumerate().map(|(i, (&xi, &mi))| {
        if miss[i / 3] {
            0.0
        } else {
            (xi - mi as f64) as f32
        }
    }));
    let mut e2 = crate::model::tree::dot(r, r) as f64;
    for row in basis.chunks_exact(f).take(g.d) {
        let c = crate::model::tree::dot(row, r) as f64;
        e2 -= c * c;
    }
    e2.max(0.0)
}

/// Least-squares coefficients `argmin_c ‖M(r - Σ c_k row_k)‖²` over present markers; the plain
/// projection when the rows are orthonormal and nothing is missing, `chol` (the Cholesky factor
/// of the rows' Gram matrix) when given and nothing is missing. A tiny ridge keeps a degenerate
/// mask solvable.
fn masked_ls<T: Copy + Into<f64>>(
    rows: &[T],
    f: usize,
    r: &[f64],
    miss: &[bool],
    orthonormal: bool,
    chol: Option<&[f64]>,
    out: &mut [f64],
) {
    let any_missing = miss.iter().any(|&v| v);
    // The masked residual: zero at missing markers, so the products below skip them.
    let masked: Vec<f64>;
    let r = if any_missing {
        masked = r
            .iter()
            .enumerate()
            .map(|(i, &v)| if miss[i / 3] { 0.0 } else { v })
            .collect();
        &masked[..]
    } else {
        r
    };
    for (o, row) in out.iter_mut().zip(rows.chunks_exact(f)) {
        *o = dot64(row, r);
    }
    if orthonormal && !any_missing {
        return;
    }
    match chol {
        Some(lo) if !any_missing => cholesky_solve(lo, out),
        _ => {
            let lo = gram_cholesky(rows, f, out.len(), any_missing.then_some(miss));
            cholesky_solve(&lo, out);
        }
    }
}

/// `Σ a_i b_i` in f64 with four accumulators.
fn dot64<T: Copy + Into<f64>>(a: &[T], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (ac, bc) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ac
        .remainder()
        .iter()
        .zip(bc.remainder())
        .map(|(&x, &y)| x.into() * y)
        .sum();
    for (x, y) in ac.zip(bc) {
        for i in 0..4 {
            acc[i] += x[i].into() * y[i];
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// Cholesky factor (lower, row-major `d × d`) of the Gram matrix of the first `d` rows, over the
/// coordinates of present markers, with a tiny ridge.
fn gram_cholesky<T: Copy + Into<f64>>(
    rows: &[T],
    f: usize,
    d: usize,
    miss: Option<&[bool]>,
) -> Vec<f64> {
    let row = |k: usize| &rows[k * f..(k + 1) * f];
    let mut gram = vec![0.0f64; d * d];
    for a in 0..d {
        for b in 0..=a {
            let s: f64 = row(a)
                .iter()
                .zip(row(b))
                .enumerate()
                .filter(|(i, _)| miss.is_none_or(|m| !m[i / 3]))
                .map(|(_, (&x, &y))| x.into() * y.into())
                .sum();
            gram[a * d + b] = s;
            gram[b * d + a] = s;
        }
    }
    let trace: f64 = (0..d).map(|a| gram[a * d + a]).sum();
    for a in 0..d {
        gram[a * d + a] += 1e-9 * (trace / d.max(1) as f64) + 1e-12;
    }
    let mut lo = vec![0.0f64; d * d];
    for i in 0..d {
        for j in 0..=i {
            let mut s = gram[i * d + j];
            for k in 0..j {
                s -= lo[i * d + k] * lo[j * d + k];
            }
            if i == j {
                lo[i * d + i] = s.max(1e-12).sqrt();
            } else {
                lo[i * d + j] = s / lo[j * d + j];
            }
        }
    }
    lo
}

/// Solves `L Lᵀ c = b` in place.
fn cholesky_solve(lo: &[f64], b: &mut [f64]) {
    let d = b.len();
    for i in 0..d {
        let mut s = b[i];
        for k in 0..i {
            s -= lo[i * d + k] * b[k];
        }
        b[i] = s / lo[i * d + i];
    }
    for i in (0..d).rev() {
        let mut s = b[i];
        for k in i + 1..d {
            s -= lo[k * d + i] * b[k];
        }
        b[i] = s / lo[i * d + i];
    }
}

/// One frame's target: the pose to reach (local for normalised frames, world otherwise), the
/// take's world coordinates, its decoded root and missing mask, and `slack`: a bound on how much
/// the f32 rounding of the output can move the frame's error norm (mm).
struct Target<'a> {
    pose: &'a [f64],
    world: &'a [f64],
    root: Option<&'a Root>,
    miss: &'a [bool],
    slack: f64,
}

/// Chooses per-marker corrections of `x` toward the target with step `step`: none if the frame is
/// within the budget, else the largest errors first until the squared error is at most
/// `hysteresis × budget`; then the exact check on the emitted f32 world coordinates, correcting
/// more markers while it fails. Applies them to `x` and returns them sorted by marker.
fn choose_corrections(
    t: &Target,
    tol: f64,
    step: f64,
    hysteresis: f64,
    x: &mut [f64],
) -> Corrections {
    let present = t.miss.iter().filter(|&&v| !v).count();
    let budget = present as f64 * tol * tol;
    let mut err: Vec<(f64, usize)> = Vec::with_capacity(t.miss.len());
    let mut total = 0.0;
    for (j, &miss) in t.miss.iter().enumerate() {
        if miss {
            continue;
        }
        let e2: f64 = (0..3)
            .map(|a| (t.pose[3 * j + a] - x[3 * j + a]).powi(2))
            .sum();
        total += e2;
        err.push((e2, j));
    }
    let exact = |x: &[f64]| -> f64 {
        let mut s = 0.0;
        for (j, &miss) in t.miss.iter().enumerate() {
            if miss {
                continue;
            }
            let o = emit(t.root, &x[3 * j..3 * j + 3]);
            for a in 0..3 {
                s += (o[a] as f64 - t.world[3 * j + a]).powi(2);
            }
        }
        s
    };
    // Within the budget for sure, or after checking the emitted coordinates.
    let within = |total: f64, x: &[f64]| {
        total.max(0.0).sqrt() + t.slack <= budget.sqrt() || (total <= budget && exact(x) <= budget)
    };
    let mut corr: Corrections = Vec::new();
    if within(total, x) {
        return corr;
    }
    err.sort_by(|a, b| b.0.total_cmp(&a.0));
    let fix = |j: usize, x: &mut [f64], corr: &mut Corrections| -> f64 {
        let mut v = [0i64; 3];
        let (mut old, mut new) = (0.0, 0.0);
        for a in 0..3 {
            let e = t.pose[3 * j + a] - x[3 * j + a];
            v[a] = (e / step).round() as i64;
            old += e * e;
            new += (e - v[a] as f64 * step).powi(2);
        }
        if v == [0; 3] {
            return 0.0;
        }
        for a in 0..3 {
            x[3 * j + a] += v[a] as f64 * step;
        }
        corr.push((j, v));
        new - old
    };
    let goal = hysteresis * budget;
    let mut i = 0;
    while i < err.len() && total > goal {
        total += fix(err[i].1, x, &mut corr);
        i += 1;
    }
    while i < err.len() && !within(total, x) {
        total += fix(err[i].1, x, &mut corr);
        i += 1;
    }
    corr.sort_by_key(|c| c.0);
    corr
}

/// Rough bit cost of corrections and coded integers, to choose between carry and reset.
fn cost_estimate(corr: &Corrections, ints: &[i64]) -> f64 {
    let bits = |v: i64| {
        if v == 0 {
            0.5
        } else {
            2.5 + 2.0 * (63 - v.unsigned_abs().leading_zeros()) as f64
        }
    };
    let c: f64 = corr
        .iter()
        .map(|(_, v)| 3.0 + v.iter().map(|&a| bits(a)).sum::<f64>())
        .sum();
    c + ints.iter().map(|&v| bits(v)).sum::<f64>()
}

/// Encodes frames `range` from a fresh state; returns the section bytes and escape counts.
fn run_encoder<S: Sink>(
    g: &Geometry,
    prep: &Prepared,
    p: &Params,
    range: std::ops::Range<usize>,
    mk: impl Fn() -> S,
) -> (Vec<Vec<u8>>, EscapeStats) {
    let (m, f, d, k) = (g.markers, g.f, g.d, g.k);
    let mut sinks: Vec<S> = (0..SECTIONS).map(|_| mk()).collect();
    let mut cx = Contexts::new(m, d, k, g.leaf_bits);
    let mut st = State::new(m, d, k);
    let mut esc = EscapeStats::default();
    let mut prev_local = vec![0.0f64; f];
    let (mut pred_q, mut ref_q) = (vec![0i64; d], vec![0i64; d]);
    let mut pred_u = vec![0i64; k];
    let mut x_carry = vec![0.0f64; f];
    let mut x_reset = vec![0.0f64; f];
    let mut delta = vec![0.0f64; f];
    let mut dc = vec![0.0f64; d];
    let mut de = vec![0.0f64; k];
    let zeros_u = vec![0i64; k];
    // Output rounding per coordinate: half the f32 spacing of the largest output, plus f64 noise.
    let coord_slack =
        0.5 * f32_spacing(prep.max_abs + 10.0 * p.tolerance) + 1e-9 * (prep.max_abs + 1.0);
    for fr in range {
        let miss = &prep.missing[fr * m..(fr + 1) * m];
        let world = &prep.world[fr * f..(fr + 1) * f];
        // √(3·present) · per-coordinate slack, as slack.sqrt() * coord_slack.sqrt().
        let slack = coord_slack * (3 * miss.iter().filter(|&&v| !v).count()) as f64;
        write_mask(&mut sinks[S_MASK], &mut cx, &mut st, miss);
        if !prep.root_ok[fr] {
            let mut x = st.x_world.clone();
            let target = Target {
                pose: world,
                world,
                root: None,
                miss,
                slack: slack.sqrt() * coord_slack.sqrt(),
            };
            let corr = choose_corrections(&target, p.tolerance, p.s_w, p.hysteresis, &mut x);
            write_corrections(&mut sinks[S_RAW], &mut cx.raw, &mut st, &corr);
            after_corrections(&mut st, p, false, &corr, p.s_w, false);
            esc.raw_frames += 1;
            esc.raw_markers += corr.len();
            commit_raw(&mut st, &x);
            continue;
        }
        let rq = prep.root_q[fr];
        let rp = st.root_prediction(p.root_order);
        for ch in 0..4 {
            sinks[S_ROOT].int(&mut cx.root[ch], rq[ch] - rp[ch]);
        }
        let root = &prep.roots[fr];
        let leaf = prep.leaf[fr];
        let fresh = (st.coef_run <= 1) as usize;
        match st.prev {
            Prev::Model(l) => {
                sinks[S_LEAF].bit(&mut cx.leaf_same[fresh], l != leaf);
                if l != leaf {
                    sinks[S_LEAF].symbol(&mut cx.leaf_tree, g.leaf_bits, leaf);
                }
            }
            _ => sinks[S_LEAF].symbol(&mut cx.leaf_tree, g.leaf_bits, leaf),
        }
        previous_local(&st, root, &mut prev_local);
        coef_prediction(g, &st, p, leaf, &prev_local, &mut pred_q, &mut ref_q);
        let same = st.prev == Prev::Model(leaf);
        let target = Target {
            pose: &prep.local[fr * f..(fr + 1) * f],
            world,
            root: Some(root),
            miss,
            slack: slack.sqrt() * coord_slack.sqrt(),
        };
        // Reset: the leaf's own coefficients.
        let q_reset: Vec<i64> = prep.coef[fr * d..(fr + 1) * d]
            .iter()
            .map(|&c| (c / p.s_c).round() as i64)
            .collect();
        let fr_reset = Frame {
            leaf,
            reset: true,
            q: &q_reset,
            ref_q: &ref_q,
            u: &zeros_u,
        };
        predict_model(g, &st, p, &fr_reset, &prev_local, &mut x_reset);
        let corr_reset =
            choose_corrections(&target, p.tolerance, p.s_r, p.hysteresis, &mut x_reset);
        let dq: Vec<i64> = q_reset.iter().zip(&pred_q).map(|(a, b)| a - b).collect();
        let mut best = (true, q_reset, zeros_u.clone(), corr_reset, 0.0);
        best.4 = cost_estimate(&best.3, &dq);
        if st.prev != Prev::None {
            // Carry: the coefficients that best move the previous pose (plus drift) to the target.
            for ((o, &t), (&x, &v)) in delta
                .iter_mut()
                .zip(target.pose)
                .zip(prev_local.iter().zip(&st.vel))
            {
                *o = t - x - v;
            }
            let (_, basis) = g.leaf(leaf);
            masked_ls(basis, f, &delta, miss, true, None, &mut dc);
            let q_carry: Vec<i64> = ref_q
                .iter()
                .zip(&dc)
                .map(|(&r, &c)| r + (c / p.s_c).round() as i64)
                .collect();
            let mut u = zeros_u.clone();
            if k > 0 {
                let dcq: Vec<f64> = q_carry
                    .iter()
                    .zip(&ref_q)
                    .map(|(&a, &b)| (a - b) as f64 * p.s_c)
                    .collect();
                let mut moved = vec![0.0f64; f];
                add_rows(basis, &dcq, &mut moved);
                for (o, mv) in delta.iter_mut().zip(&moved) {
                    *o -= mv;
                }
                masked_ls(
                    &g.extra,
                    f,
                    &delta,
                    miss,
                    false,
                    Some(&g.extra_chol),
                    &mut de,
                );
                for (o, &c) in u.iter_mut().zip(&de) {
                    *o = (c / p.s_e).round() as i64;
                }
            }
            let fr_carry = Frame {
                leaf,
                reset: false,
                q: &q_carry,
                ref_q: &ref_q,
                u: &u,
            };
            predict_model(g, &st, p, &fr_carry, &prev_local, &mut x_carry);
            let corr = choose_corrections(&target, p.tolerance, p.s_r, p.hysteresis, &mut x_carry);
            extra_prediction(&st, p, &mut pred_u);
            let ints: Vec<i64> = q_carry
                .iter()
                .zip(&pred_q)
                .map(|(a, b)| a - b)
                .chain(u.iter().zip(&pred_u).map(|(a, b)| a - b))
                .collect();
            let cost = cost_estimate(&corr, &ints) + 0.1;
            if cost < best.4 {
                best = (false, q_carry, u, corr, cost);
                std::mem::swap(&mut x_carry, &mut x_reset);
            }
            sinks[S_RESID].bit(&mut cx.reset[same as usize], best.0);
        }
        let (reset, q, u, corr, _) = best;
        for i in 0..d {
            sinks[S_COEF].int(&mut cx.coef[i][(!same) as usize], q[i] - pred_q[i]);
        }
        if !reset {
            extra_prediction(&st, p, &mut pred_u);
            for i in 0..k {
                sinks[S_COEF].int(&mut cx.extra[i], u[i] - pred_u[i]);
            }
            if k > 0 {
                esc.extra_coefficient_frames += 1;
            }
        }
        write_corrections(&mut sinks[S_RESID], &mut cx.resid, &mut st, &corr);
        after_corrections(&mut st, p, reset, &corr, p.s_r, true);
        if reset && st.prev != Prev::None {
            esc.resets += 1;
        }
        if !corr.is_empty() {
            esc.residual_frames += 1;
            esc.residual_markers += corr.len();
        }
        let frame = Frame {
            leaf,
            reset,
            q: &q,
            ref_q: &ref_q,
            u: &u,
        };
        commit_model(&mut st, &frame, rq, root, &x_reset);
    }
    (sinks.into_iter().map(|s| s.finish()).collect(), esc)
}

// ---------------------------------------------------------------------------------------------
// Baseline.

/// What [`baseline_quantized_delta_zstd`] measured.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BaselineStats {
    pub frames: usize,
    pub markers: usize,
    pub max_error_mm: f64,
    /// Per-coordinate quantisation step, `2·max_error/√3`.
    pub step_mm: f64,
    /// zstd (level 19) of the delta-coded quantised positions and of the packed missing mask.
    pub bytes: usize,
    pub mask_bytes: usize,
    pub raw_f32_bytes: usize,
    pub ratio: f64,
    /// Measured on the dequantised positions (present samples), for reference.
    pub rms_mm: f64,
    pub max_marker_error_mm: f64,
    pub max_frame_rms_mm: f64,
}

/// The baseline of §5.1's comparison: positions quantised to the per-coordinate step
/// `2·max_error_mm/√3` (so every marker, hence every frame's RMS, is within `max_error_mm`),
/// frame-to-frame deltas per channel (channel-major, zigzag LEB128; a missing sample repeats the
/// previous value), zstd level 19; the missing mask is packed to bits and compressed separately.
/// Markers are selected by `labels` (absent labels count as missing throughout).
pub fn baseline_quantized_delta_zstd(
    take: &Take,
    labels: &[String],
    max_error_mm: f64,
) -> BaselineStats {
    let n = take.frames();
    let m = labels.len();
    let idx: Vec<Option<usize>> = labels.iter().map(|l| take.point_index(l)).collect();
    let step = 2.0 * max_error_mm / 3f64.sqrt();
    let mut stream = Vec::with_capacity(n * m * 3);
    let mut mask_bits = vec![0u8; (n * m).div_ceil(8)];
    let mut sse = 0.0;
    let mut present = 0usize;
    let mut max_marker = 0.0f64;
    let mut max_frame = 0.0f64;
    let is_missing = |fr: usize, j: usize| -> bool {
        match idx[j] {
            None => true,
            Some(p) => {
                take.is_missing(fr, p) || take.position(fr, p).iter().any(|v| !v.is_finite())
            }
        }
    };
    for (fr, byte) in (0..n)
        .flat_map(|fr| (0..m).map(move |j| (fr, j)))
        .enumerate()
    {
        let (f0, j) = byte;
        if is_missing(f0, j) {
            mask_bits[fr / 8] |= 1 << (fr % 8);
        }
    }
    let mut frame_e2 = vec![(0.0f64, 0usize); n];
    for j in 0..m {
        for a in 0..3 {
            let mut last = 0i64;
            for fr in 0..n {
                let q = if is_missing(fr, j) {
                    last
                } else {
                    let v = take.position(fr, idx[j].expect("present"))[a] as f64;
                    let q = (v / step).round() as i64;
                    let e = q as f64 * step - v;
                    frame_e2[fr].0 += e * e;
                    if a == 0 {
                        frame_e2[fr].1 += 1;
                    }
                    q
                };
                let dlt = q - last;
                let mut z = ((dlt << 1) ^ (dlt >> 63)) as u64;
                while z >= 0x80 {
                    stream.push((z as u8) | 0x80);
                    z >>= 7;
                }
                stream.push(z as u8);
                last = q;
            }
        }
    }
    for fr in 0..n {
        for j in 0..m {
            if is_missing(fr, j) {
                continue;
            }
            let p = take.position(fr, idx[j].expect("present"));
            let e2: f64 = p
                .iter()
                .map(|&v| {
                    let v = v as f64;
                    ((v / step).round() * step - v).powi(2)
                })
                .sum();
            max_marker = max_marker.max(e2.sqrt());
        }
        let (e2, k) = frame_e2[fr];
        if k > 0 {
            sse += e2;
            present += k;
            max_frame = max_frame.max((e2 / k as f64).sqrt());
        }
    }
    let body = zstd::bulk::compress(&stream, 19).expect("zstd compresses to memory");
    let mask = zstd::bulk::compress(&mask_bits, 19).expect("zstd compresses to memory");
    let bytes = body.len() + mask.len();
    let raw_f32_bytes = n * m * 12;
    BaselineStats {
        frames: n,
        markers: m,
        max_error_mm,
        step_mm: step,
        bytes,
        mask_bytes: mask.len(),
        raw_f32_bytes,
        ratio: raw_f32_bytes as f64 / bytes.max(1) as f64,
        rms_mm: if present > 0 {
            (sse / present as f64).sqrt()
        } else {
            0.0
        },
        max_marker_error_mm: max_marker,
        max_frame_rms_mm: max_frame,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_file_size_matches_the_artifact() {
        let takes = [crate::formats::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/data/sample/c3d/07_12.c3d"
        )))
        .unwrap()];
        let labels = crate::model::default_marker_set(&takes);
        let set = crate::model::TrainingSet::build(&takes, &labels).unwrap();
        let cfg = crate::model::TrainConfig::default();
        let (m, _) = crate::model::train(&set, &cfg, &crate::model::NoProgress).unwrap();
        assert_eq!(
            model_file_bytes(&m),
            crate::model::artifact::to_bytes(&m).len()
        );
    }

    #[test]
    fn sin_cos_matches_libm() {
        for i in -2000..2000 {
            let x = i as f64 * 0.0137;
            let (s, c) = sin_cos(x);
            assert!((s - x.sin()).abs() < 1e-15, "{x}");
            assert!((c - x.cos()).abs() < 1e-15, "{x}");
        }
    }

    #[test]
    fn range_coder_round_trips_bits_ints_and_symbols() {
        let mut rng = 12345u64;
        let mut next = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            rng
        };
        for trial in 0..50 {
            let n = (next() % 3000) as usize;
            let vals: Vec<(u8, i64)> = (0..n)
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
                .collect();
            let mut enc = RangeEncoder::new();
            let (mut b, mut ic, mut tree) =
                (Bit::default(), IntCtx::default(), vec![Bit::default(); 64]);
            for &(k, v) in &vals {
                match k {
                    0 => enc.bit(&mut b, v == 1),
                    1 => enc.int(&mut ic, v),
                    _ => enc.symbol(&mut tree, 6, v as u32),
                }
            }
            let bytes = enc.finish();
            let mut dec = RangeDecoder::new(&bytes).unwrap();
            let (mut b, mut ic, mut tree) =
                (Bit::default(), IntCtx::default(), vec![Bit::default(); 64]);
            for &(k, v) in &vals {
                let got = match k {
                    0 => dec.bit(&mut b).unwrap() as i64,
                    1 => dec.int(&mut ic).unwrap(),
                    _ => dec.symbol(&mut tree, 6).unwrap() as i64,
                };
                assert_eq!(got, v, "trial {trial}");
            }
            dec.done().unwrap();
        }
    }
}
