//! `clearance plan`: plans a path with a running service as the distance model and as the
//! certifier, and prints one JSON line with the path and what was proven about it.
//!
//! The planner is [`clearance_core::planning::plan`] (the same function `clearance-bench
//! planning` runs), on [`HttpDistanceModel`] and [`HttpCertifier`]: the arm comes from
//! `GET /v1/environments/{name}`; every RRT round, optimiser iteration and certification
//! round asks the service in one batched query. Progress goes to stderr once the run takes
//! longer than a second.

use crate::cli::PlannerFlags;
use clearance_api::client::{
    arm_of, Client, ClientError, HttpCertifier, HttpDistanceModel, QueryTransport,
};
use clearance_api::query::QueryMode;
use clearance_core::planning::{
    plan_with_progress, Formulation, PlanEvent, PlannedPath, PlanningError,
};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What `clearance plan` exits with.
pub mod exit {
    /// A certified path was printed.
    pub const CERTIFIED: u8 = 0;
    /// Anything else that went wrong (the optimiser's QP solver failed, an internal error).
    pub const OTHER: u8 = 1;
    /// Bad input: flags, start or goal (length, limits, not finite), an unknown environment or
    /// a request the service refused (4xx).
    pub const BAD_INPUT: u8 = 2;
    /// The service is unreachable, failed (5xx) or answered something unreadable.
    pub const SERVICE: u8 = 3;
    /// No path: start or goal in collision or closer than --d-min, or the RRT budget spent.
    pub const NO_PATH: u8 = 4;
    /// A path was found and printed, but it could not be certified.
    pub const NOT_CERTIFIED: u8 = 5;
}

/// The exit codes, for `clearance plan --help`.
pub const EXIT_CODES: &str = "Exit codes:
  0  a certified path was printed
  1  another failure (the optimiser's QP solver, an internal error)
  2  bad input: flags, start or goal (length, joint limits), unknown environment, a request
     the service refused (4xx)
  3  the service is unreachable, failed (5xx) or answered something unreadable
  4  no path: start or goal in collision or closer than --d-min, or the RRT budget spent
  5  a path was found and printed (\"certified\": false) but could not be certified";

/// Which value of the service the optimiser plans on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PlanOn {
    /// The calibrated lower bound at --confidence, with its gradient (`lower_bound_gradient`).
    LowerBound,
    /// The distance estimate (`distance`, `gradient`).
    Mean,
}

/// Flags of `clearance plan`.
#[derive(Debug, Clone, clap::Args)]
#[command(after_help = EXIT_CODES)]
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
    /// Bearer token of the service.
    #[arg(long, env = "CLEARANCE_API_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Which answers the service gives while planning and certifying: `model` or `hybrid`
    /// (the model's lower bound certifies, the sensor where it does not suffice), `oracle`
    /// (the sensor alone), `exact` (the noise-free geometry; simulated sensors only).
    #[arg(long, default_value = "model")]
    pub query_mode: QueryMode,
    /// What the optimiser plans on.
    #[arg(long, value_enum, default_value = "lower-bound")]
    pub plan_on: PlanOn,
    /// No progress on stderr.
    #[arg(long)]
    pub quiet: bool,
    /// The planner's settings.
    #[command(flatten)]
    pub planner: PlannerFlags,
}

/// The JSON line on stdout.
#[derive(Debug, serde::Serialize)]
pub struct PlanOutput {
    /// The waypoints (start and goal exactly as given); the path is the polyline through them.
    pub path: Vec<Vec<f64>>,
    /// End-effector path length.
    pub length: f64,
    /// Whether d >= d_min is proven along the whole polyline at `confidence`.
    pub certified: bool,
    /// A lower bound of the smallest distance along the whole path (last certificate).
    pub min_lower_bound: f64,
    /// Check points of the last certificate.
    pub check_points: usize,
    /// Configurations the sensor answered (each the mean of --oracle-samples readings).
    pub oracle_calls: usize,
    /// Repairs made.
    pub repairs: usize,
    /// The path's confidence.
    pub confidence: f64,
    /// The confidence of every single bound.
    pub point_confidence: f64,
    /// Why it is not certified (absent when it is).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The planning model's smallest value over the optimiser's constraint points.
    pub min_distance: f64,
    /// QPs solved.
    pub iterations: usize,
    /// Queries sent to the service (the environment's GET excluded).
    pub requests: usize,
    /// Waypoints.
    pub waypoints: usize,
    /// Wall time.
    pub seconds: f64,
}

