//! `PUT` with `Prefer: respond-async`: trainings that run after their answer (202).
//!
//! One rule: every accepted training is completed (its model committed and served), failed
//! with a reason (kept in the state until the next write of the name, logged at WARN), or
//! replaced by a later acknowledged write of the name (a `PUT`, an accepted `PUT` or a
//! `DELETE` that committed; logged at INFO). Nothing else stops it:
//!
//! - an accepted training is recorded in the store ([`PendingTraining`]), with its
//!   idempotency receipt, before the 202 is answered, so that a restart trains it again
//!   ([`Registry::resume_trainings`]; the training is seeded, so it builds the same model);
//! - a later write decides its idempotency key and preconditions first, like any write; only
//!   when it commits does it end the pending training: the store removes the pending record
//!   in the write's own transaction, and the registry then stops the computation
//!   ([`Trainings::forget`]). A write that is refused (412, a replay, a 4xx, a 504) leaves
//!   the training alone; `If-None-Match: *` counts a pending training as the name existing;
//! - its model is committed by [`Store::put`](crate::store::Store::put) with
//!   [`PutOptions::completes`](crate::store::PutOptions::completes), only while it is still
//!   pending, under the name's write lock.
//!
//! A training computes without the name's write lock (it takes the lock only to commit), so
//! uploads to the version that serves meanwhile go on; the replacement, when it commits, is
//! the next version. At most `--max-trainings` trainings compute at once ([`Trainings`]
//! hands out the slots, first accepted first served); the others wait, shown as `training`
//! with `"queued": true`. After a restart the resumed trainings queue for the same slots.
//! A training has no deadline (that is what the asynchronous form is for; the admission
//! budget bounds its cost).

use super::{
    blocking, training, Environment, Registry, RegistryError, Result, Runtime, WriteConditions,
    Written,
};
use crate::store::{self, PendingTraining, PutOptions, SampleLedger, StoreError};
use clearance_core::cancel::Cancel;
use clearance_core::model::Model;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

/// The default of `--max-trainings`: background trainings computing at once.
pub const DEFAULT_MAX_TRAININGS: usize = 2;

/// How often a queued training looks whether a later write replaced it.
const QUEUE_POLL: Duration = Duration::from_millis(100);

/// How an accepted training stands.
#[derive(Debug, Clone)]
pub enum TrainingOutcome {
    /// It waits for one of the `--max-trainings` slots.
    Queued,
    /// It computes (or waits for the name's lock to commit).
    Running,
    /// It failed; nothing was stored. Shown until the next `PUT` or `DELETE` of the name.
    Failed(Arc<RegistryError>),
}

impl TrainingOutcome {
    /// Queued or running: not ended.
    pub fn is_pending(&self) -> bool {
        !matches!(self, TrainingOutcome::Failed(_))
    }
}

/// An accepted training of one name.
#[derive(Debug, Clone)]
pub struct Training {
    /// When it was accepted, unix ms (unique among the name's trainings).
    pub accepted_at_ms: i64,
    /// Where it stands.
    pub outcome: TrainingOutcome,
    /// Raised to stop it.
    cancel: Cancel,
    /// The spec as given (shown while no version of the name serves).
    pub spec: Arc<serde_json::Value>,
}

/// The accepted trainings, by name (at most one per name), and the slots they compute in.
#[derive(Debug)]
pub struct Trainings {
    by_name: Mutex<HashMap<String, Training>>,
    slots: Arc<Semaphore>,
    max_running: usize,
}

impl Default for Trainings {
    fn default() -> Self {
        Self::new(DEFAULT_MAX_TRAININGS)
    }
}

