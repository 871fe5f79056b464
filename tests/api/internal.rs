//! Internal errors against the real service: a 500 says only that something went wrong and
//! under which request id; the log has the details with that id.

use crate::api::helpers::*;
use std::sync::{Arc, Mutex};

#[derive(Clone, Default)]
struct Log(Arc<Mutex<Vec<u8>>>);

impl std::io::Write for Log {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[tokio::test]
async fn an_internal_error_is_logged_with_the_request_id_and_answered_generically() {
    // The test's runtime runs the server on this thread: a thread-local subscriber sees its log.
    let log = Log::default();
    let writer = log.clone();
    let subscriber = tracing_subscriber::fmt()
        .with_writer(move || writer.clone())
        .with_ansi(false)
        .finish();
    let _guard = tracing::subscriber::set_default(subscriber);
    let app = spawn_app(Options::default()).await;
    // A calibration record the store holds but nobody can read (behind the API's back).
    let live = app.index.get();
    assert!(live
        .store()
        .insert_calibration("broken", b"{not json at /secret/path")
        .unwrap());
    let r = app
        .client
        .get(app.url("/v1/calibrations/broken"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 500);
    let id = r.headers()["x-request-id"].to_str().unwrap().to_string();
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!(code(&v), "internal");
    let msg = v["error"]["message"].as_str().unwrap();
    assert!(msg.contains(&id), "{msg}");
    for internal in ["unreadable", "/secret/path", "expected", "broken"] {
        assert!(!msg.contains(internal), "{internal:?} echoed: {msg}");
    }
    let text = String::from_utf8(log.0.lock().unwrap().clone()).unwrap();
    let line = text
        .lines()
        .find(|l| l.contains("internal error"))
        .unwrap_or_else(|| panic!("no internal error logged:\n{text}"));
    assert!(line.contains(&id) && line.contains("unreadable"), "{line}");
    app.stop().await;
}
