//! Every endpoint of the contract, answered the way the contract says: environments
//! (create, replace, get, list, delete), queries in each mode with columnar answers, the lower
//! bound, gradients, the hybrid's source selection and online training.

use crate::support::*;
use serde_json::{json, Value};

/// Checks the fields every environment state carries.
#[track_caller]
pub fn assert_state(state: &Value, name: &str, dof: usize) {
    assert_eq!(state["name"], json!(name), "state {state}");
    assert_eq!(state["dof"], json!(dof), "state {state}");
    let version = state["model_version"]
        .as_u64()
        .unwrap_or_else(|| panic!("model_version not an integer: {state}"));
    assert!(version >= 1, "model_version {version}");
    assert!(state["samples"].is_u64(), "samples not an integer: {state}");
    assert!(state["kernel"].is_string(), "kernel not a string: {state}");
    for key in ["gamma", "amplitude", "noise_std", "mean"] {
        let x = state["hyperparameters"][key]
            .as_f64()
            .unwrap_or_else(|| panic!("hyperparameters.{key} missing: {state}"));
        assert!(x.is_finite(), "hyperparameters.{key} = {x}");
    }
}

fn version(state: &Value) -> u64 {
    state["model_version"].as_u64().expect("model_version")
}

fn sample_count(state: &Value) -> u64 {
    state["samples"].as_u64().expect("samples")
}

/// Checks the columnar shape of an answer for `n` configurations.
#[track_caller]
fn assert_columns(answer: &Value, n: usize) {
    for key in ["distance", "std", "lower_bound", "source"] {
        let len = answer[key]
            .as_array()
            .unwrap_or_else(|| panic!("{key} is not an array: {answer}"))
            .len();
        assert_eq!(len, n, "{key} has {len} entries for {n} configurations");
    }
    assert!(answer["model_version"].is_u64(), "model_version: {answer}");
}

fn config_json(qs: &[Vec<f64>]) -> Value {
    json!(qs)
}

#[test]
fn put_creates_201_then_replaces_200_and_get_returns_the_state() {
    let app = TestApp::start();
    let spec = quick_spec(2, 30);
    let created = app.put_env("arm-2", &spec);
    created.expect(201);
    let state = created.json();
    assert_state(&state, "arm-2", 2);
    assert_eq!(
        version(&state),
        1,
        "a new environment starts at model version 1"
    );
    assert_eq!(sample_count(&state), 30);
    assert_eq!(state["kernel"], json!("fk"));
    assert_eq!(
        state["hyperparameters"],
        fixed_hyper(),
        "given hyperparameters are used"
    );

    let got = app.get_env("arm-2");
    got.expect(200);
    assert_eq!(got.json(), state, "GET answers the state the PUT answered");

    let replaced = app.put_env("arm-2", &quick_spec(3, 20));
    replaced.expect(200);
    let state = replaced.json();
    assert_state(&state, "arm-2", 3);
    assert_eq!(sample_count(&state), 20);
    assert_eq!(app.get_env("arm-2").json(), state);
    // the replacement serves 3-DOF queries and refuses 2-DOF ones
    app.query_ok("arm-2", &json!({"configurations": [[0.1, 0.2, 0.3]]}));
    app.query("arm-2", &json!({"configurations": [[0.1, 0.2]]}))
        .expect_error(&[400, 422]);
}

#[test]
fn state_echoes_the_spec_and_the_kernel_choice() {
    let app = TestApp::start();
    let mut spec = quick_spec(2, 12);
    spec["model"]["kernel"] = json!("gaussian");
    spec["model"]["hyperparameters"] =
        json!({"gamma": 0.5, "amplitude": 1.0, "noise_std": 0.05, "mean": 1.0});
    spec["robot"]["joint_limits"] = json!([[-2.0, 2.0], [-1.0, 1.5]]);
    let state = app.create_env("g", &spec);
    assert_eq!(state["kernel"], json!("gaussian"));
    assert_eq!(state["hyperparameters"]["gamma"], json!(0.5));
    // the spec as given is in the state somewhere: the joint limits and the obstacle survive
    let text = state.to_string();
    assert!(text.contains("joint_limits"), "spec not echoed: {text}");
    let spec_obj = state.get("spec").cloned().unwrap_or_else(|| state.clone());
    assert_eq!(
        spec_obj["robot"]["joint_limits"],
        spec["robot"]["joint_limits"]
    );
    assert_eq!(spec_obj["obstacles"], spec["obstacles"]);
    // configurations outside the joint limits are still answered or refused, never 5xx
    let r = app.query("g", &json!({"configurations": [[3.0, 0.0]]}));
    assert!(r.status < 500, "{} {}", r.status, r.body);
}

