//! The paper's pedestrian: waits on the sidewalk, accepts a gap drawn from a truncated
//! normal, walks across at constant speed, and leaves (SPEC section 4). Beside her, the
//! erratic pedestrians of the safety envelope (SPEC section 5.8), who once on the road
//! stop a while, turn back or break into a run.

use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::scenario::Side;

/// `g ~ N(mu_gap, sigma_gap^2)`, truncated below at `min_s` (redrawn until above it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GapAcceptance {
    pub mean_s: f64,
    pub variance_s2: f64,
    pub min_s: f64,
}

impl Default for GapAcceptance {
    fn default() -> Self {
        GapAcceptance {
            mean_s: 4.0,
            variance_s2: 2.5,
            min_s: 0.1,
        }
    }
}

impl GapAcceptance {
    pub fn sample(&self, rng: &mut impl Rng) -> f64 {
        let Ok(normal) = Normal::new(self.mean_s, self.variance_s2.max(0.0).sqrt()) else {
            return self.mean_s.max(self.min_s);
        };
        // P(g < 0.1 s) is under 1 % with the paper's numbers: a few redraws at most.
        for _ in 0..1000 {
            let gap: f64 = normal.sample(rng);
            if gap >= self.min_s {
                return gap;
            }
        }
        self.min_s
    }
}

/// Where the pedestrian is in its crossing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    Waiting,
    Walking,
    /// Reached the far sidewalk; no longer tracked.
    Gone,
}

/// What the pedestrian does once she has stepped off. Positions are lateral, from the
/// ego-side curb, as the road's; each change happens once, the first time she reaches
/// its position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Behaviour {
    /// Walks across at constant speed: the paper's pedestrian.
    Walk,
    /// Stands still at `at_m` for `for_s`, then walks on at her speed.
    Pause { at_m: f64, for_s: f64 },
    /// Turns round at `at_m` and walks back to where she waited.
    TurnBack { at_m: f64 },
    /// Moves at `speed_mps` from `from_m` on (from the curb, when `from_m` is where she
    /// waits or behind it).
    Run { from_m: f64, speed_mps: f64 },
}

/// One pedestrian crossing the road at the crosswalk.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pedestrian {
    pub id: u64,
    pub lateral_position_m: f64,
    pub phase: Phase,
    direction: f64,
    speed_mps: f64,
    start_m: f64,
    finish_m: f64,
    behaviour: Behaviour,
    /// The behaviour's change has happened.
    changed: bool,
    /// Steps she still stands still for.
    pause_steps_left: u32,
    /// Times her motion has changed: stepping off, and each change of behaviour after.
    changes: u32,
}

impl Pedestrian {
    /// Waiting `curb_wait_m` back from its entry curb on `side`.
    pub fn new(
        id: u64,
        side: Side,
        roadway_width_m: f64,
        curb_wait_m: f64,
        speed_mps: f64,
    ) -> Pedestrian {
        let (start, direction, finish) = match side {
            Side::Same => (-curb_wait_m, 1.0, roadway_width_m + curb_wait_m),
            Side::Opposite => (roadway_width_m + curb_wait_m, -1.0, -curb_wait_m),
        };
        Pedestrian {
            id,
            lateral_position_m: start,
            phase: Phase::Waiting,
            direction,
            speed_mps,
            start_m: start,
            finish_m: finish,
            behaviour: Behaviour::Walk,
            changed: false,
            pause_steps_left: 0,
            changes: 0,
        }
    }

    /// The same pedestrian, doing `behaviour` once she has stepped off.
    pub fn with_behaviour(self, behaviour: Behaviour) -> Pedestrian {
        Pedestrian { behaviour, ..self }
    }

    pub fn start_walking(&mut self) {
        if self.phase != Phase::Waiting {
            return;
        }
        self.phase = Phase::Walking;
        self.changes += 1;
        if let Behaviour::Run { from_m, speed_mps } = self.behaviour {
            if (self.start_m - from_m) * self.direction >= 0.0 {
                self.speed_mps = speed_mps;
                self.changed = true;
            }
        }
    }

    pub fn lateral_velocity_mps(&self) -> f64 {
        match self.phase {
            Phase::Walking if self.pause_steps_left == 0 => self.direction * self.speed_mps,
            Phase::Walking | Phase::Waiting | Phase::Gone => 0.0,
        }
    }

    /// How many times her motion has changed so far: 0 while she waits, 1 once she has
    /// stepped off, one more for each change of behaviour after.
    pub fn changes(&self) -> u32 {
        self.changes
    }

    pub fn advance(&mut self, step_s: f64) {
        if self.phase != Phase::Walking {
            return;
        }
        if self.pause_steps_left > 0 {
            self.pause_steps_left -= 1;
            if self.pause_steps_left == 0 {
                self.changes += 1;
            }
            return;
        }
        let before_m = self.lateral_position_m;
        self.lateral_position_m += self.direction * self.speed_mps * step_s;
        if !self.changed {
            self.change_behaviour(before_m, step_s);
        }
        if (self.lateral_position_m - self.finish_m) * self.direction >= 0.0 {
            self.lateral_position_m = self.finish_m;
            self.phase = Phase::Gone;
        }
    }

