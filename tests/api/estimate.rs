use crate::api::helpers::*;
use mocapdb::formats;

#[tokio::test]
async fn health_model_and_metrics_answer() {
    let app = spawn_app(Options::default()).await;
    let (s, v) = app.get_json("/healthz").await;
    assert_eq!((s, v["status"].as_str()), (200, Some("alive")));
    let (s, v) = app.get_json("/v1/model").await;
    assert_eq!(s, 200);
    assert_eq!(v["markers"].as_array().unwrap().len(), 41);
    assert!(v["leaves"].as_u64().unwrap() > 1);
    let text = app
        .client
        .get(app.url("/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        text.contains(
            "mocapdb_http_requests_total{method=\"GET\",route=\"/v1/model\",status=\"200\"} 1"
        ),
        "{text}"
    );
}

#[tokio::test]
async fn estimate_from_principal_markers_recovers_an_unseen_walk() {
    let app = spawn_app(Options::default()).await;
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let given = given_labels();
    let (s, v) = app
        .post_json("/v1/estimate", &frames_body(&take, &given, 0..100))
        .await;
    assert_eq!(s, 200, "{v}");
    let m = model();
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 100);
    // Compare the estimated non-given markers with the measured ones.
    let (mut se, mut n) = (0.0, 0);
    for (f, fr) in frames.iter().enumerate() {
        assert_eq!(fr["method"], "principal_map");
        assert!(fr["leaf"].as_u64().is_some());
        let pose = fr["pose"].as_array().unwrap();
        for (p, label) in m.labels.iter().enumerate() {
            if given.contains(label) {
                continue;
            }
            let tp = take.point_index(label).unwrap();
            if take.is_missing(f, tp) {
                continue;
            }
            let truth = take.position(f, tp);
            for a in 0..3 {
                se += (pose[3 * p + a].as_f64().unwrap() - truth[a] as f64).powi(2) / 3.0;
            }
            n += 1;
        }
    }
    let rms = (se / n as f64).sqrt();
    // Trained on a walk, a punch and a jump: an unseen brisk walk is estimated within a few cm.
    assert!(rms < 80.0, "RMS {rms} mm");
}

#[tokio::test]
async fn frames_with_gaps_are_filled_by_the_subspace_fit() {
    let app = spawn_app(Options::default()).await;
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let m = model();
    // Everything but one principal marker and two others.
    let drop = [
        m.principal_labels()[0].clone(),
        "LKNE".to_string(),
        "RELB".to_string(),
    ];
    let labels: Vec<String> = m
        .labels
        .iter()
        .filter(|l| !drop.contains(l))
        .cloned()
        .collect();
    let (s, v) = app
        .post_json("/v1/estimate", &frames_body(&take, &labels, 10..20))
        .await;
    assert_eq!(s, 200, "{v}");
    let lkne = m.labels.iter().position(|l| l == "LKNE").unwrap();
    for (k, fr) in v["frames"].as_array().unwrap().iter().enumerate() {
        assert_eq!(fr["method"], "subspace_fit");
        let truth = take.position(10 + k, take.point_index("LKNE").unwrap());
        let err: f64 = (0..3)
            .map(|a| (fr["pose"][3 * lkne + a].as_f64().unwrap() - truth[a] as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(err < 150.0, "frame {k}: LKNE off by {err} mm");
    }
}

#[tokio::test]
async fn bad_estimate_requests_get_4xx_naming_the_problem() {
    let app = spawn_app(Options {
        body_limit_bytes: 4096,
        ..Default::default()
    })
    .await;
    let cases = [
        (
            serde_json::json!({"labels": ["XX"], "frames": [[1, 2, 3]]}),
            422,
            "unknown_markers",
            "XX",
        ),
        (
            serde_json::json!({"labels": ["C7"], "frames": []}),
            422,
            "empty_take",
            "no frames",
        ),
        (
            serde_json::json!({"labels": ["C7"], "frames": [[1, 2, 3]]}),
            422,
            "missing_markers",
            "LFWT",
        ),
        (
            serde_json::json!({"labels": ["LFWT", "RFWT", "LBWT", "RBWT"], "frames": [[1, 2, 3]]}),
            400,
            "bad_request",
            "frame 0 has 3 values",
        ),
        (
            serde_json::json!({"labels": ["LFWT", "RFWT", "LBWT", "RBWT"], "frames": [[1e300, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]]}),
            422,
            "invalid_value",
            "LFWT",
        ),
        (
            serde_json::json!({"labels": ["C7", "C7"], "frames": [[1, 2, 3, 4, 5, 6]]}),
            422,
            "duplicate_marker",
            "C7",
        ),
        (
            serde_json::json!({"frames": [[1, 2, 3]]}),
            422,
            "invalid_json",
            "labels",
        ),
    ];
    for (body, status, want, mention) in cases {
        let (s, v) = app.post_json("/v1/estimate", &body).await;
        assert_eq!(s, status, "{body} -> {v}");
        assert_eq!(code(&v), want, "{body} -> {v}");
        let msg = v["error"]["message"].as_str().unwrap();
        assert!(msg.contains(mention), "{body} -> {msg}");
    }
    // Not JSON, the wrong content type, and a body over the limit.
    let r = app
        .client
        .post(app.url("/v1/estimate"))
        .header("content-type", "application/json")
        .body("{nope")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 400);
    let r = app
        .client
        .post(app.url("/v1/estimate"))
        .body("labels=C7")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 415);
    let big = serde_json::json!({"labels": ["C7"], "frames": vec![vec![1.0f32; 3]; 2000]});
    let r = app
        .client
        .post(app.url("/v1/estimate"))
        .json(&big)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 413);
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!(code(&v), "body_too_large");
    let (s, v) = app.get_json("/v1/nothing-here").await;
    assert_eq!((s, code(&v)), (404, "not_found"));
}

