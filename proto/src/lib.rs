//! Wire contract of the crosswalk controller: the `crosswalk.v1` protobuf package.
//!
//! The messages are defined in `proto/crosswalk/v1/*.proto` and compiled at build
//! time by prost-build, with the `protoc` shipped in the `protoc-bin-vendored`
//! crate (no system protoc needed).
//!
//! | message | direction | key expression (under the prefix, default `crosswalk/v1`) |
//! | --- | --- | --- |
//! | [`Perception`] | in | `vehicle/<vehicle_id>/perception` |
//! | [`AccelerationCommand`] | out | `vehicle/<vehicle_id>/command` |
//! | [`ModeChange`] | out | `vehicle/<vehicle_id>/mode` |
//! | [`VehicleStatus`] | queryable reply | a vehicle's current mode and last command |
//! | [`PerceptionBatch`] | in | `batch/<source_id>/perception`: many vehicles' perceptions |
//! | [`CommandBatch`] | out | `batch/<source_id>/command`: their commands and mode changes |
//!
//! Every Zenoh payload is a single message in **plain binary protobuf** encoding:
//! no framing, no envelope, no Rust-specific serialisation. Any Zenoh client in any
//! language (zenoh-python, zenoh-c, ...) can therefore talk to the controller from
//! the `.proto` files alone, e.g. with `protoc --python_out=. crosswalk/v1/*.proto`
//! and `Perception().SerializeToString()` in Python.
//!
//! Units are SI (m, s, m/s, m/s²) and times are nanoseconds since the Unix epoch.
//! Field numbers are the wire contract: they are never renumbered or reused.
//!
//! ```
//! use crosswalk_proto::{Message, Mode, Perception, PedestrianTrack, RoadGeometry};
//!
//! let perception = Perception {
//!     vehicle_id: "veh-1".into(),
//!     sequence: 1,
//!     stamp_ns: 1_700_000_000_000_000_000,
//!     distance_to_stop_m: 30.0,
//!     speed_mps: 4.5,
//!     lane: 0,
//!     road: Some(RoadGeometry { lanes: 2, lane_width_m: 3.5, crosswalk_width_m: 3.0 }),
//!     state_code: "CA".into(),
//!     pedestrians: vec![PedestrianTrack { id: 7, lateral_position_m: -1.0, lateral_velocity_mps: 1.2 }],
//! };
//! let bytes = perception.encode_to_vec();
//! assert_eq!(Perception::decode(bytes.as_slice()).unwrap(), perception);
//! assert_eq!(Mode::from_str_name("MODE_SPEED_UP"), Some(Mode::SpeedUp));
//! ```

/// Generated types of the `crosswalk.v1` protobuf package.
pub mod v1 {
    include!(concat!(env!("OUT_DIR"), "/crosswalk.v1.rs"));
}

pub use prost::{self, DecodeError, EncodeError, Message};
pub use v1::{
    AccelerationCommand, CommandBatch, Fallback, FallbackKind, Mode, ModeChange, PedestrianTrack,
    Perception, PerceptionBatch, Reason, Refusal, RoadGeometry, VehicleStatus,
};

/// Longest vehicle id the controller serves, bytes (UTF-8); a perception for a longer
/// one is refused and counted, and creates no state.
pub const MAX_VEHICLE_ID_BYTES: usize = 128;

/// Most perceptions one [`PerceptionBatch`] may carry; a larger batch is refused whole.
pub const MAX_BATCH_PERCEPTIONS: usize = 4096;

/// Largest [`PerceptionBatch`] payload accepted, bytes (checked before decoding): room for
/// [`MAX_BATCH_PERCEPTIONS`] perceptions with a full set of pedestrian tracks each.
pub const MAX_BATCH_BYTES: usize = 4 << 20;

#[cfg(test)]
mod tests {
    use super::*;

    fn perception_one_pedestrian() -> Perception {
        Perception {
            // A realistic fleet id, longer than a toy one.
            vehicle_id: "veh-0042-sf-mission".into(),
            sequence: u64::MAX - 1,
            stamp_ns: 1_767_225_600_123_456_789,
            distance_to_stop_m: 27.35,
            speed_mps: 4.5,
            lane: 1,
            road: Some(RoadGeometry {
                lanes: 4,
                lane_width_m: 3.5,
                crosswalk_width_m: 3.0,
            }),
            state_code: "DC".into(),
            pedestrians: vec![PedestrianTrack {
                id: u64::MAX,
                lateral_position_m: -0.75,
                lateral_velocity_mps: 1.2,
            }],
        }
    }

