//! The `mocapdb` command line: the argument parser and the dispatch to the commands in
//! `src/cli/`. Output goes through a locked stdout in each command; a closed pipe (`mocapdb
//! search ... --json | head -1`) ends the program quietly with status 0, as in ripgrep's
//! `main.rs`, and any other error is printed once, with its causes, with status 1.

mod cli;

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::io;

#[derive(Parser)]
#[command(
    name = "mocapdb",
    version,
    about = "Human motion-capture database: principal markers, a hierarchical piecewise-linear pose model, compression and search"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train a model (principal markers + hierarchical piecewise-linear model) on takes.
    Train(cli::train::TrainArgs),
    /// Compress a take with a model, within the model's error tolerance on every frame.
    Compress(cli::codec::CompressArgs),
    /// Decompress a take into a C3D file (world coordinates, the model's labels).
    Decompress(cli::codec::DecompressArgs),
    /// Classify takes, build their cluster transition signatures and index them in a store.
    Index(cli::index::IndexArgs),
    /// Find the k nearest subsequences to a query take in an index.
    Search(cli::index::SearchArgs),
    /// Retrieval quality and latency of the index against a subsequence-DTW baseline.
    BenchSearch(cli::bench::BenchSearchArgs),
    /// Evaluate full-pose estimation from principal markers on takes, against baselines.
    Eval(cli::eval::EvalArgs),
    /// Time full-pose estimation from principal markers (frames/s, one thread and all).
    BenchEstimate(cli::bench::estimate::BenchEstimateArgs),
    /// Fill a take's gaps from the marker's trajectory, the take's other markers and the model;
    /// write it as C3D with each filled sample's expected error as its residual.
    Fill(cli::fill::FillArgs),
    /// Gap filling against linear, spline and PCA fills on gaps made where the truth is known.
    BenchFill(cli::bench::fill::BenchFillArgs),
    /// Points a rig lacks (toes), estimated when its take is stored, against the nearest-point
    /// guess, on takes that have them (issue 26).
    BenchLacking(cli::bench::lacking::BenchLackingArgs),
    /// A take cut down to some of its markers, as C3D: the reduced-marker capture estimation
    /// completes (the README's quick start).
    Reduce(cli::reduce::ReduceArgs),
    /// Run the HTTP/JSON service (trains and ingests the bundled sample on first start).
    Serve(cli::serve::ServeArgs),
    /// Train a new model generation on the takes a store holds, re-encode every take into it,
    /// and switch to it (the service must be stopped; it does the same as a job).
    Retrain(cli::retrain::RetrainArgs),
    /// Copy a store into a fresh database that takes its place, giving back the space of swept
    /// generations and deleted takes (the service must be stopped).
    Compact(cli::retrain::CompactArgs),
    /// Build the stores of a backup archive (`GET /v1/backup`) in an empty folder: every body,
    /// its takes, originals, tags, calibrations and model generations.
    Restore(cli::backup::RestoreArgs),
    /// Check a backup archive without a store: the manifest and every entry's SHA-256.
    VerifyBackup(cli::backup::VerifyArgs),
    /// Fetch a running service's backup into a folder: checked before it is kept, the newest
    /// `--keep` kept (what the nightly backup job runs).
    FetchBackup(cli::fetch_backup::FetchBackupArgs),
    /// A store's model generations: list them, roll back to the previous one.
    #[command(subcommand)]
    Model(cli::retrain::ModelCommand),
    /// Exit 0 when the service at --addr answers /healthz (for container health checks).
    Healthcheck(cli::serve::HealthcheckArgs),
    /// Print what a model file holds.
    Inspect(cli::inspect::InspectArgs),
}

fn main() {
    let cli = Cli::parse();
    match run(cli.command) {
        Ok(()) => {}
        Err(e) if is_broken_pipe(&e) => std::process::exit(0),
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::exit(1);
        }
    }
}

fn run(command: Command) -> Result<()> {
    match command {
        Command::Train(args) => cli::train::train(args),
        Command::Inspect(args) => cli::inspect::inspect(args),
        Command::Eval(args) => cli::eval::eval(args),
        Command::Fill(args) => cli::fill::fill(args),
        Command::Reduce(args) => cli::reduce::reduce(args),
        Command::Compress(args) => cli::codec::compress(args),
        Command::Decompress(args) => cli::codec::decompress(args),
        Command::Index(args) => cli::index::index(args),
        Command::Search(args) => cli::index::search(args),
        Command::BenchSearch(args) => cli::bench::bench_search(args),
        Command::Serve(args) => cli::serve::serve(args),
        Command::Healthcheck(args) => cli::serve::healthcheck(args),
        Command::Retrain(args) => cli::retrain::retrain(args),
        Command::Model(cmd) => cli::retrain::model(cmd),
        Command::Compact(args) => cli::retrain::compact(args),
        Command::Restore(args) => cli::backup::restore(args),
        Command::VerifyBackup(args) => cli::backup::verify(args),
        Command::FetchBackup(args) => cli::fetch_backup::fetch_backup(args),
        Command::BenchEstimate(args) => cli::bench::estimate::bench_estimate(args),
        Command::BenchFill(args) => cli::bench::fill::bench_fill(args),
        Command::BenchLacking(args) => cli::bench::lacking::bench_lacking(args),
    }
}

/// Whether `e` comes from writing into a closed pipe: whoever read the output has all they
/// wanted, so it is a clean exit, not an error.
fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<io::Error>()
            .is_some_and(|io| io.kind() == io::ErrorKind::BrokenPipe)
    })
}
