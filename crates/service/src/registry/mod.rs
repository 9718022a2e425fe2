//! Environments by name, each with its current model version, and the operations on them.
//!
//! An [`Environment`] is one immutable model version of a named environment: its validated
//! spec ([`runtime::Runtime`]: arm, scene, oracle), the
//! [`Model`](clearance_core::model::Model) (a GP or a workspace field) and its version number. The registry keeps one [`ArcSwap`] per name; a query loads it
//! once and answers everything from that one version, while a write builds the next version
//! off the async threads, commits it to the [`Store`] and only then swaps it in. Writes to
//! one name are serialised by a per-name async mutex held until the swap; writes to
//! different names run in parallel and queries never wait for a write.
//!
//! Nothing here knows about HTTP: the server decodes requests into [`QueryRequest`],
//! [`SamplesRequest`] and spec JSON, calls the `async` operations and maps
//! [`RegistryError`] to a status.

pub mod admission;
pub mod answer;
pub mod conditions;
mod environment;
mod error;
pub mod follow;
mod learning;
pub mod pending;
pub mod quarantine;
pub mod runtime;
mod training;
mod versions;
pub mod write;

pub use conditions::{WriteConditions, Written};
pub use environment::{rfc3339, Environment};
pub use error::{RegistryError, Result};
pub use runtime::{OracleKind, Runtime};

use crate::sensor::OracleAllowlist;
use crate::store::{
    self, EnvironmentRecord, ModelUpdate, Receipt, SampleLedger, SampleOrigin, Store,
};
use arc_swap::ArcSwap;
use clearance_api::names::validate_name;
use clearance_api::query::{
    QueryAnswer, QueryRequest, SamplesRequest, SuggestAnswer, SuggestRequest,
};
use clearance_core::active::{self, Target};
use clearance_core::gp::FitOptions;
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, RwLock};
use std::time::Duration;
use write::WriteTicket;

/// Tunables of the registry.
#[derive(Debug, Clone)]
pub struct RegistryOptions {
    /// Most configurations (queries or samples) in one request.
    pub max_batch: usize,
    /// Options of every hyperparameter search.
    pub fit_options: FitOptions,
    /// The remote sensors an environment may name (`--oracle-allow`).
    pub oracle_allow: Arc<OracleAllowlist>,
    /// How long a write may take before it is abandoned (nothing stored) and answered 504.
    pub write_timeout: Duration,
    /// The cost budgets of one request.
    pub admission: admission::Admission,
    /// How many model versions of each environment are held for queries that pin one
    /// (`model_version`), the current one included; at least 1.
    pub pinned_versions: usize,
    /// Most asynchronous trainings computing at once (`--max-trainings`); the others queue.
    pub max_trainings: usize,
}

impl Default for RegistryOptions {
    fn default() -> Self {
        Self {
            max_batch: 10_000,
            fit_options: FitOptions::default(),
            oracle_allow: Arc::new(OracleAllowlist::default()),
            write_timeout: Duration::from_secs(60),
            admission: admission::Admission::default(),
            pinned_versions: DEFAULT_PINNED_VERSIONS,
            max_trainings: pending::DEFAULT_MAX_TRAININGS,
        }
    }
}

/// How many versions of each environment are held by default (the current one and three
/// before it): an optimiser that pins a version keeps it through three more writes.
pub const DEFAULT_PINNED_VERSIONS: usize = 4;

type Slot = Arc<ArcSwap<Environment>>;

/// Environments by name.
pub struct Registry {
    store: Arc<dyn Store>,
    options: RegistryOptions,
    slots: RwLock<HashMap<String, Slot>>,
    /// Versions before the current one, oldest first, for pinned queries.
    history: Mutex<HashMap<String, std::collections::VecDeque<Arc<Environment>>>>,
    quarantine: quarantine::Quarantine,
    write_locks: Mutex<HashMap<String, Arc<tokio::sync::Mutex<()>>>>,
    learning: learning::Learning,
    trainings: pending::Trainings,
}

impl std::fmt::Debug for Registry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Registry")
            .field("store", &self.store.location())
            .field("options", &self.options)
            .finish()
    }
}

/// Outcome of the start-up rebuild.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct RebuildReport {
    /// Environments now served.
    pub loaded: usize,
    /// `(name, reason)` of stored environments that could not be rebuilt (not served).
    pub failed: Vec<(String, String)>,
}

