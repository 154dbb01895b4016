//! The controller's ROS 2 topics, relative to a vehicle's namespace, and their types:
//! written once, for the controller and for whoever drives it (the simulator, tests).

/// In: the vehicle's perception.
pub const PERCEPTION: &str = "crosswalk/perception";
/// Out: the acceleration command.
pub const COMMAND: &str = "crosswalk/command";
/// Out: the mode change, transient local.
pub const MODE: &str = "crosswalk/mode";
/// Out: Autoware's longitudinal command.
pub const LONGITUDINAL: &str = "crosswalk/longitudinal";
/// Out: Autoware's velocity factors.
pub const VELOCITY_FACTORS: &str = "crosswalk/velocity_factors";

pub const PERCEPTION_TYPE: &str = "crosswalk_msgs/msg/Perception";
pub const COMMAND_TYPE: &str = "crosswalk_msgs/msg/AccelerationCommand";
pub const MODE_TYPE: &str = "crosswalk_msgs/msg/ModeChange";
pub const LONGITUDINAL_TYPE: &str = "autoware_control_msgs/msg/Longitudinal";
pub const VELOCITY_FACTORS_TYPE: &str = "autoware_adapi_v1_msgs/msg/VelocityFactorArray";

/// The node every vehicle's endpoints belong to, in the vehicle's namespace.
pub const NODE_NAME: &str = "crosswalk_controller";

/// `/car_1/crosswalk/command`, or `/crosswalk/command` for the root namespace.
pub fn fully_qualified(namespace: Option<&str>, topic: &str) -> String {
    match namespace {
        Some(namespace) => format!("/{namespace}/{topic}"),
        None => format!("/{topic}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_type_has_a_hash_and_names_are_qualified() {
        for ty in [
            PERCEPTION_TYPE,
            COMMAND_TYPE,
            MODE_TYPE,
            LONGITUDINAL_TYPE,
            VELOCITY_FACTORS_TYPE,
        ] {
            assert!(crate::msg::type_hash(ty).is_ok(), "{ty}");
        }
        assert_eq!(
            fully_qualified(Some("car_1"), COMMAND),
            "/car_1/crosswalk/command"
        );
        assert_eq!(fully_qualified(None, PERCEPTION), "/crosswalk/perception");
    }
}
