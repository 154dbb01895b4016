//! crosswalk-controller: the controller service. It runs the pure law of
//! [`crosswalk_law`] for every vehicle of a fleet on the Zenoh bus ([`bus`], [`fleet`]),
//! with an operator HTTP API for each state's right-of-way rule and the parameters
//! ([`http`]), kept in SQLite ([`store`]) and shared between instances ([`sync`]).

pub mod bus;
pub mod cli;
pub mod clock;
pub mod config;
pub mod fleet;
pub mod http;
pub mod intake;
pub mod live;
pub mod metrics;
pub mod pomdp_tables;
pub mod service;
pub mod settings;
pub mod store;
pub mod sync;