/// Binary frames as `openapi.yaml` lays them out (written here from the spec, not with the
/// service's encoder): `MCPF`, version 1, kind 1, frames, markers, fps, data offset, flags,
/// the labels, then little-endian f32 x, y, z per marker and frame (NaN = missing).
fn binary_frames(labels: &[String], fps: f64, rows: &[Vec<f32>]) -> Vec<u8> {
    let mut b = b"MCPF".to_vec();
    b.extend(1u16.to_le_bytes());
    b.extend(1u16.to_le_bytes());
    b.extend((rows.len() as u32).to_le_bytes());
    b.extend((labels.len() as u32).to_le_bytes());
    b.extend(fps.to_le_bytes());
    let text: usize = labels.iter().map(|l| 1 + l.len()).sum();
    let offset = (32 + text).div_ceil(4) * 4;
    b.extend((offset as u32).to_le_bytes());
    b.extend(0u32.to_le_bytes());
    for l in labels {
        b.push(l.len() as u8);
        b.extend(l.as_bytes());
    }
    b.resize(offset, 0);
    for r in rows {
        assert_eq!(r.len(), labels.len() * 3);
        for v in r {
            b.extend(v.to_le_bytes());
        }
    }
    b
}

/// An estimate answer in the binary layout, read by the spec.
struct Poses {
    labels: Vec<String>,
    fps: f64,
    /// Per frame, 3 per model marker.
    poses: Vec<Vec<f32>>,
    leaves: Vec<i32>,
    methods: Vec<u8>,
    /// The error block (flags bit 0): per frame, per model marker.
    errors: Vec<Vec<f32>>,
    mix: Vec<Vec<[u8; 3]>>,
    flags: Vec<Vec<u8>>,
}

fn read_poses(b: &[u8]) -> Poses {
    let u32_at = |i: usize| u32::from_le_bytes(b[i..i + 4].try_into().unwrap()) as usize;
    assert_eq!(&b[..4], b"MCPF");
    assert_eq!(u16::from_le_bytes([b[4], b[5]]), 1, "version");
    assert_eq!(u16::from_le_bytes([b[6], b[7]]), 2, "kind: poses");
    let (n, m) = (u32_at(8), u32_at(12));
    let fps = f64::from_le_bytes(b[16..24].try_into().unwrap());
    let offset = u32_at(24);
    // Flags: bit 0, the error block follows the methods.
    assert_eq!((offset % 4, u32_at(28)), (0, 1));
    let mut at = 32;
    let labels: Vec<String> = (0..m)
        .map(|_| {
            let len = b[at] as usize;
            at += 1 + len;
            String::from_utf8(b[at - len..at].to_vec()).unwrap()
        })
        .collect();
    assert!(at <= offset);
    let f32s: Vec<f32> = b[offset..offset + n * m * 12]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let leaves_at = offset + n * m * 12;
    let leaves: Vec<i32> = b[leaves_at..leaves_at + 4 * n]
        .chunks_exact(4)
        .map(|c| i32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let methods_at = leaves_at + 4 * n;
    let methods = b[methods_at..methods_at + n].to_vec();
    // Zeros up to a multiple of 4, then N·L f32 errors, N·L·3 u8 shares, N·L u8 flags.
    let e = (methods_at + n).div_ceil(4) * 4;
    assert!(b[methods_at + n..e].iter().all(|&x| x == 0));
    assert_eq!(b.len(), e + 8 * n * m, "the error block ends the answer");
    let errors: Vec<f32> = b[e..e + 4 * n * m]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let mix: Vec<[u8; 3]> = b[e + 4 * n * m..e + 7 * n * m]
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    let flags = &b[e + 7 * n * m..];
    Poses {
        labels,
        fps,
        poses: f32s.chunks(m * 3).map(<[f32]>::to_vec).collect(),
        leaves,
        methods,
        errors: errors.chunks(m).map(<[f32]>::to_vec).collect(),
        mix: mix.chunks(m).map(<[[u8; 3]]>::to_vec).collect(),
        flags: flags.chunks(m).map(<[u8]>::to_vec).collect(),
    }
}

/// The rows of a JSON estimate body (null as NaN).
fn json_rows(body: &serde_json::Value) -> Vec<Vec<f32>> {
    body["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().map_or(f32::NAN, |x| x as f32))
                .collect()
        })
        .collect()
}

