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
use clearance_api::error::{ErrorBody, ErrorCode};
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
    /// The error's code: the one mapping of errors to the contract's codes (each code has
    /// its status, [`ErrorCode::status`]).
    pub fn code(&self) -> ErrorCode {
        use ErrorCode as C;
        match self {
            ApiError::Registry(e) => registry_code(e),
            ApiError::MalformedJson(_) => C::MalformedJson,
            ApiError::MalformedBody(_) => C::MalformedBody,
            ApiError::InvalidBody(_) => C::InvalidBody,
            ApiError::NotAcceptable(_) => C::NotAcceptable,
            ApiError::UnsupportedMediaType(_) | ApiError::UnsupportedBatchMediaType(_) => {
                C::UnsupportedMediaType
            }
            ApiError::UnsupportedEncoding(_) => C::UnsupportedEncoding,
            ApiError::InvalidEncoding(_) => C::InvalidEncoding,
            ApiError::InvalidHeader(_) => C::InvalidHeader,
            ApiError::BodyTooLarge(_) => C::BodyTooLarge,
            ApiError::BatchOverLimit(_) => C::BatchTooLarge,
            ApiError::SpecTooLarge(_) => C::TooCostly,
            ApiError::BodyTimeout(_) => C::BodyTimeout,
            ApiError::Unauthorized => C::Unauthorized,
            ApiError::RouteNotFound(_) => C::NotFound,
            ApiError::MethodNotAllowed(_) => C::MethodNotAllowed,
            ApiError::Overloaded | ApiError::BodiesOverBudget => C::Overloaded,
            ApiError::NotReady => C::NotReady,
            ApiError::Draining => C::Draining,
            ApiError::Timeout => C::RequestTimeout,
            ApiError::Internal(_) => C::Internal,
        }
    }

    /// The status and the code of the answer.
    pub fn status_and_code(&self) -> (StatusCode, ErrorCode) {
        let code = self.code();
        (status_of(code), code)
    }
}

/// The HTTP status of `code`.
pub fn status_of(code: ErrorCode) -> StatusCode {
    StatusCode::from_u16(code.status()).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR)
}

/// The code of a registry error (also the code an asynchronous training's failure shows in
/// the environment's state).
pub fn registry_code(e: &RegistryError) -> ErrorCode {
    use ErrorCode as C;
    use RegistryError as R;
    match e {
        R::NotFound(_) | R::Store(StoreError::NotFound(_)) => {
            C::EnvironmentNotFound
        }
        R::InvalidName(_) => C::InvalidName,
        R::Spec(SpecError::Obstacle { .. }) => {
            C::InvalidObstacle
        }
        R::Spec(SpecError::Shape(_) | SpecError::Robot(_) | SpecError::Value(_)) => {
            C::InvalidSpec
        }
        R::InvalidConfiguration(_) => {
            C::InvalidConfiguration
        }
        R::InvalidSamples(_) => C::InvalidSamples,
        R::InvalidArgument(_) => C::InvalidArgument,
        R::Unsupported(_) => C::UnsupportedByOracle,
        R::Numerical(_) => C::NumericalFailure,
        R::BatchTooLarge { .. } => C::BatchTooLarge,
        R::Oracle(OracleError::Timeout(_)) => {
            C::OracleTimeout
        }
        R::Oracle(OracleError::BadResponse(_)) => {
            C::OracleBadResponse
        }
        R::Oracle(OracleError::Unavailable(_)) => {
            C::OracleUnavailable
        }
        R::Oracle(OracleError::Unsupported(_)) => {
            C::UnsupportedByOracle
        }
        R::TimedOut => C::RequestTimeout,
        R::TooCostly(_) => C::TooCostly,
        R::Quarantined { .. } => C::EnvironmentQuarantined,
        R::PreconditionFailed(_) => {
            C::PreconditionFailed
        }
        R::IdempotencyKeyReused(_) => {
            C::IdempotencyKeyReused
        }
        R::InvalidIdempotencyKey(_) => C::InvalidIdempotencyKey,
        R::VersionGone { .. } => C::VersionGone,
        R::Training(_) => C::EnvironmentTraining,
        R::Store(StoreError::Full(_)) => C::StorageFull,
        R::Store(StoreError::Unavailable(_)) => {
            C::StoreUnavailable
        }
        R::Store(StoreError::Conflict { .. }) => {
            C::WriteConflict
        }
        R::Store(
            StoreError::Directory { .. }
            | StoreError::Database { .. }
            | StoreError::Corrupt(_)
            | StoreError::Config(_)
            // answered by the registry (a replay; a superseded training is dropped)
            | StoreError::Receipted(_)
            | StoreError::Superseded(_),
        )
        | R::Internal(_) => C::Internal,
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

/// A JSON error response with the code's status, the code and the message (its long numbers
/// written compactly, [`compact_numbers`]).
pub fn error_response(code: ErrorCode, message: &str) -> Response {
    let status = status_of(code);
    let message = compact_numbers(message);
    let body = serde_json::to_vec(&ErrorBody::new(code.as_str(), &*message)).unwrap_or_else(|_| {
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
            error_response(code, "internal error; see the server log")
        } else {
            error_response(code, &detail)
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
