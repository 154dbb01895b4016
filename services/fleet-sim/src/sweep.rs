//! A deterministic sweep of accepted gaps over the paper's four cases (lane A/B, same
//! and opposite side) with the `simulation` table, for both decision profiles.

use serde::Serialize;

use crosswalk_law::policy::HybridLaw;
use crosswalk_law::{ControllerParams, DecisionProfile, Mode, ParamsError, RightOfWayRule};

use crate::scenario::{lane_name, Profile, Side};
use crate::trial::{SharedApproach, TrialConfig, TrialOutcome};

/// The four cases of the paper's Fig. 4 and 5.
pub const CASES: [(u8, Side); 4] = [
    (0, Side::Same),
    (1, Side::Same),
    (0, Side::Opposite),
    (1, Side::Opposite),
];

/// One crossing of the sweep.
#[derive(Debug, Clone, Serialize)]
pub struct SweepRow {
    pub decision: DecisionProfile,
    pub lane: String,
    pub side: Side,
    #[serde(flatten)]
    pub outcome: TrialOutcome,
}

/// Per case and profile.
#[derive(Debug, Clone, Serialize)]
pub struct CaseSummary {
    pub decision: DecisionProfile,
    pub lane: String,
    pub side: Side,
    pub crossings: usize,
    pub collisions: usize,
    pub min_distance_m: f64,
    pub mean_avg_speed_mps: f64,
    pub max_peak_accel_mps2: f64,
    /// Crossings that entered `hard_braking`.
    pub hard_braking: usize,
    /// Crossings whose peak acceleration exceeded `a_cmf` (+0.01).
    pub above_comfort: usize,
    pub legality_violations: u32,
    pub legality_violations_speed_up: u32,
}

/// Gaps `step, 2 step, ..` up to `max_gap_s`.
pub fn gap_grid(step_s: f64, max_gap_s: f64) -> Vec<f64> {
    let count = (max_gap_s / step_s).round() as usize;
    (1..=count).map(|i| i as f64 * step_s).collect()
}

/// Runs every gap of `gaps` in every case, for `decision`, under `rule`.
pub fn sweep(
    decision: DecisionProfile,
    rule: RightOfWayRule,
    gaps: &[f64],
) -> Result<Vec<SweepRow>, ParamsError> {
    let profile = Profile::Simulation;
    let params = ControllerParams {
        decision,
        ..profile.params()
    }
    .validate()?;
    let mut rows = Vec::with_capacity(gaps.len() * CASES.len());
    for (lane, side) in CASES {
        // The accepted gap is the approach's to ignore: each gap below sets its own.
        let case = TrialConfig::new(params, rule, profile.road(), lane, side, 0.0);
        let approach = SharedApproach::new(&case, &HybridLaw);
        for &gap in gaps {
            rows.push(SweepRow {
                decision,
                lane: lane_name(lane),
                side,
                outcome: approach.run(gap, &HybridLaw),
            });
        }
    }
    Ok(rows)
}

/// Summaries per (profile, lane, side), in the order the rows came.
pub fn summarise(rows: &[SweepRow], comfort_accel_mps2: f64) -> Vec<CaseSummary> {
    let mut summaries: Vec<CaseSummary> = Vec::new();
    for row in rows {
        let index = summaries
            .iter()
            .position(|s| s.decision == row.decision && s.lane == row.lane && s.side == row.side);
        let summary = match index {
            Some(i) => &mut summaries[i],
            None => {
                summaries.push(CaseSummary {
                    decision: row.decision,
                    lane: row.lane.clone(),
                    side: row.side,
                    crossings: 0,
                    collisions: 0,
                    min_distance_m: f64::INFINITY,
                    mean_avg_speed_mps: 0.0,
                    max_peak_accel_mps2: 0.0,
                    hard_braking: 0,
                    above_comfort: 0,
                    legality_violations: 0,
                    legality_violations_speed_up: 0,
                });
                let last = summaries.len() - 1;
                &mut summaries[last]
            }
        };
        let o = &row.outcome;
        summary.crossings += 1;
        summary.collisions += usize::from(o.collision);
        summary.min_distance_m = summary.min_distance_m.min(o.min_distance_m);
        summary.mean_avg_speed_mps += o.avg_speed_mps;
        summary.max_peak_accel_mps2 = summary.max_peak_accel_mps2.max(o.peak_accel_mps2);
        summary.hard_braking += usize::from(o.modes.contains(&Mode::HardBraking));
        summary.above_comfort += usize::from(o.peak_accel_mps2 > comfort_accel_mps2 + 0.01);
        summary.legality_violations += o.legality_violations;
        summary.legality_violations_speed_up += o.legality_violations_speed_up;
    }
    for summary in &mut summaries {
        summary.mean_avg_speed_mps /= summary.crossings.max(1) as f64;
    }
    summaries
}
