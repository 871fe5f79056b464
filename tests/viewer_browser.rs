//! The motion viewer in a real browser: `mocapdb serve` on a fresh folder (it trains on and
//! ingests the bundled sample: its C3D takes into the `cmu-41` body, its BVH and ASF/AMC takes
//! into `canonical-humanoid`), headless Chromium driven over WebDriver by chromedriver. The
//! test plays a take, checks the error meter against the API's own numbers, checks the timeline's
//! transition ticks against the stored signature, plays a skeleton take with its own body's
//! model, runs searches and compressions in either body, opens the model view on each body, and
//! checks that each view's canvas has drawn the figures' colours and the body's points and bones.
//!
//! Needs Debian's `chromium` and `chromium-driver` (`MOCAPDB_CHROMIUM`, `MOCAPDB_CHROMEDRIVER`
//! override the paths). Without them the test is skipped with a message, unless
//! `MOCAPDB_BROWSER_TESTS=required` (as in `.ci/run`), where it fails.
//! `MOCAPDB_UPDATE_SCREENSHOTS=1` also writes the screenshots under `docs/screenshots/`.
//!
//! The WebDriver calls are a handful of JSON requests, made with the small client the API tests use (`tests/client.rs`).

use crate::client;
use base64::Engine;
use serde_json::{json, Value};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const ELEMENT: &str = "element-6066-11e4-a52e-4f735466cecf";

/// Kills a child process when dropped, so a failing assertion leaves no server or driver behind.
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Kills, when dropped, the processes whose command line holds this (unique) string.
struct Reap(String);

impl Drop for Reap {
    fn drop(&mut self) {
        let _ = Command::new("pkill").args(["-f", "--", &self.0]).status();
    }
}

fn tool(env: &str, default: &str) -> Option<PathBuf> {
    let p = PathBuf::from(std::env::var(env).unwrap_or_else(|_| default.to_string()));
    p.exists().then_some(p)
}

