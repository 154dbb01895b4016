//! SPEC section 3 and 5, one behaviour per test: every transition, every command
//! formula, and the edge cases (v = 0, d = 0, d < 0, standing, walking away, several
//! pedestrians, a vanishing track, invalid and stale input).

use crosswalk_law::{
    step, Cause, Command, ControllerParams, ControllerState, DecisionProfile, InputField, Inputs,
    Mode, Obligation, Params, PedestrianTrack, RightOfWayRule, RoadGeometry, Zone, MAX_PEDESTRIANS,
};

const YIELD_FULL: RightOfWayRule = RightOfWayRule {
    obligation: Obligation::Yield,
    zone: Zone::FullRoadway,
};
const STOP_FULL: RightOfWayRule = RightOfWayRule::CONSERVATIVE;

fn params(decision: DecisionProfile) -> Params {
    ControllerParams {
        decision,
        ..ControllerParams::SIMULATION
    }
    .validate()
    .unwrap()
}

fn experimental(decision: DecisionProfile) -> Params {
    ControllerParams {
        decision,
        ..ControllerParams::EXPERIMENTAL
    }
    .validate()
    .unwrap()
}

fn walker(id: u64, y: f64, vy: f64) -> PedestrianTrack {
    PedestrianTrack {
        id,
        lateral_position_m: y,
        lateral_velocity_mps: vy,
    }
}

/// One tick of the four-lane road, ego in lane 0.
fn tick<'a>(t_s: f64, d: f64, v: f64, peds: &'a [PedestrianTrack]) -> Inputs<'a> {
    Inputs {
        stamp_ns: (t_s * 1e9).round() as u64,
        distance_to_stop_m: d,
        speed_mps: v,
        ego_lane: 0,
        road: RoadGeometry::FOUR_LANES,
        pedestrians: peds,
        input_stale: false,
        rejected: None,
        perception_age_s: 0.0,
    }
}

struct Loop {
    state: ControllerState,
    params: Params,
    rule: RightOfWayRule,
}

impl Loop {
    fn new(params: Params, rule: RightOfWayRule) -> Loop {
        Loop {
            state: ControllerState::new(),
            params,
            rule,
        }
    }

    fn step(&mut self, inputs: &Inputs<'_>) -> Command {
        let (state, command) = step(&self.state, inputs, &self.params, &self.rule);
        self.state = state;
        command
    }
}

fn approx(actual: f64, expected: f64) {
    assert!(
        (actual - expected).abs() < 1e-9,
        "{actual} is not {expected}"
    );
}

// ---- DRIVING ----

#[test]
fn driving_tracks_the_speed_limit_within_comfort() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    let c = l.step(&tick(0.0, 30.0, 4.0, &[]));
    assert_eq!(c.mode, Mode::Driving);
    assert_eq!(c.reason.cause, Cause::NoRelevantPedestrian);
    approx(c.accel_mps2, 2.0 * 0.5); // -k_s (v - v_limit)
    let c = l.step(&tick(0.01, 30.0, 10.0, &[]));
    approx(c.accel_mps2, -2.0); // saturated at -a_cmf
    let c = l.step(&tick(0.02, 30.0, 0.0, &[]));
    approx(c.accel_mps2, 2.0); // re-acceleration from rest at +a_cmf
}

#[test]
fn a_pedestrian_standing_on_the_curb_does_not_hold_the_vehicle() {
    let mut l = Loop::new(params(DecisionProfile::Paper), STOP_FULL);
    let c = l.step(&tick(0.0, 20.0, 4.5, &[walker(1, -1.0, 0.0)]));
    assert_eq!(c.mode, Mode::Driving);
    assert_eq!(c.reason.cause, Cause::NoRelevantPedestrian);
}

#[test]
fn stepping_off_with_room_to_stop_comfortably_yields() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    let c = l.step(&tick(0.0, 20.0, 4.5, &[walker(7, -1.0, 1.2)]));
    assert_eq!(c.mode, Mode::Yielding);
    assert_eq!(c.previous_mode, Mode::Driving);
    assert!(c.mode_changed());
    assert_eq!(c.reason.cause, Cause::ComfortableStopPossible);
    assert_eq!(c.reason.pedestrian_id, Some(7));
    assert_eq!(c.reason.rule, YIELD_FULL);
    approx(c.reason.comfort_stop_distance_m, 4.5 * 4.5 / 4.0);
    approx(c.reason.time_advantage_s, 1.0 / 1.2 - 20.0 / 4.5);
}

#[test]
fn between_d_max_and_d_cmf_brakes_hard_with_the_feedforward_v2_over_2d() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    // d_cmf = 5.06 m, d_max = 1.125 m at 4.5 m/s.
    let c = l.step(&tick(0.0, 3.0, 4.5, &[walker(1, -1.0, 1.2)]));
    assert_eq!(c.mode, Mode::HardBraking);
    assert_eq!(c.reason.cause, Cause::HardStopNeeded);
    // At capture v = v_o and d = d_o, so v_des = v and only the feedforward acts.
    approx(c.accel_mps2, -4.5 * 4.5 / (2.0 * 3.0));
}

#[test]
fn hard_braking_feedback_follows_v_des() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    let ped = [walker(1, -1.0, 1.2)];
    l.step(&tick(0.0, 3.0, 4.5, &ped));
    // Later at d = 1.5: v_des = 4.5 sqrt(1.5/3); the car is 0.3 m/s too fast.
    let v_des = 4.5 * (0.5f64).sqrt();
    let v = v_des + 0.3;
    let c = l.step(&tick(0.1, 1.5, v, &ped));
    assert_eq!(c.mode, Mode::HardBraking);
    approx(c.accel_mps2, -v * v / 3.0 - 2.0 * 0.3);
}

#[test]
fn too_close_to_stop_the_paper_speeds_up_at_a_cmf() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    let c = l.step(&tick(0.0, 1.0, 4.5, &[walker(1, -1.0, 1.2)]));
    assert_eq!(c.mode, Mode::SpeedUp);
    assert_eq!(c.reason.cause, Cause::CannotStop);
    approx(c.accel_mps2, 2.0);
}

