//! The POMDP baseline of SPEC section 6 (Thornton 2018), solved by QMDP.
//!
//! Offline: [`solve`] runs value iteration on the fully observed MDP of [`model`] and
//! returns `Q(s, a)`; [`QTable::to_bytes`] and [`QTable::from_bytes`] let the service
//! cache it on disk (the library does no I/O).
//!
//! Online, every tick: the Bayes filter of [`filter`] updates the belief over the
//! pedestrian's part of the state from the perception, and the policy takes
//! `a = argmax_a sum_s b(s) Q(s, a)`. The vehicle's own part of the state, `(v, d)`,
//! is measured, not believed: `Q` is interpolated bilinearly between the four grid
//! cells around it (beyond the grid, the nearest edge), and `a_prev` is the action
//! the policy chose last tick.

use serde::Serialize;

use crate::{
    input_fault, Cause, Command, Inputs, Mode, Params, Reason, RightOfWayRule, Scene, TrackMemory,
};

pub mod filter;
pub mod model;
pub mod rates;
pub mod solve;
pub mod table;

pub use filter::{Belief, ObservationModel, OBSERVATION_MODEL};
pub use model::{
    ModelError, PomdpModel, Posture, ACTIONS_MPS2, ACTION_COUNT, AHEAD, HOLD_ACTION, PASSED,
    PEDESTRIAN_STATES, RELEVANT,
};
pub use rates::{Chain, PedestrianRates, RatesError};
pub use solve::{bellman_residual, solve, QTable, SolveError};
pub use table::TableError;

use super::Policy;

/// Why a POMDP policy could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PomdpError {
    #[error(transparent)]
    Rates(#[from] RatesError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Solve(#[from] SolveError),
    #[error("cached Q table refused: {0}")]
    Table(#[from] TableError),
}

/// The controller parameters a table was solved for (the ones [`PomdpModel::new`]
/// reads).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SolvedFor {
    pub speed_limit_mps: f64,
    pub stop_offset_m: f64,
    pub vehicle_length_m: f64,
}

impl SolvedFor {
    fn of(params: &Params) -> SolvedFor {
        SolvedFor {
            speed_limit_mps: params.speed_limit_mps,
            stop_offset_m: params.stop_offset_m,
            vehicle_length_m: params.vehicle_length_m,
        }
    }
}

/// The QMDP policy: a solved table and the chain its filter predicts with.
#[derive(Debug, Clone)]
pub struct QmdpPolicy {
    table: QTable,
    chain: Chain,
    /// The belief before any perception: one model step of the chain from `ahead`, so
    /// a first sighting can move it (a belief of exactly 0 never would).
    prior: Belief,
    observation: ObservationModel,
    solved_for: SolvedFor,
}

/// The model for these parameters and rates: what [`QmdpPolicy`] solves, and whose
/// [`PomdpModel::key`] names its cached table.
pub fn model_for(params: &Params, rates: &PedestrianRates) -> Result<PomdpModel, PomdpError> {
    Ok(PomdpModel::new(params, rates)?)
}

impl QmdpPolicy {
    /// Solves the model for `params` and `rates`.
    pub fn solve(params: &Params, rates: &PedestrianRates) -> Result<QmdpPolicy, PomdpError> {
        let model = model_for(params, rates)?;
        let table = solve(&model)?;
        Ok(QmdpPolicy::with_table(table, params, rates))
    }

    /// The policy of a cached table, if the bytes hold the table for `params` and
    /// `rates`.
    pub fn from_cached(
        bytes: &[u8],
        params: &Params,
        rates: &PedestrianRates,
    ) -> Result<QmdpPolicy, PomdpError> {
        let model = model_for(params, rates)?;
        let table = QTable::from_bytes(bytes, &model)?;
        Ok(QmdpPolicy::with_table(table, params, rates))
    }

    fn with_table(table: QTable, params: &Params, rates: &PedestrianRates) -> QmdpPolicy {
        let chain = rates.chain();
        let prior = Belief::certain(model::AHEAD).predicted(&chain, table.model().step_s);
        QmdpPolicy {
            table,
            chain,
            prior,
            observation: OBSERVATION_MODEL,
            solved_for: SolvedFor::of(params),
        }
    }

    pub fn table(&self) -> &QTable {
        &self.table
    }

    pub fn model(&self) -> &PomdpModel {
        self.table.model()
    }

    /// Whether the table was solved for these parameters (the service re-solves when
    /// they change; a table used with others still acts, on the numbers it knows).
    pub fn is_solved_for(&self, params: &Params) -> bool {
        self.solved_for == SolvedFor::of(params)
    }

    pub fn solved_for(&self) -> SolvedFor {
        self.solved_for
    }

