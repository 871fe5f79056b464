//! Integration tests of the HTTP service: the real router on an ephemeral 127.0.0.1 port
//! (`cargo test --test suite api::`). A module of `tests/suite.rs` since issue 26, so the crate
//! links once for every integration test.

mod backup;
mod bodies;
mod bvh_export;
mod calibrations;
#[path = "../common/mod.rs"]
mod common;
mod cors;
mod disk;
mod estimate;
mod etags;
mod exports;
mod helpers;
mod internal;
mod loading;
mod metrics;
mod originals;
mod retrain;
mod schema;
mod search;
mod spec;
mod studio;
mod suggest;
mod tags;
mod takes;
mod viewer;
