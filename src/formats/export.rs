//! Exports of a take as text tables, and resampling to another frame rate.
//!
//! The principal type is [`Export`]: the frames of a take (or of a range of it) on an output
//! time line at some frame rate, numbered from the take's start at that rate, so that the
//! export of a range is part of the export of the whole take. [`Export::plan`] says how many
//! frames an export will have *before* any of them is made (the service bounds the output with
//! it); [`Export::make`] makes them; [`write_csv`] and [`write_trc`] print them.
//!
//! - **Resampling** is linear interpolation of each marker's position between the two
//!   neighbouring source frames; a sample is missing where either neighbour is (a gap stays a
//!   gap, never bridged), except at an output time that falls on a source frame, which is that
//!   frame's sample.
//! - **CSV**: a header `frame,time_s,<label>_x,<label>_y,<label>_z,...`, one row a frame,
//!   coordinates in mm with two decimals (0.01 mm, like the JSON frames), empty cells where a
//!   marker is missing; labels quoted as RFC 4180 says when they hold `,` `"` or a line break.
//! - **TRC** as OpenSim 4's `TRCFileAdapter` reads it: `PathFileType 4 (X/Y/Z) <file>`, the
//!   eight keys `DataRate CameraRate NumFrames NumMarkers Units OrigDataRate OrigDataStartFrame
//!   OrigNumFrames` and their values, the `Frame# Time <marker>...` row (each marker name
//!   followed by three tabs), the `X1 Y1 Z1 ...` row, a blank line, then one tab-separated row
//!   a frame, every field followed by a tab (so a missing last marker still counts its three
//!   empty fields), `Frame#` from 1. Missing markers are empty fields (OpenSim reads NaN).
//!   Coordinates are the service's world frame (Z up, mm); OpenSim's is Y up.

use crate::take::Take;
use std::fmt::Write as _;

/// Frames of an export: frames `first..first + count` at `fps`, frame `k` at time `k / fps`
/// seconds from the take's start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plan {
    /// Frames per second of the output.
    pub fps: f64,
    /// First output frame, numbered at `fps` from the take's start.
    pub first: usize,
    /// Output frames.
    pub count: usize,
}

/// Slack for times that should fall on a frame but miss it by rounding.
const EPS: f64 = 1e-9;

impl Plan {
    /// The output frames at `fps` whose times lie within the source frames `from..to` of a take
    /// at `source_fps` (from the time of frame `from` to that of frame `to - 1`). At the
    /// source's own rate this is exactly `from..to`.
    pub fn new(source_fps: f64, from: usize, to: usize, fps: f64) -> Plan {
        if fps == source_fps || to <= from {
            // An empty range stays where it was asked for, at the output rate.
            let first = if fps == source_fps {
                from
            } else {
                (from as f64 * fps / source_fps - EPS).ceil().max(0.0) as usize
            };
            return Plan {
                fps,
                first,
                count: to.saturating_sub(from),
            };
        }
        let ratio = fps / source_fps;
        let first = (from as f64 * ratio - EPS).ceil().max(0.0);
        let last = ((to - 1) as f64 * ratio + EPS).floor();
        let count = if last >= first {
            (last - first) as usize + 1
        } else {
            0
        };
        Plan {
            fps,
            first: first as usize,
            count,
        }
    }

    /// Seconds of output frame `i` (0-based within the plan) from the take's start.
    pub fn time(&self, i: usize) -> f64 {
        (self.first + i) as f64 / self.fps
    }
}

/// A take's frames on an output time line ([`Plan`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Export {
    /// The output frames the export holds.
    pub plan: Plan,
    /// The frames at `plan.fps` (its `fps` is the output rate).
    pub take: Take,
}

