//! C3D import tests: the real files of `../shared/data` (skipped when absent), against the
//! figures of its MANIFEST.md, plus write/parse round trips and fuzzing on synthetic files.

use mocapdb::formats::c3d::{parse, write};
use mocapdb::take::Take;
use proptest::prelude::*;
use std::path::{Path, PathBuf};

mod common;

/// The 41 CMU markers, canonical order (MANIFEST.md, trap 1).
const CMU_MARKERS: [&str; 41] = [
    "LFHD", "RFHD", "LBHD", "RBHD", "C7", "T10", "CLAV", "STRN", "RBAC", "LSHO", "LUPA", "LELB",
    "LFRM", "LWRA", "LWRB", "LFIN", "RSHO", "RUPA", "RELB", "RFRM", "RWRA", "RWRB", "RFIN", "LFWT",
    "RFWT", "LBWT", "RBWT", "LTHI", "LKNE", "LSHN", "LANK", "LHEE", "LTOE", "LMT5", "RTHI", "RKNE",
    "RSHN", "RANK", "RHEE", "RTOE", "RMT5",
];

fn data_dir() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!("skipped: {} not found", d.display());
        None
    }
}

fn load(path: &Path) -> Take {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let name = path.file_stem().unwrap().to_string_lossy().to_string();
    parse(&name, &bytes).unwrap_or_else(|e| panic!("{e}"))
}

fn pct(missing: usize, total: usize) -> f64 {
    100.0 * missing as f64 / total.max(1) as f64
}

fn marker_missing(t: &Take, label: &str) -> usize {
    let p = t.point_index(label).unwrap();
    (0..t.frames()).filter(|&f| t.is_missing(f, p)).count()
}

#[test]
fn cmu_files_match_manifest() {
    let Some(dir) = data_dir() else { return };
    // file, points, frames, manifest missing % (over all points, or over the 41 markers for
    // 07_01/07_12, whose manifest figures are computed that way).
    let table = [
        ("01_01", 42, 2751, 2.40),
        ("02_01", 41, 343, 0.0),
        ("02_05", 41, 1854, 0.0),
        ("05_13", 330, 1095, 0.0),
        ("07_01", 41, 316, 0.0),
        ("07_12", 42, 263, 0.0),
        ("85_02", 41, 810, 0.0),
        ("85_12", 41, 4499, 0.0),
    ];
    let markers: Vec<String> = CMU_MARKERS.iter().map(|s| s.to_string()).collect();
    for (file, points, frames, manifest_pct) in table {
        let t = load(&dir.join(format!("cmu/c3d/{file}.c3d")));
        assert_eq!(t.points(), points, "{file} points");
        assert_eq!(t.frames(), frames, "{file} frames");
        assert_eq!(t.fps, 120.0, "{file} fps");
        let sel = t
            .select(&markers)
            .unwrap_or_else(|lacking| panic!("{file} lacks markers {lacking:?}"));
        let all = pct(t.missing.iter().filter(|&&m| m).count(), t.missing.len());
        let of41 = 100.0 * sel.missing_ratio();
        eprintln!("{file}: missing {all:.3}% of all points, {of41:.3}% of the 41 markers");
        let measured = if file.starts_with("07_") { of41 } else { all };
        // 0.1 point of slack: 07_12 has 8 marker samples at exact (0,0,0) whose float residual
        // word is 65535 (the int16 -1 packed in a float), which this reader flags and ezc3d not.
        assert!(
            (measured - manifest_pct).abs() < 0.1,
            "{file}: missing {measured:.3}% vs manifest {manifest_pct}%"
        );

        // Z up, millimetres: every present marker sample within the capture volume.
        for f in 0..sel.frames() {
            for p in 0..sel.points() {
                if !sel.is_missing(f, p) {
                    let z = sel.position(f, p)[2];
                    assert!(
                        (-100.0..2200.0).contains(&z),
                        "{file} {} z {z}",
                        sel.labels[p]
                    );
                }
            }
        }
        let pelvis = ["LFWT", "RFWT", "LBWT", "RBWT"];
        let (mut sum, mut n) = (0.0f64, 0usize);
        for l in pelvis {
            let p = sel.point_index(l).unwrap();
            for f in 0..sel.frames() {
                if !sel.is_missing(f, p) {
                    sum += f64::from(sel.position(f, p)[2]);
                    n += 1;
                }
            }
        }
        let mean = sum / n as f64;
        eprintln!("{file}: pelvis markers mean height {mean:.0} mm");
        assert!((750.0..1150.0).contains(&mean), "{file} pelvis z {mean}");
    }
}

