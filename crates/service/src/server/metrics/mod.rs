//! The metrics of `/metrics`: what they are, where they come from, and why their labels are
//! bounded.
//!
//! Two sources make one Prometheus text page (format 0.0.4), every family with `# HELP` and
//! `# TYPE`:
//!
//! 1. **The process-wide recorder** (metrics-exporter-prometheus 0.18, [`install`]): series
//!    whose labels come from fixed sets, so they can live forever. Every one whose labels are
//!    known in advance is registered at zero when the recorder is installed, so that a
//!    dashboard's `rate()` sees it before its first event.
//!    - `clearance_http_requests_total` (counter), `clearance_http_request_duration_seconds`
//!      (histogram) by `method` (one of [`METHODS`], `other` for anything else), `route` (a
//!      template of [`super::ROUTES`] with `{name}` written `:name`, `unmatched` for any other
//!      path) and `status`; 404s and 405s included;
//!    - `clearance_http_requests_in_flight` (gauge): requests being answered now;
//!    - `clearance_requests_shed_total`: `/v1` requests refused with 503 `overloaded`;
//!      `clearance_requests_waiting` (gauge): requests waiting for a turn
//!      ([`super::concurrency`]); `clearance_turn_wait_seconds` (histogram) by `outcome`
//!      ([`TURN_OUTCOMES`]): how long they waited for it;
//!    - `clearance_request_body_bytes` (gauge): decoded request bodies held now, and
//!      `clearance_body_budget_refusals_total`: requests refused because they were at
//!      `--max-body-memory-mb` ([`super::bodies`]);
//!    - `clearance_connections_open` (gauge), `clearance_connections_evicted_total` and
//!      `clearance_connections_refused_total`: the connection cap of [`super::conn`];
//!    - `clearance_configurations_answered_total` by `source` (`model`, `oracle`, `exact`);
//!    - `clearance_oracle_duration_seconds` (histogram) by `oracle`: how long each sensor
//!      call took (the sensor is the slow part of a hybrid query);
//!    - `clearance_oracle_calls_total` by `oracle` (`simulated`, `http`),
//!      `clearance_oracle_failures_total` by `oracle` and `reason` (`timeout`, `unavailable`,
//!      `bad_response`, `unsupported`);
//!    - `clearance_fit_duration_seconds` (histogram) by `kind` ([`FIT_KINDS`]);
//!    - `clearance_learned_readings_offered_total`, `clearance_learned_readings_total` and
//!      `clearance_learned_readings_dropped_total` by `reason` ([`LEARNING_DROPS`]): readings
//!      taken by queries of environments that learn from them, learned, and dropped;
//!      `clearance_learned_appends_failed_total`: their appends that failed (retried with
//!      back-off);
//!    - `clearance_build_info{version, commit}` = 1 (`commit` only when the build had
//!      `CLEARANCE_COMMIT` set, as the Dockerfile does);
//!    - `process_cpu_seconds_total`, `process_resident_memory_bytes`,
//!      `process_virtual_memory_bytes`, `process_virtual_memory_max_bytes`,
//!      `process_open_fds`, `process_max_fds`, `process_start_time_seconds`,
//!      `process_threads`: the standard process metrics, collected at each scrape by
//!      metrics-process 2.4 (which is built on metrics 0.24, the version this exporter reads;
//!      its CPU counter counts whole seconds).
//! 2. **Registry state, rendered at scrape time** ([`environments`]): everything labelled by
//!    `environment`. These series exist exactly while the environment does: they are written
//!    from the registry's list at each scrape, so a deleted environment's series disappear
//!    with it (the exporter cannot delete a series), and a name that never existed never gets
//!    one (a request for an unknown environment is counted only in the HTTP families above).
//!    - `clearance_environments` (gauge), `clearance_ready` and `clearance_draining` (gauges,
//!      0 or 1), `clearance_environments_quarantined` (gauge) and, per quarantined
//!      environment, `clearance_environment_quarantined` = 1 by `environment`;
//!    - `clearance_trainings` (gauge) by `state` (`queued`, `running`): asynchronous
//!      trainings ([`crate::registry::pending`]), and `clearance_trainings_max` (gauge, the
//!      `--max-trainings` slots);
//!    - `clearance_model_version`, `clearance_model_age_seconds` (since the served version
//!      was made), `clearance_training_samples`, `clearance_environment_ready` (gauges) by
//!      `environment`;
//!    - `clearance_environment_queries_total` by `environment`, `mode` and `outcome`
//!      (`success`, `client_error`, `server_error`): queries whose body was read (Triton's
//!      request success/failure counts);
//!    - `clearance_environment_configurations_total` by `environment` and `mode`:
//!      configurations answered by successful queries (with the query count, the mean batch;
//!      Triton's inference count against its execution count);
//!    - `clearance_environment_query_duration_seconds` (histogram) by `environment`, `mode`;
//!    - `clearance_environment_query_batch_size` (histogram, configurations per query) by
//!      `environment` (TF Serving's request example count);
//!    - `clearance_environment_writes_total` by `environment`, `operation` (`put`, `samples`)
//!      and `outcome`.
//!
//! The cost of the second source, measured on the development machine (2 shared cores) by
//! `server::tests::scrape_cost` (`cargo test -p clearance --lib scrape_cost -- --ignored
//! --nocapture`): rendering 100 environments' series (about 10,000 lines) takes about 1 ms per
//! scrape, and recording one query about 0.1 us (a map lookup under a mutex and a few atomic
//! additions), against tens of microseconds for the smallest query itself.

