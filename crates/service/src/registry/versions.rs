//! The versions a name serves: the current one (swapped atomically) and the few before it that
//! queries may pin (`model_version`, [`RegistryOptions::pinned_versions`](super::RegistryOptions)).

use super::{Environment, Registry, RegistryError, Result, Slot};
use arc_swap::ArcSwap;
use std::sync::Arc;

impl Registry {
    /// The version of `name` a query asks for: the current one, or with `pinned`, that
    /// version while it is held (`VersionGone` once it is not).
    pub fn version(&self, name: &str, pinned: Option<u64>) -> Result<Arc<Environment>> {
        let current = self.served(name)?;
        let Some(wanted) = pinned else {
            return Ok(current);
        };
        if current.model_version == wanted {
            return Ok(current);
        }
        let history = self.history.lock().unwrap_or_else(|p| p.into_inner());
        let held = history.get(name);
        if let Some(found) = held.and_then(|h| h.iter().find(|e| e.model_version == wanted)) {
            return Ok(found.clone());
        }
        Err(RegistryError::VersionGone {
            requested: wanted,
            current: current.model_version,
            oldest: held
                .and_then(|h| h.front())
                .map_or(current.model_version, |e| e.model_version),
        })
    }

    pub(super) fn install(&self, environment: Arc<Environment>) {
        self.quarantine.release(&environment.name);
        let mut slots = self.slots.write().unwrap_or_else(|p| p.into_inner());
        let previous = match slots.get(&environment.name) {
            Some(slot) => Some(slot.swap(environment.clone())),
            None => {
                slots.insert(
                    environment.name.clone(),
                    Arc::new(ArcSwap::new(environment.clone())),
                );
                None
            }
        };
        drop(slots);
        self.remember(&environment, previous);
    }

    /// Keeps `previous` (replaced by `current`) for pinned queries, dropping the oldest beyond
    /// [`RegistryOptions::pinned_versions`]; the versions of an environment deleted and
    /// created again are not kept.
    pub(super) fn remember(&self, current: &Environment, previous: Option<Arc<Environment>>) {
        let mut history = self.history.lock().unwrap_or_else(|p| p.into_inner());
        let held = history.entry(current.name.clone()).or_default();
        held.retain(|e| {
            e.created_at_ms == current.created_at_ms && e.model_version < current.model_version
        });
        if let Some(previous) = previous.filter(|p| {
            p.created_at_ms == current.created_at_ms && p.model_version < current.model_version
        }) {
            held.push_back(previous);
        }
        while held.len() >= self.options.pinned_versions.max(1) {
            held.pop_front();
        }
    }

    /// Stops serving `name`: its slot and the versions held for it.
    pub(super) fn forget_served(&self, name: &str) -> Option<Slot> {
        self.history
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(name);
        self.slots
            .write()
            .unwrap_or_else(|p| p.into_inner())
            .remove(name)
    }
}
