//! The trained model: principal markers (§3) and the hierarchical piecewise-linear model (§4).
//!
//! The principal type is [`Model`], produced by [`train`] from a [`TrainingSet`]. Pure: no I/O
//! (the file format lives in [`artifact`]), deterministic for a given seed.

pub mod artifact;
mod cv;
pub mod descent;
mod effects;
use effects::{map_stats, performer_groups};
pub(crate) mod kmeans;
pub(crate) mod linalg;
pub(crate) mod linear_map;
pub mod performer;
pub mod pfa;
pub mod rigid;
pub mod tree;

use crate::pose::{NoRootError, RootDef};
use crate::profile::{BodyProfile, NoProfileError};
use crate::take::Take;
pub use linalg::Rows;
use linalg::{mean, scatter};
use linear_map::{fit_node_maps, to_map, LinearMap};
use pfa::{PfaChoice, PfaConfig};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use tree::{LeafCause, Tree, TreeParams};

pub use cv::CvFolds;

/// Re-exported: a marker set is a body description, defined with the others in
/// [`crate::profile::markers`].
pub use crate::profile::markers::CMU_MARKERS;

/// Why a training set could not be built or a model trained, or a take does not fit a model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A take lacks some of the model's markers.
    #[error("{take}: lacks the model's markers {}", lacking.join(" "))]
    MissingMarkers {
        /// The take's name.
        take: String,
        /// The model's markers the take has no points for.
        lacking: Vec<String>,
    },
    /// The labels lack the pelvis markers the root is placed from.
    #[error(transparent)]
    NoRoot(#[from] NoRootError),
    /// The labels read as no known body profile.
    #[error(transparent)]
    NoProfile(#[from] NoProfileError),
    /// No frame has every marker of the set (or the input is empty); names the markers most often
    /// missing.
    #[error("no usable training frames: {0}")]
    NoFrames(String),
    /// A named principal marker is not one of the model's labels.
    #[error("unknown principal marker {0:?} (not in the marker set)")]
    UnknownPrincipal(String),
    /// A training parameter is out of range (`dim` 0, a tolerance that is not a positive number).
    #[error("invalid parameter: {0}")]
    Invalid(String),
}

/// The marker set a model is trained on when none is named, from the takes' labels:
/// - canonical skeleton takes: the canonical joints every take has;
/// - a built-in marker set (CMU's 41, Plug-in Gait): its markers that every take has (extra
///   points such as `RBAC-1`, Vicon virtual points or Plug-in Gait's angles are left out);
/// - anything else: every distinct label of the first take.
///
/// Markers missing in more than [`MAX_DEFAULT_MISSING`] of the takes' frames are left out (see
/// [`sparse_markers`]), except the pelvis: every training frame needs every marker, so one such
/// marker would cost (nearly) the whole training set (Plug-in Gait files list heel and wand
/// markers that were never seen).
pub fn default_marker_set(takes: &[Take]) -> Vec<String> {
    default_markers(takes).0
}

/// [`default_marker_set`], and the markers it left out as too sparse, with the fraction of
/// frames each is missing in.
pub fn default_markers(takes: &[Take]) -> (Vec<String>, Vec<(String, f64)>) {
    default_markers_with(takes, None)
}

/// [`default_markers`] with a given marker profile (a profile file's `markers` list) instead of
/// the one the labels fit.
pub fn default_markers_with(
    takes: &[Take],
    profile: Option<&crate::profile::markers::MarkerProfile>,
) -> (Vec<String>, Vec<(String, f64)>) {
    let mut set = match (profile, takes.first()) {
        (Some(mp), Some(first)) => mp
            .present(&first.labels)
            .into_iter()
            .filter(|l| takes.iter().all(|t| t.point_index(l).is_some()))
            .collect(),
        _ => candidate_marker_set(takes),
    };
    let pelvis: Vec<String> = match profile {
        Some(mp) => mp
            .pelvis_left
            .iter()
            .chain(&mp.pelvis_right)
            .cloned()
            .collect(),
        None => BodyProfile::detect(&set)
            .map(|p| p.pelvis.labels().iter().map(|s| s.to_string()).collect())
            .unwrap_or_default(),
    };
    let mut sparse = sparse_markers(takes, &set);
    sparse.retain(|(l, _)| !pelvis.contains(l));
    set.retain(|l| !sparse.iter().any(|(s, _)| s == l));
    (set, sparse)
}

/// Fraction of frames a marker may be missing in and still be in [`default_marker_set`].
pub const MAX_DEFAULT_MISSING: f64 = 0.95;

/// The markers of `labels` missing in more than [`MAX_DEFAULT_MISSING`] of the frames of
/// `takes` (a take lacking the label counts as missing it throughout), with that fraction.
pub fn sparse_markers(takes: &[Take], labels: &[String]) -> Vec<(String, f64)> {
    let total: usize = takes.iter().map(|t| t.frames()).sum();
    if total == 0 {
        return Vec::new();
    }
    labels
        .iter()
        .filter_map(|l| {
            let missing: usize = takes
                .iter()
                .map(|t| match t.point_index(l) {
                    Some(p) => (0..t.frames()).filter(|&f| t.is_missing(f, p)).count(),
                    None => t.frames(),
                })
                .sum();
            let frac = missing as f64 / total as f64;
            (frac > MAX_DEFAULT_MISSING).then(|| (l.clone(), frac))
        })
        .collect()
}

fn candidate_marker_set(takes: &[Take]) -> Vec<String> {
    let Some(first) = takes.first() else {
        return Vec::new();
    };
    let in_all = |l: &String| takes.iter().all(|t| t.point_index(l).is_some());
    if first
        .labels
        .iter()
        .all(|l| crate::profile::skeleton::is_canonical(l))
        && !first.labels.is_empty()
    {
        return crate::profile::skeleton::CANONICAL
            .iter()
            .map(|s| s.to_string())
            .filter(in_all)
            .collect();
    }
    if let Some(mp) = crate::profile::markers::detect(&first.labels) {
        return mp
            .present(&first.labels)
            .into_iter()
            .filter(in_all)
            .collect();
    }
    let mut seen = std::collections::HashSet::new();
    first
        .labels
        .iter()
        .filter(|l| seen.insert(l.as_str()))
        .cloned()
        .collect()
}

/// How many of a take's frames training used.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TakeUsage {
    /// The take's name.
    pub name: String,
    /// Frames of the take, used or dropped.
    pub frames: usize,
    /// Frames left out because a model marker was missing (or not finite) in them.
    pub dropped_frames: usize,
}

