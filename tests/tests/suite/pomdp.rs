//! The POMDP baseline (SPEC section 6) in the paper's study, beside the hybrid
//! controller: it meets no pedestrian, and it reproduces (or not) the paper's findings.

use crosswalk_fleet_sim::paper_trials::experiment_rule;
use crosswalk_fleet_sim::scenario::Profile;
use crosswalk_fleet_sim::study::{run_method, summarise, Method};
use crosswalk_fleet_sim::sweep::CASES;
use crosswalk_fleet_sim::trial::{run_trial, run_trial_with, TrialConfig};
use crosswalk_law::policy::pomdp::{PedestrianRates, QmdpPolicy};
use crosswalk_law::ControllerParams;

fn policy() -> QmdpPolicy {
    let params = ControllerParams::SIMULATION.validate().unwrap();
    QmdpPolicy::solve(&params, &PedestrianRates::shipped().unwrap()).unwrap()
}

#[test]
fn the_pomdp_study_covers_the_four_cases_without_a_collision() {
    let crossings = run_method(200, Method::Pomdp, experiment_rule(), 5, 2).unwrap();
    assert_eq!(crossings.len(), 200);
    assert!(crossings.iter().all(|c| c.method == Method::Pomdp));
    let cases = summarise(&crossings);
    assert_eq!(cases.len(), 4);
    for case in &cases {
        assert_eq!(case.crossings, 50);
        assert_eq!(case.collisions, 0, "{case:?}");
        assert!(case.min_distance_m > 0.0, "{case:?}");
    }
    // Every crossing gets through before the cut-off: with `passed` in the chain it
    // drives on once its pedestrian has crossed, and the pedestrian takes the gap a
    // car at rest offers (a chain that could turn relevant again would wait before the
    // crosswalk for ever).
    assert!(
        crossings.iter().all(|c| c.outcome.cleared),
        "{:?}",
        crossings.iter().find(|c| !c.outcome.cleared)
    );
    for case in &cases {
        assert_eq!(case.uncleared, 0, "{case:?}");
        assert_eq!(
            case.slowed_share, 1.0,
            "it slows in every crossing: {case:?}"
        );
    }
}

/// "At high accepted gaps, even though the pedestrian is waiting for the car to pass
/// before crossing, the POMDP still slows the car down." A pedestrian who wants more
/// than `G0` = 8 s waits for the car to clear, in every case.
#[test]
fn at_a_gap_the_pedestrian_never_gets_the_pomdp_slows_and_the_hybrid_does_not() {
    let policy = policy();
    let params = ControllerParams::SIMULATION.validate().unwrap();
    let mut pomdp_outcomes = Vec::new();
    for (lane, side) in CASES {
        let config = TrialConfig::new(
            params,
            experiment_rule(),
            Profile::Simulation.road(),
            lane,
            side,
            9.0,
        );
        let hybrid = run_trial(&config);
        let pomdp = run_trial_with(&config, &policy);
        assert_eq!(hybrid.min_speed_mps, params.speed_limit_mps, "{hybrid:?}");
        assert!(
            pomdp.min_speed_mps < 0.9 * params.speed_limit_mps,
            "{lane} {side:?}: {pomdp:?}"
        );
        assert!(pomdp.avg_speed_mps < hybrid.avg_speed_mps);
        assert!(!pomdp.collision);
        pomdp_outcomes.push(pomdp);
    }
    // One policy for all four cases: with nobody relevant the case does not matter to
    // the car (only the distances to the waiting pedestrian differ).
    assert!(pomdp_outcomes.windows(2).all(|w| {
        (
            w[0].avg_speed_mps,
            w[0].min_speed_mps,
            w[0].peak_decel_mps2,
            &w[0].modes,
            w[0].stop_distance_m,
        ) == (
            w[1].avg_speed_mps,
            w[1].min_speed_mps,
            w[1].peak_decel_mps2,
            &w[1].modes,
            w[1].stop_distance_m,
        )
    }));
}

/// "It is able to decelerate at rates below a_cmf." Where it slows for a pedestrian
/// who waits, it never brakes harder than `a_cmf`.
#[test]
fn where_the_pomdp_slows_for_nobody_it_brakes_below_a_cmf() {
    let policy = policy();
    let params = ControllerParams::SIMULATION.validate().unwrap();
    let config = TrialConfig::new(
        params,
        experiment_rule(),
        Profile::Simulation.road(),
        0,
        crosswalk_fleet_sim::scenario::Side::Same,
        9.0,
    );
    let outcome = run_trial_with(&config, &policy);
    assert!(
        outcome.peak_decel_mps2 < params.comfort_accel_mps2,
        "{outcome:?}"
    );
}
