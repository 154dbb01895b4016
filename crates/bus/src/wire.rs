//! The translation between the wire messages (`crosswalk-proto`) and the law's types
//! (`crosswalk-law`), both ways, for single perceptions and batches alike.
//!
//! Into the law: [`decode_perception`] and [`decode_batch`] take payloads, then
//! [`state_code`] and [`perceived`] turn a `Perception` into what the law's
//! [`crosswalk_law::Inputs`] are made of, naming the [`InputField`] that does not fit.
//! Out of it: [`mode_to_wire`], [`reason_to_wire`] and [`mode_change`] for what the
//! controller publishes, [`perception`], [`mode_from_wire`] and [`received_command`]
//! for what a vehicle (or a simulated one) sends and reads back. The numbers' validity (finite, in range) is the
//! law's own check ([`crosswalk_law::input_fault`]), not this module's.

use crosswalk_law::rule_table::StateCode;
use crosswalk_law::{
    Cause, Command, FallbackKind, InputField, Mode, Obligation, PedestrianTrack, Reason,
    ReceivedCommand, RoadGeometry, Zone, MAX_PEDESTRIANS,
};
use crosswalk_proto::{self as wire, Message};

/// Why a `PerceptionBatch` was refused whole, before any of its perceptions was looked at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatchFault {
    /// Not a `PerceptionBatch`, or larger than [`wire::MAX_BATCH_BYTES`].
    Payload,
    /// More than [`wire::MAX_BATCH_PERCEPTIONS`] perceptions.
    Size,
}

/// A batch refused whole.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{detail}")]
pub struct BatchRefused {
    pub fault: BatchFault,
    pub detail: String,
}

/// A perception payload, or `None` when it does not decode (refused as
/// [`InputField::Payload`]).
pub fn decode_perception(payload: &[u8]) -> Option<wire::Perception> {
    wire::Perception::decode(payload).ok()
}

/// A batch payload within [`wire::MAX_BATCH_BYTES`] and [`wire::MAX_BATCH_PERCEPTIONS`].
/// The size is checked before decoding, so an oversized payload costs nothing.
pub fn decode_batch(payload: &[u8]) -> Result<wire::PerceptionBatch, BatchRefused> {
    if payload.len() > wire::MAX_BATCH_BYTES {
        return Err(BatchRefused {
            fault: BatchFault::Payload,
            detail: format!(
                "{} bytes, more than {}",
                payload.len(),
                wire::MAX_BATCH_BYTES
            ),
        });
    }
    let batch = wire::PerceptionBatch::decode(payload).map_err(|err| BatchRefused {
        fault: BatchFault::Payload,
        detail: format!("not a PerceptionBatch: {err}"),
    })?;
    if batch.perceptions.len() > wire::MAX_BATCH_PERCEPTIONS {
        return Err(BatchRefused {
            fault: BatchFault::Size,
            detail: format!(
                "{} perceptions, more than {}",
                batch.perceptions.len(),
                wire::MAX_BATCH_PERCEPTIONS
            ),
        });
    }
    Ok(batch)
}

/// The jurisdiction a perception names. Whether a rule exists for it is the caller's
/// question (an operator's settings hold the rules).
pub fn state_code(perception: &wire::Perception) -> Result<StateCode, InputField> {
    StateCode::parse(&perception.state_code).map_err(|_| InputField::StateCode)
}

/// What a perception says, in the law's types: its wire form without the vehicle id,
/// sequence and jurisdiction, which the service checks apart.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Perceived<'a> {
    /// When the perception was taken, ns since the Unix epoch (the sender's clock).
    pub stamp_ns: u64,
    pub distance_to_stop_m: f64,
    pub speed_mps: f64,
    pub ego_lane: u8,
    pub road: RoadGeometry,
    pub pedestrians: &'a [PedestrianTrack],
}

/// The law's view of `perception`, its tracks copied into `tracks` (no allocation).
/// Refused: more than [`MAX_PEDESTRIANS`] tracks, or no road geometry. A lane or lane
/// count too large for the law's `u8` becomes `u8::MAX`, which the law refuses by name.
pub fn perceived<'t>(
    perception: &wire::Perception,
    tracks: &'t mut [PedestrianTrack; MAX_PEDESTRIANS],
) -> Result<Perceived<'t>, InputField> {
    if perception.pedestrians.len() > MAX_PEDESTRIANS {
        return Err(InputField::PedestrianCount);
    }
    let Some(road) = perception.road else {
        return Err(InputField::RoadLanes);
    };
    for (slot, track) in tracks.iter_mut().zip(&perception.pedestrians) {
        *slot = PedestrianTrack {
            id: track.id,
            lateral_position_m: track.lateral_position_m,
            lateral_velocity_mps: track.lateral_velocity_mps,
        };
    }
    Ok(Perceived {
        stamp_ns: perception.stamp_ns,
        distance_to_stop_m: perception.distance_to_stop_m,
        speed_mps: perception.speed_mps,
        ego_lane: u8::try_from(perception.lane).unwrap_or(u8::MAX),
        road: RoadGeometry {
            lanes: u8::try_from(road.lanes).unwrap_or(u8::MAX),
            lane_width_m: road.lane_width_m,
            crosswalk_width_m: road.crosswalk_width_m,
        },
        pedestrians: &tracks[..perception.pedestrians.len()],
    })
}

