//! The paper's Monte Carlo study (SPEC section 4), in-process: the `simulation` table,
//! the four cases (lane A/B, same/opposite side), accepted gaps drawn from the
//! gap-acceptance model, run on every core. Each crossing's gap comes from its own
//! seeded stream, so the results do not depend on how the work was split.

use std::ops::Range;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crosswalk_law::policy::pomdp::{PedestrianRates, PomdpError, QmdpPolicy};
use crosswalk_law::policy::{HybridLaw, PolicyKind};
use crosswalk_law::{ControllerParams, DecisionProfile, Mode, Params, ParamsError, RightOfWayRule};

use crate::pedestrian::GapAcceptance;
use crate::scenario::{lane_name, Profile, Side};
use crate::sweep::CASES;
use crate::trial::{SharedApproach, TrialConfig, TrialOutcome};

/// A method the study compares: the hybrid controller with either decision profile,
/// or the POMDP baseline (SPEC section 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The hybrid controller, `paper` decision profile.
    Paper,
    /// The hybrid controller, `guarded` decision profile.
    Guarded,
    /// The POMDP solved by QMDP, with the shipped pedestrian rates.
    Pomdp,
}

impl Method {
    pub const ALL: [Method; 3] = [Method::Paper, Method::Guarded, Method::Pomdp];

    /// The name in the CSV, the JSON and the figures' legends.
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Paper => "paper",
            Method::Guarded => "guarded",
            Method::Pomdp => "pomdp",
        }
    }

    /// The hybrid decision profile, for the hybrid methods.
    pub fn decision(self) -> Option<DecisionProfile> {
        match self {
            Method::Paper => Some(DecisionProfile::Paper),
            Method::Guarded => Some(DecisionProfile::Guarded),
            Method::Pomdp => None,
        }
    }
}

impl From<DecisionProfile> for Method {
    fn from(decision: DecisionProfile) -> Method {
        match decision {
            DecisionProfile::Paper => Method::Paper,
            DecisionProfile::Guarded => Method::Guarded,
        }
    }
}

/// Why a study could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StudyError {
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error(transparent)]
    Pomdp(#[from] PomdpError),
}

/// One crossing of the study.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StudyCrossing {
    pub index: usize,
    pub method: Method,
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
    pub method: Method,
    pub crossings: usize,
    pub collisions: usize,
    /// Crossings whose rear had not cleared the crosswalk when the crossing was cut off
    /// (`TrialConfig::max_duration_s`).
    pub uncleared: usize,
    /// The closest any crossing came, m.
    pub min_distance_m: f64,
    /// Mean of the crossings' average speeds, m/s.
    pub avg_speed_mps: f64,
    /// 95th percentile of the crossings' peak |acceleration|, m/s^2.
    pub peak_accel_mps2_p95: f64,
    /// Largest peak |acceleration| of any crossing, m/s^2.
    pub peak_accel_mps2_max: f64,
    /// Share of crossings that entered hard braking (the hybrid's mode; the POMDP has
    /// none and reports 0).
    pub hard_braking_share: f64,
    /// Share of crossings whose speed fell below [`SLOWED_FRACTION`] of the speed limit.
    pub slowed_share: f64,
    /// Median peak deceleration of the crossings that slowed, m/s^2 (NaN if none did).
    pub median_peak_decel_mps2_slowed: f64,
}

/// A crossing "slowed down" when its speed fell below this fraction of the limit it
/// started at: the hybrid holds the limit exactly while driving, so any yield shows.
pub const SLOWED_FRACTION: f64 = 0.9;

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

