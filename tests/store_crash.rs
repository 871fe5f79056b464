//! Crash atomicity of the store: a writer process is killed (SIGKILL) in the middle of an
//! ingest, the store is reopened, and every take the writer had acknowledged must be there and
//! whole, with no part of any other take visible. Repeated at several points, reopening and
//! extending the same store each time.
//!
//! The writer is this test binary itself, re-run with `MOCAPDB_CRASH_CHILD` set. The same at the
//! service's level: `mocapdb serve` killed during concurrent HTTP uploads, 20 times.

#[allow(dead_code)]
mod common;

use mocapdb::signature::{Level, Run, Signature};
use mocapdb::store::{IndexConfig, Store, TakeMeta};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

const ENV_DIR: &str = "MOCAPDB_CRASH_CHILD";
const ENV_FROM: &str = "MOCAPDB_CRASH_FROM";

fn config() -> IndexConfig {
    IndexConfig {
        q: 3,
        levels: vec![Level::Leaf, Level::Depth(3)],
        ..Default::default()
    }
}

/// Take `i`'s content, a function of `i` alone: metadata, two signatures, a frames blob.
fn take(i: u64) -> (TakeMeta, Vec<Signature>, Vec<u8>) {
    let mut rng = ChaCha8Rng::seed_from_u64(i);
    let runs = rng.gen_range(50..400);
    let mut sigs = Vec::new();
    for alphabet in [400u32, 12] {
        let mut at = 0;
        let mut prev = u32::MAX - 1;
        let mut v = Vec::new();
        for _ in 0..runs {
            let mut s = rng.gen_range(0..alphabet);
            if s == prev {
                s = (s + 1) % alphabet;
            }
            prev = s;
            let len = rng.gen_range(1..20);
            v.push(Run {
                symbol: s,
                start: at,
                end: at + len,
            });
            at += len;
        }
        sigs.push(Signature { runs: v });
    }
    // Equal frame counts at both levels: stretch the second to the first.
    let frames = sigs[0].frames();
    let last = sigs[1].runs.len() - 1;
    sigs[1].runs[last].end = sigs[1].runs[last].start.max(frames - 1) + 1;
    let frames = sigs[0].frames().max(sigs[1].frames());
    for s in &mut sigs {
        let l = s.runs.len() - 1;
        s.runs[l].end = frames;
    }
    let blob: Vec<u8> = (0..rng.gen_range(50_000..400_000))
        .map(|_| rng.gen())
        .collect();
    let meta = TakeMeta {
        name: format!("take{i}"),
        source: format!("crash-test/{i}"),
        fps: 120.0,
        frames,
        classified_frames: frames,
    };
    (meta, sigs, blob)
}

/// The writer: puts takes `from..` until killed, printing `ACK i` after each returns.
#[test]
fn crash_writer_child() {
    let Ok(dir) = std::env::var(ENV_DIR) else {
        return; // Only runs as the child of `killed_writer_leaves_whole_takes_only`.
    };
    let from: u64 = std::env::var(ENV_FROM).unwrap().parse().unwrap();
    let store = Store::open(Path::new(&dir), true).unwrap();
    store.bind(b"crash-test model", Some(&config())).unwrap();
    for i in from.. {
        let (meta, sigs, blob) = take(i);
        store.put_take(&meta, &sigs, Some(blob)).unwrap();
        println!("ACK {i}");
    }
}