/// Why `clearance plan` stopped without a path.
#[derive(Debug)]
pub struct PlanFailure {
    /// The exit code.
    pub code: u8,
    /// What to print.
    pub message: String,
}

fn failure(e: PlanningError) -> PlanFailure {
    let code = match &e {
        PlanningError::InvalidArgument(_) => exit::BAD_INPUT,
        PlanningError::NoPath(_) => exit::NO_PATH,
        PlanningError::Solver(_) => exit::OTHER,
        PlanningError::Model(source) => match source.downcast_ref::<ClientError>() {
            Some(ClientError::InvalidArgument(_)) => exit::BAD_INPUT,
            Some(ClientError::Api { status, .. }) if (400..500).contains(status) => exit::BAD_INPUT,
            _ => exit::SERVICE,
        },
    };
    PlanFailure {
        code,
        message: e.to_string(),
    }
}

/// Progress lines on stderr: none during the first second, then at most two a second.
struct Reporter {
    started: Instant,
    last: Option<Instant>,
    quiet: bool,
}

impl Reporter {
    fn line(&mut self, text: impl FnOnce() -> String, force: bool) {
        if self.quiet || self.started.elapsed() < Duration::from_secs(1) {
            return;
        }
        if !force
            && self
                .last
                .is_some_and(|t| t.elapsed() < Duration::from_millis(500))
        {
            return;
        }
        self.last = Some(Instant::now());
        eprintln!(
            "plan [{:5.1} s] {}",
            self.started.elapsed().as_secs_f64(),
            text()
        );
    }

    fn event(&mut self, event: PlanEvent<'_>) {
        match event {
            PlanEvent::Ends { .. } => {}
            PlanEvent::Rrt(s) => self.line(
                || {
                    format!(
                        "seed: RRT round {}, {} nodes, {} queries",
                        s.rounds, s.nodes, s.batches
                    )
                },
                false,
            ),
            PlanEvent::Seed { waypoints, length } => self.line(
                || format!("seed: {waypoints} waypoints, end-effector length {length:.2}"),
                true,
            ),
            PlanEvent::Iteration { attempt, progress } => self.line(
                || {
                    format!(
                        "{}: iteration {}, length {:.3}, constraint violation {:.4}",
                        if attempt == 0 { "optimise" } else { "repair" },
                        progress.iteration,
                        progress.length,
                        progress.violation
                    )
                },
                false,
            ),
            PlanEvent::Certify { progress, .. } => self.line(
                || {
                    format!(
                        "certify: round {}, {} check points, certified so far {:.0}%, {} sensor \
                         answers",
                        progress.round,
                        progress.check_points,
                        100.0 * progress.certified_share,
                        progress.oracle_calls
                    )
                },
                false,
            ),
            PlanEvent::Certified { certificate, .. } => self.line(
                || {
                    if certificate.certified {
                        format!(
                            "certified: {} check points, min lower bound {:.3}",
                            certificate.check_points, certificate.min_lower_bound
                        )
                    } else {
                        format!("not certified: {}", certificate.reason)
                    }
                },
                true,
            ),
            PlanEvent::Repair {
                repair,
                constraints,
            } => self.line(
                || format!("repair {repair}: {constraints} constraint points of their own"),
                true,
            ),
        }
    }
}

/// What to plan, without the service's address: the flags of `clearance plan` that the page's
/// plan route (`POST /ui/api/environments/{name}/plan`) shares.
#[derive(Debug, Clone)]
pub struct PlanProblem {
    /// The environment.
    pub env: String,
    /// Start configuration.
    pub start: Vec<f64>,
    /// Goal configuration.
    pub goal: Vec<f64>,
    /// Which answers the service gives while planning and certifying.
    pub query_mode: QueryMode,
    /// What the optimiser plans on.
    pub plan_on: PlanOn,
    /// The planner's settings.
    pub planner: PlannerFlags,
}

