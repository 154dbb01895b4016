//! The controller's integration tests, one module per subject, in one test binary (they
//! share the service's Tokio, axum and Zenoh code, which separate binaries would each
//! compile and link again).
//!
//! One subject: `cargo test --workspace --test integration http_refusals::`.

mod cli;
mod fleet;
mod http;
mod http_limits;
mod http_refusals;
mod restart;
mod store;
mod support;
