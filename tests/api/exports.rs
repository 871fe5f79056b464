//! `GET /v1/takes/{id}/frames` as CSV and TRC, resampled, in seconds, and its bounds, against
//! the real service. The TRC answer is read back by a reader written here to OpenSim 4's TRC
//! rules (`TRCFileAdapter`), not by our writer's code; the CSV answer also by Python's `csv`.

use crate::api::helpers::*;
use mocapdb::formats;

/// A take with a gap: 07_12 with marker 5 missing in frames 100..110, uploaded as JSON frames.
async fn gap_take(app: &TestApp) -> u64 {
    let m = model();
    let mut take = formats::load(&sample("c3d/07_12.c3d"))
        .unwrap()
        .select(&m.labels)
        .unwrap();
    let p = take.points();
    for f in 100..110 {
        take.missing[f * p + 5] = true;
    }
    let body = frames_body(&take, &m.labels, 0..take.frames());
    let (s, v) = app.post_json("/v1/takes?name=gap", &body).await;
    assert_eq!(s, 201, "{v}");
    v["id"].as_u64().unwrap()
}

/// The JSON answer's rows as `Option<f64>` coordinates.
async fn json_frames(app: &TestApp, query: &str) -> (serde_json::Value, Vec<Vec<Option<f64>>>) {
    let (s, v) = app.get_json(query).await;
    assert_eq!(s, 200, "{v}");
    let rows = v["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_array().unwrap().iter().map(|c| c.as_f64()).collect())
        .collect();
    (v, rows)
}

async fn get_text(app: &TestApp, query: &str) -> (u16, String, String) {
    let (status, ct, body) = app.get_raw(query).await;
    (status, ct, String::from_utf8(body).unwrap())
}

/// A TRC file as OpenSim 4 reads it.
#[derive(Debug)]
struct Trc {
    keys: std::collections::HashMap<String, String>,
    markers: Vec<String>,
    times: Vec<f64>,
    frame_numbers: Vec<String>,
    /// `rows[frame][3 * marker + axis]`, NaN where a field is empty.
    rows: Vec<Vec<f64>>,
}

/// OpenSim's tokenizer: every delimiter ends a field (empty ones too); what follows the last
/// delimiter is a field only when not empty. Fields are trimmed.
fn tokens(line: &str, delims: &[char]) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = line;
    while let Some(i) = rest.find(delims) {
        out.push(rest[..i].trim().to_string());
        rest = &rest[i + 1..];
    }
    if !rest.is_empty() {
        out.push(rest.trim().to_string());
    }
    out
}

/// Reads `text` by OpenSim's rules: line 1 starts with `PathFileType`; line 2 holds exactly
/// the eight keys in order, line 3 their values (empty fields dropped); line 4 `Frame#`,
/// `Time` and NumMarkers names (empty fields dropped); line 5 `X1 Y1 Z1 ...`; blank lines
/// before the data skipped; each data row has exactly 3·NumMarkers + 2 fields, a marker with
/// an empty component is NaN; an empty line ends the data.
fn read_trc(text: &str) -> Result<Trc, String> {
    const KEYS: [&str; 8] = [
        "DataRate",
        "CameraRate",
        "NumFrames",
        "NumMarkers",
        "Units",
        "OrigDataRate",
        "OrigDataStartFrame",
        "OrigNumFrames",
    ];
    let d: &[char] = &['\t', '\r'];
    let mut lines = text.split('\n');
    let mut next = || lines.next().ok_or("file ends in the header".to_string());
    let header = tokens(next()?, &[' ', '\t', '\r']);
    if header.first().map(String::as_str) != Some("PathFileType") {
        return Err(format!("line 1: {header:?}"));
    }
    let nonempty = |v: Vec<String>| v.into_iter().filter(|s| !s.is_empty()).collect::<Vec<_>>();
    let keys = nonempty(tokens(next()?, d));
    if keys != KEYS {
        return Err(format!("keys {keys:?}"));
    }
    let values = nonempty(tokens(next()?, d));
    if values.len() != keys.len() {
        return Err(format!("values {values:?}"));
    }
    let keys: std::collections::HashMap<String, String> = keys.into_iter().zip(values).collect();
    let m: usize = keys["NumMarkers"]
        .parse()
        .map_err(|e| format!("NumMarkers: {e}"))?;
    let labels = nonempty(tokens(next()?, d));
    if labels.len() != m + 2 || labels[0] != "Frame#" || labels[1] != "Time" {
        return Err(format!("column labels {labels:?}"));
    }
    let xyz = nonempty(tokens(next()?, d));
    for i in 1..=m {
        for (j, axis) in ["X", "Y", "Z"].iter().enumerate() {
            if xyz.get((i - 1) * 3 + j) != Some(&format!("{axis}{i}")) {
                return Err(format!("xyz labels at marker {i}: {xyz:?}"));
            }
        }
    }
    let mut row = tokens(next()?, d);
    while row.first().is_none_or(|s| s.is_empty()) {
        row = tokens(next()?, d);
    }
    let (mut times, mut frame_numbers, mut rows) = (Vec::new(), Vec::new(), Vec::new());
    while !row.is_empty() {
        if row.len() != 3 * m + 2 {
            return Err(format!(
                "row {}: {} fields, expected {}",
                rows.len() + 1,
                row.len(),
                3 * m + 2
            ));
        }
        let mut coords = vec![f64::NAN; 3 * m];
        for k in 0..m {
            let f = &row[2 + 3 * k..5 + 3 * k];
            if f.iter().all(|s| !s.is_empty()) {
                for a in 0..3 {
                    coords[3 * k + a] = f[a].parse().map_err(|e| format!("{}: {e}", f[a]))?;
                }
            }
        }
        times.push(
            row[1]
                .parse()
                .map_err(|e| format!("time {}: {e}", row[1]))?,
        );
        frame_numbers.push(row[0].clone());
        rows.push(coords);
        row = match lines.next() {
            Some(l) => tokens(l, d),
            None => Vec::new(),
        };
    }
    Ok(Trc {
        keys,
        markers: labels[2..].to_vec(),
        times,
        frame_numbers,
        rows,
    })
}