impl Trainings {
    /// At most `max_running` (at least 1) computing at once.
    pub fn new(max_running: usize) -> Self {
        let max_running = max_running.max(1);
        Self {
            by_name: Mutex::new(HashMap::new()),
            slots: Arc::new(Semaphore::new(max_running)),
            max_running,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<String, Training>> {
        self.by_name.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The training of `name`, if one was accepted and not yet committed or cleared.
    pub fn get(&self, name: &str) -> Option<Training> {
        self.lock().get(name).cloned()
    }

    /// The training of `name` when it is queued or running.
    pub fn pending(&self, name: &str) -> Option<Training> {
        self.get(name).filter(|t| t.outcome.is_pending())
    }

    /// Every training whose name has no served version, with its name (for the list).
    pub fn all(&self) -> Vec<(String, Training)> {
        let mut all: Vec<_> = self
            .lock()
            .iter()
            .map(|(n, t)| (n.clone(), t.clone()))
            .collect();
        all.sort_by(|a, b| a.0.cmp(&b.0));
        all
    }

    /// How many trainings are queued and how many compute (`(queued, running)`), and the
    /// most that may compute at once.
    pub fn counts(&self) -> (usize, usize, usize) {
        let all = self.lock();
        let queued = all
            .values()
            .filter(|t| matches!(t.outcome, TrainingOutcome::Queued))
            .count();
        let running = all
            .values()
            .filter(|t| matches!(t.outcome, TrainingOutcome::Running))
            .count();
        (queued, running, self.max_running)
    }

    /// Forgets `name`'s training and stops it: a later write of the name committed (it
    /// replaced or removed the name, and the store no longer holds the training as pending).
    pub fn forget(&self, name: &str) {
        if let Some(t) = self.lock().remove(name) {
            t.cancel.cancel();
        }
    }

    /// An acceptance time for a new training of `name`: now, or just after the one before.
    fn next_time(&self, name: &str) -> i64 {
        let now = store::now_ms();
        self.lock()
            .get(name)
            .map_or(now, |t| now.max(t.accepted_at_ms + 1))
    }

    /// Registers an accepted (queued) training, stopping the one it replaces; returns its
    /// flag.
    fn start(&self, name: &str, accepted_at_ms: i64, spec: Arc<serde_json::Value>) -> Cancel {
        let cancel = Cancel::new();
        let previous = self.lock().insert(
            name.to_string(),
            Training {
                accepted_at_ms,
                outcome: TrainingOutcome::Queued,
                cancel: cancel.clone(),
                spec,
            },
        );
        if let Some(previous) = previous {
            previous.cancel.cancel();
        }
        cancel
    }

    /// Waits for a slot to compute in (first come, first served); `Superseded` when the
    /// training is replaced meanwhile. Marks it running.
    async fn slot(
        &self,
        name: &str,
        accepted_at_ms: i64,
        cancel: &Cancel,
    ) -> Result<OwnedSemaphorePermit> {
        let acquire = self.slots.clone().acquire_owned();
        tokio::pin!(acquire);
        let permit = loop {
            if cancel.is_cancelled() {
                return Err(superseded(name));
            }
            match tokio::time::timeout(QUEUE_POLL, &mut acquire).await {
                Ok(Ok(permit)) => break permit,
                Ok(Err(_closed)) => return Err(superseded(name)),
                Err(_still_queued) => {}
            }
        };
        let mut all = self.lock();
        match all.get_mut(name) {
            Some(t) if t.accepted_at_ms == accepted_at_ms && !cancel.is_cancelled() => {
                t.outcome = TrainingOutcome::Running;
                Ok(permit)
            }
            _ => Err(superseded(name)),
        }
    }

    /// Whether the training accepted at `accepted_at_ms` is still `name`'s.
    fn is_current(&self, name: &str, accepted_at_ms: i64) -> bool {
        self.lock()
            .get(name)
            .is_some_and(|t| t.accepted_at_ms == accepted_at_ms)
    }

    /// Ends the training accepted at `accepted_at_ms`: forgotten when it committed or was
    /// superseded, kept as failed otherwise.
    fn end(&self, name: &str, accepted_at_ms: i64, failure: Option<RegistryError>) {
        let mut all = self.lock();
        if all
            .get(name)
            .is_none_or(|t| t.accepted_at_ms != accepted_at_ms)
        {
            return;
        }
        match failure {
            None => {
                all.remove(name);
            }
            Some(e) => {
                if let Some(t) = all.get_mut(name) {
                    t.outcome = TrainingOutcome::Failed(Arc::new(e));
                }
            }
        }
    }
}

/// The error of a training that a later write replaced.
fn superseded(name: &str) -> RegistryError {
    RegistryError::Store(StoreError::Superseded(name.to_string()))
}

/// What a `PUT` with `Prefer: respond-async` accepted.
#[derive(Debug, Clone)]
pub struct Accepted {
    /// The name.
    pub name: String,
    /// When it was accepted, unix ms.
    pub accepted_at_ms: i64,
    /// The spec as given.
    pub spec: Arc<serde_json::Value>,
}

/// A fitted training, waiting for its commit.
struct Fitted {
    runtime: Runtime,
    model: Model,
    ledger: SampleLedger,
    fit_seconds: f64,
}

impl Registry {
    /// The accepted trainings.
    pub fn trainings(&self) -> &Trainings {
        &self.trainings
    }

    /// Accepts `spec` for `name` and trains it in the background: checked, admitted and
    /// recorded (with its receipt) before it returns; `body` gives the answer to keep in the
    /// receipt. Conditions are decided as for [`Registry::put_with`], before anything else:
    /// only an accepted write replaces the name's pending training.
    pub async fn put_async(
        self: &Arc<Self>,
        name: String,
        spec: serde_json::Value,
        conditions: WriteConditions,
        body: impl FnOnce(&Accepted) -> Vec<u8> + Send + 'static,
    ) -> Result<Written<Accepted>> {
        let deadline = self.deadline();
        let runtime = self.admit(&name, spec)?;
        let guard = self.lock_until(&name, deadline).await?;
        let this = self.clone();
        let accepted = super::write::run(deadline, move |ticket| {
            let _guard = guard;
            if let Some(receipt) = this.decide(&name, &conditions)? {
                return Ok(Written::Replayed(receipt));
            }
            let accepted = Accepted {
                accepted_at_ms: this.trainings.next_time(&name),
                spec: runtime.spec_json.clone(),
                name,
            };
            let receipt = conditions.receipt(&accepted.name, 202, body(&accepted));
            let pending = PendingTraining {
                name: accepted.name.clone(),
                spec: runtime.spec_text.to_string(),
                accepted_at_ms: accepted.accepted_at_ms,
            };
            ticket.begin_commit()?;
            let recorded = this
                .store
                .accept_training(&pending, receipt.as_ref())
                .map_err(RegistryError::from);
            if let Written::Replayed(r) = conditions.finish(recorded)? {
                return Ok(Written::Replayed(r));
            }
            let cancel = this.trainings.start(
                &accepted.name,
                accepted.accepted_at_ms,
                accepted.spec.clone(),
            );
            Ok(Written::Done((accepted, runtime, cancel)))
        })
        .await?;
        match accepted {
            Written::Replayed(r) => Ok(Written::Replayed(r)),
            Written::Done((accepted, runtime, cancel)) => {
                let this = self.clone();
                let (name, at) = (accepted.name.clone(), accepted.accepted_at_ms);
                tokio::spawn(
                    async move { this.train_in_background(name, runtime, at, cancel).await },
                );
                Ok(Written::Done(accepted))
            }
        }
    }

    /// Trains the accepted training of `name` in a slot, commits it and serves it; a failure
    /// is kept for the state to show, a replacement by a later write logged.
    async fn train_in_background(
        self: Arc<Self>,
        name: String,
        runtime: Runtime,
        accepted_at_ms: i64,
        cancel: Cancel,
    ) {
        let outcome = self
            .train_accepted(&name, runtime, accepted_at_ms, &cancel)
            .await;
        let failure = match outcome {
            Ok(()) => None,
            Err(_) if cancel.is_cancelled() => {
                tracing::info!(environment = %name, "asynchronous training replaced by a later write; nothing of it was stored");
                None
            }
            Err(RegistryError::Store(StoreError::Superseded(_))) => {
                tracing::info!(environment = %name, "asynchronous training replaced by a later write (here or on another replica); nothing of it was stored");
                None
            }
            Err(e) => {
                tracing::warn!(environment = %name, error = %e, "asynchronous training failed");
                Some(e)
            }
        };
        if failure.is_some() {
            let store = self.store.clone();
            let forget = name.clone();
            let abandoned =
                blocking(move || Ok(store.abandon_training(&forget, accepted_at_ms)?)).await;
            if let Err(e) = abandoned {
                tracing::warn!(environment = %name, error = %e, "could not drop a failed training from the store; it is trained again at the next start");
            }
        }
        self.trainings.end(&name, accepted_at_ms, failure);
    }

    /// Waits for a slot, fits without the name's lock, then commits under it.
    async fn train_accepted(
        self: &Arc<Self>,
        name: &str,
        runtime: Runtime,
        accepted_at_ms: i64,
        cancel: &Cancel,
    ) -> Result<()> {
        let _slot = self.trainings.slot(name, accepted_at_ms, cancel).await?;
        let mut options = self.options.clone();
        options.fit_options.cancel = cancel.clone();
        let fitted = blocking(move || {
            let started = std::time::Instant::now();
            let (model, ledger) = training::train(&runtime, &options)?;
            Ok(Fitted {
                runtime,
                model,
                ledger,
                fit_seconds: started.elapsed().as_secs_f64(),
            })
        })
        .await?;
        let guard = self.lock(name).await;
        let (this, name, cancel) = (self.clone(), name.to_string(), cancel.clone());
        blocking(move || {
            let _guard = guard;
            this.commit_pending(&name, fitted, accepted_at_ms, &cancel)
        })
        .await
    }

    /// The commit of a fitted training, under the name's write lock: only while it is still
    /// the name's pending training, as the next version of what serves now.
    fn commit_pending(
        &self,
        name: &str,
        fitted: Fitted,
        accepted_at_ms: i64,
        cancel: &Cancel,
    ) -> Result<()> {
        if cancel.is_cancelled() || !self.trainings.is_current(name, accepted_at_ms) {
            return Err(superseded(name));
        }
        let samples = fitted.model.len();
        let previous = self.get(name);
        let mut environment = Environment::replacing(
            name.to_string(),
            fitted.runtime,
            fitted.model,
            fitted.ledger,
            previous.as_deref(),
        );
        self.commit_training(&mut environment, accepted_at_ms)?;
        let environment = Arc::new(environment);
        self.install(environment.clone());
        super::log_fit(&environment, "put", fitted.fit_seconds, samples);
        Ok(())
    }

    /// Commits a trained pending environment, again over the stored version when another
    /// replica wrote first (as [`Registry::commit_put`] does).
    fn commit_training(&self, environment: &mut Environment, accepted_at_ms: i64) -> Result<()> {
        let mut attempts = 0;
        loop {
            let outcome = self.store.put(
                &super::record(environment),
                environment.model.configurations(),
                environment.model.distances(),
                PutOptions {
                    completes: Some(accepted_at_ms),
                    ..PutOptions::default()
                },
            );
            match outcome {
                Ok(()) => return Ok(()),
                Err(StoreError::Conflict { found, .. })
                    if attempts < super::follow::MAX_CONFLICT_RETRIES =>
                {
                    attempts += 1;
                    environment.rebase(found.as_ref());
                }
                Err(e) => return Err(e.into()),
            }
        }
    }

    /// Trains again every training the store holds as pending (accepted before a restart),
    /// queued for the same `--max-trainings` slots. A spec this server no
    /// longer admits is dropped and shown as failed. Call once, after [`Registry::rebuild`],
    /// inside the runtime.
    pub async fn resume_trainings(self: &Arc<Self>) -> Result<usize> {
        let store = self.store.clone();
        let mut pending = blocking(move || Ok(store.pending_trainings()?)).await?;
        pending.sort_by_key(|p| p.accepted_at_ms);
        let mut resumed = 0;
        for p in pending {
            let spec: serde_json::Value = match serde_json::from_str(&p.spec) {
                Ok(spec) => spec,
                Err(e) => {
                    tracing::error!(environment = %p.name, error = %e, "a pending training's stored spec is not JSON; dropped");
                    continue;
                }
            };
            let spec_shown = Arc::new(spec.clone());
            let cancel = self.trainings.start(&p.name, p.accepted_at_ms, spec_shown);
            match self.admit(&p.name, spec) {
                Ok(runtime) => {
                    tracing::info!(environment = %p.name, "training accepted before the restart resumed");
                    let this = self.clone();
                    tokio::spawn(async move {
                        this.train_in_background(p.name, runtime, p.accepted_at_ms, cancel)
                            .await
                    });
                    resumed += 1;
                }
                Err(e) => {
                    tracing::error!(environment = %p.name, error = %e, "a pending training is no longer admitted; dropped");
                    let (store, name) = (self.store.clone(), p.name.clone());
                    let _ = blocking(move || Ok(store.abandon_training(&name, p.accepted_at_ms)?))
                        .await;
                    self.trainings.end(&p.name, p.accepted_at_ms, Some(e));
                }
            }
        }
        Ok(resumed)
    }
}
