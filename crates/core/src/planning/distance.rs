//! The distance models a planner can use, all behind one batched trait.
//!
//! | model | distance | gradient |
//! |---|---|---|
//! | [`ExactModel`] | GJK/EPA signed distance | contact normal through the link Jacobian |
//! | [`OracleModel`] | mean of `repeats` sensor readings | central differences of readings |
//! | [`KernelRegressionModel`] | Nadaraya-Watson estimate | its analytic gradient |
//! | [`GpDistanceModel`] | posterior mean, or `mean - z std` | analytic, of the same quantity |
//! | [`LearnedModel`] | any trained [`Model`] kind: its mean, or its calibrated lower bound | analytic, of the same quantity |
//! | [`HybridDistanceModel`] | GP or field where its lower bound `>= threshold`, else sensor mean | model mean, or geometry for sensor answers |
//!
//! A sensor gives no gradient. [`OracleModel`] differentiates its own readings (a step of
//! `step` radians, so that the noise of a difference, `sqrt(2) eta / (2 step)`, stays moderate)
//! instead of borrowing the exact geometry: the noisy row of the tables then shows what a
//! planner that only has a sensor gets. The hybrid uses the GP mean's gradient for every
//! answer, the model's and the sensor's, for the same reason.

use super::PlanningError;
use crate::geometry::Scene;
use crate::gp::{Clearance, GpModel};
use crate::hybrid::{self, Answers, HybridPolicy, Source};
use crate::model::Model;
use crate::oracle::Oracle;
use crate::regression::KernelRegression;
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

/// A batched source of distances to collision and their gradients in joint space.
///
/// One call is one batch: the HTTP implementation makes one request per call, so a planner
/// asks for everything it needs in an iteration at once.
pub trait DistanceModel: Send + Sync {
    /// The estimated distance at every configuration.
    fn distances(&self, configurations: &[Vec<f64>]) -> Result<Vec<f64>, PlanningError>;

    /// The estimated distance and its gradient with respect to the joint angles.
    fn distances_with_gradients(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, Vec<f64>)>, PlanningError>;

    /// The distance ([`Self::distances`]) and the model's best estimate of it, per
    /// configuration: for a lower bound its mean, which the same pass computes; by default the
    /// distance itself.
    fn distances_with_estimates(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, f64)>, PlanningError> {
        Ok(self
            .distances(configurations)?
            .into_iter()
            .map(|d| (d, d))
            .collect())
    }

    /// Whether every configuration is free: its distance at least `distance` and, when
    /// `estimate` is given, its estimate ([`Self::distances_with_estimates`]) at least that.
    /// By default compared from those answers; a model that can decide for less overrides it
    /// (the GP's lower bound: [`GpModel::clears`]).
    fn clears(
        &self,
        configurations: &[Vec<f64>],
        distance: f64,
        estimate: Option<f64>,
    ) -> Result<Vec<bool>, PlanningError> {
        Ok(match estimate {
            None => self
                .distances(configurations)?
                .into_iter()
                .map(|d| d >= distance)
                .collect(),
            Some(at_least) => self
                .distances_with_estimates(configurations)?
                .into_iter()
                .map(|(d, e)| d >= distance && e >= at_least)
                .collect(),
        })
    }
}

fn check_lengths(dof: usize, configurations: &[Vec<f64>]) -> Result<(), PlanningError> {
    for (i, q) in configurations.iter().enumerate() {
        if q.len() != dof {
            return Err(PlanningError::InvalidArgument(format!(
                "configuration {i} has {} joint angles, the arm has {dof}",
                q.len()
            )));
        }
        if q.iter().any(|x| !x.is_finite()) {
            return Err(PlanningError::InvalidArgument(format!(
                "configuration {i} has a non-finite joint angle"
            )));
        }
    }
    Ok(())
}

/// The geometric ground truth (GJK/EPA through parry2d-f64) with its exact gradient.
#[derive(Debug, Clone)]
pub struct ExactModel {
    scene: Arc<Scene>,
}

impl ExactModel {
    /// The exact distance in `scene`.
    pub fn new(scene: Arc<Scene>) -> Self {
        Self { scene }
    }
}

