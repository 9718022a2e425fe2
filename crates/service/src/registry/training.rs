//! How an environment's models are trained, for every model kind: the first model, appends and
//! refits of uploaded samples, the state a restart needs, and the rebuild from the store.
//!
//! Blocking and compute-heavy: called on blocking threads only.

use super::answer::MeteredOracle;
use super::{Environment, RegistryError, RegistryOptions, Result, Runtime};
use crate::store::{ModelState, SampleLedger, SampleOrigin, StoredEnvironment};
use clearance_api::query::SamplesRequest;
use clearance_api::spec::{SpecError, TrainingStrategy};
use clearance_core::active::{self, ActivePlan, TrainingSet};
use clearance_core::field::FieldModel;
use clearance_core::gp::{GpModel, Hyperparameters};
use clearance_core::model::{Model, ModelKind};
use clearance_core::oracle::Oracle;
use clearance_core::sampling::{uniform_configurations, SampleWeights};
use clearance_core::CoreError;
use std::sync::Arc;
use std::time::Instant;

/// Maps a core error raised while training on data that came from the client or its sensor.
pub(super) fn training_error(e: CoreError) -> RegistryError {
    match e {
        CoreError::NotPositiveDefinite { .. } => RegistryError::Numerical(e.to_string()),
        CoreError::Oracle(o) => o.into(),
        CoreError::InvalidTrainingData(m) | CoreError::InvalidConfiguration(m) => {
            RegistryError::InvalidSamples(m)
        }
        CoreError::InvalidHyperparameters(_) => SpecError::Value(e.to_string()).into(),
        CoreError::InvalidRobot(m) => SpecError::Robot(m).into(),
        CoreError::InvalidObstacle { index, reason } => {
            SpecError::Obstacle { index, reason }.into()
        }
        CoreError::InvalidArgument(m) => RegistryError::InvalidArgument(m),
        CoreError::Cancelled => RegistryError::TimedOut,
    }
}

/// Checks uploaded samples against the environment's arm: one distance per configuration,
/// within the scene's [`max_label`](clearance_core::geometry::Scene::max_label), each
/// configuration of the arm's length with bounded angles.
pub(super) fn check_samples(runtime: &Runtime, request: &SamplesRequest) -> Result<()> {
    let (n, m) = (request.configurations.len(), request.distances.len());
    if n == 0 {
        return Err(RegistryError::InvalidSamples(
            "at least one sample is needed".into(),
        ));
    }
    if n != m {
        return Err(RegistryError::InvalidSamples(format!(
            "{n} configurations but {m} distances"
        )));
    }
    for (i, q) in request.configurations.iter().enumerate() {
        runtime
            .arm
            .check_configuration(q)
            .map_err(|e| RegistryError::InvalidSamples(format!("configuration {i}: {e}")))?;
    }
    if let Some(i) = request.distances.iter().position(|d| !d.is_finite()) {
        return Err(RegistryError::InvalidSamples(format!(
            "distance {i} is not a finite number"
        )));
    }
    let bound = runtime.scene.max_label();
    if let Some(i) = request.distances.iter().position(|d| d.abs() > bound) {
        return Err(RegistryError::InvalidSamples(format!(
            "distance {i} ({}) is beyond +-{bound:.6}, the largest distance this arm can have \
             from these obstacles",
            request.distances[i]
        )));
    }
    Ok(())
}

fn record_fit(how: &'static str, started: Instant) {
    metrics::histogram!("clearance_fit_duration_seconds", "kind" => how)
        .record(started.elapsed().as_secs_f64());
}

/// Samples on their way into a model: configurations, labels and where they came from.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct NewSamples {
    /// Configurations, one per distance.
    pub configurations: Vec<Vec<f64>>,
    /// Their labels.
    pub distances: Vec<f64>,
    /// Their origins and reading counts.
    pub ledger: SampleLedger,
    /// Fit again on every kept sample rather than appending.
    pub refit: bool,
}

impl NewSamples {
    /// Samples a client uploaded (one reading each, calibrating).
    pub fn uploaded(request: SamplesRequest) -> Self {
        let n = request.distances.len();
        Self {
            configurations: request.configurations,
            distances: request.distances,
            ledger: SampleLedger::of(SampleOrigin::Uploaded, n),
            refit: request.refit,
        }
    }
}