#[test]
fn yield_rule_passes_on_time_advantage_stop_rule_does_not() {
    // Opposite side, lane A: 11.5 m to walk at 1.2 m/s; the car is 20/4.5 s away.
    let ped = [walker(1, 15.0, -1.2)];
    let mut yielding = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    let c = yielding.step(&tick(0.0, 20.0, 4.5, &ped));
    assert_eq!(c.mode, Mode::Driving);
    assert_eq!(c.reason.cause, Cause::TimeAdvantage);
    approx(c.reason.time_advantage_s, 11.5 / 1.2 - 20.0 / 4.5);
    let mut stopping = Loop::new(params(DecisionProfile::Paper), STOP_FULL);
    assert_eq!(
        stopping.step(&tick(0.0, 20.0, 4.5, &ped)).mode,
        Mode::Yielding
    );
}

#[test]
fn a_half_roadway_zone_ignores_a_pedestrian_on_the_far_half_walking_away() {
    let half = RightOfWayRule {
        obligation: Obligation::Stop,
        zone: Zone::HalfRoadway {
            extra_lane: false,
            extra_margin_m: 0.0,
        },
    };
    let mut l = Loop::new(params(DecisionProfile::Paper), half);
    let c = l.step(&tick(0.0, 20.0, 4.5, &[walker(1, 10.0, 1.2)]));
    assert_eq!(c.mode, Mode::Driving);
    // The same pedestrian walking toward the ego's half holds it.
    let c = l.step(&tick(0.01, 20.0, 4.5, &[walker(1, 10.0, -1.2)]));
    assert_eq!(c.mode, Mode::Yielding);
}

#[test]
fn a_pedestrian_standing_in_the_zone_blocks_even_under_a_yield_rule() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    let c = l.step(&tick(0.0, 20.0, 4.5, &[walker(1, 12.0, 0.0)]));
    assert_eq!(c.mode, Mode::Yielding);
    assert_eq!(c.reason.time_advantage_s, f64::NEG_INFINITY);
}

#[test]
fn a_pedestrian_walking_away_after_the_zone_releases_the_vehicle() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    assert_eq!(
        l.step(&tick(0.0, 20.0, 4.5, &[walker(1, 13.0, 1.2)])).mode,
        Mode::Yielding
    );
    let c = l.step(&tick(0.1, 19.6, 4.5, &[walker(1, 14.5, 1.2)]));
    assert_eq!(c.mode, Mode::Driving);
    assert_eq!(c.reason.cause, Cause::PathCleared);
}

// ---- YIELDING profile ----

#[test]
fn yielding_coasts_until_the_comfort_distance_then_follows_the_profile() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    let ped = [walker(1, -1.0, 1.2)];
    // Far away: yield, but drive as in DRIVING (v = v_limit -> 0).
    let c = l.step(&tick(0.0, 20.0, 4.5, &ped));
    assert_eq!(c.mode, Mode::Yielding);
    approx(c.accel_mps2, 0.0);
    // At d = v^2 / (2 a_cmf) braking begins: d_o, v_o captured, a = -a_cmf.
    let c = l.step(&tick(1.0, 5.0, 4.5, &ped));
    approx(c.accel_mps2, -2.0);
    // On the profile (v = v_des), only the feedforward.
    let d = 3.0;
    let v_des = (2.0 * 2.0 * (d - 5.0) + 4.5 * 4.5f64).sqrt();
    approx(l.step(&tick(1.5, d, v_des, &ped)).accel_mps2, -2.0);
    // Faster than the profile: feedback -k_s (v - v_des).
    approx(
        l.step(&tick(1.6, d, v_des + 0.25, &ped)).accel_mps2,
        -2.0 - 0.5,
    );
}

#[test]
fn a_vehicle_at_rest_in_a_stopping_mode_is_never_told_to_reverse() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    let ped = [walker(1, 2.0, 1.2)];
    l.step(&tick(0.0, 20.0, 4.5, &ped));
    l.step(&tick(1.0, 5.0, 4.5, &ped));
    let c = l.step(&tick(4.0, 0.0, 0.0, &ped));
    assert_eq!(c.mode, Mode::Yielding);
    assert_eq!(c.accel_mps2, 0.0);
}

#[test]
fn a_vehicle_at_rest_that_its_commands_in_flight_will_set_rolling_is_told_to_brake() {
    // The behaviour envelope's cell with a pedestrian seen only within 1.5 m of the lane:
    // the car, stopped across the walking line, had begun to drive on (0.5 s of
    // commands in flight) when a pedestrian came into view walking into its path. A
    // zero would hold the speed those commands give it; it is told to brake
    // (SPEC section 8.10).
    let mut guarded = Loop::new(experimental(DecisionProfile::Guarded), STOP_FULL);
    for k in 0..30 {
        let c = guarded.step(&tick(f64::from(k) * 0.01, -6.3, 0.0, &[]));
        assert_eq!(c.mode, Mode::Driving, "{c:?}");
        assert!(c.accel_mps2 > 0.0, "{c:?}");
    }
    let c = guarded.step(&tick(0.3, -6.3, 0.0, &[walker(1, 4.99, -1.2)]));
    assert_eq!(c.mode, Mode::HardBraking, "{c:?}");
    assert!(c.accel_mps2 < 0.0, "{c:?}");
}

#[test]
fn a_stopped_vehicle_far_before_the_stop_creeps_up_to_it_when_yielding() {
    // v = 0, d = 10: d_cmf = 0 < d, so the decision is YIELDING, which approaches the
    // stopping point as in DRIVING before stopping there.
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    let c = l.step(&tick(0.0, 10.0, 0.0, &[walker(1, -1.0, 1.2)]));
    assert_eq!(c.mode, Mode::Yielding);
    approx(c.accel_mps2, 2.0);
}

// ---- exits ----

