//! The narrow passage (the paper's Fig. 5): the arm reaches straight out between two
//! obstacles 1.2 apart. The hybrid (P = 95%, N_d = 5, threshold d_min) plans with the GP(FK)
//! where its lower bound clears `d_min` and with averaged sensor readings elsewhere; the figure
//! shows the arm along the optimised path coloured by who answered. The same hybrid over the
//! workspace field model (trained on the same readings) is the field's row: how much of the
//! passage it answers itself instead of the sensor.

use super::problems::PlanningArgs;
use crate::BenchError;
use clearance_core::field::{FieldModel, FieldSettings};
use clearance_core::geometry::{Obstacle, Scene};
use clearance_core::gp::{FitOptions, GpModel};
use clearance_core::hybrid::{HybridPolicy, Source};
use clearance_core::kernel::KernelKind;
use clearance_core::model::Model;
use clearance_core::oracle::{Oracle, SimulatedOracle};
use clearance_core::planning::distance::{
    DistanceModel, ExactModel, GpDistanceModel, HybridDistanceModel, LearnedModel,
};
use clearance_core::planning::rrt::resample;
use clearance_core::planning::sco::{optimize, Formulation, OptimizedPath, OptimizerOptions};
use clearance_core::planning::{
    certify, dense_min_distance, CertifyOptions, Lipschitz, ModelCertifier,
};
use clearance_core::sampling::uniform_configurations;
use clearance_core::scenario::paper_arm;
use plotters::prelude::*;
use std::sync::Arc;
use std::time::Duration;

/// Rounds of the field's learning from its sensor readings in the passage.
const LEARNING_ROUNDS: usize = 3;

/// The experiment's markdown section and JSON record.
pub struct NarrowResult {
    /// Markdown.
    pub markdown: String,
    /// JSON.
    pub json: serde_json::Value,
}

/// The two obstacles: walls above and below the x axis for x in [4.5, 6], 1.2 apart.
fn scene() -> Result<Scene, BenchError> {
    let upper = Obstacle::new(0, vec![[4.5, 0.6], [6.0, 0.6], [6.0, 1.7], [4.5, 1.7]])?;
    let lower = Obstacle::new(1, vec![[4.5, -1.7], [6.0, -1.7], [6.0, -0.6], [4.5, -0.6]])?;
    Ok(Scene::new(paper_arm(7), vec![upper, lower]))
}

