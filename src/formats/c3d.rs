//! C3D marker files: the principal function is [`parse`] (bytes in, [`Take`] out); [`write()`]
//! produces a plain Intel/float C3D that [`parse`], ezc3d and py-c3d read back
//! ([`write_with_residuals`]: with each sample's residual, as a gap fill's expected error), and
//! [`residuals`] reads the residual word of every sample back.
//!
//! Written from scratch against the C3D specification and the c3d.org test suite, because
//! existing readers get the 4th point word (residual) and `POINT:LABELS2` wrong. Traps handled:
//!
//! * Three processor formats (parameter byte 4): Intel (little-endian, IEEE), DEC (little-endian
//!   ints, VAX F-floats, see [`vax_to_f32`]) and SGI/MIPS (big-endian, IEEE).
//! * Integer storage (positive `POINT:SCALE`, coordinates are scaled int16) and float storage
//!   (negative scale). Analog samples interleaved after each frame's points are skipped in the
//!   same storage format.
//! * Missing samples: the 4th word of a point is negative (int16 residual word, or a float), or
//!   a coordinate is NaN/inf. Many float writers store the int16 word as an unsigned number, so
//!   a float in 32768..65536 (65535.0 = int16 -1) is negative too; in every sample file such
//!   words come with coordinates of exactly (0,0,0). ezc3d keeps them as present points, py-c3d
//!   flags them. Exact (0,0,0) with a valid residual is *not* flagged (CMU trusts the residual).
//! * Header and parameters disagree in real files, so each layout quantity (data start, point
//!   count, analog samples per frame, frame count) gets an ordered list of candidates, the
//!   parameters first, and the first combination whose data fits in the file wins. This covers
//!   `POINT:DATA_START` = 0 or 1, `POINT:FRAMES` one too many, `POINT:USED` larger than the
//!   header's point count, analog-rate ratios that are not integers, and `ANALOG:USED` = 0 while
//!   the header claims analog samples (older CMU files).
//! * `POINT:FRAMES` stored as a float, or saturated at 65535 (then `POINT:LONG_FRAMES`, the
//!   32-bit `TRIAL:ACTUAL_*_FIELD` pair, or the frames present in the file are used).
//! * `POINT:UNITS` `mm`, `cm`, `m`, `mete` (truncated "meters"), or absent (taken as mm); every
//!   take comes out in millimetres, axes as stored.
//! * Labels from `POINT:LABELS`, `LABELS2`, `LABELS3`, ...; trimmed of blanks and NULs, a
//!   `Subject:` prefix stripped, an empty label named `P{index}` (0-based point index).
//! * Corrupt parameter sections (a garbage tail after the last parameter, negative or
//!   out-of-section "next" offsets, unknown types) end the section instead of failing the file.
//! * Every offset and size is bounds-checked with checked arithmetic; sizes that do not fit in
//!   the file are errors, so memory use is bounded by the file size and no input panics.

use crate::formats::FormatError;
use crate::take::Take;

const BLOCK: usize = 512;
/// Byte 2 of the header: the C3D "key" that identifies the file type.
const KEY: u8 = 0x50;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Processor {
    Intel,
    Dec,
    Mips,
}

impl Processor {
    fn from_code(code: u8) -> Option<Processor> {
        match code {
            84 => Some(Processor::Intel),
            85 => Some(Processor::Dec),
            86 => Some(Processor::Mips),
            _ => None,
        }
    }

    fn u16(self, b: [u8; 2]) -> u16 {
        match self {
            Processor::Mips => u16::from_be_bytes(b),
            _ => u16::from_le_bytes(b),
        }
    }

    fn i16(self, b: [u8; 2]) -> i16 {
        self.u16(b) as i16
    }

    fn f32(self, b: [u8; 4]) -> f32 {
        match self {
            Processor::Intel => f32::from_le_bytes(b),
            Processor::Dec => vax_to_f32(b),
            Processor::Mips => f32::from_be_bytes(b),
        }
    }
}

/// Converts a VAX F-float, as stored in a file (two little-endian 16-bit words, the word holding
/// sign and exponent first), to IEEE. A VAX F-float has exponent bias 128 and a hidden bit
/// *before* a 0.1f binary point, so the same bit pattern is 4 times the IEEE value; exponent 0
/// with sign 0 is zero, with sign 1 a "reserved operand", returned as NaN.
pub fn vax_to_f32(b: [u8; 4]) -> f32 {
    let bits = u32::from_le_bytes([b[2], b[3], b[0], b[1]]);
    let sign = bits >> 31;
    let exp = (bits >> 23) & 0xff;
    let frac = bits & 0x7f_ffff;
    match exp {
        0 if sign == 0 => 0.0,
        0 => f32::NAN,
        // IEEE exponent = VAX exponent - 2: exact re-biasing, no rounding.
        3.. => f32::from_bits((sign << 31) | ((exp - 2) << 23) | frac),
        // Exponents 1 and 2 land in the IEEE subnormal range.
        _ => {
            let m = 1.0 + f64::from(frac) / f64::from(1u32 << 23);
            let v = m * 2f64.powi(exp as i32 - 129);
            (if sign == 1 { -v } else { v }) as f32
        }
    }
}

/// The file bytes with bounds-checked, endian-aware accessors.
struct Bytes<'a> {
    data: &'a [u8],
    proc: Processor,
}

