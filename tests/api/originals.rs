//! Originals: each upload's bytes kept with its take, served as they came
//! (`GET /v1/takes/{id}/original`, hash and content type), parsed again for
//! `frames?exact=true` (equal to importing the same bytes, where the default frames are within
//! ε), summarised in the take listings; takes without one (kept off, or stored before
//! originals were) answer 404 `no_original` saying why; an original over the request budget
//! is refused before it is decompressed; a delete removes it.

use crate::api::helpers::*;
use mocapdb::formats::Kind;
use mocapdb::import::{self, ImportOptions};
use mocapdb::model::Model;
use mocapdb::take::Take;
use sha2::{Digest, Sha256};
use std::path::Path;
use std::sync::Arc;

fn sha256(b: &[u8]) -> String {
    Sha256::digest(b)
        .iter()
        .map(|x| format!("{x:02x}"))
        .collect()
}

struct Raw {
    status: u16,
    headers: crate::client::header::HeaderMap,
    body: Vec<u8>,
}

impl Raw {
    fn header(&self, name: &str) -> &str {
        self.headers
            .get(name)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
    }

    fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap()
    }
}

async fn get_raw(app: &TestApp, path: &str) -> Raw {
    let r = app.client.get(app.url(path)).send().await.unwrap();
    Raw {
        status: r.status().as_u16(),
        headers: r.headers().clone(),
        body: r.bytes().await.unwrap().to_vec(),
    }
}

async fn post(app: &TestApp, path: &str, body: Vec<u8>, json: bool) -> serde_json::Value {
    let mut r = app.client.post(app.url(path)).body(body);
    if json {
        r = r.header("content-type", "application/json");
    }
    let r = r.send().await.unwrap();
    let s = r.status().as_u16();
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!(s, 201, "{v}");
    v
}

async fn post_asf_amc(app: &TestApp, name: &str, asf: &[u8], amc: &[u8]) -> serde_json::Value {
    let form = crate::client::multipart::Form::new()
        .part("asf", crate::client::multipart::Part::bytes(asf.to_vec()))
        .part("amc", crate::client::multipart::Part::bytes(amc.to_vec()));
    let r = app
        .client
        .post(app.url(&format!("/v1/takes?name={name}")))
        .multipart(form)
        .send()
        .await
        .unwrap();
    let s = r.status().as_u16();
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!(s, 201, "{v}");
    v
}

/// The rows a frames answer gives for `take` (over the model's markers, 0.01 mm).
fn rows_of(take: &Take) -> Vec<Vec<Option<f32>>> {
    let m = take.labels.len();
    (0..take.frames())
        .map(|f| {
            (0..3 * m)
                .map(|i| {
                    (!take.missing[f * m + i / 3])
                        .then(|| (take.positions_mm[f * m * 3 + i] * 100.0).round() / 100.0)
                })
                .collect()
        })
        .collect()
}

fn rows_in(v: &serde_json::Value) -> Vec<Vec<Option<f32>>> {
    v["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().map(|x| x as f32))
                .collect()
        })
        .collect()
}

/// Largest per-frame RMS per-marker distance (mm) between two row sets, over the markers
/// present in both; and whether their missing markers agree.
fn max_frame_rms(a: &[Vec<Option<f32>>], b: &[Vec<Option<f32>>]) -> f64 {
    assert_eq!(a.len(), b.len());
    let mut worst = 0f64;
    for (ra, rb) in a.iter().zip(b) {
        let (mut sum, mut n) = (0f64, 0usize);
        for (pa, pb) in ra.chunks(3).zip(rb.chunks(3)) {
            if let (Some(_), Some(_)) = (pa[0], pb[0]) {
                sum += (0..3)
                    .map(|k| (pa[k].unwrap() as f64 - pb[k].unwrap() as f64).powi(2))
                    .sum::<f64>();
                n += 1;
            }
        }
        if n > 0 {
            worst = worst.max((sum / n as f64).sqrt());
        }
    }
    worst
}

