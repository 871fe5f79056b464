//! [`CodecStats`]: what [`encode`](super::encode) reports about a stream it wrote.

use super::options::{Entropy, LeafSearch};
use crate::model::Model;
use serde::Serialize;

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

/// §5.1: the number of values the paper counts for `frames` poses, `C·f·k + N·k` (C leaves, f
/// features, k = d coefficients; leaf means, root trajectory and escapes are not counted).
pub fn paper_count(model: &Model, frames: usize) -> u64 {
    let c = model.tree.leaves.len() as u64;
    let f = model.features() as u64;
    let k = model.tree.dim as u64;
    c * f * k + frames as u64 * k
}
