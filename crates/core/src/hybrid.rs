//! The hybrid: answer from the model where its lower confidence bound is at least a threshold,
//! from averaged oracle readings elsewhere.
//!
//! A configuration is answered by the model when the model's calibrated lower bound at the
//! confidence `P` is at least the threshold (for the GP, `mean - z * std` with
//! `z = Phi^-1(P)`); otherwise the mean of `oracle_samples` readings is used, its standard
//! deviation is `noise_std / sqrt(oracle_samples)` when the sensor's noise is known and its
//! lower bound `mean - z * std`. All fallbacks of one batch go to the oracle in one call.
//! This module is the one place of that rule.

use crate::error::{CoreError, Result};
pub use crate::model::z_for_confidence;
use crate::model::{Estimates, Estimator};
use crate::oracle::Oracle;

/// Which source gave an answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum Source {
    /// The GP posterior.
    Model,
    /// Averaged oracle readings.
    Oracle,
}

impl Source {
    /// The name used in the API.
    pub fn as_str(self) -> &'static str {
        match self {
            Source::Model => "model",
            Source::Oracle => "oracle",
        }
    }
}

/// The rule that decides between the model and the oracle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HybridPolicy {
    /// The one-sided confidence `P` of the lower bound.
    pub confidence: f64,
    /// The model answers where its lower bound is at least this.
    pub threshold: f64,
    /// How many oracle readings are averaged per fallback (`N_d`).
    pub oracle_samples: usize,
}

impl Default for HybridPolicy {
    fn default() -> Self {
        Self {
            confidence: 0.95,
            threshold: 0.0,
            oracle_samples: 5,
        }
    }
}

impl HybridPolicy {
    /// Checks the confidence, the threshold and the number of readings.
    pub fn validate(&self) -> Result<f64> {
        if !self.threshold.is_finite() {
            return Err(CoreError::InvalidArgument(
                "threshold must be finite".into(),
            ));
        }
        if self.oracle_samples == 0 {
            return Err(CoreError::InvalidArgument(
                "oracle_samples must be at least 1".into(),
            ));
        }
        z_for_confidence(self.confidence)
    }
}

/// Answers for a batch, columnar, one entry per configuration.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Answers {
    /// The distance estimate.
    pub distance: Vec<f64>,
    /// Its standard deviation (model: calibrated predictive; oracle: `noise / sqrt(N_d)`, 0 when
    /// the noise is unknown).
    pub std: Vec<f64>,
    /// The calibrated lower bound (model answers: the model's own; oracle answers:
    /// `distance - z * std`).
    pub lower_bound: Vec<f64>,
    /// Who answered.
    pub source: Vec<Source>,
}

/// Indices of the configurations whose model lower bound falls below the threshold (a NaN
/// bound is not trusted either).
pub fn fallbacks(estimates: &Estimates, threshold: f64) -> Vec<usize> {
    estimates
        .lower_bound
        .iter()
        .enumerate()
        .filter(|(_, lb)| lb.partial_cmp(&&threshold).is_none_or(|o| o.is_lt()))
        .map(|(i, _)| i)
        .collect()
}

/// Model answers for every configuration.
pub fn model_answers(estimates: Estimates) -> Answers {
    Answers {
        source: vec![Source::Model; estimates.mean.len()],
        distance: estimates.mean,
        std: estimates.std,
        lower_bound: estimates.lower_bound,
    }
}

/// Replaces the answers at `indices` by oracle readings (`readings[k]` for `indices[k]`).
pub fn merge_oracle(
    answers: &mut Answers,
    indices: &[usize],
    readings: &[f64],
    reading_std: f64,
    z: f64,
) {
    for (&i, &r) in indices.iter().zip(readings) {
        answers.distance[i] = r;
        answers.std[i] = reading_std;
        answers.lower_bound[i] = r - z * reading_std;
        answers.source[i] = Source::Oracle;
    }
}

/// The standard deviation of the mean of `n` readings of a sensor.
pub fn reading_std(oracle: &dyn Oracle, n: usize) -> f64 {
    oracle
        .noise_std()
        .map_or(0.0, |s| s / (n.max(1) as f64).sqrt())
}

