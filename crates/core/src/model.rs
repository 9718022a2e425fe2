//! The trained distance model of an environment, whatever its kind, behind one interface: the
//! calibrated answers the hybrid, the planners and the service use.
//!
//! Every kind answers a batch with a mean, a spread (`std`) and a **lower bound** at a given
//! one-sided confidence; the lower bound is the number that is calibrated, and the hybrid
//! decides on it alone. For the GP the bound is `mean - z std` with `z = Phi^-1(confidence)`;
//! for the workspace field it is the mean minus a cross-conformal quantile of out-of-fold
//! residuals, and its `std` is a descriptive spread; so callers never rebuild the bound from
//! `std`.

use crate::cancel::Cancel;
use crate::error::CoreError;
use crate::error::Result;
use crate::field::FieldModel;
use crate::gp::GpModel;
use crate::robot::Robot;
use crate::sampling::SampleWeights;
use statrs::distribution::{ContinuousCDF, Normal};
use std::sync::Arc;

/// `Phi^-1(confidence)` for a one-sided bound; `confidence` must lie in `(0, 1)`.
pub fn z_for_confidence(confidence: f64) -> Result<f64> {
    if !(confidence > 0.0 && confidence < 1.0) {
        return Err(CoreError::InvalidArgument(format!(
            "confidence must lie strictly between 0 and 1, got {confidence}"
        )));
    }
    let normal = Normal::new(0.0, 1.0).expect("standard normal");
    Ok(normal.inverse_cdf(confidence))
}

/// Which family a model belongs to (`model.kind` in the API).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum ModelKind {
    /// An exact Gaussian process over configurations (the paper's model).
    #[default]
    Gp,
    /// A workspace field: a learned distance field of the obstacles in the plane, evaluated
    /// over points on the links (see [`crate::field`]).
    Field,
}

impl ModelKind {
    /// The name used in the API and in metrics.
    pub fn as_str(self) -> &'static str {
        match self {
            ModelKind::Gp => "gp",
            ModelKind::Field => "field",
        }
    }
}

/// Batched answers of a model at one confidence, one entry per configuration.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Estimates {
    /// The distance estimate.
    pub mean: Vec<f64>,
    /// Its spread (for the GP: the calibrated predictive standard deviation).
    pub std: Vec<f64>,
    /// The calibrated lower bound at the asked confidence.
    pub lower_bound: Vec<f64>,
}

/// The gradients of a batch's answers with respect to the joint angles, one entry per
/// configuration (see [`Model::predict_with_gradients`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EstimateGradients {
    /// The gradient of the mean.
    pub mean: Vec<Vec<f64>>,
    /// The gradient of the lower bound at the asked confidence.
    pub lower_bound: Vec<Vec<f64>>,
}

/// What the hybrid needs of a trained model: its calibrated answers for a batch.
pub trait Estimator: Send + Sync {
    /// Checks that every configuration has one finite angle per joint.
    fn check_configurations(&self, configurations: &[Vec<f64>]) -> Result<()>;

    /// Mean, spread and the calibrated lower bound at `confidence` (in `(0, 1)`).
    fn estimate(&self, configurations: &[Vec<f64>], confidence: f64) -> Result<Estimates>;
}

impl Estimator for GpModel {
    fn check_configurations(&self, configurations: &[Vec<f64>]) -> Result<()> {
        GpModel::check_configurations(self, configurations)
    }

    fn estimate(&self, configurations: &[Vec<f64>], confidence: f64) -> Result<Estimates> {
        let z = z_for_confidence(confidence)?;
        let p = self.predict(configurations);
        let lower_bound = p.mean.iter().zip(&p.std).map(|(m, s)| m - z * s).collect();
        Ok(Estimates {
            mean: p.mean,
            std: p.std,
            lower_bound,
        })
    }
}

impl Estimator for Model {
    fn check_configurations(&self, configurations: &[Vec<f64>]) -> Result<()> {
        Model::check_configurations(self, configurations)
    }

    fn estimate(&self, configurations: &[Vec<f64>], confidence: f64) -> Result<Estimates> {
        self.predict(configurations, confidence)
    }
}

impl<E: Estimator + ?Sized> Estimator for Arc<E> {
    fn check_configurations(&self, configurations: &[Vec<f64>]) -> Result<()> {
        (**self).check_configurations(configurations)
    }

    fn estimate(&self, configurations: &[Vec<f64>], confidence: f64) -> Result<Estimates> {
        (**self).estimate(configurations, confidence)
    }
}

