//! crosswalk-ros2: the controller's messages as ROS 2 sees them on Zenoh, without linking
//! ROS 2.
//!
//! - [`msg`]: the `.msg` definitions (the `crosswalk_msgs` package in `proto/ros2/`, and
//!   the standard and Autoware types it uses) and their REP-2016 type hashes, computed
//!   from the text;
//! - [`types`]: the messages as Rust values, field for field;
//! - [`cdr`]: their CDR payloads;
//! - [`rmw`]: rmw_zenoh's key expressions, liveliness tokens, QoS strings and attachment;
//! - [`bridge`]: zenoh-bridge-ros2dds's keys;
//! - [`convert`]: the translation between these messages and the protobuf contract the
//!   controller's fleet speaks;
//! - [`topics`]: the controller's topics and their types.

pub mod bridge;
pub mod cdr;
pub mod convert;
pub mod msg;
pub mod rmw;
pub mod topics;
pub mod types;
