//! Budgets across requests: the memory every request body holds together
//! (`--max-body-memory-mb`: a flood of gzip bombs is refused with 503, ordinary queries still
//! answered), parsing that cannot amplify a body many times over (rows counted as they are
//! read, specs' values counted), and `/suggest` admitted by its cost and stopped with its
//! request.

use crate::support::*;
use flate2::write::GzEncoder;
use flate2::Compression;
use serde_json::{json, Value};
use std::io::Write;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut encoder = GzEncoder::new(Vec::new(), Compression::best());
    encoder.write_all(bytes).expect("gzip");
    encoder.finish().expect("gzip")
}

/// The server's peak resident memory so far (`VmHWM`), in MiB.
fn peak_rss_mib(app: &TestApp) -> u64 {
    let pid = app.pid().expect("server running");
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("/proc status");
    let kib: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmHWM");
    kib / 1024
}

/// A query whose decoded body is about `mib` MiB (an unknown field padded with zeros: read
/// whole, then refused with 422), gzip-compressed to a few KiB.
fn bomb(mib: usize) -> Vec<u8> {
    let mut body = br#"{"configurations": [[0, 0]], "pad": ""#.to_vec();
    body.extend(std::iter::repeat_n(b'0', (mib << 20) - 64));
    body.extend(br#""}"#);
    gzip(&body)
}

/// `POST` of raw bytes on a fresh connection; the status and the error code (if any).
fn post(app: &TestApp, path: &str, headers: &[(&str, &str)], body: &[u8]) -> (u16, String) {
    let agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(60)))
        .build()
        .new_agent();
    let mut request = ureq::http::Request::builder()
        .method("POST")
        .uri(format!("{}{path}", app.base_url()));
    for (k, v) in headers {
        request = request.header(*k, *v);
    }
    match agent.run(request.body(body.to_vec()).expect("request")) {
        Ok(mut r) => {
            let status = r.status().as_u16();
            let text = r.body_mut().read_to_string().unwrap_or_default();
            let code = serde_json::from_str::<Value>(&text)
                .ok()
                .and_then(|v| v["error"]["code"].as_str().map(str::to_string))
                .unwrap_or_default();
            (status, code)
        }
        // a refusal that closes the connection while the body is still being sent
        Err(_) => (0, "connection closed".into()),
    }
}

const GZIP_JSON: [(&str, &str); 2] = [
    ("content-type", "application/json"),
    ("content-encoding", "gzip"),
];

#[test]
fn a_flood_of_gzip_bombs_stays_within_the_body_budget_and_queries_go_on() {
    let app = AppOptions::default()
        .arg("--max-body-memory-mb", 48)
        .start();
    app.create_env("e", &quick_spec(2, 10));
    let before = peak_rss_mib(&app);
    let body = Arc::new(bomb(15));
    let stop = Arc::new(AtomicBool::new(false));
    let refused = Arc::new(AtomicUsize::new(0));
    let read_whole = Arc::new(AtomicUsize::new(0));
    let flood: Vec<_> = (0..24)
        .map(|_| {
            let (app_url, body, stop) = (app.base_url(), body.clone(), stop.clone());
            let (refused, read_whole) = (refused.clone(), read_whole.clone());
            std::thread::spawn(move || {
                let agent = ureq::Agent::config_builder()
                    .http_status_as_error(false)
                    .build()
                    .new_agent();
                while !stop.load(Ordering::Relaxed) {
                    let request = ureq::http::Request::builder()
                        .method("POST")
                        .uri(format!("{app_url}/v1/environments/e/query"))
                        .header("content-type", "application/json")
                        .header("content-encoding", "gzip")
                        .body(body.to_vec())
                        .expect("request");
                    match agent.run(request).map(|r| r.status().as_u16()) {
                        Ok(503) => refused.fetch_add(1, Ordering::Relaxed),
                        Ok(422) => read_whole.fetch_add(1, Ordering::Relaxed),
                        _ => refused.fetch_add(1, Ordering::Relaxed),
                    };
                }
            })
        })
        .collect();
    // ordinary queries are answered while the flood goes on
    let started = Instant::now();
    let mut answered = 0;
    while started.elapsed() < Duration::from_secs(3) {
        let r = app.query("e", &json!({"configurations": [[0.1, 0.2]]}));
        if r.status == 200 {
            answered += 1;
        }
    }
    stop.store(true, Ordering::Relaxed);
    for t in flood {
        t.join().expect("flood thread");
    }
    let peak = peak_rss_mib(&app);
    assert!(refused.load(Ordering::Relaxed) > 0, "no bomb was refused");
    assert!(
        read_whole.load(Ordering::Relaxed) > 0,
        "no bomb fitted the budget"
    );
    assert!(
        answered >= 10,
        "{answered} queries answered during the flood"
    );
    // 24 bodies of 15 MiB at once would be 360 MiB; the budget holds 48
    assert!(
        peak < before + 160,
        "peak RSS {peak} MiB (before the flood {before} MiB)"
    );
    let (status, code) = post(&app, "/v1/environments/e/query", &GZIP_JSON, &body);
    assert_eq!(
        (status, code.as_str()),
        (422, "invalid_body"),
        "alone, a bomb fits"
    );
}

