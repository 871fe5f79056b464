//! Files that CMU did not make: BVH units and channel semantics, skeleton rigs onto the canonical
//! humanoid (CMU BVH, CMU ASF/AMC, Bandai), Plug-in Gait C3D, profile files. The tests on
//! `../shared/data` skip themselves when it is absent.

mod common;

use mocapdb::formats::units::LengthUnit;
use mocapdb::formats::{self, bvh, FormatError};
use mocapdb::import::{self, ImportOptions, Imported};
use mocapdb::model::{self, NoProgress, TrainConfig, TrainingSet};
use mocapdb::profile::{file, ProfileChoice};
use mocapdb::take::Take;
use std::path::{Path, PathBuf};

fn sample(name: &str) -> PathBuf {
    common::root().join("data/sample").join(name)
}

fn fnv(v: &[f32]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for x in v {
        for b in x.to_bits().to_le_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

/// Positions of the bundled CMU BVH takes as the reader gave them before position channels
/// replaced offsets and units were decided (FNV-1a of every f32's bits, measured with the
/// previous build): CMU files, whose only positional joint is the zero-offset root, must not
/// change by a bit.
#[test]
fn cmu_bvh_positions_are_bit_for_bit_what_they_were() {
    let pinned: [(&str, usize, u64); 5] = [
        ("bvh/02_03.bvh", 174, 0x86ca3ec2fd380976),
        ("bvh/07_01.bvh", 317, 0x394d498f0230fc1e),
        ("bvh/07_02.bvh", 330, 0x92a8b6dbfd7034d9),
        ("bvh/08_01.bvh", 278, 0xd4b5d3ee6c3741a0),
        ("bvh/35_17.bvh", 168, 0xd57f21e3cef51555),
    ];
    for (file, frames, hash) in pinned {
        let bytes = std::fs::read(sample(file)).unwrap();
        let (t, unit) = bvh::parse_with("t", &bytes, &bvh::BvhOptions::default()).unwrap();
        assert_eq!(unit.unit, LengthUnit::Cmu, "{file}: {}", unit.reason);
        assert_eq!(unit.decided_by, "skeleton");
        assert_eq!((t.frames(), t.points()), (frames, 31), "{file}");
        assert_eq!(fnv(&t.positions_mm), hash, "{file}: positions changed");
    }
    // The same trial as ASF/AMC is untouched too.
    let t = formats::load(&sample("asfamc/02_01.amc")).unwrap();
    assert_eq!(fnv(&t.positions_mm), 0xab43ad5a9f4499c0);
}

/// A human in centimetres with 6 channels on every joint, as game studios export: the
/// position channels repeat the offsets. Legs 40 + 42 cm below hips 95 cm up.
fn studio_bvh(unit_scale: f64, names: [&str; 7]) -> String {
    let [root, hips, lhip, lknee, lankle, rhip, rknee] = names;
    let s = |v: f64| format!("{:.6}", v * unit_scale);
    let six = "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation";
    let joint = |name: &str, off: [f64; 3], inner: &str| {
        format!(
            "JOINT {name}\n{{\nOFFSET {} {} {}\n{six}\n{inner}\n}}\n",
            s(off[0]),
            s(off[1]),
            s(off[2])
        )
    };
    let end = "End Site\n{\nOFFSET 0 0 0\n}";
    let left = joint(
        lhip,
        [9.0, -5.0, 0.0],
        &joint(
            lknee,
            [0.0, -40.0, 0.0],
            &joint(lankle, [0.0, -42.0, 0.0], end),
        ),
    );
    let right = joint(
        rhip,
        [-9.0, -5.0, 0.0],
        &joint(
            rknee,
            [0.0, -40.0, 0.0],
            &joint("RAnkle", [0.0, -42.0, 0.0], end),
        ),
    );
    let hierarchy = format!(
        "HIERARCHY\nROOT {root}\n{{\nOFFSET 0 0 0\n{six}\n{}}}\n",
        joint(hips, [0.0, 95.0, 0.0], &format!("{left}{right}"))
    );
    // Two frames: the root still; the hips move 10 cm along Z; every other joint's position
    // channels hold its offset, and no joint rotates.
    let offsets: [[f64; 3]; 9] = [
        [0.0, 0.0, 0.0],
        [0.0, 95.0, 0.0],
        [9.0, -5.0, 0.0],
        [0.0, -40.0, 0.0],
        [0.0, -42.0, 0.0],
        [-9.0, -5.0, 0.0],
        [0.0, -40.0, 0.0],
        [0.0, -42.0, 0.0],
        [0.0, 0.0, 0.0],
    ];
    let row = |dz: f64| {
        offsets[..8]
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let z = if i == 1 { o[2] + dz } else { o[2] };
                format!("{} {} {} 0 0 0", s(o[0]), s(o[1]), s(z))
            })
            .collect::<Vec<_>>()
            .join(" ")
    };
    format!(
        "{hierarchy}MOTION\nFrames: 2\nFrame Time: 0.0333333\n{}\n{}\n",
        row(0.0),
        row(10.0)
    )
}

