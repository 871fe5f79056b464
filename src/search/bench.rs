//! `mocapdb bench-search`: retrieval quality and latency of the index on real takes, beside a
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

use super::dtw;
use super::refine::{RefineParams, RefineStats};
use super::{Cost, Index, SearchParams, SearchResult};
use crate::augment;
use crate::model::{self, artifact, NoProgress, TrainConfig, TrainingSet};
use crate::signature::{Level, SignatureParams};
use crate::store::{IndexConfig, Store, StoreStats, TakeId};
use crate::take::Take;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::HashMap;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, Clone)]
pub struct BenchConfig {
    pub queries: usize,
    /// Query window length before resampling, in frames.
    pub min_len: usize,
    pub max_len: usize,
    pub noise_mm: f32,
    pub seed: u64,
    pub k: usize,
    /// Planted queries the DTW baseline answers too (it is slow): the first this many.
    pub dtw_queries: usize,
    pub variants: bool,
    /// Windows per held-out take for class retrieval, and their length.
    pub class_windows: usize,
    pub class_len: usize,
    /// Frames to augment the takes to for the scale test (0: skip).
    pub scale_frames: usize,
    pub scale_dtw_queries: usize,
    pub config: IndexConfig,
    /// Refinement (the refined rows of each part), and the feature rows per second.
    pub refine: RefineParams,
    pub feature_fps: f64,
    /// Candidate counts the class retrieval also tries refinement with.
    pub candidate_sweep: Vec<usize>,
    /// Folder for the benchmark's stores.
    pub workdir: PathBuf,
}

impl Default for BenchConfig {
    fn default() -> Self {
        BenchConfig {
            queries: 200,
            min_len: 180,
            max_len: 360,
            noise_mm: 2.0,
            seed: 7,
            k: 5,
            dtw_queries: 200,
            variants: true,
            class_windows: 3,
            class_len: 240,
            scale_frames: 0,
            scale_dtw_queries: 3,
            config: IndexConfig::default(),
            refine: RefineParams::default(),
            feature_fps: super::refine::FEATURE_FPS,
            candidate_sweep: vec![16, 32, 128],
            workdir: std::env::temp_dir(),
        }
    }
}

/// What refinement cost and did over a set of queries.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RefineSummary {
    pub params: Option<RefineParams>,
    /// The index's candidate search, and the refine step, per query (ms).
    pub filter: Latency,
    pub refine: Latency,
    pub mean_candidates: f64,
    pub mean_regions: f64,
    pub mean_aligned: f64,
    /// Fractions of the regions never aligned (envelope bound) and stopped early.
    pub pruned_by_bound: f64,
    pub abandoned: f64,
    /// DP cells computed over the cells of aligning every region in full.
    pub cells_fraction: f64,
    pub mean_query_rows: f64,
    pub budget_exhausted: usize,
    /// Mean fraction of the brute-force DTW's top-5 takes among the candidates' takes (when
    /// DTW ran on the same queries).
    pub candidate_recall: Option<f64>,
}

impl RefineSummary {
    fn of(params: &RefineParams, stats: &[RefineStats], filter_ms: Vec<f64>) -> RefineSummary {
        let n = stats.len().max(1) as f64;
        let sum = |f: &dyn Fn(&RefineStats) -> f64| stats.iter().map(f).sum::<f64>();
        let regions = sum(&|s| s.regions as f64).max(1.0);
        RefineSummary {
            params: Some(params.clone()),
            filter: Latency::of(filter_ms),
            refine: Latency::of(stats.iter().map(|s| s.ms).collect()),
            mean_candidates: sum(&|s| s.candidates as f64) / n,
            mean_regions: sum(&|s| s.regions as f64) / n,
            mean_aligned: sum(&|s| s.aligned as f64) / n,
            pruned_by_bound: sum(&|s| s.pruned_by_bound as f64) / regions,
            abandoned: sum(&|s| s.abandoned as f64) / regions,
            cells_fraction: sum(&|s| s.cells as f64) / sum(&|s| s.cells_full as f64).max(1.0),
            mean_query_rows: sum(&|s| s.query_rows as f64) / n,
            budget_exhausted: stats.iter().filter(|s| s.budget_exhausted).count(),
            candidate_recall: None,
        }
    }
}

/// Fraction of `truth` (DTW's top takes) among `candidates` (sorted).
fn recall_of<T: Ord>(truth: &[T], candidates: &[T]) -> f64 {
    if truth.is_empty() {
        return 1.0;
    }
    truth
        .iter()
        .filter(|t| candidates.binary_search(t).is_ok())
        .count() as f64
        / truth.len() as f64
}

