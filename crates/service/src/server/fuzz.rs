//! Fuzzing the request decoders and the spec validation, where hostile input enters first:
//! arbitrary JSON values,
//! and valid requests with one part replaced by an arbitrary value (also sent as msgpack),
//! arbitrary bytes and valid msgpack tensors with flipped bytes, go through the real
//! router (`oneshot` over a store in a temporary directory). No input may panic or answer a
//! 5xx other than 504 (a request cut by its timeout: the bound on work doing its job); every
//! refusal is a JSON error with a 4xx status.
//!
//! The seed corpus `fuzz_corpus.jsonl` (one `{"target", "body"}` per line: the attack suite's
//! inputs and past findings) runs first, every time; then proptest draws `FUZZ_CASES` cases per
//! target (default 64; `.ci/run` raises it), saving any failure it finds in
//! `proptest-regressions/server/fuzz.txt`, which proptest replays first on later runs.

use super::*;
use crate::sensor::OracleAllowlist;
use axum::body::Body;
use axum::http::{header, Request};
use proptest::prelude::*;
use serde_json::{json, Value};
use std::sync::OnceLock;
use tower::ServiceExt;

/// The names the request types and the spec use, so that generated objects reach deep.
const KEYS: &[&str] = &[
    "robot",
    "links",
    "length",
    "width",
    "joint_limits",
    "obstacles",
    "polygon",
    "oracle",
    "kind",
    "simulated",
    "http",
    "noise_std",
    "seed",
    "latency_ms",
    "url",
    "timeout_ms",
    "model",
    "gp",
    "field",
    "kernel",
    "fk",
    "fk_stacked",
    "gaussian",
    "hyperparameters",
    "gamma",
    "amplitude",
    "mean",
    "max_samples",
    "resolution",
    "smoothing",
    "training",
    "samples",
    "configurations",
    "distances",
    "mode",
    "model",
    "hybrid",
    "exact",
    "confidence",
    "threshold",
    "oracle_samples",
    "gradient",
    "refit",
    "x",
];

fn number() -> impl Strategy<Value = Value> {
    prop_oneof![
        any::<i64>().prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
        any::<f64>()
            .prop_filter("JSON numbers are finite", |x| x.is_finite())
            .prop_map(|x| json!(x)),
        prop::sample::select(vec![
            0.0, -0.0, 1e308, -1e308, 1e-308, 5e-324, 0.5, 0.95, 1.0, 2.0, 3.0, 1e9, -1.0, 3.2,
            20_000.0, 20_001.0, 1e-12,
        ])
        .prop_map(|x| json!(x)),
    ]
}

fn leaf() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        number(),
        number(),
        prop::sample::select(KEYS).prop_map(|k| json!(k)),
        "\\PC{0,12}".prop_map(Value::String),
    ]
}

fn key() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => prop::sample::select(KEYS).prop_map(str::to_string),
        1 => "[a-z_]{0,8}",
    ]
}

/// Any JSON value, at most 4 levels deep.
fn json_value() -> impl Strategy<Value = Value> {
    leaf().prop_recursive(4, 48, 6, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..6).prop_map(Value::Array),
            prop::collection::vec((key(), inner), 0..6)
                .prop_map(|kv| Value::Object(kv.into_iter().collect())),
        ]
    })
}

fn valid_spec() -> Value {
    json!({
        "robot": {"links": [{"length": 1.0, "width": 0.2}, {"length": 1.0, "width": 0.2}]},
        "obstacles": [{"polygon": [[2.5, -0.5], [3.5, -0.5], [3.5, 0.5], [2.5, 0.5]]}],
        "oracle": {"kind": "simulated", "noise_std": 0.02, "seed": 1},
        "model": {"kernel": "fk",
                  "hyperparameters": {"gamma": 1.0, "amplitude": 1.0, "noise_std": 0.05, "mean": 0.0},
                  "max_samples": 50},
        "training": {"samples": 5, "seed": 7}
    })
}

fn valid_query() -> Value {
    json!({"configurations": [[0.1, 0.2], [1.0, -1.0]], "mode": "hybrid",
           "confidence": 0.95, "threshold": 0.1, "oracle_samples": 2, "gradient": true})
}

