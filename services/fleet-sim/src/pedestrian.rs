//! The paper's pedestrian: waits on the sidewalk, accepts a gap drawn from a truncated
//! normal, walks across at constant speed, and leaves (SPEC section 4).

use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::scenario::Side;

/// `g ~ N(mu_gap, sigma_gap^2)`, truncated below at `min_s` (redrawn until above it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GapAcceptance {
    pub mean_s: f64,
    pub variance_s2: f64,
    pub min_s: f64,
}

impl Default for GapAcceptance {
    fn default() -> Self {
        GapAcceptance {
            mean_s: 4.0,
            variance_s2: 2.5,
            min_s: 0.1,
        }
    }
}

impl GapAcceptance {
    pub fn sample(&self, rng: &mut impl Rng) -> f64 {
        let Ok(normal) = Normal::new(self.mean_s, self.variance_s2.max(0.0).sqrt()) else {
            return self.mean_s.max(self.min_s);
        };
        // P(g < 0.1 s) is under 1 % with the paper's numbers: a few redraws at most.
        for _ in 0..1000 {
            let gap: f64 = normal.sample(rng);
            if gap >= self.min_s {
                return gap;
            }
        }
        self.min_s
    }
}

/// Where the pedestrian is in its crossing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    Waiting,
    Walking,
    /// Reached the far sidewalk; no longer tracked.
    Gone,
}

/// One pedestrian crossing the road at the crosswalk.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pedestrian {
    pub id: u64,
    pub lateral_position_m: f64,
    pub phase: Phase,
    direction: f64,
    speed_mps: f64,
    finish_m: f64,
}

impl Pedestrian {
    /// Waiting `curb_wait_m` back from its entry curb on `side`.
    pub fn new(
        id: u64,
        side: Side,
        roadway_width_m: f64,
        curb_wait_m: f64,
        speed_mps: f64,
    ) -> Pedestrian {
        let (start, direction, finish) = match side {
            Side::Same => (-curb_wait_m, 1.0, roadway_width_m + curb_wait_m),
            Side::Opposite => (roadway_width_m + curb_wait_m, -1.0, -curb_wait_m),
        };
        Pedestrian {
            id,
            lateral_position_m: start,
            phase: Phase::Waiting,
            direction,
            speed_mps,
            finish_m: finish,
        }
    }

    pub fn start_walking(&mut self) {
        if self.phase == Phase::Waiting {
            self.phase = Phase::Walking;
        }
    }

    pub fn lateral_velocity_mps(&self) -> f64 {
        match self.phase {
            Phase::Walking => self.direction * self.speed_mps,
            Phase::Waiting | Phase::Gone => 0.0,
        }
    }

    pub fn advance(&mut self, step_s: f64) {
        if self.phase != Phase::Walking {
            return;
        }
        self.lateral_position_m += self.direction * self.speed_mps * step_s;
        if (self.lateral_position_m - self.finish_m) * self.direction >= 0.0 {
            self.lateral_position_m = self.finish_m;
            self.phase = Phase::Gone;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn gaps_follow_the_truncated_normal() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let model = GapAcceptance::default();
        let gaps: Vec<f64> = (0..20_000).map(|_| model.sample(&mut rng)).collect();
        let mean = gaps.iter().sum::<f64>() / gaps.len() as f64;
        let var = gaps.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / gaps.len() as f64;
        assert!(gaps.iter().all(|&g| g >= 0.1));
        // N(4, 2.5) cut at 0.1 s (z = -2.47): the mean rises by sigma phi(z) / (1 - Phi(z))
        // = 0.03 s and the variance falls by about 5 %, to 2.38 s^2.
        assert!((mean - 4.03).abs() < 0.04, "mean {mean}");
        assert!((var - 2.38).abs() < 0.08, "variance {var}");
    }

    #[test]
    fn same_seed_same_gaps() {
        let model = GapAcceptance::default();
        let draw = |seed| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            (0..10).map(|_| model.sample(&mut rng)).collect::<Vec<_>>()
        };
        assert_eq!(draw(3), draw(3));
        assert_ne!(draw(3), draw(4));
    }

    #[test]
    fn walks_across_and_leaves() {
        let mut ped = Pedestrian::new(1, Side::Opposite, 7.0, 1.0, 1.2);
        ped.advance(1.0);
        assert_eq!(ped.lateral_position_m, 8.0, "waits until told");
        ped.start_walking();
        assert_eq!(ped.lateral_velocity_mps(), -1.2);
        for _ in 0..1000 {
            ped.advance(0.01);
        }
        assert_eq!(ped.phase, Phase::Gone);
        assert_eq!(ped.lateral_position_m, -1.0);
    }
}