/// Normalised training poses, `frames × 3m`, with the take each frame came from.
pub struct TrainingSet {
    /// The model's markers, in the order of the poses' columns.
    pub labels: Vec<String>,
    /// Per label, the frames left out because it was missing there.
    pub missing_counts: Vec<usize>,
    /// How the labels read as a body (restricted to `labels`).
    pub profile: BodyProfile,
    /// The pelvis markers every pose is normalised against.
    pub root: RootDef,
    /// The kept frames' poses, `frames × 3m`, mm, root-relative and facing +X.
    pub poses: Vec<f32>,
    /// Per kept frame, the index into `takes` of the take it came from.
    pub frame_take: Vec<u32>,
    /// Per take, in input order, how many of its frames were used.
    pub takes: Vec<TakeUsage>,
    /// Per take, the performer its source names (a C3D `SUBJECTS:NAMES`, a JSON `performer`),
    /// for the cross-validation's folds; empty or `None`: from the take's name
    /// ([`performer::performer_of`]).
    pub performers: Vec<Option<String>>,
}

impl TrainingSet {
    /// Builds the set with the profile the labels fit ([`BodyProfile::detect`]).
    pub fn build(takes: &[Take], labels: &[String]) -> Result<TrainingSet, ModelError> {
        let profile = BodyProfile::detect(labels)?;
        Self::build_with(takes, labels, profile)
    }

    /// Builds the set reading the labels with `profile` (restricted to `labels`).
    pub fn build_with(
        takes: &[Take],
        labels: &[String],
        profile: BodyProfile,
    ) -> Result<TrainingSet, ModelError> {
        let root = RootDef::from_pelvis(&profile.pelvis, labels)?;
        let profile = profile
            .restrict(labels)
            .expect("the pelvis was found among the labels");
        let f = labels.len() * 3;
        let mut poses = Vec::new();
        let mut frame_take = Vec::new();
        let mut usage = Vec::new();
        let mut missing_counts = vec![0usize; labels.len()];
        for (t, take) in takes.iter().enumerate() {
            let sel = take
                .select(labels)
                .map_err(|lacking| ModelError::MissingMarkers {
                    take: take.name.clone(),
                    lacking,
                })?;
            let mut dropped = 0;
            for fr in 0..sel.frames() {
                let pose = &sel.positions_mm[fr * f..(fr + 1) * f];
                let miss = &sel.missing[fr * labels.len()..(fr + 1) * labels.len()];
                let mut gap = false;
                for (k, &m) in miss.iter().enumerate() {
                    let bad = m || pose[3 * k..3 * k + 3].iter().any(|v| !v.is_finite());
                    if bad {
                        missing_counts[k] += 1;
                        gap = true;
                    }
                }
                if gap {
                    dropped += 1;
                    continue;
                }
                let mut local = pose.to_vec();
                root.transform(pose).to_local(&mut local);
                poses.extend_from_slice(&local);
                frame_take.push(t as u32);
            }
            usage.push(TakeUsage {
                name: take.name.clone(),
                frames: sel.frames(),
                dropped_frames: dropped,
            });
        }
        Ok(TrainingSet {
            labels: labels.to_vec(),
            missing_counts,
            profile,
            root,
            poses,
            frame_take,
            takes: usage,
            performers: Vec::new(),
        })
    }