/// Runs the narrow passage and draws `narrow_passage.png` into the output directory.
pub fn run(args: &PlanningArgs) -> Result<NarrowResult, BenchError> {
    let z = clearance_core::hybrid::z_for_confidence(args.planner.confidence)?;
    let flags = &args.planner;
    let scene = Arc::new(scene()?);
    let arm = scene.arm().expect("a planar scene").clone();
    // retracted: the first four links zigzag near the base, the rest lies on the slot's axis
    // left of the walls; the goal is the straight arm through the gap
    let start = vec![1.4, -2.8, 2.8, -2.8, 1.4, 0.0, 0.0];
    let goal = vec![0.0; 7];
    for (name, q) in [("start", &start), ("goal", &goal)] {
        let d = scene.signed_distance(q);
        if d < flags.d_min {
            return Err(format!("narrow passage: the {name} has clearance {d:.3}").into());
        }
    }
    let sensor: Arc<dyn Oracle> = Arc::new(SimulatedOracle::new(
        scene.clone(),
        args.noise,
        0xFACE,
        Duration::ZERO,
    )?);
    let qs = uniform_configurations(&arm, args.samples, 0x5A11);
    let ys = sensor.read(&qs, 1)?;
    let field = Arc::new(Model::from(FieldModel::fit(
        arm.clone(),
        &FieldSettings::default(),
        qs.clone(),
        ys.clone(),
    )?));
    let gp = Arc::new(GpModel::fit_auto(
        arm.clone(),
        KernelKind::Fk,
        qs,
        ys,
        &FitOptions::default(),
    )?);
    let policy = HybridPolicy {
        confidence: flags.confidence,
        threshold: flags.d_min,
        oracle_samples: 5,
    };
    let hybrid =
        HybridDistanceModel::new(Arc::new(Model::from((*gp).clone())), sensor.clone(), policy)?;
    let field_hybrid = HybridDistanceModel::new(field.clone(), sensor.clone(), policy)?;
    let exact = ExactModel::new(scene.clone());
    // the seed is the straight joint-space line: an RRT rarely finds the passage's entrance
    // (a slot 1.2 wide for a 7-link arm), and the optimiser's L1 penalty pulls a seed out of
    // collision as TrajOpt does
    let waypoints = flags.waypoints.max(
        (clearance_core::planning::inf_distance(&start, &goal) / flags.dq).ceil() as usize + 1,
    );
    let seed = resample(&[start.clone(), goal.clone()], waypoints, flags.dq)?;
    let seed_truth = dense_min_distance(&scene, &seed, 0.01).0;
    let options = OptimizerOptions {
        formulation: Formulation::Clearance,
        d_min: flags.d_min + flags.margin,
        dq: flags.dq,
        segment_points: flags.segment_points,
        ..OptimizerOptions::default()
    };
    let planned = optimize(&hybrid, &arm, &seed, &options)?;
    let (model_queries, oracle_queries) = hybrid.counts();
    let answers = hybrid.answer(&planned.path)?;
    let sensor_answered = |sources: &[Source]| -> Vec<usize> {
        sources
            .iter()
            .enumerate()
            .filter(|(_, s)| **s == Source::Oracle)
            .map(|(i, _)| i)
            .collect()
    };
    let oracle_waypoints = sensor_answered(&answers.source);
    let field_planned = optimize(&field_hybrid, &arm, &seed, &options)?;
    let (field_model_queries, field_oracle_queries) = field_hybrid.counts();
    let field_oracle_waypoints = sensor_answered(&field_hybrid.answer(&field_planned.path)?.source);
    let field_truth = dense_min_distance(&scene, &field_planned.path, 0.01).0;
    let field_only = optimize(
        &LearnedModel::lower_bound(field.clone(), flags.confidence)?,
        &arm,
        &seed,
        &options,
    )?;
    let field_only_truth = dense_min_distance(&scene, &field_only.path, 0.01).0;
    // the field learning from its own sensor readings, as the service does with
    // `learn_from_oracle`: after
    // each plan, the configurations the hybrid sent to the sensor along the path (waypoints
    // and the optimiser's segment points) join the training set with their 5-reading means
    // (never as calibration residuals: they are not drawn like the queries), and the
    // passage is planned again from the same seed
    let mut learning = vec![];
    let mut learned = field.clone();
    let mut previous = field_planned.path.clone();
    for round in 1..=LEARNING_ROUNDS {
        let dense = resample(&previous, 4 * previous.len(), flags.dq)?;
        let before = HybridDistanceModel::new(learned.clone(), sensor.clone(), policy)?;
        let answers = before.answer(&dense)?;
        let read: Vec<usize> = sensor_answered(&answers.source);
        let qs: Vec<Vec<f64>> = read.iter().map(|&i| dense[i].clone()).collect();
        let ys: Vec<f64> = read.iter().map(|&i| answers.distance[i]).collect();
        let n = qs.len();
        if n > 0 {
            let weights = clearance_core::sampling::SampleWeights {
                readings: vec![5; n],
                calibrate: vec![false; n],
            };
            learned = Arc::new(learned.append_weighted(
                qs,
                ys,
                &weights,
                None,
                &clearance_core::cancel::Cancel::new(),
            )?);
        }
        let hybrid = HybridDistanceModel::new(learned.clone(), sensor.clone(), policy)?;
        let planned = optimize(&hybrid, &arm, &seed, &options)?;
        let (m, o) = hybrid.counts();
        let waypoints = sensor_answered(&hybrid.answer(&planned.path)?.source).len();
        let truth = dense_min_distance(&scene, &planned.path, 0.01).0;
        learning.push(serde_json::json!({
            "round": round,
            "learned_readings": n,
            "samples": learned.len(),
            "sensor_waypoints": waypoints,
            "waypoints": planned.path.len(),
            "sensor_share_queries": o as f64 / (m + o).max(1) as f64,
            "true_min_distance": truth,
            "length": planned.length,
        }));
        previous = planned.path;
    }
    let (truth, at) = dense_min_distance(&scene, &planned.path, 0.01);
    let truth_at_waypoints = exact.distances(&planned.path)?;
    let switch = oracle_waypoints.first().copied();
    // the same problem with the exact geometry and with the GP(FK) lower bound alone
    let with_exact = optimize(&exact, &arm, &seed, &options)?;
    let gp_only = optimize(
        &GpDistanceModel::lower_bound(gp.clone(), z)?,
        &arm,
        &seed,
        &options,
    )?;
    let gp_truth = dense_min_distance(&scene, &gp_only.path, 0.01).0;
    // certify every row's path with the GP (FK) bound and the sensor, as the planner would
    let certifier = ModelCertifier::new(
        arm.clone(),
        Some(Arc::new(Model::from((*gp).clone()))),
        Some((sensor.clone(), 5)),
    )?;
    let certify_options = CertifyOptions {
        d_min: flags.d_min,
        point_confidence: flags.options(Formulation::Clearance).point_confidence()?,
        max_check_points: flags.check_points,
        ..CertifyOptions::default()
    };
    let field_certifier =
        ModelCertifier::new(arm.clone(), Some(field.clone()), Some((sensor.clone(), 5)))?;
    let lipschitz = Lipschitz::of_arm(&arm);
    let mut certificates = vec![];
    for (path, certifier) in [
        (&planned.path, &certifier),
        (&gp_only.path, &certifier),
        (&field_planned.path, &field_certifier),
        (&field_only.path, &field_certifier),
    ] {
        certificates.push(certify(
            certifier,
            &lipschitz,
            path,
            &certify_options,
            &mut |_| {},
        )?);
    }
    let exact_truth = dense_min_distance(&scene, &with_exact.path, 0.01).0;
    let figure = args.out.join("narrow_passage.png");
    let text = draw(&figure, &scene, &planned, &answers.source)?;
    let t = planned.path.len();
    let share = oracle_waypoints.len() as f64 / t as f64;
    let query_share = oracle_queries as f64 / (model_queries + oracle_queries).max(1) as f64;
    let switch_text = match switch {
        Some(i) => format!(
            "waypoint {i} of {t} (true distance there {:.3}, EE at ({:.2}, {:.2}))",
            truth_at_waypoints[i],
            arm.end_effector(&planned.path[i])[0],
            arm.end_effector(&planned.path[i])[1]
        ),
        None => "never (every waypoint answered by the model)".into(),
    };
    let mut md = String::new();
    md.push_str("## Narrow passage (Fig. 5): hybrid GP(FK) + sensor, P = 95%, N_d = 5\n\n");
    md.push_str(&format!(
        "Two walls 1.2 apart (x in [4.5, 6]); the 7-link arm reaches straight out through the \
         gap. Hybrid threshold = d_min = {}: the model answers where its lower bound is >= \
         d_min, else the mean of 5 sensor readings (gradient: GP mean). Every row plans with \
         d >= d_min + {} and a 0.2 rad step bound; {t} waypoints; the seed is the straight \
         joint-space line (a piston motion along the slot, true min distance \
         {seed_truth:.3}).\n\n",
        flags.d_min, flags.margin
    ));
    md.push_str(
        "| | time (s) | L | true min d | model min d | QPs | certified (the row's model's bound \
         + sensor) | min lower bound | sensor answers |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for (name, out, t, c) in [
        ("hybrid GP (FK)", &planned, truth, &certificates[0]),
        (
            "GP (FK), lower bound only",
            &gp_only,
            gp_truth,
            &certificates[1],
        ),
        (
            "hybrid field",
            &field_planned,
            field_truth,
            &certificates[2],
        ),
        (
            "field, lower bound only",
            &field_only,
            field_only_truth,
            &certificates[3],
        ),
    ] {
        md.push_str(&format!(
            "| {name} | {:.3} | {:.2} | {t:.3} | {:.3} | {} | {} | {:.3} | {} |\n",
            out.seconds,
            out.length,
            out.min_distance,
            out.iterations,
            c.certified,
            c.min_lower_bound,
            c.oracle_calls
        ));
    }
    md.push_str(&format!(
        "| GJK/EPA | {:.3} | {:.2} | {:.3} | {:.3} | {} | - | - | - |\n\n",
        with_exact.seconds,
        with_exact.length,
        exact_truth,
        with_exact.min_distance,
        with_exact.iterations
    ));
    md.push_str(&format!(
        "- switches to the oracle first at {switch_text}; oracle waypoints: {:?}\n\
         - share of final waypoints answered by the oracle: {}/{t} ({:.0}%); of all {} \
         configurations queried while optimising: {:.0}%\n\
         - true min distance along the hybrid path {truth:.3} at waypoint {at:.1}\n\
         - hybrid field: final waypoints answered by the sensor {}/{} ({:.0}%; oracle \
         waypoints {:?}); of all {} configurations queried while optimising: {:.0}%; true min \
         distance {field_truth:.3}\n\
         - figure: {}{}\n",
        oracle_waypoints,
        oracle_waypoints.len(),
        100.0 * share,
        model_queries + oracle_queries,
        100.0 * query_share,
        field_oracle_waypoints.len(),
        field_planned.path.len(),
        100.0 * field_oracle_waypoints.len() as f64 / field_planned.path.len() as f64,
        field_oracle_waypoints,
        field_model_queries + field_oracle_queries,
        100.0 * field_oracle_queries as f64
            / (field_model_queries + field_oracle_queries).max(1) as f64,
        figure.display(),
        if text {
            ""
        } else {
            " (no font found: drawn without text)"
        }
    ));
    md.push_str(
        "\nThe hybrid field learning from its own sensor readings (the readings it took along \
         the previous plan's path, 5 each, appended uncalibrated; planned again from the same \
         seed):\n\n| round | readings learned | samples | sensor waypoints | sensor share of \
         queries | true min d | L |\n|---|---|---|---|---|---|---|\n",
    );
    for r in &learning {
        md.push_str(&format!(
            "| {} | {} | {} | {}/{} ({:.0}%) | {:.0}% | {:.3} | {:.2} |\n",
            r["round"],
            r["learned_readings"],
            r["samples"],
            r["sensor_waypoints"],
            r["waypoints"],
            100.0 * r["sensor_waypoints"].as_f64().unwrap_or(0.0)
                / r["waypoints"].as_f64().unwrap_or(1.0),
            100.0 * r["sensor_share_queries"].as_f64().unwrap_or(0.0),
            r["true_min_distance"].as_f64().unwrap_or(f64::NAN),
            r["length"].as_f64().unwrap_or(f64::NAN),
        ));
    }
    let json = serde_json::json!({
        "waypoints": t,
        "seed_true_min_distance": seed_truth,
        "hybrid": planned,
        "sources": answers.source,
        "oracle_waypoints": oracle_waypoints,
        "first_oracle_waypoint": switch,
        "oracle_share_waypoints": share,
        "oracle_share_queries": query_share,
        "true_min_distance": truth,
        "true_distance_at_waypoints": truth_at_waypoints,
        "gp_lower_bound_only": {"length": gp_only.length, "true_min_distance": gp_truth},
        "certificates": certificates,
        "exact": {"length": with_exact.length, "true_min_distance": exact_truth},
        "field_hybrid": {
            "path": field_planned,
            "oracle_waypoints": field_oracle_waypoints,
            "oracle_share_waypoints":
                field_oracle_waypoints.len() as f64 / field_planned.path.len() as f64,
            "oracle_share_queries": field_oracle_queries as f64
                / (field_model_queries + field_oracle_queries).max(1) as f64,
            "true_min_distance": field_truth,
        },
        "field_lower_bound_only": {"length": field_only.length, "true_min_distance": field_only_truth},
        "field_learning": learning,
    });
    Ok(NarrowResult { markdown: md, json })
}

