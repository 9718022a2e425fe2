//! Per-environment series, kept beside the registry and rendered from its list at each
//! scrape, so that they exist exactly while their environment does.
//!
//! The recorder of metrics-exporter-prometheus 0.18 keeps every series it was ever given and
//! has no way to delete one; an `environment` label written into it would outlive a `DELETE`
//! forever, and a label taken from a request path would let any client create series. Here
//! the counters and histograms of an environment live in a map keyed by its name and its
//! creation time; [`EnvironmentMetrics::render`] writes the series of the environments the
//! registry lists (creating their zero series on first sight), and drops those of any other
//! name. A `DELETE` also drops them at once, and a re-created environment of the same name
//! starts from zero (its creation time differs).

use crate::registry::Environment;
use axum::http::StatusCode;
use clearance_api::query::QueryMode;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// Buckets of the per-environment query latency, seconds.
const QUERY_BUCKETS: &[f64] = &[
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
];

/// Buckets of the configurations per query.
const BATCH_BUCKETS: &[f64] = &[
    1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0,
];

/// How a request ended, from its status.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// 1xx to 3xx.
    Success,
    /// 4xx.
    ClientError,
    /// 5xx.
    ServerError,
}

impl Outcome {
    const ALL: [Outcome; 3] = [Outcome::Success, Outcome::ClientError, Outcome::ServerError];

    /// The outcome of an answer with `status`.
    pub fn of(status: StatusCode) -> Self {
        if status.is_server_error() {
            Outcome::ServerError
        } else if status.is_client_error() {
            Outcome::ClientError
        } else {
            Outcome::Success
        }
    }

    fn as_str(self) -> &'static str {
        match self {
            Outcome::Success => "success",
            Outcome::ClientError => "client_error",
            Outcome::ServerError => "server_error",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// A write to an environment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Operation {
    /// `PUT /v1/environments/{name}`.
    Put,
    /// `POST /v1/environments/{name}/samples`.
    Samples,
}

impl Operation {
    const ALL: [Operation; 2] = [Operation::Put, Operation::Samples];

    fn as_str(self) -> &'static str {
        match self {
            Operation::Put => "put",
            Operation::Samples => "samples",
        }
    }
}

fn mode_index(mode: QueryMode) -> usize {
    QueryMode::ALL.iter().position(|m| *m == mode).unwrap_or(0)
}

/// A histogram of fixed buckets: per-bucket counts (the last is `+Inf`), sum and count.
#[derive(Debug)]
struct Histogram {
    bounds: &'static [f64],
    counts: Vec<AtomicU64>,
    sum_bits: AtomicU64,
}

impl Histogram {
    fn new(bounds: &'static [f64]) -> Self {
        Self {
            bounds,
            counts: (0..=bounds.len()).map(|_| AtomicU64::new(0)).collect(),
            sum_bits: AtomicU64::new(0f64.to_bits()),
        }
    }

    fn record(&self, value: f64) {
        if !value.is_finite() {
            return;
        }
        let i = self
            .bounds
            .iter()
            .position(|b| value <= *b)
            .unwrap_or(self.bounds.len());
        self.counts[i].fetch_add(1, Ordering::Relaxed);
        let _ = self
            .sum_bits
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |bits| {
                Some((f64::from_bits(bits) + value).to_bits())
            });
    }

    /// Writes `name_bucket`, `name_sum` and `name_count` lines with `labels` (already
    /// formatted, without braces).
    fn render(&self, out: &mut String, name: &str, labels: &str) {
        let mut cumulative = 0u64;
        for (i, count) in self.counts.iter().enumerate() {
            cumulative += count.load(Ordering::Relaxed);
            let le = match self.bounds.get(i) {
                Some(b) => format!("{b}"),
                None => "+Inf".to_string(),
            };
            let _ = writeln!(out, "{name}_bucket{{{labels},le=\"{le}\"}} {cumulative}");
        }
        let sum = f64::from_bits(self.sum_bits.load(Ordering::Relaxed));
        let _ = writeln!(out, "{name}_sum{{{labels}}} {sum}");
        let _ = writeln!(out, "{name}_count{{{labels}}} {cumulative}");
    }
}

