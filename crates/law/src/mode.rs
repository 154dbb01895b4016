//! Modes, the command the law issues, and the reason it gives for its mode.

use serde::{Deserialize, Serialize};

use super::rule::RightOfWayRule;

/// The hybrid controller's discrete mode (SPEC section 3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Keep the speed limit.
    #[default]
    Driving,
    /// Stop at the stopping point at `a_cmf`.
    Yielding,
    /// Stop at the stopping point harder than `a_cmf`.
    HardBraking,
    /// Cannot stop in time: leave the crosswalk quickly.
    SpeedUp,
    /// Input is stale or invalid: brake.
    FailSafe,
}

impl Mode {
    pub const ALL: [Mode; 5] = [
        Mode::Driving,
        Mode::Yielding,
        Mode::HardBraking,
        Mode::SpeedUp,
        Mode::FailSafe,
    ];

    /// The name used on the wire, in JSON and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Driving => "driving",
            Mode::Yielding => "yielding",
            Mode::HardBraking => "hard_braking",
            Mode::SpeedUp => "speed_up",
            Mode::FailSafe => "fail_safe",
        }
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Which input field failed validation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputField {
    /// The message could not be decoded.
    Payload,
    /// The message names another vehicle than its key.
    VehicleId,
    /// The jurisdiction is not a known state code.
    StateCode,
    DistanceToStopM,
    SpeedMps,
    EgoLane,
    RoadLanes,
    RoadLaneWidthM,
    RoadCrosswalkWidthM,
    PedestrianCount,
    PedestrianLateralPositionM,
    PedestrianLateralVelocityMps,
    PerceptionAgeS,
    Rule,
}

impl InputField {
    /// The field's name as it appears on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            InputField::Payload => "payload",
            InputField::VehicleId => "vehicle_id",
            InputField::StateCode => "state_code",
            InputField::DistanceToStopM => "distance_to_stop_m",
            InputField::SpeedMps => "speed_mps",
            InputField::EgoLane => "lane",
            InputField::RoadLanes => "road.lanes",
            InputField::RoadLaneWidthM => "road.lane_width_m",
            InputField::RoadCrosswalkWidthM => "road.crosswalk_width_m",
            InputField::PedestrianCount => "pedestrians",
            InputField::PedestrianLateralPositionM => "pedestrians.lateral_position_m",
            InputField::PedestrianLateralVelocityMps => "pedestrians.lateral_velocity_mps",
            InputField::PerceptionAgeS => "perception_age_s",
            InputField::Rule => "rule",
        }
    }
}

/// Why the controller is in its mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(tag = "kind", content = "field", rename_all = "snake_case")]
pub enum Cause {
    /// Driving: no pedestrian is relevant.
    #[default]
    NoRelevantPedestrian,
    /// Driving: a pedestrian is relevant, but the rule is `yield` and its time advantage
    /// exceeds `tau_max`.
    TimeAdvantage,
    /// Driving: a pedestrian blocks, but the vehicle is already past the stopping point
    /// (the `paper` profile does not reconsider then).
    PastStoppingPoint,
    /// Yielding: `d > d_cmf`, a comfortable stop is possible.
    ComfortableStopPossible,
    /// Hard braking: `d_max < d <= d_cmf`.
    HardStopNeeded,
    /// Speed up (`paper`): `d <= d_max`, the vehicle cannot stop at the stopping point.
    CannotStop,
    /// Speed up (`guarded`): speeding up, at `a_cmf` or else at full throttle, keeps the
    /// footprint clear of the pedestrian.
    SpeedUpClears,
    /// Hard braking (`guarded`): braking at `a_max` into the buffer before the crosswalk
    /// keeps the footprint clear where speeding up would not.
    BrakeIntoBuffer,
    /// No escape keeps `min_clearance_m`; this one keeps the largest distance.
    LeastBadEscape,
    /// Back to driving: no relevant pedestrian remains.
    PathCleared,
    /// Back to driving from speed up (`paper`): `d < 0`.
    PassedStoppingPoint,
    /// Back to driving from speed up (`guarded`): the footprint has left the crosswalk.
    ClearedCrosswalk,
    /// Fail-safe: no fresh perception within the stale timeout.
    StaleInput,
    /// Fail-safe: a field of the input failed validation.
    InvalidInput(InputField),
    /// Fail-safe: the input's stamp went backwards; the controller's memory was reset.
    ClockWentBackwards,
    /// The POMDP policy: the action maximising the belief-weighted `Q` (SPEC section 6).
    QmdpAction,
}

