//! The HTTP/JSON service: `clearance serve`.
//!
//! [`app`] builds the axum [`Router`] over an [`AppState`] (testable with
//! `tower::ServiceExt::oneshot`); [`run`] is the command: it opens the store in `--data-dir`,
//! prints `listening on ADDR` (the bound address) on stdout, rebuilds every stored
//! environment's model in the background (`/readyz` answers 503 until done, `/v1` too) and
//! serves until SIGTERM or ctrl-c, letting in-flight requests finish. [`serve_on`] and
//! [`spawn`] run the same server in-process, for benchmarks and tests.
//!
//! On SIGTERM or ctrl-c the server drains: `/readyz` answers 503 `draining` at once, requests
//! are still accepted for `--drain-delay-ms` (so that load balancers see the 503 and stop
//! sending), then the listener closes and in-flight requests finish, for at most
//! `--drain-timeout-ms`: after it the process exits even with requests in flight.
//!
//! Connections are served by [`conn::serve`]: header, write and connection-count bounds that a
//! slow or idle client cannot stretch.
//!
//! Layers, outermost first: request id (`x-request-id`, generated when absent, echoed in the
//! answer), gzip answers by `Accept-Encoding`, [`middleware::observe`] (the request's span,
//! metrics and one log line), panic -> JSON 500, gzip request bodies by `Content-Encoding`
//! ([`middleware::content_encoding`]: marked and bounded), body limit; then on `/v1` routes
//! (and the page's data routes under `/ui/api/`, see [`ui`]) the bearer token, the readiness
//! gate, the body read under its deadline and the server's memory budget for bodies
//! ([`bodies`]; gzip decoded there, its decoded bytes counted against the body limit),
//! admission under the global concurrency limit ([`concurrency`]: a bounded wait,
//! newest first, then JSON 503 with `Retry-After`) and the per-request timeout (JSON 504).

pub mod asynchronous;
pub mod background;
pub mod bodies;
pub mod concurrency;
pub mod condition_headers;
pub mod config;
pub mod conn;
pub mod error;
pub mod extract;
pub mod head_limits;
pub mod log_writer;
pub mod metrics;
pub mod middleware;
pub mod routes;
pub mod ui;

pub use background::{spawn, BackgroundServer};
pub use config::{checked, parse_listen, LogFormat, ServeArgs, ServeError};
pub use error::ApiError;

use crate::registry::{Registry, RegistryOptions};
use crate::store::{PostgresStore, SqliteStore, Store};
use axum::error_handling::HandleErrorLayer;
use axum::extract::DefaultBodyLimit;
use axum::routing::{delete, get, post, put, MethodRouter};
use axum::Router;
use std::future::Future;
use std::io::Write;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tower::ServiceBuilder;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::compression::{CompressionLayer, CompressionLevel};
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};

/// Every route as `(method, path template)`; the router is built from this list.
pub const ROUTES: &[(&str, &str)] = &[
    ("GET", "/healthz"),
    ("GET", "/readyz"),
    ("GET", "/metrics"),
    ("GET", "/v1/environments"),
    ("PUT", "/v1/environments/{name}"),
    ("GET", "/v1/environments/{name}"),
    ("DELETE", "/v1/environments/{name}"),
    ("POST", "/v1/environments/{name}/query"),
    ("POST", "/v1/environments/{name}/samples"),
    ("POST", "/v1/environments/{name}/suggest"),
    ("GET", "/ui"),
    ("GET", "/ui/app.js"),
    ("GET", "/ui/app.css"),
    ("GET", "/ui/config"),
    ("GET", "/ui/api/environments/{name}/scene"),
    ("POST", "/ui/api/environments/{name}/pose"),
    ("POST", "/ui/api/environments/{name}/plan"),
];

/// Shared state of the handlers.
#[derive(Clone, Debug)]
pub struct AppState {
    inner: Arc<Inner>,
}

