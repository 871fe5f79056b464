//! Helpers shared by the integration tests (each test file includes this with `mod common;`).

use std::path::PathBuf;

/// The crate's root folder.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `../shared/data/<sub>` when present; otherwise `None` and a line saying the test skips.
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
