//! `clearance bench planning`: the paper's path optimisation experiments (Tables II and III)
//! and the narrow passage (Fig. 5).
//!
//! Every problem is a fresh paper scene (`paper_scene`, 7 DOF) with 500 noisy training samples
//! (eta = 0.05). Start and goal are collision-free configurations whose end effectors lie on
//! either side of the obstacle's angular position, chosen so that the straight joint-space line
//! between them violates the clearance. One RRT seed (planned on the exact geometry with the
//! clearance as margin, shortcut and resampled) is shared by every model; then each model runs
//! both formulations from it. Every path is judged on the TRUE geometry, densely: waypoints
//! and the segments between them at 0.01 rad per joint.

mod narrow;

use super::BenchError;
use clearance_core::geometry::Scene;
use clearance_core::gp::{FitOptions, GpModel};
use clearance_core::hybrid::z_for_confidence;
use clearance_core::hybrid::HybridPolicy;
use clearance_core::kernel::KernelKind;
use clearance_core::oracle::{Oracle, SimulatedOracle};
use clearance_core::planning::model::{
    DistanceModel, ExactModel, GpDistanceModel, HybridDistanceModel, KernelRegressionModel,
    OracleModel,
};
use clearance_core::planning::rrt::{inf_length, resample, rrt, shortcut, RrtOptions};
use clearance_core::planning::sco::{optimize, Formulation, OptimizerOptions};
use clearance_core::planning::{dense_min_distance, edge_points, end_effector_length};
use clearance_core::regression::KernelRegression;
use clearance_core::sampling::uniform_configurations;
use clearance_core::scenario::paper_scene;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Flags of `clearance bench planning`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlanningArgs {
    /// Number of random problems (each with its own scene and training set).
    #[arg(long, default_value_t = 20)]
    pub problems: usize,
    /// Where the tables (markdown and JSON) and the figure go.
    #[arg(long, default_value = "bench-results/planning")]
    pub out: PathBuf,
    /// Seed of the first problem.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Noisy training samples per problem.
    #[arg(long, default_value_t = 500)]
    pub samples: usize,
    /// Sensor noise standard deviation.
    #[arg(long, default_value_t = 0.05)]
    pub noise: f64,
    /// Fewest waypoints (more when the seed needs them at `dq`).
    #[arg(long, default_value_t = 40)]
    pub waypoints: usize,
    /// Largest joint step between waypoints (radians, max-norm).
    #[arg(long, default_value_t = 0.2)]
    pub dq: f64,
    /// Required clearance.
    #[arg(long, default_value_t = 0.2)]
    pub d_min: f64,
    /// Confidence of the GP lower bound the "lower bound" rows plan with.
    #[arg(long, default_value_t = 0.95)]
    pub confidence: f64,
    /// Extra clearance every model plans with (`d_min + margin`); paths are judged on `d_min`.
    #[arg(long, default_value_t = 0.03)]
    pub margin: f64,
    /// Constraint points inside every segment between waypoints (besides the waypoints).
    #[arg(long, default_value_t = 3)]
    pub segment_points: usize,
    /// Skip the narrow passage.
    #[arg(long)]
    pub skip_narrow: bool,
}

/// The paper's (MATLAB) numbers: time (s), L, min d - d_min (Table II) or min d (Table III).
const PAPER: [(&str, [f64; 3], [f64; 3]); 5] = [
    ("GJK/EPA", [864.1, 14.4, 0.16], [481.9, 4.3, 1.73]),
    ("GJK/EPA noisy", [240.4, 16.5, 0.23], [56.4, 32.3, 0.47]),
    ("KR", [29.1, 26.9, 0.29], [28.7, 9.3, 0.03]),
    ("GP (Gaussian)", [49.2, 16.1, -0.12], [15.7, 4.5, -0.25]),
    ("GP (FK)", [106.8, 13.7, 0.06], [51.0, 4.9, 1.24]),
];

/// One optimised path, judged on the true geometry.
#[derive(Debug, Clone, Serialize)]
pub struct Record {
    /// Problem number.
    pub problem: usize,
    /// Which formulation.
    pub formulation: Formulation,
    /// Which distance model.
    pub method: String,
    /// Optimisation wall time (the shared seed excluded).
    pub seconds: f64,
    /// True end-effector path length.
    pub length: f64,
    /// Length of the exact model's path on the same problem and formulation.
    pub exact_length: f64,
    /// True minimum distance along the path (dense).
    pub true_min_distance: f64,
    /// The model's own minimum over waypoints and midpoints.
    pub model_min_distance: f64,
    /// QPs solved.
    pub iterations: usize,
    /// Whether the true minimum distance is at least `d_min`.
    pub meets_clearance: bool,
    /// Whether the true minimum distance is positive.
    pub collision_free: bool,
    /// Sensor readings the method took while planning (beyond its training set).
    pub readings: usize,
}

