//! The safety envelope (SPEC section 5.4): over a dense grid of accepted gaps, lanes,
//! sides, speed limits, actuation delays and lane counts, whether physics let the
//! vehicle avoid contact with the pedestrian, and whether each decision profile did.
//!
//! Avoidability is decided from the kinematics alone, never by running the controller:
//! the vehicle cruises at its speed limit until the pedestrian steps off (found by
//! stepping the plant with no command, exactly as the simulator would, so the instant
//! is the simulator's own), keeps cruising for the actuation delay, then holds one
//! constant acceleration: `-a_max` to a stop, `0`, or `+a_accel_max`. Contact is exact:
//! the interval of time the pedestrian spends in the footprint's lateral band against
//! the interval the footprint covers the walking line, both in closed form. A cell is
//! avoidable when at least one of the three escapes makes no contact.

use std::collections::BTreeMap;
use std::ops::Range;

use serde::{Deserialize, Serialize};

use crosswalk_law::{
    ControllerParams, DecisionProfile, Footprint, Mode, ParamsError, RightOfWayRule, RoadGeometry,
};

use crosswalk_law::policy::pomdp::{PedestrianRates, PomdpError, QmdpPolicy};
use crosswalk_law::policy::{HybridLaw, PolicyKind};

pub use crate::contact::{Escape, EscapeMargins};
use crate::perception::{run_trial_sensed, Sensing, Sensor};
use crate::scenario::{lane_name, Profile, Side};
use crate::study::{Method, StudyError};
use crate::trial::{run_trial, Crossing, SharedApproach, TrialConfig, TrialOutcome};

/// The grid's axes. Every combination of gap, speed, delay and (lane count, ego lane,
/// side) is one cell; a two-lane road has only lane A in the ego's direction.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EnvelopeGrid {
    pub gaps_s: Vec<f64>,
    pub speed_limits_mps: Vec<f64>,
    pub delays_s: Vec<f64>,
    pub lane_counts: Vec<u8>,
}

/// `lo, lo + step, ..` up to `hi` (within a millionth of a step), each value rounded to
/// 1e-9 so `0.05 * 3` prints as 0.15.
fn axis(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let count = ((hi - lo) / step + 1e-6).floor() as usize;
    (0..=count)
        .map(|i| ((lo + i as f64 * step) * 1e9).round() / 1e9)
        .collect()
}

impl EnvelopeGrid {
    /// Gap 0–12 s, speed limit 3–15 m/s, actuation delay 0–0.5 s, with these steps;
    /// two and four lanes.
    pub fn new(gap_step_s: f64, speed_step_mps: f64, delay_step_s: f64) -> EnvelopeGrid {
        EnvelopeGrid {
            gaps_s: axis(0.0, 12.0, gap_step_s),
            speed_limits_mps: axis(3.0, 15.0, speed_step_mps),
            delays_s: axis(0.0, 0.5, delay_step_s),
            lane_counts: vec![2, 4],
        }
    }

    /// SPEC section 5.4's dense grid: gaps every 0.05 s, speeds every 0.5 m/s, delays
    /// every 0.1 s.
    pub fn dense() -> EnvelopeGrid {
        EnvelopeGrid::new(0.05, 0.5, 0.1)
    }

    /// The steps' grid, if each is in its range: the gap's 0.01 to 12 s, the speed's 0.1
    /// to 12 m/s, the delay's 0.01 to 0.5 s.
    pub fn checked(steps: GridSteps) -> Result<EnvelopeGrid, String> {
        let within = |what: &str, value: f64, low: f64, high: f64, unit: &str| {
            if value.is_finite() && (low..=high).contains(&value) {
                Ok(())
            } else {
                Err(format!(
                    "{what} must be in [{low}, {high}] {unit}, got {value}"
                ))
            }
        };
        within("--gap-step", steps.gap_step_s, 0.01, 12.0, "s")?;
        within("--speed-step", steps.speed_step_mps, 0.1, 12.0, "m/s")?;
        within("--delay-step", steps.delay_step_s, 0.01, 0.5, "s")?;
        Ok(EnvelopeGrid::new(
            steps.gap_step_s,
            steps.speed_step_mps,
            steps.delay_step_s,
        ))
    }

    /// Every cell, in a fixed order (road, side, speed, delay, gap).
    pub fn cells(&self) -> Vec<Cell> {
        let mut cells = Vec::new();
        for &lanes in &self.lane_counts {
            let road = road_with(lanes);
            for lane in 0..road.ego_direction_lanes().min(2) {
                for side in [Side::Same, Side::Opposite] {
                    for &speed_limit_mps in &self.speed_limits_mps {
                        for &delay_s in &self.delays_s {
                            for &gap_s in &self.gaps_s {
                                cells.push(Cell {
                                    gap_s,
                                    lanes,
                                    lane,
                                    side,
                                    speed_limit_mps,
                                    delay_s,
                                });
                            }
                        }
                    }
                }
            }
        }
        cells
    }
}

pub(crate) fn road_with(lanes: u8) -> RoadGeometry {
    RoadGeometry {
        lanes,
        ..Profile::Simulation.road()
    }
}

/// The steps of the grid's gap, speed limit and delay axes ([`EnvelopeGrid::new`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GridSteps {
    pub gap_step_s: f64,
    pub speed_step_mps: f64,
    pub delay_step_s: f64,
}

/// One point of the grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Cell {
    /// The gap the pedestrian accepts, s.
    pub gap_s: f64,
    pub lanes: u8,
    /// The ego's lane, 0 (lane A) at the curb; "A" or "B" in JSON, as the study's.
    #[serde(serialize_with = "lane_as_name")]
    pub lane: u8,
    pub side: Side,
    /// The ego's speed limit, and its speed when the pedestrian steps off, m/s.
    pub speed_limit_mps: f64,
    /// Actuation delay of the plant, which the controller is told, s.
    pub delay_s: f64,
}

fn lane_as_name<S: serde::Serializer>(lane: &u8, serializer: S) -> Result<S::Ok, S::Error> {
    serializer.serialize_str(&lane_name(*lane))
}