impl<'a> Bytes<'a> {
    fn get(&self, off: usize, len: usize) -> Option<&'a [u8]> {
        self.data.get(off..off.checked_add(len)?)
    }
    fn u8(&self, off: usize) -> Option<u8> {
        self.data.get(off).copied()
    }
    fn i8(&self, off: usize) -> Option<i8> {
        self.u8(off).map(|b| b as i8)
    }
    fn u16(&self, off: usize) -> Option<u16> {
        let s = self.get(off, 2)?;
        Some(self.proc.u16([s[0], s[1]]))
    }
    fn i16(&self, off: usize) -> Option<i16> {
        self.u16(off).map(|v| v as i16)
    }
    fn f32(&self, off: usize) -> Option<f32> {
        let s = self.get(off, 4)?;
        Some(self.proc.f32([s[0], s[1], s[2], s[3]]))
    }
}

/// One parameter, its data left raw until asked for.
struct Param<'a> {
    group_id: u8,
    name: String,
    /// -1 char, 1 byte, 2 int16, 4 float.
    kind: i8,
    dims: Vec<usize>,
    data: &'a [u8],
}

impl Param<'_> {
    /// First value as a non-negative integer. Int16 counts (USED, FRAMES, DATA_START) are read
    /// unsigned: the standard allows up to 65535 and big files use the high bit.
    fn count(&self, proc: Processor) -> Option<u64> {
        match self.kind {
            1 => self.data.first().map(|&b| u64::from(b)),
            2 => (self.data.len() >= 2).then(|| u64::from(proc.u16([self.data[0], self.data[1]]))),
            4 => {
                let v = self.float(proc)?;
                (0.0..4.0e9).contains(&v).then(|| v.round() as u64)
            }
            _ => None,
        }
    }

    fn float(&self, proc: Processor) -> Option<f32> {
        match self.kind {
            1 => self.data.first().map(|&b| f32::from(b as i8)),
            2 => (self.data.len() >= 2).then(|| f32::from(proc.i16([self.data[0], self.data[1]]))),
            4 => (self.data.len() >= 4)
                .then(|| proc.f32([self.data[0], self.data[1], self.data[2], self.data[3]])),
            _ => None,
        }
    }

    /// All int16 values (for the two-word 32-bit TRIAL fields).
    fn u16s(&self, proc: Processor) -> Vec<u16> {
        if self.kind != 2 {
            return Vec::new();
        }
        self.data
            .chunks_exact(2)
            .map(|c| proc.u16([c[0], c[1]]))
            .collect()
    }

    /// A char array as strings: dims[0] is the string length, the other dims count strings.
    fn strings(&self) -> Vec<String> {
        if self.kind != -1 {
            return Vec::new();
        }
        let width = self.dims.first().copied().unwrap_or(self.data.len());
        if width == 0 {
            return Vec::new();
        }
        self.data.chunks(width).map(decode_text).collect()
    }
}

/// UTF-8 when valid, else Latin-1 (older vendors), so decoding never fails.
fn decode_text(b: &[u8]) -> String {
    match std::str::from_utf8(b) {
        Ok(s) => s.to_string(),
        Err(_) => b.iter().map(|&c| char::from(c)).collect(),
    }
}

struct Params<'a> {
    groups: Vec<(u8, String)>,
    params: Vec<Param<'a>>,
}

impl<'a> Params<'a> {
    /// First parameter `group:name` (names are stored upper-cased). Some files have two groups
    /// of the same name (sample_33), so the match is on names, not on one group id.
    fn get(&self, group: &str, name: &str) -> Option<&Param<'a>> {
        self.params.iter().find(|p| {
            p.name == name
                && self
                    .groups
                    .iter()
                    .any(|(id, g)| *id == p.group_id && g == group)
        })
    }
}

fn upper_name(b: &[u8]) -> String {
    decode_text(b).trim().to_ascii_uppercase()
}

/// Parses the group/parameter records starting 4 bytes into the parameter section. Items must
/// start before `section_end`; an item whose data runs past the end of the file is an error, but
/// a structurally impossible item (unknown type, backwards or out-of-section "next" offset) ends
/// the section: several writers leave garbage after the last real parameter.
fn parse_params<'a>(
    name: &str,
    b: &Bytes<'a>,
    start: usize,
    section_end: usize,
) -> Result<Params<'a>, FormatError> {
    let mut groups = Vec::new();
    let mut params = Vec::new();
    let mut pos = start + 4;
    let past_end = |what: &str, at: usize| {
        FormatError::malformed(
            name,
            format!(
                "parameter {what} at byte {at} runs past end of file (size {})",
                b.data.len()
            ),
        )
    };
    while pos < section_end {
        let Some(name_len) = b.i8(pos) else { break };
        let Some(id) = b.i8(pos + 1) else { break };
        if name_len == 0 || id == 0 {
            break;
        }
        let n = usize::from(name_len.unsigned_abs());
        let raw_name = b.get(pos + 2, n).ok_or_else(|| past_end("name", pos))?;
        let item_name = upper_name(raw_name);
        let next_at = pos + 2 + n;
        let next = b.i16(next_at).ok_or_else(|| past_end(&item_name, pos))?;
        if id < 0 {
            groups.push((id.unsigned_abs(), item_name));
        } else {
            let kind = b.i8(next_at + 2).ok_or_else(|| past_end(&item_name, pos))?;
            let ndims = b.u8(next_at + 3).ok_or_else(|| past_end(&item_name, pos))?;
            let dims_raw = b
                .get(next_at + 4, usize::from(ndims))
                .ok_or_else(|| past_end(&item_name, pos))?;
            if !matches!(kind, -1 | 1 | 2 | 4) {
                break;
            }
            let dims: Vec<usize> = dims_raw.iter().map(|&d| usize::from(d)).collect();
            let len = dims
                .iter()
                .try_fold(usize::from(kind.unsigned_abs()), |acc, &d| {
                    acc.checked_mul(d)
                })
                .ok_or_else(|| past_end(&item_name, pos))?;
            let data = b
                .get(next_at + 4 + usize::from(ndims), len)
                .ok_or_else(|| past_end(&item_name, pos))?;
            params.push(Param {
                group_id: id as u8,
                name: item_name,
                kind,
                dims,
                data,
            });
        }
        if next <= 0 {
            break;
        }
        pos = next_at + next as usize;
    }
    Ok(Params { groups, params })
}

