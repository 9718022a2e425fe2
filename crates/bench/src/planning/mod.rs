//! `clearance-bench planning`: the paper's path optimisation experiments (Tables II and III),
//! every path certified, and the narrow passage (Fig. 5).
//!
//! Every problem is a fresh paper scene (`paper_scene`, 7 DOF) with `--samples` noisy training
//! samples (eta = `--noise`). Start and goal are collision-free configurations whose end
//! effectors lie on either side of the obstacle's bearing, chosen so that the straight
//! joint-space line between them violates the clearance. Every row runs the whole planner,
//! [`clearance_core::planning::plan`] (the function `clearance plan` runs): its own RRT seed
//! on its own model, shortcuts, the optimiser, the certification and its repairs, with the
//! planner flags shared with `clearance plan` ([`PlannerFlags`](clearance::cli::PlannerFlags)). Every path is then judged on
//! the TRUE geometry, densely: waypoints and the segments between them at 0.01 rad per joint.
//!
//! **Rows** ([`ROWS`]): each is a planning model and a certifier built from the problem's
//! trained models and sensor ([`Fitted`]), the GP kinds and the workspace field model among
//! them. To add a row, add its trained model to [`Fitted`] and one [`Row`] to [`ROWS`].

mod http;
mod narrow;
mod problems;

use problems::start_and_goal;
pub use problems::PlanningArgs;

use crate::measure::quantile;
use crate::BenchError;
use clearance_core::field::{FieldModel, FieldSettings};
use clearance_core::geometry::Scene;
use clearance_core::gp::{FitOptions, GpModel};
use clearance_core::hybrid::HybridPolicy;
use clearance_core::kernel::KernelKind;
use clearance_core::model::Model;
use clearance_core::oracle::{Oracle, SimulatedOracle};
use clearance_core::planning::distance::{
    DistanceModel, ExactModel, HybridDistanceModel, KernelRegressionModel, LearnedModel,
    OracleModel,
};
use clearance_core::planning::{
    dense_min_distance, plan, Certifier, ExactCertifier, Formulation, ModelCertifier, PlanOptions,
    PlannedPath, PlanningError,
};
use clearance_core::regression::KernelRegression;
use clearance_core::robot::Arm;
use clearance_core::sampling::uniform_configurations;
use clearance_core::scenario::paper_scene;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The paper's (MATLAB) numbers: time (s), L, min d - d_min (Table II) or min d (Table III).
const PAPER: [(&str, [f64; 3], [f64; 3]); 5] = [
    ("GJK/EPA", [864.1, 14.4, 0.16], [481.9, 4.3, 1.73]),
    ("GJK/EPA noisy", [240.4, 16.5, 0.23], [56.4, 32.3, 0.47]),
    ("KR", [29.1, 26.9, 0.29], [28.7, 9.3, 0.03]),
    ("GP (Gaussian)", [49.2, 16.1, -0.12], [15.7, 4.5, -0.25]),
    ("GP (FK)", [106.8, 13.7, 0.06], [51.0, 4.9, 1.24]),
];

/// One problem's trained models and sensors: what the rows are built from.
pub struct Fitted {
    /// The true scene.
    pub scene: Arc<Scene>,
    /// The arm.
    pub arm: Arc<Arm>,
    /// GP with the Gaussian kernel on joint angles.
    pub gaussian: Arc<Model>,
    /// GP with the paper's FK kernel.
    pub fk: Arc<Model>,
    /// GP with the stacked FK kernel.
    pub stacked: Arc<Model>,
    /// The workspace field model (cross-conformal bound).
    pub field: Arc<Model>,
    /// Kernel regression.
    pub kr: Arc<KernelRegression>,
    /// Sensor noise.
    pub noise: f64,
    /// The problem's seed, for the sensors' seeds.
    pub seed: u64,
    /// Readings averaged per sensor answer.
    pub oracle_samples: usize,
    /// The planner's confidence and clearance (the hybrid's policy).
    pub confidence: f64,
    /// `d_min + margin`: the hybrid's threshold.
    pub threshold: f64,
}

