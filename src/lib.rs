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
//!
//! ```
//! use clearance::geometry::{Obstacle, Scene};
//! use clearance::gp::{GpModel, Hyperparameters};
//! use clearance::kernel::KernelKind;
//! use clearance::robot::Arm;
//! use clearance::scenario::uniform_configurations;
//! use std::sync::Arc;
//!
//! // a two-link arm reaching to x = 2, and a square whose left face is at x = 2.5
//! let arm = Arc::new(Arm::uniform(2, 1.0, 0.2).unwrap());
//! let square = Obstacle::rectangle(0, [3.0, 0.0], [0.5, 0.5]).unwrap();
//! let scene = Scene::new((*arm).clone(), vec![square]);
//! assert!((scene.signed_distance(&[0.0, 0.0]) - 0.5).abs() < 1e-9);
//!
//! // a GP(FK) fitted to 200 exact distances answers with a mean and a calibrated std
//! let train = uniform_configurations(&arm, 200, 1);
//! let labels: Vec<f64> = train.iter().map(|q| scene.signed_distance(q)).collect();
//! let hyper = Hyperparameters { gamma: 1.0, amplitude: 1.0, noise_std: 0.05, mean: 1.0 };
//! let model = GpModel::fit(arm, KernelKind::Fk, hyper, train, labels).unwrap();
//! let answer = model.predict(&[vec![0.0, 0.0]]);
//! assert!((answer.mean[0] - 0.5).abs() < 0.2 && answer.std[0] > 0.0);
//! ```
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
