//! Environments quarantined at start: stored, but their stored state could not be read back or
//! rebuilt (a corrupt row, a spec this version refuses). One such environment must not keep the
//! server from serving the others: it is held here with the reason, listed by
//! `GET /v1/environments` and `/metrics`, and every request to it is answered 409
//! `environment_quarantined` with the reason until it is replaced (`PUT`) or deleted.

use super::RegistryError;
use std::collections::BTreeMap;
use std::sync::RwLock;

/// The quarantined environments by name, with why.
#[derive(Debug, Default)]
pub struct Quarantine {
    held: RwLock<BTreeMap<String, String>>,
}

impl Quarantine {
    /// Holds `name` with `reason`.
    pub(super) fn hold(&self, name: &str, reason: &str) {
        let mut held = self.held.write().unwrap_or_else(|p| p.into_inner());
        held.insert(name.to_string(), reason.to_string());
    }

    /// Releases `name` (it was replaced or deleted).
    pub(super) fn release(&self, name: &str) {
        let mut held = self.held.write().unwrap_or_else(|p| p.into_inner());
        held.remove(name);
    }

    /// Why `name` is quarantined, when it is.
    pub fn reason(&self, name: &str) -> Option<String> {
        let held = self.held.read().unwrap_or_else(|p| p.into_inner());
        held.get(name).cloned()
    }

    /// Every quarantined environment as `(name, reason)`, by name.
    pub fn list(&self) -> Vec<(String, String)> {
        let held = self.held.read().unwrap_or_else(|p| p.into_inner());
        held.iter().map(|(n, r)| (n.clone(), r.clone())).collect()
    }

    /// The error for a name that is not served: `Quarantined` when it is held, else
    /// `NotFound`.
    pub(super) fn missing(&self, name: &str) -> RegistryError {
        match self.reason(name) {
            Some(reason) => RegistryError::Quarantined {
                name: name.to_string(),
                reason,
            },
            None => RegistryError::NotFound(name.to_string()),
        }
    }
}