impl Fitted {
    /// A fresh simulated sensor of the scene (`salt` makes each row's readings its own).
    pub fn sensor(&self, salt: u64) -> Result<Arc<dyn Oracle>, PlanningError> {
        Ok(Arc::new(SimulatedOracle::new(
            self.scene.clone(),
            self.noise,
            self.seed ^ salt,
            Duration::ZERO,
        )?))
    }

    /// The hybrid of `model` and a sensor (`sensor_salt`) under the problem's policy, geometric
    /// gradients for sensor answers, and its certifier (`certifier_salt`): a hybrid row.
    pub fn hybrid(
        &self,
        model: &Arc<Model>,
        sensor_salt: u64,
        certifier_salt: u64,
    ) -> Result<Built, PlanningError> {
        let policy = HybridPolicy {
            confidence: self.confidence,
            threshold: self.threshold,
            oracle_samples: self.oracle_samples,
        };
        let hybrid = HybridDistanceModel::new(model.clone(), self.sensor(sensor_salt)?, policy)?
            .with_geometric_gradient(self.scene.clone());
        Ok((
            Box::new(hybrid),
            self.certifier(Some(model), certifier_salt)?,
        ))
    }

    /// A certifier of `model`'s bounds (none: the sensor alone) and a sensor.
    pub fn certifier(
        &self,
        model: Option<&Arc<Model>>,
        salt: u64,
    ) -> Result<Box<dyn Certifier>, PlanningError> {
        Ok(Box::new(ModelCertifier::new(
            self.arm.clone(),
            model.cloned(),
            Some((self.sensor(salt)?, self.oracle_samples)),
        )?))
    }
}

/// A planning model and its certifier.
pub type Built = (Box<dyn DistanceModel>, Box<dyn Certifier>);

/// One row of the tables.
pub struct Row {
    /// The key for `--rows`.
    pub key: &'static str,
    /// The label in the tables (the paper's name where it has one).
    pub label: &'static str,
    /// What it plans on and certifies with, in words.
    pub about: &'static str,
    /// Builds the row for a problem.
    pub build: fn(&Fitted) -> Result<Built, PlanningError>,
}