    fn command() -> AccelerationCommand {
        AccelerationCommand {
            vehicle_id: "veh-0042".into(),
            sequence: 9_001,
            stamp_ns: 1_767_225_600_200_000_000,
            perception_sequence: 8_999,
            accel_mps2: -2.0,
            mode: Mode::Yielding as i32,
            valid_until_ns: 1_767_225_600_400_000_000,
            fallback: Some(Fallback {
                kind: FallbackKind::Stop as i32,
                accel_mps2: -1.5,
                until_ns: 1_767_225_603_400_000_000,
            }),
            refusal: Refusal::Overload as i32,
        }
    }

    fn reason() -> Reason {
        Reason {
            cause: "comfortable_stop_possible".into(),
            invalid_field: String::new(),
            pedestrian_id: Some(0),
            state_code: "MA".into(),
            obligation: "stop".into(),
            zone: "half_roadway + 3.05 m".into(),
            distance_to_stop_m: 12.5,
            speed_mps: 4.5,
            comfort_stop_distance_m: 7.3125,
            max_stop_distance_m: 3.375,
            time_advantage_s: f64::NAN,
            speed_up_clearance_m: f64::NEG_INFINITY,
            brake_clearance_m: 0.0,
            speed_up_accel_mps2: 3.0,
        }
    }

    fn round_trip<M: Message + Default>(msg: &M) -> M {
        let bytes = msg.encode_to_vec();
        assert_eq!(bytes.len(), msg.encoded_len());
        M::decode(bytes.as_slice()).expect("a message we encoded decodes")
    }

    #[test]
    fn perception_round_trips_with_every_field() {
        let mut p = perception_one_pedestrian();
        p.distance_to_stop_m = -1.5; // past the stopping point: negative is legal
        p.pedestrians.push(PedestrianTrack {
            id: 8,
            lateral_position_m: 14.5,
            lateral_velocity_mps: -1.2,
        });
        let back = round_trip(&p);
        assert_eq!(back, p);
        assert_eq!(back.pedestrians.len(), 2);
        assert_eq!(back.pedestrians[1].lateral_velocity_mps, -1.2);
        assert_eq!(back.road.unwrap().lanes, 4);
    }

    #[test]
    fn default_perception_encodes_to_nothing_and_decodes_back() {
        // proto3: default scalars are not on the wire, and an absent `road` stays absent.
        let empty = Perception::default();
        assert!(empty.encode_to_vec().is_empty());
        let back = Perception::decode(&[][..]).unwrap();
        assert_eq!(back, empty);
        assert!(back.road.is_none());
    }

    #[test]
    fn acceleration_command_round_trips_every_mode() {
        for mode in [
            Mode::Driving,
            Mode::Yielding,
            Mode::HardBraking,
            Mode::SpeedUp,
            Mode::FailSafe,
        ] {
            let mut c = command();
            c.mode = mode as i32;
            c.accel_mps2 = if mode == Mode::SpeedUp { 2.0 } else { -9.0 };
            let back = round_trip(&c);
            assert_eq!(back, c);
            assert_eq!(back.mode(), mode);
        }
    }

    #[test]
    fn mode_change_round_trips_with_nan_and_infinite_reason_numbers() {
        let change = ModeChange {
            vehicle_id: "veh-0042".into(),
            from_mode: Mode::Driving as i32,
            to_mode: Mode::HardBraking as i32,
            reason: Some(reason()),
            stamp_ns: 1_767_225_600_300_000_000,
        };
        let back = round_trip(&change);
        assert_eq!(back.from_mode(), Mode::Driving);
        assert_eq!(back.to_mode(), Mode::HardBraking);
        assert_eq!(back.vehicle_id, change.vehicle_id);
        assert_eq!(back.stamp_ns, change.stamp_ns);
        let r = back.reason.expect("reason survives");
        // NaN != NaN, so PartialEq cannot compare the whole message: check field by field.
        assert!(r.time_advantage_s.is_nan(), "NaN ('not used') survives");
        assert_eq!(r.speed_up_clearance_m, f64::NEG_INFINITY);
        assert_eq!(r.brake_clearance_m, 0.0);
        assert_eq!(r.comfort_stop_distance_m, 7.3125);
        assert_eq!(r.max_stop_distance_m, 3.375);
        assert_eq!(r.cause, "comfortable_stop_possible");
        assert_eq!(r.obligation, "stop");
        assert_eq!(r.zone, "half_roadway + 3.05 m");
        assert_eq!(r.pedestrian_id, Some(0));
    }

