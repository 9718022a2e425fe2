//! Durable storage of environments and their training samples in one SQLite file.
//!
//! The file `clearance.sqlite3` lives in the data directory. It runs in WAL mode with
//! `synchronous = FULL`, so a write that returned `Ok` has been committed and survives a crash
//! or a power loss. Every write is one transaction: either all of it is on disk or none.
//!
//! Samples and hyperparameters are stored bit-exactly (`REAL` columns and little-endian `f64`
//! blobs); the calibration is JSON whose floats are written as their bit patterns; the spec
//! is the client's own text, parsed again on load by the same parser. So a model rebuilt from
//! the store is the model that was served.
//!
//! Schema (version 1, kept in `PRAGMA user_version`):
//! - `environments`: name, the spec JSON as the client gave it, kernel, the four
//!   hyperparameters, the calibration (JSON), model version, `max_samples`, timestamps (unix ms).
//! - `samples`: environment, sequence number (increasing per environment, oldest first),
//!   configuration (blob of `f64`), distance, and segment: the model version whose append
//!   added the sample to the current factorisation. Every training sample, including those
//!   drawn when the environment was created.
//!
//! Segments let a restart rebuild a model exactly as it was built: one `append` per segment,
//! in order, gives the same Cholesky factor bit for bit as the incremental appends did. A
//! write that refactorises the whole training set (dropping the oldest samples, a refit)
//! makes all kept samples one segment.

use clearance_core::calibration::Calibration;
use clearance_core::gp::Hyperparameters;
use clearance_core::kernel::KernelKind;
use rusqlite::{params, Connection, OptionalExtension, Transaction};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{SystemTime, UNIX_EPOCH};
use thiserror::Error;

/// Name of the database file inside the data directory.
pub const DATABASE_FILE: &str = "clearance.sqlite3";
/// The schema version this code writes.
pub const SCHEMA_VERSION: i64 = 1;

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
    /// The file holds something this version cannot read.
    #[error("corrupt store: {0}")]
    Corrupt(String),
    /// The environment does not exist.
    #[error("environment {0:?} is not in the store")]
    NotFound(String),
}

/// Shorthand for store results.
pub type Result<T, E = StoreError> = std::result::Result<T, E>;

/// Everything about an environment except its samples.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvironmentRecord {
    /// Unique name.
    pub name: String,
    /// The spec JSON exactly as given by the client.
    pub spec: String,
    /// Kernel of the model.
    pub kernel: KernelKind,
    /// Hyperparameters of the current model.
    pub hyperparameters: Hyperparameters,
    /// Calibration of the current model.
    pub calibration: Calibration,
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
    /// Hyperparameters of the new model.
    pub hyperparameters: Hyperparameters,
    /// Calibration of the new model.
    pub calibration: Calibration,
    /// Time of the change, unix milliseconds.
    pub updated_at_ms: i64,
    /// The new model was factorised in one pass over all kept samples (oldest dropped, or a
    /// refit) rather than by appending to the old factor.
    pub refactorised: bool,
}

/// The current time in unix milliseconds.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

/// The SQLite store. Methods block: call them from blocking threads, not async workers.
#[derive(Debug)]
pub struct Store {
    connection: Mutex<Connection>,
    path: PathBuf,
}

const SCHEMA: &str = "
CREATE TABLE environments (
    name TEXT PRIMARY KEY NOT NULL,
    spec TEXT NOT NULL,
    kernel TEXT NOT NULL,
    gamma REAL NOT NULL,
    amplitude REAL NOT NULL,
    noise_std REAL NOT NULL,
    mean REAL NOT NULL,
    calibration TEXT NOT NULL,
    model_version INTEGER NOT NULL,
    max_samples INTEGER NOT NULL,
    created_at_ms INTEGER NOT NULL,
    updated_at_ms INTEGER NOT NULL
);
CREATE TABLE samples (
    environment TEXT NOT NULL REFERENCES environments(name) ON DELETE CASCADE,
    sequence INTEGER NOT NULL,
    configuration BLOB NOT NULL,
    distance REAL NOT NULL,
    segment INTEGER NOT NULL,
    PRIMARY KEY (environment, sequence)
) WITHOUT ROWID;
";

