//! `/metrics` against the real service: requests in flight, the heavy-slot queue, free slots,
//! the build and the process's resident memory. The queue is made by holding every slot.

use crate::api::helpers::*;
use mocapdb::formats;
use std::time::{Duration, Instant};

async fn metrics(app: &TestApp) -> String {
    app.client
        .get(app.url("/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap()
}

/// The value of an unlabelled gauge.
fn gauge(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("{name} ")))
        .unwrap_or_else(|| panic!("no {name} in\n{text}"))
        .parse()
        .unwrap()
}

#[tokio::test]
async fn metrics_count_requests_in_flight_the_heavy_queue_the_build_and_rss() {
    let app = spawn_app(Options {
        heavy_permits: 2,
        ..Options::default()
    })
    .await;
    let text = metrics(&app).await;
    // Only the metrics request itself is in flight; no one waits; both slots free.
    assert_eq!(gauge(&text, "mocapdb_http_requests_in_flight"), 1.0);
    assert_eq!(gauge(&text, "mocapdb_heavy_queue_length"), 0.0);
    assert_eq!(gauge(&text, "mocapdb_heavy_slots_free"), 2.0);
    let rss = gauge(&text, "process_resident_memory_bytes");
    assert!(
        rss > 10e6,
        "the test process holds a model and a store: {rss}"
    );
    let version = env!("CARGO_PKG_VERSION");
    assert!(
        text.contains(&format!(
            "mocapdb_build_info{{version=\"{version}\",profile="
        )),
        "{text}"
    );

    // Hold every slot: two estimates wait for one, in flight beside the metrics request.
    let held = app.heavy.clone().acquire_many_owned(2).await.unwrap();
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let body = frames_body(&take, &given_labels(), 0..50);
    let mut waiting = Vec::new();
    for _ in 0..2 {
        let (client, url, body) = (app.client.clone(), app.url("/v1/estimate"), body.clone());
        waiting.push(tokio::spawn(async move {
            client.post(url).json(&body).send().await.unwrap().status()
        }));
    }
    let deadline = Instant::now() + Duration::from_secs(20);
    let text = loop {
        let text = metrics(&app).await;
        if gauge(&text, "mocapdb_heavy_queue_length") == 2.0 || Instant::now() > deadline {
            break text;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(gauge(&text, "mocapdb_heavy_queue_length"), 2.0, "{text}");
    assert_eq!(gauge(&text, "mocapdb_heavy_slots_free"), 0.0);
    assert_eq!(gauge(&text, "mocapdb_http_requests_in_flight"), 3.0);
    drop(held);
    for w in waiting {
        assert_eq!(w.await.unwrap(), 200);
    }
    let text = metrics(&app).await;
    assert_eq!(gauge(&text, "mocapdb_heavy_queue_length"), 0.0);
    assert_eq!(gauge(&text, "mocapdb_http_requests_in_flight"), 1.0);
    assert_eq!(gauge(&text, "mocapdb_heavy_slots_free"), 2.0);
    app.stop().await;
}
