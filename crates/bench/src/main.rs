//! `clearance-bench`: the paper's experiments and the project's measurements as commands.
//!
//! A separate binary from the service (`clearance`), so that neither the experiments nor their
//! plotting ship in the service image. It links the service library only to run
//! `clearance serve` as a child process of itself for the HTTP figures (`serve` is a hidden
//! subcommand with the service's own flags).

pub mod accuracy;
pub mod cspace;
pub mod encoding;
pub mod field_scaling;
pub mod http;
pub mod learning;
pub mod mbm;
pub mod measure;
pub mod overload;
pub mod planning;
pub mod plot;
pub mod protocol;
pub mod replicas;
pub mod scaling;
pub mod speed;
pub mod workload;

/// A boxed error for the command-line entry points.
pub type BenchError = Box<dyn std::error::Error + Send + Sync>;

/// Flags of `clearance-bench`.
#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "clearance-bench",
    version,
    about = "The paper's experiments and the benchmarks of clearance"
)]
pub struct BenchArgs {
    /// Which experiment.
    #[command(subcommand)]
    pub command: BenchCommand,
}

/// The experiments.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum BenchCommand {
    /// The paper's accuracy and timing table (Table I, Fig. 4) and the coverage of the bounds.
    Accuracy(accuracy::AccuracyArgs),
    /// How query and training cost grow with obstacles and with samples.
    Scaling(scaling::ScalingArgs),
    /// The C-space pictures of a 2-DOF arm (Figs. 1b and 3).
    Cspace(cspace::CspaceArgs),
    /// Path optimisation (Tables II and III) and the narrow passage (Fig. 5).
    Planning(planning::PlanningArgs),
    /// Replicas on one PostgreSQL database: propagation of writes, query throughput against
    /// the embedded store.
    Replicas(replicas::ReplicasArgs),
    /// Learning from the sensor: the sensor share of a repeated workload, learning on and off.
    Learning(learning::LearningArgs),
    /// Overload: goodput, p50/p99 of the successes and the 503 share at many connections
    /// (`loadtest/overload.sh` runs it).
    Overload(overload::OverloadArgs),
    /// Server-side decode + encode of batch bodies, JSON beside msgpack.
    Encoding(encoding::EncodingArgs),
    /// Exact signed distance of the spherized Panda and UR5 on the MotionBenchMaker scenes:
    /// against an independent implementation, and its cost per configuration.
    Mbm(mbm::MbmArgs),
    /// The service, as a child process of the HTTP measurements.
    #[command(hide = true)]
    Serve(clearance::server::ServeArgs),
}

/// Runs an experiment.
pub fn run(args: BenchArgs) -> Result<(), BenchError> {
    match args.command {
        BenchCommand::Accuracy(a) => accuracy::run(a),
        BenchCommand::Scaling(a) => scaling::run(a),
        BenchCommand::Cspace(a) => cspace::run(a),
        BenchCommand::Planning(a) => planning::run(a),
        BenchCommand::Replicas(a) => replicas::run(a),
        BenchCommand::Learning(a) => learning::run(a),
        BenchCommand::Overload(a) => overload::run(a),
        BenchCommand::Encoding(a) => encoding::run(a),
        BenchCommand::Mbm(a) => mbm::run(&a),
        BenchCommand::Serve(a) => clearance::server::run(a),
    }
}

fn main() -> std::process::ExitCode {
    let args = <BenchArgs as clap::Parser>::parse();
    match run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("clearance-bench: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
