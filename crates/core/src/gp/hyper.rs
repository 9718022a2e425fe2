//! Hyperparameter fitting by maximising the log marginal likelihood (LML).
//!
//! The constant mean `c` and the amplitude `a` have closed-form maximisers given the other
//! two parameters, so they are profiled out: with `A = K_gamma + lambda I` (unit amplitude,
//! `lambda = noise^2 / a`),
//! `c = 1^T A^-1 y / 1^T A^-1 1`, `a = r^T A^-1 r / N` with `r = y - c`, and
//! `LML(gamma, lambda) = -N/2 log a - 1/2 log|A| - N/2 (1 + log 2 pi)`.
//! The remaining two parameters are searched in log space: a coarse grid picks the starts, and
//! a projected BFGS with the analytic gradient
//! `d LML / d theta = 1/2 (r^T A^-1 dA A^-1 r) / a - 1/2 tr(A^-1 dA)` refines each, within
//! bounds. Everything is deterministic.

use super::factor::CholeskyFactor;
use super::Hyperparameters;
use crate::cancel::Cancel;
use crate::error::{CoreError, Result};
use crate::kernel::{FeatureMatrix, Kernel, KernelKind};
use crate::robot::Robot;
use rayon::prelude::*;

/// Options of the hyperparameter search.
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    /// Number of grid points that are refined by BFGS.
    pub starts: usize,
    /// BFGS iterations per start.
    pub max_iterations: usize,
    /// The search uses at most this many samples (the most recent ones); the final posterior
    /// uses all of them.
    pub max_fit_samples: usize,
    /// Checked between likelihood evaluations: the search stops with
    /// [`CoreError::Cancelled`] once it is raised.
    pub cancel: Cancel,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            starts: 3,
            max_iterations: 30,
            max_fit_samples: 1000,
            cancel: Cancel::new(),
        }
    }
}

/// Bounds on `log(gamma * typical squared distance)` and `log lambda`.
const LOG_GAMMA_RANGE: (f64, f64) = (-9.0, 7.0);
const LOG_LAMBDA_RANGE: (f64, f64) = (-13.8, 2.3);

struct Problem<'a> {
    kind: KernelKind,
    features: &'a FeatureMatrix,
    rows: Vec<Vec<f64>>,
    y: &'a [f64],
    /// typical squared feature distance, to make gamma dimensionless
    scale: f64,
    /// checked within an evaluation too (its factorisation and inverse take a while)
    cancel: &'a Cancel,
}

struct Evaluation {
    value: f64,
    gradient: [f64; 2],
    hyper: Hyperparameters,
}

impl Problem<'_> {
    fn gamma(&self, theta: [f64; 2]) -> f64 {
        theta[0].exp() / self.scale
    }

    /// Profiled LML and its gradient with respect to `(log gamma, log lambda)`.
    fn evaluate(&self, theta: [f64; 2]) -> Result<Evaluation> {
        let n = self.y.len();
        let gamma = self.gamma(theta);
        let lambda = theta[1].exp();
        let kernel = Kernel {
            kind: self.kind,
            point_dim: self.features.point_dim(),
            gamma,
            amplitude: 1.0,
        };
        // K and dK/dgamma, row-major
        let mut a = vec![0.0; n * n];
        let mut da = vec![0.0; n * n];
        a.par_chunks_mut(n)
            .zip(da.par_chunks_mut(n))
            .enumerate()
            .for_each(|(i, (ar, dr))| {
                for j in 0..n {
                    ar[j] = kernel.value(&self.rows[i], &self.rows[j]);
                    dr[j] = kernel.gamma_derivative(&self.rows[i], &self.rows[j]);
                }
                ar[i] += lambda;
            });
        self.cancel.check()?;
        let factor = CholeskyFactor::factorize_cancellable(&a, n, Some(self.cancel))?;
        let mut ones = vec![1.0; n];
        factor.solve(&mut ones);
        let mut ay = self.y.to_vec();
        factor.solve(&mut ay);
        let c = ay.iter().sum::<f64>() / ones.iter().sum::<f64>();
        // beta = A^-1 r
        let beta: Vec<f64> = ay.iter().zip(&ones).map(|(p, q)| p - c * q).collect();
        let r: Vec<f64> = self.y.iter().map(|y| y - c).collect();
        let quad = r
            .iter()
            .zip(&beta)
            .map(|(a, b)| a * b)
            .sum::<f64>()
            .max(1e-300);
        // a floor keeps constant data (zero residual) from driving the amplitude to 0
        let amp = (quad / n as f64).max(1e-10);
        let value = -0.5 * n as f64 * amp.ln()
            - 0.5 * factor.log_determinant()
            - 0.5 * n as f64 * (1.0 + (2.0 * std::f64::consts::PI).ln());
        self.cancel.check()?;
        let inv = factor.inverse();
        let trace_inv: f64 = (0..n).map(|i| inv[i * n + i]).sum();
        let (mut quad_g, mut trace_g) = (0.0, 0.0);
        for i in 0..n {
            let (row, irow) = (&da[i * n..(i + 1) * n], &inv[i * n..(i + 1) * n]);
            let mut s = 0.0;
            for j in 0..n {
                s += row[j] * beta[j];
                trace_g += irow[j] * row[j];
            }
            quad_g += beta[i] * s;
        }
        let beta2: f64 = beta.iter().map(|b| b * b).sum();
        let gradient = [
            0.5 * gamma * (quad_g / amp - trace_g),
            0.5 * lambda * (beta2 / amp - trace_inv),
        ];
        Ok(Evaluation {
            value,
            gradient,
            hyper: Hyperparameters {
                gamma,
                amplitude: amp,
                noise_std: (lambda * amp).sqrt(),
                mean: c,
            },
        })
    }
}