/// 07_12's frames 0..60 of the given markers, with gaps: frames 5-9 lack a principal marker
/// (gap filling), frame 20 a root marker (filled from its trajectory), frame 59 a root marker
/// (undecided: a root is not extrapolated).
fn frames_with_gaps() -> (Vec<String>, serde_json::Value) {
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let given = given_labels();
    let mut body = frames_body(&take, &given, 0..60);
    let m = model();
    let principal = given
        .iter()
        .position(|l| *l == m.principal_labels()[0])
        .unwrap();
    let root = given
        .iter()
        .position(|l| *l == m.labels[m.root.points()[0]])
        .unwrap();
    for fr in 5..10 {
        for a in 0..3 {
            body["frames"][fr][3 * principal + a] = serde_json::Value::Null;
        }
    }
    body["frames"][20][3 * root] = serde_json::Value::Null;
    body["frames"][59][3 * root] = serde_json::Value::Null;
    (given, body)
}

async fn post_bytes(
    app: &TestApp,
    path: &str,
    content_type: &str,
    accept: Option<&str>,
    body: Vec<u8>,
) -> crate::client::Response {
    let mut r = app
        .client
        .post(app.url(path))
        .header("content-type", content_type);
    if let Some(a) = accept {
        r = r.header("accept", a);
    }
    r.body(body).send().await.unwrap()
}

/// Binary frames to the estimate, answered in the body's encoding.
async fn post_f32(app: &TestApp, body: Vec<u8>) -> crate::client::Response {
    post_bytes(app, "/v1/estimate", "application/octet-stream", None, body).await
}

/// Each JSON answer's frame against a binary one: leaf, method, the pose within the JSON's
/// 0.01 mm rounding (null where NaN), and how each sample was filled.
fn assert_same_estimate(json: &serde_json::Value, bin: &Poses) {
    let frames = json["frames"].as_array().unwrap();
    assert_eq!(frames.len(), bin.poses.len());
    let json_labels: Vec<String> = serde_json::from_value(json["labels"].clone()).unwrap();
    assert_eq!(json_labels, bin.labels);
    let codes = [
        "measured",
        "principal_map",
        "subspace_fit",
        "undecided",
        "filled",
    ];
    for (k, fr) in frames.iter().enumerate() {
        let low: Vec<u64> = fr["low_confidence"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap())
            .collect();
        for p in 0..bin.labels.len() {
            let (e, mix, flags) = (bin.errors[k][p], bin.mix[k][p], bin.flags[k][p]);
            match fr["expected_error_mm"][p].as_f64() {
                None => assert!(e.is_nan(), "frame {k} marker {p}: {e} where JSON has null"),
                Some(x) => assert!((x - e as f64).abs() <= 0.006, "frame {k} marker {p}"),
            }
            let json_mix = &fr["mix"][p];
            assert_eq!(json_mix.is_null(), flags & 2 == 0, "frame {k} marker {p}");
            if !json_mix.is_null() {
                // JSON to 0.01, binary to 1/255.
                for (c, share) in mix.iter().enumerate() {
                    let x = json_mix[c].as_f64().unwrap();
                    assert!((x - *share as f64 / 255.0).abs() <= 0.008, "frame {k} {p}");
                }
            }
            assert_eq!(low.contains(&(p as u64)), flags & 1 == 1, "frame {k} {p}");
        }
        assert_eq!(fr["method"], codes[bin.methods[k] as usize], "frame {k}");
        assert_eq!(
            fr["leaf"].as_i64().unwrap_or(-1),
            bin.leaves[k] as i64,
            "frame {k}"
        );
        for (i, v) in fr["pose"].as_array().unwrap().iter().enumerate() {
            let b = bin.poses[k][i];
            match v.as_f64() {
                None => assert!(b.is_nan(), "frame {k} value {i}: {b} where JSON has null"),
                Some(x) => assert!(
                    (x - b as f64).abs() <= 0.005 + 1e-3,
                    "frame {k} value {i}: JSON {x}, binary {b}"
                ),
            }
        }
    }
}

