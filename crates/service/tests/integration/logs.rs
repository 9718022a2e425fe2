//! What an operator sees: the JSON request lines (one per request, probes at DEBUG, numbers
//! as numbers, the request id on every line a request causes, one line for a 5xx), the fit
//! line of a `PUT`, the warning of a server without a token, the drain on SIGTERM and the
//! start-up checks of `--listen`.

use crate::support::*;
use serde_json::{json, Value};
use std::net::TcpListener;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const WAIT: Duration = Duration::from_secs(20);

/// Every stderr line as JSON; panics on a line that is not.
fn json_lines(text: &str) -> Vec<Value> {
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect()
}

/// The request id of a line (from its request span).
fn request_id(line: &Value) -> Option<&str> {
    line["span"]["request_id"].as_str()
}

fn lines_of<'a>(lines: &'a [Value], id: &str) -> Vec<&'a Value> {
    lines.iter().filter(|l| request_id(l) == Some(id)).collect()
}

fn is_request_line(line: &Value) -> bool {
    line["fields"]["message"] == "request"
}

/// A 1-link environment whose remote sensor does not exist.
fn dead_sensor_spec() -> Value {
    let l = TcpListener::bind("127.0.0.1:0").expect("bind");
    let url = format!("http://{}/distances", l.local_addr().expect("addr"));
    drop(l);
    let mut spec = quick_spec(1, 0);
    spec["oracle"] = json!({"kind": "http", "url": url, "timeout_ms": 2000});
    spec
}

#[test]
fn request_lines_are_one_json_line_per_request_with_numbers_and_ids() {
    let app = AppOptions::default()
        .arg("--log-format", "json")
        .env("RUST_LOG", "info")
        .start();
    let put = app
        .call("PUT", "/v1/environments/logs")
        .header("x-request-id", "it-put")
        .json(&quick_spec(2, 30))
        .send();
    put.expect(201);
    app.call("GET", "/healthz")
        .header("x-request-id", "it-probe")
        .send()
        .expect(200);
    app.call("GET", "/metrics")
        .header("x-request-id", "it-scrape")
        .send()
        .expect(200);
    let q =
        json!({"configurations": configurations(2, 3, 1), "mode": "hybrid", "threshold": 100.0});
    app.call("POST", "/v1/environments/logs/query")
        .header("x-request-id", "it-query")
        .json(&q)
        .send()
        .expect(200);
    let text = app.wait_for_stderr(WAIT, |t| t.contains("it-query"));
    let lines = json_lines(&text);

    // start-up says that there is no token
    assert!(
        lines.iter().any(|l| l["level"] == "WARN"
            && l["fields"]["message"]
                .as_str()
                .is_some_and(|m| m.contains("no API token"))),
        "no warning about the missing token:\n{text}"
    );
    // probes and scrapes log nothing at INFO
    assert!(lines_of(&lines, "it-probe").is_empty(), "{text}");
    assert!(lines_of(&lines, "it-scrape").is_empty(), "{text}");
    // the query: one line, numbers as numbers, the facts of the request
    let query = lines_of(&lines, "it-query");
    assert_eq!(query.len(), 1, "{query:?}");
    let f = &query[0]["fields"];
    assert_eq!(query[0]["level"], "INFO");
    assert_eq!(f["message"], "request");
    assert_eq!(f["status"], 200);
    assert!(f["latency_us"].is_u64(), "latency_us {}", f["latency_us"]);
    assert!(f["latency_us"].as_u64() > Some(0));
    assert_eq!(f["route"], "/v1/environments/:name/query");
    assert_eq!(f["environment"], "logs");
    assert_eq!(f["mode"], "hybrid");
    assert_eq!(f["batch"], 3);
    assert_eq!(f["model_version"], 1);
    assert_eq!(query[0]["span"]["method"], "POST");
    // the PUT: its request line and the fit line, both with its id
    let put = lines_of(&lines, "it-put");
    assert_eq!(put.len(), 2, "{put:?}");
    let fit = put
        .iter()
        .find(|l| l["fields"]["message"] == "model fitted")
        .unwrap_or_else(|| panic!("no fit line: {put:?}"));
    let f = &fit["fields"];
    assert!(f["fit_seconds"].as_f64().is_some_and(|s| s > 0.0), "{f}");
    assert_eq!(f["samples"], 30);
    assert_eq!(f["environment"], "logs");
    assert_eq!(f["kernel"], "fk");
    let hyper: Value = serde_json::from_str(f["hyperparameters"].as_str().unwrap_or("")).unwrap();
    assert_eq!(hyper["gamma"], 1.0, "{hyper}");
    let request = put.iter().find(|l| is_request_line(l)).expect("PUT line");
    assert_eq!(request["fields"]["status"], 201);
    assert_eq!(request["fields"]["model_version"], 1);
}

