//! Whether lower bounds clear a threshold, with the spread computed only where it matters.
//!
//! A collision check asks one bit per configuration: is `mean - z std` at least a threshold?
//! The mean costs a kernel row (about a sixth of a prediction); the spread adds the triangular
//! solve (the rest). The calibrated spread `c(mean) sqrt(var + noise^2)` has its latent
//! variance `var` in `[0, prior]`, so the mean alone bounds the lower bound from both sides:
//! every configuration whose bound is decided either way by those two extremes skips the solve.
//! For the others the solve goes block by block of columns
//! ([`CholeskyFactor::solve_rows_until`](super::factor::CholeskyFactor::solve_rows_until)):
//! `var = prior - |v|^2` is at most `prior` minus the squares of the entries of `v` solved so
//! far, so a configuration whose bound clears at that much variance is settled and leaves the
//! batch (on the bench's RRT searches, about 40% of the solve's products were not needed).
//! The answers are the same as comparing [`GpModel::predict`]'s bound with the threshold: the
//! extremes are computed with the same floating-point operations, each of them is monotone
//! in `var`, and the partial sums carry a margin for their rounding ([`most_variance`]).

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
        self.clears_counted(configurations, clearance).0
    }

    /// [`Self::clears`], and how many configurations were settled part way through the solve.
    fn clears_counted(
        &self,
        configurations: &[Vec<f64>],
        clearance: Clearance,
    ) -> (Vec<bool>, usize) {
        let mut out = vec![false; configurations.len()];
        let chunk = chunk_size(configurations.len());
        let settled_early = out
            .par_chunks_mut(chunk)
            .zip(configurations.par_chunks(chunk))
            .map(|(o, qs)| self.clears_chunk(qs, clearance, o))
            .sum();
        (out, settled_early)
    }

    /// One chunk of [`Self::clears_counted`].
    fn clears_chunk(&self, qs: &[Vec<f64>], clearance: Clearance, out: &mut [bool]) -> usize {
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
            self.kernel.kind.features_into(&self.robot, q, &mut f);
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
            return 0;
        }
        // a row clears as soon as its bound at the most variance its solved columns leave
        // does (the sum of their squares only grows)
        let mut solved_squares = vec![0.0; open.len()];
        let unsettled = self
            .factor
            .solve_rows_until(&mut rows, open.len(), |r, columns| {
                solved_squares[r] += dot(columns, columns);
                let (i, mean) = open[r];
                let most = most_variance(prior, solved_squares[r]);
                let clears = bound_at(mean, 0.0) >= clearance.bound
                    && bound_at(mean, most) >= clearance.bound;
                out[i] = clears;
                clears
            });
        for (at, &r) in unsettled.iter().enumerate() {
            let (i, mean) = open[r];
            let v = &rows[at * n..(at + 1) * n];
            let var = (prior - dot(v, v)).max(0.0);
            out[i] = bound_at(mean, var) >= clearance.bound;
        }
        open.len() - unsettled.len()
    }
}

/// An upper bound of the latent variance `prior - |v|^2` computed from all of `v` (as
/// [`GpModel::predict`] computes it), given the sum of squares of some of its entries.
///
/// The sum of all squares is at least that of some, and the two sums' rounding errors are
/// below `n * 2^-53` of their values for `n` terms; the margins here (`1e-10` of the partial
/// sum, `1e-12` of the prior and of the result) exceed them for any `n` below 10^5, so the
/// predicted variance never lies above this.
fn most_variance(prior: f64, partial_squares: f64) -> f64 {
    (prior - partial_squares * (1.0 - 1e-10)).max(0.0) * (1.0 + 1e-12) + 1e-12 * prior
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::Hyperparameters;
    use crate::kernel::KernelKind;
    use crate::sampling::uniform_configurations;
    use crate::scenario::paper_scene;

    #[test]
    fn the_screened_answer_is_the_predicted_bound_compared() {
        let scene = paper_scene(3, 7).unwrap();
        let arm = scene.arm().unwrap().clone();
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
        // uniform configurations (spread near the prior) and some near the training data
        // (small spread: the solve settles them part way)
        let mut queries = uniform_configurations(&arm, 500, 2);
        queries.extend(
            gp.configurations()
                .iter()
                .take(200)
                .enumerate()
                .map(|(i, q)| {
                    q.iter()
                        .enumerate()
                        .map(|(j, x)| x + 0.05 * ((i * 7 + j) as f64).sin())
                        .collect::<Vec<f64>>()
                }),
        );
        let mut settled_early = 0;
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
                let (screened, early) = gp.clears_counted(&queries, Clearance { z, bound, mean });
                settled_early += early;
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
        // the partial solve was exercised, not only the screen by the mean
        assert!(settled_early > 0);
        eprintln!("settled part way through the solve: {settled_early}");
    }
}