#[test]
fn cmu_per_marker_gaps() {
    let Some(dir) = data_dir() else { return };
    let t = load(&dir.join("cmu/c3d/01_01.c3d"));
    let rbac = pct(marker_missing(&t, "RBAC"), t.frames());
    let rbac1 = pct(marker_missing(&t, "RBAC-1"), t.frames());
    eprintln!("01_01: RBAC {rbac:.2}% missing, RBAC-1 {rbac1:.2}%");
    assert!((0.9..1.3).contains(&rbac), "RBAC {rbac}%");
    assert!((99.5..99.9).contains(&rbac1), "RBAC-1 {rbac1}%");

    let t = load(&dir.join("cmu/c3d/02_01.c3d"));
    assert!(t.missing.iter().all(|&m| !m), "02_01 has no gaps");

    // "3 occluded samples (RSHN)".
    let t = load(&dir.join("cmu/c3d/02_05.c3d"));
    assert_eq!(marker_missing(&t, "RSHN"), 3);
    assert_eq!(t.missing.iter().filter(|&&m| m).count(), 3);

    // The stray RWRB-1 of 07_12 sits at exact (0,0,0) in 257 of 263 frames.
    let t = load(&dir.join("cmu/c3d/07_12.c3d"));
    let p = t.point_index("RWRB-1").unwrap();
    let zeros = (0..t.frames())
        .filter(|&f| t.position(f, p) == [0.0; 3])
        .count();
    assert_eq!(zeros, 257);
}

#[test]
fn cmu_05_13_dec_integer_with_labels2() {
    let Some(dir) = data_dir() else { return };
    let t = load(&dir.join("cmu/c3d/05_13.c3d"));
    assert_eq!(t.points(), 330);
    assert_eq!(t.frames(), 1095);
    assert_eq!(
        &t.labels[..41],
        &CMU_MARKERS[..],
        "the 41 markers come first"
    );
    // First and last names of POINT:LABELS2 (prefix "Dance:" stripped).
    assert_eq!(t.labels[254], "LULN5");
    assert_eq!(t.labels[255], "LULN6");
    assert!(t.labels[256..]
        .iter()
        .all(|l| !l.is_empty() && !l.contains(':')));
    assert!(
        t.labels.iter().any(|l| l == "PEL0"),
        "BodyBuilder virtual points"
    );
    let pelvis: Vec<String> = ["LFWT", "RFWT", "LBWT", "RBWT"].map(String::from).to_vec();
    let sel = t.select(&pelvis).unwrap();
    let mean = sel
        .positions_mm
        .chunks_exact(3)
        .map(|p| f64::from(p[2]))
        .sum::<f64>()
        / (sel.frames() * 4) as f64;
    assert!((800.0..1100.0).contains(&mean), "05_13 pelvis z {mean}");
    let head = t.point_index("LFHD").unwrap();
    let heel = t.point_index("LHEE").unwrap();
    let (mut hz, mut fz) = (0.0, 0.0);
    for f in 0..t.frames() {
        hz += f64::from(t.position(f, head)[2]);
        fz += f64::from(t.position(f, heel)[2]);
    }
    let n = t.frames() as f64;
    eprintln!(
        "05_13: mean LFHD z {:.0} mm, LHEE z {:.0} mm",
        hz / n,
        fz / n
    );
    assert!((1400.0..1900.0).contains(&(hz / n)));
    assert!((0.0..300.0).contains(&(fz / n)));
}