impl DistanceModel for ExactModel {
    fn distances(&self, configurations: &[Vec<f64>]) -> Result<Vec<f64>, PlanningError> {
        check_lengths(self.scene.arm().dof(), configurations)?;
        Ok(configurations
            .par_iter()
            .with_min_len(16)
            .map(|q| self.scene.signed_distance(q))
            .collect())
    }

    fn distances_with_gradients(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, Vec<f64>)>, PlanningError> {
        check_lengths(self.scene.arm().dof(), configurations)?;
        Ok(configurations
            .par_iter()
            .with_min_len(16)
            .map(|q| self.scene.signed_distance_gradient(q))
            .collect())
    }
}

/// A sensor as the distance model: every answer is the mean of `repeats` readings, the
/// gradient the central difference of readings `step` radians apart (all in one sensor call).
pub struct OracleModel {
    oracle: Arc<dyn Oracle>,
    dof: usize,
    repeats: usize,
    step: f64,
}

impl OracleModel {
    /// A model over `oracle` for a `dof`-joint arm; `repeats >= 1`, `step > 0`.
    pub fn new(
        oracle: Arc<dyn Oracle>,
        dof: usize,
        repeats: usize,
        step: f64,
    ) -> Result<Self, PlanningError> {
        if repeats == 0 || !(step.is_finite() && step > 0.0) {
            return Err(PlanningError::InvalidArgument(format!(
                "an oracle model needs repeats >= 1 and a positive step (got {repeats}, {step})"
            )));
        }
        Ok(Self {
            oracle,
            dof,
            repeats,
            step,
        })
    }
}

impl DistanceModel for OracleModel {
    fn distances(&self, configurations: &[Vec<f64>]) -> Result<Vec<f64>, PlanningError> {
        check_lengths(self.dof, configurations)?;
        Ok(self.oracle.read(configurations, self.repeats)?)
    }

    fn distances_with_gradients(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, Vec<f64>)>, PlanningError> {
        check_lengths(self.dof, configurations)?;
        let stride = 1 + 2 * self.dof;
        let mut batch = Vec::with_capacity(configurations.len() * stride);
        for q in configurations {
            batch.push(q.clone());
            for j in 0..self.dof {
                for sign in [1.0, -1.0] {
                    let mut p = q.clone();
                    p[j] += sign * self.step;
                    batch.push(p);
                }
            }
        }
        let readings = self.oracle.read(&batch, self.repeats)?;
        Ok(readings
            .chunks(stride)
            .map(|r| {
                let grad = (0..self.dof)
                    .map(|j| (r[1 + 2 * j] - r[2 + 2 * j]) / (2.0 * self.step))
                    .collect();
                (r[0], grad)
            })
            .collect())
    }
}

/// Kernel regression (Nadaraya-Watson) with its analytic gradient.
#[derive(Debug, Clone)]
pub struct KernelRegressionModel {
    regression: Arc<KernelRegression>,
    dof: usize,
}

impl KernelRegressionModel {
    /// Wraps a fitted regression for a `dof`-joint arm.
    pub fn new(regression: Arc<KernelRegression>, dof: usize) -> Self {
        Self { regression, dof }
    }
}

impl DistanceModel for KernelRegressionModel {
    fn distances(&self, configurations: &[Vec<f64>]) -> Result<Vec<f64>, PlanningError> {
        check_lengths(self.dof, configurations)?;
        Ok(self.regression.predict(configurations))
    }

    fn distances_with_gradients(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, Vec<f64>)>, PlanningError> {
        check_lengths(self.dof, configurations)?;
        Ok(configurations
            .par_iter()
            .map(|q| self.regression.predict_point(q))
            .collect())
    }
}

/// A GP as the distance model: the posterior mean (`z = 0`) or the calibrated lower bound
/// `mean - z std`, each with its analytic gradient.
#[derive(Debug, Clone)]
pub struct GpDistanceModel {
    gp: Arc<GpModel>,
    z: f64,
}

impl GpDistanceModel {
    /// The posterior mean of `gp`.
    pub fn mean(gp: Arc<GpModel>) -> Self {
        Self { gp, z: 0.0 }
    }

