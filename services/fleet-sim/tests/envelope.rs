//! The safety envelope's claim, on a grid coarse enough for the test suite but dense
//! where contact is close: the `guarded` profile makes no contact in any cell where
//! physics let the vehicle avoid it, and the check is sharp enough to catch the
//! `paper` profile where it does.

use crosswalk_fleet_sim::envelope::{evaluate_cell, run_envelope, summarise, EnvelopeGrid};
use crosswalk_law::{DecisionProfile, RightOfWayRule};

/// Gaps every 0.05 s up to 3 s (where every contact of the dense grid lies) and every
/// 0.5 s beyond; the slow speeds and long delays where full throttle is the only
/// escape, and a spread of the rest.
fn test_grid() -> EnvelopeGrid {
    let mut gaps_s: Vec<f64> = (0..=60).map(|i| f64::from(i) * 0.05).collect();
    gaps_s.extend((7..=24).map(|i| f64::from(i) * 0.5));
    EnvelopeGrid {
        gaps_s,
        speed_limits_mps: vec![3.0, 3.5, 4.0, 4.5, 7.0, 11.0, 15.0],
        delays_s: vec![0.0, 0.25, 0.4, 0.5],
        lane_counts: vec![2, 4],
    }
}

fn threads() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get())
}

#[test]
fn guarded_makes_no_contact_where_contact_was_avoidable() {
    let decisions = [DecisionProfile::Paper, DecisionProfile::Guarded];
    for rule in [RightOfWayRule::CONSERVATIVE, yield_half_roadway()] {
        let cells = test_grid().cells();
        let results = run_envelope(&cells, &decisions, rule, threads()).expect("valid grid");
        let summary = summarise(&results, &decisions);
        assert_eq!(summary.cells, 79 * 7 * 4 * 6);
        assert!(
            summary.avoidable * 100 > summary.cells * 99,
            "nearly every cell has an escape: {} of {}",
            summary.avoidable,
            summary.cells
        );
        let listed: Vec<_> = summary
            .avoidable_contacts
            .iter()
            .filter(|c| c.decision == crosswalk_fleet_sim::study::Method::Guarded)
            .collect();
        assert_eq!(
            summary.contacts_in_avoidable["guarded"], 0,
            "{rule:?}: guarded contacts where an escape existed: {listed:#?}"
        );
        assert!(
            summary.min_margin_m["guarded"] > 0.0,
            "{:?}",
            summary.min_margin_m
        );
        // The paper's speed-up at a_cmf (SPEC section 5) meets the pedestrian in lane A
        // at short gaps, where braking at a_max would have stopped in the buffer.
        assert!(
            summary.contacts_in_avoidable["paper"] > 100,
            "{:?}",
            summary.contacts_in_avoidable
        );
    }
}

fn yield_half_roadway() -> RightOfWayRule {
    use crosswalk_law::{Obligation, Zone};
    RightOfWayRule {
        obligation: Obligation::Yield,
        zone: Zone::HalfRoadway {
            extra_lane: false,
            extra_margin_m: 0.0,
        },
    }
}

#[test]
fn every_contact_of_a_profile_is_in_a_cell_it_ran() {
    // The verdict adds up: contacts split into avoidable and unavoidable cells, and an
    // unavoidable cell is one where every escape makes contact.
    let grid = EnvelopeGrid {
        gaps_s: vec![0.0, 0.05, 1.0, 1.5],
        speed_limits_mps: vec![3.0, 9.0],
        delays_s: vec![0.5],
        lane_counts: vec![4],
    };
    let cells = grid.cells();
    let decisions = [DecisionProfile::Paper];
    let results = run_envelope(&cells, &decisions, RightOfWayRule::CONSERVATIVE, 1).unwrap();
    assert_eq!(results.len(), cells.len());
    let summary = summarise(&results, &decisions);
    let contacts = results
        .iter()
        .filter(|r| r.run(DecisionProfile::Paper).is_some_and(|run| run.contact))
        .count();
    assert_eq!(
        summary.contacts_in_avoidable["paper"] + summary.contacts_in_unavoidable["paper"],
        contacts
    );
    for r in results.iter().filter(|r| !r.avoidable) {
        let e = r.escapes;
        assert_eq!(
            (e.brake_m, e.hold_m, e.throttle_m),
            (0.0, 0.0, 0.0),
            "{r:?}"
        );
    }
    assert!(results
        .iter()
        .all(|r| r.run(DecisionProfile::Guarded).is_none()));
}

