//! The process-wide Prometheus recorder.
//!
//! Metrics (all prefixed `clearance_`):
//! - `http_requests_total`, `http_request_duration_seconds` (histogram) by `method`, `route`
//!   (the matched path template, `unmatched` for unknown paths) and `status`;
//! - `configurations_answered_total` by `source` (`model`, `oracle`, `exact`);
//! - `oracle_calls_total` by `oracle` kind, `oracle_failures_total` by `oracle` and `reason`;
//! - `model_version`, `training_samples` gauges by `environment` (0 after a delete);
//! - `fit_duration_seconds` (histogram) by `kind` (`prior`, `fit`, `fit_auto`, `append`,
//!   `refit`, `rebuild`);
//! - `requests_shed_total`.

use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle};
use std::sync::OnceLock;

/// Histogram buckets in seconds, from 0.1 ms to 2 minutes.
const BUCKETS: &[f64] = &[
    0.0001, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
    30.0, 60.0, 120.0,
];

static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();

/// The handle of the process's recorder, installing it on the first call. When another
/// recorder was installed first, the handle renders only what reaches it (nothing) and a
/// warning is logged.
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
            handle
        })
        .clone()
}