/// A search of `take` by `index` under `params` (refined when they say so): the result, the
/// time of the search alone and with the query's preparation (ms).
pub fn timed_search(
    index: &Index,
    take: &Take,
    params: &SearchParams,
) -> anyhow::Result<(SearchResult, f64, f64)> {
    let t0 = Instant::now();
    if params.refine.is_none() {
        let leaves = index.leaves_of_take(take, None)?;
        let sigs = index.signatures(&leaves);
        let t1 = Instant::now();
        let res = index.search_signatures(&sigs, params)?;
        return Ok((res, ms(t1), ms(t0)));
    }
    let q = index.query_of_take(take, None)?;
    let sigs = index.signatures(&q.leaves);
    let t1 = Instant::now();
    let res = index.search_with(&sigs, Some(&q.features), params)?;
    Ok((res, ms(t1), ms(t0)))
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct Latency {
    pub median_ms: f64,
    pub p99_ms: f64,
    pub mean_ms: f64,
    pub max_ms: f64,
}

impl Latency {
    pub fn of(mut ms: Vec<f64>) -> Latency {
        if ms.is_empty() {
            return Latency::default();
        }
        ms.sort_by(f64::total_cmp);
        let at = |p: f64| ms[((ms.len() as f64 - 1.0) * p).round() as usize];
        Latency {
            median_ms: at(0.5),
            p99_ms: at(0.99),
            mean_ms: ms.iter().sum::<f64>() / ms.len() as f64,
            max_ms: *ms.last().expect("non-empty"),
        }
    }
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct Quality {
    pub method: String,
    pub queries: usize,
    pub recall_at_1: f64,
    pub recall_at_5: f64,
    /// Mean IoU of the top hit's frames with the source frames (0 when it is another take).
    pub mean_iou_top1: f64,
    /// Fraction of queries whose top hit is in the source take and overlaps the source frames.
    pub top1_overlaps: f64,
    /// Queries with no hit at all.
    pub no_hit: usize,
    /// Search time (signature in, hits out).
    pub latency: Latency,
    /// Query time including classifying the query's frames.
    pub total_latency: Latency,
    /// Mean symbols of the query signatures (finest level).
    pub mean_query_symbols: f64,
    /// Some queries whose top hit is not the source: source, speed, top hits.
    pub misses: Vec<String>,
    /// The slowest queries: time, rounds `(level, e)`, regions, symbols verified.
    pub slowest: Vec<String>,
    /// When the search was refined: what the refine step cost.
    pub refine: Option<RefineSummary>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Variant {
    pub name: String,
    pub params: SignatureParams,
    /// Signature symbols per 1000 frames of the indexed takes (finest level).
    pub symbols_per_1000_frames: f64,
    pub quality: Quality,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct ClassReport {
    pub indexed_takes: usize,
    pub query_takes: usize,
    pub queries: usize,
    /// The index refined ([`BenchConfig::refine`]), then the candidate sweep, then the default
    /// without lower bounds.
    pub refined: Vec<ClassRefined>,
    pub precision_at_5: f64,
    pub per_class: Vec<(String, usize, f64)>,
    pub dtw_precision_at_5: f64,
    pub dtw_per_class: Vec<(String, usize, f64)>,
    pub latency: Latency,
    pub dtw_latency: Latency,
}

/// Class retrieval by one refined configuration.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ClassRefined {
    pub method: String,
    pub precision_at_5: f64,
    pub per_class: Vec<(String, usize, f64)>,
    pub latency: Latency,
    pub total_latency: Latency,
    pub summary: RefineSummary,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct ScaleReport {
    pub frames: usize,
    pub takes: usize,
    pub build_seconds: f64,
    pub store: StoreStats,
    pub quality: Quality,
    /// The same queries refined ([`BenchConfig::refine`]).
    pub refined: Option<Quality>,
    /// Feature trajectories in memory: takes, bytes.
    pub feature_memory: (usize, usize),
    /// The same queries before [`Index::preload`]: postings read from sled each query.
    pub sled_quality: Quality,
    /// Recall@1 counting any augmented copy of the source take as the source.
    pub family_recall_at_1: f64,
    pub dtw_queries: usize,
    pub dtw_latency: Latency,
    pub speedup_median: f64,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct BenchReport {
    pub takes: usize,
    pub frames: usize,
    pub leaves: usize,
    pub config: String,
    pub build_seconds: f64,
    pub store: StoreStats,
    pub planted: Vec<Quality>,
    pub variants: Vec<Variant>,
    pub dtw: Option<Quality>,
    pub speedup_median: f64,
    pub class: Option<ClassReport>,
    pub scale: Option<ScaleReport>,
    /// Cross-source class retrieval, one report per frame-rate mode (filled by the caller of
    /// [`cross_source`]; [`run`] leaves it empty).
    pub cross_source: Option<CrossResult>,
}

/// A query cut from an indexed take.
pub struct Planted {
    pub source: usize,
    pub range: Range<usize>,
    pub speed: f64,
    pub query: Take,
}

/// Frames `range` of `take`.
pub fn cut(take: &Take, range: Range<usize>) -> Take {
    let p = take.points();
    Take {
        name: format!("{}[{}..{}]", take.name, range.start, range.end),
        fps: take.fps,
        labels: take.labels.clone(),
        positions_mm: take.positions_mm[range.start * p * 3..range.end * p * 3].to_vec(),
        missing: take.missing[range.start * p..range.end * p].to_vec(),
    }
}

/// `n` planted queries from `takes` (a take picked uniformly, then a window in it).
pub fn plant(takes: &[Take], n: usize, cfg: &BenchConfig) -> Vec<Planted> {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let usable: Vec<usize> = (0..takes.len())
        .filter(|&i| takes[i].frames() >= 30)
        .collect();
    if usable.is_empty() {
        return Vec::new();
    }
    (0..n)
        .map(|i| {
            let source = usable[rng.gen_range(0..usable.len())];
            let f = takes[source].frames();
            let lo = cfg.min_len.min(f);
            let hi = cfg.max_len.min(f).max(lo);
            let len = rng.gen_range(lo..=hi);
            let start = rng.gen_range(0..=f - len);
            let speed = (rng.gen_range(0.8f64.ln()..1.25f64.ln())).exp();
            let window = cut(&takes[source], start..start + len);
            let mut query = augment::jitter(
                &augment::time_scale(&window, speed),
                cfg.noise_mm,
                rng.gen(),
            );
            query.name = format!("planted{i}");
            Planted {
                source,
                range: start..start + len,
                speed,
                query,
            }
        })
        .collect()
}

fn iou(a: &Range<u32>, b: &Range<usize>) -> f64 {
    let (b0, b1) = (b.start as u32, b.end as u32);
    let inter = a.end.min(b1).saturating_sub(a.start.max(b0)) as f64;
    let union = (a.end.max(b1) - a.start.min(b0)) as f64;
    if union == 0.0 {
        0.0
    } else {
        inter / union
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Builds a store in `dir` holding `takes`; returns the index (signatures preloaded), its ids
/// in take order and the build time.
pub fn build(
    dir: &Path,
    model_bytes: &[u8],
    config: &IndexConfig,
    takes: &[Take],
) -> anyhow::Result<(Index, Vec<TakeId>, f64)> {
    build_at(dir, model_bytes, config, takes, super::refine::FEATURE_FPS)
}

/// [`build`] with feature trajectories at `feature_fps` rows per second.
pub fn build_at(
    dir: &Path,
    model_bytes: &[u8],
    config: &IndexConfig,
    takes: &[Take],
    feature_fps: f64,
) -> anyhow::Result<(Index, Vec<TakeId>, f64)> {
    let _ = std::fs::remove_dir_all(dir);
    let start = Instant::now();
    let mut index = Index::bind(Store::open(dir, true)?, model_bytes, Some(config))?;
    index.set_feature_fps(feature_fps);
    let prepared: Vec<_> = takes
        .par_iter()
        .map(|t| index.prepare(t, &t.name))
        .collect::<Result<_, _>>()?;
    let mut ids = Vec::with_capacity(takes.len());
    for p in prepared {
        ids.push(index.put_prepared(p, None, false)?);
    }
    index.store().flush()?;
    let secs = start.elapsed().as_secs_f64();
    index.preload()?;
    Ok((index, ids, secs))
}

/// Our answers to planted queries: quality and latency.
pub fn evaluate(
    index: &Index,
    ids: &[TakeId],
    planted: &[Planted],
    params: &SearchParams,
    method: &str,
    family: Option<&dyn Fn(TakeId, usize) -> bool>,
) -> anyhow::Result<(Quality, f64)> {
    let mut q = Quality {
        method: method.to_string(),
        queries: planted.len(),
        ..Default::default()
    };
    let (mut lat, mut total) = (Vec::new(), Vec::new());
    let mut family_hits = 0usize;
    let mut slow: Vec<(f64, String)> = Vec::new();
    let mut symbols = 0usize;
    let (mut rstats, mut fms) = (Vec::new(), Vec::new());
    for p in planted {
        let (res, search_ms, total_ms) = timed_search(index, &p.query, params)?;
        lat.push(search_ms);
        if let Some(r) = &res.stats.refine {
            rstats.push(r.clone());
            fms.push(res.stats.filter_ms.unwrap_or(0.0));
        }
        slow.push((
            search_ms,
            format!(
                "{:.2} ms: {} symbols, rounds {:?}, {} postings, {} regions, {} symbols verified{}{}",
                search_ms,
                res.stats.query_symbols,
                res.stats.rounds,
                res.stats.postings,
                res.stats.regions,
                res.stats.verified_symbols,
                if res.stats.full_scan {
                    ", full scan"
                } else {
                    ""
                },
                res.stats.refine.as_ref().map_or(String::new(), |r| format!(
                    "; refine {:.2} ms, {} regions, {} aligned, {} pruned",
                    r.ms, r.regions, r.aligned, r.pruned_by_bound
                ))
            ),
        ));
        total.push(total_ms);
        symbols += res.stats.query_symbols;
        let src = ids[p.source];
        if res.hits.is_empty() {
            q.no_hit += 1;
        }
        if let Some(h) = res.hits.first() {
            if h.take == src {
                q.recall_at_1 += 1.0;
                let o = iou(&h.frames, &p.range);
                q.mean_iou_top1 += o;
                q.top1_overlaps += f64::from(o > 0.0);
            }
            if let Some(f) = family {
                family_hits += usize::from(f(h.take, p.source));
            }
        }
        if res.hits.iter().take(5).any(|h| h.take == src) {
            q.recall_at_5 += 1.0;
        }
        if res.hits.first().map(|h| h.take) != Some(src) && q.misses.len() < 12 {
            let top: Vec<String> = res
                .hits
                .iter()
                .take(3)
                .map(|h| format!("{} {:?} d={} c={:.2}", h.name, h.frames, h.distance, h.cost))
                .collect();
            q.misses.push(format!(
                "source {} {:?} at {:.2}x ({} symbols): {}",
                index.name(src)?,
                p.range,
                p.speed,
                res.stats.query_symbols,
                top.join("; ")
            ));
        }
    }
    let n = planted.len().max(1) as f64;
    q.recall_at_1 /= n;
    q.recall_at_5 /= n;
    q.mean_iou_top1 /= n;
    q.top1_overlaps /= n;
    q.mean_query_symbols = symbols as f64 / n;
    slow.sort_by(|a, b| b.0.total_cmp(&a.0));
    q.slowest = slow.into_iter().take(5).map(|s| s.1).collect();
    q.latency = Latency::of(lat);
    q.total_latency = Latency::of(total);
    if let Some(rp) = &params.refine {
        q.refine = Some(RefineSummary::of(rp, &rstats, fms));
    }
    Ok((q, family_hits as f64 / n))
}

/// Principal trajectories of takes under `index`'s model.
fn trajectories(index: &Index, takes: &[Take]) -> anyhow::Result<Vec<Vec<f32>>> {
    takes
        .par_iter()
        .map(|t| {
            let nt = index
                .model
                .normalise_take(&super::pad_to_model(&index.model, t))?;
            Ok(dtw::principal_trajectory(&index.model, &nt))
        })
        .collect()
}

/// The DTW baseline on planted queries.
fn evaluate_dtw(index: &Index, takes: &[Take], planted: &[Planted]) -> anyhow::Result<Quality> {
    let d = index.model.tree.principal_features.len();
    let texts = trajectories(index, takes)?;
    let refs: Vec<&[f32]> = texts.iter().map(|t| t.as_slice()).collect();
    let mut q = Quality {
        method: "subsequence DTW (principal markers)".into(),
        queries: planted.len(),
        ..Default::default()
    };
    let mut lat = Vec::new();
    for p in planted {
        let t0 = Instant::now();
        let qt = trajectories(index, std::slice::from_ref(&p.query))?.remove(0);
        let ranked = dtw::search(&qt, &refs, d);
        lat.push(ms(t0));
        if let Some(&(i, _, s, e)) = ranked.first() {
            if i == p.source {
                q.recall_at_1 += 1.0;
                let o = iou(&(s as u32..e as u32), &p.range);
                q.mean_iou_top1 += o;
                q.top1_overlaps += f64::from(o > 0.0);
            }
        }
        if ranked.iter().take(5).any(|r| r.0 == p.source) {
            q.recall_at_5 += 1.0;
        }
    }
    let n = planted.len().max(1) as f64;
    q.recall_at_1 /= n;
    q.recall_at_5 /= n;
    q.mean_iou_top1 /= n;
    q.top1_overlaps /= n;
    q.latency = Latency::of(lat.clone());
    q.total_latency = Latency::of(lat);
    Ok(q)
}

/// Trains a model on `takes` with the default configuration; the model file's bytes.
pub fn train_model(takes: &[Take]) -> anyhow::Result<Vec<u8>> {
    let labels = model::default_marker_set(takes);
    let set = TrainingSet::build(takes, &labels)?;
    let (m, _) = model::train(&set, &TrainConfig::default(), &NoProgress)?;
    Ok(artifact::to_bytes(&m))
}

/// The class of a CMU trial description: `run` (run, jog), `walk`, or `other`.
pub fn class_of(description: &str) -> &'static str {
    let d = description.to_ascii_lowercase();
    if d.contains("run") || d.contains("jog") {
        "run"
    } else if d.contains("walk") {
        "walk"
    } else {
        "other"
    }
}

/// Trial classes from `shared/data/MANIFEST.md`: rows `| \`cmu/bvh/SS/NAME.bvh\` | ... | NAME (description) | ...`.
pub fn manifest_classes(text: &str) -> HashMap<String, String> {
    let mut out = HashMap::new();
    for line in text.lines() {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        if cells.len() < 4 || !cells[1].starts_with("`cmu/bvh/") {
            continue;
        }
        let path = cells[1].trim_matches('`');
        let Some(stem) = Path::new(path).file_stem().and_then(|s| s.to_str()) else {
            continue;
        };
        let desc = cells[3];
        if let (Some(a), Some(b)) = (desc.find('('), desc.rfind(')')) {
            if a < b {
                out.insert(stem.to_string(), class_of(&desc[a + 1..b]).to_string());
            }
        }
    }
    out
}

/// Of the first five hits, the fraction whose take has class `c`.
fn class_precision(hits: &[super::Hit], class_of_id: &HashMap<TakeId, &str>, c: &str) -> f64 {
    hits.iter()
        .take(5)
        .filter(|h| class_of_id.get(&h.take) == Some(&c))
        .count() as f64
        / 5.0
}

fn class_retrieval(
    takes: &[Take],
    classes: &HashMap<String, String>,
    cfg: &BenchConfig,
) -> anyhow::Result<Option<ClassReport>> {
    let mut by: HashMap<&str, Vec<usize>> = HashMap::new();
    for (i, t) in takes.iter().enumerate() {
        if let Some(c) = classes.get(&t.name) {
            by.entry(c.as_str()).or_default().push(i);
        }
    }
    let (mut indexed, mut held) = (Vec::new(), Vec::new());
    let mut names: Vec<&str> = by.keys().copied().collect();
    names.sort();
    for c in &names {
        let mut v = by[c].clone();
        v.sort_by(|&a, &b| takes[a].name.cmp(&takes[b].name));
        for (k, i) in v.into_iter().enumerate() {
            if k % 2 == 0 {
                indexed.push(i)
            } else {
                held.push(i)
            }
        }
    }
    if indexed.is_empty() || held.is_empty() {
        return Ok(None);
    }
    let index_takes: Vec<Take> = indexed.iter().map(|&i| takes[i].clone()).collect();
    let model_bytes = train_model(&index_takes)?;
    let (index, ids, _) = build_at(
        &cfg.workdir.join("class"),
        &model_bytes,
        &cfg.config,
        &index_takes,
        cfg.feature_fps,
    )?;
    let class_of_id: HashMap<TakeId, &str> = ids
        .iter()
        .zip(&index_takes)
        .map(|(&id, t)| (id, classes[&t.name].as_str()))
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xC1A55);
    let mut queries: Vec<(Take, &str)> = Vec::new();
    for &i in &held {
        let t = &takes[i];
        let len = cfg.class_len.min(t.frames());
        for _ in 0..cfg.class_windows {
            let s = rng.gen_range(0..=t.frames() - len);
            queries.push((cut(t, s..s + len), classes[&t.name].as_str()));
        }
    }
    let params = SearchParams {
        k: 5,
        ..Default::default()
    };
    let d = index.model.tree.principal_features.len();
    let texts = trajectories(&index, &index_takes)?;
    let refs: Vec<&[f32]> = texts.iter().map(|t| t.as_slice()).collect();
    let mut per: HashMap<&str, (usize, f64, f64)> = HashMap::new();
    let (mut lat, mut dlat) = (Vec::new(), Vec::new());
    let mut dtw_top: Vec<Vec<TakeId>> = Vec::new();
    for (q, c) in &queries {
        let t0 = Instant::now();
        let leaves = index.leaves_of_take(q, None)?;
        let res = index.search(&leaves, &params)?;
        lat.push(ms(t0));
        let ours = class_precision(&res.hits, &class_of_id, c);
        let t0 = Instant::now();
        let qt = trajectories(&index, std::slice::from_ref(q))?.remove(0);
        let ranked = dtw::search(&qt, &refs, d);
        dlat.push(ms(t0));
        dtw_top.push(ranked.iter().take(5).map(|r| ids[r.0]).collect());
        let theirs = ranked
            .iter()
            .take(5)
            .filter(|r| class_of_id.get(&ids[r.0]) == Some(c))
            .count() as f64
            / 5.0;
        let e = per.entry(c).or_default();
        e.0 += 1;
        e.1 += ours;
        e.2 += theirs;
    }
    let n = queries.len().max(1) as f64;
    let mut per_class: Vec<_> = per.iter().collect();
    per_class.sort_by(|a, b| a.0.cmp(b.0));
    // Refined: the configured parameters, the candidate sweep, and without lower bounds.
    let mut configs = vec![(
        format!("index + refine ({} candidates)", cfg.refine.candidates),
        cfg.refine.clone(),
    )];
    for &c in &cfg.candidate_sweep {
        configs.push((
            format!("index + refine, {c} candidates"),
            RefineParams {
                candidates: c,
                ..cfg.refine.clone()
            },
        ));
    }
    configs.push((
        "index + refine, no lower bounds".into(),
        RefineParams {
            lower_bounds: false,
            ..cfg.refine.clone()
        },
    ));
    let mut refined = Vec::new();
    for (method, rp) in configs {
        let params = SearchParams {
            k: 5,
            refine: Some(rp.clone()),
            ..Default::default()
        };
        let mut per: HashMap<&str, (usize, f64)> = HashMap::new();
        let (mut lat, mut total, mut st, mut fms) = (vec![], vec![], vec![], vec![]);
        let mut recall = 0.0;
        for ((q, c), top) in queries.iter().zip(&dtw_top) {
            let (res, a, b) = timed_search(&index, q, &params)?;
            lat.push(a);
            total.push(b);
            let p = class_precision(&res.hits, &class_of_id, c);
            let e = per.entry(c).or_default();
            e.0 += 1;
            e.1 += p;
            let r = res.stats.refine.expect("refined");
            recall += recall_of(top, &r.candidate_takes);
            fms.push(res.stats.filter_ms.unwrap_or(0.0));
            st.push(r);
        }
        let mut summary = RefineSummary::of(&rp, &st, fms);
        summary.candidate_recall = Some(recall / n);
        let mut pc: Vec<_> = per.iter().collect();
        pc.sort_by(|a, b| a.0.cmp(b.0));
        refined.push(ClassRefined {
            method,
            precision_at_5: per.values().map(|v| v.1).sum::<f64>() / n,
            per_class: pc
                .iter()
                .map(|(c, v)| (c.to_string(), v.0, v.1 / v.0 as f64))
                .collect(),
            latency: Latency::of(lat),
            total_latency: Latency::of(total),
            summary,
        });
    }
    Ok(Some(ClassReport {
        indexed_takes: indexed.len(),
        query_takes: held.len(),
        queries: queries.len(),
        refined,
        precision_at_5: per.values().map(|v| v.1).sum::<f64>() / n,
        dtw_precision_at_5: per.values().map(|v| v.2).sum::<f64>() / n,
        per_class: per_class
            .iter()
            .map(|(c, v)| (c.to_string(), v.0, v.1 / v.0 as f64))
            .collect(),
        dtw_per_class: per_class
            .iter()
            .map(|(c, v)| (c.to_string(), v.0, v.2 / v.0 as f64))
            .collect(),
        latency: Latency::of(lat),
        dtw_latency: Latency::of(dlat),
    }))
}

fn scale(
    model_bytes: &[u8],
    takes: &[Take],
    planted: &[Planted],
    cfg: &BenchConfig,
) -> anyhow::Result<ScaleReport> {
    let dir = cfg.workdir.join("scale");
    let _ = std::fs::remove_dir_all(&dir);
    let start = Instant::now();
    let mut index = Index::bind(Store::open(&dir, true)?, model_bytes, Some(&cfg.config))?;
    index.set_feature_fps(cfg.feature_fps);
    let d = index.model.tree.principal_features.len();
    let mut ids = Vec::new();
    let mut family_of: HashMap<TakeId, usize> = HashMap::new();
    let mut texts: Vec<Vec<f32>> = Vec::new();
    let keep_traj = cfg.scale_dtw_queries > 0;
    let mut frames = 0usize;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5CA1E);
    let mut round = 0usize;
    while frames < cfg.scale_frames || round == 0 {
        // Round 0 is the takes themselves; later rounds are augmented copies.
        let batch: Vec<(usize, f64, u64)> = (0..takes.len())
            .map(|i| (i, rng.gen_range(0.8..1.25), rng.gen()))
            .collect();
        let made: Vec<_> = batch
            .par_iter()
            .map(|&(i, speed, seed)| {
                let t = if round == 0 {
                    takes[i].clone()
                } else {
                    let mut v = augment::time_scale(&takes[i], speed);
                    if round.is_multiple_of(2) {
                        v = augment::mirror(&v);
                    }
                    let mut v = augment::jitter(&v, cfg.noise_mm, seed);
                    v.name = format!("{}#aug{round}", takes[i].name);
                    v
                };
                let p = index.prepare(&t, &t.name)?;
                let traj = if keep_traj {
                    trajectories(&index, std::slice::from_ref(&t))?.remove(0)
                } else {
                    Vec::new()
                };
                Ok::<_, anyhow::Error>((i, t.frames(), p, traj))
            })
            .collect::<Result<_, _>>()?;
        for (i, n, p, traj) in made {
            let id = index.put_prepared(p, None, false)?;
            if round == 0 {
                ids.push(id);
            }
            family_of.insert(id, i);
            frames += n;
            if keep_traj {
                texts.push(traj);
            }
        }
        round += 1;
        if cfg.scale_frames == 0 {
            break;
        }
    }
    index.store().flush()?;
    let build_seconds = start.elapsed().as_secs_f64();
    let store = index.store().stats()?;
    let (sled_quality, _) = evaluate(
        &index,
        &ids,
        planted,
        &SearchParams::default(),
        "index at scale, postings read from sled",
        None,
    )?;
    index.preload()?;
    let family = |id: TakeId, source: usize| family_of.get(&id) == Some(&source);
    let (quality, family_recall_at_1) = evaluate(
        &index,
        &ids,
        planted,
        &SearchParams::default(),
        "index at scale",
        Some(&family),
    )?;
    let (refined, _) = evaluate(
        &index,
        &ids,
        planted,
        &SearchParams {
            refine: Some(cfg.refine.clone()),
            ..Default::default()
        },
        "index + refine at scale",
        Some(&family),
    )?;
    let refs: Vec<&[f32]> = texts.iter().map(|t| t.as_slice()).collect();
    let mut dlat = Vec::new();
    for p in planted.iter().take(cfg.scale_dtw_queries) {
        let t0 = Instant::now();
        let qt = trajectories(&index, std::slice::from_ref(&p.query))?.remove(0);
        let _ = dtw::search(&qt, &refs, d);
        dlat.push(ms(t0));
    }
    let dtw_latency = Latency::of(dlat);
    Ok(ScaleReport {
        frames,
        takes: family_of.len(),
        build_seconds,
        store,
        speedup_median: dtw_latency.median_ms / quality.total_latency.median_ms.max(1e-9),
        family_recall_at_1,
        dtw_queries: cfg.scale_dtw_queries.min(planted.len()),
        dtw_latency,
        quality,
        refined: Some(refined),
        feature_memory: index.feature_memory(),
        sled_quality,
    })
}

/// Runs the whole benchmark; `progress` gets a line per stage.
pub fn run(
    model_bytes: &[u8],
    takes: &[Take],
    classes: Option<&HashMap<String, String>>,
    cfg: &BenchConfig,
    progress: &dyn Fn(&str),
) -> anyhow::Result<BenchReport> {
    std::fs::create_dir_all(&cfg.workdir)?;
    progress("indexing the takes");
    let (index, ids, build_seconds) = build_at(
        &cfg.workdir.join("main"),
        model_bytes,
        &cfg.config,
        takes,
        cfg.feature_fps,
    )?;
    let mut report = BenchReport {
        takes: takes.len(),
        frames: takes.iter().map(|t| t.frames()).sum(),
        leaves: index.model.tree.leaves.len(),
        config: format!("{:?}", cfg.config),
        build_seconds,
        store: index.store().stats()?,
        ..Default::default()
    };
    let planted = plant(takes, cfg.queries, cfg);
    progress("planted queries");
    let base = SearchParams {
        k: cfg.k,
        ..Default::default()
    };
    let (q, _) = evaluate(
        &index,
        &ids,
        &planted,
        &base,
        "index (default: unit, ties by durations, leaf means)",
        None,
    )?;
    report.planted.push(q);
    let (q, _) = evaluate(
        &index,
        &ids,
        &planted,
        &SearchParams {
            refine: Some(cfg.refine.clone()),
            ..base.clone()
        },
        "index + refine (DTW over the candidates)",
        None,
    )?;
    report.planted.push(q);
    for (name, cost) in [
        ("index, unit edit distance only", Cost::Unit),
        (
            "index, unit, ties by leaf means (no durations)",
            Cost::UnitThenMeans { scale_mm: 30.0 },
        ),
        (
            "index, leaf-mean cost 30 mm",
            Cost::Means { scale_mm: 30.0 },
        ),
        (
            "index, leaf-mean cost 100 mm",
            Cost::Means { scale_mm: 100.0 },
        ),
    ] {
        let params = SearchParams {
            cost,
            durations: !name.contains("no durations") && !name.contains("only"),
            ..base.clone()
        };
        let (q, _) = evaluate(&index, &ids, &planted, &params, name, None)?;
        report.planted.push(q);
    }
    if index.levels().len() > 1 {
        let coarse = SearchParams {
            level: 1,
            ..base.clone()
        };
        let (q, _) = evaluate(
            &index,
            &ids,
            &planted,
            &coarse,
            &format!("index, starting at {}", index.levels()[1]),
            None,
        )?;
        report.planted.push(q);
    }
    if cfg.variants {
        progress("signature variants");
        let variants = [
            ("plain (runs collapsed only)", SignatureParams::plain()),
            (
                "min run 3",
                SignatureParams {
                    min_run: 3,
                    max_gap: 12,
                    sticky_margin: None,
                },
            ),
            (
                "min run 6",
                SignatureParams {
                    min_run: 6,
                    max_gap: 12,
                    sticky_margin: None,
                },
            ),
            (
                "hysteresis 0.1",
                SignatureParams {
                    min_run: 1,
                    max_gap: 12,
                    sticky_margin: Some(0.1),
                },
            ),
            ("hysteresis 0.2 (default)", SignatureParams::default()),
            (
                "hysteresis 0.1 + min run 2",
                SignatureParams {
                    min_run: 2,
                    max_gap: 12,
                    sticky_margin: Some(0.1),
                },
            ),
            (
                "hysteresis 0.2 + min run 3",
                SignatureParams {
                    min_run: 3,
                    max_gap: 12,
                    sticky_margin: Some(0.2),
                },
            ),
            (
                "hysteresis 0.1 + min run 3",
                SignatureParams {
                    min_run: 3,
                    max_gap: 12,
                    sticky_margin: Some(0.1),
                },
            ),
        ];
        for (i, (name, params)) in variants.into_iter().enumerate() {
            let config = IndexConfig {
                signature: params,
                levels: vec![Level::Leaf],
                ..cfg.config.clone()
            };
            let (vi, vids, _) = build(
                &cfg.workdir.join(format!("variant{i}")),
                model_bytes,
                &config,
                takes,
            )?;
            let stats = vi.store().stats()?;
            let (quality, _) = evaluate(&vi, &vids, &planted, &base, name, None)?;
            report.variants.push(Variant {
                name: name.into(),
                params,
                symbols_per_1000_frames: 1000.0 * stats.symbols[0].1 as f64
                    / report.frames.max(1) as f64,
                quality,
            });
            drop(vi);
            let _ = std::fs::remove_dir_all(cfg.workdir.join(format!("variant{i}")));
        }
    }
    if cfg.dtw_queries > 0 {
        progress("DTW baseline");
        let n = cfg.dtw_queries.min(planted.len());
        let q = evaluate_dtw(&index, takes, &planted[..n])?;
        report.speedup_median =
            q.latency.median_ms / report.planted[0].total_latency.median_ms.max(1e-9);
        report.dtw = Some(q);
    }
    if let Some(classes) = classes {
        progress("class retrieval");
        report.class = class_retrieval(takes, classes, cfg)?;
    }
    if cfg.scale_frames > 0 {
        progress("scale");
        report.scale = Some(scale(model_bytes, takes, &planted, cfg)?);
    }
    Ok(report)
}

// Cross-source class retrieval.

/// Where a take of the cross-source benchmark comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    Cmu,
    Bandai,
    Other,
}

/// A take with what the cross-source benchmark knows of it.
#[derive(Debug, Clone)]
pub struct LabelledTake {
    pub take: Take,
    pub source: Source,
    /// The class a hit must share to be relevant: a Bandai take's content label (`walk`,
    /// `walk-turn-left`...), a CMU trial's class from the manifest (`walk`, `run`, `other`).
    /// `None`: never relevant (still in the database, as a distractor).
    pub label: Option<String>,
    /// A Bandai take's style label (`normal`, `angry`...).
    pub style: Option<String>,
}

/// A Bandai take's labels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BandaiLabel {
    pub content: String,
    pub style: String,
}

/// The lines of a Bandai `content_label.txt` or `style_label.txt`, in order, without the
/// `dataset-N_` prefix (`dataset-1_walk` is `walk`).
pub fn bandai_label_names(text: &str) -> Vec<String> {
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(|l| strip_dataset_prefix(l).to_string())
        .collect()
}

fn strip_dataset_prefix(s: &str) -> &str {
    if let Some(rest) = s.strip_prefix("dataset-") {
        if let Some((n, tail)) = rest.split_once('_') {
            if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) {
                return tail;
            }
        }
    }
    s
}

/// A Bandai take's labels from its JSON (`{"content": i, "style": j}`, 0-based indices into the
/// label files' lines, as [`bandai_label_names`] reads them).
pub fn bandai_label(
    json: &str,
    contents: &[String],
    styles: &[String],
) -> anyhow::Result<BandaiLabel> {
    #[derive(serde::Deserialize)]
    struct Raw {
        content: usize,
        style: usize,
    }
    let raw: Raw = serde_json::from_str(json)
        .map_err(|e| anyhow::anyhow!("expected {{\"content\": i, \"style\": j}}: {e}"))?;
    let pick = |list: &[String], i: usize, what: &str| {
        list.get(i).cloned().ok_or_else(|| {
            anyhow::anyhow!(
                "{what} {i} is not in the label file ({} labels)",
                list.len()
            )
        })
    };
    Ok(BandaiLabel {
        content: pick(contents, raw.content, "content")?,
        style: pick(styles, raw.style, "style")?,
    })
}

/// The labels a Bandai file name says: `dataset-N_<content>_<style>_<id>` (contents and styles
/// hold `-`, never `_`).
pub fn bandai_name_label(stem: &str) -> Option<BandaiLabel> {
    let rest = strip_dataset_prefix(stem);
    if rest.len() == stem.len() {
        return None;
    }
    let mut parts = rest.rsplitn(3, '_');
    let id = parts.next()?;
    let style = parts.next()?;
    let content = parts.next()?;
    if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) || style.is_empty() {
        return None;
    }
    if content.is_empty() {
        return None;
    }
    Some(BandaiLabel {
        content: content.to_string(),
        style: style.to_string(),
    })
}

