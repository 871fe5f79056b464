//! `mocapdb index`, `mocapdb search` and `mocapdb bench-search`: the motion index (§5.3).

use anyhow::{bail, Context, Result};
use mocapdb::formats;
use mocapdb::search::bench::{self, BenchConfig, BenchReport, Quality};
use mocapdb::search::refine::{self, RefineParams};
use mocapdb::search::{Cost, Index, SearchParams};
use mocapdb::signature::{Level, SignatureParams};
use mocapdb::store::{IndexConfig, Store};
use rayon::prelude::*;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct IndexArgs {
    #[command(flatten)]
    pub import: super::ImportArgs,
    /// Model file written by `mocapdb train`; the index holds a copy and refuses another model.
    /// Optional for an existing index: it then uses the model generation it serves (after a
    /// `mocapdb retrain`, not the file it was first built with).
    #[arg(long, short)]
    pub model: Option<PathBuf>,
    /// The index: a folder (created if absent).
    #[arg(long)]
    pub db: PathBuf,
    /// C3D, BVH or AMC files, or folders searched recursively. A take whose name is already
    /// indexed is replaced.
    #[arg(long, short, required = true, num_args = 1..)]
    pub input: Vec<PathBuf>,
    /// n-gram length of the inverted index (new index only).
    #[arg(long)]
    pub q: Option<u8>,
    /// Comma-separated levels to index, finest first: `leaf` and tree depths (new index only;
    /// default `leaf,8`).
    #[arg(long)]
    pub levels: Option<String>,
    /// Runs shorter than this many frames merge into a neighbour (new index only; default 1: off).
    #[arg(long)]
    pub min_run: Option<u32>,
    /// Gaps (frames without a leaf) up to this long are absorbed (new index only; default 12).
    #[arg(long)]
    pub max_gap: Option<u32>,
    /// Hysteresis margin at classification, or `off` (new index only; default 0.2).
    #[arg(long)]
    pub sticky_margin: Option<String>,
    /// Do not keep each file's bytes in the store (by default they are kept, zstd-compressed,
    /// so the store can serve them and be retrained from its captures).
    #[arg(long)]
    pub no_originals: bool,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
pub struct SearchArgs {
    #[command(flatten)]
    pub import: super::ImportArgs,
    /// The index written by `mocapdb index`.
    #[arg(long)]
    pub db: PathBuf,
    /// The query: a C3D, BVH or AMC take. Markers the model's principal set (and root) do not
    /// need may be absent.
    #[arg(long)]
    pub query: PathBuf,
    /// First frame of the query (0-based, inclusive).
    #[arg(long)]
    pub from: Option<usize>,
    /// End frame of the query (exclusive).
    #[arg(long)]
    pub to: Option<usize>,
    /// How many subsequences to return.
    #[arg(short, long, default_value_t = 5)]
    pub k: usize,
    /// Largest edit distance between signatures accepted (default: half the query's length).
    #[arg(long)]
    pub max_distance: Option<u32>,
    /// Index of the level to start at (0 = finest).
    #[arg(long, default_value_t = 0)]
    pub level: usize,
    /// Do not widen the distance or the level when fewer than k are found.
    #[arg(long)]
    pub no_widen: bool,
    /// Hits per take (0 = no limit).
    #[arg(long, default_value_t = 1)]
    pub per_take: usize,
    /// Ranking: `unit` edit distance; `unit-then-means`, ties broken by the weighted distance;
    /// `means`, the weighted distance (substitution cost from the distance of leaf means).
    #[arg(long, default_value = "unit-then-means")]
    pub cost: String,
    /// Do not break ties between equal distances by how well the durations fit.
    #[arg(long)]
    pub no_durations: bool,
    /// Scale (mm) of the substitution cost: leaves this far apart cost a full edit.
    #[arg(long, default_value_t = 30.0)]
    pub cost_scale_mm: f32,
    #[command(flatten)]
    pub refine: RefineArgs,
    /// Takes never returned, by name, comma-separated (e.g. the query's own take).
    #[arg(long, value_delimiter = ',')]
    pub exclude: Vec<String>,
    /// Only these takes are searched, by name, comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Refinement: the index's best candidates re-ranked by DTW over feature trajectories.
#[derive(clap::Args, Clone)]
pub struct RefineArgs {
    /// The index's ranking only: no refinement.
    #[arg(long)]
    pub no_refine: bool,
    /// Index hits (candidate regions) refined, at most.
    #[arg(long, default_value_t = RefineParams::default().candidates)]
    pub candidates: usize,
    /// Candidate regions grow by this fraction of the query's length each side.
    #[arg(long, default_value_t = RefineParams::default().widen)]
    pub widen: f32,
    /// Fraction of the candidates from the next coarser level.
    #[arg(long, default_value_t = RefineParams::default().coarse_share)]
    pub coarse_share: f32,
    /// Index hits per take among the candidates.
    #[arg(long, default_value_t = RefineParams::default().per_take)]
    pub refine_per_take: usize,
    /// Time budget of the refine step per query (ms); regions past it stay unrefined.
    #[arg(long)]
    pub budget_ms: Option<f64>,
    /// No envelope bounds or early abandoning (the same answers, slower; for measuring).
    #[arg(long)]
    pub no_lower_bounds: bool,
}

impl RefineArgs {
    pub fn params(&self) -> Result<Option<RefineParams>> {
        if self.no_refine {
            return Ok(None);
        }
        if self.candidates == 0 || self.candidates > refine::MAX_CANDIDATES {
            bail!(
                "--candidates must be between 1 and {}",
                refine::MAX_CANDIDATES
            );
        }
        if !(0.0..=1.0).contains(&self.coarse_share) {
            bail!("--coarse-share must be between 0 and 1");
        }
        if self.refine_per_take == 0 || self.refine_per_take > 16 {
            bail!("--refine-per-take must be between 1 and 16");
        }
        if !(self.widen.is_finite() && (0.0..=4.0).contains(&self.widen)) {
            bail!("--widen must be between 0 and 4");
        }
        if let Some(b) = self.budget_ms {
            if !(b.is_finite() && b > 0.0 && b <= refine::MAX_BUDGET_MS) {
                bail!(
                    "--budget-ms must be above 0 and at most {}",
                    refine::MAX_BUDGET_MS
                );
            }
        }
        Ok(Some(RefineParams {
            candidates: self.candidates,
            widen: self.widen,
            budget_ms: self.budget_ms,
            lower_bounds: !self.no_lower_bounds,
            per_take: self.refine_per_take,
            coarse_share: self.coarse_share,
            ..Default::default()
        }))
    }
}

#[derive(clap::Args)]
pub struct BenchSearchArgs {
    #[command(flatten)]
    pub import: super::ImportArgs,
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
    /// Feature rows per second of the trajectories refinement aligns.
    #[arg(long, default_value_t = refine::FEATURE_FPS)]
    pub feature_fps: f64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

fn index_config(args: &IndexArgs) -> Result<Option<IndexConfig>> {
    let given = args.q.is_some()
        || args.levels.is_some()
        || args.min_run.is_some()
        || args.max_gap.is_some()
        || args.sticky_margin.is_some();
    if !given {
        return Ok(None);
    }
    let d = IndexConfig::default();
    let levels = match &args.levels {
        None => d.levels.clone(),
        Some(s) => s
            .split(',')
            .map(|x| Level::parse(x).with_context(|| format!("--levels: bad level {x:?}")))
            .collect::<Result<Vec<_>>>()?,
    };
    if levels.is_empty() {
        bail!("--levels: at least one level");
    }
    let sticky_margin = match args.sticky_margin.as_deref() {
        None => d.signature.sticky_margin,
        Some("off") | Some("none") => None,
        Some(v) => Some(
            v.parse::<f64>()
                .ok()
                .filter(|m| m.is_finite() && *m >= 0.0)
                .with_context(|| format!("--sticky-margin {v:?}: a number >= 0 or off"))?,
        ),
    };
    Ok(Some(IndexConfig {
        q: args.q.unwrap_or(d.q).max(1),
        levels,
        signature: SignatureParams {
            min_run: args.min_run.unwrap_or(d.signature.min_run),
            max_gap: args.max_gap.unwrap_or(d.signature.max_gap),
            sticky_margin,
        },
    }))
}

pub fn index(args: IndexArgs) -> Result<()> {
    let start = Instant::now();
    let config = index_config(&args)?;
    let store = Store::open(&args.db, true)
        .with_context(|| format!("opening index {}", args.db.display()))?;
    let index = match &args.model {
        Some(path) => {
            let model_bytes =
                std::fs::read(path).with_context(|| format!("reading model {}", path.display()))?;
            Index::bind(store, &model_bytes, config.as_ref())
                .with_context(|| format!("index {}", args.db.display()))?
        }
        None if store.fingerprint()?.is_some() => {
            Index::open(store).with_context(|| format!("index {}", args.db.display()))?
        }
        None => bail!(
            "{} holds no model yet: a new index needs --model",
            args.db.display()
        ),
    };
    let files = formats::collect_inputs(&args.input)?;
    if files.is_empty() {
        bail!("no .c3d, .bvh or .amc files under {:?}", args.input);
    }
    let opts = args.import.options(Some(&index.model))?;
    let mut done = Vec::new();
    let mut frames = 0usize;
    // Classify in parallel, in chunks; each take is written (atomically, flushed) in order.
    for chunk in files.chunks(64) {
        let prepared = chunk
            .par_iter()
            .map(|p| {
                let imp = mocapdb::import::load(p, &opts)?;
                // Kept as the bootstrap keeps them, compressed before the take's work.
                let stored = if args.no_originals {
                    None
                } else {
                    Some(mocapdb::original::Original::of_file(p)?.to_stored())
                };
                let mut ready = mocapdb::ingest::prepare_imported(
                    &index,
                    &imp.take,
                    &p.display().to_string(),
                    Some(&imp.info),
                )
                .with_context(|| format!("{}", p.display()))?;
                if let Some(stored) = stored {
                    ready.keep_stored_original(stored);
                }
                Ok(ready)
            })
            .collect::<Result<Vec<_>>>()?;
        for p in prepared {
            let stored = mocapdb::ingest::commit(&index, p, true)?;
            let (name, id, n, symbols) = (
                stored.name,
                stored.id,
                stored.frames as usize,
                stored.signature_length,
            );
            frames += n;
            if !args.json {
                println!("indexed {name} as take {id}: {n} frames, {symbols} symbols");
            }
            done.push(serde_json::json!({"name": name, "id": id, "frames": n, "symbols": symbols}));
        }
    }
    let stats = index.store().stats()?;
    if args.json {
        let v = serde_json::json!({
            "indexed": done,
            "frames": frames,
            "seconds": start.elapsed().as_secs_f64(),
            "store": stats,
            "config": format!("{:?}", index.config),
            "model_fingerprint": index.store().fingerprint()?,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "{} takes, {frames} frames indexed in {:.2} s; the index holds {} takes, {} postings, {:.1} MB on disk ({:.1} MB of originals)",
            done.len(),
            start.elapsed().as_secs_f64(),
            stats.takes,
            stats.postings,
            stats.disk_bytes as f64 / 1e6,
            stats.original_bytes as f64 / 1e6
        );
    }
    Ok(())
}

pub fn search(args: SearchArgs) -> Result<()> {
    let store = Store::open(&args.db, false)?;
    let index = Index::open(store).with_context(|| format!("index {}", args.db.display()))?;
    let opts = args.import.options(Some(&index.model))?;
    let take = mocapdb::import::load(&args.query, &opts)?.take;
    let range = match (args.from, args.to) {
        (None, None) => None,
        (f, t) => Some(f.unwrap_or(0)..t.unwrap_or(take.frames())),
    };
    let cost = match args.cost.as_str() {
        "unit" => Cost::Unit,
        "unit-then-means" => Cost::UnitThenMeans {
            scale_mm: args.cost_scale_mm,
        },
        "means" => Cost::Means {
            scale_mm: args.cost_scale_mm,
        },
        c => bail!("--cost {c:?}: expected unit, unit-then-means or means"),
    };
    let ids_of = |names: &[String]| -> Result<Vec<u32>> {
        let mut v = names
            .iter()
            .map(|n| {
                index
                    .store()
                    .take_id(n)?
                    .with_context(|| format!("no take named {n:?} in the index"))
            })
            .collect::<Result<Vec<_>>>()?;
        v.sort_unstable();
        Ok(v)
    };
    let params = SearchParams {
        k: args.k,
        max_distance: args.max_distance,
        level: args.level,
        widen: !args.no_widen,
        per_take: args.per_take,
        cost,
        durations: !args.no_durations,
        exclude: ids_of(&args.exclude)?,
        only: if args.only.is_empty() {
            None
        } else {
            Some(ids_of(&args.only)?)
        },
        refine: args.refine.params()?,
        full_scan_max_symbols: None,
    };
    let t0 = Instant::now();
    let query = index.query_of_take(&take, range.clone())?;
    if params.refine.is_some() && query.features.len() > refine::MAX_QUERY_ROWS {
        bail!(
            "the query is {} feature rows long; refinement takes at most {} (use --from/--to or --no-refine)",
            query.features.len(),
            refine::MAX_QUERY_ROWS
        );
    }
    if params.refine.is_some() {
        index.preload()?;
    }
    let sigs = index.signatures(&query.leaves);
    let result = index.search_with(&sigs, Some(&query.features), &params)?;
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    if args.json {
        let v = serde_json::json!({
            "query": args.query.display().to_string(),
            "frames": range.map_or(0..take.frames(), |r| r),
            "hits": result.hits,
            "stats": result.stats,
            "milliseconds": ms,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "query {} ({} symbols); rounds {:?}; {:.2} ms",
            args.query.display(),
            result.stats.query_symbols,
            result.stats.rounds,
            ms
        );
        if result.hits.is_empty() {
            println!("no match");
        }
        for (i, h) in result.hits.iter().enumerate() {
            println!(
                "{:>2}. {:<24} frames {:>6}..{:<6} distance {:>3}  cost {:>6.2}  ({}){}{}",
                i + 1,
                h.name,
                h.frames.start,
                h.frames.end,
                h.distance,
                h.cost,
                h.level,
                h.dtw_cost
                    .map_or(String::new(), |c| format!("  DTW {c:.1} mm/row")),
                h.alignment
                    .as_ref()
                    .map_or(String::new(), |a| format!("  speed {:.2}x", a.speed_ratio))
            );
        }
    }
    Ok(())
}

pub fn bench_search(args: BenchSearchArgs) -> Result<()> {
    use bench::{BandaiLabel, LabelledTake, Source};
    use std::collections::HashMap;
    use std::path::Path;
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
    .expect("refinement on");
    if !(args.feature_fps.is_finite() && args.feature_fps > 0.0) {
        bail!("--feature-fps must be above 0");
    }
    let imported = mocapdb::import::load_all(&files, &opts)?;
    let classes = match &args.manifest {
        Some(p) => Some(bench::manifest_classes(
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
                bench::bandai_label_names(&read(&cf)?),
                bench::bandai_label_names(&read(&sf)?),
            );
            label_files.insert(dir.clone(), names);
        }
        let (contents, styles) = &label_files[&dir];
        let text = std::fs::read_to_string(&json)
            .with_context(|| format!("reading {}", json.display()))?;
        let label = bench::bandai_label(&text, contents, styles)
            .with_context(|| format!("{}", json.display()))?;
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        if let Some(named) = bench::bandai_name_label(stem) {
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
                bench::Rate::parse(r).with_context(|| {
                    format!("--cross-rates: {r:?} is not lowest, native or a number of fps")
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let contents = match args.query_contents.trim() {
            "all" | "" => Vec::new(),
            c => c.split(',').map(|s| s.trim().to_string()).collect(),
        };
        let ccfg = bench::CrossConfig {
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
    let result = (|| -> Result<(Option<BenchReport>, Option<bench::CrossResult>)> {
        let report = if args.cross_only {
            None
        } else {
            let model_bytes = match &args.model {
                Some(p) => {
                    std::fs::read(p).with_context(|| format!("reading model {}", p.display()))?
                }
                None => {
                    eprintln!("training a model on the {} input takes", takes.len());
                    bench::train_model(&takes)?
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
                refine: refine_params.clone(),
                feature_fps: args.feature_fps,
                ..Default::default()
            };
            Some(bench::run(
                &model_bytes,
                &takes,
                classes.as_ref(),
                &cfg,
                &progress,
            )?)
        };
        let cross = match &cross {
            Some((queries, ccfg)) => Some(bench::cross_source(&inputs, queries, ccfg, &progress)?),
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
    if args.json {
        println!("{json}");
        return Ok(());
    }
    if let Some(r) = &report {
        print_report(r);
    }
    let (runs, pooled) = match &cross {
        Some(c) => (&c.runs[..], &c.pooled[..]),
        None => (&[][..], &[][..]),
    };
    for c in runs {
        println!(
            "cross-source class retrieval, {}; query styles {:?}, labels {}:",
            c.rate,
            c.query_styles,
            if c.query_contents.is_empty() {
                "all".to_string()
            } else {
                c.query_contents.join(",")
            }
        );
        let sources: Vec<String> = c
            .database_by_source
            .iter()
            .map(|s| {
                format!(
                    "{} {} takes/{} frames (read at {:?} fps)",
                    s.source, s.takes, s.frames, s.fps
                )
            })
            .collect();
        println!(
            "  database {} takes, {} frames: {}; {} unlabelled; {} input takes held out; {} takes resampled",
            c.database_takes,
            c.database_frames,
            sources.join(", "),
            c.unlabelled_takes,
            c.held_out_takes,
            c.resampled_takes
        );
        println!(
            "  model on the database takes: {} leaves, principal {}; trained in {:.1} s, indexed in {:.1} s; {} queries, {} frames",
            c.leaves,
            c.principal_markers.join(" "),
            c.train_seconds,
            c.build_seconds,
            c.queries,
            c.query_frames
        );
        if let Some(o) = c.source_offset_mm {
            let per: Vec<String> = c
                .source_offset_by_marker_mm
                .iter()
                .map(|(m, d)| format!("{m} {d:.0}"))
                .collect();
            println!(
                "  CMU and Bandai mean poses {o:.0} mm apart (RMS over principal markers; {}); leaves used: CMU {}, Bandai {}, both {}; query frames in leaves CMU frames use {:.1}%, Bandai {:.1}%",
                per.join(", "),
                c.leaves_used_cmu,
                c.leaves_used_bandai,
                c.leaves_shared,
                100.0 * c.query_frames_in_cmu_leaves,
                100.0 * c.query_frames_in_bandai_leaves
            );
        }
        for m in [&c.ours, &c.dtw, &c.refined] {
            println!(
                "  {:<58} precision@5 {:.3} (of the hits returned {:.3})  hits CMU {:.2} / Bandai {:.2} of 5 (relevant {:.2} / {:.2})  {:.2}/{:.2} ms, with preparation {:.2}/{:.2} ms (median/p99){}",
                m.method,
                m.precision_at_5,
                m.precision_of_returned,
                m.cmu_hits,
                m.bandai_hits,
                m.relevant_cmu_hits,
                m.relevant_bandai_hits,
                m.latency.median_ms,
                m.latency.p99_ms,
                m.total_latency.median_ms,
                m.total_latency.p99_ms,
                if let Some(r) = m.candidate_recall {
                    format!("; candidates hold {:.3} of DTW's top 5", r)
                } else {
                    String::new()
                } + &if m.short_answers > 0 {
                    format!("; {} queries with fewer than 5 hits", m.short_answers)
                } else {
                    String::new()
                }
            );
        }
        for l in &c.per_label {
            println!(
                "    {:<16} {:>3} queries  precision@5 {:.3} (DTW {:.3}, refined {:.3}, chance {:.3}; database CMU {:.0} + Bandai {:.0})  CMU hits {:.2} (DTW {:.2}) of 5",
                l.label,
                l.queries,
                l.precision_at_5,
                l.dtw_precision_at_5,
                l.refined_precision_at_5,
                l.chance,
                l.database_cmu,
                l.database_bandai,
                l.cmu_hits,
                l.dtw_cmu_hits
            );
        }
        let show = |hits: &[bench::CrossHit]| {
            hits.iter()
                .map(|h| {
                    format!(
                        "{}{} {}",
                        if h.relevant { "+" } else { "-" },
                        h.name,
                        h.label.as_deref().unwrap_or("?")
                    )
                })
                .collect::<Vec<_>>()
                .join(", ")
        };
        for q in c.per_query.iter().filter(|_| !args.each_style) {
            let rank = |r: Option<usize>| r.map_or("-".to_string(), |r| r.to_string());
            println!(
                "    {} ({}, {} frames): first CMU take at rank {} of our first {} hits, {} of DTW's (first CMU {}: {}); DTW cost best {:.0}, best CMU {}",
                q.name,
                q.label,
                q.frames,
                rank(q.ours_first_cmu),
                bench::CROSS_DEPTH,
                rank(q.dtw_first_cmu),
                q.label,
                rank(q.dtw_first_relevant_cmu),
                q.dtw_best_cost,
                q.dtw_best_cmu_cost.map_or("-".to_string(), |c| format!("{c:.0}"))
            );
            println!("      ours: {}", show(&q.ours));
            println!("      DTW:  {}", show(&q.dtw));
            println!("      refined: {}", show(&q.refined));
        }
    }
    for p in pooled {
        println!(
            "cross-source class retrieval pooled over {} held-out styles ({} runs, one model and index each), {}: {} queries; CMU and Bandai mean poses {} apart, {:.1}% of query frames in leaves CMU frames use",
            p.styles.len(),
            p.per_style.len(),
            p.rate,
            p.queries,
            p.source_offset_mm.map_or("-".to_string(), |o| format!("{o:.0} mm")),
            100.0 * p.query_frames_in_cmu_leaves
        );
        for m in [&p.ours, &p.dtw, &p.refined] {
            println!(
                "  {:<58} precision@5 {:.3} (of the hits returned {:.3})  hits CMU {:.2} / Bandai {:.2} of 5 (relevant {:.2} / {:.2})  {:.2}/{:.2} ms, with preparation {:.2}/{:.2} ms (median/p99); {} queries with fewer than 5 hits{}",
                m.method,
                m.precision_at_5,
                m.precision_of_returned,
                m.cmu_hits,
                m.bandai_hits,
                m.relevant_cmu_hits,
                m.relevant_bandai_hits,
                m.latency.median_ms,
                m.latency.p99_ms,
                m.total_latency.median_ms,
                m.total_latency.p99_ms,
                m.short_answers,
                m.candidate_recall
                    .map_or(String::new(), |r| format!("; candidates hold {r:.3} of DTW's top 5"))
            );
        }
        for l in &p.per_label {
            println!(
                "    {:<16} {:>3} queries  precision@5 {:.3} (DTW {:.3}, refined {:.3}, chance {:.3}; database CMU {:.0} + Bandai {:.1})  CMU hits {:.2} (DTW {:.2}) of 5",
                l.label,
                l.queries,
                l.precision_at_5,
                l.dtw_precision_at_5,
                l.refined_precision_at_5,
                l.chance,
                l.database_cmu,
                l.database_bandai,
                l.cmu_hits,
                l.dtw_cmu_hits
            );
        }
        let styles: Vec<String> = p
            .per_style
            .iter()
            .map(|(s, n, o, d, r)| format!("{s} {n}: {o:.2}/{d:.2}/{r:.2}"))
            .collect();
        println!(
            "    per style (queries: index/DTW/refined precision@5): {}",
            styles.join(", ")
        );
    }
    Ok(())
}

fn quality_line(q: &Quality) -> String {
    format!(
        "{:<46} recall@1 {:.3}  recall@5 {:.3}  top-1 IoU {:.2} (overlaps {:.2})  search {:.2}/{:.2} ms, with classification {:.2}/{:.2} ms (median/p99), {:.1} symbols",
        q.method,
        q.recall_at_1,
        q.recall_at_5,
        q.mean_iou_top1,
        q.top1_overlaps,
        q.latency.median_ms,
        q.latency.p99_ms,
        q.total_latency.median_ms,
        q.total_latency.p99_ms,
        q.mean_query_symbols
    )
}

fn refine_line(r: &bench::RefineSummary) -> String {
    format!(
        "refine: filter {:.2}/{:.2} ms, refine {:.2}/{:.2} ms (median/p99); {:.1} candidates, {:.1} regions, {:.1} aligned, {:.1}% pruned by the envelope bound, {:.1}% abandoned early, {:.1}% of the DP cells; {:.0} query rows{}{}",
        r.filter.median_ms,
        r.filter.p99_ms,
        r.refine.median_ms,
        r.refine.p99_ms,
        r.mean_candidates,
        r.mean_regions,
        r.mean_aligned,
        100.0 * r.pruned_by_bound,
        100.0 * r.abandoned,
        100.0 * r.cells_fraction,
        r.mean_query_rows,
        r.candidate_recall
            .map_or(String::new(), |c| format!("; candidates hold {c:.3} of DTW's top 5")),
        if r.budget_exhausted > 0 {
            format!("; budget ran out on {} queries", r.budget_exhausted)
        } else {
            String::new()
        }
    )
}

fn print_report(r: &BenchReport) {
    println!(
        "{} takes, {} frames, model with {} leaves; indexed in {:.2} s: {} postings, {:.1} MB on disk",
        r.takes,
        r.frames,
        r.leaves,
        r.build_seconds,
        r.store.postings,
        r.store.disk_bytes as f64 / 1e6
    );
    println!(
        "planted queries ({}):",
        r.planted.first().map_or(0, |q| q.queries)
    );
    for q in &r.planted {
        println!("  {}", quality_line(q));
        if let Some(rs) = &q.refine {
            println!("    {}", refine_line(rs));
        }
    }
    if let Some(q) = r.planted.first() {
        for m in &q.misses {
            println!("    miss: {m}");
        }
    }
    if let Some(d) = &r.dtw {
        println!(
            "  {:<46} recall@1 {:.3}  recall@5 {:.3}  top-1 IoU {:.2}  {:.1}/{:.1} ms (median/p99) over {} queries; index is {:.0}x faster (median)",
            d.method,
            d.recall_at_1,
            d.recall_at_5,
            d.mean_iou_top1,
            d.latency.median_ms,
            d.latency.p99_ms,
            d.queries,
            r.speedup_median
        );
    }
    if !r.variants.is_empty() {
        println!("signature rules (finest level only):");
        for v in &r.variants {
            println!(
                "  {:<38} {:>6.1} symbols/1000 frames  recall@1 {:.3}  recall@5 {:.3}  IoU {:.2}  query {:.1} symbols",
                v.name,
                v.symbols_per_1000_frames,
                v.quality.recall_at_1,
                v.quality.recall_at_5,
                v.quality.mean_iou_top1,
                v.quality.mean_query_symbols
            );
        }
    }
    if let Some(c) = &r.class {
        println!(
            "class retrieval: {} takes indexed, {} queries from {} other takes: precision@5 {:.3} (DTW {:.3}); {:.2} ms vs DTW {:.1} ms median",
            c.indexed_takes,
            c.queries,
            c.query_takes,
            c.precision_at_5,
            c.dtw_precision_at_5,
            c.latency.median_ms,
            c.dtw_latency.median_ms
        );
        for ((name, n, p), (_, _, dp)) in c.per_class.iter().zip(&c.dtw_per_class) {
            println!("  {name:<6} {n:>3} queries  precision@5 {p:.3} (DTW {dp:.3})");
        }
        for m in &c.refined {
            let per: Vec<String> = m
                .per_class
                .iter()
                .map(|(n, _, p)| format!("{n} {p:.3}"))
                .collect();
            println!(
                "  {:<40} precision@5 {:.3} ({})  {:.2}/{:.2} ms, with preparation {:.2}/{:.2} ms (median/p99)",
                m.method,
                m.precision_at_5,
                per.join(", "),
                m.latency.median_ms,
                m.latency.p99_ms,
                m.total_latency.median_ms,
                m.total_latency.p99_ms
            );
            println!("    {}", refine_line(&m.summary));
        }
    }
    if let Some(s) = &r.scale {
        println!(
            "scale: {} frames in {} takes, indexed in {:.1} s: {} postings, {:.1} MB on disk",
            s.frames,
            s.takes,
            s.build_seconds,
            s.store.postings,
            s.store.disk_bytes as f64 / 1e6
        );
        println!("  {}", quality_line(&s.quality));
        for m in &s.quality.slowest {
            println!("    slow: {m}");
        }
        if let Some(q) = &s.refined {
            println!("  {}", quality_line(q));
            if let Some(rs) = &q.refine {
                println!("    {}", refine_line(rs));
            }
            for m in &q.slowest {
                println!("    slow: {m}");
            }
        }
        println!(
            "  feature trajectories in memory: {} takes, {:.1} MB",
            s.feature_memory.0,
            s.feature_memory.1 as f64 / 1e6
        );
        println!("  {}", quality_line(&s.sled_quality));
        println!(
            "  recall@1 counting augmented copies of the source: {:.3}",
            s.family_recall_at_1
        );
        println!(
            "  DTW over all {} frames: {:.0} ms median over {} queries: the index is {:.0}x faster",
            s.frames, s.dtw_latency.median_ms, s.dtw_queries, s.speedup_median
        );
    }
}
