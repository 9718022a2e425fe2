//! Answering a query batch from one model version: the model, the hybrid, the oracle or the
//! exact geometry, with optional gradients.
//!
//! Gradients (`gradient: true`): model answers get the analytic gradient of the posterior
//! mean; oracle and exact answers get the geometric gradient of the signed distance when the
//! oracle is simulated, and the model's mean gradient (the best estimate available) when the
//! oracle is a remote sensor, which gives no gradients.

use super::{Environment, RegistryError, Result, Runtime};
use clearance_core::gp::GpModel;
use clearance_core::hybrid::{self, Answers, HybridPolicy, Source};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The most oracle readings averaged per configuration.
pub const MAX_ORACLE_SAMPLES: usize = 1000;

/// Who answers a query.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QueryMode {
    /// The posterior for every configuration.
    #[default]
    Model,
    /// The model where its lower bound clears the threshold, the oracle elsewhere.
    Hybrid,
    /// Averaged oracle readings for every configuration.
    Oracle,
    /// The noise-free geometric distance (simulated oracle only).
    Exact,
}

/// `POST .../query`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QueryRequest {
    /// The configurations, each of length `dof`.
    pub configurations: Vec<Vec<f64>>,
    /// Who answers (default `model`).
    #[serde(default)]
    pub mode: QueryMode,
    /// One-sided confidence of the lower bound, in `(0, 1)` (default 0.95).
    #[serde(default = "default_confidence")]
    pub confidence: f64,
    /// Hybrid threshold on the lower bound (default 0).
    #[serde(default)]
    pub threshold: f64,
    /// Readings averaged per oracle answer (default 5).
    #[serde(default = "default_oracle_samples")]
    pub oracle_samples: usize,
    /// Add the gradient of `distance` per configuration.
    #[serde(default)]
    pub gradient: bool,
}

fn default_confidence() -> f64 {
    0.95
}

fn default_oracle_samples() -> usize {
    5
}

/// Columnar answers, one entry per configuration, from one model version.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct QueryAnswer {
    /// The model version every answer came from.
    pub model_version: u64,
    /// Distance estimates.
    pub distance: Vec<f64>,
    /// Their standard deviations.
    pub std: Vec<f64>,
    /// `distance - z * std`.
    pub lower_bound: Vec<f64>,
    /// `model` or `oracle` per configuration.
    pub source: Vec<Source>,
    /// Gradient of `distance` with respect to the joint angles, when asked for.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub gradient: Option<Vec<Vec<f64>>>,
}

/// Reads the environment's oracle (blocking), counting calls and failures.
pub(crate) fn read_oracle(
    runtime: &Runtime,
    configurations: &[Vec<f64>],
    repeats: usize,
) -> Result<Vec<f64>> {
    let kind = runtime.oracle_kind.as_str();
    metrics::counter!("clearance_oracle_calls_total", "oracle" => kind).increment(1);
    runtime.oracle.read(configurations, repeats).map_err(|e| {
        let reason = match &e {
            clearance_core::OracleError::Timeout(_) => "timeout",
            clearance_core::OracleError::Unavailable(_) => "unavailable",
            clearance_core::OracleError::BadResponse(_) => "bad_response",
            clearance_core::OracleError::Unsupported(_) => "unsupported",
        };
        metrics::counter!("clearance_oracle_failures_total", "oracle" => kind, "reason" => reason)
            .increment(1);
        tracing::warn!(oracle = kind, error = %e, "oracle call failed");
        e.into()
    })
}

fn check_request(
    model: &GpModel,
    request: &QueryRequest,
    max_batch: usize,
) -> Result<(f64, HybridPolicy)> {
    let n = request.configurations.len();
    if n == 0 {
        return Err(RegistryError::InvalidConfiguration(
            "configurations must hold at least one configuration".into(),
        ));
    }
    if n > max_batch {
        return Err(RegistryError::BatchTooLarge {
            got: n,
            max: max_batch,
        });
    }
    if request.oracle_samples > MAX_ORACLE_SAMPLES {
        return Err(RegistryError::InvalidArgument(format!(
            "oracle_samples must be at most {MAX_ORACLE_SAMPLES}, got {}",
            request.oracle_samples
        )));
    }
    let policy = HybridPolicy {
        confidence: request.confidence,
        threshold: request.threshold,
        oracle_samples: request.oracle_samples,
    };
    let z = policy
        .validate()
        .map_err(|e| RegistryError::InvalidArgument(e.to_string()))?;
    model
        .check_configurations(&request.configurations)
        .map_err(|e| match e {
            clearance_core::CoreError::InvalidConfiguration(m) => {
                RegistryError::InvalidConfiguration(m)
            }
            e => RegistryError::InvalidConfiguration(e.to_string()),
        })?;
    Ok((z, policy))
}

