//! The registry's one error type and its conversions.

use crate::store::StoreError;
use clearance_api::names::InvalidName;
use clearance_api::spec::SpecError;
use clearance_core::error::OracleError;
use thiserror::Error;

/// Everything an operation on the registry can fail with. Variants up to `BatchTooLarge` are
/// the client's mistakes; `Oracle` is the sensor's failure; `Store` and `Internal` are ours.
#[derive(Debug, Error)]
pub enum RegistryError {
    /// No environment of that name.
    #[error("environment {0:?} not found")]
    NotFound(String),
    /// The name breaks the naming rule.
    #[error(transparent)]
    InvalidName(#[from] InvalidName),
    /// The spec is unusable (its shape, the robot, an obstacle, the oracle, model or training
    /// section).
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// A query configuration has the wrong length or a non-finite angle.
    #[error("{0}")]
    InvalidConfiguration(String),
    /// Uploaded samples are unusable.
    #[error("invalid samples: {0}")]
    InvalidSamples(String),
    /// A query option is outside its domain.
    #[error("{0}")]
    InvalidArgument(String),
    /// The request asks something the environment's oracle cannot do.
    #[error("{0}")]
    Unsupported(String),
    /// The data given make the kernel matrix numerically singular.
    #[error("the model cannot be fitted to these data: {0}")]
    Numerical(String),
    /// More configurations than the configured maximum.
    #[error("{got} configurations in one request; the maximum is {max}")]
    BatchTooLarge {
        /// How many were sent.
        got: usize,
        /// The maximum.
        max: usize,
    },
    /// The request's estimated memory or geometric work is over this server's budget
    /// ([`admission`](super::admission)); nothing was done.
    #[error("too costly: {0}")]
    TooCostly(String),
    /// The environment is stored but its stored state could not be read or rebuilt at start;
    /// it is not served until it is replaced (`PUT`) or deleted.
    #[error("environment {name:?} is quarantined: its stored state could not be loaded ({reason}); PUT it again or DELETE it")]
    Quarantined {
        /// The environment.
        name: String,
        /// Why it could not be loaded.
        reason: String,
    },
    /// `If-Match` / `If-None-Match` does not hold over the environment's current version:
    /// nothing was written.
    #[error("precondition failed: {0}")]
    PreconditionFailed(String),
    /// The `Idempotency-Key` was already used for another request on this environment.
    #[error("Idempotency-Key {0:?} was already used for a different request on this environment; use a new key for a new request")]
    IdempotencyKeyReused(String),
    /// The `Idempotency-Key` header is unusable.
    #[error("{0}")]
    InvalidIdempotencyKey(String),
    /// The query named a model version this server no longer holds (or never held).
    #[error("model version {requested} is not held (the current version is {current}; versions {oldest}..={current} are held)")]
    VersionGone {
        /// The version asked for.
        requested: u64,
        /// The current version.
        current: u64,
        /// The oldest version still held.
        oldest: u64,
    },
    /// The distance sensor failed.
    #[error(transparent)]
    Oracle(OracleError),
    /// The environment's first model is still training (`PUT` with `Prefer: respond-async`).
    #[error("environment {0:?} is training its first model; GET it for progress")]
    Training(String),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The write passed its deadline (or its caller went away) before it committed:
    /// nothing was stored.
    #[error("the request took longer than the server's timeout; nothing was stored")]
    TimedOut,
    /// A bug or a crashed worker.
    #[error("internal error: {0}")]
    Internal(String),
}

/// Shorthand for registry results.
pub type Result<T, E = RegistryError> = std::result::Result<T, E>;

impl From<OracleError> for RegistryError {
    fn from(e: OracleError) -> Self {
        match e {
            OracleError::Unsupported(m) => RegistryError::Unsupported(m),
            e => RegistryError::Oracle(e),
        }
    }
}
