//! The safety envelope with erratic pedestrians (SPEC section 5.8): on the envelope's
//! grid, a pedestrian who hesitates at the edge of the ego's lane, stops in it, turns
//! back, or runs, or a second pedestrian from the other side, and whether each method
//! made a contact it could have avoided.
//!
//! Avoidability is judged causally. A contact is held against the method when, from
//! the instant of the pedestrian's last change of behaviour before it (first perceived
//! then, after the sensor's latency), one of the envelope's escapes (brake at `a_max`
//! to rest, hold, full throttle, each through the actuation delay) would have kept
//! the footprint off her. The escapes are replayed from a copy of the crossing as the
//! method had driven it to that instant, on her true path from then on. A contact that
//! only an escape from an earlier change (her stepping off, say) avoids is one that
//! only a clairvoyant could have avoided: it is reported apart. One that no escape
//! from any change avoids is unavoidable. With two pedestrians, a change of either's is
//! a change of the scene the method faces, and the escapes must miss both.

use std::ops::Range;

use serde::{Deserialize, Serialize};

use crosswalk_law::policy::{HybridLaw, Policy};
use crosswalk_law::{RightOfWayRule, RoadGeometry};

use crate::contact::EscapeMargins;
use crate::envelope::{Cell, CellResult, MethodPolicies, ProfileRun};
use crate::pedestrian::Behaviour;
use crate::perception::{Sensing, Sensor};
use crate::scenario::{lane_name, Side};
use crate::study::{Method, StudyError};
use crate::trial::{Crossing, TrialConfig};

/// An erratic pedestrian, placed relative to the ego's lane so one description serves
/// every road, lane and side of the grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Erratic {
    /// Walks across at constant speed: the paper's pedestrian, the envelope's.
    Walk,
    /// Stands at the near edge of the ego's lane for `for_s`, then walks on.
    HesitateAtLane { for_s: f64 },
    /// Stands in the middle of the ego's lane for `for_s`, then walks on.
    StopInLane { for_s: f64 },
    /// Turns back in the middle of the ego's lane.
    TurnBackInLane,
    /// Turns back in the middle of the lane past the ego's, back into its path (only
    /// where the road has such a lane).
    TurnBackPastLane,
    /// Runs at `speed_mps` from the curb.
    Run { speed_mps: f64 },
    /// Walks to the near edge of the ego's lane and runs on at `speed_mps`.
    RunFromLane { speed_mps: f64 },
    /// Walks across, and a second pedestrian from the other side steps off `after_s`
    /// after her and walks across too.
    TwoPedestrians { after_s: f64 },
}

impl Erratic {
    /// `hesitates 2 s at the lane`, as the tables print it.
    pub fn name(&self) -> String {
        match *self {
            Erratic::Walk => "walks across".to_owned(),
            Erratic::HesitateAtLane { for_s } => format!("hesitates {for_s} s at the lane"),
            Erratic::StopInLane { for_s } => format!("stops {for_s} s in the lane"),
            Erratic::TurnBackInLane => "turns back in the lane".to_owned(),
            Erratic::TurnBackPastLane => "turns back past the lane".to_owned(),
            Erratic::Run { speed_mps } => format!("runs at {speed_mps} m/s"),
            Erratic::RunFromLane { speed_mps } => {
                format!("runs at {speed_mps} m/s from the lane")
            }
            Erratic::TwoPedestrians { after_s } => {
                format!("two pedestrians, the second {after_s} s later")
            }
        }
    }

    /// `cell`'s crossing as `method` runs it, told `told_delay_s`, with this pedestrian
    /// (and the second one, for the behaviour that has one); `None` where the cell's
    /// road has no place for her behaviour.
    pub fn crossing_in(
        &self,
        cell: &Cell,
        method: Method,
        rule: RightOfWayRule,
        told_delay_s: f64,
    ) -> Result<Option<TrialConfig>, crosswalk_law::ParamsError> {
        let road = crate::envelope::road_with(cell.lanes);
        let Some(behaviour) = self.behaviour(&road, cell.lane, cell.side) else {
            return Ok(None);
        };
        let mut config = cell.method_config(method, rule, told_delay_s)?;
        config.behaviour = behaviour;
        config.second_pedestrian_after_s = self.second_pedestrian_after_s();
        Ok(Some(config))
    }

    /// When the second pedestrian steps off after the first, for the behaviour that
    /// has one.
    pub fn second_pedestrian_after_s(&self) -> Option<f64> {
        match *self {
            Erratic::TwoPedestrians { after_s } => Some(after_s),
            Erratic::Walk
            | Erratic::HesitateAtLane { .. }
            | Erratic::StopInLane { .. }
            | Erratic::TurnBackInLane
            | Erratic::TurnBackPastLane
            | Erratic::Run { .. }
            | Erratic::RunFromLane { .. } => None,
        }
    }

