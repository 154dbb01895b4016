//! The discrete Bayes filter over the pedestrian part of the state, `(c, p)`.
//!
//! Prediction runs the fitted chain for the time since the last update (its rates
//! turned into probabilities for that interval, so the filter does not depend on the
//! perception rate). The update reads one observation per perception: does some
//! pedestrian, seen or held, pass SPEC section 2's relevance test on its position and
//! velocity. That tells `relevant` from the other two; the chain tells `ahead` from
//! `passed`, since only a pedestrian who has been relevant can have passed. The
//! posture has its one value (`stopped`), so the belief is over `c`.

use super::model::{AHEAD, PASSED, PEDESTRIAN_STATES, POSTURES, RELEVANT};
use super::rates::Chain;

/// How far a perception's relevance verdict is trusted. The simulator's perception is
/// exact, a real one is not: a verdict flips the belief in two messages, and a single
/// wrong one cannot drive it to certainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObservationModel {
    /// `P(relevant seen | c = relevant)`.
    pub detection_probability: f64,
    /// `P(relevant seen | c != relevant)`.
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
    /// Certain of `c` (one of [`AHEAD`], [`RELEVANT`], [`PASSED`]).
    pub fn certain(c: usize) -> Belief {
        let mut probabilities = [0.0; PEDESTRIAN_STATES * POSTURES.len()];
        probabilities[c.min(PEDESTRIAN_STATES - 1) * POSTURES.len()] = 1.0;
        Belief { probabilities }
    }

    /// `P(c)` for each `c`, normalised (a negative or non-finite share counts as 0; all
    /// zero is certainty of `ahead`).
    pub fn from_shares(shares: [f64; PEDESTRIAN_STATES]) -> Belief {
        let clean = shares.map(|p| if p.is_finite() { p.max(0.0) } else { 0.0 });
        let total: f64 = clean.iter().sum();
        if total <= 0.0 {
            return Belief::certain(AHEAD);
        }
        let mut probabilities = [0.0; PEDESTRIAN_STATES * POSTURES.len()];
        for (c, share) in clean.iter().enumerate() {
            probabilities[c * POSTURES.len()] = share / total;
        }
        Belief { probabilities }
    }

    /// `P(c)`, summed over postures.
    pub fn pedestrian(&self, c: usize) -> f64 {
        self.probabilities[c * POSTURES.len()..(c + 1) * POSTURES.len()]
            .iter()
            .sum()
    }

    /// `P(c = relevant)`.
    pub fn relevant_probability(&self) -> f64 {
        self.pedestrian(RELEVANT)
    }

    /// `P(c = passed)`.
    pub fn passed_probability(&self) -> f64 {
        self.pedestrian(PASSED)
    }

    /// The chain run for `dt_s` (postures stay as they are).
    pub fn predicted(&self, chain: &Chain, dt_s: f64) -> Belief {
        let transition = chain.over(dt_s);
        let postures = POSTURES.len();
        let mut next = Belief {
            probabilities: [0.0; PEDESTRIAN_STATES * POSTURES.len()],
        };
        for p in 0..postures {
            for (c, row) in transition.iter().enumerate() {
                let from = self.probabilities[c * postures + p];
                for (c_next, &moved) in row.iter().enumerate() {
                    next.probabilities[c_next * postures + p] += from * moved;
                }
            }
        }
        next
    }

    /// Bayes' rule for one observation. A belief the observation rules out entirely
    /// (it cannot, with likelihoods inside (0, 1)) would restart from the observation.
    pub fn updated(&self, relevant_seen: bool, model: &ObservationModel) -> Belief {
        let likelihood = |c: usize| {
            let p = if c == RELEVANT {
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
            return Belief::certain(if relevant_seen { RELEVANT } else { AHEAD });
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

    const CHAIN: Chain = Chain {
        onset_rate_per_s: 0.25,
        exit_rate_per_s: 0.1,
    };

    #[test]
    fn observations_move_the_belief_and_a_pedestrian_gone_stays_gone() {
        let prior = Belief::certain(AHEAD).predicted(&CHAIN, 0.5);
        assert!(prior.relevant_probability() > 0.0 && prior.relevant_probability() < 0.2);
        let once = prior.updated(true, &OBSERVATION_MODEL);
        let twice = once.updated(true, &OBSERVATION_MODEL);
        assert!(once.relevant_probability() > 0.8);
        assert!(twice.relevant_probability() > 0.99);
        // No longer seen after it was: it has passed (it cannot be ahead again).
        let gone = twice
            .predicted(&CHAIN, 0.5)
            .updated(false, &OBSERVATION_MODEL)
            .predicted(&CHAIN, 0.5)
            .updated(false, &OBSERVATION_MODEL);
        assert!(gone.passed_probability() > 0.9, "{gone:?}");
        // What is left of `ahead` is the prior's, which no sighting can tell from
        // `passed`: both see nobody.
        assert!(gone.pedestrian(AHEAD) < 0.02, "{gone:?}");
        // And stays so: `passed` is absorbing.
        let later = gone.predicted(&CHAIN, 1000.0);
        assert!((later.passed_probability() - 1.0).abs() < 1e-9);
        // Never seen for long, the chain expects the pedestrian to have come and gone.
        let settled = Belief::certain(AHEAD).predicted(&CHAIN, 1000.0);
        assert!((settled.passed_probability() - 1.0).abs() < 1e-9);
        let total: f64 = settled.probabilities.iter().sum();
        assert!((total - 1.0).abs() < 1e-12);
    }

    #[test]
    fn prediction_over_two_halves_is_prediction_over_the_whole() {
        let b = Belief::from_shares([0.5, 0.3, 0.2]);
        let whole = b.predicted(&CHAIN, 0.5);
        let halves = b.predicted(&CHAIN, 0.25).predicted(&CHAIN, 0.25);
        for c in 0..PEDESTRIAN_STATES {
            assert!((whole.pedestrian(c) - halves.pedestrian(c)).abs() < 1e-12);
        }
    }

    #[test]
    fn shares_are_normalised_and_garbage_is_refused() {
        let b = Belief::from_shares([2.0, 1.0, 1.0]);
        assert_eq!(b.pedestrian(AHEAD), 0.5);
        assert_eq!(b.relevant_probability(), 0.25);
        assert_eq!(
            Belief::from_shares([f64::NAN, -1.0, 0.0]),
            Belief::certain(AHEAD)
        );
    }
}
