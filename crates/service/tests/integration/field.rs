//! The workspace field model (`"model": {"kind": "field", ...}`, api.md v1.1) through the
//! real server: create and state, every query mode, the conformal bound's limits, uploads
//! (warm-started appends, refits, `max_samples`) and bad field settings. Restart and SIGKILL
//! run for both kinds in `recovery`.

use crate::support::*;
use serde_json::{json, Value};

fn mean_abs(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() / a.len() as f64
}

fn truth(dof: usize, qs: &[Vec<f64>]) -> Vec<f64> {
    qs.iter().map(|q| small_scene_distance(dof, q)).collect()
}

#[test]
fn a_field_environment_reports_its_kind_and_settings() {
    let app = TestApp::start();
    let created = app.put_env("f", &field_spec(2, 200, Value::Null));
    created.expect(201);
    let state = created.json();
    assert_eq!(state["kind"], json!("field"));
    assert_eq!(state["model_version"], json!(1));
    assert_eq!(state["samples"], json!(200));
    assert!(
        state.get("kernel").is_none(),
        "a field has no kernel: {state}"
    );
    assert!(state.get("hyperparameters").is_none(), "{state}");
    let field = &state["field"];
    assert!(
        field["resolution"].as_f64().is_some_and(|h| h > 0.0),
        "{field}"
    );
    assert!(
        field["smoothing"].as_f64().is_some_and(|l| l > 0.0),
        "{field}"
    );
    assert_eq!(field["smoothing_source"], json!("cross_validated"));
    assert_eq!(field["calibration_residuals"], json!(200));
    assert!(field["points_per_configuration"]
        .as_u64()
        .is_some_and(|m| m >= 8));
    assert_eq!(state["calibrated"], json!(true));
    assert_eq!(state["spec"], field_spec(2, 200, Value::Null));
    assert_eq!(app.get_env("f").json(), state);
    // given settings are the ones in use
    let mut given = field_spec(2, 50, json!(2e-4));
    given["model"]["resolution"] = json!(0.2);
    let state = app.create_env("g", &given);
    assert_eq!(state["field"]["resolution"], json!(0.2));
    assert_eq!(state["field"]["smoothing"], json!(2e-4));
    assert_eq!(state["field"]["smoothing_source"], json!("given"));
    // the GP stays the default kind
    assert_eq!(
        app.create_env("gp", &quick_spec(2, 10))["kind"],
        json!("gp")
    );
}

#[test]
fn every_query_mode_answers_from_the_field() {
    let app = TestApp::start();
    app.create_env("f", &quick_field_spec(2, 300));
    let qs = configurations(2, 200, 31);
    let exact = truth(2, &qs);
    let model = app.query_ok("f", &json!({"configurations": qs, "mode": "model"}));
    let (d, s, lb) = (
        floats(&model["distance"]),
        floats(&model["std"]),
        floats(&model["lower_bound"]),
    );
    assert_eq!((d.len(), s.len(), lb.len()), (200, 200, 200));
    assert!(strings(&model["source"]).iter().all(|x| x == "model"));
    for i in 0..200 {
        assert!(s[i] >= 0.0 && s[i].is_finite(), "std {}", s[i]);
        assert!(lb[i] <= d[i], "bound {} above the mean {}", lb[i], d[i]);
    }
    // it learned the distance, and the bound holds for most held-out configurations
    let mean = exact.iter().sum::<f64>() / 200.0;
    let spread = exact.iter().map(|t| (t - mean).abs()).sum::<f64>() / 200.0;
    let error = mean_abs(&d, &exact);
    assert!(error < 0.2 * spread, "error {error} vs spread {spread}");
    let covered = exact.iter().zip(&lb).filter(|(t, l)| t >= l).count();
    assert!(covered >= 180, "the 0.95 bound covers {covered} of 200");
    // another confidence moves the bound, not the estimate
    let low = app.query_ok("f", &json!({"configurations": qs, "confidence": 0.6}));
    assert_eq!(floats(&low["distance"]), d);
    for (a, b) in floats(&low["lower_bound"]).iter().zip(&lb) {
        assert!(a >= b, "a lower confidence gave a lower bound: {a} < {b}");
    }
    // exact: the geometry
    let e = app.query_ok("f", &json!({"configurations": qs, "mode": "exact"}));
    for (a, b) in floats(&e["distance"]).iter().zip(&exact) {
        assert!(close(*a, *b, 1e-9), "{a} vs {b}");
    }
    // oracle: averaged readings, std = noise / sqrt(k)
    let o = app.query_ok(
        "f",
        &json!({"configurations": qs, "mode": "oracle", "oracle_samples": 4}),
    );
    assert!(strings(&o["source"]).iter().all(|x| x == "oracle"));
    assert!(floats(&o["std"]).iter().all(|x| close(*x, 0.025, 1e-12)));
    assert!(mean_abs(&floats(&o["distance"]), &exact) < 0.05);
    // hybrid: the model where its bound clears the threshold, the oracle elsewhere
    let h = app.query_ok(
        "f",
        &json!({"configurations": qs, "mode": "hybrid", "threshold": 0.3, "oracle_samples": 2}),
    );
    let (source, hd) = (strings(&h["source"]), floats(&h["distance"]));
    for i in 0..200 {
        if lb[i] >= 0.3 {
            assert_eq!(source[i], "model", "{i}: bound {}", lb[i]);
            assert_eq!(hd[i], d[i]);
        } else {
            assert_eq!(source[i], "oracle", "{i}: bound {}", lb[i]);
        }
    }
    assert!(source.iter().any(|x| x == "model") && source.iter().any(|x| x == "oracle"));
    // gradients of the served mean and of the served bound against central differences
    let few = configurations(2, 5, 32);
    let with = app.query_ok("f", &json!({"configurations": few, "gradient": true}));
    let without = app.query_ok("f", &json!({"configurations": few}));
    for column in ["distance", "std", "lower_bound", "source"] {
        assert_eq!(with[column], without[column], "gradients changed {column}");
    }
    let step = 1e-6;
    for (column, gradient) in [
        ("distance", "gradient"),
        ("lower_bound", "lower_bound_gradient"),
    ] {
        for (q, g) in few.iter().zip(&matrix(&with[gradient])) {
            assert_eq!(g.len(), 2);
            for j in 0..2 {
                let (mut a, mut b) = (q.clone(), q.clone());
                a[j] += step;
                b[j] -= step;
                let v = floats(&app.query_ok("f", &json!({"configurations": [a, b]}))[column]);
                let fd = (v[0] - v[1]) / (2.0 * step);
                assert!(
                    (fd - g[j]).abs() <= 1e-4 + 1e-3 * fd.abs(),
                    "{gradient}, joint {j}: analytic {} vs central difference {fd}",
                    g[j]
                );
            }
        }
    }
}

