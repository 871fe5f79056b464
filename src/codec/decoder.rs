//! [`decode`] and [`decode_range`]: the fixed header and CRC, the payload preamble (formats 1 to
//! 3), limits on what the sections can hold (checked before any frame is decoded), then the
//! frame loop over the shared syntax, one block (key frame to key frame) at a time, the blocks in
//! parallel.

use super::entropy::{ByteSource, RangeDecoder, Source};
use super::error::{corrupt, CodecError};
use super::geometry::{check_model, Geometry};
use super::root::Root;
use super::syntax::{
    after_corrections, apply_corrections, coef_prediction, commit_model, commit_raw, default_drift,
    derived_steps, emit, extra_prediction, predict_model, previous_local, read_corrections,
    read_mask, source, Contexts, Corrections, Frame, Params, Prev, State, PRE_DRIFT_DEFAULT,
    PRE_FPS_F32, PRE_ORDERS_PACKED, PRE_TOL_F32, SECTIONS, S_COEF, S_LEAF, S_MASK, S_RAW, S_RESID,
    S_ROOT,
};
use super::{FORMAT_VERSION, MAGIC, MAX_EXTRA, OLDEST_FORMAT};
use crate::framing::{self, FrameError};
use crate::model::Model;
use crate::take::Take;
use rayon::prelude::*;

/// The cheapest binary decision of the range coder costs more than this many bits, so a section
/// of `n` bytes holds fewer than `8n / MIN_DECISION_BITS` decisions (every frame makes one in
/// the mask section).
const MIN_DECISION_BITS: f64 = 0.01;

struct Header {
    coder: u8,
    frames: usize,
    fps: f64,
    name: String,
    params: Params,
    extra: Vec<f64>,
    /// Per block: its sections' (length, decoded length for zstd); offsets from `body`.
    blocks: Vec<Vec<(usize, usize)>>,
    body: usize,
}

struct Reader<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], CodecError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.b.len())
            .ok_or_else(|| corrupt("payload preamble runs past the payload"))?;
        let s = &self.b[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, CodecError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, CodecError> {
        Ok(u16::from_le_bytes(
            self.take(2)?.try_into().expect("2 bytes"),
        ))
    }
    fn u32(&mut self) -> Result<u32, CodecError> {
        Ok(u32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }
    fn f32(&mut self) -> Result<f32, CodecError> {
        Ok(f32::from_bits(self.u32()?))
    }
    fn u64(&mut self) -> Result<u64, CodecError> {
        Ok(u64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }
    fn f64(&mut self) -> Result<f64, CodecError> {
        Ok(f64::from_bits(self.u64()?))
    }
    /// LEB128, at most `max`.
    fn varint(&mut self, max: u64) -> Result<u64, CodecError> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = self.u8()?;
            v |= ((b & 0x7F) as u64) << shift;
            if b < 0x80 {
                if v > max {
                    return Err(corrupt(format!(
                        "a count of {v} in the preamble, at most {max}"
                    )));
                }
                return Ok(v);
            }
        }
        Err(corrupt("varint longer than 10 bytes"))
    }
}

/// Checks the fixed header and CRC; returns the format version and the payload.
fn open(bytes: &[u8]) -> Result<(u32, &[u8]), CodecError> {
    // Format 1 (no key frames) is still read; the envelope is checked against the version the
    // stream says it is when that is one this build reads.
    let found = bytes
        .get(8..12)
        .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")));
    let version = match found {
        Some(v) if (OLDEST_FORMAT..=FORMAT_VERSION).contains(&v) => v,
        _ => FORMAT_VERSION,
    };
    let payload = framing::open(bytes, MAGIC, version).map_err(|e| match e {
        FrameError::BadMagic => CodecError::NotACodecStream,
        FrameError::Truncated(what) => CodecError::Truncated(what),
        FrameError::Newer { found, supported } => CodecError::Newer { found, supported },
        FrameError::Older { found, supported } => CodecError::Older { found, supported },
        FrameError::Trailing(n) => corrupt(format!("{n} bytes after the end of the payload")),
        FrameError::Checksum => CodecError::Checksum,
    })?;
    Ok((version, payload))
}

/// Quantisation steps, drift gain, decay and lag, and the three prediction orders.
type Settings = ([f64; 6], [f64; 3], [u8; 3]);

