//! A full disk is an answer, not a wedge (issue 27): a write the disk cannot hold is 507
//! `insufficient_storage` naming the free space and what the write needed; the heavy slot is
//! given back; reads, search and estimate go on; `/readyz` and `mocapdb_store_writable` say the
//! store takes no writes; once space is freed the next upload succeeds with no restart, and
//! every acknowledged take is still there after one.
//!
//! Two disks: one simulated (the store's free-space probe replaced: runs everywhere), and a
//! real 16 MiB tmpfs filled by uploads (where this process may mount one: root; skipped
//! otherwise).

use crate::api::common::Mount;
use crate::api::helpers::*;
use mocapdb::formats;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// The figures a 507's message names: free bytes, needed bytes.
fn figures(v: &serde_json::Value) -> (u64, u64) {
    let m = v["error"]["message"].as_str().unwrap_or_default();
    let numbers: Vec<u64> = m
        .split(|c: char| !c.is_ascii_digit())
        .filter_map(|w| w.parse().ok())
        .collect();
    assert!(numbers.len() >= 2, "{m}");
    (numbers[0], numbers[1])
}

async fn readyz(app: &TestApp) -> serde_json::Value {
    let (s, v) = app.get_json("/readyz").await;
    assert_eq!(s, 200, "{v}");
    v
}