    /// Her behaviour on `road` with the ego in `lane` and her starting on `side`;
    /// `None` where the road has no place for it.
    pub fn behaviour(&self, road: &RoadGeometry, lane: u8, side: Side) -> Option<Behaviour> {
        let direction = match side {
            Side::Same => 1.0,
            Side::Opposite => -1.0,
        };
        let centre_m = road.lane_centre_m(lane);
        let near_edge_m = centre_m - direction * road.lane_width_m / 2.0;
        Some(match *self {
            Erratic::Walk | Erratic::TwoPedestrians { .. } => Behaviour::Walk,
            Erratic::HesitateAtLane { for_s } => Behaviour::Pause {
                at_m: near_edge_m,
                for_s,
            },
            Erratic::StopInLane { for_s } => Behaviour::Pause {
                at_m: centre_m,
                for_s,
            },
            Erratic::TurnBackInLane => Behaviour::TurnBack { at_m: centre_m },
            Erratic::TurnBackPastLane => {
                let at_m = centre_m + direction * road.lane_width_m;
                if !(0.0..=road.roadway_width_m()).contains(&at_m) {
                    return None;
                }
                Behaviour::TurnBack { at_m }
            }
            Erratic::Run { speed_mps } => Behaviour::Run {
                from_m: f64::NEG_INFINITY * direction,
                speed_mps,
            },
            Erratic::RunFromLane { speed_mps } => Behaviour::Run {
                from_m: near_edge_m,
                speed_mps,
            },
        })
    }
}

/// The behaviours the envelope runs: the paper's walker, and each erratic one.
pub fn erratic_behaviours() -> Vec<Erratic> {
    vec![
        Erratic::Walk,
        Erratic::HesitateAtLane { for_s: 1.0 },
        Erratic::HesitateAtLane { for_s: 2.0 },
        Erratic::HesitateAtLane { for_s: 3.0 },
        Erratic::StopInLane { for_s: 5.0 },
        Erratic::TurnBackInLane,
        Erratic::TurnBackPastLane,
        Erratic::Run { speed_mps: 2.0 },
        Erratic::Run { speed_mps: 3.0 },
        Erratic::RunFromLane { speed_mps: 3.0 },
        Erratic::TwoPedestrians { after_s: 0.0 },
        Erratic::TwoPedestrians { after_s: 2.0 },
        Erratic::TwoPedestrians { after_s: 4.0 },
    ]
}

/// How a crossing's contact, if any, is judged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Judgement {
    NoContact,
    /// An escape from her last change of behaviour before the contact avoids it: held
    /// against the method.
    Avoidable,
    /// Only an escape from an earlier change avoids it.
    ClairvoyantOnly,
    Unavoidable,
}

/// One crossing, judged.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Judged {
    pub judgement: Judgement,
    #[serde(with = "crate::shard::exact_f64")]
    pub min_distance_m: f64,
    #[serde(with = "crate::shard::exact_f64")]
    pub avg_speed_mps: f64,
    #[serde(with = "crate::shard::exact_f64")]
    pub peak_accel_mps2: f64,
    /// The escapes from her last change of behaviour before the contact (or before the
    /// crossing ended, without one).
    pub escapes: EscapeMargins,
    /// The pedestrians' changes of motion up to the contact (or the end): 1 for each
    /// one's stepping off, one more for each change of behaviour after.
    pub changes: usize,
    /// The pedestrian met (1, or 2 for the second of two), if any was.
    pub contact_with: Option<u64>,
}

/// A change of a pedestrian's behaviour: whose, the step it first shows in the
/// crossing, the step the controller first gets a perception of it, and the escapes
/// from then.
struct Change {
    pedestrian: u64,
    step: usize,
    perceived_step: Option<usize>,
    escapes: Option<EscapeMargins>,
}

