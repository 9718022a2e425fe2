//! The error body every failed request answers with,
//! `{"error": {"code": "snake_case_code", "message": "what and why"}}`, and [`ErrorCode`], every
//! code the service answers with and its HTTP status.

use serde::{Deserialize, Serialize};

/// The body of an error answer.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorBody {
    /// What went wrong.
    pub error: ErrorDetail,
}

/// The code and the message of an error answer.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorDetail {
    /// A stable `snake_case` code (documented in `proto/openapi.yaml`).
    pub code: String,
    /// A human-readable explanation.
    pub message: String,
}

impl ErrorBody {
    /// The body for `code` and `message`.
    pub fn new(code: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            error: ErrorDetail {
                code: code.into(),
                message: message.into(),
            },
        }
    }
}

/// Every error code the service answers with, and its HTTP status: the one list the server
/// maps its errors to and the clients compare against (`proto/openapi.yaml` documents the
/// same list; a test checks that the two agree).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorCode {
    /// 400: the body is not JSON (also for non-finite number literals).
    MalformedJson,
    /// 400: a body declared msgpack that is not msgpack.
    MalformedBody,
    /// 400: a bad environment name.
    InvalidName,
    /// 400: a gzip body that does not decode.
    InvalidEncoding,
    /// 400: a malformed `If-Match` / `If-None-Match`, a repeated condition header.
    InvalidHeader,
    /// 400: an unusable `Idempotency-Key` header.
    InvalidIdempotencyKey,
    /// 401: a missing or wrong bearer token.
    Unauthorized,
    /// 404: no such environment.
    EnvironmentNotFound,
    /// 404: no route for the path.
    NotFound,
    /// 405: the route exists, the method does not.
    MethodNotAllowed,
    /// 406: `Accept` names neither JSON nor msgpack (query and samples).
    NotAcceptable,
    /// 408: the body was not sent within `--body-timeout-ms`.
    BodyTimeout,
    /// 409: a query's `model_version` is no longer held.
    VersionGone,
    /// 409: the environment's first model is still training (`Prefer: respond-async`).
    EnvironmentTraining,
    /// 409: the environment is stored but could not be loaded (quarantined at start).
    EnvironmentQuarantined,
    /// 412: `If-Match` / `If-None-Match` does not hold; nothing stored.
    PreconditionFailed,
    /// 413: the body is over `--body-limit` (after decompression, and before it).
    BodyTooLarge,
    /// 413: the batch is over `--max-batch`.
    BatchTooLarge,
    /// 413: the estimated memory or geometry is over `--max-request-memory-mb` /
    /// `--max-distance-evaluations`.
    TooCostly,
    /// 414: the request URI is too long.
    UriTooLong,
    /// 415: the body's content type is not one the route reads.
    UnsupportedMediaType,
    /// 415: a `Content-Encoding` other than `gzip` / `identity`.
    UnsupportedEncoding,
    /// 422: wrong types, unknown or missing fields.
    InvalidBody,
    /// 422: an unusable spec.
    InvalidSpec,
    /// 422: an unusable obstacle (the message names its index).
    InvalidObstacle,
    /// 422: a query configuration of the wrong length or with a non-finite angle.
    InvalidConfiguration,
    /// 422: unusable samples.
    InvalidSamples,
    /// 422: a query option out of range (confidence, oracle_samples, threshold).
    InvalidArgument,
    /// 422: `exact` with an http oracle.
    UnsupportedByOracle,
    /// 422: the data make the kernel matrix singular.
    NumericalFailure,
    /// 422: an `Idempotency-Key` already used for another request on this environment.
    IdempotencyKeyReused,
    /// 422: the page's plan route found no path.
    NoPath,
    /// 431: too many or too large request headers.
    HeadersTooLarge,
    /// 500: anything else (a store failure, a panic); the cause is in the server log.
    Internal,
    /// 502: the oracle could not be reached.
    OracleUnavailable,
    /// 502: the oracle answered something unusable.
    OracleBadResponse,
    /// 503 (with `Retry-After`): load shedding.
    Overloaded,
    /// 503: the start-up rebuild has not finished.
    NotReady,
    /// 503: the server is shutting down (`/readyz` only).
    Draining,
    /// 503: a write while the database (`--store`) cannot be reached; nothing stored.
    StoreUnavailable,
    /// 503: a write kept meeting newer versions written by other replicas; nothing stored.
    WriteConflict,
    /// 503: a connection over `--max-connections` while every connection is busy.
    TooManyConnections,
    /// 504: the oracle did not answer in time.
    OracleTimeout,
    /// 504: the request took longer than `--request-timeout-ms` (a write: nothing stored).
    RequestTimeout,
    /// 507: the disk or `--max-store-mb` is full; nothing stored.
    StorageFull,
}