#[test]
fn hard_braking_returns_to_driving_when_no_pedestrian_remains() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    l.step(&tick(0.0, 3.0, 4.5, &[walker(1, -1.0, 1.2)]));
    let c = l.step(&tick(0.1, 2.6, 4.0, &[walker(1, 20.0, 1.2)]));
    assert_eq!(c.mode, Mode::Driving);
    assert_eq!(c.reason.cause, Cause::PathCleared);
}

#[test]
fn paper_speed_up_ends_at_the_stopping_point_guarded_holds_until_clear() {
    let ped = [walker(1, -1.0, 1.2)];
    let mut paper = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    paper.step(&tick(0.0, 1.0, 4.5, &ped));
    let c = paper.step(&tick(0.3, -0.1, 5.0, &ped));
    assert_eq!(c.mode, Mode::Driving);
    assert_eq!(c.reason.cause, Cause::PassedStoppingPoint);

    // Far-side pedestrian, lane 0: speeding up clears it, so guarded speeds up.
    let far = [walker(2, 10.0, -1.2)];
    let stop = params(DecisionProfile::Guarded);
    let mut guarded = Loop::new(stop, STOP_FULL);
    let c = guarded.step(&tick(0.0, 1.0, 4.5, &far));
    assert_eq!(c.mode, Mode::SpeedUp);
    assert_eq!(c.reason.cause, Cause::SpeedUpClears);
    assert!(c.reason.speed_up_clearance_m >= 1.0);
    // Past the stopping point, still on the crosswalk: holds.
    assert_eq!(
        guarded.step(&tick(0.3, -0.5, 5.0, &far)).mode,
        Mode::SpeedUp
    );
    // Rear past the crosswalk's far edge (d < -(5 + 3 + 4.5)): done.
    let c = guarded.step(&tick(2.5, -12.6, 6.0, &far));
    assert_eq!(c.mode, Mode::Driving);
    assert_eq!(c.reason.cause, Cause::ClearedCrosswalk);
}

#[test]
fn guarded_abandons_a_speed_up_the_vehicle_never_applied() {
    // It chose to pass ahead of a far-side pedestrian 1 m before the stopping point.
    // Its commands were lost: the vehicle stopped on its own fallback, 0.6 m short of
    // the stopping point, with the pedestrian now two lanes away and coming. Speeding
    // up from rest would take it into her path; a stop is possible, so it stops.
    let stop = params(DecisionProfile::Guarded);
    let mut guarded = Loop::new(stop, STOP_FULL);
    let c = guarded.step(&tick(0.0, 1.0, 4.5, &[walker(2, 10.0, -1.2)]));
    assert_eq!(c.mode, Mode::SpeedUp);
    let c = guarded.step(&tick(3.0, 0.6, 0.0, &[walker(2, 6.4, -1.2)]));
    assert_ne!(c.mode, Mode::SpeedUp, "{c:?}");
    // A stop at the stopping point, which yielding creeps up to.
    assert_eq!(c.mode, Mode::Yielding, "{c:?}");
    assert_eq!(c.reason.cause, Cause::ComfortableStopPossible);
    // Still rolling, slowly, it stops too.
    let mut guarded = Loop::new(stop, STOP_FULL);
    guarded.step(&tick(0.0, 1.0, 4.5, &[walker(2, 10.0, -1.2)]));
    let c = guarded.step(&tick(2.0, 0.9, 0.5, &[walker(2, 7.6, -1.2)]));
    assert_eq!(c.mode, Mode::Yielding, "{c:?}");
    // At rest in the buffer past the stopping point, the speed-up is chosen again only
    // if it still clears her from there: two lanes away and coming, it does not.
    let mut guarded = Loop::new(stop, STOP_FULL);
    guarded.step(&tick(0.0, 1.0, 4.5, &[walker(2, 10.0, -1.2)]));
    let c = guarded.step(&tick(3.0, -0.5, 0.0, &[walker(2, 6.4, -1.2)]));
    assert_eq!(c.mode, Mode::HardBraking, "{c:?}");
    assert_eq!(c.accel_mps2, 0.0, "held at rest: {c:?}");
    // The paper's profile keeps its speed-up, as the paper does.
    let mut paper = Loop::new(params(DecisionProfile::Paper), STOP_FULL);
    assert_eq!(
        paper
            .step(&tick(0.0, 1.0, 4.5, &[walker(2, 10.0, -1.2)]))
            .mode,
        Mode::SpeedUp
    );
    assert_eq!(
        paper
            .step(&tick(3.0, 0.6, 0.0, &[walker(2, 6.4, -1.2)]))
            .mode,
        Mode::SpeedUp
    );
}

#[test]
fn guarded_decides_a_speed_up_afresh_when_its_pedestrian_walks_faster_than_it_was_chosen_for() {
    // 1 m before the stopping point at 4.5 m/s it cannot stop there. A pedestrian at the
    // curb measured at 0.3 m/s toward the road would take 6 s to reach the lane: the
    // speed-up clears her, and is chosen.
    let stop = params(DecisionProfile::Guarded);
    let mut guarded = Loop::new(stop, STOP_FULL);
    let c = guarded.step(&tick(0.0, 1.0, 4.5, &[walker(1, -1.0, 0.3)]));
    assert_eq!(c.mode, Mode::SpeedUp, "{c:?}");
    // Measured as chosen (within 0.1 m/s), the speed-up holds.
    let c = guarded.step(&tick(0.01, 0.955, 4.5, &[walker(1, -0.997, 0.35)]));
    assert_eq!(c.mode, Mode::SpeedUp, "{c:?}");
    // Now she walks at 1.2 m/s: she reaches the lane in 1.5 s, before the car's rear
    // passes at either acceleration. Decided afresh, it brakes into the buffer.
    let c = guarded.step(&tick(0.02, 0.91, 4.5, &[walker(1, -0.994, 1.2)]));
    assert_eq!(c.mode, Mode::HardBraking, "{c:?}");
    assert_eq!(c.reason.cause, Cause::BrakeIntoBuffer, "{c:?}");
    // The paper's profile keeps its speed-up.
    let mut paper = Loop::new(params(DecisionProfile::Paper), STOP_FULL);
    paper.step(&tick(0.0, 1.0, 4.5, &[walker(1, -1.0, 0.3)]));
    let c = paper.step(&tick(0.02, 0.91, 4.5, &[walker(1, -0.994, 1.2)]));
    assert_eq!(c.mode, Mode::SpeedUp, "{c:?}");
}

