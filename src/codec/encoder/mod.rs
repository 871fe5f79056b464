//! [`encode`]: options checked, every frame analysed once ([`prepare`]), the stream's settings
//! chosen ([`search`]), the frames coded ([`frames`]), the stream assembled, and the bound proved
//! by decoding it ([`check_bound`]), whose result [`Encoded`] carries so no caller decodes and
//! measures a second time.

mod corrections;
mod frames;
mod leaves;
mod prepare;
mod search;

use super::decoder::decode;
use super::entropy::{ByteSink, RangeEncoder};
use super::error::CodecError;
use super::geometry::{check_model, Geometry, ModelKey};
use super::options::{EncodeOptions, Entropy};
use super::stats::{paper_count, CodecStats, EscapeStats, PartBytes, StepStats};
use super::syntax::{
    default_drift, derived_steps, Params, FORMAT3_STEPS_OF_TOL, PRE_DRIFT_DEFAULT, PRE_FPS_F32,
    PRE_ORDERS_PACKED, PRE_TOL_F32, SECTIONS, S_COEF, S_LEAF, S_MASK, S_RAW, S_RESID, S_ROOT,
};
use super::{DEFAULT_KEY_INTERVAL, FORMAT_VERSION, MAGIC, MAX_EXTRA, MAX_KEY_INTERVAL};
use crate::framing::{self, HEADER};
use crate::model::Model;
use crate::take::Take;
use frames::Block;
use prepare::{prepare, Prepared};
use rayon::prelude::*;
use std::time::Instant;

/// A stream and what [`encode`] verified of it.
pub struct Encoded {
    /// The compressed take, as [`decode`] reads it.
    pub bytes: Vec<u8>,
    /// What encoding measured of it.
    pub stats: CodecStats,
    /// The stream as decoded to check the bound: the model's labels, the take's name, fps and
    /// missing mask (non-finite samples count as missing), world coordinates (mm).
    pub decoded: Take,
    /// Per frame: RMS per-marker error of `decoded` against the take over the markers present
    /// (world, mm); 0 for a frame with none present. Each is at most the stream's ε.
    pub frame_rms_mm: Vec<f64>,
}

/// Compresses `take` (its markers selected by the model's labels) so that every decoded frame is
/// within ε RMS per marker, then decodes the result to prove it and to measure the errors.
pub fn encode(model: &Model, take: &Take, opts: &EncodeOptions) -> Result<Encoded, CodecError> {
    let start = Instant::now();
    let tol = check_options(model, opts)?;
    let sel = over_model_markers(model, take)?;
    check_model(model)?;
    let g = Geometry::new(model);
    let st = &opts.steps;
    // Root: origin steps a fifth of ε; heading so that a point 0.5 m from the root moves as much.
    // As the stream stores them (f32): the roots and local targets are built with these.
    let s_o = f32_down(step_or(
        "origin step",
        st.origin_mm,
        FORMAT3_STEPS_OF_TOL[1] * tol,
    )?);
    let s_h = f32_down(step_or("heading step", st.heading_rad, s_o / 500.0)?);
    let prep = prepare(&g, &sel, tol, s_o, s_h, opts)?;
    let (base, cap) = base_params(&g, &prep, tol, s_o, s_h, opts)?;
    let coder = Coder {
        g: &g,
        prep: &prep,
        entropy: opts.entropy,
    };
    let settings = if opts.search && prep.frames > 0 {
        search::best_settings(&coder, base, st, cap)
    } else {
        search::Settings {
            params: base,
            candidates: 1,
        }
    };
    let stream = coder.stream(&sel, g.fingerprint(), &settings.params);
    let encode_seconds = start.elapsed().as_secs_f64();
    let checked = check_bound(model, &stream.bytes, &prep, tol)?;
    let stats = codec_stats(&g, &sel, opts, &settings, &stream, &checked, encode_seconds);
    Ok(Encoded {
        bytes: stream.bytes,
        stats,
        decoded: checked.decoded,
        frame_rms_mm: checked.frame_rms_mm,
    })
}