#[derive(Debug)]
struct Inner {
    registry: Arc<Registry>,
    ready: AtomicBool,
    draining: AtomicBool,
    api_token: Option<String>,
    args: ServeArgs,
    metrics: metrics_exporter_prometheus::PrometheusHandle,
    environment_metrics: metrics::environments::EnvironmentMetrics,
    body_budget: Arc<bodies::BodyBudget>,
}

impl AppState {
    /// State over an (already opened) registry; not ready until [`AppState::set_ready`].
    pub fn new(registry: Arc<Registry>, args: &ServeArgs) -> Self {
        Self {
            inner: Arc::new(Inner {
                registry,
                ready: AtomicBool::new(false),
                draining: AtomicBool::new(false),
                api_token: args.api_token.clone().filter(|t| !t.is_empty()),
                args: args.clone(),
                metrics: metrics::install(),
                environment_metrics: Default::default(),
                body_budget: bodies::BodyBudget::new(
                    usize::try_from(args.max_body_memory_mb.saturating_mul(1 << 20))
                        .unwrap_or(usize::MAX),
                ),
            }),
        }
    }

    /// Opens the store (the database of `args.store`, else the SQLite file in
    /// `args.data_dir`; blocking) and makes an empty registry over it,
    /// after checking the flags: the token file is read, and a non-loopback `--listen` without
    /// a token is refused unless `--allow-unauthenticated` is given.
    pub fn open(args: &ServeArgs) -> Result<Self, ServeError> {
        let args = &checked(args)?;
        let store: Arc<dyn Store> = match &args.store {
            Some(url) => Arc::new(PostgresStore::open(&url.0)?),
            None => {
                let store = SqliteStore::open(&args.data_dir)?;
                if let Some(mb) = args.max_store_mb {
                    store.limit_size(mb << 20)?;
                }
                Arc::new(store)
            }
        };
        let options = RegistryOptions {
            max_batch: args.max_batch,
            pinned_versions: args.pinned_versions,
            max_trainings: args.max_trainings,
            oracle_allow: Arc::new(args.oracle_allow.clone()),
            write_timeout: Duration::from_millis(args.request_timeout_ms),
            admission: crate::registry::admission::Admission {
                max_memory_bytes: args.max_request_memory_mb.saturating_mul(1 << 20),
                max_distance_evaluations: args.max_distance_evaluations,
            },
            ..RegistryOptions::default()
        };
        Ok(Self::new(Arc::new(Registry::new(store, options)), args))
    }

    /// Loads every stored environment (blocking), then marks the state ready.
    pub fn rebuild(&self) -> Result<(), ServeError> {
        let started = std::time::Instant::now();
        let report = self.registry().rebuild().map_err(ServeError::Rebuild)?;
        for (name, reason) in &report.failed {
            tracing::error!(environment = %name, %reason, "stored environment could not be loaded; quarantined (not served until replaced or deleted)");
        }
        tracing::info!(
            environments = report.loaded,
            seconds = started.elapsed().as_secs_f64(),
            "models rebuilt; ready"
        );
        self.set_ready();
        Ok(())
    }

    /// The registry.
    pub fn registry(&self) -> &Arc<Registry> {
        &self.inner.registry
    }

    /// Marks the start-up rebuild as done.
    pub fn set_ready(&self) {
        self.inner.ready.store(true, Ordering::Release);
    }

    /// Whether the start-up rebuild is done.
    pub fn is_ready(&self) -> bool {
        self.inner.ready.load(Ordering::Acquire)
    }

    /// Marks the start of a drain: `/readyz` answers 503 `draining` from now on.
    pub fn start_draining(&self) {
        self.inner.draining.store(true, Ordering::Release);
    }

    /// Whether a drain has started.
    pub fn is_draining(&self) -> bool {
        self.inner.draining.load(Ordering::Acquire)
    }

    /// The per-environment series of `/metrics`.
    pub fn environment_metrics(&self) -> &metrics::environments::EnvironmentMetrics {
        &self.inner.environment_metrics
    }

