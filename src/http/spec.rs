//! `GET /openapi.yaml` and `GET /openapi.json`: the API description the service was built
//! with (the repository's `openapi.yaml`, compiled in), so a client can read it from the
//! service it talks to.

use axum::http::header;
use axum::response::IntoResponse;
use std::sync::OnceLock;

/// The spec as written.
pub const OPENAPI_YAML: &str = include_str!("../../openapi.yaml");

/// `GET /openapi.yaml`.
pub async fn yaml() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "application/yaml; charset=utf-8")],
        OPENAPI_YAML,
    )
}

/// `GET /openapi.json`: the same document as JSON, converted once.
pub async fn json() -> impl IntoResponse {
    static JSON: OnceLock<String> = OnceLock::new();
    let body = JSON.get_or_init(|| {
        let doc: serde_json::Value =
            serde_yaml::from_str(OPENAPI_YAML).expect("openapi.yaml parses (a test checks it)");
        serde_json::to_string(&doc).expect("a JSON value serialises")
    });
    ([(header::CONTENT_TYPE, "application/json")], body.as_str())
}
