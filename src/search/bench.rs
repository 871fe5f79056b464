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
use super::{Cost, Index, SearchParams};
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
            workdir: std::env::temp_dir(),
        }
    }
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
    pub precision_at_5: f64,
    pub per_class: Vec<(String, usize, f64)>,
    pub dtw_precision_at_5: f64,
    pub dtw_per_class: Vec<(String, usize, f64)>,
    pub latency: Latency,
    pub dtw_latency: Latency,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct ScaleReport {
    pub frames: usize,
    pub takes: usize,
    pub build_seconds: f64,
    pub store: StoreStats,
    pub quality: Quality,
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
    pub cross_source: Vec<CrossReport>,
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
    let _ = std::fs::remove_dir_all(dir);
    let start = Instant::now();
    let index = Index::bind(Store::open(dir, true)?, model_bytes, Some(config))?;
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
    for p in planted {
        let t0 = Instant::now();
        let leaves = index.leaves_of_take(&p.query, None)?;
        let sigs = index.signatures(&leaves);
        let t1 = Instant::now();
        let res = index.search_signatures(&sigs, params)?;
        lat.push(ms(t1));
        slow.push((
            ms(t1),
            format!(
                "{:.2} ms: {} symbols, rounds {:?}, {} postings, {} regions, {} symbols verified{}",
                ms(t1),
                res.stats.query_symbols,
                res.stats.rounds,
                res.stats.postings,
                res.stats.regions,
                res.stats.verified_symbols,
                if res.stats.full_scan {
                    ", full scan"
                } else {
                    ""
                }
            ),
        ));
        total.push(ms(t0));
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
    let (index, ids, _) = build(
        &cfg.workdir.join("class"),
        &model_bytes,
        &cfg.config,
        &index_takes,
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
    for (q, c) in &queries {
        let t0 = Instant::now();
        let leaves = index.leaves_of_take(q, None)?;
        let res = index.search(&leaves, &params)?;
        lat.push(ms(t0));
        let ours = res
            .hits
            .iter()
            .take(5)
            .filter(|h| class_of_id.get(&h.take) == Some(c))
            .count() as f64
            / 5.0;
        let t0 = Instant::now();
        let qt = trajectories(&index, std::slice::from_ref(q))?.remove(0);
        let ranked = dtw::search(&qt, &refs, d);
        dlat.push(ms(t0));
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
    Ok(Some(ClassReport {
        indexed_takes: indexed.len(),
        query_takes: held.len(),
        queries: queries.len(),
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
    let index = Index::bind(Store::open(&dir, true)?, model_bytes, Some(&cfg.config))?;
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
                    if round % 2 == 0 {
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
    let (index, ids, build_seconds) =
        build(&cfg.workdir.join("main"), model_bytes, &cfg.config, takes)?;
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
