//! `GET /v1/takes/{id}/frames?format=bvh` against the real service: a BVH take comes back from
//! its original (its hierarchy, the motion cut and resampled), an ASF/AMC take as the canonical
//! humanoid solved from its joints, a marker take is refused. Each answer is read twice: by the
//! project's reader (`formats::bvh`), whose joint positions are compared with the take's, and by
//! [`read_by_the_rules`], a reader written here to the BVH reading rules of Blender's importer
//! and MotionBuilder's, not from our writer's code.
//!
//! Blender's rules are those of its `io_anim_bvh/import_bvh.py` (`read_bvh`): the file is split
//! into lines (LF, CRLF, or a file of CR alone), each line into whitespace-separated words, empty
//! lines skipped; the first word is `HIERARCHY`; `ROOT name` / `JOINT name` (further words
//! joined by `_`) is followed by a line `{`, then `OFFSET x y z`, then `CHANNELS n <names>` on
//! one line; `End Site` by `{`, `OFFSET x y z`, `}`; a `}` alone closes a joint; `MOTION` alone,
//! then exactly `Frames: n` (two words) and `Frame Time: t` (three words); then one frame per line,
//! its values in the joints' channel order. A joint with rotation channels has all three
//! (Blender reads X, Y and Z rotation together); the rotation is the channels' in the order
//! listed (`Euler(angles, order reversed)` in Blender's extrinsic convention), and position
//! channels replace the joint's offset (Blender keys `location - rest_head_local`).
//! MotionBuilder's reader is not public; its rules here are what Autodesk documents for BVH
//! (joint names without spaces) and the layout MotionBuilder writes and reads back: the root
//! with three position channels then three rotations, every other joint three rotations
//! (after three positions where it is translated), an End Site at every leaf, `Frames:` equal
//! to the rows.

use crate::api::helpers::*;
use mocapdb::formats::{self, bvh, units::LengthUnit};
use nalgebra::{Matrix3, Vector3};

/// A BVH as [`read_by_the_rules`] reads it.
struct RulesBvh {
    joints: Vec<RulesJoint>,
    frame_time: f64,
    rows: Vec<Vec<f64>>,
}

struct RulesJoint {
    name: String,
    parent: Option<usize>,
    offset: [f64; 3],
    /// Lower-case channel names, in file order.
    channels: Vec<String>,
    end_site: bool,
    has_child: bool,
}

fn floats(words: &[&str], what: &str) -> Result<Vec<f64>, String> {
    words
        .iter()
        .map(|w| w.parse::<f64>().map_err(|e| format!("{what}: {w:?}: {e}")))
        .collect()
}