#[test]
fn killed_writer_leaves_whole_takes_only() {
    let dir = tempfile::tempdir().unwrap();
    let exe = std::env::current_exe().unwrap();
    // The child test's name as this binary's harness knows it (`store_crash::...` in the
    // suite: `module_path!` is `suite::store_crash`).
    let child_test = match module_path!().split_once("::") {
        Some((_, module)) => format!("{module}::crash_writer_child"),
        None => "crash_writer_child".to_string(),
    };
    let mut acked: Vec<u64> = Vec::new();
    let mut next = 0u64;
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    for round in 0..4 {
        let mut child = Command::new(&exe)
            .args([
                child_test.as_str(),
                "--exact",
                "--nocapture",
                "--test-threads=1",
            ])
            .env(ENV_DIR, dir.path())
            .env(ENV_FROM, next.to_string())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let kill_after = rng.gen_range(3..15);
        let mut lines = BufReader::new(stdout).lines();
        let mut got = 0;
        while got < kill_after {
            let line = lines.next().expect("child ended early").unwrap();
            if let Some(i) = line.strip_prefix("ACK ") {
                acked.push(i.parse().unwrap());
                got += 1;
            }
        }
        // Let it get into the next write, by a varying amount, then kill it.
        std::thread::sleep(std::time::Duration::from_micros(rng.gen_range(0..3000)));
        child.kill().unwrap();
        child.wait().unwrap();
        // Acknowledgements printed between our last read and the kill count too.
        for line in lines.map_while(Result::ok) {
            if let Some(i) = line.strip_prefix("ACK ") {
                acked.push(i.parse().unwrap());
            }
        }
        let store = Store::open(dir.path(), false).unwrap();
        let c = store.check().unwrap();
        assert_eq!(c.orphan_keys, 0, "round {round}: {c:?}");
        assert!(c.incomplete_takes.is_empty(), "round {round}: {c:?}");
        let present: Vec<(u32, TakeMeta)> = store.takes().unwrap();
        for &i in &acked {
            let (meta, sigs, blob) = take(i);
            let (id, got) = present
                .iter()
                .find(|(_, m)| m.name == meta.name)
                .unwrap_or_else(|| panic!("round {round}: acknowledged take {i} lost"));
            assert_eq!(*got, meta);
            for (level, sig) in config().levels.iter().zip(&sigs) {
                assert_eq!(store.signature(*id, *level).unwrap().as_ref(), Some(sig));
            }
            assert_eq!(store.get_frames_blob(*id).unwrap(), Some(blob));
        }
        // A take beyond the acknowledged ones (the one in flight) may be there, but whole.
        for (id, meta) in &present {
            let i: u64 = meta.name.trim_start_matches("take").parse().unwrap();
            let (want, sigs, blob) = take(i);
            assert_eq!(*meta, want);
            assert_eq!(
                store.signature(*id, Level::Leaf).unwrap().as_ref(),
                Some(&sigs[0])
            );
            assert_eq!(store.get_frames_blob(*id).unwrap(), Some(blob));
            if !acked.contains(&i) {
                acked.push(i);
            }
        }
        assert_eq!(present.len(), acked.len());
        next = acked.iter().max().map_or(0, |m| m + 1);
        drop(store);
    }
    assert!(acked.len() >= 12);
}

/// One HTTP/1.1 request on its own connection: the status and the body (0 and empty when the
/// connection fails, as it does when the server is killed).
fn http(addr: std::net::SocketAddr, head: &str, body: &[u8]) -> (u16, String) {
    use std::io::{Read, Write};
    let Ok(mut s) = std::net::TcpStream::connect(addr) else {
        return (0, String::new());
    };
    let _ = s.set_read_timeout(Some(std::time::Duration::from_secs(30)));
    let req = format!(
        "{head}\r\nHost: 127.0.0.1\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    let mut out = Vec::new();
    if s.write_all(req.as_bytes()).is_err()
        || s.write_all(body).is_err()
        || s.read_to_end(&mut out).is_err()
    {
        return (0, String::new());
    }
    let text = String::from_utf8_lossy(&out).to_string();
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_string();
    (status, body)
}

/// A server process, killed (SIGKILL) when dropped, so a failing test leaves none behind.
struct Server(std::process::Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `mocapdb serve` over `dir` (bootstrapping from the bundled sample the first time); its
/// address once it listens.
fn serve(dir: &Path) -> (Server, std::net::SocketAddr) {
    let mut child = common::serve_process(dir, &[]);
    let (addr, _) = common::listening(&mut child);
    (Server(child), addr)
}

/// Every stored take of the marker body (the C3D sample and what the tests upload; a first
/// start stores the sample's skeleton takes in a body of their own): name -> (id, frames).
fn stored(addr: std::net::SocketAddr) -> std::collections::BTreeMap<String, (u64, u64)> {
    let (s, body) = http(addr, "GET /v1/takes?limit=1000&body=cmu-41 HTTP/1.1", b"");
    assert_eq!(s, 200, "{body}");
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    v["takes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            (
                t["name"].as_str().unwrap().to_string(),
                (t["id"].as_u64().unwrap(), t["frames"].as_u64().unwrap()),
            )
        })
        .collect()
}

