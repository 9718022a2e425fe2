//! Receipts of idempotent writes: the answer a write gave, stored with the write itself.
//!
//! A write that carries an `Idempotency-Key` is committed together with its [`Receipt`] (the
//! key, a fingerprint of the request and the answer's status and body) in one transaction, so
//! that the key is recorded exactly when the write is. A later write to the same environment
//! with the same key is refused by the store before it writes anything
//! ([`StoreError::Receipted`](super::StoreError::Receipted), carrying the stored receipt): the
//! registry answers the stored result again when the fingerprint matches, and 422 when the
//! key was used for another request. Keys are scoped to one environment and kept for
//! [`RECEIPT_WINDOW_MS`]; every receipted write removes the receipts older than that.

use sha2::{Digest, Sha256};

/// How long a receipt is kept: a retry within this window after the first attempt learns its
/// outcome; a key reused after it is a new request.
pub const RECEIPT_WINDOW_MS: i64 = 24 * 60 * 60 * 1000;

/// The longest accepted idempotency key, in bytes.
pub const MAX_KEY_LEN: usize = 255;

/// The recorded outcome of one idempotent write.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Receipt {
    /// The environment written.
    pub environment: String,
    /// The client's `Idempotency-Key`.
    pub key: String,
    /// SHA-256 of the request (method, route and decoded body): the same key with another
    /// request is refused.
    pub fingerprint: [u8; 32],
    /// The HTTP status answered.
    pub status: u16,
    /// The body answered (JSON; empty for a 204).
    pub body: Vec<u8>,
    /// When the write committed, unix ms.
    pub created_at_ms: i64,
}

impl Receipt {
    /// The fingerprint of a request: `operation` (e.g. `"PUT"`, `"samples"`) and the parts
    /// that identify its content, each length-prefixed so that no two lists collide.
    pub fn fingerprint(operation: &str, parts: &[&[u8]]) -> [u8; 32] {
        let mut hash = Sha256::new();
        for part in std::iter::once(operation.as_bytes()).chain(parts.iter().copied()) {
            hash.update((part.len() as u64).to_le_bytes());
            hash.update(part);
        }
        hash.finalize().into()
    }

    /// Whether the receipt is older than the window at `now_ms` (then it is removed and its
    /// key is free).
    pub fn expired(&self, now_ms: i64) -> bool {
        self.created_at_ms < now_ms - RECEIPT_WINDOW_MS
    }

    /// The receipt of `key` on `environment` from its stored columns, as both stores read
    /// them; `None` when it is older than the window.
    pub(super) fn from_columns(
        environment: &str,
        key: &str,
        fingerprint: Vec<u8>,
        status: i64,
        body: Vec<u8>,
        created_at_ms: i64,
    ) -> super::Result<Option<Self>> {
        use super::StoreError;
        let receipt = Receipt {
            environment: environment.to_string(),
            key: key.to_string(),
            fingerprint: fingerprint
                .try_into()
                .map_err(|_| StoreError::Corrupt(format!("receipt {key:?}: bad fingerprint")))?,
            status: u16::try_from(status)
                .map_err(|_| StoreError::Corrupt(format!("receipt {key:?}: bad status")))?,
            body,
            created_at_ms,
        };
        Ok((!receipt.expired(super::now_ms())).then_some(receipt))
    }
}

/// Checks an `Idempotency-Key`: 1 to [`MAX_KEY_LEN`] visible ASCII characters.
pub fn check_key(key: &str) -> Result<(), String> {
    if key.is_empty() || key.len() > MAX_KEY_LEN {
        return Err(format!(
            "Idempotency-Key must have 1 to {MAX_KEY_LEN} characters, got {}",
            key.len()
        ));
    }
    if !key.bytes().all(|b| b.is_ascii_graphic()) {
        return Err("Idempotency-Key must be visible ASCII characters (no spaces)".into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fingerprints_tell_requests_apart() {
        let a = Receipt::fingerprint("PUT", &[b"paper", b"{}"]);
        assert_eq!(a, Receipt::fingerprint("PUT", &[b"paper", b"{}"]));
        assert_ne!(a, Receipt::fingerprint("PUT", &[b"paper{", b"}"]));
        assert_ne!(a, Receipt::fingerprint("DELETE", &[b"paper", b"{}"]));
    }

    #[test]
    fn keys() {
        assert!(check_key("a1-b2_c3").is_ok());
        assert!(check_key("").is_err());
        assert!(check_key("with space").is_err());
        assert!(check_key("é").is_err());
        assert!(check_key(&"k".repeat(MAX_KEY_LEN)).is_ok());
        assert!(check_key(&"k".repeat(MAX_KEY_LEN + 1)).is_err());
    }

    #[test]
    fn window() {
        let r = Receipt {
            environment: "e".into(),
            key: "k".into(),
            fingerprint: [0; 32],
            status: 200,
            body: vec![],
            created_at_ms: 1_000,
        };
        assert!(!r.expired(1_000 + RECEIPT_WINDOW_MS));
        assert!(r.expired(1_001 + RECEIPT_WINDOW_MS));
    }
}