/// The header fields used as fallbacks for missing or inconsistent parameters.
struct Header {
    points: u16,
    analog_per_frame: u16,
    first_frame: u16,
    last_frame: u16,
    scale: f32,
    data_start: u16,
    rate: f32,
}

fn read_header(b: &Bytes) -> Header {
    // The header block is known to be complete here, so the accessors cannot fail.
    let w = |i: usize| b.u16(2 * i).unwrap_or(0);
    Header {
        points: w(1),
        analog_per_frame: w(2),
        first_frame: w(3),
        last_frame: w(4),
        scale: b.f32(12).unwrap_or(f32::NAN),
        data_start: w(8),
        rate: b.f32(20).unwrap_or(f32::NAN),
    }
}

/// Where the point data is and how it is laid out.
#[derive(Debug, Clone, Copy)]
struct Layout {
    data_offset: usize,
    points: usize,
    analog_per_frame: usize,
    frames: usize,
}

impl Layout {
    fn frame_bytes(&self, value_bytes: usize) -> Option<usize> {
        self.points
            .checked_mul(4)?
            .checked_add(self.analog_per_frame)?
            .checked_mul(value_bytes)
    }

    fn data_bytes(&self, value_bytes: usize) -> Option<usize> {
        self.frame_bytes(value_bytes)?.checked_mul(self.frames)
    }

    fn fits(&self, value_bytes: usize, file_len: usize) -> bool {
        self.data_bytes(value_bytes)
            .and_then(|n| n.checked_add(self.data_offset))
            .is_some_and(|end| end <= file_len)
    }
}

fn push_unique(v: &mut Vec<usize>, x: usize) {
    if !v.contains(&x) {
        v.push(x);
    }
}

/// Millimetres per unit of `POINT:UNITS`.
fn unit_factor(name: &str, p: Option<&Param>) -> Result<f64, FormatError> {
    let Some(p) = p else { return Ok(1.0) };
    let unit = p
        .strings()
        .into_iter()
        .next()
        .unwrap_or_default()
        .trim_matches(|c: char| c.is_whitespace() || c == '\0')
        .to_ascii_lowercase();
    match unit.as_str() {
        "" | "mm" | "millimeter" | "millimeters" | "millimetre" | "millimetres" => Ok(1.0),
        "cm" => Ok(10.0),
        "dm" => Ok(100.0),
        // "mete" is "meters" cut to the 4 characters a writer reserved.
        "m" | "mete" | "meter" | "meters" | "metre" | "metres" => Ok(1000.0),
        "in" | "inch" | "inches" => Ok(25.4),
        _ => Err(FormatError::Unsupported {
            file: name.to_string(),
            what: format!("POINT:UNITS {unit:?} (expected mm, cm or m)"),
        }),
    }
}

/// Trims blanks and NUL padding and strips a `Subject:` prefix.
fn clean_label(raw: &str) -> String {
    let t = raw.trim_matches(|c: char| c.is_whitespace() || c == '\0');
    let t = match t.rfind(':') {
        Some(i) => &t[i + 1..],
        None => t,
    };
    t.trim_matches(|c: char| c.is_whitespace() || c == '\0')
        .to_string()
}

fn labels(params: &Params, points: usize) -> Vec<String> {
    let mut raw = Vec::new();
    let mut k = 1usize;
    // LABELS, then LABELS2, LABELS3, ... for files with more than 255 points.
    while raw.len() < points {
        let key = if k == 1 {
            "LABELS".to_string()
        } else {
            format!("LABELS{k}")
        };
        let Some(p) = params.get("POINT", &key) else {
            break;
        };
        raw.extend(p.strings());
        k += 1;
    }
    (0..points)
        .map(|i| {
            let l = raw.get(i).map(|s| clean_label(s)).unwrap_or_default();
            if l.is_empty() {
                format!("P{i}")
            } else {
                l
            }
        })
        .collect()
}

fn positive(v: Option<f32>) -> Option<f32> {
    v.filter(|r| r.is_finite() && *r > 0.0)
}

/// Reads a C3D file. `name` becomes the take name and prefixes every error.
pub fn parse(name: &str, bytes: &[u8]) -> Result<Take, FormatError> {
    parse_with_subjects(name, bytes).map(|(take, _)| take)
}

