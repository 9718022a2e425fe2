//! Kernel regression (Nadaraya-Watson with a Gaussian kernel on joint angles), the paper's
//! simplest baseline: `d(q) = sum_i w_i y_i / sum_i w_i`, `w_i = exp(-gamma |q - q_i|^2)`.
//!
//! The bandwidth is chosen by leave-one-out mean squared error over a logarithmic grid.

use crate::error::{CoreError, Result};
use rayon::prelude::*;

/// A fitted kernel regression model.
#[derive(Debug, Clone, PartialEq)]
pub struct KernelRegression {
    gamma: f64,
    configurations: Vec<Vec<f64>>,
    distances: Vec<f64>,
}

impl KernelRegression {
    /// A model with a given `gamma`.
    pub fn new(gamma: f64, configurations: Vec<Vec<f64>>, distances: Vec<f64>) -> Result<Self> {
        if !(gamma.is_finite() && gamma > 0.0) {
            return Err(CoreError::InvalidHyperparameters(format!(
                "gamma must be finite and > 0, got {gamma}"
            )));
        }
        if configurations.is_empty() || configurations.len() != distances.len() {
            return Err(CoreError::InvalidTrainingData(format!(
                "need as many distances as configurations, at least one ({} and {})",
                configurations.len(),
                distances.len()
            )));
        }
        if distances.iter().any(|d| !d.is_finite())
            || configurations.iter().flatten().any(|x| !x.is_finite())
        {
            return Err(CoreError::InvalidTrainingData(
                "a value is not finite".into(),
            ));
        }
        Ok(Self {
            gamma,
            configurations,
            distances,
        })
    }

    /// Chooses `gamma` by leave-one-out error over `0.01 .. 100` (25 values, log-spaced).
    pub fn fit(configurations: Vec<Vec<f64>>, distances: Vec<f64>) -> Result<Self> {
        let probe = Self::new(1.0, configurations, distances)?;
        let best = (0..25)
            .map(|i| 10f64.powf(-2.0 + 4.0 * i as f64 / 24.0))
            .map(|g| (g, probe.leave_one_out_mse(g)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(g, _)| g)
            .unwrap_or(1.0);
        Ok(Self {
            gamma: best,
            ..probe
        })
    }

    /// The bandwidth parameter in use.
    pub fn gamma(&self) -> f64 {
        self.gamma
    }

    fn leave_one_out_mse(&self, gamma: f64) -> f64 {
        let n = self.distances.len();
        let total: f64 = (0..n)
            .into_par_iter()
            .map(|i| {
                let (mut sw, mut swy) = (0.0, 0.0);
                for j in (0..n).filter(|&j| j != i) {
                    let w = (-gamma * sq(&self.configurations[i], &self.configurations[j])).exp();
                    sw += w;
                    swy += w * self.distances[j];
                }
                let p = if sw > 1e-300 { swy / sw } else { self.mean() };
                (p - self.distances[i]).powi(2)
            })
            .sum();
        total / n as f64
    }

    fn mean(&self) -> f64 {
        self.distances.iter().sum::<f64>() / self.distances.len() as f64
    }

    /// The estimate at one configuration and its gradient.
    pub fn predict_point(&self, q: &[f64]) -> (f64, Vec<f64>) {
        let (mut sw, mut swy) = (0.0, 0.0);
        let mut dw = vec![0.0; q.len()];
        let mut dwy = vec![0.0; q.len()];
        for (x, y) in self.configurations.iter().zip(&self.distances) {
            let w = (-self.gamma * sq(q, x)).exp();
            sw += w;
            swy += w * y;
            for j in 0..q.len() {
                let g = -2.0 * self.gamma * (q[j] - x[j]) * w;
                dw[j] += g;
                dwy[j] += g * y;
            }
        }
        if sw <= 1e-300 {
            return (self.mean(), vec![0.0; q.len()]);
        }
        let value = swy / sw;
        let grad = dw
            .iter()
            .zip(&dwy)
            .map(|(dw, dwy)| (dwy - value * dw) / sw)
            .collect();
        (value, grad)
    }

    /// Estimates for a batch (parallel).
    pub fn predict(&self, configurations: &[Vec<f64>]) -> Vec<f64> {
        configurations
            .par_iter()
            .map(|q| self.predict_point(q).0)
            .collect()
    }
}

fn sq(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn weighted_average_and_gradient() {
        let qs = vec![vec![0.0], vec![1.0], vec![3.0]];
        let ys = vec![1.0, 2.0, 5.0];
        let kr = KernelRegression::new(0.7, qs, ys).unwrap();
        let q = [0.4];
        let w: Vec<f64> = [0.0f64, 1.0, 3.0]
            .iter()
            .map(|x| (-0.7 * (0.4 - x).powi(2)).exp())
            .collect();
        let expected = (w[0] + 2.0 * w[1] + 5.0 * w[2]) / w.iter().sum::<f64>();
        let (v, g) = kr.predict_point(&q);
        assert_relative_eq!(v, expected, epsilon = 1e-12);
        let h = 1e-6;
        let fd = (kr.predict_point(&[0.4 + h]).0 - kr.predict_point(&[0.4 - h]).0) / (2.0 * h);
        assert_relative_eq!(g[0], fd, epsilon = 1e-7);
    }

    #[test]
    fn bandwidth_fit_prefers_a_sensible_gamma() {
        let qs: Vec<Vec<f64>> = (0..200).map(|i| vec![i as f64 / 20.0]).collect();
        let ys: Vec<f64> = qs.iter().map(|q| q[0].sin()).collect();
        let kr = KernelRegression::fit(qs, ys).unwrap();
        let err = (kr.predict(&[vec![2.05]])[0] - 2.05f64.sin()).abs();
        assert!(err < 0.02, "error {err} at gamma {}", kr.gamma());
        assert!(KernelRegression::new(-1.0, vec![vec![0.0]], vec![0.0]).is_err());
        assert!(KernelRegression::new(1.0, vec![], vec![]).is_err());
    }
}
