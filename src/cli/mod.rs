//! Subcommand implementations too large for `main.rs`, one file per capability.

pub mod codec;
pub mod eval;
pub mod index;
pub mod serve;