#[test]
fn list_and_delete() {
    let app = TestApp::start();
    let listed = app.get("/v1/environments");
    listed.expect(200);
    assert_eq!(listed.json(), json!({"environments": []}));
    app.create_env("a", &quick_spec(2, 0));
    app.create_env("b.c_d-1", &quick_spec(3, 0));
    let list = app.get("/v1/environments").json();
    let envs = list["environments"].as_array().expect("environments array");
    let mut names: Vec<&str> = envs
        .iter()
        .map(|e| e["name"].as_str().expect("name"))
        .collect();
    names.sort();
    assert_eq!(names, ["a", "b.c_d-1"]);
    for e in envs {
        let name = e["name"].as_str().expect("name");
        assert_state(e, name, if name == "a" { 2 } else { 3 });
        assert_eq!(*e, app.get_env(name).json(), "list entry equals GET");
    }

    let deleted = app.delete_env("a");
    deleted.expect(204);
    assert!(
        deleted.body.is_empty(),
        "204 with a body: {:?}",
        deleted.body
    );
    app.get_env("a").expect_error(&[404]);
    app.delete_env("a").expect_error(&[404]);
    app.query("a", &json!({"configurations": [[0.0, 0.0]]}))
        .expect_error(&[404]);
    let list = app.get("/v1/environments").json();
    assert_eq!(list["environments"].as_array().map(Vec::len), Some(1));
    // the name can be used again and starts afresh
    let state = app.create_env("a", &quick_spec(2, 5));
    assert_eq!(sample_count(&state), 5);
    assert_eq!(version(&state), 1);
}

#[test]
fn model_mode_answers_columns_with_the_lower_bound_of_the_confidence() {
    let app = TestApp::start();
    app.create_env("m", &quick_spec(2, 80));
    let qs = configurations(2, 25, 11);
    let answer = app.query_ok("m", &json!({"configurations": config_json(&qs)}));
    assert_columns(&answer, 25);
    assert_eq!(answer["model_version"], json!(1));
    assert!(
        answer.get("gradient").is_none_or(Value::is_null),
        "gradient given without being asked: {answer}"
    );
    assert!(strings(&answer["source"]).iter().all(|s| s == "model"));
    let (d, s, lb) = (
        floats(&answer["distance"]),
        floats(&answer["std"]),
        floats(&answer["lower_bound"]),
    );
    let z = z_for(0.95);
    for i in 0..25 {
        assert!(s[i] > 0.0 && s[i].is_finite(), "std {}", s[i]);
        assert!(
            close(lb[i], d[i] - z * s[i], 1e-9),
            "{} vs {}",
            lb[i],
            d[i] - z * s[i]
        );
    }
    // the model learned the distance: its error is well below the spread of the truth
    let truth: Vec<f64> = qs.iter().map(|q| small_scene_distance(2, q)).collect();
    let mean_truth = truth.iter().sum::<f64>() / 25.0;
    let spread = truth.iter().map(|t| (t - mean_truth).abs()).sum::<f64>() / 25.0;
    let error = truth
        .iter()
        .zip(&d)
        .map(|(t, m)| (t - m).abs())
        .sum::<f64>()
        / 25.0;
    assert!(
        error < 0.5 * spread,
        "model error {error} vs spread {spread}"
    );

    // another confidence: same distance and std, the bound moves with z
    for confidence in [0.5, 0.8, 0.99] {
        let a = app.query_ok(
            "m",
            &json!({"configurations": config_json(&qs), "mode": "model", "confidence": confidence}),
        );
        assert_eq!(floats(&a["distance"]), d);
        assert_eq!(floats(&a["std"]), s);
        let z = z_for(confidence);
        for (i, l) in floats(&a["lower_bound"]).iter().enumerate() {
            assert!(
                close(*l, d[i] - z * s[i], 1e-9),
                "confidence {confidence}: {l}"
            );
        }
    }
    // answers are in the order of the configurations
    let reversed: Vec<Vec<f64>> = qs.iter().rev().cloned().collect();
    let r = app.query_ok("m", &json!({"configurations": reversed}));
    let mut back = floats(&r["distance"]);
    back.reverse();
    for (a, b) in back.iter().zip(&d) {
        assert!(close(*a, *b, 1e-12), "{a} vs {b}");
    }
}

