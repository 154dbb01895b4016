//! Properties of the law over generated inputs (proptest).

use crosswalk_law::{
    step, step_in_place, ControllerParams, ControllerState, DecisionProfile, FallbackKind, Inputs,
    Kinematics, Mode, Obligation, Params, PedestrianTrack, RightOfWayRule, RoadGeometry, Zone,
};
use proptest::prelude::*;

fn decision() -> impl Strategy<Value = DecisionProfile> {
    prop_oneof![Just(DecisionProfile::Paper), Just(DecisionProfile::Guarded)]
}

fn params() -> impl Strategy<Value = Params> {
    (
        decision(),
        0.0..1.0f64,
        0.5..20.0f64,
        0.5..9.0f64,
        0.5..5.0f64,
        0.0..4.0f64,
    )
        .prop_map(|(decision, delay, limit, a_cmf, k_s, throttle_above_cmf)| {
            ControllerParams {
                decision,
                brake_delay_s: delay,
                speed_limit_mps: limit,
                comfort_accel_mps2: a_cmf,
                full_throttle_accel_mps2: (a_cmf + throttle_above_cmf)
                    .min(ControllerParams::SIMULATION.max_accel_mps2),
                speed_gain_per_s: k_s,
                ..ControllerParams::SIMULATION
            }
            .validate()
            .unwrap()
        })
}

fn rule() -> impl Strategy<Value = RightOfWayRule> {
    let obligation = prop_oneof![Just(Obligation::Stop), Just(Obligation::Yield)];
    let zone = prop_oneof![
        Just(Zone::FullRoadway),
        (any::<bool>(), 0.0..5.0f64).prop_map(|(extra_lane, extra_margin_m)| Zone::HalfRoadway {
            extra_lane,
            extra_margin_m
        }),
        (0u8..3).prop_map(|adjacent| Zone::Lanes { adjacent }),
    ];
    (obligation, zone).prop_map(|(obligation, zone)| RightOfWayRule { obligation, zone })
}

fn pedestrian() -> impl Strategy<Value = PedestrianTrack> {
    (0u64..6, -3.0..17.0f64, prop_oneof![Just(0.0), -2.0..2.0f64]).prop_map(|(id, y, vy)| {
        PedestrianTrack {
            id,
            lateral_position_m: y,
            lateral_velocity_mps: vy,
        }
    })
}

#[derive(Debug, Clone)]
struct Tick {
    dt_ms: u64,
    distance_to_stop_m: f64,
    speed_mps: f64,
    pedestrians: Vec<PedestrianTrack>,
    stale: bool,
}

fn ticks(max: usize) -> impl Strategy<Value = Vec<Tick>> {
    prop::collection::vec(
        (
            0u64..300,
            -20.0..60.0f64,
            prop_oneof![Just(0.0), 0.0..20.0f64],
            prop::collection::vec(pedestrian(), 0..4),
            prop::bool::weighted(0.05),
        )
            .prop_map(|(dt_ms, d, v, pedestrians, stale)| Tick {
                dt_ms,
                distance_to_stop_m: d,
                speed_mps: v,
                pedestrians,
                stale,
            }),
        1..max,
    )
}

