//! The planner on scenes it was never tuned on: paper-like 7-DOF scenes made here (one convex
//! obstacle 2 to 5 from the base, start and goal with joint 0 at the obstacle's bearing
//! -1.2 and +1.2 rad, the other joints straight or bent a little), planned and certified with
//! the default options on the exact geometry, and in-process on both trained model kinds (GP
//! and field) with a sensor behind the certificate. Every certified path is checked densely
//! against the truth.

use super::certify::{ExactCertifier, ModelCertifier};
use super::model::{ExactModel, LearnedModel};
use super::{dense_min_distance, plan, PlanOptions, PlannedPath};
use crate::field::{FieldModel, FieldSettings};
use crate::geometry::{Obstacle, Scene};
use crate::gp::{FitOptions, GpModel};
use crate::kernel::KernelKind;
use crate::model::Model;
use crate::oracle::{Oracle, SimulatedOracle};
use crate::sampling::uniform_configurations;
use crate::scenario::paper_arm;
use std::sync::Arc;
use std::time::Duration;

/// One unseen problem: the scene, and start and goal on either side of the obstacle.
struct Problem {
    scene: Arc<Scene>,
    start: Vec<f64>,
    goal: Vec<f64>,
}

/// A regular polygon of `k` vertices and circumradius `r` around `centre`, turned by `phase`.
fn polygon(centre: [f64; 2], r: f64, k: usize, phase: f64) -> Vec<[f64; 2]> {
    (0..k)
        .map(|i| {
            let t = phase + std::f64::consts::TAU * i as f64 / k as f64;
            [centre[0] + r * t.cos(), centre[1] + r * t.sin()]
        })
        .collect()
}

/// Start and goal: joint 0 at the bearing of `centre` minus and plus 1.2 rad, the other joints
/// `bend` (one value per side).
fn problem(obstacle: Vec<[f64; 2]>, bend: [[f64; 6]; 2]) -> Problem {
    let c = obstacle
        .iter()
        .fold([0.0, 0.0], |a, v| [a[0] + v[0], a[1] + v[1]]);
    let bearing = c[1].atan2(c[0]);
    let scene = Arc::new(Scene::new(
        paper_arm(7),
        vec![Obstacle::new(0, obstacle).unwrap()],
    ));
    let end = |sign: f64, bend: &[f64; 6]| {
        let mut q = vec![bearing + sign * 1.2];
        q.extend_from_slice(bend);
        q
    };
    Problem {
        start: end(-1.0, &bend[0]),
        goal: end(1.0, &bend[1]),
        scene,
    }
}

/// Four scenes of this test's own (none is a `paper_scene`).
fn problems() -> Vec<Problem> {
    let straight = [0.0; 6];
    vec![
        // a triangle 2.5 ahead, a little above the x axis
        problem(
            vec![[2.2, 0.0], [3.0, 0.2], [2.5, 0.8]],
            [straight, straight],
        ),
        // a tall rectangle 4 out, below the axis, ends bent
        problem(
            vec![[3.7, -1.2], [4.3, -1.2], [4.3, 0.4], [3.7, 0.4]],
            [
                [0.2, -0.1, 0.1, 0.0, -0.2, 0.1],
                [-0.2, 0.1, 0.0, 0.1, 0.2, -0.1],
            ],
        ),
        // a pentagon straight up, 3 away
        problem(polygon([0.2, 3.0], 0.7, 5, 0.3), [straight, straight]),
        // a heptagon below and behind the base, 4.5 away (bearing -1.9: both ends within the
        // joint limits)
        problem(
            polygon([-1.5, -4.2], 0.6, 7, 0.0),
            [[0.1; 6], [-0.1, -0.1, 0.0, 0.0, 0.1, 0.1]],
        ),
    ]
}

fn check_truth(p: &Problem, out: &PlannedPath, d_min: f64, what: &str) {
    assert_eq!(out.path[0], p.start, "{what}");
    assert_eq!(*out.path.last().unwrap(), p.goal, "{what}");
    let truth = dense_min_distance(&p.scene, &out.path, 0.005).0;
    if out.certified {
        assert!(
            truth >= d_min,
            "{what}: certified, yet the true minimum is {truth}"
        );
        assert!(
            out.min_lower_bound >= d_min,
            "{what}: {}",
            out.min_lower_bound
        );
    }
}

