//! The flags of `clearance serve` and their checks before anything is bound: `--listen`
//! takes `HOST:PORT`, the token of `--api-token-file` is read, and a non-loopback address
//! without a token is refused unless `--allow-unauthenticated` is given.

use crate::sensor::OracleAllowlist;
use std::net::SocketAddr;
use std::path::PathBuf;

/// Flags of `clearance serve`; every flag can also come from the environment.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// Address to listen on: `IP:PORT` or `HOST:PORT` (`localhost:8080`; `127.0.0.1:0` picks a
    /// free port). Any address but a loopback one needs a token or `--allow-unauthenticated`.
    #[arg(long, env = "CLEARANCE_LISTEN", default_value = "127.0.0.1:8080", value_parser = parse_listen)]
    pub listen: SocketAddr,
    /// Directory of the embedded store (SQLite), used unless `--store` names a database.
    #[arg(long, env = "CLEARANCE_DATA_DIR", default_value = "./clearance-data")]
    pub data_dir: PathBuf,
    /// A PostgreSQL database shared by several replicas, as a URL
    /// (`postgres://USER:PASSWORD@HOST:PORT/DATABASE`); replaces the `--data-dir` store.
    /// Every replica on one database serves the same environments and follows the others'
    /// writes.
    #[arg(
        long,
        env = "CLEARANCE_STORE",
        hide_env_values = true,
        value_parser = parse_store,
        conflicts_with = "store_file"
    )]
    pub store: Option<StoreUrl>,
    /// Reads the `--store` URL from this file (its first line: a Kubernetes secret volume, a
    /// Docker secret), so that the database password is neither on the command line nor in
    /// the environment.
    #[arg(long, env = "CLEARANCE_STORE_FILE")]
    pub store_file: Option<PathBuf>,
    /// With `--store`: how often every environment's stored version is compared with the
    /// served one, in milliseconds (changes are also heard at once, by notification).
    #[arg(long, env = "CLEARANCE_RECONCILE_INTERVAL_MS", default_value_t = 5_000)]
    pub reconcile_interval_ms: u64,
    /// When set, every `/v1/...` request needs `Authorization: Bearer TOKEN`.
    #[arg(
        long,
        env = "CLEARANCE_API_TOKEN",
        hide_env_values = true,
        conflicts_with = "api_token_file"
    )]
    pub api_token: Option<String>,
    /// Reads the token from this file (its first line; a Kubernetes secret volume, a
    /// systemd credential), so that it is neither on the command line nor in the environment.
    #[arg(long, env = "CLEARANCE_API_TOKEN_FILE")]
    pub api_token_file: Option<PathBuf>,
    /// Remote sensors environments may name: comma-separated `host` or `host:port` entries,
    /// or `*` for any. Default: none (only the simulated sensor).
    #[arg(long, env = "CLEARANCE_ORACLE_ALLOW", default_value = "")]
    pub oracle_allow: OracleAllowlist,
    /// Serves `/v1` without a token on a non-loopback address (logged as a warning). Without
    /// it, such a server refuses to start without a token.
    #[arg(long, env = "CLEARANCE_ALLOW_UNAUTHENTICATED")]
    pub allow_unauthenticated: bool,
    /// Most configurations in one request.
    #[arg(long, env = "CLEARANCE_MAX_BATCH", default_value_t = 10_000)]
    pub max_batch: usize,
    /// Model versions of each environment held in memory for queries that pin one
    /// (`"model_version"` in the query), the current one included; a query naming an older
    /// version gets 409 `version_gone`. Each held version keeps its model's memory (a GP of
    /// N samples about 8 N^2 bytes).
    #[arg(long, env = "CLEARANCE_PINNED_VERSIONS", default_value_t = crate::registry::DEFAULT_PINNED_VERSIONS)]
    pub pinned_versions: usize,
    /// Largest request body in bytes.
    #[arg(long, env = "CLEARANCE_BODY_LIMIT", default_value_t = 16 * 1024 * 1024)]
    pub body_limit: usize,
    /// The memory, in MiB, that every request body being read or waiting for its answer may
    /// hold together (decoded bytes; `--body-limit` bounds each one). A body that finds it
    /// spent is refused at once with 503 `overloaded` and `Retry-After`; a body may grow past
    /// 1 MiB only while an eighth of it stays free, so that ordinary requests find room.
    #[arg(long, env = "CLEARANCE_MAX_BODY_MEMORY_MB", default_value_t = 256)]
    pub max_body_memory_mb: u64,
    /// Largest estimated memory one request may need, in MiB (a GP fit of N samples needs
    /// about 16 N^2 bytes); a costlier request is refused at once with 413 `too_costly`.
    #[arg(long, env = "CLEARANCE_MAX_REQUEST_MEMORY_MB", default_value_t = 1024)]
    pub max_request_memory_mb: u64,
    /// Most link-obstacle signed distances one request may compute (the simulated sensor's
    /// labelling and readings, exact answers; a hybrid query counted as if every
    /// configuration fell back); a costlier request is refused at once with 413 `too_costly`.
    #[arg(
        long,
        env = "CLEARANCE_MAX_DISTANCE_EVALUATIONS",
        default_value_t = 20_000_000
    )]
    pub max_distance_evaluations: u64,
    /// Most trainings accepted with `Prefer: respond-async` that compute at once (each may
    /// use every core and up to `--max-request-memory-mb`); the others wait in order of
    /// acceptance, shown as `"status": "training"` with `"queued": true`. Trainings resumed
    /// after a restart queue for the same slots.
    #[arg(long, env = "CLEARANCE_MAX_TRAININGS", default_value_t = crate::registry::pending::DEFAULT_MAX_TRAININGS, value_parser = at_least_one)]
    pub max_trainings: usize,
    /// Caps the database at this many MiB: a write past it is refused with 507
    /// `storage_full`, as on a full disk (default: no cap but the disk's).
    #[arg(long, env = "CLEARANCE_MAX_STORE_MB")]
    pub max_store_mb: Option<u64>,
    /// Per-request timeout in milliseconds (a write that passes it is not stored).
    #[arg(long, env = "CLEARANCE_REQUEST_TIMEOUT_MS", default_value_t = 60_000)]
    pub request_timeout_ms: u64,
    /// How long a client may take to send its request body, in milliseconds (408 after).
    #[arg(long, env = "CLEARANCE_BODY_TIMEOUT_MS", default_value_t = 10_000)]
    pub body_timeout_ms: u64,
    /// Requests handled at once (default eight per core); more wait for a turn (see
    /// `--queue-wait-ms`).
    #[arg(long, env = "CLEARANCE_CONCURRENCY_LIMIT", default_value_t = default_concurrency())]
    pub concurrency_limit: usize,
    /// How long a request past the concurrency limit waits for a turn, in milliseconds, before
    /// it is refused with 503 `overloaded` and `Retry-After`. The newest waiter is served
    /// first, so that under overload the answers stay fast and the refusals come to the
    /// requests that waited longest; 0 refuses at once.
    #[arg(long, env = "CLEARANCE_QUEUE_WAIT_MS", default_value_t = 1_000)]
    pub queue_wait_ms: u64,
    /// After SIGTERM, how long to keep accepting requests while `/readyz` answers 503
    /// `draining` (so that load balancers stop sending), before finishing in-flight requests
    /// and exiting.
    #[arg(long, env = "CLEARANCE_DRAIN_DELAY_MS", default_value_t = 0)]
    pub drain_delay_ms: u64,
    /// After the drain delay, how long in-flight requests have to finish, in milliseconds;
    /// then the process exits even with requests in flight.
    #[arg(long, env = "CLEARANCE_DRAIN_TIMEOUT_MS", default_value_t = 30_000)]
    pub drain_timeout_ms: u64,
    /// How long a client may take to send a request's head, in milliseconds, counted from when
    /// the server starts waiting for it (after connecting, or after the previous answer on a
    /// kept-alive connection): idle and dribbling connections are closed after it.
    #[arg(long, env = "CLEARANCE_HEADER_TIMEOUT_MS", default_value_t = 10_000)]
    pub header_timeout_ms: u64,
    /// How long the server waits for a client to read its answer, in milliseconds, before
    /// closing the connection.
    #[arg(long, env = "CLEARANCE_WRITE_TIMEOUT_MS", default_value_t = 30_000)]
    pub write_timeout_ms: u64,
    /// Most connections open at once (default: the open-file limit less 64). At the cap the
    /// oldest idle connection is closed for a new one; when all are busy the new one gets 503.
    #[arg(long, env = "CLEARANCE_MAX_CONNECTIONS", default_value_t = super::conn::default_max_connections())]
    pub max_connections: usize,
    /// Log format (`RUST_LOG` sets the level; default `info`).
    #[arg(long, env = "CLEARANCE_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
}