#[tokio::test]
async fn binary_estimate_answers_the_json_paths_numbers() {
    let app = spawn_app(Options::default()).await;
    let (given, body) = frames_with_gaps();
    let (s, json) = app.post_json("/v1/estimate", &body).await;
    assert_eq!(s, 200, "{json}");
    let methods: Vec<&str> = json["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["method"].as_str().unwrap())
        .collect();
    assert_eq!(methods[5], "filled");
    assert_eq!(methods[0], "principal_map");
    // The root's one-frame gaps are filled: carried by the markers rigid with it, inside the
    // take and at its last frame (where there is no trajectory to follow).
    let root = model().root.points()[0];
    assert_eq!(methods[59], "filled");
    assert_eq!(json["frames"][20]["mix"][root][1], 1.0);
    assert_eq!(json["frames"][59]["mix"][root][1], 1.0);
    let rows = json_rows(&body);
    let bin = binary_frames(&given, 120.0, &rows);

    // Binary in, binary out (no Accept: the body's own encoding).
    let r = post_f32(&app, bin.clone()).await;
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "application/octet-stream");
    let poses = read_poses(&r.bytes().await.unwrap());
    assert_eq!(poses.labels, model().labels);
    assert_eq!(poses.fps, 120.0);
    assert_same_estimate(&json, &poses);
    // Frame 59, whose root marker was missing at the take's end, is complete: the root was
    // carried by the markers rigid with it, then the frame estimated.
    assert!(poses.poses[59].iter().all(|v| v.is_finite()));

    // Binary in, JSON out: exactly the JSON path's answer.
    let r = post_bytes(
        &app,
        "/v1/estimate",
        "application/octet-stream",
        Some("application/json"),
        bin.clone(),
    )
    .await;
    assert_eq!(r.status(), 200);
    let from_binary: serde_json::Value = r.json().await.unwrap();
    assert_eq!(from_binary, json);

    // JSON in, binary out: the same bytes as binary in.
    let r = app
        .client
        .post(app.url("/v1/estimate"))
        .header("accept", "application/octet-stream")
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let from_json = r.bytes().await.unwrap();
    let r = post_bytes(&app, "/v1/estimate?format=f32", "text/plain", None, bin).await;
    assert_eq!(r.status(), 200);
    assert_eq!(from_json, r.bytes().await.unwrap());
}

#[tokio::test]
async fn c3d_in_c3d_out_matches_the_json_estimate() {
    let app = spawn_app(Options::default()).await;
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let given = given_labels();
    let mut part = take.select(&given).unwrap();
    part.positions_mm.truncate(80 * given.len() * 3);
    part.missing.truncate(80 * given.len());
    let c3d = formats::c3d::write(&part);
    let (s, json) = app
        .post_json("/v1/estimate", &frames_body(&take, &given, 0..80))
        .await;
    assert_eq!(s, 200, "{json}");
    for (path, ct) in [
        ("/v1/estimate?format=c3d", "application/octet-stream"),
        ("/v1/estimate", "application/vnd.c3d"),
    ] {
        let r = post_bytes(&app, path, ct, None, c3d.clone()).await;
        assert_eq!(r.status(), 200, "{path} {ct}");
        assert_eq!(r.headers()["content-type"], "application/octet-stream");
        let out = formats::c3d::parse("estimate.c3d", &r.bytes().await.unwrap()).unwrap();
        let m = model();
        assert_eq!(out.labels, m.labels);
        assert_eq!((out.frames(), out.fps), (80, take.fps));
        for (k, fr) in json["frames"].as_array().unwrap().iter().enumerate() {
            for (i, v) in fr["pose"].as_array().unwrap().iter().enumerate() {
                let x = v.as_f64().unwrap();
                let got = out.positions_mm[k * m.labels.len() * 3 + i] as f64;
                assert!(
                    (x - got).abs() <= 0.006,
                    "frame {k} value {i}: {x} vs {got}"
                );
            }
        }
    }
    // A C3D with a marker the model lacks is refused by name, as JSON is.
    let mut odd = part.clone();
    odd.labels[0] = "NOTAMARKER".into();
    let r = post_bytes(
        &app,
        "/v1/estimate?format=c3d",
        "application/octet-stream",
        None,
        formats::c3d::write(&odd),
    )
    .await;
    assert_eq!(r.status(), 422);
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!(code(&v), "unknown_markers", "{v}");
    // Not a C3D at all.
    let r = post_bytes(
        &app,
        "/v1/estimate?format=c3d",
        "application/octet-stream",
        None,
        vec![7; 600],
    )
    .await;
    assert_eq!(r.status(), 422);
}

/// A POST with a chunked body (no Content-Length), sent as `chunks`; with `finish` false the
/// body is left open, so an answer proves the service did not wait for it.
async fn post_chunked(
    app: &TestApp,
    path: &str,
    chunks: &[&[u8]],
    finish: bool,
) -> (u16, serde_json::Value) {
    let addr = app.base.trim_start_matches("http://").to_string();
    let mut req = format!(
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/octet-stream\r\n\
         Transfer-Encoding: chunked\r\nConnection: close\r\n\r\n"
    )
    .into_bytes();
    for c in chunks {
        req.extend(format!("{:x}\r\n", c.len()).bytes());
        req.extend_from_slice(c);
        req.extend(b"\r\n");
    }
    if finish {
        req.extend(b"0\r\n\r\n");
    }
    // A plain blocking socket (on a blocking thread): the test reads the answer as it comes.
    let (status, body) = tokio::task::spawn_blocking(move || {
        use std::io::{Read, Write};
        let mut s = std::net::TcpStream::connect(&addr).unwrap();
        s.set_read_timeout(Some(std::time::Duration::from_secs(20)))
            .unwrap();
        s.write_all(&req).unwrap();
        let mut out = Vec::new();
        let mut buf = [0u8; 8192];
        // Read the head and as much body as the head's Content-Length says.
        loop {
            let n = s.read(&mut buf).expect("the service answers");
            out.extend_from_slice(&buf[..n]);
            if let Some(end) = out.windows(4).position(|w| w == b"\r\n\r\n") {
                let head = String::from_utf8_lossy(&out[..end]).to_lowercase();
                let status: u16 = head[9..12].parse().unwrap();
                let len: usize = head
                    .lines()
                    .find_map(|l| l.strip_prefix("content-length:"))
                    .map(|v| v.trim().parse().unwrap())
                    .unwrap_or(0);
                if out.len() >= end + 4 + len {
                    return (status, out[end + 4..end + 4 + len].to_vec());
                }
            }
            assert!(n > 0, "connection closed before the answer");
        }
    })
    .await
    .unwrap();
    (status, serde_json::from_slice(&body).unwrap_or_default())
}