#[test]
fn exact_mode_is_the_geometric_signed_distance() {
    let app = TestApp::start();
    app.create_env("e", &quick_spec(3, 0));
    let mut qs = configurations(3, 20, 3);
    qs.push(vec![0.0, 0.0, 0.0]); // straight into the obstacle: negative
    let answer = app.query_ok("e", &json!({"configurations": qs, "mode": "exact"}));
    assert_columns(&answer, 21);
    let d = floats(&answer["distance"]);
    for (q, got) in qs.iter().zip(&d) {
        let want = small_scene_distance(3, q);
        assert!(close(*got, want, 1e-9), "exact at {q:?}: {got} vs {want}");
    }
    assert!(
        d[20] < 0.0,
        "penetration gives a negative distance: {}",
        d[20]
    );
    assert!(floats(&answer["std"]).iter().all(|s| *s == 0.0));
    assert_eq!(floats(&answer["lower_bound"]), d, "std 0: bound = distance");
    // documented in proto/openapi.yaml: exact answers come from the oracle's geometry
    assert!(strings(&answer["source"]).iter().all(|s| s == "oracle"));
}

#[test]
fn oracle_mode_averages_readings_with_std_noise_over_sqrt_n() {
    let app = TestApp::start();
    app.create_env("o", &quick_spec(2, 0));
    let qs = configurations(2, 40, 5);
    for n in [1usize, 5, 16] {
        let answer = app.query_ok(
            "o",
            &json!({"configurations": qs, "mode": "oracle", "oracle_samples": n, "confidence": 0.9}),
        );
        assert_columns(&answer, 40);
        assert!(strings(&answer["source"]).iter().all(|s| s == "oracle"));
        let want_std = 0.05 / (n as f64).sqrt();
        let z = z_for(0.9);
        let (d, s, lb) = (
            floats(&answer["distance"]),
            floats(&answer["std"]),
            floats(&answer["lower_bound"]),
        );
        let mut sq = 0.0;
        for i in 0..40 {
            assert!(close(s[i], want_std, 1e-9), "std {} vs {want_std}", s[i]);
            assert!(close(lb[i], d[i] - z * s[i], 1e-9));
            let err = d[i] - small_scene_distance(2, &qs[i]);
            assert!(err.abs() < 6.0 * want_std, "reading off by {err}");
            sq += err * err;
        }
        let rms = (sq / 40.0).sqrt();
        assert!(
            rms > 0.4 * want_std && rms < 1.8 * want_std,
            "readings' rms error {rms} vs noise {want_std}"
        );
    }
}

#[test]
fn hybrid_sends_low_lower_bounds_to_the_oracle() {
    let app = TestApp::start();
    app.create_env("h", &quick_spec(2, 100));
    let mut qs = configurations(2, 60, 21);
    qs.push(vec![0.0, 0.0]); // inside the obstacle
    qs.push(vec![0.05, -0.05]); // inside the obstacle
    let model = app.query_ok("h", &json!({"configurations": qs, "mode": "model"}));
    let model_lb = floats(&model["lower_bound"]);
    let model_d = floats(&model["distance"]);
    for threshold in [0.0, 0.5] {
        let hybrid = app.query_ok(
            "h",
            &json!({"configurations": qs, "mode": "hybrid", "threshold": threshold, "oracle_samples": 4}),
        );
        assert_columns(&hybrid, qs.len());
        let source = strings(&hybrid["source"]);
        let (d, s, lb) = (
            floats(&hybrid["distance"]),
            floats(&hybrid["std"]),
            floats(&hybrid["lower_bound"]),
        );
        let z = z_for(0.95);
        let mut counts = (0, 0);
        for i in 0..qs.len() {
            assert!(close(lb[i], d[i] - z * s[i], 1e-9));
            if model_lb[i] >= threshold {
                assert_eq!(
                    source[i], "model",
                    "lower bound {} >= {threshold}",
                    model_lb[i]
                );
                assert_eq!(d[i], model_d[i], "model answers equal mode model's");
                counts.0 += 1;
            } else {
                assert_eq!(
                    source[i], "oracle",
                    "lower bound {} < {threshold}",
                    model_lb[i]
                );
                assert!(
                    close(s[i], 0.05 / 2.0, 1e-9),
                    "oracle std {} != 0.05/sqrt(4)",
                    s[i]
                );
                let truth = small_scene_distance(2, &qs[i]);
                assert!(
                    (d[i] - truth).abs() < 0.15,
                    "oracle answer {} vs truth {truth}",
                    d[i]
                );
                counts.1 += 1;
            }
        }
        assert!(
            counts.0 > 0 && counts.1 > 0,
            "both sources used: {counts:?}"
        );
        let n = qs.len();
        assert_eq!(
            source[n - 2],
            "oracle",
            "a penetrating configuration goes to the oracle"
        );
        assert_eq!(source[n - 1], "oracle");
    }
    // extreme thresholds: everything from one source
    let all_oracle = app.query_ok(
        "h",
        &json!({"configurations": qs, "mode": "hybrid", "threshold": 1e6}),
    );
    assert!(strings(&all_oracle["source"]).iter().all(|s| s == "oracle"));
    let all_model = app.query_ok(
        "h",
        &json!({"configurations": qs, "mode": "hybrid", "threshold": -1e6}),
    );
    assert!(strings(&all_model["source"]).iter().all(|s| s == "model"));
    assert_eq!(floats(&all_model["distance"]), model_d);
}