/// sample_01 and sample_02 hold the same data in DEC/Intel/SGI x INT/REAL.
#[test]
fn processor_and_storage_variants_agree() {
    let Some(dir) = data_dir() else { return };
    let sets: [(&str, [&str; 6], f32); 2] = [
        (
            "sample_01",
            [
                "Eb015pr", "Eb015pi", "Eb015vi", "Eb015vr", "Eb015si", "Eb015sr",
            ],
            0.0834,
        ),
        (
            "sample_02",
            [
                "pc_real", "pc_int", "dec_int", "dec_real", "sgi_int", "sgi_real",
            ],
            0.2812,
        ),
    ];
    for (folder, files, scale) in sets {
        let takes: Vec<Take> = files
            .iter()
            .map(|f| load(&dir.join(format!("c3d-samples/{folder}/{f}.c3d"))))
            .collect();
        let reference = &takes[0];
        for (f, t) in files.iter().zip(&takes).skip(1) {
            assert_eq!(t.labels, reference.labels, "{f} labels");
            assert_eq!(t.fps, reference.fps, "{f} fps");
            assert_eq!(t.frames(), reference.frames(), "{f} frames");
            assert_eq!(t.missing, reference.missing, "{f} missing mask");
            let mut worst = 0.0f32;
            for (i, (a, b)) in t
                .positions_mm
                .iter()
                .zip(&reference.positions_mm)
                .enumerate()
            {
                if !reference.missing[i / 3] {
                    worst = worst.max((a - b).abs());
                }
            }
            eprintln!(
                "{folder}/{f}: max deviation from {} {worst:.5} mm",
                files[0]
            );
            // Integer storage rounds to the POINT:SCALE step (one step: pc_int and sgi_int of
            // sample_02 were rounded differently from dec_int).
            assert!(worst <= scale * 1.001, "{f}: {worst} mm > {scale}");
        }
    }
}

