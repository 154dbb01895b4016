//! SPEC section 4: what the paper's simulation study reports, checked on a gap grid of
//! 0.25 to 10 s in its four cases (lane A/B, same/opposite side), `simulation` table,
//! California's rule (yield, full roadway).
//!
//! Two of the paper's claims do not survive SPEC's definitions and are asserted as
//! they come out instead (docs/results.md explains both):
//! - hard braking appears in lane B, same side, too: a same-side pedestrian is at most
//!   3.75 s from lane B's near edge, under `tau_max` = 4 s, so lane B decides as lane A;
//! - in lane A, same side, at gaps under about 1.4 s the `paper` rule meets the
//!   pedestrian (SPEC section 5); the `guarded` profile does not.

use crosswalk_fleet_sim::paper_trials::experiment_rule;
use crosswalk_fleet_sim::scenario::Side;
use crosswalk_fleet_sim::sweep::{gap_grid, sweep, SweepRow};
use crosswalk_law::{ControllerParams, DecisionProfile, Mode};

const A_CMF: f64 = 2.0;
const V_LIMIT: f64 = 4.5;

fn grid(decision: DecisionProfile) -> Vec<SweepRow> {
    sweep(decision, experiment_rule(), &gap_grid(0.25, 10.0)).unwrap()
}

fn case<'a>(
    rows: &'a [SweepRow],
    lane: &str,
    side: Side,
) -> impl Iterator<Item = &'a SweepRow> + 'a {
    let lane = lane.to_owned();
    rows.iter()
        .filter(move |r| r.lane == lane && r.side == side)
}

fn hard_braked(row: &SweepRow) -> bool {
    row.outcome.peak_accel_mps2 > A_CMF + 0.01
}

#[test]
fn hard_braking_only_on_the_same_side_at_gaps_of_about_1_4_to_2_25_s() {
    let rows = grid(DecisionProfile::Paper);
    for row in rows.iter().filter(|r| hard_braked(r)) {
        assert_eq!(row.side, Side::Same, "{row:?}");
        let gap = row.outcome.accepted_gap_s;
        assert!((1.25..=2.5).contains(&gap), "hard braking at gap {gap}");
        assert!(row.outcome.modes.contains(&Mode::HardBraking));
    }
    let lane_a_same = case(&rows, "A", Side::Same)
        .filter(|r| hard_braked(r))
        .count();
    assert!(
        lane_a_same >= 3,
        "lane A, same side hard-brakes at {lane_a_same} gaps"
    );
}

#[test]
fn peak_acceleration_stays_at_a_cmf_for_the_vast_majority() {
    let rows = grid(DecisionProfile::Paper);
    let comfortable = rows.iter().filter(|r| !hard_braked(r)).count();
    assert!(
        comfortable as f64 >= 0.9 * rows.len() as f64,
        "{comfortable} of {}",
        rows.len()
    );
}

#[test]
fn lane_b_keeps_its_distance_from_the_pedestrian() {
    let rows = grid(DecisionProfile::Paper);
    for side in [Side::Same, Side::Opposite] {
        let closest = case(&rows, "B", side)
            .map(|r| r.outcome.min_distance_m)
            .fold(f64::INFINITY, f64::min);
        // The paper reports at least ~4 m; with SPEC's geometry (point pedestrian, 1.8 m
        // wide footprint) the closest pass is 2.1 m, as docs/results.md reports.
        assert!(closest >= 2.0, "lane B, {side:?}: {closest} m");
    }
}

#[test]
fn the_biggest_slow_downs_are_for_gaps_of_2_to_6_s_and_none_for_gaps_beyond_g0() {
    let rows = grid(DecisionProfile::Paper);
    for (lane, side) in [("A", Side::Same), ("B", Side::Same), ("B", Side::Opposite)] {
        let slowest = case(&rows, lane, side)
            .min_by(|a, b| a.outcome.avg_speed_mps.total_cmp(&b.outcome.avg_speed_mps))
            .unwrap();
        let gap = slowest.outcome.accepted_gap_s;
        assert!(
            (1.5..=6.0).contains(&gap),
            "lane {lane} {side:?}: slowest at gap {gap}"
        );
        assert!(slowest.outcome.avg_speed_mps < 0.75 * V_LIMIT);
    }
    // A pedestrian wanting more than the 8 s it is offered waits for the car.
    for row in rows.iter().filter(|r| r.outcome.accepted_gap_s >= 8.0) {
        assert_eq!(row.outcome.modes, vec![Mode::Driving]);
        assert!((row.outcome.avg_speed_mps - V_LIMIT).abs() < 0.01);
    }
}

#[test]
fn lane_a_opposite_side_keeps_its_speed_on_time_advantage() {
    let rows = grid(DecisionProfile::Paper);
    // t_adv = 11.5 / 1.2 - g > tau_max = 4 s for every g under 5.58 s.
    for row in case(&rows, "A", Side::Opposite).filter(|r| r.outcome.accepted_gap_s < 5.5) {
        assert_eq!(
            row.outcome.modes,
            vec![Mode::Driving],
            "gap {}",
            row.outcome.accepted_gap_s
        );
        assert!(row.outcome.avg_speed_mps > V_LIMIT - 0.01);
    }
}

