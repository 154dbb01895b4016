//! Fits the POMDP's pedestrian chain (`c`: relevant or not) to this simulator's own
//! pedestrian model (SPEC section 6: "transition rates fitted from the simulator's own
//! pedestrian model").
//!
//! The chain is sampled every `step_s` (the POMDP's `dt`), at a random phase per
//! pedestrian so the samples do not all fall at the same instants of the crossing.
//! Both probabilities are maximum-likelihood estimates, transitions over steps spent
//! in the source state:
//! - onset: the paper's crossing (ego at the speed limit from `G0`, the pedestrian
//!   waiting for its accepted gap), counted from the start until the pedestrian
//!   becomes relevant or the ego has cleared the crosswalk (after which the POMDP's
//!   episode is over);
//! - exit: a pedestrian walked from its curb to the far sidewalk, every step it is
//!   relevant, to the end (the ego's crossing would cut most walks short).
//!
//! The four cases (lane A/B, same/opposite side) are pooled: the POMDP has one policy
//! for all of them.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crosswalk_law::policy::pomdp::rates::{
    FitSource, PedestrianRates, TransitionCount, RATES_FORMAT, RATES_VERSION,
};
use crosswalk_law::{Mode, Params, RightOfWayRule, Scene};

use crate::pedestrian::{GapAcceptance, Pedestrian, Phase};
use crate::scenario::Profile;
use crate::sweep::CASES;
use crate::trial::{Crossing, TrialConfig};

/// How the fit samples the model.
#[derive(Debug, Clone)]
pub struct FitConfig {
    pub pedestrians_per_case: u64,
    pub seed: u64,
    pub rule: RightOfWayRule,
    pub state_code: String,
    /// The chain's step, s.
    pub step_s: f64,
    /// The command line that ran the fit, recorded in the output.
    pub command: String,
}

#[derive(Debug, Clone, Copy, Default)]
struct Counts {
    exposure: u64,
    transitions: u64,
}

impl Counts {
    fn record(&mut self, left: bool) {
        self.exposure += 1;
        self.transitions += u64::from(left);
    }

    fn finish(self) -> TransitionCount {
        TransitionCount {
            exposure_steps: self.exposure,
            transitions: self.transitions,
            probability: if self.exposure == 0 {
                f64::NAN
            } else {
                self.transitions as f64 / self.exposure as f64
            },
        }
    }
}

fn stream(seed: u64, index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index);
    rng
}

/// Fits the chain. The result is validated before it is returned.
pub fn fit_pedestrian_rates(
    config: &FitConfig,
) -> Result<PedestrianRates, crosswalk_law::policy::pomdp::RatesError> {
    let profile = Profile::Simulation;
    let params: Params = profile
        .params()
        .validate()
        .map_err(|e| crosswalk_law::policy::pomdp::RatesError::Invalid(e.to_string()))?;
    let road = profile.road();
    let gaps = GapAcceptance::default();
    let mut onset = Counts::default();
    let mut exit = Counts::default();
    let mut template: Option<TrialConfig> = None;
    for (case, &(lane, side)) in CASES.iter().enumerate() {
        let scene = Scene::new(&road, lane, &config.rule, &params);
        for i in 0..config.pedestrians_per_case {
            let mut rng = stream(config.seed, case as u64 * config.pedestrians_per_case + i);
            let gap = gaps.sample(&mut rng);
            let trial = TrialConfig::new(params, config.rule, road, lane, side, gap);
            template.get_or_insert(trial);
            let sim_steps_per_sample = (config.step_s / trial.step_s).round().max(1.0) as u64;
            let phase = rng.random_range(0..sim_steps_per_sample);

            // Onset, in the paper's crossing with the ego holding the speed limit.
            let mut crossing = Crossing::new(&trial);
            let mut previous: Option<bool> = None;
            let mut step: u64 = 0;
            while !crossing.is_over() {
                let seen = crossing.observe();
                if step >= phase && (step - phase) % sim_steps_per_sample == 0 {
                    let relevant = seen
                        .pedestrians
                        .first()
                        .is_some_and(|t| scene.is_relevant(&t));
                    if previous == Some(false) {
                        onset.record(relevant);
                    }
                    if relevant {
                        break;
                    }
                    previous = Some(relevant);
                }
                crossing.apply(0.0, Mode::Driving);
                step += 1;
            }

            // Exit, over the whole walk.
            let mut walker = Pedestrian::new(
                1,
                side,
                road.roadway_width_m(),
                trial.curb_wait_m,
                trial.pedestrian_speed_mps,
            );
            walker.start_walking();
            let mut previous: Option<bool> = None;
            let mut step: u64 = 0;
            loop {
                if step >= phase && (step - phase) % sim_steps_per_sample == 0 {
                    let relevant = walker.phase != Phase::Gone
                        && scene.is_relevant(&crosswalk_law::PedestrianTrack {
                            id: walker.id,
                            lateral_position_m: walker.lateral_position_m,
                            lateral_velocity_mps: walker.lateral_velocity_mps(),
                        });
                    if previous == Some(true) {
                        exit.record(!relevant);
                    }
                    if walker.phase == Phase::Gone {
                        break;
                    }
                    previous = Some(relevant);
                }
                walker.advance(trial.step_s);
                step += 1;
            }
        }
    }
    let trial = template.ok_or_else(|| {
        crosswalk_law::policy::pomdp::RatesError::Invalid("no pedestrians to fit".to_owned())
    })?;
    let rates = PedestrianRates {
        format: RATES_FORMAT.to_owned(),
        version: RATES_VERSION,
        step_s: config.step_s,
        onset: onset.finish(),
        exit: exit.finish(),
        source: FitSource {
            command: config.command.clone(),
            seed: config.seed,
            pedestrians_per_case: config.pedestrians_per_case,
            state_code: config.state_code.clone(),
            gap_mean_s: gaps.mean_s,
            gap_variance_s2: gaps.variance_s2,
            gap_min_s: gaps.min_s,
            available_gap_s: trial.available_gap_s,
            walking_speed_mps: trial.pedestrian_speed_mps,
            curb_wait_m: trial.curb_wait_m,
            ego_speed_mps: params.speed_limit_mps,
            lanes: road.lanes,
        },
    };
    rates.validate()?;
    Ok(rates)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(pedestrians_per_case: u64, seed: u64) -> FitConfig {
        FitConfig {
            pedestrians_per_case,
            seed,
            rule: RightOfWayRule::CONSERVATIVE,
            state_code: "test".to_owned(),
            step_s: 0.5,
            command: "test".to_owned(),
        }
    }

    #[test]
    fn the_fit_recovers_the_models_timescales() {
        let rates = fit_pedestrian_rates(&config(400, 3)).unwrap_or_else(|e| panic!("{e}"));
        // Full roadway: relevant from the curb wait to the far curb, 15 m at 1.2 m/s,
        // 12.5 s, so one step in 25 ends it.
        assert!(
            (rates.exit.probability - 0.04).abs() < 0.004,
            "{}",
            rates.exit.probability
        );
        // The pedestrian waits G0 - g, about 4 s, for its gap: about one step in eight.
        assert!(
            (0.08..0.2).contains(&rates.onset.probability),
            "{}",
            rates.onset.probability
        );
        assert_eq!(rates.source.pedestrians_per_case, 400);
    }

    #[test]
    fn the_same_seed_fits_the_same_rates() {
        let a = fit_pedestrian_rates(&config(50, 9)).unwrap_or_else(|e| panic!("{e}"));
        let b = fit_pedestrian_rates(&config(50, 9)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(a, b);
    }
}
