//! One crossing, closed loop: the law, the plant and the pedestrian, stepped at 100 Hz,
//! with every per-crossing metric of SPEC section 4.

use serde::{Deserialize, Serialize};

use crosswalk_law::policy::{HybridLaw, Policy};
use crosswalk_law::{
    Command, Footprint, Inputs, Mode, Params, PedestrianTrack, RightOfWayRule, RoadGeometry, Scene,
};

use crate::pedestrian::{Behaviour, Pedestrian, Phase};
use crate::plant::PointMassPlant;
use crate::scenario::Side;

const NS_PER_S: f64 = 1e9;
/// Below this the vehicle counts as at rest, m/s.
const AT_REST_MPS: f64 = 1e-6;

/// `(seconds * 1e9).round() as u64`, bit for bit, with integer arithmetic: `f64::round`
/// is a library call on baseline x86-64, and this runs at every step (the law has the
/// same conversion).
fn seconds_to_ns(seconds: f64) -> u64 {
    let ns = seconds * NS_PER_S;
    let whole = ns as u64;
    // Exact below 2^53; above, `ns` is whole and the fraction 0 (or the cast saturates).
    if ns - whole as f64 >= 0.5 {
        whole.saturating_add(1)
    } else {
        whole
    }
}

/// Everything that defines one crossing.
#[derive(Debug, Clone, Copy)]
pub struct TrialConfig {
    pub params: Params,
    pub rule: RightOfWayRule,
    pub road: RoadGeometry,
    pub ego_lane: u8,
    pub side: Side,
    /// `g`: the gap the pedestrian accepts, s.
    pub accepted_gap_s: f64,
    /// `G0`: the ego's gap to the crosswalk at the start, s.
    pub available_gap_s: f64,
    /// Actuation delay of the plant, s.
    pub plant_delay_s: f64,
    pub pedestrian_speed_mps: f64,
    /// What she does once on the road: the paper's pedestrian walks across.
    pub behaviour: Behaviour,
    /// A second pedestrian, from the other side, who steps off this long after the
    /// first (SPEC section 5.8) and walks across; `None` for the paper's one.
    pub second_pedestrian_after_s: Option<f64>,
    /// `s0`: how far back from its curb the pedestrian waits, m.
    pub curb_wait_m: f64,
    pub step_s: f64,
    /// A crossing still unfinished after this long is cut off, s.
    pub max_duration_s: f64,
}

impl TrialConfig {
    /// The paper's set-up for this parameter table, road and case.
    pub fn new(
        params: Params,
        rule: RightOfWayRule,
        road: RoadGeometry,
        ego_lane: u8,
        side: Side,
        accepted_gap_s: f64,
    ) -> TrialConfig {
        TrialConfig {
            params,
            rule,
            road,
            ego_lane,
            side,
            accepted_gap_s,
            available_gap_s: 8.0,
            plant_delay_s: params.brake_delay_s,
            pedestrian_speed_mps: 1.2,
            behaviour: Behaviour::Walk,
            second_pedestrian_after_s: None,
            curb_wait_m: 1.0,
            step_s: 0.01,
            max_duration_s: 120.0,
        }
    }
}

/// One sample of a crossing, for figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TraceSample {
    pub time_s: f64,
    pub distance_to_stop_m: f64,
    pub speed_mps: f64,
    pub commanded_accel_mps2: f64,
    pub actual_accel_mps2: f64,
    pub mode: Mode,
    pub pedestrian_lateral_position_m: f64,
}

/// What one crossing did (SPEC section 4's per-crossing metrics).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialOutcome {
    pub accepted_gap_s: f64,
    /// Modes entered, in order, starting with `driving`.
    pub modes: Vec<Mode>,
    /// Smallest distance between the pedestrian and the ego footprint, m.
    pub min_distance_m: f64,
    /// Mean ego speed from the start until its rear clears the crosswalk, m/s.
    pub avg_speed_mps: f64,
    /// Largest `|actual acceleration|`, m/s^2.
    pub peak_accel_mps2: f64,
    /// Largest actual deceleration (positive number), m/s^2.
    pub peak_decel_mps2: f64,
    /// The speed the ego started at, m/s.
    #[serde(default)]
    pub start_speed_mps: f64,
    /// The lowest speed from the start until the crossing ended, m/s.
    #[serde(default)]
    pub min_speed_mps: f64,
    pub collision: bool,
    /// Times the footprint entered the crosswalk while a pedestrian was in the zone (and,
    /// under a `yield` rule, without time advantage over it), outside `speed_up`.
    pub legality_violations: u32,
    /// The same, while in `speed_up` (stopping was judged impossible).
    pub legality_violations_speed_up: u32,
    /// `d` when the vehicle first came to rest, if it did, m.
    pub stop_distance_m: Option<f64>,
    /// The vehicle's rear cleared the crosswalk before `max_duration_s`.
    pub cleared: bool,
    pub duration_s: f64,
}

/// What the vehicle perceives at one step: what it sends its controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub stamp_ns: u64,
    pub distance_to_stop_m: f64,
    pub speed_mps: f64,
    pub ego_lane: u8,
    pub road: RoadGeometry,
    /// The pedestrians in view.
    pub pedestrians: Tracks,
    /// How old the perception is as the controller gets it, when it can tell (SPEC
    /// section 5.9), s; 0 for the simulator's own, fresh perception.
    pub perception_age_s: f64,
}