/// A path, its headers, a body, and the status and code it must get.
type Case<'a> = (&'a str, &'a [(&'a str, &'a str)], &'a [u8], u16, &'a str);

#[test]
fn parsing_cannot_amplify_a_body() {
    let app = TestApp::start();
    app.create_env("e", &quick_spec(1, 10));
    let before = peak_rss_mib(&app);
    // 2^22 configurations of one zero: 16 MiB of JSON, 16 KiB of gzip
    let mut rows = br#"{"configurations": ["#.to_vec();
    for i in 0..(1 << 22) - 8 {
        rows.extend_from_slice(if i == 0 { b"[0]" } else { b",[0]" });
    }
    rows.extend_from_slice(b"]}");
    let rows = gzip(&rows);
    // a msgpack tensor of 2,097,144 rows of one value: 16 MiB of data
    let n = 2_097_144usize;
    let mut tensor = vec![0x81, 0xae];
    tensor.extend(b"configurations");
    tensor.extend([0x82, 0xa5]);
    tensor.extend(b"shape");
    tensor.extend([0x92, 0xce]);
    tensor.extend((n as u32).to_be_bytes());
    tensor.extend([0x01, 0xa4]);
    tensor.extend(b"data");
    tensor.push(0xc6);
    tensor.extend(((n * 8) as u32).to_be_bytes());
    tensor.extend(std::iter::repeat_n(0u8, n * 8));
    // a spec of 4 million zeros (8 MiB)
    let mut spec = br#"{"robot": ["#.to_vec();
    for i in 0..(4 << 20) {
        spec.extend_from_slice(if i == 0 { b"0" } else { b",0" });
    }
    spec.extend_from_slice(b"]}");
    let spec = gzip(&spec);
    let query = "/v1/environments/e/query";
    let msgpack = [("content-type", "application/msgpack")];
    let put = [
        ("content-type", "application/json"),
        ("content-encoding", "gzip"),
    ];
    // each sent by four clients at once
    let cases: [Case<'_>; 3] = [
        (query, &GZIP_JSON, &rows, 413, "batch_too_large"),
        (query, &msgpack, &tensor, 413, "batch_too_large"),
        ("/v1/environments/f", &put, &spec, 413, "too_costly"),
    ];
    for (path, headers, body, status, code) in cases {
        let method = if path.ends_with("/f") { "PUT" } else { "POST" };
        std::thread::scope(|s| {
            let answers: Vec<_> = (0..4)
                .map(|_| {
                    s.spawn(|| {
                        let mut call = app.call(method, path);
                        for (k, v) in headers.iter().filter(|(k, _)| *k != "content-type") {
                            call = call.header(k, v);
                        }
                        let ct = headers.iter().find(|(k, _)| *k == "content-type");
                        call.raw(ct.map(|(_, v)| *v), body).send()
                    })
                })
                .collect();
            for a in answers {
                let r = a.join().expect("client");
                assert_eq!(r.expect_error(&[status]), code, "{path}: {}", r.body);
            }
        });
    }
    let peak = peak_rss_mib(&app);
    // each body is at most 16 MiB decoded; parsed, the rows alone were 8 times that
    assert!(
        peak < before + 200,
        "peak RSS {peak} MiB (before {before} MiB)"
    );
}

#[test]
fn suggest_is_admitted_by_its_cost_and_stops_with_its_request() {
    let app = AppOptions::default()
        .arg("--request-timeout-ms", 300)
        .start();
    // trained in the background: the short timeout bounds requests, not trainings
    app.call("PUT", "/v1/environments/big")
        .header("Prefer", "respond-async")
        .json(&quick_spec(3, 2_000))
        .send()
        .expect(202);
    let deadline = Instant::now() + Duration::from_secs(60);
    while app.get_env("big").json()["status"] != "ready" {
        assert!(Instant::now() < deadline, "never trained");
        std::thread::sleep(Duration::from_millis(50));
    }
    let suggest = |body: &Value| {
        app.call("POST", "/v1/environments/big/suggest")
            .json(body)
            .send()
    };
    // ranking 100,000 candidates is ten times the largest query: refused before any work
    let costly = suggest(&json!({"count": 10_000}));
    let message = costly.expect_error_message(&[413]);
    assert!(message.contains("at most 1000"), "{message}");
    // ranking 10,000 by their lower bounds on 2,000 samples takes seconds: 504 at 300 ms,
    // and the computation stops with it
    let timed_out = suggest(&json!({"count": 1_000, "near": 0.2}));
    assert_eq!(timed_out.expect_error(&[504]), "request_timeout");
    std::thread::sleep(Duration::from_millis(300));
    let cpu = app.cpu_time();
    std::thread::sleep(Duration::from_secs(2));
    let spent = app.cpu_time() - cpu;
    assert!(
        spent < Duration::from_millis(700),
        "{spent:?} of CPU in the 2 s after the 504"
    );
    app.get("/healthz").expect(200);
}
