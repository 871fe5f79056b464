//! Tags and filters on takes (`?tags=` at upload, `PATCH /v1/takes/{id}`, `GET /v1/takes?tag=
//! &name_prefix=&cursor=`, the same filters on `POST /v1/search`) and retry-safe uploads
//! (content hashes, `Idempotency-Key`).

use crate::api::helpers::*;
use std::collections::BTreeSet;

async fn upload(app: &TestApp, query: &str, file: &str) -> (u16, serde_json::Value) {
    app.post_file(&format!("/v1/takes?format=c3d&{query}"), file)
        .await
}

async fn upload_keyed(
    app: &TestApp,
    query: &str,
    file: &str,
    key: &str,
) -> (u16, serde_json::Value) {
    let r = app
        .client
        .post(app.url(&format!("/v1/takes?format=c3d&{query}")))
        .header("idempotency-key", key)
        .body(std::fs::read(sample(file)).unwrap())
        .send()
        .await
        .unwrap();
    let s = r.status().as_u16();
    (s, r.json().await.unwrap())
}

async fn delete(app: &TestApp, id: u64) -> u16 {
    let r = app
        .client
        .delete(app.url(&format!("/v1/takes/{id}")))
        .send()
        .await
        .unwrap();
    r.status().as_u16()
}

async fn patch(app: &TestApp, id: u64, body: &serde_json::Value) -> (u16, serde_json::Value) {
    let r = app
        .client
        .patch(app.url(&format!("/v1/takes/{id}")))
        .json(body)
        .send()
        .await
        .unwrap();
    let s = r.status().as_u16();
    (s, r.json().await.unwrap())
}