impl Observation {
    /// The law's input for this observation: fresh, valid as far as the simulator knows.
    pub fn inputs(&self) -> Inputs<'_> {
        Inputs {
            stamp_ns: self.stamp_ns,
            distance_to_stop_m: self.distance_to_stop_m,
            speed_mps: self.speed_mps,
            ego_lane: self.ego_lane,
            road: self.road,
            pedestrians: self.pedestrians.as_slice(),
            input_stale: false,
            rejected: None,
            perception_age_s: self.perception_age_s,
        }
    }
}

/// The pedestrians an observation shows, each while visible: the crossing's own, then
/// the second one of a crossing that has one. A fixed array, so that an observation
/// stays `Copy` and the law's input borrows them as a slice.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracks {
    tracks: [PedestrianTrack; 2],
    len: usize,
}

impl Tracks {
    pub const NONE: Tracks = Tracks {
        tracks: [PedestrianTrack {
            id: 0,
            lateral_position_m: 0.0,
            lateral_velocity_mps: 0.0,
        }; 2],
        len: 0,
    };

    /// Adds a track; a third is not kept (no crossing has one).
    pub fn push(&mut self, track: PedestrianTrack) {
        if self.len < self.tracks.len() {
            self.tracks[self.len] = track;
            self.len += 1;
        }
    }

    pub fn as_slice(&self) -> &[PedestrianTrack] {
        &self.tracks[..self.len]
    }

    /// The crossing's own pedestrian, while visible and perceived.
    pub fn first(&self) -> Option<PedestrianTrack> {
        self.as_slice().first().copied()
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The tracks `f` keeps, as it changes them; `f` also gets each track's place.
    pub fn filter_map(
        &self,
        mut f: impl FnMut(usize, PedestrianTrack) -> Option<PedestrianTrack>,
    ) -> Tracks {
        let mut kept = Tracks::NONE;
        for (i, &track) in self.as_slice().iter().enumerate() {
            if let Some(track) = f(i, track) {
                kept.push(track);
            }
        }
        kept
    }
}

/// One crossing in progress, stepped by whoever drives the controller: [`run_trial`]
/// answers each step with the law in-process, a bus driver with a controller service.
///
/// Each step is `observe` (the pedestrian decides, the vehicle perceives), then `apply`
/// (the controller's answer acts: metrics at this instant, then plant and pedestrian
/// move). The split is where the controller's answer enters the loop, so a crossing
/// driven by `step_in_place` in-process and one driven by a controller on the bus give
/// the same outcome, bit for bit, for the same commands.
#[derive(Debug, Clone)]
pub struct Crossing {
    config: TrialConfig,
    plant: PointMassPlant,
    pedestrian: Pedestrian,
    /// The second pedestrian of a crossing that has one, and the step she steps off at
    /// (once the first has).
    second: Option<(Pedestrian, Option<u64>)>,
    /// The pedestrian the footprint touched first, once it has.
    contact_with: Option<u64>,
    scene: Scene,
    footprint: Footprint,
    start_distance_m: f64,
    /// From the start until the rear clears the crosswalk, m.
    travel_to_clear_m: f64,
    /// Steps allowed by `max_duration_s`.
    steps: u64,
    /// The step being observed or about to be.
    step: u64,
    /// Its time, `step * step_s`, s.
    time_s: f64,
    /// This step's pedestrian has decided: `observe` ran and `apply` answers it. (The
    /// observation itself is rebuilt from the state, which only `apply` changes, rather
    /// than kept: copying it in and out of the struct would stall every step on store
    /// forwarding.)
    observed: bool,
    /// The footprint overlapped the crosswalk illegally at the previous step.
    was_violating: bool,
    over: bool,
    outcome: TrialOutcome,
}

impl Crossing {
    pub fn new(config: &TrialConfig) -> Crossing {
        let params = &config.params;
        let road = config.road;
        let dt = config.step_s;
        let v0 = params.speed_limit_mps;
        let start_distance_m = config.available_gap_s * v0 - params.stop_offset_m;
        let plant = PointMassPlant::new(
            start_distance_m,
            v0,
            config.plant_delay_s,
            dt,
            params.max_accel_mps2,
            params.full_throttle_accel_mps2,
        );
        let pedestrian = Pedestrian::new(
            1,
            config.side,
            road.roadway_width_m(),
            config.curb_wait_m,
            config.pedestrian_speed_mps,
        )
        .with_behaviour(config.behaviour);
        let second = config.second_pedestrian_after_s.map(|_| {
            let other_side = match config.side {
                Side::Same => Side::Opposite,
                Side::Opposite => Side::Same,
            };
            let second = Pedestrian::new(
                2,
                other_side,
                road.roadway_width_m(),
                config.curb_wait_m,
                config.pedestrian_speed_mps,
            );
            (second, None)
        });
        let scene = Scene::new(&road, config.ego_lane, &config.rule, params);
        let footprint = Footprint {
            length_m: params.vehicle_length_m,
            width_m: params.vehicle_width_m,
            centre_y_m: road.lane_centre_m(config.ego_lane),
        };
        let travel_to_clear_m = start_distance_m
            + params.stop_offset_m
            + road.crosswalk_width_m
            + params.vehicle_length_m;
        let steps = (config.max_duration_s / dt).ceil() as u64;
        Crossing {
            config: *config,
            plant,
            pedestrian,
            second,
            contact_with: None,
            scene,
            footprint,
            start_distance_m,
            travel_to_clear_m,
            steps,
            step: 0,
            time_s: 0.0,
            observed: false,
            was_violating: false,
            over: steps == 0,
            outcome: TrialOutcome {
                accepted_gap_s: config.accepted_gap_s,
                modes: vec![Mode::Driving],
                min_distance_m: f64::INFINITY,
                avg_speed_mps: 0.0,
                peak_accel_mps2: 0.0,
                peak_decel_mps2: 0.0,
                start_speed_mps: v0,
                min_speed_mps: v0,
                collision: false,
                legality_violations: 0,
                legality_violations_speed_up: 0,
                stop_distance_m: None,
                cleared: false,
                duration_s: 0.0,
            },
        }
    }