/// The steps and drift parameters in range.
fn check_settings(steps: &[f64; 6], drift: &[f64; 3]) -> Result<(), CodecError> {
    for s in steps {
        if !(s.is_finite() && *s > 1e-9 && *s < 1e12) {
            return Err(corrupt("quantisation step out of range"));
        }
    }
    let ok = |v: f64, hi: f64| v.is_finite() && (0.0..=hi).contains(&v);
    if !(ok(drift[0], 16.0) && ok(drift[1], 1.0) && ok(drift[2], 1e6)) {
        return Err(corrupt("drift parameters out of range"));
    }
    Ok(())
}

/// The quantisation steps (f64 in format 1, f32 in 2), drift parameters and orders.
fn read_settings(r: &mut Reader, version: u32) -> Result<Settings, CodecError> {
    let num = |r: &mut Reader| -> Result<f64, CodecError> {
        if version == 1 {
            r.f64()
        } else {
            Ok(r.f32()? as f64)
        }
    };
    let mut steps = [0.0; 6];
    for s in &mut steps {
        *s = num(r)?;
    }
    let drift = [num(r)?, num(r)?, num(r)?];
    check_settings(&steps, &drift)?;
    Ok((steps, drift, [r.u8()?, r.u8()?, r.u8()?]))
}

/// Frames, markers, fps, ε and the settings: formats 1 and 2 in full, format 3 after its flags
/// (fps and ε as f32 when exact, only the steps that differ from ε's defaults, the drift only
/// when not the default, the orders packed).
fn read_numbers(
    r: &mut Reader,
    version: u32,
) -> Result<(usize, usize, f64, f64, Settings), CodecError> {
    if version < 3 {
        let (frames, markers) = if version == 1 {
            (r.u32()? as usize, r.u32()? as usize)
        } else {
            (
                r.varint(u32::MAX as u64)? as usize,
                r.varint(u32::MAX as u64)? as usize,
            )
        };
        let (fps, tol) = (r.f64()?, r.f64()?);
        return Ok((frames, markers, fps, tol, read_settings(r, version)?));
    }
    let (flags, mask) = (r.u8()?, r.u8()?);
    let frames = r.varint(u32::MAX as u64)? as usize;
    let markers = r.varint(u32::MAX as u64)? as usize;
    let num = |r: &mut Reader, bit: u8| -> Result<f64, CodecError> {
        if flags & bit != 0 {
            Ok(r.f32()? as f64)
        } else {
            r.f64()
        }
    };
    let fps = num(r, PRE_FPS_F32)?;
    let tol = num(r, PRE_TOL_F32)?;
    let mut steps = derived_steps(tol);
    for (i, s) in steps.iter_mut().enumerate() {
        if mask & (1 << i) == 0 {
            *s = r.f32()? as f64;
        }
    }
    let drift = if flags & PRE_DRIFT_DEFAULT != 0 {
        default_drift()
    } else {
        [r.f32()? as f64, r.f32()? as f64, r.f32()? as f64]
    };
    check_settings(&steps, &drift)?;
    let orders = if flags & PRE_ORDERS_PACKED != 0 {
        let b = r.u8()?;
        [b & 3, (b >> 2) & 3, (b >> 4) & 3]
    } else {
        [r.u8()?, r.u8()?, r.u8()?]
    };
    Ok((frames, markers, fps, tol, (steps, drift, orders)))
}

fn parse_header(
    payload: &[u8],
    version: u32,
    markers_expected: usize,
) -> Result<Header, CodecError> {
    let mut r = Reader { b: payload, pos: 0 };
    let _fingerprint = r.u64()?;
    let coder = r.u8()?;
    if coder > 1 {
        return Err(corrupt(format!("unknown entropy coder {coder}")));
    }
    let (frames, markers, fps, tolerance, settings) = read_numbers(&mut r, version)?;
    let (steps, [beta, gamma, lag], [coef_order, root_order, extra_order]) = settings;
    let key_interval = if version == 1 {
        frames.max(1)
    } else {
        r.varint(u32::MAX as u64)?.max(1) as usize
    };
    let name_len = if version == 1 {
        r.u16()? as usize
    } else {
        r.varint(u16::MAX as u64)? as usize
    };
    let name = String::from_utf8_lossy(r.take(name_len)?).into_owned();
    if markers != markers_expected {
        return Err(corrupt(format!(
            "{markers} markers, the model has {markers_expected}"
        )));
    }
    let extra = read_extra(&mut r, 3 * markers)?;
    let blocks = read_blocks(&mut r, version, coder, frames, key_interval)?;
    let body = blocks
        .iter()
        .flatten()
        .try_fold(r.pos, |a, s| a.checked_add(s.0))
        .ok_or_else(|| corrupt("section lengths overflow"))?;
    if body != payload.len() {
        return Err(corrupt("section lengths do not add up to the payload"));
    }
    Ok(Header {
        coder,
        frames,
        fps,
        name,
        params: Params {
            version,
            key_interval,
            tolerance,
            s_c: steps[0],
            s_o: steps[1],
            s_h: steps[2],
            s_r: steps[3],
            s_w: steps[4],
            s_e: steps[5],
            beta,
            gamma,
            lag,
            coef_order,
            root_order,
            extra_order,
            extra_k: extra.len() / (3 * markers).max(1),
            hysteresis: 0.0,
        },
        extra,
        blocks,
        body: r.pos,
    })
}

