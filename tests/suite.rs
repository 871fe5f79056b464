//! Every integration test, in one test binary: each file beside this one is a module here
//! (`tests/<name>.rs`, run as `suite::<name>::...`), and so is `tests/api/` (the HTTP service,
//! `api::...`), so the crate and its dependencies are linked once, and their generic code
//! compiled once, instead of once a file (`cargo test --test suite <name>::` runs one of them;
//! the browser and Python tests are `viewer_browser::` and `python_client::`). A new file or
//! folder here must be listed below (`architecture::every_test_file_is_run` checks). Each
//! module includes `tests/common/mod.rs` itself, as it did as a binary of its own; the HTTP
//! client of the tests (`tests/client.rs`) is one module, `crate::client`.
#![allow(clippy::duplicate_mod)]

#[path = "api/mod.rs"]
mod api;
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
#[path = "python_client.rs"]
mod python_client;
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
#[path = "viewer_browser.rs"]
mod viewer_browser;
