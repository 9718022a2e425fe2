//! # clearance
//!
//! The `clearance` service: distance to collision for planar manipulators over HTTP/JSON, on
//! top of the modelling core [`clearance_core`] (kinematics, geometry, GP(FK), calibration,
//! hybrid, planning), which knows nothing about HTTP or storage.
//!
//! [`store`], [`registry`] and [`server`] make the service; [`sensor`] is the remote
//! (HTTP) distance sensor; [`plan_cli`] is `clearance plan` and [`cli`] the planner flags it
//! shares with `clearance-bench planning`. The paper's experiments are the separate `clearance-bench` binary.
#![warn(missing_docs)]

pub mod cli;
pub mod plan_cli;
pub mod registry;
pub mod sensor;
pub mod server;
pub mod store;
