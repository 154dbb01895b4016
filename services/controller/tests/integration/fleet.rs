//! The service's per-vehicle logic without the network: wire bytes in, the command and
//! mode change to publish out, with the clocks driven by the test.

use std::sync::Arc;

use crosswalk_controller::fleet::{Fleet, FleetLimits, Now, PerceptionOutcome};
use crosswalk_controller::settings::Settings;
use crosswalk_law::rule_table::{RuleTable, StateCode};
use crosswalk_law::{ControllerParams, InputField, Obligation, RightOfWayRule, Zone};
use crosswalk_proto::{self as wire, Message};

const MS: u64 = 1_000_000;

fn settings() -> Settings {
    Settings::new(
        Arc::new(RuleTable::shipped()),
        ControllerParams::SIMULATION.validate().unwrap(),
    )
}

fn now(ms: u64) -> Now {
    Now {
        mono_ns: ms * MS,
        wall_ns: 1_800_000_000_000_000_000 + ms * MS,
    }
}

fn perception(vehicle: &str, seq: u64, d: f64, v: f64, peds: &[(f64, f64)]) -> wire::Perception {
    wire::Perception {
        vehicle_id: vehicle.into(),
        sequence: seq,
        stamp_ns: 1_800_000_000_000_000_000 + seq * 20 * MS,
        distance_to_stop_m: d,
        speed_mps: v,
        lane: 0,
        road: Some(wire::RoadGeometry {
            lanes: 4,
            lane_width_m: 3.5,
            crosswalk_width_m: 3.0,
        }),
        state_code: "CA".into(),
        pedestrians: peds
            .iter()
            .enumerate()
            .map(|(i, &(y, vy))| wire::PedestrianTrack {
                id: i as u64 + 1,
                lateral_position_m: y,
                lateral_velocity_mps: vy,
            })
            .collect(),
    }
}

fn applied(outcome: PerceptionOutcome) -> crosswalk_controller::fleet::Decision {
    match outcome {
        PerceptionOutcome::Applied(decision) => decision,
        other => panic!("expected Applied, got {other:?}"),
    }
}

fn mode(decision: &crosswalk_controller::fleet::Decision) -> wire::Mode {
    decision.command.mode()
}

#[test]
fn a_perception_is_answered_with_a_command_for_every_mode() {
    let fleet = Fleet::new(FleetLimits::default());
    let s = settings();
    let cases = [
        ("drive", 30.0, 4.5, vec![], wire::Mode::Driving),
        ("yield", 20.0, 4.5, vec![(-1.0, 1.2)], wire::Mode::Yielding),
        (
            "brake",
            3.0,
            4.5,
            vec![(-1.0, 1.2)],
            wire::Mode::HardBraking,
        ),
        // Guarded, far-side pedestrian, too close to stop: speeding up clears it.
        ("speed", 1.0, 4.5, vec![(7.0, -1.2)], wire::Mode::SpeedUp),
    ];
    for (id, d, v, peds, expected) in cases {
        let bytes = perception(id, 1, d, v, &peds).encode_to_vec();
        let decision = applied(fleet.on_perception(id, &bytes, &s, now(0)));
        assert_eq!(decision.command.vehicle_id, id);
        assert_eq!(decision.command.perception_sequence, 1);
        assert_eq!(decision.command.sequence, 1);
        assert_eq!(mode(&decision), expected, "{id}");
        let change = decision.mode_change.as_ref();
        if expected == wire::Mode::Driving {
            assert!(change.is_none());
        } else {
            let change = change.expect("mode change");
            assert_eq!(change.from_mode(), wire::Mode::Driving);
            assert_eq!(change.to_mode(), expected);
            let reason = change.reason.as_ref().unwrap();
            assert_eq!(reason.state_code, "CA");
            assert_eq!(reason.obligation, "yield");
            assert_eq!(reason.zone, "full_roadway");
            assert_eq!(reason.pedestrian_id, Some(1));
            assert!(!reason.cause.is_empty());
        }
    }
    assert_eq!(fleet.len(), 4);
}

