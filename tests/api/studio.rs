//! Uploads from other studios' rigs and marker sets: a canonical model takes CMU BVH, CMU
//! ASF/AMC and Bandai BVH; a Plug-in Gait model takes Plug-in Gait C3D; the wrong rig, an
//! undecidable unit and a bad profile name are 422s that say why.

use crate::api::helpers::*;
use mocapdb::import::{self, ImportOptions};
use mocapdb::model::{self, Model, NoProgress, TrainConfig, TrainingSet};
use std::sync::{Arc, OnceLock};

fn train(takes: &[mocapdb::take::Take]) -> Arc<Model> {
    let labels = model::default_marker_set(takes);
    let set = TrainingSet::build(takes, &labels).unwrap();
    Arc::new(
        model::train(&set, &TrainConfig::default(), &NoProgress)
            .unwrap()
            .0,
    )
}

/// A canonical model trained on the bundled CMU BVH takes.
pub fn canonical_model() -> Arc<Model> {
    static M: OnceLock<Arc<Model>> = OnceLock::new();
    M.get_or_init(|| {
        let takes: Vec<_> = ["bvh/07_01.bvh", "bvh/02_03.bvh", "bvh/35_17.bvh"]
            .iter()
            .map(|f| {
                import::load(&sample(f), &ImportOptions::default())
                    .unwrap()
                    .take
            })
            .collect();
        train(&takes)
    })
    .clone()
}

/// The service over [`canonical_model`].
pub async fn canonical_app() -> (Arc<Model>, TestApp) {
    let m = canonical_model();
    let app = spawn_app(Options {
        model: Some(m.clone()),
        ..Default::default()
    })
    .await;
    (m, app)
}

pub(crate) async fn post_bytes(
    app: &TestApp,
    path: &str,
    bytes: Vec<u8>,
) -> (u16, serde_json::Value) {
    let r = app
        .client
        .post(app.url(path))
        .body(bytes)
        .send()
        .await
        .unwrap();
    let s = r.status().as_u16();
    (s, r.json().await.unwrap())
}

/// Stored, described by `GET /v1/takes/{id}`, found by a search with its own frames, and
/// estimable from the model's principal and root markers.
async fn check_usable(app: &TestApp, m: &Model, v: &serde_json::Value) {
    let id = v["id"].as_u64().unwrap();
    let (s, t) = app.get_json(&format!("/v1/takes/{id}")).await;
    assert_eq!(s, 200, "{t}");
    assert_eq!(t["import"], v["import"], "{t}");
    let frames = t["frames"].as_u64().unwrap();
    let (s, r) = app
        .post_json(
            "/v1/search",
            &serde_json::json!({"take": id, "from": 0, "to": frames.min(90)}),
        )
        .await;
    assert_eq!(s, 200, "{r}");
    assert_eq!(r["hits"][0]["take"].as_u64(), Some(id), "{r}");
    let (s, f) = app
        .get_json(&format!("/v1/takes/{id}/frames?from=0&to=5"))
        .await;
    assert_eq!(s, 200, "{f}");
    assert_eq!(f["labels"].as_array().unwrap().len(), m.labels.len());
    // The principal and root markers of those frames, estimated back to the full pose.
    let keep: Vec<usize> = m
        .principal_markers
        .iter()
        .chain(m.root.points().iter())
        .copied()
        .collect();
    let labels: Vec<String> = keep.iter().map(|&i| m.labels[i].clone()).collect();
    let rows: Vec<Vec<f64>> = f["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|row| {
            keep.iter()
                .flat_map(|&i| (0..3).map(move |a| row[3 * i + a].as_f64().unwrap()))
                .collect()
        })
        .collect();
    let (s, e) = app
        .post_json(
            "/v1/estimate",
            &serde_json::json!({"labels": labels, "fps": f["fps"], "frames": rows}),
        )
        .await;
    assert_eq!(s, 200, "{e}");
    assert_eq!(e["undecided_frames"].as_array().unwrap().len(), 0, "{e}");
}

