//! Answering a query batch from one model version: the model, the hybrid, the oracle or the
//! exact geometry, with optional gradients.
//!
//! Gradients (`gradient: true`): model answers get the analytic gradient of the posterior
//! mean (`gradient`) and of the calibrated lower bound at the request's confidence
//! (`lower_bound_gradient`, as [`Model::lower_bounds_with_gradients`]); oracle and exact answers
//! get the geometric gradient of the signed distance when the oracle is simulated, and the
//! model's mean gradient (the best estimate available) when the oracle is a remote sensor,
//! which gives no gradients. Their lower bound is the distance minus a constant
//! (`z noise_std / sqrt(oracle_samples)`, or 0 for exact answers), so its gradient is the
//! same.
//!
//! [`Model::lower_bounds_with_gradients`]: clearance_core::model::Model::lower_bounds_with_gradients

use super::{Environment, RegistryError, Result, Runtime};
use clearance_api::query::{QueryAnswer, QueryMode, QueryRequest, MAX_ORACLE_SAMPLES};
use clearance_core::cancel::Cancel;
use clearance_core::hybrid::{self, Answers, HybridPolicy, Source};
use clearance_core::model::Model;
use clearance_core::oracle::Oracle;
use clearance_core::{CoreError, OracleError};
use rayon::prelude::*;

/// The environment's sensor, counting calls and failures in the metrics and logging failures:
/// the oracle every query mode and the training draw read through.
pub(crate) struct MeteredOracle<'a> {
    runtime: &'a Runtime,
}

impl<'a> MeteredOracle<'a> {
    /// The metered sensor of `runtime`.
    pub(crate) fn new(runtime: &'a Runtime) -> Self {
        Self { runtime }
    }
}

impl Oracle for MeteredOracle<'_> {
    fn read(
        &self,
        configurations: &[Vec<f64>],
        repeats: usize,
    ) -> std::result::Result<Vec<f64>, OracleError> {
        let kind = self.runtime.oracle_kind.as_str();
        metrics::counter!("clearance_oracle_calls_total", "oracle" => kind).increment(1);
        let started = std::time::Instant::now();
        let readings = self.runtime.oracle.read(configurations, repeats);
        metrics::histogram!("clearance_oracle_duration_seconds", "oracle" => kind)
            .record(started.elapsed().as_secs_f64());
        readings.inspect_err(|e| {
                let reason = match e {
                    OracleError::Timeout(_) => "timeout",
                    OracleError::Unavailable(_) => "unavailable",
                    OracleError::BadResponse(_) => "bad_response",
                    OracleError::Unsupported(_) => "unsupported",
                };
                metrics::counter!("clearance_oracle_failures_total", "oracle" => kind, "reason" => reason)
                    .increment(1);
                tracing::debug!(oracle = kind, error = %e, "oracle call failed");
            })
    }

    fn noise_std(&self) -> Option<f64> {
        self.runtime.oracle.noise_std()
    }

    fn exact(&self, configurations: &[Vec<f64>]) -> std::result::Result<Vec<f64>, OracleError> {
        self.runtime.oracle.exact(configurations)
    }
}

fn check_request(
    model: &Model,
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
    if request.self_distance {
        let pairs = model.robot().as_spatial().map(|r| r.self_pairs().len());
        let why = match pairs {
            None => {
                "self_distance needs a robot given by urdf (the planar arm has no \
                     self-collision model)"
            }
            Some(0) => "self_distance: this robot has no link pairs checked for self-collision",
            Some(_) => "",
        };
        if !why.is_empty() {
            return Err(RegistryError::InvalidArgument(why.into()));
        }
    }
    Ok((z, policy))
}

/// Maps a core error raised while answering a query.
fn query_error(e: CoreError) -> RegistryError {
    match e {
        CoreError::InvalidConfiguration(m) => RegistryError::InvalidConfiguration(m),
        CoreError::InvalidArgument(m) => RegistryError::InvalidArgument(m),
        CoreError::Oracle(o) => o.into(),
        CoreError::NotPositiveDefinite { .. } => RegistryError::Numerical(e.to_string()),
        CoreError::Cancelled => RegistryError::TimedOut,
        // a served model was validated when it was built: these are bugs, not client errors
        CoreError::InvalidRobot(_)
        | CoreError::InvalidObstacle { .. }
        | CoreError::InvalidHyperparameters(_)
        | CoreError::InvalidTrainingData(_) => RegistryError::Internal(e.to_string()),
    }
}

/// One gradient per configuration (joint-space vectors).
type Gradients = Vec<Vec<f64>>;

