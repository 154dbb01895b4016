//! Whether a contact in a closed-loop crossing was avoidable, judged the way the safety
//! envelope judges a cell (SPEC section 5.4): from the crossing as it stood at the
//! instant its pedestrian stepped off, could one constant-acceleration escape, begun
//! through the plant's actuation delay and within its limits, have kept the footprint
//! off her? A live crossing's vehicle is not cruising at its limit when she steps off
//! (it may be braking on a fallback, or already slowed), and what it was commanded
//! just before is still in the delay line, so the escapes are replayed through the
//! simulator's own plant and pedestrian from a copy of that instant rather than in the
//! envelope's closed form. The replay samples contact at the crossing's own step, as
//! the crossing itself does.

use serde::{Deserialize, Serialize};

use crate::trial::Crossing;

/// A constant-acceleration escape, begun after the actuation delay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Escape {
    /// `-a_max` to a stop, then at rest.
    Brake,
    /// Hold the speed limit.
    Hold,
    /// `+a_accel_max`.
    Throttle,
}

impl Escape {
    pub fn as_str(self) -> &'static str {
        match self {
            Escape::Brake => "brake",
            Escape::Hold => "hold",
            Escape::Throttle => "throttle",
        }
    }
}

/// The three escapes' margins: the closest the footprint comes to the pedestrian, m;
/// 0 for contact, infinite when the pedestrian never steps off ahead of the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EscapeMargins {
    #[serde(with = "crate::shard::exact_f64")]
    pub brake_m: f64,
    #[serde(with = "crate::shard::exact_f64")]
    pub hold_m: f64,
    #[serde(with = "crate::shard::exact_f64")]
    pub throttle_m: f64,
}

impl EscapeMargins {
    /// At least one escape makes no contact.
    pub fn avoidable(&self) -> bool {
        self.best().1 > 0.0
    }

    /// The escape with the largest margin, and that margin.
    pub fn best(&self) -> (Escape, f64) {
        [
            (Escape::Brake, self.brake_m),
            (Escape::Hold, self.hold_m),
            (Escape::Throttle, self.throttle_m),
        ]
        .into_iter()
        .fold((Escape::Brake, f64::NEG_INFINITY), |best, e| {
            if e.1 > best.1 {
                e
            } else {
                best
            }
        })
    }
}

