//! # clearance-core
//!
//! Distance to collision for planar manipulators, with a calibrated measure of how sure the
//! answer is: the modelling core of the `clearance` service, usable in-process by a planner.
//! It has no HTTP, no storage and no command line in it.
//!
//! - [`ranges`]: the physical range of every numerical input; [`cancel`]: stopping a fit
//!   whose caller has gone;
//! - [`robot`], [`geometry`]: the planar arm (forward kinematics, control points, Jacobians)
//!   and convex obstacles with their signed distance;
//! - [`oracle`]: the [`Oracle`](oracle::Oracle) trait for distance sensors and the simulated
//!   sensor; [`sampling`]: configurations drawn uniformly within the joint limits;
//!   [`active`]: where to sample next (the active rule and the active training schedule);
//! - [`linalg`], [`kernel`], [`gp`], [`calibration`]: the exact Gaussian process with the FK
//!   kernel and its calibrated lower bound; [`model`]: every kind of trained model behind one
//!   interface (mean, spread, calibrated lower bound, gradients, appends);
//!   [`regression`]: the kernel-regression baseline;
//! - [`field`]: the workspace field model, a learned distance field of the obstacles in the
//!   plane evaluated over points on the links, with a cross-conformal lower bound;
//! - [`hybrid`]: the model-or-oracle decision per configuration;
//! - [`planning`]: RRT and a sequential convex optimiser over any
//!   [`DistanceModel`](planning::DistanceModel);
//! - [`scenario`]: the paper's fixtures (its arm and random obstacles), for experiments and tests.
//!
//! Features: `serde` derives `Serialize`/`Deserialize` on the value types (hyperparameters,
//! kernels, calibrations, sources).
//!
//! ```
//! use clearance_core::geometry::{Obstacle, Scene};
//! use clearance_core::gp::{GpModel, Hyperparameters};
//! use clearance_core::kernel::KernelKind;
//! use clearance_core::robot::Arm;
//! use clearance_core::sampling::uniform_configurations;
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

pub mod active;
pub mod calibration;
pub mod cancel;
pub mod error;
pub mod field;
pub mod geometry;
pub mod gp;
pub mod hybrid;
pub mod kernel;
pub mod linalg;
pub mod model;
pub mod oracle;
pub mod planning;
pub mod ranges;
pub mod regression;
pub mod robot;
pub mod sampling;
pub mod scenario;

pub use error::{CoreError, OracleError};
