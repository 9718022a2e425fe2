//! Retries and concurrent writers over the real server: writes that are safe to retry (`Idempotency-Key`, with its
//! receipt persisted across a restart), `ETag` / `If-Match` / `If-None-Match: *`, and queries
//! pinned to a model version (409 `version_gone` once it is no longer held).

use crate::support::*;
use serde_json::{json, Value};
use std::io::Write;

fn samples(n: usize, offset: f64) -> Value {
    let configurations: Vec<Vec<f64>> = (0..n)
        .map(|i| vec![offset + 0.07 * i as f64, -0.4 + 0.05 * i as f64])
        .collect();
    let distances: Vec<f64> = configurations.iter().map(|q| 1.0 + 0.1 * q[0]).collect();
    json!({"configurations": configurations, "distances": distances})
}

fn upload_keyed(app: &TestApp, name: &str, key: &str, body: &Value) -> Reply {
    app.call("POST", &format!("/v1/environments/{name}/samples"))
        .header("Idempotency-Key", key)
        .json(body)
        .send()
}

fn sample_count(app: &TestApp, name: &str) -> u64 {
    app.get_env(name).expect(200).json()["samples"]
        .as_u64()
        .unwrap()
}

#[test]
fn a_retried_upload_applies_once_even_after_a_restart() {
    let mut app = TestApp::start();
    app.create_env("e", &quick_spec(2, 20));
    let body = samples(5, 0.1);
    let first = upload_keyed(&app, "e", "upload-1", &body);
    first.expect(200);
    assert_eq!(first.json()["samples"], 25);
    assert!(first.header("idempotent-replayed").is_none());
    let again = upload_keyed(&app, "e", "upload-1", &body);
    again.expect(200);
    assert_eq!(again.header("idempotent-replayed"), Some("true"));
    assert_eq!(again.json(), first.json(), "the first answer, again");
    assert_eq!(sample_count(&app, "e"), 25);

    // the same key for another request: refused, nothing changes
    let other = upload_keyed(&app, "e", "upload-1", &samples(3, 0.9));
    assert_eq!(other.expect_error(&[422]), "idempotency_key_reused");
    assert_eq!(sample_count(&app, "e"), 25);
    // keys are per environment, and a new key is a new write
    upload_keyed(&app, "e", "upload-2", &body).expect(200);
    assert_eq!(sample_count(&app, "e"), 30);

    // the receipt is stored with the write: a restart still answers the retry
    app.restart();
    let after = upload_keyed(&app, "e", "upload-1", &body);
    after.expect(200);
    assert_eq!(after.header("idempotent-replayed"), Some("true"));
    assert_eq!(after.json(), first.json());
    assert_eq!(sample_count(&app, "e"), 30);
}

#[test]
fn concurrent_duplicates_apply_once() {
    let app = TestApp::start();
    app.create_env("e", &quick_spec(2, 20));
    let body = samples(4, 0.2);
    let replies: Vec<Reply> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..6)
            .map(|_| s.spawn(|| upload_keyed(&app, "e", "same", &body)))
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for r in &replies {
        r.expect(200);
        assert_eq!(r.json()["samples"], 24, "{}", r.body);
    }
    let applied = replies
        .iter()
        .filter(|r| r.header("idempotent-replayed").is_none())
        .count();
    assert_eq!(applied, 1, "one attempt applied, the others replayed");
    assert_eq!(sample_count(&app, "e"), 24);
}

#[test]
fn a_retried_put_and_delete_learn_their_outcome() {
    let app = TestApp::start();
    let spec = quick_spec(2, 20);
    let put = || {
        app.call("PUT", "/v1/environments/e")
            .header("Idempotency-Key", "create-e")
            .json(&spec)
            .send()
    };
    let created = put();
    created.expect(201);
    let again = put();
    again.expect(201);
    assert_eq!(again.header("idempotent-replayed"), Some("true"));
    assert_eq!(again.json(), created.json());
    assert_eq!(app.get_env("e").json()["model_version"], 1, "not replaced");

    let delete = || {
        app.call("DELETE", "/v1/environments/e")
            .header("Idempotency-Key", "delete-e")
            .send()
    };
    delete().expect(204);
    let retried = delete();
    retried.expect(204);
    assert_eq!(retried.header("idempotent-replayed"), Some("true"));
    // the 204 it replays: no body, no content type
    assert_eq!(
        retried.header("content-type"),
        None,
        "{:?}",
        retried.headers
    );
    assert_eq!(retried.body, "");
    // without its key the same request is a new one
    assert_eq!(
        app.delete_env("e").expect_error(&[404]),
        "environment_not_found"
    );
    // a delete of nothing leaves no receipt: its retry is answered 404 again
    let missing = || {
        app.call("DELETE", "/v1/environments/never")
            .header("Idempotency-Key", "delete-never")
            .send()
    };
    assert_eq!(missing().expect_error(&[404]), "environment_not_found");
    assert_eq!(missing().expect_error(&[404]), "environment_not_found");
}