fn clamp(theta: [f64; 2]) -> [f64; 2] {
    [
        theta[0].clamp(LOG_GAMMA_RANGE.0, LOG_GAMMA_RANGE.1),
        theta[1].clamp(LOG_LAMBDA_RANGE.0, LOG_LAMBDA_RANGE.1),
    ]
}

/// Projected BFGS ascent with Armijo backtracking from `start`.
fn refine(
    problem: &Problem,
    start: Evaluation,
    theta0: [f64; 2],
    iterations: usize,
    cancel: &Cancel,
) -> Result<(Evaluation, [f64; 2])> {
    let mut theta = theta0;
    let mut best = start;
    // inverse Hessian approximation of the negated objective
    let mut h = [[1.0, 0.0], [0.0, 1.0]];
    for _ in 0..iterations {
        let g = best.gradient;
        let dir = [
            h[0][0] * g[0] + h[0][1] * g[1],
            h[1][0] * g[0] + h[1][1] * g[1],
        ];
        let mut step = 1.0;
        let mut accepted = None;
        while step > 1e-4 {
            cancel.check()?;
            let cand = clamp([theta[0] + step * dir[0], theta[1] + step * dir[1]]);
            let moved = [cand[0] - theta[0], cand[1] - theta[1]];
            let gain = moved[0] * g[0] + moved[1] * g[1];
            if moved[0].abs() + moved[1].abs() < 1e-9 {
                break;
            }
            if let Ok(e) = problem.evaluate(cand) {
                if e.value >= best.value + 1e-4 * gain.max(0.0) {
                    accepted = Some((cand, e));
                    break;
                }
            }
            step *= 0.5;
        }
        let Some((cand, e)) = accepted else { break };
        let s = [cand[0] - theta[0], cand[1] - theta[1]];
        // gradients of the minimised function are -g
        let yv = [-(e.gradient[0] - g[0]), -(e.gradient[1] - g[1])];
        let sy = s[0] * yv[0] + s[1] * yv[1];
        let improvement = e.value - best.value;
        theta = cand;
        best = e;
        if sy > 1e-12 {
            let hy = [
                h[0][0] * yv[0] + h[0][1] * yv[1],
                h[1][0] * yv[0] + h[1][1] * yv[1],
            ];
            let yhy = yv[0] * hy[0] + yv[1] * hy[1];
            for i in 0..2 {
                for j in 0..2 {
                    h[i][j] +=
                        (sy + yhy) * s[i] * s[j] / (sy * sy) - (hy[i] * s[j] + s[i] * hy[j]) / sy;
                }
            }
        } else {
            h = [[1.0, 0.0], [0.0, 1.0]];
        }
        if improvement.abs() < 1e-7 * best.value.abs().max(1.0) {
            break;
        }
    }
    Ok((best, theta))
}

