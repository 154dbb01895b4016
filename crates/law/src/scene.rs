//! Who matters (relevance, SPEC section 2) and whether they block (time advantage,
//! SPEC section 3.2), for one tick's geometry and rule.

use super::geometry::{Footprint, PedestrianTrack, RoadGeometry};
use super::params::Params;
use super::rule::{Obligation, RightOfWayRule};

/// Below this speed the vehicle counts as stopped for the time advantage, m/s.
const STOPPED_SPEED_MPS: f64 = 1e-3;

/// The lateral layout of one tick: the zone, the roadway and the ego's lane.
#[derive(Debug, Clone, Copy)]
pub struct Scene {
    pub zone_low_m: f64,
    pub zone_high_m: f64,
    pub roadway_width_m: f64,
    pub ego_lane_low_m: f64,
    pub ego_lane_high_m: f64,
    pub min_walking_speed_mps: f64,
    pub obligation: Obligation,
    pub footprint: Footprint,
    /// Where the crosswalk starts, in the stopping-point frame (`Delta`), m.
    pub crosswalk_start_m: f64,
    pub crosswalk_width_m: f64,
    /// The pedestrian's walking line in the stopping-point frame, m.
    pub walking_line_m: f64,
}

impl Scene {
    pub fn new(road: &RoadGeometry, ego_lane: u8, rule: &RightOfWayRule, params: &Params) -> Scene {
        let (zone_low_m, zone_high_m) = rule.zone_interval_m(road, ego_lane);
        let ego_lane_low_m = f64::from(ego_lane) * road.lane_width_m;
        Scene {
            zone_low_m,
            zone_high_m,
            roadway_width_m: road.roadway_width_m(),
            ego_lane_low_m,
            ego_lane_high_m: ego_lane_low_m + road.lane_width_m,
            min_walking_speed_mps: params.min_walking_speed_mps,
            obligation: rule.obligation,
            footprint: Footprint {
                length_m: params.vehicle_length_m,
                width_m: params.vehicle_width_m,
                centre_y_m: road.lane_centre_m(ego_lane),
            },
            crosswalk_start_m: params.stop_offset_m,
            crosswalk_width_m: road.crosswalk_width_m,
            walking_line_m: road.walking_line_x_m(params.stop_offset_m),
        }
    }

    /// On the roadway and inside the zone.
    pub fn in_zone(&self, track: &PedestrianTrack) -> bool {
        let y = track.lateral_position_m;
        (0.0..=self.roadway_width_m).contains(&y)
            && (self.zone_low_m..=self.zone_high_m).contains(&y)
    }

    /// Relevant: inside the zone on the roadway, or walking toward the zone (faster than
    /// `v_walk_min`) from outside it. Standing on the curb, or walking away after
    /// crossing the zone, is not relevant.
    pub fn is_relevant(&self, track: &PedestrianTrack) -> bool {
        let y = track.lateral_position_m;
        let vy = track.lateral_velocity_mps;
        self.in_zone(track)
            || (y < self.zone_low_m && vy > self.min_walking_speed_mps)
            || (y > self.zone_high_m && vy < -self.min_walking_speed_mps)
    }

    /// `t_adv = (x_v - x_p) / xdot_p - d / v`, measured along the pedestrian's own path
    /// from its entry curb (given by its walking direction): `x_p` is how far it has
    /// walked, `x_v` where the near edge of the ego's lane lies. `-inf` when it stands
    /// (`|xdot_p| <= v_walk_min`) or the vehicle does.
    pub fn time_advantage_s(
        &self,
        track: &PedestrianTrack,
        distance_to_stop_m: f64,
        speed_mps: f64,
    ) -> f64 {
        let vy = track.lateral_velocity_mps;
        if vy.abs() <= self.min_walking_speed_mps || speed_mps <= STOPPED_SPEED_MPS {
            return f64::NEG_INFINITY;
        }
        let y = track.lateral_position_m;
        let (walked_m, lane_edge_m) = if vy > 0.0 {
            (y, self.ego_lane_low_m)
        } else {
            (
                self.roadway_width_m - y,
                self.roadway_width_m - self.ego_lane_high_m,
            )
        };
        (lane_edge_m - walked_m) / vy.abs() - distance_to_stop_m / speed_mps
    }

