//! The in-process Monte Carlo study: deterministic for a seed whatever the threads,
//! and the guarded profile meets no pedestrian.

use crosswalk_fleet_sim::paper_trials::experiment_rule;
use crosswalk_fleet_sim::study::{
    crossing_setup, method_params, run_method, run_study, summarise, Method,
};
use crosswalk_fleet_sim::trial::run_trial_with;
use crosswalk_law::policy::pomdp::{PedestrianRates, QmdpPolicy};
use crosswalk_law::policy::HybridLaw;
use crosswalk_law::DecisionProfile;

fn outcomes(seed: u64, threads: usize) -> String {
    let crossings = run_study(
        200,
        DecisionProfile::Guarded,
        experiment_rule(),
        seed,
        threads,
    )
    .unwrap();
    serde_json::to_string(&crossings).unwrap()
}

#[test]
fn same_seed_same_crossings_whatever_the_thread_count() {
    assert_eq!(outcomes(7, 1), outcomes(7, 2));
    assert_eq!(outcomes(7, 2), outcomes(7, 5));
    assert_ne!(outcomes(7, 2), outcomes(8, 2));
}

#[test]
fn the_study_covers_the_four_cases_and_guarded_meets_no_pedestrian() {
    let crossings = run_study(800, DecisionProfile::Guarded, experiment_rule(), 3, 2).unwrap();
    assert_eq!(crossings.len(), 800);
    assert!(crossings.iter().all(|c| c.outcome.accepted_gap_s >= 0.1));
    let cases = summarise(&crossings);
    assert_eq!(cases.len(), 4);
    for case in &cases {
        assert_eq!(case.crossings, 200);
        assert_eq!(case.collisions, 0, "{case:?}");
        assert!(case.peak_accel_mps2_p95 <= 9.0);
        assert!((0.0..=1.0).contains(&case.hard_braking_share));
    }
    // Opposite-side pedestrians never force a hard brake under California's yield rule.
    assert!(cases
        .iter()
        .filter(|c| c.side == crosswalk_fleet_sim::scenario::Side::Opposite)
        .all(|c| c.hard_braking_share == 0.0));
}

/// The study shares each case's approach between its crossings; every crossing it
/// reports is still the one its set-up gives when run alone from the start.
#[test]
fn each_study_crossing_is_its_set_up_run_alone() {
    let rule = experiment_rule();
    for method in Method::ALL {
        let params = method_params(method).unwrap();
        let study = run_method(60, method, rule, 11, 2).unwrap();
        assert_eq!(study.len(), 60);
        let pomdp = (method == Method::Pomdp)
            .then(|| QmdpPolicy::solve(&params, &PedestrianRates::shipped().unwrap()).unwrap());
        for crossing in &study {
            let (_, _, config) = crossing_setup(&params, rule, 11, crossing.index);
            let alone = match &pomdp {
                Some(policy) => run_trial_with(&config, policy),
                None => run_trial_with(&config, &HybridLaw),
            };
            assert_eq!(
                crossing.outcome, alone,
                "{method:?} crossing {}",
                crossing.index
            );
        }
    }
}
