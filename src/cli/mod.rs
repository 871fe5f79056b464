//! Subcommand implementations too large for `main.rs`, one file per capability.

pub mod codec;
pub mod eval;
pub mod index;
pub mod serve;

use anyhow::{Context, Result};
use mocapdb::formats::units::LengthUnit;
use mocapdb::import::ImportOptions;
use mocapdb::model::Model;
use mocapdb::profile::ProfileChoice;

/// How input files are read: every command that reads takes has these flags.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ImportArgs {
    /// Length unit of BVH files (cmu, mm, cm, m, inch); default: decided from the skeleton's
    /// size (the import report says which and why).
    #[arg(long)]
    pub unit: Option<String>,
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
        if let Some(u) = &self.unit {
            o.unit = Some(
                LengthUnit::parse(u)
                    .map_err(anyhow::Error::msg)
                    .context("--unit")?,
            );
        }
        if let Some(p) = &self.profile {
            o.profile = ProfileChoice::parse(p).context("--profile")?;
        }
        Ok(o)
    }
}