fn valid_samples() -> Value {
    json!({"configurations": [[0.1, 0.2]], "distances": [1.0], "refit": false})
}

/// Every JSON pointer into `value` (its root included).
fn pointers(value: &Value, at: String, out: &mut Vec<String>) {
    match value {
        Value::Array(items) => {
            for (i, v) in items.iter().enumerate() {
                pointers(v, format!("{at}/{i}"), out);
            }
        }
        Value::Object(map) => {
            for (k, v) in map {
                pointers(v, format!("{at}/{k}"), out);
            }
        }
        _ => {}
    }
    out.push(at);
}

/// `base` with one part (chosen by `at`) replaced by `part`.
fn mutated(base: Value, at: prop::sample::Index, part: Value) -> Value {
    let mut all = vec![];
    pointers(&base, String::new(), &mut all);
    let mut value = base;
    let pointer = at.get(&all).clone();
    if pointer.is_empty() {
        return part;
    }
    if let Some(slot) = value.pointer_mut(&pointer) {
        *slot = part;
    }
    value
}

/// A body for a target: arbitrary JSON, or the target's valid body with one part replaced.
fn body(valid: fn() -> Value) -> impl Strategy<Value = Value> {
    prop_oneof![
        json_value(),
        (any::<prop::sample::Index>(), json_value()).prop_map(move |(at, part)| mutated(
            valid(),
            at,
            part
        )),
    ]
}

struct Fixture {
    runtime: tokio::runtime::Runtime,
    app: Router,
    _dir: tempfile::TempDir,
}

/// One server for every case: an environment `e` (a GP with fixed hyperparameters) to query
/// and upload to; tight cost limits and a short timeout so no case can run long.
fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let dir = tempfile::tempdir().expect("temporary directory");
        let args = ServeArgs {
            listen: "127.0.0.1:0".parse().expect("address"),
            data_dir: dir.path().to_path_buf(),
            store: None,
            store_file: None,
            reconcile_interval_ms: 5_000,
            api_token: None,
            api_token_file: None,
            oracle_allow: OracleAllowlist::default(),
            allow_unauthenticated: false,
            max_batch: 64,
            pinned_versions: 2,
            body_limit: 64 * 1024,
            max_request_memory_mb: 16,
            max_distance_evaluations: 100_000,
            max_store_mb: None,
            max_trainings: 2,
            max_body_memory_mb: 256,
            request_timeout_ms: 2_000,
            body_timeout_ms: 2_000,
            concurrency_limit: 32,
            queue_wait_ms: 1_000,
            drain_delay_ms: 0,
            drain_timeout_ms: 1_000,
            header_timeout_ms: 1_000,
            write_timeout_ms: 1_000,
            max_connections: 16,
            log_format: LogFormat::Text,
        };
        let state = AppState::open(&args).expect("state");
        state.rebuild().expect("rebuild");
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .expect("runtime");
        let app = super::app(state);
        let fixture = Fixture {
            runtime,
            app,
            _dir: dir,
        };
        let (status, body) = fixture.send("PUT", "/v1/environments/e", &valid_spec());
        assert_eq!(status, 201, "{body}");
        fixture
    })
}

impl Fixture {
    fn send(&self, method: &str, uri: &str, body: &Value) -> (u16, Value) {
        self.send_bytes(
            method,
            uri,
            "application/json",
            body.to_string().into_bytes(),
        )
    }

    fn send_bytes(
        &self,
        method: &str,
        uri: &str,
        content_type: &str,
        body: Vec<u8>,
    ) -> (u16, Value) {
        self.runtime.block_on(async {
            let request = Request::builder()
                .method(method)
                .uri(uri)
                .header(header::CONTENT_TYPE, content_type)
                .header(header::ACCEPT, "application/msgpack")
                .body(Body::from(body))
                .expect("request");
            let response = self.app.clone().oneshot(request).await.expect("infallible");
            let status = response.status().as_u16();
            let bytes = axum::body::to_bytes(response.into_body(), usize::MAX)
                .await
                .expect("body");
            let body = serde_json::from_slice(&bytes).unwrap_or(Value::Null);
            (status, body)
        })
    }
}

