//! BVH (Biovision hierarchy) importer; the principal function is [`parse`].
//!
//! Conventions:
//! - Each joint's local transform is `translation(t) * R(ch1) * R(ch2) * R(ch3)`, the rotation
//!   channels applied in the order listed (intrinsic), angles in degrees. `t` is the OFFSET with
//!   each axis that has a position channel **replaced** by that channel, as Blender and
//!   MotionBuilder read it (files that give every joint 6 channels repeat the offset in them).
//!   CMU's only positional joint is the zero-offset root, so for CMU files replacing and adding
//!   are the same. Position channels act before the rotations, wherever they appear in
//!   `CHANNELS`.
//! - One output point per `ROOT`/`JOINT`, labelled by its name, in file order; `End Site`s are
//!   not output (they carry no channels and no name).
//! - BVH has no unit: [`parse_with`] takes one, or decides it from the skeleton's size
//!   ([`super::units`]): the leg when a built-in or given rig profile names hips, knees and
//!   ankles, else the pose's vertical extent. CMU's cgspeed files come out in CMU units
//!   ([`CMU_UNIT_MM`]; the femur OFFSET is ~7.6 units = ~430 mm). A given unit is measured the
//!   same way: with [`BvhOptions::check_unit`], one that makes the performer no human is
//!   [`FormatError::ImplausibleUnit`]. The Y-up BVH frame is rotated
//!   into the Z-up take frame, `(x, y, z) -> (x, -z, y)`.
//! - fps = 1 / `Frame Time`, snapped to the nearest integer when within 0.1% (`.0083333` -> 120).
//!
//! Errors name the file, the line and the problem (`frame N` counts MOTION rows from 0, like
//! [`Take`] frames); non-finite numbers are rejected, and the parser never panics or recurses on
//! the input's nesting depth.

use super::units::{self, LengthUnit, Measure, UnitDecision};
use super::FormatError;
#[cfg(doc)]
use super::CMU_UNIT_MM;
use crate::profile::skeleton::RigProfile;
use crate::take::Take;
use nalgebra::{Matrix3, Vector3};

/// One channel of a BVH joint: a position or a rotation (degrees) about axis 0, 1 or 2
/// (X, Y, Z).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    /// `Xposition`, `Yposition`, `Zposition`.
    Pos(usize),
    /// `Xrotation`, `Yrotation`, `Zrotation`.
    Rot(usize),
}

impl Channel {
    fn from_name(s: &str) -> Option<Channel> {
        let (axis, kind) = s.split_at_checked(1)?;
        let a = match axis {
            "X" | "x" => 0,
            "Y" | "y" => 1,
            "Z" | "z" => 2,
            _ => return None,
        };
        if kind.eq_ignore_ascii_case("position") {
            Some(Channel::Pos(a))
        } else if kind.eq_ignore_ascii_case("rotation") {
            Some(Channel::Rot(a))
        } else {
            None
        }
    }

    /// The channel's name as a file writes it (`Xposition`, `Zrotation`...).
    pub fn name(self) -> &'static str {
        const POS: [&str; 3] = ["Xposition", "Yposition", "Zposition"];
        const ROT: [&str; 3] = ["Xrotation", "Yrotation", "Zrotation"];
        match self {
            Channel::Pos(a) => POS[a],
            Channel::Rot(a) => ROT[a],
        }
    }
}

#[derive(Debug)]
struct Joint {
    name: String,
    parent: Option<usize>,
    /// `None` until the OFFSET line is read.
    offset: Option<[f64; 3]>,
    channels: Vec<Channel>,
    /// Index of this joint's first channel in a MOTION row.
    first_channel: usize,
    end_site: bool,
    /// Line of the ROOT/JOINT/End keyword, for messages.
    line: usize,
}

/// A whitespace-separated token and its 1-based line number.
#[derive(Clone, Copy)]
struct Tok<'a> {
    line: usize,
    text: &'a str,
}

/// The joint hierarchy of a BVH file: `(joint, parent)` for every joint but the End Sites, in
/// file order (the labels of [`parse`]'s take).
pub fn hierarchy(name: &str, bytes: &[u8]) -> Result<Vec<(String, Option<String>)>, FormatError> {
    let text = String::from_utf8_lossy(bytes);
    let mut lines = numbered(&text);
    let (joints, _) = read_hierarchy(&file_name(name), &mut lines)?;
    Ok(joints
        .iter()
        .filter(|j| !j.end_site)
        .map(|j| (j.name.clone(), j.parent.map(|p| joints[p].name.clone())))
        .collect())
}

