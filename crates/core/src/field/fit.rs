//! Fitting the coefficients: the objective `mean_i (d_hat(q_i) - y_i)^2 + lam c' P c`, its
//! gradient `Phi' ((2/n) W r) + 2 lam P c`, and L-BFGS (argmin) with tau annealing.
//!
//! The training configurations do not change during a fit, so every training point's stencil
//! (its 16 coefficient indices and weights) is computed once ([`Design`]) and the objective is
//! one pass over them: gather `g = Phi c`, softmin per configuration, scatter the residual back.
//! The pass runs in parallel over chunks whose size depends only on the number of samples; the
//! chunks' partial sums are added in chunk order, so the result is bit-identical whatever the
//! number of threads.

use super::bspline::{Grid, Stencil};
use super::penalty::thin_plate;
use super::points::BoundaryPoints;
use super::softmin::{softmin, softmin_weights};
use crate::cancel::Cancel;
use crate::robot::Arm;
use argmin::core::{CostFunction, Error as ArgminError, Executor, Gradient, State};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use rayon::prelude::*;
use std::cell::{Cell, RefCell};

/// At most this many chunks per objective pass (and at least `MIN_CHUNK` samples a chunk).
const MAX_CHUNKS: usize = 64;
const MIN_CHUNK: usize = 64;
/// L-BFGS memory.
const HISTORY: usize = 10;

/// Samples per chunk for `n` samples: a function of `n` alone (never of the thread count).
fn chunk_len(n: usize) -> usize {
    n.div_ceil(MAX_CHUNKS).max(MIN_CHUNK)
}

/// The stencils of every training point, `points` per configuration.
#[derive(Debug, Clone)]
pub(crate) struct Design {
    stencils: Vec<Stencil>,
    points: usize,
}

impl Design {
    /// Places the boundary points of every configuration and locates them on the grid.
    pub fn new(arm: &Arm, points: &BoundaryPoints, grid: &Grid, qs: &[Vec<f64>]) -> Self {
        let m = points.len();
        let mut stencils = vec![
            Stencil {
                base: 0,
                wx: [0.0; 4],
                wy: [0.0; 4],
            };
            qs.len() * m
        ];
        stencils
            .par_chunks_mut(m.max(1))
            .zip(qs.par_iter())
            .for_each(|(out, q)| {
                let mut k = 0;
                points.for_each(arm, q, |_, p| {
                    out[k] = grid.stencil(p);
                    k += 1;
                });
            });
        Self {
            stencils,
            points: m,
        }
    }

    /// The stencils of sample `i`.
    #[inline]
    fn sample(&self, i: usize) -> &[Stencil] {
        &self.stencils[i * self.points..(i + 1) * self.points]
    }

    /// The model's prediction for training sample `i` under coefficients `c`.
    pub fn predict(&self, grid: &Grid, c: &[f64], tau: f64, i: usize, g: &mut [f64]) -> f64 {
        for (gs, s) in g.iter_mut().zip(self.sample(i)) {
            *gs = grid.apply(c, s);
        }
        softmin(g, tau)
    }

    /// Predictions for the samples `ids` (parallel, order kept).
    pub fn predict_many(&self, grid: &Grid, c: &[f64], tau: f64, ids: &[usize]) -> Vec<f64> {
        ids.par_chunks(chunk_len(ids.len()))
            .flat_map_iter(|chunk| {
                let mut g = vec![0.0; self.points];
                chunk
                    .iter()
                    .map(|&i| self.predict(grid, c, tau, i, &mut g))
                    .collect::<Vec<_>>()
            })
            .collect()
    }
}

/// The objective over a subset of the samples at fixed `lam` and `tau`.
pub(crate) struct Objective<'a> {
    pub design: &'a Design,
    pub grid: &'a Grid,
    pub labels: &'a [f64],
    /// Which samples enter (indices into `labels` and the design).
    pub samples: &'a [usize],
    pub lam: f64,
    pub tau: f64,
    /// Checked before every evaluation: once raised, L-BFGS stops at once (and the caller
    /// returns [`crate::CoreError::Cancelled`]).
    pub cancel: &'a Cancel,
}