/// The connection string of `--store`; shown without its password.
#[derive(Clone, PartialEq, Eq)]
pub struct StoreUrl(pub String);

impl std::fmt::Debug for StoreUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let shown = match self.0.split_once("://") {
            Some((scheme, rest)) => match rest.rsplit_once('@') {
                Some((user, host)) => {
                    let user = user.split(':').next().unwrap_or("");
                    format!("{scheme}://{user}:***@{host}")
                }
                None => self.0.clone(),
            },
            None => "***".to_string(),
        };
        f.write_str(&shown)
    }
}

/// A count of at least 1.
fn at_least_one(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!(
            "expected a whole number of at least 1, got {text:?}"
        )),
    }
}

/// `--store`: a `postgres://` or `postgresql://` URL.
pub fn parse_store(text: &str) -> Result<StoreUrl, String> {
    if text.starts_with("postgres://") || text.starts_with("postgresql://") {
        Ok(StoreUrl(text.to_string()))
    } else {
        Err(
            "expected a PostgreSQL URL, postgres://USER:PASSWORD@HOST:PORT/DATABASE (the \
             embedded SQLite store is chosen by --data-dir)"
                .to_string(),
        )
    }
}

/// The default concurrency limit: eight requests per core. The work is CPU-bound, so more in
/// flight only adds latency; past the limit, requests wait (`--queue-wait-ms`) or get 503.
fn default_concurrency() -> usize {
    8 * std::thread::available_parallelism().map_or(2, |n| n.get())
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
        return Err(format!(
            "{text:?} is not HOST:PORT (e.g. 127.0.0.1:8080, localhost:8080)"
        ));
    };
    if port.parse::<u16>().is_err() {
        return Err(format!("{port:?} in {text:?} is not a port number"));
    }
    if host.is_empty() {
        return Err(format!(
            "{text:?} has no host (use 0.0.0.0:{port} for every interface)"
        ));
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

/// `args` checked before anything is bound or opened: the limits are positive, the token of
/// `--api-token-file` is read into `api_token`, and a non-loopback `--listen` without a token
/// is refused unless `--allow-unauthenticated` is given.
pub fn checked(args: &ServeArgs) -> Result<ServeArgs, ServeError> {
    if args.max_batch == 0
        || args.pinned_versions == 0
        || args.concurrency_limit == 0
        || args.request_timeout_ms == 0
        || args.body_timeout_ms == 0
        || args.reconcile_interval_ms == 0
        || args.header_timeout_ms == 0
        || args.write_timeout_ms == 0
        || args.max_connections == 0
        || args.max_request_memory_mb == 0
        || args.max_distance_evaluations == 0
        || args.max_store_mb == Some(0)
    {
        return Err(ServeError::Config(
            "--max-batch, --pinned-versions, --concurrency-limit, --max-connections, the cost limits \
             (--max-request-memory-mb, --max-distance-evaluations, --max-store-mb), \
             --reconcile-interval-ms and the timeouts (--request-timeout-ms, \
             --body-timeout-ms, --header-timeout-ms, --write-timeout-ms) must be > 0"
                .into(),
        ));
    }
    let args = resolve_store(&resolve_token(args)?)?;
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

/// `args` with the URL of `--store-file` (its first line, trimmed) in `store`.
fn resolve_store(args: &ServeArgs) -> Result<ServeArgs, ServeError> {
    let mut args = args.clone();
    if let Some(path) = &args.store_file {
        let text = std::fs::read_to_string(path).map_err(|e| {
            ServeError::Config(format!("cannot read --store-file {}: {e}", path.display()))
        })?;
        let url = text.lines().next().unwrap_or("").trim();
        let url = parse_store(url)
            .map_err(|e| ServeError::Config(format!("--store-file {}: {e}", path.display())))?;
        args.store = Some(url);
    }
    Ok(args)
}

/// `args` with the token of `--api-token-file` (its first line, trimmed) in `api_token`.
fn resolve_token(args: &ServeArgs) -> Result<ServeArgs, ServeError> {
    let mut args = args.clone();
    args.api_token = args.api_token.filter(|t| !t.is_empty());
    if let Some(path) = &args.api_token_file {
        let text = std::fs::read_to_string(path).map_err(|e| {
            ServeError::Config(format!(
                "cannot read --api-token-file {}: {e}",
                path.display()
            ))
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