impl Store {
    /// Opens (creating when needed) the store in `dir`, creating the directory too.
    pub fn open(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|source| StoreError::Directory {
            path: dir.to_path_buf(),
            source,
        })?;
        let path = dir.join(DATABASE_FILE);
        let mut connection = Connection::open(&path)?;
        connection.busy_timeout(std::time::Duration::from_secs(10))?;
        let mode: String = connection.query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0))?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(StoreError::Corrupt(format!(
                "cannot switch {} to WAL mode (got {mode})",
                path.display()
            )));
        }
        connection.pragma_update(None, "synchronous", "FULL")?;
        connection.pragma_update(None, "foreign_keys", "ON")?;
        migrate(&mut connection)?;
        Ok(Self {
            connection: Mutex::new(connection),
            path,
        })
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn with<T>(&self, f: impl FnOnce(&mut Connection) -> Result<T>) -> Result<T> {
        let mut connection = self.connection.lock().unwrap_or_else(|p| p.into_inner());
        f(&mut connection)
    }

    /// Every stored environment with its samples, by name.
    pub fn load_all(&self) -> Result<Vec<StoredEnvironment>> {
        self.with(|c| {
            let names: Vec<String> = c
                .prepare("SELECT name FROM environments ORDER BY name")?
                .query_map([], |r| r.get(0))?
                .collect::<rusqlite::Result<_>>()?;
            names
                .iter()
                .filter_map(|n| load_one(c, n).transpose())
                .collect()
        })
    }

    /// One environment with its samples.
    pub fn load(&self, name: &str) -> Result<Option<StoredEnvironment>> {
        self.with(|c| load_one(c, name))
    }

    /// Creates or replaces an environment: its record and its whole training set, in one
    /// transaction. A replaced environment keeps its `created_at_ms` from the store.
    pub fn put_environment(
        &self,
        record: &EnvironmentRecord,
        configurations: &[Vec<f64>],
        distances: &[f64],
    ) -> Result<()> {
        check_lengths(configurations, distances)?;
        self.with(|c| {
            let tx = c.transaction()?;
            tx.execute(
                "DELETE FROM samples WHERE environment = ?1",
                params![record.name],
            )?;
            let created: Option<i64> = tx
                .query_row(
                    "SELECT created_at_ms FROM environments WHERE name = ?1",
                    params![record.name],
                    |r| r.get(0),
                )
                .optional()?;
            tx.execute(
                "INSERT OR REPLACE INTO environments (name, spec, kernel, gamma, amplitude,
                 noise_std, mean, calibration, model_version, max_samples, created_at_ms,
                 updated_at_ms) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)",
                params![
                    record.name,
                    record.spec,
                    record.kernel.as_str(),
                    record.hyperparameters.gamma,
                    record.hyperparameters.amplitude,
                    record.hyperparameters.noise_std,
                    record.hyperparameters.mean,
                    encode_calibration(&record.calibration)?,
                    record.model_version as i64,
                    record.max_samples as i64,
                    created.unwrap_or(record.created_at_ms),
                    record.updated_at_ms,
                ],
            )?;
            let segment = record.model_version as i64;
            insert_samples(&tx, &record.name, 0, segment, configurations, distances)?;
            tx.commit()?;
            Ok(())
        })
    }

    /// Appends samples, then drops the oldest so that at most `keep_at_most` remain, and
    /// writes the new model state, all in one transaction.
    pub fn append_samples(
        &self,
        name: &str,
        configurations: &[Vec<f64>],
        distances: &[f64],
        keep_at_most: usize,
        update: &ModelUpdate,
    ) -> Result<()> {
        check_lengths(configurations, distances)?;
        self.with(|c| {
            let tx = c.transaction()?;
            let changed = tx.execute(
                "UPDATE environments SET gamma = ?2, amplitude = ?3, noise_std = ?4, mean = ?5,
                 calibration = ?6, model_version = ?7, updated_at_ms = ?8 WHERE name = ?1",
                params![
                    name,
                    update.hyperparameters.gamma,
                    update.hyperparameters.amplitude,
                    update.hyperparameters.noise_std,
                    update.hyperparameters.mean,
                    encode_calibration(&update.calibration)?,
                    update.model_version as i64,
                    update.updated_at_ms,
                ],
            )?;
            if changed == 0 {
                return Err(StoreError::NotFound(name.to_string()));
            }
            let next: i64 = tx.query_row(
                "SELECT COALESCE(MAX(sequence) + 1, 0) FROM samples WHERE environment = ?1",
                params![name],
                |r| r.get(0),
            )?;
            let segment = update.model_version as i64;
            insert_samples(&tx, name, next, segment, configurations, distances)?;
            let count: i64 = tx.query_row(
                "SELECT COUNT(*) FROM samples WHERE environment = ?1",
                params![name],
                |r| r.get(0),
            )?;
            let excess = count - keep_at_most as i64;
            if excess > 0 {
                tx.execute(
                    "DELETE FROM samples WHERE environment = ?1 AND sequence IN
                     (SELECT sequence FROM samples WHERE environment = ?1
                      ORDER BY sequence LIMIT ?2)",
                    params![name, excess],
                )?;
            }
            if excess > 0 || update.refactorised {
                tx.execute(
                    "UPDATE samples SET segment = ?2 WHERE environment = ?1",
                    params![name, segment],
                )?;
            }
            tx.commit()?;
            Ok(())
        })
    }

    /// Removes an environment and all its samples; `false` when it did not exist.
    pub fn delete_environment(&self, name: &str) -> Result<bool> {
        self.with(|c| {
            let tx = c.transaction()?;
            tx.execute("DELETE FROM samples WHERE environment = ?1", params![name])?;
            let removed = tx.execute("DELETE FROM environments WHERE name = ?1", params![name])?;
            tx.commit()?;
            Ok(removed > 0)
        })
    }

    /// Number of stored samples of an environment.
    pub fn sample_count(&self, name: &str) -> Result<usize> {
        self.with(|c| {
            let n: i64 = c.query_row(
                "SELECT COUNT(*) FROM samples WHERE environment = ?1",
                params![name],
                |r| r.get(0),
            )?;
            Ok(n as usize)
        })
    }
}

