//! One control tick: `step(state, inputs, params, rule) -> (state, command)`.
//!
//! The order inside a tick is fixed: check the clock and the input, predict where the
//! vehicle will be when this tick's command acts, take the transitions of SPEC section 3.2 for
//! the current mode, then compute the new mode's command (SPEC section 3.3).

use super::contract::{clear_distance_m, fallback_at, Fallback};
use super::escape::{clearance_m, driving_keeps_m};
use super::filter::{Noise, PedestrianFilter};
use super::geometry::{PedestrianTrack, RoadGeometry};
use super::history::{CommandHistory, Kinematics};
use super::mode::{Cause, Command, InputField, Mode, Reason};
use super::params::{DecisionProfile, Params};
use super::rule::RightOfWayRule;
use super::scene::Scene;
use super::tracks::{TrackMemory, MAX_PEDESTRIANS};

/// Smallest distance the hard-braking feedforward divides by, m.
const MIN_BRAKING_DISTANCE_M: f64 = 0.01;
/// Largest `|d|` an input may report, m.
pub const MAX_DISTANCE_TO_STOP_M: f64 = 10_000.0;
/// Largest speed an input may report, m/s.
pub const MAX_SPEED_MPS: f64 = 100.0;
/// When braking into the buffer, aim for this fraction of `a_max`.
const BUFFER_BRAKE_FRACTION: f64 = 0.8;
/// When braking into the buffer, stop at least this far before the crosswalk, m.
pub(crate) const BUFFER_EDGE_MARGIN_M: f64 = 0.3;
/// Speed a vehicle doing the speed-up may lose beyond what the command before it takes
/// off during the actuation delay (a measurement's noise), m/s.
const SPEED_UP_SLACK_MPS: f64 = 0.1;
/// Relevant pedestrians a tick gathers without taking the full-size buffer.
const FEW_PEDESTRIANS: usize = 4;

/// What the law reads each tick.
#[derive(Debug, Clone, Copy)]
pub struct Inputs<'a> {
    /// When the perception was taken, ns (any monotonic origin; must not go backwards).
    pub stamp_ns: u64,
    /// `d`: front bumper to the stopping point, positive before it, m.
    pub distance_to_stop_m: f64,
    /// `v`: ego speed, m/s, never negative.
    pub speed_mps: f64,
    /// The ego's lane, 0 at the right curb; must be one of the ego direction's lanes.
    pub ego_lane: u8,
    pub road: RoadGeometry,
    pub pedestrians: &'a [PedestrianTrack],
    /// Set by the service when no fresh perception arrived within its stale timeout.
    pub input_stale: bool,
    /// Set by the service when it refused the message before the law saw its numbers
    /// (undecodable, wrong vehicle, unknown jurisdiction): the law fails safe naming it.
    pub rejected: Option<InputField>,
    /// How old the perception already is when the law gets it, s: the time from the
    /// instant it describes to the tick (SPEC section 5.9). The law predicts the vehicle
    /// forward by it on top of `brake_delay_s`. 0 when the service cannot tell (its
    /// stamps are on a clock the controller does not share); at most
    /// [`MAX_PERCEPTION_AGE_S`].
    pub perception_age_s: f64,
}

/// The oldest perception the law acts on, s: older, it fails safe.
pub const MAX_PERCEPTION_AGE_S: f64 = 0.5;

impl Inputs<'_> {
    /// Names the first field out of range, if any.
    pub fn check(&self) -> Result<(), InputField> {
        if !(self.distance_to_stop_m.is_finite()
            && self.distance_to_stop_m.abs() <= MAX_DISTANCE_TO_STOP_M)
        {
            return Err(InputField::DistanceToStopM);
        }
        if !(self.speed_mps.is_finite() && (0.0..=MAX_SPEED_MPS).contains(&self.speed_mps)) {
            return Err(InputField::SpeedMps);
        }
        self.road.check()?;
        if self.ego_lane >= self.road.ego_direction_lanes() {
            return Err(InputField::EgoLane);
        }
        if self.pedestrians.len() > MAX_PEDESTRIANS {
            return Err(InputField::PedestrianCount);
        }
        if !(self.perception_age_s.is_finite()
            && (0.0..=MAX_PERCEPTION_AGE_S).contains(&self.perception_age_s))
        {
            return Err(InputField::PerceptionAgeS);
        }
        self.pedestrians.iter().try_for_each(PedestrianTrack::check)
    }

    fn kinematics(&self) -> Kinematics {
        Kinematics {
            distance_to_stop_m: self.distance_to_stop_m,
            speed_mps: self.speed_mps,
        }
    }
}

/// Where a stopping manoeuvre aims, captured when it begins (the paper's `d_o, v_o`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Manoeuvre {
    braking_started: bool,
    start_distance_m: f64,
    start_speed_mps: f64,
    /// How far past the stopping point the stop is aimed (the `guarded` profile may use
    /// the buffer before the crosswalk), m.
    target_beyond_stop_m: f64,
    /// The acceleration `SPEED_UP` holds: `a_cmf`, or up to `a_accel_max` where the
    /// `guarded` profile found `a_cmf` would not clear the pedestrian, m/s^2.
    speed_up_accel_mps2: f64,
    /// `guarded`: the pedestrian a speed-up was chosen to pass ahead of, as she was
    /// measured then.
    speed_up_for: Option<ChosenFor>,
}