    /// Lets the pedestrian decide for this step and returns what the controller sees.
    /// Call once per step, before `apply`. Calling it twice without `apply` returns the
    /// same observation.
    pub fn observe(&mut self) -> Observation {
        if !self.observed {
            self.let_the_pedestrian_decide();
            self.observed = true;
        }
        let mut pedestrians = Tracks::NONE;
        if self.pedestrian.phase != Phase::Gone {
            pedestrians.push(track_of(&self.pedestrian));
        }
        if let Some((second, _)) = &self.second {
            if second.phase != Phase::Gone {
                pedestrians.push(track_of(second));
            }
        }
        Observation {
            stamp_ns: seconds_to_ns(self.time_s),
            distance_to_stop_m: self.plant.distance_to_stop_m,
            speed_mps: self.plant.speed_mps,
            ego_lane: self.config.ego_lane,
            road: self.config.road,
            pedestrians,
            perception_age_s: 0.0,
        }
    }

    /// Applies the controller's answer to the last observation and advances one step.
    /// Returns false once the crossing is over (rear cleared, or `max_duration_s`
    /// reached).
    pub fn apply(&mut self, accel_mps2: f64, mode: Mode) -> bool {
        self.advance(accel_mps2, mode, None)
    }

    /// Same as [`Crossing::apply`], also pushing the [`TraceSample`] for the step.
    pub fn apply_traced(
        &mut self,
        accel_mps2: f64,
        mode: Mode,
        trace: &mut Vec<TraceSample>,
    ) -> bool {
        self.advance(accel_mps2, mode, Some(trace))
    }

    pub fn is_over(&self) -> bool {
        self.over
    }

    pub fn config(&self) -> &TrialConfig {
        &self.config
    }

    /// The pedestrian has left the curb: she walks, or has crossed.
    pub fn pedestrian_has_stepped_off(&self) -> bool {
        self.pedestrian.phase != Phase::Waiting
    }

    /// How many times the pedestrians' motion has changed so far, both together (see
    /// [`Pedestrian::changes`]).
    pub fn pedestrian_changes(&self) -> u32 {
        self.pedestrian.changes() + self.second.map_or(0, |(second, _)| second.changes())
    }

    /// How many times the motion of pedestrian `id` has changed so far.
    pub fn changes_of(&self, id: u64) -> u32 {
        let second = self.second.map(|(second, _)| second);
        [Some(self.pedestrian), second]
            .into_iter()
            .flatten()
            .find(|p| p.id == id)
            .map_or(0, |p| p.changes())
    }

    /// The ids of the crossing's pedestrians: 1, and 2 for a crossing with a second.
    pub fn pedestrian_ids(&self) -> impl Iterator<Item = u64> {
        std::iter::once(self.pedestrian.id).chain(self.second.map(|(second, _)| second.id))
    }

    /// The pedestrian the footprint touched first, once it has.
    pub fn first_contact_with(&self) -> Option<u64> {
        self.contact_with
    }

    /// Every pedestrian has crossed.
    fn all_gone(&self) -> bool {
        self.pedestrian.phase == Phase::Gone
            && self
                .second
                .is_none_or(|(second, _)| second.phase == Phase::Gone)
    }

    /// The closest a pedestrian comes to the footprint from this step on, m (0 on
    /// contact), if the vehicle is commanded `accel_mps2` at every step until every
    /// pedestrian has crossed or the crossing ends. What is already in the plant's delay line acts
    /// first, as it would; the steps before this one do not count.
    pub fn closest_under_constant_command_m(&self, accel_mps2: f64) -> f64 {
        let mut replay = self.clone();
        replay.outcome.min_distance_m = f64::INFINITY;
        replay.outcome.collision = false;
        while !replay.over && !replay.all_gone() {
            replay.observe();
            replay.advance(accel_mps2, Mode::Driving, None);
        }
        if replay.outcome.collision {
            0.0
        } else {
            replay.outcome.min_distance_m
        }
    }

    /// The metrics so far (`avg_speed_mps` is filled in by [`Crossing::finish`]).
    pub fn outcome(&self) -> &TrialOutcome {
        &self.outcome
    }

    /// The final metrics, with the average speed.
    pub fn finish(self) -> TrialOutcome {
        let mut outcome = self.outcome;
        let travelled = self.start_distance_m - self.plant.distance_to_stop_m;
        outcome.avg_speed_mps = if outcome.cleared {
            self.travel_to_clear_m / outcome.duration_s
        } else {
            travelled / outcome.duration_s
        };
        outcome
    }