/// The series of one environment.
#[derive(Debug)]
struct Series {
    created_at_ms: i64,
    /// `[mode][outcome]`.
    queries: Vec<[AtomicU64; 3]>,
    /// Configurations answered by successful queries, per mode.
    configurations: Vec<AtomicU64>,
    /// Per mode.
    query_seconds: Vec<Histogram>,
    batch: Histogram,
    /// `[operation][outcome]`.
    writes: [[AtomicU64; 3]; 2],
}

impl Series {
    fn new(created_at_ms: i64) -> Self {
        let modes = QueryMode::ALL.len();
        Self {
            created_at_ms,
            queries: (0..modes).map(|_| Default::default()).collect(),
            configurations: (0..modes).map(|_| AtomicU64::new(0)).collect(),
            query_seconds: (0..modes).map(|_| Histogram::new(QUERY_BUCKETS)).collect(),
            batch: Histogram::new(BATCH_BUCKETS),
            writes: Default::default(),
        }
    }
}

/// Per-environment request series.
#[derive(Debug, Default)]
pub struct EnvironmentMetrics {
    series: Mutex<HashMap<String, Arc<Series>>>,
}

/// A finished query, as the request log and the metrics see it.
#[derive(Debug, Clone, Copy)]
pub struct QueryRecord {
    /// The mode asked for.
    pub mode: QueryMode,
    /// Configurations in the request.
    pub batch: usize,
    /// The answer's status.
    pub status: StatusCode,
    /// Time to answer.
    pub seconds: f64,
}

impl EnvironmentMetrics {
    /// The series of `environment` (created on first use, reset when the name was re-created).
    fn of(&self, environment: &Environment) -> Arc<Series> {
        let mut map = self.series.lock().unwrap_or_else(|p| p.into_inner());
        match map.get(&environment.name) {
            Some(s) if s.created_at_ms == environment.created_at_ms => s.clone(),
            _ => {
                let s = Arc::new(Series::new(environment.created_at_ms));
                map.insert(environment.name.clone(), s.clone());
                s
            }
        }
    }

    /// Counts a query to `environment`.
    pub fn record_query(&self, environment: &Environment, query: QueryRecord) {
        let s = self.of(environment);
        let mode = mode_index(query.mode);
        let outcome = Outcome::of(query.status);
        s.queries[mode][outcome.index()].fetch_add(1, Ordering::Relaxed);
        s.query_seconds[mode].record(query.seconds);
        if outcome == Outcome::Success {
            s.configurations[mode].fetch_add(query.batch as u64, Ordering::Relaxed);
        }
        s.batch.record(query.batch as f64);
    }

    /// Counts a write to `environment`.
    pub fn record_write(
        &self,
        environment: &Environment,
        operation: Operation,
        status: StatusCode,
    ) {
        let s = self.of(environment);
        s.writes[operation as usize][Outcome::of(status).index()].fetch_add(1, Ordering::Relaxed);
    }

    /// Drops the series of `name` (after a delete).
    pub fn remove(&self, name: &str) {
        self.series
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(name);
    }

