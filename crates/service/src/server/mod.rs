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
//! sending), then the listener closes and in-flight requests finish.
//!
//! Layers, outermost first: request id (`x-request-id`, generated when absent, echoed in the
//! answer), [`middleware::observe`] (the request's span, metrics and one log line), panic ->
//! JSON 500, body limit; then on `/v1` routes the bearer token, the readiness gate, load
//! shedding over a global concurrency limit (JSON 503 with `Retry-After`) and the per-request
//! timeout (JSON 504).

pub mod error;
pub mod extract;
pub mod metrics;
pub mod middleware;
pub mod routes;

pub use error::ApiError;

use crate::registry::{Registry, RegistryOptions};
use crate::store::SqliteStore;
use axum::error_handling::HandleErrorLayer;
use axum::extract::DefaultBodyLimit;
use axum::routing::{delete, get, post, put, MethodRouter};
use axum::Router;
use std::future::Future;
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tower::ServiceBuilder;
use tower_http::catch_panic::CatchPanicLayer;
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
];

/// Flags of `clearance serve`; every flag can also come from the environment.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// Address to listen on: `IP:PORT` or `HOST:PORT` (`localhost:8080`; `127.0.0.1:0` picks a
    /// free port). Any address but a loopback one needs a token or `--allow-unauthenticated`.
    #[arg(long, env = "CLEARANCE_LISTEN", default_value = "127.0.0.1:8080", value_parser = parse_listen)]
    pub listen: SocketAddr,
    /// Directory of the embedded store.
    #[arg(long, env = "CLEARANCE_DATA_DIR", default_value = "./clearance-data")]
    pub data_dir: PathBuf,
    /// When set, every `/v1/...` request needs `Authorization: Bearer TOKEN`.
    #[arg(long, env = "CLEARANCE_API_TOKEN", hide_env_values = true, conflicts_with = "api_token_file")]
    pub api_token: Option<String>,
    /// Reads the token from this file (its first line; a Kubernetes secret volume, a
    /// systemd credential), so that it is neither on the command line nor in the environment.
    #[arg(long, env = "CLEARANCE_API_TOKEN_FILE")]
    pub api_token_file: Option<PathBuf>,
    /// Serves `/v1` without a token on a non-loopback address (logged as a warning). Without
    /// it, such a server refuses to start without a token.
    #[arg(long, env = "CLEARANCE_ALLOW_UNAUTHENTICATED")]
    pub allow_unauthenticated: bool,
    /// Most configurations in one request.
    #[arg(long, env = "CLEARANCE_MAX_BATCH", default_value_t = 10_000)]
    pub max_batch: usize,
    /// Largest request body in bytes.
    #[arg(long, env = "CLEARANCE_BODY_LIMIT", default_value_t = 16 * 1024 * 1024)]
    pub body_limit: usize,
    /// Per-request timeout in milliseconds.
    #[arg(long, env = "CLEARANCE_REQUEST_TIMEOUT_MS", default_value_t = 60_000)]
    pub request_timeout_ms: u64,
    /// Requests handled at once; more are shed with 503 and `Retry-After`.
    #[arg(long, env = "CLEARANCE_CONCURRENCY_LIMIT", default_value_t = 256)]
    pub concurrency_limit: usize,
    /// After SIGTERM, how long to keep accepting requests while `/readyz` answers 503
    /// `draining` (so that load balancers stop sending), before finishing in-flight requests
    /// and exiting.
    #[arg(long, env = "CLEARANCE_DRAIN_DELAY_MS", default_value_t = 0)]
    pub drain_delay_ms: u64,
    /// Log format (`RUST_LOG` sets the level; default `info`).
    #[arg(long, env = "CLEARANCE_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
}

/// How log lines are written to stderr.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line (fields as JSON numbers and strings).
    Json,
}

