//! [`EncodeOptions`]: what a caller may choose about a stream.

use serde::Serialize;

/// Which entropy coder the sections use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Entropy {
    /// Adaptive binary range coding with per-element contexts (the default; smaller).
    Range,
    /// zstd (level 19) over byte symbols: flags as bytes, integers as zigzag LEB128.
    Zstd,
}

impl Entropy {
    pub(super) fn id(self) -> u8 {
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
    /// Every leaf (ranked every few frames, the best few tracked between).
    All,
    /// Every leaf when the model has at most 4096, else the neighbourhood 4 levels up.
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
    /// Number of extra motion vectors (0 to [`MAX_EXTRA`](super::MAX_EXTRA)).
    pub extra_vectors: Option<usize>,
    /// After correcting a frame, its squared error is at most this fraction of the budget.
    pub hysteresis: Option<f64>,
}

/// What a caller may choose about a stream; the default is the model's ε, range coding,
/// [`LeafSearch::Auto`] and a search over the steps.
#[derive(Debug, Clone, PartialEq)]
pub struct EncodeOptions {
    /// ε for this stream; at most the model's tolerance (the default).
    pub tolerance_mm: Option<f64>,
    /// Entropy coder of the sections.
    pub entropy: Entropy,
    /// Leaves the encoder considers for a frame.
    pub leaf_search: LeafSearch,
    /// Quantisation and prediction settings; those left `None` are picked from ε.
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
    /// Frames from one key frame to the next (1 to [`MAX_KEY_INTERVAL`](super::MAX_KEY_INTERVAL));
    /// `None`: [`DEFAULT_KEY_INTERVAL`](super::DEFAULT_KEY_INTERVAL); 0: one block for the whole
    /// take (no random access).
    pub key_interval: Option<usize>,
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
            // Format 3's stored defaults (a stream with these does not store them).
            velocity_gain: super::syntax::FORMAT3_DRIFT[0],
            velocity_decay: super::syntax::FORMAT3_DRIFT[1],
            velocity_lag: super::syntax::FORMAT3_DRIFT[2],
            root_smoothing: 3,
            key_interval: None,
        }
    }
}