/// The frame rate takes are compared at.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Rate {
    /// Every take at its own rate.
    Native,
    /// Every take resampled to the lowest rate among the database and query takes.
    Lowest,
    /// Every take resampled to this rate (fps).
    Fps(f64),
}

impl Rate {
    /// `native`, `lowest` or a number of frames per second.
    pub fn parse(s: &str) -> Option<Rate> {
        match s.trim() {
            "native" => Some(Rate::Native),
            "lowest" | "common" => Some(Rate::Lowest),
            v => v
                .parse::<f64>()
                .ok()
                .filter(|f| f.is_finite() && *f > 0.0)
                .map(Rate::Fps),
        }
    }
}

#[derive(Debug, Clone)]
pub struct CrossConfig {
    /// Styles of the query takes; takes of these styles are held out of the database and the
    /// model's training set. Empty: any style (only the queries themselves are held out).
    pub query_styles: Vec<String>,
    /// Labels the queries may have; empty: every label.
    pub query_contents: Vec<String>,
    /// One report per rate.
    pub rates: Vec<Rate>,
    /// One run per style of `query_styles` (every style of the query takes when it is empty),
    /// each holding out that style only, then pooled; otherwise one run holding out all of
    /// `query_styles` together.
    pub each_style: bool,
    /// Every this many query takes (by name) is a query, the rest stay in the database (held out
    /// by take; 0 or 1: every matching take is a query).
    pub query_every: usize,
    pub config: IndexConfig,
    pub refine: RefineParams,
    pub feature_fps: f64,
    /// Folder for the benchmark's stores.
    pub workdir: PathBuf,
}

