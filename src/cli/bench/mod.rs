//! `mocapdb bench-search` and `mocapdb bench-estimate`: the benchmarks BENCHMARKS.md reports,
//! beside the command line (the library holds no benchmark code). `bench-search` measures retrieval quality and latency of the index on real takes, beside a
//! brute-force subsequence-DTW baseline. Deterministic for a given seed.
//!
//! - *Planted queries*: windows cut from indexed takes, resampled to 0.8-1.25x speed (log-
//!   uniform) with ±`noise_mm` uniform noise; recall@1/@5 of the source take and the overlap
//!   (IoU) of the hit with the source frames.
//! - *Flicker variants*: the same queries on indexes built with each signature rule (plain run
//!   collapsing, short-run merging, hysteresis, both), with signature lengths.
//! - *Class retrieval*: takes split by class (every other take of each class is indexed), a
//!   model trained on the indexed half only, windows of the other half as queries;
//!   precision@5 of the class.
//! - *Scale*: the takes augmented (speed, mirror, noise) to a frame count, indexed; latency
//!   and size there, and DTW's time on a few queries.
//! - *Cross-source class retrieval* ([`cross_source`]): whole takes of one studio's style (Bandai
//!   Namco, 30 fps) as queries against a database of other sources (CMU, 120 fps) and of the
//!   studio's other styles, held out by style (neither the index nor the model sees the query
//!   style); precision@5 of the label, the CMU/Bandai share of the hits, at one common frame
//!   rate and at the takes' own rates.
//!
//! Files: `report.rs` (configuration and reports), `planted.rs` (planted queries, signature
//! variants, scale; [`planted::run`]), `class.rs` (class retrieval from `MANIFEST.md`),
//! `labels.rs` (cross-source labels), `cross.rs` (cross-source retrieval), `print.rs` (the text
//! reports), `estimate.rs` (`bench-estimate`).

mod class;
pub mod cross;
pub mod estimate;
pub mod fill;
mod labels;
pub mod lacking;
mod planted;
mod print;
mod report;

pub use class::manifest_classes;
pub use cross::{cross_source, CROSS_DEPTH};
pub use cross::{CrossConfig, CrossHit, CrossResult};
pub use labels::{
    bandai_label, bandai_label_names, bandai_name_label, BandaiLabel, LabelledTake, Rate, Source,
};
pub use planted::{run, train_model};
pub use report::*;