const MIXAMO: [&str; 7] = [
    "Reference",
    "Hips",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "RightUpLeg",
    "RightLeg",
];

fn dist(a: [f32; 3], b: [f32; 3]) -> f64 {
    (0..3)
        .map(|i| (a[i] as f64 - b[i] as f64).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn at(t: &Take, f: usize, label: &str) -> [f32; 3] {
    t.position(
        f,
        t.point_index(label)
            .unwrap_or_else(|| panic!("no {label} in {:?}", t.labels)),
    )
}

#[test]
fn position_channels_replace_offsets_and_the_unit_is_read_from_the_legs() {
    for (unit, scale) in [
        (LengthUnit::Cm, 1.0),
        (LengthUnit::M, 0.01),
        (LengthUnit::Mm, 10.0),
        (LengthUnit::Inch, 1.0 / 2.54),
    ] {
        let src = studio_bvh(scale, MIXAMO);
        let (t, d) =
            bvh::parse_with("studio", src.as_bytes(), &bvh::BvhOptions::default()).unwrap();
        assert_eq!(d.unit, unit, "{}", d.reason);
        assert!(d.reason.contains("leg length"), "{}", d.reason);
        // Bones as long as their offsets, not doubled: thigh 400 mm, shin 420 mm.
        let thigh = dist(at(&t, 0, "LeftUpLeg"), at(&t, 0, "LeftLeg"));
        let shin = dist(at(&t, 0, "LeftLeg"), at(&t, 0, "LeftFoot"));
        assert!(
            (thigh - 400.0).abs() < 0.5 && (shin - 420.0).abs() < 0.5,
            "{thigh} {shin}"
        );
        // The hips at 950 mm (Z up), moving 100 mm along BVH Z (take -Y).
        let h0 = at(&t, 0, "Hips");
        let h1 = at(&t, 1, "Hips");
        assert!((h0[2] - 950.0).abs() < 0.5, "{h0:?}");
        assert!((h1[1] - h0[1] + 100.0).abs() < 0.5, "{h0:?} {h1:?}");
    }
}

#[test]
fn an_implausible_given_unit_is_refused_unless_forced_and_an_undecidable_one_names_the_override() {
    // A centimetre rig given as metres: checked, as a person's unit is, it is refused naming
    // the height and the unit that fits.
    let src = studio_bvh(1.0, MIXAMO);
    let checked = bvh::BvhOptions {
        unit: Some(LengthUnit::M),
        check_unit: true,
        ..Default::default()
    };
    match bvh::parse_with("studio", src.as_bytes(), &checked) {
        Err(e @ FormatError::ImplausibleUnit { .. }) => {
            let m = e.to_string();
            assert!(
                m.contains("studio.bvh") && m.contains("m tall") && m.contains("in cm"),
                "{m}"
            );
        }
        other => panic!(
            "expected an implausible unit, got {:?}",
            other.map(|(_, d)| d)
        ),
    }
    // Forced (not checked), it wins, and the decision records the height it implies.
    let forced = bvh::BvhOptions {
        check_unit: false,
        ..checked
    };
    let (t, d) = bvh::parse_with("studio", src.as_bytes(), &forced).unwrap();
    assert_eq!(d.decided_by, "explicit");
    assert!(d.height_m.unwrap() > 100.0, "{d:?}");
    assert!(d.reason.contains("forced"), "{d:?}");
    assert!((at(&t, 0, "Hips")[2] - 95_000.0).abs() < 1.0);
    // The unit that fits passes the check.
    let cm = bvh::BvhOptions {
        unit: Some(LengthUnit::Cm),
        ..checked
    };
    let (_, d) = bvh::parse_with("studio", src.as_bytes(), &cm).unwrap();
    assert!((1.0..=2.3).contains(&d.height_m.unwrap()), "{d:?}");
    // The same skeleton at a hundredth of a centimetre per unit is no human in any unit.
    let tiny = studio_bvh(0.002, MIXAMO);
    match bvh::parse_with("tiny", tiny.as_bytes(), &bvh::BvhOptions::default()) {
        Err(e @ FormatError::Units { .. }) => {
            let m = e.to_string();
            assert!(
                m.contains("tiny.bvh") && m.contains("--unit") && m.contains("cannot decide"),
                "{m}"
            );
        }
        other => panic!("expected a units error, got {:?}", other.map(|(_, d)| d)),
    }
}

#[test]
fn the_body_root_is_the_pelvis_joint_below_a_floor_root() {
    // `Reference` is a static joint at the floor; the pelvis is `Hips`.
    let src = studio_bvh(1.0, MIXAMO);
    let imp = import::parse_bytes(
        formats::Kind::Bvh,
        "studio",
        src.as_bytes(),
        &ImportOptions::default(),
    )
    .unwrap();
    assert!(imp.info.canonical);
    assert_eq!(imp.info.profile.as_deref(), Some("mixamo"));
    assert_eq!(imp.take.labels[0], "pelvis");
    assert!(imp.take.point_index("Reference").is_none());
    assert!((at(&imp.take, 0, "pelvis")[2] - 950.0).abs() < 0.5);
}

#[test]
fn a_rig_no_profile_knows_is_kept_raw_and_a_model_names_what_it_lacks() {
    let odd = [
        "World", "Pelvis_M", "Hip_L", "Knee_L", "Ankle_L", "Hip_R", "Knee_R",
    ];
    let src = studio_bvh(1.0, odd);
    // Unknown names: the unit falls back to the pose's vertical extent (~0.95 m of joints).
    let imp = import::parse_bytes(
        formats::Kind::Bvh,
        "odd",
        src.as_bytes(),
        &ImportOptions::default(),
    )
    .unwrap();
    assert!(!imp.info.canonical);
    let unit = imp.info.unit.as_ref().unwrap();
    assert!(unit.reason.contains("vertical extent"), "{}", unit.reason);
    // Training on it says which profiles were tried.
    let labels = model::default_marker_set(std::slice::from_ref(&imp.take));
    let e = TrainingSet::build(std::slice::from_ref(&imp.take), &labels)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("canonical-humanoid") && e.contains("plug-in-gait") && e.contains("Pelvis_M"),
        "{e}"
    );
    // A profile file maps it.
    let toml = "name = \"studio\"\nkind = \"skeleton\"\n[joints]\npelvis = \"Pelvis_M\"\nleft_hip = \"Hip_L\"\nright_hip = \"Hip_R\"\nleft_knee = \"Knee_L\"\nleft_ankle = \"Ankle_L\"\nright_knee = \"Knee_R\"\n";
    let profile = file::parse("studio.toml", toml).unwrap();
    let opts = ImportOptions {
        profile,
        ..Default::default()
    };
    let imp = import::parse_bytes(formats::Kind::Bvh, "odd", src.as_bytes(), &opts).unwrap();
    assert!(imp.info.canonical);
    assert_eq!(imp.info.profile.as_deref(), Some("studio"));
    assert_eq!(imp.info.unit.as_ref().unwrap().unit, LengthUnit::Cm);
    assert!(imp.info.lacking.contains(&"right_ankle".to_string()));
    // And the wrong profile for a file says what it looked for.
    let wrong = ImportOptions {
        profile: ProfileChoice::parse("bandai").unwrap(),
        ..Default::default()
    };
    let e = import::parse_bytes(formats::Kind::Bvh, "odd", src.as_bytes(), &wrong)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("bandai") && e.contains("UpperLeg_L"), "{e}");
}