/// The pedestrian a `guarded` speed-up was chosen for, as measured at the tick that
/// chose it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ChosenFor {
    track: PedestrianTrack,
    stamp_ns: u64,
}

/// The last valid measurement, dead-reckoned while the input is stale or invalid.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Estimate {
    stamp_ns: u64,
    kinematics: Kinematics,
}

/// The parameters' durations in ns, as a tick uses them.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Durations {
    /// The parameters they were converted from.
    brake_delay_s: f64,
    track_hold_s: f64,
    delay_ns: u64,
    /// Spacing that lets the fixed history span at least twice the delay.
    spacing_ns: u64,
    hold_ns: u64,
}

impl Durations {
    fn of(params: &Params) -> Durations {
        Durations {
            brake_delay_s: params.brake_delay_s,
            track_hold_s: params.track_hold_s,
            delay_ns: seconds_to_ns(params.brake_delay_s),
            spacing_ns: seconds_to_ns(params.brake_delay_s.max(0.25)) / 64,
            hold_ns: seconds_to_ns(params.track_hold_s),
        }
    }

    fn are_of(&self, params: &Params) -> bool {
        self.brake_delay_s.to_bits() == params.brake_delay_s.to_bits()
            && self.track_hold_s.to_bits() == params.track_hold_s.to_bits()
    }
}

/// Everything the law remembers between ticks. Fixed size: a tick never allocates.
#[derive(Debug, Clone)]
pub struct ControllerState {
    mode: Mode,
    reason: Reason,
    manoeuvre: Manoeuvre,
    history: CommandHistory,
    tracks: TrackMemory,
    /// The pedestrians' filtered estimates, where the parameters declare their noise.
    filter: PedestrianFilter,
    estimate: Option<Estimate>,
    last_stamp_ns: Option<u64>,
    /// The mode, reason and manoeuvre a faulty tick interrupted, resumed by the next
    /// valid one (SPEC section 8.18): a gap in the input is not a transition.
    interrupted: Option<(Mode, Reason, Manoeuvre)>,
    /// The last parameters' durations: the parameters seldom change between ticks,
    /// and converting three durations every tick is a measurable share of a tick's work.
    /// A cache only: a tick with other parameters converts them afresh, so results do not
    /// depend on it.
    durations: Option<Durations>,
    /// The last tick's perception age, ns: the command's fallback acts that much later
    /// than its stamp says, too.
    age_ns: u64,
}

impl Default for ControllerState {
    fn default() -> Self {
        ControllerState {
            mode: Mode::Driving,
            reason: Reason::new(Cause::NoRelevantPedestrian, RightOfWayRule::CONSERVATIVE),
            manoeuvre: Manoeuvre::default(),
            history: CommandHistory::default(),
            tracks: TrackMemory::default(),
            filter: PedestrianFilter::default(),
            estimate: None,
            last_stamp_ns: None,
            interrupted: None,
            durations: None,
            age_ns: 0,
        }
    }
}