#[tokio::test]
async fn bad_binary_bodies_get_4xx_naming_the_problem() {
    let app = spawn_app(Options {
        body_limit_bytes: 1 << 20,
        request_memory: 64 << 20,
        ..Default::default()
    })
    .await;
    let given = given_labels();
    let row = |v: f32| vec![v; given.len() * 3];
    let mut root_frame = row(0.0);
    root_frame[0] = 1.0;
    let good = binary_frames(&given, 120.0, &[root_frame.clone(), root_frame.clone()]);
    let with_value = |v: f32| {
        let mut r = root_frame.clone();
        r[4] = v;
        binary_frames(&given, 120.0, &[r])
    };
    let mut header = good[..good.len() - 2 * given.len() * 12].to_vec();
    let mut bad_flags = good.clone();
    bad_flags[28] = 1;
    let c3d = {
        let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
        formats::c3d::write(&take.select(&given).unwrap())
    };
    let root = model().labels[model().root.points()[0]].clone();
    let no_root: Vec<String> = given.iter().filter(|l| **l != root).cloned().collect();
    // (body, status, code, a word of the message); each with a matching Content-Length.
    let cases: Vec<(Vec<u8>, u16, &str, &str)> = vec![
        (
            good[..10].to_vec(),
            400,
            "invalid_binary",
            "inside the binary header",
        ),
        (c3d, 400, "invalid_binary", "?format=c3d"),
        (
            br#"{"labels": []}"#.to_vec(),
            400,
            "invalid_binary",
            "application/json",
        ),
        (bad_flags, 400, "invalid_binary", "flags"),
        (
            binary_frames(&["XX".to_string()], 120.0, &[row(0.0)[..3].to_vec()]),
            422,
            "unknown_markers",
            "XX",
        ),
        (
            binary_frames(&no_root, 120.0, &[vec![0.0; no_root.len() * 3]]),
            422,
            "missing_markers",
            &root,
        ),
        (
            binary_frames(&given, 120.0, &[]),
            422,
            "empty_take",
            "no frames",
        ),
        (
            binary_frames(&given, f64::NAN, &[root_frame.clone()]),
            422,
            "invalid_fps",
            "fps",
        ),
        (with_value(f32::INFINITY), 422, "invalid_value", &given[1]),
        (with_value(2e7), 422, "invalid_value", &given[1]),
        (
            binary_frames(
                &[given.clone(), model().labels.clone()].concat(),
                120.0,
                &[],
            ),
            422,
            "invalid_binary",
            "more than the model's",
        ),
    ];
    for (body, status, want, mention) in cases {
        let r = post_f32(&app, body).await;
        let s = r.status().as_u16();
        let v: serde_json::Value = r.json().await.unwrap();
        assert_eq!((s, code(&v)), (status, want), "{v}");
        assert!(
            v["error"]["message"].as_str().unwrap().contains(mention),
            "{v}"
        );
    }
    // NaN is a missing marker, allowed: that frame is gap-filled.
    let r = post_f32(&app, with_value(f32::NAN)).await;
    assert_eq!(r.status(), 200);
    assert_eq!(read_poses(&r.bytes().await.unwrap()).methods, vec![2]);

    // A Content-Length that is not what the header declares: one frame short, or a byte over.
    for cut in [given.len() * 12, 1] {
        let short = good[..good.len() - cut].to_vec();
        let r = post_f32(&app, short).await;
        assert_eq!(r.status(), 400);
        let v: serde_json::Value = r.json().await.unwrap();
        assert!(
            v["error"]["message"]
                .as_str()
                .unwrap()
                .contains("Content-Length"),
            "{v}"
        );
    }
    // Without a Content-Length: a truncated, a misaligned and a too-long body.
    let frame = given.len() * 12;
    let (s, v) = post_chunked(&app, "/v1/estimate", &[&good[..good.len() - frame]], true).await;
    assert_eq!((s, code(&v)), (400, "invalid_binary"), "{v}");
    assert!(
        v["error"]["message"]
            .as_str()
            .unwrap()
            .contains("1 whole frames of the 2"),
        "{v}"
    );
    let (s, v) = post_chunked(&app, "/v1/estimate", &[&good[..good.len() - 3]], true).await;
    assert!(
        v["error"]["message"]
            .as_str()
            .unwrap()
            .contains("misaligned"),
        "{v}"
    );
    assert_eq!(s, 400);
    let (s, v) = post_chunked(&app, "/v1/estimate", &[&good, &[0; 4]], true).await;
    assert_eq!(s, 400);
    assert!(
        v["error"]["message"]
            .as_str()
            .unwrap()
            .contains("longer than"),
        "{v}"
    );
    // The whole body chunked in pieces (header split mid-label) is read as sent.
    let (s, _) = post_chunked(
        &app,
        "/v1/estimate",
        &[&good[..7], &good[7..40], &good[40..]],
        true,
    )
    .await;
    assert_eq!(s, 200);

    // A header declaring more frames than the budget holds is refused from the header alone,
    // the body left unsent.
    header[8..12].copy_from_slice(&1_000_000u32.to_le_bytes());
    let (s, v) = post_chunked(&app, "/v1/estimate", &[&header], false).await;
    assert_eq!((s, code(&v)), (413, "over_memory_budget"), "{v}");
    let fit: usize = v["error"]["message"]
        .as_str()
        .unwrap()
        .split("about ")
        .nth(2)
        .and_then(|s| s.split(' ').next())
        .unwrap()
        .parse()
        .unwrap();
    // The frames it names fit the budget (the body limit aside): they are admitted.
    header[8..12].copy_from_slice(&(fit as u32).to_le_bytes());
    let (s, v) = post_chunked(&app, "/v1/estimate", &[&header], false).await;
    assert_eq!((s, code(&v)), (413, "body_too_large"), "{v}");
    header[8..12].copy_from_slice(&(fit as u32 + 1).to_le_bytes());
    let (s, v) = post_chunked(&app, "/v1/estimate", &[&header], false).await;
    assert_eq!((s, code(&v)), (413, "over_memory_budget"), "{v}");
}