/// Every row, in table order.
pub const ROWS: &[Row] = &[
    Row {
        key: "exact",
        label: "GJK/EPA",
        about: "plans on and certifies with the exact geometry",
        build: |f| {
            Ok((
                Box::new(ExactModel::new(f.scene.clone())),
                Box::new(ExactCertifier::new(f.scene.clone())),
            ))
        },
    },
    Row {
        key: "noisy",
        label: "GJK/EPA noisy",
        about: "plans on single sensor readings (gradient by differences of readings), \
                certifies with the sensor",
        build: |f| {
            Ok((
                Box::new(OracleModel::new(f.sensor(0xB015E)?, f.arm.dof(), 1, 0.1)?),
                f.certifier(None, 0xC0)?,
            ))
        },
    },
    Row {
        key: "kr",
        label: "KR",
        about: "plans on kernel regression (no bound), certifies with the sensor",
        build: |f| {
            Ok((
                Box::new(KernelRegressionModel::new(f.kr.clone(), f.arm.dof())),
                f.certifier(None, 0xC1)?,
            ))
        },
    },
    Row {
        key: "gp-gaussian",
        label: "GP (Gaussian)",
        about: "plans on the mean, certifies with its bound and the sensor",
        build: |f| {
            Ok((
                Box::new(LearnedModel::mean(f.gaussian.clone())),
                f.certifier(Some(&f.gaussian), 0xC2)?,
            ))
        },
    },
    Row {
        key: "gp-fk",
        label: "GP (FK)",
        about: "plans on the mean, certifies with its bound and the sensor",
        build: |f| {
            Ok((
                Box::new(LearnedModel::mean(f.fk.clone())),
                f.certifier(Some(&f.fk), 0xC3)?,
            ))
        },
    },
    Row {
        key: "gp-fk-lb",
        label: "GP (FK), lower bound",
        about: "plans on the lower bound at --plan-confidence, certifies with its bound and the \
                sensor",
        build: |f| {
            Ok((
                Box::new(LearnedModel::lower_bound(f.fk.clone(), f.confidence)?),
                f.certifier(Some(&f.fk), 0xC4)?,
            ))
        },
    },
    Row {
        key: "stacked",
        label: "GP (FK stacked)",
        about: "plans on the mean, certifies with its bound and the sensor",
        build: |f| {
            Ok((
                Box::new(LearnedModel::mean(f.stacked.clone())),
                f.certifier(Some(&f.stacked), 0xC5)?,
            ))
        },
    },
    Row {
        key: "stacked-lb",
        label: "GP (FK stacked), lower bound",
        about: "plans on the lower bound at --plan-confidence, certifies with its bound and the \
                sensor",
        build: |f| {
            Ok((
                Box::new(LearnedModel::lower_bound(f.stacked.clone(), f.confidence)?),
                f.certifier(Some(&f.stacked), 0xC6)?,
            ))
        },
    },
    Row {
        key: "field-lb",
        label: "Field, lower bound",
        about: "plans on the workspace field model's cross-conformal lower bound at \
                --plan-confidence, certifies with that bound and the sensor",
        build: |f| {
            Ok((
                Box::new(LearnedModel::lower_bound(f.field.clone(), f.confidence)?),
                f.certifier(Some(&f.field), 0xC8)?,
            ))
        },
    },
    Row {
        key: "hybrid",
        label: "Hybrid GP (FK) + sensor",
        about: "plans on the hybrid (GP (FK) mean where its bound at --plan-confidence clears \
                d_min + margin, 5 sensor readings elsewhere, geometric gradient for sensor \
                answers), certifies with the GP (FK) bound and the sensor",
        build: |f| f.hybrid(&f.fk, 0x2EF1, 0xC7),
    },
    Row {
        key: "field-hybrid",
        label: "Hybrid field + sensor",
        about: "plans on the hybrid of the workspace field (its mean where its bound at \
                --plan-confidence clears d_min + margin, 5 sensor readings elsewhere, geometric \
                gradient for sensor answers), certifies with the field's bound and the sensor",
        build: |f| f.hybrid(&f.field, 0x2EF2, 0xC9),
    },
];

/// One planned path, judged on the true geometry.
#[derive(Debug, Clone, Serialize)]
pub struct Record {
    /// Problem number.
    pub problem: usize,
    /// Which objective.
    pub objective: Formulation,
    /// The row's key.
    pub row: String,
    /// Whether the planner returned a path (`false`: `error` says why).
    pub planned: bool,
    /// The planner's error, if any.
    pub error: Option<String>,
    /// Whether it was certified.
    pub certified: bool,
    /// The certificate's lower bound of the smallest distance along the path.
    pub min_lower_bound: f64,
    /// The true smallest distance along the path (dense, 0.01 rad).
    pub true_min_distance: f64,
    /// Whether the true smallest distance is at least d_min.
    pub meets_clearance: bool,
    /// True end-effector length.
    pub length: f64,
    /// Wall time of the whole planner call (seed, optimisation, certification, repairs).
    pub seconds: f64,
    /// Sensor answers (certification, repairs, ends).
    pub oracle_calls: usize,
    /// Check points of the last certificate.
    pub check_points: usize,
    /// Repairs.
    pub repairs: usize,
    /// QPs.
    pub iterations: usize,
    /// Calls of the planning model.
    pub model_calls: usize,
    /// Calls of the certifier.
    pub certifier_calls: usize,
    /// The planner's full answer.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub answer: Option<PlannedPath>,
}