impl ErrorCode {
    /// Every code, in the order of their statuses.
    pub const ALL: [Self; 45] = [
        Self::MalformedJson,
        Self::MalformedBody,
        Self::InvalidName,
        Self::InvalidEncoding,
        Self::InvalidHeader,
        Self::InvalidIdempotencyKey,
        Self::Unauthorized,
        Self::EnvironmentNotFound,
        Self::NotFound,
        Self::MethodNotAllowed,
        Self::NotAcceptable,
        Self::BodyTimeout,
        Self::VersionGone,
        Self::EnvironmentTraining,
        Self::EnvironmentQuarantined,
        Self::PreconditionFailed,
        Self::BodyTooLarge,
        Self::BatchTooLarge,
        Self::TooCostly,
        Self::UriTooLong,
        Self::UnsupportedMediaType,
        Self::UnsupportedEncoding,
        Self::InvalidBody,
        Self::InvalidSpec,
        Self::InvalidObstacle,
        Self::InvalidConfiguration,
        Self::InvalidSamples,
        Self::InvalidArgument,
        Self::UnsupportedByOracle,
        Self::NumericalFailure,
        Self::IdempotencyKeyReused,
        Self::NoPath,
        Self::HeadersTooLarge,
        Self::Internal,
        Self::OracleUnavailable,
        Self::OracleBadResponse,
        Self::Overloaded,
        Self::NotReady,
        Self::Draining,
        Self::StoreUnavailable,
        Self::WriteConflict,
        Self::TooManyConnections,
        Self::OracleTimeout,
        Self::RequestTimeout,
        Self::StorageFull,
    ];