fn train(takes: &[Take]) -> model::Model {
    let labels = model::default_marker_set(takes);
    let set = TrainingSet::build(takes, &labels).unwrap();
    model::train(&set, &TrainConfig::default(), &NoProgress)
        .unwrap()
        .0
}

fn load_dir(dir: &Path, opts: &ImportOptions) -> Vec<Imported> {
    let files = formats::collect_inputs(&[dir.to_path_buf()]).unwrap();
    import::load_all(&files, opts).unwrap()
}

#[test]
fn bundled_cmu_bvh_and_amc_go_into_one_canonical_model() {
    let opts = ImportOptions::default();
    let bvh = load_dir(&sample("bvh"), &opts);
    assert!(bvh
        .iter()
        .all(|i| i.info.profile.as_deref() == Some("cmu-bvh")));
    let amc = import::load(&sample("asfamc/02_01.amc"), &opts).unwrap();
    assert_eq!(amc.info.profile.as_deref(), Some("cmu-asf"));
    assert_eq!(amc.info.lacking, ["left_clavicle", "right_clavicle"]);
    let takes: Vec<Take> = bvh.into_iter().map(|i| i.take).collect();
    let m = train(&takes);
    assert_eq!(m.profile.name, "canonical-humanoid");
    assert_eq!(m.labels.len(), 19);
    // The AMC take of another trial normalises against the BVH-trained model.
    let n = m.normalise_take(&amc.take).unwrap();
    assert_eq!(n.frames(), 343);
    assert!(n.root_ok.iter().all(|&ok| ok));
    // The mirror pairs are the canonical left/right joints.
    assert!(m
        .profile
        .pairs
        .contains(&["left_knee".to_string(), "right_knee".to_string()]));
    // A raw-named take is refused with the canonical joints it lacks.
    let raw = formats::load(&sample("bvh/07_01.bvh")).unwrap();
    let e = m.normalise_take(&raw).unwrap_err().to_string();
    assert!(e.contains("pelvis") && e.contains("left_hip"), "{e}");
}