#[test]
fn declared_velocity_noise_keeps_one_bad_sample_from_deciding() {
    // A pedestrian waiting at the curb, her velocity measured with noise of 0.5 m/s.
    // Taken one frame at a time, a sample of 0.45 m/s toward the road makes her "begin
    // to enter" and the car yields; with the noise declared, the filter weighs it
    // against the frames before it (SPEC section 5.10), and the car drives on.
    let samples = [0.1, -0.3, 0.2, -0.1, 0.0, -0.4, 0.3, -0.2, 0.1, 0.45];
    let run = |params: Params| {
        let mut l = Loop::new(params, STOP_FULL);
        let mut modes = Vec::new();
        for (k, &v) in samples.iter().enumerate() {
            let t = k as f64 * 0.01;
            let c = l.step(&tick(t, 40.0 - 4.5 * t, 4.5, &[walker(1, -1.0, v)]));
            modes.push(c.mode);
        }
        modes
    };
    let taken_as_came = run(params(DecisionProfile::Guarded));
    assert_eq!(
        taken_as_came.last(),
        Some(&Mode::Yielding),
        "{taken_as_came:?}"
    );
    let declared = ControllerParams {
        pedestrian_velocity_sigma_mps: 0.5,
        ..*params(DecisionProfile::Guarded).get()
    }
    .validate()
    .unwrap();
    let filtered = run(declared);
    assert!(filtered.iter().all(|&m| m == Mode::Driving), "{filtered:?}");
    // Once she walks, the filter has her walking within a few frames, and the car yields.
    let mut l = Loop::new(declared, STOP_FULL);
    let mut first_yield = None;
    for k in 0..20 {
        let t = k as f64 * 0.01;
        let c = l.step(&tick(
            t,
            40.0 - 4.5 * t,
            4.5,
            &[walker(1, -1.0 + 1.2 * t, 1.2)],
        ));
        if c.mode == Mode::Yielding && first_yield.is_none() {
            first_yield = Some(k);
        }
    }
    assert!(first_yield.is_some_and(|k| k <= 5), "{first_yield:?}");
}

#[test]
fn declared_velocity_noise_leaves_a_pedestrian_on_the_zones_edge_on_it() {
    // The behaviour envelope's hesitating pedestrian under velocity noise: she stands
    // exactly on the ego lane's near edge, the car at rest before her. Her position is
    // declared exact, so the law reads it as it came, and she is in the zone on every
    // frame: the car holds. (Filtered, her position came out a tenth of a millimetre
    // either side of the edge, and the car crept forward and stopped by turns.)
    let declared = ControllerParams {
        pedestrian_velocity_sigma_mps: 0.25,
        ..*params(DecisionProfile::Guarded).get()
    }
    .validate()
    .unwrap();
    let mut l = Loop::new(declared, STOP_FULL);
    let samples = [
        0.1, -0.3, 0.2, -0.1, 0.0, -0.4, 0.3, -0.2, 0.1, 0.15, -0.05, 0.25,
    ];
    let commands: Vec<Command> = (0..120)
        .map(|k| {
            let v = samples[k % samples.len()];
            l.step(&tick(k as f64 * 0.01, -1.5, 0.0, &[walker(1, 0.0, v)]))
        })
        .collect();
    for c in &commands[1..] {
        assert_eq!(c.mode, commands[0].mode, "{c:?}");
        assert!(c.accel_mps2 <= 0.0, "{c:?}");
        assert_eq!(c.reason.pedestrian_id, Some(1), "{c:?}");
    }
}

#[test]
fn declared_noise_out_of_range_is_refused_by_name() {
    for (position, velocity, field) in [
        (-0.1, 0.0, "pedestrian_position_sigma_m"),
        (2.5, 0.0, "pedestrian_position_sigma_m"),
        (0.0, f64::NAN, "pedestrian_velocity_sigma_mps"),
        (0.0, 2.5, "pedestrian_velocity_sigma_mps"),
    ] {
        let bad = ControllerParams {
            pedestrian_position_sigma_m: position,
            pedestrian_velocity_sigma_mps: velocity,
            ..ControllerParams::SIMULATION
        };
        assert_eq!(bad.validate().unwrap_err().field, field);
    }
}

#[test]
fn guarded_decides_a_speed_up_afresh_when_its_pedestrian_is_not_where_her_walk_put_her() {
    // The perception envelope's cell under position noise of 0.3 m: the first frame of
    // her walk puts her a metre farther from the lane than she is. 1 m before the
    // stopping point at 4.5 m/s, a pedestrian measured 6 m out at 1.2 m/s is 5 s from
    // the lane: the speed-up clears her, and is chosen.
    let mut guarded = Loop::new(params(DecisionProfile::Guarded), STOP_FULL);
    let c = guarded.step(&tick(0.0, 1.0, 4.5, &[walker(1, -6.0, 1.2)]));
    assert_eq!(c.mode, Mode::SpeedUp, "{c:?}");
    // Measured within 0.1 m of where her walk puts her (-5.988 m), the speed-up holds.
    let c = guarded.step(&tick(0.01, 0.955, 4.5, &[walker(1, -5.93, 1.2)]));
    assert_eq!(c.mode, Mode::SpeedUp, "{c:?}");
    // The next frame has her at the curb, walking as before: the choice rested on a
    // position she was not at. Decided afresh, it brakes into the buffer.
    let c = guarded.step(&tick(0.02, 0.91, 4.5, &[walker(1, -1.0, 1.2)]));
    assert_eq!(c.mode, Mode::HardBraking, "{c:?}");
    assert_eq!(c.reason.cause, Cause::BrakeIntoBuffer, "{c:?}");
    // The paper's profile keeps its speed-up.
    let mut paper = Loop::new(params(DecisionProfile::Paper), STOP_FULL);
    paper.step(&tick(0.0, 1.0, 4.5, &[walker(1, -6.0, 1.2)]));
    let c = paper.step(&tick(0.02, 0.91, 4.5, &[walker(1, -1.0, 1.2)]));
    assert_eq!(c.mode, Mode::SpeedUp, "{c:?}");
}

