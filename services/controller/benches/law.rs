//! One law step, and the fallback the command contract adds to it; the whole path of a
//! perception through the service without the network: decode, validate, step, encode
//! the command; and that path for a perception of a large fleet, where the vehicle's
//! state is seldom in cache.
//!
//! `cargo bench -p crosswalk-controller --bench law`

use std::hint::black_box;
use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion};
use crosswalk_controller::fleet::{Fleet, FleetLimits, Now, PerceptionOutcome};
use crosswalk_controller::settings::Settings;
use crosswalk_law::rule_table::RuleTable;
use crosswalk_law::{
    step_in_place, ControllerParams, ControllerState, DecisionProfile, Inputs, Obligation, Params,
    PedestrianTrack, RightOfWayRule, RoadGeometry, Zone,
};
use crosswalk_proto::{self as wire, Message};

/// `params` in the default `guarded` profile, validated.
fn guarded(params: ControllerParams) -> Params {
    ControllerParams {
        decision: DecisionProfile::Guarded,
        ..params
    }
    .validate()
    .unwrap_or_else(|e| panic!("{e}"))
}

fn inputs(stamp_ns: u64, pedestrians: &[PedestrianTrack]) -> Inputs<'_> {
    Inputs {
        stamp_ns,
        distance_to_stop_m: 20.0,
        speed_mps: 4.5,
        ego_lane: 0,
        road: RoadGeometry::FOUR_LANES,
        pedestrians,
        input_stale: false,
        rejected: None,
        perception_age_s: 0.0,
    }
}

fn law_step(c: &mut Criterion) {
    let stop = RightOfWayRule::CONSERVATIVE;
    let yield_full = RightOfWayRule {
        obligation: Obligation::Yield,
        zone: Zone::FullRoadway,
    };
    let walker = [PedestrianTrack {
        id: 1,
        lateral_position_m: -1.0,
        lateral_velocity_mps: 1.2,
    }];
    // From the far curb, 8.75 s from the ego's lane: 4.3 s of time advantage at 4.5 m/s.
    let far_walker = [PedestrianTrack {
        id: 2,
        lateral_position_m: 14.0,
        lateral_velocity_mps: -1.2,
    }];
    // Slower, 12.4 s away: at 2.5 m/s the pass's bound does not settle it, and the pass
    // check looks ahead (SPEC section 5.3).
    let slow_far_walker = [PedestrianTrack {
        id: 3,
        lateral_position_m: 14.0,
        lateral_velocity_mps: -0.85,
    }];
    for (name, params, rule, speed_mps, peds) in [
        (
            "law_step/driving_no_pedestrian",
            ControllerParams::SIMULATION,
            stop,
            4.5,
            &[][..],
        ),
        (
            "law_step/yielding_one_pedestrian",
            ControllerParams::SIMULATION,
            stop,
            4.5,
            &walker[..],
        ),
        (
            "law_step/yielding_with_0.5s_delay",
            ControllerParams::EXPERIMENTAL,
            stop,
            4.5,
            &walker[..],
        ),
        (
            "law_step/passing_on_time_advantage",
            ControllerParams::SIMULATION,
            yield_full,
            4.5,
            &far_walker[..],
        ),
        (
            "law_step/passing_checked_by_look_ahead",
            ControllerParams::SIMULATION,
            yield_full,
            2.5,
            &slow_far_walker[..],
        ),
    ] {
        let params = guarded(params);
        let mut state = ControllerState::new();
        let mut stamp = 0u64;
        c.bench_function(name, |b| {
            b.iter(|| {
                stamp += 20_000_000;
                let inputs = Inputs {
                    speed_mps,
                    ..inputs(stamp, peds)
                };
                black_box(step_in_place(
                    &mut state,
                    black_box(&inputs),
                    &params,
                    &rule,
                ))
            })
        });
    }
}