#[test]
fn v1_model_files_still_load_with_their_profile_detected() {
    // A model file of format 1 (before profiles), written by the previous build on the bundled
    // sample's 02_01 C3D.
    let path = common::root().join("tests/fixtures/model-v1.bin");
    let m = model::artifact::load(&path).unwrap();
    assert_eq!(m.profile.name, "cmu-41");
    assert_eq!(m.labels.len(), 41);
    let t = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    assert!(m.normalise_take(&t).is_ok());
}

#[test]
fn v2_model_files_still_load_and_estimate_without_bone_lengths() {
    // A model file of format 2 (before rigid bones), written by the build before them
    // (ca0b2da) on the bundled sample's 02_01 C3D (`train --tolerance-mm 60`).
    let path = common::root().join("tests/fixtures/model-v2.bin");
    let m = model::artifact::load(&path).unwrap();
    assert_eq!(m.profile.name, "cmu-41");
    assert!(m.rigid.bones.is_empty() && m.rigid.still.is_empty());
    let t = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let norm = m.normalise_take(&t).unwrap();
    let est = mocapdb::estimate::from_principal(&m, &norm);
    assert!(est.lengths.is_none(), "nothing to hold");
    assert!(est.leaves.iter().any(|l| l.is_some()));
    // Written again, it is a format 3 file that reads back the same.
    let again = model::artifact::from_bytes(&model::artifact::to_bytes(&m)).unwrap();
    assert_eq!(again, m);
}

