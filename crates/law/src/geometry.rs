//! Road geometry, pedestrian tracks and the ego footprint (SPEC section 1).
//!
//! The law works in two coordinates. Laterally, `y` runs across the road from the ego's
//! right curb (`y = 0`) to the far curb (`y = lanes * lane_width`). Longitudinally, `x`
//! runs along the ego's direction of travel with `x = 0` at the stopping point, so the
//! front bumper is at `x = -d`, the crosswalk spans `[Delta, Delta + W_cw]`, and a
//! pedestrian walks along the crosswalk's centre line `x = Delta + W_cw / 2`.

use serde::{Deserialize, Serialize};

use super::mode::InputField;

/// The road at this crosswalk.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadGeometry {
    /// Lanes across the whole road, both directions (`n`).
    pub lanes: u8,
    /// Width of one lane (`w`), m.
    pub lane_width_m: f64,
    /// Width of the crosswalk along the road (`W_cw`), m.
    pub crosswalk_width_m: f64,
}

/// Most lanes a road may have.
pub const MAX_LANES: u8 = 16;

impl RoadGeometry {
    /// The paper's simulated road: four lanes of 3.5 m, a 3 m crosswalk.
    pub const FOUR_LANES: RoadGeometry = RoadGeometry {
        lanes: 4,
        lane_width_m: 3.5,
        crosswalk_width_m: 3.0,
    };
    /// The paper's experimental road: two lanes.
    pub const TWO_LANES: RoadGeometry = RoadGeometry {
        lanes: 2,
        ..RoadGeometry::FOUR_LANES
    };

    /// `n * w`, m.
    pub fn roadway_width_m(&self) -> f64 {
        f64::from(self.lanes) * self.lane_width_m
    }

    /// Lanes that carry the ego's direction of travel: `0 .. n/2` on a two-way road
    /// (a one-lane road is the ego's alone).
    pub fn ego_direction_lanes(&self) -> u8 {
        (self.lanes / 2).max(1)
    }

    /// Lateral position of a lane's centre line, m.
    pub fn lane_centre_m(&self, lane: u8) -> f64 {
        (f64::from(lane) + 0.5) * self.lane_width_m
    }

    /// Longitudinal position of the pedestrian's walking line, in the stopping-point
    /// frame (`x = 0` at the stopping point).
    pub fn walking_line_x_m(&self, stop_offset_m: f64) -> f64 {
        stop_offset_m + self.crosswalk_width_m / 2.0
    }

    /// Names the first value out of range, if any.
    pub fn check(&self) -> Result<(), InputField> {
        if self.lanes == 0 || self.lanes > MAX_LANES {
            return Err(InputField::RoadLanes);
        }
        if !(self.lane_width_m.is_finite() && (1.5..=8.0).contains(&self.lane_width_m)) {
            return Err(InputField::RoadLaneWidthM);
        }
        if !(self.crosswalk_width_m.is_finite() && (0.5..=20.0).contains(&self.crosswalk_width_m)) {
            return Err(InputField::RoadCrosswalkWidthM);
        }
        Ok(())
    }
}

/// One tracked pedestrian as perception reports it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PedestrianTrack {
    /// Perception's track id, stable while the pedestrian is tracked.
    pub id: u64,
    /// `y`: lateral position across the road (0 at the ego's right curb; negative on the
    /// right sidewalk, above `n * w` on the far one), m.
    pub lateral_position_m: f64,
    /// Signed lateral velocity, m/s (positive walks away from the ego's right curb).
    pub lateral_velocity_mps: f64,
}

/// Largest lateral position magnitude a track may report, m.
pub const MAX_LATERAL_POSITION_M: f64 = 250.0;
/// Fastest lateral speed a track may report, m/s.
pub const MAX_PEDESTRIAN_SPEED_MPS: f64 = 15.0;

impl PedestrianTrack {
    /// Names the first value out of range, if any.
    pub fn check(&self) -> Result<(), InputField> {
        if !(self.lateral_position_m.is_finite()
            && self.lateral_position_m.abs() <= MAX_LATERAL_POSITION_M)
        {
            return Err(InputField::PedestrianLateralPositionM);
        }
        if !(self.lateral_velocity_mps.is_finite()
            && self.lateral_velocity_mps.abs() <= MAX_PEDESTRIAN_SPEED_MPS)
        {
            return Err(InputField::PedestrianLateralVelocityMps);
        }
        Ok(())
    }

    /// Where the track will be after `dt_s` at constant velocity.
    pub fn predicted(&self, dt_s: f64) -> PedestrianTrack {
        PedestrianTrack {
            lateral_position_m: self.lateral_position_m + self.lateral_velocity_mps * dt_s,
            ..*self
        }
    }
}