/// Reads `text` by the rules in the module doc; `Err` names the first rule broken.
fn read_by_the_rules(text: &str) -> Result<RulesBvh, String> {
    let raw: Vec<&str> = if !text.contains('\n') && text.contains('\r') {
        text.split('\r').collect()
    } else {
        text.split('\n').collect()
    };
    let lines: Vec<Vec<&str>> = raw
        .iter()
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .filter(|w| !w.is_empty())
        .collect();
    let line = |i: usize| lines.get(i).ok_or(format!("file ends at line {i}"));
    if !(line(0)?.len() == 1 && line(0)?[0].eq_ignore_ascii_case("hierarchy")) {
        return Err("the first line is not HIERARCHY".into());
    }
    let mut joints: Vec<RulesJoint> = Vec::new();
    let mut open: Vec<Option<usize>> = Vec::new();
    let mut i = 1;
    loop {
        let w = line(i)?;
        let first = w[0].to_ascii_lowercase();
        match first.as_str() {
            "root" | "joint" => {
                if (first == "root") != open.is_empty() {
                    return Err(format!("line {i}: {first} where it cannot be"));
                }
                if w.len() != 2 {
                    return Err(format!("line {i}: a joint name with spaces: {w:?}"));
                }
                if line(i + 1)? != &["{"] {
                    return Err(format!("line {}: expected '{{' alone", i + 1));
                }
                let o = line(i + 2)?;
                if o.len() != 4 || o[0] != "OFFSET" {
                    return Err(format!("line {}: expected OFFSET x y z: {o:?}", i + 2));
                }
                let offset = floats(&o[1..], "OFFSET")?;
                let c = line(i + 3)?;
                if c[0] != "CHANNELS" {
                    return Err(format!("line {}: expected CHANNELS: {c:?}", i + 3));
                }
                let n: usize = c
                    .get(1)
                    .and_then(|v| v.parse().ok())
                    .ok_or("CHANNELS count")?;
                let channels: Vec<String> = c[2..].iter().map(|s| s.to_ascii_lowercase()).collect();
                if channels.len() != n {
                    return Err(format!("line {}: {n} channels declared, {c:?}", i + 3));
                }
                let rotations = channels.iter().filter(|c| c.ends_with("rotation")).count();
                if rotations != 0 && rotations != 3 {
                    return Err(format!("line {}: {rotations} rotation channels", i + 3));
                }
                let parent = open.last().copied().flatten();
                if let Some(p) = parent {
                    joints[p].has_child = true;
                }
                joints.push(RulesJoint {
                    name: w[1].to_string(),
                    parent,
                    offset: [offset[0], offset[1], offset[2]],
                    channels,
                    end_site: false,
                    has_child: false,
                });
                open.push(Some(joints.len() - 1));
                i += 4;
            }
            "end" => {
                if w.len() != 2 || !w[1].eq_ignore_ascii_case("site") {
                    return Err(format!("line {i}: {w:?}"));
                }
                let Some(Some(p)) = open.last().copied() else {
                    return Err(format!("line {i}: End Site outside a joint"));
                };
                let o = line(i + 2)?;
                if line(i + 1)? != &["{"] || o.len() != 4 || o[0] != "OFFSET" {
                    return Err(format!("line {i}: End Site not followed by {{ and OFFSET"));
                }
                floats(&o[1..], "End Site OFFSET")?;
                if line(i + 3)? != &["}"] {
                    return Err(format!("line {}: End Site not closed", i + 3));
                }
                joints[p].end_site = true;
                i += 4;
            }
            "}" if w.len() == 1 => {
                open.pop().ok_or(format!("line {i}: unmatched }}"))?;
                i += 1;
            }
            "motion" if w.len() == 1 => break,
            _ => return Err(format!("line {i}: unexpected {w:?}")),
        }
    }
    if !open.is_empty() {
        return Err("MOTION inside a joint".into());
    }
    let f = line(i + 1)?;
    if f.len() != 2 || !f[0].eq_ignore_ascii_case("frames:") {
        return Err(format!("expected 'Frames: n', found {f:?}"));
    }
    let frames: usize = f[1].parse().map_err(|e| format!("Frames: {e}"))?;
    let t = line(i + 2)?;
    if t.len() != 3 || !t[0].eq_ignore_ascii_case("frame") || !t[1].eq_ignore_ascii_case("time:") {
        return Err(format!("expected 'Frame Time: t', found {t:?}"));
    }
    let frame_time: f64 = t[2].parse().map_err(|e| format!("Frame Time: {e}"))?;
    let width: usize = joints.iter().map(|j| j.channels.len()).sum();
    let rows: Vec<Vec<f64>> = lines[i + 3..]
        .iter()
        .map(|r| {
            if r.len() == width {
                floats(r, "row")
            } else {
                Err(format!("a row of {} values, {width} channels", r.len()))
            }
        })
        .collect::<Result<_, _>>()?;
    if rows.len() != frames {
        return Err(format!("Frames: {frames}, {} rows", rows.len()));
    }
    // MotionBuilder's layout.
    let root = &joints[0].channels;
    let positions_first = root.len() == 6 && root[..3].iter().all(|c| c.ends_with("position"));
    if !positions_first {
        return Err(format!("the root's channels {root:?}"));
    }
    for j in &joints[1..] {
        let c = &j.channels;
        let rotations = &c[c.len().saturating_sub(3)..];
        let translated = c.len() == 6 && c[..3].iter().all(|c| c.ends_with("position"));
        if !(rotations.len() == 3 && rotations.iter().all(|c| c.ends_with("rotation")))
            || !(c.len() == 3 || translated)
        {
            return Err(format!("{}: channels {c:?}", j.name));
        }
    }
    if let Some(j) = joints.iter().find(|j| !j.has_child && !j.end_site) {
        return Err(format!("{}: a leaf without an End Site", j.name));
    }
    Ok(RulesBvh {
        joints,
        frame_time,
        rows,
    })
}