#[tokio::test]
async fn a_canonical_model_stores_cmu_bvh_amc_and_bandai_uploads() {
    let (m, app) = canonical_app().await;
    let (s, v) = app.post_file("/v1/takes?name=walk", "bvh/07_02.bvh").await;
    assert_eq!(s, 201, "{v}");
    assert_eq!(v["import"]["profile"], "cmu-bvh");
    assert_eq!(v["import"]["unit"]["unit"], "cmu");
    assert_eq!(v["import"]["unit"]["decided_by"], "skeleton");
    check_usable(&app, &m, &v).await;

    let (s, v) = app.post_asf_amc("/v1/takes?name=amc").await;
    assert_eq!(s, 201, "{v}");
    assert_eq!(v["import"]["profile"], "cmu-asf");
    assert_eq!(v["import"]["format"], "amc");
    check_usable(&app, &m, &v).await;

    if let Some(dir) = crate::api::common::shared("bandai/set2-normal") {
        let bytes = std::fs::read(dir.join("dataset-2_walk_normal_001.bvh")).unwrap();
        let (s, v) = post_bytes(&app, "/v1/takes?name=bandai-walk&format=bvh", bytes).await;
        assert_eq!(s, 201, "{v}");
        assert_eq!(v["import"]["profile"], "bandai");
        assert_eq!(v["import"]["unit"]["unit"], "cm");
        let h = v["import"]["unit"]["height_m"].as_f64().unwrap();
        assert!((1.0..=2.3).contains(&h), "{v}");
        check_usable(&app, &m, &v).await;
    }
}

/// Hips with two 8-unit legs of 4 + 4: no unit makes that a human (8 cm, 4.5 mm...).
const TINY: &str = "HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT LeftUpLeg
  {
    OFFSET 0.01 -0.005 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT LeftLeg
    {
      OFFSET 0 -0.04 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT LeftFoot
      {
        OFFSET 0 -0.04 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {
          OFFSET 0 0 0.01
        }
      }
    }
  }
  JOINT RightUpLeg
  {
    OFFSET -0.01 -0.005 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT RightLeg
    {
      OFFSET 0 -0.04 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT RightFoot
      {
        OFFSET 0 -0.04 0
        CHANNELS 3 Zrotation Xrotation Yrotation
        End Site
        {
          OFFSET 0 0 0.01
        }
      }
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.0333333
0 0.09 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0
";

#[tokio::test]
async fn the_wrong_rig_a_unit_that_cannot_be_decided_and_bad_parameters_are_422s() {
    let (_, app) = canonical_app().await;
    // The same BVH under its own joint names: not the model's joints, named.
    let (s, v) = app
        .post_file("/v1/takes?profile=raw", "bvh/07_02.bvh")
        .await;
    assert_eq!((s, code(&v)), (422, "unknown_body"), "{v}");
    let msg = v["error"]["message"].as_str().unwrap();
    assert!(msg.contains("pelvis") && msg.contains("left_knee"), "{msg}");
    // A rig profile that does not fit the file.
    let (s, v) = app
        .post_file("/v1/takes?profile=bandai", "bvh/07_02.bvh")
        .await;
    assert_eq!((s, code(&v)), (422, "profile_mismatch"), "{v}");
    // A skeleton no unit makes human: says so and names the parameter.
    let (s, v) = post_bytes(&app, "/v1/takes?format=bvh", TINY.as_bytes().to_vec()).await;
    assert_eq!((s, code(&v)), (422, "undecided_unit"), "{v}");
    assert!(
        v["error"]["message"].as_str().unwrap().contains("unit="),
        "{v}"
    );
    // Bad parameters, and no profile file read off the server's disk.
    for q in [
        "unit=furlong",
        "profile=nonesuch",
        "profile=/etc/passwd",
        "profile=../x.toml",
    ] {
        let (s, v) = app
            .post_file(&format!("/v1/takes?{q}"), "bvh/07_02.bvh")
            .await;
        assert_eq!((s, code(&v)), (422, "invalid_parameter"), "{q}: {v}");
    }
    // An explicit unit is taken (and recorded).
    let (s, v) = app.post_file("/v1/import?unit=cmu", "bvh/07_02.bvh").await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["import"]["unit"]["decided_by"], "explicit");
}

#[tokio::test]
async fn a_unit_that_makes_the_performer_no_human_is_a_422_unless_forced() {
    let (_, app) = canonical_app().await;
    // The bundled BVH is in CMU units (a 1.67 m performer); as inches it is 0.75 m, as metres
    // 29.5 m: each refused, naming the height, the unit that fits, and the way to force it.
    for (unit, height) in [("inch", "0.75 m tall"), ("m", "29.50 m tall")] {
        let (s, v) = app
            .post_file(&format!("/v1/takes?name=walk&unit={unit}"), "bvh/07_02.bvh")
            .await;
        assert_eq!((s, code(&v)), (422, "implausible_unit"), "{v}");
        let msg = v["error"]["message"].as_str().unwrap();
        for word in [height, "in cmu", "1.67 m", "unit=cmu", "unit_force=true"] {
            assert!(msg.contains(word), "{word}: {msg}");
        }
        // The files endpoints read a unit the same way.
        let (s, v) = app
            .post_file(&format!("/v1/import?unit={unit}"), "bvh/07_02.bvh")
            .await;
        assert_eq!((s, code(&v)), (422, "implausible_unit"), "{v}");
    }
    // Nothing was stored.
    let (s, v) = app.get_json("/v1/takes").await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["takes"].as_array().unwrap().len(), 0, "{v}");
    // The unit that fits is taken, its height recorded; a forced one is taken as given.
    let (s, v) = app
        .post_file("/v1/takes?name=walk&unit=cmu", "bvh/07_02.bvh")
        .await;
    assert_eq!(s, 201, "{v}");
    let h = v["import"]["unit"]["height_m"].as_f64().unwrap();
    assert!((h - 1.67).abs() < 0.01, "{v}");
    let (s, v) = app
        .post_file(
            "/v1/takes?name=small&unit=inch&unit_force=true",
            "bvh/07_02.bvh",
        )
        .await;
    assert_eq!(s, 201, "{v}");
    assert_eq!(v["import"]["unit"]["unit"], "inch");
    assert_eq!(v["import"]["unit"]["decided_by"], "explicit");
    let reason = v["import"]["unit"]["reason"].as_str().unwrap();
    assert!(
        reason.contains("0.75 m") && reason.contains("forced"),
        "{v}"
    );
    // Its exact frames are read back from the original with the unit recorded: not refused.
    let id = v["id"].as_u64().unwrap();
    let (s, f) = app
        .get_json(&format!("/v1/takes/{id}/frames?exact=true&from=0&to=2"))
        .await;
    assert_eq!(s, 200, "{f}");
}

