//! One interface for every longitudinal policy: the hybrid law of the paper
//! ([`HybridLaw`], SPEC section 3) and the POMDP baseline solved by QMDP
//! ([`pomdp::QmdpPolicy`], SPEC section 6).
//!
//! A policy is pure: the same memory, inputs, parameters and rule give the same new
//! memory and command. What a policy remembers between ticks lives in its `Memory`,
//! owned by the caller (one per vehicle), so one policy value serves a whole fleet.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::{step_in_place, Command, ControllerState, Inputs, Params, RightOfWayRule};

pub mod pomdp;

/// A longitudinal policy: inputs in, acceleration command out.
pub trait Policy {
    /// What the policy keeps between ticks, per vehicle.
    type Memory: Clone + Default + Send + 'static;

    /// One control tick. Must fail safe on stale or invalid input exactly as the
    /// hybrid law does (SPEC section 5): the checks are [`Inputs::check`] and
    /// [`RightOfWayRule::validate`].
    fn step(
        &self,
        memory: &mut Self::Memory,
        inputs: &Inputs<'_>,
        params: &Params,
        rule: &RightOfWayRule,
    ) -> Command;
}

/// The hybrid controller of the paper, as this crate's law implements it. A wrapper
/// only: the law's code is the one [`step_in_place`] runs.
#[derive(Debug, Clone, Copy, Default)]
pub struct HybridLaw;

impl Policy for HybridLaw {
    type Memory = ControllerState;

    #[inline]
    fn step(
        &self,
        memory: &mut ControllerState,
        inputs: &Inputs<'_>,
        params: &Params,
        rule: &RightOfWayRule,
    ) -> Command {
        step_in_place(memory, inputs, params, rule)
    }
}

/// Which policy drives the vehicles: the name used in JSON and on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKind {
    /// The hybrid controller (SPEC section 3; its decision profile picks paper or
    /// guarded).
    #[default]
    Hybrid,
    /// The POMDP baseline solved by QMDP (SPEC section 6).
    Pomdp,
}

impl PolicyKind {
    pub const ALL: [PolicyKind; 2] = [PolicyKind::Hybrid, PolicyKind::Pomdp];

    pub fn as_str(self) -> &'static str {
        match self {
            PolicyKind::Hybrid => "hybrid",
            PolicyKind::Pomdp => "pomdp",
        }
    }
}

impl std::fmt::Display for PolicyKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for PolicyKind {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        match text {
            "hybrid" => Ok(PolicyKind::Hybrid),
            "pomdp" => Ok(PolicyKind::Pomdp),
            other => Err(format!(
                "unknown policy {other:?} (expected hybrid or pomdp)"
            )),
        }
    }
}

/// Either policy, chosen at run time (the service's `--policy`, `/v1/params`).
#[derive(Debug, Clone)]
pub enum AnyPolicy {
    Hybrid(HybridLaw),
    Pomdp(Arc<pomdp::QmdpPolicy>),
}

impl AnyPolicy {
    pub fn kind(&self) -> PolicyKind {
        match self {
            AnyPolicy::Hybrid(_) => PolicyKind::Hybrid,
            AnyPolicy::Pomdp(_) => PolicyKind::Pomdp,
        }
    }
}

/// The memory of whichever policy last drove the vehicle.
// The hybrid's state stays inline: it is the default policy, one per vehicle in the
// fleet's map, and a box would add an indirection to every tick.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum AnyMemory {
    Hybrid(ControllerState),
    Pomdp(Box<pomdp::QmdpMemory>),
}

impl Default for AnyMemory {
    fn default() -> Self {
        AnyMemory::Hybrid(ControllerState::default())
    }
}

impl AnyMemory {
    /// The mode after the last tick.
    pub fn mode(&self) -> crate::Mode {
        match self {
            AnyMemory::Hybrid(state) => state.mode(),
            AnyMemory::Pomdp(state) => state.mode(),
        }
    }

    /// Why the vehicle is in that mode.
    pub fn reason(&self) -> &crate::Reason {
        match self {
            AnyMemory::Hybrid(state) => state.reason(),
            AnyMemory::Pomdp(state) => state.reason(),
        }
    }

    /// The fallback of the command the last tick issued, for a command that holds for
    /// `horizon_ns` on `road` (SPEC section 5.5).
    pub fn fallback(
        &self,
        horizon_ns: u64,
        road: &crate::RoadGeometry,
        params: &Params,
    ) -> crate::Fallback {
        match self {
            AnyMemory::Hybrid(state) => state.fallback(horizon_ns, road, params),
            AnyMemory::Pomdp(state) => state.fallback(horizon_ns, road, params),
        }
    }

    /// The hybrid law's state, when the hybrid law drives the vehicle.
    pub fn hybrid(&self) -> Option<&ControllerState> {
        match self {
            AnyMemory::Hybrid(state) => Some(state),
            AnyMemory::Pomdp(_) => None,
        }
    }
}

impl Policy for AnyPolicy {
    type Memory = AnyMemory;

    /// A vehicle whose policy changed starts the new one with fresh memory: neither
    /// policy can read the other's.
    #[inline]
    fn step(
        &self,
        memory: &mut AnyMemory,
        inputs: &Inputs<'_>,
        params: &Params,
        rule: &RightOfWayRule,
    ) -> Command {
        match self {
            AnyPolicy::Hybrid(law) => {
                if let AnyMemory::Hybrid(state) = memory {
                    return law.step(state, inputs, params, rule);
                }
                let mut state = ControllerState::default();
                let command = law.step(&mut state, inputs, params, rule);
                *memory = AnyMemory::Hybrid(state);
                command
            }
            AnyPolicy::Pomdp(policy) => {
                if let AnyMemory::Pomdp(state) = memory {
                    return policy.step(state, inputs, params, rule);
                }
                let mut state = Box::<pomdp::QmdpMemory>::default();
                let command = policy.step(&mut state, inputs, params, rule);
                *memory = AnyMemory::Pomdp(state);
                command
            }
        }
    }
}