/// Gradients of oracle-answered distances: geometric for a simulated oracle, the model's mean
/// gradient for a remote one.
fn oracle_gradients(environment: &Environment, configurations: &[Vec<f64>]) -> Vec<Vec<f64>> {
    match environment.runtime.oracle_kind {
        super::OracleKind::Simulated => {
            let scene = &environment.runtime.scene;
            configurations
                .par_iter()
                .with_min_len(16)
                .map(|q| scene.signed_distance_gradient(q).1)
                .collect()
        }
        super::OracleKind::Http => environment.model.mean_gradients(configurations),
    }
}

/// Answers `request` from `environment` (blocking; the maths runs on rayon).
pub fn answer(
    environment: &Environment,
    request: &QueryRequest,
    max_batch: usize,
) -> Result<QueryAnswer> {
    let model = &environment.model;
    let runtime = &environment.runtime;
    let qs = &request.configurations;
    let (z, policy) = check_request(model, request, max_batch)?;
    let (answers, gradient) = match request.mode {
        QueryMode::Model => {
            let answers = hybrid::model_answers(model.predict(qs), z);
            let gradient = request.gradient.then(|| model.mean_gradients(qs));
            (answers, gradient)
        }
        QueryMode::Hybrid => {
            let prediction = model.predict(qs);
            let fallbacks = hybrid::fallbacks(&prediction, z, policy.threshold);
            let mut answers = hybrid::model_answers(prediction, z);
            let fallback_qs: Vec<Vec<f64>> = fallbacks.iter().map(|&i| qs[i].clone()).collect();
            if !fallback_qs.is_empty() {
                let readings = read_oracle(runtime, &fallback_qs, policy.oracle_samples)?;
                let s = hybrid::reading_std(runtime.oracle.as_ref(), policy.oracle_samples);
                hybrid::merge_oracle(&mut answers, &fallbacks, &readings, s, z);
            }
            let gradient = request.gradient.then(|| {
                let model_idx: Vec<usize> = (0..qs.len())
                    .filter(|&i| answers.source[i] == Source::Model)
                    .collect();
                let model_qs: Vec<Vec<f64>> = model_idx.iter().map(|&i| qs[i].clone()).collect();
                let mut gradient = vec![Vec::new(); qs.len()];
                for (i, g) in model_idx.into_iter().zip(model.mean_gradients(&model_qs)) {
                    gradient[i] = g;
                }
                for (&i, g) in fallbacks
                    .iter()
                    .zip(oracle_gradients(environment, &fallback_qs))
                {
                    gradient[i] = g;
                }
                gradient
            });
            (answers, gradient)
        }
        QueryMode::Oracle => {
            let readings = read_oracle(runtime, qs, policy.oracle_samples)?;
            let s = hybrid::reading_std(runtime.oracle.as_ref(), policy.oracle_samples);
            let n = readings.len();
            let answers = Answers {
                lower_bound: readings.iter().map(|r| r - z * s).collect(),
                distance: readings,
                std: vec![s; n],
                source: vec![Source::Oracle; n],
            };
            let gradient = request.gradient.then(|| oracle_gradients(environment, qs));
            (answers, gradient)
        }
        QueryMode::Exact => {
            let distance = runtime.oracle.exact(qs)?;
            let n = distance.len();
            let answers = Answers {
                lower_bound: distance.clone(),
                distance,
                std: vec![0.0; n],
                source: vec![Source::Oracle; n],
            };
            let gradient = request.gradient.then(|| oracle_gradients(environment, qs));
            (answers, gradient)
        }
    };
    let from_model = answers
        .source
        .iter()
        .filter(|s| **s == Source::Model)
        .count();
    let from_oracle = answers.source.len() - from_model;
    if from_model > 0 {
        metrics::counter!("clearance_configurations_answered_total", "source" => "model")
            .increment(from_model as u64);
    }
    if from_oracle > 0 {
        let source = if request.mode == QueryMode::Exact {
            "exact"
        } else {
            "oracle"
        };
        metrics::counter!("clearance_configurations_answered_total", "source" => source)
            .increment(from_oracle as u64);
    }
    Ok(QueryAnswer {
        model_version: environment.model_version,
        distance: answers.distance,
        std: answers.std,
        lower_bound: answers.lower_bound,
        source: answers.source,
        gradient,
    })
}
