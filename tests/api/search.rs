//! `POST /v1/search` refined (issue 12): DTW re-ranking, alignment, edit scripts, the options
//! (`exclude_self`, `takes`, `refine`) and their bounds.

use crate::api::helpers::*;
use mocapdb::augment;
use mocapdb::formats;

async fn two_takes(app: &TestApp) -> (u64, u64) {
    let (s, walk) = app
        .post_file("/v1/takes?name=walk&format=c3d", "c3d/07_12.c3d")
        .await;
    assert_eq!(s, 201, "{walk}");
    let (s, punch) = app
        .post_file("/v1/takes?name=punch&format=c3d", "c3d/02_05.c3d")
        .await;
    assert_eq!(s, 201, "{punch}");
    (walk["id"].as_u64().unwrap(), punch["id"].as_u64().unwrap())
}

#[tokio::test]
async fn refined_search_aligns_a_slowed_window_and_explains_it() {
    let app = spawn_app(Options::default()).await;
    let (walk, _) = two_takes(&app).await;
    let m = model();
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let window = mocapdb::take::Take {
        name: "w".into(),
        ..take.slice(40..220)
    };
    // Played 0.8x as fast: the stored frames last 0.8 of the query's time.
    let slow = augment::time_scale(&window, 0.8);
    let body = frames_body(&slow, &m.labels, 0..slow.frames());
    let (s, v) = app
        .post_json("/v1/search", &serde_json::json!({"frames": body, "k": 2}))
        .await;
    assert_eq!(s, 200, "{v}");
    let hit = &v["hits"][0];
    assert_eq!(hit["take"].as_u64(), Some(walk), "{v}");
    assert!(hit["dtw_cost"].as_f64().is_some(), "{hit}");
    assert!(
        hit["edits"].as_str().is_some_and(|e| !e.is_empty()),
        "{hit}"
    );
    let (from, to) = (hit["from"].as_u64().unwrap(), hit["to"].as_u64().unwrap());
    assert!(from < 70 && to > 190, "{hit}");
    let a = &hit["alignment"];
    let ratio = a["speed_ratio"].as_f64().unwrap();
    assert!((0.65..0.95).contains(&ratio), "{a}");
    let path = a["path"].as_array().unwrap();
    assert!(path.len() >= 2 && path.len() <= 65, "{}", path.len());
    // The path is monotone in both frames.
    for w in path.windows(2) {
        assert!(w[0][0].as_u64() <= w[1][0].as_u64() && w[0][1].as_u64() <= w[1][1].as_u64());
    }
    assert!(!a["segments"].as_array().unwrap().is_empty());
    assert!(v["refine"]["candidates"].as_u64().unwrap() >= 1, "{v}");

    // Unrefined: the index's ranking, no DTW fields.
    let body = frames_body(&slow, &m.labels, 0..slow.frames());
    let (s, v) = app
        .post_json(
            "/v1/search",
            &serde_json::json!({"frames": body, "k": 2, "refine": false}),
        )
        .await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["hits"][0]["take"].as_u64(), Some(walk), "{v}");
    assert!(v["hits"][0].get("dtw_cost").is_none(), "{v}");
    assert!(v.get("refine").is_none(), "{v}");
}

#[tokio::test]
async fn search_options_exclude_self_and_restrict_to_takes() {
    let app = spawn_app(Options::default()).await;
    let (walk, punch) = two_takes(&app).await;
    let q = serde_json::json!({"take": walk, "from": 20, "to": 200, "k": 5});
    let (s, v) = app.post_json("/v1/search", &q).await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["hits"][0]["take"].as_u64(), Some(walk), "{v}");
    assert!(v["hits"][0]["dtw_cost"].as_f64().unwrap() < 1.0, "{v}");
    let mut ex = q.clone();
    ex["exclude_self"] = true.into();
    let (s, v) = app.post_json("/v1/search", &ex).await;
    assert_eq!(s, 200, "{v}");
    let hits = v["hits"].as_array().unwrap();
    assert!(!hits.is_empty(), "{v}");
    assert!(hits.iter().all(|h| h["take"].as_u64() != Some(walk)), "{v}");
    let mut only = q.clone();
    only["takes"] = serde_json::json!([punch]);
    let (s, v) = app.post_json("/v1/search", &only).await;
    assert_eq!(s, 200, "{v}");
    let hits = v["hits"].as_array().unwrap();
    assert!(!hits.is_empty(), "{v}");
    assert!(
        hits.iter().all(|h| h["take"].as_u64() == Some(punch)),
        "{v}"
    );
}