impl Cause {
    pub fn as_str(self) -> &'static str {
        match self {
            Cause::NoRelevantPedestrian => "no_relevant_pedestrian",
            Cause::TimeAdvantage => "time_advantage",
            Cause::PastStoppingPoint => "past_stopping_point",
            Cause::ComfortableStopPossible => "comfortable_stop_possible",
            Cause::HardStopNeeded => "hard_stop_needed",
            Cause::CannotStop => "cannot_stop",
            Cause::SpeedUpClears => "speed_up_clears",
            Cause::BrakeIntoBuffer => "brake_into_buffer",
            Cause::LeastBadEscape => "least_bad_escape",
            Cause::PathCleared => "path_cleared",
            Cause::PassedStoppingPoint => "passed_stopping_point",
            Cause::ClearedCrosswalk => "cleared_crosswalk",
            Cause::StaleInput => "stale_input",
            Cause::InvalidInput(_) => "invalid_input",
            Cause::ClockWentBackwards => "clock_went_backwards",
            Cause::QmdpAction => "qmdp_action",
        }
    }
}

/// The numbers behind a decision: which pedestrian, which rule, and what decided.
/// Values the decision did not use are `NaN` (serialised as `null`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Reason {
    pub cause: Cause,
    /// The pedestrian that decided, if one did.
    pub pedestrian_id: Option<u64>,
    /// The rule in force.
    pub rule: RightOfWayRule,
    /// `d` when the decision was taken, m.
    pub distance_to_stop_m: f64,
    /// `v` when the decision was taken, m/s.
    pub speed_mps: f64,
    /// `d_cmf` at that speed, m.
    pub comfort_stop_distance_m: f64,
    /// `d_max` at that speed, m.
    pub max_stop_distance_m: f64,
    /// The deciding pedestrian's time advantage, s (`-inf`, serialised `null`, when it
    /// stands still or the vehicle does).
    pub time_advantage_s: f64,
    /// `guarded`: smallest predicted distance to the pedestrian when speeding up, m.
    pub speed_up_clearance_m: f64,
    /// `guarded`: smallest predicted distance to the pedestrian when braking at `a_max`, m.
    pub brake_clearance_m: f64,
    /// `SPEED_UP`: the acceleration it holds (`a_cmf`, or the full throttle the
    /// `guarded` profile chose where `a_cmf` falls short), m/s^2.
    pub speed_up_accel_mps2: f64,
}

impl Reason {
    pub(crate) fn new(cause: Cause, rule: RightOfWayRule) -> Reason {
        Reason {
            cause,
            pedestrian_id: None,
            rule,
            distance_to_stop_m: f64::NAN,
            speed_mps: f64::NAN,
            comfort_stop_distance_m: f64::NAN,
            max_stop_distance_m: f64::NAN,
            time_advantage_s: f64::NAN,
            speed_up_clearance_m: f64::NAN,
            brake_clearance_m: f64::NAN,
            speed_up_accel_mps2: f64::NAN,
        }
    }
}

/// What the law tells the vehicle this tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// Longitudinal acceleration to apply, m/s^2, within `[-a_max, +a_max]`.
    pub accel_mps2: f64,
    /// The mode after this tick.
    pub mode: Mode,
    /// The mode before this tick, so a caller can tell a mode change.
    pub previous_mode: Mode,
    /// Why the controller is in `mode`.
    pub reason: Reason,
}

impl Command {
    pub fn mode_changed(&self) -> bool {
        self.mode != self.previous_mode
    }
}
