//! The paper's two parameter tables as simulation profiles, and the crossing cases.

use serde::{Deserialize, Serialize};

use crosswalk_law::{ControllerParams, RoadGeometry};

/// Which parameter table a run uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Profile {
    /// The paper's simulation table: four lanes, 4.5 m/s, no delay.
    Simulation,
    /// The paper's experimental table: two lanes, 7 m/s, 0.5 s brake delay.
    Experimental,
}

impl Profile {
    pub fn params(self) -> ControllerParams {
        match self {
            Profile::Simulation => ControllerParams::SIMULATION,
            Profile::Experimental => ControllerParams::EXPERIMENTAL,
        }
    }

    pub fn road(self) -> RoadGeometry {
        match self {
            Profile::Simulation => RoadGeometry::FOUR_LANES,
            Profile::Experimental => RoadGeometry::TWO_LANES,
        }
    }

    /// The plant's actuation delay by default: the table's own brake delay, which for
    /// the experimental table is the test vehicle's.
    pub fn plant_delay_s(self) -> f64 {
        self.params().brake_delay_s
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Profile::Simulation => "simulation",
            Profile::Experimental => "experimental",
        }
    }
}

/// The curb the pedestrian starts from, relative to the ego.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    /// The ego's right curb (`y = 0`), walking `+y` ("right" in the paper's trials).
    Same,
    /// The far curb (`y = n w`), walking `-y` ("left").
    Opposite,
}

impl Side {
    pub fn as_str(self) -> &'static str {
        match self {
            Side::Same => "same",
            Side::Opposite => "opposite",
        }
    }
}

/// The paper's lane names: lane A is the curb lane (0), lane B the next (1).
pub fn lane_name(lane: u8) -> String {
    match lane {
        0 => "A".to_owned(),
        1 => "B".to_owned(),
        other => other.to_string(),
    }
}
