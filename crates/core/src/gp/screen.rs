//! Whether lower bounds clear a threshold, with the spread computed only where it matters.
//!
//! A collision check asks one bit per configuration: is `mean - z std` at least a threshold?
//! The mean costs a kernel row (about a sixth of a prediction); the spread adds the triangular
//! solve (the rest). The calibrated spread `c(mean) sqrt(var + noise^2)` has its latent
//! variance `var` in `[0, prior]`, so the mean alone bounds the lower bound from both sides:
//! every configuration whose bound is decided either way by those two extremes skips the solve.
//! The answers are the same as comparing [`GpModel::predict`]'s bound with the threshold: the
//! extremes are computed with the same floating-point operations, and each of them is
//! monotone in `var`.

use super::{chunk_size, GpModel};
use crate::linalg::dot;
use rayon::prelude::*;

/// What a configuration must clear: the calibrated lower bound `mean - z std` at least
/// `bound`, and the mean itself at least `mean` (`f64::NEG_INFINITY`: no condition on it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clearance {
    /// The bound's `z` (`Phi^-1` of its one-sided confidence).
    pub z: f64,
    /// The least lower bound.
    pub bound: f64,
    /// The least mean.
    pub mean: f64,
}

impl GpModel {
    /// Whether every configuration clears `clearance` (parallel over chunks): the answer of
    /// comparing [`GpModel::predict`]'s `mean - z std` and mean with the thresholds, with the
    /// triangular solve only for the configurations whose mean leaves it open (see the module
    /// docs). Configurations are not checked (see [`GpModel::check_configurations`]).
    pub fn clears(&self, configurations: &[Vec<f64>], clearance: Clearance) -> Vec<bool> {
        let mut out = vec![false; configurations.len()];
        let chunk = chunk_size(configurations.len());
        out.par_chunks_mut(chunk)
            .zip(configurations.par_chunks(chunk))
            .for_each(|(o, qs)| self.clears_chunk(qs, clearance, o));
        out
    }

    fn clears_chunk(&self, qs: &[Vec<f64>], clearance: Clearance, out: &mut [bool]) {
        let n = self.len();
        let dim = self.features.dim();
        let prior = self.kernel.diagonal(dim);
        let noise = self.hyper.noise_std * self.hyper.noise_std;
        let z = clearance.z;
        let bound_at = |mean: f64, var: f64| {
            let std = self.calibration.scale(mean).0 * (var + noise).sqrt();
            mean - z * std
        };
        let mut f = vec![0.0; dim];
        // the rows the spread must decide, packed, and which configuration each one is
        let mut rows: Vec<f64> = Vec::new();
        let mut open: Vec<(usize, f64)> = Vec::new();
        let mut row = vec![0.0; n];
        for (i, q) in qs.iter().enumerate() {
            self.kernel.kind.features_into(&self.arm, q, &mut f);
            self.kernel.row(&self.features, &f, &mut row);
            let mean = self.hyper.mean + dot(&row, &self.alpha);
            let (a, b) = (bound_at(mean, 0.0), bound_at(mean, prior));
            let (lowest, highest) = if a <= b { (a, b) } else { (b, a) };
            let may_clear = mean >= clearance.mean && highest >= clearance.bound;
            out[i] = if !may_clear {
                false
            } else if lowest >= clearance.bound {
                true
            } else {
                rows.extend_from_slice(&row);
                open.push((i, mean));
                continue;
            };
        }
        if open.is_empty() {
            return;
        }
        self.factor.solve_rows(&mut rows, open.len());
        for (r, &(i, mean)) in open.iter().enumerate() {
            let v = &rows[r * n..(r + 1) * n];
            let var = (prior - dot(v, v)).max(0.0);
            out[i] = bound_at(mean, var) >= clearance.bound;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::Hyperparameters;
    use crate::kernel::KernelKind;
    use crate::sampling::uniform_configurations;
    use crate::scenario::paper_scene;
    use std::sync::Arc;

    #[test]
    fn the_screened_answer_is_the_predicted_bound_compared() {
        let scene = paper_scene(3, 7).unwrap();
        let arm = Arc::new(scene.arm().clone());
        let train = uniform_configurations(&arm, 300, 1);
        let labels = train.iter().map(|q| scene.signed_distance(q)).collect();
        let hyper = Hyperparameters {
            gamma: 0.1,
            amplitude: 1.0,
            noise_std: 0.2,
            mean: 1.5,
        };
        // fitted with its leave-one-out calibration, so the spread's scale depends on the mean
        let gp = GpModel::fit(arm.clone(), KernelKind::Fk, hyper, train, labels).unwrap();
        let queries = uniform_configurations(&arm, 700, 2);
        let p = gp.predict(&queries);
        let quantile = |mut v: Vec<f64>, at: f64| {
            v.sort_by(f64::total_cmp);
            v[(at * (v.len() - 1) as f64) as usize]
        };
        let median_mean = quantile(p.mean.clone(), 0.5);
        for z in [-1.0, 0.0, 2.33, 4.5] {
            let lower: Vec<f64> = p.mean.iter().zip(&p.std).map(|(m, s)| m - z * s).collect();
            // thresholds at the bounds' own quantiles (one of them exactly met), with and
            // without a condition on the mean
            for (at, mean) in [(0.2, f64::NEG_INFINITY), (0.5, median_mean), (0.8, 0.0)] {
                let bound = quantile(lower.clone(), at);
                let screened = gp.clears(&queries, Clearance { z, bound, mean });
                let expected: Vec<bool> = (0..queries.len())
                    .map(|i| lower[i] >= bound && p.mean[i] >= mean)
                    .collect();
                assert_eq!(screened, expected, "z {z}, bound {bound}, mean {mean}");
                let free = expected.iter().filter(|&&f| f).count();
                assert!(
                    free > 0 && free < queries.len(),
                    "z {z}, bound {bound}: {free}"
                );
            }
        }
    }
}
