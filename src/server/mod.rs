//! The HTTP/JSON service (placeholder until the service lands).

/// Flags of `clearance serve`.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {}

/// Runs the service until SIGTERM or ctrl-c.
pub fn run(_args: ServeArgs) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    Err("not implemented yet".into())
}
