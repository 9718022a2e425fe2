//! Durability: a graceful restart on the same data directory serves the same environments,
//! versions, sample counts and identical answers; a server killed with SIGKILL right after an
//! acknowledged write still has that write. Every test runs for both model kinds (the GP and
//! the workspace field), each on its own server.

use crate::support::*;
use serde_json::{json, Value};

/// Everything observable about the store: the list, every state, answers in each
/// deterministic mode (model with gradients, exact).
fn observe(app: &TestApp, names: &[&str], dof_of: impl Fn(&str) -> usize) -> Value {
    let list = app.get("/v1/environments");
    list.expect(200);
    let mut out = json!({"list": sorted_list(list.json())});
    for name in names {
        let dof = dof_of(name);
        let qs = configurations(dof, 15, 99);
        let state = app.get_env(name);
        state.expect(200);
        out[*name] = json!({
            "state": state.json(),
            "model": app.query_ok(name, &json!({"configurations": qs, "gradient": true})),
            "exact": app.query_ok(name, &json!({"configurations": qs, "mode": "exact"})),
        });
    }
    out
}

fn sorted_list(mut list: Value) -> Value {
    if let Some(envs) = list["environments"].as_array_mut() {
        envs.sort_by(|a, b| a["name"].as_str().cmp(&b["name"].as_str()));
    }
    list
}

fn labelled(dof: usize, n: usize, seed: u64) -> Value {
    let qs = configurations(dof, n, seed);
    let ys: Vec<f64> = qs.iter().map(|q| small_scene_distance(dof, q)).collect();
    json!({"configurations": qs, "distances": ys})
}

/// The spec whose settings the service chooses (GP: hyperparameters by the marginal
/// likelihood; field: smoothing by cross-validation).
fn fitted_spec(kind: &str, dof: usize, samples: usize) -> Value {
    match kind {
        "gp" => small_spec(dof, samples, Value::Null),
        _ => field_spec(dof, samples, Value::Null),
    }
}

#[test]
fn graceful_restart_serves_the_same_everything() {
    for (kind, quick) in quick_specs_of_every_kind() {
        graceful_restart_serves_the_same_everything_for(kind, quick);
    }
}

fn graceful_restart_serves_the_same_everything_for(kind: &str, quick: fn(usize, usize) -> Value) {
    let mut app = TestApp::start();
    // given settings with training samples, settings chosen by the service, and a 0-sample
    // environment grown by uploads (one of them with a refit)
    app.create_env("fixed", &quick(2, 40));
    app.create_env("fitted", &fitted_spec(kind, 2, 40));
    app.create_env("grown", &quick(3, 0));
    app.upload("fixed", &labelled(2, 7, 1)).expect(200);
    app.upload("grown", &labelled(3, 20, 2)).expect(200);
    let mut refit = labelled(3, 15, 3);
    refit["refit"] = json!(true);
    app.upload("grown", &refit).expect(200);
    app.upload("grown", &labelled(3, 5, 4)).expect(200);
    app.create_env("deleted", &quick(2, 0));
    app.delete_env("deleted").expect(204);

    let names = ["fixed", "fitted", "grown"];
    let dof = |n: &str| if n == "grown" { 3 } else { 2 };
    let before = observe(&app, &names, dof);
    assert_eq!(before["fitted"]["state"]["kind"], json!(kind));
    assert_eq!(before["grown"]["state"]["model_version"], json!(4));
    assert_eq!(before["grown"]["state"]["samples"], json!(40));
    assert_eq!(before["fixed"]["state"]["samples"], json!(47));

    assert!(
        app.stop(),
        "SIGTERM should end the server with exit status 0"
    );
    app.restart();
    let after = observe(&app, &names, dof);
    // bit for bit: the stored samples, hyperparameters and calibration rebuild the same GP,
    // the stored snapshot the same field (also for an environment grown by appends)
    for name in names {
        assert_eq!(
            after[name], before[name],
            "{kind} {name}: a restart changed the answers"
        );
    }
    assert_eq!(after, before);
    app.get_env("deleted").expect_error(&[404]);

    // the restarted service keeps counting versions from where it was
    let s = app.upload("grown", &labelled(3, 3, 5));
    s.expect(200);
    assert_eq!(s.json()["model_version"], json!(5));
    assert_eq!(s.json()["samples"], json!(43));
    // and a second restart still agrees
    let again = observe(&app, &names, dof);
    app.restart();
    assert_eq!(observe(&app, &names, dof), again);
}

