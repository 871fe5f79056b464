//! Known-answer tests of the model: planted subspaces, the fuzzy partition, the shrinkage,
//! determinism and the model file (PFA's known answer is beside its code, `src/model/pfa.rs`).

use mocapdb::model::tree::{fit, Fitted, LeafCause, NodeKind, TreeParams};
use mocapdb::model::Rows;
use mocapdb::model::{self, artifact, NoProgress, Shrinkage, TrainConfig, TrainingSet};
use mocapdb::take::Take;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `n` poses of `markers` markers from `subspaces` planted 2-dim affine subspaces far apart.
fn planted(n: usize, markers: usize, subspaces: usize, seed: u64) -> (Vec<f32>, Vec<usize>) {
    let f = markers * 3;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let spaces: Vec<(Vec<f32>, [Vec<f32>; 2])> = (0..subspaces)
        .map(|_| {
            let mean = (0..f).map(|_| rng.gen_range(-800.0..800.0)).collect();
            let a = (0..f).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let b = (0..f).map(|_| rng.gen_range(-1.0..1.0)).collect();
            (mean, [a, b])
        })
        .collect();
    let mut data = Vec::with_capacity(n * f);
    let mut truth = Vec::with_capacity(n);
    for i in 0..n {
        let k = i % subspaces;
        let (u, v) = (rng.gen_range(-60.0..60.0f32), rng.gen_range(-60.0..60.0f32));
        let (mean, [a, b]) = &spaces[k];
        data.extend((0..f).map(|c| mean[c] + u * a[c] + v * b[c]));
        truth.push(k);
    }
    (data, truth)
}

#[test]
fn planted_subspaces_give_pure_leaves_each_within_tolerance() {
    let markers = 8;
    let (data, truth) = planted(3000, markers, 3, 11);
    let rows = Rows::new(&data, markers * 3);
    let idx: Vec<u32> = (0..3000).collect();
    let pf: Vec<usize> = (0..9).collect();
    let params = TreeParams {
        tolerance_mm: 1.0,
        dim: 2,
        min_leaf_frames: 20,
        ..Default::default()
    };
    let Fitted { tree, .. } = fit(rows, &idx, &pf, &params, &|_| {});
    assert!(tree.leaves.len() >= 3, "{} leaves", tree.leaves.len());
    let mut owner = vec![usize::MAX; tree.leaves.len()];
    for (i, &t) in truth.iter().enumerate() {
        let pose = rows.row(i);
        let s: Vec<f32> = pf.iter().map(|&c| pose[c]).collect();
        let leaf = tree.classify(&s) as usize;
        assert!(
            owner[leaf] == usize::MAX || owner[leaf] == t,
            "leaf {leaf} mixes subspaces {} and {t}",
            owner[leaf]
        );
        owner[leaf] = t;
        let rms = (tree.reconstruction_error2(leaf as u32, pose) / markers as f64).sqrt();
        assert!(rms <= 1.0, "frame {i}: {rms} mm");
    }
}

/// Poses on a curve (one marker's x drives a bent second marker) plus one far outlier: 2-means
/// puts the outlier alone on one side, a split the tree refuses (a side under its minimum), so
/// only the median cut along the principal features can bring the curve within ε.
fn curve_with_outlier(n: usize) -> Vec<f32> {
    let mut data: Vec<f32> = (0..n)
        .flat_map(|i| {
            let x = i as f32 - n as f32 / 2.0;
            [x, 0.0, 0.0, 0.0, (x * 0.02).sin() * 200.0, 0.0]
        })
        .collect();
    data.extend([1e5, 0.0, 0.0, 0.0, 0.0, 0.0]);
    data
}

#[test]
fn a_node_2_means_cannot_split_is_cut_at_the_median_until_within_tolerance() {
    let n = 1000;
    let data = curve_with_outlier(n);
    let rows = Rows::new(&data, 6);
    let idx: Vec<u32> = (0..=n as u32).collect();
    let params = TreeParams {
        tolerance_mm: 2.0,
        dim: 1,
        min_leaf_frames: 10,
        ..Default::default()
    };
    let Fitted { tree, causes, .. } = fit(rows, &idx, &[0, 1, 2], &params, &|_| {});
    assert_eq!(causes.len(), tree.leaves.len());
    assert!(tree.leaves.len() > 4, "{} leaves", tree.leaves.len());
    for (leaf, cause) in tree.leaves.iter().zip(&causes) {
        match cause {
            LeafCause::WithinTolerance => assert!(leaf.max_error_mm <= 2.0, "{leaf:?}"),
            LeafCause::TooSmall => assert!(leaf.frames < 20, "{} frames", leaf.frames),
            other => panic!("leaf of {} frames stopped by {other:?}", leaf.frames),
        }
    }
    // Every frame but those of leaves too small to split is within ε of its leaf.
    let above = (0..=n)
        .filter(|&i| {
            let l = tree.classify(&rows.row(i)[..3]);
            tree.reconstruction_error2(l, rows.row(i)) > 2.0f64.powi(2) * 2.0
        })
        .count();
    assert!(above * 100 <= n, "{above} of {n} frames above ε");
}