/// ε for this stream (at most the model's) after checking the options that are not steps.
fn check_options(model: &Model, opts: &EncodeOptions) -> Result<f64, CodecError> {
    let model_tol = model.params.tolerance_mm;
    let tol = opts.tolerance_mm.unwrap_or(model_tol);
    if !(tol.is_finite() && tol > 0.0) || tol > model_tol {
        return Err(CodecError::InvalidOptions(format!(
            "tolerance {tol} mm: must be positive and at most the model's ε = {model_tol} mm"
        )));
    }
    let ok = |v: f64, lo: f64, hi: f64| v.is_finite() && (lo..=hi).contains(&v);
    if !(ok(opts.velocity_gain, 0.0, 16.0)
        && ok(opts.velocity_decay, 0.0, 1.0)
        && ok(opts.velocity_lag, 0.0, 1e6)
        && ok(opts.leaf_stickiness, 1.0, f64::MAX))
    {
        return Err(CodecError::InvalidOptions(
            "velocity gain in [0, 16], decay in [0, 1], lag in [0, 1e6], leaf stickiness ≥ 1"
                .into(),
        ));
    }
    if opts.key_interval.is_some_and(|k| k > MAX_KEY_INTERVAL) {
        return Err(CodecError::InvalidOptions(format!(
            "key interval {} frames: at most {MAX_KEY_INTERVAL} (0: none)",
            opts.key_interval.unwrap_or(0)
        )));
    }
    Ok(tol)
}

/// The take's points in the model's marker order; its fps a number, its frames countable in the
/// stream's u32.
fn over_model_markers(model: &Model, take: &Take) -> Result<Take, CodecError> {
    if !take.fps.is_finite() {
        return Err(CodecError::Unrepresentable(format!(
            "{}: fps {} is not a number",
            take.name, take.fps
        )));
    }
    let sel = take
        .select(&model.labels)
        .map_err(|lacking| CodecError::MissingMarkers {
            take: take.name.clone(),
            lacking,
        })?;
    if sel.frames() > u32::MAX as usize {
        return Err(CodecError::Unrepresentable("more than 2^32 frames".into()));
    }
    Ok(sel)
}

/// The settings before any search: the given steps, else defaults from ε; and the largest
/// correction step that still bounds every marker by ε after f32 rounding.
fn base_params(
    g: &Geometry,
    prep: &Prepared,
    tol: f64,
    s_o: f64,
    s_h: f64,
    opts: &EncodeOptions,
) -> Result<(Params, f64), CodecError> {
    let st = &opts.steps;
    let ulp = f32_spacing(prep.max_abs + 10.0 * tol);
    let cap = 2.0 / 3f64.sqrt() * (tol - 2.0 * 3f64.sqrt() * ulp);
    if cap <= 0.0 {
        return Err(CodecError::Unrepresentable(format!(
            "ε = {tol} mm is below the f32 resolution of coordinates up to {:.0} mm",
            prep.max_abs
        )));
    }
    let k_max = match st.extra_vectors {
        Some(k) if k > MAX_EXTRA => {
            return Err(CodecError::InvalidOptions(format!(
                "at most {MAX_EXTRA} extra vectors"
            )))
        }
        Some(k) => k,
        None => 0,
    };
    let key_interval = match opts.key_interval {
        None => DEFAULT_KEY_INTERVAL,
        Some(0) => prep.frames.max(1),
        Some(k) => k,
    };
    let base = Params {
        version: FORMAT_VERSION,
        key_interval: key_interval.clamp(1, prep.frames.max(1)),
        tolerance: tol,
        s_c: step_or(
            "coefficient step",
            st.coef_mm,
            FORMAT3_STEPS_OF_TOL[0] * tol,
        )?,
        s_o,
        s_h,
        s_r: step_or(
            "residual step",
            st.residual_mm,
            FORMAT3_STEPS_OF_TOL[2] * tol,
        )?
        .min(cap),
        s_w: step_or("raw step", st.raw_mm, cap)?.min(cap),
        s_e: step_or("extra step", st.extra_mm, FORMAT3_STEPS_OF_TOL[3] * tol)?,
        beta: opts.velocity_gain,
        gamma: opts.velocity_decay,
        lag: opts.velocity_lag,
        coef_order: 2,
        root_order: prepare::ROOT_ORDER,
        extra_order: 2,
        extra_k: k_max.min(prep.extra.len() / g.f.max(1)),
        hysteresis: st.hysteresis.unwrap_or(DEFAULT_HYSTERESIS),
    }
    .stored();
    if !(0.0..=1.0).contains(&base.hysteresis) {
        return Err(CodecError::InvalidOptions(
            "hysteresis must be in [0, 1]".into(),
        ));
    }
    Ok((base, cap))
}