#[tokio::test]
async fn search_bounds_are_enforced() {
    let app = spawn_app(Options::default()).await;
    let (walk, _) = two_takes(&app).await;
    for (extra, want) in [
        (serde_json::json!({"candidates": 0}), "invalid_parameter"),
        (serde_json::json!({"candidates": 1001}), "invalid_parameter"),
        (serde_json::json!({"budget_ms": 0}), "invalid_parameter"),
        (serde_json::json!({"budget_ms": 1e9}), "invalid_parameter"),
        (
            serde_json::json!({"refine": false, "candidates": 10}),
            "invalid_parameter",
        ),
    ] {
        let mut b = serde_json::json!({"take": walk});
        for (k, v) in extra.as_object().unwrap() {
            b[k] = v.clone();
        }
        let (s, v) = app.post_json("/v1/search", &b).await;
        assert_eq!(s, 422, "{b} {v}");
        assert_eq!(code(&v), want, "{v}");
    }
    // exclude_self needs a stored take as the query.
    let m = model();
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let body = frames_body(&take, &m.labels, 0..100);
    let (s, v) = app
        .post_json(
            "/v1/search",
            &serde_json::json!({"frames": body, "exclude_self": true}),
        )
        .await;
    assert_eq!(s, 422, "{v}");
    let many: Vec<u32> = (0..10_001).collect();
    let (s, v) = app
        .post_json(
            "/v1/search",
            &serde_json::json!({"take": walk, "takes": many}),
        )
        .await;
    assert_eq!(s, 422, "{v}");
}

/// Issue 28: left and right stay distinct unless the query asks for its mirror image
/// (`mirror: true`), which finds a mirrored window's source at the cost of the source itself and
/// marks the hit `mirrored`; `parts` compares the named parts alone and each hit reports their
/// costs; an unknown part is a 422 that lists the body's parts.
#[tokio::test]
async fn mirror_and_parts_of_the_body() {
    let app = spawn_app(Options::default()).await;
    let (_, punch) = two_takes(&app).await;
    let m = model();
    let take = formats::load(&sample("c3d/02_05.c3d")).unwrap();
    let window = take.select(&m.labels).unwrap().slice(296..600);
    let mirrored = augment::mirror_with(&window, &m.profile.pairs);
    let body = frames_body(&mirrored, &m.labels, 0..mirrored.frames());
    let search = |extra: serde_json::Value| {
        let mut b = serde_json::json!({"frames": body.clone(), "k": 1, "takes": [punch]});
        for (k, v) in extra.as_object().unwrap() {
            b[k] = v.clone();
        }
        b
    };
    let (s, plain) = app
        .post_json("/v1/search", &search(serde_json::json!({})))
        .await;
    assert_eq!(s, 200, "{plain}");
    let (s, mir) = app
        .post_json("/v1/search", &search(serde_json::json!({"mirror": true})))
        .await;
    assert_eq!(s, 200, "{mir}");
    let (p, h) = (&plain["hits"][0], &mir["hits"][0]);
    assert_eq!(h["take"].as_u64(), Some(punch), "{mir}");
    assert_eq!(h["mirrored"].as_bool(), Some(true), "{mir}");
    assert!(p.get("mirrored").is_none(), "{plain}");
    let (cp, cm) = (
        p["dtw_cost"].as_f64().unwrap(),
        h["dtw_cost"].as_f64().unwrap(),
    );
    // The mirror of the mirror is the source's own frames; the punch itself is one-sided
    // (measured: plain 1105, mirrored 61 mm a row).
    assert!(cm < 0.2 * cp, "plain {cp}, mirrored {cm}");

    let (s, arms) = app
        .post_json(
            "/v1/search",
            &search(serde_json::json!({"parts": ["left_arm", "right_arm"], "mirror": true})),
        )
        .await;
    assert_eq!(s, 200, "{arms}");
    let parts = arms["hits"][0]["parts"].as_array().unwrap();
    let names: Vec<&str> = parts.iter().filter_map(|p| p["part"].as_str()).collect();
    assert_eq!(names.len(), 2, "{arms}");
    assert!(
        names.contains(&"left_arm") && names.contains(&"right_arm"),
        "{arms}"
    );
    assert!(
        parts.iter().all(|p| p["cost"].as_f64().unwrap() < 0.2 * cp),
        "{arms}"
    );

    let (s, v) = app
        .post_json(
            "/v1/search",
            &search(serde_json::json!({"parts": ["tail"]})),
        )
        .await;
    assert_eq!(s, 422, "{v}");
    assert_eq!(code(&v), "unknown_part", "{v}");
    let msg = v["error"]["message"].as_str().unwrap();
    assert!(msg.contains("tail") && msg.contains("arms"), "{msg}");
    let (s, v) = app
        .post_json(
            "/v1/search",
            &search(serde_json::json!({"parts": ["arms"], "refine": false})),
        )
        .await;
    assert_eq!(s, 422, "{v}");
    let nine = vec!["arms"; 9];
    let (s, v) = app
        .post_json("/v1/search", &search(serde_json::json!({"parts": nine})))
        .await;
    assert_eq!(s, 422, "{v}");
}
