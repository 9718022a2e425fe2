//! Making the lower bound `mu - z * std` trustworthy.
//!
//! The GP's latent posterior variance describes uncertainty about the smooth function the
//! kernel can represent; the true distance is a minimum over links with kinks the kernel cannot
//! follow, so the latent sigma alone is far too small (the paper's bound covered the truth for
//! about 74% of test configurations at a nominal 95%). We therefore calibrate on the training
//! data only, with closed-form leave-one-out (LOO) residuals:
//!
//! 1. For every training sample `i`, the LOO prediction `m_i` and its predictive variance
//!    `v_i` (latent variance plus fitted noise) follow from `A^-1 = (K + s^2 I)^-1` without any
//!    refit: `y_i - m_i = alpha_i / [A^-1]_ii` and `v_i = 1 / [A^-1]_ii`.
//! 2. The standardised residuals `z_i = (y_i - m_i) / sqrt(v_i)` would have unit variance if
//!    the model's spread were right. Their mean square, smoothed over the predicted distance
//!    `m_i` with a Gaussian kernel (and shrunk towards the global mean square where data are
//!    sparse), gives a scale `c(m)^2`. Errors are larger near the obstacle, where the distance
//!    has its kinks, so a distance-dependent scale matters there.
//! 3. The predictive standard deviation of the true distance is then
//!    `std(q) = c(mu(q)) * sqrt(latent_var(q) + noise_std^2)`.
//!
//! The residuals are measured against noisy labels, so `c` slightly over-covers when the
//! fitted noise is mostly sensor noise; with the FK kernels it is mostly misspecification.

use serde::{Deserialize, Serialize};

/// Number of knots of the smoothed scale curve.
const KNOTS: usize = 48;
/// Pseudo-count with which the local estimate is shrunk towards the global one.
const PRIOR_WEIGHT: f64 = 8.0;
/// The scale is kept within this range.
const SCALE_RANGE: (f64, f64) = (0.25, 20.0);

/// A distance-dependent factor on the predictive standard deviation, piecewise linear over
/// knots in the predicted distance and constant beyond them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Calibration {
    /// Predicted distances at which the scale is tabulated (increasing).
    pub knots: Vec<f64>,
    /// The scale at each knot.
    pub scales: Vec<f64>,
}

impl Calibration {
    /// No correction: a scale of 1 everywhere.
    pub fn identity() -> Self {
        Self::default()
    }

    /// Whether this is the identity.
    pub fn is_identity(&self) -> bool {
        self.knots.is_empty()
    }

    /// The scale from leave-one-out predictions `loo_means` and standardised residuals
    /// `standardized` (see the module docs). Fewer than 10 samples give the identity.
    pub fn from_leave_one_out(loo_means: &[f64], standardized: &[f64]) -> Self {
        let n = loo_means.len();
        if n < 10 || standardized.len() != n {
            return Self::identity();
        }
        let squares: Vec<f64> = standardized.iter().map(|z| z * z).collect();
        let global = squares.iter().sum::<f64>() / n as f64;
        let mut sorted = loo_means.to_vec();
        sorted.sort_by(f64::total_cmp);
        let quantile = |p: f64| sorted[((n - 1) as f64 * p).round() as usize];
        let (lo, hi) = (quantile(0.01), quantile(0.99));
        let spread = {
            let mean = loo_means.iter().sum::<f64>() / n as f64;
            (loo_means.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / n as f64).sqrt()
        };
        // half of Silverman's rule: the scale changes faster than a density estimate assumes
        let bandwidth = (0.5 * 1.06 * spread * (n as f64).powf(-0.2)).max(1e-6);
        if !(hi > lo) {
            let s = global.sqrt().clamp(SCALE_RANGE.0, SCALE_RANGE.1);
            return Self {
                knots: vec![lo],
                scales: vec![s],
            };
        }
        let knots: Vec<f64> = (0..KNOTS)
            .map(|k| lo + (hi - lo) * k as f64 / (KNOTS - 1) as f64)
            .collect();
        let scales = knots
            .iter()
            .map(|&t| {
                let (mut sw, mut swz) = (0.0, 0.0);
                for (m, z2) in loo_means.iter().zip(&squares) {
                    let u = (m - t) / bandwidth;
                    let w = (-0.5 * u * u).exp();
                    sw += w;
                    swz += w * z2;
                }
                ((swz + PRIOR_WEIGHT * global) / (sw + PRIOR_WEIGHT))
                    .sqrt()
                    .clamp(SCALE_RANGE.0, SCALE_RANGE.1)
            })
            .collect();
        Self { knots, scales }
    }

    /// The scale at predicted distance `m` and its derivative with respect to `m`.
    pub fn scale(&self, m: f64) -> (f64, f64) {
        let k = &self.knots;
        match k.len() {
            0 => (1.0, 0.0),
            1 => (self.scales[0], 0.0),
            len => {
                if !(m > k[0]) {
                    return (self.scales[0], 0.0);
                }
                if m >= k[len - 1] {
                    return (self.scales[len - 1], 0.0);
                }
                let step = (k[len - 1] - k[0]) / (len - 1) as f64;
                let i = (((m - k[0]) / step) as usize).min(len - 2);
                let t = (m - k[i]) / (k[i + 1] - k[i]);
                let (a, b) = (self.scales[i], self.scales[i + 1]);
                (a + t * (b - a), (b - a) / (k[i + 1] - k[i]))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_and_interpolation() {
        assert_eq!(Calibration::identity().scale(3.0), (1.0, 0.0));
        let c = Calibration {
            knots: vec![0.0, 1.0, 2.0],
            scales: vec![2.0, 1.0, 1.0],
        };
        assert_eq!(c.scale(-1.0), (2.0, 0.0));
        let (s, d) = c.scale(0.5);
        assert!((s - 1.5).abs() < 1e-12 && (d + 1.0).abs() < 1e-12);
        assert_eq!(c.scale(5.0), (1.0, 0.0));
    }

    #[test]
    fn larger_residuals_near_zero_give_a_larger_scale_there() {
        // residuals of spread 2 for m < 1 and 1 beyond
        let n = 2000;
        let means: Vec<f64> = (0..n).map(|i| 4.0 * i as f64 / n as f64).collect();
        let z: Vec<f64> = means
            .iter()
            .enumerate()
            .map(|(i, &m)| {
                let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
                sign * if m < 1.0 { 2.0 } else { 1.0 }
            })
            .collect();
        let c = Calibration::from_leave_one_out(&means, &z);
        assert!((c.scale(0.3).0 - 2.0).abs() < 0.15, "{}", c.scale(0.3).0);
        assert!((c.scale(3.0).0 - 1.0).abs() < 0.1, "{}", c.scale(3.0).0);
        assert!(Calibration::from_leave_one_out(&means[..5], &z[..5]).is_identity());
    }
}