/// A plan and what it proved: the JSON line's fields, the core's whole answer (its last
/// certificate's check points included) and the model version its queries were pinned to.
#[derive(Debug)]
pub struct Planned {
    /// What `clearance plan` prints.
    pub output: PlanOutput,
    /// The planner's answer.
    pub path: PlannedPath,
    /// The model version that answered (the last one, when uploads moved it on).
    pub model_version: Option<u64>,
}

/// Plans `problem` with the service behind `transport` as the distance model and the
/// certifier, reporting progress to `progress`.
pub fn plan_through(
    transport: Arc<dyn QueryTransport>,
    problem: &PlanProblem,
    progress: &mut dyn FnMut(PlanEvent<'_>),
) -> Result<Planned, PlanningError> {
    let started = Instant::now();
    let flags = &problem.planner;
    let options = flags.options(Formulation::Clearance);
    options.validate()?;
    let mut model =
        HttpDistanceModel::over(transport.clone(), problem.env.clone(), problem.query_mode)?;
    model.confidence = flags.plan_confidence;
    model.threshold = flags.d_min + flags.margin;
    model.oracle_samples = flags.oracle_samples;
    model.use_lower_bound = problem.plan_on == PlanOn::LowerBound;
    let state = model.state()?;
    let arm = arm_of(&*transport, &state)?;
    for (name, q) in [("--start", &problem.start), ("--goal", &problem.goal)] {
        if q.len() != arm.dof() {
            return Err(PlanningError::InvalidArgument(format!(
                "{name} has {} joint angles; environment {:?} has {} joints",
                q.len(),
                problem.env,
                arm.dof()
            )));
        }
    }
    let certifier =
        HttpCertifier::over(transport, &state, problem.query_mode, flags.oracle_samples)?;
    let out = plan_with_progress(
        &model,
        &certifier,
        &arm,
        &problem.start,
        &problem.goal,
        &options,
        progress,
    )?;
    let output = PlanOutput {
        certified: out.certified,
        min_lower_bound: out.min_lower_bound,
        check_points: out.check_points,
        oracle_calls: out.oracle_calls,
        repairs: out.repairs,
        confidence: out.confidence,
        point_confidence: out.point_confidence,
        reason: (!out.certified).then(|| out.certificate.reason.clone()),
        min_distance: out.model_min_distance,
        iterations: out.iterations,
        requests: model.requests() + certifier.requests(),
        waypoints: out.waypoints,
        length: out.length,
        path: out.path.clone(),
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok(Planned {
        output,
        path: out,
        model_version: model.pinned_version(),
    })
}

/// Plans through the service; the output and whether it is certified, or why not.
pub fn plan(args: &PlanArgs) -> Result<PlanOutput, PlanFailure> {
    let client = Client::new(args.server.clone(), args.token.clone())
        .map_err(|e| failure(PlanningError::model(e)))?;
    let problem = PlanProblem {
        env: args.env.clone(),
        start: args.start.clone(),
        goal: args.goal.clone(),
        query_mode: args.query_mode,
        plan_on: args.plan_on,
        planner: args.planner.clone(),
    };
    let mut reporter = Reporter {
        started: Instant::now(),
        last: None,
        quiet: args.quiet,
    };
    let planned =
        plan_through(Arc::new(client), &problem, &mut |e| reporter.event(e)).map_err(failure)?;
    Ok(planned.output)
}

/// Runs `clearance plan`: the JSON line on stdout (also for an uncertified path), messages on
/// stderr, and the exit code of [`exit`].
pub fn run(args: PlanArgs) -> ExitCode {
    match plan(&args) {
        Ok(out) => {
            match serde_json::to_string(&out) {
                Ok(line) => println!("{line}"),
                Err(e) => {
                    eprintln!("clearance plan: cannot encode the answer: {e}");
                    return ExitCode::from(exit::OTHER);
                }
            }
            if out.certified {
                ExitCode::from(exit::CERTIFIED)
            } else {
                eprintln!(
                    "clearance plan: the path is NOT certified: {}",
                    out.reason.as_deref().unwrap_or("unknown")
                );
                ExitCode::from(exit::NOT_CERTIFIED)
            }
        }
        Err(f) => {
            eprintln!("clearance plan: {}", f.message);
            ExitCode::from(f.code)
        }
    }
}
