//! [`CodecError`]: every way encoding or decoding can fail, each distinct.

/// Why [`encode`](super::encode) or [`decode`](super::decode) failed.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// The bytes do not start with the compressed-take magic: some other file.
    #[error("not a mocapdb compressed take (bad magic bytes)")]
    NotACodecStream,
    /// The bytes end inside the fixed header or before the payload length it announces; says
    /// how many bytes there are and how many were expected.
    #[error("compressed take truncated: {0}")]
    Truncated(String),
    /// The stream's format version is above this build's [`FORMAT_VERSION`](super::FORMAT_VERSION).
    #[error("compressed take format {found} is newer than this build supports ({supported}); upgrade mocapdb")]
    Newer {
        /// Format version in the stream.
        found: u32,
        /// Format version this build reads and writes.
        supported: u32,
    },
    /// The stream's format version is below this build's [`FORMAT_VERSION`](super::FORMAT_VERSION);
    /// older streams are refused, not misread.
    #[error("compressed take format {found} is older than this build supports ({supported})")]
    Older {
        /// Format version in the stream.
        found: u32,
        /// Format version this build reads and writes.
        supported: u32,
    },
    /// The payload's CRC-32 differs from the one in the header.
    #[error("compressed take corrupt: checksum mismatch")]
    Checksum,
    /// The stream was encoded with another model than the one given to decode it (their
    /// [`model_fingerprint`](super::model_fingerprint)s differ).
    #[error("compressed take was encoded with a different model (fingerprint {found:016x}; this model's is {expected:016x})")]
    WrongModel {
        /// Fingerprint of the model given to decode.
        expected: u64,
        /// Fingerprint recorded in the stream.
        found: u64,
    },
    /// The envelope is intact but the payload does not parse: a value out of range, sections
    /// that do not add up, bytes after the payload, or a zstd section that does not inflate.
    #[error("compressed take corrupt: {0}")]
    Corrupt(String),
    /// The take to encode lacks some of the model's marker labels.
    #[error("{take}: lacks the model's markers {}", lacking.join(" "))]
    MissingMarkers {
        /// Name of the take.
        take: String,
        /// The model's labels the take has no point for, in the model's order.
        lacking: Vec<String>,
    },
    /// An [`EncodeOptions`](super::EncodeOptions) value is out of its range (tolerance above the
    /// model's ε, a step, gain, decay, lag, stickiness or hysteresis out of bounds, too many extra
    /// vectors), or the model has a shape the codec cannot use.
    #[error("invalid encode options: {0}")]
    InvalidOptions(String),
    /// The take cannot be put in a stream: fps not a number, more than 2³² frames, a coordinate
    /// beyond [`MAX_ABS_MM`](super::MAX_ABS_MM), ε below the f32 resolution of its coordinates,
    /// or a root trajectory out of range for its quantisation.
    #[error("cannot encode: {0}")]
    Unrepresentable(String),
    /// The verification decode inside [`encode`](super::encode) found a frame above ε: a bug in
    /// the codec, never expected.
    #[error(
        "internal error: frame {frame} decodes at {rms_mm:.4} mm RMS, above ε = {tolerance_mm} mm"
    )]
    BoundViolated {
        /// Index of the frame, from 0.
        frame: usize,
        /// Its decoded RMS per-marker error, mm.
        rms_mm: f64,
        /// The stream's ε, mm.
        tolerance_mm: f64,
    },
}

pub(super) fn corrupt(what: impl Into<String>) -> CodecError {
    CodecError::Corrupt(what.into())
}
