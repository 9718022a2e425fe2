//! The embedded store: one SQLite file, `clearance.sqlite3`, in the data directory.
//!
//! It runs in WAL mode with `synchronous = FULL`, so a write that returned `Ok` has been
//! committed and survives a crash or a power loss. Every write is one transaction.
//!
//! Schema (version 3, kept in `PRAGMA user_version`; older files are migrated at open):
//! - `environments`: name, the spec JSON as given, the model state (MessagePack of
//!   [`ModelState`]), model version, `max_samples`, timestamps (unix ms).
//! - `samples`: environment, sequence number (increasing per environment, oldest first),
//!   configuration (blob of little-endian `f64`), distance, and segment: the model version whose
//!   append added the sample to the current model. Every training sample, including those
//!   drawn when the environment was created.
//! - `receipts` (version 3): the [`Receipt`]s of idempotent writes, by environment and key.
//! - `pending_trainings` (version 3): `PUT`s accepted with `Prefer: respond-async` whose
//!   training has not committed ([`PendingTraining`]); resumed at start.
//!
//! Version 1 kept the GP's kernel, hyperparameters and calibration in columns of their own;
//! [`migrate`] turns them into the model state in one transaction.

use super::{
    check_lengths, encode_floats, EnvironmentRecord, ModelState, ModelUpdate, PendingTraining,
    PutOptions, Receipt, Result, SampleRows, Store, StoreError, StoredEnvironment,
};
use clearance_core::calibration::Calibration;
use clearance_core::gp::Hyperparameters;
use clearance_core::kernel::KernelKind;
use rusqlite::{params, Connection, OptionalExtension, Transaction};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Name of the database file inside the data directory.
pub const DATABASE_FILE: &str = "clearance.sqlite3";
/// The schema version this code writes.
pub const SCHEMA_VERSION: i64 = 3;

/// The SQLite store. Methods block: call them from blocking threads, not async workers.
#[derive(Debug)]
pub struct SqliteStore {
    connection: Mutex<Connection>,
    path: PathBuf,
}

const ENVIRONMENTS: &str = "
CREATE TABLE environments (
    name TEXT PRIMARY KEY NOT NULL,
    spec TEXT NOT NULL,
    model_state BLOB NOT NULL,
    model_version INTEGER NOT NULL,
    max_samples INTEGER NOT NULL,
    created_at_ms INTEGER NOT NULL,
    updated_at_ms INTEGER NOT NULL
);";

const SAMPLES: &str = "
CREATE TABLE samples (
    environment TEXT NOT NULL REFERENCES environments(name) ON DELETE CASCADE,
    sequence INTEGER NOT NULL,
    configuration BLOB NOT NULL,
    distance REAL NOT NULL,
    segment INTEGER NOT NULL,
    PRIMARY KEY (environment, sequence)
) WITHOUT ROWID;";

/// Receipts of idempotent writes ([`Receipt`]): not tied to the environment's row, so that a
/// retried `DELETE` still finds its own; and the trainings accepted with `Prefer:
/// respond-async` that have not committed ([`PendingTraining`]).
const RECEIPTS: &str = "
CREATE TABLE receipts (
    environment TEXT NOT NULL,
    key TEXT NOT NULL,
    fingerprint BLOB NOT NULL,
    status INTEGER NOT NULL,
    body BLOB NOT NULL,
    created_at_ms INTEGER NOT NULL,
    PRIMARY KEY (environment, key)
) WITHOUT ROWID;
CREATE INDEX receipts_by_age ON receipts (created_at_ms);
CREATE TABLE pending_trainings (
    environment TEXT PRIMARY KEY NOT NULL,
    spec TEXT NOT NULL,
    accepted_at_ms INTEGER NOT NULL
);";

impl SqliteStore {
    /// Opens (creating when needed, migrating when older) the store in `dir`, creating the
    /// directory too.
    pub fn open(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|source| StoreError::Directory {
            path: dir.to_path_buf(),
            source,
        })?;
        let path = dir.join(DATABASE_FILE);
        check_not_orphaned(&path)?;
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