impl EscapeMargins {
    /// The three escapes replayed from `at_step_off`, a copy of a crossing taken when
    /// its pedestrian stepped off.
    pub fn replayed_from(at_step_off: &Crossing) -> EscapeMargins {
        let params = &at_step_off.config().params;
        EscapeMargins {
            brake_m: at_step_off.closest_under_constant_command_m(-params.max_accel_mps2),
            hold_m: at_step_off.closest_under_constant_command_m(0.0),
            throttle_m: at_step_off
                .closest_under_constant_command_m(params.full_throttle_accel_mps2),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envelope::{escape_margins, EnvelopeGrid};
    use crosswalk_law::policy::{HybridLaw, Policy};
    use crosswalk_law::{DecisionProfile, Mode, RightOfWayRule};

    /// Steps `crossing` with `next` answering each observation until its pedestrian
    /// steps off; a copy of it then, or `None` if she never does.
    fn to_step_off(
        crossing: &mut Crossing,
        next: &mut impl FnMut(&mut Crossing) -> (f64, Mode),
    ) -> Option<Crossing> {
        while !crossing.is_over() {
            crossing.observe();
            if crossing.pedestrian_has_stepped_off() {
                return Some(crossing.clone());
            }
            let (accel, mode) = next(crossing);
            crossing.apply(accel, mode);
        }
        None
    }

    fn grid() -> Vec<crate::envelope::Cell> {
        // Coarse, but every lane, side and road of the dense grid, short gaps to long;
        // and the dense grid's only unavoidable cells (lane A, same side, 3 m/s, 0.5 s
        // delay, she steps off with the bumper at the crosswalk's edge).
        let mut cells = EnvelopeGrid::new(0.3, 3.0, 0.25).cells();
        for lanes in [2, 4] {
            for gap_s in [0.1, 0.15] {
                cells.push(crate::envelope::Cell {
                    gap_s,
                    lanes,
                    lane: 0,
                    side: crate::scenario::Side::Same,
                    speed_limit_mps: 3.0,
                    delay_s: 0.5,
                });
            }
        }
        cells
    }

    #[test]
    fn the_replay_gives_the_envelopes_verdict_for_a_cruising_vehicle() {
        let (mut agree, mut cells, mut unavoidable) = (0, 0, 0);
        for cell in grid() {
            let config = cell
                .trial_config(DecisionProfile::Guarded, RightOfWayRule::CONSERVATIVE)
                .unwrap();
            let exact = escape_margins(&config);
            let mut crossing = Crossing::new(&config);
            let Some(at) = to_step_off(&mut crossing, &mut |_| (0.0, Mode::Driving)) else {
                assert_eq!(exact.best().1, f64::INFINITY, "{cell:?}");
                continue;
            };
            let replayed = EscapeMargins::replayed_from(&at);
            cells += 1;
            agree += usize::from(replayed.avoidable() == exact.avoidable());
            // The closed form is exact and the replay samples at the step, so they may
            // part only where the best escape grazes her.
            if exact.best().1 > 0.1 {
                assert!(replayed.avoidable(), "{cell:?}: {exact:?} vs {replayed:?}");
            }
            if !exact.avoidable() {
                assert!(
                    replayed.best().1 < 0.1,
                    "{cell:?}: {exact:?} vs {replayed:?}"
                );
            }
            // The replay ends with the crossing, when the rear clears the crosswalk, and
            // the closed form follows her to the far curb: its margins can only be closer.
            for (e, r) in [
                (exact.brake_m, replayed.brake_m),
                (exact.hold_m, replayed.hold_m),
                (exact.throttle_m, replayed.throttle_m),
            ] {
                assert!(r >= e - 0.2, "{cell:?}: {exact:?} vs {replayed:?}");
            }
            unavoidable += usize::from(!exact.avoidable());
        }
        eprintln!("{cells} cells, {unavoidable} unavoidable, {agree} agree");
        assert!(cells > 1000, "{cells} cells with a step-off");
        assert!(agree * 100 >= cells * 99, "{agree} of {cells} agree");
    }

    #[test]
    fn a_closed_loop_contact_where_physics_allowed_an_escape_is_judged_avoidable() {
        // The `paper` profile meets pedestrians the envelope says it could have missed;
        // judged from the loop's own state at the step-off, those contacts count
        // against it, and the ones no escape could miss do not.
        let (mut avoidable, mut unavoidable) = (0, 0);
        let rule = RightOfWayRule::CONSERVATIVE;
        for cell in grid() {
            let config = cell.trial_config(DecisionProfile::Paper, rule).unwrap();
            let (params, law) = (config.params, HybridLaw);
            let mut memory = Default::default();
            let mut decide = |crossing: &mut Crossing| {
                let command = law.step(&mut memory, &crossing.observe().inputs(), &params, &rule);
                (command.accel_mps2, command.mode)
            };
            let mut crossing = Crossing::new(&config);
            let Some(at) = to_step_off(&mut crossing, &mut decide) else {
                continue;
            };
            while !crossing.is_over() {
                let (accel, mode) = decide(&mut crossing);
                crossing.apply(accel, mode);
            }
            if !crossing.outcome().collision {
                continue;
            }
            let judged = EscapeMargins::replayed_from(&at);
            let exact = escape_margins(&cell.trial_config(DecisionProfile::Guarded, rule).unwrap());
            if exact.best().1 > 0.1 {
                assert!(judged.avoidable(), "{cell:?}: {exact:?} vs {judged:?}");
            }
            if judged.avoidable() {
                avoidable += 1;
            } else {
                unavoidable += 1;
            }
        }
        eprintln!("{avoidable} avoidable, {unavoidable} unavoidable");
        assert!(
            avoidable > 0,
            "the grid catches none of `paper`'s avoidable contacts"
        );
        assert!(unavoidable > 0, "the grid has no unavoidable contact");
    }
}
