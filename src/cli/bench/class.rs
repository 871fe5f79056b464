//! Class retrieval: CMU trials labelled walk / run / other from `MANIFEST.md`.

use super::{planted::*, report::*};
use anyhow::Result;
use mocapdb::search::dtw;
use mocapdb::search::refine::RefineParams;
use mocapdb::search::{Hit, SearchParams};
use mocapdb::store::TakeId;
use mocapdb::take::Take;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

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
pub(super) fn class_precision(hits: &[Hit], class_of_id: &HashMap<TakeId, &str>, c: &str) -> f64 {
    hits.iter()
        .take(5)
        .filter(|h| class_of_id.get(&h.take) == Some(&c))
        .count() as f64
        / 5.0
}

pub(super) fn class_retrieval(
    takes: &[Take],
    classes: &HashMap<String, String>,
    cfg: &BenchConfig,
) -> Result<Option<ClassReport>> {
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
        (cfg.feature_fps, &cfg.features),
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
    let d = index.feature_spec().dims();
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
        let ranked = dtw::search(&qt, &refs, d, cfg.dtw_warp);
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
    for &w in &cfg.window_sweep {
        configs.push((
            format!("index + refine, {w} window candidates"),
            RefineParams {
                window_candidates: w,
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