    /// The set with the performers the takes' sources name, one per take in order (`None`
    /// where the source names none).
    pub fn with_performers(mut self, performers: Vec<Option<String>>) -> TrainingSet {
        self.performers = performers;
        self
    }

    /// Number of kept (training) frames.
    pub fn frames(&self) -> usize {
        self.frame_take.len()
    }

    /// The poses as rows of `3m` features.
    pub fn rows(&self) -> Rows<'_> {
        Rows::new(&self.poses, self.labels.len() * 3)
    }
}

/// How the leaf maps are shrunk toward their parents'.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Shrinkage {
    /// Chosen by cross-validation over takes (folds hold out whole takes).
    Auto,
    /// This many pseudo-frames of the parent.
    Fixed(f64),
    /// Every leaf uses the root's (global) map.
    Global,
}

/// How a model is trained: the tree, the principal markers and the leaf maps' shrinkage.
#[derive(Debug, Clone)]
pub struct TrainConfig {
    /// The divisive clustering's parameters (ε, `d`, split limits).
    pub tree: TreeParams,
    /// Principal feature analysis, when the principal markers are not named.
    pub pfa: PfaConfig,
    /// Named principal markers; `None` picks them by PFA.
    pub principal_markers: Option<Vec<String>>,
    /// How the leaf maps are shrunk toward their parents'; default: chosen by cross-validation.
    pub shrinkage: Shrinkage,
    /// Cross-validation folds for [`Shrinkage::Auto`]; default 3.
    pub cv_folds: usize,
    /// Cross-validation uses whole takes up to about this many frames.
    pub cv_max_frames: usize,
    /// Training poses kept in the model for the nearest-neighbour baseline.
    pub reference_max_frames: usize,
    /// How a take's performer is read from its name for the cross-validation folds (see
    /// [`performer::performer_of`]); `None`: CMU's `SS_TT` names.
    pub group_by: Option<regex::Regex>,
    /// Fold by take even where performers are known.
    pub cv_by_take: bool,
    /// Fit the leaf maps on poses less each training performer's mean residual under the
    /// global map, shrunk by `n / (n + κ)` with this `κ` (frames); `None`: on the poses. Only
    /// where at least 3 performers are known and `cv_by_take` is off (see `effects`).
    pub performer_effects: Option<f64>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            tree: TreeParams::default(),
            pfa: PfaConfig::default(),
            principal_markers: None,
            shrinkage: Shrinkage::Auto,
            cv_folds: 3,
            cv_max_frames: 100_000,
            reference_max_frames: 50_000,
            group_by: None,
            cv_by_take: false,
            performer_effects: Some(0.0),
        }
    }
}

/// The shrinkage values cross-validation tries, in pseudo-frames.
pub const TAU_GRID: [f64; 9] = [
    0.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0, 10000.0, 100000.0,
];

/// One shrinkage value cross-validation tried, and its held-out error.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CvPoint {
    /// `None` stands for the global map in every leaf.
    pub tau: Option<f64>,
    /// RMS per-marker error of the held-out frames' estimated markers (the non-principal ones), mm.
    pub rms_mm: f64,
}

/// How the principal markers were chosen, and how well they explain the pose.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PrincipalSummary {
    /// "pfa" or "named".
    pub chosen_by: String,
    /// `q`: leading PCA eigenvectors PFA kept (0 when the markers were named).
    pub pca_q: usize,
    /// Fraction of the pose variance those `q` eigenvectors explain (0 when named).
    pub pca_variance: f64,
    /// Clusters of PFA's k-means, `q + extra_clusters` (0 when named).
    pub clusters: usize,
    /// Fraction of the pose variance a single linear map from the principal markers explains.
    pub linear_variance_explained: f64,
    /// Residual RMS per marker (mm) of that map on the training set.
    pub linear_rms_mm: f64,
}