/// The command contract's fallback for the command just issued (SPEC section 5.5), on a
/// state stepped as in `law_step`: what each command costs beyond the step.
fn fallback(c: &mut Criterion) {
    let rule = RightOfWayRule::CONSERVATIVE;
    let walker = [PedestrianTrack {
        id: 1,
        lateral_position_m: -1.0,
        lateral_velocity_mps: 1.2,
    }];
    for (name, params) in [
        ("fallback/yielding", ControllerParams::SIMULATION),
        (
            "fallback/yielding_with_0.5s_delay",
            ControllerParams::EXPERIMENTAL,
        ),
    ] {
        let params = guarded(params);
        let mut state = ControllerState::new();
        // A second of history, so the prediction replays a full delay's commands.
        for tick in 1..=50u64 {
            step_in_place(
                &mut state,
                &inputs(tick * 20_000_000, &walker),
                &params,
                &rule,
            );
        }
        c.bench_function(name, |b| {
            b.iter(|| {
                black_box(state.fallback(
                    black_box(200_000_000),
                    &RoadGeometry::FOUR_LANES,
                    &params,
                ))
            })
        });
    }
}

/// The shipped rule table and the default parameters, as a controller starts.
fn shipped_settings() -> Settings {
    Settings::new(
        Arc::new(RuleTable::shipped()),
        ControllerParams::default()
            .validate()
            .unwrap_or_else(|e| panic!("{e}")),
    )
}

/// A vehicle 20 m before the stopping point at 4.5 m/s in California, with a pedestrian
/// stepping off the curb: a tick that has a pedestrian to judge.
fn yielding_perception(vehicle_id: String) -> wire::Perception {
    wire::Perception {
        vehicle_id,
        sequence: 0,
        stamp_ns: 0,
        distance_to_stop_m: 20.0,
        speed_mps: 4.5,
        lane: 0,
        road: Some(wire::RoadGeometry {
            lanes: 4,
            lane_width_m: 3.5,
            crosswalk_width_m: 3.0,
        }),
        state_code: "CA".into(),
        pedestrians: vec![wire::PedestrianTrack {
            id: 7,
            lateral_position_m: -1.0,
            lateral_velocity_mps: 1.2,
        }],
    }
}

fn perception_to_command(c: &mut Criterion) {
    let settings = shipped_settings();
    let fleet = Fleet::new(FleetLimits::default());
    let mut perception = yielding_perception("veh-0042".into());
    let mut t = 0u64;
    c.bench_function("perception_to_command/decode_step_encode", |b| {
        b.iter_batched(
            || {
                perception.sequence += 1;
                t += 20_000_000;
                let now = Now {
                    mono_ns: t,
                    wall_ns: t,
                };
                (perception.encode_to_vec(), now)
            },
            |(payload, now)| match fleet.on_perception(
                "veh-0042",
                black_box(&payload),
                &settings,
                now,
            ) {
                PerceptionOutcome::Applied(decision) => black_box(decision.command.encode_to_vec()),
                other => panic!("{other:?}"),
            },
            criterion::BatchSize::SmallInput,
        )
    });
}

/// A batch source's fleet in turn: each perception (decoded, as a `PerceptionBatch`
/// brings it) for the next of `FLEET` vehicles, stepped, its command encoded. With
/// 5,000 vehicles the fleet's state is some 19 MB, so each vehicle's is out of cache,
/// as in `bench --vehicles 5000 --keys batch`.
fn fleet_in_turn(c: &mut Criterion) {
    const FLEET: usize = 5_000;
    let settings = shipped_settings();
    let fleet = Fleet::new(FleetLimits::default());
    let mut perceptions: Vec<wire::Perception> = (0..FLEET)
        .map(|i| yielding_perception(format!("sim-{i}")))
        .collect();
    let mut next = 0usize;
    let mut t = 0u64;
    c.bench_function("perception_to_command/fleet_of_5000_in_turn", |b| {
        b.iter(|| {
            let perception = &mut perceptions[next];
            next = (next + 1) % FLEET;
            perception.sequence += 1;
            t += 4_000;
            let now = Now {
                mono_ns: t,
                wall_ns: t,
            };
            match fleet.on_batched_perception(black_box(perception), &settings, now) {
                PerceptionOutcome::Applied(decision) => black_box(decision.command.encode_to_vec()),
                other => panic!("{other:?}"),
            }
        })
    });
}

criterion_group!(
    benches,
    law_step,
    fallback,
    perception_to_command,
    fleet_in_turn
);
criterion_main!(benches);