fn start_server(dir: &Path) -> (Proc, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_mocapdb"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["serve", "--bind", "127.0.0.1:0", "--store"])
        .arg(dir.join("store"))
        .arg("--model")
        .arg(dir.join("model.bin"))
        .env_remove("MOCAPDB__VIEWER__DIR")
        .env("MOCAPDB__LOG__LEVEL", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let (tx, rx) = std::sync::mpsc::channel();
    // Read stdout on a thread (and keep draining it) so a server that never listens fails the
    // test at a deadline instead of hanging it.
    std::thread::spawn(move || {
        for line in lines.map_while(Result::ok) {
            if let Some(rest) = line.strip_prefix("mocapdb listening on http://") {
                let _ = tx.send(rest.trim().to_string());
            }
        }
    });
    let proc = Proc(child);
    let addr = rx
        .recv_timeout(Duration::from_secs(300))
        .expect("the server did not listen within 300 s (bootstrap: training on the sample)");
    (proc, format!("http://{addr}"))
}

/// Every request of the test has a deadline: a wedged server or browser fails the test.
fn client() -> client::Client {
    client::Client::builder()
        .timeout(Duration::from_secs(120))
        .build()
        .unwrap()
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Browser {
    http: client::Client,
    /// `http://127.0.0.1:<port>/session/<id>`
    session: String,
}

impl Browser {
    async fn call(&self, method: client::Method, path: &str, body: Option<Value>) -> Value {
        let url = format!("{}{path}", self.session);
        let mut req = self.http.request(method.clone(), &url);
        if let Some(b) = body {
            req = req.json(&b);
        }
        let r = req.send().await.unwrap();
        let status = r.status();
        let v: Value = r.json().await.unwrap();
        assert!(
            status.is_success(),
            "WebDriver {method} {path}: {status} {v}"
        );
        v["value"].clone()
    }

    async fn goto(&self, url: &str) {
        self.call(client::Method::POST, "/url", Some(json!({ "url": url })))
            .await;
    }

    async fn js(&self, script: &str) -> Value {
        self.call(
            client::Method::POST,
            "/execute/sync",
            Some(json!({"script": script, "args": []})),
        )
        .await
    }

    /// Polls `expr` (a JS expression) until it is truthy; panics with `what` and the page's
    /// status line after `secs`.
    async fn wait_for(&self, expr: &str, what: &str, secs: u64) -> Value {
        let start = Instant::now();
        loop {
            let v = self.js(&format!("return ({expr});")).await;
            if !(v.is_null() || v == json!(false) || v == json!(0) || v == json!("")) {
                return v;
            }
            if start.elapsed() > Duration::from_secs(secs) {
                let status = self
                    .js("const s = document.querySelector('#status'); return s ? s.textContent : '(no #status)';")
                    .await;
                panic!("timed out waiting for {what} ({expr}); page status: {status}");
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Chooses `value` in the `<select>` at `css`, as a user does (`input`, then `change`).
    async fn choose(&self, css: &str, value: &str) {
        self.js(&format!(
            "const s = document.querySelector('{css}'); s.value = '{value}'; \
             s.dispatchEvent(new Event('input')); s.dispatchEvent(new Event('change')); return true;"
        ))
        .await;
    }

    /// Sets the search view's query to frames `from..to` of take `take`.
    async fn search_range(&self, take: u64, from: u64, to: u64) {
        self.choose("#search-take", &take.to_string()).await;
        self.js(&format!(
            "for (const [id, v] of [['#search-from', {from}], ['#search-to', {to}]]) {{ \
               const e = document.querySelector(id); e.value = String(v); \
               e.dispatchEvent(new Event('input')); }} return true;"
        ))
        .await;
    }

    async fn find(&self, css: &str) -> String {
        let v = self
            .call(
                client::Method::POST,
                "/element",
                Some(json!({"using": "css selector", "value": css})),
            )
            .await;
        v[ELEMENT].as_str().unwrap().to_string()
    }

    async fn click(&self, css: &str) {
        let e = self.find(css).await;
        self.call(
            client::Method::POST,
            &format!("/element/{e}/click"),
            Some(json!({})),
        )
        .await;
    }

    async fn send_keys(&self, css: &str, text: &str) {
        let e = self.find(css).await;
        self.call(
            client::Method::POST,
            &format!("/element/{e}/value"),
            Some(json!({ "text": text })),
        )
        .await;
    }

    /// PNG of one element (`None`: the whole window).
    async fn screenshot(&self, css: Option<&str>) -> Vec<u8> {
        let path = match css {
            Some(c) => format!("/element/{}/screenshot", self.find(c).await),
            None => "/screenshot".to_string(),
        };
        let b64 = self.call(client::Method::GET, &path, None).await;
        base64::engine::general_purpose::STANDARD
            .decode(b64.as_str().unwrap())
            .unwrap()
    }

    /// Screenshots the element until its pixels hold at least `gold` gold and `cyan` cyan
    /// pixels (the figures are drawn), or panics after `secs` with the counts seen.
    async fn wait_for_figures(&self, css: &str, gold: usize, cyan: usize, secs: u64) {
        let start = Instant::now();
        loop {
            let (g, c) = gold_and_cyan(&pixels(&self.screenshot(Some(css)).await));
            if g >= gold && c >= cyan {
                return;
            }
            assert!(
                start.elapsed() < Duration::from_secs(secs),
                "{css}: the figures are not drawn (gold {g} px of {gold}, cyan {c} px of {cyan})"
            );
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
    }

    async fn quit(&self) {
        let _ = self.http.delete(&self.session).send().await;
    }
}

/// Pixels of a PNG as RGB triples.
fn pixels(png_bytes: &[u8]) -> Vec<[u8; 3]> {
    let decoder = png::Decoder::new(png_bytes);
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let step = info.color_type.samples();
    buf[..info.buffer_size()]
        .chunks_exact(step)
        .map(|p| [p[0], p[1], p[2]])
        .collect()
}

/// Pixels near a colour (the figures are drawn in fixed colours, antialiased at their edges).
fn count_near(px: &[[u8; 3]], rgb: [u8; 3], tol: i32) -> usize {
    px.iter()
        .filter(|p| (0..3).all(|c| (p[c] as i32 - rgb[c] as i32).abs() <= tol))
        .count()
}

/// Hue-based colour classes, robust to antialiasing and slight shade differences.
fn gold_and_cyan(px: &[[u8; 3]]) -> (usize, usize) {
    let gold = px
        .iter()
        .filter(|p| p[0] > 170 && p[1] > 120 && p[2] < 90 && p[0] as i32 - p[2] as i32 > 100)
        .count();
    let cyan = px
        .iter()
        .filter(|p| p[0] < 110 && p[1] > 160 && p[2] > 170)
        .count();
    (gold, cyan)
}

/// Not blank: the most common colour covers less than 97% of the image and there are many
/// colours.
fn assert_not_blank(name: &str, png_bytes: &[u8]) {
    let px = pixels(png_bytes);
    let mut counts = std::collections::HashMap::new();
    for p in &px {
        *counts.entry(*p).or_insert(0usize) += 1;
    }
    let top = counts.values().copied().max().unwrap_or(0);
    assert!(
        (top as f64) < 0.97 * px.len() as f64 && counts.len() > 50,
        "{name}: looks blank ({} colours, the commonest on {:.1}% of pixels)",
        counts.len(),
        100.0 * top as f64 / px.len() as f64
    );
}

fn save(name: &str, png_bytes: &[u8]) {
    if std::env::var("MOCAPDB_UPDATE_SCREENSHOTS").as_deref() == Ok("1") {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/screenshots");
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(name), png_bytes).unwrap();
    }
}

/// Waits until the model view shows body `name`'s `model` (`GET /v1/model?body=`): its leaves
/// listed, its principal markers, its marker count, and a leaf drawn with every one of its
/// points and bones (the mean and its sweep along an axis).
async fn shows_model(b: &Browser, name: &str, model: &Value) {
    let leaves = model["leaves"].as_u64().unwrap();
    b.wait_for(
        &format!("document.querySelectorAll('#leaf-list li.leaf').length === {leaves} && document.querySelector('#model-canvas').dataset.body === '{name}'"),
        &format!("the leaves of {name}, one drawn"),
        20,
    )
    .await;
    let shown = b
        .js("return [document.querySelector('#model-body').value, document.querySelectorAll('#principal-list li').length, document.querySelector('#model-summary [data-stat=markers]').textContent, document.querySelector('#model-canvas').dataset.figures];")
        .await;
    let (points, bones) = (
        model["markers"].as_array().unwrap().len(),
        model["bones"].as_array().unwrap().len(),
    );
    assert_eq!(
        shown,
        json!([
            name,
            model["principal_markers"].as_array().unwrap().len(),
            points.to_string(),
            format!("{points}:{bones} {points}:{bones}")
        ])
    );
}

/// The RMS over markers present in both of the 3-D distance, as the meter shows it.
fn rms(a: &[Value], b: &[Value]) -> f64 {
    let (mut sum, mut n) = (0.0, 0);
    for k in 0..a.len() / 3 {
        if a[3 * k].is_null() || b[3 * k].is_null() {
            continue;
        }
        sum += (0..3)
            .map(|c| (a[3 * k + c].as_f64().unwrap() - b[3 * k + c].as_f64().unwrap()).powi(2))
            .sum::<f64>();
        n += 1;
    }
    (sum / n as f64).sqrt()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_viewer_plays_searches_compresses_and_shows_the_model_in_chromium() {
    let required = std::env::var("MOCAPDB_BROWSER_TESTS").as_deref() == Ok("required");
    let (Some(chromium), Some(driver)) = (
        tool("MOCAPDB_CHROMIUM", "/usr/bin/chromium"),
        tool("MOCAPDB_CHROMEDRIVER", "/usr/bin/chromedriver"),
    ) else {
        assert!(
            !required,
            "MOCAPDB_BROWSER_TESTS=required but chromium or chromedriver is missing \
             (apt-get install chromium chromium-driver)"
        );
        eprintln!("SKIPPED: no /usr/bin/chromium and /usr/bin/chromedriver (apt-get install chromium chromium-driver)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let (_server, base) = start_server(dir.path());
    let api = client();
    let get = |path: String| {
        let api = api.clone();
        let base = base.clone();
        async move {
            api.get(format!("{base}{path}"))
                .send()
                .await
                .unwrap()
                .json::<Value>()
                .await
                .unwrap()
        }
    };

    let port = free_port();
    let _driver = Proc(
        Command::new(driver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let http = client();
    let wd = format!("http://127.0.0.1:{port}");
    let start = Instant::now();
    while http.get(format!("{wd}/status")).send().await.is_err() {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "chromedriver did not start"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let profile = tempfile::tempdir().unwrap();
    // A failing assertion skips the session's DELETE, and killing chromedriver does not end its
    // browser: end every process started with this profile when the test ends, however it ends.
    let _browser = Reap(format!("--user-data-dir={}", profile.path().display()));
    let caps = json!({"capabilities": {"alwaysMatch": {
        "browserName": "chrome",
        "goog:chromeOptions": {
            "binary": chromium,
            "args": [
                "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage",
                "--window-size=1400,900",
                format!("--user-data-dir={}", profile.path().display()),
            ]
        }
    }}});
    let r = http
        .post(format!("{wd}/session"))
        .json(&caps)
        .send()
        .await
        .unwrap();
    let v: Value = r.json().await.unwrap();
    let id = v["value"]["sessionId"]
        .as_str()
        .unwrap_or_else(|| panic!("no WebDriver session: {v}"))
        .to_string();
    let b = Browser {
        http,
        session: format!("{wd}/session/{id}"),
    };

    // --- Play view: the first take, shown at start.
    let t0 = Instant::now();
    b.goto(&base).await;
    b.wait_for(
        "document.body.dataset.ready === '1'",
        "the page to load",
        60,
    )
    .await;
    // Reported, not asserted (timings are for BENCHMARKS.md, never for pass/fail).
    eprintln!(
        "viewer: ready (model, take list, first take's frames, estimate, signature, leaves) in {} ms",
        t0.elapsed().as_millis()
    );
    b.wait_for(
        "document.querySelector('#play-canvas').dataset.take",
        "the first take drawn",
        30,
    )
    .await;
    let bodies = get("/v1/bodies".into()).await;
    let names: Vec<&str> = bodies["bodies"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["cmu-41", "canonical-humanoid"], "{bodies}");
    let takes = get("/v1/takes?limit=1000".into()).await;
    let n_takes = takes["takes"].as_array().unwrap().len();
    let ids_of = |body: &str| -> Vec<u64> {
        takes["takes"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|t| t["body"] == body)
            .map(|t| t["id"].as_u64().unwrap())
            .collect()
    };
    assert_eq!(
        (
            ids_of("cmu-41").len(),
            ids_of("canonical-humanoid").len(),
            n_takes
        ),
        (6, 6, 12),
        "the bundled sample is ingested, its C3D takes into one body, its skeleton takes into the other"
    );
    let options = b
        .js("return document.querySelectorAll('#take-select option').length;")
        .await;
    assert_eq!(options, json!(n_takes));
    // The take selector groups the takes by body.
    let groups = b
        .js("return [...document.querySelectorAll('#take-select optgroup')].map(g => [g.label, g.querySelectorAll('option').length]);")
        .await;
    assert_eq!(groups, json!([["cmu-41", 6], ["canonical-humanoid", 6]]));
    // A take by name and body (names repeat across bodies: 07_01 is in both).
    let take_id = |name: &str, body: &str| {
        takes["takes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["name"] == name && t["body"] == body)
            .unwrap_or_else(|| panic!("no take {name} of {body}"))["id"]
            .as_u64()
            .unwrap()
    };
    let shown: u64 = b
        .js("return document.querySelector('#take-select').value;")
        .await
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    // The whole take arrived (a take over 2000 frames is fetched in ranges).
    let frames = takes["takes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["id"] == shown)
        .unwrap()["frames"]
        .as_u64()
        .unwrap();
    let max = b
        .js("return Number(document.querySelector('#scrub').max);")
        .await;
    assert_eq!(max, json!(frames - 1), "the scrub bar spans the take");
    let sig = get(format!("/v1/takes/{shown}/signature")).await;
    let transitions = sig["transitions"].as_array().unwrap().len();
    assert!(transitions > 3, "{sig}");
    b.wait_for(
        &format!("document.querySelectorAll('#timeline .tick').length === {transitions}"),
        "one timeline tick per transition",
        20,
    )
    .await;

    // Play for a while, then pause: the frame advanced and the meter shows that frame's error.
    b.click("#play-toggle").await;
    b.wait_for(
        "document.querySelector('#play-toggle').dataset.playing === '1'",
        "playing",
        5,
    )
    .await;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    b.click("#play-toggle").await;
    b.wait_for(
        "document.querySelector('#play-toggle').dataset.playing === '0'",
        "paused",
        5,
    )
    .await;
    let frame: usize = b
        .js("return document.querySelector('#scrub').value;")
        .await
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!(frame > 0, "playback advanced the frame");
    let meter = b
        .wait_for(
            "document.querySelector('#rms-value').dataset.rmsMm",
            "the error meter value",
            10,
        )
        .await;
    let meter: f64 = meter.as_str().unwrap().parse().unwrap();
    // The same number from the API: the stored frame against the estimate from its principal
    // and root markers, estimated with the frames the viewer sent with it (it estimates the take
    // in chunks of 2,000 frames, and estimates are held to the chunk's bone lengths).
    let model = get("/v1/model".into()).await;
    assert_eq!(model["body"], "cmu-41");
    assert_eq!(
        b.js("return document.querySelector('#play-canvas').dataset.body;")
            .await,
        json!("cmu-41"),
        "the first take is of the default body"
    );
    let chunk = (frame / 2000) * 2000;
    let fr = get(format!(
        "/v1/takes/{shown}/frames?from={chunk}&to={}",
        (chunk as u64 + 2000).min(frames)
    ))
    .await;
    let actual = fr["frames"][frame - chunk].as_array().unwrap().clone();
    let mut keep: Vec<usize> = model["principal_indices"]
        .as_array()
        .unwrap()
        .iter()
        .chain(model["root_indices"].as_array().unwrap())
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    keep.sort_unstable();
    keep.dedup();
    let labels: Vec<Value> = keep.iter().map(|&i| model["markers"][i].clone()).collect();
    let rows: Vec<Vec<Value>> = fr["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| {
            let f = f.as_array().unwrap();
            keep.iter()
                .flat_map(|&i| f[3 * i..3 * i + 3].to_vec())
                .collect()
        })
        .collect();
    let est: Value = api
        .post(format!("{base}/v1/estimate"))
        .json(&json!({"labels": labels, "fps": fr["fps"], "frames": rows}))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let pose = est["frames"][frame - chunk]["pose"].as_array().unwrap();
    let want = rms(&actual, pose);
    assert!(
        (meter - want).abs() <= 0.15 + 0.01 * want,
        "the meter shows {meter} mm at frame {frame}; the API's frames give {want:.2} mm"
    );
    // Side by side, so neither figure hides the other, then back to the overlay for the shot.
    b.choose("#overlay-mode", "side-by-side").await;
    b.wait_for_figures("#play-canvas", 200, 200, 20).await;
    let canvas = b.screenshot(Some("#play-canvas")).await;
    assert!(
        count_near(&pixels(&canvas), [255, 255, 255], 20) > 20,
        "principal markers are white disks"
    );
    b.choose("#overlay-mode", "overlay").await;
    b.wait_for_figures("#play-canvas", 100, 100, 20).await;
    let shot = b.screenshot(None).await;
    assert_not_blank("play view", &shot);
    save("viewer-play.png", &shot);
    // The keyboard steps frames (→ is WebDriver's U+E014).
    b.send_keys("body", "\u{E014}\u{E014}").await;
    b.wait_for(
        &format!(
            "Number(document.querySelector('#scrub').value) === {}",
            frame + 2
        ),
        "two frames stepped with the arrow key",
        5,
    )
    .await;

    // --- A skeleton take of the canonical body, drawn with that body's model: every joint of
    // the canonical humanoid and its bones, for the actual pose and for the estimate from the
    // canonical model's principal and root joints.
    let canonical = get("/v1/model?body=canonical-humanoid".into()).await;
    assert_eq!(canonical["body"], "canonical-humanoid");
    let joints = canonical["markers"].as_array().unwrap().len();
    let bones = canonical["bones"].as_array().unwrap().len();
    let mut sent: Vec<&Value> = canonical["principal_markers"]
        .as_array()
        .unwrap()
        .iter()
        .chain(canonical["root_markers"].as_array().unwrap())
        .collect();
    sent.sort_by_key(|v| v.as_str().unwrap());
    sent.dedup();
    // Two figures (actual and estimate, original and decoded, query and hit), each with every
    // joint of the canonical humanoid and every bone between them.
    let two_figures = format!("{joints}:{bones} {joints}:{bones}");
    let bvh = take_id("07_01", "canonical-humanoid");
    b.choose("#take-select", &bvh.to_string()).await;
    b.wait_for(
        &format!("document.querySelector('#play-canvas').dataset.take === '{bvh}' && document.querySelector('#rms-value').dataset.rmsMm"),
        "the skeleton take drawn and estimated",
        30,
    )
    .await;
    let drawn = b
        .js("const c = document.querySelector('#play-canvas'); return [c.dataset.body, c.dataset.figures, document.querySelector('#take-info').textContent];")
        .await;
    assert_eq!(drawn[0], json!("canonical-humanoid"), "{drawn}");
    assert_eq!(
        drawn[1],
        json!(two_figures),
        "the actual pose and the estimate, each with the canonical humanoid's {joints} joints and {bones} bones: {drawn}"
    );
    let info = drawn[2].as_str().unwrap();
    assert!(
        info.contains("body canonical-humanoid")
            && info.contains(&format!("{} markers sent to the model", sent.len())),
        "{info}"
    );
    b.wait_for_figures("#play-canvas", 100, 100, 20).await;
    let shot = b.screenshot(None).await;
    assert_not_blank("play view, skeleton take", &shot);
    save("viewer-play-bvh.png", &shot);

    // --- Search view: a range of a stored take finds itself first, at distance 0.
    b.click("button[data-view='search']").await;
    b.wait_for(
        "getComputedStyle(document.querySelector('#view-search')).display !== 'none'",
        "the search view",
        5,
    )
    .await;
    // Query: frames 40-200 of 07_01 (a walk). The other walk of the same subject, 07_12, must
    // come back too, after the query's own take.
    let walk = json!(take_id("07_01", "cmu-41"));
    b.search_range(walk.as_u64().unwrap(), 40, 200).await;
    b.click("#search-run").await;
    b.wait_for(
        "document.querySelectorAll('#hits li.hit').length > 0",
        "search hits",
        20,
    )
    .await;
    let first = b
        .js("const h = document.querySelector('#hits li.hit'); return [h.dataset.take, h.dataset.distance, document.querySelector('#search-take').value];")
        .await;
    assert_eq!(
        first[1],
        json!("0"),
        "the query's own take is an exact hit: {first}"
    );
    assert_eq!(first[0], first[2], "{first}");
    let found = b
        .js("return [...document.querySelectorAll('#hits li.hit')].map(h => [h.querySelector('.name').textContent, Number(h.dataset.distance)]);")
        .await;
    let found = found.as_array().unwrap();
    assert!(
        found
            .iter()
            .any(|h| h[0].as_str().unwrap().ends_with("07_12")),
        "the other walk is found: {found:?}"
    );
    // Refined by default: ranked by DTW cost, and the selected hit (the first, the query's own
    // take) timed by its warp path, which for the query itself runs along the diagonal.
    let ranked = b
        .js("return [document.querySelector('#hits').dataset.ranking, [...document.querySelectorAll('#hits li.hit')].map(h => h.dataset.dtwCost === undefined ? null : Number(h.dataset.dtwCost))];")
        .await;
    assert_eq!(ranked[0], json!("dtw"), "{ranked}");
    let costs: Vec<f64> = ranked[1]
        .as_array()
        .unwrap()
        .iter()
        .map_while(|c| c.as_f64())
        .collect();
    assert!(
        costs.len() >= 2 && costs.windows(2).all(|w| w[0] <= w[1]),
        "refined hits ranked by DTW cost: {ranked}"
    );
    b.wait_for(
        "document.querySelector('#search-ratio').dataset.timing === 'warp' && !document.querySelector('#search-warp').hidden && document.querySelector('#search-canvas').dataset.hitFrame !== undefined",
        "the first hit timed by its warp path",
        30,
    )
    .await;
    let timing = b
        .js("const c = document.querySelector('#search-canvas'); return [Number(c.dataset.queryFrame), Number(c.dataset.hitFrame), Number(document.querySelector('#hits li.hit').dataset.from), Number(document.querySelector('#search-warp').dataset.points)];")
        .await;
    let (qf, hf, from) = (
        timing[0].as_f64().unwrap(),
        timing[1].as_f64().unwrap(),
        timing[2].as_f64().unwrap(),
    );
    assert!(
        (from - 40.0).abs() <= 8.0 && (hf - (40.0 + qf)).abs() <= 16.0,
        "the query against itself: hit frame follows query frame 40 + q: {timing}"
    );
    assert!(timing[3].as_f64().unwrap() >= 2.0, "{timing}");
    // Play the query beside the other walk.
    let second = "#hits li.hit:nth-child(2)";
    let pair = b
        .js(&format!("const h = document.querySelector('{second}'); return `${{h.dataset.take}}:${{h.dataset.from}}-${{h.dataset.to}}`;"))
        .await;
    b.click(second).await;
    b.wait_for(
        &format!("document.querySelector('#search-canvas').dataset.pair === {pair}"),
        "the query and the second hit playing",
        30,
    )
    .await;
    b.wait_for_figures("#search-canvas", 200, 200, 20).await;
    let shot = b.screenshot(None).await;
    assert_not_blank("search view", &shot);
    save("viewer-search.png", &shot);

    // The index alone (refinement unticked): ranked by edit distance, timed by the ends.
    b.js("const c = document.querySelector('#search-refine'); c.checked = false; return true;")
        .await;
    b.click("#search-run").await;
    b.wait_for(
        "document.querySelector('#hits').dataset.ranking === 'index' && document.querySelector('#search-ratio').dataset.timing === 'ends'",
        "the index's ranking, timed by the ends",
        30,
    )
    .await;
    let found = b
        .js("return [...document.querySelectorAll('#hits li.hit')].map(h => [h.dataset.dtwCost === undefined, Number(h.dataset.distance)]);")
        .await;
    let found = found.as_array().unwrap();
    assert!(found.iter().all(|h| h[0] == json!(true)), "{found:?}");
    let d: Vec<u64> = found.iter().map(|h| h[1].as_u64().unwrap()).collect();
    assert!(
        d.first() == Some(&0) && d.windows(2).all(|w| w[0] <= w[1]),
        "index hits ranked by distance: {d:?}"
    );
    assert_eq!(
        b.js("return document.querySelector('#search-warp').hidden;")
            .await,
        json!(true)
    );
    b.js("document.querySelector('#search-refine').checked = true; return true;")
        .await;

    // An uploaded file as the query (imported by the service, then searched as frames): the
    // stored copy of the same take is the first hit, at distance 0.
    let upload = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample/c3d/07_12.c3d");
    b.js("document.querySelector('#search-max-distance').value = ''; return true;")
        .await;
    b.send_keys("#search-file", upload.to_str().unwrap()).await;
    b.click("#search-run").await;
    b.wait_for(
        "(document.querySelector('#search-source').textContent.includes('07_12.c3d') && document.querySelector('#hits li.hit .name')) ? document.querySelector('#hits li.hit .name').textContent.endsWith('07_12') : false",
        "the uploaded take's stored copy as the first hit",
        30,
    )
    .await;
    let d = b
        .js("return document.querySelector('#hits li.hit').dataset.distance;")
        .await;
    assert_eq!(d, json!("0"));

    // A range of the canonical body's take as the query: searched within that body (every hit
    // one of its takes, the query's own first), the pair drawn with the canonical model.
    b.search_range(bvh, 0, 200).await;
    b.click("#search-run").await;
    b.wait_for(
        &format!(
            "(document.querySelector('#search-canvas').dataset.pair || '').startsWith('{bvh}:')"
        ),
        "the canonical query's own take as the first hit, drawn",
        30,
    )
    .await;
    let hit_takes = b
        .js("return [...document.querySelectorAll('#hits li.hit')].map(h => Number(h.dataset.take));")
        .await;
    let canonical_ids = ids_of("canonical-humanoid");
    let hit_takes: Vec<u64> = hit_takes
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert!(
        hit_takes.len() >= 2 && hit_takes.iter().all(|t| canonical_ids.contains(t)),
        "hits {hit_takes:?} among the canonical body's takes {canonical_ids:?}"
    );
    let drawn = b
        .js("const c = document.querySelector('#search-canvas'); return [c.dataset.body, c.dataset.figures];")
        .await;
    assert_eq!(drawn, json!(["canonical-humanoid", two_figures]));

    // --- Compression view: upload a bundled take.
    b.click("button[data-view='compress']").await;
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample/c3d/07_12.c3d");
    b.send_keys("#compress-file", file.to_str().unwrap()).await;
    b.click("#compress-run").await;
    let ratio = b
        .wait_for(
            "document.querySelector('[data-stat=ratio]').textContent.match(/[0-9]/) && document.querySelector('[data-stat=ratio]').textContent",
            "the compression ratio",
            30,
        )
        .await;
    let max_err = b
        .js("return document.querySelector('[data-stat=max-error]').textContent;")
        .await;
    let number = |v: &Value| -> f64 {
        let s = v.as_str().unwrap();
        let digits: String = s
            .chars()
            .skip_while(|c| !c.is_ascii_digit())
            .take_while(|c| c.is_ascii_digit() || *c == '.')
            .collect();
        digits
            .parse()
            .unwrap_or_else(|_| panic!("no number in {s:?}"))
    };
    assert!(number(&ratio) > 5.0, "ratio {ratio}");
    let tol = model["tolerance_mm"].as_f64().unwrap();
    assert!(
        number(&max_err) <= tol + 0.05,
        "max error {max_err} within ε = {tol}"
    );
    b.wait_for(
        "document.querySelector('#compress-canvas').dataset.loaded === '1'",
        "the original and decoded takes drawn",
        30,
    )
    .await;
    b.wait_for_figures("#compress-canvas", 200, 200, 20).await;
    let drawn = b
        .js("const c = document.querySelector('#compress-canvas'); return [document.querySelector('#compress-stats [data-stat=body]').textContent, c.dataset.body, c.dataset.figures];")
        .await;
    let markers = model["markers"].as_array().unwrap().len();
    let marker_bones = model["bones"].as_array().unwrap().len();
    assert_eq!(drawn[0], json!("cmu-41"), "{drawn}");
    assert_eq!(drawn[1], json!("cmu-41"), "{drawn}");
    // Markers can be missing on a frame (bones and points then fewer), never more than the body's.
    let counts = |v: &Value| -> Vec<(usize, usize)> {
        v.as_str()
            .unwrap()
            .split(' ')
            .map(|f| {
                let (p, b) = f.split_once(':').unwrap();
                (p.parse().unwrap(), b.parse().unwrap())
            })
            .collect()
    };
    assert!(
        counts(&drawn[2])
            .iter()
            .all(|&(p, n)| p > markers / 2 && p <= markers && n > 0 && n <= marker_bones),
        "{drawn}"
    );
    let shot = b.screenshot(None).await;
    assert_not_blank("compression view", &shot);
    save("viewer-compress.png", &shot);

    // A BVH upload is read onto the canonical humanoid (the body its labels name) and drawn
    // with that body's model.
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample/bvh/07_02.bvh");
    b.send_keys("#compress-file", file.to_str().unwrap()).await;
    b.click("#compress-run").await;
    b.wait_for(
        "document.querySelector('#compress-canvas').dataset.loaded === '1' && document.querySelector('#compress-canvas').dataset.body === 'canonical-humanoid'",
        "the BVH upload compressed with the canonical body's model and drawn",
        30,
    )
    .await;
    let drawn = b
        .js("return [document.querySelector('#compress-stats [data-stat=body]').textContent, document.querySelector('#compress-canvas').dataset.figures];")
        .await;
    assert_eq!(drawn, json!(["canonical-humanoid", two_figures]));
    b.wait_for_figures("#compress-canvas", 200, 200, 20).await;

    // --- Model view: every leaf listed, one leaf's mean pose animated; the body selector
    // switches to the canonical humanoid's model (its leaves asked with ?body=) and back, the
    // address bar naming the body.
    b.click("button[data-view='model']").await;
    shows_model(&b, "cmu-41", &model).await;
    b.wait_for_figures("#model-canvas", 200, 0, 20).await;
    let shot = b.screenshot(None).await;
    assert_not_blank("model view", &shot);
    save("viewer-model.png", &shot);
    assert_eq!(
        b.js("return [!document.querySelector('#model-body-row').hidden, location.hash];")
            .await,
        json!([true, "#model"])
    );
    b.choose("#model-body", "canonical-humanoid").await;
    shows_model(&b, "canonical-humanoid", &canonical).await;
    b.wait_for_figures("#model-canvas", 200, 0, 20).await;
    assert_eq!(
        b.js("return location.hash;").await,
        json!("#model/canonical-humanoid")
    );
    b.choose("#model-body", "cmu-41").await;
    shows_model(&b, "cmu-41", &model).await;
    assert_eq!(b.js("return location.hash;").await, json!("#model"));

    // A link to a take at a frame opens it there; the address bar follows what is shown.
    let walk_id = walk.as_u64().unwrap();
    b.js(&format!(
        "location.hash = '#play/{walk_id}@100'; location.reload(); return true;"
    ))
    .await;
    b.wait_for(
        &format!("document.body.dataset.ready === '1' && document.querySelector('#play-canvas').dataset.take === '{walk_id}'"),
        "the linked take",
        60,
    )
    .await;
    let at = b
        .js("return [document.querySelector('#scrub').value, document.querySelector('#take-select').value, location.hash];")
        .await;
    assert_eq!(
        at,
        json!(["100", walk_id.to_string(), format!("#play/{walk_id}@100")])
    );
    b.goto(&format!("{base}/#model")).await;
    b.wait_for("document.body.dataset.ready === '1'", "the page", 60)
        .await;
    let model_view = b
        .js("return [!document.querySelector('#view-model').hidden, location.hash];")
        .await;
    assert_eq!(
        model_view,
        json!([true, "#model"]),
        "a view link opens that view"
    );
    // A link to the model view on a body opens it on that body: followed in the page, and
    // opened from scratch.
    b.js("location.hash = '#model/canonical-humanoid'; return true;")
        .await;
    b.wait_for(
        "document.querySelector('#model-canvas').dataset.body === 'canonical-humanoid' && document.querySelector('#model-body').value === 'canonical-humanoid'",
        "the linked body's leaf drawn",
        20,
    )
    .await;
    b.goto("about:blank").await;
    b.goto(&format!("{base}/#model/canonical-humanoid")).await;
    b.wait_for(
        "document.body && document.body.dataset.ready === '1' && document.querySelector('#model-canvas').dataset.body === 'canonical-humanoid'",
        "the linked body's leaf drawn on a fresh page",
        60,
    )
    .await;
    let model_view = b
        .js("return [!document.querySelector('#view-model').hidden, document.querySelector('#model-body').value, location.hash];")
        .await;
    assert_eq!(
        model_view,
        json!([true, "canonical-humanoid", "#model/canonical-humanoid"])
    );

    // Nothing was blocked by the page's Content-Security-Policy along the way (the page counts
    // violations on <body data-csp-violations>).
    let blocked = b
        .js("return document.body.dataset.cspViolations || null;")
        .await;
    assert!(blocked.is_null(), "{blocked} CSP violations");
    b.quit().await;
}