/// `--listen`: an `IP:PORT` literal, or `HOST:PORT` resolved now (a loopback address first
/// when the name has one, so `localhost` is 127.0.0.1 or ::1).
pub fn parse_listen(text: &str) -> Result<SocketAddr, String> {
    if let Ok(address) = text.parse::<SocketAddr>() {
        return Ok(address);
    }
    let Some((host, port)) = text.rsplit_once(':') else {
        return Err(format!("{text:?} is not HOST:PORT (e.g. 127.0.0.1:8080, localhost:8080)"));
    };
    if port.parse::<u16>().is_err() {
        return Err(format!("{port:?} in {text:?} is not a port number"));
    }
    if host.is_empty() {
        return Err(format!("{text:?} has no host (use 0.0.0.0:{port} for every interface)"));
    }
    let addresses: Vec<SocketAddr> = std::net::ToSocketAddrs::to_socket_addrs(text)
        .map_err(|e| format!("cannot resolve {host:?}: {e}"))?
        .collect();
    addresses
        .iter()
        .find(|a| a.ip().is_loopback() && a.is_ipv4())
        .or_else(|| addresses.iter().find(|a| a.ip().is_loopback()))
        .or_else(|| addresses.first())
        .copied()
        .ok_or_else(|| format!("{host:?} resolves to no address"))
}

/// Errors that stop the server.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// Bad flags.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// The store could not be opened.
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    /// The stored environments could not be read back.
    #[error("rebuilding the stored environments failed: {0}")]
    Rebuild(#[source] crate::registry::RegistryError),
    /// The listening address could not be bound.
    #[error("cannot listen on {address}: {source}")]
    Bind {
        /// The address of `--listen`.
        address: SocketAddr,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// Serving failed.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    /// A worker thread or task of the server panicked.
    #[error("{0} panicked")]
    Panicked(&'static str),
}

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
            }),
        }
    }

    /// Opens the store in `args.data_dir` (blocking) and makes an empty registry over it,
    /// after checking the flags: the token file is read, and a non-loopback `--listen` without
    /// a token is refused unless `--allow-unauthenticated` is given.
    pub fn open(args: &ServeArgs) -> Result<Self, ServeError> {
        let args = &checked(args)?;
        let store = Arc::new(SqliteStore::open(&args.data_dir)?);
        let options = RegistryOptions {
            max_batch: args.max_batch,
            ..RegistryOptions::default()
        };
        Ok(Self::new(Arc::new(Registry::new(store, options)), args))
    }

    /// Loads every stored environment (blocking), then marks the state ready.
    pub fn rebuild(&self) -> Result<(), ServeError> {
        let started = std::time::Instant::now();
        let report = self.registry().rebuild().map_err(ServeError::Rebuild)?;
        for (name, reason) in &report.failed {
            tracing::error!(environment = %name, %reason, "stored environment could not be rebuilt; not served");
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
            self.is_ready(),
            self.is_draining(),
        );
        self.inner.environment_metrics.render(&environments, &mut out);
        out
    }
}

/// `args` checked before anything is bound or opened: the limits are positive, the token of
/// `--api-token-file` is read into `api_token`, and a non-loopback `--listen` without a token
/// is refused unless `--allow-unauthenticated` is given.
pub fn checked(args: &ServeArgs) -> Result<ServeArgs, ServeError> {
    if args.max_batch == 0 || args.concurrency_limit == 0 || args.request_timeout_ms == 0 {
        return Err(ServeError::Config(
            "--max-batch, --concurrency-limit and --request-timeout-ms must be > 0".into(),
        ));
    }
    let args = resolve_token(args)?;
    if args.api_token.is_none() && !args.listen.ip().is_loopback() && !args.allow_unauthenticated {
        return Err(ServeError::Config(format!(
            "refusing to serve /v1 without an API token on the non-loopback address {}: set \
             --api-token-file FILE, CLEARANCE_API_TOKEN or --api-token, or pass \
             --allow-unauthenticated to accept writes from anyone who can reach it",
            args.listen
        )));
    }
    Ok(args)
}

/// `args` with the token of `--api-token-file` (its first line, trimmed) in `api_token`.
fn resolve_token(args: &ServeArgs) -> Result<ServeArgs, ServeError> {
    let mut args = args.clone();
    args.api_token = args.api_token.filter(|t| !t.is_empty());
    if let Some(path) = &args.api_token_file {
        let text = std::fs::read_to_string(path).map_err(|e| {
            ServeError::Config(format!("cannot read --api-token-file {}: {e}", path.display()))
        })?;
        let token = text.lines().next().unwrap_or("").trim().to_string();
        if token.is_empty() {
            return Err(ServeError::Config(format!(
                "--api-token-file {} holds no token",
                path.display()
            )));
        }
        args.api_token = Some(token);
    }
    Ok(args)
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
        (m, p) => unreachable!("ROUTES lists {m} {p} without a handler"),
    }
}