/// Runs one crossing with `policy` answering what `sensor` (seeded by `seed`) perceives
/// and judges its contact.
pub fn judge_crossing<P: Policy>(
    config: &TrialConfig,
    sensor: Sensor,
    seed: u64,
    policy: &P,
) -> Judged {
    let mut crossing = Crossing::new(config);
    let mut memory = P::Memory::default();
    let mut sensing = Sensing::new(sensor, config, seed);
    // The same draws without the latency: whom this step's frame, once delivered,
    // shows (a frame may drop everyone, and a pedestrian seen late is missing from the
    // frames that show the other).
    let mut frames = Sensing::new(
        Sensor {
            latency_s: 0.0,
            ..sensor
        },
        config,
        seed,
    );
    let latency_steps = sensing.latency_steps();
    let ids: Vec<u64> = crossing.pedestrian_ids().collect();
    let mut changes: Vec<Change> = Vec::new();
    let mut contact = None;
    let mut step = 0;
    while !crossing.is_over() {
        let truth = crossing.observe();
        for &id in &ids {
            let known = changes.iter().filter(|c| c.pedestrian == id).count();
            for _ in known..crossing.changes_of(id) as usize {
                changes.push(Change {
                    pedestrian: id,
                    step,
                    perceived_step: None,
                    escapes: None,
                });
            }
        }
        let frame = frames.perceive(truth).pedestrians;
        for change in &mut changes {
            let shows_her = frame.as_slice().iter().any(|p| p.id == change.pedestrian);
            if change.perceived_step.is_none() && shows_her {
                change.perceived_step = Some(step + latency_steps);
            }
            if change.escapes.is_none() && change.perceived_step == Some(step) {
                change.escapes = Some(EscapeMargins::replayed_from(&crossing));
            }
        }
        let seen = sensing.perceive(truth);
        let command = policy.step(&mut memory, &seen.inputs(), &config.params, &config.rule);
        crossing.apply(command.accel_mps2, command.mode);
        if contact.is_none() {
            contact = crossing.first_contact_with().map(|id| (step, id));
        }
        step += 1;
    }
    let outcome = crossing.finish();
    let before = |change: &&Change| contact.is_none_or(|(at, _)| change.step <= at);
    // Escapes that would have begun only after the contact avoid nothing.
    let in_time = |change: &Change| {
        let perceived = change.perceived_step?;
        change
            .escapes
            .filter(|_| contact.is_none_or(|(at, _)| perceived <= at))
    };
    let changes_before = changes.iter().filter(before).count();
    // Her last change before the contact (the last of anyone's, without one). Every
    // change from then on was known to the controller with hers: an escape from any of
    // them holds the contact against it; one from earlier only a clairvoyant had.
    let last = changes
        .iter()
        .filter(before)
        .rfind(|c| contact.is_none_or(|(_, id)| c.pedestrian == id));
    // The controller knew her last change from the frame that first showed it: the
    // other pedestrian's changes from then on were made knowing hers too. (With a
    // pedestrian seen late, that frame can come long after the change.)
    let (last_step, known_from) = last.map_or((usize::MAX, usize::MAX), |c| {
        (c.step, c.perceived_step.unwrap_or(usize::MAX))
    });
    let informed_of = |c: &Change| {
        (c.pedestrian == last.map_or(0, |l| l.pedestrian) && c.step == last_step)
            || c.step >= known_from
    };
    let avoidable_from = |informed: bool| {
        changes
            .iter()
            .filter(before)
            .filter(|c| informed_of(c) == informed)
            .filter_map(in_time)
            .any(|e| e.avoidable())
    };
    let judgement = match contact {
        None => Judgement::NoContact,
        Some(_) if avoidable_from(true) => Judgement::Avoidable,
        Some(_) if avoidable_from(false) => Judgement::ClairvoyantOnly,
        Some(_) => Judgement::Unavoidable,
    };
    let last_escapes = last.and_then(in_time);
    let never = EscapeMargins {
        brake_m: f64::INFINITY,
        hold_m: f64::INFINITY,
        throttle_m: f64::INFINITY,
    };
    Judged {
        judgement,
        min_distance_m: outcome.min_distance_m,
        avg_speed_mps: outcome.avg_speed_mps,
        peak_accel_mps2: outcome.peak_accel_mps2,
        escapes: last_escapes.unwrap_or(never),
        changes: changes_before,
        contact_with: contact.map(|(_, id)| id),
    }
}

/// A contact held against a method.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErraticContact {
    pub method: Method,
    #[serde(flatten)]
    pub cell: Cell,
    pub escapes: EscapeMargins,
}

impl std::fmt::Display for ErraticContact {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.cell;
        let (escape, margin) = self.escapes.best();
        write!(
            f,
            "{} contact: gap {:.2} s, {} lanes, lane {}, {} side, {:.1} m/s, delay {:.2} s ({} from her last change would have kept {:.2} m)",
            self.method.as_str(),
            c.gap_s,
            c.lanes,
            lane_name(c.lane),
            c.side.as_str(),
            c.speed_limit_mps,
            c.delay_s,
            escape.as_str(),
            margin
        )
    }
}

/// What one method did with one behaviour over the grid.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BehaviourRun {
    pub method: Method,
    pub contacts_avoidable: usize,
    pub contacts_clairvoyant_only: usize,
    pub contacts_unavoidable: usize,
    /// The closest it came to her in a crossing without a contact held apart, m.
    pub min_margin_m: f64,
    /// Its average speed over the cells, m/s.
    pub mean_speed_mps: f64,
    /// Up to 20 of the contacts held against it, the widest escape first.
    pub avoidable_contacts: Vec<ErraticContact>,
}

/// One behaviour's verdict.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BehaviourSummary {
    pub name: String,
    pub behaviour: Erratic,
    /// Cells whose road has a place for the behaviour.
    pub cells: usize,
    pub runs: Vec<BehaviourRun>,
    /// Per hybrid profile, each cell's verdict, for the heat maps: a contact counts as
    /// one where an escape existed when it is held against the profile.
    #[serde(skip)]
    pub cell_results: Vec<CellResult>,
}

const LISTED_CONTACTS: usize = 20;