/// The stream's extra vectors, dequantised.
fn read_extra(r: &mut Reader, f: usize) -> Result<Vec<f64>, CodecError> {
    let k = r.u8()? as usize;
    if k > MAX_EXTRA {
        return Err(corrupt(format!("{k} extra vectors, at most {MAX_EXTRA}")));
    }
    let mut extra = Vec::with_capacity(k * f);
    for _ in 0..k {
        let scale = r.f32()? as f64;
        if !(scale.is_finite() && scale >= 0.0) {
            return Err(corrupt("extra vector scale not a number"));
        }
        extra.extend(r.take(f)?.iter().map(|&b| b as i8 as f64 * scale));
    }
    Ok(extra)
}

/// The section table: format 1 has one block of six sections (u32 lengths); format 2 one block
/// per key interval, each one section (range coder) or six (zstd), varint lengths.
fn read_blocks(
    r: &mut Reader,
    version: u32,
    coder: u8,
    frames: usize,
    key_interval: usize,
) -> Result<Vec<Vec<(usize, usize)>>, CodecError> {
    if version == 1 {
        let count = r.u8()? as usize;
        if count != SECTIONS {
            return Err(corrupt(format!(
                "{count} sections, this version has {SECTIONS}"
            )));
        }
        let mut sections = Vec::with_capacity(count);
        for _ in 0..count {
            let len = r.u32()? as usize;
            let raw = if coder == 1 { r.u32()? as usize } else { 0 };
            sections.push((len, raw));
        }
        return Ok(vec![sections]);
    }
    let blocks = frames.div_ceil(key_interval);
    // Every block's table entry takes at least a byte: a lying count is refused before any
    // allocation it would cost.
    if blocks > r.b.len().saturating_sub(r.pos) {
        return Err(corrupt(format!(
            "{blocks} blocks cannot fit in a payload of {} bytes",
            r.b.len()
        )));
    }
    let per = if coder == 0 { 1 } else { SECTIONS };
    let max = u32::MAX as u64;
    (0..blocks)
        .map(|_| {
            (0..per)
                .map(|_| {
                    let len = r.varint(max)? as usize;
                    let raw = if coder == 1 {
                        r.varint(max)? as usize
                    } else {
                        0
                    };
                    Ok((len, raw))
                })
                .collect()
        })
        .collect()
}

/// Decodes a stream written by [`encode`](super::encode) with the same model (checked by
/// fingerprint). The take has the model's labels, world coordinates (mm, Z up), and the encoded
/// name, fps and missing mask; missing samples are (0, 0, 0). Streams of format 1 decode too.
pub fn decode(model: &Model, bytes: &[u8]) -> Result<Take, CodecError> {
    decode_range(model, bytes, 0..usize::MAX)
}

