//! Replicas that follow each other through a shared store.
//!
//! Over a store that other processes write too ([`crate::store::Store::watch`] gives events), every
//! replica keeps serving what the store holds:
//! - a change committed anywhere ([`StoreEvent::Changed`], a `NOTIFY` sent at commit) is
//!   applied by [`Registry::sync_blocking`]: when the stored version is the served one plus one
//!   new append segment, the served model is extended by exactly that append (the operation the
//!   writer did, so the same model bit for bit) and checked against the stored model state;
//!   otherwise (a refit, dropped samples, a replacement, a new environment) the environment is
//!   rebuilt from the store as at start-up. A removed environment stops being served;
//! - on (re)connection and every reconciliation interval, every environment's stored version
//!   is compared with the served one, for notifications missed while disconnected;
//! - the served version never goes backwards: a stored version not newer than the served one
//!   (of the same environment: same creation time) is left alone;
//! - a write built on a stale model is refused by the store ([`StoreError::Conflict`]): a
//!   replacement is committed again over the stored version, an upload is built again on the
//!   stored model ([`MAX_CONFLICT_RETRIES`] times at most, each after a random wait of up to
//!   5, 10, 20, 40 and 80 ms, so that replicas refused at the same moment do not collide
//!   again in step).
//!
//! Everything that changes a name's served model here holds the name's write lock, so it is
//! ordered with this replica's own writes.

use super::training;
use super::write::WriteTicket;
use super::{blocking, conditions, Environment, Registry, RegistryError, Result};
use super::{WriteConditions, Written};
use crate::store::{PutOptions, StoreError, StoreEvent, StoredEnvironment};
use clearance_api::query::SamplesRequest;
use std::collections::BTreeSet;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::mpsc::UnboundedReceiver;

/// How many times a write refused as stale is built again before it is answered with the
/// conflict (503 `write_conflict`, to be retried by the client).
pub const MAX_CONFLICT_RETRIES: usize = 5;

/// The most a write waits before it is built again after its `attempt`-th refusal (counted
/// from 0): doubling from 5 ms, at most 80 ms, so that all the retries of a write wait at most
/// 155 ms in all.
fn conflict_backoff_cap(attempt: usize) -> Duration {
    Duration::from_millis(5 << attempt.min(4))
}

/// How long a refused write waits before it is built again: uniformly random up to
/// [`conflict_backoff_cap`]. Replicas that refused each other's writes at the same moment
/// would otherwise rebuild and commit at the same moment again, and again (full jitter).
fn conflict_backoff(attempt: usize) -> Duration {
    // a v4 UUID's random bits: jitter needs no stronger source
    let unit = (uuid::Uuid::new_v4().as_u64_pair().0 >> 11) as f64 / (1u64 << 53) as f64;
    conflict_backoff_cap(attempt).mul_f64(unit)
}

/// What [`Registry::sync_blocking`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Synced {
    /// The served version is the stored one (or newer).
    Unchanged,
    /// The stored version is served now, built by appending its last segment.
    Appended(u64),
    /// The stored version is served now, rebuilt from the store.
    Rebuilt(u64),
    /// The environment is no longer stored and no longer served.
    Removed,
}

/// The bits of every float, for an exact comparison (`-0.0` is not `0.0`).
fn same_rows(a: &[Vec<f64>], b: &[Vec<f64>]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| same_floats(x, y))
}