/// A trained model of the distance to collision. Immutable; [`Model::append`] returns the next
/// version.
///
/// The variants differ in size; a model is held behind an `Arc` and built once per version, so
/// boxing the larger one would only add an indirection to every query.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Model {
    /// A GP over configurations.
    Gp(GpModel),
    /// A workspace field with a cross-conformal lower bound.
    Field(FieldModel),
}

impl From<FieldModel> for Model {
    fn from(field: FieldModel) -> Self {
        Model::Field(field)
    }
}

impl Estimator for FieldModel {
    fn check_configurations(&self, configurations: &[Vec<f64>]) -> Result<()> {
        FieldModel::check_configurations(self, configurations)
    }

    fn estimate(&self, configurations: &[Vec<f64>], confidence: f64) -> Result<Estimates> {
        let p = self.predict(configurations, confidence)?;
        Ok(Estimates {
            mean: p.mean,
            std: p.std,
            lower_bound: p.lower_bound,
        })
    }
}

impl From<GpModel> for Model {
    fn from(gp: GpModel) -> Self {
        Model::Gp(gp)
    }
}

impl Model {
    /// The model's family.
    pub fn kind(&self) -> ModelKind {
        match self {
            Model::Gp(_) => ModelKind::Gp,
            Model::Field(_) => ModelKind::Field,
        }
    }

    /// The robot it models (a cheap clone of its pointer).
    pub fn robot(&self) -> Robot {
        match self {
            Model::Gp(gp) => gp.robot().clone(),
            Model::Field(field) => Robot::Planar(field.arm().clone()),
        }
    }

    /// Whether the model has a lower bound at `confidence`: the GP's Gaussian bound exists at
    /// every confidence in `(0, 1)`, the field's conformal bound only where it has enough
    /// calibration residuals ([`crate::field::residuals_needed`]).
    pub fn bounds_at(&self, confidence: f64) -> bool {
        if !(confidence > 0.0 && confidence < 1.0) {
            return false;
        }
        match self {
            Model::Gp(_) => true,
            Model::Field(field) => {
                field.calibration_len() >= crate::field::residuals_needed(confidence)
            }
        }
    }

    /// Training-set size.
    pub fn len(&self) -> usize {
        match self {
            Model::Gp(gp) => gp.len(),
            Model::Field(field) => field.len(),
        }
    }

    /// Whether the training set is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The training configurations, oldest first.
    pub fn configurations(&self) -> &[Vec<f64>] {
        match self {
            Model::Gp(gp) => gp.configurations(),
            Model::Field(field) => field.configurations(),
        }
    }

    /// The training labels, in the order of [`Model::configurations`].
    pub fn distances(&self) -> &[f64] {
        match self {
            Model::Gp(gp) => gp.distances(),
            Model::Field(field) => field.distances(),
        }
    }

    /// Checks that every configuration has one finite angle per joint.
    pub fn check_configurations(&self, configurations: &[Vec<f64>]) -> Result<()> {
        match self {
            Model::Gp(gp) => gp.check_configurations(configurations),
            Model::Field(field) => field.check_configurations(configurations),
        }
    }

    /// The distance estimates alone (cheaper than [`Model::predict`] for the GP).
    pub fn predict_mean(&self, configurations: &[Vec<f64>]) -> Vec<f64> {
        match self {
            Model::Gp(gp) => gp.predict_mean(configurations),
            Model::Field(field) => field.predict_mean(configurations),
        }
    }

    /// Mean, spread and the calibrated lower bound at `confidence` (in `(0, 1)`).
    pub fn predict(&self, configurations: &[Vec<f64>], confidence: f64) -> Result<Estimates> {
        match self {
            Model::Gp(gp) => gp.estimate(configurations, confidence),
            Model::Field(field) => field.estimate(configurations, confidence),
        }
    }

    /// Whether each configuration's lower bound at `confidence` is at least `bound` and its
    /// mean at least `mean` (`f64::NEG_INFINITY`: no condition on it): the answer of comparing
    /// [`Model::predict`]'s, which the GP gives for less, computing the spread only where the
    /// mean leaves the answer open ([`GpModel::clears`]).
    pub fn clears(
        &self,
        configurations: &[Vec<f64>],
        confidence: f64,
        bound: f64,
        mean: f64,
    ) -> Result<Vec<bool>> {
        match self {
            Model::Gp(gp) => {
                let z = z_for_confidence(confidence)?;
                Ok(gp.clears(configurations, crate::gp::Clearance { z, bound, mean }))
            }
            Model::Field(field) => {
                let e = field.estimate(configurations, confidence)?;
                Ok(e.lower_bound
                    .iter()
                    .zip(&e.mean)
                    .map(|(l, m)| *l >= bound && *m >= mean)
                    .collect())
            }
        }
    }