    /// The lower bound `mean - z std` of `gp` (`z = Phi^-1(P)`; `z >= 0`).
    pub fn lower_bound(gp: Arc<GpModel>, z: f64) -> Result<Self, PlanningError> {
        if !(z.is_finite() && z >= 0.0) {
            return Err(PlanningError::InvalidArgument(format!(
                "z must be finite and >= 0, got {z}"
            )));
        }
        Ok(Self { gp, z })
    }
}

impl DistanceModel for GpDistanceModel {
    fn distances(&self, configurations: &[Vec<f64>]) -> Result<Vec<f64>, PlanningError> {
        self.gp.check_configurations(configurations)?;
        if self.z == 0.0 {
            return Ok(self.gp.predict_mean(configurations));
        }
        let p = self.gp.predict(configurations);
        Ok(p.mean
            .iter()
            .zip(&p.std)
            .map(|(m, s)| m - self.z * s)
            .collect())
    }

    fn distances_with_gradients(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, Vec<f64>)>, PlanningError> {
        self.gp.check_configurations(configurations)?;
        if self.z == 0.0 {
            let mean = self.gp.predict_mean(configurations);
            let grads = self.gp.mean_gradients(configurations);
            return Ok(mean.into_iter().zip(grads).collect());
        }
        Ok(self.gp.lower_bounds_with_gradients(configurations, self.z))
    }

    fn distances_with_estimates(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, f64)>, PlanningError> {
        self.gp.check_configurations(configurations)?;
        if self.z == 0.0 {
            return Ok(self
                .gp
                .predict_mean(configurations)
                .into_iter()
                .map(|m| (m, m))
                .collect());
        }
        let p = self.gp.predict(configurations);
        Ok(p.mean
            .iter()
            .zip(&p.std)
            .map(|(m, s)| (m - self.z * s, *m))
            .collect())
    }

    fn clears(
        &self,
        configurations: &[Vec<f64>],
        distance: f64,
        estimate: Option<f64>,
    ) -> Result<Vec<bool>, PlanningError> {
        self.gp.check_configurations(configurations)?;
        let clearance = Clearance {
            z: self.z,
            bound: distance,
            mean: estimate.unwrap_or(f64::NEG_INFINITY),
        };
        Ok(self.gp.clears(configurations, clearance))
    }
}

/// Any trained [`Model`] (whatever its kind) as the distance model: its mean, or its
/// calibrated lower bound at a confidence, each with the gradient of the same quantity
/// ([`Model::mean_gradients`], [`Model::lower_bounds_with_gradients`]).
#[derive(Debug, Clone)]
pub struct LearnedModel {
    model: Arc<Model>,
    confidence: Option<f64>,
}

impl LearnedModel {
    /// The model's mean.
    pub fn mean(model: Arc<Model>) -> Self {
        Self {
            model,
            confidence: None,
        }
    }

    /// The model's calibrated lower bound at `confidence` (in `(0, 1)`).
    pub fn lower_bound(model: Arc<Model>, confidence: f64) -> Result<Self, PlanningError> {
        crate::hybrid::z_for_confidence(confidence)?;
        Ok(Self {
            model,
            confidence: Some(confidence),
        })
    }

    /// The model.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }
}

impl DistanceModel for LearnedModel {
    fn distances(&self, configurations: &[Vec<f64>]) -> Result<Vec<f64>, PlanningError> {
        self.model.check_configurations(configurations)?;
        match self.confidence {
            None => Ok(self.model.predict_mean(configurations)),
            Some(p) => Ok(self.model.predict(configurations, p)?.lower_bound),
        }
    }

    fn distances_with_gradients(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, Vec<f64>)>, PlanningError> {
        self.model.check_configurations(configurations)?;
        match self.confidence {
            None => {
                let mean = self.model.predict_mean(configurations);
                let grads = self.model.mean_gradients(configurations);
                Ok(mean.into_iter().zip(grads).collect())
            }
            Some(p) => Ok(self.model.lower_bounds_with_gradients(configurations, p)?),
        }
    }