    /// The pedestrian steps off the instant the ego's gap to the crosswalk falls to its
    /// accepted gap; one who wants more than it will get waits for the ego to pass.
    /// An ego at rest before the crosswalk offers an unbounded gap, and the pedestrian
    /// takes it: without that, a policy that stops before its pedestrian has moved
    /// (the POMDP does) and a pedestrian waiting for the gap to fall would wait for
    /// each other for ever. The hybrid law never stops for nobody, so none of its
    /// crossings meets this case.
    fn let_the_pedestrian_decide(&mut self) {
        if let Some((second, steps_off_at)) = &mut self.second {
            if steps_off_at.is_some_and(|at| self.step >= at) {
                second.start_walking();
            }
        }
        if self.pedestrian.phase != Phase::Waiting {
            return;
        }
        let d = self.plant.distance_to_stop_m;
        let v = self.plant.speed_mps;
        let cleared = self.scene.has_cleared_crosswalk(d);
        let waits_at_rest = v <= 0.0 && d + self.config.params.stop_offset_m > 0.0;
        if takes_gap(&self.config, self.offered_gap_s()) || cleared || waits_at_rest {
            self.pedestrian.start_walking();
            if let Some((second, steps_off_at)) = &mut self.second {
                let after_s = self.config.second_pedestrian_after_s.unwrap_or(0.0);
                let at = self.step + (after_s / self.config.step_s).round() as u64;
                *steps_off_at = Some(at);
                if at == self.step {
                    second.start_walking();
                }
            }
        }
    }

    /// The ego's gap to the crosswalk as a waiting pedestrian judges it now, s.
    fn offered_gap_s(&self) -> f64 {
        let v = self.plant.speed_mps;
        if v > 0.0 {
            (self.plant.distance_to_stop_m + self.config.params.stop_offset_m) / v
        } else {
            f64::INFINITY
        }
    }

    fn track(&self) -> PedestrianTrack {
        track_of(&self.pedestrian)
    }

