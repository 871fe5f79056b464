//! `mocapdb inspect`: what a model file holds.

use anyhow::{Context, Result};
use mocapdb::model::artifact;
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct InspectArgs {
    /// Model file written by `mocapdb train`.
    pub model: PathBuf,
    #[arg(long)]
    pub json: bool,
}

pub fn inspect(args: InspectArgs) -> Result<()> {
    let (path, json) = (args.model, args.json);
    let m = artifact::load(&path).with_context(|| format!("loading {}", path.display()))?;
    let summary = serde_json::json!({
        "markers": m.labels,
        "principal_markers": m.principal_labels(),
        "leaves": m.tree.leaves.len(),
        "depth": m.tree.depth(),
        "tolerance_mm": m.params.tolerance_mm,
        "dim": m.tree.dim,
        "shrinkage": m.shrinkage,
        "trained_on": m.trained_on,
    });
    let mut stdout = std::io::stdout().lock();
    if json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(&summary)?)?;
    } else {
        writeln!(
            stdout,
            "{}: {} markers, {} leaves, depth {}, d = {}, ε = {} mm",
            path.display(),
            m.labels.len(),
            m.tree.leaves.len(),
            m.tree.depth(),
            m.tree.dim,
            m.params.tolerance_mm
        )?;
        writeln!(
            stdout,
            "principal markers: {}",
            m.principal_labels().join(" ")
        )?;
        let frames: usize = m
            .trained_on
            .iter()
            .map(|t| t.frames - t.dropped_frames)
            .sum();
        writeln!(
            stdout,
            "trained on {} takes, {frames} frames; leaf-map shrinkage {:?}",
            m.trained_on.len(),
            m.shrinkage
        )?;
    }
    Ok(())
}
