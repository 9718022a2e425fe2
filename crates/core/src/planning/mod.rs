//! Path planning over a distance model, with a certificate for the whole path: an RRT-Connect
//! seed in configuration space, a TrajOpt-style sequential convex optimiser (the paper's
//! Tables II and III), and a Lipschitz certification of the polyline between the waypoints
//! with repairs where it fails.
//!
//! [`plan`] is the whole pipeline ([`pipeline`]): it is what `clearance plan` and
//! `clearance-bench planning` run. It plans against a [`DistanceModel`], a batched source of
//! distances and their gradients with respect to the joint angles, and certifies against a
//! [`Certifier`], a batched source of lower bounds (a model's and a sensor's). The in-process
//! models ([`distance`]) wrap the geometry, a noisy sensor, kernel regression, any trained
//! [`Model`](crate::model::Model) (mean or calibrated lower bound) and the hybrid; a running
//! `clearance serve` is both (`clearance-api`'s `HttpDistanceModel` and `HttpCertifier`). The
//! planner never knows which one it has.

// `!(x >= bound)` is meant: it is true for NaN, which must never pass a clearance check.
#[allow(clippy::neg_cmp_op_on_partial_ord)]
pub mod certify;
pub mod distance;
pub mod evidence;
#[allow(clippy::neg_cmp_op_on_partial_ord)]
pub mod pipeline;
#[allow(clippy::neg_cmp_op_on_partial_ord)]
pub mod rrt;
pub mod sco;
#[cfg(test)]
mod unseen;

pub use certify::{
    certify, point_confidence, BoundSource, Certificate, Certifier, CertifyOptions, CheckPoint,
    ExactCertifier, Lipschitz, ModelCertifier, SensorBound,
};
pub use distance::{
    DistanceModel, ExactModel, GpDistanceModel, HybridDistanceModel, KernelRegressionModel,
    LearnedModel, OracleModel,
};
pub use evidence::SensorEnvelope;
pub use pipeline::{plan, plan_with_progress, PlanEvent, PlanOptions, PlannedPath};
pub use rrt::{resample, rrt, shortcut, RrtOptions, RrtStats};
pub use sco::{
    optimize, optimize_with, ExtraConstraint, Formulation, OptimizedPath, OptimizerOptions,
};

use crate::geometry::Scene;
use crate::robot::Arm;
use thiserror::Error;

/// Everything that can go wrong while planning.
#[derive(Debug, Error)]
pub enum PlanningError {
    /// The caller's input is unusable (wrong lengths, outside the joint limits, bad options).
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// The distance model failed: a sensor outage, a model error, an unreachable or failing
    /// distance service. The source error is kept.
    #[error("distance model failed: {0}")]
    Model(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// No collision-free path was found (RRT budget spent, start or goal in collision or
    /// closer than the clearance).
    #[error("no path: {0}")]
    NoPath(String),
    /// The convex subproblem solver failed.
    #[error("QP solver failed: {0}")]
    Solver(String),
}

impl PlanningError {
    /// A failure of the distance model, with its source.
    pub fn model(source: impl std::error::Error + Send + Sync + 'static) -> Self {
        PlanningError::Model(Box::new(source))
    }
}

impl From<crate::CoreError> for PlanningError {
    fn from(e: crate::CoreError) -> Self {
        use crate::CoreError as E;
        match e {
            E::InvalidConfiguration(m) | E::InvalidArgument(m) => PlanningError::InvalidArgument(m),
            e @ (E::InvalidRobot(_)
            | E::InvalidObstacle { .. }
            | E::InvalidHyperparameters(_)
            | E::InvalidTrainingData(_)
            | E::NotPositiveDefinite { .. }
            | E::Cancelled
            | E::Oracle(_)) => PlanningError::model(e),
        }
    }
}

impl From<crate::OracleError> for PlanningError {
    fn from(e: crate::OracleError) -> Self {
        PlanningError::model(e)
    }
}

/// The end-effector path length `L = sum_t |FK_EE(q_{t+1}) - FK_EE(q_t)|` of a waypoint path.
pub fn end_effector_length(arm: &Arm, path: &[Vec<f64>]) -> f64 {
    let points: Vec<[f64; 2]> = path.iter().map(|q| arm.end_effector(q)).collect();
    points
        .windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum()
}

/// The largest joint step `max_t |q_{t+1} - q_t|_inf` of a path.
pub fn max_step(path: &[Vec<f64>]) -> f64 {
    path.windows(2)
        .map(|w| inf_distance(&w[0], &w[1]))
        .fold(0.0, f64::max)
}

/// `|a - b|_inf`.
pub fn inf_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// `a + s (b - a)`.
pub fn lerp(a: &[f64], b: &[f64], s: f64) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x + s * (y - x)).collect()
}

/// The configurations on the straight segment from `a` to `b`, `b` included and `a` excluded,
/// spaced at most `resolution` apart in every joint.
pub fn edge_points(a: &[f64], b: &[f64], resolution: f64) -> Vec<Vec<f64>> {
    let n = (inf_distance(a, b) / resolution).ceil().max(1.0) as usize;
    (1..=n).map(|i| lerp(a, b, i as f64 / n as f64)).collect()
}

/// The true (geometric) minimum signed distance along a path, checked at the waypoints and
/// between them at `resolution` radians per joint, and the position of the minimum as a
/// fractional waypoint index.
pub fn dense_min_distance(scene: &Scene, path: &[Vec<f64>], resolution: f64) -> (f64, f64) {
    use rayon::prelude::*;
    let first = path
        .first()
        .map_or(f64::INFINITY, |q| scene.signed_distance(q));
    path.par_windows(2)
        .enumerate()
        .map(|(t, w)| {
            let points = edge_points(&w[0], &w[1], resolution);
            let n = points.len() as f64;
            points
                .iter()
                .enumerate()
                .map(|(i, q)| (scene.signed_distance(q), t as f64 + (i + 1) as f64 / n))
                .fold((f64::INFINITY, 0.0), |a, b| if b.0 < a.0 { b } else { a })
        })
        .reduce(|| (first, 0.0), |a, b| if b.0 < a.0 { b } else { a })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Obstacle;

    #[test]
    fn length_step_and_dense_check() {
        let arm = Arm::uniform(2, 1.0, 0.2).unwrap();
        let path = vec![vec![0.0, 0.0], vec![std::f64::consts::FRAC_PI_2, 0.0]];
        // the tip moves along a quarter circle of radius 2; the chord is 2 sqrt 2
        assert!((end_effector_length(&arm, &path) - 8f64.sqrt()).abs() < 1e-12);
        assert!((max_step(&path) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let pts = edge_points(&[0.0, 0.0], &[1.0, 0.5], 0.1);
        assert_eq!(pts.len(), 10);
        assert_eq!(pts[9], vec![1.0, 0.5]);
        // an obstacle at 45 degrees is hit between the two waypoints, not at them
        let c = [std::f64::consts::SQRT_2, std::f64::consts::SQRT_2];
        let obstacle = Obstacle::rectangle(0, c, [0.1, 0.1]).unwrap();
        let scene = Scene::new(arm.clone(), vec![obstacle]);
        assert!(scene.signed_distance(&path[0]) > 0.5 && scene.signed_distance(&path[1]) > 0.5);
        let (d, at) = dense_min_distance(&scene, &path, 0.01);
        assert!(d < 0.0, "dense check missed the collision: {d}");
        assert!((at - 0.5).abs() < 0.1, "minimum at {at}");
    }
}
