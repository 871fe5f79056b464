//! Integration tests of the HTTP service: the real router on an ephemeral 127.0.0.1 port.
//! One test binary (modules below) so the crate links once.

mod backup;
mod bodies;
mod bvh_export;
mod calibrations;
#[path = "../client.rs"]
mod client;
#[path = "../common/mod.rs"]
mod common;
mod cors;
mod disk;
mod estimate;
mod etags;
mod exports;
mod helpers;
mod internal;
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