    /// Caps the database at about `max_bytes` (`PRAGMA max_page_count`): a write that would
    /// grow it further fails with [`StoreError::Full`], as on a full disk.
    pub fn limit_size(&self, max_bytes: u64) -> Result<()> {
        self.with(|c| {
            let page: i64 = c.query_row("PRAGMA page_size", [], |r| r.get(0))?;
            let pages = (max_bytes / page.max(512) as u64).max(1);
            let _set: i64 = c.query_row(&format!("PRAGMA max_page_count = {pages}"), [], |r| {
                r.get(0)
            })?;
            Ok(())
        })
    }

    fn with<T>(&self, f: impl FnOnce(&mut Connection) -> Result<T>) -> Result<T> {
        let mut connection = self.connection.lock().unwrap_or_else(|p| p.into_inner());
        f(&mut connection)
    }
}

impl From<rusqlite::Error> for StoreError {
    /// `SQLITE_FULL` (the disk, or the size limit) is [`StoreError::Full`]; any other error of
    /// the driver is [`StoreError::Database`].
    fn from(e: rusqlite::Error) -> Self {
        if let rusqlite::Error::SqliteFailure(f, message) = &e {
            if f.code == rusqlite::ErrorCode::DiskFull {
                return StoreError::Full(message.clone().unwrap_or_else(|| f.to_string()));
            }
        }
        StoreError::Database {
            backend: "sqlite",
            source: Box::new(e),
        }
    }
}

/// Refuses a data directory whose database file is missing while its write-ahead log is
/// there: opening it would start an empty store and the log's commits would be lost silently.
fn check_not_orphaned(path: &Path) -> Result<()> {
    let mut wal = path.as_os_str().to_owned();
    wal.push("-wal");
    let wal = PathBuf::from(wal);
    let has_log = std::fs::metadata(&wal).is_ok_and(|m| m.len() > 0);
    if has_log && !path.exists() {
        return Err(StoreError::Corrupt(format!(
            "the database file {} is missing but its write-ahead log {} is present: the \
             database was lost or moved, and starting would serve an empty store; restore the \
             database file beside its log, or remove the log to start empty on purpose",
            path.display(),
            wal.display()
        )));
    }
    Ok(())
}

