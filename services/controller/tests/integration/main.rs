//! The controller's integration tests, one module per subject, in one test binary (they
//! share the service's Tokio, axum and Zenoh code, which each of nine binaries used to
//! compile again).
//!
//! One subject: `cargo test --workspace --test integration http_schema::`.

mod cli;
mod fleet;
mod fuzz_corpus;
mod http;
mod http_limits;
mod http_schema;
mod law_properties;
mod law_step;
mod restart;
mod store;
mod support;
