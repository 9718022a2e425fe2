//! The protocol on scenes that no setting or default of the field model was tuned on: random
//! convex obstacles around arms with uneven links (3, 5 and 12 links), each checked at
//! P = 0.90, 0.95 and 0.99 against the accuracy and bound targets below (mean squared error
//! overall, in collision and near it; coverage at P, near-obstacle coverage, no configuration
//! in collision called safe, the slack of the bound). These scenes are written once and
//! never used to choose anything; the tuning scenes are the paper's seeds and the unseen scenes
//! of the `field_protocol` example. Ignored by default (about a minute in release); run with
//! `cargo test --release -p clearance-core field::unseen -- --ignored --nocapture`.

use super::*;
use crate::geometry::{Obstacle, Scene};
use crate::oracle::{Oracle, SimulatedOracle};
use crate::robot::{Arm, Link};
use crate::sampling::uniform_configurations;
use crate::scenario::random_convex_polygon;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use std::time::Duration;

/// `count` random convex obstacles at 25-90% of the reach of an arm of `lengths` and `widths`.
fn scene(lengths: &[f64], widths: &[f64], limit: f64, count: usize, seed: u64) -> Scene {
    let links = lengths
        .iter()
        .zip(widths)
        .map(|(&length, &width)| Link { length, width })
        .collect();
    let arm = Arm::new(links, Some(vec![(-limit, limit); lengths.len()])).unwrap();
    let reach = arm.reach();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let obstacles = (0..count)
        .map(|i| {
            let r = rng.random_range(0.25..0.9) * reach;
            let t = rng.random_range(0.0..std::f64::consts::TAU);
            let size = rng.random_range(0.04..0.12) * reach;
            let poly = random_convex_polygon(&mut rng, [r * t.cos(), r * t.sin()], size);
            Obstacle::new(i, poly).unwrap()
        })
        .collect();
    Scene::new(arm, obstacles)
}

fn scenes() -> Vec<(&'static str, Scene)> {
    let twelve_l: Vec<f64> = (0..12).map(|i| 0.3 + 0.07 * ((i * 5) % 9) as f64).collect();
    let twelve_w: Vec<f64> = (0..12)
        .map(|i| 0.08 + 0.015 * ((i * 3) % 7) as f64)
        .collect();
    vec![
        (
            "3 links, 4 obstacles",
            scene(&[0.9, 1.4, 0.6], &[0.2, 0.12, 0.3], 2.6, 4, 9001),
        ),
        (
            "5 links, 6 obstacles",
            scene(
                &[1.1, 0.5, 0.9, 0.7, 0.4],
                &[0.25, 0.1, 0.18, 0.14, 0.08],
                2.4,
                6,
                9002,
            ),
        ),
        (
            "12 links, 5 obstacles",
            scene(&twelve_l, &twelve_w, 1.8, 5, 9003),
        ),
    ]
}

#[test]
#[ignore = "the protocol on three unseen scenes (N = 500, cross-validated, about a minute); on these scenes the field misses some of its targets today"]
fn protocol_on_unseen_scenes() {
    let mut failures = Vec::new();
    for (k, (name, scene)) in scenes().into_iter().enumerate() {
        let seed = 500 + k as u64;
        let scene = Arc::new(scene);
        let arm = Arc::new(scene.arm().clone());
        let train_q = uniform_configurations(&arm, 500, seed * 10 + 1);
        let test_q = uniform_configurations(&arm, 2000, seed * 10 + 2);
        let oracle = SimulatedOracle::new(scene.clone(), 0.05, seed, Duration::ZERO).unwrap();
        let train_y = oracle.read(&train_q, 1).unwrap();
        let truth = oracle.exact(&test_q).unwrap();
        let model = FieldModel::fit(arm, &FieldSettings::default(), train_q, train_y).unwrap();
        let mean = model.predict_mean(&test_q);
        let mse = |keep: &dyn Fn(f64) -> bool| {
            let sel: Vec<f64> = mean
                .iter()
                .zip(&truth)
                .filter(|(_, t)| keep(**t))
                .map(|(m, t)| (m - t) * (m - t))
                .collect();
            sel.iter().sum::<f64>() / sel.len().max(1) as f64
        };
        let (all, col, near) = (
            mse(&|_| true),
            mse(&|t| t < 0.0),
            mse(&|t| t > 0.0 && t < 0.5),
        );
        let mut line = format!("{name}: mse {all:.4} d<0 {col:.4} 0<d<.5 {near:.4}");
        let mut ok = all <= 0.002 && col <= 0.02 && near <= 0.005;
        for p in [0.90, 0.95, 0.99] {
            let lb = model.predict(&test_q, p).unwrap().lower_bound;
            let pairs = || lb.iter().zip(&truth);
            let cov = pairs().filter(|(l, t)| **t >= **l).count() as f64 / 2000.0;
            let near_n = truth.iter().filter(|t| **t > 0.0 && **t < 0.3).count();
            let near_c = pairs()
                .filter(|(l, t)| **t > 0.0 && **t < 0.3 && **t >= **l)
                .count() as f64
                / near_n.max(1) as f64;
            let called_safe = pairs().filter(|(l, t)| **t < 0.0 && **l >= 0.0).count();
            let slack = pairs().map(|(l, t)| t - l).sum::<f64>() / 2000.0;
            line += &format!(
                " | P {p}: cov {cov:.3} near {near_c:.3} unsafe {called_safe} slack {slack:.3}"
            );
            ok &= cov >= p && near_c >= p - 0.03 && called_safe == 0;
            if p == 0.95 {
                ok &= slack <= 0.15;
            }
        }
        println!("{line}");
        if !ok {
            failures.push(line);
        }
    }
    assert!(failures.is_empty(), "targets missed: {failures:#?}");
}
