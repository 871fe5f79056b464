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
    /// Marker corrections in those frames.
    pub raw_markers: usize,
    /// Normalised frames that used extra coefficients (carry frames when `K > 0`).
    pub extra_coefficient_frames: usize,
    /// Normalised frames coded from the leaf reconstruction rather than the carried pose.
    pub resets: usize,
    /// Normalised frames whose leaf differs from the previous normalised frame's.
    pub leaf_switches: usize,
    /// Normalised frames whose chosen leaf alone (unquantised PCA) is not within ε.
    pub leaf_misfit_frames: usize,
}

impl EscapeStats {
    /// Adds another block's counts.
    pub(super) fn add(&mut self, o: &EscapeStats) {
        self.residual_frames += o.residual_frames;
        self.residual_markers += o.residual_markers;
        self.raw_frames += o.raw_frames;
        self.raw_markers += o.raw_markers;
        self.extra_coefficient_frames += o.extra_coefficient_frames;
        self.resets += o.resets;
        self.leaf_switches += o.leaf_switches;
        self.leaf_misfit_frames += o.leaf_misfit_frames;
    }
}

/// Bytes of each part of the stream. With the range coder (one coded stream per block) the
/// parts after the header are the information each kind of syntax took, scaled to the coded
/// bytes, so they add up to the blocks' bytes within rounding.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct PartBytes {
    /// Fixed header, stream parameters, name and section table.
    pub header: usize,
    /// The take's extra motion vectors.
    pub extra_basis: usize,
    /// Section of the per-sample missing mask.
    pub missing_mask: usize,
    /// Section of the quantised root origins and headings.
    pub root_trajectory: usize,
    /// Section of the normalised frames' leaf ids.
    pub leaf_ids: usize,
    /// Leaf and extra coefficients.
    pub coefficients: usize,
    /// Escapes: carry/reset flags and per-marker corrections of normalised frames.
    pub residual_escapes: usize,
    /// Escapes: frames without a root.
    pub raw_escapes: usize,
    /// The whole stream, envelope included.
    pub total: usize,
}

/// The settings actually used.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct StepStats {
    /// Quantisation step of leaf coefficients, mm along a unit basis vector of the whole pose.
    pub coef_mm: f64,
    /// Quantisation step of the root origin, mm per axis.
    pub origin_mm: f64,
    /// Quantisation step of the root heading, radians.
    pub heading_rad: f64,
    /// Quantisation step of per-marker corrections of normalised frames, mm per axis.
    pub residual_mm: f64,
    /// Quantisation step of per-marker corrections of frames without a root (world), mm per axis.
    pub raw_mm: f64,
    /// Quantisation step of coefficients on the extra motion vectors.
    pub extra_mm: f64,
    /// Extra motion vectors the stream carries.
    pub extra_vectors: usize,
    /// After correcting a frame, its squared error is at most this fraction of the budget.
    pub hysteresis: f64,
    /// Drift gain `β` (0 turns drift prediction off).
    pub velocity_gain: f64,
    /// The drift decays by this factor per frame.
    pub velocity_decay: f64,
    /// Prediction of a carried leaf's coefficients: 1 repeats the previous frame's, 2 extrapolates
    /// linearly from the previous two.
    pub coef_order: u8,
    /// Prediction of the root trajectory: 1 repeats the previous frame's, 2 extrapolates linearly.
    pub root_order: u8,
    /// Prediction of extra coefficients: 2 or more repeats the previous frame's, else none (0).
    pub extra_order: u8,
}

/// What [`encode`](super::encode) reports about a stream: its settings, sizes, escapes and
/// measured error.
#[derive(Debug, Clone, Serialize)]
pub struct CodecStats {
    /// Name of the take.
    pub take: String,
    /// Frames in the take.
    pub frames: usize,
    /// Markers coded per frame (the model's).
    pub markers: usize,
    /// Frames per second of the take.
    pub fps: f64,
    /// ε of the stream: bound on every frame's RMS per-marker error, mm.
    pub tolerance_mm: f64,
    /// Entropy coder of the sections.
    pub entropy: Entropy,
    /// Leaves the encoder considered per frame.
    pub leaf_search: LeafSearch,
    /// Quantisation and prediction settings used.
    pub steps: StepStats,
    /// Frames that needed more than the leaf's coefficients.
    pub escapes: EscapeStats,
    /// Bytes of each part of the stream.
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
    /// Marker samples present in the take (not missing), over which `rms_mm` is measured.
    pub present_samples: usize,
    /// §5.1's count of numbers, C·f·k + N·k.
    pub paper_count: u64,
    /// Settings encoded (on sample blocks) to pick the smallest.
    pub candidates: usize,
    /// Format version of the stream.
    pub format_version: u32,
    /// Frames from one key frame to the next (the whole take when it has one block).
    pub key_interval: usize,
    /// Wall time of encoding, without the verification decode.
    pub encode_seconds: f64,
    /// The verification decode inside [`encode`](super::encode).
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