impl ControllerState {
    pub fn new() -> ControllerState {
        ControllerState::default()
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn reason(&self) -> &Reason {
        &self.reason
    }

    /// The fallback of the command the last tick issued, for a command that holds for
    /// `horizon_ns` (SPEC section 5.5): the vehicle's state when the fallback would start
    /// to act (at the expiry plus the brake delay) is predicted from the last estimate
    /// through the commands issued, this one held to the end.
    pub fn fallback(&self, horizon_ns: u64, road: &RoadGeometry, params: &Params) -> Fallback {
        let (Some(estimate), Some(now_ns)) = (self.estimate, self.last_stamp_ns) else {
            return Fallback::NONE;
        };
        let delay_ns = seconds_to_ns(params.brake_delay_s).saturating_add(self.age_ns);
        let onset_ns = now_ns.saturating_add(horizon_ns).saturating_add(delay_ns);
        let onset = self.history.predict(
            estimate.kinematics,
            estimate.stamp_ns,
            onset_ns,
            delay_ns,
            params.max_accel_mps2,
        );
        fallback_at(
            onset,
            self.mode,
            self.manoeuvre.speed_up_accel_mps2,
            self.manoeuvre.target_beyond_stop_m,
            clear_distance_m(road.crosswalk_width_m, params),
            params,
        )
    }

    fn enter(&mut self, mode: Mode, reason: Reason) {
        self.mode = mode;
        self.reason = reason;
        self.manoeuvre = Manoeuvre::default();
    }
}

/// `(seconds * 1e9).round() as u64`, bit for bit, without `f64::round`: on baseline
/// x86-64 that is a library call, and the law converts three durations every tick.
fn seconds_to_ns(seconds: f64) -> u64 {
    let ns = seconds * 1e9;
    // Truncates toward zero, saturating (NaN and negatives give 0).
    let whole = ns as u64;
    // Exact: below 2^53 `whole` and the fraction are representable; above, `ns` is a
    // whole number and the fraction is 0 (or, past u64::MAX, the result saturates).
    if ns - whole as f64 >= 0.5 {
        whole.saturating_add(1)
    } else {
        whole
    }
}

/// Why a tick must fail safe, if it must, checked in SPEC section 5's order: a clock
/// that went back, stale input, input the service refused, a field out of range, an
/// invalid rule. Every policy runs these same checks.
pub fn input_fault(
    last_stamp_ns: Option<u64>,
    inputs: &Inputs<'_>,
    rule: &RightOfWayRule,
) -> Option<Cause> {
    if last_stamp_ns.is_some_and(|last| inputs.stamp_ns < last) {
        Some(Cause::ClockWentBackwards)
    } else if inputs.input_stale {
        Some(Cause::StaleInput)
    } else if let Some(field) = inputs.rejected {
        Some(Cause::InvalidInput(field))
    } else if let Err(field) = inputs.check() {
        Some(Cause::InvalidInput(field))
    } else if rule.validate().is_err() {
        Some(Cause::InvalidInput(InputField::Rule))
    } else {
        None
    }
}

/// The pure law: same state and inputs, same new state and command, bit for bit.
pub fn step(
    state: &ControllerState,
    inputs: &Inputs<'_>,
    params: &Params,
    rule: &RightOfWayRule,
) -> (ControllerState, Command) {
    let mut next = state.clone();
    let command = step_in_place(&mut next, inputs, params, rule);
    (next, command)
}

/// [`step`] updating the state where it lies, for loops that run millions of ticks.
// Inlined into such a loop, the command comes back in registers. Returned through
// memory, the caller's load of its mode would span two byte-sized stores, which cannot
// be forwarded, and wait for the tick's stores to drain.
#[inline]
pub fn step_in_place(
    state: &mut ControllerState,
    inputs: &Inputs<'_>,
    params: &Params,
    rule: &RightOfWayRule,
) -> Command {
    // A perception that is already old when it arrives is as if the actuation delay were
    // that much longer: the whole tick, its prediction, its look-aheads and the
    // distances it decides on, runs with the delay the vehicle really has.
    let noise = Noise {
        position_sigma_m: params.pedestrian_position_sigma_m,
        velocity_sigma_mps: params.pedestrian_velocity_sigma_mps,
    };
    // Only a valid tick's tracks are filtered: one the law fails safe on goes to it as it
    // came, so the fault it finds is the one perception sent.
    if noise.declared() && input_fault(state.last_stamp_ns, inputs, rule).is_none() {
        let mut estimated = [PedestrianTrack {
            id: 0,
            lateral_position_m: 0.0,
            lateral_velocity_mps: 0.0,
        }; MAX_PEDESTRIANS];
        let inputs = filtered(state, inputs, noise, &mut estimated);
        return aged_tick(state, &inputs, params, rule);
    }
    aged_tick(state, inputs, params, rule)
}

/// The inputs with each pedestrian as the filter estimates her (SPEC section 5.10).
fn filtered<'a>(
    state: &mut ControllerState,
    inputs: &Inputs<'_>,
    noise: Noise,
    estimated: &'a mut [PedestrianTrack; MAX_PEDESTRIANS],
) -> Inputs<'a> {
    let count = state
        .filter
        .update(inputs.pedestrians, inputs.stamp_ns, noise, estimated);
    Inputs {
        pedestrians: &estimated[..count],
        ..*inputs
    }
}

#[inline]
fn aged_tick(
    state: &mut ControllerState,
    inputs: &Inputs<'_>,
    params: &Params,
    rule: &RightOfWayRule,
) -> Command {
    let age_s = inputs.perception_age_s;
    if age_s > 0.0 && age_s <= MAX_PERCEPTION_AGE_S {
        state.age_ns = seconds_to_ns(age_s);
        let aged = params.with_brake_delay_s(params.brake_delay_s + age_s);
        return tick(state, inputs, &aged, rule);
    }
    state.age_ns = 0;
    tick(state, inputs, params, rule)
}

