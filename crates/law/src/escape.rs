//! The `guarded` profile's look-ahead: how close an escape (a constant acceleration) or
//! a pass (`DRIVING`'s speed control) brings the footprint to the pedestrians, each
//! walking on at its current velocity.

use super::geometry::PedestrianTrack;
use super::history::Kinematics;
use super::params::Params;
use super::scene::Scene;

/// Step of the look-ahead, s.
const LOOKAHEAD_STEP_S: f64 = 0.02;
/// How far the look-ahead goes, s.
const LOOKAHEAD_HORIZON_S: f64 = 12.0;

/// Smallest distance between the footprint and any of `pedestrians` if the vehicle,
/// from `start`, holds `accel_mps2` (stopping for good if it brakes to rest) while
/// the pedestrians, first advanced by `lead_s`, walk on at constant velocity.
pub fn clearance_m(
    scene: &Scene,
    start: Kinematics,
    accel_mps2: f64,
    pedestrians: &[PedestrianTrack],
    lead_s: f64,
) -> f64 {
    look_ahead_m(
        scene,
        start,
        pedestrians,
        lead_s,
        f64::NEG_INFINITY,
        |car| car.advance(accel_mps2, LOOKAHEAD_STEP_S),
    )
}

/// Whether a vehicle that drives on under `DRIVING`'s speed control
/// ([`Params::driving_accel_mps2`]) keeps
/// at least `margin_m` from every one of `pedestrians`: [`clearance_m`]'s look-ahead
/// with that speed control, given up at the first step closer than `margin_m`.
pub fn driving_keeps_m(
    scene: &Scene,
    start: Kinematics,
    pedestrians: &[PedestrianTrack],
    lead_s: f64,
    margin_m: f64,
    params: &Params,
) -> bool {
    // Most passes are settled by the bound, without the look-ahead's few hundred steps.
    driving_surely_clears(scene, start, pedestrians, lead_s, margin_m, params)
        || look_ahead_m(scene, start, pedestrians, lead_s, margin_m, |car| {
            car.advance(params.driving_accel_mps2(car.speed_mps), LOOKAHEAD_STEP_S)
        }) >= margin_m
}

/// Whether a vehicle driving on under `DRIVING`'s speed control surely keeps more than
/// `margin_m` from every one of `pedestrians`, judged without the look-ahead: that speed
/// control never takes it below `min(v, speed_limit)`, so its rear is past the walking
/// line by the time that speed would take it there, and until then no pedestrian,
/// walking on from `lead_s`, comes within `margin_m` of its lane-wide band. A `false`
/// says only that the look-ahead must decide.
fn driving_surely_clears(
    scene: &Scene,
    start: Kinematics,
    pedestrians: &[PedestrianTrack],
    lead_s: f64,
    margin_m: f64,
    params: &Params,
) -> bool {
    let to_go_m = start.distance_to_stop_m + scene.walking_line_m + scene.footprint.length_m;
    if to_go_m <= 0.0 {
        return true;
    }
    let slowest_mps = start.speed_mps.min(params.speed_limit_mps);
    if slowest_mps <= 0.0 {
        return false;
    }
    // The look-ahead also judges the step on which the rear passes the line.
    let end_s = lead_s + to_go_m / slowest_mps + LOOKAHEAD_STEP_S;
    let half_band_m = scene.footprint.width_m / 2.0 + margin_m;
    let (band_low_m, band_high_m) = (
        scene.footprint.centre_y_m - half_band_m,
        scene.footprint.centre_y_m + half_band_m,
    );
    pedestrians.iter().all(|ped| {
        let vy = walking_velocity_mps(scene, ped);
        let from = ped.lateral_position_m + vy * lead_s;
        let to = ped.lateral_position_m + vy * end_s;
        from.max(to) < band_low_m || from.min(to) > band_high_m
    })
}

/// A pedestrian slower than `v_walk_min` counts as standing.
fn walking_velocity_mps(scene: &Scene, ped: &PedestrianTrack) -> f64 {
    if ped.lateral_velocity_mps.abs() <= scene.min_walking_speed_mps {
        0.0
    } else {
        ped.lateral_velocity_mps
    }
}

