//! Regression tests for attacks on the server: each reproduces an attack against the real
//! binary, bounded in time and count, on loopback only, and checks that the work is
//! bounded, nothing half-done is stored, and the server keeps serving.

use crate::support::*;
use serde_json::json;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

/// Sends the head of a JSON request whose body never finishes (one byte, then silence).
fn dribble(app: &TestApp, path: &str) -> TcpStream {
    let mut stream = TcpStream::connect(app.addr()).expect("connect");
    let head = format!(
        "POST {path} HTTP/1.1\r\nHost: {}\r\nContent-Type: application/json\r\n\
         Content-Length: 100000\r\n\r\n{{",
        app.addr()
    );
    stream.write_all(head.as_bytes()).expect("send head");
    stream
}

#[test]
fn hyperparameters_and_limits_beyond_physical_ranges_are_refused_quickly() {
    let app = TestApp::start();
    let started = Instant::now();
    for (pointer, value) in [
        ("/model/hyperparameters/amplitude", json!(1e308)),
        ("/model/hyperparameters/noise_std", json!(1e308)),
        ("/model/hyperparameters/gamma", json!(1e-300)),
        (
            "/robot/joint_limits",
            json!([[-1e308, 1e308], [-1e308, 1e308]]),
        ),
        ("/robot/links/0/length", json!(1e9)),
        ("/obstacles/0/polygon/0", json!([1e300, 0.0])),
        ("/oracle/noise_std", json!(1e300)),
    ] {
        let mut spec = quick_spec(2, 20);
        if pointer == "/robot/joint_limits" {
            spec["robot"]["joint_limits"] = value;
        } else {
            *spec.pointer_mut(pointer).expect(pointer) = value;
        }
        let code = app.put_env("e", &spec).expect_error(&[422]);
        // a bad value of the spec is the spec's error, never the samples' it would produce
        let expected = if pointer.starts_with("/obstacles") {
            "invalid_obstacle"
        } else {
            "invalid_spec"
        };
        assert_eq!(code, expected, "{pointer}");
    }
    assert!(
        started.elapsed() < Duration::from_secs(20),
        "refusals must not fit anything"
    );
    app.get_env("e").expect_error(&[404]);
    app.create_env("e", &quick_spec(2, 20));
}

#[test]
fn labels_no_scene_could_produce_are_refused_and_change_nothing() {
    let app = TestApp::start();
    let created = app.create_env("e", &quick_spec(2, 20));
    for label in [1e200, -1e200, 1e6, 100.0] {
        let body = json!({"configurations": [[0.1, 0.2]], "distances": [label]});
        let code = app.upload("e", &body).expect_error(&[422]);
        assert_eq!(code, "invalid_samples");
    }
    let angle = json!({"configurations": [[1e9, 0.0]], "distances": [1.0]});
    app.upload("e", &angle).expect_error(&[422]);
    let state = app.get_env("e").json();
    assert_eq!(state["model_version"], created["model_version"]);
    assert_eq!(state["samples"], created["samples"]);
    let answer = app.query_ok(
        "e",
        &json!({"configurations": [[0.3, 0.1]], "mode": "model"}),
    );
    assert!(!answer.to_string().contains("null"), "{answer}");
}

#[test]
fn a_write_that_times_out_is_never_stored() {
    let app = AppOptions::default()
        .arg("--request-timeout-ms", 300)
        .start();
    // labelling 5 samples sleeps 5 x 400 ms in the simulated sensor: far past the timeout
    let mut slow = quick_spec(2, 5);
    slow["oracle"]["latency_ms"] = json!(400);
    let code = app.put_env("slow", &slow).expect_error(&[504]);
    assert_eq!(code, "request_timeout");
    std::thread::sleep(Duration::from_millis(2500));
    app.get_env("slow").expect_error(&[404]);
    // the name is usable at once, and a quick write still succeeds
    app.create_env("slow", &quick_spec(2, 5));
    app.delete_env("slow").expect(204);
}

