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
//! Learning must not slow queries down: a learned append takes at most [`MAX_BATCH`] readings
//! (the rest wait for the next interval) and runs on one process-wide thread of lowered
//! scheduling priority ([`pool`]), with the maths' parallel loops confined to it, so queries
//! keep the other cores and win the shared one.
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

/// Most readings one learned append takes.
pub const MAX_BATCH: usize = 1024;

/// Nice value of the learning thread (Linux: per thread; 19 is the lowest priority).
const NICENESS: i32 = 15;

/// The pool of one low-priority thread that every learned append runs on: its parallel loops
/// (rayon) stay on that thread instead of taking every core from the queries.
pub(super) fn pool() -> &'static rayon::ThreadPool {
    static POOL: std::sync::LazyLock<rayon::ThreadPool> = std::sync::LazyLock::new(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .thread_name(|_| "clearance-learn".into())
            .start_handler(|_| lower_priority())
            .build()
            .expect("one thread for learning")
    });
    &POOL
}

/// Lowers the calling thread's scheduling priority (Linux: `setpriority` on a thread id applies
/// to that thread only; elsewhere nothing is changed).
fn lower_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: setpriority has no memory-safety preconditions; who = 0 is the calling thread.
    unsafe {
        libc::setpriority(libc::PRIO_PROCESS, 0, NICENESS);
    }
}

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
    /// Appends that failed in a row (a full store, the database away): each waits twice as
    /// long as the one before, at most [`MAX_BACKOFF`].
    failures: u32,
    /// When the last failure was logged (at most one line per [`WARN_EVERY`]).
    last_warned: Option<Instant>,
}

/// The longest wait between two attempts of a failing learned append.
pub const MAX_BACKOFF: Duration = Duration::from_secs(60);

/// At most one WARN line per environment per this long while its appends keep failing.
pub const WARN_EVERY: Duration = Duration::from_secs(60);

/// The wait before the next attempt after `failures` failed appends in a row: the interval
/// doubled per failure, at most [`MAX_BACKOFF`] (and never less than the interval).
pub fn backoff(interval: Duration, failures: u32) -> Duration {
    let doubled = interval.saturating_mul(1u32 << failures.min(20));
    doubled.min(MAX_BACKOFF).max(interval)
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

    /// How long the drainer of `name` waits before its next append: the interval after the
    /// last one, longer after failures ([`backoff`]).
    fn wait(&self, name: &str, interval: Duration) -> Duration {
        let queues = self.queues.lock().unwrap_or_else(|p| p.into_inner());
        queues.get(name).map_or(Duration::ZERO, |q| {
            q.last_applied.map_or(Duration::ZERO, |t| {
                let wait = match q.failures {
                    0 => interval,
                    n => backoff(interval, n),
                };
                (t + wait).saturating_duration_since(Instant::now())
            })
        })
    }

    /// Counts a failed append of `name`; `Some(failures so far)` when it is to be logged
    /// (the first, then at most one per [`WARN_EVERY`]).
    fn failed(&self, name: &str) -> Option<u32> {
        let mut queues = self.queues.lock().unwrap_or_else(|p| p.into_inner());
        let queue = queues.get_mut(name)?;
        queue.failures = queue.failures.saturating_add(1);
        let now = Instant::now();
        let log = queue
            .last_warned
            .is_none_or(|t| now.duration_since(t) >= WARN_EVERY);
        if log {
            queue.last_warned = Some(now);
        }
        log.then_some(queue.failures)
    }

    /// Counts a successful append of `name`; the failures it ends, if any.
    fn succeeded(&self, name: &str) -> u32 {
        let mut queues = self.queues.lock().unwrap_or_else(|p| p.into_inner());
        queues.get_mut(name).map_or(0, |q| {
            q.last_warned = None;
            std::mem::take(&mut q.failures)
        })
    }

    /// Takes the oldest [`MAX_BATCH`] readings waiting for `name`; `None` (and the queue
    /// marked undrained, so that the next offer starts a task) when nothing waits.
    fn take(&self, name: &str) -> Option<Batch> {
        let mut queues = self.queues.lock().unwrap_or_else(|p| p.into_inner());
        let queue = queues.get_mut(name)?;
        if queue.distances.is_empty() {
            queue.draining = false;
            return None;
        }
        let n = queue.distances.len().min(MAX_BATCH);
        Some(Batch {
            runtime: queue.runtime,
            configurations: queue.configurations.drain(..n).collect(),
            distances: queue.distances.drain(..n).collect(),
            readings: queue.readings.drain(..n).collect(),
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

/// Drains the queue of `name`: waits out the interval, appends what waits (at most
/// [`MAX_BATCH`]) as one write, and repeats until the queue is empty. A failed append (a full
/// store, the database away) is retried after an exponential back-off ([`backoff`]: the
/// interval doubled per failure in a row, at most [`MAX_BACKOFF`]), logged at WARN at most
/// once per [`WARN_EVERY`] and counted in `clearance_learned_appends_failed_total`; readings
/// refused as invalid, or of an environment gone or replaced, are dropped.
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
                let ended = registry.learning.succeeded(&name);
                if ended > 0 {
                    tracing::info!(environment = %name, failed_appends = ended, "learning appends succeed again");
                }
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
                metrics::counter!("clearance_learned_appends_failed_total").increment(1);
                registry.learning.put_back(&name, batch);
                if let Some(failures) = registry.learning.failed(&name) {
                    let retry_in = backoff(interval, failures);
                    tracing::warn!(
                        environment = %name,
                        error = %e,
                        failed_appends = failures,
                        retry_in_ms = retry_in.as_millis() as u64,
                        "learning append failed; retrying with back-off (logged at most once a minute)"
                    );
                }
            }
        }
        registry.learning.applied(&name);
    }
}