    #[test]
    fn optional_pedestrian_id_distinguishes_absent_from_zero() {
        let mut r = reason();
        r.pedestrian_id = Some(0);
        let with_zero = r.encode_to_vec();
        r.pedestrian_id = None;
        let without = r.encode_to_vec();
        assert_ne!(with_zero, without, "Some(0) must be on the wire");
        assert_eq!(
            Reason::decode(with_zero.as_slice()).unwrap().pedestrian_id,
            Some(0)
        );
        assert_eq!(
            Reason::decode(without.as_slice()).unwrap().pedestrian_id,
            None
        );
    }

    #[test]
    fn invalid_input_reason_round_trips() {
        let r = Reason {
            cause: "invalid_input".into(),
            invalid_field: "speed_mps".into(),
            pedestrian_id: None,
            distance_to_stop_m: f64::NAN,
            speed_mps: f64::NAN,
            ..reason()
        };
        let back = round_trip(&r);
        assert_eq!(back.cause, "invalid_input");
        assert_eq!(back.invalid_field, "speed_mps");
        assert_eq!(back.pedestrian_id, None);
        assert!(back.speed_mps.is_nan() && back.distance_to_stop_m.is_nan());
    }

    #[test]
    fn vehicle_status_round_trips_with_and_without_last_command() {
        let mut status = VehicleStatus {
            vehicle_id: "veh-0042".into(),
            mode: Mode::FailSafe as i32,
            last_command: Some(command()),
            reason: Some(Reason {
                cause: "stale_input".into(),
                pedestrian_id: None,
                time_advantage_s: 1.5,
                speed_up_clearance_m: 2.0,
                ..reason()
            }),
            perception_age_ns: 250_000_000,
        };
        let back = round_trip(&status);
        assert_eq!(back, status);
        assert_eq!(back.mode(), Mode::FailSafe);
        assert_eq!(back.last_command.as_ref().unwrap().mode(), Mode::Yielding);

        status.last_command = None;
        let back = round_trip(&status);
        assert!(
            back.last_command.is_none(),
            "absent before the first command"
        );
        assert_eq!(back, status);
    }