#[test]
fn default_mode_is_model_with_documented_defaults() {
    let app = TestApp::start();
    app.create_env("d", &quick_spec(2, 40));
    let qs = configurations(2, 10, 8);
    let implicit = app.query_ok("d", &json!({"configurations": qs}));
    let explicit = app.query_ok(
        "d",
        &json!({"configurations": qs, "mode": "model", "confidence": 0.95, "threshold": 0.0,
                "oracle_samples": 5, "gradient": false}),
    );
    assert_eq!(implicit, explicit);
}

#[test]
fn model_gradient_matches_central_differences_of_the_served_mean() {
    let app = TestApp::start();
    app.create_env("g", &quick_spec(3, 60));
    let qs = configurations(3, 4, 17);
    let answer = app.query_ok("g", &json!({"configurations": qs, "gradient": true}));
    let gradient = matrix(&answer["gradient"]);
    assert_eq!(gradient.len(), 4);
    let h = 1e-5;
    for (q, g) in qs.iter().zip(&gradient) {
        assert_eq!(g.len(), 3, "one derivative per joint");
        let mut probes = vec![];
        for j in 0..3 {
            for sign in [1.0, -1.0] {
                let mut p = q.clone();
                p[j] += sign * h;
                probes.push(p);
            }
        }
        let d = floats(&app.query_ok("g", &json!({"configurations": probes}))["distance"]);
        for j in 0..3 {
            let fd = (d[2 * j] - d[2 * j + 1]) / (2.0 * h);
            assert!(
                (fd - g[j]).abs() <= 1e-5 + 1e-4 * fd.abs(),
                "joint {j}: analytic {} vs central difference {fd}",
                g[j]
            );
        }
    }
    // asking for gradients does not change the answers
    let plain = app.query_ok("g", &json!({"configurations": qs}));
    assert_eq!(plain["distance"], answer["distance"]);
    assert_eq!(plain["std"], answer["std"]);
    assert_eq!(plain["lower_bound"], answer["lower_bound"]);
}

