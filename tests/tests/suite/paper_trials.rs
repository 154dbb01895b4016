//! SPEC section 3.4: the six trials of the paper's experimental table, replayed with the test
//! vehicle's 0.5 s actuation delay.

use crosswalk_fleet_sim::paper_trials::{
    experiment_rule, replay, replay_all, PaperTrialResult, PAPER_TRIALS, TEST_VEHICLE_DELAY_S,
};
use crosswalk_fleet_sim::scenario::Profile;
use crosswalk_fleet_sim::trial::{run_trial, TrialConfig};
use crosswalk_law::{ControllerParams, DecisionProfile, Mode};

const A_CMF: f64 = 2.0;

fn trial(number: u8) -> PaperTrialResult {
    replay_all()
        .into_iter()
        .find(|r| r.trial == number)
        .unwrap()
}

#[test]
fn every_trial_enters_the_mode_the_paper_reports() {
    for result in replay_all() {
        assert_eq!(result.modes[0], Mode::Driving);
        assert_eq!(
            result.entered_mode, result.paper_mode,
            "trial {}: {:?}",
            result.trial, result.modes
        );
    }
}

#[test]
fn the_paper_rule_lets_trial_2s_pedestrian_walk_into_the_car_guarded_does_not() {
    // SPEC section 5: the paper's SPEED_UP ends at d < 0, the car slows back to the
    // limit and the pedestrian, 1.0 s gap on the ego's side, meets its flank.
    assert!(trial(2).collision);
    for number in [1, 3, 4, 5, 6] {
        assert!(!trial(number).collision, "trial {number}");
    }
    let guarded = replay(
        &PAPER_TRIALS[1],
        DecisionProfile::Guarded,
        TEST_VEHICLE_DELAY_S,
    );
    assert!(!guarded.collision);
    assert_eq!(guarded.entered_mode, Mode::HardBraking);
    // It stops in the buffer, before the crosswalk (5 m past the stopping point).
    let rest = guarded.stop_distance_m.expect("came to rest");
    assert!(rest > -5.0, "rests at d = {rest}");
}

#[test]
fn trials_1_and_5_stop_at_the_stopping_point_at_comfort_deceleration() {
    for number in [1, 5] {
        let r = trial(number);
        let rest = r.stop_distance_m.expect("came to rest");
        assert!(rest.abs() <= 0.3, "trial {number} rests at d = {rest}");
        assert!(
            r.peak_decel_mps2 <= A_CMF + 0.1,
            "trial {number}: {}",
            r.peak_decel_mps2
        );
    }
}

#[test]
fn trial_3_only_slows_down() {
    let r = trial(3);
    assert_eq!(r.stop_distance_m, None);
    let slowest = r
        .trace
        .iter()
        .map(|s| s.speed_mps)
        .fold(f64::INFINITY, f64::min);
    assert!(slowest < 7.0 - 1.0, "slowed to {slowest} m/s");
    assert!(slowest > 0.5);
}

#[test]
fn trial_4_hard_brakes_to_rest_at_the_stopping_point() {
    let r = trial(4);
    let rest = r.stop_distance_m.expect("came to rest");
    assert!(rest.abs() <= 0.5, "rests at d = {rest}");
    // The paper's car braked at about 5 m/s^2 and overshot by 2.5 m; with the delay
    // predicted the feedforward v^2 / 2d is enough.
    assert!(r.peak_decel_mps2 > A_CMF && r.peak_decel_mps2 < 5.0);
}

#[test]
fn speed_up_trials_never_brake_beyond_returning_to_the_limit() {
    for number in [2, 6] {
        let r = trial(number);
        assert_eq!(r.modes, vec![Mode::Driving, Mode::SpeedUp, Mode::Driving]);
        assert_eq!(r.stop_distance_m, None);
        assert!(r.peak_accel_mps2 <= A_CMF + 1e-9);
    }
}

/// Trial 1 with the controller's `t_delay` set to `controller_delay_s` and the plant's
/// actuation delay `plant_delay_s`.
fn trial_1_rest(controller_delay_s: f64, plant_delay_s: f64) -> f64 {
    let params = ControllerParams {
        decision: DecisionProfile::Paper,
        brake_delay_s: controller_delay_s,
        ..ControllerParams::EXPERIMENTAL
    }
    .validate()
    .unwrap();
    let t = &PAPER_TRIALS[0];
    let profile = Profile::Experimental;
    let mut config = TrialConfig::new(
        params,
        experiment_rule(),
        profile.road(),
        0,
        t.side,
        t.gap_s,
    );
    config.plant_delay_s = plant_delay_s;
    run_trial(&config).stop_distance_m.expect("came to rest")
}

/// Trial `number` with the controller's `t_delay` set to `controller_delay_s` and the
/// plant's actuation delay 0.5 s.
fn with_controller_delay(
    number: usize,
    controller_delay_s: f64,
) -> crosswalk_fleet_sim::trial::TrialOutcome {
    let params = ControllerParams {
        decision: DecisionProfile::Paper,
        brake_delay_s: controller_delay_s,
        ..ControllerParams::EXPERIMENTAL
    }
    .validate()
    .unwrap();
    let t = &PAPER_TRIALS[number - 1];
    let profile = Profile::Experimental;
    let mut config = TrialConfig::new(
        params,
        experiment_rule(),
        profile.road(),
        0,
        t.side,
        t.gap_s,
    );
    config.plant_delay_s = TEST_VEHICLE_DELAY_S;
    run_trial(&config)
}

#[test]
fn the_delay_compensation_is_what_keeps_trial_1_at_comfort() {
    // A controller blind to the 0.5 s delay brakes late and has to catch up at 3.1 m/s^2.
    let blind = with_controller_delay(1, 0.0);
    assert!(
        blind.peak_decel_mps2 > A_CMF + 1.0,
        "{}",
        blind.peak_decel_mps2
    );
    let compensated = with_controller_delay(1, TEST_VEHICLE_DELAY_S);
    assert!(compensated.peak_decel_mps2 <= A_CMF + 1e-6);
    let rest = compensated.stop_distance_m.unwrap();
    assert!(rest.abs() < 0.1, "rests at {rest}");
    // And trial 4 is a hard brake only because d_cmf counts the delay (SPEC section 8.2).
    assert_eq!(with_controller_delay(4, 0.0).modes[1], Mode::Yielding);
    assert_eq!(
        with_controller_delay(4, TEST_VEHICLE_DELAY_S).modes[1],
        Mode::HardBraking
    );
}

#[test]
fn trial_1_stays_at_the_line_for_actuator_delays_up_to_0_7_s() {
    for tenths in 0..=7 {
        let delay = f64::from(tenths) / 10.0;
        let rest = trial_1_rest(delay, delay);
        assert!(rest.abs() <= 0.2, "delay {delay}: rests at {rest}");
    }
}

#[test]
fn the_guarded_profile_also_meets_the_trial_targets() {
    for t in &PAPER_TRIALS {
        let r = replay(t, DecisionProfile::Guarded, TEST_VEHICLE_DELAY_S);
        assert!(!r.collision, "trial {}", t.trial);
        if matches!(t.trial, 1 | 5) {
            assert!(r.stop_distance_m.unwrap().abs() <= 0.3);
        }
    }
}
