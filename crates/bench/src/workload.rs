//! The workload every measurement of `clearance-bench scaling` and `replicas` shares: the
//! paper's environment 0 with the 7-DOF arm, its noisy training samples, the reference
//! hyperparameters and the thread pools the timings run on. A module of its own so that the
//! measuring modules depend on it and not on each other.

use super::BenchError;
use clearance_core::geometry::Scene;
use clearance_core::gp::{fit_hyperparameters, FitOptions, Hyperparameters};
use clearance_core::kernel::KernelKind;
use clearance_core::oracle::{Oracle, SimulatedOracle};
use clearance_core::sampling::uniform_configurations;
use clearance_core::scenario::paper_scene;
use std::sync::Arc;
use std::time::Duration;

/// Degrees of freedom of the arm in every section.
pub const DOF: usize = 7;
/// Queries per timed batch.
pub const BATCH: usize = 1000;
/// Sensor noise of the training labels.
pub const NOISE: f64 = 0.05;

/// A scene with training configurations and their noisy distances.
pub type Samples = (Arc<Scene>, Vec<Vec<f64>>, Vec<f64>);

/// Noisy training samples from the paper's environment 0.
pub fn paper_samples(n: usize, seed: u64) -> Result<Samples, BenchError> {
    let scene = Arc::new(paper_scene(0, DOF)?);
    let qs = uniform_configurations(scene.arm().expect("a planar scene"), n, seed);
    let oracle = SimulatedOracle::new(scene.clone(), NOISE, seed ^ 0x5EED, Duration::ZERO)?;
    let ys = oracle.read(&qs, 1)?;
    Ok((scene, qs, ys))
}

/// The hyperparameters every fixed-hyperparameter timing uses: fitted once by the marginal
/// likelihood on 500 samples of the paper's environment 0 (deterministic).
pub fn reference_hyperparameters() -> Result<Hyperparameters, BenchError> {
    let (scene, qs, ys) = paper_samples(500, 1)?;
    Ok(fit_hyperparameters(
        &scene.robot(),
        KernelKind::Fk,
        &qs,
        &ys,
        &FitOptions::default(),
    )?)
}

/// A one-thread rayon pool (one core).
pub fn one_thread() -> Result<rayon::ThreadPool, BenchError> {
    Ok(rayon::ThreadPoolBuilder::new().num_threads(1).build()?)
}

/// A two-thread rayon pool (the machine's two cores).
pub fn two_threads() -> Result<rayon::ThreadPool, BenchError> {
    Ok(rayon::ThreadPoolBuilder::new().num_threads(2).build()?)
}
