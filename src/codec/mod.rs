//! §5.1 motion compression with a guaranteed error bound.
//!
//! The principal functions are [`encode`] and [`decode`]. A take is coded against a trained
//! [`Model`](crate::model::Model): every frame whose root markers are present is normalised (§3) by
//! a quantised root trajectory, assigned a leaf, and coded as quantised coefficients on that leaf's
//! `d`-dim basis, plus what the leaf cannot hold: coefficients on a few take-specific motion
//! vectors (a PCA of the motion the leaves miss, stored in the stream) and sparse quantised
//! per-marker corrections. Frames whose root markers are missing are coded in world coordinates.
//! After everything is quantised, every decoded frame's RMS per-marker error (over the markers
//! present in it, world coordinates, mm) is at most ε; [`encode`] proves it by decoding its own
//! output.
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
//! # Stream layout (format 3, little-endian)
//!
//! ```text
//! magic "MOCAPCDC" | format version u32 | payload length u64 | CRC-32 of payload u32 | payload
//! payload: model fingerprint u64 | coder u8 | flags u8 | derived-steps mask u8
//!          | frames varint | markers varint | fps (f32 if flagged, else f64) | ε (likewise)
//!          | the steps not in the mask: coefficient, origin, heading, residual, raw, extra (f32 each)
//!          | drift gain, decay, lag (f32 each; left out when flagged as the defaults)
//!          | coefficient, root, extra prediction orders (one byte, 2 bits each, if flagged; else u8 each)
//!          | key interval varint | name (varint length + UTF-8)
//!          | extra vectors: count K u8, per vector a scale f32 and 3·markers i8
//!          | per block (⌈frames / key interval⌉): per section its length varint
//!            (+ decoded length varint for zstd)
//!          | the blocks' sections, block after block
//! ```
//!
//! Flags: 1 fps as f32, 2 ε as f32 (each only when exact), 4 drift at `FORMAT3_DRIFT`, 8 orders
//! packed. Mask bit `i`: step `i` is its default from ε (`syntax::derived_steps`: 2ε, 0.2ε, the
//! origin's over 500 mm, 0.9ε, never the raw step, ε), so a take at the defaults stores 4 bytes of
//! settings instead of 36 and its fps and ε in 8 instead of 16. These defaults are part of the
//! format (a change needs a new version). Format 3 also adapts every context faster while it is
//! young (`entropy::Adapt::Warming`: 1/2, 1/4, 1/8, 1/16 of the way for its first 15 decisions,
//! then 1/32), so a key frame and a short take do not pay for every context starting at p = 1/2;
//! the same syntax as format 2 otherwise.
//!
//! Format 2 (read, no longer written): no flags or mask, fps and ε f64, every step and drift
//! parameter f32, three order bytes, contexts at 1/32 from the start.
//!
//! A block is the frames from one key frame to the next: it starts from a fresh decoder state
//! and fresh contexts, so it decodes without the frames before it ([`decode_range`] decodes only
//! the blocks a range of frames needs). With the range coder a block is one coded stream (every
//! syntax element interleaved: one flush per block instead of six); with zstd it is six
//! sections: mask, root, leaf ids, coefficients, residual, raw. Varints are LEB128.
//!
//! Format 1 (read, no longer written): u32 frames and markers, f64 settings, a u16 name length,
//! no key interval (one block), six sections with u32 lengths, and one context per marker and
//! "frames since its last correction" for the correction flags (format 2 adds how many markers
//! of the frame are corrected before it).
//!
//! Each coded stream is an adaptive binary range coder (LZMA style, a context per syntax
//! element, channel and neighbour state) by default, or zstd over byte symbols
//! ([`Entropy::Zstd`], kept to measure against). Per frame, in stream order:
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
//!
//! # Where things are
//!
//! | file | what |
//! | --- | --- |
//! | `options.rs` | [`EncodeOptions`], [`Steps`], [`Entropy`], [`LeafSearch`] |
//! | `stats.rs` | [`CodecStats`] and its parts, [`paper_count`] |
//! | `error.rs` | [`CodecError`] |
//! | `entropy.rs` | the adaptive binary range coder and the zstd byte symbols behind one `Sink`/`Source` pair |
//! | `root.rs` | the decoded root and its platform-independent sine and cosine |
//! | `geometry.rs` | the model as the codec reads it, [`model_fingerprint`] |
//! | `syntax.rs` | the frame syntax and prediction shared by encoder and decoder |
//! | `decoder.rs` | [`decode`], [`decode_range`]: header checks (formats 1 to 3), section limits, the frame loop per block |
//! | `encoder/` | [`encode`]: per-frame analysis (`prepare`, `leaves`), the setting search (`search`), the frame loop (`frames`), corrections (`corrections`), the bound check |
//! | `baseline.rs` | [`baseline_quantized_delta_zstd`], the comparison a user already has |

// Numeric kernels index several parallel arrays by the same loop variable.
#![allow(clippy::needless_range_loop)]

mod baseline;
mod decoder;
mod encoder;
mod entropy;
mod error;
mod geometry;
mod options;
mod root;
mod stats;
mod syntax;

pub use baseline::{baseline_quantized_delta_zstd, BaselineStats};
pub use decoder::{decode, decode_range};
pub use encoder::{encode, Encoded};
pub use error::CodecError;
pub use geometry::model_fingerprint;
pub use options::{EncodeOptions, Entropy, LeafSearch, Steps};
pub use stats::{paper_count, CodecStats, EscapeStats, PartBytes, StepStats};

/// First 8 bytes of a compressed take (its [`framing`](crate::framing) magic).
pub const MAGIC: &[u8; 8] = b"MOCAPCDC";
/// Bump when the stream syntax changes; other versions are refused, not misread.
pub const FORMAT_VERSION: u32 = 3;
/// The oldest format [`decode`] still reads (format 1: no key frames, six coded sections, f64
/// settings; format 2: contexts at one rate, every setting stored); [`encode`] writes
/// [`FORMAT_VERSION`].
pub const OLDEST_FORMAT: u32 = 1;
/// Frames from one key frame to the next by default (8.5 s at 120 fps, 34 s at 30 fps): every
/// block of this many frames decodes on its own, so a range of frames costs at most two blocks
/// more than itself, and blocks encode and decode in parallel.
pub const DEFAULT_KEY_INTERVAL: usize = 1024;
/// Largest key interval a caller may ask for.
pub const MAX_KEY_INTERVAL: usize = 1 << 20;
/// Coordinates beyond this (mm, 1000 km) are refused: the bound needs f32 spacing under ε.
pub const MAX_ABS_MM: f64 = 1e9;
/// Largest number of extra (take-specific) motion vectors.
pub const MAX_EXTRA: usize = 32;
