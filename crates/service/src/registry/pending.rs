//! `PUT` with `Prefer: respond-async`: trainings that run after their answer (202).
//!
//! An accepted training is recorded in the store ([`PendingTraining`]), with its idempotency
//! receipt, before the 202 is answered, so that a restart trains it again
//! ([`Registry::resume_trainings`]; the training is seeded, so it builds the same model). Its
//! model is committed by [`Store::put`](crate::store::Store::put) with
//! [`PutOptions::completes`](crate::store::PutOptions::completes),
//! which also ends it as pending, and only while it still is. While it runs the name's state
//! says `training` (beside the version that serves, if one does); when it fails, `failed` with
//! the error, until the next `PUT` or `DELETE` of the name. The latest write wins: a later
//! `PUT` or a `DELETE` of the name cancels a running training, which then ends without
//! committing anything.
//!
//! A training has no deadline (that is what the asynchronous form is for; the admission
//! budget bounds its cost) and, like every write to the name, holds the name's write lock
//! while it computes: uploads to the version that serves meanwhile wait for it.

use super::{
    blocking, training, Environment, Registry, RegistryError, Result, Runtime, WriteConditions,
    Written,
};
use crate::store::{self, PendingTraining, PutOptions, StoreError};
use clearance_core::cancel::Cancel;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// How an accepted training stands.
#[derive(Debug, Clone)]
pub enum TrainingOutcome {
    /// It runs (or waits for the name's lock).
    Running,
    /// It failed; nothing was stored. Shown until the next `PUT` or `DELETE` of the name.
    Failed(Arc<RegistryError>),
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

/// The accepted trainings, by name (at most one per name).
#[derive(Debug, Default)]
pub struct Trainings {
    by_name: Mutex<HashMap<String, Training>>,
}

impl Trainings {
    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<String, Training>> {
        self.by_name.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The training of `name`, if one was accepted and not yet committed or cleared.
    pub fn get(&self, name: &str) -> Option<Training> {
        self.lock().get(name).cloned()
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

    /// Stops `name`'s running training (it commits nothing); it stays listed until it ends.
    pub fn cancel(&self, name: &str) {
        if let Some(t) = self.lock().get(name) {
            t.cancel.cancel();
        }
    }

    /// Forgets `name`'s training (a later write replaced or removed the name).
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

    /// Registers a running training, cancelling the one it replaces; returns its flag.
    fn start(&self, name: &str, accepted_at_ms: i64, spec: Arc<serde_json::Value>) -> Cancel {
        let cancel = Cancel::new();
        let previous = self.lock().insert(
            name.to_string(),
            Training {
                accepted_at_ms,
                outcome: TrainingOutcome::Running,
                cancel: cancel.clone(),
                spec,
            },
        );
        if let Some(previous) = previous {
            previous.cancel.cancel();
        }
        cancel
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

impl Registry {
    /// The accepted trainings.
    pub fn trainings(&self) -> &Trainings {
        &self.trainings
    }

    /// Accepts `spec` for `name` and trains it in the background: checked, admitted and
    /// recorded (with its receipt) before it returns; `body` gives the answer to keep in the
    /// receipt. Conditions are decided as for [`Registry::put_with`].
    pub async fn put_async(
        self: &Arc<Self>,
        name: String,
        spec: serde_json::Value,
        conditions: WriteConditions,
        body: impl FnOnce(&Accepted) -> Vec<u8> + Send + 'static,
    ) -> Result<Written<Accepted>> {
        let deadline = self.deadline();
        let runtime = self.admit(&name, spec)?;
        // the latest write wins: a running training of the name lets go of the lock
        self.trainings.cancel(&name);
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

    /// Trains the accepted training of `name` under its write lock, commits it and serves it;
    /// a failure is kept for the state to show.
    async fn train_in_background(
        self: Arc<Self>,
        name: String,
        runtime: Runtime,
        accepted_at_ms: i64,
        cancel: Cancel,
    ) {
        let guard = self.lock(&name).await;
        let this = self.clone();
        let (for_work, for_work_cancel) = (name.clone(), cancel.clone());
        let outcome = blocking(move || {
            let _guard = guard;
            this.train_pending(&for_work, runtime, accepted_at_ms, &for_work_cancel)
        })
        .await;
        let failure = match outcome {
            Ok(()) => None,
            // superseded by a later write, which owns the name now
            Err(_) if cancel.is_cancelled() => None,
            Err(RegistryError::Store(StoreError::Superseded(_))) => None,
            Err(e) => {
                tracing::warn!(environment = %name, error = %e, "asynchronous training failed");
                Some(e)
            }
        };
        if cancel.is_cancelled() || failure.is_some() {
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

    /// The blocking part of a background training: fit, commit (only while it is still the
    /// name's pending training), serve.
    fn train_pending(
        &self,
        name: &str,
        runtime: Runtime,
        accepted_at_ms: i64,
        cancel: &Cancel,
    ) -> Result<()> {
        if cancel.is_cancelled() || !self.trainings.is_current(name, accepted_at_ms) {
            return Err(RegistryError::Store(StoreError::Superseded(
                name.to_string(),
            )));
        }
        let started = std::time::Instant::now();
        let mut options = self.options.clone();
        options.fit_options.cancel = cancel.clone();
        let (model, ledger) = training::train(&runtime, &options)?;
        let fit_seconds = started.elapsed().as_secs_f64();
        let samples = model.len();
        let previous = self.get(name);
        let mut environment = Environment::replacing(
            name.to_string(),
            runtime,
            model,
            ledger,
            previous.as_deref(),
        );
        if cancel.is_cancelled() {
            return Err(RegistryError::Store(StoreError::Superseded(
                name.to_string(),
            )));
        }
        self.commit_training(&mut environment, accepted_at_ms)?;
        let environment = Arc::new(environment);
        self.install(environment.clone());
        super::log_fit(&environment, "put", fit_seconds, samples);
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

    /// Trains again every training the store holds as pending (accepted before a restart).
    /// A spec this server no longer admits is dropped and shown as failed. Call once, after
    /// [`Registry::rebuild`], inside the runtime.
    pub async fn resume_trainings(self: &Arc<Self>) -> Result<usize> {
        let store = self.store.clone();
        let pending = blocking(move || Ok(store.pending_trainings()?)).await?;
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