/// Draws obstacles, the arm at every waypoint (blue: model answered, red: oracle) and the
/// end-effector path; returns whether text could be drawn.
fn draw(
    file: &std::path::Path,
    scene: &Scene,
    planned: &OptimizedPath,
    sources: &[Source],
) -> Result<bool, BenchError> {
    let text = crate::plot::has_font();
    let err = |e: DrawingAreaErrorKind<_>| -> BenchError { format!("drawing: {e}").into() };
    let arm = scene.arm().expect("a planar scene");
    let (x0, x1, y0, y1) = (-2.5, 7.5, -2.5, 4.5);
    let root = BitMapBackend::new(file, (1000, 760)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut builder = ChartBuilder::on(&root);
    builder.margin(15);
    if text {
        builder
            .caption(
                "Narrow passage: hybrid GP(FK) + sensor (blue: model, red: oracle)",
                ("sans-serif", 22),
            )
            .x_label_area_size(35)
            .y_label_area_size(40);
    }
    let mut chart = builder
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| format!("drawing: {e}"))?;
    if text {
        chart
            .configure_mesh()
            .light_line_style(WHITE)
            .draw()
            .map_err(|e| format!("drawing: {e}"))?;
    }
    for obstacle in scene.as_planar().expect("a planar scene").obstacles() {
        let v: Vec<(f64, f64)> = obstacle.vertices().iter().map(|p| (p[0], p[1])).collect();
        chart
            .draw_series(std::iter::once(Polygon::new(
                v,
                RGBColor(120, 120, 120).filled(),
            )))
            .map_err(|e| format!("drawing: {e}"))?;
    }
    let blue = RGBColor(40, 90, 200);
    let red = RGBColor(215, 40, 40);
    let colour = |s: Source| if s == Source::Oracle { red } else { blue };
    for (q, s) in planned.path.iter().zip(sources) {
        let joints: Vec<(f64, f64)> = arm
            .joint_positions(q)
            .iter()
            .map(|p| (p[0], p[1]))
            .collect();
        chart
            .draw_series(LineSeries::new(
                joints,
                colour(*s).mix(0.35).stroke_width(2),
            ))
            .map_err(|e| format!("drawing: {e}"))?;
    }
    for q in [&planned.path[0], &planned.path[planned.path.len() - 1]] {
        let joints: Vec<(f64, f64)> = arm
            .joint_positions(q)
            .iter()
            .map(|p| (p[0], p[1]))
            .collect();
        chart
            .draw_series(LineSeries::new(joints.clone(), BLACK.stroke_width(3)))
            .map_err(|e| format!("drawing: {e}"))?;
        chart
            .draw_series(
                joints
                    .into_iter()
                    .map(|p| Circle::new(p, 3, BLACK.filled())),
            )
            .map_err(|e| format!("drawing: {e}"))?;
    }
    let tips: Vec<(f64, f64)> = planned
        .path
        .iter()
        .map(|q| {
            let p = arm.end_effector(q);
            (p[0], p[1])
        })
        .collect();
    chart
        .draw_series(LineSeries::new(tips.clone(), BLACK.stroke_width(1)))
        .map_err(|e| format!("drawing: {e}"))?;
    chart
        .draw_series(
            tips.iter()
                .zip(sources)
                .map(|(p, s)| Circle::new(*p, 4, colour(*s).filled())),
        )
        .map_err(|e| format!("drawing: {e}"))?;
    if text {
        root.draw(&Text::new(
            "start and goal: black; end-effector path: dots",
            (70, 730),
            ("sans-serif", 16),
        ))
        .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(text)
}
