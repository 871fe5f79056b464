//! The commands, one file per capability (`main.rs` parses and dispatches), and the flags
//! several of them share.

pub mod backup;
pub mod bench;
pub mod codec;
pub mod eval;
pub mod fetch_backup;
pub mod fill;
pub mod index;
pub mod inspect;
pub mod reduce;
pub mod retrain;
pub mod serve;
pub mod train;

use anyhow::{bail, Context, Result};
use mocapdb::formats::units::LengthUnit;
use mocapdb::import::ImportOptions;
use mocapdb::model::tree::TreeParams;
use mocapdb::model::{self, Model, Shrinkage, TrainConfig};
use mocapdb::profile::ProfileChoice;

/// How input files are read: every command that reads takes has these flags.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ImportArgs {
    /// Length unit of BVH files (cmu, mm, cm, m, inch); default: decided from the skeleton's
    /// size (the import report says which and why).
    /// A unit that makes the performer shorter than 1.0 m or taller than 2.3 m is refused,
    /// naming the height and the unit that fits, unless `--unit-force`.
    #[arg(long, value_parser = LengthUnit::parse)]
    pub unit: Option<LengthUnit>,
    /// Take `--unit` even when it makes the performer implausibly tall or short.
    #[arg(long, requires = "unit")]
    pub unit_force: bool,
    /// How joint or marker names are read: `auto` (detect a built-in profile), `raw` (keep a
    /// skeleton's own joint names), a built-in profile's name (cmu-bvh, cmu-asf, bandai, mixamo,
    /// unity-humanoid, xsens-mvn, smpl, canonical, cmu-41, plug-in-gait) or a profile TOML file.
    /// Default: auto, or what the model was trained with.
    #[arg(long)]
    pub profile: Option<String>,
}

impl ImportArgs {
    /// The options for reading takes, for `model` when there is one.
    pub fn options(&self, model: Option<&Model>) -> Result<ImportOptions> {
        let mut o = model.map(ImportOptions::for_model).unwrap_or_default();
        if let Some(u) = self.unit {
            o.unit = Some(u);
            o.check_unit = !self.unit_force;
        }
        if let Some(p) = &self.profile {
            o.profile = ProfileChoice::parse(p).context("--profile")?;
        }
        Ok(o)
    }
}

/// `--cv-by`: how the shrinkage cross-validation folds.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum CvBy {
    /// By performer where the take names say who (at least 3), else by take.
    Auto,
    /// By take.
    Take,
}

/// How a model is trained: `mocapdb train`'s flags, and those of `mocapdb eval --holdout-by
/// performer`, which trains one model per performer. Defaults are [`TrainConfig`]'s.
#[derive(clap::Args, Debug, Clone)]
pub struct TrainOptions {
    /// ε: every leaf explains each of its frames within this RMS per-marker error (mm).
    #[arg(long, default_value_t = TreeParams::default().tolerance_mm)]
    pub tolerance_mm: f64,
    /// d: dimension of each leaf's linear model.
    #[arg(long, default_value_t = TreeParams::default().dim)]
    pub dim: usize,
    /// `auto` (Principal Feature Analysis) or a comma-separated list of marker labels: the
    /// markers a studio will really put on the performer.
    #[arg(long, default_value = "auto")]
    pub principal_markers: String,
    /// Fraction of pose variance PFA's leading eigenvectors must explain.
    #[arg(long, default_value_t = model::pfa::PfaConfig::default().variance_fraction)]
    pub pfa_variance: f64,
    /// Fuzzy margin at each split, as a fraction of half the centroid distance.
    #[arg(long, default_value_t = TreeParams::default().fuzzy_margin)]
    pub fuzzy_margin: f64,
    /// Smallest leaf, in frames: a node above ε is split unless a side would have fewer.
    #[arg(long, default_value_t = TreeParams::default().min_leaf_frames)]
    pub min_leaf_frames: usize,
    /// Leaf-map shrinkage toward the parent: `auto` (cross-validated), `global`, or a number
    /// of pseudo-frames.
    #[arg(long, default_value = "auto")]
    pub shrinkage: String,
    /// Folds for `--shrinkage auto`: by performer when every take's performer is known (at
    /// least 3 performers), else by take.
    #[arg(long, default_value_t = TrainConfig::default().cv_folds)]
    pub cv_folds: usize,
    /// A regular expression whose first group (or whole match) in a take's name is its
    /// performer, for takes whose file does not name one (a C3D file's single
    /// `SUBJECTS:NAMES` entry does); default: CMU's `SS_TT` names.
    #[arg(long)]
    pub group_by: Option<String>,
    /// How `--shrinkage auto` folds: `auto` (by performer where known) or `take`.
    #[arg(long, value_enum, default_value_t = CvBy::Auto)]
    pub cv_by: CvBy,
    /// Fit the leaf maps on poses less each training performer's mean residual under the
    /// global map, shrunk by n / (n + κ): κ in frames (default 0: the plain mean), or `off`.
    /// Only where at least 3 performers are known, and not with `--cv-by take`.
    #[arg(long, default_value = "0")]
    pub performer_effects: String,
    #[arg(long, default_value_t = TreeParams::default().seed)]
    pub seed: u64,
}

impl TrainOptions {
    /// The performer pattern of `--group-by`, checked.
    pub fn group_by(&self) -> Result<Option<regex::Regex>> {
        self.group_by
            .as_deref()
            .map(regex::Regex::new)
            .transpose()
            .context("--group-by")
    }

    pub fn config(&self) -> Result<TrainConfig> {
        let shrinkage = match self.shrinkage.as_str() {
            "auto" => Shrinkage::Auto,
            "global" => Shrinkage::Global,
            t => Shrinkage::Fixed(non_negative("--shrinkage", t, "auto, global")?),
        };
        let performer_effects = match self.performer_effects.as_str() {
            "off" => None,
            k => Some(non_negative("--performer-effects", k, "off")?),
        };
        let tol = self.tolerance_mm;
        if self.dim == 0 || !(tol.is_finite() && tol > 0.0) {
            bail!("--dim must be at least 1 and --tolerance-mm a positive number");
        }
        Ok(TrainConfig {
            tree: TreeParams {
                tolerance_mm: self.tolerance_mm,
                dim: self.dim,
                fuzzy_margin: self.fuzzy_margin,
                min_leaf_frames: self.min_leaf_frames,
                seed: self.seed,
                ..Default::default()
            },
            pfa: model::pfa::PfaConfig {
                variance_fraction: self.pfa_variance,
                ..Default::default()
            },
            principal_markers: match self.principal_markers.as_str() {
                "auto" => None,
                list => Some(
                    list.split(',')
                        .map(|x| x.trim().to_string())
                        .filter(|x| !x.is_empty())
                        .collect(),
                ),
            },
            shrinkage,
            cv_folds: self.cv_folds,
            cv_by_take: self.cv_by == CvBy::Take,
            performer_effects,
            group_by: self.group_by()?,
            ..Default::default()
        })
    }
}

/// A flag's value that is a finite number >= 0 (or, `words`, one of the keywords it also takes).
fn non_negative(flag: &str, value: &str, words: &str) -> Result<f64> {
    value
        .parse::<f64>()
        .ok()
        .filter(|v| *v >= 0.0 && v.is_finite())
        .with_context(|| format!("{flag} {value:?}: expected {words} or a number >= 0"))
}