    /// The code as it travels: `snake_case`.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::MalformedJson => "malformed_json",
            Self::MalformedBody => "malformed_body",
            Self::InvalidName => "invalid_name",
            Self::InvalidEncoding => "invalid_encoding",
            Self::InvalidHeader => "invalid_header",
            Self::InvalidIdempotencyKey => "invalid_idempotency_key",
            Self::Unauthorized => "unauthorized",
            Self::EnvironmentNotFound => "environment_not_found",
            Self::NotFound => "not_found",
            Self::MethodNotAllowed => "method_not_allowed",
            Self::NotAcceptable => "not_acceptable",
            Self::BodyTimeout => "body_timeout",
            Self::VersionGone => "version_gone",
            Self::EnvironmentTraining => "environment_training",
            Self::EnvironmentQuarantined => "environment_quarantined",
            Self::PreconditionFailed => "precondition_failed",
            Self::BodyTooLarge => "body_too_large",
            Self::BatchTooLarge => "batch_too_large",
            Self::TooCostly => "too_costly",
            Self::UriTooLong => "uri_too_long",
            Self::UnsupportedMediaType => "unsupported_media_type",
            Self::UnsupportedEncoding => "unsupported_encoding",
            Self::InvalidBody => "invalid_body",
            Self::InvalidSpec => "invalid_spec",
            Self::InvalidObstacle => "invalid_obstacle",
            Self::InvalidConfiguration => "invalid_configuration",
            Self::InvalidSamples => "invalid_samples",
            Self::InvalidArgument => "invalid_argument",
            Self::UnsupportedByOracle => "unsupported_by_oracle",
            Self::NumericalFailure => "numerical_failure",
            Self::IdempotencyKeyReused => "idempotency_key_reused",
            Self::NoPath => "no_path",
            Self::HeadersTooLarge => "headers_too_large",
            Self::Internal => "internal",
            Self::OracleUnavailable => "oracle_unavailable",
            Self::OracleBadResponse => "oracle_bad_response",
            Self::Overloaded => "overloaded",
            Self::NotReady => "not_ready",
            Self::Draining => "draining",
            Self::StoreUnavailable => "store_unavailable",
            Self::WriteConflict => "write_conflict",
            Self::TooManyConnections => "too_many_connections",
            Self::OracleTimeout => "oracle_timeout",
            Self::RequestTimeout => "request_timeout",
            Self::StorageFull => "storage_full",
        }
    }

    /// The HTTP status the code is answered with.
    pub const fn status(self) -> u16 {
        match self {
            Self::MalformedJson
            | Self::MalformedBody
            | Self::InvalidName
            | Self::InvalidEncoding
            | Self::InvalidHeader
            | Self::InvalidIdempotencyKey => 400,
            Self::Unauthorized => 401,
            Self::EnvironmentNotFound | Self::NotFound => 404,
            Self::MethodNotAllowed => 405,
            Self::NotAcceptable => 406,
            Self::BodyTimeout => 408,
            Self::VersionGone | Self::EnvironmentTraining | Self::EnvironmentQuarantined => 409,
            Self::PreconditionFailed => 412,
            Self::BodyTooLarge | Self::BatchTooLarge | Self::TooCostly => 413,
            Self::UriTooLong => 414,
            Self::UnsupportedMediaType | Self::UnsupportedEncoding => 415,
            Self::InvalidBody
            | Self::InvalidSpec
            | Self::InvalidObstacle
            | Self::InvalidConfiguration
            | Self::InvalidSamples
            | Self::InvalidArgument
            | Self::UnsupportedByOracle
            | Self::NumericalFailure
            | Self::IdempotencyKeyReused
            | Self::NoPath => 422,
            Self::HeadersTooLarge => 431,
            Self::Internal => 500,
            Self::OracleUnavailable | Self::OracleBadResponse => 502,
            Self::Overloaded
            | Self::NotReady
            | Self::Draining
            | Self::StoreUnavailable
            | Self::WriteConflict
            | Self::TooManyConnections => 503,
            Self::OracleTimeout | Self::RequestTimeout => 504,
            Self::StorageFull => 507,
        }
    }

    /// The code of its `snake_case` name; `None` for a name the service does not answer.
    pub fn parse(code: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.as_str() == code)
    }
}

impl std::fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl ErrorDetail {
    /// The code, when it is one of [`ErrorCode`] (a newer server may answer others).
    pub fn known_code(&self) -> Option<ErrorCode> {
        ErrorCode::parse(&self.code)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_code_is_listed_once_and_parses_back() {
        let mut names: Vec<&str> = ErrorCode::ALL.iter().map(|c| c.as_str()).collect();
        for code in ErrorCode::ALL {
            assert_eq!(ErrorCode::parse(code.as_str()), Some(code));
            assert!((400..600).contains(&code.status()), "{code}");
        }
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), ErrorCode::ALL.len());
        assert_eq!(ErrorCode::parse("no_such_code"), None);
    }

    #[test]
    fn the_codes_are_the_ones_the_contract_documents() {
        // the Error schema's description in proto/openapi.yaml lists every code
        let document = include_str!("../../../proto/openapi.yaml");
        let start = document
            .find("A stable snake_case code:")
            .expect("the Error schema lists its codes");
        let end = start
            + document[start..]
                .find("message:")
                .expect("then the message");
        let listed = &document[start + "A stable snake_case code:".len()..end];
        // the codes, separated by commas, each perhaps followed by a remark in parentheses
        let mut depth = 0;
        let bare: String = listed
            .chars()
            .filter(|&c| {
                match c {
                    '(' => depth += 1,
                    ')' => depth -= 1,
                    _ => return depth == 0,
                }
                false
            })
            .collect();
        let mut documented: Vec<&str> = bare
            .split(|c: char| c == ',' || c == '.' || c.is_whitespace())
            .filter(|w| !w.is_empty())
            .collect();
        documented.sort_unstable();
        documented.dedup();
        let mut ours: Vec<&str> = ErrorCode::ALL.iter().map(|c| c.as_str()).collect();
        ours.sort_unstable();
        assert_eq!(documented, ours);
    }
}