/// After correcting a frame, its squared error is at most this fraction of the budget, unless
/// the caller or the search says otherwise. 1: correct only as far as the bound needs (with
/// format 3's warming contexts this beat 0.5, 0.7 and 0.85 on every set, 10% on the 30 fps
/// Bandai takes: BENCHMARKS.md, "Compression with time, second pass").
const DEFAULT_HYSTERESIS: f64 = 1.0;

/// `v` rounded toward zero to an f32 (how format 2 stores settings): never above `v`, so a step
/// capped for the bound stays within its cap.
pub(super) fn f32_down(v: f64) -> f64 {
    let f = v as f32;
    let f = if (f as f64).abs() > v.abs() {
        f32::from_bits(f.to_bits() - 1)
    } else {
        f
    };
    f as f64
}

impl Params {
    /// The settings as the stream stores them (f32), so that what the encoder measures with is
    /// what the decoder reads.
    pub(super) fn stored(self) -> Params {
        Params {
            s_c: f32_down(self.s_c),
            s_o: f32_down(self.s_o),
            s_h: f32_down(self.s_h),
            s_r: f32_down(self.s_r),
            s_w: f32_down(self.s_w),
            s_e: f32_down(self.s_e),
            beta: f32_down(self.beta),
            gamma: f32_down(self.gamma),
            lag: f32_down(self.lag),
            ..self
        }
    }
}

fn step_or(name: &str, v: Option<f64>, default: f64) -> Result<f64, CodecError> {
    let s = v.unwrap_or(default);
    if !(s.is_finite() && (1e-6..1e9).contains(&s)) {
        return Err(CodecError::InvalidOptions(format!(
            "{name} must be a number in [1e-6, 1e9), got {s}"
        )));
    }
    Ok(s)
}

/// Codes frames of a prepared take with given settings.
struct Coder<'a, 'm> {
    g: &'a Geometry<'m>,
    prep: &'a Prepared,
    entropy: Entropy,
}

/// An assembled stream, its parts' sizes and its escape counts.
struct Stream {
    bytes: Vec<u8>,
    parts: PartBytes,
    escapes: EscapeStats,
}

impl Coder<'_, '_> {
    /// The extra vectors under `p` as the stream stores them, and the geometry with them.
    fn with_extra(&self, p: &Params) -> (Vec<u8>, Geometry<'_>) {
        let (extra_bytes, extra) = quantise_extra(&self.prep.extra, self.g.f, p.extra_k);
        (extra_bytes, self.g.with_extra(extra, true))
    }

    /// Frames `range` coded under `p` from a fresh state (a key frame).
    fn block(&self, ge: &Geometry, p: &Params, range: std::ops::Range<usize>) -> Block {
        match self.entropy {
            Entropy::Range => {
                frames::encode_frames(ge, self.prep, p, range, 1, || RangeEncoder::new(p.version))
            }
            Entropy::Zstd => {
                frames::encode_frames(ge, self.prep, p, range, SECTIONS, || ByteSink(Vec::new()))
            }
        }
    }

    /// Bytes of frames `ranges` coded under `p` (each range from a key frame), and of the extra
    /// vectors: what the setting search compares.
    fn sample_bytes(&self, p: &Params, ranges: &[std::ops::Range<usize>]) -> (usize, usize) {
        let (extra_bytes, ge) = self.with_extra(p);
        let bytes = ranges
            .iter()
            .map(|r| {
                let b = self.block(&ge, p, r.clone());
                match self.entropy {
                    Entropy::Range => b.sections.iter().map(|s| s.len()).sum::<usize>(),
                    Entropy::Zstd => b
                        .sections
                        .iter()
                        .map(|s| zstd::bulk::compress(s, 19).map_or(s.len(), |c| c.len()))
                        .sum(),
                }
            })
            .sum();
        (bytes, extra_bytes.len())
    }

    /// The whole take under `p`, its blocks coded in parallel, assembled.
    fn stream(&self, sel: &Take, fingerprint: u64, p: &Params) -> Stream {
        let (extra_bytes, ge) = self.with_extra(p);
        let n = self.prep.frames;
        let ki = p.key_interval.max(1);
        let blocks: Vec<Block> = (0..n.div_ceil(ki))
            .into_par_iter()
            .map(|b| self.block(&ge, p, b * ki..((b + 1) * ki).min(n)))
            .collect();
        let mut escapes = EscapeStats::default();
        for b in &blocks {
            escapes.add(&b.esc);
        }
        let (bytes, mut parts) = assemble(sel, fingerprint, p, self.entropy, &extra_bytes, blocks);
        parts.extra_basis = extra_bytes.len();
        parts.header -= extra_bytes.len();
        escapes.leaf_misfit_frames = self.prep.leaf_misfit;
        escapes.leaf_switches = self.prep.leaf_switches;
        Stream {
            bytes,
            parts,
            escapes,
        }
    }
}