/// Frames `range` of a stream (the end clipped to the take's length): only the blocks between
/// the key frames around them are decoded. A start beyond the take is an error.
pub fn decode_range(
    model: &Model,
    bytes: &[u8],
    range: std::ops::Range<usize>,
) -> Result<Take, CodecError> {
    let (version, payload) = open(bytes)?;
    let mut fp = Reader { b: payload, pos: 0 };
    let found = fp.u64()?;
    let g = Geometry::new(model);
    let expected = g.fingerprint();
    if found != expected {
        return Err(CodecError::WrongModel { expected, found });
    }
    check_model(model)?;
    let h = parse_header(payload, version, model.labels.len())?;
    let end = range.end.min(h.frames);
    if range.start > end {
        return Err(CodecError::InvalidOptions(format!(
            "frames {}..{} of a take of {} frames",
            range.start, range.end, h.frames
        )));
    }
    let g = g.with_extra(h.extra.clone(), false);
    let ki = h.params.key_interval;
    let mut offset = h.body;
    let mut jobs = Vec::new();
    for (b, sections) in h.blocks.iter().enumerate() {
        let first = b * ki;
        let frames = ki.min(h.frames - first);
        let mut slices = Vec::with_capacity(sections.len());
        for &(len, raw) in sections {
            slices.push((&payload[offset..offset + len], raw));
            offset += len;
        }
        if first + frames > range.start && first < end {
            jobs.push((first, frames, slices));
        }
    }
    let parts = jobs
        .par_iter()
        .map(|(_, frames, slices)| decode_block(&g, &h, *frames, slices))
        .collect::<Result<Vec<_>, _>>()?;
    let (m, f) = (g.markers, g.f);
    let skip = jobs.first().map_or(0, |j| range.start - j.0);
    let n = end - range.start;
    let mut positions = Vec::with_capacity(n * f);
    let mut missing = Vec::with_capacity(n * m);
    for (pos, miss) in parts {
        positions.extend_from_slice(&pos);
        missing.extend_from_slice(&miss);
    }
    positions.drain(..skip * f);
    missing.drain(..skip * m);
    positions.truncate(n * f);
    missing.truncate(n * m);
    Ok(Take {
        name: h.name.clone(),
        fps: h.fps,
        labels: g.model.labels.clone(),
        positions_mm: positions,
        missing,
    })
}

/// One block's frames from its sections: positions and missing mask.
fn decode_block(
    g: &Geometry,
    h: &Header,
    frames: usize,
    slices: &[(&[u8], usize)],
) -> Result<(Vec<f32>, Vec<bool>), CodecError> {
    if h.coder == 0 {
        // A frame makes at least one decision in the mask section (the only section of format
        // 2); in format 1 a normalised frame makes 4 in the root section, any other frame one in
        // the raw section.
        let cap = |bytes: usize, per_frame: f64| {
            (bytes as f64 * 8.0 / (MIN_DECISION_BITS * per_frame)) as usize + 64
        };
        let len = |s: usize| slices[s.min(slices.len() - 1)].0.len();
        let mut max_frames = cap(len(S_MASK), 1.0);
        if slices.len() == SECTIONS {
            max_frames = max_frames.min(cap(len(S_ROOT), 4.0) + cap(len(S_RAW), 1.0));
        }
        if frames > max_frames {
            return Err(corrupt(format!(
                "{frames} frames cannot fit in sections of {} bytes",
                slices.iter().map(|s| s.0.len()).sum::<usize>()
            )));
        }
        let srcs = slices
            .iter()
            .map(|s| RangeDecoder::new(s.0, h.params.version))
            .collect::<Result<Vec<_>, _>>()?;
        decode_frames(g, &h.params, frames, srcs)
    } else {
        // Every frame writes at least one byte to the mask section.
        if frames > slices[S_MASK].1 {
            return Err(corrupt("more frames than mask symbols"));
        }
        let srcs = slices
            .iter()
            .map(|&(s, raw)| unzstd(s, raw, frames, g.markers))
            .collect::<Result<Vec<_>, _>>()?;
        decode_frames(g, &h.params, frames, srcs)
    }
}

fn unzstd(
    data: &[u8],
    raw: usize,
    frames: usize,
    markers: usize,
) -> Result<ByteSource, CodecError> {
    use std::io::Read;
    // No frame writes more than a few bytes per marker coordinate to any section.
    let cap = (frames as u64 + 1) * (markers as u64 * 3 * 11 + 128);
    if raw as u64 > cap {
        return Err(corrupt("section larger than its frames can produce"));
    }
    let mut out = Vec::new();
    let dec = zstd::stream::read::Decoder::new(data).map_err(|e| corrupt(format!("zstd: {e}")))?;
    dec.take(raw as u64 + 1)
        .read_to_end(&mut out)
        .map_err(|e| corrupt(format!("zstd: {e}")))?;
    if out.len() != raw {
        return Err(corrupt("zstd section length mismatch"));
    }
    Ok(ByteSource::new(out))
}

fn checked_add(a: i64, b: i64) -> Result<i64, CodecError> {
    a.checked_add(b)
        .filter(|v| v.unsigned_abs() < 1 << 52)
        .ok_or_else(|| corrupt("quantised value out of range"))
}

