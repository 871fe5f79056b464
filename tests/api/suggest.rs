//! Tags suggested for a take from its nearest tagged takes (issue 28):
//! `GET /v1/takes/{id}/suggestions` and `?suggest=true` on an upload.

use crate::api::helpers::{code, spawn_app, Options, TestApp};

async fn upload(app: &TestApp, name: &str, file: &str, tags: &str) -> u64 {
    let (s, v) = app
        .post_file(
            &format!("/v1/takes?name={name}&format=c3d&tags={tags}"),
            file,
        )
        .await;
    assert_eq!(s, 201, "{v}");
    v["id"].as_u64().unwrap()
}

#[tokio::test]
async fn an_uploaded_walk_is_suggested_walk_by_its_nearest_tagged_takes_and_nothing_is_applied() {
    let app = spawn_app(Options::default()).await;
    // Nothing tagged yet: no neighbour, no suggestion, not an error.
    let lone = upload(&app, "lone", "c3d/02_01.c3d", "").await;
    let (s, v) = app.get_json(&format!("/v1/takes/{lone}/suggestions")).await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["tagged_takes"], 0, "{v}");
    assert_eq!(v["suggestions"].as_array().unwrap().len(), 0, "{v}");

    let walks = [
        upload(&app, "walk-a", "c3d/02_01.c3d", "walk,subject02").await,
        upload(&app, "walk-b", "c3d/07_01.c3d", "walk").await,
    ];
    let punch = upload(&app, "punch", "c3d/02_05.c3d", "punch,subject02").await;
    let jump = upload(&app, "jump", "c3d/85_02.c3d", "jump").await;

    let (s, v) = app
        .post_file(
            "/v1/takes?name=brisk&format=c3d&suggest=true",
            "c3d/07_12.c3d",
        )
        .await;
    assert_eq!(s, 201, "{v}");
    let brisk = v["id"].as_u64().unwrap();
    let sug = &v["suggestions"];
    // The query's own take and the untagged one are not neighbours.
    assert_eq!(sug["tagged_takes"], 4, "{v}");
    let first = &sug["suggestions"][0];
    assert_eq!(first["tag"], "walk", "{v}");
    let from: Vec<u64> = first["from"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_u64().unwrap())
        .collect();
    assert!(
        !from.is_empty() && from.iter().all(|t| walks.contains(t)),
        "{v}"
    );
    let c = first["confidence"].as_f64().unwrap();
    assert!(c > 0.0 && c <= 1.0, "{v}");
    let neighbours = sug["neighbours"].as_array().unwrap();
    assert!(neighbours.len() <= 4, "{v}");
    for n in neighbours {
        let t = n["take"].as_u64().unwrap();
        assert!(t != brisk && t != lone, "{v}");
        assert!(walks.contains(&t) || t == punch || t == jump, "{v}");
    }
    // Suggested, not applied.
    let (_, take) = app.get_json(&format!("/v1/takes/{brisk}")).await;
    assert_eq!(take["tags"], serde_json::json!([]), "{take}");

    // The endpoint answers the same for the stored take, k bounding the neighbours.
    let (s, v) = app
        .get_json(&format!("/v1/takes/{brisk}/suggestions?k=1"))
        .await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["take"], brisk);
    assert_eq!(v["body"], "cmu-41", "{v}");
    assert_eq!(v["neighbours"].as_array().unwrap().len(), 1, "{v}");
    assert_eq!(v["suggestions"][0]["tag"], "walk", "{v}");
    assert_eq!(v["suggestions"][0]["confidence"], 1.0, "{v}");

    // A take's own tags are not suggested to it.
    let (_, v) = app
        .get_json(&format!("/v1/takes/{}/suggestions", walks[0]))
        .await;
    let tags: Vec<&str> = v["suggestions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["tag"].as_str().unwrap())
        .collect();
    assert!(
        !tags.contains(&"walk") && !tags.contains(&"subject02"),
        "{v}"
    );
}

#[tokio::test]
async fn suggestions_refuse_bad_parameters_and_unknown_takes() {
    let app = spawn_app(Options::default()).await;
    let id = upload(&app, "walk", "c3d/07_12.c3d", "walk").await;
    for q in ["k=0", "k=51", "k=x", "other=1"] {
        let (s, v) = app
            .get_json(&format!("/v1/takes/{id}/suggestions?{q}"))
            .await;
        assert!(s == 400 || s == 422, "{q}: {s} {v}");
    }
    let (s, v) = app.get_json("/v1/takes/4242/suggestions").await;
    assert_eq!((s, code(&v)), (404, "not_found"), "{v}");
    let (s, v) = app.get_json("/v1/takes/x/suggestions").await;
    assert_eq!(s, 400, "{v}");
}
