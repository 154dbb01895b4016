use std::sync::OnceLock;

use proptest::prelude::*;

use super::*;
use crate::{ControllerParams, InputField, PedestrianTrack, RoadGeometry};

fn params() -> Params {
    ControllerParams::SIMULATION
        .validate()
        .unwrap_or_else(|e| panic!("{e}"))
}

fn rates() -> PedestrianRates {
    PedestrianRates::shipped().unwrap_or_else(|e| panic!("{e}"))
}

/// One solve shared by the tests of this module.
fn policy() -> &'static QmdpPolicy {
    static POLICY: OnceLock<QmdpPolicy> = OnceLock::new();
    POLICY.get_or_init(|| QmdpPolicy::solve(&params(), &rates()).unwrap_or_else(|e| panic!("{e}")))
}

fn inputs(stamp_ns: u64, d: f64, v: f64, pedestrians: &[PedestrianTrack]) -> Inputs<'_> {
    Inputs {
        stamp_ns,
        distance_to_stop_m: d,
        speed_mps: v,
        ego_lane: 0,
        road: RoadGeometry::FOUR_LANES,
        pedestrians,
        input_stale: false,
        rejected: None,
        perception_age_s: 0.0,
    }
}

fn walker(y: f64) -> PedestrianTrack {
    PedestrianTrack {
        id: 5,
        lateral_position_m: y,
        lateral_velocity_mps: 1.2,
    }
}

#[test]
fn the_qmdp_action_is_the_argmax_of_the_belief_weighted_q() {
    let policy = policy();
    let model = policy.model();
    let table = policy.table();
    let beliefs = [
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.5, 0.5, 0.0],
        [0.9, 0.1, 0.0],
        [0.97, 0.03, 0.0],
        [0.2, 0.3, 0.5],
        [0.0, 0.1, 0.9],
    ];
    let mut actions_seen = [false; ACTION_COUNT];
    for &shares in &beliefs {
        let belief = Belief::from_shares(shares);
        for v in [0, 3, 9, 14, 22] {
            for d in [0, 5, 12, 13, 20, 40, 62] {
                for a_prev in 0..ACTION_COUNT {
                    // By hand, on grid points, where the interpolation is exact.
                    let by_hand: Vec<f64> = (0..ACTION_COUNT)
                        .map(|a| {
                            (0..PEDESTRIAN_STATES)
                                .map(|c| shares[c] * table.q(v, c, d, a_prev, a))
                                .sum()
                        })
                        .collect();
                    let mut best = 0;
                    for a in 1..ACTION_COUNT {
                        if by_hand[a] > by_hand[best] {
                            best = a;
                        }
                    }
                    let chosen =
                        policy.choose(&belief, model.speed_of(v), model.distance_of(d), a_prev);
                    assert_eq!(
                        chosen, best,
                        "b = {shares:?}, v cell {v}, d cell {d}, a_prev {a_prev}"
                    );
                    actions_seen[best] = true;
                }
            }
        }
    }
    assert!(
        actions_seen.iter().filter(|&&seen| seen).count() >= 3,
        "the cases exercise several actions: {actions_seen:?}"
    );
}

#[test]
fn between_grid_cells_the_values_are_interpolated() {
    let policy = policy();
    let model = policy.model();
    let belief = Belief::from_shares([0.5, 0.4, 0.1]);
    let d = model.distance_of(30);
    let low = policy.action_values(&belief, model.speed_of(6), d, HOLD_ACTION);
    let high = policy.action_values(&belief, model.speed_of(7), d, HOLD_ACTION);
    let middle = policy.action_values(
        &belief,
        0.5 * (model.speed_of(6) + model.speed_of(7)),
        d,
        HOLD_ACTION,
    );
    for a in 0..ACTION_COUNT {
        assert!((middle[a] - 0.5 * (low[a] + high[a])).abs() < 1e-9);
    }
}