#[test]
fn if_match_and_if_none_match_guard_writes() {
    let app = TestApp::start();
    let spec = quick_spec(2, 20);
    let created = app
        .call("PUT", "/v1/environments/e")
        .header("If-None-Match", "*")
        .json(&spec)
        .send();
    created.expect(201);
    let tag = created.header("etag").expect("ETag on PUT").to_string();
    assert_eq!(app.get_env("e").header("etag"), Some(tag.as_str()));
    // create-only over an existing environment
    let again = app
        .call("PUT", "/v1/environments/e")
        .header("If-None-Match", "*")
        .json(&spec)
        .send();
    assert_eq!(again.expect_error(&[412]), "precondition_failed");

    // an upload over the right tag, then the old tag is stale
    let uploaded = app
        .call("POST", "/v1/environments/e/samples")
        .header("If-Match", &tag)
        .json(&samples(3, 0.0))
        .send();
    uploaded.expect(200);
    let new_tag = uploaded.header("etag").expect("ETag on upload").to_string();
    assert_ne!(new_tag, tag);
    for (method, path, body) in [
        ("PUT", "/v1/environments/e", Some(&spec)),
        ("POST", "/v1/environments/e/samples", None),
        ("DELETE", "/v1/environments/e", None),
    ] {
        let upload = samples(2, 0.5);
        let mut call = app.call(method, path).header("If-Match", &tag);
        call = match (method, body) {
            ("POST", _) => call.json(&upload),
            (_, Some(b)) => call.json(b),
            _ => call,
        };
        assert_eq!(
            call.send().expect_error(&[412]),
            "precondition_failed",
            "{method}"
        );
    }
    let state = app.get_env("e").json();
    assert_eq!(
        (state["model_version"].clone(), state["samples"].clone()),
        (json!(2), json!(23))
    );
    // `*` and a list holding the current tag match
    app.call("POST", "/v1/environments/e/samples")
        .header("If-Match", &format!("\"other\", {new_tag}"))
        .json(&samples(1, 0.3))
        .send()
        .expect(200);
    app.call("DELETE", "/v1/environments/e")
        .header("If-Match", "*")
        .send()
        .expect(204);
    let gone = app
        .call("POST", "/v1/environments/e/samples")
        .header("If-Match", "*")
        .json(&samples(1, 0.3))
        .send();
    assert!(gone.status == 404 || gone.status == 412, "{}", gone.body);
}

#[test]
fn bad_condition_headers_are_400_and_change_nothing() {
    let app = TestApp::start();
    app.create_env("e", &quick_spec(2, 20));
    for (name, value, code) in [
        ("Idempotency-Key", "has space", "invalid_idempotency_key"),
        ("If-Match", "not-quoted", "invalid_header"),
        ("If-None-Match", "\"a\"", "invalid_header"),
    ] {
        let r = app
            .call("POST", "/v1/environments/e/samples")
            .header(name, value)
            .json(&samples(2, 0.0))
            .send();
        assert_eq!(r.expect_error(&[400]), code, "{name}: {value}");
    }
    let long = "k".repeat(256);
    let r = upload_keyed(&app, "e", &long, &samples(2, 0.0));
    assert_eq!(r.expect_error(&[400]), "invalid_idempotency_key");
    assert_eq!(sample_count(&app, "e"), 20);
}

