//! The messages, field for field in the order of their `.msg` files: CDR has no field
//! names or tags, so the order is the contract (the suite checks it against an
//! independent decoder, field by field).

use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// A time in ns since the Unix epoch; times before 1970 or after 2106 saturate.
    pub fn from_ns(ns: u64) -> Time {
        Time {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// ns since the Unix epoch; a negative time is 0.
    pub fn to_ns(self) -> u64 {
        u64::try_from(self.sec).unwrap_or(0) * 1_000_000_000 + u64::from(self.nanosec)
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `crosswalk_msgs/msg/Mode`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Mode {
    pub value: u8,
}

impl Mode {
    pub const UNSPECIFIED: u8 = 0;
    pub const DRIVING: u8 = 1;
    pub const YIELDING: u8 = 2;
    pub const HARD_BRAKING: u8 = 3;
    pub const SPEED_UP: u8 = 4;
    pub const FAIL_SAFE: u8 = 5;
}

/// `crosswalk_msgs/msg/RoadGeometry`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RoadGeometry {
    pub lanes: u32,
    pub lane_width_m: f64,
    pub crosswalk_width_m: f64,
}

/// `crosswalk_msgs/msg/PedestrianTrack`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PedestrianTrack {
    pub id: u64,
    pub lateral_position_m: f64,
    pub lateral_velocity_mps: f64,
}

/// `crosswalk_msgs/msg/Perception`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Perception {
    pub header: Header,
    pub sequence: u64,
    pub distance_to_stop_m: f64,
    pub speed_mps: f64,
    pub lane: u32,
    pub road: RoadGeometry,
    pub state_code: String,
    pub pedestrians: Vec<PedestrianTrack>,
}

/// `crosswalk_msgs/msg/AccelerationCommand`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AccelerationCommand {
    pub header: Header,
    pub sequence: u64,
    pub perception_sequence: u64,
    pub accel_mps2: f64,
    pub mode: Mode,
    pub valid_until: Time,
    pub fallback: Fallback,
}

/// `crosswalk_msgs/msg/Fallback`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Fallback {
    pub kind: u8,
    pub accel_mps2: f64,
    pub until: Time,
}

impl Fallback {
    pub const UNSPECIFIED: u8 = 0;
    pub const STOP: u8 = 1;
    pub const CLEAR: u8 = 2;
}

/// `crosswalk_msgs/msg/Reason`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Reason {
    pub cause: String,
    pub invalid_field: String,
    pub has_pedestrian_id: bool,
    pub pedestrian_id: u64,
    pub state_code: String,
    pub obligation: String,
    pub zone: String,
    pub distance_to_stop_m: f64,
    pub speed_mps: f64,
    pub comfort_stop_distance_m: f64,
    pub max_stop_distance_m: f64,
    pub time_advantage_s: f64,
    pub speed_up_clearance_m: f64,
    pub brake_clearance_m: f64,
    pub speed_up_accel_mps2: f64,
}

/// `crosswalk_msgs/msg/ModeChange`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ModeChange {
    pub header: Header,
    pub from_mode: Mode,
    pub to_mode: Mode,
    pub reason: Reason,
}

/// `autoware_control_msgs/msg/Longitudinal`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Longitudinal {
    pub stamp: Time,
    pub control_time: Time,
    /// m/s.
    pub velocity: f32,
    /// m/s².
    pub acceleration: f32,
    /// m/s³.
    pub jerk: f32,
    pub is_defined_acceleration: bool,
    pub is_defined_jerk: bool,
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    /// No rotation, as the `.msg` file's defaults say.
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `unique_identifier_msgs/msg/UUID`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Uuid {
    pub uuid: [u8; 16],
}

/// `autoware_adapi_v1_msgs/msg/CooperationDecision`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CooperationDecision {
    pub decision: u8,
}

/// `autoware_adapi_v1_msgs/msg/CooperationStatus`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CooperationStatus {
    pub uuid: Uuid,
    pub autonomous: CooperationDecision,
    pub cooperator: CooperationDecision,
    pub cancellable: bool,
}

/// `autoware_adapi_v1_msgs/msg/VelocityFactor`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct VelocityFactor {
    pub pose: Pose,
    /// m.
    pub distance: f32,
    pub status: u16,
    pub behavior: String,
    pub sequence: String,
    pub detail: String,
    /// At most one.
    pub cooperation: Vec<CooperationStatus>,
}

impl VelocityFactor {
    pub const UNKNOWN: u16 = 0;
    pub const APPROACHING: u16 = 1;
    pub const STOPPED: u16 = 2;
    /// `PlanningBehavior.CROSSWALK`.
    pub const CROSSWALK: &'static str = "crosswalk";
}