#[tokio::test]
async fn binary_estimates_wait_for_a_heavy_slot() {
    let app = spawn_app(Options {
        heavy_permits: 1,
        timeout: std::time::Duration::from_secs(1),
        ..Default::default()
    })
    .await;
    let (given, body) = frames_with_gaps();
    let bin = binary_frames(&given, 120.0, &json_rows(&body));
    let held = app.heavy.clone().acquire_owned().await.unwrap();
    let r = post_f32(&app, bin.clone()).await;
    assert_eq!(r.status(), 503);
    assert!(r.headers().contains_key("retry-after"));
    drop(held);
    let r = post_f32(&app, bin).await;
    assert_eq!(r.status(), 200);
}

#[tokio::test]
async fn estimates_are_held_to_the_takes_bone_lengths_unless_asked_not_to() {
    let app = spawn_app(Options::default()).await;
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let given = given_labels();
    let body = frames_body(&take, &given, 0..200);
    let (s, v) = app.get_json("/v1/model").await;
    assert_eq!(s, 200);
    let m = model();
    let bones: Vec<(usize, usize)> = v["rigid_bones"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| {
            let at = |k: usize| {
                m.labels
                    .iter()
                    .position(|l| l == b[k].as_str().unwrap())
                    .unwrap()
            };
            (at(0), at(1))
        })
        .collect();
    assert_eq!(bones.len(), m.rigid.bones.len());
    assert!(
        !bones.is_empty(),
        "the C3D sample holds some marker pairs rigid"
    );
    // Per answer: the worst spread (max - min over the frames) of a held bone with a free end.
    let spread = |v: &serde_json::Value| -> f64 {
        let frames = v["frames"].as_array().unwrap();
        let given_idx: Vec<usize> = given
            .iter()
            .map(|l| m.labels.iter().position(|x| x == l).unwrap())
            .collect();
        bones
            .iter()
            .filter(|(a, b)| !(given_idx.contains(a) && given_idx.contains(b)))
            .map(|&(a, b)| {
                let l: Vec<f64> = frames
                    .iter()
                    .map(|fr| {
                        let p = fr["pose"].as_array().unwrap();
                        (0..3)
                            .map(|k| {
                                (p[3 * a + k].as_f64().unwrap() - p[3 * b + k].as_f64().unwrap())
                                    .powi(2)
                            })
                            .sum::<f64>()
                            .sqrt()
                    })
                    .collect();
                l.iter().cloned().fold(f64::MIN, f64::max)
                    - l.iter().cloned().fold(f64::MAX, f64::min)
            })
            .fold(0.0, f64::max)
    };
    let (s, held) = app.post_json("/v1/estimate", &body).await;
    assert_eq!(s, 200, "{held}");
    let (s, free) = app.post_json("/v1/estimate?bone_lengths=off", &body).await;
    assert_eq!(s, 200, "{free}");
    let (h, f) = (spread(&held), spread(&free));
    // Held, not exact: a marker between two given ones cannot always meet both lengths, and
    // the projection makes a few passes (rigid::PASSES), not until it converges.
    assert!(
        h < 15.0 && f > 5.0 * h,
        "held bones vary by {h} mm over the frames, {f} not held"
    );
    let (s, v) = app
        .post_json("/v1/estimate?bone_lengths=sometimes", &body)
        .await;
    assert_eq!((s, code(&v)), (422, "invalid_parameter"), "{v}");
}