/// API v1.1: `lower_bound_gradient` is d lower_bound / dq of the served lower bound (checked
/// against central differences of `lower_bound` through the API, at a non-default
/// confidence), and equals `gradient` for oracle and exact answers.
#[test]
fn lower_bound_gradient_matches_central_differences_of_the_served_bound() {
    let app = TestApp::start();
    app.create_env("g", &quick_spec(3, 60));
    let qs = configurations(3, 4, 23);
    let answer = app.query_ok(
        "g",
        &json!({"configurations": qs, "gradient": true, "confidence": 0.9}),
    );
    let bound_gradient = matrix(&answer["lower_bound_gradient"]);
    let mean_gradient = matrix(&answer["gradient"]);
    assert_eq!(bound_gradient.len(), 4);
    let h = 1e-5;
    let mut differs = false;
    for ((q, g), m) in qs.iter().zip(&bound_gradient).zip(&mean_gradient) {
        assert_eq!(g.len(), 3, "one derivative per joint");
        let mut probes = vec![];
        for j in 0..3 {
            for sign in [1.0, -1.0] {
                let mut p = q.clone();
                p[j] += sign * h;
                probes.push(p);
            }
        }
        let lb = floats(
            &app.query_ok("g", &json!({"configurations": probes, "confidence": 0.9}))
                ["lower_bound"],
        );
        for j in 0..3 {
            let fd = (lb[2 * j] - lb[2 * j + 1]) / (2.0 * h);
            assert!(
                (fd - g[j]).abs() <= 1e-5 + 1e-4 * fd.abs(),
                "joint {j}: analytic {} vs central difference {fd}",
                g[j]
            );
            differs |= (g[j] - m[j]).abs() > 1e-6;
        }
    }
    assert!(differs, "the bound's gradient is not just the mean's");
    // oracle and exact answers: the lower bound is the distance minus a constant
    for mode in ["oracle", "exact"] {
        let a = app.query_ok(
            "g",
            &json!({"configurations": qs, "mode": mode, "gradient": true}),
        );
        assert_eq!(a["lower_bound_gradient"], a["gradient"], "{mode}");
    }
    let plain = app.query_ok("g", &json!({"configurations": qs}));
    assert!(plain.get("lower_bound_gradient").is_none());
}

#[test]
fn exact_gradient_matches_the_geometry() {
    let app = TestApp::start();
    app.create_env("x", &quick_spec(2, 0));
    let qs = configurations(2, 6, 4);
    let answer = app.query_ok(
        "x",
        &json!({"configurations": qs, "mode": "exact", "gradient": true}),
    );
    let gradient = matrix(&answer["gradient"]);
    let scene = small_scene(2);
    for (q, g) in qs.iter().zip(&gradient) {
        let (_, want) = scene.signed_distance_gradient(q);
        assert_eq!(g.len(), 2);
        for j in 0..2 {
            assert!(
                (g[j] - want[j]).abs() < 1e-6 * want[j].abs().max(1.0),
                "{q:?} joint {j}: {} vs {}",
                g[j],
                want[j]
            );
        }
    }
}

/// Labels of `qs` in the small scene (noise-free, so both environments see the same data).
fn labels(dof: usize, qs: &[Vec<f64>]) -> Vec<f64> {
    qs.iter().map(|q| small_scene_distance(dof, q)).collect()
}

#[test]
fn upload_increments_the_version_and_equals_a_fresh_fit_of_the_same_samples() {
    // Both environments start without samples and so keep the identity calibration (a
    // calibration is computed at fit time and kept through appends), with the same fixed
    // hyperparameters: the incremental model must then equal the one-shot one, in distance
    // and in std.
    let app = TestApp::start();
    let spec = quick_spec(2, 0);
    let state = app.create_env("inc", &spec);
    assert_eq!((version(&state), sample_count(&state)), (1, 0));
    let qs = configurations(2, 45, 31);
    let ys = labels(2, &qs);
    let test_qs = configurations(2, 30, 32);
    let prior = app.query_ok("inc", &json!({"configurations": test_qs}));

    let first = app.upload(
        "inc",
        &json!({"configurations": qs[..30], "distances": ys[..30], "refit": false}),
    );
    first.expect(200);
    let first = first.json();
    assert_state(&first, "inc", 2);
    assert_eq!((version(&first), sample_count(&first)), (2, 30));
    assert_eq!(
        first["hyperparameters"],
        fixed_hyper(),
        "refit false keeps them"
    );
    let second = app.upload(
        "inc",
        &json!({"configurations": qs[30..], "distances": ys[30..]}),
    );
    second.expect(200);
    let second = second.json();
    assert_eq!((version(&second), sample_count(&second)), (3, 45));
    assert_eq!(app.get_env("inc").json(), second);

    app.create_env("once", &spec);
    let once = app.upload("once", &json!({"configurations": qs, "distances": ys}));
    once.expect(200);
    assert_eq!(sample_count(&once.json()), 45);

    let a = app.query_ok("inc", &json!({"configurations": test_qs}));
    let b = app.query_ok("once", &json!({"configurations": test_qs}));
    assert_eq!(a["model_version"], json!(3));
    assert_eq!(b["model_version"], json!(2));
    for key in ["distance", "std", "lower_bound"] {
        for (x, y) in floats(&a[key]).iter().zip(floats(&b[key])) {
            assert!(close(*x, y, 1e-9), "{key}: incremental {x} vs one-shot {y}");
        }
    }
    // and the upload changed the model: answers moved towards the data
    let err = |ans: &Value| {
        floats(&ans["distance"])
            .iter()
            .zip(labels(2, &test_qs))
            .map(|(d, t)| (d - t).abs())
            .sum::<f64>()
    };
    assert!(
        err(&a) < 0.5 * err(&prior),
        "{} vs prior {}",
        err(&a),
        err(&prior)
    );
}

