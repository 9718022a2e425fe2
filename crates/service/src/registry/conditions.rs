//! What a write asks besides its content: an idempotency key (a retry learns the first
//! attempt's outcome instead of applying twice) and preconditions on the environment's entity
//! tag (`If-Match`, `If-None-Match: *`), so that two clients cannot overwrite each other's
//! change unknowingly.
//!
//! Both are decided under the name's write lock, before any work: a receipt already stored
//! for the key answers the write (when the request is the same) or refuses it (when it is
//! not); a precondition that does not hold refuses it. The receipt of a write that goes ahead
//! is stored in the write's own transaction ([`crate::store::receipt`]).

use super::{Environment, RegistryError, Result};
use crate::store::{now_ms, Receipt, StoreError, StoredVersion};

/// A write's idempotency key and the fingerprint of its request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Idempotency {
    /// The client's `Idempotency-Key` (checked by [`crate::store::receipt::check_key`]).
    pub key: String,
    /// [`Receipt::fingerprint`] of the request.
    pub fingerprint: [u8; 32],
}

/// An `If-Match` precondition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum IfMatch {
    /// `*`: the environment exists.
    Any,
    /// The environment's current entity tag is one of these (quoted, as sent).
    Tags(Vec<String>),
}

/// What a write asks besides its content. The default asks nothing.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WriteConditions {
    /// Answer a retry with the first attempt's outcome.
    pub idempotency: Option<Idempotency>,
    /// Write only over this entity tag.
    pub if_match: Option<IfMatch>,
    /// `If-None-Match: *`: write only when the environment does not exist (create, never
    /// replace).
    pub if_none_match_any: bool,
}

/// The outcome of a write that carried conditions.
#[derive(Debug)]
pub enum Written<T> {
    /// The write was applied now.
    Done(T),
    /// The key's first attempt was applied before: its stored answer.
    Replayed(Receipt),
}

/// The strong entity tag of an environment version: its creation time and model version (a
/// deleted and recreated environment starts at version 1 again with another creation time).
pub fn entity_tag(created_at_ms: i64, model_version: u64) -> String {
    format!("\"{created_at_ms:x}-{model_version}\"")
}

impl Environment {
    /// The entity tag of this version (`ETag`).
    pub fn entity_tag(&self) -> String {
        entity_tag(self.created_at_ms, self.model_version)
    }
}

impl WriteConditions {
    /// Whether the preconditions hold over the environment's current entity tag (`None`: the
    /// environment does not exist); `PreconditionFailed` otherwise.
    pub fn check(&self, current: Option<&str>) -> Result<()> {
        if self.if_none_match_any {
            if let Some(tag) = current {
                return Err(RegistryError::PreconditionFailed(format!(
                    "If-None-Match: * but the environment exists (ETag {tag})"
                )));
            }
        }
        match (&self.if_match, current) {
            (None, _) | (Some(IfMatch::Any), Some(_)) => Ok(()),
            (Some(IfMatch::Tags(tags)), Some(tag)) if tags.iter().any(|t| t == tag) => Ok(()),
            (Some(_), None) => Err(RegistryError::PreconditionFailed(
                "If-Match was given but the environment does not exist".into(),
            )),
            (Some(_), Some(tag)) => Err(RegistryError::PreconditionFailed(format!(
                "If-Match does not match the environment's current ETag {tag}"
            ))),
        }
    }

    /// [`WriteConditions::check`] over an environment version.
    pub fn check_environment(&self, current: Option<&Environment>) -> Result<()> {
        self.check(current.map(Environment::entity_tag).as_deref())
    }

    /// [`WriteConditions::check`] over what a shared store holds (after a write was refused
    /// as stale).
    pub fn check_stored(&self, stored: Option<&StoredVersion>) -> Result<()> {
        let tag = stored.map(|s| entity_tag(s.created_at_ms, s.model_version));
        self.check(tag.as_deref())
    }