/// Points, frames and fps of the c3d-samples table of MANIFEST.md, also where only ezc3d ("ez:")
/// read the file, since this reader agrees there. Not listed: `sample_20/phasespace_sample.c3d`
/// (no parameters; ezc3d reports 0 frames, the header's 701 frames are read here) and
/// `sample_27/kyowadengyo.c3d`: POINT:USED says 12 but the header, the 11 labels and the data
/// say 11 points x 152 frames (read as 12 x 145, as the manifest's readers did, consecutive
/// frames of a marker jump by ~370 mm instead of ~20 mm); checked separately below.
const SAMPLES: &[(&str, usize, usize, f64)] = &[
    (
        "sample_00/Codamotion/codamotion_gaitwands_19970212.c3d",
        24,
        512,
        200.0,
    ),
    (
        "sample_00/Innovative_Sports_Training/Gait_with_EMG.c3d",
        24,
        134,
        60.0,
    ),
    (
        "sample_00/Innovative_Sports_Training/Static_Pose.c3d",
        30,
        120,
        60.0,
    ),
    (
        "sample_00/Motion_Analysis_Corporation/Sample_Jump2.c3d",
        51,
        264,
        120.0,
    ),
    (
        "sample_00/Motion_Analysis_Corporation/Walk1.c3d",
        49,
        151,
        60.0,
    ),
    ("sample_00/NexGen_Ergonomics/test1.c3d", 40, 721, 128.0),
    (
        "sample_00/Vicon_Motion_Systems/pyCGM2_lower_limb_CGM24_Walking01.c3d",
        171,
        493,
        100.0,
    ),
    ("sample_01/Eb015pi.c3d", 26, 450, 50.0),
    ("sample_01/Eb015pr.c3d", 26, 450, 50.0),
    ("sample_01/Eb015si.c3d", 26, 450, 50.0),
    ("sample_01/Eb015sr.c3d", 26, 450, 50.0),
    ("sample_01/Eb015vi.c3d", 26, 450, 50.0),
    ("sample_01/Eb015vr.c3d", 26, 450, 50.0),
    ("sample_02/dec_int.c3d", 36, 89, 50.0),
    ("sample_02/dec_real.c3d", 36, 89, 50.0),
    ("sample_02/pc_int.c3d", 36, 89, 50.0),
    ("sample_02/pc_real.c3d", 36, 89, 50.0),
    ("sample_02/sgi_int.c3d", 36, 89, 50.0),
    ("sample_02/sgi_real.c3d", 36, 89, 50.0),
    ("sample_03/gait-pig-nz.c3d", 85, 301, 120.0),
    ("sample_03/gait-pig.c3d", 77, 142, 50.0),
    ("sample_03/gait-raw.c3d", 27, 142, 50.0),
    ("sample_04/sub_labels.c3d", 114, 333, 60.0),
    ("sample_06/MACsample.c3d", 33, 180, 60.0),
    ("sample_06/newwalk.c3d", 25, 360, 60.0),
    ("sample_07/16bitanalog.c3d", 27, 237, 60.0),
    ("sample_08/EB015PI.c3d", 26, 450, 50.0),
    ("sample_08/TESTAPI.c3d", 26, 450, 50.0),
    ("sample_08/TESTBPI.c3d", 26, 450, 50.0),
    ("sample_08/TESTCPI.c3d", 26, 450, 50.0),
    ("sample_08/TESTDPI.c3d", 26, 450, 50.0),
    ("sample_09/PlugInC3D.c3d", 86, 281, 60.0),
    ("sample_09/PolygonC3D.c3d", 86, 281, 60.0),
    ("sample_09/VER4C3D.c3d", 18, 281, 60.0),
    ("sample_10/TYPE-2.C3D", 13, 199, 60.0),
    ("sample_10/TYPE-2a.c3d", 25, 360, 60.0),
    ("sample_10/TYPE-3.c3d", 21, 515, 60.0),
    ("sample_10/TYPE-4.C3D", 13, 199, 60.0),
    ("sample_10/TYPE-4a.c3d", 25, 360, 60.0),
    ("sample_11/2198928.c3d", 94, 189, 60.0),
    ("sample_11/evart.c3d", 22, 243, 60.0),
    ("sample_13/Dance.c3d", 40, 499, 65.053),
    ("sample_13/Dance1.c3d", 40, 498, 65.036),
    ("sample_13/golfswing.c3d", 29, 514, 107.527),
    ("sample_13/golfswing1.c3d", 29, 513, 107.527),
    ("sample_14/sample14.c3d", 14, 186, 50.0),
    ("sample_15/FP1.C3D", 8, 480, 60.0),
    ("sample_15/FP2.C3D", 8, 480, 60.0),
    ("sample_16/basketball.c3d", 22, 34, 25.0),
    ("sample_16/giant.c3d", 29, 355, 50.0),
    ("sample_16/golf.c3d", 21, 137, 200.0),
    ("sample_21/sample21.c3d", 14, 574, 60.0),
    ("sample_22/BKINtechnologies.c3d", 2, 5065, 1000.0),
    ("sample_24/MotionMonitorC3D.c3d", 8, 840, 140.0),
    ("sample_25/analogfpscale03.c3d", 18, 358, 120.0),
    ("sample_25/analogfpscale04.c3d", 17, 397, 120.0),
    ("sample_25/analogfpscale04i.c3d", 17, 397, 120.0),
    ("sample_26/Capture0002.c3d", 18, 661, 240.0),
    ("sample_26/Standing_Hybrid_1.c3d", 37, 1200, 240.0),
    ("sample_26/Walking_Hybrid_1_1.c3d", 25, 672, 240.0),
    ("sample_28/dynamic.C3D", 34, 296, 100.0),
    ("sample_28/standing.C3D", 38, 200, 100.0),
    ("sample_28/type1.C3D", 28, 296, 100.0),
    ("sample_30/admarche2.c3d", 17, 159, 50.0),
    // Analog-only files: a take without points has no frames.
    ("sample_30/emgwl.c3d", 0, 0, 50.0),
    ("sample_30/marche281.c3d", 29, 961, 240.0),
    ("sample_32/vicon_zerowire.c3d", 55, 306, 100.0),
    ("sample_33/bigparlove.c3d", 205, 323, 200.0),
    ("sample_34/Basketball.c3d", 64, 774, 120.0),
    (
        "sample_35/Mega_Electronics_Isokinetic_EMG_Angle_Torque_Sample_File.c3d",
        0,
        0,
        1.0,
    ),
    ("sample_37/ART-Human_2persons_integer.c3d", 126, 972, 60.0),
    ("sample_37/ART-Human_real.c3d", 63, 966, 60.0),
];