    /// The field numbers are the wire contract: pin them with hand-computed bytes
    /// so a renumbering in a .proto file fails here, not in a Python client.
    #[test]
    fn field_numbers_match_the_documented_wire_contract() {
        let c = AccelerationCommand {
            vehicle_id: "v".into(),
            sequence: 1,
            stamp_ns: 2,
            perception_sequence: 3,
            accel_mps2: 1.0,
            mode: Mode::FailSafe as i32,
            valid_until_ns: 0,
            fallback: None,
            refusal: Refusal::None as i32,
        };
        let mut expected = vec![0x0a, 0x01, b'v', 0x10, 0x01, 0x18, 0x02, 0x20, 0x03, 0x29];
        expected.extend_from_slice(&1.0f64.to_le_bytes());
        expected.extend_from_slice(&[0x30, 0x05]);
        assert_eq!(c.encode_to_vec(), expected);
        // The contract's fields: 7 and 8, after everything a decoder without them knows,
        // so that decoder skips them and reads the rest unchanged.
        let with_contract = AccelerationCommand {
            valid_until_ns: 4,
            fallback: Some(Fallback {
                kind: FallbackKind::Clear as i32,
                accel_mps2: 2.0,
                until_ns: 5,
            }),
            ..c.clone()
        };
        expected.extend_from_slice(&[0x38, 0x04, 0x42, 13, 0x08, 0x02, 0x11]);
        expected.extend_from_slice(&2.0f64.to_le_bytes());
        expected.extend_from_slice(&[0x18, 0x05]);
        assert_eq!(with_contract.encode_to_vec(), expected);
        let refused = AccelerationCommand {
            refusal: Refusal::Overload as i32,
            ..with_contract
        };
        expected.extend_from_slice(&[0x48, 0x01]); // refusal = 9
        assert_eq!(refused.encode_to_vec(), expected);

        let p = Perception {
            vehicle_id: "v".into(),
            sequence: 1,
            stamp_ns: 2,
            distance_to_stop_m: 0.5,
            speed_mps: 0.25,
            lane: 3,
            road: Some(RoadGeometry {
                lanes: 4,
                lane_width_m: 0.0,
                crosswalk_width_m: 0.0,
            }),
            state_code: "CA".into(),
            pedestrians: vec![PedestrianTrack {
                id: 5,
                lateral_position_m: 0.0,
                lateral_velocity_mps: 0.0,
            }],
        };
        let mut expected = vec![0x0a, 0x01, b'v', 0x10, 0x01, 0x18, 0x02, 0x21];
        expected.extend_from_slice(&0.5f64.to_le_bytes());
        expected.push(0x29);
        expected.extend_from_slice(&0.25f64.to_le_bytes());
        expected.extend_from_slice(&[0x30, 0x03]); // lane = 6
        expected.extend_from_slice(&[0x3a, 0x02, 0x08, 0x04]); // road = 7 { lanes = 1 }
        expected.extend_from_slice(&[0x42, 0x02, b'C', b'A']); // state_code = 8
        expected.extend_from_slice(&[0x4a, 0x02, 0x08, 0x05]); // pedestrians = 9 { id = 1 }
        assert_eq!(p.encode_to_vec(), expected);

        let m = ModeChange {
            vehicle_id: String::new(),
            from_mode: Mode::Driving as i32,
            to_mode: Mode::SpeedUp as i32,
            reason: Some(Reason {
                pedestrian_id: Some(9),
                ..Reason::default()
            }),
            stamp_ns: 6,
        };
        // from = 2, to = 3, reason = 4 { pedestrian_id = 3 }, stamp_ns = 5
        let expected = [0x10, 0x01, 0x18, 0x04, 0x22, 0x02, 0x18, 0x09, 0x28, 0x06];
        assert_eq!(m.encode_to_vec(), expected);

        let s = VehicleStatus {
            vehicle_id: String::new(),
            mode: Mode::HardBraking as i32,
            last_command: Some(AccelerationCommand::default()),
            reason: None,
            perception_age_ns: 7,
        };
        // mode = 2, last_command = 3 (present, empty), perception_age_ns = 5
        assert_eq!(s.encode_to_vec(), [0x10, 0x03, 0x1a, 0x00, 0x28, 0x07]);
    }

    #[test]
    fn mode_enum_values_and_names_are_stable() {
        let expected = [
            (Mode::Unspecified, 0, "MODE_UNSPECIFIED"),
            (Mode::Driving, 1, "MODE_DRIVING"),
            (Mode::Yielding, 2, "MODE_YIELDING"),
            (Mode::HardBraking, 3, "MODE_HARD_BRAKING"),
            (Mode::SpeedUp, 4, "MODE_SPEED_UP"),
            (Mode::FailSafe, 5, "MODE_FAIL_SAFE"),
        ];
        for (mode, value, name) in expected {
            assert_eq!(mode as i32, value);
            assert_eq!(mode.as_str_name(), name);
            assert_eq!(Mode::from_str_name(name), Some(mode));
            assert_eq!(Mode::try_from(value), Ok(mode));
        }
        assert!(Mode::try_from(6).is_err());
    }

    #[test]
    fn unknown_mode_value_decodes_without_panic_and_reads_as_unspecified() {
        // A newer sender may use a mode this build does not know: mode = 6 = 42.
        let bytes = [0x30, 42];
        let c = AccelerationCommand::decode(&bytes[..]).unwrap();
        assert_eq!(c.mode, 42);
        assert_eq!(c.mode(), Mode::Unspecified);
    }

    #[test]
    fn unknown_fields_from_a_newer_sender_are_skipped() {
        let mut bytes = perception_one_pedestrian().encode_to_vec();
        // field 100, varint 1; field 101, length-delimited "xy"
        bytes.extend_from_slice(&[0xa0, 0x06, 0x01, 0xaa, 0x06, 0x02, b'x', b'y']);
        let back = Perception::decode(bytes.as_slice()).unwrap();
        assert_eq!(back, perception_one_pedestrian());
    }