#[test]
fn a_fit_that_outlives_its_request_stops_and_frees_the_name() {
    let app = AppOptions::default()
        .arg("--request-timeout-ms", 500)
        .start();
    // 3000 samples with fitted hyperparameters: the likelihood search takes seconds
    let spec = small_spec(7, 3000, serde_json::Value::Null);
    app.put_env("big", &spec).expect_error(&[504]);
    let started = Instant::now();
    app.put_env("big", &quick_spec(2, 10)).expect(201);
    assert!(
        started.elapsed() < Duration::from_secs(10),
        "the abandoned fit kept the name locked for {:?}",
        started.elapsed()
    );
    app.get_env("big").expect(200);
}

#[test]
fn slow_bodies_cannot_hold_the_concurrency_permits() {
    let app = AppOptions::default()
        .arg("--concurrency-limit", 2)
        .arg("--body-timeout-ms", 1500)
        .start();
    app.create_env("e", &quick_spec(2, 10));
    let mut dribblers: Vec<TcpStream> = (0..6)
        .map(|_| dribble(&app, "/v1/environments/e/query"))
        .collect();
    std::thread::sleep(Duration::from_millis(200));
    // every permit would be taken if bodies were read under a permit
    for _ in 0..3 {
        app.query_ok(
            "e",
            &json!({"configurations": [[0.0, 0.0]], "mode": "model"}),
        );
    }
    // the dribblers get a JSON 408 once their body deadline passes
    let stream = &mut dribblers[0];
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    let mut answer = vec![0u8; 4096];
    let n = stream.read(&mut answer).expect("an answer");
    let text = String::from_utf8_lossy(&answer[..n]);
    assert!(text.starts_with("HTTP/1.1 408"), "{text}");
    assert!(text.contains("body_timeout"), "{text}");
}

#[test]
fn dot_names_and_sloppy_bearer_headers_are_refused() {
    let app = AppOptions::default().token("s3cret").start();
    for name in ["%2E", "%2E%2E"] {
        let r = app
            .call("PUT", &format!("/v1/environments/{name}"))
            .json(&quick_spec(2, 0))
            .send();
        assert_eq!(r.expect_error(&[400]), "invalid_name");
    }
    // (trailing whitespace is not part of an HTTP header value: it cannot be tested here)
    for header in ["Bearer  s3cret", "Bearer\ts3cret", "Bearers3cret"] {
        let r = app
            .call("GET", "/v1/environments")
            .no_token()
            .authorization(header)
            .send();
        assert_eq!(r.expect_error(&[401]), "unauthorized", "{header:?}");
    }
    app.call("GET", "/v1/environments").send().expect(200);
}

#[test]
fn the_token_can_come_from_a_file() {
    let dir = tempfile::tempdir().expect("dir");
    let file = dir.path().join("token");
    std::fs::write(&file, "from-a-file\n").expect("write token");
    let app = AppOptions::default()
        .arg("--api-token-file", file.display())
        .start();
    let r = app.call("GET", "/v1/environments").send();
    r.expect_error(&[401]);
    app.call("GET", "/v1/environments")
        .bearer("from-a-file")
        .send()
        .expect(200);
}

