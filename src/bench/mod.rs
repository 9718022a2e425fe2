//! The paper's experiments as commands (placeholder until the benchmarks land).

/// Flags of `clearance bench`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {}

/// Runs an experiment.
pub fn run(_args: BenchArgs) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    Err("not implemented yet".into())
}
