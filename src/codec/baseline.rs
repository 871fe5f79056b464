//! [`baseline_quantized_delta_zstd`]: §5.1's comparison, what a user already has without a
//! model (quantised positions, per-channel deltas, zstd).

use crate::take::Take;
use serde::Serialize;

/// What [`baseline_quantized_delta_zstd`] measured.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BaselineStats {
    /// Frames in the take.
    pub frames: usize,
    /// Markers coded per frame (the labels asked for).
    pub markers: usize,
    /// Bound asked for on every marker's error, mm.
    pub max_error_mm: f64,
    /// Per-coordinate quantisation step, `2·max_error/√3`.
    pub step_mm: f64,
    /// zstd (level 19) of the delta-coded quantised positions and of the packed missing mask.
    pub bytes: usize,
    /// Of which the compressed missing mask.
    pub mask_bytes: usize,
    /// frames × markers × 3 × 4.
    pub raw_f32_bytes: usize,
    /// raw_f32_bytes / bytes.
    pub ratio: f64,
    /// Measured on the dequantised positions (present samples), for reference.
    pub rms_mm: f64,
    /// Largest error of one marker in one frame, mm.
    pub max_marker_error_mm: f64,
    /// Largest per-frame RMS per-marker error, mm.
    pub max_frame_rms_mm: f64,
}

/// The baseline of §5.1's comparison: positions quantised to the per-coordinate step
/// `2·max_error_mm/√3` (so every marker, hence every frame's RMS, is within `max_error_mm`),
/// frame-to-frame deltas per channel (channel-major, zigzag LEB128; a missing sample repeats the
/// previous value), zstd level 19; the missing mask is packed to bits and compressed separately.
/// Markers are selected by `labels` (absent labels count as missing throughout).
pub fn baseline_quantized_delta_zstd(
    take: &Take,
    labels: &[String],
    max_error_mm: f64,
) -> BaselineStats {
    let n = take.frames();
    let m = labels.len();
    let idx: Vec<Option<usize>> = labels.iter().map(|l| take.point_index(l)).collect();
    let step = 2.0 * max_error_mm / 3f64.sqrt();
    let mut stream = Vec::with_capacity(n * m * 3);
    let mut mask_bits = vec![0u8; (n * m).div_ceil(8)];
    let mut sse = 0.0;
    let mut present = 0usize;
    let mut max_marker = 0.0f64;
    let mut max_frame = 0.0f64;
    let is_missing = |fr: usize, j: usize| -> bool {
        match idx[j] {
            None => true,
            Some(p) => {
                take.is_missing(fr, p) || take.position(fr, p).iter().any(|v| !v.is_finite())
            }
        }
    };
    for (fr, byte) in (0..n)
        .flat_map(|fr| (0..m).map(move |j| (fr, j)))
        .enumerate()
    {
        let (f0, j) = byte;
        if is_missing(f0, j) {
            mask_bits[fr / 8] |= 1 << (fr % 8);
        }
    }
    let mut frame_e2 = vec![(0.0f64, 0usize); n];
    for j in 0..m {
        for a in 0..3 {
            let mut last = 0i64;
            for fr in 0..n {
                let q = if is_missing(fr, j) {
                    last
                } else {
                    let v = take.position(fr, idx[j].expect("present"))[a] as f64;
                    let q = (v / step).round() as i64;
                    let e = q as f64 * step - v;
                    frame_e2[fr].0 += e * e;
                    if a == 0 {
                        frame_e2[fr].1 += 1;
                    }
                    q
                };
                let dlt = q - last;
                let mut z = ((dlt << 1) ^ (dlt >> 63)) as u64;
                while z >= 0x80 {
                    stream.push((z as u8) | 0x80);
                    z >>= 7;
                }
                stream.push(z as u8);
                last = q;
            }
        }
    }
    for fr in 0..n {
        for j in 0..m {
            if is_missing(fr, j) {
                continue;
            }
            let p = take.position(fr, idx[j].expect("present"));
            let e2: f64 = p
                .iter()
                .map(|&v| {
                    let v = v as f64;
                    ((v / step).round() * step - v).powi(2)
                })
                .sum();
            max_marker = max_marker.max(e2.sqrt());
        }
        let (e2, k) = frame_e2[fr];
        if k > 0 {
            sse += e2;
            present += k;
            max_frame = max_frame.max((e2 / k as f64).sqrt());
        }
    }
    let body = zstd::bulk::compress(&stream, 19).expect("zstd compresses to memory");
    let mask = zstd::bulk::compress(&mask_bits, 19).expect("zstd compresses to memory");
    let bytes = body.len() + mask.len();
    let raw_f32_bytes = n * m * 12;
    BaselineStats {
        frames: n,
        markers: m,
        max_error_mm,
        step_mm: step,
        bytes,
        mask_bytes: mask.len(),
        raw_f32_bytes,
        ratio: raw_f32_bytes as f64 / bytes.max(1) as f64,
        rms_mm: if present > 0 {
            (sse / present as f64).sqrt()
        } else {
            0.0
        },
        max_marker_error_mm: max_marker,
        max_frame_rms_mm: max_frame,
    }
}
