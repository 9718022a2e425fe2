//! The planner on random paper-like scenes it was never tuned on, as an outside check would
//! draw them: one convex obstacle 2 to 5 from the base at a random bearing, start and goal
//! with joint 0 at the obstacle's bearing -1.2 and +1.2 rad and the other joints straight (half
//! the scenes) or bent a little, both more than 1 from collision, the straight line between
//! them blocked. Plans each with the default options on the exact geometry and, on both model
//! kinds trained on 500 noisy uniform readings, on the lower bound with the sensor behind the
//! certificate; every path is checked densely against the truth.
//!
//! ```text
//! cargo run --release -p clearance-core --example unseen_sweep [-- SCENES [FIRST_SEED]]
//! ```

use clearance_core::field::{FieldModel, FieldSettings};
use clearance_core::geometry::{Obstacle, Scene};
use clearance_core::gp::{FitOptions, GpModel};
use clearance_core::kernel::KernelKind;
use clearance_core::model::Model;
use clearance_core::oracle::{Oracle, SimulatedOracle};
use clearance_core::planning::{
    dense_min_distance, plan, ExactCertifier, ExactModel, LearnedModel, ModelCertifier,
    PlanOptions, PlannedPath, PlanningError,
};
use clearance_core::sampling::uniform_configurations;
use clearance_core::scenario::paper_arm;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A scene and its two ends.
struct Problem {
    scene: Arc<Scene>,
    start: Vec<f64>,
    goal: Vec<f64>,
}

/// Draws one problem (redrawing until the ends are clear and the straight line is blocked).
fn draw(rng: &mut ChaCha8Rng) -> Problem {
    loop {
        let k = rng.random_range(3..=7);
        let radius = rng.random_range(0.3..0.8);
        let (range, bearing) = (rng.random_range(2.0..5.0), rng.random_range(-3.0..3.0f64));
        let centre = [range * bearing.cos(), range * bearing.sin()];
        let phase = rng.random_range(0.0..1.0);
        let vertices: Vec<[f64; 2]> = (0..k)
            .map(|i| {
                let t = phase + std::f64::consts::TAU * i as f64 / k as f64;
                [centre[0] + radius * t.cos(), centre[1] + radius * t.sin()]
            })
            .collect();
        let scene = Arc::new(Scene::new(
            paper_arm(7),
            vec![Obstacle::new(0, vertices).expect("a convex polygon")],
        ));
        let straight = rng.random_range(0.0..1.0) < 0.5;
        let mut end = |sign: f64| {
            let mut q = vec![bearing + sign * 1.2];
            q.extend((0..6).map(|_| {
                if straight {
                    0.0
                } else {
                    rng.random_range(-0.25..0.25)
                }
            }));
            q
        };
        let (start, goal) = (end(-1.0), end(1.0));
        let limits = scene.arm().joint_limits();
        let inside = |q: &[f64]| q.iter().zip(limits).all(|(x, (lo, hi))| x >= lo && x <= hi);
        if !(inside(&start) && inside(&goal)) {
            continue;
        }
        if scene.signed_distance(&start) <= 1.0 || scene.signed_distance(&goal) <= 1.0 {
            continue;
        }
        let line = [start.clone(), goal.clone()];
        if dense_min_distance(&scene, &line, 0.01).0 >= 0.2 {
            continue;
        }
        return Problem { scene, start, goal };
    }
}

/// One method's tally.
#[derive(Default)]
struct Tally {
    planned: usize,
    certified: usize,
    truly_meets: usize,
    certified_violating: usize,
    oracle_calls: usize,
    seconds: Vec<f64>,
    failures: Vec<String>,
}

impl Tally {
    fn add(&mut self, k: usize, p: &Problem, out: Result<PlannedPath, PlanningError>, t: f64) {
        self.seconds.push(t);
        match out {
            Err(e) => self.failures.push(format!("scene {k}: {e}")),
            Ok(o) => {
                self.planned += 1;
                let truth = dense_min_distance(&p.scene, &o.path, 0.005).0;
                self.certified += usize::from(o.certified);
                self.truly_meets += usize::from(truth >= 0.2);
                self.certified_violating += usize::from(o.certified && truth < 0.2);
                self.oracle_calls += o.oracle_calls;
                if !o.certified {
                    self.failures.push(format!(
                        "scene {k}: uncertified ({}), true min {truth:.3}",
                        o.certificate.reason
                    ));
                }
            }
        }
    }
}

fn main() {
    let args: Vec<u64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().expect("a number"))
        .collect();
    let scenes = args.first().copied().unwrap_or(12) as usize;
    let first = args.get(1).copied().unwrap_or(0xC1EA);
    let options = PlanOptions::default();
    let names = [
        "exact geometry",
        "GP (FK), lower bound",
        "field, lower bound",
    ];
    let mut tallies: [Tally; 3] = Default::default();
    for k in 0..scenes {
        let mut rng = ChaCha8Rng::seed_from_u64(first + k as u64);
        let p = draw(&mut rng);
        let timer = Instant::now();
        let exact = plan(
            &ExactModel::new(p.scene.clone()),
            &ExactCertifier::new(p.scene.clone()),
            p.scene.arm(),
            &p.start,
            &p.goal,
            &options,
        );
        tallies[0].add(k, &p, exact, timer.elapsed().as_secs_f64());
        let sensor = Arc::new(
            SimulatedOracle::new(p.scene.clone(), 0.05, k as u64, Duration::ZERO).unwrap(),
        );
        let arm = Arc::new(p.scene.arm().clone());
        let qs = uniform_configurations(&arm, 500, first ^ (k as u64 + 1));
        let ys = sensor.read(&qs, 1).unwrap();
        let gp = GpModel::fit_auto(
            arm.clone(),
            KernelKind::Fk,
            qs.clone(),
            ys.clone(),
            &FitOptions::default(),
        )
        .expect("a GP");
        let field = FieldModel::fit(arm, &FieldSettings::default(), qs, ys).expect("a field");
        for (m, model) in [Model::from(gp), Model::from(field)]
            .into_iter()
            .enumerate()
        {
            let model = Arc::new(model);
            let planning =
                LearnedModel::lower_bound(model.clone(), options.planning_confidence).unwrap();
            let certifier = ModelCertifier::new(
                model.arm().clone(),
                Some(model),
                Some((sensor.clone() as Arc<dyn Oracle>, 5)),
            )
            .unwrap();
            let timer = Instant::now();
            let out = plan(
                &planning,
                &certifier,
                p.scene.arm(),
                &p.start,
                &p.goal,
                &options,
            );
            tallies[m + 1].add(k, &p, out, timer.elapsed().as_secs_f64());
        }
        eprintln!("scene {k} done");
    }
    println!("| method | planned | certified | truly meets d_min | certified, truly violating | oracle calls / problem | time median / max (s) |");
    println!("|---|---|---|---|---|---|---|");
    for (name, t) in names.iter().zip(&mut tallies) {
        t.seconds.sort_by(f64::total_cmp);
        println!(
            "| {name} | {}/{scenes} | {}/{scenes} | {}/{scenes} | {} | {:.0} | {:.3} / {:.3} |",
            t.planned,
            t.certified,
            t.truly_meets,
            t.certified_violating,
            t.oracle_calls as f64 / scenes as f64,
            t.seconds[t.seconds.len() / 2],
            t.seconds[t.seconds.len() - 1]
        );
    }
    for (name, t) in names.iter().zip(&tallies) {
        for f in &t.failures {
            println!("{name}: {f}");
        }
    }
}
