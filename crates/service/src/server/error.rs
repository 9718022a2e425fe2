//! The server's one error type and the one place that maps errors to HTTP statuses.
//!
//! Every error answer has the body `{"error": {"code": "snake_case", "message": "..."}}`.
//! Client mistakes get 4xx; internal failures are answered with a generic message and logged
//! in full, once, in the request's log line.
//!
//! | case | status | code |
//! |---|---|---|
//! | malformed JSON | 400 | `malformed_json` |
//! | malformed msgpack (truncated, reserved marker, trailing bytes) | 400 | `malformed_body` |
//! | bad environment name | 400 | `invalid_name` |
//! | missing/wrong token | 401 | `unauthorized` |
//! | unknown environment | 404 | `environment_not_found` |
//! | unknown route | 404 | `not_found` |
//! | wrong method | 405 | `method_not_allowed` |
//! | body not sent within `--body-timeout-ms` | 408 | `body_timeout` |
//! | body too large (after decompression, and before it) | 413 | `body_too_large` |
//! | batch over `--max-batch` | 413 | `batch_too_large` |
//! | estimated memory or geometry over `--max-request-memory-mb` / `--max-distance-evaluations` | 413 | `too_costly` |
//! | `If-Match` / `If-None-Match` does not hold (nothing stored) | 412 | `precondition_failed` |
//! | `Idempotency-Key` reused for another request | 422 | `idempotency_key_reused` |
//! | unusable `Idempotency-Key` header | 400 | `invalid_idempotency_key` |
//! | a query's `model_version` no longer held | 409 | `version_gone` |
//! | an environment whose first model is still training (`Prefer: respond-async`) | 409 | `environment_training` |
//! | environment stored but not loadable (quarantined at start) | 409 | `environment_quarantined` |
//! | the disk or `--max-store-mb` is full (nothing stored) | 507 | `storage_full` |
//! | wrong content type | 415 | `unsupported_media_type` |
//! | `Accept` names neither JSON nor msgpack (query and samples) | 406 | `not_acceptable` |
//! | `Content-Encoding` other than `gzip` / `identity` | 415 | `unsupported_encoding` |
//! | a gzip body that does not decode | 400 | `invalid_encoding` |
//! | malformed `If-Match` / `If-None-Match`, a repeated condition header | 400 | `invalid_header` |
//! | wrong types, unknown or missing fields | 422 | `invalid_body` |
//! | bad spec / obstacle | 422 | `invalid_spec` / `invalid_obstacle` |
//! | bad query configuration | 422 | `invalid_configuration` |
//! | bad samples | 422 | `invalid_samples` |
//! | bad query option (confidence, oracle_samples, threshold) | 422 | `invalid_argument` |
//! | `exact` with an http oracle | 422 | `unsupported_by_oracle` |
//! | data make the kernel matrix singular | 422 | `numerical_failure` |
//! | oracle unreachable / bad answer | 502 | `oracle_unavailable` / `oracle_bad_response` |
//! | oracle timeout | 504 | `oracle_timeout` |
//! | overload (load shedding; the memory for request bodies in use) | 503 + `Retry-After` | `overloaded` |
//! | start-up rebuild not finished (`/v1`, `/readyz`) | 503 + `Retry-After` | `not_ready` |
//! | shutting down (`/readyz` only; `/v1` is served until the listener closes) | 503 + `Retry-After` | `draining` |
//! | a write while the database (`--store`) cannot be reached: nothing stored | 503 + `Retry-After` | `store_unavailable` |
//! | a write that kept meeting newer versions written by other replicas: nothing stored | 503 + `Retry-After` | `write_conflict` |
//! | request took longer than `--request-timeout-ms` (a write: nothing stored) | 504 | `request_timeout` |
//! | anything else (store failure, panic) | 500 | `internal` |

use super::middleware::ErrorFacts;
use crate::registry::RegistryError;
use crate::store::StoreError;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use clearance_api::error::ErrorBody;
use clearance_api::spec::SpecError;
use clearance_core::OracleError;

/// Seconds a client is asked to wait after a 503.
pub const RETRY_AFTER_SECONDS: u64 = 1;