#[test]
fn upload_to_a_trained_environment_pulls_the_mean_to_the_labels() {
    // Far-off labels at new configurations: version and count move by one upload and the
    // posterior mean follows the labels (the exact equivalence is checked below in
    // `upload_after_training_equals_a_fresh_environment_given_all_the_samples`).
    let app = TestApp::start();
    let state = app.create_env("t", &quick_spec(2, 40));
    let qs = vec![vec![2.0, 1.0], vec![-2.0, 0.5], vec![1.0, -2.5]];
    let ys = vec![5.0, 5.0, 5.0]; // far from the truth: the mean must move towards them
    let before = floats(&app.query_ok("t", &json!({"configurations": qs}))["distance"]);
    let after_state = app.upload("t", &json!({"configurations": qs, "distances": ys}));
    after_state.expect(200);
    let after_state = after_state.json();
    assert_eq!(version(&after_state), version(&state) + 1);
    assert_eq!(sample_count(&after_state), 43);
    let after = app.query_ok("t", &json!({"configurations": qs}));
    assert_eq!(after["model_version"], json!(version(&state) + 1));
    for (b, a) in before.iter().zip(floats(&after["distance"])) {
        assert!(
            a > *b + 0.5 * (5.0 - b) * 0.5,
            "mean moved from {b} to {a} towards 5"
        );
    }
}

#[test]
fn refit_upload_refits_the_hyperparameters() {
    let app = TestApp::start();
    let mut spec = quick_spec(2, 0);
    spec["model"]["hyperparameters"] =
        json!({"gamma": 30.0, "amplitude": 0.01, "noise_std": 0.5, "mean": -3.0});
    app.create_env("r", &spec);
    let qs = configurations(2, 60, 41);
    let ys = labels(2, &qs);
    let s = app.upload(
        "r",
        &json!({"configurations": qs, "distances": ys, "refit": true}),
    );
    s.expect(200);
    let s = s.json();
    assert_eq!((version(&s), sample_count(&s)), (2, 60));
    let h = &s["hyperparameters"];
    assert_ne!(
        *h, spec["model"]["hyperparameters"],
        "refit changed nothing: {h}"
    );
    let test_qs = configurations(2, 30, 42);
    let d = floats(&app.query_ok("r", &json!({"configurations": test_qs}))["distance"]);
    let err = d
        .iter()
        .zip(labels(2, &test_qs))
        .map(|(a, b)| (a - b).abs())
        .sum::<f64>()
        / 30.0;
    assert!(err < 0.3, "refit model mean abs error {err}");
}

#[test]
fn max_samples_drops_the_oldest() {
    let app = TestApp::start();
    let mut spec = quick_spec(2, 0);
    spec["model"]["max_samples"] = json!(20);
    app.create_env("cap", &spec);
    let qs = configurations(2, 32, 51);
    let ys = labels(2, &qs);
    app.upload(
        "cap",
        &json!({"configurations": qs[..16], "distances": ys[..16]}),
    )
    .expect(200);
    let s = app.upload(
        "cap",
        &json!({"configurations": qs[16..], "distances": ys[16..]}),
    );
    s.expect(200);
    assert_eq!(sample_count(&s.json()), 20);
    // the same as a fresh environment given only the newest 20
    app.create_env("last", &spec);
    app.upload(
        "last",
        &json!({"configurations": qs[12..], "distances": ys[12..]}),
    )
    .expect(200);
    let test_qs = configurations(2, 20, 52);
    let a = floats(&app.query_ok("cap", &json!({"configurations": test_qs}))["distance"]);
    let b = floats(&app.query_ok("last", &json!({"configurations": test_qs}))["distance"]);
    for (x, y) in a.iter().zip(&b) {
        assert!(close(*x, *y, 1e-9), "capped {x} vs newest-20 {y}");
    }
}