#[test]
fn a_confidence_too_high_for_the_calibration_is_a_422_that_changes_nothing() {
    let app = TestApp::start();
    app.create_env("f", &quick_field_spec(2, 40));
    let qs = configurations(2, 5, 41);
    let before = (
        app.get_env("f").json(),
        app.query_ok("f", &json!({"configurations": qs})),
    );
    assert_eq!(before.0["field"]["calibration_residuals"], json!(40));
    for mode in ["model", "hybrid"] {
        let r = app.query(
            "f",
            &json!({"configurations": qs, "mode": mode, "confidence": 0.99}),
        );
        let code = r.expect_error(&[422]);
        assert_eq!(code, "invalid_argument");
        let message = r.json()["error"]["message"]
            .as_str()
            .unwrap_or("")
            .to_string();
        assert!(
            message.contains("99") && message.contains("40"),
            "the message says what is needed and what there is: {message}"
        );
    }
    let after = (
        app.get_env("f").json(),
        app.query_ok("f", &json!({"configurations": qs})),
    );
    assert_eq!(after, before);
    // a field without samples answers no bound, but the sensor modes work
    app.create_env("empty", &quick_field_spec(2, 0));
    let state = app.get_env("empty").json();
    assert_eq!(
        (
            state["calibrated"].clone(),
            state["field"]["calibration_residuals"].clone()
        ),
        (json!(false), json!(0))
    );
    app.query("empty", &json!({"configurations": qs}))
        .expect_error(&[422]);
    for mode in ["oracle", "exact"] {
        app.query_ok("empty", &json!({"configurations": qs, "mode": mode}));
    }
}

