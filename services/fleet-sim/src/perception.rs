//! Imperfect perception (SPEC section 5.7): what a real sensor does to the pedestrian
//! the controller is told about, between the simulator's truth and the law.
//!
//! A [`Sensor`] delays every perception by its latency (the whole message, its stamp
//! included, is that old), adds seeded Gaussian noise to the pedestrian's lateral
//! position and velocity, drops the pedestrian from a fraction of the frames, and can
//! hide her until she is within a lateral distance of the ego's lane (a pedestrian
//! stepping out from behind a parked vehicle). The vehicle's own distance and speed are
//! not disturbed beyond the latency: odometry is not what these conditions are about.
//!
//! The draws are made per step in a fixed order whatever the pedestrian does, so a
//! crossing with a given sensor and seed is the same crossing every time.

use std::collections::VecDeque;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

use crosswalk_law::policy::Policy;

use crate::trial::{Crossing, Observation, TrialConfig, TrialOutcome};

/// How the pedestrian reaches the controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Sensor {
    /// How old each perception is when the controller gets it, s.
    pub latency_s: f64,
    /// Standard deviation of the noise on her lateral position, m.
    pub position_sigma_m: f64,
    /// Standard deviation of the noise on her lateral velocity, m/s.
    pub velocity_sigma_mps: f64,
    /// Fraction of frames without her, 0 to 1.
    pub dropout: f64,
    /// Perceivable only within this lateral distance of the ego's lane, m (`None`: from
    /// the curb on).
    pub seen_within_m: Option<f64>,
    /// The controller can tell each perception's age from its stamp (the stamps are on a
    /// clock it shares), and gets it with the perception (SPEC section 5.9).
    pub age_known: bool,
    /// The controller's parameters declare the noise's size, so the law filters each
    /// track (SPEC section 5.10).
    pub noise_declared: bool,
}

impl Sensor {
    /// `params` as the controller runs behind this sensor: declaring its noise, where
    /// the noise is declared (SPEC section 5.10).
    pub fn declared_to(
        &self,
        params: crosswalk_law::Params,
    ) -> Result<crosswalk_law::Params, crosswalk_law::ParamsError> {
        if !self.noise_declared {
            return Ok(params);
        }
        crosswalk_law::ControllerParams {
            pedestrian_position_sigma_m: self.position_sigma_m,
            pedestrian_velocity_sigma_mps: self.velocity_sigma_mps,
            ..*params.get()
        }
        .validate()
    }

    /// The simulator's own perception: fresh, exact, every frame.
    pub const PERFECT: Sensor = Sensor {
        latency_s: 0.0,
        position_sigma_m: 0.0,
        velocity_sigma_mps: 0.0,
        dropout: 0.0,
        seen_within_m: None,
        age_known: false,
        noise_declared: false,
    };

    /// Whether two seeds can give different crossings.
    pub fn is_random(&self) -> bool {
        self.position_sigma_m > 0.0 || self.velocity_sigma_mps > 0.0 || self.dropout > 0.0
    }

    /// Whether a pedestrian at `lateral_position_m` can be perceived from a vehicle in
    /// `config`'s ego lane.
    pub fn perceivable(&self, config: &TrialConfig, lateral_position_m: f64) -> bool {
        match self.seen_within_m {
            None => true,
            Some(within_m) => {
                let centre = config.road.lane_centre_m(config.ego_lane);
                let half = config.road.lane_width_m / 2.0;
                let outside = (centre - half - lateral_position_m)
                    .max(lateral_position_m - centre - half)
                    .max(0.0);
                outside <= within_m
            }
        }
    }
}

/// A sensor at work on one crossing: its random draws and the perceptions on their way.
#[derive(Debug, Clone)]
pub struct Sensing {
    sensor: Sensor,
    config: TrialConfig,
    rng: ChaCha8Rng,
    latency_steps: usize,
    /// The perceptions taken and not yet delivered, oldest first.
    in_flight: VecDeque<Observation>,
}

impl Sensing {
    pub fn new(sensor: Sensor, config: &TrialConfig, seed: u64) -> Sensing {
        let latency_steps = (sensor.latency_s / config.step_s).round() as usize;
        Sensing {
            sensor,
            config: *config,
            rng: ChaCha8Rng::seed_from_u64(seed),
            latency_steps,
            in_flight: VecDeque::with_capacity(latency_steps + 1),
        }
    }

    /// One pedestrian's standard normal draws, for her position and her velocity.
    fn noise(&mut self) -> (f64, f64) {
        let position: f64 = StandardNormal.sample(&mut self.rng);
        let velocity: f64 = StandardNormal.sample(&mut self.rng);
        (position, velocity)
    }

    /// How many steps old each delivered perception is.
    pub fn latency_steps(&self) -> usize {
        self.latency_steps
    }

    /// Takes this step's perception of `truth` and returns what reaches the controller
    /// now: the perception taken `latency` ago (before the first one is that old, the
    /// first one taken).
    pub fn perceive(&mut self, truth: Observation) -> Observation {
        let dropped = self.rng.random::<f64>() < self.sensor.dropout;
        let mut noise = [(0.0, 0.0); 2];
        noise[0] = self.noise();
        // A crossing with two pedestrians draws for the second too, after the first's:
        // a crossing with one keeps the draws it always had.
        if self.config.second_pedestrian_after_s.is_some() {
            noise[1] = self.noise();
        }
        let mut taken = truth;
        taken.pedestrians = truth.pedestrians.filter_map(|i, mut track| {
            if dropped
                || !self
                    .sensor
                    .perceivable(&self.config, track.lateral_position_m)
            {
                return None;
            }
            let (position_noise, velocity_noise) = noise[i.min(1)];
            track.lateral_position_m += self.sensor.position_sigma_m * position_noise;
            track.lateral_velocity_mps += self.sensor.velocity_sigma_mps * velocity_noise;
            Some(track)
        });
        self.in_flight.push_back(taken);
        if self.in_flight.len() > self.latency_steps + 1 {
            self.in_flight.pop_front();
        }
        let mut delivered = self.in_flight[0];
        if self.sensor.age_known {
            delivered.perception_age_s = (self.in_flight.len() - 1) as f64 * self.config.step_s;
        }
        delivered
    }
}