pub mod environments;

use metrics::Unit;
use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle};
use std::sync::OnceLock;

/// Histogram buckets in seconds, from 0.1 ms to 2 minutes.
pub const BUCKETS: &[f64] = &[
    0.0001, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
    30.0, 60.0, 120.0,
];

/// The values of the `method` label; any other method is `other`.
pub const METHODS: &[&str] = &["GET", "HEAD", "POST", "PUT", "DELETE", "PATCH", "OPTIONS"];

/// The values of the `kind` label of `clearance_fit_duration_seconds`.
pub const FIT_KINDS: &[&str] = &["prior", "fit", "fit_auto", "append", "refit", "rebuild"];

/// The values of the `reason` label of `clearance_learned_readings_dropped_total` (what
/// `registry::learning` counts).
pub const LEARNING_DROPS: &[&str] = &["replaced", "deleted", "queue_full", "invalid"];

/// The values of the `oracle` label.
pub const ORACLE_KINDS: &[&str] = &["simulated", "http"];

/// The values of the `reason` label of `clearance_oracle_failures_total`.
pub const ORACLE_FAILURES: &[&str] = &["timeout", "unavailable", "bad_response", "unsupported"];

/// The values of the `outcome` label of `clearance_turn_wait_seconds`.
pub const TURN_OUTCOMES: &[&str] = &["admitted", "refused"];

/// The values of the `source` label of `clearance_configurations_answered_total`.
pub const SOURCES: &[&str] = &["model", "oracle", "exact"];

/// The `method` label of a request method: itself when in [`METHODS`], else `other`.
pub fn method_label(method: &axum::http::Method) -> &'static str {
    METHODS
        .iter()
        .find(|m| **m == method.as_str())
        .copied()
        .unwrap_or("other")
}

/// The `route` label (and log field) of the route template of [`super::ROUTES`] that `path`
/// matches (`{name}` matches one non-empty segment), or `unmatched`. A label value holds no
/// brace: the template's `{name}` is written `:name` (valid either way in the exposition
/// format, but prometheus-parse 0.2, for one, silently drops a sample whose label value has a
/// `}` in it).
pub fn route_label(path: &str) -> &'static str {
    static LABELS: std::sync::LazyLock<Vec<(&'static str, &'static str)>> =
        std::sync::LazyLock::new(|| {
            let mut labels: Vec<(&'static str, &'static str)> = vec![];
            for (_, template) in super::ROUTES {
                if !labels.iter().any(|(t, _)| t == template) {
                    let label = template.replace('{', ":").replace('}', "");
                    labels.push((template, Box::leak(label.into_boxed_str())));
                }
            }
            labels
        });
    LABELS
        .iter()
        .find(|(template, _)| template_matches(template, path))
        .map_or("unmatched", |(_, label)| label)
}

fn template_matches(template: &str, path: &str) -> bool {
    let mut t = template.split('/');
    let mut p = path.split('/');
    loop {
        match (t.next(), p.next()) {
            (None, None) => return true,
            (Some(ts), Some(ps)) => {
                let variable = ts.starts_with('{') && ts.ends_with('}');
                if (variable && ps.is_empty()) || (!variable && ts != ps) {
                    return false;
                }
            }
            _ => return false,
        }
    }
}