impl Cell {
    /// The crossing of this cell: the `simulation` table and road with the cell's speed
    /// limit, delay and lane count, under `decision`.
    pub fn trial_config(
        &self,
        decision: DecisionProfile,
        rule: RightOfWayRule,
    ) -> Result<TrialConfig, ParamsError> {
        self.trial_config_told(decision, rule, self.delay_s)
    }

    /// [`Cell::trial_config`] with the controller told a delay of `told_delay_s` (its
    /// `t_delay`), the plant's own staying the cell's.
    pub fn trial_config_told(
        &self,
        decision: DecisionProfile,
        rule: RightOfWayRule,
        told_delay_s: f64,
    ) -> Result<TrialConfig, ParamsError> {
        self.method_config(Method::from(decision), rule, told_delay_s)
    }

    /// The crossing of this cell as `method` runs it (the hybrid with its decision
    /// profile, or the POMDP), told a delay of `told_delay_s`.
    pub fn method_config(
        &self,
        method: Method,
        rule: RightOfWayRule,
        told_delay_s: f64,
    ) -> Result<TrialConfig, ParamsError> {
        let params = ControllerParams {
            decision: method.decision().unwrap_or_default(),
            policy: match method {
                Method::Pomdp => PolicyKind::Pomdp,
                Method::Paper | Method::Guarded => PolicyKind::Hybrid,
            },
            speed_limit_mps: self.speed_limit_mps,
            brake_delay_s: told_delay_s,
            ..Profile::Simulation.params()
        }
        .validate()?;
        let mut config = TrialConfig::new(
            params,
            rule,
            road_with(self.lanes),
            self.lane,
            self.side,
            self.gap_s,
        );
        config.plant_delay_s = self.delay_s;
        Ok(config)
    }
}

/// The instant the pedestrian steps off: the vehicle's distance and speed, and the
/// pedestrian's position and velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
struct StepOff {
    distance_to_stop_m: f64,
    speed_mps: f64,
    lateral_position_m: f64,
    lateral_velocity_mps: f64,
}

/// Cruises the plant with no command (what the controller commands at its speed limit
/// while the pedestrian waits on the curb, where it is not relevant, or is not seen)
/// until the pedestrian has stepped off and `sensor` perceives her: she is perceivable
/// and the frame is not one `seed`'s draws drop. `None` when she
/// waits for the vehicle to pass instead, or the vehicle has cleared the crosswalk
/// before she could be perceived (holding its speed then avoids her).
fn step_off(config: &TrialConfig, sensor: &Sensor, seed: u64) -> Option<StepOff> {
    let mut crossing = Crossing::new(config);
    // The sensor's draws do not depend on the vehicle: this one drops the frames the
    // crossing's own sensor drops. Without latency, its frame is the one just taken.
    let mut sensing = Sensing::new(
        Sensor {
            latency_s: 0.0,
            ..*sensor
        },
        config,
        seed,
    );
    while !crossing.is_over() {
        let seen = crossing.observe();
        let delivered = sensing.perceive(seen).pedestrians.first().is_some();
        if let Some(ped) = seen.pedestrians.first() {
            if ped.lateral_velocity_mps != 0.0 && delivered {
                return Some(StepOff {
                    distance_to_stop_m: seen.distance_to_stop_m,
                    speed_mps: seen.speed_mps,
                    lateral_position_m: ped.lateral_position_m,
                    lateral_velocity_mps: ped.lateral_velocity_mps,
                });
            }
        }
        crossing.apply(0.0, Mode::Driving);
    }
    None
}

/// The front bumper's motion for one escape, in the stopping-point frame, from the
/// step-off instant: speed `v0` for `delay_s`, then `accel_mps2` (to rest, if braking).
#[derive(Debug, Clone, Copy)]
struct EscapeMotion {
    front_x0_m: f64,
    v0_mps: f64,
    delay_s: f64,
    accel_mps2: f64,
}

impl EscapeMotion {
    /// `(x0, v0, delay, a)`, the names of the formulas.
    fn parts(&self) -> (f64, f64, f64, f64) {
        (self.front_x0_m, self.v0_mps, self.delay_s, self.accel_mps2)
    }

    fn front_x_m(&self, t: f64) -> f64 {
        let (x0, v0, delay_s, a) = self.parts();
        if t <= delay_s {
            return x0 + v0 * t;
        }
        let s = t - delay_s;
        let x1 = x0 + v0 * delay_s;
        if a < 0.0 && v0 + a * s <= 0.0 {
            x1 + v0 * v0 / (-2.0 * a)
        } else {
            x1 + v0 * s + 0.5 * a * s * s
        }
    }

    /// When the front first reaches `x`, if it ever does.
    fn time_to_reach_s(&self, x: f64) -> Option<f64> {
        let (x0, v0, delay_s, a) = self.parts();
        if x <= x0 {
            return Some(0.0);
        }
        if v0 <= 0.0 {
            return None;
        }
        let x1 = x0 + v0 * delay_s;
        if x <= x1 {
            return Some((x - x0) / v0);
        }
        let s = x - x1;
        let discriminant = v0 * v0 + 2.0 * a * s;
        if discriminant < 0.0 {
            // Brakes to rest short of `x`.
            return None;
        }
        // The root of `v0 t + a t^2 / 2 = s` in the form that stays exact as a -> 0.
        Some(delay_s + 2.0 * s / (v0 + discriminant.sqrt()))
    }
}

/// The escapes' margins in this cell.
pub fn escape_margins(config: &TrialConfig) -> EscapeMargins {
    escape_margins_seen(config, &Sensor::PERFECT, 0)
}