/// Runs blocking work on tokio's blocking pool inside the caller's tracing span (so that what
/// it logs carries the request's id), turning a crashed worker into an error.
async fn blocking<T: Send + 'static>(f: impl FnOnce() -> Result<T> + Send + 'static) -> Result<T> {
    let span = tracing::Span::current();
    tokio::task::spawn_blocking(move || span.in_scope(f))
        .await
        .map_err(|e| RegistryError::Internal(format!("worker failed: {e}")))?
}

impl Registry {
    /// An empty registry over `store`; call [`Registry::rebuild`] to load what it holds.
    pub fn new(store: Arc<dyn Store>, options: RegistryOptions) -> Self {
        Self {
            store,
            slots: RwLock::new(HashMap::new()),
            history: Mutex::new(HashMap::new()),
            quarantine: quarantine::Quarantine::default(),
            write_locks: Mutex::new(HashMap::new()),
            learning: learning::Learning::default(),
            trainings: pending::Trainings::new(options.max_trainings),
            options,
        }
    }

    /// The tunables.
    pub fn options(&self) -> &RegistryOptions {
        &self.options
    }

    /// The environments quarantined at start (stored, not served), with why.
    pub fn quarantine(&self) -> &quarantine::Quarantine {
        &self.quarantine
    }

    /// The current version of `name`: `NotFound`, or `Quarantined` when it is stored but
    /// could not be loaded.
    pub fn served(&self, name: &str) -> Result<Arc<Environment>> {
        self.get(name).ok_or_else(|| {
            let training = self.trainings.get(name);
            match training.map(|t| t.outcome) {
                Some(outcome) if outcome.is_pending() => RegistryError::Training(name.into()),
                _ => self.quarantine.missing(name),
            }
        })
    }

    /// The current version of `name`.
    pub fn get(&self, name: &str) -> Option<Arc<Environment>> {
        let slots = self.slots.read().unwrap_or_else(|p| p.into_inner());
        slots.get(name).map(|s| s.load_full())
    }

    /// The current version of every environment, by name.
    pub fn list(&self) -> Vec<Arc<Environment>> {
        let slots = self.slots.read().unwrap_or_else(|p| p.into_inner());
        let mut all: Vec<_> = slots.values().map(|s| s.load_full()).collect();
        all.sort_by(|a, b| a.name.cmp(&b.name));
        all
    }

    /// The name's write lock, or `TimedOut` when it is not free by `deadline`.
    async fn lock_until(
        &self,
        name: &str,
        deadline: tokio::time::Instant,
    ) -> Result<tokio::sync::OwnedMutexGuard<()>> {
        tokio::time::timeout_at(deadline, self.lock(name))
            .await
            .map_err(|_| RegistryError::TimedOut)
    }

    async fn lock(&self, name: &str) -> tokio::sync::OwnedMutexGuard<()> {
        let lock = {
            let mut locks = self.write_locks.lock().unwrap_or_else(|p| p.into_inner());
            locks.entry(name.to_string()).or_default().clone()
        };
        lock.lock_owned().await
    }

    /// Loads every stored environment: the stored samples with the stored hyperparameters and
    /// calibration, no search, so answers and versions are those served before. Blocking;
    /// environments are rebuilt in parallel.
    ///
    /// An environment whose stored state cannot be read or rebuilt is quarantined (reported
    /// in `failed` and by [`Registry::quarantine`]), not served; the others are served.
    pub fn rebuild(&self) -> Result<RebuildReport> {
        let stored = self.store.load_each()?;
        let results: Vec<(String, Result<Environment>)> = stored
            .into_par_iter()
            .map(|(name, s)| {
                let rebuilt = s
                    .map_err(RegistryError::from)
                    .and_then(|s| training::rebuild(s, &self.options));
                (name, rebuilt)
            })
            .collect();
        let mut report = RebuildReport::default();
        for (name, result) in results {
            match result {
                Ok(environment) => {
                    self.install(Arc::new(environment));
                    report.loaded += 1;
                }
                Err(e) => {
                    self.quarantine.hold(&name, &e.to_string());
                    report.failed.push((name, e.to_string()));
                }
            }
        }
        Ok(report)
    }