/// `a` and `b` agree within 0.006 mm (both rounded to 0.01 mm), missing in the same places.
fn same_coords(a: &[Option<f64>], b: &[Option<f64>], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        match (x, y) {
            (Some(x), Some(y)) => assert!((x - y).abs() < 0.006, "{what} [{i}]: {x} vs {y}"),
            (None, None) => {}
            _ => panic!("{what} [{i}]: {x:?} vs {y:?}"),
        }
    }
}

#[tokio::test]
async fn trc_is_read_back_by_opensims_rules_with_rates_times_and_gaps() {
    let app = spawn_app(Options::default()).await;
    let id = gap_take(&app).await;
    let (_, json) = json_frames(&app, &format!("/v1/takes/{id}/frames")).await;
    let (s, ct, text) = get_text(&app, &format!("/v1/takes/{id}/frames?format=trc")).await;
    assert_eq!(s, 200, "{text}");
    assert!(ct.starts_with("text/plain"), "{ct}");
    let trc = read_trc(&text).unwrap();
    let m = model();
    assert_eq!(trc.markers, m.labels);
    assert_eq!(trc.keys["DataRate"], "120");
    assert_eq!(trc.keys["CameraRate"], "120");
    assert_eq!(trc.keys["NumFrames"], "263");
    assert_eq!(trc.keys["NumMarkers"], m.labels.len().to_string());
    assert_eq!(trc.keys["Units"], "mm");
    assert_eq!(trc.keys["OrigDataStartFrame"], "1");
    assert_eq!(trc.rows.len(), 263);
    assert_eq!(trc.frame_numbers[0], "1");
    assert_eq!(trc.frame_numbers[262], "263");
    for (f, t) in trc.times.iter().enumerate() {
        assert!(
            (t - f as f64 / 120.0).abs() < 1e-6,
            "time of frame {f}: {t}"
        );
    }
    for (f, row) in trc.rows.iter().enumerate() {
        let back: Vec<Option<f64>> = row.iter().map(|v| (!v.is_nan()).then_some(*v)).collect();
        same_coords(&back, &json[f], &format!("TRC frame {f}"));
    }
    // The gap is empty fields (NaN) for marker 5 only.
    assert!(trc.rows[105][15..18].iter().all(|v| v.is_nan()));
    assert!(trc.rows[99][15..18].iter().all(|v| !v.is_nan()));
    assert!(trc.rows[105][18..21].iter().all(|v| !v.is_nan()));

    // A range in seconds, resampled to 60 fps: frames numbered at 60 fps from the take's start.
    let (s, _, text) = get_text(
        &app,
        &format!("/v1/takes/{id}/frames?format=trc&from_s=0.5&to_s=1.5&fps=60"),
    )
    .await;
    assert_eq!(s, 200, "{text}");
    let part = read_trc(&text).unwrap();
    // Source frames 60..180 (0.5 s to 1.4917 s): 60 fps frames 30..=89.
    assert_eq!(part.keys["DataRate"], "60");
    assert_eq!(part.keys["OrigDataRate"], "120");
    assert_eq!(part.keys["OrigDataStartFrame"], "61");
    assert_eq!(part.keys["OrigNumFrames"], "120");
    assert_eq!(part.keys["NumFrames"], "60");
    assert_eq!(part.rows.len(), 60);
    assert_eq!(part.frame_numbers[0], "31");
    assert!((part.times[0] - 0.5).abs() < 1e-9);
    // Output frame k is source frame 2k exactly.
    for (k, row) in part.rows.iter().enumerate() {
        let back: Vec<Option<f64>> = row.iter().map(|v| (!v.is_nan()).then_some(*v)).collect();
        same_coords(&back, &json[60 + 2 * k], &format!("60 fps frame {k}"));
    }
    app.stop().await;
}