/// The perception message a vehicle sends: the inverse of [`state_code`] and
/// [`perceived`].
pub fn perception(
    vehicle_id: &str,
    sequence: u64,
    state_code: StateCode,
    perceived: &Perceived<'_>,
) -> wire::Perception {
    wire::Perception {
        vehicle_id: vehicle_id.to_owned(),
        sequence,
        stamp_ns: perceived.stamp_ns,
        distance_to_stop_m: perceived.distance_to_stop_m,
        speed_mps: perceived.speed_mps,
        lane: u32::from(perceived.ego_lane),
        road: Some(wire::RoadGeometry {
            lanes: u32::from(perceived.road.lanes),
            lane_width_m: perceived.road.lane_width_m,
            crosswalk_width_m: perceived.road.crosswalk_width_m,
        }),
        state_code: state_code.as_str().to_owned(),
        pedestrians: perceived
            .pedestrians
            .iter()
            .map(|p| wire::PedestrianTrack {
                id: p.id,
                lateral_position_m: p.lateral_position_m,
                lateral_velocity_mps: p.lateral_velocity_mps,
            })
            .collect(),
    }
}

pub fn mode_to_wire(mode: Mode) -> wire::Mode {
    match mode {
        Mode::Driving => wire::Mode::Driving,
        Mode::Yielding => wire::Mode::Yielding,
        Mode::HardBraking => wire::Mode::HardBraking,
        Mode::SpeedUp => wire::Mode::SpeedUp,
        Mode::FailSafe => wire::Mode::FailSafe,
    }
}

/// The law's mode for a wire mode (`None`: unspecified, or unknown to this version).
pub fn mode_from_wire(mode: wire::Mode) -> Option<Mode> {
    match mode {
        wire::Mode::Driving => Some(Mode::Driving),
        wire::Mode::Yielding => Some(Mode::Yielding),
        wire::Mode::HardBraking => Some(Mode::HardBraking),
        wire::Mode::SpeedUp => Some(Mode::SpeedUp),
        wire::Mode::FailSafe => Some(Mode::FailSafe),
        wire::Mode::Unspecified => None,
    }
}

pub fn fallback_kind_to_wire(kind: FallbackKind) -> wire::FallbackKind {
    match kind {
        FallbackKind::Stop => wire::FallbackKind::Stop,
        FallbackKind::Clear => wire::FallbackKind::Clear,
    }
}

/// A command as a vehicle's [`crosswalk_law::CommandFollower`] takes it, or `None` when
/// its acceleration is not a number a vehicle could apply. An unknown mode reads as
/// FAIL_SAFE; a fallback with an unknown kind or a non-finite acceleration, or a
/// command without `valid_until_ns` (a controller without the contract), brings none.
pub fn received_command(command: &wire::AccelerationCommand) -> Option<ReceivedCommand> {
    if !command.accel_mps2.is_finite() {
        return None;
    }
    let valid_until_ns = (command.valid_until_ns != 0).then_some(command.valid_until_ns);
    let fallback = command
        .fallback
        .as_ref()
        .filter(|_| valid_until_ns.is_some())
        .and_then(|f| {
            let kind = match f.kind() {
                wire::FallbackKind::Stop => FallbackKind::Stop,
                wire::FallbackKind::Clear => FallbackKind::Clear,
                wire::FallbackKind::Unspecified => return None,
            };
            let duration_ns = f.until_ns.saturating_sub(command.valid_until_ns);
            f.accel_mps2.is_finite().then_some((
                crosswalk_law::Fallback {
                    kind,
                    accel_mps2: f.accel_mps2,
                    duration_ns,
                },
                f.until_ns,
            ))
        });
    Some(ReceivedCommand {
        sequence: command.sequence,
        accel_mps2: command.accel_mps2,
        mode: mode_from_wire(command.mode()).unwrap_or(Mode::FailSafe),
        valid_until_ns,
        fallback,
    })
}

