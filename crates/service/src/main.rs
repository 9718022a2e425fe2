//! The `clearance` command: `serve` runs the service, `plan` plans a path through a running
//! service. The experiments are the separate `clearance-bench` binary.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "clearance",
    version,
    about = "Distance to collision with calibrated confidence"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the HTTP service.
    Serve(clearance::server::ServeArgs),
    /// Plan a path with a running service as the distance model and certify it.
    Plan(clearance::plan_cli::PlanArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Serve(args) => clearance::server::run(args),
        Command::Plan(args) => return clearance::plan_cli::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("clearance: {e}");
            ExitCode::FAILURE
        }
    }
}