/// Gradients of the answers' distances and of their lower bounds: for model answers the
/// model's mean gradient and its lower bound's gradient at `confidence`; for oracle answers
/// the geometric gradient when the oracle is simulated, else the model's mean gradient (the
/// best estimate available: a remote sensor gives none), for both. One model pass
/// ([`Model::predict_with_gradients`]) over the configurations that need the model.
fn gradients(
    environment: &Environment,
    qs: &[Vec<f64>],
    source: &[Source],
    confidence: f64,
) -> Result<(Gradients, Gradients)> {
    let geometric = environment.runtime.oracle_kind == super::OracleKind::Simulated;
    let (by_geometry, by_model): (Vec<usize>, Vec<usize>) =
        (0..qs.len()).partition(|&i| geometric && source[i] == Source::Oracle);
    let mut out = vec![Vec::new(); qs.len()];
    let mut bound = vec![Vec::new(); qs.len()];
    if !by_model.is_empty() {
        let model_qs: Vec<Vec<f64>> = by_model.iter().map(|&i| qs[i].clone()).collect();
        let (_, model) = environment
            .model
            .predict_with_gradients(&model_qs, confidence)
            .map_err(query_error)?;
        for ((i, mean), lower) in by_model.into_iter().zip(model.mean).zip(model.lower_bound) {
            bound[i] = if source[i] == Source::Model {
                lower
            } else {
                mean.clone()
            };
            out[i] = mean;
        }
    }
    let scene = &environment.runtime.scene;
    let geometry: Vec<Vec<f64>> = by_geometry
        .par_iter()
        .with_min_len(16)
        .map(|&i| scene.signed_distance_gradient(&qs[i]).1)
        .collect();
    for (i, g) in by_geometry.into_iter().zip(geometry) {
        bound[i] = g.clone();
        out[i] = g;
    }
    Ok((out, bound))
}

/// Configurations answered between two looks at the query's cancellation flag: a query
/// whose caller went away (its request timed out, the client left) stops within one such
/// slice. Slicing changes no answer beyond the rounding batching has anyway (the GP's
/// standard deviations come from one triangular solve per chunk of rows).
pub const QUERY_SLICE: usize = 256;

/// Answers `request` from `environment` (blocking; the maths runs on rayon), in slices of
/// [`QUERY_SLICE`] configurations, stopping with `TimedOut` once `cancel` is raised. The
/// model, the hybrid and the oracle answers all come from [`hybrid`]; gradients follow the
/// source of each answer.
pub fn answer(
    environment: &Environment,
    request: &QueryRequest,
    max_batch: usize,
    cancel: &Cancel,
) -> Result<QueryAnswer> {
    let (z, policy) = check_request(&environment.model, request, max_batch)?;
    let n = request.configurations.len();
    let mut whole = Answers {
        distance: Vec::with_capacity(n),
        std: Vec::with_capacity(n),
        lower_bound: Vec::with_capacity(n),
        source: Vec::with_capacity(n),
    };
    let (mut gradient, mut lower_bound_gradient) = (Vec::new(), Vec::new());
    let mut self_distance = Vec::new();
    for qs in request.configurations.chunks(QUERY_SLICE) {
        if cancel.is_cancelled() {
            return Err(RegistryError::TimedOut);
        }
        let (answers, gradients) = answer_slice(environment, request, qs, z, &policy)?;
        if request.self_distance {
            let scene = &environment.runtime.scene;
            self_distance.extend(scene.self_distances(qs).unwrap_or_default());
        }
        whole.distance.extend(answers.distance);
        whole.std.extend(answers.std);
        whole.lower_bound.extend(answers.lower_bound);
        whole.source.extend(answers.source);
        if let Some((g, b)) = gradients {
            gradient.extend(g);
            lower_bound_gradient.extend(b);
        }
    }
    count_sources(request.mode, &whole.source);
    let gradients = request.gradient;
    Ok(QueryAnswer {
        model_version: environment.model_version,
        distance: whole.distance,
        std: whole.std,
        lower_bound: whole.lower_bound,
        source: whole.source,
        gradient: gradients.then_some(gradient),
        lower_bound_gradient: gradients.then_some(lower_bound_gradient),
        self_distance: request.self_distance.then_some(self_distance),
    })
}

/// The answers (and, when asked, gradients) of one slice `qs` of the request.
fn answer_slice(
    environment: &Environment,
    request: &QueryRequest,
    qs: &[Vec<f64>],
    z: f64,
    policy: &HybridPolicy,
) -> Result<(Answers, Option<(Gradients, Gradients)>)> {
    let model = &environment.model;
    let oracle = MeteredOracle::new(&environment.runtime);
    if request.mode == QueryMode::Model && request.gradient {
        // every answer is the model's: answers and gradients from one pass
        let (estimates, gradients) = model
            .predict_with_gradients(qs, policy.confidence)
            .map_err(query_error)?;
        let gradients = (gradients.mean, gradients.lower_bound);
        return Ok((hybrid::model_answers(estimates), Some(gradients)));
    }
    let answers = match request.mode {
        QueryMode::Model => {
            hybrid::model_answers(model.predict(qs, policy.confidence).map_err(query_error)?)
        }
        QueryMode::Hybrid => hybrid::answer(model, &oracle, qs, policy).map_err(query_error)?,
        QueryMode::Oracle => {
            hybrid::oracle_answers(&oracle, qs, policy.oracle_samples, z).map_err(query_error)?
        }
        QueryMode::Exact => hybrid::exact_answers(&oracle, qs).map_err(query_error)?,
    };
    let gradients = if request.gradient {
        Some(gradients(
            environment,
            qs,
            &answers.source,
            request.confidence,
        )?)
    } else {
        None
    };
    Ok((answers, gradients))
}

/// Counts the answers by who gave them (metrics).
fn count_sources(mode: QueryMode, source: &[Source]) {
    let from_model = source.iter().filter(|s| **s == Source::Model).count();
    let from_oracle = source.len() - from_model;
    if from_model > 0 {
        metrics::counter!("clearance_configurations_answered_total", "source" => "model")
            .increment(from_model as u64);
    }
    if from_oracle > 0 {
        let source = if mode == QueryMode::Exact {
            "exact"
        } else {
            "oracle"
        };
        metrics::counter!("clearance_configurations_answered_total", "source" => source)
            .increment(from_oracle as u64);
    }
}
