//! BVH and ASF/AMC importers: hand-computed chains, malformed input, never-panic properties,
//! and (when `../shared/data` is present) the CMU files, cross-checked against each other.

use mocapdb::formats::{asf_amc, bvh, load, FormatError, CMU_UNIT_MM};
use mocapdb::take::Take;
use proptest::prelude::*;
use std::path::{Path, PathBuf};

const S: f64 = CMU_UNIT_MM;

/// The hand-made skeletons here are a few units tall, too small to decide a unit from: they are
/// read in CMU units, as the CMU files are.
fn parse_cmu(name: &str, bytes: &[u8]) -> Result<Take, FormatError> {
    let opts = bvh::BvhOptions {
        unit: Some(mocapdb::formats::units::LengthUnit::Cmu),
        ..Default::default()
    };
    bvh::parse_with(name, bytes, &opts).map(|(t, _)| t)
}

fn assert_point(take: &Take, frame: usize, label: &str, yup_units: [f64; 3]) {
    let i = take
        .point_index(label)
        .unwrap_or_else(|| panic!("no point {label} in {:?}", take.labels));
    let got = take.position(frame, i);
    // Y-up CMU units -> Z-up mm: (x, y, z) -> (x, -z, y).
    let want = [yup_units[0] * S, -yup_units[2] * S, yup_units[1] * S];
    for a in 0..3 {
        assert!(
            (got[a] as f64 - want[a]).abs() < 1e-3,
            "frame {frame} {label}: got {got:?}, want {want:?}"
        );
    }
}

fn message(r: Result<Take, FormatError>) -> String {
    match r {
        Ok(t) => panic!("expected an error, got a take of {} frames", t.frames()),
        Err(e) => e.to_string(),
    }
}

fn assert_err_contains(r: Result<Take, FormatError>, parts: &[&str]) {
    let m = message(r);
    for p in parts {
        assert!(m.contains(p), "error {m:?} lacks {p:?}");
    }
}

// ---------------------------------------------------------------------------------------------
// BVH, hand-computed