    /// A relevant pedestrian blocks unless the rule is `yield` and its time advantage
    /// exceeds `tau_max`.
    pub fn blocks(&self, time_advantage_s: f64, max_time_advantage_s: f64) -> bool {
        !(self.obligation == Obligation::Yield && time_advantage_s > max_time_advantage_s)
    }

    /// The vehicle's rear has passed the far edge of the crosswalk.
    pub fn has_cleared_crosswalk(&self, distance_to_stop_m: f64) -> bool {
        -distance_to_stop_m - self.footprint.length_m
            >= self.crosswalk_start_m + self.crosswalk_width_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::ControllerParams;
    use crate::rule::Zone;

    fn scene(obligation: Obligation, zone: Zone, ego_lane: u8) -> Scene {
        let params = ControllerParams::SIMULATION.validate().unwrap();
        Scene::new(
            &RoadGeometry::FOUR_LANES,
            ego_lane,
            &RightOfWayRule { obligation, zone },
            &params,
        )
    }

    fn ped(y: f64, vy: f64) -> PedestrianTrack {
        PedestrianTrack {
            id: 1,
            lateral_position_m: y,
            lateral_velocity_mps: vy,
        }
    }

    #[test]
    fn relevance_follows_the_zone_and_the_walking_direction() {
        let half = scene(
            Obligation::Yield,
            Zone::HalfRoadway {
                extra_lane: false,
                extra_margin_m: 0.0,
            },
            0,
        );
        assert!(!half.is_relevant(&ped(-1.0, 0.0)), "standing on the curb");
        assert!(
            half.is_relevant(&ped(-1.0, 1.2)),
            "stepping toward the zone"
        );
        assert!(half.is_relevant(&ped(3.0, 0.0)), "standing in the zone");
        assert!(
            half.is_relevant(&ped(3.0, -1.2)),
            "walking back inside the zone"
        );
        assert!(!half.is_relevant(&ped(8.0, 1.2)), "walked through and out");
        assert!(
            half.is_relevant(&ped(12.0, -1.2)),
            "coming from the far side"
        );
        assert!(
            !half.is_relevant(&ped(12.0, -0.1)),
            "drifting slower than v_walk_min"
        );
        assert!(
            !half.is_relevant(&ped(15.0, 0.0)),
            "standing on the far curb"
        );
    }

    #[test]
    fn time_advantage_is_measured_along_the_pedestrians_path() {
        let yield_full = scene(Obligation::Yield, Zone::FullRoadway, 0);
        // Same side, lane A: 1 m to the lane edge at 1.2 m/s, 20 m at 5 m/s.
        let t = yield_full.time_advantage_s(&ped(-1.0, 1.2), 20.0, 5.0);
        assert!((t - (1.0 / 1.2 - 4.0)).abs() < 1e-12);
        // Opposite side, lane A: lane edge 10.5 m along its path from the far curb.
        let t = yield_full.time_advantage_s(&ped(15.0, -1.2), 20.0, 5.0);
        assert!((t - (11.5 / 1.2 - 4.0)).abs() < 1e-12);
        assert!(!yield_full.blocks(11.5 / 1.2 - 4.0, 4.0));
        assert_eq!(
            yield_full.time_advantage_s(&ped(2.0, 0.0), 20.0, 5.0),
            f64::NEG_INFINITY
        );
        assert_eq!(
            yield_full.time_advantage_s(&ped(-1.0, 1.2), 20.0, 0.0),
            f64::NEG_INFINITY
        );
    }

    #[test]
    fn a_stop_rule_never_passes_on_time_advantage() {
        let stop = scene(Obligation::Stop, Zone::FullRoadway, 0);
        assert!(stop.blocks(100.0, 4.0));
        let yield_rule = scene(Obligation::Yield, Zone::FullRoadway, 0);
        assert!(!yield_rule.blocks(4.01, 4.0));
        assert!(yield_rule.blocks(4.0, 4.0));
        assert!(yield_rule.blocks(f64::NEG_INFINITY, 4.0));
    }
}