impl Objective<'_> {
    /// The objective's value and gradient at `c`.
    pub fn evaluate(&self, c: &[f64]) -> (f64, Vec<f64>) {
        let len = self.grid.len();
        let n = self.samples.len();
        let m = self.design.points;
        let scale = if n > 0 { 2.0 / n as f64 } else { 0.0 };
        let parts: Vec<(f64, Vec<f64>)> = self
            .samples
            .par_chunks(chunk_len(n))
            .map(|chunk| {
                let mut grad = vec![0.0; len];
                let mut g = vec![0.0; m];
                let mut w = vec![0.0; m];
                let mut loss = 0.0;
                for &i in chunk {
                    let stencils = self.design.sample(i);
                    for (gs, s) in g.iter_mut().zip(stencils) {
                        *gs = self.grid.apply(c, s);
                    }
                    let r = softmin_weights(&g, self.tau, &mut w) - self.labels[i];
                    loss += r * r;
                    let f = scale * r;
                    for (s, &ws) in stencils.iter().zip(&w) {
                        if ws != 0.0 {
                            self.grid.scatter(&mut grad, s, f * ws);
                        }
                    }
                }
                (loss, grad)
            })
            .collect();
        let mut grad = vec![0.0; len];
        let mut loss = 0.0;
        for (l, g) in parts {
            loss += l;
            for (a, b) in grad.iter_mut().zip(&g) {
                *a += b;
            }
        }
        let data = if n > 0 { loss / n as f64 } else { 0.0 };
        let penalty = thin_plate(
            c,
            self.grid.size,
            self.grid.spacing,
            Some((&mut grad, self.lam)),
        );
        (data + self.lam * penalty, grad)
    }
}

/// Counts of the optimiser's work, for reports and tuning.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FitStats {
    /// L-BFGS iterations over all stages.
    pub iterations: u64,
    /// Objective evaluations (value and gradient together) over all stages.
    pub evaluations: u64,
}

impl std::ops::AddAssign for FitStats {
    fn add_assign(&mut self, o: Self) {
        self.iterations += o.iterations;
        self.evaluations += o.evaluations;
    }
}

/// A point, the objective's value and its gradient there.
type Evaluated = (Vec<f64>, f64, Vec<f64>);

/// argmin's view of the objective. argmin asks for the cost and the gradient at the same point
/// separately (and the gradient twice); one evaluation gives both, so the last one is kept.
struct Problem<'a, 'b> {
    objective: &'a Objective<'b>,
    last: RefCell<Option<Evaluated>>,
    evaluations: Cell<u64>,
}

impl Problem<'_, '_> {
    fn at(&self, c: &[f64]) -> Result<(f64, Vec<f64>), ArgminError> {
        if let Some((p, f, g)) = self.last.borrow().as_ref() {
            if p.as_slice() == c {
                return Ok((*f, g.clone()));
            }
        }
        if self.objective.cancel.is_cancelled() {
            return Err(ArgminError::msg("cancelled"));
        }
        self.evaluations.set(self.evaluations.get() + 1);
        let (f, g) = self.objective.evaluate(c);
        if !f.is_finite() {
            return Err(ArgminError::msg("the objective is not finite"));
        }
        *self.last.borrow_mut() = Some((c.to_vec(), f, g.clone()));
        Ok((f, g))
    }
}

impl CostFunction for Problem<'_, '_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, c: &Vec<f64>) -> Result<f64, ArgminError> {
        Ok(self.at(c)?.0)
    }
}

impl Gradient for Problem<'_, '_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, c: &Vec<f64>) -> Result<Vec<f64>, ArgminError> {
        Ok(self.at(c)?.1)
    }
}

/// Minimises `objective` by L-BFGS from `start` for at most `max_iterations` iterations;
/// stops early when an iteration lowers the objective by less than `relative_tolerance` times
/// its value at `start`.
///
/// Returns the best coefficients seen (the start itself if nothing improved on it, e.g. when
/// argmin fails on a line search, or when the objective's cancel flag was raised: callers
/// check it after).
pub(crate) fn minimise(
    objective: &Objective<'_>,
    start: Vec<f64>,
    max_iterations: usize,
    relative_tolerance: f64,
) -> (Vec<f64>, FitStats) {
    let problem = Problem {
        objective,
        last: RefCell::new(None),
        evaluations: Cell::new(0),
    };
    let Ok((f0, _)) = problem.at(&start) else {
        return (start, FitStats::default());
    };
    let solver = LBFGS::new(MoreThuenteLineSearch::new(), HISTORY)
        .with_tolerance_grad(0.0)
        .and_then(|s| s.with_tolerance_cost((relative_tolerance * f0).max(0.0)));
    let Ok(solver) = solver else {
        return (start, FitStats::default());
    };
    let run = Executor::new(problem, solver)
        .configure(|state| state.param(start.clone()).max_iters(max_iterations as u64))
        .timer(false)
        .run();
    match run {
        Ok(mut result) => {
            let iterations = result.state.get_iter();
            let evaluations = result
                .problem
                .problem
                .as_ref()
                .map_or(0, |p| p.evaluations.get());
            let best = result.state.take_best_param().unwrap_or(start);
            (
                best,
                FitStats {
                    iterations,
                    evaluations,
                },
            )
        }
        Err(_) => (start, FitStats::default()),
    }
}