    fn advance(
        &mut self,
        accel_mps2: f64,
        mode: Mode,
        trace: Option<&mut Vec<TraceSample>>,
    ) -> bool {
        if self.over {
            return false;
        }
        if !self.observed {
            self.let_the_pedestrian_decide();
        }
        self.observed = false;
        let params = &self.config.params;
        let scene = &self.scene;
        let dt = self.config.step_s;
        let time_s = self.time_s;
        let d = self.plant.distance_to_stop_m;
        let v = self.plant.speed_mps;
        let track = self.track();
        let visible = self.pedestrian.phase != Phase::Gone;
        let outcome = &mut self.outcome;

        if mode != *outcome.modes.last().unwrap_or(&Mode::Driving) {
            outcome.modes.push(mode);
        }

        // Metrics at this instant, before the plant moves.
        let front_x = -d;
        // Only a distance below the smallest so far changes either metric (a contact,
        // distance 0, is below any positive one).
        let closer = if visible {
            self.footprint.distance_to_point_below_m(
                front_x,
                scene.walking_line_m,
                track.lateral_position_m,
                outcome.min_distance_m,
            )
        } else {
            None
        };
        if let Some(gap) = closer {
            outcome.min_distance_m = gap;
            if gap <= 0.0 {
                if !outcome.collision {
                    self.contact_with = Some(track.id);
                }
                outcome.collision = true;
            }
        }
        // Under a `yield` rule a pass ahead of a pedestrian with time advantage to spare
        // is what the law allows; under `stop`, any pedestrian in the zone counts.
        let blocked_by = |track: &PedestrianTrack| {
            scene.in_zone(track)
                && self.footprint.overlaps_strip(
                    front_x,
                    scene.crosswalk_start_m,
                    scene.crosswalk_width_m,
                )
                && scene.blocks(
                    scene.time_advantage_s(track, d, v),
                    params.max_time_advantage_s,
                )
        };
        let mut violating = visible && blocked_by(&track);
        if let Some((second, _)) = &self.second {
            if second.phase != Phase::Gone {
                let track = track_of(second);
                if let Some(gap) = self.footprint.distance_to_point_below_m(
                    front_x,
                    scene.walking_line_m,
                    track.lateral_position_m,
                    outcome.min_distance_m,
                ) {
                    outcome.min_distance_m = gap;
                    if gap <= 0.0 && !outcome.collision {
                        self.contact_with = Some(track.id);
                        outcome.collision = true;
                    }
                }
                violating |= blocked_by(&track);
            }
        }
        if violating && !self.was_violating {
            if mode == Mode::SpeedUp {
                outcome.legality_violations_speed_up += 1;
            } else {
                outcome.legality_violations += 1;
            }
        }
        self.was_violating = violating;

        let actual = self.plant.advance(accel_mps2, dt);
        outcome.peak_accel_mps2 = outcome.peak_accel_mps2.max(actual.abs());
        outcome.peak_decel_mps2 = outcome.peak_decel_mps2.max(-actual);
        if let Some(trace) = trace {
            trace.push(TraceSample {
                time_s,
                distance_to_stop_m: d,
                speed_mps: v,
                commanded_accel_mps2: accel_mps2,
                actual_accel_mps2: actual,
                mode,
                pedestrian_lateral_position_m: track.lateral_position_m,
            });
        }
        outcome.min_speed_mps = outcome.min_speed_mps.min(self.plant.speed_mps);
        if outcome.stop_distance_m.is_none() && self.plant.speed_mps <= AT_REST_MPS {
            outcome.stop_distance_m = Some(self.plant.distance_to_stop_m);
        }
        self.pedestrian.advance(dt);
        if let Some((second, _)) = &mut self.second {
            second.advance(dt);
        }

        outcome.duration_s = time_s + dt;
        self.step += 1;
        self.time_s = self.step as f64 * dt;
        if scene.has_cleared_crosswalk(self.plant.distance_to_stop_m) {
            outcome.cleared = true;
            self.over = true;
        } else if self.step >= self.steps {
            self.over = true;
        }
        !self.over
    }
}

fn track_of(pedestrian: &Pedestrian) -> PedestrianTrack {
    PedestrianTrack {
        id: pedestrian.id,
        lateral_position_m: pedestrian.lateral_position_m,
        lateral_velocity_mps: pedestrian.lateral_velocity_mps(),
    }
}

/// Runs one crossing with the hybrid law.
pub fn run_trial(config: &TrialConfig) -> TrialOutcome {
    run(config, &HybridLaw, None)
}

/// Runs one crossing with `policy`.
pub fn run_trial_with(config: &TrialConfig, policy: &impl Policy) -> TrialOutcome {
    run(config, policy, None)
}

/// Runs one crossing with the hybrid law and records every step.
pub fn run_trial_traced(config: &TrialConfig) -> (TrialOutcome, Vec<TraceSample>) {
    run_trial_traced_with(config, &HybridLaw)
}

/// Runs one crossing with `policy` and records every step.
pub fn run_trial_traced_with(
    config: &TrialConfig,
    policy: &impl Policy,
) -> (TrialOutcome, Vec<TraceSample>) {
    let mut trace = Vec::new();
    let outcome = run(config, policy, Some(&mut trace));
    (outcome, trace)
}

/// Whether a waiting pedestrian steps off into `offered_gap_s` (one who wants more than
/// the ego's starting gap waits for it to pass instead).
fn takes_gap(config: &TrialConfig, offered_gap_s: f64) -> bool {
    config.accepted_gap_s < config.available_gap_s && offered_gap_s <= config.accepted_gap_s
}

/// The crossing with the policy answering in-process.
fn run<P: Policy>(
    config: &TrialConfig,
    policy: &P,
    trace: Option<&mut Vec<TraceSample>>,
) -> TrialOutcome {
    drive(Crossing::new(config), P::Memory::default(), policy, trace)
}

/// Steps between the states a [`SharedApproach`] keeps: a crossing started from one
/// replays fewer than this many steps of the approach itself.
const KEPT_EVERY_STEPS: u64 = 16;

/// The part of a case's crossings that does not depend on the accepted gap, run once.
///
/// Until its pedestrian steps off, nothing in a crossing reads the gap the pedestrian
/// accepts: the ego approaches a pedestrian waiting at the curb, and the policy sees
/// the same inputs whatever the gap. For the paper's draw (mean 4 s of an 8 s start)
/// that is about a quarter of a crossing's steps. This runs the approach once, with a
/// pedestrian that takes no gap, keeps its state every [`KEPT_EVERY_STEPS`] steps,
/// and starts each crossing from the last state before its own pedestrian would have
/// stepped off. The outcome is [`run_trial_with`]'s, bit for bit.
///
/// Nor does anything read the gap once she has stepped off: two crossings of a case
/// whose pedestrians step off at the same step ([`SharedApproach::step_off`]) are the
/// same crossing but for the gap their outcomes record.
#[derive(Debug, Clone)]
pub struct SharedApproach<M> {
    /// The crossing and the policy's memory before observing step
    /// `i * KEPT_EVERY_STEPS`, up to the first step its pedestrian no longer waits (from
    /// there every crossing of the case is the same one).
    kept: Vec<(Crossing, M)>,
    /// The smallest gap offered at each step of the approach and every step before it,
    /// s: never rises from one step to the next.
    lowest_gap_through_s: Vec<f64>,
}

impl<M: Clone + Default> SharedApproach<M> {
    /// Runs the approach of `config`'s case (its accepted gap is ignored).
    pub fn new<P: Policy<Memory = M>>(config: &TrialConfig, policy: &P) -> SharedApproach<M> {
        let takes_none = TrialConfig {
            accepted_gap_s: config.available_gap_s,
            ..*config
        };
        let mut crossing = Crossing::new(&takes_none);
        let mut memory = M::default();
        let mut kept = Vec::new();
        let mut lowest_gap_through_s = Vec::new();
        let mut lowest_gap_s = f64::INFINITY;
        loop {
            if crossing.step % KEPT_EVERY_STEPS == 0 {
                kept.push((crossing.clone(), memory.clone()));
            }
            // Once its pedestrian walks (at the ego's pass, or when the ego waits at
            // rest), every crossing of the case that got this far walks too.
            if crossing.is_over() || crossing.pedestrian.phase != Phase::Waiting {
                break;
            }
            lowest_gap_s = lowest_gap_s.min(crossing.offered_gap_s());
            lowest_gap_through_s.push(lowest_gap_s);
            let command = answer(&mut crossing, &mut memory, policy);
            crossing.apply(command.accel_mps2, command.mode);
        }
        SharedApproach {
            kept,
            lowest_gap_through_s,
        }
    }

    /// The step at which the pedestrian who accepts `accepted_gap_s` steps off: the
    /// first the ego offers her that gap at, or, for one the approach never offers it
    /// to, the approach's own end (every such crossing is the approach run on).
    pub fn step_off(&self, accepted_gap_s: f64) -> usize {
        let config = self.config(accepted_gap_s);
        self.lowest_gap_through_s
            .partition_point(|&lowest| !takes_gap(&config, lowest))
    }

