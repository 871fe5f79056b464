//! `ETag` / `If-None-Match` against the real service: frames (every format and range), the
//! model, the viewer's page and files. A tag follows the answer's bytes; a matching
//! `If-None-Match` (also as a list, also weak) is 304 without a body; another tag is 200.

use crate::api::helpers::*;

async fn get_with(app: &TestApp, path: &str, tag: Option<&str>) -> crate::client::Response {
    let mut r = app.client.get(app.url(path));
    if let Some(t) = tag {
        r = r.header("if-none-match", t);
    }
    r.send().await.unwrap()
}

fn etag(r: &crate::client::Response) -> Option<String> {
    r.headers()
        .get("etag")
        .map(|v| v.to_str().unwrap().to_string())
}

/// `path` is answered with a weak tag, the same twice, and revalidated as it should be.
async fn revalidates(app: &TestApp, path: &str) -> String {
    let r = get_with(app, path, None).await;
    assert_eq!(r.status(), 200, "{path}");
    let tag = etag(&r).unwrap_or_else(|| panic!("no ETag on {path}"));
    assert!(
        tag.starts_with("W/\"") && tag.ends_with('"') && tag.len() > 4,
        "{tag}"
    );
    let body = r.bytes().await.unwrap();
    let again = get_with(app, path, None).await;
    assert_eq!(etag(&again).as_deref(), Some(tag.as_str()), "{path}");
    assert_eq!(again.bytes().await.unwrap(), body, "{path}");
    let r = get_with(app, path, Some(&tag)).await;
    assert_eq!(r.status(), 304, "{path}");
    assert_eq!(etag(&r).as_deref(), Some(tag.as_str()));
    assert!(r.bytes().await.unwrap().is_empty());
    // Weak comparison: the tag without its W/ matches too.
    let list = format!("\"other\", {}", tag.trim_start_matches("W/"));
    let r = get_with(app, path, Some(&list)).await;
    assert_eq!(
        r.status(),
        304,
        "a list holding the strong form matches: {path}"
    );
    let r = get_with(app, path, Some("\"other\"")).await;
    assert_eq!(r.status(), 200, "{path}");
    tag
}

#[tokio::test]
async fn the_model_and_the_viewers_files_carry_etags() {
    let app = spawn_app(Options::default()).await;
    let model_tag = revalidates(&app, "/v1/model").await;
    let page = revalidates(&app, "/").await;
    let script = revalidates(&app, "/assets/js/app.js").await;
    assert!(model_tag != page && page != script);
    // A model trained otherwise is another tag.
    let other = spawn_app(Options {
        model: Some(std::sync::Arc::new({
            let mut m = (*model()).clone();
            m.params.tolerance_mm += 1.0;
            m
        })),
        ..Options::default()
    })
    .await;
    let r = get_with(&other, "/v1/model", Some(&model_tag)).await;
    assert_eq!(r.status(), 200);
    assert_ne!(etag(&r).as_deref(), Some(model_tag.as_str()));
    other.stop().await;
    app.stop().await;
}

#[tokio::test]
async fn frames_carry_an_etag_and_a_matching_if_none_match_is_304() {
    let app = spawn_app(Options::default()).await;
    let (s, v) = app.post_file("/v1/takes?name=walk", "c3d/07_12.c3d").await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_u64().unwrap();
    let mut tags = Vec::new();
    for q in [
        "",
        "?format=csv",
        "?format=trc",
        "?format=c3d",
        "?fps=60",
        "?from=1",
        "?from_s=0.5",
    ] {
        tags.push(revalidates(&app, &format!("/v1/takes/{id}/frames{q}")).await);
    }
    let distinct: std::collections::HashSet<_> = tags.iter().collect();
    assert_eq!(
        distinct.len(),
        tags.len(),
        "each answer has its own tag: {tags:?}"
    );
    // A take stored again under a new id is another tag; a deleted take is 404, tag or not.
    let (s, v) = app.post_file("/v1/takes?name=walk2", "c3d/07_12.c3d").await;
    assert_eq!(s, 201, "{v}");
    let other = get_with(
        &app,
        &format!("/v1/takes/{}/frames", v["id"]),
        Some(&tags[0]),
    )
    .await;
    assert_eq!(other.status(), 200);
    let r = app
        .client
        .delete(app.url(&format!("/v1/takes/{id}")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    let r = get_with(&app, &format!("/v1/takes/{id}/frames"), Some(&tags[0])).await;
    assert_eq!(r.status(), 404);
    app.stop().await;
}