/// The build's version and, when it was built with `CLEARANCE_COMMIT` set, its commit.
pub fn build_labels() -> Vec<(&'static str, String)> {
    let mut labels = vec![("version", env!("CARGO_PKG_VERSION").to_string())];
    if let Some(commit) = option_env!("CLEARANCE_COMMIT").filter(|c| !c.trim().is_empty()) {
        labels.push(("commit", commit.trim().to_string()));
    }
    labels
}

static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();

fn process_collector() -> &'static metrics_process::Collector {
    static COLLECTOR: OnceLock<metrics_process::Collector> = OnceLock::new();
    COLLECTOR.get_or_init(metrics_process::Collector::default)
}

/// The handle of the process's recorder, installing it on the first call (with every
/// description and every series of known labels at zero). When another recorder was installed
/// first, the handle renders only what reaches it (nothing) and a warning is logged.
pub fn install() -> PrometheusHandle {
    HANDLE
        .get_or_init(|| {
            let builder = PrometheusBuilder::new()
                .set_buckets(BUCKETS)
                .unwrap_or_else(|_| PrometheusBuilder::new());
            let recorder = builder.build_recorder();
            let handle = recorder.handle();
            if metrics::set_global_recorder(recorder).is_err() {
                tracing::warn!("a metrics recorder was already installed; /metrics stays empty");
            }
            describe_and_zero();
            handle
        })
        .clone()
}

/// Renders the recorder's families after collecting the process metrics and the log writer's
/// dropped lines.
pub fn render_recorder(handle: &PrometheusHandle) -> String {
    process_collector().collect();
    metrics::counter!("clearance_log_lines_dropped_total")
        .absolute(super::log_writer::dropped_lines() as u64);
    handle.render()
}

