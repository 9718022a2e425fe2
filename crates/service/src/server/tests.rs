//! The router driven with `oneshot`, stores in temporary directories.

use super::*;
use crate::sensor::OracleAllowlist;
use crate::store::Store;
use axum::body::Body;
use axum::http::{header, HeaderMap, Request, StatusCode};
use serde_json::{json, Value};
use tower::ServiceExt;

fn args(dir: &std::path::Path) -> ServeArgs {
    ServeArgs {
        listen: "127.0.0.1:0".parse().unwrap(),
        data_dir: dir.to_path_buf(),
        store: None,
        store_file: None,
        reconcile_interval_ms: 5_000,
        api_token: None,
        api_token_file: None,
        oracle_allow: OracleAllowlist::any(),
        allow_unauthenticated: false,
        max_batch: 100,
        pinned_versions: 4,
        body_limit: 64 * 1024,
        request_timeout_ms: 20_000,
        body_timeout_ms: 10_000,
        concurrency_limit: 16,
        queue_wait_ms: 1_000,
        drain_delay_ms: 0,
        drain_timeout_ms: 30_000,
        header_timeout_ms: 10_000,
        write_timeout_ms: 30_000,
        max_connections: 256,
        max_request_memory_mb: 1024,
        max_distance_evaluations: 20_000_000,
        max_store_mb: None,
        max_trainings: 2,
        max_body_memory_mb: 256,
        log_format: LogFormat::Text,
    }
}

fn ready_app(args: &ServeArgs) -> (Router, AppState) {
    let state = AppState::open(args).unwrap();
    state.rebuild().unwrap();
    (app(state.clone()), state)
}

fn spec(samples: usize) -> Value {
    json!({
        "robot": {"links": [{"length": 1.0, "width": 0.2}, {"length": 1.0, "width": 0.2}]},
        "obstacles": [{"polygon": [[2.5, -0.5], [3.5, -0.5], [3.5, 0.5], [2.5, 0.5]]}],
        "oracle": {"kind": "simulated", "noise_std": 0.02, "seed": 1},
        "model": {"kernel": "fk", "hyperparameters": null, "max_samples": 200},
        "training": {"samples": samples, "seed": 7}
    })
}

struct Answer {
    status: StatusCode,
    headers: HeaderMap,
    body: Value,
}

async fn send(app: &Router, request: Request<Body>) -> Answer {
    let response = app.clone().oneshot(request).await.unwrap();
    let status = response.status();
    let headers = response.headers().clone();
    let bytes = axum::body::to_bytes(response.into_body(), usize::MAX)
        .await
        .unwrap();
    let body = if bytes.is_empty() {
        Value::Null
    } else {
        serde_json::from_slice(&bytes)
            .unwrap_or(Value::String(String::from_utf8_lossy(&bytes).into_owned()))
    };
    Answer {
        status,
        headers,
        body,
    }
}

async fn call(app: &Router, method: &str, uri: &str, body: Option<Value>) -> Answer {
    let builder = Request::builder().method(method).uri(uri);
    let request = match body {
        Some(b) => builder
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(b.to_string())),
        None => builder.body(Body::empty()),
    };
    send(app, request.unwrap()).await
}

async fn raw(
    app: &Router,
    method: &str,
    uri: &str,
    content_type: Option<&str>,
    body: &str,
) -> Answer {
    let mut builder = Request::builder().method(method).uri(uri);
    if let Some(ct) = content_type {
        builder = builder.header(header::CONTENT_TYPE, ct);
    }
    send(app, builder.body(Body::from(body.to_string())).unwrap()).await
}

fn assert_error(answer: &Answer, status: StatusCode, code: &str) {
    assert_eq!(answer.status, status, "{}", answer.body);
    assert_eq!(answer.body["error"]["code"], code, "{}", answer.body);
    assert!(answer.body["error"]["message"]
        .as_str()
        .is_some_and(|m| !m.is_empty()));
    assert_eq!(
        answer.headers.get(header::CONTENT_TYPE).unwrap(),
        "application/json"
    );
}