/// One problem's setup.
#[derive(Debug, Clone, Serialize)]
pub struct ProblemInfo {
    /// Problem number.
    pub problem: usize,
    /// The scene's seed (`paper_scene(seed, 7)`).
    pub seed: u64,
    /// Number of waypoints.
    pub waypoints: usize,
    /// RRT + shortcut + resampling time.
    pub seed_seconds: f64,
    /// The seed's EE length.
    pub seed_length: f64,
    /// The seed's true min distance.
    pub seed_min_distance: f64,
    /// Hyperparameter fit + posterior time for GP(Gaussian), GP(FK) and GP(FK stacked), and
    /// the KR fit (in that order).
    pub fit_seconds: [f64; 4],
}

/// Picks start and goal: free by `clear` on the truth, end effectors at least 2 from the base
/// and 0.4 to 1.5 rad either side of the obstacle's direction, the straight line between them
/// violating `d_min`.
fn start_and_goal(scene: &Scene, rng: &mut ChaCha8Rng, d_min: f64) -> (Vec<f64>, Vec<f64>) {
    let arm = scene.arm();
    let vertices = scene.obstacles()[0].vertices();
    let cx = vertices.iter().map(|v| v[0]).sum::<f64>() / vertices.len() as f64;
    let cy = vertices.iter().map(|v| v[1]).sum::<f64>() / vertices.len() as f64;
    let direction = cy.atan2(cx);
    let side = |q: &[f64]| {
        let p = arm.end_effector(q);
        let r = p[0].hypot(p[1]);
        let mut a = p[1].atan2(p[0]) - direction;
        while a > std::f64::consts::PI {
            a -= std::f64::consts::TAU;
        }
        while a < -std::f64::consts::PI {
            a += std::f64::consts::TAU;
        }
        (r, a)
    };
    let draw = |sign: f64, rng: &mut ChaCha8Rng| loop {
        let q = arm.sample_uniform(rng);
        let (r, a) = side(&q);
        if r >= 2.0
            && (0.4..=1.5).contains(&(sign * a))
            && scene.signed_distance(&q) >= d_min + 0.15
        {
            return q;
        }
    };
    let mut fallback = None;
    for _ in 0..200 {
        let (start, goal) = (draw(-1.0, rng), draw(1.0, rng));
        let blocked = edge_points(&start, &goal, 0.02)
            .iter()
            .any(|q| scene.signed_distance(q) < d_min);
        if blocked {
            return (start, goal);
        }
        fallback.get_or_insert((start, goal));
    }
    fallback.expect("200 draws")
}

