//! The discrete Bayes filter over the pedestrian part of the state, `(c, p)`.
//!
//! Prediction runs the fitted chain for the time since the last update (its rates
//! turned into probabilities for that interval, so the filter does not depend on the
//! perception rate). The update reads one observation per perception: does some
//! pedestrian, seen or held, pass SPEC section 2's relevance test on its position and
//! velocity. The posture has its one value (`stopped`), so the belief is over `c`.

use super::model::{PEDESTRIAN_STATES, POSTURES};
use super::rates::Chain;

/// How far a perception's relevance verdict is trusted. The simulator's perception is
/// exact, a real one is not: a verdict flips the belief in two messages, and a single
/// wrong one cannot drive it to certainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObservationModel {
    /// `P(relevant seen | c)`.
    pub detection_probability: f64,
    /// `P(relevant seen | not c)`.
    pub false_alarm_probability: f64,
}

/// The observation model the policy uses.
pub const OBSERVATION_MODEL: ObservationModel = ObservationModel {
    detection_probability: 0.99,
    false_alarm_probability: 0.01,
};

/// `b(c, p)`, indexed `c * postures + p`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Belief {
    pub probabilities: [f64; PEDESTRIAN_STATES * POSTURES.len()],
}

impl Belief {
    /// Certain of `c`.
    pub fn certain(pedestrian: bool) -> Belief {
        let mut probabilities = [0.0; PEDESTRIAN_STATES * POSTURES.len()];
        probabilities[usize::from(pedestrian) * POSTURES.len()] = 1.0;
        Belief { probabilities }
    }

    /// `P(c = true)` as the belief's only number.
    pub fn with_pedestrian_probability(p: f64) -> Belief {
        let p = p.clamp(0.0, 1.0);
        let mut probabilities = [0.0; PEDESTRIAN_STATES * POSTURES.len()];
        probabilities[0] = 1.0 - p;
        probabilities[POSTURES.len()] = p;
        Belief { probabilities }
    }

    /// `P(c)`, summed over postures.
    pub fn pedestrian(&self, c: usize) -> f64 {
        self.probabilities[c * POSTURES.len()..(c + 1) * POSTURES.len()]
            .iter()
            .sum()
    }

    pub fn pedestrian_probability(&self) -> f64 {
        self.pedestrian(1)
    }

    /// The chain run for `dt_s` (postures stay as they are).
    pub fn predicted(&self, chain: &Chain, dt_s: f64) -> Belief {
        let [[_, onset], [exit, _]] = chain.over(dt_s);
        let postures = POSTURES.len();
        let mut next = *self;
        for p in 0..postures {
            let clear = self.probabilities[p];
            let pedestrian = self.probabilities[postures + p];
            next.probabilities[p] = clear * (1.0 - onset) + pedestrian * exit;
            next.probabilities[postures + p] = clear * onset + pedestrian * (1.0 - exit);
        }
        next
    }

    /// Bayes' rule for one observation. A belief the observation rules out entirely
    /// (it cannot, with likelihoods inside (0, 1)) would restart from the observation.
    pub fn updated(&self, relevant_seen: bool, model: &ObservationModel) -> Belief {
        let likelihood = |c: usize| {
            let p = if c == 1 {
                model.detection_probability
            } else {
                model.false_alarm_probability
            };
            if relevant_seen {
                p
            } else {
                1.0 - p
            }
        };
        let postures = POSTURES.len();
        let mut next = *self;
        let mut total = 0.0;
        for (i, probability) in next.probabilities.iter_mut().enumerate() {
            *probability *= likelihood(i / postures);
            total += *probability;
        }
        if !(total > 0.0 && total.is_finite()) {
            return Belief::certain(relevant_seen);
        }
        for probability in &mut next.probabilities {
            *probability /= total;
        }
        next
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observations_move_the_belief_and_the_chain_pulls_it_back() {
        let prior = Belief::with_pedestrian_probability(0.05);
        let once = prior.updated(true, &OBSERVATION_MODEL);
        let twice = once.updated(true, &OBSERVATION_MODEL);
        assert!(once.pedestrian_probability() > 0.8);
        assert!(twice.pedestrian_probability() > 0.99);
        let cleared = twice
            .updated(false, &OBSERVATION_MODEL)
            .updated(false, &OBSERVATION_MODEL);
        assert!(cleared.pedestrian_probability() < 0.5);
        // Long enough without observations, the chain reaches its stationary share.
        let chain = Chain {
            relaxation_rate_per_s: 0.3,
            pedestrian_share: 0.25,
        };
        let settled = Belief::certain(false).predicted(&chain, 1000.0);
        assert!((settled.pedestrian_probability() - 0.25).abs() < 1e-9);
        let total: f64 = settled.probabilities.iter().sum();
        assert!((total - 1.0).abs() < 1e-12);
    }

    #[test]
    fn prediction_over_two_halves_is_prediction_over_the_whole() {
        let chain = Chain {
            relaxation_rate_per_s: 0.33,
            pedestrian_share: 0.75,
        };
        let b = Belief::with_pedestrian_probability(0.3);
        let whole = b.predicted(&chain, 0.5);
        let halves = b.predicted(&chain, 0.25).predicted(&chain, 0.25);
        assert!((whole.pedestrian_probability() - halves.pedestrian_probability()).abs() < 1e-12);
    }
}