    fn distances_with_estimates(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, f64)>, PlanningError> {
        self.model.check_configurations(configurations)?;
        match self.confidence {
            None => Ok(self
                .model
                .predict_mean(configurations)
                .into_iter()
                .map(|m| (m, m))
                .collect()),
            Some(p) => {
                let e = self.model.predict(configurations, p)?;
                Ok(e.lower_bound.into_iter().zip(e.mean).collect())
            }
        }
    }

    fn clears(
        &self,
        configurations: &[Vec<f64>],
        distance: f64,
        estimate: Option<f64>,
    ) -> Result<Vec<bool>, PlanningError> {
        self.model.check_configurations(configurations)?;
        let mean = estimate.unwrap_or(f64::NEG_INFINITY);
        match self.confidence {
            None => Ok(self
                .model
                .predict_mean(configurations)
                .into_iter()
                .map(|m| m >= distance && m >= mean)
                .collect()),
            Some(p) => Ok(self.model.clears(configurations, p, distance, mean)?),
        }
    }
}

/// The hybrid: the model's mean where its lower bound is at least the policy's threshold, the
/// mean of `oracle_samples` sensor readings elsewhere; gradients from the model's mean (or, for
/// oracle answers, from the geometry: [`HybridDistanceModel::with_geometric_gradient`]). Either
/// model kind (GP or workspace field). Counts who answered.
pub struct HybridDistanceModel {
    model: Arc<Model>,
    oracle: Arc<dyn Oracle>,
    policy: HybridPolicy,
    geometry: Option<Arc<Scene>>,
    model_answers: AtomicUsize,
    oracle_answers: AtomicUsize,
}

impl HybridDistanceModel {
    /// The hybrid of `model` and `oracle` under `policy` (validated here).
    pub fn new(
        model: Arc<Model>,
        oracle: Arc<dyn Oracle>,
        policy: HybridPolicy,
    ) -> Result<Self, PlanningError> {
        policy.validate()?;
        Ok(Self {
            model,
            oracle,
            policy,
            geometry: None,
            model_answers: AtomicUsize::new(0),
            oracle_answers: AtomicUsize::new(0),
        })
    }

    /// Oracle answers take their gradient from `scene`'s geometry (the contact normal through
    /// the link Jacobian) instead of the GP mean: for a simulated sensor, whose geometry is
    /// known; a real sensor would need differences of readings.
    pub fn with_geometric_gradient(mut self, scene: Arc<Scene>) -> Self {
        self.geometry = Some(scene);
        self
    }

    /// The full hybrid answers (distance, std, lower bound and source) for a batch.
    pub fn answer(&self, configurations: &[Vec<f64>]) -> Result<Answers, PlanningError> {
        let answers = hybrid::answer(&*self.model, &*self.oracle, configurations, &self.policy)?;
        let oracle = answers
            .source
            .iter()
            .filter(|s| **s == Source::Oracle)
            .count();
        self.oracle_answers.fetch_add(oracle, Ordering::Relaxed);
        self.model_answers
            .fetch_add(answers.source.len() - oracle, Ordering::Relaxed);
        Ok(answers)
    }

    /// How many configurations the model and the oracle have answered so far.
    pub fn counts(&self) -> (usize, usize) {
        (
            self.model_answers.load(Ordering::Relaxed),
            self.oracle_answers.load(Ordering::Relaxed),
        )
    }
}

impl DistanceModel for HybridDistanceModel {
    fn distances(&self, configurations: &[Vec<f64>]) -> Result<Vec<f64>, PlanningError> {
        Ok(self.answer(configurations)?.distance)
    }

