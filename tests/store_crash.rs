//! Crash atomicity of the store: a writer process is killed (SIGKILL) in the middle of an
//! ingest, the store is reopened, and every take the writer had acknowledged must be there and
//! whole, with no part of any other take visible. Repeated at several points, reopening and
//! extending the same store each time.
//!
//! The writer is this test binary itself, re-run with `MOCAPDB_CRASH_CHILD` set.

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
    let mut acked: Vec<u64> = Vec::new();
    let mut next = 0u64;
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    for round in 0..4 {
        let mut child = Command::new(&exe)
            .args([
                "crash_writer_child",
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
