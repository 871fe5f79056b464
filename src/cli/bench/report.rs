//! The reports of `mocapdb bench-search` and its configuration.

use super::cross::*;
use mocapdb::search::dtw;
use mocapdb::search::features::FeatureOptions;
use mocapdb::search::refine::{self, RefineParams, RefineStats};
use mocapdb::signature::SignatureParams;
use mocapdb::store::{IndexConfig, StoreStats};
use serde::Serialize;
use std::path::PathBuf;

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
    /// What a feature row holds beside the principal features (counterparts, heading).
    pub features: FeatureOptions,
    /// Candidate counts the class retrieval also tries refinement with.
    pub candidate_sweep: Vec<usize>,
    /// Window-candidate counts the class retrieval also tries refinement with.
    pub window_sweep: Vec<usize>,
    /// The DTW baseline's warp weight ([`dtw::PLAIN`]: plain DTW).
    pub dtw_warp: f32,
    /// How the window lists are built and searched at scale (issue 28).
    pub ann: mocapdb::search::ann::AnnConfig,
    /// Folder for the benchmark's stores.
    pub workdir: PathBuf,
    /// Verify every candidate region and read every posting list (the search before issue
    /// 28's third pass: the same answers, for measuring; `Index::set_exhaustive`).
    pub exhaustive: bool,
    /// At scale, also search best first and exhaustively in turn (two passes each, one
    /// process and store), from sled and preloaded.
    pub alternate: bool,
    /// At scale, the DTW queries' costs computed as each take is made (no trajectories kept,
    /// no DTW latency measured).
    pub scale_dtw_streamed: bool,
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
            feature_fps: refine::FEATURE_FPS,
            features: FeatureOptions::default(),
            candidate_sweep: vec![16, 32, 128],
            window_sweep: Vec::new(),
            dtw_warp: dtw::PLAIN,
            ann: Default::default(),
            workdir: std::env::temp_dir(),
            exhaustive: false,
            alternate: false,
            scale_dtw_streamed: false,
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
    /// Of them from the window descriptors, and the time of their scan (ms).
    pub mean_window_candidates: f64,
    pub window: Latency,
    /// Of them from the sketches, the time of their alignment (ms) and its DP cells.
    pub mean_sketch_candidates: f64,
    pub sketch: Latency,
    pub mean_sketch_cells: f64,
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
    pub(super) fn of(
        params: &RefineParams,
        stats: &[RefineStats],
        filter_ms: Vec<f64>,
    ) -> RefineSummary {
        let n = stats.len().max(1) as f64;
        let sum = |f: &dyn Fn(&RefineStats) -> f64| stats.iter().map(f).sum::<f64>();
        let regions = sum(&|s| s.regions as f64).max(1.0);
        RefineSummary {
            params: Some(params.clone()),
            filter: Latency::of(filter_ms),
            refine: Latency::of(stats.iter().map(|s| s.ms).collect()),
            mean_candidates: sum(&|s| s.candidates as f64) / n,
            mean_window_candidates: sum(&|s| s.window_candidates as f64) / n,
            window: Latency::of(stats.iter().map(|s| s.window_ms).collect()),
            mean_sketch_candidates: sum(&|s| s.sketch_candidates as f64) / n,
            sketch: Latency::of(stats.iter().map(|s| s.sketch_ms).collect()),
            mean_sketch_cells: sum(&|s| s.sketch_cells as f64) / n,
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
pub(super) fn recall_of<T: Ord>(truth: &[T], candidates: &[T]) -> f64 {
    if truth.is_empty() {
        return 1.0;
    }
    truth
        .iter()
        .filter(|t| candidates.binary_search(t).is_ok())
        .count() as f64
        / truth.len() as f64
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
    /// The same with refinement.
    pub refined_family_recall_at_1: Option<f64>,
    pub dtw_queries: usize,
    pub dtw_latency: Latency,
    pub speedup_median: f64,
    /// The window lists at scale (issue 28).
    pub lists: ListsFigures,
    /// Of DTW's top 5 takes, the share among the refined search's candidates (DTW queries).
    pub dtw_top5_in_candidates: Option<f64>,
    /// The queries of that share.
    pub dtw_top5_queries: usize,
    /// `--alternate`: the passes in the order run (each's method says which).
    pub alternation: Vec<Quality>,
}

/// The window lists at scale (issue 28).
#[derive(Debug, Clone, Default, Serialize)]
pub struct ListsFigures {
    /// The window lists after the preload, and the preload's time (postings, descriptors and
    /// lists) and the lists' build alone (s).
    pub ann: Option<mocapdb::search::ann::AnnStats>,
    pub preload_seconds: f64,
    pub ann_build_seconds: f64,
    /// Per query, the share of the exact scan's window candidates the lists return (mean).
    pub window_recall: f64,
    /// The window candidates' time by the lists and by the exact scan, per query.
    pub window_ann_latency: Latency,
    pub window_exact_latency: Latency,
    /// The process's resident memory after the preload (bytes; `VmRSS`).
    pub rss_after_preload: u64,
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