fn same_floats(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

impl Registry {
    /// Where the store keeps its data (no password), for logs.
    pub fn store_location(&self) -> String {
        self.store.location()
    }

    /// Whether writes can reach the store now (always, for the embedded store).
    pub fn store_available(&self) -> bool {
        self.store.is_available()
    }

    /// The store's change events, when other processes write it too (see
    /// [`crate::store::Store::watch`]).
    pub fn watch_store(&self) -> Option<UnboundedReceiver<StoreEvent>> {
        self.store.watch()
    }

    /// Serves what the store holds for `name`. Blocking; the caller holds the name's write
    /// lock.
    pub fn sync_blocking(&self, name: &str) -> Result<Synced> {
        let stored = self.store.load(name)?;
        let current = self.get(name);
        let stored = match (stored, current.as_ref()) {
            (None, None) => return Ok(Synced::Unchanged),
            (None, Some(_)) => {
                self.forget_served(name);
                tracing::info!(environment = %name, "removed in the store; no longer served");
                return Ok(Synced::Removed);
            }
            (Some(s), Some(c))
                if s.record.created_at_ms == c.created_at_ms
                    && s.record.model_version <= c.model_version =>
            {
                return Ok(Synced::Unchanged)
            }
            (Some(s), _) => s,
        };
        let version = stored.record.model_version;
        let (environment, synced) = match current.as_ref().and_then(|c| self.appended(c, &stored)) {
            Some(environment) => (environment, Synced::Appended(version)),
            None => (
                training::rebuild(stored, &self.options)?,
                Synced::Rebuilt(version),
            ),
        };
        self.install(Arc::new(environment));
        tracing::debug!(environment = %name, model_version = version, ?synced, "followed the store");
        Ok(synced)
    }

    /// The stored version built from `current` by the one append that made it, when that is
    /// what happened (and gives the stored model state); `None` otherwise.
    fn appended(&self, current: &Environment, stored: &StoredEnvironment) -> Option<Environment> {
        let record = &stored.record;
        let n = current.model.len();
        let added = stored.configurations.len().checked_sub(n)?;
        let is_one_append = record.model_version == current.model_version + 1
            && record.created_at_ms == current.created_at_ms
            && *record.spec == *current.runtime.spec_text
            && added > 0
            && stored.segments.last() == Some(&added)
            && same_rows(&stored.configurations[..n], current.model.configurations())
            && same_floats(&stored.distances[..n], current.model.distances());
        if !is_one_append {
            return None;
        }
        // the samples' origins (and the readings each label averages) are the store's; the
        // model must give the rest of its state
        let ledger = record
            .state
            .ledger()
            .clone()
            .for_stored(stored.configurations.len())?;
        let weights = ledger.weights_of(ledger.len() - added, added);
        let model = current
            .model
            .append_weighted(
                stored.configurations[n..].to_vec(),
                stored.distances[n..].to_vec(),
                &weights,
                Some(current.runtime.max_samples),
                &clearance_core::cancel::Cancel::new(),
            )
            .ok()?;
        if training::state(&model, &ledger) != record.state {
            return None;
        }
        Some(Environment {
            name: current.name.clone(),
            runtime: current.runtime.clone(),
            model: Arc::new(model),
            ledger: Arc::new(ledger),
            model_version: record.model_version,
            created_at_ms: record.created_at_ms,
            updated_at_ms: record.updated_at_ms,
        })
    }

    /// Commits a new or replaced environment. When the store refuses it as stale (another
    /// replica created, replaced, changed or removed the name first), the replacement, which
    /// does not depend on the old model, is committed again as the next version of what is
    /// stored. Returns whether the name was new to the store.
    ///
    /// With preconditions (`If-Match`, `If-None-Match`), a refused write is committed again
    /// only when they hold over the stored version too; `PreconditionFailed` otherwise. The
    /// receipt of an idempotent write is stored with it.
    pub(super) fn commit_put(
        &self,
        environment: &mut Environment,
        conditions: &WriteConditions,
    ) -> Result<bool> {
        let mut attempts = 0;
        loop {
            let created = environment.model_version == 1;
            let status = if created { 201 } else { 200 };
            let receipt = conditions.receipt(
                &environment.name,
                status,
                conditions::state_body(environment),
            );
            let outcome = self.store.put(
                &super::record(environment),
                environment.model.configurations(),
                environment.model.distances(),
                PutOptions {
                    receipt: receipt.as_ref(),
                    ..PutOptions::default()
                },
            );
            match outcome {
                Ok(()) => return Ok(created),
                Err(StoreError::Conflict { found, .. }) if attempts < MAX_CONFLICT_RETRIES => {
                    if conditions.asks_version() {
                        conditions.check_stored(found.as_ref())?;
                    }
                    std::thread::sleep(conflict_backoff(attempts));
                    attempts += 1;
                    environment.rebase(found.as_ref());
                }
                Err(e) => return Err(e.into()),
            }
        }
    }

    /// An upload, built again on the stored model when the store refuses it as stale.
    pub(super) fn append_following(
        &self,
        name: &str,
        request: &SamplesRequest,
        conditions: &WriteConditions,
        ticket: &WriteTicket,
    ) -> Result<Written<Arc<Environment>>> {
        let mut attempts = 0;
        loop {
            match self.append_blocking(name, request, conditions, ticket) {
                Err(RegistryError::Store(StoreError::Conflict { .. }))
                    if attempts < MAX_CONFLICT_RETRIES =>
                {
                    ticket.resume();
                    std::thread::sleep(conflict_backoff(attempts));
                    attempts += 1;
                    self.sync_blocking(name)?;
                }
                Err(RegistryError::Store(StoreError::NotFound(_))) => {
                    // removed by another replica: stop serving it too
                    self.sync_blocking(name)?;
                    return Err(RegistryError::NotFound(name.to_string()));
                }
                outcome => return outcome,
            }
        }
    }

    /// Brings `name` to what the store holds, under its write lock.
    async fn sync(self: &Arc<Self>, name: String) -> Result<Synced> {
        let guard = self.lock(&name).await;
        let this = self.clone();
        blocking(move || {
            let _guard = guard;
            this.sync_blocking(&name)
        })
        .await
    }

    /// Compares every stored version with the served one and syncs those that differ.
    async fn reconcile(self: &Arc<Self>) -> Result<()> {
        let store = self.store.clone();
        let stored = blocking(move || Ok(store.versions()?)).await?;
        let mut names = BTreeSet::new();
        for s in &stored {
            match self.get(&s.name) {
                Some(c)
                    if c.created_at_ms == s.created_at_ms && c.model_version >= s.model_version => {
                }
                Some(_) | None => {
                    names.insert(s.name.clone());
                }
            }
        }
        let stored_names: BTreeSet<&str> = stored.iter().map(|s| s.name.as_str()).collect();
        for served in self.list() {
            if !stored_names.contains(served.name.as_str()) {
                names.insert(served.name.clone());
            }
        }
        for name in names {
            self.sync_logged(name).await;
        }
        Ok(())
    }

    async fn sync_logged(self: &Arc<Self>, name: String) {
        if let Err(e) = self.sync(name.clone()).await {
            tracing::warn!(environment = %name, error = %e, "could not follow a change in the store");
        }
    }

    /// Applies the store's `events` (and reconciles every `interval`) until they end. Start it
    /// after the start-up rebuild.
    pub async fn follow(
        self: Arc<Self>,
        mut events: UnboundedReceiver<StoreEvent>,
        interval: Duration,
    ) {
        let mut tick = tokio::time::interval(interval);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                event = events.recv() => {
                    let Some(event) = event else { return };
                    // a burst of notifications: each name once, in name order
                    let mut changed = BTreeSet::new();
                    let mut reconcile = false;
                    let mut next = Some(event);
                    while let Some(event) = next {
                        match event {
                            StoreEvent::Changed { name, stored } => {
                                // this replica's own writes, and changes already applied
                                let served = self.get(&name);
                                let covered = match (&stored, &served) {
                                    (Some(s), Some(c)) => {
                                        s.created_at_ms == c.created_at_ms
                                            && s.model_version <= c.model_version
                                    }
                                    _ => false,
                                };
                                if !covered {
                                    changed.insert(name);
                                }
                            }
                            StoreEvent::Connected => reconcile = true,
                            StoreEvent::Lost(_) => {}
                        }
                        next = events.try_recv().ok();
                    }
                    for name in changed {
                        self.sync_logged(name).await;
                    }
                    if reconcile {
                        self.reconcile_logged().await;
                    }
                }
                _ = tick.tick() => {
                    if self.store.is_available() {
                        self.reconcile_logged().await;
                    }
                }
            }
        }
    }

    async fn reconcile_logged(self: &Arc<Self>) {
        if let Err(e) = self.reconcile().await {
            tracing::warn!(error = %e, "could not compare the served environments with the store");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conflict_backoffs_are_random_within_their_doubling_caps() {
        let caps: Vec<u128> = (0..=MAX_CONFLICT_RETRIES)
            .map(|a| conflict_backoff_cap(a).as_millis())
            .collect();
        assert_eq!(caps, [5, 10, 20, 40, 80, 80]);
        let total: Duration = (0..MAX_CONFLICT_RETRIES).map(conflict_backoff_cap).sum();
        assert_eq!(total, Duration::from_millis(155));
        for attempt in 0..MAX_CONFLICT_RETRIES {
            let waits: Vec<Duration> = (0..200).map(|_| conflict_backoff(attempt)).collect();
            let cap = conflict_backoff_cap(attempt);
            assert!(waits.iter().all(|w| *w < cap), "attempt {attempt}");
            // spread over the range, not one fixed wait: replicas must fall out of step
            let (low, high) = (cap.mul_f64(0.25), cap.mul_f64(0.75));
            assert!(waits.iter().any(|w| *w < low) && waits.iter().any(|w| *w > high));
        }
    }
}