    /// The gradient of the mean with respect to the joint angles, per configuration.
    pub fn mean_gradients(&self, configurations: &[Vec<f64>]) -> Vec<Vec<f64>> {
        match self {
            Model::Gp(gp) => gp.mean_gradients(configurations),
            Model::Field(field) => field.mean_gradients(configurations),
        }
    }

    /// The lower bound at `confidence` and its gradient with respect to the joint angles, per
    /// configuration.
    pub fn lower_bounds_with_gradients(
        &self,
        configurations: &[Vec<f64>],
        confidence: f64,
    ) -> Result<Vec<(f64, Vec<f64>)>> {
        let (estimates, gradients) = self.predict_with_gradients(configurations, confidence)?;
        Ok(estimates
            .lower_bound
            .into_iter()
            .zip(gradients.lower_bound)
            .collect())
    }

    /// [`Model::predict`] together with the gradients of the mean ([`Model::mean_gradients`])
    /// and of the lower bound ([`Model::lower_bounds_with_gradients`]), in one pass: what a
    /// query with gradients needs. Configurations are not checked for the GP (see
    /// [`Model::check_configurations`]).
    pub fn predict_with_gradients(
        &self,
        configurations: &[Vec<f64>],
        confidence: f64,
    ) -> Result<(Estimates, EstimateGradients)> {
        match self {
            Model::Gp(gp) => {
                let z = z_for_confidence(confidence)?;
                let b = configurations.len();
                let mut estimates = Estimates {
                    mean: Vec::with_capacity(b),
                    std: Vec::with_capacity(b),
                    lower_bound: Vec::with_capacity(b),
                };
                let mut gradients = EstimateGradients {
                    mean: Vec::with_capacity(b),
                    lower_bound: Vec::with_capacity(b),
                };
                for p in gp.predict_points(configurations) {
                    estimates.mean.push(p.mean);
                    estimates.std.push(p.std);
                    estimates.lower_bound.push(p.lower_bound(z));
                    gradients.lower_bound.push(p.lower_bound_gradient(z));
                    gradients.mean.push(p.mean_gradient);
                }
                Ok((estimates, gradients))
            }
            Model::Field(field) => {
                let (p, gradients) = field.predict_with_gradients(configurations, confidence)?;
                let estimates = Estimates {
                    mean: p.mean,
                    std: p.std,
                    lower_bound: p.lower_bound,
                };
                Ok((estimates, gradients))
            }
        }
    }

    /// The next version with `configurations` and `distances` appended, keeping the newest
    /// `max_samples` when given (hyperparameters and calibration as now).
    pub fn append(
        &self,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        max_samples: Option<usize>,
    ) -> Result<Model> {
        self.append_cancellable(configurations, distances, max_samples, &Cancel::new())
    }

    /// [`Self::append`], stopping with [`CoreError::Cancelled`] soon after `cancel` is raised.
    pub fn append_cancellable(
        &self,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        max_samples: Option<usize>,
        cancel: &Cancel,
    ) -> Result<Model> {
        match self {
            Model::Gp(gp) => Ok(Model::Gp(gp.append_cancellable(
                configurations,
                distances,
                max_samples,
                Some(cancel),
            )?)),
            Model::Field(field) => Ok(Model::Field(field.append_cancellable(
                configurations,
                distances,
                max_samples,
                cancel,
            )?)),
        }
    }