/// What a BVH file declares before its rows, read without reading them: the frames (bounded
/// by the rows its bytes can hold), the points of the take (joints, End Sites omitted) and the
/// channels of a row. What parsing it would cost can be checked from these first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Declared {
    /// The `Frames:` count (0 without a `MOTION` section), at most the rows the file's bytes
    /// can hold (2 bytes per channel value).
    pub frames: usize,
    /// Joints, End Sites omitted: the take's points.
    pub points: usize,
    /// Channel values per row, over every joint.
    pub channels: usize,
}

/// [`Declared`] of a BVH file: its hierarchy and `Frames:` line.
pub fn declared_size(name: &str, bytes: &[u8]) -> Result<Declared, FormatError> {
    let text = String::from_utf8_lossy(bytes);
    let mut lines = numbered(&text);
    let (joints, motion_line) = read_hierarchy(&file_name(name), &mut lines)?;
    let motion = motion_line.is_ok();
    let channels: usize = joints.iter().map(|j| j.channels.len()).sum();
    let points = joints.iter().filter(|j| !j.end_site).count();
    let frames = if motion {
        lines
            .map(|(_, l)| l.trim())
            .find(|l| !l.is_empty())
            .and_then(|l| header_value(l, &["Frames"]))
            .and_then(|v| v.parse::<usize>().ok())
            .unwrap_or(0)
    } else {
        0
    };
    Ok(Declared {
        frames: frames.min(bytes.len() / (2 * channels.max(1)) + 1),
        points,
        channels,
    })
}

/// A BVH file as its channels: the hierarchy's text as it was, each joint's channels, and the
/// MOTION rows' values. What [`super::bvh_write`] cuts, resamples and writes back.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    /// The file's bytes before its `MOTION` line, unchanged.
    pub hierarchy: Vec<u8>,
    /// The joints with their channels, in file order (End Sites omitted).
    pub joints: Vec<MotionJoint>,
    /// `Frame Time:`, seconds.
    pub frame_time_s: f64,
    /// The rows' values, frame-major, [`Motion::channels`] a row, in the joints' order.
    pub values: Vec<f64>,
}

/// A joint of a [`Motion`]: its name and channels in the order the file lists them.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionJoint {
    /// The `ROOT`/`JOINT` name.
    pub name: String,
    /// Its channels, in file order (the order of its values in a row).
    pub channels: Vec<Channel>,
}

impl Motion {
    /// Values a row holds.
    pub fn channels(&self) -> usize {
        self.joints.iter().map(|j| j.channels.len()).sum()
    }

    /// Rows (frames).
    pub fn frames(&self) -> usize {
        self.values.len() / self.channels().max(1)
    }
}

/// Reads a BVH file as its channels ([`Motion`]), checked as [`parse`] checks it (the
/// hierarchy, the header, every row; the size bounded before the rows are read).
pub fn read_motion(name: &str, bytes: &[u8]) -> Result<Motion, FormatError> {
    let r = read_rows(name, bytes)?;
    // Lossy decoding keeps every '\n', so line numbers are the bytes' too.
    let start = match r.motion_line {
        1 => 0,
        l => bytes
            .iter()
            .enumerate()
            .filter(|&(_, &b)| b == b'\n')
            .nth(l - 2)
            .map_or(0, |(i, _)| i + 1),
    };
    Ok(Motion {
        hierarchy: bytes[..start].to_vec(),
        joints: r
            .joints
            .into_iter()
            .filter(|j| !j.end_site)
            .map(|j| MotionJoint {
                name: j.name,
                channels: j.channels,
            })
            .collect(),
        frame_time_s: r.frame_time,
        values: r.values,
    })
}

/// How [`parse_with`] reads lengths.
#[derive(Debug, Clone, Copy, Default)]
pub struct BvhOptions<'a> {
    /// The file's length unit; `None`: decided from the skeleton.
    pub unit: Option<LengthUnit>,
    /// A rig profile naming the hips, knees and ankles for that decision (besides the built-in
    /// ones).
    pub rig: Option<&'a RigProfile>,
    /// Refuse a given `unit` that makes the performer no human
    /// ([`units::check_given`]): a unit a person typed. Off for a unit already accepted (a
    /// stored take read again with the unit recorded at its import), and when the person
    /// forces it.
    pub check_unit: bool,
}