#[test]
fn the_envelope_sharing_approaches_gives_each_cell_run_alone() {
    // Gaps from 0 to past the ego's 8 s start (where every crossing of a run is one),
    // on both roads, with and without delay, under both profiles and threads.
    let grid = EnvelopeGrid {
        gaps_s: vec![0.0, 0.05, 1.2, 1.65, 2.5, 4.0, 7.95, 8.0, 8.05, 11.0],
        speed_limits_mps: vec![4.5, 11.0],
        delays_s: vec![0.0, 0.5],
        lane_counts: vec![2, 4],
    };
    let cells = grid.cells();
    let decisions = [DecisionProfile::Paper, DecisionProfile::Guarded];
    let rule = yield_half_roadway();
    let shared = run_envelope(&cells, &decisions, rule, 2).unwrap();
    assert_eq!(shared.len(), cells.len());
    for (cell, result) in cells.iter().zip(&shared) {
        assert_eq!(
            result,
            &evaluate_cell(cell, &decisions, rule).unwrap(),
            "{cell:?}"
        );
    }
}

/// The perception conditions `guarded` is shown to handle (SPEC section 5.7, and
/// docs/safety.md): position noise of σ 0.15 and 0.3 m and velocity noise of σ 0.25 and
/// 0.5 m/s, declared to the law (SPEC sections 8.20 and 5.10), dropouts of 10 %, a
/// pedestrian seen only within 1.5 m of the ego's lane, and latency when the
/// controller's `t_delay` covers it or the law is given each perception's age (section
/// 5.9). On the test grid's gaps with fewer speeds and delays: no contact where one was
/// avoidable, under each.
#[test]
fn guarded_makes_no_avoidable_contact_under_the_perception_it_is_shown_to_handle() {
    use crosswalk_fleet_sim::envelope::{perception_conditions, run_perception_envelope};
    let grid = EnvelopeGrid {
        speed_limits_mps: vec![3.0, 4.5, 7.0, 11.0, 15.0],
        delays_s: vec![0.0, 0.25, 0.5],
        ..test_grid()
    };
    let cells = grid.cells();
    let handled: Vec<_> = perception_conditions()
        .into_iter()
        .filter(|c| {
            let s = &c.sensor;
            let noise_ok = s.dropout <= 0.1;
            let latency_ok = s.latency_s == 0.0 || c.latency_told || s.age_known;
            let late_ok = s.seen_within_m.is_none_or(|m| m >= 1.5);
            noise_ok && latency_ok && late_ok
        })
        .collect();
    let names: Vec<&str> = handled.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(handled.len(), 13, "{names:?}");
    let verdicts = run_perception_envelope(
        &cells,
        &[crosswalk_fleet_sim::study::Method::Guarded],
        RightOfWayRule::CONSERVATIVE,
        &handled,
        threads(),
    )
    .expect("valid grid");
    for verdict in &verdicts {
        let run = &verdict.runs[0];
        assert_eq!(
            run.contacts_in_avoidable, 0,
            "{}: {:#?}",
            verdict.condition.name, run.avoidable_contacts
        );
        assert!(
            verdict.avoidable * 100 > verdict.cells * 97,
            "{}",
            verdict.condition.name
        );
    }
}

