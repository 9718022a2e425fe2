//! Durable storage of environments: their spec, the trained state of their current model
//! version and their training samples.
//!
//! [`Store`] is the interface the registry writes through; [`SqliteStore`] (one SQLite file in
//! the data directory) is the embedded default, [`PostgresStore`] a database that several
//! replicas share (`--store postgres://...`). Every write is one transaction and is
//! acknowledged only after it is durable: either all of it is stored or none.
//!
//! A shared store also guards every write by the model version it was built on (a write of
//! version `v` commits only over stored version `v - 1`, a new environment only over none,
//! else [`StoreError::Conflict`]), reports whether it can be reached
//! ([`Store::is_available`]) and tells of changes committed by other processes
//! ([`Store::watch`]).
//!
//! What a restart needs to serve exactly the model that was served is the spec, the samples in
//! order with the append segment each belongs to, and the [`ModelState`]: for a GP the kernel,
//! hyperparameters and calibration (the factor is rebuilt by replaying one append per segment,
//! which gives the same Cholesky factor bit for bit); for a workspace field its snapshot
//! (coefficients and calibration, restored without a fit). Floats are stored bit-exactly.

mod ledger;
mod postgres;
pub mod receipt;
mod sqlite;

pub use ledger::{Run, SampleLedger, SampleOrigin};
pub use postgres::{PostgresStore, PG_SCHEMA_VERSION};
pub use receipt::Receipt;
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
    /// The database refused an operation (a constraint, a bad statement, a failed I/O of the
    /// embedded file): a bug or a foreign schema, not an outage. The driver's error is kept
    /// as the source.
    #[error("{backend}: {source}")]
    Database {
        /// Which store: `sqlite` or `postgres`.
        backend: &'static str,
        /// The driver's error.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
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
    /// The database cannot be reached now (down, restarting, the network): nothing was
    /// written; the same write may be retried later.
    #[error("the database is unavailable: {0}")]
    Unavailable(String),
    /// The write was built on a model version that is no longer the stored one (another
    /// replica wrote first): nothing was written. Reload the environment and build the write
    /// again.
    #[error(
        "environment {name:?} changed in the store: expected version {expected}, found {}",
        found.as_ref().map_or("none".to_string(), |f| f.model_version.to_string())
    )]
    Conflict {
        /// The environment.
        name: String,
        /// The stored version the write was built on (0: none).
        expected: u64,
        /// What is stored now (`None`: the environment is not stored).
        found: Option<StoredVersion>,
    },
    /// The store's settings are unusable (a malformed connection string).
    #[error("store configuration: {0}")]
    Config(String),
    /// The accepted training this commit completes is no longer pending (a later `PUT` or a
    /// `DELETE` superseded it, or another replica completed it): nothing was written.
    #[error("the training of {0:?} was superseded")]
    Superseded(String),
    /// The write carried an idempotency key already recorded for the environment: nothing
    /// was written; this is the stored receipt of the first write with that key.
    #[error("idempotency key {:?} was already used for {:?}", .0.key, .0.environment)]
    Receipted(Box<Receipt>),
}

/// An environment's stored version, for following a shared store.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StoredVersion {
    /// The environment.
    pub name: String,
    /// Its stored model version.
    pub model_version: u64,
    /// Its creation time, unix ms (a new value means deleted and created again).
    pub created_at_ms: i64,
}

/// What a shared store tells its followers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StoreEvent {
    /// A change to an environment was committed (by any process).
    Changed {
        /// The environment.
        name: String,
        /// What is stored now, as the notification says (`None`: removed, or not said).
        stored: Option<StoredVersion>,
    },
    /// The connection that hears of changes is (again) established: changes may have been
    /// missed before, every environment should be compared with the store.
    Connected,
    /// The database cannot be reached; writes fail until [`StoreEvent::Connected`].
    Lost(String),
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
        /// Where each sample came from (empty in stores written before ledgers).
        #[serde(default)]
        ledger: SampleLedger,
    },
    /// A workspace field: its coefficients, settings and conformal calibration, restored
    /// as they are (no fit).
    Field {
        /// Everything but the samples.
        snapshot: Box<FieldSnapshot>,
        /// Where each sample came from (empty in stores written before ledgers).
        #[serde(default)]
        ledger: SampleLedger,
    },
}

impl ModelState {
    /// Where each sample came from, as stored.
    pub fn ledger(&self) -> &SampleLedger {
        match self {
            ModelState::Gp { ledger, .. } | ModelState::Field { ledger, .. } => ledger,
        }
    }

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

/// A `PUT` accepted with `Prefer: respond-async` whose training has not committed yet: kept
/// so that a restart trains it again (the training is seeded, so it gives the same model).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PendingTraining {
    /// The environment.
    pub name: String,
    /// The spec JSON as given.
    pub spec: String,
    /// When it was accepted, unix ms (identifies this training among the name's).
    pub accepted_at_ms: i64,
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

/// What a [`Store::put`] does besides writing the environment.
#[derive(Debug, Clone, Copy, Default)]
pub struct PutOptions<'a> {
    /// Stored in the same transaction; when its key is already recorded for the environment,
    /// nothing is written and [`StoreError::Receipted`] returned.
    pub receipt: Option<&'a Receipt>,
    /// The put commits the model of the pending training accepted at this time (unix ms) and
    /// removes it from the pending ones; when it is no longer pending (a later `PUT` or a
    /// `DELETE` superseded it, or another replica completed it), nothing is written and
    /// [`StoreError::Superseded`] returned.
    pub completes: Option<i64>,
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
    /// segment). A replaced environment keeps its stored creation time. Every pending training
    /// of the name is done with by the commit. `options` add a receipt and the pending
    /// training it completes ([`PutOptions`]).
    fn put(
        &self,
        record: &EnvironmentRecord,
        configurations: &[Vec<f64>],
        distances: &[f64],
        options: PutOptions<'_>,
    ) -> Result<()>;