/// Runs the experiment.
pub fn run(args: PlanningArgs) -> Result<(), BenchError> {
    if args.problems == 0 || args.waypoints < 3 || args.dq.is_nan() || args.dq <= 0.0 {
        return Err("need --problems >= 1, --waypoints >= 3 and --dq > 0".into());
    }
    std::fs::create_dir_all(&args.out)?;
    let z = z_for_confidence(args.confidence)?;
    let mut records = vec![];
    let mut problems = vec![];
    // a scene whose start and goal the RRT cannot connect (5 draws) is replaced by the next
    let mut skipped = vec![];
    let mut next_seed = args.seed;
    for problem in 0..args.problems {
        let (info, mut rows) = loop {
            let seed = next_seed;
            next_seed += 1;
            match run_problem(&args, problem, seed, z)? {
                Some(done) => break done,
                None if skipped.len() >= args.problems => {
                    return Err("too many scenes without an RRT seed".into())
                }
                None => skipped.push(seed),
            }
        };
        eprintln!(
            "problem {problem}: T = {}, seed L = {:.2}; {}",
            info.waypoints,
            info.seed_length,
            rows.iter()
                .filter(|r| r.formulation == Formulation::Clearance)
                .map(|r| format!(
                    "{} {:.2}s L {:.2} d {:.3} m {:.3} it {}",
                    r.method,
                    r.seconds,
                    r.length,
                    r.true_min_distance,
                    r.model_min_distance,
                    r.iterations
                ))
                .collect::<Vec<_>>()
                .join("; ")
        );
        problems.push(info);
        records.append(&mut rows);
    }
    let mut report = String::new();
    report.push_str(&format!(
        "# Path optimisation ({} problems, 7 DOF, d_min = {}, dq = {} rad max-norm, {} noisy \
         samples at eta = {})\n\n",
        args.problems, args.d_min, args.dq, args.samples, args.noise
    ));
    report.push_str(&format!(
        "Every model plans with d >= d_min + {} at the waypoints and {} evenly spaced points \
         inside every segment (the margin covers the stretches between them). The lower-bound rows plan with `mu - z sigma`, z = {z:.3} (P = {}); the \
         others with the model's mean. The hybrid answers with the GP (FK) mean where its \
         lower bound is >= d_min + margin and with the mean of 5 sensor readings elsewhere \
         (gradient: GP mean for model answers, the simulated sensor's geometry for sensor \
         answers); its sensor readings per path: {}. \
         \"true\" columns: the geometric distance checked densely (0.01 rad) along the path. \
         Times: this machine; paper: MATLAB fmincon.\n\n",
        args.margin,
        args.segment_points,
        args.confidence,
        readings_note(&records),
    ));
    report.push_str(&table(&records, Formulation::Clearance, args.d_min));
    report.push('\n');
    report.push_str(&table(&records, Formulation::Maximize, args.d_min));
    let mut seeds = summary_line(&problems);
    if !skipped.is_empty() {
        seeds.push_str(&format!(
            " Scenes skipped because the RRT found no seed for 5 start/goal draws: {skipped:?}."
        ));
    }
    report.push_str(&format!("\n{seeds}\n"));
    let narrow = if args.skip_narrow {
        None
    } else {
        let n = narrow::run(&args, z)?;
        report.push('\n');
        report.push_str(&n.markdown);
        Some(n.json)
    };
    print!("{report}");
    std::fs::write(args.out.join("planning.md"), &report)?;
    let json = serde_json::json!({
        "problems": problems,
        "records": records,
        "narrow_passage": narrow,
        "settings": {"d_min": args.d_min, "dq": args.dq, "samples": args.samples,
                     "noise": args.noise, "confidence": args.confidence, "z": z,
                     "margin": args.margin, "segment_points": args.segment_points},
    });
    std::fs::write(
        args.out.join("planning.json"),
        serde_json::to_string_pretty(&json)?,
    )?;
    eprintln!("wrote {}", args.out.join("planning.md").display());
    Ok(())
}

fn readings_note(records: &[Record]) -> String {
    let refined: Vec<usize> = records
        .iter()
        .filter(|r| r.readings > 0)
        .map(|r| r.readings)
        .collect();
    if refined.is_empty() {
        return "none".into();
    }
    format!(
        "mean {:.0}",
        refined.iter().sum::<usize>() as f64 / refined.len() as f64
    )
}

fn summary_line(problems: &[ProblemInfo]) -> String {
    let n = problems.len() as f64;
    let mean = |f: &dyn Fn(&ProblemInfo) -> f64| problems.iter().map(f).sum::<f64>() / n;
    format!(
        "Seeds: {:.1} waypoints, RRT+shortcut {:.3} s, L {:.2}, true min d {:.3} (means). \
         Training per problem: KR {:.2} s, GP (Gaussian) {:.2} s, GP (FK) {:.2} s, \
         GP (FK stacked) {:.2} s (hyperparameters by marginal likelihood + posterior).",
        mean(&|p| p.waypoints as f64),
        mean(&|p| p.seed_seconds),
        mean(&|p| p.seed_length),
        mean(&|p| p.seed_min_distance),
        mean(&|p| p.fit_seconds[3]),
        mean(&|p| p.fit_seconds[0]),
        mean(&|p| p.fit_seconds[1]),
        mean(&|p| p.fit_seconds[2]),
    )
}