/// Files that the manifest's readers reject (or that are malformed on purpose) and that are
/// still allowed to fail here.
const MAY_FAIL: &[&str] = &[
    "sample_18/bad_parameter_section.c3d",
    "sample_29/Facial-Sing.c3d",
    "sample_20/phasespace_sample.c3d",
];

#[test]
fn every_sample_file_parses_without_panic() {
    let Some(dir) = data_dir() else { return };
    let root = dir.join("c3d-samples");
    let files = common::files_with_extension(&root, "c3d");
    assert!(files.len() >= 70, "found only {} files", files.len());
    let (mut ok, mut failed) = (0, Vec::new());
    for path in &files {
        let rel = path
            .strip_prefix(&root)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        let bytes = std::fs::read(path).unwrap();
        let result = std::panic::catch_unwind(|| parse(&rel, &bytes))
            .unwrap_or_else(|_| panic!("parse panicked on {rel}"));
        match result {
            Ok(t) => {
                ok += 1;
                eprintln!(
                    "ok   {rel}: {} points x {} frames @ {} Hz, {:.2}% missing",
                    t.points(),
                    t.frames(),
                    t.fps,
                    100.0 * t.missing_ratio()
                );
                if let Some(&(_, points, frames, fps)) = SAMPLES.iter().find(|s| s.0 == rel) {
                    assert_eq!(t.points(), points, "{rel} points");
                    assert_eq!(t.frames(), frames, "{rel} frames");
                    assert!((t.fps - fps).abs() < 0.01, "{rel} fps {}", t.fps);
                    assert_eq!(t.missing.len(), points * frames);
                    assert_eq!(t.positions_mm.len(), 3 * points * frames);
                }
            }
            Err(e) => {
                eprintln!("err  {rel}: {e}");
                assert!(
                    !SAMPLES.iter().any(|s| s.0 == rel),
                    "{rel} should parse: {e}"
                );
                failed.push(rel);
            }
        }
    }
    eprintln!(
        "{} files: {ok} parsed, {} refused",
        files.len(),
        failed.len()
    );
    for rel in &failed {
        assert!(
            MAY_FAIL.contains(&rel.as_str()),
            "{rel} refused unexpectedly"
        );
    }
    for (rel, ..) in SAMPLES {
        assert!(root.join(rel).exists(), "{rel} listed but not found");
    }
}