    /// `sum_s b(s) Q(s, a)` for every action, at measured speed and distance, with the
    /// vehicle part interpolated between grid cells.
    pub fn action_values(
        &self,
        belief: &Belief,
        speed_mps: f64,
        distance_to_stop_m: f64,
        previous_action: usize,
    ) -> [f64; ACTION_COUNT] {
        let model = self.model();
        let a_prev = previous_action.min(ACTION_COUNT - 1);
        let (v_cells, v_weights) = axis(speed_mps / model.speed_step_mps, model.speed_cells() - 1);
        let (d_cells, d_weights) = axis(
            distance_to_stop_m / model.distance_step_m + model.past_stop_cells() as f64,
            model.distance_cells() - 1,
        );
        let mut values = [0.0; ACTION_COUNT];
        for c in 0..model::PEDESTRIAN_STATES {
            let b = belief.pedestrian(c);
            if b == 0.0 {
                continue;
            }
            for (&v, &wv) in v_cells.iter().zip(&v_weights) {
                for (&d, &wd) in d_cells.iter().zip(&d_weights) {
                    let w = b * wv * wd;
                    if w == 0.0 {
                        continue;
                    }
                    let row = model.index(v, c, d, a_prev, 0);
                    for (value, q) in values
                        .iter_mut()
                        .zip(&self.table.values()[row..row + ACTION_COUNT])
                    {
                        *value += w * q;
                    }
                }
            }
        }
        values
    }

    /// QMDP's action: the argmax of [`QmdpPolicy::action_values`] (the first of equals).
    pub fn choose(
        &self,
        belief: &Belief,
        speed_mps: f64,
        distance_to_stop_m: f64,
        previous_action: usize,
    ) -> usize {
        let values = self.action_values(belief, speed_mps, distance_to_stop_m, previous_action);
        let mut best = 0;
        for (a, &value) in values.iter().enumerate() {
            if value > values[best] {
                best = a;
            }
        }
        best
    }
}

/// Two neighbouring cells of a grid axis and their linear weights, `position` in cell
/// units, clamped to `[0, last]`.
#[inline]
fn axis(position: f64, last: usize) -> ([usize; 2], [f64; 2]) {
    let position = if position.is_nan() {
        0.0
    } else {
        position.clamp(0.0, last as f64)
    };
    let low = (position.floor() as usize).min(last);
    let high = (low + 1).min(last);
    let toward_high = position - low as f64;
    ([low, high], [1.0 - toward_high, toward_high])
}

/// The last valid measurement, dead-reckoned through the commands issued since.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Estimate {
    stamp_ns: u64,
    distance_to_stop_m: f64,
    speed_mps: f64,
}

/// What the QMDP policy remembers per vehicle. Fixed size: a tick never allocates.
#[derive(Debug, Clone)]
pub struct QmdpMemory {
    belief: Option<Belief>,
    belief_stamp_ns: u64,
    last_stamp_ns: Option<u64>,
    last_action: usize,
    last_accel_mps2: f64,
    tracks: TrackMemory,
    estimate: Option<Estimate>,
    mode: Mode,
    reason: Reason,
}

impl Default for QmdpMemory {
    fn default() -> Self {
        QmdpMemory {
            belief: None,
            belief_stamp_ns: 0,
            last_stamp_ns: None,
            last_action: HOLD_ACTION,
            last_accel_mps2: 0.0,
            tracks: TrackMemory::default(),
            estimate: None,
            mode: Mode::Driving,
            reason: Reason::new(Cause::NoRelevantPedestrian, RightOfWayRule::CONSERVATIVE),
        }
    }
}

impl QmdpMemory {
    /// The belief after the last valid perception, if there was one.
    pub fn belief(&self) -> Option<Belief> {
        self.belief
    }

    /// The action chosen last (an index into [`ACTIONS_MPS2`]).
    pub fn last_action(&self) -> usize {
        self.last_action
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn reason(&self) -> &Reason {
        &self.reason
    }

    /// The fallback of the command the last tick issued, for a command that holds for
    /// `horizon_ns` (SPEC section 5.5). The policy keeps no command history, so the state
    /// at the fallback's onset is its estimate carried on at the last acceleration.
    pub fn fallback(
        &self,
        horizon_ns: u64,
        road: &crate::RoadGeometry,
        params: &Params,
    ) -> crate::Fallback {
        let (Some(estimate), Some(now_ns)) = (self.estimate, self.last_stamp_ns) else {
            return crate::Fallback::NONE;
        };
        let ahead_ns = now_ns
            .saturating_sub(estimate.stamp_ns)
            .saturating_add(horizon_ns)
            .saturating_add(seconds_to_ns(params.brake_delay_s));
        let onset = crate::Kinematics {
            distance_to_stop_m: estimate.distance_to_stop_m,
            speed_mps: estimate.speed_mps,
        }
        .advance(self.last_accel_mps2, ahead_ns as f64 * 1e-9);
        crate::contract::fallback_at(
            onset,
            self.mode,
            self.last_accel_mps2,
            0.0,
            crate::contract::clear_distance_m(road.crosswalk_width_m, params),
            params,
        )
    }
}

fn seconds_to_ns(seconds: f64) -> u64 {
    (seconds * 1e9).round() as u64
}

impl Policy for QmdpPolicy {
    type Memory = QmdpMemory;