fn migrate(connection: &mut Connection) -> Result<()> {
    let version: i64 = connection.pragma_query_value(None, "user_version", |r| r.get(0))?;
    match version {
        0 => {
            let tx = connection.transaction()?;
            tx.execute_batch(SCHEMA)?;
            tx.pragma_update(None, "user_version", SCHEMA_VERSION)?;
            tx.commit()?;
            Ok(())
        }
        SCHEMA_VERSION => Ok(()),
        v => Err(StoreError::Corrupt(format!(
            "schema version {v} is not supported (this build reads version {SCHEMA_VERSION})"
        ))),
    }
}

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

fn insert_samples(
    tx: &Transaction<'_>,
    name: &str,
    first_sequence: i64,
    segment: i64,
    configurations: &[Vec<f64>],
    distances: &[f64],
) -> Result<()> {
    let mut insert = tx.prepare_cached(
        "INSERT INTO samples (environment, sequence, configuration, distance, segment)
         VALUES (?1, ?2, ?3, ?4, ?5)",
    )?;
    for (i, (q, d)) in configurations.iter().zip(distances).enumerate() {
        insert.execute(params![
            name,
            first_sequence + i as i64,
            encode_floats(q),
            d,
            segment
        ])?;
    }
    Ok(())
}

fn load_one(c: &Connection, name: &str) -> Result<Option<StoredEnvironment>> {
    let row = c
        .query_row(
            "SELECT spec, kernel, gamma, amplitude, noise_std, mean, calibration, model_version,
             max_samples, created_at_ms, updated_at_ms FROM environments WHERE name = ?1",
            params![name],
            |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    r.get::<_, String>(1)?,
                    Hyperparameters {
                        gamma: r.get(2)?,
                        amplitude: r.get(3)?,
                        noise_std: r.get(4)?,
                        mean: r.get(5)?,
                    },
                    r.get::<_, String>(6)?,
                    r.get::<_, i64>(7)?,
                    r.get::<_, i64>(8)?,
                    r.get::<_, i64>(9)?,
                    r.get::<_, i64>(10)?,
                ))
            },
        )
        .optional()?;
    let Some((spec, kernel, hyper, calibration, version, max_samples, created, updated)) = row
    else {
        return Ok(None);
    };
    let kernel: KernelKind = serde_json::from_value(serde_json::Value::String(kernel.clone()))
        .map_err(|_| StoreError::Corrupt(format!("{name}: unknown kernel {kernel:?}")))?;
    let mut statement = c.prepare_cached(
        "SELECT configuration, distance, segment FROM samples WHERE environment = ?1
         ORDER BY sequence",
    )?;
    let mut configurations = Vec::new();
    let mut distances = Vec::new();
    let mut segments: Vec<usize> = Vec::new();
    let mut last_segment = None;
    let mut rows = statement.query(params![name])?;
    while let Some(r) = rows.next()? {
        let blob: Vec<u8> = r.get(0)?;
        configurations.push(decode_floats(&blob).ok_or_else(|| {
            StoreError::Corrupt(format!("{name}: a configuration blob is malformed"))
        })?);
        distances.push(r.get(1)?);
        let segment: i64 = r.get(2)?;
        match segments.last_mut() {
            Some(n) if last_segment == Some(segment) => *n += 1,
            _ => segments.push(1),
        }
        last_segment = Some(segment);
    }
    Ok(Some(StoredEnvironment {
        record: EnvironmentRecord {
            name: name.to_string(),
            spec,
            kernel,
            hyperparameters: hyper,
            calibration: decode_calibration(&calibration)
                .ok_or_else(|| StoreError::Corrupt(format!("{name}: malformed calibration")))?,
            model_version: version as u64,
            max_samples: max_samples as usize,
            created_at_ms: created,
            updated_at_ms: updated,
        },
        configurations,
        distances,
        segments,
    }))
}