#[test]
fn sample_quirks() {
    let Some(dir) = data_dir() else { return };
    let s = |rel: &str| load(&dir.join("c3d-samples").join(rel));
    let missing_pct = |t: &Take| 100.0 * t.missing_ratio();

    // Manifest missing ratios where both reference readers agree.
    for (rel, expected) in [
        ("sample_03/gait-raw.c3d", 54.49),
        ("sample_06/newwalk.c3d", 69.67),
        ("sample_01/Eb015pi.c3d", 1.93),
        (
            "sample_00/Vicon_Motion_Systems/pyCGM2_lower_limb_CGM24_Walking01.c3d",
            12.53,
        ),
        ("sample_16/giant.c3d", 100.0),
        ("sample_30/admarche2.c3d", 2.00),
    ] {
        let m = missing_pct(&s(rel));
        assert!((m - expected).abs() < 0.01, "{rel}: {m:.2}% vs {expected}%");
    }
    // The float residual word 65535.0 (int16 -1) marks invalid points; the sample_07 readme says
    // the file holds no valid 3D point.
    assert_eq!(missing_pct(&s("sample_07/16bitanalog.c3d")), 100.0);

    // Metres ("m", truncated "mete") come out in millimetres.
    for rel in ["sample_15/FP1.C3D", "sample_00/NexGen_Ergonomics/test1.c3d"] {
        let t = s(rel);
        let mut max = 0.0f32;
        for f in 0..t.frames() {
            for p in 0..t.points() {
                if !t.is_missing(f, p) {
                    max = max.max(t.position(f, p).iter().fold(0.0f32, |a, c| a.max(c.abs())));
                }
            }
        }
        assert!(
            (500.0..5000.0).contains(&max),
            "{rel}: max |coordinate| {max} mm"
        );
    }

    // Header/parameter disagreements resolved by what fits in the file.
    let t = s("sample_27/kyowadengyo.c3d");
    assert_eq!((t.points(), t.frames()), (11, 152));
    assert_eq!(t.labels[0], "LSHO");
    // POINT:DATA_START 0 and POINT:FRAMES one too many.
    assert_eq!(s("sample_13/Dance.c3d").frames(), 499);
    // No parameters at all: everything from the header, labels P0..P39.
    let t = s("sample_20/phasespace_sample.c3d");
    assert_eq!((t.points(), t.frames(), t.fps), (40, 701, 30.0));
    assert_eq!(t.labels[39], "P39");
    // Blank labels are named after their index.
    assert_eq!(s("sample_24/MotionMonitorC3D.c3d").labels[0], "P0");
    // A corrupt tail in the parameter section: the parameters before it are used.
    let t = s("sample_18/bad_parameter_section.c3d");
    assert_eq!((t.points(), t.frames(), t.fps), (45, 332, 120.0));
    // Duplicate labels are kept.
    let t = s("sample_16/giant.c3d");
    let mut labels = t.labels.clone();
    labels.sort();
    labels.dedup();
    assert!(labels.len() < t.points());
}

// ------------------------------------------------------------------------------------------
// Synthetic files

fn synthetic(points: usize, frames: usize) -> Take {
    let labels = (0..points).map(|i| format!("M{i:03}")).collect();
    let mut positions_mm = Vec::new();
    let mut missing = Vec::new();
    for f in 0..frames {
        for p in 0..points {
            let gone = (f * 7 + p * 3) % 11 == 0;
            missing.push(gone);
            let v = [
                p as f32 * 1.5 + 0.1,
                -(f as f32) * 3.25,
                1000.0 + (p * f) as f32 / 7.0,
            ];
            positions_mm.extend_from_slice(&if gone { [0.0; 3] } else { v });
        }
    }
    Take {
        name: "synthetic".into(),
        fps: 120.0,
        labels,
        positions_mm,
        missing,
    }
}

#[test]
fn round_trip_with_labels2_and_gaps() {
    let t = synthetic(300, 9);
    let bytes = write(&t);
    assert_eq!(bytes.len() % 512, 0);
    let find = |needle: &[u8]| bytes.windows(needle.len()).any(|w| w == needle);
    assert!(find(b"LABELS2") && find(b"DESCRIPTIONS2"));
    let back = parse("synthetic", &bytes).unwrap();
    assert!(back == t, "300-point take differs after the round trip");
    assert!(back.missing.iter().any(|&m| m));
    assert_eq!(back.labels[299], "M299");
}