#[tokio::test]
async fn a_plug_in_gait_model_stores_plug_in_gait_uploads() {
    let Some(dir) = crate::api::common::shared("c3d-samples/sample_03") else {
        return;
    };
    let opts = ImportOptions::default();
    let takes: Vec<_> = ["gait-pig.c3d", "gait-raw.c3d"]
        .iter()
        .map(|f| import::load(&dir.join(f), &opts).unwrap().take)
        .collect();
    let m = train(&takes);
    assert_eq!(m.profile.name, "plug-in-gait");
    let app = spawn_app(Options {
        model: Some(m.clone()),
        ..Default::default()
    })
    .await;
    let bytes = std::fs::read(dir.join("gait-pig-nz.c3d")).unwrap();
    let (s, v) = post_bytes(&app, "/v1/takes?name=pig&format=c3d", bytes).await;
    assert_eq!(s, 201, "{v}");
    assert_eq!(v["import"]["profile"], "plug-in-gait");
    check_usable(&app, &m, &v).await;
    let (s, v) = app.get_json("/v1/model").await;
    assert_eq!(s, 200);
    assert_eq!(v["profile"]["name"], "plug-in-gait");
    assert_eq!(v["profile"]["kind"], "markers");
    // A CMU C3D is not the Plug-in Gait body: the body it reads as and the markers the
    // service's body lacks are named.
    let (s, v) = app.post_file("/v1/takes?format=c3d", "c3d/07_12.c3d").await;
    assert_eq!((s, code(&v)), (422, "unknown_body"), "{v}");
    assert!(
        v["error"]["message"].as_str().unwrap().contains("cmu-41"),
        "{v}"
    );
    assert!(
        v["error"]["message"].as_str().unwrap().contains("LASI"),
        "{v}"
    );
}
