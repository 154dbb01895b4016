//! The pedestrian's `c` dynamics, fitted from the simulator's own pedestrian model by
//! `crosswalk-fleet-sim fit-pedestrian` and checked in as `data/pedestrian_rates.json`.
//!
//! The chain has three states, `ahead` (not yet relevant), `relevant` and `passed`,
//! and moves only forward: onset takes `ahead` to `relevant`, exit takes `relevant` to
//! `passed`, which is absorbing. A two-state chain, which could turn relevant again
//! after its pedestrian has left, would make the solved policy wait before the
//! crosswalk for ever: with three pedestrians expected in every four steps, crossing
//! would look worse than never arriving. The simulator's crossing has one pedestrian,
//! who does not come back.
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

/// The fitted chain. `onset`: from `ahead` to `relevant` (a pedestrian begins to be
/// relevant) while the ego approaches; `exit`: from `relevant` to `passed`.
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
        Ok(())
    }

    /// The continuous-time chain whose transitions over `step_s` are the fitted ones,
    /// so that the filter can predict over any interval and two half steps make a step.
    pub fn chain(&self) -> Chain {
        Chain::from_step_probabilities(self.onset.probability, self.exit.probability, self.step_s)
    }
}

/// `ahead`: no relevant pedestrian yet, one may become relevant.
pub const AHEAD: usize = 0;
/// `relevant`: a pedestrian passes SPEC section 2's relevance test.
pub const RELEVANT: usize = 1;
/// `passed`: the pedestrian has been relevant and is no longer; none follows.
pub const PASSED: usize = 2;
/// Number of `c` states.
pub const PEDESTRIAN_STATES: usize = 3;

/// The forward chain `ahead -> relevant -> passed` in continuous time, by its two rates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chain {
    pub onset_rate_per_s: f64,
    pub exit_rate_per_s: f64,
}

impl Chain {
    /// The chain that leaves `ahead` with probability `onset` and `relevant` with
    /// probability `exit` in `step_s`.
    pub fn from_step_probabilities(onset: f64, exit: f64, step_s: f64) -> Chain {
        Chain {
            onset_rate_per_s: -(-onset).ln_1p() / step_s,
            exit_rate_per_s: -(-exit).ln_1p() / step_s,
        }
    }

    /// `P(c' | c)` over `dt_s`, rows and columns in [`AHEAD`], [`RELEVANT`], [`PASSED`]
    /// order.
    pub fn over(&self, dt_s: f64) -> [[f64; PEDESTRIAN_STATES]; PEDESTRIAN_STATES] {
        let dt = dt_s.max(0.0);
        let (on, off) = (self.onset_rate_per_s, self.exit_rate_per_s);
        let stay_ahead = (-on * dt).exp();
        let stay_relevant = (-off * dt).exp();
        // Entered `relevant` at some s in [0, dt] and still there at dt:
        // integral of on e^(-on s) e^(-off (dt - s)) ds.
        let ahead_to_relevant = if (on - off).abs() <= 1e-12 * on.max(off) {
            on * dt * stay_ahead
        } else {
            on * ((-on * dt).exp() - (-off * dt).exp()) / (off - on)
        };
        let ahead_to_passed = (1.0 - stay_ahead - ahead_to_relevant).max(0.0);
        [
            [stay_ahead, ahead_to_relevant, ahead_to_passed],
            [0.0, stay_relevant, 1.0 - stay_relevant],
            [0.0, 0.0, 1.0],
        ]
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
        // The fit sampled relevance once a step: leaving `ahead` is onset, whether or
        // not the pedestrian also left `relevant` within the step.
        assert!((1.0 - step[AHEAD][AHEAD] - rates.onset.probability).abs() < 1e-12);
        assert!((step[RELEVANT][PASSED] - rates.exit.probability).abs() < 1e-12);
        assert_eq!(step[RELEVANT][AHEAD], 0.0, "never relevant again once gone");
        assert_eq!(step[PASSED], [0.0, 0.0, 1.0]);
        for row in step {
            assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            assert!(row.iter().all(|&p| p >= 0.0));
        }
        // Two half steps make one step, and so do the equal-rate chain's.
        for chain in [
            chain,
            Chain {
                onset_rate_per_s: 0.3,
                exit_rate_per_s: 0.3,
            },
        ] {
            let step = chain.over(rates.step_s);
            let half = chain.over(rates.step_s / 2.0);
            for i in 0..PEDESTRIAN_STATES {
                for j in 0..PEDESTRIAN_STATES {
                    let twice: f64 = (0..PEDESTRIAN_STATES)
                        .map(|k| half[i][k] * half[k][j])
                        .sum();
                    assert!((twice - step[i][j]).abs() < 1e-12, "{i} -> {j}");
                }
            }
        }
        assert_eq!(
            chain.over(0.0),
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        );
    }
}