/// Shifts `c` by the constant that best fits the labels at the objective's temperature:
/// `softmin(g + a) = softmin(g) + a`, and a constant has no penalty, so the best `a` is the
/// mean residual `mean(y - d_hat)`. Lowering `tau` lowers every prediction by about
/// `tau ln M_eff`; without the shift each annealing stage would start far off.
pub(crate) fn recentre(objective: &Objective<'_>, c: &mut [f64]) {
    let n = objective.samples.len();
    if n == 0 {
        return;
    }
    let predicted =
        objective
            .design
            .predict_many(objective.grid, c, objective.tau, objective.samples);
    let shift = objective
        .samples
        .iter()
        .zip(&predicted)
        .map(|(&i, p)| objective.labels[i] - p)
        .sum::<f64>()
        / n as f64;
    c.iter_mut().for_each(|x| *x += shift);
}

/// Runs [`minimise`] once per temperature in `taus`, each stage warm-started from the last
/// and [`recentre`]d first.
pub(crate) fn anneal(
    objective: &mut Objective<'_>,
    start: Vec<f64>,
    taus: &[f64],
    max_iterations: usize,
    cost_tolerance: f64,
) -> (Vec<f64>, FitStats) {
    let mut c = start;
    let mut stats = FitStats::default();
    for &tau in taus {
        if objective.cancel.is_cancelled() {
            break;
        }
        objective.tau = tau;
        recentre(objective, &mut c);
        let (next, s) = minimise(objective, c, max_iterations, cost_tolerance);
        c = next;
        stats += s;
    }
    (c, stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::uniform_configurations;
    use crate::scenario::paper_scene;
    use approx::assert_relative_eq;

    fn setup(n: usize) -> (Arm, BoundaryPoints, Grid, Vec<Vec<f64>>, Vec<f64>) {
        let scene = paper_scene(3, 4).unwrap();
        let arm = (**scene.arm().unwrap()).clone();
        let points = BoundaryPoints::new(&arm, &[5; 4]);
        let grid = Grid::covering(arm.reach() + 0.1, 0.5).unwrap();
        let qs = uniform_configurations(&arm, n, 5);
        let ys = qs.iter().map(|q| scene.signed_distance(q)).collect();
        (arm, points, grid, qs, ys)
    }

    #[test]
    fn objective_gradient_matches_central_differences() {
        let (arm, points, grid, qs, ys) = setup(40);
        let design = Design::new(&arm, &points, &grid, &qs);
        let samples: Vec<usize> = (0..40).collect();
        let c: Vec<f64> = (0..grid.len())
            .map(|k| 1.0 + 0.3 * (k as f64 * 0.37).sin())
            .collect();
        for tau in [1.0, 0.05] {
            let objective = Objective {
                design: &design,
                grid: &grid,
                labels: &ys,
                samples: &samples,
                lam: 1e-3,
                tau,
                cancel: &Cancel::new(),
            };
            let (f, grad) = objective.evaluate(&c);
            assert!(f > 0.0);
            let h = 1e-6;
            let touched: Vec<usize> = (0..grid.len()).filter(|&k| grad[k].abs() > 1e-6).collect();
            assert!(touched.len() > 20);
            for &k in touched.iter().step_by(touched.len() / 15) {
                let (mut a, mut b) = (c.clone(), c.clone());
                a[k] += h;
                b[k] -= h;
                let fd = (objective.evaluate(&a).0 - objective.evaluate(&b).0) / (2.0 * h);
                assert_relative_eq!(grad[k], fd, max_relative = 1e-5, epsilon = 1e-9);
            }
        }
    }

    #[test]
    fn annealing_fits_exact_labels_and_predictions_agree() {
        let (arm, points, grid, qs, ys) = setup(150);
        let design = Design::new(&arm, &points, &grid, &qs);
        let samples: Vec<usize> = (0..150).collect();
        let mean = ys.iter().sum::<f64>() / 150.0;
        let var = ys.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / 150.0;
        let mut objective = Objective {
            design: &design,
            grid: &grid,
            labels: &ys,
            samples: &samples,
            lam: 1e-4,
            tau: 1.0,
            cancel: &Cancel::new(),
        };
        let start = vec![mean; grid.len()];
        let f0 = objective.evaluate(&start).0;
        let (c, stats) = anneal(&mut objective, start, &[1.0, 0.1, 0.02], 200, 1e-12);
        let f1 = objective.evaluate(&c).0;
        assert!(stats.iterations > 10 && stats.evaluations >= stats.iterations);
        assert!(f1 < 0.05 * var && f1 < f0, "{f0} -> {f1} (var {var})");
        let predicted = design.predict_many(&grid, &c, 0.02, &samples);
        let mse = predicted
            .iter()
            .zip(&ys)
            .map(|(p, y)| (p - y).powi(2))
            .sum::<f64>()
            / 150.0;
        assert!(mse <= f1 + 1e-12, "{mse} vs {f1}");
    }

    #[test]
    fn chunking_depends_on_the_sample_count_only() {
        assert_eq!(chunk_len(0), MIN_CHUNK);
        assert_eq!(chunk_len(500), MIN_CHUNK);
        assert_eq!(chunk_len(64000), 1000);
        assert!(5000usize.div_ceil(chunk_len(5000)) <= MAX_CHUNKS);
    }
}
