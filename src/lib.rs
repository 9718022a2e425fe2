//! # clearance
//!
//! Distance to collision for planar manipulators, with a calibrated measure of how sure the
//! answer is. A Gaussian process with the forward-kinematics (FK) kernel is fitted to noisy
//! distance readings; where its lower confidence bound `mu - z * sigma` falls below a
//! threshold, the answer comes from averaged sensor (oracle) readings instead.
//!
//! The modelling core ([`robot`], [`geometry`], [`oracle`], [`kernel`], [`gp`],
//! [`calibration`], [`regression`], [`hybrid`], [`planning`]) knows nothing about HTTP or
//! storage; [`store`], [`registry`] and [`server`] make the service on top of it, and
//! [`bench`] runs the paper's experiments.
#![warn(missing_docs)]

pub mod bench;
pub mod calibration;
pub mod error;
pub mod geometry;
pub mod gp;
pub mod hybrid;
pub mod kernel;
pub mod oracle;
pub mod planning;
pub mod registry;
pub mod regression;
pub mod robot;
pub mod scenario;
pub mod server;
pub mod store;

pub use error::{CoreError, OracleError};
