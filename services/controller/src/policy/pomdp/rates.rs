//! The pedestrian's `c` dynamics (relevant or not) as a two-state Markov chain, fitted
//! from the simulator's own pedestrian model by `crosswalk-fleet-sim fit-pedestrian`
//! and checked in as `data/pedestrian_rates.json`.
//!
//! The file carries its counts as well as its probabilities, so that the reader can
//! check one against the other, and the model it was fitted from, so that a reader
//! can tell what it describes.

use serde::{Deserialize, Serialize};

/// The rates the product ships, embedded at build time: the service never reads a
/// file outside the repository to know its pedestrians.
pub const SHIPPED_RATES_JSON: &str = include_str!("../../../data/pedestrian_rates.json");

/// The `format` field of a rates file.
pub const RATES_FORMAT: &str = "crosswalk-pedestrian-rates";
/// The version of that format this build reads.
pub const RATES_VERSION: u32 = 1;

/// Transitions observed for one edge of the chain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransitionCount {
    /// Steps observed in the source state.
    pub exposure_steps: u64,
    /// Of those, steps that ended in the other state.
    pub transitions: u64,
    /// `transitions / exposure_steps`: the maximum-likelihood probability per step.
    pub probability: f64,
}

/// Where the fit came from: the simulator's pedestrian model and how it was sampled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitSource {
    /// The command that wrote the file.
    pub command: String,
    pub seed: u64,
    /// Simulated pedestrians per case (lane A/B x same/opposite side).
    pub pedestrians_per_case: u64,
    /// The jurisdiction whose rule decided relevance.
    pub state_code: String,
    /// Accepted gap `g ~ N(mean, variance)` truncated below at `min`, s.
    pub gap_mean_s: f64,
    pub gap_variance_s2: f64,
    pub gap_min_s: f64,
    /// `G0`, s.
    pub available_gap_s: f64,
    pub walking_speed_mps: f64,
    pub curb_wait_m: f64,
    /// The traffic the pedestrian judges: the ego at this constant speed, m/s.
    pub ego_speed_mps: f64,
    /// Lanes of the road the cases ran on.
    pub lanes: u8,
}

/// The fitted chain. `onset`: `c` from false to true (a pedestrian begins to be
/// relevant) while the ego approaches; `exit`: from true to false.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PedestrianRates {
    pub format: String,
    pub version: u32,
    /// The chain's time step, s.
    pub step_s: f64,
    pub onset: TransitionCount,
    pub exit: TransitionCount,
    pub source: FitSource,
}

/// Why a rates file was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RatesError {
    #[error("pedestrian rates are not valid JSON of the expected shape: {0}")]
    Parse(String),
    #[error("pedestrian rates: {0}")]
    Invalid(String),
}

impl PedestrianRates {
    /// The rates shipped with this build.
    pub fn shipped() -> Result<PedestrianRates, RatesError> {
        PedestrianRates::from_json(SHIPPED_RATES_JSON)
    }

    /// Parses and validates a rates file.
    pub fn from_json(text: &str) -> Result<PedestrianRates, RatesError> {
        let rates: PedestrianRates =
            serde_json::from_str(text).map_err(|e| RatesError::Parse(e.to_string()))?;
        rates.validate()?;
        Ok(rates)
    }