#[tokio::test]
async fn csv_matches_the_json_frames_and_resampling_interpolates_keeping_gaps() {
    let app = spawn_app(Options::default()).await;
    let id = gap_take(&app).await;
    let m = model();
    let (_, json) = json_frames(&app, &format!("/v1/takes/{id}/frames")).await;
    let (s, ct, csv) = get_text(
        &app,
        &format!("/v1/takes/{id}/frames?format=csv&from=90&to=120"),
    )
    .await;
    assert_eq!(s, 200, "{csv}");
    assert!(ct.starts_with("text/csv"), "{ct}");
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(&header[..2], ["frame", "time_s"]);
    assert_eq!(header.len(), 2 + 3 * m.labels.len());
    assert_eq!(header[2], format!("{}_x", m.labels[0]));
    assert_eq!(header[4 + 3 * 5], format!("{}_z", m.labels[5]));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 30);
    for (k, r) in rows.iter().enumerate() {
        assert_eq!(r.len(), header.len());
        assert_eq!(r[0], (90 + k).to_string());
        let t: f64 = r[1].parse().unwrap();
        assert!((t - (90 + k) as f64 / 120.0).abs() < 1e-6);
        let coords: Vec<Option<f64>> = r[2..]
            .iter()
            .map(|c| (!c.is_empty()).then(|| c.parse().unwrap()))
            .collect();
        same_coords(&coords, &json[90 + k], &format!("CSV frame {}", 90 + k));
    }

    // 240 fps: even frames are source frames, odd ones the midpoint of their neighbours; a
    // sample next to the gap is missing, never bridged.
    let (v, up) = json_frames(
        &app,
        &format!("/v1/takes/{id}/frames?fps=240&from=90&to=120"),
    )
    .await;
    assert_eq!(
        (v["fps"].as_f64(), v["from"].as_u64(), v["to"].as_u64()),
        (Some(240.0), Some(180), Some(239))
    );
    assert_eq!(up.len(), 59);
    for (k, row) in up.iter().enumerate() {
        let s = 90 + k / 2;
        if k % 2 == 0 {
            same_coords(row, &json[s], &format!("240 fps frame {k}"));
        } else {
            let mid: Vec<Option<f64>> = json[s]
                .iter()
                .zip(&json[s + 1])
                .map(|(a, b)| Some((a.as_ref()? + b.as_ref()?) / 2.0))
                .collect();
            for (i, (x, y)) in row.iter().zip(&mid).enumerate() {
                match (x, y) {
                    (Some(x), Some(y)) => assert!((x - y).abs() < 0.02, "[{k}][{i}] {x} vs {y}"),
                    (None, None) => {}
                    _ => panic!("240 fps frame {k} [{i}]: {x:?} vs {y:?}"),
                }
            }
        }
    }
    // Source frame 99 has marker 5, 100 lacks it: 240 fps frame 198 (= 99) has it, 199 not.
    assert!(up[198 - 180][15].is_some());
    assert!(up[199 - 180][15].is_none());
    // Frames in seconds are the same frames.
    let (_, by_s) = json_frames(&app, &format!("/v1/takes/{id}/frames?from_s=0.75&to_s=1")).await;
    assert_eq!(by_s.len(), 30);
    same_coords(&by_s[0], &json[90], "from_s 0.75");

    // Python's csv module reads the same table (when python3 is here).
    if let Ok(out) = std::process::Command::new("python3")
        .arg("-c")
        .arg(
            "import csv,sys\nr=list(csv.reader(open(sys.argv[1])))\n\
             print(len(r)-1, len(r[0]), sum(1 for row in r[1:] for c in row if c==''))",
        )
        .arg({
            let p = app.dir.path().join("part.csv");
            std::fs::write(&p, &csv).unwrap();
            p
        })
        .output()
    {
        let expected_empty: usize = json[90..120]
            .iter()
            .map(|r| r.iter().filter(|c| c.is_none()).count())
            .sum();
        assert!(expected_empty >= 30, "the gap is in the range");
        assert_eq!(
            String::from_utf8_lossy(&out.stdout).trim(),
            format!("30 {} {expected_empty}", header.len()),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    app.stop().await;
}

#[tokio::test]
async fn bad_export_parameters_are_refused_and_the_answer_is_bounded_before_it_is_made() {
    // 8 MiB a request: 07_12 at 10 kHz (21,909 frames) does not fit in any format.
    let app = spawn_app(Options {
        request_memory: 8 << 20,
        ..Options::default()
    })
    .await;
    let (s, v) = app.post_file("/v1/takes?name=walk", "c3d/07_12.c3d").await;
    assert_eq!(s, 201, "{v}");
    let id = v["id"].as_u64().unwrap();
    for (query, status, want) in [
        ("fps=0.5", 422, "invalid_parameter"),
        ("fps=20000", 422, "invalid_parameter"),
        ("fps=NaN", 422, "invalid_parameter"),
        ("fps=fast", 400, "bad_request"),
        ("from=1&from_s=0.1", 422, "invalid_parameter"),
        ("to=10&to_s=0.1", 422, "invalid_parameter"),
        ("from_s=-1", 422, "invalid_parameter"),
        ("to_s=3", 422, "invalid_range"),
        ("from_s=1&to_s=0.5", 422, "invalid_range"),
        ("format=xlsx", 400, "bad_request"),
        ("fps=10000", 422, "export_too_large"),
        ("fps=10000&format=csv", 422, "export_too_large"),
        ("fps=10000&format=trc", 422, "export_too_large"),
        ("fps=10000&format=c3d", 422, "export_too_large"),
    ] {
        let (s, v) = app
            .get_json(&format!("/v1/takes/{id}/frames?{query}"))
            .await;
        assert_eq!((s, code(&v)), (status, want), "{query}: {v}");
    }
    // The refusal names a rate that fits, and that rate is answered.
    let (_, v) = app
        .get_json(&format!("/v1/takes/{id}/frames?fps=10000&format=csv"))
        .await;
    let msg = v["error"]["message"].as_str().unwrap();
    assert!(msg.contains("server.max_request_memory_bytes"), "{msg}");
    let max_fps: f64 = msg
        .split(" Hz or less")
        .next()
        .and_then(|s| s.rsplit('(').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no rate in {msg}"));
    assert!((120.0..10_000.0).contains(&max_fps), "{msg}");
    let (s, _, text) = get_text(
        &app,
        &format!("/v1/takes/{id}/frames?fps={max_fps}&format=csv"),
    )
    .await;
    assert_eq!(s, 200, "{text}");
    let frames = text.lines().count() - 1;
    assert_eq!(frames, (262.0 / 120.0 * max_fps).floor() as usize + 1);
    // A shorter range at 10 kHz fits.
    let (s, _, text) = get_text(
        &app,
        &format!("/v1/takes/{id}/frames?fps=10000&format=trc&to=3"),
    )
    .await;
    assert_eq!(s, 200, "{text}");
    assert_eq!(read_trc(&text).unwrap().rows.len(), 167);
    app.stop().await;
}

/// `fill=true`: the stored take's gap (its mask is kept) filled on request, in every format;
/// nothing stored changes.
#[tokio::test]
async fn a_stored_takes_gap_is_filled_on_request_in_every_format() {
    let app = spawn_app(Options::default()).await;
    let id = gap_take(&app).await;
    let base = format!("/v1/takes/{id}/frames?from=90&to=120");
    let (plain, rows) = json_frames(&app, &base).await;
    assert!(rows[15][15].is_none(), "the stored frames keep the gap");
    assert!(plain.get("gaps").is_none() && plain.get("mix").is_none());
    let (v, filled) = json_frames(&app, &format!("{base}&fill=true")).await;
    for k in 10..20 {
        assert!(
            filled[k][15..18].iter().all(Option::is_some),
            "frame {}",
            90 + k
        );
        let e = v["expected_error_mm"][k][5].as_f64().unwrap();
        assert!(e > 0.0 && e.is_finite(), "frame {}: {e}", 90 + k);
        assert_eq!(v["mix"][k][5].as_array().unwrap().len(), 3);
    }
    assert_eq!(v["expected_error_mm"][0][5], 0.0);
    assert!(v["mix"][0][5].is_null());
    assert_eq!(v["low_confidence"].as_array().unwrap().len(), 30);
    // Measured samples are as stored.
    assert_eq!(filled[0], rows[0]);
    let gaps = v["gaps"].as_array().unwrap();
    let label = &model().labels[5];
    assert!(
        gaps.iter()
            .any(|g| g["marker"] == *label && g["start"] == 100 && g["frames"] == 10),
        "{gaps:?}"
    );
    // From the original, the capture itself: near the truth.
    let truth = formats::load(&sample("c3d/07_12.c3d"))
        .unwrap()
        .select(&model().labels)
        .unwrap();
    let (_, exact) = json_frames(&app, &format!("{base}&fill=true&exact=true")).await;
    let se: f64 = (10..20)
        .flat_map(|k| (0..3).map(move |a| (k, a)))
        .map(|(k, a)| (exact[k][15 + a].unwrap() - truth.position(90 + k, 5)[a] as f64).powi(2))
        .sum();
    let rms = (se / 10.0).sqrt();
    eprintln!("a 10-frame gap of a stored take, filled from its original: RMS {rms:.1} mm");
    assert!(rms < 10.0, "filled from the original: RMS {rms} mm");
    // Another answer, another tag.
    let tag = |path: String| {
        let r = app.client.get(app.url(&path)).send();
        async move {
            r.await.unwrap().headers()["etag"]
                .to_str()
                .unwrap()
                .to_string()
        }
    };
    assert_ne!(
        tag(base.clone()).await,
        tag(format!("{base}&fill=true")).await
    );

    // C3D: the same values, the expected errors as residuals.
    let r = app
        .client
        .get(app.url(&format!("{base}&fill=true&format=c3d")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let bytes = r.bytes().await.unwrap();
    let c3d = formats::c3d::parse("t", &bytes).unwrap();
    let residuals = formats::c3d::residuals("t", &bytes).unwrap();
    let m = c3d.points();
    for k in [0, 10, 15, 19, 20] {
        let x = filled[k][15].unwrap();
        assert!(
            (x - c3d.position(k, 5)[0] as f64).abs() <= 0.006,
            "frame {k}"
        );
        let e = v["expected_error_mm"][k][5].as_f64().unwrap();
        assert!(
            (e - residuals[k * m + 5] as f64).abs() <= 0.006,
            "frame {k}"
        );
    }
    // CSV: the filled values alone.
    let (s, _, csv) = get_text(&app, &format!("{base}&fill=true&format=csv")).await;
    assert_eq!(s, 200);
    let row: Vec<&str> = csv.lines().nth(16).unwrap().split(',').collect();
    assert_eq!(row[0], "105");
    assert!(row[2 + 15].parse::<f64>().is_ok(), "{row:?}");

    // Resampled: halfway between a measured and a filled frame is filled, its error between.
    let (r, _) = json_frames(
        &app,
        &format!("/v1/takes/{id}/frames?from=96&to=104&fps=240&fill=true"),
    )
    .await;
    assert_eq!(r["from"], 192);
    let at = |k: usize| r["expected_error_mm"][k][5].as_f64().unwrap();
    assert_eq!(at(5), 0.0, "frame 98.5: both neighbours measured");
    let e100 = v["expected_error_mm"][10][5].as_f64().unwrap();
    assert!(
        at(7) > 0.0 && at(7) <= e100,
        "frame 99.5: {} vs {e100}",
        at(7)
    );

    // The fill's options go with fill=true.
    let (s, e) = app.get_json(&format!("{base}&allow_jumps=true")).await;
    assert_eq!((s, code(&e)), (422, "invalid_parameter"), "{e}");
    // Nothing stored changed.
    let (_, again) = json_frames(&app, &base).await;
    assert_eq!(again, rows);
}
