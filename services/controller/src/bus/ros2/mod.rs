//! The ROS 2 interface: the same fleet, for ROS 2 nodes on rmw_zenoh and for DDS topics
//! that zenoh-bridge-ros2dds puts on Zenoh. A vehicle is its ROS 2 namespace
//! (`/car_1/crosswalk/perception` is vehicle `car_1`), or the configured
//! `--ros2-vehicle` for topics without one.
//!
//! Per vehicle, relative to its namespace:
//!
//! | topic | direction | type | QoS |
//! | --- | --- | --- | --- |
//! | `crosswalk/perception` | in | `crosswalk_msgs/msg/Perception` | any |
//! | `crosswalk/command` | out | `crosswalk_msgs/msg/AccelerationCommand` | best effort, volatile, depth 1 |
//! | `crosswalk/mode` | out | `crosswalk_msgs/msg/ModeChange` | reliable, transient local, depth 1 |
//! | `crosswalk/longitudinal` | out | `autoware_control_msgs/msg/Longitudinal` | best effort, volatile, depth 1 |
//! | `crosswalk/velocity_factors` | out | `autoware_adapi_v1_msgs/msg/VelocityFactorArray` | reliable, volatile, depth 1 |
//!
//! A perception goes through the same checks, sequence numbers, watchdog and FAIL_SAFE
//! as one on the protobuf keys, and a vehicle heard on ROS 2 is answered there, until it
//! is heard on other keys.

mod endpoints;
mod ingress;

pub(super) use endpoints::Ros2Routes;

pub(super) use crosswalk_ros2::topics::{
    fully_qualified, COMMAND as COMMAND_TOPIC, COMMAND_TYPE, LONGITUDINAL as LONGITUDINAL_TOPIC,
    LONGITUDINAL_TYPE, MODE as MODE_TOPIC, MODE_TYPE, NODE_NAME, PERCEPTION as PERCEPTION_TOPIC,
    PERCEPTION_TYPE, VELOCITY_FACTORS as VELOCITY_FACTORS_TOPIC, VELOCITY_FACTORS_TYPE,
};

/// How a vehicle's ROS 2 samples travel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Transport {
    /// rmw_zenoh: typed keys, attachments, liveliness tokens.
    Rmw,
    /// zenoh-bridge-ros2dds: the topic as the key, CDR alone.
    Bridge,
}

/// The key expressions a vehicle's ROS 2 perceptions arrive on, and their transport: on
/// rmw_zenoh any one-chunk namespace and any type hash (the hash is checked on arrival,
/// so a wrong one is counted, not ignored), and the root namespace when a vehicle is
/// configured for it; the same behind a bridge.
pub(super) fn perception_keyexprs(
    options: &crate::config::Ros2Options,
) -> Vec<(String, Transport)> {
    let mut keys = Vec::new();
    let dds_type = crosswalk_ros2::msg::dds_type_name(PERCEPTION_TYPE);
    if options.rmw.is_some() {
        let domain = options.domain;
        keys.push((
            format!("{domain}/*/{PERCEPTION_TOPIC}/{dds_type}/*"),
            Transport::Rmw,
        ));
        if options.root_vehicle.is_some() {
            keys.push((
                format!("{domain}/{PERCEPTION_TOPIC}/{dds_type}/*"),
                Transport::Rmw,
            ));
        }
    }
    if let Some(bridge) = &options.bridge_namespace {
        let prefix = if bridge.is_empty() {
            String::new()
        } else {
            format!("{bridge}/")
        };
        keys.push((format!("{prefix}*/{PERCEPTION_TOPIC}"), Transport::Bridge));
        if options.root_vehicle.is_some() {
            keys.push((format!("{prefix}{PERCEPTION_TOPIC}"), Transport::Bridge));
        }
    }
    keys
}
