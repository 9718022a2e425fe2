//! Asynchronous training over the real server: `PUT` with `Prefer: respond-async` answers 202 and trains in
//! the background; the state goes `training` -> `ready` (or `failed`, with the error); an
//! accepted training survives SIGKILL (trained again at the next start); a later `PUT` or a
//! `DELETE` wins over it; its idempotency key replays the 202.

use crate::support::*;
use serde_json::{json, Value};
use std::time::{Duration, Instant};

/// A GP whose hyperparameters are fitted (the likelihood search takes a while in a debug
/// build): a training slow enough to be seen running.
fn slow_spec() -> Value {
    small_spec(2, 300, Value::Null)
}

fn put_async(app: &TestApp, name: &str, spec: &Value) -> Reply {
    app.call("PUT", &format!("/v1/environments/{name}"))
        .header("Prefer", "respond-async")
        .json(spec)
        .send()
}

/// Polls the state of `name` until its status is `status` (at most 120 s).
fn wait_for_status(app: &TestApp, name: &str, status: &str) -> Value {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let r = app.get_env(name);
        if r.status == 200 && r.json()["status"] == status {
            return r.json();
        }
        assert!(
            Instant::now() < deadline,
            "{name} never became {status}: {} {}",
            r.status,
            r.body
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn an_asynchronous_put_answers_202_then_trains_to_ready() {
    let app = TestApp::start();
    let accepted = put_async(&app, "slow", &slow_spec());
    accepted.expect(202);
    assert_eq!(accepted.header("preference-applied"), Some("respond-async"));
    assert_eq!(accepted.header("location"), Some("/v1/environments/slow"));
    let body = accepted.json();
    assert_eq!(body["status"], "training", "{body}");
    assert_eq!(body["name"], "slow");
    assert!(body["training"]["accepted_at"].is_string());
    assert_eq!(body["spec"], slow_spec());
    // while it trains (if it still does): the state says so, queries are refused with 409
    let now = app.get_env("slow");
    if now.json()["status"] == "training" {
        let q = app.query("slow", &json!({"configurations": [[0.0, 0.0]]}));
        if q.status != 200 {
            assert_eq!(q.expect_error(&[409]), "environment_training");
        }
        let listed = app.get("/v1/environments").json();
        let names: Vec<&Value> = listed["training"]
            .as_array()
            .map(|a| a.iter().map(|t| &t["name"]).collect())
            .unwrap_or_default();
        assert!(
            names.is_empty() || names == vec![&json!("slow")],
            "{listed}"
        );
    }
    let ready = wait_for_status(&app, "slow", "ready");
    assert_eq!(ready["model_version"], 1);
    assert_eq!(ready["samples"], 300);
    assert!(ready.get("training").is_none(), "{ready}");
    app.query_ok("slow", &json!({"configurations": [[0.0, 0.0]]}));
    // a synchronous PUT of the same spec gives the same model: the training is seeded
    let sync = app.create_env("twin", &slow_spec());
    assert_eq!(sync["hyperparameters"], ready["hyperparameters"]);
}

#[test]
fn a_failed_training_shows_its_error_until_the_next_write() {
    let app = AppOptions::default()
        .arg("--oracle-allow", "127.0.0.1")
        .start();
    // a sensor nobody listens on: labelling the training set fails
    let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = closed.local_addr().unwrap().port();
    drop(closed);
    let mut spec = quick_spec(2, 10);
    spec["oracle"] = json!({"kind": "http", "url": format!("http://127.0.0.1:{port}/distance"), "timeout_ms": 500});
    put_async(&app, "broken", &spec).expect(202);
    let failed = wait_for_status(&app, "broken", "failed");
    assert_eq!(
        failed["training"]["error"]["code"], "oracle_unavailable",
        "{failed}"
    );
    assert_eq!(failed["spec"], spec);
    // nothing was stored: not served, not listed as an environment
    let q = app.query("broken", &json!({"configurations": [[0.0, 0.0]]}));
    assert_eq!(q.expect_error(&[404]), "environment_not_found");
    let list = app.get("/v1/environments").json();
    assert_eq!(list["environments"], json!([]));
    assert_eq!(list["training"][0]["status"], "failed");
    // a replacement of a served version that fails leaves the served version, marked failed
    app.create_env("kept", &quick_spec(2, 10));
    put_async(&app, "kept", &spec).expect(202);
    let kept = wait_for_status(&app, "kept", "failed");
    assert_eq!(kept["model_version"], 1);
    assert_eq!(kept["training"]["error"]["code"], "oracle_unavailable");
    app.query_ok("kept", &json!({"configurations": [[0.0, 0.0]]}));
    // the next write clears it
    app.create_env("broken", &quick_spec(2, 10));
    assert_eq!(app.get_env("broken").json()["status"], "ready");
    app.delete_env("kept").expect(204);
    assert_eq!(
        app.get_env("kept").expect_error(&[404]),
        "environment_not_found"
    );
}

#[test]
fn an_accepted_training_survives_sigkill() {
    let mut app = TestApp::start();
    put_async(&app, "slow", &slow_spec()).expect(202);
    app.kill();
    app.restart();
    let ready = wait_for_status(&app, "slow", "ready");
    assert_eq!(ready["samples"], 300);
    assert_eq!(ready["model_version"], 1);
    // committed: a later restart serves it as stored, and trains nothing again
    app.restart();
    let again = app.get_env("slow").json();
    assert_eq!(again["status"], "ready");
    assert_eq!(again["hyperparameters"], ready["hyperparameters"]);
}

#[test]
fn the_latest_write_wins_over_a_running_training() {
    let app = TestApp::start();
    // a DELETE stops it: nothing is ever committed
    put_async(&app, "a", &slow_spec()).expect(202);
    app.delete_env("a").expect(204);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        app.get_env("a").expect_error(&[404]),
        "environment_not_found"
    );
    // a synchronous PUT replaces it
    put_async(&app, "b", &slow_spec()).expect(202);
    let quick = quick_spec(2, 12);
    let replaced = app.create_env("b", &quick);
    assert_eq!(replaced["samples"], 12);
    std::thread::sleep(Duration::from_millis(300));
    let state = app.get_env("b").json();
    assert_eq!(
        (state["status"].clone(), state["samples"].clone()),
        (json!("ready"), json!(12))
    );
    assert_eq!(state["model_version"], 1);
    // a second asynchronous PUT replaces the first
    put_async(&app, "c", &slow_spec()).expect(202);
    put_async(&app, "c", &quick).expect(202);
    let ready = wait_for_status(&app, "c", "ready");
    assert_eq!(ready["samples"], 12);
    assert_eq!(ready["model_version"], 1);
}

#[test]
fn an_asynchronous_put_is_replayed_by_its_key() {
    let app = TestApp::start();
    let spec = quick_spec(2, 12);
    let send = || {
        app.call("PUT", "/v1/environments/k")
            .header("Prefer", "respond-async")
            .header("Idempotency-Key", "async-1")
            .json(&spec)
            .send()
    };
    let first = send();
    first.expect(202);
    wait_for_status(&app, "k", "ready");
    let again = send();
    again.expect(202);
    assert_eq!(again.header("idempotent-replayed"), Some("true"));
    assert_eq!(again.json(), first.json());
    assert_eq!(
        app.get_env("k").json()["model_version"],
        1,
        "not trained twice"
    );
    // bad specs are refused at once, as for a synchronous PUT
    let bad = app
        .call("PUT", "/v1/environments/bad")
        .header("Prefer", "respond-async")
        .json(&json!({"robot": {"links": []}}))
        .send();
    bad.expect_error(&[422]);
    assert_eq!(
        app.get_env("bad").expect_error(&[404]),
        "environment_not_found"
    );
}

/// A quick spec (fixed hyperparameters, `samples` samples) whose simulated sensor takes
/// `latency_ms` per reading: a training that takes that long, asleep rather than computing.
fn sleepy_spec(samples: usize, latency_ms: u64) -> Value {
    let mut spec = quick_spec(2, samples);
    spec["oracle"]["latency_ms"] = json!(latency_ms);
    spec
}

/// Polls `name` until it serves `samples` samples with no training beside it.
fn wait_for_samples(app: &TestApp, name: &str, samples: u64) -> Value {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let r = app.get_env(name);
        let state = r.json();
        if r.status == 200 && state["samples"] == samples && state.get("training").is_none() {
            return state;
        }
        assert!(
            Instant::now() < deadline,
            "{name} never served {samples} samples: {} {}",
            r.status,
            r.body
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn refused_writes_never_drop_an_accepted_training() {
    let app = TestApp::start();
    app.create_env("e", &quick_spec(2, 10));
    let spec = sleepy_spec(14, 1_500);
    let send = || {
        app.call("PUT", "/v1/environments/e")
            .header("Prefer", "respond-async")
            .header("Idempotency-Key", "async-e")
            .json(&spec)
            .send()
    };
    send().expect(202);
    // a retry of the accepted PUT is its replay, and stops nothing
    let again = send();
    again.expect(202);
    assert_eq!(again.header("idempotent-replayed"), Some("true"));
    // writes refused by their preconditions stop nothing either
    let stale = "\"0-1\"";
    let put = app
        .call("PUT", "/v1/environments/e")
        .header("If-Match", stale)
        .json(&quick_spec(2, 11))
        .send();
    assert_eq!(put.expect_error(&[412]), "precondition_failed");
    let delete = app
        .call("DELETE", "/v1/environments/e")
        .header("If-Match", stale)
        .send();
    assert_eq!(delete.expect_error(&[412]), "precondition_failed");
    // nor does a write that fails: a sensor nobody listens on
    let mut failing = quick_spec(2, 10);
    failing["oracle"] = json!({"kind": "http", "url": "http://127.0.0.1:9/distance"});
    app.put_env("e", &failing).expect_error(&[422, 502]);
    let state = app.get_env("e").json();
    assert_eq!(state["status"], "training", "{state}");
    assert_eq!(state["model_version"], 1, "{state}");
    // the accepted training commits as the next version
    let done = wait_for_samples(&app, "e", 14);
    assert_eq!(done["model_version"], 2, "{done}");
    assert_eq!(done["status"], "ready");
}

#[test]
fn if_none_match_sees_a_pending_create() {
    let app = TestApp::start();
    let spec = sleepy_spec(14, 1_500);
    let create_only = |asynchronous: bool, spec: &Value| {
        let mut call = app
            .call("PUT", "/v1/environments/n")
            .header("If-None-Match", "*");
        if asynchronous {
            call = call.header("Prefer", "respond-async");
        }
        call.json(spec).send()
    };
    create_only(true, &spec).expect(202);
    // the name is taken by the pending create: a second create, either form, is refused
    let sync = create_only(false, &quick_spec(2, 10));
    assert_eq!(sync.expect_error(&[412]), "precondition_failed");
    let asynchronous = create_only(true, &quick_spec(2, 10));
    assert_eq!(asynchronous.expect_error(&[412]), "precondition_failed");
    let done = wait_for_samples(&app, "n", 14);
    assert_eq!(done["model_version"], 1, "{done}");
    // a write without preconditions replaces a pending training once it commits
    app.call("PUT", "/v1/environments/n")
        .header("Prefer", "respond-async")
        .json(&sleepy_spec(16, 1_500))
        .send()
        .expect(202);
    let replaced = app.create_env("n", &quick_spec(2, 12));
    assert_eq!(replaced["samples"], 12);
    std::thread::sleep(Duration::from_millis(2_000));
    let state = app.get_env("n").json();
    assert_eq!(
        (state["samples"].clone(), state["model_version"].clone()),
        (json!(12), json!(2)),
        "{state}"
    );
    assert!(state.get("training").is_none(), "{state}");
}

/// The running and queued trainings among `names`, as their states show them, and how many
/// of them serve with no training beside them.
fn training_counts(app: &TestApp, names: &[&str]) -> (usize, usize, usize) {
    let (mut running, mut queued, mut ready) = (0, 0, 0);
    for name in names {
        let state = app.get_env(name).json();
        if state["status"] == "training" {
            if state["training"]["queued"] == true {
                queued += 1;
            } else {
                running += 1;
            }
        } else if state["status"] == "ready" && state.get("training").is_none() {
            ready += 1;
        }
    }
    (running, queued, ready)
}

#[test]
fn background_trainings_are_bounded_and_queued_also_after_a_restart() {
    let mut app = AppOptions::default().arg("--max-trainings", 1).start();
    let names = ["q1", "q2", "q3"];
    for name in names {
        let accepted = app
            .call("PUT", &format!("/v1/environments/{name}"))
            .header("Prefer", "respond-async")
            .json(&sleepy_spec(12, 1_000))
            .send();
        accepted.expect(202);
        assert_eq!(accepted.json()["training"]["queued"], true);
    }
    let (running, queued, _) = training_counts(&app, &names);
    assert!(
        running <= 1 && running + queued == 3,
        "{running} running, {queued} queued"
    );
    let page = app.metrics();
    assert!(
        page.contains("clearance_trainings{state=\"queued\"}"),
        "{page}"
    );
    // killed with trainings queued: the restart resumes them under the same bound
    app.kill();
    app.restart();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut most_running = 0;
    loop {
        let (running, _, ready) = training_counts(&app, &names);
        most_running = most_running.max(running);
        assert!(
            running <= 1,
            "{running} trainings at once under --max-trainings 1"
        );
        if ready == names.len() {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the resumed trainings never finished"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(most_running, 1);
    for name in names {
        assert_eq!(wait_for_samples(&app, name, 12)["model_version"], 1);
    }
}