impl Store for SqliteStore {
    fn load_all(&self) -> Result<Vec<StoredEnvironment>> {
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

    fn load_each(&self) -> Result<Vec<(String, Result<StoredEnvironment>)>> {
        self.with(|c| {
            let names: Vec<String> = c
                .prepare("SELECT name FROM environments ORDER BY name")?
                .query_map([], |r| r.get(0))?
                .collect::<rusqlite::Result<_>>()?;
            Ok(names
                .into_iter()
                .map(|n| {
                    let one = load_one(c, &n)
                        .and_then(|s| s.ok_or_else(|| StoreError::NotFound(n.clone())));
                    (n, one)
                })
                .collect())
        })
    }

    fn load(&self, name: &str) -> Result<Option<StoredEnvironment>> {
        self.with(|c| load_one(c, name))
    }

    fn put(
        &self,
        record: &EnvironmentRecord,
        configurations: &[Vec<f64>],
        distances: &[f64],
        options: PutOptions<'_>,
    ) -> Result<()> {
        let PutOptions {
            receipt,
            completes: pending,
        } = options;
        check_lengths(configurations, distances)?;
        let state = record.state.encode()?;
        self.with(|c| {
            let tx = c.transaction()?;
            check_receipt(&tx, &record.name, receipt)?;
            let done = tx.execute(
                "DELETE FROM pending_trainings WHERE environment = ?1 AND
                 (?2 IS NULL OR accepted_at_ms = ?2)",
                params![record.name, pending],
            )?;
            if pending.is_some() && done == 0 {
                return Err(StoreError::Superseded(record.name.clone()));
            }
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
                "INSERT OR REPLACE INTO environments (name, spec, model_state, model_version,
                 max_samples, created_at_ms, updated_at_ms) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                params![
                    record.name,
                    record.spec,
                    state,
                    record.model_version as i64,
                    record.max_samples as i64,
                    created.unwrap_or(record.created_at_ms),
                    record.updated_at_ms,
                ],
            )?;
            let segment = record.model_version as i64;
            insert_samples(&tx, &record.name, 0, segment, configurations, distances)?;
            record_receipt(&tx, receipt)?;
            tx.commit()?;
            Ok(())
        })
    }

    fn accept_training(&self, pending: &PendingTraining, receipt: Option<&Receipt>) -> Result<()> {
        self.with(|c| {
            let tx = c.transaction()?;
            check_receipt(&tx, &pending.name, receipt)?;
            tx.execute(
                "INSERT OR REPLACE INTO pending_trainings (environment, spec, accepted_at_ms)
                 VALUES (?1, ?2, ?3)",
                params![pending.name, pending.spec, pending.accepted_at_ms],
            )?;
            record_receipt(&tx, receipt)?;
            tx.commit()?;
            Ok(())
        })
    }

    fn pending_trainings(&self) -> Result<Vec<PendingTraining>> {
        self.with(|c| {
            let rows = c
                .prepare(
                    "SELECT environment, spec, accepted_at_ms FROM pending_trainings
                     ORDER BY environment",
                )?
                .query_map([], |r| {
                    Ok(PendingTraining {
                        name: r.get(0)?,
                        spec: r.get(1)?,
                        accepted_at_ms: r.get(2)?,
                    })
                })?
                .collect::<rusqlite::Result<_>>()?;
            Ok(rows)
        })
    }

    fn abandon_training(&self, name: &str, accepted_at_ms: i64) -> Result<()> {
        self.with(|c| {
            c.execute(
                "DELETE FROM pending_trainings WHERE environment = ?1 AND accepted_at_ms = ?2",
                params![name, accepted_at_ms],
            )?;
            Ok(())
        })
    }

    fn append_samples_with_receipt(
        &self,
        name: &str,
        configurations: &[Vec<f64>],
        distances: &[f64],
        keep_at_most: usize,
        update: &ModelUpdate,
        receipt: Option<&Receipt>,
    ) -> Result<()> {
        check_lengths(configurations, distances)?;
        let state = update.state.encode()?;
        self.with(|c| {
            let tx = c.transaction()?;
            check_receipt(&tx, name, receipt)?;
            let changed = tx.execute(
                "UPDATE environments SET model_state = ?2, model_version = ?3, updated_at_ms = ?4
                 WHERE name = ?1",
                params![
                    name,
                    state,
                    update.model_version as i64,
                    update.updated_at_ms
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
            record_receipt(&tx, receipt)?;
            tx.commit()?;
            Ok(())
        })
    }

    fn delete_environment_with_receipt(
        &self,
        name: &str,
        receipt: Option<&Receipt>,
    ) -> Result<bool> {
        self.with(|c| {
            let tx = c.transaction()?;
            check_receipt(&tx, name, receipt)?;
            tx.execute("DELETE FROM samples WHERE environment = ?1", params![name])?;
            let pending = tx.execute(
                "DELETE FROM pending_trainings WHERE environment = ?1",
                params![name],
            )?;
            let removed =
                tx.execute("DELETE FROM environments WHERE name = ?1", params![name])? + pending;
            // a delete of nothing is answered 404: no receipt, so that a retry is answered so too
            if removed > 0 {
                record_receipt(&tx, receipt)?;
            }
            tx.commit()?;
            Ok(removed > 0)
        })
    }

    fn receipt(&self, environment: &str, key: &str) -> Result<Option<Receipt>> {
        self.with(|c| stored_receipt(c, environment, key))
    }

    fn sample_count(&self, name: &str) -> Result<usize> {
        self.with(|c| {
            let n: i64 = c.query_row(
                "SELECT COUNT(*) FROM samples WHERE environment = ?1",
                params![name],
                |r| r.get(0),
            )?;
            Ok(n as usize)
        })
    }

    fn location(&self) -> String {
        self.path.display().to_string()
    }
}

/// Brings the schema to [`SCHEMA_VERSION`], one version per transaction.
fn migrate(connection: &mut Connection) -> Result<()> {
    loop {
        let version: i64 = connection.pragma_query_value(None, "user_version", |r| r.get(0))?;
        let tx = connection.transaction()?;
        match version {
            0 => {
                tx.execute_batch(ENVIRONMENTS)?;
                tx.execute_batch(SAMPLES)?;
                tx.execute_batch(RECEIPTS)?;
                tx.pragma_update(None, "user_version", SCHEMA_VERSION)?;
            }
            1 => {
                migrate_v1(&tx)?;
                tx.pragma_update(None, "user_version", 2)?;
            }
            // version 2 to 3: receipts of idempotent writes
            2 => {
                tx.execute_batch(RECEIPTS)?;
                tx.pragma_update(None, "user_version", 3)?;
            }
            SCHEMA_VERSION => return Ok(()),
            v => {
                return Err(StoreError::Corrupt(format!(
                    "schema version {v} is not supported (this build reads versions up to \
                     {SCHEMA_VERSION})"
                )))
            }
        }
        tx.commit()?;
    }
}

/// The receipt of `key` on `environment`, unless it is older than the window.
fn stored_receipt(c: &Connection, environment: &str, key: &str) -> Result<Option<Receipt>> {
    let row = c
        .query_row(
            "SELECT fingerprint, status, body, created_at_ms FROM receipts
             WHERE environment = ?1 AND key = ?2",
            params![environment, key],
            |r| {
                Ok((
                    r.get::<_, Vec<u8>>(0)?,
                    r.get::<_, i64>(1)?,
                    r.get::<_, Vec<u8>>(2)?,
                    r.get::<_, i64>(3)?,
                ))
            },
        )
        .optional()?;
    let Some((fingerprint, status, body, created_at_ms)) = row else {
        return Ok(None);
    };
    Receipt::from_columns(environment, key, fingerprint, status, body, created_at_ms)
}

/// Refuses the write when its receipt's key is already recorded for `environment`.
fn check_receipt(tx: &Transaction<'_>, environment: &str, receipt: Option<&Receipt>) -> Result<()> {
    let Some(receipt) = receipt else {
        return Ok(());
    };
    match stored_receipt(tx, environment, &receipt.key)? {
        Some(stored) => Err(StoreError::Receipted(Box::new(stored))),
        None => Ok(()),
    }
}

/// Records the write's receipt, removing the receipts that left the window.
fn record_receipt(tx: &Transaction<'_>, receipt: Option<&Receipt>) -> Result<()> {
    let Some(r) = receipt else {
        return Ok(());
    };
    tx.execute(
        "DELETE FROM receipts WHERE created_at_ms < ?1",
        params![r.created_at_ms - super::receipt::RECEIPT_WINDOW_MS],
    )?;
    tx.execute(
        "INSERT OR REPLACE INTO receipts (environment, key, fingerprint, status, body,
         created_at_ms) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
        params![
            r.environment,
            r.key,
            r.fingerprint.as_slice(),
            i64::from(r.status),
            r.body,
            r.created_at_ms
        ],
    )?;
    Ok(())
}