fn inputs<'a>(stamp_ns: u64, tick: &'a Tick, ego_lane: u8) -> Inputs<'a> {
    Inputs {
        stamp_ns,
        distance_to_stop_m: tick.distance_to_stop_m,
        speed_mps: tick.speed_mps,
        ego_lane,
        road: RoadGeometry::FOUR_LANES,
        pedestrians: &tick.pedestrians,
        input_stale: tick.stale,
        rejected: None,
        perception_age_s: 0.0,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn every_command_is_finite_and_within_the_tyre_and_throttle_limits(
        p in params(), r in rule(), lane in 0u8..2, seq in ticks(40)
    ) {
        let mut state = ControllerState::new();
        let mut stamp = 0u64;
        let delay_ns = (p.brake_delay_s * 1e9) as u64;
        let mut issued: Vec<(u64, f64)> = Vec::new();
        for tick in &seq {
            stamp += tick.dt_ms * 1_000_000;
            let c = step_in_place(&mut state, &inputs(stamp, tick, lane), &p, &r);
            prop_assert!(c.accel_mps2.is_finite());
            prop_assert!(c.accel_mps2 >= -p.max_accel_mps2);
            prop_assert!(c.accel_mps2 <= p.full_throttle_accel_mps2, "beyond full throttle: {c:?}");
            // At rest, with nothing in flight that will set it rolling before this
            // command acts: neither the command acting now (the last issued a delay ago
            // or earlier) nor any issued since (SPEC section 8.10).
            let acting_from = issued
                .iter()
                .rposition(|&(at, _)| at + delay_ns <= stamp)
                .unwrap_or(0);
            let rolling = issued[acting_from..].iter().any(|&(_, accel)| accel > 0.0);
            if !tick.stale && tick.speed_mps == 0.0 && !rolling {
                prop_assert!(c.accel_mps2 >= 0.0, "told a stopped vehicle to reverse: {c:?}");
            }
            issued.push((stamp, c.accel_mps2));
            if tick.stale {
                prop_assert_eq!(c.mode, Mode::FailSafe);
            }
        }
    }

    #[test]
    fn step_is_deterministic_bit_for_bit(
        p in params(), r in rule(), lane in 0u8..2, seq in ticks(30)
    ) {
        let mut a = ControllerState::new();
        let mut b = ControllerState::new();
        let mut stamp = 0u64;
        for tick in &seq {
            stamp += tick.dt_ms * 1_000_000;
            let input = inputs(stamp, tick, lane);
            let (next_a, ca) = step(&a, &input, &p, &r);
            let (next_b, cb) = step(&b, &input, &p, &r);
            prop_assert_eq!(ca.accel_mps2.to_bits(), cb.accel_mps2.to_bits());
            prop_assert_eq!(ca.mode, cb.mode);
            prop_assert_eq!(format!("{:?}", ca.reason), format!("{:?}", cb.reason));
            prop_assert_eq!(format!("{next_a:?}"), format!("{next_b:?}"));
            // `step` leaves its input state untouched.
            let (again, cc) = step(&a, &input, &p, &r);
            prop_assert_eq!(cc.accel_mps2.to_bits(), ca.accel_mps2.to_bits());
            prop_assert_eq!(format!("{again:?}"), format!("{next_a:?}"));
            a = next_a;
            b = next_b;
        }
    }

    #[test]
    fn a_vehicle_that_loses_its_commands_and_follows_the_contract_stops_short_or_clears(
        p in params(), r in rule(), lane in 0u8..2, seq in ticks(20), horizon_ms in 20u64..1000
    ) {
        // No brake delay, so the plant acts on a command as it is issued and the last
        // tick's measurement is the whole state.
        let p = ControllerParams { brake_delay_s: 0.0, ..*p.get() }.validate().unwrap();
        let mut state = ControllerState::new();
        let mut stamp = 0u64;
        let mut last = None;
        for tick in &seq {
            stamp += tick.dt_ms * 1_000_000;
            let c = step_in_place(&mut state, &inputs(stamp, tick, lane), &p, &r);
            last = (!tick.stale).then_some((c, tick.distance_to_stop_m, tick.speed_mps));
        }
        let Some((command, d, v)) = last else { return Ok(()) };
        let horizon_ns = horizon_ms * 1_000_000;
        let fallback = state.fallback(horizon_ns, &RoadGeometry::FOUR_LANES, &p);
        prop_assert!(fallback.accel_mps2.is_finite());
        prop_assert!(fallback.accel_mps2.abs() <= p.max_accel_mps2 + 1e-12, "{fallback:?}");
        let onset = Kinematics { distance_to_stop_m: d, speed_mps: v }
            .advance(command.accel_mps2, horizon_ms as f64 * 1e-3);
        let end = onset.advance(fallback.accel_mps2, fallback.duration_ns as f64 * 1e-9);
        match fallback.kind {
            FallbackKind::Stop if fallback.duration_ns > 0 => {
                prop_assert!(end.speed_mps <= 1e-9, "still moving: {onset:?} -> {end:?}, {fallback:?}");
                let stoppable_within = |room_m: f64| {
                    room_m > 0.0 && onset.speed_mps.powi(2) / (2.0 * room_m) <= p.max_accel_mps2
                };
                let d = onset.distance_to_stop_m;
                let buffer_m = p.stop_offset_m - 0.3f64.min(p.stop_offset_m / 2.0);
                if command.mode == Mode::HardBraking || command.mode == Mode::FailSafe {
                    // It aims into the buffer, or brakes as hard as it can.
                } else if stoppable_within(d) {
                    prop_assert!(end.distance_to_stop_m >= -1e-6, "past the stopping point: {onset:?} -> {end:?}, {fallback:?}");
                } else if stoppable_within(d + buffer_m) {
                    prop_assert!(end.distance_to_stop_m >= -buffer_m - 1e-6, "into the crosswalk: {onset:?} -> {end:?}, {fallback:?}");
                }
            }
            FallbackKind::Stop => prop_assert!(onset.speed_mps <= 0.0, "{onset:?} {fallback:?}"),
            FallbackKind::Clear => {
                let clear_m = p.stop_offset_m + RoadGeometry::FOUR_LANES.crosswalk_width_m + p.vehicle_length_m;
                prop_assert!(end.distance_to_stop_m <= -clear_m + 1e-6, "not clear: {onset:?} -> {end:?}, {fallback:?}");
            }
        }
    }

    #[test]
    fn without_pedestrians_the_speed_converges_to_the_limit_within_comfort(
        p in params(), v0 in 0.0..30.0f64
    ) {
        let mut state = ControllerState::new();
        let mut car = Kinematics { distance_to_stop_m: 1000.0, speed_mps: v0 };
        let rule = RightOfWayRule::CONSERVATIVE;
        let dt = 0.01;
        // Actuation delay of the plant equal to the law's.
        let delay_steps = (p.brake_delay_s / dt).round() as usize;
        let mut in_flight = std::collections::VecDeque::from(vec![0.0; delay_steps]);
        let seconds = 5.0 + (v0 - p.speed_limit_mps).abs() / p.comfort_accel_mps2 + 10.0 / p.speed_gain_per_s;
        let steps = (seconds / dt) as u64;
        for k in 0..steps {
            let input = Inputs {
                stamp_ns: k * 10_000_000,
                distance_to_stop_m: car.distance_to_stop_m,
                speed_mps: car.speed_mps,
                ego_lane: 0,
                road: RoadGeometry::FOUR_LANES,
                pedestrians: &[],
                input_stale: false,
                rejected: None,
                perception_age_s: 0.0,
            };
            let c = step_in_place(&mut state, &input, &p, &rule);
            prop_assert_eq!(c.mode, Mode::Driving);
            prop_assert!(c.accel_mps2.abs() <= p.comfort_accel_mps2 + 1e-12);
            in_flight.push_back(c.accel_mps2);
            let acting = in_flight.pop_front().unwrap_or(0.0);
            car = car.advance(acting, dt);
        }
        prop_assert!(
            (car.speed_mps - p.speed_limit_mps).abs() < 0.05,
            "ended at {} for a limit of {}", car.speed_mps, p.speed_limit_mps
        );
    }
}
