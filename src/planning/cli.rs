//! `clearance plan` (placeholder).

/// Flags of `clearance plan`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlanArgs {}

/// Plans a path through a running service.
pub fn run(_args: PlanArgs) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    Err("not implemented yet".into())
}