#[test]
fn uploads_refit_warm_started_raise_the_version_and_keep_max_samples() {
    let app = TestApp::start();
    let mut spec = quick_field_spec(2, 60);
    spec["model"]["max_samples"] = json!(80);
    app.create_env("f", &spec);
    // labels near the obstacle, where the first model knows least
    let near: Vec<Vec<f64>> = configurations(2, 30, 51)
        .into_iter()
        .map(|q| vec![0.3 * q[0], 0.5 * q[1]])
        .collect();
    let labels = truth(2, &near);
    let before = floats(&app.query_ok("f", &json!({"configurations": near}))["distance"]);
    let s = app.upload("f", &json!({"configurations": near, "distances": labels}));
    s.expect(200);
    let state = s.json();
    assert_eq!(state["model_version"], json!(2));
    assert_eq!(
        state["samples"],
        json!(80),
        "the oldest 10 go beyond max_samples"
    );
    assert_eq!(state["field"]["smoothing_source"], json!("given"));
    assert_eq!(app.get_env("f").json(), state);
    let after = floats(&app.query_ok("f", &json!({"configurations": near}))["distance"]);
    assert!(
        mean_abs(&after, &labels) < 0.7 * mean_abs(&before, &labels),
        "the refit did not learn the uploaded labels: {} -> {}",
        mean_abs(&before, &labels),
        mean_abs(&after, &labels)
    );
    // a refit from scratch: version up, still at the cap
    let more = configurations(2, 10, 52);
    let r = app.upload(
        "f",
        &json!({"configurations": more, "distances": truth(2, &more), "refit": true}),
    );
    r.expect(200);
    assert_eq!(r.json()["model_version"], json!(3));
    assert_eq!(r.json()["samples"], json!(80));
    assert_eq!(r.json()["field"]["calibration_residuals"], json!(80));
    // an empty field grows by uploads and cross-validates its smoothing once it can
    app.create_env("grown", &field_spec(2, 0, Value::Null));
    let qs = configurations(2, 40, 53);
    let g = app.upload(
        "grown",
        &json!({"configurations": qs, "distances": truth(2, &qs)}),
    );
    g.expect(200);
    assert_eq!(g.json()["model_version"], json!(2));
    assert_eq!(
        g.json()["field"]["smoothing_source"],
        json!("cross_validated")
    );
    app.query_ok("grown", &json!({"configurations": qs}));
    // bad samples change nothing
    let current = app.get_env("f").json();
    app.upload(
        "f",
        &json!({"configurations": [[0.0, 0.0]], "distances": [f64::MAX]}),
    )
    .expect_error(&[422]);
    app.upload("f", &json!({"configurations": [[0.0]], "distances": [1.0]}))
        .expect_error(&[422]);
    assert_eq!(app.get_env("f").json(), current);
}

#[test]
fn bad_field_settings_are_refused_and_change_nothing() {
    let app = TestApp::start();
    app.create_env("f", &quick_field_spec(2, 30));
    let qs = configurations(2, 5, 61);
    let observe = || {
        (
            app.get("/v1/environments").json(),
            app.query_ok("f", &json!({"configurations": qs})),
        )
    };
    let before = observe();
    let hyper = fixed_hyper();
    let with = |key: &str, value: Value| {
        let mut spec = quick_field_spec(2, 30);
        spec["model"][key] = value;
        spec
    };
    let mut gp_with_resolution = quick_spec(2, 30);
    gp_with_resolution["model"]["resolution"] = json!(0.25);
    let mut gp_with_smoothing = quick_spec(2, 30);
    gp_with_smoothing["model"]["smoothing"] = json!(1e-4);
    let cases: Vec<(&str, Value, &str)> = vec![
        (
            "zero resolution",
            with("resolution", json!(0.0)),
            "resolution",
        ),
        (
            "negative resolution",
            with("resolution", json!(-0.1)),
            "resolution",
        ),
        (
            "too fine a resolution",
            with("resolution", json!(1e-4)),
            "resolution",
        ),
        (
            "text resolution",
            with("resolution", json!("fine")),
            "invalid type",
        ),
        // a grid of one cell or less: the answers would be a constant, or past binary64
        (
            "absurd resolution",
            with("resolution", json!(1e200)),
            "resolution",
        ),
        (
            "huge resolution",
            with("resolution", json!(1e50)),
            "resolution",
        ),
        (
            "a resolution coarser than the workspace resolves",
            with("resolution", json!(1.0)),
            "workspace radius",
        ),
        ("zero smoothing", with("smoothing", json!(0.0)), "smoothing"),
        (
            "negative smoothing",
            with("smoothing", json!(-1e-3)),
            "smoothing",
        ),
        ("a kernel", with("kernel", json!("fk")), "kernel"),
        (
            "hyperparameters",
            with("hyperparameters", hyper),
            "hyperparameters",
        ),
        ("an unknown setting", with("folds", json!(3)), "folds"),
        ("an unknown kind", with("kind", json!("forest")), "forest"),
        (
            "max_samples 0",
            with("max_samples", json!(0)),
            "max_samples",
        ),
        ("a gp with a resolution", gp_with_resolution, "resolution"),
        ("a gp with a smoothing", gp_with_smoothing, "smoothing"),
    ];
    for (what, spec, word) in cases {
        for name in ["f", "new"] {
            let r = app.put_env(name, &spec);
            let code = r.expect_error(&[400, 422]);
            assert!(
                code == "invalid_spec" || code == "invalid_body",
                "{what}: code {code}"
            );
            let message = r.json()["error"]["message"]
                .as_str()
                .unwrap_or("")
                .to_string();
            assert!(message.contains(word), "{what}: {message}");
            assert_eq!(observe(), before, "{what} changed the stored state");
            app.get_env("new").expect_error(&[404]);
        }
    }
}