/// The escapes' margins in this cell when the pedestrian is perceived through `sensor`:
/// each escape starts from the first instant she has stepped off and can be perceived,
/// and acts after the sensor's latency and the actuation delay. Under dropouts that is
/// the first frame the sensor, with `seed`, delivers her in: a controller cannot act on
/// a frame it never got. Noise does not move the instant: she was perceived then,
/// however inexactly.
pub fn escape_margins_seen(config: &TrialConfig, sensor: &Sensor, seed: u64) -> EscapeMargins {
    let Some(start) = step_off(config, sensor, seed) else {
        return EscapeMargins {
            brake_m: f64::INFINITY,
            hold_m: f64::INFINITY,
            throttle_m: f64::INFINITY,
        };
    };
    let params = &config.params;
    let road = &config.road;
    let footprint = Footprint {
        length_m: params.vehicle_length_m,
        width_m: params.vehicle_width_m,
        centre_y_m: road.lane_centre_m(config.ego_lane),
    };
    let walking_line_m = road.walking_line_x_m(params.stop_offset_m);
    let delay_steps = ((config.plant_delay_s + sensor.latency_s) / config.step_s).round();
    let margin = |accel_mps2: f64| {
        let motion = EscapeMotion {
            front_x0_m: -start.distance_to_stop_m,
            v0_mps: start.speed_mps,
            delay_s: delay_steps * config.step_s,
            accel_mps2,
        };
        margin_m(&motion, &footprint, walking_line_m, &start, config)
    };
    EscapeMargins {
        brake_m: margin(-params.max_accel_mps2),
        hold_m: margin(0.0),
        throttle_m: margin(params.full_throttle_accel_mps2),
    }
}

/// 0 on contact (exact), otherwise the closest approach sampled at the simulator's step
/// while the pedestrian is on its way.
fn margin_m(
    motion: &EscapeMotion,
    footprint: &Footprint,
    walking_line_m: f64,
    start: &StepOff,
    config: &TrialConfig,
) -> f64 {
    let y0 = start.lateral_position_m;
    let vy = start.lateral_velocity_mps;
    let half_width = footprint.width_m / 2.0;
    let band = (
        footprint.centre_y_m - half_width,
        footprint.centre_y_m + half_width,
    );
    let (a, b) = ((band.0 - y0) / vy, (band.1 - y0) / vy);
    let (in_band_from_s, in_band_until_s) = (a.min(b).max(0.0), a.max(b));
    let covers_from_s = motion.time_to_reach_s(walking_line_m);
    let covers_until_s = motion
        .time_to_reach_s(walking_line_m + footprint.length_m)
        .unwrap_or(f64::INFINITY);
    if let Some(from) = covers_from_s {
        if in_band_until_s >= 0.0 && from <= in_band_until_s && covers_until_s >= in_band_from_s {
            return 0.0;
        }
    }
    // Until the pedestrian reaches the far sidewalk's waiting point and leaves.
    let finish_m = match config.side {
        Side::Same => config.road.roadway_width_m() + config.curb_wait_m,
        Side::Opposite => -config.curb_wait_m,
    };
    let walking_s = ((finish_m - y0) / vy).max(0.0);
    let steps = (walking_s / config.step_s).ceil() as usize;
    (0..=steps)
        .map(|k| {
            let t = (k as f64 * config.step_s).min(walking_s);
            footprint.distance_to_point_m(motion.front_x_m(t), walking_line_m, y0 + vy * t)
        })
        .fold(f64::INFINITY, f64::min)
}

/// What one profile did in one cell.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProfileRun {
    pub decision: DecisionProfile,
    #[serde(with = "crate::shard::exact_f64")]
    pub min_distance_m: f64,
    pub contact: bool,
    /// Peak |acceleration| of the crossing, m/s^2.
    #[serde(with = "crate::shard::exact_f64")]
    pub peak_accel_mps2: f64,
}

/// One cell: the physics, and each profile's run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CellResult {
    #[serde(flatten)]
    pub cell: Cell,
    pub escapes: EscapeMargins,
    pub avoidable: bool,
    pub runs: Vec<ProfileRun>,
}

impl CellResult {
    pub fn run(&self, decision: DecisionProfile) -> Option<&ProfileRun> {
        self.runs.iter().find(|r| r.decision == decision)
    }
}

/// Decides avoidability and runs every profile of `decisions` in `cell`.
pub fn evaluate_cell(
    cell: &Cell,
    decisions: &[DecisionProfile],
    rule: RightOfWayRule,
) -> Result<CellResult, ParamsError> {
    let outcomes = decisions
        .iter()
        .map(|&decision| Ok((decision, run_trial(&cell.trial_config(decision, rule)?))))
        .collect::<Result<Vec<_>, ParamsError>>()?;
    evaluate(cell, rule, outcomes)
}

/// `cell`'s avoidability, and each profile's run from its outcome.
fn evaluate(
    cell: &Cell,
    rule: RightOfWayRule,
    outcomes: Vec<(DecisionProfile, TrialOutcome)>,
) -> Result<CellResult, ParamsError> {
    let physics_config = cell.trial_config(DecisionProfile::Guarded, rule)?;
    let escapes = escape_margins(&physics_config);
    let runs = outcomes
        .into_iter()
        .map(|(decision, outcome)| ProfileRun {
            decision,
            min_distance_m: outcome.min_distance_m,
            contact: outcome.collision,
            peak_accel_mps2: outcome.peak_accel_mps2,
        })
        .collect();
    Ok(CellResult {
        cell: *cell,
        avoidable: escapes.avoidable(),
        escapes,
        runs,
    })
}

/// Every cell of `cells`, on `threads` threads, in the order given: the results of
/// [`evaluate_cell`] on each. Neighbouring cells that differ only in the gap (the
/// grid's innermost axis) share each profile's approach ([`SharedApproach`]): a third
/// of the dense grid's gaps are past the ego's 8 s start, and their crossings are one.
pub fn run_envelope(
    cells: &[Cell],
    decisions: &[DecisionProfile],
    rule: RightOfWayRule,
    threads: usize,
) -> Result<Vec<CellResult>, ParamsError> {
    let but_gap = |cell: &Cell| Cell {
        gap_s: 0.0,
        ..*cell
    };
    let groups: Vec<&[Cell]> = cells.chunk_by(|a, b| but_gap(a) == but_gap(b)).collect();
    let per_group = crate::parallel::map_indexed(groups.len(), threads, |g| {
        evaluate_gaps(groups[g], decisions, rule)
    });
    let mut results = Vec::with_capacity(cells.len());
    for group in per_group {
        results.extend(group?);
    }
    Ok(results)
}

