//! Translation between the ROS 2 messages and the protobuf messages (`crosswalk-proto`)
//! the controller's fleet steps and answers, so that one vehicle has one state whichever
//! way its perception came. The vehicle's id is its ROS 2 namespace, not a field.

use crosswalk_proto as wire;

use crate::types::{
    AccelerationCommand, Fallback, Header, Longitudinal, Mode, ModeChange, PedestrianTrack,
    Perception, Reason, RoadGeometry, Time, VelocityFactor, VelocityFactorArray,
};

/// The frame the controller's messages are stamped in: it knows distances along the
/// road, not a map pose.
pub const FRAME_ID: &str = "base_link";

fn header(stamp_ns: u64) -> Header {
    Header {
        stamp: Time::from_ns(stamp_ns),
        frame_id: FRAME_ID.to_owned(),
    }
}

/// The protobuf perception for vehicle `vehicle_id`'s ROS 2 perception: the stamp is the
/// header's, the rest field for field.
pub fn perception_to_wire(vehicle_id: &str, p: &Perception) -> wire::Perception {
    wire::Perception {
        vehicle_id: vehicle_id.to_owned(),
        sequence: p.sequence,
        stamp_ns: p.header.stamp.to_ns(),
        distance_to_stop_m: p.distance_to_stop_m,
        speed_mps: p.speed_mps,
        lane: p.lane,
        road: Some(wire::RoadGeometry {
            lanes: p.road.lanes,
            lane_width_m: p.road.lane_width_m,
            crosswalk_width_m: p.road.crosswalk_width_m,
        }),
        state_code: p.state_code.clone(),
        pedestrians: p
            .pedestrians
            .iter()
            .map(|t| wire::PedestrianTrack {
                id: t.id,
                lateral_position_m: t.lateral_position_m,
                lateral_velocity_mps: t.lateral_velocity_mps,
            })
            .collect(),
    }
}

/// The ROS 2 perception a vehicle (or a simulated one) sends for a protobuf one.
pub fn perception_from_wire(p: &wire::Perception) -> Perception {
    let road = p.road.unwrap_or_default();
    Perception {
        header: header(p.stamp_ns),
        sequence: p.sequence,
        distance_to_stop_m: p.distance_to_stop_m,
        speed_mps: p.speed_mps,
        lane: p.lane,
        road: RoadGeometry {
            lanes: road.lanes,
            lane_width_m: road.lane_width_m,
            crosswalk_width_m: road.crosswalk_width_m,
        },
        state_code: p.state_code.clone(),
        pedestrians: p
            .pedestrians
            .iter()
            .map(|t| PedestrianTrack {
                id: t.id,
                lateral_position_m: t.lateral_position_m,
                lateral_velocity_mps: t.lateral_velocity_mps,
            })
            .collect(),
    }
}

/// The ROS 2 mode of a protobuf mode; both number the modes alike, and anything unknown
/// to this version is `UNSPECIFIED`.
pub fn mode(wire_mode: i32) -> Mode {
    Mode {
        value: u8::try_from(wire_mode)
            .ok()
            .filter(|m| *m <= Mode::FAIL_SAFE)
            .unwrap_or(Mode::UNSPECIFIED),
    }
}

pub fn command_from_wire(c: &wire::AccelerationCommand) -> AccelerationCommand {
    AccelerationCommand {
        header: header(c.stamp_ns),
        sequence: c.sequence,
        perception_sequence: c.perception_sequence,
        accel_mps2: c.accel_mps2,
        mode: mode(c.mode),
        valid_until: Time::from_ns(c.valid_until_ns),
        fallback: c
            .fallback
            .as_ref()
            .map_or(Fallback::default(), |f| Fallback {
                kind: u8::try_from(f.kind)
                    .ok()
                    .filter(|k| *k <= Fallback::CLEAR)
                    .unwrap_or(Fallback::UNSPECIFIED),
                accel_mps2: f.accel_mps2,
                until: Time::from_ns(f.until_ns),
            }),
    }
}

/// The protobuf command for vehicle `vehicle_id`'s ROS 2 one (what a simulated vehicle
/// on the ROS 2 path reads back).
pub fn command_to_wire(vehicle_id: &str, c: &AccelerationCommand) -> wire::AccelerationCommand {
    wire::AccelerationCommand {
        vehicle_id: vehicle_id.to_owned(),
        sequence: c.sequence,
        stamp_ns: c.header.stamp.to_ns(),
        perception_sequence: c.perception_sequence,
        accel_mps2: c.accel_mps2,
        mode: i32::from(c.mode.value),
        valid_until_ns: c.valid_until.to_ns(),
        // A zero `valid_until` carries no contract, and so no fallback.
        fallback: (c.valid_until != Time::default()).then(|| wire::Fallback {
            kind: i32::from(c.fallback.kind),
            accel_mps2: c.fallback.accel_mps2,
            until_ns: c.fallback.until.to_ns(),
        }),
        // Vehicles on the ROS 2 path are decided as they come and never refused.
        refusal: wire::Refusal::None as i32,
    }
}

