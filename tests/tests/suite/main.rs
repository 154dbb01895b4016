//! The workspace's behaviour tests, one module per subject, in one test binary: linked
//! once, they build in a fraction of the time that a binary per subject, each
//! instantiating the same Zenoh and Tokio code, would take. The network-namespace
//! topology test stays a binary of its own (`tests/netns_topology.rs`): it times
//! failovers, and runs best without the rest of the suite beside it.
//!
//! One subject: `cargo test -p crosswalk-tests --test suite pomdp::`.

mod api_conformance;
mod bus_batch;
mod bus_commands;
mod bus_faults;
mod bus_sharding;
mod bus_simulation;
mod bus_status;
mod bus_watchdog;
mod config_sync;
mod deploy_manifests;
mod documents;
mod fleet_sim_bus;
mod paper_claims;
mod paper_trials;
mod pomdp;
mod python_client;
mod ros2;
mod study;
mod workspace;
