//! `mocapdb restore` and `mocapdb verify-backup`: an archive of `GET /v1/backup` checked, and
//! the stores built again from it (`mocapdb::store::backup`).

use anyhow::{Context, Result};
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct RestoreArgs {
    /// The archive `GET /v1/backup` wrote.
    pub archive: PathBuf,
    /// Where the first body's store is built (the service's `store.path`); the other bodies go
    /// under `<DIR>.bodies/`. Both must be absent or empty.
    #[arg(long)]
    pub store: PathBuf,
    /// Also write the first body's served model here (the service's `model.path`, which
    /// `serve` needs to start); refused when the file exists.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Print what was restored as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args, Debug)]
pub struct VerifyArgs {
    /// The archive `GET /v1/backup` wrote.
    pub archive: PathBuf,
    /// Print the manifest's stores as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `mocapdb verify-backup ARCHIVE`.
pub fn verify(args: VerifyArgs) -> Result<()> {
    let c = mocapdb::store::backup::verify(&args.archive)
        .with_context(|| format!("verifying {}", args.archive.display()))?;
    let mut out = std::io::stdout().lock();
    if args.json {
        writeln!(out, "{}", serde_json::to_string(&c.manifest.stores)?)?;
        return Ok(());
    }
    writeln!(
        out,
        "{}: a whole mocapdb backup ({} entries, {:.1} MB, every SHA-256 as the manifest lists)",
        args.archive.display(),
        c.manifest.entries.len(),
        c.bytes as f64 / 1e6
    )?;
    for s in &c.manifest.stores {
        writeln!(
            out,
            "  body {}: {} takes, {}, fingerprint {}",
            s.body,
            s.takes,
            generation_words(s.generation),
            s.fingerprint.as_deref().unwrap_or("none")
        )?;
    }
    Ok(())
}

/// `mocapdb restore ARCHIVE --store DIR [--model PATH]`.
pub fn restore(args: RestoreArgs) -> Result<()> {
    if let Some(m) = &args.model {
        anyhow::ensure!(
            !m.exists(),
            "{} exists: the model is not written over",
            m.display()
        );
    }
    let r = mocapdb::store::backup::restore(&args.archive, &args.store).with_context(|| {
        format!(
            "restoring {} into {}",
            args.archive.display(),
            args.store.display()
        )
    })?;
    if let Some(m) = &args.model {
        let store = mocapdb::store::Store::open(&args.store, false)?;
        let bytes = store
            .model_bytes()?
            .context("the first body's store serves no model: nothing to write to --model")?;
        let tmp = m.with_extension("restoring");
        std::fs::write(&tmp, &bytes)?;
        std::fs::File::open(&tmp)?.sync_all()?;
        std::fs::rename(&tmp, m).with_context(|| format!("writing {}", m.display()))?;
    }
    let mut out = std::io::stdout().lock();
    if args.json {
        writeln!(out, "{}", serde_json::to_string(&r)?)?;
        return Ok(());
    }
    for s in &r.stores {
        writeln!(
            out,
            "restored body {} ({}): {} takes, {}, {:.1} MB",
            s.body,
            if s.dir.is_empty() {
                args.store.display().to_string()
            } else {
                format!("{}.bodies/{}", args.store.display(), s.dir)
            },
            s.takes,
            generation_words(s.generation),
            s.bytes as f64 / 1e6
        )?;
    }
    Ok(())
}

/// A store's served generation in words: `generation 3`, or `no model yet`.
fn generation_words(g: Option<mocapdb::store::Generation>) -> String {
    g.map_or_else(|| "no model yet".to_string(), |g| format!("generation {g}"))
}