fn grid(n: usize) -> Vec<Vec<f64>> {
    (0..n)
        .map(|i| vec![-3.0 + 6.0 * i as f64 / n as f64, 1.0 - 0.05 * i as f64])
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn environment_lifecycle() {
    let dir = tempfile::tempdir().unwrap();
    let (app, _) = ready_app(&args(dir.path()));
    let created = call(&app, "PUT", "/v1/environments/arm-1", Some(spec(30))).await;
    assert_eq!(created.status, StatusCode::CREATED, "{}", created.body);
    assert_eq!(created.headers[header::LOCATION], "/v1/environments/arm-1");
    let state = &created.body;
    assert_eq!(state["name"], "arm-1");
    assert_eq!(state["dof"], 2);
    assert_eq!(state["model_version"], 1);
    assert_eq!(state["samples"], 30);
    assert_eq!(state["kernel"], "fk");
    assert_eq!(state["oracle"], "simulated");
    assert_eq!(state["spec"], spec(30));
    for key in ["gamma", "amplitude", "noise_std", "mean"] {
        assert!(state["hyperparameters"][key].is_f64(), "{key}");
    }
    let got = call(&app, "GET", "/v1/environments/arm-1", None).await;
    assert_eq!(got.status, StatusCode::OK);
    assert_eq!(got.body, created.body);

    let replaced = call(&app, "PUT", "/v1/environments/arm-1", Some(spec(20))).await;
    assert_eq!(replaced.status, StatusCode::OK);
    assert_eq!(replaced.body["model_version"], 2);
    assert_eq!(replaced.body["created_at"], created.body["created_at"]);

    let query = json!({"configurations": grid(10), "mode": "hybrid", "gradient": true});
    let answer = call(&app, "POST", "/v1/environments/arm-1/query", Some(query)).await;
    assert_eq!(answer.status, StatusCode::OK, "{}", answer.body);
    assert_eq!(answer.body["model_version"], 2);
    for key in ["distance", "std", "lower_bound", "source", "gradient"] {
        assert_eq!(answer.body[key].as_array().unwrap().len(), 10, "{key}");
    }
    assert_eq!(answer.body["gradient"][0].as_array().unwrap().len(), 2);
    let plain = call(
        &app,
        "POST",
        "/v1/environments/arm-1/query",
        Some(json!({"configurations": [[0.1, 0.2]]})),
    )
    .await;
    assert_eq!(plain.body["source"], json!(["model"]));
    assert!(plain.body.get("gradient").is_none());

    let upload = json!({"configurations": [[0.1, 0.2], [0.3, 0.4]], "distances": [1.0, 1.1]});
    let appended = call(&app, "POST", "/v1/environments/arm-1/samples", Some(upload)).await;
    assert_eq!(appended.status, StatusCode::OK, "{}", appended.body);
    assert_eq!(appended.body["model_version"], 3);
    assert_eq!(appended.body["samples"], 22);

    call(&app, "PUT", "/v1/environments/other", Some(spec(0))).await;
    let list = call(&app, "GET", "/v1/environments", None).await;
    let names: Vec<&str> = list.body["environments"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["arm-1", "other"]);

    let deleted = call(&app, "DELETE", "/v1/environments/arm-1", None).await;
    assert_eq!(deleted.status, StatusCode::NO_CONTENT);
    assert_error(
        &call(&app, "GET", "/v1/environments/arm-1", None).await,
        StatusCode::NOT_FOUND,
        "environment_not_found",
    );
    assert_error(
        &call(&app, "DELETE", "/v1/environments/arm-1", None).await,
        StatusCode::NOT_FOUND,
        "environment_not_found",
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn client_mistakes_get_json_4xx_and_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (app, state) = ready_app(&args(dir.path()));
    let before = call(&app, "PUT", "/v1/environments/arm", Some(spec(20)))
        .await
        .body;
    let q = "/v1/environments/arm/query";
    let s = "/v1/environments/arm/samples";
    let e = "/v1/environments/arm";
    let long_name = format!("/v1/environments/{}", "x".repeat(65));
    let ct = Some("application/json");
    let big = format!(
        r#"{{"configurations": [[{}]]}}"#,
        "0.0,".repeat(20_000) + "0.0"
    );
    let too_many = json!({"configurations": grid(101)}).to_string();
    let mut non_convex = spec(5);
    non_convex["obstacles"] =
        json!([{"polygon": [[0.0, 0.0], [2.0, 0.0], [1.0, 0.2], [2.0, 2.0], [0.0, 2.0]]}]);
    let mut bad_kernel = spec(5);
    bad_kernel["model"]["kernel"] = json!("linear");
    let mut extra = spec(5);
    extra["robot"]["colour"] = json!("red");
    type Case<'a> = (
        &'a str,
        &'a str,
        Option<&'a str>,
        String,
        StatusCode,
        &'a str,
    );
    let cases: Vec<Case> = vec![
        (
            "POST",
            q,
            ct,
            "{not json".into(),
            StatusCode::BAD_REQUEST,
            "malformed_json",
        ),
        (
            "POST",
            q,
            ct,
            "".into(),
            StatusCode::BAD_REQUEST,
            "malformed_json",
        ),
        (
            "POST",
            q,
            ct,
            r#"{"configurations": "x"}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_body",
        ),
        (
            "POST",
            q,
            ct,
            r#"{"configurations": [[0,0]], "colour": 1}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_body",
        ),
        (
            "POST",
            q,
            ct,
            r#"{"mode": "model"}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_body",
        ),
        (
            "POST",
            q,
            ct,
            r#"{"configurations": [[0,0]], "mode": "guess"}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_body",
        ),
        (
            "POST",
            q,
            ct,
            r#"{"configurations": [[0,0]], "oracle_samples": -1}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_body",
        ),
        (
            "POST",
            q,
            ct,
            r#"{"configurations": [[0, 1e999]]}"#.into(),
            StatusCode::BAD_REQUEST,
            "malformed_json",
        ),
        (
            "POST",
            q,
            None,
            r#"{"configurations": [[0,0]]}"#.into(),
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
        ),
        (
            "POST",
            q,
            Some("text/plain"),
            r#"{"configurations": [[0,0]]}"#.into(),
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
        ),
        (
            "POST",
            q,
            ct,
            big,
            StatusCode::PAYLOAD_TOO_LARGE,
            "body_too_large",
        ),
        (
            "POST",
            q,
            ct,
            too_many,
            StatusCode::PAYLOAD_TOO_LARGE,
            "batch_too_large",
        ),
        (
            "POST",
            q,
            ct,
            r#"{"configurations": []}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_configuration",
        ),
        (
            "POST",
            q,
            ct,
            r#"{"configurations": [[0,0,0]]}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_configuration",
        ),
        (
            "POST",
            q,
            ct,
            r#"{"configurations": [[0,0]], "confidence": 1.5}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_argument",
        ),
        (
            "POST",
            q,
            ct,
            r#"{"configurations": [[0,0]], "oracle_samples": 0, "mode": "oracle"}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_argument",
        ),
        (
            "POST",
            q,
            ct,
            r#"{"configurations": [[0,0]], "oracle_samples": 5000}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_argument",
        ),
        (
            "POST",
            s,
            ct,
            r#"{"configurations": [[0,0]], "distances": [1, 2]}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_samples",
        ),
        (
            "POST",
            s,
            ct,
            r#"{"configurations": [[0]], "distances": [1]}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_samples",
        ),
        (
            "POST",
            s,
            ct,
            r#"{"configurations": [], "distances": []}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_samples",
        ),
        (
            "POST",
            s,
            ct,
            r#"{"configurations": [[0,0]]}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_body",
        ),
        (
            "PUT",
            e,
            ct,
            non_convex.to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_obstacle",
        ),
        (
            "PUT",
            e,
            ct,
            bad_kernel.to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_spec",
        ),
        (
            "PUT",
            e,
            ct,
            extra.to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_spec",
        ),
        (
            "PUT",
            e,
            ct,
            "[1, 2".into(),
            StatusCode::BAD_REQUEST,
            "malformed_json",
        ),
        (
            "PUT",
            e,
            ct,
            "[1, 2]".into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_body",
        ),
        (
            "PUT",
            e,
            ct,
            "{\"robot\": ".into(),
            StatusCode::BAD_REQUEST,
            "malformed_json",
        ),
        (
            "POST",
            q,
            ct,
            r#"[[[0, 0]], "model"]"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_body",
        ),
        (
            "POST",
            s,
            ct,
            r#"[[[0, 0]], [1.0], false]"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_body",
        ),
        (
            "PUT",
            "/v1/environments/bad%20name",
            ct,
            spec(1).to_string(),
            StatusCode::BAD_REQUEST,
            "invalid_name",
        ),
        (
            "PUT",
            &long_name,
            ct,
            spec(1).to_string(),
            StatusCode::BAD_REQUEST,
            "invalid_name",
        ),
        (
            "POST",
            "/v1/environments/ghost/query",
            ct,
            r#"{"configurations": [[0,0]]}"#.into(),
            StatusCode::NOT_FOUND,
            "environment_not_found",
        ),
        (
            "POST",
            "/v1/environments/ghost/samples",
            ct,
            r#"{"configurations": [[0,0]], "distances": [1]}"#.into(),
            StatusCode::NOT_FOUND,
            "environment_not_found",
        ),
        (
            "GET",
            "/v1/nothing",
            None,
            "".into(),
            StatusCode::NOT_FOUND,
            "not_found",
        ),
        (
            "GET",
            "/",
            None,
            "".into(),
            StatusCode::NOT_FOUND,
            "not_found",
        ),
        (
            "PATCH",
            e,
            ct,
            "{}".into(),
            StatusCode::METHOD_NOT_ALLOWED,
            "method_not_allowed",
        ),
        (
            "GET",
            q,
            None,
            "".into(),
            StatusCode::METHOD_NOT_ALLOWED,
            "method_not_allowed",
        ),
        (
            "POST",
            "/healthz",
            None,
            "".into(),
            StatusCode::METHOD_NOT_ALLOWED,
            "method_not_allowed",
        ),
    ];
    for (method, uri, content_type, body, status, code) in cases {
        let answer = raw(&app, method, uri, content_type, &body).await;
        assert_error(&answer, status, code);
        if code == "invalid_obstacle" {
            let message = answer.body["error"]["message"].as_str().unwrap();
            assert!(message.contains("obstacle 0"), "{message}");
        }
    }
    let after = call(&app, "GET", e, None).await.body;
    assert_eq!(after, before);
    assert_eq!(state.registry().list().len(), 1);
    let stored = SqliteStore::open(dir.path()).unwrap();
    assert_eq!(stored.sample_count("arm").unwrap(), 20);
    assert_eq!(stored.load("arm").unwrap().unwrap().record.model_version, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn token_guards_v1_only() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = args(dir.path());
    a.api_token = Some("s3cret".into());
    let (app, _) = ready_app(&a);
    let with = |method: &str, uri: &str, auth: Option<&str>| {
        let mut b = Request::builder().method(method).uri(uri);
        if let Some(v) = auth {
            b = b.header(header::AUTHORIZATION, v);
        }
        b.body(Body::empty()).unwrap()
    };
    for auth in [
        None,
        Some("Bearer wrong"),
        Some("Bearer s3cre"),
        Some("s3cret"),
        Some("Basic s3cret"),
    ] {
        let answer = send(&app, with("GET", "/v1/environments", auth)).await;
        assert_error(&answer, StatusCode::UNAUTHORIZED, "unauthorized");
    }
    let ok = send(&app, with("GET", "/v1/environments", Some("Bearer s3cret"))).await;
    assert_eq!(ok.status, StatusCode::OK);
    let ok = send(&app, with("GET", "/v1/environments", Some("bearer s3cret"))).await;
    assert_eq!(ok.status, StatusCode::OK);
    for open in ["/healthz", "/readyz", "/metrics"] {
        assert_eq!(
            send(&app, with("GET", open, None)).await.status,
            StatusCode::OK,
            "{open}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn not_ready_until_rebuilt() {
    let dir = tempfile::tempdir().unwrap();
    let state = AppState::open(&args(dir.path())).unwrap();
    let app = app(state.clone());
    assert_eq!(
        call(&app, "GET", "/healthz", None).await.status,
        StatusCode::OK
    );
    let answer = call(&app, "GET", "/readyz", None).await;
    assert_error(&answer, StatusCode::SERVICE_UNAVAILABLE, "not_ready");
    assert!(answer.headers.contains_key(header::RETRY_AFTER));
    let answer = call(&app, "GET", "/v1/environments", None).await;
    assert_error(&answer, StatusCode::SERVICE_UNAVAILABLE, "not_ready");
    state.rebuild().unwrap();
    assert_eq!(
        call(&app, "GET", "/readyz", None).await.status,
        StatusCode::OK
    );
    assert_eq!(
        call(&app, "GET", "/v1/environments", None).await.status,
        StatusCode::OK
    );
}

fn slow_spec(latency_ms: u64) -> Value {
    let mut s = spec(0);
    s["oracle"]["latency_ms"] = json!(latency_ms);
    s
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overload_is_shed_with_retry_after() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = args(dir.path());
    a.concurrency_limit = 1;
    // refused after waiting 100 ms, while the first request still holds the only turn
    a.queue_wait_ms = 100;
    let (app, _) = ready_app(&a);
    call(&app, "PUT", "/v1/environments/slow", Some(slow_spec(400))).await;
    let body = json!({"configurations": [[0.0, 0.0]], "mode": "oracle"});
    let first = {
        let (app, body) = (app.clone(), body.clone());
        tokio::spawn(
            async move { call(&app, "POST", "/v1/environments/slow/query", Some(body)).await },
        )
    };
    tokio::time::sleep(Duration::from_millis(100)).await;
    let shed = call(&app, "POST", "/v1/environments/slow/query", Some(body)).await;
    assert_error(&shed, StatusCode::SERVICE_UNAVAILABLE, "overloaded");
    assert_eq!(shed.headers[header::RETRY_AFTER], "1");
    assert_eq!(first.await.unwrap().status, StatusCode::OK);
    // operations stay reachable under load
    assert_eq!(
        call(&app, "GET", "/healthz", None).await.status,
        StatusCode::OK
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_requests_time_out_with_json() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = args(dir.path());
    a.request_timeout_ms = 100;
    let (app, _) = ready_app(&a);
    call(&app, "PUT", "/v1/environments/slow", Some(slow_spec(500))).await;
    let body = json!({"configurations": [[0.0, 0.0]], "mode": "oracle"});
    let answer = call(&app, "POST", "/v1/environments/slow/query", Some(body)).await;
    assert_error(&answer, StatusCode::GATEWAY_TIMEOUT, "request_timeout");
}

fn http_spec(url: &str, samples: usize) -> Value {
    let mut s = spec(samples);
    s["oracle"] = json!({"kind": "http", "url": url, "timeout_ms": 300});
    s
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oracle_failures_are_502_and_504() {
    let dir = tempfile::tempdir().unwrap();
    let (app, _) = ready_app(&args(dir.path()));
    // a port with nobody listening
    let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let closed_url = format!("http://{}/", closed.local_addr().unwrap());
    drop(closed);
    // a sensor that accepts and never answers
    let silent = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let silent_url = format!("http://{}/", silent.local_addr().unwrap());
    tokio::spawn(async move {
        let mut held = vec![];
        while let Ok((socket, _)) = silent.accept().await {
            held.push(socket);
        }
    });
    let answer = call(
        &app,
        "PUT",
        "/v1/environments/remote",
        Some(http_spec(&closed_url, 5)),
    )
    .await;
    assert_error(&answer, StatusCode::BAD_GATEWAY, "oracle_unavailable");
    assert_error(
        &call(&app, "GET", "/v1/environments/remote", None).await,
        StatusCode::NOT_FOUND,
        "environment_not_found",
    );
    let answer = call(
        &app,
        "PUT",
        "/v1/environments/remote",
        Some(http_spec(&closed_url, 0)),
    )
    .await;
    assert_eq!(answer.status, StatusCode::CREATED, "{}", answer.body);
    let q = |mode: &str| json!({"configurations": [[0.0, 0.0]], "mode": mode});
    let answer = call(
        &app,
        "POST",
        "/v1/environments/remote/query",
        Some(q("oracle")),
    )
    .await;
    assert_error(&answer, StatusCode::BAD_GATEWAY, "oracle_unavailable");
    let answer = call(
        &app,
        "POST",
        "/v1/environments/remote/query",
        Some(q("exact")),
    )
    .await;
    assert_error(
        &answer,
        StatusCode::UNPROCESSABLE_ENTITY,
        "unsupported_by_oracle",
    );
    let answer = call(
        &app,
        "POST",
        "/v1/environments/remote/query",
        Some(q("model")),
    )
    .await;
    assert_eq!(answer.status, StatusCode::OK);
    call(
        &app,
        "PUT",
        "/v1/environments/silent",
        Some(http_spec(&silent_url, 0)),
    )
    .await;
    let answer = call(
        &app,
        "POST",
        "/v1/environments/silent/query",
        Some(q("hybrid")),
    )
    .await;
    assert_error(&answer, StatusCode::GATEWAY_TIMEOUT, "oracle_timeout");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_request_ids_and_routes() {
    let dir = tempfile::tempdir().unwrap();
    let (app, _) = ready_app(&args(dir.path()));
    call(&app, "PUT", "/v1/environments/m", Some(spec(12))).await;
    let q = json!({"configurations": grid(3), "mode": "hybrid", "threshold": 100.0});
    call(&app, "POST", "/v1/environments/m/query", Some(q)).await;
    call(&app, "GET", "/nowhere", None).await;
    let text = match call(&app, "GET", "/metrics", None).await.body {
        Value::String(s) => s,
        other => panic!("metrics not text: {other}"),
    };
    for needle in [
        "clearance_http_requests_total{method=\"POST\",route=\"/v1/environments/:name/query\",status=\"200\"}",
        "clearance_http_request_duration_seconds_bucket",
        "clearance_configurations_answered_total{source=\"oracle\"}",
        "clearance_oracle_calls_total{oracle=\"simulated\"}",
        "clearance_model_version{environment=\"m\"} 1",
        "clearance_training_samples{environment=\"m\"} 12",
        "clearance_fit_duration_seconds_bucket{kind=\"fit_auto\"",
        "route=\"unmatched\",status=\"404\"",
    ] {
        assert!(text.contains(needle), "missing {needle}");
    }
    let answer = call(&app, "GET", "/healthz", None).await;
    assert!(answer.headers.contains_key("x-request-id"));
    let given = Request::builder()
        .uri("/v1/environments")
        .header("x-request-id", "abc-123")
        .body(Body::empty())
        .unwrap();
    assert_eq!(send(&app, given).await.headers["x-request-id"], "abc-123");
    // every listed route is routed (no 404 not_found, no 405)
    for &(method, path) in ROUTES {
        let uri = path.replace("{name}", "m");
        let answer = raw(&app, method, &uri, Some("application/json"), "{}").await;
        assert!(
            answer.status != StatusCode::METHOD_NOT_ALLOWED
                && answer.body["error"]["code"] != "not_found",
            "{method} {path}: {}",
            answer.status
        );
    }
    let panic = middleware::panic_response(Box::new("boom"));
    assert_eq!(panic.status(), StatusCode::INTERNAL_SERVER_ERROR);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn restart_keeps_versions_and_answers() {
    let dir = tempfile::tempdir().unwrap();
    let a = args(dir.path());
    let query = json!({"configurations": grid(8)});
    let before = {
        let (app, _) = ready_app(&a);
        call(&app, "PUT", "/v1/environments/r", Some(spec(25))).await;
        let upload = json!({"configurations": [[0.5, 0.5]], "distances": [1.2], "refit": true});
        call(&app, "POST", "/v1/environments/r/samples", Some(upload)).await;
        call(
            &app,
            "POST",
            "/v1/environments/r/query",
            Some(query.clone()),
        )
        .await
        .body
    };
    let (app, _) = ready_app(&a);
    let after = call(&app, "POST", "/v1/environments/r/query", Some(query))
        .await
        .body;
    assert_eq!(after["model_version"], 2);
    // rebuilt by replaying the stored append segments: the same answers bit for bit
    assert_eq!(after, before);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn graceful_shutdown_finishes_in_flight_requests() {
    let dir = tempfile::tempdir().unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let address = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(serve_with_shutdown(listener, args(dir.path()), async {
        let _ = stopped.await;
    }));
    let url = format!("http://{address}");
    let result = tokio::task::spawn_blocking(move || {
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .build()
            .new_agent();
        for _ in 0..100 {
            if agent
                .get(format!("{url}/readyz"))
                .call()
                .is_ok_and(|r| r.status() == 200)
            {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let mut put = agent
            .put(format!("{url}/v1/environments/g"))
            .send_json(slow_spec(600))
            .unwrap();
        assert_eq!(
            put.status(),
            201,
            "{}",
            put.body_mut().read_to_string().unwrap()
        );
        let slow = {
            let agent = agent.clone();
            let url = url.clone();
            std::thread::spawn(move || {
                agent
                    .post(format!("{url}/v1/environments/g/query"))
                    .send_json(json!({"configurations": [[0.0, 0.0]], "mode": "oracle"}))
                    .map(|r| r.status().as_u16())
            })
        };
        std::thread::sleep(Duration::from_millis(150));
        slow
    })
    .await
    .unwrap();
    stop.send(()).unwrap();
    let status = tokio::task::spawn_blocking(move || result.join().unwrap())
        .await
        .unwrap();
    assert_eq!(status.unwrap(), 200);
    server.await.unwrap().unwrap();
    assert!(tokio::net::TcpStream::connect(address).await.is_err());
}

#[test]
fn background_server_serves_and_stops() {
    let dir = tempfile::tempdir().unwrap();
    let server = spawn(args(dir.path())).unwrap();
    let response = ureq::get(format!("{}/readyz", server.url()))
        .call()
        .unwrap();
    assert_eq!(response.status(), 200);
    let address = server.address();
    server.stop().unwrap();
    assert!(std::net::TcpStream::connect(address).is_err());
}

#[test]
fn a_public_address_needs_a_token_or_the_explicit_flag() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = args(dir.path());
    a.listen = "0.0.0.0:0".parse().unwrap();
    match AppState::open(&a) {
        Err(ServeError::Config(m)) => {
            assert!(
                m.contains("0.0.0.0:0") && m.contains("--allow-unauthenticated"),
                "{m}"
            )
        }
        other => panic!("opened without a token: {other:?}"),
    }
    a.api_token = Some(String::new());
    assert!(AppState::open(&a).is_err(), "an empty token is no token");
    a.api_token = Some("t".into());
    assert_eq!(AppState::open(&a).unwrap().api_token(), Some("t"));
    a.api_token = None;
    a.allow_unauthenticated = true;
    assert_eq!(AppState::open(&a).unwrap().api_token(), None);
    // a token file: its first line
    let file = dir.path().join("token");
    std::fs::write(&file, "  from-file \nignored\n").unwrap();
    a.allow_unauthenticated = false;
    a.api_token_file = Some(file.clone());
    assert_eq!(AppState::open(&a).unwrap().api_token(), Some("from-file"));
    std::fs::write(&file, "\n").unwrap();
    assert!(AppState::open(&a).is_err(), "an empty token file");
}

#[test]
fn listen_addresses_parse_with_host_names() {
    assert_eq!(
        parse_listen("0.0.0.0:8080").unwrap(),
        "0.0.0.0:8080".parse::<SocketAddr>().unwrap()
    );
    assert_eq!(parse_listen("[::1]:9").unwrap().port(), 9);
    let local = parse_listen("localhost:8080").unwrap();
    assert!(local.ip().is_loopback() && local.port() == 8080, "{local}");
    for bad in [
        "nowhere",
        "localhost:",
        "localhost:http",
        ":80",
        "localhost:70000",
    ] {
        assert!(parse_listen(bad).is_err(), "{bad}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn readyz_answers_draining_from_the_start_of_a_drain() {
    let dir = tempfile::tempdir().unwrap();
    let (app, state) = ready_app(&args(dir.path()));
    assert_eq!(
        call(&app, "GET", "/readyz", None).await.status,
        StatusCode::OK
    );
    state.start_draining();
    let answer = call(&app, "GET", "/readyz", None).await;
    assert_error(&answer, StatusCode::SERVICE_UNAVAILABLE, "draining");
    assert!(answer.headers.contains_key(header::RETRY_AFTER));
    // /v1 is still served while draining
    assert_eq!(
        call(&app, "GET", "/v1/environments", None).await.status,
        StatusCode::OK
    );
}

/// The cost of the per-environment series: `cargo test -p clearance --lib scrape_cost --
/// --ignored --nocapture` (a measurement, not a check).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "a measurement: run with --ignored --nocapture"]
async fn scrape_cost() {
    let dir = tempfile::tempdir().unwrap();
    let (_app, state) = ready_app(&args(dir.path()));
    let mut empty = spec(0);
    empty["model"]["hyperparameters"] =
        json!({"gamma": 1.0, "amplitude": 1.0, "noise_std": 0.05, "mean": 1.0});
    for i in 0..100 {
        state
            .registry()
            .put(format!("env{i}"), empty.clone())
            .await
            .unwrap();
    }
    let environments = state.registry().list();
    let metrics = state.environment_metrics();
    let record = metrics::environments::QueryRecord {
        mode: clearance_api::query::QueryMode::Model,
        batch: 64,
        status: StatusCode::OK,
        seconds: 0.001,
    };
    let n = 200_000;
    let started = std::time::Instant::now();
    for i in 0..n {
        metrics.record_query(&environments[i % environments.len()], record);
    }
    let per_record = started.elapsed().as_secs_f64() / n as f64;
    let _ = state.metrics_text();
    let reps = 50;
    let started = std::time::Instant::now();
    let mut lines = 0;
    for _ in 0..reps {
        let mut out = String::new();
        metrics.render(&environments, &mut out);
        lines = out.lines().count();
    }
    let per_render = started.elapsed().as_secs_f64() / reps as f64;
    let started = std::time::Instant::now();
    for _ in 0..reps {
        std::hint::black_box(state.metrics_text());
    }
    let per_scrape = started.elapsed().as_secs_f64() / reps as f64;
    println!(
        "100 environments: record one query {:.3} us; render their {lines} lines {:.3} ms; \
         whole /metrics page {:.3} ms",
        per_record * 1e6,
        per_render * 1e3,
        per_scrape * 1e3
    );
}
