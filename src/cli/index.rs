//! `mocapdb index`, `mocapdb search` and `mocapdb bench-search`: the motion index (§5.3).

use anyhow::{bail, Context, Result};
use mocapdb::formats;

use mocapdb::search::refine::{self, RefineParams};
use mocapdb::search::{Cost, Index, SearchParams};
use mocapdb::signature::{Level, SignatureParams};
use mocapdb::store::{IndexConfig, Store};
use std::io::Write;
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
    /// How hits are ranked.
    #[arg(long, value_enum, default_value_t = CostArg::UnitThenMeans)]
    pub cost: CostArg,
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
    /// Also search the query's mirror image (left and right swapped); hits that match it are
    /// marked `mirrored`. Refined searches only.
    #[arg(long)]
    pub mirror: bool,
    /// Compare only these parts of the body, comma-separated (arms, legs, left_arm, right_arm,
    /// left_leg, right_leg, torso, head). Refined searches only.
    #[arg(long, value_delimiter = ',')]
    pub parts: Vec<String>,
}

/// `--cost`: how `mocapdb search` ranks hits (the scale is `--cost-scale-mm`).
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum CostArg {
    /// Unit edit distance.
    Unit,
    /// Unit edit distance, ties broken by the weighted distance.
    UnitThenMeans,
    /// The weighted distance (substitution cost from the distance of leaf means).
    Means,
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
    /// What a warping step of the alignment (the query or the region held while the other
    /// advances) costs, in multiples of its distance; 1: plain DTW.
    #[arg(long, default_value_t = RefineParams::default().warp)]
    pub warp_weight: f32,
    /// Charge a candidate take shorter than the query the full warp weight (by default it is
    /// charged in proportion to the share of the query it can cover).
    #[arg(long)]
    pub no_fit_short: bool,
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
        if !(self.warp_weight.is_finite() && (1.0..=refine::MAX_WARP).contains(&self.warp_weight)) {
            bail!("--warp-weight must be between 1 and {}", refine::MAX_WARP);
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
            warp: self.warp_weight,
            fit_short: !self.no_fit_short,
            ..Default::default()
        }))
    }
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
    let mut stdout = std::io::stdout().lock();
    let start = Instant::now();
    let config = index_config(&args)?;
    let store = Store::open(&args.db, true)
        .with_context(|| format!("opening index {}", args.db.display()))?;
    let index = match &args.model {
        Some(path) => {
            let model_bytes =
                std::fs::read(path).with_context(|| format!("reading model {}", path.display()))?;
            Index::bind(store, &model_bytes, config.as_ref())
                .map_err(|e| {
                    use mocapdb::{search::SearchError::Store, store::StoreError as E};
                    let hint = match &e {
                        Store(E::ModelMismatch { .. }) => "; index into a new --db, use the same model, or leave the model out (no --model) to use the one it serves",
                        Store(E::ConfigMismatch { .. }) => "; index into a new --db to change it",
                        _ => "",
                    };
                    anyhow::anyhow!("{e}{hint}")
                })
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
    // Classified in parallel, in chunks; each take written (atomically, flushed) in order.
    let bulk = mocapdb::ingest::Bulk {
        import: &opts,
        keep_originals: !args.no_originals,
        skip_stored_names: false,
        flush_each: true,
    };
    mocapdb::ingest::ingest_files(&index, &files, &bulk, |stored| -> Result<()> {
        let (name, id, n, symbols) = (
            &stored.name,
            stored.id,
            stored.frames as usize,
            stored.signature_length,
        );
        frames += n;
        if !args.json {
            writeln!(
                stdout,
                "indexed {name} as take {id}: {n} frames, {symbols} symbols"
            )?;
        }
        done.push(serde_json::json!({"name": name, "id": id, "frames": n, "symbols": symbols}));
        Ok(())
    })?;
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
        writeln!(stdout, "{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        writeln!(stdout,
            "{} takes, {frames} frames indexed in {:.2} s; the index holds {} takes, {} postings, {:.1} MB on disk ({:.1} MB of originals)",
            done.len(),
            start.elapsed().as_secs_f64(),
            stats.takes,
            stats.postings,
            stats.disk_bytes as f64 / 1e6,
            stats.original_bytes as f64 / 1e6
        )?;
    }
    Ok(())
}

/// `--parts` into the refined search's parameters; `--mirror` and `--parts` need refinement.
fn with_parts(index: &Index, params: &mut SearchParams, args: &SearchArgs) -> Result<()> {
    match params.refine.as_mut() {
        Some(rp) => {
            rp.parts = index.parts_of(&args.parts)?;
            rp.align |= !rp.parts.is_empty();
        }
        None if args.mirror || !args.parts.is_empty() => {
            bail!("--mirror and --parts apply to refined searches only (drop --no-refine)")
        }
        None => {}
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
    let cost = match args.cost {
        CostArg::Unit => Cost::Unit,
        CostArg::UnitThenMeans => Cost::UnitThenMeans {
            scale_mm: args.cost_scale_mm,
        },
        CostArg::Means => Cost::Means {
            scale_mm: args.cost_scale_mm,
        },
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
    let mut params = params;
    with_parts(&index, &mut params, &args)?;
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
    let result = if args.mirror {
        let m = index.mirrored_query(&take, range.clone())?;
        let msigs = index.signatures(&m.leaves);
        index.search_mirrored((&sigs, &query.features), (&msigs, &m.features), &params)?
    } else {
        index.search_with(&sigs, Some(&query.features), &params)?
    };
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    let mut stdout = std::io::stdout().lock();
    if args.json {
        let v = serde_json::json!({
            "query": args.query.display().to_string(),
            "frames": range.map_or(0..take.frames(), |r| r),
            "hits": result.hits,
            "stats": result.stats,
            "milliseconds": ms,
        });
        writeln!(stdout, "{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        writeln!(
            stdout,
            "query {} ({} symbols); rounds {:?}; {:.2} ms",
            args.query.display(),
            result.stats.query_symbols,
            result.stats.rounds,
            ms
        )?;
        if result.hits.is_empty() {
            writeln!(stdout, "no match")?;
        }
        for (i, h) in result.hits.iter().enumerate() {
            writeln!(
                stdout,
                "{:>2}. {:<24} frames {:>6}..{:<6} distance {:>3}  cost {:>6.2}  ({}){}{}{}{}",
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
                    .map_or(String::new(), |a| format!("  speed {:.2}x", a.speed_ratio)),
                if h.mirrored { "  mirrored" } else { "" },
                h.parts
                    .iter()
                    .map(|(p, c)| format!("  {p} {c:.1} mm"))
                    .collect::<String>()
            )?;
        }
    }
    Ok(())
}