/// Parses a BVH file into a [`Take`] of world joint positions, the unit decided from the
/// skeleton. `name` is the take name (usually the file stem); messages call the file
/// `<name>.bvh`.
pub fn parse(name: &str, bytes: &[u8]) -> Result<Take, FormatError> {
    parse_with(name, bytes, &BvhOptions::default()).map(|(t, _)| t)
}

/// [`parse`] with a given unit or rig; also says which unit was used and why.
pub fn parse_with(
    name: &str,
    bytes: &[u8],
    opts: &BvhOptions,
) -> Result<(Take, UnitDecision), FormatError> {
    let file = file_name(name);
    let Rows {
        joints,
        values,
        n_frames,
        frame_time,
        ..
    } = read_rows(name, bytes)?;
    let n_channels: usize = joints.iter().map(|j| j.channels.len()).sum();
    let fps = snap_fps(1.0 / frame_time);
    let labels: Vec<String> = joints
        .iter()
        .filter(|j| !j.end_site)
        .map(|j| j.name.clone())
        .collect();
    let measure = || size_in_file_units(&joints, &values, n_frames, n_channels, &labels, opts.rig);
    let decision = match opts.unit {
        // No frames to measure: nothing to scale either; the take is empty (callers refuse it).
        Some(u) if n_frames == 0 => UnitDecision::explicit(u),
        None if n_frames == 0 => UnitDecision::from_file(
            LengthUnit::Cmu,
            LengthUnit::Cmu.mm(),
            "no frames: no size to read a unit from".into(),
        ),
        Some(u) if opts.check_unit => {
            units::check_given(u, measure()).map_err(|e| FormatError::ImplausibleUnit {
                file: file.clone(),
                what: e.to_string(),
            })?
        }
        Some(u) => UnitDecision::given(u, measure()),
        None => units::decide(measure()).map_err(|what| FormatError::Units {
            file: file.clone(),
            what,
        })?,
    };
    let positions_mm = forward_kinematics(
        &joints,
        &values,
        0..n_frames,
        n_channels,
        decision.mm_per_unit,
    )
    .map_err(|(f, j)| {
        FormatError::malformed(
            &file,
            format!(
                "frame {f}: joint {}: position overflows (values too large)",
                joints[j].name
            ),
        )
    })?;
    let missing = vec![false; n_frames * labels.len()];
    let take = Take {
        name: name.to_string(),
        fps,
        labels,
        positions_mm,
        missing,
    };
    Ok((take, decision))
}

/// A file's lines, numbered from 1. `split('\n')` + trimming handles LF and CRLF alike.
type Lines<'a> = std::iter::Map<
    std::iter::Enumerate<std::str::Split<'a, char>>,
    fn((usize, &'a str)) -> (usize, &'a str),
>;

fn numbered(text: &str) -> Lines<'_> {
    text.split('\n').enumerate().map(|(i, l)| (i + 1, l))
}

/// How messages name the file of take `name`.
fn file_name(name: &str) -> String {
    if name.to_ascii_lowercase().ends_with(".bvh") {
        name.to_string()
    } else {
        format!("{name}.bvh")
    }
}

/// `file`'s error at a line.
fn line_error(file: &str) -> impl Fn(usize, String) -> FormatError + '_ {
    move |line, what| FormatError::malformed(file, format!("line {line}: {what}"))
}

/// The joints of the HIERARCHY section and the `MOTION` line's number, or without one the
/// section's last line; `lines` is left after it.
fn read_hierarchy(
    file: &str,
    lines: &mut Lines<'_>,
) -> Result<(Vec<Joint>, Result<usize, usize>), FormatError> {
    let (tokens, motion_line) = hierarchy_tokens(lines);
    if tokens.is_empty() && motion_line.is_none() {
        return Err(FormatError::malformed(
            file,
            "empty file (expected HIERARCHY)",
        ));
    }
    let last_line = tokens.last().map_or(1, |t| t.line);
    let joints = parse_hierarchy(&tokens, last_line, &line_error(file))?;
    Ok((joints, motion_line.ok_or(last_line)))
}