/// Version 1 to 2: the GP's kernel, hyperparameters and calibration columns become the model
/// state; samples stay as they are.
fn migrate_v1(tx: &Transaction<'_>) -> Result<()> {
    type V1Row = (
        String,
        String,
        String,
        Hyperparameters,
        String,
        i64,
        i64,
        i64,
        i64,
    );
    let rows: Vec<V1Row> = tx
        .prepare(
            "SELECT name, spec, kernel, gamma, amplitude, noise_std, mean, calibration,
             model_version, max_samples, created_at_ms, updated_at_ms FROM environments",
        )?
        .query_map([], |r| {
            Ok((
                r.get(0)?,
                r.get(1)?,
                r.get(2)?,
                Hyperparameters {
                    gamma: r.get(3)?,
                    amplitude: r.get(4)?,
                    noise_std: r.get(5)?,
                    mean: r.get(6)?,
                },
                r.get(7)?,
                r.get(8)?,
                r.get(9)?,
                r.get(10)?,
                r.get(11)?,
            ))
        })?
        .collect::<rusqlite::Result<_>>()?;
    tx.execute_batch("ALTER TABLE environments RENAME TO environments_v1;")?;
    tx.execute_batch(ENVIRONMENTS)?;
    for (name, spec, kernel, hyperparameters, calibration, version, max, created, updated) in rows {
        let kernel: KernelKind = serde_json::from_value(serde_json::Value::String(kernel.clone()))
            .map_err(|_| StoreError::Corrupt(format!("{name}: unknown kernel {kernel:?}")))?;
        let calibration = decode_v1_calibration(&calibration)
            .ok_or_else(|| StoreError::Corrupt(format!("{name}: malformed calibration")))?;
        let state = ModelState::Gp {
            kernel,
            hyperparameters,
            calibration,
            ledger: super::SampleLedger::default(),
        };
        tx.execute(
            "INSERT INTO environments (name, spec, model_state, model_version, max_samples,
             created_at_ms, updated_at_ms) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
            params![name, spec, state.encode()?, version, max, created, updated],
        )?;
    }
    // the samples' foreign key follows the renamed table: rebuild it against the new one
    tx.execute_batch("ALTER TABLE samples RENAME TO samples_v1;")?;
    tx.execute_batch(SAMPLES)?;
    tx.execute_batch(
        "INSERT INTO samples SELECT environment, sequence, configuration, distance, segment
         FROM samples_v1; DROP TABLE samples_v1; DROP TABLE environments_v1;",
    )?;
    Ok(())
}