fn names(list: &serde_json::Value) -> Vec<String> {
    list["takes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap().to_string())
        .collect()
}

fn id(v: &serde_json::Value) -> u64 {
    v["id"].as_u64().unwrap()
}

#[tokio::test]
async fn tags_are_set_at_upload_and_by_patch_and_filter_the_listing() {
    let app = spawn_app(Options::default()).await;
    let (s, walk) = upload(&app, "name=walk-a&tags=gait,studio:b,gait", "c3d/07_12.c3d").await;
    assert_eq!(s, 201, "{walk}");
    // Sorted, deduplicated; the content hash is the file's.
    assert_eq!(walk["tags"], serde_json::json!(["gait", "studio:b"]));
    let sha =
        mocapdb::original::Original::part_sha256(&std::fs::read(sample("c3d/07_12.c3d")).unwrap());
    assert_eq!(walk["content_sha256"], sha.as_str());
    let (s, walk2) = upload(&app, "name=walk-b&tags=gait", "c3d/07_01.c3d").await;
    assert_eq!(s, 201, "{walk2}");
    let (s, punch) = upload(&app, "name=punch&tags=studio:b,boxing", "c3d/02_05.c3d").await;
    assert_eq!(s, 201, "{punch}");

    let (s, v) = app.get_json("/v1/takes?tag=gait").await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(
        (names(&v), v["total"].as_u64()),
        (vec!["walk-a".into(), "walk-b".into()], Some(2))
    );
    // Several tags: all of them (repeated or comma-separated).
    for q in ["tag=gait&tag=studio:b", "tag=studio:b,gait"] {
        let (_, v) = app.get_json(&format!("/v1/takes?{q}")).await;
        assert_eq!(names(&v), vec!["walk-a".to_string()], "{q}: {v}");
    }
    let (_, v) = app.get_json("/v1/takes?name_prefix=walk").await;
    assert_eq!(names(&v), vec!["walk-a".to_string(), "walk-b".into()]);
    let (_, v) = app
        .get_json("/v1/takes?name_prefix=walk-&tag=studio:b")
        .await;
    assert_eq!(names(&v), vec!["walk-a".to_string()]);
    let (_, v) = app.get_json("/v1/takes?tag=nobody").await;
    assert_eq!(
        (names(&v).len(), v["total"].as_u64(), &v["next"]),
        (0, Some(0), &serde_json::Value::Null)
    );
    // Summaries carry the tags and the hash.
    let (_, v) = app.get_json(&format!("/v1/takes/{}", id(&punch))).await;
    assert_eq!(v["tags"], serde_json::json!(["boxing", "studio:b"]), "{v}");
    assert!(
        v["content_sha256"].as_str().is_some_and(|h| h.len() == 64),
        "{v}"
    );

    // PATCH: the new set, or add/remove.
    let (s, v) = patch(
        &app,
        id(&walk2),
        &serde_json::json!({"tags": ["run", "studio:b"]}),
    )
    .await;
    assert_eq!(
        (s, &v["tags"]),
        (200, &serde_json::json!(["run", "studio:b"])),
        "{v}"
    );
    let (s, v) = patch(
        &app,
        id(&walk),
        &serde_json::json!({"add": ["z"], "remove": ["gait"]}),
    )
    .await;
    assert_eq!(
        (s, &v["tags"]),
        (200, &serde_json::json!(["studio:b", "z"])),
        "{v}"
    );
    let (_, v) = app.get_json("/v1/takes?tag=gait").await;
    assert_eq!(v["total"], 0, "{v}");
    let (_, v) = app.get_json("/v1/takes?tag=studio:b").await;
    assert_eq!(v["total"], 3, "{v}");

    // Bad tags and bad filters: 422 with a code, and nothing stored or changed.
    let long = "x".repeat(65);
    let many: Vec<String> = (0..33).map(|i| format!("t{i}")).collect();
    for q in [
        format!("name=bad1&tags={long}"),
        "name=bad2&tags=caf%C3%A9".to_string(),
        "name=bad3&tags=a%20b".to_string(),
        format!("name=bad4&tags={}", many.join(",")),
    ] {
        let (s, v) = upload(&app, &q, "c3d/85_02.c3d").await;
        assert_eq!((s, code(&v)), (422, "invalid_tags"), "{q}: {v}");
    }
    let (_, v) = app.get_json("/v1/takes").await;
    assert_eq!(v["total"], 3, "{v}");
    let (s, v) = patch(&app, id(&walk), &serde_json::json!({"tags": many})).await;
    assert_eq!((s, code(&v)), (422, "invalid_tags"), "{v}");
    let (s, v) = patch(&app, id(&walk), &serde_json::json!({"add": [long]})).await;
    assert_eq!((s, code(&v)), (422, "invalid_tags"), "{v}");
    // Adding past the per-take limit.
    let (s, v) = patch(&app, id(&walk), &serde_json::json!({"add": &many[..31]})).await;
    assert_eq!((s, code(&v)), (422, "invalid_tags"), "{v}");
    let (_, v) = app.get_json(&format!("/v1/takes/{}", id(&walk))).await;
    assert_eq!(v["tags"], serde_json::json!(["studio:b", "z"]), "{v}");
    for body in [
        serde_json::json!({}),
        serde_json::json!({"tags": [], "add": ["a"]}),
        serde_json::json!({"labels": ["a"]}),
    ] {
        let (s, v) = patch(&app, id(&walk), &body).await;
        assert_eq!((s, code(&v)), (422, "invalid_body"), "{body}: {v}");
    }
    let (s, v) = patch(&app, 999, &serde_json::json!({"tags": ["a"]})).await;
    assert_eq!((s, code(&v)), (404, "not_found"), "{v}");
    let big = serde_json::json!({"tags": ["a".repeat(20_000)]});
    let (s, v) = patch(&app, id(&walk), &big).await;
    assert_eq!((s, code(&v)), (413, "body_too_large"), "{v}");
    let r = app
        .client
        .patch(app.url(&format!("/v1/takes/{}", id(&walk))))
        .body("{\"tags\": []}")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 415);
    let nine: Vec<String> = (0..9).map(|i| format!("tag=t{i}")).collect();
    let (s, v) = app.get_json(&format!("/v1/takes?{}", nine.join("&"))).await;
    assert_eq!((s, code(&v)), (422, "invalid_tags"), "{v}");
    let (s, v) = app.get_json("/v1/takes?tag=%2C%C3%A9").await;
    assert_eq!((s, code(&v)), (422, "invalid_tags"), "{v}");
    let (s, v) = app
        .get_json(&format!("/v1/takes?name_prefix={}", "n".repeat(257)))
        .await;
    assert_eq!((s, code(&v)), (422, "invalid_parameter"), "{v}");
    let (s, v) = app.get_json("/v1/takes?tagz=a").await;
    assert_eq!((s, code(&v)), (400, "bad_request"), "{v}");

    // Deleting a take drops it from the tag index.
    assert_eq!(delete(&app, id(&punch)).await, 204);
    let (_, v) = app.get_json("/v1/takes?tag=boxing").await;
    assert_eq!(v["total"], 0, "{v}");
    let c = app.index.get().store().check().unwrap();
    assert_eq!(c.orphan_keys, 0, "{c:?}");
}