/// A trained model. Leaf `i` of `tree` has the map `maps[i]`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Model {
    /// The model's markers, in the order of a pose's columns (`x, y, z` each).
    pub labels: Vec<String>,
    /// How the labels read as a body: pelvis, left/right pairs, bones.
    pub profile: BodyProfile,
    /// Marker indices into `labels`, ascending.
    pub principal_markers: Vec<usize>,
    /// The pelvis markers every pose is normalised against (root-relative, facing +X).
    pub root: RootDef,
    /// The clustering parameters the model was trained with (ε, `d`, ...).
    pub params: TreeParams,
    /// How the principal markers were chosen and what they explain.
    pub principal: PrincipalSummary,
    /// The cluster tree over the principal features, with each leaf's PCA.
    pub tree: Tree,
    /// Per leaf, the least-squares map from the principal features to the full pose.
    pub maps: Vec<LinearMap>,
    /// The root's map: one linear model for all poses (the baseline a user would otherwise fit).
    pub global_map: LinearMap,
    /// The shrinkage the leaf maps were fitted with.
    pub shrinkage: Shrinkage,
    /// The cross-validation's points, one per shrinkage tried (empty when none ran).
    pub cv: Vec<CvPoint>,
    /// The takes the model was trained on, with the frames used of each.
    pub trained_on: Vec<TakeUsage>,
    /// Normalised training poses (`frames × f`; every frame, or an even subsample of at most
    /// [`TrainConfig::reference_max_frames`]): what the nearest-neighbour baseline searches.
    pub reference_poses: Vec<f32>,
    /// The profile's bones the training set holds rigid: what an estimate is held to
    /// ([`rigid`]). Empty in a model converted from format 2 or older (retrain to use it).
    pub rigid: rigid::Rigid,
}

impl Model {
    /// Features of a pose: three coordinates per marker.
    pub fn features(&self) -> usize {
        self.labels.len() * 3
    }

    /// The principal markers' labels, in index order.
    pub fn principal_labels(&self) -> Vec<String> {
        self.principal_markers
            .iter()
            .map(|&i| self.labels[i].clone())
            .collect()
    }

    /// Leaves whose training frames are not all within ε (see
    /// [`TrainReport::leaves_above_tolerance`]).
    pub fn leaves_above_tolerance(&self) -> usize {
        let tol = self.params.tolerance_mm as f32;
        self.tree
            .leaves
            .iter()
            .filter(|l| l.max_error_mm > tol)
            .count()
    }

    /// Principal features of a normalised full pose.
    pub fn principal_of(&self, pose: &[f32], out: &mut Vec<f32>) {
        out.clear();
        out.extend(self.tree.principal_features.iter().map(|&c| pose[c]));
    }

    /// §5.2: the full normalised pose estimated from principal features alone; returns the leaf.
    pub fn estimate(&self, s: &[f32], out: &mut [f32]) -> u32 {
        let leaf = self.tree.classify(s);
        self.maps[leaf as usize].predict(s, out);
        leaf
    }

    /// A world-space take in this model's frame: its markers selected by label (an error names
    /// the ones it lacks) and every frame normalised where its root markers are present.
    pub fn normalise_take(&self, take: &Take) -> Result<NormalisedTake, ModelError> {
        let sel = take
            .select(&self.labels)
            .map_err(|lacking| ModelError::MissingMarkers {
                take: take.name.clone(),
                lacking,
            })?;
        let (m, f) = (self.labels.len(), self.features());
        let n = sel.frames();
        let root_points = self.root.points();
        let mut poses = sel.positions_mm;
        let mut missing = sel.missing;
        let mut roots = Vec::with_capacity(n);
        let mut root_ok = Vec::with_capacity(n);
        for fr in 0..n {
            let pose = &mut poses[fr * f..(fr + 1) * f];
            let miss = &mut missing[fr * m..(fr + 1) * m];
            for (xyz, flag) in pose.chunks_exact(3).zip(miss.iter_mut()) {
                *flag |= !(xyz[0].is_finite() & xyz[1].is_finite() & xyz[2].is_finite());
            }
            let ok = root_points.iter().all(|&p| !miss[p]);
            let t = if ok {
                self.root.transform(pose)
            } else {
                crate::pose::RootTransform::default()
            };
            // Only the measured markers to the root's frame (the sine and cosine once): a
            // request of principal markers alone measures a fifth of them.
            let sc = t.heading_rad.sin_cos();
            for (xyz, &flag) in pose.chunks_exact_mut(3).zip(miss.iter()) {
                if flag || !ok {
                    xyz.fill(0.0);
                } else {
                    t.to_local_with(sc, xyz);
                }
            }
            roots.push(t);
            root_ok.push(ok);
        }
        Ok(NormalisedTake {
            name: take.name.clone(),
            fps: take.fps,
            markers: m,
            poses,
            missing,
            roots,
            root_ok,
        })
    }