#[test]
fn a_server_error_is_one_line_and_blocking_work_keeps_the_request_id() {
    let app = AppOptions::default()
        .arg("--oracle-allow", "127.0.0.1")
        .arg("--log-format", "json")
        .env("RUST_LOG", "info,clearance=debug")
        .start();
    app.create_env("dead", &dead_sensor_spec());
    let r = app
        .call("POST", "/v1/environments/dead/query")
        .header("x-request-id", "it-5xx")
        .json(&json!({"configurations": [[0.5]], "mode": "oracle"}))
        .send();
    r.expect_error(&[502]);
    app.call("GET", "/readyz")
        .header("x-request-id", "it-ready")
        .send()
        .expect(200);
    let text = app.wait_for_stderr(WAIT, |t| t.contains("it-ready"));
    let lines = json_lines(&text);
    let failed = lines_of(&lines, "it-5xx");
    let loud: Vec<&&Value> = failed.iter().filter(|l| l["level"] != "DEBUG").collect();
    assert_eq!(
        loud.len(),
        1,
        "a 5xx must log one line at INFO or above: {failed:?}"
    );
    let f = &loud[0]["fields"];
    assert_eq!(loud[0]["level"], "WARN");
    assert_eq!(f["status"], 502);
    assert_eq!(f["error_code"], "oracle_unavailable");
    assert!(f["error"].as_str().is_some_and(|e| !e.is_empty()), "{f}");
    assert_eq!(f["mode"], "oracle");
    // the sensor's own line, logged on a blocking thread, has the request's id
    assert!(
        failed
            .iter()
            .any(|l| l["fields"]["message"] == "oracle call failed" && l["level"] == "DEBUG"),
        "the oracle line lost its request id: {failed:?}"
    );
    // at DEBUG the probe has its line
    let probe = lines_of(&lines, "it-ready");
    assert_eq!(probe.len(), 1, "{probe:?}");
    assert_eq!(probe[0]["level"], "DEBUG");
}

#[test]
fn sigterm_turns_readyz_to_503_while_requests_are_still_served() {
    let mut app = AppOptions::default().arg("--drain-delay-ms", 1500).start();
    app.create_env("d", &quick_spec(1, 0));
    app.get("/readyz").expect(200);
    app.terminate();
    let deadline = Instant::now() + Duration::from_secs(5);
    let draining = loop {
        let r = app.call("GET", "/readyz").no_retry().try_send();
        match r {
            Ok(r) if r.status == 503 => break r,
            _ if Instant::now() > deadline => panic!("/readyz never turned 503"),
            _ => std::thread::sleep(Duration::from_millis(20)),
        }
    };
    assert_eq!(draining.expect_error(&[503]), "draining");
    assert!(draining.header("retry-after").is_some());
    // still serving during the delay
    app.get("/healthz").expect(200);
    app.get_env("d").expect(200);
    let page = crate::metrics::scrape(&app);
    assert_eq!(page.value("clearance_draining", &[]), Some(1.0));
    assert_eq!(page.value("clearance_ready", &[]), Some(0.0));
    assert!(
        app.stop(),
        "the server did not exit cleanly after the drain"
    );
}

/// Runs `clearance serve ARGS` expecting it to exit by itself; its status and stderr.
fn serve_exits(args: &[&str]) -> (std::process::ExitStatus, String) {
    let dir = tempfile::tempdir().expect("dir");
    let mut command = Command::new(env!("CARGO_BIN_EXE_clearance"));
    command
        .arg("serve")
        .args(args)
        .arg("--data-dir")
        .arg(dir.path().join("data"))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for (key, _) in std::env::vars() {
        if key.starts_with("CLEARANCE_") {
            command.env_remove(key);
        }
    }
    let mut child = command.spawn().expect("spawn");
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            let output = child.wait_with_output().expect("output");
            return (status, String::from_utf8_lossy(&output.stderr).into_owned());
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("clearance serve {args:?} did not exit");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn a_public_address_without_a_token_is_refused_before_binding() {
    let (status, stderr) = serve_exits(&["--listen", "0.0.0.0:0"]);
    assert!(!status.success());
    assert!(
        stderr.contains("refusing") && stderr.contains("--allow-unauthenticated"),
        "{stderr}"
    );
    let (status, stderr) = serve_exits(&[
        "--listen",
        "[::]:0",
        "--api-token-file",
        "/nonexistent/token",
    ]);
    assert!(!status.success());
    assert!(stderr.contains("/nonexistent/token"), "{stderr}");
}

#[test]
fn listen_takes_host_names_and_a_busy_address_is_named() {
    let app = AppOptions::default().arg("--listen", "localhost:0").start();
    assert!(app.addr().ip().is_loopback(), "{}", app.addr());
    app.get("/healthz").expect(200);
    let busy = TcpListener::bind("127.0.0.1:0").expect("bind");
    let address = busy.local_addr().expect("addr").to_string();
    let (status, stderr) = serve_exits(&["--listen", &address]);
    assert!(!status.success());
    assert!(
        stderr.contains(&format!("cannot listen on {address}")),
        "the error does not name {address}: {stderr}"
    );
    let (status, stderr) = serve_exits(&["--log-format", "xml"]);
    assert!(!status.success());
    assert!(
        stderr.contains("text") && stderr.contains("json"),
        "{stderr}"
    );
}

#[test]
fn a_token_file_guards_v1() {
    let dir = tempfile::tempdir().expect("dir");
    let file = dir.path().join("token");
    std::fs::write(&file, "s3cret\n").expect("token file");
    let app = AppOptions::default()
        .arg("--api-token-file", file.display())
        .start();
    app.get("/v1/environments").expect_error(&[401]);
    app.call("GET", "/v1/environments")
        .bearer("s3cret")
        .send()
        .expect(200);
    app.get("/readyz").expect(200);
}