#[inline]
fn tick(
    state: &mut ControllerState,
    inputs: &Inputs<'_>,
    params: &Params,
    rule: &RightOfWayRule,
) -> Command {
    let previous_mode = state.mode;
    let now_ns = inputs.stamp_ns;
    let durations = match state.durations {
        Some(durations) if durations.are_of(params) => durations,
        _ => {
            let durations = Durations::of(params);
            state.durations = Some(durations);
            durations
        }
    };
    let Durations {
        delay_ns,
        spacing_ns,
        hold_ns,
        ..
    } = durations;

    let invalid = input_fault(state.last_stamp_ns, inputs, rule);
    if invalid == Some(Cause::ClockWentBackwards) {
        // A clock that jumps back makes the history meaningless: forget it.
        state.history.clear();
        state.tracks.clear();
        state.estimate = None;
    }
    state.last_stamp_ns = Some(now_ns);

    let accel = if let Some(cause) = invalid {
        fail_safe(state, now_ns, delay_ns, params, rule, cause)
    } else {
        let measured = inputs.kinematics();
        state.estimate = Some(Estimate {
            stamp_ns: now_ns,
            kinematics: measured,
        });
        if state.mode == Mode::FailSafe {
            match state.interrupted.take() {
                Some((mode, reason, manoeuvre)) => {
                    state.mode = mode;
                    state.reason = reason;
                    state.manoeuvre = manoeuvre;
                }
                None => state.enter(
                    Mode::Driving,
                    Reason::new(Cause::NoRelevantPedestrian, *rule),
                ),
            }
        }
        let predicted = state.history.predict(
            measured,
            now_ns,
            now_ns + delay_ns,
            delay_ns,
            params.max_accel_mps2,
        );
        let scene = Scene::new(&inputs.road, inputs.ego_lane, rule, params);

        let accel = match relevant_as_seen(inputs, &state.tracks, &scene, hold_ns) {
            Some(relevant) => {
                transition(state, &scene, measured, predicted, relevant, params, rule);
                mode_command(state, measured, predicted, params)
            }
            // A tick usually sees a pedestrian or two: it gathers the relevant ones in
            // a small buffer then, rather than clear room for the most a tick can hold.
            None if inputs.pedestrians.len() + state.tracks.held_bound() <= FEW_PEDESTRIANS => {
                decide::<FEW_PEDESTRIANS>(
                    state, inputs, &scene, measured, predicted, hold_ns, params, rule,
                )
            }
            None => decide::<{ 2 * MAX_PEDESTRIANS }>(
                state, inputs, &scene, measured, predicted, hold_ns, params, rule,
            ),
        };
        state
            .tracks
            .update(inputs.pedestrians, now_ns, hold_ns, |t| {
                scene.is_relevant(t)
            });
        // A vehicle at rest, and predicted to be at rest when the command acts, is never
        // told to reverse. (One predicted to be at rest then may still be told to brake
        // while it rolls: at rest that holds it, and if the prediction is wrong it stops
        // it. One at rest that the commands in flight will set rolling is told to brake:
        // a zero there would hold the speed they give it, SPEC section 8.10.)
        if measured.speed_mps <= 0.0 && predicted.speed_mps <= 0.0 {
            accel.max(0.0)
        } else {
            accel
        }
    };

    let accel = if accel.is_finite() {
        // Never more than the powertrain gives: the prediction assumes it acts as told.
        accel.clamp(-params.max_accel_mps2, params.full_throttle_accel_mps2)
    } else {
        -params.comfort_accel_mps2
    };
    state.history.push(now_ns, accel, spacing_ns);
    Command {
        accel_mps2: accel,
        mode: state.mode,
        previous_mode,
        reason: state.reason,
    }
}

/// The relevant pedestrians, when they are the pedestrians seen as they came, with
/// nothing to copy: every one seen is relevant, or none is, and no relevant one is held.
/// That is most ticks; with the tracks copied into a buffer, the tick would stall on
/// loads that span two stores and cannot be forwarded.
fn relevant_as_seen<'a>(
    inputs: &Inputs<'a>,
    tracks: &TrackMemory,
    scene: &Scene,
    hold_ns: u64,
) -> Option<&'a [PedestrianTrack]> {
    let seen = inputs.pedestrians;
    if tracks
        .held(seen, inputs.stamp_ns, hold_ns)
        .any(|track| scene.is_relevant(&track))
    {
        return None;
    }
    match seen.iter().filter(|track| scene.is_relevant(track)).count() {
        0 => Some(&[]),
        all if all == seen.len() => Some(seen),
        _ => None,
    }
}

/// The transitions and the command of a valid tick, with the relevant pedestrians
/// gathered in a buffer of `N` (at least the pedestrians seen plus those held).
#[allow(clippy::too_many_arguments)]
fn decide<const N: usize>(
    state: &mut ControllerState,
    inputs: &Inputs<'_>,
    scene: &Scene,
    measured: Kinematics,
    predicted: Kinematics,
    hold_ns: u64,
    params: &Params,
    rule: &RightOfWayRule,
) -> f64 {
    let mut relevant = [PedestrianTrack {
        id: 0,
        lateral_position_m: 0.0,
        lateral_velocity_mps: 0.0,
    }; N];
    let mut relevant_count = 0;
    for track in inputs.pedestrians.iter().copied().chain(state.tracks.held(
        inputs.pedestrians,
        inputs.stamp_ns,
        hold_ns,
    )) {
        if scene.is_relevant(&track) {
            relevant[relevant_count] = track;
            relevant_count += 1;
        }
    }
    let relevant = &relevant[..relevant_count];

    transition(state, scene, measured, predicted, relevant, params, rule);
    mode_command(state, measured, predicted, params)
}

/// FAIL_SAFE: brake at `a_cmf`, harder if needed to stop before the stopping point, on
/// the last valid measurement dead-reckoned through the commands issued since.
fn fail_safe(
    state: &mut ControllerState,
    now_ns: u64,
    delay_ns: u64,
    params: &Params,
    rule: &RightOfWayRule,
    cause: Cause,
) -> f64 {
    let estimate = state.estimate.map(|est| Estimate {
        stamp_ns: now_ns,
        kinematics: state.history.predict(
            est.kinematics,
            est.stamp_ns,
            now_ns,
            delay_ns,
            params.max_accel_mps2,
        ),
    });
    state.estimate = estimate;
    if cause == Cause::ClockWentBackwards {
        // Forgotten with the rest of the history.
        state.interrupted = None;
    } else if state.mode != Mode::FailSafe {
        state.interrupted = Some((state.mode, state.reason, state.manoeuvre));
    }
    if state.mode != Mode::FailSafe || state.reason.cause != cause {
        let mut reason = Reason::new(cause, *rule);
        if let Some(est) = estimate {
            reason.distance_to_stop_m = est.kinematics.distance_to_stop_m;
            reason.speed_mps = est.kinematics.speed_mps;
        }
        state.enter(Mode::FailSafe, reason);
    }
    fail_safe_accel(estimate.map(|est| est.kinematics), params)
}

