//! `mocapdb compress` and `mocapdb decompress`: §5.1 compression with a guaranteed error bound.

use anyhow::{bail, Context, Result};
use mocapdb::codec::{self, BaselineStats, CodecStats, EncodeOptions, Entropy, LeafSearch};
use mocapdb::formats::c3d;
use mocapdb::model::artifact;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// CPU seconds every thread of this process has run so far (`CLOCK_PROCESS_CPUTIME_ID`).
fn process_cpu_seconds() -> Result<f64> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a live timespec the call writes; the clock id is a constant.
    if unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) } != 0 {
        bail!("clock_gettime(CLOCK_PROCESS_CPUTIME_ID) failed");
    }
    Ok(ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
}

#[derive(clap::Args)]
pub struct CompressArgs {
    #[command(flatten)]
    pub import: super::ImportArgs,
    /// Model file written by `mocapdb train`; decompressing needs the same model.
    #[arg(long, short)]
    pub model: PathBuf,
    /// The take: a C3D, BVH or AMC file with the model's markers.
    #[arg(long, short)]
    pub input: PathBuf,
    /// Where to write the compressed take.
    #[arg(long, short)]
    pub out: PathBuf,
    /// ε: every decoded frame's RMS per-marker error is at most this (mm); default and maximum:
    /// the model's tolerance.
    #[arg(long)]
    pub tolerance_mm: Option<f64>,
    /// Entropy coder of the sections.
    #[arg(long, value_enum, default_value_t = EntropyArg::Range)]
    pub entropy: EntropyArg,
    /// Encode with the default settings only, instead of searching a few on sample blocks.
    #[arg(long)]
    pub no_search: bool,
    /// Frames from one key frame to the next (each block decodes alone); 0: none. Default
    /// 1024.
    #[arg(long)]
    pub key_interval: Option<usize>,
    /// Leaves the encoder considers per frame: `auto`, `tree` (the tree's own leaf), `all`, or
    /// a number of levels up the tree (the leaves under that ancestor).
    #[arg(long, default_value = "auto", value_parser = parse_leaf_search)]
    pub leaf_search: LeafSearch,
    /// Resample the take to this frame rate (linear interpolation) before compressing it; the
    /// baseline codes the same resampled take.
    #[arg(long)]
    pub fps: Option<f64>,
    /// Take-specific motion vectors to carry (0-32; default: chosen by the encoder).
    #[arg(long)]
    pub extra_vectors: Option<usize>,
    /// After correcting a frame its squared error is at most this fraction of the budget
    /// (0-1; default: chosen by the encoder).
    #[arg(long)]
    pub hysteresis: Option<f64>,
    /// Step of the leaf coefficients (mm; default 2ε or chosen by the encoder).
    #[arg(long)]
    pub coef_mm: Option<f64>,
    /// Step of the per-marker corrections (mm; default 0.9ε or chosen by the encoder).
    #[arg(long)]
    pub residual_mm: Option<f64>,
    /// Drift gain and decay per frame of the carried pose (defaults 0.7 and 0.75).
    #[arg(long)]
    pub velocity_gain: Option<f64>,
    #[arg(long)]
    pub velocity_decay: Option<f64>,
    /// Print one JSON object (the stream's statistics and the baseline's) instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
pub struct DecompressArgs {
    /// The model the take was compressed with.
    #[arg(long, short)]
    pub model: PathBuf,
    /// A file written by `mocapdb compress`.
    #[arg(long, short)]
    pub input: PathBuf,
    /// Where to write the decoded take, as a C3D file.
    #[arg(long, short)]
    pub out: PathBuf,
}

/// Writes `bytes` to a temporary file beside `path`, then renames it over `path`.
pub(super) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp-write");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}

fn parse_leaf_search(s: &str) -> Result<LeafSearch, String> {
    match s {
        "auto" => Ok(LeafSearch::Auto),
        "tree" => Ok(LeafSearch::Tree),
        "all" => Ok(LeafSearch::All),
        n => n
            .parse::<u8>()
            .map(LeafSearch::Neighbourhood)
            .map_err(|_| format!("{n}: auto, tree, all or a number of levels (0-255)")),
    }
}

/// `--entropy`: the codec's entropy coders by their command-line names.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntropyArg {
    /// Adaptive binary range coder.
    Range,
    /// zstd.
    Zstd,
}

