//! `Prefer: respond-async` on `PUT` and how an accepted training shows in the state (see
//! [`crate::registry::pending`]).

use super::error::registry_code;
use crate::registry::pending::{Accepted, Training, TrainingOutcome};
use crate::registry::rfc3339;
use axum::http::{HeaderMap, HeaderName, HeaderValue};
use clearance_api::error::ErrorDetail;
use clearance_api::state::{EnvironmentState, EnvironmentStatus, TrainingProgress, TrainingState};

/// The `Preference-Applied` header of a 202.
pub const PREFERENCE_APPLIED: HeaderName = HeaderName::from_static("preference-applied");

/// The value of [`PREFERENCE_APPLIED`].
pub fn respond_async() -> HeaderValue {
    HeaderValue::from_static("respond-async")
}

/// Whether the request asks `Prefer: respond-async` (RFC 7240: comma-separated preferences,
/// in any number of `Prefer` headers, names case-insensitive, parameters after `;`).
pub fn wants_async(headers: &HeaderMap) -> bool {
    headers
        .get_all("prefer")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|p| {
            p.split(';')
                .next()
                .unwrap_or("")
                .trim()
                .eq_ignore_ascii_case("respond-async")
        })
}

/// The progress shown for a training.
pub fn progress(training: &Training) -> TrainingProgress {
    TrainingProgress {
        accepted_at: rfc3339(training.accepted_at_ms),
        queued: matches!(training.outcome, TrainingOutcome::Queued),
        error: match &training.outcome {
            TrainingOutcome::Queued | TrainingOutcome::Running => None,
            TrainingOutcome::Failed(e) => Some(ErrorDetail {
                code: registry_code(e).as_str().to_string(),
                message: e.to_string(),
            }),
        },
    }
}

fn status(training: &Training) -> EnvironmentStatus {
    match training.outcome {
        TrainingOutcome::Queued | TrainingOutcome::Running => EnvironmentStatus::Training,
        TrainingOutcome::Failed(_) => EnvironmentStatus::Failed,
    }
}

/// The state of a name no version of which serves, from its training.
pub fn training_state(name: &str, training: &Training) -> TrainingState {
    TrainingState {
        name: name.to_string(),
        status: status(training),
        training: progress(training),
        spec: (*training.spec).clone(),
    }
}

/// The answer of an accepted `PUT` (202).
pub fn accepted_state(accepted: &Accepted) -> TrainingState {
    TrainingState {
        name: accepted.name.clone(),
        status: EnvironmentStatus::Training,
        training: TrainingProgress {
            accepted_at: rfc3339(accepted.accepted_at_ms),
            queued: true,
            error: None,
        },
        spec: (*accepted.spec).clone(),
    }
}

/// A served version's state with the replacement that trains (or failed) beside it.
pub fn with_training(mut state: EnvironmentState, training: Option<&Training>) -> EnvironmentState {
    if let Some(t) = training {
        state.status = status(t);
        state.training = Some(progress(t));
    }
    state
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_preference() {
        let mut h = HeaderMap::new();
        assert!(!wants_async(&h));
        h.append("prefer", HeaderValue::from_static("return=minimal"));
        assert!(!wants_async(&h));
        h.append("prefer", HeaderValue::from_static("wait=10, Respond-Async"));
        assert!(wants_async(&h));
        let mut one = HeaderMap::new();
        one.insert("prefer", HeaderValue::from_static("respond-async; x=1"));
        assert!(wants_async(&one));
    }
}