    /// Creates (`true`) or replaces (`false`) `name` from its spec: draws and labels the
    /// training set, fits the first model, commits, then serves it.
    /// `spec` is the JSON the client sent; it is stored as given.
    pub async fn put(
        self: &Arc<Self>,
        name: String,
        spec: serde_json::Value,
    ) -> Result<(Arc<Environment>, bool)> {
        done(
            self.put_with(name, spec, WriteConditions::default())
                .await?,
        )
    }

    /// [`Registry::put`] under `conditions`: the stored answer when the idempotency key's
    /// first attempt was applied, `PreconditionFailed` when the preconditions do not hold.
    pub async fn put_with(
        self: &Arc<Self>,
        name: String,
        spec: serde_json::Value,
        conditions: WriteConditions,
    ) -> Result<Written<(Arc<Environment>, bool)>> {
        let deadline = self.deadline();
        let runtime = self.admit(&name, spec)?;
        // a pending asynchronous training of the name ends only when this write commits
        let guard = self.lock_until(&name, deadline).await?;
        let this = self.clone();
        write::run(deadline, move |ticket| {
            let _guard = guard;
            this.put_blocking(name, runtime, &conditions, ticket)
        })
        .await
    }

    /// Checks a spec for `name` and admits its training: the name, the spec, the cost.
    fn admit(&self, name: &str, spec: serde_json::Value) -> Result<Runtime> {
        validate_name(name)?;
        let admission = self.options.admission;
        let runtime = Runtime::from_value_admitted(spec, &self.options.oracle_allow, |spec| {
            admission.check_spec(spec)
        })?;
        admission.check_fit(
            runtime.kind,
            runtime.training.samples,
            runtime.field_points(),
        )?;
        Ok(runtime)
    }

    /// Decides a write's conditions under its name's lock, before any work: the stored
    /// answer of its key's first attempt (to replay), a precondition that fails, or `None`
    /// (go ahead).
    fn decide(&self, name: &str, conditions: &WriteConditions) -> Result<Option<Receipt>> {
        if let Some(idempotency) = &conditions.idempotency {
            if let Some(stored) = self.store.receipt(name, &idempotency.key)? {
                return conditions.replay(stored).map(Some);
            }
        }
        let served = self.get(name);
        if served.is_none() && conditions.if_none_match_any {
            if let Some(t) = self.trainings.pending(name) {
                return Err(RegistryError::PreconditionFailed(format!(
                    "If-None-Match: * but the environment's training accepted at {} is pending",
                    rfc3339(t.accepted_at_ms)
                )));
            }
        }
        conditions.check_environment(served.as_deref())?;
        Ok(None)
    }

    /// When a write that starts now is abandoned.
    fn deadline(&self) -> tokio::time::Instant {
        tokio::time::Instant::now() + self.options.write_timeout
    }

    /// The options of one write's fits: the registry's, with the write's cancellation flag.
    fn write_options(&self, ticket: &WriteTicket) -> RegistryOptions {
        let mut options = self.options.clone();
        options.fit_options.cancel = ticket.cancel().clone();
        options
    }

    fn put_blocking(
        &self,
        name: String,
        runtime: Runtime,
        conditions: &WriteConditions,
        ticket: &WriteTicket,
    ) -> Result<Written<(Arc<Environment>, bool)>> {
        if let Some(receipt) = self.decide(&name, conditions)? {
            return Ok(Written::Replayed(receipt));
        }
        let started = std::time::Instant::now();
        let (model, ledger) = training::train(&runtime, &self.write_options(ticket))?;
        let fit_seconds = started.elapsed().as_secs_f64();
        let samples = model.len();
        let previous = self.get(&name);
        let mut environment =
            Environment::replacing(name, runtime, model, ledger, previous.as_deref());
        ticket.begin_commit()?;
        let created = match conditions.finish(self.commit_put(&mut environment, conditions))? {
            Written::Done(created) => created,
            Written::Replayed(receipt) => return Ok(Written::Replayed(receipt)),
        };
        let environment = Arc::new(environment);
        self.install(environment.clone());
        self.trainings.forget(&environment.name);
        log_fit(&environment, "put", fit_seconds, samples);
        Ok(Written::Done((environment, created)))
    }