/// The first model of a spec and its training set: the configurations of `training`
/// (uniform, or chosen by the active schedule) labelled by the sensor, then fitted.
pub(super) fn train(runtime: &Runtime, options: &RegistryOptions) -> Result<(Model, SampleLedger)> {
    let training = runtime.training;
    let oracle = MeteredOracle::new(runtime);
    let label = |qs: &[Vec<f64>]| oracle.read(qs, 1).map_err(CoreError::Oracle);
    match training.strategy {
        TrainingStrategy::Uniform => {
            let configurations =
                uniform_configurations(&runtime.arm, training.samples, training.seed);
            let distances = if configurations.is_empty() {
                vec![]
            } else {
                label(&configurations).map_err(training_error)?
            };
            let ledger = SampleLedger::of(SampleOrigin::Uniform, distances.len());
            let weights = ledger.weights();
            let model = initial(runtime, configurations, distances, &weights, options)?;
            Ok((model, ledger))
        }
        TrainingStrategy::Active => {
            let fit = |set: &TrainingSet| {
                initial(
                    runtime,
                    set.configurations.clone(),
                    set.distances.clone(),
                    &set.weights,
                    options,
                )
                .map_err(|e| match e {
                    RegistryError::TimedOut => CoreError::Cancelled,
                    e => CoreError::InvalidTrainingData(e.to_string()),
                })
            };
            let (model, set) = active::train(
                &runtime.arm,
                training.samples,
                training.seed,
                &ActivePlan::default(),
                &options.fit_options.cancel,
                label,
                fit,
            )
            .map_err(training_error)?;
            Ok((model, SampleLedger::from_weights(&set.weights)))
        }
    }
}

/// The first model of a training set: for a GP a search when the spec has no hyperparameters
/// and there are at least 3 samples, otherwise the given or default hyperparameters; the prior
/// without samples. For a field, a fit with the spec's settings (the smoothing cross-validated
/// unless given; without samples the constant field 0, which answers no bound until samples
/// arrive). Only samples with `weights.calibrate` give calibration residuals.
fn initial(
    runtime: &Runtime,
    configurations: Vec<Vec<f64>>,
    distances: Vec<f64>,
    weights: &SampleWeights,
    options: &RegistryOptions,
) -> Result<Model> {
    let started = Instant::now();
    let (model, how) = match runtime.kind {
        ModelKind::Gp => {
            if configurations.is_empty() {
                let hyper = runtime.default_hyperparameters();
                let model = GpModel::prior(runtime.arm.clone(), runtime.kernel, hyper);
                (model.map(Model::Gp), "prior")
            } else {
                let how = if runtime.hyperparameters.is_some() {
                    "fit"
                } else {
                    "fit_auto"
                };
                let hyper = runtime.hyperparameters;
                let model = fit_gp(runtime, configurations, distances, weights, options, hyper);
                (model.map(Model::Gp), how)
            }
        }
        ModelKind::Field => {
            let how = match (configurations.is_empty(), runtime.field_settings.smoothing) {
                (true, _) => "prior",
                (false, Some(_)) => "fit",
                (false, None) => "fit_auto",
            };
            let model = FieldModel::fit_masked(
                runtime.arm.clone(),
                &runtime.field_settings,
                configurations,
                distances,
                &weights.calibrate,
                &options.fit_options.cancel,
            )
            .map(Model::Field);
            (model, how)
        }
    };
    let model = model.map_err(training_error)?;
    record_fit(how, started);
    Ok(model)
}

/// The next model with `new` samples: appended incrementally, or (`refit`) fitted again on
/// every kept sample. Also gives the ledger of the kept samples and whether the new model was
/// built in one pass over all kept samples (a refit, or the oldest dropped), which makes them
/// one stored segment.
pub(super) fn append(
    current: &Environment,
    new: &NewSamples,
    options: &RegistryOptions,
) -> Result<(Model, SampleLedger, bool)> {
    let runtime = &current.runtime;
    let max = runtime.max_samples;
    let drops = current.model.len() + new.configurations.len() > max;
    let mut ledger = (*current.ledger).clone();
    ledger.extend(&new.ledger);
    ledger.keep_newest(max);
    let started = Instant::now();
    let (model, how) = if new.refit {
        let mut qs = current.model.configurations().to_vec();
        let mut ys = current.model.distances().to_vec();
        qs.extend(new.configurations.iter().cloned());
        ys.extend(&new.distances);
        let drop = qs.len().saturating_sub(max);
        let (qs, ys) = (qs.split_off(drop), ys.split_off(drop));
        let weights = ledger.weights();
        let model = match &*current.model {
            Model::Gp(_) => fit_gp(runtime, qs, ys, &weights, options, None).map(Model::Gp),
            Model::Field(field) => FieldModel::fit_masked(
                runtime.arm.clone(),
                field.settings(),
                qs,
                ys,
                &weights.calibrate,
                &options.fit_options.cancel,
            )
            .map(Model::Field),
        };
        (model, "refit")
    } else {
        let model = current.model.append_weighted(
            new.configurations.clone(),
            new.distances.clone(),
            &new.ledger.weights(),
            Some(max),
            &options.fit_options.cancel,
        );
        (model, "append")
    };
    let model = model.map_err(training_error)?;
    record_fit(how, started);
    Ok((model, ledger, new.refit || drops))
}

