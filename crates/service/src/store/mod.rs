//! Durable storage of environments: their spec, the trained state of their current model
//! version and their training samples.
//!
//! [`Store`] is the interface the registry writes through; [`SqliteStore`] (one SQLite file in
//! the data directory) is the embedded default. Every write is one transaction and is
//! acknowledged only after it is durable: either all of it is stored or none.
//!
//! What a restart needs to serve exactly the model that was served is the spec, the samples in
//! order with the append segment each belongs to, and the [`ModelState`]: for a GP the kernel,
//! hyperparameters and calibration (the factor is rebuilt by replaying one append per segment,
//! which gives the same Cholesky factor bit for bit); for a workspace field its snapshot
//! (coefficients and calibration, restored without a fit). Floats are stored bit-exactly.

mod sqlite;

pub use sqlite::{SqliteStore, DATABASE_FILE, SCHEMA_VERSION};

use clearance_core::calibration::Calibration;
use clearance_core::field::FieldSnapshot;
use clearance_core::gp::Hyperparameters;
use clearance_core::kernel::KernelKind;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::{SystemTime, UNIX_EPOCH};
use thiserror::Error;

/// A failure of the store.
#[derive(Debug, Error)]
pub enum StoreError {
    /// The data directory could not be created.
    #[error("cannot create data directory {path}: {source}")]
    Directory {
        /// The directory.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// SQLite refused an operation.
    #[error("sqlite: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// The store holds something this version cannot read.
    #[error("corrupt store: {0}")]
    Corrupt(String),
    /// The environment does not exist.
    #[error("environment {0:?} is not in the store")]
    NotFound(String),
    /// The disk (or the store's size limit, `--max-store-mb`) is full: nothing of the write
    /// was stored.
    #[error("the store is full: {0}")]
    Full(String),
}

/// Shorthand for store results.
pub type Result<T, E = StoreError> = std::result::Result<T, E>;

/// The trained state of a model version besides its samples: what a restart needs to rebuild
/// the very model that was served.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ModelState {
    /// A GP: rebuilt by replaying the stored append segments with these.
    Gp {
        /// The kernel.
        kernel: KernelKind,
        /// The hyperparameters in use.
        hyperparameters: Hyperparameters,
        /// The calibration of the lower bound.
        calibration: Calibration,
    },
    /// A workspace field: its coefficients, settings and conformal calibration, restored
    /// as they are (no fit).
    Field {
        /// Everything but the samples.
        snapshot: Box<FieldSnapshot>,
    },
}

impl ModelState {
    /// The state as stored: MessagePack, floats as their exact binary64 values.
    pub fn encode(&self) -> Result<Vec<u8>> {
        rmp_serde::to_vec_named(self).map_err(|e| StoreError::Corrupt(format!("model state: {e}")))
    }

    /// The state from its stored bytes.
    pub fn decode(bytes: &[u8]) -> Result<Self> {
        rmp_serde::from_slice(bytes).map_err(|e| StoreError::Corrupt(format!("model state: {e}")))
    }
}

/// Everything about an environment except its samples.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvironmentRecord {
    /// Unique name.
    pub name: String,
    /// The spec JSON as given by the client.
    pub spec: String,
    /// The trained state of the current model version.
    pub state: ModelState,
    /// Version of the current model (1 for a new environment).
    pub model_version: u64,
    /// The training set keeps at most this many (most recent) samples.
    pub max_samples: usize,
    /// Creation time, unix milliseconds.
    pub created_at_ms: i64,
    /// Time of the last change, unix milliseconds.
    pub updated_at_ms: i64,
}

/// An environment with its training samples, oldest first.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredEnvironment {
    /// The environment.
    pub record: EnvironmentRecord,
    /// Training configurations, oldest first.
    pub configurations: Vec<Vec<f64>>,
    /// Training distances, one per configuration.
    pub distances: Vec<f64>,
    /// Lengths of the append segments, oldest first (they sum to the number of samples).
    pub segments: Vec<usize>,
}

