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
