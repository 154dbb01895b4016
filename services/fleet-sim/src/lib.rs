//! crosswalk-fleet-sim: the crossing simulator of the paper's evaluation (SPEC
//! section 4) around the same control law the controller service runs.

pub mod bus;
pub mod bus_study;
pub mod cli;
pub mod contact;
pub mod envelope;
pub mod erratic;
pub mod figures;
pub mod fit;
pub mod live;
pub mod output;
pub mod paper_trials;
pub mod parallel;
pub mod pedestrian;
pub mod perception;
pub mod plant;
pub mod scenario;
pub mod shard;
pub mod study;
pub mod sweep;
pub mod trial;