/// One problem's setup.
#[derive(Debug, Clone, Serialize)]
pub struct ProblemInfo {
    /// Problem number.
    pub problem: usize,
    /// The scene's seed (`paper_scene(seed, 7)`).
    pub seed: u64,
    /// Start and goal.
    pub start: Vec<f64>,
    /// Goal.
    pub goal: Vec<f64>,
    /// Fit times (s): GP (Gaussian), GP (FK), GP (FK stacked), KR, field.
    pub fit_seconds: [f64; 5],
}

fn fit(args: &PlanningArgs, seed: u64) -> Result<(Fitted, [f64; 5]), BenchError> {
    let scene = Arc::new(paper_scene(seed, 7)?);
    let arm = scene.arm().expect("a planar scene").clone();
    let sensor = SimulatedOracle::new(scene.clone(), args.noise, seed ^ 0x5E75, Duration::ZERO)?;
    let qs = uniform_configurations(&arm, args.samples, seed ^ 0x7A1);
    let ys = sensor.read(&qs, 1)?;
    let fit = |kind| -> Result<(GpModel, f64), BenchError> {
        let timer = Instant::now();
        let model = GpModel::fit_auto(
            arm.clone(),
            kind,
            qs.clone(),
            ys.clone(),
            &FitOptions::default(),
        )?;
        Ok((model, timer.elapsed().as_secs_f64()))
    };
    let (gaussian, t_gaussian) = fit(KernelKind::Gaussian)?;
    let (fk, t_fk) = fit(KernelKind::Fk)?;
    let (stacked, t_stacked) = fit(KernelKind::FkStacked)?;
    let timer = Instant::now();
    let kr = Arc::new(KernelRegression::fit(qs.clone(), ys.clone())?);
    let t_kr = timer.elapsed().as_secs_f64();
    let timer = Instant::now();
    let field = FieldModel::fit(arm.clone(), &FieldSettings::default(), qs, ys)?;
    let t_field = timer.elapsed().as_secs_f64();
    let fitted = Fitted {
        scene,
        arm,
        gaussian: Arc::new(Model::from(gaussian)),
        fk: Arc::new(Model::from(fk)),
        stacked: Arc::new(Model::from(stacked)),
        field: Arc::new(Model::from(field)),
        kr,
        noise: args.noise,
        seed,
        oracle_samples: args.planner.oracle_samples,
        confidence: args.planner.plan_confidence,
        threshold: args.planner.d_min + args.planner.margin,
    };
    Ok((fitted, [t_gaussian, t_fk, t_stacked, t_kr, t_field]))
}

fn selected(args: &PlanningArgs) -> Result<Vec<&'static Row>, BenchError> {
    if args.rows.is_empty() {
        return Ok(ROWS.iter().collect());
    }
    args.rows
        .iter()
        .map(|k| {
            ROWS.iter().find(|r| r.key == k).ok_or_else(|| {
                let keys: Vec<&str> = ROWS.iter().map(|r| r.key).collect();
                BenchError::from(format!("unknown row {k:?}: use one of {keys:?}"))
            })
        })
        .collect()
}

