//! The shared store: one PostgreSQL database that several replicas of the service write and
//! follow (`--store postgres://USER:PASSWORD@HOST:PORT/DATABASE`).
//!
//! The driver is tokio-postgres with a deadpool pool, both driven on a small runtime of the
//! store's own (two threads named `clearance-pg`), so the blocking [`Store`] methods can be
//! called from any thread that may block. Every method is bounded by [`STATEMENT_TIMEOUT`]; a
//! database that cannot be reached answers [`StoreError::Unavailable`] at once (no connection)
//! or within that bound.
//!
//! Schema (versioned in `clearance_migrations`, applied at open: see `postgres/schema.rs`): the
//! same two tables as the SQLite store, `environments` and `samples`, with configurations as
//! `bytea` of little-endian `f64`s and distances as `float8` (sent in the binary protocol, so
//! every float is stored and read back bit for bit).
//!
//! A write is one transaction that
//! 1. takes the environment's transaction-scoped advisory lock, so writes to one environment
//!    are serialised across every replica by the database;
//! 2. checks the stored version against the version the write was built on (`v - 1` for a
//!    write of version `v`, none for a new environment) and refuses with
//!    [`StoreError::Conflict`] when another replica wrote first;
//! 3. writes, then `pg_notify('clearance_changes', name)`, delivered to every listener when
//!    (and only when) the transaction commits; see `postgres/listen.rs`.

mod listen;
mod schema;
pub mod tls;

pub use schema::SCHEMA_VERSION as PG_SCHEMA_VERSION;

use super::{
    check_lengths, encode_floats, EnvironmentRecord, ModelState, ModelUpdate, PendingTraining,
    PutOptions, Receipt, Result, SampleRows, Store, StoreError, StoreEvent, StoredEnvironment,
    StoredVersion,
};
use deadpool_postgres::{Manager, ManagerConfig, Pool, RecyclingMethod};
use std::future::Future;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio_postgres::IsolationLevel;

/// A transaction of the driver (the pool's derefs to it).
type Tx<'a> = tokio_postgres::Transaction<'a>;

/// The most any one store operation may take (a connection, a transaction) before it is
/// answered [`StoreError::Unavailable`].
pub const STATEMENT_TIMEOUT: Duration = Duration::from_secs(20);
/// How long opening a connection may take.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);
/// Connections in the pool (writes are short transactions; reads never use the store).
const POOL_SIZE: usize = 8;
/// The channel of the change notifications.
pub(crate) const CHANNEL: &str = "clearance_changes";
/// The first key of the advisory locks (`'CLEA'`), the second is the name's hash.
const LOCK_CLASS: i32 = 0x434c_4541;

/// Whether a driver error means "the database cannot be reached now" rather than "the
/// database refused this": no server answer at all (I/O, a closed connection), or a server
/// answer of class 08 (connection exception), 53 (insufficient resources) or 57P (shutting
/// down, starting up).
pub(crate) fn is_outage(e: &tokio_postgres::Error) -> bool {
    match e.code() {
        None => true,
        Some(code) => {
            let code = code.code();
            code.starts_with("08") || code.starts_with("53") || code.starts_with("57P")
        }
    }
}

impl From<tokio_postgres::Error> for StoreError {
    /// An error of the driver: a closed connection, an I/O failure or a server that is
    /// shutting down or starting is [`StoreError::Unavailable`]; an answer of a working
    /// server is [`StoreError::Database`].
    fn from(e: tokio_postgres::Error) -> Self {
        if is_outage(&e) {
            StoreError::Unavailable(e.to_string())
        } else {
            StoreError::Database {
                backend: "postgres",
                source: Box::new(e),
            }
        }
    }
}

impl From<deadpool_postgres::PoolError> for StoreError {
    fn from(e: deadpool_postgres::PoolError) -> Self {
        use deadpool_postgres::{HookError, PoolError};
        match e {
            PoolError::Backend(e) => e.into(),
            PoolError::PostCreateHook(HookError::Backend(e)) => e.into(),
            PoolError::PostCreateHook(HookError::Message(m)) => StoreError::Unavailable(m.into()),
            PoolError::Timeout(t) => {
                StoreError::Unavailable(format!("no database connection in time ({t:?})"))
            }
            PoolError::Closed => StoreError::Unavailable("the connection pool is closed".into()),
            PoolError::NoRuntimeSpecified => {
                StoreError::Config("the connection pool has no runtime".into())
            }
        }
    }
}