#[test]
fn older_and_repeated_sequences_are_dropped_without_a_command() {
    let fleet = Fleet::new(FleetLimits::default());
    let s = settings();
    applied(fleet.on_perception(
        "v",
        &perception("v", 5, 30.0, 4.5, &[]).encode_to_vec(),
        &s,
        now(0),
    ));
    for seq in [5, 4, 0] {
        let outcome = fleet.on_perception(
            "v",
            &perception("v", seq, 30.0, 4.5, &[]).encode_to_vec(),
            &s,
            now(10),
        );
        assert_eq!(
            outcome,
            PerceptionOutcome::OutOfOrder {
                last_applied: 5,
                received: seq
            }
        );
    }
    let decision = applied(fleet.on_perception(
        "v",
        &perception("v", 6, 30.0, 4.5, &[]).encode_to_vec(),
        &s,
        now(20),
    ));
    assert_eq!(decision.command.sequence, 2);
    assert_eq!(decision.command.perception_sequence, 6);
}

fn rejected(
    outcome: PerceptionOutcome,
) -> (crosswalk_controller::fleet::Decision, InputField, bool) {
    match outcome {
        PerceptionOutcome::Rejected {
            decision,
            field,
            log,
        } => (decision, field, log),
        other => panic!("expected Rejected, got {other:?}"),
    }
}

#[test]
fn bad_messages_put_the_vehicle_in_fail_safe_naming_the_field() {
    let s = settings();
    let good = perception("v", 1, 30.0, 4.5, &[]);
    let mut nan = good.clone();
    nan.speed_mps = f64::NAN;
    let mut negative = good.clone();
    negative.speed_mps = -3.0;
    let mut infinite = good.clone();
    infinite.distance_to_stop_m = f64::INFINITY;
    let mut other_vehicle = good.clone();
    other_vehicle.vehicle_id = "someone-else".into();
    let mut unknown_state = good.clone();
    unknown_state.state_code = "ZZ".into();
    let mut crowd = good.clone();
    crowd.pedestrians = (0..33)
        .map(|i| wire::PedestrianTrack {
            id: i,
            lateral_position_m: -1.0,
            lateral_velocity_mps: 0.0,
        })
        .collect();
    let mut no_road = good.clone();
    no_road.road = None;
    let mut huge_lane = good.clone();
    huge_lane.lane = 70_000;
    let cases: Vec<(Vec<u8>, InputField)> = vec![
        (vec![0xff, 0xff, 0xff], InputField::Payload),
        (b"{\"speed_mps\": 3}".to_vec(), InputField::Payload),
        (nan.encode_to_vec(), InputField::SpeedMps),
        (negative.encode_to_vec(), InputField::SpeedMps),
        (infinite.encode_to_vec(), InputField::DistanceToStopM),
        (other_vehicle.encode_to_vec(), InputField::VehicleId),
        (unknown_state.encode_to_vec(), InputField::StateCode),
        (crowd.encode_to_vec(), InputField::PedestrianCount),
        (no_road.encode_to_vec(), InputField::RoadLanes),
        (huge_lane.encode_to_vec(), InputField::EgoLane),
    ];
    for (i, (bytes, expected)) in cases.into_iter().enumerate() {
        let fleet = Fleet::new(FleetLimits::default());
        applied(fleet.on_perception(
            "v",
            &perception("v", 0, 30.0, 4.5, &[]).encode_to_vec(),
            &s,
            now(0),
        ));
        let mut bytes = bytes;
        // Give every decodable case a fresh sequence so it is not dropped as old.
        if let Ok(mut p) = wire::Perception::decode(bytes.as_slice()) {
            p.sequence = 10 + i as u64;
            bytes = p.encode_to_vec();
        }
        let (decision, field, log) = rejected(fleet.on_perception("v", &bytes, &s, now(20)));
        assert_eq!(field, expected);
        assert!(log);
        assert_eq!(mode(&decision), wire::Mode::FailSafe);
        assert!(decision.command.accel_mps2 <= -2.0);
        let change = decision.mode_change.expect("mode change to fail_safe");
        let reason = change.reason.unwrap();
        assert_eq!(reason.cause, "invalid_input");
        assert_eq!(reason.invalid_field, expected.as_str());
    }
}

