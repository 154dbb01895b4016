//! One crossing, closed loop: the law, the plant and the pedestrian, stepped at 100 Hz,
//! with every per-crossing metric of SPEC section 4.

use serde::{Deserialize, Serialize};

use crosswalk_controller::law::{
    step_in_place, ControllerState, Footprint, Inputs, Mode, Params, PedestrianTrack,
    RightOfWayRule, RoadGeometry, Scene,
};

use crate::pedestrian::{Pedestrian, Phase};
use crate::plant::PointMassPlant;
use crate::scenario::Side;

const NS_PER_S: f64 = 1e9;
/// Below this the vehicle counts as at rest, m/s.
const AT_REST_MPS: f64 = 1e-6;

/// Everything that defines one crossing.
#[derive(Debug, Clone, Copy)]
pub struct TrialConfig {
    pub params: Params,
    pub rule: RightOfWayRule,
    pub road: RoadGeometry,
    pub ego_lane: u8,
    pub side: Side,
    /// `g`: the gap the pedestrian accepts, s.
    pub accepted_gap_s: f64,
    /// `G0`: the ego's gap to the crosswalk at the start, s.
    pub available_gap_s: f64,
    /// Actuation delay of the plant, s.
    pub plant_delay_s: f64,
    pub pedestrian_speed_mps: f64,
    /// `s0`: how far back from its curb the pedestrian waits, m.
    pub curb_wait_m: f64,
    pub step_s: f64,
    /// A crossing still unfinished after this long is cut off, s.
    pub max_duration_s: f64,
}

impl TrialConfig {
    /// The paper's set-up for this parameter table, road and case.
    pub fn new(
        params: Params,
        rule: RightOfWayRule,
        road: RoadGeometry,
        ego_lane: u8,
        side: Side,
        accepted_gap_s: f64,
    ) -> TrialConfig {
        TrialConfig {
            params,
            rule,
            road,
            ego_lane,
            side,
            accepted_gap_s,
            available_gap_s: 8.0,
            plant_delay_s: params.brake_delay_s,
            pedestrian_speed_mps: 1.2,
            curb_wait_m: 1.0,
            step_s: 0.01,
            max_duration_s: 120.0,
        }
    }
}

/// One sample of a crossing, for figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TraceSample {
    pub time_s: f64,
    pub distance_to_stop_m: f64,
    pub speed_mps: f64,
    pub commanded_accel_mps2: f64,
    pub actual_accel_mps2: f64,
    pub mode: Mode,
    pub pedestrian_lateral_position_m: f64,
}

/// What one crossing did (SPEC section 4's per-crossing metrics).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialOutcome {
    pub accepted_gap_s: f64,
    /// Modes entered, in order, starting with `driving`.
    pub modes: Vec<Mode>,
    /// Smallest distance between the pedestrian and the ego footprint, m.
    pub min_distance_m: f64,
    /// Mean ego speed from the start until its rear clears the crosswalk, m/s.
    pub avg_speed_mps: f64,
    /// Largest `|actual acceleration|`, m/s^2.
    pub peak_accel_mps2: f64,
    /// Largest actual deceleration (positive number), m/s^2.
    pub peak_decel_mps2: f64,
    pub collision: bool,
    /// Times the footprint entered the crosswalk while a pedestrian was in the zone (and,
    /// under a `yield` rule, without time advantage over it), outside `speed_up`.
    pub legality_violations: u32,
    /// The same, while in `speed_up` (stopping was judged impossible).
    pub legality_violations_speed_up: u32,
    /// `d` when the vehicle first came to rest, if it did, m.
    pub stop_distance_m: Option<f64>,
    /// The vehicle's rear cleared the crosswalk before `max_duration_s`.
    pub cleared: bool,
    pub duration_s: f64,
}

/// Runs one crossing.
pub fn run_trial(config: &TrialConfig) -> TrialOutcome {
    run(config, None)
}

/// Runs one crossing and records every step.
pub fn run_trial_traced(config: &TrialConfig) -> (TrialOutcome, Vec<TraceSample>) {
    let mut trace = Vec::new();
    let outcome = run(config, Some(&mut trace));
    (outcome, trace)
}

