//! Integration tests of the HTTP service: the real router on an ephemeral 127.0.0.1 port.
//! One test binary (modules below) so the crate links once.

mod estimate;
mod helpers;
mod spec;
mod takes;
mod viewer;