// ---------------------------------------------------------------------------------------------
// Bandai Namco Research Motion Dataset (CC BY-NC 4.0, Bandai Namco Research Inc.; Kobayashi et
// al., arXiv:2306.08861), when ../shared/data is present.

fn bandai(set: &str) -> Option<Vec<Imported>> {
    let dir = common::shared(&format!("bandai/{set}"))?;
    Some(load_dir(&dir, &ImportOptions::default()))
}

#[test]
fn bandai_takes_are_human_sized_rigid_and_walk_at_walking_speed() {
    let Some(takes) = bandai("set2-normal") else {
        return;
    };
    assert_eq!(takes.len(), 465);
    let mut walks = 0;
    for imp in &takes {
        let (t, info) = (&imp.take, &imp.info);
        assert_eq!(info.profile.as_deref(), Some("bandai"), "{}", t.name);
        let unit = info.unit.as_ref().unwrap();
        assert_eq!(unit.unit, LengthUnit::Cm, "{}: {}", t.name, unit.reason);
        let h = unit.height_m.unwrap();
        assert!((1.0..=2.3).contains(&h), "{}: {h} m", t.name);
        assert_eq!(t.fps, 30.0);
        assert_eq!(t.points(), 21);
        // Every bone keeps its length within 1 mm over the take.
        for (a, b) in [
            ("left_hip", "left_knee"),
            ("left_knee", "left_ankle"),
            ("right_shoulder", "right_elbow"),
            ("right_elbow", "right_wrist"),
            ("pelvis", "spine"),
            ("neck", "head"),
        ] {
            let d: Vec<f64> = (0..t.frames())
                .map(|f| dist(at(t, f, a), at(t, f, b)))
                .collect();
            let (lo, hi) = d
                .iter()
                .fold((f64::MAX, f64::MIN), |(l, h), &v| (l.min(v), h.max(v)));
            assert!(
                hi - lo < 1.0,
                "{}: {a}-{b} varies {lo:.2}..{hi:.2} mm",
                t.name
            );
            assert!(lo > 50.0, "{}: {a}-{b} is {lo} mm", t.name);
        }
        // A walk's pelvis covers ground at a walking speed.
        if t.name.contains("_walk_") {
            walks += 1;
            let (p0, p1) = (at(t, 0, "pelvis"), at(t, t.frames() - 1, "pelvis"));
            let planar = ((p1[0] - p0[0]) as f64).hypot((p1[1] - p0[1]) as f64) / 1000.0;
            let speed = planar / ((t.frames() - 1) as f64 / t.fps);
            assert!((0.8..=2.0).contains(&speed), "{}: {speed:.2} m/s", t.name);
        }
    }
    assert!(walks >= 20, "{walks} walks");
}

#[test]
fn bandai_sets_train_canonical_models() {
    for set in ["set2-normal", "set1"] {
        let Some(takes) = bandai(set) else { return };
        let takes: Vec<Take> = takes.into_iter().map(|i| i.take).collect();
        let m = train(&takes);
        assert_eq!(m.profile.name, "canonical-humanoid", "{set}");
        assert_eq!(m.labels.len(), 21, "{set}: clavicles included");
        assert!(
            m.tree.leaves.len() > 10,
            "{set}: {} leaves",
            m.tree.leaves.len()
        );
    }
}

#[test]
fn a_canonical_model_of_cmu_bvh_accepts_bandai_and_amc_takes() {
    let (Some(cmu), Some(amc), Some(bandai)) = (
        common::shared("cmu/bvh/07"),
        common::shared("cmu/asfamc/35"),
        common::shared("bandai/set2-normal"),
    ) else {
        return;
    };
    let opts = ImportOptions::default();
    let takes: Vec<Take> = load_dir(&cmu, &opts).into_iter().map(|i| i.take).collect();
    let m = train(&takes);
    let b = import::load(&bandai.join("dataset-2_walk_normal_001.bvh"), &opts).unwrap();
    let a = import::load(&amc.join("35_01.amc"), &opts).unwrap();
    for imp in [b, a] {
        let n = m.normalise_take(&imp.take).unwrap();
        let e = mocapdb::estimate::evaluate(&m, std::slice::from_ref(&n));
        assert!(
            e.rms_mm.is_finite() && e.rms_mm < 200.0,
            "{}: {} mm",
            imp.take.name,
            e.rms_mm
        );
    }
}