fn run(config: &TrialConfig, mut trace: Option<&mut Vec<TraceSample>>) -> TrialOutcome {
    let params = &config.params;
    let road = config.road;
    let dt = config.step_s;
    let v0 = params.speed_limit_mps;
    let start_distance_m = config.available_gap_s * v0 - params.stop_offset_m;
    let mut plant = PointMassPlant::new(
        start_distance_m,
        v0,
        config.plant_delay_s,
        dt,
        params.max_accel_mps2,
    );
    let mut pedestrian = Pedestrian::new(
        1,
        config.side,
        road.roadway_width_m(),
        config.curb_wait_m,
        config.pedestrian_speed_mps,
    );
    let scene = Scene::new(&road, config.ego_lane, &config.rule, params);
    let footprint = Footprint {
        length_m: params.vehicle_length_m,
        width_m: params.vehicle_width_m,
        centre_y_m: road.lane_centre_m(config.ego_lane),
    };
    let walking_line_m = scene.walking_line_m;
    let travel_to_clear_m =
        start_distance_m + params.stop_offset_m + road.crosswalk_width_m + params.vehicle_length_m;

    let mut state = ControllerState::new();
    let mut outcome = TrialOutcome {
        accepted_gap_s: config.accepted_gap_s,
        modes: vec![Mode::Driving],
        min_distance_m: f64::INFINITY,
        avg_speed_mps: 0.0,
        peak_accel_mps2: 0.0,
        peak_decel_mps2: 0.0,
        collision: false,
        legality_violations: 0,
        legality_violations_speed_up: 0,
        stop_distance_m: None,
        cleared: false,
        duration_s: 0.0,
    };
    let mut was_violating = false;
    let steps = (config.max_duration_s / dt).ceil() as u64;
    for k in 0..steps {
        let time_s = k as f64 * dt;
        let d = plant.distance_to_stop_m;
        let v = plant.speed_mps;

        // The pedestrian steps off the instant the ego's gap to the crosswalk falls to
        // its accepted gap; one who wants more than it will get waits for the ego to pass.
        if pedestrian.phase == Phase::Waiting {
            let gap_s = if v > 0.0 {
                (d + params.stop_offset_m) / v
            } else {
                f64::INFINITY
            };
            let cleared = scene.has_cleared_crosswalk(d);
            if (config.accepted_gap_s < config.available_gap_s && gap_s <= config.accepted_gap_s)
                || cleared
            {
                pedestrian.start_walking();
            }
        }

        let track = PedestrianTrack {
            id: pedestrian.id,
            lateral_position_m: pedestrian.lateral_position_m,
            lateral_velocity_mps: pedestrian.lateral_velocity_mps(),
        };
        let visible = pedestrian.phase != Phase::Gone;
        let tracks = [track];
        let inputs = Inputs {
            stamp_ns: (time_s * NS_PER_S).round() as u64,
            distance_to_stop_m: d,
            speed_mps: v,
            ego_lane: config.ego_lane,
            road,
            pedestrians: if visible { &tracks } else { &[] },
            input_stale: false,
            rejected: None,
        };
        let command = step_in_place(&mut state, &inputs, params, &config.rule);
        if command.mode != *outcome.modes.last().unwrap_or(&Mode::Driving) {
            outcome.modes.push(command.mode);
        }

        // Metrics at this instant, before the plant moves.
        let front_x = -d;
        if visible {
            let gap = footprint.distance_to_point_m(
                front_x,
                walking_line_m,
                pedestrian.lateral_position_m,
            );
            outcome.min_distance_m = outcome.min_distance_m.min(gap);
            if gap <= 0.0 {
                outcome.collision = true;
            }
        }
        // Under a `yield` rule a pass ahead of a pedestrian with time advantage to spare
        // is what the law allows; under `stop`, any pedestrian in the zone counts.
        let violating = visible
            && scene.in_zone(&track)
            && footprint.overlaps_strip(front_x, scene.crosswalk_start_m, scene.crosswalk_width_m)
            && scene.blocks(
                scene.time_advantage_s(&track, d, v),
                params.max_time_advantage_s,
            );
        if violating && !was_violating {
            if command.mode == Mode::SpeedUp {
                outcome.legality_violations_speed_up += 1;
            } else {
                outcome.legality_violations += 1;
            }
        }
        was_violating = violating;

        let actual = plant.advance(command.accel_mps2, dt);
        outcome.peak_accel_mps2 = outcome.peak_accel_mps2.max(actual.abs());
        outcome.peak_decel_mps2 = outcome.peak_decel_mps2.max(-actual);
        if let Some(trace) = trace.as_deref_mut() {
            trace.push(TraceSample {
                time_s,
                distance_to_stop_m: d,
                speed_mps: v,
                commanded_accel_mps2: command.accel_mps2,
                actual_accel_mps2: actual,
                mode: command.mode,
                pedestrian_lateral_position_m: pedestrian.lateral_position_m,
            });
        }
        if outcome.stop_distance_m.is_none() && plant.speed_mps <= AT_REST_MPS {
            outcome.stop_distance_m = Some(plant.distance_to_stop_m);
        }
        pedestrian.advance(dt);

        outcome.duration_s = time_s + dt;
        if scene.has_cleared_crosswalk(plant.distance_to_stop_m) {
            outcome.cleared = true;
            break;
        }
    }
    let travelled = start_distance_m - plant.distance_to_stop_m;
    outcome.avg_speed_mps = if outcome.cleared {
        travel_to_clear_m / outcome.duration_s
    } else {
        travelled / outcome.duration_s
    };
    outcome
}