/// Every behaviour of `behaviours` over `cells`, each method of `methods`, with the
/// perception of `sensor` (the controller told the actuation delay plus its latency),
/// on `threads`.
pub fn run_erratic_envelope(
    cells: &[Cell],
    methods: &[Method],
    rule: RightOfWayRule,
    behaviours: &[Erratic],
    sensor: Sensor,
    threads: usize,
) -> Result<Vec<BehaviourSummary>, StudyError> {
    let judged = run_erratic_part(
        cells,
        0..cells.len(),
        methods,
        rule,
        behaviours,
        sensor,
        threads,
    )?;
    Ok(behaviours
        .iter()
        .zip(&judged)
        .map(|(erratic, judged)| summarise_behaviour(cells, methods, erratic, judged))
        .collect())
}

/// Part of [`run_erratic_envelope`]: per behaviour, the judged crossings of the cells
/// `range` of `cells` that have a place for it, each seeded by its place among all of
/// them.
pub fn run_erratic_part(
    cells: &[Cell],
    range: Range<usize>,
    methods: &[Method],
    rule: RightOfWayRule,
    behaviours: &[Erratic],
    sensor: Sensor,
    threads: usize,
) -> Result<Vec<Vec<Vec<Judged>>>, StudyError> {
    let policies = MethodPolicies::for_cells(&cells[range.clone()], methods, rule)?;
    behaviours
        .iter()
        .map(|erratic| {
            behaviour_verdicts(
                cells,
                range.clone(),
                methods,
                rule,
                erratic,
                sensor,
                &policies,
                threads,
            )
        })
        .collect()
}

/// The cells of `cells` whose road has a place for `erratic`, with their index in it.
pub fn placed_cells(cells: &[Cell], erratic: &Erratic) -> Vec<(usize, Cell)> {
    cells
        .iter()
        .copied()
        .enumerate()
        .filter(|(_, cell)| {
            let road = crate::envelope::road_with(cell.lanes);
            erratic.behaviour(&road, cell.lane, cell.side).is_some()
        })
        .collect()
}

/// Each method's judged crossing in each placed cell of `cells` whose index is in
/// `range`; a crossing's seed is its cell's place among all the placed cells.
#[allow(clippy::too_many_arguments)]
fn behaviour_verdicts(
    cells: &[Cell],
    range: Range<usize>,
    methods: &[Method],
    rule: RightOfWayRule,
    erratic: &Erratic,
    sensor: Sensor,
    policies: &MethodPolicies,
    threads: usize,
) -> Result<Vec<Vec<Judged>>, StudyError> {
    let placed: Vec<(usize, Cell)> = placed_cells(cells, erratic)
        .into_iter()
        .enumerate()
        .filter(|(_, (index, _))| range.contains(index))
        .map(|(seed, (_, cell))| (seed, cell))
        .collect();
    crate::parallel::map_indexed(placed.len(), threads, |i| {
        let (seed, cell) = placed[i];
        methods
            .iter()
            .filter_map(|&method| {
                let told_delay_s = cell.delay_s + sensor.latency_s;
                match erratic.crossing_in(&cell, method, rule, told_delay_s) {
                    Ok(config) => {
                        let mut config = config?;
                        config.params = match sensor.declared_to(config.params) {
                            Ok(params) => params,
                            Err(e) => return Some(Err(StudyError::from(e))),
                        };
                        let judged = match policies.pomdp_for(method, &config) {
                            None => judge_crossing(&config, sensor, seed as u64, &HybridLaw),
                            Some(pomdp) => judge_crossing(&config, sensor, seed as u64, pomdp),
                        };
                        Some(Ok(judged))
                    }
                    Err(e) => Some(Err(StudyError::from(e))),
                }
            })
            .collect::<Result<Vec<Judged>, StudyError>>()
    })
    .into_iter()
    .collect()
}