    fn distances_with_gradients(
        &self,
        configurations: &[Vec<f64>],
    ) -> Result<Vec<(f64, Vec<f64>)>, PlanningError> {
        let answers = self.answer(configurations)?;
        let mut grads = self.model.mean_gradients(configurations);
        if let Some(scene) = &self.geometry {
            for (i, source) in answers.source.iter().enumerate() {
                if *source == Source::Oracle {
                    grads[i] = scene.signed_distance_gradient(&configurations[i]).1;
                }
            }
        }
        Ok(answers.distance.into_iter().zip(grads).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Obstacle;
    use crate::gp::Hyperparameters;
    use crate::kernel::KernelKind;
    use crate::oracle::SimulatedOracle;
    use crate::robot::Arm;
    use std::time::Duration;

    fn scene() -> Arc<Scene> {
        let arm = Arm::uniform(3, 1.0, 0.2).unwrap();
        let obstacle = Obstacle::rectangle(0, [2.0, 1.5], [0.4, 0.3]).unwrap();
        Arc::new(Scene::new(arm, vec![obstacle]))
    }

    fn central_difference(model: &dyn DistanceModel, q: &[f64], h: f64) -> Vec<f64> {
        (0..q.len())
            .map(|j| {
                let (mut a, mut b) = (q.to_vec(), q.to_vec());
                a[j] += h;
                b[j] -= h;
                let d = model.distances(&[a, b]).unwrap();
                (d[0] - d[1]) / (2.0 * h)
            })
            .collect()
    }

    #[test]
    fn gradients_match_central_differences() {
        let scene = scene();
        let qs = crate::sampling::uniform_configurations(scene.arm(), 80, 3);
        let ys: Vec<f64> = qs.iter().map(|q| scene.signed_distance(q)).collect();
        let arm = Arc::new(scene.arm().clone());
        let hyper = Hyperparameters {
            gamma: 1.0,
            amplitude: 1.0,
            noise_std: 0.05,
            mean: 1.0,
        };
        let gp =
            Arc::new(GpModel::fit(arm, KernelKind::Fk, hyper, qs.clone(), ys.clone()).unwrap());
        let kr = Arc::new(KernelRegression::new(1.0, qs, ys).unwrap());
        let learned = Arc::new(Model::from((*gp).clone()));
        let models: Vec<(&str, Box<dyn DistanceModel>)> = vec![
            ("exact", Box::new(ExactModel::new(scene.clone()))),
            (
                "learned mean",
                Box::new(LearnedModel::mean(learned.clone())),
            ),
            (
                "learned bound",
                Box::new(LearnedModel::lower_bound(learned, 0.9).unwrap()),
            ),
            ("kr", Box::new(KernelRegressionModel::new(kr, 3))),
            ("gp mean", Box::new(GpDistanceModel::mean(gp.clone()))),
            (
                "gp bound",
                Box::new(GpDistanceModel::lower_bound(gp, 1.645).unwrap()),
            ),
        ];
        let q = vec![0.4, 0.3, -0.2];
        for (name, model) in &models {
            let (d, g) = model
                .distances_with_gradients(std::slice::from_ref(&q))
                .unwrap()
                .remove(0);
            assert!((d - model.distances(std::slice::from_ref(&q)).unwrap()[0]).abs() < 1e-9);
            let fd = central_difference(model.as_ref(), &q, 1e-5);
            for j in 0..3 {
                assert!(
                    (g[j] - fd[j]).abs() < 1e-4,
                    "{name}: joint {j}: {} vs {}",
                    g[j],
                    fd[j]
                );
            }
        }
        assert!(models[0].1.distances(&[vec![0.0; 2]]).is_err());
    }

    #[test]
    fn oracle_model_differentiates_its_readings() {
        let scene = scene();
        let exact = ExactModel::new(scene.clone());
        let silent = SimulatedOracle::new(scene.clone(), 0.0, 1, Duration::ZERO).unwrap();
        let model = OracleModel::new(Arc::new(silent), 3, 1, 1e-4).unwrap();
        let q = vec![0.4, 0.3, -0.2];
        let (d, g) = model
            .distances_with_gradients(std::slice::from_ref(&q))
            .unwrap()
            .remove(0);
        let (de, ge) = exact.distances_with_gradients(&[q]).unwrap().remove(0);
        assert!((d - de).abs() < 1e-12);
        for j in 0..3 {
            assert!(
                (g[j] - ge[j]).abs() < 1e-3,
                "joint {j}: {} vs {}",
                g[j],
                ge[j]
            );
        }
        let noisy = SimulatedOracle::new(scene, 0.05, 1, Duration::ZERO).unwrap();
        assert!(OracleModel::new(Arc::new(noisy), 3, 0, 0.1).is_err());
    }
}