/// [`parse`], with the subjects the file names (`SUBJECTS:NAMES`, as Vicon writes it: one
/// entry per subject in the capture, trimmed, blanks dropped; empty when the group is absent).
pub fn parse_with_subjects(name: &str, bytes: &[u8]) -> Result<(Take, Vec<String>), FormatError> {
    let err = |what: String| FormatError::malformed(name, what);
    let (params, layout, storage, rate) = prepare(name, bytes)?;
    // The take's size is known now, before a sample is read.
    crate::formats::bvh::check_output_size(name, layout.frames, layout.points)?;
    crate::take::check_fps(f64::from(rate)).map_err(|e| err(format!("point rate: {e}")))?;
    let labels = labels(&params, layout.points);
    let (positions_mm, missing) = read_samples(bytes, &layout, storage);
    let subjects = params
        .get("SUBJECTS", "NAMES")
        .map(|p| {
            p.strings()
                .iter()
                .map(|s| s.trim_matches(|c: char| c.is_whitespace() || c == '\0'))
                .filter(|s| !s.is_empty())
                .map(str::to_string)
                .collect()
        })
        .unwrap_or_default();
    let take = Take {
        name: name.to_string(),
        fps: f64::from(rate),
        labels,
        positions_mm,
        missing,
    };
    Ok((take, subjects))
}

/// The residual of every sample of a C3D file (frame-major, one per point and frame, as
/// [`parse`]'s `missing`), in mm: -1 where the sample is missing (as [`parse`] reads it);
/// otherwise, in float storage the 4th word as stored (in the file's units, scaled to mm), in
/// integer storage the residual byte (the 4th word's low byte) times |`POINT:SCALE`|.
pub fn residuals(name: &str, bytes: &[u8]) -> Result<Vec<f32>, FormatError> {
    let (_, layout, storage, _) = prepare(name, bytes)?;
    crate::formats::bvh::check_output_size(name, layout.frames, layout.points)?;
    let mut out = Vec::with_capacity(layout.frames * layout.points);
    each_point(bytes, &layout, storage, |p| {
        let (_, gone) = storage.point(p);
        out.push(if gone {
            -1.0
        } else if storage.float {
            let w = storage.proc.f32([p[12], p[13], p[14], p[15]]);
            (f64::from(w) * storage.float_to_mm) as f32
        } else {
            let w = storage.proc.i16([p[6], p[7]]);
            (f64::from(w & 0xff) * storage.int_to_mm.abs()) as f32
        });
    });
    Ok(out)
}

/// The frames and points a C3D file holds, from its header and parameters (the layout that
/// fits the file), without reading a sample: what parsing it will cost can be checked first.
pub fn declared_size(name: &str, bytes: &[u8]) -> Result<(usize, usize), FormatError> {
    let (_, layout, _, _) = prepare(name, bytes)?;
    Ok((layout.frames, layout.points))
}

/// Header, parameters and the layout of the point data that fits the file.
fn prepare<'a>(
    name: &str,
    bytes: &'a [u8],
) -> Result<(Params<'a>, Layout, Storage, f32), FormatError> {
    let err = |what: String| FormatError::malformed(name, what);
    let len = bytes.len();
    if len < BLOCK {
        return Err(err(format!(
            "file of {len} bytes is shorter than the 512-byte C3D header"
        )));
    }
    if bytes[1] != KEY {
        return Err(err(format!(
            "not a C3D file: header byte 2 is 0x{:02x}, expected 0x50",
            bytes[1]
        )));
    }
    let param_block = usize::from(bytes[0]);
    if param_block < 2 {
        return Err(err(format!(
            "header puts the parameter section at block {param_block} (must be 2 or later)"
        )));
    }
    let param_start = (param_block - 1) * BLOCK;
    if param_start + 4 > len {
        return Err(err(format!(
            "parameter section at block {param_block} runs past end of file (size {len})"
        )));
    }
    let proc_code = bytes[param_start + 3];
    let proc = Processor::from_code(proc_code).ok_or_else(|| {
        err(format!(
            "unknown processor type {proc_code} in parameter section (expected 84 Intel, 85 DEC or 86 SGI/MIPS)"
        ))
    })?;
    let b = Bytes { data: bytes, proc };
    let header = read_header(&b);

    // The block count in the parameter header is often wrong (too small); the header's data
    // start, when it lies after the parameters, bounds the section too.
    let declared_end = param_start + usize::from(bytes[param_start + 2]) * BLOCK;
    let header_data = usize::from(header.data_start).saturating_sub(1) * BLOCK;
    let section_end = declared_end.max(header_data).min(len);
    let params = parse_params(name, &b, param_start, section_end)?;
    let point = |n: &str| params.get("POINT", n);

    let rate = positive(point("RATE").and_then(|p| p.float(proc)))
        .or(positive(Some(header.rate)))
        .ok_or_else(|| {
            err(format!(
                "no usable point rate (POINT:RATE {:?}, header rate {})",
                point("RATE").and_then(|p| p.float(proc)),
                header.rate
            ))
        })?;
    let scale = point("SCALE")
        .and_then(|p| p.float(proc))
        .filter(|s| s.is_finite())
        .or(Some(header.scale).filter(|s| s.is_finite()))
        .ok_or_else(|| err("no finite POINT:SCALE nor header scale".to_string()))?;
    let mm = unit_factor(name, point("UNITS"))?;

    let storage = Storage {
        proc,
        float: scale < 0.0,
        int_to_mm: f64::from(scale.abs()) * mm,
        float_to_mm: mm,
    };
    let c = candidates(&params, &header, proc, rate, param_block, len).map_err(err)?;
    let layout = choose_layout(&c, storage.value_bytes(), len).map_err(|l| {
        err(format!(
            "point data does not fit in the file: {} frames of {} points and {} analog values \
             ({} each) from block {} need {} bytes, file has {len}",
            l.frames,
            l.points,
            l.analog_per_frame,
            if storage.float {
                "float, 4 bytes"
            } else {
                "int16, 2 bytes"
            },
            l.data_offset / BLOCK + 1,
            l.data_bytes(storage.value_bytes())
                .and_then(|n| n.checked_add(l.data_offset))
                .map_or_else(|| "more than usize".to_string(), |n| n.to_string()),
        ))
    })?;
    Ok((params, layout, storage, rate))
}

