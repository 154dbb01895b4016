//! The law, the vehicle's command follower and a point-mass vehicle in a closed loop,
//! with most commands lost on the way (SPEC sections 5.5, 8.17 and 8.19): a vehicle
//! passing ahead of a pedestrian on time advantage, whose commands arrive one in `k`,
//! never reaches her.

use crosswalk_law::{
    step_in_place, Cause, CommandFollower, ControllerParams, ControllerState, Footprint, Inputs,
    Kinematics, Obligation, Params, PedestrianTrack, ReceivedCommand, RightOfWayRule, RoadGeometry,
    Zone,
};

const YIELD_FULL: RightOfWayRule = RightOfWayRule {
    obligation: Obligation::Yield,
    zone: Zone::FullRoadway,
};
const MS: u64 = 1_000_000;
/// The controller's command horizon (its default).
const HORIZON_NS: u64 = 200 * MS;
/// Perceptions at 20 Hz, the plant at 100 Hz.
const PERCEPTION_EVERY: u64 = 5;
const PLANT_STEP_S: f64 = 0.01;

struct Crossing {
    road: RoadGeometry,
    ego_lane: u8,
    /// The pedestrian steps off from the far curb (else the near one).
    far_side: bool,
    walking_speed_mps: f64,
    /// Where the vehicle is, at the speed limit, when she steps off.
    distance_to_stop_m: f64,
}

struct Outcome {
    /// The smallest distance between the footprint and the pedestrian, m.
    closest_m: f64,
    /// The law's first decision was to pass ahead of her on time advantage.
    passed_on_time_advantage: bool,
}

/// The crossing with the `i`-th command (from 1) delivered when `delivered(i)`, at once.
fn cross(params: &Params, crossing: &Crossing, delivered: impl Fn(u64) -> bool) -> Outcome {
    let p = params.get();
    let road = crossing.road;
    let footprint = Footprint {
        length_m: p.vehicle_length_m,
        width_m: p.vehicle_width_m,
        centre_y_m: road.lane_centre_m(crossing.ego_lane),
    };
    let walking_line_m = road.walking_line_x_m(p.stop_offset_m);
    let (mut y, vy) = if crossing.far_side {
        (road.roadway_width_m(), -crossing.walking_speed_mps)
    } else {
        (0.0, crossing.walking_speed_mps)
    };
    let mut vehicle = Kinematics {
        distance_to_stop_m: crossing.distance_to_stop_m,
        speed_mps: p.speed_limit_mps,
    };
    let mut law = ControllerState::new();
    let mut follower = CommandFollower::new(HORIZON_NS);
    let mut sequence = 0;
    let mut closest = f64::INFINITY;
    let mut passed_on_time_advantage = false;
    for step in 0..3_000u64 {
        let now_ns = step * 10 * MS;
        if step % PERCEPTION_EVERY == 0 {
            let pedestrians = [PedestrianTrack {
                id: 1,
                lateral_position_m: y,
                lateral_velocity_mps: vy,
            }];
            let inputs = Inputs {
                stamp_ns: now_ns,
                distance_to_stop_m: vehicle.distance_to_stop_m,
                speed_mps: vehicle.speed_mps,
                ego_lane: crossing.ego_lane,
                road,
                pedestrians: &pedestrians,
                input_stale: false,
                rejected: None,
                perception_age_s: 0.0,
            };
            let command = step_in_place(&mut law, &inputs, params, &YIELD_FULL);
            let fallback = law.fallback(HORIZON_NS, &road, params);
            if sequence == 0 {
                passed_on_time_advantage = command.reason.cause == Cause::TimeAdvantage;
            }
            sequence += 1;
            if delivered(sequence) {
                let valid_until_ns = now_ns + HORIZON_NS;
                follower.receive(
                    ReceivedCommand {
                        sequence,
                        accel_mps2: command.accel_mps2,
                        mode: command.mode,
                        valid_until_ns: Some(valid_until_ns),
                        fallback: Some((fallback, valid_until_ns + fallback.duration_ns)),
                    },
                    now_ns,
                );
            }
        }
        let accel = follower
            .apply(now_ns, Some(vehicle), params)
            .accel_mps2
            .clamp(-p.max_accel_mps2, p.full_throttle_accel_mps2);
        vehicle = vehicle.advance(accel, PLANT_STEP_S);
        y += vy * PLANT_STEP_S;
        let front_x_m = -vehicle.distance_to_stop_m;
        closest = closest.min(footprint.distance_to_point_m(front_x_m, walking_line_m, y));
        let rear_past = front_x_m - footprint.length_m > walking_line_m;
        let off_the_road = !(-1.0..=road.roadway_width_m() + 1.0).contains(&y);
        if rear_past || off_the_road {
            break;
        }
    }
    Outcome {
        closest_m: closest,
        passed_on_time_advantage,
    }
}

/// Every crossing the test tries: both tables, each of the ego direction's lanes, both
/// curbs, the vehicle near and far when she steps off, slow and brisk pedestrians.
fn crossings() -> Vec<(&'static str, Params, Crossing)> {
    let tables = [
        (
            "simulation",
            ControllerParams::SIMULATION,
            RoadGeometry::FOUR_LANES,
            &[0u8, 1][..],
        ),
        (
            "experimental",
            ControllerParams::EXPERIMENTAL,
            RoadGeometry::TWO_LANES,
            &[0u8][..],
        ),
    ];
    let mut crossings = Vec::new();
    for (name, table, road, lanes) in tables {
        let params = table.validate().unwrap();
        for &ego_lane in lanes {
            for far_side in [true, false] {
                for distance_to_stop_m in [6.0, 8.0, 9.2, 11.0, 14.0, 20.0] {
                    for walking_speed_mps in [0.9, 1.06, 1.3, 1.5] {
                        let crossing = Crossing {
                            road,
                            ego_lane,
                            far_side,
                            walking_speed_mps,
                            distance_to_stop_m,
                        };
                        crossings.push((name, params, crossing));
                    }
                }
            }
        }
    }
    crossings
}

#[test]
fn a_vehicle_whose_commands_are_mostly_lost_never_reaches_the_pedestrian() {
    // Every command while the pass is decided (before `from`), then one in `k`: up to
    // 1.5 s between commands, each valid for 0.2 s.
    let losses: Vec<(u64, u64, u64)> = [1u64, 10, 20, 40]
        .into_iter()
        .flat_map(|from| {
            [2u64, 4, 8, 15, 30]
                .into_iter()
                .flat_map(move |k| (0..k).step_by(3).map(move |phase| (from, k, phase)))
        })
        .collect();
    let mut tried = 0;
    let mut passes = 0;
    for (table, params, crossing) in crossings() {
        let all = cross(&params, &crossing, |_| true);
        for &(from, k, phase) in &losses {
            let lossy = cross(&params, &crossing, |i| i < from || i % k == phase);
            tried += 1;
            passes += usize::from(lossy.passed_on_time_advantage);
            assert!(
                lossy.closest_m > 0.0,
                "{table} table, lane {}, far side {}, d {} m, pedestrian at {} m/s: with one \
                 command in {k} from the {from}th (phase {phase}) it reached her; with every \
                 command it keeps {:.2} m",
                crossing.ego_lane,
                crossing.far_side,
                crossing.distance_to_stop_m,
                crossing.walking_speed_mps,
                all.closest_m
            );
        }
    }
    // Passes ahead of her are what lost commands put at risk: many crossings begin so.
    assert!(tried > 5_000, "{tried}");
    assert!(passes * 6 > tried, "{passes} passes in {tried}");
}