/// Plans one problem with one row and judges the path on the truth.
fn run_row(
    row: &Row,
    fitted: &Fitted,
    problem: usize,
    start: &[f64],
    goal: &[f64],
    options: &PlanOptions,
) -> Result<Record, BenchError> {
    let (model, certifier) = (row.build)(fitted)?;
    let timer = Instant::now();
    let result = plan(
        model.as_ref(),
        certifier.as_ref(),
        &fitted.arm,
        start,
        goal,
        options,
    );
    let seconds = timer.elapsed().as_secs_f64();
    let mut record = Record {
        problem,
        objective: options.objective,
        row: row.key.to_string(),
        planned: false,
        error: None,
        certified: false,
        min_lower_bound: f64::NEG_INFINITY,
        true_min_distance: f64::NAN,
        meets_clearance: false,
        length: f64::NAN,
        seconds,
        oracle_calls: 0,
        check_points: 0,
        repairs: 0,
        iterations: 0,
        model_calls: 0,
        certifier_calls: 0,
        answer: None,
    };
    match result {
        Ok(out) => {
            let truth = dense_min_distance(&fitted.scene, &out.path, 0.01).0;
            record.planned = true;
            record.certified = out.certified;
            record.min_lower_bound = out.min_lower_bound;
            record.true_min_distance = truth;
            record.meets_clearance = truth >= options.d_min;
            record.length = out.length;
            record.oracle_calls = out.oracle_calls;
            record.check_points = out.check_points;
            record.repairs = out.repairs;
            record.iterations = out.iterations;
            record.model_calls = out.model_calls;
            record.certifier_calls = out.certifier_calls;
            record.answer = Some(out);
        }
        // a planner that finds no path (or whose model fails) is a result of the row
        Err(
            e @ (PlanningError::NoPath(_) | PlanningError::Solver(_) | PlanningError::Model(_)),
        ) => {
            record.error = Some(e.to_string());
        }
        Err(e @ PlanningError::InvalidArgument(_)) => return Err(e.into()),
    }
    Ok(record)
}

/// Runs the experiment.
pub fn run(args: PlanningArgs) -> Result<(), BenchError> {
    if args.problems == 0 {
        return Err("need --problems >= 1".into());
    }
    let rows = selected(&args)?;
    let objectives = args.planner.objectives(&Formulation::ALL);
    for objective in &objectives {
        args.planner.options(*objective).validate()?;
    }
    std::fs::create_dir_all(&args.out)?;
    let started = Instant::now();
    let mut records = vec![];
    let mut problems = vec![];
    for problem in 0..args.problems {
        let seed = args.seed + problem as u64;
        let (fitted, fit_seconds) = fit(&args, seed)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x97A1);
        let (start, goal) = start_and_goal(&fitted.scene, &mut rng, args.planner.d_min);
        let mut line = vec![];
        for objective in &objectives {
            let options = args.planner.options(*objective);
            for row in &rows {
                let r = run_row(row, &fitted, problem, &start, &goal, &options)?;
                let stages = r.answer.as_ref().map_or(String::new(), |a| {
                    format!(
                        " [ends {:.2} seed {:.2} opt {:.2} cert {:.2}; it {} mc {} cc {} rrt {}n/{}b cp {}]",
                        a.stages.ends,
                        a.stages.seed,
                        a.stages.optimize,
                        a.stages.certify,
                        a.iterations,
                        a.model_calls,
                        a.certifier_calls,
                        a.rrt.nodes,
                        a.rrt.batches,
                        a.check_points
                    )
                });
                line.push(format!(
                    "{}/{} {}{:.2}s L {:.2} d {:.3} lb {:.3} o {} r {}{stages}",
                    row.key,
                    &objective.as_str()[..3],
                    if r.certified {
                        "C "
                    } else if r.planned {
                        "- "
                    } else {
                        "X "
                    },
                    r.seconds,
                    r.length,
                    r.true_min_distance,
                    r.min_lower_bound,
                    r.oracle_calls,
                    r.repairs
                ));
                records.push(r);
            }
        }
        eprintln!("problem {problem} (scene {seed}): {}", line.join("; "));
        problems.push(ProblemInfo {
            problem,
            seed,
            start,
            goal,
            fit_seconds,
        });
    }
    let mut report = String::new();
    let p = &args.planner;
    report.push_str(&format!(
        "# Path planning ({} problems, 7 DOF, d_min = {}, dq = {} rad max-norm, {} noisy \
         samples at eta = {}, scenes {}..{})\n\n",
        args.problems,
        p.d_min,
        p.dq,
        args.samples,
        args.noise,
        args.seed,
        args.seed + args.problems as u64 - 1
    ));
    let point = p.options(Formulation::Clearance).point_confidence()?;
    report.push_str(&format!(
        "Every row runs the whole planner (`clearance_core::planning::plan`, as `clearance \
         plan` does): RRT-Connect seed on its own model, shortcuts, the optimiser with d >= \
         d_min + {} at the waypoints and {} points inside every segment, then the Lipschitz \
         certification of the whole polyline at path confidence P = {} (every bound at \
         {point:.8}: Bonferroni over {} check points x {} certificates) with at most {} \
         repairs; sensor answers average {} readings. \"truly meets\": the geometric distance \
         checked densely (0.01 rad) along the path; \"certified, truly violating\" must be 0. \
         Times: the whole planner call per problem (training excluded), this machine; \
         paper: MATLAB fmincon, optimisation only.\n\n",
        p.margin,
        p.segment_points,
        p.confidence,
        p.check_points,
        p.repairs + 1,
        p.repairs,
        p.oracle_samples,
    ));
    report.push_str("Rows:\n\n");
    for row in &rows {
        report.push_str(&format!("- `{}` {}: {}\n", row.key, row.label, row.about));
    }
    report.push('\n');
    for objective in &objectives {
        report.push_str(&table(&records, &rows, *objective, p.d_min));
        report.push('\n');
    }
    let n = problems.len() as f64;
    let fits: Vec<f64> = (0..5)
        .map(|k| problems.iter().map(|p| p.fit_seconds[k]).sum::<f64>() / n)
        .collect();
    report.push_str(&format!(
        "Training per problem (not in the times): GP (Gaussian) {:.2} s, GP (FK) {:.2} s, \
         GP (FK stacked) {:.2} s, KR {:.2} s, field {:.2} s. Whole run: {:.0} s.\n",
        fits[0],
        fits[1],
        fits[2],
        fits[3],
        fits[4],
        started.elapsed().as_secs_f64()
    ));
    let http = if args.http {
        let h = http::run(&args)?;
        report.push('\n');
        report.push_str(&h.markdown);
        Some(h.json)
    } else {
        None
    };
    let narrow = if args.skip_narrow {
        None
    } else {
        let n = narrow::run(&args)?;
        report.push('\n');
        report.push_str(&n.markdown);
        Some(n.json)
    };
    print!("{report}");
    std::fs::write(args.out.join("planning.md"), &report)?;
    let json = serde_json::json!({
        "problems": problems,
        "records": records,
        "http": http,
        "narrow_passage": narrow,
        "settings": {"planner": format!("{:?}", args.planner), "samples": args.samples,
                     "noise": args.noise, "point_confidence": point},
    });
    std::fs::write(
        args.out.join("planning.json"),
        serde_json::to_string_pretty(&json)?,
    )?;
    eprintln!("wrote {}", args.out.join("planning.md").display());
    Ok(())
}