/// A file read to its last row.
struct Rows {
    joints: Vec<Joint>,
    /// The `MOTION` line's number.
    motion_line: usize,
    /// The rows' values, frame-major.
    values: Vec<f64>,
    n_frames: usize,
    /// `Frame Time:`, seconds.
    frame_time: f64,
}

/// Reads the hierarchy, the header and every row, checked, the take's size bounded before the
/// rows are read.
fn read_rows(name: &str, bytes: &[u8]) -> Result<Rows, FormatError> {
    let file = file_name(name);
    let err = line_error(&file);
    let text = String::from_utf8_lossy(bytes);
    let mut lines = numbered(&text);
    let (joints, motion_line) = read_hierarchy(&file, &mut lines)?;
    let motion_line = motion_line.map_err(|last| err(last, "file ends before MOTION".into()))?;
    let n_channels: usize = joints.iter().map(|j| j.channels.len()).sum();
    // Rows of zero values would be indistinguishable from blank lines.
    if n_channels == 0 {
        return Err(err(motion_line, "HIERARCHY declares no CHANNELS".into()));
    }
    let n_points = joints.iter().filter(|j| !j.end_site).count();
    let (n_frames, frame_time, header_end) = motion_header(&mut lines, motion_line, &err)?;
    // Refuse a take too large to hold before reading a row: a file of a few hundred kilobytes
    // can declare thousands of channel-less joints over thousands of frames. The rows the file
    // can hold (a value takes at least 2 bytes) bound a `Frames:` that lies.
    let cap_rows = n_frames.min(bytes.len() / (2 * n_channels) + 1);
    check_output_size(&file, cap_rows, n_points)?;
    let shape = Shape {
        joints: &joints,
        n_channels,
        n_frames,
        cap_rows,
    };
    let (values, frame) = motion_rows(lines, &shape, header_end, &err)?;
    check_output_size(&file, frame, n_points)?;
    Ok(Rows {
        joints,
        motion_line,
        values,
        n_frames,
        frame_time,
    })
}

/// The HIERARCHY section's words, up to the `MOTION` line (its number, if there is one).
fn hierarchy_tokens<'a>(lines: &mut Lines<'a>) -> (Vec<Tok<'a>>, Option<usize>) {
    let mut tokens = Vec::new();
    for (ln, l) in lines {
        let mut words = l.split_whitespace().peekable();
        if words.peek() == Some(&"MOTION") {
            return (tokens, Some(ln));
        }
        tokens.extend(words.map(|text| Tok { line: ln, text }));
    }
    (tokens, None)
}

/// The `Frames:` and `Frame Time:` headers after `MOTION` (blank lines skipped): the frame
/// count, the frame time in seconds (checked to give a usable rate) and the line read last.
fn motion_header<'a, E>(
    lines: &mut impl Iterator<Item = (usize, &'a str)>,
    motion_line: usize,
    err: &E,
) -> Result<(usize, f64, usize), FormatError>
where
    E: Fn(usize, String) -> FormatError,
{
    let mut header = |what: &str| -> Result<(usize, String), FormatError> {
        for (ln, l) in lines.by_ref() {
            let t = l.trim();
            if !t.is_empty() {
                return Ok((ln, t.to_string()));
            }
        }
        Err(err(motion_line, format!("file ends before '{what}'")))
    };
    let (ln, l) = header("Frames:")?;
    let n_frames: usize = header_value(&l, &["Frames"])
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| {
            err(
                ln,
                format!("expected 'Frames: <count>', found '{}'", clip(&l)),
            )
        })?;
    let (ln, l) = header("Frame Time:")?;
    let frame_time: f64 = header_value(&l, &["Frame", "Time"])
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| {
            err(
                ln,
                format!("expected 'Frame Time: <seconds>', found '{}'", clip(&l)),
            )
        })?;
    if !(frame_time.is_finite() && frame_time > 0.0) {
        return Err(err(
            ln,
            format!("Frame Time must be positive, found {frame_time}"),
        ));
    }
    crate::take::check_fps(snap_fps(1.0 / frame_time))
        .map_err(|e| err(ln, format!("Frame Time {frame_time} s: {e}")))?;
    Ok((n_frames, frame_time, ln))
}

/// What the MOTION rows must hold.
struct Shape<'j> {
    joints: &'j [Joint],
    n_channels: usize,
    /// Rows `Frames:` declares.
    n_frames: usize,
    /// Rows the file's bytes can hold at most (the values' capacity).
    cap_rows: usize,
}