    /// Decodes `bytes` as every message type, asserting all of them fail.
    fn assert_rejected_by_all(bytes: &[u8], what: &str) {
        assert!(Perception::decode(bytes).is_err(), "Perception: {what}");
        assert!(
            AccelerationCommand::decode(bytes).is_err(),
            "AccelerationCommand: {what}"
        );
        assert!(ModeChange::decode(bytes).is_err(), "ModeChange: {what}");
        assert!(Reason::decode(bytes).is_err(), "Reason: {what}");
        assert!(
            VehicleStatus::decode(bytes).is_err(),
            "VehicleStatus: {what}"
        );
    }

    #[test]
    fn garbage_bytes_are_an_error_not_a_panic() {
        assert_rejected_by_all(&[0xff; 16], "varint tag overflow");
        assert_rejected_by_all(&[0x0f], "wire type 7 does not exist");
        assert_rejected_by_all(&[0x0a, 0x10, b'a'], "length past the end");
        assert_rejected_by_all(&[0x00, 0x01], "field number 0");
        assert_rejected_by_all(b"{\"speed_mps\": 4.5}", "JSON is not protobuf");

        // Wrong wire type for a known field: sequence (2) as length-delimited.
        assert!(Perception::decode(&[0x12, 0x00][..]).is_err());
        // Invalid UTF-8 in a string field.
        assert!(Perception::decode(&[0x0a, 0x02, 0xff, 0xfe][..]).is_err());
        // A double (fixed64) cut short.
        assert!(Perception::decode(&[0x21, 0x00, 0x00, 0x00][..]).is_err());
    }

    #[test]
    fn every_truncation_of_a_valid_perception_is_handled() {
        let bytes = perception_one_pedestrian().encode_to_vec();
        let mut errors = 0;
        for cut in 0..bytes.len() {
            // Some prefixes end on a field boundary and are valid (shorter) messages;
            // the rest must be errors. Neither may panic, and none equals the original.
            match Perception::decode(&bytes[..cut]) {
                Ok(p) => assert_ne!(p, perception_one_pedestrian(), "cut at {cut}"),
                Err(_) => errors += 1,
            }
        }
        assert!(
            errors > bytes.len() / 2,
            "{errors} of {} cuts rejected",
            bytes.len()
        );
    }

    #[test]
    fn pseudo_random_bytes_never_panic() {
        // Deterministic xorshift64*: no dependency, reproducible.
        let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut next = || {
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            state.wrapping_mul(0x2545_f491_4f6c_dd1d)
        };
        let mut rejected = 0;
        let mut buf = Vec::new();
        for _ in 0..5_000 {
            let len = (next() % 64) as usize;
            buf.clear();
            buf.extend((0..len).map(|_| next() as u8));
            // Results vary; what matters is that decoding returns instead of panicking.
            if Perception::decode(buf.as_slice()).is_err() {
                rejected += 1;
            }
            let _ = AccelerationCommand::decode(buf.as_slice());
            let _ = ModeChange::decode(buf.as_slice());
            let _ = VehicleStatus::decode(buf.as_slice());
        }
        assert!(
            rejected > 4_000,
            "random bytes are mostly rejected: {rejected}"
        );
    }

    #[test]
    fn full_perception_with_one_pedestrian_is_small() {
        let p = perception_one_pedestrian();
        let len = p.encode_to_vec().len();
        // What the encoding gives, counted by hand: vehicle_id 2+19, sequence 1+10,
        // stamp_ns 1+9, distance and speed 9 each, lane 2, road 2+20, state_code 2+2,
        // one pedestrian 2+29 = 119 bytes, with every field set and maximal ids.
        assert_eq!(len, 119);
        assert!(len < 200, "{len} bytes");

        // Each further pedestrian with a maximal id costs 31 bytes (2 framing, 11 id,
        // 9 + 9 doubles): 64 pedestrians take 119 + 63 * 31 = 2072 bytes.
        let mut more = p.clone();
        more.pedestrians = vec![p.pedestrians[0]; 64];
        let per_ped = (more.encoded_len() - len) / 63;
        assert_eq!((more.encoded_len() - len) % 63, 0);
        assert_eq!(per_ped, 31, "bytes per pedestrian");
        assert_eq!(more.encoded_len(), 2_072);
    }
}