fn axis(c: &str) -> usize {
    match c.as_bytes()[0] {
        b'x' => 0,
        b'y' => 1,
        _ => 2,
    }
}

fn rotation(axis: usize, deg: f64) -> Matrix3<f64> {
    let (s, c) = deg.to_radians().sin_cos();
    match axis {
        0 => Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c),
        1 => Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c),
        _ => Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0),
    }
}

impl RulesBvh {
    /// Every joint's position in frame `f`, file units, the file's axes (Y up).
    fn positions(&self, f: usize) -> Vec<Vector3<f64>> {
        let row = &self.rows[f];
        let mut at = 0;
        let mut pos: Vec<Vector3<f64>> = Vec::new();
        let mut rot: Vec<Matrix3<f64>> = Vec::new();
        for j in &self.joints {
            let mut t = Vector3::from(j.offset);
            let mut r = Matrix3::identity();
            for c in &j.channels {
                let v = row[at];
                at += 1;
                if c.ends_with("position") {
                    t[axis(c)] = v;
                } else {
                    r *= rotation(axis(c), v);
                }
            }
            let (p, w) = match j.parent {
                Some(q) => (pos[q] + rot[q] * t, rot[q] * r),
                None => (t, r),
            };
            pos.push(p);
            rot.push(w);
        }
        pos
    }
}

/// Largest distance (mm) between the joints the rules reader finds in `file` (in `unit`) and the
/// project reader's, over every frame: the two readers agree on what the file says.
fn readers_agree(file: &[u8], unit: LengthUnit) -> f64 {
    let text = std::str::from_utf8(file).unwrap();
    let rules = read_by_the_rules(text).unwrap_or_else(|e| panic!("{e}\n{text:.2000}"));
    let opts = bvh::BvhOptions {
        unit: Some(unit),
        ..Default::default()
    };
    let (take, _) = bvh::parse_with("export", file, &opts).unwrap();
    assert_eq!(take.frames(), rules.rows.len());
    assert!((take.fps - 1.0 / rules.frame_time).abs() < 1e-3 * take.fps);
    let names: Vec<&str> = rules.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(take.labels, names);
    let mm = unit.mm();
    let mut worst = 0.0f64;
    for f in 0..take.frames() {
        for (j, p) in rules.positions(f).iter().enumerate() {
            let ours = take.position(f, j);
            let theirs = [p.x * mm, -p.z * mm, p.y * mm];
            let d = (0..3)
                .map(|a| (ours[a] as f64 - theirs[a]).powi(2))
                .sum::<f64>()
                .sqrt();
            worst = worst.max(d);
        }
    }
    worst
}

/// Largest and RMS distance (mm) between two takes' points over the labels of `a`.
fn distance(a: &mocapdb::take::Take, b: &mocapdb::take::Take) -> (f64, f64) {
    let b = b.select(&a.labels).unwrap();
    assert_eq!(a.frames(), b.frames());
    let (mut worst, mut sum, mut n) = (0.0f64, 0.0f64, 0usize);
    for f in 0..a.frames() {
        for p in 0..a.points() {
            if a.is_missing(f, p) || b.is_missing(f, p) {
                continue;
            }
            let (x, y) = (a.position(f, p), b.position(f, p));
            let d2: f64 = (0..3).map(|k| (x[k] as f64 - y[k] as f64).powi(2)).sum();
            worst = worst.max(d2.sqrt());
            sum += d2;
            n += 1;
        }
    }
    (worst, (sum / n.max(1) as f64).sqrt())
}

fn read(bytes: &[u8], unit: LengthUnit) -> mocapdb::take::Take {
    let opts = bvh::BvhOptions {
        unit: Some(unit),
        ..Default::default()
    };
    bvh::parse_with("export", bytes, &opts).unwrap().0
}