#[test]
fn rejections_are_logged_at_most_once_per_vehicle_per_second() {
    let fleet = Fleet::new(FleetLimits::default());
    let s = settings();
    let logs: Vec<bool> = (0..30)
        .map(|i| rejected(fleet.on_perception("v", b"garbage", &s, now(i * 100))).2)
        .collect();
    assert_eq!(logs.iter().filter(|&&l| l).count(), 3);
    assert!(logs[0] && logs[10] && logs[20]);
}

#[test]
fn stale_input_fails_safe_within_one_tick_and_keeps_commanding_until_fresh_input() {
    let fleet = Fleet::new(FleetLimits::default());
    let s = settings();
    applied(fleet.on_perception(
        "v",
        &perception("v", 1, 30.0, 4.5, &[]).encode_to_vec(),
        &s,
        now(0),
    ));
    // Within the 200 ms timeout the watchdog has nothing to say.
    assert!(fleet.on_tick(&s, now(180)).0.is_empty());
    let (decisions, _) = fleet.on_tick(&s, now(200));
    assert_eq!(decisions.len(), 1);
    assert_eq!(mode(&decisions[0]), wire::Mode::FailSafe);
    let reason = decisions[0]
        .mode_change
        .as_ref()
        .unwrap()
        .reason
        .as_ref()
        .unwrap();
    assert_eq!(reason.cause, "stale_input");
    // Fail-safe commands keep flowing, without repeating the mode change.
    let (decisions, _) = fleet.on_tick(&s, now(220));
    assert_eq!(mode(&decisions[0]), wire::Mode::FailSafe);
    assert!(decisions[0].mode_change.is_none());
    assert!(decisions[0].command.accel_mps2 < 0.0);
    // Fresh valid input brings it back.
    let decision = applied(fleet.on_perception(
        "v",
        &perception("v", 2, 29.0, 4.0, &[]).encode_to_vec(),
        &s,
        now(240),
    ));
    assert_eq!(mode(&decision), wire::Mode::Driving);
    assert_eq!(
        decision.mode_change.unwrap().from_mode(),
        wire::Mode::FailSafe
    );
    assert!(fleet.on_tick(&s, now(260)).0.is_empty());
}

#[test]
fn a_vehicle_that_only_ever_sent_garbage_is_held_in_fail_safe_by_the_watchdog() {
    let fleet = Fleet::new(FleetLimits::default());
    let s = settings();
    rejected(fleet.on_perception("v", b"\x08", &s, now(0)));
    let (decisions, _) = fleet.on_tick(&s, now(20));
    assert_eq!(decisions.len(), 1);
    assert_eq!(mode(&decisions[0]), wire::Mode::FailSafe);
}

#[test]
fn silent_vehicles_are_forgotten_and_a_full_fleet_refuses_new_ones() {
    let limits = FleetLimits {
        max_vehicles: 2,
        forget_after_ns: 1_000 * MS,
        ..FleetLimits::default()
    };
    let fleet = Fleet::new(limits);
    let s = settings();
    for id in ["a", "b"] {
        applied(fleet.on_perception(
            id,
            &perception(id, 1, 30.0, 4.5, &[]).encode_to_vec(),
            &s,
            now(0),
        ));
    }
    assert_eq!(
        fleet.on_perception(
            "c",
            &perception("c", 1, 30.0, 4.5, &[]).encode_to_vec(),
            &s,
            now(0)
        ),
        PerceptionOutcome::OverCapacity
    );
    applied(fleet.on_perception(
        "a",
        &perception("a", 2, 30.0, 4.5, &[]).encode_to_vec(),
        &s,
        now(900),
    ));
    let (_, forgotten) = fleet.on_tick(&s, now(1_000));
    assert_eq!(forgotten, vec!["b".to_owned()]);
    assert_eq!(fleet.len(), 1);
    assert!(fleet.status("b", now(1_000)).is_none());
    applied(fleet.on_perception(
        "c",
        &perception("c", 1, 30.0, 4.5, &[]).encode_to_vec(),
        &s,
        now(1_000),
    ));
}