// ---- d <= 0 before the crosswalk ----

#[test]
fn at_or_past_the_stopping_point_the_paper_ignores_a_pedestrian_guarded_does_not() {
    let ped = [walker(1, -1.0, 1.2)];
    for d in [0.0, -1.0] {
        let mut paper = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
        let c = paper.step(&tick(0.0, d, 4.5, &ped));
        assert_eq!(c.mode, Mode::Driving, "d = {d}");
        assert_eq!(c.reason.cause, Cause::PastStoppingPoint);

        // Lane A, same side: speeding up at a_cmf cannot clear the pedestrian, and
        // braking at a_max stops in the buffer (1.125 m < d + 5).
        let mut guarded = Loop::new(params(DecisionProfile::Guarded), YIELD_FULL);
        let c = guarded.step(&tick(0.0, d, 4.5, &ped));
        assert_eq!(c.mode, Mode::HardBraking, "d = {d}");
        assert_eq!(c.reason.cause, Cause::BrakeIntoBuffer);
        assert!(c.reason.brake_clearance_m > c.reason.speed_up_clearance_m);
        assert!(c.accel_mps2 < -2.0);
    }
}

#[test]
fn guarded_speeds_up_at_full_throttle_where_a_cmf_would_not_clear() {
    // The safety envelope's closest cells: lane A, same side, 3 m/s, 0.5 s delay, the
    // front at the crosswalk's edge when the pedestrian steps off. Braking stops across
    // its path; holding speed or a_cmf meets it; full throttle (3 m/s^2) just clears.
    let slow_and_late = |throttle: f64| {
        ControllerParams {
            decision: DecisionProfile::Guarded,
            speed_limit_mps: 3.0,
            brake_delay_s: 0.5,
            full_throttle_accel_mps2: throttle,
            ..ControllerParams::SIMULATION
        }
        .validate()
        .unwrap()
    };
    let ped = [walker(1, -1.0, 1.2)];
    let mut guarded = Loop::new(slow_and_late(3.0), STOP_FULL);
    let c = guarded.step(&tick(0.0, -4.9, 3.0, &ped));
    assert_eq!(c.mode, Mode::SpeedUp);
    assert_eq!(c.reason.speed_up_accel_mps2, 3.0);
    assert_eq!(c.accel_mps2, 3.0);
    assert!(c.reason.speed_up_clearance_m > c.reason.brake_clearance_m);
    // It holds full throttle until the footprint has left the crosswalk.
    let c = guarded.step(&tick(0.5, -6.4, 3.0, &ped));
    assert_eq!((c.mode, c.accel_mps2), (Mode::SpeedUp, 3.0));

    // A car whose throttle is no better than a_cmf has only a_cmf to offer.
    let mut weak = Loop::new(slow_and_late(2.0), STOP_FULL);
    let c = weak.step(&tick(0.0, -4.9, 3.0, &ped));
    assert!(c.accel_mps2 <= 2.0, "{c:?}");
}

#[test]
fn guarded_takes_full_throttle_where_both_speed_ups_are_predicted_to_pass_as_close() {
    // The erratic-pedestrian envelope's cell (SPEC section 8.21): 13.5 m/s with a 0.5 s
    // delay, 1.75 m before the stopping point, a runner stepping off the curb at 2 m/s.
    // Braking stops across her path; both speed-ups are predicted to pass her rear
    // corner by the same 1 cm; at a_cmf the car meets her, at full throttle it passes.
    let fast_and_late = ControllerParams {
        decision: DecisionProfile::Guarded,
        speed_limit_mps: 13.5,
        brake_delay_s: 0.5,
        ..ControllerParams::SIMULATION
    }
    .validate()
    .unwrap();
    let mut guarded = Loop::new(fast_and_late, STOP_FULL);
    let c = guarded.step(&tick(0.0, 1.75, 13.5, &[walker(1, -1.0, 2.0)]));
    assert_eq!(c.mode, Mode::SpeedUp, "{c:?}");
    assert_eq!(c.reason.cause, Cause::LeastBadEscape, "{c:?}");
    assert!(c.reason.speed_up_clearance_m < 0.05, "{c:?}");
    assert_eq!(c.reason.speed_up_accel_mps2, 3.0, "{c:?}");
    assert_eq!(c.accel_mps2, 3.0, "{c:?}");
}

#[test]
fn full_throttle_must_lie_between_comfort_and_the_tyre_limit() {
    for throttle in [1.9, 9.5, f64::NAN] {
        let err = ControllerParams {
            full_throttle_accel_mps2: throttle,
            ..ControllerParams::SIMULATION
        }
        .validate()
        .unwrap_err();
        assert_eq!(err.field, "full_throttle_accel_mps2");
    }
    // Parameters without the field still read, at 3 m/s^2.
    let mut json = serde_json::to_value(ControllerParams::SIMULATION).unwrap();
    json.as_object_mut()
        .unwrap()
        .remove("full_throttle_accel_mps2");
    let read: ControllerParams = serde_json::from_value(json).unwrap();
    assert_eq!(read.full_throttle_accel_mps2, 3.0);
}

// ---- several pedestrians ----

#[test]
fn several_pedestrians_the_vehicle_waits_for_the_last_one() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    let both = [walker(1, 2.0, 1.2), walker(2, 12.0, -1.2)];
    let c = l.step(&tick(0.0, 20.0, 4.5, &both));
    assert_eq!(c.mode, Mode::Yielding);
    // One has left; the other is still in the zone.
    let c = l.step(&tick(
        0.1,
        19.6,
        4.4,
        &[walker(1, 15.0, 1.2), walker(2, 6.0, -1.2)],
    ));
    assert_eq!(c.mode, Mode::Yielding);
    let c = l.step(&tick(
        0.2,
        19.2,
        4.3,
        &[walker(1, 15.1, 1.2), walker(2, -1.1, -1.2)],
    ));
    assert_eq!(c.mode, Mode::Driving);
}