/// [`evaluate_cell`] on cells that differ only in the gap, from one approach per
/// profile.
fn evaluate_gaps(
    cells: &[Cell],
    decisions: &[DecisionProfile],
    rule: RightOfWayRule,
) -> Result<Vec<CellResult>, ParamsError> {
    let Some(first) = cells.first() else {
        return Ok(Vec::new());
    };
    let approaches = decisions
        .iter()
        .map(|&decision| {
            let config = first.trial_config(decision, rule)?;
            Ok((decision, SharedApproach::new(&config, &HybridLaw)))
        })
        .collect::<Result<Vec<_>, ParamsError>>()?;
    cells
        .iter()
        .map(|cell| {
            let outcomes = approaches
                .iter()
                .map(|(decision, approach)| (*decision, approach.run(cell.gap_s, &HybridLaw)))
                .collect();
            evaluate(cell, rule, outcomes)
        })
        .collect()
}

/// A cell where a profile made contact although an escape existed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AvoidableContact {
    pub decision: Method,
    #[serde(flatten)]
    pub cell: Cell,
    pub best_escape: Escape,
    pub best_escape_margin_m: f64,
}

/// `guarded contact: gap 0.25 s, 4 lanes, lane A, same side, 3.0 m/s, delay 0.50 s
/// (brake would have kept 0.07 m)`, as `envelope` prints it.
impl std::fmt::Display for AvoidableContact {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.cell;
        write!(
            f,
            "{} contact: gap {:.2} s, {} lanes, lane {}, {} side, {:.1} m/s, delay {:.2} s ({} would have kept {:.2} m)",
            self.decision.as_str(),
            c.gap_s,
            c.lanes,
            lane_name(c.lane),
            c.side.as_str(),
            c.speed_limit_mps,
            c.delay_s,
            self.best_escape.as_str(),
            self.best_escape_margin_m
        )
    }
}

/// The envelope's verdict per profile, as `envelope --json` and `summary.json` give it:
/// the counts of cells and contacts, and the cells that break the claim.
#[derive(Debug, Clone, Serialize)]
pub struct EnvelopeSummary {
    pub cells: usize,
    pub avoidable: usize,
    pub contacts_in_avoidable: BTreeMap<&'static str, usize>,
    pub contacts_in_unavoidable: BTreeMap<&'static str, usize>,
    /// The closest each profile came to the pedestrian in an avoidable cell, m.
    pub min_margin_m: BTreeMap<&'static str, f64>,
    /// Up to 20 avoidable cells with a contact, per profile, closest escape first.
    pub avoidable_contacts: Vec<AvoidableContact>,
}

const LISTED_CONTACTS: usize = 20;

pub fn summarise(results: &[CellResult], decisions: &[DecisionProfile]) -> EnvelopeSummary {
    let mut summary = EnvelopeSummary {
        cells: results.len(),
        avoidable: results.iter().filter(|r| r.avoidable).count(),
        contacts_in_avoidable: BTreeMap::new(),
        contacts_in_unavoidable: BTreeMap::new(),
        min_margin_m: BTreeMap::new(),
        avoidable_contacts: Vec::new(),
    };
    for &decision in decisions {
        let name = decision.as_str();
        let runs = results
            .iter()
            .filter_map(|r| r.run(decision).map(|run| (r, run)));
        let (mut in_avoidable, mut in_unavoidable, mut min_margin) = (0, 0, f64::INFINITY);
        let mut listed = Vec::new();
        for (result, run) in runs {
            if result.avoidable {
                min_margin = min_margin.min(run.min_distance_m);
            }
            if !run.contact {
                continue;
            }
            if result.avoidable {
                in_avoidable += 1;
                let (best_escape, best_escape_margin_m) = result.escapes.best();
                listed.push(AvoidableContact {
                    decision: decision.into(),
                    cell: result.cell,
                    best_escape,
                    best_escape_margin_m,
                });
            } else {
                in_unavoidable += 1;
            }
        }
        listed.sort_by(|a, b| b.best_escape_margin_m.total_cmp(&a.best_escape_margin_m));
        listed.truncate(LISTED_CONTACTS);
        summary.avoidable_contacts.extend(listed);
        summary.contacts_in_avoidable.insert(name, in_avoidable);
        summary.contacts_in_unavoidable.insert(name, in_unavoidable);
        summary.min_margin_m.insert(name, min_margin);
    }
    summary
}

/// The policy each method runs a cell's crossing with: the hybrid law is one for every
/// cell, the POMDP's table is solved for each speed limit (some 25 ms each).
pub struct MethodPolicies {
    pomdp: BTreeMap<u64, QmdpPolicy>,
}

impl MethodPolicies {
    /// Solves the POMDP for each speed limit of `cells`, if `methods` has it.
    pub fn for_cells(
        cells: &[Cell],
        methods: &[Method],
        rule: RightOfWayRule,
    ) -> Result<MethodPolicies, StudyError> {
        let mut pomdp = BTreeMap::new();
        if methods.contains(&Method::Pomdp) {
            let rates = PedestrianRates::shipped().map_err(PomdpError::from)?;
            for cell in cells {
                if let std::collections::btree_map::Entry::Vacant(entry) =
                    pomdp.entry(cell.speed_limit_mps.to_bits())
                {
                    let config = cell.method_config(Method::Pomdp, rule, cell.delay_s)?;
                    entry.insert(QmdpPolicy::solve(&config.params, &rates)?);
                }
            }
        }
        Ok(MethodPolicies { pomdp })
    }

    /// The POMDP policy a crossing of `method` runs with, or `None` for the hybrid law.
    /// Every speed limit of the cells these were made for has its table.
    pub fn pomdp_for(&self, method: Method, config: &TrialConfig) -> Option<&QmdpPolicy> {
        match method {
            Method::Paper | Method::Guarded => None,
            Method::Pomdp => self.pomdp.get(&config.params.speed_limit_mps.to_bits()),
        }
    }

    /// One crossing of `config` with `method`, through `sensor` seeded by `seed`.
    pub fn run_sensed(
        &self,
        method: Method,
        config: &TrialConfig,
        sensor: Sensor,
        seed: u64,
    ) -> TrialOutcome {
        match self.pomdp_for(method, config) {
            None => run_trial_sensed(config, sensor, seed, &HybridLaw),
            Some(pomdp) => run_trial_sensed(config, sensor, seed, pomdp),
        }
    }
}

