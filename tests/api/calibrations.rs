//! `/v1/calibrations` and `POST /v1/estimate?calibration=`: a performer calibrated on a short
//! full-marker segment, then estimated from the principal markers alone.

use crate::api::helpers::*;
use mocapdb::formats;
use mocapdb::take::Take;

/// RMS (mm) over the markers not given and the frames of `range`, of an estimate response.
fn error_mm(v: &serde_json::Value, truth: &Take, range: std::ops::Range<usize>) -> f64 {
    let m = model();
    let given = given_labels();
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), range.len());
    let (mut se, mut n) = (0.0, 0usize);
    for (k, fr) in range.enumerate() {
        assert_eq!(frames[k]["method"], "principal_map", "frame {fr}");
        let pose = frames[k]["pose"].as_array().unwrap();
        for (p, label) in m.labels.iter().enumerate() {
            let tp = truth.point_index(label).unwrap();
            if given.contains(label) || truth.is_missing(fr, tp) {
                continue;
            }
            let t = truth.position(fr, tp);
            for c in 0..3 {
                let e = pose[3 * p + c].as_f64().unwrap() - t[c] as f64;
                se += e * e;
            }
            n += 1;
        }
    }
    (se / n as f64).sqrt()
}

#[tokio::test]
async fn a_calibrated_performer_is_estimated_closer_than_without() {
    let app = spawn_app(Options::default()).await;
    // 07_12 is a performer the model never saw: its first second calibrates, the rest is
    // estimated from the principal markers with and without the calibration.
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let m = model();
    let mut body = serde_json::json!({"name": "performer-07", "mehtod": "offset"});
    body["frames"] = frames_body(&take, &m.labels, 0..120);
    // Unknown fields are refused, not ignored.
    let (s, v) = app.post_json("/v1/calibrations", &body).await;
    assert!(s == 400 || s == 422, "{s} {v}");
    assert_eq!(code(&v), "invalid_json", "{v}");
    body.as_object_mut().unwrap().remove("mehtod");
    let r = app
        .client
        .post(app.url("/v1/calibrations"))
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    assert_eq!(
        r.headers()["location"].to_str().unwrap(),
        "/v1/calibrations/performer-07"
    );
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!(v["method"], "affine");
    assert_eq!(v["current_model"], true);
    assert_eq!(v["source"]["kind"], "frames");
    let fitted = v["frames"].as_u64().unwrap();
    assert!(fitted > 100 && fitted <= 120, "{v}");
    let (before, after) = (
        v["segment_rms_before_mm"].as_f64().unwrap(),
        v["segment_rms_after_mm"].as_f64().unwrap(),
    );
    assert!(after < before, "{v}");

    let rest = 120..take.frames();
    let query = frames_body(&take, &given_labels(), rest.clone());
    let (s, plain) = app.post_json("/v1/estimate", &query).await;
    assert_eq!(s, 200, "{plain}");
    let (s, calibrated) = app
        .post_json("/v1/estimate?calibration=performer-07", &query)
        .await;
    assert_eq!(s, 200, "{calibrated}");
    let (e_plain, e_cal) = (
        error_mm(&plain, &take, rest.clone()),
        error_mm(&calibrated, &take, rest.clone()),
    );
    assert!(
        e_cal < 0.9 * e_plain,
        "calibrated {e_cal:.1} mm against plain {e_plain:.1} mm"
    );
    // The calibration measured every rigid bone on its segment, and its estimates are held to
    // those lengths (the segment's truth), not to the request's own medians.
    assert_eq!(
        v["bones_measured"].as_u64(),
        Some(m.rigid.bones.len() as u64)
    );
    let given = given_labels();
    let length = |pose: &dyn Fn(usize) -> Option<[f64; 3]>, a: usize, b: usize| {
        let (pa, pb) = (pose(a)?, pose(b)?);
        Some((0..3).map(|k| (pa[k] - pb[k]).powi(2)).sum::<f64>().sqrt())
    };
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (mut close, mut free_bones) = (0, 0);
    for bone in &m.rigid.bones {
        let (a, b) = (bone.a as usize, bone.b as usize);
        if given.contains(&m.labels[a]) && given.contains(&m.labels[b]) {
            continue;
        }
        let truth: Vec<f64> = (0..120)
            .filter_map(|fr| {
                let at = |p: usize| {
                    let tp = take.point_index(&m.labels[p]).unwrap();
                    (!take.is_missing(fr, tp)).then(|| take.position(fr, tp).map(|v| v as f64))
                };
                length(&at, a, b)
            })
            .collect();
        let held: Vec<f64> = calibrated["frames"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|fr| {
                let pose = fr["pose"].as_array().unwrap();
                let at = |p: usize| Some([0, 1, 2].map(|k| pose[3 * p + k].as_f64().unwrap()));
                length(&at, a, b)
            })
            .collect();
        let want = truth.iter().sum::<f64>() / truth.len() as f64;
        free_bones += 1;
        if (median(held) - want).abs() < 3.0 {
            close += 1;
        }
    }
    assert!(
        free_bones > 0 && close * 10 >= free_bones * 8,
        "{close} of {free_bones} bones within 3 mm of the segment's lengths"
    );

    // The offset-only method is stored as asked.
    let mut body = serde_json::json!({"name": "performer-07.offset", "method": "offset"});
    body["frames"] = frames_body(&take, &m.labels, 0..120);
    let (s, v) = app.post_json("/v1/calibrations", &body).await;
    assert_eq!((s, v["method"].as_str()), (201, Some("offset")), "{v}");
    let (s, v) = app
        .post_json("/v1/estimate?calibration=performer-07.offset", &query)
        .await;
    assert_eq!(s, 200, "{v}");
    assert!(error_mm(&v, &take, rest) < e_plain);
}

