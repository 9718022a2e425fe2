//! `clearance bench planning` (being built).

use super::BenchError;

/// Flags of `clearance bench planning`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlanningArgs {}

/// Runs the experiment.
pub fn run(_args: PlanningArgs) -> Result<(), BenchError> {
    Err("not implemented yet".into())
}