/// The PostgreSQL store. Methods block: call them from blocking threads, not async workers.
pub struct PostgresStore {
    runtime: Option<tokio::runtime::Runtime>,
    handle: tokio::runtime::Handle,
    pool: Pool,
    config: tokio_postgres::Config,
    tls: tls::Tls,
    location: String,
    available: Arc<AtomicBool>,
}

impl std::fmt::Debug for PostgresStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PostgresStore")
            .field("location", &self.location)
            .field("available", &self.is_available())
            .finish()
    }
}

impl Drop for PostgresStore {
    fn drop(&mut self) {
        // never blocks, so a store may be dropped on an async thread
        if let Some(runtime) = self.runtime.take() {
            runtime.shutdown_background();
        }
    }
}

/// The connection string without its password: `postgres://USER@HOST:PORT/DATABASE`.
fn redacted(config: &tokio_postgres::Config) -> String {
    use tokio_postgres::config::Host;
    let hosts: Vec<String> = config
        .get_hosts()
        .iter()
        .zip(config.get_ports().iter().chain(std::iter::repeat(&5432)))
        .map(|(host, port)| match host {
            Host::Tcp(h) => format!("{h}:{port}"),
            #[cfg(unix)]
            Host::Unix(path) => format!("{}:{port}", path.display()),
        })
        .collect();
    format!(
        "postgres://{}@{}/{}",
        config.get_user().unwrap_or(""),
        hosts.join(","),
        config.get_dbname().unwrap_or("")
    )
}

impl PostgresStore {
    /// Connects to the database of `url` (a `postgres://` URL; TLS by its `sslmode` and
    /// `sslrootcert`, as libpq reads them: `disable`, `prefer` (the default), `require`,
    /// `verify-ca`, `verify-full`), applies the schema migrations this build knows, and
    /// checks that the schema is not newer than this build. Blocking.
    pub fn open(url: &str) -> Result<Self> {
        let (url, tls) = tls::configure(url)?;
        let mut config: tokio_postgres::Config = url
            .parse()
            .map_err(|e| StoreError::Config(format!("the connection string: {e}")))?;
        config
            .ssl_mode(tls.mode.driver_mode())
            .connect_timeout(CONNECT_TIMEOUT)
            .keepalives(true)
            .keepalives_idle(Duration::from_secs(10))
            .application_name("clearance");
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("clearance-pg")
            .enable_all()
            .build()
            .map_err(|e| StoreError::Config(format!("the store's runtime: {e}")))?;
        let manager = Manager::from_config(
            config.clone(),
            tls.connector.clone(),
            ManagerConfig {
                recycling_method: RecyclingMethod::Verified,
            },
        );
        let pool = Pool::builder(manager)
            .max_size(POOL_SIZE)
            .runtime(deadpool_postgres::Runtime::Tokio1)
            .wait_timeout(Some(STATEMENT_TIMEOUT))
            .create_timeout(Some(CONNECT_TIMEOUT))
            .recycle_timeout(Some(CONNECT_TIMEOUT))
            .build()
            .map_err(|e| StoreError::Config(format!("the connection pool: {e}")))?;
        let store = Self {
            handle: runtime.handle().clone(),
            runtime: Some(runtime),
            pool,
            location: format!("{} (sslmode {:?})", redacted(&config), tls.mode),
            config,
            tls,
            available: Arc::new(AtomicBool::new(false)),
        };
        let pool = store.pool.clone();
        store.block(async move { schema::migrate(&pool).await })?;
        Ok(store)
    }

    /// Runs `work` on the store's runtime and waits for it, bounded by [`STATEMENT_TIMEOUT`];
    /// an outage marks the store unavailable, a success available.
    fn block<T: Send + 'static>(
        &self,
        work: impl Future<Output = Result<T>> + Send + 'static,
    ) -> Result<T> {
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        self.handle.spawn(async move {
            let outcome = match tokio::time::timeout(STATEMENT_TIMEOUT, work).await {
                Ok(outcome) => outcome,
                Err(_) => Err(StoreError::Unavailable(format!(
                    "no answer from the database within {} s",
                    STATEMENT_TIMEOUT.as_secs()
                ))),
            };
            let _receiver_gone = tx.send(outcome);
        });
        let outcome = rx
            .recv()
            .unwrap_or_else(|_| Err(StoreError::Unavailable("the store is shutting down".into())));
        match &outcome {
            Ok(_) => self.available.store(true, Ordering::Release),
            Err(StoreError::Unavailable(_)) => self.available.store(false, Ordering::Release),
            Err(_) => {}
        }
        outcome
    }
}