    /// Appends measured samples (dropping the oldest beyond `max_samples`), refitting the
    /// hyperparameters when asked; commits, then serves the new version.
    pub async fn append(
        self: &Arc<Self>,
        name: String,
        request: SamplesRequest,
    ) -> Result<Arc<Environment>> {
        done(
            self.append_with(name, request, WriteConditions::default())
                .await?,
        )
    }

    /// [`Registry::append`] under `conditions` (see [`Registry::put_with`]).
    pub async fn append_with(
        self: &Arc<Self>,
        name: String,
        request: SamplesRequest,
        conditions: WriteConditions,
    ) -> Result<Written<Arc<Environment>>> {
        let deadline = self.deadline();
        validate_name(&name)?;
        let batch = request.configurations.len();
        if batch > self.options.max_batch {
            return Err(RegistryError::BatchTooLarge {
                got: batch,
                max: self.options.max_batch,
            });
        }
        let current = self.served(&name)?;
        admission::check_upload(&self.options.admission, &current, &request)?;
        let guard = self.lock_until(&name, deadline).await?;
        let this = self.clone();
        write::run(deadline, move |ticket| {
            let _guard = guard;
            this.append_following(&name, &request, &conditions, ticket)
        })
        .await
    }

    fn append_blocking(
        &self,
        name: &str,
        request: &SamplesRequest,
        conditions: &WriteConditions,
        ticket: &WriteTicket,
    ) -> Result<Written<Arc<Environment>>> {
        if let Some(receipt) = self.decide(name, conditions)? {
            return Ok(Written::Replayed(receipt));
        }
        let current = self
            .get(name)
            .ok_or_else(|| RegistryError::NotFound(name.to_string()))?;
        training::check_samples(&current.runtime, request)?;
        conditions.finish(self.commit_samples(
            &current,
            training::NewSamples::uploaded(request.clone()),
            conditions,
            ticket,
        ))
    }

    /// Builds the next version of `current` with `new` samples, commits it and serves it.
    fn commit_samples(
        &self,
        current: &Environment,
        new: training::NewSamples,
        conditions: &WriteConditions,
        ticket: &WriteTicket,
    ) -> Result<Arc<Environment>> {
        let started = std::time::Instant::now();
        let (model, ledger, refactorised) =
            training::append(current, &new, &self.write_options(ticket))?;
        let fit_seconds = started.elapsed().as_secs_f64();
        let environment = Environment {
            name: current.name.clone(),
            runtime: current.runtime.clone(),
            model_version: current.model_version + 1,
            created_at_ms: current.created_at_ms,
            updated_at_ms: store::now_ms(),
            model: Arc::new(model),
            ledger: Arc::new(ledger),
        };
        let receipt = conditions.receipt(&current.name, 200, conditions::state_body(&environment));
        ticket.begin_commit()?;
        self.store.append_samples_with_receipt(
            &current.name,
            &new.configurations,
            &new.distances,
            current.runtime.max_samples,
            &ModelUpdate {
                model_version: environment.model_version,
                state: training::state(&environment.model, &environment.ledger),
                updated_at_ms: environment.updated_at_ms,
                refactorised,
            },
            receipt.as_ref(),
        )?;
        let environment = Arc::new(environment);
        self.install(environment.clone());
        let how = if new.refit { "refit" } else { "append" };
        log_fit(&environment, how, fit_seconds, new.configurations.len());
        Ok(environment)
    }

    /// Removes `name` and everything of it; `NotFound` when it does not exist.
    pub async fn delete(self: &Arc<Self>, name: String) -> Result<()> {
        done(self.delete_with(name, WriteConditions::default()).await?)
    }