#[test]
fn a_single_subspace_is_one_leaf_and_a_mixture_is_not() {
    let markers = 5;
    let (one, _) = planted(500, markers, 1, 3);
    let (three, _) = planted(500, markers, 3, 3);
    let idx: Vec<u32> = (0..500).collect();
    let pf: Vec<usize> = (0..6).collect();
    let params = TreeParams {
        tolerance_mm: 0.5,
        dim: 2,
        ..Default::default()
    };
    let Fitted { tree: t1, .. } = fit(Rows::new(&one, 15), &idx, &pf, &params, &|_| {});
    let Fitted { tree: t3, .. } = fit(Rows::new(&three, 15), &idx, &pf, &params, &|_| {});
    assert_eq!(t1.leaves.len(), 1);
    assert!(t3.leaves.len() > 1);
}

#[test]
fn fuzzy_partition_sends_boundary_frames_to_both_children() {
    // One marker moving along x over a continuous range: no gap, so frames sit at the boundary.
    let n = 2000;
    let data: Vec<f32> = (0..n)
        .flat_map(|i| {
            let x = i as f32 - 1000.0;
            [x, 0.5 * x, (x * 0.01).sin() * 300.0]
        })
        .collect();
    let rows = Rows::new(&data, 3);
    let idx: Vec<u32> = (0..n as u32).collect();
    let count_both = |margin: f64| {
        let params = TreeParams {
            tolerance_mm: 0.01,
            dim: 1,
            fuzzy_margin: margin,
            max_depth: 1,
            ..Default::default()
        };
        let Fitted { tree, .. } = fit(rows, &idx, &[0, 1, 2], &params, &|_| {});
        let NodeKind::Split(sp) = &tree.nodes[0].kind else {
            panic!("root was not split")
        };
        let children: u32 = sp
            .children
            .iter()
            .map(|&c| tree.nodes[c as usize].frames)
            .sum();
        let expected = (0..n)
            .filter(|&i| sp.side(rows.row(i)).abs() <= margin)
            .count() as u32;
        (children - n as u32, expected)
    };
    let (dup0, _) = count_both(0.0);
    assert_eq!(dup0, 0, "no margin, no duplicates");
    let (dup, expected) = count_both(0.2);
    assert!(dup > 50, "only {dup} boundary frames duplicated");
    assert_eq!(dup, expected);
}

/// A synthetic take with the CMU pelvis markers plus `extra` markers moving with a phase.
fn synthetic_take(name: &str, frames: usize, style: f32, seed: u64) -> Take {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut labels: Vec<String> = ["LFWT", "RFWT", "LBWT", "RBWT"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let extra = 8;
    labels.extend((0..extra).map(|i| format!("M{i}")));
    let mut positions_mm = Vec::new();
    for fr in 0..frames {
        let t = fr as f32 / 120.0;
        let heading = 0.3 * t;
        let (s, c) = heading.sin_cos();
        let root = [100.0 * t, 50.0, 950.0];
        let mut local: Vec<[f32; 3]> = vec![
            [-120.0, 80.0, 0.0],
            [120.0, 80.0, 0.0],
            [-100.0, -80.0, 0.0],
            [100.0, -80.0, 0.0],
        ];
        let phase = 6.0 * t * style;
        for i in 0..extra {
            let k = i as f32;
            local.push([
                200.0 * (k - 4.0) + 80.0 * (phase + k).sin(),
                60.0 * (phase * 0.5 + k).cos() * style,
                300.0 + 60.0 * k + 50.0 * (phase + 0.3 * k).sin() + rng.gen_range(-1.0..1.0),
            ]);
        }
        for p in local {
            positions_mm.extend_from_slice(&[
                c * p[0] - s * p[1] + root[0],
                s * p[0] + c * p[1] + root[1],
                p[2] + root[2],
            ]);
        }
    }
    Take {
        name: name.into(),
        fps: 120.0,
        missing: vec![false; frames * labels.len()],
        labels,
        positions_mm,
    }
}

fn small_config() -> TrainConfig {
    let mut cfg = TrainConfig::default();
    cfg.tree.tolerance_mm = 2.0;
    cfg.tree.dim = 3;
    cfg.tree.min_leaf_frames = 20;
    cfg
}

#[test]
fn training_is_deterministic_and_the_model_file_round_trips() {
    let takes: Vec<Take> = (0..4)
        .map(|i| synthetic_take(&format!("t{i}"), 600, 1.0 + 0.4 * i as f32, i))
        .collect();
    let labels = model::default_marker_set(&takes);
    let set = TrainingSet::build(&takes, &labels).unwrap();
    let (a, report) = model::train(&set, &small_config(), &NoProgress).unwrap();
    let (b, _) = model::train(&set, &small_config(), &NoProgress).unwrap();
    assert_eq!(artifact::to_bytes(&a), artifact::to_bytes(&b));
    assert_eq!(report.frames, 2400);
    assert_eq!(report.markers.len(), 12);
    assert!(!report.principal_markers.is_empty() && report.principal_markers.len() < 12);
    assert!(report.leaves >= 1 && report.train_rms_mm.is_finite());
    assert_eq!(report.cv.len(), model::TAU_GRID.len() + 1);

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.bin");
    artifact::save(&a, &path).unwrap();
    assert_eq!(artifact::load(&path).unwrap(), a);
}

#[test]
fn corrupt_truncated_and_newer_model_files_are_refused_with_reasons() {
    let takes = vec![
        synthetic_take("a", 300, 1.0, 1),
        synthetic_take("b", 300, 1.5, 2),
    ];
    let labels = model::default_marker_set(&takes);
    let set = TrainingSet::build(&takes, &labels).unwrap();
    let mut cfg = small_config();
    cfg.shrinkage = Shrinkage::Fixed(100.0);
    let (m, _) = model::train(&set, &cfg, &NoProgress).unwrap();
    let bytes = artifact::to_bytes(&m);
    let msg = |b: &[u8]| artifact::from_bytes(b).unwrap_err().to_string();
    assert!(msg(b"hello").contains("not a mocapdb model"));
    assert!(msg(&bytes[..bytes.len() - 10]).contains("truncated"));
    assert!(msg(&bytes[..15]).contains("truncated"));
    let mut flipped = bytes.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 0x40;
    assert!(msg(&flipped).contains("checksum"));
    let mut newer = bytes.clone();
    newer[8..12].copy_from_slice(&(artifact::FORMAT_VERSION + 1).to_le_bytes());
    assert!(msg(&newer).contains("newer"));
}

#[test]
fn a_take_lacking_model_markers_is_named_with_the_labels() {
    let a = synthetic_take("good", 100, 1.0, 1);
    let mut b = synthetic_take("bad_take", 100, 1.0, 2);
    b.labels[5] = "OTHER".into();
    let labels = model::default_marker_set(std::slice::from_ref(&a));
    let err = TrainingSet::build(&[a, b], &labels)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("bad_take") && err.contains("M1"), "{err}");
}

