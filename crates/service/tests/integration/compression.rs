//! gzip both ways: answers by `Accept-Encoding`, request bodies by `Content-Encoding`, with
//! `--body-limit` counting the decoded bytes (a zip bomb is 413, not memory) and the
//! compressed ones; unknown encodings and corrupt gzip get JSON errors.

use crate::support::*;
use flate2::read::GzDecoder;
use flate2::write::GzEncoder;
use flate2::Compression;
use serde_json::{json, Value};
use std::io::{Read, Write};
use std::time::Duration;

/// Status, headers (lower-case names) and raw body bytes.
struct Raw {
    status: u16,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
}

impl Raw {
    /// The header's values, joined by `, ` as HTTP reads repeated fields (`Vary` comes
    /// twice: `accept` from a batch route, `accept-encoding` from the compression).
    fn header(&self, name: &str) -> Option<String> {
        let values: Vec<&str> = self
            .headers
            .iter()
            .filter(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
            .collect();
        (!values.is_empty()).then(|| values.join(", "))
    }

    fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "status {} body is not JSON ({e}): {:?}",
                self.status,
                String::from_utf8_lossy(&self.body)
            )
        })
    }

    fn error_code(&self) -> String {
        self.json()["error"]["code"]
            .as_str()
            .unwrap_or_else(|| panic!("no error code in {}", self.json()))
            .to_string()
    }
}

/// One request with raw bytes both ways (ureq without its gzip feature: nothing is decoded
/// or announced behind the test's back).
fn send(app: &TestApp, method: &str, path: &str, headers: &[(&str, &str)], body: &[u8]) -> Raw {
    let agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(120)))
        .build()
        .new_agent();
    let mut builder = ureq::http::Request::builder()
        .method(method)
        .uri(format!("{}{path}", app.base_url()));
    for (k, v) in headers {
        builder = builder.header(*k, *v);
    }
    let mut response = agent
        .run(builder.body(body.to_vec()).expect("request"))
        .unwrap_or_else(|e| panic!("{method} {path}: {e}\n{}", app.stderr_tail()));
    let headers = response
        .headers()
        .iter()
        .map(|(k, v)| (k.as_str().to_string(), v.to_str().unwrap_or("").to_string()))
        .collect();
    let body = response
        .body_mut()
        .with_config()
        .limit(256 * 1024 * 1024)
        .read_to_vec()
        .expect("body");
    Raw {
        status: response.status().as_u16(),
        headers,
        body,
    }
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut encoder = GzEncoder::new(Vec::new(), Compression::default());
    encoder.write_all(bytes).expect("gzip");
    encoder.finish().expect("gzip")
}

fn gunzip(bytes: &[u8]) -> Vec<u8> {
    let mut out = vec![];
    GzDecoder::new(bytes)
        .read_to_end(&mut out)
        .expect("a gzip body");
    out
}

const JSON: (&str, &str) = ("content-type", "application/json");

fn query_body(n: usize) -> Vec<u8> {
    json!({"configurations": configurations(3, n, 5), "gradient": true})
        .to_string()
        .into_bytes()
}