/// Typical squared distance between the feature groups of different samples (median over a
/// deterministic set of pairs), which makes `gamma` dimensionless in the search.
fn typical_squared_distance(kind: KernelKind, point_dim: usize, rows: &[Vec<f64>]) -> f64 {
    let n = rows.len();
    let mut d: Vec<f64> = Vec::new();
    for i in 0..n.min(200) {
        let j = (i * 7 + 3) % n;
        if i == j {
            continue;
        }
        let s: f64 = rows[i]
            .iter()
            .zip(&rows[j])
            .map(|(a, b)| (a - b) * (a - b))
            .sum();
        d.push(match kind {
            KernelKind::Fk => s / (rows[i].len() / point_dim) as f64,
            _ => s,
        });
    }
    if d.is_empty() {
        return 1.0;
    }
    d.sort_by(f64::total_cmp);
    d[d.len() / 2].max(1e-12)
}

/// Fits gamma, amplitude, noise and mean by maximising the log marginal likelihood.
///
/// Needs at least 3 samples. Deterministic for the same data and options.
pub fn fit_hyperparameters(
    robot: &Robot,
    kind: KernelKind,
    configurations: &[Vec<f64>],
    distances: &[f64],
    options: &FitOptions,
) -> Result<Hyperparameters> {
    if configurations.len() != distances.len() {
        return Err(CoreError::InvalidTrainingData(format!(
            "{} configurations but {} distances",
            configurations.len(),
            distances.len()
        )));
    }
    if configurations.len() < 3 {
        return Err(CoreError::InvalidTrainingData(
            "fitting hyperparameters needs at least 3 samples".into(),
        ));
    }
    for q in configurations {
        robot.check_configuration(q)?;
    }
    if distances.iter().any(|d| !d.is_finite()) {
        return Err(CoreError::InvalidTrainingData(
            "a distance is not finite".into(),
        ));
    }
    let skip = configurations
        .len()
        .saturating_sub(options.max_fit_samples.max(3));
    let (qs, ys) = (&configurations[skip..], &distances[skip..]);
    let features = FeatureMatrix::new(kind, robot, qs);
    let rows: Vec<Vec<f64>> = (0..features.len()).map(|i| features.row(i)).collect();
    let scale = typical_squared_distance(kind, features.point_dim(), &rows);
    let problem = Problem {
        kind,
        features: &features,
        rows,
        y: ys,
        scale,
        cancel: &options.cancel,
    };
    let mut grid: Vec<(Evaluation, [f64; 2])> = Vec::new();
    for lg in [-2.5, -1.0, 0.5, 2.0] {
        for ll in [-7.0, -4.5, -2.0] {
            let theta = [lg, ll];
            options.cancel.check()?;
            if let Ok(e) = problem.evaluate(theta) {
                grid.push((e, theta));
            }
        }
    }
    if grid.is_empty() {
        return Err(CoreError::NotPositiveDefinite { jitter: 0.0 });
    }
    grid.sort_by(|a, b| b.0.value.total_cmp(&a.0.value));
    let mut best: Option<Evaluation> = None;
    for (e, theta) in grid.into_iter().take(options.starts.max(1)) {
        let (e, _) = refine(&problem, e, theta, options.max_iterations, &options.cancel)?;
        if best.as_ref().is_none_or(|b| e.value > b.value) {
            best = Some(e);
        }
    }
    let hyper = best.expect("at least one start").hyper;
    hyper.validate()?;
    Ok(hyper)
}

/// The (unprofiled) log marginal likelihood of data under given hyperparameters.
pub fn log_marginal_likelihood(
    robot: &Robot,
    kind: KernelKind,
    hyper: Hyperparameters,
    configurations: &[Vec<f64>],
    distances: &[f64],
) -> Result<f64> {
    let model = super::GpModel::prior(robot.clone(), kind, hyper)?.append(
        configurations.to_vec(),
        distances.to_vec(),
        None,
    )?;
    Ok(model.log_marginal_likelihood())
}
