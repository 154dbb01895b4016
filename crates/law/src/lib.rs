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
//!
//! ```
//! use crosswalk_law::*;
//!
//! let params = ControllerParams::SIMULATION.validate()?; // every field checked, errors name it
//! let rule = RightOfWayRule { obligation: Obligation::Yield, zone: Zone::FullRoadway };
//! let walker = PedestrianTrack { id: 7, lateral_position_m: -1.0, lateral_velocity_mps: 1.2 };
//! let inputs = Inputs {
//!     stamp_ns: 0,
//!     distance_to_stop_m: 20.0,
//!     speed_mps: 4.5,
//!     ego_lane: 0,
//!     road: RoadGeometry::FOUR_LANES,
//!     pedestrians: &[walker],
//!     input_stale: false,
//!     rejected: None,
//!     perception_age_s: 0.0,
//! };
//! let (next_state, command) = step(&ControllerState::new(), &inputs, &params, &rule);
//! assert_eq!(command.mode, Mode::Yielding);
//! assert_eq!(command.reason.cause, Cause::ComfortableStopPossible);
//! assert_eq!(command.reason.pedestrian_id, Some(7));
//! // Far from the stopping point, a yielding vehicle holds its speed until braking at
//! // a_cmf would stop it there.
//! assert_eq!(command.accel_mps2, 0.0);
//! assert_eq!(next_state.mode(), Mode::Yielding);
//! # Ok::<(), ParamsError>(())
//! ```

mod contract;
mod escape;
mod filter;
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

pub use contract::{
    Applied, CommandFollower, Fallback, FallbackKind, Receipt, ReceivedCommand, Source,
};
pub use geometry::{
    Footprint, PedestrianTrack, RoadGeometry, MAX_LANES, MAX_LATERAL_POSITION_M,
    MAX_PEDESTRIAN_SPEED_MPS,
};
pub use history::{CommandHistory, Kinematics, HISTORY_CAPACITY};
pub use mode::{Cause, Command, InputField, Mode, Reason};
pub use params::{
    readable, ControllerParams, DecisionProfile, Params, ParamsError, MAX_BRAKE_DELAY_S,
};
pub use rule::{
    Obligation, RightOfWayRule, RuleError, Zone, MAX_ADJACENT_LANES, MAX_EXTRA_MARGIN_M,
};
pub use scene::Scene;
pub use step::{
    fail_safe_accel, input_fault, step, step_in_place, ControllerState, Inputs,
    MAX_DISTANCE_TO_STOP_M, MAX_PERCEPTION_AGE_S, MAX_SPEED_MPS,
};
pub use tracks::{TrackMemory, MAX_PEDESTRIANS};