#[test]
fn answers_are_gzip_when_asked_and_decode_to_the_same_json() {
    let app = TestApp::start();
    app.put_env("g", &quick_spec(3, 20));
    let body = query_body(500);
    let path = "/v1/environments/g/query";
    let plain = send(&app, "POST", path, &[JSON], &body);
    assert_eq!(plain.status, 200);
    assert_eq!(plain.header("content-encoding"), None);
    let zipped = send(
        &app,
        "POST",
        path,
        &[JSON, ("accept-encoding", "gzip")],
        &body,
    );
    assert_eq!(zipped.status, 200);
    assert_eq!(zipped.header("content-encoding").as_deref(), Some("gzip"));
    assert!(
        zipped
            .header("vary")
            .is_some_and(|v| v.to_ascii_lowercase().contains("accept-encoding")),
        "no Vary: Accept-Encoding in {:?}",
        zipped.headers
    );
    assert!(
        zipped.body.len() * 2 < plain.body.len(),
        "gzip did not shrink the answer"
    );
    assert_eq!(
        gunzip(&zipped.body),
        plain.body,
        "the gzip answer decodes to other bytes"
    );
    // a client that does not take gzip gets none
    let identity = send(
        &app,
        "POST",
        path,
        &[JSON, ("accept-encoding", "identity")],
        &body,
    );
    assert_eq!(identity.header("content-encoding"), None);
    assert_eq!(identity.body, plain.body);
    // errors too are JSON under the encoding
    let missing = send(
        &app,
        "GET",
        "/v1/environments/nothing-here",
        &[("accept-encoding", "gzip")],
        b"",
    );
    assert_eq!(missing.status, 404);
    let text = if missing.header("content-encoding").as_deref() == Some("gzip") {
        gunzip(&missing.body)
    } else {
        missing.body.clone()
    };
    let error: Value = serde_json::from_slice(&text).expect("a JSON error");
    assert_eq!(error["error"]["code"], "environment_not_found");
}

#[test]
fn gzip_request_bodies_are_decoded() {
    let app = TestApp::start();
    let spec = quick_spec(3, 20).to_string();
    let created = send(
        &app,
        "PUT",
        "/v1/environments/z",
        &[JSON, ("content-encoding", "gzip")],
        &gzip(spec.as_bytes()),
    );
    assert_eq!(
        created.status,
        201,
        "{}",
        String::from_utf8_lossy(&created.body)
    );
    let body = query_body(200);
    let path = "/v1/environments/z/query";
    let plain = send(&app, "POST", path, &[JSON], &body);
    let zipped = send(
        &app,
        "POST",
        path,
        &[JSON, ("content-encoding", "gzip")],
        &gzip(&body),
    );
    assert_eq!(
        zipped.status,
        200,
        "{}",
        String::from_utf8_lossy(&zipped.body)
    );
    assert_eq!(zipped.body, plain.body);
    // `identity` and `x-gzip` are the same things
    let identity = send(
        &app,
        "POST",
        path,
        &[JSON, ("content-encoding", "identity")],
        &body,
    );
    assert_eq!(identity.body, plain.body);
    let x = send(
        &app,
        "POST",
        path,
        &[JSON, ("content-encoding", "x-gzip")],
        &gzip(&body),
    );
    assert_eq!(x.body, plain.body);
    // an upload
    let samples = json!({"configurations": [[0.1, 0.2, 0.3]], "distances": [1.5]}).to_string();
    let up = send(
        &app,
        "POST",
        "/v1/environments/z/samples",
        &[JSON, ("content-encoding", "gzip")],
        &gzip(samples.as_bytes()),
    );
    assert_eq!(up.status, 200, "{}", String::from_utf8_lossy(&up.body));
    assert_eq!(up.json()["samples"], 21);
}