#[test]
fn pinned_queries_answer_from_their_version_until_it_is_gone() {
    let app = TestApp::start_with(AppOptions::default().arg("--pinned-versions", 3));
    app.create_env("e", &quick_spec(2, 20));
    let configurations = json!([[0.1, 0.2], [1.0, -0.5], [2.5, 0.3]]);
    let first = app.query_ok(
        "e",
        &json!({"configurations": configurations, "gradient": true}),
    );
    assert_eq!(first["model_version"], 1);
    upload_keyed(&app, "e", "u1", &samples(6, 0.0)).expect(200);
    let pinned = json!({"configurations": configurations, "gradient": true, "model_version": 1});
    let old = app.query_ok("e", &pinned);
    assert_eq!(old, first, "version 1 answers exactly as before the upload");
    let current = app.query_ok("e", &json!({"configurations": configurations}));
    assert_eq!(current["model_version"], 2);
    assert_ne!(current["distance"], first["distance"]);
    // three versions are held: 1 is still there at version 3, gone at version 4
    upload_keyed(&app, "e", "u2", &samples(6, 1.0)).expect(200);
    assert_eq!(app.query_ok("e", &pinned)["model_version"], 1);
    upload_keyed(&app, "e", "u3", &samples(6, 2.0)).expect(200);
    let gone = app.query("e", &pinned);
    assert_eq!(gone.expect_error(&[409]), "version_gone");
    assert!(gone.body.contains("current version is 4"), "{}", gone.body);
    let pinned2 = json!({"configurations": configurations, "model_version": 2});
    assert_eq!(app.query_ok("e", &pinned2)["model_version"], 2);
    let never = json!({"configurations": configurations, "model_version": 99});
    assert_eq!(app.query("e", &never).expect_error(&[409]), "version_gone");
    let bad = json!({"configurations": configurations, "model_version": -1});
    assert_eq!(app.query("e", &bad).expect_error(&[422]), "invalid_body");
}

/// Sends an upload with its key and closes the connection without reading the answer (a
/// client that gave up, or a dropped connection).
fn upload_and_drop(app: &TestApp, name: &str, key: &str, body: &Value) {
    let text = body.to_string();
    let mut stream = std::net::TcpStream::connect(app.addr()).unwrap();
    let head = format!(
        "POST /v1/environments/{name}/samples HTTP/1.1\r\nhost: {}\r\ncontent-type: \
         application/json\r\nidempotency-key: {key}\r\ncontent-length: {}\r\n\r\n",
        app.addr(),
        text.len()
    );
    stream.write_all(head.as_bytes()).unwrap();
    stream.write_all(text.as_bytes()).unwrap();
    drop(stream);
}

/// A sensor that accepts connections and never answers: a `PUT` whose training reads it holds
/// the environment's write lock until the sensor's timeout, long after its own 504.
fn hanging_sensor() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    std::thread::spawn(move || {
        let mut held = Vec::new();
        for stream in listener.incoming().flatten() {
            held.push(stream);
        }
    });
    port
}

#[test]
fn every_write_retried_three_times_across_drops_and_timeouts_applies_once() {
    // writes time out after 300 ms; a background client keeps replacing the environment with
    // a spec whose sensor hangs for 800 ms: each such PUT is answered 504 and stores nothing,
    // and meanwhile holds the write lock, so uploads queued behind it time out too (504,
    // nothing stored). The connection of every first attempt is dropped unread, and every
    // upload is sent at least three more times with its key until one succeeds.
    let app = TestApp::start_with(
        AppOptions::default()
            .arg("--request-timeout-ms", 300)
            .arg("--oracle-allow", "127.0.0.1"),
    );
    app.create_env("e", &quick_spec(2, 20));
    let mut poison = quick_spec(2, 5);
    poison["oracle"] = json!({
        "kind": "http",
        "url": format!("http://127.0.0.1:{}/distance", hanging_sensor()),
        "timeout_ms": 800
    });
    let stop = std::sync::atomic::AtomicBool::new(false);
    let (timeouts, expected) = std::thread::scope(|s| {
        let interferer = s.spawn(|| {
            let mut sent = 0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let r = app.put_env("e", &poison);
                assert_eq!(r.expect_error(&[504]), "request_timeout");
                sent += 1;
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
            sent
        });
        let mut expected = 20;
        let mut timeouts = 0;
        for i in 0..8 {
            let key = format!("batch-{i}");
            let body = samples(3, 0.3 * i as f64);
            upload_and_drop(&app, "e", &key, &body);
            let mut outcome: Option<Value> = None;
            for attempt in 0..40 {
                let r = upload_keyed(&app, "e", &key, &body);
                match r.status {
                    200 => {
                        if let Some(first) = &outcome {
                            assert_eq!(&r.json(), first, "batch {i}: a replay answers the same");
                        }
                        outcome = Some(r.json());
                    }
                    504 => timeouts += 1,
                    other => panic!("{other}: {}", r.body),
                }
                if attempt >= 2 && outcome.is_some() {
                    break;
                }
            }
            let outcome = outcome.expect("a retry succeeded");
            expected += 3;
            assert_eq!(outcome["samples"], expected, "batch {i}: {outcome}");
        }
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        assert!(interferer.join().unwrap() > 0);
        (timeouts, expected)
    });
    assert!(
        timeouts > 0,
        "no write timed out: the test injected nothing"
    );
    let state = app.get_env("e").json();
    assert_eq!(state["samples"], expected, "{state}");
    assert_eq!(
        state["spec"],
        quick_spec(2, 20),
        "no poisoned PUT was ever stored"
    );
    eprintln!("{timeouts} upload attempts timed out");
}