/// Takes the environment's advisory lock for the rest of the transaction.
async fn lock(tx: &Tx<'_>, name: &str) -> Result<()> {
    tx.execute(
        "SELECT pg_advisory_xact_lock($1, hashtext($2))",
        &[&LOCK_CLASS, &name],
    )
    .await?;
    Ok(())
}

/// The stored version of `name`, if stored.
async fn stored_version(client: &Tx<'_>, name: &str) -> Result<Option<StoredVersion>> {
    let row = client
        .query_opt(
            "SELECT model_version, created_at_ms FROM environments WHERE name = $1",
            &[&name],
        )
        .await?;
    Ok(row.map(|r| StoredVersion {
        name: name.to_string(),
        model_version: r.get::<_, i64>(0) as u64,
        created_at_ms: r.get(1),
    }))
}

/// Refuses a write of `version` unless the stored version is `version - 1` (none for 1).
fn check_version(name: &str, version: u64, found: Option<StoredVersion>) -> Result<()> {
    let expected = version.saturating_sub(1);
    if found.as_ref().map_or(0, |f| f.model_version) == expected {
        return Ok(());
    }
    Err(StoreError::Conflict {
        name: name.to_string(),
        expected,
        found,
    })
}

/// Tells every listener, at commit, what is stored now: `VERSION CREATED_AT_MS NAME`, or
/// `- - NAME` for a removal (see `postgres/listen.rs`).
async fn notify(tx: &Tx<'_>, name: &str, stored: Option<(u64, i64)>) -> Result<()> {
    let payload = match stored {
        Some((version, created)) => format!("{version} {created} {name}"),
        None => format!("- - {name}"),
    };
    tx.execute("SELECT pg_notify($1, $2)", &[&CHANNEL, &payload])
        .await?;
    Ok(())
}

/// The receipt of `key` on `environment`, unless it is older than the window.
async fn stored_receipt(tx: &Tx<'_>, environment: &str, key: &str) -> Result<Option<Receipt>> {
    let row = tx
        .query_opt(
            "SELECT fingerprint, status, body, created_at_ms FROM receipts
             WHERE environment = $1 AND key = $2",
            &[&environment, &key],
        )
        .await?;
    let Some(row) = row else {
        return Ok(None);
    };
    Receipt::from_columns(
        environment,
        key,
        row.get(0),
        i64::from(row.get::<_, i32>(1)),
        row.get(2),
        row.get(3),
    )
}

/// Refuses the write when its receipt's key is already recorded for `environment` (the
/// environment's advisory lock is held, so two replicas cannot both record one key).
async fn check_receipt(tx: &Tx<'_>, environment: &str, receipt: Option<&Receipt>) -> Result<()> {
    let Some(receipt) = receipt else {
        return Ok(());
    };
    match stored_receipt(tx, environment, &receipt.key).await? {
        Some(stored) => Err(StoreError::Receipted(Box::new(stored))),
        None => Ok(()),
    }
}

/// Records the write's receipt, removing the receipts that left the window.
async fn record_receipt(tx: &Tx<'_>, receipt: Option<&Receipt>) -> Result<()> {
    let Some(r) = receipt else {
        return Ok(());
    };
    tx.execute(
        "DELETE FROM receipts WHERE created_at_ms < $1",
        &[&(r.created_at_ms - super::receipt::RECEIPT_WINDOW_MS)],
    )
    .await?;
    tx.execute(
        "INSERT INTO receipts (environment, key, fingerprint, status, body, created_at_ms)
         VALUES ($1, $2, $3, $4, $5, $6)
         ON CONFLICT (environment, key) DO UPDATE SET fingerprint = EXCLUDED.fingerprint,
         status = EXCLUDED.status, body = EXCLUDED.body, created_at_ms = EXCLUDED.created_at_ms",
        &[
            &r.environment,
            &r.key,
            &r.fingerprint.as_slice(),
            &i32::from(r.status),
            &r.body,
            &r.created_at_ms,
        ],
    )
    .await?;
    Ok(())
}

