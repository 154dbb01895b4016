//! crosswalk-controller: the hybrid crosswalk controller of Kapania, Govindarajan,
//! Borrelli and Gerdes, as a pure control law ([`law`]) with the per-state
//! right-of-way rules ([`rule_table`]).

pub mod batch;
pub mod bus;
pub mod cli;
pub mod clock;
pub mod config;
pub mod fleet;
pub mod fuzz;
pub mod http;
pub mod law;
pub mod metrics;
pub mod policy;
pub mod pomdp_tables;
pub mod rule_table;
pub mod service;
pub mod settings;
pub mod store;
pub mod sync;