/// The MOTION rows: `n_channels` finite numbers each, exactly `n_frames` non-blank rows. The
/// values frame-major, and the rows read.
fn motion_rows<'a, E>(
    lines: impl Iterator<Item = (usize, &'a str)>,
    shape: &Shape<'_>,
    mut last_line: usize,
    err: &E,
) -> Result<(Vec<f64>, usize), FormatError>
where
    E: Fn(usize, String) -> FormatError,
{
    let Shape {
        joints,
        n_channels,
        n_frames,
        cap_rows,
    } = *shape;
    // Capacity is bounded by the bytes read so a lying `Frames:` cannot exhaust memory.
    let mut values: Vec<f64> = Vec::with_capacity(cap_rows * n_channels);
    let mut frame = 0usize;
    for (ln, l) in lines {
        last_line = ln;
        if l.trim().is_empty() {
            continue;
        }
        if frame == n_frames {
            return Err(err(
                ln,
                format!("more motion rows than 'Frames: {n_frames}' declares"),
            ));
        }
        let start = values.len();
        for tok in l.split_whitespace() {
            let k = values.len() - start;
            if k == n_channels {
                let found = l.split_whitespace().count();
                return Err(err(
                    ln,
                    format!("expected {n_channels} values, found {found}"),
                ));
            }
            let v: f64 = tok.parse().map_err(|_| {
                err(
                    ln,
                    format!(
                        "frame {frame}: channel {}: '{}' is not a number",
                        channel_label(joints, k),
                        clip(tok)
                    ),
                )
            })?;
            if !v.is_finite() {
                return Err(err(
                    ln,
                    format!(
                        "frame {frame}: channel {}: non-finite value '{}'",
                        channel_label(joints, k),
                        clip(tok)
                    ),
                ));
            }
            values.push(v);
        }
        let found = values.len() - start;
        if found != n_channels {
            return Err(err(
                ln,
                format!("expected {n_channels} values, found {found}"),
            ));
        }
        frame += 1;
    }
    if frame < n_frames {
        return Err(err(
            last_line,
            format!("truncated MOTION: 'Frames: {n_frames}' declared, {frame} rows found"),
        ));
    }
    Ok((values, frame))
}

/// The skeleton's size in file units, for the unit decision: the mean hip-knee-ankle length
/// when a rig profile names those joints, else the median vertical extent of up to 64 frames.
fn size_in_file_units(
    joints: &[Joint],
    values: &[f64],
    n_frames: usize,
    n_channels: usize,
    labels: &[String],
    rig: Option<&RigProfile>,
) -> Measure {
    let step = n_frames.div_ceil(64).max(1);
    let sample: Vec<usize> = (0..n_frames).step_by(step).collect();
    let mut poses: Vec<Vec<f32>> = Vec::with_capacity(sample.len());
    for &f in &sample {
        // Unit scale and Z up: a pose's height is its Z extent.
        if let Ok(p) = forward_kinematics(joints, values, f..f + 1, n_channels, 1.0) {
            poses.push(p);
        }
    }
    let rig_match = rig
        .and_then(|r| r.resolve(labels))
        .or_else(|| crate::profile::skeleton::detect_for(labels, false));
    let median = |mut v: Vec<f64>| -> f64 {
        if v.is_empty() {
            return 0.0;
        }
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    if let Some(m) = rig_match {
        let at = |c: &str| m.joints.iter().find(|(j, _)| *j == c).map(|&(_, i)| i);
        let legs: Vec<[usize; 3]> = [
            ("left_hip", "left_knee", "left_ankle"),
            ("right_hip", "right_knee", "right_ankle"),
        ]
        .iter()
        .filter_map(|(h, k, a)| Some([at(h)?, at(k)?, at(a)?]))
        .collect();
        if !legs.is_empty() {
            let d = |p: &[f32], a: usize, b: usize| {
                (0..3)
                    .map(|x| (p[3 * a + x] as f64 - p[3 * b + x] as f64).powi(2))
                    .sum::<f64>()
                    .sqrt()
            };
            let lengths: Vec<f64> = poses
                .iter()
                .map(|p| {
                    legs.iter()
                        .map(|&[h, k, a]| d(p, h, k) + d(p, k, a))
                        .sum::<f64>()
                        / legs.len() as f64
                })
                .collect();
            return Measure::Leg(median(lengths));
        }
    }
    let extents: Vec<f64> = poses
        .iter()
        .map(|p| {
            let z = p.chunks_exact(3).map(|v| v[2] as f64);
            let (lo, hi) = z.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            });
            hi - lo
        })
        .collect();
    Measure::Extent(median(extents))
}

