//! Answering a query batch from one model version: the model, the hybrid, the oracle or the
//! exact geometry, with optional gradients.
//!
//! Gradients (`gradient: true`): model answers get the analytic gradient of the posterior
//! mean; oracle and exact answers get the geometric gradient of the signed distance when the
//! oracle is simulated, and the model's mean gradient (the best estimate available) when the
//! oracle is a remote sensor, which gives no gradients.

use super::{Environment, RegistryError, Result, Runtime};
use clearance_api::query::{QueryAnswer, QueryMode, QueryRequest, MAX_ORACLE_SAMPLES};
use clearance_core::gp::GpModel;
use clearance_core::hybrid::{self, Answers, HybridPolicy, Source};
use clearance_core::CoreError;
use rayon::prelude::*;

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
    let z = policy.validate().map_err(query_error)?;
    model
        .check_configurations(&request.configurations)
        .map_err(query_error)?;
    Ok((z, policy))
}

/// Maps a core error raised while answering a query.
fn query_error(e: CoreError) -> RegistryError {
    match e {
        CoreError::InvalidConfiguration(m) => RegistryError::InvalidConfiguration(m),
        CoreError::InvalidArgument(m) => RegistryError::InvalidArgument(m),
        CoreError::Oracle(o) => o.into(),
        CoreError::NotPositiveDefinite { .. } => RegistryError::Numerical(e.to_string()),
        // a served model was validated when it was built: these are bugs, not client errors
        CoreError::InvalidRobot(_)
        | CoreError::InvalidObstacle { .. }
        | CoreError::InvalidHyperparameters(_)
        | CoreError::InvalidTrainingData(_) => RegistryError::Internal(e.to_string()),
    }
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