/// The `simulation` table as `method` runs it: the hybrid with its decision profile,
/// or the POMDP policy (what a controller on the bus must be set to).
pub fn method_params(method: Method) -> Result<Params, ParamsError> {
    match method.decision() {
        Some(decision) => study_params(decision),
        None => ControllerParams {
            policy: PolicyKind::Pomdp,
            ..Profile::Simulation.params()
        }
        .validate(),
    }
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

/// Runs `crossings` crossings for the hybrid controller with `decision`, spread
/// evenly over the four cases.
pub fn run_study(
    crossings: usize,
    decision: DecisionProfile,
    rule: RightOfWayRule,
    seed: u64,
    threads: usize,
) -> Result<Vec<StudyCrossing>, ParamsError> {
    let params = study_params(decision)?;
    Ok(run_cases(
        crossings,
        0..crossings,
        decision.into(),
        &params,
        &HybridLaw,
        rule,
        seed,
        threads,
    )
    .crossings)
}

/// Runs `crossings` crossings for `method`. The POMDP is solved once, for the
/// `simulation` table and the shipped pedestrian rates, and shared by every thread.
pub fn run_method(
    crossings: usize,
    method: Method,
    rule: RightOfWayRule,
    seed: u64,
    threads: usize,
) -> Result<Vec<StudyCrossing>, StudyError> {
    Ok(run_method_part(crossings, 0..crossings, method, rule, seed, threads)?.crossings)
}

/// What a run of the study's crossings gives.
#[derive(Debug, Clone)]
pub struct MethodRun {
    /// In index order.
    pub crossings: Vec<StudyCrossing>,
    /// How many of them were stepped: each other one is a stepped crossing of its case
    /// whose pedestrian stepped off at the same step (see [`SharedApproach::step_off`]),
    /// with its own accepted gap.
    pub stepped: usize,
}

/// Crossings `indices` of a `crossings`-crossing study of `method`: exactly those rows
/// of [`run_method`]'s answer, whichever machine runs them.
pub fn run_method_part(
    crossings: usize,
    indices: Range<usize>,
    method: Method,
    rule: RightOfWayRule,
    seed: u64,
    threads: usize,
) -> Result<MethodRun, StudyError> {
    let indices = indices.start.min(crossings)..indices.end.min(crossings);
    let params = method_params(method)?;
    match method.decision() {
        Some(_) => Ok(run_cases(
            crossings, indices, method, &params, &HybridLaw, rule, seed, threads,
        )),
        None => {
            let rates = PedestrianRates::shipped().map_err(PomdpError::from)?;
            let policy = QmdpPolicy::solve(&params, &rates)?;
            Ok(run_cases(
                crossings, indices, method, &params, &policy, rule, seed, threads,
            ))
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn run_cases<P>(
    crossings: usize,
    indices: Range<usize>,
    method: Method,
    params: &Params,
    policy: &P,
    rule: RightOfWayRule,
    seed: u64,
    threads: usize,
) -> MethodRun
where
    P: crosswalk_law::policy::Policy + Sync,
    P::Memory: Sync,
{
    // Crossing `index` is of case `index % CASES.len()`: the first crossings set up one
    // approach per case, shared by every thread.
    let approaches: Vec<SharedApproach<P::Memory>> =
        crate::parallel::map_indexed(crossings.min(CASES.len()), threads, |index| {
            let (_, _, config) = crossing_setup(params, rule, seed, index);
            SharedApproach::new(&config, policy)
        });
    let start = indices.start;
    let drawn = crate::parallel::map_indexed(indices.len(), threads, |i| {
        let index = start + i;
        let (lane, side, config) = crossing_setup(params, rule, seed, index);
        let case = index % CASES.len();
        let step_off = approaches[case].step_off(config.accepted_gap_s);
        (lane, side, config.accepted_gap_s, (case, step_off))
    });
    // The steps are 10 ms, so a case's pedestrians step off at one of a few hundred
    // steps: each of those crossings is stepped once, for the first crossing that meets
    // it, and the others take its outcome with their own gap.
    let mut first_of = std::collections::HashMap::new();
    let mut stepped = Vec::new();
    let slots: Vec<usize> = drawn
        .iter()
        .enumerate()
        .map(|(i, &(_, _, _, key))| {
            *first_of.entry(key).or_insert_with(|| {
                stepped.push(i);
                stepped.len() - 1
            })
        })
        .collect();
    let outcomes = crate::parallel::map_indexed(stepped.len(), threads, |j| {
        let (_, _, gap_s, (case, _)) = drawn[stepped[j]];
        approaches[case].run(gap_s, policy)
    });
    let crossings = drawn
        .iter()
        .zip(slots)
        .enumerate()
        .map(
            |(i, (&(lane, side, accepted_gap_s, _), slot))| StudyCrossing {
                index: start + i,
                method,
                lane: lane_name(lane),
                side,
                outcome: TrialOutcome {
                    accepted_gap_s,
                    ..outcomes[slot].clone()
                },
            },
        )
        .collect();
    MethodRun {
        crossings,
        stepped: stepped.len(),
    }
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
    let methods: Vec<Method> = {
        let mut m: Vec<Method> = crossings.iter().map(|c| c.method).collect();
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
            let slowed: Vec<&&StudyCrossing> = group
                .iter()
                .filter(|c| c.outcome.min_speed_mps < SLOWED_FRACTION * c.outcome.start_speed_mps)
                .collect();
            let mut slowed_decels: Vec<f64> =
                slowed.iter().map(|c| c.outcome.peak_decel_mps2).collect();
            cases.push(StudyCase {
                lane,
                side,
                method,
                crossings: n,
                collisions: group.iter().filter(|c| c.outcome.collision).count(),
                uncleared: group.iter().filter(|c| !c.outcome.cleared).count(),
                min_distance_m: group
                    .iter()
                    .map(|c| c.outcome.min_distance_m)
                    .fold(f64::INFINITY, f64::min),
                avg_speed_mps: group.iter().map(|c| c.outcome.avg_speed_mps).sum::<f64>()
                    / n as f64,
                peak_accel_mps2_p95: percentile(&mut peaks, 0.95),
                peak_accel_mps2_max: peaks.iter().copied().fold(0.0, f64::max),
                hard_braking_share: group
                    .iter()
                    .filter(|c| c.outcome.modes.contains(&Mode::HardBraking))
                    .count() as f64
                    / n as f64,
                slowed_share: slowed.len() as f64 / n as f64,
                median_peak_decel_mps2_slowed: percentile(&mut slowed_decels, 0.5),
            });
        }
    }
    cases
}