    fn step(
        &self,
        memory: &mut QmdpMemory,
        inputs: &Inputs<'_>,
        params: &Params,
        rule: &RightOfWayRule,
    ) -> Command {
        let previous_mode = memory.mode;
        let now_ns = inputs.stamp_ns;
        // The hybrid law's own checks, in its order (SPEC section 5).
        let invalid = input_fault(memory.last_stamp_ns, inputs, rule);
        if invalid == Some(Cause::ClockWentBackwards) {
            memory.tracks.clear();
            memory.estimate = None;
            memory.belief = None;
        }
        memory.last_stamp_ns = Some(now_ns);
        let accel = match invalid {
            Some(cause) => fail_safe(memory, now_ns, params, rule, cause),
            None => self.decide(memory, inputs, params, rule),
        };
        let accel = if accel.is_finite() {
            accel.clamp(-params.max_accel_mps2, params.max_accel_mps2)
        } else {
            -params.comfort_accel_mps2
        };
        memory.last_accel_mps2 = accel;
        Command {
            accel_mps2: accel,
            mode: memory.mode,
            previous_mode,
            reason: memory.reason,
        }
    }
}

impl QmdpPolicy {
    fn decide(
        &self,
        memory: &mut QmdpMemory,
        inputs: &Inputs<'_>,
        params: &Params,
        rule: &RightOfWayRule,
    ) -> f64 {
        let now_ns = inputs.stamp_ns;
        let d = inputs.distance_to_stop_m;
        let v = inputs.speed_mps;
        memory.estimate = Some(Estimate {
            stamp_ns: now_ns,
            distance_to_stop_m: d,
            speed_mps: v,
        });
        let scene = Scene::new(&inputs.road, inputs.ego_lane, rule, params);
        let hold_ns = seconds_to_ns(params.track_hold_s);
        let relevant = inputs
            .pedestrians
            .iter()
            .copied()
            .chain(memory.tracks.held(inputs.pedestrians, now_ns, hold_ns))
            .find(|track| scene.is_relevant(track));
        memory
            .tracks
            .update(inputs.pedestrians, now_ns, hold_ns, |t| {
                scene.is_relevant(t)
            });

        let predicted = match memory.belief {
            Some(belief) => belief.predicted(
                &self.chain,
                now_ns.saturating_sub(memory.belief_stamp_ns) as f64 * 1e-9,
            ),
            None => self.prior,
        };
        let belief = predicted.updated(relevant.is_some(), &self.observation);
        memory.belief = Some(belief);
        memory.belief_stamp_ns = now_ns;

        let action = self.choose(&belief, v, d, memory.last_action);
        memory.last_action = action;
        let mut accel = ACTIONS_MPS2[action];
        // A vehicle at rest is never told to reverse.
        if v <= 0.0 {
            accel = accel.max(0.0);
        }
        memory.mode = if accel < 0.0 {
            Mode::Yielding
        } else {
            Mode::Driving
        };
        let mut reason = Reason::new(Cause::QmdpAction, *rule);
        reason.pedestrian_id = relevant.map(|track| track.id);
        reason.distance_to_stop_m = d;
        reason.speed_mps = v;
        reason.comfort_stop_distance_m = params.comfort_stop_distance_m(v);
        reason.max_stop_distance_m = params.max_stop_distance_m(v);
        memory.reason = reason;
        accel
    }
}

/// FAIL_SAFE as the hybrid law does it: brake at `a_cmf`, harder if needed to stop
/// before the stopping point, on the last valid measurement dead-reckoned through the
/// commands issued since.
fn fail_safe(
    memory: &mut QmdpMemory,
    now_ns: u64,
    params: &Params,
    rule: &RightOfWayRule,
    cause: Cause,
) -> f64 {
    let estimate = memory.estimate.map(|est| {
        let t = now_ns.saturating_sub(est.stamp_ns) as f64 * 1e-9;
        let a = memory.last_accel_mps2;
        let v = est.speed_mps;
        let (speed, travelled) = if a < 0.0 && v + a * t < 0.0 {
            (0.0, v * v / (2.0 * -a))
        } else {
            (v + a * t, (v + 0.5 * a * t) * t)
        };
        Estimate {
            stamp_ns: now_ns,
            distance_to_stop_m: est.distance_to_stop_m - travelled,
            speed_mps: speed,
        }
    });
    memory.estimate = estimate;
    if memory.mode != Mode::FailSafe || memory.reason.cause != cause {
        let mut reason = Reason::new(cause, *rule);
        if let Some(est) = estimate {
            reason.distance_to_stop_m = est.distance_to_stop_m;
            reason.speed_mps = est.speed_mps;
        }
        memory.mode = Mode::FailSafe;
        memory.reason = reason;
    }
    let Some(est) = estimate else {
        return -params.comfort_accel_mps2;
    };
    if est.speed_mps <= 0.0 {
        return 0.0;
    }
    let d = est.distance_to_stop_m;
    let needed = if d > 0.0 {
        est.speed_mps * est.speed_mps / (2.0 * d)
    } else {
        0.0
    };
    -needed.max(params.comfort_accel_mps2)
}

#[cfg(test)]
mod tests;