/// One crossing with `policy` answering what `sensor` perceives (seeded by `seed`).
pub fn run_trial_sensed<P: Policy>(
    config: &TrialConfig,
    sensor: Sensor,
    seed: u64,
    policy: &P,
) -> TrialOutcome {
    let mut crossing = Crossing::new(config);
    let mut memory = P::Memory::default();
    let mut sensing = Sensing::new(sensor, config, seed);
    while !crossing.is_over() {
        let seen = sensing.perceive(crossing.observe());
        let command = policy.step(&mut memory, &seen.inputs(), &config.params, &config.rule);
        crossing.apply(command.accel_mps2, command.mode);
    }
    crossing.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{Profile, Side};
    use crate::trial::run_trial;
    use crosswalk_law::policy::HybridLaw;
    use crosswalk_law::{ControllerParams, DecisionProfile, Mode, RightOfWayRule};

    fn config(lane: u8, gap_s: f64) -> TrialConfig {
        let params = ControllerParams {
            decision: DecisionProfile::Guarded,
            ..Profile::Simulation.params()
        }
        .validate()
        .unwrap();
        let road = crosswalk_law::RoadGeometry {
            lanes: 4,
            ..Profile::Simulation.road()
        };
        TrialConfig::new(
            params,
            RightOfWayRule::CONSERVATIVE,
            road,
            lane,
            Side::Same,
            gap_s,
        )
    }

    #[test]
    fn a_perfect_sensor_is_the_simulators_own_perception() {
        for gap_s in [0.5, 2.0, 4.0, 7.0] {
            let config = config(1, gap_s);
            assert_eq!(
                run_trial_sensed(&config, Sensor::PERFECT, 1, &HybridLaw),
                run_trial(&config),
                "gap {gap_s}"
            );
        }
    }

    #[test]
    fn latency_delivers_the_perception_taken_that_long_ago_stamp_and_all() {
        let config = config(0, 3.0);
        let sensor = Sensor {
            latency_s: 0.05,
            ..Sensor::PERFECT
        };
        let mut crossing = Crossing::new(&config);
        let mut sensing = Sensing::new(sensor, &config, 1);
        let mut truths = Vec::new();
        for step in 0..20 {
            let truth = crossing.observe();
            truths.push(truth);
            let seen = sensing.perceive(truth);
            assert_eq!(seen, truths[step.max(5) - 5], "step {step}");
            crossing.apply(-1.0, Mode::Yielding);
        }
    }

    #[test]
    fn noise_and_dropouts_are_seeded_and_at_their_rates() {
        let config = config(0, 3.0);
        let sensor = Sensor {
            position_sigma_m: 0.3,
            velocity_sigma_mps: 0.5,
            dropout: 0.3,
            ..Sensor::PERFECT
        };
        let frames = |seed| {
            let crossing = &mut Crossing::new(&config);
            let mut sensing = Sensing::new(sensor, &config, seed);
            (0..4000)
                .map(|_| {
                    let truth = crossing.observe();
                    sensing.perceive(truth).pedestrians.first().map(|seen| {
                        let track = truth.pedestrians.first().unwrap();
                        (
                            seen.lateral_position_m - track.lateral_position_m,
                            seen.lateral_velocity_mps - track.lateral_velocity_mps,
                        )
                    })
                })
                .collect::<Vec<_>>()
        };
        let (a, b) = (frames(7), frames(7));
        assert_eq!(a, b);
        assert_ne!(a, frames(8));
        let kept: Vec<(f64, f64)> = a.iter().flatten().copied().collect();
        let dropped = 1.0 - kept.len() as f64 / a.len() as f64;
        assert!((dropped - 0.3).abs() < 0.03, "{dropped}");
        let sd = |values: Vec<f64>| {
            let n = values.len() as f64;
            let mean = values.iter().sum::<f64>() / n;
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt()
        };
        let position_sd = sd(kept.iter().map(|k| k.0).collect());
        let velocity_sd = sd(kept.iter().map(|k| k.1).collect());
        assert!((position_sd - 0.3).abs() < 0.02, "{position_sd}");
        assert!((velocity_sd - 0.5).abs() < 0.03, "{velocity_sd}");
    }

    #[test]
    fn an_occluded_pedestrian_appears_only_near_the_ego_lane() {
        // Lane B (3.5 to 7 m from the curb); she waits 0.5 m behind the curb, so she is
        // 4 m from the lane and hidden until she is within 1 m of it: 2.5 m into the
        // road.
        let config = config(1, 1.0);
        let sensor = Sensor {
            seen_within_m: Some(1.0),
            ..Sensor::PERFECT
        };
        let mut crossing = Crossing::new(&config);
        let mut sensing = Sensing::new(sensor, &config, 1);
        let mut first_seen = None;
        while !crossing.is_over() && first_seen.is_none() {
            let truth = crossing.observe();
            let seen = sensing.perceive(truth);
            if let Some(track) = seen.pedestrians.first() {
                first_seen = Some(track.lateral_position_m);
                assert_eq!(seen, truth);
            }
            // At rest before the crosswalk, so the crossing lasts until she is across.
            crossing.apply(-9.0, Mode::Yielding);
        }
        let y = first_seen.expect("she comes into view");
        assert!((2.5..2.6).contains(&y), "{y}");
    }
}