/// The FAIL_SAFE brake (SPEC section 5): `a_cmf`, harder if that is what stops the vehicle
/// before the stopping point. A vehicle whose commands stop arriving applies the same
/// brake on its own, so the controller's and the vehicle's fail-safe agree.
pub fn fail_safe_accel(kinematics: Option<Kinematics>, params: &Params) -> f64 {
    let Some(Kinematics {
        distance_to_stop_m: d,
        speed_mps: v,
    }) = kinematics
    else {
        return -params.comfort_accel_mps2;
    };
    if v <= 0.0 {
        return 0.0;
    }
    let needed = if d > 0.0 { v * v / (2.0 * d) } else { 0.0 };
    -needed.max(params.comfort_accel_mps2)
}

/// The reason record with the numbers of this tick filled in.
fn reason_at(
    cause: Cause,
    rule: &RightOfWayRule,
    measured: Kinematics,
    params: &Params,
    pedestrian: Option<(u64, f64)>,
) -> Reason {
    let mut reason = Reason::new(cause, *rule);
    reason.distance_to_stop_m = measured.distance_to_stop_m;
    reason.speed_mps = measured.speed_mps;
    reason.comfort_stop_distance_m = params.comfort_stop_distance_m(measured.speed_mps);
    reason.max_stop_distance_m = params.max_stop_distance_m(measured.speed_mps);
    if let Some((id, time_advantage_s)) = pedestrian {
        reason.pedestrian_id = Some(id);
        reason.time_advantage_s = time_advantage_s;
    }
    reason
}

/// SPEC section 3.2 for the current mode.
fn transition(
    state: &mut ControllerState,
    scene: &Scene,
    measured: Kinematics,
    predicted: Kinematics,
    relevant: &[PedestrianTrack],
    params: &Params,
    rule: &RightOfWayRule,
) {
    let d = measured.distance_to_stop_m;
    match state.mode {
        Mode::Driving => {
            decide_while_driving(state, scene, measured, predicted, relevant, params, rule)
        }
        Mode::Yielding | Mode::HardBraking => {
            if relevant.is_empty() {
                state.enter(
                    Mode::Driving,
                    reason_at(Cause::PathCleared, rule, measured, params, None),
                );
            }
        }
        Mode::SpeedUp => {
            let left = match params.decision {
                DecisionProfile::Paper => (d < 0.0).then_some(Cause::PassedStoppingPoint),
                DecisionProfile::Guarded => scene
                    .has_cleared_crosswalk(d)
                    .then_some(Cause::ClearedCrosswalk),
            };
            if relevant.is_empty() {
                state.enter(
                    Mode::Driving,
                    reason_at(Cause::PathCleared, rule, measured, params, None),
                );
            } else if let Some(cause) = left {
                state.enter(
                    Mode::Driving,
                    reason_at(cause, rule, measured, params, None),
                );
            } else if params.decision == DecisionProfile::Guarded
                && (speed_up_not_applied(state, measured, params)
                    || speed_up_chosen_on_other_evidence(state, relevant))
            {
                // Its commands were lost or late, and the vehicle braked on a fallback or
                // its own brake; or the pedestrian it passes ahead of is not walking as
                // she was when it chose to (SPEC section 8.20). Speeding up from here
                // is not the escape that was chosen, and may take it into her: decide
                // afresh, as DRIVING would, from where it is.
                state.enter(
                    Mode::Driving,
                    reason_at(Cause::NoRelevantPedestrian, rule, measured, params, None),
                );
                decide_while_driving(state, scene, measured, predicted, relevant, params, rule);
            }
        }
        // Left at the top of the tick on fresh valid input.
        Mode::FailSafe => {}
    }
}

fn decide_while_driving(
    state: &mut ControllerState,
    scene: &Scene,
    measured: Kinematics,
    predicted: Kinematics,
    relevant: &[PedestrianTrack],
    params: &Params,
    rule: &RightOfWayRule,
) {
    let d = measured.distance_to_stop_m;
    let v = measured.speed_mps;
    // The most urgent pedestrian: smallest time advantage.
    let urgent = relevant
        .iter()
        .map(|p| (p.id, scene.time_advantage_s(p, d, v)))
        .min_by(|a, b| a.1.total_cmp(&b.1));
    let Some(urgent) = urgent else {
        state.reason = reason_at(Cause::NoRelevantPedestrian, rule, measured, params, None);
        return;
    };
    if !scene.blocks(urgent.1, params.max_time_advantage_s)
        && (params.decision == DecisionProfile::Paper
            || pass_keeps_clear(scene, predicted, relevant, params))
    {
        state.reason = reason_at(Cause::TimeAdvantage, rule, measured, params, Some(urgent));
        return;
    }
    let d_cmf = params.comfort_stop_distance_m(v);
    let d_max = params.max_stop_distance_m(v);
    if d > 0.0 && d > d_cmf {
        let reason = reason_at(
            Cause::ComfortableStopPossible,
            rule,
            measured,
            params,
            Some(urgent),
        );
        state.enter(Mode::Yielding, reason);
        return;
    }
    if d > 0.0 && d > d_max {
        let reason = reason_at(Cause::HardStopNeeded, rule, measured, params, Some(urgent));
        begin_hard_braking(state, predicted, 0.0, reason);
        return;
    }
    match params.decision {
        DecisionProfile::Paper => {
            if d > 0.0 {
                let reason = reason_at(Cause::CannotStop, rule, measured, params, Some(urgent));
                begin_speed_up(state, params.comfort_accel_mps2, reason, None);
            } else {
                state.reason = reason_at(
                    Cause::PastStoppingPoint,
                    rule,
                    measured,
                    params,
                    Some(urgent),
                );
            }
        }
        DecisionProfile::Guarded => {
            if scene.has_cleared_crosswalk(d) {
                state.reason = reason_at(
                    Cause::PastStoppingPoint,
                    rule,
                    measured,
                    params,
                    Some(urgent),
                );
                return;
            }
            choose_escape(
                state, scene, measured, predicted, relevant, params, rule, urgent,
            );
        }
    }
}