/// Everything a request can fail with.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// An operation of the registry failed.
    #[error(transparent)]
    Registry(#[from] RegistryError),
    /// The body is not JSON.
    #[error("malformed JSON: {0}")]
    MalformedJson(String),
    /// The body is declared msgpack and is not msgpack.
    #[error("malformed msgpack body: {0}")]
    MalformedBody(String),
    /// The body is JSON of the wrong shape (types, unknown or missing fields).
    #[error("invalid request body: {0}")]
    InvalidBody(String),
    /// The body is not declared as JSON.
    #[error("expected Content-Type: application/json{0}")]
    UnsupportedMediaType(String),
    /// The body of a batch route (query, samples) is declared neither JSON nor msgpack.
    #[error("expected Content-Type: application/json or application/msgpack{0}")]
    UnsupportedBatchMediaType(String),
    /// The request's `Accept` names no media type a batch route answers in.
    #[error("cannot answer in any type of Accept: {0:?}; accept application/json or application/msgpack")]
    NotAcceptable(String),
    /// The body is sent in a `Content-Encoding` the server does not decode.
    #[error("unsupported Content-Encoding {0:?}: send gzip or an uncompressed body")]
    UnsupportedEncoding(String),
    /// A gzip request body that does not decode.
    #[error("the gzip request body does not decode: {0}")]
    InvalidEncoding(String),
    /// A request header is malformed (`If-Match`, `If-None-Match`, a repeated header).
    #[error("invalid header: {0}")]
    InvalidHeader(String),
    /// More configurations than `--max-batch` (this many), found while decoding the body.
    #[error("more than {0} configurations in one request; the maximum is {0}")]
    BatchOverLimit(usize),
    /// A spec of more JSON values than this many.
    #[error("the spec holds more than {0} JSON values; no valid spec needs that many")]
    SpecTooLarge(usize),
    /// The body is over the limit.
    #[error("request body too large (limit {0} bytes)")]
    BodyTooLarge(usize),
    /// The client took longer than the body deadline (milliseconds) to send its body.
    #[error("the request body did not arrive within {0} ms")]
    BodyTimeout(u64),
    /// Missing or wrong bearer token.
    #[error("missing or invalid bearer token")]
    Unauthorized,
    /// No route for the path.
    #[error("no route for {0}")]
    RouteNotFound(String),
    /// The route exists, the method does not.
    #[error("method {0} is not allowed here")]
    MethodNotAllowed(String),
    /// Too many requests in flight.
    #[error("the server is overloaded; retry later")]
    Overloaded,
    /// The memory for request bodies (`--max-body-memory-mb`) is held by other requests.
    #[error("the server's memory for request bodies is in use by other requests; retry later")]
    BodiesOverBudget,
    /// Stored environments are still being loaded.
    #[error("the server is loading its environments; retry later")]
    NotReady,
    /// The server is shutting down (answered by `/readyz` only).
    #[error("the server is shutting down; in-flight requests are finishing")]
    Draining,
    /// The request took longer than the per-request timeout.
    #[error("the request took longer than the server's timeout")]
    Timeout,
    /// A bug, a panic, a store failure: logged, answered generically.
    #[error("internal error: {0}")]
    Internal(String),
}