/// The service's router over `state`.
pub fn app(state: AppState) -> Router {
    let args = state.args().clone();
    let mut api = Router::new();
    let mut operations = Router::new();
    for &(method, path) in ROUTES {
        if path.starts_with("/v1/") {
            api = api.route(path, method_router(method, path));
        } else {
            operations = operations.route(path, method_router(method, path));
        }
    }
    let api = api.route_layer(
        ServiceBuilder::new()
            .layer(axum::middleware::from_fn_with_state(
                state.clone(),
                middleware::require_token,
            ))
            .layer(axum::middleware::from_fn_with_state(
                state.clone(),
                middleware::require_ready,
            ))
            .layer(HandleErrorLayer::new(middleware::middleware_error))
            .load_shed()
            .layer(tower::limit::GlobalConcurrencyLimitLayer::new(
                args.concurrency_limit,
            ))
            .timeout(Duration::from_millis(args.request_timeout_ms)),
    );
    api.merge(operations)
        .fallback(routes::not_found)
        .method_not_allowed_fallback(routes::method_not_allowed)
        .layer(
            ServiceBuilder::new()
                .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
                .layer(axum::middleware::from_fn_with_state(
                    state.clone(),
                    middleware::observe,
                ))
                .layer(PropagateRequestIdLayer::x_request_id())
                .layer(CatchPanicLayer::custom(middleware::panic_response))
                .layer(axum::Extension(extract::BodyLimit(args.body_limit)))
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
        .with_writer(std::io::stderr)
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
    // lets blocking work that was started (a write being committed) finish
    runtime.shutdown_timeout(Duration::from_secs(30));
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
        data_dir = %state.args().data_dir.display(),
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
    tokio::task::spawn_blocking(move || {
        if let Err(e) = rebuild_state.rebuild() {
            tracing::error!(error = %e, "start-up rebuild failed; /readyz stays 503");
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
    let result = axum::serve(listener, app(state))
        .with_graceful_shutdown(drain)
        .await;
    upkeep_task.abort();
    tracing::info!("server stopped");
    Ok(result?)
}

/// A server running on its own thread and runtime (for benchmarks and tests); stopped when
/// dropped.
#[derive(Debug)]
pub struct BackgroundServer {
    address: SocketAddr,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<Result<(), ServeError>>>,
}

impl BackgroundServer {
    /// Where it listens.
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// `http://ADDR`.
    pub fn url(&self) -> String {
        format!("http://{}", self.address)
    }

    /// Stops it, waiting for in-flight requests.
    pub fn stop(mut self) -> Result<(), ServeError> {
        self.stop_inner()
    }

    fn stop_inner(&mut self) -> Result<(), ServeError> {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(ServeError::Panicked("the server thread")),
            None => Ok(()),
        }
    }
}

impl Drop for BackgroundServer {
    fn drop(&mut self) {
        let _ = self.stop_inner();
    }
}

/// Starts a server on `args.listen` in a background thread and returns once its models are
/// rebuilt and it is ready.
pub fn spawn(args: ServeArgs) -> Result<BackgroundServer, ServeError> {
    let args = checked(&args)?;
    let listener =
        std::net::TcpListener::bind(args.listen).map_err(|source| ServeError::Bind {
            address: args.listen,
            source,
        })?;
    listener.set_nonblocking(true)?;
    let address = listener.local_addr()?;
    let state = AppState::open(&args)?;
    state.rebuild()?;
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let thread = std::thread::Builder::new()
        .name("clearance-server".into())
        .spawn(move || {
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()?;
            let result = runtime.block_on(async move {
                let listener = tokio::net::TcpListener::from_std(listener)?;
                let shutdown = async move {
                    let _ = rx.await;
                };
                axum::serve(listener, app(state))
                    .with_graceful_shutdown(shutdown)
                    .await
            });
            runtime.shutdown_timeout(Duration::from_secs(30));
            Ok(result?)
        })?;
    Ok(BackgroundServer {
        address,
        shutdown: Some(tx),
        thread: Some(thread),
    })
}

#[cfg(test)]
mod tests;