    /// Writes the per-environment families for `environments` (the registry's list, by name)
    /// and forgets the series of every other name.
    pub fn render(&self, environments: &[Arc<Environment>], out: &mut String) {
        let series: Vec<(&Environment, Arc<Series>)> = environments
            .iter()
            .map(|e| (e.as_ref(), self.of(e)))
            .collect();
        {
            let mut map = self.series.lock().unwrap_or_else(|p| p.into_inner());
            map.retain(|name, _| environments.iter().any(|e| &e.name == name));
        }
        let env_label = |e: &Environment| format!("environment=\"{}\"", escape(&e.name));

        header(out, "clearance_model_version", "gauge", "The model version an environment serves (starts at 1, +1 with every change of its model).");
        for (e, _) in &series {
            let _ = writeln!(
                out,
                "clearance_model_version{{{}}} {}",
                env_label(e),
                e.model_version
            );
        }
        header(
            out,
            "clearance_model_age_seconds",
            "gauge",
            "Seconds since the model version an environment serves was made (its updated_at): \
             an environment that learns or is uploaded to should not age for long.",
        );
        let now = crate::store::now_ms();
        for (e, _) in &series {
            let age = (now - e.updated_at_ms).max(0) as f64 / 1000.0;
            let _ = writeln!(out, "clearance_model_age_seconds{{{}}} {age}", env_label(e));
        }
        header(
            out,
            "clearance_training_samples",
            "gauge",
            "The training-set size of an environment's current model.",
        );
        for (e, _) in &series {
            let _ = writeln!(
                out,
                "clearance_training_samples{{{}}} {}",
                env_label(e),
                e.model.len()
            );
        }
        header(
            out,
            "clearance_environment_ready",
            "gauge",
            "1 while an environment's status is ready (it answers queries), else 0.",
        );
        for (e, _) in &series {
            let ready = u8::from(e.status().is_ready());
            let _ = writeln!(
                out,
                "clearance_environment_ready{{{}}} {ready}",
                env_label(e)
            );
        }
        header(out, "clearance_environment_queries_total", "counter", "Queries of an environment whose body was read, by mode and outcome (success, client_error, server_error).");
        for (e, s) in &series {
            for (m, mode) in QueryMode::ALL.iter().enumerate() {
                for outcome in Outcome::ALL {
                    let n = s.queries[m][outcome.index()].load(Ordering::Relaxed);
                    let _ = writeln!(
                        out,
                        "clearance_environment_queries_total{{{},mode=\"{}\",outcome=\"{}\"}} {n}",
                        env_label(e),
                        mode.as_str(),
                        outcome.as_str()
                    );
                }
            }
        }
        header(
            out,
            "clearance_environment_configurations_total",
            "counter",
            "Configurations answered by an environment's successful queries, by mode.",
        );
        for (e, s) in &series {
            for (m, mode) in QueryMode::ALL.iter().enumerate() {
                let n = s.configurations[m].load(Ordering::Relaxed);
                let _ = writeln!(
                    out,
                    "clearance_environment_configurations_total{{{},mode=\"{}\"}} {n}",
                    env_label(e),
                    mode.as_str()
                );
            }
        }
        header(
            out,
            "clearance_environment_query_duration_seconds",
            "histogram",
            "Time to answer a query of an environment, by mode.",
        );
        for (e, s) in &series {
            for (m, mode) in QueryMode::ALL.iter().enumerate() {
                let labels = format!("{},mode=\"{}\"", env_label(e), mode.as_str());
                s.query_seconds[m].render(
                    out,
                    "clearance_environment_query_duration_seconds",
                    &labels,
                );
            }
        }
        header(
            out,
            "clearance_environment_query_batch_size",
            "histogram",
            "Configurations per query of an environment.",
        );
        for (e, s) in &series {
            s.batch
                .render(out, "clearance_environment_query_batch_size", &env_label(e));
        }
        header(out, "clearance_environment_writes_total", "counter", "Writes to an environment whose body was read, by operation (put, samples) and outcome.");
        for (e, s) in &series {
            for operation in Operation::ALL {
                for outcome in Outcome::ALL {
                    let n = s.writes[operation as usize][outcome.index()].load(Ordering::Relaxed);
                    let _ = writeln!(
                        out,
                        "clearance_environment_writes_total{{{},operation=\"{}\",outcome=\"{}\"}} {n}",
                        env_label(e),
                        operation.as_str(),
                        outcome.as_str()
                    );
                }
            }
        }
    }
}