#[test]
fn the_paper_rules_contacts_are_where_spec_5_says_it_falls_short() {
    let rows = grid(DecisionProfile::Paper);
    for row in rows.iter().filter(|r| r.outcome.collision) {
        assert_eq!((row.lane.as_str(), row.side), ("A", Side::Same), "{row:?}");
        assert!(row.outcome.accepted_gap_s < 1.5);
        // Either it sped up and left SPEED_UP at d < 0, or it was already past d = 0.
        assert!(!row.outcome.modes.contains(&Mode::Yielding));
    }
}

/// Independent of the law: can a constant-acceleration escape that starts acting
/// `delay_s` after the pedestrian steps off keep the footprint off the pedestrian?
fn escape_avoids_contact(
    lane: u8,
    side: Side,
    gap_s: f64,
    accel_mps2: f64,
    delay_s: f64,
    params: &ControllerParams,
    lanes: u8,
) -> bool {
    let lane_width = 3.5;
    let road_width = f64::from(lanes) * lane_width;
    let centre = (f64::from(lane) + 0.5) * lane_width;
    let walking_line = params.stop_offset_m + 1.5;
    let (mut y, vy) = match side {
        Side::Same => (-1.0, 1.2),
        Side::Opposite => (road_width + 1.0, -1.2),
    };
    let mut v = params.speed_limit_mps;
    let mut front = -(gap_s * v - params.stop_offset_m);
    let dt = 0.002;
    let mut t = 0.0;
    while t < 20.0 {
        let rear = front - params.vehicle_length_m;
        let dx = (rear - walking_line).max(walking_line - front).max(0.0);
        let dy = ((y - centre).abs() - params.vehicle_width_m / 2.0).max(0.0);
        if dx == 0.0 && dy == 0.0 {
            return false;
        }
        if rear > walking_line {
            return true;
        }
        let a = if t < delay_s { 0.0 } else { accel_mps2 };
        let next_v = (v + a * dt).max(0.0);
        front += 0.5 * (v + next_v) * dt;
        v = next_v;
        y += vy * dt;
        t += dt;
    }
    true
}

#[test]
fn guarded_never_meets_a_pedestrian_it_could_have_avoided() {
    let params = ControllerParams::SIMULATION;
    let rows = grid(DecisionProfile::Guarded);
    let mut avoidable = 0;
    for row in &rows {
        let lane = if row.lane == "A" { 0 } else { 1 };
        let gap = row.outcome.accepted_gap_s;
        let could = [-params.max_accel_mps2, params.comfort_accel_mps2]
            .iter()
            .any(|&a| escape_avoids_contact(lane, row.side, gap, a, 0.0, &params, 4));
        if could {
            avoidable += 1;
            assert!(!row.outcome.collision, "contact at {row:?}");
        }
    }
    // Every cell of this grid is avoidable: the check above is not vacuous.
    assert_eq!(avoidable, rows.len());
    assert!(rows.iter().all(|r| !r.outcome.collision));
}

#[test]
fn guarded_keeps_the_papers_efficiency_where_the_paper_was_safe() {
    let paper = grid(DecisionProfile::Paper);
    let guarded = grid(DecisionProfile::Guarded);
    for (p, g) in paper.iter().zip(&guarded) {
        assert_eq!(
            (p.lane.as_str(), p.side, p.outcome.accepted_gap_s),
            (g.lane.as_str(), g.side, g.outcome.accepted_gap_s)
        );
        if !p.outcome.collision && p.outcome.modes == g.outcome.modes {
            assert!((p.outcome.avg_speed_mps - g.outcome.avg_speed_mps).abs() < 1e-9);
        }
    }
    // Outside lane A, same side (where the paper meets the pedestrian) the two agree
    // on every crossing but a few speed-ups, which guarded holds longer.
    let differing = paper
        .iter()
        .zip(&guarded)
        .filter(|(p, g)| {
            !(p.lane == "A" && p.side == Side::Same) && p.outcome.modes != g.outcome.modes
        })
        .count();
    assert!(differing <= 6, "{differing} crossings decide differently");
}

#[test]
fn guarded_avoids_every_avoidable_contact_with_the_test_vehicles_delay_too() {
    use crosswalk_fleet_sim::scenario::Profile;
    use crosswalk_fleet_sim::trial::{run_trial, TrialConfig};
    let profile = Profile::Experimental;
    let params = ControllerParams {
        decision: DecisionProfile::Guarded,
        ..profile.params()
    };
    let valid = params.validate().unwrap();
    let mut avoidable = 0;
    let mut cells = 0;
    for side in [Side::Same, Side::Opposite] {
        for gap in gap_grid(0.25, 10.0) {
            cells += 1;
            let config = TrialConfig::new(valid, experiment_rule(), profile.road(), 0, side, gap);
            let outcome = run_trial(&config);
            let could = [-params.max_accel_mps2, params.comfort_accel_mps2]
                .iter()
                .any(|&a| escape_avoids_contact(0, side, gap, a, config.plant_delay_s, &params, 2));
            if could {
                avoidable += 1;
                assert!(
                    !outcome.collision,
                    "contact at gap {gap}, {side:?}: {outcome:?}"
                );
            }
        }
    }
    assert!(avoidable >= cells - 2, "{avoidable} of {cells} avoidable");
}