#[test]
fn a_zip_bomb_is_413_and_the_server_stays_up() {
    let limit = 1_000_000;
    let app = AppOptions::default().arg("--body-limit", limit).start();
    app.put_env("b", &quick_spec(3, 5));
    // 64 MiB of zeros inside a valid JSON string: about 64 KiB compressed
    let mut bomb = br#"{"configurations": [[0, 0, 0]], "pad": ""#.to_vec();
    bomb.extend(std::iter::repeat_n(b'0', 64 << 20));
    bomb.extend(br#""}"#);
    let compressed = gzip(&bomb);
    assert!(compressed.len() < limit / 4, "{} bytes", compressed.len());
    let path = "/v1/environments/b/query";
    let reply = send(
        &app,
        "POST",
        path,
        &[JSON, ("content-encoding", "gzip")],
        &compressed,
    );
    assert_eq!(
        reply.status,
        413,
        "{}",
        String::from_utf8_lossy(&reply.body)
    );
    assert_eq!(reply.error_code(), "body_too_large");
    // just under the limit decoded: accepted as far as the JSON goes (422 for "pad")
    let mut fits = br#"{"configurations": [[0, 0, 0]], "pad": ""#.to_vec();
    fits.extend(std::iter::repeat_n(b'0', limit - 100));
    fits.extend(br#""}"#);
    let reply = send(
        &app,
        "POST",
        path,
        &[JSON, ("content-encoding", "gzip")],
        &gzip(&fits),
    );
    assert_eq!(
        reply.status,
        422,
        "{}",
        String::from_utf8_lossy(&reply.body)
    );
    assert_eq!(reply.error_code(), "invalid_body");
    // compressed bytes over the limit (incompressible data): 413 as well
    let noise: Vec<u8> = (0..2 * limit as u64)
        .map(|i| (i.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 56) as u8)
        .collect();
    let reply = send(
        &app,
        "POST",
        path,
        &[JSON, ("content-encoding", "gzip")],
        &gzip(&noise),
    );
    assert_eq!(reply.status, 413);
    assert_eq!(reply.error_code(), "body_too_large");
    app.get("/healthz").expect(200);
    let ok = send(&app, "POST", path, &[JSON], &query_body(3));
    assert_eq!(ok.status, 200);
}

#[test]
fn unknown_encodings_and_corrupt_gzip_are_json_errors() {
    let app = TestApp::start();
    app.put_env("e", &quick_spec(3, 5));
    let path = "/v1/environments/e/query";
    let body = query_body(2);
    for encoding in ["br", "zstd", "gzip, gzip", "compress"] {
        let reply = send(
            &app,
            "POST",
            path,
            &[JSON, ("content-encoding", encoding)],
            &body,
        );
        assert_eq!(reply.status, 415, "{encoding}");
        assert_eq!(reply.error_code(), "unsupported_encoding", "{encoding}");
    }
    // gzip declared, something else sent; and a truncated stream
    for bad in [body.clone(), gzip(&body)[..20].to_vec()] {
        let reply = send(
            &app,
            "POST",
            path,
            &[JSON, ("content-encoding", "gzip")],
            &bad,
        );
        assert_eq!(
            reply.status,
            400,
            "{}",
            String::from_utf8_lossy(&reply.body)
        );
        assert_eq!(reply.error_code(), "invalid_encoding");
    }
    // nothing was stored, the server answers
    let ok = send(&app, "POST", path, &[JSON], &body);
    assert_eq!(ok.status, 200);
}

#[test]
fn every_gzip_member_is_decoded_and_garbage_after_one_is_refused() {
    let app = TestApp::start();
    app.put_env("m", &quick_spec(3, 5));
    let path = "/v1/environments/m/query";
    let body = query_body(2);
    let plain = send(&app, "POST", path, &[JSON], &body);
    assert_eq!(plain.status, 200);
    // RFC 1952: a gzip stream may hold several members, one after the other
    let (head, tail) = body.split_at(body.len() / 2);
    let mut members = gzip(head);
    members.extend(gzip(tail));
    let reply = send(
        &app,
        "POST",
        path,
        &[JSON, ("content-encoding", "gzip")],
        &members,
    );
    assert_eq!(
        reply.status,
        200,
        "{}",
        String::from_utf8_lossy(&reply.body)
    );
    assert_eq!(reply.json(), plain.json());
    // bytes after a member that are not another member
    for garbage in [&b"garbage"[..], &[0u8; 16], &[0x1f, 0x8b]] {
        let mut bad = gzip(&body);
        bad.extend_from_slice(garbage);
        let reply = send(
            &app,
            "POST",
            path,
            &[JSON, ("content-encoding", "gzip")],
            &bad,
        );
        assert_eq!(
            reply.status,
            400,
            "{garbage:?}: {}",
            String::from_utf8_lossy(&reply.body)
        );
        assert_eq!(reply.error_code(), "invalid_encoding");
    }
}