/// `Frames: 344` -> `344`; also accepts `Frames 344` and `Frames :344`. `words` are the
/// case-insensitive words before the colon.
fn header_value<'a>(line: &'a str, words: &[&str]) -> Option<&'a str> {
    let mut rest = line;
    for w in words {
        rest = rest.trim_start();
        let (head, tail) = rest.split_at_checked(w.len())?;
        if !head.eq_ignore_ascii_case(w) {
            return None;
        }
        rest = tail;
    }
    let rest = rest.trim_start();
    let rest = rest.strip_prefix(':').unwrap_or(rest).trim();
    // Exactly one value must remain.
    (!rest.is_empty() && !rest.contains(char::is_whitespace)).then_some(rest)
}

/// Most coordinates a skeleton take may have: 2^26 (256 MiB of f32 positions), 480 times
/// the longest CMU take (4,499 frames x 31 joints), 16 minutes of a 100-joint rig at 120 fps.
pub const MAX_TAKE_VALUES: usize = 1 << 26;

/// Refuses takes whose positions would not fit the budget [`MAX_TAKE_VALUES`] (only adversarial
/// files get there: thousands of channel-less joints times thousands of rows), before they are
/// read.
pub(crate) fn check_output_size(
    file: &str,
    frames: usize,
    points: usize,
) -> Result<(), FormatError> {
    const MAX_VALUES: usize = MAX_TAKE_VALUES;
    match frames.checked_mul(points).and_then(|n| n.checked_mul(3)) {
        Some(n) if n <= MAX_VALUES => Ok(()),
        _ => Err(FormatError::Unsupported {
            file: file.to_string(),
            what: format!(
                "{frames} frames x {points} points is too large (at most {MAX_TAKE_VALUES} coordinates)"
            ),
        }),
    }
}

/// Integral rates are the norm; `.0083333` s must read as 120 Hz, not 120.0005.
fn snap_fps(fps: f64) -> f64 {
    let r = fps.round();
    if r > 0.0 && ((fps - r) / r).abs() <= 1e-3 {
        r
    } else {
        fps
    }
}

/// Keeps quoted input in messages short.
fn clip(s: &str) -> String {
    const MAX: usize = 40;
    if s.chars().count() <= MAX {
        s.to_string()
    } else {
        format!("{}...", s.chars().take(MAX).collect::<String>())
    }
}

/// `Hips.Xposition` for row column `k`.
fn channel_label(joints: &[Joint], k: usize) -> String {
    joints
        .iter()
        .find(|j| k >= j.first_channel && k < j.first_channel + j.channels.len())
        .map(|j| format!("{}.{}", j.name, j.channels[k - j.first_channel].name()))
        .unwrap_or_else(|| format!("#{k}"))
}

fn parse_hierarchy<E>(toks: &[Tok], last_line: usize, err: &E) -> Result<Vec<Joint>, FormatError>
where
    E: Fn(usize, String) -> FormatError,
{
    let mut p = HierarchyParser {
        toks,
        pos: 0,
        last_line,
        err,
        joints: Vec::new(),
        open: Vec::new(),
        n_channels: 0,
    };
    let first = p.next("HIERARCHY")?;
    if first.text != "HIERARCHY" {
        return Err(err(
            first.line,
            format!("expected HIERARCHY, found '{}'", clip(first.text)),
        ));
    }
    loop {
        let Some(t) = toks.get(p.pos).copied() else {
            return p.finish();
        };
        p.pos += 1;
        match t.text {
            "ROOT" | "JOINT" | "End" => p.joint(t)?,
            "OFFSET" => p.offset(t)?,
            "CHANNELS" => p.channels(t)?,
            "}" => p.close(t)?,
            other => {
                return Err(err(
                    t.line,
                    format!("unexpected '{}' in HIERARCHY", clip(other)),
                ));
            }
        }
    }
}

