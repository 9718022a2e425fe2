//! The raw requests of the `binary` tests: bytes both ways, headers as sent, the JSON
//! answer's numbers read by a correctly rounded parser.

use crate::support::*;
use clearance_api::binary::MSGPACK;
use clearance_api::query::QueryAnswer;
use flate2::write::GzEncoder;
use flate2::Compression;
use serde_json::{json, Value};
use std::io::Write;
use std::time::Duration;

/// Status, headers (lower-case names) and raw body bytes.
pub(super) struct Raw {
    pub(super) status: u16,
    pub(super) headers: Vec<(String, String)>,
    pub(super) body: Vec<u8>,
}

impl Raw {
    pub(super) fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }

    pub(super) fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }

    #[track_caller]
    pub(super) fn expect(&self, status: u16, content_type: &str) -> &Self {
        assert_eq!(self.status, status, "body: {}", self.text());
        let ct = self.header("content-type").unwrap_or("");
        assert!(ct.starts_with(content_type), "content-type {ct:?}");
        self
    }

    /// The JSON error's code, after checking status and content type.
    #[track_caller]
    pub(super) fn error(&self, status: u16) -> String {
        self.expect(status, "application/json");
        let v: Value = serde_json::from_slice(&self.body).expect("a JSON error body");
        v["error"]["code"].as_str().expect("a code").to_string()
    }
}

/// One request with raw bytes both ways (nothing decoded behind the test's back).
pub(super) fn send(app: &TestApp, path: &str, headers: &[(&str, &str)], body: &[u8]) -> Raw {
    let agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(120)))
        .build()
        .new_agent();
    let mut builder = ureq::http::Request::builder()
        .method("POST")
        .uri(format!("{}{path}", app.base_url()));
    for (k, v) in headers {
        builder = builder.header(*k, *v);
    }
    let mut response = agent
        .run(builder.body(body.to_vec()).expect("request"))
        .unwrap_or_else(|e| panic!("POST {path}: {e}\n{}", app.stderr_tail()));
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

pub(super) const MP: (&str, &str) = ("content-type", MSGPACK);
pub(super) const ACCEPT_MP: (&str, &str) = ("accept", MSGPACK);
pub(super) const JSON_CT: (&str, &str) = ("content-type", "application/json");

/// `n` configurations of `dof` angles that are short decimals (multiples of 1/16), so that
/// their JSON text parses to the same f64 as their msgpack bits on any parser.
pub(super) fn grid(n: usize, dof: usize) -> Vec<Vec<f64>> {
    (0..n)
        .map(|i| {
            (0..dof)
                .map(|j| (((i * 7 + j * 13) % 97) as f64 - 48.0) / 16.0)
                .collect()
        })
        .collect()
}

/// The f64s of `key` in a JSON answer's text, parsed by Rust's correctly rounded
/// `str::parse` (serde_json's default float parser may be one ulp off).
pub(super) fn json_numbers(text: &str, key: &str) -> Vec<f64> {
    let start = text
        .find(&format!("\"{key}\":"))
        .unwrap_or_else(|| panic!("no {key} in {text}"))
        + key.len()
        + 3;
    let mut depth = 0;
    let mut end = start;
    for (i, c) in text[start..].char_indices() {
        match c {
            '[' => depth += 1,
            ']' => depth -= 1,
            _ => {}
        }
        if depth == 0 {
            end = start + i;
            break;
        }
    }
    text[start..end]
        .split([',', '[', ']'])
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<f64>().unwrap_or_else(|e| panic!("{s}: {e}")))
        .collect()
}

pub(super) fn bits(values: impl IntoIterator<Item = f64>) -> Vec<u64> {
    values.into_iter().map(f64::to_bits).collect()
}

/// Asserts that a JSON answer's text and a msgpack answer hold the same bits.
#[track_caller]
pub(super) fn assert_same_bits(json_text: &str, msgpack: &QueryAnswer, what: &str) {
    let json: Value = serde_json::from_str(json_text).expect("JSON answer");
    assert_eq!(
        json["model_version"],
        json!(msgpack.model_version),
        "{what}"
    );
    let sources: Vec<Value> = msgpack.source.iter().map(|s| json!(s.as_str())).collect();
    assert_eq!(json["source"], json!(sources), "{what}");
    let columns: [(&str, Vec<f64>); 3] = [
        ("distance", msgpack.distance.clone()),
        ("std", msgpack.std.clone()),
        ("lower_bound", msgpack.lower_bound.clone()),
    ];
    for (key, values) in columns {
        assert_eq!(
            bits(json_numbers(json_text, key)),
            bits(values),
            "{what}: {key}"
        );
    }
    for (key, rows) in [
        ("gradient", &msgpack.gradient),
        ("lower_bound_gradient", &msgpack.lower_bound_gradient),
    ] {
        let rows = rows.as_ref().unwrap_or_else(|| panic!("{what}: no {key}"));
        let flat = rows.iter().flatten().copied();
        assert_eq!(
            bits(json_numbers(json_text, key)),
            bits(flat),
            "{what}: {key}"
        );
    }
}

pub(super) fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut encoder = GzEncoder::new(Vec::new(), Compression::default());
    encoder.write_all(bytes).expect("gzip");
    encoder.finish().expect("gzip")
}