#[test]
fn a_rule_change_changes_the_next_command() {
    let fleet = Fleet::new(FleetLimits::default());
    let base = settings();
    // Opposite side, far: California (yield) passes on time advantage.
    let far = perception("v", 1, 20.0, 4.5, &[(15.0, -1.2)]);
    assert_eq!(
        mode(&applied(fleet.on_perception(
            "v",
            &far.encode_to_vec(),
            &base,
            now(0)
        ))),
        wire::Mode::Driving
    );
    let stop = base.with_rule(
        StateCode::parse("CA").unwrap(),
        RightOfWayRule {
            obligation: Obligation::Stop,
            zone: Zone::FullRoadway,
        },
        1,
    );
    let mut next = far.clone();
    next.sequence = 2;
    let decision = applied(fleet.on_perception("v", &next.encode_to_vec(), &stop, now(20)));
    assert_eq!(mode(&decision), wire::Mode::Yielding);
    assert_eq!(
        decision.mode_change.unwrap().reason.unwrap().obligation,
        "stop"
    );
}

#[test]
fn status_and_summaries_report_mode_age_and_last_command() {
    let fleet = Fleet::new(FleetLimits::default());
    let s = settings();
    let sent_to_b = applied(fleet.on_perception(
        "b",
        &perception("b", 1, 20.0, 4.5, &[(-1.0, 1.2)]).encode_to_vec(),
        &s,
        now(0),
    ))
    .command;
    applied(fleet.on_perception(
        "a",
        &perception("a", 1, 30.0, 4.5, &[]).encode_to_vec(),
        &s,
        now(0),
    ));
    let status = fleet.status("b", now(50)).unwrap();
    assert_eq!(status.mode(), wire::Mode::Yielding);
    assert_eq!(status.perception_age_ns, 50 * MS);
    // The command as it was sent, id, sequences, stamp and all.
    assert_eq!(status.last_command.as_ref(), Some(&sent_to_b));
    assert_eq!(sent_to_b.vehicle_id, "b");
    assert_eq!(sent_to_b.sequence, 1);
    assert_eq!(sent_to_b.perception_sequence, 1);
    assert_eq!(sent_to_b.stamp_ns, now(0).wall_ns);
    assert_eq!(sent_to_b.mode(), wire::Mode::Yielding);
    assert_eq!(status.reason.unwrap().cause, "comfortable_stop_possible");
    let all = fleet.summaries(now(50));
    assert_eq!(
        all.iter()
            .map(|v| v.vehicle_id.as_str())
            .collect::<Vec<_>>(),
        ["a", "b"]
    );
    assert_eq!(all[1].state_code.as_deref(), Some("CA"));
    assert_eq!(all[1].last_accel_mps2, Some(sent_to_b.accel_mps2));
    assert!(fleet.status("nobody", now(50)).is_none());
}

