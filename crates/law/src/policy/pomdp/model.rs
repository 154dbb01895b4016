//! The fully observed MDP of SPEC section 6: its grids, rewards and transitions, and
//! the stable key of everything that decides its solution.
//!
//! State `[v, c, d, p, a_prev]`:
//! - `v`: speed, `0 ..= 11` m/s in steps of 0.5 m/s;
//! - `c`: the pedestrian is `ahead` (not yet relevant), `relevant` (SPEC section 2) or
//!   `passed` (was relevant and is no longer; the crossing has no other);
//! - `d`: distance to the stopping point, `0 ..= 50` m in steps of 1 m, then the cells
//!   past the stopping point (`-1, -2, ..` m) until the rear clears the crosswalk
//!   (`d <= -(Delta + W_cw + L)`), which is the absorbing `cleared` state;
//! - `p`: posture, fixed to `stopped` as the paper did (a one-value dimension);
//! - `a_prev`: the previous action.
//!
//! Speeds move exactly on their grid (every action times `dt` is a multiple of the
//! speed step). A distance falling between two cells is split between them in
//! proportion (linear interpolation), so the expected position is exact.

use serde::Serialize;

use super::rates::{Chain, PedestrianRates};
pub use super::rates::{AHEAD, PASSED, PEDESTRIAN_STATES, RELEVANT};
use crate::Params;

/// Crosswalk width the grid assumes, m (SPEC section 1's default). Perception reports
/// the width per message; the grid cannot follow it, so it fixes the default.
pub const MODEL_CROSSWALK_WIDTH_M: f64 = 3.0;

/// SPEC section 6's actions, m/s^2.
pub const ACTIONS_MPS2: [f64; 6] = [-4.0, -2.0, -1.0, 0.0, 1.0, 2.0];
/// Number of actions.
pub const ACTION_COUNT: usize = ACTIONS_MPS2.len();
/// The index of "hold the speed", the action a vehicle is assumed to have taken before
/// the policy first ran.
pub const HOLD_ACTION: usize = 3;

/// The pedestrian's posture (Thornton's `p`). The paper fixed it to `stopped`, and so
/// does this model: the grid carries that one value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Posture {
    Distracted,
    Walking,
    Stopped,
}

/// The postures on the grid.
pub const POSTURES: [Posture; 1] = [Posture::Stopped];

/// Every number that decides the solution. Two models with the same [`key`] have the
/// same Q table, bit for bit.
///
/// [`key`]: PomdpModel::key
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PomdpModel {
    /// `dt`, s.
    pub step_s: f64,
    pub speed_step_mps: f64,
    pub max_speed_mps: f64,
    pub distance_step_m: f64,
    pub max_distance_m: f64,
    /// From the stopping point to where the rear has cleared the crosswalk,
    /// `Delta + W_cw + L`, m.
    pub crossing_length_m: f64,
    pub actions_mps2: [f64; ACTION_COUNT],
    /// `v_ref` of `g_efficient`, m/s: the speed limit.
    pub reference_speed_mps: f64,
    /// `g_legality = -legality_weight [c and past the stopping point and v > 0]`.
    pub legality_weight: f64,
    /// `g_safety = -safety_weight [c and d < v^2 / (2 safety_decel)] v^2`.
    pub safety_weight: f64,
    pub safety_decel_mps2: f64,
    /// `g_smooth = -smooth_weight (a - a_prev)^2`.
    pub smooth_weight: f64,
    pub discount: f64,
    /// `P(c' != ahead | c = ahead)` per `dt`.
    pub onset_probability: f64,
    /// `P(c' = passed | c = relevant)` per `dt`.
    pub exit_probability: f64,
    /// Value iteration stops once the Bellman residual `max |V_k+1 - V_k|` is below
    /// this.
    pub tolerance: f64,
    pub max_iterations: u32,
}

/// A model whose grids cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("POMDP model: {0}")]
pub struct ModelError(pub String);

/// Cell index of the absorbing `cleared` state among successors.
pub(crate) const CLEARED: u32 = u32::MAX;

/// Where one `(v, d, a)` leads: the next speed cell and up to two distance cells.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Successor {
    pub next_speed: u32,
    pub cells: [u32; 2],
    pub weights: [f64; 2],
}