/// Inserts samples with sequence numbers from `first`, all in `segment`, in one statement.
async fn insert_samples(
    tx: &Tx<'_>,
    name: &str,
    first: i64,
    segment: i64,
    configurations: &[Vec<u8>],
    distances: &[f64],
) -> Result<()> {
    if configurations.is_empty() {
        return Ok(());
    }
    tx.execute(
        "INSERT INTO samples (environment, sequence, configuration, distance, segment)
         SELECT $1, $2 + s.i - 1, s.c, s.d, $3
         FROM unnest($4::bytea[], $5::float8[]) WITH ORDINALITY AS s(c, d, i)",
        &[&name, &first, &segment, &configurations, &distances],
    )
    .await?;
    Ok(())
}

/// One environment with its samples, read in the caller's snapshot.
async fn load_one(client: &Tx<'_>, name: &str) -> Result<Option<StoredEnvironment>> {
    let Some(row) = client
        .query_opt(
            "SELECT spec, model_state, model_version, max_samples, created_at_ms, updated_at_ms
             FROM environments WHERE name = $1",
            &[&name],
        )
        .await?
    else {
        return Ok(None);
    };
    let state: Vec<u8> = row.get(1);
    let state =
        ModelState::decode(&state).map_err(|e| StoreError::Corrupt(format!("{name}: {e}")))?;
    let record = EnvironmentRecord {
        name: name.to_string(),
        spec: row.get(0),
        state,
        model_version: row.get::<_, i64>(2) as u64,
        max_samples: row.get::<_, i64>(3) as usize,
        created_at_ms: row.get(4),
        updated_at_ms: row.get(5),
    };
    let rows = client
        .query(
            "SELECT configuration, distance, segment FROM samples WHERE environment = $1
             ORDER BY sequence",
            &[&name],
        )
        .await?;
    let mut samples = SampleRows::default();
    for r in rows {
        samples.push(name, r.get(0), r.get(1), r.get(2))?;
    }
    Ok(Some(samples.of(record)))
}

/// A read-only transaction over one snapshot.
async fn snapshot(
    client: &mut deadpool_postgres::Object,
) -> Result<deadpool_postgres::Transaction<'_>> {
    Ok(client
        .build_transaction()
        .isolation_level(IsolationLevel::RepeatableRead)
        .read_only(true)
        .start()
        .await?)
}

impl Store for PostgresStore {
    fn load_all(&self) -> Result<Vec<StoredEnvironment>> {
        let pool = self.pool.clone();
        self.block(async move {
            let mut client = pool.get().await?;
            let tx = snapshot(&mut client).await?;
            let names: Vec<String> = tx
                .query("SELECT name FROM environments ORDER BY name", &[])
                .await?
                .iter()
                .map(|r| r.get(0))
                .collect();
            let mut all = Vec::with_capacity(names.len());
            for name in &names {
                if let Some(environment) = load_one(&tx, name).await? {
                    all.push(environment);
                }
            }
            tx.commit().await?;
            Ok(all)
        })
    }