#[test]
fn the_most_urgent_pedestrian_decides_and_is_named() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    // #1 far on the other side with plenty of time advantage, #2 stepping off here.
    let c = l.step(&tick(
        0.0,
        20.0,
        4.5,
        &[walker(1, 15.0, -1.2), walker(2, -1.0, 1.2)],
    ));
    assert_eq!(c.mode, Mode::Yielding);
    assert_eq!(c.reason.pedestrian_id, Some(2));
}

#[test]
fn a_new_blocking_pedestrian_while_driving_triggers_the_decision() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    assert_eq!(
        l.step(&tick(0.0, 20.0, 4.5, &[walker(1, 15.0, -1.2)])).mode,
        Mode::Driving
    );
    let c = l.step(&tick(
        0.1,
        19.55,
        4.5,
        &[walker(1, 14.9, -1.2), walker(2, -1.0, 1.2)],
    ));
    assert_eq!(c.mode, Mode::Yielding);
    assert_eq!(c.reason.pedestrian_id, Some(2));
}

// ---- track loss ----

#[test]
fn a_relevant_track_that_vanishes_is_held_for_track_hold() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    assert_eq!(
        l.step(&tick(0.0, 20.0, 4.5, &[walker(1, 2.0, 1.2)])).mode,
        Mode::Yielding
    );
    // Lost: still yielding 0.9 s later (predicted at y = 3.08, inside the zone).
    assert_eq!(l.step(&tick(0.9, 16.0, 4.5, &[])).mode, Mode::Yielding);
    // Past the 1 s hold it is forgotten.
    let c = l.step(&tick(1.05, 15.4, 4.5, &[]));
    assert_eq!(c.mode, Mode::Driving);
    assert_eq!(c.reason.cause, Cause::PathCleared);
}

#[test]
fn a_held_track_is_released_when_its_prediction_leaves_the_zone() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    l.step(&tick(0.0, 20.0, 4.5, &[walker(1, 13.5, 1.2)]));
    // Predicted at 13.5 + 0.6 = 14.1 > 14 m: out of the zone, walking away.
    assert_eq!(l.step(&tick(0.5, 18.0, 4.5, &[])).mode, Mode::Driving);
}

// ---- delay compensation ----

#[test]
fn with_a_brake_delay_the_yield_brakes_a_delay_early() {
    let p = experimental(DecisionProfile::Paper);
    let mut l = Loop::new(p, YIELD_FULL);
    let ped = [walker(1, -1.0, 1.2)];
    let two_lanes = |t: f64, d: f64| Inputs {
        road: RoadGeometry::TWO_LANES,
        ..tick(t, d, 7.0, &ped)
    };
    // d_cmf = 12.25 + 3.5 = 15.75 m at 7 m/s.
    let c = l.step(&two_lanes(0.0, 20.0));
    assert_eq!(c.mode, Mode::Yielding);
    approx(c.accel_mps2, 0.0);
    // Predicted half a second on, d = 16.0 - 3.5 = 12.5 > 12.25: still coasting.
    approx(l.step(&two_lanes(0.5, 16.0)).accel_mps2, 0.0);
    // d = 15.7 predicts 12.2: braking starts now, a delay before the profile needs it.
    approx(l.step(&two_lanes(0.55, 15.7)).accel_mps2, -2.0);
}

// ---- FAIL_SAFE ----

#[test]
fn invalid_input_fails_safe_naming_the_field_and_recovers_on_valid_input() {
    let p = params(DecisionProfile::Guarded);
    let mut l = Loop::new(p, YIELD_FULL);
    l.step(&tick(0.0, 30.0, 4.5, &[]));
    let cases: Vec<(Inputs<'static>, InputField)> = vec![
        (tick(0.1, 30.0, f64::NAN, &[]), InputField::SpeedMps),
        (tick(0.2, 30.0, -1.0, &[]), InputField::SpeedMps),
        (
            tick(0.3, f64::INFINITY, 4.5, &[]),
            InputField::DistanceToStopM,
        ),
        (
            Inputs {
                ego_lane: 2,
                ..tick(0.4, 30.0, 4.5, &[])
            },
            InputField::EgoLane,
        ),
        (
            Inputs {
                road: RoadGeometry {
                    lanes: 0,
                    ..RoadGeometry::FOUR_LANES
                },
                ..tick(0.5, 30.0, 4.5, &[])
            },
            InputField::RoadLanes,
        ),
    ];
    for (inputs, field) in cases {
        let c = l.step(&inputs);
        assert_eq!(c.mode, Mode::FailSafe);
        assert_eq!(c.reason.cause, Cause::InvalidInput(field));
        assert!(c.accel_mps2 <= -2.0, "brakes at a_cmf or harder");
    }
    let bad_ped = [walker(1, f64::NAN, 0.0)];
    let c = l.step(&tick(0.6, 30.0, 4.5, &bad_ped));
    assert_eq!(
        c.reason.cause,
        Cause::InvalidInput(InputField::PedestrianLateralPositionM)
    );
    let crowd: Vec<_> = (0..=MAX_PEDESTRIANS as u64)
        .map(|i| walker(i, -1.0, 0.0))
        .collect();
    let c = l.step(&tick(0.7, 30.0, 4.5, &crowd));
    assert_eq!(
        c.reason.cause,
        Cause::InvalidInput(InputField::PedestrianCount)
    );

    let c = l.step(&tick(0.8, 30.0, 4.5, &[]));
    assert_eq!(c.mode, Mode::Driving);
    assert_eq!(c.previous_mode, Mode::FailSafe);
}