impl PomdpModel {
    /// SPEC section 6's model for these controller parameters and pedestrian rates.
    pub fn new(params: &Params, rates: &PedestrianRates) -> Result<PomdpModel, ModelError> {
        let step_s = 0.5;
        let chain = rates.chain().over(step_s);
        let model = PomdpModel {
            step_s,
            speed_step_mps: 0.5,
            max_speed_mps: 11.0,
            distance_step_m: 1.0,
            max_distance_m: 50.0,
            crossing_length_m: params.stop_offset_m
                + MODEL_CROSSWALK_WIDTH_M
                + params.vehicle_length_m,
            actions_mps2: ACTIONS_MPS2,
            reference_speed_mps: params.speed_limit_mps,
            legality_weight: 100.0,
            safety_weight: 10.0,
            safety_decel_mps2: 4.0,
            smooth_weight: 0.1,
            discount: 0.95,
            onset_probability: 1.0 - chain[AHEAD][AHEAD],
            exit_probability: chain[RELEVANT][PASSED],
            tolerance: 1e-6,
            max_iterations: 10_000,
        };
        model.validate()?;
        Ok(model)
    }

    pub fn validate(&self) -> Result<(), ModelError> {
        let positive = [
            ("step_s", self.step_s),
            ("speed_step_mps", self.speed_step_mps),
            ("max_speed_mps", self.max_speed_mps),
            ("distance_step_m", self.distance_step_m),
            ("max_distance_m", self.max_distance_m),
            ("crossing_length_m", self.crossing_length_m),
            ("reference_speed_mps", self.reference_speed_mps),
            ("safety_decel_mps2", self.safety_decel_mps2),
            ("tolerance", self.tolerance),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ModelError(format!("{name} = {value} is not positive")));
            }
        }
        for (name, value) in [
            ("legality_weight", self.legality_weight),
            ("safety_weight", self.safety_weight),
            ("smooth_weight", self.smooth_weight),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ModelError(format!("{name} = {value} is negative")));
            }
        }
        if !(self.discount > 0.0 && self.discount < 1.0) {
            return Err(ModelError(format!(
                "discount = {} is not in (0, 1)",
                self.discount
            )));
        }
        for (name, p) in [
            ("onset_probability", self.onset_probability),
            ("exit_probability", self.exit_probability),
        ] {
            if !(p > 0.0 && p < 1.0) {
                return Err(ModelError(format!("{name} = {p} is not in (0, 1)")));
            }
        }
        for a in self.actions_mps2 {
            let cells = a * self.step_s / self.speed_step_mps;
            if !(cells.is_finite() && (cells - cells.round()).abs() < 1e-9) {
                return Err(ModelError(format!(
                    "action {a} m/s^2 over {} s does not move the speed by whole cells",
                    self.step_s
                )));
            }
        }
        let cells = self.speed_cells() * self.distance_cells();
        if self.speed_cells() < 2 || self.distance_cells() < 2 || cells > 10_000_000 {
            return Err(ModelError(format!("{cells} (v, d) cells is out of range")));
        }
        Ok(())
    }

    /// Speed cells `0, dv, .., v_max`.
    pub fn speed_cells(&self) -> usize {
        (self.max_speed_mps / self.speed_step_mps).round() as usize + 1
    }

    /// Cells past the stopping point before the crosswalk is cleared.
    pub fn past_stop_cells(&self) -> usize {
        ((self.crossing_length_m / self.distance_step_m).ceil() as usize).saturating_sub(1)
    }

    /// Distance cells: past the stopping point, then `0, dd, .., d_max`.
    pub fn distance_cells(&self) -> usize {
        self.past_stop_cells() + (self.max_distance_m / self.distance_step_m).round() as usize + 1
    }

    pub fn speed_of(&self, speed_cell: usize) -> f64 {
        speed_cell as f64 * self.speed_step_mps
    }

    pub fn distance_of(&self, distance_cell: usize) -> f64 {
        (distance_cell as f64 - self.past_stop_cells() as f64) * self.distance_step_m
    }

    /// States of the Q table (the cleared state is not stored: its value is 0).
    pub fn state_count(&self) -> usize {
        self.speed_cells()
            * PEDESTRIAN_STATES
            * POSTURES.len()
            * self.distance_cells()
            * ACTION_COUNT
    }

    /// Entries of the Q table: one per state and action.
    pub fn table_len(&self) -> usize {
        self.state_count() * ACTION_COUNT
    }

    /// Index of `Q(v, c, d, a_prev, a)` in the table. (The posture has one value.)
    #[inline]
    pub fn index(&self, v: usize, c: usize, d: usize, a_prev: usize, a: usize) -> usize {
        (((v * PEDESTRIAN_STATES + c) * self.distance_cells() + d) * ACTION_COUNT + a_prev)
            * ACTION_COUNT
            + a
    }

    /// `g_legality + g_safety + g_efficient`: the part of the reward the state decides.
    pub fn state_reward(&self, v: usize, c: usize, d: usize) -> f64 {
        let speed = self.speed_of(v);
        let distance = self.distance_of(d);
        let pedestrian = c == RELEVANT;
        let legality = if pedestrian && distance < 0.0 && speed > 0.0 {
            -self.legality_weight
        } else {
            0.0
        };
        let safety = if pedestrian && distance < speed * speed / (2.0 * self.safety_decel_mps2) {
            -self.safety_weight * speed * speed
        } else {
            0.0
        };
        let shortfall = (self.reference_speed_mps - speed) / self.reference_speed_mps;
        legality + safety - shortfall * shortfall
    }

    /// `g_smooth`.
    pub fn smooth_reward(&self, a: usize, a_prev: usize) -> f64 {
        let jump = self.actions_mps2[a] - self.actions_mps2[a_prev];
        -self.smooth_weight * jump * jump
    }

    /// `P(c' | c)` per step, rows and columns in `ahead`, `relevant`, `passed` order.
    pub fn pedestrian_transition(&self) -> [[f64; PEDESTRIAN_STATES]; PEDESTRIAN_STATES] {
        Chain::from_step_probabilities(self.onset_probability, self.exit_probability, self.step_s)
            .over(self.step_s)
    }

    /// The point-mass step of `(v, d)` under action `a` for `dt` (speed kept in
    /// `[0, v_max]`), mapped onto the grid.
    pub(crate) fn successor(&self, v: usize, d: usize, a: usize) -> Successor {
        let speed = self.speed_of(v);
        let accel = self.actions_mps2[a];
        let dt = self.step_s;
        let raw = speed + accel * dt;
        let (next_speed, travelled) = if raw < 0.0 {
            (0.0, speed * speed / (2.0 * -accel))
        } else if raw > self.max_speed_mps {
            let to_max_s = (self.max_speed_mps - speed) / accel;
            (
                self.max_speed_mps,
                0.5 * (speed + self.max_speed_mps) * to_max_s
                    + self.max_speed_mps * (dt - to_max_s),
            )
        } else {
            (raw, 0.5 * (speed + raw) * dt)
        };
        let next_speed =
            ((next_speed / self.speed_step_mps).round() as usize).min(self.speed_cells() - 1);
        let (cells, weights) = self.split_distance(self.distance_of(d) - travelled);
        Successor {
            next_speed: next_speed as u32,
            cells,
            weights,
        }
    }

    /// A distance as two neighbouring cells and their weights (the cleared state is
    /// [`CLEARED`], at `d = -crossing_length`).
    pub(crate) fn split_distance(&self, distance_m: f64) -> ([u32; 2], [f64; 2]) {
        let last = self.distance_cells() - 1;
        if distance_m <= -self.crossing_length_m {
            return ([CLEARED, CLEARED], [1.0, 0.0]);
        }
        let position = distance_m / self.distance_step_m + self.past_stop_cells() as f64;
        if position >= last as f64 {
            return ([last as u32, last as u32], [1.0, 0.0]);
        }
        if position < 0.0 {
            // Between the cleared state and the first cell past the stopping point.
            let first_m = self.distance_of(0);
            let toward_first =
                (distance_m + self.crossing_length_m) / (first_m + self.crossing_length_m);
            return ([CLEARED, 0], [1.0 - toward_first, toward_first]);
        }
        let low = position.floor();
        let high_weight = position - low;
        let low = low as u32;
        ([low, low + 1], [1.0 - high_weight, high_weight])
    }

    /// A stable 64-bit key of every number that decides the solution: FNV-1a over a
    /// canonical little-endian serialisation (not `DefaultHasher`, whose output may
    /// change between Rust releases).
    pub fn key(&self) -> u64 {
        let mut hash = Fnv64::new();
        hash.write(b"crosswalk-qmdp-model/2");
        for value in [
            self.step_s,
            self.speed_step_mps,
            self.max_speed_mps,
            self.distance_step_m,
            self.max_distance_m,
            self.crossing_length_m,
        ] {
            hash.write(&value.to_bits().to_le_bytes());
        }
        hash.write(&(ACTION_COUNT as u64).to_le_bytes());
        for a in self.actions_mps2 {
            hash.write(&a.to_bits().to_le_bytes());
        }
        hash.write(&(PEDESTRIAN_STATES as u64).to_le_bytes());
        hash.write(&(POSTURES.len() as u64).to_le_bytes());
        for value in [
            self.reference_speed_mps,
            self.legality_weight,
            self.safety_weight,
            self.safety_decel_mps2,
            self.smooth_weight,
            self.discount,
            self.onset_probability,
            self.exit_probability,
            self.tolerance,
        ] {
            hash.write(&value.to_bits().to_le_bytes());
        }
        hash.write(&self.max_iterations.to_le_bytes());
        hash.finish()
    }
}