/// One perception condition of the extended envelope (SPEC section 5.7): a sensor, and
/// how many seeds each cell runs with (the worst seed counts).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Condition {
    pub name: String,
    #[serde(flatten)]
    pub sensor: Sensor,
    /// The controller's `t_delay` is the actuation delay plus the sensor's latency (the
    /// whole loop's delay), rather than the actuation delay alone.
    pub latency_told: bool,
    pub seeds: u64,
}

/// Seeds each cell of a random condition runs with.
pub const SEEDS_PER_CELL: u64 = 3;

/// The perception conditions: the perfect sensor, each imperfection alone at each of its
/// levels (latency three ways: the controller told only the actuation delay, told the
/// whole loop's, or given each perception's age), and all of them at their worst
/// together, without and with the age.
pub fn perception_conditions() -> Vec<Condition> {
    let perfect = Sensor::PERFECT;
    let mut sensors = vec![("perfect".to_owned(), perfect)];
    for latency_s in [0.05, 0.10, 0.15] {
        sensors.push((
            format!("latency {:.0} ms", latency_s * 1e3),
            Sensor {
                latency_s,
                ..perfect
            },
        ));
    }
    let mut told = Vec::new();
    for latency_s in [0.05, 0.10, 0.15] {
        let name = format!("latency {:.0} ms, told", latency_s * 1e3);
        told.push(name.clone());
        sensors.push((
            name,
            Sensor {
                latency_s,
                ..perfect
            },
        ));
    }
    for latency_s in [0.05, 0.10, 0.15] {
        sensors.push((
            format!("latency {:.0} ms, age known", latency_s * 1e3),
            Sensor {
                latency_s,
                age_known: true,
                ..perfect
            },
        ));
    }
    for position_sigma_m in [0.15, 0.3] {
        sensors.push((
            format!("position noise {position_sigma_m} m"),
            Sensor {
                position_sigma_m,
                noise_declared: true,
                ..perfect
            },
        ));
    }
    for velocity_sigma_mps in [0.25, 0.5] {
        sensors.push((
            format!("velocity noise {velocity_sigma_mps} m/s"),
            Sensor {
                velocity_sigma_mps,
                noise_declared: true,
                ..perfect
            },
        ));
    }
    for dropout in [0.1, 0.3] {
        sensors.push((
            format!("dropouts {:.0} %", dropout * 100.0),
            Sensor { dropout, ..perfect },
        ));
    }
    for within_m in [1.5, 0.5] {
        sensors.push((
            format!("seen within {within_m} m of the lane"),
            Sensor {
                seen_within_m: Some(within_m),
                ..perfect
            },
        ));
    }
    let worst = Sensor {
        latency_s: 0.15,
        position_sigma_m: 0.3,
        velocity_sigma_mps: 0.5,
        dropout: 0.3,
        seen_within_m: Some(0.5),
        age_known: false,
        noise_declared: true,
    };
    sensors.push(("all at their worst".to_owned(), worst));
    sensors.push((
        "all at their worst, age known".to_owned(),
        Sensor {
            age_known: true,
            ..worst
        },
    ));
    sensors
        .into_iter()
        .map(|(name, sensor)| Condition {
            latency_told: told.contains(&name),
            name,
            seeds: if sensor.is_random() {
                SEEDS_PER_CELL
            } else {
                1
            },
            sensor,
        })
        .collect()
}

/// What one method did over one condition's cells.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConditionRun {
    pub decision: Method,
    pub contacts_in_avoidable: usize,
    pub contacts_in_unavoidable: usize,
    /// The closest it came to the pedestrian in an avoidable cell, over every seed, m.
    pub min_margin_m: f64,
    /// Its average speed over the cells and seeds, m/s.
    pub mean_speed_mps: f64,
    /// Up to 20 avoidable cells with a contact, closest escape first.
    pub avoidable_contacts: Vec<AvoidableContact>,
}

/// One condition's verdict.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConditionSummary {
    #[serde(flatten)]
    pub condition: Condition,
    pub cells: usize,
    pub avoidable: usize,
    pub runs: Vec<ConditionRun>,
    /// Each cell's verdict, for the heat maps.
    #[serde(skip)]
    pub cell_results: Vec<CellResult>,
}

impl Condition {
    /// The condition's name as a file name: `latency-100-ms-told`.
    pub fn slug(&self) -> String {
        crate::output::slug(&self.name)
    }
}

/// The seed of a cell's `k`-th run: fixed by the cell's place in the grid, so a cell
/// draws the same noise whatever else runs.
fn cell_seed(cell_index: usize, k: u64) -> u64 {
    k.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ cell_index as u64
}

/// Every condition over `cells`, each method of `methods` in each, on `threads`.
pub fn run_perception_envelope(
    cells: &[Cell],
    methods: &[Method],
    rule: RightOfWayRule,
    conditions: &[Condition],
    threads: usize,
) -> Result<Vec<ConditionSummary>, StudyError> {
    let verdicts = run_perception_part(cells, 0..cells.len(), methods, rule, conditions, threads)?;
    Ok(conditions
        .iter()
        .zip(&verdicts)
        .map(|(condition, verdicts)| summarise_condition(cells, methods, condition, verdicts))
        .collect())
}

/// Part of [`run_perception_envelope`]: the verdicts of the cells `range` of `cells`
/// under each condition, each cell seeded by its place in the whole grid.
pub fn run_perception_part(
    cells: &[Cell],
    range: Range<usize>,
    methods: &[Method],
    rule: RightOfWayRule,
    conditions: &[Condition],
    threads: usize,
) -> Result<Vec<Vec<CellVerdict>>, StudyError> {
    let part = &cells[range.clone()];
    let policies = MethodPolicies::for_cells(part, methods, rule)?;
    conditions
        .iter()
        .map(|condition| {
            condition_verdicts(
                part,
                range.start,
                methods,
                rule,
                condition,
                &policies,
                threads,
            )
            .map_err(StudyError::from)
        })
        .collect()
}

/// A cell under one condition: whether it was avoidable for every seed, the tightest
/// seed's escapes, and each method's run over the seeds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CellVerdict {
    pub escapes: EscapeMargins,
    pub avoidable: bool,
    /// Per method, in the order they ran.
    pub runs: Vec<SeedsVerdict>,
}