    fn load(&self, name: &str) -> Result<Option<StoredEnvironment>> {
        let (pool, name) = (self.pool.clone(), name.to_string());
        self.block(async move {
            let mut client = pool.get().await?;
            let tx = snapshot(&mut client).await?;
            let environment = load_one(&tx, &name).await?;
            tx.commit().await?;
            Ok(environment)
        })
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
        let blobs: Vec<Vec<u8>> = configurations.iter().map(|q| encode_floats(q)).collect();
        let (pool, record, distances) = (self.pool.clone(), record.clone(), distances.to_vec());
        let receipt = receipt.cloned();
        self.block(async move {
            let mut client = pool.get().await?;
            let tx = client.transaction().await?;
            let name = record.name.as_str();
            lock(&tx, name).await?;
            check_receipt(&tx, name, receipt.as_ref()).await?;
            let done = tx
                .execute(
                    "DELETE FROM pending_trainings WHERE environment = $1 AND
                     ($2::BIGINT IS NULL OR accepted_at_ms = $2)",
                    &[&name, &pending],
                )
                .await?;
            if pending.is_some() && done == 0 {
                return Err(StoreError::Superseded(name.to_string()));
            }
            let found = stored_version(&tx, name).await?;
            let created = found
                .as_ref()
                .map_or(record.created_at_ms, |f| f.created_at_ms);
            check_version(name, record.model_version, found)?;
            tx.execute("DELETE FROM samples WHERE environment = $1", &[&name])
                .await?;
            let version = record.model_version as i64;
            tx.execute(
                "INSERT INTO environments (name, spec, model_state, model_version, max_samples,
                 created_at_ms, updated_at_ms) VALUES ($1, $2, $3, $4, $5, $6, $7)
                 ON CONFLICT (name) DO UPDATE SET spec = EXCLUDED.spec,
                 model_state = EXCLUDED.model_state, model_version = EXCLUDED.model_version,
                 max_samples = EXCLUDED.max_samples, updated_at_ms = EXCLUDED.updated_at_ms",
                &[
                    &name,
                    &record.spec,
                    &state,
                    &version,
                    &(record.max_samples as i64),
                    &record.created_at_ms,
                    &record.updated_at_ms,
                ],
            )
            .await?;
            insert_samples(&tx, name, 0, version, &blobs, &distances).await?;
            record_receipt(&tx, receipt.as_ref()).await?;
            notify(&tx, name, Some((record.model_version, created))).await?;
            tx.commit().await?;
            Ok(())
        })
    }

    fn accept_training(&self, pending: &PendingTraining, receipt: Option<&Receipt>) -> Result<()> {
        let (pool, pending, receipt) = (self.pool.clone(), pending.clone(), receipt.cloned());
        self.block(async move {
            let mut client = pool.get().await?;
            let tx = client.transaction().await?;
            lock(&tx, &pending.name).await?;
            check_receipt(&tx, &pending.name, receipt.as_ref()).await?;
            tx.execute(
                "INSERT INTO pending_trainings (environment, spec, accepted_at_ms)
                 VALUES ($1, $2, $3) ON CONFLICT (environment) DO UPDATE SET
                 spec = EXCLUDED.spec, accepted_at_ms = EXCLUDED.accepted_at_ms",
                &[&pending.name, &pending.spec, &pending.accepted_at_ms],
            )
            .await?;
            record_receipt(&tx, receipt.as_ref()).await?;
            tx.commit().await?;
            Ok(())
        })
    }

    fn pending_trainings(&self) -> Result<Vec<PendingTraining>> {
        let pool = self.pool.clone();
        self.block(async move {
            let client = pool.get().await?;
            let rows = client
                .query(
                    "SELECT environment, spec, accepted_at_ms FROM pending_trainings
                     ORDER BY environment",
                    &[],
                )
                .await?;
            Ok(rows
                .iter()
                .map(|r| PendingTraining {
                    name: r.get(0),
                    spec: r.get(1),
                    accepted_at_ms: r.get(2),
                })
                .collect())
        })
    }

    fn abandon_training(&self, name: &str, accepted_at_ms: i64) -> Result<()> {
        let (pool, name) = (self.pool.clone(), name.to_string());
        self.block(async move {
            let client = pool.get().await?;
            client
                .execute(
                    "DELETE FROM pending_trainings WHERE environment = $1 AND accepted_at_ms = $2",
                    &[&name, &accepted_at_ms],
                )
                .await?;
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
        let blobs: Vec<Vec<u8>> = configurations.iter().map(|q| encode_floats(q)).collect();
        let (pool, name, distances) = (self.pool.clone(), name.to_string(), distances.to_vec());
        let update = update.clone();
        let receipt = receipt.cloned();
        self.block(async move {
            let mut client = pool.get().await?;
            let tx = client.transaction().await?;
            let name = name.as_str();
            lock(&tx, name).await?;
            check_receipt(&tx, name, receipt.as_ref()).await?;
            let Some(found) = stored_version(&tx, name).await? else {
                return Err(StoreError::NotFound(name.to_string()));
            };
            let created = found.created_at_ms;
            check_version(name, update.model_version, Some(found))?;
            let segment = update.model_version as i64;
            tx.execute(
                "UPDATE environments SET model_state = $2, model_version = $3,
                 updated_at_ms = $4 WHERE name = $1",
                &[&name, &state, &segment, &update.updated_at_ms],
            )
            .await?;
            let next: i64 = tx
                .query_one(
                    "SELECT COALESCE(MAX(sequence) + 1, 0) FROM samples WHERE environment = $1",
                    &[&name],
                )
                .await?
                .get(0);
            insert_samples(&tx, name, next, segment, &blobs, &distances).await?;
            let count: i64 = tx
                .query_one(
                    "SELECT COUNT(*) FROM samples WHERE environment = $1",
                    &[&name],
                )
                .await?
                .get(0);
            let excess = count - keep_at_most as i64;
            if excess > 0 {
                tx.execute(
                    "DELETE FROM samples WHERE environment = $1 AND sequence IN
                     (SELECT sequence FROM samples WHERE environment = $1
                      ORDER BY sequence LIMIT $2)",
                    &[&name, &excess],
                )
                .await?;
            }
            if excess > 0 || update.refactorised {
                tx.execute(
                    "UPDATE samples SET segment = $2 WHERE environment = $1",
                    &[&name, &segment],
                )
                .await?;
            }
            record_receipt(&tx, receipt.as_ref()).await?;
            notify(&tx, name, Some((update.model_version, created))).await?;
            tx.commit().await?;
            Ok(())
        })
    }

    fn delete_environment_with_receipt(
        &self,
        name: &str,
        receipt: Option<&Receipt>,
    ) -> Result<bool> {
        let (pool, name) = (self.pool.clone(), name.to_string());
        let receipt = receipt.cloned();
        self.block(async move {
            let mut client = pool.get().await?;
            let tx = client.transaction().await?;
            lock(&tx, &name).await?;
            check_receipt(&tx, &name, receipt.as_ref()).await?;
            tx.execute("DELETE FROM samples WHERE environment = $1", &[&name])
                .await?;
            let pending = tx
                .execute(
                    "DELETE FROM pending_trainings WHERE environment = $1",
                    &[&name],
                )
                .await?;
            let removed = tx
                .execute("DELETE FROM environments WHERE name = $1", &[&name])
                .await?
                + pending;
            // a delete of nothing is answered 404: no receipt, so that a retry is answered so too
            if removed > 0 {
                notify(&tx, &name, None).await?;
                record_receipt(&tx, receipt.as_ref()).await?;
            }
            tx.commit().await?;
            Ok(removed > 0)
        })
    }

    fn receipt(&self, environment: &str, key: &str) -> Result<Option<Receipt>> {
        let (pool, environment, key) =
            (self.pool.clone(), environment.to_string(), key.to_string());
        self.block(async move {
            let mut client = pool.get().await?;
            let tx = client.transaction().await?;
            let receipt = stored_receipt(&tx, &environment, &key).await?;
            tx.commit().await?;
            Ok(receipt)
        })
    }

    fn sample_count(&self, name: &str) -> Result<usize> {
        let (pool, name) = (self.pool.clone(), name.to_string());
        self.block(async move {
            let client = pool.get().await?;
            let n: i64 = client
                .query_one(
                    "SELECT COUNT(*) FROM samples WHERE environment = $1",
                    &[&name],
                )
                .await?
                .get(0);
            Ok(n as usize)
        })
    }

    fn location(&self) -> String {
        self.location.clone()
    }

    fn versions(&self) -> Result<Vec<StoredVersion>> {
        let pool = self.pool.clone();
        self.block(async move {
            let client = pool.get().await?;
            let rows = client
                .query(
                    "SELECT name, model_version, created_at_ms FROM environments ORDER BY name",
                    &[],
                )
                .await?;
            Ok(rows
                .iter()
                .map(|r| StoredVersion {
                    name: r.get(0),
                    model_version: r.get::<_, i64>(1) as u64,
                    created_at_ms: r.get(2),
                })
                .collect())
        })
    }

    fn watch(&self) -> Option<tokio::sync::mpsc::UnboundedReceiver<StoreEvent>> {
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        self.handle.spawn(listen::listen(
            self.config.clone(),
            self.tls.connector.clone(),
            self.available.clone(),
            tx,
        ));
        Some(rx)
    }

    fn is_available(&self) -> bool {
        self.available.load(Ordering::Acquire)
    }
}
