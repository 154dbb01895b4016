//! The control law: pure, deterministic, no I/O, no clock, no allocation per tick.
//!
//! A perception goes in as [`Inputs`]; [`step`] applies SPEC section 3 (and 5) and
//! returns the new [`ControllerState`] and the [`Command`] with its [`Reason`].

mod escape;
mod geometry;
mod history;
mod mode;
mod params;
mod rule;
mod scene;
mod step;
mod tracks;

pub use geometry::{
    Footprint, PedestrianTrack, RoadGeometry, MAX_LANES, MAX_LATERAL_POSITION_M,
    MAX_PEDESTRIAN_SPEED_MPS,
};
pub use history::{CommandHistory, Kinematics, HISTORY_CAPACITY};
pub use mode::{Cause, Command, InputField, Mode, Reason};
pub use params::{ControllerParams, DecisionProfile, Params, ParamsError, MAX_BRAKE_DELAY_S};
pub use rule::{
    Obligation, RightOfWayRule, RuleError, Zone, MAX_ADJACENT_LANES, MAX_EXTRA_MARGIN_M,
};
pub use scene::Scene;
pub use step::{
    fail_safe_accel, input_fault, step, step_in_place, ControllerState, Inputs,
    MAX_DISTANCE_TO_STOP_M, MAX_SPEED_MPS,
};
pub use tracks::{TrackMemory, MAX_PEDESTRIANS};