    /// The memory every request body being read or answered may hold together.
    pub fn body_budget(&self) -> &Arc<bodies::BodyBudget> {
        &self.inner.body_budget
    }

    /// The configured bearer token.
    pub fn api_token(&self) -> Option<&str> {
        self.inner.api_token.as_deref()
    }

    /// The flags the state was made with.
    pub fn args(&self) -> &ServeArgs {
        &self.inner.args
    }

    /// The Prometheus text of `/metrics`: the recorder's families (with the process
    /// metrics) and the registry's state and per-environment series.
    pub fn metrics_text(&self) -> String {
        let mut out = metrics::render_recorder(&self.inner.metrics);
        let environments = self.registry().list();
        metrics::environments::render_server(
            &mut out,
            environments.len(),
            &self.registry().quarantine().list(),
            self.is_ready(),
            self.is_draining(),
        );
        let (queued, running, max) = self.registry().trainings().counts();
        metrics::environments::render_trainings(&mut out, queued, running, max);
        self.inner
            .environment_metrics
            .render(&environments, &mut out);
        out
    }
}

fn method_router(method: &str, path: &str) -> MethodRouter<AppState> {
    match (method, path) {
        ("GET", "/healthz") => get(routes::healthz),
        ("GET", "/readyz") => get(routes::readyz),
        ("GET", "/metrics") => get(routes::metrics),
        ("GET", "/v1/environments") => get(routes::list_environments),
        ("PUT", "/v1/environments/{name}") => put(routes::put_environment),
        ("GET", "/v1/environments/{name}") => get(routes::get_environment),
        ("DELETE", "/v1/environments/{name}") => delete(routes::delete_environment),
        ("POST", "/v1/environments/{name}/query") => post(routes::query),
        ("POST", "/v1/environments/{name}/samples") => post(routes::samples),
        ("POST", "/v1/environments/{name}/suggest") => post(routes::suggest),
        ("GET", "/ui") => get(ui::page),
        ("GET", "/ui/app.js") => get(ui::script),
        ("GET", "/ui/app.css") => get(ui::style),
        ("GET", "/ui/config") => get(ui::config),
        ("GET", "/ui/api/environments/{name}/scene") => get(ui::scene),
        ("POST", "/ui/api/environments/{name}/pose") => post(ui::pose),
        ("POST", "/ui/api/environments/{name}/plan") => post(ui::plan::plan),
        (m, p) => unreachable!("ROUTES lists {m} {p} without a handler"),
    }
}

/// How much longer than the request timeout a write's backstop timeout waits: enough for a
/// commit that began before the registry's deadline to finish and be answered.
const WRITE_COMMIT_GRACE: Duration = Duration::from_secs(30);

/// Whether a route changes stored state (its timeout is decided by the registry).
fn is_write(method: &str, path: &str) -> bool {
    matches!(method, "PUT" | "DELETE") || path.ends_with("/samples")
}

/// Whether a route answers with data and so goes through the API's layers (token, readiness,
/// body deadline, concurrency, timeout): `/v1` and the page's data routes; the probes, the
/// metrics and the page's own files do not.
fn is_api(path: &str) -> bool {
    path.starts_with("/v1/") || path.starts_with("/ui/api/")
}

