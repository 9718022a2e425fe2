//! Learning from use over the real server: active training, learning from the sensor readings that
//! queries take (counted, persisted, replayed after a restart and after SIGKILL), and
//! `POST .../suggest`; every bad value of them is a 4xx that changes nothing.

use crate::support::*;
use serde_json::{json, Value};
use std::time::{Duration, Instant};

/// `quick` with learning on (`interval_ms` between appends).
fn learning_spec(quick: SpecBuilder, samples: usize, interval_ms: u64) -> Value {
    let mut spec = quick(2, samples);
    spec["model"]["learn_from_oracle"] = json!(true);
    spec["model"]["learn_interval_ms"] = json!(interval_ms);
    spec
}

/// Polls the state of `name` until `done` holds (at most 20 s).
fn wait_for_state(app: &TestApp, name: &str, done: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let state = app.get_env(name).json();
        if done(&state) {
            return state;
        }
        assert!(Instant::now() < deadline, "state never got there: {state}");
        std::thread::sleep(Duration::from_millis(25));
    }
}

#[test]
fn active_training_is_deterministic_and_works_for_every_kind() {
    let app = TestApp::start();
    for (kind, quick) in quick_specs_of_every_kind() {
        let mut spec = quick(2, 60);
        spec["training"]["strategy"] = json!("active");
        let a = app.create_env(&format!("{kind}-a"), &spec);
        let b = app.create_env(&format!("{kind}-b"), &spec);
        assert_eq!(a["samples"], 60, "{kind}: {a}");
        assert_eq!(a["samples_from_queries"], 0);
        for key in ["samples", "hyperparameters", "field", "calibrated"] {
            assert_eq!(a[key], b[key], "{kind}: {key}");
        }
        let qs = configurations(2, 20, 5);
        let body = json!({"configurations": qs, "gradient": true});
        let (qa, qb) = (
            app.query_ok(&format!("{kind}-a"), &body),
            app.query_ok(&format!("{kind}-b"), &body),
        );
        assert_eq!(
            qa["distance"], qb["distance"],
            "{kind}: the same seed, the same model"
        );
        assert_eq!(qa["lower_bound"], qb["lower_bound"]);
        // a uniform environment with the same seed is a different model
        let uniform = app.create_env(&format!("{kind}-u"), &quick(2, 60));
        assert_eq!(uniform["samples"], 60);
        let qu = app.query_ok(&format!("{kind}-u"), &body);
        assert_ne!(qa["distance"], qu["distance"], "{kind}");
    }
}

#[test]
fn learned_readings_are_counted_persisted_and_replayed() {
    for (kind, quick) in quick_specs_of_every_kind() {
        learned_readings_are_counted_persisted_and_replayed_for(kind, quick);
    }
}

fn learned_readings_are_counted_persisted_and_replayed_for(kind: &str, quick: SpecBuilder) {
    let mut app = TestApp::start();
    let created = app.create_env("arm", &learning_spec(quick, 40, 20));
    assert_eq!(created["model_version"], 1);
    // a threshold above any distance sends every configuration to the sensor
    let qs = configurations(2, 12, 31);
    let hybrid = json!({"configurations": qs, "mode": "hybrid", "threshold": 100.0,
                        "oracle_samples": 3});
    let answer = app.query_ok("arm", &hybrid);
    assert_eq!(
        answer["model_version"], 1,
        "{kind}: answered from the version it started on"
    );
    assert!(answer["source"]
        .as_array()
        .unwrap()
        .iter()
        .all(|s| s == "oracle"));
    let oracle = json!({"configurations": configurations(2, 5, 32), "mode": "oracle"});
    app.query_ok("arm", &oracle);
    // model and exact answers take no readings
    app.query_ok("arm", &json!({"configurations": qs}));
    app.query_ok("arm", &json!({"configurations": qs, "mode": "exact"}));
    let state = wait_for_state(&app, "arm", |s| s["samples_from_queries"] == 17);
    assert_eq!(state["samples"], 57, "{kind}: {state}");
    let version = state["model_version"].as_u64().unwrap();
    assert!(
        (2..=3).contains(&version),
        "{kind}: one version per learned batch: {state}"
    );
    // nothing else arrives
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(app.get_env("arm").json(), state);
    let probe = json!({"configurations": configurations(2, 15, 77), "gradient": true});
    let before = app.query_ok("arm", &probe);
    app.restart();
    assert_eq!(app.get_env("arm").json(), state, "{kind}: restart");
    assert_eq!(
        app.query_ok("arm", &probe),
        before,
        "{kind}: bit-identical after restart"
    );
    // acknowledged by a version change, then SIGKILL
    app.query_ok("arm", &hybrid);
    let learned = wait_for_state(&app, "arm", |s| s["samples_from_queries"] == 29);
    let after = app.query_ok("arm", &probe);
    app.kill();
    app.restart();
    assert_eq!(app.get_env("arm").json(), learned, "{kind}: SIGKILL");
    assert_eq!(
        app.query_ok("arm", &probe),
        after,
        "{kind}: bit-identical after SIGKILL"
    );
}