    /// Her behaviour's change, if this step took her to its position: she is put on
    /// it exactly (stopping or turning there, not a step past it).
    fn change_behaviour(&mut self, before_m: f64, step_s: f64) {
        let reached = |at_m: f64| {
            (before_m - at_m) * self.direction < 0.0
                && (self.lateral_position_m - at_m) * self.direction >= 0.0
        };
        match self.behaviour {
            Behaviour::Walk => return,
            Behaviour::Pause { at_m, for_s } if reached(at_m) => {
                self.lateral_position_m = at_m;
                self.pause_steps_left = ((for_s / step_s).round() as u32).max(1);
            }
            Behaviour::TurnBack { at_m } if reached(at_m) => {
                self.lateral_position_m = at_m;
                self.direction = -self.direction;
                self.finish_m = self.start_m;
            }
            Behaviour::Run { from_m, speed_mps } if reached(from_m) => {
                self.speed_mps = speed_mps;
            }
            Behaviour::Pause { .. } | Behaviour::TurnBack { .. } | Behaviour::Run { .. } => return,
        }
        self.changed = true;
        self.changes += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn gaps_follow_the_truncated_normal() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let model = GapAcceptance::default();
        let gaps: Vec<f64> = (0..20_000).map(|_| model.sample(&mut rng)).collect();
        let mean = gaps.iter().sum::<f64>() / gaps.len() as f64;
        let var = gaps.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / gaps.len() as f64;
        assert!(gaps.iter().all(|&g| g >= 0.1));
        // N(4, 2.5) cut at 0.1 s (z = -2.47): the mean rises by sigma phi(z) / (1 - Phi(z))
        // = 0.03 s and the variance falls by about 5 %, to 2.38 s^2.
        assert!((mean - 4.03).abs() < 0.04, "mean {mean}");
        assert!((var - 2.38).abs() < 0.08, "variance {var}");
    }

    #[test]
    fn same_seed_same_gaps() {
        let model = GapAcceptance::default();
        let draw = |seed| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            (0..10).map(|_| model.sample(&mut rng)).collect::<Vec<_>>()
        };
        assert_eq!(draw(3), draw(3));
        assert_ne!(draw(3), draw(4));
    }

    #[test]
    fn walks_across_and_leaves() {
        let mut ped = Pedestrian::new(1, Side::Opposite, 7.0, 1.0, 1.2);
        ped.advance(1.0);
        assert_eq!(ped.lateral_position_m, 8.0, "waits until told");
        ped.start_walking();
        assert_eq!(ped.lateral_velocity_mps(), -1.2);
        for _ in 0..1000 {
            ped.advance(0.01);
        }
        assert_eq!(ped.phase, Phase::Gone);
        assert_eq!(ped.lateral_position_m, -1.0);
    }

    /// Her position and velocity at each step until she is gone (at most 60 s), and the
    /// change count after each.
    fn walk(mut ped: Pedestrian) -> Vec<(f64, f64, u32)> {
        ped.start_walking();
        let mut path = Vec::new();
        for _ in 0..6000 {
            if ped.phase == Phase::Gone {
                break;
            }
            path.push((
                ped.lateral_position_m,
                ped.lateral_velocity_mps(),
                ped.changes(),
            ));
            ped.advance(0.01);
        }
        path
    }

    #[test]
    fn a_pausing_pedestrian_stands_at_her_line_for_her_time_and_walks_on() {
        let ped = Pedestrian::new(1, Side::Same, 7.0, 1.0, 1.2).with_behaviour(Behaviour::Pause {
            at_m: 3.5,
            for_s: 2.0,
        });
        let path = walk(ped);
        let standing: Vec<&(f64, f64, u32)> = path.iter().filter(|p| p.1 == 0.0).collect();
        assert_eq!(standing.len(), 200);
        assert!(standing.iter().all(|p| p.0 == 3.5 && p.2 == 2));
        assert_eq!(path.last().unwrap().2, 3, "stepped off, stopped, went on");
        // 9 m at 1.2 m/s, and 2 s standing.
        assert!(
            (path.len() as f64 * 0.01 - 9.5).abs() < 0.02,
            "{}",
            path.len()
        );
    }

    #[test]
    fn a_pedestrian_who_turns_back_returns_to_where_she_waited() {
        let ped = Pedestrian::new(1, Side::Opposite, 7.0, 1.0, 1.2)
            .with_behaviour(Behaviour::TurnBack { at_m: 5.25 });
        let path = walk(ped);
        let nearest = path.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
        assert_eq!(nearest, 5.25);
        assert!(path.iter().any(|p| p.1 == 1.2 && p.2 == 2));
        let mut ped = ped;
        ped.start_walking();
        for _ in 0..6000 {
            ped.advance(0.01);
        }
        assert_eq!((ped.phase, ped.lateral_position_m), (Phase::Gone, 8.0));
    }

    #[test]
    fn a_runner_runs_from_her_line_or_from_the_curb() {
        let from_line =
            Pedestrian::new(1, Side::Same, 7.0, 1.0, 1.2).with_behaviour(Behaviour::Run {
                from_m: 3.5,
                speed_mps: 3.0,
            });
        let path = walk(from_line);
        for p in &path {
            let expected = if p.0 < 3.5 { 1.2 } else { 3.0 };
            assert_eq!(p.1, expected, "{p:?}");
        }
        assert_eq!(path.last().unwrap().2, 2);
        let from_curb =
            Pedestrian::new(1, Side::Same, 7.0, 1.0, 1.2).with_behaviour(Behaviour::Run {
                from_m: -1.0,
                speed_mps: 3.0,
            });
        let path = walk(from_curb);
        assert!(
            path.iter().all(|p| p.1 == 3.0 && p.2 == 1),
            "one change: stepping off"
        );
    }

    #[test]
    fn a_walker_moves_as_the_papers_pedestrian_always_did() {
        // The paper's crossings stay bit for bit what they were: one change, at the
        // curb, and the same positions as `speed * step` added step by step.
        let path = walk(Pedestrian::new(1, Side::Same, 7.0, 1.0, 1.2));
        let mut y = -1.0_f64;
        for p in &path {
            assert_eq!((p.0, p.1, p.2), (y, 1.2, 1));
            y += 1.2 * 0.01;
        }
    }
}