#[test]
fn stale_input_fails_safe_and_brakes_harder_when_the_stop_needs_it() {
    let mut l = Loop::new(params(DecisionProfile::Guarded), YIELD_FULL);
    l.step(&tick(0.0, 30.0, 4.5, &[]));
    let stale = Inputs {
        input_stale: true,
        ..tick(0.3, 30.0, 4.5, &[])
    };
    let c = l.step(&stale);
    assert_eq!(c.mode, Mode::FailSafe);
    assert_eq!(c.reason.cause, Cause::StaleInput);
    approx(c.accel_mps2, -2.0);

    // 10 m/s, 5 m to the stopping point: a_cmf is not enough, v^2 / 2d = 10.
    let mut l = Loop::new(params(DecisionProfile::Guarded), YIELD_FULL);
    l.step(&tick(0.0, 5.0, 10.0, &[]));
    let c = l.step(&Inputs {
        input_stale: true,
        ..tick(0.0, 5.0, 10.0, &[])
    });
    approx(c.accel_mps2, -9.0); // clamped to a_max
}

#[test]
fn guarded_abandons_a_speed_up_the_vehicle_applies_late() {
    // Past the stopping point at 1 m/s, a full-throttle speed-up clears the far-side
    // pedestrian. Half a second on the vehicle has covered 0.5 m and gained nothing:
    // its commands were lost. From there the speed-up no longer keeps a metre, and it
    // brakes into the buffer instead.
    let mut guarded = Loop::new(params(DecisionProfile::Guarded), STOP_FULL);
    let c = guarded.step(&tick(0.0, -2.0, 1.0, &[walker(2, 6.5, -1.2)]));
    assert_eq!(
        (c.mode, c.reason.cause),
        (Mode::SpeedUp, Cause::SpeedUpClears)
    );
    approx(c.accel_mps2, 3.0);
    let c = guarded.step(&tick(0.5, -2.5, 1.0, &[walker(2, 5.9, -1.2)]));
    assert_eq!(
        (c.mode, c.reason.cause),
        (Mode::HardBraking, Cause::BrakeIntoBuffer),
        "{c:?}"
    );
    assert!(c.reason.speed_up_clearance_m < 1.0, "{c:?}");
    // Doing the speed-up, it goes on with it.
    let mut guarded = Loop::new(params(DecisionProfile::Guarded), STOP_FULL);
    guarded.step(&tick(0.0, -2.0, 1.0, &[walker(2, 6.5, -1.2)]));
    let c = guarded.step(&tick(0.5, -2.875, 2.5, &[walker(2, 5.9, -1.2)]));
    assert_eq!(c.mode, Mode::SpeedUp, "{c:?}");
    assert_eq!(c.previous_mode, Mode::SpeedUp);
    approx(c.accel_mps2, 3.0);
}

#[test]
fn guarded_holds_a_pass_on_time_advantage_only_while_driving_on_clears() {
    // 2 m past the stopping point at 1 m/s, the far-side pedestrian 2.5 s from the ego's
    // lane: the time advantage, 2.5 + 2 / 1 = 4.5 s, grows as the vehicle slows, but
    // DRIVING's speed control from here would not take the footprint past her path in
    // time. The guarded law judges the pass as an escape: full throttle clears her.
    let ped = [walker(1, 6.5, -1.2)];
    let mut guarded = Loop::new(params(DecisionProfile::Guarded), YIELD_FULL);
    let c = guarded.step(&tick(0.0, -2.0, 1.0, &ped));
    approx(c.reason.time_advantage_s, 4.5);
    assert_eq!(
        (c.mode, c.reason.cause),
        (Mode::SpeedUp, Cause::SpeedUpClears),
        "{c:?}"
    );
    approx(c.accel_mps2, 3.0);
    // The paper's profile passes on the time advantage.
    let mut paper = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    let c = paper.step(&tick(0.0, -2.0, 1.0, &ped));
    assert_eq!(
        (c.mode, c.reason.cause),
        (Mode::Driving, Cause::TimeAdvantage)
    );
    // At the speed limit, 5 m before the stopping point, a pass on 4.3 s of time
    // advantage clears her, and both profiles make it.
    for decision in [DecisionProfile::Paper, DecisionProfile::Guarded] {
        let mut l = Loop::new(params(decision), YIELD_FULL);
        let c = l.step(&tick(0.0, 5.0, 4.5, &[walker(1, 10.0, -1.2)]));
        assert_eq!(
            (c.mode, c.reason.cause),
            (Mode::Driving, Cause::TimeAdvantage)
        );
    }
}

#[test]
fn a_gap_in_the_input_resumes_the_manoeuvre_it_interrupted() {
    for decision in [DecisionProfile::Paper, DecisionProfile::Guarded] {
        let ped = [walker(1, -1.0, 1.2)];
        let mut l = Loop::new(params(decision), YIELD_FULL);
        // A hard stop captured at d_o = 3 m, v_o = 4.5 m/s.
        assert_eq!(l.step(&tick(0.0, 3.0, 4.5, &ped)).mode, Mode::HardBraking);
        let c = l.step(&Inputs {
            input_stale: true,
            ..tick(0.2, 3.0, 4.5, &ped)
        });
        assert_eq!(c.mode, Mode::FailSafe);
        // Back on valid input the stop goes on from its own capture: the feedback to
        // v_des = 4.5 sqrt(1.5 / 3) acts on the 0.3 m/s excess. A fresh decision would
        // have captured the stop anew at d = 1.5 m and applied the feedforward alone.
        let v = 4.5 * (0.5f64).sqrt() + 0.3;
        let c = l.step(&tick(0.3, 1.5, v, &ped));
        assert_eq!(c.mode, Mode::HardBraking, "{decision:?}");
        assert_eq!(c.previous_mode, Mode::FailSafe);
        approx(c.accel_mps2, -v * v / 3.0 - 2.0 * 0.3);
    }
}

#[test]
fn a_clock_that_jumps_back_forgets_the_interrupted_manoeuvre() {
    let ped = [walker(1, -1.0, 1.2)];
    let mut l = Loop::new(params(DecisionProfile::Guarded), YIELD_FULL);
    assert_eq!(l.step(&tick(1.0, 3.0, 4.5, &ped)).mode, Mode::HardBraking);
    let c = l.step(&tick(0.5, 3.0, 4.5, &ped));
    assert_eq!(c.reason.cause, Cause::ClockWentBackwards);
    // Decided afresh from DRIVING: the stop is captured again here.
    let c = l.step(&tick(0.6, 1.5, 3.0, &ped));
    assert_eq!(c.mode, Mode::HardBraking);
    approx(c.accel_mps2, -3.0 * 3.0 / 3.0);
}