/// The ego footprint: `length_m` behind the front bumper, `width_m` centred on
/// `centre_y_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    pub length_m: f64,
    pub width_m: f64,
    pub centre_y_m: f64,
}

impl Footprint {
    /// Euclidean distance from a point to the footprint whose front bumper is at
    /// `front_x_m`; zero when the point is on or inside it.
    pub fn distance_to_point_m(&self, front_x_m: f64, point_x_m: f64, point_y_m: f64) -> f64 {
        let (dx, dy) = self.offsets_to_point_m(front_x_m, point_x_m, point_y_m);
        dx.hypot(dy)
    }

    /// [`Footprint::distance_to_point_m`] if it is below `limit_m`, else `None`. A loop
    /// keeping the smallest distance calls it at every step; most steps the point is
    /// `limit_m` away along one axis alone, which settles it without the square root
    /// (`hypot(dx, dy) >= max(dx, dy)`, also once rounded).
    pub fn distance_to_point_below_m(
        &self,
        front_x_m: f64,
        point_x_m: f64,
        point_y_m: f64,
        limit_m: f64,
    ) -> Option<f64> {
        let (dx, dy) = self.offsets_to_point_m(front_x_m, point_x_m, point_y_m);
        if dx.max(dy) >= limit_m {
            return None;
        }
        let distance = dx.hypot(dy);
        (distance < limit_m).then_some(distance)
    }

    /// How far the point lies outside the footprint along each axis, m (0 within its
    /// extent).
    fn offsets_to_point_m(&self, front_x_m: f64, point_x_m: f64, point_y_m: f64) -> (f64, f64) {
        let rear_x_m = front_x_m - self.length_m;
        let dx = (rear_x_m - point_x_m).max(point_x_m - front_x_m).max(0.0);
        let dy = ((point_y_m - self.centre_y_m).abs() - self.width_m / 2.0).max(0.0);
        (dx, dy)
    }

    /// Whether the footprint overlaps the crosswalk strip `[start, start + width]`.
    pub fn overlaps_strip(&self, front_x_m: f64, start_x_m: f64, width_m: f64) -> bool {
        front_x_m > start_x_m && front_x_m - self.length_m < start_x_m + width_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_to_footprint() {
        let car = Footprint {
            length_m: 4.5,
            width_m: 1.8,
            centre_y_m: 1.75,
        };
        // Straight ahead of the bumper.
        assert!((car.distance_to_point_m(0.0, 2.0, 1.75) - 2.0).abs() < 1e-12);
        // Beside the car.
        assert!((car.distance_to_point_m(0.0, -1.0, 4.65) - 2.0).abs() < 1e-12);
        // Diagonal from the front right corner.
        assert!((car.distance_to_point_m(0.0, 3.0, 1.75 - 0.9 - 4.0) - 5.0).abs() < 1e-12);
        // Inside.
        assert_eq!(car.distance_to_point_m(0.0, -2.0, 1.0), 0.0);
    }

    #[test]
    fn distance_below_a_limit_agrees_with_the_distance() {
        let car = Footprint {
            length_m: 4.5,
            width_m: 1.8,
            centre_y_m: 1.75,
        };
        for front_x in [-30.0, -8.2, -3.0, 0.0, 2.5, 6.5, 9.0, 14.0] {
            for y in [-1.0, 0.0, 0.85, 1.75, 2.7, 5.3, 15.0] {
                let d = car.distance_to_point_m(front_x, 6.5, y);
                for limit in [f64::INFINITY, 20.0, d + 1e-9, d, d - 1e-9, 0.5, 0.0] {
                    let expected = (d < limit).then_some(d);
                    assert_eq!(
                        car.distance_to_point_below_m(front_x, 6.5, y, limit),
                        expected,
                        "front {front_x}, y {y}, limit {limit}"
                    );
                }
            }
        }
    }

    #[test]
    fn overlap_with_the_crosswalk_strip() {
        let car = Footprint {
            length_m: 4.5,
            width_m: 1.8,
            centre_y_m: 1.75,
        };
        assert!(!car.overlaps_strip(5.0, 5.0, 3.0));
        assert!(car.overlaps_strip(5.01, 5.0, 3.0));
        assert!(car.overlaps_strip(12.49, 5.0, 3.0));
        assert!(!car.overlaps_strip(12.5, 5.0, 3.0));
    }

    #[test]
    fn road_checks_name_the_field() {
        let mut road = RoadGeometry::FOUR_LANES;
        assert!(road.check().is_ok());
        road.lanes = 0;
        assert_eq!(road.check(), Err(InputField::RoadLanes));
        road = RoadGeometry {
            lane_width_m: f64::NAN,
            ..RoadGeometry::FOUR_LANES
        };
        assert_eq!(road.check(), Err(InputField::RoadLaneWidthM));
    }
}
