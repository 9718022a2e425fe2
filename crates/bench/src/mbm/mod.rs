//! `clearance-bench mbm`: the exact signed distance of the spherized Panda and UR5 on the
//! MotionBenchMaker scenes, checked against an independent implementation (its own forward
//! kinematics and closed forms of spheres against boxes and cylinders), and its cost per
//! configuration on one core beside parry's own cost for the same pairs, with a 10,000-point
//! cloud added, and over HTTP.
//!
//! The data (VAMP's `resources/`) is fetched into a cache on first use; see [`data`].

pub mod data;
pub mod reference;

use super::measure::{best_time, machine_line, micros_per, sig, write_output, Table};
use super::BenchError;
use clearance_api::spec::EnvironmentSpec;
use clearance_core::geometry::Scene;
use clearance_core::robot::spatial::{SpatialRobot, UrdfOptions};
use data::{BenchRobot, Problem, ROBOTS, SCENARIOS};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reference::Reference;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Flags of `clearance-bench mbm`.
#[derive(Debug, Clone, clap::Args)]
pub struct MbmArgs {
    /// Problems per scenario checked against the reference.
    #[arg(long, default_value_t = 5)]
    pub problems: usize,
    /// Uniform configurations per problem, beside its start and goal.
    #[arg(long, default_value_t = 1000)]
    pub configurations: usize,
    /// Configurations per timed batch.
    #[arg(long, default_value_t = 1000)]
    pub batch: usize,
    /// Points of the cloud added for the cloud figure.
    #[arg(long, default_value_t = 10_000)]
    pub cloud_points: usize,
    /// Seconds of repetitions per figure (each figure is the fastest repetition).
    #[arg(long, default_value_t = 1.0)]
    pub budget: f64,
    /// Skip the HTTP figure.
    #[arg(long)]
    pub no_http: bool,
    /// Directory for `mbm.md` (created); stdout only when absent.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// A problem's scene as the service builds it, with the reference beside it.
pub struct Checked {
    /// The problem.
    pub problem: Problem,
    /// The spec (the spherized URDF among the problem's obstacles).
    pub spec: Value,
    /// The core's scene.
    pub scene: Scene,
    /// The independent implementation.
    pub reference: Reference,
}

/// Builds problem `number` of `scenario` for `robot` both ways.
pub fn checked(
    resources: &Path,
    robot: BenchRobot,
    scenario: &str,
    number: usize,
) -> Result<Checked, BenchError> {
    let empty = data::spec(resources, robot, &[])?;
    let joints = joints_of(&empty, robot)?;
    let problem = data::problem(resources, robot, scenario, number, &joints)?;
    let spec = data::spec(resources, robot, &problem.obstacles)?;
    let scene = EnvironmentSpec::parse(&spec)?.validate()?;
    let urdf = spec["robot"]["urdf"].as_str().ok_or("urdf")?;
    let reference = Reference::new(urdf, &joints, &problem.obstacles)?;
    Ok(Checked {
        problem,
        spec,
        scene,
        reference,
    })
}

/// The chain's joints, in configuration order, as the service reads them.
fn joints_of(spec: &Value, robot: BenchRobot) -> Result<Vec<String>, BenchError> {
    let urdf = spec["robot"]["urdf"].as_str().ok_or("urdf")?;
    let options = UrdfOptions {
        tip_link: Some(robot.tip_link.to_string()),
        ..UrdfOptions::default()
    };
    let spatial = SpatialRobot::from_urdf(urdf, &Default::default(), &options)?;
    Ok(spatial.joint_names().to_vec())
}

/// The problem's start and goal and `n` uniform configurations within the joint limits.
pub fn configurations(checked: &Checked, n: usize, seed: u64) -> Vec<Vec<f64>> {
    let robot = checked.scene.robot();
    let limits = robot.as_spatial().expect("spatial").joint_limits().to_vec();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut qs = vec![checked.problem.start.clone(), checked.problem.goal.clone()];
    qs.extend((0..n).map(|_| {
        limits
            .iter()
            .map(|&(lo, hi)| rng.random_range(lo..hi))
            .collect::<Vec<f64>>()
    }));
    qs
}

/// The largest difference between the core's and the reference's signed distance.
pub fn largest_difference(checked: &Checked, qs: &[Vec<f64>]) -> f64 {
    let ours = checked.scene.signed_distances(qs);
    ours.iter()
        .zip(qs)
        .map(|(d, q)| (d - checked.reference.signed_distance(q)).abs())
        .fold(0.0, f64::max)
}

/// Runs the benchmark.
pub fn run(args: &MbmArgs) -> Result<(), BenchError> {
    let resources = data::resources()?;
    let budget = Duration::from_secs_f64(args.budget);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let mut agreement = Table::new(
        "Exact signed distance against the independent closed forms",
        &[
            "robot",
            "scenario",
            "problems",
            "configurations",
            "largest |difference| (m)",
            "median clearance of start and goal (m)",
        ],
    );
    let mut cost = Table::new(
        "Exact query cost per configuration, one core",
        &[
            "robot",
            "scenario",
            "shapes x obstacles",
            "exact (us)",
            "parry pairs only (us)",
            "with a cloud (us)",
            "cloud / plain",
            "HTTP (us)",
        ],
    );
    for robot in ROBOTS {
        for scenario in SCENARIOS {
            let mut worst = 0.0f64;
            let mut clearances = Vec::new();
            let mut count = 0;
            for number in 1..=args.problems {
                let c = checked(&resources, robot, scenario, number)?;
                let qs = configurations(&c, args.configurations, number as u64);
                worst = worst.max(largest_difference(&c, &qs));
                clearances.extend(c.scene.signed_distances(&qs[..2]));
                count += qs.len();
            }
            clearances.sort_by(f64::total_cmp);
            agreement.row(vec![
                robot.name.into(),
                scenario.into(),
                args.problems.to_string(),
                count.to_string(),
                format!("{worst:.1e}"),
                sig(clearances[clearances.len() / 2], 3),
            ]);
            let c = checked(&resources, robot, scenario, 1)?;
            cost.row(timings(&c, robot, args, &pool, budget)?);
            eprintln!("{} {scenario}: largest difference {worst:.1e}", robot.name);
        }
    }
    agreement.notes.push(format!(
        "Reference: forward kinematics by urdf-rs and nalgebra, closed forms of a sphere \
         against a box and a cylinder; configurations: each problem's start and goal and {} \
         uniform within the joint limits. {}",
        args.configurations,
        machine_line()
    ));
    cost.notes.push(format!(
        "Batch of {} uniform configurations on a one-thread pool, fastest of repetitions over \
         {} s. `parry pairs only`: parry3d's distance for every (sphere, obstacle) pair at \
         poses computed beforehand (no kinematics, no pruning). The cloud: {} points of radius \
         5 mm in a slab behind the robot. HTTP: `mode: exact` JSON batches to `clearance serve` \
         on 127.0.0.1, wall time. `clearance-bench mbm`.",
        args.batch, args.budget, args.cloud_points
    ));
    let text = format!("{}\n{}", agreement.to_markdown(), cost.to_markdown());
    println!("{text}");
    if let Some(out) = &args.out {
        write_output(out, "mbm.md", &text)?;
    }
    Ok(())
}

fn timings(
    c: &Checked,
    robot: BenchRobot,
    args: &MbmArgs,
    pool: &rayon::ThreadPool,
    budget: Duration,
) -> Result<Vec<String>, BenchError> {
    let qs = configurations(c, args.batch, 99);
    let exact = pool.install(|| {
        best_time(budget, 50, || {
            std::hint::black_box(c.scene.signed_distances(&qs));
        })
    });
    let pairs = c.reference.pair_count();
    let floor = c.reference.parry_floor(&qs, budget)?;
    let mut cloudy = c.spec.clone();
    cloudy["obstacles"]
        .as_array_mut()
        .ok_or("obstacles")?
        .push(cloud(args.cloud_points));
    let cloud_scene = EnvironmentSpec::parse(&cloudy)?.validate()?;
    let with_cloud = pool.install(|| {
        best_time(budget, 50, || {
            std::hint::black_box(cloud_scene.signed_distances(&qs));
        })
    });
    let http = if args.no_http {
        "-".to_string()
    } else {
        sig(micros_per(over_http(&c.spec, &qs, budget)?, qs.len()), 3)
    };
    let us = |d: Duration| sig(micros_per(d, qs.len()), 3);
    Ok(vec![
        robot.name.to_string(),
        c.problem.label.clone(),
        format!("{} x {}", pairs.0, pairs.1),
        us(exact),
        us(floor),
        us(with_cloud),
        sig(with_cloud.as_secs_f64() / exact.as_secs_f64(), 3),
        http,
    ])
}

/// A depth sensor's cloud: `n` points in a slab behind the robot.
fn cloud(n: usize) -> Value {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let positions: Vec<[f64; 3]> = (0..n)
        .map(|_| {
            [
                rng.random_range(-0.9..-0.8),
                rng.random_range(-0.6..0.6),
                rng.random_range(0.0..1.2),
            ]
        })
        .collect();
    json!({"points": {"positions": positions, "radius": 0.005}})
}

fn over_http(spec: &Value, qs: &[Vec<f64>], budget: Duration) -> Result<Duration, BenchError> {
    let (_server, url) = super::http::start_server()?;
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(120)))
        .build()
        .into();
    agent
        .put(format!("{url}/v1/environments/mbm"))
        .send_json(spec)?;
    let body = serde_json::to_vec(&json!({"configurations": qs, "mode": "exact"}))?;
    let query = format!("{url}/v1/environments/mbm/query");
    let mut failure = None;
    let time = best_time(budget, 50, || {
        let sent = agent
            .post(&query)
            .header("content-type", "application/json")
            .send(&body[..])
            .and_then(|mut r| r.body_mut().read_to_vec());
        if let Err(e) = sent {
            failure = Some(e);
        }
    });
    match failure {
        Some(e) => Err(e.into()),
        None => Ok(time),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The data, or `None` (with the reason printed) where it cannot be fetched outside CI.
    fn resources() -> Option<PathBuf> {
        match data::resources() {
            Ok(r) => Some(r),
            Err(e) if std::env::var("CI").is_ok_and(|v| v == "true" || v == "1") => {
                panic!("the MotionBenchMaker data is needed under CI: {e}")
            }
            Err(e) => {
                eprintln!("skipped: the MotionBenchMaker data could not be fetched: {e}");
                None
            }
        }
    }

    #[test]
    fn exact_distance_equals_the_closed_forms_on_every_scenario_for_both_robots() {
        let Some(resources) = resources() else {
            return;
        };
        for robot in ROBOTS {
            for scenario in SCENARIOS {
                let c = checked(&resources, robot, scenario, 2).expect("problem");
                let qs = configurations(&c, 150, 3);
                let worst = largest_difference(&c, &qs);
                assert!(
                    worst < 1e-6,
                    "{} {scenario}: largest difference {worst}",
                    robot.name
                );
                // the problems' starts and goals are valid: clear of the scene
                let ends = c.scene.signed_distances(&qs[..2]);
                assert!(
                    ends.iter().all(|d| *d > -1e-3),
                    "{} {scenario}: {ends:?}",
                    robot.name
                );
            }
        }
    }
}