#[test]
fn round_trip_edge_cases() {
    // No points, no frames.
    for t in [synthetic(0, 0), synthetic(3, 0), synthetic(1, 1)] {
        let back = parse("synthetic", &write(&t)).unwrap();
        assert_eq!((back.points(), back.frames()), (t.points(), t.frames()));
        assert_eq!(back, t);
    }
    // More than 65535 frames: POINT:FRAMES saturates, LONG_FRAMES/TRIAL carry the count.
    let t = synthetic(1, 70_000);
    let back = parse("synthetic", &write(&t)).unwrap();
    assert_eq!(back.frames(), 70_000);
    assert!(back == t, "70000-frame take differs after the round trip");
    // A prefix is stripped and an empty label named after its index.
    let mut t = synthetic(3, 2);
    t.labels = vec!["Subj:LFHD".into(), String::new(), "RFHD".into()];
    let back = parse("labels", &write(&t)).unwrap();
    assert_eq!(back.labels, ["LFHD", "P1", "RFHD"]);
    // Non-finite coordinates are read back as missing.
    let mut t = synthetic(2, 2);
    t.positions_mm[0] = f32::NAN;
    t.missing[0] = false;
    let back = parse("nan", &write(&t)).unwrap();
    assert!(back.missing[0] && back.position(0, 0) == [0.0; 3]);
}

/// Replaces the 2-byte POINT:UNITS value of a file made by `write`.
fn with_units(bytes: &[u8], unit: &[u8; 2]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    let at = b.windows(5).position(|w| w == b"UNITS").unwrap();
    // name, next offset (2), type, ndims, dim, then the characters.
    let value = at + 5 + 2 + 3;
    assert_eq!(&b[value..value + 2], b"mm");
    b[value..value + 2].copy_from_slice(unit);
    b
}

#[test]
fn units_are_converted_to_mm() {
    let t = synthetic(2, 3);
    let bytes = write(&t);
    for (unit, factor) in [(b"m\0", 1000.0f32), (b"cm", 10.0), (b"  ", 1.0)] {
        let back = parse("units", &with_units(&bytes, unit)).unwrap();
        for (a, b) in back.positions_mm.iter().zip(&t.positions_mm) {
            assert_eq!(*a, ((f64::from(*b) * f64::from(factor)) as f32));
        }
    }
    let err = parse("units", &with_units(&bytes, b"ft")).unwrap_err();
    assert!(err.to_string().contains("POINT:UNITS"), "{err}");
}

#[test]
fn errors_name_the_problem() {
    let bytes = write(&synthetic(4, 10));
    let msg = |b: &[u8]| parse("f", b).unwrap_err().to_string();
    assert!(msg(&bytes[..100]).contains("shorter than the 512-byte"));
    let mut wrong_key = bytes.clone();
    wrong_key[1] = 0;
    assert!(msg(&wrong_key).contains("not a C3D file"));
    let mut far = bytes.clone();
    far[0] = 200;
    assert!(msg(&far).contains("parameter section at block 200 runs past end of file"));
    let mut proc = bytes.clone();
    proc[512 + 3] = 99;
    assert!(msg(&proc).contains("unknown processor type 99"));
    let truncated = &bytes[..bytes.len() - 512];
    let m = msg(truncated);
    assert!(m.contains("does not fit in the file"), "{m}");
    assert!(m.starts_with("f: "), "{m}");
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 400,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn truncated_or_flipped_files_never_panic(
        cut in 0usize..4000,
        flips in proptest::collection::vec((0usize..4000, any::<u8>()), 0..12),
    ) {
        let mut bytes = write(&synthetic(5, 20));
        for (at, v) in flips {
            let n = bytes.len();
            bytes[at % n] = v;
        }
        bytes.truncate(cut.min(bytes.len()));
        if let Ok(t) = parse("fuzz", &bytes) {
            prop_assert_eq!(t.missing.len(), t.points() * t.frames());
            prop_assert_eq!(t.positions_mm.len(), 3 * t.points() * t.frames());
            prop_assert!(t.positions_mm.iter().all(|c| c.is_finite()));
        }
    }

    #[test]
    fn random_takes_round_trip(
        points in 0usize..40,
        frames in 0usize..12,
        seed in any::<u64>(),
        fps in prop_oneof![Just(120.0f64), Just(60.0), Just(29.5), Just(1000.0)],
    ) {
        let mut state = seed | 1;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let labels = (0..points).map(|i| format!("L{}_{i}", next() % 1000)).collect();
        let mut positions_mm = Vec::new();
        let mut missing = Vec::new();
        for _ in 0..points * frames {
            let gone = next() % 5 == 0;
            missing.push(gone);
            for _ in 0..3 {
                let v = f32::from_bits(next() as u32);
                let v = if gone || !v.is_finite() { 0.0 } else { v };
                positions_mm.push(v);
            }
        }
        let t = Take { name: "rt".into(), fps, labels, positions_mm, missing };
        prop_assert_eq!(parse("rt", &write(&t)).unwrap(), t);
    }
}