impl Default for CrossConfig {
    fn default() -> Self {
        CrossConfig {
            query_styles: Vec::new(),
            query_contents: vec!["walk".into(), "run".into()],
            rates: vec![Rate::Lowest, Rate::Native],
            each_style: false,
            query_every: 1,
            config: IndexConfig::default(),
            refine: RefineParams::default(),
            feature_fps: super::refine::FEATURE_FPS,
            workdir: std::env::temp_dir(),
        }
    }
}

/// Hits ranked at most this deep: precision@5.
const CROSS_K: usize = 5;
/// How deep the index is asked for the rank of the first CMU take.
pub const CROSS_DEPTH: usize = 50;

/// The principal features grouped by marker: `(label, columns of the principal trajectory)`.
fn principal_features_by_marker(model: &model::Model) -> Vec<(String, Vec<usize>)> {
    let mut out: Vec<(String, Vec<usize>)> = Vec::new();
    for (col, &f) in model.tree.principal_features.iter().enumerate() {
        let name = &model.labels[f / 3];
        match out.last_mut() {
            Some((n, cols)) if n == name => cols.push(col),
            _ => out.push((name.clone(), vec![col])),
        }
    }
    out
}

/// One of the five hits.
#[derive(Debug, Clone, Serialize)]
pub struct CrossHit {
    pub name: String,
    pub source: Source,
    pub label: Option<String>,
    pub relevant: bool,
    /// Frames of the take matched.
    pub frames: Range<usize>,
    /// Ours: the unit edit distance of signatures; DTW: the alignment cost per query frame.
    pub distance: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct CrossQuery {
    pub name: String,
    pub label: String,
    pub style: Option<String>,
    pub frames: usize,
    /// Database takes with the query's label, CMU and Bandai, and the expected precision@5 of
    /// five database takes drawn at random.
    pub database_cmu: usize,
    pub database_bandai: usize,
    pub chance: f64,
    /// Ours: search, and classification plus search (ms); DTW: the scan, and trajectory plus
    /// scan.
    pub ours_ms: f64,
    pub ours_total_ms: f64,
    pub dtw_ms: f64,
    pub dtw_total_ms: f64,
    pub ours: Vec<CrossHit>,
    pub dtw: Vec<CrossHit>,
    pub refined: Vec<CrossHit>,
    pub refined_ms: f64,
    pub refined_total_ms: f64,
    /// Fraction of DTW's top-5 takes among the refined search's candidates.
    pub refined_candidate_recall: f64,
    /// Rank of the first CMU take among the index's first [`CROSS_DEPTH`] hits.
    pub ours_first_cmu: Option<usize>,
    /// Rank of the first CMU take, and of the first CMU take of the query's label, in DTW's
    /// ranking of every database take.
    pub dtw_first_cmu: Option<usize>,
    pub dtw_first_relevant_cmu: Option<usize>,
    /// DTW's cost (per query frame) of its best match and of its best CMU match.
    pub dtw_best_cost: f64,
    pub dtw_best_cmu_cost: Option<f64>,
}

/// One method's answers over the queries.
#[derive(Debug, Clone, Default, Serialize)]
pub struct CrossMethod {
    pub method: String,
    /// Mean over queries of the relevant hits among the first five, over five (a query
    /// answered with fewer than five takes counts the missing ones as irrelevant).
    pub precision_at_5: f64,
    /// Relevant hits over hits returned (of the first five), over all queries.
    pub precision_of_returned: f64,
    /// Mean hits per query (of five) that are CMU / Bandai / other takes.
    pub cmu_hits: f64,
    pub bandai_hits: f64,
    pub other_hits: f64,
    /// Mean relevant hits per query that are CMU / Bandai takes.
    pub relevant_cmu_hits: f64,
    pub relevant_bandai_hits: f64,
    /// Queries answered with fewer than five takes.
    pub short_answers: usize,
    /// Search time (ours: signature in, hits out; DTW: the scan).
    pub latency: Latency,
    /// Including the query's preparation (ours: classifying its frames; DTW: its trajectory).
    pub total_latency: Latency,
    /// Refined: mean fraction of DTW's top-5 takes among the candidates' takes.
    pub candidate_recall: Option<f64>,
}

/// Figures for the queries of one label.
#[derive(Debug, Clone, Default, Serialize)]
pub struct CrossLabel {
    pub label: String,
    pub queries: usize,
    /// Database takes with this label, CMU and Bandai (the mean over the queries' databases
    /// when pooled).
    pub database_cmu: f64,
    pub database_bandai: f64,
    /// Expected precision@5 of five database takes drawn at random (likewise).
    pub chance: f64,
    pub precision_at_5: f64,
    pub dtw_precision_at_5: f64,
    pub refined_precision_at_5: f64,
    /// Mean CMU hits of five, ours and DTW.
    pub cmu_hits: f64,
    pub dtw_cmu_hits: f64,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct SourceCount {
    pub source: String,
    pub takes: usize,
    pub frames: usize,
    /// The rates of the takes as read (fps).
    pub fps: Vec<f64>,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct CrossReport {
    /// Which frame rate the takes were compared at, in words.
    pub rate: String,
    /// The common rate every take was resampled to; `None`: each at its own rate.
    pub fps: Option<f64>,
    /// Takes resampled (database and queries).
    pub resampled_takes: usize,
    pub query_styles: Vec<String>,
    /// Empty: every label.
    pub query_contents: Vec<String>,
    /// Input takes left out of the database because they are of a query style or are queries.
    pub held_out_takes: usize,
    pub database_takes: usize,
    /// Frames after resampling.
    pub database_frames: usize,
    pub database_by_source: Vec<SourceCount>,
    /// Database takes without a label (never relevant).
    pub unlabelled_takes: usize,
    pub queries: usize,
    pub query_frames: usize,
    /// The model: trained on the database takes only.
    pub leaves: usize,
    pub principal_markers: Vec<String>,
    pub train_seconds: f64,
    pub build_seconds: f64,
    /// How far apart the sources sit in the model's pose space: the RMS over principal markers
    /// of the distance between the CMU and the Bandai database frames' mean normalised
    /// positions (mm), and that distance per marker.
    pub source_offset_mm: Option<f64>,
    pub source_offset_by_marker_mm: Vec<(String, f64)>,
    /// Leaves the database frames of each source fall in, and those both sources use.
    pub leaves_used_cmu: usize,
    pub leaves_used_bandai: usize,
    pub leaves_shared: usize,
    /// Fraction of the query frames whose leaf some CMU / Bandai database frame falls in.
    pub query_frames_in_cmu_leaves: f64,
    pub query_frames_in_bandai_leaves: f64,
    pub ours: CrossMethod,
    pub dtw: CrossMethod,
    pub refined: CrossMethod,
    pub per_label: Vec<CrossLabel>,
    pub per_query: Vec<CrossQuery>,
}

/// The runs of one rate over several held-out styles, pooled: every query counts once.
#[derive(Debug, Clone, Default, Serialize)]
pub struct CrossPooled {
    pub rate: String,
    pub fps: Option<f64>,
    /// The held-out styles, one run (model, index) each.
    pub styles: Vec<String>,
    pub queries: usize,
    pub ours: CrossMethod,
    pub dtw: CrossMethod,
    pub refined: CrossMethod,
    pub per_label: Vec<CrossLabel>,
    /// `(style, queries, ours precision@5, DTW precision@5, refined precision@5)`.
    pub per_style: Vec<(String, usize, f64, f64, f64)>,
    /// Mean over the runs of [`CrossReport::source_offset_mm`] and of the query frames in
    /// leaves CMU frames use.
    pub source_offset_mm: Option<f64>,
    pub query_frames_in_cmu_leaves: f64,
}

/// What [`cross_source`] measured: one report per (held-out style set, rate), and with
/// [`CrossConfig::each_style`] the runs of each rate pooled.
#[derive(Debug, Clone, Default, Serialize)]
pub struct CrossResult {
    pub runs: Vec<CrossReport>,
    pub pooled: Vec<CrossPooled>,
}

/// `take` resampled to `fps` (linear interpolation) when its rate differs by more than 0.1%;
/// the name is kept.
pub fn resample_to(take: &Take, fps: f64) -> (Take, bool) {
    if take.fps <= 0.0 || ((take.fps - fps) / fps).abs() <= 1e-3 {
        return (take.clone(), false);
    }
    let mut t = augment::time_scale(take, take.fps / fps);
    t.name = take.name.clone();
    t.fps = fps;
    (t, true)
}

const OURS: &str = "index (default parameters, k = 5, one hit per take)";
const DTW: &str = "subsequence DTW (principal markers), best match per take";
const REFINED: &str = "index + refine (DTW over the index's candidates)";

/// Which method's answers.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Method {
    Ours,
    Dtw,
    Refined,
}

fn pick(q: &CrossQuery, m: Method) -> &[CrossHit] {
    match m {
        Method::Ours => &q.ours,
        Method::Dtw => &q.dtw,
        Method::Refined => &q.refined,
    }
}

/// One method's figures over `queries`.
fn method_stats(queries: &[&CrossQuery], which: Method) -> CrossMethod {
    let lat = |f: &dyn Fn(&CrossQuery) -> f64| Latency::of(queries.iter().map(|q| f(q)).collect());
    let mut m = CrossMethod {
        method: match which {
            Method::Ours => OURS,
            Method::Dtw => DTW,
            Method::Refined => REFINED,
        }
        .to_string(),
        latency: lat(&|q| match which {
            Method::Ours => q.ours_ms,
            Method::Dtw => q.dtw_ms,
            Method::Refined => q.refined_ms,
        }),
        total_latency: lat(&|q| match which {
            Method::Ours => q.ours_total_ms,
            Method::Dtw => q.dtw_total_ms,
            Method::Refined => q.refined_total_ms,
        }),
        candidate_recall: (which == Method::Refined).then(|| {
            queries
                .iter()
                .map(|q| q.refined_candidate_recall)
                .sum::<f64>()
                / queries.len().max(1) as f64
        }),
        ..Default::default()
    };
    for q in queries {
        let hits = pick(q, which);
        m.short_answers += usize::from(hits.len() < CROSS_K);
        for h in hits {
            let src = match h.source {
                Source::Cmu => &mut m.cmu_hits,
                Source::Bandai => &mut m.bandai_hits,
                Source::Other => &mut m.other_hits,
            };
            *src += 1.0;
            if h.relevant {
                m.precision_at_5 += 1.0 / CROSS_K as f64;
                match h.source {
                    Source::Cmu => m.relevant_cmu_hits += 1.0,
                    Source::Bandai => m.relevant_bandai_hits += 1.0,
                    Source::Other => {}
                }
            }
        }
    }
    let n = queries.len().max(1) as f64;
    let returned = m.cmu_hits + m.bandai_hits + m.other_hits;
    m.precision_of_returned = m.precision_at_5 * CROSS_K as f64 / returned.max(1.0);
    for v in [
        &mut m.precision_at_5,
        &mut m.cmu_hits,
        &mut m.bandai_hits,
        &mut m.other_hits,
        &mut m.relevant_cmu_hits,
        &mut m.relevant_bandai_hits,
    ] {
        *v /= n;
    }
    m
}

/// Figures per query label, labels in order.
fn label_stats(queries: &[&CrossQuery]) -> Vec<CrossLabel> {
    let mut labels: Vec<&str> = queries.iter().map(|q| q.label.as_str()).collect();
    labels.sort();
    labels.dedup();
    labels
        .into_iter()
        .map(|l| {
            let qs: Vec<&CrossQuery> = queries.iter().copied().filter(|q| q.label == l).collect();
            let n = qs.len() as f64;
            let mean = |f: &dyn Fn(&CrossQuery) -> f64| qs.iter().map(|q| f(q)).sum::<f64>() / n;
            let relevant = |h: &[CrossHit]| h.iter().filter(|h| h.relevant).count() as f64;
            let cmu = |h: &[CrossHit]| h.iter().filter(|h| h.source == Source::Cmu).count() as f64;
            CrossLabel {
                label: l.to_string(),
                queries: qs.len(),
                database_cmu: mean(&|q| q.database_cmu as f64),
                database_bandai: mean(&|q| q.database_bandai as f64),
                chance: mean(&|q| q.chance),
                precision_at_5: mean(&|q| relevant(&q.ours)) / CROSS_K as f64,
                dtw_precision_at_5: mean(&|q| relevant(&q.dtw)) / CROSS_K as f64,
                refined_precision_at_5: mean(&|q| relevant(&q.refined)) / CROSS_K as f64,
                cmu_hits: mean(&|q| cmu(&q.ours)),
                dtw_cmu_hits: mean(&|q| cmu(&q.dtw)),
            }
        })
        .collect()
}

/// The queries and the database of [`cross_source`]: queries of the configured styles and
/// labels (one per name, in name order), and the input takes that are neither of a query style
/// nor a query. Indices into `queries` and `inputs`.
pub fn cross_split(
    inputs: &[LabelledTake],
    queries: &[LabelledTake],
    cfg: &CrossConfig,
) -> (Vec<usize>, Vec<usize>) {
    let styled = |t: &LabelledTake| {
        cfg.query_styles.is_empty()
            || t.style
                .as_ref()
                .is_some_and(|s| cfg.query_styles.iter().any(|q| q == s))
    };
    let mut qi: Vec<usize> = (0..queries.len())
        .filter(|&i| {
            let q = &queries[i];
            styled(q)
                && q.label.as_ref().is_some_and(|l| {
                    cfg.query_contents.is_empty() || cfg.query_contents.iter().any(|c| c == l)
                })
        })
        .collect();
    qi.sort_by(|&a, &b| {
        queries[a]
            .take
            .name
            .cmp(&queries[b].take.name)
            .then(a.cmp(&b))
    });
    qi.dedup_by(|a, b| queries[*a].take.name == queries[*b].take.name);
    if cfg.query_every > 1 {
        qi = qi.into_iter().step_by(cfg.query_every).collect();
    }
    let names: std::collections::HashSet<&str> =
        qi.iter().map(|&i| queries[i].take.name.as_str()).collect();
    let di: Vec<usize> = (0..inputs.len())
        .filter(|&i| {
            let t = &inputs[i];
            let of_style = !cfg.query_styles.is_empty() && styled(t);
            !of_style && !names.contains(t.take.name.as_str())
        })
        .collect();
    (qi, di)
}

/// Cross-source class retrieval: the queries [`cross_split`] picks, against an index of the
/// database takes under a model trained on those takes only, beside subsequence DTW over the
/// same takes. One report per rate of `cfg.rates` (and per style with `cfg.each_style`).
pub fn cross_source(
    inputs: &[LabelledTake],
    queries: &[LabelledTake],
    cfg: &CrossConfig,
    progress: &dyn Fn(&str),
) -> anyhow::Result<CrossResult> {
    if !cfg.each_style {
        let runs = cross_styles(inputs, queries, cfg, 0, progress)?;
        return Ok(CrossResult {
            runs,
            pooled: Vec::new(),
        });
    }
    let mut styles: Vec<String> = if cfg.query_styles.is_empty() {
        let every = CrossConfig {
            query_styles: Vec::new(),
            each_style: false,
            ..cfg.clone()
        };
        let (qi, _) = cross_split(inputs, queries, &every);
        qi.iter()
            .filter_map(|&i| queries[i].style.clone())
            .collect()
    } else {
        cfg.query_styles.clone()
    };
    styles.sort();
    styles.dedup();
    if styles.is_empty() {
        anyhow::bail!("cross-source: no query take has a style");
    }
    let mut runs = Vec::new();
    for (si, style) in styles.iter().enumerate() {
        let one = CrossConfig {
            query_styles: vec![style.clone()],
            each_style: false,
            ..cfg.clone()
        };
        runs.extend(cross_styles(inputs, queries, &one, si, progress)?);
    }
    let pooled = (0..cfg.rates.len())
        .map(|ri| {
            let of_rate: Vec<&CrossReport> =
                runs.iter().skip(ri).step_by(cfg.rates.len()).collect();
            let all: Vec<&CrossQuery> = of_rate.iter().flat_map(|r| &r.per_query).collect();
            let offsets: Vec<f64> = of_rate.iter().filter_map(|r| r.source_offset_mm).collect();
            CrossPooled {
                rate: of_rate[0].rate.clone(),
                fps: of_rate[0].fps,
                styles: styles.clone(),
                queries: all.len(),
                ours: method_stats(&all, Method::Ours),
                dtw: method_stats(&all, Method::Dtw),
                refined: method_stats(&all, Method::Refined),
                per_label: label_stats(&all),
                per_style: of_rate
                    .iter()
                    .map(|r| {
                        (
                            r.query_styles.join(","),
                            r.queries,
                            r.ours.precision_at_5,
                            r.dtw.precision_at_5,
                            r.refined.precision_at_5,
                        )
                    })
                    .collect(),
                source_offset_mm: (!offsets.is_empty())
                    .then(|| offsets.iter().sum::<f64>() / offsets.len() as f64),
                query_frames_in_cmu_leaves: of_rate
                    .iter()
                    .map(|r| r.query_frames_in_cmu_leaves)
                    .sum::<f64>()
                    / of_rate.len() as f64,
            }
        })
        .collect();
    Ok(CrossResult { runs, pooled })
}

/// One held-out style set at every rate.
fn cross_styles(
    inputs: &[LabelledTake],
    queries: &[LabelledTake],
    cfg: &CrossConfig,
    slot: usize,
    progress: &dyn Fn(&str),
) -> anyhow::Result<Vec<CrossReport>> {
    let (qi, di) = cross_split(inputs, queries, cfg);
    if qi.is_empty() {
        anyhow::bail!(
            "cross-source: no query take of style {:?} with a label in {:?}",
            cfg.query_styles,
            cfg.query_contents
        );
    }
    if di.is_empty() {
        anyhow::bail!("cross-source: every input take is held out");
    }
    std::fs::create_dir_all(&cfg.workdir)?;
    let lowest = qi
        .iter()
        .map(|&i| queries[i].take.fps)
        .chain(di.iter().map(|&i| inputs[i].take.fps))
        .filter(|f| *f > 0.0)
        .fold(f64::INFINITY, f64::min);
    let mut out = Vec::new();
    for (ri, rate) in cfg.rates.iter().enumerate() {
        let fps = match *rate {
            Rate::Native => None,
            Rate::Lowest => Some(lowest),
            Rate::Fps(f) => Some(f),
        };
        progress(&format!(
            "cross-source retrieval, styles {:?} held out, {}",
            cfg.query_styles,
            match fps {
                None => "each take at its own rate".to_string(),
                Some(f) => format!("every take at {f} fps"),
            }
        ));
        let mut report = cross_one(inputs, queries, &qi, &di, fps, slot * 16 + ri, cfg)?;
        report.held_out_takes = inputs.len() - di.len();
        out.push(report);
    }
    Ok(out)
}

fn cross_one(
    inputs: &[LabelledTake],
    queries: &[LabelledTake],
    qi: &[usize],
    di: &[usize],
    fps: Option<f64>,
    slot: usize,
    cfg: &CrossConfig,
) -> anyhow::Result<CrossReport> {
    let prep = |t: &Take| match fps {
        Some(f) => resample_to(t, f),
        None => (t.clone(), false),
    };
    let db: Vec<(Take, bool)> = di.par_iter().map(|&i| prep(&inputs[i].take)).collect();
    let qs: Vec<(Take, bool)> = qi.par_iter().map(|&i| prep(&queries[i].take)).collect();
    let resampled_takes = db.iter().chain(&qs).filter(|x| x.1).count();
    let db_takes: Vec<Take> = db.into_iter().map(|x| x.0).collect();
    let q_takes: Vec<Take> = qs.into_iter().map(|x| x.0).collect();
    let meta = |j: usize| &inputs[di[j]];

    let t0 = Instant::now();
    let model_bytes = train_model(&db_takes)?;
    let train_seconds = t0.elapsed().as_secs_f64();
    let dir = cfg.workdir.join(format!("cross{slot}"));
    let (index, ids, build_seconds) =
        build_at(&dir, &model_bytes, &cfg.config, &db_takes, cfg.feature_fps)?;
    let of_id: HashMap<TakeId, usize> = ids.iter().enumerate().map(|(j, &id)| (id, j)).collect();
    let d = index.model.tree.principal_features.len();
    let texts = trajectories(&index, &db_takes)?;
    let refs: Vec<&[f32]> = texts.iter().map(|t| t.as_slice()).collect();
    // Where the sources sit in pose space: per-source mean principal trajectories, and the
    // leaves each source's frames fall in.
    let mut means = [(vec![0f64; d], 0usize), (vec![0f64; d], 0usize)];
    for (j, t) in texts.iter().enumerate() {
        let k = match meta(j).source {
            Source::Cmu => 0,
            Source::Bandai => 1,
            Source::Other => continue,
        };
        for row in t.chunks(d) {
            for (a, &b) in means[k].0.iter_mut().zip(row) {
                *a += f64::from(b);
            }
            means[k].1 += 1;
        }
    }
    let source_offset = if means[0].1 > 0 && means[1].1 > 0 {
        let (c, b) = (&means[0], &means[1]);
        let per: Vec<(String, f64)> = principal_features_by_marker(&index.model)
            .into_iter()
            .map(|(name, cols)| {
                let s: f64 = cols
                    .iter()
                    .map(|&k| (c.0[k] / c.1 as f64 - b.0[k] / b.1 as f64).powi(2))
                    .sum();
                (name, s.sqrt())
            })
            .collect();
        let rms = (per.iter().map(|p| p.1 * p.1).sum::<f64>() / per.len().max(1) as f64).sqrt();
        Some((rms, per))
    } else {
        None
    };
    let db_leaves: Vec<Vec<Option<u32>>> = db_takes
        .par_iter()
        .map(|t| index.leaves_of_take(t, None))
        .collect::<Result<_, _>>()?;
    let mut leaf_sources: HashMap<u32, [bool; 2]> = HashMap::new();
    for (j, ls) in db_leaves.iter().enumerate() {
        let k = match meta(j).source {
            Source::Cmu => 0,
            Source::Bandai => 1,
            Source::Other => continue,
        };
        for l in ls.iter().flatten() {
            leaf_sources.entry(*l).or_default()[k] = true;
        }
    }
    let mut query_in = [0usize; 2];
    let mut query_classified = 0usize;

    let hit = |j: usize, label: &str, frames: Range<usize>, distance: f64| {
        let m = meta(j);
        CrossHit {
            name: m.take.name.clone(),
            source: m.source,
            label: m.label.clone(),
            relevant: m.label.as_deref() == Some(label),
            frames,
            distance,
        }
    };
    let params = SearchParams {
        k: CROSS_K,
        ..Default::default()
    };
    let mut per_query = Vec::new();
    for (q, &i) in q_takes.iter().zip(qi) {
        let label = queries[i].label.as_deref().expect("queries are labelled");
        let t0 = Instant::now();
        let leaves = index.leaves_of_take(q, None)?;
        let t1 = Instant::now();
        let res = index.search(&leaves, &params)?;
        let (ours_ms, ours_total_ms) = (ms(t1), ms(t0));
        for l in leaves.iter().flatten() {
            query_classified += 1;
            let s = leaf_sources.get(l).copied().unwrap_or_default();
            query_in[0] += usize::from(s[0]);
            query_in[1] += usize::from(s[1]);
        }
        let deep = index.search(
            &leaves,
            &SearchParams {
                k: CROSS_DEPTH,
                ..params.clone()
            },
        )?;
        let ours_first_cmu = deep
            .hits
            .iter()
            .position(|h| meta(of_id[&h.take]).source == Source::Cmu)
            .map(|r| r + 1);
        let ours: Vec<CrossHit> = res
            .hits
            .iter()
            .take(CROSS_K)
            .map(|h| {
                let frames = h.frames.start as usize..h.frames.end as usize;
                hit(of_id[&h.take], label, frames, f64::from(h.distance))
            })
            .collect();
        let t0 = Instant::now();
        let qt = trajectories(&index, std::slice::from_ref(q))?.remove(0);
        let t1 = Instant::now();
        let ranked = dtw::search(&qt, &refs, d);
        let (dtw_ms, dtw_total_ms) = (ms(t1), ms(t0));
        let rparams = SearchParams {
            refine: Some(cfg.refine.clone()),
            ..params.clone()
        };
        let (rres, refined_ms, refined_total_ms) = timed_search(&index, q, &rparams)?;
        let refined: Vec<CrossHit> = rres
            .hits
            .iter()
            .take(CROSS_K)
            .map(|h| {
                let frames = h.frames.start as usize..h.frames.end as usize;
                hit(
                    of_id[&h.take],
                    label,
                    frames,
                    f64::from(h.dtw_cost.unwrap_or(f32::NAN)),
                )
            })
            .collect();
        let top: Vec<TakeId> = ranked.iter().take(CROSS_K).map(|r| ids[r.0]).collect();
        let refined_candidate_recall = recall_of(
            &top,
            &rres
                .stats
                .refine
                .as_ref()
                .map_or(vec![], |r| r.candidate_takes.clone()),
        );
        let theirs: Vec<CrossHit> = ranked
            .iter()
            .take(CROSS_K)
            .map(|&(j, c, s, e)| hit(j, label, s..e, f64::from(c)))
            .collect();
        let first_cmu = |relevant: bool| {
            ranked
                .iter()
                .position(|r| {
                    let m = meta(r.0);
                    m.source == Source::Cmu && (!relevant || m.label.as_deref() == Some(label))
                })
                .map(|r| r + 1)
        };
        let count = |src: Source| {
            di.iter()
                .filter(|&&i| inputs[i].source == src && inputs[i].label.as_deref() == Some(label))
                .count()
        };
        let (database_cmu, database_bandai) = (count(Source::Cmu), count(Source::Bandai));
        per_query.push(CrossQuery {
            name: q.name.clone(),
            label: label.to_string(),
            style: queries[i].style.clone(),
            frames: q.frames(),
            database_cmu,
            database_bandai,
            chance: ((database_cmu + database_bandai) as f64 / di.len() as f64).min(1.0),
            ours_ms,
            ours_total_ms,
            dtw_ms,
            dtw_total_ms,
            ours,
            dtw: theirs,
            refined,
            refined_ms,
            refined_total_ms,
            refined_candidate_recall,
            ours_first_cmu,
            dtw_first_cmu: first_cmu(false),
            dtw_first_relevant_cmu: first_cmu(true),
            dtw_best_cost: ranked.first().map_or(f64::NAN, |r| f64::from(r.1)),
            dtw_best_cmu_cost: ranked
                .iter()
                .find(|r| meta(r.0).source == Source::Cmu)
                .map(|r| f64::from(r.1)),
        });
    }

    let all: Vec<&CrossQuery> = per_query.iter().collect();
    let ours = method_stats(&all, Method::Ours);
    let dtw_m = method_stats(&all, Method::Dtw);
    let refined_m = method_stats(&all, Method::Refined);
    let per_label = label_stats(&all);

    let mut by_source: Vec<SourceCount> = Vec::new();
    for (src, name) in [
        (Source::Cmu, "cmu"),
        (Source::Bandai, "bandai"),
        (Source::Other, "other"),
    ] {
        let js: Vec<usize> = (0..db_takes.len())
            .filter(|&j| meta(j).source == src)
            .collect();
        if js.is_empty() {
            continue;
        }
        let mut rates: Vec<f64> = js.iter().map(|&j| meta(j).take.fps).collect();
        rates.sort_by(f64::total_cmp);
        rates.dedup();
        by_source.push(SourceCount {
            source: name.into(),
            takes: js.len(),
            frames: js.iter().map(|&j| db_takes[j].frames()).sum(),
            fps: rates,
        });
    }
    let principal_markers = index
        .model
        .principal_markers
        .iter()
        .map(|&m| index.model.labels[m].clone())
        .collect();
    let report = CrossReport {
        rate: match fps {
            None => "each take at its own rate".into(),
            Some(f) => format!("every take resampled to {f} fps (linear interpolation)"),
        },
        fps,
        resampled_takes,
        query_styles: cfg.query_styles.clone(),
        query_contents: cfg.query_contents.clone(),
        held_out_takes: 0,
        database_takes: db_takes.len(),
        database_frames: db_takes.iter().map(Take::frames).sum(),
        database_by_source: by_source,
        unlabelled_takes: (0..db_takes.len())
            .filter(|&j| meta(j).label.is_none())
            .count(),
        queries: q_takes.len(),
        query_frames: q_takes.iter().map(Take::frames).sum(),
        leaves: index.model.tree.leaves.len(),
        principal_markers,
        train_seconds,
        build_seconds,
        source_offset_mm: source_offset.as_ref().map(|o| o.0),
        source_offset_by_marker_mm: source_offset.map(|o| o.1).unwrap_or_default(),
        leaves_used_cmu: leaf_sources.values().filter(|s| s[0]).count(),
        leaves_used_bandai: leaf_sources.values().filter(|s| s[1]).count(),
        leaves_shared: leaf_sources.values().filter(|s| s[0] && s[1]).count(),
        query_frames_in_cmu_leaves: query_in[0] as f64 / query_classified.max(1) as f64,
        query_frames_in_bandai_leaves: query_in[1] as f64 / query_classified.max(1) as f64,
        ours,
        dtw: dtw_m,
        refined: refined_m,
        per_label,
        per_query,
    };
    drop(index);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bandai_label_files_lose_their_dataset_prefix() {
        let names = bandai_label_names("dataset-1_walk\ndataset-1_walk-back\r\n\ndataset-2_run");
        assert_eq!(names, ["walk", "walk-back", "run"]);
        // Lines without the prefix are kept as they are.
        assert_eq!(
            bandai_label_names("walk\ndataset-x_run"),
            ["walk", "dataset-x_run"]
        );
    }

    #[test]
    fn bandai_json_indexes_the_label_files() {
        let contents = bandai_label_names("dataset-1_walk\ndataset-1_run\ndataset-1_bow");
        let styles = bandai_label_names("dataset-1_normal\ndataset-1_happy\ndataset-1_angry");
        let l = bandai_label(r#"{"content": 1, "style": 2}"#, &contents, &styles).unwrap();
        assert_eq!(
            l,
            BandaiLabel {
                content: "run".into(),
                style: "angry".into()
            }
        );
        assert!(bandai_label(r#"{"content": 3, "style": 0}"#, &contents, &styles).is_err());
        assert!(bandai_label(r#"{"content": 0}"#, &contents, &styles).is_err());
        assert!(bandai_label("not json", &contents, &styles).is_err());
    }

    #[test]
    fn bandai_file_names_say_content_and_style() {
        let l = bandai_name_label("dataset-2_walk-turn-left_normal_012").unwrap();
        assert_eq!(
            (l.content.as_str(), l.style.as_str()),
            ("walk-turn-left", "normal")
        );
        let l = bandai_name_label("dataset-1_walk_not-confident_001").unwrap();
        assert_eq!(
            (l.content.as_str(), l.style.as_str()),
            ("walk", "not-confident")
        );
        assert_eq!(bandai_name_label("02_01"), None);
        assert_eq!(bandai_name_label("dataset-1_walk_001"), None);
        assert_eq!(bandai_name_label("dataset-1_walk_angry_x1"), None);
    }

    #[test]
    fn rates_parse() {
        assert_eq!(Rate::parse("native"), Some(Rate::Native));
        assert_eq!(Rate::parse("lowest"), Some(Rate::Lowest));
        assert_eq!(Rate::parse("30"), Some(Rate::Fps(30.0)));
        assert_eq!(Rate::parse("0"), None);
        assert_eq!(Rate::parse("fast"), None);
    }

    fn labelled(name: &str, source: Source, label: &str, style: Option<&str>) -> LabelledTake {
        LabelledTake {
            take: Take {
                name: name.into(),
                fps: 30.0,
                labels: vec![],
                positions_mm: vec![],
                missing: vec![],
            },
            source,
            label: Some(label.into()),
            style: style.map(str::to_string),
        }
    }

    #[test]
    fn the_query_style_is_held_out() {
        let inputs = vec![
            labelled("02_01", Source::Cmu, "walk", None),
            labelled(
                "dataset-1_walk_angry_001",
                Source::Bandai,
                "walk",
                Some("angry"),
            ),
            labelled(
                "dataset-1_bow_angry_001",
                Source::Bandai,
                "bow",
                Some("angry"),
            ),
            labelled(
                "dataset-1_walk_happy_001",
                Source::Bandai,
                "walk",
                Some("happy"),
            ),
        ];
        let queries = vec![
            inputs[3].clone(),
            inputs[2].clone(),
            inputs[1].clone(),
            inputs[1].clone(),
        ];
        let cfg = CrossConfig {
            query_styles: vec!["angry".into()],
            ..Default::default()
        };
        let (q, d) = cross_split(&inputs, &queries, &cfg);
        // Only the angry walk (once); bow is not a walk or run.
        assert_eq!(q, [2]);
        // Angry takes are out of the database even when they are not queries.
        assert_eq!(d, [0, 3]);
        let every = CrossConfig {
            query_contents: vec![],
            ..cfg
        };
        let (q, d) = cross_split(&inputs, &queries, &every);
        assert_eq!(q, [1, 2]);
        assert_eq!(d, [0, 3]);
    }

    #[test]
    fn resampling_keeps_the_name_and_sets_the_rate() {
        let take = Take {
            name: "t".into(),
            fps: 120.0,
            labels: vec!["a".into()],
            positions_mm: (0..121 * 3).map(|i| i as f32).collect(),
            missing: vec![false; 121],
        };
        let (r, changed) = resample_to(&take, 30.0);
        assert!(changed);
        assert_eq!((r.name.as_str(), r.fps, r.frames()), ("t", 30.0, 31));
        let (same, changed) = resample_to(&r, 30.01);
        assert!(!changed);
        assert_eq!(same, r);
    }
}