fn decode_frames<S: Source>(
    g: &Geometry,
    p: &Params,
    frames: usize,
    mut src: Vec<S>,
) -> Result<(Vec<f32>, Vec<bool>), CodecError> {
    let (m, f, d, k) = (g.markers, g.f, g.d, g.k);
    let leaves = g.model.tree.leaves.len();
    let mut cx = Contexts::new(m, d, k, g.leaf_bits);
    let mut st = State::new(m, d, k);
    // Capacity is grown as frames decode, so a lying frame count costs nothing up front.
    let mut positions = Vec::with_capacity(frames.min(1 << 16) * f);
    let mut missing_out = Vec::with_capacity(frames.min(1 << 16) * m);
    let mut x = vec![0.0f64; f];
    let mut prev_local = vec![0.0f64; f];
    let mut pred_q = vec![0i64; d];
    let mut ref_q = vec![0i64; d];
    let mut q = vec![0i64; d];
    let mut pred_u = vec![0i64; k];
    let mut u = vec![0i64; k];
    let mut corr: Corrections = Vec::new();
    for _ in 0..frames {
        read_mask(source(&mut src, S_MASK), &mut cx, &mut st)?;
        let root = if g.root_ok(&st.mask) {
            let rp = st.root_prediction(p.root_order);
            let mut rq = [0i64; 4];
            for ch in 0..4 {
                rq[ch] = checked_add(rp[ch], source(&mut src, S_ROOT).int(&mut cx.root[ch])?)?;
            }
            let root = Root::from_ints(&rq, p.s_o, p.s_h);
            let fresh = (st.coef_run <= 1) as usize;
            let leaf = match st.prev {
                Prev::Model(l) if !source(&mut src, S_LEAF).bit(&mut cx.leaf_same[fresh])? => l,
                _ => {
                    let id = source(&mut src, S_LEAF).symbol(&mut cx.leaf_tree, g.leaf_bits)?;
                    if id as usize >= leaves {
                        return Err(corrupt(format!("leaf {id}, the model has {leaves}")));
                    }
                    id
                }
            };
            previous_local(&st, &root, &mut prev_local);
            coef_prediction(g, &st, p, leaf, &prev_local, &mut pred_q, &mut ref_q);
            let same = st.prev == Prev::Model(leaf);
            let reset = match st.prev {
                Prev::None => true,
                _ => source(&mut src, S_RESID).bit(&mut cx.reset[same as usize])?,
            };
            for i in 0..d {
                let v = source(&mut src, S_COEF).int(&mut cx.coef[i][(!same) as usize])?;
                q[i] = checked_add(pred_q[i], v)?;
            }
            if !reset {
                extra_prediction(&st, p, &mut pred_u);
                for i in 0..k {
                    let v = source(&mut src, S_COEF).int(&mut cx.extra[i])?;
                    u[i] = checked_add(pred_u[i], v)?;
                }
            }
            let frame = Frame {
                leaf,
                reset,
                q: &q,
                ref_q: &ref_q,
                u: &u,
            };
            predict_model(g, &st, p, &frame, &prev_local, &mut x);
            let s = source(&mut src, S_RESID);
            read_corrections(s, &mut cx.resid, &mut st, &mut corr, p.version)?;
            apply_corrections(&corr, p.s_r, &mut x);
            after_corrections(&mut st, p, reset, &corr, p.s_r, true);
            commit_model(&mut st, &frame, rq, &root, &x);
            Some(root)
        } else {
            x.copy_from_slice(&st.x_world);
            let s = source(&mut src, S_RAW);
            read_corrections(s, &mut cx.raw, &mut st, &mut corr, p.version)?;
            apply_corrections(&corr, p.s_w, &mut x);
            after_corrections(&mut st, p, false, &corr, p.s_w, false);
            commit_raw(&mut st, &x);
            None
        };
        // The world pose the frame committed is what `emit` makes of `x` (the same
        // `Root::world_of`, or `x` itself for a frame without a root), before its f32 rounding.
        debug_assert!(st.mask.iter().enumerate().all(|(j, &miss)| miss
            || emit(root.as_ref(), &x[3 * j..3 * j + 3])
                == std::array::from_fn(|a| st.x_world[3 * j + a] as f32)));
        for (&miss, w) in st.mask.iter().zip(st.x_world.chunks_exact(3)) {
            missing_out.push(miss);
            if miss {
                positions.extend_from_slice(&[0.0; 3]);
            } else {
                positions.extend_from_slice(&[w[0] as f32, w[1] as f32, w[2] as f32]);
            }
        }
    }
    for s in &src {
        s.done()?;
    }
    Ok((positions, missing_out))
}
