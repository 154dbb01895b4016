//! The `guarded` profile's look-ahead: how close a constant-acceleration escape brings
//! the footprint to the pedestrians, each walking on at its current velocity.

use super::geometry::PedestrianTrack;
use super::history::Kinematics;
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
            let vy = if ped.lateral_velocity_mps.abs() <= scene.min_walking_speed_mps {
                0.0
            } else {
                ped.lateral_velocity_mps
            };
            let y = ped.lateral_position_m + vy * t;
            let gap = scene
                .footprint
                .distance_to_point_m(front_x, scene.walking_line_m, y);
            closest = closest.min(gap);
        }
        // Once the rear is past the walking line the vehicle only draws away.
        if front_x - scene.footprint.length_m > scene.walking_line_m {
            break;
        }
        car = car.advance(accel_mps2, LOOKAHEAD_STEP_S);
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
}
