//! The vehicle: a point mass whose actual acceleration is the commanded one after a
//! pure delay, clamped to the tyres' limit when braking and to the powertrain's when
//! speeding up, never reversing (SPEC section 4).

#[derive(Debug, Clone)]
pub struct PointMassPlant {
    /// Distance to the stopping point, m.
    pub distance_to_stop_m: f64,
    /// Speed, m/s, never negative.
    pub speed_mps: f64,
    /// `a_max`, m/s^2.
    max_brake_mps2: f64,
    /// `a_accel_max`, m/s^2.
    max_throttle_mps2: f64,
    /// Commands on their way to the wheels, one per step of delay, in a ring whose
    /// length never changes: the slot at `oldest` acts next and takes the new command.
    /// Without delay it is empty and the plant never allocates.
    in_flight: Vec<f64>,
    oldest: usize,
}

impl PointMassPlant {
    /// A plant cruising at `speed_mps`; the commands "issued" before the start are 0.
    pub fn new(
        distance_to_stop_m: f64,
        speed_mps: f64,
        delay_s: f64,
        step_s: f64,
        max_brake_mps2: f64,
        max_throttle_mps2: f64,
    ) -> PointMassPlant {
        let delay_steps = (delay_s / step_s).round() as usize;
        PointMassPlant {
            distance_to_stop_m,
            speed_mps,
            max_brake_mps2,
            max_throttle_mps2,
            in_flight: vec![0.0; delay_steps],
            oldest: 0,
        }
    }

    /// Takes this step's command and advances by `step_s`; returns the acceleration
    /// that actually acted.
    pub fn advance(&mut self, command_mps2: f64, step_s: f64) -> f64 {
        let commanded = match self.in_flight.get_mut(self.oldest) {
            Some(slot) => {
                let acting = std::mem::replace(slot, command_mps2);
                self.oldest += 1;
                if self.oldest == self.in_flight.len() {
                    self.oldest = 0;
                }
                acting
            }
            None => command_mps2,
        };
        let mut accel = commanded.clamp(-self.max_brake_mps2, self.max_throttle_mps2);
        let v = self.speed_mps;
        if accel < 0.0 && v + accel * step_s <= 0.0 {
            // Comes to rest within the step and stays there.
            let travelled = if v > 0.0 { v * v / (-2.0 * accel) } else { 0.0 };
            if v <= 0.0 {
                accel = 0.0;
            }
            self.distance_to_stop_m -= travelled;
            self.speed_mps = 0.0;
        } else {
            self.distance_to_stop_m -= v * step_s + 0.5 * accel * step_s * step_s;
            self.speed_mps = v + accel * step_s;
        }
        accel
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_act_after_the_delay() {
        let mut plant = PointMassPlant::new(50.0, 5.0, 0.05, 0.01, 9.0, 3.0);
        let acted: Vec<f64> = (0..7).map(|_| plant.advance(-2.0, 0.01)).collect();
        assert_eq!(acted, vec![0.0, 0.0, 0.0, 0.0, 0.0, -2.0, -2.0]);
    }

    #[test]
    fn the_ring_keeps_the_delay_over_many_laps() {
        let mut plant = PointMassPlant::new(500.0, 5.0, 0.03, 0.01, 9.0, 9.0);
        let acted: Vec<f64> = (0..10).map(|i| plant.advance(f64::from(i), 0.01)).collect();
        assert_eq!(
            acted,
            vec![0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
        );
        let mut undelayed = PointMassPlant::new(500.0, 5.0, 0.0, 0.01, 9.0, 3.0);
        assert_eq!(undelayed.advance(1.5, 0.01), 1.5);
    }

    #[test]
    fn never_reverses_and_respects_the_tyre_and_throttle_limits() {
        let mut plant = PointMassPlant::new(10.0, 1.0, 0.0, 0.01, 9.0, 3.0);
        assert_eq!(plant.advance(-50.0, 0.01), -9.0);
        assert_eq!(plant.advance(50.0, 0.01), 3.0, "full throttle");
        for _ in 0..100 {
            plant.advance(-5.0, 0.01);
        }
        assert_eq!(plant.speed_mps, 0.0);
        let rest = plant.distance_to_stop_m;
        assert_eq!(plant.advance(-5.0, 0.01), 0.0);
        assert_eq!(plant.distance_to_stop_m, rest);
    }
}