#[test]
fn every_command_says_until_when_it_holds_on_the_vehicles_clock_and_what_comes_after() {
    let fleet = Fleet::new(FleetLimits {
        command_horizon_ns: 300 * MS,
        ..FleetLimits::default()
    });
    let s = settings();
    // The vehicle's clock is its perceptions' stamps, far from the service's clocks.
    let sent = perception("v", 1, 20.0, 4.5, &[(-1.0, 1.2)]);
    let stamp = sent.stamp_ns;
    let decision = applied(fleet.on_perception("v", &sent.encode_to_vec(), &s, now(1000)));
    assert_eq!(mode(&decision), wire::Mode::Yielding);
    let command = &decision.command;
    assert_eq!(command.valid_until_ns, stamp + 300 * MS);
    let fallback = command.fallback.as_ref().expect("a fallback");
    assert_eq!(fallback.kind(), wire::FallbackKind::Stop);
    // Yielding at 20 m, holding 4.5 m/s for 300 ms: it stops at the stopping point.
    let d = 20.0 - 4.5 * 0.3;
    let decel = 4.5 * 4.5 / (2.0 * d);
    assert!((fallback.accel_mps2 + decel).abs() < 1e-9, "{fallback:?}");
    let stop_ns = (4.5 / decel * 1e9).ceil() as u64;
    assert_eq!(fallback.until_ns, command.valid_until_ns + stop_ns);

    // Too close to stop, a far-side pedestrian: the committed speed-up clears it.
    let sent = perception("w", 1, 1.0, 4.5, &[(7.0, -1.2)]);
    let decision = applied(fleet.on_perception("w", &sent.encode_to_vec(), &s, now(1000)));
    assert_eq!(mode(&decision), wire::Mode::SpeedUp);
    let fallback = decision.command.fallback.unwrap();
    assert_eq!(fallback.kind(), wire::FallbackKind::Clear);
    assert_eq!(fallback.accel_mps2, decision.command.accel_mps2);

    // The watchdog's fail-safe commands carry the vehicle's clock on by the service's.
    let (decisions, _) = fleet.on_tick(&s, now(1250));
    let command = &decisions
        .iter()
        .find(|d| d.vehicle_id() == "v")
        .unwrap()
        .command;
    assert_eq!(command.mode(), wire::Mode::FailSafe);
    assert_eq!(command.valid_until_ns, stamp + 250 * MS + 300 * MS);
    let fallback = command.fallback.as_ref().unwrap();
    assert_eq!(fallback.kind(), wire::FallbackKind::Stop);
    assert!(fallback.accel_mps2 <= -2.0, "{fallback:?}");
}

#[test]
fn a_vehicle_never_heard_in_a_readable_perception_gets_commands_without_a_contract() {
    let fleet = Fleet::new(FleetLimits::default());
    let s = settings();
    let (decision, _, _) = rejected(fleet.on_perception("v", b"\x08", &s, now(0)));
    assert_eq!(decision.command.valid_until_ns, 0);
    assert_eq!(decision.command.fallback, None);
    // A perception that decodes anchors the clock even when its numbers are refused.
    let mut bad = perception("v", 1, f64::NAN, 4.5, &[]);
    bad.stamp_ns = 5_000 * MS;
    let (decision, _, _) = rejected(fleet.on_perception("v", &bad.encode_to_vec(), &s, now(10)));
    assert_eq!(decision.command.valid_until_ns, 5_200 * MS);
}

#[test]
fn a_perception_that_waited_in_the_queue_is_valid_from_its_arrival_not_its_decision() {
    let fleet = Fleet::new(FleetLimits::default());
    let s = settings();
    let sent = perception("v", 1, 20.0, 4.5, &[]);
    // Received at 1,000 ms, decided at 1,030 ms: the vehicle's clock has run 30 ms since
    // its stamp, and the command holds 200 ms from there, not from the decision.
    let decision = applied(fleet.on_queued_perception("v", Some(&sent), &s, now(1030), 1000 * MS));
    assert_eq!(
        decision.command.valid_until_ns,
        sent.stamp_ns + 30 * MS + 200 * MS
    );
}