impl Export {
    /// Makes the frames of `plan` from `take` (source frames `from..to`, as given to
    /// [`Plan::new`]).
    pub fn make(take: &Take, from: usize, to: usize, plan: Plan) -> Export {
        let p = take.points();
        let f = p * 3;
        let mut positions_mm = Vec::with_capacity(plan.count * f);
        let mut missing = Vec::with_capacity(plan.count * p);
        if plan.fps == take.fps {
            let (a, b) = (plan.first, plan.first + plan.count);
            positions_mm.extend_from_slice(&take.positions_mm[a * f..b * f]);
            missing.extend_from_slice(&take.missing[a * p..b * p]);
        } else {
            let ratio = take.fps / plan.fps;
            for k in 0..plan.count {
                // Source position of the output frame, within the range by construction.
                let s = ((plan.first + k) as f64 * ratio).clamp(from as f64, (to - 1) as f64);
                let mut i = (s + EPS).floor() as usize;
                i = i.min(to - 1);
                let w = s - i as f64;
                if w <= 1e-6 {
                    positions_mm.extend_from_slice(&take.positions_mm[i * f..(i + 1) * f]);
                    missing.extend_from_slice(&take.missing[i * p..(i + 1) * p]);
                    continue;
                }
                let (wa, wb) = ((1.0 - w) as f32, w as f32);
                for pt in 0..p {
                    let (a, b) = ((i * p + pt) * 3, ((i + 1) * p + pt) * 3);
                    for ax in 0..3 {
                        positions_mm
                            .push(take.positions_mm[a + ax] * wa + take.positions_mm[b + ax] * wb);
                    }
                    missing.push(take.missing[i * p + pt] || take.missing[(i + 1) * p + pt]);
                }
            }
        }
        Export {
            plan,
            take: Take {
                name: take.name.clone(),
                fps: plan.fps,
                labels: take.labels.clone(),
                positions_mm,
                missing,
            },
        }
    }
}

/// Appends `v` mm rounded to 0.01 mm with two decimals (`-12.30`, `1500.05`); rounded in f32,
/// as the JSON frames are, so both give the same hundredths.
fn push_mm(out: &mut String, v: f32) {
    let h = (v * 100.0).round() as f64;
    if !h.is_finite() || h.abs() >= 1e15 {
        let _ = write!(out, "{v:.2}");
        return;
    }
    let h = h as i64;
    // Digits by hand, not through `fmt`: this is most of an export's time.
    let mut a = h.unsigned_abs();
    let mut buf = [0u8; 24];
    let mut i = buf.len();
    for k in 0.. {
        if k == 2 {
            i -= 1;
            buf[i] = b'.';
        }
        i -= 1;
        buf[i] = b'0' + (a % 10) as u8;
        a /= 10;
        if a == 0 && k >= 2 {
            break;
        }
    }
    if h < 0 {
        out.push('-');
    }
    out.push_str(std::str::from_utf8(&buf[i..]).expect("ASCII digits"));
}

/// Appends the time of a frame in seconds with six decimals (exact to the microsecond, enough
/// for every rate up to 10 kHz).
fn push_time(out: &mut String, t: f64) {
    let _ = write!(out, "{t:.6}");
}

/// A CSV field: quoted, with `"` doubled, when it holds `,` `"` or a line break.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The export as CSV (see the module doc).
pub fn write_csv(e: &Export) -> String {
    let t = &e.take;
    let (n, p) = (t.frames(), t.points());
    let mut out = String::with_capacity(64 + n * (16 + p * 30));
    out.push_str("frame,time_s");
    for l in &t.labels {
        let l = csv_field(l);
        for ax in ["x", "y", "z"] {
            // The quoted form closes before the suffix would be inside the quotes: quote the
            // whole column name instead.
            if l.starts_with('"') {
                let _ = write!(out, ",\"{}_{ax}\"", &l[1..l.len() - 1]);
            } else {
                let _ = write!(out, ",{l}_{ax}");
            }
        }
    }
    out.push('\n');
    for f in 0..n {
        let _ = write!(out, "{},", e.plan.first + f);
        push_time(&mut out, e.plan.time(f));
        for pt in 0..p {
            let missing = t.missing[f * p + pt];
            for ax in 0..3 {
                out.push(',');
                if !missing {
                    push_mm(&mut out, t.positions_mm[(f * p + pt) * 3 + ax]);
                }
            }
        }
        out.push('\n');
    }
    out
}