    /// Appends samples as one segment, drops the oldest so that at most `keep_at_most` remain,
    /// and writes the new model state; a `receipt` as for [`PutOptions::receipt`].
    fn append_samples_with_receipt(
        &self,
        name: &str,
        configurations: &[Vec<f64>],
        distances: &[f64],
        keep_at_most: usize,
        update: &ModelUpdate,
        receipt: Option<&Receipt>,
    ) -> Result<()>;

    /// Removes an environment and all its samples (not its receipts: a retried `DELETE`
    /// learns it succeeded); `false` when it did not exist. A `receipt` as for
    /// [`PutOptions::receipt`].
    fn delete_environment_with_receipt(
        &self,
        name: &str,
        receipt: Option<&Receipt>,
    ) -> Result<bool>;

    /// The receipt recorded for `key` on `environment` within the window, if any.
    fn receipt(&self, environment: &str, key: &str) -> Result<Option<Receipt>>;

    /// Records an accepted asynchronous training (replacing a pending one of the same name),
    /// with its `receipt` as for [`PutOptions::receipt`].
    fn accept_training(&self, pending: &PendingTraining, receipt: Option<&Receipt>) -> Result<()>;

    /// Every accepted training that has not committed, by name.
    fn pending_trainings(&self) -> Result<Vec<PendingTraining>>;

    /// Removes the pending training accepted at `accepted_at_ms` (it failed), if it is
    /// still the name's.
    fn abandon_training(&self, name: &str, accepted_at_ms: i64) -> Result<()>;

    /// [`Store::append_samples_with_receipt`] without a receipt.
    fn append_samples(
        &self,
        name: &str,
        configurations: &[Vec<f64>],
        distances: &[f64],
        keep_at_most: usize,
        update: &ModelUpdate,
    ) -> Result<()> {
        self.append_samples_with_receipt(
            name,
            configurations,
            distances,
            keep_at_most,
            update,
            None,
        )
    }

    /// [`Store::delete_environment_with_receipt`] without a receipt.
    fn delete_environment(&self, name: &str) -> Result<bool> {
        self.delete_environment_with_receipt(name, None)
    }

    /// Number of stored samples of an environment.
    fn sample_count(&self, name: &str) -> Result<usize>;

    /// Where the store keeps its data, for logs (no password).
    fn location(&self) -> String;

    /// Every stored environment's version. The default reads everything ([`Store::load_all`]);
    /// a shared store answers from its index.
    fn versions(&self) -> Result<Vec<StoredVersion>> {
        Ok(self
            .load_all()?
            .into_iter()
            .map(|s| StoredVersion {
                name: s.record.name,
                model_version: s.record.model_version,
                created_at_ms: s.record.created_at_ms,
            })
            .collect())
    }

    /// For a store other processes write too: the changes they (and this process) commit,
    /// from now on. `None` (the default) for a store only this process writes.
    fn watch(&self) -> Option<tokio::sync::mpsc::UnboundedReceiver<StoreEvent>> {
        None
    }

    /// Whether writes can reach the store now. Always `true` for an embedded store.
    fn is_available(&self) -> bool {
        true
    }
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

/// The samples of one environment as a load reads their rows (oldest first), grouped into
/// their append segments: what both stores build.
#[derive(Debug, Default)]
struct SampleRows {
    configurations: Vec<Vec<f64>>,
    distances: Vec<f64>,
    segments: Vec<usize>,
    last_segment: Option<i64>,
}

impl SampleRows {
    /// The next row: its configuration blob, distance and segment.
    fn push(&mut self, name: &str, blob: &[u8], distance: f64, segment: i64) -> Result<()> {
        self.configurations.push(decode_floats(blob).ok_or_else(|| {
            StoreError::Corrupt(format!("{name}: a configuration blob is malformed"))
        })?);
        self.distances.push(distance);
        match self.segments.last_mut() {
            Some(n) if self.last_segment == Some(segment) => *n += 1,
            _ => self.segments.push(1),
        }
        self.last_segment = Some(segment);
        Ok(())
    }

    /// The environment of `record` with these samples.
    fn of(self, record: EnvironmentRecord) -> StoredEnvironment {
        StoredEnvironment {
            record,
            configurations: self.configurations,
            distances: self.distances,
            segments: self.segments,
        }
    }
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
            ledger: SampleLedger::of(SampleOrigin::Query, 3),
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