/// The smallest distance between the footprint, moved on by `advance` each step, and the
/// pedestrians; or, as soon as one step comes closer than `give_up_below_m`, that step's.
fn look_ahead_m(
    scene: &Scene,
    start: Kinematics,
    pedestrians: &[PedestrianTrack],
    lead_s: f64,
    give_up_below_m: f64,
    mut advance: impl FnMut(Kinematics) -> Kinematics,
) -> f64 {
    if pedestrians.is_empty() {
        return f64::INFINITY;
    }
    let steps = (LOOKAHEAD_HORIZON_S / LOOKAHEAD_STEP_S) as usize;
    let mut car = start;
    let mut closest = f64::INFINITY;
    for step in 0..=steps {
        let t = lead_s + step as f64 * LOOKAHEAD_STEP_S;
        let front_x = -car.distance_to_stop_m;
        for ped in pedestrians {
            let y = ped.lateral_position_m + walking_velocity_mps(scene, ped) * t;
            // Only a distance below the closest so far changes it; most steps settle
            // that without the square root.
            if let Some(gap) =
                scene
                    .footprint
                    .distance_to_point_below_m(front_x, scene.walking_line_m, y, closest)
            {
                closest = gap;
            }
        }
        if closest < give_up_below_m {
            break;
        }
        // Once the rear is past the walking line the vehicle only draws away.
        if front_x - scene.footprint.length_m > scene.walking_line_m {
            break;
        }
        car = advance(car);
    }
    closest
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::RoadGeometry;
    use crate::params::ControllerParams;
    use crate::rule::RightOfWayRule;

    #[test]
    fn spec_example_speeding_up_meets_the_pedestrian_braking_does_not() {
        // SPEC section 5: experimental parameters, lane 0, same side, 1.0 s gap.
        let params = ControllerParams::EXPERIMENTAL.validate().unwrap();
        let scene = Scene::new(
            &RoadGeometry::TWO_LANES,
            0,
            &RightOfWayRule::CONSERVATIVE,
            &params,
        );
        let start = Kinematics {
            distance_to_stop_m: 2.0,
            speed_mps: 7.0,
        };
        let ped = [PedestrianTrack {
            id: 1,
            lateral_position_m: -1.0,
            lateral_velocity_mps: 1.2,
        }];
        let coast = clearance_m(&scene, start, 0.0, &ped, 0.0);
        let speed_up = clearance_m(&scene, start, 2.0, &ped, 0.0);
        let brake = clearance_m(&scene, start, -9.0, &ped, 0.0);
        assert_eq!(coast, 0.0, "holding speed hits the pedestrian");
        assert!(
            speed_up < 1.0,
            "speeding up at a_cmf barely clears: {speed_up}"
        );
        // Braking at a_max stops 49/18 m on, 4.28 m before the crosswalk.
        let expected = 5.0 + 1.5 - (49.0 / 18.0 - 2.0);
        assert!((brake - expected).abs() < 0.1, "{brake} vs {expected}");
    }

    #[test]
    fn the_pass_bound_never_settles_a_pass_the_look_ahead_would_refuse() {
        let params = ControllerParams::SIMULATION.validate().unwrap();
        let rule = RightOfWayRule {
            obligation: crate::rule::Obligation::Yield,
            zone: crate::rule::Zone::FullRoadway,
        };
        let mut settled = 0;
        let mut looked_ahead = 0;
        for (lane, lead_s) in [(0u8, 0.0), (1, 0.0), (0, 0.5)] {
            let scene = Scene::new(&RoadGeometry::FOUR_LANES, lane, &rule, &params);
            for d in [
                -12.0, -6.0, -3.0, -1.0, 0.0, 1.0, 3.0, 6.0, 10.0, 20.0, 40.0,
            ] {
                for v in [0.0, 0.3, 1.0, 2.0, 3.0, 4.5, 6.0] {
                    for y in [-1.0, 0.0, 2.0, 5.0, 8.0, 11.0, 14.0, 15.0] {
                        for vy in [-1.5, -1.0, -0.5, -0.1, 0.0, 0.5, 1.0, 1.5] {
                            let start = Kinematics {
                                distance_to_stop_m: d,
                                speed_mps: v,
                            };
                            let ped = [PedestrianTrack {
                                id: 1,
                                lateral_position_m: y,
                                lateral_velocity_mps: vy,
                            }];
                            let margin = params.min_clearance_m;
                            let keeps =
                                driving_keeps_m(&scene, start, &ped, lead_s, margin, &params);
                            let looked = look_ahead_m(
                                &scene,
                                start,
                                &ped,
                                lead_s,
                                f64::NEG_INFINITY,
                                |car| {
                                    let accel = params.driving_accel_mps2(car.speed_mps);
                                    car.advance(accel, LOOKAHEAD_STEP_S)
                                },
                            );
                            assert_eq!(
                                keeps,
                                looked >= margin,
                                "lane {lane} lead {lead_s} d {d} v {v} y {y} vy {vy}"
                            );
                            // A rear already past the walking line only draws away: the
                            // bound says so, the look-ahead measures the gap it starts at.
                            let past = -d - scene.footprint.length_m > scene.walking_line_m;
                            if past {
                                assert!(driving_surely_clears(
                                    &scene, start, &ped, lead_s, margin, &params
                                ));
                            } else if driving_surely_clears(
                                &scene, start, &ped, lead_s, margin, &params,
                            ) {
                                settled += 1;
                                assert!(
                                    looked > margin,
                                    "lane {lane} lead {lead_s} d {d} v {v} y {y} vy {vy}: {looked}"
                                );
                            } else {
                                looked_ahead += 1;
                            }
                        }
                    }
                }
            }
        }
        // The bound is there to spare the look-ahead: it settles most cases it can.
        assert!(
            settled > 1_000 && looked_ahead > 1_000,
            "{settled} {looked_ahead}"
        );
    }
}