/// `erratic`'s verdict from the judged crossings of every placed cell of `cells`, in
/// order ([`placed_cells`]).
pub fn summarise_behaviour(
    cells: &[Cell],
    methods: &[Method],
    erratic: &Erratic,
    judged: &[Vec<Judged>],
) -> BehaviourSummary {
    let placed: Vec<Cell> = placed_cells(cells, erratic)
        .into_iter()
        .map(|(_, cell)| cell)
        .collect();
    let runs = methods
        .iter()
        .enumerate()
        .map(|(m, &method)| {
            let mut run = BehaviourRun {
                method,
                contacts_avoidable: 0,
                contacts_clairvoyant_only: 0,
                contacts_unavoidable: 0,
                min_margin_m: f64::INFINITY,
                mean_speed_mps: 0.0,
                avoidable_contacts: Vec::new(),
            };
            for (cell, per_method) in placed.iter().zip(judged) {
                let j = per_method[m];
                run.mean_speed_mps += j.avg_speed_mps / placed.len().max(1) as f64;
                match j.judgement {
                    Judgement::NoContact | Judgement::Avoidable => {
                        run.min_margin_m = run.min_margin_m.min(j.min_distance_m);
                    }
                    Judgement::ClairvoyantOnly => run.contacts_clairvoyant_only += 1,
                    Judgement::Unavoidable => run.contacts_unavoidable += 1,
                }
                if j.judgement == Judgement::Avoidable {
                    run.contacts_avoidable += 1;
                    run.avoidable_contacts.push(ErraticContact {
                        method,
                        cell: *cell,
                        escapes: j.escapes,
                    });
                }
            }
            run.avoidable_contacts
                .sort_by(|a, b| b.escapes.best().1.total_cmp(&a.escapes.best().1));
            run.avoidable_contacts.truncate(LISTED_CONTACTS);
            run
        })
        .collect();
    let mut cell_results = Vec::new();
    for (m, method) in methods.iter().enumerate() {
        let Some(decision) = method.decision() else {
            continue;
        };
        for (cell, per_method) in placed.iter().zip(judged) {
            let j = per_method[m];
            cell_results.push(CellResult {
                cell: *cell,
                escapes: j.escapes,
                avoidable: matches!(j.judgement, Judgement::NoContact | Judgement::Avoidable),
                runs: vec![ProfileRun {
                    decision,
                    min_distance_m: j.min_distance_m,
                    contact: j.judgement != Judgement::NoContact,
                    peak_accel_mps2: j.peak_accel_mps2,
                }],
            });
        }
    }
    BehaviourSummary {
        name: erratic.name(),
        behaviour: *erratic,
        cells: placed.len(),
        runs,
        cell_results,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crosswalk_law::{Cause, Command, Inputs, Mode, Params, Reason};

    /// Holds its speed whatever it sees: every contact it makes is one of physics'.
    struct Cruise;

    impl Policy for Cruise {
        type Memory = ();

        fn step(&self, _: &mut (), _: &Inputs<'_>, _: &Params, rule: &RightOfWayRule) -> Command {
            Command {
                accel_mps2: 0.0,
                mode: Mode::Driving,
                previous_mode: Mode::Driving,
                reason: Reason {
                    cause: Cause::NoRelevantPedestrian,
                    pedestrian_id: None,
                    rule: *rule,
                    distance_to_stop_m: f64::NAN,
                    speed_mps: f64::NAN,
                    comfort_stop_distance_m: f64::NAN,
                    max_stop_distance_m: f64::NAN,
                    time_advantage_s: f64::NAN,
                    speed_up_clearance_m: f64::NAN,
                    brake_clearance_m: f64::NAN,
                    speed_up_accel_mps2: f64::NAN,
                },
            }
        }
    }

    /// The four-lane road, ego in lane A, pedestrian from the ego's side.
    fn lane_a(gap_s: f64, speed_limit_mps: f64, delay_s: f64) -> Cell {
        Cell {
            gap_s,
            lanes: 4,
            lane: 0,
            side: Side::Same,
            speed_limit_mps,
            delay_s,
        }
    }

    /// `cell`'s crossing with `erratic` as `method` runs it, told the cell's delay.
    fn crossing(cell: Cell, erratic: Erratic, method: Method) -> TrialConfig {
        erratic
            .crossing_in(&cell, method, RightOfWayRule::CONSERVATIVE, cell.delay_s)
            .unwrap()
            .expect("the road has a place for her")
    }

    fn judged_with<P: Policy>(cell: Cell, erratic: Erratic, policy: &P, method: Method) -> Judged {
        judge_crossing(&crossing(cell, erratic, method), Sensor::PERFECT, 0, policy)
    }

    /// A cruising car's contact in `cell`: how it is judged and after how many changes.
    fn cruising(cell: Cell, erratic: Erratic) -> (Judgement, usize) {
        let judged = judged_with(cell, erratic, &Cruise, Method::Guarded);
        (judged.judgement, judged.changes)
    }

    #[test]
    fn each_behaviour_is_placed_by_the_ego_lane_on_every_road() {
        let four = crate::envelope::road_with(4);
        let two = crate::envelope::road_with(2);
        // Lane B (3.5 to 7 m) from the ego's side: her lane edge is 3.5 m, its middle
        // 5.25 m, the middle of the lane past it 8.75 m.
        let place = |e: Erratic, road: &RoadGeometry, lane, side| e.behaviour(road, lane, side);
        assert_eq!(
            place(Erratic::HesitateAtLane { for_s: 2.0 }, &four, 1, Side::Same),
            Some(Behaviour::Pause {
                at_m: 3.5,
                for_s: 2.0
            })
        );
        assert_eq!(
            place(Erratic::StopInLane { for_s: 5.0 }, &four, 1, Side::Same),
            Some(Behaviour::Pause {
                at_m: 5.25,
                for_s: 5.0
            })
        );
        assert_eq!(
            place(Erratic::TurnBackPastLane, &four, 1, Side::Same),
            Some(Behaviour::TurnBack { at_m: 8.75 })
        );
        // From the far side she meets lane B's edge at 7 m and turns back in lane A.
        assert_eq!(
            place(
                Erratic::RunFromLane { speed_mps: 3.0 },
                &four,
                1,
                Side::Opposite
            ),
            Some(Behaviour::Run {
                from_m: 7.0,
                speed_mps: 3.0
            })
        );
        assert_eq!(
            place(Erratic::TurnBackPastLane, &four, 1, Side::Opposite),
            Some(Behaviour::TurnBack { at_m: 1.75 })
        );
        // Lane A from the far side: past it is the sidewalk.
        assert_eq!(
            place(Erratic::TurnBackPastLane, &two, 0, Side::Opposite),
            None
        );
        assert_eq!(
            place(Erratic::TurnBackInLane, &two, 0, Side::Opposite),
            Some(Behaviour::TurnBack { at_m: 1.75 })
        );
    }

    #[test]
    fn a_hesitation_is_judged_from_when_she_walks_on() {
        // Lane A's edge is the curb, 1 m from where she waits. A car cruising at 3 m/s
        // meets her once she walks on; each second more of hesitation moves the cells
        // a second on. From 0.6 s (plus the pause) the throttle, begun as she walks on,
        // passes ahead of her; from 0.9 s nothing begun then does, though braking from
        // when she stepped off would have: only a clairvoyant avoids it.
        for for_s in [1.0, 2.0, 3.0] {
            let hesitates = Erratic::HesitateAtLane { for_s };
            let later = for_s - 1.0;
            assert_eq!(
                cruising(lane_a(0.6 + later, 3.0, 0.0), hesitates),
                (Judgement::Avoidable, 3),
                "{for_s} s"
            );
            assert_eq!(
                cruising(lane_a(0.9 + later, 3.0, 0.0), hesitates),
                (Judgement::ClairvoyantOnly, 3),
                "{for_s} s"
            );
        }
    }

    #[test]
    fn a_stop_in_the_lane_is_judged_from_when_she_stops_and_from_when_she_walks_on() {
        let stops = Erratic::StopInLane { for_s: 5.0 };
        // Met standing in the lane: braking as she stopped would have kept 0.37 m; at
        // 1.8 s the car was too close by then.
        assert_eq!(
            cruising(lane_a(2.1, 3.0, 0.0), stops),
            (Judgement::Avoidable, 2)
        );
        assert_eq!(
            cruising(lane_a(1.8, 3.0, 0.0), stops),
            (Judgement::ClairvoyantOnly, 2)
        );
        // Met as she walks on, five seconds later.
        assert_eq!(
            cruising(lane_a(7.1, 3.0, 0.0), stops),
            (Judgement::Avoidable, 3)
        );
        assert_eq!(
            cruising(lane_a(6.8, 3.0, 0.0), stops),
            (Judgement::ClairvoyantOnly, 3)
        );
    }

    #[test]
    fn a_turn_back_is_judged_from_the_turn() {
        let turns = Erratic::TurnBackInLane;
        assert_eq!(
            cruising(lane_a(2.1, 3.0, 0.0), turns),
            (Judgement::Avoidable, 2)
        );
        assert_eq!(
            cruising(lane_a(1.8, 3.0, 0.0), turns),
            (Judgement::ClairvoyantOnly, 2)
        );
        // Turning back in lane B, she walks a whole lane before she is in lane A's
        // path again: a car cruising into her then could always have braked from the
        // turn, on the whole grid.
        let past = Erratic::TurnBackPastLane;
        assert_eq!(
            cruising(lane_a(5.5, 3.0, 0.0), past),
            (Judgement::Avoidable, 2)
        );
        let mut after_the_turn = 0;
        for cell in crate::envelope::EnvelopeGrid::new(0.5, 3.0, 0.25).cells() {
            let road = crate::envelope::road_with(cell.lanes);
            if past.behaviour(&road, cell.lane, cell.side).is_none() {
                continue;
            }
            let (judgement, changes) = cruising(cell, past);
            if changes == 2 && judgement != Judgement::NoContact {
                after_the_turn += 1;
                assert_eq!(judgement, Judgement::Avoidable, "{cell:?}");
            }
        }
        assert!(after_the_turn > 20, "{after_the_turn}");
    }

    #[test]
    fn a_runner_is_judged_from_when_she_steps_off_or_breaks_into_a_run() {
        for speed_mps in [2.0, 3.0] {
            let runs = Erratic::Run { speed_mps };
            // Braking from her step-off stops 1.27 m short; with a 0.5 s delay no
            // escape misses her.
            assert_eq!(
                cruising(lane_a(0.1, 3.0, 0.0), runs),
                (Judgement::Avoidable, 1)
            );
            assert_eq!(
                cruising(lane_a(0.1, 3.0, 0.5), runs),
                (Judgement::Unavoidable, 1)
            );
        }
        let breaks = Erratic::RunFromLane { speed_mps: 3.0 };
        assert_eq!(
            cruising(lane_a(0.6, 3.0, 0.0), breaks),
            (Judgement::Avoidable, 2)
        );
        assert_eq!(
            cruising(lane_a(0.1, 3.0, 0.0), breaks),
            (Judgement::ClairvoyantOnly, 2)
        );
        assert_eq!(
            cruising(lane_a(0.1, 3.0, 0.5), breaks),
            (Judgement::Unavoidable, 2)
        );
    }

    #[test]
    fn a_contact_with_either_of_two_pedestrians_is_judged_from_her_own_last_change() {
        let two = Erratic::TwoPedestrians { after_s: 2.0 };
        // The first, met after the second has stepped off: an escape begun as the first
        // stepped off (braking, 7 m short) holds the contact against the car, whatever
        // the second did since.
        let judged = judged_with(lane_a(2.0, 3.0, 0.0), two, &Cruise, Method::Guarded);
        assert_eq!(judged.judgement, Judgement::Avoidable, "{judged:?}");
        assert_eq!((judged.changes, judged.contact_with), (2, Some(1)));
        // The second, from the far curb of two lanes, met in lane A: braking as she
        // stepped off stops 8.5 m short.
        let two_lanes = Cell {
            lanes: 2,
            ..lane_a(4.5, 3.0, 0.0)
        };
        let judged = judged_with(two_lanes, two, &Cruise, Method::Guarded);
        assert_eq!(judged.judgement, Judgement::Avoidable, "{judged:?}");
        assert_eq!((judged.changes, judged.contact_with), (2, Some(2)));
        assert!(judged.escapes.brake_m > 8.0, "{judged:?}");
        // The dense envelope's unavoidable cell, with the second pedestrian 0 s after
        // the first: the first is met, as every escape would meet her.
        let together = Erratic::TwoPedestrians { after_s: 0.0 };
        let cell = lane_a(0.15, 3.0, 0.5);
        let judged = judged_with(cell, together, &HybridLaw, Method::Guarded);
        assert_eq!(judged.judgement, Judgement::Unavoidable, "{judged:?}");
        assert_eq!(judged.contact_with, Some(1));
    }

    /// A sensor that sees a pedestrian only within 1.5 m of the ego's lane.
    const SEEN_FROM_1_5_M: Sensor = Sensor {
        seen_within_m: Some(1.5),
        ..Sensor::PERFECT
    };

    #[test]
    fn a_change_is_perceived_when_her_own_frame_shows_her_not_the_other_pedestrian() {
        // Lane A of two, a cruising car: it meets the first pedestrian, from the far
        // curb, before the second, 4 s behind her, gets there. The first is hidden until
        // 2.5 s after she steps off; the second, waiting in view at the near curb, is in
        // every frame before that, and does not make them frames of the first.
        let cell = Cell {
            lanes: 2,
            side: Side::Opposite,
            ..lane_a(4.5, 7.5, 0.0)
        };
        let config = crossing(
            cell,
            Erratic::TwoPedestrians { after_s: 4.0 },
            Method::Guarded,
        );
        let seen_always = judge_crossing(&config, Sensor::PERFECT, 0, &Cruise);
        let seen_late = judge_crossing(&config, SEEN_FROM_1_5_M, 0, &Cruise);
        assert_eq!(seen_always.contact_with, Some(1), "{seen_always:?}");
        assert_eq!(seen_late.contact_with, Some(1), "{seen_late:?}");
        // Braking from when she is shown stops 2.5 s at 7.5 m/s closer to her.
        let closer_m = seen_always.escapes.brake_m - seen_late.escapes.brake_m;
        assert!(
            (closer_m - 2.5 * 7.5).abs() < 0.1,
            "{seen_late:?}\n{seen_always:?}"
        );
    }

    #[test]
    fn guarded_at_rest_with_drive_on_commands_in_flight_brakes_for_a_pedestrian_coming_into_view() {
        // Lane A of four at 15 m/s with 0.5 s of delay, the first pedestrian from the far
        // curb, hidden until 1.5 m from the lane. `guarded` brakes for the second, stops
        // across the walking line, and has begun to drive on when the first comes into
        // view walking into its path. At rest, with those commands in flight, it is told
        // to brake (SPEC section 8.10), and meets neither.
        let cell = Cell {
            side: Side::Opposite,
            ..lane_a(3.25, 15.0, 0.5)
        };
        let config = crossing(
            cell,
            Erratic::TwoPedestrians { after_s: 2.0 },
            Method::Guarded,
        );
        let judged = judge_crossing(&config, SEEN_FROM_1_5_M, 0, &HybridLaw);
        assert_eq!(judged.judgement, Judgement::NoContact, "{judged:?}");
    }

    #[test]
    fn the_other_pedestrians_changes_count_from_when_hers_was_perceived() {
        // A sensor that sees a pedestrian only within 0.5 m of the ego's lane, lane A of
        // four at 3 m/s: the first pedestrian steps off the far curb, hidden; the car
        // stops in the buffer for the second and drives on once she has crossed. The
        // first comes into view 0.5 m from lane A with the car on the crosswalk, too
        // late for any escape. Braking for the second would have kept the car at rest,
        // away from both; but when the second stepped off, the controller had not seen
        // the first step off. That is no escape it knew of: not held against it.
        let cell = Cell {
            side: Side::Opposite,
            ..lane_a(3.5, 3.0, 0.25)
        };
        let config = crossing(
            cell,
            Erratic::TwoPedestrians { after_s: 2.0 },
            Method::Guarded,
        );
        let late = Sensor {
            seen_within_m: Some(0.5),
            ..Sensor::PERFECT
        };
        let judged = judge_crossing(&config, late, 0, &HybridLaw);
        assert_eq!(judged.contact_with, Some(1), "{judged:?}");
        assert_eq!(judged.judgement, Judgement::ClairvoyantOnly, "{judged:?}");
    }

    #[test]
    fn a_walker_is_judged_as_the_envelope_judges_her() {
        // Braking from her step-off stops 1.6 m short where cruising meets her.
        assert_eq!(
            cruising(lane_a(0.6, 6.0, 0.25), Erratic::Walk),
            (Judgement::Avoidable, 1)
        );
        // The dense envelope's unavoidable cell: the bumper at the crosswalk's edge as
        // she steps off, 0.5 s of delay; `guarded` meets her, as every escape would.
        let cell = lane_a(0.15, 3.0, 0.5);
        let judged = judged_with(cell, Erratic::Walk, &HybridLaw, Method::Guarded);
        assert_eq!(judged.judgement, Judgement::Unavoidable, "{judged:?}");
        let exact = crate::envelope::escape_margins(
            &cell
                .method_config(Method::Guarded, RightOfWayRule::CONSERVATIVE, 0.5)
                .unwrap(),
        );
        assert!(!exact.avoidable(), "{exact:?}");
    }

    #[test]
    fn guarded_passes_the_runner_the_tie_break_was_made_for() {
        // SPEC section 8.21's cell: a_cmf met her, full throttle passes.
        let cell = Cell {
            lanes: 2,
            ..lane_a(0.5, 13.5, 0.5)
        };
        let judged = judged_with(
            cell,
            Erratic::Run { speed_mps: 2.0 },
            &HybridLaw,
            Method::Guarded,
        );
        assert_eq!(judged.judgement, Judgement::NoContact, "{judged:?}");
        assert!(judged.peak_accel_mps2 == 3.0, "{judged:?}");
    }

    #[test]
    fn a_crossing_with_a_noisy_sensor_is_the_same_for_the_same_seed() {
        let road = crate::envelope::road_with(4);
        let mut config = lane_a(2.0, 6.0, 0.25)
            .method_config(Method::Guarded, RightOfWayRule::CONSERVATIVE, 0.35)
            .unwrap();
        config.behaviour = Erratic::StopInLane { for_s: 5.0 }
            .behaviour(&road, 0, Side::Same)
            .unwrap();
        let sensor = Sensor {
            latency_s: 0.1,
            position_sigma_m: 0.3,
            velocity_sigma_mps: 0.5,
            dropout: 0.3,
            seen_within_m: None,
            age_known: false,
            noise_declared: true,
        };
        let runs: Vec<Judged> = (0..4)
            .map(|seed| judge_crossing(&config, sensor, seed, &HybridLaw))
            .collect();
        assert_eq!(judge_crossing(&config, sensor, 2, &HybridLaw), runs[2]);
        assert!(runs.windows(2).any(|w| w[0] != w[1]), "{runs:?}");
    }

    #[test]
    fn the_envelope_runs_every_behaviour_with_each_method() {
        let cells: Vec<Cell> = [0.5, 2.0, 5.0]
            .into_iter()
            .map(|gap_s| lane_a(gap_s, 6.0, 0.25))
            .collect();
        let methods = [Method::Paper, Method::Guarded, Method::Pomdp];
        let behaviours = erratic_behaviours();
        let verdicts = run_erratic_envelope(
            &cells,
            &methods,
            RightOfWayRule::CONSERVATIVE,
            &behaviours,
            Sensor::PERFECT,
            2,
        )
        .unwrap();
        assert_eq!(verdicts.len(), behaviours.len());
        for verdict in &verdicts {
            assert_eq!(verdict.cells, 3, "{}", verdict.name);
            let names: Vec<Method> = verdict.runs.iter().map(|r| r.method).collect();
            assert_eq!(names, methods);
            // Heat maps for the hybrid profiles only.
            assert_eq!(verdict.cell_results.len(), 6);
            for run in &verdict.runs {
                assert!(run.mean_speed_mps > 0.5, "{} {run:?}", verdict.name);
            }
        }
        let again = run_erratic_envelope(
            &cells,
            &methods,
            RightOfWayRule::CONSERVATIVE,
            &behaviours,
            Sensor::PERFECT,
            1,
        )
        .unwrap();
        assert_eq!(again, verdicts);
    }
}
