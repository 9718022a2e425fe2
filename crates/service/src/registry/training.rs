//! How an environment's models are trained, for every model kind: the first model, appends and
//! refits of uploaded samples, the state a restart needs, and the rebuild from the store.
//!
//! Blocking and compute-heavy: called on blocking threads only.

use super::{Environment, RegistryError, RegistryOptions, Result, Runtime};
use crate::store::{ModelState, StoredEnvironment};
use clearance_api::query::SamplesRequest;
use clearance_api::spec::SpecError;
use clearance_core::field::FieldModel;
use clearance_core::gp::{GpModel, Hyperparameters};
use clearance_core::model::{Model, ModelKind};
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

/// The first model: for a GP a search when the spec has no hyperparameters and there are at
/// least 3 samples, otherwise the given or default hyperparameters; the prior without samples.
/// For a field, a fit with the spec's settings (the smoothing cross-validated unless given;
/// without samples the constant field 0, which answers no bound until samples arrive).
pub(super) fn initial(
    runtime: &Runtime,
    configurations: Vec<Vec<f64>>,
    distances: Vec<f64>,
    options: &RegistryOptions,
) -> Result<Model> {
    let started = Instant::now();
    let (model, how) = match runtime.kind {
        ModelKind::Gp => initial_gp(runtime, configurations, distances, options),
        ModelKind::Field => {
            let how = match (configurations.is_empty(), runtime.field_settings.smoothing) {
                (true, _) => "prior",
                (false, Some(_)) => "fit",
                (false, None) => "fit_auto",
            };
            let model = FieldModel::fit_cancellable(
                runtime.arm.clone(),
                &runtime.field_settings,
                configurations,
                distances,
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

fn initial_gp(
    runtime: &Runtime,
    configurations: Vec<Vec<f64>>,
    distances: Vec<f64>,
    options: &RegistryOptions,
) -> (clearance_core::error::Result<Model>, &'static str) {
    if configurations.is_empty() {
        let hyper = runtime.default_hyperparameters();
        let model = GpModel::prior(runtime.arm.clone(), runtime.kernel, hyper);
        return (model.map(Model::Gp), "prior");
    }
    let how = if runtime.hyperparameters.is_some() {
        "fit"
    } else {
        "fit_auto"
    };
    let hyper = runtime.hyperparameters;
    let model = fit_gp(runtime, configurations, distances, options, hyper);
    (model.map(Model::Gp), how)
}

/// The next model with the uploaded samples: appended incrementally, or (`refit: true`) fitted
/// again on every kept sample. Also says whether the new model was built in one pass over all
/// kept samples (a refit, or the oldest dropped), which makes them one stored segment.
pub(super) fn append(
    current: &Environment,
    request: &SamplesRequest,
    options: &RegistryOptions,
) -> Result<(Model, bool)> {
    let runtime = &current.runtime;
    let max = runtime.max_samples;
    let drops = current.model.len() + request.configurations.len() > max;
    let started = Instant::now();
    let (model, how) = if request.refit {
        let mut qs = current.model.configurations().to_vec();
        let mut ys = current.model.distances().to_vec();
        qs.extend(request.configurations.iter().cloned());
        ys.extend(&request.distances);
        let drop = qs.len().saturating_sub(max);
        let (qs, ys) = (qs.split_off(drop), ys.split_off(drop));
        let model = match &*current.model {
            Model::Gp(_) => fit_gp(runtime, qs, ys, options, None).map(Model::Gp),
            Model::Field(field) => {
                let cancel = &options.fit_options.cancel;
                FieldModel::fit_cancellable(runtime.arm.clone(), field.settings(), qs, ys, cancel)
                    .map(Model::Field)
            }
        };
        (model, "refit")
    } else {
        let model = current.model.append_cancellable(
            request.configurations.clone(),
            request.distances.clone(),
            Some(max),
            &options.fit_options.cancel,
        );
        (model, "append")
    };
    let model = model.map_err(training_error)?;
    record_fit(how, started);
    Ok((model, request.refit || drops))
}

/// `fit` with `hyper`, else `fit_auto` when there are enough samples for a search, else `fit`
/// with the defaults.
fn fit_gp(
    runtime: &Runtime,
    configurations: Vec<Vec<f64>>,
    distances: Vec<f64>,
    options: &RegistryOptions,
    hyper: Option<Hyperparameters>,
) -> clearance_core::error::Result<GpModel> {
    let (arm, kind) = (runtime.arm.clone(), runtime.kernel);
    let cancel = &options.fit_options.cancel;
    match hyper {
        Some(h) => GpModel::fit_cancellable(arm, kind, h, configurations, distances, cancel),
        None if configurations.len() >= 3 => {
            GpModel::fit_auto(arm, kind, configurations, distances, &options.fit_options)
        }
        None => {
            let h = runtime.default_hyperparameters();
            GpModel::fit_cancellable(arm, kind, h, configurations, distances, cancel)
        }
    }
}

/// What the store keeps of a model besides its samples.
pub(super) fn state(model: &Model) -> ModelState {
    match model {
        Model::Gp(gp) => ModelState::Gp {
            kernel: gp.kernel_kind(),
            hyperparameters: gp.hyperparameters(),
            calibration: gp.calibration().clone(),
        },
        Model::Field(field) => ModelState::Field {
            snapshot: Box::new(field.snapshot()),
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
    let model = match record.state {
        ModelState::Gp {
            kernel,
            hyperparameters,
            calibration,
        } => {
            let mut model = GpModel::prior(runtime.arm.clone(), kernel, hyperparameters)
                .map_err(training_error)?;
            let mut configurations = stored.configurations.into_iter();
            let mut distances = stored.distances.into_iter();
            for length in stored.segments {
                let qs: Vec<Vec<f64>> = configurations.by_ref().take(length).collect();
                let ys: Vec<f64> = distances.by_ref().take(length).collect();
                model = model.append(qs, ys, None).map_err(training_error)?;
            }
            Model::Gp(model.with_calibration(calibration))
        }
        ModelState::Field { snapshot } => Model::Field(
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
        model_version: record.model_version,
        created_at_ms: record.created_at_ms,
        updated_at_ms: record.updated_at_ms,
    })
}