    /// [`Registry::delete`] under `conditions` (see [`Registry::put_with`]).
    pub async fn delete_with(
        self: &Arc<Self>,
        name: String,
        conditions: WriteConditions,
    ) -> Result<Written<()>> {
        let deadline = self.deadline();
        validate_name(&name)?;
        let guard = self.lock_until(&name, deadline).await?;
        let this = self.clone();
        write::run(deadline, move |ticket| {
            let _guard = guard;
            if let Some(receipt) = this.decide(&name, &conditions)? {
                return Ok(Written::Replayed(receipt));
            }
            // an accepted training (pending or failed) counts as the name existing
            let had_training = this.trainings.get(&name).is_some();
            ticket.begin_commit()?;
            let receipt = conditions.receipt(&name, 204, Vec::new());
            let deleted = this
                .store
                .delete_environment_with_receipt(&name, receipt.as_ref())
                .map_err(RegistryError::from);
            let existed = match conditions.finish(deleted)? {
                Written::Done(existed) => existed,
                Written::Replayed(receipt) => return Ok(Written::Replayed(receipt)),
            };
            this.quarantine.release(&name);
            let removed = this.forget_served(&name);
            this.learning.forget(&name);
            this.trainings.forget(&name);
            if !existed && removed.is_none() && !had_training {
                return Err(RegistryError::NotFound(name));
            }
            Ok(Written::Done(()))
        })
        .await
    }

    /// Answers a query from one model version of `name` (reported in the answer). With
    /// `model.learn_from_oracle`, the sensor readings it took are handed to the background
    /// learner (the answer does not wait for them to be learned).
    pub async fn query(self: &Arc<Self>, name: &str, request: QueryRequest) -> Result<QueryAnswer> {
        validate_name(name)?;
        let environment = self.version(name, request.model_version)?;
        admission::check_query_request(&self.options.admission, &environment, &request)?;
        let max_batch = self.options.max_batch;
        let this = self.clone();
        // raised when this future is dropped (the request timed out or its client left): the
        // computation stops within a slice instead of running on for nobody
        let cancel = clearance_core::cancel::Cancel::new();
        let _stop_when_dropped = write::CancelOnDrop(cancel.clone());
        blocking(move || {
            let answer = answer::answer(&environment, &request, max_batch, &cancel)?;
            if environment.runtime.learn_from_oracle {
                this.offer_readings(&environment, &request, &answer);
            }
            Ok(answer)
        })
        .await
    }

    /// The configurations the current model of `name` would most like labelled: half ranked by
    /// the active rule (lower bound closest to `near`, or predicted distance closest to 0), half
    /// uniform; deterministic for a model version. The ranked pool is answered by the model
    /// like a query: it may hold at most `max_batch` configurations (413 `too_costly` beyond,
    /// before any work), and its computation stops when the request is dropped (its timeout,
    /// its client gone).
    pub async fn suggest(&self, name: &str, request: SuggestRequest) -> Result<SuggestAnswer> {
        validate_name(name)?;
        let environment = self
            .get(name)
            .ok_or_else(|| RegistryError::NotFound(name.to_string()))?;
        let max = self.options.max_batch;
        if request.count == 0 {
            return Err(RegistryError::InvalidArgument(
                "count must be at least 1".into(),
            ));
        }
        if request.count > max {
            return Err(RegistryError::BatchTooLarge {
                got: request.count,
                max,
            });
        }
        admission::check_suggest(max, request.count)?;
        let target = match request.near {
            None => Target::Boundary,
            Some(near) => {
                let bound = environment.runtime.scene.max_label();
                if !(near.is_finite() && near.abs() <= bound) {
                    return Err(RegistryError::InvalidArgument(format!(
                        "near must be a finite clearance within +-{bound:.6}, got {near}"
                    )));
                }
                Target::Threshold(near)
            }
        };
        // raised when this future is dropped: the ranking stops within a slice
        let cancel = clearance_core::cancel::Cancel::new();
        let _stop_when_dropped = write::CancelOnDrop(cancel.clone());
        blocking(move || {
            let selection = active::select_until(
                &environment.model,
                request.count,
                target,
                environment.model_version,
                0,
                &cancel,
            )
            .map_err(|e| RegistryError::Internal(format!("suggest: {e}")))?;
            Ok(SuggestAnswer {
                model_version: environment.model_version,
                configurations: selection.into_configurations(),
            })
        })
        .await
    }