fn describe_and_zero() {
    use metrics::{counter, describe_counter, describe_gauge, describe_histogram, gauge};
    describe_counter!(
        "clearance_http_requests_total",
        "HTTP requests answered, by method (a fixed set, `other` for the rest), route template \
         (`unmatched` for unknown paths) and status."
    );
    describe_histogram!(
        "clearance_http_request_duration_seconds",
        Unit::Seconds,
        "Time from receiving a request's head to its answer, by method, route and status."
    );
    describe_gauge!(
        "clearance_http_requests_in_flight",
        "HTTP requests being answered now."
    );
    gauge!("clearance_http_requests_in_flight").set(0.0);
    describe_counter!(
        "clearance_requests_shed_total",
        "/v1 requests refused with 503 overloaded: no turn under the concurrency limit came within --queue-wait-ms."
    );
    counter!("clearance_requests_shed_total").absolute(0);
    describe_gauge!(
        "clearance_requests_waiting",
        "/v1 requests waiting for a turn under the concurrency limit (at most --queue-wait-ms)."
    );
    gauge!("clearance_requests_waiting").set(0.0);
    describe_histogram!(
        "clearance_turn_wait_seconds",
        Unit::Seconds,
        "Time /v1 requests waited for a turn under the concurrency limit, by outcome: \
         admitted (0 when a turn was free) or refused (503 overloaded)."
    );
    for outcome in TURN_OUTCOMES {
        let _ = metrics::histogram!("clearance_turn_wait_seconds", "outcome" => *outcome);
    }
    describe_gauge!(
        "clearance_request_body_bytes",
        Unit::Bytes,
        "Decoded bytes of request bodies held now (being read or waiting for their answer), \
         at most --max-body-memory-mb."
    );
    gauge!("clearance_request_body_bytes").set(0.0);
    describe_counter!(
        "clearance_body_budget_refusals_total",
        "/v1 requests refused with 503 overloaded because the memory for request bodies \
         (--max-body-memory-mb) was in use."
    );
    counter!("clearance_body_budget_refusals_total").absolute(0);
    describe_counter!(
        "clearance_configurations_answered_total",
        "Configurations answered by queries, by who answered: model, oracle (averaged sensor \
         readings) or exact (noise-free geometry)."
    );
    for source in SOURCES {
        counter!("clearance_configurations_answered_total", "source" => *source).absolute(0);
    }
    describe_counter!(
        "clearance_oracle_calls_total",
        "Calls of a distance sensor (one per query batch or training draw), by oracle kind."
    );
    describe_counter!(
        "clearance_oracle_failures_total",
        "Failed calls of a distance sensor, by oracle kind and reason."
    );
    describe_histogram!(
        "clearance_oracle_duration_seconds",
        Unit::Seconds,
        "Time a distance sensor took to answer one call (successful or not), by oracle kind."
    );
    for oracle in ORACLE_KINDS {
        let _ = metrics::histogram!("clearance_oracle_duration_seconds", "oracle" => *oracle);
        counter!("clearance_oracle_calls_total", "oracle" => *oracle).absolute(0);
        for reason in ORACLE_FAILURES {
            counter!("clearance_oracle_failures_total", "oracle" => *oracle, "reason" => *reason)
                .absolute(0);
        }
    }
    describe_histogram!(
        "clearance_fit_duration_seconds",
        Unit::Seconds,
        "Time to build a model, by kind: prior (no samples), fit (given hyperparameters), \
         fit_auto (hyperparameter search), append (incremental), refit, rebuild (start-up)."
    );
    for kind in FIT_KINDS {
        // registers the histogram so that it is rendered (empty) before its first fit
        let _ = metrics::histogram!("clearance_fit_duration_seconds", "kind" => *kind);
    }
    describe_counter!(
        "clearance_learned_readings_offered_total",
        "Sensor readings taken by hybrid and oracle queries of environments that learn from \
         them (model.learn_from_oracle), handed to the background learner."
    );
    counter!("clearance_learned_readings_offered_total").absolute(0);
    describe_counter!(
        "clearance_learned_readings_total",
        "Sensor readings learned: appended as training samples and committed."
    );
    counter!("clearance_learned_readings_total").absolute(0);
    describe_counter!(
        "clearance_learned_appends_failed_total",
        "Appends of learned readings that failed (a full store, the database away): retried \
         with exponential back-off, at most a minute apart."
    );
    counter!("clearance_learned_appends_failed_total").absolute(0);
    describe_counter!(
        "clearance_learned_readings_dropped_total",
        "Sensor readings offered but never learned, by reason: replaced (the environment got a \
         new spec), deleted, queue_full (more waiting than max_samples), invalid."
    );
    for reason in LEARNING_DROPS {
        counter!("clearance_learned_readings_dropped_total", "reason" => *reason).absolute(0);
    }
    describe_counter!(
        "clearance_log_lines_dropped_total",
        "Log lines dropped because the log queue was full (nobody reading stderr)."
    );
    counter!("clearance_log_lines_dropped_total").absolute(0);
    describe_gauge!(
        "clearance_connections_open",
        "Connections open now (at most --max-connections)."
    );
    gauge!("clearance_connections_open").set(0.0);
    describe_counter!(
        "clearance_connections_evicted_total",
        "Idle connections closed to make room for a new one at --max-connections."
    );
    counter!("clearance_connections_evicted_total").absolute(0);
    describe_counter!(
        "clearance_connections_refused_total",
        "Connections answered 503 too_many_connections: at --max-connections, none idle."
    );
    counter!("clearance_connections_refused_total").absolute(0);
    describe_gauge!(
        "clearance_build_info",
        "Always 1; the labels say which build runs: version and, when known, commit."
    );
    gauge!("clearance_build_info", &build_labels()).set(1.0);
    process_collector().describe();
    process_collector().collect();
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::Method;

    #[test]
    fn methods_are_a_fixed_set() {
        assert_eq!(method_label(&Method::GET), "GET");
        assert_eq!(method_label(&Method::PATCH), "PATCH");
        assert_eq!(method_label(&Method::TRACE), "other");
        assert_eq!(method_label(&Method::from_bytes(b"FOO").unwrap()), "other");
        assert_eq!(method_label(&Method::from_bytes(b"get").unwrap()), "other");
    }

    #[test]
    fn routes_come_from_the_route_table() {
        assert_eq!(route_label("/healthz"), "/healthz");
        assert_eq!(route_label("/v1/environments"), "/v1/environments");
        assert_eq!(
            route_label("/v1/environments/a.b"),
            "/v1/environments/:name"
        );
        assert_eq!(
            route_label("/v1/environments/x/query"),
            "/v1/environments/:name/query"
        );
        for unknown in [
            "/",
            "",
            "/v1/environments/",
            "/v1/environments//query",
            "/v1/environments/x/query/more",
            "/healthz/",
            "/nope",
        ] {
            assert_eq!(route_label(unknown), "unmatched", "{unknown:?}");
        }
    }

    #[test]
    fn build_info_has_the_version() {
        let labels = build_labels();
        assert_eq!(
            labels[0],
            ("version", env!("CARGO_PKG_VERSION").to_string())
        );
    }
}