#[tokio::test]
async fn calibrations_from_a_stored_take_are_listed_fetched_and_deleted() {
    let app = spawn_app(Options::default()).await;
    let (s, v) = app.post_file("/v1/takes?name=07_12", "c3d/07_12.c3d").await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_u64().unwrap();
    let (s, v) = app
        .post_json(
            "/v1/calibrations",
            &serde_json::json!({"name": "p07", "take": id, "from": 0, "to": 120}),
        )
        .await;
    assert_eq!(s, 201, "{v}");
    assert_eq!(v["source"]["kind"], "take");
    assert_eq!(v["source"]["take_name"], "07_12");
    assert_eq!(
        (v["source"]["from"].as_u64(), v["source"]["to"].as_u64()),
        (Some(0), Some(120))
    );

    let (s, v) = app.get_json("/v1/calibrations").await;
    assert_eq!(s, 200);
    let names: Vec<&str> = v["calibrations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["p07"]);
    assert_eq!(v["limit"], 1000);
    let (s, v) = app.get_json("/v1/calibrations/p07").await;
    assert_eq!((s, v["name"].as_str()), (200, Some("p07")), "{v}");

    // A name is taken until deleted.
    let (s, v) = app
        .post_json(
            "/v1/calibrations",
            &serde_json::json!({"name": "p07", "take": id}),
        )
        .await;
    assert_eq!((s, code(&v)), (409, "exists"), "{v}");
    let r = app
        .client
        .delete(app.url("/v1/calibrations/p07"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 204);
    let (s, v) = app.get_json("/v1/calibrations/p07").await;
    assert_eq!((s, code(&v)), (404, "not_found"));
    let r = app
        .client
        .delete(app.url("/v1/calibrations/p07"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 404);
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let (s, v) = app
        .post_json(
            "/v1/estimate?calibration=p07",
            &frames_body(&take, &given_labels(), 0..10),
        )
        .await;
    assert_eq!((s, code(&v)), (404, "not_found"), "{v}");

    // Survives a restart.
    let (s, _) = app
        .post_json(
            "/v1/calibrations",
            &serde_json::json!({"name": "kept", "take": id, "to": 60}),
        )
        .await;
    assert_eq!(s, 201);
    let dir = app.stop().await;
    let app = spawn_app(Options {
        dir: Some(dir),
        ..Default::default()
    })
    .await;
    let (s, v) = app.get_json("/v1/calibrations/kept").await;
    assert_eq!((s, v["source"]["to"].as_u64()), (200, Some(60)), "{v}");
}

#[tokio::test]
async fn bad_calibration_requests_are_clear_4xx() {
    let app = spawn_app(Options::default()).await;
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let m = model();
    let full = frames_body(&take, &m.labels, 0..60);
    let post = |body: serde_json::Value| {
        let app = &app;
        async move { app.post_json("/v1/calibrations", &body).await }
    };
    // A segment without the full marker set: nothing to fit on.
    let (s, v) = post(
        serde_json::json!({"name": "few", "frames": frames_body(&take, &given_labels(), 0..60)}),
    )
    .await;
    assert_eq!((s, code(&v)), (422, "missing_markers"), "{v}");
    // Labels the model does not know (another marker set or skeleton).
    let mut other = full.clone();
    other["labels"][0] = serde_json::json!("Hips");
    let (s, v) = post(serde_json::json!({"name": "other", "frames": other})).await;
    assert_eq!(s, 422, "{v}");
    // Names that could not be a path segment, or too long.
    for bad in ["", "a/b", "a b", "é", &"x".repeat(65)] {
        let (s, v) = post(serde_json::json!({"name": bad, "frames": full})).await;
        assert_eq!((s, code(&v)), (422, "invalid_name"), "{bad:?}: {v}");
    }
    // Neither or both sources; a range with frames; a bad method; bad ranges; no such take.
    let (s, v) = post(serde_json::json!({"name": "x"})).await;
    assert_eq!((s, code(&v)), (422, "invalid_parameter"), "{v}");
    let (s, v) = post(serde_json::json!({"name": "x", "take": 0, "frames": full})).await;
    assert_eq!((s, code(&v)), (422, "invalid_parameter"), "{v}");
    let (s, v) = post(serde_json::json!({"name": "x", "frames": full, "from": 3})).await;
    assert_eq!((s, code(&v)), (422, "invalid_parameter"), "{v}");
    let (s, v) = post(serde_json::json!({"name": "x", "frames": full, "method": "magic"})).await;
    assert_eq!((s, code(&v)), (422, "invalid_parameter"), "{v}");
    let (s, v) = post(serde_json::json!({"name": "x", "take": 999})).await;
    assert_eq!((s, code(&v)), (404, "not_found"), "{v}");
    let (s, v) = app.post_file("/v1/takes?name=07_12", "c3d/07_12.c3d").await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_u64().unwrap();
    for (from, to) in [(10, 10), (20, 10), (0, 100_000)] {
        let (s, v) =
            post(serde_json::json!({"name": "x", "take": id, "from": from, "to": to})).await;
        assert_eq!((s, code(&v)), (422, "invalid_range"), "{from}..{to}: {v}");
    }
    // An estimate with a bad calibration name, or an unknown query parameter.
    let query = frames_body(&take, &given_labels(), 0..10);
    let (s, v) = app
        .post_json("/v1/estimate?calibration=a%2Fb", &query)
        .await;
    assert_eq!((s, code(&v)), (422, "invalid_name"), "{v}");
    let (s, v) = app.post_json("/v1/estimate?calibrate=x", &query).await;
    assert_eq!((s, code(&v)), (422, "invalid_parameter"), "{v}");
}

#[tokio::test]
async fn a_calibration_of_another_model_is_refused_not_misapplied() {
    let app = spawn_app(Options::default()).await;
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let m = model();
    let mut body = serde_json::json!({"name": "p07"});
    body["frames"] = frames_body(&take, &m.labels, 0..120);
    let (s, v) = app.post_json("/v1/calibrations", &body).await;
    assert_eq!(s, 201, "{v}");
    // The same calibration as a store would hold it after the model changed (a retrain).
    let live = app.index.get();
    let store = live.store();
    let mut stored: mocapdb::calibration::Stored =
        serde_json::from_slice(&store.calibration("p07").unwrap().unwrap()).unwrap();
    stored.name = "p07-old-model".into();
    stored.model_fingerprint = "0123456789abcdef".into();
    assert!(store
        .insert_calibration(&stored.name, &serde_json::to_vec(&stored).unwrap())
        .unwrap());
    let (s, v) = app.get_json("/v1/calibrations/p07-old-model").await;
    assert_eq!((s, v["current_model"].as_bool()), (200, Some(false)), "{v}");
    let query = frames_body(&take, &given_labels(), 120..140);
    let (s, v) = app
        .post_json("/v1/estimate?calibration=p07-old-model", &query)
        .await;
    assert_eq!((s, code(&v)), (409, "calibration_model_mismatch"), "{v}");
    assert!(v["error"]["message"]
        .as_str()
        .unwrap()
        .contains("0123456789abcdef"));
}
