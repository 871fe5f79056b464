//! Planted queries: windows of indexed takes, resampled and jittered, searched by the index
//! and by the DTW baseline; the signature-rule variants; the scale test; [`run`] drives them.

use super::{class::*, report::*};
use anyhow::Result;
use mocapdb::augment;
use mocapdb::model::{self, artifact, NoProgress, TrainConfig, TrainingSet};
use mocapdb::search::dtw;
use mocapdb::search::features::FeatureOptions;
use mocapdb::search::refine;
use mocapdb::search::{Cost, Index, SearchParams, SearchResult};
use mocapdb::signature::{Level, SignatureParams};
use mocapdb::store::{IndexConfig, Store, TakeId};
use mocapdb::take::Take;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::collections::HashMap;
use std::ops::Range;
use std::path::Path;
use std::time::Instant;

/// A search of `take` by `index` under `params` (refined when they say so): the result, the
/// time of the search alone and with the query's preparation (ms).
pub fn timed_search(
    index: &Index,
    take: &Take,
    params: &SearchParams,
) -> Result<(SearchResult, f64, f64)> {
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

/// A query cut from an indexed take.
pub struct Planted {
    pub source: usize,
    pub range: Range<usize>,
    pub speed: f64,
    pub query: Take,
}

/// Frames `range` of `take`.
pub fn cut(take: &Take, range: Range<usize>) -> Take {
    Take {
        name: format!("{}[{}..{}]", take.name, range.start, range.end),
        ..take.slice(range)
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

pub(super) fn iou(a: &Range<u32>, b: &Range<usize>) -> f64 {
    let (b0, b1) = (b.start as u32, b.end as u32);
    let inter = a.end.min(b1).saturating_sub(a.start.max(b0)) as f64;
    let union = (a.end.max(b1) - a.start.min(b0)) as f64;
    if union == 0.0 {
        0.0
    } else {
        inter / union
    }
}

pub(super) fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Builds a store in `dir` holding `takes`; returns the index (signatures preloaded), its ids
/// in take order and the build time.
pub fn build(
    dir: &Path,
    model_bytes: &[u8],
    config: &IndexConfig,
    takes: &[Take],
) -> Result<(Index, Vec<TakeId>, f64)> {
    build_at(
        dir,
        model_bytes,
        config,
        takes,
        (refine::FEATURE_FPS, &Default::default()),
    )
}

/// [`build`] with feature trajectories at `features.0` rows per second, holding `features.1`.
pub fn build_at(
    dir: &Path,
    model_bytes: &[u8],
    config: &IndexConfig,
    takes: &[Take],
    features: (f64, &FeatureOptions),
) -> Result<(Index, Vec<TakeId>, f64)> {
    let _ = std::fs::remove_dir_all(dir);
    let start = Instant::now();
    let mut index = Index::bind(Store::open(dir, true)?, model_bytes, Some(config))?;
    index.set_feature_fps(features.0);
    index.set_feature_options(features.1);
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
) -> Result<(Quality, f64)> {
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
                "{:.2} ms: {} symbols, rounds {:?}, {} postings, {} regions ({} left by their bound), {} symbols verified{}{}",
                search_ms,
                res.stats.query_symbols,
                res.stats.rounds,
                res.stats.postings,
                res.stats.regions,
                res.stats.regions_skipped,
                res.stats.verified_symbols,
                if res.stats.full_scan {
                    format!(", full scan of {} takes", res.stats.scan_takes)
                } else {
                    String::new()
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
pub(super) fn trajectories(index: &Index, takes: &[Take]) -> Result<Vec<Vec<f32>>> {
    takes.par_iter().map(|t| Ok(index.trajectory(t)?)).collect()
}

/// The DTW baseline on planted queries.
pub(super) fn evaluate_dtw(
    index: &Index,
    takes: &[Take],
    planted: &[Planted],
    warp: f32,
) -> Result<Quality> {
    let d = index.feature_spec().dims();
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
        let ranked = dtw::search(&qt, &refs, d, warp);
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
pub fn train_model(takes: &[Take]) -> Result<Vec<u8>> {
    let labels = model::default_marker_set(takes);
    let set = TrainingSet::build(takes, &labels)?;
    let (m, _) = model::train(&set, &TrainConfig::default(), &NoProgress)?;
    Ok(artifact::to_bytes(&m))
}

/// Brute-force DTW's latency over the stored takes' trajectories `texts` (feature rows of `d`
/// values, of the takes `text_ids`), for the first `cfg.scale_dtw_queries` planted queries,
/// and the share of DTW's top 5 takes among the refined search's candidates.
fn dtw_latency(
    index: &Index,
    planted: &[Planted],
    (texts, text_ids): (&[Vec<f32>], &[TakeId]),
    d: usize,
    cfg: &BenchConfig,
) -> Result<(Latency, Option<f64>)> {
    let refs: Vec<&[f32]> = texts.iter().map(|t| t.as_slice()).collect();
    let mut dlat = Vec::new();
    let (mut found, mut wanted) = (0usize, 0usize);
    let params = SearchParams {
        refine: Some(cfg.refine.clone()),
        ..Default::default()
    };
    for p in planted.iter().take(cfg.scale_dtw_queries) {
        let t0 = Instant::now();
        let qt = trajectories(index, std::slice::from_ref(&p.query))?.remove(0);
        let ranked = dtw::search(&qt, &refs, d, cfg.dtw_warp);
        dlat.push(ms(t0));
        let (res, _, _) = timed_search(index, &p.query, &params)?;
        let cands = res
            .stats
            .refine
            .map(|r| r.candidate_takes)
            .unwrap_or_default();
        for r in ranked.iter().take(5) {
            wanted += 1;
            found += usize::from(cands.contains(&text_ids[r.0]));
        }
    }
    let share = (wanted > 0).then(|| found as f64 / wanted as f64);
    Ok((Latency::of(dlat), share))
}

/// The window candidates of each planted query by the lists and by the exact scan: the mean
/// share of the exact scan's takes the lists return, and both latencies.
fn window_recall(index: &Index, planted: &[Planted], m: usize) -> Result<(f64, Latency, Latency)> {
    let (mut recall, mut ann_ms, mut exact_ms) = (0.0, Vec::new(), Vec::new());
    for p in planted {
        let q = index.query_of_take(&p.query, None)?;
        let t0 = Instant::now();
        let ann = index.window_nearest(&q.features, m, false);
        ann_ms.push(ms(t0));
        let t1 = Instant::now();
        let exact = index.window_nearest(&q.features, m, true);
        exact_ms.push(ms(t1));
        let got = exact
            .iter()
            .filter(|e| ann.iter().any(|a| a.take == e.take));
        recall += got.count() as f64 / exact.len().max(1) as f64;
    }
    let n = planted.len().max(1) as f64;
    Ok((recall / n, Latency::of(ann_ms), Latency::of(exact_ms)))
}

/// Preloads `index`: the preload's time (s), the resident memory then (bytes), and the time
/// of building the window lists again alone (s), as the preload built them.
fn preload_timed(index: &Index) -> Result<(f64, u64, f64)> {
    let t0 = Instant::now();
    index.preload()?;
    let preload = t0.elapsed().as_secs_f64();
    let rss = rss_bytes();
    let t0 = Instant::now();
    index.rebuild_window_lists();
    Ok((preload, rss, t0.elapsed().as_secs_f64()))
}

/// `--scale-dtw-streamed`: of each DTW query's top 5 takes by DTW (`costs`, every take's best
/// match cost to each query, ties to the earlier take as [`dtw::search`] breaks them), the
/// share among the refined search's candidates.
fn streamed_top5(
    index: &Index,
    planted: &[Planted],
    costs: &[(TakeId, Vec<f32>)],
    cfg: &BenchConfig,
) -> Result<Option<f64>> {
    let params = SearchParams {
        refine: Some(cfg.refine.clone()),
        ..Default::default()
    };
    let (mut found, mut wanted) = (0usize, 0usize);
    for (qi, p) in planted.iter().take(cfg.scale_dtw_queries).enumerate() {
        let mut ranked: Vec<(f32, TakeId)> = costs.iter().map(|(id, c)| (c[qi], *id)).collect();
        ranked.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let (res, _, _) = timed_search(index, &p.query, &params)?;
        let cands = (res.stats.refine)
            .map(|r| r.candidate_takes)
            .unwrap_or_default();
        for (_, id) in ranked.iter().take(5) {
            wanted += 1;
            found += usize::from(cands.contains(id));
        }
    }
    Ok((wanted > 0).then(|| found as f64 / wanted as f64))
}

/// The window lists' figures at scale: `timed` from [`preload_timed`], then the lists' recall
/// and time against the exact scan ([`window_recall`]).
fn lists_figures(
    index: &Index,
    planted: &[Planted],
    cfg: &BenchConfig,
    (preload_seconds, rss_after_preload, ann_build_seconds): (f64, u64, f64),
) -> Result<ListsFigures> {
    let (window_recall, window_ann_latency, window_exact_latency) =
        window_recall(index, planted, cfg.refine.window_candidates)?;
    Ok(ListsFigures {
        ann: index.ann_stats(),
        preload_seconds,
        ann_build_seconds,
        window_recall,
        window_ann_latency,
        window_exact_latency,
        rss_after_preload,
    })
}

/// The process's resident memory (`VmRSS`, bytes; 0 where /proc is not there).
fn rss_bytes() -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    (s.lines())
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .map_or(0, |kb| kb * 1024)
}

/// The scale store's takes: the originals' ids (in the input's order), each take's source,
/// and the DTW baseline's trajectories when it runs.
struct Built {
    ids: Vec<TakeId>,
    family_of: HashMap<TakeId, usize>,
    texts: Vec<Vec<f32>>,
    text_ids: Vec<TakeId>,
    frames: usize,
    /// `--scale-dtw-streamed`: each take's DTW cost for each DTW query, by take.
    dtw_costs: Vec<(TakeId, Vec<f32>)>,
}

/// The takes and augmented copies of them until `cfg.scale_frames` frames, stored; with
/// `--scale-dtw-streamed` each take's DTW costs to the DTW queries are computed as it is made,
/// and its trajectory dropped (at 25M frames the trajectories would take 3.6 GB).
fn build_scale(
    index: &Index,
    takes: &[Take],
    planted: &[Planted],
    cfg: &BenchConfig,
) -> Result<Built> {
    let mut b = Built {
        ids: Vec::new(),
        family_of: HashMap::new(),
        texts: Vec::new(),
        text_ids: Vec::new(),
        frames: 0,
        dtw_costs: Vec::new(),
    };
    let streamed = cfg.scale_dtw_streamed && cfg.scale_dtw_queries > 0;
    let keep_traj = cfg.scale_dtw_queries > 0 && !streamed;
    let queries: Vec<Take> = match streamed {
        true => (planted.iter().take(cfg.scale_dtw_queries))
            .map(|p| p.query.clone())
            .collect(),
        false => Vec::new(),
    };
    let qts = trajectories(index, &queries)?;
    let d = index.feature_spec().dims();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5CA1E);
    let mut round = 0usize;
    while b.frames < cfg.scale_frames || round == 0 {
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
                let mut traj = if keep_traj || streamed {
                    trajectories(index, std::slice::from_ref(&t))?.remove(0)
                } else {
                    Vec::new()
                };
                let costs: Vec<f32> = (qts.iter())
                    .map(|q| dtw::subsequence_dtw(q, &traj, d, cfg.dtw_warp).0)
                    .collect();
                if streamed {
                    traj = Vec::new();
                }
                Ok::<_, anyhow::Error>((i, t.frames(), p, traj, costs))
            })
            .collect::<Result<_, _>>()?;
        for (i, n, p, traj, costs) in made {
            let id = index.put_prepared(p, None, false)?;
            if streamed {
                b.dtw_costs.push((id, costs));
            }
            if round == 0 {
                b.ids.push(id);
            }
            b.family_of.insert(id, i);
            b.frames += n;
            if keep_traj {
                b.texts.push(traj);
                b.text_ids.push(id);
            }
        }
        round += 1;
        if cfg.scale_frames == 0 {
            break;
        }
    }
    Ok(b)
}

/// The index at scale: the takes and augmented copies of them until `cfg.scale_frames`
/// frames, searched from sled and preloaded, with and without the refine, beside DTW.
fn scale(
    model_bytes: &[u8],
    takes: &[Take],
    planted: &[Planted],
    cfg: &BenchConfig,
) -> Result<ScaleReport> {
    let dir = cfg.workdir.join("scale");
    let _ = std::fs::remove_dir_all(&dir);
    let start = Instant::now();
    let mut index = Index::bind(Store::open(&dir, true)?, model_bytes, Some(&cfg.config))?;
    index.set_feature_fps(cfg.feature_fps);
    index.set_feature_options(&cfg.features);
    index.set_ann_config(cfg.ann);
    index.set_exhaustive(cfg.exhaustive);
    let d = index.feature_spec().dims();
    let Built {
        ids,
        family_of,
        texts,
        text_ids,
        frames,
        dtw_costs,
    } = build_scale(&index, takes, planted, cfg)?;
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
    let mut alternation = alternate(&index, &ids, planted, cfg, None)?;
    let timed = preload_timed(&index)?;
    eprintln!(
        "unigram lists after the preload: {} entries ({:.1} MB)",
        index.unigram_entries(),
        index.unigram_entries() as f64 * 4e-6
    );
    alternation.extend(alternate(&index, &ids, planted, cfg, Some(&cfg.refine))?);
    let family = |id: TakeId, source: usize| family_of.get(&id) == Some(&source);
    let (quality, family_recall_at_1) = evaluate(
        &index,
        &ids,
        planted,
        &SearchParams::default(),
        "index at scale",
        Some(&family),
    )?;
    let (refined, refined_family) = evaluate(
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
    let lists = lists_figures(&index, planted, cfg, timed)?;
    let (dtw_latency, dtw_top5) = match cfg.scale_dtw_streamed {
        true => (
            Latency::default(),
            streamed_top5(&index, planted, &dtw_costs, cfg)?,
        ),
        false => dtw_latency(&index, planted, (&texts, &text_ids), d, cfg)?,
    };
    Ok(ScaleReport {
        frames,
        takes: family_of.len(),
        build_seconds,
        store,
        speedup_median: dtw_latency.median_ms / quality.total_latency.median_ms.max(1e-9),
        family_recall_at_1,
        refined_family_recall_at_1: Some(refined_family),
        dtw_queries: match cfg.scale_dtw_streamed {
            true => 0,
            false => cfg.scale_dtw_queries.min(planted.len()),
        },
        dtw_top5_queries: cfg.scale_dtw_queries.min(planted.len()),
        dtw_latency,
        quality,
        refined: Some(refined),
        feature_memory: index.feature_memory(),
        sled_quality,
        lists,
        dtw_top5_in_candidates: dtw_top5,
        alternation,
    })
}

/// `--alternate`: the planted queries searched best first then exhaustively, twice
/// (`refine`: refined, else the index alone), the index left as configured after.
fn alternate(
    index: &Index,
    ids: &[TakeId],
    planted: &[Planted],
    cfg: &BenchConfig,
    refine: Option<&mocapdb::search::refine::RefineParams>,
) -> Result<Vec<Quality>> {
    let mut out = Vec::new();
    if !cfg.alternate {
        return Ok(out);
    }
    let params = SearchParams {
        refine: refine.cloned(),
        ..Default::default()
    };
    let what = if refine.is_some() {
        "refined"
    } else {
        "index alone, sled"
    };
    // With `MOCAPDB_ALTERNATE_OLD` set, the new path alternates with the fourth pass's
    // instead of best first with exhaustive, and every query's hits are compared (issue 28,
    // fifth pass).
    let old_path = std::env::var_os("MOCAPDB_ALTERNATE_OLD").is_some();
    for pass in 1..=2 {
        for exhaustive in [false, true] {
            let how = if old_path {
                mocapdb::search::set_old_path(exhaustive);
                if exhaustive {
                    "fourth pass"
                } else {
                    "new"
                }
            } else if exhaustive {
                index.set_exhaustive(exhaustive);
                "exhaustive"
            } else {
                index.set_exhaustive(exhaustive);
                "best first"
            };
            let label = format!("{what}, {how}, pass {pass}");
            out.push(evaluate(index, ids, planted, &params, &label, None)?.0);
        }
    }
    if old_path {
        // Every query's hits both ways (take, frames, distance, cost, DTW cost).
        let mut same = 0;
        for p in planted {
            let mut got = Vec::new();
            for old in [false, true] {
                mocapdb::search::set_old_path(old);
                let (res, _, _) = timed_search(index, &p.query, &params)?;
                let h: Vec<String> = (res.hits.iter())
                    .map(|h| {
                        format!(
                            "{} {:?} {} {:?} {:?}",
                            h.take,
                            h.frames,
                            h.distance,
                            h.cost.to_bits(),
                            h.dtw_cost.map(f32::to_bits)
                        )
                    })
                    .collect();
                got.push(h);
            }
            same += usize::from(got[0] == got[1]);
        }
        eprintln!(
            "{what}: identical hits, new and fourth pass: {same} of {}",
            planted.len()
        );
    }
    index.set_exhaustive(cfg.exhaustive);
    mocapdb::search::set_old_path(false);
    Ok(out)
}

/// Runs the whole benchmark; `progress` gets a line per stage.
pub fn run(
    model_bytes: &[u8],
    takes: &[Take],
    classes: Option<&HashMap<String, String>>,
    cfg: &BenchConfig,
    progress: &dyn Fn(&str),
) -> Result<BenchReport> {
    std::fs::create_dir_all(&cfg.workdir)?;
    progress("indexing the takes");
    let (index, ids, build_seconds) = build_at(
        &cfg.workdir.join("main"),
        model_bytes,
        &cfg.config,
        takes,
        (cfg.feature_fps, &cfg.features),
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
        let q = evaluate_dtw(&index, takes, &planted[..n], cfg.dtw_warp)?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use mocapdb::formats;
    use std::path::PathBuf;

    fn sample_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample")
    }

    /// The benchmark runs end to end on the bundled BVH sample (planted queries and DTW).
    #[test]
    fn bench_search_runs_on_the_sample() {
        let files = formats::collect_inputs(&[sample_dir().join("bvh")]).unwrap();
        let takes: Vec<_> = files.iter().map(|p| formats::load(p).unwrap()).collect();
        let model = train_model(&takes).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let cfg = BenchConfig {
            queries: 20,
            dtw_queries: 5,
            variants: false,
            workdir: dir.path().to_path_buf(),
            ..Default::default()
        };
        let r = run(&model, &takes, None, &cfg, &|_| {}).unwrap();
        assert_eq!(r.planted[0].queries, 20);
        assert!(r.planted[0].recall_at_5 >= 0.8, "{:?}", r.planted[0]);
        assert!(r.dtw.as_ref().unwrap().recall_at_1 >= 0.8);
    }

    /// Quality on the real BVH set, when ../shared is there.
    #[test]
    fn planted_queries_on_the_cmu_bvh_set() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/cmu/bvh");
        if !root.exists() {
            eprintln!("skipped: {} not found", root.display());
            return;
        }
        let files = formats::collect_inputs(&[root]).unwrap();
        let takes: Vec<_> = files.iter().map(|p| formats::load(p).unwrap()).collect();
        let model = train_model(&takes).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let cfg = BenchConfig {
            queries: 100,
            dtw_queries: 0,
            variants: false,
            workdir: dir.path().to_path_buf(),
            ..Default::default()
        };
        let r = run(&model, &takes, None, &cfg, &|_| {}).unwrap();
        let q = &r.planted[0];
        assert!(q.recall_at_1 >= 0.9 && q.recall_at_5 >= 0.95, "{q:?}");
    }
}