/// Ordered alternatives for each layout quantity, most trusted first: the parameters, then the
/// header, then (frames only) what the file size implies.
struct Candidates {
    data_offsets: Vec<usize>,
    points: Vec<usize>,
    analog_per_frame: Vec<usize>,
    frames: Vec<usize>,
    /// `POINT:FRAMES` is 65535 (a saturated int16) or absent: the frames present in the file
    /// are a candidate too.
    count_from_size: bool,
}

fn candidates(
    params: &Params,
    header: &Header,
    proc: Processor,
    rate: f32,
    param_block: usize,
    len: usize,
) -> Result<Candidates, String> {
    let point = |n: &str| params.get("POINT", n);
    let count = |p: Option<&Param>| {
        p.and_then(|p| p.count(proc))
            .map(|n| usize::try_from(n).unwrap_or(usize::MAX))
    };

    let mut data_offsets = Vec::new();
    let param_start = count(point("DATA_START"));
    for s in [param_start, Some(usize::from(header.data_start))]
        .into_iter()
        .flatten()
    {
        // Block 1 is the header; 0 and 1 are placeholders some writers leave (sample_13). Data
        // may start right at the end of the file when there are no frames.
        let offset = s.saturating_sub(1).saturating_mul(BLOCK);
        if s >= 2 && s != param_block && offset <= len {
            push_unique(&mut data_offsets, offset);
        }
    }
    if data_offsets.is_empty() {
        return Err(format!(
            "no valid data start block (POINT:DATA_START {param_start:?}, header {}; file has {len} bytes)",
            header.data_start
        ));
    }

    let mut points = Vec::new();
    if let Some(n) = count(point("USED")) {
        points.push(n);
    }
    push_unique(&mut points, usize::from(header.points));

    let mut analog_per_frame = Vec::new();
    match count(params.get("ANALOG", "USED")) {
        // No channels means no analog words, whatever the header says (older CMU files).
        Some(0) => analog_per_frame.push(0),
        Some(used) => {
            let ratio = positive(params.get("ANALOG", "RATE").and_then(|p| p.float(proc)))
                .map(|ar| f64::from(ar) / f64::from(rate));
            // A non-integer rate ratio (sample_11: 1000 Hz / 60 Hz) leaves only the header's
            // count.
            if let Some(r) = ratio.filter(|r| (r - r.round()).abs() < 1e-3 && r.round() >= 1.0) {
                if let Some(n) = used.checked_mul(r.round() as usize) {
                    analog_per_frame.push(n);
                }
            }
            push_unique(&mut analog_per_frame, usize::from(header.analog_per_frame));
        }
        None => analog_per_frame.push(usize::from(header.analog_per_frame)),
    }

    let header_frames = (header.last_frame >= header.first_frame)
        .then(|| usize::from(header.last_frame - header.first_frame) + 1);
    let param_frames = count(point("FRAMES"));
    let saturated =
        param_frames == Some(65535) || (param_frames.is_none() && header.last_frame == 65535);
    let mut frames = Vec::new();
    if saturated {
        if let Some(n) = count(point("LONG_FRAMES")) {
            frames.push(n);
        }
        // Each field is a 32-bit frame number stored as two int16 words, low word first.
        let field = |n: &str| {
            params.get("TRIAL", n).map(|p| {
                let w = p.u16s(proc);
                u64::from(w.first().copied().unwrap_or(0))
                    + (u64::from(w.get(1).copied().unwrap_or(0)) << 16)
            })
        };
        if let (Some(s), Some(e)) = (field("ACTUAL_START_FIELD"), field("ACTUAL_END_FIELD")) {
            if e >= s && s > 0 {
                push_unique(
                    &mut frames,
                    usize::try_from(e - s + 1).unwrap_or(usize::MAX),
                );
            }
        }
    }
    for n in [param_frames, header_frames].into_iter().flatten() {
        push_unique(&mut frames, n);
    }
    let count_from_size = saturated || frames.is_empty();
    Ok(Candidates {
        data_offsets,
        points,
        analog_per_frame,
        frames,
        count_from_size,
    })
}

/// The first candidate combination whose data fits in the file, or `Err` with the most trusted
/// one (for the error message). Real files disagree between header and parameters (too many
/// frames, too many points, analog rates); a wrong combination almost never fits exactly, and
/// trying the trusted values first keeps the parameters authoritative when both fit.
fn choose_layout(c: &Candidates, value_bytes: usize, len: usize) -> Result<Layout, Layout> {
    let mut first_tried = None;
    for &data_offset in &c.data_offsets {
        for &points in &c.points {
            for &analog_per_frame in &c.analog_per_frame {
                let mut layout = Layout {
                    data_offset,
                    points,
                    analog_per_frame,
                    frames: 0,
                };
                let mut counts = c.frames.clone();
                if c.count_from_size {
                    if let Some(fb) = layout.frame_bytes(value_bytes).filter(|&fb| fb > 0) {
                        push_unique(&mut counts, (len - data_offset) / fb);
                    }
                }
                // Zero frames only when nothing else is declared.
                if counts.iter().any(|&n| n > 0) {
                    counts.retain(|&n| n > 0);
                } else {
                    counts = vec![0];
                }
                for frames in counts {
                    layout.frames = frames;
                    first_tried.get_or_insert(layout);
                    if layout.fits(value_bytes, len) {
                        return Ok(layout);
                    }
                }
            }
        }
    }
    // Every candidate list is non-empty, so something was tried.
    Err(first_tried.unwrap_or(Layout {
        data_offset: 0,
        points: 0,
        analog_per_frame: 0,
        frames: 0,
    }))
}