/// What decoding the finished stream showed.
struct Checked {
    decoded: Take,
    frame_rms_mm: Vec<f64>,
    /// Squared error over every present sample, and their count.
    sse: f64,
    present: usize,
    max_frame_rms_mm: f64,
    decode_seconds: f64,
}

/// Proves the bound: decodes `bytes` and measures every frame against the take's world
/// coordinates; a frame above ε is [`CodecError::BoundViolated`] (a bug, never expected).
fn check_bound(
    model: &Model,
    bytes: &[u8],
    prep: &Prepared,
    tol: f64,
) -> Result<Checked, CodecError> {
    let t0 = Instant::now();
    let decoded = decode(model, bytes)?;
    let decode_seconds = t0.elapsed().as_secs_f64();
    let (m, n) = (model.labels.len(), prep.frames);
    if decoded.frames() != n || decoded.missing != prep.missing {
        return Err(CodecError::Corrupt(
            "internal error: the decoded frames or missing mask differ".into(),
        ));
    }
    let mut frame_rms_mm = vec![0.0f64; n];
    let mut sse = 0.0;
    let mut present = 0usize;
    let mut max_frame = 0.0f64;
    for fr in 0..n {
        let mut e2 = 0.0;
        let mut count = 0usize;
        for j in 0..m {
            if prep.missing[fr * m + j] {
                continue;
            }
            count += 1;
            let i = (fr * m + j) * 3;
            for a in 0..3 {
                let dlt = decoded.positions_mm[i + a] as f64 - prep.world[i + a];
                e2 += dlt * dlt;
            }
        }
        if count == 0 {
            continue;
        }
        sse += e2;
        present += count;
        let rms = (e2 / count as f64).sqrt();
        if rms.is_nan() || rms > tol {
            return Err(CodecError::BoundViolated {
                frame: fr,
                rms_mm: rms,
                tolerance_mm: tol,
            });
        }
        frame_rms_mm[fr] = rms;
        max_frame = max_frame.max(rms);
    }
    Ok(Checked {
        decoded,
        frame_rms_mm,
        sse,
        present,
        max_frame_rms_mm: max_frame,
        decode_seconds,
    })
}

fn step_stats(p: &Params) -> StepStats {
    StepStats {
        coef_mm: p.s_c,
        origin_mm: p.s_o,
        heading_rad: p.s_h,
        residual_mm: p.s_r,
        raw_mm: p.s_w,
        extra_mm: p.s_e,
        extra_vectors: p.extra_k,
        hysteresis: p.hysteresis,
        velocity_gain: p.beta,
        velocity_decay: p.gamma,
        coef_order: p.coef_order,
        root_order: p.root_order,
        extra_order: p.extra_order,
    }
}

fn codec_stats(
    g: &Geometry,
    sel: &Take,
    opts: &EncodeOptions,
    settings: &search::Settings,
    stream: &Stream,
    checked: &Checked,
    encode_seconds: f64,
) -> CodecStats {
    let model = g.model;
    let (m, n) = (model.labels.len(), sel.frames());
    let parts = &stream.parts;
    let raw_f32_bytes = n * m * 12;
    let model_bytes = cached_file_bytes(model, g.key);
    let decoder_model_bytes = model
        .tree
        .leaves
        .iter()
        .map(|l| 4 * (l.mean.len() + l.basis.len()))
        .sum::<usize>()
        + model.labels.iter().map(|l| l.len() + 1).sum::<usize>();
    CodecStats {
        take: sel.name.clone(),
        frames: n,
        markers: m,
        fps: sel.fps,
        tolerance_mm: settings.params.tolerance,
        entropy: opts.entropy,
        leaf_search: opts.leaf_search,
        steps: step_stats(&settings.params),
        escapes: stream.escapes.clone(),
        ratio: raw_f32_bytes as f64 / parts.total as f64,
        ratio_with_model: raw_f32_bytes as f64 / (parts.total + model_bytes) as f64,
        ratio_with_decoder_model: raw_f32_bytes as f64 / (parts.total + decoder_model_bytes) as f64,
        decoder_model_bytes,
        bytes: parts.clone(),
        raw_f32_bytes,
        model_bytes,
        rms_mm: if checked.present > 0 {
            (checked.sse / checked.present as f64).sqrt()
        } else {
            0.0
        },
        max_frame_rms_mm: checked.max_frame_rms_mm,
        present_samples: checked.present,
        paper_count: paper_count(model, n),
        candidates: settings.candidates,
        format_version: settings.params.version,
        key_interval: settings.params.key_interval,
        encode_seconds,
        decode_seconds: checked.decode_seconds,
    }
}