    /// Frame `fr` can be classified: its root and every principal marker are present.
    pub fn classifiable(&self, take: &NormalisedTake, fr: usize) -> bool {
        take.root_ok[fr]
            && self
                .principal_markers
                .iter()
                .all(|&p| !take.missing[fr * take.markers + p])
    }

    /// The leaf of every frame, from its principal markers exactly as a query is classified;
    /// `None` where the root or a principal marker is missing.
    pub fn classify_take(&self, take: &NormalisedTake) -> Vec<Option<u32>> {
        let mut s = Vec::with_capacity(self.tree.principal_features.len());
        let mut descent = descent::Descent::new(&self.tree);
        (0..take.frames())
            .map(|fr| {
                self.classifiable(take, fr).then(|| {
                    self.principal_of(take.pose(fr), &mut s);
                    descent.classify(&s)
                })
            })
            .collect()
    }

    /// Per leaf, the standard deviation (mm) along each of its axes over the reference poses
    /// that classify into it (zeros for a leaf none does: the reference set is a subsample).
    /// One pass over the poses for all leaves.
    pub fn leaf_spreads_mm(&self) -> Vec<Vec<f32>> {
        let f = self.features();
        let dims = |l: &tree::Leaf| l.basis.len() / f.max(1);
        let mut sum2: Vec<Vec<f64>> = self
            .tree
            .leaves
            .iter()
            .map(|l| vec![0.0; dims(l)])
            .collect();
        let mut count = vec![0usize; self.tree.leaves.len()];
        let mut s = Vec::new();
        for pose in self.reference_poses.chunks_exact(f) {
            self.principal_of(pose, &mut s);
            let leaf = self.tree.classify(&s) as usize;
            let l = &self.tree.leaves[leaf];
            for (k, acc) in sum2[leaf].iter_mut().enumerate() {
                let axis = &l.basis[k * f..(k + 1) * f];
                let c: f64 = (0..f)
                    .map(|i| ((pose[i] - l.mean[i]) * axis[i]) as f64)
                    .sum();
                *acc += c * c;
            }
            count[leaf] += 1;
        }
        sum2.iter()
            .zip(&count)
            .map(|(acc, &n)| {
                let per = |v: f64| {
                    if n == 0 {
                        0.0
                    } else {
                        (v / n as f64).sqrt() as f32
                    }
                };
                acc.iter().map(|&v| per(v)).collect()
            })
            .collect()
    }
}

/// A take normalised against a model (see [`Model::normalise_take`]).
#[derive(Debug, Clone)]
pub struct NormalisedTake {
    /// The take's name.
    pub name: String,
    /// Frames per second of the take.
    pub fps: f64,
    /// Markers per frame: the model's labels.
    pub markers: usize,
    /// `frames × 3·markers`, root-relative and facing +X; zeros where missing.
    pub poses: Vec<f32>,
    /// `frames × markers`: the sample is occluded, not finite, or its frame has no root.
    pub missing: Vec<bool>,
    /// Per frame: where the normalised pose sits in the world.
    pub roots: Vec<crate::pose::RootTransform>,
    /// Per frame: the root markers were present, so `roots` and `poses` are meaningful.
    pub root_ok: Vec<bool>,
}

impl NormalisedTake {
    /// Frames of the take.
    pub fn frames(&self) -> usize {
        self.roots.len()
    }
    /// The normalised pose of frame `frame`, `3·markers` values, mm.
    pub fn pose(&self, frame: usize) -> &[f32] {
        let f = self.markers * 3;
        &self.poses[frame * f..(frame + 1) * f]
    }
    /// Per marker, whether it is missing in frame `frame`.
    pub fn frame_missing(&self, frame: usize) -> &[bool] {
        &self.missing[frame * self.markers..(frame + 1) * self.markers]
    }
}