/// How point values are stored.
#[derive(Clone, Copy)]
struct Storage {
    proc: Processor,
    /// Negative POINT:SCALE: IEEE/VAX floats already in file units.
    float: bool,
    /// Integer storage: |POINT:SCALE| times the unit factor.
    int_to_mm: f64,
    float_to_mm: f64,
}

impl Storage {
    fn value_bytes(self) -> usize {
        if self.float {
            4
        } else {
            2
        }
    }

    /// Position in mm and the missing flag of one point record (4 values).
    fn point(self, p: &[u8]) -> ([f32; 3], bool) {
        let (xyz, gone) = if self.float {
            let v = |i: usize| {
                self.proc
                    .f32([p[4 * i], p[4 * i + 1], p[4 * i + 2], p[4 * i + 3]])
            };
            let xyz = [v(0), v(1), v(2)].map(|c| (f64::from(c) * self.float_to_mm) as f32);
            (xyz, float_residual_missing(v(3)))
        } else {
            let v = |i: usize| self.proc.i16([p[2 * i], p[2 * i + 1]]);
            let xyz = [v(0), v(1), v(2)].map(|c| (f64::from(c) * self.int_to_mm) as f32);
            // The high byte is the camera mask, the low byte the residual; the word is negative
            // for an invalid point.
            (xyz, v(3) < 0)
        };
        if gone || xyz.iter().any(|c| !c.is_finite()) {
            ([0.0; 3], true)
        } else {
            (xyz, false)
        }
    }
}

/// Decodes the points of every frame, skipping the analog samples that follow them. `layout`
/// has been checked to fit in `bytes`.
fn read_samples(bytes: &[u8], layout: &Layout, storage: Storage) -> (Vec<f32>, Vec<bool>) {
    let (frames, points) = (layout.frames, layout.points);
    let mut positions_mm = Vec::with_capacity(frames * points * 3);
    let mut missing = Vec::with_capacity(frames * points);
    each_point(bytes, layout, storage, |p| {
        let (xyz, gone) = storage.point(p);
        positions_mm.extend_from_slice(&xyz);
        missing.push(gone);
    });
    (positions_mm, missing)
}

/// Calls `f` with the record (4 values) of every point of every frame, frame-major, skipping
/// the analog samples that follow them. `layout` has been checked to fit in `bytes`.
fn each_point(bytes: &[u8], layout: &Layout, storage: Storage, mut f: impl FnMut(&[u8])) {
    let frame_bytes = layout.frame_bytes(storage.value_bytes()).unwrap_or(0);
    let data = layout
        .data_bytes(storage.value_bytes())
        .and_then(|n| bytes.get(layout.data_offset..layout.data_offset.checked_add(n)?));
    if let (Some(data), true) = (data, layout.points > 0 && frame_bytes > 0) {
        for frame in data.chunks_exact(frame_bytes) {
            for p in frame
                .chunks_exact(4 * storage.value_bytes())
                .take(layout.points)
            {
                f(p);
            }
        }
    }
}

/// The 4th word of a float-storage point. Most writers store the residual as a float (negative =
/// invalid); some store the int16 residual/camera word converted to float, where an invalid
/// point has the sign bit of that 16-bit word set, i.e. a value in 32768..65536.
fn float_residual_missing(w: f32) -> bool {
    w.is_nan() || w < 0.0 || (32768.0..65536.0).contains(&w)
}

// ---------------------------------------------------------------------------------------------
// Writer

/// Appends one group or parameter record; returns the offset of its "next" field so the last
/// record's pointer can be zeroed.
fn push_record(out: &mut Vec<u8>, id: i8, name: &str, body: &[u8]) -> usize {
    let name = name.as_bytes();
    out.push(name.len() as u8);
    out.push(id as u8);
    out.extend_from_slice(name);
    let next_at = out.len();
    // "next" counts from the start of this field to the next record.
    let next = (2 + body.len()).min(i16::MAX as usize) as i16;
    out.extend_from_slice(&next.to_le_bytes());
    out.extend_from_slice(body);
    next_at
}