#[test]
fn the_scenes_are_what_they_claim() {
    for (i, p) in problems().iter().enumerate() {
        let straight = vec![p.start.clone(), p.goal.clone()];
        assert!(
            dense_min_distance(&p.scene, &straight, 0.01).0 < 0.2,
            "scene {i}: the straight line is not blocked"
        );
        for q in [&p.start, &p.goal] {
            assert!(
                p.scene.signed_distance(q) > 1.0,
                "scene {i}: an end is close"
            );
        }
    }
}

#[test]
fn plans_and_certifies_unseen_scenes_on_the_exact_geometry_at_the_first_try() {
    let options = PlanOptions::default();
    for (i, p) in problems().iter().enumerate() {
        let model = ExactModel::new(p.scene.clone());
        let certifier = ExactCertifier::new(p.scene.clone());
        let out = plan(
            &model,
            &certifier,
            p.scene.arm(),
            &p.start,
            &p.goal,
            &options,
        )
        .unwrap_or_else(|e| panic!("scene {i}: {e}"));
        assert!(out.certified, "scene {i}: {}", out.certificate.reason);
        assert_eq!(out.oracle_calls, 0, "scene {i}");
        check_truth(p, &out, options.d_min, &format!("scene {i}"));
    }
}

/// 400 noisy readings, uniformly drawn.
fn training(p: &Problem, seed: u64) -> (Arc<SimulatedOracle>, Vec<Vec<f64>>, Vec<f64>) {
    let sensor =
        Arc::new(SimulatedOracle::new(p.scene.clone(), 0.05, seed, Duration::ZERO).unwrap());
    let qs = uniform_configurations(p.scene.arm(), 400, seed ^ 0x51);
    let ys = sensor.read(&qs, 1).unwrap();
    (sensor, qs, ys)
}

/// Plans on the model's lower bound and certifies with the model's bound and the sensor.
fn plan_on(p: &Problem, model: Model, sensor: Arc<SimulatedOracle>) -> PlannedPath {
    let options = PlanOptions::default();
    let model = Arc::new(model);
    let planning = LearnedModel::lower_bound(model.clone(), options.planning_confidence).unwrap();
    let certifier = ModelCertifier::new(
        model.arm().clone(),
        Some(model),
        Some((sensor as Arc<dyn Oracle>, 5)),
    )
    .unwrap();
    plan(
        &planning,
        &certifier,
        p.scene.arm(),
        &p.start,
        &p.goal,
        &options,
    )
    .unwrap()
}

#[test]
fn plans_unseen_scenes_on_both_model_kinds_and_never_certifies_a_bad_path() {
    let problems = problems();
    let mut certified = [0; 2];
    for (i, p) in problems.iter().enumerate() {
        let (sensor, qs, ys) = training(p, 40 + i as u64);
        let arm = Arc::new(p.scene.arm().clone());
        let gp = GpModel::fit_auto(
            arm.clone(),
            KernelKind::Fk,
            qs.clone(),
            ys.clone(),
            &FitOptions::default(),
        )
        .unwrap();
        let field = FieldModel::fit(arm, &FieldSettings::default(), qs, ys).unwrap();
        for (k, model) in [Model::from(gp), Model::from(field)]
            .into_iter()
            .enumerate()
        {
            let what = format!("scene {i}, {}", model.kind().as_str());
            let out = plan_on(p, model, sensor.clone());
            eprintln!(
                "{what}: certified {} ({}), {} repairs, {} oracle calls, {} check points, \
                 length {:.2}",
                out.certified,
                out.certificate.reason,
                out.repairs,
                out.oracle_calls,
                out.check_points,
                out.length
            );
            check_truth(p, &out, 0.2, &what);
            certified[k] += usize::from(out.certified);
        }
    }
    // every certified path truly meets d_min (checked above), and both kinds certify every
    // scene (the GP's scene 3 after 8 repairs). Scene 0's start and goal are straight arms, whose far links no training
    // configuration reached: the field's bound there is its cautious continuation beyond the
    // data (`field::support`), below the planning clearance, so the seed's margin is lowered
    // for the ends; the seed must then keep the field's mean clear of collision
    // (`RrtOptions::estimate_margin`), else it crosses the obstacle and 8 repairs do not
    // undo it (what happened before)
    assert_eq!(certified, [4, 4], "certified per kind (GP, field)");
}