/// Progress callbacks for a long training run; all no-ops by default.
pub trait Progress: Sync {
    /// A stage `name` starts, over `total_frames` frames.
    fn stage(&self, _name: &str, _total_frames: u64) {}
    /// `frames` more frames of the current stage are done.
    fn advance(&self, _frames: u64) {}
}

/// Progress that reports nothing.
pub struct NoProgress;
impl Progress for NoProgress {}

/// What `mocapdb train --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct TrainReport {
    /// Training frames: those with every marker present.
    pub frames: usize,
    /// Takes trained on.
    pub takes: usize,
    /// Frames left out because a model marker was missing in them, over all takes.
    pub dropped_frames: usize,
    /// The model's markers.
    pub markers: Vec<String>,
    /// The principal markers' labels.
    pub principal_markers: Vec<String>,
    /// How the principal markers were chosen and what they explain.
    pub principal: PrincipalSummary,
    /// Leaves of the tree.
    pub leaves: usize,
    /// Nodes of the tree, leaves included.
    pub nodes: usize,
    /// Depth of the deepest node (the root is 0).
    pub depth: usize,
    /// ε, mm.
    pub tolerance_mm: f64,
    /// `d`: dimension of each leaf's PCA.
    pub dim: usize,
    /// The split's fuzzy margin (see [`TreeParams::fuzzy_margin`]).
    pub fuzzy_margin: f64,
    /// The smallest leaf a split may leave, frames.
    pub min_leaf_frames: usize,
    /// Leaf-PCA reconstruction, every training frame in the leaf the tree sends it to.
    pub train_rms_mm: f64,
    /// Fraction of training frames whose leaf reconstruction is within ε.
    pub train_within_tolerance: f64,
    /// Leaves holding a training frame above ε (the tree refused to split them further: too
    /// small, `max_depth`, or no usable 2-means split), and the training frames above ε.
    pub leaves_above_tolerance: usize,
    /// Training frames above ε in those leaves.
    pub frames_above_tolerance: usize,
    /// The leaves above ε and their frames above ε, by why each leaf was not split further.
    #[serde(default)]
    pub above_tolerance_by_cause: Vec<AboveTolerance>,
    /// Full pose estimated from principal markers (tree + leaf map), over the other markers.
    pub train_estimate_rms_mm: f64,
    /// The shrinkage the leaf maps were fitted with.
    pub shrinkage: Shrinkage,
    /// The cross-validation's points, one per shrinkage tried.
    pub cv: Vec<CvPoint>,
    /// What the cross-validation folds held out (`None`: no cross-validation ran).
    pub cv_folds_by: Option<CvFolds>,
    /// Wall-clock time of training, seconds.
    pub seconds: f64,
    /// Training frames per second of wall-clock time.
    pub frames_per_second: f64,
}