#[test]
fn fail_safe_dead_reckons_to_rest_and_then_holds_without_reversing() {
    let mut l = Loop::new(params(DecisionProfile::Guarded), YIELD_FULL);
    l.step(&tick(0.0, 30.0, 2.0, &[]));
    let mut last = None;
    for i in 1..=300 {
        let c = l.step(&Inputs {
            input_stale: true,
            ..tick(f64::from(i) * 0.01, 30.0, 2.0, &[])
        });
        last = Some(c.accel_mps2);
    }
    // 2 m/s at 2 m/s^2 stops within a second; three seconds on, it holds.
    assert_eq!(last, Some(0.0));
}

#[test]
fn a_clock_that_jumps_back_fails_safe_once() {
    let mut l = Loop::new(params(DecisionProfile::Guarded), YIELD_FULL);
    l.step(&tick(10.0, 30.0, 4.5, &[]));
    let c = l.step(&tick(5.0, 29.0, 4.5, &[]));
    assert_eq!(c.mode, Mode::FailSafe);
    assert_eq!(c.reason.cause, Cause::ClockWentBackwards);
    assert_eq!(l.step(&tick(5.01, 29.0, 4.5, &[])).mode, Mode::Driving);
}

#[test]
fn a_message_the_service_rejected_fails_safe_naming_why() {
    let mut l = Loop::new(params(DecisionProfile::Guarded), YIELD_FULL);
    l.step(&tick(0.0, 30.0, 4.5, &[]));
    let c = l.step(&Inputs {
        rejected: Some(InputField::Payload),
        perception_age_s: 0.0,
        ..tick(0.02, 30.0, 4.5, &[])
    });
    assert_eq!(c.mode, Mode::FailSafe);
    assert_eq!(c.reason.cause, Cause::InvalidInput(InputField::Payload));
    approx(c.accel_mps2, -2.0);
}

#[test]
fn an_invalid_rule_fails_safe() {
    let bad = RightOfWayRule {
        obligation: Obligation::Yield,
        zone: Zone::HalfRoadway {
            extra_lane: false,
            extra_margin_m: f64::NAN,
        },
    };
    let mut l = Loop::new(params(DecisionProfile::Guarded), bad);
    let c = l.step(&tick(0.0, 30.0, 4.5, &[]));
    assert_eq!(c.reason.cause, Cause::InvalidInput(InputField::Rule));
}

#[test]
fn every_command_is_within_the_tyre_limit() {
    let mut l = Loop::new(params(DecisionProfile::Paper), YIELD_FULL);
    let ped = [walker(1, -1.0, 1.2)];
    l.step(&tick(0.0, 1.2, 4.5, &ped)); // hard braking at 1.2 m
    let c = l.step(&tick(0.1, 0.01, 4.0, &ped));
    assert_eq!(c.mode, Mode::HardBraking);
    approx(c.accel_mps2, -9.0);
}

// ---- perception age ----

#[test]
fn a_perception_that_arrives_old_is_answered_as_with_that_much_more_brake_delay() {
    // SPEC section 5.9: the same crossing, tick for tick, from a law given each
    // perception's age of 0.1 s and one whose brake_delay_s is 0.1 s longer.
    let base = ControllerParams {
        decision: DecisionProfile::Guarded,
        brake_delay_s: 0.2,
        ..ControllerParams::SIMULATION
    };
    let aged_params = base.validate().unwrap();
    let told_params = ControllerParams {
        brake_delay_s: base.brake_delay_s + 0.1,
        ..base
    }
    .validate()
    .unwrap();
    let mut aged = Loop::new(aged_params, STOP_FULL);
    let mut told = Loop::new(told_params, STOP_FULL);
    let (mut d, mut v, mut y) = (14.0, 4.5, -1.0);
    for k in 0..300 {
        let t = f64::from(k) * 0.01;
        let peds = [walker(1, y, 1.2)];
        let fresh = tick(t, d, v, &peds);
        let old = Inputs {
            perception_age_s: 0.1,
            ..fresh
        };
        let a = aged.step(&old);
        let b = told.step(&fresh);
        // Bit for bit, the reason's NaNs included.
        assert_eq!(format!("{a:?}"), format!("{b:?}"), "tick {k}");
        assert_eq!(
            aged.state
                .fallback(200_000_000, &RoadGeometry::FOUR_LANES, &aged.params),
            told.state
                .fallback(200_000_000, &RoadGeometry::FOUR_LANES, &told.params),
            "tick {k}"
        );
        v = (v + a.accel_mps2 * 0.01).max(0.0);
        d -= v * 0.01;
        y += 1.2 * 0.01;
    }
    // It did decide something: the pedestrian made it yield.
    assert_ne!(aged.state.mode(), Mode::Driving);
}

#[test]
fn a_perception_too_old_or_of_no_age_fails_safe_naming_its_age() {
    for age_s in [0.51, -0.01, f64::NAN, f64::INFINITY] {
        let mut guarded = Loop::new(params(DecisionProfile::Guarded), STOP_FULL);
        let inputs = Inputs {
            perception_age_s: age_s,
            ..tick(0.0, 20.0, 4.5, &[])
        };
        let c = guarded.step(&inputs);
        assert_eq!(c.mode, Mode::FailSafe, "{age_s}");
        assert_eq!(
            c.reason.cause,
            Cause::InvalidInput(InputField::PerceptionAgeS),
            "{age_s}"
        );
    }
    // Half a second old is still acted on.
    let mut guarded = Loop::new(params(DecisionProfile::Guarded), STOP_FULL);
    let inputs = Inputs {
        perception_age_s: 0.5,
        ..tick(0.0, 20.0, 4.5, &[])
    };
    assert_eq!(guarded.step(&inputs).mode, Mode::Driving);
}