/// The route of a target.
fn route(target: &str) -> (&'static str, &'static str) {
    match target {
        "spec" => ("PUT", "/v1/environments/fuzzed"),
        "query" => ("POST", "/v1/environments/e/query"),
        "samples" => ("POST", "/v1/environments/e/samples"),
        other => panic!("unknown fuzz target {other:?}"),
    }
}

/// Sends `body` to `target`'s route: an error is a JSON error with a 4xx status (or 504).
fn check(target: &str, body: &Value) -> std::result::Result<(), String> {
    let (method, uri) = route(target);
    let (status, answer) = fixture().send(method, uri, body);
    verdict(target, status, &answer, &body.to_string())
}

/// [`check`] for a msgpack body.
fn check_msgpack(target: &str, body: Vec<u8>) -> std::result::Result<(), String> {
    let (method, uri) = route(target);
    let shown = format!("msgpack {body:02x?}");
    let (status, answer) = fixture().send_bytes(method, uri, "application/msgpack", body);
    verdict(target, status, &answer, &shown)
}

fn verdict(
    target: &str,
    status: u16,
    answer: &Value,
    body: &str,
) -> std::result::Result<(), String> {
    if status >= 500 && status != 504 {
        return Err(format!("{target}: {status} for {body}: {answer}"));
    }
    if status >= 400 {
        let code = answer["error"]["code"].as_str().unwrap_or("");
        if code.is_empty() || answer["error"]["message"].as_str().is_none() {
            return Err(format!(
                "{target}: {status} without a JSON error for {body}"
            ));
        }
    }
    Ok(())
}

#[test]
fn the_seed_corpus_is_refused_with_4xx() {
    let corpus = include_str!("fuzz_corpus.jsonl");
    let mut cases = 0;
    for line in corpus.lines().filter(|l| !l.trim().is_empty()) {
        let case: Value = serde_json::from_str(line).expect("corpus line is JSON");
        let target = case["target"].as_str().expect("target");
        check(target, &case["body"]).unwrap_or_else(|e| panic!("{e}"));
        cases += 1;
    }
    assert!(cases >= 10, "the corpus has {cases} cases");
}

fn cases() -> u32 {
    std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(cases()))]

    #[test]
    fn arbitrary_specs_never_answer_5xx(spec in body(valid_spec)) {
        check("spec", &spec).map_err(TestCaseError::fail)?;
    }

    #[test]
    fn arbitrary_queries_never_answer_5xx(query in body(valid_query)) {
        check("query", &query).map_err(TestCaseError::fail)?;
    }

    #[test]
    fn arbitrary_uploads_never_answer_5xx(samples in body(valid_samples)) {
        check("samples", &samples).map_err(TestCaseError::fail)?;
    }

    #[test]
    fn arbitrary_msgpack_never_answers_5xx(
        query in body(valid_query),
        samples in body(valid_samples),
        bytes in prop::collection::vec(any::<u8>(), 0..200),
    ) {
        let msgpack = |v: &Value| rmp_serde::to_vec_named(v).expect("msgpack");
        check_msgpack("query", msgpack(&query)).map_err(TestCaseError::fail)?;
        check_msgpack("samples", msgpack(&samples)).map_err(TestCaseError::fail)?;
        check_msgpack("query", bytes.clone()).map_err(TestCaseError::fail)?;
        check_msgpack("samples", bytes).map_err(TestCaseError::fail)?;
    }

    #[test]
    fn msgpack_tensors_with_flipped_bytes_never_answer_5xx(
        flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..4),
        samples in any::<bool>(),
    ) {
        use clearance_api::binary::Binary;
        let q = vec![vec![0.1, -0.2]; 3];
        let (target, mut bytes) = if samples {
            let s = clearance_api::query::SamplesRequest {
                configurations: q,
                distances: vec![1.0, 0.5, 0.25],
                refit: false,
            };
            ("samples", s.to_msgpack().expect("msgpack"))
        } else {
            let r = clearance_api::query::QueryRequest::new(q).gradient(true);
            ("query", r.to_msgpack().expect("msgpack"))
        };
        for (at, byte) in flips {
            let i = at.index(bytes.len());
            bytes[i] = byte;
        }
        check_msgpack(target, bytes).map_err(TestCaseError::fail)?;
    }
}