/// Hips -> Knee -> Ankle (-> End Site), 1 unit apart along -Y. Frame 0 rest; frame 1 the knee
/// rotated Z=90 then X=90 (intrinsic: R = Rz * Rx), so the shin points along -Z (the wrong
/// order, Rx * Rz, would send it along +X); frame 2 the root turned Z=90.
const CHAIN_BVH: &str = "HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Knee
  {
    OFFSET 0 -1 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT Ankle
    {
      OFFSET 0 -1 0
      CHANNELS 1 Xrotation
      End Site
      {
        OFFSET 0 0 1
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: .0083333
0 0 0 0 0 0 0 0 0 0
1 2 3 0 0 0 90 0 90 0
1 2 3 90 0 0 0 0 0 45
";

fn check_chain(t: &Take) {
    assert_eq!(t.labels, ["Hips", "Knee", "Ankle"]);
    assert_eq!(t.frames(), 3);
    assert_eq!(t.fps, 120.0);
    assert_eq!(t.missing, vec![false; 9]);
    assert_point(t, 0, "Hips", [0.0, 0.0, 0.0]);
    assert_point(t, 0, "Knee", [0.0, -1.0, 0.0]);
    assert_point(t, 0, "Ankle", [0.0, -2.0, 0.0]);
    assert_point(t, 1, "Hips", [1.0, 2.0, 3.0]);
    assert_point(t, 1, "Knee", [1.0, 1.0, 3.0]);
    assert_point(t, 1, "Ankle", [1.0, 1.0, 2.0]);
    assert_point(t, 2, "Knee", [2.0, 2.0, 3.0]);
    assert_point(t, 2, "Ankle", [3.0, 2.0, 3.0]);
}

#[test]
fn bvh_chain_matches_hand_computed_positions() {
    let t = parse_cmu("chain", CHAIN_BVH.as_bytes()).unwrap();
    assert_eq!(t.name, "chain");
    check_chain(&t);
}

#[test]
fn bvh_crlf_reads_like_lf() {
    let crlf = CHAIN_BVH.replace('\n', "\r\n");
    check_chain(&parse_cmu("chain", crlf.as_bytes()).unwrap());
}

#[test]
fn bvh_z_up_axes() {
    // A hip at +Y (BVH up) must come out at +Z; a point at BVH +Z must come out at -Y.
    let src = CHAIN_BVH.replace(
        "OFFSET 0 -1 0\n    CHANNELS 3",
        "OFFSET 0 0 2\n    CHANNELS 3",
    );
    let t = parse_cmu("axes", src.as_bytes()).unwrap();
    let k = t.position(0, 1);
    assert!(
        (k[1] as f64 + 2.0 * S).abs() < 1e-3 && k[2].abs() < 1e-3,
        "{k:?}"
    );
    let h = t.position(1, 0);
    assert!((h[2] as f64 - 2.0 * S).abs() < 1e-3, "{h:?}");
}

#[test]
fn bvh_position_channels_in_any_order_and_non_120_fps() {
    let src = "HIERARCHY\nROOT r\n{\n OFFSET 1 0 0\n CHANNELS 6 Zrotation Zposition Xrotation Xposition Yrotation Yposition\n \
               JOINT c\n {\n  OFFSET 0 1 0\n  End Site\n  {\n   OFFSET 0 1 0\n  }\n }\n}\n\
               MOTION\nFrames: 1\nFrame Time: 0.04\n90 3 0 1 0 2\n";
    let t = parse_cmu("order", src.as_bytes()).unwrap();
    assert_eq!(t.fps, 25.0);
    assert_eq!(t.labels, ["r", "c"]);
    // The position channels replace the OFFSET (1 0 0), they are not added to it.
    assert_point(&t, 0, "r", [1.0, 2.0, 3.0]);
    // c has no channels of its own; Rz(90) sends its (0, 1, 0) offset to (-1, 0, 0).
    assert_point(&t, 0, "c", [0.0, 2.0, 3.0]);
}

#[test]
fn bvh_fps_not_snapped_when_far_from_integer() {
    let src = CHAIN_BVH.replace(".0083333", "0.3");
    let t = parse_cmu("slow", src.as_bytes()).unwrap();
    assert!((t.fps - 1.0 / 0.3).abs() < 1e-9);
}

#[test]
fn bvh_malformed_inputs_are_errors_with_file_line_and_problem() {
    let p = |s: &str| parse_cmu("bad", s.as_bytes());
    assert_err_contains(p(""), &["bad.bvh", "empty"]);
    assert_err_contains(p("   \n\n"), &["bad.bvh", "empty"]);
    // Truncated MOTION: 2 of 3 rows.
    let two_rows = CHAIN_BVH.rsplit_once("1 2 3 90").unwrap().0;
    assert_err_contains(p(two_rows), &["bad.bvh", "truncated", "3", "2 rows"]);
    // Wrong value counts (rows are lines 24..26).
    let short = CHAIN_BVH.replace("1 2 3 0 0 0 90 0 90 0", "1 2 3 0 0 0 90 0 90");
    assert_err_contains(
        p(&short),
        &["bad.bvh: line 25: expected 10 values, found 9"],
    );
    let long = CHAIN_BVH.replace("1 2 3 0 0 0 90 0 90 0", "1 2 3 0 0 0 90 0 90 0 7");
    assert_err_contains(p(&long), &["line 25", "expected 10 values, found 11"]);
    let unknown = CHAIN_BVH.replace("CHANNELS 1 Xrotation", "CHANNELS 1 Wrotation");
    assert_err_contains(p(&unknown), &["line 13", "unknown channel 'Wrotation'"]);
    let nan = CHAIN_BVH.replace("1 2 3 90 0 0", "1 2 3 90 NaN 0");
    assert_err_contains(
        p(&nan),
        &["line 26", "frame 2", "Hips.Yrotation", "non-finite"],
    );
    let inf = CHAIN_BVH.replace("0 0 0 0 0 0 0 0 0 0", "0 0 0 0 0 0 0 0 0 inf");
    assert_err_contains(p(&inf), &["line 24", "frame 0", "Ankle.Xrotation"]);
    let word = CHAIN_BVH.replace("1 2 3 90", "1 2 x 90");
    assert_err_contains(p(&word), &["line 26", "Hips.Zposition", "not a number"]);
    let no_time = CHAIN_BVH.replace("Frame Time: .0083333\n", "");
    assert_err_contains(p(&no_time), &["line 23", "Frame Time"]);
    let zero_time = CHAIN_BVH.replace(".0083333", "0");
    assert_err_contains(p(&zero_time), &["Frame Time must be positive"]);
    let extra_row = CHAIN_BVH.replace("Frames: 3", "Frames: 2");
    assert_err_contains(p(&extra_row), &["line 26", "more motion rows"]);
    let no_motion = CHAIN_BVH.split("MOTION").next().unwrap();
    assert_err_contains(p(no_motion), &["before MOTION"]);
    let unclosed = CHAIN_BVH.replacen("}\n", "", 1);
    assert_err_contains(p(&unclosed), &["missing '}'"]);
    let no_offset = CHAIN_BVH.replace("    OFFSET 0 -1 0\n    CHANNELS 3", "    CHANNELS 3");
    assert_err_contains(p(&no_offset), &["line 6", "'Knee' has no OFFSET"]);
    let bad_offset = CHAIN_BVH.replace("OFFSET 0 0 1", "OFFSET 0 nan 1");
    assert_err_contains(p(&bad_offset), &["line 16", "non-finite"]);
    assert_err_contains(p("garbage\n"), &["line 1", "expected HIERARCHY"]);
    let no_channels =
        "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\n}\nMOTION\nFrames: 1\nFrame Time: 0.01\n";
    assert_err_contains(p(no_channels), &["line 6", "no CHANNELS"]);
    let huge_frames = CHAIN_BVH.replace("Frames: 3", "Frames: 100000000000");
    assert_err_contains(p(&huge_frames), &["truncated"]);
    let overflow = CHAIN_BVH.replace("1 2 3 90", "1e300 2 3 90");
    assert_err_contains(p(&overflow), &["frame 2", "overflows"]);
}

#[test]
fn bvh_deep_nesting_does_not_overflow_the_stack() {
    let n = 100_000;
    let mut s = String::from("HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n");
    for i in 0..n {
        s.push_str(&format!("JOINT j{i}\n{{\nOFFSET 0 0 0\n"));
    }
    // Unclosed: an error, not a crash.
    assert!(parse_cmu("deep", s.as_bytes()).is_err());
    s.push_str(&"}\n".repeat(n + 1));
    s.push_str("MOTION\nFrames: 1\nFrame Time: 0.01\n90\n");
    let t = parse_cmu("deep", s.as_bytes()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(t.points(), n + 1);
    // Every joint sits at the root (all offsets 0).
    assert!(t.positions_mm.iter().all(|&v| v == 0.0));
}

// ---------------------------------------------------------------------------------------------
// ASF/AMC, hand-computed

/// root -> a (1 unit along -Y, axis 0: rx/ry/rz about world axes) -> b (2 units along -Y, axis
/// Z=90: its local X is the world Y, the bone's own direction, so its rx twists it in place).
const CHAIN_ASF: &str = "# test skeleton
:version 1.10
:name test
:units
  mass 1.0
  length 0.45
  angle deg
:documentation
  a two-bone chain
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name a
     direction 0 -2 0
     length 1
     axis 0 0 0  XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-inf inf)
  end
  begin
     id 2
     name b
     direction 0 -1 0
     length 2
     axis 0 0 90 XYZ
    dof rx
    limits (-10.0 170.0)
  end
:hierarchy
  begin
    root a
    a b
  end
";

/// Frame 1 rest; frame 2 root moved (1, 2, 3) and a's rx = 90 (a along -Z; b's rx twists it in
/// place, so b follows a); frame 3 root RZ = 90 and a absent (zeros).
const CHAIN_AMC: &str = "#!OML:ASF test.asf
:FULLY-SPECIFIED
:DEGREES
1
root 0 0 0 0 0 0
a 0 0 0
b 0
2
root 1 2 3 0 0 0
a 90 0 0
b 90
3
root 0 0 0 0 0 90
b 90
";

fn chain_skeleton() -> asf_amc::Skeleton {
    asf_amc::parse_asf("test.asf", CHAIN_ASF.as_bytes()).unwrap_or_else(|e| panic!("{e}"))
}

fn check_amc_chain(t: &Take) {
    assert_eq!(t.labels, ["root", "a", "b"]);
    assert_eq!(t.frames(), 3);
    assert_eq!(t.fps, 120.0);
    assert_point(t, 0, "root", [0.0, 0.0, 0.0]);
    assert_point(t, 0, "a", [0.0, -1.0, 0.0]);
    assert_point(t, 0, "b", [0.0, -3.0, 0.0]);
    assert_point(t, 1, "root", [1.0, 2.0, 3.0]);
    assert_point(t, 1, "a", [1.0, 2.0, 2.0]);
    // Without C = Rz(90) b's rx would swing it to (1, 4, 2).
    assert_point(t, 1, "b", [1.0, 2.0, 0.0]);
    assert_point(t, 2, "a", [1.0, 0.0, 0.0]);
    assert_point(t, 2, "b", [3.0, 0.0, 0.0]);
}

#[test]
fn asf_fields() {
    let sk = chain_skeleton();
    assert_eq!(sk.bones.len(), 2);
    assert_eq!(sk.dof_count(), 6 + 3 + 1);
    assert!(sk.degrees);
    assert_eq!(sk.length_unit, 0.45);
    let a = sk.bone("a").unwrap();
    assert_eq!(a.id, Some(1));
    assert_eq!(a.direction, [0.0, -1.0, 0.0], "directions are normalised");
    assert_eq!(a.parent, None);
    assert_eq!(a.limits.len(), 3);
    assert!(a.limits[2].1.is_infinite());
    assert!((a.limits[0].0 + 160f64.to_radians()).abs() < 1e-12);
    let b = sk.bone("b").unwrap();
    assert_eq!(b.parent, Some(0));
    assert!((b.axis[2] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    assert!((sk.bone_length_mm("b").unwrap() - 2.0 * S).abs() < 1e-9);
}

#[test]
fn amc_chain_matches_hand_computed_positions() {
    let t = asf_amc::parse_amc("chain", &chain_skeleton(), CHAIN_AMC.as_bytes()).unwrap();
    assert_eq!(t.name, "chain");
    check_amc_chain(&t);
    let crlf = CHAIN_AMC.replace('\n', "\r\n");
    let sk_crlf = asf_amc::parse_asf("t.asf", CHAIN_ASF.replace('\n', "\r\n").as_bytes()).unwrap();
    check_amc_chain(&asf_amc::parse_amc("chain", &sk_crlf, crlf.as_bytes()).unwrap());
}

#[test]
fn amc_radians_and_other_length_units() {
    let rad = CHAIN_AMC
        .replace(":DEGREES", ":RADIANS")
        .replace(" 90", &format!(" {}", std::f64::consts::FRAC_PI_2));
    check_amc_chain(&asf_amc::parse_amc("chain", &chain_skeleton(), rad.as_bytes()).unwrap());
    // length 0.9: each file unit is half as long.
    let sk = asf_amc::parse_asf(
        "t.asf",
        CHAIN_ASF.replace("length 0.45", "length 0.9").as_bytes(),
    )
    .unwrap();
    let t = asf_amc::parse_amc("chain", &sk, CHAIN_AMC.as_bytes()).unwrap();
    let b = t.position(0, 2);
    assert!((b[2] as f64 + 1.5 * S).abs() < 1e-3, "{b:?}");
}

#[test]
fn amc_malformed_inputs_are_errors_naming_frame_and_bone() {
    let sk = chain_skeleton();
    let p = |s: &str| asf_amc::parse_amc("02_01", &sk, s.as_bytes());
    assert_err_contains(p(""), &["02_01.amc", "no frames"]);
    assert_err_contains(p(":FULLY-SPECIFIED\n:DEGREES\n"), &["no frames"]);
    let count = CHAIN_AMC.replace("a 90 0 0", "a 90 0");
    assert_err_contains(
        p(&count),
        &["02_01.amc: line 10: frame 2: bone 'a' has 2 values, expected 3"],
    );
    let root = CHAIN_AMC.replace("root 1 2 3 0 0 0", "root 1 2 3 0 0 0 0");
    assert_err_contains(
        p(&root),
        &["line 9", "frame 2", "'root' has 7 values, expected 6"],
    );
    let nan = CHAIN_AMC.replace("a 90 0 0", "a 90 nan 0");
    assert_err_contains(p(&nan), &["line 10", "frame 2", "a ry", "non-finite"]);
    let inf = CHAIN_AMC.replace("root 0 0 0 0 0 90", "root 0 0 -inf 0 0 90");
    assert_err_contains(p(&inf), &["line 13", "frame 3", "root TZ"]);
    let word = CHAIN_AMC.replace("b 90\n3", "b x\n3");
    assert_err_contains(p(&word), &["line 11", "b rx", "not a number"]);
    let unknown = CHAIN_AMC.replace("b 90\n3", "lfemur 1 2 3\n3");
    assert_err_contains(
        p(&unknown),
        &["line 11", "unknown bone 'lfemur'", "test.asf"],
    );
    let twice = CHAIN_AMC.replace("b 90\n3", "b 90\nb 1\n3");
    assert_err_contains(p(&twice), &["line 12", "given twice"]);
    assert_err_contains(
        p("root 0 0 0 0 0 0\n1\n"),
        &["line 1", "before the first frame"],
    );
    let overflow = CHAIN_AMC.replace("root 1 2 3", "root 1e300 2 3");
    assert_err_contains(p(&overflow), &["frame 2", "overflows"]);
}

#[test]
fn asf_malformed_inputs_are_errors() {
    let p = |s: &str| {
        asf_amc::parse_asf("bad.asf", s.as_bytes())
            .map(|_| ())
            .map_err(|e| e.to_string())
    };
    let has = |r: Result<(), String>, parts: &[&str]| {
        let m = r.expect_err("expected an error");
        for s in parts {
            assert!(m.contains(s), "{m:?} lacks {s:?}");
        }
    };
    has(p(""), &["bad.asf", "no :root"]);
    has(
        p(&CHAIN_ASF.replace("dof rx\n", "dof rw\n")),
        &["line 33", "unknown DOF 'rw'"],
    );
    has(
        p(&CHAIN_ASF.replace("dof rx\n", "dof tx\n")),
        &["unsupported", "'tx'"],
    );
    has(
        p(&CHAIN_ASF.replace("length 2\n", "length nan\n")),
        &["line 31", "non-finite"],
    );
    has(
        p(&CHAIN_ASF.replace("direction 0 -1 0", "direction 0 -1")),
        &["line 30", "expected 3"],
    );
    has(
        p(&CHAIN_ASF.replace("    a b\n", "")),
        &["line 27", "'b' is not connected to root"],
    );
    has(
        p(&CHAIN_ASF.replace("    a b\n", "    b b\n")),
        &["'b' is not connected"],
    );
    has(
        p(&CHAIN_ASF.replace("    a b\n", "    a b\n    root b\n")),
        &["two parents"],
    );
    has(
        p(&CHAIN_ASF.replace("    a b\n", "    a c\n")),
        &["unknown bone 'c'"],
    );
    has(
        p(&CHAIN_ASF.replace("name b", "name a")),
        &["'a' used twice"],
    );
    has(
        p(&CHAIN_ASF.replace("     name b\n", "")),
        &["line 27", "lacks name"],
    );
    has(
        p(&CHAIN_ASF.replace("    limits (-10.0 170.0)\n", "    limits (-10.0)\n")),
        &["pairs"],
    );
    has(
        p(&CHAIN_ASF.replace("  angle deg", "  angle grad")),
        &["line 7", "deg or rad"],
    );
    has(
        p(&CHAIN_ASF.replace("order TX", "order QX")),
        &["unknown root channel 'QX'"],
    );
    has(
        p(CHAIN_ASF
            .split(":hierarchy")
            .next()
            .unwrap()
            .trim_end_matches("  end\n")),
        &["file ends inside"],
    );
}

#[test]
fn find_skeleton_by_subject_then_single_asf() {
    let dir = tempfile::tempdir().unwrap();
    let amc = dir.path().join("02_01.amc");
    std::fs::write(&amc, CHAIN_AMC).unwrap();
    let m = asf_amc::find_skeleton(&amc).unwrap_err().to_string();
    assert!(m.contains("02_01.amc") && m.contains("02.asf"), "{m}");

    std::fs::write(dir.path().join("other.asf"), CHAIN_ASF).unwrap();
    assert_eq!(
        asf_amc::find_skeleton(&amc).unwrap(),
        dir.path().join("other.asf")
    );
    std::fs::write(dir.path().join("third.asf"), CHAIN_ASF).unwrap();
    let m = asf_amc::find_skeleton(&amc).unwrap_err().to_string();
    assert!(m.contains("02_01.amc") && m.contains("ambiguous"), "{m}");
    std::fs::write(dir.path().join("02.asf"), CHAIN_ASF).unwrap();
    assert_eq!(
        asf_amc::find_skeleton(&amc).unwrap(),
        dir.path().join("02.asf")
    );

    // load() goes through find_skeleton.
    check_amc_chain(&load(&amc).unwrap());
    let bvh_path = dir.path().join("chain.bvh");
    std::fs::write(&bvh_path, CHAIN_BVH).unwrap();
    // Without a unit, the 2-unit chain is read as the only human size it has: metres.
    let t = load(&bvh_path).unwrap();
    assert_eq!(t.position(0, 1), [0.0, 0.0, -1000.0]);
}

// ---------------------------------------------------------------------------------------------
// Never panic

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn truncated_files_never_panic(cut in 0usize..2000) {
        let bvh_cut = &CHAIN_BVH.as_bytes()[..cut.min(CHAIN_BVH.len())];
        let _ = parse_cmu("t", bvh_cut);
        let asf_cut = &CHAIN_ASF.as_bytes()[..cut.min(CHAIN_ASF.len())];
        if let Ok(sk) = asf_amc::parse_asf("t.asf", asf_cut) {
            let _ = asf_amc::parse_amc("t", &sk, CHAIN_AMC.as_bytes());
        }
        let amc_cut = &CHAIN_AMC.as_bytes()[..cut.min(CHAIN_AMC.len())];
        let _ = asf_amc::parse_amc("t", &chain_skeleton(), amc_cut);
    }

    #[test]
    fn corrupted_bytes_never_panic(
        edits in proptest::collection::vec((0usize..2000, any::<u8>()), 1..6),
    ) {
        let corrupt = |src: &str| {
            let mut b = src.as_bytes().to_vec();
            for &(i, v) in &edits {
                let n = b.len();
                b[i % n] = v;
            }
            b
        };
        let _ = parse_cmu("t", &corrupt(CHAIN_BVH));
        if let Ok(sk) = asf_amc::parse_asf("t.asf", &corrupt(CHAIN_ASF)) {
            let _ = asf_amc::parse_amc("t", &sk, CHAIN_AMC.as_bytes());
        }
        let _ = asf_amc::parse_amc("t", &chain_skeleton(), &corrupt(CHAIN_AMC));
    }

    #[test]
    fn bvh_values_round_trip_the_root_translation(
        x in -1e4f64..1e4, y in -1e4f64..1e4, z in -1e4f64..1e4,
    ) {
        let src = CHAIN_BVH.replace("1 2 3 0 0 0 90", &format!("{x} {y} {z} 0 0 0 90"));
        let t = parse_cmu("t", src.as_bytes()).unwrap();
        let h = t.position(1, 0);
        let want = [x * S, -z * S, y * S];
        for a in 0..3 {
            prop_assert!((h[a] as f64 - want[a]).abs() <= 1e-6 * want[a].abs().max(1.0) + 1e-3);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The CMU data in ../shared/data (skipped when absent)

fn data_dir() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if d.join("MANIFEST.md").is_file() {
        Some(d)
    } else {
        eprintln!("skipped: {} not present", d.display());
        None
    }
}

/// `cmu/...` path -> frame count, from the MANIFEST tables (`| file | source | trial |
/// structure | frames | ...`); rows without a number there (the .asf files) are left out.
fn manifest_frames(data: &Path) -> std::collections::BTreeMap<String, usize> {
    let text = std::fs::read_to_string(data.join("MANIFEST.md")).unwrap();
    text.lines()
        .filter(|l| l.starts_with("| `cmu/"))
        .filter_map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            let file = cells.get(1)?.trim_matches('`').to_string();
            let frames = cells.get(5)?.parse().ok()?;
            Some((file, frames))
        })
        .collect()
}

fn files_with_ext(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().and_then(|x| x.to_str()) == Some(ext) {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

fn rel(data: &Path, p: &Path) -> String {
    p.strip_prefix(data)
        .unwrap()
        .to_string_lossy()
        .replace('\\', "/")
}

#[test]
fn every_cmu_bvh_parses_with_31_joints_and_the_manifest_frame_count() {
    let Some(data) = data_dir() else { return };
    let manifest = manifest_frames(&data);
    let files = files_with_ext(&data.join("cmu/bvh"), "bvh");
    assert!(files.len() >= 100, "only {} BVH files", files.len());
    let mut listed = 0;
    for p in &files {
        let r = rel(&data, p);
        let t = load(p).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(t.points(), 31, "{r}");
        assert_eq!(t.labels[0], "Hips", "{r}");
        assert_eq!(t.fps, 120.0, "{r}");
        assert_eq!(t.missing_ratio(), 0.0, "{r}");
        assert!(t.positions_mm.iter().all(|v| v.is_finite()), "{r}");
        let want = manifest
            .get(&r)
            .unwrap_or_else(|| panic!("{r} not in MANIFEST.md"));
        assert_eq!(t.frames(), *want, "{r}");
        listed += 1;
    }
    let in_manifest = manifest.keys().filter(|k| k.ends_with(".bvh")).count();
    assert_eq!(
        listed, in_manifest,
        "MANIFEST lists BVH files that are not on disk"
    );
}

#[test]
fn every_cmu_amc_parses_with_its_skeleton_and_the_manifest_frame_count() {
    let Some(data) = data_dir() else { return };
    let manifest = manifest_frames(&data);
    let files = files_with_ext(&data.join("cmu/asfamc"), "amc");
    assert!(files.len() >= 30, "only {} AMC files", files.len());
    for p in &files {
        let r = rel(&data, p);
        let asf = asf_amc::find_skeleton(p).unwrap();
        let sk = asf_amc::parse_asf(&asf.display().to_string(), &std::fs::read(&asf).unwrap())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(sk.bones.len(), 30, "{}", asf.display());
        assert_eq!(sk.dof_count(), 62, "{}", asf.display());
        let t = load(p).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(t.points(), 31, "{r}");
        assert_eq!(t.fps, 120.0, "{r}");
        assert!(t.positions_mm.iter().all(|v| v.is_finite()), "{r}");
        let want = manifest
            .get(&r)
            .unwrap_or_else(|| panic!("{r} not in MANIFEST.md"));
        assert_eq!(t.frames(), *want, "{r}");
    }
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f64 {
    (0..3)
        .map(|i| (a[i] as f64 - b[i] as f64).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn minus(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn point(t: &Take, frame: usize, label: &str) -> [f32; 3] {
    t.position(
        frame,
        t.point_index(label).unwrap_or_else(|| panic!("no {label}")),
    )
}

fn percentile(mut v: Vec<f64>, q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// BVH joint = start of the segment it rotates = end of the ASF bone before it.
const SAME_POINT: [(&str, &str); 10] = [
    ("LeftUpLeg", "lhipjoint"),
    ("LeftLeg", "lfemur"),
    ("LeftFoot", "ltibia"),
    ("LeftToeBase", "lfoot"),
    ("RightUpLeg", "rhipjoint"),
    ("RightLeg", "rfemur"),
    ("RightFoot", "rtibia"),
    ("RightToeBase", "rfoot"),
    ("Spine", "lowerback"),
    ("Spine1", "upperback"),
];

/// The cgspeed converter drops the thorax bone (BVH `Neck` has OFFSET 0 at Spine1), so the BVH
/// upper body sits one thorax length (2.06807 units = 116.7 mm for subject 02) from the AMC's:
/// a rigid shift, constant over the take.
const SHIFTED_BY_THORAX: [(&str, &str); 8] = [
    ("Neck1", "lowerneck"),
    ("Head", "upperneck"),
    ("LeftArm", "lclavicle"),
    ("LeftForeArm", "lhumerus"),
    ("LeftHand", "lradius"),
    ("RightArm", "rclavicle"),
    ("RightForeArm", "rhumerus"),
    ("RightHand", "rradius"),
];

/// Per pair, (median, p90, max) distance in mm between BVH frame f + 1 (its frame 0 is the
/// converter's rest pose) and AMC frame f, each relative to its root.
fn cross_format(b: &Take, a: &Take, pairs: &[(&str, &str)]) -> Vec<(f64, f64, f64)> {
    pairs
        .iter()
        .map(|(bn, an)| {
            let d: Vec<f64> = (0..a.frames())
                .map(|f| {
                    dist(
                        minus(point(b, f + 1, bn), point(b, f + 1, "Hips")),
                        minus(point(a, f, an), point(a, f, "root")),
                    )
                })
                .collect();
            (
                percentile(d.clone(), 0.5),
                percentile(d.clone(), 0.9),
                percentile(d, 1.0),
            )
        })
        .collect()
}

fn assert_cross_format(data: &Path, stem: &str, verbose: bool) -> f64 {
    let subject = stem.split('_').next().unwrap();
    let b = load(&data.join(format!("cmu/bvh/{subject}/{stem}.bvh"))).unwrap();
    let amc = data.join(format!("cmu/asfamc/{subject}/{stem}.amc"));
    let a = load(&amc).unwrap();
    assert_eq!(
        b.frames(),
        a.frames() + 1,
        "{stem}: BVH = AMC + its rest frame"
    );
    let asf = asf_amc::find_skeleton(&amc).unwrap();
    let sk = asf_amc::parse_asf("asf", &std::fs::read(asf).unwrap()).unwrap();
    let thorax_mm = sk.bone_length_mm("thorax").unwrap();
    let mut worst: f64 = 0.0;
    for ((bn, an), (med, p90, max)) in SAME_POINT.iter().zip(cross_format(&b, &a, &SAME_POINT)) {
        if verbose {
            eprintln!("{stem} {bn:>12} vs {an:<9} median {med:7.3} p90 {p90:7.3} max {max:7.3} mm");
        }
        // Identical up to f32 rounding (measured <= 0.003 mm); "a few cm in most frames" is
        // met with a wide margin.
        assert!(
            p90 < 1.0 && max < 5.0,
            "{stem} {bn} vs {an}: p90 {p90} max {max} mm"
        );
        worst = worst.max(max);
    }
    let shifted = cross_format(&b, &a, &SHIFTED_BY_THORAX);
    for ((bn, an), (med, _, max)) in SHIFTED_BY_THORAX.iter().zip(shifted) {
        if verbose {
            eprintln!("{stem} {bn:>12} vs {an:<9} median {med:7.3} max {max:7.3} mm (thorax {thorax_mm:.3})");
        }
        assert!(
            (med - thorax_mm).abs() < 1.0 && (max - thorax_mm).abs() < 2.0,
            "{stem} {bn} vs {an}: median {med} max {max}, thorax {thorax_mm} mm"
        );
    }
    // The root agrees without alignment too.
    for f in 0..a.frames() {
        assert!(
            dist(point(&b, f + 1, "Hips"), point(&a, f, "root")) < 0.5,
            "{stem} frame {f}"
        );
    }
    worst
}

#[test]
fn cmu_02_01_bvh_and_amc_agree() {
    let Some(data) = data_dir() else { return };
    assert!(data.join("cmu/c3d/02_01.c3d").is_file());
    let worst = assert_cross_format(&data, "02_01", true);
    eprintln!("02_01 legs+spine worst distance {worst:.4} mm");
    // Frame 0 of the BVH is a different (rest) pose: dropping it is needed, not cosmetic.
    let b = load(&data.join("cmu/bvh/02/02_01.bvh")).unwrap();
    let a = load(&data.join("cmu/asfamc/02/02_01.amc")).unwrap();
    assert!(dist(point(&b, 0, "LeftFoot"), point(&a, 0, "ltibia")) > 10.0);
}

#[test]
fn every_cmu_trial_in_both_formats_agrees() {
    let Some(data) = data_dir() else { return };
    let stem = |p: &PathBuf| p.file_stem().unwrap().to_string_lossy().into_owned();
    let bvhs: Vec<String> = files_with_ext(&data.join("cmu/bvh"), "bvh")
        .iter()
        .map(stem)
        .collect();
    let mut n = 0;
    let mut worst: f64 = 0.0;
    for amc in files_with_ext(&data.join("cmu/asfamc"), "amc") {
        let s = stem(&amc);
        if bvhs.contains(&s) {
            worst = worst.max(assert_cross_format(&data, &s, false));
            n += 1;
        }
    }
    eprintln!("{n} trials in both formats; legs+spine worst distance {worst:.4} mm");
    assert!(n >= 20, "only {n} trials in both formats");
}

#[test]
fn cmu_skeletons_are_human_sized_and_z_up() {
    let Some(data) = data_dir() else { return };
    for (bvh_rel, amc_rel) in [
        ("cmu/bvh/02/02_01.bvh", "cmu/asfamc/02/02_01.amc"),
        ("cmu/bvh/05/05_01.bvh", "cmu/asfamc/05/05_01.amc"),
        ("cmu/bvh/35/35_01.bvh", "cmu/asfamc/35/35_01.amc"),
    ] {
        let b = load(&data.join(bvh_rel)).unwrap();
        let a = load(&data.join(amc_rel)).unwrap();
        let n = a.frames();
        let per_frame = |t: &Take, off: usize, f: &dyn Fn(&Take, usize) -> f64| -> Vec<f64> {
            (0..n).map(|i| f(t, i + off)).collect()
        };
        for (t, off, hip, knee) in [
            (&b, 1, "LeftUpLeg", "LeftLeg"),
            (&a, 0, "lhipjoint", "lfemur"),
        ] {
            let femur = percentile(
                per_frame(t, off, &|t, f| dist(point(t, f, hip), point(t, f, knee))),
                0.5,
            );
            eprintln!("{} femur {femur:.1} mm", t.name);
            assert!(
                (350.0..500.0).contains(&femur),
                "{} femur {femur} mm",
                t.name
            );
        }
        // Height: top of the head (AMC `head` end) over the lower toe tip.
        let height = percentile(
            per_frame(&a, 0, &|t, f| {
                let toe = point(t, f, "ltoes")[2].min(point(t, f, "rtoes")[2]);
                (point(t, f, "head")[2] - toe) as f64
            }),
            0.5,
        );
        // The BVH `Head` joint is the skull base and lacks the thorax (see above), so it is
        // ~0.2 m lower; checked against its own, looser range.
        let bvh_height = percentile(
            per_frame(&b, 1, &|t, f| {
                let toe = point(t, f, "LeftToeBase")[2].min(point(t, f, "RightToeBase")[2]);
                (point(t, f, "Head")[2] - toe) as f64
            }),
            0.5,
        );
        eprintln!(
            "{}: head-over-toe {height:.0} mm (AMC), {bvh_height:.0} mm (BVH Head joint)",
            a.name
        );
        assert!(
            (1400.0..2000.0).contains(&height),
            "{} height {height}",
            a.name
        );
        assert!(
            (1150.0..1900.0).contains(&bvh_height),
            "{} BVH height {bvh_height}",
            b.name
        );
        for (t, off, head, hips) in [(&b, 1, "Head", "Hips"), (&a, 0, "head", "root")] {
            let up = per_frame(t, off, &|t, f| {
                (point(t, f, head)[2] > point(t, f, hips)[2] + 300.0) as u8 as f64
            });
            let frac = up.iter().sum::<f64>() / n as f64;
            assert!(
                frac > 0.95,
                "{}: head above hips in only {frac} of frames",
                t.name
            );
        }
    }
}