pub fn reason_from_wire(r: &wire::Reason) -> Reason {
    Reason {
        cause: r.cause.clone(),
        invalid_field: r.invalid_field.clone(),
        has_pedestrian_id: r.pedestrian_id.is_some(),
        pedestrian_id: r.pedestrian_id.unwrap_or(0),
        state_code: r.state_code.clone(),
        obligation: r.obligation.clone(),
        zone: r.zone.clone(),
        distance_to_stop_m: r.distance_to_stop_m,
        speed_mps: r.speed_mps,
        comfort_stop_distance_m: r.comfort_stop_distance_m,
        max_stop_distance_m: r.max_stop_distance_m,
        time_advantage_s: r.time_advantage_s,
        speed_up_clearance_m: r.speed_up_clearance_m,
        brake_clearance_m: r.brake_clearance_m,
        speed_up_accel_mps2: r.speed_up_accel_mps2,
    }
}

pub fn mode_change_from_wire(m: &wire::ModeChange) -> ModeChange {
    ModeChange {
        header: header(m.stamp_ns),
        from_mode: mode(m.from_mode),
        to_mode: mode(m.to_mode),
        reason: m.reason.as_ref().map(reason_from_wire).unwrap_or_default(),
    }
}

/// Whether the vehicle is, in `wire_mode`, bringing itself to rest.
fn stopping(wire_mode: i32) -> bool {
    matches!(
        wire::Mode::try_from(wire_mode),
        Ok(wire::Mode::Yielding | wire::Mode::HardBraking | wire::Mode::FailSafe)
    )
}

/// Autoware's longitudinal command for `c`: its acceleration (defined), and the velocity
/// the vehicle is headed for: zero while it brings itself to rest, the speed limit
/// otherwise.
pub fn longitudinal(c: &wire::AccelerationCommand, speed_limit_mps: f64) -> Longitudinal {
    let stamp = Time::from_ns(c.stamp_ns);
    Longitudinal {
        stamp,
        control_time: stamp,
        velocity: if stopping(c.mode) {
            0.0
        } else {
            speed_limit_mps as f32
        },
        acceleration: c.accel_mps2 as f32,
        jerk: 0.0,
        is_defined_acceleration: true,
        is_defined_jerk: false,
    }
}

/// Below this speed a vehicle that is bringing itself to rest counts as stopped, m/s.
pub const STOPPED_BELOW_MPS: f64 = 0.05;

fn number(value: f64, unit: &str) -> String {
    if value.is_nan() {
        "-".to_owned()
    } else {
        format!("{value:.2} {unit}")
    }
}

/// Why the vehicle slows, in words and numbers, for Autoware's `VelocityFactor.detail`:
/// `yielding: comfortable_stop_possible; pedestrian 7; d 20.00 m; v 4.50 m/s; ...`.
pub fn detail(mode_name: &str, r: &wire::Reason) -> String {
    let mut parts = vec![format!("{mode_name}: {}", r.cause)];
    if !r.invalid_field.is_empty() {
        parts.push(format!("field {}", r.invalid_field));
    }
    if let Some(id) = r.pedestrian_id {
        parts.push(format!("pedestrian {id}"));
    }
    parts.push(format!(
        "rule {} {} ({})",
        r.obligation, r.zone, r.state_code
    ));
    parts.push(format!("d {}", number(r.distance_to_stop_m, "m")));
    parts.push(format!("v {}", number(r.speed_mps, "m/s")));
    parts.push(format!("d_cmf {}", number(r.comfort_stop_distance_m, "m")));
    parts.push(format!("d_max {}", number(r.max_stop_distance_m, "m")));
    parts.push(format!("t_adv {}", number(r.time_advantage_s, "s")));
    parts.join("; ")
}