/// The zone as the reason names it: `full_roadway`, `half_roadway+lane+3.048m`,
/// `lanes(adjacent=1)`.
fn zone_text(zone: &Zone) -> String {
    match *zone {
        Zone::FullRoadway => "full_roadway".to_owned(),
        Zone::HalfRoadway {
            extra_lane,
            extra_margin_m,
        } => {
            let mut text = "half_roadway".to_owned();
            if extra_lane {
                text.push_str("+lane");
            }
            if extra_margin_m > 0.0 {
                text.push_str(&format!("+{extra_margin_m}m"));
            }
            text
        }
        Zone::Lanes { adjacent } => format!("lanes(adjacent={adjacent})"),
    }
}

/// The reason for a mode, with the numbers that decided it, and the jurisdiction whose
/// rule applied (`None`: no valid perception has named one).
pub fn reason_to_wire(reason: &Reason, state_code: Option<StateCode>) -> wire::Reason {
    wire::Reason {
        cause: reason.cause.as_str().to_owned(),
        invalid_field: match reason.cause {
            Cause::InvalidInput(field) => field.as_str().to_owned(),
            _ => String::new(),
        },
        pedestrian_id: reason.pedestrian_id,
        state_code: state_code
            .map(|c| c.as_str().to_owned())
            .unwrap_or_default(),
        obligation: match reason.rule.obligation {
            Obligation::Stop => "stop".to_owned(),
            Obligation::Yield => "yield".to_owned(),
        },
        zone: zone_text(&reason.rule.zone),
        distance_to_stop_m: reason.distance_to_stop_m,
        speed_mps: reason.speed_mps,
        comfort_stop_distance_m: reason.comfort_stop_distance_m,
        max_stop_distance_m: reason.max_stop_distance_m,
        time_advantage_s: reason.time_advantage_s,
        speed_up_clearance_m: reason.speed_up_clearance_m,
        brake_clearance_m: reason.brake_clearance_m,
        speed_up_accel_mps2: reason.speed_up_accel_mps2,
    }
}