/// The service's router over `state`.
pub fn app(state: AppState) -> Router {
    let args = state.args().clone();
    let (mut reads, mut writes) = (Router::new(), Router::new());
    let mut operations = Router::new();
    for &(method, path) in ROUTES {
        let route = method_router(method, path);
        match (is_api(path), is_write(method, path)) {
            (false, _) => operations = operations.route(path, route),
            (true, false) => reads = reads.route(path, route),
            (true, true) => writes = writes.route(path, route),
        }
    }
    // One concurrency limit for all of /v1. Bodies are read (under their own deadline) before
    // a permit is taken, so slow uploads cannot hold the permits. Reads and queries end at
    // the request timeout here; writes end at the same timeout inside the registry, where a
    // write that times out is abandoned before it commits (`registry::write`); the layer's
    // timeout for writes is only a backstop, later by the time a commit under way may take.
    let turns = (
        concurrency::ConcurrencyLimit::new(args.concurrency_limit),
        Duration::from_millis(args.queue_wait_ms),
    );
    let layers = |timeout: Duration| {
        ServiceBuilder::new()
            .layer(axum::middleware::from_fn_with_state(
                state.clone(),
                middleware::require_token,
            ))
            .layer(axum::middleware::from_fn_with_state(
                state.clone(),
                middleware::require_ready,
            ))
            .layer(axum::middleware::from_fn_with_state(
                state.clone(),
                middleware::read_body,
            ))
            .layer(axum::middleware::from_fn_with_state(
                turns.clone(),
                middleware::admit,
            ))
            .layer(HandleErrorLayer::new(middleware::middleware_error))
            .timeout(timeout)
    };
    let timeout = Duration::from_millis(args.request_timeout_ms);
    let api = reads
        .route_layer(layers(timeout))
        .merge(writes.route_layer(layers(timeout + WRITE_COMMIT_GRACE)));
    api.merge(operations)
        .fallback(routes::not_found)
        .method_not_allowed_fallback(routes::method_not_allowed)
        .layer(
            ServiceBuilder::new()
                .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
                // gzip answers for clients that send `Accept-Encoding: gzip`, at the fastest
                // level (the compression runs on the async threads as the body streams)
                .layer(CompressionLayer::new().quality(CompressionLevel::Fastest))
                .layer(axum::middleware::from_fn_with_state(
                    state.clone(),
                    middleware::observe,
                ))
                .layer(PropagateRequestIdLayer::x_request_id())
                .layer(axum::middleware::from_fn(head_limits::head_limits))
                .layer(CatchPanicLayer::custom(middleware::panic_response))
                // gzip request bodies: checked and bounded here, decoded as `read_body` reads
                .layer(axum::middleware::from_fn_with_state(
                    state.clone(),
                    middleware::content_encoding,
                ))
                .layer(axum::Extension(extract::BodyLimit(args.body_limit)))
                // one more row than the batch limit decodes, so that the registry says how many
                .layer(axum::Extension(clearance_api::limits::DecodeLimits::rows(
                    args.max_batch.saturating_add(1),
                )))
                .layer(DefaultBodyLimit::max(args.body_limit)),
        )
        .with_state(state)
}

/// Logs to stderr, as text or JSON, filtered by `RUST_LOG` (default `info`). A second call
/// keeps the first subscriber.
pub fn init_tracing(format: LogFormat) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(log_writer::stderr())
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    let _already_set = match format {
        LogFormat::Text => builder.try_init(),
        LogFormat::Json => builder.json().try_init(),
    };
}

/// Resolves on ctrl-c or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        if tokio::signal::ctrl_c().await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = terminate => {},
    }
    tracing::info!("shutdown signal received; finishing in-flight requests");
}

/// Runs the service until SIGTERM or ctrl-c (the `clearance serve` command).
pub fn run(args: ServeArgs) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    init_tracing(args.log_format);
    let args = checked(&args)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("clearance-worker")
        .build()?;
    let result = runtime.block_on(async {
        let address = args.listen;
        let listener = tokio::net::TcpListener::bind(address)
            .await
            .map_err(|source| ServeError::Bind { address, source })?;
        serve(listener, args, shutdown_signal(), true).await
    });
    // the drain is over (or its deadline passed): blocking work still running is a cancelled
    // computation winding down or a commit that no answer waits for (a transaction: whole or
    // absent after a restart); it gets a moment, then the process exits
    runtime.shutdown_timeout(Duration::from_secs(2));
    Ok(result?)
}

/// Serves on `listener` until SIGTERM or ctrl-c: opens the store, rebuilds the models in the
/// background, serves. Prints nothing on stdout.
pub async fn serve_on(
    listener: tokio::net::TcpListener,
    args: ServeArgs,
) -> Result<(), ServeError> {
    serve(listener, args, shutdown_signal(), false).await
}