pub fn compress(args: CompressArgs) -> Result<()> {
    let entropy = match args.entropy {
        EntropyArg::Range => Entropy::Range,
        EntropyArg::Zstd => Entropy::Zstd,
    };
    let model =
        artifact::load(&args.model).with_context(|| format!("loading {}", args.model.display()))?;
    let opts = args.import.options(Some(&model))?;
    let mut take = mocapdb::import::load(&args.input, &opts)?.take;
    if let Some(fps) = args.fps {
        if !(fps.is_finite() && (1.0..=10_000.0).contains(&fps)) {
            bail!("--fps {fps}: a frame rate from 1 to 10000");
        }
        take = super::bench::cross::resample_to(&take, fps).0;
    }
    let defaults = EncodeOptions::default();
    let opts = EncodeOptions {
        tolerance_mm: args.tolerance_mm,
        entropy,
        search: !args.no_search,
        key_interval: args.key_interval,
        leaf_search: args.leaf_search,
        steps: codec::Steps {
            extra_vectors: args.extra_vectors,
            hysteresis: args.hysteresis,
            coef_mm: args.coef_mm,
            residual_mm: args.residual_mm,
            ..Default::default()
        },
        velocity_gain: args.velocity_gain.unwrap_or(defaults.velocity_gain),
        velocity_decay: args.velocity_decay.unwrap_or(defaults.velocity_decay),
        ..defaults
    };
    let (start, cpu0) = (Instant::now(), process_cpu_seconds()?);
    let enc = codec::encode(&model, &take, &opts)
        .with_context(|| format!("compressing {}", args.input.display()))?;
    let (seconds, cpu_seconds) = (start.elapsed().as_secs_f64(), process_cpu_seconds()? - cpu0);
    write_atomic(&args.out, &enc.bytes)?;
    // Encoded again, as a service encodes its next take with the same model (the model's leaf
    // ranking and fingerprint already built), and decoded once more, alone, for their times.
    let c0 = process_cpu_seconds()?;
    codec::encode(&model, &take, &opts)?;
    let warm_cpu_seconds = process_cpu_seconds()? - c0;
    let (t0, c0) = (Instant::now(), process_cpu_seconds()?);
    codec::decode(&model, &enc.bytes)?;
    let (decode_seconds, decode_cpu_seconds) =
        (t0.elapsed().as_secs_f64(), process_cpu_seconds()? - c0);
    let s = &enc.stats;
    let at_eps = codec::baseline_quantized_delta_zstd(&take, &model.labels, s.tolerance_mm);
    let at_max = codec::baseline_quantized_delta_zstd(&take, &model.labels, s.max_frame_rms_mm);
    let mut out = std::io::stdout().lock();
    if args.json {
        let v = serde_json::json!({
            "input": args.input.display().to_string(),
            "out": args.out.display().to_string(),
            "stats": s,
            "seconds": seconds,
            "frames_per_second": s.frames as f64 / seconds.max(1e-9),
            "cpu_seconds": cpu_seconds,
            "frames_per_cpu_second": s.frames as f64 / cpu_seconds.max(1e-9),
            "warm_cpu_seconds": warm_cpu_seconds,
            "decode_seconds": decode_seconds,
            "decode_cpu_seconds": decode_cpu_seconds,
            "decode_frames_per_second": s.frames as f64 / decode_seconds.max(1e-9),
            "baseline_at_tolerance": at_eps,
            "baseline_at_max_frame_rms": at_max,
        });
        writeln!(out, "{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        print_stats(&mut out, s, seconds, &at_eps, &at_max, &args.out)?;
    }
    Ok(())
}

fn print_stats(
    w: &mut impl Write,
    s: &CodecStats,
    seconds: f64,
    at_eps: &BaselineStats,
    at_max: &BaselineStats,
    out: &Path,
) -> std::io::Result<()> {
    writeln!(
        w,
        "{}: {} frames × {} markers at {} fps compressed to {} bytes ({:.1}:1 against raw f32) in {:.2} s ({:.0} frames/s)",
        s.take,
        s.frames,
        s.markers,
        s.fps,
        s.bytes.total,
        s.ratio,
        seconds,
        s.frames as f64 / seconds.max(1e-9)
    )?;
    writeln!(
        w,
        "  with the model: {:.2}:1 counting the {}-byte model file, {:.2}:1 counting the {} bytes of leaves decoding reads",
        s.ratio_with_model, s.model_bytes, s.ratio_with_decoder_model, s.decoder_model_bytes
    )?;
    writeln!(
        w,
        "  error (decoded, world): max frame RMS {:.3} mm (bound ε = {} mm), overall RMS {:.3} mm",
        s.max_frame_rms_mm, s.tolerance_mm, s.rms_mm
    )?;
    let b = &s.bytes;
    writeln!(
        w,
        "  bytes: header {}, extra vectors {}, missing mask {}, root {}, leaf ids {}, coefficients {}, residual escapes {}, raw escapes {}",
        b.header,
        b.extra_basis,
        b.missing_mask,
        b.root_trajectory,
        b.leaf_ids,
        b.coefficients,
        b.residual_escapes,
        b.raw_escapes
    )?;
    let e = &s.escapes;
    writeln!(
        w,
        "  escapes: {} frames with residual corrections ({} markers), {} frames without root ({} markers), {} frames with extra coefficients; {} resets, {} leaf switches, {} frames beyond ε in their leaf alone",
        e.residual_frames,
        e.residual_markers,
        e.raw_frames,
        e.raw_markers,
        e.extra_coefficient_frames,
        e.resets,
        e.leaf_switches,
        e.leaf_misfit_frames
    )?;
    writeln!(
        w,
        "  baseline (quantised deltas + zstd -19): {} bytes ({:.1}:1) at ε = {} mm; {} bytes ({:.1}:1) at the measured max {:.3} mm",
        at_eps.bytes, at_eps.ratio, at_eps.max_error_mm, at_max.bytes, at_max.ratio, at_max.max_error_mm
    )?;
    writeln!(
        w,
        "  paper's count C·f·k + N·k: {} numbers; {} settings tried; entropy coder {:?}; format {}, a key frame every {} frames",
        s.paper_count, s.candidates, s.entropy, s.format_version, s.key_interval
    )?;
    writeln!(w, "written to {}", out.display())
}

pub fn decompress(args: DecompressArgs) -> Result<()> {
    let is_c3d = args
        .out
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("c3d"));
    if !is_c3d {
        bail!(
            "--out {}: decompress writes a .c3d file",
            args.out.display()
        );
    }
    let model =
        artifact::load(&args.model).with_context(|| format!("loading {}", args.model.display()))?;
    let bytes =
        std::fs::read(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let start = Instant::now();
    let take = codec::decode(&model, &bytes)
        .with_context(|| format!("decompressing {}", args.input.display()))?;
    let seconds = start.elapsed().as_secs_f64();
    write_atomic(&args.out, &c3d::write(&take))?;
    writeln!(
        std::io::stdout().lock(),
        "{}: {} frames × {} markers at {} fps decoded in {:.3} s ({:.0} frames/s), written to {}",
        take.name,
        take.frames(),
        take.points(),
        take.fps,
        seconds,
        take.frames() as f64 / seconds.max(1e-9),
        args.out.display()
    )?;
    Ok(())
}