fn run_problem(
    args: &PlanningArgs,
    problem: usize,
    seed: u64,
    z: f64,
) -> Result<Option<(ProblemInfo, Vec<Record>)>, BenchError> {
    let scene = Arc::new(paper_scene(seed, 7)?);
    let arm = Arc::new(scene.arm().clone());
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x97A1);
    // training data: uniform configurations, one noisy reading each
    let sensor = SimulatedOracle::new(scene.clone(), args.noise, seed ^ 0x5E75, Duration::ZERO)?;
    let qs = uniform_configurations(&arm, args.samples, seed ^ 0x7A1);
    let ys = sensor.read(&qs, 1)?;
    let fit = |kind| -> Result<(Arc<GpModel>, f64), BenchError> {
        let timer = Instant::now();
        let model = GpModel::fit_auto(
            arm.clone(),
            kind,
            qs.clone(),
            ys.clone(),
            &FitOptions::default(),
        )?;
        Ok((Arc::new(model), timer.elapsed().as_secs_f64()))
    };
    let (gaussian, t_gaussian) = fit(KernelKind::Gaussian)?;
    let (fk, t_fk) = fit(KernelKind::Fk)?;
    let (stacked, t_stacked) = fit(KernelKind::FkStacked)?;
    let timer = Instant::now();
    let kr = Arc::new(KernelRegression::fit(qs, ys)?);
    let t_kr = timer.elapsed().as_secs_f64();
    // the shared seed
    let exact = ExactModel::new(scene.clone());
    let timer = Instant::now();
    let rrt_options = RrtOptions {
        margin: args.d_min,
        seed,
        max_nodes: 10_000,
        ..RrtOptions::default()
    };
    // a problem whose start and goal the RRT cannot connect is drawn again
    let mut attempts = 0;
    let path = loop {
        let (start, goal) = start_and_goal(&scene, &mut rng, args.d_min);
        match rrt(&exact, arm.joint_limits(), &start, &goal, &rrt_options) {
            Ok(path) => break path,
            Err(_) if attempts >= 5 => return Ok(None),
            Err(_) => attempts += 1,
        }
    };
    let path = shortcut(&exact, path, &rrt_options)?;
    let needed = (inf_length(&path) / args.dq).ceil() as usize + 1;
    let waypoints = args.waypoints.max(needed);
    let seed_path = resample(&path, waypoints, args.dq)?;
    let seed_seconds = timer.elapsed().as_secs_f64();
    let info = ProblemInfo {
        problem,
        seed,
        waypoints,
        seed_seconds,
        seed_length: end_effector_length(&arm, &seed_path),
        seed_min_distance: dense_min_distance(&scene, &seed_path, 0.01).0,
        fit_seconds: [t_gaussian, t_fk, t_stacked, t_kr],
    };
    let noisy_sensor: Arc<dyn Oracle> = Arc::new(SimulatedOracle::new(
        scene.clone(),
        args.noise,
        seed ^ 0xB015E,
        Duration::ZERO,
    )?);
    let hybrid_sensor: Arc<dyn Oracle> = Arc::new(SimulatedOracle::new(
        scene.clone(),
        args.noise,
        seed ^ 0x2EF1,
        Duration::ZERO,
    )?);
    let models: Vec<(&str, Box<dyn DistanceModel>)> = vec![
        ("GJK/EPA", Box::new(exact)),
        (
            "GJK/EPA noisy",
            Box::new(OracleModel::new(noisy_sensor, 7, 1, 0.1)?),
        ),
        ("KR", Box::new(KernelRegressionModel::new(kr, 7))),
        (
            "GP (Gaussian)",
            Box::new(GpDistanceModel::mean(gaussian.clone())),
        ),
        ("GP (FK)", Box::new(GpDistanceModel::mean(fk.clone()))),
        (
            "GP (FK), lower bound",
            Box::new(GpDistanceModel::lower_bound(fk.clone(), z)?),
        ),
        (
            "GP (FK stacked)",
            Box::new(GpDistanceModel::mean(stacked.clone())),
        ),
        (
            "GP (FK stacked), lower bound",
            Box::new(GpDistanceModel::lower_bound(stacked.clone(), z)?),
        ),
    ];
    let mut records = vec![];
    for formulation in [Formulation::Clearance, Formulation::Maximize] {
        let options = OptimizerOptions {
            formulation,
            d_min: args.d_min + args.margin,
            dq: args.dq,
            segment_points: args.segment_points,
            ..OptimizerOptions::default()
        };
        let mut exact_length = f64::NAN;
        for (method, model) in &models {
            let out = optimize(model.as_ref(), &arm, &seed_path, &options)?;
            let (truth, _) = dense_min_distance(&scene, &out.path, 0.01);
            if *method == "GJK/EPA" {
                exact_length = out.length;
            }
            records.push(Record {
                problem,
                formulation,
                method: method.to_string(),
                seconds: out.seconds,
                length: out.length,
                exact_length,
                true_min_distance: truth,
                model_min_distance: out.min_distance,
                iterations: out.iterations,
                meets_clearance: truth >= args.d_min,
                collision_free: truth > 0.0,
                readings: 0,
            });
        }
        // the hybrid: GP (FK) where its lower bound clears the planning clearance, the mean
        // of 5 sensor readings elsewhere (a fresh one per formulation, for its counts)
        let policy = HybridPolicy {
            confidence: args.confidence,
            threshold: options.d_min,
            oracle_samples: 5,
        };
        let hybrid = HybridDistanceModel::new(fk.clone(), hybrid_sensor.clone(), policy)?
            .with_geometric_gradient(scene.clone());
        let out = optimize(&hybrid, &arm, &seed_path, &options)?;
        let (_, oracle_answers) = hybrid.counts();
        let (truth, _) = dense_min_distance(&scene, &out.path, 0.01);
        records.push(Record {
            problem,
            formulation,
            method: format!(
                "Hybrid GP (FK) + sensor (P = {:.0}%, N_d = 5)",
                100.0 * args.confidence
            ),
            seconds: out.seconds,
            length: out.length,
            exact_length,
            true_min_distance: truth,
            model_min_distance: out.min_distance,
            iterations: out.iterations,
            meets_clearance: truth >= args.d_min,
            collision_free: truth > 0.0,
            readings: oracle_answers * policy.oracle_samples,
        });
    }
    Ok(Some((info, records)))
}