#[test]
fn learning_off_takes_nothing_and_a_replaced_spec_drops_waiting_readings() {
    let app = TestApp::start();
    app.create_env("off", &quick_spec(2, 30));
    let hybrid = json!({"configurations": configurations(2, 8, 3), "mode": "hybrid",
                        "threshold": 100.0});
    app.query_ok("off", &hybrid);
    std::thread::sleep(Duration::from_millis(300));
    let state = app.get_env("off").json();
    assert_eq!(
        (state["samples"].as_u64(), state["model_version"].as_u64()),
        (Some(30), Some(1))
    );
    // readings wait out a long interval; the environment is replaced meanwhile
    app.create_env("slow", &learning_spec(quick_spec, 30, 1000));
    app.query_ok("slow", &hybrid);
    let first = wait_for_state(&app, "slow", |s| s["samples_from_queries"] == 8);
    assert_eq!(first["model_version"], 2);
    app.query_ok("slow", &hybrid);
    app.create_env("slow", &learning_spec(quick_spec, 30, 1000));
    std::thread::sleep(Duration::from_millis(1500));
    let replaced = app.get_env("slow").json();
    assert_eq!(replaced["samples_from_queries"], 0, "{replaced}");
    assert_eq!(replaced["model_version"], 3, "{replaced}");
}

#[test]
fn suggest_answers_valid_deterministic_configurations() {
    let app = TestApp::start();
    let mut spec = quick_spec(3, 40);
    spec["robot"]["joint_limits"] = json!([[-1.0, 1.0], [-2.0, 0.5], [0.0, 3.0]]);
    app.create_env("arm", &spec);
    let ask = |body: &Value| {
        app.call("POST", "/v1/environments/arm/suggest")
            .json(body)
            .send()
    };
    let reply = ask(&json!({"count": 9, "near": 0.2}));
    reply.expect(200);
    let answer = reply.json();
    assert_eq!(answer["model_version"], 1);
    let qs = answer["configurations"].as_array().unwrap();
    assert_eq!(qs.len(), 9);
    let limits = [(-1.0, 1.0), (-2.0, 0.5), (0.0, 3.0)];
    for q in qs {
        let q = q.as_array().unwrap();
        assert_eq!(q.len(), 3);
        for (v, (lo, hi)) in q.iter().zip(limits) {
            let v = v.as_f64().unwrap();
            assert!((lo..=hi).contains(&v), "{v} outside [{lo}, {hi}]");
        }
    }
    assert_eq!(ask(&json!({"count": 9, "near": 0.2})).json(), answer);
    let boundary = ask(&json!({"count": 9}));
    boundary.expect(200);
    assert_ne!(boundary.json(), answer);
    // bad values: 4xx with a JSON error, nothing changes
    let state = app.get_env("arm").json();
    for bad in [
        json!({"count": 0}),
        json!({"count": 10001}),
        json!({"count": -1}),
        json!({"count": 3, "near": 1e9}),
        json!({"count": 3, "near": "x"}),
        json!({"count": 3, "extra": 1}),
        json!({}),
    ] {
        ask(&bad).expect_error(&[400, 413, 422]);
    }
    app.call("POST", "/v1/environments/nope/suggest")
        .json(&json!({"count": 1}))
        .send()
        .expect_error(&[404]);
    assert_eq!(app.get_env("arm").json(), state);
}

#[test]
fn bad_strategy_and_interval_values_are_refused_and_change_nothing() {
    let app = TestApp::start();
    app.create_env("arm", &quick_spec(2, 10));
    let state = app.get_env("arm").json();
    let mut cases = vec![];
    let mut spec = quick_spec(2, 10);
    spec["training"]["strategy"] = json!("clever");
    cases.push(spec);
    for interval in [json!(-1), json!(0), json!(5), json!(3_600_001), json!("1s")] {
        let mut spec = learning_spec(quick_spec, 10, 1000);
        spec["model"]["learn_interval_ms"] = interval;
        cases.push(spec);
    }
    let mut spec = quick_spec(2, 10);
    spec["model"]["learn_from_oracle"] = json!("yes");
    cases.push(spec);
    for spec in cases {
        app.put_env("arm", &spec).expect_error(&[400, 422]);
        app.put_env("other", &spec).expect_error(&[400, 422]);
    }
    assert_eq!(app.get_env("arm").json(), state);
    app.get_env("other").expect_error(&[404]);
}

/// The value of an unlabelled counter or gauge on the metrics page.
fn metric_value(page: &str, name: &str) -> f64 {
    page.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
        .unwrap_or_else(|| panic!("no {name} on the metrics page"))
}

#[test]
fn learning_backs_off_while_the_store_is_full() {
    let app = AppOptions::default().arg("--max-store-mb", 1).start();
    app.create_env("l", &learning_spec(quick_spec, 10, 10));
    // fill the store until even a small environment no longer fits
    let mut i = 0;
    for samples in [2000, 200, 20, 2] {
        loop {
            i += 1;
            let r = app.put_env(&format!("fill{i}"), &quick_spec(2, samples));
            if r.status == 507 {
                break;
            }
            assert_eq!(r.status, 201, "{}", r.body);
        }
    }
    // every reading goes to the sensor; its append to "l" cannot be stored
    let q = configurations(2, 200, 3);
    app.query_ok(
        "l",
        &json!({"configurations": q, "mode": "hybrid", "threshold": 100.0}),
    );
    std::thread::sleep(Duration::from_secs(3));
    let failed = metric_value(&app.metrics(), "clearance_learned_appends_failed_total");
    // every 10 ms for 3 s would be hundreds; doubling from 10 ms, about 8
    assert!(
        (1.0..=12.0).contains(&failed),
        "{failed} failed appends in 3 s"
    );
    let warnings = app.stderr_tail().matches("learning append failed").count();
    assert_eq!(warnings, 1, "{}", app.stderr_tail());
    assert_eq!(app.get_env("l").json()["samples"], 10);
}
