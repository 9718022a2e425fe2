//! End-to-end tests of `clearance serve`: the real binary on an ephemeral 127.0.0.1 port, a
//! fresh data directory per test, driven over HTTP exactly as a client would.
//!
//! Modules: `support` (the `TestApp` helper, specs, JSON helpers), `api` (every endpoint of
//! the contract), `errors` (every bad-input class, state unchanged), `field` (the workspace
//! field model), `connections` (idle and slow sockets, the connection cap, the drain
//! deadline), `recovery` (restart and SIGKILL, for every model kind), `attacks` (bounded
//! work under hostile input), `budgets` (memory for bodies across requests, parsing that
//! cannot amplify, `/suggest` by cost and cancelled), `costs` (admission by estimated cost, fits that stop with their
//! request), `storage` (quarantine, full disk, orphaned log), `oracle_http` (a stub sensor
//! over HTTP), `metrics` (with `exposition`, a strict parser of the Prometheus text format, and `scrape`, the page read by
//! prometheus-parse), `logs` (an operator's view: request lines, drain, start-up checks),
//! `binary` (the msgpack batch encoding: the same bits as JSON, negotiation, bad bodies),
//! `contract` (proto/openapi.yaml against the code and the real answers), `deploy` (deploy/
//! against the real flags of `clearance serve`, and the Grafana dashboard against a real
//! scrape), `examples` (examples/ are valid), `compression` (gzip both ways, the zip bomb),
//! `plan` (`clearance plan` against the real server), `readme` (every README command),
//! `python_client` (the Python client's pytest suite), `pg` (a throwaway PostgreSQL cluster),
//! `pg_tls` (TLS to it by `sslmode`), `postgres_store` (the PostgreSQL store against it), `replicas` (several servers on one
//! database: following, outages, SIGKILL), `retries` (idempotency keys, `If-Match`, pinned
//! versions), `spatial` (robots from URDF among 3D obstacles) and `training_async` (`PUT` with
//! `Prefer: respond-async`).

mod support;

mod api;
mod attacks;
mod binary;
mod budgets;
mod compression;
mod connections;
mod contract;
mod costs;
mod deploy;
mod errors;
mod examples;
mod exposition;
mod field;
mod learning;
mod logs;
mod metrics;
mod oracle_http;
mod pg;
mod pg_tls;
mod plan;
mod postgres_store;
mod python_client;
mod readme;
mod recovery;
mod replicas;
mod retries;
mod scrape;
mod spatial;
mod storage;
mod training_async;
mod ui;