async fn writable_gauge(app: &TestApp) -> String {
    let text = app
        .client
        .get(app.url("/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    text.lines()
        .find(|l| l.starts_with("mocapdb_store_writable "))
        .unwrap_or("mocapdb_store_writable <absent>")
        .to_string()
}

/// Reads that must go on while the store takes no writes: listing, frames, search, estimate.
async fn reads_work(app: &TestApp, id: u64, takes: usize) {
    let (s, list) = app.get_json("/v1/takes").await;
    assert_eq!(
        (s, list["total"].as_u64()),
        (200, Some(takes as u64)),
        "{list}"
    );
    let (s, v) = app.get_json(&format!("/v1/takes/{id}/frames?to=10")).await;
    assert_eq!(s, 200, "{v}");
    let (s, v) = app
        .post_json(
            "/v1/search",
            &serde_json::json!({"take": id, "from": 0, "to": 120, "k": 1}),
        )
        .await;
    assert_eq!(s, 200, "{v}");
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let body = frames_body(&take, &given_labels(), 0..30);
    let (s, v) = app.post_json("/v1/estimate", &body).await;
    assert_eq!(s, 200, "{v}");
}

#[tokio::test]
async fn a_full_disk_is_507_reads_go_on_and_the_next_upload_after_freeing_space_succeeds() {
    let app = spawn_app(Options::default()).await;
    let (s, walk) = app
        .post_file("/v1/takes?name=walk&format=c3d", "c3d/07_12.c3d")
        .await;
    assert_eq!(s, 201, "{walk}");
    let walk = walk["id"].as_u64().unwrap();
    // The disk: 8 MiB free against a 1 MiB floor; an upload of 85_02 (540 KB) needs 17 times
    // its bytes (sled rewrites the node holding it), more than the 7 MiB above the floor.
    let store = app.index.get().store().clone();
    let free = Arc::new(AtomicU64::new(8 << 20));
    let f = free.clone();
    store
        .space()
        .set_probe(Some(Box::new(move |_| Ok(f.load(Ordering::SeqCst)))));
    store.space().set_min_free_bytes(1 << 20);
    for _ in 0..3 {
        let (s, v) = app
            .post_file("/v1/takes?name=jump&format=c3d", "c3d/85_02.c3d")
            .await;
        assert_eq!((s, code(&v)), (507, "insufficient_storage"), "{v}");
        let (free_bytes, needed) = figures(&v);
        assert_eq!(free_bytes, 8 << 20, "{v}");
        assert_eq!(needed, mocapdb::store::WRITE_FACTOR * 540_576, "{v}");
    }
    // No slot is held by the refused writes.
    assert_eq!(
        app.heavy.available_permits(),
        Options::default().heavy_permits
    );
    assert_eq!(
        readyz(&app).await["status"],
        "ready",
        "small writes still fit"
    );

    // Free space below the floor: the store says it takes no writes, and reads go on.
    free.store(512 << 10, Ordering::SeqCst);
    // Tags are a write too.
    let r = app
        .client
        .patch(app.url(&format!("/v1/takes/{walk}")))
        .json(&serde_json::json!({"add": ["x"]}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 507);
    let ready = readyz(&app).await;
    assert_eq!(
        (&ready["status"], &ready["writable"]),
        (&serde_json::json!("read_only"), &serde_json::json!(false)),
        "{ready}"
    );
    assert_eq!(ready["free_bytes"], 512 << 10, "{ready}");
    assert!(ready["not_writable_because"]
        .as_str()
        .unwrap()
        .contains("free"));
    assert_eq!(writable_gauge(&app).await, "mocapdb_store_writable 0");
    reads_work(&app, walk, 1).await;

    // Space freed: the next upload succeeds, no restart.
    free.store(1 << 40, Ordering::SeqCst);
    let (s, jump) = app
        .post_file("/v1/takes?name=jump&format=c3d", "c3d/85_02.c3d")
        .await;
    assert_eq!(s, 201, "{jump}");
    let jump = jump["id"].as_u64().unwrap();
    assert_eq!(readyz(&app).await["status"], "ready");
    assert_eq!(writable_gauge(&app).await, "mocapdb_store_writable 1");
    reads_work(&app, jump, 2).await;

    // Nothing acknowledged is lost: both takes after a restart, the store consistent.
    drop(store);
    let dir = app.stop().await;
    let app = spawn_app(Options {
        dir: Some(dir),
        ..Options::default()
    })
    .await;
    for id in [walk, jump] {
        let (s, v) = app.get_json(&format!("/v1/takes/{id}")).await;
        assert_eq!(s, 200, "{v}");
    }
    let c = app.index.get().store().check().unwrap();
    assert!(
        c.incomplete_takes.is_empty() && c.orphan_blobs == 0,
        "{c:?}"
    );
}

#[tokio::test]
async fn uploads_fill_a_real_small_disk_to_507_and_succeed_again_once_space_is_freed() {
    let Some(mount) = Mount::tmpfs(16 << 20) else {
        eprintln!("skipped: this process cannot mount a tmpfs (not root)");
        return;
    };
    // 3 MiB of the disk held by a file the test deletes to free space.
    let filler = mount.0.join("filler");
    std::fs::write(&filler, vec![7u8; 3 << 20]).unwrap();
    let dir = Arc::new(tempfile::tempdir_in(&mount.0).unwrap());
    let floor = Some(2 << 20);
    let app = spawn_app(Options {
        dir: Some(dir.clone()),
        min_free_bytes: floor,
        ..Options::default()
    })
    .await;
    let mut stored = Vec::new();
    let mut refused = None;
    for i in 0..200 {
        let (s, v) = app
            .post_file(&format!("/v1/takes?name=t{i}&format=c3d"), "c3d/07_01.c3d")
            .await;
        match s {
            201 => stored.push(v["id"].as_u64().unwrap()),
            _ => {
                refused = Some((s, v));
                break;
            }
        }
    }
    let (s, v) = refused.expect("the disk fills within 200 uploads");
    assert_eq!((s, code(&v)), (507, "insufficient_storage"), "{v}");
    assert!(!stored.is_empty());
    assert_eq!(
        app.heavy.available_permits(),
        Options::default().heavy_permits
    );
    reads_work(&app, stored[0], stored.len()).await;
    // Space freed: the next upload succeeds.
    std::fs::remove_file(&filler).unwrap();
    let (s, v) = app
        .post_file("/v1/takes?name=after&format=c3d", "c3d/07_01.c3d")
        .await;
    assert_eq!(s, 201, "{v}");
    stored.push(v["id"].as_u64().unwrap());
    // Every acknowledged take survives a restart.
    let dir = app.stop().await;
    let app = spawn_app(Options {
        dir: Some(dir),
        min_free_bytes: floor,
        ..Options::default()
    })
    .await;
    let (_, list) = app.get_json("/v1/takes?limit=1000").await;
    assert_eq!(list["total"], stored.len(), "{list}");
    for id in &stored {
        let (s, _) = app.get_json(&format!("/v1/takes/{id}/frames?to=3")).await;
        assert_eq!(s, 200, "take {id}");
    }
    let dir = app.stop().await;
    drop(dir);
    drop(mount);
}
