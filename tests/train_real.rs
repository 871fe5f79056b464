//! Training on real CMU data: the bundled sample always, the shared data set when present.

use mocapdb::formats;
use mocapdb::model::{self, artifact, NoProgress, TrainConfig, TrainReport, TrainingSet};
use std::path::Path;
use std::process::Command;

mod common;
use common::{root, shared};

fn train_dir(dir: &Path) -> (model::Model, TrainReport) {
    let files = formats::collect_inputs(&[dir.to_path_buf()]).unwrap();
    let takes: Vec<_> = files.iter().map(|f| formats::load(f).unwrap()).collect();
    let labels = model::default_marker_set(&takes);
    let set = TrainingSet::build(&takes, &labels).unwrap();
    model::train(&set, &TrainConfig::default(), &NoProgress).unwrap()
}

#[test]
fn bundled_c3d_sample_trains_a_41_marker_model_with_a_few_principal_markers() {
    let (m, r) = train_dir(&root().join("data/sample/c3d"));
    assert_eq!(r.takes, 6);
    assert!(r.frames > 6000, "{}", r.frames);
    assert_eq!(r.markers.len(), 41);
    assert!(
        (4..=12).contains(&r.principal_markers.len()),
        "{:?}",
        r.principal_markers
    );
    assert!(r.leaves > 1 && r.depth >= 1);
    // The leaves fit their frames far better than the global principal-marker map does.
    assert!(r.train_rms_mm < r.principal.linear_rms_mm, "{r:?}");
    assert!(
        r.train_within_tolerance > 0.5,
        "{}",
        r.train_within_tolerance
    );
    let bytes = artifact::to_bytes(&m);
    assert_eq!(artifact::from_bytes(&bytes).unwrap(), m);
}

#[test]
fn train_command_prints_the_json_report_and_writes_a_loadable_model() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sample.model");
    let run = Command::new(env!("CARGO_BIN_EXE_mocapdb"))
        .args(["train", "--json", "--input"])
        .arg(root().join("data/sample/c3d"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    for key in [
        "frames",
        "takes",
        "markers",
        "principal_markers",
        "leaves",
        "depth",
        "tolerance_mm",
        "dim",
        "train_rms_mm",
        "train_estimate_rms_mm",
        "seconds",
    ] {
        assert!(!v[key].is_null(), "missing {key} in {v}");
    }
    assert_eq!(v["markers"].as_array().unwrap().len(), 41);
    assert!(artifact::load(&out).is_ok());
}

#[test]
fn train_command_names_a_bad_input_file() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("broken.c3d");
    std::fs::write(&bad, b"not a c3d file at all").unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_mocapdb"))
        .args(["train", "--input"])
        .arg(&bad)
        .arg("--out")
        .arg(dir.path().join("m"))
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("broken"), "{err}");
    assert!(!dir.path().join("m").exists());
}

#[test]
fn all_shared_cmu_c3d_takes_train_together() {
    let Some(dir) = shared("cmu/c3d") else { return };
    let (_, r) = train_dir(&dir);
    assert_eq!(r.takes, 8);
    assert!(r.frames > 11_000, "{}", r.frames);
    assert_eq!(r.markers.len(), 41);
    assert!(
        (4..=12).contains(&r.principal_markers.len()),
        "{:?}",
        r.principal_markers
    );
}

#[test]
fn shared_bvh_and_asf_amc_sets_train_on_their_31_joints() {
    for (sub, root_joint) in [("cmu/bvh", "Hips"), ("cmu/asfamc", "root")] {
        let Some(dir) = shared(sub) else { return };
        let (m, r) = train_dir(&dir);
        assert_eq!(r.markers.len(), 31, "{sub}");
        assert!(m.labels.iter().any(|l| l == root_joint));
        assert!(
            (4..=12).contains(&r.principal_markers.len()),
            "{sub}: {:?}",
            r.principal_markers
        );
        // Walks, runs and dances of a few subjects: leaves explain them within a few mm.
        assert!(r.train_rms_mm < 15.0, "{sub}: {}", r.train_rms_mm);
    }
}

#[test]
fn eval_holds_out_performers_and_calibrates_each_on_a_segment() {
    // The bundled BVH takes are of four CMU subjects (02, 07, 08, 35).
    let run = Command::new(env!("CARGO_BIN_EXE_mocapdb"))
        .args([
            "eval",
            "--holdout-by",
            "performer",
            "--calibrate-frames",
            "60",
            "--json",
            "--input",
        ])
        .arg(root().join("data/sample/bvh"))
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let performers = v["performers"].as_array().unwrap();
    let names: Vec<&str> = performers
        .iter()
        .map(|p| p["performer"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["02", "07", "08", "35"]);
    for p in performers {
        // Trained without the held-out performer's takes.
        assert_eq!(
            p["training_takes"].as_u64().unwrap() + p["takes"].as_u64().unwrap(),
            5
        );
        // Every CMU BVH bone is rigid; holding the estimates to the take's own lengths (the
        // default) beats each frame alone for each of these unseen performers.
        let e = &p["estimate"];
        assert_eq!(e["held_bones"], 18, "{p}");
        assert!(
            e["rms_mm"].as_f64().unwrap() < e["rms_without_bone_lengths_mm"].as_f64().unwrap(),
            "{p}"
        );
        let c = &p["calibrated"];
        assert_eq!(c["calibration_frames"], 60);
        for k in [
            "model_mm",
            "model_calibrated_mm",
            "model_offset_mm",
            "global_mm",
            "global_calibrated_mm",
        ] {
            assert!(c[k].as_f64().unwrap().is_finite(), "{k}: {p}");
        }
    }
    let all = &v["overall_calibrated"];
    assert!(all["frames"].as_u64().unwrap() > 500);
    // The segment's bone lengths improve on the affine correction alone.
    assert!(
        all["model_calibrated_mm"].as_f64().unwrap()
            < all["model_calibrated_without_bone_lengths_mm"]
                .as_f64()
                .unwrap(),
        "{all}"
    );
    // A take whose name says no performer is refused, naming the take and the option.
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        root().join("data/sample/bvh/07_01.bvh"),
        dir.path().join("walk.bvh"),
    )
    .unwrap();
    std::fs::copy(
        root().join("data/sample/bvh/08_01.bvh"),
        dir.path().join("08_01.bvh"),
    )
    .unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_mocapdb"))
        .args(["eval", "--holdout-by", "performer", "--input"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("walk") && err.contains("--group-by"), "{err}");
}