#[test]
fn the_planning_client_pins_its_model_version_until_it_is_gone() {
    use clearance_api::client::{Client, HttpDistanceModel};
    use clearance_api::query::QueryMode;
    use clearance_core::planning::DistanceModel;
    let app = TestApp::start_with(AppOptions::default().arg("--pinned-versions", 2));
    app.create_env("e", &quick_spec(2, 20));
    let client = Client::new(app.base_url(), None).unwrap();
    let model = HttpDistanceModel::new(client, "e", QueryMode::Model).unwrap();
    let qs = vec![vec![0.1, 0.2], vec![1.0, -0.5]];
    let first = model.distances(&qs).unwrap();
    assert_eq!(model.pinned_version(), Some(1));
    upload_keyed(&app, "e", "p1", &samples(6, 0.0)).expect(200);
    // the plan goes on with the model it started on
    assert_eq!(model.distances(&qs).unwrap(), first);
    assert_eq!(model.pinned_version(), Some(1));
    // two more versions: 1 is no longer held, the queries move to the current one
    upload_keyed(&app, "e", "p2", &samples(6, 1.0)).expect(200);
    let moved = model.distances(&qs).unwrap();
    assert_eq!(model.pinned_version(), Some(3));
    assert_ne!(moved, first);
    let current = app.query_ok("e", &json!({"configurations": qs}));
    assert_eq!(json!(moved), current["distance"]);
    model.unpin();
    assert_eq!(model.pinned_version(), None);
}

#[test]
fn a_key_replays_its_first_answer_across_a_delete_and_re_create() {
    let app = TestApp::start();
    app.create_env("r", &quick_spec(2, 10));
    let body = samples(3, 0.0);
    let first = upload_keyed(&app, "r", "upload-r", &body);
    first.expect(200);
    assert_eq!(first.json()["samples"], 13);
    // the environment is deleted and created again; the client retries its upload
    app.delete_env("r").expect(204);
    app.create_env("r", &quick_spec(2, 10));
    let retried = upload_keyed(&app, "r", "upload-r", &body);
    retried.expect(200);
    assert_eq!(retried.header("idempotent-replayed"), Some("true"));
    // the first answer, the upload applied once (to the environment it was sent to)
    assert_eq!(retried.json(), first.json());
    assert_eq!(sample_count(&app, "r"), 10);
}

#[test]
fn a_get_whose_if_none_match_names_the_version_is_304() {
    let app = TestApp::start();
    app.create_env("c", &quick_spec(2, 10));
    let r = app.get_env("c");
    let tag = r.header("etag").expect("an ETag").to_string();
    for given in [
        tag.clone(),
        format!("W/{tag}"),
        format!("\"x\", {tag}"),
        "*".into(),
    ] {
        let cached = app
            .call("GET", "/v1/environments/c")
            .header("If-None-Match", &given)
            .send();
        cached.expect(304);
        assert_eq!(cached.body, "", "{given}");
        assert_eq!(cached.header("etag"), Some(tag.as_str()));
    }
    // another version: the state, 200
    upload_keyed(&app, "c", "c-1", &samples(2, 0.0)).expect(200);
    let fresh = app
        .call("GET", "/v1/environments/c")
        .header("If-None-Match", &tag)
        .send();
    fresh.expect(200);
    assert_ne!(fresh.header("etag"), Some(tag.as_str()));
}