/// The original of take `id` is `parts` byte for byte (one part: the file itself), with the
/// content type, file name and hash; the take's summaries describe it.
async fn check_original(
    app: &TestApp,
    id: u64,
    name: &str,
    format: &str,
    content_type: &str,
    parts: &[(&str, &[u8])],
) {
    let r = get_raw(app, &format!("/v1/takes/{id}/original")).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let total: usize = parts.iter().map(|p| p.1.len()).sum();
    let sha = if let [(_, file)] = parts {
        assert_eq!(r.body, *file, "{format}: the bytes as uploaded");
        assert_eq!(r.header("content-type"), content_type);
        assert_eq!(
            r.header("content-disposition"),
            format!("attachment; filename=\"{name}.{format}\"")
        );
        sha256(file)
    } else {
        // ASF/AMC: multipart/mixed, one part per file.
        let ct = r.header("content-type").to_string();
        assert!(ct.starts_with("multipart/mixed; boundary="), "{ct}");
        let boundary = ct
            .split("boundary=")
            .nth(1)
            .unwrap()
            .trim_matches('"')
            .to_string();
        let got = split_multipart(&r.body, &boundary);
        assert_eq!(got.len(), parts.len());
        let mut h = Sha256::new();
        for ((name_got, headers, body), (part, bytes)) in got.iter().zip(parts) {
            assert_eq!(name_got, part);
            assert_eq!(body, bytes, "part {part}: the bytes as uploaded");
            assert!(
                headers.contains(&format!("X-Content-SHA256: {}", sha256(bytes))),
                "{headers}"
            );
            assert!(
                headers.contains(&format!("filename=\"{name}.{part}\"")),
                "{headers}"
            );
            h.update(part.as_bytes());
            h.update([0]);
            h.update(Sha256::digest(bytes));
            // One part alone.
            let one = get_raw(app, &format!("/v1/takes/{id}/original?part={part}")).await;
            assert_eq!(one.status, 200);
            assert_eq!(one.body, *bytes);
            assert_eq!(one.header("x-content-sha256"), sha256(bytes));
            assert_eq!(
                one.header("content-disposition"),
                format!("attachment; filename=\"{name}.{part}\"")
            );
        }
        h.finalize()
            .iter()
            .map(|x| format!("{x:02x}"))
            .collect::<String>()
    };
    assert_eq!(r.header("x-content-sha256"), sha);
    let (s, t) = app.get_json(&format!("/v1/takes/{id}")).await;
    assert_eq!(s, 200);
    let o = &t["original"];
    assert_eq!(o["format"], format, "{t}");
    assert_eq!(o["bytes"].as_u64(), Some(total as u64), "{t}");
    assert_eq!(o["sha256"], sha.as_str(), "{t}");
    let stored = o["stored_bytes"].as_u64().unwrap();
    assert!(stored > 0 && stored < total as u64, "compressed: {t}");
    let (_, list) = app.get_json("/v1/takes?limit=1000").await;
    let listed = list["takes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|x| x["id"].as_u64() == Some(id))
        .unwrap();
    assert_eq!(listed["original"], *o);
    // A part this original does not have.
    let bad = get_raw(app, &format!("/v1/takes/{id}/original?part=nope")).await;
    assert_eq!(bad.status, 422);
    assert_eq!(code(&bad.json()), "invalid_parameter");
}

/// (part name, its headers, its bytes) of a multipart body.
fn split_multipart(body: &[u8], boundary: &str) -> Vec<(String, String, Vec<u8>)> {
    let delim = format!("--{boundary}");
    let mut out = Vec::new();
    let mut rest = body;
    let find = |hay: &[u8], n: &[u8]| hay.windows(n.len()).position(|w| w == n);
    let start = find(rest, delim.as_bytes()).unwrap();
    rest = &rest[start + delim.len()..];
    while !rest.starts_with(b"--") {
        rest = rest.strip_prefix(b"\r\n").unwrap();
        let end_headers = find(rest, b"\r\n\r\n").unwrap();
        let headers = String::from_utf8(rest[..end_headers].to_vec()).unwrap();
        let content = &rest[end_headers + 4..];
        let next = find(content, format!("\r\n{delim}").as_bytes()).unwrap();
        let name = headers
            .split("name=\"")
            .nth(1)
            .unwrap()
            .split('"')
            .next()
            .unwrap()
            .to_string();
        out.push((name, headers, content[..next].to_vec()));
        rest = &content[next + 2 + delim.len()..];
    }
    out
}

/// `frames?exact=true` is `expected` (the same bytes imported here) to the 0.01 mm the answer
/// prints, in every format; the default frames are within the model's ε of it and differ.
async fn check_exact(app: &TestApp, m: &Model, id: u64, expected: &Take) {
    let want = rows_of(&expected.select(&m.labels).unwrap());
    let (s, exact) = app
        .get_json(&format!("/v1/takes/{id}/frames?exact=true"))
        .await;
    assert_eq!(s, 200, "{exact}");
    let got = rows_in(&exact);
    assert_eq!(got.len(), want.len());
    assert!(got == want, "take {id}: exact frames are the parsed file");
    let (s, decoded) = app.get_json(&format!("/v1/takes/{id}/frames")).await;
    assert_eq!(s, 200);
    let decoded = rows_in(&decoded);
    let err = max_frame_rms(&decoded, &want);
    assert!(
        err <= m.params.tolerance_mm + 0.02,
        "decoded within ε: {err} mm"
    );
    assert!(
        decoded != want,
        "the default frames are the compressed ones, not the original"
    );
    // Their entity tags differ: a client holding the decoded frames does not get a 304 for
    // the exact ones, and the exact ones' own tag is answered 304.
    let tagged = |exact: bool, tag: Option<String>| {
        let mut r = app
            .client
            .get(app.url(&format!("/v1/takes/{id}/frames?exact={exact}")));
        if let Some(t) = tag {
            r = r.header("if-none-match", t);
        }
        r.send()
    };
    let etag = |r: &crate::client::Response| r.headers()["etag"].to_str().unwrap().to_string();
    let decoded_tag = etag(&tagged(false, None).await.unwrap());
    let exact_tag = etag(&tagged(true, None).await.unwrap());
    assert_ne!(decoded_tag, exact_tag);
    let r = tagged(true, Some(decoded_tag)).await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let r = tagged(true, Some(exact_tag)).await.unwrap();
    assert_eq!(r.status().as_u16(), 304);
    // The other formats and parameters go the same way with the original as the source.
    let n = want.len();
    let (s, part) = app
        .get_json(&format!(
            "/v1/takes/{id}/frames?exact=true&from=2&to={}",
            n - 1
        ))
        .await;
    assert_eq!(s, 200);
    assert!(rows_in(&part) == want[2..n - 1]);
    let c3d = get_raw(app, &format!("/v1/takes/{id}/frames?exact=true&format=c3d")).await;
    assert_eq!(c3d.status, 200);
    let back = mocapdb::formats::c3d::parse("back", &c3d.body).unwrap();
    let back = rows_of(&back.select(&m.labels).unwrap());
    assert!(max_frame_rms(&back, &want) < 0.02);
    let csv = get_raw(app, &format!("/v1/takes/{id}/frames?exact=true&format=csv")).await;
    let csv_decoded = get_raw(app, &format!("/v1/takes/{id}/frames?format=csv")).await;
    assert_eq!(csv.status, 200);
    assert_eq!(
        String::from_utf8_lossy(&csv.body).lines().count(),
        n + 1,
        "a header and a row per frame"
    );
    assert_ne!(csv.body, csv_decoded.body);
}

#[tokio::test]
async fn c3d_and_json_uploads_come_back_byte_for_byte_and_exact() {
    let m = model();
    let app = spawn_app(Options::default()).await;
    let bytes = std::fs::read(sample("c3d/07_12.c3d")).unwrap();
    let v = post(&app, "/v1/takes?name=walk", bytes.clone(), false).await;
    let id = v["id"].as_u64().unwrap();
    check_original(
        &app,
        id,
        "walk",
        "c3d",
        "application/octet-stream",
        &[("file", &bytes)],
    )
    .await;
    let opts = ImportOptions::for_model(&m);
    let imported = import::parse_bytes(Kind::C3d, "walk", &bytes, &opts)
        .unwrap()
        .take;
    check_exact(&app, &m, id, &imported).await;

    // JSON frames: kept as the body was sent (not re-serialised).
    let take = imported.select(&m.labels).unwrap();
    let body = serde_json::to_vec_pretty(&frames_body(&take, &m.labels, 0..120)).unwrap();
    let v = post(&app, "/v1/takes?name=jwalk", body.clone(), true).await;
    let jid = v["id"].as_u64().unwrap();
    check_original(
        &app,
        jid,
        "jwalk",
        "json",
        "application/json",
        &[("file", &body)],
    )
    .await;
    let sent: serde_json::Value = serde_json::from_slice(&body).unwrap();
    let (_, exact) = app
        .get_json(&format!("/v1/takes/{jid}/frames?exact=true"))
        .await;
    let want: Vec<Vec<Option<f32>>> = rows_in(&sent)
        .into_iter()
        .map(|r| {
            r.into_iter()
                .map(|x| x.map(|x| (x * 100.0).round() / 100.0))
                .collect()
        })
        .collect();
    assert!(rows_in(&exact) == want, "exact JSON frames are those sent");
    // A compact body naming a few of the model's markers is read again as it was sent (its
    // re-reading is bounded by its size, not charged the ingest work of every model marker).
    let few = given_labels();
    let body = serde_json::to_vec(&frames_body(&take, &few, 0..120)).unwrap();
    let v = post(&app, "/v1/takes?name=few", body, true).await;
    let (s, exact) = app
        .get_json(&format!("/v1/takes/{}/frames?exact=true", v["id"]))
        .await;
    assert_eq!(s, 200, "{exact}");
    let rows = rows_in(&exact);
    assert_eq!(rows.len(), 120);
    for (f, row) in rows.iter().enumerate() {
        for (k, l) in m.labels.iter().enumerate() {
            let p = take.point_index(l).unwrap();
            let want = if few.contains(l) && !take.is_missing(f, p) {
                take.position(f, p)
                    .map(|v| Some((v * 100.0).round() / 100.0))
            } else {
                [None; 3]
            };
            assert_eq!(row[3 * k..3 * k + 3], want, "frame {f}, {l}");
        }
    }

    // An unnamed upload's original is named after the name it was given.
    let v = post(&app, "/v1/takes", bytes.clone(), false).await;
    let r = get_raw(&app, &format!("/v1/takes/{}/original", v["id"])).await;
    assert_eq!(
        r.header("content-disposition"),
        format!(
            "attachment; filename=\"{}.c3d\"",
            v["name"].as_str().unwrap()
        )
    );

    // A delete takes the original with the take.
    let before = app.index.get().store().stats().unwrap().original_bytes;
    let r = app
        .client
        .delete(app.url(&format!("/v1/takes/{id}")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 204);
    let gone = get_raw(&app, &format!("/v1/takes/{id}/original")).await;
    assert_eq!((gone.status, code(&gone.json())), (404, "not_found"));
    let store = app.index.get().store().clone();
    assert_eq!(store.original(id as u32).unwrap(), None);
    assert!(store.stats().unwrap().original_bytes < before);
}

#[tokio::test]
async fn bvh_and_asf_amc_uploads_come_back_byte_for_byte_and_exact() {
    let m = crate::api::studio::canonical_model();
    let app = spawn_app(Options {
        model: Some(m.clone()),
        ..Default::default()
    })
    .await;
    let opts = ImportOptions::for_model(&m);
    let bvh = std::fs::read(sample("bvh/07_02.bvh")).unwrap();
    let v = post(&app, "/v1/takes?name=walk", bvh.clone(), false).await;
    let id = v["id"].as_u64().unwrap();
    check_original(
        &app,
        id,
        "walk",
        "bvh",
        "text/plain; charset=utf-8",
        &[("file", &bvh)],
    )
    .await;
    let imported = import::parse_bytes(Kind::Bvh, "walk", &bvh, &opts)
        .unwrap()
        .take;
    check_exact(&app, &m, id, &imported).await;

    let asf = std::fs::read(sample("asfamc/02.asf")).unwrap();
    let amc = std::fs::read(sample("asfamc/02_01.amc")).unwrap();
    let v = post_asf_amc(&app, "amcwalk", &asf, &amc).await;
    let id = v["id"].as_u64().unwrap();
    check_original(
        &app,
        id,
        "amcwalk",
        "amc",
        "",
        &[("asf", &asf), ("amc", &amc)],
    )
    .await;
    let imported = import::parse_asf_amc("amcwalk", &asf, &amc, &opts)
        .unwrap()
        .take;
    check_exact(&app, &m, id, &imported).await;
}

#[tokio::test]
async fn without_keep_originals_a_take_has_none_and_says_why() {
    let app = spawn_app(Options {
        keep_originals: false,
        ..Default::default()
    })
    .await;
    let (s, v) = app.post_file("/v1/takes?name=walk", "c3d/07_12.c3d").await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_u64().unwrap();
    for path in [
        format!("/v1/takes/{id}/original"),
        format!("/v1/takes/{id}/frames?exact=true"),
        format!("/v1/takes/{id}/frames?exact=true&format=csv"),
    ] {
        let r = get_raw(&app, &path).await;
        let e = r.json();
        assert_eq!((r.status, code(&e)), (404, "no_original"), "{path}: {e}");
        let msg = e["error"]["message"].as_str().unwrap();
        assert!(msg.contains("store.keep_originals was off"), "{msg}");
    }
    let (_, t) = app.get_json(&format!("/v1/takes/{id}")).await;
    assert!(t["original"].is_null(), "{t}");
    // The decoded frames are served as before.
    let (s, _) = app.get_json(&format!("/v1/takes/{id}/frames")).await;
    assert_eq!(s, 200);
    assert_eq!(
        app.index.get().store().stats().unwrap().original_bytes,
        0,
        "nothing kept"
    );
    // Missing take: plain 404.
    let r = get_raw(&app, "/v1/takes/999/original").await;
    assert_eq!((r.status, code(&r.json())), (404, "not_found"));
}

#[tokio::test]
async fn a_take_stored_before_originals_were_kept_says_so() {
    // The version-1 fixture (takes 10, 11, 12), its model replaced by a real one (in the
    // version-1 layout, before any migration) so that the service can serve it.
    let dir = Arc::new(tempfile::tempdir().unwrap());
    let path = dir.path().join("store");
    crate::api::common::copy_dir(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/store-v1"),
        &path,
    );
    {
        let db = sled::open(&path).unwrap();
        let bytes = mocapdb::model::artifact::to_bytes(&model());
        db.insert(
            "Mfingerprint",
            mocapdb::store::fingerprint(&bytes).as_bytes(),
        )
        .unwrap();
        db.insert("Mmodel", bytes).unwrap();
        db.flush().unwrap();
    }
    let app = spawn_app(Options {
        dir: Some(dir),
        // The fixture's frames are placeholders, not codec streams.
        preload: false,
        ..Default::default()
    })
    .await;
    let since = app.index.get().store().originals_since().unwrap();
    assert!(since > 12, "{since}");
    for path in ["/v1/takes/10/original", "/v1/takes/10/frames?exact=true"] {
        let r = get_raw(&app, path).await;
        let e = r.json();
        assert_eq!((r.status, code(&e)), (404, "no_original"), "{path}: {e}");
        let msg = e["error"]["message"].as_str().unwrap();
        assert!(
            msg.contains("uploaded before this store kept originals"),
            "{msg}"
        );
    }
    let (_, list) = app.get_json("/v1/takes").await;
    let takes = list["takes"].as_array().unwrap();
    assert_eq!(takes.len(), 3);
    assert!(takes.iter().all(|t| t["original"].is_null()), "{list}");
    // A take uploaded now has its original.
    let (s, v) = app.post_file("/v1/takes?name=new", "c3d/07_12.c3d").await;
    assert_eq!(s, 201, "{v}");
    assert!(v["id"].as_u64().unwrap() >= since as u64);
    let r = get_raw(&app, &format!("/v1/takes/{}/original", v["id"])).await;
    assert_eq!(r.status, 200);
}

#[tokio::test]
async fn an_original_over_the_request_budget_is_refused_before_it_is_read() {
    let app = spawn_app(Options::default()).await;
    let (s, v) = app.post_file("/v1/takes?name=walk", "c3d/07_12.c3d").await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_u64().unwrap();
    let dir = app.stop().await;
    // The same store served with a budget below the original's 184 kB plus its stored copy.
    let app = spawn_app(Options {
        dir: Some(dir),
        request_memory: 200 << 10,
        ..Default::default()
    })
    .await;
    for path in [
        format!("/v1/takes/{id}/original"),
        format!("/v1/takes/{id}/frames?exact=true"),
    ] {
        let r = get_raw(&app, &path).await;
        let e = r.json();
        assert_eq!(
            (r.status, code(&e)),
            (422, "original_too_large"),
            "{path}: {e}"
        );
        let msg = e["error"]["message"].as_str().unwrap();
        assert!(
            msg.contains("184416 bytes") && msg.contains("server.max_request_memory_bytes"),
            "{msg}"
        );
    }
    // The summary is read from the header alone, whatever the budget.
    let (s, t) = app.get_json(&format!("/v1/takes/{id}")).await;
    assert_eq!(s, 200);
    assert_eq!(t["original"]["bytes"].as_u64(), Some(184_416));
}