/// FNV-1a, 64 bits: small, stable across platforms and releases.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Fnv64(u64);

impl Fnv64 {
    pub fn new() -> Fnv64 {
        Fnv64(0xcbf2_9ce4_8422_2325)
    }

    pub fn write(&mut self, bytes: &[u8]) {
        for &byte in bytes {
            self.0 ^= u64::from(byte);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }

    pub fn finish(self) -> u64 {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ControllerParams;

    fn spec_model() -> PomdpModel {
        let params = ControllerParams::SIMULATION
            .validate()
            .unwrap_or_else(|e| panic!("{e}"));
        let rates = PedestrianRates::shipped().unwrap_or_else(|e| panic!("{e}"));
        PomdpModel::new(&params, &rates).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn the_grids_are_the_specs() {
        let model = spec_model();
        assert_eq!(model.speed_cells(), 23);
        // 12.5 m from the stopping point to cleared: cells -1 .. -12 m, then 0 .. 50 m.
        assert_eq!(model.past_stop_cells(), 12);
        assert_eq!(model.distance_cells(), 63);
        assert_eq!(model.distance_of(0), -12.0);
        assert_eq!(model.distance_of(62), 50.0);
        assert_eq!(model.state_count(), 23 * 3 * 63 * 6);
    }

    #[test]
    fn fnv_matches_its_published_test_vectors() {
        let hash = |bytes: &[u8]| {
            let mut h = Fnv64::new();
            h.write(bytes);
            h.finish()
        };
        assert_eq!(hash(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(hash(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(hash(b"foobar"), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn the_key_follows_every_number_of_the_solve() {
        let model = spec_model();
        assert_eq!(model.key(), spec_model().key());
        let changes: [fn(&mut PomdpModel); 6] = [
            |m| m.reference_speed_mps = 7.0,
            |m| m.crossing_length_m += 0.5,
            |m| m.discount = 0.9,
            |m| m.onset_probability *= 0.5,
            |m| m.smooth_weight = 0.2,
            |m| m.actions_mps2[0] = -3.0,
        ];
        for change in changes {
            let mut other = model;
            change(&mut other);
            assert_ne!(other.key(), model.key(), "{other:?}");
        }
    }

    #[test]
    fn successors_keep_the_expected_distance_and_stop_at_zero_speed() {
        let model = spec_model();
        for v in 0..model.speed_cells() {
            for d in 0..model.distance_cells() {
                for a in 0..ACTION_COUNT {
                    let next = model.successor(v, d, a);
                    let total: f64 = next.weights.iter().sum();
                    assert!((total - 1.0).abs() < 1e-12);
                    assert!((next.next_speed as usize) < model.speed_cells());
                    if next.cells.contains(&CLEARED) {
                        continue;
                    }
                    let expected: f64 = next
                        .cells
                        .iter()
                        .zip(next.weights)
                        .map(|(&c, w)| w * model.distance_of(c as usize))
                        .sum();
                    assert!(expected <= model.distance_of(d) + 1e-12, "never backwards");
                }
            }
        }
        // 4.5 m/s braking at 4 m/s^2 stops within the step, after 4.5^2 / 8 m.
        let v = 9;
        let d = model.past_stop_cells() + 10;
        let next = model.successor(v, d, 0);
        assert_eq!(model.speed_of(next.next_speed as usize), 2.5);
        let next = model.successor(1, d, 0);
        assert_eq!(next.next_speed, 0);
        let mean: f64 = next
            .cells
            .iter()
            .zip(next.weights)
            .map(|(&c, w)| w * model.distance_of(c as usize))
            .sum();
        assert!((mean - (10.0 - 0.25 / 8.0)).abs() < 1e-12);
    }
}