/// SPEC section 5.8: with each erratic pedestrian (hesitating at the lane's edge, stopping
/// in the lane, turning back in it or past it, running from the curb or from the lane),
/// `guarded` makes no contact that an escape begun at her last change of behaviour would
/// have avoided. Gaps every 0.25 s to 12 s, since a pause moves her contacts seconds on;
/// 13.5 m/s for section 8.21's runner.
#[test]
fn guarded_makes_no_avoidable_contact_with_an_erratic_pedestrian() {
    use crosswalk_fleet_sim::erratic::{erratic_behaviours, run_erratic_envelope};
    use crosswalk_fleet_sim::perception::Sensor;
    use crosswalk_fleet_sim::study::Method;
    let grid = EnvelopeGrid {
        speed_limits_mps: vec![3.0, 4.5, 7.0, 11.0, 13.5, 15.0],
        delays_s: vec![0.0, 0.25, 0.5],
        ..EnvelopeGrid::new(0.25, 1.0, 0.5)
    };
    let cells = grid.cells();
    let verdicts = run_erratic_envelope(
        &cells,
        &[Method::Guarded],
        RightOfWayRule::CONSERVATIVE,
        &erratic_behaviours(),
        Sensor::PERFECT,
        threads(),
    )
    .expect("valid grid");
    assert_eq!(verdicts.len(), 13);
    for verdict in &verdicts {
        let run = &verdict.runs[0];
        assert_eq!(
            run.contacts_avoidable, 0,
            "{}: {:#?}",
            verdict.name, run.avoidable_contacts
        );
        assert!(verdict.cells >= cells.len() * 2 / 3, "{}", verdict.name);
    }
}

/// The behaviour envelope in parts (`envelope --behaviours --shard K/N`): each part
/// judges the crossings of its cells, each seeded by its cell's place among all the
/// cells with a place for the behaviour, so parts written out and read back, joined in
/// order, give every behaviour's verdict and heat maps of the whole run, for all three
/// methods, through a noisy sensor.
#[test]
fn the_behaviour_envelope_in_parts_is_the_whole_run() {
    use crosswalk_fleet_sim::erratic::{
        erratic_behaviours, run_erratic_envelope, run_erratic_part, summarise_behaviour, Judged,
    };
    use crosswalk_fleet_sim::perception::Sensor;
    use crosswalk_fleet_sim::study::Method;

    let cells = EnvelopeGrid::new(4.0, 6.0, 0.5).cells();
    let methods = [Method::Paper, Method::Guarded, Method::Pomdp];
    let rule = RightOfWayRule::CONSERVATIVE;
    let behaviours = erratic_behaviours();
    let sensor = Sensor {
        position_sigma_m: 0.3,
        noise_declared: true,
        ..Sensor::PERFECT
    };
    let whole =
        run_erratic_envelope(&cells, &methods, rule, &behaviours, sensor, threads()).unwrap();
    // Three uneven parts, each through JSON as a part's file carries it.
    let bounds = [0, 7, cells.len() / 2, cells.len()];
    let mut joined: Vec<Vec<Vec<Judged>>> = behaviours.iter().map(|_| Vec::new()).collect();
    for part in bounds.windows(2) {
        let judged = run_erratic_part(
            &cells,
            part[0]..part[1],
            &methods,
            rule,
            &behaviours,
            sensor,
            2,
        )
        .unwrap();
        let text = serde_json::to_string(&judged).unwrap();
        let judged: Vec<Vec<Vec<Judged>>> = serde_json::from_str(&text).unwrap();
        for (all, mine) in joined.iter_mut().zip(judged) {
            all.extend(mine);
        }
    }
    for ((erratic, judged), whole) in behaviours.iter().zip(&joined).zip(&whole) {
        let merged = summarise_behaviour(&cells, &methods, erratic, judged);
        assert_eq!(&merged, whole, "{}", erratic.name());
        assert_eq!(
            merged.cell_results,
            whole.cell_results,
            "{}",
            erratic.name()
        );
    }
}