/// [`parse_hierarchy`]'s state: the words, where it is, the joints so far.
struct HierarchyParser<'t, 'a, E> {
    toks: &'t [Tok<'a>],
    pos: usize,
    last_line: usize,
    err: &'t E,
    joints: Vec<Joint>,
    /// Open `{` blocks, innermost last: an explicit stack so deep nesting cannot overflow ours.
    open: Vec<usize>,
    n_channels: usize,
}

impl<'a, E> HierarchyParser<'_, 'a, E>
where
    E: Fn(usize, String) -> FormatError,
{
    fn next(&mut self, what: &str) -> Result<Tok<'a>, FormatError> {
        let t = self.toks.get(self.pos).copied().ok_or_else(|| {
            (self.err)(
                self.last_line,
                format!("file ends in HIERARCHY, expected {what}"),
            )
        })?;
        self.pos += 1;
        Ok(t)
    }

    /// The innermost open joint, for a `what` keyword inside it.
    fn current(&self, t: Tok, what: &str) -> Result<usize, FormatError> {
        self.open
            .last()
            .copied()
            .ok_or_else(|| (self.err)(t.line, format!("{what} outside any joint")))
    }

    /// The words run out: every block closed and a ROOT seen.
    fn finish(self) -> Result<Vec<Joint>, FormatError> {
        if let Some(&j) = self.open.last() {
            return Err((self.err)(
                self.last_line,
                format!(
                    "file ends inside joint '{}' (missing '}}')",
                    self.joints[j].name
                ),
            ));
        }
        if self.joints.is_empty() {
            return Err((self.err)(self.last_line, "HIERARCHY has no ROOT".into()));
        }
        Ok(self.joints)
    }

    /// `ROOT name {`, `JOINT name {` or `End Site {`.
    fn joint(&mut self, t: Tok) -> Result<(), FormatError> {
        let err = self.err;
        let is_root = t.text == "ROOT";
        let end_site = t.text == "End";
        let parent = self.open.last().copied();
        match (is_root, parent) {
            (true, Some(_)) => return Err(err(t.line, "ROOT inside another joint".into())),
            (false, None) => return Err(err(t.line, format!("{} outside any ROOT", t.text))),
            (false, Some(p)) if self.joints[p].end_site => {
                return Err(err(t.line, "End Site cannot have children".into()));
            }
            _ => {}
        }
        // The name is the rest of the line (names may contain spaces), minus a `{`.
        let mut words = Vec::new();
        while let Some(w) = self
            .toks
            .get(self.pos)
            .filter(|w| w.line == t.line && w.text != "{")
        {
            words.push(w.text);
            self.pos += 1;
        }
        let name = words.join(" ");
        if name.is_empty() && !end_site {
            return Err(err(t.line, format!("{} without a name", t.text)));
        }
        let brace = self.next("'{'")?;
        if brace.text != "{" {
            return Err(err(
                brace.line,
                format!(
                    "expected '{{' after {} {name}, found '{}'",
                    t.text,
                    clip(brace.text)
                ),
            ));
        }
        let name = if end_site {
            format!(
                "{} End Site",
                parent.map_or("", |p| self.joints[p].name.as_str())
            )
        } else {
            name
        };
        self.joints.push(Joint {
            name,
            parent,
            offset: None,
            channels: Vec::new(),
            first_channel: self.n_channels,
            end_site,
            line: t.line,
        });
        self.open.push(self.joints.len() - 1);
        Ok(())
    }

    /// `OFFSET x y z`, once per joint.
    fn offset(&mut self, t: Tok) -> Result<(), FormatError> {
        let j = self.current(t, "OFFSET")?;
        if self.joints[j].offset.is_some() {
            return Err((self.err)(
                t.line,
                format!("second OFFSET for '{}'", self.joints[j].name),
            ));
        }
        let mut o = [0.0; 3];
        for v in &mut o {
            let n = self.next("an OFFSET value")?;
            *v = number(n, self.err, || {
                format!("OFFSET of '{}'", self.joints[j].name)
            })?;
        }
        self.joints[j].offset = Some(o);
        Ok(())
    }

    /// `CHANNELS n name...`, once per joint (not an End Site), no channel twice.
    fn channels(&mut self, t: Tok) -> Result<(), FormatError> {
        let err = self.err;
        let j = self.current(t, "CHANNELS")?;
        if self.joints[j].end_site {
            return Err(err(t.line, "End Site cannot have CHANNELS".into()));
        }
        if !self.joints[j].channels.is_empty() {
            return Err(err(
                t.line,
                format!("second CHANNELS for '{}'", self.joints[j].name),
            ));
        }
        let c = self.next("a channel count")?;
        let count: usize = c.text.parse().map_err(|_| {
            err(
                c.line,
                format!("expected a channel count, found '{}'", clip(c.text)),
            )
        })?;
        for _ in 0..count {
            let c = self.next("a channel name")?;
            let ch = Channel::from_name(c.text).ok_or_else(|| {
                err(
                    c.line,
                    format!(
                        "unknown channel '{}' for '{}' (expected X/Y/Z position/rotation)",
                        clip(c.text),
                        self.joints[j].name
                    ),
                )
            })?;
            if self.joints[j].channels.contains(&ch) {
                return Err(err(c.line, format!("channel {} repeated", ch.name())));
            }
            self.joints[j].channels.push(ch);
        }
        self.joints[j].first_channel = self.n_channels;
        self.n_channels += count;
        Ok(())
    }

    /// `}`: the innermost joint is complete (it must have had its OFFSET).
    fn close(&mut self, t: Tok) -> Result<(), FormatError> {
        let j = self
            .open
            .pop()
            .ok_or_else(|| (self.err)(t.line, "unmatched '}'".into()))?;
        if self.joints[j].offset.is_none() {
            return Err((self.err)(
                self.joints[j].line,
                format!("joint '{}' has no OFFSET", self.joints[j].name),
            ));
        }
        Ok(())
    }
}

