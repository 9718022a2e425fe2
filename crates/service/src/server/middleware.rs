//! Middleware: bearer-token check, readiness gate, per-route metrics, and the JSON answers for
//! overload, timeouts and panics.

use super::error::{error_response, ApiError};
use super::AppState;
use axum::extract::{MatchedPath, Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::time::Instant;
use subtle::ConstantTimeEq;

/// Refuses `/v1` requests without `Authorization: Bearer TOKEN` when a token is configured.
/// The comparison takes the same time wherever the tokens differ.
pub async fn require_token(
    State(state): State<AppState>,
    request: Request,
    next: Next,
) -> Response {
    if let Some(expected) = state.api_token() {
        let authorized = {
            let given = request
                .headers()
                .get(header::AUTHORIZATION)
                .and_then(|v| v.to_str().ok())
                .and_then(|v| {
                    let (scheme, token) = v.split_once(' ')?;
                    // RFC 6750: the scheme, one space, the token; no other whitespace.
                    scheme.eq_ignore_ascii_case("bearer").then_some(token)
                })
                .unwrap_or("");
            bool::from(given.as_bytes().ct_eq(expected.as_bytes()))
        };
        if !authorized {
            super::extract::discard_body(request).await;
            return ApiError::Unauthorized.into_response();
        }
    }
    next.run(request).await
}

/// Reads the whole request body, within `--body-limit` bytes and `--body-timeout-ms`, before
/// the request takes a concurrency permit: a client dribbling its body holds a connection,
/// not a share of the server. Past the deadline the answer is 408 `body_timeout`; past the
/// limit 413 `body_too_large`.
pub async fn read_body(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let limit = state.args().body_limit;
    let deadline = std::time::Duration::from_millis(state.args().body_timeout_ms);
    let (parts, body) = request.into_parts();
    match tokio::time::timeout(deadline, axum::body::to_bytes(body, limit)).await {
        Ok(Ok(bytes)) => {
            let request = Request::from_parts(parts, axum::body::Body::from(bytes));
            next.run(request).await
        }
        Ok(Err(_)) => ApiError::BodyTooLarge(limit).into_response(),
        Err(_) => ApiError::BodyTimeout(state.args().body_timeout_ms).into_response(),
    }
}

/// `/v1` answers 503 `not_ready` until the start-up rebuild has finished.
pub async fn require_ready(
    State(state): State<AppState>,
    request: Request,
    next: Next,
) -> Response {
    if !state.is_ready() {
        super::extract::discard_body(request).await;
        return ApiError::NotReady.into_response();
    }
    next.run(request).await
}

/// Counts requests and records their latency by matched route, method and status.
pub async fn track(request: Request, next: Next) -> Response {
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    let method = request.method().to_string();
    let started = Instant::now();
    let response = next.run(request).await;
    record(&method, route, response.status(), started);
    response
}

/// Records one request in the HTTP metrics.
pub fn record(method: &str, route: String, status: StatusCode, started: Instant) {
    let labels = [
        ("method", method.to_string()),
        ("route", route),
        ("status", status.as_u16().to_string()),
    ];
    metrics::counter!("clearance_http_requests_total", &labels).increment(1);
    metrics::histogram!("clearance_http_request_duration_seconds", &labels)
        .record(started.elapsed().as_secs_f64());
}

/// Turns the errors of tower's load shedding and timeout into JSON answers.
pub async fn middleware_error(error: tower::BoxError) -> ApiError {
    if error.is::<tower::load_shed::error::Overloaded>() {
        metrics::counter!("clearance_requests_shed_total").increment(1);
        ApiError::Overloaded
    } else if error.is::<tower::timeout::error::Elapsed>() {
        ApiError::Timeout
    } else {
        ApiError::Internal(error.to_string())
    }
}

/// The answer when a handler panics: JSON 500 (the panic is logged).
pub fn panic_response(panic: Box<dyn std::any::Any + Send + 'static>) -> Response {
    let message = panic
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| panic.downcast_ref::<&str>().copied())
        .unwrap_or("unknown panic");
    tracing::error!(panic = message, "a request handler panicked");
    error_response(
        StatusCode::INTERNAL_SERVER_ERROR,
        "internal",
        "internal error; see the server log",
    )
}
