//! Middleware: the request span, metrics and log line ([`observe`]), bearer-token check,
//! readiness gate, and the JSON answers for overload, timeouts and panics.

use super::concurrency::ConcurrencyLimit;
use super::error::{error_response, ApiError};
use super::metrics::environments::{Operation, QueryRecord};
use super::metrics::{method_label, route_label};
use super::AppState;
use axum::extract::{Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use clearance_api::error::ErrorCode;
use clearance_api::query::QueryMode;
use std::sync::Arc;
use std::time::{Duration, Instant};
use subtle::ConstantTimeEq;
use tracing::Instrument;

/// Refuses `/v1` requests without `Authorization: Bearer TOKEN` when a token is configured.
/// The comparison takes the same time wherever the tokens differ.
pub async fn require_token(
    State(state): State<AppState>,
    request: Request,
    next: Next,
) -> Response {
    if !authorized(&state, request.headers()) {
        super::extract::discard_body(request).await;
        return ApiError::Unauthorized.into_response();
    }
    next.run(request).await
}

/// Whether `headers` carry the configured token (`true` when none is configured). The
/// comparison takes the same time wherever the tokens differ.
pub fn authorized(state: &AppState, headers: &axum::http::HeaderMap) -> bool {
    let Some(expected) = state.api_token() else {
        return true;
    };
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| {
            let (scheme, token) = v.split_once(' ')?;
            // RFC 6750: the scheme, one space, the token; no other whitespace.
            scheme.eq_ignore_ascii_case("bearer").then_some(token)
        })
        .unwrap_or("");
    bool::from(given.as_bytes().ct_eq(expected.as_bytes()))
}

/// Reads the whole request body, within `--body-limit` bytes and `--body-timeout-ms`, before
/// the request takes a concurrency permit: a client dribbling its body holds a connection,
/// not a share of the server. Past the deadline the answer is 408 `body_timeout`; past the
/// limit 413 `body_too_large`. The decoded bytes are held under the server's body budget
/// ([`super::bodies`]: 503 `overloaded` with `Retry-After` when it is spent, the connection
/// closed) until the request is answered. A gzip body ([`content_encoding`]) is decoded
/// here, every member of it; its decoded bytes count against the limit (a zip bomb stops at
/// the limit), and one that does not decode is 400 `invalid_encoding`.
pub async fn read_body(State(state): State<AppState>, request: Request, next: Next) -> Response {
    use super::bodies::BodyError;
    let limit = state.args().body_limit;
    let deadline = std::time::Duration::from_millis(state.args().body_timeout_ms);
    let (mut parts, body) = request.into_parts();
    let gzip = parts.extensions.remove::<GzipBody>().is_some();
    let declared = parts
        .headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<usize>().ok());
    let reservation = state.body_budget().reservation();
    let read = super::bodies::read(body, gzip, limit, declared, reservation);
    match tokio::time::timeout(deadline, read).await {
        Ok(Ok((bytes, reservation))) => {
            if gzip {
                parts.headers.remove(header::CONTENT_ENCODING);
                parts
                    .headers
                    .insert(header::CONTENT_LENGTH, bytes.len().into());
            }
            let request = Request::from_parts(parts, axum::body::Body::from(bytes));
            let response = next.run(request).await;
            drop(reservation);
            response
        }
        Ok(Err(BodyError::TooLarge)) => ApiError::BodyTooLarge(limit).into_response(),
        Ok(Err(BodyError::OverBudget(most))) => ApiError::BodyTooLarge(most).into_response(),
        Ok(Err(BodyError::Spent)) => {
            metrics::counter!("clearance_body_budget_refusals_total").increment(1);
            let mut response = ApiError::BodiesOverBudget.into_response();
            // the rest of the body is neither read nor decoded
            response.headers_mut().insert(
                header::CONNECTION,
                header::HeaderValue::from_static("close"),
            );
            response
        }
        Ok(Err(BodyError::Encoding(m))) => ApiError::InvalidEncoding(m).into_response(),
        Ok(Err(BodyError::Transport(m))) => ApiError::MalformedBody(m).into_response(),
        Err(_) => ApiError::BodyTimeout(state.args().body_timeout_ms).into_response(),
    }
}

/// Marks a request whose body is gzip-compressed (decoded by [`read_body`]).
#[derive(Debug, Clone, Copy)]
pub struct GzipBody;