// ---------------------------------------------------------------------------------------------
// c3d.org samples: Plug-in Gait, and every file imports or says what is wrong.

#[test]
fn plug_in_gait_files_train_and_evaluate_as_one_marker_set() {
    let Some(dir) = common::shared("c3d-samples/sample_03") else {
        return;
    };
    let opts = ImportOptions::default();
    let load = |f: &str| import::load(&dir.join(f), &opts).unwrap();
    // `gait-pig` has LASI RASI SACR; train on it and `gait-raw`, evaluate on `gait-pig-nz`.
    let a = load("gait-pig.c3d");
    let b = load("gait-raw.c3d");
    let held_out = load("gait-pig-nz.c3d");
    for i in [&a, &b, &held_out] {
        assert_eq!(
            i.info.profile.as_deref(),
            Some("plug-in-gait"),
            "{}",
            i.take.name
        );
    }
    let takes = [a.take, b.take];
    let m = train(&takes);
    assert_eq!(m.profile.name, "plug-in-gait");
    assert!(m.labels.contains(&"SACR".to_string()));
    assert!(
        !m.labels
            .iter()
            .any(|l| l.contains("Angles") || l.contains("Power")),
        "{:?}",
        m.labels
    );
    let n = m.normalise_take(&held_out.take).unwrap();
    let e = mocapdb::estimate::evaluate(&m, std::slice::from_ref(&n));
    assert!(e.frames > 100 && e.rms_mm.is_finite(), "{e:?}");
}

#[test]
fn the_psis_variant_of_plug_in_gait_derives_sacr() {
    let t = Take {
        name: "psis".into(),
        fps: 100.0,
        labels: ["LASI", "RASI", "LPSI", "RPSI", "LKNE", "RKNE"]
            .iter()
            .map(|s| s.to_string())
            .collect(),
        positions_mm: vec![
            -120.0, 0.0, 1000.0, 120.0, 0.0, 1000.0, -50.0, -150.0, 1020.0, 50.0, -150.0, 1040.0,
            -100.0, 0.0, 500.0, 100.0, 0.0, 500.0,
        ],
        missing: vec![false; 6],
    };
    let imp = import::apply_profile(t, "c3d", None, &ImportOptions::default()).unwrap();
    assert_eq!(imp.info.profile.as_deref(), Some("plug-in-gait"));
    let s = at(&imp.take, 0, "SACR");
    assert_eq!(s, [0.0, -150.0, 1030.0]);
}

#[test]
fn every_c3d_sample_imports_or_names_the_file_and_the_problem() {
    let Some(dir) = common::shared("c3d-samples") else {
        return;
    };
    let files = formats::collect_inputs(&[dir]).unwrap();
    assert!(files.len() > 50);
    let (mut ok, mut refused) = (0, 0);
    for f in &files {
        match import::load(f, &ImportOptions::default()) {
            Ok(_) => ok += 1,
            Err(e) => {
                refused += 1;
                let m = e.to_string();
                let stem = f.file_stem().unwrap().to_str().unwrap();
                assert!(
                    m.contains(stem),
                    "{}: message does not name the file: {m}",
                    f.display()
                );
                assert!(
                    m.len() > stem.len() + 10,
                    "{}: no problem given: {m}",
                    f.display()
                );
            }
        }
    }
    assert!(ok > refused, "{ok} imported, {refused} refused");
}