/// `fit` with `hyper`, else `fit_auto` when there are enough samples for a search, else `fit`
/// with the defaults; weighted by `weights`.
fn fit_gp(
    runtime: &Runtime,
    configurations: Vec<Vec<f64>>,
    distances: Vec<f64>,
    weights: &SampleWeights,
    options: &RegistryOptions,
    hyper: Option<Hyperparameters>,
) -> clearance_core::error::Result<GpModel> {
    let (arm, kind) = (runtime.arm.clone(), runtime.kernel);
    let cancel = &options.fit_options.cancel;
    match hyper {
        Some(h) => GpModel::fit_weighted(arm, kind, h, configurations, distances, weights, cancel),
        None if configurations.len() >= 3 => GpModel::fit_auto_weighted(
            arm,
            kind,
            configurations,
            distances,
            weights,
            &options.fit_options,
        ),
        None => {
            let h = runtime.default_hyperparameters();
            GpModel::fit_weighted(arm, kind, h, configurations, distances, weights, cancel)
        }
    }
}

/// What the store keeps of a model besides its samples.
pub(super) fn state(model: &Model, ledger: &SampleLedger) -> ModelState {
    match model {
        Model::Gp(gp) => ModelState::Gp {
            kernel: gp.kernel_kind(),
            hyperparameters: gp.hyperparameters(),
            calibration: gp.calibration().clone(),
            ledger: ledger.clone(),
        },
        Model::Field(field) => ModelState::Field {
            snapshot: Box::new(field.snapshot()),
            ledger: ledger.clone(),
        },
    }
}

/// The served model of a stored environment, rebuilt exactly: for a GP, the stored
/// hyperparameters, one append per stored segment (the same factor bit for bit as the
/// incremental appends gave) and the stored calibration; no search.
pub(super) fn rebuild(stored: StoredEnvironment, options: &RegistryOptions) -> Result<Environment> {
    let started = Instant::now();
    let record = stored.record;
    let runtime = Runtime::from_text(&record.spec, &options.oracle_allow)?;
    let samples = stored.distances.len();
    let ledger = record
        .state
        .ledger()
        .clone()
        .for_stored(samples)
        .ok_or_else(|| {
            crate::store::StoreError::Corrupt(format!(
                "{}: the sample ledger does not match the {samples} stored samples",
                record.name
            ))
        })?;
    let model = match record.state {
        ModelState::Gp {
            kernel,
            hyperparameters,
            calibration,
            ..
        } => {
            let mut model = GpModel::prior(runtime.arm.clone(), kernel, hyperparameters)
                .map_err(training_error)?;
            let readings = ledger.weights().readings;
            let mut configurations = stored.configurations.into_iter();
            let mut distances = stored.distances.into_iter();
            let mut start = 0;
            for length in stored.segments {
                let qs: Vec<Vec<f64>> = configurations.by_ref().take(length).collect();
                let ys: Vec<f64> = distances.by_ref().take(length).collect();
                let rs = &readings[start..start + qs.len()];
                start += qs.len();
                model = model
                    .append_weighted(qs, ys, rs, None, None)
                    .map_err(training_error)?;
            }
            Model::Gp(model.with_calibration(calibration))
        }
        ModelState::Field { snapshot, .. } => Model::Field(
            FieldModel::from_snapshot(
                runtime.arm.clone(),
                *snapshot,
                stored.configurations,
                stored.distances,
            )
            .map_err(training_error)?,
        ),
    };
    record_fit("rebuild", started);
    Ok(Environment {
        name: record.name,
        runtime: Arc::new(runtime),
        model: Arc::new(model),
        ledger: Arc::new(ledger),
        model_version: record.model_version,
        created_at_ms: record.created_at_ms,
        updated_at_ms: record.updated_at_ms,
    })
}