/// Every truncation and single-byte corruption of the header and parameter section of real
/// files (one per processor type) returns, Ok or Err.
#[test]
fn real_files_survive_corruption() {
    let Some(dir) = data_dir() else { return };
    for rel in [
        "c3d-samples/sample_16/basketball.c3d",
        "c3d-samples/sample_02/dec_int.c3d",
        "c3d-samples/sample_02/sgi_real.c3d",
    ] {
        let orig = std::fs::read(dir.join(rel)).unwrap();
        let params_end = (orig.len()).min(13 * 512);
        let mut runs = 0;
        for cut in (0..orig.len()).step_by(61) {
            let _ = parse(rel, &orig[..cut]);
            runs += 1;
        }
        for at in 0..params_end {
            for v in [0x00, 0x7f, 0x80, 0xff, orig[at] ^ 0x01] {
                let mut b = orig.clone();
                b[at] = v;
                if let Ok(t) = parse(rel, &b) {
                    assert_eq!(t.missing.len(), t.points() * t.frames());
                }
                runs += 1;
            }
        }
        eprintln!("{rel}: {runs} corrupted variants parsed without panic");
    }
}

/// The subjects a file names (`SUBJECTS:NAMES`) become the take's performer when there is one;
/// a file naming two performers names none, and a file without the group names none.
#[test]
fn the_performer_comes_from_the_files_one_subject() {
    use mocapdb::import::{load, ImportOptions};
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample/c3d");
    let performer = |p: &Path| load(p, &ImportOptions::default()).unwrap().info.performer;
    assert_eq!(
        performer(&sample.join("01_01.c3d")).as_deref(),
        Some("JustinFriday")
    );
    assert_eq!(performer(&sample.join("07_12.c3d")).as_deref(), Some("liu"));
    // What mocapdb writes has no SUBJECTS group.
    let dir = tempfile::tempdir().unwrap();
    let written = dir.path().join("w.c3d");
    std::fs::write(
        &written,
        write(
            &load(&sample.join("07_12.c3d"), &ImportOptions::default())
                .unwrap()
                .take,
        ),
    )
    .unwrap();
    assert_eq!(performer(&written), None);
    let Some(data) = data_dir() else { return };
    let two = data.join("c3d-samples/sample_37/ART-Human_2persons_integer.c3d");
    if two.is_file() {
        let bytes = std::fs::read(&two).unwrap();
        let (_, subjects) = mocapdb::formats::c3d::parse_with_subjects("two", &bytes).unwrap();
        assert!(subjects.len() >= 2, "{subjects:?}");
        assert_eq!(performer(&two), None);
    }
}
