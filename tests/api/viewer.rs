//! The endpoints behind the motion viewer: its static files, the model's bones and leaves, a
//! take's signature, and the store-nothing import and compress.

use crate::api::helpers::*;
use mocapdb::formats;

#[tokio::test]
async fn the_page_and_every_embedded_file_are_served_with_their_types() {
    let app = spawn_app(Options::default()).await;
    let r = app.client.get(app.url("/")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert!(r.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/html"));
    let csp = r.headers()["content-security-policy"]
        .to_str()
        .unwrap()
        .to_string();
    assert!(
        csp.contains("default-src 'self'") && csp.contains("frame-ancestors 'none'"),
        "{csp}"
    );
    let html = r.text().await.unwrap();
    assert!(
        html.contains("/assets/"),
        "the page loads its scripts from /assets"
    );
    let files = mocapdb::http::viewer::embedded_files();
    assert!(files.iter().any(|f| f.ends_with(".js")), "{files:?}");
    for f in &files {
        let r = app
            .client
            .get(app.url(&format!("/assets/{f}")))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200, "{f}");
        let ct = r.headers()["content-type"].to_str().unwrap().to_string();
        if f.ends_with(".js") {
            assert!(ct.starts_with("text/javascript"), "{f}: {ct}");
        }
        // Every asset the page names exists.
    }
    for referenced in html
        .split("/assets/")
        .skip(1)
        .map(|s| s.split(['"', '\'']).next().unwrap())
    {
        assert!(
            files.iter().any(|f| f == referenced),
            "the page references /assets/{referenced}, which is not embedded"
        );
    }
    let r = app
        .client
        .get(app.url("/assets/nope.js"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 404);
}

#[tokio::test]
async fn served_from_disk_the_viewer_cannot_reach_outside_its_folder() {
    // `viewer.dir` mode reads files: a path escaping the folder must not. The test client sends
    // a path as written (`..` segments included, as curl's `--path-as-is` does); the
    // percent-encoded slashes are decoded by axum into the path parameter the handler checks.
    let root = tempfile::tempdir().unwrap();
    let site = root.path().join("site");
    std::fs::create_dir_all(site.join("js")).unwrap();
    std::fs::write(site.join("index.html"), "<p>from disk</p>").unwrap();
    std::fs::write(site.join("js/a.js"), "export {};").unwrap();
    std::fs::write(root.path().join("secret.txt"), "do not serve").unwrap();
    let app = spawn_app(Options {
        viewer_dir: Some(site),
        ..Options::default()
    })
    .await;
    let r = app.client.get(app.url("/")).send().await.unwrap();
    assert_eq!(r.text().await.unwrap(), "<p>from disk</p>");
    let r = app
        .client
        .get(app.url("/assets/js/a.js"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["cache-control"], "no-store");
    for bad in [
        "/assets/../secret.txt",
        "/assets/js/../../secret.txt",
        "/assets/..%2Fsecret.txt",
        "/assets/js%2F..%2F..%2Fsecret.txt",
        "/assets/%2Fetc%2Fpasswd",
        "/assets/js%5C..%5C..%5Csecret.txt",
        "/assets/js//a.js",
    ] {
        let r = app.client.get(app.url(bad)).send().await.unwrap();
        let status = r.status();
        let body = r.text().await.unwrap();
        assert_eq!(status, 404, "{bad}: {body}");
        assert!(
            !body.contains("do not serve") && !body.contains("root:"),
            "{bad}"
        );
    }
}

#[tokio::test]
async fn the_model_reports_bones_and_its_leaves() {
    let app = spawn_app(Options::default()).await;
    let m = model();
    let (s, v) = app.get_json("/v1/model").await;
    assert_eq!(s, 200);
    // The CMU marker set's profile names its bones (the hand-made table).
    assert_eq!(v["bones_source"], "profile");
    assert_eq!(v["profile"]["name"], "cmu-41");
    let bones = v["bones"].as_array().unwrap();
    assert!(bones.len() >= 40);
    for b in bones {
        let (i, j) = (b[0].as_u64().unwrap(), b[1].as_u64().unwrap());
        assert!(i < j && (j as usize) < m.labels.len(), "{b}");
    }
    let (s, v) = app.get_json("/v1/model/leaves").await;
    assert_eq!(s, 200);
    let leaves = v["leaves"].as_array().unwrap();
    assert_eq!(leaves.len(), m.tree.leaves.len());
    // The largest leaf: a real mode of variation.
    let big = leaves
        .iter()
        .max_by_key(|l| l["frames"].as_u64().unwrap())
        .unwrap()["id"]
        .as_u64()
        .unwrap();
    let (s, v) = app.get_json(&format!("/v1/model/leaves/{big}")).await;
    assert_eq!(s, 200, "{v}");
    let f = m.labels.len() * 3;
    assert_eq!(v["mean"].as_array().unwrap().len(), f);
    let axes = v["axes"].as_array().unwrap();
    assert_eq!(axes.len(), m.tree.dim);
    for (a, axis) in axes.iter().enumerate() {
        let x: Vec<f64> = axis
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(x.len(), f);
        let norm: f64 = x.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-3, "axis {a} has norm {norm}");
    }
    let sd: Vec<f64> = v["stddev_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(
        sd[0] > 0.0,
        "the largest leaf holds reference poses: {sd:?}"
    );
    assert!(
        sd.windows(2).all(|w| w[0] + 1e-3 >= w[1]),
        "PCA axes come in order: {sd:?}"
    );
    let (s, v) = app
        .get_json(&format!("/v1/model/leaves/{}", leaves.len()))
        .await;
    assert_eq!((s, code(&v)), (404, "not_found"));
    let (s, _) = app.get_json("/v1/model/leaves/x").await;
    assert_eq!(s, 400);
}

#[tokio::test]
async fn a_takes_signature_is_the_one_search_uses() {
    let app = spawn_app(Options::default()).await;
    let (s, t) = app
        .post_file("/v1/takes?name=walk&format=c3d", "c3d/07_12.c3d")
        .await;
    assert_eq!(s, 201, "{t}");
    let id = t["id"].as_u64().unwrap();
    let (s, sig) = app.get_json(&format!("/v1/takes/{id}/signature")).await;
    assert_eq!(s, 200, "{sig}");
    assert_eq!(sig["frames"], 263);
    let runs = sig["runs"].as_array().unwrap();
    assert_eq!(runs.len() as u64, t["signature_length"].as_u64().unwrap());
    let mut last_end = 0;
    for r in runs {
        let (from, to) = (r["from"].as_u64().unwrap(), r["to"].as_u64().unwrap());
        assert!(last_end <= from && from < to && to <= 263, "{r}");
        last_end = to;
    }
    let starts: Vec<u64> = runs
        .iter()
        .skip(1)
        .map(|r| r["from"].as_u64().unwrap())
        .collect();
    let transitions: Vec<u64> = sig["transitions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(transitions, starts);
    // The whole take as a query: its signature is these runs' symbols.
    let (s, q) = app
        .post_json("/v1/search", &serde_json::json!({"take": id, "k": 1}))
        .await;
    assert_eq!(s, 200, "{q}");
    let symbols: Vec<u64> = runs.iter().map(|r| r["symbol"].as_u64().unwrap()).collect();
    let query: Vec<u64> = q["query_signature"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(query, symbols);

    let (s, v) = app
        .get_json(&format!("/v1/takes/{id}/signature?level=3"))
        .await;
    assert_eq!((s, code(&v)), (422, "invalid_parameter"));
    let (s, v) = app.get_json("/v1/takes/999/signature").await;
    assert_eq!((s, code(&v)), (404, "not_found"));
}

#[tokio::test]
async fn import_gives_the_files_frames_over_the_models_markers() {
    let app = spawn_app(Options::default()).await;
    let (s, v) = app
        .post_file("/v1/import?format=c3d", "c3d/07_12.c3d")
        .await;
    assert_eq!(s, 200, "{v}");
    let m = model();
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let labels: Vec<String> = v["labels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_str().unwrap().to_string())
        .collect();
    assert_eq!(labels, m.labels);
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), take.frames());
    // Frame 100's LKNE, to 0.01 mm.
    let k = m.labels.iter().position(|l| l == "LKNE").unwrap();
    let p = take.point_index("LKNE").unwrap();
    let want = take.position(100, p);
    for c in 0..3 {
        let got = frames[100][3 * k + c].as_f64().unwrap();
        assert!((got - want[c] as f64).abs() < 0.01, "{got} vs {}", want[c]);
    }
    // Nothing was stored.
    let (_, list) = app.get_json("/v1/takes").await;
    assert_eq!(list["total"], 0);
    // A skeleton file is not this service's (marker) body.
    let (s, v) = app.post_file("/v1/import", "bvh/02_03.bvh").await;
    assert_eq!((s, code(&v)), (422, "unknown_body"), "{v}");
    let r = app
        .client
        .post(app.url("/v1/import"))
        .body(vec![7u8; 64])
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 415);
}

#[tokio::test]
async fn compress_reports_the_error_it_actually_made() {
    let app = spawn_app(Options::default()).await;
    let tol = model().params.tolerance_mm;
    for t in [tol, tol / 2.0] {
        let (s, v) = app
            .post_file(
                &format!("/v1/compress?format=c3d&tolerance_mm={t}"),
                "c3d/07_12.c3d",
            )
            .await;
        assert_eq!(s, 200, "{v}");
        assert_eq!(v["frames"], 263);
        assert!(v["ratio"].as_f64().unwrap() > 5.0, "{}", v["ratio"]);
        let max = v["max_error_mm"].as_f64().unwrap();
        assert!(max <= t + 0.01 && max > 0.0, "max error {max} at ε = {t}");
        // The reported per-frame error is the one between the two frame sets it returns.
        let (orig, dec) = (
            v["original"].as_array().unwrap(),
            v["decoded"].as_array().unwrap(),
        );
        let errs = v["frame_error_mm"].as_array().unwrap();
        for f in [0usize, 131, 262] {
            let (a, b) = (orig[f].as_array().unwrap(), dec[f].as_array().unwrap());
            let (mut sum, mut n) = (0.0, 0);
            for k in 0..a.len() / 3 {
                if a[3 * k].is_null() || b[3 * k].is_null() {
                    continue;
                }
                sum += (0..3)
                    .map(|c| {
                        (a[3 * k + c].as_f64().unwrap() - b[3 * k + c].as_f64().unwrap()).powi(2)
                    })
                    .sum::<f64>();
                n += 1;
            }
            let rms = (sum / n as f64).sqrt();
            let said = errs[f].as_f64().unwrap();
            assert!((rms - said).abs() < 0.05, "frame {f}: {rms} vs {said}");
        }
    }
    let (s, v) = app
        .post_file(
            &format!("/v1/compress?tolerance_mm={}", tol * 5.0),
            "c3d/07_12.c3d",
        )
        .await;
    assert_eq!((s, code(&v)), (422, "invalid_parameter"));
    for t in ["NaN", "0.001", "1e-9", "0", "-1"] {
        let (s, v) = app
            .post_file(&format!("/v1/compress?tolerance_mm={t}"), "c3d/07_12.c3d")
            .await;
        assert_eq!((s, code(&v)), (422, "invalid_parameter"), "{t}: {v}");
    }
}
