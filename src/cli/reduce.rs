//! `mocapdb reduce`: a take cut down to some of its markers, written as C3D: the reduced-marker
//! capture that `POST /v1/estimate` (and `mocapdb fill`) complete, made from a full one (the
//! README's quick start makes one from the model's principal and root markers).

use anyhow::{bail, Context, Result};
use mocapdb::formats::c3d;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ReduceArgs {
    #[command(flatten)]
    pub import: super::ImportArgs,
    /// The take: a C3D, BVH or AMC file.
    #[arg(long, short)]
    pub input: PathBuf,
    /// The markers to keep, comma-separated, in this order (e.g. the `principal_markers` and
    /// `root_markers` of `GET /v1/model`).
    #[arg(long, value_delimiter = ',', required = true)]
    pub markers: Vec<String>,
    /// The C3D file to write.
    #[arg(long, short)]
    pub out: PathBuf,
}

pub fn reduce(args: ReduceArgs) -> Result<()> {
    let opts = args.import.options(None)?;
    let imp = mocapdb::import::load(&args.input, &opts)
        .with_context(|| format!("reading {}", args.input.display()))?;
    let markers: Vec<String> = (args.markers.iter())
        .map(|m| m.trim().to_string())
        .filter(|m| !m.is_empty())
        .collect();
    if markers.is_empty() {
        bail!("--markers names no marker");
    }
    let take = imp.take.select(&markers).map_err(|lacking| {
        anyhow::anyhow!(
            "{} has no marker {} (it has {})",
            args.input.display(),
            lacking.join(" "),
            imp.take.labels.join(" ")
        )
    })?;
    std::fs::write(&args.out, c3d::write(&take))
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "{}: {} frames, {} of {} markers",
        args.out.display(),
        take.frames(),
        take.points(),
        imp.take.points()
    );
    Ok(())
}
