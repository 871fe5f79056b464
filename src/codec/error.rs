//! [`CodecError`]: every way encoding or decoding can fail, each distinct.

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

pub(super) fn corrupt(what: impl Into<String>) -> CodecError {
    CodecError::Corrupt(what.into())
}