/// Autoware's "why it slows" for one vehicle: while it brings itself to rest for the
/// crosswalk, one `crosswalk` factor at the stopping point, `distance_to_stop_m` ahead of
/// the front bumper, APPROACHING or (below [`STOPPED_BELOW_MPS`]) STOPPED, with the
/// reason in its detail; otherwise none.
pub fn velocity_factors(
    c: &wire::AccelerationCommand,
    reason: &wire::Reason,
    distance_to_stop_m: f64,
    speed_mps: f64,
) -> VelocityFactorArray {
    let factors = if stopping(c.mode) {
        let mode_name = wire::Mode::try_from(c.mode)
            .map(|m| m.as_str_name())
            .unwrap_or("MODE_UNSPECIFIED");
        let mode_name = mode_name.trim_start_matches("MODE_").to_ascii_lowercase();
        vec![VelocityFactor {
            distance: distance_to_stop_m as f32,
            status: if speed_mps < STOPPED_BELOW_MPS {
                VelocityFactor::STOPPED
            } else {
                VelocityFactor::APPROACHING
            },
            behavior: VelocityFactor::CROSSWALK.to_owned(),
            detail: detail(&mode_name, reason),
            ..VelocityFactor::default()
        }]
    } else {
        Vec::new()
    };
    VelocityFactorArray {
        header: header(c.stamp_ns),
        factors,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wire_perception() -> wire::Perception {
        wire::Perception {
            vehicle_id: "car_1".to_owned(),
            sequence: 9,
            stamp_ns: 1_767_225_600_000_000_123,
            distance_to_stop_m: 18.5,
            speed_mps: 4.5,
            lane: 1,
            road: Some(wire::RoadGeometry {
                lanes: 4,
                lane_width_m: 3.5,
                crosswalk_width_m: 3.0,
            }),
            state_code: "CA".to_owned(),
            pedestrians: vec![wire::PedestrianTrack {
                id: 7,
                lateral_position_m: -1.0,
                lateral_velocity_mps: 1.2,
            }],
        }
    }

    #[test]
    fn a_perception_crosses_both_ways_unchanged() {
        let wire = wire_perception();
        let ros = perception_from_wire(&wire);
        assert_eq!(ros.header.frame_id, FRAME_ID);
        assert_eq!(perception_to_wire("car_1", &ros), wire);
    }

    #[test]
    fn commands_and_modes_keep_their_numbers() {
        let command = wire::AccelerationCommand {
            vehicle_id: "car_1".to_owned(),
            sequence: 3,
            stamp_ns: 1_767_225_600_500_000_000,
            perception_sequence: 9,
            accel_mps2: -2.0,
            mode: wire::Mode::Yielding as i32,
            valid_until_ns: 1_767_225_600_700_000_000,
            fallback: Some(wire::Fallback {
                kind: wire::FallbackKind::Stop as i32,
                accel_mps2: -1.25,
                until_ns: 1_767_225_604_300_000_001,
            }),
            refusal: wire::Refusal::None as i32,
        };
        let ros = command_from_wire(&command);
        assert_eq!(ros.mode.value, Mode::YIELDING);
        assert_eq!(ros.fallback.kind, Fallback::STOP);
        assert_eq!(command_to_wire("car_1", &ros), command);
        // Without a contract, none comes back.
        let legacy = wire::AccelerationCommand {
            valid_until_ns: 0,
            fallback: None,
            ..command
        };
        assert_eq!(
            command_to_wire("car_1", &command_from_wire(&legacy)),
            legacy
        );
        assert_eq!(mode(wire::Mode::FailSafe as i32).value, Mode::FAIL_SAFE);
        assert_eq!(mode(99).value, Mode::UNSPECIFIED);
        assert_eq!(mode(-1).value, Mode::UNSPECIFIED);
    }

    #[test]
    fn autoware_sees_the_stop_and_why() {
        let mut command = wire::AccelerationCommand {
            stamp_ns: 1_000_000_000,
            accel_mps2: -2.0,
            mode: wire::Mode::Yielding as i32,
            ..wire::AccelerationCommand::default()
        };
        let reason = wire::Reason {
            cause: "comfortable_stop_possible".to_owned(),
            pedestrian_id: Some(7),
            state_code: "CA".to_owned(),
            obligation: "yield".to_owned(),
            zone: "full_roadway".to_owned(),
            distance_to_stop_m: 20.0,
            speed_mps: 4.5,
            comfort_stop_distance_m: 5.0625,
            max_stop_distance_m: 1.125,
            time_advantage_s: f64::NAN,
            ..wire::Reason::default()
        };
        let longitudinal = longitudinal(&command, 4.5);
        assert_eq!(longitudinal.velocity, 0.0);
        assert_eq!(longitudinal.acceleration, -2.0);
        assert!(longitudinal.is_defined_acceleration && !longitudinal.is_defined_jerk);
        let factors = velocity_factors(&command, &reason, 12.5, 3.0);
        let [factor] = &factors.factors[..] else {
            panic!("one factor while yielding: {factors:?}");
        };
        assert_eq!(factor.behavior, "crosswalk");
        assert_eq!(factor.status, VelocityFactor::APPROACHING);
        assert_eq!(factor.distance, 12.5);
        assert_eq!(
            factor.detail,
            "yielding: comfortable_stop_possible; pedestrian 7; rule yield full_roadway (CA); d 20.00 m; v 4.50 m/s; d_cmf 5.06 m; d_max 1.12 m; t_adv -"
        );
        assert_eq!(
            velocity_factors(&command, &reason, 0.2, 0.0).factors[0].status,
            VelocityFactor::STOPPED
        );
        command.mode = wire::Mode::Driving as i32;
        assert!(velocity_factors(&command, &reason, 12.5, 4.5)
            .factors
            .is_empty());
        assert_eq!(super::longitudinal(&command, 4.5).velocity, 4.5);
    }
}
