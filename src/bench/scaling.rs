//! `clearance bench scaling` (being built).

use super::BenchError;

/// Flags of `clearance bench scaling`.
#[derive(Debug, Clone, clap::Args)]
pub struct ScalingArgs {}

/// Runs the experiment.
pub fn run(_args: ScalingArgs) -> Result<(), BenchError> {
    Err("not implemented yet".into())
}
