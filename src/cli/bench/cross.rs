//! Cross-source class retrieval ([`cross_source`]): whole takes of one studio's style as
//! queries against a database of other sources and of the studio's other styles.

use super::{labels::*, planted::*, report::*};
use anyhow::Result;
use mocapdb::augment;
use mocapdb::model::{self};
use mocapdb::search::dtw;
use mocapdb::search::refine::{self, RefineParams};
use mocapdb::search::SearchParams;
use mocapdb::store::{normalise_tags, IndexConfig, TakeId};
use mocapdb::take::Take;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::HashMap;
use std::ops::Range;
use std::path::PathBuf;
use std::time::Instant;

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
    /// What a feature row holds beside the principal features.
    pub features: mocapdb::search::features::FeatureOptions,
    /// Parts of the body the refined search compares alone (empty: the whole body).
    pub parts: Vec<String>,
    /// The DTW baseline's warp weight ([`dtw::PLAIN`]: plain DTW).
    pub dtw_warp: f32,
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
            feature_fps: refine::FEATURE_FPS,
            features: Default::default(),
            parts: Vec::new(),
            dtw_warp: dtw::PLAIN,
            workdir: std::env::temp_dir(),
        }
    }
}

/// Hits ranked at most this deep: precision@5.
const CROSS_K: usize = 5;
/// How deep the index is asked for the rank of the first CMU take.
pub const CROSS_DEPTH: usize = 50;

/// The principal features grouped by marker: `(label, columns of the principal trajectory)`.
pub(super) fn principal_features_by_marker(model: &model::Model) -> Vec<(String, Vec<usize>)> {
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
    /// The refined search's candidate search (index and windows) and refine step (ms).
    pub refined_filter_ms: f64,
    pub refined_refine_ms: f64,
    /// Rank of the first CMU take among the index's first [`CROSS_DEPTH`] hits.
    pub ours_first_cmu: Option<usize>,
    /// Rank of the first CMU take, and of the first CMU take of the query's label, in DTW's
    /// ranking of every database take.
    pub dtw_first_cmu: Option<usize>,
    pub dtw_first_relevant_cmu: Option<usize>,
    /// DTW's cost (per query frame) of its best match and of its best CMU match.
    pub dtw_best_cost: f64,
    pub dtw_best_cmu_cost: Option<f64>,
    /// The best tag the service suggests for the query ([`Index::suggest`], the database takes
    /// tagged by their labels), and the time it took, classification included (ms).
    pub suggested: Option<String>,
    pub suggest_ms: f64,
    /// The label of DTW's nearest take (1-nearest-neighbour DTW classification).
    pub dtw_nearest: Option<String>,
}

/// Tags for new takes: the service's top suggestion against 1-nearest-neighbour DTW.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TagFigures {
    pub queries: usize,
    /// Queries whose top suggestion is their label.
    pub accuracy: f64,
    /// Queries whose DTW-nearest take carries their label.
    pub dtw_1nn_accuracy: f64,
    /// Time per query of the suggestion, classification included.
    pub latency: Latency,
}

/// [`TagFigures`] of `queries`.
fn tag_stats(queries: &[&CrossQuery]) -> TagFigures {
    let n = queries.len().max(1) as f64;
    let hit = |q: &CrossQuery, tag: &Option<String>| tag.as_deref() == Some(q.label.as_str());
    TagFigures {
        queries: queries.len(),
        accuracy: queries.iter().filter(|q| hit(q, &q.suggested)).count() as f64 / n,
        dtw_1nn_accuracy: queries.iter().filter(|q| hit(q, &q.dtw_nearest)).count() as f64 / n,
        latency: Latency::of(queries.iter().map(|q| q.suggest_ms).collect()),
    }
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
    /// Refined: the candidate search and the refine step.
    pub filter: Option<Latency>,
    pub refine: Option<Latency>,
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
    /// Top suggested tag and DTW's nearest take: share of the queries they label right.
    pub suggest_top1: f64,
    pub dtw_1nn_top1: f64,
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
    pub tags: TagFigures,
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
    pub tags: TagFigures,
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
        filter: (which == Method::Refined).then(|| lat(&|q| q.refined_filter_ms)),
        refine: (which == Method::Refined).then(|| lat(&|q| q.refined_refine_ms)),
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
                suggest_top1: mean(&|q| f64::from(q.suggested.as_deref() == Some(l))),
                dtw_1nn_top1: mean(&|q| f64::from(q.dtw_nearest.as_deref() == Some(l))),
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
) -> Result<CrossResult> {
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
                tags: tag_stats(&all),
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
) -> Result<Vec<CrossReport>> {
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
) -> Result<CrossReport> {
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
    let (index, ids, build_seconds) = build_at(
        &dir,
        &model_bytes,
        &cfg.config,
        &db_takes,
        (cfg.feature_fps, &cfg.features),
    )?;
    let of_id: HashMap<TakeId, usize> = ids.iter().enumerate().map(|(j, &id)| (id, j)).collect();
    // Every database take tagged by its label, for the tag suggestions.
    for (j, &id) in ids.iter().enumerate() {
        if let Some(Ok(tags)) = meta(j).label.clone().map(|l| normalise_tags([l])) {
            index.store().update_tags(id, |_| Ok(tags))?;
        }
    }
    let d = index.feature_spec().dims();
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
        let ranked = dtw::search(&qt, &refs, d, cfg.dtw_warp);
        let (dtw_ms, dtw_total_ms) = (ms(t1), ms(t0));
        let rparams = SearchParams {
            refine: Some(RefineParams {
                parts: index.parts_of(&cfg.parts)?,
                align: cfg.refine.align || !cfg.parts.is_empty(),
                ..cfg.refine.clone()
            }),
            ..params.clone()
        };
        let (rres, refined_ms, refined_total_ms) = timed_search(&index, q, &rparams)?;
        let t0 = Instant::now();
        let sq = index.query_of_take(q, None)?;
        let suggested = index
            .suggest(
                (&index.signatures(&sq.leaves), &sq.features),
                CROSS_K,
                None,
                rparams.refine.clone().expect("refined"),
            )?
            .suggestions
            .into_iter()
            .next()
            .map(|s| s.tag);
        let suggest_ms = ms(t0);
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
            refined_filter_ms: rres.stats.filter_ms.unwrap_or(0.0),
            refined_refine_ms: rres.stats.refine.as_ref().map_or(0.0, |r| r.ms),
            ours_first_cmu,
            dtw_first_cmu: first_cmu(false),
            dtw_first_relevant_cmu: first_cmu(true),
            dtw_best_cost: ranked.first().map_or(f64::NAN, |r| f64::from(r.1)),
            dtw_best_cmu_cost: ranked
                .iter()
                .find(|r| meta(r.0).source == Source::Cmu)
                .map(|r| f64::from(r.1)),
            suggested,
            suggest_ms,
            dtw_nearest: ranked.first().and_then(|r| meta(r.0).label.clone()),
        });
    }

    let all: Vec<&CrossQuery> = per_query.iter().collect();
    let ours = method_stats(&all, Method::Ours);
    let dtw_m = method_stats(&all, Method::Dtw);
    let refined_m = method_stats(&all, Method::Refined);
    let tags = tag_stats(&all);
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
        tags,
        per_label,
        per_query,
    };
    drop(index);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(report)
}

#[cfg(test)]
mod tests;