#[test]
fn frames_with_missing_markers_are_left_out_and_counted() {
    let mut t = synthetic_take("gappy", 200, 1.0, 1);
    let points = t.labels.len();
    for fr in [3usize, 50, 51] {
        t.missing[fr * points + 6] = true;
    }
    t.positions_mm[(70 * points + 7) * 3] = f32::NAN;
    let labels = model::default_marker_set(std::slice::from_ref(&t));
    let set = TrainingSet::build(&[t], &labels).unwrap();
    assert_eq!(set.frames(), 196);
    assert_eq!(set.takes[0].dropped_frames, 4);
}

#[test]
fn shrinkage_keeps_held_out_estimates_no_worse_than_the_global_map() {
    // Takes of different "styles": leaves fit one style; held out, the CV picks what generalises.
    let takes: Vec<Take> = (0..6)
        .map(|i| synthetic_take(&format!("s{i}"), 500, 0.6 + 0.5 * i as f32, 10 + i))
        .collect();
    let labels = model::default_marker_set(&takes);
    let set = TrainingSet::build(&takes, &labels).unwrap();
    let (m, report) = model::train(&set, &small_config(), &NoProgress).unwrap();
    let global = report.cv.iter().find(|p| p.tau.is_none()).unwrap().rms_mm;
    let best = report
        .cv
        .iter()
        .map(|p| p.rms_mm)
        .fold(f64::INFINITY, f64::min);
    assert!(best <= global);
    assert!(matches!(
        m.shrinkage,
        Shrinkage::Fixed(_) | Shrinkage::Global
    ));
}

#[test]
fn a_model_file_naming_a_marker_it_lacks_is_refused() {
    let takes: Vec<Take> = (0..2)
        .map(|i| synthetic_take(&format!("t{i}"), 300, 1.0 + 0.4 * i as f32, i))
        .collect();
    let labels = model::default_marker_set(&takes);
    let set = TrainingSet::build(&takes, &labels).unwrap();
    let (mut m, _) = model::train(&set, &small_config(), &NoProgress).unwrap();
    m.rigid.bones.push(model::rigid::Bone {
        a: 0,
        b: labels.len() as u32,
        mean_mm: 100.0,
        spread: 0.0,
    });
    let err = artifact::from_bytes(&artifact::to_bytes(&m)).unwrap_err();
    assert!(err.to_string().contains("rigid bone"), "{err}");
}

#[test]
fn a_calibration_stored_before_bone_lengths_still_reads() {
    // As a store kept it (JSON) before calibrations measured bone lengths: no `bone_lengths`.
    let json = r#"{"target":"model","method":"offset","frames":3,"mean_principal":[1.0],
        "offset":[0.5,0.5,0.5],"slope":[],"segment_rms_before_mm":2.0,"segment_rms_after_mm":1.0}"#;
    let c: mocapdb::calibration::Calibration = serde_json::from_str(json).unwrap();
    assert!(c.bone_lengths.is_empty());
    assert_eq!(c.offset, vec![0.5; 3]);
}
