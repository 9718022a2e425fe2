//! When a [`Client`](super::Client) sends a request again: the Python client's policy.
//!
//! A request is sent again, after an exponential back-off with jitter that waits at least the
//! answer's `Retry-After`, up to [`RetryPolicy::retries`] times, when the service answers 503
//! (`overloaded`, `not_ready`, `store_unavailable`, ...: it did no work) or the connection
//! fails before an answer. Queries and reads change nothing stored, so that is always safe;
//! every write (`PUT`, `DELETE`, `POST .../samples`) carries an `Idempotency-Key` (random, the
//! same for all its tries), so it is safe too: the service applies it once and answers a retry
//! of a write it already applied with the first answer. A write is also sent again after a 504
//! `request_timeout` (the service stored nothing) and after the client's own timeout (the
//! retry waits for the first try's outcome); a query is not, after waiting its full timeout.
//!
//! (backon 1.7's blocking retries cannot take a delay from the error, which `Retry-After`
//! needs, so this is a loop of its own.)

use super::ClientError;
use std::hash::{BuildHasher, Hasher};
use std::time::Duration;

/// How often and how long a [`Client`](super::Client) retries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RetryPolicy {
    /// How many times a request may be sent again (0: never).
    pub retries: u32,
    /// The first retry's delay; it doubles with every retry.
    pub backoff: Duration,
    /// The longest delay between two tries (also the most of a `Retry-After` honoured).
    pub max_backoff: Duration,
}

impl Default for RetryPolicy {
    /// Three retries, from 100 ms, at most 5 s apart (the Python client's defaults).
    fn default() -> Self {
        Self {
            retries: 3,
            backoff: Duration::from_millis(100),
            max_backoff: Duration::from_secs(5),
        }
    }
}

impl RetryPolicy {
    /// Never retry.
    pub const NONE: RetryPolicy = RetryPolicy {
        retries: 0,
        backoff: Duration::ZERO,
        max_backoff: Duration::ZERO,
    };

    /// The wait before retry number `attempt` (from 0): `backoff x 2^attempt`, at most
    /// `max_backoff`, scaled by a random factor in `[1/2, 1]` (clients refused together come
    /// back apart), and at least `retry_after` (itself at most `max_backoff`).
    pub fn delay(&self, attempt: u32, retry_after: Option<Duration>) -> Duration {
        let doubled = self.backoff.saturating_mul(1u32 << attempt.min(20));
        let capped = doubled.min(self.max_backoff);
        let unit = (random_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let jittered = capped.mul_f64(0.5 + unit / 2.0);
        match retry_after {
            Some(r) => jittered.max(r.min(self.max_backoff)),
            None => jittered,
        }
    }
}

/// What kind of request is sent again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Kind {
    /// A read or a query: stores nothing.
    Safe,
    /// A write with an `Idempotency-Key`.
    Keyed,
}

/// Whether `error` may be answered by sending the request again.
pub(super) fn retryable(kind: Kind, error: &ClientError) -> bool {
    match error {
        ClientError::Api { status: 503, .. } => true,
        ClientError::Api {
            status: 504, code, ..
        } => kind == Kind::Keyed && code == "request_timeout",
        // after the full timeout only a keyed write is sent again (its retry answers the
        // first try's outcome); any other failure of the connection, always
        ClientError::Unreachable { source, .. } => {
            kind == Kind::Keyed || !matches!(**source, ureq::Error::Timeout(_))
        }
        ClientError::Api { .. }
        | ClientError::InvalidArgument(_)
        | ClientError::BadAnswer { .. } => false,
    }
}

/// 64 random bits (the standard library's per-process random hash keys, fresh per call).
fn random_u64() -> u64 {
    let mut hasher = std::collections::hash_map::RandomState::new().build_hasher();
    hasher.write_u64(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64),
    );
    hasher.finish()
}

/// A fresh `Idempotency-Key`: 128 random bits in hex.
pub(super) fn idempotency_key() -> String {
    format!("{:016x}{:016x}", random_u64(), random_u64())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delays_double_are_capped_jittered_and_honour_retry_after() {
        let p = RetryPolicy::default();
        for attempt in 0..8 {
            let d = p.delay(attempt, None);
            let full = Duration::from_millis(100 << attempt).min(p.max_backoff);
            assert!(d >= full / 2 && d <= full, "{attempt}: {d:?}");
        }
        assert!(p.delay(0, Some(Duration::from_secs(1))) >= Duration::from_secs(1));
        assert_eq!(p.delay(0, Some(Duration::from_secs(60))), p.max_backoff);
        assert_ne!(idempotency_key(), idempotency_key());
        assert_eq!(idempotency_key().len(), 32);
    }

    #[test]
    fn what_is_sent_again() {
        let api = |status: u16, code: &str| ClientError::Api {
            url: "u".into(),
            status,
            code: code.into(),
            message: String::new(),
            retry_after: None,
        };
        assert!(retryable(Kind::Safe, &api(503, "overloaded")));
        assert!(retryable(Kind::Keyed, &api(503, "store_unavailable")));
        assert!(retryable(Kind::Keyed, &api(504, "request_timeout")));
        assert!(!retryable(Kind::Safe, &api(504, "request_timeout")));
        assert!(!retryable(Kind::Keyed, &api(504, "oracle_timeout")));
        for status in [400, 404, 409, 412, 422, 500] {
            assert!(!retryable(Kind::Keyed, &api(status, "x")), "{status}");
        }
    }
}