#[test]
fn a_stalled_log_reader_does_not_freeze_the_server() {
    use std::io::BufRead;
    use std::process::{Command, Stdio};
    let dir = tempfile::tempdir().expect("dir");
    // stderr is a pipe nobody reads: its buffer (64 KiB) fills after a few hundred lines
    let mut child = Command::new(env!("CARGO_BIN_EXE_clearance"))
        .args(["serve", "--listen", "127.0.0.1:0", "--data-dir"])
        .arg(dir.path().join("data"))
        .env("RUST_LOG", "debug")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let mut line = String::new();
    std::io::BufReader::new(child.stdout.take().expect("stdout"))
        .read_line(&mut line)
        .expect("address line");
    let addr = line.trim().trim_start_matches("listening on ").to_string();
    let agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(10)))
        .build()
        .new_agent();
    let started = Instant::now();
    let mut answered = 0;
    for i in 0..1500 {
        let path = format!("http://{addr}/v1/environments/missing-{i}");
        if agent.get(&path).call().is_ok() {
            answered += 1;
        }
    }
    let metrics = agent
        .get(&format!("http://{addr}/metrics"))
        .call()
        .ok()
        .and_then(|mut r| r.body_mut().read_to_string().ok())
        .unwrap_or_default();
    let _ = child.kill();
    let _ = child.wait();
    assert_eq!(
        answered,
        1500,
        "requests stalled after {:?}",
        started.elapsed()
    );
    assert!(
        metrics.contains("clearance_log_lines_dropped_total"),
        "no dropped-lines counter in /metrics"
    );
}

#[test]
fn clients_retrying_at_once_past_the_limit_wait_instead_of_spinning_the_server() {
    // one turn, held 300 ms by each oracle query; 12 clients that send again as soon as they
    // are answered, 503 or not, for 1.5 s
    let wait_ms = 250u64;
    let app = AppOptions::default()
        .arg("--concurrency-limit", 1)
        .arg("--queue-wait-ms", wait_ms)
        .start();
    let mut spec = quick_spec(2, 0);
    spec["oracle"]["latency_ms"] = json!(300);
    app.create_env("slow", &spec);
    let (clients, run) = (12usize, Duration::from_millis(1500));
    let body = json!({"configurations": [[0.1, 0.2]], "mode": "oracle"});
    let started = Instant::now();
    let outcomes: Vec<(usize, usize, Vec<String>)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..clients)
            .map(|_| {
                scope.spawn(|| {
                    let (mut served, mut refused, mut other) = (0, 0, vec![]);
                    while started.elapsed() < run {
                        let r = app
                            .call("POST", "/v1/environments/slow/query")
                            .json(&body)
                            .send();
                        match r.status {
                            200 => served += 1,
                            503 => {
                                assert_eq!(r.json()["error"]["code"], "overloaded");
                                assert!(r.header("retry-after").is_some());
                                refused += 1;
                            }
                            s => other.push(format!("{s}: {}", r.body)),
                        }
                    }
                    (served, refused, other)
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| w.join().expect("client"))
            .collect()
    });
    let elapsed = started.elapsed().as_millis() as usize;
    let served: usize = outcomes.iter().map(|o| o.0).sum();
    let refused: usize = outcomes.iter().map(|o| o.1).sum();
    let other: Vec<&String> = outcomes.iter().flat_map(|o| &o.2).collect();
    assert!(
        other.is_empty(),
        "answers other than 200 and 503: {other:?}"
    );
    // a refusal comes only after a wait, so each client is refused at most once per wait
    // (plus the one under way when the run ended); refused at once, they would spin
    // thousands of times
    let most = clients * (elapsed / wait_ms as usize + 1);
    assert!(
        refused <= most,
        "{refused} refusals in {elapsed} ms from {clients} clients: more than one per \
         {wait_ms} ms wait each ({most})"
    );
    assert!(refused > 0, "12 clients on one turn were never refused");
    // the one turn kept working: about one answer per 300 ms
    assert!(served >= 3, "only {served} queries served in {elapsed} ms");
    // and a request that arrives while the turn is busy waits for it instead of a 503
    let first = std::thread::scope(|scope| {
        let busy = scope.spawn(|| app.query("slow", &body));
        // (the busy query ends about 100 ms later, within the second one's wait)
        std::thread::sleep(Duration::from_millis(200));
        let second = app.query("slow", &body);
        assert_eq!(second.status, 200, "{}", second.body);
        busy.join().expect("first")
    });
    assert_eq!(first.status, 200, "{}", first.body);
}