#[test]
fn a_refused_vehicle_is_told_so_and_brakes_on_its_own_at_once() {
    use crosswalk_law::{CommandFollower, Kinematics, Mode, Source};
    let fleet = Fleet::new(FleetLimits::default());
    let s = settings();
    let sent = perception("new", 4, 12.0, 6.0, &[(-1.0, 1.2)]);
    let refusal = fleet.refusal("new", Some(&sent), &s, now(1030), 1000 * MS);
    assert_eq!(refusal.refusal(), wire::Refusal::Overload);
    assert_eq!(refusal.mode(), wire::Mode::FailSafe);
    assert_eq!((refusal.sequence, refusal.perception_sequence), (0, 4));
    assert_eq!(refusal.valid_until_ns, sent.stamp_ns + 30 * MS);
    assert_eq!(refusal.fallback, None);
    // What the vehicle's own brake would do: a_cmf, since stopping at the stopping point
    // needs only 6²/(2·12) = 1.5 m/s².
    assert_eq!(refusal.accel_mps2, -s.params().comfort_accel_mps2);
    assert!(fleet.is_empty(), "a refused vehicle gets no state");

    // The vehicle's follower, on its own clock, goes to its fail-safe brake at once.
    let mut follower = CommandFollower::new(200 * MS);
    let received = crosswalk_bus::wire::received_command(&refusal).unwrap();
    follower.receive(received, sent.stamp_ns + 35 * MS);
    let own = Some(Kinematics {
        distance_to_stop_m: 11.8,
        speed_mps: 6.0,
    });
    let now_applied = follower.apply(sent.stamp_ns + 35 * MS, own, s.params());
    assert_eq!(
        (now_applied.source, now_applied.mode),
        (Source::FailSafe, Mode::FailSafe)
    );
    // Once served, the controller's first command supersedes the refusal.
    let decision = applied(fleet.on_perception("new", &sent.encode_to_vec(), &s, now(1500)));
    let taken = follower.receive(
        crosswalk_bus::wire::received_command(&decision.command).unwrap(),
        sent.stamp_ns + 40 * MS,
    );
    assert_eq!(taken, crosswalk_law::Receipt::Taken);
}

#[test]
fn with_stamps_on_a_shared_clock_the_law_is_given_each_perceptions_age() {
    // 5.4 m before the stopping point at 4.5 m/s, a pedestrian stepping off: fresh, a
    // comfortable stop still fits (d_cmf = 5.06 m); 150 ms old, the car is 0.68 m
    // further on than the perception says, and only hard braking stops it.
    let s = settings();
    let peds = [(-1.0, 1.2)];
    let message = perception("v", 1, 5.4, 4.5, &peds).encode_to_vec();
    let stamped_at_ms = 20;
    let fresh = Fleet::new(FleetLimits::default());
    let decision = applied(fresh.on_perception("v", &message, &s, now(stamped_at_ms + 150)));
    assert_eq!(mode(&decision), wire::Mode::Yielding);

    let aged = Fleet::new(FleetLimits {
        age_from_stamps: true,
        ..FleetLimits::default()
    });
    let decision = applied(aged.on_perception("v", &message, &s, now(stamped_at_ms + 150)));
    assert_eq!(mode(&decision), wire::Mode::HardBraking);
    // Received the instant it was stamped, it is fresh.
    let at_once = Fleet::new(FleetLimits {
        age_from_stamps: true,
        ..FleetLimits::default()
    });
    let decision = applied(at_once.on_perception("v", &message, &s, now(stamped_at_ms)));
    assert_eq!(mode(&decision), wire::Mode::Yielding);

    // A second old: too old to act on, refused naming its age.
    let late = Fleet::new(FleetLimits {
        age_from_stamps: true,
        ..FleetLimits::default()
    });
    let (decision, field, _) =
        rejected(late.on_perception("v", &message, &s, now(stamped_at_ms + 1_000)));
    assert_eq!(field, InputField::PerceptionAgeS);
    assert_eq!(mode(&decision), wire::Mode::FailSafe);
}