enum Data<'a> {
    Int(&'a [i16]),
    Float(&'a [f32]),
    /// Strings padded with blanks to `width` bytes each.
    Chars(usize, &'a [String]),
}

fn param_body(dims: &[usize], data: Data) -> Vec<u8> {
    let mut body = Vec::new();
    let (kind, bytes): (i8, Vec<u8>) = match data {
        Data::Int(v) => (2, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        Data::Float(v) => (4, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        Data::Chars(width, v) => (
            -1,
            v.iter()
                .flat_map(|s| {
                    let mut b = s.as_bytes().to_vec();
                    b.resize(width, b' ');
                    b
                })
                .collect(),
        ),
    };
    body.push(kind as u8);
    body.push(dims.len() as u8);
    body.extend(dims.iter().map(|&d| d.min(255) as u8));
    body.extend_from_slice(&bytes);
    body.push(0); // no description
    body
}

/// Cuts a label to at most `max` bytes on a char boundary.
fn truncate_bytes(s: &str, max: usize) -> String {
    let mut end = s.len().min(max);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    s[..end].to_string()
}

/// Writes `take` as an Intel, float-storage C3D (POINT:SCALE -1, units mm, residual 0 for present
/// samples, -1 with zero coordinates for missing ones) that ezc3d and py-c3d open.
///
/// `parse(write(t))` returns the same labels, fps, missing mask and present positions, provided
/// the labels contain no ':' (a prefix would be stripped), no surrounding blanks, and are at most
/// 255 bytes. Frame counts above 65535 go to `POINT:LONG_FRAMES` and the 32-bit `TRIAL` fields;
/// point counts above 65535 cannot be represented in C3D and are saturated.
pub fn write(take: &Take) -> Vec<u8> {
    write_with_residuals(take, &[])
}

/// [`write()`], each present sample's residual (the 4th word of its point, mm) taken from
/// `residuals` (frame-major, one per sample, as `take.missing`): a finite value of 0 or more
/// is written as it is, anything else (NaN, negative, or past the end of `residuals`: pass
/// `&[]` for all zero) as 0, so a present sample is never read as missing. Missing samples
/// are -1, as [`write()`] writes them.
pub fn write_with_residuals(take: &Take, residuals: &[f32]) -> Vec<u8> {
    let points = take.points();
    let frames = take.frames();
    let frames16 = frames.min(65535) as u16 as i16;
    let labels: Vec<String> = take.labels.iter().map(|l| truncate_bytes(l, 255)).collect();
    let width = labels.iter().map(|l| l.len()).max().unwrap_or(0).max(1);
    // A record's "next" offset is an int16, so a LABELS chunk must stay under 32 KB.
    let chunk = (32000 / width).clamp(1, 255);
    let blank = vec![String::new(); points];

    let mut params = vec![0x01, KEY, 0, 84];
    let mut last_next = push_record(&mut params, -1, "POINT", &[0]);
    let mut records: Vec<(i8, String, Vec<u8>)> = vec![
        (
            1,
            "USED".into(),
            param_body(&[], Data::Int(&[points.min(65535) as u16 as i16])),
        ),
        (1, "SCALE".into(), param_body(&[], Data::Float(&[-1.0]))),
        (
            1,
            "RATE".into(),
            param_body(&[], Data::Float(&[take.fps as f32])),
        ),
        // DATA_START is patched below, once the section size is known.
        (1, "DATA_START".into(), param_body(&[], Data::Int(&[0]))),
        (1, "FRAMES".into(), param_body(&[], Data::Int(&[frames16]))),
        (
            1,
            "LONG_FRAMES".into(),
            param_body(&[], Data::Float(&[frames as f32])),
        ),
        (
            1,
            "UNITS".into(),
            param_body(&[2], Data::Chars(2, &["mm".into()])),
        ),
    ];
    let chunks: Vec<_> = if points == 0 {
        vec![(0, 0)]
    } else {
        (0..points)
            .step_by(chunk)
            .map(|s| (s, (s + chunk).min(points)))
            .collect()
    };
    for (k, &(s, e)) in chunks.iter().enumerate() {
        let suffix = if k == 0 {
            String::new()
        } else {
            (k + 1).to_string()
        };
        records.push((
            1,
            format!("LABELS{suffix}"),
            param_body(&[width, e - s], Data::Chars(width, &labels[s..e])),
        ));
        records.push((
            1,
            format!("DESCRIPTIONS{suffix}"),
            param_body(&[1, e - s], Data::Chars(1, &blank[s..e])),
        ));
    }
    let frame_words = |n: usize| {
        [
            (n & 0xffff) as u16 as i16,
            (n >> 16).min(0xffff) as u16 as i16,
        ]
    };
    records.extend([
        (-2, "ANALOG".into(), vec![0]),
        (2, "USED".into(), param_body(&[], Data::Int(&[0]))),
        (2, "RATE".into(), param_body(&[], Data::Float(&[0.0]))),
        (2, "GEN_SCALE".into(), param_body(&[], Data::Float(&[1.0]))),
        (2, "SCALE".into(), param_body(&[0], Data::Float(&[]))),
        (2, "OFFSET".into(), param_body(&[0], Data::Int(&[]))),
        (2, "LABELS".into(), param_body(&[1, 0], Data::Chars(1, &[]))),
        (
            2,
            "DESCRIPTIONS".into(),
            param_body(&[1, 0], Data::Chars(1, &[])),
        ),
        (2, "UNITS".into(), param_body(&[1, 0], Data::Chars(1, &[]))),
        (-3, "FORCE_PLATFORM".into(), vec![0]),
        (3, "USED".into(), param_body(&[], Data::Int(&[0]))),
        (-4, "TRIAL".into(), vec![0]),
        (
            4,
            "ACTUAL_START_FIELD".into(),
            param_body(&[2], Data::Int(&frame_words(1))),
        ),
        (
            4,
            "ACTUAL_END_FIELD".into(),
            param_body(&[2], Data::Int(&frame_words(frames))),
        ),
    ]);
    let mut data_start_at = 0;
    for (id, name, body) in &records {
        last_next = push_record(&mut params, *id, name, body);
        if *id == 1 && name == "DATA_START" {
            // type, ndims, then the int16 value.
            data_start_at = last_next + 2 + 2;
        }
    }
    // The last record's zero "next" offset, and a zero name length after it, end the section.
    params[last_next] = 0;
    params[last_next + 1] = 0;
    params.push(0);
    let param_blocks = params.len().div_ceil(BLOCK);
    params.resize(param_blocks * BLOCK, 0);
    params[2] = param_blocks.min(255) as u8;
    let data_start = (2 + param_blocks).min(65535) as u16;
    params[data_start_at..data_start_at + 2].copy_from_slice(&data_start.to_le_bytes());

    let mut out = vec![0u8; BLOCK];
    out[0] = 2;
    out[1] = KEY;
    let mut word = |i: usize, v: u16| out[2 * i..2 * i + 2].copy_from_slice(&v.to_le_bytes());
    word(1, points.min(65535) as u16);
    word(2, 0); // analog values per frame
    word(3, 1); // first frame
    word(4, frames.min(65535) as u16); // last frame (0 < first: no frames)
    word(5, 0); // interpolation gap
    word(8, data_start);
    word(9, 0); // analog samples per channel per frame
    out[12..16].copy_from_slice(&(-1.0f32).to_le_bytes());
    out[20..24].copy_from_slice(&(take.fps as f32).to_le_bytes());
    out.extend_from_slice(&params);

    out.reserve(frames * points * 16 + BLOCK);
    for f in 0..frames {
        for p in 0..points {
            let i = f * points + p;
            let gone = take.missing.get(i).copied().unwrap_or(true);
            let xyz = if gone {
                [0.0; 3]
            } else {
                take.positions_mm
                    .get(3 * i..3 * i + 3)
                    .map_or([0.0; 3], |s| [s[0], s[1], s[2]])
            };
            for c in xyz {
                out.extend_from_slice(&c.to_le_bytes());
            }
            let residual = if gone {
                -1.0f32
            } else {
                residuals
                    .get(i)
                    .copied()
                    .filter(|r| r.is_finite() && *r >= 0.0)
                    .unwrap_or(0.0)
            };
            out.extend_from_slice(&residual.to_le_bytes());
        }
    }
    out.resize(out.len().div_ceil(BLOCK) * BLOCK, 0);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vax_known_values() {
        assert_eq!(vax_to_f32([0x80, 0x40, 0x00, 0x00]), 1.0);
        assert_eq!(vax_to_f32([0x80, 0xc0, 0x00, 0x00]), -1.0);
        assert_eq!(vax_to_f32([0x00, 0x40, 0x00, 0x00]), 0.5);
        // 120.0 (POINT:RATE of CMU 05_13): IEEE 0x42f00000, VAX high word 0x43f0.
        assert_eq!(vax_to_f32([0xf0, 0x43, 0x00, 0x00]), 120.0);
        // The low word carries the low fraction bits: 1 + 2^-23.
        assert_eq!(vax_to_f32([0x80, 0x40, 0x01, 0x00]), 1.0 + f32::EPSILON);
    }

    #[test]
    fn vax_zero_reserved_and_extremes() {
        assert_eq!(vax_to_f32([0, 0, 0, 0]), 0.0);
        // Exponent 0 with other bits set is still zero ("dirty zero").
        assert_eq!(vax_to_f32([0x12, 0x00, 0x34, 0x56]), 0.0);
        assert!(vax_to_f32([0x00, 0x80, 0x00, 0x00]).is_nan());
        // Largest VAX value, (1 - 2^-24) * 2^127, fits in an IEEE f32.
        let max = vax_to_f32([0xff, 0x7f, 0xff, 0xff]);
        assert!(max.is_finite());
        assert_eq!(max, f32::from_bits(0x7eff_ffff));
        // Smallest exponents become IEEE subnormals: 0.5 * 2^-127 = 2^-128.
        assert_eq!(vax_to_f32([0x80, 0x00, 0x00, 0x00]), 2f32.powi(-128));
        assert_eq!(vax_to_f32([0x00, 0x01, 0x00, 0x00]), 2f32.powi(-127));
    }

    #[test]
    fn vax_round_trips_ieee_normals() {
        for v in [3.5f32, -0.1, 1234.5678, 1e-30, 6.0e37] {
            let ieee = v.to_bits();
            let vax = ieee + (2 << 23);
            let words = vax.to_le_bytes();
            assert_eq!(vax_to_f32([words[2], words[3], words[0], words[1]]), v);
        }
    }

    #[test]
    fn labels_are_cleaned() {
        assert_eq!(clean_label("TakeoMonday:LBWT    "), "LBWT");
        assert_eq!(clean_label("a:b: RFHD\0\0"), "RFHD");
        assert_eq!(clean_label("  r should "), "r should");
        assert_eq!(clean_label("Subject:"), "");
    }

    #[test]
    fn residuals_are_written_and_read_back_with_the_positions() {
        let take = Take {
            name: "r".into(),
            fps: 100.0,
            labels: vec!["A".into(), "B".into()],
            positions_mm: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 0.0, 0.0, 0.0],
            missing: vec![false, false, false, true],
        };
        // Measured 0, an expected error, an unknown one (NaN: 0), a missing sample (-1).
        let bytes = write_with_residuals(&take, &[0.0, 12.5, f32::NAN, 3.0]);
        let back = parse("r", &bytes).unwrap();
        assert_eq!(back.missing, take.missing);
        assert_eq!(back.positions_mm, take.positions_mm);
        assert_eq!(residuals("r", &bytes).unwrap(), vec![0.0, 12.5, 0.0, -1.0]);
        assert_eq!(
            residuals("r", &write(&take)).unwrap(),
            vec![0.0, 0.0, 0.0, -1.0]
        );
    }

    #[test]
    fn float_residual_rules() {
        assert!(!float_residual_missing(0.0));
        assert!(!float_residual_missing(1.5));
        assert!(!float_residual_missing(0x7f02 as f32));
        assert!(float_residual_missing(-1.0));
        assert!(float_residual_missing(f32::NAN));
        assert!(float_residual_missing(0xffff as f32));
    }
}
