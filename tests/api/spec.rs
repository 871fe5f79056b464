//! `openapi.yaml` against the code: the same routes, and real responses match its schemas.

use crate::api::helpers::*;
use mocapdb::formats;
use serde_json::Value;
use std::collections::BTreeSet;

pub fn spec() -> Value {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi.yaml")).unwrap();
    serde_yaml::from_str(&text).unwrap()
}

/// Validates `body` against the schema the spec documents for `path`/`method`/`status`.
pub fn check(spec: &Value, path: &str, method: &str, status: u16, body: &Value) {
    let op = &spec["paths"][path][method];
    let mut resp = op["responses"][status.to_string()].clone();
    if let Some(r) = resp.get("$ref").and_then(Value::as_str) {
        let name = r.rsplit('/').next().unwrap();
        resp = spec["components"]["responses"][name].clone();
    }
    let schema = &resp["content"]["application/json"]["schema"];
    assert!(
        !schema.is_null(),
        "no schema documented for {method} {path} {status}"
    );
    let errors = crate::api::schema::errors(spec, schema, body);
    assert!(
        errors.is_empty(),
        "{method} {path} {status}: {errors:?}\n{body}"
    );
}

#[test]
fn the_routers_routes_are_the_specs_paths() {
    let spec = spec();
    let documented: BTreeSet<(String, String)> = spec["paths"]
        .as_object()
        .unwrap()
        .iter()
        .flat_map(|(p, ops)| {
            ops.as_object()
                .unwrap()
                .keys()
                .filter(|k| ["get", "post", "put", "delete", "patch"].contains(&k.as_str()))
                .map(move |m| (p.clone(), m.clone()))
        })
        .collect();
    let routed: BTreeSet<(String, String)> = mocapdb::http::ROUTES
        .iter()
        .flat_map(|(p, ms)| ms.iter().map(move |m| (p.to_string(), m.to_string())))
        .collect();
    assert_eq!(documented, routed);
}

#[tokio::test]
async fn real_responses_validate_against_the_spec() {
    let spec = spec();
    let app = spawn_app(Options::default()).await;
    for path in ["/healthz", "/readyz", "/v1/model", "/v1/model/leaves"] {
        let (s, v) = app.get_json(path).await;
        check(&spec, path, "get", s, &v);
    }
    let (s, v) = app.get_json("/v1/model/leaves/0").await;
    check(&spec, "/v1/model/leaves/{id}", "get", s, &v);
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let m = model();
    let labels: Vec<String> = m
        .labels
        .iter()
        .filter(|l| l.as_str() != "C7")
        .cloned()
        .collect();
    let (s, v) = app
        .post_json("/v1/estimate", &frames_body(&take, &labels, 0..3))
        .await;
    assert_eq!(s, 200);
    check(&spec, "/v1/estimate", "post", s, &v);
    let (s, v) = app
        .post_json(
            "/v1/estimate",
            &serde_json::json!({"labels": ["XX"], "frames": [[1, 2, 3]]}),
        )
        .await;
    check(&spec, "/v1/estimate", "post", s, &v);

    let bytes = std::fs::read(sample("c3d/07_12.c3d")).unwrap();
    for path in ["/v1/import", "/v1/compress"] {
        let r = app
            .client
            .post(app.url(&format!("{path}?format=c3d")))
            .body(bytes.clone())
            .send()
            .await
            .unwrap();
        let s = r.status().as_u16();
        check(&spec, path, "post", s, &r.json().await.unwrap());
    }
    let r = app
        .client
        .post(app.url("/v1/takes?name=w&format=c3d"))
        .body(bytes)
        .send()
        .await
        .unwrap();
    let id = r.json::<Value>().await.unwrap()["id"].clone();
    let path = format!("/v1/takes/{id}/signature");
    let (s, v) = app.get_json(&path).await;
    check(&spec, "/v1/takes/{id}/signature", "get", s, &v);
    // Tag suggestions, on an upload and of a stored take, with a tagged neighbour.
    let r = app
        .client
        .post(app.url("/v1/takes?name=w2&format=c3d&tags=walk&suggest=true"))
        .body(std::fs::read(sample("c3d/07_01.c3d")).unwrap())
        .send()
        .await
        .unwrap();
    let s = r.status().as_u16();
    let v: Value = r.json().await.unwrap();
    assert!(v["suggestions"].is_object(), "{v}");
    check(&spec, "/v1/takes", "post", s, &v);
    let (s, v) = app.get_json(&format!("/v1/takes/{id}/suggestions")).await;
    assert_eq!(v["suggestions"][0]["tag"], "walk", "{v}");
    check(&spec, "/v1/takes/{id}/suggestions", "get", s, &v);
    // 07_12 has gaps at its start and end: filled, with every field the fill adds.
    for query in ["from=0&to=8", "from=0&to=8&fill=true", "fill=true&fps=240"] {
        let (s, v) = app
            .get_json(&format!("/v1/takes/{id}/frames?{query}"))
            .await;
        assert_eq!(s, 200, "{v}");
        check(&spec, "/v1/takes/{id}/frames", "get", s, &v);
    }
    let (s, v) = app
        .get_json(&format!("/v1/takes/{id}/frames?fill=true&from=0&to=8"))
        .await;
    assert!(!v["gaps"].as_array().unwrap().is_empty(), "{s} {v}");
    // An estimate with a gap to fill, and one with a sample no marker can have.
    let mut gappy = take.select(&m.labels).unwrap();
    let lkne = m.labels.iter().position(|l| l == "LKNE").unwrap();
    for fr in 20..30 {
        gappy.missing[fr * m.labels.len() + lkne] = true;
    }
    let (s, v) = app
        .post_json("/v1/estimate", &frames_body(&gappy, &m.labels, 0..60))
        .await;
    assert_eq!(
        (s, v["frames"][25]["method"].as_str()),
        (200, Some("filled"))
    );
    check(&spec, "/v1/estimate", "post", s, &v);
    gappy.positions_mm[(40 * m.labels.len() + lkne) * 3] += 5000.0;
    let (s, v) = app
        .post_json("/v1/estimate", &frames_body(&gappy, &m.labels, 0..60))
        .await;
    assert_eq!(s, 422, "{v}");
    check(&spec, "/v1/estimate", "post", s, &v);
}

#[tokio::test]
async fn the_service_serves_its_own_spec_as_yaml_and_json() {
    let app = spawn_app(Options::default()).await;
    let r = app
        .client
        .get(app.url("/openapi.yaml"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert!(r.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("application/yaml"));
    let text = r.text().await.unwrap();
    let file =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi.yaml")).unwrap();
    assert_eq!(text, file);
    let (s, json) = app.get_json("/openapi.json").await;
    assert_eq!(s, 200);
    assert_eq!(json, spec());
    assert!(json["paths"]["/openapi.json"]["get"].is_object());
}
