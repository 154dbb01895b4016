//! The `law_step` target: the law alone.

use crosswalk_law::{
    step_in_place, ControllerState, PedestrianTrack, RightOfWayRule, RoadGeometry,
};

use crate::checks::*;
use crate::input::Input;

/// The law alone, on numbers a perception could carry (in range, or the values that
/// break arithmetic): every command within limits, a stopped vehicle never told to
/// reverse, and the same ticks give the same commands, bit for bit.
///
/// Input: parameter and rule selectors, then ticks of `[dt_ms, distance, speed, flags,
/// pedestrians...]`.
pub fn law_step(data: &[u8]) {
    let mut input = Input::new(data);
    let params = preset_params(input.u8());
    let rule = match input.u8() % 5 {
        0 => RightOfWayRule::CONSERVATIVE,
        1 => shipped_rule("CA"),
        2 => shipped_rule("NY"),
        3 => shipped_rule("MA"),
        _ => shipped_rule("TX"),
    };
    let road = if input.u8() & 1 == 0 {
        RoadGeometry::TWO_LANES
    } else {
        RoadGeometry::FOUR_LANES
    };
    let ego_lane = input.u8() % road.lanes.max(1);

    struct Tick {
        dt_ns: u64,
        distance_to_stop_m: f64,
        speed_mps: f64,
        stale: bool,
        pedestrians: Vec<PedestrianTrack>,
    }
    let mut ticks = Vec::new();
    while !input.is_empty() && ticks.len() < 200 {
        let dt_ns = u64::from(input.u8()) * 1_000_000;
        let distance_to_stop_m = input.number(-20.0, 120.0);
        let speed_mps = input.number(0.0, 15.0);
        let flags = input.u8();
        let pedestrians = (0..flags % 4)
            .map(|_| PedestrianTrack {
                id: u64::from(input.u8() % 4),
                lateral_position_m: input.number(-12.0, 12.0),
                lateral_velocity_mps: input.number(-3.0, 3.0),
            })
            .collect();
        ticks.push(Tick {
            dt_ns,
            distance_to_stop_m,
            speed_mps,
            stale: flags & 0x80 != 0,
            pedestrians,
        });
    }

    let run = || {
        let mut state = ControllerState::new();
        let mut stamp_ns = 0u64;
        ticks
            .iter()
            .map(|tick| {
                stamp_ns += tick.dt_ns;
                let inputs = crosswalk_law::Inputs {
                    stamp_ns,
                    distance_to_stop_m: tick.distance_to_stop_m,
                    speed_mps: tick.speed_mps,
                    ego_lane,
                    road,
                    pedestrians: &tick.pedestrians,
                    input_stale: tick.stale,
                    rejected: None,
                    perception_age_s: 0.0,
                };
                let command = step_in_place(&mut state, &inputs, &params, &rule);
                check_accel(command.accel_mps2, &params, &command);
                if !tick.stale && tick.speed_mps == 0.0 && inputs.check().is_ok() {
                    assert!(
                        command.accel_mps2 >= 0.0,
                        "told a stopped vehicle to reverse: {command:?}"
                    );
                }
                (command.accel_mps2.to_bits(), command.mode)
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(run(), run(), "the same ticks gave different commands");
}