/// The issue-16 soak, as CI can afford it: 20 rounds of two uploaders ingesting over HTTP
/// while the server is killed with SIGKILL at a random moment; every start must succeed, and
/// every take acknowledged with 201 must be listed and decode to its frame count.
#[test]
fn a_server_killed_during_concurrent_uploads_loses_no_acknowledged_take() {
    let dir = tempfile::tempdir().unwrap();
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample/c3d");
    let files: Vec<Vec<u8>> = ["07_12.c3d", "07_01.c3d", "02_01.c3d"]
        .iter()
        .map(|f| std::fs::read(sample.join(f)).unwrap())
        .collect();
    let files = std::sync::Arc::new(files);
    let mut rng = ChaCha8Rng::seed_from_u64(16);
    // name -> frames, of every acknowledged upload
    let mut acked: std::collections::BTreeMap<String, u64> = Default::default();
    let rounds = 20;
    for round in 0..rounds {
        let (server, addr) = serve(dir.path());
        let listed = stored(addr);
        for (name, frames) in &acked {
            let got = listed.get(name).map(|&(_, f)| f);
            assert_eq!(got, Some(*frames), "round {round}: acknowledged {name}");
        }
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let uploaders: Vec<_> = (0..2)
            .map(|u| {
                let (files, stop) = (files.clone(), stop.clone());
                std::thread::spawn(move || {
                    let mut ok = Vec::new();
                    let mut k = 0;
                    while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                        let name = format!("soak-{round}-{u}-{k}");
                        let head = format!("POST /v1/takes?name={name}&format=c3d HTTP/1.1");
                        let (s, body) = http(addr, &head, &files[k % files.len()]);
                        if s == 201 {
                            let v: serde_json::Value = serde_json::from_str(&body).unwrap();
                            ok.push((name, v["frames"].as_u64().unwrap()));
                        }
                        k += 1;
                    }
                    ok
                })
            })
            .collect();
        std::thread::sleep(std::time::Duration::from_millis(rng.gen_range(150..900)));
        drop(server); // SIGKILL
        stop.store(true, std::sync::atomic::Ordering::SeqCst);
        for u in uploaders {
            acked.extend(u.join().unwrap());
        }
    }
    let (server, addr) = serve(dir.path());
    let listed = stored(addr);
    for (name, frames) in &acked {
        let &(id, got) = listed
            .get(name)
            .unwrap_or_else(|| panic!("acknowledged {name} lost"));
        assert_eq!(got, *frames, "{name}");
        // Whole: its frames decode.
        let (s, body) = http(
            addr,
            &format!("GET /v1/takes/{id}/frames?format=c3d HTTP/1.1"),
            b"",
        );
        assert_eq!(s, 200, "{name}: {body}");
    }
    eprintln!(
        "{rounds} kills: {} acknowledged uploads, none lost; {} takes stored",
        acked.len(),
        listed.len()
    );
    assert!(
        acked.len() >= rounds,
        "too few uploads acknowledged to mean anything"
    );
    drop(server);
}