fn number<E, F>(t: Tok, err: &E, what: F) -> Result<f64, FormatError>
where
    E: Fn(usize, String) -> FormatError,
    F: Fn() -> String,
{
    match t.text.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(err(
            t.line,
            format!("{}: non-finite value '{}'", what(), t.text),
        )),
        Err(_) => Err(err(
            t.line,
            format!("{}: '{}' is not a number", what(), clip(t.text)),
        )),
    }
}

/// Elementary (right-handed) rotation about axis 0/1/2 by `rad` radians.
pub(crate) fn axis_rotation(axis: usize, rad: f64) -> Matrix3<f64> {
    let (s, c) = rad.sin_cos();
    match axis {
        0 => Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c),
        1 => Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c),
        _ => Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0),
    }
}

/// File units, Y up -> mm (`mm_per_unit`), Z up. `None` when the result does not fit an `f32`.
pub(crate) fn to_take_frame(p: &Vector3<f64>, mm_per_unit: f64) -> Option<[f32; 3]> {
    let q = [p.x, -p.z, p.y].map(|v| (v * mm_per_unit) as f32);
    q.iter().all(|v| v.is_finite()).then_some(q)
}

/// World positions of the non-End-Site joints in `frames`, frame-major, scaled by
/// `mm_per_unit`. Joints are in file (pre-)order, so every parent precedes its children. Errs
/// with (frame, joint) on f32 overflow.
fn forward_kinematics(
    joints: &[Joint],
    values: &[f64],
    frames: std::ops::Range<usize>,
    n_channels: usize,
    mm_per_unit: f64,
) -> Result<Vec<f32>, (usize, usize)> {
    let n_out = joints.iter().filter(|j| !j.end_site).count();
    let mut out = Vec::with_capacity(frames.len() * n_out * 3);
    let mut rot = vec![Matrix3::identity(); joints.len()];
    let mut pos = vec![Vector3::zeros(); joints.len()];
    for f in frames {
        let row = &values[f * n_channels..(f + 1) * n_channels];
        for (i, j) in joints.iter().enumerate() {
            if j.end_site {
                continue;
            }
            let mut t = Vector3::from(j.offset.unwrap_or_default());
            let mut r = Matrix3::identity();
            for (k, ch) in j.channels.iter().enumerate() {
                let v = row[j.first_channel + k];
                match *ch {
                    Channel::Pos(a) => t[a] = v,
                    Channel::Rot(a) => r *= axis_rotation(a, v.to_radians()),
                }
            }
            match j.parent {
                Some(p) => {
                    pos[i] = pos[p] + rot[p] * t;
                    rot[i] = rot[p] * r;
                }
                None => {
                    pos[i] = t;
                    rot[i] = r;
                }
            }
            out.extend_from_slice(&to_take_frame(&pos[i], mm_per_unit).ok_or((f, i))?);
        }
    }
    Ok(out)
}
