//! Model generations over HTTP: `POST /v1/model/retrain`, `/v1/model/rollback`, `GET /v1/jobs/{id}`.

use crate::api::helpers::*;
use std::time::{Duration, Instant};

/// Polls a job until it is no longer running (2 minutes at most).
pub(crate) async fn wait(app: &TestApp, job: &serde_json::Value) -> serde_json::Value {
    let id = job["id"].as_u64().expect("a job id");
    let start = Instant::now();
    loop {
        let (s, v) = app.get_json(&format!("/v1/jobs/{id}")).await;
        assert_eq!(s, 200, "{v}");
        if v["state"] != "running" {
            return v;
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "job still running: {v}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn upload(app: &TestApp, file: &str, name: &str) -> u64 {
    let (s, v) = app
        .post_file(&format!("/v1/takes?name={name}&format=c3d"), file)
        .await;
    assert_eq!(s, 201, "{v}");
    v["id"].as_u64().unwrap()
}

#[tokio::test]
async fn a_retrain_switches_the_served_generation_and_a_rollback_switches_back() {
    // Without originals: the retrain re-encodes from the decoded frames (checked below).
    let app = spawn_app(Options {
        keep_originals: false,
        ..Default::default()
    })
    .await;
    // Bad input first: an empty store, nothing to roll back to, out-of-range and unknown
    // parameters, a job that does not exist.
    let (s, v) = app
        .post_json("/v1/model/retrain", &serde_json::json!({}))
        .await;
    assert_eq!((s, code(&v)), (409, "empty_store"), "{v}");
    let (s, v) = app
        .post_json("/v1/model/rollback", &serde_json::json!({}))
        .await;
    assert_eq!((s, code(&v)), (409, "no_previous_generation"), "{v}");
    let walk = upload(&app, "c3d/07_12.c3d", "walk").await;
    let punch = upload(&app, "c3d/02_05.c3d", "punch").await;
    for bad in [
        serde_json::json!({"tolerance_mm": -1}),
        serde_json::json!({"dim": 0}),
        serde_json::json!({"sample_takes": 0}),
        serde_json::json!({"min_leaf_frames": 1}),
    ] {
        let (s, v) = app.post_json("/v1/model/retrain", &bad).await;
        assert_eq!((s, code(&v)), (422, "invalid_parameter"), "{bad}: {v}");
    }
    let (s, v) = app
        .post_json("/v1/model/retrain", &serde_json::json!({"epochs": 3}))
        .await;
    assert_eq!(s, 400, "{v}");
    let (s, v) = app.get_json("/v1/jobs/999").await;
    assert_eq!(s, 404, "{v}");

    let (_, before) = app.get_json("/v1/model").await;
    assert_eq!(before["generation"], 1, "{before}");
    let (_, frames_before) = app.get_json(&format!("/v1/takes/{walk}/frames")).await;

    let (s, job) = app
        .post_json("/v1/model/retrain", &serde_json::json!({}))
        .await;
    assert_eq!(s, 202, "{job}");
    assert_eq!(job["kind"], "retrain");
    // The first answer's phase is one the spec allows.
    assert_eq!(job["phase"], "training", "{job}");
    crate::api::spec::check(
        &crate::api::spec::spec(),
        "/v1/model/retrain",
        "post",
        202,
        &job,
    );
    let done = wait(&app, &job).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    let r = &done["result"]["bodies"][0];
    assert_eq!(
        (r["old_generation"].as_u64(), r["new_generation"].as_u64()),
        (Some(1), Some(2)),
        "{r}"
    );
    assert_eq!(r["encoded"], 2, "{r}");
    assert_eq!(r["trained_on_takes"], 2, "{r}");
    assert_eq!(
        done["progress"]["done"], done["progress"]["total"],
        "{done}"
    );

    // The service answers from the new generation: its model, and every take in it.
    let (_, after) = app.get_json("/v1/model").await;
    assert_eq!(after["generation"], 2, "{after}");
    assert_eq!(after["previous_generation"], 1, "{after}");
    assert_eq!(after["fingerprint"], r["new_fingerprint"], "{after}");
    assert_ne!(after["fingerprint"], before["fingerprint"]);
    assert_eq!(after["leaves"], r["new_leaves"]);
    let live = app.index.get();
    assert_eq!(live.generation(), 2);
    let c = live.store().check().unwrap();
    assert!(c.incomplete_takes.is_empty(), "{c:?}");
    assert_eq!((c.orphan_keys, c.orphan_blobs), (0, 0), "{c:?}");
    drop(live);
    let (s, frames_after) = app.get_json(&format!("/v1/takes/{walk}/frames")).await;
    assert_eq!(s, 200);
    // Re-encoded from the decoded frames (these takes have no originals): each frame within
    // ε (RMS per marker) of what the old generation decoded.
    let (a, b) = (
        frames_after["frames"].as_array().unwrap(),
        frames_before["frames"].as_array().unwrap(),
    );
    assert_eq!(a.len(), b.len());
    let tol = model().params.tolerance_mm;
    for (fa, fb) in a.iter().zip(b) {
        let (fa, fb) = (fa.as_array().unwrap(), fb.as_array().unwrap());
        let (mut sum, mut n) = (0.0, 0);
        for (x, y) in fa.chunks(3).zip(fb.chunks(3)) {
            if let (Some(_), Some(_)) = (x[0].as_f64(), y[0].as_f64()) {
                sum += (0..3)
                    .map(|i| (x[i].as_f64().unwrap() - y[i].as_f64().unwrap()).powi(2))
                    .sum::<f64>();
                n += 1;
            }
        }
        let rms = (sum / n.max(1) as f64).sqrt();
        assert!(rms <= tol + 0.05, "frame RMS {rms} mm above {tol}");
    }
    let (s, v) = app
        .post_json(
            "/v1/search",
            &serde_json::json!({"take": walk, "from": 0, "to": 120, "k": 2}),
        )
        .await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["hits"][0]["take"].as_u64(), Some(walk), "{v}");
    // A take uploaded after the switch goes into generation 2 whole.
    let jump = upload(&app, "c3d/85_02.c3d", "jump").await;

    // Roll back: generation 1 is served again, with the take uploaded since carried into it.
    let (s, job) = app
        .post_json("/v1/model/rollback", &serde_json::json!({}))
        .await;
    assert_eq!(s, 202, "{job}");
    assert_eq!(job["phase"], "encoding", "{job}");
    crate::api::spec::check(
        &crate::api::spec::spec(),
        "/v1/model/rollback",
        "post",
        202,
        &job,
    );
    let done = wait(&app, &job).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    assert_eq!(done["result"]["bodies"][0]["new_generation"], 1, "{done}");
    assert_eq!(done["result"]["bodies"][0]["encoded"], 1, "{done}");
    let (_, back) = app.get_json("/v1/model").await;
    assert_eq!(back["generation"], 1);
    assert_eq!(back["fingerprint"], before["fingerprint"]);
    assert_eq!(back["previous_generation"], 2);
    let live = app.index.get();
    let c = live.store().check().unwrap();
    assert!(c.incomplete_takes.is_empty(), "{c:?}");
    for id in [walk, punch, jump] {
        assert!(live.frames_blob(id as u32).unwrap().is_some(), "take {id}");
    }
    drop(live);

    // A restart keeps the jobs: listed newest first, each as it ended. A job that was running
    // when the service stopped (its record as a killed service leaves it) is `interrupted`,
    // and a retrain simply starts again.
    let dir = app.stop().await;
    let store = mocapdb::store::Store::open(&dir.path().join("store"), false).unwrap();
    let cut = r#"{"id":7,"kind":"retrain","state":"running","phase":"training","progress":{"done":1,"total":3},"started_unix_s":1,"result":null,"error":null}"#;
    store.put_job(7, cut.as_bytes()).unwrap();
    drop(store);
    let app = spawn_app(Options {
        dir: Some(dir),
        ..Default::default()
    })
    .await;
    let (s, list) = app.get_json("/v1/jobs").await;
    assert_eq!(s, 200, "{list}");
    crate::api::spec::check(&crate::api::spec::spec(), "/v1/jobs", "get", 200, &list);
    let jobs = list["jobs"].as_array().unwrap();
    let kinds: Vec<(&str, &str)> = jobs
        .iter()
        .map(|j| (j["kind"].as_str().unwrap(), j["state"].as_str().unwrap()))
        .collect();
    assert_eq!(
        kinds,
        [
            ("retrain", "interrupted"),
            ("rollback", "succeeded"),
            ("retrain", "succeeded")
        ],
        "{list}"
    );
    assert_eq!(jobs[1], done, "the rollback as it ended");
    let (s, v) = app.get_json("/v1/jobs/7").await;
    assert_eq!(
        (s, v["error"]["code"].as_str()),
        (200, Some("interrupted")),
        "{v}"
    );
    crate::api::spec::check(&crate::api::spec::spec(), "/v1/jobs/{id}", "get", 200, &v);
    let (s, job) = app
        .post_json("/v1/model/retrain", &serde_json::json!({}))
        .await;
    assert_eq!((s, job["id"].as_u64()), (202, Some(8)), "{job}");
    assert_eq!(wait(&app, &job).await["state"], "succeeded");
}

#[tokio::test]
async fn takes_uploaded_while_a_retrain_runs_are_in_the_new_generation() {
    let app = spawn_app(Options::default()).await;
    upload(&app, "c3d/07_12.c3d", "walk").await;
    upload(&app, "c3d/02_05.c3d", "punch").await;
    let (s, job) = app
        .post_json("/v1/model/retrain", &serde_json::json!({}))
        .await;
    assert_eq!(s, 202, "{job}");
    // Uploads and reads go on during the job; whenever each lands, it is not lost.
    let mut ids = Vec::new();
    for i in 0..4 {
        ids.push(upload(&app, "c3d/85_02.c3d", &format!("during-{i}")).await);
        let (s, v) = app.get_json("/v1/model").await;
        assert_eq!(s, 200, "{v}");
    }
    let done = wait(&app, &job).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    // Whatever was not encoded in the job's passes was carried at the switch.
    assert_eq!(done["result"]["bodies"][0]["encoded"], 6, "{done}");
    let live = app.index.get();
    assert_eq!(live.generation(), 2);
    let c = live.store().check().unwrap();
    assert_eq!(c.takes, 6);
    assert!(c.incomplete_takes.is_empty(), "{c:?}");
    for id in ids {
        assert!(live.frames_blob(id as u32).unwrap().is_some(), "take {id}");
        let (s, v) = app.get_json(&format!("/v1/takes/{id}/frames")).await;
        assert_eq!(s, 200, "{v}");
    }
}

#[tokio::test]
async fn retrain_and_rollback_are_writes() {
    let app = spawn_app(Options {
        tokens: vec!["s3cret".into()],
        ..Default::default()
    })
    .await;
    for path in ["/v1/model/retrain", "/v1/model/rollback"] {
        let (s, v) = app.post_json(path, &serde_json::json!({})).await;
        assert_eq!(s, 401, "{path}: {v}");
    }
}

#[tokio::test]
async fn a_retrain_fits_calibrations_of_stored_takes_again_and_names_the_others() {
    let app = spawn_app(Options::default()).await;
    let walk = upload(&app, "c3d/07_12.c3d", "walk").await;
    upload(&app, "c3d/02_05.c3d", "punch").await;
    let (s, v) = app
        .post_json(
            "/v1/calibrations",
            &serde_json::json!({"name": "from-take", "take": walk, "from": 0, "to": 120}),
        )
        .await;
    assert_eq!(s, 201, "{v}");
    let take = mocapdb::formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let m = model();
    let mut body = serde_json::json!({"name": "from-frames"});
    body["frames"] = frames_body(&take, &m.labels, 0..120);
    let (s, v) = app.post_json("/v1/calibrations", &body).await;
    assert_eq!(s, 201, "{v}");

    let (s, job) = app
        .post_json("/v1/model/retrain", &serde_json::json!({}))
        .await;
    assert_eq!(s, 202, "{job}");
    let done = wait(&app, &job).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    let r = &done["result"]["bodies"][0];
    assert_eq!(
        r["calibrations_refit"],
        serde_json::json!(["from-take"]),
        "{r}"
    );
    assert_eq!(r["calibrations_left"][0][0], "from-frames", "{r}");
    assert!(
        r["calibrations_left"][0][1]
            .as_str()
            .unwrap()
            .contains("fit it again"),
        "{r}"
    );
    // The refit one estimates with the new model; the other says it belongs to the old one.
    let query = frames_body(&take, &given_labels(), 120..180);
    let (s, v) = app
        .post_json("/v1/estimate?calibration=from-take", &query)
        .await;
    assert_eq!(s, 200, "{v}");
    let (s, v) = app
        .post_json("/v1/estimate?calibration=from-frames", &query)
        .await;
    assert_eq!((s, code(&v)), (409, "calibration_model_mismatch"), "{v}");
}