#[test]
fn the_paper_environment_trains_and_answers() {
    let app = TestApp::start();
    let r = app.put_env("paper", &paper_spec());
    r.expect(201);
    let state = r.json();
    assert_state(&state, "paper", 7);
    assert_eq!(sample_count(&state), 500);
    let qs = configurations(7, 200, 77);
    let model = app.query_ok("paper", &json!({"configurations": qs}));
    let exact = app.query_ok("paper", &json!({"configurations": qs, "mode": "exact"}));
    let (d, lb, truth) = (
        floats(&model["distance"]),
        floats(&model["lower_bound"]),
        floats(&exact["distance"]),
    );
    let mse = d
        .iter()
        .zip(&truth)
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        / 200.0;
    assert!(
        mse < 0.2,
        "paper environment MSE {mse} (the paper's GP(FK): 0.06)"
    );
    let covered = lb.iter().zip(&truth).filter(|(l, t)| *l <= *t).count();
    assert!(
        covered >= 170,
        "the 95% lower bound covers the truth for {covered}/200 held-out configurations"
    );
}

/// The training set the service draws for `small_spec(dof, n, ..)` (configurations uniform
/// from `training.seed` 7, one reading each of the simulated sensor seeded 1), rebuilt with
/// the library's public API.
fn training_set(dof: usize, n: usize) -> (Vec<Vec<f64>>, Vec<f64>) {
    use clearance_core::oracle::Oracle;
    let scene = std::sync::Arc::new(small_scene(dof));
    let qs = clearance_core::sampling::uniform_configurations(
        scene.arm().expect("a planar scene"),
        n,
        7,
    );
    let sensor =
        clearance_core::oracle::SimulatedOracle::new(scene, 0.05, 1, std::time::Duration::ZERO)
            .expect("sensor");
    let ys = sensor.read(&qs, 1).expect("readings");
    (qs, ys)
}

#[test]
fn upload_after_training_equals_a_fresh_environment_given_all_the_samples() {
    // A: trained with 40 samples by the service, then 12 uploaded. B: no training, the same
    // 40 + 12 samples uploaded. Same fixed hyperparameters, so the posterior mean must agree.
    // The std does not, by design: A's calibration was computed from leave-one-out residuals
    // when it was fitted and is kept through appends, while B, fitted without samples, keeps
    // the identity calibration until a refit.
    let app = TestApp::start();
    let a0 = app.create_env("a", &quick_spec(2, 40));
    let (qs, ys) = training_set(2, 40);
    let extra = configurations(2, 12, 71);
    let extra_ys = labels(2, &extra);
    let a1 = app.upload(
        "a",
        &json!({"configurations": extra, "distances": extra_ys}),
    );
    a1.expect(200);
    let a1 = a1.json();
    assert_eq!(version(&a1), version(&a0) + 1);
    assert_eq!(sample_count(&a1), 52);

    app.create_env("b", &quick_spec(2, 0));
    let mut all_qs = qs.clone();
    all_qs.extend(extra.iter().cloned());
    let mut all_ys = ys.clone();
    all_ys.extend(&extra_ys);
    let b1 = app.upload("b", &json!({"configurations": all_qs, "distances": all_ys}));
    b1.expect(200);
    let b1 = b1.json();
    assert_eq!(sample_count(&b1), 52);
    assert_eq!(a1["calibrated"], json!(true));
    assert_eq!(
        b1["calibrated"],
        json!(false),
        "no calibration without a fit on samples"
    );

    let test_qs = configurations(2, 40, 72);
    let a = app.query_ok("a", &json!({"configurations": test_qs, "gradient": true}));
    let b = app.query_ok("b", &json!({"configurations": test_qs, "gradient": true}));
    for (x, y) in floats(&a["distance"]).iter().zip(floats(&b["distance"])) {
        assert!(
            close(*x, y, 1e-9),
            "trained+uploaded {x} vs all uploaded {y}"
        );
    }
    for (g, h) in matrix(&a["gradient"]).iter().zip(matrix(&b["gradient"])) {
        for (x, y) in g.iter().zip(&h) {
            assert!(close(*x, *y, 1e-8), "gradient {x} vs {y}");
        }
    }
}