impl ApiError {
    /// Status and code: the one mapping of errors to HTTP.
    pub fn status_and_code(&self) -> (StatusCode, &'static str) {
        match self {
            ApiError::Registry(e) => registry_status_and_code(e),
            ApiError::MalformedJson(_) => (StatusCode::BAD_REQUEST, "malformed_json"),
            ApiError::MalformedBody(_) => (StatusCode::BAD_REQUEST, "malformed_body"),
            ApiError::InvalidBody(_) => (StatusCode::UNPROCESSABLE_ENTITY, "invalid_body"),
            ApiError::NotAcceptable(_) => (StatusCode::NOT_ACCEPTABLE, "not_acceptable"),
            ApiError::UnsupportedMediaType(_) | ApiError::UnsupportedBatchMediaType(_) => {
                (StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type")
            }
            ApiError::UnsupportedEncoding(_) => {
                (StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_encoding")
            }
            ApiError::InvalidEncoding(_) => (StatusCode::BAD_REQUEST, "invalid_encoding"),
            ApiError::InvalidHeader(_) => (StatusCode::BAD_REQUEST, "invalid_header"),
            ApiError::BodyTooLarge(_) => (StatusCode::PAYLOAD_TOO_LARGE, "body_too_large"),
            ApiError::BatchOverLimit(_) => (StatusCode::PAYLOAD_TOO_LARGE, "batch_too_large"),
            ApiError::SpecTooLarge(_) => (StatusCode::PAYLOAD_TOO_LARGE, "too_costly"),
            ApiError::BodyTimeout(_) => (StatusCode::REQUEST_TIMEOUT, "body_timeout"),
            ApiError::Unauthorized => (StatusCode::UNAUTHORIZED, "unauthorized"),
            ApiError::RouteNotFound(_) => (StatusCode::NOT_FOUND, "not_found"),
            ApiError::MethodNotAllowed(_) => (StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed"),
            ApiError::Overloaded | ApiError::BodiesOverBudget => {
                (StatusCode::SERVICE_UNAVAILABLE, "overloaded")
            }
            ApiError::NotReady => (StatusCode::SERVICE_UNAVAILABLE, "not_ready"),
            ApiError::Draining => (StatusCode::SERVICE_UNAVAILABLE, "draining"),
            ApiError::Timeout => (StatusCode::GATEWAY_TIMEOUT, "request_timeout"),
            ApiError::Internal(_) => (StatusCode::INTERNAL_SERVER_ERROR, "internal"),
        }
    }
}

/// Status and code of a registry error (also the code an asynchronous training's failure
/// shows in the environment's state).
pub fn registry_status_and_code(e: &RegistryError) -> (StatusCode, &'static str) {
    use RegistryError as R;
    match e {
        R::NotFound(_) | R::Store(StoreError::NotFound(_)) => {
            (StatusCode::NOT_FOUND, "environment_not_found")
        }
        R::InvalidName(_) => (StatusCode::BAD_REQUEST, "invalid_name"),
        R::Spec(SpecError::Obstacle { .. }) => {
            (StatusCode::UNPROCESSABLE_ENTITY, "invalid_obstacle")
        }
        R::Spec(SpecError::Shape(_) | SpecError::Robot(_) | SpecError::Value(_)) => {
            (StatusCode::UNPROCESSABLE_ENTITY, "invalid_spec")
        }
        R::InvalidConfiguration(_) => {
            (StatusCode::UNPROCESSABLE_ENTITY, "invalid_configuration")
        }
        R::InvalidSamples(_) => (StatusCode::UNPROCESSABLE_ENTITY, "invalid_samples"),
        R::InvalidArgument(_) => (StatusCode::UNPROCESSABLE_ENTITY, "invalid_argument"),
        R::Unsupported(_) => (StatusCode::UNPROCESSABLE_ENTITY, "unsupported_by_oracle"),
        R::Numerical(_) => (StatusCode::UNPROCESSABLE_ENTITY, "numerical_failure"),
        R::BatchTooLarge { .. } => (StatusCode::PAYLOAD_TOO_LARGE, "batch_too_large"),
        R::Oracle(OracleError::Timeout(_)) => {
            (StatusCode::GATEWAY_TIMEOUT, "oracle_timeout")
        }
        R::Oracle(OracleError::BadResponse(_)) => {
            (StatusCode::BAD_GATEWAY, "oracle_bad_response")
        }
        R::Oracle(OracleError::Unavailable(_)) => {
            (StatusCode::BAD_GATEWAY, "oracle_unavailable")
        }
        R::Oracle(OracleError::Unsupported(_)) => {
            (StatusCode::UNPROCESSABLE_ENTITY, "unsupported_by_oracle")
        }
        R::TimedOut => (StatusCode::GATEWAY_TIMEOUT, "request_timeout"),
        R::TooCostly(_) => (StatusCode::PAYLOAD_TOO_LARGE, "too_costly"),
        R::Quarantined { .. } => (StatusCode::CONFLICT, "environment_quarantined"),
        R::PreconditionFailed(_) => {
            (StatusCode::PRECONDITION_FAILED, "precondition_failed")
        }
        R::IdempotencyKeyReused(_) => {
            (StatusCode::UNPROCESSABLE_ENTITY, "idempotency_key_reused")
        }
        R::InvalidIdempotencyKey(_) => (StatusCode::BAD_REQUEST, "invalid_idempotency_key"),
        R::VersionGone { .. } => (StatusCode::CONFLICT, "version_gone"),
        R::Training(_) => (StatusCode::CONFLICT, "environment_training"),
        R::Store(StoreError::Full(_)) => (StatusCode::INSUFFICIENT_STORAGE, "storage_full"),
        R::Store(StoreError::Unavailable(_)) => {
            (StatusCode::SERVICE_UNAVAILABLE, "store_unavailable")
        }
        R::Store(StoreError::Conflict { .. }) => {
            (StatusCode::SERVICE_UNAVAILABLE, "write_conflict")
        }
        R::Store(
            StoreError::Directory { .. }
            | StoreError::Sqlite(_)
            | StoreError::Corrupt(_)
            | StoreError::Postgres(_)
            | StoreError::Config(_)
            // answered by the registry (a replay; a superseded training is dropped)
            | StoreError::Receipted(_)
            | StoreError::Superseded(_),
        )
        | R::Internal(_) => (StatusCode::INTERNAL_SERVER_ERROR, "internal"),
    }
}

/// `message` with every number of more than 17 significant digits in exponent form: Rust
/// prints `1e308` as 309 digits, and no digit past the 17th says anything about a binary64.
pub fn compact_numbers(message: &str) -> std::borrow::Cow<'_, str> {
    let bytes = message.as_bytes();
    let mut out = String::new();
    let (mut copied, mut at) = (0, 0);
    while at < bytes.len() {
        if !bytes[at].is_ascii_digit() {
            at += 1;
            continue;
        }
        let start = at;
        while at < bytes.len() && bytes[at].is_ascii_digit() {
            at += 1;
        }
        if at + 1 < bytes.len() && bytes[at] == b'.' && bytes[at + 1].is_ascii_digit() {
            at += 1;
            while at < bytes.len() && bytes[at].is_ascii_digit() {
                at += 1;
            }
        }
        let token = &message[start..at];
        let significant = token
            .bytes()
            .filter(u8::is_ascii_digit)
            .skip_while(|&b| b == b'0')
            .count();
        let leading_zeros = token
            .bytes()
            .take_while(|&b| b == b'0' || b == b'.')
            .count();
        if significant > 17 || leading_zeros > 7 {
            if let Ok(value) = token.parse::<f64>() {
                out.push_str(&message[copied..start]);
                out.push_str(&format!("{value:e}"));
                copied = at;
            }
        }
    }
    if copied == 0 {
        return std::borrow::Cow::Borrowed(message);
    }
    out.push_str(&message[copied..]);
    std::borrow::Cow::Owned(out)
}

/// A JSON error response with the given status, code and message (its long numbers written
/// compactly, [`compact_numbers`]).
pub fn error_response(status: StatusCode, code: &str, message: &str) -> Response {
    let message = compact_numbers(message);
    let body = serde_json::to_vec(&ErrorBody::new(code, &*message)).unwrap_or_else(|_| {
        br#"{"error":{"code":"internal","message":"internal error"}}"#.to_vec()
    });
    let mut response = (status, body).into_response();
    response.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    if status == StatusCode::SERVICE_UNAVAILABLE {
        response
            .headers_mut()
            .insert(header::RETRY_AFTER, HeaderValue::from(RETRY_AFTER_SECONDS));
    }
    if status == StatusCode::UNAUTHORIZED {
        response
            .headers_mut()
            .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    }
    response
}

impl IntoResponse for ApiError {
    /// The JSON error answer. Nothing is logged here: the code and the full message go into
    /// the response's extensions ([`ErrorFacts`]) and the request's one log line shows them.
    /// A 500 answers a generic message; its cause stays in the log.
    fn into_response(self) -> Response {
        let (status, code) = self.status_and_code();
        let detail = self.to_string();
        let mut response = if status == StatusCode::INTERNAL_SERVER_ERROR {
            error_response(status, code, "internal error; see the server log")
        } else {
            error_response(status, code, &detail)
        };
        response
            .extensions_mut()
            .insert(ErrorFacts { code, detail });
        response
    }
}

#[cfg(test)]
mod tests {
    use super::compact_numbers;

    #[test]
    fn long_numbers_are_written_compactly() {
        let huge = format!("limit is 1000, got {}", 1e308);
        assert_eq!(compact_numbers(&huge), "limit is 1000, got 1e308");
        let tiny = format!("got {} here", 1.5e-20);
        assert_eq!(compact_numbers(&tiny), "got 1.5e-20 here");
        for kept in [
            "port 8080",
            "got 0.25 and 12345678901234567",
            "v1.2",
            "no digits",
            "0.001",
        ] {
            assert_eq!(compact_numbers(kept), kept);
        }
        let negative = format!("{}", -1e200);
        assert_eq!(compact_numbers(&negative), "-1e200");
    }
}