/// `guarded`: a pass on time advantage holds only while `DRIVING`'s own speed control,
/// from where the vehicle now is, keeps `min_clearance_m` from every relevant pedestrian
/// (SPEC section 8.19). The time advantage assumes the vehicle keeps its speed; one
/// whose commands are lost slows on their fallbacks, and the margin `tau_max` no longer
/// covers the crossing.
fn pass_keeps_clear(
    scene: &Scene,
    predicted: Kinematics,
    relevant: &[PedestrianTrack],
    params: &Params,
) -> bool {
    let (lead_s, margin_m) = (params.brake_delay_s, params.min_clearance_m);
    driving_keeps_m(scene, predicted, relevant, lead_s, margin_m, params)
}

/// `guarded`: the vehicle cannot stop at the stopping point. Speed up at `a_cmf` if that
/// keeps `min_clearance_m` from every relevant pedestrian, or else at full throttle
/// (`a_accel_max`) if that does; otherwise brake at up to `a_max`, into the buffer before
/// the crosswalk, if that keeps farther away than either; otherwise speed up at
/// whichever acceleration keeps farther away. Of two speed-ups predicted to pass as
/// close, full throttle: it leaves the walking line sooner, and the look-ahead's samples
/// cannot tell the two apart (SPEC section 8.21).
#[allow(clippy::too_many_arguments)]
fn choose_escape(
    state: &mut ControllerState,
    scene: &Scene,
    measured: Kinematics,
    predicted: Kinematics,
    relevant: &[PedestrianTrack],
    params: &Params,
    rule: &RightOfWayRule,
    urgent: (u64, f64),
) {
    let lead_s = params.brake_delay_s;
    let a_cmf = params.comfort_accel_mps2;
    let a_throttle = params.full_throttle_accel_mps2;
    let comfort = clearance_m(scene, predicted, a_cmf, relevant, lead_s);
    // Full throttle only where the comfortable speed-up falls short: most ticks that
    // get here clear at a_cmf, and each look-ahead is a few hundred steps.
    let throttle = if comfort < params.min_clearance_m && a_throttle > a_cmf {
        clearance_m(scene, predicted, a_throttle, relevant, lead_s)
    } else {
        f64::NEG_INFINITY
    };
    let (speed_up_accel, speed_up) = if throttle >= comfort {
        (a_throttle, throttle)
    } else {
        (a_cmf, comfort)
    };
    let brake = clearance_m(scene, predicted, -params.max_accel_mps2, relevant, lead_s);
    let mut reason = reason_at(Cause::SpeedUpClears, rule, measured, params, Some(urgent));
    let chosen_for = relevant
        .iter()
        .find(|track| track.id == urgent.0)
        .map(|&track| ChosenFor {
            track,
            stamp_ns: state.last_stamp_ns.unwrap_or(0),
        });
    reason.speed_up_clearance_m = speed_up;
    reason.brake_clearance_m = brake;
    if speed_up >= params.min_clearance_m {
        begin_speed_up(state, speed_up_accel, reason, chosen_for);
        return;
    }
    if brake > speed_up {
        let v = predicted.speed_mps;
        let d = predicted.distance_to_stop_m;
        let stop_distance = v * v / (2.0 * params.max_accel_mps2);
        let room_m =
            d + params.stop_offset_m - BUFFER_EDGE_MARGIN_M.min(params.stop_offset_m / 2.0);
        reason.cause = if stop_distance < d + params.stop_offset_m {
            Cause::BrakeIntoBuffer
        } else {
            Cause::LeastBadEscape
        };
        // Aim where 80 % of a_max stops the car, but not past the buffer's edge.
        let gentle_m = v * v / (2.0 * BUFFER_BRAKE_FRACTION * params.max_accel_mps2);
        let target = gentle_m.min(room_m).max(MIN_BRAKING_DISTANCE_M);
        begin_hard_braking(state, predicted, target - d, reason);
        return;
    }
    reason.cause = Cause::LeastBadEscape;
    begin_speed_up(state, speed_up_accel, reason, chosen_for);
}

/// Lateral velocity a pedestrian may change by before a speed-up chosen to pass ahead
/// of her is decided afresh, m/s (SPEC section 8.20).
const SPEED_UP_VELOCITY_CHANGE_MPS: f64 = 0.1;
/// Distance a pedestrian may be from where her walk, as measured when a speed-up was
/// chosen, puts her now before it is decided afresh, m (SPEC section 8.20).
const SPEED_UP_POSITION_CHANGE_M: f64 = 0.1;

