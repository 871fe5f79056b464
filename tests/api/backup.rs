//! `GET /v1/backup` and `mocapdb::store::backup::{verify, restore}`: the round trip while an
//! uploader keeps writing, and damaged archives refused with nothing written.

use crate::api::helpers::*;
use mocapdb::store::backup;
use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const TOKEN: &str = "s3cret";

async fn upload(
    client: &crate::client::Client,
    base: &str,
    name: &str,
    file: &str,
) -> Option<(u64, String)> {
    let r = client
        .post(format!(
            "{base}/v1/takes?format=c3d&name={name}&tags=studio:a"
        ))
        .bearer_auth(TOKEN)
        .body(std::fs::read(sample(file)).unwrap())
        .send()
        .await
        .ok()?;
    if r.status().as_u16() != 201 {
        return None;
    }
    let v: serde_json::Value = r.json().await.ok()?;
    Some((v["id"].as_u64()?, v["name"].as_str()?.to_string()))
}

async fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "waited too long for {what}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

async fn listing(app: &TestApp) -> BTreeSet<(u64, String)> {
    let (s, v) = app.get_json("/v1/takes?limit=1000").await;
    assert_eq!(s, 200, "{v}");
    v["takes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            (
                t["id"].as_u64().unwrap(),
                t["name"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

/// The whole archive of `GET /v1/backup`, read as it streams. Asked for gzip, as curl
/// `--compressed` and browsers do: the archive (compressed stores) comes as it is.
async fn take_backup(app: &TestApp) -> Vec<u8> {
    let r = app
        .client
        .get(app.url("/v1/backup"))
        .bearer_auth(TOKEN)
        .header("accept-encoding", "gzip")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert!(
        r.headers().get("content-encoding").is_none(),
        "the archive was sent encoded: {:?}",
        r.headers().get("content-encoding")
    );
    r.bytes().await.unwrap().to_vec()
}

#[tokio::test]
async fn a_backup_taken_while_uploads_go_on_restores_every_take_acknowledged_before_it() {
    let app = spawn_app(Options {
        tokens: vec![TOKEN.into()],
        ..Default::default()
    })
    .await;
    let files = ["c3d/07_12.c3d", "c3d/07_01.c3d", "c3d/02_05.c3d"];
    for (i, f) in files.iter().enumerate() {
        upload(&app.client, &app.base, &format!("take-{i}"), f)
            .await
            .expect("stored");
    }
    let take = mocapdb::formats::load(&sample("c3d/07_12.c3d")).unwrap();
    let mut cal = serde_json::json!({"name": "performer-07"});
    cal["frames"] = frames_body(&take, &model().labels, 0..120);
    let r = app
        .client
        .post(app.url("/v1/calibrations"))
        .bearer_auth(TOKEN)
        .json(&cal)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let (_, calibration) = app.get_json("/v1/calibrations/performer-07").await;
    let (_, served_model) = app.get_json("/v1/model").await;
    // The backup reads the whole store: it needs the token.
    let r = app.client.get(app.url("/v1/backup")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 401);

    // An uploader that keeps writing while the backup is taken.
    let acked: Arc<Mutex<Vec<(u64, String)>>> = Arc::default();
    let stop = Arc::new(AtomicBool::new(false));
    let uploader = tokio::spawn({
        let (client, base, acked, stop) = (
            app.client.clone(),
            app.base.clone(),
            acked.clone(),
            stop.clone(),
        );
        async move {
            let mut n = 0;
            while !stop.load(Ordering::Relaxed) {
                n += 1;
                if let Some(t) = upload(&client, &base, &format!("live-{n}"), "c3d/07_01.c3d").await
                {
                    acked.lock().unwrap().push(t);
                }
            }
        }
    });
    wait_for("a first live upload", || !acked.lock().unwrap().is_empty()).await;
    let mut before = listing(&app).await;
    before.extend(acked.lock().unwrap().iter().cloned());
    let mut r = app
        .client
        .get(app.url("/v1/backup"))
        .bearer_auth(TOKEN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(r.headers()["content-type"], "application/x-tar");
    let mut archive = r.chunk().await.unwrap().expect("a first piece").to_vec();
    // The transfer waits (and the backup with it) until an upload is acknowledged meanwhile.
    let n = acked.lock().unwrap().len();
    wait_for("an upload during the backup", || {
        acked.lock().unwrap().len() > n
    })
    .await;
    while let Some(piece) = r.chunk().await.unwrap() {
        archive.extend_from_slice(&piece);
    }
    stop.store(true, Ordering::Relaxed);
    uploader.await.unwrap();
    let all: BTreeSet<(u64, String)> = listing(&app).await;

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("backup.tar");
    std::fs::write(&path, &archive).unwrap();
    let checked = backup::verify(&path).unwrap();
    assert_eq!(checked.manifest.stores.len(), 1);
    let restored_dir = Arc::new(tempfile::tempdir().unwrap());
    let r = backup::restore(&path, &restored_dir.path().join("store")).unwrap();
    assert_eq!(r.stores[0].takes, checked.manifest.stores[0].takes);
    let restored_app = spawn_app(Options {
        tokens: vec![TOKEN.into()],
        dir: Some(restored_dir.clone()),
        ..Default::default()
    })
    .await;
    let restored = listing(&restored_app).await;
    // Every take acknowledged before the backup began, same ids and names; nothing that was
    // never acknowledged.
    assert!(
        before.is_subset(&restored),
        "lost: {:?}",
        before.difference(&restored).collect::<Vec<_>>()
    );
    assert!(restored.is_subset(&all), "{restored:?} vs {all:?}");
    assert!(
        all.len() > restored.len(),
        "the upload acknowledged during the backup is a later one"
    );
    // Originals byte for byte, tags, the calibration, the model generation and fingerprint.
    for (i, f) in files.iter().enumerate() {
        let id = restored
            .iter()
            .find(|(_, n)| *n == format!("take-{i}"))
            .unwrap()
            .0;
        let (s, _, bytes) = restored_app
            .get_raw(&format!("/v1/takes/{id}/original"))
            .await;
        assert_eq!(s, 200);
        assert_eq!(bytes, std::fs::read(sample(f)).unwrap(), "{f}");
    }
    let (_, tagged) = restored_app
        .get_json("/v1/takes?tag=studio:a&limit=1000")
        .await;
    assert_eq!(tagged["takes"].as_array().unwrap().len(), restored.len());
    let (s, cal_back) = restored_app.get_json("/v1/calibrations/performer-07").await;
    assert_eq!((s, &cal_back), (200, &calibration));
    let (_, model_back) = restored_app.get_json("/v1/model").await;
    for k in ["generation", "fingerprint"] {
        assert_eq!(model_back[k], served_model[k], "{k}");
    }
    // A search on the restored store finds the take it was cut from.
    let q = frames_body(&take, &model().labels, 100..220);
    let (s, hits) = restored_app
        .post_json("/v1/search", &serde_json::json!({"frames": q, "k": 1}))
        .await;
    let walk = restored.iter().find(|(_, n)| n == "take-0").unwrap().0;
    assert_eq!(hits["hits"][0]["take"], walk, "{hits}");
    assert_eq!(s, 200, "{hits}");
}

/// A service with a token and one stored take (`walk`).
async fn a_service_with_a_walk() -> TestApp {
    let app = spawn_app(Options {
        tokens: vec![TOKEN.into()],
        ..Default::default()
    })
    .await;
    upload(&app.client, &app.base, "walk", "c3d/07_12.c3d")
        .await
        .expect("stored");
    app
}

#[tokio::test]
async fn a_truncated_or_altered_archive_is_refused_and_nothing_is_written() {
    let app = a_service_with_a_walk().await;
    let archive = take_backup(&app).await;
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("store");
    let refused = |bytes: &[u8], name: &str| -> String {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let verified = backup::verify(&path)
            .expect_err("verify refuses it")
            .to_string();
        let e = backup::restore(&path, &target)
            .expect_err("restore refuses it")
            .to_string();
        assert!(
            !target.exists(),
            "a refused restore made {}",
            target.display()
        );
        assert!(!dir.path().join("store.restoring").exists());
        assert_eq!(verified, e);
        e
    };
    let e = refused(&archive[..archive.len() / 2], "half.tar");
    assert!(e.contains("truncated"), "{e}");
    let e = refused(&archive[..archive.len() - 1024], "no-end.tar");
    assert!(e.contains("truncated"), "{e}");
    // One byte of the first entry's data (its header is the first 512 bytes).
    let mut altered = archive.clone();
    altered[512 + 40] ^= 0x20;
    let e = refused(&altered, "altered.tar");
    assert!(e.contains("altered") && e.contains("SHA-256"), "{e}");
    // The whole archive restores; not over a store that is there.
    let path = dir.path().join("whole.tar");
    std::fs::write(&path, &archive).unwrap();
    backup::restore(&path, &target).unwrap();
    let e = backup::restore(&path, &target)
        .expect_err("a second restore over it")
        .to_string();
    assert!(e.contains("not empty"), "{e}");
}

/// `mocapdb fetch-backup` against a running service: each run keeps a checked archive under
/// a UTC name and only the newest `--keep`; a refused token exits non-zero, naming the answer,
/// and keeps nothing new.
#[tokio::test]
async fn fetch_backup_keeps_checked_archives_and_refuses_an_error_answer() {
    let app = a_service_with_a_walk().await;
    let dir = tempfile::tempdir().unwrap();
    let backups = dir.path().join("backups");
    let run = |token: &str| {
        let (exe, base, backups) = (
            env!("CARGO_BIN_EXE_mocapdb"),
            app.base.clone(),
            backups.clone(),
        );
        let token = token.to_string();
        tokio::task::spawn_blocking(move || {
            std::process::Command::new(exe)
                .args(["fetch-backup", "--url", &base, "--keep", "1", "--dir"])
                .arg(&backups)
                .env("MOCAPDB__AUTH__TOKENS", token)
                .output()
                .unwrap()
        })
    };
    let kept = || -> Vec<std::path::PathBuf> {
        // The archives (the folder also holds the runs' lock file).
        let mut v: Vec<_> = std::fs::read_dir(&backups)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| {
                p.file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with("mocapdb-")
            })
            .collect();
        v.sort();
        v
    };
    let first = run(&format!("{TOKEN},another")).await.unwrap();
    assert!(first.status.success(), "{first:?}");
    let files = kept();
    assert_eq!(files.len(), 1, "{files:?}");
    let name = files[0].file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        name.starts_with("mocapdb-") && name.ends_with("Z.tar"),
        "{name}"
    );
    let checked = backup::verify(&files[0]).unwrap();
    assert_eq!(checked.manifest.stores[0].takes, 1);
    // A second run a second later: its archive kept, the first removed (--keep 1).
    tokio::time::sleep(Duration::from_millis(1100)).await;
    let second = run(TOKEN).await.unwrap();
    assert!(second.status.success(), "{second:?}");
    let files_after = kept();
    assert_eq!(files_after.len(), 1, "{files_after:?}");
    assert_ne!(files_after, files);
    // A wrong token: 401 named, the kept backup untouched, no new one.
    let refused = run("wrong").await.unwrap();
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("401"), "{err}");
    let left: Vec<_> = kept()
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "tar"))
        .collect();
    assert_eq!(left, files_after);
}