#[tokio::test]
async fn patch_is_a_write_that_needs_the_token() {
    let app = spawn_app(Options {
        tokens: vec!["s3cret".into()],
        ..Default::default()
    })
    .await;
    let r = app
        .client
        .post(app.url("/v1/takes?format=c3d&name=w"))
        .bearer_auth("s3cret")
        .body(std::fs::read(sample("c3d/07_12.c3d")).unwrap())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let (s, v) = patch(&app, 0, &serde_json::json!({"tags": ["a"]})).await;
    assert_eq!((s, code(&v)), (401, "unauthorized"), "{v}");
    let r = app
        .client
        .patch(app.url("/v1/takes/0"))
        .bearer_auth("s3cret")
        .json(&serde_json::json!({"tags": ["a"]}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let (_, v) = app.get_json("/v1/takes?tag=a").await;
    assert_eq!(v["total"], 1, "{v}");
}

#[tokio::test]
async fn the_cursor_pages_through_every_take_once_while_takes_come_and_go() {
    let app = spawn_app(Options::default()).await;
    let mut ids = Vec::new();
    for i in 0..6 {
        let (s, v) = upload(&app, &format!("name=t{i}&tags=set"), "c3d/07_12.c3d").await;
        assert_eq!(s, 201, "{v}");
        ids.push(id(&v));
    }
    let (s, first) = app.get_json("/v1/takes?tag=set&limit=2").await;
    assert_eq!(s, 200, "{first}");
    assert_eq!(names(&first), vec!["t0".to_string(), "t1".into()]);
    let mut seen: Vec<String> = names(&first);
    // Between pages: a take of a page not yet read is deleted, one of a page read is deleted,
    // and a new one is inserted. No take is repeated or skipped, the new one comes last.
    for i in [0usize, 3] {
        let r = app
            .client
            .delete(app.url(&format!("/v1/takes/{}", ids[i])))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), 204);
    }
    let (s, v) = upload(&app, "name=late&tags=set", "c3d/07_12.c3d").await;
    assert_eq!(s, 201, "{v}");
    let mut next = first["next"].as_str().unwrap().to_string();
    loop {
        let (s, page) = app
            .get_json(&format!("/v1/takes?tag=set&limit=2&cursor={next}"))
            .await;
        assert_eq!(s, 200, "{page}");
        seen.extend(names(&page));
        match page["next"].as_str() {
            Some(n) => next = n.to_string(),
            None => break,
        }
    }
    assert_eq!(seen, ["t0", "t1", "t2", "t4", "t5", "late"]);
    // An offset page, as before cursors, and the limits of the parameters.
    let (_, v) = app.get_json("/v1/takes?offset=4&limit=2").await;
    assert_eq!(
        (names(&v), &v["next"]),
        (vec!["late".to_string()], &serde_json::Value::Null)
    );
    for q in [
        "limit=0",
        "limit=1001",
        "cursor=zz",
        "cursor=t",
        "cursor=t123456789",
        "cursor=t1&offset=1",
        "offset=-1",
    ] {
        let (s, v) = app.get_json(&format!("/v1/takes?{q}")).await;
        assert_eq!((s, code(&v)), (400, "bad_request"), "{q}: {v}");
    }
}

#[tokio::test]
async fn search_filters_restrict_the_candidates_before_ranking() {
    let app = spawn_app(Options::default()).await;
    let (_, walk) = upload(&app, "name=walk&tags=gait", "c3d/07_12.c3d").await;
    let (_, other) = upload(&app, "name=other-walk&tags=gait,b", "c3d/07_01.c3d").await;
    let (_, punch) = upload(&app, "name=punch&tags=b", "c3d/02_05.c3d").await;
    let query = |extra: serde_json::Value| {
        let mut q = serde_json::json!({"take": id(&walk), "from": 40, "to": 200, "k": 3});
        for (k, v) in extra.as_object().unwrap() {
            q[k] = v.clone();
        }
        q
    };
    let hit_takes = |v: &serde_json::Value| -> BTreeSet<u64> {
        v["hits"]
            .as_array()
            .unwrap()
            .iter()
            .map(|h| h["take"].as_u64().unwrap())
            .collect()
    };
    let (s, all) = app
        .post_json("/v1/search", &query(serde_json::json!({})))
        .await;
    assert_eq!(s, 200, "{all}");
    assert_eq!(all["hits"][0]["take"].as_u64(), Some(id(&walk)), "{all}");
    // Tag b: the walk itself (the best match) is not a candidate; k hits come from the rest.
    let (s, v) = app
        .post_json("/v1/search", &query(serde_json::json!({"tags": ["b"]})))
        .await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(
        hit_takes(&v),
        BTreeSet::from([id(&other), id(&punch)]),
        "{v}"
    );
    let (_, v) = app
        .post_json(
            "/v1/search",
            &query(serde_json::json!({"tags": ["b", "gait"]})),
        )
        .await;
    assert_eq!(hit_takes(&v), BTreeSet::from([id(&other)]), "{v}");
    let (_, v) = app
        .post_json(
            "/v1/search",
            &query(serde_json::json!({"name_prefix": "p"})),
        )
        .await;
    assert_eq!(hit_takes(&v), BTreeSet::from([id(&punch)]), "{v}");
    // With `takes`: both restrictions.
    let (_, v) = app
        .post_json(
            "/v1/search",
            &query(serde_json::json!({"tags": ["gait"], "takes": [id(&punch), id(&other)]})),
        )
        .await;
    assert_eq!(hit_takes(&v), BTreeSet::from([id(&other)]), "{v}");
    let (s, v) = app
        .post_json(
            "/v1/search",
            &query(serde_json::json!({"tags": ["nobody"]})),
        )
        .await;
    assert_eq!(
        (s, v["hits"].as_array().map(Vec::len)),
        (200, Some(0)),
        "{v}"
    );
    let nine: Vec<String> = (0..9).map(|i| format!("t{i}")).collect();
    for bad in [
        serde_json::json!({"tags": nine}),
        serde_json::json!({"tags": ["no spaces"]}),
    ] {
        let (s, v) = app.post_json("/v1/search", &query(bad.clone())).await;
        assert_eq!((s, code(&v)), (422, "invalid_tags"), "{bad}: {v}");
    }
}