/// Writes the server-wide gauges of the registry's state.
pub fn render_server(
    out: &mut String,
    environments: usize,
    quarantined: &[(String, String)],
    ready: bool,
    draining: bool,
) {
    header(
        out,
        "clearance_environments",
        "gauge",
        "Environments served.",
    );
    let _ = writeln!(out, "clearance_environments {environments}");
    header(
        out,
        "clearance_ready",
        "gauge",
        "1 while /readyz answers 200 (stored models loaded, not draining), else 0.",
    );
    let _ = writeln!(out, "clearance_ready {}", u8::from(ready && !draining));
    header(
        out,
        "clearance_draining",
        "gauge",
        "1 from the shutdown signal on (in-flight requests finishing), else 0.",
    );
    let _ = writeln!(out, "clearance_draining {}", u8::from(draining));
    header(
        out,
        "clearance_environments_quarantined",
        "gauge",
        "Environments stored but not served: their stored state could not be loaded at start \
         (GET /v1/environments lists them with the reason).",
    );
    let _ = writeln!(
        out,
        "clearance_environments_quarantined {}",
        quarantined.len()
    );
    if !quarantined.is_empty() {
        header(
            out,
            "clearance_environment_quarantined",
            "gauge",
            "1 for each quarantined environment.",
        );
        for (name, _) in quarantined {
            let _ = writeln!(
                out,
                "clearance_environment_quarantined{{environment=\"{}\"}} 1",
                escape(name)
            );
        }
    }
}

/// The asynchronous trainings: `queued` waiting for one of the `max` slots, `running`.
pub fn render_trainings(out: &mut String, queued: usize, running: usize, max: usize) {
    header(
        out,
        "clearance_trainings",
        "gauge",
        "Trainings accepted with Prefer: respond-async, by state: queued (waiting for a slot) \
         or running.",
    );
    let _ = writeln!(out, "clearance_trainings{{state=\"queued\"}} {queued}");
    let _ = writeln!(out, "clearance_trainings{{state=\"running\"}} {running}");
    header(
        out,
        "clearance_trainings_max",
        "gauge",
        "Trainings that may run at once (--max-trainings).",
    );
    let _ = writeln!(out, "clearance_trainings_max {max}");
}

fn header(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(
        out,
        "# HELP {name} {}",
        help.replace('\\', "\\\\").replace('\n', "\\n")
    );
    let _ = writeln!(out, "# TYPE {name} {kind}");
}

/// A label value escaped for the text format.
fn escape(value: &str) -> String {
    value
        .replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histograms_are_cumulative_with_sum_and_count() {
        let h = Histogram::new(&[1.0, 10.0]);
        for v in [0.5, 1.0, 3.0, 100.0, f64::NAN] {
            h.record(v);
        }
        let mut out = String::new();
        h.render(&mut out, "x", "a=\"b\"");
        assert_eq!(
            out,
            "x_bucket{a=\"b\",le=\"1\"} 2\nx_bucket{a=\"b\",le=\"10\"} 3\n\
             x_bucket{a=\"b\",le=\"+Inf\"} 4\nx_sum{a=\"b\"} 104.5\nx_count{a=\"b\"} 4\n"
        );
    }

    #[test]
    fn outcomes_follow_the_status_class() {
        assert_eq!(Outcome::of(StatusCode::OK), Outcome::Success);
        assert_eq!(Outcome::of(StatusCode::CREATED), Outcome::Success);
        assert_eq!(Outcome::of(StatusCode::NOT_FOUND), Outcome::ClientError);
        assert_eq!(Outcome::of(StatusCode::BAD_GATEWAY), Outcome::ServerError);
    }

    #[test]
    fn label_values_are_escaped() {
        assert_eq!(escape("a\"b\\c\nd"), "a\\\"b\\\\c\\nd");
    }
}
