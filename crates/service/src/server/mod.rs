//! The HTTP/JSON service: `clearance serve`.
//!
//! [`app`] builds the axum [`Router`] over an [`AppState`] (testable with
//! `tower::ServiceExt::oneshot`); [`run`] is the command: it opens the store in `--data-dir`,
//! prints `listening on ADDR` (the bound address) on stdout, rebuilds every stored
//! environment's model in the background (`/readyz` answers 503 until done, `/v1` too) and
//! serves until SIGTERM or ctrl-c, letting in-flight requests finish. [`serve_on`] and
//! [`spawn`] run the same server in-process, for benchmarks and tests.
//!
//! Layers, outermost first: request id (`x-request-id`, generated when absent, echoed in the
//! answer), tracing span per request, panic -> JSON 500, body limit; then per route: metrics,
//! and on `/v1` routes the bearer token, the readiness gate, load shedding over a global
//! concurrency limit (JSON 503 with `Retry-After`) and the per-request timeout (JSON 504).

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
use tower_http::trace::{DefaultOnResponse, TraceLayer};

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
    /// Address to listen on (`127.0.0.1:0` picks a free port).
    #[arg(long, env = "CLEARANCE_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// Directory of the embedded store.
    #[arg(long, env = "CLEARANCE_DATA_DIR", default_value = "./clearance-data")]
    pub data_dir: PathBuf,
    /// When set, every `/v1/...` request needs `Authorization: Bearer TOKEN`.
    #[arg(long, env = "CLEARANCE_API_TOKEN", hide_env_values = true)]
    pub api_token: Option<String>,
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
    /// Log format: `text` or `json`.
    #[arg(long, env = "CLEARANCE_LOG_FORMAT", default_value = "text")]
    pub log_format: String,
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
    /// Binding or serving failed.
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
    api_token: Option<String>,
    args: ServeArgs,
    metrics: metrics_exporter_prometheus::PrometheusHandle,
}

impl AppState {
    /// State over an (already opened) registry; not ready until [`AppState::set_ready`].
    pub fn new(registry: Arc<Registry>, args: &ServeArgs) -> Self {
        Self {
            inner: Arc::new(Inner {
                registry,
                ready: AtomicBool::new(false),
                api_token: args.api_token.clone().filter(|t| !t.is_empty()),
                args: args.clone(),
                metrics: metrics::install(),
            }),
        }
    }

    /// Opens the store in `args.data_dir` (blocking) and makes an empty registry over it.
    pub fn open(args: &ServeArgs) -> Result<Self, ServeError> {
        if args.max_batch == 0 || args.concurrency_limit == 0 || args.request_timeout_ms == 0 {
            return Err(ServeError::Config(
                "--max-batch, --concurrency-limit and --request-timeout-ms must be > 0".into(),
            ));
        }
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

    /// The configured bearer token.
    pub fn api_token(&self) -> Option<&str> {
        self.inner.api_token.as_deref()
    }

    /// The flags the state was made with.
    pub fn args(&self) -> &ServeArgs {
        &self.inner.args
    }

    /// The Prometheus text of every metric of the process.
    pub fn metrics_text(&self) -> String {
        self.inner.metrics.render()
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
        .route_layer(axum::middleware::from_fn(middleware::track))
        .fallback(routes::not_found)
        .method_not_allowed_fallback(routes::method_not_allowed)
        .layer(
            ServiceBuilder::new()
                .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
                .layer(
                    TraceLayer::new_for_http()
                        .make_span_with(|request: &axum::http::Request<_>| {
                            let id = request
                                .headers()
                                .get("x-request-id")
                                .and_then(|v| v.to_str().ok())
                                .unwrap_or("-");
                            tracing::info_span!(
                                "request",
                                method = %request.method(),
                                path = %request.uri().path(),
                                request_id = %id,
                            )
                        })
                        .on_response(DefaultOnResponse::new().level(tracing::Level::INFO)),
                )
                .layer(PropagateRequestIdLayer::x_request_id())
                .layer(CatchPanicLayer::custom(middleware::panic_response))
                .layer(axum::Extension(extract::BodyLimit(args.body_limit)))
                .layer(DefaultBodyLimit::max(args.body_limit)),
        )
        .with_state(state)
}

/// Logs to stderr, as text or JSON, filtered by `RUST_LOG` (default `info`). A second call
/// keeps the first subscriber.
pub fn init_tracing(format: &str) -> Result<(), ServeError> {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    let _already_set = match format {
        "text" => builder.try_init(),
        "json" => builder.json().try_init(),
        other => {
            return Err(ServeError::Config(format!(
                "--log-format must be text or json, got {other:?}"
            )))
        }
    };
    Ok(())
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
    init_tracing(&args.log_format)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("clearance-worker")
        .build()?;
    let result = runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(args.listen).await?;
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
    tracing::info!(%address, data_dir = %state.args().data_dir.display(), "serving");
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
    let result = axum::serve(listener, app(state))
        .with_graceful_shutdown(shutdown)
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
    let listener = std::net::TcpListener::bind(args.listen)?;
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