/// `autoware_adapi_v1_msgs/msg/VelocityFactorArray`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct VelocityFactorArray {
    pub header: Header,
    pub factors: Vec<VelocityFactor>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cdr::{decode, encode, CdrError};

    #[test]
    fn longitudinal_is_the_34_bytes_rosbags_writes() {
        let message = Longitudinal {
            stamp: Time {
                sec: 1_700_000_000,
                nanosec: 5,
            },
            acceleration: -2.5,
            is_defined_acceleration: true,
            ..Longitudinal::default()
        };
        let bytes = encode(&message).unwrap();
        let mut expected = vec![0x00, 0x01, 0x00, 0x00];
        expected.extend_from_slice(&[0x00, 0xf1, 0x53, 0x65, 0x05, 0x00, 0x00, 0x00]);
        expected.extend_from_slice(&[0; 8]);
        expected.extend_from_slice(&[0; 4]);
        expected.extend_from_slice(&[0x00, 0x00, 0x20, 0xc0]);
        expected.extend_from_slice(&[0; 4]);
        expected.extend_from_slice(&[0x01, 0x00]);
        assert_eq!(bytes, expected);
        assert_eq!(decode::<Longitudinal>(&bytes), Ok(message));
    }

    #[test]
    fn velocity_factors_are_aligned_as_rosbags_aligns_them() {
        let message = VelocityFactorArray {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "map".to_owned(),
            },
            factors: vec![VelocityFactor {
                pose: Pose {
                    position: Point {
                        x: 1.0,
                        y: 2.0,
                        z: 0.0,
                    },
                    orientation: Quaternion::default(),
                },
                distance: 12.5,
                status: VelocityFactor::APPROACHING,
                behavior: VelocityFactor::CROSSWALK.to_owned(),
                ..VelocityFactor::default()
            }],
        };
        let bytes = encode(&message).unwrap();
        assert_eq!(bytes.len(), 128);
        assert_eq!(&bytes[0x10..0x14], b"map\0");
        // x: a float64 aligned to 8 from the byte after the header.
        assert_eq!(&bytes[0x1c..0x24], &1.0f64.to_le_bytes());
        assert_eq!(&bytes[0x54..0x58], &12.5f32.to_le_bytes());
        assert_eq!(&bytes[0x60..0x6a], b"crosswalk\0");
        assert_eq!(decode::<VelocityFactorArray>(&bytes), Ok(message));
    }

    #[test]
    fn a_perception_round_trips_and_bad_payloads_are_refused() {
        let message = Perception {
            header: Header {
                stamp: Time::from_ns(1_767_225_600_123_456_789),
                frame_id: "base_link".to_owned(),
            },
            sequence: 42,
            distance_to_stop_m: 20.0,
            speed_mps: 4.5,
            lane: 1,
            road: RoadGeometry {
                lanes: 4,
                lane_width_m: 3.5,
                crosswalk_width_m: 3.0,
            },
            state_code: "CA".to_owned(),
            pedestrians: vec![PedestrianTrack {
                id: 7,
                lateral_position_m: -1.0,
                lateral_velocity_mps: 1.2,
            }],
        };
        let bytes = encode(&message).unwrap();
        assert_eq!(decode::<Perception>(&bytes), Ok(message.clone()));
        assert_eq!(message.header.stamp.to_ns(), 1_767_225_600_123_456_789);
        assert_eq!(decode::<Perception>(&bytes[..3]), Err(CdrError::Truncated));
        assert!(matches!(
            decode::<Perception>(&bytes[..bytes.len() - 9]),
            Err(CdrError::Body(_))
        ));
        let mut xcdr2 = bytes.clone();
        xcdr2[1] = 0x07;
        assert_eq!(
            decode::<Perception>(&xcdr2),
            Err(CdrError::Encapsulation([0x00, 0x07]))
        );
        let mut padded = bytes.clone();
        padded.extend_from_slice(&[0, 0, 0]);
        assert_eq!(decode::<Perception>(&padded), Ok(message));
        assert_eq!(
            decode::<Perception>(&vec![0; 70_000]),
            Err(CdrError::TooLarge(70_000))
        );
        // A sequence claiming four billion tracks ends with the payload, not in memory.
        let mut huge = encode(&Perception::default()).unwrap();
        let count_at = huge.len() - 4;
        huge[count_at..].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(matches!(
            decode::<Perception>(&huge),
            Err(CdrError::Body(_))
        ));
    }
}