#[test]
fn sigkill_after_an_acknowledged_upload_keeps_the_upload() {
    for (kind, quick) in quick_specs_of_every_kind() {
        sigkill_after_an_acknowledged_upload_keeps_the_upload_for(kind, quick);
    }
}

fn sigkill_after_an_acknowledged_upload_keeps_the_upload_for(
    kind: &str,
    quick: fn(usize, usize) -> Value,
) {
    let mut app = TestApp::start();
    app.create_env("k", &quick(2, 0));
    app.upload("k", &labelled(2, 20, 10)).expect(200);
    let last = app.upload("k", &labelled(2, 10, 11));
    last.expect(200);
    let acknowledged = last.json();
    let qs = configurations(2, 20, 12);
    let served = app.query_ok("k", &json!({"configurations": qs, "gradient": true}));
    app.kill(); // at once, no graceful shutdown
    app.restart();
    let state = app.get_env("k");
    state.expect(200);
    assert_eq!(
        state.json(),
        acknowledged,
        "{kind}: the acknowledged upload was lost"
    );
    assert_eq!(
        app.query_ok("k", &json!({"configurations": qs, "gradient": true})),
        served,
        "{kind}: the recovered model answers differently"
    );
    if kind != "gp" {
        return;
    }
    // the recovered GP is the one that would be built from all the samples at once
    app.create_env("twin", &quick(2, 0));
    let mut all = labelled(2, 20, 10);
    let more = labelled(2, 10, 11);
    for key in ["configurations", "distances"] {
        let extra = more[key].as_array().expect("array").clone();
        all[key].as_array_mut().expect("array").extend(extra);
    }
    app.upload("twin", &all).expect(200);
    let a = app.query_ok("k", &json!({"configurations": qs}));
    let b = app.query_ok("twin", &json!({"configurations": qs}));
    for (x, y) in floats(&a["distance"]).iter().zip(floats(&b["distance"])) {
        assert!(close(*x, y, 1e-9), "recovered {x} vs rebuilt {y}");
    }
}

#[test]
fn sigkill_after_acknowledged_create_and_delete_keeps_them() {
    for (_, quick) in quick_specs_of_every_kind() {
        let mut app = TestApp::start();
        app.create_env("stays", &quick(2, 30));
        app.create_env("goes", &quick(2, 0));
        let qs = configurations(2, 10, 13);
        let answer = app.query_ok("stays", &json!({"configurations": qs}));
        app.delete_env("goes").expect(204);
        let created = app.put_env("new", &quick(3, 5));
        created.expect(201);
        app.kill();
        app.restart();
        app.get_env("goes").expect_error(&[404]);
        assert_eq!(app.get_env("new").json(), created.json());
        assert_eq!(
            app.query_ok("stays", &json!({"configurations": qs})),
            answer
        );
        let list = app.get("/v1/environments").json();
        assert_eq!(list["environments"].as_array().map(Vec::len), Some(2));
    }
}

#[test]
fn a_replaced_environment_survives_a_restart_as_replaced() {
    for (_, quick) in quick_specs_of_every_kind() {
        let mut app = TestApp::start();
        app.create_env("r", &quick(2, 10));
        app.upload("r", &labelled(2, 5, 20)).expect(200);
        let replaced = app.put_env("r", &quick(3, 8));
        replaced.expect(200);
        app.kill();
        app.restart();
        let state = app.get_env("r");
        assert_eq!(state.json(), replaced.json());
        assert_eq!(
            state.json()["samples"],
            json!(8),
            "old samples must be gone"
        );
        // 8 calibration residuals allow a field bound up to confidence 8/9
        app.query_ok(
            "r",
            &json!({"configurations": [[0.1, 0.2, 0.3]], "confidence": 0.8}),
        );
    }
}
