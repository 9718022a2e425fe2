//! The HTTP/JSON service (being built).

use std::net::SocketAddr;
use std::path::PathBuf;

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

/// Runs the service until SIGTERM or ctrl-c.
pub fn run(_args: ServeArgs) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    Err("not implemented yet".into())
}