/// One method in one cell over its seeds: a contact in a seed for which the cell was
/// avoidable, a contact in one for which it was not, the closest approach over the
/// avoidable seeds and over all, the mean speed and the peak |acceleration|.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct SeedsVerdict {
    pub contact_in_avoidable: bool,
    pub contact_in_unavoidable: bool,
    #[serde(with = "crate::shard::exact_f64")]
    pub closest_in_avoidable_m: f64,
    #[serde(with = "crate::shard::exact_f64")]
    pub closest_m: f64,
    #[serde(with = "crate::shard::exact_f64")]
    pub mean_speed_mps: f64,
    #[serde(with = "crate::shard::exact_f64")]
    pub peak_accel_mps2: f64,
}

/// Each cell of `cells` under `condition`, the first being the grid's cell
/// `first_index` (its seeds are its place's).
#[allow(clippy::too_many_arguments)]
fn condition_verdicts(
    cells: &[Cell],
    first_index: usize,
    decisions: &[Method],
    rule: RightOfWayRule,
    condition: &Condition,
    policies: &MethodPolicies,
    threads: usize,
) -> Result<Vec<CellVerdict>, ParamsError> {
    crate::parallel::map_indexed(cells.len(), threads, |i| {
        let cell = &cells[i];
        let physics = cell.trial_config(DecisionProfile::Guarded, rule)?;
        let seeds: Vec<u64> = (0..condition.seeds)
            .map(|k| cell_seed(first_index + i, k))
            .collect();
        let escapes: Vec<EscapeMargins> = seeds
            .iter()
            .map(|&seed| escape_margins_seen(&physics, &condition.sensor, seed))
            .collect();
        let runs = decisions
            .iter()
            .map(|&decision| {
                let told_delay_s = if condition.latency_told {
                    cell.delay_s + condition.sensor.latency_s
                } else {
                    cell.delay_s
                };
                let mut config = cell.method_config(decision, rule, told_delay_s)?;
                config.params = condition.sensor.declared_to(config.params)?;
                let mut verdict = SeedsVerdict {
                    contact_in_avoidable: false,
                    contact_in_unavoidable: false,
                    closest_in_avoidable_m: f64::INFINITY,
                    closest_m: f64::INFINITY,
                    mean_speed_mps: 0.0,
                    peak_accel_mps2: 0.0,
                };
                for (&seed, escapes) in seeds.iter().zip(&escapes) {
                    let outcome = policies.run_sensed(decision, &config, condition.sensor, seed);
                    if escapes.avoidable() {
                        verdict.contact_in_avoidable |= outcome.collision;
                        verdict.closest_in_avoidable_m =
                            verdict.closest_in_avoidable_m.min(outcome.min_distance_m);
                    } else {
                        verdict.contact_in_unavoidable |= outcome.collision;
                    }
                    verdict.closest_m = verdict.closest_m.min(outcome.min_distance_m);
                    verdict.mean_speed_mps += outcome.avg_speed_mps / seeds.len() as f64;
                    verdict.peak_accel_mps2 = verdict.peak_accel_mps2.max(outcome.peak_accel_mps2);
                }
                Ok(verdict)
            })
            .collect::<Result<Vec<_>, ParamsError>>()?;
        // The tightest seed's escapes, for the listing.
        let tightest = escapes
            .iter()
            .copied()
            .min_by(|a, b| a.best().1.total_cmp(&b.best().1))
            .unwrap_or(EscapeMargins {
                brake_m: f64::INFINITY,
                hold_m: f64::INFINITY,
                throttle_m: f64::INFINITY,
            });
        let avoidable = escapes.iter().all(EscapeMargins::avoidable);
        Ok::<CellVerdict, ParamsError>(CellVerdict {
            escapes: tightest,
            avoidable,
            runs,
        })
    })
    .into_iter()
    .collect()
}

