//! End-to-end tests of `clearance serve`: the real binary on an ephemeral 127.0.0.1 port, a
//! fresh data directory per test, driven over HTTP exactly as a client would.
//!
//! Modules: `support` (the `TestApp` helper, specs, JSON helpers), `api` (every endpoint of
//! the contract), `errors` (every bad-input class, state unchanged), `field` (the workspace
//! field model), `recovery` (restart and SIGKILL, for every model kind), `oracle_http` (a
//! stub sensor over HTTP), `metrics`, `contract` (proto/openapi.yaml against the code and the
//! real answers), `deploy` (deploy/ against the real flags of `clearance serve`), `examples`
//! (examples/ are valid).

mod support;

mod api;
mod contract;
mod deploy;
mod errors;
mod examples;
mod field;
mod metrics;
mod oracle_http;
mod plan;
mod recovery;