/// What a TRC file says of the data it came from (`OrigDataRate`, `OrigDataStartFrame`,
/// `OrigNumFrames`): the stored take's rate, the first source frame of the range (1-based) and
/// the source frames in the range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Origin {
    /// Frames per second of the stored take (`OrigDataRate`).
    pub fps: f64,
    /// First source frame of the range, 1-based (`OrigDataStartFrame`).
    pub start_frame: usize,
    /// Source frames in the range (`OrigNumFrames`).
    pub frames: usize,
}

/// A TRC marker name: tabs and line breaks (field and row separators) become `_`, and an empty
/// name (which OpenSim's reader would drop, miscounting the markers) becomes `M<n>`.
fn trc_name(label: &str, n: usize) -> String {
    let s: String = label
        .trim()
        .chars()
        .map(|c| {
            if matches!(c, '\t' | '\r' | '\n') {
                '_'
            } else {
                c
            }
        })
        .collect();
    if s.is_empty() {
        format!("M{n}")
    } else {
        s
    }
}

/// The rate as TRC headers print it: shortest form that reads back the same.
fn rate(fps: f64) -> String {
    format!("{fps}")
}

/// The export as a TRC file named `file_name` (see the module doc).
pub fn write_trc(e: &Export, file_name: &str, origin: Origin) -> String {
    let t = &e.take;
    let (n, p) = (t.frames(), t.points());
    let mut out = String::with_capacity(256 + p * 24 + n * (20 + p * 30));
    let file_name: String = file_name
        .chars()
        .map(|c| if c.is_control() { '_' } else { c })
        .collect();
    let _ = writeln!(out, "PathFileType\t4\t(X/Y/Z)\t{file_name}");
    out.push_str(
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\t\
         OrigNumFrames\n",
    );
    let _ = writeln!(
        out,
        "{r}\t{r}\t{n}\t{p}\tmm\t{}\t{}\t{}",
        rate(origin.fps),
        origin.start_frame,
        origin.frames,
        r = rate(e.plan.fps),
    );
    out.push_str("Frame#\tTime\t");
    for (i, l) in t.labels.iter().enumerate() {
        let _ = write!(out, "{}\t\t\t", trc_name(l, i + 1));
    }
    out.push_str("\n\t\t");
    for i in 1..=p {
        let _ = write!(out, "X{i}\tY{i}\tZ{i}\t");
    }
    out.push_str("\n\n");
    for f in 0..n {
        let _ = write!(out, "{}\t", e.plan.first + f + 1);
        push_time(&mut out, e.plan.time(f));
        out.push('\t');
        for pt in 0..p {
            let missing = t.missing[f * p + pt];
            for ax in 0..3 {
                if !missing {
                    push_mm(&mut out, t.positions_mm[(f * p + pt) * 3 + ax]);
                }
                out.push('\t');
            }
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two markers moving along X at 1 mm per frame (marker 1 100 mm further), 10 fps, marker 1
    /// missing in frame 2.
    fn ramp() -> Take {
        let n = 5;
        let mut positions_mm = Vec::new();
        let mut missing = Vec::new();
        for f in 0..n {
            for pt in 0..2 {
                positions_mm.extend([f as f32 + 100.0 * pt as f32, 0.0, 1000.0]);
                missing.push(pt == 1 && f == 2);
            }
        }
        Take {
            name: "ramp".into(),
            fps: 10.0,
            labels: vec!["A".into(), "B,1".into()],
            positions_mm,
            missing,
        }
    }

    #[test]
    fn plans_at_the_source_rate_are_the_range_and_others_align_to_the_start() {
        assert_eq!(
            Plan::new(120.0, 10, 20, 120.0),
            Plan {
                fps: 120.0,
                first: 10,
                count: 10
            }
        );
        // 10 fps frames 1..5 span 0.1..0.4 s: at 20 fps frames 2..=8.
        let p = Plan::new(10.0, 1, 5, 20.0);
        assert_eq!((p.first, p.count), (2, 7));
        // At 3 fps: 0.333 s only.
        let p = Plan::new(10.0, 1, 5, 3.0);
        assert_eq!((p.first, p.count), (1, 1));
        // 120 -> 30 fps over frames 0..263 (0..2.183 s): frames 0..=65.
        assert_eq!(Plan::new(120.0, 0, 263, 30.0).count, 66);
        assert_eq!(Plan::new(120.0, 5, 5, 30.0).count, 0);
        assert_eq!(Plan::new(120.0, 8, 8, 30.0).first, 2);
        assert_eq!(Plan::new(120.0, 8, 8, 120.0).first, 8);
    }

    #[test]
    fn resampling_interpolates_and_keeps_gaps() {
        let t = ramp();
        let plan = Plan::new(t.fps, 0, 5, 20.0);
        let e = Export::make(&t, 0, 5, plan);
        assert_eq!(e.take.frames(), 9);
        assert_eq!(e.take.fps, 20.0);
        // Output frame 3 is source frame 1.5: A at x = 1.5.
        assert!((e.take.position(3, 0)[0] - 1.5).abs() < 1e-5);
        // B is missing at source frame 2: output frames 3, 4, 5 (1.5, 2, 2.5) lack it.
        let b: Vec<bool> = (0..9).map(|f| e.take.is_missing(f, 1)).collect();
        assert_eq!(
            b,
            [false, false, false, true, true, true, false, false, false]
        );
        assert!((e.take.position(6, 1)[0] - 103.0).abs() < 1e-5);
    }

    #[test]
    fn csv_has_the_header_and_empty_cells_for_missing_markers() {
        let t = ramp();
        let e = Export::make(&t, 1, 3, Plan::new(t.fps, 1, 3, t.fps));
        let csv = write_csv(&e);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "frame,time_s,A_x,A_y,A_z,\"B,1_x\",\"B,1_y\",\"B,1_z\""
        );
        assert_eq!(lines[1], "1,0.100000,1.00,0.00,1000.00,101.00,0.00,1000.00");
        assert_eq!(lines[2], "2,0.200000,2.00,0.00,1000.00,,,");
        assert_eq!(lines.len(), 3);
    }

    #[test]
    fn trc_rows_count_every_field_and_header_names_the_rates() {
        let t = ramp();
        let e = Export::make(&t, 0, 5, Plan::new(t.fps, 0, 5, 20.0));
        let origin = Origin {
            fps: 10.0,
            start_frame: 1,
            frames: 5,
        };
        let trc = write_trc(&e, "ramp.trc", origin);
        let lines: Vec<&str> = trc.split('\n').collect();
        assert_eq!(lines[0], "PathFileType\t4\t(X/Y/Z)\tramp.trc");
        assert_eq!(lines[2], "20\t20\t9\t2\tmm\t10\t1\t5");
        assert_eq!(lines[3], "Frame#\tTime\tA\t\t\tB,1\t\t\t");
        assert_eq!(lines[4], "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\t");
        assert_eq!(lines[5], "");
        assert_eq!(lines[9], "4\t0.150000\t1.50\t0.00\t1000.00\t\t\t\t");
        assert_eq!(push(-0.004), "0.00");
        assert_eq!(push(-12.345), "-12.35");
        assert_eq!(push(0.05), "0.05");
        assert_eq!(push(-0.5), "-0.50");
        assert_eq!(push(1500.0), "1500.00");
        assert_eq!(push(123456.78), "123456.78");
        assert_eq!(push(f32::NAN), "NaN");
    }

    fn push(v: f32) -> String {
        let mut s = String::new();
        push_mm(&mut s, v);
        s
    }
}