#[test]
fn a_cached_table_loads_to_the_same_policy() {
    let policy = policy();
    let bytes = policy.table().to_bytes();
    let loaded =
        QmdpPolicy::from_cached(&bytes, &params(), &rates()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(loaded.table().values().len(), policy.table().values().len());
    assert!(loaded
        .table()
        .values()
        .iter()
        .zip(policy.table().values())
        .all(|(a, b)| a.to_bits() == b.to_bits()));
    // And it drives the same crossing the same way, tick for tick.
    let mut solved_memory = QmdpMemory::default();
    let mut loaded_memory = QmdpMemory::default();
    let p = params();
    let rule = RightOfWayRule::CONSERVATIVE;
    let (mut d, mut v) = (31.0, 4.5);
    for tick in 0..800u64 {
        let seen = [walker(-1.0 + 1.2 * (tick as f64 * 0.01 - 2.0).max(0.0))];
        let pedestrians: &[PedestrianTrack] = if tick >= 200 { &seen } else { &[] };
        let input = inputs(tick * 10_000_000, d, v, pedestrians);
        let a = policy.step(&mut solved_memory, &input, &p, &rule);
        let b = loaded.step(&mut loaded_memory, &input, &p, &rule);
        // Debug text: the reasons carry NaN for numbers not used, and NaN != NaN.
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        v = (v + a.accel_mps2 * 0.01).max(0.0);
        d -= v * 0.01;
    }
    let mut other = p.get().to_owned();
    other.speed_limit_mps = 7.0;
    let other = other.validate().unwrap_or_else(|e| panic!("{e}"));
    assert!(matches!(
        QmdpPolicy::from_cached(&bytes, &other, &rates()),
        Err(PomdpError::Table(TableError::Key { .. }))
    ));
}

#[test]
fn stale_or_invalid_input_fails_safe_and_fresh_input_leaves_it() {
    let policy = policy();
    let p = params();
    let rule = RightOfWayRule::CONSERVATIVE;
    let mut memory = QmdpMemory::default();
    policy.step(&mut memory, &inputs(0, 20.0, 4.5, &[]), &p, &rule);
    let stale = Inputs {
        input_stale: true,
        ..inputs(10_000_000, 20.0, 4.5, &[])
    };
    let command = policy.step(&mut memory, &stale, &p, &rule);
    assert_eq!(command.mode, Mode::FailSafe);
    assert_eq!(command.reason.cause, Cause::StaleInput);
    assert!(command.accel_mps2 <= -p.comfort_accel_mps2);
    let bad = inputs(20_000_000, f64::NAN, 4.5, &[]);
    let command = policy.step(&mut memory, &bad, &p, &rule);
    assert_eq!(
        command.reason.cause,
        Cause::InvalidInput(InputField::DistanceToStopM)
    );
    assert!(command.accel_mps2 < 0.0);
    // Close to the stopping point it brakes harder than a_cmf to stop before it.
    let mut near = QmdpMemory::default();
    policy.step(&mut near, &inputs(0, 3.0, 4.5, &[]), &p, &rule);
    let command = policy.step(
        &mut near,
        &Inputs {
            input_stale: true,
            ..inputs(1, 3.0, 4.5, &[])
        },
        &p,
        &rule,
    );
    assert!(command.accel_mps2 < -3.0, "{}", command.accel_mps2);
    let command = policy.step(&mut memory, &inputs(30_000_000, 20.0, 4.0, &[]), &p, &rule);
    assert_ne!(command.mode, Mode::FailSafe);
    assert_eq!(command.reason.cause, Cause::QmdpAction);
    // A clock that goes backwards resets the belief.
    let command = policy.step(&mut memory, &inputs(5, 20.0, 4.0, &[]), &p, &rule);
    assert_eq!(command.reason.cause, Cause::ClockWentBackwards);
    assert!(memory.belief().is_none());
}

#[test]
fn a_relevant_pedestrian_makes_the_belief_certain_within_two_perceptions() {
    let policy = policy();
    let p = params();
    let rule = RightOfWayRule::CONSERVATIVE;
    let mut memory = QmdpMemory::default();
    let seen = [walker(0.5)];
    policy.step(&mut memory, &inputs(0, 30.0, 4.5, &seen), &p, &rule);
    policy.step(
        &mut memory,
        &inputs(10_000_000, 30.0, 4.5, &seen),
        &p,
        &rule,
    );
    let belief = memory.belief().map_or(0.0, |b| b.relevant_probability());
    assert!(belief > 0.99, "{belief}");
    // One standing on the curb is not relevant: the belief falls.
    let standing = [PedestrianTrack {
        lateral_velocity_mps: 0.0,
        lateral_position_m: -1.0,
        ..walker(0.0)
    }];
    let mut memory = QmdpMemory::default();
    for tick in 0..3 {
        policy.step(
            &mut memory,
            &inputs(tick * 10_000_000, 30.0, 4.5, &standing),
            &p,
            &rule,
        );
    }
    let belief = memory.belief().map_or(1.0, |b| b.relevant_probability());
    assert!(belief < 0.01, "{belief}");
}

/// Stopped before the crosswalk after its pedestrian has crossed, the policy drives on
/// rather than wait for another one: `passed` is absorbing.
#[test]
fn once_its_pedestrian_has_crossed_it_drives_on_from_rest() {
    let policy = policy();
    let p = params();
    let rule = RightOfWayRule::CONSERVATIVE;
    let mut memory = QmdpMemory::default();
    let mut stamp_ns = 0;
    let mut tick = |memory: &mut QmdpMemory, seen: &[PedestrianTrack]| {
        let command = policy.step(memory, &inputs(stamp_ns, 1.0, 0.0, seen), &p, &rule);
        stamp_ns += 20_000_000;
        command
    };
    // Waiting at rest 1 m before the stopping point while the pedestrian walks from
    // the near curb to past the far one (four lanes, 14 m), 20 ms a perception.
    let mut crossed = 0;
    for step in 0.. {
        let y = -1.0 + 1.2 * 0.02 * f64::from(step);
        if y > 16.0 {
            break;
        }
        let command = tick(&mut memory, &[walker(y)]);
        if y < 14.0 {
            assert_eq!(
                command.accel_mps2, 0.0,
                "waits while the pedestrian is at {y} m"
            );
        }
        crossed = step;
    }
    assert!(crossed > 600, "{crossed} perceptions");
    // Gone: nobody in view now.
    let mut moved_off = None;
    for step in 0..25 {
        let command = tick(&mut memory, &[]);
        if command.accel_mps2 > 0.0 {
            moved_off = Some(step);
            break;
        }
    }
    let belief = memory
        .belief()
        .unwrap_or_else(|| panic!("a belief after the walk"));
    assert!(belief.passed_probability() > 0.99, "{belief:?}");
    assert!(
        moved_off.is_some(),
        "still at rest half a second after its pedestrian left: {belief:?}"
    );
}

#[test]
fn at_rest_it_is_never_told_to_reverse() {
    let policy = policy();
    let p = params();
    let rule = RightOfWayRule::CONSERVATIVE;
    let mut memory = QmdpMemory::default();
    let seen = [walker(3.0)];
    for tick in 0..50 {
        let command = policy.step(
            &mut memory,
            &inputs(tick * 10_000_000, 0.2, 0.0, &seen),
            &p,
            &rule,
        );
        assert!(command.accel_mps2 >= 0.0);
        assert!(
            command.accel_mps2 <= 0.0,
            "does not move off toward a pedestrian in the zone"
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// Before the stopping point and inside the distance it needs to stop there
    /// comfortably (plus a grid cell), with a relevant pedestrian in view, the policy
    /// never accelerates, from its first perception of the pedestrian on.
    #[test]
    fn never_accelerates_toward_a_relevant_pedestrian_inside_its_stopping_distance(
        speed_mps in 0.0f64..11.0,
        fraction in 0.0f64..=1.0,
        pedestrian_y in -1.0f64..14.0,
        toward in prop::bool::ANY,
        previous_action in 0usize..ACTION_COUNT,
        ticks in 1usize..6,
    ) {
        let policy = policy();
        let p = params();
        let rule = RightOfWayRule::CONSERVATIVE;
        let stopping_m = p.comfort_stop_distance_m(speed_mps) + 1.0;
        let d = fraction * stopping_m;
        // In the zone (relevant whichever way it walks), or on the far sidewalk
        // walking toward it.
        let track = if toward {
            PedestrianTrack { id: 9, lateral_position_m: 15.0, lateral_velocity_mps: -1.2 }
        } else {
            PedestrianTrack { id: 9, lateral_position_m: pedestrian_y.max(0.0), lateral_velocity_mps: 1.2 }
        };
        let seen = [track];
        let mut memory = QmdpMemory { last_action: previous_action, ..QmdpMemory::default() };
        for tick in 0..ticks {
            let command = policy.step(&mut memory, &inputs(tick as u64 * 10_000_000, d, speed_mps, &seen), &p, &rule);
            prop_assert!(
                command.accel_mps2 <= 0.0,
                "tick {tick}: {} m/s^2 at v = {speed_mps}, d = {d}, belief {:?}",
                command.accel_mps2,
                memory.belief()
            );
        }
    }
}