/// Prefix of a float written as its bit pattern in version 1's calibration JSON.
const FLOAT_BITS: &str = "f64:";

/// Version 1's calibration: JSON whose floats are strings of their bit patterns.
fn decode_v1_calibration(text: &str) -> Option<Calibration> {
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
            "SELECT spec, model_state, model_version, max_samples, created_at_ms, updated_at_ms
             FROM environments WHERE name = ?1",
            params![name],
            |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    r.get::<_, Vec<u8>>(1)?,
                    r.get::<_, i64>(2)?,
                    r.get::<_, i64>(3)?,
                    r.get::<_, i64>(4)?,
                    r.get::<_, i64>(5)?,
                ))
            },
        )
        .optional()?;
    let Some((spec, state, version, max_samples, created, updated)) = row else {
        return Ok(None);
    };
    let state =
        ModelState::decode(&state).map_err(|e| StoreError::Corrupt(format!("{name}: {e}")))?;
    let mut statement = c.prepare_cached(
        "SELECT configuration, distance, segment FROM samples WHERE environment = ?1
         ORDER BY sequence",
    )?;
    let mut samples = SampleRows::default();
    let mut rows = statement.query(params![name])?;
    while let Some(r) = rows.next()? {
        let blob: Vec<u8> = r.get(0)?;
        samples.push(name, &blob, r.get(1)?, r.get(2)?)?;
    }
    Ok(Some(samples.of(EnvironmentRecord {
        name: name.to_string(),
        spec,
        state,
        model_version: version as u64,
        max_samples: max_samples as usize,
        created_at_ms: created,
        updated_at_ms: updated,
    })))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hyper() -> Hyperparameters {
        Hyperparameters {
            gamma: 0.1 + 0.2,
            amplitude: 1.0 / 3.0,
            noise_std: 0.05,
            mean: -1e-300,
        }
    }

    fn gp_state(calibration: Calibration) -> ModelState {
        ModelState::Gp {
            kernel: KernelKind::FkStacked,
            hyperparameters: hyper(),
            calibration,
            ledger: crate::store::SampleLedger::default(),
        }
    }

    fn calibration() -> Calibration {
        Calibration {
            knots: vec![0.0, 0.1 + 0.2],
            scales: vec![1.5, std::f64::consts::PI / 3.0],
            ..Calibration::identity()
        }
    }

    fn record(name: &str, version: u64) -> EnvironmentRecord {
        EnvironmentRecord {
            name: name.into(),
            spec: r#"{"robot":{"links":[{"length":1.0,"width":0.2}]}}"#.into(),
            state: gp_state(calibration()),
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
        let store = SqliteStore::open(&dir.path().join("nested/data")).unwrap();
        let (qs, ys) = samples(4, 0.0);
        let r = record("arm.1", 1);
        store.put(&r, &qs, &ys, PutOptions::default()).unwrap();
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
        let store = SqliteStore::open(dir.path()).unwrap();
        let (qs, ys) = samples(3, 0.0);
        store
            .put(&record("a", 1), &qs, &ys, PutOptions::default())
            .unwrap();
        let (more, more_y) = samples(4, 10.0);
        let update = ModelUpdate {
            model_version: 2,
            state: gp_state(Calibration::identity()),
            updated_at_ms: 3000,
            refactorised: false,
        };
        store
            .append_samples("a", &more, &more_y, 5, &update)
            .unwrap();
        // no close, no checkpoint: the connection is leaked as in a crash
        std::mem::forget(store);
        let reopened = SqliteStore::open(dir.path()).unwrap();
        let back = reopened.load("a").unwrap().unwrap();
        assert_eq!(back.record.model_version, 2);
        assert_eq!(back.record.updated_at_ms, 3000);
        assert_eq!(back.record.state, gp_state(Calibration::identity()));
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
        let store = SqliteStore::open(dir.path()).unwrap();
        let (qs, ys) = samples(2, 0.0);
        let update = ModelUpdate {
            model_version: 2,
            state: gp_state(Calibration::identity()),
            updated_at_ms: 0,
            refactorised: false,
        };
        assert!(matches!(
            store.append_samples("missing", &qs, &ys, 10, &update),
            Err(StoreError::NotFound(_))
        ));
        assert!(store
            .put(&record("a", 1), &qs, &ys[..1], PutOptions::default())
            .is_err());
        assert!(store.load_all().unwrap().is_empty());
        assert_eq!(store.sample_count("missing").unwrap(), 0);
    }

    #[test]
    fn replace_keeps_creation_time_and_delete_removes_everything() {
        let dir = tempfile::tempdir().unwrap();
        let store = SqliteStore::open(dir.path()).unwrap();
        let (qs, ys) = samples(3, 0.0);
        store
            .put(&record("a", 1), &qs, &ys, PutOptions::default())
            .unwrap();
        store
            .put(&record("b", 1), &qs, &ys, PutOptions::default())
            .unwrap();
        let mut replaced = record("a", 2);
        replaced.created_at_ms = 9999;
        store
            .put(&replaced, &qs[..1], &ys[..1], PutOptions::default())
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
    fn a_receipt_is_stored_with_its_write_and_refuses_the_key_again() {
        let dir = tempfile::tempdir().unwrap();
        let store = SqliteStore::open(dir.path()).unwrap();
        let (qs, ys) = samples(3, 0.0);
        let receipt = |key: &str, status: u16| Receipt {
            environment: "a".into(),
            key: key.into(),
            fingerprint: [7; 32],
            status,
            body: b"{\"ok\":1}".to_vec(),
            created_at_ms: crate::store::now_ms(),
        };
        let first = receipt("k1", 201);
        store
            .put(
                &record("a", 1),
                &qs,
                &ys,
                PutOptions {
                    receipt: Some(&first),
                    ..PutOptions::default()
                },
            )
            .unwrap();
        assert_eq!(store.receipt("a", "k1").unwrap(), Some(first.clone()));
        assert_eq!(store.receipt("b", "k1").unwrap(), None);
        // the same key again: nothing written, the first receipt returned
        let again = store.put(
            &record("a", 2),
            &qs[..1],
            &ys[..1],
            PutOptions {
                receipt: { Some(&receipt("k1", 200)) },
                ..PutOptions::default()
            },
        );
        match again {
            Err(StoreError::Receipted(r)) => assert_eq!(*r, first),
            other => panic!("{other:?}"),
        }
        assert_eq!(store.load("a").unwrap().unwrap().record.model_version, 1);
        // a delete keeps its receipt after the environment is gone
        let gone = receipt("k2", 204);
        assert!(store
            .delete_environment_with_receipt("a", Some(&gone))
            .unwrap());
        assert_eq!(store.receipt("a", "k2").unwrap(), Some(gone));
        // receipts older than the window are not answered, and are removed by the next write
        let mut old = receipt("k3", 200);
        old.created_at_ms -= 2 * super::super::receipt::RECEIPT_WINDOW_MS;
        store
            .put(
                &record("b", 1),
                &qs,
                &ys,
                PutOptions {
                    receipt: Some(&old),
                    ..PutOptions::default()
                },
            )
            .unwrap();
        assert_eq!(store.receipt("b", "k3").unwrap(), None);
        store
            .put(
                &record("b", 2),
                &qs,
                &ys,
                PutOptions {
                    receipt: Some(&receipt("k4", 200)),
                    ..PutOptions::default()
                },
            )
            .unwrap();
        let left: i64 = store
            .with(|c| Ok(c.query_row("SELECT COUNT(*) FROM receipts", [], |r| r.get(0))?))
            .unwrap();
        assert_eq!(left, 3, "k1, k2 and k4 stay, k3 is removed");
    }

    #[test]
    fn a_version_1_file_is_migrated_with_everything_in_it() {
        let dir = tempfile::tempdir().unwrap();
        let c = Connection::open(dir.path().join(DATABASE_FILE)).unwrap();
        c.execute_batch(
            "CREATE TABLE environments (name TEXT PRIMARY KEY NOT NULL, spec TEXT NOT NULL,
             kernel TEXT NOT NULL, gamma REAL NOT NULL, amplitude REAL NOT NULL,
             noise_std REAL NOT NULL, mean REAL NOT NULL, calibration TEXT NOT NULL,
             model_version INTEGER NOT NULL, max_samples INTEGER NOT NULL,
             created_at_ms INTEGER NOT NULL, updated_at_ms INTEGER NOT NULL);
             CREATE TABLE samples (environment TEXT NOT NULL REFERENCES environments(name)
             ON DELETE CASCADE, sequence INTEGER NOT NULL, configuration BLOB NOT NULL,
             distance REAL NOT NULL, segment INTEGER NOT NULL,
             PRIMARY KEY (environment, sequence)) WITHOUT ROWID;
             PRAGMA user_version = 1;",
        )
        .unwrap();
        let h = hyper();
        // the version-1 calibration: floats as bit patterns
        let bits = |x: f64| format!("f64:{:016x}", x.to_bits());
        let mut cal = serde_json::to_value(calibration()).unwrap();
        cal["knots"] = serde_json::json!([bits(0.0), bits(0.1 + 0.2)]);
        cal["scales"] = serde_json::json!([bits(1.5), bits(std::f64::consts::PI / 3.0)]);
        c.execute(
            "INSERT INTO environments VALUES ('a', '{}', 'fk_stacked', ?1, ?2, ?3, ?4, ?5, 3, 5,
             1000, 2000)",
            params![h.gamma, h.amplitude, h.noise_std, h.mean, cal.to_string()],
        )
        .unwrap();
        let (qs, ys) = samples(3, 0.0);
        for (i, (q, y)) in qs.iter().zip(&ys).enumerate() {
            c.execute(
                "INSERT INTO samples VALUES ('a', ?1, ?2, ?3, ?4)",
                params![i as i64, encode_floats(q), y, 1 + (i as i64) / 2],
            )
            .unwrap();
        }
        drop(c);
        let store = SqliteStore::open(dir.path()).unwrap();
        let back = store.load("a").unwrap().unwrap();
        assert_eq!(back.record.state, gp_state(calibration()));
        assert_eq!(back.record.model_version, 3);
        assert_eq!((back.configurations, back.distances), (qs, ys));
        assert_eq!(back.segments, vec![2, 1]);
        assert!(store.delete_environment("a").unwrap());
        assert_eq!(store.sample_count("a").unwrap(), 0);
    }

    #[test]
    fn a_newer_schema_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        drop(SqliteStore::open(dir.path()).unwrap());
        let c = Connection::open(dir.path().join(DATABASE_FILE)).unwrap();
        c.pragma_update(None, "user_version", 7).unwrap();
        drop(c);
        assert!(matches!(
            SqliteStore::open(dir.path()),
            Err(StoreError::Corrupt(_))
        ));
    }
}