/// `guarded`, in `SPEED_UP`: the pedestrian it was chosen for is not where, or not
/// walking as, the measurement it was chosen on says she would be (SPEC section 8.20).
fn speed_up_chosen_on_other_evidence(
    state: &ControllerState,
    relevant: &[PedestrianTrack],
) -> bool {
    let (Some(chosen), Some(now_ns)) = (state.manoeuvre.speed_up_for, state.last_stamp_ns) else {
        return false;
    };
    let expected = chosen
        .track
        .predicted(now_ns.saturating_sub(chosen.stamp_ns) as f64 * 1e-9);
    relevant.iter().any(|track| {
        track.id == expected.id
            && ((track.lateral_velocity_mps - expected.lateral_velocity_mps).abs()
                > SPEED_UP_VELOCITY_CHANGE_MPS
                || (track.lateral_position_m - expected.lateral_position_m).abs()
                    > SPEED_UP_POSITION_CHANGE_M)
    })
}

fn begin_speed_up(
    state: &mut ControllerState,
    accel_mps2: f64,
    mut reason: Reason,
    chosen_for: Option<ChosenFor>,
) {
    reason.speed_up_accel_mps2 = accel_mps2;
    let (entry_distance_m, entry_speed_mps) = (reason.distance_to_stop_m, reason.speed_mps);
    state.enter(Mode::SpeedUp, reason);
    state.manoeuvre.speed_up_accel_mps2 = accel_mps2;
    state.manoeuvre.start_distance_m = entry_distance_m;
    state.manoeuvre.start_speed_mps = entry_speed_mps;
    state.manoeuvre.speed_up_for = chosen_for;
}

/// `guarded`, in `SPEED_UP`: the vehicle is not doing the speed-up (SPEC section 8.17).
/// It came to rest, or is slower than the speed-up would have made it over the distance
/// covered since it began (less what the command before it could take off during the
/// actuation delay), or can now stop before the stopping point.
fn speed_up_not_applied(state: &ControllerState, measured: Kinematics, params: &Params) -> bool {
    let (d, v) = (measured.distance_to_stop_m, measured.speed_mps);
    let m = &state.manoeuvre;
    let slack_mps = params.comfort_accel_mps2 * params.brake_delay_s + SPEED_UP_SLACK_MPS;
    // The speed-up acts once the delay has passed, some `v_0 t_delay` on.
    let accelerated_m =
        (m.start_distance_m - d - m.start_speed_mps * params.brake_delay_s).max(0.0);
    let expected_mps = (m.start_speed_mps * m.start_speed_mps
        + 2.0 * m.speed_up_accel_mps2 * accelerated_m)
        .sqrt();
    v <= 0.0 || v < expected_mps - slack_mps || (d > 0.0 && d > params.max_stop_distance_m(v))
}

/// Once a stopping profile has begun braking it keeps braking, at least at
/// `a_cmf / 2`, until the vehicle is at rest. Near the target the profile's
/// feedforward and feedback both fade, so without this floor the vehicle creeps up on
/// the stopping point; and where the prediction is wrong (the real actuation delay is
/// shorter than `t_delay`) the profile believes the vehicle stopped while it still rolls.
fn keep_braking(accel: f64, measured_speed_mps: f64, a_cmf: f64) -> f64 {
    if measured_speed_mps > 0.0 {
        accel.min(-0.5 * a_cmf)
    } else {
        accel
    }
}

fn begin_hard_braking(
    state: &mut ControllerState,
    predicted: Kinematics,
    beyond_stop_m: f64,
    reason: Reason,
) {
    state.enter(Mode::HardBraking, reason);
    state.manoeuvre = Manoeuvre {
        braking_started: true,
        start_distance_m: (predicted.distance_to_stop_m + beyond_stop_m)
            .max(MIN_BRAKING_DISTANCE_M),
        start_speed_mps: predicted.speed_mps,
        target_beyond_stop_m: beyond_stop_m,
        speed_up_accel_mps2: 0.0,
        speed_up_for: None,
    };
}

