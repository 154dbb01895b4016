//! Value iteration on the fully observed MDP, then `Q(s, a)` for QMDP.
//!
//! The loop allocates its arrays once and runs over precomputed successors. It uses
//! two facts of the model: the future of `(v, c, d, a_prev)` under `a` does not depend
//! on `a_prev` (only the smoothness reward does), and the pedestrian's chain is the
//! same everywhere; so each sweep first folds the chain into the next values, then
//! computes one future per `(v, c, d, a)` and shares it across the six `a_prev`.

use super::model::{PomdpModel, Successor, ACTION_COUNT, CLEARED, PEDESTRIAN_STATES};

/// The solved table: `Q(v, c, d, a_prev, a)` in [`PomdpModel::index`] order.
#[derive(Debug, Clone, PartialEq)]
pub struct QTable {
    pub(crate) model: PomdpModel,
    pub(crate) values: Vec<f64>,
    /// Sweeps value iteration took.
    pub(crate) iterations: u32,
    /// `max |V_k+1 - V_k|` of the last sweep.
    pub(crate) residual: f64,
}

/// Value iteration did not reach the model's tolerance.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("value iteration stopped after {iterations} sweeps with residual {residual}")]
pub struct SolveError {
    pub iterations: u32,
    pub residual: f64,
}

impl QTable {
    pub fn model(&self) -> &PomdpModel {
        &self.model
    }

    pub fn values(&self) -> &[f64] {
        &self.values
    }

    pub fn iterations(&self) -> u32 {
        self.iterations
    }

    pub fn residual(&self) -> f64 {
        self.residual
    }

    #[inline]
    pub fn q(&self, v: usize, c: usize, d: usize, a_prev: usize, a: usize) -> f64 {
        self.values[self.model.index(v, c, d, a_prev, a)]
    }
}

/// Everything a sweep reads that does not change between sweeps.
struct Tables {
    speeds: usize,
    distances: usize,
    /// `[v][d][a]`.
    successors: Vec<Successor>,
    /// `g_legality + g_safety + g_efficient`, `[v][c][d]`.
    state_rewards: Vec<f64>,
    /// `g_smooth`, `[a_prev][a]`.
    smooth: [[f64; ACTION_COUNT]; ACTION_COUNT],
    transition: [[f64; PEDESTRIAN_STATES]; PEDESTRIAN_STATES],
    discount: f64,
}

impl Tables {
    fn new(model: &PomdpModel) -> Tables {
        let speeds = model.speed_cells();
        let distances = model.distance_cells();
        let mut successors = Vec::with_capacity(speeds * distances * ACTION_COUNT);
        for v in 0..speeds {
            for d in 0..distances {
                for a in 0..ACTION_COUNT {
                    successors.push(model.successor(v, d, a));
                }
            }
        }
        let mut state_rewards = Vec::with_capacity(speeds * PEDESTRIAN_STATES * distances);
        for v in 0..speeds {
            for c in 0..PEDESTRIAN_STATES {
                for d in 0..distances {
                    state_rewards.push(model.state_reward(v, c, d));
                }
            }
        }
        let mut smooth = [[0.0; ACTION_COUNT]; ACTION_COUNT];
        for (a_prev, row) in smooth.iter_mut().enumerate() {
            for (a, entry) in row.iter_mut().enumerate() {
                *entry = model.smooth_reward(a, a_prev);
            }
        }
        Tables {
            speeds,
            distances,
            successors,
            state_rewards,
            smooth,
            transition: model.pedestrian_transition(),
            discount: model.discount,
        }
    }

    /// `E[V(s')]` for each current `c`, folded over the pedestrian's chain:
    /// `expected[c][v'][d'][a'] = sum_c' P(c' | c) V(v', c', d', a')`.
    fn fold_chain(&self, values: &[f64], expected: &mut [f64]) {
        let block = self.distances * ACTION_COUNT;
        let per_c = self.speeds * block;
        for (c, row) in self.transition.iter().enumerate() {
            let folded = &mut expected[c * per_c..(c + 1) * per_c];
            for v in 0..self.speeds {
                let out = &mut folded[v * block..(v + 1) * block];
                out.fill(0.0);
                let base = v * PEDESTRIAN_STATES * block;
                for (c_next, &p) in row.iter().enumerate() {
                    // The chain only moves forward: most entries are zero.
                    if p == 0.0 {
                        continue;
                    }
                    let next = &values[base + c_next * block..base + (c_next + 1) * block];
                    for (o, &value) in out.iter_mut().zip(next) {
                        *o += p * value;
                    }
                }
            }
        }
    }

    /// `gamma E[V(s') | v, c, d, a]` for every `a`, from the folded values.
    #[inline]
    fn futures(&self, expected: &[f64], v: usize, c: usize, d: usize) -> [f64; ACTION_COUNT] {
        let block = self.distances * ACTION_COUNT;
        let folded = &expected[c * self.speeds * block..(c + 1) * self.speeds * block];
        let successors =
            &self.successors[(v * self.distances + d) * ACTION_COUNT..][..ACTION_COUNT];
        let mut future = [0.0; ACTION_COUNT];
        for (a, next) in successors.iter().enumerate() {
            let row = next.next_speed as usize * block;
            let mut sum = 0.0;
            for (&cell, &weight) in next.cells.iter().zip(&next.weights) {
                // The cleared state is worth nothing: no reward follows it.
                if cell != CLEARED && weight != 0.0 {
                    sum += weight * folded[row + cell as usize * ACTION_COUNT + a];
                }
            }
            future[a] = self.discount * sum;
        }
        future
    }

