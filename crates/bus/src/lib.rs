//! crosswalk-bus: what every crosswalk process needs to speak on the Zenoh bus.
//!
//! - [`acl`]: the router's access control, made from a fleet registry;
//! - [`keys`]: the key space, every key expression under the prefix, written once;
//! - [`session`]: the Zenoh session options (`--zenoh-config`/`ZENOH_CONFIG`,
//!   `--connect`, `--listen`, `--mode`, credentials) and the configuration they make;
//! - [`wire`]: the translation between the protobuf messages and the law's types.
//!
//! The controller service and the fleet simulator both build on it, and so can an
//! integrator's own tools.

pub mod acl;
pub mod keys;
pub mod session;
pub mod wire;

pub use keys::KeySpace;
pub use session::{zenoh_config, ConfigError, SessionError, ZenohArgs, ZenohOptions};
