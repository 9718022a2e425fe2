//! Bounded work per request, so that one client cannot take the machine: costly requests refused at once by their estimated
//! cost, and fits that outlive their request stop computing. Bounded in time, loopback only.

use crate::support::*;
use serde_json::json;
use std::time::{Duration, Instant};

/// CPU seconds the server spends over `window`, after waiting `grace`.
fn cpu_spent(app: &TestApp, grace: Duration, window: Duration) -> Duration {
    std::thread::sleep(grace);
    let before = app.cpu_time();
    std::thread::sleep(window);
    app.cpu_time().saturating_sub(before)
}

#[test]
fn a_put_whose_fit_would_not_fit_the_memory_budget_is_refused_at_once() {
    let app = AppOptions::default()
        .arg("--max-request-memory-mb", 256)
        .start();
    let mut spec = quick_spec(2, 20_000);
    spec["model"]["max_samples"] = json!(20_000);
    let started = Instant::now();
    let r = app.put_env("huge", &spec);
    let message = r.expect_error_message(&[413]);
    assert_eq!(r.expect_error(&[413]), "too_costly");
    assert!(message.contains("--max-request-memory-mb"), "{message}");
    assert!(
        started.elapsed() < Duration::from_secs(5),
        "the refusal took {:?}",
        started.elapsed()
    );
    app.get_env("huge").expect_error(&[404]);
    // within the budget it is served
    app.create_env("small", &quick_spec(2, 500));
}

#[test]
fn a_spec_of_many_obstacles_and_a_costly_exact_query_are_refused() {
    let app = AppOptions::default()
        .arg("--max-request-memory-mb", 64)
        .arg("--max-distance-evaluations", 100_000)
        .arg("--body-limit", 64 << 20)
        .start();
    let square = |i: usize| {
        let (x, y) = (10.0 + (i % 400) as f64 * 0.1, 10.0 + (i / 400) as f64 * 0.1);
        json!({"polygon": [[x, y], [x + 0.05, y], [x + 0.05, y + 0.05], [x, y + 0.05]]})
    };
    let mut spec = quick_spec(2, 0);
    spec["obstacles"] = json!((0..200_000).map(square).collect::<Vec<_>>());
    let started = Instant::now();
    let code = app.put_env("many", &spec).expect_error(&[413]);
    assert_eq!(code, "too_costly");
    assert!(started.elapsed() < Duration::from_secs(20));
    // 1,000 obstacles (the most a spec may have) fit the memory budget; 100 exact
    // configurations against them are 200,000 link-obstacle distances, over the budget
    spec["obstacles"] = json!((0..1000).map(square).collect::<Vec<_>>());
    app.create_env("some", &spec);
    let batch: Vec<Vec<f64>> = (0..100).map(|i| vec![0.01 * i as f64, 0.0]).collect();
    let started = Instant::now();
    let r = app.query("some", &json!({"configurations": batch, "mode": "exact"}));
    assert_eq!(r.expect_error(&[413]), "too_costly");
    assert!(started.elapsed() < Duration::from_secs(5));
    // a smaller one is answered
    let answer = app.query_ok(
        "some",
        &json!({"configurations": [[0.1, 0.2]], "mode": "exact"}),
    );
    assert_eq!(answer["distance"].as_array().map(Vec::len), Some(1));
}

#[test]
fn a_gp_factorisation_that_outlives_its_request_stops_computing() {
    let app = AppOptions::default()
        .arg("--request-timeout-ms", 400)
        .start();
    // fixed hyperparameters: no search, the time goes into the kernel matrix and its factor
    let mut spec = quick_spec(2, 7000);
    spec["model"]["max_samples"] = json!(7000);
    app.put_env("big", &spec).expect_error(&[504]);
    let spent = cpu_spent(
        &app,
        Duration::from_millis(1200),
        Duration::from_millis(1500),
    );
    assert!(
        spent < Duration::from_millis(400),
        "the abandoned factorisation kept computing: {spent:?} of CPU in 1.5 s"
    );
    app.get_env("big").expect_error(&[404]);
}

#[test]
fn a_field_fit_that_outlives_its_request_stops_computing() {
    let app = AppOptions::default()
        .arg("--request-timeout-ms", 400)
        .start();
    // cross-validated smoothing over K folds, then the final fit: seconds of L-BFGS
    let mut spec = field_spec(3, 6000, serde_json::Value::Null);
    spec["model"]["max_samples"] = json!(6000);
    app.put_env("field", &spec).expect_error(&[504]);
    let spent = cpu_spent(
        &app,
        Duration::from_millis(1200),
        Duration::from_millis(1500),
    );
    assert!(
        spent < Duration::from_millis(400),
        "the abandoned field fit kept computing: {spent:?} of CPU in 1.5 s"
    );
    app.get_env("field").expect_error(&[404]);
}

#[test]
fn a_query_that_outlives_its_request_stops_computing() {
    // 3000 samples with fixed hyperparameters, created under the default timeout; a batch of
    // 10,000 configurations with standard deviations is then a triangular solve of 3000 x
    // 3000 per configuration: far longer than the short timeout the server restarts with
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let mut spec = quick_spec(2, 3000);
    spec["model"]["max_samples"] = json!(3000);
    let mut setup = AppOptions::default().data_dir(&data).start();
    setup.create_env("big", &spec);
    assert!(setup.stop());
    let app = AppOptions::default()
        .data_dir(&data)
        .arg("--request-timeout-ms", 1500)
        .start();
    let batch: Vec<Vec<f64>> = (0..10_000)
        .map(|i| vec![-3.0 + 0.0006 * i as f64, 0.5])
        .collect();
    let started = Instant::now();
    let r = app.query("big", &json!({"configurations": batch, "gradient": true}));
    assert_eq!(r.expect_error(&[504]), "request_timeout");
    assert!(started.elapsed() < Duration::from_secs(10));
    let spent = cpu_spent(
        &app,
        Duration::from_millis(1000),
        Duration::from_millis(1500),
    );
    assert!(
        spent < Duration::from_millis(400),
        "the abandoned query kept computing: {spent:?} of CPU in 1.5 s"
    );
    // the server answers as before
    app.query_ok("big", &json!({"configurations": [[0.1, 0.2]]}));
}