    /// Hands the sensor readings of a hybrid or oracle answer to the learner, starting the
    /// environment's drain task when none runs. Runs on a blocking thread inside the runtime.
    fn offer_readings(
        self: &Arc<Self>,
        environment: &Environment,
        request: &QueryRequest,
        answer: &QueryAnswer,
    ) {
        use clearance_api::query::QueryMode;
        use clearance_core::hybrid::Source;
        if !matches!(request.mode, QueryMode::Hybrid | QueryMode::Oracle) {
            return;
        }
        let (configurations, distances): (Vec<Vec<f64>>, Vec<f64>) = answer
            .source
            .iter()
            .zip(&request.configurations)
            .zip(&answer.distance)
            .filter(|((s, _), _)| **s == Source::Oracle)
            .map(|((_, q), d)| (q.clone(), *d))
            .unzip();
        if distances.is_empty() {
            return;
        }
        let readings = u32::try_from(request.oracle_samples.max(1)).unwrap_or(u32::MAX);
        if self
            .learning
            .offer(environment, configurations, distances, readings)
        {
            let handle = tokio::runtime::Handle::current();
            handle.spawn(learning::drain(self.clone(), environment.name.clone()));
        }
    }

    /// Appends a batch of learned readings to `name` as one write (serialised with the
    /// others); `NotFound` when the environment is gone or was replaced since they were taken.
    async fn learn(
        self: &Arc<Self>,
        name: String,
        batch: learning::Batch,
    ) -> Result<Arc<Environment>> {
        let deadline = self.deadline();
        let guard = self.lock_until(&name, deadline).await?;
        let this = self.clone();
        write::run(deadline, move |ticket| {
            let _guard = guard;
            let current = this
                .get(&name)
                .filter(|c| learning::runtime_id(c) == batch.runtime)
                .ok_or_else(|| RegistryError::NotFound(name.clone()))?;
            let request = SamplesRequest {
                configurations: batch.configurations,
                distances: batch.distances,
                refit: false,
            };
            training::check_samples(&current.runtime, &request)?;
            let mut ledger = SampleLedger::default();
            for &r in &batch.readings {
                ledger.push(SampleOrigin::Query, r, 1);
            }
            let new = training::NewSamples {
                configurations: request.configurations,
                distances: request.distances,
                ledger,
                refit: false,
            };
            let unconditional = WriteConditions::default();
            learning::pool().install(|| this.commit_samples(&current, new, &unconditional, ticket))
        })
        .await
    }
}

/// Logs a new model version: how it was built, in how many seconds, from how many samples,
/// and the settings it serves with (`hyperparameters` as JSON). A `PUT` or a refit logs at
/// INFO, an incremental append at DEBUG.
fn log_fit(environment: &Environment, how: &'static str, seconds: f64, new_samples: usize) {
    let state = environment.state();
    // the GP's hyperparameters, or the field's settings in use
    let settings = match (&state.hyperparameters, &state.field) {
        (Some(h), _) => serde_json::to_string(h).unwrap_or_default(),
        (None, Some(f)) => serde_json::to_string(f).unwrap_or_default(),
        (None, None) => String::new(),
    };
    macro_rules! fit_event {
        ($level:expr) => {
            tracing::event!(
                $level,
                environment = %environment.name,
                how,
                model_version = environment.model_version,
                kind = %wire_name(&state.kind),
                kernel = %state.kernel.as_ref().map(wire_name).unwrap_or_default(),
                fit_seconds = seconds,
                new_samples = new_samples as u64,
                samples = state.samples as u64,
                calibrated = state.calibrated,
                hyperparameters = %settings,
                "model fitted"
            )
        };
    }
    if how == "append" {
        fit_event!(tracing::Level::DEBUG);
    } else {
        fit_event!(tracing::Level::INFO);
    }
}

/// A value's JSON form as log text (an enum's wire name without quotes).
fn wire_name<T: serde::Serialize>(value: &T) -> String {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::String(s)) => s,
        Ok(other) => other.to_string(),
        Err(_) => String::new(),
    }
}

/// The outcome of a write without conditions (never a replay: it has no key).
fn done<T>(written: Written<T>) -> Result<T> {
    match written {
        Written::Done(done) => Ok(done),
        Written::Replayed(_) => Err(RegistryError::Internal(
            "a write without an idempotency key was answered from a receipt".into(),
        )),
    }
}

fn record(e: &Environment) -> EnvironmentRecord {
    EnvironmentRecord {
        name: e.name.clone(),
        spec: e.runtime.spec_text.to_string(),
        state: training::state(&e.model, &e.ledger),
        model_version: e.model_version,
        max_samples: e.runtime.max_samples,
        created_at_ms: e.created_at_ms,
        updated_at_ms: e.updated_at_ms,
    }
}

#[cfg(test)]
mod tests;