fn table(records: &[Record], formulation: Formulation, d_min: f64) -> String {
    let clearance = formulation == Formulation::Clearance;
    let mut out = String::new();
    if clearance {
        out.push_str("## Clearance constraint (Table II): min L s.t. d >= d_min\n\n");
        out.push_str(
            "| Method | time (s) | L | L / L(GJK/EPA) | true min d - d_min | meets d_min | \
             collision-free | QPs | paper time (s) | paper L | paper min d - d_min |\n",
        );
    } else {
        out.push_str("## Clearance maximisation (Table III): min exp(-min d) L\n\n");
        out.push_str(
            "| Method | time (s) | L | L / L(GJK/EPA) | true min d | meets d_min | \
             collision-free | QPs | paper time (s) | paper L | paper min d |\n",
        );
    }
    out.push_str("|---|---|---|---|---|---|---|---|---|---|---|\n");
    let mut methods: Vec<&str> = vec![];
    for r in records {
        if !methods.contains(&r.method.as_str()) {
            methods.push(&r.method);
        }
    }
    for method in methods {
        let rows: Vec<&Record> = records
            .iter()
            .filter(|r| r.formulation == formulation && r.method == method)
            .collect();
        if rows.is_empty() {
            continue;
        }
        let n = rows.len() as f64;
        let mean = |f: &dyn Fn(&Record) -> f64| rows.iter().map(|r| f(r)).sum::<f64>() / n;
        let share = |f: &dyn Fn(&Record) -> bool| {
            let k = rows.iter().filter(|r| f(r)).count();
            format!("{k}/{} ({:.0}%)", rows.len(), 100.0 * k as f64 / n)
        };
        let offset = if clearance { d_min } else { 0.0 };
        let paper = PAPER.iter().find(|p| p.0 == method).map(|p| {
            let v = if clearance { p.1 } else { p.2 };
            format!("{:.1} | {:.1} | {:.2}", v[0], v[1], v[2])
        });
        out.push_str(&format!(
            "| {method} | {:.3} | {:.2} | {:.3} | {:+.3} | {} | {} | {:.0} | {} |\n",
            mean(&|r| r.seconds),
            mean(&|r| r.length),
            mean(&|r| r.length / r.exact_length),
            mean(&|r| r.true_min_distance - offset),
            share(&|r| r.meets_clearance),
            share(&|r| r.collision_free),
            mean(&|r| r.iterations as f64),
            paper.unwrap_or_else(|| "- | - | -".into()),
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn start_and_goal_are_free_and_on_either_side() {
        let scene = paper_scene(3, 7).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (start, goal) = start_and_goal(&scene, &mut rng, 0.2);
        assert!(scene.signed_distance(&start) >= 0.35);
        assert!(scene.signed_distance(&goal) >= 0.35);
        assert!(scene.arm().within_limits(&start) && scene.arm().within_limits(&goal));
        let (a, b) = (
            scene.arm().end_effector(&start),
            scene.arm().end_effector(&goal),
        );
        // opposite sides: the cross products with the obstacle direction differ in sign
        let v = scene.obstacles()[0].vertices();
        let c = [
            v.iter().map(|p| p[0]).sum::<f64>() / v.len() as f64,
            v.iter().map(|p| p[1]).sum::<f64>() / v.len() as f64,
        ];
        let cross = |p: [f64; 2]| c[0] * p[1] - c[1] * p[0];
        assert!(cross(a) * cross(b) < 0.0);
    }
}