/// [`serve_on`] until `shutdown` resolves.
pub async fn serve_with_shutdown(
    listener: tokio::net::TcpListener,
    args: ServeArgs,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    serve(listener, args, shutdown, false).await
}

async fn serve(
    listener: tokio::net::TcpListener,
    args: ServeArgs,
    shutdown: impl Future<Output = ()> + Send + 'static,
    announce: bool,
) -> Result<(), ServeError> {
    let address = listener.local_addr()?;
    let open_args = args.clone();
    let state = tokio::task::spawn_blocking(move || AppState::open(&open_args))
        .await
        .map_err(|_| ServeError::Panicked("opening the store"))??;
    serve_state(listener, state, shutdown, announce, address).await
}

async fn serve_state(
    listener: tokio::net::TcpListener,
    state: AppState,
    shutdown: impl Future<Output = ()> + Send + 'static,
    announce: bool,
    address: SocketAddr,
) -> Result<(), ServeError> {
    tracing::info!(
        %address,
        store = %state.registry().store_location(),
        version = env!("CARGO_PKG_VERSION"),
        "serving"
    );
    if state.api_token().is_none() {
        if address.ip().is_loopback() {
            tracing::warn!(
                %address,
                "no API token: /v1 (including writes) accepts any request from this host"
            );
        } else {
            tracing::warn!(
                %address,
                "no API token and --allow-unauthenticated: /v1 (including writes) accepts any \
                 request from anyone who can reach this address"
            );
        }
    }
    if announce {
        let mut stdout = std::io::stdout().lock();
        writeln!(stdout, "listening on {address}")?;
        stdout.flush()?;
    }
    let rebuild_state = state.clone();
    // over a shared store: hear of changes from now on, apply them once the rebuild is done
    let changes = state.registry().watch_store();
    let follow_every = Duration::from_millis(state.args().reconcile_interval_ms);
    let follow_task = tokio::spawn(async move {
        let registry = rebuild_state.registry().clone();
        let rebuilt = tokio::task::spawn_blocking(move || rebuild_state.rebuild()).await;
        match rebuilt {
            Ok(Ok(())) => {
                // trainings accepted with `Prefer: respond-async` before the restart
                if let Err(e) = registry.resume_trainings().await {
                    tracing::error!(error = %e, "the pending trainings could not be read");
                }
            }
            Ok(Err(e)) => {
                tracing::error!(error = %e, "start-up rebuild failed; /readyz stays 503");
                return;
            }
            Err(_) => {
                tracing::error!("start-up rebuild panicked; /readyz stays 503");
                return;
            }
        }
        if let Some(changes) = changes {
            registry.follow(changes, follow_every).await;
        }
    });
    let upkeep = metrics::install();
    let upkeep_task = tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_secs(5));
        loop {
            tick.tick().await;
            upkeep.run_upkeep();
        }
    });
    let drain_delay = Duration::from_millis(state.args().drain_delay_ms);
    let drain_state = state.clone();
    let drain = async move {
        shutdown.await;
        drain_state.start_draining();
        tracing::info!(
            drain_delay_ms = drain_delay.as_millis() as u64,
            "draining: /readyz answers 503; still accepting requests for the drain delay, then \
             finishing those in flight"
        );
        tokio::time::sleep(drain_delay).await;
    };
    let limits = conn::ConnectionLimits::from_args(state.args());
    let drained = conn::serve(listener, app(state), limits, drain).await;
    upkeep_task.abort();
    follow_task.abort();
    match drained {
        conn::Drained::Cleanly => tracing::info!("server stopped"),
        conn::Drained::TimedOut(open) => tracing::warn!(
            connections = open,
            drain_timeout_ms = limits.drain_timeout.as_millis() as u64,
            "server stopped at the drain timeout; requests still in flight were dropped"
        ),
    }
    log_writer::flush();
    Ok(())
}

#[cfg(test)]
mod fuzz;
#[cfg(test)]
mod tests;