use super::index::RefineArgs;
use anyhow::{bail, Context, Result};
use mocapdb::formats;
use mocapdb::search::{dtw, refine};
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct BenchSearchArgs {
    #[command(flatten)]
    pub import: crate::cli::ImportArgs,
    /// Takes to index (files or folders), all with one marker set.
    #[arg(long, short, required = true, num_args = 1..)]
    pub input: Vec<PathBuf>,
    /// Model file; default: one trained on the input with the default configuration.
    #[arg(long, short)]
    pub model: Option<PathBuf>,
    /// `shared/data/MANIFEST.md`, for class retrieval (walk / run / other) on BVH takes.
    #[arg(long)]
    pub manifest: Option<PathBuf>,
    #[arg(long, default_value_t = 200)]
    pub queries: usize,
    /// Planted queries the DTW baseline also answers (it is slow).
    #[arg(long, default_value_t = 200)]
    pub dtw_queries: usize,
    /// Augment the takes to this many frames for the scale test (0: skip).
    #[arg(long, default_value_t = 0)]
    pub scale_frames: usize,
    /// Queries DTW answers at scale.
    #[arg(long, default_value_t = 3)]
    pub scale_dtw_queries: usize,
    /// Verify every candidate region and read every posting list whole, as before issue 28's
    /// third pass (the same answers; for measuring).
    #[arg(long)]
    pub exhaustive: bool,
    /// At scale, also search best first and with --exhaustive in turn, two passes each in one
    /// process over one store: from sled (the index alone) before the preload, refined after.
    #[arg(long)]
    pub alternate: bool,
    /// At scale, DTW's top 5 for the --scale-dtw-queries computed as each take is made, its
    /// trajectory then dropped (no DTW latency measured): candidate recall at 10M-25M frames,
    /// whose trajectories would not fit in memory.
    #[arg(long)]
    pub scale_dtw_streamed: bool,
    /// Skip the signature-rule variants.
    #[arg(long)]
    pub no_variants: bool,
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Folder for the benchmark's stores (default: a temporary folder, removed after).
    #[arg(long)]
    pub workdir: Option<PathBuf>,
    /// Also write the report as JSON to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Cross-source class retrieval: the query takes (files or folders), e.g. a Bandai set.
    /// Labels: a take `X.bvh` with `X.json` beside it (`{"content": i, "style": j}`) and
    /// `content_label.txt` / `style_label.txt` in its folder (the Bandai Namco layout) has its
    /// content label (`dataset-N_` prefix dropped: walk, run, walk-turn-left...) and its style;
    /// a CMU trial has its class from --manifest (walk, run, other); a hit is relevant when its
    /// label equals the query's. The database is the --input takes minus the query styles'
    /// takes and the queries; the model is trained on the database takes only (--model is not
    /// used for it).
    #[arg(long, num_args = 1..)]
    pub queries_from: Vec<PathBuf>,
    /// Styles of the cross-source queries, comma-separated (e.g. `angry`). Takes of these
    /// styles are held out of the database and of the model's training set.
    #[arg(long, value_delimiter = ',')]
    pub query_style: Vec<String>,
    /// Labels the cross-source queries may have, comma-separated, or `all` (every content).
    #[arg(long, default_value = "walk,run")]
    pub query_contents: String,
    /// Frame rates the cross-source retrieval runs at, comma-separated, one report each:
    /// `lowest` (every take resampled to the lowest rate among the takes, e.g. CMU 120 fps to
    /// Bandai's 30), `native` (every take at its own rate) or a number of fps.
    #[arg(long, default_value = "lowest,native")]
    pub cross_rates: String,
    /// One cross-source run per style of --query-style (every style of the query takes when
    /// none is given), each holding out that style only, then the figures pooled over the runs;
    /// without it, one run holding out every --query-style together.
    #[arg(long)]
    pub each_style: bool,
    /// Every Nth cross-source query take (by name) is a query; the others stay in the database
    /// (held out by take, e.g. `--input X --queries-from X --query-every 2`).
    #[arg(long, default_value_t = 1)]
    pub query_every: usize,
    /// Only the cross-source retrieval: no model on the whole input, no planted queries,
    /// signature variants, class retrieval or scale test.
    #[arg(long)]
    pub cross_only: bool,
    #[command(flatten)]
    pub refine: RefineArgs,
    /// Takes nearest by window descriptors added to the refined search's candidates
    /// (default: the library's default).
    #[arg(long)]
    pub window_candidates: Option<usize>,
    /// Queries longer than this many feature rows are refined at a coarser rate (default:
    /// the library's default).
    #[arg(long)]
    pub refine_max_rows: Option<usize>,
    /// Takes nearest by DTW of the sketches added to the refined search's candidates
    /// (default: the library's default).
    #[arg(long)]
    pub sketch_candidates: Option<usize>,

    /// Window lists scanned per query at scale (default: the library's).
    #[arg(long)]
    pub ann_probe: Option<usize>,
    /// Window lengths with fewer windows than this are scanned exactly, not by lists
    /// (default: the library's).
    #[arg(long)]
    pub ann_exact_below: Option<usize>,

    /// Window-candidate counts the class retrieval also tries refinement with, comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub window_sweep: Vec<usize>,
    /// Feature rows per second of the trajectories refinement aligns.
    #[arg(long, default_value_t = refine::FEATURE_FPS)]
    pub feature_fps: f64,
    /// Warp weight of the brute-force DTW baseline (1: plain DTW, the baseline; see
    /// --warp-weight for refinement's).
    #[arg(long, default_value_t = dtw::PLAIN)]
    pub dtw_warp_weight: f32,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Feature rows of the principal features alone, without their left/right counterparts
    /// (the rows before issue 28; for measuring).
    #[arg(long)]
    pub principal_only: bool,
    /// Weight (mm) of the facing direction in the capture volume in every feature row
    /// (default: the library's, none).
    #[arg(long)]
    pub heading_mm: Option<f32>,
    /// Parts of the body the cross-source refined search compares alone, comma-separated
    /// (arms, legs, left_arm...; the DTW baseline still compares the whole body).
    #[arg(long, value_delimiter = ',')]
    pub parts: Vec<String>,
}

/// The feature rows `--principal-only` and `--heading-mm` ask for.
fn feature_options(args: &BenchSearchArgs) -> Result<mocapdb::search::features::FeatureOptions> {
    let d = mocapdb::search::features::FeatureOptions::default();
    let heading_mm = args.heading_mm.unwrap_or(d.heading_mm);
    if !(heading_mm.is_finite() && (0.0..=100_000.0).contains(&heading_mm)) {
        bail!("--heading-mm must be between 0 and 100000");
    }
    Ok(mocapdb::search::features::FeatureOptions {
        counterparts: !args.principal_only,
        heading_mm,
    })
}

