//! A service that has just started: the index's background load (issue 27) over HTTP. A search
//! that needs what is not loaded yet waits, then is answered 503 `loading` with `Retry-After`;
//! `/readyz` says where the load is; once it is in, the same search is answered.

use crate::api::helpers::*;
use std::time::Duration;

#[tokio::test]
async fn a_search_during_the_start_up_load_is_refused_with_retry_after_then_answered() {
    let app = spawn_app(Options::default()).await;
    let (s, walk) = app
        .post_file("/v1/takes?name=walk&format=c3d", "c3d/07_12.c3d")
        .await;
    assert_eq!(s, 201, "{walk}");
    let walk = walk["id"].as_u64().unwrap();
    let dir = app.stop().await;
    // The same store opened again, as `serve` opens it: listening before the load has run.
    let app = spawn_app(Options {
        dir: Some(dir),
        loading_wait: Some(Duration::from_millis(50)),
        ..Options::default()
    })
    .await;
    let (s, ready) = app.get_json("/readyz").await;
    assert_eq!(s, 200, "{ready}");
    assert_eq!(ready["features"], "loading_postings", "{ready}");
    let q = serde_json::json!({"take": walk, "from": 20, "to": 200, "k": 5});
    let r = app
        .client
        .post(format!("{}/v1/search", app.base))
        .json(&q)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 503);
    let retry = r.headers().get("retry-after").cloned();
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!(v["error"]["code"], "loading", "{v}");
    assert_eq!(
        retry.as_ref().and_then(|h| h.to_str().ok()),
        Some(mocapdb::http::error::RETRY_AFTER_SECS.to_string().as_str())
    );
    // The load runs (on a thread of its own, as `serve` runs it); then the search is answered.
    let served = app.index.get();
    tokio::task::spawn_blocking(move || served.load())
        .await
        .unwrap()
        .unwrap();
    let (s, v) = app.post_json("/v1/search", &q).await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["hits"][0]["take"].as_u64(), Some(walk), "{v}");
    let (_, ready) = app.get_json("/readyz").await;
    assert_eq!(ready["features"], "loaded", "{ready}");
    assert_eq!(ready["features_takes_loaded"], 1, "{ready}");
    assert_eq!(ready["features_takes"], 1, "{ready}");
}