fn table(records: &[Record], rows: &[&Row], objective: Formulation, d_min: f64) -> String {
    let clearance = objective == Formulation::Clearance;
    let mut out = String::new();
    if clearance {
        out.push_str("## Clearance constraint (Table II): min L s.t. d >= d_min\n\n");
    } else {
        out.push_str("## Clearance maximisation (Table III): min exp(-min d) L\n\n");
    }
    out.push_str(
        "| Method | certified | truly meets d_min | certified, truly violating | no path | L | \
         L / L(GJK/EPA) | true min d | oracle calls / problem | oracle calls / certified | \
         repairs | time median (s) | p95 | max | paper time (s) | paper L |\n",
    );
    out.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    let exact_length = |problem: usize| {
        records
            .iter()
            .find(|r| r.problem == problem && r.objective == objective && r.row == "exact")
            .map_or(f64::NAN, |r| r.length)
    };
    for row in rows {
        let rs: Vec<&Record> = records
            .iter()
            .filter(|r| r.objective == objective && r.row == row.key)
            .collect();
        if rs.is_empty() {
            continue;
        }
        let n = rs.len();
        let share = |k: usize| format!("{k}/{n} ({:.0}%)", 100.0 * k as f64 / n as f64);
        let planned: Vec<&&Record> = rs.iter().filter(|r| r.planned).collect();
        let mean = |f: &dyn Fn(&Record) -> f64| {
            let v: Vec<f64> = planned
                .iter()
                .map(|r| f(r))
                .filter(|x| x.is_finite())
                .collect();
            v.iter().sum::<f64>() / v.len().max(1) as f64
        };
        let certified = rs.iter().filter(|r| r.certified).count();
        let wrong = rs
            .iter()
            .filter(|r| r.certified && !r.meets_clearance)
            .count();
        let meets = rs.iter().filter(|r| r.meets_clearance).count();
        let times: Vec<f64> = rs.iter().map(|r| r.seconds).collect();
        let certified_oracle: Vec<f64> = rs
            .iter()
            .filter(|r| r.certified)
            .map(|r| r.oracle_calls as f64)
            .collect();
        let paper = PAPER.iter().find(|p| p.0 == row.label).map(|p| {
            let v = if clearance { p.1 } else { p.2 };
            format!("{:.1} | {:.1}", v[0], v[1])
        });
        out.push_str(&format!(
            "| {} | {} | {} | {wrong} | {} | {:.2} | {:.3} | {:+.3} | {:.0} | {} | {:.2} | {:.3} | \
             {:.3} | {:.3} | {} |\n",
            row.label,
            share(certified),
            share(meets),
            n - planned.len(),
            mean(&|r| r.length),
            mean(&|r| r.length / exact_length(r.problem)),
            mean(&|r| r.true_min_distance) - if clearance { d_min } else { 0.0 },
            mean(&|r| r.oracle_calls as f64),
            if certified_oracle.is_empty() {
                "-".to_string()
            } else {
                format!(
                    "{:.0}",
                    certified_oracle.iter().sum::<f64>() / certified_oracle.len() as f64
                )
            },
            mean(&|r| r.repairs as f64),
            quantile(&times, 0.5),
            quantile(&times, 0.95),
            quantile(&times, 1.0),
            paper.unwrap_or_else(|| "- | -".into()),
        ));
    }
    out.push_str(&format!(
        "\n\"true min d\" is {}; L and the clearance are means over the problems with a path.\n",
        if clearance { "min d - d_min" } else { "min d" }
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use clearance::cli::PlannerFlags;
    use std::path::PathBuf;

    #[test]
    fn start_and_goal_are_free_and_on_either_side() {
        let scene = paper_scene(3, 7).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (start, goal) = start_and_goal(&scene, &mut rng, 0.2);
        assert!(scene.signed_distance(&start) >= 0.35);
        assert!(scene.signed_distance(&goal) >= 0.35);
        assert!(
            scene.arm().expect("a planar scene").within_limits(&start)
                && scene.arm().expect("a planar scene").within_limits(&goal)
        );
        let (a, b) = (
            scene.arm().expect("a planar scene").end_effector(&start),
            scene.arm().expect("a planar scene").end_effector(&goal),
        );
        // opposite sides: the cross products with the obstacle direction differ in sign
        let v = scene.as_planar().expect("a planar scene").obstacles()[0].vertices();
        let c = [
            v.iter().map(|p| p[0]).sum::<f64>() / v.len() as f64,
            v.iter().map(|p| p[1]).sum::<f64>() / v.len() as f64,
        ];
        let cross = |p: [f64; 2]| c[0] * p[1] - c[1] * p[0];
        assert!(cross(a) * cross(b) < 0.0);
    }

    #[test]
    fn row_keys_are_unique_and_selectable() {
        let mut keys: Vec<&str> = ROWS.iter().map(|r| r.key).collect();
        keys.sort();
        keys.dedup();
        assert_eq!(keys.len(), ROWS.len());
        let args = PlanningArgs {
            problems: 1,
            out: PathBuf::from("x"),
            seed: 0,
            samples: 10,
            noise: 0.05,
            rows: vec!["exact".into(), "nope".into()],
            skip_narrow: true,
            http: false,
            planner: PlannerFlags::default(),
        };
        assert!(selected(&args).is_err());
    }
}