#[tokio::test]
async fn the_same_bytes_under_the_same_name_answer_the_stored_take() {
    // Without originals, the content hash is still kept.
    let app = spawn_app(Options {
        keep_originals: false,
        ..Default::default()
    })
    .await;
    let (s, first) = upload(&app, "name=walk&tags=a", "c3d/07_12.c3d").await;
    assert_eq!(s, 201, "{first}");
    assert!(first["content_sha256"]
        .as_str()
        .is_some_and(|h| h.len() == 64));
    let (s, again) = upload(&app, "name=walk&tags=a", "c3d/07_12.c3d").await;
    assert_eq!(s, 200, "{again}");
    assert_eq!(
        (id(&again), &again["original"]),
        (id(&first), &serde_json::Value::Null)
    );
    assert_eq!(again["content_sha256"], first["content_sha256"]);
    let (s, v) = upload(&app, "name=walk", "c3d/02_05.c3d").await;
    assert_eq!((s, code(&v)), (409, "exists"), "{v}");
    assert!(
        v["error"]["message"]
            .as_str()
            .unwrap()
            .contains("other bytes"),
        "{v}"
    );
    let (_, list) = app.get_json("/v1/takes").await;
    assert_eq!(list["total"], 1, "{list}");
}

#[tokio::test]
async fn an_idempotency_key_makes_an_unnamed_retry_safe_and_survives_a_restart() {
    let app = spawn_app(Options::default()).await;
    let key = "9b2f6c1e-3d4a-4f1b-8e7d-123456789abc";
    let (s, first) = upload_keyed(&app, "tags=k", "c3d/07_12.c3d", key).await;
    assert_eq!(s, 201, "{first}");
    let (s, again) = upload_keyed(&app, "", "c3d/07_12.c3d", key).await;
    assert_eq!(
        (s, id(&again), &again["name"]),
        (200, id(&first), &first["name"]),
        "{again}"
    );
    // Other bytes, or another name, with the key: refused, nothing stored.
    let (s, v) = upload_keyed(&app, "", "c3d/02_05.c3d", key).await;
    assert_eq!((s, code(&v)), (422, "idempotency_key_reused"), "{v}");
    let (s, v) = upload_keyed(&app, "name=elsewhere", "c3d/07_12.c3d", key).await;
    assert_eq!((s, code(&v)), (422, "idempotency_key_reused"), "{v}");
    for bad in ["", &"k".repeat(129), "a b", "ключ"] {
        let r = app
            .client
            .post(app.url("/v1/takes?format=c3d"))
            .header("idempotency-key", bad.as_bytes())
            .body(std::fs::read(sample("c3d/07_12.c3d")).unwrap())
            .send()
            .await
            .unwrap();
        let s = r.status().as_u16();
        let v: serde_json::Value = r.json().await.unwrap();
        assert_eq!(
            (s, code(&v)),
            (422, "invalid_idempotency_key"),
            "{bad:?}: {v}"
        );
    }
    let (_, list) = app.get_json("/v1/takes").await;
    assert_eq!(list["total"], 1, "{list}");

    // The key is durable with the take.
    let dir = app.stop().await;
    let app = spawn_app(Options {
        dir: Some(dir),
        ..Default::default()
    })
    .await;
    let (s, again) = upload_keyed(&app, "", "c3d/07_12.c3d", key).await;
    assert_eq!((s, id(&again)), (200, id(&first)), "{again}");
    // And dropped with it: the key is free for a new upload once the take is deleted.
    assert_eq!(delete(&app, id(&first)).await, 204);
    let (s, v) = upload_keyed(&app, "", "c3d/02_05.c3d", key).await;
    assert_eq!(s, 201, "{v}");
    assert_ne!(id(&v), id(&first));
    let c = app.index.get().store().check().unwrap();
    assert_eq!(c.orphan_keys, 0, "{c:?}");
}