/// [`model_file_bytes`] of the model `key` recognises, remembered for the last few models (it
/// walks every value of the model: 4% of a short take's encode).
fn cached_file_bytes(model: &Model, key: ModelKey) -> usize {
    use std::sync::Mutex;
    static CACHE: Mutex<Vec<(ModelKey, usize)>> = Mutex::new(Vec::new());
    let mut cache = CACHE.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(&(_, b)) = cache.iter().find(|c| c.0 == key) {
        return b;
    }
    let b = model_file_bytes(model);
    if cache.len() >= 8 {
        cache.remove(0);
    }
    cache.push((key, b));
    b
}

/// Size of the model file [`crate::model::artifact::to_bytes`] writes (its 24-byte header and the
/// bincode payload), computed without serialising the model.
fn model_file_bytes(model: &Model) -> usize {
    use bincode::Options;
    24 + bincode::DefaultOptions::new()
        .serialized_size(model)
        .map_or(0, |n| n as usize)
}

/// The spacing of f32 values at magnitude `v`.
fn f32_spacing(v: f64) -> f64 {
    let b = (v.abs().max(1.0) as f32).to_bits();
    (f32::from_bits(b + 1) - f32::from_bits(b)) as f64
}

/// The first `k` extra vectors quantised to i8 with a scale each: (stream bytes, dequantised).
fn quantise_extra(extra: &[f64], f: usize, k: usize) -> (Vec<u8>, Vec<f64>) {
    let k = k.min(extra.len() / f.max(1)).min(MAX_EXTRA);
    let mut bytes = vec![k as u8];
    let mut deq = Vec::with_capacity(k * f);
    for row in extra.chunks_exact(f).take(k) {
        let max = row.iter().fold(0.0f64, |a, &v| a.max(v.abs()));
        let scale = (max / 127.0) as f32;
        bytes.extend_from_slice(&scale.to_bits().to_le_bytes());
        let s = scale as f64;
        for &v in row {
            let q = if s > 0.0 {
                (v / s).round().clamp(-127.0, 127.0) as i8
            } else {
                0
            };
            bytes.push(q as u8);
            deq.push(q as f64 * s);
        }
    }
    (bytes, deq)
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// The payload preamble of format 3 up to the block table (the layout in the module doc).
fn preamble(take: &Take, fingerprint: u64, p: &Params, entropy: Entropy, extra: &[u8]) -> Vec<u8> {
    let mut pre = Vec::new();
    pre.extend_from_slice(&fingerprint.to_le_bytes());
    pre.push(entropy.id());
    let steps = [p.s_c, p.s_o, p.s_h, p.s_r, p.s_w, p.s_e];
    let derived = derived_steps(p.tolerance);
    let mut mask = 0u8;
    for (i, (s, d)) in steps.iter().zip(&derived).enumerate() {
        if s.to_bits() == d.to_bits() {
            mask |= 1 << i;
        }
    }
    let drift = [p.beta, p.gamma, p.lag];
    let orders = [p.coef_order, p.root_order, p.extra_order];
    let f32_exact = |v: f64| (v as f32) as f64 == v;
    let flag = |on: bool, bit: u8| if on { bit } else { 0 };
    let flags = flag(f32_exact(take.fps), PRE_FPS_F32)
        | flag(f32_exact(p.tolerance), PRE_TOL_F32)
        | flag(drift == default_drift(), PRE_DRIFT_DEFAULT)
        | flag(orders.iter().all(|&o| o <= 3), PRE_ORDERS_PACKED);
    pre.extend_from_slice(&[flags, mask]);
    varint(&mut pre, take.frames() as u64);
    varint(&mut pre, take.points() as u64);
    for (v, bit) in [(take.fps, PRE_FPS_F32), (p.tolerance, PRE_TOL_F32)] {
        if flags & bit != 0 {
            pre.extend_from_slice(&(v as f32).to_le_bytes());
        } else {
            pre.extend_from_slice(&v.to_le_bytes());
        }
    }
    for (i, s) in steps.iter().enumerate() {
        if mask & (1 << i) == 0 {
            pre.extend_from_slice(&(*s as f32).to_le_bytes());
        }
    }
    if flags & PRE_DRIFT_DEFAULT == 0 {
        for s in drift {
            pre.extend_from_slice(&(s as f32).to_le_bytes());
        }
    }
    if flags & PRE_ORDERS_PACKED != 0 {
        pre.push(orders[0] | orders[1] << 2 | orders[2] << 4);
    } else {
        pre.extend_from_slice(&orders);
    }
    varint(&mut pre, p.key_interval as u64);
    let name = truncate_utf8(&take.name, u16::MAX as usize);
    varint(&mut pre, name.len() as u64);
    pre.extend_from_slice(name.as_bytes());
    pre.extend_from_slice(extra);
    pre
}

/// The stream of coded blocks, and its parts' sizes: with one coder per block the parts are
/// the bits each kind of syntax took, scaled to the blocks' bytes.
fn assemble(
    take: &Take,
    fingerprint: u64,
    p: &Params,
    entropy: Entropy,
    extra: &[u8],
    blocks: Vec<Block>,
) -> (Vec<u8>, PartBytes) {
    let mut part = [0f64; SECTIONS];
    let mut coded: Vec<Vec<(Vec<u8>, usize)>> = Vec::with_capacity(blocks.len());
    for b in blocks {
        let sections: Vec<(Vec<u8>, usize)> = match entropy {
            Entropy::Range => b.sections.into_iter().map(|s| (s, 0)).collect(),
            Entropy::Zstd => b
                .sections
                .into_iter()
                .map(|s| {
                    let raw = s.len();
                    let c = zstd::bulk::compress(&s, 19).expect("zstd compresses to memory");
                    (c, raw)
                })
                .collect(),
        };
        let body: usize = sections.iter().map(|s| s.0.len()).sum();
        match b.costs {
            Some(c) if sections.len() == 1 => {
                let bits: f64 = c[..SECTIONS].iter().sum();
                for (o, &v) in part.iter_mut().zip(&c[..SECTIONS]) {
                    *o += body as f64 * v / bits.max(1e-9);
                }
            }
            _ => {
                for (o, s) in part.iter_mut().zip(&sections) {
                    *o += s.0.len() as f64;
                }
            }
        }
        coded.push(sections);
    }
    let mut pre = preamble(take, fingerprint, p, entropy, extra);
    for sections in &coded {
        for (s, raw) in sections {
            varint(&mut pre, s.len() as u64);
            if entropy == Entropy::Zstd {
                varint(&mut pre, *raw as u64);
            }
        }
    }
    let header = HEADER + pre.len();
    let mut payload = pre;
    for (s, _) in coded.iter().flatten() {
        payload.extend_from_slice(s);
    }
    let out = framing::seal(MAGIC, FORMAT_VERSION, &payload);
    let len = |i: usize| part[i].round() as usize;
    let parts = PartBytes {
        header,
        extra_basis: 0,
        missing_mask: len(S_MASK),
        root_trajectory: len(S_ROOT),
        leaf_ids: len(S_LEAF),
        coefficients: len(S_COEF),
        residual_escapes: len(S_RESID),
        raw_escapes: len(S_RAW),
        total: out.len(),
    };
    (out, parts)
}

fn truncate_utf8(s: &str, max: usize) -> &str {
    if s.len() <= max {
        return s;
    }
    let mut end = max;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_file_size_matches_the_artifact() {
        let takes = [crate::formats::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/data/sample/c3d/07_12.c3d"
        )))
        .unwrap()];
        let labels = crate::model::default_marker_set(&takes);
        let set = crate::model::TrainingSet::build(&takes, &labels).unwrap();
        let cfg = crate::model::TrainConfig::default();
        let (m, _) = crate::model::train(&set, &cfg, &crate::model::NoProgress).unwrap();
        assert_eq!(
            model_file_bytes(&m),
            crate::model::artifact::to_bytes(&m).len()
        );
    }
}
