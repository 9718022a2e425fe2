//! `clearance bench accuracy` (being built).

use super::BenchError;

/// Flags of `clearance bench accuracy`.
#[derive(Debug, Clone, clap::Args)]
pub struct AccuracyArgs {}

/// Runs the experiment.
pub fn run(_args: AccuracyArgs) -> Result<(), BenchError> {
    Err("not implemented yet".into())
}