/// What must survive any crash of a retrain: every take, with its original's bytes.
fn takes_and_originals(store: &Store) -> std::collections::BTreeMap<String, Option<String>> {
    store
        .takes()
        .unwrap()
        .into_iter()
        .map(|(id, meta)| {
            let hash = store.original(id).unwrap().map(|b| {
                mocapdb::original::Original::from_stored(&b, 1 << 30)
                    .unwrap()
                    .content_hash()
            });
            (meta.name, hash)
        })
        .collect()
}

/// Issue 13: `mocapdb retrain` killed (SIGKILL) at random points, 20 times, over a store the
/// service bootstrapped: every take is there with its original byte for byte (hash), whole
/// in the served generation and in no generation but the served and previous ones, and the
/// service starts on it.
#[test]
fn a_retrain_killed_at_random_points_leaves_one_whole_generation() {
    let dir = tempfile::tempdir().unwrap();
    {
        let (server, addr) = serve(dir.path());
        let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sample/c3d");
        for (i, f) in ["07_12.c3d", "02_05.c3d"].iter().enumerate() {
            let body = std::fs::read(sample.join(f)).unwrap();
            let (s, b) = http(
                addr,
                &format!("POST /v1/takes?name=upload-{i}&format=c3d HTTP/1.1"),
                &body,
            );
            assert_eq!(s, 201, "{b}");
        }
        drop(server);
    }
    let store_dir = dir.path().join("store");
    let before = takes_and_originals(&Store::open(&store_dir, false).unwrap());
    assert!(before.len() >= 3, "{before:?}");
    assert!(
        before.values().any(Option::is_some),
        "the bootstrap takes keep their originals"
    );
    let retrain = || {
        Command::new(env!("CARGO_BIN_EXE_mocapdb"))
            .args(["retrain", "--store"])
            .arg(&store_dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    };
    // One whole run, to know how long one takes.
    let t = std::time::Instant::now();
    assert!(retrain().wait().unwrap().success());
    let whole = t.elapsed();
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let mut highest = 2;
    let mut switched = 0;
    for _ in 0..20 {
        let mut child = retrain();
        let at = whole.mul_f64(rng.gen_range(0.0..1.1));
        std::thread::sleep(at);
        let _ = child.kill();
        if child.wait().unwrap().success() {
            switched += 1;
        }
        let s = Store::open(&store_dir, false).unwrap();
        let g = s.generations();
        let served = g.served.unwrap();
        highest = highest.max(served);
        assert_eq!(takes_and_originals(&s), before);
        let c = s.check().unwrap();
        assert!(c.incomplete_takes.is_empty(), "{c:?}");
        assert_eq!((c.orphan_keys, c.orphan_blobs), (0, 0), "{c:?}");
        assert_eq!(g.building, None);
        for gen in 1..=highest + 1 {
            if Some(gen) == g.served || Some(gen) == g.previous {
                assert!(s.generation_info(gen).unwrap().is_some());
                continue;
            }
            assert!(
                s.generation_info(gen).unwrap().is_none(),
                "generation {gen} left"
            );
            assert!(
                s.model_bytes_of(gen).unwrap().is_none(),
                "generation {gen}'s model left"
            );
            for (id, _) in s.takes().unwrap() {
                assert!(s.frames_blob_in(gen, id).unwrap().is_none());
                assert!(s.signature_in(gen, id, Level::Leaf).unwrap().is_none());
            }
        }
    }
    eprintln!("20 kills, {switched} runs finished first; one run takes {whole:?}");
    // The service starts on what is left, serving the store's generation.
    let served = Store::open(&store_dir, false)
        .unwrap()
        .generation()
        .unwrap();
    let (_server, addr) = serve(dir.path());
    let listed = stored(addr);
    assert_eq!(listed.len(), before.len());
    let (s, body) = http(addr, "GET /v1/model HTTP/1.1", b"");
    assert_eq!(s, 200);
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(v["generation"].as_u64(), Some(served as u64), "{v}");
}

/// The state of job `id` (`GET /v1/jobs/{id}`): its JSON.
fn job(addr: std::net::SocketAddr, id: u64) -> serde_json::Value {
    let (s, body) = http(addr, &format!("GET /v1/jobs/{id} HTTP/1.1"), b"");
    assert_eq!(s, 200, "{body}");
    serde_json::from_str(&body).unwrap()
}

/// Starts a retrain over HTTP; its job id.
fn start_retrain(addr: std::net::SocketAddr) -> u64 {
    let (s, body) = http(
        addr,
        "POST /v1/model/retrain HTTP/1.1\r\nContent-Type: application/json",
        b"{}",
    );
    assert_eq!(s, 202, "{body}");
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    v["id"].as_u64().unwrap()
}

/// The model generations with a record in the store at `dir` (read with sled itself, so that
/// nothing is swept by the reading).
fn generation_records(dir: &Path) -> Vec<u32> {
    let db = sled::Config::new().path(dir).open().unwrap();
    let gens = (db.scan_prefix(b"G").keys())
        .map(|k| u32::from_be_bytes(k.unwrap()[1..5].try_into().unwrap()))
        .collect();
    drop(db);
    gens
}

/// Issue 27: `mocapdb serve` killed (SIGKILL) while a retrain job writes its new generation.
/// After the restart the job says `interrupted`, the half-built generation is gone, and a new
/// retrain succeeds.
#[test]
fn a_server_killed_during_a_retrain_reports_it_interrupted_and_retrains_again() {
    let dir = tempfile::tempdir().unwrap();
    let store_dir = dir.path().join("store");
    // Kill while the job encodes (its generation half-written); a job that gets past that
    // before a poll sees it is let finish and another started (a few tries at most).
    let (id, before) = 'kill: {
        for _ in 0..4 {
            let (server, addr) = serve(dir.path());
            let id = start_retrain(addr);
            loop {
                let v = job(addr, id);
                if v["state"] != "running" {
                    break;
                }
                if v["phase"] == "encoding" && v["progress"]["done"].as_u64().unwrap_or(0) > 0 {
                    drop(server); // SIGKILL
                    break 'kill (id, generation_records(&store_dir));
                }
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
            drop(server);
        }
        panic!("never caught a retrain encoding");
    };
    let (server, addr) = serve(dir.path());
    let v = job(addr, id);
    assert_eq!(v["state"], "interrupted", "{v}");
    assert_eq!(v["error"]["code"], "interrupted", "{v}");
    let (_, model) = http(addr, "GET /v1/model HTTP/1.1", b"");
    let model: serde_json::Value = serde_json::from_str(&model).unwrap();
    let served = model["generation"].as_u64().unwrap() as u32;
    drop(server); // SIGKILL again: what the restart swept is gone from the disk
    let after = generation_records(&store_dir);
    let half_built: Vec<u32> = before
        .iter()
        .copied()
        .filter(|g| !after.contains(g))
        .collect();
    assert_eq!(
        half_built.len(),
        1,
        "before the restart {before:?}, after {after:?}"
    );
    assert!(
        half_built[0] > served && after.contains(&served),
        "{after:?}"
    );
    let (server, addr) = serve(dir.path());
    let again = start_retrain(addr);
    let start = std::time::Instant::now();
    let done = loop {
        let v = job(addr, again);
        if v["state"] != "running" {
            break v;
        }
        assert!(start.elapsed().as_secs() < 120, "still running: {v}");
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    assert_eq!(done["state"], "succeeded", "{done}");
    let (_, model) = http(addr, "GET /v1/model HTTP/1.1", b"");
    let model: serde_json::Value = serde_json::from_str(&model).unwrap();
    assert!(
        model["generation"].as_u64().unwrap() as u32 > served,
        "{model}"
    );
    assert_eq!(
        model["previous_generation"].as_u64(),
        Some(served as u64),
        "{model}"
    );
    drop(server);
}