    pub fn validate(&self) -> Result<(), RatesError> {
        let invalid = |m: String| Err(RatesError::Invalid(m));
        if self.format != RATES_FORMAT {
            return invalid(format!(
                "format is {:?}, expected {RATES_FORMAT:?}",
                self.format
            ));
        }
        if self.version != RATES_VERSION {
            return invalid(format!(
                "version {} is not the version {RATES_VERSION} this build reads",
                self.version
            ));
        }
        if !(self.step_s.is_finite() && self.step_s > 0.0 && self.step_s <= 10.0) {
            return invalid(format!("step_s = {} is not in (0, 10] s", self.step_s));
        }
        for (name, count) in [("onset", &self.onset), ("exit", &self.exit)] {
            if count.exposure_steps == 0 || count.transitions > count.exposure_steps {
                return invalid(format!(
                    "{name}: {} transitions in {} steps",
                    count.transitions, count.exposure_steps
                ));
            }
            let fitted = count.transitions as f64 / count.exposure_steps as f64;
            // Strictly inside (0, 1): a chain that never or always moves has no rate,
            // and the filter could never recover from a belief of exactly 0 or 1.
            if !(count.probability > 0.0 && count.probability < 1.0) {
                return invalid(format!(
                    "{name}.probability = {} is not in (0, 1)",
                    count.probability
                ));
            }
            if (count.probability - fitted).abs() > 1e-9 {
                return invalid(format!(
                    "{name}.probability = {} does not match its counts ({fitted})",
                    count.probability
                ));
            }
        }
        if self.onset.probability + self.exit.probability >= 1.0 {
            return invalid(format!(
                "onset + exit probability = {} per step: the chain oscillates and has no \
                 continuous-time equivalent; fit with a shorter step_s",
                self.onset.probability + self.exit.probability
            ));
        }
        Ok(())
    }

    /// The continuous-time chain whose transitions over `step_s` are the fitted ones,
    /// so that the filter can predict over any interval and two half steps make a step.
    pub fn chain(&self) -> Chain {
        let (p, q) = (self.onset.probability, self.exit.probability);
        Chain {
            relaxation_rate_per_s: -(1.0 - p - q).ln() / self.step_s,
            pedestrian_share: p / (p + q),
        }
    }
}

/// A two-state continuous-time Markov chain, by its relaxation rate (the sum of its
/// two rates) and its stationary share of `c = true`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chain {
    pub relaxation_rate_per_s: f64,
    pub pedestrian_share: f64,
}

impl Chain {
    /// `P(c' | c)` over `dt_s`, as `[[from false], [from true]]`.
    pub fn over(&self, dt_s: f64) -> [[f64; 2]; 2] {
        let moved = -(-self.relaxation_rate_per_s * dt_s.max(0.0)).exp_m1();
        let onset = self.pedestrian_share * moved;
        let exit = (1.0 - self.pedestrian_share) * moved;
        [[1.0 - onset, onset], [exit, 1.0 - exit]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_rates_are_valid() {
        let rates = PedestrianRates::shipped().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(rates.step_s, 0.5);
        assert!(rates.onset.exposure_steps > 1000);
        assert!(rates.exit.exposure_steps > 1000);
    }

    #[test]
    fn rates_that_contradict_their_counts_are_refused() {
        let mut rates = PedestrianRates::shipped().unwrap_or_else(|e| panic!("{e}"));
        rates.onset.probability *= 1.5;
        assert!(matches!(rates.validate(), Err(RatesError::Invalid(m)) if m.contains("onset")));
        let mut rates = PedestrianRates::shipped().unwrap_or_else(|e| panic!("{e}"));
        rates.version = 2;
        assert!(rates.validate().is_err());
        assert!(matches!(
            PedestrianRates::from_json("{\"format\": 1}"),
            Err(RatesError::Parse(_))
        ));
    }

    #[test]
    fn the_chain_reproduces_the_fitted_step_and_composes() {
        let rates = PedestrianRates::shipped().unwrap_or_else(|e| panic!("{e}"));
        let chain = rates.chain();
        let step = chain.over(rates.step_s);
        assert!((step[0][1] - rates.onset.probability).abs() < 1e-12);
        assert!((step[1][0] - rates.exit.probability).abs() < 1e-12);
        // Two half steps make one step.
        let half = chain.over(rates.step_s / 2.0);
        let mut twice = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                twice[i][j] = (0..2).map(|k| half[i][k] * half[k][j]).sum();
            }
        }
        for i in 0..2 {
            for j in 0..2 {
                assert!((twice[i][j] - step[i][j]).abs() < 1e-12);
            }
        }
        assert_eq!(chain.over(0.0), [[1.0, 0.0], [0.0, 1.0]]);
    }
}
