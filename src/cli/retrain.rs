//! `mocapdb retrain` and `mocapdb model rollback|generations`: a store's model generations from
//! the command line (with the service stopped: sled admits one process). The service does the
//! same work as a job (`POST /v1/model/retrain`).

use super::{ImportArgs, TrainOptions};
use anyhow::{Context, Result};
use mocapdb::import::ImportOptions;
use mocapdb::retrain::{self, Progress, RetrainOptions, RetrainReport};
use mocapdb::store::Store;
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct RetrainArgs {
    /// The store (the service's `store.path`); the service must be stopped.
    #[arg(long)]
    pub store: PathBuf,
    /// Train on at most this many takes (a seeded sample by take); every take is re-encoded.
    #[arg(long)]
    pub sample_takes: Option<usize>,
    /// Train on takes of at most this many frames in all (the training set is held in memory,
    /// ~1 KB per frame for 41 markers).
    #[arg(long, default_value_t = retrain::MAX_TRAINING_FRAMES)]
    pub max_training_frames: usize,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
    /// Leave the store as the switch left it: do not compact it afterwards (`mocapdb compact`).
    #[arg(long)]
    pub no_compact: bool,
    #[command(flatten)]
    pub train: TrainOptions,
    #[command(flatten)]
    pub import: ImportArgs,
}

#[derive(clap::Subcommand, Debug)]
pub enum ModelCommand {
    /// Serve the generation kept from before the last retrain again (takes stored since are
    /// encoded with its model first).
    Rollback {
        #[arg(long)]
        store: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// List the store's model generations.
    Generations {
        #[arg(long)]
        store: PathBuf,
    },
}

fn open(path: &std::path::Path) -> Result<Store> {
    Store::open(path, false).with_context(|| {
        format!(
            "opening store {} (is the service still running on it?)",
            path.display()
        )
    })
}

pub fn retrain(args: RetrainArgs) -> Result<()> {
    let store = open(&args.store)?;
    let opts = RetrainOptions {
        train: args.train.config()?,
        sample_takes: args.sample_takes,
        max_training_frames: args.max_training_frames,
        // Takes are read again with the unit recorded at their import, accepted then: a
        // forced unit is not refused now.
        import: ImportOptions {
            check_unit: false,
            ..args.import.options(None)?
        },
    };
    let progress = Progress::default();
    let built = retrain::build(
        &store,
        &opts,
        &mocapdb::http::body::read_json_original,
        &progress,
    )?;
    let (_, report) = built.switch(&store)?;
    drop(store);
    print(&report, args.json)?;
    if !args.no_compact {
        // The generation swept by the switch, and the node images sled left, come back.
        let c = mocapdb::store::compact(&args.store).context("compacting the store")?;
        if !args.json {
            print_compacted(&c)?;
        }
    }
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct CompactArgs {
    /// The store (the service's `store.path`); the service must be stopped.
    #[arg(long)]
    pub store: PathBuf,
    /// Print what was done as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `mocapdb compact --store DIR`.
pub fn compact(args: CompactArgs) -> Result<()> {
    let c = mocapdb::store::compact(&args.store).with_context(|| {
        format!(
            "compacting store {} (is the service still running on it?)",
            args.store.display()
        )
    })?;
    if args.json {
        writeln!(std::io::stdout().lock(), "{}", serde_json::to_string(&c)?)?;
        return Ok(());
    }
    print_compacted(&c)
}

fn print_compacted(c: &mocapdb::store::Compacted) -> Result<()> {
    writeln!(
        std::io::stdout().lock(),
        "compacted: {:.1} MB -> {:.1} MB ({} keys, {:.1} s)",
        c.before_bytes as f64 / 1e6,
        c.after_bytes as f64 / 1e6,
        c.keys,
        c.seconds
    )?;
    Ok(())
}

pub fn model(cmd: ModelCommand) -> Result<()> {
    match cmd {
        ModelCommand::Rollback { store, json } => {
            let store = open(&store)?;
            let built = retrain::rollback(
                &store,
                &mocapdb::http::body::read_json_original,
                &Progress::default(),
            )?;
            let (_, report) = built.switch(&store)?;
            print(&report, json)
        }
        ModelCommand::Generations { store } => {
            let store = open(&store)?;
            let g = store.generations();
            let mut all = Vec::new();
            for (role, gen) in [("served", g.served), ("previous", g.previous)] {
                if let Some(gen) = gen {
                    all.push(serde_json::json!({
                        "generation": gen,
                        "role": role,
                        "info": store.generation_info(gen)?,
                    }));
                }
            }
            writeln!(
                std::io::stdout().lock(),
                "{}",
                serde_json::to_string_pretty(&all)?
            )?;
            Ok(())
        }
    }
}

fn print(r: &RetrainReport, json: bool) -> Result<()> {
    let mut stdout = std::io::stdout().lock();
    if json {
        writeln!(stdout, "{}", serde_json::to_string_pretty(r)?)?;
        return Ok(());
    }
    writeln!(
        stdout,
        "generation {} -> {} (model {} -> {}), {:.1} s",
        r.old_generation, r.new_generation, r.old_fingerprint, r.new_fingerprint, r.seconds
    )?;
    writeln!(
        stdout,
        "leaves {} -> {}; trained on {} takes ({} frames)",
        r.old_leaves, r.new_leaves, r.trained_on_takes, r.trained_on_frames
    )?;
    writeln!(
        stdout,
        "takes encoded {} ({} from originals, {} from decoded frames), {} carried at the switch",
        r.encoded, r.from_originals, r.from_decoded, r.carried_at_switch
    )?;
    writeln!(
        stdout,
        "compression ratio {:.1} -> {:.1}",
        r.old_ratio, r.new_ratio
    )?;
    writeln!(
        stdout,
        "{:>6}  {:<24} {:>8} {:>8}  source",
        "id", "take", "old", "new"
    )?;
    for t in &r.takes {
        writeln!(
            stdout,
            "{:>6}  {:<24} {:>8.1} {:>8.1}  {}",
            t.id,
            t.name,
            t.old_ratio,
            t.new_ratio,
            if t.from_original {
                "original"
            } else {
                "decoded"
            }
        )?;
    }
    Ok(())
}
