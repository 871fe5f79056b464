use crate::api::helpers::*;
use mocapdb::augment;
use mocapdb::formats;

async fn ingest_c3d(app: &TestApp, file: &str, name: &str) -> (u16, serde_json::Value) {
    app.post_file(&format!("/v1/takes?name={name}&format=c3d"), file)
        .await
}

#[tokio::test]
async fn ingest_search_estimate_fetch_delete_and_restart() {
    let app = spawn_app(Options::default()).await;
    let (s, walk) = ingest_c3d(&app, "c3d/07_12.c3d", "brisk-walk").await;
    assert_eq!(s, 201, "{walk}");
    assert_eq!(walk["frames"], 263);
    assert!(walk["signature_length"].as_u64().unwrap() > 1);
    let m = model();
    assert!(walk["max_frame_rms_mm"].as_f64().unwrap() <= m.params.tolerance_mm + 1e-9);
    let (s, punch) = ingest_c3d(&app, "c3d/02_05.c3d", "punch").await;
    assert_eq!(s, 201, "{punch}");
    let walk_id = walk["id"].as_u64().unwrap();

    // Search with a time-scaled window of the walk: it comes first.
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let window = mocapdb::take::Take {
        name: "w".into(),
        ..take.slice(40..220)
    };
    let slow = augment::time_scale(&window, 0.8);
    let body = frames_body(&slow, &m.labels, 0..slow.frames());
    let (s, v) = app
        .post_json("/v1/search", &serde_json::json!({"frames": body, "k": 2}))
        .await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["hits"][0]["take"].as_u64(), Some(walk_id), "{v}");
    assert!(!v["query_signature"].as_array().unwrap().is_empty());
    // And by reference to a stored take's frames.
    let (s, v) = app
        .post_json(
            "/v1/search",
            &serde_json::json!({"take": walk_id, "from": 50, "to": 200}),
        )
        .await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["hits"][0]["take"].as_u64(), Some(walk_id));

    // Frames as JSON (world coordinates, within ε of the original) and as C3D.
    let (s, v) = app
        .get_json(&format!("/v1/takes/{walk_id}/frames?from=10&to=20"))
        .await;
    assert_eq!(s, 200, "{v}");
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 10);
    let c7 = m.labels.iter().position(|l| l == "C7").unwrap();
    let truth = take.position(10, take.point_index("C7").unwrap());
    let err: f64 = (0..3)
        .map(|a| (frames[0][3 * c7 + a].as_f64().unwrap() - truth[a] as f64).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(err < 3.0 * m.params.tolerance_mm, "C7 off by {err} mm");
    let r = app
        .client
        .get(app.url(&format!("/v1/takes/{walk_id}/frames?format=c3d")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let c3d = r.bytes().await.unwrap();
    let back = formats::c3d::parse("back", &c3d).unwrap();
    assert_eq!((back.frames(), back.points()), (263, 41));

    // Listing, fetching, deleting.
    let (s, v) = app.get_json("/v1/takes?limit=1").await;
    assert_eq!(
        (s, v["total"].as_u64(), v["takes"].as_array().unwrap().len()),
        (200, Some(2), 1)
    );
    let (s, v) = app.get_json(&format!("/v1/takes/{walk_id}")).await;
    assert_eq!((s, v["name"].as_str()), (200, Some("brisk-walk")));
    let punch_id = punch["id"].as_u64().unwrap();
    let r = app
        .client
        .delete(app.url(&format!("/v1/takes/{punch_id}")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 204);
    let (s, v) = app.get_json(&format!("/v1/takes/{punch_id}")).await;
    assert_eq!((s, code(&v)), (404, "not_found"));

    // Restart on the same store: the walk is still there and still found.
    let dir = app.stop().await;
    let app = spawn_app(Options {
        dir: Some(dir),
        ..Default::default()
    })
    .await;
    let (s, v) = app.get_json("/v1/takes").await;
    assert_eq!((s, v["total"].as_u64()), (200, Some(1)));
    let (s, v) = app
        .post_json(
            "/v1/search",
            &serde_json::json!({"take": walk_id, "from": 50, "to": 200}),
        )
        .await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["hits"][0]["take"].as_u64(), Some(walk_id));
}

#[tokio::test]
async fn bad_ingests_get_4xx_and_leave_nothing_behind() {
    let app = spawn_app(Options::default()).await;
    let post = |q: &str, body: Vec<u8>| {
        app.client
            .post(app.url(&format!("/v1/takes{q}")))
            .body(body)
            .send()
    };
    let cases: Vec<(&str, Vec<u8>, u16, &str)> = vec![
        ("", Vec::new(), 422, "empty_take"),
        (
            "?format=c3d",
            b"definitely not a c3d file".to_vec(),
            422,
            "malformed_file",
        ),
        (
            "",
            b"\x00\x00garbage".to_vec(),
            415,
            "unsupported_media_type",
        ),
        ("?format=xyz", b"x".to_vec(), 400, "bad_request"),
        // A skeleton take where the service holds a marker body only: named as such.
        (
            "?format=bvh",
            std::fs::read(sample("bvh/07_01.bvh")).unwrap(),
            422,
            "unknown_body",
        ),
    ];
    for (q, body, status, want) in cases {
        let r = post(q, body).await.unwrap();
        let s = r.status().as_u16();
        let v: serde_json::Value = r.json().await.unwrap();
        assert_eq!((s, code(&v)), (status, want), "{q}: {v}");
    }
    let (s, v) = app.get_json("/v1/takes").await;
    assert_eq!(
        (s, v["total"].as_u64()),
        (200, Some(0)),
        "nothing half-written"
    );
    for path in ["/v1/takes/999", "/v1/takes/999/frames"] {
        let (s, v) = app.get_json(path).await;
        assert_eq!((s, code(&v)), (404, "not_found"), "{path}");
    }
    let (s, v) = app.get_json("/v1/takes/abc").await;
    assert_eq!((s, code(&v)), (400, "bad_request"));
    let (s, v) = app
        .post_json("/v1/search", &serde_json::json!({"take": 12345}))
        .await;
    assert_eq!((s, code(&v)), (404, "not_found"), "{v}");
    let (s, v) = app
        .post_json(
            "/v1/search",
            &serde_json::json!({"take": 0, "max_distance": 4294967295u64}),
        )
        .await;
    assert_eq!((s, code(&v)), (422, "invalid_parameter"), "{v}");
    let (s, v) = app
        .post_json("/v1/search", &serde_json::json!({"k": 3}))
        .await;
    assert_eq!((s, code(&v)), (400, "bad_request"), "{v}");
    // A duplicate name with other bytes is a conflict unless replace=true (the same bytes
    // are a retry: tests/api/tags.rs).
    let bytes = std::fs::read(sample("c3d/07_12.c3d")).unwrap();
    let r = post("?name=x&format=c3d", bytes.clone()).await.unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let other = std::fs::read(sample("c3d/02_05.c3d")).unwrap();
    let r = post("?name=x&format=c3d", other.clone()).await.unwrap();
    assert_eq!(r.status().as_u16(), 409);
    // replace=true with the bytes stored is the take already there (a pipeline run again);
    // with other bytes it replaces.
    let r = post("?name=x&format=c3d&replace=true", bytes)
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let r = post("?name=x&format=c3d&replace=true", other)
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let (_, v) = app.get_json("/v1/takes").await;
    assert_eq!(v["total"].as_u64(), Some(1));
}

#[tokio::test]
async fn writes_need_the_token_when_one_is_configured() {
    let app = spawn_app(Options {
        tokens: vec!["s3cret".into()],
        ..Default::default()
    })
    .await;
    let bytes = std::fs::read(sample("c3d/07_12.c3d")).unwrap();
    let url = app.url("/v1/takes?format=c3d&name=t");
    let r = app
        .client
        .post(&url)
        .body(bytes.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 401);
    let r = app
        .client
        .post(&url)
        .bearer_auth("wrong")
        .body(bytes.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 401);
    let r = app
        .client
        .post(&url)
        .bearer_auth("s3cret")
        .body(bytes)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    // Reads stay open, including the reads that carry a body.
    let (s, _) = app.get_json("/v1/takes").await;
    assert_eq!(s, 200);
    let (s, v) = app
        .post_json(
            "/v1/search",
            &serde_json::json!({"take": 0, "from": 0, "to": 100}),
        )
        .await;
    assert_ne!(s, 401, "{v}");
    let r = app
        .client
        .delete(app.url("/v1/takes/1"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 401);
}

#[tokio::test]
async fn asf_amc_uploads_are_parsed_from_a_multipart_form() {
    let app = spawn_app(Options::default()).await;
    let asf = std::fs::read(sample("asfamc/02.asf")).unwrap();
    let amc = std::fs::read(sample("asfamc/02_01.amc")).unwrap();
    let form = crate::client::multipart::Form::new()
        .part(
            "asf",
            crate::client::multipart::Part::bytes(asf.clone()).file_name("02.asf"),
        )
        .part(
            "amc",
            crate::client::multipart::Part::bytes(amc).file_name("02_01.amc"),
        );
    let r = app
        .client
        .post(app.url("/v1/takes?name=02_01"))
        .multipart(form)
        .send()
        .await
        .unwrap();
    // Parsed and run through forward kinematics, but a skeleton is not this service's body
    // (it holds a marker set only): the body it reads as and what the marker body lacks.
    let s = r.status().as_u16();
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!((s, code(&v)), (422, "unknown_body"), "{v}");
    assert!(v["error"]["message"]
        .as_str()
        .unwrap()
        .contains("canonical-humanoid"));
    assert!(v["error"]["message"].as_str().unwrap().contains("LFHD"));
    let form = crate::client::multipart::Form::new()
        .part("asf", crate::client::multipart::Part::bytes(asf));
    let r = app
        .client
        .post(app.url("/v1/takes"))
        .multipart(form)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 400);
}

#[tokio::test]
async fn heavy_requests_wait_for_a_slot_and_reads_do_not() {
    // No slot at all: every heavy request waits until the timeout (503, nothing started),
    // while reads are answered at once.
    let app = spawn_app(Options {
        heavy_permits: 0,
        timeout: std::time::Duration::from_millis(300),
        ..Default::default()
    })
    .await;
    let r = app
        .client
        .post(app.url("/v1/compress?format=c3d"))
        .body(std::fs::read(sample("c3d/07_12.c3d")).unwrap())
        .send()
        .await
        .unwrap();
    // A busy service says when to come back.
    assert_eq!(
        r.headers().get("retry-after").map(|v| v.to_str().unwrap()),
        Some("2")
    );
    let (s, v): (u16, serde_json::Value) = (r.status().as_u16(), r.json().await.unwrap());
    assert_eq!((s, code(&v)), (503, "timeout"), "{v}");
    let (s, v) = ingest_c3d(&app, "c3d/07_12.c3d", "walk").await;
    assert_eq!((s, code(&v)), (503, "timeout"), "{v}");
    let (s, v) = app.get_json("/v1/takes").await;
    assert_eq!(
        (s, v["total"].as_u64()),
        (200, Some(0)),
        "the ingest never ran"
    );
    let (s, _) = app.get_json("/v1/model").await;
    assert_eq!(s, 200);
}

#[tokio::test]
async fn every_error_is_a_json_error_body() {
    let app = spawn_app(Options::default()).await;
    // A query string that does not parse (axum's rejection is plain text underneath).
    let r = app
        .client
        .post(app.url("/v1/compress?tolerance_mm=abc"))
        .body(vec![1u8, 2, 3])
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400);
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!(code(&v), "bad_request");
    assert!(
        v["error"]["message"]
            .as_str()
            .unwrap()
            .contains("tolerance_mm"),
        "{v}"
    );
    // A method the route lacks (empty underneath): 405 keeps its Allow header.
    let r = app
        .client
        .delete(app.url("/v1/model"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 405);
    assert!(r.headers().contains_key("allow"));
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!(code(&v), "method_not_allowed");
    // A path parameter of the wrong type.
    let (s, v) = app.get_json("/v1/takes/1/frames?from=x").await;
    assert_eq!((s, code(&v)), (400, "bad_request"), "{v}");
}

#[tokio::test]
async fn a_take_keeps_the_performer_its_source_names() {
    let app = spawn_app(Options::default()).await;
    // A C3D file's one subject (SUBJECTS:NAMES).
    let (s, v) = ingest_c3d(&app, "c3d/07_12.c3d", "walk").await;
    assert_eq!(s, 201, "{v}");
    assert_eq!(v["import"]["performer"], "liu", "{v}");
    // A JSON body's `performer`, trimmed, shown on the take.
    let m = model();
    let take = formats::load(&sample("c3d/02_01.c3d")).unwrap();
    let mut body = frames_body(&take, &m.labels, 0..120);
    body["performer"] = " Ana ".into();
    let (s, v) = app.post_json("/v1/takes?name=ana", &body).await;
    assert_eq!(s, 201, "{v}");
    let (s, got) = app
        .get_json(&format!("/v1/takes/{}", v["id"].as_u64().unwrap()))
        .await;
    assert_eq!(s, 200, "{got}");
    assert_eq!(got["import"]["performer"], "Ana", "{got}");
    // Without one, the field is absent.
    let plain = frames_body(&take, &m.labels, 0..120);
    let (s, v) = app.post_json("/v1/takes?name=plain", &plain).await;
    assert_eq!(s, 201, "{v}");
    assert!(v["import"].get("performer").is_none(), "{v}");
    // A performer over the limit, blank or with control characters is refused, and nothing
    // is stored.
    for bad in ["x".repeat(257), "   ".into(), "a\nb".into()] {
        let mut body = frames_body(&take, &m.labels, 0..120);
        body["performer"] = bad.clone().into();
        let (s, e) = app.post_json("/v1/takes?name=bad", &body).await;
        assert_eq!(s, 422, "{bad:?}: {e}");
        assert!(
            e["error"]["message"]
                .as_str()
                .unwrap()
                .contains("performer"),
            "{e}"
        );
    }
    let (_, list) = app.get_json("/v1/takes").await;
    assert_eq!(list["takes"].as_array().unwrap().len(), 3, "{list}");
}

/// A new take's name is one printable path segment (422 `invalid_name` naming the rule
/// otherwise, nothing stored); a take stored under such a name before the rule (here behind the
/// API's back) is still listed, read and deleted.
#[tokio::test]
async fn names_with_control_characters_or_path_segments_are_refused_and_old_ones_still_work() {
    let app = spawn_app(Options::default()).await;
    for (name, rule) in [
        ("a%00b", "control character"),
        ("a%0Ab", "control character"),
        ("..%2F..%2Fx", "'/'"),
        ("a%5Cb", "not allowed"),
        ("..", "not \".\" or"),
        ("", "1 to 256 bytes"),
    ] {
        let (s, v) = ingest_c3d(&app, "c3d/07_12.c3d", name).await;
        assert_eq!((s, code(&v)), (422, "invalid_name"), "{name}: {v}");
        let m = v["error"]["message"].as_str().unwrap();
        assert!(m.contains(rule), "{name}: {m}");
    }
    let (_, list) = app.get_json("/v1/takes").await;
    assert_eq!(list["total"], 0, "{list}");
    // Stored before the rule: listed, read, deleted.
    let mut take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    take.name = "../old\0name".into();
    let live = app.index.get();
    let ingested = mocapdb::ingest::ingest(&live, &take, "legacy").unwrap();
    let id = ingested.id;
    let (s, v) = app.get_json(&format!("/v1/takes/{id}")).await;
    assert_eq!((s, v["name"].as_str()), (200, Some("../old\0name")), "{v}");
    let (s, _) = app.get_json(&format!("/v1/takes/{id}/frames?to=3")).await;
    assert_eq!(s, 200);
    let (_, list) = app.get_json("/v1/takes").await;
    assert_eq!(list["total"], 1, "{list}");
    let r = app
        .client
        .delete(app.url(&format!("/v1/takes/{id}")))
        .send()
        .await
        .unwrap();
    assert!(r.status().is_success(), "{}", r.status());
    let (s, _) = app.get_json(&format!("/v1/takes/{id}")).await;
    assert_eq!(s, 404);
}

/// Sends only the head of `method path` declaring a body of `length` bytes, and reads the answer's
/// head (none within 2 s: `None`): the service must answer without the body.
async fn head_only(app: &TestApp, method: &str, path: &str, length: u64) -> Option<String> {
    let addr = app.base.trim_start_matches("http://").to_string();
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\n\
         Content-Length: {length}\r\n\r\n"
    );
    tokio::task::spawn_blocking(move || {
        use std::io::{Read, Write};
        let mut s = std::net::TcpStream::connect(&addr).unwrap();
        s.set_read_timeout(Some(std::time::Duration::from_secs(2)))
            .unwrap();
        s.write_all(req.as_bytes()).unwrap();
        let mut out = Vec::new();
        let mut buf = [0u8; 4096];
        while !out.windows(4).any(|w| w == b"\r\n\r\n") {
            match s.read(&mut buf) {
                Ok(n) if n > 0 => out.extend_from_slice(&buf[..n]),
                _ => return None,
            }
        }
        // The body too (the error's JSON), to the end: the service closes the connection.
        let _ = s.read_to_end(&mut out);
        Some(String::from_utf8_lossy(&out).into_owned())
    })
    .await
    .unwrap()
}

/// A request declaring a body over its route's limit gets 413 before any of the body is sent
/// (axum's limit alone fails only once the reading passes it: the client waited, its body
/// unsent), with `Connection: close`; one at the limit waits for its body as before.
#[tokio::test]
async fn a_content_length_over_the_limit_is_413_before_the_body_is_sent() {
    let app = spawn_app(Options {
        body_limit_bytes: 1 << 20,
        ..Options::default()
    })
    .await;
    for (method, path, length) in [
        ("POST", "/v1/takes?name=big&format=c3d", (1u64 << 20) + 1),
        ("POST", "/v1/search", 1 << 40),
        ("POST", "/v1/estimate", (1 << 20) + 1),
        // The attributes' own limit (16 KiB), under the service's.
        ("PATCH", "/v1/takes/0", (16 << 10) + 1),
    ] {
        let answer = head_only(&app, method, path, length)
            .await
            .unwrap_or_else(|| panic!("{method} {path}: no answer without the body"));
        let lower = answer.to_ascii_lowercase();
        assert!(
            answer.starts_with("HTTP/1.1 413"),
            "{method} {path}: {answer}"
        );
        assert!(
            lower.contains("connection: close") && answer.contains("body_too_large"),
            "{answer}"
        );
        assert!(
            answer.contains(&format!("Content-Length is {length} bytes")),
            "{answer}"
        );
    }
    // At the limit the body is waited for (no answer while it does not come).
    assert!(head_only(&app, "POST", "/v1/search", 1 << 20)
        .await
        .is_none());
}
