//! crosswalk-law: the control law of the crosswalk controller, pure and deterministic.
//!
//! The hybrid controller of Kapania, Govindarajan, Borrelli and Gerdes, as corrected
//! and extended by the project's specification (`docs/spec.md`). A perception goes in as
//! [`Inputs`]; [`step`] applies SPEC section 3 (and 5) and returns the new
//! [`ControllerState`] and the [`Command`] with its [`Reason`]. No I/O, no clock, no
//! async, no allocation per tick: the same inputs give the same command, bit for bit.
//!
//! Beside the law: [`policy`], one interface for the hybrid law and the POMDP baseline
//! (SPEC section 6), and [`rule_table`], the researched right-of-way rule of each US
//! state (SPEC section 2), compiled in from `data/`.

mod escape;
mod geometry;
mod history;
mod mode;
mod params;
mod rule;
mod scene;
mod step;
mod tracks;

pub mod policy;
pub mod rule_table;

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