    /// [`Model::append`] with what is known of each new sample: a GP gives label `i` the
    /// noise of `weights.readings[i]` averaged readings (its calibration is kept); a field gives
    /// a calibration residual only to the samples with `weights.calibrate[i]` (its
    /// least-squares fit weighs every label alike: it has no noise model). Stops with
    /// [`CoreError::Cancelled`] soon after `cancel` is raised.
    pub fn append_weighted(
        &self,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        weights: &SampleWeights,
        max_samples: Option<usize>,
        cancel: &Cancel,
    ) -> Result<Model> {
        weights.check(distances.len())?;
        match self {
            Model::Gp(gp) => Ok(Model::Gp(gp.append_weighted(
                configurations,
                distances,
                &weights.readings,
                max_samples,
                Some(cancel),
            )?)),
            Model::Field(field) => Ok(Model::Field(field.append_masked(
                configurations,
                distances,
                &weights.calibrate,
                max_samples,
                cancel,
            )?)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Obstacle, Scene};
    use crate::gp::Hyperparameters;
    use crate::kernel::KernelKind;
    use crate::robot::Arm;
    use crate::sampling::uniform_configurations;

    /// `n` exact labels of a `dof`-link arm with a square obstacle at `centre`, and a GP (FK)
    /// with fixed hyperparameters on them.
    fn labelled(
        dof: usize,
        centre: [f64; 2],
        n: usize,
        seed: u64,
    ) -> (Arc<Arm>, Vec<Vec<f64>>, Vec<f64>, GpModel) {
        let arm = Arc::new(Arm::uniform(dof, 1.0, 0.2).unwrap());
        let square = Obstacle::rectangle(0, centre, [0.3, 0.3]).unwrap();
        let scene = Scene::new((*arm).clone(), vec![square]);
        let qs = uniform_configurations(&arm, n, seed);
        let ys: Vec<f64> = qs.iter().map(|q| scene.signed_distance(q)).collect();
        let h = Hyperparameters {
            gamma: 1.0,
            amplitude: 1.0,
            noise_std: 0.05,
            mean: 1.0,
        };
        let gp = GpModel::fit(arm.clone(), KernelKind::Fk, h, qs.clone(), ys.clone()).unwrap();
        (arm, qs, ys, gp)
    }

    #[test]
    fn the_gp_bound_is_mean_minus_z_std_and_its_gradient_matches_differences() {
        let (_, _, _, gp) = labelled(2, [2.5, 0.0], 60, 3);
        let model = Model::from(gp);
        let q = vec![vec![0.3, -0.4]];
        let e = model.predict(&q, 0.95).unwrap();
        assert!((e.lower_bound[0] - (e.mean[0] - 1.6448536269514722 * e.std[0])).abs() < 1e-12);
        let (lb, g) = model
            .lower_bounds_with_gradients(&q, 0.95)
            .unwrap()
            .remove(0);
        assert!((lb - e.lower_bound[0]).abs() < 1e-9);
        for j in 0..2 {
            let (mut a, mut b) = (q[0].clone(), q[0].clone());
            a[j] += 1e-6;
            b[j] -= 1e-6;
            let fa = model.predict(&[a], 0.95).unwrap().lower_bound[0];
            let fb = model.predict(&[b], 0.95).unwrap().lower_bound[0];
            let fd = (fa - fb) / 2e-6;
            assert!(
                (fd - g[j]).abs() < 1e-5 * (1.0 + fd.abs()),
                "{j}: {fd} vs {}",
                g[j]
            );
        }
        assert!(model.predict(&q, 1.0).is_err());
        assert_eq!(model.kind().as_str(), "gp");
    }

    #[test]
    fn one_pass_with_gradients_agrees_with_the_separate_answers_for_both_kinds() {
        let (arm, qs, ys, gp) = labelled(3, [2.0, 0.5], 150, 5);
        let settings = crate::field::FieldSettings {
            smoothing: Some(5e-5),
            ..Default::default()
        };
        let field = FieldModel::fit(arm.clone(), &settings, qs, ys).unwrap();
        // more probes than one chunk, so the batched paths split them
        let probes = uniform_configurations(&arm, 300, 9);
        for model in [Model::from(gp), Model::from(field)] {
            let (e, g) = model.predict_with_gradients(&probes, 0.9).unwrap();
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * (1.0 + b.abs());
            let separate = model.predict(&probes, 0.9).unwrap();
            let bounds = model.lower_bounds_with_gradients(&probes, 0.9).unwrap();
            let means = model.mean_gradients(&probes);
            assert_eq!(e.mean.len(), probes.len());
            for i in 0..probes.len() {
                assert!(
                    close(e.mean[i], separate.mean[i]),
                    "{:?} mean {i}",
                    model.kind()
                );
                assert!(
                    close(e.std[i], separate.std[i]),
                    "{:?} std {i}",
                    model.kind()
                );
                assert!(close(e.lower_bound[i], separate.lower_bound[i]));
                assert!(close(e.lower_bound[i], bounds[i].0));
                assert_eq!((g.mean[i].len(), g.lower_bound[i].len()), (3, 3));
                for (j, (a, b)) in g.mean[i].iter().zip(&means[i]).enumerate() {
                    assert!(close(*a, *b), "{:?} {i} {j}", model.kind());
                }
                for (a, b) in g.lower_bound[i].iter().zip(&bounds[i].1) {
                    assert!(close(*a, *b), "{:?} {i}", model.kind());
                }
            }
            assert!(model.predict_with_gradients(&probes, 1.0).is_err());
        }
    }
}