pub fn bench_search(args: BenchSearchArgs) -> Result<()> {
    let files = formats::collect_inputs(&args.input)?;
    if files.is_empty() {
        bail!("no .c3d, .bvh or .amc files under {:?}", args.input);
    }
    if args.queries_from.is_empty() && (args.cross_only || !args.query_style.is_empty()) {
        bail!("--cross-only and --query-style need --queries-from");
    }
    let opts = args.import.options(None)?;
    // The benchmark always measures refinement; --no-refine has no effect here.
    let refine_params = RefineArgs {
        no_refine: false,
        ..args.refine.clone()
    }
    .params()?
    .map(|rp| refine::RefineParams {
        window_candidates: args.window_candidates.unwrap_or(rp.window_candidates),
        max_query_rows: args.refine_max_rows.unwrap_or(rp.max_query_rows),
        sketch_candidates: args.sketch_candidates.unwrap_or(rp.sketch_candidates),
        ..rp
    })
    .expect("refinement on");
    if refine_params.sketch_candidates > refine::MAX_CANDIDATES {
        bail!(
            "--sketch-candidates must be at most {}",
            refine::MAX_CANDIDATES
        );
    }
    if refine_params.window_candidates > refine::MAX_CANDIDATES {
        bail!(
            "--window-candidates must be at most {}",
            refine::MAX_CANDIDATES
        );
    }
    if !(args.feature_fps.is_finite() && args.feature_fps > 0.0) {
        bail!("--feature-fps must be above 0");
    }
    if !(args.dtw_warp_weight.is_finite()
        && (dtw::PLAIN..=refine::MAX_WARP).contains(&args.dtw_warp_weight))
    {
        bail!(
            "--dtw-warp-weight must be between 1 and {}",
            refine::MAX_WARP
        );
    }
    let imported = mocapdb::import::load_all(&files, &opts)?;
    let classes = match &args.manifest {
        Some(p) => Some(manifest_classes(
            &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
        )),
        None => None,
    };
    let (workdir, remove) = match &args.workdir {
        Some(w) => (w.clone(), false),
        None => (
            std::env::temp_dir().join(format!("mocapdb-bench-search-{}", std::process::id())),
            true,
        ),
    };

    // Labels for the cross-source retrieval: Bandai JSON beside the file, else the manifest.
    let mut label_files: HashMap<PathBuf, (Vec<String>, Vec<String>)> = HashMap::new();
    let mut bandai_of = |path: &Path| -> Result<Option<BandaiLabel>> {
        let json = path.with_extension("json");
        let dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
        let (cf, sf) = (dir.join("content_label.txt"), dir.join("style_label.txt"));
        if !json.is_file() || !cf.is_file() || !sf.is_file() {
            return Ok(None);
        }
        if !label_files.contains_key(&dir) {
            let read = |p: &Path| {
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))
            };
            let names = (
                bandai_label_names(&read(&cf)?),
                bandai_label_names(&read(&sf)?),
            );
            label_files.insert(dir.clone(), names);
        }
        let (contents, styles) = &label_files[&dir];
        let text = std::fs::read_to_string(&json)
            .with_context(|| format!("reading {}", json.display()))?;
        let label =
            bandai_label(&text, contents, styles).with_context(|| format!("{}", json.display()))?;
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        if let Some(named) = bandai_name_label(stem) {
            if named != label {
                bail!(
                    "{}: the JSON says {}/{}, the file name {}/{}",
                    json.display(),
                    label.content,
                    label.style,
                    named.content,
                    named.style
                );
            }
        }
        Ok(Some(label))
    };
    let mut labelled = |path: &Path, imp: mocapdb::import::Imported| -> Result<LabelledTake> {
        let take = imp.take;
        if let Some(b) = bandai_of(path)? {
            return Ok(LabelledTake {
                take,
                source: Source::Bandai,
                label: Some(b.content),
                style: Some(b.style),
            });
        }
        let class = classes.as_ref().and_then(|c| c.get(&take.name)).cloned();
        let cmu = class.is_some()
            || imp
                .info
                .profile
                .as_deref()
                .is_some_and(|p| p.starts_with("cmu"));
        Ok(LabelledTake {
            take,
            source: if cmu { Source::Cmu } else { Source::Other },
            label: class,
            style: None,
        })
    };
    let cross = if args.queries_from.is_empty() {
        None
    } else {
        let qfiles = formats::collect_inputs(&args.queries_from)?;
        if qfiles.is_empty() {
            bail!("no .c3d, .bvh or .amc files under {:?}", args.queries_from);
        }
        let queries = mocapdb::import::load_all(&qfiles, &opts)?
            .into_iter()
            .zip(&qfiles)
            .map(|(imp, p)| labelled(p, imp))
            .collect::<Result<Vec<_>>>()?;
        let rates = args
            .cross_rates
            .split(',')
            .map(|r| {
                Rate::parse(r).with_context(|| {
                    format!("--cross-rates: {r:?} is not lowest, native or a number of fps")
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let contents = match args.query_contents.trim() {
            "all" | "" => Vec::new(),
            c => c.split(',').map(|s| s.trim().to_string()).collect(),
        };
        let ccfg = CrossConfig {
            query_styles: args
                .query_style
                .iter()
                .map(|s| s.trim().to_string())
                .collect(),
            query_contents: contents,
            rates,
            each_style: args.each_style,
            query_every: args.query_every,
            workdir: workdir.clone(),
            refine: refine_params.clone(),
            feature_fps: args.feature_fps,
            features: feature_options(&args)?,
            parts: args.parts.clone(),
            dtw_warp: args.dtw_warp_weight,
            ..Default::default()
        };
        Some((queries, ccfg))
    };
    let mut inputs = Vec::with_capacity(imported.len());
    let mut takes = Vec::with_capacity(imported.len());
    for (imp, p) in imported.into_iter().zip(&files) {
        if cross.is_some() {
            let l = labelled(p, imp)?;
            if !args.cross_only {
                takes.push(l.take.clone());
            }
            inputs.push(l);
        } else {
            takes.push(imp.take);
        }
    }

    let progress = |s: &str| eprintln!("bench-search: {s}");
    let result = (|| -> Result<(Option<BenchReport>, Option<CrossResult>)> {
        let report = if args.cross_only {
            None
        } else {
            let model_bytes = match &args.model {
                Some(p) => {
                    std::fs::read(p).with_context(|| format!("reading model {}", p.display()))?
                }
                None => {
                    eprintln!("training a model on the {} input takes", takes.len());
                    train_model(&takes)?
                }
            };
            let cfg = BenchConfig {
                queries: args.queries,
                dtw_queries: args.dtw_queries,
                scale_frames: args.scale_frames,
                scale_dtw_queries: args.scale_dtw_queries,
                variants: !args.no_variants,
                seed: args.seed,
                workdir: workdir.clone(),
                exhaustive: args.exhaustive,
                alternate: args.alternate,
                scale_dtw_streamed: args.scale_dtw_streamed,
                refine: refine_params.clone(),
                feature_fps: args.feature_fps,
                features: feature_options(&args)?,
                window_sweep: args.window_sweep.clone(),
                dtw_warp: args.dtw_warp_weight,
                ann: {
                    let mut a = mocapdb::search::ann::AnnConfig::default();
                    a.probe = args.ann_probe.unwrap_or(a.probe);
                    a.exact_below = args.ann_exact_below.unwrap_or(a.exact_below);
                    a
                },
                ..Default::default()
            };
            Some(run(
                &model_bytes,
                &takes,
                classes.as_ref(),
                &cfg,
                &progress,
            )?)
        };
        let cross = match &cross {
            Some((queries, ccfg)) => Some(cross_source(&inputs, queries, ccfg, &progress)?),
            None => None,
        };
        Ok((report, cross))
    })();
    if remove {
        let _ = std::fs::remove_dir_all(&workdir);
    }
    let (report, cross) = result?;
    let report = report.map(|mut r| {
        r.cross_source = cross.clone();
        r
    });
    let json = match &report {
        Some(r) => serde_json::to_string_pretty(r)?,
        None => serde_json::to_string_pretty(&serde_json::json!({ "cross_source": cross }))?,
    };
    if let Some(out) = &args.out {
        std::fs::write(out, &json)?;
    }
    let mut stdout = std::io::stdout().lock();
    if args.json {
        writeln!(stdout, "{json}")?;
        return Ok(());
    }
    if let Some(r) = &report {
        print::print_report(&mut stdout, r)?;
    }
    if let Some(c) = &cross {
        print::print_cross(&mut stdout, c, args.each_style)?;
    }
    Ok(())
}