/// The model state written together with appended samples.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelUpdate {
    /// The new model version.
    pub model_version: u64,
    /// The trained state of the new version.
    pub state: ModelState,
    /// Time of the change, unix milliseconds.
    pub updated_at_ms: i64,
    /// The new model was built in one pass over all kept samples (oldest dropped, or a refit)
    /// rather than by appending to the old one: the kept samples become one segment.
    pub refactorised: bool,
}

/// The current time in unix milliseconds.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

/// Durable storage of environments. Methods block: call them from blocking threads, not from
/// async workers. Every write is one transaction, durable when it returns `Ok`.
pub trait Store: Send + Sync + std::fmt::Debug {
    /// Every stored environment with its samples, by name.
    fn load_all(&self) -> Result<Vec<StoredEnvironment>>;

    /// Every stored environment, each read on its own: one that cannot be read is returned as
    /// an error beside its name, and the others are still read. `Err` only when the store
    /// itself cannot be read. The default reads them all at once with [`Store::load_all`].
    fn load_each(&self) -> Result<Vec<(String, Result<StoredEnvironment>)>> {
        Ok(self
            .load_all()?
            .into_iter()
            .map(|s| (s.record.name.clone(), Ok(s)))
            .collect())
    }

    /// One environment with its samples.
    fn load(&self, name: &str) -> Result<Option<StoredEnvironment>>;

    /// Creates or replaces an environment: its record and its whole training set (one
    /// segment). A replaced environment keeps its stored creation time.
    fn put_environment(
        &self,
        record: &EnvironmentRecord,
        configurations: &[Vec<f64>],
        distances: &[f64],
    ) -> Result<()>;

    /// Appends samples as one segment, drops the oldest so that at most `keep_at_most` remain,
    /// and writes the new model state.
    fn append_samples(
        &self,
        name: &str,
        configurations: &[Vec<f64>],
        distances: &[f64],
        keep_at_most: usize,
        update: &ModelUpdate,
    ) -> Result<()>;

    /// Removes an environment and all its samples; `false` when it did not exist.
    fn delete_environment(&self, name: &str) -> Result<bool>;

    /// Number of stored samples of an environment.
    fn sample_count(&self, name: &str) -> Result<usize>;

    /// Where the store keeps its data, for logs.
    fn location(&self) -> String;
}

/// Checks that there is one distance per configuration.
fn check_lengths(configurations: &[Vec<f64>], distances: &[f64]) -> Result<()> {
    if configurations.len() != distances.len() {
        return Err(StoreError::Corrupt(format!(
            "{} configurations but {} distances",
            configurations.len(),
            distances.len()
        )));
    }
    Ok(())
}

/// A configuration as stored: little-endian `f64`s.
fn encode_floats(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// A stored configuration; `None` when the blob is not a whole number of `f64`s.
fn decode_floats(blob: &[u8]) -> Option<Vec<f64>> {
    if blob.len() % 8 != 0 {
        return None;
    }
    Some(
        blob.chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_states_round_trip_bit_exactly() {
        let state = ModelState::Gp {
            kernel: KernelKind::FkStacked,
            hyperparameters: Hyperparameters {
                gamma: 0.1 + 0.2,
                amplitude: 1.0 / 3.0,
                noise_std: 0.05,
                mean: -1e-300,
            },
            calibration: Calibration {
                knots: vec![0.0, 0.1 + 0.2],
                scales: vec![1.5, std::f64::consts::PI / 3.0],
                ..Calibration::identity()
            },
        };
        let back = ModelState::decode(&state.encode().unwrap()).unwrap();
        assert_eq!(back, state);
        assert!(ModelState::decode(b"\x01\x02").is_err());
    }

    #[test]
    fn floats_round_trip() {
        let q = vec![0.1 + 0.2, -0.0, f64::MIN_POSITIVE, 1e300];
        let back = decode_floats(&encode_floats(&q)).unwrap();
        assert_eq!(
            back.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            q.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
        );
        assert!(decode_floats(&[0; 7]).is_none());
    }
}