#[test]
fn a_marker_profile_file_trains_a_set_no_built_in_profile_knows() {
    let Some(dir) = common::shared("c3d-samples/sample_01") else {
        return;
    };
    let path = common::root().join("docs/profiles/eb015-clusters.toml");
    let profile = ProfileChoice::parse(path.to_str().unwrap()).unwrap();
    let ProfileChoice::Markers(mp) = &profile else {
        panic!("a marker profile")
    };
    let opts = ImportOptions {
        profile: profile.clone(),
        ..Default::default()
    };
    let takes: Vec<Take> = ["Eb015pi.c3d", "Eb015pr.c3d"]
        .iter()
        .map(|f| import::load(&dir.join(f), &opts).unwrap().take)
        .collect();
    // Without the profile the labels fit nothing.
    let labels = model::default_marker_set(&takes);
    assert!(TrainingSet::build(&takes, &labels).is_err());
    let labels = mp.present(&takes[0].labels);
    let set = TrainingSet::build_with(&takes, &labels, mp.body(&labels)).unwrap();
    let (m, _) = model::train(&set, &TrainConfig::default(), &NoProgress).unwrap();
    assert_eq!(m.profile.name, "eb015-clusters");
    assert!(!m.profile.pairs.is_empty());
}

#[test]
fn the_readme_profile_examples_parse() {
    let readme = std::fs::read_to_string(common::root().join("README.md")).unwrap();
    let blocks: Vec<&str> = readme
        .split("```toml\n")
        .skip(1)
        .map(|b| b.split("```").next().unwrap())
        .collect();
    assert!(!blocks.is_empty());
    for b in blocks {
        file::parse("README.md", b).unwrap_or_else(|e| panic!("{e}\n{b}"));
    }
    // And the worked example file.
    file::load(&common::root().join("docs/profiles/eb015-clusters.toml")).unwrap();
}

#[test]
fn every_c3d_sample_with_a_known_pelvis_trains_or_names_the_markers_it_lacks() {
    let Some(dir) = common::shared("c3d-samples") else {
        return;
    };
    let files = formats::collect_inputs(&[dir]).unwrap();
    let (mut trained, mut refused) = (Vec::new(), Vec::new());
    for f in &files {
        let Ok(imp) = import::load(f, &ImportOptions::default()) else {
            continue;
        };
        if imp.info.profile.is_none() {
            continue;
        }
        let takes = [imp.take];
        let (labels, sparse) = model::default_markers(&takes);
        // Markers never seen are left out, the pelvis never is.
        for (l, frac) in &sparse {
            assert!(*frac > model::MAX_DEFAULT_MISSING, "{l}");
        }
        let set =
            TrainingSet::build(&takes, &labels).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        match model::train(&set, &TrainConfig::default(), &NoProgress) {
            Ok(_) => trained.push(imp.info.profile.unwrap()),
            Err(e) => {
                let m = e.to_string();
                assert!(
                    m.contains("most often missing") && m.contains("frames)"),
                    "{}: {m}",
                    f.display()
                );
                refused.push(f.display().to_string());
            }
        }
    }
    // Plug-in Gait and the other ASIS spellings of the suite: all but a file whose pelvis is
    // never seen (sample_07/16bitanalog.c3d).
    assert!(
        trained.iter().filter(|p| *p == "plug-in-gait").count() >= 20,
        "{trained:?}"
    );
    assert!(
        trained.iter().filter(|p| *p == "asis-pelvis").count() >= 5,
        "{trained:?}"
    );
    assert!(refused.len() <= 2, "{refused:?}");
}

#[test]
fn a_small_bvh_declaring_a_huge_take_is_refused_before_it_is_read() {
    // The hostile-input issue's bomb (under the old 2^31 cap).
    let s = common::bvh_bomb();
    match bvh::parse_with("bomb", &s, &bvh::BvhOptions::default()) {
        Err(e @ FormatError::Unsupported { .. }) => {
            assert!(e.to_string().contains("too large"), "{e}");
        }
        other => panic!(
            "expected a refusal, got {:?}",
            other.map(|(t, _)| t.frames())
        ),
    }
}