/// The hybrid answer for a batch: one model prediction, one oracle call for all fallbacks.
pub fn answer<E: Estimator + ?Sized>(
    model: &E,
    oracle: &dyn Oracle,
    configurations: &[Vec<f64>],
    policy: &HybridPolicy,
) -> Result<Answers> {
    let z = policy.validate()?;
    model.check_configurations(configurations)?;
    let estimates = model.estimate(configurations, policy.confidence)?;
    let indices = fallbacks(&estimates, policy.threshold);
    let mut answers = model_answers(estimates);
    if !indices.is_empty() {
        let qs: Vec<Vec<f64>> = indices.iter().map(|&i| configurations[i].clone()).collect();
        let readings = oracle.read(&qs, policy.oracle_samples)?;
        let s = reading_std(oracle, policy.oracle_samples);
        merge_oracle(&mut answers, &indices, &readings, s, z);
    }
    Ok(answers)
}

/// Oracle answers for every configuration (`mode: "oracle"`).
pub fn oracle_answers(
    oracle: &dyn Oracle,
    configurations: &[Vec<f64>],
    samples: usize,
    z: f64,
) -> Result<Answers> {
    let readings = oracle.read(configurations, samples)?;
    let s = reading_std(oracle, samples);
    let n = readings.len();
    Ok(Answers {
        lower_bound: readings.iter().map(|r| r - z * s).collect(),
        distance: readings,
        std: vec![s; n],
        source: vec![Source::Oracle; n],
    })
}

/// Noise-free answers for every configuration (`mode: "exact"`), where the oracle can give
/// them; their std is 0 and their lower bound the distance itself.
pub fn exact_answers(oracle: &dyn Oracle, configurations: &[Vec<f64>]) -> Result<Answers> {
    let distance = oracle.exact(configurations)?;
    let n = distance.len();
    Ok(Answers {
        lower_bound: distance.clone(),
        distance,
        std: vec![0.0; n],
        source: vec![Source::Oracle; n],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Obstacle, Scene};
    use crate::gp::{GpModel, Hyperparameters};
    use crate::kernel::KernelKind;
    use crate::oracle::SimulatedOracle;
    use crate::robot::Arm;
    use std::sync::Arc;
    use std::time::Duration;

    #[test]
    fn z_values() {
        assert!((z_for_confidence(0.95).unwrap() - 1.6448536).abs() < 1e-6);
        assert!((z_for_confidence(0.5).unwrap()).abs() < 1e-12);
        assert!(z_for_confidence(1.0).is_err());
        assert!(z_for_confidence(f64::NAN).is_err());
    }

    #[test]
    fn uncertain_configurations_go_to_the_oracle() {
        let arm = Arc::new(Arm::uniform(2, 1.0, 0.2).unwrap());
        let scene = Arc::new(Scene::new(
            (*arm).clone(),
            vec![Obstacle::rectangle(0, [3.0, 0.0], [0.5, 0.5]).unwrap()],
        ));
        let oracle = SimulatedOracle::new(scene.clone(), 0.01, 1, Duration::ZERO).unwrap();
        // samples only around q = (pi/2, 0): the model is sure there, unsure at q = 0
        let qs: Vec<Vec<f64>> = (0..30)
            .map(|i| vec![1.5 + 0.01 * i as f64, 0.02 * (i % 5) as f64])
            .collect();
        let ys: Vec<f64> = qs.iter().map(|q| scene.signed_distance(q)).collect();
        let h = Hyperparameters {
            gamma: 2.0,
            amplitude: 1.0,
            noise_std: 0.01,
            mean: 0.0,
        };
        let model = GpModel::fit(arm, KernelKind::Fk, h, qs, ys).unwrap();
        let batch = vec![vec![1.55, 0.04], vec![0.0, 0.0]];
        let a = answer(&model, &oracle, &batch, &HybridPolicy::default()).unwrap();
        assert_eq!(a.source, vec![Source::Model, Source::Oracle]);
        assert!(
            (a.distance[1] - 0.5).abs() < 0.05,
            "oracle reading {}",
            a.distance[1]
        );
        assert!((a.std[1] - 0.01 / 5f64.sqrt()).abs() < 1e-12);
        let bad = HybridPolicy {
            oracle_samples: 0,
            ..HybridPolicy::default()
        };
        assert!(answer(&model, &oracle, &batch, &bad).is_err());
    }
}
