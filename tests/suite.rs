//! The integration tests that need no browser and no Python, in one test binary: each file
//! beside this one is a module here (`tests/<name>.rs`, run as `suite::<name>::...`), so the
//! crate and its dependencies are linked once instead of once a file (`cargo test --test
//! suite <name>::` runs one of them). `tests/api/` (the HTTP service), `viewer_browser` and
//! `python_client` are test binaries of their own (`Cargo.toml`, `[[test]]`); a new file here
//! must be listed below or in `Cargo.toml` (`architecture::every_test_file_is_run` checks).
//! Each module includes `tests/common/mod.rs` itself, as it did as a binary of its own.
#![allow(clippy::duplicate_mod)]

#[path = "architecture.rs"]
mod architecture;
#[path = "c3d_import.rs"]
mod c3d_import;
#[path = "cli.rs"]
mod cli;
#[path = "client.rs"]
mod client;
#[path = "codec.rs"]
mod codec;
#[path = "generations.rs"]
mod generations;
#[path = "hostile.rs"]
mod hostile;
#[path = "index.rs"]
mod index;
#[path = "model.rs"]
mod model;
#[path = "readme.rs"]
mod readme;
#[path = "serve_cli.rs"]
mod serve_cli;
#[path = "skeleton_bones.rs"]
mod skeleton_bones;
#[path = "skeleton_import.rs"]
mod skeleton_import;
#[path = "store_crash.rs"]
mod store_crash;
#[path = "studio_files.rs"]
mod studio_files;
#[path = "train_real.rs"]
mod train_real;