#[tokio::test]
async fn a_measured_marker_beside_the_principal_ones_holds_its_bones_too() {
    let app = spawn_app(Options::default()).await;
    let take = formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let m = model();
    let mut given = given_labels();
    // A rigid bone with neither end given: send one end as measured, estimate the other.
    let bone = m
        .rigid
        .bones
        .iter()
        .find(|b| {
            !given.contains(&m.labels[b.a as usize]) && !given.contains(&m.labels[b.b as usize])
        })
        .expect("a bone between two markers that are not given");
    let (a, b) = (bone.a as usize, bone.b as usize);
    given.push(m.labels[a].clone());
    let body = frames_body(&take, &given, 0..200);
    let lengths = |v: &serde_json::Value| -> Vec<f64> {
        v["frames"]
            .as_array()
            .unwrap()
            .iter()
            .map(|fr| {
                let p = fr["pose"].as_array().unwrap();
                let c = |i: usize| p[i].as_f64().unwrap();
                (0..3)
                    .map(|k| (c(3 * a + k) - c(3 * b + k)).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .collect()
    };
    let spread = |l: &[f64]| {
        l.iter().cloned().fold(f64::MIN, f64::max) - l.iter().cloned().fold(f64::MAX, f64::min)
    };
    let (s, held) = app.post_json("/v1/estimate", &body).await;
    assert_eq!(s, 200, "{held}");
    let (s, free) = app.post_json("/v1/estimate?bone_lengths=off", &body).await;
    assert_eq!(s, 200, "{free}");
    let (h, f) = (spread(&lengths(&held)), spread(&lengths(&free)));
    assert!(
        h * 3.0 < f,
        "{} - {}: held varies by {h} mm, not held by {f}",
        m.labels[a],
        m.labels[b]
    );
    // The measured marker is answered as measured.
    let tp = take.point_index(&m.labels[a]).unwrap();
    let truth = take.position(10, tp);
    let pose = held["frames"][10]["pose"].as_array().unwrap();
    assert!((pose[3 * a].as_f64().unwrap() - truth[0] as f64).abs() < 0.01);
}

/// 07_12 (a walk the model never saw) over the model's markers, and a copy with `label`
/// blanked over `frames`: a gap where the truth is known.
fn blanked(
    label: &str,
    frames: std::ops::Range<usize>,
) -> (mocapdb::take::Take, mocapdb::take::Take) {
    let m = model();
    let truth = formats::load(&sample("c3d/07_12.c3d"))
        .unwrap()
        .select(&m.labels)
        .unwrap();
    let p = truth.point_index(label).unwrap();
    let mut gappy = truth.clone();
    let points = gappy.points();
    for fr in frames {
        gappy.missing[fr * points + p] = true;
    }
    (truth, gappy)
}

/// RMS distance (mm) of `pose(fr)` from the truth's marker `p` over `frames`.
fn rms_of(
    truth: &mocapdb::take::Take,
    p: usize,
    frames: std::ops::Range<usize>,
    pose: impl Fn(usize) -> [f64; 3],
) -> f64 {
    let n = frames.len() as f64;
    let se: f64 = frames
        .map(|fr| {
            let (a, b) = (pose(fr), truth.position(fr, p));
            (0..3).map(|k| (a[k] - b[k] as f64).powi(2)).sum::<f64>()
        })
        .sum();
    (se / n).sqrt()
}

/// A spline fills a tenth of a second of walking within a few mm (the issue's table: 4.6); the
/// per-frame estimate, before the filler, missed by tens of mm.
const SHORT_GAP_BOUND_MM: f64 = 10.0;

#[tokio::test]
async fn a_short_gap_is_filled_near_the_truth_alike_in_json_f32_and_c3d() {
    let app = spawn_app(Options::default()).await;
    let m = model();
    let gap = 100..112; // 0.1 s at 120 Hz, in a non-root marker
    let (truth, gappy) = blanked("LKNE", gap.clone());
    let p = truth.point_index("LKNE").unwrap();
    assert!(!m.root.points().contains(&p));
    let n = truth.frames();
    let body = frames_body(&gappy, &m.labels, 0..n);
    let (s, json) = app.post_json("/v1/estimate", &body).await;
    assert_eq!(s, 200, "{json}");
    let frames = json["frames"].as_array().unwrap();
    let at = |fr: usize| -> [f64; 3] {
        [0, 1, 2].map(|k| frames[fr]["pose"][3 * p + k].as_f64().unwrap())
    };
    for fr in gap.clone() {
        let f = &frames[fr];
        assert_eq!(f["method"], "filled", "frame {fr}");
        let e = f["expected_error_mm"][p].as_f64().unwrap();
        assert!(e.is_finite() && e > 0.0, "frame {fr}: expected {e} mm");
        let mix: Vec<f64> = (0..3).map(|k| f["mix"][p][k].as_f64().unwrap()).collect();
        assert!((mix.iter().sum::<f64>() - 1.0).abs() < 0.02, "{mix:?}");
        // The frame's measured markers say so.
        assert_eq!(f["expected_error_mm"][0], 0.0);
        assert!(f["mix"][0].is_null());
    }
    assert_eq!(frames[99]["method"], "measured");
    let gaps = json["gaps"].as_array().unwrap();
    assert!(
        gaps.iter().any(|g| g["marker"] == "LKNE"
            && g["start"] == 100
            && g["frames"] == 12
            && g["kind"] == "interior"),
        "{gaps:?}"
    );
    let rms = rms_of(&truth, p, gap.clone(), at);
    let old = mocapdb::estimate::complete(&m, &gappy).unwrap().take;
    let old_rms = rms_of(&truth, p, gap.clone(), |fr| {
        old.position(fr, p).map(|v| v as f64)
    });
    eprintln!("LKNE 0.1 s gap: filled RMS {rms:.1} mm; the per-frame estimate {old_rms:.1} mm");
    assert!(rms < SHORT_GAP_BOUND_MM, "filled RMS {rms} mm");
    // The bound tells the two apart: the per-frame estimate misses it.
    assert!(old_rms > SHORT_GAP_BOUND_MM, "per-frame RMS {old_rms} mm");
    // No pop: the step at each edge of the gap (first filled sample minus last measured one,
    // last filled minus first measured) is within twice the truth's own step there (at least
    // 1 mm).
    for (i, j) in [(gap.start - 1, gap.start), (gap.end - 1, gap.end)] {
        let d = |a: [f64; 3], b: [f64; 3]| -> f64 {
            (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
        };
        let t = |fr: usize| truth.position(fr, p).map(|v| v as f64);
        let (step, own) = (d(at(i), at(j)), d(t(i), t(j)).max(1.0));
        eprintln!("LKNE edge {i}-{j}: step {step:.2} mm, the truth's {own:.2} mm");
        assert!(
            step <= 2.0 * own,
            "edge {i}-{j}: step {step:.2} mm, own {own:.2} mm"
        );
    }

    // Binary frames in, binary out: the same numbers, and the error block says the same.
    let bin = binary_frames(&m.labels, truth.fps, &json_rows(&body));
    let r = post_f32(&app, bin).await;
    assert_eq!(r.status(), 200);
    let poses = read_poses(&r.bytes().await.unwrap());
    assert_same_estimate(&json, &poses);
    assert_eq!(poses.methods[105], 4);
    assert_eq!(
        poses.flags[105][p], 2,
        "estimated, not a low-confidence guess"
    );
    assert_eq!((poses.flags[105][0], poses.errors[105][0]), (0, 0.0));

    // C3D in, C3D out: the same positions, the expected errors as residuals.
    let r = post_bytes(
        &app,
        "/v1/estimate?format=c3d",
        "application/octet-stream",
        None,
        formats::c3d::write(&gappy),
    )
    .await;
    assert_eq!(r.status(), 200);
    let bytes = r.bytes().await.unwrap();
    let out = formats::c3d::parse("estimate.c3d", &bytes).unwrap();
    let residuals = formats::c3d::residuals("estimate.c3d", &bytes).unwrap();
    let mm = out.points();
    for fr in [99, 100, 105, 111, 112] {
        for k in 0..3 {
            let x = frames[fr]["pose"][3 * p + k].as_f64().unwrap();
            assert!(
                (x - out.position(fr, p)[k] as f64).abs() <= 0.006,
                "frame {fr}"
            );
        }
        let want = frames[fr]["expected_error_mm"][p].as_f64().unwrap();
        let got = residuals[fr * mm + p] as f64;
        assert!(
            (want - got).abs() <= 0.006,
            "frame {fr}: residual {got}, JSON {want}"
        );
    }
    assert!(residuals[105 * mm + p] > 0.0);
    assert_eq!(residuals[105 * mm], 0.0, "a measured sample");
}

#[tokio::test]
async fn a_marker_jumping_metres_is_refused_by_name_unless_jumps_are_allowed() {
    let app = spawn_app(Options::default()).await;
    let m = model();
    let (_, mut gappy) = blanked("LKNE", 50..62);
    let q = gappy.point_index("RELB").unwrap();
    let i = (80 * gappy.points() + q) * 3;
    gappy.positions_mm[i] += 3000.0;
    let body = frames_body(&gappy, &m.labels, 0..120);
    let (s, v) = app.post_json("/v1/estimate", &body).await;
    assert_eq!((s, code(&v)), (422, "impossible_samples"), "{v}");
    let msg = v["error"]["message"].as_str().unwrap();
    assert!(
        msg.contains("RELB") && msg.contains("frame 80") && msg.contains("allow_jumps"),
        "{msg}"
    );
    // The same from binary frames.
    let r = post_f32(&app, binary_frames(&m.labels, 120.0, &json_rows(&body))).await;
    assert_eq!(r.status(), 422);
    let (s, v) = app.post_json("/v1/estimate?allow_jumps=true", &body).await;
    assert_eq!(s, 200, "{v}");
    let lkne = m.labels.iter().position(|l| l == "LKNE").unwrap();
    assert_eq!(v["frames"][55]["method"], "filled");
    assert!(v["frames"][55]["pose"][3 * lkne].is_number());
    let (s, v) = app.post_json("/v1/estimate?allow_jumps=maybe", &body).await;
    assert_eq!((s, code(&v)), (422, "invalid_parameter"), "{v}");
}