/// Trains a model on `set`.
pub fn train(
    set: &TrainingSet,
    cfg: &TrainConfig,
    progress: &dyn Progress,
) -> Result<(Model, TrainReport), ModelError> {
    let start = Instant::now();
    let n = set.frames();
    let m = set.labels.len();
    if n == 0 {
        return Err(no_frames(set));
    }
    let tol = cfg.tree.tolerance_mm;
    if cfg.tree.dim == 0 || tol.is_nan() || tol <= 0.0 || tol.is_infinite() {
        return Err(ModelError::Invalid(
            "dim must be at least 1 and tolerance_mm a positive number".into(),
        ));
    }
    let rows = set.rows();
    let all: Vec<u32> = (0..n as u32).collect();
    progress.stage("principal markers", n as u64);
    let mu = mean(rows, &all);
    let cov = scatter(rows, &all, &mu) / n as f64;
    let (principal_markers, principal) = choose_principal(set, cfg, &cov)?;
    let feature_variance: Vec<f64> = (0..cov.nrows()).map(|c| cov[(c, c)]).collect();
    let pf: Vec<usize> = principal_markers
        .iter()
        .flat_map(|&i| 3 * i..3 * i + 3)
        .collect();

    let (shrinkage, cv, cv_folds_by) = cv::choose_shrinkage(set, &pf, cfg, progress);

    progress.stage("hierarchy", n as u64);
    let advance = |k: u64| progress.advance(k);
    let groups = performer_groups(set, cfg);
    let tree::Fitted {
        tree,
        stats,
        causes,
    } = tree::fit_grouped(
        rows,
        &all,
        &pf,
        &cfg.tree,
        groups.as_ref().map(|g| g.of_frame.as_slice()),
        &advance,
    );
    let (global_map, stats) = map_stats(stats, rows, &all, groups.as_ref(), &pf, cfg);
    let maps = leaf_maps(&tree, &stats, &global_map, shrinkage);
    let model = Model {
        labels: set.labels.clone(),
        profile: set.profile.clone(),
        principal_markers,
        root: set.root.clone(),
        params: cfg.tree.clone(),
        principal,
        tree,
        maps,
        global_map,
        shrinkage,
        cv,
        trained_on: set.takes.clone(),
        reference_poses: reference_poses(set, cfg.reference_max_frames),
        rigid: rigid::Rigid::measure(set, &feature_variance),
    };
    let fit = evaluate_training(&model, rows);
    let seconds = start.elapsed().as_secs_f64();
    let report = TrainReport {
        frames: n,
        takes: set.takes.len(),
        dropped_frames: set.takes.iter().map(|t| t.dropped_frames).sum(),
        markers: model.labels.clone(),
        principal_markers: model.principal_labels(),
        principal: model.principal.clone(),
        leaves: model.tree.leaves.len(),
        nodes: model.tree.nodes.len(),
        depth: model.tree.depth(),
        tolerance_mm: cfg.tree.tolerance_mm,
        dim: model.tree.dim,
        fuzzy_margin: cfg.tree.fuzzy_margin,
        min_leaf_frames: cfg.tree.min_leaf_frames,
        train_rms_mm: (fit.recon_sse / (n * m) as f64).sqrt(),
        train_within_tolerance: fit.within as f64 / n as f64,
        leaves_above_tolerance: model.leaves_above_tolerance(),
        frames_above_tolerance: n - fit.within,
        above_tolerance_by_cause: above_by_cause(&model, &causes, &fit.above),
        train_estimate_rms_mm: (fit.est_sse
            / (n * (m - model.principal_markers.len()).max(1)) as f64)
            .sqrt(),
        shrinkage: model.shrinkage,
        cv: model.cv.clone(),
        cv_folds_by,
        seconds,
        frames_per_second: n as f64 / seconds.max(1e-9),
    };
    Ok((model, report))
}

/// The principal markers `cfg` names, or PFA's choice on `cov`, and how they explain the rest.
fn choose_principal(
    set: &TrainingSet,
    cfg: &TrainConfig,
    cov: &nalgebra::DMatrix<f64>,
) -> Result<(Vec<usize>, PrincipalSummary), ModelError> {
    let (principal_markers, choice) = match &cfg.principal_markers {
        Some(names) => {
            let mut idx = Vec::new();
            for name in names {
                let i = set
                    .labels
                    .iter()
                    .position(|l| l == name)
                    .ok_or_else(|| ModelError::UnknownPrincipal(name.clone()))?;
                if !idx.contains(&i) {
                    idx.push(i);
                }
            }
            idx.sort_unstable();
            (idx, None)
        }
        None => {
            let c = pfa::select(cov, &cfg.pfa, cfg.tree.seed);
            (c.markers.clone(), Some(c))
        }
    };
    let (lin_var, lin_rms) = pfa::linear_explained(cov, &principal_markers);
    let summary = PrincipalSummary {
        chosen_by: if choice.is_some() { "pfa" } else { "named" }.into(),
        pca_q: choice.as_ref().map_or(0, |c: &PfaChoice| c.q),
        pca_variance: choice.as_ref().map_or(0.0, |c| c.pca_variance),
        clusters: choice.as_ref().map_or(0, |c| c.clusters),
        linear_variance_explained: lin_var,
        linear_rms_mm: lin_rms,
    };
    Ok((principal_markers, summary))
}

/// Why a training set has no frames: empty, or the markers most often missing.
fn no_frames(set: &TrainingSet) -> ModelError {
    let mut worst: Vec<(usize, &String)> = set
        .missing_counts
        .iter()
        .copied()
        .zip(&set.labels)
        .filter(|(c, _)| *c > 0)
        .collect();
    worst.sort_by_key(|w| std::cmp::Reverse(w.0));
    let total: usize = set.takes.iter().map(|t| t.frames).sum();
    let named: Vec<String> = worst
        .iter()
        .take(8)
        .map(|(c, l)| format!("{l} ({c} of {total} frames)"))
        .collect();
    ModelError::NoFrames(if named.is_empty() {
        "the input is empty".into()
    } else {
        format!(
            "every frame has a missing marker; most often missing: {}; leave them out of the marker set (a pelvis marker cannot be: without it no pose is placed)",
            named.join(", ")
        )
    })
}