    /// Whether a write refused as stale may be built again over the store's version: always
    /// without preconditions; with them, only when they hold over what is stored.
    pub fn asks_version(&self) -> bool {
        self.if_match.is_some() || self.if_none_match_any
    }

    /// The receipt of this write for `environment`, answering `status` and `body`; `None`
    /// without a key.
    pub fn receipt(&self, environment: &str, status: u16, body: Vec<u8>) -> Option<Receipt> {
        self.idempotency.as_ref().map(|i| Receipt {
            environment: environment.to_string(),
            key: i.key.clone(),
            fingerprint: i.fingerprint,
            status,
            body,
            created_at_ms: now_ms(),
        })
    }

    /// What a stored receipt of this write's key means: the answer to replay when it is the
    /// same request, 422 `idempotency_key_reused` when it is another.
    pub fn replay(&self, stored: Receipt) -> Result<Receipt> {
        match &self.idempotency {
            Some(i) if i.fingerprint == stored.fingerprint => Ok(stored),
            _ => Err(RegistryError::IdempotencyKeyReused(stored.key)),
        }
    }

    /// A write's outcome: a key recorded by a concurrent attempt (another replica), which the
    /// store refused, is answered like one found before the write.
    pub fn finish<T>(&self, outcome: Result<T>) -> Result<Written<T>> {
        match outcome {
            Ok(done) => Ok(Written::Done(done)),
            Err(RegistryError::Store(StoreError::Receipted(stored))) => {
                self.replay(*stored).map(Written::Replayed)
            }
            Err(e) => Err(e),
        }
    }
}

/// The JSON body of an environment's state, as answered and as kept in receipts.
pub fn state_body(environment: &Environment) -> Vec<u8> {
    serde_json::to_vec(&environment.state()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tags(t: &[&str]) -> WriteConditions {
        WriteConditions {
            if_match: Some(IfMatch::Tags(t.iter().map(|s| s.to_string()).collect())),
            ..WriteConditions::default()
        }
    }

    #[test]
    fn preconditions() {
        let none = WriteConditions::default();
        assert!(none.check(None).is_ok() && none.check(Some("\"a\"")).is_ok());
        let any = WriteConditions {
            if_match: Some(IfMatch::Any),
            ..WriteConditions::default()
        };
        assert!(any.check(Some("\"a\"")).is_ok());
        assert!(matches!(
            any.check(None),
            Err(RegistryError::PreconditionFailed(_))
        ));
        assert!(tags(&["\"b\"", "\"a\""]).check(Some("\"a\"")).is_ok());
        assert!(tags(&["\"b\""]).check(Some("\"a\"")).is_err());
        assert!(tags(&["\"a\""]).check(None).is_err());
        let create_only = WriteConditions {
            if_none_match_any: true,
            ..WriteConditions::default()
        };
        assert!(create_only.check(None).is_ok());
        assert!(create_only.check(Some("\"a\"")).is_err());
    }

    #[test]
    fn tags_change_with_version_and_creation() {
        assert_ne!(entity_tag(1, 2), entity_tag(1, 3));
        assert_ne!(entity_tag(1, 1), entity_tag(2, 1));
        assert!(entity_tag(1, 1).starts_with('"') && entity_tag(1, 1).ends_with('"'));
    }

    #[test]
    fn replays_only_the_same_request() {
        let conditions = WriteConditions {
            idempotency: Some(Idempotency {
                key: "k".into(),
                fingerprint: [1; 32],
            }),
            ..WriteConditions::default()
        };
        let stored = conditions.receipt("e", 201, b"{}".to_vec()).unwrap();
        assert_eq!(conditions.replay(stored.clone()).unwrap(), stored);
        let other = Receipt {
            fingerprint: [2; 32],
            ..stored
        };
        assert!(matches!(
            conditions.replay(other),
            Err(RegistryError::IdempotencyKeyReused(_))
        ));
    }
}