    /// One Bellman backup of `values` into `next`; returns `max |next - values|`.
    /// With `q_out`, also writes every `Q(s, a)`.
    fn sweep(
        &self,
        values: &[f64],
        expected: &mut [f64],
        next: &mut [f64],
        mut q_out: Option<&mut [f64]>,
    ) -> f64 {
        self.fold_chain(values, expected);
        let mut residual: f64 = 0.0;
        for v in 0..self.speeds {
            for c in 0..PEDESTRIAN_STATES {
                for d in 0..self.distances {
                    let reward =
                        self.state_rewards[(v * PEDESTRIAN_STATES + c) * self.distances + d];
                    let future = self.futures(expected, v, c, d);
                    let base = ((v * PEDESTRIAN_STATES + c) * self.distances + d) * ACTION_COUNT;
                    for a_prev in 0..ACTION_COUNT {
                        let smooth = &self.smooth[a_prev];
                        let mut best = f64::NEG_INFINITY;
                        for a in 0..ACTION_COUNT {
                            let q = reward + smooth[a] + future[a];
                            if let Some(q_out) = q_out.as_deref_mut() {
                                q_out[(base + a_prev) * ACTION_COUNT + a] = q;
                            }
                            best = best.max(q);
                        }
                        let s = base + a_prev;
                        residual = residual.max((best - values[s]).abs());
                        next[s] = best;
                    }
                }
            }
        }
        residual
    }
}

/// Solves the model by value iteration from `V = 0` until the Bellman residual is below
/// the model's tolerance, and returns `Q`.
pub fn solve(model: &PomdpModel) -> Result<QTable, SolveError> {
    let tables = Tables::new(model);
    let states = model.state_count();
    let mut values = vec![0.0; states];
    let mut next = vec![0.0; states];
    let mut expected = vec![0.0; states];
    let mut residual = f64::INFINITY;
    let mut iterations = 0;
    while iterations < model.max_iterations {
        residual = tables.sweep(&values, &mut expected, &mut next, None);
        std::mem::swap(&mut values, &mut next);
        iterations += 1;
        if residual < model.tolerance {
            break;
        }
    }
    // A NaN residual is no convergence either.
    if residual.is_nan() || residual >= model.tolerance {
        return Err(SolveError {
            iterations,
            residual,
        });
    }
    let mut q = vec![0.0; model.table_len()];
    tables.sweep(&values, &mut expected, &mut next, Some(&mut q));
    Ok(QTable {
        model: *model,
        values: q,
        iterations,
        residual,
    })
}

/// `max |(T Q)(s, a) - Q(s, a)|`: how far the table is from a fixed point of the
/// Bellman operator (with `V(s) = max_a Q(s, a)`).
pub fn bellman_residual(table: &QTable) -> f64 {
    let model = &table.model;
    let tables = Tables::new(model);
    let states = model.state_count();
    let values: Vec<f64> = table
        .values
        .chunks_exact(ACTION_COUNT)
        .map(|row| row.iter().copied().fold(f64::NEG_INFINITY, f64::max))
        .collect();
    debug_assert_eq!(values.len(), states);
    let mut expected = vec![0.0; states];
    let mut next = vec![0.0; states];
    let mut backed_up = vec![0.0; model.table_len()];
    tables.sweep(&values, &mut expected, &mut next, Some(&mut backed_up));
    backed_up
        .iter()
        .zip(&table.values)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::pomdp::model::HOLD_ACTION;
    use crate::policy::pomdp::rates::PedestrianRates;
    use crate::ControllerParams;

    fn spec_model() -> PomdpModel {
        let params = ControllerParams::SIMULATION
            .validate()
            .unwrap_or_else(|e| panic!("{e}"));
        let rates = PedestrianRates::shipped().unwrap_or_else(|e| panic!("{e}"));
        PomdpModel::new(&params, &rates).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn value_iteration_converges_to_a_bellman_fixed_point() {
        let model = spec_model();
        let table = solve(&model).unwrap_or_else(|e| panic!("{e}"));
        assert!(table.residual() < model.tolerance);
        assert!(table.iterations() > 10, "{} sweeps", table.iterations());
        // V is within tol / (1 - gamma) of V*, so Q is within gamma tol / (1 - gamma)
        // of a fixed point; one more backup moves it by at most tol.
        let residual = bellman_residual(&table);
        assert!(residual < model.tolerance, "Bellman residual {residual}");
        assert!(table.values().iter().all(|q| q.is_finite() && *q <= 0.0));
    }

    #[test]
    fn an_unconverged_solve_is_an_error() {
        let mut model = spec_model();
        model.max_iterations = 3;
        let err = solve(&model).expect_err("three sweeps are not enough");
        assert_eq!(err.iterations, 3);
    }

    #[test]
    fn with_no_pedestrian_far_away_at_the_limit_it_holds_the_speed() {
        let model = spec_model();
        let table = solve(&model).unwrap_or_else(|e| panic!("{e}"));
        let v = 9; // 4.5 m/s, the reference speed
        let d = model.distance_cells() - 1; // 50 m
        let best = (0..ACTION_COUNT)
            .max_by(|&a, &b| {
                table
                    .q(v, 0, d, HOLD_ACTION, a)
                    .total_cmp(&table.q(v, 0, d, HOLD_ACTION, b))
            })
            .unwrap_or(HOLD_ACTION);
        assert!(model.actions_mps2[best] <= 0.0, "no reason to exceed v_ref");
        assert!(model.actions_mps2[best] >= -1.0, "no reason to brake hard");
    }
}
