//! K-fold cross-validation: the choice of the smoothing `lam` and the out-of-fold predictions
//! that calibrate the lower bound.
//!
//! Folds are assigned by a seeded shuffle (ChaCha8), so the assignment depends only on the
//! number of samples, the number of folds and the seed. The candidates are walked from the
//! smallest `lam` upwards (a data-dominated objective converges fastest, and the larger
//! candidates rarely win with hundreds of samples); at each candidate the folds are fitted in
//! parallel, the first candidate with the full tau annealing from the constant field, every
//! later one warm-started from the fold's previous solution at the final tau only. The walk
//! stops at the first candidate whose out-of-fold mean squared error is worse than the best so
//! far (the error is taken to be unimodal in `lam`); ties go to the smaller `lam`. The mean of
//! the chosen candidate's fold models starts the final fit on all samples, which then needs no
//! annealing of its own.

use super::bspline::Grid;
use super::fit::{anneal, minimise, recentre, Design, FitStats, Objective};
use crate::cancel::Cancel;
use crate::error::Result;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// The fold (`0..folds`) of each of `n` samples: a seeded permutation dealt round-robin, so
/// fold sizes differ by at most one.
pub(crate) fn assign_folds(n: usize, folds: usize, seed: u64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let mut fold = vec![0; n];
    for (position, &i) in order.iter().enumerate() {
        fold[i] = position % folds.max(1);
    }
    fold
}

/// How the fold models are fitted.
pub(crate) struct CvPlan<'a> {
    pub design: &'a Design,
    pub grid: &'a Grid,
    pub labels: &'a [f64],
    pub fold_of: &'a [usize],
    pub folds: usize,
    /// Candidate smoothings, smallest first.
    pub candidates: &'a [f64],
    pub taus: &'a [f64],
    pub max_iterations: usize,
    pub cost_tolerance: f64,
    /// Checked by every fold's optimiser and between candidates.
    pub cancel: &'a Cancel,
}

/// The outcome of cross-validation.
#[derive(Debug, Clone)]
pub(crate) struct CvOutcome {
    /// `(lam, out-of-fold mse)` of every candidate tried, in the order tried.
    pub scores: Vec<(f64, f64)>,
    /// The chosen candidate.
    pub chosen: f64,
    /// Out-of-fold prediction of every sample under the chosen candidate.
    pub out_of_fold: Vec<f64>,
    /// The mean of the fold models' coefficients under the chosen candidate (a start for the
    /// final fit).
    pub fold_mean: Vec<f64>,
    pub stats: FitStats,
}

/// One fold's state along the candidate path.
struct Fold {
    train: Vec<usize>,
    held: Vec<usize>,
    c: Vec<f64>,
}

impl CvPlan<'_> {
    /// Fits the folds along the candidate path and scores the candidates;
    /// [`crate::CoreError::Cancelled`] once the plan's flag is raised.
    pub fn run(&self) -> Result<CvOutcome> {
        let n = self.labels.len();
        let tau = *self.taus.last().expect("at least one tau");
        let mut folds: Vec<Fold> = (0..self.folds)
            .map(|k| {
                let train: Vec<usize> = (0..n).filter(|&i| self.fold_of[i] != k).collect();
                let held: Vec<usize> = (0..n).filter(|&i| self.fold_of[i] == k).collect();
                let mean =
                    train.iter().map(|&i| self.labels[i]).sum::<f64>() / train.len().max(1) as f64;
                Fold {
                    train,
                    held,
                    c: vec![mean; self.grid.len()],
                }
            })
            .collect();
        let mut stats = FitStats::default();
        let mut scores = Vec::new();
        let mut best: Option<(f64, f64, Vec<f64>, Vec<f64>)> = None; // (mse, lam, oof, mean c)
        for (j, &lam) in self.candidates.iter().enumerate() {
            self.cancel.check()?;
            let results: Vec<(Vec<f64>, FitStats)> = folds
                .par_iter_mut()
                .map(|fold| {
                    let mut objective = Objective {
                        design: self.design,
                        grid: self.grid,
                        labels: self.labels,
                        samples: &fold.train,
                        lam,
                        tau,
                        cancel: self.cancel,
                    };
                    let c = std::mem::take(&mut fold.c);
                    let (c, s) = if j == 0 {
                        anneal(
                            &mut objective,
                            c,
                            self.taus,
                            self.max_iterations,
                            self.cost_tolerance,
                        )
                    } else {
                        let mut c = c;
                        recentre(&objective, &mut c);
                        minimise(&objective, c, self.max_iterations, self.cost_tolerance)
                    };
                    fold.c = c;
                    let predicted = self
                        .design
                        .predict_many(self.grid, &fold.c, tau, &fold.held);
                    (predicted, s)
                })
                .collect();
            // a cancelled fold stopped early: its scores mean nothing
            self.cancel.check()?;
            let mut oof = vec![0.0; n];
            for (fold, (predicted, s)) in folds.iter().zip(results) {
                stats += s;
                for (&i, v) in fold.held.iter().zip(predicted) {
                    oof[i] = v;
                }
            }
            let mse = oof
                .iter()
                .zip(self.labels)
                .map(|(a, y)| (a - y) * (a - y))
                .sum::<f64>()
                / n.max(1) as f64;
            scores.push((lam, mse));
            match &best {
                Some((b, ..)) if mse >= *b => break,
                _ => best = Some((mse, lam, oof, mean_coefficients(&folds))),
            }
        }
        let (_, chosen, out_of_fold, fold_mean) = best.expect("at least one candidate");
        Ok(CvOutcome {
            scores,
            chosen,
            out_of_fold,
            fold_mean,
            stats,
        })
    }
}

/// The element-wise mean of the folds' coefficients, summed in fold order.
fn mean_coefficients(folds: &[Fold]) -> Vec<f64> {
    let mut mean = vec![0.0; folds.first().map_or(0, |f| f.c.len())];
    for fold in folds {
        for (m, c) in mean.iter_mut().zip(&fold.c) {
            *m += c;
        }
    }
    let inv = 1.0 / folds.len().max(1) as f64;
    mean.iter_mut().for_each(|m| *m *= inv);
    mean
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folds_are_balanced_seeded_and_reproducible() {
        let a = assign_folds(103, 5, 7);
        assert_eq!(a, assign_folds(103, 5, 7));
        assert_ne!(a, assign_folds(103, 5, 8));
        let mut sizes = [0; 5];
        for &f in &a {
            sizes[f] += 1;
        }
        assert_eq!(sizes.iter().max().unwrap() - sizes.iter().min().unwrap(), 1);
        assert_eq!(sizes.iter().sum::<usize>(), 103);
        // a prefix of the samples is not one fold
        assert!(a[..20].iter().any(|&f| f != a[0]));
        assert!(assign_folds(0, 5, 1).is_empty());
    }
}