fn encode_floats(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn decode_floats(blob: &[u8]) -> Option<Vec<f64>> {
    if blob.len() % 8 != 0 {
        return None;
    }
    Some(
        blob.chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
            .collect(),
    )
}

/// Prefix of a float written as its bit pattern.
const FLOAT_BITS: &str = "f64:";

/// The calibration as JSON (its fields belong to the core; serde defaults fill old rows), every
/// float written as its bit pattern so that it reads back exactly.
fn encode_calibration(c: &Calibration) -> Result<String> {
    fn exact(v: serde_json::Value) -> serde_json::Value {
        use serde_json::Value;
        match v {
            Value::Number(n) if n.is_f64() => {
                let bits = n.as_f64().unwrap_or(0.0).to_bits();
                Value::String(format!("{FLOAT_BITS}{bits:016x}"))
            }
            Value::Array(a) => Value::Array(a.into_iter().map(exact).collect()),
            Value::Object(o) => Value::Object(o.into_iter().map(|(k, v)| (k, exact(v))).collect()),
            v => v,
        }
    }
    let value =
        serde_json::to_value(c).map_err(|e| StoreError::Corrupt(format!("calibration: {e}")))?;
    Ok(exact(value).to_string())
}

fn decode_calibration(text: &str) -> Option<Calibration> {
    fn restore(v: serde_json::Value) -> serde_json::Value {
        use serde_json::Value;
        match v {
            Value::String(s) if s.starts_with(FLOAT_BITS) => {
                u64::from_str_radix(&s[FLOAT_BITS.len()..], 16)
                    .ok()
                    .map(f64::from_bits)
                    .and_then(serde_json::Number::from_f64)
                    .map_or(Value::String(s), Value::Number)
            }
            Value::Array(a) => Value::Array(a.into_iter().map(restore).collect()),
            Value::Object(o) => {
                Value::Object(o.into_iter().map(|(k, v)| (k, restore(v))).collect())
            }
            v => v,
        }
    }
    let value: serde_json::Value = serde_json::from_str(text).ok()?;
    serde_json::from_value(restore(value)).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(name: &str, version: u64) -> EnvironmentRecord {
        EnvironmentRecord {
            name: name.into(),
            spec: r#"{"robot":{"links":[{"length":1.0,"width":0.2}]}}"#.into(),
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
            model_version: version,
            max_samples: 5,
            created_at_ms: 1000,
            updated_at_ms: 2000,
        }
    }

    fn samples(n: usize, offset: f64) -> (Vec<Vec<f64>>, Vec<f64>) {
        let qs = (0..n)
            .map(|i| vec![offset + i as f64 / 7.0, -(i as f64) / 3.0])
            .collect();
        let ys = (0..n).map(|i| offset + (i as f64).sqrt()).collect();
        (qs, ys)
    }

    #[test]
    fn round_trip_is_bit_exact() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().join("nested/data")).unwrap();
        let (qs, ys) = samples(4, 0.0);
        let r = record("arm.1", 1);
        store.put_environment(&r, &qs, &ys).unwrap();
        let back = store.load("arm.1").unwrap().unwrap();
        assert_eq!(back.record, r);
        assert_eq!(back.configurations, qs);
        assert_eq!(back.distances, ys);
        assert_eq!(back.segments, vec![4]);
        assert!(store.load("other").unwrap().is_none());
        assert_eq!(store.load_all().unwrap().len(), 1);
    }

    #[test]
    fn committed_writes_survive_an_unclean_stop() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let (qs, ys) = samples(3, 0.0);
        store.put_environment(&record("a", 1), &qs, &ys).unwrap();
        let (more, more_y) = samples(4, 10.0);
        let update = ModelUpdate {
            model_version: 2,
            hyperparameters: record("a", 1).hyperparameters,
            calibration: Calibration::identity(),
            updated_at_ms: 3000,
            refactorised: false,
        };
        store
            .append_samples("a", &more, &more_y, 5, &update)
            .unwrap();
        // no close, no checkpoint: the connection is leaked as in a crash
        std::mem::forget(store);
        let reopened = Store::open(dir.path()).unwrap();
        let back = reopened.load("a").unwrap().unwrap();
        assert_eq!(back.record.model_version, 2);
        assert_eq!(back.record.updated_at_ms, 3000);
        assert!(back.record.calibration.is_identity());
        // 3 + 4 samples, the two oldest dropped
        let mut expected_q = qs[2..].to_vec();
        expected_q.extend(more.clone());
        let mut expected_y = ys[2..].to_vec();
        expected_y.extend(more_y.clone());
        assert_eq!(back.configurations, expected_q);
        assert_eq!(back.distances, expected_y);
        assert_eq!(reopened.sample_count("a").unwrap(), 5);
        // a drop refactorises: one segment
        assert_eq!(back.segments, vec![5]);
        // appending after drops keeps the sequence increasing
        let update3 = ModelUpdate {
            model_version: 3,
            ..update
        };
        reopened
            .append_samples("a", &qs[..1], &ys[..1], 10, &update3)
            .unwrap();
        let back = reopened.load("a").unwrap().unwrap();
        assert_eq!(back.configurations.last(), Some(&qs[0]));
        assert_eq!(back.configurations[..5], expected_q[..]);
        assert_eq!(back.segments, vec![5, 1]);
        let refit = ModelUpdate {
            model_version: 4,
            refactorised: true,
            ..update3
        };
        reopened
            .append_samples("a", &qs[1..2], &ys[1..2], 10, &refit)
            .unwrap();
        assert_eq!(reopened.load("a").unwrap().unwrap().segments, vec![7]);
    }

    #[test]
    fn failed_writes_change_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let (qs, ys) = samples(2, 0.0);
        let update = ModelUpdate {
            model_version: 2,
            hyperparameters: record("a", 1).hyperparameters,
            calibration: Calibration::identity(),
            updated_at_ms: 0,
            refactorised: false,
        };
        assert!(matches!(
            store.append_samples("missing", &qs, &ys, 10, &update),
            Err(StoreError::NotFound(_))
        ));
        assert!(store
            .put_environment(&record("a", 1), &qs, &ys[..1])
            .is_err());
        assert!(store.load_all().unwrap().is_empty());
        assert_eq!(store.sample_count("missing").unwrap(), 0);
    }

    #[test]
    fn replace_keeps_creation_time_and_delete_removes_everything() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let (qs, ys) = samples(3, 0.0);
        store.put_environment(&record("a", 1), &qs, &ys).unwrap();
        store.put_environment(&record("b", 1), &qs, &ys).unwrap();
        let mut replaced = record("a", 2);
        replaced.created_at_ms = 9999;
        store
            .put_environment(&replaced, &qs[..1], &ys[..1])
            .unwrap();
        let back = store.load("a").unwrap().unwrap();
        assert_eq!(back.record.created_at_ms, 1000);
        assert_eq!(back.record.model_version, 2);
        assert_eq!(back.distances, ys[..1].to_vec());
        assert!(store.delete_environment("a").unwrap());
        assert!(!store.delete_environment("a").unwrap());
        assert!(store.load("a").unwrap().is_none());
        assert_eq!(store.sample_count("a").unwrap(), 0);
        assert_eq!(store.sample_count("b").unwrap(), 3);
    }

    #[test]
    fn a_newer_schema_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        drop(Store::open(dir.path()).unwrap());
        let c = Connection::open(dir.path().join(DATABASE_FILE)).unwrap();
        c.pragma_update(None, "user_version", 7).unwrap();
        drop(c);
        assert!(matches!(
            Store::open(dir.path()),
            Err(StoreError::Corrupt(_))
        ));
    }
}
