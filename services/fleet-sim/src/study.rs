//! The paper's Monte Carlo study (SPEC section 4), in-process: the `simulation` table,
//! the four cases (lane A/B, same/opposite side), accepted gaps drawn from the
//! gap-acceptance model, run on every core. Each crossing's gap comes from its own
//! seeded stream, so the results do not depend on how the work was split.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crosswalk_controller::law::{
    ControllerParams, DecisionProfile, Mode, Params, ParamsError, RightOfWayRule,
};

use crate::pedestrian::GapAcceptance;
use crate::scenario::{lane_name, Profile, Side};
use crate::sweep::CASES;
use crate::trial::{run_trial, TrialConfig, TrialOutcome};

/// One crossing of the study.
#[derive(Debug, Clone, Serialize)]
pub struct StudyCrossing {
    pub index: usize,
    pub method: DecisionProfile,
    pub lane: String,
    pub side: Side,
    #[serde(flatten)]
    pub outcome: TrialOutcome,
}

/// Per case and method, as the paper's figures group them.
#[derive(Debug, Clone, Serialize)]
pub struct StudyCase {
    pub lane: String,
    pub side: Side,
    pub method: DecisionProfile,
    pub crossings: usize,
    pub collisions: usize,
    /// The closest any crossing came, m.
    pub min_distance_m: f64,
    /// Mean of the crossings' average speeds, m/s.
    pub avg_speed_mps: f64,
    /// 95th percentile of the crossings' peak |acceleration|, m/s^2.
    pub peak_accel_mps2_p95: f64,
    /// Share of crossings that entered hard braking.
    pub hard_braking_share: f64,
}

/// The study's seed-derived stream for crossing `index`.
fn crossing_rng(seed: u64, index: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index as u64);
    rng
}

/// The `simulation` table with `method`'s decision profile.
pub fn study_params(method: DecisionProfile) -> Result<Params, ParamsError> {
    ControllerParams {
        decision: method,
        ..Profile::Simulation.params()
    }
    .validate()
}

/// Crossing `index` of the study: its case (lane, side) and set-up, whoever runs it.
pub fn crossing_setup(
    params: &Params,
    rule: RightOfWayRule,
    seed: u64,
    index: usize,
) -> (u8, Side, TrialConfig) {
    let (lane, side) = CASES[index % CASES.len()];
    let gap = GapAcceptance::default().sample(&mut crossing_rng(seed, index));
    let config = TrialConfig::new(*params, rule, Profile::Simulation.road(), lane, side, gap);
    (lane, side, config)
}

/// Runs `crossings` crossings for `method`, spread evenly over the four cases.
pub fn run_study(
    crossings: usize,
    method: DecisionProfile,
    rule: RightOfWayRule,
    seed: u64,
    threads: usize,
) -> Result<Vec<StudyCrossing>, ParamsError> {
    let params = study_params(method)?;
    let run_one = |index: usize| {
        let (lane, side, config) = crossing_setup(&params, rule, seed, index);
        StudyCrossing {
            index,
            method,
            lane: lane_name(lane),
            side,
            outcome: run_trial(&config),
        }
    };
    Ok(crate::parallel::map_indexed(crossings, threads, run_one))
}

fn percentile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let rank = ((q * values.len() as f64).ceil() as usize).clamp(1, values.len());
    values[rank - 1]
}

/// Summaries per (lane, side, method), in the order of [`CASES`].
pub fn summarise(crossings: &[StudyCrossing]) -> Vec<StudyCase> {
    let mut cases = Vec::new();
    let methods: Vec<DecisionProfile> = {
        let mut m: Vec<DecisionProfile> = crossings.iter().map(|c| c.method).collect();
        m.dedup();
        m
    };
    for method in methods {
        for (lane, side) in CASES {
            let lane = lane_name(lane);
            let group: Vec<&StudyCrossing> = crossings
                .iter()
                .filter(|c| c.method == method && c.lane == lane && c.side == side)
                .collect();
            if group.is_empty() {
                continue;
            }
            let n = group.len();
            let mut peaks: Vec<f64> = group.iter().map(|c| c.outcome.peak_accel_mps2).collect();
            cases.push(StudyCase {
                lane,
                side,
                method,
                crossings: n,
                collisions: group.iter().filter(|c| c.outcome.collision).count(),
                min_distance_m: group
                    .iter()
                    .map(|c| c.outcome.min_distance_m)
                    .fold(f64::INFINITY, f64::min),
                avg_speed_mps: group.iter().map(|c| c.outcome.avg_speed_mps).sum::<f64>()
                    / n as f64,
                peak_accel_mps2_p95: percentile(&mut peaks, 0.95),
                hard_braking_share: group
                    .iter()
                    .filter(|c| c.outcome.modes.contains(&Mode::HardBraking))
                    .count() as f64
                    / n as f64,
            });
        }
    }
    cases
}
