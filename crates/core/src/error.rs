//! The modelling core's error type. Nothing here knows about HTTP; the server maps each variant
//! to a status in one place.

use thiserror::Error;

/// Everything that can go wrong in the modelling core.
///
/// Errors caused by the caller's data (`Invalid*`) are distinguished from numerical failures
/// (`NotPositiveDefinite`) and from sensor failures (`Oracle`), so that a transport layer can
/// answer a client mistake with a 4xx and an oracle outage with a 502/504.
#[derive(Debug, Error)]
pub enum CoreError {
    /// The robot description is unusable (no links, a non-positive length, bad joint limits).
    #[error("invalid robot: {0}")]
    InvalidRobot(String),
    /// An obstacle polygon is unusable; `index` is its position in the obstacle list.
    #[error("obstacle {index}: {reason}")]
    InvalidObstacle {
        /// Position of the obstacle in the list given by the caller (0-based).
        index: usize,
        /// Why it was refused (non-convex, degenerate, too few vertices, not finite).
        reason: String,
    },
    /// A configuration has the wrong number of joints or a non-finite angle.
    #[error("invalid configuration: {0}")]
    InvalidConfiguration(String),
    /// Hyperparameters outside their domain (non-positive gamma, amplitude or noise, non-finite).
    #[error("invalid hyperparameters: {0}")]
    InvalidHyperparameters(String),
    /// Training data that cannot be used (mismatched lengths, non-finite distances).
    #[error("invalid training data: {0}")]
    InvalidTrainingData(String),
    /// An argument outside its domain (a confidence outside (0, 1), zero oracle samples, ...).
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// The kernel matrix stayed non positive definite after the largest jitter was added.
    #[error("kernel matrix is not positive definite even with jitter {jitter:e}")]
    NotPositiveDefinite {
        /// The largest diagonal jitter that was tried.
        jitter: f64,
    },
    /// The distance sensor failed.
    #[error(transparent)]
    Oracle(#[from] OracleError),
    /// The caller cancelled the computation ([`Cancel`](crate::cancel::Cancel)).
    #[error("cancelled")]
    Cancelled,
}

/// A failure of a distance oracle (sensor).
#[derive(Debug, Error, Clone, PartialEq)]
pub enum OracleError {
    /// The sensor did not answer in time.
    #[error("oracle timed out: {0}")]
    Timeout(String),
    /// The sensor could not be reached or answered with an error.
    #[error("oracle unavailable: {0}")]
    Unavailable(String),
    /// The sensor answered something that is not a valid reading.
    #[error("oracle gave an invalid answer: {0}")]
    BadResponse(String),
    /// The request needs something this oracle cannot give (exact distances from a remote sensor).
    #[error("not supported by this oracle: {0}")]
    Unsupported(String),
}

/// Shorthand for results of the modelling core.
pub type Result<T, E = CoreError> = std::result::Result<T, E>;
