//! The six trials of the paper's experimental table (SPEC section 3.4), replayed with the test
//! vehicle's 0.5 s actuation delay.

use serde::Serialize;

use crosswalk_law::rule_table::{RuleTable, StateCode};
use crosswalk_law::{DecisionProfile, Mode, RightOfWayRule};

use crate::scenario::{Profile, Side};
use crate::trial::{run_trial_traced, TraceSample, TrialConfig, TrialOutcome};

/// One row of the paper's table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperTrial {
    pub trial: u8,
    pub gap_s: f64,
    pub side: Side,
    pub paper_mode: Mode,
}

/// Table "Experimental Parameters": "right" is the ego's curb (same side).
pub const PAPER_TRIALS: [PaperTrial; 6] = [
    PaperTrial {
        trial: 1,
        gap_s: 4.0,
        side: Side::Same,
        paper_mode: Mode::Yielding,
    },
    PaperTrial {
        trial: 2,
        gap_s: 1.0,
        side: Side::Same,
        paper_mode: Mode::SpeedUp,
    },
    PaperTrial {
        trial: 3,
        gap_s: 7.0,
        side: Side::Same,
        paper_mode: Mode::Yielding,
    },
    PaperTrial {
        trial: 4,
        gap_s: 2.5,
        side: Side::Same,
        paper_mode: Mode::HardBraking,
    },
    PaperTrial {
        trial: 5,
        gap_s: 3.0,
        side: Side::Opposite,
        paper_mode: Mode::Yielding,
    },
    PaperTrial {
        trial: 6,
        gap_s: 1.0,
        side: Side::Opposite,
        paper_mode: Mode::SpeedUp,
    },
];

/// The actuation delay of the paper's test vehicle, s.
pub const TEST_VEHICLE_DELAY_S: f64 = 0.5;

/// A replayed trial beside what the paper reports.
#[derive(Debug, Clone, Serialize)]
pub struct PaperTrialResult {
    pub trial: u8,
    pub gap_s: f64,
    pub side: Side,
    pub paper_mode: Mode,
    /// The first mode left `driving` for.
    pub entered_mode: Mode,
    pub modes: Vec<Mode>,
    pub peak_decel_mps2: f64,
    pub peak_accel_mps2: f64,
    /// `d` when the vehicle first came to rest (negative: past the stopping point).
    pub stop_distance_m: Option<f64>,
    pub min_distance_m: f64,
    pub collision: bool,
    #[serde(skip)]
    pub outcome: TrialOutcome,
    #[serde(skip)]
    pub trace: Vec<TraceSample>,
}

/// The experiments ran near Berkeley: California's rule.
pub fn experiment_rule() -> RightOfWayRule {
    StateCode::parse("CA")
        .ok()
        .and_then(|code| RuleTable::shipped().get(code).map(|row| row.rule))
        .unwrap_or(RightOfWayRule::CONSERVATIVE)
}

/// Replays one trial with the `paper` decision profile.
pub fn replay(
    trial: &PaperTrial,
    decision: DecisionProfile,
    plant_delay_s: f64,
) -> PaperTrialResult {
    let profile = Profile::Experimental;
    let params = crosswalk_law::ControllerParams {
        decision,
        ..profile.params()
    };
    // The experimental table is valid by construction (checked in the law's tests).
    let params = params
        .validate()
        .unwrap_or_else(|err| panic!("experimental table: {err}"));
    let mut config = TrialConfig::new(
        params,
        experiment_rule(),
        profile.road(),
        0,
        trial.side,
        trial.gap_s,
    );
    config.plant_delay_s = plant_delay_s;
    let (outcome, trace) = run_trial_traced(&config);
    PaperTrialResult {
        trial: trial.trial,
        gap_s: trial.gap_s,
        side: trial.side,
        paper_mode: trial.paper_mode,
        entered_mode: outcome.modes.get(1).copied().unwrap_or(Mode::Driving),
        modes: outcome.modes.clone(),
        peak_decel_mps2: outcome.peak_decel_mps2,
        peak_accel_mps2: outcome.peak_accel_mps2,
        stop_distance_m: outcome.stop_distance_m,
        min_distance_m: outcome.min_distance_m,
        collision: outcome.collision,
        outcome,
        trace,
    }
}

/// All six, as the paper ran them: `paper` profile, 0.5 s delay.
pub fn replay_all() -> Vec<PaperTrialResult> {
    PAPER_TRIALS
        .iter()
        .map(|trial| replay(trial, DecisionProfile::Paper, TEST_VEHICLE_DELAY_S))
        .collect()
}
