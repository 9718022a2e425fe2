//! Learning from the sensor: the averaged readings that hybrid and oracle queries take become
//! training samples of their environment (`model.learn_from_oracle`).
//!
//! A query only hands its readings over ([`Learning::offer`], a short critical section); it
//! answers from the version it started on and never waits for learning. The readings wait in
//! a per-environment queue; one background task per environment with readings waiting appends
//! them as one write (the ordinary write path: serialised with the other writes to that name,
//! committed to the store before it is served, one new model version) at most once per
//! `learn_interval_ms`, and exits when the queue is empty. Readings are labelled with the noise
//! of an average of `oracle_samples` readings, and never enter the calibration residuals: they
//! are not exchangeable with uniform queries (see the README's section on learning).
//!
//! Readings still waiting when the process stops are lost: nothing acknowledged them. Readings
//! offered by a version whose environment has since been replaced (a new spec) or deleted are
//! dropped, and the queue keeps at most `max_samples` readings (the oldest go first); both are
//! counted in `clearance_learned_readings_dropped_total`.

use super::{Environment, Registry};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::time::Instant;

/// Readings waiting to be learned by one environment.
#[derive(Debug, Default)]
struct Queue {
    /// The spec they were taken under ([`runtime_id`]); readings of another spec replace
    /// them.
    runtime: u64,
    configurations: Vec<Vec<f64>>,
    distances: Vec<f64>,
    readings: Vec<u32>,
    /// A task is draining this queue.
    draining: bool,
    /// When the last append of learned readings ended.
    last_applied: Option<Instant>,
}

/// A batch taken off a queue.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Batch {
    /// The spec they were taken under ([`runtime_id`]).
    pub runtime: u64,
    /// Configurations.
    pub configurations: Vec<Vec<f64>>,
    /// Averaged readings.
    pub distances: Vec<f64>,
    /// Readings per label.
    pub readings: Vec<u32>,
}

/// The queues of every environment.
#[derive(Debug, Default)]
pub(super) struct Learning {
    queues: Mutex<HashMap<String, Queue>>,
}

/// The identity of an environment's spec across its model versions.
pub(super) fn runtime_id(environment: &Environment) -> u64 {
    environment.runtime.generation
}

fn dropped(count: usize, reason: &'static str) {
    if count > 0 {
        metrics::counter!("clearance_learned_readings_dropped_total", "reason" => reason)
            .increment(count as u64);
    }
}

impl Learning {
    /// Queues readings taken from `environment`; `true` when no task drains its queue yet
    /// (the caller starts one).
    pub fn offer(
        &self,
        environment: &Environment,
        configurations: Vec<Vec<f64>>,
        distances: Vec<f64>,
        readings: u32,
    ) -> bool {
        let id = runtime_id(environment);
        let mut queues = self.queues.lock().unwrap_or_else(|p| p.into_inner());
        let queue = queues.entry(environment.name.clone()).or_default();
        if queue.runtime != id {
            dropped(queue.distances.len(), "replaced");
            queue.configurations.clear();
            queue.distances.clear();
            queue.readings.clear();
            queue.runtime = id;
        }
        let n = distances.len();
        queue.configurations.extend(configurations);
        queue.distances.extend(distances);
        queue.readings.extend(std::iter::repeat_n(readings, n));
        let excess = queue
            .distances
            .len()
            .saturating_sub(environment.runtime.max_samples);
        if excess > 0 {
            queue.configurations.drain(..excess);
            queue.distances.drain(..excess);
            queue.readings.drain(..excess);
            dropped(excess, "queue_full");
        }
        metrics::counter!("clearance_learned_readings_offered_total").increment(n as u64);
        let start = !queue.draining;
        queue.draining = true;
        start
    }

    /// How long the drainer of `name` waits before its next append.
    fn wait(&self, name: &str, interval: Duration) -> Duration {
        let queues = self.queues.lock().unwrap_or_else(|p| p.into_inner());
        queues
            .get(name)
            .and_then(|q| q.last_applied)
            .map_or(Duration::ZERO, |t| {
                (t + interval).saturating_duration_since(Instant::now())
            })
    }

    /// Takes everything waiting for `name`; `None` (and the queue marked undrained, so that
    /// the next offer starts a task) when nothing waits.
    fn take(&self, name: &str) -> Option<Batch> {
        let mut queues = self.queues.lock().unwrap_or_else(|p| p.into_inner());
        let queue = queues.get_mut(name)?;
        if queue.distances.is_empty() {
            queue.draining = false;
            return None;
        }
        Some(Batch {
            runtime: queue.runtime,
            configurations: std::mem::take(&mut queue.configurations),
            distances: std::mem::take(&mut queue.distances),
            readings: std::mem::take(&mut queue.readings),
        })
    }

    /// Puts a batch whose append failed back in front of what arrived since (same spec only).
    fn put_back(&self, name: &str, batch: Batch) {
        let mut queues = self.queues.lock().unwrap_or_else(|p| p.into_inner());
        let Some(queue) = queues.get_mut(name) else {
            return;
        };
        if queue.runtime != batch.runtime {
            dropped(batch.distances.len(), "replaced");
            return;
        }
        let mut configurations = batch.configurations;
        configurations.append(&mut queue.configurations);
        queue.configurations = configurations;
        let mut distances = batch.distances;
        distances.append(&mut queue.distances);
        queue.distances = distances;
        let mut readings = batch.readings;
        readings.append(&mut queue.readings);
        queue.readings = readings;
    }

    fn applied(&self, name: &str) {
        let mut queues = self.queues.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(queue) = queues.get_mut(name) {
            queue.last_applied = Some(Instant::now());
        }
    }

    /// Forgets `name` (deleted): its waiting readings are dropped.
    pub fn forget(&self, name: &str) {
        let mut queues = self.queues.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(queue) = queues.get_mut(name) {
            dropped(queue.distances.len(), "deleted");
            queue.configurations.clear();
            queue.distances.clear();
            queue.readings.clear();
        }
    }
}

/// Drains the queue of `name`: waits out the interval, appends everything waiting as one
/// write, and repeats until the queue is empty. A failed append is retried after the interval
/// unless the environment is gone or its spec changed.
pub(super) async fn drain(registry: Arc<Registry>, name: String) {
    loop {
        let Some(current) = registry.get(&name) else {
            registry.learning.forget(&name);
            if registry.learning.take(&name).is_none() {
                return;
            }
            continue;
        };
        let interval = current.runtime.learn_interval;
        tokio::time::sleep(registry.learning.wait(&name, interval)).await;
        let Some(batch) = registry.learning.take(&name) else {
            return;
        };
        let count = batch.distances.len();
        match registry.learn(name.clone(), batch.clone()).await {
            Ok(environment) => {
                metrics::counter!("clearance_learned_readings_total").increment(count as u64);
                tracing::debug!(
                    environment = %name,
                    readings = count as u64,
                    model_version = environment.model_version,
                    "learned from the sensor"
                );
            }
            Err(super::RegistryError::NotFound(_)) => dropped(count, "deleted"),
            Err(super::RegistryError::InvalidSamples(m)) => {
                tracing::warn!(environment = %name, error = %m, "learned readings refused");
                dropped(count, "invalid");
            }
            Err(e) => {
                tracing::warn!(environment = %name, error = %e, "learning append failed; retrying");
                registry.learning.put_back(&name, batch);
            }
        }
        registry.learning.applied(&name);
    }
}