/// `Content-Encoding` of request bodies: none or `identity` pass; `gzip` (or `x-gzip`) is
/// marked for [`read_body`] to decode, its compressed bytes bounded by `--body-limit` too
/// (empty deflate blocks decode to nothing, so the decoded limit alone would not bound what
/// is read); anything else, or more than one encoding, is 415 `unsupported_encoding` in
/// JSON.
pub async fn content_encoding(
    State(state): State<AppState>,
    mut request: Request,
    next: Next,
) -> Response {
    let mut codings = vec![];
    for value in request.headers().get_all(header::CONTENT_ENCODING) {
        let Ok(text) = value.to_str() else {
            codings.push("?".to_string());
            continue;
        };
        codings.extend(
            text.split(',')
                .map(|c| c.trim().to_ascii_lowercase())
                .filter(|c| !c.is_empty() && c != "identity"),
        );
    }
    match codings.as_slice() {
        [] => {
            request.headers_mut().remove(header::CONTENT_ENCODING);
            next.run(request).await
        }
        [one] if one == "gzip" || one == "x-gzip" => {
            let limit = state.args().body_limit;
            let (mut parts, body) = request.into_parts();
            parts.extensions.insert(GzipBody);
            parts.headers.insert(
                header::CONTENT_ENCODING,
                header::HeaderValue::from_static("gzip"),
            );
            // the declared length is the compressed one: the decoded length replaces it
            parts.headers.remove(header::CONTENT_LENGTH);
            let body = axum::body::Body::new(http_body_util::Limited::new(body, limit));
            next.run(Request::from_parts(parts, body)).await
        }
        _ => {
            super::extract::discard_body(request).await;
            ApiError::UnsupportedEncoding(codings.join(", ")).into_response()
        }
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

/// What a handler learned about its request, put in the response's extensions for
/// [`observe`]: the request line shows it, and the per-environment metrics count it.
#[derive(Debug, Clone, Copy, Default)]
pub struct RequestFacts {
    /// The query mode asked for (queries whose body was read).
    pub mode: Option<QueryMode>,
    /// Configurations in the request (queries and uploads).
    pub batch: Option<usize>,
    /// The model version that answered or was made.
    pub model_version: Option<u64>,
    /// The write, for `PUT` and uploads whose body was read.
    pub operation: Option<Operation>,
}

impl RequestFacts {
    /// Puts the facts into `response`'s extensions.
    pub fn attach(self, mut response: Response) -> Response {
        response.extensions_mut().insert(self);
        response
    }
}

/// An error answer's code and, for a 5xx, the full internal message (never sent to the
/// client), put in the response's extensions by [`ApiError`]'s `IntoResponse`, so that the
/// one request line can say what failed.
#[derive(Debug, Clone)]
pub struct ErrorFacts {
    /// The error code of the body.
    pub code: ErrorCode,
    /// What failed, for the log.
    pub detail: String,
}

/// Routes whose request lines are DEBUG: probes and scrapes come every few seconds.
const QUIET_ROUTES: &[&str] = &["/healthz", "/readyz", "/metrics"];

/// Keeps the in-flight gauge right even when a request is cancelled (its future dropped).
struct InFlight;

impl InFlight {
    fn enter() -> Self {
        metrics::gauge!("clearance_http_requests_in_flight").increment(1.0);
        InFlight
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        metrics::gauge!("clearance_http_requests_in_flight").decrement(1.0);
    }
}

/// The environment segment of a `/v1/environments/{name}...` path (its route label
/// `/v1/environments/:name...`).
fn environment_of(route: &str, path: &str) -> Option<String> {
    route
        .starts_with("/v1/environments/:name")
        .then(|| path.split('/').nth(3).map(str::to_string))
        .flatten()
}

/// Every request, outermost after the request id: a span `request{method, path,
/// request_id}` that every line the request causes carries (the registry enters it on its
/// blocking threads too), the in-flight gauge, the HTTP metrics (bounded labels: a fixed set
/// of methods, the route table's templates), the per-environment metrics of
/// [`super::metrics::environments`], and one log line when the answer is ready: DEBUG for
/// probes, scrapes and 503 `overloaded`, INFO otherwise, WARN for a 5xx and ERROR for a 500,
/// with `status`,
/// `latency_us`, `route`, and where known `environment`, `mode`, `batch`, `model_version`,
/// `error_code` and (5xx) `error`.
pub async fn observe(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let request_id = request
        .headers()
        .get("x-request-id")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("-")
        .to_string();
    let path = request.uri().path().to_string();
    // ERROR level, so that the span (and its request id) is there whatever the filter lets
    // through
    let span = tracing::error_span!(
        "request",
        method = %request.method(),
        path = %path,
        request_id = %request_id,
    );
    let method = method_label(request.method());
    let route = route_label(&path);
    async move {
        let _in_flight = InFlight::enter();
        let started = Instant::now();
        let response = next.run(request).await;
        let elapsed = started.elapsed();
        let status = response.status();
        let status_label = status.as_u16().to_string();
        metrics::counter!(
            "clearance_http_requests_total",
            "method" => method,
            "route" => route,
            "status" => status_label.clone()
        )
        .increment(1);
        metrics::histogram!(
            "clearance_http_request_duration_seconds",
            "method" => method,
            "route" => route,
            "status" => status_label
        )
        .record(elapsed.as_secs_f64());
        let facts = response
            .extensions()
            .get::<RequestFacts>()
            .copied()
            .unwrap_or_default();
        let environment = environment_of(route, &path);
        if let Some(env) = environment.as_deref().and_then(|n| state.registry().get(n)) {
            let env_metrics = state.environment_metrics();
            if let (Some(mode), Some(batch)) = (facts.mode, facts.batch) {
                env_metrics.record_query(
                    &env,
                    QueryRecord {
                        mode,
                        batch,
                        status,
                        seconds: elapsed.as_secs_f64(),
                    },
                );
            }
            if let Some(operation) = facts.operation {
                env_metrics.record_write(&env, operation, status);
            }
        }
        let error = response.extensions().get::<ErrorFacts>();
        let latency_us = u64::try_from(elapsed.as_micros()).unwrap_or(u64::MAX);
        macro_rules! request_line {
            ($level:expr) => {
                tracing::event!(
                    $level,
                    status = status.as_u16(),
                    latency_us,
                    route,
                    environment = environment.as_deref(),
                    mode = facts.mode.map(QueryMode::as_str),
                    batch = facts.batch.map(|b| b as u64),
                    model_version = facts.model_version,
                    error_code = error.map(|e| e.code.as_str()),
                    error = error
                        .filter(|_| status.is_server_error())
                        .map(|e| e.detail.as_str()),
                    "request"
                )
            };
        }
        if status == StatusCode::INTERNAL_SERVER_ERROR {
            request_line!(tracing::Level::ERROR);
        } else if error.is_some_and(|e| e.code == ErrorCode::Overloaded) {
            // counted in clearance_requests_shed_total; a line each would cost the CPU that
            // overload leaves least of
            request_line!(tracing::Level::DEBUG);
        } else if status.is_server_error() && !QUIET_ROUTES.contains(&route) {
            request_line!(tracing::Level::WARN);
        } else if QUIET_ROUTES.contains(&route) {
            request_line!(tracing::Level::DEBUG);
        } else {
            request_line!(tracing::Level::INFO);
        }
        response
    }
    .instrument(span)
    .await
}

/// Runs the request under a concurrency permit ([`ConcurrencyLimit`]): at once if one is free, else
/// after waiting for one at most the given time; 503 `overloaded` with `Retry-After` if none
/// came. Placed after [`read_body`], so that only requests whose body is in wait.
pub async fn admit(
    State((limit, wait)): State<(Arc<ConcurrencyLimit>, Duration)>,
    request: Request,
    next: Next,
) -> Response {
    let waiting = Instant::now();
    let turn = limit.admit(wait).await;
    let waited = waiting.elapsed().as_secs_f64();
    match turn {
        Some(permit) => {
            metrics::histogram!("clearance_turn_wait_seconds", "outcome" => "admitted")
                .record(waited);
            let response = next.run(request).await;
            drop(permit);
            response
        }
        None => {
            metrics::histogram!("clearance_turn_wait_seconds", "outcome" => "refused")
                .record(waited);
            metrics::counter!("clearance_requests_shed_total").increment(1);
            ApiError::Overloaded.into_response()
        }
    }
}

/// Turns the error of tower's timeout into a JSON answer.
pub async fn middleware_error(error: tower::BoxError) -> ApiError {
    if error.is::<tower::timeout::error::Elapsed>() {
        ApiError::Timeout
    } else {
        ApiError::Internal(error.to_string())
    }
}

/// The answer when a handler panics: JSON 500 (the panic is logged in the request line).
pub fn panic_response(panic: Box<dyn std::any::Any + Send + 'static>) -> Response {
    let message = panic
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| panic.downcast_ref::<&str>().copied())
        .unwrap_or("unknown panic");
    // logged once, in the request line
    let mut response = error_response(ErrorCode::Internal, "internal error; see the server log");
    response.extensions_mut().insert(ErrorFacts {
        code: ErrorCode::Internal,
        detail: format!("a request handler panicked: {message}"),
    });
    response
}