    /// The crossing of this case whose pedestrian accepts `accepted_gap_s`, with
    /// `policy` (the one the approach ran with).
    pub fn run<P: Policy<Memory = M>>(&self, accepted_gap_s: f64, policy: &P) -> TrialOutcome {
        // A kept state is this crossing's own while its pedestrian still waits: up to
        // the step she steps off at. The first always is (nothing came before it), and
        // the approach kept one at or before its end.
        let kept_before = self.step_off(accepted_gap_s) / KEPT_EVERY_STEPS as usize;
        let (crossing, memory) = &self.kept[kept_before];
        let mut crossing = crossing.clone();
        crossing.config = self.config(accepted_gap_s);
        crossing.outcome.accepted_gap_s = accepted_gap_s;
        drive(crossing, memory.clone(), policy, None)
    }

    fn config(&self, accepted_gap_s: f64) -> TrialConfig {
        TrialConfig {
            accepted_gap_s,
            ..self.kept[0].0.config
        }
    }
}

/// `policy`'s command for this step's observation of `crossing`.
fn answer<P: Policy>(crossing: &mut Crossing, memory: &mut P::Memory, policy: &P) -> Command {
    let observation = crossing.observe();
    let config = &crossing.config;
    policy.step(memory, &observation.inputs(), &config.params, &config.rule)
}

/// Runs `crossing` to its end with `policy` answering from `state`.
fn drive<P: Policy>(
    mut crossing: Crossing,
    mut state: P::Memory,
    policy: &P,
    mut trace: Option<&mut Vec<TraceSample>>,
) -> TrialOutcome {
    while !crossing.is_over() {
        let command = answer(&mut crossing, &mut state, policy);
        match trace.as_deref_mut() {
            Some(trace) => crossing.apply_traced(command.accel_mps2, command.mode, trace),
            None => crossing.apply(command.accel_mps2, command.mode),
        };
    }
    crossing.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Profile;
    use crosswalk_law::policy::HybridLaw;
    use crosswalk_law::{step_in_place, ControllerParams, ControllerState, DecisionProfile};

    fn config(profile: Profile, decision: DecisionProfile, side: Side, gap_s: f64) -> TrialConfig {
        let params = ControllerParams {
            decision,
            ..profile.params()
        }
        .validate()
        .unwrap_or_else(|e| panic!("{e}"));
        TrialConfig::new(
            params,
            RightOfWayRule::CONSERVATIVE,
            profile.road(),
            0,
            side,
            gap_s,
        )
    }

    /// Drives a crossing by hand the way a bus driver would, answering with the law.
    fn drive_by_hand(config: &TrialConfig) -> (TrialOutcome, Vec<TraceSample>) {
        let mut crossing = Crossing::new(config);
        let mut state = ControllerState::new();
        let mut trace = Vec::new();
        loop {
            let observation = crossing.observe();
            let inputs = Inputs {
                stamp_ns: observation.stamp_ns,
                distance_to_stop_m: observation.distance_to_stop_m,
                speed_mps: observation.speed_mps,
                ego_lane: observation.ego_lane,
                road: observation.road,
                pedestrians: observation.pedestrians.as_slice(),
                input_stale: false,
                rejected: None,
                perception_age_s: 0.0,
            };
            let command = step_in_place(&mut state, &inputs, &config.params, &config.rule);
            if !crossing.apply_traced(command.accel_mps2, command.mode, &mut trace) {
                break;
            }
        }
        assert!(crossing.is_over());
        (crossing.finish(), trace)
    }

    /// A car that stops for nobody, well before the crosswalk, offers an unbounded
    /// gap: the pedestrian waiting for its 3 s gap takes it rather than wait for ever.
    #[test]
    fn a_pedestrian_takes_the_gap_a_car_at_rest_offers() {
        let config = config(
            Profile::Simulation,
            DecisionProfile::Guarded,
            Side::Same,
            3.0,
        );
        let mut crossing = Crossing::new(&config);
        let mut rest_steps = 0;
        let mut walked = false;
        for _ in 0..2_000 {
            let seen = crossing.observe();
            if seen.speed_mps <= 0.0 {
                rest_steps += 1;
            }
            if seen
                .pedestrians
                .first()
                .is_some_and(|p| p.lateral_velocity_mps != 0.0)
            {
                walked = true;
                assert!(rest_steps > 0, "it waits for its gap while the car rolls");
                assert!(seen.distance_to_stop_m > 0.0);
                break;
            }
            // Full braking from the start: at rest some 25 m before the stopping point,
            // the gap never falls to 3 s.
            if !crossing.apply(-config.params.max_accel_mps2, Mode::Yielding) {
                break;
            }
        }
        assert!(
            walked,
            "the pedestrian still waits after {rest_steps} steps at rest"
        );
        assert_eq!(
            rest_steps, 1,
            "it steps off on the first step the car is at rest"
        );
    }

    #[test]
    fn a_second_pedestrian_steps_off_from_the_other_side_when_she_is_due_and_is_met_too() {
        let mut config = config(
            Profile::Simulation,
            DecisionProfile::Guarded,
            Side::Same,
            3.0,
        );
        config.second_pedestrian_after_s = Some(1.5);
        let mut crossing = Crossing::new(&config);
        let (mut first_off, mut second_off) = (None, None);
        let mut step = 0;
        while !crossing.is_over() {
            let seen = crossing.observe();
            let tracks = seen.pedestrians.as_slice();
            // Both are in view from the start: the second waits on the far curb.
            if step == 0 {
                assert_eq!(tracks.len(), 2, "{tracks:?}");
                assert_eq!(
                    tracks[1].lateral_position_m,
                    config.road.roadway_width_m() + 1.0
                );
            }
            for track in tracks {
                let moving = track.lateral_velocity_mps != 0.0;
                match track.id {
                    1 if moving => first_off = first_off.or(Some(step)),
                    2 if moving => {
                        assert!(track.lateral_velocity_mps < 0.0, "toward the ego's curb");
                        second_off = second_off.or(Some(step));
                    }
                    _ => {}
                }
            }
            // At rest before the crosswalk until both have crossed.
            crossing.apply(-9.0, Mode::Yielding);
            step += 1;
        }
        let (first, second) = (first_off.expect("first walks"), second_off.expect("second"));
        assert_eq!(second - first, 150, "1.5 s after the first");
        assert_eq!(crossing.pedestrian_changes(), 2);
        assert_eq!((crossing.changes_of(1), crossing.changes_of(2)), (1, 1));

        // Holding the limit at a gap only the second's timing meets: contact with her.
        let mut config = config_for_the_second();
        config.second_pedestrian_after_s = Some(0.0);
        let mut crossing = Crossing::new(&config);
        while !crossing.is_over() {
            crossing.observe();
            crossing.apply(0.0, Mode::Driving);
        }
        assert_eq!(crossing.first_contact_with(), Some(2));
        assert!(crossing.finish().collision);
        // Alone, the first is passed behind.
        config.second_pedestrian_after_s = None;
        let mut alone = Crossing::new(&config);
        while !alone.is_over() {
            alone.observe();
            alone.apply(0.0, Mode::Driving);
        }
        assert!(!alone.finish().collision);
    }

    /// Lane A of two lanes at 6 m/s, a gap of 4.6 s: the first pedestrian, from the
    /// ego's curb, has crossed lane A (1.5 to 3.0 s after stepping off) when the car
    /// reaches the walking line; a second stepping off with her from the far curb, 8 m
    /// away at 1.2 m/s, reaches lane A's band 4.5 s after.
    fn config_for_the_second() -> TrialConfig {
        let params = ControllerParams {
            speed_limit_mps: 6.0,
            ..Profile::Simulation.params()
        }
        .validate()
        .unwrap();
        let road = RoadGeometry {
            lanes: 2,
            ..Profile::Simulation.road()
        };
        TrialConfig::new(
            params,
            RightOfWayRule::CONSERVATIVE,
            road,
            0,
            Side::Same,
            4.6,
        )
    }

    #[test]
    fn observe_is_idempotent_until_apply() {
        // Gap 3 s: the pedestrian steps off during the crossing, so some observations
        // change the pedestrian's phase.
        let mut crossing = Crossing::new(&config(
            Profile::Simulation,
            DecisionProfile::Guarded,
            Side::Same,
            3.0,
        ));
        let mut stepped_off = false;
        for _ in 0..2000 {
            let first = crossing.observe();
            let again = crossing.observe();
            assert_eq!(first, again);
            if first
                .pedestrians
                .first()
                .is_some_and(|p| p.lateral_velocity_mps > 0.0)
            {
                stepped_off = true;
            }
            if !crossing.apply(0.0, Mode::Driving) {
                break;
            }
            let next = crossing.observe();
            assert!(next.stamp_ns > first.stamp_ns, "apply advanced the step");
        }
        assert!(stepped_off, "the pedestrian walked");
        assert!(crossing.is_over());
        assert!(!crossing.apply(0.0, Mode::Driving), "over stays over");
    }

    #[test]
    fn driving_by_hand_gives_run_trials_outcome() {
        for (profile, decision, side, gap_s) in [
            (
                Profile::Simulation,
                DecisionProfile::Guarded,
                Side::Same,
                1.5,
            ),
            (Profile::Simulation, DecisionProfile::Paper, Side::Same, 1.5),
            (
                Profile::Simulation,
                DecisionProfile::Guarded,
                Side::Opposite,
                3.0,
            ),
            (
                Profile::Experimental,
                DecisionProfile::Paper,
                Side::Same,
                2.5,
            ),
            (
                Profile::Experimental,
                DecisionProfile::Guarded,
                Side::Same,
                4.0,
            ),
            (
                Profile::Experimental,
                DecisionProfile::Guarded,
                Side::Opposite,
                9.0,
            ),
        ] {
            let config = config(profile, decision, side, gap_s);
            let (by_hand, hand_trace) = drive_by_hand(&config);
            let (traced, trace) = run_trial_traced(&config);
            assert_eq!(
                by_hand,
                run_trial(&config),
                "{profile:?} {decision:?} {gap_s}"
            );
            assert_eq!(by_hand, traced);
            assert_eq!(hand_trace, trace);
            assert!(by_hand.cleared);
        }
    }

    /// The gap the ego offers at each step of `base`'s approach, its pedestrian taking
    /// none, s.
    fn offered_gaps(base: &TrialConfig) -> Vec<f64> {
        let (_, approach_trace) = run_trial_traced(&TrialConfig {
            accepted_gap_s: base.available_gap_s,
            ..*base
        });
        approach_trace
            .iter()
            .map(|s| (s.distance_to_stop_m + base.params.stop_offset_m) / s.speed_mps)
            .collect()
    }

    /// A crossing started from its case's shared approach ends exactly as the same
    /// crossing run from the start: for gaps the approach offers to the bit (taken on
    /// the step they are offered, either side of a kept state), gaps between, gaps
    /// below any it offers and gaps no pedestrian takes.
    #[test]
    fn a_crossing_from_the_shared_approach_is_the_crossing_run_alone() {
        for (profile, decision, side, lane) in [
            (Profile::Simulation, DecisionProfile::Guarded, Side::Same, 0),
            (
                Profile::Simulation,
                DecisionProfile::Paper,
                Side::Opposite,
                1,
            ),
            (
                Profile::Experimental,
                DecisionProfile::Guarded,
                Side::Opposite,
                0,
            ),
            (Profile::Experimental, DecisionProfile::Paper, Side::Same, 0),
        ] {
            let base = TrialConfig {
                ego_lane: lane,
                ..config(profile, decision, side, 0.1)
            };
            let approach = SharedApproach::new(&base, &HybridLaw);
            let offered = offered_gaps(&base);
            let kept_edges = [15, 16, 17, 31, 32, 33, 160, 161, 400, 401];
            let gaps = kept_edges
                .iter()
                .filter_map(|&k| offered.get(k).copied())
                .chain([0.1, 0.55, 1.5, 2.25, 4.0, 6.1, 7.99, 8.0, 9.5, 40.0]);
            for gap_s in gaps {
                let alone = run_trial(&TrialConfig {
                    accepted_gap_s: gap_s,
                    ..base
                });
                assert_eq!(
                    approach.run(gap_s, &HybridLaw),
                    alone,
                    "{profile:?} {decision:?} {side:?} lane {lane}, gap {gap_s}"
                );
            }
        }
    }

    /// Pedestrians who step off at the same step give the same crossing but for the gap
    /// it records; one step earlier is another crossing.
    #[test]
    fn gaps_that_step_off_at_the_same_step_make_the_same_crossing() {
        for (decision, side, lane) in [
            (DecisionProfile::Paper, Side::Same, 0),
            (DecisionProfile::Guarded, Side::Opposite, 1),
        ] {
            let base = TrialConfig {
                ego_lane: lane,
                ..config(Profile::Simulation, decision, side, 0.1)
            };
            let approach = SharedApproach::new(&base, &HybridLaw);
            let offered = offered_gaps(&base);
            for k in [2, 16, 17, 250, 400, 555] {
                // Offered at step k exactly, and half way up to the gap of step k - 1:
                // both are first offered at step k.
                let at = offered[k];
                let between = (offered[k] + offered[k - 1]) / 2.0;
                assert_eq!(approach.step_off(at), k);
                assert_eq!(approach.step_off(between), k);
                assert_eq!(approach.step_off(offered[k - 1]), k - 1);
                let alone = run_trial(&TrialConfig {
                    accepted_gap_s: between,
                    ..base
                });
                let shared = TrialOutcome {
                    accepted_gap_s: between,
                    ..approach.run(at, &HybridLaw)
                };
                assert_eq!(shared, alone, "{decision:?} {side:?}, step {k}");
                let earlier = approach.run(offered[k - 1], &HybridLaw);
                assert_ne!(
                    earlier.duration_s, alone.duration_s,
                    "{decision:?} {side:?}, step {k}"
                );
            }
            // No gap the approach offers: every such crossing is the approach run on.
            let end = approach.step_off(base.available_gap_s);
            assert_eq!(approach.step_off(40.0), end);
        }
    }

    #[test]
    fn outcome_so_far_matches_the_final_one_but_for_the_average_speed() {
        let config = config(
            Profile::Simulation,
            DecisionProfile::Guarded,
            Side::Same,
            4.0,
        );
        let mut crossing = Crossing::new(&config);
        let mut state = ControllerState::new();
        while !crossing.is_over() {
            let observation = crossing.observe();
            let command = step_in_place(
                &mut state,
                &observation.inputs(),
                &config.params,
                &config.rule,
            );
            crossing.apply(command.accel_mps2, command.mode);
        }
        let so_far = crossing.outcome().clone();
        let last_duration = so_far.duration_s;
        let outcome = crossing.finish();
        assert_eq!(so_far.avg_speed_mps, 0.0);
        assert_eq!(
            TrialOutcome {
                avg_speed_mps: 0.0,
                ..outcome.clone()
            },
            so_far
        );
        assert_eq!(outcome.duration_s, last_duration);
        assert!(outcome.avg_speed_mps > 0.0);
    }

    #[test]
    fn a_crossing_is_cut_off_at_max_duration() {
        let mut config = config(
            Profile::Simulation,
            DecisionProfile::Guarded,
            Side::Same,
            4.0,
        );
        config.max_duration_s = 0.5;
        let mut crossing = Crossing::new(&config);
        let mut applied = 0;
        while !crossing.is_over() {
            crossing.observe();
            crossing.apply(0.0, Mode::Driving);
            applied += 1;
        }
        assert_eq!(applied, 50);
        let outcome = crossing.finish();
        assert!(!outcome.cleared);
        assert!((outcome.duration_s - 0.5).abs() < 1e-12);
    }
}