/// SPEC section 3.3: the command of the (new) mode.
fn mode_command(
    state: &mut ControllerState,
    measured: Kinematics,
    predicted: Kinematics,
    params: &Params,
) -> f64 {
    let k_s = params.speed_gain_per_s;
    let a_cmf = params.comfort_accel_mps2;
    // DRIVING also acts on the predicted speed: with a brake delay, feedback on the
    // measured speed alone oscillates once `k_s * t_delay` nears pi / 2.
    let driving = params.driving_accel_mps2(predicted.speed_mps);
    let d = predicted.distance_to_stop_m;
    let v = predicted.speed_mps;
    match state.mode {
        Mode::Driving => driving,
        Mode::Yielding => {
            let m = &mut state.manoeuvre;
            if !m.braking_started {
                if d > v * v / (2.0 * a_cmf) {
                    return driving;
                }
                *m = Manoeuvre {
                    braking_started: true,
                    start_distance_m: d,
                    start_speed_mps: v,
                    target_beyond_stop_m: 0.0,
                    speed_up_accel_mps2: 0.0,
                    speed_up_for: None,
                };
            }
            let v_des = (2.0 * a_cmf * (d - m.start_distance_m)
                + m.start_speed_mps * m.start_speed_mps)
                .max(0.0)
                .sqrt();
            keep_braking(-a_cmf - k_s * (v - v_des), measured.speed_mps, a_cmf)
        }
        Mode::HardBraking => {
            let m = &state.manoeuvre;
            let d_target = d + m.target_beyond_stop_m;
            let v_des = m.start_speed_mps * (d_target.max(0.0) / m.start_distance_m).sqrt();
            let profile = -v * v / (2.0 * d_target.max(MIN_BRAKING_DISTANCE_M)) - k_s * (v - v_des);
            keep_braking(profile, measured.speed_mps, a_cmf)
        }
        Mode::SpeedUp => state.manoeuvre.speed_up_accel_mps2,
        // Computed by `fail_safe`; not reached with valid input.
        Mode::FailSafe => -a_cmf,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::ControllerParams;

    #[test]
    fn durations_follow_the_parameters_of_each_tick() {
        let rule = RightOfWayRule::CONSERVATIVE;
        let mut state = ControllerState::new();
        let inputs = Inputs {
            stamp_ns: 0,
            distance_to_stop_m: 20.0,
            speed_mps: 4.5,
            ego_lane: 0,
            road: RoadGeometry::FOUR_LANES,
            pedestrians: &[],
            input_stale: false,
            rejected: None,
            perception_age_s: 0.0,
        };
        for (stamp_ns, table) in [
            (0, ControllerParams::SIMULATION),
            (10_000_000, ControllerParams::EXPERIMENTAL),
            (20_000_000, ControllerParams::EXPERIMENTAL),
            (30_000_000, ControllerParams::SIMULATION),
        ] {
            let params = table.validate().unwrap_or_else(|e| panic!("{e}"));
            step_in_place(&mut state, &Inputs { stamp_ns, ..inputs }, &params, &rule);
            assert_eq!(state.durations, Some(Durations::of(&params)));
        }
        let experimental = Durations::of(&ControllerParams::EXPERIMENTAL.validate().unwrap());
        assert_eq!(experimental.delay_ns, 500_000_000);
        assert_eq!(experimental.spacing_ns, 7_812_500);
        assert_eq!(experimental.hold_ns, 1_000_000_000);
    }

    #[test]
    fn relevant_pedestrians_are_the_ones_seen_only_when_nothing_needs_sorting_out() {
        let params = ControllerParams::SIMULATION
            .validate()
            .unwrap_or_else(|e| panic!("{e}"));
        let rule = RightOfWayRule::CONSERVATIVE;
        let scene = Scene::new(&RoadGeometry::FOUR_LANES, 0, &rule, &params);
        let walker = |id, y| PedestrianTrack {
            id,
            lateral_position_m: y,
            lateral_velocity_mps: 1.2,
        };
        let standing = |id| PedestrianTrack {
            id,
            lateral_position_m: -1.0,
            lateral_velocity_mps: 0.0,
        };
        let hold_ns = 1_000_000_000;
        let inputs = |stamp_ns, pedestrians| Inputs {
            stamp_ns,
            distance_to_stop_m: 20.0,
            speed_mps: 4.5,
            ego_lane: 0,
            road: RoadGeometry::FOUR_LANES,
            pedestrians,
            input_stale: false,
            rejected: None,
            perception_age_s: 0.0,
        };
        let mut tracks = TrackMemory::default();
        let both = [walker(1, 2.0), walker(2, 5.0)];
        assert_eq!(
            relevant_as_seen(&inputs(0, &both), &tracks, &scene, hold_ns),
            Some(&both[..])
        );
        let none = [standing(3)];
        assert_eq!(
            relevant_as_seen(&inputs(0, &none), &tracks, &scene, hold_ns),
            Some(&[][..])
        );
        let mixed = [walker(1, 2.0), standing(3)];
        assert_eq!(
            relevant_as_seen(&inputs(0, &mixed), &tracks, &scene, hold_ns),
            None
        );
        // Walker 2 vanishes while relevant: it is held, so the ones seen are not all.
        tracks.update(&both, 0, hold_ns, |t| scene.is_relevant(t));
        let one = [walker(1, 2.1)];
        assert_eq!(
            relevant_as_seen(&inputs(100_000_000, &one), &tracks, &scene, hold_ns),
            None
        );
    }

    #[test]
    fn seconds_to_ns_rounds_exactly_like_f64_round() {
        let reference = |seconds: f64| (seconds * 1e9).round() as u64;
        let mut cases = vec![
            0.0,
            -0.0,
            -1.0,
            0.5e-9,
            1.5e-9,
            2.5e-9,
            // The largest f64 below 0.5e-9: rounds down, where 0.5e-9 rounds up.
            f64::from_bits(0.5e-9_f64.to_bits() - 1),
            0.01,
            0.25 / 64.0,
            0.5,
            1.0,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MAX,
            9.007_199_254_740_993e6,
            1.844_674_407_370_955e10,
        ];
        // A cheap deterministic spread over many magnitudes, and every step stamp of a
        // two-minute crossing at 100 Hz.
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for _ in 0..100_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            cases.push(f64::from_bits(x) % 1e11);
            cases.push((x % 1_000_000) as f64 * 1e-9 + (x % 97) as f64 * 0.5e-9);
        }
        cases.extend((0..12_000).map(|k| k as f64 * 0.01));
        for seconds in cases {
            assert_eq!(seconds_to_ns(seconds), reference(seconds), "{seconds:e}");
        }
    }
}
