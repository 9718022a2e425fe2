//! The PostgreSQL schema and its migrations.
//!
//! `clearance_migrations` holds one row per applied migration (its version and when it was
//! applied). At open, every replica takes one advisory lock and, in one transaction, applies
//! the migrations the database lacks, in order; replicas starting together wait for each other
//! and the later ones find nothing to do. A database migrated by a newer build (a version this
//! build does not know) is refused rather than written with an older layout.

use super::LOCK_CLASS;
use crate::store::{Result, StoreError};
use deadpool_postgres::Pool;

/// The schema version this code writes (the last migration).
pub const SCHEMA_VERSION: i32 = 2;

/// The second key of the migrations' advisory lock (environments use hashes of their names).
const MIGRATION_LOCK: i32 = 0;

/// The migrations, in order: `MIGRATIONS[i]` brings the schema from version `i` to `i + 1`.
const MIGRATIONS: &[&str] = &[
    "
CREATE TABLE environments (
    name TEXT PRIMARY KEY,
    spec TEXT NOT NULL,
    model_state BYTEA NOT NULL,
    model_version BIGINT NOT NULL,
    max_samples BIGINT NOT NULL,
    created_at_ms BIGINT NOT NULL,
    updated_at_ms BIGINT NOT NULL
);
CREATE TABLE samples (
    environment TEXT NOT NULL REFERENCES environments(name) ON DELETE CASCADE,
    sequence BIGINT NOT NULL,
    configuration BYTEA NOT NULL,
    distance DOUBLE PRECISION NOT NULL,
    segment BIGINT NOT NULL,
    PRIMARY KEY (environment, sequence)
);",
    "
CREATE TABLE receipts (
    environment TEXT NOT NULL,
    key TEXT NOT NULL,
    fingerprint BYTEA NOT NULL,
    status INTEGER NOT NULL,
    body BYTEA NOT NULL,
    created_at_ms BIGINT NOT NULL,
    PRIMARY KEY (environment, key)
);
CREATE INDEX receipts_by_age ON receipts (created_at_ms);
CREATE TABLE pending_trainings (
    environment TEXT PRIMARY KEY,
    spec TEXT NOT NULL,
    accepted_at_ms BIGINT NOT NULL
);",
];

/// Brings the database to [`SCHEMA_VERSION`] in one transaction.
pub(super) async fn migrate(pool: &Pool) -> Result<()> {
    let mut client = pool.get().await?;
    let tx = client.transaction().await?;
    tx.execute(
        "SELECT pg_advisory_xact_lock($1, $2)",
        &[&LOCK_CLASS, &MIGRATION_LOCK],
    )
    .await?;
    tx.batch_execute(
        "CREATE TABLE IF NOT EXISTS clearance_migrations (
             version INTEGER PRIMARY KEY,
             applied_at TIMESTAMPTZ NOT NULL DEFAULT now()
         )",
    )
    .await?;
    let current: i32 = tx
        .query_one(
            "SELECT COALESCE(MAX(version), 0) FROM clearance_migrations",
            &[],
        )
        .await?
        .get(0);
    if current > SCHEMA_VERSION {
        return Err(StoreError::Corrupt(format!(
            "schema version {current} is not supported (this build reads versions up to \
             {SCHEMA_VERSION})"
        )));
    }
    for (version, sql) in (1..).zip(MIGRATIONS).skip(current as usize) {
        tx.batch_execute(sql).await?;
        tx.execute(
            "INSERT INTO clearance_migrations (version) VALUES ($1)",
            &[&version],
        )
        .await?;
        tracing::info!(version, "store schema migrated");
    }
    tx.commit().await?;
    Ok(())
}