#[tokio::test]
async fn a_bvh_take_comes_back_from_its_original_cut_and_resampled() {
    let (_, app) = crate::api::studio::canonical_app().await;
    let (s, v) = app.post_file("/v1/takes?name=walk", "bvh/07_02.bvh").await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_u64().unwrap();
    let original = std::fs::read(sample("bvh/07_02.bvh")).unwrap();
    let source = read(&original, LengthUnit::Cmu);

    // The whole take: the hierarchy as uploaded, byte for byte, and the same joints.
    let (s, ct, whole) = app
        .get_raw(&format!("/v1/takes/{id}/frames?format=bvh"))
        .await;
    assert_eq!(s, 200, "{}", String::from_utf8_lossy(&whole));
    assert!(ct.starts_with("text/plain"), "{ct}");
    let motion_at = |b: &[u8]| {
        String::from_utf8_lossy(b)
            .find("MOTION")
            .expect("a MOTION line")
    };
    assert_eq!(
        whole[..motion_at(&whole)],
        original[..motion_at(&original)],
        "the hierarchy is the original's"
    );
    let (worst, _) = distance(&source, &read(&whole, LengthUnit::Cmu));
    println!("bvh from its original, whole take: joints within {worst:.2e} mm");
    assert!(worst < 0.01, "{worst} mm");
    let agree = readers_agree(&whole, LengthUnit::Cmu);
    println!("the rules reader and ours agree within {agree:.2e} mm");
    assert!(agree < 0.01, "{agree} mm");

    // Frames 30..150 at 60 Hz (from 120): every output frame is a source frame, unchanged.
    let (s, _, half) = app
        .get_raw(&format!(
            "/v1/takes/{id}/frames?format=bvh&from=30&to=150&fps=60"
        ))
        .await;
    assert_eq!(s, 200, "{}", String::from_utf8_lossy(&half));
    let half = read(&half, LengthUnit::Cmu);
    assert_eq!((half.frames(), half.fps), (60, 60.0));
    let every_other = every_nth(&source.slice(30..150), 2);
    let (worst, _) = distance(&every_other, &half);
    println!("bvh from its original, 30..150 at 60 Hz: joints within {worst:.2e} mm");
    assert!(worst < 0.01, "{worst} mm");

    // At 90 Hz most output frames fall between two rows: rotations slerped. Against the
    // positions interpolated linearly (the JSON export of the same range and rate), the
    // difference is what interpolating rotations instead of positions makes.
    let q = "from=30&to=150&fps=90";
    let (s, _, between) = app
        .get_raw(&format!("/v1/takes/{id}/frames?format=bvh&{q}"))
        .await;
    assert_eq!(s, 200);
    assert!(readers_agree(&between, LengthUnit::Cmu) < 0.01);
    let between =
        mocapdb::import::parse_bytes(formats::Kind::Bvh, "between", &between, &Default::default())
            .unwrap()
            .take;
    let (s, json) = app
        .get_json(&format!("/v1/takes/{id}/frames?exact=true&{q}"))
        .await;
    assert_eq!(s, 200, "{json}");
    let linear = take_of_json(&json);
    assert_eq!(between.frames(), linear.frames());
    let (worst, rms) = distance(&linear, &between);
    println!("bvh at 90 Hz against linear positions: max {worst:.2} mm, rms {rms:.3} mm");
    assert!(worst < 5.0 && rms < 1.0, "{worst} {rms}");
}

/// Frames 0, n, 2n... of `take`.
fn every_nth(take: &mocapdb::take::Take, n: usize) -> mocapdb::take::Take {
    let (p, f) = (take.points(), 3 * take.points());
    let keep: Vec<usize> = (0..take.frames()).step_by(n).collect();
    mocapdb::take::Take {
        positions_mm: keep
            .iter()
            .flat_map(|&i| take.positions_mm[i * f..(i + 1) * f].iter().copied())
            .collect(),
        missing: keep
            .iter()
            .flat_map(|&i| take.missing[i * p..(i + 1) * p].iter().copied())
            .collect(),
        ..take.clone()
    }
}