#[tokio::test]
async fn unnamed_uploads_get_the_first_free_take_name() {
    let app = spawn_app(Options::default()).await;
    let (s, a) = upload_keyed(&app, "", "c3d/07_12.c3d", "k1").await;
    assert_eq!((s, &a["name"]), (201, &serde_json::json!("take-1")), "{a}");
    let (s, b) = upload_keyed(&app, "", "c3d/02_01.c3d", "k2").await;
    assert_eq!((s, &b["name"]), (201, &serde_json::json!("take-2")), "{b}");
    // A take named like the next free name: the unnamed upload after it skips that name.
    let (s, c) = upload_keyed(&app, "name=take-4", "c3d/07_01.c3d", "k3").await;
    assert_eq!(s, 201, "{c}");
    assert_eq!(delete(&app, id(&a)).await, 204);
    let (s, d) = upload_keyed(&app, "", "c3d/85_02.c3d", "k4").await;
    assert_eq!((s, &d["name"]), (201, &serde_json::json!("take-5")), "{d}");
    let (_, list) = app.get_json("/v1/takes").await;
    let mut names: Vec<&str> = list["takes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap())
        .collect();
    names.sort_unstable();
    assert_eq!(names, ["take-2", "take-4", "take-5"], "{list}");
}

#[tokio::test]
async fn racing_retries_with_one_key_make_one_take() {
    let app = spawn_app(Options {
        heavy_permits: 4,
        ..Default::default()
    })
    .await;
    let bytes = std::fs::read(sample("c3d/07_12.c3d")).unwrap();
    let mut sends = tokio::task::JoinSet::new();
    for _ in 0..6 {
        let send = app
            .client
            .post(app.url("/v1/takes?format=c3d"))
            .header("idempotency-key", "race-1")
            .body(bytes.clone())
            .send();
        sends.spawn(send);
    }
    let mut statuses = Vec::new();
    let mut ids = BTreeSet::new();
    while let Some(r) = sends.join_next().await {
        let r = r.unwrap().unwrap();
        statuses.push(r.status().as_u16());
        let v: serde_json::Value = r.json().await.unwrap();
        ids.insert(id(&v));
    }
    statuses.sort();
    assert_eq!(statuses, [200, 200, 200, 200, 200, 201]);
    assert_eq!(ids.len(), 1, "{ids:?}");
    let (_, list) = app.get_json("/v1/takes").await;
    assert_eq!(list["total"], 1, "{list}");
}

#[tokio::test]
async fn tags_survive_a_retrain() {
    let app = spawn_app(Options::default()).await;
    let (_, walk) = upload(&app, "name=walk&tags=keep,gait", "c3d/07_12.c3d").await;
    let (_, punch) = upload(&app, "name=punch&tags=keep", "c3d/02_05.c3d").await;
    let (s, job) = app
        .post_json("/v1/model/retrain", &serde_json::json!({}))
        .await;
    assert_eq!(s, 202, "{job}");
    let done = crate::api::retrain::wait(&app, &job).await;
    assert_eq!(done["state"], "succeeded", "{done}");
    let (_, model) = app.get_json("/v1/model").await;
    assert_eq!(model["generation"], 2, "{model}");
    let (_, v) = app.get_json("/v1/takes?tag=keep").await;
    assert_eq!(names(&v), vec!["walk".to_string(), "punch".into()], "{v}");
    let (_, v) = app.get_json(&format!("/v1/takes/{}", id(&walk))).await;
    assert_eq!(v["tags"], serde_json::json!(["gait", "keep"]), "{v}");
    // The filter still restricts searches in the new generation.
    let (s, v) = app
        .post_json(
            "/v1/search",
            &serde_json::json!({"take": id(&walk), "from": 0, "to": 120, "k": 2, "tags": ["keep"], "name_prefix": "pu"}),
        )
        .await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["hits"][0]["take"].as_u64(), Some(id(&punch)), "{v}");
}
