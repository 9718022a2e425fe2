//! Connection-level attacks: idle and dribbling sockets, the connection cap under a
//! small open-file limit, and the deadline on the SIGTERM drain. Bounded in time and count, on
//! loopback only.

use crate::support::*;
use serde_json::json;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

/// Whether the server closes `stream` within `within` (EOF or reset on read).
fn closed_within(stream: &mut TcpStream, within: Duration) -> bool {
    stream.set_read_timeout(Some(within)).expect("read timeout");
    let mut buf = [0u8; 1024];
    loop {
        match stream.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => continue,
            Err(e) => {
                return !matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                )
            }
        }
    }
}

/// `GET /healthz` on a fresh connection, bounded by `timeout`: whether it answered 200.
fn healthz(app: &TestApp, timeout: Duration) -> bool {
    let Ok(mut stream) = TcpStream::connect_timeout(&app.addr(), timeout) else {
        return false;
    };
    let _ = stream.set_read_timeout(Some(timeout));
    let request = format!(
        "GET /healthz HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n",
        app.addr()
    );
    if stream.write_all(request.as_bytes()).is_err() {
        return false;
    }
    let mut answer = String::new();
    let _ = stream.read_to_string(&mut answer);
    answer.starts_with("HTTP/1.1 200")
}

#[test]
fn idle_and_dribbling_connections_are_closed_after_the_header_timeout() {
    let app = AppOptions::default()
        .arg("--header-timeout-ms", 1000)
        .start();
    let mut idle = TcpStream::connect(app.addr()).expect("connect");
    let mut dribbler = TcpStream::connect(app.addr()).expect("connect");
    dribbler
        .write_all(b"GET /healthz HTTP/1.1\r\nHo")
        .expect("part of a head");
    // a kept-alive connection that had its answer and then went quiet
    let mut kept = TcpStream::connect(app.addr()).expect("connect");
    kept.write_all(format!("GET /healthz HTTP/1.1\r\nHost: {}\r\n\r\n", app.addr()).as_bytes())
        .expect("request");
    let mut buf = [0u8; 512];
    kept.set_read_timeout(Some(Duration::from_secs(5)))
        .expect("timeout");
    let n = kept.read(&mut buf).expect("answer");
    assert!(buf[..n].starts_with(b"HTTP/1.1 200"));
    let started = Instant::now();
    for (what, stream) in [
        ("idle", &mut idle),
        ("dribbling", &mut dribbler),
        ("kept-alive", &mut kept),
    ] {
        assert!(
            closed_within(stream, Duration::from_secs(6)),
            "the {what} connection was still open after {:?}",
            started.elapsed()
        );
    }
    assert!(healthz(&app, Duration::from_secs(5)));
}

#[test]
fn idle_sockets_beyond_the_open_file_limit_do_not_lock_out_healthz() {
    // 300 idle sockets against a server allowed 256 descriptors, header timeout far longer
    // than the test: only the connection cap (oldest idle closed for a newcomer) keeps it
    // accepting
    let app = AppOptions::default()
        .fd_limit(256)
        .arg("--header-timeout-ms", 60_000)
        .start();
    app.create_env("e", &quick_spec(2, 10));
    let mut idle = Vec::new();
    for _ in 0..300 {
        if let Ok(s) = TcpStream::connect_timeout(&app.addr(), Duration::from_secs(2)) {
            idle.push(s);
        }
    }
    assert!(idle.len() >= 256, "only {} connections opened", idle.len());
    std::thread::sleep(Duration::from_millis(300));
    let started = Instant::now();
    for _ in 0..5 {
        assert!(
            healthz(&app, Duration::from_secs(5)),
            "/healthz did not answer with {} idle sockets open",
            idle.len()
        );
    }
    app.query_ok(
        "e",
        &json!({"configurations": [[0.1, 0.2]], "mode": "model"}),
    );
    assert!(started.elapsed() < Duration::from_secs(20));
    let metrics = app.metrics();
    assert!(
        metrics.contains("clearance_connections_evicted_total"),
        "no eviction counted"
    );
    drop(idle);
}

#[test]
fn the_drain_has_a_deadline_after_which_the_process_exits() {
    let mut app = AppOptions::default()
        .arg("--drain-timeout-ms", 1000)
        .start();
    // a GP of 7,000 samples: seconds of kernel matrix and factorisation
    let mut slow = quick_spec(2, 7000);
    slow["model"]["max_samples"] = json!(7000);
    let addr = app.addr();
    let client = std::thread::spawn(move || {
        let mut stream = TcpStream::connect(addr).expect("connect");
        let body = slow.to_string();
        let request = format!(
            "PUT /v1/environments/slow HTTP/1.1\r\nHost: {addr}\r\nContent-Type: \
             application/json\r\nContent-Length: {}\r\n\r\n{body}",
            body.len()
        );
        stream.write_all(request.as_bytes()).expect("send");
        let mut answer = String::new();
        let _ = stream.read_to_string(&mut answer);
        answer
    });
    std::thread::sleep(Duration::from_millis(500));
    app.terminate();
    let started = Instant::now();
    while app.is_running() && started.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let took = started.elapsed();
    assert!(
        !app.is_running(),
        "still running {took:?} after SIGTERM with a drain timeout of 1 s"
    );
    assert!(took < Duration::from_secs(6), "exited only after {took:?}");
    let stderr = app.stderr_tail();
    assert!(stderr.contains("drain timeout"), "{stderr}");
    let answer = client.join().expect("client");
    assert!(!answer.starts_with("HTTP/1.1 2"), "{answer}");
}

/// Sends `head` (a complete request head) on a fresh connection; the answer's status line and
/// body.
fn raw(app: &TestApp, head: &str) -> (String, String) {
    let mut stream = TcpStream::connect(app.addr()).expect("connect");
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    stream.write_all(head.as_bytes()).expect("send");
    let mut answer = String::new();
    let _ = stream.read_to_string(&mut answer);
    let (top, body) = answer.split_once("\r\n\r\n").unwrap_or((&answer, ""));
    (
        top.lines().next().unwrap_or("").to_string(),
        body.to_string(),
    )
}

#[test]
fn long_uris_and_header_floods_get_json_errors() {
    let app = TestApp::start();
    let host = app.addr();
    let path = format!("/v1/environments/{}", "a".repeat(10_000));
    let (status, body) = raw(
        &app,
        &format!("GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"),
    );
    assert!(status.starts_with("HTTP/1.1 414"), "{status}");
    let json: serde_json::Value = serde_json::from_str(&body).expect("JSON 414");
    assert_eq!(json["error"]["code"], "uri_too_long");
    let many: String = (0..150).map(|i| format!("x-h{i}: v\r\n")).collect();
    let (status, body) = raw(
        &app,
        &format!("GET /healthz HTTP/1.1\r\nHost: {host}\r\n{many}Connection: close\r\n\r\n"),
    );
    assert!(status.starts_with("HTTP/1.1 431"), "{status}");
    let json: serde_json::Value = serde_json::from_str(&body).expect("JSON 431");
    assert_eq!(json["error"]["code"], "headers_too_large");
    let big = format!("x-big: {}\r\n", "b".repeat(70_000));
    let (status, _) = raw(
        &app,
        &format!("GET /healthz HTTP/1.1\r\nHost: {host}\r\n{big}Connection: close\r\n\r\n"),
    );
    assert!(status.starts_with("HTTP/1.1 431"), "{status}");
}