/// A frames answer (JSON) as a take.
fn take_of_json(v: &serde_json::Value) -> mocapdb::take::Take {
    let labels: Vec<String> = v["labels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_str().unwrap().to_string())
        .collect();
    let rows = v["frames"].as_array().unwrap();
    let mut positions_mm = Vec::new();
    let mut missing = Vec::new();
    for r in rows {
        let r = r.as_array().unwrap();
        for p in 0..labels.len() {
            let c: Vec<Option<f64>> = (0..3).map(|a| r[3 * p + a].as_f64()).collect();
            missing.push(c.iter().any(Option::is_none));
            positions_mm.extend(c.iter().map(|x| x.unwrap_or(0.0) as f32));
        }
    }
    mocapdb::take::Take {
        name: "json".into(),
        fps: v["fps"].as_f64().unwrap(),
        labels,
        positions_mm,
        missing,
    }
}

#[tokio::test]
async fn an_asf_amc_take_comes_back_as_the_canonical_humanoid() {
    let (_, app) = crate::api::studio::canonical_app().await;
    let (s, v) = app.post_asf_amc("/v1/takes?name=amc").await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_u64().unwrap();
    let (s, capture) = app
        .get_json(&format!("/v1/takes/{id}/frames?exact=true&from=10&to=250"))
        .await;
    assert_eq!(s, 200, "{capture}");
    let capture = take_of_json(&capture);
    for (exact, what) in [(true, "the capture"), (false, "the stored frames")] {
        let q = format!("exact={exact}&from=10&to=250");
        let (s, _, file) = app
            .get_raw(&format!("/v1/takes/{id}/frames?format=bvh&{q}"))
            .await;
        assert_eq!(s, 200, "{}", String::from_utf8_lossy(&file));
        let text = String::from_utf8_lossy(&file);
        assert!(text.starts_with("HIERARCHY\nROOT pelvis\n"), "{text:.300}");
        let agree = readers_agree(&file, LengthUnit::Cm);
        assert!(agree < 0.01, "{agree} mm");
        let (s, json) = app.get_json(&format!("/v1/takes/{id}/frames?{q}")).await;
        assert_eq!(s, 200, "{json}");
        let truth = take_of_json(&json);
        // Read back the way an upload is: the unit decided (cm), the canonical rig detected.
        let back =
            mocapdb::import::parse_bytes(formats::Kind::Bvh, "back", &file, &Default::default())
                .unwrap();
        assert_eq!(back.info.profile.as_deref(), Some("canonical"));
        assert_eq!(back.info.unit.as_ref().unwrap().unit, LengthUnit::Cm);
        let (worst, rms) = distance(&truth, &back.take);
        println!("canonical bvh of {what}: joints max {worst:.2} mm, rms {rms:.2} mm");
        let (to_capture, rms_to_capture) = distance(&capture, &back.take);
        let (stored, rms_stored) = distance(&capture, &truth);
        println!(
            "  against the capture: max {to_capture:.2} mm, rms {rms_to_capture:.2} mm \
             ({what} themselves: max {stored:.2} mm, rms {rms_stored:.2} mm)"
        );
        if exact {
            // Rigid bones (the ASF's): every joint where it was.
            assert!(worst < 0.05, "{worst} mm");
        } else {
            // The stored frames are within ε of the capture, their bones not rigid: the BVH,
            // rigid, is as near the capture as they are.
            assert!(
                rms_to_capture <= 1.1 * rms_stored + 0.1,
                "{rms_to_capture} mm"
            );
            assert!(worst < 40.0 && rms < 10.0, "{worst} {rms}");
        }
    }
}

#[tokio::test]
async fn a_marker_take_and_a_filled_bvh_are_refused_with_the_reason() {
    let app = spawn_app(Options::default()).await;
    let (s, v) = app.post_file("/v1/takes?name=walk", "c3d/07_12.c3d").await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_u64().unwrap();
    let (s, v) = app
        .get_json(&format!("/v1/takes/{id}/frames?format=bvh"))
        .await;
    assert_eq!((s, code(&v)), (422, "not_a_skeleton"), "{v}");
    let msg = v["error"]["message"].as_str().unwrap();
    assert!(msg.contains("marker") && msg.contains("c3d, trc"), "{msg}");
    let (s, v) = app
        .get_json(&format!("/v1/takes/{id}/frames?format=bvh&fill=true"))
        .await;
    assert_eq!((s, code(&v)), (422, "invalid_parameter"), "{v}");
    let (s, v) = app
        .get_json(&format!("/v1/takes/{id}/frames?format=bvhx"))
        .await;
    assert_eq!(s, 400, "{v}");
    assert!(v["error"]["message"].as_str().unwrap().contains("bvh"));
}
