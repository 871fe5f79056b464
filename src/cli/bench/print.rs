//! The text reports of `mocapdb bench-search`.

use super::*;
use std::io::{self, Write};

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

fn refine_line(r: &RefineSummary) -> String {
    format!(
        "refine: filter {:.2}/{:.2} ms (of it windows {:.2}/{:.2}, sketches {:.2}/{:.2}), refine {:.2}/{:.2} ms (median/p99); {:.1} candidates ({:.1} from windows, {:.1} from sketches, {:.0} sketch cells), {:.1} regions, {:.1} aligned, {:.1}% pruned by the envelope bound, {:.1}% abandoned early, {:.1}% of the DP cells; {:.0} query rows{}{}",
        r.filter.median_ms,
        r.filter.p99_ms,
        r.window.median_ms,
        r.window.p99_ms,
        r.sketch.median_ms,
        r.sketch.p99_ms,
        r.refine.median_ms,
        r.refine.p99_ms,
        r.mean_candidates,
        r.mean_window_candidates,
        r.mean_sketch_candidates,
        r.mean_sketch_cells,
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

pub(super) fn print_report(stdout: &mut dyn Write, r: &BenchReport) -> io::Result<()> {
    writeln!(stdout,
        "{} takes, {} frames, model with {} leaves; indexed in {:.2} s: {} postings, {:.1} MB on disk",
        r.takes,
        r.frames,
        r.leaves,
        r.build_seconds,
        r.store.postings,
        r.store.disk_bytes as f64 / 1e6
    )?;
    writeln!(
        stdout,
        "planted queries ({}):",
        r.planted.first().map_or(0, |q| q.queries)
    )?;
    for q in &r.planted {
        writeln!(stdout, "  {}", quality_line(q))?;
        if let Some(rs) = &q.refine {
            writeln!(stdout, "    {}", refine_line(rs))?;
        }
    }
    if let Some(q) = r.planted.first() {
        for m in &q.misses {
            writeln!(stdout, "    miss: {m}")?;
        }
    }
    if let Some(d) = &r.dtw {
        writeln!(stdout,
            "  {:<46} recall@1 {:.3}  recall@5 {:.3}  top-1 IoU {:.2}  {:.1}/{:.1} ms (median/p99) over {} queries; index is {:.0}x faster (median)",
            d.method,
            d.recall_at_1,
            d.recall_at_5,
            d.mean_iou_top1,
            d.latency.median_ms,
            d.latency.p99_ms,
            d.queries,
            r.speedup_median
        )?;
    }
    if !r.variants.is_empty() {
        writeln!(stdout, "signature rules (finest level only):")?;
        for v in &r.variants {
            writeln!(stdout,
                "  {:<38} {:>6.1} symbols/1000 frames  recall@1 {:.3}  recall@5 {:.3}  IoU {:.2}  query {:.1} symbols",
                v.name,
                v.symbols_per_1000_frames,
                v.quality.recall_at_1,
                v.quality.recall_at_5,
                v.quality.mean_iou_top1,
                v.quality.mean_query_symbols
            )?;
        }
    }
    if let Some(c) = &r.class {
        writeln!(stdout,
            "class retrieval: {} takes indexed, {} queries from {} other takes: precision@5 {:.3} (DTW {:.3}); {:.2} ms vs DTW {:.1} ms median",
            c.indexed_takes,
            c.queries,
            c.query_takes,
            c.precision_at_5,
            c.dtw_precision_at_5,
            c.latency.median_ms,
            c.dtw_latency.median_ms
        )?;
        for ((name, n, p), (_, _, dp)) in c.per_class.iter().zip(&c.dtw_per_class) {
            writeln!(
                stdout,
                "  {name:<6} {n:>3} queries  precision@5 {p:.3} (DTW {dp:.3})"
            )?;
        }
        for m in &c.refined {
            let per: Vec<String> = m
                .per_class
                .iter()
                .map(|(n, _, p)| format!("{n} {p:.3}"))
                .collect();
            writeln!(stdout,
                "  {:<40} precision@5 {:.3} ({})  {:.2}/{:.2} ms, with preparation {:.2}/{:.2} ms (median/p99)",
                m.method,
                m.precision_at_5,
                per.join(", "),
                m.latency.median_ms,
                m.latency.p99_ms,
                m.total_latency.median_ms,
                m.total_latency.p99_ms
            )?;
            writeln!(stdout, "    {}", refine_line(&m.summary))?;
        }
    }
    if let Some(s) = &r.scale {
        writeln!(
            stdout,
            "scale: {} frames in {} takes, indexed in {:.1} s: {} postings, {:.1} MB on disk",
            s.frames,
            s.takes,
            s.build_seconds,
            s.store.postings,
            s.store.disk_bytes as f64 / 1e6
        )?;
        writeln!(stdout, "  {}", quality_line(&s.quality))?;
        for m in &s.quality.slowest {
            writeln!(stdout, "    slow: {m}")?;
        }
        if let Some(q) = &s.refined {
            writeln!(stdout, "  {}", quality_line(q))?;
            if let Some(rs) = &q.refine {
                writeln!(stdout, "    {}", refine_line(rs))?;
            }
            for m in &q.slowest {
                writeln!(stdout, "    slow: {m}")?;
            }
        }
        writeln!(
            stdout,
            "  feature trajectories in memory: {} takes, {:.1} MB",
            s.feature_memory.0,
            s.feature_memory.1 as f64 / 1e6
        )?;
        writeln!(stdout, "  {}", quality_line(&s.sled_quality))?;
        for q in &s.alternation {
            writeln!(stdout, "  alternating: {}", quality_line(q))?;
            for m in q.slowest.iter().take(2) {
                writeln!(stdout, "    slow: {m}")?;
            }
        }
        writeln!(
            stdout,
            "  window lists: {:?}; preload {:.1} s, lists alone {:.1} s; RSS after preload {:.0} MB",
            s.lists.ann,
            s.lists.preload_seconds,
            s.lists.ann_build_seconds,
            s.lists.rss_after_preload as f64 / 1e6
        )?;
        writeln!(
            stdout,
            "  window candidates: the lists return {:.3} of the exact scan's takes; {:.2}/{:.2} ms by the lists, {:.2}/{:.2} ms exact (median/p99); DTW's top 5 among the refined candidates: {}",
            s.lists.window_recall,
            s.lists.window_ann_latency.median_ms,
            s.lists.window_ann_latency.p99_ms,
            s.lists.window_exact_latency.median_ms,
            s.lists.window_exact_latency.p99_ms,
            (s.dtw_top5_in_candidates)
                .map_or("-".into(), |v| format!("{v:.3} ({} queries)", s.dtw_top5_queries))
        )?;
        writeln!(
            stdout,
            "  recall@1 counting augmented copies of the source: {:.3}{}",
            s.family_recall_at_1,
            s.refined_family_recall_at_1
                .map(|r| format!(" (refined {r:.3})"))
                .unwrap_or_default()
        )?;
        writeln!(
            stdout,
            "  DTW over all {} frames: {:.0} ms median over {} queries: the index is {:.0}x faster",
            s.frames, s.dtw_latency.median_ms, s.dtw_queries, s.speedup_median
        )?;
    }
    Ok(())
}

/// The cross-source runs and their pooled figures.
/// A refined method's candidate search and refine step, `; filter a/b ms, refine c/d ms`.
/// A cross-source method's precision, hits and latency, the start of its report line.
fn method_row(m: &super::cross::CrossMethod) -> String {
    format!(
        "  {:<58} precision@5 {:.3} (of the hits returned {:.3})  hits CMU {:.2} / Bandai {:.2} of 5 (relevant {:.2} / {:.2})  {:.2}/{:.2} ms, with preparation {:.2}/{:.2} ms (median/p99)",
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
    )
}

/// How much of DTW's top 5 the method's candidates held, when measured.
fn candidates(m: &super::cross::CrossMethod) -> String {
    m.candidate_recall.map_or(String::new(), |r| {
        format!("; candidates hold {r:.3} of DTW's top 5")
    })
}

fn split(m: &super::cross::CrossMethod) -> String {
    match (&m.filter, &m.refine) {
        (Some(f), Some(r)) => format!(
            "; candidate search {:.2}/{:.2} ms, refine step {:.2}/{:.2} ms",
            f.median_ms, f.p99_ms, r.median_ms, r.p99_ms
        ),
        _ => String::new(),
    }
}

pub(super) fn print_cross(
    stdout: &mut dyn Write,
    c: &CrossResult,
    each_style: bool,
) -> io::Result<()> {
    let (runs, pooled) = (&c.runs[..], &c.pooled[..]);
    for c in runs {
        writeln!(
            stdout,
            "cross-source class retrieval, {}; query styles {:?}, labels {}:",
            c.rate,
            c.query_styles,
            if c.query_contents.is_empty() {
                "all".to_string()
            } else {
                c.query_contents.join(",")
            }
        )?;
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
        writeln!(stdout,
            "  database {} takes, {} frames: {}; {} unlabelled; {} input takes held out; {} takes resampled",
            c.database_takes,
            c.database_frames,
            sources.join(", "),
            c.unlabelled_takes,
            c.held_out_takes,
            c.resampled_takes
        )?;
        writeln!(stdout,
            "  model on the database takes: {} leaves, principal {}; trained in {:.1} s, indexed in {:.1} s; {} queries, {} frames",
            c.leaves,
            c.principal_markers.join(" "),
            c.train_seconds,
            c.build_seconds,
            c.queries,
            c.query_frames
        )?;
        if let Some(o) = c.source_offset_mm {
            let per: Vec<String> = c
                .source_offset_by_marker_mm
                .iter()
                .map(|(m, d)| format!("{m} {d:.0}"))
                .collect();
            writeln!(stdout,
                "  CMU and Bandai mean poses {o:.0} mm apart (RMS over principal markers; {}); leaves used: CMU {}, Bandai {}, both {}; query frames in leaves CMU frames use {:.1}%, Bandai {:.1}%",
                per.join(", "),
                c.leaves_used_cmu,
                c.leaves_used_bandai,
                c.leaves_shared,
                100.0 * c.query_frames_in_cmu_leaves,
                100.0 * c.query_frames_in_bandai_leaves
            )?;
        }
        for m in [&c.ours, &c.dtw, &c.refined] {
            let short = if m.short_answers > 0 {
                format!("; {} queries with fewer than 5 hits", m.short_answers)
            } else {
                String::new()
            };
            writeln!(
                stdout,
                "{}{}{}{short}",
                method_row(m),
                candidates(m),
                split(m)
            )?;
        }
        tag_rows(stdout, &c.tags, &c.per_label)?;
        for l in &c.per_label {
            writeln!(stdout,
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
            )?;
        }
        let show = |hits: &[CrossHit]| {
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
        for q in c.per_query.iter().filter(|_| !each_style) {
            let rank = |r: Option<usize>| r.map_or("-".to_string(), |r| r.to_string());
            writeln!(stdout,
                "    {} ({}, {} frames): first CMU take at rank {} of our first {} hits, {} of DTW's (first CMU {}: {}); DTW cost best {:.0}, best CMU {}",
                q.name,
                q.label,
                q.frames,
                rank(q.ours_first_cmu),
                CROSS_DEPTH,
                rank(q.dtw_first_cmu),
                q.label,
                rank(q.dtw_first_relevant_cmu),
                q.dtw_best_cost,
                q.dtw_best_cmu_cost.map_or("-".to_string(), |c| format!("{c:.0}"))
            )?;
            writeln!(stdout, "      ours: {}", show(&q.ours))?;
            writeln!(stdout, "      DTW:  {}", show(&q.dtw))?;
            writeln!(stdout, "      refined: {}", show(&q.refined))?;
        }
    }
    for p in pooled {
        writeln!(stdout,
            "cross-source class retrieval pooled over {} held-out styles ({} runs, one model and index each), {}: {} queries; CMU and Bandai mean poses {} apart, {:.1}% of query frames in leaves CMU frames use",
            p.styles.len(),
            p.per_style.len(),
            p.rate,
            p.queries,
            p.source_offset_mm.map_or("-".to_string(), |o| format!("{o:.0} mm")),
            100.0 * p.query_frames_in_cmu_leaves
        )?;
        for m in [&p.ours, &p.dtw, &p.refined] {
            writeln!(
                stdout,
                "{}; {} queries with fewer than 5 hits{}{}",
                method_row(m),
                m.short_answers,
                candidates(m),
                split(m)
            )?;
        }
        tag_rows(stdout, &p.tags, &p.per_label)?;
        for l in &p.per_label {
            writeln!(stdout,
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
            )?;
        }
        let styles: Vec<String> = p
            .per_style
            .iter()
            .map(|(s, n, o, d, r)| format!("{s} {n}: {o:.2}/{d:.2}/{r:.2}"))
            .collect();
        writeln!(
            stdout,
            "    per style (queries: index/DTW/refined precision@5): {}",
            styles.join(", ")
        )?;
    }
    Ok(())
}

/// The tag-suggestion figures of a cross-source run: overall, then per label.
fn tag_rows(
    stdout: &mut dyn Write,
    t: &super::cross::TagFigures,
    per_label: &[super::cross::CrossLabel],
) -> io::Result<()> {
    writeln!(
        stdout,
        "  suggested tags ({} queries, the database tagged by label): top-1 accuracy {:.3} (1-nearest-neighbour DTW {:.3}), median {:.1} ms, p99 {:.1} ms per take",
        t.queries, t.accuracy, t.dtw_1nn_accuracy, t.latency.median_ms, t.latency.p99_ms
    )?;
    let per: Vec<String> = per_label
        .iter()
        .map(|l| format!("{} {:.2}/{:.2}", l.label, l.suggest_top1, l.dtw_1nn_top1))
        .collect();
    writeln!(
        stdout,
        "    per label (suggested/DTW 1-NN): {}",
        per.join(", ")
    )
}
