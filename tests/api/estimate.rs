use crate::helpers::*;
use mocapdb::formats;

#[tokio::test]
async fn health_model_and_metrics_answer() {
    let app = spawn_app(Options::default()).await;
    let (s, v) = app.get_json("/healthz").await;
    assert_eq!((s, v["status"].as_str()), (200, Some("alive")));
    let (s, v) = app.get_json("/v1/model").await;
    assert_eq!(s, 200);
    assert_eq!(v["markers"].as_array().unwrap().len(), 41);
    assert!(v["leaves"].as_u64().unwrap() > 1);
    let text = app
        .client
        .get(app.url("/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        text.contains(
            "mocapdb_http_requests_total{method=\"GET\",route=\"/v1/model\",status=\"200\"} 1"
        ),
        "{text}"
    );
}

#[tokio::test]
async fn estimate_from_principal_markers_recovers_an_unseen_walk() {
    let app = spawn_app(Options::default()).await;
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let given = given_labels();
    let (s, v) = app
        .post_json("/v1/estimate", &frames_body(&take, &given, 0..100))
        .await;
    assert_eq!(s, 200, "{v}");
    let m = model();
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 100);
    // Compare the estimated non-given markers with the measured ones.
    let (mut se, mut n) = (0.0, 0);
    for (f, fr) in frames.iter().enumerate() {
        assert_eq!(fr["method"], "principal_map");
        assert!(fr["leaf"].as_u64().is_some());
        let pose = fr["pose"].as_array().unwrap();
        for (p, label) in m.labels.iter().enumerate() {
            if given.contains(label) {
                continue;
            }
            let tp = take.point_index(label).unwrap();
            if take.is_missing(f, tp) {
                continue;
            }
            let truth = take.position(f, tp);
            for a in 0..3 {
                se += (pose[3 * p + a].as_f64().unwrap() - truth[a] as f64).powi(2) / 3.0;
            }
            n += 1;
        }
    }
    let rms = (se / n as f64).sqrt();
    // Trained on a walk, a punch and a jump: an unseen brisk walk is estimated within a few cm.
    assert!(rms < 80.0, "RMS {rms} mm");
}

#[tokio::test]
async fn frames_with_gaps_are_filled_by_the_subspace_fit() {
    let app = spawn_app(Options::default()).await;
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let m = model();
    // Everything but one principal marker and two others.
    let drop = [
        m.principal_labels()[0].clone(),
        "LKNE".to_string(),
        "RELB".to_string(),
    ];
    let labels: Vec<String> = m
        .labels
        .iter()
        .filter(|l| !drop.contains(l))
        .cloned()
        .collect();
    let (s, v) = app
        .post_json("/v1/estimate", &frames_body(&take, &labels, 10..20))
        .await;
    assert_eq!(s, 200, "{v}");
    let lkne = m.labels.iter().position(|l| l == "LKNE").unwrap();
    for (k, fr) in v["frames"].as_array().unwrap().iter().enumerate() {
        assert_eq!(fr["method"], "subspace_fit");
        let truth = take.position(10 + k, take.point_index("LKNE").unwrap());
        let err: f64 = (0..3)
            .map(|a| (fr["pose"][3 * lkne + a].as_f64().unwrap() - truth[a] as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(err < 150.0, "frame {k}: LKNE off by {err} mm");
    }
}

#[tokio::test]
async fn bad_estimate_requests_get_4xx_naming_the_problem() {
    let app = spawn_app(Options {
        body_limit_bytes: 4096,
        ..Default::default()
    })
    .await;
    let cases = [
        (
            serde_json::json!({"labels": ["XX"], "frames": [[1, 2, 3]]}),
            422,
            "unknown_markers",
            "XX",
        ),
        (
            serde_json::json!({"labels": ["C7"], "frames": []}),
            422,
            "empty_take",
            "no frames",
        ),
        (
            serde_json::json!({"labels": ["C7"], "frames": [[1, 2, 3]]}),
            422,
            "missing_markers",
            "LFWT",
        ),
        (
            serde_json::json!({"labels": ["LFWT", "RFWT", "LBWT", "RBWT"], "frames": [[1, 2, 3]]}),
            400,
            "bad_request",
            "frame 0 has 3 values",
        ),
        (
            serde_json::json!({"labels": ["LFWT", "RFWT", "LBWT", "RBWT"], "frames": [[1e300, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]]}),
            422,
            "invalid_value",
            "LFWT",
        ),
        (
            serde_json::json!({"labels": ["C7", "C7"], "frames": [[1, 2, 3, 4, 5, 6]]}),
            422,
            "duplicate_marker",
            "C7",
        ),
        (
            serde_json::json!({"frames": [[1, 2, 3]]}),
            422,
            "invalid_json",
            "labels",
        ),
    ];
    for (body, status, want, mention) in cases {
        let (s, v) = app.post_json("/v1/estimate", &body).await;
        assert_eq!(s, status, "{body} -> {v}");
        assert_eq!(code(&v), want, "{body} -> {v}");
        let msg = v["error"]["message"].as_str().unwrap();
        assert!(msg.contains(mention), "{body} -> {msg}");
    }
    // Not JSON, the wrong content type, and a body over the limit.
    let r = app
        .client
        .post(app.url("/v1/estimate"))
        .header("content-type", "application/json")
        .body("{nope")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 400);
    let r = app
        .client
        .post(app.url("/v1/estimate"))
        .body("labels=C7")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 415);
    let big = serde_json::json!({"labels": ["C7"], "frames": vec![vec![1.0f32; 3]; 2000]});
    let r = app
        .client
        .post(app.url("/v1/estimate"))
        .json(&big)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 413);
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!(code(&v), "body_too_large");
    let (s, v) = app.get_json("/v1/nothing-here").await;
    assert_eq!((s, code(&v)), (404, "not_found"));
}