/// The mode change `command` brought, if it changed the mode.
pub fn mode_change(
    vehicle_id: &str,
    command: &Command,
    state_code: Option<StateCode>,
    stamp_ns: u64,
) -> Option<wire::ModeChange> {
    command.mode_changed().then(|| wire::ModeChange {
        vehicle_id: vehicle_id.to_owned(),
        from_mode: mode_to_wire(command.previous_mode) as i32,
        to_mode: mode_to_wire(command.mode) as i32,
        reason: Some(reason_to_wire(&command.reason, state_code)),
        stamp_ns,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_id(id: &str) -> wire::Perception {
        wire::Perception {
            vehicle_id: id.to_owned(),
            sequence: 1,
            ..wire::Perception::default()
        }
    }

    #[test]
    fn a_batch_within_the_limits_decodes_whole() {
        let batch = wire::PerceptionBatch {
            perceptions: vec![with_id("a"), with_id("b")],
        };
        assert_eq!(decode_batch(&batch.encode_to_vec()), Ok(batch));
        assert_eq!(decode_batch(&[]).map(|b| b.perceptions.len()), Ok(0));
    }

    #[test]
    fn each_batch_limit_is_refused_with_its_fault() {
        let fault = |payload: &[u8]| decode_batch(payload).map_err(|r| r.fault).err();
        assert_eq!(fault(&[0xff; 16]), Some(BatchFault::Payload));
        assert_eq!(
            fault(&vec![0; wire::MAX_BATCH_BYTES + 1]),
            Some(BatchFault::Payload)
        );
        let too_many = wire::PerceptionBatch {
            perceptions: vec![with_id("a"); wire::MAX_BATCH_PERCEPTIONS + 1],
        };
        assert_eq!(fault(&too_many.encode_to_vec()), Some(BatchFault::Size));
        let most = wire::PerceptionBatch {
            perceptions: vec![with_id("a"); wire::MAX_BATCH_PERCEPTIONS],
        };
        assert_eq!(fault(&most.encode_to_vec()), None);
    }

    #[test]
    fn a_perception_goes_to_the_law_and_back_unchanged() {
        let tracks = [
            PedestrianTrack {
                id: 7,
                lateral_position_m: -1.0,
                lateral_velocity_mps: 1.2,
            },
            PedestrianTrack {
                id: 9,
                lateral_position_m: 15.5,
                lateral_velocity_mps: -0.4,
            },
        ];
        let sent = Perceived {
            stamp_ns: 1_767_225_600_123_456_789,
            distance_to_stop_m: 27.35,
            speed_mps: 4.5,
            ego_lane: 1,
            road: RoadGeometry::FOUR_LANES,
            pedestrians: &tracks,
        };
        let code = StateCode::parse("ma").unwrap();
        let message = perception("car-1", 42, code, &sent);
        let decoded = decode_perception(&message.encode_to_vec()).unwrap();
        assert_eq!(decoded, message);
        assert_eq!(state_code(&decoded), Ok(code));
        let mut slots = [tracks[0]; MAX_PEDESTRIANS];
        assert_eq!(perceived(&decoded, &mut slots), Ok(sent));
    }

    #[test]
    fn what_the_law_cannot_take_is_refused_by_field() {
        let mut slots = [PedestrianTrack {
            id: 0,
            lateral_position_m: 0.0,
            lateral_velocity_mps: 0.0,
        }; MAX_PEDESTRIANS];
        let no_road = with_id("a");
        assert_eq!(
            perceived(&no_road, &mut slots).map(|_| ()),
            Err(InputField::RoadLanes)
        );
        let crowd = wire::Perception {
            road: Some(wire::RoadGeometry::default()),
            pedestrians: vec![wire::PedestrianTrack::default(); MAX_PEDESTRIANS + 1],
            ..with_id("a")
        };
        assert_eq!(
            perceived(&crowd, &mut slots).map(|_| ()),
            Err(InputField::PedestrianCount)
        );
        let huge_lane = wire::Perception {
            road: Some(wire::RoadGeometry {
                lanes: 300,
                ..wire::RoadGeometry::default()
            }),
            lane: 70_000,
            ..with_id("a")
        };
        let view = perceived(&huge_lane, &mut slots).unwrap();
        assert_eq!((view.ego_lane, view.road.lanes), (u8::MAX, u8::MAX));
        for bad in ["", "C", "CAL", "C1"] {
            let message = wire::Perception {
                state_code: bad.to_owned(),
                ..with_id("a")
            };
            assert_eq!(state_code(&message), Err(InputField::StateCode), "{bad:?}");
        }
        assert_eq!(decode_perception(&[0xff; 8]), None);
    }

    #[test]
    fn a_vehicle_reads_the_contract_of_a_command_and_refuses_what_it_cannot_apply() {
        let command = wire::AccelerationCommand {
            sequence: 4,
            accel_mps2: -1.0,
            mode: wire::Mode::Yielding as i32,
            valid_until_ns: 1_000,
            fallback: Some(wire::Fallback {
                kind: wire::FallbackKind::Clear as i32,
                accel_mps2: 2.0,
                until_ns: 3_500,
            }),
            ..wire::AccelerationCommand::default()
        };
        let received = received_command(&command).unwrap();
        assert_eq!((received.sequence, received.mode), (4, Mode::Yielding));
        assert_eq!(received.valid_until_ns, Some(1_000));
        let (fallback, until_ns) = received.fallback.unwrap();
        assert_eq!(
            (fallback.kind, fallback.accel_mps2),
            (FallbackKind::Clear, 2.0)
        );
        assert_eq!((fallback.duration_ns, until_ns), (2_500, 3_500));

        // No contract: no validity, and a fallback without one is not taken.
        let legacy = wire::AccelerationCommand {
            valid_until_ns: 0,
            ..command.clone()
        };
        let received = received_command(&legacy).unwrap();
        assert_eq!((received.valid_until_ns, received.fallback), (None, None));
        // A fallback of a kind this version does not know, or not a number: none.
        for bad in [
            wire::Fallback {
                kind: 99,
                ..command.fallback.unwrap()
            },
            wire::Fallback {
                accel_mps2: f64::NAN,
                ..command.fallback.unwrap()
            },
        ] {
            let odd = wire::AccelerationCommand {
                fallback: Some(bad),
                ..command.clone()
            };
            assert_eq!(received_command(&odd).unwrap().fallback, None);
        }
        // An acceleration that is not a number is no command; an unknown mode is
        // FAIL_SAFE.
        for accel in [f64::NAN, f64::INFINITY] {
            let bad = wire::AccelerationCommand {
                accel_mps2: accel,
                ..command.clone()
            };
            assert_eq!(received_command(&bad), None);
        }
        let unknown = wire::AccelerationCommand {
            mode: 42,
            ..command.clone()
        };
        assert_eq!(received_command(&unknown).unwrap().mode, Mode::FailSafe);
    }

    #[test]
    fn every_mode_maps_to_the_wire_and_back() {
        for mode in Mode::ALL {
            assert_eq!(mode_from_wire(mode_to_wire(mode)), Some(mode));
        }
        assert_eq!(mode_from_wire(wire::Mode::Unspecified), None);
    }

    #[test]
    fn zones_are_named_as_the_reason_documents_them() {
        assert_eq!(zone_text(&Zone::FullRoadway), "full_roadway");
        assert_eq!(
            zone_text(&Zone::HalfRoadway {
                extra_lane: true,
                extra_margin_m: 3.048
            }),
            "half_roadway+lane+3.048m"
        );
        assert_eq!(zone_text(&Zone::Lanes { adjacent: 1 }), "lanes(adjacent=1)");
    }
}
