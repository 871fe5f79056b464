//! Helpers shared by the integration tests (each test file includes this with `mod common;`).

use std::path::PathBuf;

/// The crate's root folder.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every file under `dir` (recursively, in name order) whose extension is `ext`, any case.
#[allow(dead_code)]
pub fn files_with_extension(dir: &std::path::Path, ext: &str) -> Vec<PathBuf> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    let mut out = Vec::new();
    for p in entries {
        if p.is_dir() {
            out.extend(files_with_extension(&p, ext));
        } else if p.extension().is_some_and(|e| e.eq_ignore_ascii_case(ext)) {
            out.push(p);
        }
    }
    out
}

/// `../shared/data/<sub>` when present; otherwise `None` and a line saying the test skips.
#[allow(dead_code)]
pub fn shared(sub: &str) -> Option<PathBuf> {
    let p = root().join("../shared/data").join(sub);
    if p.is_dir() {
        Some(p)
    } else {
        eprintln!("skipping: {} not present", p.display());
        None
    }
}

/// The hostile-input issue's BVH bomb (issue 16): 35,000 joints without channels under a root
/// and 20,000 rows, 2.1e9 coordinates (8.4 GB of positions) from a file of ~700 KB.
#[allow(dead_code)] // not every test file that includes this module uses it
pub fn bvh_bomb() -> Vec<u8> {
    let mut s = String::from(
        "HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n",
    );
    for i in 0..35_000 {
        s.push_str(&format!("JOINT j{i}\n{{\nOFFSET 0 1 0\n}}\n"));
    }
    s.push_str("}\nMOTION\nFrames: 20000\nFrame Time: 0.01\n");
    for _ in 0..20_000 {
        s.push_str("0 0 0\n");
    }
    s.into_bytes()
}

/// `mocapdb serve` on a fresh port over `dir` (model and store there, bootstrapping from the
/// bundled sample the first time), with settings from `env`; stdout piped for [`listening`].
#[allow(dead_code)]
pub fn serve_process(dir: &std::path::Path, env: &[(&str, String)]) -> std::process::Child {
    std::process::Command::new(env!("CARGO_BIN_EXE_mocapdb"))
        .current_dir(root())
        .args(["serve", "--bind", "127.0.0.1:0", "--store"])
        .arg(dir.join("store"))
        .arg("--model")
        .arg(dir.join("model.bin"))
        .envs(env.iter().map(|(k, v)| (*k, v.as_str())))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap()
}

/// Waits for a [`serve_process`] to listen (panics if it exits first: a failed start); its
/// address and how long that took. Its stdout is drained from then on.
#[allow(dead_code)]
pub fn listening(child: &mut std::process::Child) -> (std::net::SocketAddr, std::time::Duration) {
    use std::io::BufRead;
    let t = std::time::Instant::now();
    let out = child.stdout.take().unwrap();
    let mut lines = std::io::BufReader::new(out).lines();
    let addr = loop {
        let line = lines
            .next()
            .expect("server exited before listening")
            .unwrap();
        if let Some(rest) = line.strip_prefix("mocapdb listening on http://") {
            break rest.trim().parse().unwrap();
        }
    };
    std::thread::spawn(move || for _ in lines {});
    (addr, t.elapsed())
}

/// Copies a folder recursively (a store fixture into a scratch folder).
#[allow(dead_code)]
pub fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).unwrap();
        }
    }
}

/// A model trained on three bundled C3D takes (walk, punch, jump-twist); `07_12` stays unseen.
#[allow(dead_code)]
pub fn three_take_model() -> mocapdb::model::Model {
    use mocapdb::model::{self, NoProgress, TrainConfig, TrainingSet};
    let takes: Vec<_> = ["02_01.c3d", "02_05.c3d", "85_02.c3d"]
        .iter()
        .map(|f| mocapdb::formats::load(&root().join("data/sample/c3d").join(f)).unwrap())
        .collect();
    let labels = model::default_marker_set(&takes);
    let set = TrainingSet::build(&takes, &labels).unwrap();
    model::train(&set, &TrainConfig::default(), &NoProgress)
        .unwrap()
        .0
}

/// A tmpfs mounted for a test (a real small disk), unmounted when dropped; `None` where this
/// process may not mount one (not root).
#[allow(dead_code)]
pub struct Mount(pub PathBuf);

#[allow(dead_code)]
impl Mount {
    pub fn tmpfs(bytes: u64) -> Option<Mount> {
        static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        let dir = std::env::temp_dir().join(format!("mocapdb-tmpfs-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).ok()?;
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={bytes}"), "tmpfs"])
            .arg(&dir)
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            let _ = std::fs::remove_dir(&dir);
            return None;
        }
        Some(Mount(dir))
    }
}

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg("-l")
            .arg(&self.0)
            .status();
        let _ = std::fs::remove_dir(&self.0);
    }
}

/// A signature of `symbols`, each a run of 4 frames (the stores' and indexes' tests).
#[allow(dead_code)]
pub fn sig_of(symbols: &[u32]) -> mocapdb::signature::Signature {
    use mocapdb::signature::{Run, Signature};
    Signature {
        runs: symbols
            .iter()
            .enumerate()
            .map(|(i, &s)| Run {
                symbol: s,
                start: 4 * i as u32,
                end: 4 * i as u32 + 4,
            })
            .collect(),
    }
}

/// A take's metadata: `name`, from `test/<name>`, at 120 fps, every one of `frames` classified.
#[allow(dead_code)]
pub fn meta(name: &str, frames: u32) -> mocapdb::store::TakeMeta {
    mocapdb::store::TakeMeta {
        name: name.into(),
        source: format!("test/{name}"),
        fps: 120.0,
        frames,
        classified_frames: frames,
    }
}
