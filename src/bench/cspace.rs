//! `clearance bench cspace` (being built).

use super::BenchError;

/// Flags of `clearance bench cspace`.
#[derive(Debug, Clone, clap::Args)]
pub struct CspaceArgs {}

/// Runs the experiment.
pub fn run(_args: CspaceArgs) -> Result<(), BenchError> {
    Err("not implemented yet".into())
}
