//! The core library's usage contract, in-process and with nothing else: fit a GP(FK) to noisy
//! sensor readings, ask it for distances with a calibrated lower bound, and plan a certified
//! path over it.
//!
//! `cargo run --release -p clearance-core --example in_process`; `cargo test` runs it too.

use clearance_core::gp::{FitOptions, GpModel};
use clearance_core::kernel::KernelKind;
use clearance_core::model::Model;
use clearance_core::oracle::{Oracle, SimulatedOracle};
use clearance_core::planning::certify::ModelCertifier;
use clearance_core::planning::distance::LearnedModel;
use clearance_core::planning::pipeline::{plan, PlanOptions, PlannedPath};
use clearance_core::sampling::uniform_configurations;
use clearance_core::scenario::paper_scene;
use std::sync::Arc;
use std::time::Duration;

/// Fits, queries and plans; returns the planned path.
fn run() -> Result<PlannedPath, Box<dyn std::error::Error>> {
    // the paper's 7-link arm among random convex obstacles, and a sensor with noise 0.05
    let scene = Arc::new(paper_scene(0, 7)?);
    let arm = Arc::new(scene.arm().clone());
    let sensor: Arc<dyn Oracle> = Arc::new(SimulatedOracle::new(
        scene.clone(),
        0.05,
        1,
        Duration::ZERO,
    )?);

    // 300 noisy readings, hyperparameters by the marginal likelihood
    let train = uniform_configurations(&arm, 300, 7);
    let labels = sensor.read(&train, 1)?;
    let gp = GpModel::fit_auto(
        arm.clone(),
        KernelKind::Fk,
        train,
        labels,
        &FitOptions::default(),
    )?;
    let model = Arc::new(Model::Gp(gp));

    // a batch of queries: mean, spread and the 95% lower bound
    let queries = uniform_configurations(&arm, 5, 11);
    let estimates = model.predict(&queries, 0.95)?;
    for (q, (mean, bound)) in queries
        .iter()
        .zip(estimates.mean.iter().zip(&estimates.lower_bound))
    {
        let truth = scene.signed_distance(q);
        println!("d = {truth:+.3}: mean {mean:+.3}, 95% lower bound {bound:+.3}");
    }

    // two configurations well clear of the obstacles and far apart in joint space
    let candidates = uniform_configurations(&arm, 200, 3);
    let clear: Vec<&Vec<f64>> = candidates
        .iter()
        .filter(|q| scene.signed_distance(q) > 0.8)
        .collect();
    let (start, goal) = (clear[0], clear[clear.len() - 1]);

    // plan on the model's lower bound; the sensor checks where the bound cannot certify
    let options = PlanOptions::default();
    let planner_model = LearnedModel::lower_bound(model.clone(), options.planning_confidence)?;
    let certifier = ModelCertifier::new(arm.clone(), Some(model), Some((sensor, 5)))?;
    let planned = plan(&planner_model, &certifier, &arm, start, goal, &options)?;
    println!(
        "{} waypoints, end-effector length {:.2}, certified {} (min lower bound {:.3}, \
         {} check points, {} sensor readings)",
        planned.path.len(),
        planned.length,
        planned.certified,
        planned.min_lower_bound,
        planned.check_points,
        planned.oracle_calls,
    );
    Ok(planned)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    run().map(|_| ())
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_usage_contract_runs() {
        let planned = super::run().expect("fit, query and plan");
        assert!(planned.path.len() >= 2);
        assert!(planned.length.is_finite() && planned.length > 0.0);
    }
}
