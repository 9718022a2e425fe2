//! `clearance plan`: plans a path with a running service as the distance model and prints one
//! JSON line `{"path", "length", "min_distance", "iterations", "seconds"}`.
//!
//! The arm (links and joint limits) comes from `GET /v1/environments/{name}`; the RRT seed and
//! every optimiser iteration ask the service in one batched query each.

use clearance_api::client::{Client, HttpDistanceModel};
use clearance_api::query::QueryMode;
use clearance_core::planning::rrt::{inf_length, resample, rrt, shortcut, RrtOptions};
use clearance_core::planning::sco::{optimize, Formulation, OptimizerOptions};
use clearance_core::planning::{DistanceModel, PlanningError};
use std::time::Instant;

/// Flags of `clearance plan`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlanArgs {
    /// Base URL of the service, e.g. `http://127.0.0.1:8080`.
    #[arg(long)]
    pub server: String,
    /// The environment to plan in.
    #[arg(long)]
    pub env: String,
    /// Start configuration, comma separated joint angles.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    pub start: Vec<f64>,
    /// Goal configuration, comma separated joint angles.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    pub goal: Vec<f64>,
    /// The path formulation, not the service's answers (that is `--query-mode`):
    /// `clearance`: shortest EE path with d >= d_min; `maximize`: min exp(-min d) L.
    #[arg(long, default_value = "clearance", value_name = "FORMULATION")]
    pub mode: Formulation,
    /// Bearer token of the service.
    #[arg(long, env = "CLEARANCE_API_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Number of waypoints, start and goal included.
    #[arg(long, default_value_t = 40)]
    pub waypoints: usize,
    /// Largest joint step between waypoints (radians, per joint).
    #[arg(long, default_value_t = 0.2)]
    pub dq: f64,
    /// Required clearance.
    #[arg(long, default_value_t = 0.2)]
    pub d_min: f64,
    /// Seed of the RRT.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Which answers the service gives (`model`, `hybrid`, `oracle`, `exact`); the query
    /// mode of every distance request, independent of the path formulation `--mode`.
    #[arg(long, default_value = "model", value_name = "QUERY_MODE")]
    pub query_mode: QueryMode,
    /// Plan with the service's lower bound `mean - z std` instead of its distance.
    #[arg(long)]
    pub lower_bound: bool,
    /// Confidence of the lower bound (and of the hybrid's decision).
    #[arg(long, default_value_t = 0.95)]
    pub confidence: f64,
}

#[derive(serde::Serialize)]
struct PlanOutput {
    path: Vec<Vec<f64>>,
    length: f64,
    min_distance: f64,
    iterations: usize,
    seconds: f64,
}

/// Plans a path through a running service and prints the JSON line on stdout.
pub fn run(args: PlanArgs) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let out = plan(&args)?;
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}

fn plan(args: &PlanArgs) -> Result<PlanOutput, PlanningError> {
    let started = Instant::now();
    if args.waypoints < 2 {
        return Err(PlanningError::InvalidArgument(
            "--waypoints must be at least 2".into(),
        ));
    }
    if !(args.dq.is_finite() && args.dq > 0.0 && args.d_min.is_finite()) {
        return Err(PlanningError::InvalidArgument(
            "--dq must be > 0 and --d-min finite".into(),
        ));
    }
    if !(args.confidence > 0.0 && args.confidence < 1.0) {
        return Err(PlanningError::InvalidArgument(
            "--confidence must lie strictly between 0 and 1".into(),
        ));
    }
    let client =
        Client::new(args.server.clone(), args.token.clone()).map_err(PlanningError::model)?;
    let mut model = HttpDistanceModel::new(client, args.env.clone(), args.query_mode)?;
    model.confidence = args.confidence;
    model.threshold = args.d_min;
    model.use_lower_bound = args.lower_bound;
    let arm = model.arm()?;
    for (name, q) in [("--start", &args.start), ("--goal", &args.goal)] {
        if q.len() != arm.dof() {
            return Err(PlanningError::InvalidArgument(format!(
                "{name} has {} joint angles; environment {:?} has {} joints",
                q.len(),
                args.env,
                arm.dof()
            )));
        }
    }
    // The seed only has to be collision-free by the model: the optimiser then pushes every
    // waypoint out to d_min. Asking the seed for the full clearance makes the tree fail
    // wherever start or goal sit closer than d_min, or the free space is narrow.
    let rrt_options = RrtOptions {
        margin: 0.0,
        seed: args.seed,
        ..RrtOptions::default()
    };
    let ends = model.distances(&[args.start.clone(), args.goal.clone()])?;
    for (name, d) in ["start", "goal"].iter().zip(&ends) {
        if *d < rrt_options.margin {
            return Err(PlanningError::NoPath(format!(
                "the {name} is in collision according to the model (distance {d:.3})"
            )));
        }
    }
    let limits = arm.joint_limits().to_vec();
    let path = rrt(&model, &limits, &args.start, &args.goal, &rrt_options)?;
    let path = shortcut(&model, path, &rrt_options)?;
    let needed = (inf_length(&path) / args.dq).ceil() as usize + 1;
    if needed > args.waypoints {
        return Err(PlanningError::InvalidArgument(format!(
            "the seed path is {:.2} rad long: at --dq {} it needs --waypoints {needed} or more",
            inf_length(&path),
            args.dq
        )));
    }
    let seed = resample(&path, args.waypoints, args.dq)?;
    let options = OptimizerOptions {
        formulation: args.mode,
        d_min: args.d_min,
        dq: args.dq,
        ..OptimizerOptions::default()
    };
    let mut out = optimize(&model, &arm, &seed, &options)?;
    // the optimiser keeps them, but make the contract explicit
    let last = out.path.len() - 1;
    out.path[0] = args.start.clone();
    out.path[last] = args.goal.clone();
    Ok(PlanOutput {
        length: out.length,
        min_distance: out.min_distance,
        iterations: out.iterations,
        seconds: started.elapsed().as_secs_f64(),
        path: out.path,
    })
}