/// `condition`'s verdict from each cell's (`verdicts[i]` being `cells[i]`'s).
pub fn summarise_condition(
    cells: &[Cell],
    decisions: &[Method],
    condition: &Condition,
    verdicts: &[CellVerdict],
) -> ConditionSummary {
    let runs = decisions
        .iter()
        .enumerate()
        .map(|(d, &decision)| {
            let mut run = ConditionRun {
                decision,
                contacts_in_avoidable: 0,
                contacts_in_unavoidable: 0,
                min_margin_m: f64::INFINITY,
                mean_speed_mps: 0.0,
                avoidable_contacts: Vec::new(),
            };
            for (cell, verdict) in cells.iter().zip(verdicts) {
                let (escapes, seen) = (&verdict.escapes, verdict.runs[d]);
                run.mean_speed_mps += seen.mean_speed_mps / verdicts.len().max(1) as f64;
                run.min_margin_m = run.min_margin_m.min(seen.closest_in_avoidable_m);
                if seen.contact_in_avoidable {
                    run.contacts_in_avoidable += 1;
                    let (best_escape, best_escape_margin_m) = escapes.best();
                    run.avoidable_contacts.push(AvoidableContact {
                        decision,
                        cell: *cell,
                        best_escape,
                        best_escape_margin_m,
                    });
                } else if seen.contact_in_unavoidable {
                    run.contacts_in_unavoidable += 1;
                }
            }
            run.avoidable_contacts
                .sort_by(|a, b| b.best_escape_margin_m.total_cmp(&a.best_escape_margin_m));
            run.avoidable_contacts.truncate(LISTED_CONTACTS);
            run
        })
        .collect();
    // For the heat maps: a contact where the cell was avoidable for the seed that made
    // it is drawn as one where an escape existed.
    let cell_results = cells
        .iter()
        .zip(verdicts)
        .map(|(cell, verdict)| {
            let per_decision = &verdict.runs;
            // The heat maps are the hybrid profiles'.
            let runs = decisions
                .iter()
                .zip(per_decision)
                .filter_map(|(&method, seen)| {
                    Some(ProfileRun {
                        decision: method.decision()?,
                        min_distance_m: seen.closest_m,
                        contact: seen.contact_in_avoidable || seen.contact_in_unavoidable,
                        peak_accel_mps2: seen.peak_accel_mps2,
                    })
                })
                .collect();
            let any_avoidable_contact = per_decision.iter().any(|s| s.contact_in_avoidable);
            CellResult {
                cell: *cell,
                escapes: verdict.escapes,
                avoidable: verdict.avoidable || any_avoidable_contact,
                runs,
            }
        })
        .collect();
    ConditionSummary {
        condition: condition.clone(),
        cells: verdicts.len(),
        avoidable: verdicts.iter().filter(|v| v.avoidable).count(),
        runs,
        cell_results,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(gap_s: f64, lane: u8, side: Side, speed_limit_mps: f64, delay_s: f64) -> Cell {
        Cell {
            gap_s,
            lanes: 4,
            lane,
            side,
            speed_limit_mps,
            delay_s,
        }
    }

    fn margins(cell: &Cell) -> EscapeMargins {
        let config = cell
            .trial_config(DecisionProfile::Guarded, RightOfWayRule::CONSERVATIVE)
            .unwrap();
        escape_margins(&config)
    }

    #[test]
    fn the_grid_has_the_issues_axes() {
        let grid = EnvelopeGrid::dense();
        assert_eq!(grid.gaps_s.len(), 241);
        assert_eq!(grid.gaps_s[3], 0.15);
        assert_eq!(*grid.gaps_s.last().unwrap(), 12.0);
        assert_eq!(grid.speed_limits_mps.len(), 25);
        assert_eq!(grid.delays_s, vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5]);
        // Two lanes: lane A only; four lanes: A and B; both sides each.
        assert_eq!(grid.cells().len(), 241 * 25 * 6 * (2 + 4));
    }

    #[test]
    fn a_far_gap_is_escaped_by_braking() {
        // 6 s at 4.5 m/s: 27 m to the crosswalk, a stop takes about 1.1 m.
        let m = margins(&cell(6.0, 0, Side::Same, 4.5, 0.0));
        assert!(m.brake_m > 20.0, "{m:?}");
        assert!(m.avoidable());
    }

    #[test]
    fn a_pedestrian_who_waits_for_the_vehicle_is_never_met() {
        let m = margins(&cell(9.0, 0, Side::Same, 4.5, 0.0));
        assert_eq!(m.best().1, f64::INFINITY);
    }

    #[test]
    fn holding_speed_at_a_short_gap_meets_the_pedestrian_in_lane_a() {
        // Lane A, same side, 1 s at 4.5 m/s: the front is 0.5 m past the stopping
        // point, covers the walking line from 1.33 s to 2.33 s; the pedestrian is in
        // the footprint's band (0.85..2.65 m) from 1.54 s.
        let m = margins(&cell(1.0, 0, Side::Same, 4.5, 0.0));
        assert_eq!(m.hold_m, 0.0, "{m:?}");
    }

    #[test]
    fn braking_too_late_stops_on_the_path_where_holding_speed_is_long_gone() {
        // 12 m/s, 0.5 s delay, 0.85 s gap: 10.2 m to the crosswalk; 6 m go by before
        // the brake acts and 8 m more to stop, which leaves the car across the walking
        // line. In lane B the pedestrian needs (4.35 + 1) / 1.2 = 4.5 s to reach the
        // band; holding speed, the car's rear leaves the line after 1.35 s, when the
        // pedestrian is 3.75 m short of the band.
        let m = margins(&cell(0.85, 1, Side::Same, 12.0, 0.5));
        assert_eq!(m.brake_m, 0.0, "{m:?}");
        assert!((m.hold_m - 3.75).abs() < 0.1, "{m:?}");
        assert!(m.avoidable());
    }

    #[test]
    fn a_late_perception_starts_each_escape_later() {
        // 2 s at 4.5 m/s, lane A: braking from the step-off stops well short. 150 ms of
        // latency carry the car 0.675 m further before the brake acts.
        let c = cell(2.0, 0, Side::Same, 4.5, 0.0);
        let config = c
            .trial_config(DecisionProfile::Guarded, RightOfWayRule::CONSERVATIVE)
            .unwrap();
        let perfect = escape_margins_seen(&config, &Sensor::PERFECT, 0);
        assert_eq!(perfect, escape_margins(&config));
        let late = escape_margins_seen(
            &config,
            &Sensor {
                latency_s: 0.15,
                ..Sensor::PERFECT
            },
            0,
        );
        assert!(
            (perfect.brake_m - late.brake_m - 0.675).abs() < 0.02,
            "{perfect:?} {late:?}"
        );
        // Noise does not move the instant she was first perceived; a dropped frame does,
        // to the next one delivered, and only for the seeds that drop it.
        let noisy = Sensor {
            position_sigma_m: 0.3,
            velocity_sigma_mps: 0.5,
            ..Sensor::PERFECT
        };
        assert_eq!(escape_margins_seen(&config, &noisy, 5), perfect);
        let dropping = Sensor {
            dropout: 0.3,
            ..Sensor::PERFECT
        };
        let margins: Vec<f64> = (0..40)
            .map(|seed| escape_margins_seen(&config, &dropping, seed).brake_m)
            .collect();
        assert!(margins.iter().all(|m| *m <= perfect.brake_m), "{margins:?}");
        assert!(margins.contains(&perfect.brake_m), "{margins:?}");
        assert!(
            margins.iter().any(|m| *m < perfect.brake_m - 0.04),
            "{margins:?}"
        );
    }

    #[test]
    fn declared_velocity_noise_keeps_the_speed_up_that_clears_her() {
        // SPEC section 5.10's cell of the perception envelope: velocity noise of σ 0.5
        // m/s, lane A of two, 7.5 m/s with a 0.25 s delay, a gap of 0.5 s, California's
        // rule, the cell's second seed. Past the stopping point at full throttle ahead
        // of her, one frame puts her at 1.77 m/s; taken as it came, the law brakes
        // into her. Declared, the filter keeps the speed-up, which passes.
        let grid = EnvelopeGrid::new(0.25, 1.5, 0.25);
        let (i, c) = grid
            .cells()
            .into_iter()
            .enumerate()
            .find(|(_, c)| {
                c.gap_s == 0.5
                    && c.lanes == 2
                    && c.lane == 0
                    && c.side == Side::Same
                    && c.speed_limit_mps == 7.5
                    && c.delay_s == 0.25
            })
            .expect("the cell is on the grid");
        let rule = crosswalk_law::rule_table::RuleTable::shipped()
            .get(crosswalk_law::rule_table::StateCode::parse("CA").unwrap())
            .unwrap()
            .rule;
        let noisy = Sensor {
            velocity_sigma_mps: 0.5,
            ..Sensor::PERFECT
        };
        let config = c.trial_config(DecisionProfile::Guarded, rule).unwrap();
        let seed = cell_seed(i, 1);
        assert!(escape_margins_seen(&config, &noisy, seed).throttle_m > 0.4);
        let as_came = run_trial_sensed(&config, noisy, seed, &HybridLaw);
        assert!(as_came.collision, "{as_came:?}");
        let declared = Sensor {
            noise_declared: true,
            ..noisy
        };
        let filtered_config = TrialConfig {
            params: declared.declared_to(config.params).unwrap(),
            ..config
        };
        for k in 0..SEEDS_PER_CELL {
            let outcome = run_trial_sensed(&filtered_config, declared, cell_seed(i, k), &HybridLaw);
            assert!(!outcome.collision, "seed {k}: {outcome:?}");
        }
    }

    #[test]
    fn a_pedestrian_seen_late_leaves_the_brake_less_room() {
        // Lane A at 12 m/s with a 0.5 s delay, 1.5 s gap: seen from the curb (1 m
        // back), braking stops some 4 m short of her path. Seen only within 0.5 m of
        // the lane, she is perceived 0.42 s later, 5 m further on.
        let c = cell(1.5, 0, Side::Same, 12.0, 0.5);
        let config = c
            .trial_config(DecisionProfile::Guarded, RightOfWayRule::CONSERVATIVE)
            .unwrap();
        let seen_early = escape_margins(&config);
        let hidden = Sensor {
            seen_within_m: Some(0.5),
            ..Sensor::PERFECT
        };
        let seen_late = escape_margins_seen(&config, &hidden, 0);
        assert!(seen_early.brake_m > 3.0, "{seen_early:?}");
        assert!(
            seen_late.brake_m < seen_early.brake_m - 3.0,
            "{seen_early:?} {seen_late:?}"
        );
    }

    #[test]
    fn condition_names_make_file_names() {
        let names: Vec<String> = perception_conditions()
            .iter()
            .map(Condition::slug)
            .collect();
        assert!(
            names.contains(&"latency-100-ms-told".to_owned()),
            "{names:?}"
        );
        assert!(
            names.contains(&"position-noise-0_15-m".to_owned()),
            "{names:?}"
        );
        assert!(names.contains(&"dropouts-30".to_owned()), "{names:?}");
        let mut unique = names.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), names.len());
    }

    #[test]
    fn every_perception_condition_runs_its_cells_with_each_method() {
        let cells: Vec<Cell> = [0.5, 2.0, 5.0]
            .into_iter()
            .map(|gap| cell(gap, 0, Side::Same, 6.0, 0.1))
            .collect();
        let conditions = perception_conditions();
        assert_eq!(conditions[0].sensor, Sensor::PERFECT);
        let methods = [Method::Paper, Method::Guarded, Method::Pomdp];
        let verdicts = run_perception_envelope(
            &cells,
            &methods,
            RightOfWayRule::CONSERVATIVE,
            &conditions,
            2,
        )
        .unwrap();
        assert_eq!(verdicts.len(), conditions.len());
        for verdict in &verdicts {
            assert_eq!(verdict.cells, 3);
            let run_methods: Vec<Method> = verdict.runs.iter().map(|r| r.decision).collect();
            assert_eq!(run_methods, methods);
            // The heat maps are the hybrid profiles'.
            assert!(verdict.cell_results.iter().all(|r| r.runs.len() == 2));
            let random = verdict.condition.sensor.is_random();
            assert_eq!(
                verdict.condition.seeds,
                if random { SEEDS_PER_CELL } else { 1 }
            );
        }
        // The perfect sensor's verdict is the envelope's own.
        let decisions = [DecisionProfile::Paper, DecisionProfile::Guarded];
        let plain = run_envelope(&cells, &decisions, RightOfWayRule::CONSERVATIVE, 1).unwrap();
        let summary = summarise(&plain, &decisions);
        for run in &verdicts[0].runs[..2] {
            let name = run.decision.as_str();
            assert_eq!(
                run.contacts_in_avoidable,
                summary.contacts_in_avoidable[name]
            );
            assert_eq!(run.min_margin_m, summary.min_margin_m[name]);
        }
        // The POMDP slows for her: it is the slowest, and keeps its distance.
        let pomdp = &verdicts[0].runs[2];
        assert_eq!(pomdp.contacts_in_avoidable, 0);
        assert!(pomdp.mean_speed_mps < verdicts[0].runs[1].mean_speed_mps);
        // Seeded: the same run twice is the same verdict.
        let again = run_perception_envelope(
            &cells,
            &methods,
            RightOfWayRule::CONSERVATIVE,
            &conditions,
            1,
        )
        .unwrap();
        assert_eq!(again, verdicts);
    }

    #[test]
    fn the_exact_contact_test_agrees_with_the_simulator() {
        // Run the hold-speed escape in the simulator itself (command 0 throughout):
        // contact there is contact here, for every gap on a coarse line.
        for tenth in 0..80 {
            let gap = f64::from(tenth) * 0.1;
            let c = cell(gap, 0, Side::Same, 6.0, 0.2);
            let config = c
                .trial_config(DecisionProfile::Guarded, RightOfWayRule::CONSERVATIVE)
                .unwrap();
            let mut crossing = Crossing::new(&config);
            while !crossing.is_over() {
                crossing.observe();
                crossing.apply(0.0, Mode::Driving);
            }
            let simulated = crossing.finish();
            let m = escape_margins(&config);
            if simulated.collision {
                assert_eq!(m.hold_m, 0.0, "gap {gap}: simulator met, physics did not");
            }
            if m.hold_m > 0.05 {
                assert!(!simulated.collision, "gap {gap}");
                assert!(
                    (simulated.min_distance_m - m.hold_m).abs() < 0.05,
                    "gap {gap}: {} vs {}",
                    simulated.min_distance_m,
                    m.hold_m
                );
            }
        }
    }
}
