//! How far the workspace field's bound is from the truth where a path certificate would use
//! it. A certificate asks every bound at a confidence so close to 1 (1 - 2.8e-6 by default)
//! that the field's conformal bound, with 500 calibration residuals, has none there and leaves
//! the check points to the sensor; these tails say how far a fitted tail model could take it.
//!
//! ```text
//! cargo run --release -p clearance-core --example field_bound_tails
//! ```
//!
//! Per paper seed (0, 1, 2): N = 500 uniform configurations labelled with noise 0.05, the
//! default field, 200,000 noise-free uniform test configurations. Prints the calibration
//! residuals' upper quantiles; the mean's error `mean - d` at its upper quantiles, over all
//! test configurations and over those with `d < 0.6`; and, for the bound at P = 0.99, among
//! the test configurations it puts at `>= 0.2` (the ones a certificate of `d_min = 0.2` would
//! lean on), how many it puts above the truth and the largest `lb - d`.

use clearance_core::field::{FieldModel, FieldSettings};
use clearance_core::oracle::{Oracle, SimulatedOracle};
use clearance_core::sampling::uniform_configurations;
use clearance_core::scenario::paper_scene;
use std::sync::Arc;
use std::time::Duration;

const TEST: usize = 200_000;

/// Upper quantiles of `values` (sorted in place) as text.
fn tail(values: &mut [f64], levels: &[f64]) -> String {
    values.sort_by(f64::total_cmp);
    let m = values.len();
    let mut out: Vec<String> = levels
        .iter()
        .map(|p| format!("q{p} {:+.4}", values[((m as f64) * p) as usize]))
        .collect();
    out.push(format!("max {:+.4}", values[m - 1]));
    format!("n {m}: {}", out.join(", "))
}

fn main() {
    for seed in 0..3u64 {
        let scene = Arc::new(paper_scene(seed, 7).expect("a paper scene"));
        let arm = Arc::new(scene.arm().clone());
        let train_q = uniform_configurations(&arm, 500, seed * 1000 + 1);
        let test_q = uniform_configurations(&arm, TEST, seed * 1000 + 2);
        let oracle = SimulatedOracle::new(scene.clone(), 0.05, seed * 1000 + 3, Duration::ZERO)
            .expect("valid noise");
        let train_y = oracle.read(&train_q, 1).expect("labels");
        let truth = oracle.exact(&test_q).expect("truth");
        let model =
            FieldModel::fit(arm, &FieldSettings::default(), train_q, train_y).expect("a field");
        println!("paper seed {seed}");
        let mut residuals: Vec<f64> = model.calibration().iter().map(|c| c.residual).collect();
        println!(
            "  calibration residuals mean - y: {}",
            tail(&mut residuals, &[0.9, 0.99])
        );
        let mean = model.predict_mean(&test_q);
        let levels = [0.99, 0.999, 0.9999];
        let mut error: Vec<f64> = mean.iter().zip(&truth).map(|(m, d)| m - d).collect();
        println!("  mean - d, all: {}", tail(&mut error, &levels));
        let mut near: Vec<f64> = mean
            .iter()
            .zip(&truth)
            .filter(|(_, d)| **d < 0.6)
            .map(|(m, d)| m - d)
            .collect();
        println!("  mean - d, d < 0.6: {}", tail(&mut near, &levels));
        let lb = model.predict(&test_q, 0.99).expect("a bound").lower_bound;
        for (name, lo, hi) in [
            ("lb >= 0.2", 0.2, f64::INFINITY),
            ("0.2 <= lb < 0.5", 0.2, 0.5),
        ] {
            let mut over: Vec<f64> = lb
                .iter()
                .zip(&truth)
                .filter(|(l, _)| **l >= lo && **l < hi)
                .map(|(l, d)| l - d)
                .collect();
            let above = over.iter().filter(|x| **x > 0.0).count();
            println!(
                "  bound at 0.99, {name}: {above} above the truth; lb - d {}",
                tail(&mut over, &[0.99, 0.9999])
            );
        }
    }
}