/// Leaves holding training frames above ε, of one [`LeafCause`].
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct AboveTolerance {
    /// Why these leaves were not split further.
    pub cause: LeafCause,
    /// Leaves of that cause holding a training frame above ε.
    pub leaves: usize,
    /// Training frames above ε that the tree sends to these leaves.
    pub frames: usize,
}

fn above_by_cause(model: &Model, causes: &[LeafCause], above: &[u32]) -> Vec<AboveTolerance> {
    let tol = model.params.tolerance_mm as f32;
    let mut out: Vec<AboveTolerance> = Vec::new();
    for (leaf, &cause) in model.tree.leaves.iter().zip(causes) {
        if leaf.max_error_mm <= tol {
            continue;
        }
        match out.iter_mut().find(|a| a.cause == cause) {
            Some(a) => a.leaves += 1,
            None => out.push(AboveTolerance {
                cause,
                leaves: 1,
                frames: 0,
            }),
        }
    }
    for &l in above {
        let cause = causes[l as usize];
        if let Some(a) = out.iter_mut().find(|a| a.cause == cause) {
            a.frames += 1;
        }
    }
    out
}

/// Every frame of `set`, or an even subsample of at most `max` frames.
fn reference_poses(set: &TrainingSet, max: usize) -> Vec<f32> {
    let (n, f) = (set.frames(), set.labels.len() * 3);
    if n <= max {
        return set.poses.clone();
    }
    let mut out = Vec::with_capacity(max * f);
    for k in 0..max {
        let i = k * n / max;
        out.extend_from_slice(&set.poses[i * f..(i + 1) * f]);
    }
    out
}

/// The leaf maps with `shrinkage`, fitted on `map_stats` (see [`map_stats`]); the global map
/// (`global`) in every leaf for [`Shrinkage::Global`].
fn leaf_maps(
    tree: &Tree,
    map_stats: &[tree::NodeStats],
    global: &LinearMap,
    shrinkage: Shrinkage,
) -> Vec<LinearMap> {
    let tau = match shrinkage {
        Shrinkage::Fixed(t) => t,
        Shrinkage::Global => return vec![global.clone(); tree.leaves.len()],
        Shrinkage::Auto => 0.0,
    };
    let node_maps = fit_node_maps(tree, map_stats, tau);
    tree.leaves
        .iter()
        .map(|l| to_map(&node_maps[l.node as usize]))
        .collect()
}

#[derive(Default)]
struct Fit {
    recon_sse: f64,
    est_sse: f64,
    within: usize,
    /// The leaf of every training frame above ε.
    above: Vec<u32>,
}

fn non_principal_mask(f: usize, pf: &[usize]) -> Vec<bool> {
    let mut mask = vec![true; f];
    for &c in pf {
        mask[c] = false;
    }
    mask
}

fn squared_error(a: &[f32], b: &[f32], mask: &[bool]) -> f64 {
    a.iter()
        .zip(b)
        .zip(mask)
        .filter(|(_, &m)| m)
        .map(|((x, y), _)| (*x as f64 - *y as f64).powi(2))
        .sum()
}

fn evaluate_training(model: &Model, rows: Rows) -> Fit {
    let pf = &model.tree.principal_features;
    let mask = non_principal_mask(rows.dim, pf);
    let tol2 = model.params.tolerance_mm.powi(2) * model.labels.len() as f64;
    let n = rows.len();
    let parts: Vec<Fit> = (0..n)
        .collect::<Vec<_>>()
        .par_chunks(4096)
        .map(|chunk| {
            let mut s = Vec::new();
            let mut out = vec![0f32; rows.dim];
            let mut fit = Fit::default();
            for &i in chunk {
                let pose = rows.row(i);
                model.principal_of(pose, &mut s);
                let leaf = model.estimate(&s, &mut out);
                fit.est_sse += squared_error(pose, &out, &mask);
                let e2 = model.tree.reconstruction_error2(leaf, pose);
                fit.recon_sse += e2;
                if e2 <= tol2 {
                    fit.within += 1;
                } else {
                    fit.above.push(leaf);
                }
            }
            fit
        })
        .collect();
    parts.into_iter().fold(Fit::default(), |mut a, b| {
        a.recon_sse += b.recon_sse;
        a.est_sse += b.est_sse;
        a.within += b.within;
        a.above.extend(b.above);
        a
    })
}
